"""Unit tests of mocap_nodes.core.kinematic_fit on synthetic keypoints.

Keypoints are generated from known configurations by pinocchio forward kinematics of the
same body model and projected through a known camera (``look_at``), so a correct fit must
recover the landmark positions and the root.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from mocap_nodes.core.body_model import build_body
from mocap_nodes.core.camera import invert_transform, look_at, project_points, transform_points
from mocap_nodes.core.errors import InputShapeError, InputValueError, ParameterError, StampError
from mocap_nodes.core.kinematic_fit import FitParams, KinematicFitter
from mocap_nodes.core.types import CameraIntrinsics, PersonKeypoints

INTR = CameraIntrinsics(1000.0, 1000.0, 640.0, 360.0, 1280, 720)
T_CW = look_at([4.0, 0.5, 1.3], [0.0, 0.0, 0.9])
T_WC = invert_transform(T_CW)
L_WRIST = 15


@pytest.fixture(scope="module")
def body():
    return build_body(1.75, 72.0, "abcde")


@pytest.fixture(scope="module")
def helper(body):
    """An unfiltered fitter used only for its forward kinematics, plus the joint limits."""
    f = KinematicFitter(body, FitParams(filter_enabled=False))
    return f


def _random_q(body, helper, rng, spread=0.4):
    q = body.neutral_q()
    lo, hi = helper._lo[7:], helper._hi[7:]
    q[7:] = np.clip(rng.normal(0.0, spread, 35), 0.8 * lo, 0.8 * hi)
    yaw = rng.uniform(-math.pi, math.pi)
    q[3:7] = [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]
    q[:2] = rng.normal(0.0, 0.3, 2)
    return q


def _keypoints(helper, q, scale=1.0, conf=None):
    """PersonKeypoints of configuration q: exact pixels and hip-centred camera-axes 3D."""
    P = helper.landmarks_world(q)
    uv = project_points(P, INTR.K, T_CW)
    Xc = transform_points(T_CW, P)
    rel = (Xc - 0.5 * (Xc[23] + Xc[24])) * scale
    c = np.ones(33) if conf is None else conf
    return PersonKeypoints("abcde", uv, c, rel), P


def _sequence(body, helper, n=20, fps=30.0):
    """A smooth motion: oscillating limbs, translating and turning root."""
    rng = np.random.default_rng(11)
    phase = rng.uniform(0, 2 * math.pi, 35)
    amp = np.full(35, 0.15)
    lo, hi = helper._lo[7:], helper._hi[7:]
    out = []
    for k in range(n):
        t = k / fps
        q = body.neutral_q()
        q[7:] = np.clip(0.2 + amp * np.sin(2 * math.pi * 0.8 * t + phase), lo + 0.01, hi - 0.01)
        q[0], q[1] = 0.4 * math.sin(0.5 * t), 0.1 * t
        yaw = 0.3 * t
        q[3:7] = [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]
        out.append((t, q))
    return out


def _err(helper, q_fit, P_true):
    return float(np.linalg.norm(helper.landmarks_world(q_fit) - P_true, axis=1).mean())


# ---------------------------------------------------------------- accuracy
@pytest.mark.parametrize("seed", [0, 2, 3])
def test_noise_free_single_frame_recovers_pose(body, helper, seed):
    q = _random_q(body, helper, np.random.default_rng(seed))
    kp, P = _keypoints(helper, q)
    f = KinematicFitter(body, FitParams(filter_enabled=False))
    r = f.fit(kp, INTR, T_WC, 0.0)
    assert r.valid and r.reinitialised
    assert _err(helper, r.q, P) < 0.005           # landmarks < 5 mm
    assert np.linalg.norm(r.q[:3] - q[:3]) < 0.01  # root < 1 cm
    assert r.mean_reproj_px < 0.5
    np.testing.assert_array_equal(r.q, r.q_raw)    # filter disabled


def test_warm_started_tracking_is_accurate_with_few_iterations(body, helper):
    f = KinematicFitter(body, FitParams(filter_enabled=False))  # default: 2 iterations
    errs = []
    for t, q in _sequence(body, helper):
        kp, P = _keypoints(helper, q)
        r = f.fit(kp, INTR, T_WC, t)
        assert r.valid
        errs.append(_err(helper, r.q, P))
        if t > 0:
            assert r.iterations <= f.params.iterations and not r.reinitialised
    assert max(errs) < 0.005


def test_scale_biased_3d_input_is_calibrated_by_height(body, helper):
    """3D input 25 % too large: the calibrated scale (from the height-scaled model bones)
    undoes it, and the fit is as accurate as with unbiased input."""
    f = KinematicFitter(body, FitParams(filter_enabled=False, calibration_frames=5))
    for t, q in _sequence(body, helper, n=8):
        kp, P = _keypoints(helper, q, scale=1.25)
        r = f.fit(kp, INTR, T_WC, t)
    assert f.calibration.done and f.calibration.frames_used == 5
    assert f.calibration.scale == pytest.approx(1 / 1.25, rel=1e-3)
    assert r.input_scale == pytest.approx(1 / 1.25, rel=1e-3)
    assert _err(helper, r.q, P) < 0.005
    assert np.linalg.norm(r.q[:3] - q[:3]) < 0.01


def test_wrong_fixed_scale_still_gets_depth_from_2d_and_height(body, helper):
    """With a wrong fixed input scale (no calibration) the naive reprojection root is ~25 %
    off in depth; the fit's 2D term with the metric (height-scaled) model removes most of it."""
    q = _sequence(body, helper, n=1)[0][1]
    kp, P = _keypoints(helper, q, scale=1.25)
    f = KinematicFitter(body, FitParams(filter_enabled=False, input_scale=1.0))
    r = f.fit(kp, INTR, T_WC, 0.0)
    naive = f._initial_q(f._frame(kp.xyz_rel_cam_m, kp.uv_px, kp.confidence,
                                  np.ones(33, bool), INTR.K, T_WC))
    e_naive = np.linalg.norm(naive[:3] - q[:3])
    assert e_naive > 0.5
    assert np.linalg.norm(r.q[:3] - q[:3]) < 0.25 * e_naive
    assert r.input_scale == 1.0 and f.calibration.done


