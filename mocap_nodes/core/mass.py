"""Mass of a hand-held object from observed manipulation (inverting MACS, dissertation ch. 7).

The dissertation's conclusion of ch. 7 names "predicting the weight based on observed
manipulation" as future work; this module is that estimator (issue 9). Frames: ``world``
(z up, floor z = 0) [m]; masses [kg]; forces [N]; times [s].

Cues, each a likelihood of the object mass ``m`` [kg] (:class:`CueEstimate`):

1. ``static_balance`` (physics): in a quasi-static hold the centre of pressure ``p`` equals
   the ground projection of the combined CoM, so horizontally
   ``m_body (c_body - p) + m (x_obj - p) = 0``. Least squares over the static frames of the
   hold (the longest run of static frames, :func:`hold_mask`) gives
   ``m = m_body * sum((p - c).d) / sum(d.d)`` with ``d = x_obj - p``. The
   residual accelerations of those frames enter through the two-point-mass ZMP form
   ``sum_i m_i [(x_i - p)(g + a_i,z) - z_i a_i,xy] = 0`` (the body's angular momentum about
   its own CoM is neglected). ``p`` is the
   measured CoP when forces are available (force plates, simulation); otherwise the
   *CoP reference* (differential balance, :func:`cop_reference`): standing still without
   the object before the lift, the CoP is the body CoM's ground projection, so the offset
   ``r0 = c - f`` of the CoM from a foot point ``f`` (mean of the sole points, else the BoS
   centre) measured then - in the same, possibly biased, body estimate - gives
   ``p = f + r0`` in the hold, cancelling the constant errors of the body fit and the
   person's own stance offset (assumption: the CoP stays put relative to the feet, up to
   ``cop_shift_sigma_m``) in the body term ``c - p``. The object's lever ``x - p`` would
   keep the estimate's bias, so it starts at ``f + w r0`` instead, ``w`` weighing the
   person's own offset (``stance_offset_sigma_m``) against the estimate's constant CoM
   bias (``com_bias_sigma_m``). The two horizontal axes are weighed by the inverse
   covariance of ``c - f`` over the reference and the hold (generalised least squares: a
   monocular fit's CoM drifts most along the camera's depth axis). Without a reference:
   the centroid of the base of support (BoS) with a 1-sigma uncertainty of
   ``cop_prior_sigma_fraction`` x the BoS extent along the lever direction (default
   1/sqrt(12): CoP uniform over the BoS). That prior is weak by
   construction: a 1 cm CoP error is ~m_body / 40 kg at a 0.4 m lever.
2. ``grf_load`` (dynamics, needs a measured vertical GRF): Newton for person + object,
   ``F_z = m_body (g + a_com,z) + m (g + a_obj,z)`` while the object is carried (no other
   support), least squares over every held frame (lifting and holding). Accelerations come
   from a Savitzky-Golay second derivative of the positions. A physics stage's forces are no
   measurement (``PhysicsStage`` balances the body alone, or the body plus a given hand load:
   this estimator's own output when the physics node applies it) and yield no information
   here: feed this cue only with forces that were measured.
3. ``kinematic`` (MACS signatures): MACS reports that heavier objects are moved more
   slowly, with smaller accelerations, and held with both hands / the whole palm, light ones
   with the fingertips (dissertation Figs. 7.6, 7.8, Sec. 7.5). The dissertation gives no
   numbers for these trends, so this cue is a documented *prior*, not a calibrated model:
   bimanual holds -> log-normal likelihood (median ``kin_bimanual_median_kg``), one hand ->
   (median ``kin_unimanual_median_kg``), both with log-sigma ``kin_log_sigma``. Speed,
   acceleration and range of the object are measured and reported (:class:`KinematicFeatures`)
   but do not enter the estimate (there is no speed term in this cue) because there is no
   calibration source independent of the benchmark generator.
4. ``dynamic_balance`` (dynamics, off by default: ``use_dynamic_balance``): the same
   balance during the lift (the carried frames before the hold, not static), in the ZMP
   form with the accelerations of the object and the body CoM - the hand wrench
   ``m (g + a_obj)`` the body must take to follow the observed motion with its CoP where
   the reference puts it. From a monocular body estimate the accelerations are noise
   (docs/mass.md, measured), and the lift shares the hold's CoP reference (not an
   independent cue).

Fusion: a grid posterior over ``m`` in [``min_mass_kg``, ``max_mass_kg``] with a
log-uniform prior (``p(m) ~ 1/m``, the scale-invariant prior of a positive scale
quantity: no preferred mass; a flat prior would drag weak evidence towards the upper
bound) times the cue
likelihoods (Gaussians in kg for the physics cues, log-normal for the kinematic prior);
the estimate is the posterior median, the 1-sigma interval its 15.9 / 84.1 % quantiles, the
class (light < 1 kg <= medium <= 3 kg < heavy) the one with the largest posterior mass.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields, replace
from typing import Optional, Sequence

import numpy as np

from .body_model import G
from .errors import InputShapeError, InputValueError, ParameterError, StampError, check_finite_positive, check_int

MASS_CLASSES = ("light", "medium", "heavy")
LIGHT_MAX_KG = 1.0   #: light < 1 kg
HEAVY_MIN_KG = 3.0   #: heavy > 3 kg
SIGMA_QUANTILES = (0.158655, 0.841345)  #: 1-sigma interval of a Gaussian


def mass_class(mass_kg: float) -> str:
    """``"light"`` (< 1 kg), ``"medium"`` (1-3 kg) or ``"heavy"`` (> 3 kg)."""
    m = float(mass_kg)
    if not math.isfinite(m):
        raise InputValueError(f"mass_kg: expected a finite number, got {mass_kg!r}")
    return "light" if m < LIGHT_MAX_KG else ("heavy" if m > HEAVY_MIN_KG else "medium")


#: Largest posterior grid (MassParams: (max_mass_kg - min_mass_kg) / grid_step_kg cells).
MAX_GRID_CELLS = 1_000_000
#: A vertical GRF above this many times the weight of person + heaviest object is no reading.
MAX_GRF_BODY_WEIGHTS = 5.0
#: A CoP farther than this from the body CoM (horizontally) [m] is no reading.
MAX_COP_OFFSET_M = 1.0
#: A held object farther than this from the body CoM [m] is no reading (arm's reach ~1.2 m).
MAX_OBJECT_OFFSET_M = 2.0
#: A body CoM farther than this from the world origin [m] is no reading.
MAX_COM_RANGE_M = 1000.0
#: BoS vertices or sole points farther than this from the body CoM (horizontally) [m] are no reading.
MAX_SUPPORT_OFFSET_M = 1.5
#: The balance cue uses the measured CoP when at least this fraction of its frames have one.
MEASURED_COP_FRACTION = 0.8


@dataclass
class MassParams:
    """Estimator parameters (units in the names)."""
    min_mass_kg: float = 0.05            #: lower end of the log-uniform prior / grid
    max_mass_kg: float = 40.0            #: upper end of the log-uniform prior / grid
    grid_step_kg: float = 0.01
    static_speed_mps: float = 0.1        #: object and body CoM slower than this: static frame
    speed_window_s: float = 0.5          #: Savitzky-Golay (quadratic) window of those speeds
    hold_height_tol_m: float = 0.03      #: hold frames: object height within this of the hold's median
    min_static_s: float = 0.5            #: static frames needed before the balance cue counts
    min_lever_m: float = 0.08            #: |x_obj - p| below this: no balance information
    com_sigma_m: float = 0.01            #: 1-sigma body CoM position error (horizontal); with the
                                         #: CoP reference: its part that varies over seconds
    object_sigma_m: float = 0.01         #: 1-sigma object position error (horizontal)
    cop_sigma_m: float = 0.005           #: 1-sigma error of a measured CoP
    cop_prior_sigma_fraction: float = 1.0 / math.sqrt(12.0)  #: CoP prior sigma / BoS extent
    grf_sigma_N: float = 5.0             #: 1-sigma error of a measured total vertical GRF
    accel_window_s: float = 0.2          #: Savitzky-Golay window for the accelerations
    balance_accelerations: bool = True   #: ZMP acceleration terms in the balance cue; True
                                         #: suits exact / smooth kinematics (the benchmark's
                                         #: gt_* methods); the mass node declares False, as
                                         #: for jittery monocular positions noise dominates
    min_grf_frames: int = 5
    use_kinematic: bool = True
    kin_unimanual_median_kg: float = 0.8
    kin_bimanual_median_kg: float = 4.0
    kin_log_sigma: float = 1.0
    use_static_balance: bool = True
    use_dynamic_balance: bool = False    #: the lift's ZMP balance (:func:`dynamic_balance_cue`)
                                         #: as a further cue; off: from monocular video its
                                         #: accelerations are noise (docs/mass.md)
    min_lift_s: float = 0.2              #: lift frames needed before the dynamic cue counts [s]
    use_grf: bool = True
    max_episode_s: float = 30.0          #: frames older than this in a hold are dropped (bounded cost)
    episode_gap_s: float = 0.5           #: frames without data (update(None): no person, no body
                                         #: input) inside a hold up to this long keep the episode
    use_cop_reference: bool = True       #: no measured CoP: the CoP calibrated before the lift
                                         #: (:func:`cop_reference`) instead of the BoS centroid
    calib_window_s: float = 1.0          #: the last this many seconds of static unloaded frames
    calib_min_s: float = 0.5             #: fewer static unloaded seconds: no reference
    calib_max_age_s: float = 10.0        #: reference frames at most this long before the lift
    calib_guard_s: float = 1.0           #: ... and at least this long before it: the grip's
                                         #: loading phase (load shared with the support) and
                                         #: the lift detection lag
    calib_max_feet_shift_m: float = 0.05 #: foot point moved more than this since: reference void
    cop_shift_sigma_m: float = 0.005     #: 1-sigma change of the person's own CoP offset
                                         #: (relative to the feet) between quiet stance and hold
    hold_gap_s: float = 0.3              #: hold: non-static gaps up to this long are bridged
    stance_offset_sigma_m: float = 0.02  #: CoP reference: 1-sigma of a standing person's own
                                         #: CoP offset from the feet centre [m]
    com_bias_sigma_m: float = 0.05       #: CoP reference: 1-sigma constant error of the body
                                         #: estimate's CoM relative to its feet [m] (monocular
                                         #: fit: several cm; ~0 for marker-based mocap)

    def validated(self) -> "MassParams":
        for f in fields(self):
            v, name = getattr(self, f.name), f"MassParams.{f.name}"
            if f.type in ("bool", bool):
                if not isinstance(v, (bool, np.bool_)):
                    raise ParameterError(f"{name}: expected true or false, got {v!r}")
            elif f.type in ("int", int):
                check_int(name, v, 1)
            else:
                check_finite_positive(name, v)
        if self.grid_step_kg >= self.max_mass_kg - self.min_mass_kg:
            raise ParameterError(f"MassParams: expected grid_step_kg < max_mass_kg - min_mass_kg "
                                 f"({self.max_mass_kg - self.min_mass_kg}), got {self.grid_step_kg}")
        cells = (self.max_mass_kg - self.min_mass_kg) / self.grid_step_kg
        if cells > MAX_GRID_CELLS:
            raise ParameterError(f"MassParams: the posterior grid would have {cells:.3g} cells (more than "
                                 f"{MAX_GRID_CELLS}); raise grid_step_kg")
        return self


@dataclass
class MassFrame:
    """What the estimator sees in one frame of a held object (world frame, [m]).

    ``body_com_world_m`` (3,) body-only CoM (physics / kinematic model); ``object_pos_world_m``
    (3,) object CoM (tracked pose; None / NaN allowed in frames that are not carried: those
    only calibrate :func:`cop_reference`); ``support_polygon_world_m`` (K, 2) world x, y of the BoS
    vertices (K >= 1; empty or non-finite -> no balance cue this frame); ``hands_holding`` (2,) bool
    [left, right]; optional measurements: ``cop_world_m`` (3,) centre of pressure,
    ``grf_vertical_N`` total vertical ground reaction force [N]; optional ``feet_world_m``
    (K, 2|3) the sole points of both feet whether in contact or not (world x, y used): their
    mean is a body-fixed foot reference for :func:`cop_reference`, steadier than the BoS
    centre, which jumps when a point's contact state changes."""
    stamp_s: float
    body_com_world_m: np.ndarray
    object_pos_world_m: np.ndarray
    support_polygon_world_m: np.ndarray
    hands_holding: np.ndarray
    cop_world_m: Optional[np.ndarray] = None
    grf_vertical_N: Optional[float] = None
    feet_world_m: Optional[np.ndarray] = None

    def __post_init__(self):
        self.body_com_world_m = _vec3("body_com_world_m", self.body_com_world_m)
        h = np.asarray(self.hands_holding, bool).reshape(-1)
        if h.shape != (2,):
            raise InputShapeError(f"hands_holding: expected shape (2,), got {np.shape(self.hands_holding)}")
        self.hands_holding = h
        obj = np.full(3, np.nan) if self.object_pos_world_m is None else self.object_pos_world_m
        self.object_pos_world_m = _vec3("object_pos_world_m", obj, allow_nan=True)
        bos = np.asarray(self.support_polygon_world_m, float)
        if bos.size == 0:
            bos = np.zeros((0, 2))
        if bos.ndim != 2 or bos.shape[1] != 2:
            raise InputShapeError(f"support_polygon_world_m: expected shape (K, 2), got {bos.shape}")
        if not np.all(np.isfinite(bos)):
            bos = np.zeros((0, 2))  # unknown: no balance cue this frame
        self.support_polygon_world_m = bos
        if self.cop_world_m is not None:
            self.cop_world_m = _vec3("cop_world_m", self.cop_world_m, allow_nan=True)
        if self.grf_vertical_N is not None:
            self.grf_vertical_N = float(self.grf_vertical_N)
        if self.feet_world_m is not None:
            ft = np.asarray(self.feet_world_m, float)
            if ft.ndim != 2 or ft.shape[1] not in (2, 3) or len(ft) == 0:
                raise InputShapeError(f"feet_world_m: expected shape (K, 2) or (K, 3), got {ft.shape}")
            self.feet_world_m = ft[:, :2] if np.all(np.isfinite(ft[:, :2])) else None
        if not math.isfinite(float(self.stamp_s)):
            raise InputValueError(f"stamp_s: expected a finite time [s], got {self.stamp_s!r}")
        self.stamp_s = float(self.stamp_s)


