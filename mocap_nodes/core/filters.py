"""Adaptive low-pass filtering: the One Euro filter (Casiez, Roussel, Vogel, CHI 2012).

"1 Euro Filter: A Simple Speed-based Low-pass Filter for Noisy Input in Interactive
Systems". Per sample, with period dt = t_i - t_{i-1} [s]:

    alpha(fc)  = 1 / (1 + tau / dt),   tau = 1 / (2 pi fc)
    dx_i       = (x_i - xhat_{i-1}) / dt
    dxhat_i    = alpha(d_cutoff) dx_i + (1 - alpha(d_cutoff)) dxhat_{i-1}
    fc_i       = min_cutoff + beta |dxhat_i|
    xhat_i     = alpha(fc_i) x_i + (1 - alpha(fc_i)) xhat_{i-1}

The first sample initialises xhat = x, dxhat = 0. ``beta`` trades jitter (slow motion,
low cutoff) for lag (fast motion, high cutoff). The dissertation's Stage I applies it to
the kinematic pose (Sec. 3.4.1). Vectorised: every entry of the input array is an
independent 1-D filter with the same parameters (the cutoff adapts per entry).
Pure numpy; no ROS import.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from .errors import InputShapeError, ParameterError, StampError, check_finite_positive

__all__ = ["OneEuroFilter", "smoothing_factor"]


def smoothing_factor(cutoff_hz, dt_s: float):
    """Exponential smoothing factor alpha = 1 / (1 + 1 / (2 pi fc dt)) (array-friendly)."""
    r = 2.0 * math.pi * np.asarray(cutoff_hz, dtype=float) * dt_s
    return r / (r + 1.0)


def cascade_lowpass_update(state: np.ndarray, x, cutoff_hz: float, dt_s: float) -> np.ndarray:
    """One step of two cascaded first-order low-passes at ``cutoff_hz`` [Hz] over ``dt_s`` [s]:
    ``state`` (2, ...) (stage outputs, updated in place) takes the new input ``x``; returns
    the second stage (the filtered value, a view of ``state[1]``)."""
    a = float(smoothing_factor(cutoff_hz, dt_s))
    state[0] += a * (x - state[0])
    state[1] += a * (state[0] - state[1])
    return state[1]


class OneEuroFilter:
    """One Euro filter over arrays of any fixed shape, driven by time stamps [s].

    Parameters: ``min_cutoff`` [Hz] (> 0; lower = smoother at rest), ``beta`` [s/unit]
    (>= 0; speed coefficient, higher = less lag when moving), ``d_cutoff`` [Hz] (> 0;
    cutoff of the derivative estimate).

    Stamps: :meth:`__call__` takes the sample time ``t_s`` [s]. A stamp that does not
    increase (dt <= 0) raises :class:`StampError` by default; with
    ``reset_on_bad_stamp=True`` the filter instead resets and restarts from that sample
    (useful for bag loops / sim-time jumps). Gaps longer than ``max_gap_s`` (if set) also
    reset instead of smoothing across them.

    NaN handling: a NaN (or inf) entry of an input is treated as missing: that entry's
    output holds its previous filtered value and its state (value, derivative) is not
    updated; an entry that has never seen a finite value outputs NaN. When it comes back,
    the derivative uses the time since its last finite sample.

    The input shape is fixed by the first sample (or ``shape``); a different shape later
    raises :class:`InputShapeError`.
    """

    def __init__(self, min_cutoff: float = 1.0, beta: float = 0.0, d_cutoff: float = 1.0,
                 *, shape: Optional[tuple] = None, reset_on_bad_stamp: bool = False,
                 max_gap_s: Optional[float] = None) -> None:
        self.min_cutoff = check_finite_positive("min_cutoff", min_cutoff)
        b = float(beta)
        if not math.isfinite(b) or b < 0.0:
            raise ParameterError(f"beta must be finite and >= 0, got {beta}")
        self.beta = b
        self.d_cutoff = check_finite_positive("d_cutoff", d_cutoff)
        self.max_gap_s = None if max_gap_s is None else check_finite_positive(
            "max_gap_s", max_gap_s)
        self.reset_on_bad_stamp = bool(reset_on_bad_stamp)
        self._fixed_shape = None if shape is None else tuple(int(s) for s in shape)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget all state; the next sample initialises the filter."""
        self._shape = self._fixed_shape
        self._x: Optional[np.ndarray] = None      # filtered value per entry
        self._dx: Optional[np.ndarray] = None     # filtered derivative per entry
        self._t_last: Optional[np.ndarray] = None  # stamp of each entry's last finite sample
        self._t_prev: Optional[float] = None       # stamp of the previous call

    @property
    def initialized(self) -> bool:
        """True once a sample has been filtered since construction / :meth:`reset`."""
        return self._t_prev is not None

    @property
    def value(self) -> Optional[np.ndarray]:
        """The last filtered output (a copy), or None before the first sample."""
        return None if self._x is None else self._x.copy()

    # ------------------------------------------------------------------ filtering
    def __call__(self, x, t_s: float) -> np.ndarray:
        """Filter sample ``x`` (array, float) taken at time ``t_s`` [s]; returns a new array."""
        x = np.array(x, dtype=float)  # copy
        t = float(t_s)
        if not math.isfinite(t):
            raise StampError(f"stamp must be finite, got {t_s!r}")
        if self._shape is not None and x.shape != self._shape:
            raise InputShapeError(f"OneEuroFilter input: expected shape {self._shape}, "
                                  f"got {x.shape}")
        if self._t_prev is not None:
            dt = t - self._t_prev
            if dt <= 0.0:
                if not self.reset_on_bad_stamp:
                    raise StampError(f"stamps must increase: got dt = {dt:.9f} s "
                                     f"(previous {self._t_prev:.9f} s, now {t:.9f} s)")
                self.reset()
            elif self.max_gap_s is not None and dt > self.max_gap_s:
                self.reset()
        finite = np.isfinite(x)
        if self._t_prev is None:
            self._shape = x.shape
            self._x = np.where(finite, x, np.nan)
            self._dx = np.zeros(x.shape)
            self._t_last = np.where(finite, t, np.nan)
            self._t_prev = t
            return self._x.copy()

        seen = np.isfinite(self._x)
        upd = finite & seen           # regular update
        new = finite & ~seen          # first finite sample of this entry: initialise
        if np.any(upd):
            dt_e = t - self._t_last[upd]
            xp = self._x[upd]
            dx = (x[upd] - xp) / dt_e
            a_d = smoothing_factor(self.d_cutoff, dt_e)
            dxh = a_d * dx + (1.0 - a_d) * self._dx[upd]
            fc = self.min_cutoff + self.beta * np.abs(dxh)
            a = smoothing_factor(fc, dt_e)
            self._x[upd] = a * x[upd] + (1.0 - a) * xp
            self._dx[upd] = dxh
        if np.any(new):
            self._x[new] = x[new]
            self._dx[new] = 0.0
        self._t_last[finite] = t
        self._t_prev = t
        return self._x.copy()

    filter = __call__


