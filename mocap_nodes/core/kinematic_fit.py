"""Stage I: kinematic skeleton fit (dissertation Sec. 3.4.1, after VNect, Mehta et al. 2017).

Per frame, the model configuration ``q`` (pinocchio free flyer, world frame) minimises

    E = E_IK + E_proj + E_smooth + E_depth  (+ small joint regularisers)      (eq. 3.3)

* ``E_IK``  (3D data term): sum_i w_i || A ((p_i(q) - pbar(q)) - s R_world_cam (x_i - xbar)) ||^2
  where ``p_i`` are the model landmark frames [m, world], ``x_i`` the input landmarks [m,
  camera axes], ``w_i = w_ik c_i rho_i`` (confidence ``c_i``, Huber weight ``rho_i``), and
  ``pbar``, ``xbar`` the ``w``-weighted centroids of the usable landmarks: comparing shapes
  about their common weighted centroid instead of about the (noisy, sometimes dropped) hips
  makes the term independent of where the input was centred. ``s`` is the calibrated input
  scale (see below) and ``A = diag(1, 1, sqrt(ik_depth_weight)) R_cam_world`` can
  down-weight the residual along the optical axis, where monocular 3D is least reliable
  ("jitter especially notable along the depth dimension", Sec. 3.1). Default 1 (isotropic):
  on the benchmark data down-weighting depth made both MPJPE and the root error worse.
* ``E_proj`` (2D term): sum_i w_proj c_i rho|| (d_ref / f) (pi(K, T_cam_world p_i(q)) - u_i) ||^2
  with ``u_i`` [px]. Pixel residuals are expressed in metres at the subject's depth
  (``d_ref`` = root depth of the warm start, ``f`` = fx, fy) so that ``w_proj`` and ``w_ik``
  are comparable and independent of camera resolution. ``h(q)`` below is the model root
  (hip midpoint).
* ``E_smooth``: w_smooth || h(q) - h_pred ||^2 [m^2], the root acceleration written as the
  deviation from the constant-velocity prediction of the last two fitted roots
  (h_pred = h_1 + (h_1 - h_2) dt / dt_prev).
* ``E_depth``: w_depth ( e_z . (h(q) - h_1) )^2 [m^2], the root's depth variation along the
  camera optical axis ``e_z`` (the direction monocular estimates are worst in).
* ``E_floor`` (addition; used when contact flags are passed to :meth:`KinematicFitter.fit`
  and ``w_floor`` > 0): w_floor sum_j h_j(q)^2 [m^2] over the sole contact points
  Stage II flags and whose landmark (heel / foot index) is confident (``floor_min_confidence``)
  and inside the image (an unseen foot is not constrained), h_j = height above the floor (world z): a foot in contact is on
  the floor.
  Monocular depth ambiguity otherwise lets the fit bend hips and knees towards the camera
  with the feet hovering centimetres above the floor, which the physics stage cannot stand on.
* regularisers: w_joint_prev || theta - theta_prev ||^2 + w_joint_rest || theta ||^2 [rad^2]
  on the 35 joint angles (keeps weakly observed DoF, e.g. forearm pronation, stable).

``rho`` is a Huber re-weighting (IRLS weights computed once per frame from the warm start,
then fixed so Levenberg-Marquardt sees a consistent least-squares cost). The dissertation
gives no numerical weights for eq. 3.3; the defaults below are documented choices, tuned on
the synthetic benchmark data (docs/kinematic_fit.md).

Solver: Levenberg-Marquardt on the tangent space. Each iteration runs one
``pinocchio.computeJointJacobians`` and takes the 33 landmark Jacobians (world axes, equal to
the frames' ``LOCAL_WORLD_ALIGNED`` ones) in one batch from the world joint Jacobian and the
landmarks' parent-joint placements; the 2D Jacobian follows by the chain rule through
the pinhole projection. Steps are applied with ``pinocchio.integrate`` and projected onto the
joint limits (box projection, with the projected-Newton active set of Bertsekas 1982: joints
at a limit whose descent direction points outwards are held for that step, so the other DoF
still get a correct Newton step); a step is accepted only if the cost decreases (else the
damping grows). Warm-started from the previous frame; ``iterations`` (2) per frame.
If the warm-started result reprojects worse than ``reinit_reproj_px`` or its 3D shape error
exceeds ``reinit_ik_m``, a fresh initialisation is tried in the same frame and the lower cost
kept (tracking recovery).

First frame (and re-initialisation): root orientation from the hip and shoulder landmarks,
root position from the naive reprojection least squares
(:func:`mocap_nodes.core.camera.solve_root_translation`), joints neutral, then
``first_frame_iterations`` LM iterations in 3 rounds (Huber weights recomputed between
rounds; the first two rounds use an isotropic E_IK, which pulls the neutral start into the
right basin faster when ``ik_depth_weight`` < 1).

Scale: the model's bone lengths are metric, fixed by the subject height (``build_body``,
de Leva proportions): "knowing the metric height of the human determines the scale factor"
(Sec. 3.4.1). The 3D input carries a monocular scale error; the input scale ``s`` is
calibrated over the first ``calibration_frames`` valid frames and then fixed. The first
frame uses the median bone-length ratio (model / observed) over 10 bones (upper arms,
forearms, thighs, shanks, shoulder and hip width); every fitted calibration frame then adds
a sample: the confidence-weighted least-squares ratio of the fitted model's to the input's
centroid-centred landmarks in their image-plane (camera x, y) components (pinned by the 2D
term and the metric model, and the least noisy 3D components); ``s`` = the median of the
samples. On the benchmark data the calibrated scale ends 0-4 % below the true one (the
bone-length ratio alone: 2-8 % below, as noise inflates observed lengths).
Per-bone ratios of the 3D input are reported (``Calibration.bone_ratio``). With
``calibrate_bone_lengths`` the body's proportions are measured in the image over the first
``bone_calibration_frames`` (:meth:`KinematicFitter._sample_bones`) and reported as
``Calibration.proportions``; the pipeline then rebuilds the body with them
(docs/kinematic_fit.md, "Bone lengths").

Output filtering: One Euro filter (:class:`mocap_nodes.core.filters.OneEuroFilter`) on
[root position, root quaternion (sign-continuous, renormalised), 35 joint angles], the
result re-projected onto the joint limits; ``qd`` is the pinocchio tangent velocity
``-difference(q, q_prev) / dt`` of the filtered result (the velocity at ``q``, in the tangent
space of ``q``, as ``physics.finite_difference_velocity``).

No ROS import (core module).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv as _dposv
from transforms3d.quaternions import mat2quat

from .body_model import PROPORTION_BOUNDS, PROPORTION_SEGMENTS, BodyModel
from .camera import check_K, check_transform, skew, solve_root_translation
from .errors import (InputShapeError, InputValueError, MocapError, ParameterError,
                     StampError, check_bool, check_int, check_number)
from .filters import OneEuroFilter, root_jumped
from .landmarks import BLAZEPOSE_NAMES, NUM_LANDMARKS, SOLE_LANDMARKS, SOLE_MIN_CONFIDENCE, sole_points_observed
from .types import CameraIntrinsics, PersonKeypoints

__all__ = ["FitParams", "FitResult", "Calibration", "KinematicFitter", "CALIBRATION_BONES", "PROPORTION_BONES"]

_L_HIP = BLAZEPOSE_NAMES.index("left_hip")
# landmark that shows each sole contact point (l_heel, l_forefoot, r_heel, r_forefoot)
_CONTACT_LANDMARKS = np.array(SOLE_LANDMARKS)
_R_HIP = BLAZEPOSE_NAMES.index("right_hip")
_L_SH = BLAZEPOSE_NAMES.index("left_shoulder")
_R_SH = BLAZEPOSE_NAMES.index("right_shoulder")


def _bone(a: str, b: str) -> tuple[int, int]:
    return BLAZEPOSE_NAMES.index(a), BLAZEPOSE_NAMES.index(b)


#: Landmark pairs with a fixed distance on the model, used for the input-scale calibration.
CALIBRATION_BONES: tuple[tuple[int, int], ...] = tuple(
    [_bone(f"{s}_{a}", f"{s}_{b}") for s in ("left", "right")
     for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"))]
    + [_bone("left_shoulder", "right_shoulder"), _bone("left_hip", "right_hip")])


def _ends(a: tuple, b: tuple) -> tuple[tuple[int, ...], tuple[int, ...]]:
    return tuple(BLAZEPOSE_NAMES.index(n) for n in a), tuple(BLAZEPOSE_NAMES.index(n) for n in b)


#: The landmark distances that measure each body-model proportion segment
#: (:data:`mocap_nodes.core.body_model.PROPORTION_SEGMENTS`); a bone end is the mean of its
#: landmarks (the trunk runs from the hip midpoint to the shoulder midpoint).
PROPORTION_BONES: dict[str, tuple] = {
    "upper_arm": tuple(_ends((f"{s}_shoulder",), (f"{s}_elbow",)) for s in ("left", "right")),
    "forearm": tuple(_ends((f"{s}_elbow",), (f"{s}_wrist",)) for s in ("left", "right")),
    "thigh": tuple(_ends((f"{s}_hip",), (f"{s}_knee",)) for s in ("left", "right")),
    "shank": tuple(_ends((f"{s}_knee",), (f"{s}_ankle",)) for s in ("left", "right")),
    "shoulder_width": (_ends(("left_shoulder",), ("right_shoulder",)),),
    "hip_width": (_ends(("left_hip",), ("right_hip",)),),
    "trunk": (_ends(("left_hip", "right_hip"), ("left_shoulder", "right_shoulder")),),
}


@dataclass
class FitParams:
    """Parameters of :class:`KinematicFitter` (weights are dimensionless multipliers of the
    residuals described in the module docstring, all in metres or radians).

    Energy weights (eq. 3.3; the dissertation gives none, these are documented choices):
      w_ik: 3D landmark term, per landmark and confidence.
      ik_depth_weight: relative weight of the E_IK residual component along the camera
        optical axis (1 = isotropic, the default).
      w_proj: 2D reprojection term (pixel residual scaled to metres at the subject depth).
      w_smooth: root acceleration term (deviation from the constant-velocity prediction).
      w_depth: root depth-variation term along the optical axis.
      w_joint_prev / w_joint_rest: joint-angle regularisers towards the previous frame / zero.
      w_floor: E_floor, flagged sole contact points onto the floor (0 = off, the thesis).
        Default 10 (bench physics 12-record subset, 2026-12-17, one_euro output / physics:
        0: MPJPE 48.8 / 62.7 mm, root error 67.3 / 66.7 mm, foot sliding 11.1 / 9.9 mm;
        1: 47.1 / 62.5, 49.4 / 49.0, 10.6 / 5.5; 10: 45.5 / 67.7, 39.7 / 40.9, 10.3 / 3.5
        with the thesis physics gains).
      floor_min_confidence: E_floor applies to a flagged sole point only if its landmark
        (heel / foot index) has at least this confidence and lies inside the image (with
        CameraIntrinsics): feet BlazePose guesses outside an upper-body view (confidence
        0.1-0.4) are not pulled to the floor (on the e2e graph that cost 5-20 % dropped
        physics frames); the benchmark's visible feet are >= 0.5 on 91 % of frames. The
        pipeline uses the same test for whether a foot is observed at all
        (:func:`mocap_nodes.core.landmarks.sole_points_observed`; PersonState.feet_observed).
    Robustness:
      huber_ik_m [m], huber_proj_px [px]: Huber thresholds of the per-landmark residual norms.
      confidence_threshold: landmarks with confidence below it are ignored (weights = c above).
      min_landmarks: fewer usable landmarks -> the frame is invalid (previous state held).
      reinit_reproj_px [px], reinit_ik_m [m]: if the warm-started fit ends above this mean
        reprojection error or mean 3D shape error (typical values on the benchmark: 2-4 px,
        4-6 cm), a fresh initialisation is tried in the same frame and the lower cost kept
        (e.g. a person who turned around, or a wrong first-frame basin).
      max_valid_reproj_px [px]: fits above this mean reprojection error are reported invalid.
      max_gap_s [s]: after a longer gap since the last valid fit, the root priors (E_smooth,
        E_depth) are dropped and the output filter restarts (the warm start is kept, with
        the re-initialisation check as the fallback).
      jump_distance_m [m], jump_speed_mps [m/s]: a fitted root farther than jump_distance_m from
        where the last two fits' velocity puts it (after a single fit: farther than
        max(jump_distance_m, jump_speed_mps x dt) from it; 12 m/s, a sprinter's top speed) is a
        jump, not a motion (another person under this id after a tracker's id swap, a track
        re-attached elsewhere; a run at any speed is no jump; the benchmark's monocular root
        moves at most 8 cm per frame): the frame is fitted afresh without the root priors and
        the output filter restarts there (``FitResult.jumped``), so the output follows at once
        instead of sliding over several frames between two persons. None = off.
    Solver:
      iterations: LM iterations per frame when warm-started; first_frame_iterations on
        (re-)initialisation; lm_damping: initial LM damping lambda (relative to diag(H));
        tolerance: stop when the relative cost decrease is below it.
      respect_joint_limits: project every step onto the model's joint limits (projected
        Newton); False leaves the joints unbounded (for diagnostics).
    Scale calibration:
      calibration_frames: number of valid frames the input scale is estimated over.
      input_scale: if set, a fixed input scale (no calibration).
      scale_bounds: accepted range of the calibrated scale (clipped).
      calibrate_bone_lengths: also estimate the body's proportions (``Calibration.proportions``,
        per :data:`PROPORTION_BONES` segment) over the first ``bone_calibration_frames``; the
        pipeline then rebuilds the person's body with them (stature still the subject height).
        Off by default: the benchmark cannot measure a real network's landmark placement
        (docs/kinematic_fit.md, "Bone lengths", ``make bench-bones``).
      bone_ratio_bounds: accepted range of a calibrated proportion factor (clipped).
      bone_calibration_frames: number of valid frames the proportions are estimated over.
      bone_min_samples: fewer usable samples of a segment leave its factor at 1.
      bone_segments: the segments calibrated (default all of
        :data:`~mocap_nodes.core.body_model.PROPORTION_SEGMENTS`); the others keep factor 1,
        e.g. leave out thigh, hip_width and trunk where the keypoint model's hip landmarks
        sit away from the hip joint centres.
    Output filter (One Euro, Casiez 2012):
      filter_enabled: One Euro filter on the fitted configuration (False = the raw fit).
      one_euro_min_cutoff_hz [Hz], one_euro_beta [s/m or s/rad], one_euro_d_cutoff_hz [Hz]:
        the filter's minimum cut-off, speed coefficient and cut-off of its derivative.
    """
    w_ik: float = 1.0
    ik_depth_weight: float = 1.0
    w_proj: float = 4.0
    w_smooth: float = 1.0
    w_depth: float = 0.3
    w_joint_prev: float = 1e-4
    w_joint_rest: float = 1e-5
    w_floor: float = 10.0
    floor_min_confidence: float = SOLE_MIN_CONFIDENCE
    huber_ik_m: float = 0.15
    huber_proj_px: float = 25.0
    confidence_threshold: float = 0.3
    min_landmarks: int = 8
    reinit_reproj_px: float = 30.0
    reinit_ik_m: float = 0.15
    max_valid_reproj_px: float = 80.0
    iterations: int = 2
    first_frame_iterations: int = 40
    lm_damping: float = 1e-2
    tolerance: float = 1e-6
    respect_joint_limits: bool = True
    max_gap_s: float = 0.5
    jump_distance_m: Optional[float] = 0.3
    jump_speed_mps: float = 12.0
    calibration_frames: int = 30
    input_scale: Optional[float] = None
    scale_bounds: tuple = (0.5, 2.0)
    calibrate_bone_lengths: bool = False
    bone_ratio_bounds: tuple = (0.85, 1.18)
    bone_min_samples: int = 8
    bone_calibration_frames: int = 60
    bone_segments: tuple = PROPORTION_SEGMENTS
    filter_enabled: bool = True
    one_euro_min_cutoff_hz: float = 2.0
    one_euro_beta: float = 0.5
    one_euro_d_cutoff_hz: float = 1.0

    def validated(self) -> "FitParams":
        """Return self after checking every value; raises :class:`ParameterError`."""
        nonneg = ("w_smooth", "w_depth", "w_joint_prev", "w_joint_rest", "tolerance", "w_floor",
                  "floor_min_confidence")
        pos = ("w_ik", "ik_depth_weight", "w_proj", "max_gap_s", "reinit_ik_m", "huber_ik_m", "huber_proj_px", "reinit_reproj_px",
               "max_valid_reproj_px", "lm_damping", "one_euro_min_cutoff_hz",
               "one_euro_d_cutoff_hz", "jump_speed_mps")
        for name in nonneg + pos + ("one_euro_beta",):
            check_number(name, getattr(self, name), 0.0, low_open=name in pos)
        check_number("confidence_threshold", self.confidence_threshold, 0.0, 1.0, high_open=True)
        if self.jump_distance_m is not None:
            check_number("jump_distance_m", self.jump_distance_m, 0.0, low_open=True)
        for name, lo in (("iterations", 1), ("first_frame_iterations", 1),
                         ("calibration_frames", 1), ("min_landmarks", 4), ("bone_min_samples", 1),
                         ("bone_calibration_frames", 1)):
            check_int(name, getattr(self, name), lo)
        lo_s, hi_s = _pair("scale_bounds", self.scale_bounds)
        if not (0.0 < lo_s < hi_s and math.isfinite(hi_s)):
            raise ParameterError(f"scale_bounds: expected 0 < low < high, got {self.scale_bounds}")
        lo_b, hi_b = _pair("bone_ratio_bounds", self.bone_ratio_bounds)
        if not (PROPORTION_BOUNDS[0] <= lo_b <= 1.0 <= hi_b <= PROPORTION_BOUNDS[1]):
            raise ParameterError(f"bone_ratio_bounds: expected low <= 1 <= high within {PROPORTION_BOUNDS}, "
                                 f"got {self.bone_ratio_bounds}")
        segs = self.bone_segments
        if (isinstance(segs, str) or not all(isinstance(x, str) for x in segs)
                or not set(segs) <= set(PROPORTION_SEGMENTS)):
            raise ParameterError(f"bone_segments: expected names among {PROPORTION_SEGMENTS}, got {segs!r}")
        check_bool("calibrate_bone_lengths", self.calibrate_bone_lengths)
        if self.input_scale is not None:
            s = float(self.input_scale)
            if not (math.isfinite(s) and s > 0.0):
                raise ParameterError(f"input_scale: expected None or > 0, got {self.input_scale}")
        return self


def _pair(name: str, value) -> tuple[float, float]:
    """``value`` as two finite-or-not floats (low, high); ParameterError otherwise."""
    try:
        lo, hi = (float(x) for x in value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name}: expected two numbers (low, high), got {value!r}") from exc
    return lo, hi


@dataclass
class Calibration:
    """Input-scale calibration state: ``scale`` multiplies the 3D input [m/m] (the running
    median of the samples until ``done``);
    ``bone_ratio`` = observed / model bone length after scaling (per CALIBRATION_BONES name,
    of the last calibration frame, diagnostic only); ``frames_used``; ``done`` once fixed;
    ``proportions`` (with ``FitParams.calibrate_bone_lengths``, after
    ``bone_calibration_frames`` fitted frames; fixed then): {segment: factor} relative to the
    fitted body's proportions, ``bone_samples`` {segment: samples used}."""
    scale: float = 1.0
    frames_used: int = 0
    done: bool = False
    bone_ratio: dict = field(default_factory=dict)
    proportions: Optional[dict] = None
    bone_samples: dict = field(default_factory=dict)


