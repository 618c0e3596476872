"""contact_node: keypoints -> foot contacts and motion state (PhysCap Stage II).

Subscribes ``keypoints_topic`` (sensor_msgs/PointCloud2, the keypoint wire format of
:mod:`mocap_nodes.ros_io.keypoints`) and ``camera_info`` (sensor_msgs/CameraInfo, for the
intrinsics). Publishes per person and keypoint frame, stamped with the keypoint stamp:

* ``<output_prefix>/<id>/foot_contacts`` (sensor_msgs/PointCloud2, 4 points: contact
  probability/decision per heel and forefoot + the motion state; format in
  :mod:`mocap_nodes.ros_io.contacts`), x, y, z = the foot landmarks in the keypoint frame when
  the keypoints carry absolute 3D, NaN otherwise;
* ``/diagnostics`` (diagnostic_msgs/DiagnosticArray): frames, persons, bad input, window
  resets, mean latency, estimator in use.

Estimators (:mod:`mocap_nodes.core.contacts`): ``learned`` (the packaged ONNX CNN, or
``model_path``; trained on upright views: the keypoints of a camera rolled about its optical
axis, portrait or upside down, are turned upright with the camera pose's roll: the camera pose
parameters ``T_world_cam`` / ``camera_roll_rad``, or with ``camera_pose_source`` tf the
keypoints' frame in ``world_frame`` from TF where tf2_ros imports (a frame without a
transform takes the parameters', counted ``camera_tf_unavailable``)), ``geometric`` (the Sec. 3.4.2 rule with hysteresis on the keypoints' 3D placed
in the world with the camera pose parameters, or with ``camera_pose_source`` tf the pose of the
keypoints' frame_id in ``world_frame`` from TF at each frame's stamp (a moving camera; a frame
without one is skipped, counted ``camera_tf_unavailable``) - crude, see the core docs), ``auto`` = learned if
the model loads, else geometric (with a warning). A stamp gap > ``max_gap_s`` (or a stamp
not after the previous one) resets that person's window (not the node); the learned window is sampled at the spacing
the model was trained at (``resample_to_trained_fps``), so 15 or 60 fps cameras see the
same 200 ms as at 30 fps; a frame that continues
the interrupted window resumes it (``window_resumes``: a single frame stamped far ahead or out
of order costs that frame only, not a window of invalid estimates). The per-frame work is
< 1 ms, so it runs in the callback.
Lifecycle-style: parameters in ``__init__``, estimator built in :meth:`configure` (clear error
for a bad model path), interfaces in :meth:`activate`; ``main()`` does both.
"""
from __future__ import annotations

import time
from collections import deque
from typing import Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, PointCloud2

from mocap_nodes.core.contacts import (CONTACT_LANDMARKS, ContactRule, GeometricContactEstimator,
                                       LearnedContactEstimator)
from mocap_nodes.core.errors import MocapError, ModelNotFoundError, ParameterError, check_int, check_number
from mocap_nodes.ros_io.contacts import contact_estimate_to_msg, contact_topic
from mocap_nodes.ros_io.topics import BODIES_PREFIX, EXAMPLE_PERSON_ID
from mocap_nodes.ros_io.keypoints import DEFAULT_TOPIC

from .base import CAMERA_POSE_PARAMETERS, MocapNode, run_node

NODE_NAME = "contact_node"

