"""physics_node over real rclpy/DDS: keypoints + camera_info in, joint states / wrenches /
CoM out with the input stamps; YAML == declared parameters; bad input counted, not fatal."""
from __future__ import annotations

import contextlib
import copy

import numpy as np
import rclpy
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PointStamped, PoseStamped, TwistStamped, WrenchStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, JointState, PointCloud2
from std_msgs.msg import String

from bench.monocular import CameraRig, MonocularErrorModel, kinematic_record
from mocap_nodes.core.body_model import build_body
from mocap_nodes.core.errors import ParameterError
from mocap_nodes.nodes.physics_node import NODE_NAME, PARAMETERS, PhysicsNode
from mocap_nodes.ros_io.camera_info import camera_info_from_intrinsics
from mocap_nodes.ros_io.stamps import stamp_to_ns
from mocap_nodes.ros_io.keypoints import keypoint_frame_to_msg
from node_harness import REPO, NodeHarness, assert_config_yaml_matches
from synthetic import swaying_q

PID = "abcde"
T0 = 1_800_000_000_000_000_000


def test_yaml_equals_declared_parameters():
    # keys, values and types = the table; the file is exactly what render_yaml makes of it
    assert_config_yaml_matches("physics.yaml", NODE_NAME, PARAMETERS, rendered=True)
    text = (REPO / "config" / "physics.yaml").read_text()
    assert all("#" in ln for ln in text.splitlines() if ln.startswith("    "))


@pytest.fixture(scope="module")
def scene():
    body = build_body(1.70, 70.0, PID)
    rec = kinematic_record(swaying_q(body, 45, 0.02, 3.0), 30.0, body, person_id=PID)  # small in-limit motion
    cam = CameraRig.for_record(rec)["frontal"]
    obs = MonocularErrorModel.zero().apply(rec, cam, seed=0)
    stamps = T0 + np.arange(45) * 33_333_333
    frames = obs.keypoint_frames(stamps, person_id=PID)
    return body, cam, frames, stamps


class Harness(NodeHarness):
    def __init__(self, ctx, cam, **params):
        base = {"ground_mode": "transform", "T_world_cam": [float(x) for x in cam.T_world_cam.ravel()],
                "contact_wait_s": 0.0}
        base.update(params)
        super().__init__(ctx, PhysicsNode, "physics_test_peer", base, spin_period=0.02, default_timeout=20.0)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.kp_pub = self.peer.create_publisher(PointCloud2, "/mocap/keypoints", qos)
        self.ci_pub = self.peer.create_publisher(CameraInfo, "/camera/camera_info", qos)
        self.got = {k: [] for k in ("js", "js_kin", "lw", "rw", "com", "urdf", "root", "root_kin", "twist",
                                    "twist_kin", "status")}
        ns = f"/humans/bodies/{PID}"
        for key, typ, topic in (("js", JointState, "joint_states"), ("js_kin", JointState, "joint_states_kinematic"),
                                ("lw", WrenchStamped, "left_foot_wrench"), ("rw", WrenchStamped, "right_foot_wrench"),
                                ("com", PointStamped, "com"), ("root", PoseStamped, "root_pose"),
                                ("root_kin", PoseStamped, "root_pose_kinematic"), ("twist", TwistStamped, "root_twist"),
                                ("twist_kin", TwistStamped, "root_twist_kinematic"),
                                ("status", DiagnosticArray, "physics_status")):
            self.peer.create_subscription(typ, f"{ns}/{topic}", self.got[key].append, qos)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.peer.create_subscription(String, f"{ns}/urdf", self.got["urdf"].append, latched)

    def wait_matched(self):
        return self.spin_until(lambda: self.matched(self.kp_pub, self.ci_pub), 10.0)

    def feed(self, cam, frames, stamps):
        """Publish each frame's camera_info and keypoints, waiting until the node took it."""
        taken = self.node.counters["processed"] + self.node.counters["dropped"]
        for k, fr in enumerate(frames):
            self.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamps[k]), "camera_optical"))
            self.kp_pub.publish(keypoint_frame_to_msg(fr))
            self.spin_until(lambda: self.node.counters["processed"] + self.node.counters["dropped"] > taken + k, 2.0)


def test_outputs_carry_input_stamps(ros_context, scene):
    body, cam, frames, stamps = scene
    h = Harness(ros_context, cam)
    try:
        assert h.wait_matched()
        h.feed(cam, frames, stamps)
        # no contact node here: for contact_warmup_s (0.5 s = 16 frames) the fit is passed
        # through (joint_states, no forces), then the geometric rule carries the physics
        assert h.spin_until(lambda: len(h.got["js"]) >= 40 and len(h.got["lw"]) >= 25 and h.got["urdf"], 20.0)
        sent = {int(s) for s in stamps}
        assert h.spin_until(lambda: len(h.got["status"]) >= 40 and len(h.got["twist_kin"]) >= 40, 5.0)
        for key in ("js", "js_kin", "lw", "rw", "com", "root", "root_kin", "twist", "twist_kin", "status"):
            got = [stamp_to_ns(m.header.stamp) for m in h.got[key]]
            assert got and set(got) <= sent, key
            assert got == sorted(got), key
        # the Stage I root next to the physics root (swaying in place), velocities in body_<id>
        p_phys, p_kin = h.got["root"][-1].pose.position, h.got["root_kin"][-1].pose.position
        assert np.hypot(p_phys.x - p_kin.x, p_phys.y - p_kin.y) < 0.1 and abs(p_phys.z - p_kin.z) < 0.1
        for key in ("twist", "twist_kin"):
            tw = h.got[key][-1]
            assert tw.header.frame_id == f"body_{PID}", key
            lin = np.array([tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z])
            assert np.all(np.isfinite(lin)) and np.linalg.norm(lin) < 0.5, (key, lin)
        # per-frame status: passthrough while waiting for contacts (WARN), then physics (OK)
        first, last = h.got["status"][0].status[0], h.got["status"][-1].status[0]
        v_first, v_last = ({kv.key: kv.value for kv in st.values} for st in (first, last))
        assert first.level == DiagnosticStatus.WARN and v_first["fallback"] == "passthrough", (first.level, v_first)
        # no contact node at all: the geometric rule, which the status says (WARN)
        assert last.level == DiagnosticStatus.WARN and last.hardware_id == PID
        assert last.message == "ok; no contact estimate: geometric contact rule", last.message
        assert v_last["fallback"] == "none" and v_last["balanced"] == "true" and v_last["solver_status"] == "ok"
        assert v_last["contacts_source"] == "geometric" and int(v_last["substeps"]) >= 1
        assert v_last["contacts_interrupted"] == "false"  # no contact node at all: the rule is the source
        js = h.got["js"][-1]
        assert len(js.name) == 35 and js.name[0].endswith(f"_{PID}") and len(js.effort) == 35
        # standing still: the feet carry about the body weight, CoM above the feet
        fz = np.array([m.wrench.force.z for m in h.got["lw"][-10:]]) + np.array([m.wrench.force.z for m in h.got["rw"][-10:]])
        assert np.all(np.isfinite(fz)) and abs(np.mean(fz) - 70 * 9.81) < 0.25 * 70 * 9.81, fz
        assert h.got["lw"][-1].header.frame_id == f"l_foot_{PID}"
        com = h.got["com"][-1].point
        assert 0.7 < com.z < 1.2
        assert "<robot" in h.got["urdf"][0].data
        assert h.node.counters["errors"] == 0
        _, _, diag = h.node.diagnostics_values()
        assert diag[f"{PID}_last_frame"] == "physics: ok"          # what the last frame was
        assert h.node.counters["geometric_contact_frames"] > 0
        assert 0.0 <= float(diag[f"{PID}_fit_reprojection_px"]) < 5.0  # the fit matches the (exact) image
        assert 0.8 < float(diag[f"{PID}_fit_input_scale"]) < 1.25
        assert diag[f"{PID}_balanced"] == "True"                    # standing: CoM over the feet
        assert abs(float(diag[f"{PID}_lean_prior_deg"])) < 20.0     # the lean prior's estimate
        assert diag["pipeline_contact_warmup_frames"] >= 10         # ~0.5 s waiting (no contact node)
        assert diag["ground_mode"] == "transform" and diag["ground_source"] == "parameters"
        assert float(diag["camera_height_m"]) == pytest.approx(cam.T_world_cam[2, 3], abs=1e-3)
    finally:
        h.close()


