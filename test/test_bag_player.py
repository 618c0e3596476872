"""Bag replay onto a real rclpy/DDS graph with /clock and remapping."""
from __future__ import annotations

import time

import pytest
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from mocap_nodes.bag.io import BagWriter
from mocap_nodes.bag.player import BagPlayer, parse_remaps
from mocap_nodes.core.errors import ParameterError
from mocap_nodes.ros_io.stamps import ns_to_stamp, stamp_to_ns

T0 = 1_700_000_000_000_000_000
N = 12
DT_NS = 50_000_000  # 20 Hz


@pytest.fixture
def bag(tmp_path):
    path = tmp_path / "b"
    with BagWriter(path) as w:
        for i in range(N):
            js = JointState(name=["a"], position=[float(i)])
            js.header.stamp = ns_to_stamp(T0 + i * DT_NS)
            w.write("/js", js)
            w.write("/note", String(data=f"n{i}"), stamp_ns=T0 + i * DT_NS + 1)
    return path


def test_parse_remaps():
    assert parse_remaps(["/a:=/b", "/c:=/d"]) == {"/a": "/b", "/c": "/d"}
    assert parse_remaps(["/a:=b/c", "/d:=~/e"]) == {"/a": "b/c", "/d": "~/e"}  # relative names are names
    for bad in ("/a", ":=/b", "/a:="):
        with pytest.raises(ParameterError):
            parse_remaps([bad])
    for bad, name in (("/mocap/keypoints:=/bad topic", "/bad topic"), ("/a:=/9x", "/9x"),
                      ("/a:=/b-c", "/b-c"), ("/a:=/b/", "/b/"), ("/x y:=/b", "/x y")):
        with pytest.raises(ParameterError, match=f"remap .*'{name}' is not a valid topic name"):
            parse_remaps([bad])


def test_bad_remaps_topics_and_bags_fail_in_the_constructor(ros_context, bag, tmp_path):
    """Not later in the replay thread: an invalid remap target, a requested topic the bag
    does not have, a bag that does not open. A remap of a topic the bag does not have is warned."""
    import rclpy
    from mocap_nodes.bag.io import BagError
    node = rclpy.create_node("player_test_bad", context=ros_context)
    with pytest.raises(ParameterError, match="not a valid topic name"):
        BagPlayer(node, bag, remap={"/js": "/bad topic"})
    with pytest.raises(ParameterError, match=r"topics \['/nope'\] are not in bag"):
        BagPlayer(node, bag, topics=["/js", "/nope"])
    garbage = tmp_path / "garbage.mcap"
    garbage.write_text("garbage\n")
    with pytest.raises(BagError, match="cannot open bag"):
        BagPlayer(node, garbage)
    warnings = []

    class Logger:
        def warning(self, msg):
            warnings.append(msg)
    node.get_logger = Logger
    BagPlayer(node, bag, remap={"/nope": "/x", "/js": "/y"})
    assert len(warnings) == 1 and "['/nope'] are not in bag" in warnings[0]
    # one output topic, one type; /clock is the player's own
    with pytest.raises(ParameterError, match="would carry"):
        BagPlayer(node, bag, remap={"/note": "/js"})
    with pytest.raises(ParameterError, match="/clock"):
        BagPlayer(node, bag, remap={"/note": "/clock"})
    BagPlayer(node, bag, remap={"/note": "/clock"}, publish_clock=False)
    node.destroy_node()


def test_a_failing_replay_thread_keeps_its_error(ros_context, bag, monkeypatch):
    import rclpy
    from mocap_nodes.bag.io import BagError, BagReader
    node = rclpy.create_node("player_test_thread", context=ros_context)
    player = BagPlayer(node, bag, rate=0)

    def broken(self):
        raise BagError("storage exploded")
        yield  # noqa - a generator
    monkeypatch.setattr(BagReader, "__iter__", broken)
    player.start()
    assert player.join(10.0)
    assert isinstance(player.error, BagError) and "storage exploded" in str(player.error)
    node.destroy_node()


def test_play_cli_errors(bag, tmp_path, capsys):
    """mocap-play: invalid remap targets, unknown topics and bad bags: one line, exit 2."""
    from mocap_nodes.tools.play import main
    garbage = tmp_path / "garbage.mcap"
    garbage.write_text("garbage\n")
    for argv, msg in (([str(bag), "--remap", "/js:=/bad topic"], "not a valid topic name"),
                      ([str(bag), "--remap", "/js:=/9x"], "must not start with a number"),
                      ([str(bag), "--topics", "/nope"], "are not in bag"),
                      ([str(garbage)], "cannot open bag")):
        assert main(argv + ["--delay", "0", "--rate", "0"]) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err and err.startswith("mocap-play: error:"), err
    # a replay that would never end (a bag second in 31 years), NaN / negative delays
    for argv, msg in ((["--rate", "1e-9", "--delay", "0"], "rate"), (["--rate", "nan", "--delay", "0"], "rate"),
                      (["--rate", "0", "--delay", "-1"], "start delay"), (["--rate", "0", "--delay", "nan"], "start delay")):
        assert main([str(bag)] + argv) == 2, argv
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err and err.startswith("mocap-play: error:"), err
    assert main([str(bag), "--delay", "0", "--rate", "0", "--no-clock"]) == 0
    assert "/js: 12 messages" in capsys.readouterr().out
    # an interrupted recording whose first chunk never completed: nothing to play is an error
    src = next(iter(sorted(p for p in ([bag] if str(bag).endswith(".mcap") else bag.glob("*.mcap")))))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(src.read_bytes()[:200])
    rc = main([str(cut), "--delay", "0", "--rate", "0", "--no-clock"])
    err = capsys.readouterr().err
    assert rc == 1 and "nothing was published" in err and "reading stopped" in err and "Traceback" not in err, err


