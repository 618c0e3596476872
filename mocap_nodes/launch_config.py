"""Launch arguments -> node specifications (the logic of ``launch/mocap.launch.py``).

``launch``/``launch_ros`` are not installable as wheels, so the launch file stays thin: it
turns its ``LaunchConfiguration`` strings into a dict, calls :func:`node_specs` and wraps
each :class:`NodeSpec` in a ``launch_ros.actions.Node``. The in-process bring-up
(:mod:`mocap_nodes.bringup`) builds its nodes from the same specs, so both ways of running
the graph get the same parameters and remappings. No ROS import at module level (topic
names are checked with rclpy's validation where rclpy imports, else with the same rules).

Launch arguments (all strings on the command line, parsed by :func:`parse_launch_args`):

================ ======================== ==================================================
name             default                  meaning
================ ======================== ==================================================
image            ``/camera/image_raw``    input image topic (raw); with ``compressed:=true``
                                          the node reads ``<image>/compressed``
camera_info      ``/camera/camera_info``  sensor_msgs/CameraInfo topic
compressed       ``false``                subscribe sensor_msgs/CompressedImage
config           ``""``                   extra YAML keyed by node name, applied on top of
                                          the package's per-node configs
height_m         ``1.70``                 subject height [m]
mass_kg          ``70.0``                 subject mass [kg]
max_people       ``1``                    persons tracked at once (1..16)
use_sim_time     ``false``                follow ``/clock`` (bag replay)
replay           ``false``                replaying a recording: the keypoint, physics and
                                          scene-contact nodes queue up to
                                          :data:`REPLAY_QUEUE_SIZE` frames instead of the newest
                                          1 / 3 / 1 (a live camera's defaults), so a busy moment
                                          delays frames instead of dropping them
nodes            ``""``                   comma-separated subset of nodes; "" = all
                                          available
rsp_person_id    ``""``                   start robot_state_publisher with this person's
                                          URDF (5-letter id; "" = none); the physics node
                                          sends it the URDF of a rebuilt body
                                          (``robot_state_publisher_node``)
fastdds_profile  ``auto``                 Fast DDS XML profile of the node processes
                                          (:func:`node_environment`): ``auto`` = the
                                          package's ``config/fastdds_large_data.xml`` unless
                                          the environment already names one, ``none`` =
                                          Fast DDS defaults, else a file
ground_mode      ``""``                   physics_node ``ground_mode`` (``tf``: a moving
                                          camera; the contact, scene-contact and
                                          mass nodes then get ``camera_pose_source``
                                          tf); "" = its config
world_frame      ``""``                   ``world_frame`` of the contact, physics,
                                          scene-contact and mass nodes (xy-plane =
                                          the floor); "" = configs'
================ ======================== ==================================================
"""
from __future__ import annotations

import importlib.util
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Optional

from .core.errors import ParameterError
from .core.body_model import HEIGHT_RANGE_M, MASS_RANGE_KG
from .core.ids import is_valid_id

PACKAGE = "mocap_nodes"
REPO_CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"

#: physics_node and scene_contact_node ``queue_size`` with ``replay:=true``: ~4 s of keypoint
#: frames at 30 fps. The defaults (3 and 1, config/physics.yaml, config/scene_contact.yaml) keep
#: a live camera's latency bounded; a replayed bag should lose no frame while the machine is
#: busier than real time (the scene-contact node's localisation runs below 30 fps: it falls
#: behind and catches up after the bag).
REPLAY_QUEUE_SIZE = 128

#: The package's Fast DDS profile for images between processes (shared-memory segment of
#: 16 MiB instead of 512 KiB; docs/bringup.md "Images between processes").
FASTDDS_PROFILE_FILE = "fastdds_large_data.xml"
#: Environment variables through which Fast DDS reads a default XML profile (the first is
#: the one Fast DDS 2.x, ROS 2 Jazzy, reads; the second its newer name).
FASTDDS_PROFILE_ENV = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")

