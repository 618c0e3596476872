"""Unit tests of PhysCap Stage III (mocap_nodes.core.physics, physics_qp, balance)."""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from mocap_nodes.core.balance import FloorPlane, LeanPrior, centre_of_pressure, support_polygon
from mocap_nodes.core.body_model import G, build_body
from mocap_nodes.core.errors import InputShapeError, ParameterError
from mocap_nodes.core.physics import (COUNTER_KEYS, ContactState, PhysicsParams, PhysicsStage, held_object_load,
                                      finite_difference_velocity)
from mocap_nodes.core.physics_qp import QP_SOLVERS, DenseQP, QPResult

DT = 0.04  # 25 fps, the dissertation's frame rate


@pytest.fixture(scope="module")
def body():
    return build_body()


@pytest.fixture
def stage(body):
    return PhysicsStage(body, PhysicsParams())


def _iq(body, name):
    model, _ = body.pinocchio
    return model.joints[model.getJointId(body.name(name))].idx_q


def _contact_points(body, q):
    model, _ = body.pinocchio
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    return np.array([data.oMf[model.getFrameId(f)].translation for f in body.contact_frame_names])


def _leaned(q, axis, pivot, angle_rad):
    """q with the whole body rotated by angle_rad [rad] about the world axis through pivot [m]."""
    R = pin.exp3(np.asarray(axis, float) * angle_rad)
    T = pin.SE3(R, pivot - R @ pivot)
    out = q.copy()
    out[:7] = pin.SE3ToXYZQUAT(T * pin.XYZQUATToSE3(q[:7]))
    return out


def _weight(body):
    return body.total_mass * G


# ----------------------------------------------------------------- physics behaviour
def test_static_standing_grf_equals_weight(body, stage):
    q0 = body.neutral_q()
    stage.reset(q0)
    for _ in range(25):
        r = stage.step(q0, None, ContactState.all_contacts(), DT, stationary=True)
    assert r.fallback is None and r.solver_status == "ok"
    assert r.contact_active.all()
    total = r.contact_force_world_N.sum(axis=0)
    assert abs(total[2] - _weight(body)) < 0.01 * _weight(body)
    assert np.linalg.norm(total[:2]) < 0.01 * _weight(body)
    np.testing.assert_allclose(r.foot_force_world_N.sum(axis=0), total, atol=1e-9)
    assert np.linalg.norm(r.root_residual_wrench[:3]) < 0.01 * _weight(body)
    assert np.linalg.norm(r.root_residual_force_world_N) < 0.01 * _weight(body)
    assert np.abs(r.q - q0).max() < 1e-3
    # CoP under the CoM, which is inside the base of support
    np.testing.assert_allclose(r.cop_world_m[:2], r.com_world_m[:2], atol=5e-3)
    assert r.cop_world_m[2] == pytest.approx(0.0, abs=1e-9)
    assert r.balanced
    assert r.support_polygon_world_m.shape[1] == 2 and len(r.support_polygon_world_m) >= 4
    # symmetric stance: left and right feet share the load
    assert r.foot_force_world_N[0, 2] == pytest.approx(r.foot_force_world_N[1, 2], rel=0.02)


def _palms(body, q):
    """(2, 3) palm points [m, world] of q: the mean of each hand's four landmark frames."""
    from mocap_nodes.core.landmarks import HAND_LANDMARKS
    model, _ = body.pinocchio
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    names = body.landmark_frame_names
    return np.array([np.mean([data.oMf[model.getFrameId(names[i])].translation for i in HAND_LANDMARKS[s]], axis=0)
                     for s in "lr"])


def test_held_object_load_enters_the_dynamics(body):
    """A 10 kg object held still in the right hand (forearm forward): the soles carry body +
    object, the CoP moves to under the combined CoM, the elbow holds the extra moment, the
    root residual stays small; no load gives the unloaded result exactly; the lean prior does
    not learn while loaded; a malformed load is counted and ignored."""
    q0 = body.neutral_q()
    q0[_iq(body, "r_elbow_flexion")] = 1.5
    q0[_iq(body, "r_shoulder_flexion")] = 0.3
    m_obj = 10.0
    load = held_object_load(m_obj, [False, True])
    np.testing.assert_allclose(load, [[0, 0, 0], [0, 0, -m_obj * 9.81]])
    cam = np.array([3.0, 0.0, 1.3])

    def run(load, n=40, q=q0):
        st = PhysicsStage(body, PhysicsParams(output_force_cutoff_hz=0.0))
        st.reset(q)
        for _ in range(n):
            r = st.step(q, None, ContactState.all_contacts(), DT, True, camera_position_world_m=cam,
                        hand_load_world_N=load)
        return st, r

    st0, r0 = run(None)
    st1, r1 = run(load)
    W, Wo = _weight(body), m_obj * 9.81
    assert r1.solver_status == "ok" and r1.fallback is None
    assert r1.contact_force_world_N[:, 2].sum() == pytest.approx(W + Wo, rel=0.01)
    assert r0.contact_force_world_N[:, 2].sum() == pytest.approx(W, rel=0.01)
    palm = _palms(body, r1.q)[1]
    c_all = (body.total_mass * r1.com_world_m[:2] + m_obj * palm[:2]) / (body.total_mass + m_obj)
    np.testing.assert_allclose(r1.cop_world_m[:2], c_all, atol=0.01)        # CoP under body + object
    assert np.linalg.norm(r1.root_residual_force_world_N) < 0.02 * (W + Wo)
    j = st1.joint_names.index(body.name("r_elbow_flexion"))
    model, _ = body.pinocchio
    data = model.createData()
    pin.framesForwardKinematics(model, data, r1.q)
    elbow = data.oMi[model.getJointId(body.name("r_elbow_flexion"))].translation
    lever = np.linalg.norm((palm - elbow)[:2])                                # horizontal lever [m]
    assert abs(r1.tau_joint_Nm[j] - r0.tau_joint_Nm[j]) == pytest.approx(Wo * lever, rel=0.15)
    assert st1.counters["hand_load_frames"] == 40
    # arms down (a bag at the side): the lean prior learns without the load, not with it
    assert run(None, q=body.neutral_q())[0].counters["lean_prior_updates"] > 0
    assert run(held_object_load(5.0, [True, False]), q=body.neutral_q())[0].counters["lean_prior_updates"] == 0
    # zero and malformed loads: as without
    st2, r2 = run(np.zeros((2, 3)))
    np.testing.assert_allclose(r2.q, r0.q, atol=1e-12)
    st3, r3 = run(np.full((2, 3), np.nan), n=3)
    assert st3.counters["bad_hand_load"] == 3 and r3.solver_status == "ok"
    with pytest.raises(ParameterError):
        held_object_load(-1.0, [True, True])
    np.testing.assert_allclose(held_object_load(4.0, [True, True])[:, 2], [-2 * 9.81, -2 * 9.81])
    assert not held_object_load(4.0, [False, False]).any()


def test_free_fall_no_grf_gravity_acceleration(body, stage):
    q = body.neutral_q()
    q[2] += 1.0  # 1 m above the floor
    stage.reset(q)
    r = stage.step(q, None, ContactState.all_contacts(), DT, stationary=False)  # flags but too high
    assert not r.contact_active.any()
    assert np.all(r.contact_force_world_N == 0.0)
    np.testing.assert_allclose(r.qdd[:3], [0.0, 0.0, -G], atol=0.02 * G)
    assert np.all(np.isnan(r.cop_world_m))
    assert not r.balanced
    assert r.q[2] < q[2]  # it falls


@pytest.mark.parametrize("cutoff_hz", [0.0, 6.0])
def test_output_lowpass_of_forces(body, cutoff_hz):
    """Standing with a root target that jitters +-5 mm every frame (Stage I's depth noise):
    the published forces are the raw frame means low-passed (off: equal), keep their mean
    (the body weight) and vary far less from frame to frame; the motion is the same."""
    runs = {}
    for fc in sorted({0.0, cutoff_hz}):  # the filter off, and the case under test
        stage = PhysicsStage(body, PhysicsParams(output_force_cutoff_hz=fc, output_horizontal_force_cutoff_hz=0.0))
        q0 = body.neutral_q()
        stage.reset(q0)
        pub, raw, qs = [], [], []
        for i in range(60):
            q = q0.copy()
            q[0] += 0.005 * (-1) ** i
            r = stage.step(q, None, ContactState.all_contacts(), 1 / 30, stationary=True)
            assert r.solver_status == "ok"
            pub.append(r.foot_force_world_N)
            raw.append(r.foot_force_raw_world_N)
            qs.append(r.q)
            np.testing.assert_allclose(r.contact_force_world_N.reshape(2, 2, 3).sum(axis=1),
                                       r.foot_force_world_N, atol=1e-9)
        runs[fc] = np.array(pub)[20:], np.array(raw)[20:], np.array(qs)
    pub, raw, qs = runs[cutoff_hz]
    np.testing.assert_allclose(raw, runs[0.0][1], atol=1e-9)   # same simulation
    np.testing.assert_allclose(qs, runs[0.0][2], atol=1e-12)
    w = _weight(body)
    assert abs(pub.sum(axis=1)[:, 2].mean() - w) < 0.05 * w
    if cutoff_hz == 0.0:
        np.testing.assert_array_equal(pub, raw)
    else:
        jitter_pub = np.abs(np.diff(pub, axis=0)).mean()
        jitter_raw = np.abs(np.diff(raw, axis=0)).mean()
        assert jitter_raw > 0.02 * w            # the jitter is there ...
        assert jitter_pub < 0.3 * jitter_raw    # ... and mostly filtered out
        np.testing.assert_allclose(pub.mean(axis=0), raw.mean(axis=0), atol=0.02 * w)


