"""`mocap-bringup [name:=value ...]`: start the node set without launch_ros.

    mocap-bringup image:=/camera/image_raw camera_info:=/camera/camera_info
    mocap-bringup use_sim_time:=true --bag bench/data/bags/demo_stand_sway   # replay a bag

Arguments ``name:=value`` are the launch file's (``mocap_nodes.launch_config``); the nodes
get exactly the parameters, remappings and environment ``ros2 launch mocap_nodes
mocap.launch.py`` gives them; all of them in this one process (they share its GIL), or with
``--processes`` each in its own, as ``ros2 launch`` starts them (a node that dies is
reported, the others go on, exit code 1). ``--bag`` replays a rosbag2 recording onto the
graph (with /clock) and stops once it is played (with ``--bag`` the default is
``replay:=true``: the keypoint, physics and scene-contact nodes queue frames instead of dropping all but
the newest; a damaged bag is played up to where it is readable, its storage errors are warned and
the exit code is 3, as ``mocap-play``'s; a bag of which nothing was published: exit 1, as
``mocap-play``'s); otherwise runs until Ctrl-C or ``--duration``. Prints per-topic rates at the
end.
"""
from __future__ import annotations

import math
import sys
import time

from .cli import ToolParser

#: after a replay: the outputs have stopped once none arrived for QUIET_S [s]; wait at most DRAIN_TIMEOUT_S
QUIET_S = 1.5
DRAIN_TIMEOUT_S = 60.0
#: with --processes: how long to wait for each node's /diagnostics after the outputs stopped [s]
DIAGNOSTICS_WAIT_S = 3.0
#: [s] longest wait for the node processes' first /diagnostics before a bag replay
NODES_UP_TIMEOUT_S = 60.0
#: joint_states a topic monitor misses at a person's start (its topics are new, discovered every 0.25 s)
DISCOVERY_LAG_FRAMES = 15


def print_rates(stats: dict, out=None) -> None:
    """One line per monitored topic: messages and mean rate [Hz] (to ``out``, default stdout)."""
    out = sys.stdout if out is None else out
    for topic, s in sorted(stats.items()):
        rate = f"{s.rate_hz:6.1f} Hz" if s.rate_hz == s.rate_hz else "     - Hz"
        print(f"  {topic:<48s} {s.count:6d} msgs {rate}  ({s.msgtype})", file=out)


def cli_launch_args(items: list[str], replaying: bool):
    """``name:=value`` strings -> LaunchArgs; replaying a bag implies ``replay:=true``
    (frames are queued, not dropped) unless the arguments say otherwise."""
    from ..core.errors import MocapError
    from ..launch_config import parse_launch_args
    values = {}
    for item in items:
        k, sep, v = item.partition(":=")
        if not sep:
            raise MocapError(f"expected name:=value, got {item!r}")
        values[k] = v
    if replaying:
        values.setdefault("replay", "true")
    return parse_launch_args(values)


