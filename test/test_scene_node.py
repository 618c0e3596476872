"""scene_contact_node over real rclpy/DDS (keypoints + camera_info + a scene cloud in; scene
map, body contacts, summary, corrected pose, correction out with the input stamps), the
scene wire formats, and config YAML == declared parameters."""
from __future__ import annotations

import copy
import json
import sys
import types
import warnings

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
import rclpy
from geometry_msgs.msg import PoseStamped, TransformStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, JointState, PointCloud2
from std_msgs.msg import Header

from bench.monocular import CameraRig, MonocularErrorModel, kinematic_record
from mocap_nodes.core.body_model import build_body
from mocap_nodes.core.errors import InputShapeError, InputValueError, ParameterError
from mocap_nodes.core.scene import BodySurface, DenseContactEstimator, SceneGeometry, ScenePrimitive
from mocap_nodes.core.types import KeypointFrame
from mocap_nodes.nodes.scene_contact_node import FLOOR_JSON, NODE_NAME, PARAMETERS, SceneContactNode
from mocap_nodes.ros_io.camera_info import camera_info_from_intrinsics
from mocap_nodes.ros_io.stamps import stamp_to_ns
from mocap_nodes.ros_io.keypoints import keypoint_frame_to_array, keypoint_frame_to_msg
from mocap_nodes.ros_io.stamps import ns_to_stamp
from mocap_nodes.ros_io.pointcloud import array_to_pointcloud2
from mocap_nodes.ros_io.scene import (LINK_NAMES, REGION_NAMES, SCENE_MAP_DTYPE, body_contacts_msg,
                                      correction_msg, msg_to_body_contacts, msg_to_correction,
                                      msg_to_scene_map, msg_to_summary, scene_map_msg,
                                      scene_points_from_cloud, summary_msg)
from node_harness import NodeHarness, assert_config_yaml_matches
from synthetic import swaying_q
from test_scene import CUBE_F, CUBE_V, write_mesh

PID = "scnab"
T0 = 1_800_000_000_000_000_000


def test_yaml_equals_declared_parameters():
    assert_config_yaml_matches("scene_contact.yaml", NODE_NAME, PARAMETERS, rendered=True)


# ----------------------------------------------------------------------------- wire formats
@pytest.fixture(scope="module")
def standing():
    body = build_body(1.70, 70.0, PID)
    surf = BodySurface(body)
    scene = SceneGeometry.from_primitives([ScenePrimitive("floor", "plane", (0.0, 0.0, 0.0))])
    c = DenseContactEstimator(surf).update(surf.pose(body.neutral_q()), scene, 0.0)
    return body, surf, scene, c


def test_wire_formats_round_trip(standing):
    body, surf, scene, c = standing
    assert tuple(surf.link_names) == LINK_NAMES
    m = msg_to_scene_map(scene_map_msg(T0, "w", [(PID, c.scene_points_world_m, c.scene_probability)], 0.05))
    pts, prob = m[PID]
    assert len(prob) == int(np.sum(c.scene_probability > 0.05)) and np.all(np.abs(pts[:, 2]) < 1e-6)
    b = msg_to_body_contacts(body_contacts_msg(T0, "w", surf, c))
    assert b.shape == (surf.num_points,) and np.array_equal(b["contact"].astype(bool), c.contact)
    np.testing.assert_allclose(b["z"], c.points.points_world_m[:, 2], atol=1e-6)
    assert LINK_NAMES[b["link"][c.contact][0]] in ("l_foot", "r_foot")
    s = msg_to_summary(summary_msg(T0, "w", surf, c))
    assert set(s) == set(REGION_NAMES) and s["feet"]["contact"] and not s["hands"]["contact"]
    assert abs(s["feet"]["point"][2]) < 0.03 and np.isnan(s["hands"]["point"]).all()
    d, h = msg_to_correction(correction_msg(T0, "w", np.array([0.1, -0.2, 0.03]), 0.95))
    np.testing.assert_allclose(d, [0.1, -0.2, 0.03]) and h == pytest.approx(0.95)
    with pytest.raises(InputShapeError):
        msg_to_correction(JointState(name=["root_correction_x"], position=[0.0]))
    with pytest.raises(InputShapeError):
        correction_msg(T0, "w", np.zeros(2), 1.0)