# name -> (default, description). Must equal config/contact.yaml (a test checks).
PARAMETERS: dict[str, tuple[object, str]] = {
    "estimator": ("auto", "auto (learned if the model loads, else geometric) | learned | geometric"),
    "model_path": ("", "contact CNN .onnx path; empty = the packaged mocap_nodes/data/contact_cnn.onnx"),
    "keypoints_topic": (DEFAULT_TOPIC, "input keypoint PointCloud2 topic"),
    "camera_info_topic": ("/camera/camera_info", "input sensor_msgs/CameraInfo topic (intrinsics)"),
    "output_prefix": (BODIES_PREFIX, "per-person output namespace: <prefix>/<id>/foot_contacts"),
    "contact_threshold": (0.5, "learned: contact when the probability exceeds this (0..1)"),
    "stationary_threshold": (0.5, "learned: stationary when the probability exceeds this (0..1)"),
    "max_gap_s": (0.25, "a keypoint stamp gap longer than this [s] resets the person's window"),
    "resample_to_trained_fps": (True, "learned: sample the model's 7-frame window at the frame spacing it was trained "
                                      "at (30 fps), interpolating between frames, so that it covers the same time "
                                      "at any camera rate; false = the last 7 frames as they come"),
    "forget_after_s": (5.0, "a person unseen for this long (stamp time, either direction: a bag loop; and missing "
                            "from 3 frames) is forgotten: publisher and contact window released [s]"),
    "max_persons": (16, "persons tracked at once (1..64); a new one beyond takes the place of the one seen longest "
                        "ago (evicted), or is skipped when all are in its frame (too_many_persons, warned)"),
    "num_threads": (1, "onnxruntime intra-op threads"),
    "velocity_threshold_mps": (0.05, "rule: contact needs a foot point speed below this [m/s]"),
    "height_margin_m": (0.05, "rule: contact needs a height below the reference + this [m]"),
    "reference_frames": (10, "rule: frames averaged for the reference foot heights after a reset"),
    "root_speed_threshold_mps": (0.2, "rule: stationary when the root speed is below this [m/s]"),
    "velocity_window": (3, "geometric: frames of the causal finite difference of speeds"),
    "camera_pose_source": ("parameters", "geometric (learned: only for the camera's roll; tf needs no tf2_ros "
                                         "there): camera pose in the world from parameters "
                                         "(T_world_cam, else camera_height_m / pitch / roll) | tf (world_frame "
                                         "<- the keypoints' frame_id at each frame's stamp: a moving camera; needs "
                                         "tf2_ros)"),
    "world_frame": ("mocap_world", "camera_pose_source tf: the world frame (z up, floor z = 0) the camera pose is "
                                   "looked up in"),
    "tf_timeout_s": (0.05, "camera_pose_source tf: how long a frame waits for its camera transform [s]"),
    **{k: (v, f"geometric: {d}; learned: only the camera's roll about its optical axis (portrait / upside-down "
                 f"cameras)") for k, (v, d) in CAMERA_POSE_PARAMETERS.items()},
    "diagnostics_period": (1.0, "period of /diagnostics messages [s]"),
    "log_throttle_sec": (5.0, "minimum interval between repeated warnings of one kind [s]"),
}


