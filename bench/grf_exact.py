"""Study ``grf_exact`` (issue 4): where the per-foot GRF error of Stage III sits when its input
is exact.

``python -m bench.run grf_exact`` (``make bench-grf_exact``, ~1 min; not part of the test run).
On the MuJoCo records of ``stand_sway``, ``squat`` and ``walk`` (both subjects, sim seed 0),
with the record's exact q, v and contact labels as input, per-foot GRF RMSE [% BW] against
MuJoCo's contact forces (``metrics.grf_rmse``, unfiltered) of:

``stage``
    :class:`PhysicsStage` fed q, v and the labels frame by frame (its unfiltered frame means,
    ``foot_force_raw_world_N``): the forces of the PD-tracking simulation;
``stage_next_frame``
    the same forces one frame later (frame k scored with the forces of step k + 1);
``inverse_dynamics_exact``
    frame-level inverse dynamics of the *exact* motion with the stage's force model: the
    Newton-Euler rows of the floating base ``M[:6] a + h[:6] = J_1^T lambda`` (a = central
    differences of v), one force per sole edge point of each labelled link (the stage's
    contact points), force rows weight 1, moment rows the stage's moment weight, the
    stage's ``grf_regularisation``, ``lambda_n >= 0`` (the friction pyramid left out);
``inverse_dynamics_physics_{central,backward,forward}``
    the same inverse dynamics of the *stage's own output trajectory* (its q, v per frame),
    accelerations by central / backward / forward differences of its v.

``monocular``: on the ``walk`` records through the ``physics`` benchmark's pipeline (monocular
error model, learned contacts), the published per-foot GRF (``published``) against the same
inverse dynamics of the stage's output trajectory (central differences, the links the stage
found active), unfiltered (``inverse_dynamics_physics_central``) and zero-phase low-passed
(2nd-order Butterworth, 2 Hz forward-backward, offline: ``..._2hz_zero_phase``).

A split of the load that the force model gets wrong would show in ``inverse_dynamics_exact``;
the difference between it and ``stage`` is what the simulated motion's accelerations add
(PhysCap tracks the kinematics by PD control, so its accelerations lag the target's).
"""
from __future__ import annotations

import time

import numpy as np

RECORDS = tuple((s, p) for s in ("stand_sway", "squat", "walk") for p in ("small", "large"))
METHODS = ("stage", "stage_next_frame", "inverse_dynamics_exact", "inverse_dynamics_physics_central",
           "inverse_dynamics_physics_backward", "inverse_dynamics_physics_forward")


