"""Pinhole camera maths: projection, camera poses, naive root placement (issue 3).

Frames and conventions (see ``core/types.py``):

* ``world``: ground-aligned, z up, floor at z = 0 [m].
* ``cam``: camera optical frame, x right, y down, z forward (along the optical axis) [m].
* ``T_cam_world`` (4, 4): homogeneous transform mapping world points into the camera frame,
  ``X_cam = R_cam_world @ X_world + t_cam_world``.
* ``K`` (3, 3): pinhole intrinsics [px] (``CameraIntrinsics.K``); no lens distortion here:
  pixels are ideal pinhole pixels (the keypoint stage undistorts, ``core.distortion``).

Pure numpy; no ROS import.
"""
from __future__ import annotations


import numpy as np

from .errors import InputShapeError, InputValueError, ParameterError, SolverError, check_shape

__all__ = [
    "check_K",
    "check_transform",
    "invert_transform",
    "transform_points",
    "project_points",
    "project_cam_points",
    "look_at",
    "solve_root_translation",
]


def _close(a: np.ndarray, b, atol: float = 1e-8, rtol: float = 1e-5) -> bool:
    """``np.allclose(a, b, rtol, atol)`` for small finite arrays without its generic overhead
    (these checks run on every frame)."""
    return bool(np.all(np.abs(a - b) <= atol + rtol * np.abs(b)))


def _det3(R: np.ndarray) -> float:
    """Determinant of a 3x3 matrix (scalar arithmetic: np.linalg.det / np.cross cost tens of us)."""
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


_EYE3 = np.eye(3)
_K_ROW = np.array([0.0, 0.0, 1.0])
_T_ROW = np.array([0.0, 0.0, 0.0, 1.0])


def check_K(K) -> np.ndarray:
    """Return ``K`` as a float (3, 3) array, validating shape, finiteness and fx, fy > 0.

    Accepts a (3, 3) array or anything with a ``.K`` property (``CameraIntrinsics``).
    """
    K = np.asarray(getattr(K, "K", K), dtype=float)
    check_shape("K", K, (3, 3))
    if not np.all(np.isfinite(K)):
        raise InputValueError("K must be finite")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputValueError(f"K must have fx, fy > 0, got fx={K[0, 0]}, fy={K[1, 1]}")
    if not _close(K[2], _K_ROW):
        raise InputValueError(f"K's last row must be [0, 0, 1], got {K[2].tolist()}")
    return K


def check_transform(name: str, T) -> np.ndarray:
    """Return ``T`` as a float (4, 4) rigid transform, validating shape and rotation part."""
    T = np.asarray(T, dtype=float)
    check_shape(name, T, (4, 4))
    if not np.all(np.isfinite(T)):
        raise InputValueError(f"{name} must be finite")
    R = T[:3, :3]
    if not _close(R @ R.T, _EYE3, atol=1e-6) or _det3(R) < 0.0:
        raise InputValueError(f"{name}: rotation part is not a proper rotation matrix")
    if not _close(T[3], _T_ROW):
        raise InputValueError(f"{name}: last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    return T


def cross(a, b) -> np.ndarray:
    """a x b for vectors (..., 3) with broadcasting, by components (``np.cross`` costs ~35 us
    a call in its axis handling, more than the arithmetic of a few hundred points)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape == b.shape == (3,):
        (a0, a1, a2), (b0, b1, b2) = a.tolist(), b.tolist()
        return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def skew(r) -> np.ndarray:
    """Cross-product matrices [r]x (..., 3, 3) of vectors r (..., 3): [r]x v = r x v."""
    r = np.asarray(r, dtype=float)
    S = np.zeros(r.shape + (3,))
    S[..., 0, 1], S[..., 0, 2] = -r[..., 2], r[..., 1]
    S[..., 1, 0], S[..., 1, 2] = r[..., 2], -r[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -r[..., 1], r[..., 0]
    return S


def invert_transform(T) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (``T_a_b`` -> ``T_b_a``)."""
    T = check_transform("T", T)
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def _points(name: str, X, last: int) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim < 1 or X.shape[-1] != last:
        raise InputShapeError(f"{name}: expected shape (..., {last}), got {X.shape}")
    return X


def transform_points(T_b_a, X_a) -> np.ndarray:
    """Apply ``T_b_a`` (4, 4) to points ``X_a`` (..., 3) [m]; returns (..., 3) in frame b."""
    T = check_transform("T_b_a", T_b_a)
    X = _points("X_a", X_a, 3)
    return X @ T[:3, :3].T + T[:3, 3]


def project_cam_points(X_cam, K, allow_behind: bool = False) -> np.ndarray:
    """Project camera-frame points (..., 3) [m] to pixels (..., 2) [px] with ``K``.

    Points with depth z <= 0 have no valid projection: they raise :class:`InputValueError`
    unless ``allow_behind`` is True, in which case their pixels are NaN. NaN inputs give NaN
    outputs (they are not an error here; callers mask them).
    """
    K = check_K(K)
    X = _points("X_cam", X_cam, 3)
    z = X[..., 2]
    behind = z <= 0.0
    if np.any(behind) and not allow_behind:
        raise InputValueError(
            f"{int(np.sum(behind))} point(s) at or behind the camera (z <= 0); "
            "pass allow_behind=True to get NaN for them")
    with np.errstate(divide="ignore", invalid="ignore"):
        x = X[..., 0] / z
        y = X[..., 1] / z
    uv = np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=-1)
    if np.any(behind):
        uv[behind] = np.nan
    return uv


