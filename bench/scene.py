"""Benchmark ``scene``: HULC scene contacts (issue 8), ``python -m bench.run scene``.

Sequences (world z up, floor z = 0, static boxes from the record's ``scene``):

* ``sit_on_box__<subject>``: the MuJoCo record of ``bench.sim`` when it is ``consistent``;
  otherwise the sit-on-box *plan* of the same generator (its IK reference trajectory, seat
  and floor) turned into a kinematic record (pinocchio FK, no dynamics), named
  ``sit_on_box_plan__<subject>`` so the substitution is visible. The plan stops the thighs
  ~1 cm above the seat (the simulated controller sinks onto it), so the plan record's seat top
  is raised to the lowest thigh point over it: the seated frames then touch the seat.
* ``lift_and_hold_2kg__<subject>``: MuJoCo records (floor + table), when consistent.

Input: the frontal camera of :class:`bench.monocular.CameraRig`, the default
:class:`~bench.monocular.MonocularErrorModel` (seed ``error_seed_for(name)``). Subjects are
1.60 m and 1.85 m; the pipeline does NOT know the height (HULC's setting: the scale is
unknown) and uses the default 1.70 m body. Methods:

* ``without_scene``: Stage I kinematic fit (:class:`KinematicFitter`, default parameters) of
  the 1.70 m model; contacts by the same geometric :class:`DenseContactEstimator` on that pose.
* ``scene``: the same fit followed by :class:`SceneContactTracker` (contact-guided root /
  scale localisation in 5-frame windows, collision resolution, dense contacts).
* ``scene_no_resolve``: localisation only (ablation, HULC "w/o S").

Metrics per method: ``root_err_mm`` (root = hip midpoint vs the record's root),
``scale_err_pct`` (|h * 1.70 m - H| / H), ``mpjpe_world_mm`` (33 landmarks, no alignment),
``non_penetration_pct`` (body points not deeper than 5 mm inside the scene, metrics.
non_penetration_ratio), ``contact_f1`` / ``contact_precision`` / ``contact_recall`` (pooled
over 16 links x frames; ``contact_f1_macro_links``: metrics.contact_scores, F1 per link then
averaged over the links with any positive, so a rarely-true link weighs as much as the
feet), against the links of the ground-truth pose with a body point within 1.5 cm of the
scene (a geometric label: the records have no per-link contact forces), ``slide_err_mm`` (mean per-frame displacement of
the body points of links in ground-truth contact in both frames), ``penetration_max_mm``.

Top level: ``map_hz_100k_points`` (body posing + dense contacts + contact map per frame
against a 100k-point synthetic cloud of the sit_on_box scene; down-sampling, normals and
KD-tree once: ``scene_build_s_100k_points``), ``resolve_hz`` (collision resolution calls per
second, on the record's true poses lowered 4 cm into the scene so that every call samples),
``tracker_step_hz`` (whole per-frame scene stage in the benchmark runs),
``sitting_root_residual_bw_pct``: Stage III's root residual force on the seated frames with
the seat contacts (``sitting_physics``: with and without them, residual force and moment,
seat force vs MuJoCo's seat share; :mod:`bench.scene_physics`); also
``sitting_grf_root_residual_bw_pct_feet_only`` / ``_with_seat``: the GRF least
squares of eq. 3.6 alone (:func:`grf_root_residual_pct`) on the simulated sitting frames with
the sole points vs sole points + the seat contacts this node produces (force [% BW] and
moment [% BW x 1 m] parts of the unexplained root wrench).
"""
from __future__ import annotations

import math
import sys
import time

import numpy as np

from mocap_nodes.core.body_model import build_body
from mocap_nodes.core.kinematic_fit import KinematicFitter
from mocap_nodes.core.metrics import contact_scores, non_penetration_ratio
from mocap_nodes.core.scene import BodySurface, DenseContactEstimator, SceneGeometry, parse_scene, \
    sample_primitive_surface
from mocap_nodes.core.scene_fit import SceneContactTracker, TrackerParams
from mocap_nodes.core.types import PersonKeypoints

from .monocular import CameraRig, MonocularErrorModel, error_seed_for, kinematic_record

