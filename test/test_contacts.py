"""Core foot-contact / motion-state estimation (issue 6): the labelling rule, the geometric
estimator with hysteresis, the keypoint features, the numpy CNN (gradients, determinism,
ONNX parity) and the learned estimator's window handling. No bench/ imports."""
import json

import numpy as np
import pinocchio as pin
import pytest

from mocap_nodes.core.body_model import build_body
from mocap_nodes.core.camera import invert_transform, look_at, project_points, transform_points
from mocap_nodes.core.contact_cnn import ContactCNN, TrainConfig, gradient_check, train
from mocap_nodes.core.contacts import (CONTACT_LANDMARKS, DEFAULT_MODEL, FEATURE_CHANNELS, WINDOW, ContactRule,
                                       GeometricContactEstimator, LearnedContactEstimator, causal_speed,
                                       keypoint_window_features, keypoints_to_world, label_sequence,
                                       body_jumped, load_model_metadata, resampled_window, sequence_features,
                                       torso_reference)
from mocap_nodes.core.errors import InputShapeError, InputValueError, ModelNotFoundError, ParameterError
from mocap_nodes.core.types import CameraIntrinsics, PersonKeypoints

FPS = 30.0
K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


# ----------------------------------------------------------------------------- synthetic body motion
@pytest.fixture(scope="module")
def lift_sequence():
    """Body-model FK of: 0.5 s standing, left foot raised ~10 cm and lowered, standing; plus a
    root translation at 0.5 m/s in the second half."""
    body = build_body()
    model, _ = body.pinocchio
    data = model.createData()
    T = 75
    q = np.tile(body.neutral_q(), (T, 1))
    idx = {h: model.idx_qs[model.getJointId(body.name(h))] for h in ("l_hip_flexion", "l_knee_flexion")}
    s = np.zeros(T)
    s[15:45] = np.sin(np.linspace(0, np.pi, 30))
    q[:, idx["l_hip_flexion"]] = 0.6 * s
    q[:, idx["l_knee_flexion"]] = 1.0 * s
    q[50:, 0] = 0.5 * np.arange(T - 50) / FPS
    ct = [model.getFrameId(n) for n in body.contact_frame_names]
    lm = [model.getFrameId(n) for n in body.landmark_frame_names]
    feet, lms = np.zeros((T, 4, 3)), np.zeros((T, 33, 3))
    for k in range(T):
        pin.framesForwardKinematics(model, data, q[k])
        feet[k] = [data.oMf[i].translation for i in ct]
        lms[k] = [data.oMf[i].translation for i in lm]
    return {"feet": feet, "root": q[:, :3].copy(), "landmarks": lms, "lifted": s > 0.15}


# ----------------------------------------------------------------------------- rule
def test_causal_speed_constant_velocity_and_window():
    t = np.arange(10)[:, None] / FPS
    p = np.c_[0.3 * t, np.zeros((10, 2))]
    np.testing.assert_allclose(causal_speed(p, 1 / FPS), 0.3, atol=1e-12)
    np.testing.assert_allclose(causal_speed(p, 1 / FPS, window=4), 0.3, atol=1e-12)
    z = np.zeros((10, 3))
    z[5, 0] = 0.03   # a one-frame spike: window 1 sees 0.9 m/s in and out, window 3 averages
    assert causal_speed(z, 1 / FPS)[5] == pytest.approx(0.9)
    assert causal_speed(z, 1 / FPS, window=3)[7] == pytest.approx(0.0)
    with pytest.raises(InputShapeError):
        causal_speed(np.zeros((5, 2)), 0.1)
    with pytest.raises(ParameterError):
        causal_speed(p, 0.0)
    with pytest.raises(ParameterError):
        causal_speed(p, 0.1, window=0)