@dataclass
class CueEstimate:
    """One cue's mass likelihood: Gaussian ``mass_kg`` +- ``sigma_kg`` (``kind`` "gauss") or
    log-normal with median ``mass_kg`` and log-sigma ``sigma_log`` (``kind`` "lognormal");
    ``frames`` used; ``note`` why it is missing or weak. :attr:`usable`: a finite mass
    (positive for "lognormal") with a finite, positive spread; fusion skips the others."""
    name: str
    mass_kg: float
    sigma_kg: float = math.nan
    kind: str = "gauss"
    sigma_log: float = math.nan
    frames: int = 0
    note: str = ""

    @property
    def usable(self) -> bool:
        spread = self.sigma_log if self.kind == "lognormal" else self.sigma_kg
        positive = self.mass_kg > 0.0 if self.kind == "lognormal" else True
        return bool(math.isfinite(self.mass_kg) and positive and math.isfinite(spread) and spread > 0.0)

    def log_likelihood(self, m_grid: np.ndarray) -> np.ndarray:
        if self.kind == "lognormal":
            z = (np.log(np.maximum(m_grid, 1e-6)) - math.log(self.mass_kg)) / self.sigma_log
            return -0.5 * z * z  # likelihood of log m (with the log-uniform prior: median = mass_kg)
        z = (m_grid - self.mass_kg) / self.sigma_kg
        return -0.5 * z * z


