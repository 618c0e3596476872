"""Sitting root residual of Stage III with and without the seat contacts (issue 8 key
``sitting_root_residual_bw_pct``), used by ``bench.scene``.

Input: a consistent MuJoCo ``sit_on_box`` record of ``bench.sim`` (the body sits down on a
box and stands up; the box carries part of the weight). Stage III
(:class:`~mocap_nodes.core.physics.PhysicsStage`, default parameters) tracks the record's
ground-truth kinematics (``q``, ``v``; no Stage I noise, so the figure isolates the contact
model) with the ground-truth sole contacts (a sole point is flagged while MuJoCo's contact
force on its foot exceeds 5 % BW and it is within 2 cm of the floor), twice:

* ``without_seat``: the soles only — what PhysCap models; the seat's share of the weight
  can only come from the root residual force (or the character sinks and tracking is lost);
* ``with_seat``: plus the body-scene contacts the scene-contact node produces on that pose
  (:class:`~mocap_nodes.core.scene.DenseContactEstimator` on the record's scene,
  :func:`~mocap_nodes.core.scene.extra_contact_points`, feet excluded), fed through the same
  conversion as the physics node (:func:`~mocap_nodes.core.pipeline.scene_contact_points`
  from the cloud fields).

Per variant over the seated frames (a thigh or the pelvis within 1.5 cm of the seat in the
ground truth): ``root_residual_bw_pct`` (mean |root residual force| / body weight, unfiltered, frames
with a physics result), ``root_residual_moment_pct_bw_m`` (mean |root residual moment| about
the root / (body weight x 1 m)), ``passthrough_pct`` (frames the stage fell back to the kinematics:
tracking lost / failures), ``seat_force_bw_pct`` (mean vertical force on the scene contacts),
``mpjpe_mm`` (33 landmarks of the physics pose vs the record's, no alignment). MuJoCo's
``seat_weight_share_pct`` is reported beside them.
"""
from __future__ import annotations


import numpy as np
import pinocchio as pin

from mocap_nodes.core.body_model import G, build_body
from mocap_nodes.core.kinematic_fit import KinematicFitter
from mocap_nodes.core.physics import ContactState, PhysicsParams, PhysicsStage
from mocap_nodes.core.pipeline import SceneInput, scene_contact_points
from mocap_nodes.core.scene import BodySurface, DenseContactEstimator, SceneGeometry, extra_contact_points, parse_scene

SEATED_M = 0.015  # a thigh / pelvis point this close to the seat = seated (ground truth)


def _sole_flags(record: dict, fitter: KinematicFitter, q: np.ndarray, k: int, weight_N: float) -> np.ndarray:
    F = np.asarray(record["foot_force_world"], float)[k]  # (2, 3) left, right
    loaded = F[:, 2] > 0.05 * weight_N
    h = fitter.contact_points_world(q)[:, 2]
    return np.array([loaded[0], loaded[0], loaded[1], loaded[1]]) & (h < 0.02)


def sitting_residual(record: dict) -> dict:
    """See the module docstring; {} when the record has no box."""
    body = build_body(float(record["height_m"]), float(record["mass_kg"]), "sit")
    prims = parse_scene(record["scene"])
    seat = [p for p in prims if p.type == "box"]
    if not seat:
        return {}
    weight = body.total_mass * G
    surf = BodySurface(body)
    scene = SceneGeometry.from_primitives(prims)
    fitter = KinematicFitter(body)
    model, _ = body.pinocchio
    data = model.createData()
    Q, V = np.asarray(record["q"], float), np.asarray(record["v"], float)
    L_gt = np.asarray(record["landmarks_world"], float)
    dt = 1.0 / float(record["fps"])
    est = DenseContactEstimator(surf)
    thigh_pelvis = surf.link_mask(["l_thigh", "r_thigh", "body"])
    stages = {"without_seat": PhysicsStage(body, PhysicsParams()), "with_seat": PhysicsStage(body, PhysicsParams())}
    for st in stages.values():
        st.reset(Q[0], V[0])
    acc = {name: {"resid": [], "moment": [], "seat": [], "pass": 0, "mpjpe": []} for name in stages}
    seated = []
    for k in range(1, len(Q)):
        bp = surf.pose(Q[k])
        c = est.update(bp, scene, k * dt)
        is_seated = float(np.min(seat[0].distance(bp.points_world_m[thigh_pelvis]))) < SEATED_M
        flags = _sole_flags(record, fitter, Q[k], k, weight)
        ex = extra_contact_points(surf, c, Q[k])
        # the node's path: world body points + outward body normals + signed distances
        pin_frames = [e.link_frame for e in ex]
        pin.framesForwardKinematics(model, data, Q[k])
        X = np.array([data.oMf[model.getFrameId(e.link_frame)].act(np.asarray(e.p_link, float))
                      for e in ex]).reshape(-1, 3)
        n_scene = np.array([e.normal_world for e in ex], float).reshape(-1, 3)
        d = np.array([float(np.dot(x - np.asarray(e.scene_point_world_m), np.asarray(e.normal_world)))
                      for x, e in zip(X, ex)])
        sc = SceneInput(points_world_m=X, body_normals_world=-n_scene, signed_distance_m=d,
                        link_frames=tuple(pin_frames), probability=np.array([e.probability for e in ex]))
        sc.check()
        extra = scene_contact_points(model, data, Q[k], sc)
        for name, st in stages.items():
            r = st.step(Q[k], V[k], ContactState(flags.astype(float)), dt, stationary=False,
                        extra_contacts=extra if name == "with_seat" else None)
            if not is_seated:
                continue
            a = acc[name]
            if r.fallback is not None:
                a["pass"] += 1
            else:
                w = r.root_residual_raw_wrench  # before the output low-pass (norms: any frame)
                a["resid"].append(100.0 * float(np.linalg.norm(w[:3])) / weight)
                a["moment"].append(100.0 * float(np.linalg.norm(w[3:])) / weight)
                a["seat"].append(100.0 * float(r.extra_contact_force_world_N[:, 2].sum()) / weight)
            if np.all(np.isfinite(r.q)):
                a["mpjpe"].append(1e3 * float(np.mean(np.linalg.norm(fitter.landmarks_world(r.q) - L_gt[k], axis=1))))
        if is_seated:
            seated.append(k)
    if not seated:
        return {}
    F = np.asarray(record["foot_force_world"], float)[seated]
    out = {"sitting_frames": len(seated),
           "seat_weight_share_pct_mujoco": 100.0 * float(1.0 - np.mean(F[:, :, 2].sum(axis=1)) / weight)}
    for name, a in acc.items():
        out[name] = {"root_residual_bw_pct": float(np.mean(a["resid"])) if a["resid"] else None,
                     "root_residual_moment_pct_bw_m": float(np.mean(a["moment"])) if a["moment"] else None,
                     "passthrough_pct": 100.0 * a["pass"] / len(seated),
                     "seat_force_bw_pct": float(np.mean(a["seat"])) if a["seat"] else None,
                     "mpjpe_mm": float(np.mean(a["mpjpe"])) if a["mpjpe"] else None}
    return out


if __name__ == "__main__":  # python -m bench.scene_physics [small|large]
    import json
    import sys

    from bench import sim
    from bench.scenarios import SIM_CACHE_DIR
    subject = sys.argv[1] if len(sys.argv) > 1 else "small"
    rec = sim.load(sim.generate_to_file("sit_on_box", subject, 0, out_dir=str(SIM_CACHE_DIR)))
    print(json.dumps(sitting_residual(rec), indent=1))
