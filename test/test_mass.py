"""Mass cue estimators (mocap_nodes.core.mass) and hand state (mocap_nodes.core.mass_hands)."""
import math

import numpy as np
import pytest

from mocap_nodes.core.body_model import G
from mocap_nodes.core.errors import InputShapeError, InputValueError, ParameterError, StampError
from mocap_nodes.core.mass import (MassEstimator, MassFrame, MassParams, MassPosterior, CueEstimate,
                                   cop_reference, dynamic_balance_cue, grf_load_cue, hold_mask, kinematic_cue,
                                   kinematic_features, lift_mask, mass_class, static_balance_cue, static_mask)
from mocap_nodes.core.mass_hands import HAND_LANDMARKS, HandObjectTracker, HandParams, palm_points

MB = 70.0
FOOT = np.array([[-0.05, -0.15], [0.20, -0.15], [0.20, 0.15], [-0.05, 0.15]])  # BoS [m], centroid x 0.075


def hold_frames(m_obj, n=60, fps=30.0, x_obj=(0.45, -0.1, 1.2), cop=(0.075, 0.0), hands=(False, True),
                with_cop=True, with_grf=True, rng=None):
    """Static hold satisfying the moment and force balance exactly (optionally noisy)."""
    p = np.array(cop)
    x = np.array(x_obj)
    c_xy = p - m_obj / MB * (x[:2] - p)            # m_b (c - p) + m (x - p) = 0
    frames = []
    for k in range(n):
        c = np.array([c_xy[0], c_xy[1], 1.0])
        xo = x.copy()
        if rng is not None:
            c[:2] += rng.normal(0, 0.002, 2)
            xo[:2] += rng.normal(0, 0.002, 2)
        frames.append(MassFrame(k / fps, c, xo, FOOT, np.array(hands),
                                np.array([p[0], p[1], 0.0]) if with_cop else None,
                                (MB + m_obj) * G if with_grf else None))
    return frames


@pytest.mark.parametrize("m_obj", [0.2, 2.0, 5.0, 12.0])
def test_static_balance_measured_cop_recovers_mass(m_obj):
    cue = static_balance_cue(hold_frames(m_obj), MB, MassParams())
    assert cue.mass_kg == pytest.approx(m_obj, abs=1e-9)
    assert cue.note == "measured CoP" and cue.frames == 60
    # sigma from the stated position errors at a ~0.38 m lever
    assert 0.5 < cue.sigma_kg < 5.0


def test_static_balance_bos_prior_sigma_from_extent():
    p = MassParams()
    cue = static_balance_cue(hold_frames(5.0, with_cop=False), MB, p)
    assert cue.note.startswith("CoP prior")
    assert cue.mass_kg == pytest.approx(5.0, abs=1e-9)   # CoP placed at the BoS centroid
    lever = np.linalg.norm(np.array([0.45, -0.1]) - [0.075, 0.0])
    u = (np.array([0.45, -0.1]) - [0.075, 0.0]) / lever
    ext = np.ptp(FOOT @ u)
    expected = (MB + 5.0) * ext / math.sqrt(12.0) / lever
    assert cue.sigma_kg == pytest.approx(expected, rel=0.05)   # the CoP-prior term dominates
    # a CoP off the centroid biases the BoS-prior estimate, but stays within ~2 sigma
    off = static_balance_cue(hold_frames(5.0, cop=(0.12, 0.0), with_cop=False), MB, p)
    assert abs(off.mass_kg - 5.0) > 1.0 and abs(off.mass_kg - 5.0) < 2 * off.sigma_kg


def test_static_balance_needs_a_static_hold_and_a_lever():
    p = MassParams()
    assert math.isnan(static_balance_cue(hold_frames(2.0, n=10), MB, p).mass_kg)   # 0.3 s < 0.5 s
    moving = hold_frames(2.0)
    for k, f in enumerate(moving):
        f.object_pos_world_m = f.object_pos_world_m + [0.01 * k, 0, 0]             # 0.3 m/s
    assert not static_mask(moving, p).any()
    assert math.isnan(static_balance_cue(moving, MB, p).mass_kg)
    short = static_balance_cue(hold_frames(2.0, x_obj=(0.1, 0.0, 1.2)), MB, p)
    assert math.isnan(short.mass_kg) and "lever" in short.note


def unloaded_frames(n=45, fps=30.0, cop=(0.12, 0.0), com_bias=(0.0, 0.0), t0=-2.0, rng=None, feet_dx=0.0):
    """Quiet stance without the object: the body CoM over the CoP (plus a constant estimate
    bias), object not tracked (NaN)."""
    out = []
    for k in range(n):
        c = np.array([cop[0] + com_bias[0], cop[1] + com_bias[1], 1.0])
        if rng is not None:
            c[:2] += rng.normal(0, 0.002, 2)
        out.append(MassFrame(t0 + k / fps, c, None, FOOT + [feet_dx, 0.0], [False, False]))
    return out