def test_joint_limits_are_respected(body, helper):
    q = _sequence(body, helper, n=1)[0][1]
    m = helper.model
    iq = {n: m.joints[m.getJointId(body.name(n))].idx_q
          for n in ("l_knee_flexion", "r_elbow_flexion", "l_hip_abduction")}
    q[iq["l_knee_flexion"]] = -0.6      # hyperextended knee (limit -5 deg)
    q[iq["r_elbow_flexion"]] = -0.5     # hyperextended elbow (limit -5 deg)
    q[iq["l_hip_abduction"]] = 1.3      # beyond the 50 deg limit
    kp, _ = _keypoints(helper, q)
    r = KinematicFitter(body, FitParams(filter_enabled=False)).fit(kp, INTR, T_WC, 0.0)
    lo, hi = helper._lo[7:], helper._hi[7:]
    assert np.all(r.q[7:] >= lo - 1e-12) and np.all(r.q[7:] <= hi + 1e-12)
    assert r.q[iq["l_knee_flexion"]] == pytest.approx(lo[iq["l_knee_flexion"] - 7], abs=0.02)
    free = KinematicFitter(body, FitParams(filter_enabled=False, respect_joint_limits=False))
    rf = free.fit(kp, INTR, T_WC, 0.0)
    viol = np.maximum(lo - rf.q[7:], rf.q[7:] - hi)
    assert viol.max() > 0.1  # without the limits the same data leads outside them


def _fit_with_outlier(body, helper, conf_value):
    q = _sequence(body, helper, n=1)[0][1]
    kp, _ = _keypoints(helper, q)
    kp.uv_px[L_WRIST] += [300.0, -200.0]
    kp.xyz_rel_cam_m[L_WRIST] += [0.5, -0.6, 0.4]
    kp.confidence[L_WRIST] = conf_value
    return KinematicFitter(body, FitParams(filter_enabled=False)).fit(kp, INTR, T_WC, 0.0)