def project_points(X_world, K, T_cam_world, allow_behind: bool = False) -> np.ndarray:
    """Project world points (..., 3) [m] to pixels (..., 2) [px]: ``K [R|t] X``.

    ``T_cam_world`` (4, 4) maps world into the camera optical frame. See
    :func:`project_cam_points` for points behind the camera.
    """
    return project_cam_points(transform_points(T_cam_world, X_world), K, allow_behind)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Extrinsics ``T_cam_world`` (4, 4; world -> camera, the inverse of the camera pose
    ``T_world_cam``) of a camera at ``eye`` [m] looking at ``target`` [m].

    Optical convention: the camera z axis points from ``eye`` to ``target``, x to the image
    right, y to the image bottom, with ``up`` (world, default +z) appearing upwards in the
    image. Raises :class:`ParameterError` when eye == target or the viewing direction is
    parallel to ``up``.
    """
    eye = np.asarray(eye, dtype=float)
    target = np.asarray(target, dtype=float)
    up = np.asarray(up, dtype=float)
    for name, v in (("eye", eye), ("target", target), ("up", up)):
        check_shape(name, v, (3,))
        if not np.all(np.isfinite(v)):
            raise ParameterError(f"{name} must be finite, got {v.tolist()}")
    fwd = target - eye
    n = np.linalg.norm(fwd)
    if n < 1e-12:
        raise ParameterError("look_at: eye and target coincide")
    z = fwd / n
    x = np.cross(z, up)
    nx = np.linalg.norm(x)
    if nx < 1e-9 * max(np.linalg.norm(up), 1e-300):
        raise ParameterError("look_at: viewing direction is parallel to 'up'")
    x /= nx
    y = np.cross(z, x)
    R_world_cam = np.stack([x, y, z], axis=1)
    T = np.eye(4)
    T[:3, :3] = R_world_cam.T
    T[:3, 3] = -R_world_cam.T @ eye
    return T


def solve_root_translation(xyz_rel_cam, uv_px, confidence, K,
                           gauss_newton_iters: int = 2,
                           min_points: int = 2) -> np.ndarray:
    """Naive global root placement: translation t [m] (camera frame) of root-relative landmarks.

    Finds ``t`` minimising the confidence-weighted reprojection error
    ``sum_i c_i || pi(K, X_i + t) - u_i ||^2`` of the root-relative camera-axes landmarks
    ``X_i`` (N, 3) [m] against their pixels ``u_i`` (N, 2) [px], confidences ``c_i`` (N,)
    (weights; 0 = ignore). Method: the DLT-style linearisation
    ``(X + t)_x - x_n (X + t)_z = 0``, ``(X + t)_y - y_n (X + t)_z = 0`` with normalised
    image coordinates ``x_n, y_n = K^-1 u`` is solved by weighted linear least squares, then
    ``gauss_newton_iters`` Gauss-Newton steps on the pixel residuals refine it (the linear
    solution weighs points by depth; the steps remove that bias). This is the VNect-style
    root estimate the dissertation uses for baselines without global position (3.5.3.2).

    Points with non-finite inputs or ``c <= 0`` are invalid. Raises
    :class:`InputValueError` if fewer than ``min_points`` (>= 2) valid points remain,
    :class:`SolverError` if the system is rank deficient or the result is non-finite or puts
    the valid points behind the camera.
    """
    X = np.asarray(xyz_rel_cam, dtype=float)
    u = np.asarray(uv_px, dtype=float)
    c = np.asarray(confidence, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputShapeError(f"xyz_rel_cam: expected shape (N, 3), got {X.shape}")
    n = X.shape[0]
    check_shape("uv_px", u, (n, 2))
    check_shape("confidence", c, (n,))
    K = check_K(K)
    if int(min_points) < 2:
        raise ParameterError(f"min_points must be >= 2, got {min_points}")
    if int(gauss_newton_iters) < 0:
        raise ParameterError(f"gauss_newton_iters must be >= 0, got {gauss_newton_iters}")
    if np.any(np.isfinite(c) & (c < 0)):
        raise InputValueError("confidence must be >= 0")
    valid = (np.isfinite(c) & (c > 0) & np.all(np.isfinite(X), axis=1)
             & np.all(np.isfinite(u), axis=1))
    nv = int(valid.sum())
    if nv < int(min_points):
        raise InputValueError(
            f"root placement needs at least {int(min_points)} valid points "
            f"(finite, confidence > 0), got {nv}")
    X, u, w = X[valid], u[valid], c[valid]
    Kinv = np.linalg.inv(K)
    xn = np.c_[u, np.ones(nv)] @ Kinv.T  # normalised coordinates (x_n, y_n, 1)
    sw = np.sqrt(w)
    A = np.zeros((2 * nv, 3))
    b = np.zeros(2 * nv)
    A[0::2, 0] = 1.0
    A[0::2, 2] = -xn[:, 0]
    b[0::2] = xn[:, 0] * X[:, 2] - X[:, 0]
    A[1::2, 1] = 1.0
    A[1::2, 2] = -xn[:, 1]
    b[1::2] = xn[:, 1] * X[:, 2] - X[:, 1]
    Aw = A * np.repeat(sw, 2)[:, None]
    bw = b * np.repeat(sw, 2)
    t, _, rank, sv = np.linalg.lstsq(Aw, bw, rcond=None)
    if rank < 3 or sv[-1] < 1e-9 * sv[0]:
        raise SolverError("root placement is degenerate (rank-deficient linear system)")

    fx, fy, sk = K[0, 0], K[1, 1], K[0, 1]
    sw2 = np.repeat(sw, 2)

    def residual(tt):
        P = X + tt
        z = P[:, 2]
        if np.any(z <= 0):
            return None, None, None
        x, y = P[:, 0] / z, P[:, 1] / z
        r = np.empty(2 * nv)
        r[0::2] = fx * x + sk * y + K[0, 2] - u[:, 0]
        r[1::2] = fy * y + K[1, 2] - u[:, 1]
        return r * sw2, x, y

    rw, x, y = residual(t)
    for _ in range(int(gauss_newton_iters)):
        if rw is None:
            break  # linear solution behind the camera: reported below
        z = (X + t)[:, 2]
        J = np.zeros((2 * nv, 3))
        # d(x)/dt = (1/z, 0, -x/z); d(y)/dt = (0, 1/z, -y/z)
        J[0::2, 0] = fx / z
        J[0::2, 1] = sk / z
        J[0::2, 2] = -(fx * x + sk * y) / z
        J[1::2, 1] = fy / z
        J[1::2, 2] = -fy * y / z
        dt, *_ = np.linalg.lstsq(J * sw2[:, None], -rw, rcond=None)
        if not np.all(np.isfinite(dt)):
            break
        rw_new, x_new, y_new = residual(t + dt)
        if rw_new is None or rw_new @ rw_new > rw @ rw:
            break  # keep the better estimate
        t, rw, x, y = t + dt, rw_new, x_new, y_new
    if not np.all(np.isfinite(t)):
        raise SolverError(f"root placement returned a non-finite translation {t}")
    if np.any((X + t)[:, 2] <= 0):
        raise SolverError("root placement puts valid points at or behind the camera")
    return t
