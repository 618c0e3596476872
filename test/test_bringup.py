"""In-process bring-up over real rclpy / DDS: specs -> nodes, bag replay, recording, e2e soak."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from mocap_nodes.core.errors import ParameterError
from mocap_nodes.launch_config import REPLAY_QUEUE_SIZE, NodeSpec, node_specs, parse_launch_args

REPO = Path(__file__).resolve().parents[1]
DEMO_BAG = REPO / "bench" / "data" / "bags" / "demo_stand_sway"


@pytest.fixture(scope="module")
def short_bag(tmp_path_factory):
    """The first 45 frames of the demo bag (generated if missing) + its ground truth."""
    from bench.bags import load_ground_truth
    from mocap_nodes.bag.io import BagWriter, read_bag
    from mocap_nodes.tools.demo import ensure_demo_bag
    ensure_demo_bag(DEMO_BAG)
    gt = load_ground_truth(DEMO_BAG)
    out = tmp_path_factory.mktemp("bags") / "short"
    last = int(gt["stamps_ns"][44])
    with BagWriter(out) as w:
        for topic, st, msg in read_bag(DEMO_BAG):
            if st <= last:
                w.write(topic, msg, st)
    return out, gt


def test_coerce_parameters():
    from mocap_nodes.bringup import coerce_parameters
    declared = {"a": (1.0, ""), "b": ([0.0, 1.0], ""), "c": (1, ""), "d": (True, "")}
    out = coerce_parameters({"a": 2, "b": [1, 2], "c": 3, "d": True, "use_sim_time": True}, declared)
    assert out == {"a": 2.0, "b": [1.0, 2.0], "c": 3, "d": True, "use_sim_time": True}
    assert isinstance(out["a"], float) and all(isinstance(x, float) for x in out["b"])


def test_bad_specs(ros_context, tmp_path):
    from mocap_nodes.bringup import Bringup, make_node
    spec = node_specs(parse_launch_args({"nodes": "contact_node"}))[0]
    spec.parameters["no_such_parameter"] = 1
    with pytest.raises(ParameterError, match="unknown parameters"):
        make_node(spec, ros_context)
    del spec.parameters["no_such_parameter"]
    spec.parameters["contact_treshold"] = 0.5  # a typo: the closest names are offered
    with pytest.raises(ParameterError, match="did you mean contact_threshold"):
        make_node(spec, ros_context)
    del spec.parameters["contact_treshold"]
    # wildcard sections may hold other nodes' parameters: not an error, not passed on
    wild = tmp_path / "wild.yaml"
    wild.write_text("/**:\n  ros__parameters:\n    subject_height_m: 1.8\n    max_gap_s: 0.4\n")
    spec = node_specs(parse_launch_args({"nodes": "contact_node", "config": str(wild)}))[0]
    node = make_node(spec, ros_context)
    assert node.get_parameter("max_gap_s").value == 0.4 and not node.has_parameter("subject_height_m")
    node.destroy_node()
    with pytest.raises(ParameterError, match="no Python class"):
        make_node(NodeSpec(name="rsp", executable="robot_state_publisher"), ros_context)
    with pytest.raises(ParameterError, match="cannot import"):
        make_node(NodeSpec(name="x", executable="x", module="mocap_nodes.nodes.nope", class_name="X"), ros_context)
    # a bad parameter value is the node's own validation error, and nothing keeps running
    spec = node_specs(parse_launch_args({"nodes": "contact_node"}))[0]
    spec.parameters["estimator"] = "psychic"
    g = Bringup([spec], context=ros_context)
    with pytest.raises(ParameterError, match="estimator"):
        g.start()
    assert g.executor is None and not g.nodes


def test_graph_replays_a_bag_and_records_the_outputs(ros_context, short_bag, tmp_path):
    """contact + physics nodes from the launch specs, bag replayed with /clock and a
    remapping, outputs recorded: every output carries an input stamp, in sim time."""
    import rclpy
    from rosgraph_msgs.msg import Clock

    from mocap_nodes.bag.io import BagWriter, read_bag
    from mocap_nodes.bag.player import BagPlayer
    from mocap_nodes.bringup import Bringup, TopicMonitor
    bag, gt = short_bag
    # replay:=true: a replay must not lose frames when the machine is loaded (the default
    # queue of 3 keeps only the newest frames, for live cameras)
    specs = node_specs(parse_launch_args({"use_sim_time": "true", "replay": "true",
                                          "nodes": "contact_node,physics_node",
                                          "height_m": "1.6", "mass_kg": "55", "camera_info": "/cam/info"}))
    T = np.linalg.inv(gt["camera_T_cam_world"])
    specs[1].parameters.update({"ground_mode": "transform", "T_world_cam": T.ravel().tolist()})
    rec = tmp_path / "rec"
    clocks = []
    with BagWriter(rec) as writer, Bringup(specs, context=ros_context) as graph:
        assert set(graph.nodes) == {"contact_node", "physics_node"}
        phys = graph.nodes["physics_node"]
        assert phys.get_parameter("use_sim_time").value is True
        assert phys.get_parameter("subject_mass_kg").value == 55.0
        assert phys.get_parameter("camera_info_topic").value == "/cam/info"
        assert phys.get_parameter("queue_size").value == REPLAY_QUEUE_SIZE
        mon = graph.add(TopicMonitor(context=ros_context, prefixes=("/humans/bodies/simsm/",),
                                     suffixes=("/joint_states", "/foot_contacts", "/urdf", "/left_foot_wrench",
                                               "/right_foot_wrench"), writer=writer))
        pnode = graph.add(rclpy.create_node("test_player", context=ros_context))
        pnode.create_subscription(Clock, "/clock", lambda m: clocks.append(m.clock.sec), 10)
        player = BagPlayer(pnode, str(bag), rate=1.0, remap={"/camera/camera_info": "/cam/info"},
                           start_delay_s=1.5)
        player.start()
        assert player.join(20.0)
        deadline = time.monotonic() + 30.0
        c = phys.counters
        # wait for the last frames in flight too (the player returns once it has published)
        while time.monotonic() < deadline and (mon.count("/humans/bodies/simsm/joint_states") < 30
                                               or c["received"] < 45
                                               or c["processed"] + c["no_camera_info"] < c["received"]):
            time.sleep(0.1)
        mon.detach_writer()
        stats = mon.stats()
        assert phys.get_clock().now().nanoseconds >= int(gt["stamps_ns"][40])  # sim time followed /clock
    js = stats["/humans/bodies/simsm/joint_states"]
    # every keypoint frame is processed (none dropped with the long queue; frames before the
    # first camera_info are counted) and publishes
    c = phys.counters
    assert c["received"] == 45 and c["dropped"] == 0, c
    assert c["processed"] + c["no_camera_info"] == c["received"] and c["processed"] >= 40, c
    assert 30 <= js.count <= c["processed"], (js.count, c)
    assert js.msgtype == "sensor_msgs/msg/JointState"
    assert stats["/humans/bodies/simsm/foot_contacts"].count >= 30
    assert stats["/humans/bodies/simsm/urdf"].count == 1
    assert clocks and player.stats.published["/cam/info"] == 45
    stamps = {int(s) for s in gt["stamps_ns"]}
    got = [(t, st) for t, st, _ in read_bag(rec)]
    assert {t for t, _ in got} == {"/humans/bodies/simsm/joint_states", "/humans/bodies/simsm/foot_contacts",
                                   "/humans/bodies/simsm/urdf", "/humans/bodies/simsm/left_foot_wrench",
                                   "/humans/bodies/simsm/right_foot_wrench"}
    assert all(st in stamps for t, st in got if not t.endswith("/urdf"))  # log time = image stamp
    # the GRF wrenches of the replayed frames: each carries its frame's stamp (header and log
    # time), one per foot for every frame with forces, a stamp that joint_states has too
    for side in ("left", "right"):
        wr = [(st, msg) for t, st, msg in read_bag(rec) if t.endswith(f"/{side}_foot_wrench")]
        assert len(wr) >= 20 and stats[f"/humans/bodies/simsm/{side}_foot_wrench"].msgtype == \
            "geometry_msgs/msg/WrenchStamped"
        assert all(st == msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec for st, msg in wr)
        assert {st for st, _ in wr} <= {st for t, st in got if t.endswith("/joint_states")}
        assert wr[-1][1].header.frame_id == f"{side[0]}_foot_simsm"
        assert np.isfinite(wr[-1][1].wrench.force.z) and wr[-1][1].wrench.force.z > 0.2 * 55 * 9.81
    # the monitor subscribes once the per-person topic exists, so it may miss the first
    # messages; from then on none is lost: the recorded stamps are the bag's last frames
    js_stamps = sorted(st for t, st in got if t.endswith("/joint_states"))
    bag_stamps = [int(s) for s in gt["stamps_ns"][:45]]
    assert js_stamps == bag_stamps[len(bag_stamps) - len(js_stamps):]


def test_graph_in_processes_replays_a_bag(ros_context, short_bag):
    """processes=True: contact + physics nodes each in its own process (as ros2 launch
    starts them), fed by a bag player in this one over DDS: outputs carry the bag's stamps;
    stop() ends the processes cleanly (SIGINT, exit 0)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from mocap_nodes.bag.player import BagPlayer
    from mocap_nodes.bringup import Bringup, TopicMonitor
    bag, gt = short_bag
    specs = node_specs(parse_launch_args({"use_sim_time": "true", "replay": "true",
                                          "nodes": "contact_node,physics_node", "height_m": "1.6", "mass_kg": "55"}))
    T = np.linalg.inv(gt["camera_T_cam_world"])
    specs[1].parameters.update({"ground_mode": "transform", "T_world_cam": T.ravel().tolist()})
    diag: dict = {}
    stamps: list = []
    graph = Bringup(specs, context=ros_context, processes=True)
    with graph:
        assert set(graph.processes) == {"contact_node", "physics_node"} and not graph.nodes
        assert not graph.exited()
        procs = dict(graph.processes)
        mon = graph.add(TopicMonitor(context=ros_context, prefixes=("/humans/bodies/simsm/",),
                                     suffixes=("/joint_states",)))
        pnode = graph.add(rclpy.create_node("test_player_p", context=ros_context))
        pnode.create_subscription(
            DiagnosticArray, "/diagnostics",
            lambda m: diag.update({st.name: {kv.key: kv.value for kv in st.values} for st in m.status}), 10)
        pnode.create_subscription(
            JointState, "/humans/bodies/simsm/joint_states",
            lambda m: stamps.append(int(m.header.stamp.sec) * 10**9 + int(m.header.stamp.nanosec)), 50)
        player = BagPlayer(pnode, str(bag), rate=1.0, start_delay_s=3.0)  # DDS discovery across processes
        player.start()
        assert player.join(20.0)
        deadline = time.monotonic() + 30.0
        bag_stamps = [int(s) for s in gt["stamps_ns"][:45]]
        while time.monotonic() < deadline and (not stamps or stamps[-1] < bag_stamps[-1]):
            time.sleep(0.1)
        assert mon.count("/humans/bodies/simsm/joint_states") >= 30
        # diagnostics run on the steady clock (also with sim time: they go on after the bag's
        # /clock stopped): the next one reports every frame
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and int(diag.get("physics_node", {}).get("processed", 0)) < len(stamps):
            time.sleep(0.1)
    # the per-person topic appears with the person, so its first messages may go before this
    # process has discovered it; from then on every frame comes out, in order
    assert len(stamps) >= 30 and stamps == bag_stamps[len(bag_stamps) - len(stamps):]
    pd = diag["physics_node"]
    assert int(pd["received"]) >= 30 and int(pd["dropped"]) == 0 and int(pd["errors"]) == 0, pd
    assert all(p.returncode == 0 for p in procs.values()), {n: p.returncode for n, p in procs.items()}
    assert not graph.processes and graph.executor is None


