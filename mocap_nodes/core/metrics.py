"""Evaluation metrics of the benchmark (issue 3; DESIGN.md section 6). Pure numpy.

Conventions shared by every function here:

* Positions are given in metres [m], in one common frame (world: z up, floor at
  z = ``floor_z``); errors are returned in millimetres [mm] (or %, px as stated).
* Shapes are checked; a mismatch raises :class:`InputShapeError` ("expected X, got Y").
* NaN policy: a non-finite value in an entry that *counts* raises :class:`InputValueError`
  naming the input (mask such entries out with ``mask`` where a mask is offered). A metric
  with nothing to average (no frames, everything masked, no contact frames, ...) is
  undefined and returns ``float('nan')``, never 0. :func:`summarize` turns NaN into ``None``
  for JSON.
* ``mask`` arguments are boolean-like, shape (J,) (same joints in every frame) or (T, J);
  True = the entry counts.

Definitions follow the dissertation (``reference/dissertation.txt``), Sec. 3.5.3.1 (PhysCap,
Shimada et al. 2020) unless stated; see each docstring.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .camera import project_points
from .errors import InputShapeError, InputValueError, ParameterError, check_finite_positive

__all__ = [
    "GRAVITY",
    "root_relative",
    "mpjpe",
    "mpjpe_per_frame",
    "pa_mpjpe",
    "pa_mpjpe_per_frame",
    "procrustes_align",
    "pck",
    "root_position_error",
    "e_smooth",
    "e_smooth_per_frame",
    "mean_penetration_error",
    "percentage_non_penetration",
    "foot_sliding",
    "e_2d",
    "e_2d_per_frame",
    "GRFError",
    "grf_rmse",
    "root_residual_force_pct",
    "ContactScores",
    "contact_scores",
    "non_penetration_ratio",
    "summarize",
]

GRAVITY = 9.81
"""Standard gravity used for body weight m g [m/s^2]."""

_M_TO_MM = 1000.0


# ----------------------------------------------------------------------------- helpers
def _arr(name: str, x, shape: tuple) -> np.ndarray:
    """float array with shape check; ``None`` in ``shape`` matches any size."""
    a = np.asarray(x, dtype=float)
    ok = a.ndim == len(shape) and all(e is None or e == s for e, s in zip(shape, a.shape))
    if not ok:
        exp = "(" + ", ".join("N" if e is None else str(e) for e in shape) + ")"
        raise InputShapeError(f"{name}: expected shape {exp}, got {a.shape}")
    return a


def _same(name_a: str, a: np.ndarray, name_b: str, b: np.ndarray) -> None:
    if a.shape != b.shape:
        raise InputShapeError(f"{name_b}: expected shape {a.shape} (as {name_a}), got {b.shape}")


def _bool(name: str, x, shape: tuple) -> np.ndarray:
    a = np.asarray(x)
    if a.shape != shape:
        raise InputShapeError(f"{name}: expected shape {shape}, got {a.shape}")
    if a.dtype != bool:
        if not np.all(np.isin(a, (0, 1))):
            raise InputValueError(f"{name} must be boolean (0/1)")
        a = a.astype(bool)
    return a


def _mask(mask, T: int, J: int, name: str = "mask") -> np.ndarray:
    if mask is None:
        return np.ones((T, J), dtype=bool)
    m = np.asarray(mask)
    if m.shape == (J,):
        m = np.broadcast_to(m, (T, J))
    return _bool(name, m, (T, J))


def _require_finite(name: str, a: np.ndarray, valid: np.ndarray) -> None:
    """Raise unless every entry of ``a`` selected by ``valid`` (a's leading axes) is finite."""
    bad = ~np.isfinite(a)
    if bad.ndim > valid.ndim:
        bad = np.any(bad, axis=tuple(range(valid.ndim, bad.ndim)))
    if np.any(bad & valid):
        raise InputValueError(
            f"{name} has {int(np.sum(bad & valid))} non-finite entr(y/ies) that count; "
            "mask them out")


def _mean(values: np.ndarray) -> float:
    return float(np.mean(values)) if values.size else math.nan


def _row_means(err: np.ndarray, valid: np.ndarray) -> np.ndarray:
    cnt = valid.sum(axis=1)
    s = np.where(valid, err, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, s / np.maximum(cnt, 1), np.nan)


def _points_pair(pred, gt, mask):
    p = _arr("pred", pred, (None, None, 3))
    g = _arr("gt", gt, (None, None, 3))
    _same("pred", p, "gt", g)
    T, J = p.shape[:2]
    m = _mask(mask, T, J)
    _require_finite("pred", p, m)
    _require_finite("gt", g, m)
    return p, g, m


def root_relative(points, root) -> np.ndarray:
    """Root-relative positions: ``points`` (T, J, 3) minus the root per frame.

    ``root`` is a joint index, or a sequence of indices whose mean is the root (e.g.
    BlazePose hips ``(23, 24)`` -> hip midpoint). Use before :func:`mpjpe` for the standard
    root-relative MPJPE (dissertation Table 3.2).
    """
    p = _arr("points", points, (None, None, 3))
    idx = np.atleast_1d(np.asarray(root, dtype=int))
    if idx.size == 0 or np.any(idx < 0) or np.any(idx >= p.shape[1]):
        raise ParameterError(f"root index {root!r} out of range for {p.shape[1]} joints")
    return p - p[:, idx].mean(axis=1, keepdims=True)


# ----------------------------------------------------------------------------- 3D pose
def _mpjpe_err(pred, gt, mask):
    p, g, m = _points_pair(pred, gt, mask)
    err = np.linalg.norm(np.where(m[..., None], p - g, 0.0), axis=-1) * _M_TO_MM
    return err, m


def mpjpe(pred, gt, mask=None) -> float:
    """Mean per-joint position error [mm]: mean over valid (t, j) of ||pred - gt||.

    ``pred``, ``gt``: (T, J, 3) [m] in the same frame (make them root-relative with
    :func:`root_relative` for the root-relative MPJPE). ``mask``: (J,) or (T, J).
    """
    err, m = _mpjpe_err(pred, gt, mask)
    return _mean(err[m])


def mpjpe_per_frame(pred, gt, mask=None) -> np.ndarray:
    """Per-frame MPJPE (T,) [mm]; NaN for frames without valid joints."""
    err, m = _mpjpe_err(pred, gt, mask)
    return _row_means(err, m)


def procrustes_align(X, Y) -> np.ndarray:
    """Similarity-align points ``X`` (N, 3) onto ``Y`` (N, 3): returns s R X + t.

    Least-squares rotation R (proper, det +1), isotropic scale s and translation t
    (Umeyama 1991, "Least-squares estimation of transformation parameters between two point
    patterns", IEEE TPAMI 13(4)). Needs >= 3 points with non-zero spread in ``X``.
    """
    X = _arr("X", X, (None, 3))
    Y = _arr("Y", Y, (None, 3))
    _same("X", X, "Y", Y)
    n = X.shape[0]
    if n < 3:
        raise InputValueError(f"Procrustes alignment needs >= 3 points, got {n}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise InputValueError("Procrustes alignment inputs must be finite")
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    Xc, Yc = X - mx, Y - my
    var_x = float(np.sum(Xc ** 2)) / n
    if var_x <= 1e-18:
        raise InputValueError("Procrustes alignment: source points have no spread")
    S = Yc.T @ Xc / n
    U, D, Vt = np.linalg.svd(S)
    d = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        d[2] = -1.0
    R = (U * d) @ Vt
    s = float(np.sum(D * d)) / var_x
    t = my - s * R @ mx
    return s * X @ R.T + t


def _pa_err(pred, gt, mask):
    p, g, m = _points_pair(pred, gt, mask)
    err = np.zeros(m.shape)
    for t in range(p.shape[0]):
        sel = m[t]
        if not sel.any():
            continue
        if sel.sum() < 3:
            raise InputValueError(f"frame {t}: Procrustes alignment needs >= 3 valid joints, "
                                  f"got {int(sel.sum())}")
        aligned = procrustes_align(p[t, sel], g[t, sel])
        err[t, sel] = np.linalg.norm(aligned - g[t, sel], axis=-1) * _M_TO_MM
    return err, m


def pa_mpjpe(pred, gt, mask=None) -> float:
    """MPJPE after per-frame Procrustes (similarity: R, t, s) alignment of pred to gt [mm].

    Each frame's valid joints are aligned separately (:func:`procrustes_align`), then the
    MPJPE is taken over all valid (t, j). A frame with 1-2 valid joints raises
    :class:`InputValueError`; frames with none are skipped.
    """
    err, m = _pa_err(pred, gt, mask)
    return _mean(err[m])


def pa_mpjpe_per_frame(pred, gt, mask=None) -> np.ndarray:
    """Per-frame Procrustes-aligned MPJPE (T,) [mm]; NaN for frames without valid joints."""
    err, m = _pa_err(pred, gt, mask)
    return _row_means(err, m)


def pck(pred, gt, threshold_mm: float = 150.0, mask=None) -> float:
    """Percentage of correct keypoints [%]: share of valid joints with error <= threshold.

    Default threshold 150 mm (PCK@150mm, Mehta et al. 2017, MPI-INF-3DHP). ``pred``,
    ``gt`` (T, J, 3) [m].
    """
    thr = check_finite_positive("threshold_mm", threshold_mm)
    err, m = _mpjpe_err(pred, gt, mask)
    e = err[m]
    return 100.0 * float(np.mean(e <= thr)) if e.size else math.nan


def root_position_error(pred_root, gt_root, mask=None) -> float:
    """Global root position error [mm]: mean over frames of ||root_pred - root_gt||.

    ``pred_root``, ``gt_root``: (T, 3) root (pelvis) trajectories [m] in the world frame;
    ``mask``: optional (T,) frames that count.
    """
    p = _arr("pred_root", pred_root, (None, 3))
    g = _arr("gt_root", gt_root, (None, 3))
    _same("pred_root", p, "gt_root", g)
    m = np.ones(p.shape[0], bool) if mask is None else _bool("mask", mask, (p.shape[0],))
    _require_finite("pred_root", p, m)
    _require_finite("gt_root", g, m)
    return _mean(np.linalg.norm(p[m] - g[m], axis=-1) * _M_TO_MM)


def _smooth_err(pred, gt, mask):
    p, g, m = _points_pair(pred, gt, mask)
    jit_x = np.linalg.norm(np.diff(np.where(m[..., None], p, 0.0), axis=0), axis=-1)
    jit_gt = np.linalg.norm(np.diff(np.where(m[..., None], g, 0.0), axis=0), axis=-1)
    valid = m[1:] & m[:-1]
    return np.abs(jit_gt - jit_x) * _M_TO_MM, valid


def e_smooth(pred, gt, mask=None) -> float:
    """Motion jitter error e_smooth [mm] (dissertation eq. 3.10; eq. 4.26).

    ``Jit_X = ||p_X^{s,t} - p_X^{s,t-1}||``, ``Jit_GT`` likewise, and
    ``e_smooth = 1/(T m) sum_t sum_s |Jit_GT - Jit_X|``: the mean absolute difference of the
    per-joint frame-to-frame displacement magnitudes (speeds in mm/frame) of prediction and
    ground truth. The sum runs over the T-1 frame pairs that exist; the mean is taken over
    them (the paper's 1/T with t = 1 having no predecessor). A pair counts when the joint is
    valid in both frames. ``pred``, ``gt``: (T, J, 3) [m]. Fewer than 2 frames -> NaN.
    """
    err, valid = _smooth_err(pred, gt, mask)
    return _mean(err[valid])


def e_smooth_per_frame(pred, gt, mask=None) -> np.ndarray:
    """Per frame-pair e_smooth (T-1,) [mm] (for sigma_smooth); NaN for pairs with no joint."""
    err, valid = _smooth_err(pred, gt, mask)
    return _row_means(err, valid)


# ----------------------------------------------------------------------------- floor / feet
def _feet(foot_pos, contacts=None, name="gt_contact"):
    f = _arr("foot_pos", foot_pos, (None, None, 3))
    T, P = f.shape[:2]
    c = None if contacts is None else _bool(name, contacts, (T, P))
    return f, c


def mean_penetration_error(foot_pos, gt_contact, floor_z: float = 0.0) -> float:
    """Mean Penetration Error MPE [mm] (dissertation Sec. 3.5.3.1).

    "The mean distance between the floor and 3D foot position, computed only when the foot
    is in contact with the floor", judged by the ground-truth contact labels. Implemented
    as written: the mean of |z - floor_z| over the (t, p) with ``gt_contact[t, p]``.
    ``foot_pos``: predicted foot points (T, P, 3) [m] (e.g. heels and toes), world z up;
    ``gt_contact``: (T, P) bool. No contact entries -> NaN.
    """
    f, c = _feet(foot_pos, gt_contact)
    _require_finite("foot_pos", f, c)
    return _mean(np.abs(f[..., 2][c] - float(floor_z)) * _M_TO_MM)


def percentage_non_penetration(foot_pos, floor_z: float = 0.0, tolerance_m: float = 0.0) -> float:
    """Percentage of Non-Penetration PNP [%] (dissertation Sec. 3.5.3.1).

    "The ratio of frames where the feet are not below the floor plane over the entire
    sequence": the share of frames in which every foot point has z >= floor_z - tolerance_m.
    ``foot_pos``: (T, P, 3) [m]. No frames -> NaN.
    """
    f, _ = _feet(foot_pos)
    tol = float(tolerance_m)
    if not math.isfinite(tol) or tol < 0:
        raise ParameterError(f"tolerance_m must be finite and >= 0, got {tolerance_m}")
    _require_finite("foot_pos", f, np.ones(f.shape[:2], bool))
    if f.shape[0] == 0:
        return math.nan
    ok = np.all(f[..., 2] >= float(floor_z) - tol, axis=1)
    return 100.0 * float(np.mean(ok))


def foot_sliding(foot_pos, gt_contact) -> float:
    """Foot sliding [mm/frame]: mean horizontal speed of foot points in ground-truth contact.

    For every point p and frame pair (t-1, t) with the point in GT contact in both frames,
    the horizontal (x, y; z is up) displacement ||xy[t] - xy[t-1]|| is averaged.
    ``foot_pos``: predicted (T, P, 3) [m]; ``gt_contact``: (T, P) bool. No such pair -> NaN.
    Divide by the frame period for mm/s.
    """
    f, c = _feet(foot_pos, gt_contact)
    pair = c[1:] & c[:-1]
    _require_finite("foot_pos", f, c)
    d = np.linalg.norm(np.diff(np.where(c[..., None], f[..., :2], 0.0), axis=0), axis=-1)
    return _mean(d[pair] * _M_TO_MM)


# ----------------------------------------------------------------------------- 2D
def _e2d_err(pred_world, gt_uv, K, T_cam_world, mask):
    p = _arr("pred_world", pred_world, (None, None, 3))
    g = _arr("gt_uv", gt_uv, (None, None, 2))
    if g.shape[:2] != p.shape[:2]:
        raise InputShapeError(f"gt_uv: expected shape {p.shape[:2] + (2,)}, got {g.shape}")
    m = _mask(mask, *p.shape[:2])
    _require_finite("pred_world", p, m)
    _require_finite("gt_uv", g, m)
    uv = project_points(np.where(m[..., None], p, 0.0), K, T_cam_world, allow_behind=True)
    behind = m & ~np.all(np.isfinite(uv), axis=-1)
    if np.any(behind):
        raise InputValueError(f"{int(behind.sum())} predicted joint(s) project from behind "
                              "the camera; e_2D is undefined for them (mask them out)")
    err = np.linalg.norm(np.where(m[..., None], uv - g, 0.0), axis=-1)
    return err, m


def e_2d(pred_world, gt_uv, K, T_cam_world, mask=None) -> float:
    """Mean 2D reprojection error e_2D [px] (dissertation Sec. 3.5.3.1).

    Projects the predicted 3D joints ``pred_world`` (T, J, 3) [m] through the camera
    (``K`` (3, 3), ``T_cam_world`` (4, 4)) and averages the pixel distance to ``gt_uv``
    (T, J, 2) [px] over valid (t, j). With the input camera this is e_2D^input, with an
    unseen camera (> ~pi/15 away from the input view) e_2D^side. A valid joint behind the
    camera raises :class:`InputValueError`.
    """
    err, m = _e2d_err(pred_world, gt_uv, K, T_cam_world, mask)
    return _mean(err[m])


def e_2d_per_frame(pred_world, gt_uv, K, T_cam_world, mask=None) -> np.ndarray:
    """Per-frame e_2D (T,) [px] ("average per frame distance"; gives sigma_2D)."""
    err, m = _e2d_err(pred_world, gt_uv, K, T_cam_world, mask)
    return _row_means(err, m)


# ----------------------------------------------------------------------------- forces
class GRFError(NamedTuple):
    """GRF RMSE in % of body weight over stance entries."""
    vertical_pct_bw: float  #: RMSE of the vertical (z) force component [% m g]
    total_pct_bw: float     #: RMSE of the force vector (sqrt of mean squared norm) [% m g]
    n_samples: int          #: number of stance (frame[, foot]) entries used


def grf_rmse(pred_force, gt_force, body_mass_kg: float, stance=None,
             stance_threshold_bw: float = 0.05, gravity: float = GRAVITY) -> GRFError:
    """Ground-reaction-force RMSE in % body weight, over stance frames.

    ``pred_force``, ``gt_force``: (T, 3) summed over feet, or (T, F, 3) per foot [N], world
    z up. ``stance``: bool (T,) or (T, F) entries that count; default: entries whose GT
    vertical force exceeds ``stance_threshold_bw`` x body weight (per foot for (T, F, 3)).
    vertical = sqrt(mean (Fz_pred - Fz_gt)^2) / (m g) * 100;
    total = sqrt(mean ||F_pred - F_gt||^2) / (m g) * 100. No stance entries -> NaN, 0.
    """
    p = np.asarray(pred_force, dtype=float)
    if p.ndim not in (2, 3) or p.shape[-1] != 3:
        raise InputShapeError(f"pred_force: expected shape (T, 3) or (T, F, 3), got {p.shape}")
    g = np.asarray(gt_force, dtype=float)
    _same("pred_force", p, "gt_force", g)
    mass = check_finite_positive("body_mass_kg", body_mass_kg)
    bw = mass * check_finite_positive("gravity", gravity)
    lead = p.shape[:-1]
    if stance is None:
        thr = float(stance_threshold_bw)
        if not math.isfinite(thr) or thr < 0:
            raise ParameterError(f"stance_threshold_bw must be finite and >= 0, got {thr}")
        if not np.all(np.isfinite(g[..., 2])):
            raise InputValueError("gt_force has non-finite vertical entries; pass stance")
        s = g[..., 2] > thr * bw
    else:
        s = _bool("stance", stance, lead)
    _require_finite("pred_force", p, s)
    _require_finite("gt_force", g, s)
    d = (p - g)[s]
    n = int(d.shape[0])
    if n == 0:
        return GRFError(math.nan, math.nan, 0)
    vert = math.sqrt(float(np.mean(d[:, 2] ** 2))) / bw * 100.0
    tot = math.sqrt(float(np.mean(np.sum(d ** 2, axis=1)))) / bw * 100.0
    return GRFError(vert, tot, n)


def root_residual_force_pct(root_residual, body_mass_kg: float, force_slice=slice(0, 3),
                            gravity: float = GRAVITY) -> float:
    """Root residual force [% body weight]: mean_t ||f_t|| / (m g) * 100.

    ``root_residual``: (T, 6) the 6 root ("virtual") entries of tau [N, N m]; ``f_t`` is
    its force part, ``force_slice`` (default entries 0:3, pinocchio's free-flyer order
    linear then angular; ``slice(3, 6)`` gives the moment, in % BW x 1 m). No frames -> NaN.
    """
    r = _arr("root_residual", root_residual, (None, 6))
    mass = check_finite_positive("body_mass_kg", body_mass_kg)
    bw = mass * check_finite_positive("gravity", gravity)
    f = r[:, force_slice]
    if f.shape[1] != 3:
        raise ParameterError(f"force_slice must select 3 entries, selects {f.shape[1]}")
    _require_finite("root_residual", f, np.ones(r.shape[0], bool))
    return _mean(np.linalg.norm(f, axis=1) / bw * 100.0)


# ----------------------------------------------------------------------------- contacts
class ContactScores(NamedTuple):
    """Contact classification scores, macro-averaged over contact points."""
    precision: float
    recall: float
    f1: float
    per_point_precision: np.ndarray  #: (P,), NaN where the point is excluded
    per_point_recall: np.ndarray
    per_point_f1: np.ndarray


def contact_scores(pred, gt) -> ContactScores:
    """Precision, recall and F1 of binary contact labels, per point then averaged.

    ``pred``, ``gt``: (T, P) bool (frame x contact point). Per point p:
    precision = TP/(TP+FP), recall = TP/(TP+FN), F1 = 2TP/(2TP+FP+FN). A point with no
    positive in GT nor prediction has nothing to score and is excluded (NaN entries) from
    the averages; otherwise an empty denominator gives 0 (e.g. GT contacts never predicted:
    precision 0). All points excluded (or P = 0) -> NaN averages.
    """
    pa = np.asarray(pred)
    if pa.ndim != 2:
        raise InputShapeError(f"pred: expected shape (T, P), got {pa.shape}")
    p = _bool("pred", pa, pa.shape)
    g = _bool("gt", gt, pa.shape)
    tp = np.sum(p & g, axis=0).astype(float)
    fp = np.sum(p & ~g, axis=0).astype(float)
    fn = np.sum(~p & g, axis=0).astype(float)
    scored = (tp + fp + fn) > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        prec = np.where(tp + fp > 0, tp / np.maximum(tp + fp, 1), 0.0)
        rec = np.where(tp + fn > 0, tp / np.maximum(tp + fn, 1), 0.0)
        f1 = np.where(scored, 2 * tp / np.maximum(2 * tp + fp + fn, 1), 0.0)
    prec, rec, f1 = (np.where(scored, a, np.nan) for a in (prec, rec, f1))

    def avg(a):
        return float(np.mean(a[scored])) if scored.any() else math.nan

    return ContactScores(avg(prec), avg(rec), avg(f1), prec, rec, f1)


def non_penetration_ratio(signed_dist, tolerance_m: float = 0.0) -> float:
    """Scene non-penetration ratio [%] (HULC, dissertation Sec. 5.4 "Non penet.").

    "The average ratio of non-penetrating body vertices into the environment over all
    frames". ``signed_dist``: (T, N) (or (N,) for one frame) signed distances [m] of body
    points to the scene, <= 0 inside; a point penetrates when its distance is
    <= -tolerance_m. Per-frame ratio of non-penetrating points, averaged over frames.
    No frames or no points -> NaN.
    """
    d = np.asarray(signed_dist, dtype=float)
    if d.ndim == 1:
        d = d[None, :]
    if d.ndim != 2:
        raise InputShapeError(f"signed_dist: expected shape (T, N) or (N,), got {d.shape}")
    tol = float(tolerance_m)
    if not math.isfinite(tol) or tol < 0:
        raise ParameterError(f"tolerance_m must be finite and >= 0, got {tolerance_m}")
    if not np.all(np.isfinite(d)):
        raise InputValueError("signed_dist must be finite")
    if d.size == 0:
        return math.nan
    return 100.0 * float(np.mean(np.mean(d > -tol, axis=1)))


# ----------------------------------------------------------------------------- reporting
def summarize(values) -> dict:
    """JSON-ready statistics of a 1-D series (e.g. a ``*_per_frame`` result).

    Returns ``{"mean", "std", "median", "min", "max", "count"}``; NaN entries (undefined
    frames) are ignored and counted out (inf raises); with no value left the statistics are
    ``None``.
    ``std`` is the population standard deviation (the papers' sigma).
    """
    v = np.asarray(values, dtype=float).ravel()
    if np.any(np.isinf(v)):
        raise InputValueError("summarize: values contain inf")
    v = v[~np.isnan(v)]
    if v.size == 0:
        return {"mean": None, "std": None, "median": None, "min": None, "max": None, "count": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "median": float(np.median(v)),
            "min": float(v.min()), "max": float(v.max()), "count": int(v.size)}