def test_scene_points_from_cloud_drops_nan_and_needs_xyz():
    a = np.zeros(4, SCENE_MAP_DTYPE)
    a["x"] = [0.0, np.nan, 1.0, 1e30]
    P, implausible = scene_points_from_cloud(array_to_pointcloud2(a))
    assert P.shape == (2, 3) and implausible == 1      # NaN: no return, dropped; 1e30: counted
    other = np.zeros(2, np.dtype([("u", "<f4")]))
    with pytest.raises(InputValueError):
        scene_points_from_cloud(array_to_pointcloud2(other))


# ----------------------------------------------------------------------------- node
@pytest.fixture(scope="module")
def sequence():
    """A 1.60 m person standing (slight motion), seen by the frontal camera without noise."""
    body = build_body(1.60, 55.0, PID)
    n = 24
    rec = kinematic_record(swaying_q(body, n, 0.02, 3.0), 30.0, body, person_id=PID)
    cam = CameraRig.for_record(rec)["frontal"]
    obs = MonocularErrorModel.zero().apply(rec, cam, seed=0)
    stamps = T0 + np.arange(n) * 33_333_333
    return rec, cam, obs.keypoint_frames(stamps, person_id=PID), stamps


class Harness(NodeHarness):
    def __init__(self, ctx, cam, **params):
        base = {"T_world_cam": [float(x) for x in cam.T_world_cam.ravel()], "scene_cloud_topic": "/scene/points",
                "scene_primitives_json": "[]", "resolve_collisions": False}
        base.update(params)
        super().__init__(ctx, SceneContactNode, "scene_test_peer", base, spin_period=0.02, default_timeout=20.0)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.kp_pub = self.peer.create_publisher(PointCloud2, "/mocap/keypoints", qos)
        self.ci_pub = self.peer.create_publisher(CameraInfo, "/camera/camera_info", qos)
        self.cloud_pub = self.peer.create_publisher(PointCloud2, "/scene/points", qos)
        self.got = {k: [] for k in ("map", "body", "summary", "js", "root", "corr")}
        ns = f"/humans/bodies/{PID}"
        for key, typ, topic in (("map", PointCloud2, "/mocap/scene_contacts"),
                                ("body", PointCloud2, f"{ns}/scene_body_contacts"),
                                ("summary", PointCloud2, f"{ns}/scene_contact_summary"),
                                ("js", JointState, f"{ns}/joint_states_scene"),
                                ("root", PoseStamped, f"{ns}/scene_root_pose"),
                                ("corr", JointState, f"{ns}/scene_correction")):
            self.peer.create_subscription(typ, topic, self.got[key].append, qos)

    def camera_ready(self, cam, stamp_ns: int, timeout: float = 10.0) -> None:
        """Wait for the node's inputs to match, send its camera_info, wait until it has it."""
        assert self.spin_until(lambda: self.matched(self.kp_pub, self.ci_pub), 10)
        self.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamp_ns), "camera_optical"))
        assert self.spin_until(lambda: self.node.intrinsics is not None, timeout)


def _floor_cloud(n=20000, seed=0):
    rng = np.random.default_rng(seed)
    a = np.zeros(n, np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4")]))
    a["x"], a["y"] = rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n)
    a["z"] = -1.0  # the cloud frame is 1 m below the world origin: T_world_cloud lifts it
    return a


