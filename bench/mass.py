"""Benchmark ``mass``: object mass from observed manipulation (issue 9, ``make bench-mass``).

Records: MuJoCo ``lift_and_hold`` ground truth of ``bench.sim`` (sim seed 0) for the
benchmark masses :data:`MASSES_KG` and the held-out masses :data:`HELD_OUT_KG`, both
subjects. The held-out masses are ``bench.sim`` scenarios ``lift_and_hold_<m>kg`` too
(``bench.sim.lift_and_hold_scenario``: same plan, controller and physics), cached in
``bench/data/mass``. Records the generator flags ``consistent=False`` (the person fell or
needed > 3 % BW of root assistance) are *not* scored; they are listed in ``excluded``.

The generator's behaviour model (``bench.sim.references.handling_plan``, ``docs/sim.md``):
one hand below 3 kg, both hands from 3 kg, reach/grip/lift durations growing linearly
with the mass, hold point slightly closer and higher for heavier objects, the combined CoM
planned over the centre of the feet. The estimator does not use these relations: the
physics cues use only Newton/Euler balance, and the kinematic cue is a fixed prior from
MACS's qualitative findings (``mocap_nodes.core.mass``). That prior's "both hands ->
heavier" matches the generator's 3 kg switch by construction (both follow MACS): its
figures here are optimistic and are reported separately (``*_fused`` vs ``*_physics``).

Methods (``scenarios.<record>.<method>``; each runs :class:`MassEstimator` over the record -
every frame with body data, flagged carried or not - and scores the estimate of the last
carried frame before the put-down):

* ``gt_forces``: upper bound with force plates: GT body CoM, GT object position, CoP and
  vertical GRF from MuJoCo's contact forces, GT hand landmarks; cues static balance
  (measured CoP) + GRF load + kinematic prior.
* ``gt_kinematics_physics`` / ``gt_kinematics_fused``: GT body, sole points and object but
  no forces: static balance about the CoP reference (calibrated on the frames before the
  lift, ``mocap_nodes.core.mass.cop_reference``), without / with the kinematic prior.
* ``pipeline_physics`` / ``pipeline_fused``: what the deployed node graph sees: the
  frontal camera through ``bench.monocular.MonocularErrorModel`` (error seed
  ``error_seed_for(<record>)``), :class:`~mocap_nodes.core.pipeline.MocapPipeline` (Stage I
  with E_floor, learned Stage II contacts, Stage III; camera pose known) -> the physics
  node's body CoM and base of support, the sole points (all four, for the CoP reference)
  and hand landmarks of the physics configuration (the node's default ``hand_source:
  physics``); the object position is the GT object
  position plus :data:`OBJECT_NOISE` standing in for ArUco (no rendered images: the ArUco
  path itself is tested in ``test/test_aruco.py``). No forces (the physics stage balances
  the body alone, so its GRF carries no information about the object). Until 2026-12-19
  this source was the Stage I fit alone without contacts (no E_floor, no Stage III).
* ``pipeline_kinematic``: the kinematic prior alone on the pipeline's hand states.
* ``pipeline_side_physics`` / ``pipeline_side_fused``: the same pipeline with the camera at
  the person's side (``CameraRig`` view ``side``, 90 deg from the frontal one; same error
  model and seed): the forward-backward CoM shift a held object causes lies in that image
  plane instead of along the camera's depth axis. Where to put the camera, not a
  different estimator.
* ``pipeline_fused_loop``: ``pipeline_fused`` with the loop the node graph closes: the
  physics stage of each frame gets the previous frame's estimate as a hand load
  (``hand_load_world_N`` = :func:`mocap_nodes.core.physics.held_object_load`, as the physics
  node does with ``held_object_load``), which also pauses its lean prior while the object
  is carried; the estimator runs frame by frame on that physics output.
* ``gt_kinematics_dynamic`` / ``pipeline_dynamic``: ``gt_kinematics_physics`` /
  ``pipeline_fused`` plus the dynamic (lift) balance cue (``use_dynamic_balance``,
  ``mocap_nodes.core.mass.dynamic_balance_cue``), which the node leaves off by default.

Keys per method: ``mass_true_kg``, ``mass_est_kg``, ``sigma_kg``, ``interval_lo_kg``,
``interval_hi_kg``, ``abs_err_kg``, ``rel_err_pct``, ``class_true``, ``class_pred``,
``in_interval``, ``light_heavy_correct`` (null for medium truths), ``latency_ms`` (mean
compute time of one ``MassEstimator.update``), ``carried_frames``, ``static_frames``.
``mean.<method>``: ``mass_mae_kg``, ``mass_rel_err_pct`` (all), ``mass_rel_err_pct_2_10kg``,
``light_heavy_acc`` (entries whose truth is light or heavy), ``three_class_acc``,
``interval_coverage_pct``, ``latency_ms``, ``entries``. Published anchors (issue 9): light
vs heavy 95 % from optical mocap kinematics, 74.8 % from video pose; three classes 50.8 %
from video pose.
"""
from __future__ import annotations

