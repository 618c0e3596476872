"""Foot contact and motion state (PhysCap Stage II, dissertation Sec. 3.4.2).

Per person and frame: contact probabilities of the four contact points
``CONTACT_POINTS = (l_heel, l_forefoot, r_heel, r_forefoot)`` and the stationary /
non-stationary motion state, as a :class:`ContactEstimate`. The refinement of eq. (3.5)
(flag AND height < psi, or floor collision) belongs to the physics stage, not here.

The labelling rule (Sec. 3.4.2), one implementation used by training and by the geometric
estimator: a foot point is in contact when its speed < ``velocity_threshold_mps`` (5 cm/s) and
its height < its reference height + ``height_margin_m`` (5 cm), the reference being the average
height over the first ``reference_frames`` (10) frames ("when both feet touch the ground") or
given; the pose is stationary when the root speed < ``root_speed_threshold_mps`` (phi_v; the
dissertation gives no value, we use 0.2 m/s). Speeds are causal backward differences over
``velocity_window`` frames (see :func:`causal_speed`).

Two estimators, one output type:

* :class:`LearnedContactEstimator`: the temporal 1D CNN (:mod:`.contact_cnn`) over the last
  7 frames of 2D keypoints, canonicalised by the intrinsics ((u - cx)/fx, (v - cy)/fy; Neural
  PhysCap Sec. 4.3.2) and made root-relative (see :func:`keypoint_window_features`), run with
  onnxruntime. Causal; the window resets on stamp gaps.
* :class:`GeometricContactEstimator`: the labelling rule with hysteresis on world-frame foot
  points (from the kinematic fit), or - cruder - on the keypoints' hip-centred 3D placed by the
  naive reprojection root (:func:`keypoints_to_world`). Needs no model.
"""
from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
from scipy.special import expit

from .camera import check_K, check_transform, solve_root_translation, transform_points
from .errors import (InputShapeError, InputValueError, ModelNotFoundError, ParameterError,
                     check_bool, check_finite_positive, check_int, check_number, check_shape)
from .landmarks import LANDMARK_INDEX, NUM_LANDMARKS
from .types import CameraIntrinsics, PersonKeypoints

CONTACT_POINTS = ("l_heel", "l_forefoot", "r_heel", "r_forefoot")
#: BlazePose landmarks standing for the contact points when only keypoints are known.
CONTACT_LANDMARKS = (LANDMARK_INDEX["left_heel"], LANDMARK_INDEX["left_foot_index"],
                     LANDMARK_INDEX["right_heel"], LANDMARK_INDEX["right_foot_index"])
HIPS = (LANDMARK_INDEX["left_hip"], LANDMARK_INDEX["right_hip"])
SHOULDERS = (LANDMARK_INDEX["left_shoulder"], LANDMARK_INDEX["right_shoulder"])
WINDOW = 7
#: Usable landmarks (finite, confidence >= min_confidence) the latest frame needs for a
#: learned estimate to count as valid (fewer: the person is not seen; a best effort only).
MIN_EVIDENCE = 4
#: Channels of the learned model's input: 33 x-coordinates, 33 y, 33 confidences, the hip
#: midpoint track (x, y) and the log apparent-size ratio (see :func:`keypoint_window_features`).
FEATURE_CHANNELS = 3 * NUM_LANDMARKS + 3
DEFAULT_MODEL = Path(__file__).resolve().parents[1] / "data" / "contact_cnn.onnx"
#: Frame rate [1/s] a learned model is taken to be trained at when its metadata
#: (``fps_trained`` in the JSON next to it) does not say.
DEFAULT_TRAINED_FPS = 30.0
#: A window sample time within this fraction of the trained frame spacing of a frame's stamp
#: takes that frame as it is (no interpolation): at the trained rate the window is the last
#: frames themselves while the stamps jitter by up to +-5 ms (10 ms at 30 fps: a sample lands
#: within the difference of two frames' jitters).
SNAP_FRACTION = 0.3
#: Id swaps (:func:`body_jumped`): a person's hip midpoint farther than this many body sizes
#: (the larger of torso length and shoulder width, pixels) from where its last two torso
#: sightings' velocity puts it, or, with one sighting, farther than max(this,
#: :data:`JUMP_SIZES_PER_S` x the time since) from it, or whose size changes by more than
#: :data:`JUMP_SIZE_RATIO`, is another person under the same id, not a motion (the window
#: does not mix the two). 12 sizes per second is ~6 m/s for a 0.5 m torso.
JUMP_TORSO_LENGTHS = 1.0
JUMP_SIZES_PER_S = 12.0
JUMP_SIZE_RATIO = 1.5


@dataclass
class ContactEstimate:
    """Stage II output for one person and frame.

    ``prob`` (4,) contact probabilities in [0, 1], order :data:`CONTACT_POINTS`;
    ``contact`` (4,) bool decisions; ``stationary_prob`` in [0, 1] and ``stationary`` bool;
    ``valid`` False while the estimator is warming up (window not full / no reference
    heights yet) - the values are then a best effort; ``position_world_m`` (4, 3) contact point
    positions if the estimator knew them (geometric), else None.
    """
    stamp_ns: int
    person_id: str
    prob: np.ndarray
    contact: np.ndarray
    stationary_prob: float
    stationary: bool
    valid: bool
    position_world_m: Optional[np.ndarray] = None