def test_node_outputs_with_cloud_scene(ros_context, sequence):
    rec, cam, frames, stamps = sequence
    T_wc = np.eye(4)
    T_wc[2, 3] = 1.0
    h = Harness(ros_context, cam, T_world_cloud=[float(x) for x in T_wc.ravel()])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")        # diagnostics before any frame: no numpy warning
            assert {kv.key: kv.value for kv in h.node.diagnostics_status().values}["processing_ms_p50"] == "nan"
        assert h.spin_until(lambda: h.matched(h.kp_pub, h.cloud_pub), 10)
        h.cloud_pub.publish(array_to_pointcloud2(_floor_cloud()))
        assert h.spin_until(lambda: h.node.counters["scene_updates"] >= 1, 10)
        assert h.node.scene.cloud_world is not None and abs(np.median(h.node.scene.cloud_world[:, 2])) < 1e-6
        for k, fr in enumerate(frames):
            h.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamps[k]), "camera_optical"))
            h.kp_pub.publish(keypoint_frame_to_msg(fr))
            h.spin_until(lambda: h.node.counters["processed"] + h.node.counters["dropped"] > k, 3.0)
        assert h.spin_until(lambda: len(h.got["corr"]) >= 15 and len(h.got["map"]) >= 5, 20)
        sent = {int(s) for s in stamps}
        for key in h.got:
            got = [stamp_to_ns(m.header.stamp) for m in h.got[key]]
            assert got and set(got) <= sent and got == sorted(got), key
        assert h.node.counters["errors"] == 0 and h.node.counters["localized_windows"] >= 1
        # scale estimated from the floor contact: the 1.60 m person seen with a 1.70 m model
        d, scale = msg_to_correction(h.got["corr"][-1])
        assert scale * 1.70 == pytest.approx(1.60, abs=0.04)
        root = h.got["root"][-1].pose.position
        assert np.linalg.norm([root.x - rec["q"][-1, 0], root.y - rec["q"][-1, 1], root.z - rec["q"][-1, 2]]) < 0.05
        assert msg_to_summary(h.got["summary"][-1])["feet"]["contact"]
        assert len(h.got["js"][-1].name) == 35
        assert len(msg_to_body_contacts(h.got["body"][-1])) == 600
        status = h.node.diagnostics_status()
        keys = {kv.key for kv in status.values}
        assert f"{PID}_penetration_ratio" in keys and f"{PID}_scale" in keys
        # malformed input is counted, not fatal
        h.kp_pub.publish(PointCloud2())
        h.cloud_pub.publish(PointCloud2())
        assert h.spin_until(lambda: h.node.counters["bad_input"] >= 1 and h.node.counters["scene_bad"] >= 1, 5)
    finally:
        h.close()


def test_node_queue_size_keeps_a_burst_or_only_the_newest_frame(ros_context, sequence):
    # a burst faster than the worker (a replay): queue_size 1 (live default) keeps the newest
    # frame and counts the rest dropped; a deep queue (replay:=true) processes every frame in order
    rec, cam, frames, stamps = sequence
    for depth in (1, 64):
        h = Harness(ros_context, cam, queue_size=depth, scene_cloud_topic="", scene_primitives_json=FLOOR_JSON)
        try:
            h.camera_ready(cam, stamps[0], timeout=5)
            with h.node._cv:                     # the worker is held: every frame arrives before it runs
                for fr in frames[:12]:
                    h.node._on_keypoints(keypoint_frame_to_msg(fr))
            c = h.node.counters
            assert h.spin_until(lambda: c["processed"] + c["fit_invalid"] + c["dropped"] >= 12
                                and c["processed"] >= 1, 30)
            if depth == 1:
                assert c["dropped"] == 11 and c["processed"] == 1
            else:
                assert c["dropped"] == 0 and c["processed"] == 12
                assert h.spin_until(lambda: len(h.got["js"]) == 12, 10)
                got = [stamp_to_ns(m.header.stamp) for m in h.got["js"]]
                assert got == [int(s) for s in stamps[:12]]
        finally:
            h.close()


def test_node_frame_before_the_first_camera_info_waits_for_it(ros_context, sequence):
    rec, cam, frames, stamps = sequence
    h = Harness(ros_context, cam, scene_cloud_topic="", scene_primitives_json=FLOOR_JSON)
    try:
        assert h.spin_until(lambda: h.matched(h.kp_pub, h.ci_pub), 10)
        h.kp_pub.publish(keypoint_frame_to_msg(frames[0]))
        h.spin_until(lambda: False, 0.15)
        h.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamps[0]), "camera_optical"))
        c = h.node.counters
        assert h.spin_until(lambda: c["processed"] + c["fit_invalid"] == 1, 10)
        assert c["no_camera_info"] == 0
        # without any camera_info the frame is skipped after the wait, counted
        h2 = Harness(ros_context, cam, scene_cloud_topic="", scene_primitives_json=FLOOR_JSON,
                     camera_info_topic="/elsewhere/camera_info")
        try:
            assert h2.spin_until(lambda: h2.matched(h2.kp_pub), 10)
            h2.kp_pub.publish(keypoint_frame_to_msg(frames[1]))
            assert h2.spin_until(lambda: h2.node.counters["no_camera_info"] == 1, 5)
        finally:
            h2.close()
    finally:
        h.close()