def test_output_horizontal_total_force(body):
    """Standing with a root target that jitters +-5 mm forward every frame: with the
    horizontal-total low-pass the published soles' total horizontal force is the two-stage
    low-pass (from 0) of the raw totals, spread over the feet by their normal forces; the
    normal forces, CoP and motion equal those without it, and the published torques and
    root residual change by exactly -J^T of the force change (the equation of motion still
    holds with the published forces)."""
    fc, dt = 1.0, 1 / 30
    runs = {}
    for f in (0.0, fc):
        stage = PhysicsStage(body, PhysicsParams(output_horizontal_force_cutoff_hz=f))
        q0 = body.neutral_q()
        stage.reset(q0)
        out = []
        for i in range(45):
            q = q0.copy()
            q[0] += 0.005 * (-1) ** i
            r = stage.step(q, None, ContactState.all_contacts(), dt, stationary=True)
            assert r.solver_status == "ok"
            out.append(r)
        runs[f] = out
    off, on = runs[0.0], runs[fc]
    a = 2.0 * math.pi * fc * dt / (2.0 * math.pi * fc * dt + 1.0)  # filters.smoothing_factor
    s1 = s2 = np.zeros(3)
    model, _ = body.pinocchio
    data = model.createData()
    fids = [model.getFrameId(n) for n in body.contact_frame_names]
    for r0, r1 in zip(off, on):
        np.testing.assert_allclose(r1.q, r0.q, atol=1e-12)                  # same motion
        np.testing.assert_allclose(r1.foot_force_raw_world_N, r0.foot_force_raw_world_N, atol=1e-9)
        np.testing.assert_allclose(r1.contact_force_world_N[:, 2], r0.contact_force_world_N[:, 2], atol=1e-9)
        np.testing.assert_allclose(r1.cop_world_m, r0.cop_world_m, atol=1e-12)
        h = r1.foot_force_raw_world_N.sum(axis=0)
        h[2] = 0.0
        s1 = s1 + a * (h - s1)
        s2 = s2 + a * (s1 - s2)
        np.testing.assert_allclose(r1.foot_force_world_N.sum(axis=0)[:2], s2[:2], atol=1e-6)
        share = r1.contact_force_world_N[:, 2] / r1.contact_force_world_N[:, 2].sum()
        np.testing.assert_allclose(r1.contact_force_world_N[:, :2], np.outer(share, s2[:2]), atol=1e-6)
        # torques: -J^T dF, with the Jacobians of the contact frames at the frame's q (the
        # stage uses its edge points at the last sub-step: equal within a fraction of |dtau|)
        pin.computeJointJacobians(model, data, r1.q)
        pin.updateFramePlacements(model, data)
        dtau = np.zeros(model.nv)
        for c, f in enumerate(fids):
            J = pin.getFrameJacobian(model, data, f, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
            dtau -= J.T @ (r1.contact_force_world_N[c] - r0.contact_force_world_N[c])
        got = np.concatenate([r1.root_residual_wrench - r0.root_residual_wrench, r1.tau_joint_Nm - r0.tau_joint_Nm])
        np.testing.assert_allclose(got[:3], dtau[:3], atol=1e-6 + 1e-3 * np.abs(dtau[:3]).max())  # root force
        assert np.linalg.norm(got - dtau) <= 0.05 * np.linalg.norm(dtau) + 1e-6
    # the jitter's horizontal force is mostly gone from the published total
    h_off = np.array([r.foot_force_world_N.sum(axis=0)[0] for r in off[15:]])
    h_on = np.array([r.foot_force_world_N.sum(axis=0)[0] for r in on[15:]])
    assert np.abs(np.diff(h_off)).mean() > 0.02 * _weight(body)
    assert np.abs(np.diff(h_on)).mean() < 0.1 * np.abs(np.diff(h_off)).mean()


def test_output_horizontal_total_bounded_by_friction_and_off_in_flight(body):
    """The published horizontal total stays inside the friction pyramid of the published
    normal forces, and without normal force (flight) the forces pass unchanged."""
    stage = PhysicsStage(body, PhysicsParams(output_horizontal_force_cutoff_hz=1000.0))  # ~no lag
    nv = stage.nv
    J = np.zeros((8, 3, nv))
    R = np.eye(3)
    lam_w = np.zeros((8, 3))
    lam_w[:4, 2] = 125.0                              # left foot's points carry 500 N
    lam_raw = lam_w.copy()
    lam_raw[:, 0] = 250.0                             # 2000 N horizontal: beyond mu x 500 N
    tau = np.arange(nv, dtype=float)
    for _ in range(20):
        lam, tau_out = stage._output_horizontal_total(lam_w, lam_raw, tau, J, R, 1 / 30)
    h = lam.sum(axis=0)
    assert math.isclose(float(np.linalg.norm(h[:2])), stage.params.friction_mu * 500.0, rel_tol=1e-9)
    np.testing.assert_allclose(lam[:, 2], lam_w[:, 2])
    assert np.all(lam[4:] == 0.0)                     # unloaded points get no horizontal force
    np.testing.assert_array_equal(tau_out, tau)       # zero Jacobians: torques unchanged
    lam2, tau2 = stage._output_horizontal_total(np.zeros((8, 3)), lam_raw, tau, J, R, 1 / 30)
    assert np.all(lam2 == 0.0) and np.array_equal(tau2, tau)
    with pytest.raises(ParameterError):
        PhysicsParams(output_horizontal_force_cutoff_hz=-1.0).validated()


def _lifting_right_foot(body, stage, frames=40):
    """Frames of ``stage`` standing, then (from frame 10) lifting the right foot, its flags off."""
    q0 = body.neutral_q()
    stage.reset(q0)
    i_hip, i_knee = _iq(body, "r_hip_flexion"), _iq(body, "r_knee_flexion")
    for i in range(frames):
        q = q0.copy()
        flags = ContactState.all_contacts()
        if i >= 10:
            q[i_hip], q[i_knee] = 0.6, 1.0
            flags = ContactState(np.array([1.0, 1.0, 0.0, 0.0]))
        r = stage.step(q, None, flags, 1 / 30, stationary=False)
        assert r.solver_status == "ok"
        yield r


def test_output_lowpass_no_force_on_a_lifted_foot(body):
    """The right foot's target rises 15 cm with its contact flags off: from the frame on which
    the raw forces of that foot are zero, the published ones are zero too (no filter tail)."""
    zero_frames = 0
    for i, r in enumerate(_lifting_right_foot(body, PhysicsStage(body, PhysicsParams()))):
        if i < 10:
            assert np.all(r.foot_force_world_N[1] != 0.0)
        if np.all(r.foot_force_raw_world_N[1] == 0.0):
            zero_frames += 1
            assert np.all(r.foot_force_world_N[1] == 0.0)
            assert np.all(r.contact_force_world_N[2:] == 0.0)
    assert zero_frames >= 20


def test_output_lowpass_a_zeroed_foot_force_goes_to_the_root_residual(body):
    """The filter tail of a lifted foot is not published as force: the published root
    residual takes it instead (the forces, torques and residual stay one filtered equation
    of motion; before 2026-12-21 it was dropped, single frames off by up to 80 N m). With
    the horizontal total off, residual force (world) = the low-pass of the raw residual +
    the low-passed raw force of the zeroed foot; without a zeroed foot the low-pass alone."""
    from mocap_nodes.core.filters import cascade_lowpass_update
    from mocap_nodes.core.physics import _quat_to_R
    p = PhysicsParams(output_horizontal_force_cutoff_hz=0.0)
    lp = None
    zeroed = 0
    for r in _lifting_right_foot(body, PhysicsStage(body, p)):
        x = np.concatenate([r.root_residual_raw_wrench, r.foot_force_raw_world_N[1]])
        if lp is None:
            lp = np.stack([x, x])
        else:
            cascade_lowpass_update(lp, x, p.output_force_cutoff_hz, 1 / 30)
        res_lp, tail = lp[1][:6], lp[1][6:]
        R = _quat_to_R(r.q[3:7])
        if np.all(r.foot_force_world_N[1] == 0.0) and np.linalg.norm(tail) > 1.0:
            zeroed += 1
            np.testing.assert_allclose(R @ (r.root_residual_wrench[:3] - res_lp[:3]), tail, atol=0.02 * np.linalg.norm(tail) + 0.5)
        elif not np.all(r.foot_force_world_N[1] == 0.0):
            np.testing.assert_allclose(r.root_residual_wrench, res_lp, atol=1e-6)
    assert zeroed >= 3


def test_contact_points_are_where_the_forces_act(body):
    """``contact_point_world_m``: each link's two edge forces act at their normal-force
    weighted point, so the published per-link forces there have the published CoP, and the
    foot wrenches computed with these points give it too (standing on one foot, whose
    edges carry unequal loads; at the contact frames the CoP would be off)."""
    from mocap_nodes.core.pipeline import FootWrenches
    fw = FootWrenches(body)
    checked = 0
    for r in _lifting_right_foot(body, PhysicsStage(body, PhysicsParams())):
        f, app = r.contact_force_world_N, r.contact_point_world_m
        fz = f[:, 2]
        if fz.sum() < 0.5 * _weight(body):
            continue
        np.testing.assert_allclose((fz @ app[:, :2]) / fz.sum(), r.cop_world_m[:2], atol=1e-9)
        w = fw.compute(r.q, f, app)
        pin.framesForwardKinematics(fw.model, fw.data, r.q)
        M = np.zeros(3)
        F = np.zeros(3)
        for side, fid in enumerate(fw._foot_ids):
            oMf = fw.data.oMf[fid]
            f_w, m_w = oMf.rotation @ w[side, :3], oMf.rotation @ w[side, 3:]
            F += f_w
            M += m_w + np.cross(oMf.translation, f_w)
        # the soles lie on the floor (z ~ 0): the CoP from the total wrench about the origin
        np.testing.assert_allclose([-M[1] / F[2], M[0] / F[2]], r.cop_world_m[:2], atol=1e-3)
        checked += 1
    assert checked >= 30


@pytest.mark.parametrize("drift_rate", [0.0, None])
def test_contact_no_penetration_no_sliding_under_jitter(body, drift_rate):
    """Eq. 3.8 (rate 0): planted feet move at most sigma per axis; with the default target
    creep (contact_drift_*) at most sigma + contact_drift_max_mps, and they stay put."""
    p = PhysicsParams() if drift_rate is None else PhysicsParams(contact_drift_rate_hz=drift_rate)
    stage = PhysicsStage(body, p)
    q0 = body.neutral_q()
    stage.reset(q0)
    rng = np.random.default_rng(1)
    start = _contact_points(body, q0)
    prev = start
    max_step, min_h = 0.0, np.inf
    for _ in range(100):
        q = q0.copy()
        q[:3] += rng.normal(0.0, 0.002, 3)     # 2 mm root jitter
        q[7:] += rng.normal(0.0, 0.005, 35)    # ~0.3 deg joint jitter
        r = stage.step(q, None, ContactState.all_contacts(), DT, stationary=False)
        assert r.fallback is None, r.solver_status
        pts = _contact_points(body, r.q)
        min_h = min(min_h, float(pts[:, 2].min()))
        max_step = max(max_step, float(np.linalg.norm(pts[:, :2] - prev[:, :2], axis=1).max()))
        prev = pts
    assert min_h > -1e-3  # no penetration beyond 1 mm
    # |v_t|, |v_b| <= sigma (+ creep) per axis: at most sqrt(2) x that in the plane
    drift = p.contact_drift_max_mps if p.contact_drift_rate_hz > 0 else 0.0
    assert max_step <= math.sqrt(2.0) * (p.sliding_sigma_mps + drift) * DT + 1e-4
    assert np.linalg.norm(prev[:, :2] - start[:, :2], axis=1).max() < 0.03


def test_planted_feet_creep_towards_a_displaced_target(body):
    """contact_drift_*: feet planted 8 cm from where the kinematic target has them move
    towards it (at most sigma + contact_drift_max_mps per axis); with rate 0 only at sigma."""
    q0 = body.neutral_q()
    start = q0.copy()
    start[0] += 0.08
    target_pts = _contact_points(body, q0)
    dist = {}
    for rate in (0.0, PhysicsParams().contact_drift_rate_hz):
        p = PhysicsParams(contact_drift_rate_hz=rate)
        stage = PhysicsStage(body, p)
        stage.reset(start)
        prev = _contact_points(body, start)
        max_step = 0.0
        for _ in range(50):
            r = stage.step(q0, None, ContactState.all_contacts(), DT, stationary=False)
            assert r.fallback is None, r.solver_status
            pts = _contact_points(body, r.q)
            max_step = max(max_step, float(np.linalg.norm(pts[:, :2] - prev[:, :2], axis=1).max()))
            prev = pts
        dist[rate] = float(np.linalg.norm(prev[:, :2] - target_pts[:, :2], axis=1).max())
        assert max_step <= math.sqrt(2.0) * (p.sliding_sigma_mps + p.contact_drift_max_mps) * DT + 1e-4
    # rate 0: the plain eq. 3.8 bound lets them slide at most sqrt(2) sigma x 2 s = 5.7 cm
    assert dist[0.0] > 0.08 - math.sqrt(2.0) * PhysicsParams().sliding_sigma_mps * 50 * DT - 1e-3
    assert dist[PhysicsParams().contact_drift_rate_hz] < 0.5 * dist[0.0]


def test_pd_tracking_converges_to_static_target(body, stage):
    q0 = body.neutral_q()
    target = q0.copy()
    for side in "lr":
        target[_iq(body, f"{side}_shoulder_flexion")] = 0.6
        target[_iq(body, f"{side}_elbow_flexion")] = 0.8
    target[_iq(body, "neck_flexion")] = 0.2
    stage.reset(q0)
    errs = []
    for _ in range(60):
        r = stage.step(target, np.zeros(body.nv), ContactState.all_contacts(), DT, stationary=False)
        errs.append(np.abs(pin.difference(body.pinocchio[0], r.q, target)).max())
    assert errs[0] > 0.05          # it starts away from the target ...
    assert errs[-1] < 0.01         # ... and converges to it
    assert np.linalg.norm(r.v) < 0.05


def _single_support_pose(body):
    """Standing on the left foot: pelvis over the left foot (left leg by Newton IK keeping
    the left foot in its neutral pose), right leg lifted."""
    model, _ = body.pinocchio
    data = model.createData()
    q = body.neutral_q()
    foot = model.getFrameId(body.name("l_foot"))
    pin.framesForwardKinematics(model, data, q)
    target = data.oMf[foot].copy()
    names = ("hip_flexion", "hip_abduction", "hip_rotation", "knee_flexion", "ankle_flexion", "ankle_inversion")
    jids = [model.getJointId(body.name(f"l_{n}")) for n in names]
    iq, iv = [model.joints[j].idx_q for j in jids], [model.joints[j].idx_v for j in jids]
    q[1] += 0.075            # pelvis over the left foot (the foot centre is at y = 0.085 m)
    q[2] -= 0.01
    q[_iq(body, "r_hip_flexion")], q[_iq(body, "r_knee_flexion")] = 0.5, 1.0
    q[iq[3]] = 0.05
    for _ in range(50):
        pin.framesForwardKinematics(model, data, q)
        pin.computeJointJacobians(model, data, q)
        err = pin.log6(data.oMf[foot].actInv(target)).vector
        J = pin.getFrameJacobian(model, data, foot, pin.LOCAL)[:, iv]
        q[iq] += np.linalg.solve(J, err)
    assert np.linalg.norm(err) < 1e-9
    return q


def test_single_support_stance_is_stable(body, stage):
    q = _single_support_pose(body)
    flags = ContactState.from_flags(True, True, False, False)
    stage.reset(q)
    for _ in range(50):
        r = stage.step(q, None, flags, DT, stationary=True)
        assert r.fallback is None, r.solver_status
    assert r.contact_active.tolist() == [True, True, False, False]
    assert abs(r.foot_force_world_N[0, 2] - _weight(body)) < 0.02 * _weight(body)
    assert np.all(r.foot_force_world_N[1] == 0.0)
    assert np.linalg.norm(r.root_residual_wrench[:3]) < 0.02 * _weight(body)
    assert np.abs(pin.difference(body.pinocchio[0], r.q, q)).max() < 0.02
    assert r.balanced and not r.pose_corrected
    # the CoP lies within the sole: inside the left foot's base of support
    assert abs(r.cop_world_m[1] - 0.085) < 0.04


def test_pose_correction_leans_unbalanced_stationary_pose_back(body):
    stage = PhysicsStage(body, PhysicsParams(pose_correction_margin_m=0.0))  # the thesis' test
    q0 = body.neutral_q()
    # lean the whole body 12 deg forward about the toes' line: CoM ahead of the feet
    toes = _contact_points(body, q0)[[1, 3]].mean(axis=0)
    leaning = _leaned(q0, [0.0, 1.0, 0.0], toes, math.radians(12.0))
    flags = ContactState.all_contacts()
    stage.reset(q0)
    r = stage.step(leaning, None, flags, DT, stationary=True)
    assert r.pose_corrected
    leans = []
    for _ in range(40):
        r = stage.step(leaning, None, flags, DT, stationary=True)
        R_t = pin.XYZQUATToSE3(r.q_target[:7]).rotation
        leans.append(math.degrees(math.acos(np.clip(R_t[2, 2], -1, 1))))
    assert leans[-1] < 12.0 - 3.0            # leaned back by several degrees
    assert all(b <= a + 1e-9 for a, b in zip(leans, leans[1:]))  # monotonically
    assert r.counters["pose_corrections"] > 0
    # non-stationary: no correction, the target is the input
    r = stage.step(leaning, None, flags, DT, stationary=False)
    assert not r.pose_corrected
    np.testing.assert_allclose(r.q_target, leaning, atol=1e-12)


def test_pose_correction_does_not_lean_when_it_would_move_the_com_outwards(body):
    stage = PhysicsStage(body, PhysicsParams(pose_correction_margin_m=0.0))
    q0 = body.neutral_q()
    heels = _contact_points(body, q0)[[0, 2]].mean(axis=0)
    q = q0.copy()  # whole body 10 deg backwards (CoM behind the heels), trunk bent forward
    q[_iq(body, "lumbar_flexion")], q[_iq(body, "thoracic_flexion")] = 0.6, 0.36
    q = _leaned(q, [0.0, -1.0, 0.0], heels, math.radians(10.0))
    stage.reset(q)
    for _ in range(10):
        r = stage.step(q, None, ContactState.all_contacts(), DT, stationary=True)
    # uprighting the forward-leaning spine would push the CoM further back: no lean
    assert r.pose_corrected and stage._corrector.zeta_rad == 0.0
    np.testing.assert_allclose(r.q_target[3:7], q[3:7], atol=1e-12)


def test_pose_correction_margin(body):
    """Default margin: a CoM a few cm past the toes (Stage I noise) is left
    alone; one far outside it is corrected."""
    q0 = body.neutral_q()
    toes = _contact_points(body, q0)[[1, 3]].mean(axis=0)
    flags = ContactState.all_contacts()
    out = {}
    for deg in (10.0, 20.0):
        stage = PhysicsStage(body, PhysicsParams())
        q = _leaned(q0, [0.0, 1.0, 0.0], toes, math.radians(deg))
        stage.reset(q0)
        com = pin.centerOfMass(body.pinocchio[0], body.pinocchio[0].createData(), q)
        out[deg] = (com[0] - toes[0], stage.step(q, None, flags, DT, stationary=True).pose_corrected)
    assert 0.0 < out[10.0][0] < PhysicsParams().pose_correction_margin_m and not out[10.0][1]
    assert out[20.0][0] > PhysicsParams().pose_correction_margin_m + 0.05 and out[20.0][1]


def test_balanced_stationary_pose_is_not_corrected(body, stage):
    q0 = body.neutral_q()
    stage.reset(q0)
    r = stage.step(q0, None, ContactState.all_contacts(), DT, stationary=True)
    assert not r.pose_corrected and r.counters["pose_corrections"] == 0


# ----------------------------------------------------------------- failure handling
def test_nonfinite_input_holds_last_state(body, stage):
    q0 = body.neutral_q()
    stage.reset(q0)
    good = stage.step(q0, None, ContactState.all_contacts(), DT, False)
    bad = q0.copy()
    bad[10] = np.nan
    r = stage.step(bad, None, ContactState.all_contacts(), DT, False)
    assert r.fallback == "hold"
    assert r.counters["hold_nonfinite_input"] == 1
    np.testing.assert_allclose(r.q, good.q)
    assert np.all(np.isnan(r.tau_joint_Nm)) and np.all(np.isnan(r.contact_force_world_N))
    qd_bad = np.full(body.nv, np.inf)
    r = stage.step(q0, qd_bad, ContactState.all_contacts(), DT, False)
    assert r.fallback == "hold" and r.counters["hold_nonfinite_input"] == 2
    r = stage.step(q0, None, ContactState.all_contacts(), DT, False)  # recovers
    assert r.fallback is None and r.solver_status == "ok"


def test_nonfinite_input_before_any_state_gives_nan_not_exception(body, stage):
    r = stage.step(np.full(body.nq, np.nan), None, ContactState.all_contacts(), DT, False)
    assert r.fallback == "hold" and np.all(np.isnan(r.q))


def test_low_confidence_holds(body, stage):
    q0 = body.neutral_q()
    stage.reset(q0)
    r = stage.step(q0, None, ContactState.all_contacts(), DT, False, confidence=0.05)
    assert r.fallback == "hold" and r.counters["hold_low_confidence"] == 1
    r = stage.step(q0, None, ContactState.all_contacts(), DT, False, confidence=float("nan"))
    assert r.counters["hold_low_confidence"] == 2


def test_long_hold_reinitialises(body):
    stage = PhysicsStage(body, PhysicsParams(max_gap_s=0.2))
    q0 = body.neutral_q()
    stage.reset(q0)
    bad = np.full(body.nq, np.nan)
    for _ in range(6):
        stage.step(bad, None, ContactState.all_contacts(), DT, False)
    moved = q0.copy()
    moved[0] += 0.5
    r = stage.step(moved, None, ContactState.all_contacts(), DT, False)
    assert r.fallback == "reinit" and r.counters["reinit_after_hold"] == 1
    np.testing.assert_allclose(r.q, moved)


@pytest.mark.parametrize("dt, key", [(-0.04, "reinit_stamp_backwards"), (0.0, "reinit_stamp_backwards"),
                                     (float("nan"), "reinit_stamp_backwards"), (5.0, "reinit_time_jump")])
def test_bad_stamps_reinitialise(body, stage, dt, key):
    q0 = body.neutral_q()
    stage.reset(q0)
    stage.step(q0, None, ContactState.all_contacts(), DT, False)
    moved = q0.copy()
    moved[1] += 0.3
    r = stage.step(moved, None, ContactState.all_contacts(), dt, False)
    assert r.fallback == "reinit" and r.counters[key] == 1
    np.testing.assert_allclose(r.q, moved)  # re-initialised at the kinematic estimate
    r = stage.step(moved, None, ContactState.all_contacts(), DT, False)
    assert r.fallback is None


def test_first_frame_initialises(body, stage):
    q0 = body.neutral_q()
    r = stage.step(q0, None, ContactState.all_contacts(), DT, False)
    assert r.counters["init"] == 1 and r.fallback == "reinit" and r.solver_status == "ok"


def test_passthrough_outputs_the_kinematic_estimate_and_restarts(body, stage):
    q0 = body.neutral_q()
    stage.reset(q0)
    stage.step(q0, None, ContactState.all_contacts(), DT, False)
    moved = q0.copy()
    moved[0] += 0.2
    r = stage.passthrough(moved, np.zeros(body.nv), "waiting for contacts")
    assert r.fallback == "passthrough" and r.solver_status == "waiting for contacts"
    np.testing.assert_allclose(r.q, moved)
    assert np.all(np.isnan(r.tau_joint_Nm)) and np.all(np.isnan(r.foot_force_world_N))
    assert r.counters["passthrough"] == 1 and stage.state == (None, None)
    r = stage.step(moved, None, ContactState.all_contacts(), DT, False)  # starts at the estimate
    assert r.fallback == "reinit" and r.counters["init"] == 1
    np.testing.assert_allclose(r.q[:2], moved[:2], atol=1e-4)
    with pytest.raises(InputShapeError):
        stage.passthrough(np.zeros(5), None, "x")


@pytest.mark.parametrize("on_floor", [True, False])
def test_initialisation_places_a_floating_flagged_estimate_on_the_floor(body, on_floor):
    """A kinematic first frame 6 cm above the floor with Stage II contacts starts on the
    floor (init_on_floor); without flagged contacts (or with the switch off) it starts where
    it is; below the floor it is always lifted out."""
    stage = PhysicsStage(body, PhysicsParams(init_on_floor=on_floor))
    floating = body.neutral_q()
    floating[2] += 0.06
    r = stage.step(floating, None, ContactState.all_contacts(), DT, True)
    h, _ = stage.contact_heights(stage.state[0])
    assert r.fallback == "reinit"
    if on_floor:  # one simulated frame later: the flagged feet are still on the floor
        assert h.min() < 0.002
    else:
        assert h.min() > 0.05
    stage = PhysicsStage(body, PhysicsParams(init_on_floor=on_floor))
    stage.step(floating, None, ContactState(np.zeros(4)), DT, False)     # in the air: as given
    assert stage.contact_heights(stage.state[0])[0].min() > 0.05
    sunk = body.neutral_q()
    sunk[2] -= 0.03
    stage = PhysicsStage(body, PhysicsParams(init_on_floor=on_floor))
    stage.step(sunk, None, ContactState(np.zeros(4)), DT, False)
    assert abs(stage.contact_heights(stage.state[0])[0].min() - stage.params.floor_clearance_m) < 1e-9


def test_failed_realised_grf_solve_keeps_the_first_forces(body, monkeypatch):
    """Step 5b's GRF solve failing (every second call of the GRF QP: the first call of each
    sub-step is the one the motion needs) is counted and the sub-step publishes the
    first forces; no fallback, the motion is unchanged."""
    q0 = body.neutral_q()
    runs = {}
    for fail in (False, True):
        stage = PhysicsStage(body, PhysicsParams(output_force_cutoff_hz=0.0))
        stage.reset(q0)
        if fail:
            qp = stage._grf_qp(8)   # standing on all four links: 8 loaded edge points
            calls = {"n": 0}
            real = qp.solve

            def solve():
                calls["n"] += 1
                return QPResult(False, "forced failure") if calls["n"] % 2 == 0 else real()
            monkeypatch.setattr(qp, "solve", solve)
        r = stage.step(q0, None, ContactState.all_contacts(), DT, False)
        runs[fail] = r
    ok, failed = runs[False], runs[True]
    assert failed.solver_status == "ok" and failed.fallback is None
    assert failed.counters["grf_realised_failed"] == failed.substeps and ok.counters["grf_realised_failed"] == 0
    np.testing.assert_allclose(failed.q, ok.q, atol=1e-12)
    assert np.all(np.isfinite(failed.foot_force_world_N))
    assert failed.foot_force_world_N.sum(axis=0)[2] == pytest.approx(_weight(body), rel=0.05)


def test_qp_failure_falls_back_to_passthrough(body, stage, monkeypatch):
    q0 = body.neutral_q()
    stage.reset(q0)
    stage.step(q0, None, ContactState.all_contacts(), DT, False)
    monkeypatch.setattr(stage._pose_qp(0), "solve", lambda: QPResult(False, "forced failure"))
    target = q0.copy()
    target[0] += 0.01
    r = stage.step(target, None, ContactState.all_contacts(), DT, False)
    assert r.fallback == "passthrough" and r.solver_status.startswith("pose_failed")
    assert r.counters["pose_qp_failed"] == 1 and r.counters["passthrough"] == 1
    np.testing.assert_allclose(r.q, target)
    assert np.all(np.isnan(r.tau_joint_Nm))
    monkeypatch.undo()
    r = stage.step(target, None, ContactState.all_contacts(), DT, False)
    assert r.fallback is None  # re-initialised, running again


def test_lost_tracking_reinitialises(body, stage):
    q0 = body.neutral_q()
    stage.reset(q0)
    far = q0.copy()
    far[0] += 1.0  # the kinematic root jumps 1 m: physics cannot follow within a frame
    r = stage.step(far, np.zeros(body.nv), ContactState.all_contacts(), DT, False)
    assert r.fallback == "passthrough" and r.solver_status == "tracking lost"
    assert r.counters["tracking_lost"] == 1
    np.testing.assert_allclose(r.q, far)
    r = stage.step(far, np.zeros(body.nv), ContactState.all_contacts(), DT, False)
    assert r.fallback is None and abs(r.q[0] - far[0]) < 0.01


def test_a_target_jump_reinitialises_there(body, stage):
    """The kinematic root 1 m away from the previous frame's (another person under the id):
    re-initialised there with a passthrough frame, not dragged across by huge forces; a fast
    but possible motion (4 m/s) is simulated."""
    q0 = body.neutral_q()
    q = q0.copy()
    for _ in range(3):
        r = stage.step(q, None, ContactState.all_contacts(), DT, False)
    fast = q.copy()
    fast[0] += 4.0 * DT
    r = stage.step(fast, None, ContactState.all_contacts(), DT, False)
    assert r.fallback is None and r.counters["reinit_target_jump"] == 0
    far = fast.copy()
    far[1] += 1.0
    r = stage.step(far, None, ContactState.all_contacts(), DT, False)
    assert r.fallback == "reinit" and r.solver_status.startswith("target jumped")
    assert r.counters["reinit_target_jump"] == 1
    np.testing.assert_allclose(r.q[:3], far[:3], atol=0.05)  # placed on the floor there
    r = stage.step(far, None, ContactState.all_contacts(), DT, False)
    assert r.fallback is None and abs(r.q[1] - far[1]) < 0.05
    # a sprint at 10 m/s sampled at 15 fps (0.67 m per frame): a motion, not a jump
    run = PhysicsStage(body)
    for k in range(8):
        qk = q0.copy()
        qk[0] += 10.0 * k / 15.0
        r = run.step(qk, None, ContactState.all_contacts(), 1 / 15, False)
    assert r.counters["reinit_target_jump"] == 0
    off = PhysicsStage(body, PhysicsParams(target_jump_distance_m=None))
    for target in (q, q, far):
        r = off.step(target, None, ContactState.all_contacts(), DT, False)
    assert r.counters["reinit_target_jump"] == 0


def test_nan_contact_probabilities_count_and_mean_no_flag(body, stage):
    q0 = body.neutral_q()
    stage.reset(q0)
    r = stage.step(q0, None, ContactState(np.array([np.nan, 1.0, 1.0, 1.0])), DT, False)
    assert r.counters["bad_contact_input"] == 1
    # the NaN point is not flagged, but it touches the floor, so eq. 3.5 keeps it active
    assert r.contact_active.all()


def test_wrong_shapes_raise(body, stage):
    q0 = body.neutral_q()
    with pytest.raises(InputShapeError, match="expected shape"):
        stage.step(q0[:-1], None, ContactState.all_contacts(), DT, False)
    with pytest.raises(InputShapeError):
        stage.step(q0, np.zeros(5), ContactState.all_contacts(), DT, False)
    with pytest.raises(InputShapeError):
        ContactState(np.ones(3))
    with pytest.raises(InputShapeError):
        stage.reset(np.zeros(7))


@pytest.mark.parametrize("field, value", [("kp_joint", -1.0), ("iterations", 0), ("iterations", 2.5),
                                          ("friction_mu", float("nan")), ("qp_solver", "gurobi"),
                                          ("contact_threshold", 1.5), ("max_step_s", 0.0),
                                          ("pose_correction", "yes"), ("step_s", -0.01),
                                          ("output_force_cutoff_hz", -1.0),
                                          # a frame's cost stays bounded
                                          ("iterations", 10 ** 6), ("max_step_s", 1e-7), ("step_s", 1e-9)])
def test_bad_parameters_raise(body, field, value):
    with pytest.raises(ParameterError, match=field):
        PhysicsStage(body, PhysicsParams(**{field: value}))


def test_counters_have_all_keys(body, stage):
    assert set(stage.counters) == set(COUNTER_KEYS)


# ----------------------------------------------------------------- solvers, sub-steps
@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_each_solver_runs(body, solver):
    stage = PhysicsStage(body, PhysicsParams(qp_solver=solver))
    q0 = body.neutral_q()
    stage.reset(q0)
    for _ in range(5):
        r = stage.step(q0, None, ContactState.all_contacts(), DT, False)
    assert r.solver_status == "ok", r.solver_status
    assert abs(r.contact_force_world_N[:, 2].sum() - _weight(body)) < 0.01 * _weight(body)


@pytest.mark.parametrize("dt, n", [(0.04, 4), (1 / 30, 3), (0.1, 8)])
def test_substeps_cover_the_frame(body, stage, dt, n):
    q0 = body.neutral_q()
    stage.reset(q0)
    r = stage.step(q0, None, ContactState.all_contacts(), dt, False)
    assert r.substeps == n and r.substeps * r.step_s == pytest.approx(dt)


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_dense_qp_solution_and_infeasibility(solver):
    qp = DenseQP(3, 1, solver)
    qp.H[:] = 2.0 * np.eye(3)
    qp.g[:] = [-2.0, -4.0, 0.0]           # unconstrained optimum (1, 2, 0)
    qp.A[:] = [[1.0, 1.0, 0.0]]
    qp.uba[:] = 1.0                        # x0 + x1 <= 1 -> optimum (0, 1, 0)
    assert qp.solve().success
    np.testing.assert_allclose(qp.x, [0.0, 1.0, 0.0], atol=1e-4)
    qp.lbx[:] = 1.0                        # x >= 1 contradicts x0 + x1 <= 1
    assert not qp.solve().success


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_dense_qp_first_solve_with_bad_bounds_fails_cleanly(solver):
    # NaN / crossed bounds on the very first solve fail casadi's input checks (there are no
    # solver statistics yet): a failed QPResult, not an exception; the next good solve works
    qp = DenseQP(3, 1, solver)
    qp.H[:] = 2.0 * np.eye(3)
    qp.A[:] = [[1.0, 1.0, 0.0]]
    qp.lba[:], qp.uba[:] = np.nan, 1.0
    assert not qp.solve().success
    qp.lba[:], qp.uba[:] = 2.0, 1.0
    assert not qp.solve().success
    qp.lba[:] = -np.inf
    assert qp.solve().success


def test_absurd_frames_do_not_poison_the_following_ones(body):
    # one frame with an overflowing quaternion or a root 1e12 m away: held or reset, and
    # the good frames after it are simulated again at once (no velocity history kept)
    q0 = body.neutral_q()
    for k, v, params in ((slice(3, 7), 1e200, PhysicsParams()), (0, 1e12, PhysicsParams()),
                         (0, 1e12, PhysicsParams(target_jump_distance_m=None))):
        stage = PhysicsStage(body, params)
        for _ in range(3):
            stage.step(q0, None, ContactState.all_contacts(), 1 / 30, True)
        qb = q0.copy()
        qb[k] = v
        with np.errstate(all="ignore"):
            stage.step(qb, None, ContactState.all_contacts(), 1 / 30, True)
        status = [stage.step(q0, None, ContactState.all_contacts(), 1 / 30, True).solver_status for _ in range(10)]
        assert status[2:] == ["ok"] * 8, status
        r = stage.step(q0, None, ContactState.all_contacts(), 1 / 30, True)
        assert np.linalg.norm(r.q[3:7]) == pytest.approx(1.0)
        if k == 0:  # the far root: a target jump (re-init), or without that rule a velocity reset
            key = "reinit_target_jump" if params.target_jump_distance_m is not None else "target_velocity_reset"
            assert stage.counters[key] >= 1


def test_a_denormal_frame_interval_is_a_repeated_stamp(body):
    stage = PhysicsStage(body)
    q0 = body.neutral_q()
    stage.step(q0, None, ContactState.all_contacts(), 1 / 30, True)
    r = stage.step(q0, None, ContactState.all_contacts(), 5e-324, True)
    assert r.fallback == "reinit" and stage.counters["reinit_stamp_backwards"] == 1


def test_reset_refuses_a_zero_quaternion(body):
    q = body.neutral_q()
    q[3:7] = 0.0
    with pytest.raises(ParameterError, match="quaternion"):
        PhysicsStage(body).reset(q)


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_dense_qp_warm_start(solver):
    """A solved QP's primal and dual solution become the next solve's start, reset clears
    them, and a warm-started re-solve of a changed problem gives the cold solution; qpOASES
    (the one plugin that reports iterations) needs fewer iterations warm."""
    rng = np.random.default_rng(3)
    n, m = 30, 12
    M = rng.normal(size=(n, n))
    H, g, A = M @ M.T + 0.1 * np.eye(n), rng.normal(size=n), rng.normal(size=(m, n))

    def setup(qp, g):
        qp.H[:], qp.g[:], qp.A[:] = H, g, A
        qp.lba[:], qp.uba[:], qp.lbx[:], qp.ubx[:] = -0.5, 0.5, -0.3, 0.3

    qp = DenseQP(n, m, solver)
    setup(qp, g)
    assert qp.solve().success
    iters_cold = qp.solver_stats().get("iter_count", -1)
    np.testing.assert_array_equal(qp._in["x0"], qp.x)             # the next solve starts here
    assert np.any(qp._in["lam_x0"] != 0.0) or np.any(qp._in["lam_a0"] != 0.0)  # active bounds' duals
    g2 = g + 1e-3 * rng.normal(size=n)
    setup(qp, g2)
    assert qp.solve().success
    warm_x, iters_warm = qp.x.copy(), qp.solver_stats().get("iter_count", -1)
    cold = DenseQP(n, m, solver)
    setup(cold, g2)
    assert cold.solve().success
    np.testing.assert_allclose(warm_x, cold.x, atol=2e-3 if solver in ("osqp", "proxqp") else 1e-6)
    qp.reset_warm_start()
    assert not np.any(qp._in["x0"]) and not np.any(qp._in["lam_x0"]) and not np.any(qp._in["lam_a0"])
    if solver == "qpoases":
        assert iters_cold > 5 and iters_warm < iters_cold


# ----------------------------------------------------------------- geometry helpers
def test_floor_collision_matches_coal(body, stage):
    import coal
    model, geom = body.pinocchio
    q = body.neutral_q()
    q[2] += 0.02
    q[_iq(body, "l_ankle_flexion")] = 0.3  # toes up: heel sphere lowest
    q[_iq(body, "r_ankle_inversion")] = 0.2
    _, dist = stage.contact_heights(q)
    data, gdata = model.createData(), geom.createData()
    pin.updateGeometryPlacements(model, data, geom, gdata, q)
    plane = coal.Halfspace(np.array([0.0, 0.0, 1.0]), 0.0)
    for j, c_off in enumerate(stage._sphere_c):
        fid = stage._fid[j]
        # the sphere geometry attached to this contact frame's joint, nearest to the frame
        cands = [k for k, go in enumerate(geom.geometryObjects)
                 if go.parentJoint == model.frames[fid].parentJoint and isinstance(go.geometry, coal.Sphere)]
        pin.framesForwardKinematics(model, data, q)
        k = min(cands, key=lambda k: np.linalg.norm(gdata.oMg[k].translation
                                                    - data.oMf[fid].act(c_off)))
        req, res = coal.DistanceRequest(), coal.DistanceResult()
        d = coal.distance(geom.geometryObjects[k].geometry, coal.Transform3s(gdata.oMg[k].rotation, gdata.oMg[k].translation),
                          plane, coal.Transform3s(), req, res)
        assert dist[j] == pytest.approx(d, abs=1e-9)


def test_contact_jacobians_match_finite_differences(body):
    plane = FloorPlane(np.array([0.1, -0.2, 1.0]), 0.05)  # tilted: plane axes are exercised
    stage = PhysicsStage(body, PhysicsParams(), ground_plane=plane)
    model, data = stage.model, stage.data
    rng = np.random.default_rng(5)
    q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
    v = rng.normal(size=model.nv)

    def geometry(qq):
        pin.computeJointJacobians(model, data, qq)
        pin.updateFramePlacements(model, data)
        return stage._contact_geometry()

    eps = 1e-6
    g0 = geometry(q)
    gp, gm = geometry(pin.integrate(model, q, v * eps)), geometry(pin.integrate(model, q, -v * eps))
    R = plane.R_world_plane
    # edge point velocities (world) and centre height rates
    np.testing.assert_allclose((g0.J_edge_plane @ v) @ R.T, (gp.edge_world_m - gm.edge_world_m) / (2 * eps),
                               atol=1e-6)
    np.testing.assert_allclose((g0.J_centre_plane @ v)[:, 2], (gp.height_m - gm.height_m) / (2 * eps), atol=1e-6)
    # the two edges of a link lie half a sole width to either side of its centre
    mid = g0.edge_world_m.reshape(4, 2, 3).mean(axis=1)
    np.testing.assert_allclose(plane.height(mid), g0.height_m, atol=1e-12)
    half = np.linalg.norm(np.diff(g0.edge_world_m.reshape(4, 2, 3), axis=1), axis=2) / 2
    np.testing.assert_allclose(half.ravel(), stage._half_width)


def test_finite_difference_velocity_inverts_integration(body):
    model, _ = body.pinocchio
    rng = np.random.default_rng(3)
    q_prev = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
    v = rng.normal(size=model.nv)
    q = pin.integrate(model, q_prev, v * 0.04)
    v_fd = finite_difference_velocity(model, q_prev, q, 0.04)
    np.testing.assert_allclose(pin.integrate(model, q, -v_fd * 0.04), q_prev, atol=1e-9)
    with pytest.raises(ParameterError):
        finite_difference_velocity(model, q_prev, q, 0.0)


def test_support_polygon_and_cop():
    plane = FloorPlane()
    pts = np.array([[0.0, 0.1, 0.0], [0.2, 0.1, 0.0], [0.0, -0.1, 0.0], [0.2, -0.1, 0.0]])
    lat = np.tile([0.0, 1.0, 0.0], (4, 1))
    poly = support_polygon(pts, lat, 0.05, plane)
    assert poly.contains(np.array([0.1, 0.0])) and poly.contains(np.array([0.1, 0.149]))
    assert not poly.contains(np.array([0.25, 0.0]))
    one = support_polygon(pts[:1], lat[:1], 0.05, plane)  # a single point: a segment
    assert one.equations is None and not one.contains(np.array([0.0, 0.1]))
    cop = centre_of_pressure(pts, np.array([1.0, 1.0, 0.0, 2.0]), plane, min_force_N=1.0)
    np.testing.assert_allclose(cop, [0.15, 0.0, 0.0])
    assert np.all(np.isnan(centre_of_pressure(pts, np.zeros(4), plane, 1.0)))


def test_floor_plane_from_transform_and_validation():
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.3]
    plane = FloorPlane.from_any(type("GP", (), {"T_world_plane": T})())
    assert plane.height(np.array([1.0, 2.0, 0.5])) == pytest.approx(0.2)
    tilted = FloorPlane(np.array([0.0, 0.1, 1.0]), 0.0)
    R = tilted.R_world_plane
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    with pytest.raises(ParameterError):
        FloorPlane(np.zeros(3), 0.0)
    with pytest.raises(ParameterError):
        FloorPlane.from_any("floor")
    from mocap_nodes.core.ground_plane import GroundPlane
    cam_plane = GroundPlane.from_camera_height_pitch(1.5, 0.3)  # camera frame; world floor z = 0
    assert FloorPlane.from_any(cam_plane).height(np.array([0.0, 0.0, 0.4])) == pytest.approx(0.4)


