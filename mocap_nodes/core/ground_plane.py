"""The ground plane: from parameters, or estimated automatically from stance-foot points.

PhysCap needs a calibrated floor (dissertation Sec. 3.4.3 and the limitations in 3.6:
"our approach requires the calibrated floor plane"). This module gives it in two ways:

* :class:`GroundPlane` from parameters: camera height + pitch (+ roll), or a full camera
  pose ``T_world_cam``.
* :class:`GroundPlaneEstimator`: a robust automatic estimate. Feed it camera-frame points
  on the stance feet over time (the heel / foot-index landmarks or the fitted skeleton's
  heel / forefoot contact points while they are near-stationary); it fits a plane with
  RANSAC (MSAC scoring) + least-squares refinement and reports a confidence in [0, 1].

Frames: ``cam`` = camera optical frame (x right, y down, z forward) [m]; ``world`` = z up,
floor at z = 0 [m]. A plane is ``n . X_cam + d = 0`` with the unit normal ``n`` pointing
up (away from the floor) and ``d`` = the camera's height above the floor [m], so the
height of a camera-frame point above the floor is ``n . X_cam + d``.

No ROS import (core module).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Optional

import numpy as np
from transforms3d.axangles import axangle2mat

from .camera import check_transform
from .balance import tangent_basis
from .errors import InputShapeError, InputValueError, ParameterError, check_finite_positive

__all__ = ["GroundPlane", "GroundPlaneEstimate", "GroundPlaneEstimator",
           "GroundPlaneEstimatorParams"]

#: Smallest camera height above an estimated floor [m]: a fitted plane closer to the camera
#: (e.g. through it, from degenerate support points) is not taken as the floor.
MIN_CAMERA_HEIGHT_M = 0.05
# world axes of a level camera (pitch = roll = 0) in camera-optical coordinates:
# cam x (right) = -world y, cam y (down) = -world z, cam z (forward) = world x
_R_WORLD_CAM_LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _vec3(name: str, v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.shape != (3,):
        raise InputShapeError(f"{name}: expected shape (3,), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise InputValueError(f"{name}: expected finite values, got {v.tolist()}")
    return v


@dataclass
class GroundPlane:
    """Floor plane in the camera frame: ``n . X_cam + d = 0``.

    normal_cam (3,): unit normal pointing up, camera optical frame.
    offset_m: ``d`` [m], the camera height above the floor (> 0: camera above the floor).
    confidence: 1.0 for a plane given by parameters, the estimator's confidence otherwise.
    Build with :meth:`from_camera_height_pitch`, :meth:`from_transform` or
    :meth:`from_normal_offset`.
    """
    normal_cam: np.ndarray
    offset_m: float
    confidence: float = 1.0
    _T_world_cam: Optional[np.ndarray] = None  # kept when built from a full transform

    def __post_init__(self) -> None:
        n = _vec3("normal_cam", self.normal_cam)
        nn = np.linalg.norm(n)
        if nn < 1e-9:
            raise ParameterError("normal_cam: expected a non-zero vector, got zero")
        self.normal_cam = n / nn
        d = float(self.offset_m)
        if not math.isfinite(d):
            raise ParameterError(f"offset_m: expected a finite height [m], got {self.offset_m}")
        self.offset_m = d
        c = float(self.confidence)
        if not (0.0 <= c <= 1.0):
            raise ParameterError(f"confidence: expected a value in [0, 1], got {self.confidence}")
        self.confidence = c

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_normal_offset(cls, normal_cam, offset_m: float,
                           confidence: float = 1.0) -> "GroundPlane":
        """Plane ``n . X + d = 0`` [m, camera frame]; the sign is flipped if needed so that
        the camera lies above the floor (d >= 0)."""
        n = _vec3("normal_cam", normal_cam)
        d = float(offset_m)
        if d < 0:
            n, d = -n, -d
        return cls(n, d, confidence)

    @classmethod
    def from_camera_height_pitch(cls, height_m: float, pitch_rad: float,
                                 roll_rad: float = 0.0) -> "GroundPlane":
        """Camera ``height_m`` [m] above the floor, tilted down by ``pitch_rad`` [rad]
        (0 = optical axis horizontal, +pi/2 = looking straight down) and rolled by
        ``roll_rad`` [rad] about its optical axis (right-handed about +z_cam, applied after
        the pitch). The world frame has its origin on the floor below the camera, x along
        the horizontal viewing direction, z up."""
        h = check_finite_positive("height_m", height_m)
        p, r = float(pitch_rad), float(roll_rad)
        if not (math.isfinite(p) and abs(p) <= math.pi / 2):
            raise ParameterError(f"pitch_rad: expected a value in [-pi/2, pi/2], got {pitch_rad}")
        if not (math.isfinite(r) and abs(r) <= math.pi):
            raise ParameterError(f"roll_rad: expected a value in [-pi, pi], got {roll_rad}")
        R_wc = (axangle2mat([0.0, 1.0, 0.0], p) @ _R_WORLD_CAM_LEVEL
                @ axangle2mat([0.0, 0.0, 1.0], r))
        T = np.eye(4)
        T[:3, :3] = R_wc
        T[2, 3] = h
        return cls.from_transform(T)

    @classmethod
    def from_transform(cls, T_world_cam) -> "GroundPlane":
        """Plane of the world floor (z = 0) seen from a camera at pose ``T_world_cam`` (4, 4).
        The transform is kept and returned unchanged by :meth:`T_world_cam`."""
        T = check_transform("T_world_cam", T_world_cam)
        h = float(T[2, 3])
        if h <= 0.0:
            raise ParameterError(f"T_world_cam: expected the camera above the floor "
                                 f"(z > 0), got z = {h} m")
        plane = cls(T[2, :3].copy(), h, 1.0)
        plane._T_world_cam = T.copy()
        return plane

    # ------------------------------------------------------------------ queries
    @property
    def camera_height_m(self) -> float:
        """Height of the camera centre above the floor [m]."""
        return self.offset_m

    @property
    def pitch_rad(self) -> float:
        """Downward tilt of the optical axis below the horizon [rad]."""
        return float(math.asin(np.clip(-self.normal_cam[2], -1.0, 1.0)))

    def height_of(self, points_cam) -> np.ndarray:
        """Height above the floor [m] of camera-frame points (..., 3) [m]."""
        X = np.asarray(points_cam, dtype=float)
        if X.ndim < 1 or X.shape[-1] != 3:
            raise InputShapeError(f"points_cam: expected shape (..., 3), got {X.shape}")
        return X @ self.normal_cam + self.offset_m

    def T_world_cam(self) -> np.ndarray:
        """Camera pose in the world (4, 4): the transform given to :meth:`from_transform`,
        else the canonical world frame: origin on the floor below the camera, z = the plane
        normal, x = the optical axis projected onto the floor (the camera's image-up
        direction when it looks straight down), camera at (0, 0, offset_m)."""
        if self._T_world_cam is not None:
            return self._T_world_cam.copy()
        z = self.normal_cam
        fwd = np.array([0.0, 0.0, 1.0]) - z[2] * z
        if np.linalg.norm(fwd) < 1e-6:  # looking along the normal: use image-up
            fwd = np.array([0.0, -1.0, 0.0]) - (-z[1]) * z
        x = fwd / np.linalg.norm(fwd)
        y = np.cross(z, x)
        R_cam_world = np.stack([x, y, z], axis=1)  # world axes in camera coordinates
        T = np.eye(4)
        T[:3, :3] = R_cam_world.T
        T[:3, 3] = [0.0, 0.0, self.offset_m]
        return T

    def angle_to(self, other: "GroundPlane") -> float:
        """Angle between the two planes' normals [rad]."""
        return float(math.acos(np.clip(self.normal_cam @ other.normal_cam, -1.0, 1.0)))