def test_graph_in_processes_start_failures(ros_context, tmp_path):
    """A bad parameter name fails before any process starts; a node that exits during
    start-up (its configuration error, exit 2) is a MocapError naming it; nothing keeps running."""
    from mocap_nodes.bringup import Bringup
    from mocap_nodes.core.errors import MocapError
    spec = node_specs(parse_launch_args({"nodes": "contact_node"}))[0]
    spec.parameters["no_such_parameter"] = 1
    g = Bringup([spec], context=ros_context, processes=True)
    with pytest.raises(ParameterError, match="unknown parameters"):
        g.start()
    assert not g.processes and g.executor is None
    spec = node_specs(parse_launch_args({"nodes": "contact_node"}))[0]
    spec.parameters["estimator"] = "psychic"  # the node's own validation: exits with code 2
    g = Bringup([spec], context=ros_context, processes=True, start_timeout_s=60.0)
    t0 = time.monotonic()
    with pytest.raises(MocapError, match="node contact_node exited with code 2 during start-up"):
        g.start()
    assert time.monotonic() - t0 < 50.0 and not g.processes and g.executor is None


def test_bringup_cli_bad_arguments(capsys):
    from mocap_nodes.tools.bringup import main
    assert main(["height_m:=tall"]) == 2
    assert main(["height_m=1.8"]) == 2
    assert "expected name:=value" in capsys.readouterr().err