#: name -> (default string, description). The launch file declares exactly these.
LAUNCH_ARGUMENTS: dict[str, tuple[str, str]] = {
    "image": ("/camera/image_raw", "input image topic (raw; '<image>/compressed' with compressed:=true)"),
    "camera_info": ("/camera/camera_info", "sensor_msgs/CameraInfo topic of the camera"),
    "compressed": ("false", "subscribe sensor_msgs/CompressedImage on '<image>/compressed'"),
    "config": ("", "extra parameter YAML keyed by node name, applied on top of the package configs"),
    "height_m": ("1.70", "subject height [m]"),
    "mass_kg": ("70.0", "subject mass [kg]"),
    "max_people": ("1", "number of persons tracked at once (1..16)"),
    "use_sim_time": ("false", "use /clock (bag replay)"),
    "replay": ("false", "replaying a recording: the keypoint, physics and scene-contact nodes queue frames "
                        f"instead of dropping them (queue_size {REPLAY_QUEUE_SIZE} instead of 1 / 3 / 1)"),
    "nodes": ("", "comma-separated subset of nodes to start; empty = every available node"),
    "rsp_person_id": ("", "start robot_state_publisher with this person's URDF (5-letter id; empty = none)"),
    "fastdds_profile": ("auto", "Fast DDS XML profile of the node processes: auto = the package's "
                                f"config/{FASTDDS_PROFILE_FILE} (large images between processes) unless "
                                "the environment names one; none = Fast DDS defaults; or a file"),
    "ground_mode": ("", "physics_node camera pose: height_pitch | transform | auto | tf (a moving camera, its pose "
                        "from TF); empty = its config"),
    "world_frame": ("", "frame_id of the world-frame outputs of the physics, scene-contact and mass nodes and "
                        "of the contact node's geometric fallback (its "
                        "xy-plane is the floor, e.g. odom with ground_mode:=tf); empty = the configs' mocap_world"),
}

#: physics_node ``ground_mode`` values (the node's parameter and the launch argument): the
#: pipeline's (core.pipeline.GROUND_MODES) and tf, the camera pose per frame from TF
GROUND_MODES = ("height_pitch", "transform", "auto", "tf")


@dataclass(frozen=True)
class NodeInfo:
    """A node of the set: executable (console script), Python class, per-node config."""
    name: str          #: node name = executable name = YAML key
    module: str        #: Python module of the node class
    class_name: str
    config_file: str   #: file name under config/

    @property
    def available(self) -> bool:
        """True when the node's module is installed (nodes land issue by issue)."""
        try:
            return importlib.util.find_spec(self.module) is not None
        except (ImportError, ValueError):
            return False


#: The node set, in data-flow order.
NODES: dict[str, NodeInfo] = {n.name: n for n in (
    NodeInfo("keypoint_node", "mocap_nodes.nodes.keypoint_node", "KeypointNode", "keypoint.yaml"),
    NodeInfo("contact_node", "mocap_nodes.nodes.contact_node", "ContactNode", "contact.yaml"),
    NodeInfo("physics_node", "mocap_nodes.nodes.physics_node", "PhysicsNode", "physics.yaml"),
    NodeInfo("scene_contact_node", "mocap_nodes.nodes.scene_contact_node", "SceneContactNode",
             "scene_contact.yaml"),
    NodeInfo("mass_cue_node", "mocap_nodes.nodes.mass_cue_node", "MassCueNode", "mass_cue.yaml"),
)}


@dataclass(frozen=True)
class LaunchArgs:
    """Parsed launch arguments (see the module table)."""
    image: str = "/camera/image_raw"
    camera_info: str = "/camera/camera_info"
    compressed: bool = False
    config: str = ""
    height_m: float = 1.70
    mass_kg: float = 70.0
    max_people: int = 1
    use_sim_time: bool = False
    replay: bool = False
    nodes: tuple = ()
    rsp_person_id: str = ""
    fastdds_profile: str = "auto"
    ground_mode: str = ""
    world_frame: str = ""


@dataclass
class NodeSpec:
    """Everything needed to start one node, for launch_ros or the in-process bring-up.

    ``parameter_files``: YAML files keyed by node name (applied in order);
    ``parameters``: overrides applied last; ``remappings``: (from, to) topic pairs;
    ``environment``: variables added to the node process's environment.
    """
    name: str
    executable: str
    package: str = PACKAGE
    module: str = ""
    class_name: str = ""
    parameter_files: list = field(default_factory=list)
    parameters: dict = field(default_factory=dict)
    remappings: list = field(default_factory=list)
    environment: dict = field(default_factory=dict)


