"""scene_contact_node: HULC scene contacts (dissertation ch. 5) on live keypoints.

Per keypoint frame and person: Stage I kinematic fit (:class:`KinematicFitter`, the model of
``subject_height_m``; the scene stage then estimates the person's true scale), then
:class:`mocap_nodes.core.scene_fit.SceneContactTracker` (contact-guided root / scale
localisation over 5-frame windows, sampling-based collision resolution, dense body/scene
contacts with hysteresis).

Subscribes: ``keypoints_topic`` (PointCloud2 keypoint wire format), ``camera_info_topic``
(CameraInfo) and, when ``scene_cloud_topic`` is set, a scene PointCloud2 (depth camera or
map, any frame). The cloud's pose in ``world_frame``: ``T_world_cloud`` when set (it wins);
else, with an importable ``tf2_ros`` (full ROS 2 installs), a tf2 lookup ``world_frame <-
header.frame_id`` at the cloud's stamp (``tf_timeout_s``; no transform: the cloud is skipped,
the previous scene kept, counted in ``scene_tf_unavailable``); else identity (the cloud is
taken to be in ``world_frame``; logged once at start-up; tf2 is not a pip wheel).
QoS: keypoints reliable; camera_info sensor data (best effort: matches reliable and
best-effort drivers); the scene cloud by ``scene_cloud_qos`` - ``sensor`` (default, best
effort + volatile: matches every publisher) or ``map`` (reliable + transient local: also gets
a latched map published before the node started).
The scene is the cloud plus the ``scene_primitives_json`` primitives (default: the floor;
planes, boxes and triangle-mesh files).
Voxel down-sampling, normals and the KD-tree are computed once per scene update (at most
every ``scene_update_period_s``), never per frame.

Camera pose: ``camera_pose_source`` = ``parameters`` (default: ``T_world_cam``, else camera
height / pitch / roll) or ``tf`` (a moving camera, with the physics node's ``ground_mode``
tf): per frame ``world_frame <- <keypoints frame_id>`` from TF at the frame's stamp (needs
tf2_ros: a start-up error without it; a frame without a transform is skipped, counted
``camera_tf_unavailable``). A localisation window is solved with one camera pose: when the
camera has moved more than ``camera_still_tolerance_m`` from where it was at the window's
first frame, the window restarts (counted ``camera_moved``; the person's scale, root
correction and contact anchors are world-frame and kept), so new localisations need the
camera still for ``window`` frames; the kinematic fits keep their world state across moves.

Publishes (stamp = the image stamp, frame = ``world_frame``, the joint states none, as
JointState has none; formats in
:mod:`mocap_nodes.ros_io.scene`): ``/mocap/scene_contacts`` (scene contact map, all persons;
only while subscribed), per person ``<bodies_prefix>/<id>/``: ``scene_body_contacts``
(body points, only while subscribed), ``scene_contact_summary`` (per region),
``joint_states_scene`` (corrected joint angles, JointState), ``scene_root_pose``
(PoseStamped of the corrected root), ``scene_correction`` (root translation correction [m]
and body scale, the documented feedback for the physics stage), ``/mocap/scene_markers``
(MarkerArray, only while subscribed), ``/diagnostics`` (penetration ratio / depth, scale,
counters, timings; WARN for an empty scene and for a scene a person shows to be wrong: most
of the body inside it, or all of it more than 2 m from it). ``/mocap/scene_contacts`` of a
frame lists the persons processed in that frame; one skipped (``bad_person``,
``fit_invalid``) is absent from it, which does not mean "no contact": its per-person topics
have no message of that stamp.

Worker thread with a frame queue of ``queue_size`` frames (default 1: only the newest frame, a
live camera's latency stays bounded; older frames are dropped and counted ``dropped``;
``replay:=true`` in the launch sets it deeper so that a replayed recording loses no frame while
the node runs behind; frames before the very first camera_info wait for it, at most 0.5 s);
callbacks only decode. Bad input is counted and never fatal; a person with bad keypoints (confidence outside
[0, 1] or non-finite, wrong sizes) is skipped and counted (``bad_person``) while the other
persons of the frame are processed; so is a person whose fit or localisation raises
(``bad_input`` / ``errors``). Frame order per person, as in the physics node
(:class:`~mocap_nodes.core.types.StampGate`): a single frame not after the last one
(reordered or repeated) is skipped (``stamp_out_of_order``); a second in a row (a bag loop,
a clock reset) restarts the fit and the localisation (``stamp_backwards``). A frame stamped
more than the fit's ``max_gap_s`` after the stream's previous frame (every person's; the
stream dense before it: :class:`~mocap_nodes.core.types.FrameJumpGate`, judged against
the frame that arrived before it, so frames the queue dropped are no jump) is skipped
(``stamp_ahead``): the next frame back on the timeline goes on, one after it (a time jump)
is processed after a gap. A person absent for a while (frames go on) is no jump.
"""
from __future__ import annotations