def test_coerce_parameters_leaves_other_types_to_the_type_check():
    from mocap_nodes.bringup import coerce_parameters
    declared = {"b": ([0.0, 1.0], "")}
    assert coerce_parameters({"b": [1, "x"]}, declared) == {"b": [1, "x"]}   # no ValueError here


def test_parameter_types_are_checked_before_the_node_starts(ros_context, tmp_path):
    """A config value of the wrong type is a ParameterError naming the file, the node, the
    parameter and the expected type (not rclpy's InvalidParameterTypeException)."""
    from mocap_nodes.bringup import Bringup, check_parameter_types, make_node, node_parameters
    bad = tmp_path / "bad_type.yaml"
    bad.write_text('keypoint_node:\n  ros__parameters:\n    lost_ttl: "many"\n')
    spec = node_specs(parse_launch_args({"nodes": "keypoint_node", "config": str(bad)}))[0]
    msg = rf"{bad}: node keypoint_node, parameter lost_ttl: expected an integer, got 'many'"
    with pytest.raises(ParameterError, match=msg):
        node_parameters(spec)
    with pytest.raises(ParameterError, match="parameter lost_ttl"):
        make_node(spec, ros_context)
    g = Bringup([spec], context=ros_context)
    with pytest.raises(ParameterError, match="parameter lost_ttl"):
        g.start()
    assert g.executor is None and not g.nodes
    declared = {"f": (1.0, ""), "i": (1, ""), "b": (True, ""), "s": ("x", ""), "lf": ([0.0], ""),
                "ls": (["a"], "")}
    for values, expected in (({"f": "1.5"}, "a number"), ({"i": 2.0}, "an integer"), ({"i": True}, "an integer"),
                             ({"b": 1}, "a boolean"), ({"s": 3}, "a string"), ({"lf": [1.0, "x"]}, "a non-empty list of numbers"),
                             ({"lf": 1.0}, "a non-empty list of numbers"), ({"ls": [1]}, "a non-empty list of strings"),
                             ({"use_sim_time": "yes"}, "a boolean"), ({"f": None}, "a number")):
        with pytest.raises(ParameterError, match=f"node n, parameter {next(iter(values))}: expected {expected}"):
            check_parameter_types("n", values, declared)
    check_parameter_types("n", {"f": 1.0, "i": 1, "b": False, "s": "", "lf": [2.0], "ls": ["b"],
                                "use_sim_time": True, "undeclared": object()}, declared)
    # launch-argument values are named as such
    with pytest.raises(ParameterError, match="launch arguments: node n, parameter i"):
        check_parameter_types("n", {"i": "x"}, declared, {"i": "launch arguments"})
    # rclpy cannot type an empty list (it takes it for a byte array): refused here, clearly
    with pytest.raises(ParameterError, match="parameter ls: expected a non-empty list of strings, got"):
        check_parameter_types("n", {"ls": []}, declared)


