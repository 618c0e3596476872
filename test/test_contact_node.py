"""contact_node over real rclpy / DDS in-process (keypoint clouds in, per-person foot-contact
clouds out with the keypoint stamps; gaps reset the window; bad input counted, never fatal),
the foot-contact wire format, and config YAML == declared parameters."""
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, PointCloud2, PointField
from std_msgs.msg import Header

from mocap_nodes.core.contact_cnn import ContactCNN
from mocap_nodes.core.contacts import CONTACT_LANDMARKS, FEATURE_CHANNELS, WINDOW, ContactEstimate
from mocap_nodes.core.errors import InputShapeError, InputValueError, ModelNotFoundError, ParameterError
from mocap_nodes.core.types import KeypointFrame, PersonKeypoints
from mocap_nodes.nodes.contact_node import PARAMETERS, ContactNode
from mocap_nodes.ros_io.contacts import (CONTACT_DTYPE, contact_estimate_to_msg, contact_topic,
                                         msg_to_contact_estimate)
from mocap_nodes.ros_io.keypoints import keypoint_frame_to_array, keypoint_frame_to_msg
from mocap_nodes.ros_io.stamps import ns_to_stamp, stamp_to_ns
from mocap_nodes.ros_io.pointcloud import array_to_pointcloud2, pointcloud2_to_array
from node_harness import NodeHarness, assert_config_yaml_matches

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
PID = "abcde"
T0 = 5_000_000_000
DT = 33_333_333


def test_yaml_keys_equal_declared_parameters():
    assert_config_yaml_matches("contact.yaml", "contact_node", PARAMETERS)


# ----------------------------------------------------------------------------- wire format
def test_contact_cloud_round_trip_and_bad_clouds():
    est = ContactEstimate(T0 + 7, PID, np.array([0.9, 0.2, 0.6, 0.1]), np.array([True, False, True, False]),
                          0.8, True, True, np.arange(12.0).reshape(4, 3))
    msg = contact_estimate_to_msg(est, "cam_optical")
    assert msg.width == 4 and msg.header.frame_id == "cam_optical" and stamp_to_ns(msg.header.stamp) == T0 + 7
    back = msg_to_contact_estimate(msg, PID)
    np.testing.assert_allclose(back.prob, est.prob, atol=1e-6)
    np.testing.assert_array_equal(back.contact, est.contact)
    np.testing.assert_allclose(back.position_world_m, est.position_world_m)
    assert back.stationary and back.valid and back.stationary_prob == pytest.approx(0.8)
    # positions unknown -> NaN on the wire -> None back
    est.position_world_m = None
    assert msg_to_contact_estimate(contact_estimate_to_msg(est)).position_world_m is None
    # points out of order are sorted; duplicates / wrong counts rejected
    arr = pointcloud2_to_array(msg)[::-1].copy()
    back = msg_to_contact_estimate(array_to_pointcloud2(arr, msg.header))
    np.testing.assert_allclose(back.prob, [0.9, 0.2, 0.6, 0.1], atol=1e-6)
    arr["point"] = [0, 0, 1, 2]
    with pytest.raises(InputValueError):
        msg_to_contact_estimate(array_to_pointcloud2(arr, msg.header))
    with pytest.raises(InputShapeError):
        msg_to_contact_estimate(array_to_pointcloud2(np.zeros(3, CONTACT_DTYPE), msg.header))
    # values a consumer would misread: probabilities outside [0, 1] / NaN on a valid estimate,
    # flags other than 0 / 1; an invalid estimate's probabilities are not used
    good = pointcloud2_to_array(msg)
    for field, value in (("probability", np.nan), ("probability", -5.0), ("probability", np.inf),
                         ("stationary_probability", 1.5), ("contact", 7), ("valid", 2)):
        arr = good.copy()
        arr[field][1] = value
        with pytest.raises(InputValueError, match=field):
            msg_to_contact_estimate(array_to_pointcloud2(arr, msg.header))
    for value in (np.inf, 1e30):                     # a position: NaN = unknown, not inf / absurd
        arr = good.copy()
        arr["x"][2] = value
        with pytest.raises(InputValueError, match="positions"):
            msg_to_contact_estimate(array_to_pointcloud2(arr, msg.header))
    arr = good.copy()
    arr["valid"], arr["probability"] = 0, np.nan
    assert not msg_to_contact_estimate(array_to_pointcloud2(arr, msg.header)).valid
    with pytest.raises(InputShapeError):
        contact_estimate_to_msg(ContactEstimate(0, PID, np.zeros(3), np.zeros(3, bool), 0.5, False, True))
    with pytest.raises(InputValueError):
        contact_estimate_to_msg(ContactEstimate(0, PID, np.full(4, np.nan), np.zeros(4, bool), 0.5, False, True))
    assert contact_topic("/humans/bodies/", PID) == "/humans/bodies/abcde/foot_contacts"


