"""Bring-up without launch_ros: every node of the set in one process over real rclpy / DDS,
or (``Bringup(..., processes=True)``) each in its own process as ``ros2 launch`` starts them.

The in-process graph is what the demo, the end-to-end tests and the ``e2e`` benchmark use;
both are what a machine without ``launch_ros`` uses instead of ``ros2 launch``. The nodes
are the same classes as the executables, built from the same
:class:`~mocap_nodes.launch_config.NodeSpec` list as ``launch/mocap.launch.py`` (package
configs + user config + launch-argument overrides + remappings + environment). In-process,
each node is spun by its own ``SingleThreadedExecutor`` in its own thread
(so the nodes' callbacks run in parallel, one thread per node). rclpy's
``MultiThreadedExecutor`` is not used: when a node's mutually exclusive callback group is
busy while more of its work is ready, its threads re-enter the wait set at once and spin at
100 % CPU holding the GIL; measured here, that starved the physics node's worker thread
(15 of 151 replayed frames processed, single frames taking 1-4 s) where one executor thread
per node processed all 151 frames at 5-7 ms each.

    with Bringup(node_specs(parse_launch_args({"use_sim_time": "true"}))) as graph:
        monitor = graph.add(TopicMonitor(context=graph.context, prefixes=("/humans/bodies/",)))
        ...                                     # publish inputs, read monitor.stats()

:class:`TopicMonitor` discovers topics by prefix, counts messages per topic (rates over the
wall clock), measures the latency of each message as its arrival time minus its header stamp
(meaningful when the stamps are wall-clock time), and can record every message (raw CDR,
log time = header stamp, or the node clock without header) into a
:class:`~mocap_nodes.bag.io.BagWriter`.
"""
from __future__ import annotations

import importlib
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional, Sequence

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from .bag.io import BagWriter, resolve_msg_class
from .core.errors import MocapError, ParameterError
from .core.types import stamp_to_ns
from .launch_config import NodeSpec, load_node_parameters
from .nodes.base import PARENT_PID_ENV
from .nodes.params import coerce_value, has_type, type_name
from .ros_io.topics import is_latched_topic

__all__ = ["Bringup", "NodeProcess", "TopicMonitor", "TopicStats", "make_node", "node_parameters",
           "remap_arguments", "coerce_parameters", "check_parameter_types"]


def _node_class(spec: NodeSpec):
    if not spec.module or not spec.class_name:
        raise ParameterError(f"node {spec.name}: no Python class to run in-process "
                             f"(executable {spec.package}/{spec.executable})")
    try:
        mod = importlib.import_module(spec.module)
    except ImportError as exc:
        raise ParameterError(f"node {spec.name}: cannot import {spec.module}: {exc}") from exc
    cls = getattr(mod, spec.class_name, None)
    if cls is None:
        raise ParameterError(f"node {spec.name}: {spec.module} has no class {spec.class_name}")
    return cls, getattr(mod, "PARAMETERS", {})


def coerce_parameters(values: dict, declared: dict) -> dict:
    """Cast YAML values to the declared default's type where YAML is ambiguous (``1`` for a
    float parameter, ``[1, 2]`` for a float list: :func:`~mocap_nodes.nodes.params.coerce_value`);
    rclpy refuses such overrides otherwise. Names not in ``declared`` (e.g. ``use_sim_time``)
    and values of another type pass unchanged (:func:`check_parameter_types` reports those)."""
    return {k: coerce_value(declared[k][0], v) if k in declared else v for k, v in values.items()}


def check_parameter_types(node: str, values: dict, declared: dict, sources: Optional[dict] = None) -> None:
    """ParameterError naming the file (``sources``: name -> file or "launch arguments"),
    the node, the parameter and the expected type for the first value in ``values`` whose
    type is not its declared default's (``use_sim_time``: a boolean); what rclpy would
    otherwise refuse with an InvalidParameterTypeException when the node starts."""
    types = {k: d for k, (d, *_rest) in declared.items()}
    types.setdefault("use_sim_time", False)
    for k, v in values.items():
        if k in types and not has_type(v, types[k]):
            src = (sources or {}).get(k, "")
            where = "" if not src else ("launch arguments: " if src == "launch arguments" else f"{src}: ")
            raise ParameterError(f"{where}node {node}, parameter {k}: expected {type_name(types[k])}, "
                                 f"got {v!r}")


