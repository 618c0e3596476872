"""Ground plane, base of support, centre of pressure and PhysCap's pose correction.

Geometry helpers of the physics stage (dissertation 3.4.3.1), free of pinocchio so they
can be tested on plain arrays; :class:`PoseCorrector` receives the kinematics it needs
through a callback supplied by :class:`~mocap_nodes.core.physics.PhysicsStage`.

Frames: ``world`` (z up for the default floor), plane coordinates ``(t, b)`` [m] along the
plane's tangent axes (columns 0 and 1 of ``R_world_plane``), ``n`` the plane normal.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional

import cv2
import numpy as np

from .camera import cross
from .errors import InputShapeError, InputValueError, ParameterError, check_number


def tangent_basis(normal) -> np.ndarray:
    """Rotation(s) (3, 3) / (K, 3, 3) whose columns are a tangent ``t`` (world x projected onto
    the plane, or world y where x is nearly normal), ``b = n x t`` and the unit normal ``n``,
    for unit normal(s) ``normal`` (3,) / (K, 3) in the world frame."""
    n = np.asarray(normal, float)
    a = np.where(np.abs(n[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    t = a - n * np.sum(n * a, axis=-1, keepdims=True)
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    return np.stack([t, np.cross(n, t), n], axis=-1)


@dataclass(frozen=True)
class FloorPlane:
    """A plane ``n . p = offset_m`` in the world frame; heights are measured along ``n``.

    ``R_world_plane`` columns: tangent ``t`` (world x projected onto the plane, or world y
    if x is nearly normal), ``b = n x t``, normal ``n``. Default: the world floor z = 0.
    """
    normal_world: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    offset_m: float = 0.0

    def __post_init__(self):
        n = np.asarray(self.normal_world, float).reshape(-1)
        if n.shape != (3,):
            raise InputShapeError(f"normal_world: expected shape (3,), got {n.shape}")
        norm = float(np.linalg.norm(n))
        if not np.isfinite(norm) or norm < 1e-9:
            raise ParameterError(f"floor plane: expected a finite non-zero normal, got {n}")
        n = n / norm
        object.__setattr__(self, "normal_world", n)
        object.__setattr__(self, "offset_m", check_number("floor plane offset_m", self.offset_m))
        object.__setattr__(self, "R_world_plane", tangent_basis(n))

    @classmethod
    def from_any(cls, plane) -> "FloorPlane":
        """Accept ``None`` (floor z = 0), a :class:`FloorPlane`, Stage I's camera-frame
        :class:`~mocap_nodes.core.ground_plane.GroundPlane` (its world frame has the floor at
        z = 0, so this is the default plane), any object with ``normal``/``normal_world`` and
        ``offset``/``offset_m`` (world frame, n . p = offset), or one with a
        ``T_world_plane`` (4, 4) whose z axis is the normal."""
        if plane is None:
            return cls()
        if isinstance(plane, FloorPlane):
            return plane
        if hasattr(plane, "normal_cam"):
            # a camera-frame plane (core.ground_plane.GroundPlane): the package's world frame
            # is defined from it with the floor at z = 0 (GroundPlane.T_world_cam)
            return cls()
        n = getattr(plane, "normal_world", getattr(plane, "normal", None))
        off = getattr(plane, "offset_m", getattr(plane, "offset", None))
        if n is not None and off is not None:
            return cls(np.asarray(n, float), float(off))
        T = getattr(plane, "T_world_plane", None)
        if T is not None:
            T = np.asarray(T, float)
            if T.shape != (4, 4):
                raise InputShapeError(f"T_world_plane: expected shape (4, 4), got {T.shape}")
            n = T[:3, 2]
            if not (np.all(np.isfinite(T)) and float(n @ n) > 1e-12):
                raise InputValueError(f"T_world_plane: expected a finite transform with a non-zero z axis, got {T}")
            return cls(n, float(n @ T[:3, 3]) / float(n @ n))
        raise ParameterError(f"ground plane: expected None, FloorPlane, an object with normal/offset "
                             f"or T_world_plane, got {type(plane).__name__}")

    def height(self, p_world: np.ndarray) -> np.ndarray:
        """Signed height of points (..., 3) above the plane [m]."""
        return np.asarray(p_world) @ self.normal_world - self.offset_m

    def to_plane_2d(self, p_world: np.ndarray) -> np.ndarray:
        """Plane coordinates (..., 2) [m] of the projections of points (..., 3)."""
        return np.asarray(p_world) @ self.R_world_plane[:, :2]

    def from_plane_2d(self, uv: np.ndarray) -> np.ndarray:
        """World points (..., 3) on the plane from plane coordinates (..., 2)."""
        uv = np.asarray(uv, float)
        return uv @ self.R_world_plane[:, :2].T + self.offset_m * self.normal_world


@dataclass
class SupportPolygon:
    """Base of support: convex hull of the active contact points, in plane coordinates.

    ``vertices_2d`` (K, 2) [m], counter-clockwise; ``equations`` (K, 3) half-planes
    ``a u + b v + c <= 0`` inside, or None when fewer than 3 non-collinear points exist
    (a point or segment has no interior: nothing is "inside" it).
    """
    vertices_2d: np.ndarray
    equations: Optional[np.ndarray]

    def contains(self, uv: np.ndarray, tol_m: float = 1e-9) -> bool:
        """True if the plane point ``uv`` (2,) lies inside or on the polygon."""
        if self.equations is None:
            return False
        return bool(np.all(self.equations[:, :2] @ uv + self.equations[:, 2] <= tol_m))

    @property
    def centroid_2d(self) -> np.ndarray:
        """Mean of the vertices (plane coordinates), NaN when empty."""
        if len(self.vertices_2d) == 0:
            return np.full(2, np.nan)
        return self.vertices_2d.mean(axis=0)


def support_polygon(points_world_m: np.ndarray, lateral_world: np.ndarray, half_width_m: float,
                    plane: FloorPlane) -> SupportPolygon:
    """Base of support of contact points (k, 3) [m], each widened by ``half_width_m`` to both
    sides along its foot's lateral axis ``lateral_world`` (k, 3) (projected onto the plane),
    so that one flat foot (heel + forefoot) gives a sole-sized rectangle."""
    pts = np.asarray(points_world_m, float).reshape(-1, 3)
    if len(pts) == 0:
        return SupportPolygon(np.zeros((0, 2)), None)
    R2 = plane.R_world_plane[:, :2]
    lat = np.asarray(lateral_world, float).reshape(-1, 3) @ R2
    norms = np.sqrt(np.einsum("ij,ij->i", lat, lat))[:, None]
    lat = np.where(norms > 1e-9, lat * (half_width_m / np.maximum(norms, 1e-12)), 0.0)
    uv = pts @ R2
    return _hull(np.concatenate([uv + lat, uv - lat]))


_PERP = np.array([[0.0, -1.0], [1.0, 0.0]])  # e @ _PERP = (e_y, -e_x): outward normal of a CCW edge


def _hull(points_2d: np.ndarray) -> SupportPolygon:
    """Convex hull (OpenCV's Sklansky hull: microseconds for a handful of points, where
    scipy's Qhull needs ~50 us of set-up) with counter-clockwise float64 vertices and
    outward half-plane equations; no interior (equations None) below 1e-10 m^2 area."""
    idx = cv2.convexHull(points_2d.astype(np.float32), returnPoints=False).ravel()
    for _ in range(2):  # a second pass only if the hull came clockwise
        v = points_2d[idx]
        normal = (np.concatenate((v[1:], v[:1])) - v) @ _PERP  # edge normals, |n| = edge length
        d = np.einsum("ij,ij->i", normal, v)  # n . v = v x edge; sum = twice the signed area
        area2 = float(d.sum())
        if len(v) < 3 or abs(area2) < 2e-10:
            return SupportPolygon(np.unique(points_2d, axis=0), None)
        if area2 > 0.0:
            break
        idx = idx[::-1]
    inv = 1.0 / np.sqrt(np.einsum("ij,ij->i", normal, normal))
    eq = np.empty((len(v), 3))
    eq[:, :2] = normal * inv[:, None]
    eq[:, 2] = -d * inv
    return SupportPolygon(v, eq)


def centre_of_pressure(points_world_m: np.ndarray, normal_force_N: np.ndarray, plane: FloorPlane,
                       min_force_N: float) -> np.ndarray:
    """Centre of pressure on the plane [m]: contact points (k, 3) projected onto the plane and
    weighted by their normal forces (k,) [N]; NaN (3,) if the total normal force is below
    ``min_force_N`` (no contact to speak of)."""
    fn = np.clip(np.asarray(normal_force_N, float), 0.0, None)
    total = float(fn.sum())
    if not np.isfinite(total) or total < min_force_N:
        return np.full(3, np.nan)
    p = np.asarray(points_world_m, float)
    p = p - np.outer(plane.height(p), plane.normal_world)
    return fn @ p / total


@dataclass
class BalanceState:
    """What the pose correction needs about one configuration (all world frame, [m]).

    ``com_world_m`` CoM; ``spine_world`` vector from the root (hip midpoint) to the neck
    joint; ``polygon`` base of support of the active contacts; ``contact_height_m`` (4,)
    heights of the contact frames above the plane; ``active`` (4,) contact mask."""
    com_world_m: np.ndarray
    spine_world: np.ndarray
    polygon: SupportPolygon
    contact_height_m: np.ndarray
    active: np.ndarray
    plane: FloorPlane

    @property
    def balanced(self) -> bool:
        """CoM projected along the plane normal lies inside the base of support."""
        return self.polygon.contains(self.plane.to_plane_2d(self.com_world_m))

    @property
    def lean_rad(self) -> float:
        """theta: angle between the plane normal and the spine direction [rad]."""
        s = self.spine_world
        c = float(s @ self.plane.normal_world) / max(float(np.linalg.norm(s)), 1e-12)
        return float(np.arccos(np.clip(c, -1.0, 1.0)))


class PoseCorrector:
    """PhysCap pose correction (3.4.3.1) for stationary, unbalanced kinematic poses.

    While a pose is stationary and its CoM projects outside the base of support, the whole
    character is rotated about a horizontal axis towards an upright spine by an accumulated
    angle zeta (zeta += theta / ``rate`` per frame, theta measured on the already corrected
    pose, so it decreases frame by frame); once theta < ``lean_done_rad`` and the pose is
    still unbalanced, knee and hip flexion are straightened the same way (accumulators per
    joint, += remaining angle / ``rate`` per frame). Accumulators are kept while the
    corrected pose is balanced and reset as soon as the pose is non-stationary or the
    uncorrected pose is balanced (dissertation footnote 1).

    Choices the dissertation leaves open, made here:
    * the rotation pivots about the base-of-support centroid on the floor (rotating about
      the hip would hardly move the CoM, which lies close to the hip);
    * after straightening, the root is shifted along the plane normal so that the lowest
      active contact point keeps its height (straight legs would otherwise push the feet
      through the floor);
    * no correction without at least one active contact (no base of support);
    * the lean step is only taken when uprighting moves the CoM towards the base of support
      (otherwise straightening starts at once);
    * a kinematic pose counts as unbalanced only when its CoM projection lies more than
      ``margin_m`` outside the base of support (0 = the thesis' plain test).

    ``evaluate(q) -> BalanceState`` is the stage's kinematics callback; ``apply_lean`` and
    ``shift_root`` are configuration operations (pinocchio-aware) supplied by the stage.
    """

    def __init__(self, evaluate: Callable[[np.ndarray], BalanceState],
                 apply_lean: Callable[[np.ndarray, np.ndarray, np.ndarray, float], np.ndarray],
                 shift_root: Callable[[np.ndarray, np.ndarray], np.ndarray],
                 straighten_idx_q: dict[str, int], rate: float = 10.0, lean_done_rad: float = 0.05,
                 margin_m: float = 0.0):
        self._evaluate, self._apply_lean, self._shift_root = evaluate, apply_lean, shift_root
        self._idx = dict(straighten_idx_q)
        self.rate, self.lean_done_rad = float(rate), float(lean_done_rad)
        self.margin_m = float(margin_m)
        self.reset()

    def reset(self) -> None:
        """Drop all accumulated correction."""
        self.zeta_rad = 0.0
        self.straighten_rad = {k: 0.0 for k in self._idx}

    @property
    def active(self) -> bool:
        return self.zeta_rad > 0.0 or any(v > 0.0 for v in self.straighten_rad.values())

    def _apply(self, q: np.ndarray, raw: BalanceState) -> np.ndarray:
        """Current accumulated correction applied to the kinematic pose ``q``."""
        out = q
        if self.zeta_rad > 0.0:
            axis = np.cross(raw.spine_world, raw.plane.normal_world)
            if np.linalg.norm(axis) > 1e-9:
                pivot = raw.plane.from_plane_2d(raw.polygon.centroid_2d)
                out = self._apply_lean(out, axis / np.linalg.norm(axis), pivot, self.zeta_rad)
        if any(v > 0.0 for v in self.straighten_rad.values()):
            leaned, out = out, out.copy()
            for name, idx in self._idx.items():
                a = out[idx]
                out[idx] = np.sign(a) * max(abs(a) - self.straighten_rad[name], 0.0)
            before = self._evaluate(leaned)
            after = self._evaluate(out)
            act = before.active
            if np.any(act):
                dh = float(np.min(before.contact_height_m[act]) - np.min(after.contact_height_m[act]))
                out = self._shift_root(out, dh * raw.plane.normal_world)
        return out

    @staticmethod
    def _lean_moves_com_inwards(raw: BalanceState) -> bool:
        """Whether uprighting the spine (rotation about the support centroid) moves the CoM
        projection towards the base of support; if not (e.g. a forward-leaning trunk over
        hips far behind the heels), the lean step is skipped for knee/hip straightening."""
        n = raw.plane.normal_world
        axis = np.cross(raw.spine_world, n)
        pivot = raw.plane.from_plane_2d(raw.polygon.centroid_2d)
        step = np.cross(axis, raw.com_world_m - pivot)  # CoM velocity per unit lean rate
        step -= n * float(step @ n)
        inwards = pivot - raw.com_world_m
        inwards -= n * float(inwards @ n)
        return float(step @ inwards) > 0.0

    def correct(self, q_kin: np.ndarray, stationary: bool) -> tuple[np.ndarray, bool]:
        """Return (corrected target configuration, whether a correction was applied)."""
        if not stationary:
            self.reset()
            return q_kin, False
        raw = self._evaluate(q_kin)
        if not np.any(raw.active) or raw.polygon.equations is None or raw.polygon.contains(
                raw.plane.to_plane_2d(raw.com_world_m), tol_m=self.margin_m + 1e-9):
            self.reset()
            return q_kin, False
        q_c = self._apply(q_kin, raw)
        cur = self._evaluate(q_c) if q_c is not q_kin else raw
        if cur.balanced:
            return q_c, True
        theta = cur.lean_rad
        if theta > self.lean_done_rad and self._lean_moves_com_inwards(raw):
            self.zeta_rad += theta / self.rate
        else:
            for name, idx in self._idx.items():
                remaining = abs(q_c[idx])
                self.straighten_rad[name] += remaining / self.rate
        return self._apply(q_kin, raw), True


class LeanPrior:
    """Balance prior on the lean that one camera cannot see (addition to 3.4.3.1).

    Monocular 3D leans the whole body towards or away from the camera by a few degrees
    that the image does not show (VNect's "unnatural body leaning", Sec. 3.5.3.2): the CoM
    then stands centimetres in front of or behind the feet along the viewing direction,
    still inside the base of support, so the thesis' test (CoM outside it) never fires.
    The prior assumes that a person standing still on both feet keeps the CoM, averaged
    over seconds, above the centre of the sole points along the horizontal camera-to-person
    direction ``e``, and removes the estimated lean angle from the target.

    * Estimate: beta = atan2((c - s) . e, h) per qualifying frame (c the CoM, s the sole
      points' centroid on the floor, h the CoM height above it); the lean is the mean of
      beta with exponential forgetting (time constant ``tau_s``), shrunk towards 0 by
      ``prior_frames`` frames of zero lean: lean = S / (W + prior_frames), S and W the
      forgetting sums of beta and of 1. A frame counts when the caller says it
      ``qualifies`` (PhysicsStage: Stage II reports the person stationary, both feet have a
      flagged link, no scene contact carries the body, both hands are by the body),
      h >= ``min_com_height_ratio`` x the standing CoM height (not seated or squatting)
      and |beta| <= ``max_lean_rad`` (0.2 rad puts the CoM ~18 cm from the feet's middle,
      outside a standing base of support: a failed fit, not a lean).
    * Correction, every frame once estimated: rotate the whole target by -lean about the
      horizontal axis across ``e``, through the pivot that moves the body's points least in
      the image (first order, least squares over the joint and sole points): the image
      stays what the camera saw, the depth changes.

    Angles [rad], lengths [m], world frame with the plane normal ``n``.
    """

    def __init__(self, tau_s: float = 10.0, prior_frames: float = 15.0, min_com_height_ratio: float = 0.8,
                 min_horizontal_distance_m: float = 0.5, max_lean_rad: float = 0.2):
        for name, v in (("tau_s", tau_s), ("min_horizontal_distance_m", min_horizontal_distance_m),
                        ("max_lean_rad", max_lean_rad)):
            check_number(name, v, 0.0, low_open=True)
        check_number("prior_frames", prior_frames, 0.0)
        check_number("min_com_height_ratio", min_com_height_ratio, 0.0, 1.5)
        self.tau_s, self.prior_frames = float(tau_s), float(prior_frames)
        self.min_com_height_ratio = float(min_com_height_ratio)
        self.min_horizontal_distance_m = float(min_horizontal_distance_m)
        self.max_lean_rad = float(max_lean_rad)
        self.reset()

    def reset(self) -> None:
        """Forget the estimate."""
        self._sum_rad = 0.0
        self._weight = 0.0

    @property
    def lean_rad(self) -> float:
        """Current lean estimate [rad] (positive: the CoM leans away from the camera)."""
        return self._sum_rad / (self._weight + self.prior_frames) if self._weight > 0.0 else 0.0

    def viewing_axis(self, sole_centre_world_m: np.ndarray, camera_position_world_m: np.ndarray,
                     plane: FloorPlane) -> Optional[np.ndarray]:
        """Horizontal unit vector from the camera to ``sole_centre_world_m``, or None when the
        camera is (nearly) above the person."""
        n = plane.normal_world
        e = np.asarray(sole_centre_world_m, float) - np.asarray(camera_position_world_m, float)
        e = e - n * float(e @ n)
        dist = float(np.linalg.norm(e))
        if not (math.isfinite(dist) and dist >= self.min_horizontal_distance_m):
            return None
        return e / dist

    def update(self, dt_s: float, com_world_m: np.ndarray, sole_centre_world_m: np.ndarray,
               axis_e: np.ndarray, plane: FloorPlane, standing_com_height_m: float,
               qualifies: bool) -> bool:
        """Forget by ``dt_s`` [s] and, if ``qualifies`` and the CoM is high enough, add this
        frame's lean (CoM ``com_world_m`` (3,), the sole points' centroid on the floor
        ``sole_centre_world_m`` (3,), viewing axis ``axis_e``); returns whether the frame
        was added."""
        if math.isfinite(dt_s) and dt_s > 0.0:
            decay = math.exp(-dt_s / self.tau_s)
            self._sum_rad *= decay
            self._weight *= decay
        if not qualifies:
            return False
        s = np.asarray(sole_centre_world_m, float)
        c = np.asarray(com_world_m, float)
        h = float(plane.height(c))
        if not (h >= self.min_com_height_ratio * standing_com_height_m and h > 0.0):
            return False
        beta = math.atan2(float((c - s) @ axis_e), h)
        if not (math.isfinite(beta) and abs(beta) <= self.max_lean_rad):
            return False  # not a lean of the keypoint estimator: the CoM is off the feet
        self._sum_rad += beta
        self._weight += 1.0
        return True

    @staticmethod
    def pivot(points_world_m: np.ndarray, camera_position_world_m: np.ndarray, sole_centre_world_m: np.ndarray,
              axis_e: np.ndarray, plane: FloorPlane) -> np.ndarray:
        """Point p = s + w n above the sole centre s (on the floor) about which a small
        rotation about ``n x e`` moves ``points_world_m`` (N, 3) least in the image: w
        minimises sum_i ||P_i (a x (x_i - p))||^2, P_i = (I - r_i r_i^T) / |x_i - C|, r_i
        the unit ray from the camera C. p stays above the sole centre so that the feet keep
        their height (a pivot offset along e would lift or lower the whole body)."""
        n = plane.normal_world
        a = cross(n, axis_e)
        X = np.asarray(points_world_m, float)
        s = np.asarray(sole_centre_world_m, float)
        r = X - np.asarray(camera_position_world_m, float)
        dist = np.linalg.norm(r, axis=1)
        rh = r / dist[:, None]

        def image(v):  # (N, 3) displacements -> their components across the rays / distance
            return (v - rh * np.einsum("ij,ij->i", v, rh)[:, None]) / dist[:, None]

        rhs = image(cross(a, X - s)).ravel()
        col = image(np.broadcast_to(axis_e, X.shape)).ravel()  # a x (w n) = w e
        w = float(col @ rhs) / max(float(col @ col), 1e-12)
        return s + w * n
