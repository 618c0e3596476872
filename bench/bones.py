"""Study ``bones`` (issue 4): Stage I's per-bone length calibration against de Leva's fixed
proportions.

``python -m bench.run bones`` (``make bench-bones``, about 1.5 min; not in ``all``). Records:
``stand_sway``, ``squat`` and ``walk`` (``bench.sim``, seed 0) for the two de Leva subjects
(``small``, ``large``: the body model's own proportions) and the two subjects of
``bench.sim.engine.PROPORTION_SUBJECTS`` (``longlegs``, ``shortlegs``: legs +-7 %, trunk, arms
and widths the other way). Each record is seen by the frontal camera through the same
``MonocularErrorModel`` and error seed as the ``physics`` benchmark and runs through
``bench.physics.run_pipeline`` (learned contacts) twice:

  ``de_leva``: ``FitParams()`` (the default: de Leva proportions scaled to the height);
  ``calibrated``: ``FitParams(calibrate_bone_lengths=True)`` (the body is rebuilt with the
  proportions measured over the first ``bone_calibration_frames``);
  ``calibrated_no_hips``: the same for :data:`NO_HIP_SEGMENTS` only (``bone_segments``: what a
  user whose keypoint model places the hips away from the joint centres would calibrate).

Per record and variant, for Stage I's output (``one_euro``) and Stage III (``physics``):
``mpjpe_mm``, ``mpjpe_pa_mm``, ``root_err_mm``, ``foot_slide_mm``, ``pnp_pct``, ``mpe_mm``,
``e2d_side_px`` (``bench.scenarios.evaluate``; every frame scored with the body the pipeline
had at that frame), physics GRF (``grf_rmse_bw_pct``, ``grf_vertical_rmse_bw_pct``,
``root_residual_bw_pct``); and ``bone_err_pct``: RMS over the seven proportion segments of the
final body's neutral-pose lengths against the simulated body's [%] (``bone_err_max_pct``: the
largest). ``mean``: per variant over the de Leva subjects (``de_leva_subjects``) and over the
proportion subjects (``proportion_subjects``).
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np

from mocap_nodes.core.body_model import BodyModel, build_body
from mocap_nodes.core.kinematic_fit import FitParams, KinematicFitter

from .monocular import CameraRig, error_seed_for
from .physics import _evaluate, _per_frame, force_metrics, run_pipeline
from .scenarios import SIM_CACHE_DIR

SCENARIOS = ("stand_sway", "squat", "walk")
DE_LEVA_SUBJECTS = ("small", "large")
#: segments a keypoint model's hip landmarks do not enter (the ``calibrated_no_hips`` variant)
NO_HIP_SEGMENTS = ("upper_arm", "forearm", "shank", "shoulder_width")
VARIANTS = {"de_leva": FitParams(calibrate_bone_lengths=False), "calibrated": FitParams(calibrate_bone_lengths=True),
            "calibrated_no_hips": FitParams(calibrate_bone_lengths=True, bone_segments=NO_HIP_SEGMENTS)}
POSE_KEYS = ("mpjpe_mm", "mpjpe_pa_mm", "root_err_mm", "foot_slide_mm", "pnp_pct", "mpe_mm", "e2d_side_px")
FORCE_KEYS = ("grf_rmse_bw_pct", "grf_vertical_rmse_bw_pct", "root_residual_bw_pct")


def true_body(subject: str, record) -> BodyModel:
    """The simulated subject's body model (its proportions from ``PROPORTION_SUBJECTS``)."""
    from bench.sim.engine import PROPORTION_SUBJECTS
    proportions = PROPORTION_SUBJECTS[subject][2] if subject in PROPORTION_SUBJECTS else None
    return build_body(float(record["height_m"]), float(record["mass_kg"]), "truth", proportions)


def bone_errors(body, truth) -> dict:
    """RMS / max relative error [%] of ``body``'s proportion lengths against ``truth``'s."""
    a = KinematicFitter(body).proportion_lengths_m()
    b = KinematicFitter(truth).proportion_lengths_m()
    err = np.array([100.0 * (a[k] / b[k] - 1.0) for k in b])
    return {"bone_err_pct": float(np.sqrt(np.mean(err ** 2))), "bone_err_max_pct": float(np.max(np.abs(err))),
            "bone_err_by_segment_pct": {k: float(e) for k, e in zip(b, err)}}