def test_cop_reference_cancels_constant_cop_and_com_errors():
    """The CoP is 4.5 cm off the BoS centroid and the estimated body CoM 3 cm too far forward
    (both constant): the centroid prior is far off, the reference calibrated on the unloaded
    frames before the grasp cancels both (the differential balance)."""
    p = MassParams(use_grf=False, use_kinematic=False)
    hold = hold_frames(2.0, cop=(0.12, 0.0), with_cop=False, with_grf=False)
    for f in hold:
        f.body_com_world_m = f.body_com_world_m + [0.03, 0.0, 0.0]
    ref = cop_reference(unloaded_frames(com_bias=(0.03, 0.0)), p)
    assert ref.offset_m == pytest.approx([0.12 + 0.03 - 0.075, 0.0], abs=1e-9) and ref.frames in (30, 31)  # last 1 s
    assert ref.sigma_m < 1e-9                      # no spread in the window
    prior = static_balance_cue(hold, MB, p)
    assert prior.note.startswith("CoP prior") and abs(prior.mass_kg - 2.0) > 5.0
    cue = static_balance_cue(hold, MB, p, reference=ref)
    # the body term is bias-free; the object's lever starts at the feet centre + w x offset,
    # w weighing the person's own offset (4.5 cm here) against the estimate's CoM bias (3 cm)
    x, p_true, fc = np.array([0.45, -0.1]), np.array([0.12, 0.0]), np.array([0.075, 0.0])
    so2, sb2 = p.stance_offset_sigma_m ** 2, p.com_bias_sigma_m ** 2
    p_lever = fc + so2 / (so2 + sb2) * ref.offset_m
    expected = 2.0 * np.dot(x - p_true, x - p_lever) / np.dot(x - p_lever, x - p_lever)
    assert cue.note.startswith("CoP reference") and cue.mass_kg == pytest.approx(expected, abs=1e-6)
    assert 1.75 < expected < 1.9
    # sigma: the CoP-shift assumption, the body CoM's varying error (reference and hold) and
    # the lever origin's error at the ~0.38 m lever (no spread in the windows)
    lever, m = np.linalg.norm(x - p_lever), cue.mass_kg
    expected = np.sqrt(((MB + m) * p.cop_shift_sigma_m) ** 2 + 2 * (MB * p.com_sigma_m) ** 2
                       + (m * p.object_sigma_m) ** 2 + m ** 2 * so2 * sb2 / (so2 + sb2)) / lever
    assert cue.sigma_kg == pytest.approx(expected, rel=1e-6)
    # a body estimate declared bias-free: the lever starts at p = fc + offset, so the 3 cm
    # bias enters it (0.34 m -> 0.31 m lever, ~ +9 %)
    exact = static_balance_cue(hold, MB, MassParams(use_grf=False, use_kinematic=False, com_bias_sigma_m=1e-6),
                               reference=ref)
    bias = np.array([0.03, 0.0])
    assert exact.mass_kg == pytest.approx(
        2.0 * np.dot(x - p_true, x - p_true - bias) / np.dot(x - p_true - bias, x - p_true - bias), abs=1e-6)
    # noisy windows: a larger sigma, still close
    rng = np.random.default_rng(1)
    noisy = cop_reference(unloaded_frames(com_bias=(0.03, 0.0), rng=rng), p)
    assert 2e-4 < noisy.sigma_m < 2e-3
    # the feet moved after the calibration: back to the centroid prior
    moved = static_balance_cue(hold, MB, p, reference=cop_reference(unloaded_frames(feet_dx=0.2), p))
    assert "feet moved" in moved.note and moved.mass_kg == pytest.approx(prior.mass_kg)
    # switched off: the prior
    off = static_balance_cue(hold, MB, MassParams(use_cop_reference=False), reference=ref)
    assert off.mass_kg == pytest.approx(prior.mass_kg)


def test_cop_reference_on_sole_points_ignores_contact_changes():
    """The BoS centre jumps when the heels lift in the hold (polygon = forefeet only); the mean
    of the sole points (contact or not) does not: the reference on the sole points stays
    exact (a bias-free body estimate declared), the one on the BoS centre is off by the jump."""
    p = MassParams(use_grf=False, use_kinematic=False, com_bias_sigma_m=1e-6)
    soles = np.array([[-0.05, -0.1], [0.2, -0.1], [-0.05, 0.1], [0.2, 0.1]])   # mean x 0.075
    fore = np.array([[0.15, -0.15], [0.2, -0.15], [0.2, 0.15], [0.15, 0.15]])  # centre x 0.175
    before = unloaded_frames(cop=(0.12, 0.0))
    for f in before:
        f.feet_world_m = soles
    hold = hold_frames(2.0, cop=(0.12, 0.0), with_cop=False, with_grf=False)
    for f in hold:
        f.support_polygon_world_m, f.feet_world_m = fore, soles
    ref = cop_reference(before, p)
    assert ref.feet and ref.offset_m == pytest.approx([0.045, 0.0])
    cue = static_balance_cue(hold, MB, p, reference=ref)
    assert "sole points" in cue.note and cue.mass_kg == pytest.approx(2.0, abs=1e-6)
    # a few frames without sole points (one left out as implausible, one not arrived) in the
    # reference window and in the hold: those frames are dropped, the reference stays
    before[40].feet_world_m = hold[30].feet_world_m = hold[31].feet_world_m = None
    ref_few = cop_reference(before, p)
    assert ref_few.feet and ref_few.offset_m == pytest.approx([0.045, 0.0])
    cue = static_balance_cue(hold, MB, p, reference=ref_few)
    assert "sole points" in cue.note and cue.mass_kg == pytest.approx(2.0, abs=1e-6)
    for f in before + hold:
        f.feet_world_m = None
    bos_cue = static_balance_cue(hold, MB, p, reference=cop_reference(before, p))
    assert "sole points" not in bos_cue.note and abs(bos_cue.mass_kg - 2.0) > 5.0
    # hold frames without sole points cannot use a sole-point reference
    assert static_balance_cue(hold, MB, p, reference=ref).note.startswith("CoP prior")


def test_cop_reference_needs_static_unloaded_frames():
    p = MassParams()
    assert cop_reference(unloaded_frames(n=10), p) is None          # 0.33 s < calib_min_s
    walking = unloaded_frames()
    for k, f in enumerate(walking):
        f.body_com_world_m = f.body_com_world_m + [0.01 * k, 0, 0]   # 0.3 m/s
    assert cop_reference(walking, p) is None