def test_zero_confidence_outlier_does_not_move_the_result(body, helper):
    q = _sequence(body, helper, n=1)[0][1]
    kp, P = _keypoints(helper, q)
    kp.confidence[L_WRIST] = 0.0          # same landmark dropped, but with its true value
    clean = KinematicFitter(body, FitParams(filter_enabled=False)).fit(kp, INTR, T_WC, 0.0)
    r0 = _fit_with_outlier(body, helper, 0.0)
    np.testing.assert_allclose(r0.q, clean.q, atol=1e-12)   # the wild value has no influence
    assert _err(helper, r0.q, P) < 0.005
    r1 = _fit_with_outlier(body, helper, 1.0)
    r_low = _fit_with_outlier(body, helper, 0.35)
    d1 = np.linalg.norm(helper.landmarks_world(r1.q)[L_WRIST] - P[L_WRIST])
    d_low = np.linalg.norm(helper.landmarks_world(r_low.q)[L_WRIST] - P[L_WRIST])
    assert d1 > 0.02            # a confident outlier does pull the wrist
    assert d_low < d1           # a low-confidence one pulls less
    assert r0.n_landmarks == 32 and r1.n_landmarks == 33


def test_residual_jacobian_matches_finite_differences(body, helper):
    rng = np.random.default_rng(7)
    q = _random_q(body, helper, rng, spread=0.3)
    kp, _ = _keypoints(helper, q)
    f = KinematicFitter(body, FitParams(filter_enabled=False))
    f.fit(kp, INTR, T_WC, 0.0)
    t, q2 = 1 / 30.0, q.copy()
    q2[0] += 0.01
    kp2, _ = _keypoints(helper, q2)
    f.fit(kp2, INTR, T_WC, t)            # two frames of history: smooth + depth terms active
    fr = f._frame(kp2.xyz_rel_cam_m * 1.01, kp2.uv_px + 3.0, kp2.confidence,
                  np.ones(33, bool), INTR.K, T_WC)
    f._stamp = t + 1 / 30.0
    q0 = pin.integrate(helper.model, q2, rng.normal(0, 0.05, helper.model.nv))
    f._prepare(fr, q0)
    assert fr.h_pred is not None and fr.h_prev is not None
    r, J = f._residual(fr, q0, True)
    eps = 1e-6
    Jn = np.empty_like(J)
    for k in range(helper.model.nv):
        dv = np.zeros(helper.model.nv)
        dv[k] = eps
        rp, _ = f._residual(fr, pin.integrate(helper.model, q0, dv), False)
        rm, _ = f._residual(fr, pin.integrate(helper.model, q0, -dv), False)
        Jn[:, k] = (rp - rm) / (2 * eps)
    np.testing.assert_allclose(J, Jn, atol=1e-5 * max(1.0, np.abs(Jn).max()))


# ---------------------------------------------------------------- state, filter, frames
def test_camera_pose_change_keeps_camera_frame_pose(body, helper):
    """Changing T_world_cam mid-sequence (e.g. a refined ground plane) moves the warm start
    with the camera: the camera-frame result equals that of a fitter whose world never moved."""
    seq = _sequence(body, helper, n=3)
    f = KinematicFitter(body, FitParams(filter_enabled=False))
    g = KinematicFitter(body, FitParams(filter_enabled=False))
    for t, q in seq[:2]:
        kp, _ = _keypoints(helper, q)
        f.fit(kp, INTR, T_WC, t)
        g.fit(kp, INTR, T_WC, t)
    T_shift = np.eye(4)
    T_shift[:3, :3] = pin.utils.rotate("z", 0.4)
    T_shift[:3, 3] = [1.0, -0.5, 0.02]
    t, q = seq[2]
    kp, P = _keypoints(helper, q)
    r = f.fit(kp, INTR, T_shift @ T_WC, t)
    rg = g.fit(kp, INTR, T_WC, t)
    assert r.valid and r.iterations <= 3 and not r.reinitialised
    P_f = transform_points(invert_transform(T_shift @ T_WC), f.landmarks_world(r.q))
    P_g = transform_points(T_CW, g.landmarks_world(rg.q))
    np.testing.assert_allclose(P_f, P_g, atol=1e-6)
    np.testing.assert_allclose(P_f, transform_points(T_CW, P), atol=0.01)


