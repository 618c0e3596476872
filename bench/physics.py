"""Benchmark ``physics`` (issue 4): kinematic fit, its One Euro output and PhysCap physics.

``python -m bench.run physics`` (``make bench-physics``). For every ``bench.sim`` scenario x
subject (MuJoCo ground truth, sim seed 0), the frontal camera of ``CameraRig`` sees the
record through the same ``MonocularErrorModel`` and error seed as the ``scenarios``
benchmark (so its ``naive``/``naive_one_euro`` baselines are directly comparable), and the
keypoints run through :class:`mocap_nodes.core.pipeline.MocapPipeline` — the code the physics
node runs — with the camera pose known (``ground_mode="transform"``, like the baselines) and
Stage II contacts from the packaged learned estimator (the contact node's default), or the
geometric rule for the method ``physics_geometric``.

Methods (world landmarks by forward kinematics of the body model, scored by
``bench.scenarios.evaluate``; MPE / PNP / sliding on the model's sole contact frames):
  ``kinematic``: the kinematic fit before its output filter (``FitResult.q_raw``);
  ``one_euro``: the fit after its One Euro filter (``FitResult.q``, Stage I's output);
  ``physics``: Stage III (``PhysicsResult.q``) with learned contacts;
  ``physics_geometric``: Stage III with the geometric contact rule.
Physics methods also report ``grf_rmse_bw_pct`` / ``grf_vertical_rmse_bw_pct`` (per foot,
GT stance frames, against MuJoCo's contact forces; the published forces, after the output
low-pass ``PhysicsParams.output_force_cutoff_hz``), the same of the unfiltered frame means
(``grf_rmse_raw_bw_pct`` / ``grf_vertical_rmse_raw_bw_pct``) and ``root_residual_bw_pct`` (mean
norm of the unfiltered root residual force / body weight), ``root_residual_moment_pct_bw_m``
/ ``root_residual_moment_published_pct_bw_m`` (mean norm of the root residual moment about
the body origin / body weight [% BW x 1 m], unfiltered / as published; no target),
``root_residual_published_bw_pct`` (the published residual force: with
``output_horizontal_force_cutoff_hz`` it also takes the horizontal force of the motion's
jitter that the published GRF leave out; no target), ``joint_torque_rmse_Nm`` /
``leg_torque_rmse_Nm`` (published joint torques against MuJoCo's, every frame with forces;
all 35 joints / the hip, knee and ankle joints; no target; ``leg_torque_gt_rms_Nm``: the RMS
of MuJoCo's leg torques on those frames, what a prediction of zero would score).
Records the generator flags inconsistent get metrics but no force figures (not force
ground truth) and are left out of ``mean``.
Top level: ``fit_frames_per_s`` and ``stage3_frames_per_s`` (wall time of each stage inside
the pipeline, process pinned to one core; Stage III after warm-up: its simulation steps
after each record's first ``STAGE3_WARMUP_STEPS`` (25), no passthrough frames;
``stage3_all_frames_per_s``: every frame, the warm-up and the passthrough frames of the
contact warm-up included), ``pipeline_frames_per_s``,
``walk_grf_rmse_bw_pct`` (mean over the ``walk`` records) and
``stand_squat_walk_grf_vertical_rmse_bw_pct`` (mean vertical per-foot RMSE over the
stand_sway / squat / walk records: the set the vertical-GRF target names), both also
``*_raw_*`` (unfiltered); ``walk_grf_body_rmse_bw_pct`` and
``stand_squat_walk_grf_body_vertical_rmse_bw_pct``: the same of the body's total GRF (both
feet summed; an additional reading, the targets are scored per foot).
``lift_and_hold_object_load``: on the ``lift_and_hold`` records, ``physics`` against the same
pipeline with the held object's *true* weight on the hands that hold it while MuJoCo holds
it (``physics_object_load`` per record; Stage III's ``hand_load_world_N``, what the physics
node does with a mass node's estimate, here with an oracle mass): GRF, MPJPE, root error and
root residual means over those records. Not part of ``mean``.
"""
from __future__ import annotations

import math
import os
import sys
import time
from typing import Mapping, Optional

import numpy as np

from mocap_nodes.core import metrics
from mocap_nodes.core.contacts import LearnedContactEstimator
from mocap_nodes.core.kinematic_fit import FitParams
from mocap_nodes.core.pipeline import MocapPipeline, PipelineConfig

from .monocular import CameraRig, MonocularErrorModel, error_seed_for
from .scenarios import SIM_CACHE_DIR, evaluate