@dataclass(frozen=True)
class ContactRule:
    """Thresholds of the Sec. 3.4.2 labelling rule (see the module docstring)."""
    velocity_threshold_mps: float = 0.05
    height_margin_m: float = 0.05
    reference_frames: int = 10
    root_speed_threshold_mps: float = 0.2
    velocity_window: int = 1

    def validate(self) -> None:
        for name in ("velocity_threshold_mps", "height_margin_m", "root_speed_threshold_mps"):
            check_finite_positive(name, getattr(self, name))
        for name in ("reference_frames", "velocity_window"):
            check_int(name, getattr(self, name), 1)

    def contact(self, height_m, speed_mps, reference_height_m) -> np.ndarray:
        """The contact predicate on broadcastable arrays: speed < v_th and h < h_ref + margin."""
        return ((np.asarray(speed_mps) < self.velocity_threshold_mps)
                & (np.asarray(height_m) < np.asarray(reference_height_m) + self.height_margin_m))

    def stationary(self, root_speed_mps) -> np.ndarray:
        return np.asarray(root_speed_mps) < self.root_speed_threshold_mps


def causal_speed(positions_m, dt_s: float, window: int = 1) -> np.ndarray:
    """Speed [m/s] of (T, ..., 3) positions by causal backward differences over ``window`` frames.

    ``speed[t] = |p[t] - p[t-k]| / (k dt)`` with ``k = min(window, t)``; ``speed[0]`` repeats
    ``speed[1]`` (0 for a single frame). NaN positions give NaN speeds.
    """
    p = np.asarray(positions_m, float)
    if p.ndim < 2 or p.shape[-1] != 3:
        raise InputShapeError(f"positions_m: expected shape (T, ..., 3), got {p.shape}")
    dt = check_finite_positive("dt_s", dt_s)
    if int(window) < 1:
        raise ParameterError(f"window: expected >= 1, got {window}")
    T = p.shape[0]
    out = np.zeros(p.shape[:-1])
    if T < 2:
        return out
    for t in range(1, T):
        k = min(int(window), t)
        out[t] = np.linalg.norm(p[t] - p[t - k], axis=-1) / (k * dt)
    out[0] = out[1]
    return out


def label_sequence(foot_points_world_m, root_world_m, fps: float, rule: ContactRule = ContactRule(),
                   reference_height_m=None, up=(0.0, 0.0, 1.0)):
    """Ground-truth style labels of a whole sequence by the Sec. 3.4.2 rule.

    ``foot_points_world_m`` (T, 4, 3) [m] in :data:`CONTACT_POINTS` order, ``root_world_m``
    (T, 3) [m], ``fps`` [Hz]; heights are along ``up`` (world z). ``reference_height_m`` (4,)
    overrides the first-frames average. Returns ``(contact (T, 4) bool, stationary (T,) bool)``.
    """
    f = np.asarray(foot_points_world_m, float)
    r = np.asarray(root_world_m, float)
    check_shape("foot_points_world_m", f, (None, len(CONTACT_POINTS), 3))
    check_shape("root_world_m", r, (f.shape[0], 3))
    rule.validate()
    if f.shape[0] == 0:
        raise InputShapeError("foot_points_world_m: expected at least 1 frame, got 0")
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(r))):
        raise InputValueError("label_sequence: positions must be finite")
    upv = _unit("up", up)
    dt = 1.0 / check_finite_positive("fps", fps)
    h = f @ upv
    ref = (h[:rule.reference_frames].mean(0) if reference_height_m is None
           else _vec4("reference_height_m", reference_height_m))
    contact = rule.contact(h, causal_speed(f, dt, rule.velocity_window), ref)
    stationary = rule.stationary(causal_speed(r, dt, rule.velocity_window))
    return contact, stationary


def _unit(name: str, v) -> np.ndarray:
    v = np.asarray(v, float)
    check_shape(name, v, (3,))
    n = np.linalg.norm(v)
    if not np.isfinite(n) or n < 1e-9:
        raise ParameterError(f"{name}: expected a finite non-zero 3-vector, got {v.tolist()}")
    return v / n


def _vec4(name: str, v) -> np.ndarray:
    v = np.asarray(v, float)
    check_shape(name, v, (len(CONTACT_POINTS),))
    if not np.all(np.isfinite(v)):
        raise ParameterError(f"{name}: expected finite values, got {v.tolist()}")
    return v