def test_filter_output_and_velocity(body, helper):
    f = KinematicFitter(body, FitParams(filter_enabled=True))
    g = KinematicFitter(body, FitParams(filter_enabled=False))
    prev = None
    for t, q in _sequence(body, helper, n=6):
        kp, _ = _keypoints(helper, q)
        r, rg = f.fit(kp, INTR, T_WC, t), g.fit(kp, INTR, T_WC, t)
        np.testing.assert_allclose(r.q_raw, rg.q, atol=1e-9)  # filter does not touch q_raw
        assert np.linalg.norm(r.q[3:7]) == pytest.approx(1.0)
        if prev is None:
            np.testing.assert_array_equal(r.qd, 0.0)
        else:
            np.testing.assert_allclose(
                r.qd, -pin.difference(helper.model, r.q, prev[1]) / (t - prev[0]), atol=1e-9)
        prev = (t, r.q)
    assert not np.allclose(r.q, r.q_raw)  # the moving pose lags behind the raw fit


# ---------------------------------------------------------------- bad inputs
def test_invalid_frames_hold_previous_state(body, helper):
    seq = _sequence(body, helper, n=4)
    f = KinematicFitter(body, FitParams())
    kp, _ = _keypoints(helper, seq[0][1], conf=np.zeros(33))
    r = f.fit(kp, INTR, T_WC, 0.0)
    assert not r.valid and np.all(np.isnan(r.q)) and not f.initialized  # nothing to hold yet
    kp, _ = _keypoints(helper, seq[1][1])
    good = f.fit(kp, INTR, T_WC, seq[1][0])
    assert good.valid
    kp, _ = _keypoints(helper, seq[2][1], conf=np.zeros(33))   # all-zero confidence
    r = f.fit(kp, INTR, T_WC, seq[2][0])
    assert not r.valid and math.isnan(r.cost) and r.n_landmarks == 0
    np.testing.assert_array_equal(r.q, good.q)
    np.testing.assert_array_equal(r.q_raw, good.q_raw)
    np.testing.assert_array_equal(r.qd, 0.0)
    kp, _ = _keypoints(helper, seq[3][1])
    kp.uv_px[:] = np.nan                                       # NaN keypoints
    r = f.fit(kp, INTR, T_WC, seq[3][0])
    assert not r.valid
    np.testing.assert_array_equal(r.q, good.q)


def test_long_gap_drops_root_priors(body, helper):
    """After a gap > max_gap_s the constant-velocity root prediction is not used (the
    person may have moved anywhere); within the gap, strong priors resist the same jump
    (with the jump rule off: it would take this jump as another person, below)."""
    seq = _sequence(body, helper, n=2)
    q = seq[1][1].copy()
    q[0] += 0.8                                  # the person is 0.8 m further along x
    kp_jump, _ = _keypoints(helper, q)
    errs = {}
    for gap in (1 / 30.0, 2.0):
        f = KinematicFitter(body, FitParams(filter_enabled=False, w_smooth=100.0,
                                            w_depth=100.0, reinit_reproj_px=1e3, jump_distance_m=None))
        for t, qs in seq:
            kp, _ = _keypoints(helper, qs)
            f.fit(kp, INTR, T_WC, t)
        r = f.fit(kp_jump, INTR, T_WC, seq[1][0] + gap)
        errs[gap] = np.linalg.norm(r.q[:3] - q[:3])
    assert errs[1 / 30.0] > 0.1                 # the priors hold the root back ...
    assert errs[2.0] < 0.02                     # ... but not across a long gap