METHODS = ("kinematic", "one_euro", "physics", "physics_geometric")
FORCE_KEYS = ("grf_rmse_bw_pct", "grf_vertical_rmse_bw_pct", "root_residual_bw_pct",
              "grf_rmse_raw_bw_pct", "grf_vertical_rmse_raw_bw_pct",
              "grf_body_rmse_bw_pct", "grf_body_vertical_rmse_bw_pct",
              "root_residual_moment_pct_bw_m", "root_residual_moment_published_pct_bw_m",
              "root_residual_published_bw_pct", "joint_torque_rmse_Nm", "leg_torque_rmse_Nm",
              "leg_torque_gt_rms_Nm")
LEG_JOINT_KEYS = ("hip", "knee", "ankle")
"""Joints whose names contain one of these make up ``leg_torque_rmse_Nm``."""


def run_pipeline(record: Mapping, rig: CameraRig, seed: int, learned: bool, view: str = "frontal",
                 hand_loads: Optional[np.ndarray] = None, on_frame=None, fit: Optional[FitParams] = None,
                 config: Optional[Mapping] = None) -> dict:
    """Run the pipeline over one record seen by camera ``view`` of ``rig`` (``hand_loads``
    (T, 2, 3) [N, world]: forces on the person's palms per frame, Stage III's
    ``hand_load_world_N``; None = none; ``on_frame(i, PersonState or None)`` after each frame
    may return the next frame's hand load instead, (2, 3) or None; ``fit``: Stage I's parameters,
    default ``FitParams()``; ``config``: further :class:`PipelineConfig` fields); returns ``physics_counters``
    (the person's Stage III counters at the end) and
    per-frame arrays (configurations, forces, the physics CoM ``com_phys`` (T, 3) and base
    of support ``support_polygon`` (T lists of (K, 2) vertices), NaN / empty where no
    person), stage timings and ``bodies``: [(first frame, BodyModel)] of the person's body
    (more than one entry when the bone-length calibration rebuilt it)."""
    cam = rig[view]
    obs = MonocularErrorModel().apply(record, cam, seed)
    stamps = (np.asarray(record["t_s"], float) * 1e9).astype(np.int64) + 1_000_000_000
    frames = obs.keypoint_frames(stamps)
    pipe = MocapPipeline(PipelineConfig(height_m=float(record["height_m"]), mass_kg=float(record["mass_kg"]),
                                        ground_mode="transform", T_world_cam=cam.T_world_cam,
                                        **({} if fit is None else {"fit": fit}), **(config or {})))
    estimator = LearnedContactEstimator() if learned else None
    T = len(frames)
    nq = 42
    out = {k: np.full((T, nq), np.nan) for k in ("q_raw", "q_fit", "q_phys")}
    for k in ("foot_force", "foot_force_raw"):
        out[k] = np.full((T, 2, 3), np.nan)
    out["root_residual"] = np.full((T, 6), np.nan)
    out["root_residual_published"] = np.full((T, 6), np.nan)
    out["tau_joint"] = np.full((T, nq - 7), np.nan)
    out["com_phys"] = np.full((T, 3), np.nan)
    out["support_polygon"] = [np.zeros((0, 2))] * T
    t0 = time.perf_counter()
    next_load = None
    bodies: list = []
    for i, fr in enumerate(frames):
        contacts = None
        if estimator is not None:
            contacts = {c.person_id: c for c in estimator.update_frame(fr.stamp_ns, fr.persons, cam.intrinsics,
                                                                        cam.T_world_cam)}
        loads = None
        if hand_loads is not None and fr.persons:
            loads = {p.person_id: hand_loads[i] for p in fr.persons}
        elif next_load is not None and fr.persons:
            loads = {p.person_id: next_load for p in fr.persons}
        res = pipe.process(fr, cam.intrinsics, contacts, None, loads)
        if on_frame is not None:
            next_load = on_frame(i, res.persons[0] if res.persons else None)
        if not res.persons:
            continue
        st = res.persons[0]
        body = pipe.persons[st.person_id].body
        if not bodies or bodies[-1][1] is not body:
            bodies.append((i, body))
        out["q_raw"][i] = st.fit.q_raw
        out["q_fit"][i] = st.fit.q
        out["q_phys"][i] = st.physics.q
        out["com_phys"][i] = st.physics.com_world_m
        out["support_polygon"][i] = np.asarray(st.physics.support_polygon_world_m, float).reshape(-1, 2)
        out["foot_force"][i] = st.physics.foot_force_world_N
        out["root_residual_published"][i] = st.physics.root_residual_wrench
        out["tau_joint"][i] = st.physics.tau_joint_Nm
        if st.physics.foot_force_raw_world_N is not None:  # None on fallback frames
            out["foot_force_raw"][i] = st.physics.foot_force_raw_world_N
            out["root_residual"][i] = st.physics.root_residual_raw_wrench
    out["wall_s"] = time.perf_counter() - t0
    pp = next(iter(pipe.persons.values()))
    out["timing"] = dict(pp.timing)
    out["physics_counters"] = dict(pp.physics.counters)
    out["fitter"] = pp.fitter
    out["joint_names"] = list(pp.physics.joint_names)
    out["frames"] = T
    out["bodies"] = bodies
    return out