def _bool(name: str, s) -> bool:
    if isinstance(s, bool):
        return s
    v = str(s).strip().lower()
    if v in ("true", "1", "yes", "on"):
        return True
    if v in ("false", "0", "no", "off", ""):
        return False
    raise ParameterError(f"launch argument {name}: expected true or false, got {s!r}")


def _float(name: str, s, lo: float, hi: float) -> float:
    try:
        v = float(s)
    except (TypeError, ValueError):
        raise ParameterError(f"launch argument {name}: expected a number, got {s!r}") from None
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ParameterError(f"launch argument {name}: expected a value in [{lo}, {hi}], got {s!r}")
    return v


#: ROS 2 topic-name rules (rcl_validate_topic_name), for machines without rclpy: tokens of
#: alphanumerics and '_' not starting with a digit, separated by single '/', optionally
#: absolute ('/...') or private ('~', '~/...'); no trailing '/'.
_TOPIC_RE = re.compile(r"^(/|~/|~$)?([A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*)?$")


def topic_name_error(topic: str) -> str:
    """Why ``topic`` is not a valid ROS 2 topic name for a remapping or a subscription
    (absolute, relative or private; ``{}`` substitutions are refused: remap rules cannot
    hold them), or "" when it is valid. Uses rclpy's validation where rclpy imports."""
    t = str(topic)
    if not t:
        return "topic name must not be empty"
    if "{" in t or "}" in t:
        return "substitutions ('{...}') are not supported here"
    try:
        from rclpy.exceptions import InvalidTopicNameException
        from rclpy.expand_topic_name import expand_topic_name
        from rclpy.validate_full_topic_name import validate_full_topic_name
        from rclpy.validate_topic_name import validate_topic_name
    except ImportError:  # no ROS here (e.g. docs builds): the same rules
        if not _TOPIC_RE.match(t) or t == "/":
            return ("topic name must be '/'-separated tokens of letters, digits and '_' "
                    "that do not start with a digit, with no trailing '/'")
        return ""
    try:
        validate_topic_name(t)
        validate_full_topic_name(expand_topic_name(t, "node", "/"))
    except InvalidTopicNameException as exc:
        first = str(exc).splitlines()[0]
        return first.split(": ", 1)[-1].rstrip(":")
    return ""


def _topic(name: str, s) -> str:
    s = str(s).strip()
    why = topic_name_error(s)
    if why:
        raise ParameterError(f"launch argument {name}: expected a topic name, got {s!r} ({why})")
    return s


def parse_launch_args(values: Optional[Mapping[str, object]] = None) -> LaunchArgs:
    """Launch-argument strings (missing = default) -> validated :class:`LaunchArgs`.

    Unknown names raise :class:`ParameterError` (a typo must not be silently ignored)."""
    values = dict(values or {})
    unknown = sorted(set(values) - set(LAUNCH_ARGUMENTS))
    if unknown:
        raise ParameterError(f"unknown launch arguments {unknown}; expected some of "
                             f"{sorted(LAUNCH_ARGUMENTS)}")
    v = {k: values.get(k, d) for k, (d, _) in LAUNCH_ARGUMENTS.items()}
    mp = _float("max_people", v["max_people"], 1, 16)
    if mp != int(mp):
        raise ParameterError(f"launch argument max_people: expected an integer, got {v['max_people']!r}")
    nodes = tuple(n.strip() for n in str(v["nodes"]).split(",") if n.strip())
    bad = [n for n in nodes if n not in NODES]
    if bad:
        raise ParameterError(f"launch argument nodes: unknown {bad}; expected some of {list(NODES)}")
    cfg = str(v["config"]).strip()
    if cfg and not Path(cfg).is_file():
        raise ParameterError(f"launch argument config: expected an existing YAML file, got {cfg!r}")
    pid = str(v["rsp_person_id"]).strip()
    if pid and not is_valid_id(pid):
        raise ParameterError(f"launch argument rsp_person_id: expected 5 lowercase letters, got {pid!r}")
    prof = str(v["fastdds_profile"]).strip()
    if prof not in ("auto", "none") and not Path(prof).is_file():
        raise ParameterError(f"launch argument fastdds_profile: expected auto, none or an existing XML "
                             f"file, got {prof!r}")
    gm = str(v["ground_mode"]).strip()
    if gm and gm not in GROUND_MODES:
        raise ParameterError(f"launch argument ground_mode: expected one of {GROUND_MODES} or empty, got {gm!r}")
    wf = str(v["world_frame"]).strip()
    if wf and (wf.startswith("/") or any(c.isspace() for c in wf)):
        raise ParameterError(f"launch argument world_frame: expected a TF frame id (no spaces, no leading '/'), "
                             f"got {wf!r}")
    return LaunchArgs(
        image=_topic("image", v["image"]), camera_info=_topic("camera_info", v["camera_info"]),
        compressed=_bool("compressed", v["compressed"]), config=cfg,
        height_m=_float("height_m", v["height_m"], *HEIGHT_RANGE_M),
        mass_kg=_float("mass_kg", v["mass_kg"], *MASS_RANGE_KG), max_people=int(mp),
        use_sim_time=_bool("use_sim_time", v["use_sim_time"]), replay=_bool("replay", v["replay"]),
        nodes=nodes, rsp_person_id=pid, fastdds_profile=prof, ground_mode=gm, world_frame=wf)