def _per_body(run, key: str, fk: str, shape: tuple) -> np.ndarray:
    """``fk`` (``landmarks_world`` / ``contact_points_world``) of ``run[key]`` per frame, each
    frame with the body the pipeline had then."""
    Q = np.asarray(run[key], float)
    out = np.full((Q.shape[0],) + shape, np.nan)
    starts = run["bodies"] + [(Q.shape[0], None)]
    for (i0, body), (i1, _) in zip(starts[:-1], starts[1:]):
        out[i0:i1] = _per_frame(getattr(KinematicFitter(body), fk), Q[i0:i1], shape)
    return out


def evaluate_run(run, record, rig, key: str, from_frame: int = 0) -> dict:
    """Pose metrics of ``run[key]`` on the frames from ``from_frame`` on."""
    L = _per_body(run, key, "landmarks_world", (33, 3))
    feet = _per_body(run, key, "contact_points_world", (4, 3))
    L[:from_frame] = np.nan
    ev = _evaluate(L, record, rig, feet)
    return {k: ev[k] for k in POSE_KEYS}


def run() -> dict:
    from bench import sim
    from bench.sim.engine import PROPORTION_SUBJECTS
    results: dict = {}
    for scenario in SCENARIOS:
        for subject in DE_LEVA_SUBJECTS + tuple(PROPORTION_SUBJECTS):
            name = f"{scenario}__{subject}"
            t0 = time.perf_counter()
            record = sim.load(sim.generate_to_file(scenario, subject, 0, out_dir=str(SIM_CACHE_DIR)))
            rig = CameraRig.for_record(record)
            seed = error_seed_for(name)
            truth = true_body(subject, record)
            entry = {"consistent": bool(record.get("consistent", False))}
            runs = {variant: run_pipeline(record, rig, seed, True, fit=fit) for variant, fit in VARIANTS.items()}
            settled = max(r["bodies"][-1][0] for r in runs.values())  # the calibrated body in use
            for variant, run_ in runs.items():
                res = {"one_euro": evaluate_run(run_, record, rig, "q_fit"),
                       "physics": evaluate_run(run_, record, rig, "q_phys"),
                       "physics_after_calibration": evaluate_run(run_, record, rig, "q_phys", settled)}
                fm = force_metrics(run_, record)
                res["physics"].update({k: (fm[k] if entry["consistent"] else None) for k in FORCE_KEYS})
                res.update(bone_errors(run_["bodies"][-1][1], truth))
                res["body_rebuilt_at_frame"] = run_["bodies"][-1][0] if len(run_["bodies"]) > 1 else None
                final = run_["bodies"][-1][1].params.proportion
                res["proportions"] = {k: round(v, 4) for k, v in final.items()}
                entry[variant] = res
            results[name] = entry
            print(f"bones: {name} done ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    groups = {"de_leva_subjects": [n for n in results if n.split("__")[1] in DE_LEVA_SUBJECTS],
              "proportion_subjects": [n for n in results if n.split("__")[1] in PROPORTION_SUBJECTS]}
    mean: dict = {}
    for group, names in groups.items():
        for variant in VARIANTS:
            m = {}
            for stage in ("one_euro", "physics", "physics_after_calibration"):
                for k in POSE_KEYS + (FORCE_KEYS if stage == "physics" else ()):
                    vals = [results[n][variant][stage][k] for n in names
                            if isinstance(results[n][variant][stage].get(k), (int, float))
                            and math.isfinite(results[n][variant][stage][k])]
                    m[f"{stage}_{k}"] = float(np.mean(vals)) if vals else None
            m["bone_err_pct"] = float(np.mean([results[n][variant]["bone_err_pct"] for n in names]))
            mean[f"{group}__{variant}"] = m
    return {"scenarios": results, "mean": mean, "groups": groups}