def test_raised_floor_plane_supports_the_body(body):
    plane = FloorPlane(np.array([0.0, 0.0, 1.0]), 0.25)  # standing on a 25 cm platform
    stage = PhysicsStage(body, PhysicsParams(), ground_plane=plane)
    q = body.neutral_q()
    q[2] += 0.25
    stage.reset(q)
    for _ in range(10):
        r = stage.step(q, None, ContactState.all_contacts(), DT, False)
    assert r.contact_active.all()
    assert abs(r.contact_force_world_N[:, 2].sum() - _weight(body)) < 0.01 * _weight(body)
    assert r.cop_world_m[2] == pytest.approx(0.25)


def test_mujoco_standing_grf_per_foot_with_exact_kinematics():
    """Exact MuJoCo kinematics and contact labels of quiet standing (bench.sim stand_sway,
    small subject; simulated once and cached in bench/data/scenarios): the per-foot GRF of
    the raw frame means matches MuJoCo's within 3 % BW (RMSE over stance frames). Without
    ``grf_from_realised`` (and without the split prior, which would hide it) the published
    forces are those of the desired accelerations, which the planted feet do not let
    happen: the load moves between the feet, > 4 % BW."""
    from bench.sim import generate_to_file, load
    from mocap_nodes.core import metrics
    rec = load(generate_to_file("stand_sway", "small", 0, out_dir="bench/data/scenarios"))
    assert rec["consistent"], rec["notes"]
    body = build_body(rec["height_m"], rec["mass_kg"], rec["person_id"])
    Q, V = np.asarray(rec["q"], float), np.asarray(rec["v"], float)
    labels = np.asarray(rec["contact_labels"], float)
    err = {}
    for realised in (True, False):
        stage = PhysicsStage(body, PhysicsParams(grf_from_realised=realised,
                                                 grf_split_prior_weight=PhysicsParams().grf_split_prior_weight
                                                 if realised else 0.0))
        raw = np.array([stage.step(Q[k], V[k], ContactState(labels[k]), 1.0 / float(rec["fps"]), False)
                        .foot_force_raw_world_N for k in range(len(Q))])
        err[realised] = metrics.grf_rmse(raw, np.asarray(rec["foot_force_world"], float), rec["mass_kg"]).total_pct_bw
    assert err[True] < 3.0, err
    assert err[False] > 4.0, err