@dataclass
class KinematicFeatures:
    """MACS kinematic signatures of one held episode (object in the world frame)."""
    bimanual_fraction: float     #: fraction of held frames with both hands holding
    peak_speed_mps: float        #: max object speed [m/s]
    peak_accel_mps2: float       #: max object acceleration magnitude [m/s^2]
    range_m: float               #: max distance of the object from its position at grasp [m]
    duration_s: float


@dataclass
class MassEstimate:
    """Fused estimate: ``mass_kg`` (posterior median), ``sigma_kg`` (posterior std),
    ``interval_kg`` (lo, hi) 1-sigma quantiles, ``mass_class`` and ``class_probabilities``
    (light, medium, heavy), ``object_pos_world_m`` (3,) latest object position, the
    ``cues`` that entered, ``features`` and the ``compute_ms`` of this update."""
    stamp_s: float
    mass_kg: float
    sigma_kg: float
    interval_kg: tuple
    mass_class: str
    class_probabilities: np.ndarray
    object_pos_world_m: np.ndarray
    cues: dict
    features: Optional[KinematicFeatures]
    hands_holding: np.ndarray
    compute_ms: float = 0.0


def _vec3(name: str, v, allow_nan: bool = False) -> np.ndarray:
    a = np.asarray(v, float).reshape(-1) if v is not None else None
    if a is None or a.shape != (3,):
        raise InputShapeError(f"{name}: expected shape (3,), got {np.shape(v)}")
    if not allow_nan and not np.all(np.isfinite(a)):
        raise InputValueError(f"{name}: expected finite values [m], got {a}")
    return a


# --------------------------------------------------------------------------- cues
@dataclass
class CopReference:
    """The person's own CoP relative to the feet, calibrated on static frames without the
    object (:func:`cop_reference`): there the CoP is the ground projection of the body CoM,
    so ``offset_m`` (2,) = median(c_xy - f) [m] with f the foot reference point (mean of the
    sole points, ``feet`` True, else the BoS centre); ``sigma_m`` its 1-sigma error (the
    per-axis spread of c - f over the window, not divided by sqrt(n): the errors of a
    monocular fit drift over seconds and do not average out); ``foot_centre_m`` (2,) the
    mean f [m] (the feet must not move afterwards); ``frames``, ``stamp_s`` (last frame)."""
    offset_m: np.ndarray
    sigma_m: float
    foot_centre_m: np.ndarray
    frames: int
    stamp_s: float
    feet: bool = False
    #: (2, 2) covariance of c - f about ``offset_m`` over the static unloaded frames [m^2]
    #: (a monocular fit's error is larger along the camera's depth axis); None = isotropic
    #: ``sigma_m``
    cov_m2: Optional[np.ndarray] = None


def _bos_centre(frame: "MassFrame") -> np.ndarray:
    """Centre of the base of support: mean of its vertices (world x, y) [m]."""
    return frame.support_polygon_world_m.mean(axis=0)


def _foot_reference(frame: "MassFrame") -> np.ndarray:
    """Body-fixed foot point of :func:`cop_reference`: mean of the sole points when given,
    else the BoS centre (world x, y) [m]."""
    return frame.feet_world_m.mean(axis=0) if frame.feet_world_m is not None else _bos_centre(frame)