def true_object_loads(record: Mapping) -> np.ndarray:
    """(T, 2, 3) [N, world]: the record's object weight on the hands that hold it
    (``hands_holding``) in the frames MuJoCo holds it (``held``), zeros elsewhere."""
    from mocap_nodes.core.physics import held_object_load
    held = np.asarray(record["held"], bool)
    hands = np.asarray(record["hands_holding"], bool)
    m = float(record["object_mass_kg"])
    return np.array([held_object_load(m, hands[k]) if held[k] else np.zeros((2, 3)) for k in range(len(held))])


def _per_frame(fk, Q: np.ndarray, shape: tuple) -> np.ndarray:
    """``fk(q)`` for every finite configuration of ``Q`` (T, 42); NaN rows elsewhere."""
    out = np.full((Q.shape[0],) + shape, np.nan)
    for i, q in enumerate(Q):
        if np.all(np.isfinite(q)):
            out[i] = fk(q)
    return out


def _landmarks(fitter, Q: np.ndarray) -> np.ndarray:
    """(T, 33, 3) model landmarks [m, world] of each configuration."""
    return _per_frame(fitter.landmarks_world, Q, (33, 3))


def _sole_points(fitter, Q: np.ndarray) -> np.ndarray:
    """(T, 4, 3) model sole contact frames [m, world] of each configuration."""
    return _per_frame(fitter.contact_points_world, Q, (4, 3))


def _evaluate(L: np.ndarray, record: Mapping, rig: CameraRig, feet: np.ndarray) -> dict:
    """``bench.scenarios.evaluate`` on the frames whose landmarks are finite and in front of
    the input and side cameras (a diverged estimate behind a camera has no e_2D); the share
    of frames that count is ``valid_frames_pct``. MPE / PNP / sliding use the model's sole
    contact frames ``feet`` (T, 4, 3) of the same configurations."""
    ok = np.all(np.isfinite(L), axis=(1, 2))
    for cam in (rig["frontal"], rig.side):
        z = np.where(ok[:, None], (np.nan_to_num(L) @ cam.T_cam_world[:3, :3].T + cam.T_cam_world[:3, 3])[..., 2], 1.0)
        ok &= np.all(z > 0.05, axis=1)
    return evaluate(L, record, rig, valid=ok, foot_points_world=feet)


def evaluate_configurations(fitter, Q: np.ndarray, record: Mapping, rig: CameraRig) -> dict:
    """:func:`_evaluate` of the configurations ``Q`` (T, 42): their landmarks and sole points."""
    return _evaluate(_landmarks(fitter, Q), record, rig, _sole_points(fitter, Q))