def test_label_rule_thresholds():
    rule = ContactRule()
    T = 30
    f = np.zeros((T, 4, 3))
    f[:, 1, 0] = 0.04 * np.arange(T) / FPS          # 4 cm/s: still contact
    f[:, 2, 0] = 0.06 * np.arange(T) / FPS          # 6 cm/s: sliding, no contact
    f[15:, 3, 2] = 0.06                             # 6 cm above the reference: no contact
    root = np.zeros((T, 3))
    root[15:, 0] = 0.3 * np.arange(15) / FPS        # 0.3 m/s > phi_v = 0.2
    c, st = label_sequence(f, root, FPS, rule)
    assert c[:, 0].all() and c[:, 1].all() and not c[:, 2].any()
    assert c[:14, 3].all() and not c[16:, 3].any()
    assert st[:15].all() and not st[17:].any()
    # a given reference height replaces the first-frames average
    c2, _ = label_sequence(f, root, FPS, rule, reference_height_m=[0.1, 0.1, 0.1, 0.1])
    assert c2[16:, 3].all()


def test_label_rule_on_body_model_lift(lift_sequence):
    c, st = label_sequence(lift_sequence["feet"], lift_sequence["root"], FPS)
    lifted = lift_sequence["lifted"]
    assert not c[lifted, 0].any() and not c[lifted, 1].any()      # left foot in the air
    assert c[:50, 2:].all()                                       # right foot planted
    assert c[:12].all()                                           # standing start
    assert st[:50].all() and not st[52:].any()                    # walking root -> non-stationary
    assert not c[52:].any()                                       # translating feet slide


@pytest.mark.parametrize("bad", ["nan", "shape", "root"])
def test_label_rule_bad_input(bad):
    f, r = np.zeros((5, 4, 3)), np.zeros((5, 3))
    if bad == "nan":
        f[2, 1, 0] = np.nan
        with pytest.raises(InputValueError):
            label_sequence(f, r, FPS)
    elif bad == "shape":
        with pytest.raises(InputShapeError):
            label_sequence(np.zeros((5, 3, 3)), r, FPS)
    else:
        with pytest.raises(InputShapeError):
            label_sequence(f, np.zeros((4, 3)), FPS)
    with pytest.raises(ParameterError):
        label_sequence(np.zeros((5, 4, 3)), r, -1.0)


# ----------------------------------------------------------------------------- geometric
def _stamps(T, t0=1_000_000_000):
    return t0 + (np.arange(T) * 1e9 / FPS).astype(np.int64)


def test_geometric_without_hysteresis_equals_rule(lift_sequence):
    """One implementation: online geometric (hysteresis off) == the offline labelling rule."""
    feet, root = lift_sequence["feet"], lift_sequence["root"]
    c, st = label_sequence(feet, root, FPS)
    est = GeometricContactEstimator(hysteresis_speed_factor=1.0, hysteresis_height_m=0.0)
    st_online = []
    for k, ts in enumerate(_stamps(len(feet))):
        e = est.update(int(ts), feet[k], root[k], "abcde")
        assert e.valid == (k >= 9)
        if k >= 1:
            np.testing.assert_array_equal(e.contact, c[k])
            st_online.append(e.stationary)
            assert np.all((e.prob > 0.5) == c[k]) or not e.valid
    np.testing.assert_array_equal(st_online, st[1:])


def test_geometric_hysteresis_holds_contact():
    T = 40
    f = np.zeros((T, 4, 3))
    v = np.where(np.arange(T) % 2 == 0, 0.04, 0.065)       # speed flickers around 5 cm/s
    f[1:, 0, 0] = np.cumsum(v[1:]) / FPS
    f[30:, 0, 0] += np.arange(1, T - 29) * 0.1 / FPS        # then clearly sliding (>= 10 cm/s)
    root = np.zeros((T, 3))
    hyst = GeometricContactEstimator(reference_height_m=np.zeros(4))
    plain = GeometricContactEstimator(reference_height_m=np.zeros(4), hysteresis_speed_factor=1.0,
                                      hysteresis_height_m=0.0)
    out_h, out_p = [], []
    for k, ts in enumerate(_stamps(T)):
        out_h.append(hyst.update(int(ts), f[k], root[k]).contact[0])
        out_p.append(plain.update(int(ts), f[k], root[k]).contact[0])
    assert all(out_h[1:30]) and not any(out_h[31:])
    assert not all(out_p[1:30])                              # the plain rule flickers