def test_bringup_cli_bad_config_and_topic_names(tmp_path, capsys):
    """Wrongly typed config values and invalid topic names: one-line error, exit 2."""
    from mocap_nodes.tools.bringup import main
    bad = tmp_path / "bad_type.yaml"
    bad.write_text('keypoint_node:\n  ros__parameters:\n    lost_ttl: "many"\n')
    for argv, msg in (([f"config:={bad}", "nodes:=keypoint_node"], "parameter lost_ttl: expected an integer"),
                      ([f"config:={bad}", "nodes:=keypoint_node", "--processes"], "parameter lost_ttl"),
                      (["image:=/bad-topic", "nodes:=keypoint_node"], "launch argument image: expected a topic name"),
                      (["image:=/9cam", "nodes:=keypoint_node"], "launch argument image"),
                      (["camera_info:=/cam/ci!", "nodes:=contact_node"], "launch argument camera_info")):
        assert main(argv + ["--duration", "1"]) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_bringup_cli_bag_errors(short_bag, tmp_path, capsys):
    """An unreadable bag or an invalid remap is an error before the graph starts (exit 2)."""
    from mocap_nodes.tools.bringup import main
    garbage = tmp_path / "garbage.mcap"
    garbage.write_text("garbage\n")
    assert main(["--bag", str(garbage), "nodes:=contact_node"]) == 2
    assert "cannot open bag" in capsys.readouterr().err
    bag, _ = short_bag
    for remap in ("/mocap/keypoints:=/bad topic", "/x:=/9x", "nosep"):
        assert main(["--bag", str(bag), "--remap", remap, "nodes:=contact_node", "--rate", "0"]) == 2
        err = capsys.readouterr().err
        assert "remap" in err and "Traceback" not in err
    from mocap_nodes.bag.io import BagWriter
    with BagWriter(tmp_path / "empty"):     # a bag without messages: nothing played is an error, as mocap-play's
        pass
    assert main(["--bag", str(tmp_path / "empty"), "nodes:=contact_node", "--rate", "0"]) == 1
    assert "nothing was published" in capsys.readouterr().err
    for rate in ("1e-9", "nan", "inf"):       # a replay that never ends: refused before the nodes start
        assert main(["--bag", str(bag), "nodes:=contact_node", "--rate", rate]) == 2
        err = capsys.readouterr().err
        assert "rate: expected" in err and "Traceback" not in err and "configured" not in err, err
    for delay in ("-1", "nan", "1e9"):        # --delay likewise
        assert main(["--bag", str(bag), "nodes:=contact_node", "--delay", delay]) == 2
        err = capsys.readouterr().err
        assert "--delay: expected 0..3600 s" in err and "configured" not in err, err
    # rsp_person_id without launch_ros: said, not silently ignored
    assert main(["--bag", str(bag), "--remap", "nosep", "nodes:=physics_node", "rsp_person_id:=abcde"]) == 2
    assert "no robot_state_publisher is started here" in capsys.readouterr().err


def test_bringup_cli_replay_failure_is_an_error(short_bag, monkeypatch, capsys):
    """A replay that fails in the player thread ends mocap-bringup with that error, exit 2
    (not exit 0 after a traceback in the thread)."""
    from mocap_nodes.bag.io import BagError
    from mocap_nodes.bag.player import BagPlayer
    from mocap_nodes.tools.bringup import main

    def broken(self):
        raise BagError("storage exploded mid-bag")
    monkeypatch.setattr(BagPlayer, "play", broken)
    bag, _ = short_bag
    assert main(["--bag", str(bag), "nodes:=contact_node", "--rate", "0"]) == 2
    err = capsys.readouterr().err
    assert "replaying" in err and "storage exploded mid-bag" in err


def test_bringup_cli_bag_replay_queues_frames():
    from mocap_nodes.tools.bringup import cli_launch_args
    assert cli_launch_args(["height_m:=1.8"], replaying=True).replay is True
    assert cli_launch_args(["replay:=false"], replaying=True).replay is False   # the user decides
    assert cli_launch_args([], replaying=False).replay is False                 # live: newest frames


def test_e2e_short_soak():
    """A ~15 s soak of the e2e benchmark graph (images -> keypoints -> contacts -> physics).
    Loose bounds: the cores are shared; the benchmark reports the real figures."""
    from bench.e2e import run_graph_soak
    r = run_graph_soak(soak_s=15.0, warmup_s=6.0)
    assert 25.0 <= r["input_fps"] <= 31.0
    assert r["persons"] and r["processed_fps"] > 3.0
    assert 0.0 <= r["dropped_pct"] < 95.0
    assert 0.0 < r["latency_ms_p50"] <= r["latency_ms_p95"] < 2000.0
    assert r["rss_mb_end"] > 100.0 and abs(r["rss_growth_pct"]) < 25.0
    kp = r["node_counters"]["keypoint_node"]
    assert kp["errors"] == 0 and kp["processed"] > 0
    assert r["node_counters"]["physics_node"]["no_camera_info"] == 0