# ----------------------------------------------------------------------------- keypoints -> world
def keypoints_to_world(person: PersonKeypoints, intrinsics, T_world_cam) -> np.ndarray:
    """Absolute world landmarks (33, 3) [m] of one person from its keypoints (crude path).

    Uses ``xyz_cam_m`` when present, else places ``xyz_rel_cam_m`` with the naive reprojection
    root (:func:`~mocap_nodes.core.camera.solve_root_translation`) - per-frame root jitter and
    scale bias of the monocular estimate go straight into the heights and speeds, so this is
    much cruder than feeding the kinematic fit's foot points. ``T_world_cam`` (4, 4) maps camera
    optical points into the world. Raises :class:`SolverError`/:class:`InputValueError` when
    the root cannot be placed.
    """
    T = check_transform("T_world_cam", T_world_cam)
    if person.xyz_cam_m is not None and np.all(np.isfinite(person.xyz_cam_m[list(CONTACT_LANDMARKS) + list(HIPS)])):
        X = np.asarray(person.xyz_cam_m, float)
    else:
        K = check_K(intrinsics.K if isinstance(intrinsics, CameraIntrinsics) else intrinsics)
        t = solve_root_translation(person.xyz_rel_cam_m, person.uv_px, person.confidence, K)
        X = np.asarray(person.xyz_rel_cam_m, float) + t
    return transform_points(T, X)


# ----------------------------------------------------------------------------- geometric
#: Largest ``max_gap_s`` [s] (a window that survives any gap is meaningless beyond it).
MAX_GAP_S = 1.0e6


def _gap_ns(max_gap_s: float) -> int:
    """``max_gap_s`` [s] as integer ns; ParameterError unless finite, > 0 and <= MAX_GAP_S."""
    v = check_finite_positive("max_gap_s", max_gap_s)
    if v > MAX_GAP_S:
        raise ParameterError(f"max_gap_s must be <= {MAX_GAP_S:g} s, got {v}")
    return int(v * 1e9)


class GeometricContactEstimator:
    """The Sec. 3.4.2 rule on 3D foot points, online, with hysteresis; no model needed.

    Per frame :meth:`update` takes the world foot points (4, 3) [m] (order
    :data:`CONTACT_POINTS`; e.g. the kinematic fit's contact frames) and the root (3,) [m].
    A point enters contact when the rule holds, and leaves it only when its speed exceeds
    ``hysteresis_speed_factor`` x the threshold or its height the threshold +
    ``hysteresis_height_m``; the stationary flag likewise with the root speed. ``prob`` is a
    soft score of the same rule (product of logistic margins on speed and height), so it can
    sit below 0.5 while the hysteresis keeps ``contact`` True. Reference heights: given
    (``reference_height_m``, e.g. zeros for sole frames on a known floor) or the average of
    the first ``rule.reference_frames`` frames after a reset (``valid`` False until then).
    Gaps > ``max_gap_s`` or stamps going backwards reset the state.
    """

    def __init__(self, rule: ContactRule = ContactRule(), reference_height_m=None,
                 hysteresis_speed_factor: float = 1.5, hysteresis_height_m: float = 0.02,
                 max_gap_s: float = 0.25, up=(0.0, 0.0, 1.0)):
        rule.validate()
        self.rule = rule
        self.reference_height_m = None if reference_height_m is None else _vec4("reference_height_m", reference_height_m)
        if not (np.isfinite(hysteresis_speed_factor) and hysteresis_speed_factor >= 1.0):
            raise ParameterError(f"hysteresis_speed_factor: expected >= 1, got {hysteresis_speed_factor}")
        if not (np.isfinite(hysteresis_height_m) and hysteresis_height_m >= 0.0):
            raise ParameterError(f"hysteresis_height_m: expected >= 0, got {hysteresis_height_m}")
        self.speed_factor = float(hysteresis_speed_factor)
        self.height_hyst = float(hysteresis_height_m)
        self.max_gap_ns = _gap_ns(max_gap_s)
        self.up = _unit("up", up)
        self._state: dict[str, dict] = {}
        self.resets = 0

    def reset(self, person_id: Optional[str] = None) -> None:
        """Forget one person's history (all when None)."""
        if person_id is None:
            self._state.clear()
        else:
            self._state.pop(person_id, None)

    def update(self, stamp_ns: int, foot_points_world_m, root_world_m, person_id: str = "") -> ContactEstimate:
        """One frame: ``foot_points_world_m`` (4, 3) [m], ``root_world_m`` (3,) [m], stamp [ns].

        Until ``rule.reference_frames`` frames are seen the reference is the running mean of the
        heights so far (``valid`` False). Raises InputShapeError / InputValueError (non-finite)."""
        f = np.asarray(foot_points_world_m, float)
        r = np.asarray(root_world_m, float)
        check_shape("foot_points_world_m", f, (len(CONTACT_POINTS), 3))
        check_shape("root_world_m", r, (3,))
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(r))):
            raise InputValueError("geometric contacts: foot points and root must be finite")
        st = self._state.get(person_id)
        if st is not None and not 0 < stamp_ns - st["stamps"][-1] <= self.max_gap_ns:
            self.resets += 1
            st = None
        if st is None:
            k = self.rule.velocity_window + 1
            st = {"stamps": deque(maxlen=k), "feet": deque(maxlen=k), "root": deque(maxlen=k),
                  "h_sum": np.zeros(4), "n": 0, "contact": np.zeros(4, bool), "stationary": False}
            self._state[person_id] = st
        st["stamps"].append(int(stamp_ns))
        st["feet"].append(f)
        st["root"].append(r)
        h = f @ self.up
        if st["n"] < self.rule.reference_frames:
            st["h_sum"] += h
            st["n"] += 1
        ref = self.reference_height_m if self.reference_height_m is not None else st["h_sum"] / st["n"]
        valid = self.reference_height_m is not None or st["n"] >= self.rule.reference_frames
        if len(st["stamps"]) >= 2:
            dt = (st["stamps"][-1] - st["stamps"][0]) * 1e-9
            v_feet = np.linalg.norm(st["feet"][-1] - st["feet"][0], axis=-1) / dt
            v_root = float(np.linalg.norm(st["root"][-1] - st["root"][0]) / dt)
        else:   # first frame: no speed yet - assume at rest (documented warm-up, valid False)
            v_feet, v_root, valid = np.zeros(4), 0.0, False
        rule = self.rule
        enter = rule.contact(h, v_feet, ref)
        stay = (v_feet < rule.velocity_threshold_mps * self.speed_factor) & \
               (h < ref + rule.height_margin_m + self.height_hyst)
        st["contact"] = np.where(st["contact"], stay, enter)
        stay_still = v_root < rule.root_speed_threshold_mps * self.speed_factor
        st["stationary"] = bool(stay_still if st["stationary"] else rule.stationary(v_root))
        v_scale, h_scale = 0.25 * rule.velocity_threshold_mps, 0.25 * rule.height_margin_m
        prob = (expit((rule.velocity_threshold_mps - v_feet) / v_scale)
                * expit((ref + rule.height_margin_m - h) / h_scale))
        s_prob = float(expit((rule.root_speed_threshold_mps - v_root) / (0.25 * rule.root_speed_threshold_mps)))
        return ContactEstimate(int(stamp_ns), person_id, prob, st["contact"].copy(), s_prob,
                               st["stationary"], bool(valid), f.copy())

    def update_from_keypoints(self, stamp_ns: int, person: PersonKeypoints, intrinsics,
                              T_world_cam) -> ContactEstimate:
        """Crude keypoint-only path: landmarks 29/31/30/32 as contact points, hip midpoint as
        root, placed in the world by :func:`keypoints_to_world`."""
        X = keypoints_to_world(person, intrinsics, T_world_cam)
        return self.update(stamp_ns, X[list(CONTACT_LANDMARKS)], X[list(HIPS)].mean(0), person.person_id)


