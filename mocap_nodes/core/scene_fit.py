"""HULC pose optimisation in the scene (dissertation 5.3.4): contact-guided localisation and
sampling-based collision resolution, on the body model of :mod:`mocap_nodes.core.scene`.

* :class:`ContactLocalizer` (5.3.4 I, eq. 5.4-5.7): over a window of T frames, per-frame root
  translations tau_t [m, world] and ONE body scale h minimising
  ``lambda_2D L_2D + lambda_smooth L_smooth + lambda_con L_con`` with
  L_2D = 1/K sum_k w_k ||Pi(X_k) - p_k||^2 (pixels normalised by the image size),
  L_smooth = ||tau_t - tau_{t-1}||^2, L_con = sum_{n in C_bo} min_{m in C_en} ||V_n - P_m||^2
  (directed nearest-point distance of eq. 5.7); relative rotation and pose fixed from the
  input. The body is scaled by h about the root: X = tau + h (X(q) - root(q)). Solved by
  scipy least squares with nearest-neighbour correspondences re-computed per round (ICP
  style), and the contact sets re-estimated from the moved body between rounds (HULC takes
  them from image networks; see docs/scene.md).
* :class:`CollisionResolver` (5.3.4 II): N samples around the pose (root offsets psi U(+-0.03 m),
  psi U(+-0.01 rad) as in HULC; joint offsets psi (1 - w_j) U(+-0.26 rad), the naive-sampling
  range of HULC Fig. 5.4 weighted by 1 - keypoint confidence as eq. 5.8 weights the manifold
  samples, clipped to the joint limits), hard rejection of samples with more than gamma body
  points inside the scene deeper than a tolerance, U elites, floor(N/U) resamples around each,
  best L_sam = L_opt + lambda_sli L_sli + lambda_data L_data (eq. 5.9-5.11), psi += 1 when no
  sample passes; then a short gradient refinement of the root translation (lambda_data = 1
  plus a penetration penalty). HULC samples joints on a VPoser manifold; we have no such
  model, so joints are sampled directly (documented substitution).
* :class:`BatchedKinematics`: forward kinematics of many configurations at once in numpy
  (the sampler's inner loop); checked against pinocchio in the tests.

No ROS import (core module).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from .camera import check_K, check_transform, invert_transform, skew
from .errors import (InputShapeError, InputValueError, ParameterError, check_finite_positive, check_int,
                     check_number, check_shape)
from .landmarks import NUM_LANDMARKS
from .scene import BodySurface, ContactParams, DenseContactEstimator, SceneGeometry

__all__ = ["BatchedKinematics", "LocalizationParams", "LocalizationFrame", "LocalizationResult",
           "ContactLocalizer", "ResolveParams", "ResolveResult", "CollisionResolver", "hinge_confidence",
           "hinge_landmarks", "TrackerParams", "SceneFrameResult", "SceneContactTracker"]

#: Usable 2D keypoints (finite, confidence >= the threshold) a localisation window needs in
#: all; with fewer the input is returned unchanged (``success`` False).
MIN_2D_POINTS = 6


class BatchedKinematics:
    """World transforms of every joint for S configurations at once (free flyer + revolute
    joints only, as in :func:`build_body`); axes and placements read from the pinocchio model.
    Below ``PINOCCHIO_MAX_S`` configurations pinocchio's forward kinematics is used instead
    (the per-joint numpy loop costs ~0.6 ms whatever S is). Not thread-safe (one pinocchio
    data object)."""

    PINOCCHIO_MAX_S = 4

    def __init__(self, model: pin.Model) -> None:
        if model.joints[1].shortname() != "JointModelFreeFlyer":
            raise ParameterError("BatchedKinematics: expected joint 1 to be the free flyer")
        data = model.createData()
        pin.forwardKinematics(model, data, pin.neutral(model))
        self.model = model
        self._data = model.createData()
        self.parents = list(model.parents)
        self.idx_q = list(model.idx_qs)
        self.Rp = np.array([M.rotation for M in model.jointPlacements])
        self.tp = np.array([M.translation for M in model.jointPlacements])
        self.RpK, self.RpK2 = [None, None], [None, None]
        for j in range(2, model.njoints):
            if model.nqs[j] != 1:
                raise ParameterError(f"BatchedKinematics: joint {model.names[j]} is not a 1-DoF revolute joint")
            axis = np.asarray(data.joints[j].S).reshape(6, -1)[3:6, 0]
            K = skew(axis / np.linalg.norm(axis))
            # Rodrigues' formula premultiplied by the placement: Rp (I + sin K + (1 - cos) K^2)
            self.RpK.append(self.Rp[j] @ K)
            self.RpK2.append(self.Rp[j] @ K @ K)

    def transforms(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``Q`` (S, nq) -> rotations (S, njoints, 3, 3) and translations (S, njoints, 3)."""
        Q = np.asarray(Q, float)
        check_shape("Q", Q, (None, self.model.nq))
        S, nj = Q.shape[0], self.model.njoints
        R = np.zeros((S, nj, 3, 3))
        t = np.zeros((S, nj, 3))
        if S < self.PINOCCHIO_MAX_S:
            for s, q in enumerate(Q):
                q = q.copy()
                q[3:7] /= np.linalg.norm(q[3:7])  # as Rotation.from_quat below
                pin.forwardKinematics(self.model, self._data, q)
                for j, M in enumerate(self._data.oMi):
                    R[s, j], t[s, j] = M.rotation, M.translation
            return R, t
        R[:, 0] = np.eye(3)
        R[:, 1] = self.Rp[1] @ Rotation.from_quat(Q[:, 3:7]).as_matrix()  # x, y, z, w
        t[:, 1] = self.tp[1] + Q[:, :3]
        sin, one_minus_cos = np.sin(Q), 1.0 - np.cos(Q)
        for j in range(2, nj):
            p, i = self.parents[j], self.idx_q[j]
            R_parent_j = (self.Rp[j] + sin[:, i, None, None] * self.RpK[j]
                          + one_minus_cos[:, i, None, None] * self.RpK2[j])
            np.matmul(R[:, p], R_parent_j, out=R[:, j])
            t[:, j] = t[:, p] + R[:, p] @ self.tp[j]
        return R, t

    @staticmethod
    def apply(R: np.ndarray, t: np.ndarray, joint_id: np.ndarray, p_joint: np.ndarray) -> np.ndarray:
        """Points ``p_joint`` (N, 3) attached to joints ``joint_id`` (N,) -> world (S, N, 3)."""
        return np.einsum("snij,nj->sni", R[:, joint_id], p_joint) + t[:, joint_id]


class _Attached:
    """Body points and landmark frames as (joint id, point in joint frame) blocks."""

    def __init__(self, surface: BodySurface) -> None:
        model = surface.model
        self.fk = BatchedKinematics(model)
        lm = [model.frames[model.getFrameId(n)] for n in surface.body.landmark_frame_names]
        self.lm_joint = np.array([f.parentJoint for f in lm])
        self.lm_p = np.array([f.placement.translation for f in lm])
        self.surf_joint, self.surf_p = surface.joint_id, surface.p_joint

    def pose(self, Q: np.ndarray, scale: float = 1.0, transforms=None):
        """(landmarks (S, 33, 3), surface points (S, N, 3)) in the world, scaled about the root;
        ``transforms`` = ``fk.transforms(Q)`` if already computed."""
        R, t = self.fk.transforms(Q) if transforms is None else transforms
        L = self.fk.apply(R, t, self.lm_joint, self.lm_p)
        V = self.fk.apply(R, t, self.surf_joint, self.surf_p)
        if scale != 1.0:
            root = Q[:, None, :3]
            L, V = root + scale * (L - root), root + scale * (V - root)
        return L, V


