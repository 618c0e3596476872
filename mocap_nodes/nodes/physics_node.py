"""physics_node: keypoints (+ foot contacts) -> kinematic fit, PhysCap physics, GRF, torques.

Runs :class:`mocap_nodes.core.pipeline.MocapPipeline` (Stage I kinematic fit, Stage III
physics) on every keypoint frame. Subscribes:

* ``keypoints_topic`` (default ``/mocap/keypoints``, sensor_msgs/PointCloud2, the keypoint
  wire format) and ``camera_info_topic`` (sensor_msgs/CameraInfo; without it nothing can be
  fitted: frames are counted as ``no_camera_info``);
* per tracked person ``<bodies_prefix>/<id>/foot_contacts`` (the contact node's Stage II
  output), paired with the keypoints by stamp: a frame waits at most ``contact_wait_s`` for
  the matching contact message; without one (no contact node running, or late) the
  geometric rule on the kinematic fit is used (counted as ``pipeline_geometric_contacts``);
  once a person has had contact messages, a frame without one first reuses the last one for
  up to ``contact_hold_s`` (``contact_hold_stationary_s`` for a person standing still;
  ``pipeline_contacts_held``), and such frames' ``physics_status`` is WARN
  (``contacts_interrupted``);
* with ``scene_input`` (default on), per person the scene-contact node's
  ``<bodies_prefix>/<id>/scene_body_contacts`` (its non-foot body points in contact with a
  supporting surface, scene normal z >= ``scene_support_min_normal_z``, become extra contact
  points of Stage III, so a seat carries a sitter) and
  ``<bodies_prefix>/<id>/scene_correction`` (its contact-guided root translation correction,
  added to the kinematic root) and its body scale estimate: the physics body keeps
  ``subject_height_m`` until, with ``scene_scale_adopt``, the scale estimates have
  been stable for ``scene_scale_frames`` messages and differ by more than
  ``scene_scale_tolerance``: then the person's body model is rebuilt at that scale (fit and
  physics restart, ``urdf`` re-published; counted as ``pipeline_subject_changes``; a scale
  whose stature the body model refuses is not adopted, counted ``scene_scale_rejected``). The latest message of each is used while it is at most
  ``scene_max_age_s`` from the frame stamp (older: ``scene_stale``); nothing is waited for.
  Both nodes must share ``world_frame`` / the camera pose.
* ``held_object_topics`` (default the mass node's ``/mocap/mass/object/estimate``): mass
  estimates of held objects (:mod:`mocap_nodes.ros_io.mass`; their ``person`` and
  ``hands``). With ``held_object_load`` (default on) a fresh estimate (at most
  ``held_object_max_age_s`` from the frame stamp or since it arrived; the mass node
  publishes only while the object is carried) puts the object's weight on that person's holding hands in Stage III
  (:func:`mocap_nodes.core.physics.held_object_load`): the soles carry it, the joint torques
  hold it, and the lean prior does not learn meanwhile. The published CoM stays the body's.

Publishes per person under ``<bodies_prefix>/<id>/`` (every output carries the image stamp):
``joint_states`` (physics; effort = joint torque [N m]), ``joint_states_kinematic``,
``root_pose`` (PoseStamped of ``body_<id>`` in the world, physics state), ``root_pose_kinematic``
(the same of the Stage I fit), ``root_twist`` / ``root_twist_kinematic`` (TwistStamped: the
root's velocity in ``body_<id>``), ``physics_status`` (DiagnosticArray per frame: balanced,
solver status, fallback, :func:`mocap_nodes.ros_io.physics.physics_status_msg`),
``left_foot_wrench`` / ``right_foot_wrench`` (WrenchStamped in the foot link frames),
``contacts`` (PointCloud2 of the sole points with forces, world frame), ``scene_contact_forces``
(PointCloud2 of the scene contact points with forces), ``com`` and ``cop``
(PointStamped, world), ``base_of_support`` (PolygonStamped), ``root_residual``
(WrenchStamped, the root's virtual force in ``body_<id>``), ``urdf`` (std_msgs/String,
transient local, once per person and again whenever its body is rebuilt: scene scale,
``fit.calibrate_bone_lengths``; with ``robot_state_publisher_node`` the rebuilt URDF is also
set as that node's ``robot_description`` through its parameter service, without waiting:
``robot_description_updates`` / ``robot_description_update_failed``); ``/mocap/markers`` (MarkerArray, only when subscribed);
``/diagnostics``. A frame's messages are built only for the topics that have subscribers
(a message published to none would be lost anyway; ``root_pose`` always when TF is on).
Frames: ``world_frame`` (z up, floor z = 0) with the camera at ``T_world_cam``. With ``publish_tf`` and an importable ``tf2_ros`` (full ROS 2 installs) the
root pose also goes to ``/tf`` as ``world_frame -> body_<id>`` (the URDF's root link, so
robot_state_publisher + RViz's RobotModel show the body), and the camera pose used for the
frame as ``world_frame -> <the images' frame_id>`` (the keypoints' frame); ``tf2_ros`` is
not a pip wheel, so without it nothing goes to /tf (logged once; ``root_pose`` carries the
same pose).

Frames whose feet the camera does not see (no heel or foot index landmark with confidence >=
``fit.floor_min_confidence`` inside the image: an upper-body view) are WARN in
``physics_status`` (``feet_observed`` none, counted ``no_foot_observed``); after
``unobserved_feet_passthrough_s`` of them the kinematic fit is passed through without forces
(:class:`~mocap_nodes.core.pipeline.PipelineConfig`). Frames simulated with the geometric
contact rule (no contact node estimate) are WARN too (``geometric_contact_frames``).
``/diagnostics`` also carries per person ``<id>_fit_reprojection_px`` (median of the recent
fits' reprojection errors) and ``<id>_fit_input_scale``, where a wrong camera pose or
subject height shows.

Heavy work is off the callbacks: keypoint frames go to a small queue (older frames beyond
``queue_size`` are dropped and counted), a worker thread runs the pipeline. Frames that
come before the very first camera_info wait for it (at most 0.5 s after the first frame,
:meth:`~mocap_nodes.nodes.base.MocapNode.wait_first_camera_info`). Bad input
(malformed clouds, NaN, stamps going backwards, time jumps, QP failures) is counted and
handled by the core's documented fallbacks; the node never raises out of a callback. A
person with incomplete keypoints is left out of its frame (``bad_person``), the others go
on. Persons the pipeline has forgotten (unseen for ``forget_after_s``) release their topics
and state (``persons_released``), after a last ``physics_status`` of level STALE ("person
forgotten"); at most ``max_persons`` are tracked at once (a new one
takes the place of the one seen longest ago).
"""
from __future__ import annotations