# ----------------------------------------------------------------------------- node
def _model(tmp_path) -> Path:
    rng = np.random.default_rng(0)
    m = ContactCNN.init(FEATURE_CHANNELS, 8, WINDOW, seed=1)
    m.b3 = rng.normal(0, 1, 5)
    return m.export_onnx(tmp_path / "contact_test.onnx")


#: a fixed made-up pose [px] the test persons jitter around (a stream of one body: landmarks
#: redrawn at random every frame would be another person every frame, contacts.body_jumped)
POSE_PX = np.random.default_rng(100).normal(0, 40, (33, 2))


def _person(rng, k, pid=PID, xyz=False):
    uv = np.array([320.0, 240.0]) + POSE_PX + rng.normal(0, 3, (33, 2)) + [2.0 * k, 0.0]
    rel = rng.normal(0, 0.3, (33, 3))
    return PersonKeypoints(pid, uv, np.full(33, 0.9), rel, rel + [0, 0, 3.0] if xyz else None)


class Harness(NodeHarness):
    def __init__(self, ctx, **params):
        super().__init__(ctx, ContactNode, "contact_test_peer", params, spin_period=0.02, default_timeout=10.0)
        self.out: list[PointCloud2] = []
        self.peer.create_subscription(PointCloud2, contact_topic("/humans/bodies", PID), self.out.append, RELIABLE)
        self.pub_kp = self.peer.create_publisher(PointCloud2, "/mocap/keypoints", RELIABLE)
        self.pub_info = self.peer.create_publisher(CameraInfo, "/camera/camera_info", RELIABLE)

    def camera_info(self):
        info = CameraInfo(width=640, height=480)
        info.k = [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]
        assert self.spin_until(lambda: self.matched(self.pub_info, self.pub_kp))
        self.pub_info.publish(info)
        assert self.spin_until(lambda: self.node.intrinsics is not None)

    def send(self, stamp_ns, persons):
        msg = keypoint_frame_to_msg(KeypointFrame(int(stamp_ns), "cam_optical", persons))
        self.pub_kp.publish(msg)


def test_node_learned_stamps_window_and_gap_reset(ros_context, tmp_path):
    h = Harness(ros_context, model_path=str(_model(tmp_path)), estimator="learned")
    try:
        assert h.node.mode == "learned"
        h.camera_info()
        rng = np.random.default_rng(1)
        stamps = [T0 + k * DT for k in range(9)] + [T0 + 8 * DT + 2_000_000_000]   # last: a 2 s gap
        for k, st in enumerate(stamps):
            h.send(st, [_person(rng, k)])
            assert h.spin_until(lambda: len(h.out) == k + 1), f"no contact cloud for frame {k}"
        got = [msg_to_contact_estimate(m, PID) for m in h.out]
        assert [g.stamp_ns for g in got] == stamps
        assert [g.valid for g in got] == [False] * 6 + [True] * 3 + [False]     # window of 7; reset
        assert h.node.estimator.resets == 1 and h.node.counters["bad_input"] == 0
        assert "contact window restarts" in h.node.last_error                # warned, not only counted
        assert all(m.header.frame_id == "cam_optical" for m in h.out)
        assert all(g.position_world_m is None for g in got)          # no absolute 3D in the input
        for g in got:
            assert np.all((g.prob >= 0) & (g.prob <= 1)) and np.array_equal(g.contact, g.prob > 0.5)
        status = h.node.diagnostics_status()
        vals = {kv.key: kv.value for kv in status.values}
        assert vals["estimator"] == "learned" and vals["window_resets"] == "1" and vals["processed"] == "10"
        assert vals["window"] == "resampled to 30 fps"
    finally:
        h.close()


def test_node_warns_a_body_jump_as_such(ros_context, tmp_path):
    """Another person under the id (the body 250 px to the side at an even stamp): the
    window restarts and the warning names the jump (window_jumps), not the stamps (before
    2026-12-21 it blamed a stamp out of order or a gap)."""
    h = Harness(ros_context, model_path=str(_model(tmp_path)), estimator="learned")
    try:
        h.camera_info()
        rng = np.random.default_rng(2)
        for k in range(8):
            p = _person(rng, k)
            if k == 7:
                p.uv_px = p.uv_px + [250.0, 0.0]
            h.send(T0 + k * DT, [p])
            assert h.spin_until(lambda: len(h.out) == k + 1), f"no contact cloud for frame {k}"
        assert h.node.estimator.jumps == 1 and h.node.estimator.resets == 1
        assert "body jumped" in h.node.last_error and "window_jumps" in h.node.last_error
    finally:
        h.close()