import math
import sys
import time
from typing import Optional

import numpy as np

MASSES_KG = (0.2, 2.0, 5.0, 10.0)
HELD_OUT_KG = (0.5, 1.0, 1.5, 2.5, 4.0)
SUBJECTS = ("small", "large")
HELD_OUT_DIR = "bench/data/mass"
SCENARIO_DIR = "bench/data/scenarios"
OBJECT_NOISE = {"sigma_xy_m": 0.005, "sigma_depth_frac": 0.01, "bias_depth_frac_max": 0.01}
"""Object position error standing in for ArUco: white noise 5 mm perpendicular to the camera
ray and 1 % of the distance along it, plus a per-record depth bias uniform in +-1 %
(seeded). A 5-8 cm marker at ~3.5 m (the frontal camera) is ~10-15 px wide at 640 px;
square-marker PnP depth errors of ~1-2 % are typical there (our synthetic test: < 1 %
at 0.7-1 m)."""
METHODS = ("gt_forces", "gt_kinematics_physics", "gt_kinematics_fused", "pipeline_physics",
           "pipeline_fused", "pipeline_kinematic", "pipeline_side_physics", "pipeline_side_fused",
           "gt_kinematics_dynamic", "pipeline_dynamic", "pipeline_fused_loop")


def records(skipped: dict) -> list[tuple[str, dict, bool]]:
    """(name, record, held_out) for every consistent record; the others go to ``skipped``."""
    from bench import sim
    out = []
    todo = [(m, s, False) for m in MASSES_KG for s in SUBJECTS] + [(m, s, True) for m in HELD_OUT_KG for s in SUBJECTS]
    for m, s, held in todo:
        scenario = sim.lift_and_hold_scenario(m)
        name = f"{scenario}__{s}"
        try:
            rec = sim.load(sim.generate_to_file(scenario, s, 0, out_dir=HELD_OUT_DIR if held else SCENARIO_DIR))
        except Exception as exc:  # noqa: BLE001 - report and go on
            skipped[name] = f"generation failed: {exc}"
            continue
        if not bool(rec.get("consistent", False)):
            skipped[name] = "record not consistent: " + str(rec.get("notes", ""))
            continue
        out.append((name, rec, held))
    return out



OBJECT_RADIUS_M = 0.15
"""Known object size for the hand tracker (the largest half extent of the benchmark boxes);
a real deployment sets it per object (node parameter ``object_half_extents_m``)."""


