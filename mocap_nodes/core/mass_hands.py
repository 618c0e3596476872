"""Hand state from keypoints: which hand(s) hold an object, grasp onset and release.

Per hand, the palm point is the confidence-weighted mean of the BlazePose wrist, index,
pinky and thumb landmarks (world frame [m]). A hand is *near* when its palm point is within
``grasp_distance_m`` of the object's surface (object centre distance minus the largest half
extent, or of the centre when the size is unknown). A hand *holds* after being near for
``onset_s`` and stops after being away for ``release_s`` (hysteresis against keypoint
noise). The object is *carried* while some hand holds it and it is lifted more than
``lift_threshold_m`` above its rest height (its height when the grasp began; the height
is low-passed with time constant ``height_filter_s`` against tracking jitter, and carrying
stops below half the threshold): before that a table or the floor still carries part of
its weight, and the mass cues must not use those frames.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Optional

import numpy as np

from .errors import InputShapeError, InputValueError, ParameterError, StampError, check_finite_positive
from .landmarks import BLAZEPOSE_NAMES, HAND_LANDMARKS  # noqa: F401 - HAND_LANDMARKS re-exported



@dataclass
class HandParams:
    grasp_distance_m: float = 0.10   #: palm point to object surface for "near"
    onset_s: float = 0.2             #: near this long -> holding
    release_s: float = 0.2           #: away this long -> released
    lift_threshold_m: float = 0.02   #: object above its rest height by this -> carried
    height_filter_s: float = 0.15    #: time constant of the object height low-pass [s]
    min_confidence: float = 0.3      #: landmarks below this confidence are ignored

    def validated(self) -> "HandParams":
        for f in fields(self):
            check_finite_positive(f"HandParams.{f.name}", getattr(self, f.name))
        if self.min_confidence > 1.0:
            raise ParameterError(f"HandParams.min_confidence: expected <= 1, got {self.min_confidence}")
        return self


@dataclass
class HandState:
    """Output of :meth:`HandObjectTracker.update` (index 0 = left, 1 = right).

    ``palm_world_m`` (2, 3) palm points (NaN when unseen); ``distance_m`` (2,) palm to
    object surface; ``holding`` (2,) bool; ``carried``: held and lifted off its support;
    ``events``: "grasp_onset_l", "release_r", ... that happened in this frame."""
    stamp_s: float
    palm_world_m: np.ndarray
    distance_m: np.ndarray
    holding: np.ndarray
    carried: bool
    lift_m: float
    events: tuple


def palm_points(landmarks_world_m: np.ndarray, confidence: np.ndarray, min_confidence: float = 0.3) -> np.ndarray:
    """(2, 3) palm points [m] (left, right) from (33, 3) world landmarks and (33,) confidences;
    NaN for a hand with no landmark above ``min_confidence``."""
    X = np.asarray(landmarks_world_m, float)
    c = np.asarray(confidence, float)
    if X.shape != (33, 3):
        raise InputShapeError(f"landmarks_world_m: expected shape (33, 3), got {X.shape}")
    if c.shape != (33,):
        raise InputShapeError(f"confidence: expected shape (33,), got {c.shape}")
    out = np.full((2, 3), np.nan)
    for k, side in enumerate("lr"):
        idx = np.array(HAND_LANDMARKS[side])
        w = np.where((c[idx] >= min_confidence) & np.all(np.isfinite(X[idx]), axis=1), c[idx], 0.0)
        if w.sum() > 0:
            out[k] = w @ np.nan_to_num(X[idx]) / w.sum()
    return out


class UrdfHandKinematics:
    """Palm points of a body from its joint state: the physics node's per-person URDF
    (``<id>/urdf``, with a frame ``lm_<BlazePose name>[_<id>]`` per landmark), joint
    positions by name (``<id>/joint_states``) and the root pose (``<id>/root_pose``).

    :meth:`palms` gives what :func:`palm_points` gives for the model's landmarks: the mean of
    each hand's wrist, index, pinky and thumb landmark frames [m, world]. Raises
    :class:`InputValueError` for a URDF pinocchio cannot read or without those frames."""

    def __init__(self, urdf_text: str):
        import pinocchio as pin
        try:
            model = pin.buildModelFromXML(str(urdf_text), pin.JointModelFreeFlyer())
        except (RuntimeError, ValueError) as exc:
            raise InputValueError(f"urdf: not a URDF pinocchio can read ({str(exc).splitlines()[0][:120]})") from exc
        self._pin, self.model, self.data = pin, model, model.createData()
        by_name = {}
        for fid, fr in enumerate(model.frames):
            for idx in (i for side in "lr" for i in HAND_LANDMARKS[side]):
                stem = f"lm_{BLAZEPOSE_NAMES[idx]}"
                if fr.name == stem or (fr.name.startswith(stem + "_") and fr.name[len(stem) + 1:].isalnum()):
                    by_name.setdefault(idx, fid)
        missing = [BLAZEPOSE_NAMES[i] for side in "lr" for i in HAND_LANDMARKS[side] if i not in by_name]
        if missing:
            raise InputValueError(f"urdf: no landmark frames for {missing} (expected frames lm_<name>[_<id>])")
        self._frames = by_name
        # revolute joints (one coordinate each) after the universe and the free flyer
        self.joint_names = [model.names[j] for j in range(2, model.njoints)]
        self._idx_q = {model.names[j]: model.joints[j].idx_q for j in range(2, model.njoints)}
        self._q = pin.neutral(model)
        self._conf = np.zeros(33)
        self._conf[list(by_name)] = 1.0

    def palms(self, joint_names, positions_rad, root_position_m, root_quaternion_xyzw) -> np.ndarray:
        """(2, 3) palm points [m, world] (left, right). Every joint of the URDF must be
        named (extra names are ignored); all values finite (:class:`InputShapeError` /
        :class:`InputValueError` otherwise)."""
        pos = np.asarray(positions_rad, float).reshape(-1)
        names = list(joint_names)
        if len(names) != pos.shape[0]:
            raise InputShapeError(f"joint state: {len(names)} names but {pos.shape[0]} positions")
        index = {n: i for i, n in enumerate(names)}
        missing = [n for n in self.joint_names if n not in index]
        if missing:
            raise InputShapeError(f"joint state: missing joints {missing[:3]}{'...' if len(missing) > 3 else ''}")
        p, quat = np.asarray(root_position_m, float), np.asarray(root_quaternion_xyzw, float)
        if p.shape != (3,) or quat.shape != (4,):
            raise InputShapeError(f"root pose: expected 3 + 4 numbers, got {p.shape} / {quat.shape}")
        vals = np.array([pos[index[n]] for n in self.joint_names])
        nq = float(np.linalg.norm(quat))
        if not (np.all(np.isfinite(vals)) and np.all(np.isfinite(p)) and math.isfinite(nq) and nq > 1e-9):
            raise InputValueError("joint state / root pose: non-finite values or a zero quaternion")
        q = self._q
        q[:3], q[3:7] = p, quat / nq                       # pinocchio's free flyer: x, y, z, qx, qy, qz, qw
        for n, v in zip(self.joint_names, vals):
            q[self._idx_q[n]] = v
        self._pin.framesForwardKinematics(self.model, self.data, q)
        X = np.full((33, 3), np.nan)
        for idx, fid in self._frames.items():
            X[idx] = self.data.oMf[fid].translation
        return palm_points(X, self._conf)


class HandObjectTracker:
    """Per-hand holding state with hysteresis, grasp/release events, carried flag."""

    def __init__(self, params: Optional[HandParams] = None, object_half_extents_m=None):
        self.params = (params or HandParams()).validated()
        self.radius_m = 0.0 if object_half_extents_m is None else float(np.max(object_half_extents_m))
        self.reset()

    def reset(self) -> None:
        self.holding = np.zeros(2, bool)
        self._since = np.zeros(2)          # time the near/away condition has held [s]
        self._last_t: Optional[float] = None
        self._rest_z: Optional[float] = None
        self._last_obj_z = math.nan   # low-passed object height [m]
        self._carried = False
        self._unseen_s = 0.0               # how long the object has been unseen [s]

    def nearest_palm_m(self, palm_world_m: np.ndarray, object_pos_world_m: np.ndarray) -> float:
        """Distance [m] of the nearer palm (2, 3) [m, world] to the object's surface (centre
        distance minus the largest half extent, as the grasp test measures it); inf when no
        palm or the object position is not finite; other shapes raise InputShapeError."""
        P, x = np.asarray(palm_world_m, float), np.asarray(object_pos_world_m, float)
        if P.shape != (2, 3) or x.shape != (3,):
            raise InputShapeError(f"palm_world_m, object_pos_world_m: expected shapes (2, 3), (3,); got {P.shape}, "
                                  f"{x.shape}")
        d = np.linalg.norm(P - x, axis=1) - self.radius_m
        d = d[np.isfinite(d)]
        return float(d.min()) if d.size else math.inf

    def update(self, stamp_s: float, palm_world_m: np.ndarray, object_pos_world_m: Optional[np.ndarray]) -> HandState:
        """Advance to ``stamp_s`` [s] with palm points (2, 3) [m] and the object position (3,)
        [m] (None / NaN when the object is not tracked this frame: the holding and carried state
        is kept, no grasp or release is timed); a
        non-finite stamp raises StampError."""
        P = np.asarray(palm_world_m, float)
        if P.shape != (2, 3):
            raise InputShapeError(f"palm_world_m: expected shape (2, 3), got {P.shape}")
        t = float(stamp_s)
        if not math.isfinite(t):
            raise StampError(f"stamp_s: expected a finite stamp, got {stamp_s!r}")
        dt = 0.0 if self._last_t is None else max(t - self._last_t, 0.0)
        self._last_t = t
        x = None if object_pos_world_m is None else np.asarray(object_pos_world_m, float).reshape(3)
        if x is not None and not np.all(np.isfinite(x)):
            x = None
        dist = np.full(2, np.nan)
        if x is not None:
            dist = np.linalg.norm(P - x, axis=1) - self.radius_m
        near = np.nan_to_num(dist, nan=np.inf) < self.params.grasp_distance_m
        events = []
        # the object not seen this frame (occluded, a tracker miss): no evidence about the
        # grasp, so the holding state and its onset / release timers stay as they are; seen
        # again after longer than release_s away from a holding hand, that hand has let go
        # meanwhile (no new release delay: its frames would pair a hold with a far object)
        after_gap = x is not None and self._unseen_s > self.params.release_s
        self._unseen_s = self._unseen_s + dt if x is None else 0.0
        for k, side in enumerate("lr" if x is not None else ""):
            if after_gap and self.holding[k] and not near[k]:
                self.holding[k] = False
                self._since[k] = 0.0
                events.append("release_" + side)
                continue
            if near[k] != self.holding[k]:
                self._since[k] += dt
                limit = self.params.onset_s if near[k] else self.params.release_s
                if self._since[k] >= limit - 1e-9:
                    self.holding[k] = near[k]
                    self._since[k] = 0.0
                    events.append(("grasp_onset_" if near[k] else "release_") + side)
            else:
                self._since[k] = 0.0
        if x is not None:
            if math.isfinite(self._last_obj_z):
                a = 1.0 - math.exp(-dt / self.params.height_filter_s)
                self._last_obj_z += a * (float(x[2]) - self._last_obj_z)
            else:
                self._last_obj_z = float(x[2])
        if not self.holding.any():
            self._rest_z = None
        elif self._rest_z is None:
            self._rest_z = self._last_obj_z
        lift = (self._last_obj_z - self._rest_z) if (self._rest_z is not None and x is not None) else math.nan
        thr = self.params.lift_threshold_m * (0.5 if self._carried else 1.0)
        if x is None:
            # not seen: a hold keeps its carried state until the object is seen again
            self._carried = bool(self.holding.any() and self._carried)
        else:
            self._carried = bool(self.holding.any() and math.isfinite(lift) and lift > thr)
        return HandState(t, P, dist, self.holding.copy(), self._carried, float(lift), tuple(events))