@pytest.mark.parametrize("realised", [True, False])
def test_unreachable_knee_targets_keep_the_cop_under_the_com(body, realised):
    """Both knee targets 3 deg more bent than the planted feet and the root target allow: the
    body stays still, so its forces must put the CoP under the CoM and carry the weight. The
    forces of the realised motion (``grf_from_realised``) do; those of the desired
    accelerations (False) put the CoP centimetres away."""
    model, _ = body.pinocchio
    q0 = body.neutral_q()
    q = q0.copy()
    for side in "lr":
        q[_iq(body, f"{side}_knee_flexion")] += math.radians(3.0)
    stage = PhysicsStage(body, PhysicsParams(grf_from_realised=realised, output_force_cutoff_hz=0.0))
    stage.reset(q0)
    for _ in range(60):
        r = stage.step(q, None, ContactState.all_contacts(), 1 / 30, stationary=False)
    assert r.solver_status == "ok" and np.abs(r.v).max() < 1e-3      # at rest
    offset = np.linalg.norm(r.cop_world_m[:2] - r.com_world_m[:2])
    if realised:
        assert offset < 0.005
        assert np.linalg.norm(r.root_residual_wrench[:3]) < 0.01 * _weight(body)
        assert r.contact_force_world_N.sum(axis=0)[2] == pytest.approx(_weight(body), rel=0.01)
    else:
        assert offset > 0.02