def test_bad_input_is_counted_not_fatal(ros_context, scene):
    body, cam, frames, stamps = scene
    h = Harness(ros_context, cam)
    try:
        assert h.wait_matched()
        bad = PointCloud2()
        bad.width, bad.height, bad.point_step, bad.row_step = 3, 1, 4, 12
        bad.data = b"\x00" * 5
        h.kp_pub.publish(bad)
        # clouds the decoder used to trip over with a plain ValueError (which ended the node):
        # a float 'person' field holding NaN, and a point_step beyond a C int
        from mocap_nodes.ros_io.pointcloud import array_to_pointcloud2, pointcloud2_to_array
        arr = pointcloud2_to_array(keypoint_frame_to_msg(frames[0]))
        floaty = np.zeros(arr.shape, [(n, "<f4") for n in arr.dtype.names])
        for n in arr.dtype.names:
            floaty[n] = arr[n]
        floaty["person"] = np.nan
        h.kp_pub.publish(array_to_pointcloud2(floaty))
        huge = keypoint_frame_to_msg(frames[0])
        huge.point_step = 2 ** 31
        h.kp_pub.publish(huge)
        h.kp_pub.publish(keypoint_frame_to_msg(frames[0]))  # before any camera_info
        assert h.spin_until(lambda: h.node.counters["bad_input"] >= 3 and h.node.counters["no_camera_info"] >= 1)
        # NaN keypoints, then good frames with a stamp going backwards: no exception escapes
        h.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamps[0]), "camera_optical"))
        h.spin_until(lambda: h.node.intrinsics is not None, 5.0)
        nan_frame = copy.deepcopy(frames[1])  # the module's frames stay as they are for the other tests
        nan_frame.persons[0].uv_px[:] = np.nan
        for fr in (nan_frame, frames[5], frames[6], frames[2], frames[7]):
            h.kp_pub.publish(keypoint_frame_to_msg(fr))
            h.spin_until(lambda: False, 0.15)
        assert h.spin_until(lambda: h.node.counters["processed"] >= 4, 10.0)
        assert h.node.counters["errors"] == 0
        assert h.node.pipeline.counters["stamp_out_of_order"] >= 1   # frames[2] after 5, 6: skipped
        # an empty frame (nobody in view: a cloud of zero points) is a frame, not an error;
        # the person's next frame is processed and published as usual
        from mocap_nodes.core.types import KeypointFrame
        processed, js_before = h.node.counters["processed"], len(h.got["js"])
        h.kp_pub.publish(keypoint_frame_to_msg(KeypointFrame(int(stamps[8]), "camera_optical", [])))
        assert h.spin_until(lambda: h.node.counters["processed"] == processed + 1, 5.0)
        h.kp_pub.publish(keypoint_frame_to_msg(frames[9]))
        assert h.spin_until(lambda: len(h.got["js"]) > js_before, 5.0)
        assert stamp_to_ns(h.got["js"][-1].header.stamp) == int(stamps[9])
        assert h.node.counters["errors"] == 0 and h.node.counters["bad_input"] == 3
    finally:
        h.close()


def test_bad_parameters_are_clear_errors(ros_context, scene):
    _, cam, _, _ = scene
    for params in ({"T_world_cam": [1.0, 2.0]}, {"physics.qp_solver": "nope"}, {"queue_size": 0},
                   {"ground_mode": "sideways"}, {"bodies_prefix": "/bad prefix!"}, {"max_persons": 0},
                   {"max_persons": 65}, {"forget_after_s": 0.0}):
        with pytest.raises(ParameterError):
            Harness(ros_context, cam, **params)
    with pytest.raises(ParameterError, match="'tf'"):  # the message lists every accepted value
        Harness(ros_context, cam, ground_mode="heightpitch")


def test_a_set_T_world_cam_is_used_with_the_default_ground_mode(ros_context, scene):
    """The camera-pose parameters mean the same in every node: a set T_world_cam with
    ground_mode left at height_pitch is the transform (the other nodes read it so), not the
    default 1.3 m camera; [0.0] keeps height / pitch."""
    _, cam, _, _ = scene
    T = np.eye(4)
    T[:3, :3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]  # optical axis along world x
    T[2, 3] = 2.5
    h = Harness(ros_context, cam, ground_mode="height_pitch", T_world_cam=[float(x) for x in T.ravel()])
    try:
        assert h.node.pipeline.config.ground_mode == "transform"
        assert np.allclose(h.node.pipeline.T_world_cam, T)
        assert h.node.pipeline.ground_status()["camera_height_m"] == pytest.approx(2.5)
    finally:
        h.close()
    h = Harness(ros_context, cam, ground_mode="height_pitch", T_world_cam=[0.0], camera_height_m=1.7)
    try:
        assert h.node.pipeline.config.ground_mode == "height_pitch"
        assert h.node.pipeline.ground_status()["camera_height_m"] == pytest.approx(1.7)
        assert h.node.diagnostics_values()[2]["ground_source"] == "parameters"
    finally:
        h.close()
    # no camera pose given: the launch path passes the package config (which lists the
    # defaults), and /diagnostics still says they are a guess
    from mocap_nodes.bringup import make_node
    from mocap_nodes.launch_config import node_specs, parse_launch_args
    spec = next(sp for sp in node_specs(parse_launch_args({"nodes": "physics_node"})) if sp.name == "physics_node")
    node = make_node(spec, ros_context)
    try:
        assert node.camera_pose_assumed()
        assert node.diagnostics_values()[2]["ground_source"].startswith("defaults (assumed")
    finally:
        node.destroy_node()
    node = PhysicsNode(context=ros_context, parameter_overrides=[rclpy.parameter.Parameter("camera_height_m",
                                                                                           value=1.1)])
    try:
        assert not node.camera_pose_assumed()
        assert node.diagnostics_values()[2]["ground_source"] == "parameters"
    finally:
        node.destroy_node()


def test_a_frame_just_before_the_first_camera_info_waits_for_it(ros_context, scene):
    # two topics without an order: the first keypoint frame of a replay often comes first;
    # it is held for the first camera_info (at most FIRST_CAMERA_INFO_WAIT_S), not skipped
    _, cam, frames, stamps = scene
    h = Harness(ros_context, cam)
    try:
        assert h.wait_matched()
        h.kp_pub.publish(keypoint_frame_to_msg(frames[0]))
        h.spin_until(lambda: False, 0.15)
        assert h.node.counters["processed"] == 0
        h.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamps[0]), "camera_optical"))
        assert h.spin_until(lambda: h.node.counters["processed"] == 1, 5.0)
        assert h.node.counters["no_camera_info"] == 0
    finally:
        h.close()


def test_bodies_prefix_with_a_trailing_slash_is_the_same_prefix(ros_context, scene):
    # "/humans/bodies/" names the same topics as "/humans/bodies" (as in the other nodes)
    _, cam, frames, stamps = scene
    h = Harness(ros_context, cam, bodies_prefix="/humans/bodies/")
    try:
        assert h.wait_matched()
        h.feed(cam, frames[:10], stamps[:10])
        assert h.spin_until(lambda: len(h.got["js"]) >= 5 and h.got["urdf"], 10.0)
    finally:
        h.close()


def test_parameters_are_read_only_after_start_up(ros_context, scene):
    # the node reads them when it configures: a later set is refused with a reason, not ignored
    from rclpy.parameter import Parameter
    _, cam, _, _ = scene
    h = Harness(ros_context, cam, **{"physics.kp_joint": 800.0})
    try:
        assert h.node.p("physics.kp_joint") == 800.0 and h.node.pipeline.config.physics.kp_joint == 800.0
        (res,) = h.node.set_parameters([Parameter("physics.kp_joint", value=100.0)])
        assert not res.successful and "read-only" in res.reason
        assert h.node.p("physics.kp_joint") == 800.0
    finally:
        h.close()