def hinge_landmarks(surface: BodySurface) -> list:
    """Per configuration entry q[7:]: the indices of the landmarks carried by the hinge's
    subtree (empty where none); the structure behind :func:`hinge_confidence`."""
    model = surface.model
    lm_joint = [model.frames[model.getFrameId(n)].parentJoint for n in surface.body.landmark_frame_names]
    groups = [np.zeros(0, int)] * (model.nq - 7)
    for j in range(2, model.njoints):
        sub = set(model.subtrees[j])
        groups[model.idx_qs[j] - 7] = np.array([k for k, lj in enumerate(lm_joint) if lj in sub], int)
    return groups


def hinge_confidence(surface: BodySurface, confidence: np.ndarray, groups: Optional[list] = None) -> np.ndarray:
    """Per configuration entry q[7:] (35,): mean keypoint confidence of the landmarks carried
    by the hinge's subtree (w_j of eq. 5.8, one value per DoF); 1 where none. ``groups`` =
    :func:`hinge_landmarks` (surface) if already computed."""
    conf = np.asarray(confidence, float)
    check_shape("confidence", conf, (NUM_LANDMARKS,))
    groups = hinge_landmarks(surface) if groups is None else groups
    return np.array([float(np.mean(conf[ks])) if ks.size else 1.0 for ks in groups])


def _project(X_world: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray) -> np.ndarray:
    """Pixels (..., 2) of world points (..., 3) [m] (depth clamped at 1 um)."""
    Xc = X_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    z = np.maximum(Xc[..., 2:3], 1e-6)
    uv = Xc[..., :2] / z
    return uv @ K[:2, :2].T + K[:2, 2]


def _project_jacobian(X_world: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray) -> np.ndarray:
    """d pixels / d world point (..., 2, 3) [px/m] of :func:`_project`."""
    Rcw = T_cam_world[:3, :3]
    Xc = X_world @ Rcw.T + T_cam_world[:3, 3]
    z = np.maximum(Xc[..., 2], 1e-6)
    D = np.zeros(Xc.shape[:-1] + (2, 3))
    D[..., 0, 0] = 1.0 / z
    D[..., 1, 1] = 1.0 / z
    D[..., 0, 2] = -Xc[..., 0] / z ** 2
    D[..., 1, 2] = -Xc[..., 1] / z ** 2
    return np.einsum("ab,...bc,cd->...ad", K[:2, :2], D, Rcw)


# ----------------------------------------------------------------------------- localisation
@dataclass(frozen=True)
class LocalizationParams:
    """Weights of eq. 5.4 (HULC 5.4.1: lambda_2D = 1, lambda_smooth = 0.01, lambda_con = 0.01;
    2D keypoints normalised by the image size), ``scale_bounds`` for h, ``rounds`` of
    correspondence / contact re-estimation, ``confidence_threshold`` below which a keypoint
    is ignored, and the contact hypothesis used between rounds: body points with a
    probability > ``contact_threshold`` under ``candidate`` (:class:`ContactParams`, wide
    distance tolerance since the initial placement is off by the scale-depth error) in the
    first round, tightened geometrically to ``candidate_final`` in the last; per link
    only the points within ``contact_band_m`` of the link's closest point count; points deeper
    than ``candidate_penetration_max_m`` are not contacts. ``support_contacts_only`` = True:
    only points whose closest scene feature faces up (n_z > ``support_normal_min_z``: floor,
    seat, table top) or that are inside the scene enter L_con. With geometric (not learned)
    labels, nearness to a vertical face (a table front) is no evidence of touching it under
    a ~5 cm depth error, and pulling the body onto it biased the depth (measured on the
    benchmark: thighs "on" the table front, root error 64 -> 52 mm, contact F1 0.67 -> 0.73
    with this); penetrating points still push the body out. ``init_scales``: multi-start of the initial placement along the scale-depth
    family (see :meth:`ContactLocalizer._initial_placement`; an addition to HULC, which
    initialises from its own estimate and the learned contacts)."""
    lambda_2d: float = 1.0
    lambda_smooth: float = 0.01
    lambda_con: float = 0.01
    scale_bounds: tuple = (0.75, 1.3)
    rounds: int = 4
    max_evals: int = 50
    confidence_threshold: float = 0.3
    contact_threshold: float = 0.5
    candidate: ContactParams = field(default_factory=lambda: ContactParams(
        distance_sigma_m=0.08, max_distance_m=0.25, normal_min_cos=0.3))
    candidate_final: ContactParams = field(default_factory=lambda: ContactParams(
        distance_sigma_m=0.015, max_distance_m=0.04, normal_min_cos=0.3))
    candidate_penetration_max_m: float = 0.3
    init_scales: tuple = (0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15)
    support_normal_min_z: float = 0.7
    contact_band_m: float = 0.01
    support_contacts_only: bool = True

    def validated(self) -> "LocalizationParams":
        for n in ("lambda_2d", "lambda_con"):
            check_finite_positive(n, getattr(self, n))
        check_number("lambda_smooth", self.lambda_smooth, 0.0)
        if len(self.scale_bounds) != 2:
            raise ParameterError(f"scale_bounds: expected (low, high), got {self.scale_bounds!r}")
        check_number("scale_bounds low", self.scale_bounds[0], 0.0, 1.0, low_open=True, high_open=True)
        check_number("scale_bounds high", self.scale_bounds[1], 1.0, low_open=True)
        check_int("rounds", self.rounds, 1)
        self.candidate.validated()
        return self


@dataclass
class LocalizationFrame:
    """One frame of the window: ``q`` (42,) the pose estimate (root rotation and joints are
    kept; its root translation is the initial guess), ``uv_px`` (33, 2) and ``confidence``
    (33,) the 2D keypoints."""
    q: np.ndarray
    uv_px: np.ndarray
    confidence: np.ndarray

    def validate(self, nq: int) -> None:
        check_shape("q", np.asarray(self.q), (nq,))
        check_shape("uv_px", np.asarray(self.uv_px), (NUM_LANDMARKS, 2))
        check_shape("confidence", np.asarray(self.confidence), (NUM_LANDMARKS,))
        if not np.all(np.isfinite(self.q)):
            raise InputValueError("LocalizationFrame.q must be finite")
        if not 1e-6 <= math.hypot(*np.asarray(self.q, float)[3:7]) < math.inf:
            raise InputValueError("LocalizationFrame.q: expected a non-zero root quaternion q[3:7]")


@dataclass
class LocalizationResult:
    """``root_world_m`` (T, 3) [m] corrected root translations, ``scale`` h (body size relative
    to the model), ``q`` (T, 42) the corrected configurations (root translation replaced; the
    scale is separate), ``cost`` / ``cost_initial`` (eq. 5.4 at the end / at the input),
    ``n_body_contacts`` per frame (|C_bo| of the last round), ``success``, ``message``."""
    root_world_m: np.ndarray
    scale: float
    q: np.ndarray
    cost: float
    cost_initial: float
    n_body_contacts: np.ndarray
    success: bool
    message: str = ""

    @property
    def root_correction_world_m(self) -> np.ndarray:
        return self.root_world_m - self.q_input_root

    q_input_root: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