@pytest.mark.parametrize("jump_m", [0.5, 1.0, 2.0])
def test_another_person_under_the_id_is_followed_at_once(body, helper, jump_m):
    """A tracker's id swap: the keypoints of a person jump_m to the side arrive under this
    id for 3 frames, then the first person's again. The output (filtered) follows each jump
    in its frame (before: a slide between the two over 3-4 frames), the frame says jumped,
    and a smooth motion never does."""
    seq = _sequence(body, helper, n=14)
    f = KinematicFitter(body)
    for k, (t, q) in enumerate(seq):
        other = k in (8, 9, 10)
        qs = q.copy()
        if other:
            qs[1] += jump_m
        kp, _ = _keypoints(helper, qs)
        r = f.fit(kp, INTR, T_WC, t)
        assert r.valid and r.jumped == (k in (8, 11))
        if k in (8, 11):
            assert r.reinitialised and np.linalg.norm(r.q[:3] - qs[:3]) < 0.03
            assert np.all(r.qd == 0.0)  # the output restarts: no velocity across the jump
    off = KinematicFitter(body, FitParams(jump_distance_m=None))
    for k, (t, q) in enumerate(seq[:9]):
        qs = q.copy()
        qs[1] += jump_m if k == 8 else 0.0
        r = off.fit(_keypoints(helper, qs)[0], INTR, T_WC, t)
    assert not r.jumped and np.linalg.norm(r.q[:3] - qs[:3]) > 0.1  # the filter slides


def test_a_jump_restarts_a_running_scale_calibration(body, helper):
    """Another person under the id while the input scale is still being calibrated (their
    3D landmarks 1.3x larger, 1 m to the side, frames 5-24): the calibration starts again at
    each jump, so the scale fixed at the end is the returning person's alone (before, the
    median over all 30 samples was the other person's, 1 / 1.3)."""
    seq = _sequence(body, helper, n=60)
    f = KinematicFitter(body)
    for k, (t, q) in enumerate(seq):
        other = 5 <= k < 25
        qs = q.copy()
        qs[1] += 1.0 if other else 0.0
        r = f.fit(_keypoints(helper, qs, scale=1.3 if other else 1.0)[0], INTR, T_WC, t)
        assert r.valid and r.jumped == (k in (5, 25))
        if k in (5, 25):  # restarted from the frame's bone-length ratio, no sample yet
            assert f.calibration.frames_used == 0
            assert f.calibration.scale == pytest.approx(1 / 1.3 if other else 1.0, rel=1e-3)
    assert f.calibration.done and abs(f.calibration.scale - 1.0) < 0.01
    done = KinematicFitter(body, FitParams(calibration_frames=5))
    for k, (t, q) in enumerate(seq[:8]):  # a finished calibration stays as it is
        r = done.fit(_keypoints(helper, q, scale=1.3 if k == 7 else 1.0)[0], INTR, T_WC, t)
    assert done.calibration.frames_used == 5 and abs(done.calibration.scale - 1.0) < 0.02


@pytest.mark.parametrize("fps, speed", [(30.0, 9.5), (15.0, 8.0), (10.0, 11.0)])
def test_a_fast_run_is_no_jump(body, helper, fps, speed):
    """A sprint past the camera (up to 1.1 m per frame at 10 fps) is followed as a motion:
    the step is compared with the constant-velocity prediction, not with the last root."""
    f = KinematicFitter(body)
    for k in range(int(0.6 * fps)):
        q = body.neutral_q()
        q[1] = -2.0 + speed * k / fps
        r = f.fit(_keypoints(helper, q)[0], INTR, T_WC, k / fps)
        assert r.valid and not r.jumped


