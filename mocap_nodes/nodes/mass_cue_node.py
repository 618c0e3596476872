"""mass_cue_node: mass of a hand-held object from observed manipulation (issue 9, MACS ch. 7).

Inputs (all topics are parameters):

* ``keypoints_topic`` (sensor_msgs/PointCloud2, :mod:`mocap_nodes.ros_io.keypoints`): the
  frames of person ``person_id`` (empty = the first person seen, followed while it is in
  the frames, or the one taking the object: ``follow_holder``, below). Each keypoint frame
  drives one estimator step.
* the hands (palm point = mean of the wrist, index, pinky and thumb landmarks):
  ``hand_source`` = ``physics`` (default): from the physics node's ``joint_states``,
  ``root_pose`` and ``urdf`` of the person (relative names under ``<bodies_prefix>/<id>/``
  like the body inputs below; the model's landmark frames, world frame, the same body state
  the CoM comes from); while no joint state and URDF of the person have arrived (no
  physics node) from the keypoints (counted ``hands_from_keypoints``), and once they have, a
  frame without a fresh joint state is skipped (``no_hands``: the two sources are not mixed); ``keypoints``: always from the keypoint landmarks' x,
  y, z in the camera optical frame (needs the absolute x, y, z fields: keypoint node with
  intrinsics) and the camera pose parameters.
* the object pose: ``object_source`` = ``pose``: geometry_msgs/PoseStamped on
  ``object_pose_topic`` (another tracker), in ``world_frame`` or in the camera optical frame
  (the keypoints' frame_id, or empty; with ``camera_pose_source`` tf any frame TF knows); a
  pose in another frame is skipped (``wrong_frame``: without TF it cannot be transformed;
  before the first keypoint frame any frame is taken as the camera's); ``aruco``: sensor_msgs/Image on ``image_topic`` + CameraInfo on
  ``camera_info_topic``, ArUco marker ``aruco_marker_id`` of ``aruco_dictionary`` with side
  ``aruco_marker_length_m`` (:class:`mocap_nodes.core.aruco.ArucoPoseEstimator`), the object
  centre at ``marker_to_object_m`` in the marker frame. A CameraInfo whose distortion OpenCV's
  pinhole model cannot represent (:func:`mocap_nodes.core.distortion.pinhole_dist_coeffs`: a model
  other than plumb_bob / rational_polynomial with a non-zero D, or a D length OpenCV does not
  accept) is refused (the previous intrinsics are dropped too, until a valid one arrives), and
  an image whose size differs from the CameraInfo's is skipped (both counted
  ``bad_camera_info``, warned); images without valid intrinsics are counted
  ``no_camera_info``, a malformed image or one OpenCV rejects ``bad_input``; a person with
  incomplete keypoints is left out (``bad_person``).
* the body-only CoM (geometry_msgs/PointStamped, world, ``com_topic``, default ``com``) and
  base of support (geometry_msgs/PolygonStamped, world x, y, ``support_polygon_topic``,
  default ``base_of_support``) of the physics stage. A relative name is resolved per person
  as ``<bodies_prefix>/<id>/<name>`` (REP-155, what the physics node publishes; ``<id>`` =
  ``person_id``, or, when that is empty, the followed person of the keypoint frames: the
  subscriptions move with it and a change of person resets the estimator; another person is
  followed only once the followed one has been missing from the keypoint frames for
  ``follow_switch_after_s``, frames without it meanwhile are skipped, ``followed_absent``,
  or, with ``follow_holder``, while the followed one holds nothing, once a palm of another
  has been at the object (within ``grasp_distance_m`` + ``holder_margin_m``) and nearer
  than the followed one's by ``holder_margin_m`` for ``holder_switch_after_s``, not within
  ``follow_switch_after_s`` of the last switch (:meth:`MassCueNode._holder_switch`): several
  people, one of them taking the object; a switch is counted ``person_switches`` and
  warned); an absolute
  name (leading ``/``) is used as is. Likewise ``feet_topic`` (default ``contacts``, the
  physics node's sole point cloud: x, y, z of every sole point, in contact or not; empty =
  off): their mean is the foot reference of the CoP calibration (steadier than the BoS
  centre). Frames without the object carried calibrate the person's CoP offset
  (:func:`mocap_nodes.core.mass.cop_reference`). Optional measured forces: total ground reaction force (geometry_msgs/WrenchStamped,
  world, ``grf_topic``) and centre of pressure (PointStamped, ``cop_topic``), e.g. force
  plates. Do not feed the physics stage's own GRF there: it balances the body alone (or
  with its ``held_object_load``, the body plus this node's own estimate) and carries no
  measured information on the object (see :mod:`mocap_nodes.core.mass`).
  Inputs older than ``max_input_age_s`` relative to the keypoint stamp are not used. These
  world inputs (and the root pose) must be stamped in ``world_frame``: another frame_id is
  skipped, counted ``wrong_frame`` and warned (they are not transformed).

Pairing: the physics node's outputs of a frame arrive after the keypoints of that frame
(and seconds later when it lags, e.g. in a bag replay faster than it runs). So a keypoint
frame waits until the body inputs with its own stamp are there (``com``,
``base_of_support``; with ``hand_source`` physics also ``joint_states``, ``root_pose``),
until the physics node has moved past that stamp (it dropped the frame), or until no
physics output came for ``body_wait_s`` (while they keep coming the frame waits: the physics
node may run behind); then it is processed with the inputs of its stamp where they exist and
the latest ones within ``max_input_age_s`` otherwise (counters ``body_paired`` /
``body_unpaired``; frames beyond ``max_pending_frames`` waiting are dropped, counted). A
frame more than ``max_stamp_gap_s`` ahead of every physics output is not waited for.

Stamps: a keypoint frame with the previous frame's stamp is skipped (``duplicate_frames``);
one before it or more than ``max_stamp_gap_s`` after it is skipped (``stamp_jumps``, warned)
unless the next frame confirms the new timeline: then, back in time (a bag loop, a clock
reset), the hand state and the estimate restart; forward (a pause), they go on. Frames without data inside a hold
(no person, no body input, the object missed) keep the hold for up to ``episode_gap_s``.
A vertical GRF outside the plausible range, or a CoP, base of support, sole point or object
too far from the body CoM, is left out of its frame (``implausible_inputs``, warned; core
``MassEstimator._plausible``); a frame in which neither foot of the person is observed (no
heel or foot index landmark with confidence >= 0.5, or inside the image where CameraInfo is
known: an upper-body view, feet behind a table) gives no balance cue from the base of
support and sole points and no CoP calibration (``no_foot_observed``, warned: they rest on
guessed legs); its kinematic cues and a measured CoP (``cop_topic``) are still used. The
threshold is the physics node's default ``fit.floor_min_confidence``; an object pose that is not finite or farther than
``MAX_OBJECT_RANGE_M`` from the world origin is skipped (``bad_object_pose``, warned).

The camera pose in the world (object poses in a camera frame, keypoint hands):
``camera_pose_source`` = ``parameters`` (default): ``T_world_cam``, else ``camera_height_m`` /
``camera_pitch_rad`` / ``camera_roll_rad`` (the same parameters in every node: set them once in a ``/**`` section; TF is optional, see the README's set-up);
``tf`` (a moving camera, e.g. on a robot, with the physics node's ``ground_mode`` tf): per
message ``world_frame <- header.frame_id`` from TF at its stamp (waiting up to
``tf_timeout_s``; needs tf2_ros, a start-up error without it); an input without a transform
is skipped, counted ``camera_tf_unavailable``.

Outputs while the object is carried (nothing otherwise), stamped with the keypoint stamp,
frame ``world_frame``: ``<output_prefix>/<object_name>/inertia`` (InertiaStamped) and
``.../estimate`` (PointCloud2 with interval and class; :mod:`mocap_nodes.ros_io.mass`), and
``/diagnostics`` (counters, hand state, last estimate; WARN while input was lost or unusable
in the last seconds: :attr:`MassCueNode.PROBLEM_COUNTERS`). The per-frame work is a few ms
(tens on a loaded machine), so it runs in the callbacks; what they import is imported at
start-up (a module imported by the first hold stalled the callbacks for seconds). Lifecycle-style: parameters in ``__init__``, core objects in
:meth:`configure`, interfaces in :meth:`activate`; ``main()`` does both.
"""
from __future__ import annotations