def test_e2e_short_soak_in_processes():
    """The e2e graph with every node in its own process: 640x480 images cross processes
    through the package's Fast DDS profile (set by the conftest, as by the launchers)
    without transport losses (without it Fast DDS sent them over UDP and this machine
    lost ~60 % of them, best effort)."""
    from bench.e2e import run_graph_soak
    r = run_graph_soak(soak_s=10.0, warmup_s=5.0, processes=True)
    kp = r["node_counters"]["keypoint_node"]
    assert int(kp["image_lost_in_transport"]) == 0, kp
    # images published before the subscription matched are neither received nor lost
    assert int(kp["received"]) >= 0.8 * r["images_published"], (kp, r["images_published"])
    assert int(kp["errors"]) == 0 and int(kp["processed"]) > 0
    assert r["persons"] and r["processed_fps"] > 3.0 and r["graph"] == "processes"
    assert r["rss_mb_end"] > 300.0  # this process + the three node processes


def test_node_processes_end_with_a_killed_bringup(tmp_path):
    """A bring-up killed outright (SIGKILL: no clean-up runs) leaves no orphaned node
    process: they get SIGTERM from the kernel (Linux parent-death signal) and exit."""
    import os
    import signal
    import subprocess
    import sys
    script = ("import sys, time\n"
              "from mocap_nodes.bringup import Bringup\n"
              "from mocap_nodes.launch_config import node_specs, parse_launch_args\n"
              "g = Bringup(node_specs(parse_launch_args({'nodes': 'contact_node'})), processes=True).start()\n"
              "print(g.processes['contact_node'].popen.pid, flush=True)\n"
              "time.sleep(120)\n")
    # TMPDIR: the killed bring-up cannot remove its parameter files' temporary directory
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                              cwd=str(REPO), env=dict(os.environ, PYTHONPATH=str(REPO), TMPDIR=str(tmp_path)))
    try:
        child = int(parent.stdout.readline())
        assert os.path.exists(f"/proc/{child}")
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)

        def running() -> bool:  # a zombie (exited, not yet reaped by the new parent) counts as ended
            try:
                with open(f"/proc/{child}/stat") as f:
                    return f.read().rsplit(")", 1)[1].split()[0] != "Z"
            except OSError:
                return False
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and running():
            time.sleep(0.1)
        alive = running()
        if alive:
            os.kill(child, signal.SIGKILL)
        assert not alive, "the node process outlived its bring-up"
    finally:
        if parent.poll() is None:
            parent.kill()


@pytest.fixture(scope="module")
def lift_bag(tmp_path_factory):
    """A generated bag of the MuJoCo lift_and_hold_2kg (small subject) record: keypoints,
    camera_info and the object's tracked pose, + its ground truth."""
    from bench import sim
    from bench.bags import load_ground_truth, write_scenario_bag
    rec = sim.load(sim.generate_to_file("lift_and_hold_2kg", "small", 0, out_dir=str(REPO / "bench" / "data" / "scenarios")))
    out = tmp_path_factory.mktemp("bags") / "lift"
    write_scenario_bag(rec, out)
    return out, load_ground_truth(out), rec