def test_node_rejects_bad_parameters(ros_context, sequence):
    _, cam, _, _ = sequence
    for bad in ({"T_world_cloud": [1.0, 2.0]}, {"scene_primitives_json": "[{"}, {"window": 0},
                {"map_min_probability": 1.5}, {"scene_cloud_qos": "reliable"}, {"scene_cloud_qos": ""},
                {"bodies_prefix": "/bad prefix!"}, {"bodies_prefix": "/a//b"}, {"tf_timeout_s": 0.0},
                {"scene_primitives_json": json.dumps([{"type": "mesh", "pos": [0, 0, 0], "file": "/no/such.obj"}])},
                {"scene_primitives_json": json.dumps([{"type": "mesh", "pos": [0, 0, 0], "file": __file__}])},
                {"subject_height_m": 50.0}, {"scene_cloud_topic": "/bad topic"}, {"max_persons": 0}):
        with pytest.raises(ParameterError):
            Harness(ros_context, cam, **bad)


def test_node_one_bad_person_is_skipped_others_published(ros_context, sequence):
    """D8: the second person of a frame with one landmark confidence of 1.01 (or NaN) is skipped
    and counted (bad_person); the first person's outputs and the frame are not lost."""
    _, cam, frames, stamps = sequence
    h = Harness(ros_context, cam)
    try:
        h.camera_ready(cam, stamps[0])
        n = 6
        for k in range(n):
            other = copy.deepcopy(frames[k].persons[0])
            other.person_id = "fghij"
            arr = keypoint_frame_to_array(KeypointFrame(int(stamps[k]), "camera_optical",
                                                        [frames[k].persons[0], other]))
            arr["confidence"][33 + 7] = 1.01 if k % 2 else np.nan
            h.kp_pub.publish(array_to_pointcloud2(arr, Header(stamp=ns_to_stamp(int(stamps[k])),
                                                              frame_id="camera_optical"), is_dense=False))
            assert h.spin_until(lambda: h.node.counters["processed"] + h.node.counters["dropped"] > k, 10)
        assert h.spin_until(lambda: len(h.got["corr"]) == h.node.counters["processed"], 10)
        c = h.node.counters
        assert c["processed"] >= 1 and c["bad_person"] == c["processed"]
        assert c["bad_input"] == 0 and c["errors"] == 0
        assert len(h.got["js"]) == len(h.got["root"]) == len(h.got["summary"]) == c["processed"]
        assert set(h.node._persons) == {PID}
    finally:
        h.close()


def test_node_stamp_order_a_single_reordered_frame_is_skipped_a_loop_restarts(ros_context, sequence):
    """The physics pipeline's rule (StampGate): one frame not after the last (repeated) is
    skipped without restarting the fit; a bag loop (two frames back in a row) restarts once
    and is published from its second frame on; a person whose processing raises loses only
    its own frame."""
    _, cam, frames, stamps = sequence
    h = Harness(ros_context, cam)
    try:
        h.camera_ready(cam, stamps[0])
        order = [0, 1, 2, 3, 3, 4, 5, 0, 1, 2]  # a repeat, then the bag starts again
        for k, i in enumerate(order):
            h.kp_pub.publish(keypoint_frame_to_msg(frames[i]))
            assert h.spin_until(lambda: h.node.counters["processed"] + h.node.counters["dropped"] > k, 10)
        assert h.spin_until(lambda: len(h.got["js"]) == 8, 10)
        c = h.node.counters
        assert c["stamp_out_of_order"] == 2 and c["stamp_backwards"] == 1 and c["errors"] == 0
        got = [stamp_to_ns(m.header.stamp) for m in h.got["js"]]
        assert got == [int(stamps[i]) for i in (0, 1, 2, 3, 4, 5, 1, 2)]
        # one person raising inside its step: the other's frame is still published
        other = copy.deepcopy(frames[3].persons[0])
        other.person_id = "fghij"
        h.kp_pub.publish(keypoint_frame_to_msg(KeypointFrame(int(stamps[3]), "camera_optical",
                                                             [other, frames[3].persons[0]])))
        assert h.spin_until(lambda: len(h.got["js"]) == 9 and h.node.counters["processed"] == 11, 10)
        assert "fghij" in h.node._persons and h.node.counters["errors"] == 0

        def broken(*a, **k):
            raise RuntimeError("tracker bug")
        h.node._persons["fghij"].tracker.step = broken
        h.kp_pub.publish(keypoint_frame_to_msg(KeypointFrame(int(stamps[4]), "camera_optical",
                                                             [other, frames[4].persons[0]])))
        assert h.spin_until(lambda: len(h.got["js"]) == 10 and h.node.counters["errors"] == 1, 10), \
            (len(h.got["js"]), {k: v for k, v in h.node.counters.items() if v})
        assert stamp_to_ns(h.got["js"][-1].header.stamp) == int(stamps[4])
    finally:
        h.close()