def test_geometric_gap_and_backwards_stamp_reset():
    est = GeometricContactEstimator()
    f, r = np.zeros((4, 3)), np.zeros(3)
    st = _stamps(12)
    for ts in st:
        e = est.update(int(ts), f, r, "p")
    assert e.valid and est.resets == 0
    e = est.update(int(st[-1] + 1_000_000_000), f, r, "p")     # 1 s gap > max_gap_s
    assert not e.valid and est.resets == 1
    e = est.update(int(st[0]), f, r, "p")                      # backwards
    assert not e.valid and est.resets == 2
    with pytest.raises(InputShapeError):
        est.update(int(st[-1]), np.zeros((3, 3)), r)
    with pytest.raises(InputValueError):
        est.update(int(st[-1]), np.full((4, 3), np.nan), r)
    with pytest.raises(ParameterError):
        GeometricContactEstimator(hysteresis_speed_factor=0.5)


def test_keypoints_to_world_recovers_exact_positions(lift_sequence):
    X = lift_sequence["landmarks"][20] + np.array([0.5, 0.2, 0.0])
    T_cam_world = look_at([4.0, 1.0, 1.3], [0.5, 0.2, 0.9])
    Xc = transform_points(T_cam_world, X)
    rel = Xc - Xc[[23, 24]].mean(0)
    p = PersonKeypoints("abcde", project_points(X, K, T_cam_world), np.full(33, 0.9), rel)
    W = keypoints_to_world(p, K, invert_transform(T_cam_world))
    np.testing.assert_allclose(W, X, atol=1e-6)
    est = GeometricContactEstimator()
    e = est.update_from_keypoints(1, p, CameraIntrinsics(500, 500, 320, 240, 640, 480),
                                  invert_transform(T_cam_world))
    np.testing.assert_allclose(e.position_world_m, X[list(CONTACT_LANDMARKS)], atol=1e-6)


# ----------------------------------------------------------------------------- features
def _window(rng, T=WINDOW):
    uv = np.array([320.0, 240.0]) + rng.normal(0, 60, (T, 33, 2))
    return uv, np.full((T, 33), 0.9)


def test_features_invariances():
    rng = np.random.default_rng(0)
    uv, c = _window(rng)
    f = keypoint_window_features(uv, c, K)
    assert f.shape == (FEATURE_CHANNELS, WINDOW)
    # translation of the whole window in the image: root-relative -> unchanged
    np.testing.assert_allclose(keypoint_window_features(uv + [40.0, -25.0], c, K), f, atol=1e-9)
    # a different focal length at the same canonical coordinates (person further away, zoomed)
    K2 = K.copy()
    K2[0, 0] = K2[1, 1] = 900.0
    uv2 = (uv - K[:2, 2]) * 900.0 / 500.0 + K[:2, 2]
    np.testing.assert_allclose(keypoint_window_features(uv2, c, K2), f, atol=1e-9)
    # uniform scaling about the hips (distance to the camera) -> unchanged thanks to the torso scale
    hip = uv[-1, [23, 24]].mean(0)
    np.testing.assert_allclose(keypoint_window_features(hip + 0.5 * (uv - hip), c, K), f, atol=1e-9)
    # root motion inside the window is kept (the motion-state cue)
    moved = uv.copy()
    moved[:3] += [30.0, 0.0]
    assert not np.allclose(keypoint_window_features(moved, c, K), f)


def test_features_global_channels_track_root_and_size():
    rng = np.random.default_rng(3)
    base = np.array([320.0, 240.0]) + rng.normal(0, 60, (33, 2))
    hip = base[[23, 24]].mean(0)
    grow = np.linspace(0.8, 1.0, WINDOW)                 # approaching the camera: 25 % larger
    shift = np.linspace(-30.0, 0.0, WINDOW)              # and moving right by 30 px
    uv = np.stack([hip + g * (base - hip) + [d, 0.0] for g, d in zip(grow, shift)])
    f = keypoint_window_features(uv, np.full((WINDOW, 33), 0.9), K)
    np.testing.assert_allclose(f[-1], np.log(grow), atol=1e-9)          # log size ratio
    torso = np.linalg.norm(base[[11, 12]].mean(0) - hip) / K[0, 0]
    np.testing.assert_allclose(f[-3], shift / K[0, 0] / torso, atol=1e-9)  # hip x track
    np.testing.assert_allclose(f[-2], 0.0, atol=1e-9)