import json
import time
from collections import deque
from typing import Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, PointCloud2
from visualization_msgs.msg import MarkerArray

from mocap_nodes.core.body_model import BodyParams, build_body
from mocap_nodes.core.errors import MocapError, ParameterError
from mocap_nodes.core.kinematic_fit import FitParams, KinematicFitter
from mocap_nodes.core.scene import BodySurface, SceneGeometry, parse_scene
from mocap_nodes.core.scene_fit import SceneContactTracker, TrackerParams
from mocap_nodes.core.types import FrameJumpGate, StampGate
from mocap_nodes.ros_io.joint_state import JointStateCodec
from mocap_nodes.ros_io.keypoints import DEFAULT_TOPIC
from mocap_nodes.ros_io.stamps import ns_to_stamp
from mocap_nodes.ros_io.topics import BODIES_PREFIX, EXAMPLE_PERSON_ID, person_topic
from mocap_nodes.ros_io.scene import (body_contacts_msg, correction_msg, root_pose_msg, scene_map_msg,
                                      scene_markers_msg, scene_points_from_cloud, summary_msg,
                                      MAX_CLOUD_COORD_M)

from .base import CAMERA_POSE_PARAMETERS, MocapNode, TransformUnavailable, fastdds_profile_path, run_node

NODE_NAME = "scene_contact_node"
FLOOR_JSON = json.dumps([{"name": "floor", "type": "plane", "pos": [0.0, 0.0, 0.0]}])