SEQUENCES = (("sit_on_box", "small"), ("sit_on_box", "large"), ("lift_and_hold_2kg", "small"),
             ("lift_and_hold_2kg", "large"))
METHODS = ("without_scene", "scene", "scene_no_resolve")
KEYS = ("root_err_mm", "scale_err_pct", "mpjpe_world_mm", "non_penetration_pct", "contact_f1",
        "contact_precision", "contact_recall", "contact_f1_macro_links", "slide_err_mm", "penetration_max_mm")
MODEL_HEIGHT_M = 1.70
PENETRATION_TOL_M = 0.005
GT_CONTACT_M = 0.015


def _plan_record(subject: str) -> dict:
    """The sit-on-box plan of bench.sim as a kinematic record (used when the simulated record
    is not consistent)."""
    from bench.sim.engine import PERSON_IDS, SUBJECTS, _seed_of
    from bench.sim.references import BUILDERS
    from bench.sim.scenes import scene_json
    h, m = SUBJECTS[subject]
    body = build_body(h, m, PERSON_IDS[subject])
    ref = BUILDERS["sit_on_box"](body, np.random.default_rng(_seed_of("sit_on_box", subject, 0)), None)
    step = max(1, int(round((1.0 / 30.0) / ref.dt)))
    q = ref.q[::step]
    # the plan stops the thighs ~1 cm above the seat (the controller then sinks onto it);
    # for a kinematic record the seat top is raised to the lowest thigh point above it
    from bench.sim.scenes import Primitive
    box = ref.prims[0]
    surf = BodySurface(body)
    thigh = surf.link_mask(["l_thigh", "r_thigh", "body"])
    lo = np.asarray(box.pos) - np.asarray(box.size)
    hi = np.asarray(box.pos) + np.asarray(box.size)
    top = hi[2]
    gap = np.inf
    for qk in q:
        X = surf.pose(qk).points_world_m[thigh]
        over = np.all((X[:, :2] >= lo[:2]) & (X[:, :2] <= hi[:2]), axis=1)
        if over.any():
            gap = min(gap, float(X[over, 2].min() - top))
    top += gap if (np.isfinite(gap) and gap > 0) else 0.0
    seat = Primitive(box.name, "box", (box.pos[0], box.pos[1], top / 2), (box.size[0], box.size[1], top / 2))
    return kinematic_record(q, 1.0 / (ref.dt * step), body, scenario="sit_on_box_plan", subject=subject,
                            scene=scene_json([seat]), notes=f"sit_on_box plan (kinematic, no dynamics); seat "
                                                          f"raised by {1e3 * max(gap, 0):.1f} mm to touch the thighs")


def _records(skipped: dict) -> list[tuple[str, dict]]:
    from bench import sim
    out = []
    for scenario, subject in SEQUENCES:
        name = f"{scenario}__{subject}"
        rec = None
        try:
            rec = sim.load(sim.generate_to_file(scenario, subject, 0))
        except Exception as exc:  # noqa: BLE001 - report, fall back below
            skipped[name] = f"generation failed: {exc}"
        if rec is not None and not bool(rec.get("consistent", False)):
            skipped[name] = "record not consistent (simulation failed)"
            rec = None
        if rec is None and scenario == "sit_on_box":
            name = f"sit_on_box_plan__{subject}"
            rec = _plan_record(subject)
        if rec is not None:
            out.append((name, rec))
    return out


def _fit(record: dict, obs, cam, body) -> tuple[np.ndarray, np.ndarray]:
    fitter = KinematicFitter(body)
    T = obs.num_frames
    Q = np.full((T, body.nq), np.nan)
    valid = np.zeros(T, bool)
    for k in range(T):
        kp = PersonKeypoints(obs.person_id, obs.uv_px[k], obs.confidence[k], obs.xyz_rel_cam_m[k])
        r = fitter.fit(kp, cam.intrinsics, cam.T_world_cam, float(obs.t_s[k]))
        Q[k], valid[k] = r.q, r.valid and np.all(np.isfinite(r.q))
    return Q, valid


