"""Study ``camera_rates``: the package at camera rates other than the 30 fps its contact
model was trained at and its benchmarks run at.

``python -m bench.run camera_rates`` writes ``bench/results/camera_rates.json``. Not a test,
not in ``all``.

Records: the held-out MuJoCo records of the ``contacts`` benchmark (every ``bench.sim``
scenario, subjects ``small`` / ``large``, sim seed ``EVAL_SEED0``), generated at
:data:`SIM_FPS` (60 fps; cached in ``bench/data/scenarios_60fps``) and subsampled every
1 / 2 / 3 / 4 / 6 frames: 60 / 30 / 20 / 15 / 10 fps of the same motion (every per-frame
array of the record, the ground truth included, taken at the same instants).

**Contacts** (``contacts.<fps>fps.<method>``). Ground truth: the Sec. 3.4.2 rule labels of
the 60-fps ground truth, subsampled alike. Observation: the benchmark's monocular error
model on the rig cameras ``frontal`` and ``oblique45`` (its detector jitter is per frame, at
any rate), seeds fixed per record, camera and rate. Methods
(:class:`~mocap_nodes.core.contacts.LearnedContactEstimator`, the packaged model):
``resampled`` (``resample=True``, the default: the 7-frame window sampled at the trained
1/30 s spacing back from the latest frame, interpolated between frames) and ``raw``
(``resample=False``: the last 7 frames as they come, whatever their spacing). Keys
``contact_f1``, ``stationary_acc``, ``valid_frac`` (frames whose estimate counts as valid),
``frames``, pooled over records and cameras; ``contacts_mean.<method>`` over the rates other
than 30; ``identical_at_30fps`` (the two methods give the same probabilities at the trained
rate: resampling snaps to the frames).

**Pipeline** (``pipeline.<fps>fps``, rates :data:`PIPELINE_STEPS`: 60 / 30 / 15 fps): the
``physics`` benchmark's pipeline (:func:`bench.physics.run_pipeline`: Stage I, learned
contacts, Stage III; frontal camera, the benchmark's error seed per record) on the
stand_sway / squat / walk records (:data:`PIPELINE_SCENARIOS`), means over the 6 records of
``one_euro`` and ``physics``: ``mpjpe_mm``, ``root_err_mm``, ``mpe_mm``, ``foot_slide_mm``
(per frame, so it scales with the frame spacing) and for ``physics`` ``grf_rmse_bw_pct``,
``grf_vertical_rmse_bw_pct``, ``root_residual_bw_pct`` (per foot, published forces), and
``passthrough_frames`` (the contact window's warm-up: 200 ms at any rate).
"""
from __future__ import annotations

import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

SIM_FPS = 60.0
STEPS = (1, 2, 3, 4, 6)
PIPELINE_STEPS = (1, 2, 4)
PIPELINE_SCENARIOS = ("stand_sway", "squat", "walk")
METHODS = ("resampled", "raw")
CAMERAS = ("frontal", "oblique45")
CACHE_DIR = Path(__file__).resolve().parent / "data" / "scenarios_60fps"


def _subsample(rec: dict, step: int) -> dict:
    """Every ``step``-th frame of every per-frame array of a record (``fps`` divided)."""
    T = len(rec["t_s"])
    out = {k: (v[::step] if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == T else v)
           for k, v in rec.items()}
    out["fps"] = float(rec["fps"]) / step
    return out


def _pipeline(records: dict) -> dict:
    from bench.monocular import CameraRig, error_seed_for
    from bench.physics import evaluate_configurations, force_metrics, run_pipeline
    ev_keys = ("mpjpe_mm", "root_err_mm", "mpe_mm", "foot_slide_mm")
    f_keys = ("grf_rmse_bw_pct", "grf_vertical_rmse_bw_pct", "root_residual_bw_pct")
    out = {}
    for step in PIPELINE_STEPS:
        rows = []
        for name, rec in records.items():
            sub = _subsample(rec, step)
            rig = CameraRig.for_record(sub)
            r = run_pipeline(sub, rig, error_seed_for(name), True)
            row = {m: evaluate_configurations(r["fitter"], r[q], sub, rig) for m, q in (("one_euro", "q_fit"),
                                                                                        ("physics", "q_phys"))}
            row["physics"].update(force_metrics(r, sub))
            row["physics"]["passthrough_frames"] = r["physics_counters"].get("passthrough", 0)
            rows.append(row)
        out[f"{SIM_FPS / step:g}fps"] = {
            "one_euro": {k: float(np.mean([r["one_euro"][k] for r in rows])) for k in ev_keys},
            "physics": {k: float(np.mean([r["physics"][k] for r in rows]))
                        for k in ev_keys + f_keys + ("passthrough_frames",)},
            "records": len(rows)}
        print(f"camera_rates: pipeline at {SIM_FPS / step:g} fps done", file=sys.stderr, flush=True)
    return out