def test_features_drop_low_confidence_and_bad_shapes():
    rng = np.random.default_rng(1)
    uv, c = _window(rng)
    c[2, 5] = 0.0
    uv[3, 7] = np.nan
    f = keypoint_window_features(uv, c, K)
    assert np.all(np.isfinite(f))
    assert f[5, 2] == 0 and f[33 + 5, 2] == 0 and f[66 + 5, 2] == 0
    assert f[7, 3] == 0 and f[66 + 7, 3] == 0
    c_all = np.zeros_like(c)
    assert np.all(keypoint_window_features(uv, c_all, K) == 0)
    with pytest.raises(InputShapeError):
        keypoint_window_features(uv[:, :30], c[:, :30], K)
    with pytest.raises(InputShapeError):
        keypoint_window_features(uv, c[:, :30], K)


# ----------------------------------------------------------------------------- CNN
def test_cnn_gradient_check():
    rng = np.random.default_rng(2)
    m = ContactCNN.init(12, 6, WINDOW, seed=3)
    m.mean, m.inv_std = rng.normal(size=12), rng.uniform(0.5, 2.0, 12)
    x = rng.normal(size=(9, 12, WINDOW))
    y = (rng.random((9, 5)) > 0.5).astype(float)
    assert gradient_check(m, x, y) < 1e-5


def test_cnn_training_is_deterministic_and_learns():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(600, 4, WINDOW))
    # labels depend on the temporal slope of channel 0 and the level of channel 3
    y = np.c_[np.repeat((x[:, 0, -1] - x[:, 0, 0] > 0)[:, None], 4, 1), x[:, 3].mean(1) > 0].astype(float)
    cfg = dict(epochs=25, batch_size=32, lr=1e-2, lr_decay=0.97, hidden=8, seed=7)
    a, b = train(x, y, TrainConfig(**cfg)), train(x, y, TrainConfig(**cfg))
    for p in ContactCNN.PARAMS:
        np.testing.assert_array_equal(getattr(a, p), getattr(b, p))
    acc = ((a.predict(x) > 0.5) == (y > 0.5)).mean()
    assert acc > 0.95
    c = train(x, y, TrainConfig(epochs=1, batch_size=32, hidden=8, seed=8))
    assert not np.array_equal(a.w1, c.w1)
    with pytest.raises(InputShapeError):
        train(x, y[:, :3], TrainConfig(epochs=1))


def _export(tmp_path, seed=5):
    rng = np.random.default_rng(seed)
    m = ContactCNN.init(FEATURE_CHANNELS, 16, WINDOW, seed=seed)
    m.mean, m.inv_std = rng.normal(0, 0.1, FEATURE_CHANNELS), rng.uniform(0.5, 2, FEATURE_CHANNELS)
    m.b3 = rng.normal(0, 1, 5)
    path = m.export_onnx(tmp_path / "cnn.onnx", {"seed": str(seed)})
    return m, path


def test_onnx_export_matches_numpy(tmp_path):
    import onnxruntime as ort
    m, path = _export(tmp_path)
    x = np.random.default_rng(6).normal(size=(17, FEATURE_CHANNELS, WINDOW))
    s = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    p = s.run(None, {"features": x.astype(np.float32)})[0]
    assert np.max(np.abs(p - m.predict(x))) < 1e-5
    back = ContactCNN.from_onnx(path)
    assert np.max(np.abs(back.predict(x) - m.predict(x))) < 1e-5
    with pytest.raises(InputShapeError):
        m.predict(x[:, :, :5])


# ----------------------------------------------------------------------------- learned estimator
#: a fixed made-up pose [px] the test streams jitter around (landmarks redrawn at random every
#: frame would be another person every frame, body_jumped)
POSE_PX = np.random.default_rng(100).normal(0, 50, (33, 2))


def _person(uv, c, pid="abcde"):
    return PersonKeypoints(pid, uv, c, np.zeros((33, 3)))