# ----------------------------------------------------------------------------- learned
def keypoint_window_features(uv_px, confidence, K, min_confidence: float = 0.1) -> np.ndarray:
    """Input of the CNN, (3*33 + 3, W), from a causal window of 2D keypoints.

    ``uv_px`` (W, 33, 2) [px], ``confidence`` (W, 33), ``K`` (3, 3). Steps: canonicalise
    ((u - cx)/fx, (v - cy)/fy; Neural PhysCap Sec. 4.3.2), subtract the hip midpoint of the
    *last* frame (so the window is root-relative but keeps the root's image motion - the cue of
    the motion state), divide by the last frame's hip-to-shoulder-midpoint length (scale
    invariance against the distance to the camera; falls back to the window median, then 1).
    Landmarks with confidence < ``min_confidence`` or non-finite pixels are zeroed, their
    confidence channel set to 0. Channel layout: x_0..x_32, y_0..y_32, c_0..c_32, then three
    global channels: the hip midpoint (x, y) in the same units (0 where the hips are missing)
    and ``log(size_t / size_last)``, the apparent-size change against the last frame (RMS
    spread about the centroid of the landmarks valid in both frames; 0 with < 4 of them) -
    the cue of motion along the optical axis, which 2D positions alone barely show.
    """
    uv = np.asarray(uv_px, float)
    c = np.asarray(confidence, float)
    if uv.ndim != 3 or uv.shape[1:] != (NUM_LANDMARKS, 2):
        raise InputShapeError(f"uv_px: expected shape (W, {NUM_LANDMARKS}, 2), got {uv.shape}")
    check_shape("confidence", c, uv.shape[:2])
    return _window_features(uv, c, check_K(K), float(min_confidence))