def test_turning_around_triggers_reinitialisation(body, helper):
    """A warm start facing the wrong way (the person turned by 180 deg between frames) is
    detected by the residual checks and replaced by a fresh initialisation."""
    seq = _sequence(body, helper, n=2)
    f = KinematicFitter(body, FitParams(filter_enabled=False))
    kp, _ = _keypoints(helper, seq[0][1])
    f.fit(kp, INTR, T_WC, seq[0][0])
    q = seq[1][1].copy()
    turned = pin.XYZQUATToSE3(q[:7])
    turned.rotation = pin.utils.rotate("z", math.pi) @ turned.rotation
    q[:7] = pin.SE3ToXYZQUAT(turned)
    kp, P = _keypoints(helper, q)
    r = f.fit(kp, INTR, T_WC, seq[1][0])
    assert r.valid and r.reinitialised
    assert _err(helper, r.q, P) < 0.01


def test_some_nan_landmarks_are_treated_as_missing(body, helper):
    q = _sequence(body, helper, n=1)[0][1]
    kp, P = _keypoints(helper, q)
    kp.uv_px[[0, 5, 31]] = np.nan
    kp.xyz_rel_cam_m[[7, 19]] = np.nan
    r = KinematicFitter(body, FitParams(filter_enabled=False)).fit(kp, INTR, T_WC, 0.0)
    assert r.valid and r.n_landmarks == 28
    assert _err(helper, r.q, P) < 0.01


def test_dropped_hip_keeps_tracking(body, helper):
    """The input is centred on its (noisy) hips, but the fit compares shapes about the
    weighted centroid, so a dropped hip landmark (confidence 0, wild value) is harmless."""
    seq = _sequence(body, helper, n=3)
    f = KinematicFitter(body, FitParams(filter_enabled=False))
    for k, (t, q) in enumerate(seq):
        kp, P = _keypoints(helper, q)
        if k == 2:
            kp.confidence[23] = 0.0
            kp.xyz_rel_cam_m[23] += [0.3, 0.2, -0.4]
            kp.xyz_rel_cam_m -= 0.5 * np.array([0.3, 0.2, -0.4])  # re-centred on bad hips
        r = f.fit(kp, INTR, T_WC, t)
    assert r.valid and r.n_landmarks == 32
    assert _err(helper, r.q, P) < 0.005


def test_bad_shapes_values_and_stamps(body, helper):
    q = _sequence(body, helper, n=1)[0][1]
    kp, _ = _keypoints(helper, q)
    f = KinematicFitter(body)
    bad = PersonKeypoints("abcde", kp.uv_px[:30], kp.confidence, kp.xyz_rel_cam_m)
    with pytest.raises(InputShapeError):
        f.fit(bad, INTR, T_WC, 0.0)
    bad = PersonKeypoints("abcde", kp.uv_px, kp.confidence, kp.xyz_rel_cam_m[:, :2])
    with pytest.raises(InputShapeError):
        f.fit(bad, INTR, T_WC, 0.0)
    with pytest.raises(InputShapeError):
        f.fit(kp, np.eye(2), T_WC, 0.0)
    with pytest.raises(InputShapeError):
        f.fit(kp, INTR, T_WC[:3], 0.0)
    with pytest.raises(InputValueError):
        f.fit(kp, INTR, 2.0 * T_WC, 0.0)                # not a rigid transform
    bad = PersonKeypoints("abcde", kp.uv_px, kp.confidence * 2.0, kp.xyz_rel_cam_m)
    with pytest.raises(InputValueError):
        f.fit(bad, INTR, T_WC, 0.0)
    with pytest.raises(InputValueError):
        f.fit("not keypoints", INTR, T_WC, 0.0)
    with pytest.raises(InputShapeError):
        f.landmarks_world(np.zeros(41))
    assert f.fit(kp, INTR, T_WC, 1.0).valid
    with pytest.raises(StampError):
        f.fit(kp, INTR, T_WC, 1.0)
    with pytest.raises(StampError):
        f.fit(kp, INTR, T_WC, float("nan"))
    f.reset()
    assert f.fit(kp, INTR, T_WC, 0.5).valid             # reset accepts an earlier stamp