class _Kin:
    """Body-only CoM, sole contact points + lateral axes, landmarks of a q (pinocchio)."""

    def __init__(self, body):
        import pinocchio as pin
        from mocap_nodes.core.balance import FloorPlane
        self.pin = pin
        self.model, geom = body.pinocchio
        self.data = self.model.createData()
        self.fid = [self.model.getFrameId(n) for n in body.contact_frame_names]
        self.lid = [self.model.getFrameId(n) for n in body.landmark_frame_names]
        self.half_width = 0.5 * float(body.link("l_foot").geoms[0].size[1])
        self.plane = FloorPlane()  # floor z = 0: plane coordinates = world x, y

    def __call__(self, q):
        pin = self.pin
        com = pin.centerOfMass(self.model, self.data, q).copy()
        pin.updateFramePlacements(self.model, self.data)
        pos = np.array([self.data.oMf[f].translation for f in self.fid])
        lat = np.array([self.data.oMf[f].rotation[:, 1] for f in self.fid])
        lm = np.array([self.data.oMf[f].translation for f in self.lid])
        return com, pos, lat, lm

    def bos(self, pos, lat, active):
        from mocap_nodes.core.balance import support_polygon
        if not np.any(active):
            return np.zeros((0, 2))
        poly = support_polygon(pos[active], lat[active], self.half_width, self.plane)
        return np.asarray(poly.vertices_2d, float)


def _object_observation(rec: dict, camera, seed: int) -> np.ndarray:
    """GT object position + :data:`OBJECT_NOISE` (along / across the camera ray)."""
    rng = np.random.default_rng(seed)
    x = np.asarray(rec["object_pos_world"], float)
    cam_pos = camera.position_world
    ray = x - cam_pos
    dist = np.linalg.norm(ray, axis=1, keepdims=True)
    u = ray / dist
    n = rng.normal(0.0, OBJECT_NOISE["sigma_xy_m"], x.shape)
    n -= np.sum(n * u, axis=1, keepdims=True) * u          # across the ray
    bias = rng.uniform(-1, 1) * OBJECT_NOISE["bias_depth_frac_max"]
    depth = (bias + rng.normal(0.0, OBJECT_NOISE["sigma_depth_frac"], (len(x), 1))) * dist
    return x + n + depth * u


def _gt_inputs(rec: dict, body, kin: _Kin, forces: bool) -> dict:
    """Per-frame estimator inputs from the ground truth."""
    T = len(rec["t_s"])
    com = np.asarray(rec["com_world"], float)
    bos, palms, cop, grf, feet = [], [], [], [], []
    labels = np.asarray(rec["contact_labels"], bool)
    from mocap_nodes.core.mass_hands import palm_points
    for k in range(T):
        _, pos, lat, lm = kin(rec["q"][k])
        bos.append(kin.bos(pos, lat, labels[k]))
        feet.append(pos)
        palms.append(palm_points(rec["landmarks_world"][k], np.ones(33)))
        if forces:
            fn = np.asarray(rec["contact_force_world"][k])[:, 2]
            cop.append(np.append(fn @ pos[:, :2] / fn.sum(), 0.0) if fn.sum() > 1.0 else np.full(3, np.nan))
            grf.append(float(np.asarray(rec["foot_force_world"][k])[:, 2].sum()))
    return {"t": np.asarray(rec["t_s"], float), "com": com, "obj": np.asarray(rec["object_pos_world"], float),
            "bos": bos, "feet": feet, "palm": palms, "cop": cop if forces else None, "grf": grf if forces else None}


def _pipeline_inputs(name: str, rec: dict, kin: _Kin, view: str = "frontal") -> dict:
    """Per-frame inputs from the deployed monocular pipeline (camera ``view`` of
    ``CameraRig``): :func:`bench.physics.run_pipeline` - Stage I with E_floor, Stage II from
    the packaged learned contact estimator (the contact node's default), Stage III - as the
    physics node runs it; body CoM and base of support are the physics outputs the node
    publishes (``com``, ``base_of_support``), the sole points and hand landmarks those of
    the physics configuration."""
    from .monocular import CameraRig, error_seed_for
    from .physics import run_pipeline
    rig = CameraRig.for_record(rec)
    seed = error_seed_for(name)
    run = run_pipeline(rec, rig, seed, learned=True, view=view)
    frames = [_physics_mass_inputs(kin, run["q_phys"][k], run["com_phys"][k], run["support_polygon"][k])
              for k in range(run["frames"])]
    palms, com, bos, feet = (list(x) for x in zip(*frames))
    return {"t": np.asarray(rec["t_s"], float), "com": np.array(com), "obj": _object_observation(rec, rig[view], seed + 1),
            "bos": bos, "feet": feet, "palm": palms, "cop": None, "grf": None}