def test_estimator_calibrates_on_the_frames_before_the_grasp():
    p = MassParams(use_grf=False, use_kinematic=False)
    est = MassEstimator(MB, p)
    before = unloaded_frames(n=90, t0=-3.0, com_bias=(0.03, 0.0))
    for f in before[-int(30 * p.calib_guard_s) + 1:]:   # gripping (load shared with the table)
        f.hands_holding = np.array([False, True])
        f.body_com_world_m = f.body_com_world_m - [0.02, 0.0, 0.0]
    assert all(est.update(f, carried=False) is None for f in before)
    assert not est.holding
    hold = hold_frames(3.0, cop=(0.12, 0.0), with_cop=False, with_grf=False)
    for f in hold:
        f.body_com_world_m = f.body_com_world_m + [0.03, 0.0, 0.0]
    out = [est.update(f) for f in hold][-1]
    sb = out.cues["static_balance"]
    assert sb.note.startswith("CoP reference") and sb.mass_kg == pytest.approx(3.0, rel=0.15)  # lever origin
    assert est._ep.reference.offset_m[0] == pytest.approx(0.12 + 0.03 - 0.075)   # the guard frames left out
    with pytest.raises(InputValueError):   # a carried frame needs the object position
        est.update(MassFrame(5.0, [0, 0, 1], None, FOOT, [False, True]), carried=True)
    assert out.interval_kg[0] < 3.0 < out.interval_kg[1] and abs(out.mass_kg - 3.0) < sb.sigma_kg
    est.reset()  # e.g. another person: no reference any more
    again = [est.update(f) for f in hold_frames(3.0, cop=(0.12, 0.0), with_cop=False, with_grf=False)][-1]
    assert again.cues["static_balance"].note.startswith("CoP prior")


def test_hold_is_the_longest_static_run():
    # hold (40 frames) at 3 kg, lowered, then a short stop (15 frames) with the object resting on
    # a table (no load on the hands): the stop must not enter the GRF / balance estimates
    p = MassParams()
    frames = hold_frames(3.0, n=40)
    for k in range(20):
        f = hold_frames(3.0, n=1)[0]
        frames.append(MassFrame((40 + k) / 30.0, f.body_com_world_m, f.object_pos_world_m - [0, 0, 0.01 * (k + 1)],
                                FOOT, [False, True], f.cop_world_m, f.grf_vertical_N))
    for k in range(15):
        frames.append(MassFrame((60 + k) / 30.0, [0.075, 0.0, 1.0], frames[-1].object_pos_world_m, FOOT,
                                [False, True], [0.075, 0.0, 0.0], MB * G))
    m = hold_mask(frames, p)
    assert m[:35].all() and not m[60:].any() and static_mask(frames, p)[62:].all()
    assert grf_load_cue(frames, MB, p).mass_kg == pytest.approx(3.0, abs=0.05)
    assert static_balance_cue(frames, MB, p).mass_kg == pytest.approx(3.0, abs=0.1)


def test_balance_weighs_the_axes_by_the_fit_noise():
    """A monocular fit's CoM drifts along the camera depth axis (world x here, 3 cm slow
    drift) and little across it (3 mm): with a one-hand object held to the side the lateral
    balance carries the information; the generalised least squares weighs the axes by the
    spread of c - f (reference covariance), ordinary least squares is thrown off by the
    depth drift."""
    rng = np.random.default_rng(3)
    p = MassParams(use_grf=False, use_kinematic=False, com_bias_sigma_m=1e-6)
    before = unloaded_frames(n=60, cop=(0.075, 0.0))
    hold = hold_frames(2.0, n=60, x_obj=(0.25, -0.3, 1.1), cop=(0.075, 0.0), with_cop=False, with_grf=False)
    drift = np.cumsum(rng.normal(0, 0.004, (120, 2)), axis=0) * [1.0, 0.1]   # slow, x-dominated
    drift -= drift.mean(axis=0)
    for f, d in zip(before + hold, drift):
        f.body_com_world_m = f.body_com_world_m + [d[0], d[1], 0.0]
    ref = cop_reference(before, p)
    assert ref.cov_m2[0, 0] > 25 * ref.cov_m2[1, 1]
    cue = static_balance_cue(hold, MB, p, reference=ref)
    # ordinary least squares on the same frames (the isotropic form)
    c = np.array([f.body_com_world_m[:2] for f in hold])
    x = np.array([f.object_pos_world_m[:2] for f in hold])
    pc = FOOT.mean(axis=0) + ref.offset_m
    ols = -MB * np.sum((c - pc) * (x - pc)) / np.sum((x - pc) ** 2)
    assert abs(cue.mass_kg - 2.0) < 0.5 * abs(ols - 2.0) and abs(cue.mass_kg - 2.0) < 0.3


def test_hold_bridges_short_tracking_blips():
    """A 3 s hold whose object track jumps for 3 frames now and then (tracking noise crossing
    the speed threshold), then a shorter clean stop at another height: without bridging the
    stop would be the longest run; with hold_gap_s the hold stays one run, the blip frames
    themselves left out. Gaps longer than hold_gap_s still split."""
    p = MassParams()
    frames = hold_frames(3.0, n=90)
    blips = [20, 21, 22, 50, 51, 52]
    for k in blips:
        frames[k].object_pos_world_m = frames[k].object_pos_world_m + [0.0, 0.0, 0.04 * (1 + k % 3)]
    for k in range(40):   # the put-down: a clean stop 10 cm lower
        f = hold_frames(3.0, n=1)[0]
        frames.append(MassFrame((90 + k) / 30.0, f.body_com_world_m, f.object_pos_world_m - [0, 0, 0.1],
                                FOOT, [False, True], f.cop_world_m, f.grf_vertical_N))
    st = static_mask(frames, p)
    assert not st[18:26].all() and not st[48:56].all()        # the blips break the static run
    m = hold_mask(frames, p)
    assert m[:12].all() and m[60:80].all() and not m[95:].any()
    assert not m[blips].any()
    # (without the ZMP acceleration terms, which the blips' neighbours would pick up)
    cue = static_balance_cue(frames, MB, MassParams(balance_accelerations=False))
    assert cue.mass_kg == pytest.approx(3.0, abs=1e-6)
    short = hold_mask(frames, MassParams(hold_gap_s=0.05))   # 2 frames: no bridging
    assert short[95:125].any() and not short[:12].any()