class ContactLocalizer:
    """Joint root translation / body scale solve of HULC eq. 5.4 over a window of frames."""

    def __init__(self, surface: BodySurface, params: Optional[LocalizationParams] = None) -> None:
        self.surface = surface
        self.params = (params or LocalizationParams()).validated()
        self._att = _Attached(surface)
        P = self.params
        self._cands = []
        for r in range(P.rounds):
            a = r / max(1, P.rounds - 1)
            geo = lambda x0, x1: float(x0 ** (1 - a) * x1 ** a)
            cp = ContactParams(distance_sigma_m=geo(P.candidate.distance_sigma_m, P.candidate_final.distance_sigma_m),
                               max_distance_m=geo(P.candidate.max_distance_m, P.candidate_final.max_distance_m),
                               normal_min_cos=P.candidate_final.normal_min_cos)
            self._cands.append(DenseContactEstimator(surface, cp))

    def _rel(self, frames):
        Q = np.stack([np.asarray(f.q, float) for f in frames])
        R, t = self._att.fk.transforms(Q)
        L, V = self._att.pose(Q, transforms=(R, t))
        root = Q[:, None, :3]
        Nrm = np.einsum("snij,nj->sni", R[:, self.surface.joint_id], self.surface.n_joint)
        return Q, L - root, V - root, Nrm

    def _initial_placement(self, tau: np.ndarray, h: float, Vrel: np.ndarray, T_world_cam, scene: SceneGeometry):
        """Multi-start over the scale-depth family: the body scaled by f about the camera
        centre (tau' = c + f (tau - c), h' = f h) reprojects identically. Of the factors
        ``init_scales`` the one whose sole points are nearest to touching a support surface
        (mean over the window of min_sole |d| where the closest scene feature faces up,
        n_z > ``support_normal_min_z``: people stand or sit with a foot on a support; the
        side faces of a table do not count) is kept. Without it, an initial placement inside a box (a person behind a table seen
        too small) finds contacts on the box's inner faces. Jumps (no support) are not
        helped by it."""
        P = self.params
        c = np.asarray(T_world_cam, float)[:3, 3]
        lo, hi = P.scale_bounds
        sole = self.surface.sole_index
        best = None
        for f in P.init_scales:
            hf = h * f
            if not lo <= hf <= hi:
                continue
            tf = c + f * (tau - c)
            d, n = scene.signed_distance((tf[:, None] + hf * Vrel[:, sole]).reshape(-1, 3))
            g = np.where(n[:, 2] > P.support_normal_min_z, np.abs(d), 1.0).reshape(tau.shape[0], -1)
            gap = float(np.mean(g.min(axis=1)))
            if best is None or gap < best[0] - 1e-9 or (abs(gap - best[0]) <= 1e-9 and abs(f - 1) < abs(best[1] - 1)):
                best = (gap, f, tf, hf)
        return (tau, h) if best is None else (best[2], best[3])

    def contact_sets(self, V_world: np.ndarray, N_world: np.ndarray, scene: SceneGeometry, round_: int = -1):
        """Contact hypothesis of one frame: (C_bo mask (N,), C_en points (P, 3), scene normals
        there (P, 3)) = body points whose candidate probability > threshold, and their closest
        scene surface points."""
        from .scene import BodyPoints
        prob, d, n_s, _ = self._cands[round_].probabilities(BodyPoints(V_world, N_world, V_world.mean(0)), scene)
        prob = np.where(d < -self.params.candidate_penetration_max_m, 0.0, prob)
        m = prob > self.params.contact_threshold
        if self.params.support_contacts_only:
            m &= (n_s[:, 2] > self.params.support_normal_min_z) | (d < 0.0)
        # per link, only its part closest to the scene touches it (a link's other points in
        # the tolerance band, e.g. a foot box above the sole spheres, would bias L_con)
        link = self.surface.point_link
        for i in np.unique(link[m]):
            li = m & (link == i)
            m[li] = d[li] <= d[li].min() + self.params.contact_band_m
        return m, V_world[m] - d[m, None] * n_s[m], n_s[m]

    def solve(self, frames: Sequence[LocalizationFrame], scene: SceneGeometry, K, T_world_cam,
              image_size: tuple, tau_prev: Optional[np.ndarray] = None, scale0: float = 1.0,
              contact_masks: Optional[Sequence[np.ndarray]] = None,
              scale_prior: Optional[tuple] = None, multistart: bool = True,
              fix_scale: bool = False) -> LocalizationResult:
        """Solve eq. 5.4 for the window ``frames`` (all rounds of :meth:`solve_rounds` at once)."""
        rounds = self.solve_rounds(frames, scene, K, T_world_cam, image_size, tau_prev, scale0, contact_masks,
                                   scale_prior, multistart, fix_scale)
        while True:
            try:
                next(rounds)
            except StopIteration as done:
                return done.value

    def solve_rounds(self, frames: Sequence[LocalizationFrame], scene: SceneGeometry, K, T_world_cam,
                     image_size: tuple, tau_prev: Optional[np.ndarray] = None, scale0: float = 1.0,
                     contact_masks: Optional[Sequence[np.ndarray]] = None,
                     scale_prior: Optional[tuple] = None, multistart: bool = True,
                     fix_scale: bool = False):
        """Generator of the solve: each ``next()`` runs one correspondence round (the first one
        also the checks and the initial placement); the last raises StopIteration with the
        :class:`LocalizationResult` as its value (:meth:`solve` runs them all). Lets a caller
        spread a window's cost over frames.

        Solve eq. 5.4 for the window ``frames``; ``tau_prev`` (3,) the root of the frame
        before the window (smoothness to it), ``scale0`` the initial h. ``contact_masks``
        (T of (N,) bool) fix C_bo instead of the geometric hypothesis (e.g. learned labels).
        ``scale_prior`` = (h_prior, weight): adds weight (h - h_prior)^2 (an addition: the
        streaming tracker keeps one h per person across windows). ``multistart``: the initial
        placement search of :meth:`_initial_placement` (off: start from the input).
        ``fix_scale``: h stays ``scale0`` and only the roots are solved (unbounded; the
        tracker's per-frame solve)."""
        P = self.params
        if len(frames) == 0:
            raise InputShapeError("frames: expected at least 1 frame, got 0")
        for f in frames:
            f.validate(self.surface.model.nq)
        K = check_K(K)
        T_cw = invert_transform(check_transform("T_world_cam", T_world_cam))
        W, H = (float(x) for x in image_size)
        if not (W > 0 and H > 0):
            raise ParameterError(f"image_size: expected (width, height) > 0, got {image_size}")
        T = len(frames)
        Q, Lrel, Vrel, Nw = self._rel(frames)
        uv = np.stack([np.asarray(f.uv_px, float) for f in frames])
        w = np.stack([np.asarray(f.confidence, float) for f in frames])
        w = np.where((w >= P.confidence_threshold) & np.all(np.isfinite(uv), axis=-1), w, 0.0)
        uv = np.nan_to_num(uv)
        if np.count_nonzero(w) < MIN_2D_POINTS:
            # nothing to place the person by (the scale and depth come from the 2D term):
            # the input is returned unchanged, not a "solution" pinned to a bound
            cnt = np.zeros(T, int)
            res = LocalizationResult(Q[:, :3].copy(), float(scale0), Q.copy(), math.nan, math.nan, cnt, False,
                                     f"fewer than {MIN_2D_POINTS} usable 2D keypoints in the window")
            res.q_input_root = Q[:, :3].copy()
            return res
        sw2d = np.sqrt(P.lambda_2d * w / NUM_LANDMARKS)[..., None]
        size = np.array([W, H])
        tau0, h0 = (self._initial_placement(Q[:, :3], float(scale0), Vrel, T_world_cam, scene) if multistart
                    else (Q[:, :3], float(scale0)))
        x0 = np.r_[tau0.ravel(), h0]
        lo = np.r_[np.full(3 * T, -np.inf), P.scale_bounds[0]]
        hi = np.r_[np.full(3 * T, np.inf), P.scale_bounds[1]]
        x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
        tp = None if tau_prev is None else np.asarray(tau_prev, float)
        prior = None
        if scale_prior is not None:
            h_p, w_p = (float(x) for x in scale_prior)
            if not (math.isfinite(h_p) and h_p > 0 and math.isfinite(w_p) and w_p >= 0):
                raise ParameterError(f"scale_prior: expected (h > 0, weight >= 0), got {scale_prior}")
            prior = (h_p, math.sqrt(w_p))

        def residual(x, corr):
            tau, h = x[:-1].reshape(T, 3), x[-1]
            X = tau[:, None] + h * Lrel
            r = [((_project(X, K, T_cw) - uv) / size * sw2d).ravel()]
            if P.lambda_smooth > 0:
                ss = math.sqrt(P.lambda_smooth)
                if T > 1:
                    r.append(ss * np.diff(tau, axis=0).ravel())
                if tp is not None:
                    r.append(ss * (tau[0] - tp))
            sc = math.sqrt(P.lambda_con)
            for t, (m, Pm, Nm) in enumerate(corr):
                if m.size:
                    r.append(sc * np.einsum("ni,ni->n", tau[t] + h * Vrel[t, m] - Pm, Nm))
            if prior is not None:
                r.append([prior[1] * (h - prior[0])])
            return np.concatenate(r)

        def correspondences(x, round_):
            tau, h = x[:-1].reshape(T, 3), x[-1]
            out, counts = [], []
            for t in range(T):
                Vw = tau[t] + h * Vrel[t]
                # eq. 5.7: each body contact point to the closest point of the scene surface,
                # linearised point-to-plane (the body may slide along it)
                if contact_masks is not None:
                    idx = np.flatnonzero(np.asarray(contact_masks[t], bool))
                    d, n_s = scene.signed_distance(Vw[idx]) if idx.size else (np.zeros(0), np.zeros((0, 3)))
                    P_en = Vw[idx] - d[:, None] * n_s
                else:
                    m, P_en, n_s = self.contact_sets(Vw, Nw[t], scene, round_)
                    idx = np.flatnonzero(m)
                out.append((idx, P_en, n_s))
                counts.append(idx.size)
            return out, np.array(counts)

        n2d = T * NUM_LANDMARKS * 2

        def jacobian(x, corr):
            tau, h = x[:-1].reshape(T, 3), x[-1]
            J_X = _project_jacobian(tau[:, None] + h * Lrel, K, T_cw) / size[:, None] * sw2d[..., None]  # (T,K,2,3)
            rows = []
            J2 = np.zeros((n2d, 3 * T + 1))
            for t in range(T):
                blk = J_X[t].reshape(-1, 3)
                J2[t * NUM_LANDMARKS * 2:(t + 1) * NUM_LANDMARKS * 2, 3 * t:3 * t + 3] = blk
                J2[t * NUM_LANDMARKS * 2:(t + 1) * NUM_LANDMARKS * 2, -1] = np.einsum(
                    "kad,kd->ka", J_X[t], Lrel[t]).ravel()
            rows.append(J2)
            if P.lambda_smooth > 0:
                ss = math.sqrt(P.lambda_smooth)
                if T > 1:
                    Js = np.zeros((3 * (T - 1), 3 * T + 1))
                    for t in range(T - 1):
                        Js[3 * t:3 * t + 3, 3 * t:3 * t + 3] = -ss * np.eye(3)
                        Js[3 * t:3 * t + 3, 3 * t + 3:3 * t + 6] = ss * np.eye(3)
                    rows.append(Js)
                if tp is not None:
                    Jp = np.zeros((3, 3 * T + 1))
                    Jp[:, :3] = ss * np.eye(3)
                    rows.append(Jp)
            sc = math.sqrt(P.lambda_con)
            for t, (m, Pm, Nm) in enumerate(corr):
                if m.size:
                    Jc = np.zeros((m.size, 3 * T + 1))
                    Jc[:, 3 * t:3 * t + 3] = sc * Nm
                    Jc[:, -1] = sc * np.einsum("ni,ni->n", Vrel[t, m], Nm)
                    rows.append(Jc)
            if prior is not None:
                Jh = np.zeros((1, 3 * T + 1))
                Jh[0, -1] = prior[1]
                rows.append(Jh)
            return np.concatenate(rows)

        corr, counts = correspondences(x0, 0)
        r0 = residual(x0, corr)
        cost0 = float(r0 @ r0)
        x = x0
        ok, msg = True, ""
        for rnd in range(P.rounds):
            if rnd > 0:
                yield
                corr, counts = correspondences(x, rnd)
            try:
                if fix_scale:
                    h_fixed = x[-1:]
                    sol = least_squares(lambda xt, c: residual(np.r_[xt, h_fixed], c), x[:-1],
                                        jac=lambda xt, c: jacobian(np.r_[xt, h_fixed], c)[:, :-1], args=(corr,),
                                        method="lm", x_scale=np.full(3 * T, 0.1), max_nfev=P.max_evals)
                    x = np.r_[sol.x, h_fixed]
                else:
                    sol = least_squares(residual, x, jac=jacobian, args=(corr,), bounds=(lo, hi), method="trf",
                                        x_scale=np.r_[np.full(3 * T, 0.1), 0.05], max_nfev=P.max_evals)
                    x = sol.x
            except (ValueError, np.linalg.LinAlgError) as exc:
                ok, msg = False, f"least squares failed: {exc}"
                break
        r = residual(x, corr)
        tau, h = x[:-1].reshape(T, 3), float(x[-1])
        if not np.all(np.isfinite(x)):
            ok, msg, tau, h = False, "non-finite solution", Q[:, :3], float(scale0)
        Qout = Q.copy()
        Qout[:, :3] = tau
        res = LocalizationResult(tau.copy(), h, Qout, float(r @ r), cost0, counts, ok, msg)
        res.q_input_root = Q[:, :3].copy()
        return res