@dataclass
class FitResult:
    """Result of one :meth:`KinematicFitter.fit` call.

    q (42,): filtered configuration, world frame (pinocchio free flyer: xyz [m],
      quaternion x y z w, 35 joint angles [rad]); NaN before any valid frame.
    qd (41,): velocity of the filtered configuration at q, ``-difference(q, q_prev) / dt``
      (v_lin [m/s] and omega [rad/s] in the body frame, joints [rad/s]); zero on the
      first/invalid frames.
    q_raw (42,): optimiser result before filtering (the held state on invalid frames).
    cost: final energy E (weighted least squares, [m^2]); iterations: LM iterations run.
    valid: False when the frame could not be fitted (too few landmarks, non-finite fit,
      reprojection above ``max_valid_reproj_px``): q / q_raw then hold the previous state.
    mean_reproj_px [px]: confidence-weighted mean reprojection error of the raw fit.
    mean_ik_m [m]: confidence-weighted mean 3D (root-relative) landmark error of the raw fit.
    n_landmarks: usable landmarks; input_scale: the scale applied to the 3D input;
    reinitialised: True if this frame was (re-)initialised from scratch.
    jumped: True if the root jumped (``FitParams.jump_distance_m``): fitted afresh, filter restarted.
    """
    stamp_s: float
    q: np.ndarray
    qd: np.ndarray
    q_raw: np.ndarray
    cost: float
    iterations: int
    valid: bool
    mean_reproj_px: float
    mean_ik_m: float
    n_landmarks: int
    input_scale: float
    reinitialised: bool = False
    jumped: bool = False