def config_dir(share_dir: Optional[str] = None) -> Path:
    """The config folder: ``<share>/config`` when given (installed package), else the repo's."""
    return Path(share_dir) / "config" if share_dir else REPO_CONFIG_DIR


#: launch argument -> {node: parameter} it sets (a test checks every parameter exists).
def node_overrides(args: LaunchArgs) -> dict[str, dict]:
    """Per-node parameter overrides implied by the launch arguments."""
    physics = {"subject_height_m": args.height_m, "subject_mass_kg": args.mass_kg,
               "camera_info_topic": args.camera_info}
    queue = {"queue_size": REPLAY_QUEUE_SIZE} if args.replay else {}
    physics.update(queue)
    if args.ground_mode:
        physics["ground_mode"] = args.ground_mode
    if args.rsp_person_id:
        # the robot_state_publisher started below follows that person's rebuilt bodies
        physics["robot_state_publisher_node"] = rsp_node_name("{id}")
    world = {"world_frame": args.world_frame} if args.world_frame else {}
    # a moving camera: the contact (its geometric fallback), scene-contact and mass nodes take
    # the camera pose from TF as well
    camera = {"camera_pose_source": "tf"} if args.ground_mode == "tf" else {}
    return {
        "keypoint_node": {"max_people": args.max_people,
                          "image_transport": "compressed" if args.compressed else "raw", **queue},
        "contact_node": {"camera_info_topic": args.camera_info, **world, **camera},
        "physics_node": {**physics, **world},
        "scene_contact_node": {"subject_height_m": args.height_m, "subject_mass_kg": args.mass_kg,
                               "camera_info_topic": args.camera_info, **queue, **world, **camera},
        # the image / camera_info feed its ArUco object tracker (object_source aruco)
        "mass_cue_node": {"body_mass_kg": args.mass_kg, "image_topic": args.image,
                          "camera_info_topic": args.camera_info, **world, **camera},
    }


def node_environment(args: LaunchArgs, share_dir: Optional[str] = None,
                     environ: Optional[Mapping[str, str]] = None) -> dict[str, str]:
    """Environment variables for every node process (launch file: ``additional_env``;
    :class:`~mocap_nodes.bringup.NodeProcess`): the Fast DDS profile of
    ``args.fastdds_profile`` (``auto``: the package's :data:`FASTDDS_PROFILE_FILE`, unless
    ``environ`` (default ``os.environ``) already names a profile in one of
    :data:`FASTDDS_PROFILE_ENV` - the user's choice wins; ``none``: nothing; a path: that
    file). Without it Fast DDS sends images above 512 KiB over UDP, where best-effort
    subscriptions lose most of them (docs/bringup.md)."""
    environ = os.environ if environ is None else environ
    prof = args.fastdds_profile
    if prof == "none":
        return {}
    if prof == "auto":
        if any(environ.get(k) for k in FASTDDS_PROFILE_ENV):
            return {}
        path = config_dir(share_dir) / FASTDDS_PROFILE_FILE
        if not path.is_file():
            return {}
        prof = str(path)
    return {FASTDDS_PROFILE_ENV[0]: str(Path(prof).resolve())}