def test_node_a_frame_stamped_far_ahead_is_skipped_and_the_localisation_goes_on(ros_context, sequence):
    """A single frame stamped an hour ahead (a clock glitch) is skipped (stamp_ahead); the
    next frames, back on the timeline, go on without a restart or a gap; after a pause, frames
    1 s apart (a sparse stream) are processed from the second on."""
    _, cam, frames, stamps = sequence
    h = Harness(ros_context, cam)
    try:
        h.camera_ready(cam, stamps[0])
        glitch = copy.deepcopy(frames[4])
        glitch.stamp_ns += 3600 * 10**9
        for k, fr in enumerate(frames[:4] + [glitch] + frames[5:8]):
            h.kp_pub.publish(keypoint_frame_to_msg(fr))
            assert h.spin_until(lambda: h.node.counters["processed"] + h.node.counters["dropped"] > k, 10)
        assert h.spin_until(lambda: len(h.got["js"]) == 7, 10)
        c = h.node.counters
        assert c["stamp_ahead"] == 1 and c["stamp_backwards"] == c["stamp_out_of_order"] == 0
        assert [stamp_to_ns(m.header.stamp) for m in h.got["js"]] == [int(stamps[i]) for i in (0, 1, 2, 3, 5, 6, 7)]
        assert h.node._persons[PID].tracker.gaps == 0
        # then the camera pauses and goes on at 1 frame/s: the first frame after the pause is a
        # jump of a dense stream (skipped), the next confirms it, and the sparse frames after
        # it are all processed
        for k, fr in enumerate(frames[8:12]):
            late = copy.deepcopy(fr)
            late.stamp_ns = int(stamps[7]) + (k + 1) * 10**9
            h.kp_pub.publish(keypoint_frame_to_msg(late))
            assert h.spin_until(lambda: h.node.counters["processed"] == 9 + k, 10)
        assert h.spin_until(lambda: len(h.got["js"]) == 10, 10)
        assert h.node.counters["stamp_ahead"] == 2 and h.node._persons[PID].tracker.gaps == 3
    finally:
        h.close()


def test_node_scene_cloud_and_camera_info_from_best_effort_publishers(ros_context, sequence):
    """Depth cameras and camera drivers publish best effort: with the default scene_cloud_qos
    "sensor" both the cloud and camera_info arrive (a reliable subscription would never match)."""
    _, cam, _, stamps = sequence
    h = Harness(ros_context, cam)
    try:
        be = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
        cloud_pub = h.peer.create_publisher(PointCloud2, "/scene/points", be)
        ci_pub = h.peer.create_publisher(CameraInfo, "/camera/camera_info", be)
        assert h.spin_until(lambda: h.matched(cloud_pub, ci_pub), 10), "best-effort publishers never matched"
        cloud = array_to_pointcloud2(_floor_cloud(2000))
        info = camera_info_from_intrinsics(cam.intrinsics, int(stamps[0]), "camera_optical")

        def sent():
            cloud_pub.publish(cloud)
            ci_pub.publish(info)
            return h.node.counters["scene_updates"] >= 1 and h.node.intrinsics is not None
        assert h.spin_until(sent, 10)
        assert h.node.counters["scene_bad"] == 0 and h.node.counters["scene_cloud_incompatible_publishers"] == 0
    finally:
        h.close()