# name -> (default, description). Must equal config/scene_contact.yaml (a test checks).
PARAMETERS: dict[str, tuple[object, str]] = {
    "subject_height_m": (1.70, "height of the body model [m]; the scene stage estimates the true scale"),
    "subject_mass_kg": (70.0, "body mass of the model [kg]"),
    **CAMERA_POSE_PARAMETERS,
    "world_frame": ("mocap_world", "frame_id of the outputs (z up, floor z = 0)"),
    "camera_pose_source": ("parameters", "camera pose in the world: parameters (T_world_cam, else camera height / "
                                         "pitch / roll) | tf (world_frame <- the keypoints' frame_id at each frame's "
                                         "stamp: a moving camera; needs tf2_ros)"),
    "camera_still_tolerance_m": (0.01, "camera_pose_source tf: a camera move beyond this (translation [m], or "
                                       "rotation [rad] x 1 m) from its pose at a localisation window's first frame "
                                       "restarts the window, which is solved with one camera pose"),
    "keypoints_topic": (DEFAULT_TOPIC, "input keypoint PointCloud2 topic"),
    "camera_info_topic": ("/camera/camera_info", "input CameraInfo topic"),
    "scene_cloud_topic": ("", "scene PointCloud2 topic (depth camera / map); empty = primitives only"),
    "scene_cloud_qos": ("sensor", "QoS of the scene cloud subscription: sensor = best effort, volatile (matches "
                                  "every publisher: depth cameras, live clouds) | map = reliable, transient local "
                                  "(also receives a latched map published before this node started; needs a "
                                  "reliable, transient-local publisher)"),
    "T_world_cloud": ([0.0], "pose of the scene cloud's frame in the world, 16 numbers row-major; when set it "
                             "wins over tf2; [0.0] = from tf2 (world_frame <- the cloud's frame_id at its stamp) "
                             "when tf2_ros imports, else identity (the cloud is in world_frame)"),
    "tf_timeout_s": (0.1, "timeout of the tf2 lookups: a scene cloud's pose (tf2_ros and T_world_cloud unset), "
                          "the camera pose (camera_pose_source tf) [s]"),
    "cloud_viewpoint": ([0.0, 0.0, 0.0], "sensor origin in the cloud frame (orients the normals) [m]"),
    "scene_primitives_json": (FLOOR_JSON, "static primitives: JSON list of {name, type: plane|box|mesh, pos, "
                                          "quat_wxyz, size (box half extents [m]), file (mesh: OBJ/STL/PLY/DAE/... "
                                          "path), scale (mesh: 3 numbers or one, file units -> m)}"),
    "voxel_size_m": (0.02, "voxel size of the scene cloud down-sampling [m]"),
    "primitive_spacing_m": (0.03, "sample spacing of the primitives' contact-map points [m] (boxes, meshes; planes: their infinite lattice, near the body)"),
    "scene_update_period_s": (1.0, "minimum interval between scene rebuilds from the cloud topic [s]"),
    "window": (5, "frames per contact-guided localisation solve (HULC T = 5)"),
    "resolve_collisions": (True, "run the sampling-based collision resolution on every frame"),
    "spread_window_solve": (False, "true: a window's localisation solve runs one correspondence round per frame "
                                   "(its correction arrives 3 frames later; the slowest frames ~25 % faster, for "
                                   "a live camera); false: all rounds in the frame that fills the window"),
    "map_min_probability": (0.05, "scene map points with a lower contact probability are not published"),
    "bodies_prefix": (BODIES_PREFIX, "REP-155 namespace of the per-person topics"),
    "forget_after_s": (5.0, "a person unseen for this long (stamp time, either direction: a bag loop; and missing "
                            "from 3 frames) is forgotten: state and topics released [s]"),
    "max_persons": (16, "persons tracked at once (1..64); a new one beyond takes the place of the one seen longest "
                        "ago (evicted), or is skipped when all are in its frame (too_many_persons, warned)"),
    "queue_size": (1, "keypoint frames waiting for processing (1 = only the newest); older ones are dropped "
                      "(counted dropped); the launch's replay:=true sets it deeper so that a replay loses no frame"),
    "publish_markers": (True, "publish /mocap/scene_markers (only while somebody subscribes)"),
    "diagnostics_period": (1.0, "period of /diagnostics messages [s]"),
    "log_throttle_sec": (5.0, "minimum interval between repeated warnings of one kind [s]"),
}

_RESULTS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: scene cloud subscription QoS by ``scene_cloud_qos``: "sensor" (best effort, volatile) matches
#: reliable and best-effort publishers alike; "map" (reliable, transient local) also gets the
#: last cloud a latched (transient-local) publisher sent before this node started
SCENE_CLOUD_QOS = {
    "sensor": QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE),
    "map": QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL),
}


class _Person:
    def __init__(self, node: "SceneContactNode", pid: str) -> None:
        self.body = build_body(float(node.p("subject_height_m")), float(node.p("subject_mass_kg")), pid)
        self.fitter = KinematicFitter(self.body)
        self.surface = BodySurface(self.body)
        self.tracker = SceneContactTracker(self.surface, node.scene,
                                           params=TrackerParams(window=int(node.p("window")),
                                                                resolve=bool(node.p("resolve_collisions")),
                                                                spread_window_solve=bool(
                                                                    node.p("spread_window_solve"))))
        self.codec = JointStateCodec(self.body)
        pre = str(node.p("bodies_prefix"))
        self.pub_body = node.create_publisher(PointCloud2, person_topic(pre, pid, "scene_body_contacts"), _RESULTS)
        self.pub_summary = node.create_publisher(PointCloud2, person_topic(pre, pid, "scene_contact_summary"), _RESULTS)
        self.pub_js = node.create_publisher(JointState, person_topic(pre, pid, "joint_states_scene"), _RESULTS)
        self.pub_root = node.create_publisher(PoseStamped, person_topic(pre, pid, "scene_root_pose"), _RESULTS)
        self.pub_corr = node.create_publisher(JointState, person_topic(pre, pid, "scene_correction"), _RESULTS)
        self.stamps = StampGate(self.fitter.params.max_gap_s)  # the frame-order rule
        self.last = None  # last SceneFrameResult
        self.window_camera: Optional[np.ndarray] = None  # camera pose at the current window's first frame