def test_integer_for_a_float_parameter_is_taken_other_types_are_clear_errors(ros_context, scene):
    _, cam, _, _ = scene
    h = Harness(ros_context, cam, subject_height_m=2, camera_pitch_rad=0, **{"fit.scale_bounds": [1, 2]})
    try:
        assert h.node.p("subject_height_m") == 2.0 and isinstance(h.node.p("subject_height_m"), float)
        assert h.node.pipeline.config.fit.scale_bounds == (1.0, 2.0)
    finally:
        h.close()
    for params, text in (({"queue_size": 2.5}, "queue_size: expected an integer"),
                         ({"subject_height_m": "tall"}, "subject_height_m: expected a number"),
                         ({"publish_tf": 1}, "publish_tf: expected a boolean")):
        with pytest.raises(ParameterError, match=text):
            Harness(ros_context, cam, **params)


def test_a_refused_camera_info_drops_the_previous_intrinsics(ros_context, scene):
    _, cam, _, _ = scene
    h = Harness(ros_context, cam)
    try:
        good = camera_info_from_intrinsics(cam.intrinsics, T0, "camera_optical")
        h.node.on_camera_info(good)
        assert h.node.intrinsics is not None
        bad = camera_info_from_intrinsics(cam.intrinsics, T0, "camera_optical")
        bad.k[0] = 0.0
        h.node.on_camera_info(bad)
        assert h.node.intrinsics is None and h.node.counters["bad_camera_info"] == 1
        assert h.node.diagnostics_values()[1] == "no camera_info on /camera/camera_info"
    finally:
        h.close()


def test_every_stage_field_is_a_parameter_optional_as_minus_one(ros_context, scene):
    # None-default and tuple fields too: -1.0 stands for None, lists for tuples
    import dataclasses
    from mocap_nodes.core.kinematic_fit import FitParams
    from mocap_nodes.core.physics import PhysicsParams
    for prefix, cls in (("fit", FitParams), ("physics", PhysicsParams)):
        assert {f"{prefix}.{f.name}" for f in dataclasses.fields(cls)} <= set(PARAMETERS)
    _, cam, _, _ = scene
    h = Harness(ros_context, cam)
    try:
        cfg = h.node.pipeline.config
        assert cfg.physics.step_s is None and cfg.physics.contact_half_width_m is None
        assert cfg.fit.input_scale is None and cfg.fit.scale_bounds == (0.5, 2.0)
        assert cfg.physics.target_velocity_cutoff_hz == 3.0
    finally:
        h.close()
    h = Harness(ros_context, cam, **{"physics.step_s": 0.008, "physics.contact_half_width_m": 0.0,
                                     "physics.target_velocity_cutoff_hz": -1.0, "fit.scale_bounds": [0.7, 1.4],
                                     "fit.input_scale": 1.1})
    try:
        cfg = h.node.pipeline.config
        assert cfg.physics.step_s == 0.008 and cfg.physics.contact_half_width_m == 0.0
        assert cfg.physics.target_velocity_cutoff_hz is None
        assert cfg.fit.scale_bounds == (0.7, 1.4) and cfg.fit.input_scale == 1.1
    finally:
        h.close()
    for params in ({"physics.step_s": -0.5}, {"fit.scale_bounds": [2.0, 1.0]}):
        with pytest.raises(ParameterError):
            Harness(ros_context, cam, **params)


def _seat_cloud(body, stamp_ns: int):
    """A scene_body_contacts cloud: 4 pelvis underside points touching a seat (+ a foot point,
    which the physics node must ignore: the soles are its own)."""
    import pinocchio as pin
    from mocap_nodes.ros_io.pointcloud import array_to_pointcloud2
    from mocap_nodes.ros_io.scene import BODY_CONTACT_DTYPE, LINK_NAMES
    from std_msgs.msg import Header
    from mocap_nodes.ros_io.stamps import ns_to_stamp
    model, _ = body.pinocchio
    data = model.createData()
    pin.framesForwardKinematics(model, data, body.neutral_q())
    oMf = data.oMf[model.getFrameId(body.name("body"))]
    pts = [oMf.act(np.array([dx, dy, -0.05])) for dx in (-0.08, 0.08) for dy in (-0.08, 0.08)]
    a = np.zeros(5, BODY_CONTACT_DTYPE)
    for i, p in enumerate(pts):
        a[i]["x"], a[i]["y"], a[i]["z"] = p
        a[i]["link"] = LINK_NAMES.index("body")
    a[4]["link"] = LINK_NAMES.index("l_foot")
    a["nz"] = -1.0
    a["probability"] = 0.9
    a["contact"] = 1
    return array_to_pointcloud2(a, Header(stamp=ns_to_stamp(stamp_ns), frame_id="mocap_world"))


def test_scene_contacts_carry_part_of_the_weight(ros_context, scene):
    body, cam, frames, stamps = scene
    h = Harness(ros_context, cam)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    ns = f"/humans/bodies/{PID}"
    seat_pub = h.peer.create_publisher(PointCloud2, f"{ns}/scene_body_contacts", qos)
    got = []
    h.peer.create_subscription(PointCloud2, f"{ns}/scene_contact_forces", got.append, qos)
    try:
        assert h.wait_matched()
        from mocap_nodes.ros_io.pointcloud import pointcloud2_to_array
        for k, fr in enumerate(frames[:30]):
            h.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamps[k]), "camera_optical"))
            if k == 0:  # the person's subscriptions exist after its first frame
                h.kp_pub.publish(keypoint_frame_to_msg(fr))
                assert h.spin_until(lambda: h.node.counters["processed"] >= 1, 5.0)
                assert h.spin_until(lambda: seat_pub.get_subscription_count() > 0, 5.0)
                bad = PointCloud2()
                bad.width, bad.height, bad.point_step, bad.row_step, bad.data = 2, 1, 4, 8, b"\x00"
                seat_pub.publish(bad)
                continue
            seat_pub.publish(_seat_cloud(body, int(stamps[k])))
            h.spin_until(lambda: h.node.counters["scene_received"] >= k, 1.0)
            h.kp_pub.publish(keypoint_frame_to_msg(fr))
            h.spin_until(lambda: h.node.counters["processed"] + h.node.counters["dropped"] > k, 2.0)
        assert h.spin_until(lambda: any(len(pointcloud2_to_array(m)) for m in got), 10.0)
        arr = [pointcloud2_to_array(m) for m in got if len(pointcloud2_to_array(m))][-1]
        assert len(arr) == 4  # the foot point is not a scene contact
        assert set(arr["link"]) == {__import__("mocap_nodes.ros_io.scene", fromlist=["LINK_NAMES"]).LINK_NAMES.index("body")}
        assert np.all(np.isfinite(arr["fz"])) and np.all(arr["fz"] >= -1e-3) and arr["fz"].sum() > 1.0
        assert h.node.counters["scene_used"] >= 10 and h.node.counters["scene_bad"] >= 1
        assert h.node.pipeline.counters["scene_contact_frames"] >= 10
        assert h.node.counters["errors"] == 0
    finally:
        h.close()


def test_stable_scene_scale_rebuilds_the_body(ros_context, scene):
    from mocap_nodes.ros_io.scene import correction_msg
    body, cam, frames, stamps = scene
    h = Harness(ros_context, cam, scene_scale_frames=10)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    ns = f"/humans/bodies/{PID}"
    corr_pub = h.peer.create_publisher(JointState, f"{ns}/scene_correction", qos)
    try:
        assert h.wait_matched()
        for k, fr in enumerate(frames[:30]):
            h.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamps[k]), "camera_optical"))
            if k >= 1:
                if k == 1:
                    assert h.spin_until(lambda: corr_pub.get_subscription_count() > 0, 5.0)
                corr_pub.publish(correction_msg(int(stamps[k]), "mocap_world", np.zeros(3), 1.10))
                h.spin_until(lambda: h.node.counters["scene_received"] >= k, 1.0)
            h.kp_pub.publish(keypoint_frame_to_msg(fr))
            h.spin_until(lambda: h.node.counters["processed"] + h.node.counters["dropped"] > k, 2.0)
        assert h.spin_until(lambda: h.node.pipeline.counters["subject_changes"] == 1, 5.0)
        assert h.node.pipeline.body_for(PID).params.height_m == pytest.approx(1.87)
        assert h.spin_until(lambda: len(h.got["urdf"]) >= 2, 5.0)  # re-published for the new body
        assert h.node.counters["errors"] == 0
    finally:
        h.close()