@pytest.mark.parametrize("weight", [0.0, 1e-3])
def test_double_support_split_prior_follows_the_lever_rule(body, weight):
    """Trunk bent 20 deg sideways, both feet planted, at rest: eq. 3.6 fixes the CoP under the
    CoM but not how the two feet share the load (each foot's CoP may move across its sole).
    With ``grf_split_prior_weight`` the share is the lever rule of the CoM between the soles'
    centres; the CoP, the body weight and the root residual are the same with and without."""
    q = body.neutral_q()
    for name in ("lumbar_lateral", "thoracic_lateral"):
        q[_iq(body, name)] += math.radians(10.0)
    stage = PhysicsStage(body, PhysicsParams(grf_split_prior_weight=weight, output_force_cutoff_hz=0.0))
    stage.reset(q)
    for _ in range(40):
        r = stage.step(q, None, ContactState.all_contacts(), 1 / 30, stationary=True)
    assert r.solver_status == "ok" and np.abs(r.v).max() < 1e-3
    assert r.contact_force_world_N.sum(axis=0)[2] == pytest.approx(_weight(body), rel=0.01)
    np.testing.assert_allclose(r.cop_world_m[:2], r.com_world_m[:2], atol=5e-3)
    assert np.linalg.norm(r.root_residual_wrench[:3]) < 0.01 * _weight(body)
    soles = _contact_points(body, r.q)[:, :2]
    c_l, c_r = soles[0:2].mean(axis=0), soles[2:4].mean(axis=0)
    d = c_r - c_l
    share_lever = float(np.dot(r.com_world_m[:2] - c_l, d) / (d @ d))
    share = r.foot_force_world_N[1, 2] / r.foot_force_world_N[:, 2].sum()
    assert abs(share_lever - 0.5) > 0.1        # the lean moves the CoM well off the middle
    if weight > 0.0:
        assert share == pytest.approx(share_lever, abs=0.02)
    else:
        assert abs(share - share_lever) > 0.02  # min-norm split (0.63 vs 0.67): another static answer


