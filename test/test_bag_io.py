"""Tests of mocap_nodes.bag: rosbag2 round trips of rclpy messages via rosbags."""
from __future__ import annotations

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from sensor_msgs.msg import CameraInfo, Image, JointState, PointCloud2, PointField
from std_msgs.msg import String

from mocap_nodes.bag import (BagError, BagReader, BagSummary, BagWriter, make_typestore,
                             msgtype_of, read_bag, register_msg_files, resolve_msg_class)
from mocap_nodes.core.errors import InputValueError, ParameterError, StampError

SEC = 1_000_000_000


def _stamp(ns: int) -> Time:
    return Time(sec=ns // SEC, nanosec=ns % SEC)


def _messages():
    """(topic, stamp_ns, msg) of several types, stamps in increasing order."""
    rng = np.random.default_rng(5)
    out = []
    for k in range(3):
        t = 1_700_000_000 * SEC + k * 33_333_333
        pts = rng.normal(size=(33, 4)).astype(np.float32)
        pc = PointCloud2()
        pc.header.stamp, pc.header.frame_id = _stamp(t), "camera_optical"
        pc.height, pc.width = 1, 33
        pc.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                     for i, n in enumerate(("x", "y", "z", "confidence"))]
        pc.point_step, pc.row_step, pc.is_dense = 16, 16 * 33, True
        pc.data = pts.tobytes()
        out.append(("/humans/bodies/abcde/keypoints", t, pc))

        info = CameraInfo()
        info.header.stamp, info.header.frame_id = _stamp(t), "camera_optical"
        info.width, info.height, info.distortion_model = 640, 480, "plumb_bob"
        info.k = [600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0]
        info.d = [0.1, -0.05, 0.0, 0.0, 0.0]
        out.append(("/camera/camera_info", t, info))

        img = Image()
        img.header.stamp = _stamp(t)
        img.height, img.width, img.encoding, img.step = 4, 5, "rgb8", 15
        img.data = rng.integers(0, 256, size=60, dtype=np.uint8).tobytes()
        out.append(("/camera/image_raw", t, img))

        js = JointState()
        js.header.stamp = _stamp(t + 1000)
        js.name = ["hip_x", "knee"]
        js.position, js.velocity, js.effort = [0.1 * k, -0.2], [0.0, 1.0], [12.5, -3.0]
        out.append(("/humans/bodies/abcde/joint_states", t + 1000, js))

        w = WrenchStamped()
        w.header.stamp, w.header.frame_id = _stamp(t + 2000), "world"
        w.wrench.force.z = 686.7 - k
        w.wrench.torque.x = 0.5
        out.append(("/humans/bodies/abcde/grf/left", t + 2000, w))
    out.append(("/humans/bodies/abcde/urdf", 1_700_000_000 * SEC + 5, String(data="<robot/>")))
    return out


def _write(path, storage, messages=None):
    messages = _messages() if messages is None else messages
    with BagWriter(path, storage) as bag:
        for topic, t, msg in messages:
            if isinstance(msg, String):
                bag.write(topic, msg, stamp_ns=t)
            else:
                bag.write(topic, msg)  # stamp from header
    return messages


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip_preserves_messages_and_stamps(tmp_path, storage):
    assert not rclpy.ok()  # nothing here may need rclpy.init()
    sent = _write(tmp_path / "bag", storage)
    reader = BagReader(tmp_path / "bag")
    got = list(reader)
    assert not rclpy.ok()
    assert reader.summary.storage == storage
    assert reader.summary.ok and reader.summary.total_read == len(sent)
    key = lambda item: (item[0], item[1])  # noqa: E731
    assert sorted(got, key=key) == sorted(sent, key=key)
    stamps = [s for _, s, _ in got]
    assert stamps == sorted(stamps)  # yielded in log-time order
    assert reader.summary.first_stamp_ns == min(s for _, s, _ in sent)
    assert reader.topic_types()["/camera/camera_info"] == "sensor_msgs/msg/CameraInfo"


def test_single_mcap_file_and_topic_filter(tmp_path):
    sent = _write(tmp_path / "bag", "mcap")
    mcap = next((tmp_path / "bag").glob("*.mcap"))
    topics = {"/camera/camera_info", "/humans/bodies/abcde/urdf"}
    summary = BagSummary()
    got = list(read_bag(mcap, topics=topics, summary=summary))
    assert {t for t, _, _ in got} == topics
    assert len(got) == sum(t in topics for t, _, _ in sent) == 4
    assert summary.read == {"/camera/camera_info": 3, "/humans/bodies/abcde/urdf": 1}
    assert list(read_bag(mcap, topics=["/nope"])) == []


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_corrupt_message_is_skipped_and_counted(tmp_path, storage):
    p = tmp_path / "bag"
    with BagWriter(p, storage) as bag:
        for k in range(4):
            js = JointState(name=["a"], position=[float(k)])
            js.header.stamp = _stamp(k * SEC)
            if k == 2:  # garbage: a string length far beyond the buffer
                bag.write_raw("/js", "sensor_msgs/msg/JointState",
                              b"\x00\x01\x00\x00" + b"\xff" * 12, k * SEC)
            else:
                bag.write("/js", js)
        bag.write("/s", String(data="after"), stamp_ns=5 * SEC)
    reader = BagReader(p)
    got = list(reader)
    assert [m.position[0] for t, _, m in got if t == "/js"] == [0.0, 1.0, 3.0]
    assert got[-1].msg.data == "after"
    assert reader.summary.skipped_corrupt == {"/js": 1}
    assert not reader.summary.ok