def _long_legged_frames(cam, n):
    """(keypoint frames, stamps) of ``n`` frames of a swaying person with long legs, whose
    bone-length calibration rebuilds the body."""
    truth = build_body(1.70, 70.0, PID, {"thigh": 1.08, "shank": 1.08, "trunk": 0.94})
    stamps = T0 + np.arange(n) * 33_333_333
    rec = kinematic_record(swaying_q(truth, n), 30.0, truth, person_id=PID)
    return MonocularErrorModel.zero().apply(rec, cam, seed=0).keypoint_frames(stamps, person_id=PID), stamps


@contextlib.contextmanager
def _stand_in_rsp(h, ctx, name, description, on_set=None):
    """A node ``name`` with a ``robot_description`` parameter (its real parameter service),
    spun by the harness: what the physics node sees of a robot_state_publisher."""
    rsp = rclpy.create_node(name, context=ctx)
    rsp.declare_parameter("robot_description", description)
    if on_set is not None:
        rsp.add_on_set_parameters_callback(on_set)
    h.ex.add_node(rsp)
    try:
        yield rsp
    finally:
        h.ex.remove_node(rsp)
        rsp.destroy_node()


def test_bone_calibration_rebuilds_the_body_and_republishes_the_urdf(ros_context, scene):
    # a person with long legs: after fit.bone_calibration_frames the body is rebuilt with the
    # calibrated proportions (same stature), the URDF is re-published, the outputs go on
    _, cam, _, _ = scene
    frames, stamps = _long_legged_frames(cam, 30)
    h = Harness(ros_context, cam, **{"fit.calibrate_bone_lengths": True, "fit.bone_calibration_frames": 10,
                                     "robot_state_publisher_node": "robot_state_publisher_{id}"})
    # a stand-in robot_state_publisher of this person; the launch file starts the real one
    # with the same name
    initial = build_body(1.70, 70.0, PID).urdf()
    try:
        with _stand_in_rsp(h, ros_context, f"robot_state_publisher_{PID}", initial) as rsp:
            assert h.wait_matched()
            h.feed(cam, frames, stamps)
            assert h.spin_until(lambda: len(h.got["urdf"]) >= 2 and len(h.got["js"]) >= 25, 5.0)
            assert h.node.pipeline.counters["bone_calibrations"] == 1
            body = h.node.pipeline.body_for(PID)
            assert body.params.proportion["thigh"] > 1.04 and body.params.height_m == pytest.approx(1.70)
            assert h.got["urdf"][-1].data == body.urdf() != h.got["urdf"][0].data == initial
            # robot_state_publisher got the rebuilt body's URDF, once
            assert h.spin_until(lambda: h.node.counters["robot_description_updates"] == 1, 5.0)
            assert rsp.get_parameter("robot_description").value == body.urdf()
            _, _, diag = h.node.diagnostics_values()
            assert diag["pipeline_bone_calibrations"] == 1
            assert h.node.counters["errors"] == 0 and h.node.counters["robot_description_update_failed"] == 0
    finally:
        h.close()


def test_a_refused_robot_description_update_is_counted_and_frames_go_on(ros_context, scene):
    # the robot_state_publisher refuses the new URDF: counted and warned once, that body is
    # not re-sent, the outputs go on
    from rcl_interfaces.msg import SetParametersResult
    from mocap_nodes.nodes.physics_node import RSP_RETRY_S
    _, cam, _, _ = scene
    frames, stamps = _long_legged_frames(cam, 50)
    h = Harness(ros_context, cam, **{"fit.calibrate_bone_lengths": True, "fit.bone_calibration_frames": 10,
                                     "robot_state_publisher_node": "refusing_rsp_{id}"})
    def refuse(params):
        return SetParametersResult(successful=False, reason="read-only here")

    try:
        warned = []  # every warning (other ones, e.g. the geometric contact rule's, come too)
        node_warn = h.node.warn
        h.node.warn = lambda text, key=None: (warned.append(text), node_warn(text, key))
        with _stand_in_rsp(h, ros_context, f"refusing_rsp_{PID}", "<robot name='x'/>", refuse) as rsp:
            assert h.wait_matched()
            h.feed(cam, frames[:25], stamps[:25])
            assert h.spin_until(lambda: h.node.counters["robot_description_update_failed"] == 1, 5.0)
            assert any("read-only here" in w for w in warned), warned
            h.spin_until(lambda: False, RSP_RETRY_S + 0.2)
            h.feed(cam, frames[25:], stamps[25:])  # more frames after the retry interval: no re-send
            assert h.spin_until(lambda: h.node.counters["processed"] >= 45 and len(h.got["js"]) >= 40, 5.0)
            assert h.node.counters["robot_description_update_failed"] == 1
            assert h.node.counters["robot_description_updates"] == 0
            assert rsp.get_parameter("robot_description").value == "<robot name='x'/>"
            assert h.node.counters["errors"] == 0
    finally:
        h.close()


def test_implausible_scene_scale_is_rejected_and_frames_go_on(ros_context, scene):
    # a stable scene scale whose stature the body model rejects (1.6 x 1.70 m = 2.72 m) is
    # counted and warned once per settled run; the person's frames keep being processed
    from collections import deque
    _, cam, frames, _ = scene
    h = Harness(ros_context, cam, scene_scale_frames=10)
    try:
        h.node.intrinsics = cam.intrinsics
        h.node._process(frames[0], {})
        h.node._scales[PID] = deque([1.6] * 10, maxlen=10)
        for fr in frames[1:6]:
            h.node._process(fr, {})
        assert h.node.counters["scene_scale_rejected"] == 1
        assert h.node.pipeline.counters["subject_changes"] == 0
        assert h.node.counters["processed"] == 6 and h.node.counters["errors"] == 0
    finally:
        h.close()


def test_a_person_with_incomplete_landmarks_is_left_out_not_the_frame(ros_context, scene):
    from mocap_nodes.core.types import KeypointFrame
    from mocap_nodes.ros_io.pointcloud import array_to_pointcloud2, pointcloud2_to_array
    body, cam, frames, stamps = scene
    other = KeypointFrame(frames[0].stamp_ns, frames[0].frame_id, [frames[0].persons[0]])
    other.persons[0] = type(other.persons[0])(**{**vars(frames[0].persons[0]), "person_id": "vwxyz"})
    both = KeypointFrame(frames[0].stamp_ns, frames[0].frame_id, list(frames[0].persons) + other.persons)
    msg = keypoint_frame_to_msg(both)
    arr = pointcloud2_to_array(msg)[:-1]                   # vwxyz loses its last landmark
    h = Harness(ros_context, cam)
    try:
        h.node.intrinsics = cam.intrinsics
        h.node._on_keypoints(array_to_pointcloud2(arr, msg.header))
        assert h.node.counters["bad_person"] == 1 and h.node.counters["bad_input"] == 0
        assert h.spin_until(lambda: h.node.counters["processed"] >= 1, 10.0)
        assert set(h.node._io) == {PID}                     # the complete person was processed
    finally:
        h.close()


