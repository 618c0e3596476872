"""Read the standard output topics of one person back from a bag (a recording of the live
graph, or a ``mocap-process`` output) into arrays; build the report series and the accuracy
against a scenario ground truth from them.

Only the standard topics are used (``joint_states``, ``contacts``, ``com``,
``base_of_support``, ``root_residual``), so the same code scores the graph and offline
processing. Ground truth: the ``bench.bags`` ``<bag>.gt.npz`` dictionary
(``bench.bags.load_ground_truth``): ``stamps_ns``, ``q``, ``landmarks_world``,
``foot_force_world``, ``contact_labels``, ``mass_kg``, ``height_m``, ``consistent``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from ..bag.io import read_bag
from ..core.errors import InputValueError
from ..core.types import stamp_to_ns
from ..ros_io.topics import BODIES_PREFIX, person_topic
from .report import ReportSeries, torque_columns

GRAVITY = 9.81


@dataclass
class PersonOutputs:
    """Per-stamp outputs of one person (rows sorted by stamp; NaN where a topic had no
    message at that stamp). ``q_joints`` (T, 35) / ``tau_Nm`` (T, 35) in ``joint_names``
    order; ``contact_force_world_N`` (T, 4, 3), ``contact_active`` (T, 4);
    ``com_world_m`` (T, 3); ``bos_min_m`` / ``bos_max_m`` (T, 2); ``root_residual`` (T, 6)."""
    person_id: str
    stamps_ns: np.ndarray
    joint_names: list
    q_joints: np.ndarray
    tau_Nm: np.ndarray
    contact_force_world_N: np.ndarray
    contact_active: np.ndarray
    com_world_m: np.ndarray
    bos_min_m: np.ndarray
    bos_max_m: np.ndarray
    root_residual: np.ndarray
    counts: dict = field(default_factory=dict)


def persons_in_bag(path) -> list[str]:
    """Person ids with a ``joint_states`` topic in the bag."""
    from ..bag.io import BagReader
    out = []
    for topic in BagReader(path).topic_types():
        parts = topic.split("/")
        if topic.startswith(BODIES_PREFIX + "/") and len(parts) == 5 and parts[4] == "joint_states":
            out.append(parts[3])
    return sorted(out)


def load_person_outputs(path, person_id: str) -> PersonOutputs:
    """Decode the person's standard topics from the bag at ``path``."""
    from ..ros_io.pointcloud import pointcloud2_to_array
    names = {person_topic(BODIES_PREFIX, person_id, k): k for k in ("joint_states", "contacts", "com", "base_of_support", "root_residual")}
    rows: dict[int, dict] = {}
    counts = {k: 0 for k in names.values()}
    joint_names: list = []
    for topic, _, msg in read_bag(path, list(names)):
        kind = names[topic]
        st = msg.header.stamp
        r = rows.setdefault(stamp_to_ns(st), {})
        counts[kind] += 1
        if kind == "joint_states":
            if not joint_names:
                joint_names = list(msg.name)
            idx = {n: i for i, n in enumerate(msg.name)}
            if set(idx) != set(joint_names):
                continue
            order = [idx[n] for n in joint_names]
            r["q"] = np.asarray(msg.position, float)[order]
            r["tau"] = (np.asarray(msg.effort, float)[order] if len(msg.effort) == len(order)
                        else np.full(len(order), np.nan))
        elif kind == "contacts":
            a = pointcloud2_to_array(msg, required=("fx", "fy", "fz", "active", "point"))
            a = a[np.argsort(a["point"])]
            if len(a) == 4:
                r["f"] = np.stack([a["fx"], a["fy"], a["fz"]], 1).astype(float)
                r["active"] = a["active"].astype(bool)
        elif kind == "com":
            r["com"] = np.array([msg.point.x, msg.point.y, msg.point.z], float)
        elif kind == "base_of_support":
            xy = np.array([[p.x, p.y] for p in msg.polygon.points], float).reshape(-1, 2)
            xy = xy[np.all(np.isfinite(xy), 1)]
            if len(xy):
                r["bos"] = (xy.min(0), xy.max(0))
        else:
            w = msg.wrench
            r["res"] = np.array([w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z])
    stamps = np.array(sorted(rows), dtype=np.int64)
    J = len(joint_names)

    def col(key, shape, pick=lambda v: v):
        out = np.full((len(stamps),) + shape, np.nan)
        for i, s in enumerate(stamps):
            if key in rows[s]:
                out[i] = pick(rows[s][key])
        return out

    return PersonOutputs(
        person_id, stamps, joint_names, col("q", (J,)), col("tau", (J,)), col("f", (4, 3)),
        np.nan_to_num(col("active", (4,))).astype(bool), col("com", (3,)),
        col("bos", (2,), lambda v: v[0]), col("bos", (2,), lambda v: v[1]), col("res", (6,)), counts)


def report_series(po: PersonOutputs, weight_N: float = float("nan")) -> ReportSeries:
    """:class:`ReportSeries` of the decoded outputs."""
    idx, names = torque_columns(po.joint_names, po.person_id)
    f = po.contact_force_world_N
    grf = np.stack([f[:, 0, 2] + f[:, 1, 2], f[:, 2, 2] + f[:, 3, 2]], 1) if len(f) else np.zeros((0, 2))
    t = (po.stamps_ns - po.stamps_ns[0]) * 1e-9 if len(po.stamps_ns) else np.zeros(0)
    return ReportSeries(po.person_id, t, grf, po.contact_active, po.tau_Nm[:, idx], names,
                        po.com_world_m, po.bos_min_m, po.bos_max_m, weight_N)


