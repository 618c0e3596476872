"""What every mocap_nodes node shares: parameters from a table, counters, rate-limited
warnings, CameraInfo handling, /diagnostics, and the ``main()`` entry point.

A node module defines ``NODE_NAME``, ``PARAMETERS = {name: (default, description)}`` (mirrored
by ``config/<node>.yaml``, see :mod:`.params`) and a subclass of :class:`MocapNode` that
implements :meth:`MocapNode.diagnostics_values`; its ``main`` is ``run_node(TheNode)``.
"""
from __future__ import annotations

import math
import os
import re
import signal
import sys
import threading
import time
import traceback
from collections import deque
from typing import Callable, Iterable, Optional

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.utilities import remove_ros_args
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException, NameValidationException
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks, UnsupportedEventTypeError
from rclpy.qos import qos_policy_name_from_kind, qos_profile_sensor_data
from rclpy.validate_full_topic_name import validate_full_topic_name
from rclpy.client import Client
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header

from ..core.errors import (InputShapeError, InputValueError, MocapError, ParameterError,  # noqa: F401 (re-exported)
                           TransformUnavailable, check_int, check_number)
from ..core.camera import check_transform
from ..core.ground_plane import GroundPlane
from ..core.ids import MAX_TRACKED_PERSONS, PersonRoster
from ..core.types import CameraIntrinsics
from ..ros_io.camera_info import intrinsics_from_camera_info
from ..ros_io.keypoints import msg_to_keypoint_frame
from .params import coerce_value, type_name


#: parameters rclpy itself declares or reads (besides ``qos_overrides.*``), never unknown
RCLPY_PARAMETERS = ("use_sim_time", "start_type_description_service")


def is_rclpy_parameter(name: str) -> bool:
    """Whether ``name`` is a parameter of rclpy's own (:data:`RCLPY_PARAMETERS`, QoS overrides)."""
    return name in RCLPY_PARAMETERS or name.startswith("qos_overrides.")


#: the camera pose in the world, the same parameters in every node that needs it (one shared
#: ``/**`` section of a parameters file sets them all); the physics node adds ``ground_mode``
CAMERA_POSE_PARAMETERS = {
    "camera_height_m": (1.3, "camera height above the floor [m] (when T_world_cam is unset)"),
    "camera_pitch_rad": (0.0, "downward tilt of the optical axis [rad] (when T_world_cam is unset)"),
    "camera_roll_rad": (0.0, "camera roll about its optical axis [rad] (when T_world_cam is unset)"),
    "T_world_cam": ([0.0], "camera pose in the world, 16 numbers row-major; [0.0] = from height / pitch / roll"),
}
#: parameters of earlier versions -> what replaces them (named in the unknown-parameter warning)
RENAMED_PARAMETERS = {
    "person_timeout_s": "forget_after_s (stamp time)",
    "camera_position_world_m": "camera_height_m / camera_pitch_rad / camera_roll_rad or T_world_cam",
    "camera_quaternion_world_xyzw": "camera_height_m / camera_pitch_rad / camera_roll_rad or T_world_cam",
}

MIN_DIAGNOSTICS_PERIOD_S = 0.01  # [s] /diagnostics at most 100 Hz
MAX_NUM_THREADS = 64             # onnxruntime intra-op threads a node may ask for
FIRST_CAMERA_INFO_WAIT_S = 0.5   # [s] a worker holds a frame that came before the first camera_info


_PACKAGE_PARAMETERS: Optional[frozenset] = None


def _other_nodes_parameters() -> frozenset:
    """The parameter names of every node of the package (from their config/*.yaml files,
    which a test keeps equal to the declared ones); empty if they cannot be read."""
    global _PACKAGE_PARAMETERS
    if _PACKAGE_PARAMETERS is None:
        import yaml
        from ..launch_config import NODES, config_dir
        names: set = set()
        for info in NODES.values():
            try:
                doc = yaml.safe_load((config_dir(_share_dir()) / info.config_file).read_text()) or {}
                names |= set(doc.get(info.name, {}).get("ros__parameters", {}))
            except (OSError, yaml.YAMLError, AttributeError):
                continue
        _PACKAGE_PARAMETERS = frozenset(names)
    return _PACKAGE_PARAMETERS


def fastdds_profile_path() -> str:
    """Where the package's Fast DDS large-data profile is: the installed share folder (a ROS 2
    install), else this source checkout's ``config/`` (the pip set-up)."""
    from ..launch_config import FASTDDS_PROFILE_FILE, config_dir
    return str(config_dir(_share_dir()) / FASTDDS_PROFILE_FILE)


def _share_dir() -> Optional[str]:
    """The package's installed share folder (a ROS 2 install), None in the pip set-up."""
    try:
        from ament_index_python.packages import get_package_share_directory
        return get_package_share_directory("mocap_nodes")
    except Exception:  # noqa: BLE001 - not installed as a ROS package / no ament_index
        return None


def _intrinsics_changed(a: CameraIntrinsics, b: CameraIntrinsics) -> bool:
    """Whether two camera_info readings differ beyond float noise (K, size, distortion)."""
    ka, kb = (a.fx, a.fy, a.cx, a.cy), (b.fx, b.fy, b.cx, b.cy)
    return ((a.width, a.height) != (b.width, b.height) or not np.allclose(ka, kb, rtol=1e-6, atol=1e-6)
            or len(a.dist_coeffs) != len(b.dist_coeffs)
            or not np.allclose(a.dist_coeffs, b.dist_coeffs, rtol=1e-6, atol=1e-9))


def _intrinsics_text(k: CameraIntrinsics) -> str:
    return f"{k.width}x{k.height}, fx {k.fx:.6g} fy {k.fy:.6g} cx {k.cx:.6g} cy {k.cy:.6g}, D {list(k.dist_coeffs)}"


