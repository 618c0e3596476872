"""Study ``feet_out_of_view``: what the pipeline publishes when the camera does not see the feet.

``python -m bench.run feet_out_of_view`` writes ``bench/results/feet_out_of_view.json``. Not
a test, not in ``all`` (about 30 s).

Records: the ``physics`` benchmark's stand_sway / squat / walk records (:data:`SCENARIOS`,
subjects small and large, sim seed 0), the benchmark's monocular error model with its
error seed per record, learned contacts, :func:`bench.physics.run_pipeline`. Two views:

* ``full``: the benchmark's frontal camera (the whole body in the image, 3.5 m or more away);
* ``upper_body``: a camera :data:`UPPER_DISTANCE_M` in front of the subject (horizontal
  distance from the middle of its landmarks' bounding box, along its facing direction) at
  :data:`UPPER_HEIGHT_M`, looking at :data:`UPPER_TARGET_HEIGHT_M` (same 640 x 480, 60 deg
  intrinsics): feet and knees leave the image; the error model drops landmarks outside the
  image (confidence below 0.05), as BlazePose reports them with a low visibility. With the
  default ``PipelineConfig.unobserved_feet_passthrough_s`` Stage III then passes the fit
  through (no forces);
* ``upper_body_simulated``: the same view with ``unobserved_feet_passthrough_s`` None:
  Stage III simulates on the guessed legs (the comparison behind that default).

Keys per ``scenarios.<record>.<view>`` and their means in ``mean.<view>``:
``soles_in_image_pct`` (share of the four sole landmarks' true projections inside the image),
``no_foot_observed_pct`` (frames whose ``PersonState.feet_observed`` is none: the frames the
physics node marks WARN), ``grf_rmse_bw_pct``, ``grf_vertical_rmse_bw_pct`` (per foot, the
published forces), ``grf_body_vertical_rmse_bw_pct`` (both feet summed),
``upper_body_mpjpe_mm`` (landmarks 0-24, nose to hips, relative to the hip midpoint, of the
physics configuration against the record's), ``upper_body_mpjpe_fit_mm`` (the same of the
Stage I fit), ``passthrough_pct`` (frames Stage III passed through for want of an observed
foot), ``lean_prior_updates``, ``pose_corrections`` and ``feet_unobserved`` (Stage III
counters: frames its balance rules paused). A force figure without frames with forces is
null.
"""
from __future__ import annotations

import math

import numpy as np

SCENARIOS = ("stand_sway", "squat", "walk")
SUBJECTS = ("small", "large")
UPPER_DISTANCE_M = 1.6
UPPER_HEIGHT_M = 1.3
UPPER_TARGET_HEIGHT_M = 1.25
UPPER_LANDMARKS = slice(0, 25)  # nose .. hips
HIPS = (23, 24)


VIEWS = ("full", "upper_body", "upper_body_simulated")


def _mean(values) -> float:
    """Mean of the finite values; NaN (JSON null) if there is none."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else math.nan


def upper_body_rig(record):
    """The benchmark's rig for ``record`` with its frontal camera moved close (see the
    module docstring); the side cameras unchanged."""
    from bench.monocular import Camera, CameraRig, look_at
    rig = CameraRig.for_record(record)
    target = np.array([rig.target_world[0], rig.target_world[1], UPPER_TARGET_HEIGHT_M])
    eye = target + UPPER_DISTANCE_M * rig.forward_world
    eye[2] = UPPER_HEIGHT_M
    cam = Camera("frontal", rig["frontal"].intrinsics, look_at(eye, target))
    return CameraRig({**rig.cameras, "frontal": cam}, rig.target_world, rig.forward_world)


def _upper_mpjpe_mm(fitter, Q, record) -> float:
    from bench.physics import _landmarks
    from mocap_nodes.core.metrics import mpjpe
    L = _landmarks(fitter, Q)
    G = np.asarray(record["landmarks_world"], float)
    ok = np.all(np.isfinite(L), axis=(1, 2))
    if not ok.any():
        return math.nan
    rel = lambda X: X[:, UPPER_LANDMARKS] - X[:, list(HIPS)].mean(axis=1, keepdims=True)  # noqa: E731
    return mpjpe(rel(L[ok]), rel(G[ok]))


def evaluate_view(record, rig, seed: int, config=None) -> dict:
    """The figures of one record seen by ``rig``'s frontal camera (module docstring);
    ``config``: PipelineConfig fields."""
    from bench.physics import force_metrics, run_pipeline
    from mocap_nodes.core.landmarks import SOLE_LANDMARKS
    from mocap_nodes.core.pipeline import FEET_UNOBSERVED_STATUS
    cam = rig["frontal"]
    uv = cam.project(np.asarray(record["landmarks_world"], float)[:, list(SOLE_LANDMARKS)])
    unobserved, passed = [], []

    def on_frame(_i, st):
        if st is not None and st.feet_observed is not None:
            unobserved.append(not bool(np.any(st.feet_observed)))
            passed.append(st.physics.solver_status == FEET_UNOBSERVED_STATUS)
        return None

    run = run_pipeline(record, rig, seed, True, on_frame=on_frame, config=config)
    fm = force_metrics(run, record)
    c = run["physics_counters"]
    return {"soles_in_image_pct": 100.0 * float(np.mean(cam.in_image(uv))),
            "no_foot_observed_pct": 100.0 * float(np.mean(unobserved)) if unobserved else math.nan,
            "grf_rmse_bw_pct": fm["grf_rmse_bw_pct"], "grf_vertical_rmse_bw_pct": fm["grf_vertical_rmse_bw_pct"],
            "grf_body_vertical_rmse_bw_pct": fm["grf_body_vertical_rmse_bw_pct"],
            "upper_body_mpjpe_mm": _upper_mpjpe_mm(run["fitter"], run["q_phys"], record),
            "upper_body_mpjpe_fit_mm": _upper_mpjpe_mm(run["fitter"], run["q_fit"], record),
            "passthrough_pct": 100.0 * float(np.mean(passed)) if passed else math.nan,
            "lean_prior_updates": int(c["lean_prior_updates"]), "pose_corrections": int(c["pose_corrections"]),
            "feet_unobserved": int(c["feet_unobserved"])}


def run() -> dict:
    from bench import sim
    from bench.monocular import CameraRig, error_seed_for
    from bench.scenarios import SIM_CACHE_DIR
    scenarios: dict = {}
    for scen in SCENARIOS:
        for subject in SUBJECTS:
            name = f"{scen}__{subject}"
            rec = sim.load(sim.generate_to_file(scen, subject, 0, out_dir=str(SIM_CACHE_DIR)))
            seed = error_seed_for(name)
            close = upper_body_rig(rec)
            scenarios[name] = {"full": evaluate_view(rec, CameraRig.for_record(rec), seed),
                               "upper_body": evaluate_view(rec, close, seed),
                               "upper_body_simulated": evaluate_view(rec, close, seed,
                                                                     {"unobserved_feet_passthrough_s": None})}
    mean = {}
    for view in VIEWS:
        keys = scenarios[next(iter(scenarios))][view]
        mean[view] = {k: _mean([r[view][k] for r in scenarios.values()]) for k in keys}
    return {"scenarios": scenarios, "mean": mean, "upper_distance_m": UPPER_DISTANCE_M,
            "upper_height_m": UPPER_HEIGHT_M, "upper_target_height_m": UPPER_TARGET_HEIGHT_M}


if __name__ == "__main__":
    import json
    print(json.dumps(run(), indent=2, sort_keys=True, default=float))