def _gt_links(record: dict, scene: SceneGeometry) -> np.ndarray:
    """(T, L) ground-truth link contact flags from the record's pose and true body."""
    body = build_body(float(record["height_m"]), float(record["mass_kg"]), str(record.get("person_id", "human")))
    surf = BodySurface(body)
    out = np.zeros((len(record["q"]), len(surf.link_names)), bool)
    for k, q in enumerate(record["q"]):
        d, _ = scene.signed_distance(surf.pose(q).points_world_m)
        for i in range(len(surf.link_names)):
            out[k, i] = np.count_nonzero(d[surf.point_link == i] < GT_CONTACT_M) >= 1
    return out


def _score(Q, H, valid, record, surf, scene, gt_links, link_flags, landmarks) -> dict:
    v = valid & np.all(np.isfinite(Q), axis=1)
    out = {k: None for k in KEYS}
    if not v.any():
        return out
    Hs = np.asarray(H, float)
    root_gt = np.asarray(record["q"])[:, :3]
    out["root_err_mm"] = 1e3 * float(np.mean(np.linalg.norm(Q[v, :3] - root_gt[v], axis=1)))
    out["scale_err_pct"] = 100.0 * float(np.mean(np.abs(Hs[v] * MODEL_HEIGHT_M - record["height_m"]))) / float(record["height_m"])
    out["mpjpe_world_mm"] = 1e3 * float(np.mean(np.linalg.norm(landmarks[v] - record["landmarks_world"][v], axis=-1)))
    D, X = [], []
    for k in np.flatnonzero(v):
        bp = surf.pose(Q[k], float(Hs[k]))
        D.append(scene.signed_distance(bp.points_world_m)[0])
        X.append(bp.points_world_m)
    D = np.array(D)
    out["non_penetration_pct"] = non_penetration_ratio(D, PENETRATION_TOL_M)
    out["penetration_max_mm"] = 1e3 * float(max(0.0, -D.min()))
    pf, gf = link_flags[v], gt_links[v]
    tp, fp, fn = np.sum(pf & gf), np.sum(pf & ~gf), np.sum(~pf & gf)
    out["contact_f1"] = float(2 * tp / (2 * tp + fp + fn)) if (tp + fp + fn) else None
    out["contact_precision"] = float(tp / (tp + fp)) if (tp + fp) else None
    out["contact_recall"] = float(tp / (tp + fn)) if (tp + fn) else None
    sc = contact_scores(pf, gf)
    out["contact_f1_macro_links"] = None if math.isnan(sc.f1) else sc.f1
    # sliding: consecutive valid frames, points of links in GT contact in both frames
    idx = np.flatnonzero(v)
    disp = []
    for a in range(1, len(idx)):
        k0, k1 = idx[a - 1], idx[a]
        if k1 != k0 + 1:
            continue
        links = np.flatnonzero(gt_links[k0] & gt_links[k1])
        m = np.isin(surf.point_link, links)
        if m.any():
            disp.append(np.linalg.norm(X[a][m] - X[a - 1][m], axis=1).mean())
    out["slide_err_mm"] = 1e3 * float(np.mean(disp)) if disp else None
    return out


def _landmarks(tracker_surface_fk, Q, H):
    L, _ = tracker_surface_fk.pose(np.nan_to_num(Q), 1.0)
    root = np.nan_to_num(Q)[:, None, :3]
    return root + np.asarray(H)[:, None, None] * (L - root)