def run() -> dict:
    from bench import sim
    from bench.monocular import CameraRig, MonocularErrorModel
    from bench.train_contacts import EVAL_SEED0, SIM_FAMILIES, SIM_SUBJECTS, RULE, contact_positions
    from mocap_nodes.core.body_model import build_body
    from mocap_nodes.core.contacts import LearnedContactEstimator, label_sequence
    from mocap_nodes.core.metrics import contact_scores

    est = {m: LearnedContactEstimator(resample=(m == "resampled")) for m in METHODS}
    em = MonocularErrorModel()
    pooled = {s: {m: {"c": [], "s": [], "v": [], "p": []} for m in METHODS} for s in STEPS}
    for_pipeline = {}
    gts = {s: {"c": [], "s": []} for s in STEPS}
    for fi, fam in enumerate(SIM_FAMILIES):
        for ui, subject in enumerate(SIM_SUBJECTS):
            rec = sim.load(sim.generate_to_file(fam, subject, EVAL_SEED0, fps=SIM_FPS, out_dir=str(CACHE_DIR)))
            if fam in PIPELINE_SCENARIOS:
                for_pipeline[f"{fam}__{subject}"] = rec
            body = build_body(rec["height_m"], rec["mass_kg"], rec["person_id"])
            q = np.asarray(rec["q"])
            gt_c, gt_s = label_sequence(contact_positions(body, q), q[:, :3], float(rec["fps"]), RULE)
            rig = CameraRig.for_record(rec)
            for step in STEPS:
                sub = _subsample(rec, step)
                stamps = (np.asarray(sub["t_s"]) * 1e9).astype(np.int64) + 1_000_000_000
                for ci, cam_name in enumerate(CAMERAS):
                    cam = rig[cam_name]
                    obs = em.apply(sub, cam, seed=30_000 + 100 * fi + 10 * ui + 4 * ci + step)
                    gts[step]["c"].append(gt_c[::step])
                    gts[step]["s"].append(gt_s[::step])
                    for m in METHODS:
                        est[m].reset()
                        res = [est[m].update(int(stamps[k]), obs.person(k), cam.K) for k in range(obs.num_frames)]
                        acc = pooled[step][m]
                        acc["c"].append(np.array([r.contact for r in res]))
                        acc["s"].append(np.array([r.stationary for r in res]))
                        acc["v"].append(np.array([r.valid for r in res]))
                        acc["p"].append(np.array([r.prob for r in res]))
            print(f"camera_rates: contacts {fam} {subject} done", file=sys.stderr, flush=True)
    result = {"contacts": {}, "contacts_mean": {}}
    for step in STEPS:
        gc, gs = np.concatenate(gts[step]["c"]), np.concatenate(gts[step]["s"])
        key = f"{SIM_FPS / step:g}fps"
        result["contacts"][key] = {}
        for m in METHODS:
            a = pooled[step][m]
            pc, ps, pv = np.concatenate(a["c"]), np.concatenate(a["s"]), np.concatenate(a["v"])
            result["contacts"][key][m] = {"contact_f1": contact_scores(pc, gc).f1,
                                           "stationary_acc": float(np.mean(ps == gs)),
                                           "valid_frac": float(pv.mean()), "frames": int(len(gs))}
    others = [f"{SIM_FPS / s:g}fps" for s in STEPS if abs(SIM_FPS / s - 30.0) > 1e-9]
    for m in METHODS:
        result["contacts_mean"][m] = {k: float(np.mean([result["contacts"][o][m][k] for o in others]))
                             for k in ("contact_f1", "stationary_acc", "valid_frac")}
    s30 = [s for s in STEPS if abs(SIM_FPS / s - 30.0) < 1e-9]
    if s30:
        p = pooled[s30[0]]
        result["identical_at_30fps"] = bool(np.array_equal(np.concatenate(p["resampled"]["p"]),
                                                           np.concatenate(p["raw"]["p"])))
    result["trained_fps"] = est["resampled"].trained_fps
    result["pipeline"] = _pipeline(for_pipeline)
    return result


if __name__ == "__main__":
    import json
    print(json.dumps(run(), indent=2))