def test_learned_estimator_window_padding_and_reset(tmp_path):
    m, path = _export(tmp_path)
    est = LearnedContactEstimator(str(path), max_gap_s=0.2)
    rng = np.random.default_rng(7)
    T = 12
    uv = np.array([320.0, 240.0]) + POSE_PX + rng.normal(0, 3, (T, 33, 2)) + np.linspace(0, 40, T)[:, None, None]
    c = rng.uniform(0.3, 1.0, (T, 33))
    expected = m.predict(sequence_features(uv, c, K))
    st = _stamps(T)
    for k in range(T):
        e = est.update(int(st[k]), _person(uv[k], c[k]), K)
        np.testing.assert_allclose(e.prob, expected[k, :4], atol=1e-5)
        assert e.stationary_prob == pytest.approx(expected[k, 4], abs=1e-5)
        assert e.valid == (k >= WINDOW - 1)
        np.testing.assert_array_equal(e.contact, expected[k, :4] > 0.5)
    # a gap: the window restarts, so the output equals a fresh start on that frame
    e = est.update(int(st[-1] + 500_000_000), _person(uv[3], c[3]), K)
    assert est.resets == 1 and not e.valid
    np.testing.assert_allclose(e.prob, m.predict(sequence_features(uv[3:4], c[3:4], K))[0, :4], atol=1e-5)
    # a single frame stamped far ahead (a driver's clock glitch), then the timeline goes on:
    # the interrupted window resumes, the estimate is the one without the glitch
    est2 = LearnedContactEstimator(str(path), max_gap_s=0.2)
    for k in range(WINDOW):
        est2.update(int(st[k]), _person(uv[k], c[k]), K)
    glitch = est2.update(int(st[WINDOW - 1] + 3600 * 10**9), _person(uv[WINDOW], c[WINDOW]), K)
    assert not glitch.valid and est2.resets == 1
    e = est2.update(int(st[WINDOW]), _person(uv[WINDOW], c[WINDOW]), K)
    assert e.valid and est2.resumed == 1
    np.testing.assert_allclose(e.prob, expected[WINDOW, :4], atol=1e-5)
    # one frame out of order (older than the last): the same
    old = est2.update(int(st[WINDOW] - 10_000_000), _person(uv[2], c[2]), K)
    assert not old.valid and est2.resets == 2
    e = est2.update(int(st[WINDOW + 1]), _person(uv[WINDOW + 1], c[WINDOW + 1]), K)
    assert e.valid and est2.resumed == 2
    np.testing.assert_allclose(e.prob, expected[WINDOW + 1, :4], atol=1e-5)
    # persons are independent; a frame with two persons batches them
    both = est.update_frame(int(st[-1] + 600_000_000), [_person(uv[0], c[0]), _person(uv[1], c[1], "fghij")], K)
    assert [b.person_id for b in both] == ["abcde", "fghij"]
    np.testing.assert_allclose(both[1].prob, m.predict(sequence_features(uv[1:2], c[1:2], K))[0, :4], atol=1e-5)