def cop_reference(frames: Sequence[MassFrame], params: MassParams) -> Optional[CopReference]:
    """CoP offset from unloaded frames (object not carried; the seconds before the lift,
    :class:`MassEstimator` leaves out the last ``calib_guard_s`` before it): the last
    ``calib_window_s`` of frames whose body CoM is slower than
    ``static_speed_mps`` and that have a BoS. None with less than ``calib_min_s`` of them.

    Quasi-static and without load, the CoP is the CoM's ground projection; expressing it
    relative to the BoS centre *of the same estimate* makes the reference carry the
    constant errors of the monocular body fit (CoM vs feet: posture/lean, body model),
    which then cancel in :func:`static_balance_cue`."""
    fr = [f for f in frames if len(f.support_polygon_world_m) > 0 or f.feet_world_m is not None]
    with_feet = [f for f in fr if f.feet_world_m is not None]
    if fr and len(with_feet) >= MEASURED_COP_FRACTION * len(fr):
        fr = with_feet  # one kind of foot point: a few frames without sole points are left out
    if len(fr) < 3:
        return None
    st = static_mask(fr, params, keys=("body_com_world_m",))
    idx = np.nonzero(st)[0]
    if len(idx) < 3:
        return None
    t = np.array([f.stamp_s for f in fr])
    r_all = np.array([fr[i].body_com_world_m[:2] - _foot_reference(fr[i]) for i in idx])
    last = t[idx] >= t[idx[-1]] - params.calib_window_s
    idx, r = idx[last], r_all[last]
    dt = _dt(fr)
    if len(idx) < 3 or len(idx) * dt < params.calib_min_s:
        return None
    b = np.array([_foot_reference(fr[i]) for i in idx])
    off = np.median(r, axis=0)  # robust to single-frame fit / contact glitches
    # spread over every static unloaded frame (seconds: more of the fit's slow drift)
    dev = r_all - off
    cov = dev.T @ dev / len(dev)
    sd = float(np.sqrt(np.trace(cov) / 2.0))  # per axis
    return CopReference(off, sd, b.mean(axis=0), len(idx),
                        float(t[idx[-1]]), all(fr[i].feet_world_m is not None for i in idx), cov)


def static_balance_cue(frames: Sequence[MassFrame], body_mass_kg: float, params: MassParams,
                       hold: Optional[np.ndarray] = None,
                       reference: Optional[CopReference] = None) -> CueEstimate:
    """Moment balance about the CoP over the hold (see the module docstring); ``hold`` (N,)
    bool overrides :func:`hold_mask`. Hold frames without a base of support are skipped
    when the CoP is not measured. CoP: measured if every hold frame has one; else, with a
    ``reference`` (and ``use_cop_reference``, feet not moved), BoS centre + the calibrated
    offset (the differential balance); else the BoS centroid prior."""
    st = hold_mask(frames, params) if hold is None else np.asarray(hold, bool)
    return _balance_cue("static_balance", frames, body_mass_kg, params, st, reference,
                        params.balance_accelerations, params.min_static_s, "no static hold long enough")


def lift_mask(frames: Sequence[MassFrame], params: MassParams,
              hold: Optional[np.ndarray] = None, static: Optional[np.ndarray] = None) -> np.ndarray:
    """(N,) bool: the carried frames of the lift - before the first frame of the hold
    (:func:`hold_mask`; no hold yet: every frame so far) and not static. Frames after the
    hold are left out: during a put-down the object may already rest on its support while
    the hands are still on it. ``static`` (N,) bool: :func:`static_mask`, if already known."""
    if static is None:
        static = static_mask(frames, params)
    h = hold_mask(frames, params, static) if hold is None else np.asarray(hold, bool)
    end = int(np.argmax(h)) if h.any() else len(frames)
    out = ~np.asarray(static, bool)
    out[end:] = False
    return out


def dynamic_balance_cue(frames: Sequence[MassFrame], body_mass_kg: float, params: MassParams,
                        hold: Optional[np.ndarray] = None,
                        reference: Optional[CopReference] = None,
                        static: Optional[np.ndarray] = None) -> CueEstimate:
    """The balance of :func:`static_balance_cue` during the lift (:func:`lift_mask`), in
    its dynamic (ZMP) form: the hand wrench ``m (g + a_obj)`` at the object and the body's
    ``m_body (g + a_com)`` at its CoM must put the zero-moment point on the CoP (measured,
    or the CoP reference), ``sum_i m_i [(x_i - p)(g + a_i,z) - z_i a_i,xy] = 0``, least
    squares over the lift frames (at least ``min_lift_s``); the sigma of the static cue plus
    the spread of the per-frame residual (acceleration noise). The body's angular momentum
    about its own CoM is neglected, as in the hold. Accelerations are second derivatives of
    the tracked positions: with a monocular body estimate their noise dominates (see
    docs/mass.md: off by default, ``use_dynamic_balance``). The lift shares the CoP
    reference with the hold, so its errors are not independent of the static cue's.
    ``hold`` (N,) bool: the hold whose first frame ends the lift (default :func:`hold_mask`);
    ``static`` (N,) bool: :func:`static_mask`, if already known."""
    st = lift_mask(frames, params, hold, static)
    return _balance_cue("dynamic_balance", frames, body_mass_kg, params, st, reference,
                        True, params.min_lift_s, "no lift long enough", residual_sigma=True)