def test_graph_estimates_a_held_mass_from_a_bag(ros_context, lift_bag):
    """contact -> physics -> mass_cue nodes (launch specs, sim time) on a generated lift-and-hold
    bag replayed at twice real time: the mass node pairs each keypoint frame with the physics
    outputs of its stamp (the physics node runs behind), takes its hands from the physics
    joint states, detects the grasp, and publishes estimates only while the object is
    carried, stamped with frame stamps; the physics node applies them as hand loads."""
    import rclpy
    from sensor_msgs.msg import PointCloud2

    from mocap_nodes.bag.player import BagPlayer
    from mocap_nodes.bringup import Bringup
    from mocap_nodes.ros_io.stamps import stamp_to_ns
    from mocap_nodes.ros_io.mass import estimate_from_msg
    bag, gt, rec = lift_bag
    specs = node_specs(parse_launch_args({"use_sim_time": "true", "replay": "true",
                                          "nodes": "contact_node,physics_node,mass_cue_node",
                                          "height_m": f"{rec['height_m']:.3f}", "mass_kg": f"{rec['mass_kg']:.2f}"}))
    by = {s.name: s for s in specs}
    T = np.linalg.inv(gt["camera_T_cam_world"])
    by["physics_node"].parameters.update({"ground_mode": "transform", "T_world_cam": T.ravel().tolist()})
    got = []
    n_frames = len(rec["t_s"])
    with Bringup(specs, context=ros_context) as graph:
        mass = graph.nodes["mass_cue_node"]
        probe = graph.add(rclpy.create_node("test_mass_probe", context=ros_context))
        probe.create_subscription(PointCloud2, "/mocap/mass/object/estimate", got.append, 100)
        # real speed: faster replays let a loaded machine's physics node fall behind the mass node
        player = BagPlayer(probe, str(bag), rate=1.0, start_delay_s=1.5)
        player.start()
        assert player.join(45.0)
        deadline = time.monotonic() + 30.0
        # the first frames may go out before discovery completes; the rest are all processed
        while time.monotonic() < deadline and (mass.counters["keypoint_frames"] < n_frames - 3 or mass._pending
                                               or len(got) < mass.counters["estimates"]):
            time.sleep(0.1)
        c = dict(mass.counters)
        published = graph.nodes["physics_node"].counters["processed"]   # frames with physics outputs
        loaded = graph.nodes["physics_node"].counters["held_object_frames"]
    assert c["keypoint_frames"] >= n_frames - 3 and c["errors"] == 0 and c["bad_input"] == 0, c
    # hands from the physics joint states, not the keypoints (at 2x replay on a loaded machine the
    # physics node drops some frames: those are skipped, no_hands, never mixed with keypoints)
    assert c["hands_from_physics"] >= 0.8 * c["keypoint_frames"], c
    assert c["hands_from_keypoints"] <= 0.05 * c["keypoint_frames"], c
    # the physics node may run behind (and drop frames from its queue): every
    # frame it publishes for is paired with those outputs, except the person's first ones
    # (before the mass node subscribed to the person's topics)
    assert c["body_paired"] >= published - 15 and published >= 0.5 * n_frames, (c, published)
    assert c["grasps"] >= 1 and c["estimates"] >= 30 and len(got) == c["estimates"], c
    stamps = np.asarray(gt["stamps_ns"], np.int64)
    held = stamps[np.asarray(rec["held"], bool)]
    est_stamps = np.array([stamp_to_ns(m.header.stamp) for m in got])
    assert set(est_stamps.tolist()) <= set(stamps.tolist())                    # frame stamps
    # only while carried: from the lift (after the grasp) to shortly after the put-down
    assert est_stamps.min() >= held.min() and est_stamps.max() <= held.max() + int(0.7e9)
    # ... and the physics node puts the estimated weight on the holder's hands (loop closed;
    # how many frames get it depends on how far the replay lets the physics node run
    # ahead of the mass node: 45-100 % here, also with the machine loaded)
    assert loaded >= 0.25 * c["estimates"], (loaded, c["estimates"])
    last = estimate_from_msg(got[-1])
    assert 0.05 <= last["lo_kg"] <= last["mass_kg"] <= last["hi_kg"] <= 40.0, last
    assert last["hands"] != (False, False)


def test_lost_frames_are_warned(capsys):
    # fewer joint_states than keypoint frames (a replay faster than the graph): warned
    from mocap_nodes.bringup import TopicStats
    from mocap_nodes.tools.bringup import warn_lost_frames
    stats = {"/mocap/keypoints": TopicStats("/mocap/keypoints", "x", 111),
             "/humans/bodies/abcde/joint_states": TopicStats("/humans/bodies/abcde/joint_states", "x", 14)}
    warn_lost_frames(stats, {"/mocap/keypoints": 151})
    err = capsys.readouterr().err
    assert "14 messages for 151 keypoint frames" in err and "frames were lost" in err
    stats["/humans/bodies/abcde/joint_states"].count = 140     # the monitor's discovery lag: no warning
    warn_lost_frames(stats, {"/mocap/keypoints": 151})
    assert capsys.readouterr().err == ""
    warn_lost_frames(stats, {"/mocap/keypoints": 151}, {"physics_node": {"processed": 38}})  # its own count decides
    assert "physics_node processed 38 of 151" in capsys.readouterr().err
    warn_lost_frames(stats, {"/mocap/keypoints": 151}, {"physics_node": {"processed": 151}})
    assert capsys.readouterr().err == ""
    # any loss counts (306 of 322 was not warned below a 95 % threshold), the contact node's too,
    # with the queue drops as the cause when there were some
    warn_lost_frames(stats, {"/mocap/keypoints": 151}, {"physics_node": {"processed": 149, "dropped": 2},
                                                        "contact_node": {"processed": 139}})
    err = capsys.readouterr().err
    assert "physics_node processed 149 of 151 keypoint frames: 2 dropped from its queue" in err, err
    assert "contact_node processed 139 of 151" in err, err
    # stopped before the end (Ctrl-C, --duration): the last frames in flight are no loss
    warn_lost_frames(stats, {"/mocap/keypoints": 151}, {"physics_node": {"processed": 149}}, complete=False)
    assert capsys.readouterr().err == ""
    # the scene-contact node's own count, and its feedback going stale while it runs behind
    warn_lost_frames(stats, {"/mocap/keypoints": 151},
                     {"physics_node": {"processed": 151, "scene_used": 16, "scene_stale": 228},
                      "scene_contact_node": {"processed": 38, "dropped": 113}})
    err = capsys.readouterr().err
    assert "scene_contact_node processed 38 of 151" in err and "feedback on 16 of 151 frames" in err, err
    warn_lost_frames(stats, {"/mocap/keypoints": 151},
                     {"physics_node": {"processed": 151, "scene_used": 149, "scene_stale": 2},
                      "scene_contact_node": {"processed": 151}})
    assert capsys.readouterr().err == ""
    # images dropped by the keypoint node before any keypoints exist (an image bag): warned too
    warn_lost_frames(stats, {"/mocap/keypoints": 151}, {"keypoint_node": {"received": 90, "dropped": 43},
                                                        "physics_node": {"processed": 151}})
    assert "keypoint_node dropped 43 of 90 images" in capsys.readouterr().err
    warn_lost_frames(stats, {"/mocap/keypoints": 151}, {"keypoint_node": {"received": 90, "dropped": 2},
                                                        "physics_node": {"processed": 151}})
    assert capsys.readouterr().err == ""
    # nothing processed for want of camera_info: that is the cause named, not the replay speed
    warn_lost_frames(stats, {"/mocap/keypoints": 151}, {"physics_node": {"processed": 0, "no_camera_info": 151}})
    err = capsys.readouterr().err
    assert "processed 0 of 151" in err and "151 skipped without camera_info" in err and "replay slower" not in err