def use_node_environment(args: Optional[LaunchArgs] = None) -> dict[str, str]:
    """Put :func:`node_environment` of ``args`` (default: the default launch arguments) into
    this process's environment where unset, and return what was set. For processes that
    publish to or subscribe from the nodes themselves (bag player, image source, monitor):
    Fast DDS reads the profile once, when the process creates its first participant, so
    call this before the first ``rclpy.init``."""
    env = node_environment(args if args is not None else parse_launch_args({}))
    set_now = {k: v for k, v in env.items() if k not in os.environ}
    os.environ.update(set_now)
    return set_now


def node_remappings(args: LaunchArgs) -> dict[str, list]:
    """Per-node topic remappings implied by the launch arguments."""
    img = [("image/compressed", args.image.rstrip("/") + "/compressed")] if args.compressed \
        else [("image", args.image)]
    return {"keypoint_node": img + [("camera_info", args.camera_info)]}


def node_specs(args: LaunchArgs, share_dir: Optional[str] = None,
               include_unavailable: bool = False) -> list[NodeSpec]:
    """The nodes to start for ``args``: every available node of :data:`NODES` (or the
    ``nodes`` subset), each with its package config, the user config and the overrides.

    ``include_unavailable`` also lists nodes whose module is not installed (for tests).
    A node named in ``args.nodes`` that is not available raises :class:`ParameterError`.
    """
    cdir = config_dir(share_dir)
    wanted = list(args.nodes) or list(NODES)
    overrides = node_overrides(args)
    remaps = node_remappings(args)
    env = node_environment(args, share_dir)
    specs = []
    for name in wanted:
        info = NODES[name]
        if not info.available and not include_unavailable:
            if args.nodes:
                raise ParameterError(f"node {name} was requested but {info.module} is not installed")
            continue
        files = [str(cdir / info.config_file)] if (cdir / info.config_file).is_file() else []
        if args.config:
            files.append(args.config)
        params = dict(overrides.get(name, {}))
        params["use_sim_time"] = args.use_sim_time
        specs.append(NodeSpec(name=name, executable=name, module=info.module,
                              class_name=info.class_name, parameter_files=files,
                              parameters=params, remappings=list(remaps.get(name, [])),
                              environment=dict(env)))
    return specs


def _same_value(a, b) -> bool:
    """Whether a YAML parameter value and a launch argument's value are the same setting
    (numbers compared as numbers: 70 and 70.0 agree)."""
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b or str(a).lower() == str(b).lower()
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return float(a) == float(b)
    return a == b