@dataclass
class _Frame:
    """Per-frame data of the least-squares problem (world frame unless stated)."""
    mask: np.ndarray        # (33,) usable landmarks
    c: np.ndarray           # (33,) confidences (0 where unusable)
    target_w: np.ndarray    # (33, 3) scaled input landmarks, world axes, centred on the
                            # weighted centroid of the usable landmarks (omega) [m]
    uv: np.ndarray          # (33, 2) [px]
    K: np.ndarray
    R_cw: np.ndarray
    t_cw: np.ndarray
    ez_w: np.ndarray        # optical axis in world
    A_ik: np.ndarray        # (3, 3) E_IK residual map: diag(1, 1, sqrt(ik_depth_weight)) R_cw
    d_ref: float = 1.0      # depth used to express pixels in metres [m]
    w_ik_i: np.ndarray = None   # (33,) final per-landmark weights (conf x Huber)
    omega: np.ndarray = None    # (33,) centroid weights (w_ik_i normalised)
    w_pr_i: np.ndarray = None
    h_pred: Optional[np.ndarray] = None  # constant-velocity root prediction [m]
    h_prev: Optional[np.ndarray] = None  # previous root [m]
    floor_mask: Optional[np.ndarray] = None  # (4,) sole contact points pulled onto the floor


class _JointPoints:
    """Model frames taken as fixed points of their parent joints, for batched forward
    kinematics and Jacobians (one pass instead of per-frame pinocchio calls)."""

    def __init__(self, model, frame_ids: list[int]) -> None:
        frames = [model.frames[f] for f in frame_ids]
        parents = [int(fr.parentJoint) for fr in frames]
        self._joints = sorted(set(parents))
        self._jidx = np.array([self._joints.index(j) for j in parents])
        self._p = np.array([fr.placement.translation for fr in frames])  # in the joint frame [m]
        self._support = np.zeros((len(frames), 1, model.nv))  # 1 where a DoF moves the point
        for i, j in enumerate(parents):
            for a in model.supports[j]:
                if a > 0:
                    jm = model.joints[a]
                    self._support[i, 0, jm.idx_v:jm.idx_v + jm.nv] = 1.0

    def positions(self, data) -> np.ndarray:
        """Points (k, 3) [m, world] from the joint placements in ``data`` (after FK)."""
        T = np.array([data.oMi[j].homogeneous for j in self._joints])[self._jidx]
        return np.matmul(T[:, :3, :3], self._p[:, :, None])[:, :, 0] + T[:, :3, 3]

    def jacobians(self, data, P: np.ndarray) -> np.ndarray:
        """Linear Jacobians (k, 3, nv) in world axes of the points ``P`` (k, 3) =
        :meth:`positions` (equal to the frames' ``LOCAL_WORLD_ALIGNED`` ones): ``J_v - [p]x
        J_w`` of the world-frame joint Jacobian in ``data`` (after computeJointJacobians),
        restricted to the DoFs that move each point."""
        Jw = data.J  # (6, nv) world frame
        return (Jw[:3] - np.matmul(skew(P), Jw[3:])) * self._support