def test_node_scene_cloud_qos_map_receives_a_latched_map(ros_context, sequence):
    """scene_cloud_qos "map": a reliable, transient-local publisher that published its map
    before the node started is received (once, no re-publishing)."""
    _, cam, _, _ = sequence
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    mapper = rclpy.create_node("scene_test_mapper", context=ros_context)
    try:
        map_pub = mapper.create_publisher(PointCloud2, "/scene/points", latched)
        map_pub.publish(array_to_pointcloud2(_floor_cloud(2000)))
        h = Harness(ros_context, cam, scene_cloud_qos="map")
        try:
            assert h.spin_until(lambda: h.node.counters["scene_updates"] >= 1, 10), "latched map not received"
            assert h.node.counters["scene_updates"] == 1 and h.node.scene.cloud_world is not None
            # a best-effort publisher cannot match "map": counted and warned, not silent
            h.peer.create_publisher(PointCloud2, "/scene/points",
                                    QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
            assert h.spin_until(lambda: h.node.counters["scene_cloud_incompatible_publishers"] >= 1, 10)
        finally:
            h.close()
    finally:
        mapper.destroy_node()


def test_node_mesh_scene_from_parameter(ros_context, sequence, tmp_path):
    """scene_primitives_json with a mesh (a floor slab written as a 12-triangle OBJ): the node
    loads it, its samples are the contact map, the feet find it and the scale is estimated
    from it as from the floor plane."""
    rec, cam, frames, stamps = sequence
    path = write_mesh(tmp_path / "slab.obj", CUBE_V, CUBE_F)
    spec = [{"name": "slab", "type": "mesh", "file": path, "pos": [float(rec["q"][0, 0]), float(rec["q"][0, 1]), -0.05],
             "scale": [1.5, 1.5, 0.05]}]
    h = Harness(ros_context, cam, scene_primitives_json=json.dumps(spec), scene_cloud_topic="")
    try:
        prim = h.node.scene.primitives[0]
        assert prim.type == "mesh" and prim.mesh.closed and prim.scale == (1.5, 1.5, 0.05)
        top = h.node.scene.points_world_m[h.node.scene.normals_world[:, 2] > 0.99]
        assert top.shape[0] > 1000 and np.allclose(top[:, 2], 0.0, atol=1e-6)
        assert h.spin_until(lambda: h.matched(h.kp_pub), 10)
        for k, fr in enumerate(frames):
            h.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamps[k]), "camera_optical"))
            h.kp_pub.publish(keypoint_frame_to_msg(fr))
            h.spin_until(lambda: h.node.counters["processed"] + h.node.counters["dropped"] > k, 3.0)
        assert h.spin_until(lambda: len(h.got["corr"]) >= 15, 20)
        assert h.node.counters["errors"] == 0 and h.node.counters["localized_windows"] >= 1
        _, scale = msg_to_correction(h.got["corr"][-1])
        assert scale * 1.70 == pytest.approx(1.60, abs=0.04)
        assert msg_to_summary(h.got["summary"][-1])["feet"]["contact"]
    finally:
        h.close()


def _fake_tf2_ros(monkeypatch, lookup):
    """A stand-in tf2_ros module (tf2_ros is not a wheel): Buffer.lookup_transform calls
    ``lookup(target, source, time)``; returns the list of lookups made and the exception type."""
    calls = []

    class TransformException(Exception):
        pass

    class Buffer:
        def lookup_transform(self, target, source, time, timeout=None):
            calls.append((target, source, time, timeout))
            return lookup(target, source, time, TransformException)

    class TransformListener:
        def __init__(self, buffer, node):
            self.buffer, self.node = buffer, node

    monkeypatch.setitem(sys.modules, "tf2_ros", types.SimpleNamespace(
        Buffer=Buffer, TransformListener=TransformListener, TransformException=TransformException))
    return calls


def _cloud_msg(z, stamp_ns, frame_id):
    a = _floor_cloud(2000)
    a["z"] = z
    return array_to_pointcloud2(a, Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id))


def _scene_z(h):
    return float(np.median(h.node.scene.cloud_world[:, 2]))