def _landmarks_from_joints(body, joint_names: list, q_joints: np.ndarray) -> np.ndarray:
    """(T, 33, 3) landmarks [m] by FK with the root at the origin (for Procrustes metrics)."""
    import pinocchio as pin
    model, _ = body.pinocchio
    data = model.createData()
    idx_q = [model.idx_qs[model.getJointId(n)] for n in joint_names]
    fids = [model.getFrameId(n) for n in body.landmark_frame_names]
    out = np.full((len(q_joints), len(fids), 3), np.nan)
    for t, qj in enumerate(q_joints):
        if not np.all(np.isfinite(qj)):
            continue
        q = pin.neutral(model)
        q[idx_q] = qj
        pin.framesForwardKinematics(model, data, q)
        out[t] = [data.oMf[f].translation for f in fids]
    return out


def accuracy_against_ground_truth(po: PersonOutputs, gt: Mapping) -> dict:
    """Accuracy of the outputs at the ground-truth stamps (``None`` where not computable).

    ``matched_frames`` (output stamps found in ``gt['stamps_ns']``); ``pa_mpjpe_mm``
    (Procrustes-aligned landmark error of the joint angles by forward kinematics: the
    root is aligned away, so this measures the joint angles; the root pose is scored by
    the benchmarks); ``joint_angle_mae_deg``; ``grf_rmse_vertical_pct_bw``
    and ``grf_rmse_total_pct_bw`` per foot over GT stance (only if ``gt['consistent']``);
    ``root_residual_pct_bw`` (mean of the published residual force: it includes the
    horizontal force of the target's jitter that the published GRF leave out,
    ``PhysicsParams.output_horizontal_force_cutoff_hz``); ``joint_torque_rmse_Nm`` (published
    joint torques against ``gt['tau']`` (T, 41), pinocchio velocity order, where given);
    ``contact_f1`` (physics-active contacts vs ``contact_labels``).
    """
    from ..core import metrics
    from ..core.body_model import build_body
    gst = np.asarray(gt["stamps_ns"], dtype=np.int64)
    pos = {int(s): i for i, s in enumerate(gst)}
    rows = [(i, pos[int(s)]) for i, s in enumerate(po.stamps_ns) if int(s) in pos]
    out: dict = {"matched_frames": len(rows), "gt_frames": int(len(gst))}
    if not rows:
        return out
    pi, gi = (np.array(x) for x in zip(*rows))
    mass = float(gt["mass_kg"])
    body = build_body(float(gt["height_m"]), mass, str(gt["person_id"]))
    model, _ = body.pinocchio
    q_gt = np.asarray(gt["q"], float)[gi]
    idx_q = [model.idx_qs[model.getJointId(n)] for n in po.joint_names] if po.joint_names else []
    qp = po.q_joints[pi]
    ok = np.all(np.isfinite(qp), 1) if idx_q else np.zeros(len(pi), bool)

    def num(v):
        v = float(v)
        return v if math.isfinite(v) else None

    if ok.any():
        out["joint_angle_mae_deg"] = num(np.degrees(np.mean(np.abs(qp[ok] - q_gt[ok][:, idx_q]))))
        pred_l = _landmarks_from_joints(body, po.joint_names, qp[ok])
        try:
            out["pa_mpjpe_mm"] = num(metrics.pa_mpjpe(pred_l, np.asarray(gt["landmarks_world"], float)[gi][ok]))
        except InputValueError:
            out["pa_mpjpe_mm"] = None
    f = po.contact_force_world_N[pi]
    fok = np.all(np.isfinite(f.reshape(len(f), -1)), 1)
    if bool(gt.get("consistent", False)) and fok.any():
        pred_feet = np.stack([f[:, 0] + f[:, 1], f[:, 2] + f[:, 3]], 1)[fok]
        e = metrics.grf_rmse(pred_feet, np.asarray(gt["foot_force_world"], float)[gi][fok], mass)
        out["grf_rmse_vertical_pct_bw"] = num(e.vertical_pct_bw)
        out["grf_rmse_total_pct_bw"] = num(e.total_pct_bw)
    else:
        out["grf_rmse_vertical_pct_bw"] = out["grf_rmse_total_pct_bw"] = None
    tau_gt = np.asarray(gt["tau"], float) if "tau" in gt else None
    tau = po.tau_Nm[pi]
    tok = np.all(np.isfinite(tau), 1) if po.joint_names else np.zeros(len(pi), bool)
    if tau_gt is not None and tau_gt.ndim == 2 and tau_gt.shape[1] == model.nv and tok.any():
        idx_v = [model.idx_vs[model.getJointId(n)] for n in po.joint_names]
        d = tau[tok] - tau_gt[gi][tok][:, idx_v]
        out["joint_torque_rmse_Nm"] = num(np.sqrt(np.mean(d * d)))
    else:
        out["joint_torque_rmse_Nm"] = None
    res = po.root_residual[pi]
    rok = np.all(np.isfinite(res), 1)
    out["root_residual_pct_bw"] = num(metrics.root_residual_force_pct(res[rok], mass)) if rok.any() else None
    if "contact_labels" in gt:
        try:
            out["contact_f1"] = num(metrics.contact_scores(po.contact_active[pi],
                                                           np.asarray(gt["contact_labels"], bool)[gi]).f1)
        except InputValueError:
            out["contact_f1"] = None
    return out