def test_a_tracked_person_with_unusable_keypoints_gets_a_skipped_status(ros_context, scene):
    """A tracked person whose keypoints in a frame are unusable (a NaN confidence) gets that
    frame's physics_status only: ERROR "skipped: bad keypoints"; /diagnostics is WARN while
    such skips are recent (the counters keep the totals)."""
    import copy
    _, cam, frames, stamps = scene
    h = Harness(ros_context, cam)
    try:
        h.node.intrinsics = cam.intrinsics
        for k in range(3):
            h.node._process(frames[k], {})
        assert h.node.diagnostics_values()[0] == DiagnosticStatus.OK
        bad = copy.deepcopy(frames[3])
        bad.persons[0].confidence[5] = np.nan
        h.node._process(bad, {})
        skipped = lambda: [m for m in h.got["status"] if m.status[0].message.startswith("skipped")]  # noqa: E731
        assert h.spin_until(lambda: len(skipped()) == 1, 5.0)
        st = skipped()[0]
        assert st.status[0].level == DiagnosticStatus.ERROR and "bad keypoints" in st.status[0].message
        assert stamp_to_ns(st.header.stamp) == bad.stamp_ns
        assert {kv.key: kv.value for kv in st.status[0].values}["fallback"] == "skipped"
        level, message, values = h.node.diagnostics_values()
        assert level == DiagnosticStatus.WARN and "1 persons skipped (bad keypoints or id) so far; last: person " in message
        assert values[f"{PID}_last_frame"].startswith("skipped: bad keypoints")
        h.node._counted_at["bad_person"] -= h.node.PROBLEM_RECENT_S + 1.0  # as if long ago
        assert h.node.diagnostics_values()[0] == DiagnosticStatus.OK and h.node.counters["bad_person"] == 1
    finally:
        h.close()


def test_frames_without_an_observed_foot_are_flagged(ros_context, scene):
    """A person whose feet are out of view (guessed at low confidence): the frame's
    physics_status is WARN, "no foot observed", value feet_observed none, and /diagnostics is
    WARN while such frames are recent; frames with the feet in view are OK, feet_observed
    both. The outputs are published all the same."""
    from mocap_nodes.core.contacts import ContactEstimate
    from mocap_nodes.core.landmarks import SOLE_LANDMARKS
    _, cam, frames, _ = scene

    def planted(fr):  # the contact node's estimate: both feet planted
        return {PID: ContactEstimate(fr.stamp_ns, PID, np.full(4, 0.95), np.ones(4, bool), 0.9, True, True)}
    h = Harness(ros_context, cam, contact_warmup_s=0.0)
    try:
        h.node.intrinsics = cam.intrinsics
        h.node._process(frames[0], planted(frames[0]))  # creates the person's publishers: wait until they match
        pubs = h.node._io[PID].pubs
        assert h.spin_until(lambda: all(pubs[k].get_subscription_count() > 0
                                        for k in ("physics_status", "left_foot_wrench")), 5.0)
        for k in range(1, 3):
            h.node._process(frames[k], planted(frames[k]))
        for k in range(3, 6):
            f = copy.deepcopy(frames[k])
            f.persons[0].confidence[list(SOLE_LANDMARKS)] = 0.2
            h.node._process(f, planted(f))
        want = {fr.stamp_ns for fr in frames[1:6]}
        got = lambda key: {stamp_to_ns(m.header.stamp) for m in h.got[key]}  # noqa: E731
        assert h.spin_until(lambda: want <= got("lw") and want <= got("status"), 5.0)
        by_stamp = {stamp_to_ns(m.header.stamp): m.status[0] for m in h.got["status"]}
        for k in range(1, 6):
            st = by_stamp[frames[k].stamp_ns]
            feet = {kv.key: kv.value for kv in st.values}["feet_observed"]
            if k < 3:
                assert feet == "both" and st.level == DiagnosticStatus.OK, (k, st.message)
            else:
                assert feet == "none" and st.level == DiagnosticStatus.WARN and "no foot observed" in st.message
        assert h.node.counters["no_foot_observed"] == 3
        level, message, values = h.node.diagnostics_values()
        assert level == DiagnosticStatus.WARN and "3 person frames without an observed foot" in message
        assert int(values["pipeline_no_foot_observed"]) == 3
    finally:
        h.close()


def test_forgotten_persons_release_their_topics(ros_context, scene):
    # the keypoint node gives every re-detection a new id: persons the pipeline forgot
    # (unseen for forget_after_s) must not keep their publishers, subscriptions and bodies
    import copy
    from mocap_nodes.core.ids import decode_id
    _, cam, frames, stamps = scene
    h = Harness(ros_context, cam)
    try:
        h.node.intrinsics = cam.intrinsics
        h.node._process(frames[0], {})
        n_pubs, n_subs = len(list(h.node.publishers)), len(list(h.node.subscriptions))
        for i in range(12):
            f = copy.deepcopy(frames[0])
            f.persons[0].person_id = decode_id(1000 + i)
            f.stamp_ns = int(stamps[0]) + (i + 1) * 10_000_000_000  # each 10 s after the previous
            h.node._process(f, {})
        for i in range(12, 14):   # forgotten once missing from 3 frames too: the last id goes on
            f = copy.deepcopy(frames[0])
            f.persons[0].person_id = decode_id(1011)
            f.stamp_ns = int(stamps[0]) + (i + 1) * 10_000_000_000
            h.node._process(f, {})
        assert set(h.node._io) == {decode_id(1011)} == set(h.node.pipeline.persons)
        assert len(h.node.pipeline._bodies) == 1
        assert h.node.counters["persons_released"] == 12
        # their publishers go RELEASE_DELAY_S after the STALE status (so that it reaches
        # subscribers in other processes), at the next frame's release step
        import time
        from mocap_nodes.nodes.physics_node import RELEASE_DELAY_S
        assert len(list(h.node.publishers)) > n_pubs
        # ... but their inputs stop at once (a returning person must not share its messages);
        # the subscriptions themselves go on the executor thread (destroy_soon, rclpy's race)
        assert all(io.contact_sub is None for _, io in h.node._closing)
        assert h.spin_until(lambda: len(list(h.node.subscriptions)) == n_subs, 2.0)
        time.sleep(RELEASE_DELAY_S)
        h.node._release_forgotten(f.stamp_ns)
        assert h.spin_until(lambda: len(list(h.node.publishers)) == n_pubs, 2.0)
        assert len(list(h.node.subscriptions)) == n_subs
        assert h.node.diagnostics_values()[2]["tracked_persons"] == decode_id(1011)
        assert h.node.counters["errors"] == 0
        # the first person's last physics_status said its topics end (level STALE)
        stale = lambda: [m for m in h.got["status"] if m.status[0].level == DiagnosticStatus.STALE]  # noqa: E731
        assert h.spin_until(lambda: len(stale()) == 1, 5.0)
        assert "person forgotten" in stale()[0].status[0].message and stale()[0].status[0].hardware_id == PID
    finally:
        h.close()