def _camera_motion(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """How far a camera moved between poses ``T_a`` and ``T_b`` (4, 4): the larger of the
    translation [m] and the rotation angle [rad] (x 1 m)."""
    dR = T_a[:3, :3].T @ T_b[:3, :3]
    angle = float(np.arccos(np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0)))
    return max(float(np.linalg.norm(T_b[:3, 3] - T_a[:3, 3])), angle)


#: a scene primitive larger than this [m] (box half extent, mesh extent) or farther from the
#: world origin is warned at start-up: most likely in cm or mm
SCENE_SIZE_WARN_M = 20.0
SCENE_RANGE_WARN_M = 100.0
#: runtime plausibility of the scene against a person (/diagnostics WARN): more than this
#: fraction of the body inside the scene, or the whole body farther than this from it [m]
BODY_INSIDE_WARN_RATIO = 0.5
BODY_FAR_WARN_M = 2.0


def scene_config_notes(primitives, cloud_topic: bool) -> list[str]:
    """Start-up warnings about a scene that is most likely wrong (empty, no floor, sizes or
    positions of a scene in cm / mm): the node runs, but its contacts would be silently empty
    or everywhere."""
    notes = []
    if not primitives and not cloud_topic:
        notes.append("the scene is empty (scene_primitives_json '[]', no scene_cloud_topic): no contact will ever be "
                     "found; give at least the floor plane")
    elif primitives and not any(p.type == "plane" for p in primitives) and not cloud_topic:
        notes.append("the scene has no plane: the floor is not in it (listing a table replaces the default floor: "
                     "add {\"name\": \"floor\", \"type\": \"plane\", \"pos\": [0, 0, 0]})")
    for p in primitives:
        if p.type == "box":
            size = float(np.max(p.size))
        elif p.type == "mesh":
            size = float(np.max(np.ptp(p.mesh.vertices, axis=0))) / 2.0
        else:
            size = 0.0
        far = float(np.linalg.norm(p.pos_world_m))
        if size > SCENE_SIZE_WARN_M or far > SCENE_RANGE_WARN_M:
            notes.append(f"scene primitive {p.name!r}: half size {size:.3g} m, {far:.3g} m from the world origin: "
                         "metres expected (a size in cm or mm? a mesh: its scale)")
    return notes