import dataclasses
import math
import time
import typing
from collections import deque
from typing import Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, PolygonStamped, PoseStamped, TwistStamped, WrenchStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, PointCloud2
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from mocap_nodes.core.errors import MocapError, ParameterError
from mocap_nodes.core.ground_plane import GroundPlane
from mocap_nodes.core.kinematic_fit import FitParams
from mocap_nodes.core.physics import PhysicsParams, held_object_load
from mocap_nodes.core.pipeline import FEET_UNOBSERVED_STATUS, MocapPipeline, PersonState, PipelineConfig, SceneInput
from mocap_nodes.launch_config import GROUND_MODES as NODE_GROUND_MODES  # the pipeline's and tf
from mocap_nodes.ros_io.contacts import msg_to_contact_estimate
from mocap_nodes.ros_io.stamps import ns_to_stamp, stamp_to_ns
from mocap_nodes.ros_io.topics import BODIES_PREFIX, EXAMPLE_PERSON_ID, person_topic
from mocap_nodes.ros_io.keypoints import DEFAULT_TOPIC
from mocap_nodes.ros_io.mass import estimate_from_msg
from mocap_nodes.ros_io.physics import (MARKERS_TOPIC, PersonMessageEncoder, camera_transform_msg,
                                        physics_forgotten_msg, physics_skipped_msg, root_transform_msg,
                                        scene_contacts_from_cloud, simulated_with_geometric_rule)
from mocap_nodes.ros_io.scene import msg_to_body_contacts, msg_to_correction

from .base import MocapNode, run_node
from .params import field_summaries

NODE_NAME = "physics_node"


#: the ROS value of an Optional stage field for None (the "unset" rule its docstring gives),
#: since a ROS parameter cannot hold None
UNSET = -1.0


def _optional_fields(cls) -> set[str]:
    """Names of the dataclass fields annotated ``Optional[...]`` (None is a valid value)."""
    hints = typing.get_type_hints(cls)
    return {name for name, hint in hints.items() if type(None) in typing.get_args(hint)}


def _stage_parameters(prefix: str, cls, doc: str) -> dict:
    """``<prefix>.<field>`` parameters for every field of a stage dataclass, each described
    by the first sentence of its entry in the dataclass docstring (which documents value,
    unit and source of each default; the rest there and in docs/). ``Optional`` fields take
    :data:`UNSET` (-1.0) for None; tuples are lists."""
    out = {}
    summaries = field_summaries(cls)
    optional = _optional_fields(cls)
    for f in dataclasses.fields(cls):
        default = f.default
        text = summaries.get(f.name, f"{doc}.{f.name}")
        more = f"{UNSET:g} = None; more: {doc} docstring" if f.name in optional else f"more: {doc} docstring"
        if default is None:
            default = UNSET
        elif isinstance(default, tuple):
            default = [x if isinstance(x, str) else float(x) for x in default]
        elif not isinstance(default, (bool, int, float, str)):
            raise TypeError(f"{doc}.{f.name}: no ROS parameter type for default {default!r}")
        out[f"{prefix}.{f.name}"] = (default, f"{text} ({more})")
    return out


def _stage_values(node: "MocapNode", prefix: str, cls) -> dict:
    """The dataclass keyword arguments from the node's ``<prefix>.*`` parameters (the inverse
    of :func:`_stage_parameters`; the dataclass validates the values)."""
    out = {}
    optional = _optional_fields(cls)
    for f in dataclasses.fields(cls):
        value = node.p(f"{prefix}.{f.name}")
        if f.name in optional and value == UNSET:
            value = None
        elif isinstance(f.default, tuple):
            value = tuple(value)
        out[f.name] = value
    return out