def test_bringup_cli_warns_a_damaged_bag_once_and_exits_3(short_bag, tmp_path, capsys):
    """An interrupted recording: played up to where it is readable, its storage errors warned
    (once each: the library logger does not print them a second time), exit 3 as mocap-play."""
    import shutil

    from mocap_nodes.tools.bringup import main
    bag, _ = short_bag
    damaged = tmp_path / "damaged"
    shutil.copytree(bag, damaged)
    f = next(damaged.glob("*.mcap"))
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])   # its one chunk cut: nothing readable, nothing to play
    assert main(["nodes:=contact_node", "--bag", str(damaged), "--rate", "0"]) == 1
    assert "nothing was published" in capsys.readouterr().err
    f.write_bytes(data[:-3])                # cut in its summary section: every message readable
    assert main(["nodes:=contact_node", "--bag", str(damaged)]) == 3
    err = capsys.readouterr().err.splitlines()
    warned = [ln for ln in err if ln.startswith("mocap-bringup: warning:")]
    assert any("reading stopped" in ln for ln in warned), err
    # the library itself prints nothing (pytest's log capture hides Python's last-resort
    # handler here, so in a fresh interpreter): the tools' own warnings are the only copy
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", "import sys; from mocap_nodes.bag.io import BagReader; "
                          "r = BagReader(sys.argv[1]); list(r); print(len(r.summary.errors))", str(damaged)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and int(out.stdout) >= 1 and out.stderr == "", out.stderr


def test_bringup_cli_replay_in_processes_reports_the_node_counters(short_bag, capsys):
    # node processes: their counters come over /diagnostics; every frame of the bag is
    # processed (the replay starts once they are discovered, the tool waits for the outputs)
    from mocap_nodes.tools.bringup import main
    bag, _ = short_bag
    assert main(["use_sim_time:=true", "nodes:=contact_node,physics_node", "--bag", str(bag), "--processes"]) == 0
    cap = capsys.readouterr()
    for node in ("contact_node", "physics_node"):
        # with sim time too: /clock stops with the bag, the diagnostics (steady clock) go on
        line = next(ln for ln in cap.out.splitlines() if f"{node} counters (last /diagnostics)" in ln)
        assert "received 45" in line and "processed 45" in line, line
    assert "processed" not in cap.err, cap.err   # no lost-frame warning


def test_lost_frames_of_a_live_camera_are_not_blamed_on_a_replay(capsys):
    """Without a bag the advice is for a live camera (fewer nodes or --processes), not to
    replay slower or to set replay:=true (queues of seconds on a camera)."""
    from mocap_nodes.bringup import TopicStats
    from mocap_nodes.tools.bringup import warn_lost_frames
    stats = {"/mocap/keypoints": TopicStats("/mocap/keypoints", "x", 442)}
    warn_lost_frames(stats, None, {"keypoint_node": {"received": 831, "dropped": 389},
                                   "physics_node": {"processed": 305, "dropped": 137}},
                     complete=False, replaying=False)
    err = capsys.readouterr().err
    assert "keypoint_node dropped 389 of 831" in err and "physics_node processed 305 of 442" in err, err
    assert "replay" not in err and "nodes:=keypoint_node,contact_node,physics_node" in err, err


def test_bag_inputs_switch_to_a_bags_compressed_images_and_warn_a_bag_without_inputs():
    """mocap-video2bag --compressed writes <image>/compressed: the keypoint node is switched to
    compressed:=true unless the arguments set it; a bag without any of the graph's inputs is
    warned (nothing would be processed)."""
    from mocap_nodes.launch_config import LaunchArgs
    from mocap_nodes.tools.bringup import bag_inputs
    nodes = ["keypoint_node", "contact_node", "physics_node"]
    comp = {"/camera/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
            "/camera/camera_info": "sensor_msgs/msg/CameraInfo"}
    la, notes = bag_inputs(LaunchArgs(), nodes, comp, {}, set())
    assert la.compressed and len(notes) == 1 and "compressed:=true" in notes[0]
    la, notes = bag_inputs(LaunchArgs(), nodes, comp, {}, {"compressed"})      # said explicitly: kept
    assert not la.compressed and "none of the graph's inputs" in notes[-1]
    raw = {"/cam/raw": "sensor_msgs/msg/Image"}
    la, notes = bag_inputs(LaunchArgs(), nodes, raw, {"/cam/raw": "/camera/image_raw"}, set())  # remapped
    assert not la.compressed and notes == []
    la, notes = bag_inputs(LaunchArgs(compressed=True), nodes, {"/camera/image_raw": "sensor_msgs/msg/Image"},
                           {}, set())
    assert not la.compressed and "compressed:=false" in notes[0]
    keypoints = {"/mocap/keypoints": "sensor_msgs/msg/PointCloud2"}           # a keypoint bag (the demo's)
    assert bag_inputs(LaunchArgs(), nodes, keypoints, {}, set()) == (LaunchArgs(), [])
    _, notes = bag_inputs(LaunchArgs(), ["keypoint_node"], keypoints, {}, set())
    assert "none of the graph's inputs (/camera/image_raw)" in notes[0]