@pytest.mark.parametrize("bad", [dict(w_ik=0.0), dict(w_proj=-1.0), dict(w_smooth=float("nan")),
                                 dict(iterations=0), dict(first_frame_iterations=2.5),
                                 dict(confidence_threshold=1.0), dict(min_landmarks=2),
                                 dict(scale_bounds=(2.0, 1.0)), dict(input_scale=0.0),
                                 dict(one_euro_min_cutoff_hz=0.0), dict(lm_damping="x"),
                                 dict(max_gap_s=0.0), dict(reinit_ik_m=-1.0), dict(jump_distance_m=0.0),
                                 dict(jump_speed_mps=-1.0)])
def test_bad_params(body, bad):
    with pytest.raises(ParameterError):
        KinematicFitter(body, FitParams(**bad))


def test_batched_landmark_jacobians_match_pinocchio_frames(body):
    """The fitter's batched landmark / sole point positions and Jacobians equal pinocchio's
    per-frame ones."""
    fitter = KinematicFitter(body)
    rng = np.random.default_rng(11)
    q = body.neutral_q().copy()
    q[7:] += rng.normal(0.0, 0.3, len(q) - 7)
    q[:3] = [0.3, -0.2, 0.9]
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    P, J = fitter._landmarks_jac(q)
    model, data = fitter.model, fitter.model.createData()
    pin.computeJointJacobians(model, data, q)
    P_ref = np.array([pin.updateFramePlacement(model, data, f).translation for f in fitter._fids])
    J_ref = np.array([pin.getFrameJacobian(model, data, f, pin.LOCAL_WORLD_ALIGNED)[:3]
                      for f in fitter._fids])
    np.testing.assert_allclose(P, P_ref, atol=1e-12)
    np.testing.assert_allclose(J, J_ref, atol=1e-12)
    fitter._fk_cache = None
    np.testing.assert_allclose(fitter._landmarks(q), P_ref, atol=1e-12)
    # the sole contact points (E_floor rows, contact_points_world) by the same mechanism
    S_ref = np.array([pin.updateFramePlacement(model, data, f).translation for f in fitter._contact_fids])
    JS_ref = np.array([pin.getFrameJacobian(model, data, f, pin.LOCAL_WORLD_ALIGNED)[2]
                       for f in fitter._contact_fids])
    np.testing.assert_allclose(fitter.contact_points_world(q), S_ref, atol=1e-12)
    mask = np.array([True, False, True, True])
    fitter._landmarks_jac(q)
    h, JS = fitter._floor_heights(q, mask, jac=True)
    np.testing.assert_allclose(h, S_ref[mask, 2], atol=1e-12)
    np.testing.assert_allclose(JS, JS_ref[mask], atol=1e-12)


TRUE_PROPORTIONS = {"thigh": 1.08, "shank": 1.07, "upper_arm": 0.94, "forearm": 0.95, "trunk": 0.95,
                    "shoulder_width": 1.06, "hip_width": 0.93}


def _altered_keypoints(n=25, pixel_sigma=1.0):
    """Keypoints of a person with TRUE_PROPORTIONS (same stature as ``body``), 1 px noise."""
    truth = build_body(1.75, 72.0, "abcde", TRUE_PROPORTIONS)
    fk = KinematicFitter(truth, FitParams(filter_enabled=False))
    rng = np.random.default_rng(3)
    out = []
    for t, q in _sequence(truth, fk, n=n):
        kp, _ = _keypoints(fk, q)
        kp.uv_px[:] += rng.normal(0.0, pixel_sigma, kp.uv_px.shape)
        out.append((t, kp))
    return truth, out