@pytest.mark.parametrize("stationary, hold, held", [(True, True, True), (True, False, False), (False, True, False)])
def test_stationary_person_keeps_a_flagged_foot_planted(body, stationary, hold, held):
    """All four contacts flagged while Stage I's target lifts the left heel 66 mm in 0.1 s (a
    monocular glitch of a standing person's foot): with ``hold_contacts_when_stationary`` and
    Stage II reporting the person stationary, the flagged heel stays on the floor (it may
    separate at ``liftoff_sigma_mps`` only); otherwise its rising target frees it."""
    q0 = body.neutral_q()
    q1 = q0.copy()
    q1[_iq(body, "l_knee_flexion")] += math.radians(40.0)
    q1[_iq(body, "l_hip_flexion")] += math.radians(20.0)
    stage = PhysicsStage(body, PhysicsParams(hold_contacts_when_stationary=hold))
    stage.reset(q0)
    for _ in range(20):
        stage.step(q0, None, ContactState.all_contacts(), 1 / 30, stationary=stationary)
    for k in range(10):
        r = stage.step(q0 + min(1.0, (k + 1) / 3) * (q1 - q0), None, ContactState.all_contacts(), 1 / 30,
                       stationary=stationary)
    assert r.solver_status == "ok"
    assert stage.contact_heights(q1)[0][0] > 0.06   # the target's heel
    heel_m = stage.contact_heights(r.q)[0][0]
    if held:
        assert heel_m < 0.01
    else:
        assert heel_m > 0.04