class MocapNode(Node):
    """Base node: declares ``parameters`` with descriptors, read-only (set them at start-up);
    ``counters`` (thread-safe :meth:`count`); :meth:`warn` (throttled by the
    ``log_throttle_sec`` parameter when it exists, else 5 s); :meth:`on_camera_info` keeps
    the intrinsics of the latest CameraInfo in ``self.intrinsics`` (None after a refused
    one); :meth:`start_diagnostics` publishes one DiagnosticStatus on ``/diagnostics`` per
    period; :meth:`create_lossy_subscription` counts what a best-effort subscription loses in
    transport; shared decoding (:meth:`decode_keypoints`, :meth:`valid_persons`) and TF
    (:meth:`make_tf_buffer`, :meth:`lookup_pose`)."""

    #: how long after the last transport loss :meth:`recent_transport_loss` says so [s]
    TRANSPORT_LOSS_RECENT_S = 10.0
    #: counters of dropped input and internal errors, and how :meth:`recent_problems` names them
    PROBLEM_COUNTERS = {"bad_input": "bad messages dropped", "bad_person": "persons skipped (bad keypoints or id)",
                        "errors": "internal errors"}
    #: how long after the last bad input :meth:`recent_problems` reports it (the /diagnostics
    #: WARN) [s]; an internal error (a bug) is reported for good
    PROBLEM_RECENT_S = 10.0

    def __init__(self, node_name: str, parameters: dict, counters: Iterable[str], **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        # read-only: the nodes read their parameters when they configure; a later
        # ``ros2 param set`` is refused with a reason instead of being silently ignored
        for name, (default, desc) in parameters.items():
            self._coerce_override(name, default)
            try:
                self.declare_parameter(name, default, ParameterDescriptor(description=desc, read_only=True))
            except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
                given = self._parameter_overrides.get(name)
                raise ParameterError(f"parameter {name}: expected {type_name(default)} (default {default!r}), got "
                                     f"{getattr(given, 'value', '?')!r}") from exc
        self._counter_lock = threading.Lock()
        self.counters = {k: 0 for k in counters}
        self._counted_at: dict[str, float] = {}  # counter -> time.monotonic() of its last increase
        self._problem_pending = False  # a PROBLEM_COUNTERS count whose warning comes next
        self.last_problem = ""  # the warning of the last bad input / internal error
        self._traced: set = set()  # error kinds whose traceback was logged (_first_traceback)
        self.counters.setdefault("bad_camera_info", 0)
        self.counters.setdefault("camera_info_changes", 0)  # on_camera_info
        self.counters.setdefault("duplicate_node_name", 0)  # check_duplicate_name
        self._last_transport_loss = float("-inf")  # time.monotonic() of the last one
        self.last_error = ""
        self._warned: dict = {}  # warn(): kind -> (monotonic time of its last log line, held back since)
        self._check_common_parameters(parameters)
        self._warn_unknown_parameters(parameters)
        self.intrinsics: Optional[CameraIntrinsics] = None
        self.camera_info_seen = False  # any camera_info received (valid or not)
        self.camera_info_topic = "camera_info"  # resolved name (subscribe_camera_info)
        self._duplicates = 0  # other nodes with this node's name on the graph (check_duplicate_name)
        self._duplicate_warned = False
        self.camera_info_error: Optional[str] = None  # why the last camera_info was refused
        self._camera_info_deadline: Optional[float] = None  # wait_first_camera_info: monotonic [s]
        self._diag_pub = None
        self._frame_queue: Optional[deque] = None  # the worker's frame queue (enqueue_frame)
        self._to_destroy: list = []  # entities destroy_soon() hands to the executor thread
        self._destroy_timer = None   # created with the first of them
        self._queue_wait_s: deque = deque(maxlen=200)  # [s] recent frames' wait in it (take_frame)
        self._last_drop = float("-inf")  # time.monotonic() of the last frame dropped from it
        # worker thread (nodes that process off the callbacks): guarded by _cv, ends on _stop
        self._cv = threading.Condition()
        self._stop = False
        self._worker: Optional[threading.Thread] = None
        self._tf_node = None  # private node of the TF listener (make_tf_buffer), its executor and thread
        self._tf_executor = None
        self._tf_thread: Optional[threading.Thread] = None
        self._tf_listener = None

    def _coerce_override(self, name: str, default) -> None:
        """An integer given for a float parameter (``-p height:=2``, ``height: 2`` in a YAML)
        becomes that float, as does a list of integers for a list of floats
        (:func:`.params.coerce_value`): what the user meant, where rclpy would refuse the type."""
        given = self._parameter_overrides.get(name)
        if given is not None:
            value = coerce_value(default, given.value)
            if value is not given.value:
                self._parameter_overrides[name] = Parameter(name, value=value)

    def p(self, name: str):
        """Current value of parameter ``name``."""
        return self.get_parameter(name).value

    def positive(self, *names: str) -> None:
        """Raise ParameterError unless every named numeric parameter is > 0: an integer
        parameter an integer >= 1, a float one a finite number > 0."""
        for name in names:
            v = self.p(name)
            if isinstance(v, int) and not isinstance(v, bool):
                check_int(f"parameter {name}", v, 1)
            else:
                check_number(f"parameter {name}", v, 0.0, low_open=True)

    def make_tf_buffer(self):
        """A tf2_ros Buffer, or None where tf2_ros does not import (it is not a pip wheel: full
        ROS 2 installs only). Its TransformListener runs on a private node
        ``<name>_tf_listener`` spun by its own executor thread (this node's context), so /tf
        keeps arriving while a callback of this node waits in a lookup: with the listener on
        this node, a single-threaded executor could not deliver /tf during the wait.
        (tf2_ros's own ``spin_thread`` would take the default context, which the in-process
        bring-up does not use.)"""
        try:
            import tf2_ros
        except ImportError:
            return None
        from rclpy.executors import SingleThreadedExecutor
        if self._tf_node is None:
            self._tf_node = rclpy.create_node(f"{self.get_name()}_tf_listener", context=self.context,
                                              namespace=self.get_namespace(),
                                              start_parameter_services=False)
            self._tf_executor = SingleThreadedExecutor(context=self.context)
            self._tf_executor.add_node(self._tf_node)
            self._tf_thread = threading.Thread(target=self._spin_tf, name=f"{self.get_name()}_tf", daemon=True)
            self._tf_thread.start()
        buf = tf2_ros.Buffer()
        self._tf_listener = tf2_ros.TransformListener(buf, self._tf_node)
        return buf

    def _spin_tf(self) -> None:
        try:
            self._tf_executor.spin()
        except Exception as exc:  # noqa: BLE001 - shutdown races (context shut down first) end the thread quietly
            if self.context.ok():  # not a shutdown: TF stops arriving, say why
                self.count("errors")
                self.get_logger().error(f"the TF listener stopped ({type(exc).__name__}: {exc}); camera poses "
                                        f"from TF are no longer received:\n{traceback.format_exc()}")

    @staticmethod
    def lookup_pose(buffer, target_frame: str, source_frame: str, stamp, timeout_s: float):
        """(4, 4) pose [m] of ``source_frame`` in ``target_frame`` at ``stamp``
        (builtin_interfaces/Time) from a :meth:`make_tf_buffer` buffer, waiting up to
        ``timeout_s``; raises :class:`TransformUnavailable` when there is none."""
        import tf2_ros
        from rclpy.duration import Duration
        from rclpy.time import Time
        from ..ros_io.physics import transform_msg_to_matrix
        try:
            t = buffer.lookup_transform(target_frame, source_frame, Time.from_msg(stamp),
                                        timeout=Duration(seconds=float(timeout_s)))
            return transform_msg_to_matrix(t)
        except (tf2_ros.TransformException, InputValueError) as exc:
            raise TransformUnavailable(f"no transform {target_frame} <- {source_frame or '(empty frame_id)'} "
                                       f"within {timeout_s:g} s: {exc}") from exc

    def transform_parameter(self, name: str) -> Optional[np.ndarray]:
        """The rigid (4, 4) transform of parameter ``name`` (16 numbers, row-major), or None
        for ``[0.0]`` (unset); ParameterError naming it otherwise. A rotation typed with few
        decimals (off from orthonormal by less than 1e-3) is orthonormalised, and logged."""
        v = [float(x) for x in self.p(name)]
        if v == [0.0]:
            return None
        if len(v) != 16:
            raise ParameterError(f"parameter {name}: expected 16 numbers (row-major 4x4) or [0.0], got {len(v)}")
        T = np.array(v).reshape(4, 4)
        try:
            return check_transform(f"parameter {name}", T)
        except MocapError as exc:
            R = T[:3, :3]
            off = float(np.abs(R @ R.T - np.eye(3)).max()) if np.all(np.isfinite(R)) else math.inf
            if off < 1e-3 and np.linalg.det(R) > 0 and np.allclose(T[3], [0.0, 0.0, 0.0, 1.0]):
                U, _, Vt = np.linalg.svd(R)
                T[:3, :3] = U @ Vt
                self.get_logger().info(f"parameter {name}: rotation orthonormalised (it was off by {off:.1e})")
                return check_transform(f"parameter {name}", T)
            raise ParameterError(f"{exc} (the rotation must be orthonormal to 1e-3: R R^T = I, det R = +1)") from exc

    def camera_pose_assumed(self) -> bool:
        """True when every one of the :data:`CAMERA_POSE_PARAMETERS` has its default value
        (``T_world_cam`` unset, 1.3 m, level): the camera pose is most likely the defaults'
        guess, not the user's camera (the package configs, which the launch file and
        ``mocap-bringup`` always pass, list the defaults, so what was given cannot tell)."""
        for name, (default, _) in CAMERA_POSE_PARAMETERS.items():
            value = self.p(name) if self.has_parameter(name) else default
            if isinstance(default, list):
                value = list(value)
            if value != default:
                return False
        return True

    def warn_assumed_camera_pose(self) -> None:
        """A start-up warning when :meth:`camera_pose_assumed`: a wrong camera pose puts the
        body off the floor (the physics falls back, contacts fail) without any other sign."""
        if self.camera_pose_assumed():
            self.get_logger().warning(
                "camera pose parameters at their defaults: assuming a level camera 1.3 m above the floor (if "
                "yours differs, set camera_height_m / camera_pitch_rad / camera_roll_rad or T_world_cam, e.g. in "
                "a /** section of the parameters file; a wrong pose makes the physics fall back)")

    def camera_pose_parameters(self) -> np.ndarray:
        """(4, 4) camera pose in the world from the :data:`CAMERA_POSE_PARAMETERS`:
        ``T_world_cam`` when set, else ``camera_height_m`` / ``camera_pitch_rad`` /
        ``camera_roll_rad`` (ParameterError naming them for bad values)."""
        T = self.transform_parameter("T_world_cam")
        if T is not None:
            return T
        try:
            return GroundPlane.from_camera_height_pitch(float(self.p("camera_height_m")),
                                                        float(self.p("camera_pitch_rad")),
                                                        float(self.p("camera_roll_rad"))).T_world_cam()
        except ParameterError as exc:
            raise ParameterError(f"parameters camera_height_m / camera_pitch_rad / camera_roll_rad: {exc}") from exc

    def camera_tf_buffer(self, param: str = "camera_pose_source", required: bool = True):
        """The camera-pose source of a node whose camera pose comes from parameters or TF
        (parameter ``param`` = ``parameters`` | ``tf``, timeout ``tf_timeout_s``): None for
        parameters, a tf2 buffer (:meth:`make_tf_buffer`) for tf. ParameterError for another
        value, a non-positive timeout, or tf without tf2_ros (``required`` False: None then,
        for a node that can do without the pose)."""
        src = str(self.p(param))
        if src not in ("parameters", "tf"):
            raise ParameterError(f"parameter {param}: expected parameters | tf, got {src!r}")
        if src == "parameters":
            return None
        self.positive("tf_timeout_s")
        if not required:
            return self.make_tf_buffer()
        return self.require_tf_buffer(f"{param} tf", "set the camera pose by parameters instead")

    def require_tf_buffer(self, what: str, instead: str):
        """:meth:`make_tf_buffer`, or ParameterError "``what`` needs tf2_ros ...: ``instead``"
        where tf2_ros does not import."""
        buf = self.make_tf_buffer()
        if buf is None:
            raise ParameterError(f"{what} needs tf2_ros (a full ROS 2 install; it is not a pip wheel): {instead}")
        return buf

    def camera_pose(self, buffer, fixed_T_world_cam: np.ndarray, frame_id: str, stamp) -> Optional[np.ndarray]:
        """(4, 4) pose [m] of the camera frame ``frame_id`` in ``world_frame`` at ``stamp``
        (builtin_interfaces/Time): ``fixed_T_world_cam`` without a ``buffer``
        (:meth:`camera_tf_buffer`), else the TF lookup (waiting up to ``tf_timeout_s``);
        None without a transform: counted ``camera_tf_unavailable`` and warned (the caller
        skips the input)."""
        if buffer is None:
            return fixed_T_world_cam
        try:
            return self.lookup_pose(buffer, str(self.p("world_frame")), frame_id, stamp, float(self.p("tf_timeout_s")))
        except TransformUnavailable as exc:
            self.count("camera_tf_unavailable")
            self.warn(f"input skipped: {exc}")
            return None

    def _check_common_parameters(self, parameters: dict) -> None:
        """Start-up checks of the parameters most nodes share (ParameterError, exit code 2):
        every ``*_topic`` / ``*_topics`` a valid topic name (empty only where its description
        documents what empty means), ``world_frame`` not empty,
        ``diagnostics_period`` >= MIN_DIAGNOSTICS_PERIOD_S, ``num_threads`` in
        1..MAX_NUM_THREADS."""
        for name, spec in parameters.items():
            if name.endswith("_topic") or name.endswith("_topics"):
                value = self.p(name)
                # empty = off only where the parameter's description documents it
                optional = "empty" in str(spec[1]) or "['']" in str(spec[1])
                for t in ([value] if isinstance(value, str) else list(value)):
                    if str(t):
                        self.check_topic_prefix(name, str(t))
                    elif not optional:
                        raise ParameterError(f"parameter {name}: expected a topic name, got ''")
        if "world_frame" in parameters and not str(self.p("world_frame")).strip():
            raise ParameterError("parameter world_frame: expected a frame id, got ''")
        if "diagnostics_period" in parameters:
            v = self.p("diagnostics_period")
            if not (isinstance(v, (int, float)) and MIN_DIAGNOSTICS_PERIOD_S <= v < math.inf):
                raise ParameterError(f"parameter diagnostics_period: expected >= {MIN_DIAGNOSTICS_PERIOD_S} s, got {v!r}")
        for name, high in (("max_persons", MAX_TRACKED_PERSONS), ("num_threads", MAX_NUM_THREADS)):
            if name in parameters:
                check_int(f"parameter {name}", self.p(name), 1, high)

    def _warn_unknown_parameters(self, parameters: dict) -> list:
        """Warn (once, at start-up) about overrides (``-p``, ``--params-file``) that name no
        parameter of this node, with the closest names: a misspelled one would otherwise be
        ignored without a word. Not an error: one parameters file may serve several nodes
        (``/**``): another node's parameters are named in one line. Returns the unknown names."""
        import difflib
        unknown = sorted(n for n in self._parameter_overrides if n not in parameters and not is_rclpy_parameter(n))
        others = [n for n in unknown if n in _other_nodes_parameters()]
        if others:  # one line: a shared file (/**) for several nodes gives many
            self.warn(f"parameters of other mocap nodes, not of this one, are ignored here: {', '.join(others)}",
                      key="other_nodes_parameters")
        for name in (n for n in unknown if n not in others):
            if name in RENAMED_PARAMETERS:
                self.warn(f"parameter {name!r} is no longer a parameter and is ignored: use "
                          f"{RENAMED_PARAMETERS[name]}", key=("unknown_parameter", name))
                continue
            close = difflib.get_close_matches(name, list(parameters), n=2)
            self.warn(f"parameter {name!r} is not a parameter of this node and is ignored"
                      + (f" (did you mean {' or '.join(close)}?)" if close else ""), key=("unknown_parameter", name))
        return unknown

    def check_topic_prefix(self, param: str, example_topic: str) -> None:
        """ParameterError unless ``example_topic`` (a per-person topic built from the prefix
        parameter ``param``) is a valid ROS topic name once expanded for this node: what
        ``create_publisher`` would otherwise reject for every new person."""
        try:
            validate_full_topic_name(self.resolve_topic_name(example_topic))
        except Exception as exc:  # noqa: BLE001 - rclpy raises RCLError, InvalidTopicNameException or ValueError
            raise ParameterError(f"parameter {param}: {self.p(param)!r} does not give valid topic names "
                                 f"(e.g. {example_topic!r}: {exc})") from exc

    def decode_keypoints(self, msg):
        """The keypoint frame of a keypoint cloud (``ros_io.keypoints``; raises MocapError for
        a malformed message); a person in it with incomplete landmarks or an invalid id is
        left out, counted in ``bad_person`` and warned, and the others go on."""
        def skip(code: int, exc: Exception) -> None:
            self.count("bad_person")
            self.warn(f"person code {code}: left out of a keypoint message ({exc})")
        return msg_to_keypoint_frame(msg, on_bad_person=skip)

    def valid_persons(self, persons: list) -> list:
        """The persons of a decoded keypoint frame that pass ``PersonKeypoints.validate``; a
        bad one (wrong sizes, confidence non-finite or outside [0, 1]) is skipped, counted in
        ``bad_person`` and warned, and the frame's other persons go on (as the physics
        pipeline does, its ``bad_person`` counter)."""
        good = []
        for p in persons:
            try:
                p.validate()
            except (InputShapeError, InputValueError) as exc:
                self.count("bad_person")
                self.warn(f"person {p.person_id}: skipped in this frame, bad keypoints ({exc})")
                continue
            good.append(p)
        return good

    def make_roster(self) -> PersonRoster:
        """The node's :class:`~mocap_nodes.core.ids.PersonRoster` from its ``max_persons``
        and ``forget_after_s`` parameters (the pipeline's rule: stamps, frames)."""
        return PersonRoster(int(self.p("max_persons")), float(self.p("forget_after_s")))

    def admit_persons(self, roster: PersonRoster, persons: list, drop: Callable[[str], None],
                      in_frame: Optional[list] = None) -> list:
        """The persons of a frame that may be processed with at most ``max_persons`` tracked
        (call ``roster.begin_frame()`` first). A new one takes the place of the tracked person
        seen longest ago (``drop(pid)`` frees it; counted ``evicted``, warned); one that finds
        every place taken by a person of this frame is skipped (``too_many_persons``, warned).
        ``in_frame``: the ids of every person in the frame, those skipped for bad keypoints
        too (default: the ids of ``persons``); none of them is evicted, as in the physics
        pipeline, so that every node that pairs by id keeps the same persons."""
        ids = [p.person_id for p in persons] if in_frame is None else list(in_frame)
        out = []
        for p in persons:
            admitted, victim = roster.admit(p.person_id, ids)
            if victim is not None:
                drop(victim)
                self.count("evicted")
                self.warn(f"max_persons {roster.max_persons} persons tracked: {victim} (seen longest ago) dropped for "
                          f"{p.person_id}", key="evicted")
            if not admitted:
                self.count("too_many_persons")
                self.warn(f"person {p.person_id}: more persons in this frame than max_persons {roster.max_persons}; "
                          "skipped")
                continue
            out.append(p)
        return out

    def forget_persons(self, roster: PersonRoster, stamp_ns: int, drop: Callable[[str], None]) -> None:
        """After a frame stamped ``stamp_ns``: ``drop`` every person the roster forgets
        (unseen for ``forget_after_s`` of stamp time; counted ``forgotten``)."""
        for pid in roster.forget(stamp_ns):
            drop(pid)
            self.count("forgotten")

    def admit_valid_persons(self, roster: PersonRoster, persons: list, drop: Callable[[str], None]) -> list:
        """:meth:`valid_persons` of a frame's ``persons`` admitted by :meth:`admit_persons`,
        the invalid ones still counting as in the frame (not evicted)."""
        return self.admit_persons(roster, self.valid_persons(persons), drop, [p.person_id for p in persons])

    def count(self, name: str, n: int = 1, warned: bool = True) -> None:
        """Add ``n`` to counter ``name``; ``warned`` False: a :data:`PROBLEM_COUNTERS` count
        whose warning is not logged now (already logged for its run of frames), so the next
        warning is not taken for its ``last_problem``."""
        with self._counter_lock:
            self.counters[name] = self.counters.get(name, 0) + n
            self._counted_at[name] = time.monotonic()
            if name in self.PROBLEM_COUNTERS and warned:
                self._problem_pending = True

    def _first_traceback(self, key) -> bool:
        """True the first time for ``key`` (an error kind whose traceback is logged once),
        atomically: two callbacks that fail at once log it once."""
        with self._counter_lock:
            if key in self._traced:
                return False
            self._traced.add(key)
            return True

    def recent_problems(self) -> Optional[str]:
        """A /diagnostics WARN message while one of :data:`PROBLEM_COUNTERS` grew in the last
        :data:`PROBLEM_RECENT_S` seconds, or after any internal error (a bug, for good): their
        totals and the last such warning; else None. A node that dropped bad input a minute
        ago and runs cleanly since is OK again (the counters keep the history)."""
        now = time.monotonic()
        with self._counter_lock:
            kinds = [k for k in self.PROBLEM_COUNTERS
                     if now - self._counted_at.get(k, -math.inf) <= self.PROBLEM_RECENT_S
                     or (k == "errors" and self.counters.get(k, 0))]
            if not kinds:
                return None
            totals = ", ".join(f"{self.counters.get(k, 0)} {self.PROBLEM_COUNTERS[k]}" for k in kinds)
        return f"{totals} so far; last: {self.last_problem}" if self.last_problem else f"{totals} so far"

    def warn(self, text: str, key=None) -> None:
        """Log a warning, at most once per ``log_throttle_sec`` for each kind: ``key``, by
        default the calling line (so one kind of bad input does not hide another); the next
        line of a kind says how many were held back meanwhile (they are all counted)."""
        self.last_error = text
        if self._problem_pending:  # the warning of the bad input / error just counted
            self.last_problem, self._problem_pending = text, False
        throttle = float(self.p("log_throttle_sec")) if self.has_parameter("log_throttle_sec") else 5.0
        if key is None:
            caller = sys._getframe(1)
            key = (caller.f_code.co_filename, caller.f_lineno)
        now = time.monotonic()
        with self._counter_lock:
            last, held = self._warned.get(key, (-math.inf, 0))
            if now - last < throttle:
                self._warned[key] = (last, held + 1)
                return
            self._warned[key] = (now, 0)
        self.get_logger().warning(text + (f" ({held} more like this since the last such warning)" if held else ""))

    def create_subscription(self, msg_type, topic, callback, qos_profile, **kwargs):
        """``Node.create_subscription`` with ``callback`` run through :meth:`guarded`: an
        exception a message causes is counted (``bad_input`` / ``errors``) and warned, and
        never reaches the executor (which would end the node's spin)."""
        what = f"message on {topic}"

        def safe(msg):
            self.guarded(what, callback, msg)

        return super().create_subscription(msg_type, topic, safe, qos_profile, **kwargs)

    def create_publisher(self, msg_type, topic, qos_profile, *, event_callbacks=None, **kwargs):
        """``Node.create_publisher`` without rclpy's default publisher event handlers unless
        ``event_callbacks`` is given. Each default handler (the publishing side's warning
        about a subscription with incompatible QoS or type) is a waitable that the executor
        handles on every spin; the physics node publishes 12 topics per person, and in one
        process that GIL time costs latency (docs/bringup.md, measured). The subscribing side
        still warns about an incompatible publisher (rclpy's default subscription handlers)."""
        if event_callbacks is None:
            event_callbacks = PublisherEventCallbacks(use_default_callbacks=False)
        return super().create_publisher(msg_type, topic, qos_profile, event_callbacks=event_callbacks, **kwargs)

    def create_lossy_subscription(self, msg_type, topic: str, callback, qos, what: str,
                                  lost_remedy: str = "", incompatible_remedy: str = ""):
        """``create_subscription`` for large best-effort messages (images, scene clouds): the
        RMW's message-lost events (samples that never arrived whole) are counted in
        ``<what>_lost_in_transport`` and warned (rate-limited) with the remedy; publishers
        whose QoS does not match (e.g. best effort against a reliable subscription: nothing
        arrives) in ``<what>_incompatible_publishers``, warned. With Fast DDS
        that happens to images above its 512 KiB shared-memory segment sent between
        processes (docs/bringup.md, "Images between processes"). ``lost_remedy`` /
        ``incompatible_remedy``: what the warnings advise (default: the image subscriptions').
        An RMW without the event gets a plain subscription (logged once; losses are then
        invisible)."""
        counter = f"{what}_lost_in_transport"
        self.count(counter, 0)
        topic = self.resolve_topic_name(topic)  # the warnings name it as remapped
        lost_remedy = lost_remedy or ("start the publisher (camera driver, bag player) with "
                                      f"FASTRTPS_DEFAULT_PROFILES_FILE={fastdds_profile_path()}, or "
                                      "publish reliably and set image_reliability: reliable (docs/bringup.md)")
        incompatible_remedy = incompatible_remedy or "a best-effort publisher needs image_reliability: best_effort"

        def on_lost(info) -> None:
            self.count(counter, int(info.total_count_change))
            self._last_transport_loss = time.monotonic()
            self.warn(f"{info.total_count} {what} messages lost in transport on {topic} so far (best-effort "
                      f"samples that did not arrive whole; with Fast DDS: messages above 512 KiB between "
                      f"processes): {lost_remedy}")
        incompatible = f"{what}_incompatible_publishers"
        self.count(incompatible, 0)

        def on_incompatible(info) -> None:
            self.count(incompatible, int(info.total_count_change))
            self.warn(f"a publisher on {topic} offers QoS incompatible with this subscription (policy "
                      f"{qos_policy_name_from_kind(info.last_policy_kind)}): none of its messages arrive "
                      f"({incompatible_remedy})")
        try:
            return self.create_subscription(msg_type, topic, callback, qos,
                                            event_callbacks=SubscriptionEventCallbacks(
                                                message_lost=on_lost, incompatible_qos=on_incompatible))
        except UnsupportedEventTypeError:
            self.get_logger().info(f"this RMW does not report lost messages: {topic} losses are not counted")
            return self.create_subscription(msg_type, topic, callback, qos)

    def recent_transport_loss(self) -> bool:
        """True when a lossy subscription lost messages in the last
        :data:`TRANSPORT_LOSS_RECENT_S` seconds."""
        return time.monotonic() - self._last_transport_loss <= self.TRANSPORT_LOSS_RECENT_S

    def guarded(self, what: str, fn, *args) -> None:
        """Run ``fn(*args)`` for one input (callback or worker item): a MocapError is bad
        input (counted as ``bad_input``, warned), any other exception an internal error
        (``errors``); neither escapes, so no callback or worker thread ever dies."""
        try:
            fn(*args)
        except MocapError as exc:
            self.count("bad_input")
            self.warn(f"dropped {what}: {exc}", key=("guarded", what, type(exc)))
        except Exception as exc:  # noqa: BLE001 - never let a callback or worker die
            if not self.context.ok():  # shutting down (SIGTERM): a publish on the dead context, no bug
                return
            self.count("errors")
            key = ("error", what, type(exc))
            self.warn(f"internal error on {what} ({type(exc).__name__}): {exc}", key=key)
            if self._first_traceback(key):  # a bug, not bad input: its traceback once per kind, for the report
                self.get_logger().error(f"traceback of the internal error on {what}:\n{traceback.format_exc()}")

    def decode(self, decoder, msg, what: str, counter: str = "bad_input"):
        """``decoder(msg)``, or None after counting ``counter`` and warning when the message is
        malformed (MocapError, or a value error inside the decoder): the one decode step of
        every subscription callback."""
        try:
            return decoder(msg)
        except MocapError as exc:
            self.count(counter)
            self.warn(f"dropped a malformed {what}: {exc}", key=("decode", what))
            return None
        except (ValueError, TypeError, OverflowError, IndexError, KeyError) as exc:
            # a decoder tripping over a value it did not expect: most likely a malformed
            # message, but it could be a decoder bug, so its traceback is logged once per kind
            self.count(counter)
            key = ("decode", what, type(exc))
            self.warn(f"dropped a malformed {what} ({type(exc).__name__}: {exc})", key=key)
            if self._first_traceback(key):
                self.get_logger().warning(
                    f"the decoder of {what} raised {type(exc).__name__}, not a MocapError; if this {what} "
                    f"is well-formed, this is a bug (please report it):\n{traceback.format_exc()}")
            return None

    def subscribe_camera_info(self, topic: str) -> None:
        """Subscribe :meth:`on_camera_info` to ``topic`` with sensor-data QoS, whatever the
        image QoS: best effort matches both reliable and best-effort camera_info publishers
        (a reliable subscription misses a best-effort publisher's messages)."""
        self.camera_info_topic = self.resolve_topic_name(topic)
        self.create_subscription(CameraInfo, topic, self.on_camera_info, qos_profile_sensor_data)

    def on_camera_info(self, msg: CameraInfo) -> None:
        try:
            new = intrinsics_from_camera_info(msg)
            old, self.intrinsics = self.intrinsics, new
            self.camera_info_error = None
            if old is not None and _intrinsics_changed(old, new):
                # another camera, resolution or zoom mid-stream: used from now on, said once
                self.count("camera_info_changes")
                self.warn(f"camera_info changed ({_intrinsics_text(old)} -> {_intrinsics_text(new)}): the new "
                          "intrinsics apply from the next frame", key="camera_info_changes")
        except MocapError as exc:
            # not the previous one either: it may belong to another camera / resolution
            self.intrinsics = None
            self.camera_info_error = str(exc)
            self.count("bad_camera_info")
            self.warn(f"ignoring camera_info (no intrinsics until a valid one arrives): {exc}")
        with self._cv:
            self.camera_info_seen = True
            self._cv.notify_all()  # a worker may wait for the first one (wait_first_camera_info)

    def no_intrinsics_reason(self) -> str:
        """Why :attr:`intrinsics` is None, for a per-frame warning: none received yet, or the
        last camera_info was refused (and why)."""
        if self.camera_info_error is not None:
            return f"the last camera_info was refused ({self.camera_info_error})"
        return f"no camera_info received yet on {self.camera_info_topic}"

    def wait_first_camera_info(self, received_monotonic_s: float) -> None:
        """In a worker (holding ``self._cv``), for a frame that arrived at
        ``received_monotonic_s`` [s, time.monotonic()] before any camera_info: wait for the
        first one, until :data:`FIRST_CAMERA_INFO_WAIT_S` after the node's *first* frame.
        The frame and camera_info topics have no order between them, so the first frame of a
        replay often comes first and would otherwise be skipped; a camera without any
        camera_info costs only that one wait."""
        if self.camera_info_seen:
            return
        if self._camera_info_deadline is None:
            self._camera_info_deadline = received_monotonic_s + FIRST_CAMERA_INFO_WAIT_S
        while not self.camera_info_seen and not self._stop:
            left = self._camera_info_deadline - time.monotonic()
            if left <= 0:
                return
            self._cv.wait(timeout=left)

    def enqueue_frame(self, queue: deque, frame) -> None:
        """Hand ``frame`` to the worker: ``(frame, arrival time.monotonic())`` appended to
        ``queue``; beyond the node's ``queue_size`` the oldest frames are dropped (counted
        ``dropped``)."""
        with self._cv:
            queue.append((frame, time.monotonic()))
            self._frame_queue = queue
            dropped = 0
            while len(queue) > int(self.p("queue_size")):
                queue.popleft()
                dropped += 1
            self._cv.notify_all()
        if dropped:
            self.count("dropped", dropped)
            if int(self.p("queue_size")) > 1:  # a one-frame slot drops by design (live: the newest frame)
                self._last_drop = time.monotonic()
                self.warn(f"the node falls behind: {self.counters['dropped']} frames dropped so far, the oldest "
                          f"first (queue_size {self.p('queue_size')} full; diagnostics WARN for "
                          f"{self.TRANSPORT_LOSS_RECENT_S:g} s)", key="dropped_frames")

    def next_frame(self, queue: deque):
        """The worker's wait for its next frame; call with ``self._cv`` held. Waits until
        ``queue`` has a frame, takes it (:meth:`take_frame`) and waits for the first
        camera_info (:meth:`wait_first_camera_info`); returns ``(frame, arrival time)``, or
        None once the node stops (also while it waited)."""
        while not queue and not self._stop:
            self._cv.wait(timeout=0.5)
        if self._stop:
            return None
        item, t_rx = self.take_frame(queue)
        self.wait_first_camera_info(t_rx)
        return None if self._stop else (item, t_rx)

    def take_frame(self, queue: deque):
        """The worker's next ``(frame, arrival time.monotonic())`` from ``queue`` (call with
        ``self._cv`` held, ``queue`` not empty); its wait in the queue goes into the
        diagnostics (``queue_wait_ms_*``)."""
        item, t_rx = queue.popleft()
        self._queue_wait_s.append(time.monotonic() - t_rx)
        return item, t_rx

    def start_worker(self, target, name: str) -> None:
        """Run ``target`` (a loop that waits on ``self._cv`` and returns once ``self._stop``)
        in a daemon thread; :meth:`destroy_node` stops and joins it."""
        self._worker = threading.Thread(target=target, name=name, daemon=True)
        self._worker.start()

    def destroy_node(self):
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        if self._worker is not None:
            self._worker.join(timeout=5.0)
        self._stop_tf_listener()
        return super().destroy_node()

    def _stop_tf_listener(self) -> None:
        """Stop the TF listener's executor thread and destroy its private node (:meth:`make_tf_buffer`)."""
        self._tf_listener = None
        if self._tf_executor is not None:
            self._tf_executor.shutdown(timeout_sec=1.0)
            self._tf_thread.join(timeout=5.0)
            self._tf_executor, self._tf_thread = None, None
        if self._tf_node is not None:
            self._tf_node.destroy_node()
            self._tf_node = None

    # -- diagnostics ---------------------------------------------------------------------------
    def start_diagnostics(self, period_s: float) -> None:
        """Publish :meth:`diagnostics_status` on /diagnostics every ``period_s`` [s]. Call it
        last in the node's activation, after the input subscriptions: launchers take the
        /diagnostics publisher as "ready" (:class:`mocap_nodes.bringup.Bringup`)."""
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_steady_timer(float(period_s), self.publish_diagnostics)

    def destroy_soon(self, *entities) -> None:
        """Destroy subscriptions, publishers and clients (None skipped) on the node's executor
        thread, within :data:`DESTROY_PERIOD_S`: a worker thread's ``destroy_subscription``
        while the executor built its wait set made the subscription's QoS event handler raise
        ``InvalidHandle`` inside ``rclpy.spin``, and the node died (ros2/rclpy#1284; a
        physics node releasing persons, after ~20 of them under load). Any thread."""
        entities = [e for e in entities if e is not None]
        if not entities:
            return
        for e in entities:  # here, not in the timer (an exception there would end the spin)
            if not isinstance(e, (Subscription, Publisher, Client)):
                raise MocapError(f"destroy_soon: cannot destroy a {type(e).__name__}")
        with self._counter_lock:
            self._to_destroy.extend(entities)
            start = self._destroy_timer is None
            if start:
                self._destroy_timer = True  # claimed: the timer is created once, below
        if start:
            self._destroy_timer = self.create_steady_timer(self.DESTROY_PERIOD_S, self._destroy_pending)

    DESTROY_PERIOD_S = 0.1  #: how soon :meth:`destroy_soon` destroys [s]

    def _destroy_pending(self) -> None:
        """(Executor thread, timer) destroy what :meth:`destroy_soon` queued."""
        with self._counter_lock:
            todo, self._to_destroy = self._to_destroy, []
        for e in todo:
            if isinstance(e, Subscription):
                self.destroy_subscription(e)
            elif isinstance(e, Publisher):
                self.destroy_publisher(e)
            else:
                self.destroy_client(e)

    def create_steady_timer(self, period_s: float, callback):
        """A timer on the steady (wall) clock, also with ``use_sim_time``: diagnostics and
        housekeeping go on when /clock stops or pauses (the end of a replayed bag), where a
        ROS-time timer would stop and leave its last report stale. ``callback`` runs through
        :meth:`guarded` like a subscription callback: an exception never ends the spin."""
        what = f"timer {getattr(callback, '__name__', 'callback')}"
        return self.create_timer(float(period_s), lambda: self.guarded(what, callback),
                                 clock=Clock(clock_type=ClockType.STEADY_TIME))

    def diagnostics_values(self) -> tuple[int, str, dict]:
        """(level, message, extra key/values) of this node's status; counters are added."""
        return DiagnosticStatus.OK, "ok", {}

    def diagnostics_status(self) -> DiagnosticStatus:
        """:meth:`diagnostics_values` with the counters and, for nodes with a frame queue, its
        depth and the recent frames' wait in it (``queue_depth``, ``queue_wait_ms_p50`` /
        ``_max``); with ``queue_size`` above 1 (a replay, a queue meant to lose nothing), a
        frame dropped from it in the last :data:`TRANSPORT_LOSS_RECENT_S` seconds makes an OK
        status WARN (the node falls behind its input); a one-frame slot drops by design."""
        level, message, values = self.diagnostics_values()
        if self._frame_queue is not None:
            waits = np.array(list(self._queue_wait_s), float) * 1e3
            values = {**values, "queue_depth": str(len(self._frame_queue)),
                      "queue_wait_ms_p50": f"{np.median(waits):.1f}" if waits.size else "n/a",
                      "queue_wait_ms_max": f"{waits.max():.1f}" if waits.size else "n/a"}
            if time.monotonic() - self._last_drop <= self.TRANSPORT_LOSS_RECENT_S:
                level, message = _with_warning(level, message, f"falling behind: {self.counters.get('dropped', 0)} "
                                                               "frames dropped (queue full)")
        if self._duplicates:
            level, message = _with_warning(level, message, f"{self._duplicates} other node(s) named "
                                                           f"{self.get_name()} on this ROS_DOMAIN_ID")
        if self.last_error:
            values = {**values, "last_warning": self.last_error}
        with self._counter_lock:
            values = {**{k: str(v) for k, v in self.counters.items()}, **{k: str(v) for k, v in values.items()}}
        return DiagnosticStatus(level=level, name=self.get_name(), message=message, hardware_id="mocap_nodes",
                                values=[KeyValue(key=k, value=v) for k, v in sorted(values.items())])

    def check_duplicate_name(self) -> int:
        """How many other nodes on the graph have this node's name and namespace (a second
        node set on the same ROS_DOMAIN_ID: each takes the other's inputs, one person becomes
        two, every output gets two publishers); warned once while it lasts, counted in
        ``duplicate_node_name`` (the times it began), the status WARN meanwhile."""
        me = (self.get_name(), self.get_namespace())
        try:
            others = sum(1 for nn in self.get_node_names_and_namespaces() if tuple(nn) == me) - 1
        except Exception:  # noqa: BLE001 - a graph query during shutdown
            return 0
        if others > 0 and not self._duplicate_warned:
            self.count("duplicate_node_name")
            fq = me[1].rstrip("/") + "/" + me[0]
            self.get_logger().warning(f"another node named {fq} is on this ROS 2 graph (a second mocap node set on "
                                      "the same ROS_DOMAIN_ID?): both take each other's inputs and publish the "
                                      "same outputs; give each set its own ROS_DOMAIN_ID or namespace")
        self._duplicate_warned = others > 0
        return max(others, 0)

    def publish_diagnostics(self) -> None:
        self._duplicates = self.check_duplicate_name()
        if self._diag_pub is not None:
            self._diag_pub.publish(DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()),
                                                   status=[self.diagnostics_status()]))


