"""Benchmark ``physics_speed``: Stage III frames per second on one core, per QP solver.

``python -m bench.run physics_speed`` (or ``python -m bench.physics_speed``). Not a test.

Sequence (synthetic, deterministic, no dependency on generated data): the default body
(1.70 m, 70 kg) at 25 fps for 8 s: 2 s standing, 3 s of squats (feet kept planted by
forward kinematics), a 0.4 s jump (contact flags off in flight), 2.6 s standing; the
kinematic target carries seeded white noise (3 mm root, 0.3 deg joints) so the QPs see
changing active sets. Contacts: all four flagged except in flight. A camera 3.5 m in
front at 1.4 m height is passed (``CAMERA_POSITION_WORLD_M``), so the lean prior's kinematics
run as in the pipeline.

Per solver in :data:`~mocap_nodes.core.physics_qp.QP_SOLVERS`, with default
:class:`~mocap_nodes.core.physics.PhysicsParams` otherwise (n = 4 sub-steps per frame):
the first 25 frames are a warm-up (not timed), the rest is timed ``REPEATS`` times from the
same state and the best run is reported (the machine is shared; the best run is the one
least disturbed). The process is pinned to one CPU (``os.sched_setaffinity``) and BLAS
threads are limited to 1, so the figure is "on one core".

Output keys: ``stage3_frames_per_s`` (default solver, wall clock),
``stage3_cpu_frames_per_s`` (frames per second of process CPU time: on a shared machine
this excludes the time other jobs held the core), ``load_average_1min``, ``default_solver``,
``per_solver.<name>``: ``frames_per_s``, ``cpu_frames_per_s``, ``ms_per_frame_p50``,
``ms_per_frame_p95`` (wall clock),
``qp_failures`` (GRF + pose QP failures over one pass), ``fallback_frames`` (frames that
were not a normal physics step, excluding the first, initialising frame),
``max_q_diff_vs_default`` (max |q - q_default| over the sequence [m or rad]) and
``max_grf_diff_vs_default_N``; ``frames_timed``, ``substeps_per_frame``, ``cpu``.
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

FPS = 25.0
WARMUP = 25
REPEATS = 3
CAMERA_POSITION_WORLD_M = np.array([3.5, 0.0, 1.4])  # [m] world, for the lean prior


def _sequence(body):
    """(q_kin (T, 42), contact probabilities (T, 4)) of the synthetic sequence."""
    import pinocchio as pin
    model, _ = body.pinocchio
    data = model.createData()
    fids = [model.getFrameId(f) for f in body.contact_frame_names]

    def idx(name):
        return model.joints[model.getJointId(body.name(name))].idx_q

    def feet_mean(q):
        pin.framesForwardKinematics(model, data, q)
        return np.mean([data.oMf[f].translation for f in fids], axis=0)

    q0 = body.neutral_q()
    f0 = feet_mean(q0)
    rng = np.random.default_rng(20261214)
    dt = 1.0 / FPS
    qs, flags = [], []
    for k in range(int(8.0 * FPS)):
        t = k * dt
        q = q0.copy()
        fl = np.ones(4)
        if 2.0 <= t < 5.0:  # squats: hip = a, knee = 2a, ankle = a keeps the feet flat
            a = 0.25 * (1.0 - math.cos(2.0 * math.pi * (t - 2.0) / 1.5))
            for s in "lr":
                q[idx(f"{s}_hip_flexion")], q[idx(f"{s}_knee_flexion")] = a, 2 * a
                q[idx(f"{s}_ankle_flexion")] = a
                q[idx(f"{s}_shoulder_flexion")] = 1.5 * a
            q[:3] += f0 - feet_mean(q)
        elif 5.0 <= t < 5.4:  # flight: ballistic root, flags off
            tf = t - 5.0
            q[2] += 1.96 * tf - 0.5 * 9.81 * tf * tf
            fl[:] = 0.0
        q[:3] += rng.normal(0.0, 0.003, 3)
        q[7:] += rng.normal(0.0, math.radians(0.3), 35)
        qs.append(q)
        flags.append(fl)
    return np.array(qs), np.array(flags)


def _run_solver(body, solver: str, Q, F):
    from mocap_nodes.core.physics import ContactState, PhysicsParams, PhysicsStage
    dt = 1.0 / FPS
    stage = PhysicsStage(body, PhysicsParams(qp_solver=solver))
    contacts = [ContactState(f) for f in F]
    stage.reset(Q[0])
    for k in range(1, WARMUP):
        stage.step(Q[k], None, contacts[k], dt, stationary=False, camera_position_world_m=CAMERA_POSITION_WORLD_M)
    state0 = stage.state
    best = None
    out = None
    for _ in range(REPEATS):
        stage.reset(*state0)
        before = dict(stage.counters)
        times, qs, grf, fallbacks = [], [], [], 0
        c0 = time.process_time()
        for k in range(WARMUP, len(Q)):
            t0 = time.perf_counter()
            r = stage.step(Q[k], None, contacts[k], dt, stationary=False,
                           camera_position_world_m=CAMERA_POSITION_WORLD_M)
            times.append(time.perf_counter() - t0)
            qs.append(r.q)
            grf.append(r.contact_force_world_N.sum(axis=0))
            fallbacks += r.fallback is not None
        cpu_s = time.process_time() - c0
        total = float(np.sum(times))
        if best is None or total < best:
            best = total
            c = stage.counters
            out = {"times": np.array(times), "cpu_s": cpu_s, "q": np.array(qs), "grf": np.array(grf),
                   "fallback_frames": fallbacks,
                   "qp_failures": (c["grf_qp_failed"] - before["grf_qp_failed"]
                                   + c["pose_qp_failed"] - before["pose_qp_failed"])}
    return out


def run() -> dict:
    from mocap_nodes.core.body_model import build_body
    from mocap_nodes.core.physics import PhysicsParams
    from mocap_nodes.core.physics_qp import QP_SOLVERS

    cpu = None
    if hasattr(os, "sched_setaffinity"):
        allowed = sorted(os.sched_getaffinity(0))
        cpu = allowed[-1]
        os.sched_setaffinity(0, {cpu})
    body = build_body()
    Q, F = _sequence(body)
    default = PhysicsParams().qp_solver
    runs = {s: _run_solver(body, s, Q, F) for s in QP_SOLVERS}
    ref = runs[default]
    per_solver = {}
    for s, r in runs.items():
        t = r["times"]
        ok = np.isfinite(r["grf"]).all(axis=1) & np.isfinite(ref["grf"]).all(axis=1)
        per_solver[s] = {
            "frames_per_s": len(t) / float(np.sum(t)),
            "cpu_frames_per_s": len(t) / r["cpu_s"],
            "ms_per_frame_p50": 1e3 * float(np.percentile(t, 50)),
            "ms_per_frame_p95": 1e3 * float(np.percentile(t, 95)),
            "qp_failures": int(r["qp_failures"]),
            "fallback_frames": int(r["fallback_frames"]),
            "max_q_diff_vs_default": float(np.max(np.abs(r["q"] - ref["q"]))),
            "max_grf_diff_vs_default_N": (float(np.max(np.abs(r["grf"][ok] - ref["grf"][ok])))
                                          if ok.any() else None),
        }
    return {"stage3_frames_per_s": per_solver[default]["frames_per_s"],
            "stage3_cpu_frames_per_s": per_solver[default]["cpu_frames_per_s"],
            "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
            "default_solver": default,
            "per_solver": per_solver, "frames_timed": int(len(Q) - WARMUP),
            "substeps_per_frame": PhysicsParams().iterations, "cpu": cpu}


if __name__ == "__main__":
    print(json.dumps(run(), indent=2, sort_keys=True))