def _usable(uv: np.ndarray, c: np.ndarray, min_confidence: float) -> np.ndarray:
    """Landmarks the features use: finite pixels and confidence >= ``min_confidence``."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(uv).all(-1) & (c >= min_confidence)     # NaN confidence compares False


#: camera rolls below this [rad] count as upright (no rotation of the features)
UPRIGHT_ROLL_RAD = 1e-6


def upright_rotation(T_world_cam) -> Optional[np.ndarray]:
    """(2, 2) rotation of normalised image coordinates (x right, y down) that turns the
    image of a camera rolled about its optical axis upright: world up (z) then points to -y,
    as in the upright views the contact CNN was trained on. ``T_world_cam`` (4, 4) camera
    optical frame -> world [m]. None for an upright camera (roll below UPRIGHT_ROLL_RAD), for
    one looking straight up or down (roll undefined), or for ``T_world_cam`` None."""
    if T_world_cam is None:
        return None
    up = check_transform("T_world_cam", T_world_cam)[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # world up, camera axes
    if float(np.hypot(up[0], up[1])) < 1e-3:
        return None
    roll = float(np.arctan2(up[0], -up[1]))  # 0: up = -y (upright); pi/2: up = +x; pi: upside down
    if abs(roll) < UPRIGHT_ROLL_RAD:
        return None
    c, s = np.cos(roll), np.sin(roll)
    return np.array([[c, s], [-s, c]])


def _window_features(uv: np.ndarray, c: np.ndarray, K: np.ndarray, min_confidence: float,
                     R_up: Optional[np.ndarray] = None) -> np.ndarray:
    """:func:`keypoint_window_features` on validated inputs (the per-frame hot path);
    ``R_up``: :func:`upright_rotation` of the camera (None = upright)."""
    ok = _usable(uv, c, min_confidence)
    okf = ok.astype(float)
    xy = (uv - K[[0, 1], [2, 2]]) / K[[0, 1], [0, 1]]
    if R_up is not None:
        xy = xy @ R_up.T
    xy[~ok] = 0.0
    hip, sho = _pair_mean(xy, okf, HIPS), _pair_mean(xy, okf, SHOULDERS)
    torso = np.sqrt(np.sum((sho - hip) ** 2, -1))
    root = hip[-1] if ok[-1, list(HIPS)].any() else _last_finite(hip)
    good = np.isfinite(torso) & (torso > 1e-6)
    scale = torso[-1] if good[-1] else (float(np.median(torso[good])) if good.any() else 1.0)
    rel = (xy - root) * (okf[..., None] / scale)
    hip_rel = np.where(np.isfinite(hip), (hip - root) / scale, 0.0)
    both = okf * okf[-1]
    n = both.sum(1)
    wts = both / np.maximum(n, 1.0)[:, None]
    cen_t = np.einsum("wj,wjk->wk", wts, xy)
    cen_l = wts @ xy[-1]
    spread_t = np.einsum("wj,wj->w", wts, np.sum((xy - cen_t[:, None]) ** 2, -1))
    spread_l = np.einsum("wj,wj->w", wts, np.sum((xy[-1][None] - cen_l[:, None]) ** 2, -1))
    valid = (n >= 4) & (spread_t > 1e-12) & (spread_l > 1e-12)
    log_size = np.zeros(len(uv))
    log_size[valid] = 0.5 * np.log(spread_t[valid] / spread_l[valid])
    return np.concatenate([rel[..., 0].T, rel[..., 1].T, np.where(ok, c, 0.0).T, hip_rel.T, log_size[None]], axis=0)


def sequence_features(uv_px, confidence, K, min_confidence: float = 0.1) -> np.ndarray:
    """(T, 99, 7) CNN inputs of a whole sequence (T, 33, 2) / (T, 33): each frame with its causal
    window, padded at the start by repeating the first frame - exactly what
    :class:`LearnedContactEstimator` feeds online for a sequence at the model's trained frame
    rate (used for training and evaluation)."""
    uv = np.asarray(uv_px, float)
    c = np.asarray(confidence, float)
    if uv.ndim != 3:
        raise InputShapeError(f"uv_px: expected shape (T, {NUM_LANDMARKS}, 2), got {uv.shape}")
    out = np.zeros((len(uv), FEATURE_CHANNELS, WINDOW), np.float32)
    for t in range(len(uv)):
        idx = np.clip(np.arange(t - WINDOW + 1, t + 1), 0, None)
        out[t] = keypoint_window_features(uv[idx], c[idx], K, min_confidence)
    return out


def _pair_mean(xy: np.ndarray, okf: np.ndarray, pair) -> np.ndarray:
    """(W, 2) mean of the valid landmarks of ``pair`` per frame (``xy`` zero where invalid,
    ``okf`` 0/1 validity), NaN where none is valid."""
    m = okf[:, list(pair)]
    n = m.sum(1)
    s = xy[:, pair[0]] * m[:, :1] + xy[:, pair[1]] * m[:, 1:]
    out = s / np.maximum(n, 1.0)[:, None]
    out[n == 0] = np.nan
    return out


def _last_finite(a: np.ndarray) -> np.ndarray:
    fin = np.where(np.all(np.isfinite(a), axis=1))[0]
    return a[fin[-1]] if len(fin) else np.zeros(a.shape[1])


@dataclass
class _Track:
    """One person's recent frames: the last ``WINDOW`` without resampling, else those that
    cover the last ``WINDOW - 1`` trained frame spacings (pruned in :meth:`prune`)."""
    stamps: deque = field(default_factory=deque)
    uv: deque = field(default_factory=deque)
    conf: deque = field(default_factory=deque)
    #: (stamp [ns], hip midpoint [px], size [px]) of the last frame with a usable torso, and
    #: the hip midpoint's velocity [px/s] between the last two such frames (id-swap rule)
    torso: Optional[tuple] = None
    torso_velocity: Optional[np.ndarray] = None

    def see_torso(self, stamp_ns: int, ref, max_gap_ns: int) -> None:
        """Note this frame's :func:`torso_reference` (None: not visible, nothing changes)."""
        if ref is None:
            return
        if self.torso is not None and 0 < stamp_ns - self.torso[0] <= max_gap_ns:
            self.torso_velocity = (ref[0] - self.torso[1]) / ((stamp_ns - self.torso[0]) * 1e-9)
        else:
            self.torso_velocity = None
        self.torso = (int(stamp_ns), ref[0], ref[1])

    def prune(self, oldest_needed_ns: int) -> None:
        """Drop the frames before the last one at or before ``oldest_needed_ns``."""
        while len(self.stamps) > 1 and self.stamps[1] <= oldest_needed_ns:
            self.stamps.popleft()
            self.uv.popleft()
            self.conf.popleft()