def test_header_stamp_regression_is_reported(tmp_path):
    p = tmp_path / "bag"
    with BagWriter(p) as bag:
        for k, hdr in enumerate((3, 1, 2)):  # header stamps go back, log times increase
            js = JointState()
            js.header.stamp = _stamp(hdr * SEC)
            bag.write("/js", js, stamp_ns=(10 + k) * SEC)
    reader = BagReader(p)
    got = list(reader)
    assert [s for _, s, _ in got] == [10 * SEC, 11 * SEC, 12 * SEC]
    assert reader.summary.nonmonotonic_header == {"/js": 1}
    assert reader.summary.nonmonotonic_log == {}


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_rosbags_reads_embedded_definitions(tmp_path, storage):
    """A reader with no type knowledge (like Foxglove) decodes the bag from its schemas."""
    sent = _write(tmp_path / "bag", storage)
    with Reader(tmp_path / "bag") as r:
        for c in r.connections:
            assert c.msgdef.data and c.digest.startswith("RIHS01_")
    by_key = {(t, s): m for t, s, m in sent}
    n = 0
    with AnyReader([tmp_path / "bag"]) as ar:  # no default typestore: must use the bag's
        for conn, stamp, raw in ar.messages():
            obj = ar.deserialize(raw, conn.msgtype)
            ref = by_key[(conn.topic, stamp)]
            if conn.msgtype == "sensor_msgs/msg/PointCloud2":
                assert bytes(obj.data) == bytes(ref.data) and obj.fields[3].name == "confidence"
            elif conn.msgtype == "sensor_msgs/msg/CameraInfo":
                np.testing.assert_array_equal(obj.k, ref.k)
                assert obj.distortion_model == "plumb_bob"
            elif conn.msgtype == "sensor_msgs/msg/JointState":
                assert list(obj.name) == ref.name and list(obj.effort) == list(ref.effort)
            elif conn.msgtype == "geometry_msgs/msg/WrenchStamped":
                assert obj.wrench.force.z == ref.wrench.force.z
            elif conn.msgtype == "std_msgs/msg/String":
                assert obj.data == "<robot/>"
            n += 1
    assert n == len(sent)


CUSTOM_MSG = """# a test record
std_msgs/Header header
float64[] contact_prob   # [0, 1]
string person_id
"""


def test_custom_msg_definition_write_and_read(tmp_path):
    msg_dir = tmp_path / "mocap_nodes" / "msg"
    msg_dir.mkdir(parents=True)
    (msg_dir / "ContactRecord.msg").write_text(CUSTOM_MSG)
    p = tmp_path / "bag"
    with BagWriter(p, msg_files=[msg_dir]) as bag:
        ts = bag.typestore
        Rec = ts.types["mocap_nodes/msg/ContactRecord"]
        Header = ts.types["std_msgs/msg/Header"]
        T = ts.types["builtin_interfaces/msg/Time"]
        rec = Rec(header=Header(stamp=T(sec=7, nanosec=5), frame_id="world"),
                  contact_prob=np.array([0.9, 0.1]), person_id="abcde")
        assert msgtype_of(rec) == "mocap_nodes/msg/ContactRecord"
        bag.write("/rec", rec)                       # stamp from its header
        bag.write("/s", String(data="x"), stamp_ns=1)
    plain = BagReader(p)
    got = list(plain)
    assert [t for t, _, _ in got] == ["/s"]          # no rclpy class: skipped, counted
    assert plain.summary.skipped_unknown_type == {"/rec": 1}
    assert plain.summary.unknown_types == {"/rec": "mocap_nodes/msg/ContactRecord"}
    fb = BagReader(p, rosbags_fallback=True)
    rec_back = [m for t, _, m in fb if t == "/rec"]
    assert len(rec_back) == 1 and fb.summary.ok
    assert rec_back[0].person_id == "abcde"
    np.testing.assert_array_equal(rec_back[0].contact_prob, [0.9, 0.1])
    assert [s for t, s, _ in fb if t == "/rec"] == [7 * SEC + 5]