def inverse_dynamics_forces(stage, Q: np.ndarray, V: np.ndarray, A: np.ndarray, links: np.ndarray) -> np.ndarray:
    """Per-foot forces (T, 2, 3) [N, world] that make the floating base of ``stage``'s body follow
    q, v, a = ``Q`` (T, 42), ``V``, ``A`` (T, 41) [pinocchio convention], carried at the sole edge
    points of the links ``links`` (T, 4) bool (least squares, see the module docstring)."""
    import pinocchio as pin
    from scipy.optimize import lsq_linear
    p = stage.params
    w_moment = p.grf_moment_weight if p.grf_moment_weight is not None else (
        (p.w_tau_root_moment if p.w_tau_root_moment is not None else p.w_tau_root) / p.w_tau_root)
    row_w = np.sqrt(np.array([1.0, 1.0, 1.0, w_moment, w_moment, w_moment]))
    model, data = stage.model, stage.data
    R_world_plane = stage.plane.R_world_plane
    out = np.zeros((len(Q), 2, 3))
    for k in range(len(Q)):
        pts = np.flatnonzero(np.repeat(np.asarray(links[k], bool), 2))  # 2 edge points per link
        if not len(pts):
            continue
        M = pin.crba(model, data, Q[k])
        h = pin.nonLinearEffects(model, data, Q[k], V[k])
        pin.computeJointJacobians(model, data, Q[k])
        pin.updateFramePlacements(model, data)
        geo = stage._contact_geometry()
        A6 = geo.J_edge_plane[pts][:, :, :6].reshape(-1, 6).T  # (6, 3 k), plane axes (t, b, n)
        n = A6.shape[1]
        lower = np.full(n, -np.inf)
        lower[2::3] = 0.0
        sol = lsq_linear(np.vstack([A6 * row_w[:, None], np.sqrt(p.grf_regularisation) * np.eye(n)]),
                         np.concatenate([(M[:6] @ A[k] + h[:6]) * row_w, np.zeros(n)]),
                         bounds=(lower, np.full(n, np.inf)))
        for point, lam in zip(pts, sol.x.reshape(-1, 3)):
            out[k, point // 4] += R_world_plane @ lam  # points 0-3 left foot, 4-7 right
    return out


def exact_input(record) -> tuple:
    """(body, Q (T, 42), V (T, 41), contact labels (T, 4) bool, MuJoCo's per-foot forces
    (T, 2, 3) [N, world], dt [s]) of a ``bench.sim`` record."""
    from mocap_nodes.core.body_model import build_body
    body = build_body(record["height_m"], record["mass_kg"], record["person_id"])
    return (body, np.asarray(record["q"], float), np.asarray(record["v"], float),
            np.asarray(record["contact_labels"], bool), np.asarray(record["foot_force_world"], float),
            1.0 / float(record["fps"]))


def stage_replay(stage, Q: np.ndarray, V: np.ndarray, labels: np.ndarray, dt: float) -> list:
    """``stage`` (a PhysicsStage) fed q, v and the labels frame by frame: its PhysicsResults."""
    from mocap_nodes.core.physics import ContactState
    return [stage.step(Q[k], V[k], ContactState(labels[k].astype(float)), dt, False) for k in range(len(Q))]


def run(records=RECORDS) -> dict:
    from bench import sim
    from mocap_nodes.core import metrics
    from mocap_nodes.core.physics import PhysicsParams, PhysicsStage

    from .scenarios import SIM_CACHE_DIR
    t0 = time.perf_counter()
    results = {}
    for scenario, subject in records:
        rec = sim.load(sim.generate_to_file(scenario, subject, 0, out_dir=str(SIM_CACHE_DIR)))
        if not rec.get("consistent", False):
            continue
        body, Q, V, labels, gt, dt = exact_input(rec)
        steps = stage_replay(PhysicsStage(body, PhysicsParams()), Q, V, labels, dt)
        raw = np.array([r.foot_force_raw_world_N for r in steps])
        Qp, Vp = np.array([r.q for r in steps]), np.array([r.v for r in steps])
        dV = np.diff(Vp, axis=0) / dt
        solver = PhysicsStage(body, PhysicsParams())  # its model and contact geometry only
        forces = {
            "stage": (raw, gt),
            "stage_next_frame": (raw[1:], gt[:-1]),
            "inverse_dynamics_exact": (inverse_dynamics_forces(solver, Q, V, np.gradient(V, dt, axis=0), labels), gt),
            "inverse_dynamics_physics_central": (inverse_dynamics_forces(solver, Qp, Vp, np.gradient(Vp, dt, axis=0),
                                                                         labels), gt),
            "inverse_dynamics_physics_backward": (inverse_dynamics_forces(solver, Qp[1:], Vp[1:], dV, labels[1:]),
                                                  gt[1:]),
            "inverse_dynamics_physics_forward": (inverse_dynamics_forces(solver, Qp[:-1], Vp[:-1], dV, labels[:-1]),
                                                 gt[:-1]),
        }
        results[f"{scenario}__{subject}"] = {
            m: {"grf_rmse_bw_pct": metrics.grf_rmse(f, g, float(rec["mass_kg"])).total_pct_bw,
                "grf_vertical_rmse_bw_pct": metrics.grf_rmse(f, g, float(rec["mass_kg"])).vertical_pct_bw}
            for m, (f, g) in forces.items()}
    names = list(results)
    mean = {m: {k: float(np.mean([results[n][m][k] for n in names])) for k in ("grf_rmse_bw_pct",
                                                                              "grf_vertical_rmse_bw_pct")}
            for m in METHODS} if names else {}
    walk = [n for n in names if n.startswith("walk")]
    return {"scenarios": results, "monocular": _monocular(walk), "mean": mean, "mean_entries": names,
            "walk_grf_rmse_bw_pct": {m: float(np.mean([results[n][m]["grf_rmse_bw_pct"] for n in walk]))
                                     for m in METHODS} if walk else None,
            "wall_s": time.perf_counter() - t0}


def _monocular(names) -> dict:
    """See the module docstring: published forces vs inverse dynamics of the physics trajectory."""
    from scipy.signal import butter, filtfilt

    from bench import sim
    from mocap_nodes.core import metrics
    from mocap_nodes.core.body_model import build_body
    from mocap_nodes.core.physics import PhysicsParams, PhysicsStage

    from .monocular import CameraRig, error_seed_for
    from .physics import run_pipeline
    from .scenarios import SIM_CACHE_DIR
    out = {}
    for name in names:
        scenario, subject = name.split("__")
        rec = sim.load(sim.generate_to_file(scenario, subject, 0, out_dir=str(SIM_CACHE_DIR)))
        states = []
        run_ = run_pipeline(rec, CameraRig.for_record(rec), error_seed_for(name), True,
                            on_frame=lambda i, st: states.append(
                                None if st is None or st.physics.fallback is not None
                                else (st.physics.q, st.physics.v, st.physics.contact_active)))
        k = np.array([s is not None for s in states])
        first = int(np.argmax(k))
        if not k[first:].all():
            out[name] = {"note": "fallback frames after the first physics frame: not evaluated"}
            continue
        Qp, Vp, act = (np.array([s[i] for s in states[first:]]) for i in range(3))
        gt, m, fps = np.asarray(rec["foot_force_world"], float)[first:], float(rec["mass_kg"]), float(rec["fps"])
        body = build_body(rec["height_m"], rec["mass_kg"], rec["person_id"])
        F = inverse_dynamics_forces(PhysicsStage(body, PhysicsParams()), Qp, Vp,
                                    np.gradient(Vp, 1.0 / fps, axis=0), act)
        b, a = butter(2, 2.0 / (fps / 2.0))
        out[name] = {key: metrics.grf_rmse(f, gt, m).total_pct_bw for key, f in (
            ("published", np.asarray(run_["foot_force"], float)[first:]),
            ("inverse_dynamics_physics_central", F),
            ("inverse_dynamics_physics_central_2hz_zero_phase", filtfilt(b, a, F, axis=0)))}
    return out