# ----------------------------------------------------------------------------- collision resolution
@dataclass(frozen=True)
class ResolveParams:
    """Sampling-based collision resolution (HULC 5.3.4 II; values from the thesis where given).

    n_samples = 300 (N_sam; HULC 1000 on a GPU with VPoser samples), elites = 3 (U),
    root_range_m = 0.03, root_rot_range_rad = 0.01 (phi_tau, phi_phi ranges),
    joint_range_rad = 0.26 (naive joint sampling range of Fig. 5.4), max_psi = 4 (psi grows
    by 1 per failed round), gamma_points = 0 (HULC's gamma: samples with more body points
    inside the scene deeper than penetration_tol_m = 0.01 m are rejected; 3 was measured
    worse: 98.9 % non-penetration, 74 mm root error), lambda_sli = 0.05 (eq. 5.9), lambda_data = 1.0 (HULC: 0.1,
    followed by an offline Gaussian smoothing of the sequence; a causal stream has no such
    filter, and with 0.1 the noisy 2D term picks root-rotation samples that move the feet by
    ~1 cm per frame),
    refine_lambda_data = 1.0 (final refinement), refine_penetration_weight = 10.0 (penalty
    on the remaining depth, addition), refine_keep_contact_weight = 1.0 (contact points of
    the previous frame kept on the surface during the refinement, addition), refine_evals = 30, near_margin_m = 0.05 [m] (body
    points farther than the root-sampling reach plus this margin from the scene are not
    evaluated; the margin covers the joint offsets psi (1 - w) 0.26 rad at w ~ 0.8); at most max_test_points = 160 of them (the closest to the scene) take part
    in the hard test and L_con (speed; an approximation when more are near), seed = 0.
    translation_first = True: before sampling, try the refinement of the root translation
    alone; if it passes the hard test it is the result (the smallest change; sampling root
    rotations and joints for a foot 1 cm in the floor makes the stream jitter). Addition.
    Refinement data term: towards ``q_opt``'s root (the smallest correction that removes the
    penetration; HULC refines towards the sample, which in a per-frame stream adds jitter).
    """
    n_samples: int = 300
    elites: int = 3
    root_range_m: float = 0.03
    root_rot_range_rad: float = 0.01
    joint_range_rad: float = 0.26
    max_psi: int = 4
    gamma_points: int = 0
    penetration_tol_m: float = 0.01
    lambda_2d: float = 1.0
    lambda_smooth: float = 0.01
    lambda_con: float = 0.01
    lambda_sli: float = 0.05
    lambda_data: float = 1.0
    refine_lambda_data: float = 1.0
    refine_penetration_weight: float = 10.0
    refine_keep_contact_weight: float = 1.0
    refine_evals: int = 30
    near_margin_m: float = 0.05
    max_test_points: int = 160
    translation_first: bool = True
    seed: int = 0

    def validated(self) -> "ResolveParams":
        for n in ("n_samples", "elites", "max_psi", "refine_evals", "max_test_points"):
            check_int(n, getattr(self, n), 1)
        if self.elites >= self.n_samples:
            raise ParameterError(f"elites: expected < n_samples ({self.n_samples}), got {self.elites}")
        for n in ("root_range_m", "root_rot_range_rad", "joint_range_rad", "penetration_tol_m", "lambda_2d",
                  "lambda_smooth", "lambda_con", "lambda_sli", "lambda_data", "refine_lambda_data",
                  "refine_penetration_weight", "refine_keep_contact_weight", "near_margin_m"):
            check_number(n, getattr(self, n), 0.0)
        check_int("gamma_points", self.gamma_points, 0)
        return self