@pytest.mark.parametrize("sig, code, twice", [("SIGINT", 130, False), ("SIGTERM", 143, False),
                                             ("SIGTERM", 143, True)])
def test_bringup_cli_stopped_during_a_replay_says_so_and_exits_with_the_signal(short_bag, sig, code, twice):
    """Ctrl-C or SIGTERM (timeout, docker stop) in the middle of a replay: the graph stops
    cleanly, the summary says interrupted (no lost-frame warnings) and the exit code is 130 /
    143 (before 2026-12-21: 0 with lost-frame warnings, or killed by SIGTERM without any); a
    second signal during the shutdown (node processes) is ignored (it aborted the clean-up:
    exit 134)."""
    import os
    import signal
    import subprocess
    import sys
    import time
    bag, _ = short_bag
    env = dict(os.environ)
    proc = subprocess.Popen([sys.executable, "-m", "mocap_nodes.tools.bringup", "nodes:=contact_node,physics_node",
                             "--bag", str(bag), "--rate", "0.2"] + (["--processes"] if twice else []),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 60
    line = ""
    while "replaying" not in line and time.monotonic() < deadline:   # the nodes are up (however loaded
        line = proc.stdout.readline()                                 # the machine), the replay begins
    assert "replaying" in line
    time.sleep(5.0 if twice else 3.0)  # in the replay (its start delay 3 / 1 s, 45 frames at 0.2x: ~7 s)
    proc.send_signal(getattr(signal, sig))
    if twice:
        time.sleep(0.3)
        proc.send_signal(getattr(signal, sig))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == code, (proc.returncode, err[-2000:])
    assert "interrupted" in err and "frames were lost" not in err and "Traceback" not in err, err[-2000:]
    assert "topics seen" in out


def test_bringup_cli_a_replay_that_nothing_processed_is_an_error(short_bag, capsys):
    """A bag whose topics are none of the graph's inputs (here its keypoints remapped away):
    warned before the replay, and exit 1 after it (before 2026-12-21: silence and exit 0)."""
    from mocap_nodes.tools.bringup import main
    bag, _ = short_bag
    assert main(["nodes:=contact_node", "--bag", str(bag), "--rate", "0", "--remap", "/mocap/keypoints:=/elsewhere"]) == 1
    err = capsys.readouterr().err
    assert "none of the graph's inputs (/mocap/keypoints)" in err and "no node processed anything" in err, err


def test_bringup_cli_a_mass_node_replay_is_no_error(short_bag, capsys):
    """The mass node counts its frames as keypoint_frames (no processed counter): a replay it
    took is no "nothing processed" error."""
    from mocap_nodes.tools.bringup import main
    bag, _ = short_bag
    assert main(["nodes:=mass_cue_node", "--bag", str(bag), "--rate", "0"]) == 0
    assert "no node processed anything" not in capsys.readouterr().err


def test_topic_monitor_releases_topics_without_publishers(ros_context):
    """TopicMonitor (mocap-bringup's summary): a topic whose publisher has gone for
    release_after_s loses its subscription (figures kept) and is subscribed again when a
    publisher returns: a live run kept one per topic of every person ever seen (~700 after
    20 min, 60 % of a core in its executor, messages lost)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String
    from mocap_nodes.bringup import TopicMonitor
    mon = TopicMonitor(context=ros_context, prefixes=("/mocap/test_release/",), discover_period_s=0.05,
                       release_after_s=0.3)
    mon.RELEASE_CHECK_PERIOD_S = 0.05
    peer = rclpy.create_node("release_peer", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(mon)
    ex.add_node(peer)

    def spin_until(cond, timeout=10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not cond():
            ex.spin_once(timeout_sec=0.02)
        return cond()
    try:
        topic = "/mocap/test_release/a"
        for round_ in (1, 2):
            pub = peer.create_publisher(String, topic, 10)
            assert spin_until(lambda: topic in mon._subs and pub.get_subscription_count() > 0)
            for _ in range(3):
                pub.publish(String(data="x"))
            assert spin_until(lambda: mon.count(topic) == 3 * round_)
            peer.destroy_publisher(pub)
            assert spin_until(lambda: topic not in mon._subs)
            assert mon.released == round_ and mon.count(topic) == 3 * round_   # the figures stay
    finally:
        ex.shutdown()
        mon.destroy_node()
        peer.destroy_node()


def test_a_node_whose_launcher_is_gone_says_why_it_exits():
    """base.end_with_parent: the launcher's pid in the environment is not the parent (gone,
    or the variable inherited by a node started by hand): exit 0 with one line, not silently."""
    import os
    import subprocess
    import sys
    from mocap_nodes.nodes.base import PARENT_PID_ENV
    env = dict(os.environ, **{PARENT_PID_ENV: "1"})
    out = subprocess.run([sys.executable, "-c", "from mocap_nodes.nodes.base import end_with_parent; "
                          "end_with_parent(); print('still here')"], env=env, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and "still here" not in out.stdout
    assert "the launcher that started this node is gone" in out.stderr