def test_grf_load_cue_dynamic_lift():
    """F_z = m_b (g + a_c) + m (g + a_o) during a lift with accelerations."""
    fps, m_obj = 30.0, 3.0
    t = np.arange(90) / fps
    z_o = 0.9 + 0.3 * (1 - np.cos(np.pi * t / 3.0)) / 2
    z_c = 1.0 - 0.03 * np.sin(np.pi * t / 3.0)
    a_o = 0.3 * (np.pi / 3.0) ** 2 / 2 * np.cos(np.pi * t / 3.0)
    a_c = 0.03 * (np.pi / 3.0) ** 2 * np.sin(np.pi * t / 3.0)
    fz = MB * (G + a_c) + m_obj * (G + a_o)
    frames = [MassFrame(t[k], [0.0, 0.0, z_c[k]], [0.4, 0.0, z_o[k]], FOOT, [True, True], None, fz[k])
              for k in range(len(t))]
    cue = grf_load_cue(frames, MB, MassParams())
    assert cue.mass_kg == pytest.approx(m_obj, abs=0.05)
    assert cue.sigma_kg < 0.5
    # ignoring the body's own acceleration would be wrong by > 0.05 kg: the term matters
    frames_wrong = [MassFrame(f.stamp_s, [0, 0, 1.0], f.object_pos_world_m, FOOT, [True, True], None,
                              f.grf_vertical_N) for f in frames]
    assert abs(grf_load_cue(frames_wrong, MB, MassParams()).mass_kg - m_obj) > 0.05
    assert math.isnan(grf_load_cue(hold_frames(1.0, with_grf=False), MB, MassParams()).mass_kg)


def _lift_frames(m_obj, fps=30.0, n=45):
    """A lift with accelerations (cubic paths: the Savitzky-Golay derivatives are exact) and
    the measured CoP at the zero-moment point of body + object."""
    t = np.arange(n) / fps
    xo = np.stack([0.35 + 0.06 * t + 0.02 * t ** 2, -0.1 + 0 * t, 0.9 + 0.25 * t + 0.1 * t ** 2 - 0.02 * t ** 3], 1)
    ao = np.stack([0.04 + 0 * t, 0 * t, 0.2 - 0.12 * t], 1)
    c = np.stack([0.05 - 0.02 * t + 0.03 * t ** 2 - 0.01 * t ** 3, 0.01 * t ** 2, 1.0 - 0.01 * t], 1)
    ac = np.stack([0.06 - 0.06 * t, 0.02 + 0 * t, 0 * t], 1)
    w = [MB * (G + ac[:, 2]), m_obj * (G + ao[:, 2])]
    num = MB * (c[:, :2] * (G + ac[:, 2:3]) - c[:, 2:3] * ac[:, :2]) + m_obj * (
        xo[:, :2] * (G + ao[:, 2:3]) - xo[:, 2:3] * ao[:, :2])
    cop = num / (w[0] + w[1])[:, None]
    return [MassFrame(t[k], c[k], xo[k], FOOT, [False, True], [cop[k, 0], cop[k, 1], 0.0]) for k in range(n)]


@pytest.mark.parametrize("m_obj", [0.5, 4.0])
def test_dynamic_balance_recovers_mass_during_a_lift(m_obj):
    """ZMP balance over the lift: exact with the accelerations, wrong without them."""
    frames = _lift_frames(m_obj)
    p = MassParams()
    assert not hold_mask(frames, p).any() and lift_mask(frames, p).all()   # moving throughout
    cue = dynamic_balance_cue(frames, MB, p)
    assert cue.name == "dynamic_balance" and cue.note == "measured CoP" and cue.frames == len(frames)
    assert cue.mass_kg == pytest.approx(m_obj, abs=1e-3 * m_obj + 1e-6)
    quasi_static = static_balance_cue(frames, MB, MassParams(balance_accelerations=False, min_static_s=0.1),
                                      hold=np.ones(len(frames), bool))
    assert abs(quasi_static.mass_kg - m_obj) > 0.1   # the acceleration terms matter here
    # the estimator adds the cue only when asked to
    assert "dynamic_balance" not in MassEstimator(MB, p).estimate(frames).cues
    est = MassEstimator(MB, MassParams(use_dynamic_balance=True)).estimate(frames)
    assert est.cues["dynamic_balance"].mass_kg == pytest.approx(m_obj, abs=1e-3 * m_obj + 1e-6)


def test_lift_mask_stops_at_the_hold():
    """Lift frames: moving and before the hold; the put-down after it does not count."""
    lift = _lift_frames(2.0)
    last = lift[-1]
    hold = [MassFrame(last.stamp_s + (k + 1) / 30.0, last.body_com_world_m, last.object_pos_world_m, FOOT,
                      [False, True]) for k in range(60)]
    down = [MassFrame(hold[-1].stamp_s + (k + 1) / 30.0, last.body_com_world_m,
                      last.object_pos_world_m - [0.0, 0.0, 0.3 * (k + 1) / 30.0], FOOT, [False, True])
            for k in range(30)]
    frames = lift + hold + down
    p = MassParams()
    h, lm = hold_mask(frames, p), lift_mask(frames, p)
    assert h[len(lift) + 10:len(lift) + 50].all()
    assert lm[:len(lift) - 5].all() and not lm[int(np.argmax(h)):].any()
    assert not lm[len(lift) + len(hold):].any() and not static_mask(down, p).any()   # moving, yet not lift
    assert math.isnan(dynamic_balance_cue(hold, MB, p).mass_kg)   # no lift: no estimate
    assert dynamic_balance_cue(hold, MB, p).note == "no lift long enough"