class SceneContactNode(MocapNode):
    """See the module docstring."""

    def __init__(self, node_name: str = NODE_NAME, autostart: bool = True, **kwargs) -> None:
        super().__init__(node_name, PARAMETERS, ("received", "processed", "dropped", "bad_input", "errors",
                                                 "no_camera_info", "fit_invalid", "stamp_backwards", "stamp_out_of_order", "stamp_ahead",
                                                 "scene_updates",
                                                 "scene_bad", "scene_points_implausible", "scene_tf_unavailable",
                                                 "localized_windows",
                                                 "bad_person", "camera_tf_unavailable", "camera_moved",
                                                 "evicted", "too_many_persons", "forgotten", "fit_jumps"), **kwargs)
        self.scene: Optional[SceneGeometry] = None
        self._camera_tf = None  # camera_pose_source tf: the tf2 buffer of the camera pose
        self._persons: dict[str, _Person] = {}
        self.roster = None  # PersonRoster (configure): whose state is kept
        self._frames: deque = deque()  # decoded keypoint frames waiting for the worker, oldest first
        self._cloud_slot = None  # (points (N, 3) in the cloud frame, header.frame_id, header.stamp)
        self._tf_buffer = None
        self._proc_ms: deque = deque(maxlen=200)
        self._last_scene_update = -1e9
        if autostart:
            self.configure()
            self.activate()

    # -- lifecycle ---------------------------------------------------------------------------
    def configure(self) -> None:
        """Validate the parameters, build the static scene; raises ParameterError."""
        self.positive("subject_height_m", "subject_mass_kg", "voxel_size_m", "primitive_spacing_m",
                      "scene_update_period_s", "tf_timeout_s", "window", "forget_after_s",
                      "queue_size", "diagnostics_period", "log_throttle_sec")
        # the body model's accepted subject (else every person would fail, frame after frame)
        BodyParams(float(self.p("subject_height_m")), float(self.p("subject_mass_kg")), "subject").validated()
        self.T_world_cam = self.camera_pose_parameters()
        self.positive("camera_still_tolerance_m")
        self.roster = self.make_roster()
        self._stream = FrameJumpGate(FitParams().max_gap_s)  # frames stamped far ahead of the stream
        self._camera_tf = self.camera_tf_buffer()
        if self._camera_tf is None:
            self.warn_assumed_camera_pose()
        self.T_world_cloud = self.transform_parameter("T_world_cloud")
        vp = [float(x) for x in self.p("cloud_viewpoint")]
        if len(vp) != 3:
            raise ParameterError(f"cloud_viewpoint: expected 3 numbers, got {vp}")
        self.primitives = parse_scene(str(self.p("scene_primitives_json")))
        qos = str(self.p("scene_cloud_qos"))
        if qos not in SCENE_CLOUD_QOS:
            raise ParameterError(f"parameter scene_cloud_qos: expected sensor | map, got {qos!r}")
        self.check_topic_prefix("bodies_prefix", person_topic(str(self.p("bodies_prefix")), EXAMPLE_PERSON_ID,
                                                             "scene_correction"))
        mp = float(self.p("map_min_probability"))
        if not 0.0 <= mp < 1.0:
            raise ParameterError(f"map_min_probability: expected in [0, 1), got {mp}")
        self.scene = self._build_scene(None)
        cloud = str(self.p("scene_cloud_topic"))
        self.get_logger().info(f"configured: {len(self.primitives)} scene primitives"
                               + (f", scene cloud from {cloud}" if cloud else ", no scene cloud topic"))
        for note in scene_config_notes(self.primitives, bool(cloud)):
            self.get_logger().warning(note)
        for prim in self.primitives:
            if prim.type == "mesh":
                m = prim.mesh
                self.get_logger().info(
                    f"mesh {prim.name!r}: {len(m.triangles)} triangles, "
                    + ("closed (inside < 0)" + (", its faces were wound inward: turned outward" if m.flipped else "")
                       if m.closed else "open (not watertight): behind its surface counts as inside, like a plane"))
                if m.inward_shells:
                    self.get_logger().warning(
                        f"mesh {prim.name!r}: {m.inward_shells} of its closed shells are wound inward while the others "
                        "are not (a hollow object's inner wall, or flipped normals): inside them reads as outside")

    def _build_scene(self, cloud: Optional[np.ndarray], T_world_cloud: Optional[np.ndarray] = None) -> SceneGeometry:
        kw = dict(sample_spacing_m=float(self.p("primitive_spacing_m")))
        if cloud is None:
            return SceneGeometry(self.primitives, **kw)
        return SceneGeometry.from_cloud(cloud, T_world_cloud, voxel_m=float(self.p("voxel_size_m")),
                                        viewpoint_frame=[float(x) for x in self.p("cloud_viewpoint")],
                                        primitives=self.primitives, **kw)

    def activate(self) -> None:
        self.create_subscription(PointCloud2, str(self.p("keypoints_topic")), self._on_keypoints, _RESULTS)
        self.subscribe_camera_info(str(self.p("camera_info_topic")))
        if str(self.p("scene_cloud_topic")):
            self._tf_buffer = self._make_tf_buffer()
            self._subscribe_cloud(str(self.p("scene_cloud_topic")), str(self.p("scene_cloud_qos")))
        self.pub_map = self.create_publisher(PointCloud2, "/mocap/scene_contacts", _RESULTS)
        self.pub_markers = self.create_publisher(MarkerArray, "/mocap/scene_markers", _RESULTS)
        self.start_diagnostics(float(self.p("diagnostics_period")))
        self.start_worker(self._run_worker, "scene_worker")

    def _make_tf_buffer(self):
        """tf2 buffer for the scene clouds' poses (:meth:`MocapNode.make_tf_buffer`), or None:
        ``T_world_cloud`` set (it wins), or no tf2_ros (clouds taken to be in
        ``world_frame``: logged once, never an error)."""
        if self.T_world_cloud is not None:
            return None
        buf = self._camera_tf if self._camera_tf is not None else self.make_tf_buffer()
        if buf is None:
            self.get_logger().info("tf2_ros is not importable (no full ROS 2 install) and T_world_cloud is unset: "
                                   "scene clouds are taken to be in world_frame (identity); set T_world_cloud for "
                                   "a cloud in another frame")
        return buf

    def _cloud_pose(self, frame_id: str, stamp) -> tuple[bool, Optional[np.ndarray]]:
        """(ok, T_world_cloud (4, 4) or None = identity) of one cloud: the parameter when set,
        else the tf2 lookup ``world_frame <- frame_id`` at ``stamp`` (waits up to
        ``tf_timeout_s``), else identity. No transform: (False, None), counted in
        ``scene_tf_unavailable`` and warned."""
        if self.T_world_cloud is not None or self._tf_buffer is None:
            return True, self.T_world_cloud
        try:
            return True, self.lookup_pose(self._tf_buffer, str(self.p("world_frame")), frame_id, stamp,
                                          float(self.p("tf_timeout_s")))
        except TransformUnavailable as exc:
            self.count("scene_tf_unavailable")
            self.warn(f"scene cloud skipped, previous scene kept: {exc}")
            return False, None

    def _subscribe_cloud(self, name: str, mode: str) -> None:
        """The scene cloud subscription with ``SCENE_CLOUD_QOS[mode]``; clouds lost in transport
        (best effort) are counted in ``scene_cloud_lost_in_transport``, publishers whose QoS
        cannot match (nothing arrives) in ``scene_cloud_incompatible_publishers``, both warned
        (:meth:`~.base.MocapNode.create_lossy_subscription`)."""
        self.create_lossy_subscription(
            PointCloud2, name, self._on_cloud, SCENE_CLOUD_QOS[mode], "scene_cloud",
            lost_remedy=(f"give the publisher FASTRTPS_DEFAULT_PROFILES_FILE={fastdds_profile_path()} "
                         "(docs/bringup.md), or publish reliably + transient local and set scene_cloud_qos: map"),
            incompatible_remedy=(f"scene_cloud_qos {mode!r}"
                                 + (": map needs a reliable, transient-local publisher; use sensor for others"
                                    if mode == "map" else "")))

    # -- callbacks (decode only) ------------------------------------------------------------
    def _on_keypoints(self, msg: PointCloud2) -> None:
        self.count("received")
        frame = self.decode(self.decode_keypoints, msg, "keypoint message")
        if frame is None:
            return
        self._stream.received(frame.stamp_ns)  # frames the queue drops are no stream jump
        self.enqueue_frame(self._frames, frame)

    def _on_cloud(self, msg: PointCloud2) -> None:
        out = self.decode(scene_points_from_cloud, msg, "scene cloud", "scene_bad")
        if out is None:
            return
        pts, implausible = out
        if implausible:
            self.count("scene_points_implausible", implausible)
            self.warn(f"scene cloud: dropped {implausible} points beyond +-{MAX_CLOUD_COORD_M:g} m "
                      f"(kept {len(pts)})", key="scene_points_implausible")
        with self._cv:
            self._cloud_slot = (pts, msg.header.frame_id, msg.header.stamp)
            self._cv.notify_all()

    # -- worker ------------------------------------------------------------------------------
    def _run_worker(self) -> None:
        while True:
            with self._cv:
                while not self._frames and self._cloud_slot is None and not self._stop:
                    self._cv.wait(timeout=0.5)
                if self._stop:
                    return
                frame = None
                if self._frames:
                    frame, t_rx = self.take_frame(self._frames)
                    self.wait_first_camera_info(t_rx)
                    if self._stop:  # shut down while it waited: the held frame goes
                        return
                cloud = None
                if (self._cloud_slot is not None
                        and time.monotonic() - self._last_scene_update >= float(self.p("scene_update_period_s"))):
                    cloud, self._cloud_slot = self._cloud_slot, None
            if cloud is not None:
                self.guarded("a scene cloud", self._update_scene, cloud)
            if frame is not None:
                self.guarded("a frame", self._process, frame)

    def _update_scene(self, cloud: tuple) -> None:
        pts, frame_id, stamp = cloud
        self._last_scene_update = time.monotonic()
        ok, T = self._cloud_pose(frame_id, stamp)
        if not ok:
            return
        try:
            scene = self._build_scene(pts, T)
        except MocapError as exc:
            self.count("scene_bad")
            self.warn(f"scene cloud rejected: {exc}")
            return
        self.scene = scene
        for p in self._persons.values():
            p.tracker.set_scene(scene)
        self.count("scene_updates")

    def _process(self, frame) -> None:
        intr = self.intrinsics
        if intr is None:
            self.count("no_camera_info")
            self.warn(f"{self.no_intrinsics_reason()}: cannot fit metric poses, frame skipped")
            return
        t0 = time.perf_counter()
        T_wc = self.camera_pose(self._camera_tf, self.T_world_cam, frame.frame_id, ns_to_stamp(frame.stamp_ns))
        if T_wc is None:
            return  # counted camera_tf_unavailable
        if self._stream.jumped_ahead(frame.stamp_ns):
            self.count("stamp_ahead")
            self.warn(f"keypoint frame stamped {frame.stamp_ns} far after the stream's previous one (a clock "
                      "glitch or a time jump): this frame skipped, the next decides (back on the timeline: the "
                      "localisation goes on; after this one: it goes on after a gap)", key="stamp_ahead")
            self.count("processed")  # handled by the rule (no frame lost to a queue)
            return
        self._stream.accept(frame.stamp_ns)
        maps = []
        world = str(self.p("world_frame"))
        self.roster.begin_frame()
        persons = self.admit_valid_persons(self.roster, frame.persons, self._drop)
        for kp in persons:
            self.guarded(f"person {kp.person_id} of a keypoint frame", self._process_person, kp, frame, intr,
                         T_wc, world, maps)
        if self.pub_map.get_subscription_count() > 0:
            self.pub_map.publish(scene_map_msg(frame.stamp_ns, world, maps, float(self.p("map_min_probability"))))
        self.forget_persons(self.roster, frame.stamp_ns, self._drop)
        self.count("processed")
        self._proc_ms.append((time.perf_counter() - t0) * 1e3)

    def _process_person(self, kp, frame, intr, T_wc: np.ndarray, world: str, maps: list) -> None:
        """One person ``kp`` of a keypoint frame: stamp order, fit, localisation,
        publications; its scene-map entry goes to ``maps``. Run through :meth:`guarded`: what
        it raises drops this person's frame only."""
        self.roster.seen(kp.person_id, frame.stamp_ns)
        p = self._persons.get(kp.person_id)
        if p is None:
            p = self._persons[kp.person_id] = _Person(self, kp.person_id)
        if p.stamps.holds_back(frame.stamp_ns):
            self.count("stamp_out_of_order")
            self.warn(f"{kp.person_id}: keypoint stamp not after the previous one: this frame skipped (a second "
                      "in a row restarts the fit)", key="stamp_out_of_order")
            return
        if not p.stamps.after_last(frame.stamp_ns):
            self.count("stamp_backwards")
            self.warn(f"{kp.person_id}: keypoint stamps went back again (a bag loop?): fit and scene "
                      "localisation restart")
            p.fitter.reset()
            p.tracker.reset()
        p.stamps.accept(frame.stamp_ns)
        stamp_s = frame.stamp_ns * 1e-9
        if self._camera_tf is not None:
            # a localisation window is solved with one camera pose: it restarts when the
            # camera moved away from where it was at the window's first frame (the person's
            # scale, correction and anchors are world-frame and stay; so does the fit's state)
            if p.tracker.window_frames == 0:
                p.window_camera = T_wc
            elif _camera_motion(p.window_camera, T_wc) > float(self.p("camera_still_tolerance_m")):
                self.count("camera_moved")
                p.tracker.restart_window()
                p.window_camera = T_wc
        fit = p.fitter.fit(kp, intr, T_wc, stamp_s, camera_moves=self._camera_tf is not None)
        if not (fit.valid and np.all(np.isfinite(fit.q))):
            self.count("fit_invalid")
            self.warn(f"{kp.person_id}: no valid kinematic fit in this frame (too few usable keypoints); skipped")
            return
        if fit.jumped:  # another person under the id (a tracker's id swap): no ties to the last frames
            self.count("fit_jumps")
            self.warn(f"{kp.person_id}: the fitted root jumped farther than a person moves (another person "
                      "under this id?): the scene tracking restarts its frame state", key="fit_jumps")
            p.tracker.restart_frame_state()
        r = p.tracker.step(fit.q, kp.uv_px, kp.confidence, intr.K, T_wc,
                           (intr.width, intr.height), stamp_s)
        p.last = r
        if r.localized:
            self.count("localized_windows")
        c = r.contacts
        if p.pub_body.get_subscription_count() > 0:
            p.pub_body.publish(body_contacts_msg(frame.stamp_ns, world, p.surface, c))
        p.pub_summary.publish(summary_msg(frame.stamp_ns, world, p.surface, c))
        p.pub_js.publish(p.codec.to_msg(frame.stamp_ns, r.q))
        p.pub_root.publish(root_pose_msg(frame.stamp_ns, world, r.q))
        p.pub_corr.publish(correction_msg(frame.stamp_ns, world, r.root_correction_world_m, r.scale))
        maps.append((kp.person_id, c.scene_points_world_m, c.scene_probability))
        if (self.p("publish_markers") and self.pub_markers.get_subscription_count() > 0):
            keep = c.scene_probability > float(self.p("map_min_probability"))
            self.pub_markers.publish(scene_markers_msg(frame.stamp_ns, world, kp.person_id, c,
                                                       c.scene_points_world_m[keep]))

    def _drop(self, pid: str) -> None:
        """Free a person's state and topics (the roster has let it go)."""
        p = self._persons.pop(pid, None)
        if p is None:
            return
        self.destroy_soon(p.pub_body, p.pub_summary, p.pub_js, p.pub_root, p.pub_corr)  # worker thread

    def diagnostics_values(self):
        v = {"scene_points": self.scene.num_points if self.scene is not None else 0,  # stored: not the planes
             "scene_planes": len(self.scene.planes) if self.scene is not None else 0,
             "tracked_persons": " ".join(sorted(self._persons))}
        for pid, p in list(self._persons.items()):
            if p.last is not None:
                v[f"{pid}_penetration_ratio"] = f"{p.last.contacts.penetration_ratio:.4f}"
                v[f"{pid}_penetration_max_m"] = f"{p.last.contacts.max_penetration_m:.4f}"
                v[f"{pid}_scale"] = f"{p.last.scale:.4f}"
                v[f"{pid}_contact_regions"] = " ".join(k for k, b in p.last.contacts.region_contact.items() if b)
        v["processing_ms_p50"] = f"{float(np.median(self._proc_ms)):.2f}" if self._proc_ms else "nan"
        if self.intrinsics is None:
            why = "no valid camera_info" if self.camera_info_seen else "no camera_info"
            return DiagnosticStatus.WARN, f"{why} on {self.camera_info_topic}", v
        problems = self.recent_problems()
        if problems:
            return DiagnosticStatus.WARN, problems, v
        if self.scene is not None and self.scene.empty:
            return DiagnosticStatus.WARN, "the scene is empty: no contact can be found", v
        odd = self._implausible_scene()
        if odd:
            self.warn(odd, key="implausible_scene")
            return DiagnosticStatus.WARN, odd, v
        return DiagnosticStatus.OK, "ok", v

    def _implausible_scene(self) -> str:
        """A person's last frame that says the scene is wrong (units, pose): most of the body
        inside it, or the whole body far from it; '' when none."""
        for pid, p in list(self._persons.items()):
            c = None if p.last is None else p.last.contacts
            if c is None:
                continue
            d = c.signed_distance_m[np.isfinite(c.signed_distance_m)]
            if c.penetration_ratio > BODY_INSIDE_WARN_RATIO:
                return (f"{pid}: {100 * c.penetration_ratio:.0f} % of the body inside the scene (its units or pose "
                        "wrong? sizes in metres, the camera pose right?)")
            if d.size and float(d.min()) > BODY_FAR_WARN_M:
                return (f"{pid}: the whole body {float(d.min()):.3g} m or more from every scene surface (the scene's "
                        "units or pose wrong? a person stands on something)")
        return ""


def main(args=None) -> int:
    return run_node(SceneContactNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