def _balance_cue(name: str, frames: Sequence[MassFrame], body_mass_kg: float, params: MassParams,
                 st: np.ndarray, reference: Optional[CopReference], accelerations: bool,
                 min_s: float, too_short: str, residual_sigma: bool = False) -> CueEstimate:
    """Moment balance about the CoP over the frames ``st`` (N,) bool (the body of
    :func:`static_balance_cue` / :func:`dynamic_balance_cue`); ``accelerations``: the ZMP
    terms; at least ``min_s`` [s] of frames, else a cue without an estimate, note
    ``too_short``; ``residual_sigma``: the fit's residual spread enters the sigma."""
    mb = check_finite_positive("body_mass_kg", body_mass_kg)
    has_cop = np.array([f.cop_world_m is not None and bool(np.all(np.isfinite(f.cop_world_m))) for f in frames])
    # measured CoP when (nearly) every frame has one; a few without (left out as implausible,
    # or not arrived) are dropped rather than switching the whole window to the BoS prior
    measured = bool(st.any()) and float(has_cop[st].mean()) >= MEASURED_COP_FRACTION
    if measured:
        st = st & has_cop
    else:
        st = st & np.array([len(f.support_polygon_world_m) > 0 for f in frames], bool)
        if params.use_cop_reference and reference is not None and reference.feet and st.any():
            # the reference's kind of foot point: a few frames without sole points (left out
            # as implausible, not arrived) are dropped rather than losing the reference
            has_feet = np.array([f.feet_world_m is not None for f in frames], bool)
            if float(has_feet[st].mean()) >= MEASURED_COP_FRACTION:
                st = st & has_feet
    if st.sum() * _dt(frames) < min_s or st.sum() < 2:
        return CueEstimate(name, math.nan, note=too_short)
    idx = np.nonzero(st)[0]
    sel = [frames[i] for i in idx]
    # accelerations (small in a hold) for the two-point-mass ZMP form of the balance
    if accelerations:
        a_c = _accel(frames, "body_com_world_m", params)[idx]
        a_o = _accel(frames, "object_pos_world_m", params)[idx]
    else:
        a_c = a_o = np.zeros((len(idx), 3))
    c3 = np.array([f.body_com_world_m for f in sel])
    x3 = np.array([f.object_pos_world_m for f in sel])
    c, x = c3[:, :2], x3[:, :2]
    mode, differential = "measured CoP", False
    if measured:
        p = np.array([f.cop_world_m[:2] for f in sel])
        sp = params.cop_sigma_m
    else:
        b = np.array([_bos_centre(f) for f in sel])
        usable, moved = False, math.nan
        if params.use_cop_reference and reference is not None:
            feet = all(f.feet_world_m is not None for f in sel)
            if feet or not reference.feet:   # the same kind of foot point as in the reference
                fc = np.array([_foot_reference(f) for f in sel]) if reference.feet else b
                moved = float(np.linalg.norm(fc.mean(axis=0) - reference.foot_centre_m))
                usable = moved <= params.calib_max_feet_shift_m
        if usable:
            mode = f"CoP reference ({reference.frames} unloaded frames{', sole points' if reference.feet else ''})"
            p = fc + reference.offset_m
            # the spread of c - f within the reference window and within the hold, each
            # taken as the error of its mean (not / sqrt(n): the slow drift of a monocular
            # fit is correlated over seconds), and the person's own CoP shift
            r = c - fc
            dev = r - r.mean(axis=0)
            cov_ref = reference.cov_m2 if reference.cov_m2 is not None else reference.sigma_m ** 2 * np.eye(2)
            cov = cov_ref + dev.T @ dev / len(dev) + params.cop_shift_sigma_m ** 2 * np.eye(2)
            differential = True
        else:
            mode = "CoP prior: BoS centroid" + ("" if reference is None or not params.use_cop_reference
                                                 else f" (feet moved {moved:.3f} m since the reference)"
                                                 if math.isfinite(moved) else " (no sole points)")
            p = b
            d_dir = x - p
            u = d_dir / np.maximum(np.linalg.norm(d_dir, axis=1, keepdims=True), 1e-9)
            ext = np.array([float(np.ptp(f.support_polygon_world_m @ ui)) for f, ui in zip(sel, u)])
            # a BoS without extent along the lever (one point, or a line across it) still
            # does not place the CoP better than a measurement would
            sp = max(float(np.mean(params.cop_prior_sigma_fraction * ext)), params.cop_sigma_m)
    # moment balance about p (horizontal), each point mass i contributing
    # (x_i - p)(g + a_i,z) - z_i a_i,xy  [m^2/s^2]; static: g (x_i - p). With the CoP
    # reference, p = fc + offset is right for the body term (the estimate's constant CoM
    # bias b cancels in c - p) but not for the object's lever x - p, where b would stay:
    # the measured offset is the person's own o plus b. The lever starts at
    # fc + w offset, w = s_o^2 / (s_o^2 + s_b^2) (the estimate of o from offset = o + b
    # with the priors o ~ N(0, stance_offset_sigma_m), b ~ N(0, com_bias_sigma_m)), whose
    # error has the variance s_o^2 s_b^2 / (s_o^2 + s_b^2)
    p_lever, lever_sigma = p, 0.0
    if differential:
        so2, sb2 = params.stance_offset_sigma_m ** 2, params.com_bias_sigma_m ** 2
        p_lever = fc + (so2 / (so2 + sb2)) * reference.offset_m
        lever_sigma = math.sqrt(so2 * sb2 / (so2 + sb2))
    d = (x - p_lever) * (G + a_o[:, 2:3]) - x3[:, 2:3] * a_o[:, :2]
    e = (c - p) * (G + a_c[:, 2:3]) - c3[:, 2:3] * a_c[:, :2]
    lever = float(np.sqrt(np.sum(d * d) / len(sel))) / G
    if lever < params.min_lever_m:
        return CueEstimate(name, math.nan, frames=len(sel),
                           note=f"lever {lever:.3f} m < {params.min_lever_m} m")
    # generalised least squares over the two horizontal axes: W = the inverse covariance
    # of the balance residual per frame (differential: the reference's and the hold's
    # spread per axis; else isotropic)
    W = np.linalg.inv(cov) if differential else np.eye(2) / sp ** 2
    dWd = float(np.einsum("ki,ij,kj->", d, W, d))
    m = -mb * float(np.einsum("ki,ij,kj->", e, W, d)) / dWd
    mp = max(m, 0.0)
    # errors of p are common to the frames (a bias, not averaged away), likewise the body
    # CoM / object position model errors: the per-frame sigma, not divided by sqrt(n).
    # With the CoP reference the body CoM's constant error cancels; what changes between the
    # reference and the hold (com_sigma_m each, independent) does not.
    com_term = mb * params.com_sigma_m * (math.sqrt(2.0) if differential else 1.0)
    lever_term = mp * lever_sigma
    # (mb + mp) sp / lever generalised: the per-frame information d' W d (not summed over
    # frames, the errors are correlated over seconds)
    cop_term = (mb + mp) / math.sqrt(dWd / len(sel)) * G
    sigma = math.sqrt(cop_term ** 2 + (com_term ** 2 + (mp * params.object_sigma_m) ** 2 + lever_term ** 2)
                      / lever ** 2)
    if residual_sigma:
        # the spread of the per-frame balance residual mb e + m d about the fit (e.g. the
        # noise of differentiated positions), as the error of m over ~n / 10 independent
        # samples (the grf_load cue's rule)
        r = mb * e + m * d
        sigma = math.hypot(sigma, math.sqrt(float(np.sum(r * r)) / float(np.sum(d * d)) / max(len(sel) / 10.0, 1.0)))
    return CueEstimate(name, m, sigma, frames=len(sel), note=mode)


def grf_load_cue(frames: Sequence[MassFrame], body_mass_kg: float, params: MassParams,
                 hold: Optional[np.ndarray] = None) -> CueEstimate:
    """Vertical Newton balance of person + object with a measured GRF (see module docstring);
    ``hold`` (N,) bool overrides :func:`hold_mask`."""
    mb = check_finite_positive("body_mass_kg", body_mass_kg)
    fz = np.array([math.nan if f.grf_vertical_N is None else f.grf_vertical_N for f in frames])
    ok = np.isfinite(fz) & (fz > 0.0)  # no support force (in the air, or a bad reading): no Newton balance
    if ok.sum() < params.min_grf_frames:
        return CueEstimate("grf_load", math.nan, note="no measured vertical GRF")
    st = (hold_mask(frames, params) if hold is None else np.asarray(hold, bool)) & ok
    quasi_static = st.sum() * _dt(frames) >= params.min_static_s
    if quasi_static:  # accelerations ~0: the best-conditioned frames (no differentiated noise)
        ok = st
    a_c = _accel(frames, "body_com_world_m", params)[:, 2]
    a_o = _accel(frames, "object_pos_world_m", params)[:, 2]
    y = fz[ok] - mb * (G + a_c[ok])
    xg = G + a_o[ok]
    m = float(y @ xg / (xg @ xg))
    res = y - m * xg
    # one wrong reading inside the plausible range (e.g. 100 N among 700 N) must not carry
    # the fit: residuals beyond 6 robust sigmas (MAD; at least the measurement noise) are
    # left out and the fit repeated
    dev = np.abs(res - np.median(res))
    inl = dev <= 6.0 * max(1.4826 * float(np.median(dev)), params.grf_sigma_N)
    if 2 <= inl.sum() < len(res):
        y, xg = y[inl], xg[inl]
        m = float(y @ xg / (xg @ xg))
        res = y - m * xg
    n = int(len(y))
    s_res = float(np.sqrt(res @ res / max(n - 1, 1)))
    # measurement noise averages over frames; the residual spread measures model error
    sigma = math.sqrt((params.grf_sigma_N / G) ** 2 / n + (s_res / G) ** 2 / max(n / 10.0, 1.0))
    return CueEstimate("grf_load", m, max(sigma, 1e-3), frames=n,
                       note="measured GRF, " + ("static frames" if quasi_static else "all carried frames"))