def test_resampled_window_samples_the_trained_spacing():
    """The window's 7 samples are 1/30 s apart back from the latest frame whatever the
    input rate: every other frame at 60 fps, linear interpolation between frames at 15 fps,
    the usable one of two frames where a landmark is lost in the other."""
    spacing = int(round(1e9 / 30.0))
    rng = np.random.default_rng(11)
    uv0, vel = rng.uniform(100, 500, (33, 2)), rng.normal(0, 200, (33, 2))  # [px], [px/s]

    def frames(fps, n):
        st = 1_000_000_000 + (np.arange(n) * 1e9 / fps).astype(np.int64)
        return st, [uv0 + vel * (t - st[0]) * 1e-9 for t in st], [np.full(33, 0.9) for _ in st]

    st, uv, c = frames(60.0, 20)
    w_uv, w_c, covered = resampled_window(st, uv, c, spacing, 0.1, spacing // 10)
    assert covered
    np.testing.assert_array_equal(w_uv, np.stack(uv[-13::2]))           # frames 7, 9, ..., 19
    st, uv, c = frames(15.0, 6)
    w_uv, w_c, covered = resampled_window(st, uv, c, spacing, 0.1, spacing // 10)
    taus = (st[-1] - spacing * np.arange(WINDOW - 1, -1, -1) - st[0]) * 1e-9
    np.testing.assert_allclose(w_uv, uv0 + vel * taus[:, None, None], atol=1e-9)  # on the line
    c[-2] = np.where(np.arange(33) == 5, 0.0, 0.9)                       # landmark 5 lost one frame
    w_uv, w_c, _ = resampled_window(st, uv, c, spacing, 0.1, spacing // 10)
    np.testing.assert_array_equal(w_uv[-2, 5], uv[-1][5])                # the usable neighbour's
    assert w_c[-2, 5] == 0.9 and w_c[-2, 4] == pytest.approx(0.9)
    _, _, covered = resampled_window(st[-2:], uv[-2:], c[-2:], spacing, 0.1, spacing // 10)
    assert not covered                                                   # 67 ms of history < 200 ms


def test_learned_estimator_at_60fps_sees_the_30fps_window(tmp_path):
    """At 60 fps the resampled estimator's window is every other frame: its estimate on
    the even frames equals the estimator fed the 30-fps stream; ``resample=False`` feeds
    the last 7 frames (100 ms) instead."""
    m, path = _export(tmp_path)
    rng = np.random.default_rng(12)
    T = 30
    uv = np.array([320.0, 240.0]) + POSE_PX + rng.normal(0, 3, (T, 33, 2)) + np.linspace(0, 40, T)[:, None, None]
    c = rng.uniform(0.3, 1.0, (T, 33))
    st = 1_000_000_000 + (np.arange(T) * 1e9 / 60.0).astype(np.int64)
    fast, slow = LearnedContactEstimator(str(path)), LearnedContactEstimator(str(path))
    raw = LearnedContactEstimator(str(path), resample=False)
    assert fast.trained_fps == 30.0 and fast.resample and not raw.resample
    raw_expected = m.predict(sequence_features(uv, c, K))
    for k in range(T):
        e = fast.update(int(st[k]), _person(uv[k], c[k]), K)
        assert e.valid == (k >= 2 * (WINDOW - 1))                        # 200 ms of history
        if k % 2 == 0:
            e30 = slow.update(int(st[k]), _person(uv[k], c[k]), K)
            np.testing.assert_allclose(e.prob, e30.prob, atol=1e-6)
        r = raw.update(int(st[k]), _person(uv[k], c[k]), K)
        np.testing.assert_allclose(r.prob, raw_expected[k, :4], atol=1e-5)
        assert r.valid == (k >= WINDOW - 1)
    with pytest.raises(ParameterError, match="resample"):
        LearnedContactEstimator(str(path), resample="yes")


def test_an_id_swap_does_not_mix_two_persons_in_a_window(tmp_path):
    """Another person's keypoints under this id for 3 frames (a tracker's id swap), then the
    person again: the window restarts on the other person (counted ``jumps``) and, once the
    person is back within max_gap_s, resumes its own frames - the estimate then is the one
    of the person's frames alone."""
    _, path = _export(tmp_path)
    rng = np.random.default_rng(13)
    T = 12
    a = np.array([320.0, 240.0]) + POSE_PX + rng.normal(0, 3, (T, 33, 2))
    b = a + [260.0, 0.0]                                   # another person 260 px to the right
    c = np.full((T, 33), 0.9)
    st = _stamps(T)
    swapped = (8, 9, 10)
    est = LearnedContactEstimator(str(path))
    for k in range(T):
        e = est.update(int(st[k]), _person(b[k] if k in swapped else a[k], c[k]), K)
        assert e.valid == (k >= WINDOW - 1 and k not in swapped)
    assert est.jumps == 1 and est.resets == 1 and est.resumed == 1
    ref = LearnedContactEstimator(str(path))
    for k in [i for i in range(T) if i not in swapped]:
        r = ref.update(int(st[k]), _person(a[k], c[k]), K)
    np.testing.assert_allclose(e.prob, r.prob, atol=1e-6)
    # the rule itself: a move of more than a body size (more with time and no velocity), or
    # a size change over 1.5 x
    ra, rb = torso_reference(a[0], c[0]), torso_reference(b[0], c[0])
    assert body_jumped(ra, rb, 1 / 30) and not body_jumped(ra, torso_reference(a[1], c[1]), 1 / 30)
    assert not body_jumped(ra, rb, 1.0)                     # 1 s later it may be there
    assert body_jumped(ra, rb, 1.0, velocity_px_s=np.zeros(2))  # ... unless it stood still
    assert body_jumped(ra, torso_reference(320.0 + 1.6 * (a[0] - 320.0), c[0]), 1 / 30)
    hidden = c[0].copy()
    hidden[[11, 12]] = 0.0                                  # no shoulders: nothing to compare
    assert torso_reference(b[0], hidden) is None and not body_jumped(ra, None, 1 / 30)


def test_the_id_swap_rule_passes_fast_motion_and_sees_through_an_occluded_frame(tmp_path):
    """A jog across the image at 10 fps (1.1 body sizes per frame) is one person; a swap
    whose first frame hides the torso is caught at the next frame with a torso (compared
    with the last sighting, not the last frame)."""
    _, path = _export(tmp_path)
    rng = np.random.default_rng(14)
    size = torso_reference(320.0 + POSE_PX, np.full(33, 0.9))[1]
    est = LearnedContactEstimator(str(path))
    for k in range(12):
        uv = np.array([80.0, 240.0]) + POSE_PX + [1.1 * size * k, 0.0] + rng.normal(0, 2, (33, 2))
        est.update(1_000_000_000 + k * 100_000_000, _person(uv, np.full(33, 0.9)), K)
    assert est.jumps == 0 and est.resets == 0
    est = LearnedContactEstimator(str(path))
    c = np.full(33, 0.9)
    st = _stamps(12)
    for k in range(12):
        uv = np.array([200.0, 240.0]) + POSE_PX + rng.normal(0, 2, (33, 2)) + ([300.0, 0.0] if k >= 8 else 0.0)
        ck = c.copy()
        if k == 8:
            ck[[11, 12]] = 0.0                              # the swap's first frame: no shoulders
        est.update(int(st[k]), _person(uv, ck), K)
    assert est.jumps == 1


def test_learned_estimator_without_evidence_is_not_valid(tmp_path):
    # a person with no usable landmark (all NaN, or all below min_confidence): valid False
    # (the pipeline then uses the geometric rule); absurd pixels are refused by validation
    _, path = _export(tmp_path)
    est = LearnedContactEstimator(str(path))
    rng = np.random.default_rng(9)
    uv, c = np.array([320.0, 240.0]) + rng.normal(0, 50, (33, 2)), np.full(33, 0.9)
    st = _stamps(3 * WINDOW)
    for k in range(WINDOW):
        assert est.update(int(st[k]), _person(uv, c), K).valid == (k == WINDOW - 1)
    e = est.update(int(st[WINDOW]), _person(np.full((33, 2), np.nan), np.zeros(33)), K)
    assert not e.valid
    e = est.update(int(st[WINDOW + 1]), _person(uv, np.full(33, 0.05)), K)   # below min_confidence
    assert not e.valid
    with pytest.raises(InputValueError, match="uv_px"):    # absurd pixels: refused, not in the window
        est.update(int(st[WINDOW + 2]), _person(uv * 1e300, c), K)
    assert est.update(int(st[WINDOW + 3]), _person(uv, c), K).valid


def test_learned_estimator_bad_configuration(tmp_path):
    with pytest.raises(ModelNotFoundError):
        LearnedContactEstimator(str(tmp_path / "missing.onnx"))
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ModelNotFoundError):
        LearnedContactEstimator(str(junk))
    small = ContactCNN.init(10, 4, WINDOW).export_onnx(tmp_path / "small.onnx")
    with pytest.raises(ModelNotFoundError, match="expected input"):
        LearnedContactEstimator(str(small))
    _, path = _export(tmp_path)
    with pytest.raises(ParameterError):
        LearnedContactEstimator(str(path), contact_threshold=1.5)
    est = LearnedContactEstimator(str(path))
    rng = np.random.default_rng(8)
    with pytest.raises(InputShapeError):
        est.update(1, PersonKeypoints("abcde", rng.normal(size=(30, 2)), np.ones(30), np.zeros((30, 3))), K)
    with pytest.raises(InputValueError):
        est.update(1, _person(rng.normal(size=(33, 2)), np.full(33, 2.0)), K)


def test_packaged_model_and_metadata():
    """The committed artefact: loads, has the documented interface, matches its numpy weights."""
    if not DEFAULT_MODEL.is_file():
        pytest.fail(f"packaged contact model missing: {DEFAULT_MODEL} (python -m bench.train_contacts)")
    meta = load_model_metadata()
    assert meta["window"] == WINDOW and meta["outputs"][:4] == ["l_heel", "l_forefoot", "r_heel", "r_forefoot"]
    assert "sidestep" in meta["split"]["held_out_families"] and meta["seed"] == 0
    # trained on MuJoCo sim seeds 1.. only (seed 0: physics / scenarios benchmarks; 1000+: contacts benchmark)
    assert meta["split"]["train_sim_seeds"].startswith("1..") and meta["split"]["train_sim_scenarios"]
    json.dumps(meta)
    est = LearnedContactEstimator()
    m = ContactCNN.from_onnx(DEFAULT_MODEL)
    x = np.random.default_rng(9).normal(size=(5, FEATURE_CHANNELS, WINDOW))
    p = est.session.run(None, {est.input_name: x.astype(np.float32)})[0]
    assert np.max(np.abs(p - m.predict(x))) < 1e-5
    assert m.num_parameters == meta["parameters"]


@pytest.mark.parametrize("roll_deg", [90.0, 180.0, -35.0])
def test_learned_contacts_of_a_rolled_camera_equal_the_upright_ones(roll_deg):
    """A camera rolled about its optical axis (portrait, upside down) with its pose given:
    the packaged CNN, trained on upright views, sees the same window as the upright camera's
    (the keypoints are turned upright); without the pose a 180 deg roll looked like no
    contact at all (a standing person: probabilities near 0 instead of 1)."""
    import math
    from bench.monocular import Camera, CameraRig, MonocularErrorModel, kinematic_record, make_intrinsics
    from mocap_nodes.core.contacts import upright_rotation
    body = build_body(1.70, 70.0, "rollc")
    rec = kinematic_record(np.tile(body.neutral_q(), (12, 1)), 30.0, body, person_id="rollc")
    up_cam = CameraRig.for_record(rec)["frontal"]
    a = math.radians(roll_deg)
    R_roll = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
    T_roll = np.eye(4)
    T_roll[:3, :3] = R_roll
    portrait = abs(roll_deg) == 90.0
    intr = make_intrinsics(480, 640, 2 * math.degrees(math.atan(240 / up_cam.intrinsics.fx))) if portrait \
        else up_cam.intrinsics
    rolled = Camera("rolled", intr, T_roll @ up_cam.T_cam_world)
    assert upright_rotation(up_cam.T_world_cam) is None and upright_rotation(rolled.T_world_cam) is not None
    stamps = 10**18 + np.arange(12) * 33_333_333
    frames = {name: MonocularErrorModel.zero().apply(rec, cam, seed=0).keypoint_frames(stamps, person_id="rollc")
              for name, cam in (("up", up_cam), ("rolled", rolled))}
    est = {k: LearnedContactEstimator() for k in ("up", "rolled", "rolled_blind")}
    for k in range(12):
        e_up = est["up"].update_frame(int(stamps[k]), frames["up"][k].persons, up_cam.intrinsics, up_cam.T_world_cam)[0]
        e_r = est["rolled"].update_frame(int(stamps[k]), frames["rolled"][k].persons, rolled.intrinsics,
                                         rolled.T_world_cam)[0]
        e_b = est["rolled_blind"].update_frame(int(stamps[k]), frames["rolled"][k].persons, rolled.intrinsics)[0]
        np.testing.assert_allclose(e_r.prob, e_up.prob, atol=1e-4)
    assert e_up.valid and e_up.contact.all()            # standing on both feet
    if roll_deg == 180.0:
        assert np.max(np.abs(e_b.prob - e_up.prob)) > 0.3  # what the pose now prevents