class KinematicFitter:
    """Per-person Stage I fitter; keep one instance per tracked person and call :meth:`fit`
    with consecutive frames. See the module docstring for the energy and the solver."""

    def __init__(self, body: BodyModel, params: Optional[FitParams] = None) -> None:
        if not isinstance(body, BodyModel):
            raise ParameterError(f"body: expected a BodyModel, got {type(body).__name__}")
        self.params = (params or FitParams()).validated()
        self._bind(body)
        self.reset()

    def _bind(self, body: BodyModel) -> None:
        """Everything that depends on the body model (not the temporal state)."""
        self.body = body
        self.model, _ = body.pinocchio
        self.data = self.model.createData()
        self._fk_cache: Optional[tuple] = None
        self._fids = [self.model.getFrameId(n) for n in body.landmark_frame_names]
        self._contact_fids = [self.model.getFrameId(n) for n in body.contact_frame_names]
        if any(f >= len(self.model.frames) for f in self._fids):
            raise MocapError("body model lacks landmark frames")
        self._lm_points = _JointPoints(self.model, self._fids)  # landmarks
        self._sole_points = _JointPoints(self.model, self._contact_fids)  # sole contact points
        nq = self.model.nq
        self._lo = np.full(nq, -np.inf)
        self._hi = np.full(nq, np.inf)
        for hinge, (lo, hi) in body.joint_limits().items():
            iq = self.model.joints[self.model.getJointId(body.name(hinge))].idx_q
            self._lo[iq], self._hi[iq] = lo, hi
        # model bone lengths for the scale calibration (neutral pose, rigid distances)
        P0 = self._landmarks(body.neutral_q())
        self._bone_len = np.array([np.linalg.norm(P0[a] - P0[b]) for a, b in CALIBRATION_BONES])
        self._bone_names = [f"{BLAZEPOSE_NAMES[a]}-{BLAZEPOSE_NAMES[b]}"
                            for a, b in CALIBRATION_BONES]
        self._prop_len = {seg: [float(np.linalg.norm(P0[list(a)].mean(axis=0) - P0[list(b)].mean(axis=0)))
                                for a, b in pairs] for seg, pairs in PROPORTION_BONES.items()}

    def proportion_lengths_m(self) -> dict:
        """{segment: length [m]} of the body's :data:`PROPORTION_BONES` distances in the
        neutral pose (mean over the sides)."""
        return {seg: float(np.mean(v)) for seg, v in self._prop_len.items()}

    def set_body(self, body: BodyModel) -> None:
        """Continue with another body model of the same structure (e.g. rebuilt with the
        calibrated proportions): the temporal state (warm start, filter, calibration) is kept.
        Raises ParameterError if ``body`` is not a BodyModel with the same joints."""
        if not isinstance(body, BodyModel) or body.hinge_names != self.body.hinge_names:
            raise ParameterError("set_body: expected a BodyModel with the same joints")
        self._fk_cache = None
        self._bind(body)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget all temporal state (warm start, history, filter, calibration)."""
        p = self.params
        self._q: Optional[np.ndarray] = None        # last raw fit (world)
        self._T_world_cam: Optional[np.ndarray] = None
        self._roots: list[tuple[float, np.ndarray]] = []  # (stamp, raw root [m]) of the last 2 fits
        self._stamp: Optional[float] = None
        self._q_out: Optional[np.ndarray] = None    # last filtered output
        self._stamp_out: Optional[float] = None
        self._filter = OneEuroFilter(p.one_euro_min_cutoff_hz, p.one_euro_beta,
                                     p.one_euro_d_cutoff_hz,
                                     max_gap_s=p.max_gap_s) if p.filter_enabled else None
        self._quat_sign_ref: Optional[np.ndarray] = None
        self._scale_samples: list[float] = []
        self._bone_samples: dict[str, list[float]] = {seg: [] for seg in PROPORTION_BONES}
        self._bone_frames = 0
        self.calibration = Calibration(scale=float(p.input_scale or 1.0),
                                       done=p.input_scale is not None)

    @property
    def initialized(self) -> bool:
        """True once a frame has been fitted successfully since the last reset."""
        return self._q is not None

    def landmarks_world(self, q: np.ndarray) -> np.ndarray:
        """Model landmark positions (33, 3) [m, world] of configuration ``q`` (42,)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.model.nq,):
            raise InputShapeError(f"q: expected shape ({self.model.nq},), got {q.shape}")
        return self._landmarks(q)

    def contact_points_world(self, q: np.ndarray) -> np.ndarray:
        """Sole contact points (4, 3) [m, world] of ``q`` in ``body.contact_frame_names``
        order (l_heel, l_forefoot, r_heel, r_forefoot): the support points for
        :class:`mocap_nodes.core.ground_plane.GroundPlaneEstimator` (map them into the camera
        frame with the ``T_world_cam`` the fit used; the fitted camera-frame pose does not
        depend on the world frame, so a provisional camera pose is fine)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.model.nq,):
            raise InputShapeError(f"q: expected shape ({self.model.nq},), got {q.shape}")
        return self._fk(q)[1].copy()

    # ------------------------------------------------------------------ main entry
    def fit(self, kp: PersonKeypoints, K: "CameraIntrinsics | np.ndarray", T_world_cam: np.ndarray,
            stamp_s: float, contact_flags: Optional[np.ndarray] = None,
            camera_moves: bool = False) -> FitResult:
        """Fit one frame.

        kp: the person's keypoints (uv_px (33, 2) [px], confidence (33,), xyz_rel_cam_m (33, 3)
        hip-centred [m] in camera axes); K: ``CameraIntrinsics`` or (3, 3) [px];
        T_world_cam (4, 4): camera pose in the world (z up, floor z = 0); stamp_s [s], strictly
        increasing. If ``T_world_cam`` changes between calls, by default the world was
        redefined (e.g. the ground plane estimate was updated): the warm start is moved with
        the camera and the output filter restarts; with ``camera_moves`` the camera moved in a
        fixed world (e.g. its pose from TF on a robot): the world-frame state is kept.
        contact_flags: (4,) Stage II contact decisions of the sole points (l_heel,
        l_forefoot, r_heel, r_forefoot) for E_floor (used when ``w_floor`` > 0), or None.

        Raises InputShapeError / InputValueError for malformed inputs (NaN landmarks are not
        an error: they are treated as missing) and StampError for non-increasing stamps.
        """
        if not isinstance(kp, PersonKeypoints):
            raise InputValueError(f"kp: expected PersonKeypoints, got {type(kp).__name__}")
        uv = np.asarray(kp.uv_px, dtype=float)
        conf = np.asarray(kp.confidence, dtype=float)
        xyz = np.asarray(kp.xyz_rel_cam_m, dtype=float)
        for name, arr, shape in (("uv_px", uv, (NUM_LANDMARKS, 2)),
                                 ("confidence", conf, (NUM_LANDMARKS,)),
                                 ("xyz_rel_cam_m", xyz, (NUM_LANDMARKS, 3))):
            if arr.shape != shape:
                raise InputShapeError(f"{name}: expected shape {shape}, got {arr.shape}")
        K_in = K
        K = check_K(K)
        T_wc = check_transform("T_world_cam", T_world_cam)
        t = float(stamp_s)
        if not math.isfinite(t):
            raise StampError(f"stamp_s: expected a finite time [s], got {stamp_s!r}")
        if self._stamp is not None and t <= self._stamp:
            raise StampError(f"stamp_s must increase: got {t:.9f} s after {self._stamp:.9f} s "
                             "(call reset() on a time jump)")
        if np.any(np.isfinite(conf) & ((conf < 0) | (conf > 1))):
            raise InputValueError("confidence: expected values in [0, 1]")
        self._stamp = t
        if (not camera_moves and self._T_world_cam is not None and not np.array_equal(T_wc, self._T_world_cam)
                and not np.allclose(T_wc, self._T_world_cam, atol=1e-9)):
            self._rebase(T_wc)
        self._T_world_cam = T_wc

        p = self.params
        mask = (np.isfinite(conf) & (conf >= p.confidence_threshold) & (conf > 0)
                & np.all(np.isfinite(uv), axis=1) & np.all(np.isfinite(xyz), axis=1))
        if int(mask.sum()) < p.min_landmarks:
            return self._invalid(t, n_landmarks=int(mask.sum()))
        self._initial_scale(xyz, mask)
        fr = self._frame(xyz, uv, conf, mask, K, T_wc)
        if contact_flags is not None and p.w_floor > 0.0:
            flags = np.asarray(contact_flags, dtype=bool).reshape(-1)
            if flags.shape != (len(self._contact_fids),):
                raise InputShapeError(f"contact_flags: expected shape ({len(self._contact_fids)},), got {flags.shape}")
            # only feet the camera sees: landmark confident and inside the image
            seen = mask[_CONTACT_LANDMARKS] & sole_points_observed(
                conf, uv, (getattr(K_in, "width", 0), getattr(K_in, "height", 0)), p.floor_min_confidence)
            flags = flags & seen
            fr.floor_mask = flags if flags.any() else None

        reinit = False
        q0 = self._q
        if q0 is None:
            q0 = self._initial_q(fr)
            if q0 is None:
                return self._invalid(t, n_landmarks=int(mask.sum()))
            reinit = True
            q, cost, its = self._solve(fr, q0, p.first_frame_iterations, rounds=3)
        else:
            q, cost, its = self._solve(fr, q0, p.iterations, rounds=1)
        reproj, ik_err = self._errors(fr, q)
        if not reinit and not (reproj <= p.reinit_reproj_px and ik_err <= p.reinit_ik_m):
            fresh = self._fresh_fit(fr)
            if fresh is not None:
                its += fresh[2]
                k, c_best = self._lowest_cost(fr, q, [q, fresh[0]])
                if k == 1:
                    q, cost, reinit = fresh[0], c_best, True
                    reproj, ik_err = self._errors(fr, q)
        if not self._acceptable(q, reproj, ik_err):
            return self._invalid(t, its, int(mask.sum()))
        jumped = bool(self._roots) and t - self._roots[-1][0] <= p.max_gap_s and root_jumped(
            self._roots[-1][1], q[:3], t - self._roots[-1][0], p.jump_distance_m, p.jump_speed_mps,
            self._root_velocity(p.max_gap_s))
        if jumped:
            # another person, not a motion: no priors from before, the output starts here
            self._roots = []
            candidates = [self._solve(fr, q, p.first_frame_iterations, rounds=3)]
            fresh = self._fresh_fit(fr)
            if fresh is not None:
                candidates.append(fresh)
            k, cost = self._lowest_cost(fr, q, [c[0] for c in candidates])
            q, reinit = candidates[k][0], True
            its += sum(c[2] for c in candidates)
            reproj, ik_err = self._errors(fr, q)
            if not self._acceptable(q, reproj, ik_err):
                return self._invalid(t, its, int(mask.sum()))
            self._restart_output()
        self._q = q
        if not (jumped and self._restart_running_calibration(xyz, mask)):
            self._update_calibration(fr, xyz, q)  # (a jump frame was fitted with the old scale)
        root = q[:3].copy()  # the body frame origin is the hip midpoint (the root)
        self._roots = (self._roots + [(t, root)])[-2:]
        q_out, qd = self._filter_output(q, t)
        return FitResult(t, q_out, qd, q.copy(), float(cost), int(its), True, float(reproj),
                         float(ik_err), int(mask.sum()), float(self.calibration.scale), reinit, jumped)

    # ------------------------------------------------------------------ helpers
    def _fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(landmarks (33, 3), sole contact points (4, 3)) [m, world] at q, memoised by q's
        bytes (the solver asks for the same configuration several times per frame)."""
        key = q.tobytes()
        if self._fk_cache is None or self._fk_cache[0] != key:
            pin.forwardKinematics(self.model, self.data, q)
            self._fk_cache = (key, self._lm_points.positions(self.data),
                              self._sole_points.positions(self.data))
        return self._fk_cache[1], self._fk_cache[2]

    def _landmarks(self, q: np.ndarray) -> np.ndarray:
        """Landmark positions (33, 3) [m, world] (a copy of the memoised FK)."""
        return self._fk(q)[0].copy()

    def _landmarks_jac(self, q: np.ndarray):
        """Landmark positions (33, 3) [m, world] and their linear Jacobians (33, 3, nv) in
        world axes; the joint Jacobians of q stay in ``self.data`` (:meth:`_floor_heights`)."""
        m, d = self.model, self.data
        pin.computeJointJacobians(m, d, q)  # also runs forward kinematics
        P = self._lm_points.positions(d)
        self._fk_cache = (q.tobytes(), P.copy(), self._sole_points.positions(d))
        return P, self._lm_points.jacobians(d, P)

    def _invalid(self, t: float, its: int = 0, n_landmarks: int = 0) -> FitResult:
        nq, nv = self.model.nq, self.model.nv
        q_hold = self._q.copy() if self._q is not None else np.full(nq, np.nan)
        q_out = self._q_out.copy() if self._q_out is not None else np.full(nq, np.nan)
        return FitResult(t, q_out, np.zeros(nv), q_hold, float("nan"), int(its), False,
                         float("nan"), float("nan"), int(n_landmarks),
                         float(self.calibration.scale), False)

    def _rebase(self, T_new: np.ndarray) -> None:
        """Move the world-frame state with a new camera pose (the camera-frame pose is kept)."""
        T_rel = T_new @ np.linalg.inv(self._T_world_cam)  # world_old -> world_new
        M = pin.SE3(T_rel[:3, :3], T_rel[:3, 3])
        if self._q is not None:
            self._q = self._apply_se3(M, self._q)
        self._roots = [(s, T_rel[:3, :3] @ r + T_rel[:3, 3]) for s, r in self._roots]
        self._q_out, self._stamp_out, self._quat_sign_ref = None, None, None
        if self._filter is not None:
            self._filter.reset()

    @staticmethod
    def _apply_se3(M: "pin.SE3", q: np.ndarray) -> np.ndarray:
        q = q.copy()
        root = pin.XYZQUATToSE3(q[:7])
        q[:7] = pin.SE3ToXYZQUAT(M * root)
        return q

    def _bone_scale(self, xyz: np.ndarray, mask: np.ndarray) -> Optional[float]:
        """Median over CALIBRATION_BONES of model length / observed length (None if < 3)."""
        ratios = []
        for (a, b), L in zip(CALIBRATION_BONES, self._bone_len):
            if mask[a] and mask[b]:
                lo = np.linalg.norm(xyz[a] - xyz[b])
                if lo > 0.01:
                    ratios.append(L / lo)
        return float(np.median(ratios)) if len(ratios) >= 3 else None

    def _restart_running_calibration(self, xyz: np.ndarray, mask: np.ndarray) -> bool:
        """After a jump (another person under the id): the samples of a calibration still
        running belonged to someone else, so it starts again, from this frame's bone-length
        ratio (as a person's first frame does) and the next frame's sample; a finished
        calibration stays fixed. Returns whether the input-scale calibration restarted."""
        cal = self.calibration
        if cal.proportions is None:
            self._bone_samples = {seg: [] for seg in PROPORTION_BONES}
            self._bone_frames = 0
        if cal.done:
            return False
        self._scale_samples, cal.frames_used = [], 0
        self._initial_scale(xyz, mask)
        return True

    def _initial_scale(self, xyz: np.ndarray, mask: np.ndarray) -> None:
        """Before the first calibration sample: the bone-length ratio of this frame."""
        cal = self.calibration
        if cal.done or cal.frames_used > 0:
            return
        s = self._bone_scale(xyz, mask)
        if s is not None:
            lo_s, hi_s = self.params.scale_bounds
            cal.scale = float(np.clip(s, lo_s, hi_s))

    def _update_calibration(self, fr: _Frame, xyz: np.ndarray, q: np.ndarray) -> None:
        """One calibration sample from a fitted frame: the confidence-weighted least-squares
        ratio between the fitted model's and the input's hip-centred landmarks, using their
        image-plane (camera x, y) components only. Those are pinned by the accurate 2D term
        and the metric model, and hold the smallest monocular 3D error (depth is worst), so
        the noise bias of the ratio is small (a bone-length ratio is biased low by the noise
        inflating observed lengths: ~3 % at the benchmark's error levels)."""
        cal = self.calibration
        P = self._landmarks(q)
        if (self.params.calibrate_bone_lengths and cal.proportions is None
                and self._bone_frames < self.params.bone_calibration_frames):
            self._sample_bones(fr, xyz, P)
            self._bone_frames += 1
            if self._bone_frames >= self.params.bone_calibration_frames:
                lo_b, hi_b = (float(x) for x in self.params.bone_ratio_bounds)
                cal.bone_samples = {seg: len(v) for seg, v in self._bone_samples.items()}
                cal.proportions = {seg: float(np.clip(np.median(v), lo_b, hi_b))
                                   if len(v) >= self.params.bone_min_samples else 1.0
                                   for seg, v in self._bone_samples.items()}
        if cal.done:
            return
        m = fr.mask
        w = fr.c[m][:, None] / fr.c[m].sum()
        Pm = P[m] @ fr.R_cw.T
        model_rel = (Pm - (w * Pm).sum(axis=0))[:, :2]
        inp = (xyz[m] - (w * xyz[m]).sum(axis=0))[:, :2]
        den = float(np.sum(w * inp * inp))
        if den < 1e-6:
            return
        self._scale_samples.append(float(np.sum(w * inp * model_rel)) / den)
        lo_s, hi_s = self.params.scale_bounds
        cal.scale = float(np.clip(np.median(self._scale_samples), lo_s, hi_s))
        cal.frames_used = len(self._scale_samples)
        cal.done = cal.frames_used >= self.params.calibration_frames
        for (a, b), L, name in zip(CALIBRATION_BONES, self._bone_len, self._bone_names):
            if m[a] and m[b]:
                cal.bone_ratio[name] = float(cal.scale * np.linalg.norm(xyz[a] - xyz[b]) / L)

    #: a bone is measured only if its input direction lies within ~30 deg of the image plane
    _BONE_MIN_IN_PLANE = 0.85
    _BONE_MIN_PX = 15.0  # and the model bone spans at least this many pixels
    _BONE_MIN_CONF = 0.5  # with every end landmark at least this confident

    def _sample_bones(self, fr: _Frame, xyz: np.ndarray, P_w: np.ndarray) -> None:
        """One proportion sample per visible :data:`PROPORTION_BONES` bone: the observed
        pixel bone vector projected onto the pixel vector of the model's bone (its current
        length) placed at the fitted bone's midpoint along the *input's* 3D direction, over
        the latter's squared length. The 2D keypoints carry the length, the fitted depth the
        scale; the projection (not the ratio of lengths) keeps white pixel noise from
        inflating short bones (hip width: +8 % measured with the ratio); the direction comes
        from the 3D input and not from the fit, which can tilt a too-long model bone out of
        the image plane to match the 2D length (measured on ``make bench-bones``: the fit's
        direction recovers less of a subject's proportions). Bones far out of the image
        plane are skipped (their foreshortening amplifies direction errors). The model length
        is the neutral pose's: exact for the rigid bones; the trunk (hip to shoulder
        midpoint) of a person who bends during the calibration reads shorter (noise-free,
        lumbar and thoracic flexion 0.05-0.35 rad: factor 0.974). Its length in the fitted
        pose instead was measured worse (``make bench-bones``, legs +-7 %: MPJPE 35.6 against
        34.3 mm): the fit bends a too-long model trunk to match."""
        Pc = P_w @ fr.R_cw.T + fr.t_cw
        ok = fr.mask & (fr.c >= self._BONE_MIN_CONF)
        for seg in self.params.bone_segments:
            pairs = PROPORTION_BONES[seg]
            for (a, b), L in zip(pairs, self._prop_len[seg]):
                ia, ib = list(a), list(b)
                if not (ok[ia].all() and ok[ib].all()):
                    continue
                d = xyz[ib].mean(axis=0) - xyz[ia].mean(axis=0)
                n = float(np.linalg.norm(d))
                if n < 1e-3 or math.hypot(d[0], d[1]) / n < self._BONE_MIN_IN_PLANE:
                    continue
                mid = 0.5 * (Pc[ia].mean(axis=0) + Pc[ib].mean(axis=0))
                ends = np.stack([mid - 0.5 * L * d / n, mid + 0.5 * L * d / n])
                if np.any(ends[:, 2] < 0.1):
                    continue
                dm = (fr.K[:2, :2] @ (ends[1, :2] / ends[1, 2] - ends[0, :2] / ends[0, 2]))
                l_model = float(np.linalg.norm(dm))
                if l_model < self._BONE_MIN_PX:
                    continue
                do = fr.uv[ib].mean(axis=0) - fr.uv[ia].mean(axis=0)
                self._bone_samples[seg].append(float(do @ dm) / l_model ** 2)

    def _frame(self, xyz, uv, conf, mask, K, T_wc) -> _Frame:
        R_wc = T_wc[:3, :3]
        c = np.where(mask, conf, 0.0)
        rel = np.where(mask[:, None], xyz - (c @ np.where(mask[:, None], xyz, 0.0)) / c.sum(), 0.0)
        target = self.calibration.scale * rel @ R_wc.T
        A_ik = np.diag([1.0, 1.0, math.sqrt(self.params.ik_depth_weight)]) @ R_wc.T
        return _Frame(mask=mask, c=c, target_w=target, uv=np.where(mask[:, None], uv, 0.0),
                      K=K, R_cw=R_wc.T.copy(), t_cw=-R_wc.T @ T_wc[:3, 3], ez_w=R_wc[:, 2].copy(),
                      A_ik=A_ik)

    def _initial_q(self, fr: _Frame) -> Optional[np.ndarray]:
        """Root pose from hips/shoulders and the naive reprojection; joints neutral."""
        X = fr.target_w
        if not (fr.mask[_L_HIP] and fr.mask[_R_HIP]):
            return None
        hip = 0.5 * (X[_L_HIP] + X[_R_HIP])
        y = X[_L_HIP] - X[_R_HIP]
        if np.linalg.norm(y) < 1e-6:
            return None
        y /= np.linalg.norm(y)
        if fr.mask[_L_SH] and fr.mask[_R_SH]:
            up = 0.5 * (X[_L_SH] + X[_R_SH]) - hip
        else:
            up = np.array([0.0, 0.0, 1.0])
        z = up - (up @ y) * y
        if np.linalg.norm(z) < 1e-6:
            z = np.array([0.0, 0.0, 1.0]) - y[2] * y
        z /= np.linalg.norm(z)
        x = np.cross(y, z)
        R = np.stack([x, y, z], axis=1)
        rel_cam = (X - hip) @ fr.R_cw.T  # scaled, hip-centred, camera axes
        try:
            t_cam = solve_root_translation(rel_cam[fr.mask], fr.uv[fr.mask], fr.c[fr.mask],
                                           fr.K)
        except MocapError:
            return None
        root_w = fr.R_cw.T @ (t_cam - fr.t_cw)
        q = self.body.neutral_q()
        q[:3] = root_w
        w, qx, qy, qz = mat2quat(R)
        q[3:7] = np.array([qx, qy, qz, w]) / np.linalg.norm([qx, qy, qz, w])
        return q

    def _prepare(self, fr: _Frame, q0: np.ndarray) -> None:
        """Per-frame constants from the warm start: depth scale, Huber weights, root priors."""
        p = self.params
        P = self._landmarks(q0)
        h = 0.5 * (P[_L_HIP] + P[_R_HIP])
        Xc = P @ fr.R_cw.T + fr.t_cw
        fr.d_ref = float(max((fr.R_cw @ h + fr.t_cw)[2], 0.1))
        cw = fr.c / fr.c.sum()
        e_ik = np.linalg.norm(P - cw @ P - fr.target_w, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            uvm = Xc[:, :2] / Xc[:, 2:3] * np.diag(fr.K)[:2] + fr.K[:2, 2]
        e_pr = np.linalg.norm(uvm - fr.uv, axis=1)
        e_pr = np.where(Xc[:, 2] > 0.05, e_pr, 0.0)
        hub_ik = np.minimum(1.0, p.huber_ik_m / np.maximum(e_ik, 1e-12))
        hub_pr = np.minimum(1.0, p.huber_proj_px / np.maximum(e_pr, 1e-12))
        fr.w_ik_i = p.w_ik * fr.c * hub_ik
        fr.omega = fr.w_ik_i / fr.w_ik_i.sum()
        fr.target_w = fr.target_w - fr.omega @ fr.target_w  # centre on the same weights
        fr.w_pr_i = p.w_proj * fr.c * hub_pr
        fr.h_pred, fr.h_prev = None, None
        gap = p.max_gap_s
        if self._roots and self._stamp - self._roots[-1][0] <= gap:
            t1, h1 = self._roots[-1]
            fr.h_prev = h1
            if len(self._roots) == 2 and t1 - self._roots[-2][0] <= gap:
                t2, h2 = self._roots[-2]
                fr.h_pred = h1 + (h1 - h2) * (self._stamp - t1) / (t1 - t2)

    def _residual(self, fr: _Frame, q: np.ndarray, jac: bool):
        """Stacked weighted residual r (and Jacobian J w.r.t. the tangent) of E at q."""
        nv = self.model.nv
        if jac:
            P, JP = self._landmarks_jac(q)
        else:
            P, JP = self._landmarks(q), None
        h = 0.5 * (P[_L_HIP] + P[_R_HIP])
        m = fr.mask
        # E_IK
        sw = np.sqrt(fr.w_ik_i[m])[:, None]
        r_ik = ((P[m] - fr.omega @ P - fr.target_w[m]) @ fr.A_ik.T) * sw
        # E_proj
        Xc = P[m] @ fr.R_cw.T + fr.t_cw
        z = Xc[:, 2]
        front = z > 0.05
        zs = np.where(front, z, 1.0)
        fx, fy, cx, cy = fr.K[0, 0], fr.K[1, 1], fr.K[0, 2], fr.K[1, 2]
        xn, yn = Xc[:, 0] / zs, Xc[:, 1] / zs
        sx, sy = fr.d_ref / fx, fr.d_ref / fy
        swp = np.sqrt(fr.w_pr_i[m]) * front
        r_pr = np.stack([(fx * xn + cx - fr.uv[m, 0]) * sx, (fy * yn + cy - fr.uv[m, 1]) * sy],
                        axis=1) * swp[:, None]
        parts = [r_ik.ravel(), r_pr.ravel()]
        p = self.params
        if fr.h_pred is not None and p.w_smooth > 0:
            parts.append(math.sqrt(p.w_smooth) * (h - fr.h_pred))
        if fr.h_prev is not None and p.w_depth > 0:
            parts.append(np.array([math.sqrt(p.w_depth) * fr.ez_w @ (h - fr.h_prev)]))
        if fr.floor_mask is not None:
            h_c, J_c = self._floor_heights(q, fr.floor_mask, jac)
            parts.append(math.sqrt(p.w_floor) * h_c)
        r = np.concatenate(parts)
        if not jac:
            return r, None
        Jh = 0.5 * (JP[_L_HIP] + JP[_R_HIP])
        Jc = (fr.omega @ JP.reshape(NUM_LANDMARKS, -1)).reshape(3, nv)  # weighted centroid's
        JPm = JP[m]
        J_ik = (np.matmul(fr.A_ik, JPm - Jc) * sw[:, :, None]).reshape(-1, nv)
        # d(pixel-in-metres)/dX_cam rows, then through R_cw and the landmark Jacobians
        JX = np.matmul(fr.R_cw, JPm)  # (n, 3, nv)
        a = (swp / zs)
        J_pr = np.empty((len(JPm), 2, nv))
        np.multiply(JX[:, 0] - xn[:, None] * JX[:, 2], (a * fx * sx)[:, None], out=J_pr[:, 0])
        np.multiply(JX[:, 1] - yn[:, None] * JX[:, 2], (a * fy * sy)[:, None], out=J_pr[:, 1])
        J_pr = J_pr.reshape(-1, nv)
        jparts = [J_ik, J_pr]
        if fr.h_pred is not None and p.w_smooth > 0:
            jparts.append(math.sqrt(p.w_smooth) * Jh)
        if fr.h_prev is not None and p.w_depth > 0:
            jparts.append(math.sqrt(p.w_depth) * (fr.ez_w @ Jh)[None])
        if fr.floor_mask is not None:
            jparts.append(math.sqrt(p.w_floor) * J_c)
        return r, np.vstack(jparts)

    def _floor_heights(self, q: np.ndarray, mask: np.ndarray, jac: bool):
        """World heights (k,) [m] of the masked sole contact points and, with ``jac`` (joint
        Jacobians of q already computed by :meth:`_landmarks_jac`), their rows (k, nv)."""
        S = self._fk(q)[1]  # memoised by the residual's landmark FK of the same q
        h = S[mask, 2]
        if not jac:
            return h, None
        return h, self._sole_points.jacobians(self.data, S)[mask, 2]

    def _joint_reg(self, q: np.ndarray):
        """Joint regulariser: cost, gradient and Hessian diagonal on the 35 joint DoF."""
        p = self.params
        th = q[7:]
        w_prev = p.w_joint_prev if self._q is not None else 0.0  # none on (re-)initialisation
        d = th - self._q[7:] if self._q is not None else np.zeros_like(th)
        cost = w_prev * float(d @ d) + p.w_joint_rest * float(th @ th)
        grad = w_prev * d + p.w_joint_rest * th
        return cost, grad, w_prev + p.w_joint_rest

    def _cost(self, fr: _Frame, q: np.ndarray) -> float:
        r, _ = self._residual(fr, q, False)
        return float(r @ r + self._joint_reg(q)[0])

    def _clip(self, q: np.ndarray) -> np.ndarray:
        if self.params.respect_joint_limits:  # in place (np.clip's wrapper costs more)
            np.minimum(np.maximum(q[7:], self._lo[7:], out=q[7:]), self._hi[7:], out=q[7:])
        return q

    def _solve(self, fr: _Frame, q0: np.ndarray, iterations: int, rounds: int):
        """``rounds`` x (recompute per-frame weights at the current estimate, LM). With
        several rounds (initialisation) all but the last use an isotropic E_IK: the full 3D
        pulls the neutral start into the right basin faster than the depth-discounted term."""
        q, cost, its = q0, float("inf"), 0
        per = max(1, iterations // rounds)
        A_ik = fr.A_ik
        for k in range(rounds):
            n = per if k < rounds - 1 else iterations - per * (rounds - 1)
            fr.A_ik = fr.R_cw if k < rounds - 1 else A_ik
            self._prepare(fr, q)
            q, cost, i = self._lm(fr, q, max(1, n))
            its += i
        fr.A_ik = A_ik
        return q, cost, its

    def _lm(self, fr: _Frame, q: np.ndarray, iterations: int):
        """Levenberg-Marquardt on the tangent space with joint-limit projection."""
        m = self.model
        p = self.params
        q = self._clip(q.copy())
        lam = p.lm_damping
        r, J = self._residual(fr, q, True)
        creg, greg, hreg = self._joint_reg(q)
        cost = float(r @ r + creg)
        its = 0
        for _ in range(iterations):
            its += 1
            H = J.T @ J
            g = J.T @ r
            H.flat[6 * (m.nv + 1)::m.nv + 1] += hreg  # joint block diagonal
            g[6:] += greg
            # projected Newton (Bertsekas 1982): DoF at a limit whose descent direction
            # points outwards are held fixed for this step; the rest is solved jointly
            free = self._free_dofs(q, g)
            Hf, gf = H[np.ix_(free, free)], g[free]
            dH = np.diag(Hf).copy()
            accepted = False
            for _try in range(6):
                A = Hf.copy()
                A.flat[::len(free) + 1] += lam * dH + 1e-9
                _, step, info = _dposv(A, gf)  # LAPACK Cholesky (A is positive definite)
                if info != 0:
                    lam *= 10.0
                    continue
                dv = np.zeros(m.nv)
                dv[free] = -step
                q_new = self._clip(pin.integrate(m, q, dv))
                r_new, _ = self._residual(fr, q_new, False)
                c_new = float(r_new @ r_new + self._joint_reg(q_new)[0])
                if np.isfinite(c_new) and c_new < cost:
                    accepted = True
                    break
                lam *= 8.0
            if not accepted:
                break
            lam = max(lam / 4.0, 1e-9)
            rel = (cost - c_new) / max(cost, 1e-300)
            q, cost = q_new, c_new
            if rel < p.tolerance:
                break
            r, J = self._residual(fr, q, True)
            creg, greg, hreg = self._joint_reg(q)
        return q, cost, its

    def _free_dofs(self, q: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Tangent indices not blocked by an active joint limit (joint v index = q index - 1)."""
        free = np.ones(self.model.nv, dtype=bool)
        if self.params.respect_joint_limits:
            th, lo, hi = q[7:], self._lo[7:], self._hi[7:]
            gj = g[6:]
            blocked = ((th <= lo + 1e-9) & (gj > 0)) | ((th >= hi - 1e-9) & (gj < 0))
            free[6:] = ~blocked
        return np.flatnonzero(free)

    def _errors(self, fr: _Frame, q: np.ndarray) -> tuple[float, float]:
        """Confidence-weighted mean reprojection error [px] and 3D landmark error [m]."""
        P = self._landmarks(q)
        m = fr.mask
        w = fr.c[m]
        Xc = P[m] @ fr.R_cw.T + fr.t_cw
        if not (Xc[:, 2] > 1e-6).all():
            return float("inf"), float("inf")
        d2 = Xc[:, :2] / Xc[:, 2:3] * np.diag(fr.K)[:2] + fr.K[:2, 2] - fr.uv[m]
        d3 = P[m] - fr.omega @ P - fr.target_w[m]
        e2 = np.sqrt(np.einsum("ij,ij->i", d2, d2))
        e3 = np.sqrt(np.einsum("ij,ij->i", d3, d3))
        return float(w @ e2 / w.sum()), float(w @ e3 / w.sum())

    def _fresh_fit(self, fr: _Frame):
        """(q, cost, iterations) of a fit from a fresh initialisation (:meth:`_initial_q`,
        ``first_frame_iterations``), None when the frame gives no initialisation."""
        q1 = self._initial_q(fr)
        if q1 is None:
            return None
        return self._solve(fr, q1, self.params.first_frame_iterations, rounds=3)

    def _lowest_cost(self, fr: _Frame, q_weights: np.ndarray, candidates: list) -> tuple[int, float]:
        """(index, cost) of the candidate configuration with the lowest energy, all weighed with
        the per-frame weights of ``q_weights`` (the first of equal costs wins)."""
        self._prepare(fr, q_weights)
        costs = [self._cost(fr, c) for c in candidates]
        k = int(np.argmin(costs))
        return k, float(costs[k])

    def _acceptable(self, q: np.ndarray, reproj_px: float, ik_err_m: float) -> bool:
        """A fit to report as valid: finite, reprojecting within ``max_valid_reproj_px``."""
        return bool(np.all(np.isfinite(q)) and reproj_px <= self.params.max_valid_reproj_px
                    and math.isfinite(ik_err_m))

    def _root_velocity(self, max_gap_s: float) -> Optional[np.ndarray]:
        """(3,) [m/s] raw root velocity of the last two fits (within ``max_gap_s`` of each
        other), None without them."""
        if len(self._roots) < 2:
            return None
        (t2, h2), (t1, h1) = self._roots[-2], self._roots[-1]
        if not 0.0 < t1 - t2 <= max_gap_s:
            return None
        return (h1 - h2) / (t1 - t2)

    def _restart_output(self) -> None:
        """The output filter and its velocity start afresh at the next fitted configuration."""
        if self._filter is not None:
            self._filter.reset()
        self._q_out, self._stamp_out, self._quat_sign_ref = None, None, None

    def _filter_output(self, q: np.ndarray, t: float):
        """One Euro filter on [xyz, sign-continuous quaternion, joints]; qd by difference."""
        nv = self.model.nv
        qf = q.copy()
        if self._filter is not None:
            quat = q[3:7].copy()
            if self._quat_sign_ref is not None and quat @ self._quat_sign_ref < 0:
                quat = -quat
            self._quat_sign_ref = quat
            x = np.concatenate([q[:3], quat, q[7:]])
            y = self._filter(x, t)
            qf = y.copy()
            qf[3:7] = y[3:7] / np.linalg.norm(y[3:7])
            qf = self._clip(qf)
        qd = np.zeros(nv)
        if self._q_out is not None and self._stamp_out is not None and t > self._stamp_out:
            qd = -pin.difference(self.model, qf, self._q_out) / (t - self._stamp_out)
        self._q_out, self._stamp_out = qf.copy(), t
        return qf, qd