def _run_record(name: str, record: dict, timing: dict) -> dict:
    from mocap_nodes.core.scene_fit import _Attached
    rig = CameraRig.for_record(record)
    cam = rig["frontal"]
    obs = MonocularErrorModel().apply(record, cam, error_seed_for(name))
    body = build_body(MODEL_HEIGHT_M, 70.0, str(record.get("person_id", "human")))
    Q, valid = _fit(record, obs, cam, body)
    prims = parse_scene(record["scene"])
    scene = SceneGeometry.from_primitives(prims, sample_spacing_m=0.03)
    surf = BodySurface(body)
    att = _Attached(surf)
    gt_links = _gt_links(record, scene)
    size = (cam.intrinsics.width, cam.intrinsics.height)
    T = obs.num_frames
    res = {}
    # without the node: same estimator on the uncorrected fit
    est = DenseContactEstimator(surf)
    flags = np.zeros((T, len(surf.link_names)), bool)
    for k in range(T):
        if valid[k]:
            c = est.update(surf.pose(Q[k]), scene, float(obs.t_s[k]))
            flags[k] = [c.link_contact[n] for n in surf.link_names]
    ones = np.ones(T)
    res["without_scene"] = _score(Q, ones, valid, record, surf, scene, gt_links, flags, _landmarks(att, Q, ones))
    for method, resolve in (("scene", True), ("scene_no_resolve", False)):
        tracker = SceneContactTracker(surf, scene, params=TrackerParams(resolve=resolve))
        Qs, Hs = np.full_like(Q, np.nan), np.ones(T)
        fl = np.zeros_like(flags)
        for k in range(T):
            if not valid[k]:
                continue
            t0 = time.perf_counter()
            r = tracker.step(Q[k], obs.uv_px[k], obs.confidence[k], cam.K, cam.T_world_cam, size, float(obs.t_s[k]))
            dt = time.perf_counter() - t0
            if resolve:
                timing["step_s"].append(dt)
            if r.resolve is not None:
                timing["resolve_calls"] += 1
            if r.localized:
                timing["localized_windows"] += 1
            Qs[k], Hs[k] = r.q, r.scale
            fl[k] = [r.contacts.link_contact[n] for n in surf.link_names]
        res[method] = _score(Qs, Hs, valid, record, surf, scene, gt_links, fl, _landmarks(att, Qs, Hs))
    res["gt"] = {"height_m": float(record["height_m"]), "model_height_m": MODEL_HEIGHT_M,
                 "frames": int(T), "valid_frames": int(valid.sum()),
                 "gt_contact_links": sorted({surf.link_names[i] for i in np.flatnonzero(gt_links.any(axis=0))}),
                 "kinematic_record": not bool(record.get("consistent", False))}
    return res


def _speed(record: dict) -> dict:
    """Contact map rate against a 100k-point cloud; collision resolution and localisation
    timings on the same poses (ground-truth trajectory of the 1.70 m model)."""
    prims = parse_scene(record["scene"])
    rng = np.random.default_rng(0)
    target = np.asarray(record["q"])[0, :3]
    pts = []
    for p in prims:
        P, _ = sample_primitive_surface(p, 0.01, plane_half_extent_m=2.0, plane_center_world=target)
        pts.append(P)
    P = np.concatenate(pts)
    P = P[rng.choice(P.shape[0], 100_000, replace=P.shape[0] < 100_000)] + rng.normal(0, 0.003, (100_000, 3))
    t0 = time.perf_counter()
    scene = SceneGeometry.from_cloud(P, np.eye(4), voxel_m=0.02)
    build_s = time.perf_counter() - t0
    body = build_body(MODEL_HEIGHT_M, 70.0, "speed")
    surf = BodySurface(body)
    est = DenseContactEstimator(surf)
    Q = np.asarray(record["q"])
    ts = []
    for k in range(len(Q)):
        t0 = time.perf_counter()
        est.update(surf.pose(Q[k]), scene, k / 30.0)
        ts.append(time.perf_counter() - t0)
    return {"map_hz_100k_points": float(len(ts) / np.sum(ts)), "map_ms_p95_100k_points": 1e3 * float(np.percentile(ts, 95)),
            "scene_build_s_100k_points": build_s, "scene_points_after_voxel": scene.num_points}


def run() -> dict:
    skipped = {}
    timing = {"step_s": [], "resolve_calls": 0, "localized_windows": 0}
    scenarios, sit_rec = {}, None
    for name, rec in _records(skipped):
        print(f"scene: {name}", file=sys.stderr)
        scenarios[name] = _run_record(name, rec, timing)
        if name.startswith("sit_on_box") and sit_rec is None:
            sit_rec = rec
    mean = {}
    for m in METHODS:
        mean[m] = {}
        for k in KEYS:
            vals = [s[m][k] for s in scenarios.values() if s[m].get(k) is not None]
            mean[m][k] = float(np.mean(vals)) if vals else None
    out = {"scenarios": scenarios, "mean": mean, "skipped": skipped}
    out.update(_speed(sit_rec) if sit_rec is not None else {"map_hz_100k_points": None})
    out.update(_resolve_speed(sit_rec) if sit_rec is not None else {"resolve_hz": None})
    st = np.asarray(timing["step_s"])
    out["tracker_step_hz"] = float(len(st) / st.sum()) if st.size else None
    out["tracker_step_ms_p95"] = 1e3 * float(np.percentile(st, 95)) if st.size else None
    out["localized_windows"] = timing["localized_windows"]
    out["sitting_root_residual_bw_pct"] = None
    if sit_rec is not None and bool(sit_rec.get("consistent", False)) and "v" in sit_rec:
        out.update(_sitting_residual(sit_rec))
        from .scene_physics import sitting_residual
        out["sitting_physics"] = sitting_residual(sit_rec)
        ws = out["sitting_physics"].get("with_seat", {})
        out["sitting_root_residual_bw_pct"] = ws.get("root_residual_bw_pct")
    for key, target in (("root_err_mm", None), ("scale_err_pct", None)):
        a, b = mean["without_scene"][key], mean["scene"][key]
        out[f"{key}_reduction_pct"] = 100.0 * (a - b) / a if (a and b is not None) else None
    return out