def node_parameters(spec: NodeSpec) -> dict:
    """The parameter values ``spec``'s node gets: its YAML files and overrides merged
    (:func:`~mocap_nodes.launch_config.load_node_parameters`), YAML ints for float parameters
    cast (:func:`coerce_parameters`). A parameter the node does not declare is a
    :class:`ParameterError` (a typo must not be silently ignored), except names from ``/**``
    wildcard sections (dropped: they may be meant for other nodes); so is a value of the
    wrong type (:func:`check_parameter_types`: the file, node, parameter and expected type)."""
    _, declared = _node_class(spec)
    wildcard: set = set()
    sources: dict = {}
    values = coerce_parameters(load_node_parameters(spec, wildcard, sources), declared)
    if declared:
        values = {k: v for k, v in values.items() if k in declared or k == "use_sim_time" or k not in wildcard}
    unknown = sorted(set(values) - set(declared) - {"use_sim_time"}) if declared else []
    if unknown:
        import difflib
        hints = [f"{n} (did you mean {' or '.join(close)}?)" if (close := difflib.get_close_matches(
            n, sorted(declared), n=2)) else n for n in unknown]
        raise ParameterError(f"node {spec.name}: unknown parameters: {', '.join(hints)}")
    if declared:
        check_parameter_types(spec.name, values, declared, sources)
    return values


def remap_arguments(spec: NodeSpec) -> list[str]:
    """``spec``'s remappings as ROS arguments (``-r from:=to`` ...; empty if none)."""
    out: list[str] = []
    for src, dst in spec.remappings:
        out += ["-r", f"{src}:={dst}"]
    return out


def make_node(spec: NodeSpec, context) -> Node:
    """Instantiate the node class of ``spec`` in ``context`` with its merged parameters
    (:func:`node_parameters`) and remappings (configure + activate happen in the node's
    constructor, as in ``main()``)."""
    cls, _ = _node_class(spec)
    overrides = [Parameter(k, value=v) for k, v in node_parameters(spec).items()]
    remaps = remap_arguments(spec)
    return cls(spec.name, context=context, parameter_overrides=overrides,
               cli_args=["--ros-args"] + remaps if remaps else None, use_global_arguments=False)


def _ready(probe: Node, name: str, namespace: str) -> bool:
    """A node process is ready once it publishes /diagnostics: every mocap node creates that
    publisher last in its activation, after its input subscriptions
    (:meth:`mocap_nodes.nodes.base.MocapNode.start_diagnostics`)."""
    try:
        pubs = probe.get_publisher_names_and_types_by_node(name, namespace)
    except Exception:  # noqa: BLE001 - the node vanished between the two graph queries
        return False
    return any(topic == "/diagnostics" for topic, _types in pubs)