# ----------------------------------------------------------------- lean prior
def _com_offset_along(body, q, e):
    """CoM minus sole-point centroid along the horizontal unit vector e [m]."""
    model, _ = body.pinocchio
    com = pin.centerOfMass(model, model.createData(), q)
    c = _contact_points(body, q).mean(axis=0)
    return float((com - c)[:2] @ e[:2])


@pytest.mark.parametrize("camera", [(3.5, 0.0, 1.4), (0.5, -3.0, 2.2)])
def test_lean_prior_removes_a_lean_the_camera_cannot_see(body, camera):
    """A standing target leaned 4 deg away from the camera about its hips (the monocular
    artefact): with the camera position the prior brings the CoM back over the middle of
    the feet along the viewing direction; without it the target stays leaned."""
    q0 = body.neutral_q()
    cam = np.array(camera)
    feet = _contact_points(body, q0).mean(axis=0)
    e = feet - cam
    e[2] = 0.0
    e /= np.linalg.norm(e)
    hips = q0[:3].copy()
    leaned = _leaned(q0, np.cross([0.0, 0.0, 1.0], e), hips, math.radians(4.0))
    assert _com_offset_along(body, leaned, e) > 0.05  # CoM 5+ cm behind the feet, seen from the camera
    with_prior, without = PhysicsStage(body, PhysicsParams()), PhysicsStage(body, PhysicsParams())
    for stage in (with_prior, without):
        stage.reset(leaned)
    for _ in range(150):
        r = with_prior.step(leaned, None, ContactState.all_contacts(), 1 / 30, stationary=True,
                            camera_position_world_m=cam)
        r0 = without.step(leaned, None, ContactState.all_contacts(), 1 / 30, stationary=True)
    assert r.solver_status == "ok"
    assert abs(_com_offset_along(body, r.q_target, e)) < 0.015
    assert with_prior.lean_prior_rad > math.radians(3.0) and without.lean_prior_rad == 0.0
    assert abs(_com_offset_along(body, r.q, e)) < 0.03
    np.testing.assert_allclose(r0.q_target, leaned, atol=1e-12)
    assert r.counters["lean_prior_updates"] == 150 and r0.counters["lean_prior_updates"] == 0
    # the lateral offset is not touched, the feet stay on the floor
    lat = np.cross([0.0, 0.0, 1.0], e)
    assert abs(_com_offset_along(body, r.q_target, lat) - _com_offset_along(body, leaned, lat)) < 1e-3
    # the soles keep their mean height (the rotation pitches them by the lean only)
    assert abs(_contact_points(body, r.q_target)[:, 2].mean() - _contact_points(body, leaned)[:, 2].mean()) < 0.003