def test_posterior_gaussian_and_classes():
    post = MassPosterior(MassParams())
    med, std, (lo, hi), probs = post.fuse([CueEstimate("a", 5.0, 0.2)])
    assert med == pytest.approx(5.0, abs=0.02) and std == pytest.approx(0.2, rel=0.05)
    assert lo == pytest.approx(4.8, abs=0.02) and hi == pytest.approx(5.2, abs=0.02)
    assert probs.sum() == pytest.approx(1.0) and probs[2] > 0.99
    # two independent cues: inverse-variance fusion (the 1/m prior shifts the median by
    # about -sigma^2 / m = -0.02 kg here)
    med2, std2, _, _ = post.fuse([CueEstimate("a", 2.0, 0.3), CueEstimate("b", 2.6, 0.3)])
    assert med2 == pytest.approx(2.3 - 0.045 / 2.3, abs=0.01) and std2 == pytest.approx(0.3 / math.sqrt(2), rel=0.05)
    # no cue: the log-uniform prior, median = geometric mean of the bounds
    med0, _, _, _ = post.fuse([CueEstimate("none", math.nan)])
    assert med0 == pytest.approx(math.sqrt(0.05 * 40.0), rel=0.02)
    # a negative physical estimate is truncated at the prior's lower bound, not returned
    medn, _, (lo_n, _), probs_n = post.fuse([CueEstimate("a", -1.0, 0.5)])
    assert 0.05 <= lo_n < medn < 0.6 and probs_n[0] > 0.9
    assert (mass_class(0.99), mass_class(1.0), mass_class(3.0), mass_class(3.01)) == (
        "light", "medium", "medium", "heavy")
    with pytest.raises(InputValueError):
        mass_class(float("nan"))


def test_kinematic_prior_bimanual():
    p = MassParams()
    one = kinematic_features(hold_frames(1.0, hands=(False, True)), p)
    two = kinematic_features(hold_frames(1.0, hands=(True, True)), p)
    assert one.bimanual_fraction == 0.0 and two.bimanual_fraction == 1.0
    assert kinematic_cue(one, p).mass_kg == pytest.approx(p.kin_unimanual_median_kg)
    assert kinematic_cue(two, p).mass_kg == pytest.approx(p.kin_bimanual_median_kg)
    assert math.isnan(kinematic_cue(None, p).mass_kg)


def test_estimator_stream_episodes():
    est = MassEstimator(MB, MassParams(use_kinematic=False))
    assert est.update(None) is None and not est.holding
    out = [est.update(f) for f in hold_frames(4.0)]
    assert all(o is not None for o in out)
    final = out[-1]
    assert final.mass_kg == pytest.approx(4.0, abs=0.1)       # GRF + balance, exact inputs
    assert final.interval_kg[0] < 4.0 < final.interval_kg[1]
    assert final.mass_class == "heavy" and final.compute_ms > 0
    # release: nothing to publish, the next grasp starts a new episode
    assert est.update(MassFrame(10.0, [0, 0, 1], [0.4, 0, 1], FOOT, [False, False])) is None
    assert est.last_estimate is final and est.episodes == 1
    again = [est.update(f) for f in hold_frames(0.5)]
    assert est.episodes == 2 and again[-1].mass_kg == pytest.approx(0.5, abs=0.1)
    with pytest.raises(StampError):   # stamps must increase within an episode
        est.update(hold_frames(0.5)[0])


def test_estimator_noisy_interval_coverage():
    """Seeded noise within the stated sigmas: the 1-sigma interval covers the truth ~68 %."""
    rng = np.random.default_rng(0)
    hits = 0
    params = MassParams(use_kinematic=False, use_grf=False, com_sigma_m=0.01, object_sigma_m=0.01,
                        cop_sigma_m=0.005, static_speed_mps=10.0)
    for trial in range(40):
        m = rng.uniform(1.0, 10.0)
        frames = hold_frames(m, n=20)
        dc, dx, dp = rng.normal(0, [0.01, 0.01, 0.005])     # constant biases (per trial)
        for f in frames:
            f.body_com_world_m = f.body_com_world_m + [dc, 0, 0]
            f.object_pos_world_m = f.object_pos_world_m + [dx, 0, 0]
            f.cop_world_m = f.cop_world_m + [dp, 0, 0]
        e = MassEstimator(MB, params).estimate(frames)
        hits += e.interval_kg[0] <= m <= e.interval_kg[1]
    assert 0.5 <= hits / 40 <= 0.9