def test_node_scene_cloud_pose_from_tf2_parameter_or_identity(ros_context, sequence, monkeypatch):
    """T_world_cloud unset and tf2_ros importable: each cloud's pose is looked up
    world_frame <- header.frame_id at its stamp with tf_timeout_s; a failed lookup skips the
    cloud (scene_tf_unavailable, previous scene kept). T_world_cloud set wins (no lookup).
    Without tf2_ros and without the parameter the cloud is taken to be in the world frame."""
    _, cam, _, _ = sequence
    fail = []

    def lookup(target, source, time, exc):
        if fail:
            raise exc(f"{source} does not exist")
        t = TransformStamped()
        t.header.frame_id, t.child_frame_id = target, source
        t.transform.translation.z = 1.0  # the depth frame is 1 m below the world origin
        t.transform.rotation.w = 1.0
        return t
    calls = _fake_tf2_ros(monkeypatch, lookup)
    h = Harness(ros_context, cam, scene_update_period_s=0.01, tf_timeout_s=0.25)
    try:
        # the listener runs on the node's private TF node, spun by its own executor thread
        assert h.node._tf_buffer is not None and h.node._tf_listener.node is h.node._tf_node
        assert h.node._tf_node.get_name() == "scene_contact_node_tf_listener" and h.node._tf_thread.is_alive()
        assert h.node._tf_node.context is h.node.context
        assert h.spin_until(lambda: h.matched(h.cloud_pub), 10)
        h.cloud_pub.publish(_cloud_msg(-1.0, T0, "depth_optical"))
        assert h.spin_until(lambda: h.node.counters["scene_updates"] >= 1, 10)
        assert _scene_z(h) == pytest.approx(0.0, abs=1e-6)
        target, source, time, timeout = calls[0]
        assert (target, source) == ("mocap_world", "depth_optical")
        assert time.nanoseconds == T0 and timeout.nanoseconds == 250_000_000
        fail.append(True)
        scene = h.node.scene
        h.cloud_pub.publish(_cloud_msg(-2.0, T0 + 10**9, "depth_optical"))
        assert h.spin_until(lambda: h.node.counters["scene_tf_unavailable"] >= 1, 10)
        assert h.node.scene is scene and h.node.counters["scene_updates"] == 1 and h.node.counters["errors"] == 0
        assert "depth_optical" in h.node.last_error
        thread = h.node._tf_thread
    finally:
        h.close()
    # destroying the node stops the listener's executor thread and destroys its private node
    assert not thread.is_alive() and h.node._tf_node is None and h.node._tf_listener is None
    calls.clear()
    T = np.eye(4)
    T[2, 3] = 2.0
    h = Harness(ros_context, cam, scene_update_period_s=0.01, T_world_cloud=[float(x) for x in T.ravel()])
    try:
        assert h.node._tf_buffer is None
        assert h.spin_until(lambda: h.matched(h.cloud_pub), 10)
        h.cloud_pub.publish(_cloud_msg(-2.0, T0, "depth_optical"))
        assert h.spin_until(lambda: h.node.counters["scene_updates"] >= 1, 10)
        assert _scene_z(h) == pytest.approx(0.0, abs=1e-6) and calls == []
    finally:
        h.close()
    monkeypatch.setitem(sys.modules, "tf2_ros", None)  # import fails, as on a pip-only install
    h = Harness(ros_context, cam, scene_update_period_s=0.01)
    try:
        assert h.node._tf_buffer is None
        assert h.spin_until(lambda: h.matched(h.cloud_pub), 10)
        h.cloud_pub.publish(_cloud_msg(-1.0, T0, "depth_optical"))
        assert h.spin_until(lambda: h.node.counters["scene_updates"] >= 1, 10)
        assert _scene_z(h) == pytest.approx(-1.0, abs=1e-6) and h.node.counters["scene_tf_unavailable"] == 0
    finally:
        h.close()


def test_node_camera_pose_from_tf_restarts_the_windows_when_the_camera_moves(ros_context, sequence, monkeypatch):
    """camera_pose_source tf: every frame's camera pose is world_frame <- the keypoints'
    frame_id from TF at its stamp (stand-in tf2_ros); a frame without one is skipped and
    counted. A camera moving steadily (8 mm per frame, under the 1 cm tolerance per frame)
    keeps restarting the localisation windows (each is solved with one camera pose), while
    the person's scale and correction are kept; the person seen by the moving camera stays
    where it stands in the world.
    Without tf2_ros the mode is a start-up error."""
    from mocap_nodes.ros_io.physics import camera_transform_msg
    rec, cam, frames, stamps = sequence
    monkeypatch.setitem(sys.modules, "tf2_ros", None)
    with pytest.raises(ParameterError, match="tf2_ros"):
        Harness(ros_context, cam, camera_pose_source="tf")
    step = np.array([0.0, 0.008, 0.0])   # the robot's camera moves along world y from frame 12 on

    def pose(k):
        T = np.array(cam.T_world_cam, float)
        T[:3, 3] += step * max(0, k - 11)
        return T

    def lookup(target, source, time, exc):
        k = int(round((time.nanoseconds - T0) / 33_333_333))
        if k == 8:
            raise exc("extrapolation into the future")
        return camera_transform_msg(time.nanoseconds, target, source, pose(k))
    calls = _fake_tf2_ros(monkeypatch, lookup)
    from bench.monocular import Camera
    from mocap_nodes.core.camera import invert_transform
    # what the moving camera sees of the person standing where it stands
    frames = [MonocularErrorModel.zero().apply(rec, Camera("moving", cam.intrinsics, invert_transform(pose(k))),
                                              seed=0).keypoint_frames(stamps, person_id=PID)[k]
              for k in range(len(stamps))]
    h = Harness(ros_context, cam, camera_pose_source="tf", tf_timeout_s=0.02, scene_cloud_topic="",
                scene_primitives_json=json.dumps([{"name": "floor", "type": "plane", "pos": [0.0, 0.0, 0.0]}]))
    try:
        h.node.intrinsics = cam.intrinsics
        for fr in frames[:12]:
            h.node._process(fr)
        p = h.node._persons[PID]
        localized, scale = h.node.counters["localized_windows"], p.tracker.scale
        assert localized >= 1 and h.node.counters["camera_moved"] == 0
        for fr in frames[12:]:
            h.node._process(fr)
        assert [(c[0], c[1], c[2].nanoseconds) for c in calls] == [("mocap_world", fr.frame_id, fr.stamp_ns)
                                                                  for fr in frames]
        assert h.node.counters["camera_tf_unavailable"] == 1 and h.node.counters["processed"] == len(frames) - 1
        assert h.node.counters["camera_moved"] >= 4                 # every ~2 frames while it moves
        assert h.node.counters["localized_windows"] == localized    # no window spans a move
        assert p.tracker.scale == scale                             # the person's scale is kept
        # the person stays where it stands in the world while the camera moved 9.6 cm
        assert np.linalg.norm(p.last.q[:2] - rec["q"][-1, :2]) < 0.03
        assert h.node.counters["errors"] == 0
    finally:
        h.close()