def _physics_mass_inputs(kin: "_Kin", q, com, polygon) -> tuple:
    """(palms (2, 3), body CoM (3,), base of support (K, 2), sole points (4, 3) or None) of one
    physics frame, as the mass node reads them (hand_source physics); NaN / empty without a
    finite physics state."""
    from mocap_nodes.core.mass_hands import palm_points
    q, com = np.asarray(q, float), np.asarray(com, float)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(com))):
        return np.full((2, 3), np.nan), np.full(3, np.nan), np.zeros((0, 2)), None
    _, pos, _, lm = kin(q)
    return palm_points(lm, np.ones(33)), com, np.asarray(polygon, float).reshape(-1, 2), pos


class _OnlineMass:
    """Hand tracker + :class:`MassEstimator`, one frame at a time (what the mass node does per
    keypoint frame): :meth:`update` returns the frame's estimate (None while not carried);
    :meth:`result` the estimate of the last carried frame, mean update time [ms], carried
    and static frame counts."""

    def __init__(self, body_mass_kg: float, params):
        from mocap_nodes.core.mass import MassEstimator
        from mocap_nodes.core.mass_hands import HandObjectTracker
        self.tracker = HandObjectTracker(object_half_extents_m=[OBJECT_RADIUS_M])
        self.est = MassEstimator(body_mass_kg, params)
        self.final, self.ms, self.carried = None, [], 0
        self.best_frames, self.frames = [], []

    def update(self, t: float, palm, obj, com, bos, feet=None, cop=None, grf=None):
        from mocap_nodes.core.mass import MassFrame
        hs = self.tracker.update(t, palm, obj)
        # a carried frame without the object position is a gap, as in the node
        body = bool(np.all(np.isfinite(com))) and not (hs.carried and (obj is None or not np.all(np.isfinite(obj))))
        fr = MassFrame(t, com, obj, bos, hs.holding, cop, grf, feet) if body else None  # not carried: calibrates
        t0 = time.perf_counter()
        e = self.est.update(fr, hs.carried)
        if hs.carried and body:
            self.ms.append((time.perf_counter() - t0) * 1e3)
            self.carried += 1
            self.frames.append(fr)
            self.final = e
            return e
        if self.frames:
            self.best_frames, self.frames = (self.frames if len(self.frames) > len(self.best_frames)
                                             else self.best_frames), []
        return None

    def result(self) -> dict:
        from mocap_nodes.core.mass import hold_mask
        best = self.frames if len(self.frames) > len(self.best_frames) else self.best_frames
        return {"estimate": self.final, "latency_ms": float(np.mean(self.ms)) if self.ms else math.nan,
                "carried_frames": self.carried,
                "static_frames": int(hold_mask(best, self.est.params).sum()) if best else 0}


def run_estimator(inp: dict, body_mass_kg: float, params) -> dict:
    """:class:`_OnlineMass` over a sequence of per-frame inputs (:func:`_gt_inputs`,
    :func:`_pipeline_inputs`)."""
    om = _OnlineMass(body_mass_kg, params)
    for k in range(len(inp["t"])):
        om.update(float(inp["t"][k]), inp["palm"][k], inp["obj"][k], inp["com"][k], inp["bos"][k],
                  inp["feet"][k] if inp.get("feet") is not None else None,
                  None if inp["cop"] is None else inp["cop"][k], None if inp["grf"] is None else inp["grf"][k])
    return om.result()