@dataclass
class GroundPlaneEstimatorParams:
    """Parameters of :class:`GroundPlaneEstimator`.

    inlier_threshold_m [m]: point-to-plane distance counted as inlier (RANSAC / MSAC).
    ransac_iterations: random 3-point hypotheses per estimate; seed: RNG seed (deterministic).
    max_points: support points kept (oldest dropped first).
    cell_size_m [m]: support points in the same floor cell count as one distinct position
      (of two grids offset by half a cell, the one giving fewer cells is used).
    min_distinct_positions: distinct inlier cells needed before a plane is reported.
    min_spread_m [m]: minimum spread of the distinct positions across their weaker
      principal direction (collinear support, e.g. one foot track, cannot fix the tilt).
    independent_cell_m [m]: cell size at which support positions count as independent for
      the confidence (repeated observations of one foot placement share their errors, so
      they are not averaged down; ~ a foot length).
    noise_floor_m [m]: lower bound on the residual std used for the confidence (fitted
      monocular foot points are not better than ~1 cm).
    angle_ref_rad [rad]: normal uncertainty at which the confidence falls to 1/e of the
      inlier ratio.
    stationary_window: frames of a foot-point track used by :meth:`add_foot_points`.
    stationary_radius_m [m]: a track point is stance if all window samples lie within this
      distance of their median.
    max_angle_from_hint_rad [rad]: with an ``up_hint_cam`` given to :meth:`estimate`, plane
      hypotheses whose normal is further than this from the hint are discarded (walls,
      tables, a person's other body points mistaken for stance).
    """
    inlier_threshold_m: float = 0.03
    ransac_iterations: int = 200
    seed: int = 0
    max_points: int = 3000
    cell_size_m: float = 0.10
    min_distinct_positions: int = 3
    min_spread_m: float = 0.03
    independent_cell_m: float = 0.25
    noise_floor_m: float = 0.01
    angle_ref_rad: float = math.radians(3.0)
    stationary_window: int = 5
    stationary_radius_m: float = 0.03
    max_angle_from_hint_rad: float = math.radians(30.0)

    def validated(self) -> "GroundPlaneEstimatorParams":
        for name in ("inlier_threshold_m", "cell_size_m", "independent_cell_m", "min_spread_m",
                     "noise_floor_m", "max_angle_from_hint_rad",
                     "angle_ref_rad", "stationary_radius_m"):
            check_finite_positive(name, getattr(self, name))
        for name, lo in (("ransac_iterations", 1), ("max_points", 3),
                         ("min_distinct_positions", 3), ("stationary_window", 2)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ParameterError(f"{name}: expected an integer >= {lo}, got {v!r}")
        return self


@dataclass
class GroundPlaneEstimate:
    """Result of :meth:`GroundPlaneEstimator.estimate`.

    plane: the fitted plane (its ``confidence`` = ``confidence``), or None while the support
      is insufficient (too few points / distinct positions, collinear support).
    confidence in [0, 1]: inlier_ratio * exp(-normal_std_rad / angle_ref_rad); 0 without a plane.
    n_points, n_inliers, inlier_ratio; n_distinct: distinct inlier floor cells
      (``cell_size_m``); n_independent: the same at ``independent_cell_m``;
    spread_m [m]: std of the distinct positions along their weaker in-plane direction;
    rms_residual_m [m]: inlier point-to-plane RMS; normal_std_rad [rad]: predicted normal
    uncertainty ``max(rms, noise_floor) / (spread * sqrt(n_independent))``; reason: why no
    plane. The camera height (``plane.offset_m``) extrapolates the plane from the support area
    to the camera: its error is ~ distance x normal error (5 cm per degree at 3 m), while the
    floor height under the support points is as accurate as the points themselves.

    """
    plane: Optional[GroundPlane]
    confidence: float
    n_points: int
    n_inliers: int = 0
    inlier_ratio: float = 0.0
    n_distinct: int = 0
    n_independent: int = 0
    spread_m: float = 0.0
    rms_residual_m: float = float("nan")
    normal_std_rad: float = float("inf")
    reason: str = ""


def _n_cells(uv: np.ndarray, cell: float) -> tuple[int, np.ndarray]:
    """Occupied cells of 2D points (N, 2) [m] on a grid of size ``cell``: of two grids
    offset by half a cell, the one with fewer cells (it splits fewer clusters); returns the
    count and each point's cell index."""
    best = None
    for shift in (0.0, 0.5):
        cells, inverse = np.unique(np.floor(uv / cell + shift).astype(np.int64), axis=0,
                                   return_inverse=True)
        if best is None or len(cells) < best[0]:
            best = (len(cells), np.asarray(inverse).ravel())
    return best


class GroundPlaneEstimator:
    """Automatic floor estimate from stance-foot points accumulated over time.

    Use :meth:`add_support_points` for points already known to be on the floor (camera
    frame [m]), or :meth:`add_foot_points` with the same foot points every frame (e.g. the
    4 heel / foot-index landmarks); the latter keeps a short track per point and adds a
    point only while it is near-stationary (a stance foot). :meth:`estimate` runs the robust
    fit over everything accumulated (a few ms; call it at a low rate, not per frame).
    """

    def __init__(self, params: Optional[GroundPlaneEstimatorParams] = None) -> None:
        self.params = (params or GroundPlaneEstimatorParams()).validated()
        self.reset()

    def reset(self) -> None:
        """Drop all support points and foot tracks."""
        self._points: deque = deque(maxlen=self.params.max_points)
        self._tracks: Optional[deque] = None
        self._rng = np.random.default_rng(self.params.seed)

    @property
    def n_points(self) -> int:
        return len(self._points)

    def add_support_points(self, points_cam) -> None:
        """Add floor points (N, 3) [m, camera frame]; non-finite rows are skipped."""
        X = np.asarray(points_cam, dtype=float)
        if X.ndim != 2 or X.shape[1] != 3:
            raise InputShapeError(f"points_cam: expected shape (N, 3), got {X.shape}")
        for row in X[np.all(np.isfinite(X), axis=1)]:
            self._points.append(row.copy())

    def add_foot_points(self, points_cam, stamp_s: Optional[float] = None) -> int:
        """Add this frame's foot points (P, 3) [m, camera frame] (NaN rows = not observed).

        A point is added as floor support when its last ``stationary_window`` samples are
        all finite and within ``stationary_radius_m`` of their median (the median is added).
        Returns the number of support points added. ``stamp_s`` is accepted for the caller's
        bookkeeping and not used (stationarity is judged per frame count).
        """
        X = np.asarray(points_cam, dtype=float)
        if X.ndim != 2 or X.shape[1] != 3:
            raise InputShapeError(f"points_cam: expected shape (P, 3), got {X.shape}")
        if self._tracks is None or self._tracks[0].shape != X.shape:
            self._tracks = deque(maxlen=self.params.stationary_window)
        self._tracks.append(X.copy())
        if len(self._tracks) < self.params.stationary_window:
            return 0
        W = np.stack(self._tracks)  # (window, P, 3)
        ok = np.all(np.isfinite(W), axis=(0, 2))
        added = 0
        for j in np.flatnonzero(ok):
            med = np.median(W[:, j], axis=0)
            if np.max(np.linalg.norm(W[:, j] - med, axis=1)) <= self.params.stationary_radius_m:
                self._points.append(med)
                added += 1
        return added

    # ------------------------------------------------------------------ fit
    def estimate(self, up_hint_cam=None) -> GroundPlaneEstimate:
        """Robust plane fit over the accumulated support points (see the class docstring).

        ``up_hint_cam`` (3,), optional: an approximate floor normal in the camera frame (e.g.
        the current plane's, or the image-up direction (0, -1, 0) of an upright camera);
        hypotheses further than ``max_angle_from_hint_rad`` from it (either sign) are ignored.
        """
        p = self.params
        hint = None
        if up_hint_cam is not None:
            hint = _vec3("up_hint_cam", up_hint_cam)
            if np.linalg.norm(hint) < 1e-9:
                raise InputValueError("up_hint_cam: expected a non-zero vector")
            hint = hint / np.linalg.norm(hint)
        n = len(self._points)
        if n < 3:
            return GroundPlaneEstimate(None, 0.0, n, reason=f"only {n} support points")
        X = np.array(self._points)
        thr2 = p.inlier_threshold_m ** 2
        # RANSAC hypotheses (vectorised), MSAC score: sum of min(dist^2, thr^2)
        idx = np.array([self._rng.choice(n, 3, replace=False) for _ in range(p.ransac_iterations)])
        A, B, C = X[idx[:, 0]], X[idx[:, 1]], X[idx[:, 2]]
        N = np.cross(B - A, C - A)
        norm = np.linalg.norm(N, axis=1)
        good = norm > 1e-9
        if not np.any(good):
            return GroundPlaneEstimate(None, 0.0, n, reason="support points are collinear")
        N, A = N[good] / norm[good, None], A[good]
        if hint is not None:
            near = np.abs(N @ hint) >= math.cos(p.max_angle_from_hint_rad)
            if not np.any(near):
                return GroundPlaneEstimate(None, 0.0, n, reason="no hypothesis near up_hint_cam")
            N, A = N[near], A[near]
        D = -np.sum(N * A, axis=1)
        dist2 = (X @ N.T + D) ** 2  # (n, hypotheses)
        score = np.minimum(dist2, thr2).sum(axis=0)
        best = int(np.argmin(score))
        nrm, d = N[best], D[best]
        inl = dist2[:, best] <= thr2
        # least-squares refinement on the inliers (twice: the inlier set may change)
        for _ in range(2):
            if inl.sum() < 3:
                break
            c = X[inl].mean(axis=0)
            _, _, Vt = np.linalg.svd(X[inl] - c, full_matrices=False)
            nrm = Vt[2]
            d = -nrm @ c
            inl = (X @ nrm + d) ** 2 <= thr2
        n_in = int(inl.sum())
        if n_in < 3:
            return GroundPlaneEstimate(None, 0.0, n, n_in, n_in / n, reason="too few inliers")
        if d < 0:  # orient the normal towards the camera (camera above the floor)
            nrm, d = -nrm, -d
        if not d > MIN_CAMERA_HEIGHT_M:  # a plane through the camera: not a floor it looks at
            return GroundPlaneEstimate(None, 0.0, n, n_in, n_in / n,
                                       reason=f"plane {d:.3f} m from the camera (needs > {MIN_CAMERA_HEIGHT_M} m)")
        res = X[inl] @ nrm + d
        rms = float(np.sqrt(np.mean(res ** 2)))
        # distinct floor positions: inliers projected onto the plane, quantised into cells
        uv = X[inl] @ tangent_basis(nrm)[:, :2]
        n_distinct, inverse = _n_cells(uv, p.cell_size_m)
        centroids = np.array([uv[inverse == k].mean(axis=0) for k in range(n_distinct)])
        if n_distinct >= 2:
            ev = np.linalg.eigvalsh(np.cov(centroids.T, bias=True))
            spread = float(np.sqrt(max(ev[0], 0.0)))
        else:
            spread = 0.0
        ratio = n_in / n
        n_indep = min(_n_cells(uv, p.independent_cell_m)[0], n_distinct)
        sigma_n = max(rms, p.noise_floor_m) / max(spread * math.sqrt(n_indep), 1e-12)
        common = dict(n_points=n, n_inliers=n_in, inlier_ratio=ratio, n_distinct=n_distinct,
                      n_independent=n_indep, spread_m=spread, rms_residual_m=rms,
                      normal_std_rad=sigma_n)
        if n_distinct < p.min_distinct_positions:
            return GroundPlaneEstimate(None, 0.0, **common,
                                       reason=f"{n_distinct} distinct support positions, "
                                              f"need {p.min_distinct_positions}")
        if spread < p.min_spread_m:
            return GroundPlaneEstimate(None, 0.0, **common,
                                       reason=f"support positions nearly collinear "
                                              f"(spread {spread:.3f} m < {p.min_spread_m} m)")
        conf = float(np.clip(ratio * math.exp(-sigma_n / p.angle_ref_rad), 0.0, 1.0))
        return GroundPlaneEstimate(GroundPlane(nrm, float(d), conf), conf, **common)