class _DiagnosticsCounters:
    """The integer values (the counters, zeros too) of the latest /diagnostics status of each
    node in ``names``, received by ``node``: what the node processes report of themselves."""

    def __init__(self, node, names: set) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        self._names, self._latest, self._arrival = set(names), {}, {}
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_array, 50)

    def _on_array(self, msg) -> None:
        for st in msg.status:
            if st.name in self._names:
                vals = {}
                for kv in st.values:
                    try:
                        vals[kv.key] = int(kv.value)
                    except ValueError:
                        continue
                self._latest[st.name] = vals
                self._arrival[st.name] = time.monotonic()

    def wait_fresh(self, since: float, timeout_s: float) -> bool:
        """Wait until every node that reported has reported again after ``since``
        (time.monotonic()), at most ``timeout_s``: counters from after the last frames."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if all(t > since for t in self._arrival.values()):
                return True
            time.sleep(0.05)
        return False

    def wait_all_reported(self, timeout_s: float) -> list:
        """Wait until every node in ``names`` has reported once (a node starts its diagnostics
        after its subscriptions: then it can take the bag's messages), at most ``timeout_s``;
        returns the nodes still silent."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and set(self._arrival) < self._names:
            time.sleep(0.05)
        return sorted(self._names - set(self._arrival))

    def latest(self) -> dict:
        return dict(self._latest)


def print_counters(counters: dict, source: str = "") -> None:
    """One line per node: its non-zero counters (``counters``: node -> {name: value})."""
    for name, c in counters.items():
        nonzero = {k: v for k, v in c.items() if v}
        if nonzero:
            print(f"  {name} counters{source}: " + ", ".join(f"{k} {v}" for k, v in nonzero.items()))


#: nodes whose own ``processed`` counter says how many keypoint frames they handled
FRAME_NODES = ("contact_node", "physics_node", "scene_contact_node")


def warn_lost_frames(stats: dict, published: dict | None = None, counters: dict | None = None,
                     complete: bool = True, replaying: bool = True) -> None:
    """Warn when the keypoint node dropped more than 5 % of the images it received, when a
    node of :data:`FRAME_NODES` handled fewer frames than the keypoint frames seen (any, when
    ``complete``: the replay ran to its end and the outputs stopped; else fewer than 95 %: a
    replay faster
    than the graph, frames sent before the nodes had discovered the player), and when the
    physics node found the scene-contact node's feedback stale on most frames (that node
    running behind the replay): nothing else would say so. ``counters``: node -> counters
    (the nodes' own in one process, else their last /diagnostics); the ``processed`` count
    of the nodes in :data:`FRAME_NODES` decides; without the physics node's, each person's
    joint_states seen, less the first ones a monitor misses while it discovers the person's
    new topics (``DISCOVERY_LAG_FRAMES``). ``replaying``: a bag was replayed (the advice is to
    replay slower), else a live camera (fewer nodes, or one process each)."""
    counters = counters or {}
    source, slower = (("the replay", "replay slower") if replaying else
                      ("the camera", "for a live camera run the real-time set nodes:=keypoint_node,contact_node,"
                                     "physics_node, or --processes"))
    kpn = counters.get("keypoint_node", {})
    received, dropped = kpn.get("received", 0), kpn.get("dropped", 0)
    if received and dropped > 0.05 * received:
        why_kp = ("the machine could not keep up with the replay, or queue_size was 1 without replay:=true"
                  if replaying else "the machine could not keep up with the camera")
        print(f"warning: keypoint_node dropped {dropped} of {received} images (it was busy when they came: "
              f"{why_kp}); {slower}", file=sys.stderr)
    kp = stats.get("/mocap/keypoints")
    frames = max(kp.count if kp is not None else 0, (published or {}).get("/mocap/keypoints", 0))
    if not frames:
        return
    why = (f"frames were lost (the graph could not keep up with {source}"
           f"{', e.g. --rate above 1, or it started late' if replaying else ''}); {slower}")
    for name in FRAME_NODES:
        c = counters.get(name, {})
        processed = c.get("processed")
        # a replay that ran to its end and drained should lose no frame; stopped early (Ctrl-C,
        # --duration, a live camera) the last frames are still in flight or the counters older
        if processed is not None and processed < (frames if complete else 0.95 * frames):
            no_info = c.get("no_camera_info", 0)
            dropped = c.get("dropped", 0)
            cause = (f"{no_info} skipped without camera_info (check the camera_info topic and remapping)"
                     if no_info >= 0.5 * (frames - processed) else
                     f"{dropped} dropped from its queue (it fell behind {source}); {slower}" if dropped
                     else why)
            print(f"warning: {name} processed {processed} of {frames} keypoint frames: {cause}", file=sys.stderr)
    phys = counters.get("physics_node", {})
    used, stale = phys.get("scene_used", 0), phys.get("scene_stale", 0)
    if "scene_contact_node" in counters and stale and used < 0.5 * phys.get("processed", frames):
        print(f"note: physics_node used the scene-contact feedback on {used} of {phys.get('processed', frames)} "
              f"frames ({stale} scene messages stale, older than its scene_max_age_s: scene_contact_node ran "
              f"behind {source}); "
              f"{'replay slower (e.g. --rate 0.3)' if replaying else 'run it with --processes'} for the feedback",
              file=sys.stderr)
    if "processed" in phys:
        return
    for topic, st in sorted(stats.items()):
        if topic.startswith("/humans/bodies/") and topic.endswith("/joint_states") \
                and st.count < 0.95 * frames - DISCOVERY_LAG_FRAMES:
            print(f"warning: {topic}: {st.count} messages for {frames} keypoint frames: if that person is in every "
                  f"frame, {why}", file=sys.stderr)


def bag_inputs(largs, node_names, bag_types: dict, remaps: dict, explicit: set):
    """(launch args, notes) for replaying a bag with ``bag_types`` ({topic: msgtype}, its
    topics renamed by ``remaps``) onto the nodes ``node_names``: a bag with compressed images
    on ``<image>/compressed`` and no raw ones on ``image`` switches the keypoint node to
    ``compressed:=true`` unless ``compressed`` is among the ``explicit`` arguments (what
    ``mocap-video2bag --compressed`` writes); a note says so, and another when the bag holds
    none of the graph's inputs (nothing would be processed)."""
    import dataclasses
    from ..ros_io.keypoints import DEFAULT_TOPIC
    types = {remaps.get(t, t): m for t, m in bag_types.items()}
    raw, comp = largs.image, f"{largs.image}/compressed"
    has_raw = types.get(raw) == "sensor_msgs/msg/Image"
    has_comp = types.get(comp) == "sensor_msgs/msg/CompressedImage"
    notes = []
    if "keypoint_node" in node_names and "compressed" not in explicit and has_comp != largs.compressed \
            and has_raw != has_comp:
        largs = dataclasses.replace(largs, compressed=has_comp)
        notes.append(f"the bag has {'compressed' if has_comp else 'raw'} images on {comp if has_comp else raw} "
                     f"and none on {raw if has_comp else comp}: compressed:={'true' if has_comp else 'false'}")
    images = "keypoint_node" in node_names and (has_comp if largs.compressed else has_raw)
    keypoints = bool(set(node_names) - {"keypoint_node"}) and types.get(DEFAULT_TOPIC) == "sensor_msgs/msg/PointCloud2"
    if not (images or keypoints):
        wanted = ([comp if largs.compressed else raw] if "keypoint_node" in node_names else []) + (
            [DEFAULT_TOPIC] if set(node_names) - {"keypoint_node"} else [])
        notes.append(f"warning: the bag holds none of the graph's inputs ({', '.join(wanted)}): nothing will be "
                     "processed (image:=..., --remap /from:=/to)")
    return largs, notes


_stop_signal = 0  # the signal that stopped the run (0: none yet)
_shutting_down = False  # the run is over (stopped, --duration, the bag played): the graph stops


def _on_stop_signal(signum, frame) -> None:  # noqa: ARG001 - signal handler signature
    """SIGINT (Ctrl-C) and SIGTERM (timeout, docker stop, systemd): the first one stops the
    run like Ctrl-C (a KeyboardInterrupt: the graph's clean shutdown); one that arrives while
    the graph shuts down (after a signal, or after the run ended by itself) is noted and
    ignored (one raised inside that shutdown left the processes and the rclpy context
    half-stopped: an abort at exit, code 134)."""
    global _stop_signal
    if _stop_signal or _shutting_down:
        print("mocap-bringup: stopping the graph, please wait", file=sys.stderr, flush=True)
        return
    _stop_signal = signum
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    import signal
    global _stop_signal, _shutting_down
    _stop_signal, _shutting_down = 0, False
    previous = {sig: signal.signal(sig, _on_stop_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        rc = _main(argv)
    except KeyboardInterrupt:  # Ctrl-C while the graph was starting (or stopping): no traceback
        print("mocap-bringup: interrupted", file=sys.stderr)
        rc = 130
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 128 + _stop_signal if rc == 130 and _stop_signal else rc


def _launch_arguments_epilog() -> str:
    """The launch arguments (name:=value) for ``--help``: the launch file's, with defaults."""
    import textwrap
    from ..launch_config import LAUNCH_ARGUMENTS
    lines = ["launch arguments (name:=value, as for ros2 launch mocap_nodes mocap.launch.py; defaults shown):"]
    for name, (default, desc) in LAUNCH_ARGUMENTS.items():
        lines.append(f"  {name}:={default}")
        lines += textwrap.wrap(desc, 96, initial_indent=" " * 6, subsequent_indent=" " * 6)
    return "\n".join(lines)


def _main(argv: list[str] | None = None) -> int:
    global _shutting_down
    import argparse
    ap = ToolParser(prog="mocap-bringup", description=__doc__.splitlines()[0], epilog=_launch_arguments_epilog(),
                    formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("args", nargs="*", help="launch arguments name:=value")
    ap.add_argument("--bag", help="replay this rosbag2 folder / .mcap / .db3 onto the graph")
    ap.add_argument("--rate", type=float, default=1.0,
                    help="bag replay speed (default 1 = real time; <= 0: as fast as possible, which the nodes' "
                         "queues cannot take: frames are lost, and warned)")
    ap.add_argument("--remap", action="append", default=[], help="bag topic remap /from:=/to")
    ap.add_argument("--delay", type=float, default=None,
                    help="with --bag: wait this long [s] before the first message, e.g. so that an external "
                         "subscriber (your controller) has matched the topics (default 1, with --processes 3)")
    ap.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = never)")
    ap.add_argument("--processes", action="store_true",
                    help="run every node in its own process, as ros2 launch does (default: all in this one)")
    a = ap.parse_args(argv)

    from ..core.errors import MocapError
    from ..launch_config import config_warnings, node_specs, use_node_environment
    try:
        largs = cli_launch_args(a.args, bool(a.bag))
        specs = node_specs(largs)
        for w in config_warnings(largs):
            print(f"mocap-bringup: warning: {w}", file=sys.stderr)
        if largs.rsp_person_id:
            from ..launch_config import rsp_node_name
            print(f"mocap-bringup: warning: rsp_person_id: no robot_state_publisher is started here (the launch file "
                  f"starts it on a ROS 2 install); the physics node will try to update "
                  f"{rsp_node_name(largs.rsp_person_id)} and count robot_description_update_failed",
                  file=sys.stderr)
        # before anything starts: every node's parameters (names, types), the bag (it
        # opens, has topics) and the remaps (valid topic names) - a clear error, exit 2
        from ..bringup import node_parameters
        for spec in specs:
            node_parameters(spec)
        from ..bag.player import MAX_START_DELAY_S, check_rate, parse_remaps
        from ..core.errors import ParameterError
        remaps = parse_remaps(a.remap)
        if a.bag:
            check_rate(a.rate)
            if a.delay is not None and not (math.isfinite(a.delay) and 0.0 <= a.delay <= MAX_START_DELAY_S):
                raise ParameterError(f"--delay: expected 0..{MAX_START_DELAY_S:g} s, got {a.delay:g}")
            from ..bag.io import BagReader
            explicit = {item.partition(":=")[0] for item in a.args}
            largs, notes = bag_inputs(largs, [s.name for s in specs], BagReader(a.bag).topic_types(), remaps,
                                      explicit)
            for note in notes:
                print(f"mocap-bringup: {note}", file=sys.stderr)
            specs = node_specs(largs)
    except MocapError as exc:  # BagError too
        print(f"mocap-bringup: error: {exc}", file=sys.stderr)
        return 2
    # this process hosts the bag player and the monitor: the same transport profile as the
    # nodes (read by Fast DDS when the first participant is created, below)
    use_node_environment(largs)

    import rclpy

    from ..bag.player import MATCH_WAIT_S, BagPlayer
    from ..bringup import Bringup, TopicMonitor
    mode = "one process each" if a.processes else "in this process"
    print(f"mocap-bringup: nodes {', '.join(s.name for s in specs)} ({mode})", flush=True)
    t0 = time.monotonic()
    damaged: list = []  # the bag's storage errors (messages lost)
    try:
        with Bringup(specs, processes=a.processes) as graph:
            mon = graph.add(TopicMonitor(context=graph.context, prefixes=("/humans/", "/mocap/")))
            # node processes: their counters come over /diagnostics (the latest status of each)
            diag = _DiagnosticsCounters(mon, {s.name for s in specs}) if a.processes else None
            player = None
            if a.bag:
                if diag is not None:  # node processes: replay only once they take messages (their
                    # start-up, imports and models, can outlast any fixed delay: frames were lost)
                    silent = diag.wait_all_reported(NODES_UP_TIMEOUT_S)
                    if silent:
                        print(f"mocap-bringup: warning: {', '.join(silent)} not up after {NODES_UP_TIMEOUT_S:g} s "
                              "(no /diagnostics); replaying anyway", file=sys.stderr, flush=True)
                pnode = graph.add(rclpy.create_node("mocap_bag_player", context=graph.context))
                delay = a.delay if a.delay is not None else (3.0 if a.processes else 1.0)  # DDS discovery
                player = BagPlayer(pnode, a.bag, rate=a.rate, remap=remaps, start_delay_s=delay)
                player.start()
                print(f"mocap-bringup: replaying {a.bag} at {a.rate:g}x (after {delay:g} s, and up to "
                      f"{MATCH_WAIT_S:g} s more while its subscribers are discovered)", flush=True)
            died: dict = {}
            drained = False  # the bag played to its end and the outputs stopped
            interrupted = False
            try:
                while True:
                    time.sleep(0.2)
                    for name, rc in graph.exited().items():
                        if name not in died:  # as ros2 launch: reported, the others go on
                            died[name] = rc
                            print(f"mocap-bringup: error: node {name} exited with code {rc}",
                                  file=sys.stderr, flush=True)
                    if player is not None and player.join(0):
                        # the nodes may still work through queued frames (replay queues):
                        # wait until the outputs stop, then say what each node did
                        drained = mon.wait_quiet(QUIET_S, DRAIN_TIMEOUT_S, publishers=[s.name for s in specs])
                        if not drained:
                            print(f"mocap-bringup: the nodes' outputs still arriving {DRAIN_TIMEOUT_S:g} s after "
                                  "the bag ended; stopping", file=sys.stderr, flush=True)
                        if diag is not None:  # their counters from after the last frames
                            drained &= bool(diag.wait_fresh(time.monotonic(), DIAGNOSTICS_WAIT_S))
                        break
                    if a.duration > 0 and time.monotonic() - t0 > a.duration:
                        break
            except KeyboardInterrupt:
                interrupted = True
                print("mocap-bringup: interrupted: stopping the graph; the figures below are up to here",
                      file=sys.stderr, flush=True)
            _shutting_down = True  # from here on a stop signal is noted, not raised (the clean-up runs)
            if player is not None:
                player.stop()
                player.join(5.0)
                st = player.stats
                if player.error is None:
                    print(f"mocap-bringup: replayed {st.bag_span_s:.2f} s of {a.bag} in {st.wall_s:.2f} s")
                damaged = list(st.summary.errors) if st.summary is not None else []
                for err in damaged:  # e.g. an interrupted recording read up to its end
                    print(f"mocap-bringup: warning: {err}", file=sys.stderr)
            print("mocap-bringup: topics seen")
            stats = mon.stats()
            print_rates(stats)
            counters = diag.latest() if diag is not None else {  # in this process: the nodes' own
                name: dict(getattr(node, "counters", {})) for name, node in graph.nodes.items()}
            if not interrupted:
                warn_lost_frames(stats, player.stats.published if player is not None else None, counters,
                                 complete=drained, replaying=player is not None)
            print_counters(counters, " (last /diagnostics)" if diag is not None else "")
    except MocapError as exc:  # BagError too
        print(f"mocap-bringup: error: {exc}", file=sys.stderr)
        return 2
    if player is not None and player.error is not None:  # the replay thread failed
        exc = player.error
        what = str(exc) if isinstance(exc, MocapError) else f"{type(exc).__name__}: {exc}"
        print(f"mocap-bringup: error: replaying {a.bag} failed: {what}", file=sys.stderr)
        return 2 if isinstance(exc, MocapError) else 1
    if interrupted:
        return 130
    if player is not None and not sum(player.stats.published.values()):
        print(f"mocap-bringup: error: nothing was published from {a.bag}", file=sys.stderr)  # as mocap-play
        return 1
    work = [c.get("processed", c.get("keypoint_frames")) for c in counters.values()]  # the mass node's count
    work = [w for w in work if w is not None]
    if player is not None and work and not any(work):
        print(f"mocap-bringup: error: no node processed anything of {a.bag} (its topics against the graph's "
              "inputs: see the warning above, or the nodes' counters)", file=sys.stderr)
        return 1
    return 1 if died else (3 if damaged else 0)


def cli_main() -> int:
    """The ``mocap-bringup`` executable: :func:`main`, then stop signals ignored while the
    process exits (one arriving between the graph's stop and the exit was a traceback, or
    the process killed by it)."""
    import signal
    rc = main()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    return rc


if __name__ == "__main__":
    sys.exit(cli_main())