def test_bone_lengths_are_calibrated_over_the_first_frames(body):
    truth, frames = _altered_keypoints()
    f = KinematicFitter(body, FitParams(filter_enabled=False, calibrate_bone_lengths=True,
                                        bone_calibration_frames=20))
    for t, kp in frames[:19]:
        assert f.fit(kp, INTR, T_WC, t).valid
        assert f.calibration.proportions is None  # not before bone_calibration_frames
    for t, kp in frames[19:]:
        f.fit(kp, INTR, T_WC, t)
    props = f.calibration.proportions
    assert set(props) == set(TRUE_PROPORTIONS) and min(f.calibration.bone_samples.values()) >= 8
    rebuilt = build_body(1.75, 72.0, "abcde", props)
    want, got = KinematicFitter(truth).proportion_lengths_m(), KinematicFitter(rebuilt).proportion_lengths_m()
    before = KinematicFitter(body).proportion_lengths_m()
    for seg in want:
        assert got[seg] == pytest.approx(want[seg], rel=0.03), seg
        assert abs(got[seg] / want[seg] - 1) < abs(before[seg] / want[seg] - 1), seg  # closer than de Leva
    # fixed afterwards: more frames change nothing
    f.fit(frames[-1][1], INTR, T_WC, frames[-1][0] + 1.0)
    assert f.calibration.proportions == props
    # the fit goes on with the rebuilt body and its state
    f.set_body(rebuilt)
    t, kp = frames[-1][0] + 2.0, frames[-1][1]
    r = f.fit(kp, INTR, T_WC, t)
    assert r.valid and not r.reinitialised and f.body is rebuilt


def test_bone_calibration_is_off_by_default_and_set_body_checks_its_argument(body):
    _, frames = _altered_keypoints(n=5)
    f = KinematicFitter(body, FitParams(filter_enabled=False, bone_calibration_frames=2))
    for t, kp in frames:
        f.fit(kp, INTR, T_WC, t)
    assert f.calibration.proportions is None
    with pytest.raises(ParameterError):
        f.set_body("not a body")


@pytest.mark.parametrize("bad", [dict(bone_ratio_bounds=(1.05, 1.2)), dict(bone_ratio_bounds=(0.5, 1.1)),
                                 dict(bone_ratio_bounds=(0.9,)), dict(bone_ratio_bounds=(0.9, 1.1, 1.2)),
                                 dict(scale_bounds=[0.9]), dict(scale_bounds="ab"), dict(bone_ratio_bounds=None),
                                 dict(bone_segments=("femur",)), dict(bone_segments="thigh"),
                                 dict(bone_calibration_frames=0), dict(bone_min_samples=0),
                                 dict(calibrate_bone_lengths="yes")])
def test_bad_bone_calibration_params(bad):
    with pytest.raises(ParameterError):
        FitParams(**bad).validated()


def test_bone_calibration_of_the_true_body_with_a_bent_spine(body, helper):
    """Noise-free keypoints of the fitted body itself, spine and limbs bent (``_sequence``):
    every rigid bone's factor is 1; the trunk, compared with the upright model, reads up to
    a few per cent short (the documented bias of a person bending during the calibration)."""
    f = KinematicFitter(body, FitParams(filter_enabled=False, calibrate_bone_lengths=True,
                                        bone_calibration_frames=20))
    for t, q in _sequence(body, helper, n=22):
        f.fit(_keypoints(helper, q)[0], INTR, T_WC, t)
    props = dict(f.calibration.proportions)
    trunk = props.pop("trunk")
    assert all(abs(v - 1.0) < 0.005 for v in props.values()), props
    assert 0.96 < trunk < 1.0


def test_bone_calibration_of_chosen_segments_only(body):
    """bone_segments: only those are measured; the others keep factor 1 (e.g. the segments a
    keypoint model's hip landmarks would bias)."""
    _, frames = _altered_keypoints()
    f = KinematicFitter(body, FitParams(filter_enabled=False, calibrate_bone_lengths=True, bone_calibration_frames=20,
                                        bone_segments=("upper_arm", "forearm", "shank")))
    for t, kp in frames[:21]:
        f.fit(kp, INTR, T_WC, t)
    props, n = f.calibration.proportions, f.calibration.bone_samples
    assert props["thigh"] == props["trunk"] == props["hip_width"] == 1.0 and n["thigh"] == 0
    assert props["shank"] > 1.03 and props["upper_arm"] < 0.97 and n["shank"] >= 8