@pytest.mark.parametrize("resample", [True, False])
def test_node_at_60fps_window_covers_the_trained_time(ros_context, tmp_path, resample):
    """A 60 fps camera: the resampled window (default) needs 200 ms of frames (13) before its
    estimate is valid, the raw one the last 7 frames (100 ms)."""
    h = Harness(ros_context, model_path=str(_model(tmp_path)), estimator="learned",
                resample_to_trained_fps=resample)
    try:
        h.camera_info()
        rng = np.random.default_rng(4)
        n = 14
        for k in range(n):
            h.send(T0 + k * 16_666_667, [_person(rng, k)])
            assert h.spin_until(lambda: len(h.out) == k + 1), f"no contact cloud for frame {k}"
        first_valid = 12 if resample else 6
        assert [msg_to_contact_estimate(m, PID).valid for m in h.out] == [False] * first_valid + [True] * (n - first_valid)
        vals = {kv.key: kv.value for kv in h.node.diagnostics_status().values}
        assert vals["window"] == ("resampled to 30 fps" if resample else "last 7 frames")
    finally:
        h.close()


def test_an_exception_in_a_timer_is_counted_and_the_node_spins_on(ros_context, tmp_path):
    """Timers (diagnostics, housekeeping) run through guarded like subscriptions: an
    exception is counted (``errors`` for a bug, ``bad_input`` for a MocapError) and warned,
    and the executor keeps spinning (before, it ended the node's spin)."""
    h = Harness(ros_context, model_path=str(_model(tmp_path)), estimator="learned")
    try:
        calls = []

        def broken():
            calls.append(1)
            raise RuntimeError("deque mutated during iteration")

        h.node.create_steady_timer(0.02, broken)
        assert h.spin_until(lambda: len(calls) >= 3, 5.0)  # spin_once would have raised at the first
        assert h.node.counters["errors"] >= 3 and "deque mutated" in h.node.last_error
        h.camera_info()  # the node still takes its inputs
    finally:
        h.close()


def test_a_decoder_raising_a_plain_exception_is_bad_input_with_its_traceback_once(ros_context, tmp_path):
    """A decoder that raises IndexError (not a MocapError) drops the message as malformed
    (counted, warned), and logs the traceback once per kind: it may be a decoder bug."""
    h = Harness(ros_context, model_path=str(_model(tmp_path)))
    try:
        lines = []

        class Recorder:
            def warning(self, text, **_):
                lines.append(text)
            error = info = debug = warning

        h.node.get_logger = Recorder
        n0 = h.node.counters["bad_input"]
        out = [h.node.decode(lambda m: m[3], [], "test message") for _ in range(3)]

        def bad(_msg):
            raise InputValueError("not a cloud")
        out.append(h.node.decode(bad, [], "test message"))
        assert out == [None] * 4 and h.node.counters["bad_input"] == n0 + 4
        tracebacks = [t for t in lines if "Traceback" in t]
        assert len(tracebacks) == 1 and "IndexError" in tracebacks[0] and "a bug" in tracebacks[0]
        assert any("dropped a malformed test message" in t and "not a cloud" in t for t in lines)
    finally:
        h.close()


