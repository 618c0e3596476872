"""The rich per-frame records of ``msg/`` (``PersonFrame``, ``MocapFrame``) as rosbags
typestore objects, ready for :meth:`mocap_nodes.bag.io.BagWriter.write`.

rosidl cannot build these types here, so they exist only as rosbags classes; the bag
embeds their definitions (Foxglove and ``rosbags`` decode them without a build).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core.errors import ParameterError
from ..core.types import ns_to_sec_nanosec

MSG_DIR = Path(__file__).resolve().parents[2] / "msg"
PERSON_FRAME = "mocap_nodes/msg/PersonFrame"
MOCAP_FRAME = "mocap_nodes/msg/MocapFrame"
GRAVITY_MPS2 = 9.81


def msg_files() -> list[Path]:
    """The package's ``msg/*.msg`` files (source tree or installed share)."""
    files = sorted(MSG_DIR.glob("*.msg"))
    if not files:
        try:
            from ament_index_python.packages import get_package_share_directory
            files = sorted((Path(get_package_share_directory("mocap_nodes")) / "msg").glob("*.msg"))
        except Exception:  # noqa: BLE001 - no ament index in a venv
            files = []
    if not files:
        raise ParameterError(f"no message definitions found in {MSG_DIR}")
    return files


def _f64(a, n=None) -> np.ndarray:
    out = np.asarray(a, dtype=np.float64).reshape(-1)
    if n is not None and out.size != n:
        raise ParameterError(f"record field: expected {n} values, got {out.size}")
    return out


def _header(ts, stamp_ns: int, frame_id: str):
    T = ts.types
    sec, nanosec = ns_to_sec_nanosec(stamp_ns)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                    frame_id=frame_id)


def person_frame(ts, state, joint_names: list, total_mass_kg: float, world_frame: str = "world"):
    """A ``PersonFrame`` from a :class:`mocap_nodes.core.pipeline.PersonState`."""
    fit, ph, c = state.fit, state.physics, state.contacts
    res_w = np.asarray(ph.root_residual_force_world_N, float)
    bw = total_mass_kg * GRAVITY_MPS2
    res_pct = float(np.linalg.norm(res_w) / bw * 100.0) if np.all(np.isfinite(res_w)) else math.nan
    poly = np.asarray(ph.support_polygon_world_m, float).reshape(-1, 2) if ph.support_polygon_world_m is not None \
        else np.zeros((0, 2))
    return ts.types[PERSON_FRAME](
        header=_header(ts, state.stamp_ns, world_frame), person_id=state.person_id,
        joint_names=list(joint_names),
        fit_valid=bool(fit.valid), q_kin=_f64(fit.q), qd_kin=_f64(fit.qd),
        fit_reprojection_px=float(fit.mean_reproj_px), fit_ik_m=float(fit.mean_ik_m),
        fit_input_scale=float(fit.input_scale), t_world_cam=_f64(state.T_world_cam, 16),
        contact_source=state.contacts_source, contact_probability=_f64(c.prob, 4),
        contact_flag=np.asarray(c.contact, dtype=np.bool_).reshape(4), stationary=bool(c.stationary),
        sole_observed=(np.ones(4, np.bool_) if state.sole_observed is None
                       else np.asarray(state.sole_observed, dtype=np.bool_).reshape(4)),
        q_phys=_f64(ph.q), qd_phys=_f64(ph.v), tau_joint=_f64(ph.tau_joint_Nm),
        root_residual_wrench=_f64(ph.root_residual_wrench, 6), root_residual_force_world=_f64(res_w, 3),
        root_residual_bw_pct=res_pct, contact_force_world=_f64(ph.contact_force_world_N, 12),
        foot_force_world=_f64(ph.foot_force_world_N, 6),
        contact_active=np.asarray(ph.contact_active, dtype=np.bool_).reshape(4),
        com_world=_f64(ph.com_world_m, 3), cop_world=_f64(ph.cop_world_m, 3),
        support_polygon_xy=_f64(poly), balanced=bool(ph.balanced), pose_corrected=bool(ph.pose_corrected),
        solver_status=str(ph.solver_status), fallback=str(ph.fallback or ""))


def mocap_frame(ts, stamp_ns: int, frame_id: str, frame_index: int, processing_ms: float, persons: list):
    """A ``MocapFrame`` holding ``persons`` (``PersonFrame`` objects)."""
    return ts.types[MOCAP_FRAME](header=_header(ts, stamp_ns, frame_id), frame_index=int(frame_index),
                                 processing_ms=float(processing_ms), persons=list(persons))