def test_mujoco_hold_static_balance():
    """Physics check on a physically consistent MuJoCo hold (bench.sim record; simulated once
    and cached in bench/data/scenarios)."""
    import pinocchio as pin

    from bench.sim import generate_to_file, load
    from mocap_nodes.core.body_model import build_body
    rec = load(generate_to_file("lift_and_hold_2kg", "small", 0, out_dir="bench/data/scenarios"))
    assert rec["consistent"], rec["notes"]
    body = build_body(rec["height_m"], rec["mass_kg"], rec["person_id"])
    model, _ = body.pinocchio
    data = model.createData()
    fids = [model.getFrameId(n) for n in body.contact_frame_names]
    frames = []
    for k in np.nonzero(rec["held"])[0]:
        pin.framesForwardKinematics(model, data, rec["q"][k])
        P = np.array([data.oMf[f].translation for f in fids])
        fn = rec["contact_force_world"][k][:, 2]
        if rec["object_pos_world"][k][2] < rec["object_pos_world"][0][2] + 0.03:
            continue  # still on the table
        frames.append(MassFrame(rec["t_s"][k], rec["com_world"][k], rec["object_pos_world"][k], P[:, :2],
                                rec["hands_holding"][k], np.append(fn @ P[:, :2] / fn.sum(), 0.0),
                                rec["foot_force_world"][k][:, 2].sum()))
    cue = static_balance_cue(frames, rec["mass_kg"], MassParams())
    assert cue.mass_kg == pytest.approx(rec["object_mass_kg"], rel=0.05)
    grf = grf_load_cue(frames, rec["mass_kg"], MassParams())
    assert grf.mass_kg == pytest.approx(rec["object_mass_kg"], rel=0.1)


# --------------------------------------------------------------------------- hands
def test_palm_points_and_tracker_events():
    X = np.zeros((33, 3))
    conf = np.ones(33)
    for i in HAND_LANDMARKS["r"]:
        X[i] = [0.4, -0.1, 1.0]
    for i in HAND_LANDMARKS["l"]:
        X[i] = [0.0, 0.3, 0.8]
    conf[HAND_LANDMARKS["l"][0]] = 0.0  # a dropped left wrist does not count
    X[HAND_LANDMARKS["l"][0]] = [9.0, 9.0, 9.0]
    P = palm_points(X, conf)
    assert np.allclose(P, [[0.0, 0.3, 0.8], [0.4, -0.1, 1.0]])
    tr = HandObjectTracker(HandParams(onset_s=0.2, release_s=0.2, lift_threshold_m=0.02), object_half_extents_m=[0.05, 0.05, 0.05])
    obj = np.array([0.45, -0.1, 1.0])
    events, carried = [], []
    for k in range(30):
        t = k / 30
        z = 1.0 + (0.05 if k >= 15 else 0.0)
        palm = P.copy()
        palm[1, 2] = z
        if k >= 22:
            palm[1] = [0.0, -0.3, 0.5]           # hand away: release after 0.2 s
        s = tr.update(t, palm, obj + [0, 0, z - 1.0] if k < 22 else obj)
        events += list(s.events)
        carried.append(s.carried)
    assert events == ["grasp_onset_r", "release_r"]
    assert not any(carried[:15]) and all(carried[18:22]) and not carried[-1]  # low-pass lag < 0.1 s
    s = tr.update(2.0, P, None)                  # object lost: no distance
    assert np.all(np.isnan(s.distance_m))


def test_an_occluded_object_stays_held_and_carried():
    # the object unseen for 1.3 s (> release_s) inside a hold: no release, still carried when
    # it is seen again (the rest height is kept); a real release after it is still detected
    tr = HandObjectTracker(HandParams(onset_s=0.2, release_s=0.2, lift_threshold_m=0.02),
                           object_half_extents_m=[0.05, 0.05, 0.05])
    palm = np.array([[0.0, 0.3, 0.8], [0.45, -0.1, 1.0]])
    obj = np.array([0.45, -0.1, 1.0])
    states = []
    for k in range(120):
        t, lifted = k / 30, 0.1 if k >= 15 else 0.0
        p = palm + [0.0, 0.0, lifted]
        seen = obj + [0.0, 0.0, lifted] if not 40 <= k < 80 else None
        if k >= 100:
            p[1] = [0.0, -0.3, 0.5]              # the hand leaves: released after 0.2 s
        states.append(tr.update(t, p, seen))
    events = [e for s in states for e in s.events]
    assert events == ["grasp_onset_r", "release_r"]
    assert all(s.carried for s in states[25:100]) and not states[-1].carried
    # unseen for 1.3 s, then seen away from the hand (put on a shelf meanwhile): released
    # at once, not carried for another release_s with a far object
    tr.reset()
    states = []
    for k in range(90):
        t, lifted = k / 30, 0.1 if k >= 15 else 0.0
        seen = None if 40 <= k < 80 else (obj + [0.0, 0.0, lifted] if k < 40 else obj + [0.0, 1.0, lifted])
        states.append(tr.update(t, palm + [0.0, 0.0, lifted], seen))
    assert states[79].carried and not states[80].carried and "release_r" in states[80].events


def test_bad_inputs():
    with pytest.raises(InputShapeError):
        MassFrame(0.0, [0, 0], [0, 0, 0], FOOT, [True, False])
    with pytest.raises(InputShapeError):
        MassFrame(0.0, [0, 0, 1], [0, 0, 0], np.zeros((3, 3)), [True, False])
    with pytest.raises(InputShapeError):
        MassFrame(0.0, [0, 0, 1], [0, 0, 0], FOOT, [True])
    with pytest.raises(InputValueError):
        MassFrame(0.0, [0, np.nan, 1], [0, 0, 0], FOOT, [True, False])
    with pytest.raises(InputValueError):
        MassFrame(float("inf"), [0, 0, 1], [0, 0, 0], FOOT, [True, False])
    with pytest.raises(ParameterError):
        MassParams(max_mass_kg=-1.0).validated()
    with pytest.raises(ParameterError):
        MassParams(grid_step_kg=100.0).validated()
    with pytest.raises(ParameterError):
        MassEstimator(0.0)
    with pytest.raises(InputValueError):
        MassEstimator(MB).estimate([])
    with pytest.raises(ParameterError):
        HandParams(min_confidence=2.0).validated()
    with pytest.raises(InputShapeError):
        palm_points(np.zeros((32, 3)), np.ones(33))
    with pytest.raises(InputShapeError):
        HandObjectTracker().update(0.0, np.zeros((3, 3)), None)
    with pytest.raises(InputShapeError):
        HandObjectTracker().nearest_palm_m(np.zeros((2, 3)), np.zeros(2))