# name -> (default, description). Must equal config/physics.yaml (a test checks).
PARAMETERS: dict[str, tuple[object, str]] = {
    "subject_height_m": (1.70, "stature of the tracked persons [m] (body model parameter)"),
    "subject_mass_kg": (70.0, "body mass of the tracked persons [kg] (body model parameter)"),
    "ground_mode": ("height_pitch", "camera pose in the world: height_pitch (camera_height_m/pitch/roll; a set "
                                    "T_world_cam makes it transform, as the other nodes read it), "
                                    "transform (T_world_cam), auto (estimate the floor from stance feet) or tf "
                                    "(a moving camera: world_frame <- the keypoints' frame_id looked up in TF for "
                                    "every frame; world_frame's xy-plane must be the floor; needs tf2_ros)"),
    "tf_timeout_s": (0.05, "ground_mode tf: how long a frame waits for its camera transform; without one it is "
                           "skipped (camera_tf_unavailable) [s]"),
    "camera_height_m": (1.3, "height of the camera above the floor [m] (height_pitch, and auto's start)"),
    "camera_pitch_rad": (0.0, "downward tilt of the optical axis [rad] (height_pitch)"),
    "camera_roll_rad": (0.0, "roll of the camera about its optical axis [rad] (height_pitch)"),
    "T_world_cam": ([0.0], "camera pose in the world, 16 numbers row-major (ground_mode transform; set, it makes "
                           "height_pitch transform); [0.0] = unset"),
    "world_frame": ("mocap_world", "frame_id of world-frame outputs (z up, floor at z = 0)"),
    "keypoints_topic": (DEFAULT_TOPIC, "input keypoint PointCloud2 topic"),
    "camera_info_topic": ("/camera/camera_info", "input CameraInfo topic"),
    "bodies_prefix": (BODIES_PREFIX, "REP-155 namespace of the per-person topics"),
    "contact_wait_s": (0.05, "how long a frame waits for its matching foot_contacts message [s]"),
    "contact_warmup_s": (0.5, "after a person appears (or its fit restarts), until its first valid foot_contacts "
                              "(the contact node fills its window), pass the kinematic fit through for at most "
                              "this long instead of simulating with the geometric rule [s]; 0 = off"),
    "contact_hold_s": (0.5, "a frame without foot_contacts after the person has had them (the stream interrupted) "
                            "reuses the last ones while at most this old, then the geometric rule; either way "
                            "physics_status is WARN (contacts_interrupted) [s]; 0 = off"),
    "contact_hold_stationary_s": (5.0, "the same while the last foot_contacts said the person stands still and "
                                       "the fitted root stays within 5 cm of where it was then [s]"),
    "unobserved_feet_passthrough_s": (0.2, "once no foot of a person has been observed (heel / foot index "
                                           "confidence < 0.5 or outside the image: an upper-body view) for this "
                                           "long, pass the kinematic fit through without forces until one has "
                                           "been for as long (physics_status WARN either way; frames with scene "
                                           "support contacts are simulated) [s]; < 0 = always simulate on the "
                                           "guessed legs"),
    "max_persons": (16, "persons tracked at once (1..64); a new one beyond takes the place of the one seen "
                        "longest ago (pipeline_evicted), or is skipped when all are in its frame "
                        "(pipeline_too_many_persons, warned)"),
    "forget_after_s": (5.0, "a person unseen for this long (stamp time, either direction: a bag loop; and missing "
                            "from 3 frames) is forgotten: state and topics released [s]"),
    "scene_input": (True, "use <id>/scene_body_contacts and <id>/scene_correction of the scene-contact node"),
    "scene_max_age_s": (0.2, "scene messages further than this from the frame stamp are not used [s]"),
    "scene_contacts_per_link": (4, "at most this many scene contact points per body link (highest probability)"),
    "scene_scale_adopt": (True, "rebuild a person's body model at the scene node's scale estimate once it is "
                                "stable (both nodes must use the same subject_height_m)"),
    "scene_scale_tolerance": (0.03, "relative scale change that triggers the rebuild"),
    "scene_scale_frames": (30, "number of consecutive scale estimates within 1 % needed to adopt one"),
    "scene_support_min_normal_z": (0.7, "scene contacts are used only where the scene normal's world z is at least "
                                        "this (0.7: seats, table tops; -1: also walls)"),
    "queue_size": (3, "keypoint frames waiting for processing; older ones are dropped (counted)"),
    "publish_markers": (True, "publish /mocap/markers (only while somebody subscribes)"),
    "publish_tf": (True, "broadcast world_frame -> body_<id> (the physics root pose) and world_frame -> the "
                         "images' camera frame on /tf when tf2_ros imports (full ROS 2 installs; not a pip "
                         "wheel: then logged once, root_pose only)"),
    "held_object_topics": (["/mocap/mass/object/estimate"], "mass estimate clouds of held objects (mass_cue_node's "
                                                            "<output_prefix>/<object>/estimate); [''] = none"),
    "held_object_load": (True, "put a held object's estimated weight on its holder's hands in Stage III"),
    "held_object_max_age_s": (0.2, "a held-object estimate is used while it is at most this far from the frame "
                                   "stamp or this long since it arrived (wall time) [s]: the load ends this long "
                                   "after the mass node stops publishing (put down)"),
    "robot_state_publisher_node": ("", "when a person's body is rebuilt (scene scale, fit.calibrate_bone_lengths), "
                                       "set the new URDF as robot_description of this node ({id} = the person id; "
                                       "e.g. robot_state_publisher_{id}, what the launch file's rsp_person_id starts) "
                                       "through its set_parameters service, so that its TF follows the new body; "
                                       "'' = off"),
    "diagnostics_period": (1.0, "period of /diagnostics messages [s]"),
    "log_throttle_sec": (5.0, "minimum interval between repeated warnings of one kind [s]"),
}
PARAMETERS.update(_stage_parameters("fit", FitParams, "FitParams"))
PARAMETERS.update(_stage_parameters("physics", PhysicsParams, "PhysicsParams"))

_LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
_RESULTS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: pipeline counters whose increase is also warned (they are all in the diagnostics)
_WARNED_PIPELINE_COUNTERS = {
    "stamp_backwards": "stamp not after the person's previous one again (a bag loop, a clock reset): fit "
                       "restarted",
    "stamp_ahead": "a keypoint frame stamped more than physics.max_gap_s after the stream's previous one (a clock "
                   "glitch or a paused camera) was fitted apart: the next frame back on the timeline goes on, one "
                   "after it restarts the persons there",
    "stamp_ahead_new_person": "a person first seen in a keypoint frame stamped far ahead was skipped there; the "
                              "next frame admits it",
    "stamp_out_of_order": "a frame not after the person's previous one (reordered or repeated) was skipped; "
                          "a second one in a row restarts the fit",
    "bad_person": "a person with malformed keypoints (or collapsed to a point) or an invalid id was skipped",
    "duplicate_person": "a person id appeared twice; the second was skipped",
    "bad_contact_input": "a malformed foot contact estimate; the geometric rule was used",
    "contacts_held": "foot contacts missing after the person had them (the contact stream interrupted): the last "
                     "ones were reused (contact_hold_s; physics_status WARN)",
    "too_many_persons": "more new persons in a frame than max_persons leaves room for; the rest were skipped",
    "fit_jumps": "a person's fitted root jumped farther than it can move (another person under its id, e.g. a "
                 "tracker's id swap): fit and physics restarted there (fit.jump_distance_m)",
    "evicted": "max_persons persons tracked: the one seen longest ago was dropped for a new one",
    "scene_correction_refused": "a scene root correction moving the root implausibly far or under the floor "
                                "was not applied",
}
RELEASE_DELAY_S = 1.0  # [s] from a forgotten person's STALE status to the destruction of its topics
RSP_RETRY_S = 1.0     # [s] between attempts to reach a robot_state_publisher that is not (yet) there
RSP_TIMEOUT_S = 5.0   # [s] a set_parameters call without an answer by then counts as failed


