"""Study ``physics_draws`` (issue 4): is the root-error gap between ``physics`` and
``one_euro`` a property of the method or of one error realisation?

``python -m bench.run physics_draws`` (``make bench-physics_draws``, ~3-4 min on one core;
not part of the test run). The ``physics`` benchmark scores one realisation of the monocular
error model per record (``error_seed_for(name)``, base seed 0). This study re-runs the same
records through the same pipeline (Stage I, learned Stage II, Stage III: the ``physics``
method) with the error seeds of base seeds :data:`DRAWS` (0 = the benchmark's own draw) and
reports, per draw, the means over the consistent records of ``one_euro`` and ``physics``:
``root_err_mm``, ``mpjpe_mm``, ``foot_slide_mm`` and the per-foot GRF figures of
:func:`bench.physics.force_metrics`, and ``root_gap_mm`` = physics - one_euro root error
(< 0: physics better, the issue's target), and the issue's GRF groups of ``physics``
(``walk_grf_rmse_bw_pct``, ``stand_squat_walk_grf_vertical_rmse_bw_pct``; NaN when the
records include none). Top level: ``root_gap_mm_per_draw``,
``draws_physics_better`` (how many draws meet the root target).
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np

DRAWS = (0, 1, 2, 3, 4)
KEYS = ("root_err_mm", "mpjpe_mm", "foot_slide_mm")
FORCE_KEYS = ("grf_rmse_bw_pct", "grf_vertical_rmse_bw_pct")


def run(draws=DRAWS, records=None) -> dict:
    """``records``: (scenario, subject) pairs (default: every ``bench.sim`` scenario x subject)."""
    from bench import sim

    from .monocular import CameraRig, error_seed_for
    from .physics import evaluate_configurations, force_metrics, grf_target_groups, run_pipeline
    from .scenarios import SIM_CACHE_DIR
    pairs = records or [(s, p) for s in sim.SCENARIOS for p in sim.SUBJECTS]
    t0 = time.perf_counter()
    loaded = []
    for scenario, subject in pairs:
        rec = sim.load(sim.generate_to_file(scenario, subject, 0, out_dir=str(SIM_CACHE_DIR)))
        if bool(rec.get("consistent", False)):   # as bench.physics' means
            loaded.append((f"{scenario}__{subject}", rec))
    out: dict = {"draws": {}, "records": [n for n, _ in loaded]}
    for draw in draws:
        per = {"one_euro": [], "physics": []}
        for name, rec in loaded:
            rig = CameraRig.for_record(rec)
            run_ = run_pipeline(rec, rig, error_seed_for(name, draw), learned=True)
            fitter = run_["fitter"]
            per["one_euro"].append(evaluate_configurations(fitter, run_["q_fit"], rec, rig))
            ph = evaluate_configurations(fitter, run_["q_phys"], rec, rig)
            ph.update(force_metrics(run_, rec))
            per["physics"].append(ph)
        entry = {m: {k: float(np.mean([r[k] for r in rows])) for k in KEYS} for m, rows in per.items()}
        for k in FORCE_KEYS:
            entry["physics"][k] = float(np.mean([r[k] for r in per["physics"]]))
        by_name = {name: r for (name, _), r in zip(loaded, per["physics"])}
        walk, ssw = grf_target_groups(by_name)
        for key, group, metric in (("walk_grf_rmse_bw_pct", walk, "grf_rmse_bw_pct"),
                                   ("stand_squat_walk_grf_vertical_rmse_bw_pct", ssw, "grf_vertical_rmse_bw_pct")):
            entry["physics"][key] = float(np.mean([by_name[n][metric] for n in group])) if group else math.nan
        entry["root_gap_mm"] = entry["physics"]["root_err_mm"] - entry["one_euro"]["root_err_mm"]
        entry["root_gap_mm_per_record"] = {name: p["root_err_mm"] - o["root_err_mm"]
                                           for (name, _), p, o in zip(loaded, per["physics"], per["one_euro"])}
        out["draws"][str(draw)] = entry
        print(f"physics_draws: draw {draw}: one_euro root {entry['one_euro']['root_err_mm']:.2f} mm, "
              f"physics {entry['physics']['root_err_mm']:.2f} mm ({time.perf_counter() - t0:.0f} s)",
              file=sys.stderr, flush=True)
    gaps = [out["draws"][str(d)]["root_gap_mm"] for d in draws]
    out["root_gap_mm_per_draw"] = gaps
    out["draws_physics_better"] = int(sum(g < 0 for g in gaps))
    out["root_gap_mm_mean"] = float(np.mean(gaps)) if gaps else math.nan
    out["wall_s"] = time.perf_counter() - t0
    return out