def test_node_bad_input_is_counted_not_fatal(ros_context, tmp_path):
    h = Harness(ros_context, model_path=str(_model(tmp_path)))
    try:
        rng = np.random.default_rng(2)
        assert h.spin_until(lambda: h.pub_kp.get_subscription_count() > 0)
        h.send(T0, [_person(rng, 0)])                               # before the first camera_info: kept
        h.send(T0 + DT // 2, [_person(rng, 0)])                     # a second one: skipped, counted
        assert h.spin_until(lambda: h.node.counters["no_camera_info"] == 1)
        assert h.node._early_frame is not None and not h.out
        h.camera_info()
        assert h.spin_until(lambda: len(h.out) == 1)                # ... and processed with it
        assert stamp_to_ns(h.out[0].header.stamp) == T0 and h.node._early_frame is None
        h.out.clear()
        bad = PointCloud2(header=Header(stamp=ns_to_stamp(T0 + DT), frame_id="cam_optical"), height=1, width=2,
                          fields=[PointField(name="u", offset=0, datatype=PointField.FLOAT32, count=1)],
                          point_step=4, row_step=8, data=bytes(8))
        h.pub_kp.publish(bad)                                       # missing fields
        truncated = keypoint_frame_to_msg(KeypointFrame(T0 + DT, "cam_optical", [_person(rng, 1)]))
        truncated.data = bytes(truncated.data)[:-44]
        h.pub_kp.publish(truncated)                                 # data size != row_step
        assert h.spin_until(lambda: h.node.counters["bad_input"] == 2)
        h.send(T0 + 2 * DT, [_person(rng, 2), _person(rng, 2, "fghij")])   # still alive, two persons
        assert h.spin_until(lambda: len(h.out) == 1)
        assert stamp_to_ns(h.out[0].header.stamp) == T0 + 2 * DT
        assert h.spin_until(lambda: h.node.counters["persons_out"] == 1 + 2)
        assert set(h.node._pubs) == {PID, "fghij"}
        # a refused camera_info (a skewed K): the frames after it say so, not "none received"
        info = CameraInfo(width=640, height=480)
        info.k = [500.0, 200.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]
        h.pub_info.publish(info)
        assert h.spin_until(lambda: h.node.counters["bad_camera_info"] == 1 and h.node.intrinsics is None)
        h.send(T0 + 3 * DT, [_person(rng, 3)])
        assert h.spin_until(lambda: h.node.counters["no_camera_info"] == 2)
        assert "the last camera_info was refused" in h.node.last_error and "skew" in h.node.last_error
        h.camera_info()                                             # a valid one again
        assert h.node.camera_info_error is None
    finally:
        h.close()


def test_node_forgets_persons_after_timeout(ros_context, tmp_path):
    # forget_after_s of *stamp* time (as the physics pipeline): a replay at any rate forgets
    # the same persons at the same frames; one missing from 3 frames, 0.3 s of stamps
    h = Harness(ros_context, model_path=str(_model(tmp_path)), forget_after_s=0.3, diagnostics_period=0.1)
    try:
        rng = np.random.default_rng(4)
        h.camera_info()
        h.send(T0, [_person(rng, 0)])
        assert h.spin_until(lambda: len(h.out) == 1)
        assert PID in h.node._pubs and PID in h.node.estimator._tracks
        h.spin_until(lambda: False, 0.5)                     # wall time alone forgets nobody
        assert PID in h.node._pubs
        for k in range(1, 4):                                # 3 frames of another person, 0.1 s apart
            h.send(T0 + k * 3 * DT, [_person(rng, k, "fghij")])
            assert h.spin_until(lambda: h.node.counters["processed"] == 1 + k)
        assert PID in h.node._pubs                            # 0.3 s of stamps: not yet beyond
        h.send(T0 + 12 * DT, [_person(rng, 4, "fghij")])
        assert h.spin_until(lambda: PID not in h.node._pubs, 5.0)
        assert PID not in h.node.estimator._tracks          # its window is gone too
        assert h.node.counters["forgotten"] == 1 and "fghij" in h.node._pubs
    finally:
        h.close()


def _track_two(h, seed: int):
    """camera_info, then a first frame of PID and bbbbb (both published); returns the rng."""
    h.camera_info()
    rng = np.random.default_rng(seed)
    h.send(T0, [_person(rng, 0), _person(rng, 0, "bbbbb")])
    assert h.spin_until(lambda: h.node.counters["persons_out"] == 2)
    return rng


def test_node_bounds_the_tracked_persons(ros_context, tmp_path):
    # max_persons 2: a third id takes the place of the one seen longest ago (publisher and
    # window freed); a frame with more new ids than places skips the rest (counted, warned)
    h = Harness(ros_context, model_path=str(_model(tmp_path)), max_persons=2)
    try:
        rng = _track_two(h, 6)
        h.send(T0 + DT, [_person(rng, 1, "bbbbb"), _person(rng, 1, "ccccc")])
        assert h.spin_until(lambda: h.node.counters["persons_out"] == 4)
        assert set(h.node._pubs) == {"bbbbb", "ccccc"} and PID not in h.node.estimator._tracks
        assert h.node.counters["evicted"] == 1 and "dropped for ccccc" in h.node.last_error
        h.send(T0 + 2 * DT, [_person(rng, 2, "ddddd"), _person(rng, 2, "eeeee"), _person(rng, 2, "fffff")])
        assert h.spin_until(lambda: h.node.counters["persons_out"] == 6)
        assert set(h.node._pubs) == {"ddddd", "eeeee"} and h.node.counters["too_many_persons"] == 1
        assert "max_persons" in h.node.last_error and h.node.counters["errors"] == 0
    finally:
        h.close()


def test_a_person_skipped_for_bad_keypoints_is_not_evicted(ros_context, tmp_path):
    """A tracked person whose keypoints are bad in one frame is still in that frame: a new
    person does not take its place (the physics pipeline's rule, so that every node that
    pairs by id keeps the same persons)."""
    h = Harness(ros_context, model_path=str(_model(tmp_path)), max_persons=2)
    try:
        rng = _track_two(h, 7)
        arr = keypoint_frame_to_array(KeypointFrame(int(T0 + DT), "cam_optical",
                                                    [_person(rng, 1), _person(rng, 1, "bbbbb"),
                                                     _person(rng, 1, "ccccc")]))
        arr["confidence"][3] = np.nan  # PID's keypoints bad on the wire
        h.pub_kp.publish(array_to_pointcloud2(arr, Header(stamp=ns_to_stamp(int(T0 + DT)), frame_id="cam_optical"),
                                              is_dense=False))
        assert h.spin_until(lambda: h.node.counters["bad_person"] == 1 and h.node.counters["too_many_persons"] == 1)
        assert h.node.counters["evicted"] == 0 and set(h.node._pubs) == {PID, "bbbbb"}
        h.send(T0 + 2 * DT, [_person(rng, 2), _person(rng, 2, "bbbbb")])
        assert h.spin_until(lambda: len(h.out) == 2)  # PID's window went on: its topic kept
    finally:
        h.close()


def test_a_misspelled_parameter_is_warned_with_the_closest_name(ros_context, tmp_path):
    # (another node's parameters, e.g. from a shared /** file: one line naming them)
    h = Harness(ros_context, model_path=str(_model(tmp_path)), subject_height_m=1.8, num_thread=4)
    try:
        assert "'num_thread' is not a parameter" in h.node.last_error and "num_threads" in h.node.last_error
        from mocap_nodes.nodes.contact_node import PARAMETERS
        assert h.node._warn_unknown_parameters(PARAMETERS) == ["num_thread", "subject_height_m"]
        h.node._warned.clear()
        h.node._warn_unknown_parameters({k: v for k, v in PARAMETERS.items()} | {"num_thread": (1, "")})
        assert "other mocap nodes" in h.node.last_error and "subject_height_m" in h.node.last_error
    finally:
        h.close()


def test_a_renamed_parameter_is_warned_with_what_replaces_it(ros_context, tmp_path):
    h = Harness(ros_context, model_path=str(_model(tmp_path)), person_timeout_s=3.0)
    try:
        assert "'person_timeout_s' is no longer a parameter" in h.node.last_error
        assert "forget_after_s" in h.node.last_error
    finally:
        h.close()


def test_a_hand_typed_camera_rotation_is_orthonormalised(ros_context, tmp_path):
    # the level camera with 4 decimals (0.7071 ...): accepted, made exactly rigid; a matrix
    # that is no rotation stays an error
    c, s = 0.7071, 0.7071   # pitched 45 deg down, 1.3 m up
    T = [0.0, -s, c, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -c, -s, 1.3, 0.0, 0.0, 0.0, 1.0]
    n = ContactNode(context=ros_context, parameter_overrides=[
        Parameter("model_path", value=str(_model(tmp_path))), Parameter("estimator", value="geometric"),
        Parameter("T_world_cam", value=T)])
    try:
        R = n.T_world_cam[:3, :3]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.allclose(n.T_world_cam.ravel(), T, atol=1e-3)
    finally:
        n.destroy_node()
    with pytest.raises(ParameterError, match="orthonormal"):
        ContactNode(context=ros_context, parameter_overrides=[
            Parameter("model_path", value=str(_model(tmp_path))), Parameter("estimator", value="geometric"),
            Parameter("T_world_cam", value=[0.0, -0.6, 0.7, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -0.7, -0.6, 1.3,
                                            0.0, 0.0, 0.0, 1.0])])


def test_camera_pose_parameters_are_the_same_in_every_node():
    # one shared /** section sets the camera pose of every node that needs it
    from mocap_nodes.nodes import mass_cue_node, physics_node, scene_contact_node
    from mocap_nodes.nodes.base import CAMERA_POSE_PARAMETERS
    from mocap_nodes.nodes.contact_node import PARAMETERS
    for table in (PARAMETERS, mass_cue_node.PARAMETERS, physics_node.PARAMETERS, scene_contact_node.PARAMETERS):
        for name, (default, _) in CAMERA_POSE_PARAMETERS.items():
            assert table[name][0] == default, name


def test_node_geometric_mode_and_configuration_errors(ros_context, tmp_path):
    with pytest.raises(ModelNotFoundError):
        ContactNode(context=ros_context, parameter_overrides=[
            Parameter("estimator", value="learned"), Parameter("model_path", value=str(tmp_path / "none.onnx"))])
    with pytest.raises(ParameterError):
        ContactNode(context=ros_context, parameter_overrides=[Parameter("estimator", value="magic")])
    # auto with an unusable model falls back to the geometric rule
    h = Harness(ros_context, model_path=str(tmp_path / "none.onnx"))
    try:
        assert h.node.mode == "geometric"
        h.camera_info()
        rng = np.random.default_rng(3)
        persons = [_person(rng, k, xyz=True) for k in range(3)]
        for k, p in enumerate(persons):
            h.send(T0 + k * DT, [p])
        assert h.spin_until(lambda: len(h.out) == 3)
        got = msg_to_contact_estimate(h.out[-1], PID)
        # x, y, z = the foot landmarks of the keypoints' absolute 3D, in the keypoint frame
        np.testing.assert_allclose(got.position_world_m, persons[-1].xyz_cam_m[list(CONTACT_LANDMARKS)], atol=1e-5)
        assert h.out[-1].header.frame_id == "cam_optical"
        assert not got.valid                       # reference heights need 10 frames
    finally:
        h.close()


def _frame_with_bad_second_person(stamp_ns, good, other, field="confidence", value=1.01):
    """Keypoint cloud of two persons, one landmark of the second (``other``) made bad on the
    wire (``keypoint_frame_to_msg`` validates, so the array is edited after encoding)."""
    arr = keypoint_frame_to_array(KeypointFrame(int(stamp_ns), "cam_optical", [good, other]))
    arr[field][33 + 5] = value
    return array_to_pointcloud2(arr, Header(stamp=ns_to_stamp(int(stamp_ns)), frame_id="cam_optical"),
                                is_dense=False)


@pytest.mark.parametrize("estimator", ["learned", "geometric"])
def test_node_one_bad_person_is_skipped_others_published(ros_context, tmp_path, estimator):
    """D8: a frame whose second person has a confidence of 1.01 (or NaN) still gives the first
    person's estimate; the bad person is skipped and counted (bad_person), not the frame."""
    h = Harness(ros_context, model_path=str(_model(tmp_path)), estimator=estimator)
    try:
        h.camera_info()
        rng = np.random.default_rng(5)
        for k, value in enumerate([1.01, np.nan, -0.1]):
            h.pub_kp.publish(_frame_with_bad_second_person(T0 + k * DT, _person(rng, k, xyz=True),
                                                           _person(rng, k, "fghij", xyz=True), value=value))
            assert h.spin_until(lambda: len(h.out) == k + 1), f"good person's output lost in frame {k}"
        assert [stamp_to_ns(m.header.stamp) for m in h.out] == [T0, T0 + DT, T0 + 2 * DT]
        c = h.node.counters
        assert c["bad_person"] == 3 and c["bad_input"] == 0 and c["errors"] == 0
        assert c["processed"] == 3 and c["persons_out"] == 3
        assert "fghij" not in h.node._pubs
        # the person is not blacklisted: a good frame of it is published
        h.send(T0 + 3 * DT, [_person(rng, 3, xyz=True), _person(rng, 3, "fghij", xyz=True)])
        assert h.spin_until(lambda: h.node.counters["persons_out"] == 5)
        assert set(h.node._pubs) == {PID, "fghij"}
        status = h.node.diagnostics_status()
        assert {kv.key: kv.value for kv in status.values}["bad_person"] == "3"
    finally:
        h.close()


@pytest.mark.parametrize("estimator", ["learned", "geometric"])
@pytest.mark.parametrize("bad", [
    {"forget_after_s": -1.0}, {"forget_after_s": 0.0}, {"max_gap_s": 0.0}, {"max_gap_s": float("inf")},
    {"diagnostics_period": -1.0}, {"log_throttle_sec": float("nan")},
    {"contact_threshold": 1.5}, {"stationary_threshold": 0.0}, {"num_threads": 0},
    {"velocity_threshold_mps": -0.05}, {"height_margin_m": 0.0}, {"root_speed_threshold_mps": float("nan")},
    {"reference_frames": 0}, {"velocity_window": -1},
    {"T_world_cam": [0.0, 1.0]}, {"T_world_cam": [1.0] * 16}, {"camera_height_m": float("nan")},
    {"output_prefix": "/bad prefix!"}, {"output_prefix": "/humans//bodies"}, {"output_prefix": "1abc"},
    {"output_prefix": "/x/{nope}"}, {"num_threads": 100000}, {"keypoints_topic": "/bad topic"},
    {"max_persons": 0}, {"max_persons": 65}, {"max_gap_s": 1e300}, {"camera_info_topic": ""},
])
def test_node_rejects_every_bad_numeric_parameter_and_output_prefix(ros_context, tmp_path, estimator, bad):
    """Every numeric parameter is checked at configure time whichever estimator is used, and
    an output_prefix that gives invalid topic names is a ParameterError at start-up (not an
    InvalidTopicNameException for each new person)."""
    params = {"estimator": estimator, "model_path": str(_model(tmp_path)), **bad}
    with pytest.raises(ParameterError, match=f"{next(iter(bad))}\\b"):
        ContactNode(context=ros_context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


def test_node_accepts_valid_output_prefixes(ros_context, tmp_path):
    for prefix in ("/humans/bodies", "/humans/bodies/", "humans", "~/contacts", ""):
        n = ContactNode(context=ros_context, parameter_overrides=[
            Parameter("model_path", value=str(_model(tmp_path))), Parameter("output_prefix", value=prefix)])
        n.destroy_node()


def test_node_executable_reports_a_wrongly_typed_parameter_without_a_traceback():
    import os
    import subprocess
    import sys
    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", "0"))
    out = subprocess.run([sys.executable, "-m", "mocap_nodes.nodes.contact_node", "--ros-args",
                          "-p", "forget_after_s:=3", "-p", "num_threads:=1.5"],
                         capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 2, out.stderr
    assert "num_threads: expected an integer" in out.stderr and "Traceback" not in out.stderr
    # arguments rclpy cannot parse: one line too, exit 2
    for args, want in ((["--params-file", "/nonexistent.yaml"], "params file"), (["-p", "world_frame:="], "quotes"),
                       (["--bogus"], "unknown ROS arguments ['--bogus'] after --ros-args"),
                       (["-p", "world_frame:=[{a"], "world_frame:=[{a")):
        out = subprocess.run([sys.executable, "-m", "mocap_nodes.nodes.contact_node", "--ros-args", *args],
                             capture_output=True, text=True, timeout=120, env=env)
        assert out.returncode == 2 and want in out.stderr and "Traceback" not in out.stderr, out.stderr
        ours = [ln for ln in out.stderr.splitlines() if ln.startswith("ContactNode:")]  # (rcl logs its own too)
        assert len(ours) == 1 and "usage: --ros-args" in ours[0], out.stderr
        # the empty-value hint only where the value is empty (not for a malformed one)
        assert ("needs quotes" in ours[0]) == (args == ["-p", "world_frame:="]), ours[0]
    # other arguments outside --ros-args are ignored by rclpy (rcl warns of name:=value itself): warned;
    # the node then stops on its configuration error
    out = subprocess.run([sys.executable, "-m", "mocap_nodes.nodes.contact_node", "--verbose", "--ros-args",
                          "-p", "num_threads:=1.5"], capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 2 and "ignoring the command-line arguments --verbose" in out.stderr, out.stderr


def test_node_geometric_camera_pose_from_tf(ros_context, tmp_path, monkeypatch):
    """estimator geometric with camera_pose_source tf: each frame's keypoints are placed with
    world_frame <- their frame_id from TF at the stamp (a stand-in tf2_ros: it is not a
    wheel); a frame without a transform is skipped and counted. The learned estimator needs
    no camera pose: it starts without tf2_ros; the geometric one refuses to."""
    import sys
    import types
    from mocap_nodes.ros_io.physics import camera_transform_msg
    tf = [Parameter("camera_pose_source", value="tf"), Parameter("estimator", value="geometric")]
    monkeypatch.setitem(sys.modules, "tf2_ros", None)
    with pytest.raises(ParameterError, match="tf2_ros"):
        ContactNode(context=ros_context, parameter_overrides=tf)
    with pytest.raises(ParameterError, match="camera_pose_source"):
        ContactNode(context=ros_context, parameter_overrides=[Parameter("camera_pose_source", value="gps")])
    calls, poses = [], []

    class TransformException(Exception):
        pass

    class Buffer:
        def lookup_transform(self, target, source, time, timeout=None):
            calls.append((target, source, time.nanoseconds))
            if len(calls) == 2:
                raise TransformException("no transform yet")
            T = np.eye(4)
            T[:3, 3] = [0.1 * len(calls), 0.0, 1.2]
            poses.append(T)
            return camera_transform_msg(time.nanoseconds, target, source, T)

    monkeypatch.setitem(sys.modules, "tf2_ros", types.SimpleNamespace(
        Buffer=Buffer, TransformListener=lambda buffer, node: None, TransformException=TransformException))
    node = ContactNode(context=ros_context, parameter_overrides=tf + [Parameter("world_frame", value="odom")])
    try:
        from mocap_nodes.core.types import CameraIntrinsics
        node.intrinsics = CameraIntrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)
        seen = []
        real = node.estimator.update_from_keypoints
        node.estimator.update_from_keypoints = lambda s, p, intr, T: (seen.append(T), real(s, p, intr, T))[1]
        rng = np.random.default_rng(3)
        for k in range(4):
            node._process(keypoint_frame_to_msg(KeypointFrame(T0 + k * DT, "head_camera", [_person(rng, k, xyz=True)])))
        assert [c[:2] for c in calls] == [("odom", "head_camera")] * 4 and [c[2] for c in calls] == [T0 + k * DT
                                                                                                  for k in range(4)]
        assert node.counters["camera_tf_unavailable"] == 1 and len(seen) == 3
        for T_used, T_tf in zip(seen, poses):
            np.testing.assert_allclose(T_used, T_tf, atol=1e-9)
    finally:
        node.destroy_node()


def test_node_learned_takes_the_camera_roll_from_tf(ros_context, tmp_path, monkeypatch):
    """estimator learned with camera_pose_source tf: the CNN's keypoints are turned upright
    with the camera pose from TF at each frame's stamp (a robot's camera mount); a frame
    without a transform takes the parameters' pose (counted camera_tf_unavailable)."""
    import sys
    import types
    from mocap_nodes.ros_io.physics import camera_transform_msg
    calls = []

    class TransformException(Exception):
        pass

    upside_down = np.diag([-1.0, -1.0, 1.0, 1.0]) @ np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 1.2], [0, 0, 0, 1.0]])

    class Buffer:
        def lookup_transform(self, target, source, time, timeout=None):
            calls.append(time.nanoseconds)
            if len(calls) == 2:
                raise TransformException("no transform yet")
            return camera_transform_msg(time.nanoseconds, target, source, upside_down)

    monkeypatch.setitem(sys.modules, "tf2_ros", types.SimpleNamespace(
        Buffer=Buffer, TransformListener=lambda buffer, node: None, TransformException=TransformException))
    node = ContactNode(context=ros_context, parameter_overrides=[
        Parameter("camera_pose_source", value="tf"), Parameter("estimator", value="learned"),
        Parameter("model_path", value=str(_model(tmp_path)))])
    try:
        from mocap_nodes.core.types import CameraIntrinsics
        node.intrinsics = CameraIntrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)
        seen = []
        real = node.estimator.update_frame
        node.estimator.update_frame = lambda s, p, intr, T=None: (seen.append(T), real(s, p, intr, T))[1]
        rng = np.random.default_rng(3)
        for k in range(3):
            node._process(keypoint_frame_to_msg(KeypointFrame(T0 + k * DT, "head_camera", [_person(rng, k)])))
        assert len(calls) == 3 and node.counters["camera_tf_unavailable"] == 1 and len(seen) == 3
        np.testing.assert_allclose(seen[0], upside_down, atol=1e-9)
        np.testing.assert_allclose(seen[1], node.T_world_cam, atol=1e-12)   # no transform: the parameters'
        np.testing.assert_allclose(seen[2], upside_down, atol=1e-9)
    finally:
        node.destroy_node()
    # without tf2_ros the learned estimator still starts (the parameters' roll)
    monkeypatch.setitem(sys.modules, "tf2_ros", None)
    node = ContactNode(context=ros_context, parameter_overrides=[
        Parameter("camera_pose_source", value="tf"), Parameter("estimator", value="learned"),
        Parameter("model_path", value=str(_model(tmp_path)))])
    try:
        assert node.mode == "learned" and node._camera_tf is None
    finally:
        node.destroy_node()