def torso_reference(uv_px, confidence, min_confidence: float = 0.1):
    """(hip midpoint (2,) [px], body size [px]: the larger of the torso length, hip midpoint
    to shoulder midpoint, and the shoulder width) of one frame's landmarks, None unless both
    hips and both shoulders are usable."""
    uv, c = np.asarray(uv_px, float), np.asarray(confidence, float)
    idx = list(HIPS + SHOULDERS)
    if not _usable(uv[idx], c[idx], min_confidence).all():
        return None
    hip, sho = uv[list(HIPS)].mean(axis=0), uv[list(SHOULDERS)].mean(axis=0)
    size = max(float(np.linalg.norm(sho - hip)), float(np.linalg.norm(uv[SHOULDERS[0]] - uv[SHOULDERS[1]])))
    return (hip, size) if size > 1.0 else None


def body_jumped(ref, cur, dt_s: float, velocity_px_s=None) -> bool:
    """True when the person of :func:`torso_reference` ``cur`` cannot be the one of ``ref``
    seen ``dt_s`` [s] before (``velocity_px_s`` (2,): its hip midpoint's velocity then, None
    if unknown): see :data:`JUMP_TORSO_LENGTHS`. False when either is None."""
    if ref is None or cur is None:
        return False
    (ha, sa), (hb, sb) = ref, cur
    size = max(sa, sb)
    if size > JUMP_SIZE_RATIO * min(sa, sb):
        return True
    dt = max(float(dt_s), 0.0)
    if velocity_px_s is not None:
        pred, limit = ha + np.asarray(velocity_px_s, float) * dt, JUMP_TORSO_LENGTHS * size
    else:
        pred, limit = ha, max(JUMP_TORSO_LENGTHS, JUMP_SIZES_PER_S * dt) * size
    return bool(np.linalg.norm(hb - pred) > limit)


def resampled_window(stamps_ns: Sequence[int], uv_px: Sequence[np.ndarray], confidence: Sequence[np.ndarray],
                     spacing_ns: int, min_confidence: float, snap_ns: int = 0):
    """The ``WINDOW`` samples ending at the last frame, ``spacing_ns`` apart, of a frame
    history (increasing ``stamps_ns`` [ns], per frame ``uv_px`` (33, 2) [px] and
    ``confidence`` (33,)): returns ``(uv (WINDOW, 33, 2), confidence (WINDOW, 33), covered)``.
    A sample between two frames interpolates them linearly where a landmark is usable
    (finite, confidence >= ``min_confidence``) in both, else takes the frame that has it
    usable, else the nearer frame; a sample within ``snap_ns`` of a frame takes that frame.
    Samples before the first frame repeat it, and ``covered`` is False then (the history is
    shorter than the window)."""
    s = np.asarray(stamps_ns, np.int64)
    taus = s[-1] - int(spacing_ns) * np.arange(WINDOW - 1, -1, -1, dtype=np.int64)
    uv_out = np.empty((WINDOW,) + np.shape(uv_px[-1]))
    cf_out = np.empty((WINDOW,) + np.shape(confidence[-1]))
    after = np.searchsorted(s, taus)  # per sample, the first frame at or after it
    for k, (tau, j) in enumerate(zip(taus.tolist(), after.tolist())):
        if j == 0 or s[j] - tau <= snap_ns:
            uv_out[k], cf_out[k] = uv_px[j], confidence[j]
            continue
        a = j - 1
        if tau - s[a] <= snap_ns:
            uv_out[k], cf_out[k] = uv_px[a], confidence[a]
            continue
        w = float(tau - s[a]) / float(s[j] - s[a])
        ua, ub, ca, cb = uv_px[a], uv_px[j], confidence[a], confidence[j]
        ok_a, ok_b = _usable(ua, ca, min_confidence), _usable(ub, cb, min_confidence)
        near_u, near_c = (ua, ca) if w < 0.5 else (ub, cb)
        uv_k = np.where((ok_a & ~ok_b)[:, None], ua, np.where((ok_b & ~ok_a)[:, None], ub, near_u))
        cf_k = np.where(ok_a & ~ok_b, ca, np.where(ok_b & ~ok_a, cb, near_c))
        both = ok_a & ok_b
        uv_k[both] = (1.0 - w) * ua[both] + w * ub[both]
        cf_k[both] = (1.0 - w) * ca[both] + w * cb[both]
        uv_out[k], cf_out[k] = uv_k, cf_k
    return uv_out, cf_out, bool(s[0] <= taus[0] + snap_ns)