import importlib
import math
import time
from collections import OrderedDict, deque
from typing import Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import InertiaStamped, PointStamped, PolygonStamped, PoseStamped, WrenchStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image, JointState, PointCloud2
from std_msgs.msg import String

from mocap_nodes.core.aruco import AmbiguousMarkers, ArucoPoseEstimator
from mocap_nodes.core.errors import MocapError, ParameterError
from mocap_nodes.core.ids import is_valid_id
from mocap_nodes.core.landmarks import feet_observed, sole_points_observed
from mocap_nodes.core.keypoints.image import SUPPORTED_ENCODINGS, decode_raw
from mocap_nodes.core.mass import MassEstimate, MassEstimator, MassFrame, MassParams
from mocap_nodes.core.mass_hands import HandObjectTracker, HandParams, UrdfHandKinematics, palm_points
from mocap_nodes.ros_io.stamps import stamp_to_ns
from mocap_nodes.ros_io.topics import BODIES_PREFIX, EXAMPLE_PERSON_ID, person_topic
from mocap_nodes.ros_io.keypoints import DEFAULT_TOPIC
from mocap_nodes.ros_io.mass import MAX_MASS_KG, estimate_to_msgs, mass_topics
from mocap_nodes.ros_io.pointcloud import pointcloud2_to_array

from .base import CAMERA_POSE_PARAMETERS, MocapNode, TransformUnavailable, run_node

#: An object pose farther than this from the world origin [m] is no reading.
MAX_OBJECT_RANGE_M = 1000.0

NODE_NAME = "mass_cue_node"