def kinematic_features(frames: Sequence[MassFrame], params: MassParams) -> Optional[KinematicFeatures]:
    """MACS signatures of the held frames; None with fewer than 3 frames."""
    if len(frames) < 3:
        return None
    t = np.array([f.stamp_s for f in frames])
    x = np.array([f.object_pos_world_m for f in frames])
    v = np.gradient(x, t, axis=0)
    a = _savgol_d2(x, t, params)
    both = np.array([f.hands_holding.all() for f in frames])
    return KinematicFeatures(float(both.mean()), float(np.max(np.linalg.norm(v, axis=1))),
                             float(np.max(np.linalg.norm(a, axis=1))),
                             float(np.max(np.linalg.norm(x - x[0], axis=1))), float(t[-1] - t[0]))


def kinematic_cue(features: Optional[KinematicFeatures], params: MassParams) -> CueEstimate:
    """Uncalibrated MACS prior: one hand -> lighter, both hands -> heavier (module docstring)."""
    if features is None:
        return CueEstimate("kinematic", math.nan, note="too few held frames")
    w = features.bimanual_fraction
    med = math.exp((1 - w) * math.log(params.kin_unimanual_median_kg) + w * math.log(params.kin_bimanual_median_kg))
    return CueEstimate("kinematic", med, kind="lognormal", sigma_log=params.kin_log_sigma, frames=1,
                       note=f"bimanual fraction {w:.2f} (uncalibrated prior)")


def static_mask(frames: Sequence[MassFrame], params: MassParams,
                keys: Sequence[str] = ("object_pos_world_m", "body_com_world_m")) -> np.ndarray:
    """(N,) bool: object and body CoM (the MassFrame fields ``keys``) slower than
    ``static_speed_mps`` (speeds from a quadratic Savitzky-Golay derivative over
    ``speed_window_s``, robust to tracking jitter)."""
    if len(frames) < 3:
        return np.zeros(len(frames), bool)
    t = np.array([f.stamp_s for f in frames])
    out = np.ones(len(frames), bool)
    for key in keys:
        x = np.array([getattr(f, key) for f in frames])
        v = _savgol_derivative(x, t, params.speed_window_s, order=2, deriv=1, min_window=3,
                               mode="nearest")  # no edge polyfits
        out &= np.linalg.norm(v, axis=1) < params.static_speed_mps
    return out