def test_nearest_palm_distance_to_the_object_surface():
    tr = HandObjectTracker(object_half_extents_m=[0.05, 0.1, 0.05])   # radius 0.1 m
    palms = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0]])
    assert tr.nearest_palm_m(palms, [0.5, 0.3, 1.0]) == pytest.approx(0.2)
    palms[1] = np.nan                                                 # a hand not seen
    assert tr.nearest_palm_m(palms, [0.5, 0.3, 1.0]) == pytest.approx(np.hypot(0.5, 0.3) - 0.1)
    assert tr.nearest_palm_m(np.full((2, 3), np.nan), [0.0, 0.0, 0.0]) == np.inf
    assert tr.nearest_palm_m(palms, [np.nan, 0.0, 0.0]) == np.inf


def test_palms_from_the_physics_joint_state():
    """UrdfHandKinematics (URDF + joint state + root pose, what the physics node publishes)
    gives the palm points of the model's own landmarks; names in any order, extra names
    ignored; bad URDF / missing joints / non-finite values are clear errors."""
    import transforms3d

    from mocap_nodes.core.body_model import build_body
    from mocap_nodes.core.errors import InputValueError
    from mocap_nodes.core.kinematic_fit import KinematicFitter
    from mocap_nodes.core.mass_hands import UrdfHandKinematics, palm_points
    body = build_body(1.62, 58.0, "qwert")
    fitter = KinematicFitter(body)
    kin = UrdfHandKinematics(body.urdf())
    model = body.pinocchio[0]
    rng = np.random.default_rng(5)
    q = body.neutral_q()
    q[:3] = [0.4, -1.2, 0.95]
    quat_wxyz = transforms3d.euler.euler2quat(0.1, -0.2, 2.0)
    q[3:7] = np.r_[quat_wxyz[1:], quat_wxyz[0]]
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    q[7:] = lo + rng.uniform(0.2, 0.8, lo.shape) * (hi - lo)
    joint_names = [model.names[j] for j in range(2, model.njoints)]   # what joint_states carries
    joint_q = [q[model.joints[j].idx_q] for j in range(2, model.njoints)]
    order = rng.permutation(len(joint_names))
    names = [joint_names[i] for i in order] + ["some_other_joint"]
    pos = [joint_q[i] for i in order] + [0.3]
    got = kin.palms(names, pos, q[:3], 3.0 * q[3:7])            # the quaternion need not be unit
    want = palm_points(fitter.landmarks_world(q), np.ones(33))
    np.testing.assert_allclose(got, want, atol=1e-9)
    with pytest.raises(InputValueError):
        UrdfHandKinematics("<robot name='x'><link name='a'/></robot>")   # no landmark frames
    with pytest.raises(InputValueError):
        UrdfHandKinematics("not xml")
    with pytest.raises(InputShapeError):
        kin.palms(names[:-5], pos[:-5], q[:3], q[3:7])               # joints missing
    with pytest.raises(InputShapeError):
        kin.palms(names, pos[:-1], q[:3], q[3:7])                    # names / positions differ
    bad = list(pos)
    bad[0] = float("nan")
    with pytest.raises(InputValueError):
        kin.palms(names, bad, q[:3], q[3:7])
    with pytest.raises(InputValueError):
        kin.palms(names, pos, q[:3], np.zeros(4))


def test_degenerate_measurements_give_no_confident_answer():
    # no support force (0 or negative): no Newton cue, not "0.06 kg +- 0"; a cue without a
    # usable spread is left out of the fusion; a one-point BoS still gives a finite balance
    # cue; a non-finite BoS counts as none
    for fz in (0.0, -1e4):
        fr = hold_frames(2.0)
        for f in fr:
            f.grf_vertical_N = fz
        e = MassEstimator(MB).estimate(fr)
        assert math.isnan(e.cues["grf_load"].mass_kg) and e.sigma_kg > 0.1
    post = MassPosterior(MassParams())
    base = post.fuse([CueEstimate("a", 3.0, 0.5)])
    for bad in (CueEstimate("x", 2.0, 0.0), CueEstimate("x", 2.0, math.nan), CueEstimate("x", -1.0, kind="lognormal",
                                                                                          sigma_log=0.3)):
        got = post.fuse([CueEstimate("a", 3.0, 0.5), bad])
        assert got[0] == pytest.approx(base[0]) and np.all(np.isfinite(got[3])), bad
    point = [MassFrame(f.stamp_s, f.body_com_world_m, f.object_pos_world_m, FOOT[:1], f.hands_holding)
             for f in hold_frames(5.0, with_cop=False)]
    cue = static_balance_cue(point, MB, MassParams())
    assert math.isfinite(cue.mass_kg) and cue.sigma_kg > 0
    f = hold_frames(2.0, n=1)[0]
    assert MassFrame(0.0, f.body_com_world_m, f.object_pos_world_m, np.full((4, 2), np.nan),
                     f.hands_holding).support_polygon_world_m.shape == (0, 2)


def test_hand_tracker_refuses_a_non_finite_stamp():
    from mocap_nodes.core.errors import StampError
    tr = HandObjectTracker()
    palm = np.array([[0.3, 0.0, 1.0], [0.3, 0.2, 1.0]])
    tr.update(0.0, palm, np.array([0.3, 0.05, 1.0]))
    with pytest.raises(StampError):
        tr.update(float("nan"), palm, np.array([0.3, 0.05, 1.0]))
    for k in range(1, 60):  # the tracker is unharmed: the near hand grasps as usual
        st = tr.update(k / 30, palm, np.array([0.3, 0.05, 1.0]))
    assert st.holding[0]