class _PersonIO:
    """Publishers of one person (one per output suffix) and its message encoder."""

    SUFFIX_TYPES = {"joint_states": JointState, "joint_states_kinematic": JointState, "root_pose": PoseStamped,
                    "root_pose_kinematic": PoseStamped, "root_twist": TwistStamped,
                    "root_twist_kinematic": TwistStamped, "physics_status": DiagnosticArray,
                    "left_foot_wrench": WrenchStamped, "right_foot_wrench": WrenchStamped,
                    "root_residual": WrenchStamped, "contacts": PointCloud2, "com": PointStamped,
                    "scene_contact_forces": PointCloud2,
                    "cop": PointStamped, "base_of_support": PolygonStamped}

    def __init__(self, node: "PhysicsNode", pid: str, body, fitter):
        def topic(name: str) -> str:
            return person_topic(str(node.p("bodies_prefix")), pid, name)
        self.encoder = PersonMessageEncoder(body, fitter)
        self.pubs = {sfx: node.create_publisher(typ, topic(sfx), _RESULTS) for sfx, typ in self.SUFFIX_TYPES.items()}
        self.urdf = node.create_publisher(String, topic("urdf"), _LATCHED)
        self.urdf.publish(String(data=body.urdf()))
        # the callbacks stop at destroy_subscriptions (the subscriptions themselves go a moment
        # later, on the executor thread: a returning person must not share these messages)
        self.contact_sub = node.create_subscription(
            PointCloud2, topic("foot_contacts"),
            lambda m, pid=pid: self.contact_sub is not None and node._on_contacts(pid, m), _RESULTS)
        self.contacts_seen = False
        self.last_frame = ""  # what Stage III did in the person's last frame (diagnostics)
        self.reproj_px: deque = deque(maxlen=90)  # recent valid fits' mean reprojection errors [px]
        self.input_scale = float("nan")  # the fit's scale of the 3D input (diagnostics)
        self.geometric = False  # the last frame was simulated with the geometric contact rule
        self.balanced: Optional[bool] = None  # its CoM over the base of support (PhysicsResult.balanced)
        self.body = body  # the body the encoder and the published URDF belong to
        # robot_state_publisher_node: the body whose URDF that node has (at start the launch
        # file's, built from the same subject parameters) and the call that updates it
        rsp = str(node.p("robot_state_publisher_node")).replace("{id}", pid)
        self.rsp_name = rsp
        self.rsp_client = node.create_client(SetParameters, f"{rsp}/set_parameters") if rsp else None
        self.rsp_body = body
        self.rsp_call = None       # (future, body it sends, monotonic send time) while waiting
        self.rsp_last_try = -math.inf
        if bool(node.p("scene_input")):
            self.scene_subs = (
                node.create_subscription(PointCloud2, topic("scene_body_contacts"),
                                         lambda m, pid=pid: bool(self.scene_subs) and node._on_scene_contacts(pid, m),
                                         _RESULTS),
                node.create_subscription(JointState, topic("scene_correction"),
                                         lambda m, pid=pid: bool(self.scene_subs)
                                         and node._on_scene_correction(pid, m), _RESULTS))
        else:
            self.scene_subs = ()

    def destroy_subscriptions(self, node: "PhysicsNode") -> None:
        """Stop the person's inputs (at once when it is forgotten: a returning person's new
        subscriptions must not share its messages with these)."""
        node.destroy_soon(self.contact_sub, *self.scene_subs)  # on the executor thread (rclpy race)
        self.contact_sub, self.scene_subs = None, ()

    def destroy(self, node: "PhysicsNode") -> None:
        """Release the person's publishers and subscriptions (the pipeline forgot the person)."""
        node.destroy_soon(*self.pubs.values(), self.urdf, self.rsp_client)
        if self.contact_sub is not None:
            self.destroy_subscriptions(node)