def test_lean_prior_learns_only_from_standing_still_on_both_feet(body):
    q0 = body.neutral_q()
    cam = np.array([3.5, 0.0, 1.4])
    stage = PhysicsStage(body, PhysicsParams())
    stage.reset(q0)
    left_only = ContactState.from_flags(True, True, False, False)
    for flags, stationary in ((ContactState.all_contacts(), False), (left_only, True)):
        for _ in range(5):
            r = stage.step(q0, None, flags, 1 / 30, stationary=stationary, camera_position_world_m=cam)
    assert r.counters["lean_prior_updates"] == 0
    # a squatting (low CoM) target does not count either
    squat = q0.copy()
    for side in "lr":
        squat[_iq(body, f"{side}_hip_flexion")] += math.radians(80.0)
        squat[_iq(body, f"{side}_knee_flexion")] += math.radians(120.0)
    squat[2] -= _contact_points(body, squat)[:, 2].min()  # soles back on the floor
    r = stage.step(squat, None, ContactState.all_contacts(), 1 / 30, stationary=True, camera_position_world_m=cam)
    assert r.counters["lean_prior_updates"] == 0
    # nor holding the hands out in front (they may carry a load the body leans against)
    reach = q0.copy()
    for side in "lr":
        reach[_iq(body, f"{side}_shoulder_flexion")] += math.radians(70.0)
    for sign in (1.0, -1.0):
        reach_s = q0 + sign * (reach - q0)
        r = stage.step(reach_s, None, ContactState.all_contacts(), 1 / 30, stationary=True,
                       camera_position_world_m=cam)
        assert r.counters["lean_prior_updates"] == 0
    r = stage.step(q0, None, ContactState.all_contacts(), 1 / 30, stationary=True, camera_position_world_m=cam)
    assert r.counters["lean_prior_updates"] == 1


@pytest.mark.parametrize("cam", [np.array([np.nan, 0.0, 1.0]), np.zeros(2), "here"])
def test_lean_prior_bad_camera_position_is_counted(body, cam):
    q0 = body.neutral_q()
    stage = PhysicsStage(body, PhysicsParams())
    stage.reset(q0)
    r = stage.step(q0, None, ContactState.all_contacts(), 1 / 30, stationary=True, camera_position_world_m=cam)
    assert r.solver_status == "ok"
    assert r.counters["bad_camera_position"] == 1 and r.counters["lean_prior_updates"] == 0
    np.testing.assert_allclose(r.q_target, q0, atol=1e-12)


def test_lean_prior_estimate_forgets_and_shrinks():
    plane = FloorPlane()
    prior = LeanPrior(tau_s=10.0, prior_frames=10.0, min_com_height_ratio=0.8)
    soles = np.array([[-0.05, 0.1, 0.0], [0.15, 0.1, 0.0], [-0.05, -0.1, 0.0], [0.15, -0.1, 0.0]])
    centre = np.array([0.05, 0.0, 0.0])  # the soles' centroid on the floor
    e = np.array([1.0, 0.0, 0.0])
    com = np.array([0.05 + 0.9 * math.tan(0.05), 0.0, 0.9])  # 0.05 rad away from the camera
    assert prior.lean_rad == 0.0
    assert not prior.update(1 / 30, com, centre, e, plane, 0.9, qualifies=False)
    assert not prior.update(1 / 30, com * [1, 1, 0.5], centre, e, plane, 0.9, qualifies=True)  # low CoM
    assert not prior.update(1 / 30, com + [0.3, 0, 0], centre, e, plane, 0.9, qualifies=True)  # off the feet
    assert prior.update(1 / 30, com, centre, e, plane, 0.9, qualifies=True)
    assert prior.lean_rad == pytest.approx(0.05 / 11)  # shrunk by the 10 prior frames
    for _ in range(600):
        prior.update(1 / 30, com, centre, e, plane, 0.9, qualifies=True)
    assert prior.lean_rad == pytest.approx(0.05, rel=0.05)
    for _ in range(1800):  # 60 s without qualifying frames: the evidence fades towards 0
        prior.update(1 / 30, com, centre, e, plane, 0.9, qualifies=False)
    assert 0.0 < prior.lean_rad < 0.05 * 0.2
    prior.reset()
    assert prior.lean_rad == 0.0
    cam_above = np.array([0.05, 0.1, 3.0])
    assert prior.viewing_axis(soles.mean(axis=0), cam_above, plane) is None
    for bad in ({"tau_s": 0.0}, {"prior_frames": -1.0}, {"min_com_height_ratio": float("nan")},
                {"max_lean_rad": 0.0}):
        with pytest.raises(ParameterError):
            LeanPrior(**bad)


def test_lean_prior_pivot_moves_the_image_least():
    """The pivot minimises the first-order image motion of a small rotation about the axis
    across the viewing direction: rotating about it moves the projections of a standing
    body's points less than rotating about the feet or the hips."""
    rng = np.random.default_rng(3)
    plane = FloorPlane()
    X = np.column_stack([rng.uniform(-0.15, 0.15, 40), rng.uniform(-0.25, 0.25, 40), rng.uniform(0.0, 1.75, 40)])
    X[:4, 2] = 0.0
    cam = np.array([3.5, 0.4, 1.4])
    centre = np.array([X[:4, 0].mean(), X[:4, 1].mean(), 0.0])
    e = centre - cam
    e[2] = 0.0
    e /= np.linalg.norm(e)
    axis = np.cross(plane.normal_world, e)

    def image_motion(pivot, angle=math.radians(0.5)):
        """RMS change of the points' viewing rays (unit vectors from the camera) [rad]."""
        R = pin.exp3(axis * angle)
        Y = (X - pivot) @ R.T + pivot
        ray = lambda P: (P - cam) / np.linalg.norm(P - cam, axis=1)[:, None]
        return float(np.sqrt(np.mean(np.sum((ray(Y) - ray(X)) ** 2, axis=1))))

    p = LeanPrior.pivot(X, cam, centre, e, plane)
    np.testing.assert_allclose(p[:2], centre[:2], atol=1e-12)  # above the sole centre
    assert 0.0 < p[2] < 0.9
    m_p = image_motion(p)
    for h in np.linspace(0.0, 1.8, 37):  # the feet, the hips, ... any other height
        if abs(h - p[2]) > 0.01:
            assert m_p < image_motion(centre + h * plane.normal_world)


def test_force_model_reproduces_mujoco_walking_forces_from_the_exact_motion():
    """The stage's force model (eq. 3.6's Newton-Euler rows of the floating base, forces at the
    sole edge points of the labelled links, its moment weight and regularisation) applied to the
    *exact* motion of the MuJoCo walk (bench.sim walk, small subject; a by central differences)
    reproduces MuJoCo's per-foot forces within 6 % BW: how double support divides the load is
    not what limits the walking GRF. The PD-tracking stage fed the same q, v and labels is
    further off (its simulated accelerations lag the target's; bench.grf_exact)."""
    from bench.grf_exact import exact_input, inverse_dynamics_forces, stage_replay
    from bench.sim import generate_to_file, load
    from mocap_nodes.core import metrics
    rec = load(generate_to_file("walk", "small", 0, out_dir="bench/data/scenarios"))
    assert rec["consistent"], rec["notes"]
    body, Q, V, labels, gt, dt = exact_input(rec)
    stage = PhysicsStage(body, PhysicsParams())
    forces = inverse_dynamics_forces(stage, Q, V, np.gradient(V, dt, axis=0), labels)
    err_id = metrics.grf_rmse(forces, gt, rec["mass_kg"]).total_pct_bw
    loaded = labels.reshape(-1, 2, 2).any(axis=2)
    assert np.all(forces[~loaded] == 0.0)            # no force on a foot without a labelled link
    raw = np.array([r.foot_force_raw_world_N for r in stage_replay(stage, Q, V, labels, dt)])
    err_stage = metrics.grf_rmse(raw, gt, rec["mass_kg"]).total_pct_bw
    assert err_id < 6.0, err_id
    assert err_stage > err_id + 5.0, (err_stage, err_id)


def test_unobserved_feet_pause_the_lean_prior_and_the_pose_correction(body):
    """feet_observed: while no foot is observed (an upper-body view) the two balance rules
    that read the target's feet as an observation pause (one occluded foot does not pause
    them); the frame is simulated as usual."""
    q0 = body.neutral_q()
    cam = np.array([3.5, 0.0, 1.4])
    toes = _contact_points(body, q0)[[1, 3]].mean(axis=0)
    leaning = _leaned(q0, [0.0, 1.0, 0.0], toes, math.radians(20.0))  # CoM far past the toes
    flags = ContactState.all_contacts()
    for seen, learns in (([False, False], False), ([True, False], True), ([True, True], True), (None, True)):
        stage = PhysicsStage(body, PhysicsParams())
        stage.reset(q0)
        r = stage.step(q0, None, flags, 1 / 30, stationary=True, camera_position_world_m=cam, feet_observed=seen)
        assert r.solver_status == "ok" and r.fallback is None
        assert (r.counters["lean_prior_updates"] == 1) == learns
        assert r.counters["feet_unobserved"] == (0 if learns else 1)
        r = stage.step(leaning, None, flags, 1 / 30, stationary=True, feet_observed=seen)
        assert r.pose_corrected == learns
        if not learns:
            np.testing.assert_allclose(r.q_target, leaning, atol=1e-12)


@pytest.mark.parametrize("seen", [[True], np.ones((2, 2), bool), [True, True, True, True]])
def test_feet_observed_of_a_wrong_shape_is_refused(body, seen):
    stage = PhysicsStage(body, PhysicsParams())
    stage.reset(body.neutral_q())
    with pytest.raises(InputShapeError, match="feet_observed"):
        stage.step(body.neutral_q(), None, ContactState.all_contacts(), DT, stationary=True, feet_observed=seen)