def test_streaming_hold_survives_a_gap_and_an_outlier():
    # a frame without data inside a hold keeps the episode (episode_gap_s); one CoP 100 m
    # away and one GRF of 1e9 N are left out (counted), the measured-CoP estimate stays exact
    fr = hold_frames(3.0)
    fr[30].cop_world_m = np.array([100.0, 0.0, 0.0])
    fr[31].grf_vertical_N = 1e9
    est = MassEstimator(MB)
    for k, f in enumerate(fr):
        out = est.update(f)
        if k == 20:
            assert est.update(None) is None            # no data this frame: the hold goes on
    assert est.episodes == 1 and est.implausible_inputs == 2
    assert out.mass_kg == pytest.approx(3.0, abs=0.05) and out.cues["static_balance"].note == "measured CoP"
    late = hold_frames(3.0, n=2)[1]
    late.stamp_s = fr[-1].stamp_s + 1.0                # 1 s without data (> episode_gap_s 0.5): a new episode
    est.update(late)
    assert est.episodes == 2


def test_absurd_positions_in_a_hold_are_left_out_not_used():
    # no force plate: the estimate rests on the BoS and the object position, so one absurd
    # object / BoS / sole / CoM reading would carry it; each is left out (counted, named)
    fr = hold_frames(3.0, with_cop=False, with_grf=False)
    for f in fr:
        f.feet_world_m = FOOT.copy()
    fr[30].object_pos_world_m = np.array([1e6, 0.0, 1.2])
    fr[31].support_polygon_world_m = FOOT + np.array([1e3, 0.0])
    fr[32].feet_world_m = FOOT + np.array([0.0, 1e30])
    fr[33].body_com_world_m = np.array([1e30, 0.0, 1.0])   # no reading: the whole frame
    est = MassEstimator(MB)
    outs = [est.update(f) for f in fr]
    assert outs[30] is None and outs[33] is None          # no usable object position: a gap
    assert est.episodes == 1 and est.implausible_inputs == 1 + 1 + 1 + 1 and est.last_implausible == "body CoM"
    # an object far away while not carried (resting across the room) is no implausible input
    idle = hold_frames(3.0, with_cop=False, with_grf=False, n=5, x_obj=(3.3, 0.0, 0.8))
    e2 = MassEstimator(MB)
    for f in idle:
        e2.update(f, carried=False)
    assert e2.implausible_inputs == 0
    ref_feet = MassEstimator(MB)
    for f in hold_frames(3.0, with_cop=False, with_grf=False):
        f.feet_world_m = FOOT.copy()
        want = ref_feet.update(f)
    assert outs[-1].mass_kg == pytest.approx(want.mass_kg, rel=0.05)


def test_one_wrong_grf_inside_the_plausible_range_does_not_carry_the_fit():
    fr = hold_frames(3.0)
    fr[30].grf_vertical_N = 100.0                     # among ~716 N
    cue = grf_load_cue(fr, MB, MassParams())
    assert cue.mass_kg == pytest.approx(3.0, abs=0.05)


def test_dropped_frames_keep_speeds_and_accelerations():
    """A tracker that drops frames samples unevenly: the Savitzky-Golay derivatives work on
    the true times (resampled), a drop is not a jump in position per sample."""
    p = MassParams()
    rng = np.random.default_rng(3)
    keep = np.sort(rng.choice(150, 100, replace=False))        # 150 frames at 30 fps, a third dropped
    keep = keep[np.diff(np.concatenate([[-1], keep])) <= 4]    # gaps up to 4 frames (0.13 s)
    frames = []
    for k in keep:  # object and CoM gliding at 0.08 m/s: slower than static_speed_mps (0.1)
        t = k / 30.0
        frames.append(MassFrame(t, np.array([0.08 * t, 0.0, 1.0]), np.array([0.45 + 0.08 * t, -0.1, 1.2]),
                                FOOT, np.array([False, True])))
    assert static_mask(frames, p).all()
    feats = kinematic_features(frames, p)
    assert feats.peak_speed_mps == pytest.approx(0.08, abs=1e-6)
    assert feats.peak_accel_mps2 < 1e-6                           # constant velocity
    # the same motion at 0.12 m/s is not static (edges aside: the window's edge mode holds
    # the end positions, no polynomial extrapolation)
    fast = [MassFrame(f.stamp_s, f.body_com_world_m * [1.5, 1, 1], f.object_pos_world_m + [0.04 * f.stamp_s, 0, 0],
                      FOOT, f.hands_holding) for f in frames]
    assert not static_mask(fast, p)[8:-8].any()


def test_a_long_gap_splits_the_derivative(monkeypatch):
    """Two still stretches 3 s apart at different places (a carry between them): the frames
    next to the gap stay static, the displacement across it is no speed (bridged by
    interpolation instead, the 2 m would be a 0.67 m/s ramp)."""
    import mocap_nodes.core.mass as mass_core
    p = MassParams()
    frames = [MassFrame(k / 30.0, np.array([0.0 if k < 60 else 2.0, 0.0, 1.0]), np.array([0.4, 0.0, 1.2]),
                        FOOT, np.array([False, False])) for k in list(range(60)) + list(range(150, 210))]
    assert static_mask(frames, p, keys=("body_com_world_m",)).all()
    monkeypatch.setattr(mass_core, "RESAMPLE_MAX_GAP_S", 1e9)   # no split: the ramp shows
    assert not static_mask(frames, p, keys=("body_com_world_m",)).all()