def _pipeline_loop(name: str, rec: dict, kin: "_Kin", body_mass_kg: float, params) -> dict:
    """``pipeline_fused_loop``: the frontal pipeline with the estimator in the loop - each
    frame's estimate is the next frame's hand load in Stage III (module docstring)."""
    from mocap_nodes.core.physics import held_object_load

    from .monocular import CameraRig, error_seed_for
    from .physics import run_pipeline
    rig = CameraRig.for_record(rec)
    seed = error_seed_for(name)
    obj = _object_observation(rec, rig["frontal"], seed + 1)
    t_s = np.asarray(rec["t_s"], float)
    om = _OnlineMass(body_mass_kg, params)

    nan_q = np.full(42, np.nan)

    def on_frame(k: int, st):
        ph = None if st is None else st.physics
        palm, com, bos, feet = (_physics_mass_inputs(kin, ph.q, ph.com_world_m, ph.support_polygon_world_m)
                                if ph is not None else _physics_mass_inputs(kin, nan_q, nan_q[:3], ()))
        e = om.update(float(t_s[k]), palm, obj[k], com, bos, feet)
        return None if e is None else held_object_load(e.mass_kg, e.hands_holding)

    run_pipeline(rec, rig, seed, learned=True, on_frame=on_frame)
    return om.result()


def _score(out: dict, m_true: float) -> dict:
    from mocap_nodes.core.mass import mass_class
    e = out["estimate"]
    res = {"mass_true_kg": m_true, "mass_est_kg": None, "sigma_kg": None, "interval_lo_kg": None,
           "interval_hi_kg": None, "abs_err_kg": None, "rel_err_pct": None, "class_true": mass_class(m_true),
           "class_pred": None, "in_interval": None, "light_heavy_correct": None,
           "latency_ms": _num(out["latency_ms"]), "carried_frames": out["carried_frames"],
           "static_frames": out["static_frames"]}
    if e is None:
        return res
    lo, hi = e.interval_kg
    res.update({"mass_est_kg": e.mass_kg, "sigma_kg": e.sigma_kg, "interval_lo_kg": lo, "interval_hi_kg": hi,
                "abs_err_kg": abs(e.mass_kg - m_true), "rel_err_pct": 100.0 * abs(e.mass_kg - m_true) / m_true,
                "class_pred": e.mass_class, "in_interval": bool(lo <= m_true <= hi),
                "cues": {k: {"mass_kg": _num(c.mass_kg), "sigma_kg": _num(c.sigma_kg), "note": c.note}
                         for k, c in e.cues.items()}})
    if res["class_true"] != "medium":
        p_heavy = e.class_probabilities[2] / max(e.class_probabilities[0] + e.class_probabilities[2], 1e-12)
        res["light_heavy_correct"] = bool((p_heavy > 0.5) == (res["class_true"] == "heavy"))
    return res


def _num(x) -> Optional[float]:
    return None if x is None or not math.isfinite(float(x)) else float(x)


def _means(entries: list[dict]) -> dict:
    def avg(key, sel=lambda r: True, scale=1.0):
        v = [float(r[key]) * scale for r in entries if sel(r) and r.get(key) is not None]
        return float(np.mean(v)) if v else None
    scored = [r for r in entries if r["class_pred"] is not None]
    return {"mass_mae_kg": avg("abs_err_kg"), "mass_rel_err_pct": avg("rel_err_pct"),
            "mass_rel_err_pct_2_10kg": avg("rel_err_pct", lambda r: 2.0 <= r["mass_true_kg"] <= 10.0),
            "light_heavy_acc": avg("light_heavy_correct", scale=100.0),
            "three_class_acc": (100.0 * float(np.mean([r["class_pred"] == r["class_true"] for r in scored]))
                                if scored else None),
            "interval_coverage_pct": avg("in_interval", scale=100.0), "latency_ms": avg("latency_ms"),
            "entries": len(entries), "entries_without_estimate": len(entries) - len(scored)}