def force_metrics(run: Mapping, record: Mapping) -> dict:
    """GRF RMSE per foot over GT stance frames [% BW] of the published (output low-passed)
    forces and, ``*_raw_*``, of the unfiltered frame means; ``grf_body_*``: the same of the
    published forces summed over both feet (GT frames with any stance: the body's total
    GRF, blind to the left/right split); the root residual force [% BW] of the unfiltered
    wrench (the physical-consistency figure, not smoothed); its moment about the body
    origin, mean norm / (m g) [% BW x 1 m], unfiltered and as published (output low-pass)."""
    gt = np.asarray(record["foot_force_world"], float)
    out = {k: math.nan for k in FORCE_KEYS}
    for key, sfx in (("foot_force", ""), ("foot_force_raw", "_raw")):
        pred = np.asarray(run[key])
        ok = np.all(np.isfinite(pred), axis=(1, 2))
        if ok.sum() < 2:
            continue
        err = metrics.grf_rmse(pred[ok], gt[ok], float(record["mass_kg"]))
        out[f"grf_rmse{sfx}_bw_pct"] = err.total_pct_bw
        out[f"grf_vertical_rmse{sfx}_bw_pct"] = err.vertical_pct_bw
        if not sfx:
            body = metrics.grf_rmse(pred[ok].sum(axis=1), gt[ok].sum(axis=1), float(record["mass_kg"]))
            out["grf_body_rmse_bw_pct"] = body.total_pct_bw
            out["grf_body_vertical_rmse_bw_pct"] = body.vertical_pct_bw
    rr = np.asarray(run["root_residual"])
    okr = np.all(np.isfinite(rr), axis=1)
    if okr.any():
        out["root_residual_bw_pct"] = metrics.root_residual_force_pct(rr[okr], float(record["mass_kg"]))
        out["root_residual_moment_pct_bw_m"] = metrics.root_residual_force_pct(
            rr[okr], float(record["mass_kg"]), force_slice=slice(3, 6))
    rp = np.asarray(run["root_residual_published"])
    okp = np.all(np.isfinite(rp), axis=1)
    if okp.any():
        out["root_residual_moment_published_pct_bw_m"] = metrics.root_residual_force_pct(
            rp[okp], float(record["mass_kg"]), force_slice=slice(3, 6))
        out["root_residual_published_bw_pct"] = metrics.root_residual_force_pct(rp[okp], float(record["mass_kg"]))
    if "tau_joint" not in run or "tau" not in record:
        return out
    tau = np.asarray(run["tau_joint"], float)
    gt_tau = np.asarray(record["tau"], float)[:, 6:]  # MuJoCo's joint torques, pinocchio v order
    okt = np.all(np.isfinite(tau), axis=1)
    if okt.any() and gt_tau.shape == tau.shape:
        d = tau[okt] - gt_tau[okt]
        legs = [i for i, n in enumerate(run["joint_names"]) if any(k in n for k in LEG_JOINT_KEYS)]
        out["joint_torque_rmse_Nm"] = float(np.sqrt(np.mean(d * d)))
        out["leg_torque_rmse_Nm"] = float(np.sqrt(np.mean(d[:, legs] ** 2)))
        out["leg_torque_gt_rms_Nm"] = float(np.sqrt(np.mean(gt_tau[okt][:, legs] ** 2)))
    return out


def grf_target_groups(names) -> tuple[list, list]:
    """The issue's GRF target groups among record names ``<scenario>__<subject>``: (walking
    records, stand / squat / walk records)."""
    names = list(names)
    return ([n for n in names if n.startswith("walk")],
            [n for n in names if n.split("__")[0] in ("stand_sway", "squat", "walk")])