def test_replay_with_clock_and_remap(ros_context, bag):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    sub = rclpy.create_node("player_test_sub", context=ros_context)
    pub_node = rclpy.create_node("player_test_pub", context=ros_context)
    got_js, got_note, clocks = [], [], []
    sub.create_subscription(JointState, "/remapped_js", got_js.append, 100)
    sub.create_subscription(String, "/note", got_note.append, 100)
    sub.create_subscription(Clock, "/clock", lambda m: clocks.append(stamp_to_ns(m.clock)), 100)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sub)
    player = BagPlayer(pub_node, bag, rate=2.0, remap={"/js": "/remapped_js"}, start_delay_s=1.0)
    t0 = time.perf_counter()
    player.start()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and (len(got_js) < N or len(got_note) < N or not player.join(0)):
        ex.spin_once(timeout_sec=0.02)
    for _ in range(10):
        ex.spin_once(timeout_sec=0.01)
    wall = time.perf_counter() - t0
    assert [m.position[0] for m in got_js] == [float(i) for i in range(N)]
    assert [stamp_to_ns(m.header.stamp) for m in got_js] == [T0 + i * DT_NS for i in range(N)]
    assert len(got_note) == N
    assert player.stats.published == {"/remapped_js": N, "/note": N}
    # /clock follows the bag time, monotonically
    assert clocks and clocks == sorted(clocks) and clocks[0] == T0 and clocks[-1] == T0 + (N - 1) * DT_NS + 1
    # paced at rate 2: the bag spans 0.55 s -> >= 0.27 s of replay after the start delay
    assert player.stats.wall_s >= 1.0 + 0.27 and wall < 15


def test_missing_bag_is_a_clear_error(ros_context, tmp_path):
    import rclpy
    from mocap_nodes.bag.io import BagError
    node = rclpy.create_node("player_test_missing", context=ros_context)
    with pytest.raises(BagError, match="does not exist"):
        BagPlayer(node, tmp_path / "nope")


def test_play_cli_stops_on_sigterm(bag, tmp_path):
    """SIGTERM during a replay: stopped between two messages, exit 143, no traceback (rclpy's
    own handler invalidated the context under the next publish: RCLError)."""
    import os
    import signal
    import subprocess
    import sys
    import time
    env = dict(os.environ)
    proc = subprocess.Popen([sys.executable, "-m", "mocap_nodes.tools.play", str(bag), "--rate", "0.01",
                             "--delay", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stdout.readline().startswith("playing ")   # the replay (55 s at this rate) has begun
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 143, (proc.returncode, err)
    assert "Traceback" not in err and "stopped by SIGTERM" in err, err


def test_replay_waits_for_discovered_subscribers_and_warns_about_none(ros_context, bag, capfd):
    """No start delay: a subscriber the graph knows of but that has not matched yet is waited
    for (every message arrives); a topic nobody subscribes to is warned as the replay begins
    (its messages are lost until one appears) and listed in stats.unsubscribed."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    sub = rclpy.create_node("player_wait_sub", context=ros_context)
    pub_node = rclpy.create_node("player_wait_pub", context=ros_context)
    from rclpy.qos import DurabilityPolicy, QoSProfile
    got, notes = [], []
    sub.create_subscription(JointState, "/js", got.append, 100)
    # a transient-local subscription never matches the player's volatile /note: not waited for
    sub.create_subscription(String, "/note", notes.append, QoSProfile(
        depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sub)
    player = BagPlayer(pub_node, bag, rate=4.0, start_delay_s=0.0)
    player.start()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and (len(got) < N or not player.join(0)):
        ex.spin_once(timeout_sec=0.02)
    assert len(got) == N and notes == []
    assert player.stats.unsubscribed == ["/note"] and player.stats.wall_s < 3.0   # no 5-s wait for it
    assert "no subscriber on /note as the replay begins" in capfd.readouterr().err
    ex.shutdown()
    sub.destroy_node()
    pub_node.destroy_node()


def test_a_latched_topic_is_replayed_transient_local(ros_context, tmp_path):
    """A recorded <id>/urdf goes out transient-local, as the physics node offers it: a
    subscriber that joins after the replay still gets it (and one is not waited for in vain)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    path = tmp_path / "u"
    with BagWriter(path) as w:
        w.write("/humans/bodies/abcde/urdf", String(data="<robot/>"), stamp_ns=T0)
    pub_node = rclpy.create_node("player_latch_pub", context=ros_context)
    player = BagPlayer(pub_node, path, rate=0.0)
    player.play()
    sub = rclpy.create_node("player_latch_sub", context=ros_context)
    got = []
    sub.create_subscription(String, "/humans/bodies/abcde/urdf", got.append, QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sub)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not got:
        ex.spin_once(timeout_sec=0.05)
    assert [m.data for m in got] == ["<robot/>"]
    ex.shutdown()
    sub.destroy_node()
    pub_node.destroy_node()