def root_jumped(prev_root_m, root_m, dt_s: float, distance_m: Optional[float], speed_mps: float,
                velocity_mps=None) -> bool:
    """True when a person's root [m] is not where it can be ``dt_s`` [s] after ``prev_root_m``:
    not a motion but another person under the same id (a tracker's id swap) or a track that
    re-attached elsewhere. With ``velocity_mps`` (3,) [m/s] (the previous frames' velocity)
    the root is compared with the constant-velocity prediction and may be ``distance_m`` off
    it (a run at any speed is no jump; a person's acceleration moves it by far less within a
    frame); without, it may be ``max(distance_m, speed_mps * dt_s)`` from ``prev_root_m``.
    ``distance_m`` None = never; non-finite positions never jump (other checks handle them)."""
    if distance_m is None:
        return False
    dt = max(float(dt_s), 0.0)
    pred = np.asarray(prev_root_m, float)
    limit = max(float(distance_m), float(speed_mps) * dt)
    if velocity_mps is not None and np.all(np.isfinite(velocity_mps)):
        pred = pred + np.asarray(velocity_mps, float) * dt
        limit = float(distance_m)
    d = np.asarray(root_m, float) - pred
    if not np.all(np.isfinite(d)):
        return False
    return float(d @ d) > limit * limit