# name -> (default, description). Must equal config/mass_cue.yaml (a test checks).
PARAMETERS: dict[str, tuple[object, str]] = {
    "keypoints_topic": (DEFAULT_TOPIC, "input keypoint PointCloud2 topic (needs absolute x, y, z)"),
    "person_id": ("", "person to follow (5-letter id); empty = the first person seen, kept while it is in the frames "
                      "(or until another takes the object: follow_holder)"),
    "follow_switch_after_s": (1.0, "person_id empty: the followed person must be missing from the keypoint frames "
                                   "this long [s] before another one is followed (a switch resets the estimate; "
                                   "frames without it meanwhile are skipped, counted followed_absent)"),
    "follow_holder": (True, "person_id empty: while the followed person holds nothing, follow instead a person whose "
                            "palm has been within grasp_distance_m + holder_margin_m of the object and nearer than "
                            "the followed person's palms by holder_margin_m for holder_switch_after_s (the one about "
                            "to take it; keypoint hands, needs their x, y, z; not within follow_switch_after_s of the "
                            "last switch); false = only follow_switch_after_s"),
    "holder_margin_m": (0.1, "follow_holder: how much nearer the object the other person's palm must be [m]"),
    "holder_switch_after_s": (0.5, "follow_holder: how long it must have been nearer [s] (a switch resets the estimate)"),
    "object_source": ("pose", "pose (PoseStamped topic) | aruco (marker on the object, from the image)"),
    "hand_source": ("physics", "palm points from: physics (joint_states + root_pose + urdf of the physics node; the "
                               "keypoints until the person's first joint state, then frames without a fresh one are "
                               "skipped) | keypoints (the keypoint landmarks' x, y, z and the camera pose parameters)"),
    "joint_states_topic": ("joint_states", "hand_source physics: sensor_msgs/JointState of the physics state; "
                                           "relative = <bodies_prefix>/<id>/<name>"),
    "root_pose_topic": ("root_pose", "hand_source physics: geometry_msgs/PoseStamped root pose (world); "
                                     "relative = <bodies_prefix>/<id>/<name>"),
    "urdf_topic": ("urdf", "hand_source physics: std_msgs/String per-person URDF (transient local); "
                           "relative = <bodies_prefix>/<id>/<name>"),
    "object_pose_topic": ("/mocap/object_pose", "pose: geometry_msgs/PoseStamped of the object"),
    "image_topic": ("/camera/image_raw", f"aruco: sensor_msgs/Image ({', '.join(SUPPORTED_ENCODINGS)})"),
    "camera_info_topic": ("/camera/camera_info", "aruco: sensor_msgs/CameraInfo (intrinsics, distortion: plumb_bob / "
                                         "rational_polynomial, or D all zeros; the image size)"),
    "aruco_dictionary": ("DICT_4X4_50", "aruco: cv2.aruco predefined dictionary name (ArUco, or AprilTag: "
                                        "DICT_APRILTAG_36h11, ...)"),
    "aruco_marker_id": (-1, "aruco: marker id on the object; -1 = any"),
    "aruco_marker_length_m": (0.08, "aruco: marker side length [m]"),
    "marker_to_object_m": ([0.0, 0.0, 0.0], "aruco: object centre in the marker frame [m]"),
    "object_name": ("object", "name of the object in the output topics"),
    "object_half_extents_m": ([0.1, 0.1, 0.1], "object box half extents [m] (hand-object distance)"),
    "bodies_prefix": (BODIES_PREFIX, "REP-155 namespace of the per-person topics (physics node's bodies_prefix)"),
    "com_topic": ("com", "geometry_msgs/PointStamped body-only CoM, world; relative = <bodies_prefix>/<id>/<name>"),
    "support_polygon_topic": ("base_of_support", "geometry_msgs/PolygonStamped base of support, world; "
                                                 "relative = <bodies_prefix>/<id>/<name>"),
    "feet_topic": ("contacts", "sensor_msgs/PointCloud2 sole points x, y, z (world; the physics node's contacts) "
                               "for the CoP reference; relative = <bodies_prefix>/<id>/<name>; empty = BoS centre"),
    "grf_topic": ("", "optional measured total GRF (geometry_msgs/WrenchStamped, world); empty = none"),
    "cop_topic": ("", "optional measured centre of pressure (geometry_msgs/PointStamped, world); empty = none"),
    "body_mass_kg": (70.0, "person's body mass [kg] (the body model's)"),
    "world_frame": ("mocap_world", "frame of the outputs and of CoM / polygon / forces (physics node's world_frame)"),
    "camera_pose_source": ("parameters", "camera pose in the world: parameters (T_world_cam, else camera_height_m "
                                         "/ pitch / roll) | tf (world_frame <- each message's frame_id "
                                         "at its stamp: a moving camera; needs tf2_ros)"),
    "tf_timeout_s": (0.05, "camera_pose_source tf: how long an input waits for its transform [s]"),
    **CAMERA_POSE_PARAMETERS,
    "output_prefix": ("/mocap/mass", "outputs: <prefix>/<object_name>/inertia and .../estimate"),
    "max_input_age_s": (0.5, "CoM / polygon / object / force inputs older than this are not used [s]"),
    "body_wait_s": (1.0, "a keypoint frame waits for the physics outputs with its stamp until none came for this "
                         "long (wall time), then it is processed with the latest ones [s]; 0 = no wait"),
    "max_pending_frames": (300, "keypoint frames waiting for their physics outputs; beyond, the oldest are "
                                "processed at once (counted dropped_wait)"),
    "grasp_distance_m": (0.10, "hand near the object: palm point within this of its surface [m]"),
    "grasp_onset_s": (0.2, "near this long -> holding [s]"),
    "grasp_release_s": (0.2, "away this long -> released [s]"),
    "lift_threshold_m": (0.02, "carried once lifted this much above its rest height [m]"),
    "static_speed_mps": (0.1, "static hold: object and CoM slower than this [m/s]"),
    "min_static_s": (0.5, "static frames needed for the balance cue [s]"),
    "com_sigma_m": (0.01, "1-sigma body CoM position error [m]"),
    "object_sigma_m": (0.01, "1-sigma object position error [m]"),
    "cop_prior_sigma_fraction": (0.2886751345948129, "CoP prior sigma / base-of-support extent (1/sqrt(12))"),
    "use_cop_reference": (True, "balance about the CoP calibrated on the person standing without the object "
                                "(before the grasp) instead of the BoS centroid"),
    "calib_window_s": (1.0, "CoP reference: the last this many seconds of static frames without the object [s]"),
    "cop_shift_sigma_m": (0.005, "CoP reference: 1-sigma shift of the person's own CoP between standing and hold [m]"),
    "stance_offset_sigma_m": (0.02, "CoP reference: 1-sigma of a standing person's own CoP offset from the feet "
                                    "centre [m]"),
    "com_bias_sigma_m": (0.05, "CoP reference: 1-sigma constant error of the body estimate's CoM relative to its "
                               "feet [m] (monocular fit: several cm; ~0 for marker-based mocap)"),
    "hold_gap_s": (0.3, "hold: non-static gaps up to this long (tracking noise) are bridged [s]"),
    "episode_gap_s": (0.5, "a hold goes on across frames without data (no person, no body input) up to this long; "
                           "longer: a new estimate starts [s]"),
    "max_stamp_gap_s": (2.0, "a keypoint stamp more than this after the previous one, or before it, is skipped "
                             "(stamp_jumps) unless the next frame confirms it: back in time (a bag loop) then restarts "
                             "the hand state and the estimate; a frame this far ahead of the physics outputs is not "
                             "waited for [s]"),
    "balance_accelerations": (False, "ZMP acceleration terms in the balance cue (true only for smooth inputs)"),
    "use_dynamic_balance": (False, "also the lift's ZMP balance as a cue (accelerations: true only for smooth "
                                   "inputs, see docs/mass.md)"),
    "use_kinematic": (True, "use the MACS kinematic prior (uncalibrated, see docs/mass.md)"),
    "kin_unimanual_median_kg": (0.8, "kinematic prior: median mass of one-hand holds [kg]"),
    "kin_bimanual_median_kg": (4.0, "kinematic prior: median mass of two-hand holds [kg]"),
    "kin_log_sigma": (1.0, "kinematic prior: log-normal sigma"),
    "max_mass_kg": (40.0, f"upper end of the mass prior [kg] (<= {MAX_MASS_KG:g}, the estimate wire format's bound)"),
    "diagnostics_period": (1.0, "period of /diagnostics messages [s]"),
    "log_throttle_sec": (5.0, "minimum interval between repeated warnings of one kind [s]"),
}


def _as_parameter(exc: ParameterError, names: dict) -> ParameterError:
    """The core's ParameterError named as the node's parameter: ``names`` maps the start of
    the core's message (its field or argument) to the parameter's name."""
    msg = str(exc)
    for field, name in names.items():
        if msg.startswith(field):
            return ParameterError(f"parameter {name}{msg[len(field):]}")
    return ParameterError(msg)