def test_tf_when_tf2_ros_imports_and_none_without(ros_context, scene, monkeypatch):
    """publish_tf: with tf2_ros importable (full installs; a recording stand-in here, tf2_ros
    is not a wheel) every root_pose also goes out as world_frame -> body_<id> with the same
    stamp and pose, and the camera pose as world_frame -> the keypoints' frame; without
    tf2_ros, or with publish_tf off, the node runs without TF."""
    import sys
    import types
    body, cam, frames, stamps = scene
    sent = []

    class RecordingBroadcaster:
        def __init__(self, node):
            self.node = node

        def sendTransform(self, t):  # noqa: N802 - tf2_ros's name
            sent.append(t)

    monkeypatch.setitem(sys.modules, "tf2_ros", types.SimpleNamespace(TransformBroadcaster=RecordingBroadcaster))
    h = Harness(ros_context, cam)
    poses = []
    h.peer.create_subscription(PoseStamped, f"/humans/bodies/{PID}/root_pose", poses.append,
                               QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
    try:
        assert isinstance(h.node.tf_broadcaster, RecordingBroadcaster) and h.node.tf_broadcaster.node is h.node
        assert h.wait_matched()
        for k, fr in enumerate(frames[:20]):
            h.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamps[k]), "camera_optical"))
            h.kp_pub.publish(keypoint_frame_to_msg(fr))
            h.spin_until(lambda: h.node.counters["processed"] + h.node.counters["dropped"] > k, 2.0)
        assert h.spin_until(lambda: len(poses) >= 15 and len(sent) >= 15, 20.0)
        # "processed" is counted after a frame's transforms went out
        assert h.spin_until(lambda: h.node.counters["processed"] + h.node.counters["dropped"] == 20, 10.0)
        sent = list(sent)
        assert {t.header.frame_id for t in sent} == {"mocap_world"}
        cam_tf = [t for t in sent if t.child_frame_id == frames[0].frame_id]
        body_tf = [t for t in sent if t.child_frame_id == f"body_{PID}"]
        assert len(cam_tf) + len(body_tf) == len(sent)
        # the camera pose goes out for every frame with a person; the body's only with a finite
        # physics state (as root_pose)
        assert {stamp_to_ns(t.header.stamp) for t in body_tf} <= {stamp_to_ns(t.header.stamp) for t in cam_tf}
        assert len(cam_tf) >= 19 and len(body_tf) >= 15
        # the camera pose of the frames (ground_mode transform): T_world_cam
        from transforms3d.quaternions import quat2mat
        c = cam_tf[-1].transform
        R = quat2mat([c.rotation.w, c.rotation.x, c.rotation.y, c.rotation.z])
        assert np.allclose(R, cam.T_world_cam[:3, :3], atol=1e-9)
        assert np.allclose([c.translation.x, c.translation.y, c.translation.z], cam.T_world_cam[:3, 3])
        by_stamp = {stamp_to_ns(t.header.stamp): t for t in body_tf}
        for p in poses:
            t = by_stamp[stamp_to_ns(p.header.stamp)]
            assert (t.transform.translation.x, t.transform.translation.y, t.transform.translation.z) == \
                (p.pose.position.x, p.pose.position.y, p.pose.position.z)
            assert t.transform.rotation.w == p.pose.orientation.w and t.transform.rotation.z == p.pose.orientation.z
    finally:
        h.close()
    h = Harness(ros_context, cam, publish_tf=False)
    try:
        assert h.node.tf_broadcaster is None
    finally:
        h.close()
    monkeypatch.setitem(sys.modules, "tf2_ros", None)  # import fails, as on a pip-only install
    h = Harness(ros_context, cam)
    try:
        assert h.node.tf_broadcaster is None and h.node.counters["errors"] == 0
    finally:
        h.close()


def _contact_msgs(stamps):
    """foot_contacts of a contact node that sees both feet planted, one per frame stamp."""
    from mocap_nodes.core.contacts import ContactEstimate
    from mocap_nodes.ros_io.contacts import contact_estimate_to_msg
    return [contact_estimate_to_msg(ContactEstimate(int(s), PID, np.full(4, 0.95), np.ones(4, bool), 0.9, True, True),
                                    "mocap_world") for s in stamps]


def test_ground_mode_tf_looks_up_the_camera_pose_per_frame(ros_context, scene, monkeypatch):
    """ground_mode tf (a moving camera): every frame's camera pose is world_frame <- the
    keypoints' frame_id from TF at the frame's stamp (a stand-in tf2_ros here: it is not a
    wheel); a frame without a transform is skipped and counted; the node then does not
    broadcast the camera pose itself. Without tf2_ros the mode is a clear start-up error."""
    import sys
    import types
    from mocap_nodes.ros_io.physics import camera_transform_msg
    from mocap_nodes.ros_io.stamps import stamp_to_ns as to_ns
    _, cam, frames, stamps = scene
    monkeypatch.setitem(sys.modules, "tf2_ros", None)
    with pytest.raises(ParameterError, match="tf2_ros"):
        Harness(ros_context, cam, ground_mode="tf")
    calls, sent = [], []

    class TransformException(Exception):
        pass

    class Buffer:
        def lookup_transform(self, target, source, time, timeout=None):
            calls.append((target, source, time.nanoseconds, timeout.nanoseconds))
            if len(calls) == 3:
                raise TransformException("extrapolation into the future")
            return camera_transform_msg(time.nanoseconds, target, source, cam.T_world_cam)

    class TransformListener:
        def __init__(self, buffer, node):
            self.buffer, self.node = buffer, node

    class Broadcaster:
        def __init__(self, node):
            pass

        def sendTransform(self, t):  # noqa: N802 - tf2_ros's name
            sent.append(t)

    monkeypatch.setitem(sys.modules, "tf2_ros", types.SimpleNamespace(
        Buffer=Buffer, TransformListener=TransformListener, TransformException=TransformException,
        TransformBroadcaster=Broadcaster))
    h = Harness(ros_context, cam, ground_mode="tf", T_world_cam=[0.0], tf_timeout_s=0.02)
    try:
        h.node.intrinsics = cam.intrinsics
        for fr in frames[:6]:
            h.node._process(fr, {})
        assert [c[:3] for c in calls] == [("mocap_world", fr.frame_id, fr.stamp_ns) for fr in frames[:6]]
        assert calls[0][3] == 20_000_000
        assert h.node.counters["camera_tf_unavailable"] == 1 and h.node.counters["processed"] == 5
        np.testing.assert_allclose(h.node.pipeline.T_world_cam, cam.T_world_cam, atol=1e-9)
        assert h.node.pipeline.persons[PID].fitter.calibration.frames_used >= 1
        assert all(t.child_frame_id != frames[0].frame_id for t in sent)   # TF owns the camera pose
        assert h.node.diagnostics_values()[2]["ground_mode"] == "tf"
        assert {to_ns(t.header.stamp) for t in sent} <= {fr.stamp_ns for fr in frames[:6]}
    finally:
        h.close()


@pytest.mark.parametrize("publish_markers", [True, False])
def test_paired_contacts_contact_cloud_and_markers(ros_context, scene, publish_markers):
    """foot_contacts with the frames' stamps are paired (no warm-up passthrough, no geometric
    rule); the contact cloud holds the 4 sole points with their links and the forces the foot
    wrenches sum; /mocap/markers is published to a subscriber only when publish_markers."""
    from visualization_msgs.msg import MarkerArray
    from mocap_nodes.ros_io.pointcloud import pointcloud2_to_array
    from mocap_nodes.ros_io.scene import LINK_NAMES
    body, cam, frames, stamps = scene
    h = Harness(ros_context, cam, contact_wait_s=0.5, publish_markers=publish_markers)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    ns = f"/humans/bodies/{PID}"
    contact_pub = h.peer.create_publisher(PointCloud2, f"{ns}/foot_contacts", qos)
    clouds, markers = [], []
    h.peer.create_subscription(PointCloud2, f"{ns}/contacts", clouds.append, qos)
    h.peer.create_subscription(MarkerArray, "/mocap/markers", markers.append, qos)
    contacts = _contact_msgs(stamps)
    n = 30
    try:
        assert h.wait_matched()
        for k, fr in enumerate(frames[:n]):
            h.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamps[k]), "camera_optical"))
            if k == 0:  # camera_info (best effort) first: a frame before it is skipped
                assert h.spin_until(lambda: h.node.intrinsics is not None, 5.0)
            h.kp_pub.publish(keypoint_frame_to_msg(fr))
            if k == 0:  # the person's foot_contacts subscription exists after its first frame
                assert h.spin_until(lambda: contact_pub.get_subscription_count() > 0, 5.0)
            contact_pub.publish(contacts[k])
            if k == 0:  # frames wait for their contacts once the person's contact stream exists:
                # frame 1 must not be taken before the first contact message has arrived
                assert h.spin_until(lambda: h.node.counters["contacts_received"] >= 1, 5.0)
            h.spin_until(lambda: h.node.counters["processed"] + h.node.counters["dropped"] > k, 3.0)
        assert h.spin_until(lambda: len(clouds) >= n - 5, 10.0)
        assert h.node.counters["contacts_paired"] >= n - 5 and h.node.counters["contacts_bad"] == 0
        assert h.node.pipeline.counters["contact_warmup_frames"] <= 1   # paired from the start
        sent = {int(s) for s in stamps}
        arr = pointcloud2_to_array(clouds[-1])
        assert stamp_to_ns(clouds[-1].header.stamp) in sent and clouds[-1].header.frame_id == "mocap_world"
        assert list(arr["point"]) == [0, 1, 2, 3]
        assert [LINK_NAMES[i] for i in arr["link"]] == ["l_foot", "l_foot", "r_foot", "r_foot"]
        assert np.all(arr["active"] == 1)                                # planted, flagged
        assert np.all(np.abs(arr["z"]) < 0.03)                            # sole points on the floor
        f = np.stack([arr["fx"], arr["fy"], arr["fz"]], 1).astype(float)
        assert abs(f[:, 2].sum() - 70 * 9.81) < 0.25 * 70 * 9.81         # body weight on the soles
        if publish_markers:
            assert h.spin_until(lambda: len(markers) > 0, 5.0)
            assert all(stamp_to_ns(m.markers[0].header.stamp) in sent for m in markers if m.markers)
            # they expire (republished every frame): a person who left does not stay in RViz
            assert all(mk.lifetime.sec == 1 and mk.lifetime.nanosec == 0 for m in markers for mk in m.markers)
        else:
            h.spin_until(lambda: False, 0.5)
            assert not markers
        assert h.node.counters["errors"] == 0
    finally:
        h.close()