def test_register_msg_files_package_names(tmp_path):
    d = tmp_path / "repo" / "msg"  # like the repository's msg/ folder
    d.mkdir(parents=True)
    (d / "Rec.msg").write_text("float64 x\n")
    ts = make_typestore()
    assert register_msg_files(ts, [d]) == ["mocap_nodes/msg/Rec"]
    other = tmp_path / "other_pkg" / "msg"
    other.mkdir(parents=True)
    (other / "Thing.msg").write_text("int32 n\n")
    assert register_msg_files(ts, [other / "Thing.msg"], package=None) == [
        "other_pkg/msg/Thing"]
    (d / "Bad.msg").write_text("float64[ x\n")
    with pytest.raises(ParameterError, match="Bad.msg"):
        register_msg_files(make_typestore(), [d / "Bad.msg"])


def test_writer_and_reader_errors(tmp_path):
    p = tmp_path / "bag"
    with BagWriter(p) as bag:
        with pytest.raises(StampError):
            bag.write("/s", String(data="no header"))
        bag.write("/s", String(data="a"), stamp_ns=1)
        with pytest.raises(InputValueError, match="already has type"):
            bag.write("/s", JointState(), stamp_ns=2)
        with pytest.raises(ParameterError, match="register"):
            bag.write_raw("/x", "mocap_nodes/msg/Unknown", b"\x00\x01\x00\x00", 3)
        with pytest.raises(StampError):
            bag.write("/s", String(data="b"), stamp_ns=-5)
        with pytest.raises(InputValueError):
            bag.write("/s", object(), stamp_ns=4)
    with pytest.raises(BagError, match="exists"):
        BagWriter(p)
    with pytest.raises(ParameterError):
        BagWriter(tmp_path / "other", storage="rosbag1")
    with pytest.raises(BagError):
        BagReader(tmp_path / "missing")
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(BagError):
        list(BagReader(tmp_path / "junk.mcap"))
    with pytest.raises(ParameterError):
        register_msg_files(make_typestore(), [tmp_path / "nope.msg"])


def test_type_resolution():
    assert resolve_msg_class("sensor_msgs/msg/PointCloud2") is PointCloud2
    assert resolve_msg_class("not_a_pkg_xyz/msg/Foo") is None
    assert resolve_msg_class("bad type") is None
    assert msgtype_of(WrenchStamped()) == "geometry_msgs/msg/WrenchStamped"
    assert msgtype_of(CameraInfo) == "sensor_msgs/msg/CameraInfo"


def test_interrupted_mcap_recording_is_read_up_to_its_last_complete_chunk(tmp_path):
    # an interrupted recording: the MCAP file ends mid-chunk (no summary, no footer) and its
    # folder may lack metadata.yaml; the complete chunks (1 MiB each here) are still read
    n = 10
    with BagWriter(tmp_path / "bag") as bag:
        for k in range(n):
            img = Image(height=480, width=640, encoding="rgb8", step=1920, data=bytes([k]) * (640 * 480 * 3))
            img.header.stamp = _stamp(SEC + k)
            bag.write("/camera/image_raw", img)
    f = next((tmp_path / "bag").glob("*.mcap"))
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(BagError):
        BagReader(tmp_path / "bag")._open_reader()  # the indexed reader cannot
    reader = BagReader(tmp_path / "bag")
    got = list(reader)
    assert 3 <= len(got) < n
    assert [m.msg.data[0] for m in got] == list(range(len(got)))           # in order, intact
    assert [m.stamp_ns for m in got] == [SEC + k for k in range(len(got))]
    assert reader.summary.storage == "mcap (unindexed)" and len(reader.summary.errors) == 2
    assert "reading stopped" in reader.summary.errors[1] and not reader.summary.ok
    assert reader.topic_types() == {"/camera/image_raw": "sensor_msgs/msg/Image"}
    # the same file alone, and without metadata.yaml in the folder
    (tmp_path / "bag" / "metadata.yaml").unlink()
    assert len(list(BagReader(tmp_path / "bag"))) == len(got)
    assert len(list(BagReader(f, topics=["/other"]))) == 0
    # a complete file in a folder without metadata.yaml: everything, in file order
    _write(tmp_path / "full", "mcap")
    (tmp_path / "full" / "metadata.yaml").unlink()
    r = BagReader(tmp_path / "full")
    assert len(list(r)) == len(_messages()) and "metadata" in r.summary.errors[0]