class MassCueNode(MocapNode):
    """See the module docstring."""

    #: skips that turn /diagnostics WARN for PROBLEM_RECENT_S (beside the base's bad input):
    #: input lost or unusable, not the ordinary absence of an object or a person
    PROBLEM_COUNTERS = {**MocapNode.PROBLEM_COUNTERS,
                        "no_hands": "frames skipped without a fresh physics joint state",
                        "dropped_wait": "frames dropped waiting for the physics outputs",
                        "wrong_frame": "inputs in another frame skipped",
                        "bad_object_pose": "object poses skipped (not finite / out of range)",
                        "stamp_jumps": "keypoint frames off the timeline skipped",
                        "implausible_inputs": "implausible inputs left out",
                        "bad_feet": "sole point clouds skipped",
                        "camera_tf_unavailable": "inputs without a camera transform skipped",
                        "aruco_ambiguous": "images with several marker ids skipped (aruco_marker_id -1)",
                        "no_foot_observed": "frames without an observed foot (no balance cue from them)"}

    def __init__(self, node_name: str = NODE_NAME, autostart: bool = True, **kwargs) -> None:
        super().__init__(node_name, PARAMETERS, ("keypoint_frames", "estimates", "no_person", "no_xyz", "no_object",
                                                 "no_body", "bad_input", "errors", "object_poses", "aruco_misses",
                                                 "grasps", "releases", "hands_from_physics",
                                                 "hands_from_keypoints", "no_hands", "body_paired", "body_unpaired",
                                                 "dropped_wait", "no_camera_info", "bad_person", "camera_tf_unavailable",
                                                 "stamp_jumps", "duplicate_frames", "implausible_inputs",
                                                 "bad_object_pose", "followed_absent", "person_switches", "wrong_frame",
                                                 "bad_feet", "aruco_ambiguous", "no_foot_observed"),
                         **kwargs)
        self.estimator: Optional[MassEstimator] = None
        self.active = False
        self._latest: dict[str, tuple[int, object]] = {}
        self._camera_frames: set = set()  # frame_ids of the keypoint frames seen (the camera's)
        self._assumed_camera_frames: set = set()  # object pose frames taken as the camera's before that
        self._history: dict[str, OrderedDict] = {}       # body key -> {stamp_ns: value}, the last ones
        self._pending: deque = deque()                   # (arrival monotonic s, stamp_ns, keypoint msg)
        self._last_body_arrival = -math.inf              # monotonic s of the last physics output
        self._lat_ms: deque = deque(maxlen=200)
        self.last_estimate: Optional[MassEstimate] = None
        self.last_hands = np.zeros(2, bool)
        self._followed = ""                      # person whose hands / body the estimator follows
        self._followed_seen_ns: Optional[int] = None  # stamp of the last frame with that person
        self._holder_candidate: Optional[tuple[str, int]] = None  # (id, since stamp_ns): nearer the object
        self._last_switch_ns: Optional[int] = None  # stamp of the last change of followed person
        self._last_stamp_ns: Optional[int] = None  # of the last processed keypoint frame
        self._stamp_candidate: Optional[int] = None  # a skipped frame's stamp off the timeline
        self._implausible_seen = 0               # estimator.implausible_inputs already counted
        self._body_subs: list = []
        self._body_topic_names: Optional[dict] = None
        self._hand_kin: Optional[UrdfHandKinematics] = None   # from the followed person's urdf
        if autostart:
            self.configure()
            self.activate()

    # -- lifecycle ---------------------------------------------------------------------------
    def configure(self) -> None:
        """Validate parameters and build the core objects; raises MocapError on bad ones."""
        src = str(self.p("object_source"))
        if src not in ("pose", "aruco"):
            raise ParameterError(f"parameter object_source: expected pose | aruco, got {src!r}")
        unused = [n for n in ("aruco_dictionary", "aruco_marker_id", "aruco_marker_length_m", "marker_to_object_m")
                  if src != "aruco" and list(np.atleast_1d(self.p(n))) != list(np.atleast_1d(PARAMETERS[n][0]))]
        if unused:  # e.g. a marker id for a second object's node, without object_source aruco
            self.get_logger().warning(f"{', '.join(unused)} set but object_source is {src!r}: not used (the object "
                                      f"pose comes from {self.p('object_pose_topic')}; object_source:=aruco "
                                      "detects the marker)")
        pid = str(self.p("person_id"))
        if pid and not is_valid_id(pid):
            raise ParameterError(f"parameter person_id: expected a person id as the keypoint node makes them "
                                 f"(5 lowercase letters) or '', got {pid!r}")
        if str(self.p("hand_source")) not in ("physics", "keypoints"):
            raise ParameterError(f"parameter hand_source: expected physics | keypoints, got {self.p('hand_source')!r}")
        self._check_body_topics()
        self.check_topic_prefix("output_prefix", mass_topics(str(self.p("output_prefix")), "object")[0])
        self.check_topic_prefix("object_name", mass_topics(str(self.p("output_prefix")), str(self.p("object_name")))[0])
        self.positive("diagnostics_period", "log_throttle_sec", "max_input_age_s", "body_mass_kg", "max_pending_frames",
                      "max_stamp_gap_s", "follow_switch_after_s", "holder_margin_m", "holder_switch_after_s")
        if not float(self.p("body_wait_s")) >= 0.0:
            raise ParameterError(f"parameter body_wait_s: expected >= 0, got {self.p('body_wait_s')}")
        if not 0.0 < float(self.p("max_mass_kg")) <= MAX_MASS_KG:
            raise ParameterError(f"parameter max_mass_kg: expected 0 < m <= {MAX_MASS_KG} kg (the estimate wire "
                                 f"format's bound), got {self.p('max_mass_kg')}")
        half = np.asarray(self.p("object_half_extents_m"), float)
        if half.shape != (3,) or not np.all(half > 0):
            raise ParameterError(f"parameter object_half_extents_m: expected 3 positive numbers, got {half.tolist()}")
        params = MassParams(static_speed_mps=float(self.p("static_speed_mps")),
                            min_static_s=float(self.p("min_static_s")), com_sigma_m=float(self.p("com_sigma_m")),
                            object_sigma_m=float(self.p("object_sigma_m")),
                            cop_prior_sigma_fraction=float(self.p("cop_prior_sigma_fraction")),
                            balance_accelerations=bool(self.p("balance_accelerations")),
                            use_dynamic_balance=bool(self.p("use_dynamic_balance")),
                            use_cop_reference=bool(self.p("use_cop_reference")),
                            calib_window_s=float(self.p("calib_window_s")),
                            cop_shift_sigma_m=float(self.p("cop_shift_sigma_m")),
                            stance_offset_sigma_m=float(self.p("stance_offset_sigma_m")),
                            com_bias_sigma_m=float(self.p("com_bias_sigma_m")),
                            hold_gap_s=float(self.p("hold_gap_s")), episode_gap_s=float(self.p("episode_gap_s")),
                            use_kinematic=bool(self.p("use_kinematic")),
                            kin_unimanual_median_kg=float(self.p("kin_unimanual_median_kg")),
                            kin_bimanual_median_kg=float(self.p("kin_bimanual_median_kg")),
                            kin_log_sigma=float(self.p("kin_log_sigma")), max_mass_kg=float(self.p("max_mass_kg")))
        try:
            self.estimator = MassEstimator(float(self.p("body_mass_kg")), params)
            self.tracker = HandObjectTracker(HandParams(float(self.p("grasp_distance_m")),
                                                        float(self.p("grasp_onset_s")),
                                                        float(self.p("grasp_release_s")),
                                                        float(self.p("lift_threshold_m"))), half)
        except ParameterError as exc:
            raise _as_parameter(exc, {"HandParams.onset_s": "grasp_onset_s", "HandParams.release_s": "grasp_release_s",
                                      "HandParams.": "", "MassParams.": ""}) from None
        # now, not in a callback: scipy.signal in the first carried frame (5 s on a cold start:
        # most of a hold lost), pinocchio when the first URDF arrives (~1-3 s)
        importlib.import_module("scipy.signal")
        if str(self.p("hand_source")) == "physics":
            importlib.import_module("pinocchio")
        self.T_world_cam = self.camera_pose_parameters()
        self._tf_buffer = self.camera_tf_buffer()
        if self._tf_buffer is None and (src == "aruco" or str(self.p("hand_source")) == "keypoints"):
            self.warn_assumed_camera_pose()  # the camera pose places the marker / the keypoint hands
        self.aruco = None
        if src == "aruco":
            T_mo = np.eye(4)
            off = np.asarray(self.p("marker_to_object_m"), float)
            if off.shape != (3,) or not np.all(np.isfinite(off)):
                raise ParameterError(f"parameter marker_to_object_m: expected 3 finite numbers, got {off.tolist()}")
            T_mo[:3, 3] = off
            try:
                self.aruco = ArucoPoseEstimator(float(self.p("aruco_marker_length_m")),
                                                str(self.p("aruco_dictionary")), int(self.p("aruco_marker_id")), T_mo)
            except ParameterError as exc:
                raise _as_parameter(exc, {"dictionary:": "aruco_dictionary:",
                                          "marker_length_m:": "aruco_marker_length_m:"}) from None
        self.get_logger().info(f"configured: object from {src}, body mass {self.estimator.body_mass_kg} kg")

    def activate(self) -> None:
        if self.estimator is None:
            raise MocapError("activate() before configure()")
        # small messages: 100 deep, so that bursts (a bag replayed faster than real time, a busy
        # executor) queue instead of overwriting each other
        rel = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
        out_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(PointCloud2, str(self.p("keypoints_topic")), self._on_keypoints, rel)
        self._rel = rel
        self._follow_body(str(self.p("person_id")))
        for key in ("grf", "cop"):
            topic = str(self.p(f"{key}_topic"))
            if topic:
                self.create_subscription(WrenchStamped if key == "grf" else PointStamped, topic, self._store(key), rel)
        if self.aruco is None:
            self.create_subscription(PoseStamped, str(self.p("object_pose_topic")), self._on_object_pose, rel)
        else:
            self.create_lossy_subscription(Image, str(self.p("image_topic")), self._on_image,
                                           qos_profile_sensor_data, "image")
            self.subscribe_camera_info(str(self.p("camera_info_topic")))
        t_inertia, t_est = mass_topics(str(self.p("output_prefix")), str(self.p("object_name")))
        self.pub_inertia = self.create_publisher(InertiaStamped, t_inertia, out_qos)
        self.pub_estimate = self.create_publisher(PointCloud2, t_est, out_qos)
        self.start_diagnostics(float(self.p("diagnostics_period")))
        self.create_steady_timer(0.05, self._drain)   # frames whose wait ran out while no message came
        self.active = True

    # -- inputs ------------------------------------------------------------------------------
    def _in_world(self, key: str, msg) -> bool:
        """Whether a world-frame input (CoM, support polygon, sole points, root, measured GRF /
        CoP) is in ``world_frame``; else it is counted ``wrong_frame``, warned and skipped
        (this node does not transform them: a force plate's or another map's frame would be
        taken as the world)."""
        frame_id, world = msg.header.frame_id, str(self.p("world_frame"))
        if frame_id == world:
            return True
        self.count("wrong_frame")
        self.warn(f"{key} input in frame {frame_id!r}, expected world_frame {world!r}: skipped",
                  key=("wrong_frame", key))
        return False

    def _on_feet(self, msg: PointCloud2) -> None:
        if not self._in_world("feet", msg):
            return
        arr = self.decode(lambda m: pointcloud2_to_array(m, required=("x", "y", "z")), msg, "sole point cloud")
        if arr is not None and arr.size:
            feet = np.stack([arr["x"], arr["y"], arr["z"]], axis=-1).reshape(-1, 3).astype(float)
            if not np.all(np.isfinite(feet)):  # the core would drop the whole cloud: say so here
                self.count("bad_feet")
                self.warn("a sole point cloud with non-finite points was skipped (the CoP reference uses the "
                          "last good one, else the base of support)", key="bad_feet")
                return
            self._keep("feet", stamp_to_ns(msg.header.stamp), feet)

    def _body_topics(self, pid: str) -> Optional[dict]:
        """``{"com": topic, "bos": topic[, "feet": topic][, "js", "root", "urdf": topics]}`` of
        person ``pid`` (relative names under ``<bodies_prefix>/<pid>/``; the last three with
        ``hand_source`` physics); None when a relative name needs an id and ``pid`` is empty."""
        out = {}
        keys = [("com", "com_topic"), ("bos", "support_polygon_topic"), ("feet", "feet_topic")]
        if str(self.p("hand_source")) == "physics":
            keys += [("js", "joint_states_topic"), ("root", "root_pose_topic"), ("urdf", "urdf_topic")]
        for key, par in keys:
            name = str(self.p(par))
            if not name and key == "feet":
                continue
            if not name.startswith("/"):
                if not pid:
                    return None
                name = person_topic(str(self.p("bodies_prefix")), pid, name)
            out[key] = name
        return out

    def _check_body_topics(self) -> None:
        """ParameterError unless the body input topics give valid names for every person
        (``bodies_prefix`` and the relative names): checked at start-up, where the first
        person would otherwise fail for good."""
        names = {"com": "com_topic", "bos": "support_polygon_topic", "feet": "feet_topic",
                 "js": "joint_states_topic", "root": "root_pose_topic", "urdf": "urdf_topic"}
        pid = str(self.p("person_id")) or EXAMPLE_PERSON_ID
        self.check_topic_prefix("bodies_prefix", person_topic(str(self.p("bodies_prefix")), pid, "com"))
        for key, topic in self._body_topics(pid).items():
            self.check_topic_prefix(names[key], topic)  # the prefix is fine: the name is not

    def _follow_body(self, pid: str) -> None:
        """Subscribe the body inputs of person ``pid`` (re-subscribe only when the topics change)."""
        topics = self._body_topics(pid)
        if topics == self._body_topic_names and (topics is None or self._body_subs):
            return
        for sub in self._body_subs:
            self.destroy_subscription(sub)
        self._body_subs = []
        for key in ("com", "bos", "feet", "js", "root"):
            self._latest.pop(key, None)
            self._history.pop(key, None)
        self._hand_kin = None
        self._body_topic_names = topics
        if topics is not None:
            self._body_subs = [self.create_subscription(PointStamped, topics["com"], self._store("com"), self._rel),
                               self.create_subscription(PolygonStamped, topics["bos"], self._store("bos"), self._rel)]
            if "feet" in topics:
                self._body_subs.append(self.create_subscription(PointCloud2, topics["feet"], self._on_feet, self._rel))
            if "js" in topics:
                latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
                self._body_subs += [
                    self.create_subscription(JointState, topics["js"], self._store("js"), self._rel),
                    self.create_subscription(PoseStamped, topics["root"], self._store("root"), self._rel),
                    self.create_subscription(String, topics["urdf"], self._on_urdf, latched)]
            self.get_logger().info(f"body inputs: {', '.join(topics.values())}")

    def _on_urdf(self, msg: String) -> None:
        kin = self.decode(lambda m: UrdfHandKinematics(m.data), msg, "urdf (hand kinematics)")
        if kin is not None:
            self._hand_kin = kin

    def _physics_palms(self, stamp_ns: int) -> Optional[np.ndarray]:
        """(2, 3) palm points [m, world] of the physics state (``hand_source`` physics), or None
        without a model, a fresh joint state and root pose, or for a malformed one (counted)."""
        js, root = self._fresh("js", stamp_ns), self._fresh("root", stamp_ns)
        if self._hand_kin is None or js is None or root is None:
            return None
        p, o = root.pose.position, root.pose.orientation
        return self.decode(lambda m: self._hand_kin.palms(m.name, m.position, [p.x, p.y, p.z], [o.x, o.y, o.z, o.w]),
                           js, "joint state (hand kinematics)")

    _HISTORY = 600  #: stamps kept per input (20 s at 30 fps; more than max_pending_frames)
    _BY_STAMP = ("com", "bos", "feet", "js", "root", "object")  #: inputs also kept by stamp

    def _keep(self, key: str, stamp_ns: int, value) -> None:
        """The latest value of ``key``, those of :attr:`_BY_STAMP` also by stamp (pairing,
        module docstring); a physics output may complete waiting frames."""
        self._latest[key] = (stamp_ns, value)
        if key in self._BY_STAMP:
            h = self._history.setdefault(key, OrderedDict())
            h[stamp_ns] = value
            while len(h) > self._HISTORY:
                h.popitem(last=False)
        if key in ("com", "bos", "js", "root"):
            self._last_body_arrival = time.monotonic()
            self._drain()

    def _store(self, key: str):
        def cb(msg) -> None:
            if key == "js" or self._in_world(key, msg):  # a joint state has no frame
                self._keep(key, stamp_to_ns(msg.header.stamp), msg)
        return cb

    def _required_body_keys(self) -> tuple:
        return ("com", "bos") + (("js", "root") if str(self.p("hand_source")) == "physics" else ())

    def _body_ready(self, stamp_ns: int) -> Optional[bool]:
        """True: every awaited body input of ``stamp_ns`` is there; False: one will not come
        (its source is past that stamp); None: still to wait. Awaited are the required inputs
        that have arrived at least once for the followed person (none yet: wait)."""
        keys = [k for k in self._required_body_keys() if k in self._latest]
        if not keys:
            return None
        ready = True
        for key in keys:
            if stamp_ns in self._history.get(key, ()):
                continue
            latest = self._latest.get(key)
            if latest is not None and latest[0] > stamp_ns:
                ready = False
                continue
            return None
        return ready

    def _on_keypoints(self, msg: PointCloud2) -> None:
        self.count("keypoint_frames")
        self._pending.append((time.monotonic(), stamp_to_ns(msg.header.stamp), msg))
        while len(self._pending) > int(self.p("max_pending_frames")):
            self.count("dropped_wait")
            self._run_frame(self._pending.popleft()[2], None)
        self._drain()

    def _drain(self) -> None:
        """Process the waiting keypoint frames, oldest first, as far as their body inputs
        allow (pairing, module docstring)."""
        wait = float(self.p("body_wait_s"))
        while self._pending:
            t_arr, stamp, msg = self._pending[0]
            ready = self._body_ready(stamp) if (self._body_subs and wait > 0.0) else False
            if ready is None and self._body_far_behind(stamp):
                ready = False  # e.g. a stamp from the future: its physics outputs are not on the way
            # wait while the physics outputs keep coming (it may run behind), at most body_wait_s
            # after the frame's arrival or the last physics output, whichever is later
            if ready is None and time.monotonic() - max(t_arr, self._last_body_arrival) < wait:
                return
            self._pending.popleft()
            self._run_frame(msg, ready)

    def _body_far_behind(self, stamp_ns: int) -> bool:
        """Every awaited body input's latest stamp more than ``max_stamp_gap_s`` before ``stamp_ns``."""
        gap = float(self.p("max_stamp_gap_s")) * 1e9
        latest = [self._latest[k][0] for k in self._required_body_keys() if k in self._latest]
        return bool(latest) and max(latest) < stamp_ns - gap

    def _run_frame(self, msg: PointCloud2, paired: Optional[bool]) -> None:
        if self._body_subs:
            self.count("body_paired" if paired else "body_unpaired")
        self.guarded("a keypoint frame", self._process, msg)

    def _fresh(self, key: str, stamp_ns: int):
        """The input ``key`` of ``stamp_ns`` if it arrived, else the latest within ``max_input_age_s``."""
        exact = self._history.get(key)
        if exact is not None and stamp_ns in exact:
            return exact[stamp_ns]
        item = self._latest.get(key)
        if item is None or abs(stamp_ns - item[0]) > float(self.p("max_input_age_s")) * 1e9:
            return None
        return item[1]

    def _object_world(self, p_frame: np.ndarray, frame_id: str, stamp) -> Optional[np.ndarray]:
        """World position of a point given in ``frame_id`` (world frame, else the camera's
        frame: :meth:`camera_pose`); None without the camera pose."""
        p = np.asarray(p_frame, float)
        if frame_id != str(self.p("world_frame")):
            if (self._tf_buffer is None and frame_id and self._camera_frames
                    and frame_id not in self._camera_frames):
                # without TF only the world and the camera frame are known: another frame
                # (map, odom, a tracker's own) would be taken as the camera's
                self.count("wrong_frame")
                self.warn(f"object pose in frame {frame_id!r}: neither world_frame {self.p('world_frame')!r} "
                          f"nor the camera's ({' '.join(sorted(self._camera_frames))}); without TF "
                          "(camera_pose_source tf) it cannot be transformed: skipped", key=("wrong_frame", "object"))
                return None
            if self._tf_buffer is None and frame_id and not self._camera_frames \
                    and frame_id not in self._assumed_camera_frames:
                self._assumed_camera_frames.add(frame_id)
                self.get_logger().info(f"object pose in frame {frame_id!r} before any keypoint frame named the "
                                       "camera's frame: taken as the camera's (a pose in another frame is skipped "
                                       "once the keypoints name it)")
            T = self.camera_pose(self._tf_buffer, self.T_world_cam, frame_id, stamp)
            if T is None:
                return None
            p = T[:3, :3] @ p + T[:3, 3]
        return p

    def _on_object_pose(self, msg: PoseStamped) -> None:
        p = msg.pose.position
        self.count("object_poses")
        self._keep_object(np.array([p.x, p.y, p.z]), msg.header.frame_id, msg.header.stamp)

    def _keep_object(self, p_frame: np.ndarray, frame_id: str, stamp) -> None:
        """Keep an object position (in ``frame_id``) in world coordinates; a non-finite or
        absurd one (farther than MAX_OBJECT_RANGE_M from the world origin) is skipped,
        counted ``bad_object_pose`` and warned (a frame without it is a tracker miss)."""
        p_w = self._object_world(p_frame, frame_id, stamp)
        if p_w is None:
            return
        if not (np.all(np.isfinite(p_w)) and float(np.linalg.norm(p_w)) <= MAX_OBJECT_RANGE_M):
            self.count("bad_object_pose")
            self.warn(f"object position {np.round(p_w, 3).tolist()} m (world) is not finite or farther than "
                      f"{MAX_OBJECT_RANGE_M:g} m: skipped")
            return
        self._keep("object", stamp_to_ns(stamp), p_w)

    def _on_image(self, msg: Image) -> None:
        intr = self.intrinsics
        if intr is None:
            self.count("no_camera_info")
            self.warn("aruco: no valid camera_info yet; image skipped")
            return
        self.guarded("an image (aruco)", self._detect_object, msg, intr, intr.dist_coeffs or None)

    def _detect_object(self, msg: Image, intr, D: Optional[np.ndarray]) -> None:
        """Keep the object pose seen in one image with the camera's ``intr`` and distortion ``D``;
        an image of another size than ``intr`` is skipped (counted ``bad_camera_info``), a malformed
        one raises MocapError (:meth:`guarded`)."""
        rgb = decode_raw(msg.encoding, msg.width, msg.height, msg.step, msg.data, msg.is_bigendian)
        if intr.size_differs(msg.width, msg.height):
            self.count("bad_camera_info")
            self.warn(f"aruco: camera_info size {intr.width}x{intr.height} differs from the image "
                      f"{msg.width}x{msg.height}: image skipped")
            return
        try:
            T = self.aruco.object_pose(rgb[..., ::-1], intr.K, D)
        except AmbiguousMarkers as exc:
            self.count("aruco_ambiguous")
            self.warn(f"aruco: {exc}: image skipped (set aruco_marker_id to the object's marker)")
            return
        if T is None:
            self.count("aruco_misses")
            return
        self.count("object_poses")
        self._keep_object(T[:3, 3], msg.header.frame_id if self._tf_buffer is not None else "", msg.header.stamp)

    def _process(self, msg: PointCloud2) -> None:
        t0 = time.perf_counter()
        frame = self.decode_keypoints(msg)
        stamp = frame.stamp_ns
        if frame.frame_id and len(self._camera_frames) < 8:
            self._camera_frames.add(frame.frame_id)
        last = self._last_stamp_ns
        if last is not None and stamp == last:
            self.count("duplicate_frames")
            self.warn("a keypoint frame with the previous frame's stamp was skipped")
            return
        gap = float(self.p("max_stamp_gap_s")) * 1e9
        if last is not None and not 0 < stamp - last <= gap:
            # one frame off the timeline (a stray stamp) is skipped; a second one that follows
            # it confirms the new timeline: back in time (a bag loop, a clock reset) restarts
            # the hand state and the estimate, forward (a pause) goes on (the core starts a
            # new episode after episode_gap_s)
            cand, self._stamp_candidate = self._stamp_candidate, stamp
            if cand is None or not 0 < stamp - cand <= gap:
                self.count("stamp_jumps")
                self.warn(f"keypoint stamp {'went back' if stamp < last else 'jumped'} by {abs(stamp - last) * 1e-9:.3f} s: "
                          "frame skipped until the next one confirms the new timeline")
                return
            if stamp < last:
                self.estimator.reset()
                self.tracker.reset()
                self._followed_seen_ns = None
                self._holder_candidate = self._last_switch_ns = None
                self.get_logger().info("keypoint stamps went back (a bag loop?): hand state and estimate restart")
        self._stamp_candidate = None
        self._last_stamp_ns = stamp
        kp = self._select_person(frame, msg.header.stamp)
        if kp is None:
            self.estimator.update(None)
            return
        self._followed_seen_ns = stamp
        physics_hands = str(self.p("hand_source")) == "physics"
        palms = self._physics_palms(stamp) if physics_hands else None
        if palms is not None:
            self.count("hands_from_physics")
        elif physics_hands and self._hand_kin is not None and "js" in self._latest:
            # the person's physics state exists but not for this frame (dropped by the physics
            # node, or too old): skip it rather than mix in keypoint hands, whose world pose
            # depends on this node's camera parameters (without the URDF there are no physics
            # hands at all: the keypoints are then the one source)
            self.count("no_hands")
            self.warn("no fresh physics joint state for this frame; frame skipped")
            self.estimator.update(None)
            return
        else:
            if kp.xyz_cam_m is None:
                self.count("no_xyz")
                self.warn("no hands: no fresh physics state and the keypoints carry no absolute x, y, z "
                          "(no intrinsics at the keypoint node); frame skipped")
                return
            T_wc = self.camera_pose(self._tf_buffer, self.T_world_cam, frame.frame_id, msg.header.stamp)
            if T_wc is None:
                self.estimator.update(None)
                return
            if physics_hands:
                self.count("hands_from_keypoints")
            X_w = kp.xyz_cam_m @ T_wc[:3, :3].T + T_wc[:3, 3]
            palms = palm_points(X_w, kp.confidence)
        obj = self._fresh("object", stamp)
        if obj is None:
            self.count("no_object")
        hs = self.tracker.update(stamp * 1e-9, palms, obj)
        for ev in hs.events:
            self.count("grasps" if ev.startswith("grasp") else "releases")
            self.get_logger().info(f"{self.p('object_name')}: {ev}")
        self.last_hands = hs.holding
        com, bos = self._fresh("com", stamp), self._fresh("bos", stamp)
        if com is None or bos is None:
            self.estimator.update(None)
            if hs.carried:
                self.count("no_body")
                self.warn("carried object but no fresh CoM / support polygon from the physics stage; no estimate")
            return
        if hs.carried and obj is None:
            self.estimator.update(None)  # the object missed this frame: a gap in the hold (episode_gap_s)
            return
        feet = self._fresh("feet", stamp)
        if not self._feet_in_view(kp):
            # the feet are the landmark model's guess (an upper-body view, behind a table): no
            # balance cue and no CoP calibration from them this frame (empty BoS, no sole points)
            bos, feet = None, None
            self.count("no_foot_observed")
            self.warn("no foot observed (out of the image or not confident): no balance cue from this frame")
        # every frame with body data: not carried ones calibrate the CoP reference
        est = self.estimator.update(self._mass_frame(stamp, com, obj, bos, hs.holding, self._fresh("cop", stamp),
                                                     self._fresh("grf", stamp), feet),
                                    hs.carried)
        if self.estimator.implausible_inputs > self._implausible_seen:
            self.count("implausible_inputs", self.estimator.implausible_inputs - self._implausible_seen)
            self._implausible_seen = self.estimator.implausible_inputs
            self.warn(f"implausible input left out of a frame ({self.estimator.last_implausible}: too far from "
                      "the body CoM, or a GRF outside the plausible range)")
        if est is None:
            return
        inertia, cloud = estimate_to_msgs(est, stamp, str(self.p("world_frame")), kp.person_id)
        self.pub_inertia.publish(inertia)
        self.pub_estimate.publish(cloud)
        self.last_estimate = est
        self.count("estimates")
        self._lat_ms.append((time.perf_counter() - t0) * 1e3)

    def _select_person(self, frame, ros_stamp):
        """The person of keypoint frame ``frame`` whose hands and body the estimator follows:
        ``person_id``, else the followed one (:meth:`_holder_switch`, the absence rule of
        ``follow_switch_after_s``); a change of person resets the estimate and moves the body
        subscriptions. None: the frame is skipped (counted ``no_person`` / ``followed_absent``)."""
        pid = str(self.p("person_id"))
        stamp = frame.stamp_ns
        valid = self.valid_persons(frame.persons)  # malformed persons: counted bad_person, skipped
        persons = [p for p in valid if p.person_id == (pid or self._followed)]
        holder = None if pid else self._holder_switch(valid, frame.frame_id, ros_stamp, stamp)
        if holder is not None:
            persons = [holder]
        elif not persons and not pid and valid:
            # the followed person is not in this frame: another one is followed only once it has
            # been missing for follow_switch_after_s (a one-frame id flicker of the tracker must
            # not end the estimate)
            gone_s = (math.inf if self._followed_seen_ns is None or not self._followed
                      else (stamp - self._followed_seen_ns) * 1e-9)
            if gone_s < float(self.p("follow_switch_after_s")):
                self.count("followed_absent")
                self.warn(f"followed person {self._followed} not in this frame (others: "
                          f"{' '.join(p.person_id for p in valid)}); frame skipped", key="followed_absent")
                return None
            persons = valid
        if not persons:
            self.count("no_person")
            return None
        kp = persons[0]
        if kp.person_id != self._followed:  # another person: its own body inputs, a new estimate
            if self._followed:
                self.count("person_switches")
                why = "nearer the object" if holder is not None else "not in the frames"
                self.warn(f"following person {kp.person_id} instead of {self._followed} ({why}): estimate "
                          "restarted", key="person_switches")
            self._followed = kp.person_id
            self._holder_candidate = None
            self._last_switch_ns = stamp
            self.estimator.reset()
            self.tracker.reset()
            self._follow_body(pid or kp.person_id)
        self._followed_seen_ns = stamp
        return kp

    def _holder_switch(self, valid, frame_id: str, ros_stamp, stamp_ns: int):
        """``follow_holder``: the person to follow instead of the followed one, which holds
        nothing and is in this frame, because a palm of that person has been within
        ``grasp_distance_m`` + ``holder_margin_m`` of the object and nearer than the followed
        person's palms by ``holder_margin_m`` for ``holder_switch_after_s`` (keypoint palms of
        both, in the world frame), and the last switch is ``follow_switch_after_s`` ago; None
        = no switch (also without the object pose, the keypoints' x, y, z or the camera pose;
        the followed person's palms out of view count as far: the other must still be at the
        object)."""
        if (not bool(self.p("follow_holder")) or self.tracker.holding.any() or len(valid) < 2
                or (self._last_switch_ns is not None
                    and (stamp_ns - self._last_switch_ns) * 1e-9 < float(self.p("follow_switch_after_s")))):
            self._holder_candidate = None
            return None
        obj = self._fresh("object", stamp_ns)
        T_wc = None
        if obj is not None and any(p.person_id == self._followed for p in valid) and all(
                p.xyz_cam_m is not None for p in valid):
            try:  # the latest transform, no wait (no transform: no switch, the frame goes on)
                T_wc = self.T_world_cam if self._tf_buffer is None else self.lookup_pose(
                    self._tf_buffer, str(self.p("world_frame")), frame_id, ros_stamp, 0.0)
            except TransformUnavailable:
                T_wc = None
        if T_wc is None:
            self._holder_candidate = None
            return None
        dist = {p.person_id: self.tracker.nearest_palm_m(
            palm_points(p.xyz_cam_m @ T_wc[:3, :3].T + T_wc[:3, 3], p.confidence), obj) for p in valid}
        best = min(valid, key=lambda p: dist[p.person_id])
        margin = float(self.p("holder_margin_m"))
        if not (dist[best.person_id] <= float(self.p("grasp_distance_m")) + margin
                and dist[best.person_id] < dist[self._followed] - margin):
            self._holder_candidate = None
            return None
        if self._holder_candidate is None or self._holder_candidate[0] != best.person_id:
            self._holder_candidate = (best.person_id, stamp_ns)
        if (stamp_ns - self._holder_candidate[1]) * 1e-9 < float(self.p("holder_switch_after_s")) - 1e-9:
            return None
        return best

    def _feet_in_view(self, kp) -> bool:
        """Whether either foot of the person's keypoints ``kp`` is observed: a heel or foot
        index landmark with confidence >= SOLE_MIN_CONFIDENCE (and inside the image when
        CameraInfo is known, object_source aruco), :func:`mocap_nodes.core.landmarks.feet_observed`."""
        intr = self.intrinsics
        size = None if intr is None else (intr.width, intr.height)
        return bool(feet_observed(sole_points_observed(kp.confidence, kp.uv_px, size)).any())

    @staticmethod
    def _mass_frame(stamp_ns: int, com: PointStamped, obj, bos: Optional[PolygonStamped], holding, cop=None,
                    grf=None, feet=None) -> MassFrame:
        """``bos`` None = no base of support (no balance cue this frame)."""
        pts = [] if bos is None else [[p.x, p.y] for p in bos.polygon.points]
        return MassFrame(stamp_ns * 1e-9, [com.point.x, com.point.y, com.point.z], obj,
                         np.array(pts, float).reshape(-1, 2), holding,
                         None if cop is None else [cop.point.x, cop.point.y, cop.point.z],
                         None if grf is None else float(grf.wrench.force.z), feet)

    # -- diagnostics ---------------------------------------------------------------------------
    def diagnostics_values(self):
        c = self.counters
        level, message = DiagnosticStatus.OK, "ok"
        problems = self.recent_problems()
        if problems:
            level, message = DiagnosticStatus.WARN, problems
        elif c["no_body"]:
            level, message = DiagnosticStatus.WARN, "object carried without CoM / support polygon input"
        elif c["bad_camera_info"]:
            level, message = DiagnosticStatus.WARN, (f"{c['bad_camera_info']} camera_info messages or image sizes "
                                                     "unusable for ArUco")
        e = self.last_estimate
        values = {"holding_left": str(bool(self.last_hands[0])), "holding_right": str(bool(self.last_hands[1])),
                  "carried": str(self.estimator.holding),
                  "last_mass_kg": "" if e is None else f"{e.mass_kg:.3f}",
                  "last_interval_kg": "" if e is None else f"{e.interval_kg[0]:.3f}..{e.interval_kg[1]:.3f}",
                  "last_class": "" if e is None else e.mass_class,
                  "latency_ms": f"{float(np.mean(self._lat_ms)) if self._lat_ms else 0.0:.3f}"}
        return level, message, values


def main(args=None) -> int:
    return run_node(MassCueNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