def grf_root_residual_pct(body, q, v, a, points_world_m, normals_world, links, mu: float = 0.8) -> tuple:
    """Root residual of the GRF least squares of eq. 3.6 on one frame: the 6 root rows of
    inverse dynamics (pinocchio RNEA, ``M_1 a + c_1``: force [N], moment [N m] in the root
    frame) explained by point forces at ``points_world_m`` (K, 3) on link frames ``links`` (K,)
    inside linearised friction pyramids (4 edges, ``mu``) by non-negative least squares.
    Returns (|unexplained force| / (m g) [%], |unexplained moment| / (m g * 1 m) [%]).
    An evaluation of whether a contact set can carry the motion, not the physics stage."""
    import pinocchio as pin
    from scipy.optimize import nnls
    model, _ = body.pinocchio
    data = model.createData()
    b = pin.rnea(model, data, q, v, a)[:6]
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    cols = []
    for x, n, link in zip(points_world_m, normals_world, links):
        fid = model.getFrameId(link)
        J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        r = np.asarray(x) - data.oMf[fid].translation
        Jp = J[:3] - np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]]) @ J[3:]
        n = np.asarray(n, float) / np.linalg.norm(n)
        t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(n, t1)
        for t in (t1, -t1, t2, -t2):
            d = (n + mu * t) / np.linalg.norm(n + mu * t)
            cols.append(Jp[:, :6].T @ d)
    w = body.total_mass * 9.81 / 100.0
    if not cols:
        return float(np.linalg.norm(b[:3])) / w, float(np.linalg.norm(b[3:])) / w
    A = np.array(cols).T
    beta, _ = nnls(A, b)
    r = b - A @ beta
    return float(np.linalg.norm(r[:3])) / w, float(np.linalg.norm(r[3:])) / w