class NodeProcess:
    """One node of a spec in its own Python process (what ``ros2 launch`` does): the node's
    module run as ``python -m mocap_nodes.nodes.child <module> --ros-args -r __node:=<name> --params-file <yaml>
    -r from:=to ...`` with the parameters of :func:`node_parameters` written to
    ``params_dir``, on ROS domain ``domain_id``, with ``spec.environment`` added to this
    process's environment (e.g. the Fast DDS profile); its output goes to this process's
    stdout / stderr. :meth:`stop` sends SIGINT (the node's clean shutdown), then SIGTERM /
    SIGKILL. The node ends with this process even when it is killed outright (Linux;
    ``PARENT_PID_ENV``, :func:`mocap_nodes.nodes.base.end_with_parent`)."""

    def __init__(self, spec: NodeSpec, params_dir: str, domain_id: int) -> None:
        import yaml
        _node_class(spec)  # importable, has a class: a clear error before anything starts
        self.spec = spec
        self.params_file = os.path.join(params_dir, f"{spec.name}.yaml")
        with open(self.params_file, "w") as fh:
            yaml.safe_dump({spec.name: {"ros__parameters": node_parameters(spec)}}, fh)
        # (through nodes.child: a stop signal during the node module's imports ends it quietly)
        self.argv = [sys.executable, "-m", "mocap_nodes.nodes.child", spec.module, "--ros-args", "-r", f"__node:={spec.name}",
                     "--params-file", self.params_file] + remap_arguments(spec)
        env = dict(os.environ, **spec.environment)
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
        env[PARENT_PID_ENV] = str(os.getpid())  # the node ends with this process (run_node)
        self.popen = subprocess.Popen(self.argv, env=env)

    @property
    def returncode(self) -> Optional[int]:
        """None while running, else the exit code (negative: killed by that signal)."""
        return self.popen.poll()

    def interrupt(self) -> None:
        """Send SIGINT (the start of a clean shutdown) without waiting."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)

    def stop(self, timeout_s: float = 5.0) -> Optional[int]:
        """SIGINT, then SIGTERM / SIGKILL if it has not exited after ``timeout_s`` / 2 s more;
        the exit code."""
        if self.popen.poll() is None:
            for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
                self.popen.send_signal(sig)
                try:
                    self.popen.wait(wait_s)
                    break
                except subprocess.TimeoutExpired:
                    continue
        return self.popen.poll()


class Bringup:
    """Run the nodes of ``specs`` (plus any node given to :meth:`add`) over one rclpy
    ``context`` (default: a new one on ``domain_id`` / $ROS_DOMAIN_ID, shut down on
    :meth:`stop`).

    ``processes=False`` (in-process): every node in this process, each on its own executor
    thread (see the module docstring for why not MultiThreadedExecutor); they share one GIL.
    ``processes=True``: every spec's node in its own process (:class:`NodeProcess`, as
    ``ros2 launch`` starts them) on the context's domain; :meth:`start` returns once all of
    them are ready (publish /diagnostics, i.e. configured and subscribed; at most
    ``start_timeout_s``) and raises :class:`MocapError` if one exits first. Nodes given to
    :meth:`add` (monitors, players) run in this process either way. ``nodes`` holds the
    in-process nodes, ``processes`` the node processes."""

    def __init__(self, specs: Sequence[NodeSpec] = (), *, context=None,
                 domain_id: Optional[int] = None, processes: bool = False,
                 start_timeout_s: float = 60.0) -> None:
        self.specs = list(specs)
        self._own_context = context is None
        self.context = context
        self.domain_id = domain_id
        self.use_processes = bool(processes)
        self.start_timeout_s = float(start_timeout_s)
        self.nodes: dict[str, Node] = {}
        self.processes: dict[str, NodeProcess] = {}
        self._params_dir: Optional[tempfile.TemporaryDirectory] = None
        #: per-node (executor, thread); None while stopped
        self.executor: Optional[dict] = None

    def start(self) -> "Bringup":
        if self.executor is not None:
            return self
        if self.context is None:
            self.context = rclpy.context.Context()
            dom = self.domain_id if self.domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID", "0"))
            rclpy.init(args=[], context=self.context, domain_id=dom)
        self.executor = {}
        try:
            if self.use_processes:
                self._start_processes()
            else:
                for spec in self.specs:
                    self.add(make_node(spec, self.context), spec.name)
        except BaseException:  # a Ctrl-C during start-up too: the processes begun are stopped, waited for
            self.stop()
            raise
        return self

    def _start_processes(self) -> None:
        for spec in self.specs:  # every configuration is checked before anything starts
            node_parameters(spec)
        self._params_dir = tempfile.TemporaryDirectory(prefix="mocap_bringup_")
        for spec in self.specs:
            self.processes[spec.name] = NodeProcess(spec, self._params_dir.name, self.context.get_domain_id())
        probe = rclpy.create_node("mocap_bringup_probe", context=self.context)
        try:
            deadline = time.monotonic() + self.start_timeout_s
            waiting = set(self.processes)
            while waiting:
                for name in sorted(waiting):
                    rc = self.processes[name].returncode
                    if rc in (0, 130, -signal.SIGINT):
                        # stopped, not failed: Ctrl-C reached the node's process group too
                        raise KeyboardInterrupt
                    if rc is not None:
                        raise MocapError(f"node {name} exited with code {rc} during start-up "
                                         f"(its log is above; command: {' '.join(self.processes[name].argv)})")
                present = {n: ns for n, ns in probe.get_node_names_and_namespaces()}
                waiting -= {n for n in waiting if n in present and _ready(probe, n, present[n])}
                if waiting and time.monotonic() > deadline:
                    raise MocapError(f"nodes {sorted(waiting)} not ready {self.start_timeout_s:g} s after their "
                                     f"start (no /diagnostics publisher yet)")
                if waiting:
                    time.sleep(0.1)
        finally:
            probe.destroy_node()

    def exited(self) -> dict[str, int]:
        """Node processes that have exited: name -> exit code (empty in-process)."""
        return {n: rc for n, p in self.processes.items() if (rc := p.returncode) is not None}

    @staticmethod
    def _spin(executor) -> None:
        try:
            executor.spin()
        except Exception:  # noqa: BLE001 - shutdown races end the spin
            pass

    def add(self, node: Node, name: Optional[str] = None) -> Node:
        """Add a node (created with ``context=self.context``), spun by its own executor thread."""
        if self.executor is None:
            raise MocapError("Bringup.add() before start()")
        name = name or node.get_name()
        self.nodes[name] = node
        ex = SingleThreadedExecutor(context=self.context)
        ex.add_node(node)
        th = threading.Thread(target=self._spin, args=(ex,), name=f"spin_{name}", daemon=True)
        self.executor[name] = (ex, th)
        th.start()
        return node

    def stop(self) -> None:
        """Stop every node process, every executor, destroy every node, shut the own context
        down."""
        for proc in self.processes.values():  # all at once, then wait for each
            proc.interrupt()
        for proc in self.processes.values():
            proc.stop()
        self.processes.clear()
        if self._params_dir is not None:
            self._params_dir.cleanup()
            self._params_dir = None
        for ex, _ in (self.executor or {}).values():
            ex.shutdown(timeout_sec=2.0)
        for _, th in (self.executor or {}).values():
            th.join(timeout=5.0)
        for node in list(self.nodes.values()):
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        self.nodes.clear()
        self.executor = None
        if self._own_context and self.context is not None and self.context.ok():
            rclpy.shutdown(context=self.context)

    def __enter__(self) -> "Bringup":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


@dataclass
class TopicStats:
    """Per-topic figures of a :class:`TopicMonitor` (wall-clock times [s], latencies [ms])."""
    topic: str
    msgtype: str
    count: int = 0
    first_wall_s: float = float("nan")
    last_wall_s: float = float("nan")
    latencies_ms: list = field(default_factory=list)

    @property
    def rate_hz(self) -> float:
        """Mean arrival rate [Hz] between the first and the last message (NaN if < 2)."""
        span = self.last_wall_s - self.first_wall_s
        return (self.count - 1) / span if self.count >= 2 and span > 0 else float("nan")


class TopicMonitor(Node):
    """Subscribes to every topic whose name starts with one of ``prefixes`` (and, if given,
    ends with one of ``suffixes``) or is in ``topics``, discovered every ``discover_period_s``; counts, times and optionally
    records the messages (``writer``: an open BagWriter; guarded by a lock).

    ``latency``: keep (arrival wall time - header stamp) per message [ms];
    ``max_latency_samples`` bounds the memory per topic (a ring buffer);
    ``on_message(topic, msg, arrival_wall_s)``: an optional callback (any thread).
    A subscription whose topic has had no publisher for ``release_after_s`` is destroyed (its
    statistics stay; it is subscribed again if a publisher comes back): the per-person topics
    of every person ever seen had piled up, ~700 after a 20-min live run, and the monitor's
    executor then took 60 % of a core and lost messages.
    """

    RELEASE_CHECK_PERIOD_S = 2.0  #: how often subscribed topics are checked for publishers [s]

    def __init__(self, name: str = "mocap_topic_monitor", *, context=None,
                 prefixes: Iterable[str] = (), topics: Iterable[str] = (),
                 suffixes: Iterable[str] = (), writer: Optional[BagWriter] = None, latency: bool = False,
                 max_latency_samples: int = 100_000, discover_period_s: float = 0.25,
                 on_message: Optional[Callable] = None, use_sim_time: bool = False,
                 release_after_s: float = 10.0) -> None:
        super().__init__(name, context=context,
                         parameter_overrides=[Parameter("use_sim_time", value=bool(use_sim_time))])
        self.prefixes = tuple(prefixes)
        self.topics = set(topics)
        self.suffixes = tuple(suffixes)
        self.writer = writer
        self.latency = bool(latency)
        self.max_latency_samples = int(max_latency_samples)
        self.on_message = on_message
        self._lock = threading.Lock()
        self._stats: dict[str, TopicStats] = {}
        self._subs: dict = {}
        self.release_after_s = float(release_after_s)
        self._no_publisher_since: dict[str, float] = {}  # topic -> monotonic s it was first seen without
        self._last_release_check = -math.inf
        self.released = 0  # subscriptions destroyed for want of a publisher
        self.write_errors = 0
        self._discover()
        self.create_timer(float(discover_period_s), self._discover)

    def _wanted(self, topic: str) -> bool:
        if topic in self.topics:
            return True
        return any(topic.startswith(p) for p in self.prefixes) and (
            not self.suffixes or any(topic.endswith(x) for x in self.suffixes))

    def _release_orphans(self) -> None:
        """Destroy the subscriptions whose topic has had no publisher for ``release_after_s``
        (a timer callback: the executor's own thread)."""
        now = time.monotonic()
        if now - self._last_release_check < self.RELEASE_CHECK_PERIOD_S:
            return
        self._last_release_check = now
        for topic in list(self._subs):
            if self.count_publishers(topic) > 0:
                self._no_publisher_since.pop(topic, None)
                continue
            since = self._no_publisher_since.setdefault(topic, now)
            if now - since >= self.release_after_s:
                self.destroy_subscription(self._subs.pop(topic))
                self._no_publisher_since.pop(topic, None)
                self.released += 1

    def _discover(self) -> None:
        self._release_orphans()
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or not self._wanted(topic) or not types:
                continue
            cls = resolve_msg_class(types[0])
            if cls is None:
                continue
            qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if is_latched_topic(topic)
                             else DurabilityPolicy.VOLATILE)
            if not self.count_publishers(topic):
                continue  # only our own (released) subscription keeps it listed
            with self._lock:
                if topic not in self._stats:  # a topic subscribed again keeps its figures
                    self._stats[topic] = TopicStats(
                        topic, types[0], latencies_ms=deque(maxlen=self.max_latency_samples))
            self._subs[topic] = self.create_subscription(
                cls, topic, lambda raw, t=topic, c=cls: self._on_raw(t, c, raw), qos, raw=True)

    def _on_raw(self, topic: str, cls, raw: bytes) -> None:
        now = time.time()
        msg = deserialize_message(raw, cls)
        st = getattr(getattr(msg, "header", None), "stamp", None)
        stamp_ns = stamp_to_ns(st) if st is not None else None
        with self._lock:
            s = self._stats[topic]
            s.count += 1
            if s.count == 1:
                s.first_wall_s = now
            s.last_wall_s = now
            if self.latency and stamp_ns:
                s.latencies_ms.append((now - stamp_ns * 1e-9) * 1e3)
            if self.writer is not None:
                log_ns = stamp_ns if stamp_ns else self.get_clock().now().nanoseconds
                try:
                    self.writer.write_raw(topic, s.msgtype, raw, max(0, log_ns))
                except MocapError:
                    self.write_errors += 1
        if self.on_message is not None:
            self.on_message(topic, msg, now)

    def stats(self) -> dict[str, TopicStats]:
        """A snapshot copy of the per-topic statistics."""
        with self._lock:
            return {k: TopicStats(v.topic, v.msgtype, v.count, v.first_wall_s, v.last_wall_s,
                                  list(v.latencies_ms)) for k, v in self._stats.items()}

    def count(self, topic: str) -> int:
        with self._lock:
            s = self._stats.get(topic)
            return s.count if s else 0

    def wait_quiet(self, quiet_s: float = 1.0, timeout_s: float = 60.0,
                   publishers: Optional[Iterable[str]] = None) -> bool:
        """Block until no monitored message has arrived for ``quiet_s`` [s] (the graph has
        processed what it was given, e.g. after a replay), at most ``timeout_s``; True when
        it went quiet. ``publishers``: node names; only topics one of them publishes count
        (another publisher of a monitored topic on the domain does not keep it waiting).
        (The executor spinning this node keeps running meanwhile.)"""
        names = None if publishers is None else set(publishers)
        t_end, start = time.monotonic() + float(timeout_s), time.time()
        counted, t_refresh = None, -math.inf
        while True:
            if names is not None and time.monotonic() - t_refresh > 0.5:
                t_refresh = time.monotonic()
                with self._lock:
                    topics = list(self._stats)
                counted = set()
                for t in topics:
                    try:
                        if any(i.node_name in names for i in self.get_publishers_info_by_topic(t)):
                            counted.add(t)
                    except Exception:  # noqa: BLE001 - the graph changed during the query
                        continue
            with self._lock:
                last = max([start] + [v.last_wall_s for k, v in self._stats.items()
                                      if v.count and (counted is None or k in counted)])
            if time.time() - last >= quiet_s:
                return True
            if time.monotonic() >= t_end:
                return False
            time.sleep(0.05)

    def detach_writer(self) -> None:
        """Stop recording (call before closing the writer)."""
        with self._lock:
            self.writer = None