@pytest.mark.parametrize("scene, said, status", [
    ("[]", "the scene is empty", "the scene is empty"),
    # half extents in cm: the person is deep inside the box on every frame
    (json.dumps([{"name": "seat", "type": "box", "pos": [0.5, 0.0, 0.2], "size": [16.0, 23.0, 21.0]}]),
     "metres expected", "of the body inside the scene"),
    # the floor given 1000 m away (a position in mm): the body is far from every surface
    (json.dumps([{"name": "floor", "type": "plane", "pos": [0.0, 0.0, -1000.0]}]),
     "metres expected", "from every scene surface"),
])
def test_node_warns_a_scene_that_is_most_likely_wrong(ros_context, sequence, capfd, scene, said, status):
    """An empty scene, one in cm or mm: warned at start-up and /diagnostics WARN once frames
    show it (the contacts were silently empty, or everywhere, at level OK)."""
    rec, cam, frames, stamps = sequence
    h = Harness(ros_context, cam, scene_cloud_topic="", scene_primitives_json=scene, queue_size=64)
    try:
        assert said in capfd.readouterr().err
        h.camera_ready(cam, stamps[0], timeout=5)
        for fr in frames[:4]:
            h.node._on_keypoints(keypoint_frame_to_msg(fr))
        assert h.spin_until(lambda: h.node.counters["processed"] >= 3, 30)
        st = h.node.diagnostics_status()
        assert st.level == DiagnosticStatus.WARN and status in st.message, st.message
    finally:
        h.close()
    h = Harness(ros_context, cam, scene_cloud_topic="", scene_primitives_json=FLOOR_JSON)   # the right one
    try:
        err = capfd.readouterr().err
        assert "metres expected" not in err and "scene is empty" not in err and "no plane" not in err
    finally:
        h.close()


def test_a_camera_info_change_mid_stream_is_counted_and_warned(ros_context, sequence, capfd):
    """(base.MocapNode, every node) another focal length / size mid-stream is used from then
    on, and said: it moved the published root by 75 cm at level OK without a word."""
    from dataclasses import replace
    _, cam, _, _ = sequence
    h = Harness(ros_context, cam, scene_cloud_topic="", scene_primitives_json=FLOOR_JSON)
    try:
        info = camera_info_from_intrinsics(cam.intrinsics, T0, "camera_optical")
        h.node.on_camera_info(info)
        h.node.on_camera_info(info)                                       # the same again: nothing
        assert h.node.counters["camera_info_changes"] == 0
        zoomed = replace(cam.intrinsics, fx=2 * cam.intrinsics.fx, fy=2 * cam.intrinsics.fy)
        h.node.on_camera_info(camera_info_from_intrinsics(zoomed, T0, "camera_optical"))
        assert h.node.counters["camera_info_changes"] == 1 and h.node.intrinsics.fx == zoomed.fx
        assert "camera_info changed" in capfd.readouterr().err
    finally:
        h.close()