def test_warnings_are_throttled_per_kind(ros_context):
    # one kind of warning (here: its key) does not hide another within log_throttle_sec; the
    # held-back ones are counted for the next line of their kind
    n = ContactNode(context=ros_context, parameter_overrides=[Parameter("estimator", value="geometric")])
    try:
        for _ in range(3):
            n.warn("a bad cloud", key="cloud")
        n.warn("a bad camera_info", key="camera_info")
        assert n._warned["cloud"][1] == 2 and n._warned["camera_info"][1] == 0
        for _ in range(2):
            n.warn("from one line")                     # default kind: the calling line
        assert sum(held for _, held in n._warned.values()) == 3
        assert n.last_error == "from one line"
    finally:
        n.destroy_node()


def test_a_second_node_of_the_same_name_is_warned(ros_context, tmp_path):
    """Another node named contact_node on the graph (a second node set on this
    ROS_DOMAIN_ID): warned once, counted, the status WARN while it lasts."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    h = Harness(ros_context, model_path=str(_model(tmp_path)), estimator="learned")
    try:
        assert h.node.check_duplicate_name() == 0
        other = rclpy.create_node(h.node.get_name(), context=ros_context)
        try:
            assert h.spin_until(lambda: h.node.check_duplicate_name() == 1, 10.0)
            h.node.check_duplicate_name()
            assert h.node.counters["duplicate_node_name"] == 1     # once while it lasts
            h.node.publish_diagnostics()
            st = h.node.diagnostics_status()
            assert st.level == DiagnosticStatus.WARN and "other node(s) named contact_node" in st.message
        finally:
            other.destroy_node()
        assert h.spin_until(lambda: h.node.check_duplicate_name() == 0, 10.0)
        h.node.publish_diagnostics()
        assert "other node(s) named" not in h.node.diagnostics_status().message
    finally:
        h.close()