def config_warnings(args: LaunchArgs) -> list[str]:
    """What the user's ``config:=`` YAML would silently not do: sections for no node of this
    package (a typo such as ``phyiscs_node``), names in the ``/**`` section that no node
    declares (``camera_heigth_m``), a section without ``ros__parameters`` or with keys beside
    it, and
    parameters that a launch argument sets anyway to another value (launch arguments win:
    use the argument)."""
    if not args.config:
        return []
    import yaml
    try:
        doc = yaml.safe_load(Path(args.config).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ParameterError(f"launch argument config: cannot read {args.config}: {exc}") from exc
    if not isinstance(doc, dict):
        return [f"config {args.config}: expected a mapping of node names to ros__parameters; nothing in it is used"]
    out = []
    overrides = node_overrides(args)
    launch_arg_of = {"subject_height_m": "height_m", "subject_mass_kg": "mass_kg", "body_mass_kg": "mass_kg",
                     "camera_info_topic": "camera_info", "image_topic": "image", "max_people": "max_people",
                     "world_frame": "world_frame", "ground_mode": "ground_mode", "camera_pose_source": "ground_mode",
                     "queue_size": "replay", "image_transport": "compressed", "use_sim_time": "use_sim_time"}
    for key, sec in doc.items():
        name = str(key).lstrip("/")
        if key != "/**" and name not in NODES:
            out.append(f"config {args.config}: section {key!r} is not one of this package's nodes "
                       f"{sorted(NODES)} (a typo?); it is not used")
            continue
        params = sec.get("ros__parameters") if isinstance(sec, dict) else None
        if not isinstance(params, dict):
            out.append(f"config {args.config}: section {key!r} has no ros__parameters mapping; it is not used")
            continue
        beside = sorted(str(k) for k in sec if k != "ros__parameters")
        if beside:
            out.append(f"config {args.config}: {key}: {', '.join(beside)} beside ros__parameters "
                       "(not inside it) is not used")
        if key == "/**":
            out += _unknown_wildcard_names(args.config, params)
        for node in ([name] if key != "/**" else list(NODES)):
            ov = {**overrides.get(node, {}), "use_sim_time": args.use_sim_time}  # every node gets use_sim_time
            for p in sorted(set(params) & set(ov)):
                if _same_value(params[p], ov[p]):  # the file agrees with the argument: nothing lost
                    continue
                arg = launch_arg_of.get(p, "a launch argument")
                out.append(f"config {args.config}: {node}.{p} is set by the launch argument {arg} "
                           f"({ov[p]!r}), which wins; pass {arg}:=... instead")
    return out


def _unknown_wildcard_names(config: str, params: dict) -> list[str]:
    """Warnings for the names of a ``/**`` section that no node of this package declares (a
    typo there is otherwise dropped without a word: each node takes only its own names from
    ``/**``); nodes whose module cannot be imported are left out of the check."""
    import difflib
    import importlib
    declared: set = set()
    try:
        from .nodes.base import is_rclpy_parameter
        for info in NODES.values():
            declared |= set(getattr(importlib.import_module(info.module), "PARAMETERS", {}))
    except Exception:  # noqa: BLE001 - a node's names unknown: no check rather than false alarms
        return []

    def flat(d: dict, prefix: str = "") -> list:  # nested YAML is ROS's dotted names
        out = []
        for k, v in d.items():
            name = f"{prefix}{k}"
            out += flat(v, name + ".") if isinstance(v, dict) else [name]
        return out
    names = {n for n in flat(params) if not is_rclpy_parameter(n)}
    out = []
    for name in sorted(names - declared):
        close = difflib.get_close_matches(name, sorted(declared), n=2)
        out.append(f"config {config}: /**.{name} is a parameter of no node of this package"
                   + (f" (did you mean {' or '.join(close)}?)" if close else "") + "; it is not used")
    return out


def rsp_node_name(person_id: str) -> str:
    """Name of the robot_state_publisher node the launch file starts for ``person_id``."""
    return f"robot_state_publisher_{person_id}"


def robot_state_publisher_spec(args: LaunchArgs) -> Optional[NodeSpec]:
    """robot_state_publisher for ``args.rsp_person_id`` (None when not requested): the
    person's URDF (same generator as the physics node's ``urdf`` topic) as
    ``robot_description``, joint states from ``/humans/bodies/<id>/joint_states``."""
    pid = args.rsp_person_id
    if not pid:
        return None
    from .core.body_model import build_body
    urdf = build_body(args.height_m, args.mass_kg, pid).urdf()
    return NodeSpec(name=rsp_node_name(pid), executable="robot_state_publisher",
                    package="robot_state_publisher",
                    parameters={"robot_description": urdf, "use_sim_time": args.use_sim_time},
                    remappings=[("joint_states", f"/humans/bodies/{pid}/joint_states")])


def load_node_parameters(spec: NodeSpec, wildcard_keys: Optional[set] = None,
                         sources: Optional[dict] = None) -> dict:
    """The merged parameter dict of ``spec``: its YAML files (``<name>.ros__parameters``,
    or the ``/**`` wildcard section) in order, then ``spec.parameters``. ``wildcard_keys``
    (a set, filled in place) receives the names that came only from ``/**`` sections (they
    may be meant for other nodes); ``sources`` (a dict, filled in place) where each value
    came from: the file path, or "launch arguments" for ``spec.parameters``."""
    import yaml
    out: dict = {}
    named: set = set(spec.parameters)
    for f in spec.parameter_files:
        try:
            doc = yaml.safe_load(Path(f).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ParameterError(f"cannot read parameter file {f}: {exc}") from exc
        if not isinstance(doc, dict):
            raise ParameterError(f"parameter file {f}: expected a mapping keyed by node name")
        for key in ("/**", spec.name, "/" + spec.name):
            sec = doc.get(key)
            if isinstance(sec, dict):
                params = sec.get("ros__parameters", {}) or {}
                if not isinstance(params, dict):
                    raise ParameterError(f"parameter file {f}: {key}.ros__parameters must be a mapping")
                out.update(params)
                if sources is not None:
                    sources.update({k: str(f) for k in params})
                if key != "/**":
                    named.update(params)
    out.update(spec.parameters)
    if sources is not None:
        sources.update({k: "launch arguments" for k in spec.parameters})
    if wildcard_keys is not None:
        wildcard_keys.update(set(out) - named)
    return out