def _with_warning(level: int, message: str, warning: str) -> tuple[int, str]:
    """(level, message) of a status with ``warning`` added: an OK status turns WARN with it
    as its message, a WARN one has it appended, an ERROR one stays as it is."""
    if level == DiagnosticStatus.OK:
        return DiagnosticStatus.WARN, warning
    if level == DiagnosticStatus.WARN:
        return level, f"{message}; {warning}"
    return level, message


#: environment variable: the pid of the launcher whose death must end this node process
#: (set by :class:`mocap_nodes.bringup.NodeProcess`)
PARENT_PID_ENV = "MOCAP_NODES_PARENT_PID"


def end_with_parent() -> None:
    """With :data:`PARENT_PID_ENV` set (Linux): ask the kernel for SIGTERM when the parent
    dies (``PR_SET_PDEATHSIG``), so that a launcher killed outright leaves no orphaned
    node; exit at once if it is already gone. Otherwise a no-op. (The kernel signals when
    the *thread* that started the process ends: start node processes from a thread that
    lives as long as the launcher, e.g. its main thread.)"""
    want = os.environ.get(PARENT_PID_ENV)
    if not want or not sys.platform.startswith("linux"):
        return
    import ctypes
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if str(os.getppid()) != want:  # died before the request (or the variable was inherited)
        print(f"{PARENT_PID_ENV}={want} but the parent is {os.getppid()}: the launcher that started this node is "
              f"gone, exiting (a node started by hand must not inherit {PARENT_PID_ENV})", file=sys.stderr)
        sys.exit(0)