def test_a_topic_subscribed_later_gets_the_frames_from_then_on(ros_context, scene):
    """Messages are built only for topics with subscribers: ``cop`` (no subscriber for the
    first 20 frames) receives every frame processed after its subscription matched."""
    body, cam, frames, stamps = scene
    h = Harness(ros_context, cam)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    ns = f"/humans/bodies/{PID}"
    cops = []
    try:
        assert h.wait_matched()

        def feed(k):
            h.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamps[k]), "camera_optical"))
            h.kp_pub.publish(keypoint_frame_to_msg(frames[k]))
            h.spin_until(lambda: h.node.counters["processed"] + h.node.counters["dropped"] > k, 3.0)
        for k in range(20):
            feed(k)
        assert h.node._io[PID].pubs["cop"].get_subscription_count() == 0
        h.peer.create_subscription(PointStamped, f"{ns}/cop", cops.append, qos)
        assert h.spin_until(lambda: h.node._io[PID].pubs["cop"].get_subscription_count() > 0, 10.0)
        for k in range(20, 45):
            feed(k)
        assert h.spin_until(lambda: len(h.got["js"]) >= 40, 10.0)
        h.spin_until(lambda: len(cops) >= 25, 5.0)
        got = [stamp_to_ns(m.header.stamp) for m in cops]
        assert got == [int(s) for s in stamps[20:45]][:len(got)] and len(got) >= 20
        # the node's publishers carry no default event handlers (MocapNode.create_publisher):
        # the executor's waitables are the subscriptions' only
        n_pub, n_sub = len(list(h.node.publishers)), len(list(h.node.subscriptions))
        assert n_pub >= 12 and len(list(h.node.waitables)) <= 2 * n_sub, (n_pub, n_sub, len(list(h.node.waitables)))
        assert h.node.counters["errors"] == 0
    finally:
        h.close()


def test_two_people_get_their_own_topics(ros_context, scene):
    """Two persons in the keypoint frames: each gets its own /humans/bodies/<id>/ topics
    (its URDF with its own link names, joint states of its own body, stamps of the frames)."""
    body, cam, frames, stamps = scene
    other = "vwxyz"
    q = np.tile(body.neutral_q(), (len(frames), 1))
    q[:, 1] += 0.8
    rec = kinematic_record(q, 30.0, build_body(1.70, 70.0, other), person_id=other)
    frames_b = MonocularErrorModel.zero().apply(rec, cam, seed=1).keypoint_frames(stamps, person_id=other)
    from mocap_nodes.core.types import KeypointFrame
    both = [KeypointFrame(a.stamp_ns, a.frame_id, list(a.persons) + list(b.persons)) for a, b in zip(frames, frames_b)]
    h = Harness(ros_context, cam)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    got = {pid: {"js": [], "root": [], "urdf": []} for pid in (PID, other)}
    for pid in got:
        h.peer.create_subscription(JointState, f"/humans/bodies/{pid}/joint_states", got[pid]["js"].append, qos)
        h.peer.create_subscription(PoseStamped, f"/humans/bodies/{pid}/root_pose", got[pid]["root"].append, qos)
        h.peer.create_subscription(String, f"/humans/bodies/{pid}/urdf", got[pid]["urdf"].append, latched)
    try:
        assert h.wait_matched()
        for k, fr in enumerate(both[:30]):
            h.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamps[k]), "camera_optical"))
            h.kp_pub.publish(keypoint_frame_to_msg(fr))
            h.spin_until(lambda: h.node.counters["processed"] + h.node.counters["dropped"] > k, 3.0)
        assert h.spin_until(lambda: all(len(g["js"]) >= 25 and g["urdf"] for g in got.values()), 20.0)
        sent = {int(s) for s in stamps}
        for pid, g in got.items():
            foreign = other if pid == PID else PID
            assert {stamp_to_ns(m.header.stamp) for m in g["js"]} <= sent
            assert all(n.endswith(f"_{pid}") for n in g["js"][-1].name), pid
            assert f"body_{pid}" in g["urdf"][0].data and f"_{foreign}" not in g["urdf"][0].data
        y = {pid: g["root"][-1].pose.position.y for pid, g in got.items()}
        assert y[other] - y[PID] == pytest.approx(0.8, abs=0.05)       # each where it stands
        _, _, diag = h.node.diagnostics_values()
        assert diag["tracked_persons"] == " ".join(sorted([PID, other]))
        assert h.node.counters["errors"] == 0
    finally:
        h.close()


def test_held_object_estimate_loads_the_holders_hands(ros_context, scene):
    """A mass node's estimate (10 kg in the right hand of this person) with the frames'
    stamps: Stage III puts the weight on that hand, so the soles carry body + object; a
    malformed estimate is counted; held_object_load false ignores them."""
    from mocap_nodes.core.mass import CueEstimate, MassEstimate
    from mocap_nodes.ros_io.mass import estimate_to_msgs
    body, cam, frames, stamps = scene
    est = MassEstimate(0.0, 10.0, 1.0, (9.0, 11.0), "heavy", np.array([0.0, 0.0, 1.0]), np.array([0.3, -0.2, 1.0]),
                       {"static_balance": CueEstimate("static_balance", 10.0, 1.0)}, None, np.array([False, True]))
    for load_on in (True, False):
        h = Harness(ros_context, cam, held_object_load=load_on, contact_wait_s=0.0)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        mass_pub = h.peer.create_publisher(PointCloud2, "/mocap/mass/object/estimate", qos)
        try:
            assert h.wait_matched() and h.spin_until(lambda: h.matched(mass_pub))
            bad = PointCloud2()
            bad.width, bad.height, bad.point_step, bad.row_step, bad.data = 1, 1, 4, 4, b"\x00"
            mass_pub.publish(bad)
            for k, fr in enumerate(frames):
                h.ci_pub.publish(camera_info_from_intrinsics(cam.intrinsics, int(stamps[k]), "camera_optical"))
                mass_pub.publish(estimate_to_msgs(est, int(stamps[k]), "mocap_world", PID)[1])
                h.spin_until(lambda: h.node.counters["held_objects_received"] > k, 1.0)
                h.kp_pub.publish(keypoint_frame_to_msg(fr))
                h.spin_until(lambda: h.node.counters["processed"] + h.node.counters["dropped"] > k, 2.0)
            assert h.spin_until(lambda: len(h.got["lw"]) >= 20 and len(h.got["rw"]) >= 20, 10.0)
            fz = np.array([m.wrench.force.z for m in h.got["lw"][-5:]]) + np.array([m.wrench.force.z for m in h.got["rw"][-5:]])
            want = (70.0 + (10.0 if load_on else 0.0)) * 9.81
            assert np.all(np.abs(fz - want) < 0.05 * want), (load_on, fz)
            c = h.node.counters
            assert c["held_objects_bad"] == 1 and c["held_objects_received"] >= 40
            assert (c["held_object_frames"] >= 40) == load_on and (c["held_object_frames"] == 0) == (not load_on)
            assert (h.node.pipeline.persons[PID].physics.counters["hand_load_frames"] > 20) == load_on
        finally:
            h.close()