def hold_mask(frames: Sequence[MassFrame], params: MassParams,
              static: Optional[np.ndarray] = None) -> np.ndarray:
    """(N,) bool: the longest contiguous run of :func:`static_mask` frames - the hold itself,
    not the brief stops while the object is put down (then often resting on its support
    while the hands are still on it) - restricted to the frames whose object height is
    within ``hold_height_tol_m`` of the run's median (a slow put-down is "static" too).
    Non-static gaps of at most ``hold_gap_s`` inside a run are bridged (and kept out of
    the hold): a monocular body CoM or object track crosses the speed threshold for a few
    frames at a time in a still hold, which would otherwise cut the hold into pieces and
    leave the put-down as the longest one. ``static`` (N,) bool: :func:`static_mask`, if
    already known."""
    st = static_mask(frames, params) if static is None else np.asarray(static, bool)
    dt = _dt(frames)
    t = np.array([f.stamp_s for f in frames])
    joined = st.copy()
    for a, b in _runs(~st):
        # bounded by static frames on both sides, and not longer than hold_gap_s (to half a
        # frame) between them
        if 0 < a and b < len(st) and t[b] - t[a - 1] - dt <= params.hold_gap_s + 0.5 * dt:
            joined[a:b] = True
    out = np.zeros_like(st)
    runs = _runs(joined)
    if runs:
        a, b = max(runs, key=lambda r: r[1] - r[0])  # the first of the longest
        out[a:b] = True
    out &= st  # the bridged frames themselves are not static
    if out.any():  # a slow put-down can join the hold: keep the frames at the hold height
        z = np.array([f.object_pos_world_m[2] for f in frames])
        out &= np.abs(z - np.median(z[out])) <= params.hold_height_tol_m
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs (end exclusive) of the runs of True in a 1-D bool array."""
    edges = np.diff(np.concatenate([[0], np.asarray(mask, np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


def _dt(frames: Sequence[MassFrame]) -> float:
    """Typical frame spacing [s]: the median, so that frame counts x it are durations even
    across a gap (dropped frames, a carry between two unloaded stretches)."""
    if len(frames) < 2:
        return 0.0
    return float(np.median(np.diff([f.stamp_s for f in frames])))


#: Sampling gaps [s] up to this long inside a series (dropped or skipped frames) are bridged
#: by linear interpolation onto an even grid before a Savitzky-Golay derivative; a longer
#: gap (e.g. the seconds of a carry between two unloaded stretches) splits the series.
RESAMPLE_MAX_GAP_S = 0.25
#: Relative deviation of the frame spacing from its median still treated as even sampling.
EVEN_SPACING_TOL = 0.05


def _savgol_derivative(y: np.ndarray, t: np.ndarray, window_s: float, order: int, deriv: int,
                       min_window: int, mode: str = "interp") -> np.ndarray:
    """``deriv``-th time derivative of ``y`` (N,) or (N, k) sampled at the increasing times
    ``t`` (N,) [s]: a Savitzky-Golay filter of polynomial ``order`` over ``window_s`` (at least
    ``min_window`` samples, odd) per stretch without a gap over ``RESAMPLE_MAX_GAP_S``. The
    filter assumes even sampling: an unevenly sampled stretch (dropped frames) is resampled at
    its median spacing, filtered and read back at ``t``. A stretch shorter than the window
    gets finite differences (zero for a single sample)."""
    y, t = np.asarray(y, float), np.asarray(t, float)
    out = np.zeros_like(y)
    if len(t) < 2:
        return out
    d = np.diff(t)
    cuts = (np.flatnonzero(d > max(RESAMPLE_MAX_GAP_S, 1.5 * float(np.median(d)))) + 1).tolist()
    for a, b in zip([0] + cuts, cuts + [len(t)]):
        if b - a >= 2:
            out[a:b] = _savgol_stretch(y[a:b], t[a:b], window_s, order, deriv, min_window, mode)
    return out


def _savgol_stretch(y, t, window_s, order, deriv, min_window, mode):
    # imported here: importing core.mass (the physics node does, for the wire format) need not
    # load most of scipy; the mass node imports it at configure (the first hold stalled 5 s)
    from scipy.signal import savgol_filter
    d = np.diff(t)
    dt = float(np.median(d))
    win = max(min_window, int(round(window_s / max(dt, 1e-6))) | 1)
    if len(t) < win:
        for _ in range(deriv):
            y = np.gradient(y, t, axis=0)
        return y
    if np.all(np.abs(d - dt) <= EVEN_SPACING_TOL * dt):
        return savgol_filter(y, win, order, deriv=deriv, delta=dt, axis=0, mode=mode)
    n = int(round((t[-1] - t[0]) / dt)) + 1
    tg = np.linspace(t[0], t[-1], n)
    yg = np.interp(tg, t, y) if y.ndim == 1 else np.column_stack([np.interp(tg, t, c) for c in y.T])
    dg = savgol_filter(yg, win, order, deriv=deriv, delta=float(tg[1] - tg[0]), axis=0, mode=mode)
    return np.interp(t, tg, dg) if y.ndim == 1 else np.column_stack([np.interp(t, tg, c) for c in dg.T])


def _savgol_d2(y: np.ndarray, t: np.ndarray, params: MassParams) -> np.ndarray:
    """Second time derivative of ``y`` (N,) or (N, k) sampled at ``t`` [s] (cubic Savitzky-Golay
    over ``accel_window_s``, :func:`_savgol_derivative`)."""
    return _savgol_derivative(y, t, params.accel_window_s, order=3, deriv=2, min_window=5)


def _accel(frames, key: str, params: MassParams) -> np.ndarray:
    """(N, 3) accelerations [m/s^2] of a MassFrame position field."""
    t = np.array([f.stamp_s for f in frames])
    return _savgol_d2(np.array([getattr(f, key) for f in frames]), t, params)


# --------------------------------------------------------------------------- fusion
class MassPosterior:
    """Grid posterior of the object mass [kg] from cue likelihoods (log-uniform prior on
    [min_mass_kg, max_mass_kg])."""

    def __init__(self, params: MassParams):
        self.params = params
        h = params.grid_step_kg  # grid points at the cell centres of [min, max]
        self.grid_kg = np.arange(params.min_mass_kg + 0.5 * h, params.max_mass_kg, h)
        self._log_prior = -np.log(self.grid_kg)

    def fuse(self, cues: Sequence[CueEstimate]) -> tuple[float, float, tuple, np.ndarray]:
        """(median, std, (lo, hi) 1-sigma quantiles, class probabilities (3,)) of the posterior."""
        g = self.grid_kg
        logp = self._log_prior.copy()
        for c in cues:
            if c.usable:
                logp += c.log_likelihood(g)
        p = np.exp(logp - logp.max())
        p /= p.sum()
        cdf = np.cumsum(p) - 0.5 * p  # mass of each grid cell centred on its point
        q = np.interp([SIGMA_QUANTILES[0], 0.5, SIGMA_QUANTILES[1]], cdf, g)
        mean = float(p @ g)
        std = float(np.sqrt(max(p @ (g - mean) ** 2, 0.0)))
        probs = np.array([p[g < LIGHT_MAX_KG].sum(), p[(g >= LIGHT_MAX_KG) & (g <= HEAVY_MIN_KG)].sum(),
                          p[g > HEAVY_MIN_KG].sum()])
        return float(q[1]), std, (float(q[0]), float(q[2])), probs


@dataclass
class _Episode:
    frames: list = field(default_factory=list)
    reference: Optional[CopReference] = None   #: calibrated on the unloaded frames before it


class MassEstimator:
    """Streaming estimator for one person and one object.

    Call :meth:`update` once per frame with a :class:`MassFrame` whenever the body CoM and
    BoS are known, with ``carried`` saying whether the object is carried (lifted off its
    support; default: a hand holds it), and with ``None`` when there is no body data (a
    gap: the episode goes on if its next carried frame comes within ``episode_gap_s``).
    Implausible measurements (:meth:`_plausible`: a GRF <= 0 or above
    :data:`MAX_GRF_BODY_WEIGHTS` body weights, a CoP, BoS or object too far from the CoM) are
    left out of the frame and counted in :attr:`implausible_inputs`; a carried frame whose
    object position is left out counts as a gap. Frames that are not carried (object position may be NaN) are kept for
    ``calib_max_age_s``: at the lift, those ending ``calib_guard_s`` before it calibrate the
    CoP reference (:func:`cop_reference`). Returns a :class:`MassEstimate` for carried
    frames, None otherwise (nothing to publish). Putting the object down ends the episode;
    the next lift starts a new one (the mass may have changed). :attr:`last_estimate` keeps
    the final estimate of the last episode.
    """

    def __init__(self, body_mass_kg: float, params: Optional[MassParams] = None):
        self.body_mass_kg = check_finite_positive("body_mass_kg", body_mass_kg)
        self.params = (params or MassParams()).validated()
        self.posterior = MassPosterior(self.params)
        self._ep: Optional[_Episode] = None
        self._unloaded: list = []   # recent frames without the object (CoP reference)
        self.last_estimate: Optional[MassEstimate] = None
        self.episodes = 0
        #: measurements left out as implausible (a GRF <= 0 or above MAX_GRF_BODY_WEIGHTS x the
        #: weight of person + heaviest object; a CoP, BoS, sole point or object too far from the
        #: CoM: :meth:`_plausible`); what the last ones were
        self.implausible_inputs = 0
        self.last_implausible = ""

    @property
    def holding(self) -> bool:
        return self._ep is not None

    def _plausible(self, frame: MassFrame, carried: bool = True) -> Optional[MassFrame]:
        """``frame`` with implausible measurements removed, counted (:attr:`implausible_inputs`,
        what in :attr:`last_implausible`): a GRF <= 0 or above :data:`MAX_GRF_BODY_WEIGHTS`
        body weights, a CoP farther than :data:`MAX_COP_OFFSET_M` from the CoM, BoS vertices or
        sole points farther than :data:`MAX_SUPPORT_OFFSET_M` (the BoS then counts as unknown),
        an object farther than :data:`MAX_OBJECT_OFFSET_M` in a ``carried`` frame (NaN:
        :meth:`update` skips a carried frame with it). Distances are measured from the body
        CoM; a CoM farther than :data:`MAX_COM_RANGE_M` from the world origin makes the whole
        frame None (no reading)."""
        grf, cop, com = frame.grf_vertical_N, frame.cop_world_m, frame.body_com_world_m
        if float(np.linalg.norm(com)) > MAX_COM_RANGE_M:
            self.implausible_inputs += 1
            self.last_implausible = "body CoM"
            return None
        w_max = MAX_GRF_BODY_WEIGHTS * (self.body_mass_kg + self.params.max_mass_kg) * G

        def far(points, limit: float, dims: int = 2) -> bool:
            d = np.linalg.norm(np.asarray(points, float).reshape(-1, 3 if dims == 3 else 2)[:, :dims] - com[:dims], axis=1)
            return bool(d.size) and not bool(np.all(d <= limit))  # NaN distances count as far

        # (NaN is "not measured this frame", not implausible)
        bad = {"GRF": grf is not None and math.isfinite(grf) and not 0.0 < grf <= w_max,
               "CoP": cop is not None and bool(np.all(np.isfinite(cop))) and far(cop[:2], MAX_COP_OFFSET_M),
               "base of support": far(frame.support_polygon_world_m, MAX_SUPPORT_OFFSET_M),
               "sole points": frame.feet_world_m is not None and far(frame.feet_world_m, MAX_SUPPORT_OFFSET_M),
               "object position": carried and bool(np.all(np.isfinite(frame.object_pos_world_m))) and
               far(frame.object_pos_world_m, MAX_OBJECT_OFFSET_M, dims=3)}
        what = [k for k, v in bad.items() if v]
        if not what:
            return frame
        self.implausible_inputs += len(what)
        self.last_implausible = ", ".join(what)
        return replace(frame, grf_vertical_N=None if bad["GRF"] else grf, cop_world_m=None if bad["CoP"] else cop,
                       support_polygon_world_m=np.zeros((0, 2)) if bad["base of support"]
                       else frame.support_polygon_world_m,
                       feet_world_m=None if bad["sole points"] else frame.feet_world_m,
                       object_pos_world_m=np.full(3, np.nan) if bad["object position"] else frame.object_pos_world_m)

    def reset(self) -> None:
        """Forget the episode and the unloaded frames (e.g. another person)."""
        self._ep = None
        self._unloaded = []

    def update(self, frame: Optional[MassFrame], carried: Optional[bool] = None) -> Optional[MassEstimate]:
        """Feed one frame; returns the fused estimate of the current hold, or None when there
        is none to give: ``frame`` None (no data this frame: a gap, which keeps the hold up to
        ``episode_gap_s``), a frame with an implausible body CoM, object or support
        (:meth:`_plausible`; ``last_implausible`` says what), an implausible object position
        in a carried frame (a gap), or a frame not carried (``carried``, default: any hand
        holding; it calibrates the CoP reference and ends the hold). ``frame.stamp_s`` [s]
        must increase within the unloaded frames and within a hold (:class:`StampError`);
        a carried frame without a finite object position is an InputValueError."""
        t0 = time.perf_counter()
        if frame is not None and carried is None:
            carried = bool(frame.hands_holding.any())
        if frame is not None and carried and not np.all(np.isfinite(frame.object_pos_world_m)):
            raise InputValueError(f"object_pos_world_m: expected a finite position [m] in a carried frame, "
                                  f"got {frame.object_pos_world_m}")
        if frame is None:
            return None  # no data this frame: a gap inside a hold keeps it (episode_gap_s)
        frame = self._plausible(frame, bool(carried))
        if frame is None:
            return None  # an absurd body CoM: no reading this frame
        if carried and not np.all(np.isfinite(frame.object_pos_world_m)):
            return None  # an implausible object position: a gap, like a frame without data
        if not carried:
            self._ep = None
            u = self._unloaded
            if u and frame.stamp_s <= u[-1].stamp_s:
                raise StampError(f"stamp_s: expected > {u[-1].stamp_s} s (increasing), got {frame.stamp_s}")
            u.append(frame)
            while u[-1].stamp_s - u[0].stamp_s > self.params.calib_max_age_s:
                u.pop(0)
            return None
        if self._ep is not None and self._ep.frames and \
                frame.stamp_s - self._ep.frames[-1].stamp_s > self.params.episode_gap_s:
            self._ep = None  # the hold's data broke off for longer than episode_gap_s: a new episode
        if self._ep is None:
            p = self.params
            recent = [f for f in self._unloaded
                      if frame.stamp_s - p.calib_max_age_s <= f.stamp_s <= frame.stamp_s - p.calib_guard_s]
            self._ep = _Episode(reference=cop_reference(recent, self.params))
            self.episodes += 1
        fr = self._ep.frames
        if fr and frame.stamp_s <= fr[-1].stamp_s:
            raise StampError(f"stamp_s: expected > {fr[-1].stamp_s} s (increasing), got {frame.stamp_s}")
        fr.append(frame)
        while fr[-1].stamp_s - fr[0].stamp_s > self.params.max_episode_s:
            fr.pop(0)
        est = self.estimate(fr, self._ep.reference)
        est.compute_ms = (time.perf_counter() - t0) * 1e3
        self.last_estimate = est
        return est

    def estimate(self, frames: Sequence[MassFrame], reference: Optional[CopReference] = None) -> MassEstimate:
        """Fused estimate over a held episode ``frames`` (batch form of :meth:`update`;
        ``reference`` from :func:`cop_reference` on the unloaded frames before it)."""
        if not frames:
            raise InputValueError("frames: expected at least one MassFrame, got none")
        p = self.params
        cues = {}
        static = static_mask(frames, p)
        hold = hold_mask(frames, p, static)
        if p.use_static_balance:
            cues["static_balance"] = static_balance_cue(frames, self.body_mass_kg, p, hold, reference)
        if p.use_dynamic_balance:
            cues["dynamic_balance"] = dynamic_balance_cue(frames, self.body_mass_kg, p, hold, reference, static)
        if p.use_grf:
            cues["grf_load"] = grf_load_cue(frames, self.body_mass_kg, p, hold)
        feats = kinematic_features(frames, p)
        if p.use_kinematic:
            cues["kinematic"] = kinematic_cue(feats, p)
        med, std, iv, probs = self.posterior.fuse(list(cues.values()))
        last = frames[-1]
        return MassEstimate(last.stamp_s, med, std, iv, MASS_CLASSES[int(np.argmax(probs))], probs,
                            last.object_pos_world_m.copy(), cues, feats, last.hands_holding.copy())