#: how a node's command line looks (the end of its command-line errors)
ROS_ARGS_USAGE = ("usage: --ros-args [-p name:=value] [-r from:=to] [--params-file FILE] [--log-level LEVEL] "
                  "(docs/bringup.md)")


def run_node(node_cls, args=None) -> int:
    """``main()`` of a node: init, build (a configuration error is a clear message and exit
    code 2, not a traceback), spin until Ctrl-C / SIGTERM / shutdown, clean up (a second
    SIGINT during the clean-up, e.g. Ctrl-C reaching a launcher's whole process group and
    then the launcher's own stop signal, is ignored rather than a traceback)."""
    end_with_parent()
    label = getattr(node_cls, "__name__", "node")
    # Ctrl-C stops the node once; a second SIGINT (a terminal's Ctrl-C reaching a launcher's
    # whole process group, then the launcher's own stop signal) is ignored wherever it lands
    # (installed before rclpy.init, whose handler chains to it)
    interrupted = []

    def _sigint_once(signum, frame) -> None:  # noqa: ARG001 - signal handler signature
        if not interrupted:
            interrupted.append(signum)
            raise KeyboardInterrupt

    signal.signal(signal.SIGINT, _sigint_once)
    try:
        rclpy.init(args=args)
    except Exception as exc:  # noqa: BLE001 - rclpy's RCLError: unparsable --ros-args (-p x:=, a missing params file)
        detail = " ".join(str(exc).split())
        if type(exc).__name__ == "UnknownROSArgsError":  # its text is only the list of arguments
            detail = f"unknown ROS arguments {detail} after --ros-args"
        # "-p name:=" with nothing after it (rcl quotes the rule: '-p name:=')
        hint = " (an empty value needs quotes: -p 'name:=\"\"')" if re.search(r"override rule: '[^']*:='", detail) \
            else ""
        print(f"{label}: command-line error: {detail}{hint}; {ROS_ARGS_USAGE}", file=sys.stderr)
        return 2
    ignored = remove_ros_args(args=sys.argv if args is None else args)[1 if args is None else 0:]
    if ignored:  # ros2 run passes them through; a node parameter given without --ros-args is the usual cause
        print(f"{label}: warning: ignoring the command-line arguments {' '.join(ignored)}: this node takes only "
              f"ROS arguments; {ROS_ARGS_USAGE}", file=sys.stderr)
    try:
        node = node_cls()
    except KeyboardInterrupt:  # stopped while it configured (e.g. loading a model): no traceback
        rclpy.try_shutdown()
        return 130
    except Exception as exc:  # noqa: BLE001 - sorted below
        if not rclpy.ok():  # SIGINT / SIGTERM shut the context down while it configured
            return 130
        if not isinstance(exc, (MocapError, ValueError, TypeError, OverflowError, NameValidationException)):
            raise
        # MocapError: our own checks; the others: a parameter value rclpy or a conversion
        # refused (e.g. an invalid topic name, a number too large for an integer)
        what = ""
        if not isinstance(exc, MocapError):  # where it came from: a refused value, or a bug to report
            where = traceback.extract_tb(exc.__traceback__)[-1]
            what = f" ({type(exc).__name__} at {os.path.basename(where.filename)}:{where.lineno})"
        print(f"{getattr(node_cls, '__name__', 'node')}: configuration error{what}: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001 - re-raised unless the context was shut down
        if rclpy.ok():
            raise
        # SIGTERM shut the context down while a callback published or the executor waited
        # ("publisher's context is invalid"): the end of the run, not an error
    finally:
        interrupted.append(0)  # a Ctrl-C during the clean-up is ignored too (this handler no longer raises),
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # and after it (rclpy's shutdown hands SIGINT back)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