def test_held_object_estimates_go_to_their_holder_only(ros_context, scene):
    """Which person a held-object estimate loads: its holder's id; without an id only a lone
    person; stale ones (far from the frame stamp and not just received) none."""
    import time as _time

    from mocap_nodes.core.types import KeypointFrame
    body, cam, frames, stamps = scene
    h = Harness(ros_context, cam)
    try:
        import dataclasses
        kp = frames[0].persons[0]
        other = dataclasses.replace(kp, person_id="vwxyz")
        st = int(stamps[0])
        est = {"person": "", "stamp_ns": st, "hands": (True, False), "mass_kg": 4.0}
        h.node._held = {"/t": (_time.monotonic(), est)}
        one, two = KeypointFrame(st, "cam", [kp]), KeypointFrame(st, "cam", [kp, other])
        loads = h.node._hand_loads_for(one)
        np.testing.assert_allclose(loads[PID], [[0, 0, -4.0 * 9.81], [0, 0, 0]])
        assert h.node.counters.get("held_object_unmatched", 0) == 0
        assert h.node._hand_loads_for(two) == {}                       # no id, two people: nobody
        assert h.node.counters["held_object_unmatched"] == 1 and "not in this frame" in h.node.last_error
        h.node._held = {"/t": (_time.monotonic(), dict(est, person="vwxyz"))}
        assert set(h.node._hand_loads_for(two)) == {"vwxyz"}
        assert h.node._hand_loads_for(one) == {}                       # its holder is not in view
        assert h.node.counters["held_object_unmatched"] == 2 and "vwxyz" in h.node.last_error
        assert h.node._hand_loads_for(KeypointFrame(st, "cam", [])) == {}   # nobody in view: no count
        assert h.node.counters["held_object_unmatched"] == 2
        h.node._held = {"/t": (_time.monotonic() - 5.0, dict(est, stamp_ns=st - 10**9))}
        assert h.node._hand_loads_for(one) == {}                       # stale
        assert h.node.counters["held_object_unmatched"] == 2
    finally:
        h.close()


def test_transform_msg_round_trip():
    from transforms3d.euler import euler2mat
    from mocap_nodes.core.errors import InputValueError
    from mocap_nodes.ros_io.physics import camera_transform_msg, transform_msg_to_matrix
    T = np.eye(4)
    T[:3, :3] = euler2mat(0.3, -1.1, 2.0)
    T[:3, 3] = [1.0, -2.0, 0.5]
    msg = camera_transform_msg(T0, "mocap_world", "cam", T)
    np.testing.assert_allclose(transform_msg_to_matrix(msg), T, atol=1e-12)
    msg.transform.rotation.w = msg.transform.rotation.x = msg.transform.rotation.y = msg.transform.rotation.z = 0.0
    with pytest.raises(InputValueError):
        transform_msg_to_matrix(msg)


def test_physics_status_is_warn_while_the_contact_stream_is_interrupted(scene):
    """A controller gating on physics_status: frames whose contact estimates stopped coming
    (held, then the geometric rule) are WARN and say so; with the contact node's estimates
    they are OK."""
    from mocap_nodes.core.contacts import ContactEstimate
    from mocap_nodes.core.pipeline import MocapPipeline, PipelineConfig
    from mocap_nodes.ros_io.physics import physics_status_msg
    _, cam, frames, _ = scene
    pipe = MocapPipeline(PipelineConfig(ground_mode="transform", T_world_cam=cam.T_world_cam, contact_hold_s=0.1))
    levels, messages = [], []
    for i, fr in enumerate(frames[:20]):
        c = None if 12 <= i < 18 else {PID: ContactEstimate(fr.stamp_ns, PID, np.ones(4), np.ones(4, bool), 0.0,
                                                             False, True)}  # moving: the short hold
        st = pipe.process(fr, cam.intrinsics, c).persons[0]
        status = physics_status_msg(fr.stamp_ns, f"physics/{PID}", st).status[0]
        levels.append(status.level)
        messages.append(status.message)
        if i in (12, 16):
            v = {kv.key: kv.value for kv in status.values}
            assert v["contacts_interrupted"] == "true"
            assert v["contacts_source"] == ("held" if i == 12 else "geometric")
    ok, warn = DiagnosticStatus.OK, DiagnosticStatus.WARN
    assert levels[2:12] == [ok] * 10 and levels[12:18] == [warn] * 6 and levels[18:] == [ok] * 2
    assert "contact stream interrupted (contacts held)" in messages[12]


def test_forgotten_persons_are_destroyed_on_the_executor_thread(ros_context, scene):
    """The worker forgets persons; their subscriptions, publishers and client are destroyed on
    the thread that spins the node (destroy_soon): destroyed from the worker while rclpy
    built its wait set, a subscription's event handler raised InvalidHandle in the spin and
    the node died after ~20 released persons under load (ros2/rclpy#1284)."""
    import copy
    import threading
    import time
    from mocap_nodes.core.ids import decode_id
    from mocap_nodes.nodes.physics_node import RELEASE_DELAY_S
    _, cam, frames, stamps = scene
    h = Harness(ros_context, cam)
    threads = []
    for name in ("destroy_subscription", "destroy_publisher", "destroy_client"):
        orig = getattr(h.node, name)
        setattr(h.node, name, lambda e, orig=orig: (threads.append(threading.get_ident()), orig(e))[1])
    try:
        h.node.intrinsics = cam.intrinsics

        def worker():
            for i in range(8):
                f = copy.deepcopy(frames[0])
                f.persons[0].person_id = decode_id(2000 + min(i, 5))
                f.stamp_ns = int(stamps[0]) + (i + 1) * 10_000_000_000
                h.node._process(f, {})
                if i == 6:
                    time.sleep(RELEASE_DELAY_S)   # the next frame's release step: the publishers too
        t = threading.Thread(target=worker)
        t.start()
        while t.is_alive():
            h.spin_until(lambda: False, 0.05)
        released = h.node.counters["persons_released"]
        assert released == 5 and h.node.counters["errors"] == 0
        # each released person's subscription(s), and the 16 publishers of those released more
        # than RELEASE_DELAY_S before the last frame: on the spinning thread only
        assert h.spin_until(lambda: len(threads) >= released + 3 * 16, 3.0), len(threads)
        assert set(threads) == {threading.get_ident()}
        from mocap_nodes.core.errors import MocapError
        with pytest.raises(MocapError, match="cannot destroy a object"):   # at the call, not in the timer
            h.node.destroy_soon(object())
    finally:
        h.close()


def test_the_passthrough_for_unobserved_feet_says_so_in_the_status():
    """physics_status of a frame passed through for want of an observed foot: WARN, "no foot
    observed: the kinematic fit is passed through, no forces", feet_observed none; a contact
    stream interruption in the same frame stays in the message."""
    import types
    from mocap_nodes.core.pipeline import FEET_UNOBSERVED_STATUS
    from mocap_nodes.ros_io.physics import NO_FOOT_PASSTHROUGH, physics_status_msg
    for interrupted in (False, True):
        ph = types.SimpleNamespace(fallback="passthrough", solver_status=FEET_UNOBSERVED_STATUS, balanced=False,
                                   pose_corrected=False, substeps=0)
        st = types.SimpleNamespace(physics=ph, contacts_interrupted=interrupted, feet_observed=np.zeros(2, bool),
                                   arms_observed=np.array([True, False]),
                                   contacts_source="held" if interrupted else "node", person_id=PID)
        status = physics_status_msg(1, f"physics/{PID}", st).status[0]
        values = {kv.key: kv.value for kv in status.values}
        assert status.level == DiagnosticStatus.WARN and status.message.startswith(NO_FOOT_PASSTHROUGH)
        assert values["feet_observed"] == "none" and values["fallback"] == "passthrough"
        assert values["arms_observed"] == "left"  # a value only: no level change
        assert ("contact stream interrupted" in status.message) == interrupted