def method_params():
    """MassParams per method (cue switches; everything else default)."""
    from mocap_nodes.core.mass import MassParams
    return {
        "gt_forces": MassParams(com_sigma_m=0.002, object_sigma_m=0.002, com_bias_sigma_m=0.002),  # GT positions
        "gt_kinematics_physics": MassParams(use_kinematic=False, com_sigma_m=0.002, object_sigma_m=0.002,
                                            com_bias_sigma_m=0.002),
        "gt_kinematics_fused": MassParams(com_sigma_m=0.002, object_sigma_m=0.002, com_bias_sigma_m=0.002),
        "pipeline_physics": MassParams(use_kinematic=False, balance_accelerations=False),
        "pipeline_fused": MassParams(balance_accelerations=False),
        "pipeline_kinematic": MassParams(use_static_balance=False, use_grf=False),
        "pipeline_side_physics": MassParams(use_kinematic=False, balance_accelerations=False),
        "pipeline_side_fused": MassParams(balance_accelerations=False),
        "gt_kinematics_dynamic": MassParams(use_kinematic=False, com_sigma_m=0.002, object_sigma_m=0.002,
                                            com_bias_sigma_m=0.002, use_dynamic_balance=True),
        "pipeline_dynamic": MassParams(balance_accelerations=False, use_dynamic_balance=True),
        "pipeline_fused_loop": MassParams(balance_accelerations=False),
    }


def run() -> dict:
    from mocap_nodes.core.body_model import build_body
    skipped: dict = {}
    recs = records(skipped)
    params = method_params()
    scen: dict = {}
    per_method: dict = {m: [] for m in METHODS}
    per_method_held: dict = {m: [] for m in METHODS}
    t_wall = time.perf_counter()
    for name, rec, held in recs:
        body = build_body(float(rec["height_m"]), float(rec["mass_kg"]), str(rec["person_id"]))
        kin = _Kin(body)
        mb, mo = float(rec["mass_kg"]), float(rec["object_mass_kg"])
        inputs = {"gt_forces": _gt_inputs(rec, body, kin, True)}
        inputs["gt_kinematics"] = dict(inputs["gt_forces"], cop=None, grf=None)
        inputs["pipeline"] = _pipeline_inputs(name, rec, kin)
        inputs["pipeline_side"] = _pipeline_inputs(name, rec, kin, "side")
        scen[name] = {"held_out": held}
        for m in METHODS:
            src = ("gt_forces" if m == "gt_forces" else "gt_kinematics" if m.startswith("gt_")
                   else "pipeline_side" if m.startswith("pipeline_side") else "pipeline")
            if m == "pipeline_fused_loop":
                res = _score(_pipeline_loop(name, rec, kin, mb, params[m]), mo)
            else:
                res = _score(run_estimator(inputs[src], mb, params[m]), mo)
            scen[name][m] = res
            (per_method_held if held else per_method)[m].append(res)
        print(f"mass: {name}: " + ", ".join(f"{m} {scen[name][m]['mass_est_kg']}" for m in METHODS),
              file=sys.stderr, flush=True)
    return {"scenarios": scen,
            "mean": {m: _means(per_method[m]) for m in METHODS},
            "mean_held_out": {m: _means(per_method_held[m]) for m in METHODS},
            "mean_all": {m: _means(per_method[m] + per_method_held[m]) for m in METHODS},
            "excluded": skipped, "object_noise": OBJECT_NOISE,
            "anchors": {"light_heavy_acc_optical_mocap_pct": 95.0, "light_heavy_acc_video_pose_pct": 74.8,
                        "three_class_acc_video_pose_pct": 50.8},
            "wall_s": time.perf_counter() - t_wall}


if __name__ == "__main__" and len(sys.argv) > 1 and sys.argv[1] == "--generate":
    # python -m bench.mass --generate: simulate/cache the held-out records only
    sk: dict = {}
    for name, rec, held in records(sk):
        print(name, "held-out" if held else "", "consistent")
    for k, v in sk.items():
        print(k, "SKIPPED", v[:200])