@pytest.mark.parametrize("damage", ["cut_3_bytes_short", "cut_in_summary", "corrupt_end"])
def test_an_mcap_damaged_at_its_end_is_read_in_file_order(tmp_path, damage):
    """A cut inside the summary section / footer (struct.error in the readers) or a footer whose
    summary offset points into the data (garbage lengths: OverflowError / MemoryError in
    rosbags) used to end every tool with a traceback; now every message before the damage is
    read in file order, the damage noted."""
    import struct
    _write(tmp_path / "bag", "mcap")
    f = next((tmp_path / "bag").glob("*.mcap"))
    data = bytearray(f.read_bytes())
    last = _message_record_offsets(bytes(data))[-1]
    if damage == "cut_3_bytes_short":
        data = data[:-3]
    elif damage == "cut_in_summary":
        data = data[:last + (len(data) - last) * 3 // 4]
    else:  # the footer's summary_start (the footer: opcode, length, 3 fields; then the magic)
        struct.pack_into("<Q", data, len(data) - 28, len(data) // 2)
    f.write_bytes(bytes(data))
    r = BagReader(tmp_path / "bag")
    got = list(r)
    assert len(got) == len(_messages()) and not r.summary.ok and r.summary.errors


def test_a_writer_that_dies_leaves_what_it_flushed_readable(tmp_path):
    # a run killed (or out of disk space) after writing: its MCAP has no summary, no footer
    # and no metadata.yaml; what the periodic flush put on disk is read back. Small messages
    # (one 1 MiB chunk would hold the whole run) with flush_period_s 0 (every write).
    import subprocess
    import sys
    script = ("import os, sys\nfrom std_msgs.msg import String\nfrom mocap_nodes.bag import BagWriter\n"
              "w = BagWriter(sys.argv[1], sys.argv[3], flush_period_s=float(sys.argv[2])).open()\n"
              "for k in range(50):\n    w.write('/t', String(data=f'm{k}'), stamp_ns=1000 + k)\n"
              "os._exit(0)\n")
    for period, storage in ((0.0, "mcap"), (1e9, "mcap"), (0.0, "sqlite3")):
        bag = tmp_path / f"bag_{period:g}_{storage}"
        subprocess.run([sys.executable, "-c", script, str(bag), str(period), storage], check=True, timeout=120)
        assert not (bag / "metadata.yaml").exists()
        if period:
            with pytest.raises(BagError):                          # never flushed: nothing readable
                list(BagReader(bag))
        else:                                                      # the folder, as written
            reader = BagReader(bag)
            assert [m.msg.data for m in reader] == [f"m{k}" for k in range(50)]
            assert "metadata" in reader.summary.errors[0]


def _message_record_offsets(data: bytes) -> list:
    """Offsets of the Message records inside the (uncompressed) chunks of an MCAP file."""
    import struct
    out, pos = [], 8
    while pos + 9 <= len(data):
        op, ln = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if op == 0x06:  # Chunk: start, end, uncompressed size, crc, compression, records
            q = pos + 9 + 8 + 8 + 8 + 4
            q += 4 + struct.unpack_from("<I", data, q)[0]
            end = q + 8 + struct.unpack_from("<Q", data, q)[0]
            q += 8
            while q < end:
                if data[q] == 0x05:
                    out.append(q)
                q += 9 + struct.unpack_from("<Q", data, q + 1)[0]
        pos += 9 + ln
    return out


def test_damaged_records_are_reported_and_the_rest_recovered(tmp_path):
    # a bit flip in a record length in the middle of the only chunk (no chunk CRCs): the
    # indexed reader stops with a struct error; the records before the damage are still
    # read in file order, and the shortfall against the index is a storage error
    import struct
    _write(tmp_path / "bag", "mcap")
    f = next((tmp_path / "bag").glob("*.mcap"))
    data = bytearray(f.read_bytes())
    offs = _message_record_offsets(bytes(data))
    total = len(_messages())
    assert len(offs) == total
    struct.pack_into("<Q", data, offs[total // 2] + 1, 5)   # a 5-byte message record
    f.write_bytes(bytes(data))
    r = BagReader(tmp_path / "bag")
    got = list(r)
    assert total // 2 - 1 <= len(got) < total and not r.summary.ok
    assert any("indexed reading stopped" in e for e in r.summary.errors)
    assert any("of the" in e and "messages the bag's index lists" in e for e in r.summary.errors)
    # an index that lists more than the storage holds (a lost sqlite row, a cut chunk)
    _write(tmp_path / "sq", "sqlite3")
    meta = tmp_path / "sq" / "metadata.yaml"
    topic = "/humans/bodies/abcde/joint_states"
    n = sum(1 for t, _, _ in _messages() if t == topic)
    entry = f"- message_count: {n}\n    topic_metadata:\n      name: {topic}\n"
    assert entry in meta.read_text()
    meta.write_text(meta.read_text().replace(entry, entry.replace(f"count: {n}", f"count: {n + 3}")))
    r = BagReader(tmp_path / "sq")
    assert len(list(r)) == total
    assert r.summary.errors == [f"{topic}: {n} of the {n + 3} messages the bag's index lists were read "
                                "(damaged storage?)"]