@dataclass
class ResolveResult:
    """``q`` (42,) resolved pose (same scale), ``inside_before`` / ``inside_after`` body points
    deeper than the tolerance inside the scene, ``max_depth_before_m`` / ``max_depth_after_m``
    [m], ``cost`` (L_sam of the pick), ``psi`` used, ``resolved`` (a sample passed the hard
    test), ``n_evaluated`` samples."""
    q: np.ndarray
    inside_before: int
    inside_after: int
    max_depth_before_m: float
    max_depth_after_m: float
    cost: float
    psi: int
    resolved: bool
    n_evaluated: int


class CollisionResolver:
    """Per-frame sampling + refinement against body-scene penetration (vectorised numpy)."""

    def __init__(self, surface: BodySurface, params: Optional[ResolveParams] = None) -> None:
        self.surface = surface
        self.params = (params or ResolveParams()).validated()
        self._att = _Attached(surface)
        self._rng = np.random.default_rng(self.params.seed)
        model = surface.model
        self._lo = np.asarray(model.lowerPositionLimit[7:], float)
        self._hi = np.asarray(model.upperPositionLimit[7:], float)
        self._hinge_groups = hinge_landmarks(surface)
        # (35, njoints): hinge DoF i moves the points attached to joint j
        self._moves = np.zeros((model.nq - 7, model.njoints), bool)
        for j in range(2, model.njoints):
            self._moves[model.idx_qs[j] - 7, list(model.subtrees[j])] = True

    def _samples(self, centres: np.ndarray, n_each: int, psi: float, jw: np.ndarray,
                 rot: float = 1.0, root=1.0) -> np.ndarray:
        P = self.params
        S = centres.shape[0] * n_each
        Q = np.repeat(centres, n_each, axis=0)
        Q[:, :3] += root * psi * self._rng.uniform(-P.root_range_m, P.root_range_m, (S, 3))
        dphi = rot * psi * self._rng.uniform(-P.root_rot_range_rad, P.root_rot_range_rad, (S, 3))
        Q[:, 3:7] = (Rotation.from_rotvec(dphi) * Rotation.from_quat(Q[:, 3:7])).as_quat()  # world-axes offset
        Q[:, 7:] += psi * (1.0 - jw) * self._rng.uniform(-P.joint_range_rad, P.joint_range_rad, (S, jw.size))
        Q[:, 7:] = np.clip(Q[:, 7:], self._lo, self._hi)
        return Q

    def _score(self, Q, h, scene, uv, w, size, K, T_cw, q_opt, q_prev, cidx, c_prev, lam_data, near=None):
        """L_sam (S,), inside counts (S,), signed distances (S, N) (+inf for points not in
        ``near``: farther from the scene than any sample can move them)."""
        P = self.params
        R, t = self._att.fk.transforms(Q)
        L = self._att.fk.apply(R, t, self._att.lm_joint, self._att.lm_p)
        idx = np.arange(self.surface.num_points) if near is None else near
        V = self._att.fk.apply(R, t, self._att.surf_joint[idx], self._att.surf_p[idx])
        if h != 1.0:
            root = Q[:, None, :3]
            L, V = root + h * (L - root), root + h * (V - root)
        S = Q.shape[0]
        d = np.full((S, self.surface.num_points), np.inf)
        if idx.size:
            d[:, idx] = scene.distance(V.reshape(-1, 3)).reshape(S, idx.size)
        inside = np.count_nonzero(d < -P.penetration_tol_m, axis=1)
        Vc = None
        if cidx.size:
            pos = np.searchsorted(idx, cidx)
            ok = (pos < idx.size) & (idx[np.minimum(pos, idx.size - 1)] == cidx)
            Vc = np.full((S, cidx.size, 3), np.nan)
            Vc[:, ok] = V[:, pos[ok]]
        e2d = ((_project(L, K, T_cw) - uv) / size) ** 2
        cost = P.lambda_2d * np.einsum("skc,k->s", e2d, w) / NUM_LANDMARKS
        if q_prev is not None:
            cost += P.lambda_smooth * np.sum((Q - q_prev) ** 2, axis=1)
        if cidx.size:
            cost += P.lambda_con * np.sum(np.minimum(d[:, cidx], 0.5) ** 2, axis=1)
            if c_prev is not None:
                cost += P.lambda_sli * np.nansum((Vc - c_prev) ** 2, axis=(1, 2))
        cost += lam_data * np.sum((Q - q_opt) ** 2, axis=1)
        return cost, inside, d

    def resolve(self, q_opt, scale: float, scene: SceneGeometry, uv_px, confidence, K, T_world_cam,
                image_size: tuple, contact_mask: Optional[np.ndarray] = None,
                prev_contact_points_world: Optional[np.ndarray] = None,
                q_prev: Optional[np.ndarray] = None, pinned_mask: Optional[np.ndarray] = None) -> ResolveResult:
        """Resolve body-scene penetration of ``q_opt`` (42,) at body scale ``scale``.

        ``contact_mask`` (N,) body contact points (C_bo, for L_con and L_sli),
        ``prev_contact_points_world`` (|C_bo|, 3) their previous positions, ``q_prev`` (42,)
        the previous frame's result (temporal term); 2D keypoints as in the localiser.
        ``pinned_mask`` (N,) body points in static contact: the sampling first varies only
        the joints that do not move them (no root offsets: a planted foot keeps its place and
        its leg's angles; e.g. a hand is moved out of a table), and samples everything only
        if that finds no penetration-free pose (measured: the sampled frames moved planted
        feet by 28 mm horizontally, 14 mm vertically). The first pass still offsets the root
        vertically (the pinned points rest on supports; a foot in the floor is lifted).
        """
        P = self.params
        q_opt = np.asarray(q_opt, float)
        check_shape("q_opt", q_opt, (self.surface.model.nq,))
        uv = np.nan_to_num(np.asarray(uv_px, float))
        check_shape("uv_px", uv, (NUM_LANDMARKS, 2))
        conf = np.asarray(confidence, float)
        check_shape("confidence", conf, (NUM_LANDMARKS,))
        K = check_K(K)
        T_cw = invert_transform(check_transform("T_world_cam", T_world_cam))
        size = np.asarray(image_size, float)
        h = check_finite_positive("scale", scale)
        cmask = np.zeros(self.surface.num_points, bool) if contact_mask is None else np.asarray(contact_mask, bool)
        check_shape("contact_mask", cmask, (self.surface.num_points,))
        cidx = np.flatnonzero(cmask)
        c_prev = None
        if prev_contact_points_world is not None and cidx.size:
            c_prev = np.asarray(prev_contact_points_world, float)
            check_shape("prev_contact_points_world", c_prev, (cidx.size, 3))
        jw = hinge_confidence(self.surface, conf, self._hinge_groups)
        jw_pin = None
        pm = None if pinned_mask is None else np.asarray(pinned_mask, bool)
        if pm is not None:
            check_shape("pinned_mask", pm, (self.surface.num_points,))
        if pm is not None and pm.any():
            jw_pin = np.where(self._moves[:, np.unique(self.surface.joint_id[pm])].any(axis=1), 1.0, jw)
        args = (h, scene, uv, conf, size, K, T_cw, q_opt, q_prev, cidx, c_prev)
        cost0, inside0, d0 = self._score(q_opt[None], *args, P.lambda_data)
        n_eval = 1
        best_q, psi, resolved = q_opt, 0, bool(inside0[0] <= P.gamma_points)
        if not resolved and P.translation_first:
            # cheapest correction first: the root translation alone (no sampling jitter)
            q_t = self._refine(q_opt, args)
            c_t, in_t, _ = self._score(q_t[None], *args, P.lambda_data)
            n_eval += 1
            if in_t[0] <= P.gamma_points:
                best_q, resolved = q_t, True
        # pinned points first: sample only the root-free, unpinned joints; then everything
        # (pinned points rest on supports: the root may still move along the vertical)
        modes = [(jw_pin, 0.0, np.array([0.0, 0.0, 1.0])), (jw, 1.0, np.ones(3))] if jw_pin is not None \
            else [(jw, 1.0, np.ones(3))]
        for jw_m, rot, root in modes:
            if resolved:
                break
            best_q, psi, resolved, n = self._search(q_opt, args, d0[0], h, jw_m, rot, root)
            n_eval += n
        best_q = self._refine(best_q, args)
        cost_f, inside_f, d_f = self._score(best_q[None], *args, P.lambda_data)
        return ResolveResult(best_q, int(inside0[0]), int(inside_f[0]), float(max(0.0, -d0.min())),
                             float(max(0.0, -d_f.min())), float(cost_f[0]), int(psi), resolved, n_eval)

    def _search(self, q_opt, args, d0, h, jw, rot, root):
        """Sampling with growing psi (root translation offsets scaled per axis by ``root`` (3,),
        root rotation by ``rot``, joint weights ``jw``): (best q, psi, resolved, samples
        evaluated)."""
        P = self.params
        n_eval = 0
        for psi in range(1, P.max_psi + 1):
            # only points that a sample can bring into the scene are evaluated: root offsets
            # <= psi * range * sqrt(3), plus joint offsets moving points by <= near_margin_m
            reach = h * (psi * (np.linalg.norm(root) * P.root_range_m + rot * P.root_rot_range_rad * 2.0)) \
                + P.near_margin_m
            near = np.flatnonzero(d0 < reach)
            if near.size > P.max_test_points:  # keep the ones closest to (deepest in) the scene
                near = np.sort(near[np.argsort(d0[near])[: P.max_test_points]])
            Q = self._samples(q_opt[None], P.n_samples, float(psi), jw, rot, root)
            cost, inside, _ = self._score(Q, *args, P.lambda_data, near)
            n_eval += Q.shape[0]
            ok = np.flatnonzero(inside <= P.gamma_points)
            if ok.size == 0:
                continue
            elites = Q[ok[np.argsort(cost[ok])[: P.elites]]]
            Q2 = np.concatenate([elites, self._samples(elites, P.n_samples // P.elites, float(psi), jw, rot, root)])
            cost2, inside2, _ = self._score(Q2, *args, P.lambda_data, near)
            n_eval += Q2.shape[0]
            ok2 = np.flatnonzero(inside2 <= P.gamma_points)
            k = ok2[np.argmin(cost2[ok2])]
            return Q2[k].copy(), psi, True, n_eval
        return q_opt, P.max_psi, False, n_eval

    def _refine(self, q: np.ndarray, args) -> np.ndarray:
        """Short gradient refinement of the root translation (L_sam with lambda_data = 1 towards
        the input root, a penetration penalty on every body point and a term keeping the
        current contact points on the surface, so that e.g. a thigh in a table edge is moved
        out sideways rather than the whole body lifted off the floor)."""
        P = self.params
        h, scene, uv, conf, size, K, T_cw, q_opt, q_prev, cidx, c_prev = args
        L0, V0 = self._att.pose(q[None], h)
        L0, V0 = L0[0], V0[0]
        sw = np.sqrt(P.lambda_2d * conf / NUM_LANDMARKS)[:, None]
        sp = math.sqrt(P.refine_penetration_weight)
        sd = math.sqrt(P.refine_lambda_data)

        off = q_opt[:3] - q[:3]
        sk = math.sqrt(P.refine_keep_contact_weight)
        n_pen = V0.shape[0]

        def res(dx):
            d = scene.distance(V0 + dx)
            r = [(((_project(L0 + dx, K, T_cw) - uv) / size) * sw).ravel(), sd * (dx - off),
                 sk * d[cidx], sp * np.minimum(d + P.penetration_tol_m * 0.5, 0.0)]
            return np.concatenate(r)

        def jac(dx):  # d distance / d translation = the outward scene normal
            d, n_s = scene.signed_distance(V0 + dx)
            J2 = (_project_jacobian(L0 + dx, K, T_cw) / size[:, None] * sw[:, :, None]).reshape(-1, 3)
            pen = (d + P.penetration_tol_m * 0.5 < 0.0)[:, None]
            return np.concatenate([J2, sd * np.eye(3), sk * n_s[cidx], sp * np.where(pen, n_s, 0.0)])

        if not np.any(res(np.zeros(3))[-n_pen:] < 0):
            return q
        # a point-cloud scene's distance jumps where the nearest cloud point changes (3 mm noise):
        # there finite differences over 0.1 mm resolved more points than the normals' gradient
        # (measured on noisy clouds of the benchmark scenes: 828 vs 874 points left inside)
        analytic = scene.cloud_tree is None
        sol = least_squares(res, np.zeros(3), jac=jac if analytic else "2-point", method="trf",
                            max_nfev=P.refine_evals, diff_step=None if analytic else 1e-4)
        out = q.copy()
        if np.all(np.isfinite(sol.x)):
            out[:3] += sol.x
        return out


# ----------------------------------------------------------------------------- streaming tracker
@dataclass(frozen=True)
class TrackerParams:
    """Streaming use of the localiser / resolver (:class:`SceneContactTracker`).

    window = 5 frames (HULC's T = 5) per localisation solve; a solve runs when the window is
    full (stride = window, so its cost is spread over ``window`` frames); the root correction
    (mean over the window of tau_opt - tau_input, [m]) then applies to the following frames
    until the next solve, reached by a linear blend over ``ramp_frames`` = 5 frames (a step
    in the root would look like sliding to the contact estimator). ``scale_history`` = 30 window estimates of h are kept and their
    median is the published scale (one h per person, HULC optimises one h per window); once
    3 windows have been solved, ``scale_prior_weight`` = 0.01 ties each window's h to that
    median (a 1 % scale change then costs as much as a 1 mm contact gap over 10 points...
    in L_opt units: 0.01 * 0.01^2 vs 0.01 * 10 * 0.001^2 * 100), damping window-to-window
    scale (and so depth) noise. ``per_frame_root`` = True: every frame also solves eq. 5.4
    for its own root with h fixed to that median (one frame, smoothness to the previous
    root): the window correction alone lags the input's drift (feet hovered ~3.5 cm).
    ``spread_window_solve`` = False: the window solve runs in the frame that fills the window;
    True: one of its ``LocalizationParams.rounds`` correspondence rounds per frame
    (:meth:`ContactLocalizer.solve_rounds`), the correction arriving rounds - 1 frames later
    (an addition for live cameras: that frame is otherwise the slowest; see docs/scene.md).
    ``link_windows`` = False: no L_smooth term to the root before the window (with it, the
    previous, uncorrected root holds the solution back: a lag of several windows; the
    blend below already keeps the output continuous). ``min_contact_frames`` = 1: windows with fewer frames with body contacts are skipped (no
    scene evidence). ``resolve`` = True runs the collision resolution on every frame.
    ``pin_static`` = True: static-contact pinning (an addition to HULC). Body points in static
    contact with a support (``DenseContacts.static``, scene normal n_z > 0.7) keep the scene
    anchor where the contact began; each frame the root translation (after the localisation,
    before the collision resolution) is shifted by the mean tangential offset of the anchored
    points from their anchors, so that neither the per-frame localisation nor the jitter of
    the input makes a planted foot or a seated thigh slide. Anchors are dropped when the
    point leaves static contact, and all are re-set when the offset would exceed
    ``pin_max_offset_m`` = 0.1 m (a lost anchor must not hold the body away from the 2D
    evidence); without anchors the offset decays to 0 over ``ramp_frames``. Anchors move with
    a window correction that changes by more than ``pin_follow_correction_m`` = 0.05 m (a
    relocalisation, e.g. the first scale/depth fix; smaller window-to-window changes are the
    localiser's noise and are held) and creep towards the estimate's contact points at
    ``pin_creep_rate_hz`` (default 0: measured 1 /s made the bench's slide error 11.6 -> 14.4 mm
    and F1 0.86 -> 0.79; following every window correction: 13.8 mm).
    ``max_gap_s`` = 0.5 s (the kinematic fit's): a frame more than this after the previous one
    (the person out of view, then back, perhaps elsewhere) starts the per-frame state afresh:
    no smoothing to the root from before the gap, no contact anchors or previous contacts,
    the partial window dropped; the person's scale and window correction stay (as for a
    camera move, :meth:`SceneContactTracker.restart_window`).
    """
    window: int = 5
    scale_history: int = 30
    min_contact_frames: int = 1
    ramp_frames: int = 5
    link_windows: bool = False
    scale_prior_weight: float = 0.01
    per_frame_root: bool = True
    spread_window_solve: bool = False
    resolve: bool = True
    pin_static: bool = True
    pin_max_offset_m: float = 0.1
    pin_creep_rate_hz: float = 0.0
    pin_follow_correction_m: float = 0.05
    pin_support_normal_min_z: float = 0.7
    max_gap_s: float = 0.5

    def validated(self) -> "TrackerParams":
        for n in ("window", "scale_history", "min_contact_frames", "ramp_frames"):
            check_int(n, getattr(self, n), 1)
        check_finite_positive("pin_max_offset_m", self.pin_max_offset_m)
        check_number("pin_follow_correction_m", self.pin_follow_correction_m, 0.0)
        check_number("pin_creep_rate_hz", self.pin_creep_rate_hz, 0.0)
        check_finite_positive("max_gap_s", self.max_gap_s)
        return self


@dataclass
class SceneFrameResult:
    """Output of :meth:`SceneContactTracker.step` for one frame.

    ``q`` (42,) corrected configuration (root translation corrected; collision-resolved);
    ``scale`` h (the body is ``scale`` x the model, about the root); ``root_correction_world_m``
    (3,) [m] = q[:3] - input root; ``contacts`` (:class:`~mocap_nodes.core.scene.DenseContacts`
    at ``q``/``scale``); ``resolve`` (:class:`ResolveResult` or None); ``localized`` True on
    frames where a window solve ran; ``extra_contacts`` (list of ExtraContact, non-foot).
    """
    stamp_s: float
    q_input: np.ndarray
    q: np.ndarray
    scale: float
    root_correction_world_m: np.ndarray
    contacts: object
    resolve: Optional[ResolveResult]
    localized: bool
    extra_contacts: list


class SceneContactTracker:
    """Per-person streaming HULC stage: localisation (windows), collision resolution and dense
    contacts against a static scene. ``set_scene`` swaps the scene (indexing is done by
    :class:`SceneGeometry` once per scene). Not thread-safe; one instance per person."""

    def __init__(self, surface: BodySurface, scene: SceneGeometry, contact_params: Optional[ContactParams] = None,
                 localization_params: Optional[LocalizationParams] = None,
                 resolve_params: Optional[ResolveParams] = None, params: Optional[TrackerParams] = None) -> None:
        from .scene import DenseContactEstimator as _DCE
        self.surface = surface
        self.params = (params or TrackerParams()).validated()
        self.localizer = ContactLocalizer(surface, localization_params)
        self.resolver = CollisionResolver(surface, resolve_params)
        self.estimator = _DCE(surface, contact_params)
        self.scene = scene
        self.gaps = 0  # frames that came after a gap longer than params.max_gap_s
        self.reset()

    def set_scene(self, scene: SceneGeometry) -> None:
        self.scene = scene

    def reset(self) -> None:
        self.restart_frame_state()
        self._pending = None  # (solve_rounds generator, the window's input roots (T, 3)) being solved
        self._corr = np.zeros(3)
        self._corr_from = np.zeros(3)
        self._corr_to = np.zeros(3)
        self._ramp = self.params.ramp_frames
        self._scales: list = []
        self._stamp_prev: Optional[float] = None

    def restart_frame_state(self) -> None:
        """Forget what ties the next frame to the previous ones (partial window, root
        smoothing, contact anchors, previous contacts, the dense contacts' history), not the
        person's scale and correction: after a gap (``max_gap_s``, done in :meth:`step`) or
        when the keypoints jumped to another person under the id (the kinematic fit's
        ``FitResult.jumped``)."""
        self.estimator.reset()
        self._buf: list = []
        self._q_prev: Optional[np.ndarray] = None
        self._c_prev: Optional[np.ndarray] = None
        self._c_mask_prev: Optional[np.ndarray] = None
        self._last_root: Optional[np.ndarray] = None
        self._anchor_idx = np.zeros(0, int)      # pinned body points
        self._anchor_x = np.zeros((0, 3))        # their scene anchors [m, world]
        self._anchor_n = np.zeros((0, 3))        # scene normals there
        self._pin = np.zeros(3)                  # current pin offset of the root [m]

    def restart_window(self) -> None:
        """Drop the frames collected for the next localisation window (e.g. the camera moved:
        a window is solved with one camera pose). The person's scale, root correction and
        contact anchors (all in the world frame) are kept, and so is a window already being
        solved (``spread_window_solve``; its frames share one camera pose)."""
        self._buf = []

    @property
    def window_frames(self) -> int:
        """Frames collected for the next localisation window."""
        return len(self._buf)

    @property
    def scale(self) -> float:
        return float(np.median(self._scales)) if self._scales else 1.0

    @property
    def root_correction_world_m(self) -> np.ndarray:
        return self._corr.copy()

    def step(self, q, uv_px, confidence, K, T_world_cam, image_size: tuple, stamp_s: float) -> SceneFrameResult:
        """One frame: ``q`` (42,) the kinematic pose (world; root quaternion x, y, z, w, any
        non-zero norm), ``uv_px`` (33, 2) [px] and ``confidence`` (33,) the keypoints, ``K``
        (3, 3) the intrinsics, ``T_world_cam`` (4, 4) world <- camera optical, ``image_size``
        (width, height) [px], ``stamp_s`` [s]. Every ``params.window`` frames a localisation
        window is solved (root correction and scale); each frame is collision-resolved and its
        dense contacts updated. InputShapeError / InputValueError for malformed input."""
        from .scene import extra_contact_points
        q = np.asarray(q, float)
        check_shape("q", q, (self.surface.model.nq,))
        if not np.all(np.isfinite(q)):
            raise InputValueError("q must be finite")
        norm = math.hypot(*q[3:7])  # no overflow for huge components
        if not norm >= 1e-6:
            raise InputValueError(f"q: expected a non-zero root quaternion q[3:7], got {q[3:7]}")
        q = q.copy()
        q[3:7] /= norm
        uv = np.asarray(uv_px, float)
        conf = np.asarray(confidence, float)
        frame = LocalizationFrame(q, uv, conf)
        frame.validate(self.surface.model.nq)
        if self._stamp_prev is not None and float(stamp_s) - self._stamp_prev > self.params.max_gap_s:
            self.restart_frame_state()  # back after a gap: nothing ties this frame to the last
            self.gaps += 1
        self._buf.append(frame)
        localized = self._advance_window() if self._pending is not None else False
        if len(self._buf) >= self.params.window:
            while self._pending is not None:  # a window still being solved (rounds > window) ends first
                localized = self._advance_window() or localized
            frames = [LocalizationFrame(self._shift(f.q), f.uv_px, f.confidence) for f in self._buf]
            rounds = self.localizer.solve_rounds(frames, self.scene, K, T_world_cam, image_size,
                                                 tau_prev=self._last_root if self.params.link_windows else None,
                                                 scale0=self.scale,
                                                 scale_prior=((self.scale, self.params.scale_prior_weight)
                                                              if len(self._scales) >= 3 else None))
            self._pending = (rounds, np.stack([f.q[:3] for f in self._buf]))
            self._buf = []
            localized = self._advance_window() or localized
            while self._pending is not None and not self.params.spread_window_solve:
                localized = self._advance_window() or localized
        if self._ramp < self.params.ramp_frames:  # blend to the new correction (no root jumps)
            self._ramp += 1
            a = self._ramp / self.params.ramp_frames
            corr = (1 - a) * self._corr_from + a * self._corr_to
            if np.linalg.norm(self._corr_to - self._corr_from) > self.params.pin_follow_correction_m:
                self._anchor_x = self._anchor_x + (corr - self._corr)  # a relocalisation moves the anchors
            self._corr = corr
        qc = self._shift(q)
        h = self.scale
        if self.params.per_frame_root and self._scales:
            # per-frame root with the person's scale fixed (window corrections lag the input's
            # drift by up to two windows): one-frame eq. 5.4, smooth to the previous root
            res1 = self.localizer.solve([LocalizationFrame(qc, uv, conf)], self.scene, K, T_world_cam, image_size,
                                        tau_prev=self._last_root, scale0=h, multistart=False, fix_scale=True)
            if res1.success and res1.n_body_contacts[0] > 0:
                qc = res1.q[0]
        if self.params.pin_static:
            if self._anchor_idx.size and self._stamp_prev is not None and stamp_s > self._stamp_prev:
                # anchors creep towards where the current estimate puts their points
                a = 1.0 - math.exp(-self.params.pin_creep_rate_hz * (stamp_s - self._stamp_prev))
                self._anchor_x += a * (self.surface.pose(qc, h).points_world_m[self._anchor_idx] + self._pin
                                       - self._anchor_x)
            qc = self._pinned(qc, h)
        self._stamp_prev = float(stamp_s)
        rr = None
        if self.params.resolve:
            cm = self._c_mask_prev
            rr = self.resolver.resolve(qc, h, self.scene, uv, conf, K, T_world_cam, image_size,
                                       contact_mask=cm, prev_contact_points_world=self._c_prev,
                                       q_prev=self._q_prev, pinned_mask=self._pinned_mask())
            qc = rr.q
            if self.params.pin_static and self._anchor_idx.size:
                # the resolution's root / joint changes must not make the anchors slide either
                qc = self._pinned(qc, h)
        bp = self.surface.pose(qc, h)
        dc = self.estimator.update(bp, self.scene, stamp_s)
        if self.params.pin_static:
            self._update_anchors(dc)
        self._c_mask_prev = dc.contact.copy()
        self._c_prev = bp.points_world_m[dc.contact].copy()
        self._q_prev = qc.copy()
        self._last_root = qc[:3].copy()
        extra = extra_contact_points(self.surface, dc, qc, scale=h)
        return SceneFrameResult(float(stamp_s), q.copy(), qc, h, qc[:3] - q[:3], dc, rr, localized, extra)

    def _advance_window(self) -> bool:
        """One round of the pending window solve; at its end the new correction and scale are
        taken (True) if the solve succeeded with enough contact frames."""
        rounds, input_roots = self._pending
        self._pending = None  # finished, or failed (e.g. a malformed K: the error goes to the caller once)
        try:
            next(rounds)
        except StopIteration as done:
            res = done.value
        else:
            self._pending = (rounds, input_roots)
            return False
        if not (res.success and np.count_nonzero(res.n_body_contacts) >= self.params.min_contact_frames):
            return False
        self._corr_from = self._corr.copy()
        self._corr_to = np.mean(res.root_world_m - input_roots, axis=0)
        self._ramp = 0
        self._scales = (self._scales + [res.scale])[-self.params.scale_history:]
        return True

    def _pinned(self, q: np.ndarray, h: float) -> np.ndarray:
        """``q`` with its root shifted by the mean tangential offset of the anchored points."""
        P = self.params
        out = np.array(q, float)
        if self._anchor_idx.size:
            X = self.surface.pose(out, h).points_world_m[self._anchor_idx]
            e = self._anchor_x - X
            e -= np.einsum("ni,ni->n", e, self._anchor_n)[:, None] * self._anchor_n
            off = e.mean(axis=0)
            if np.linalg.norm(off) > P.pin_max_offset_m:
                self._anchor_idx = np.zeros(0, int)  # re-anchor from this frame on
                self._anchor_x, self._anchor_n = np.zeros((0, 3)), np.zeros((0, 3))
                off = np.zeros(3)
            self._pin = off
        else:
            self._pin = self._pin * (1.0 - 1.0 / P.ramp_frames)
        out[:3] += self._pin
        return out

    def _pinned_mask(self) -> Optional[np.ndarray]:
        if not (self.params.pin_static and self._anchor_idx.size):
            return None
        m = np.zeros(self.surface.num_points, bool)
        m[self._anchor_idx] = True
        return m

    def _update_anchors(self, dc) -> None:
        """Keep the anchors of points still in static support contact, anchor new ones where
        they are now."""
        st = dc.static if dc.static is not None else np.zeros_like(dc.contact)
        idx = np.flatnonzero(st & (dc.scene_normal_world[:, 2] > self.params.pin_support_normal_min_z))
        keep = np.isin(self._anchor_idx, idx)
        ax, an, ai = self._anchor_x[keep], self._anchor_n[keep], self._anchor_idx[keep]
        new = idx[~np.isin(idx, ai)]
        self._anchor_idx = np.r_[ai, new].astype(int)
        self._anchor_x = np.r_[ax, dc.points.points_world_m[new]]
        self._anchor_n = np.r_[an, dc.scene_normal_world[new]]

    def _shift(self, q: np.ndarray) -> np.ndarray:
        out = np.array(q, float)
        out[:3] += self._corr
        return out