class ContactNode(MocapNode):
    """See the module docstring."""

    def __init__(self, node_name: str = NODE_NAME, autostart: bool = True, **kwargs) -> None:
        super().__init__(node_name, PARAMETERS, ("received", "processed", "persons_out", "bad_input", "errors",
                                                 "no_camera_info", "bad_camera_info", "unplaceable",
                                                 "bad_person", "camera_tf_unavailable", "evicted",
                                                 "too_many_persons", "forgotten"), **kwargs)
        self.estimator = None
        self._early_frame: Optional[PointCloud2] = None  # one keypoint frame before the first camera_info
        self._camera_tf = None  # geometric with camera_pose_source tf: the tf2 buffer of the camera pose
        self.mode = ""
        self.active = False
        self._pubs: dict[str, object] = {}
        self.roster = None  # PersonRoster (configure): whose contact windows and publishers are kept
        self._lat_ms: deque = deque(maxlen=200)
        if autostart:
            self.configure()
            self.activate()

    # -- lifecycle ---------------------------------------------------------------------------
    def configure(self) -> None:
        """Validate parameters and build the estimator; raises MocapError on bad ones."""
        est = str(self.p("estimator"))
        if est not in ("auto", "learned", "geometric"):
            raise ParameterError(f"parameter estimator: expected auto | learned | geometric, got {est!r}")
        self._check_numbers()
        self.roster = self.make_roster()
        self.T_world_cam = self.camera_pose_parameters()
        if str(self.p("camera_pose_source")) not in ("parameters", "tf"):
            raise ParameterError(f"parameter camera_pose_source: expected parameters | tf, "
                                 f"got {self.p('camera_pose_source')!r}")
        self.check_topic_prefix("output_prefix", contact_topic(str(self.p("output_prefix")), EXAMPLE_PERSON_ID))
        if est in ("auto", "learned"):
            try:
                self.estimator = LearnedContactEstimator(
                    str(self.p("model_path")) or None, float(self.p("contact_threshold")),
                    float(self.p("stationary_threshold")), float(self.p("max_gap_s")), int(self.p("num_threads")),
                    resample=bool(self.p("resample_to_trained_fps")))
                self.mode = "learned"
                # the camera's roll from TF where tf2_ros imports (a camera mount in the robot's
                # TF); the learned estimator needs no more, so it starts without it
                self._camera_tf = self.camera_tf_buffer(required=False)
                if self._camera_tf is None and str(self.p("camera_pose_source")) == "tf":
                    self.get_logger().warning("camera_pose_source tf without tf2_ros: the learned contacts take the "
                                              "camera's roll from the camera pose parameters")
            except ModelNotFoundError as exc:
                if est == "learned":
                    raise
                self.get_logger().warning(f"no usable contact model ({exc}); using the geometric estimator")
        if self.estimator is None:
            rule = ContactRule(float(self.p("velocity_threshold_mps")), float(self.p("height_margin_m")),
                               int(self.p("reference_frames")), float(self.p("root_speed_threshold_mps")),
                               int(self.p("velocity_window")))
            self.estimator = GeometricContactEstimator(rule, max_gap_s=float(self.p("max_gap_s")))
            self.mode = "geometric"
            self._camera_tf = self.camera_tf_buffer()  # the rule places the keypoints in the world
            if self._camera_tf is None:
                self.warn_assumed_camera_pose()
        self.get_logger().info(f"configured: {self.mode} contact estimator")

    def _check_numbers(self) -> None:
        """Every numeric parameter, whichever estimator is used (ParameterError)."""
        self.positive("diagnostics_period", "log_throttle_sec", "forget_after_s", "max_gap_s",
                      "velocity_threshold_mps", "height_margin_m", "root_speed_threshold_mps")
        for name in ("contact_threshold", "stationary_threshold"):
            check_number(f"parameter {name}", self.p(name), 0.0, 1.0, low_open=True, high_open=True)
        for name in ("num_threads", "reference_frames", "velocity_window"):
            check_int(f"parameter {name}", self.p(name), 1)

    def activate(self) -> None:
        if self.estimator is None:
            raise MocapError("activate() before configure()")
        # 100 deep (small messages; the estimate runs in the callback): a burst while the
        # executor is busy (its first inferences, a loaded machine) queues instead of
        # overwriting (depth 10 lost 12 of 151 frames of a replay between processes)
        in_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.out_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(PointCloud2, str(self.p("keypoints_topic")), self._on_keypoints, in_qos)
        self.subscribe_camera_info(str(self.p("camera_info_topic")))
        self.start_diagnostics(float(self.p("diagnostics_period")))
        self.active = True

    # -- callbacks ---------------------------------------------------------------------------
    def _on_keypoints(self, msg: PointCloud2) -> None:
        self.count("received")
        self.guarded("a keypoint frame", self._process, msg)

    def on_camera_info(self, msg: CameraInfo) -> None:
        super().on_camera_info(msg)
        early, self._early_frame = self._early_frame, None
        if early is not None and self.intrinsics is not None:
            # the first keypoint frame arrived just before the first camera_info (two topics,
            # no order between them): processed now, not lost
            self.guarded("a keypoint frame", self._process, early)

    def _process(self, msg: PointCloud2) -> None:
        frame = self.decode_keypoints(msg)
        intr = self.intrinsics
        if intr is None:
            if not self.camera_info_seen and self._early_frame is None:
                self._early_frame = msg  # kept for the first camera_info (on_camera_info)
                return
            self.count("no_camera_info")
            self.warn(f"{self.no_intrinsics_reason()}: contacts need the intrinsics; frame skipped")
            return
        t0 = time.perf_counter()
        self.roster.begin_frame()
        persons = self.admit_valid_persons(self.roster, frame.persons, self._drop)
        resets, jumps = getattr(self.estimator, "resets", 0), getattr(self.estimator, "jumps", 0)
        if self.mode == "learned":
            # the camera pose for its roll only (a portrait or upside-down camera: the keypoints
            # are turned upright for the CNN): TF with camera_pose_source tf (without a transform
            # the parameters', counted camera_tf_unavailable), else the parameters
            T_wc = None
            if self._camera_tf is not None:
                T_wc = self.camera_pose(self._camera_tf, None, frame.frame_id, msg.header.stamp)
            estimates = self.estimator.update_frame(frame.stamp_ns, persons, intr,
                                                    self.T_world_cam if T_wc is None else T_wc)
        else:
            estimates = []
            T_wc = self.camera_pose(self._camera_tf, self.T_world_cam, frame.frame_id, msg.header.stamp)
            for p in (persons if T_wc is not None else ()):  # no camera pose: counted camera_tf_unavailable
                try:
                    estimates.append(self.estimator.update_from_keypoints(frame.stamp_ns, p, intr, T_wc))
                except MocapError as exc:
                    self.count("unplaceable")
                    self.warn(f"person {p.person_id}: cannot place the keypoints in 3D ({exc})")
        new_jumps = getattr(self.estimator, "jumps", 0) - jumps
        if new_jumps > 0:
            self.warn(f"a person's body jumped in the image at stamp {frame.stamp_ns} (another person under its id, "
                      "e.g. a tracker's id swap): its contact window restarts (window_jumps)", key="window_jumps")
        if getattr(self.estimator, "resets", 0) - resets > new_jumps:
            self.warn(f"keypoint stamp {frame.stamp_ns} not after the person's previous one or a gap > max_gap_s: a "
                      "person's contact window restarts (window_resets)", key="window_resets")
        self._lat_ms.append((time.perf_counter() - t0) * 1e3 / max(1, len(persons)))
        by_id = {p.person_id: p for p in persons}
        for est in estimates:
            p = by_id[est.person_id]
            pos = None
            if p.xyz_cam_m is not None:
                pos = np.asarray(p.xyz_cam_m, float)[list(CONTACT_LANDMARKS)]
            pub = self._pubs.get(est.person_id)
            if pub is None:
                pub = self._pubs[est.person_id] = self.create_publisher(
                    PointCloud2, contact_topic(str(self.p("output_prefix")), est.person_id), self.out_qos)
            pub.publish(contact_estimate_to_msg(est, frame.frame_id, pos))
            self.roster.seen(est.person_id, frame.stamp_ns)
            self.count("persons_out")
        self.forget_persons(self.roster, frame.stamp_ns, self._drop)
        self.count("processed")

    def _drop(self, pid: str) -> None:
        """Free a person's publisher and contact window (the roster has let it go)."""
        self.destroy_soon(self._pubs.pop(pid, None))
        self.estimator.reset(pid)

    # -- diagnostics ---------------------------------------------------------------------------
    def diagnostics_values(self):
        level, message = DiagnosticStatus.OK, f"ok ({self.mode})"
        if self.intrinsics is None:
            level, message = DiagnosticStatus.WARN, f"no camera_info on {self.camera_info_topic}: contacts not estimated"
        problems = self.recent_problems()
        if problems:
            level, message = DiagnosticStatus.WARN, problems
        values = {"estimator": self.mode, "persons": str(len(self._pubs)),
                  "window_resets": str(getattr(self.estimator, "resets", 0)),
                  "window_resumes": str(getattr(self.estimator, "resumed", 0)),
                  "window_jumps": str(getattr(self.estimator, "jumps", 0)),
                  "latency_ms_per_person": f"{float(np.mean(self._lat_ms)) if self._lat_ms else 0.0:.3f}"}
        if isinstance(self.estimator, LearnedContactEstimator):
            values["window"] = (f"resampled to {self.estimator.trained_fps:g} fps" if self.estimator.resample
                                else "last 7 frames")
        return level, message, values


def main(args=None) -> int:
    return run_node(ContactNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