class LearnedContactEstimator:
    """The temporal 1D CNN over the last 7 frames of 2D keypoints, run with onnxruntime.

    ``model_path`` ("" / None = the packaged ``mocap_nodes/data/contact_cnn.onnx``; a bad
    path raises :class:`ModelNotFoundError`). Per person a causal window of the last
    ``WINDOW`` frames; until it is full the oldest frame is repeated (``valid`` False; also
    False while the latest frame has fewer than :data:`MIN_EVIDENCE` usable landmarks, and
    for inputs whose features overflow, whose probabilities are then 0.5). A stamp
    gap > ``max_gap_s`` or a stamp not after the previous one resets that person's window.
    Contacts / stationary = probability > the thresholds. :meth:`update_frame` batches all
    persons of a frame into one inference.

    The model's 7 frames span 6 frame spacings of the rate it was trained at
    (``fps_trained`` of its metadata, else :data:`DEFAULT_TRAINED_FPS`). With ``resample``
    (default) the window is sampled at that spacing back from the latest frame
    (:func:`resampled_window`: at the trained rate the frames themselves; at 60 fps every
    other frame, at 15 fps interpolated between frames), so it covers the time the model
    learned from at any camera rate; ``resample=False`` feeds the last 7 frames as they come.
    """

    def __init__(self, model_path: Optional[str] = None, contact_threshold: float = 0.5,
                 stationary_threshold: float = 0.5, max_gap_s: float = 0.25, num_threads: int = 1,
                 min_confidence: float = 0.1, resample: bool = True):
        import onnxruntime as ort
        path = Path(model_path) if model_path else DEFAULT_MODEL
        if not path.is_file():
            raise ModelNotFoundError(f"contact model: expected an .onnx file at {path}, not found "
                                     "(regenerate with `python -m bench.train_contacts`)")
        for name, v in (("contact_threshold", contact_threshold), ("stationary_threshold", stationary_threshold)):
            check_number(name, v, 0.0, 1.0, low_open=True, high_open=True)
        num_threads = check_int("num_threads", num_threads, 1)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(num_threads)
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise ModelNotFoundError(f"contact model {path}: cannot be loaded ({exc})") from exc
        inp = self.session.get_inputs()[0]
        if list(inp.shape[1:]) != [FEATURE_CHANNELS, WINDOW]:
            raise ModelNotFoundError(f"contact model {path}: expected input (N, {FEATURE_CHANNELS}, {WINDOW}), "
                                     f"got {inp.shape}")
        self.input_name = inp.name
        self.metadata = dict(self.session.get_modelmeta().custom_metadata_map)
        self.path = path
        fps = load_model_metadata(str(path)).get("fps_trained", DEFAULT_TRAINED_FPS)
        #: frame rate [1/s] the model's window was trained at (its metadata, or the default)
        self.trained_fps = check_finite_positive("fps_trained (model metadata)", fps)
        self.resample = check_bool("resample", resample)
        self._spacing_ns = int(round(1e9 / self.trained_fps))
        self._snap_ns = int(SNAP_FRACTION * self._spacing_ns)
        self.contact_threshold = float(contact_threshold)
        self.stationary_threshold = float(stationary_threshold)
        self.max_gap_ns = _gap_ns(max_gap_s)
        self.min_confidence = float(min_confidence)
        self._tracks: dict[str, _Track] = {}
        #: per person, the window a stamp discontinuity interrupted: a frame that continues it
        #: (a single frame stamped far ahead or back was a glitch) resumes it
        self._interrupted: dict[str, _Track] = {}
        self.resets = 0
        self.resumed = 0
        self.jumps = 0  # resets because another person came under the id (body_jumped)

    def reset(self, person_id: Optional[str] = None) -> None:
        if person_id is None:
            self._tracks.clear()
            self._interrupted.clear()
        else:
            self._tracks.pop(person_id, None)
            self._interrupted.pop(person_id, None)

    def _continues(self, tr: Optional["_Track"], stamp_ns: int, ref) -> bool:
        """A frame at ``stamp_ns`` with :func:`torso_reference` ``ref`` goes on ``tr``: within
        ``max_gap_s`` after its last frame and not another person (:func:`body_jumped`
        against the track's last torso sighting, however many frames ago)."""
        if tr is None or not 0 < stamp_ns - tr.stamps[-1] <= self.max_gap_ns:
            return False
        if tr.torso is None:
            return True
        return not body_jumped((tr.torso[1], tr.torso[2]), ref, (stamp_ns - tr.torso[0]) * 1e-9, tr.torso_velocity)

    def _push(self, stamp_ns: int, p: PersonKeypoints) -> _Track:
        p.validate()
        pid = p.person_id
        tr = self._tracks.get(pid)
        old = self._interrupted.get(pid)
        ref = torso_reference(p.uv_px, p.confidence, self.min_confidence)
        goes_on = self._continues(tr, stamp_ns, ref)
        if self._continues(old, stamp_ns, ref) and (not goes_on or len(old.stamps) > len(tr.stamps)):
            # back on the timeline a glitched stamp (far ahead, or one frame out of order) left,
            # or the person back after an id swap: that window goes on, the other is dropped
            self.resumed += 1
            del self._interrupted[pid]
            tr = self._tracks[pid] = old
        elif tr is not None and not goes_on:
            self.resets += 1
            if 0 < stamp_ns - tr.stamps[-1] <= self.max_gap_ns:
                self.jumps += 1  # in time, but another person
            self._interrupted[pid] = tr
            tr = None
        if tr is None:
            tr = self._tracks[pid] = _Track()
        tr.stamps.append(int(stamp_ns))
        tr.uv.append(np.asarray(p.uv_px, float))
        tr.conf.append(np.asarray(p.confidence, float))
        tr.see_torso(int(stamp_ns), ref, self.max_gap_ns)
        if self.resample:
            tr.prune(int(stamp_ns) - (WINDOW - 1) * self._spacing_ns + self._snap_ns)
        elif len(tr.stamps) > WINDOW:
            tr.prune(tr.stamps[-WINDOW])
        return tr

    def _window(self, tr: _Track):
        """(uv (WINDOW, 33, 2), confidence (WINDOW, 33), full) of a track's latest window."""
        if self.resample:
            return resampled_window(tr.stamps, tr.uv, tr.conf, self._spacing_ns, self.min_confidence, self._snap_ns)
        pad = WINDOW - len(tr.stamps)
        return (np.stack([tr.uv[0]] * pad + list(tr.uv)), np.stack([tr.conf[0]] * pad + list(tr.conf)), pad == 0)

    def update_frame(self, stamp_ns: int, persons: list[PersonKeypoints], intrinsics,
                     T_world_cam=None) -> list[ContactEstimate]:
        """One estimate per person of a frame (same order); ``intrinsics`` K (3, 3) or
        :class:`CameraIntrinsics`; ``T_world_cam`` (4, 4): the camera pose, for a camera
        rolled about its optical axis (portrait, upside down): its keypoints are turned
        upright first (:func:`upright_rotation`; the CNN was trained on upright views, and a
        180 deg roll made it see no contact at all); None = upright."""
        K = check_K(intrinsics.K if isinstance(intrinsics, CameraIntrinsics) else intrinsics)
        R_up = upright_rotation(T_world_cam)
        if not persons:
            return []
        feats, full, finite = [], [], []
        for p in persons:
            tr = self._push(int(stamp_ns), p)
            uv, cf, covered = self._window(tr)
            with np.errstate(over="ignore", invalid="ignore"):  # overflow: handled below
                f = _window_features(uv, cf, K, self.min_confidence, R_up)
                usable = int(np.count_nonzero(_usable(uv[-1], cf[-1], self.min_confidence)))
            finite.append(bool(np.all(np.isfinite(f))))
            feats.append(f if finite[-1] else np.zeros_like(f))
            # valid: a full window, and the latest frame shows the person (>= MIN_EVIDENCE
            # usable landmarks); otherwise the estimate is a best effort (the pipeline then
            # uses the geometric rule)
            full.append(covered and usable >= MIN_EVIDENCE and finite[-1])
        prob = self.session.run(None, {self.input_name: np.stack(feats).astype(np.float32)})[0].astype(float)
        for pr, ok in zip(prob, finite):
            if not ok:  # overflowing inputs: nothing known
                pr[:] = 0.5
        return [ContactEstimate(int(stamp_ns), p.person_id, pr[:4].copy(), pr[:4] > self.contact_threshold,
                                float(pr[4]), bool(pr[4] > self.stationary_threshold), ok)
                for p, pr, ok in zip(persons, prob, full)]

    def update(self, stamp_ns: int, person: PersonKeypoints, intrinsics, T_world_cam=None) -> ContactEstimate:
        """One person's estimate of one frame (:meth:`update_frame` with that person alone)."""
        return self.update_frame(stamp_ns, [person], intrinsics, T_world_cam)[0]


def load_model_metadata(model_path: Optional[str] = None) -> dict:
    """The JSON metadata next to the model (``contact_cnn.json``), {} if absent."""
    path = (Path(model_path) if model_path else DEFAULT_MODEL).with_suffix(".json")
    return json.loads(path.read_text()) if path.is_file() else {}