class PhysicsNode(MocapNode):
    """See the module docstring."""

    PROBLEM_COUNTERS = {**MocapNode.PROBLEM_COUNTERS,
                        "no_foot_observed": "person frames without an observed foot (legs guessed: no forces, or "
                                            "guessed ones)",
                        "geometric_contact_frames": "person frames simulated without a foot_contacts estimate "
                                                    "(the geometric rule)"}

    def __init__(self, node_name: str = NODE_NAME, autostart: bool = True, **kwargs) -> None:
        super().__init__(node_name, PARAMETERS, ("received", "processed", "dropped", "bad_input", "errors",
                                                 "no_camera_info", "contacts_received", "contacts_paired",
                                                 "contacts_bad", "fallback_frames", "scene_received",
                                                 "scene_bad", "scene_used", "scene_stale", "held_objects_received",
                                                 "held_objects_bad", "held_object_frames", "held_object_unmatched",
                                                 "persons_released", "bad_person",
                                                 "camera_tf_unavailable",
                                                 "scene_scale_rejected", "robot_description_updates",
                                                 "robot_description_update_failed", "no_foot_observed",
                                                 "geometric_contact_frames"), **kwargs)
        self.pipeline: Optional[MocapPipeline] = None
        self._tf_buffer = None  # ground_mode tf: the camera pose per frame from TF
        self._queue: deque = deque()
        self._contacts: dict = {}          # (pid, stamp_ns) -> ContactEstimate
        self._scene: dict = {}             # pid -> {"contacts"/"correction": (stamp_ns, value)}
        self._scales: dict = {}            # pid -> recent scene scale estimates
        self._scale_used: dict = {}        # pid -> scale of the body model in use
        self._io: dict[str, _PersonIO] = {}
        #: forgotten persons' topics, destroyed once their last (STALE) status had time to go out
        self._closing: list[tuple[float, _PersonIO]] = []
        self._proc_ms: deque = deque(maxlen=200)
        if autostart:
            self.configure()
            self.activate()

    # -- lifecycle ---------------------------------------------------------------------------
    def configure(self) -> None:
        """Validate the parameters and build the pipeline; raises ParameterError on bad ones."""
        fit = FitParams(**_stage_values(self, "fit", FitParams))
        phys = PhysicsParams(**_stage_values(self, "physics", PhysicsParams))
        T_world_cam = self.transform_parameter("T_world_cam")
        self.positive("diagnostics_period", "log_throttle_sec", "queue_size", "tf_timeout_s")
        self._tf_buffer = None
        ground_mode = str(self.p("ground_mode"))
        if ground_mode not in NODE_GROUND_MODES:
            raise ParameterError(f"parameter ground_mode: expected one of {NODE_GROUND_MODES}, got {ground_mode!r}")
        if T_world_cam is not None and ground_mode == "height_pitch":
            # the other nodes take a set T_world_cam over height / pitch (one shared /** section):
            # so does this one, else its world would not be theirs
            ground_mode = "transform"
            self.get_logger().info("T_world_cam is set: ground_mode transform (camera_height_m / pitch / roll unused)")
        elif T_world_cam is not None and ground_mode in ("auto", "tf"):
            self.get_logger().warning(f"T_world_cam is set but not used: ground_mode {ground_mode} "
                                      f"{'estimates the floor' if ground_mode == 'auto' else 'looks the camera up in TF'}")
        if ground_mode == "height_pitch":
            self.warn_assumed_camera_pose()
        if ground_mode == "tf":
            self._tf_buffer = self.require_tf_buffer("ground_mode tf", "use transform, height_pitch or auto here")
            # the pipeline gets every frame's looked-up pose; the height/pitch one only until the first
            ground_mode = "transform"
            T_world_cam = GroundPlane.from_camera_height_pitch(float(self.p("camera_height_m")),
                                                               float(self.p("camera_pitch_rad")),
                                                               float(self.p("camera_roll_rad"))).T_world_cam()
        self.check_topic_prefix("bodies_prefix", person_topic(str(self.p("bodies_prefix")), EXAMPLE_PERSON_ID,
                                                             "joint_states"))
        self.positive("scene_max_age_s", "scene_contacts_per_link", "scene_scale_tolerance", "scene_scale_frames")
        if not float(self.p("contact_wait_s")) >= 0:
            raise ParameterError(f"contact_wait_s: expected >= 0, got {self.p('contact_wait_s')}")
        cfg = PipelineConfig(height_m=float(self.p("subject_height_m")), mass_kg=float(self.p("subject_mass_kg")),
                             ground_mode=ground_mode, T_world_cam=T_world_cam,
                             camera_height_m=float(self.p("camera_height_m")),
                             camera_pitch_rad=float(self.p("camera_pitch_rad")),
                             camera_roll_rad=float(self.p("camera_roll_rad")),
                             contact_warmup_s=float(self.p("contact_warmup_s")),
                             contact_hold_s=float(self.p("contact_hold_s")),
                             contact_hold_stationary_s=float(self.p("contact_hold_stationary_s")), fit=fit, physics=phys,
                             unobserved_feet_passthrough_s=(None if float(self.p("unobserved_feet_passthrough_s")) < 0
                                                            else float(self.p("unobserved_feet_passthrough_s"))),
                             max_persons=int(self.p("max_persons")), forget_after_s=float(self.p("forget_after_s")))
        self.pipeline = MocapPipeline(cfg)
        self.pipeline.warm_up()

    def activate(self) -> None:
        self.create_subscription(PointCloud2, str(self.p("keypoints_topic")), self._on_keypoints, _RESULTS)
        self.subscribe_camera_info(str(self.p("camera_info_topic")))
        self._held: dict = {}   # topic -> (arrival monotonic s, latest estimate: ros_io.mass.estimate_from_msg)
        for topic in [str(t) for t in self.p("held_object_topics") if str(t)]:
            self.create_subscription(PointCloud2, topic, lambda m, t=topic: self._on_held_object(t, m), _RESULTS)
        self.markers_pub = self.create_publisher(MarkerArray, MARKERS_TOPIC, _RESULTS)
        self.tf_broadcaster = self._make_tf_broadcaster()
        self.start_diagnostics(float(self.p("diagnostics_period")))
        self.start_worker(self._run_worker, "physics_worker")

    def _make_tf_broadcaster(self):
        """tf2_ros.TransformBroadcaster on this node, or None (``publish_tf`` off, or no
        tf2_ros: logged once, never an error)."""
        if not bool(self.p("publish_tf")):
            return None
        try:
            import tf2_ros
        except ImportError:
            self.get_logger().info("tf2_ros is not importable (no full ROS 2 install): TF is not published; "
                                   "the root pose is on <id>/root_pose")
            return None
        return tf2_ros.TransformBroadcaster(self)

    # -- callbacks (cheap) -------------------------------------------------------------------
    def _on_keypoints(self, msg: PointCloud2) -> None:
        self.count("received")
        frame = self.decode(self.decode_keypoints, msg, "keypoint message")
        if frame is None:
            return
        self.pipeline.frame_received(frame.stamp_ns)  # frames the queue drops are no stream jump
        self.enqueue_frame(self._queue, frame)

    def _on_contacts(self, pid: str, msg: PointCloud2) -> None:
        est = self.decode(lambda m: msg_to_contact_estimate(m, pid), msg, f"foot_contacts message of {pid}",
                          "contacts_bad")
        if est is None:
            return
        with self._cv:
            self.count("contacts_received")
            self._contacts[(pid, int(est.stamp_ns))] = est
            if len(self._contacts) > 256:  # stale entries of frames already processed: the
                # first to arrive (by stamp, a bag loop's fresh ones would go: they are smaller)
                for k in list(self._contacts)[:128]:
                    self._contacts.pop(k, None)
            io = self._io.get(pid)
            if io is not None:
                io.contacts_seen = True
            self._cv.notify_all()

    def _on_scene_contacts(self, pid: str, msg: PointCloud2) -> None:
        min_z = float(self.p("scene_support_min_normal_z"))
        fields = self.decode(lambda m: scene_contacts_from_cloud(msg_to_body_contacts(m), pid,
                                                                 min_support_normal_z=min_z), msg,
                             f"scene_body_contacts message of {pid}", "scene_bad")
        if fields is not None:
            self._store_scene(pid, "contacts", msg, fields)

    def _on_scene_correction(self, pid: str, msg: JointState) -> None:
        out = self.decode(msg_to_correction, msg, f"scene_correction message of {pid}", "scene_bad")
        if out is not None:
            corr, scale = out
            self._store_scene(pid, "correction", msg, corr)
            with self._cv:  # (msg_to_correction: a finite scale > 0)
                if pid not in self._io:
                    return
                self._scales.setdefault(pid, deque(maxlen=int(self.p("scene_scale_frames")))).append(float(scale))

    def _store_scene(self, pid: str, kind: str, msg, value) -> None:
        stamp_ns = stamp_to_ns(msg.header.stamp)
        with self._cv:
            if pid not in self._io:  # a late message of a forgotten person
                return
            self.count("scene_received")
            self._scene.setdefault(pid, {})[kind] = (stamp_ns, value)

    def _on_held_object(self, topic: str, msg: PointCloud2) -> None:
        est = self.decode(estimate_from_msg, msg, f"held-object estimate on {topic}", "held_objects_bad")
        if est is None:
            return
        if not (math.isfinite(est["mass_kg"]) and est["mass_kg"] >= 0.0):
            self.count("held_objects_bad")
            self.warn(f"dropped a held-object estimate on {topic}: mass {est['mass_kg']}")
            return
        with self._cv:
            self.count("held_objects_received")
            self._held[topic] = (time.monotonic(), est)

    def _hand_loads_for(self, frame) -> dict:
        """{pid: (2, 3) hand forces [N, world]} of the fresh held-object estimates (caller holds the lock)."""
        if not bool(self.p("held_object_load")) or not self._held:
            return {}
        max_age_ns = float(self.p("held_object_max_age_s")) * 1e9
        out: dict = {}
        present = {p.person_id for p in frame.persons}
        now = time.monotonic()
        for t_rx, est in self._held.values():
            pid = est["person"] or (next(iter(present)) if len(present) == 1 else "")
            # fresh: near the frame's stamp, or just received (a replay this node runs behind)
            fresh = abs(frame.stamp_ns - est["stamp_ns"]) <= max_age_ns or now - t_rx <= max_age_ns * 1e-9
            if not (fresh and any(est["hands"])):
                continue
            if pid in present:
                out[pid] = out.get(pid, 0.0) + held_object_load(est["mass_kg"], est["hands"])  # world z up
            elif present:  # its holder is not in this frame (another id, or several persons and none named)
                self.count("held_object_unmatched")
                self.warn(f"a held-object estimate names holder {est['person'] or '(none)'}, who is not "
                          f"in this frame (persons: {' '.join(sorted(present)) or 'none'}): its load is not "
                          "applied", key="held_object_unmatched")
        return out

    def _scene_for(self, frame) -> dict:
        """{pid: SceneInput} of the fresh scene messages for this frame (caller holds the lock)."""
        out = {}
        max_age_ns = float(self.p("scene_max_age_s")) * 1e9
        for kp in frame.persons:
            entry = self._scene.get(kp.person_id)
            if not entry:
                continue
            fresh = {}
            for kind, (stamp_ns, value) in entry.items():
                if abs(frame.stamp_ns - stamp_ns) <= max_age_ns:
                    fresh[kind] = value
                else:
                    self.count("scene_stale")
            if fresh:
                self.count("scene_used")
                out[kp.person_id] = SceneInput(root_correction_world_m=fresh.get("correction"),
                                               scale_ratio=self._scale_used.get(kp.person_id, 1.0),
                                               max_per_link=int(self.p("scene_contacts_per_link")),
                                               **fresh.get("contacts", {}))
        return out

    # -- worker ------------------------------------------------------------------------------
    def _run_worker(self) -> None:
        while True:
            with self._cv:
                got = self.next_frame(self._queue)
                if got is None:  # stopping (a frame held for camera_info goes)
                    return
                frame, t_rx = got
                # pair with the contact node's output: wait (bounded) for persons whose
                # contact stream exists
                deadline = t_rx + float(self.p("contact_wait_s"))
                while not self._stop:
                    waiting = [p.person_id for p in frame.persons
                               if p.person_id in self._io and self._io[p.person_id].contacts_seen
                               and (p.person_id, frame.stamp_ns) not in self._contacts]
                    left = deadline - time.monotonic()
                    if not waiting or left <= 0:
                        break
                    self._cv.wait(timeout=left)
                contacts = {p.person_id: self._contacts.pop((p.person_id, frame.stamp_ns))
                            for p in frame.persons if (p.person_id, frame.stamp_ns) in self._contacts}
                scene = self._scene_for(frame)
                loads = self._hand_loads_for(frame)
            self.guarded("a keypoint frame", self._process, frame, contacts, scene, loads)

    def _process(self, frame, contacts: dict, scene: Optional[dict] = None, loads: Optional[dict] = None) -> None:
        intr = self.intrinsics
        if intr is None:
            self.count("no_camera_info")
            self.warn(f"{self.no_intrinsics_reason()}: cannot fit metric poses, frame skipped")
            return
        t0 = time.perf_counter()
        if bool(self.p("scene_scale_adopt")):
            self._adopt_scales(frame)
        self.count("contacts_paired", len(contacts))
        if loads:
            self.count("held_object_frames")
        T_world_cam = None
        if self._tf_buffer is not None:  # ground_mode tf: this frame's camera pose
            T_world_cam = self.camera_pose(self._tf_buffer, None, frame.frame_id, ns_to_stamp(frame.stamp_ns))
            if T_world_cam is None:
                return  # counted camera_tf_unavailable
        before = {k: self.pipeline.counters[k] for k in _WARNED_PIPELINE_COUNTERS}
        out = self.pipeline.process(frame, intr, contacts, scene, loads, T_world_cam)
        for k, what in _WARNED_PIPELINE_COUNTERS.items():
            if self.pipeline.counters[k] > before[k]:
                self.warn(f"keypoint frame {frame.stamp_ns}: {what} (pipeline_{k})", key=k)
        self._release_forgotten(frame.stamp_ns)
        for pid, (kind, why) in out.skipped.items():
            if kind == "bad_person":
                self.count("bad_person")  # /diagnostics WARN while recent (recent_problems)
                self.warn(f"person {pid}: skipped in frame {frame.stamp_ns}: {why}", key="skipped_person")
            io = self._io.get(pid)
            if io is not None and kind != "stamp_out_of_order":  # that one is a repeat: no news
                io.last_frame = f"skipped: {why}"
                io.pubs["physics_status"].publish(physics_skipped_msg(frame.stamp_ns, pid, why))
        for st in out.persons:
            io = self._io.get(st.person_id)
            if io is None:
                io = _PersonIO(self, st.person_id, self.pipeline.body_for(st.person_id),
                               self.pipeline.persons[st.person_id].fitter)
                with self._cv:
                    self._io[st.person_id] = io
            self._publish_person(io, st)
        if out.persons and self.tf_broadcaster is not None and frame.frame_id and self._tf_buffer is None:
            # the camera pose the frame was fitted with (fixed, or the floor estimate's)
            self.tf_broadcaster.sendTransform(camera_transform_msg(
                int(frame.stamp_ns), str(self.p("world_frame")), frame.frame_id, out.persons[0].T_world_cam))
        self.count("processed")
        self._proc_ms.append((time.perf_counter() - t0) * 1e3)

    def _release_forgotten(self, stamp_ns: int) -> None:
        """Free the topics and scene state of the persons the pipeline has forgotten (unseen
        for ``forget_after_s``): ids are not reused, so a long-running node would otherwise
        keep the publishers and subscriptions of every person it has ever seen. Each one's
        last ``physics_status`` (stamped ``stamp_ns``, the frame that forgot it) is level
        STALE, "person forgotten", so a subscriber knows the topics end; the publishers are
        destroyed :data:`RELEASE_DELAY_S` later (destroyed at once, the status was lost between
        processes for up to 19 of 20 topics)."""
        now = time.monotonic()
        due = [io for t, io in self._closing if t <= now]
        self._closing = [(t, io) for t, io in self._closing if t > now]
        for io in due:
            io.destroy(self)
        gone = [pid for pid in self._io if pid not in self.pipeline.persons]
        for pid in gone:
            with self._cv:
                io = self._io.pop(pid)
                for table in (self._scene, self._scales, self._scale_used):
                    table.pop(pid, None)
                for key in [k for k in self._contacts if k[0] == pid]:
                    self._contacts.pop(key)
            pub = io.pubs.get("physics_status")
            if pub is not None:
                pub.publish(physics_forgotten_msg(stamp_ns, pid, f"unseen for forget_after_s "
                                                  f"{self.p('forget_after_s')} s, or evicted for a new person "
                                                  "beyond max_persons"))
            io.destroy_subscriptions(self)  # the publishers wait for the STALE status to go out
            self._closing.append((now + RELEASE_DELAY_S, io))
            self.count("persons_released")

    def _adopt_scales(self, frame) -> None:
        """Rebuild a person's body at the scene node's scale once its estimates are stable."""
        for kp in frame.persons:
            pid = kp.person_id
            with self._cv:
                hist = list(self._scales.get(pid, ()))
            if len(hist) < int(self.p("scene_scale_frames")) or max(hist) - min(hist) > 0.01 * max(hist):
                continue
            s = float(np.median(hist))
            if abs(s / self._scale_used.get(pid, 1.0) - 1.0) <= float(self.p("scene_scale_tolerance")):
                continue
            height = s * float(self.p("subject_height_m"))
            try:
                self.pipeline.set_subject(pid, height)
            except MocapError as exc:
                # an implausible scale (stature outside the body model's range): keep the
                # body; the estimates must settle anew before the next attempt
                with self._cv:
                    self._scales.pop(pid, None)
                self.count("scene_scale_rejected")
                self.warn(f"{pid}: scene scale {s:.3f} not adopted ({exc})")
                continue
            self._scale_used[pid] = s
            self.get_logger().info(f"{pid}: body model rebuilt at the scene scale {s:.3f} "
                                   f"(stature {height:.3f} m)")

    def _publish_person(self, io: _PersonIO, st: PersonState) -> None:
        body = self.pipeline.body_for(st.person_id)
        if body is not io.body:  # rebuilt (scene scale, bone-length calibration): new encoder + URDF
            if body.params.proportions != io.body.params.proportions:
                self.get_logger().info(f"{st.person_id}: body model rebuilt with the calibrated proportions "
                                       + ", ".join(f"{k} {v:.3f}" for k, v in body.params.proportions))
            io.body = body
            io.encoder = PersonMessageEncoder(body, self.pipeline.persons[st.person_id].fitter)
            io.urdf.publish(String(data=body.urdf()))
        self._sync_robot_state_publisher(io)
        if st.physics.fallback is not None:
            self.count("fallback_frames")
        if st.fit.reinitialised:
            io.reproj_px.clear()  # a fresh fit (a restart, another body): its own figures
        if st.fit.valid and math.isfinite(st.fit.mean_reproj_px):
            io.reproj_px.append(float(st.fit.mean_reproj_px))
            io.input_scale = float(st.fit.input_scale)
        geometric = simulated_with_geometric_rule(st)
        if geometric:
            self.count("geometric_contact_frames", warned=not io.geometric)
            if not io.geometric:  # warned once per run of such frames
                self.warn(f"{st.person_id}: no foot_contacts estimate (is contact_node running?): Stage III uses the "
                          "geometric rule, poor from one camera (physics_status WARN)",
                          key=("geometric_contacts", st.person_id))
        io.geometric = geometric
        feet = st.feet_observed
        if feet is not None and not feet.any():
            self.count("no_foot_observed")
            what = ("the kinematic fit is passed through without forces"
                    if st.physics.solver_status == FEET_UNOBSERVED_STATUS
                    else "per-foot forces, leg torques and base of support are guessed")
            self.warn(f"{st.person_id}: no foot observed (feet out of the image or not confident): {what} "
                      "(physics_status WARN)", key="no_foot_observed")
        io.last_frame = f"{st.physics.fallback or 'physics'}: {st.physics.solver_status}"
        io.balanced = bool(st.physics.balanced)
        markers = bool(self.p("publish_markers")) and self.markers_pub.get_subscription_count() > 0
        # messages are built only for topics with subscribers (a publish to none is lost anyway)
        wanted = {sfx for sfx, pub in io.pubs.items() if pub.get_subscription_count() > 0}
        if self.tf_broadcaster is not None:
            wanted.add("root_pose")  # also goes to /tf
        for suffix, msg in io.encoder.messages(st, str(self.p("world_frame")), markers, wanted):
            (self.markers_pub if suffix == MARKERS_TOPIC else io.pubs[suffix]).publish(msg)
            if suffix == "root_pose" and self.tf_broadcaster is not None:
                self.tf_broadcaster.sendTransform(root_transform_msg(msg, f"body_{st.person_id}"))

    def _sync_robot_state_publisher(self, io: _PersonIO) -> None:
        """Send a rebuilt body's URDF to the person's robot_state_publisher_node (its
        ``robot_description`` parameter; robot_state_publisher rebuilds its tree from it). No
        wait: while that node's service is not there it is retried every RSP_RETRY_S; a
        refusal, an error or no answer within RSP_TIMEOUT_S is counted
        (``robot_description_update_failed``) and warned, and that body is not sent again."""
        if io.rsp_client is None:
            return
        now = time.monotonic()
        if io.rsp_call is not None:
            future, body, sent = io.rsp_call
            if not future.done():
                if now - sent <= RSP_TIMEOUT_S:
                    return
                future.cancel()
                self._rsp_failed(io, body, f"no answer within {RSP_TIMEOUT_S:g} s")
            else:
                try:
                    results = future.result().results
                    ok, why = (bool(results[0].successful), results[0].reason) if results else (False, "empty reply")
                except Exception as exc:  # noqa: BLE001 - any service failure is reported, not raised
                    ok, why = False, str(exc)
                if ok:
                    io.rsp_body = body
                    self.count("robot_description_updates")
                    self.get_logger().info(f"{io.rsp_name}: robot_description set to the rebuilt body")
                else:
                    self._rsp_failed(io, body, why or "refused")
            io.rsp_call = None
        if io.rsp_body is io.body or now - io.rsp_last_try < RSP_RETRY_S:
            return
        io.rsp_last_try = now
        if not io.rsp_client.service_is_ready():
            return  # not running (yet): try again later
        value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=io.body.urdf())
        request = SetParameters.Request(parameters=[Parameter(name="robot_description", value=value)])
        io.rsp_call = (io.rsp_client.call_async(request), io.body, now)

    def _rsp_failed(self, io: _PersonIO, body, why: str) -> None:
        io.rsp_body = body  # not sent again; a later rebuild is
        self.count("robot_description_update_failed")
        self.warn(f"{io.rsp_name}: robot_description not updated ({why}); its TF keeps the previous body")

    def diagnostics_values(self):
        v = {}
        if self.pipeline is not None:
            v.update({f"pipeline_{k}": n for k, n in self.pipeline.counters.items()})
            g = self.pipeline.ground_status()
            tf_mode = self._tf_buffer is not None
            source = g["source"]
            if source == "parameters" and self.pipeline.config.ground_mode == "height_pitch" \
                    and self.camera_pose_assumed():
                source = "defaults (assumed: no camera pose given)"
            v.update({"ground_mode": "tf" if tf_mode else g["mode"], "ground_source": "tf" if tf_mode else source,
                      "ground_confidence": f"{g['confidence']:.2f}",
                      "ground_latest_estimate": "n/a" if g["latest_estimate_confidence"] is None
                      else f"{g['latest_estimate_confidence']:.2f}"
                      + (f" ({g['latest_estimate_reason']})" if g["latest_estimate_reason"] else ""),
                      "camera_height_m": f"{g['camera_height_m']:.3f}",
                      "camera_pitch_deg": f"{math.degrees(g['camera_pitch_rad']):.1f}"})
            for pid, pp in list(self.pipeline.persons.items()):
                v.update({f"{pid}_physics_{k}": n for k, n in pp.physics.counters.items()})
                v[f"{pid}_lean_prior_deg"] = f"{math.degrees(pp.physics.lean_prior_rad):.2f}"
        for pid, io in list(self._io.items()):
            # e.g. "physics: ok", "passthrough: waiting for contacts", "hold: low confidence"
            v[f"{pid}_last_frame"] = io.last_frame
            v[f"{pid}_balanced"] = "n/a" if io.balanced is None else str(io.balanced)
            # the fit against the image (typically 2-4 px; 8-10 px with a camera pose or a
            # subject_height_m far off) and its scale of the metric 3D input (~1; far off:
            # subject_height_m may be wrong)
            v[f"{pid}_fit_reprojection_px"] = f"{np.median(io.reproj_px):.2f}" if io.reproj_px else "n/a"
            v[f"{pid}_fit_input_scale"] = f"{io.input_scale:.3f}" if math.isfinite(io.input_scale) else "n/a"
        v["processing_ms_p50"] = f"{np.median(self._proc_ms):.2f}" if self._proc_ms else "n/a"
        v["tracked_persons"] = " ".join(sorted(self._io))
        if self.intrinsics is None:
            return DiagnosticStatus.WARN, f"no camera_info on {self.camera_info_topic}", v
        problems = self.recent_problems()
        if problems:
            return DiagnosticStatus.WARN, problems, v
        return DiagnosticStatus.OK, "ok", v


def main(args=None) -> int:
    return run_node(PhysicsNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