def _sitting_residual(record: dict) -> dict:
    """``sitting_grf_root_residual_bw_pct_{feet_only,with_seat}``: mean over the seated frames of
    the simulated ``sit_on_box`` record (ground-truth q, v, finite-difference a) of
    :func:`grf_root_residual_pct` with the 4 sole points (those within 2 cm of the floor) vs
    the sole points + the seat contacts of :func:`extra_contact_points` (dense contacts of the
    ground-truth pose). Seated frames: a thigh or the pelvis within 1.5 cm of the seat."""
    from mocap_nodes.core.scene import extra_contact_points
    body = build_body(float(record["height_m"]), float(record["mass_kg"]), str(record.get("person_id", "human")))
    surf = BodySurface(body)
    prims = parse_scene(record["scene"])
    seat = [p for p in prims if p.type == "box"]
    if not seat:
        return {}
    scene = SceneGeometry.from_primitives(prims)
    q, v = np.asarray(record["q"]), np.asarray(record["v"])
    a = np.gradient(v, 1.0 / float(record["fps"]), axis=0)
    est = DenseContactEstimator(surf)
    import pinocchio as pin
    model, _ = body.pinocchio
    data = model.createData()
    sole_frames = list(body.contact_frame_names)
    sole_links = [body.name(f"{n.split('_')[0]}_foot") for n in sole_frames]
    feet_only, with_seat, seated = [], [], []
    for k in range(len(q)):
        bp = surf.pose(q[k])
        c = est.update(bp, scene, k / float(record["fps"]))
        on_seat = np.min(np.concatenate([seat[0].distance(bp.points_world_m[surf.link_mask(["l_thigh", "r_thigh", "body"])])])) < GT_CONTACT_M
        if not on_seat:
            continue
        seated.append(k)
        pin.framesForwardKinematics(model, data, q[k])
        P = [data.oMf[model.getFrameId(n)].translation.copy() for n in sole_frames]
        keep = [i for i in range(4) if P[i][2] < 0.02]
        pts, nrm, lk = [P[i] for i in keep], [np.array([0, 0, 1.0])] * len(keep), [sole_links[i] for i in keep]
        feet_only.append(grf_root_residual_pct(body, q[k], v[k], a[k], pts, nrm, lk))
        ex = [e for e in extra_contact_points(surf, c, q[k]) if e.normal_world[2] > 0.7]
        M = {e.link_frame: data.oMf[model.getFrameId(e.link_frame)] for e in ex}
        pts2 = pts + [M[e.link_frame].rotation @ np.asarray(e.p_link) + M[e.link_frame].translation for e in ex]
        with_seat.append(grf_root_residual_pct(body, q[k], v[k], a[k], pts2, nrm + [np.asarray(e.normal_world) for e in ex],
                                               lk + [e.link_frame for e in ex]))
    if not feet_only:
        return {}
    fo, ws = np.array(feet_only), np.array(with_seat)
    return {"sitting_grf_root_residual_bw_pct_feet_only": float(fo[:, 0].mean()),
            "sitting_grf_root_residual_bw_pct_with_seat": float(ws[:, 0].mean()),
            "sitting_grf_root_moment_pct_bw_m_feet_only": float(fo[:, 1].mean()),
            "sitting_grf_root_moment_pct_bw_m_with_seat": float(ws[:, 1].mean()),
            "sitting_frames": len(feet_only),
            # MuJoCo: share of the weight not carried by the feet while seated (the seat's)
            "sitting_seat_weight_share_pct_mujoco": (
                100.0 * float(1.0 - np.mean(np.asarray(record["foot_force_world"])[seated][:, :, 2].sum(axis=1))
                              / (body.total_mass * 9.81)) if "foot_force_world" in record else None)}


def _resolve_speed(record: dict) -> dict:
    """Collision resolution rate on penetrating poses: the record's poses pushed 4 cm into the
    scene (root lowered). ``resolve_*``: default parameters (the translation-only correction
    usually suffices here); ``resolve_sampling_*``: ``translation_first=False``, so that every
    call runs the sampling (the worst case)."""
    from mocap_nodes.core.scene_fit import CollisionResolver, ResolveParams
    prims = parse_scene(record["scene"])
    scene = SceneGeometry.from_primitives(prims)
    body = build_body(float(record["height_m"]), float(record["mass_kg"]), "speed")
    surf = BodySurface(body)
    rig = CameraRig.for_record(record)
    cam = rig["frontal"]
    Q = np.asarray(record["q"])[::3].copy()
    Q[:, 2] -= 0.04
    uv = cam.project(record["landmarks_world"][::3])
    size = (cam.intrinsics.width, cam.intrinsics.height)
    out = {}
    for key, params in (("resolve", ResolveParams()), ("resolve_sampling", ResolveParams(translation_first=False))):
        res = CollisionResolver(surf, params)
        ts, resolved, before, after = [], 0, [], []
        for k in range(len(Q)):
            t0 = time.perf_counter()
            r = res.resolve(Q[k], 1.0, scene, uv[k], np.full(33, 0.9), cam.K, cam.T_world_cam, size)
            ts.append(time.perf_counter() - t0)
            resolved += int(r.resolved)
            before.append(r.inside_before)
            after.append(r.inside_after)
        out.update({f"{key}_hz": float(len(ts) / np.sum(ts)), f"{key}_ms_p95": 1e3 * float(np.percentile(ts, 95)),
                    f"{key}_resolved_pct": 100.0 * resolved / len(ts),
                    f"{key}_inside_points_before": float(np.mean(before)),
                    f"{key}_inside_points_after": float(np.mean(after))})
    out["load_average_1min"] = float(__import__("os").getloadavg()[0])
    return out