def run() -> dict:
    from bench import sim
    try:
        affinity = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(affinity)})  # "one core" figures
    except (AttributeError, OSError):
        affinity = None
    results: dict = {}
    tim = {"fit_s": 0.0, "physics_s": 0.0, "frames": 0, "wall_s": 0.0, "physics_steady_s": 0.0,
           "physics_steady_frames": 0}
    try:
        for scenario in sim.SCENARIOS:
            for subject in sim.SUBJECTS:
                name = f"{scenario}__{subject}"
                t_start = time.perf_counter()
                record = sim.load(sim.generate_to_file(scenario, subject, 0, out_dir=str(SIM_CACHE_DIR)))
                consistent = bool(record.get("consistent", False))
                try:
                    rig = CameraRig.for_record(record)
                except Exception as exc:  # a diverged simulation the cameras cannot frame
                    results[name] = {"gt": {"consistent": consistent, "note": f"not evaluated: {exc}"},
                                     **{m: {} for m in METHODS}}
                    continue
                seed = error_seed_for(name)
                entry = {"gt": {"consistent": consistent,
                                "root_residual_bw_pct": float(record.get("root_residual_bw_pct", math.nan))}}
                for learned, method in ((True, "physics"), (False, "physics_geometric")):
                    run_ = run_pipeline(record, rig, seed, learned)
                    fitter = run_["fitter"]
                    if learned:
                        gt_feet = _sole_points(fitter, np.asarray(record["q"], float))
                        gt_eval = _evaluate(np.asarray(record["landmarks_world"], float), record, rig, gt_feet)
                        entry["gt"].update({k: gt_eval[k] for k in ("mpe_mm", "pnp_pct", "foot_slide_mm")})
                        entry["kinematic"] = evaluate_configurations(fitter, run_["q_raw"], record, rig)
                        entry["one_euro"] = evaluate_configurations(fitter, run_["q_fit"], record, rig)
                        tm = run_["timing"]
                        tim["fit_s"] += tm["fit_s"]
                        tim["physics_s"] += tm["physics_s"]
                        tim["physics_steady_s"] += tm["physics_steady_s"]
                        tim["physics_steady_frames"] += tm["physics_steady_frames"]
                        tim["frames"] += tm["frames"]
                        tim["wall_s"] += run_["wall_s"]
                    entry[method] = evaluate_configurations(fitter, run_["q_phys"], record, rig)
                    fm = force_metrics(run_, record)
                    if not consistent:
                        fm = {k: None for k in fm}
                    entry[method].update(fm)
                if scenario.startswith("lift_and_hold") and consistent:
                    # the held object's true weight on the holding hands while MuJoCo holds it
                    # (what the physics node does with a mass node's estimate; oracle mass)
                    run_ = run_pipeline(record, rig, seed, True, hand_loads=true_object_loads(record))
                    entry["physics_object_load"] = evaluate_configurations(run_["fitter"], run_["q_phys"], record, rig)
                    entry["physics_object_load"].update(force_metrics(run_, record))
                results[name] = entry
                print(f"physics: {name} done ({time.perf_counter() - t_start:.1f} s)", file=sys.stderr)
    finally:
        if affinity is not None:
            os.sched_setaffinity(0, affinity)
    names = [n for n, r in results.items() if r["gt"].get("consistent") and r.get("physics")]
    mean = {}
    for m in METHODS:
        keys = sorted({k for n in names for k in results[n][m]})
        mean[m] = {}
        for k in keys:
            vals = [results[n][m][k] for n in names
                    if isinstance(results[n][m].get(k), (int, float)) and math.isfinite(results[n][m][k])]
            mean[m][k] = float(np.mean(vals)) if vals else None
    walk, ssw = grf_target_groups(names)
    out = {"scenarios": results, "mean": mean, "mean_entries": names,
           "fit_frames_per_s": tim["frames"] / tim["fit_s"] if tim["fit_s"] > 0 else None,
           "stage3_frames_per_s": (tim["physics_steady_frames"] / tim["physics_steady_s"]
                                   if tim["physics_steady_s"] > 0 else None),
           "stage3_all_frames_per_s": tim["frames"] / tim["physics_s"] if tim["physics_s"] > 0 else None,
           "pipeline_frames_per_s": tim["frames"] / tim["wall_s"] if tim["wall_s"] > 0 else None,
           }
    def physics_mean(key: str, group: list):
        return float(np.mean([results[n]["physics"][key] for n in group])) if group else None

    for sfx in ("", "_raw"):
        out[f"walk_grf_rmse{sfx}_bw_pct"] = physics_mean(f"grf_rmse{sfx}_bw_pct", walk)
        out[f"stand_squat_walk_grf_vertical_rmse{sfx}_bw_pct"] = physics_mean(f"grf_vertical_rmse{sfx}_bw_pct", ssw)
    out["walk_grf_body_rmse_bw_pct"] = physics_mean("grf_body_rmse_bw_pct", walk)
    lifts = [n for n in names if "physics_object_load" in results[n]]
    if lifts:
        keys = ("grf_rmse_bw_pct", "grf_vertical_rmse_bw_pct", "grf_body_vertical_rmse_bw_pct", "mpjpe_mm",
                "root_err_mm", "root_residual_bw_pct")
        out["lift_and_hold_object_load"] = {
            "records": lifts,
            "physics": {k: float(np.mean([results[n]["physics"][k] for n in lifts])) for k in keys},
            "physics_object_load": {k: float(np.mean([results[n]["physics_object_load"][k] for n in lifts]))
                                    for k in keys}}
    out["stand_squat_walk_grf_body_vertical_rmse_bw_pct"] = physics_mean("grf_body_vertical_rmse_bw_pct", ssw)
    _print_table(out)
    return out


def _print_table(out: dict) -> None:
    cols = ("mpjpe_mm", "mpjpe_pa_mm", "root_err_mm", "e_smooth_mm", "mpe_mm", "pnp_pct", "foot_slide_mm",
            "e2d_side_px", "grf_rmse_bw_pct", "grf_vertical_rmse_bw_pct", "root_residual_bw_pct")
    short = ("MPJPE", "PA", "root", "smooth", "MPE", "PNP", "slide", "e2dS", "GRF", "GRFz", "resid")
    lines = [f"{'mean / method':<22}" + "".join(f"{s:>8}" for s in short)]
    for m, vals in out["mean"].items():
        cells = "".join(f"{'-':>8}" if vals.get(c) is None else f"{vals[c]:8.1f}" for c in cols)
        lines.append(f"{m:<22}" + cells)
    lines.append(f"fit {out['fit_frames_per_s']} fps, stage III {out['stage3_frames_per_s']} fps (one core)")
    print("\n".join(lines), file=sys.stderr)
