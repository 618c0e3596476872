"""Synthetic motions shared by the tests (no ROS)."""
from __future__ import annotations

import numpy as np


def swaying_q(body, n: int, amplitude_rad: float = 0.05, phase_span_rad: float = 4.0) -> np.ndarray:
    """(n, 42) configurations of ``body``: the neutral pose with every joint angle offset by
    ``amplitude_rad * sin(phi)``, phi over [0, ``phase_span_rad``], clipped to the joint limits."""
    model = body.pinocchio[0]
    q = np.tile(body.neutral_q(), (n, 1))
    q[:, 7:] += amplitude_rad * np.sin(np.linspace(0.0, phase_span_rad, n))[:, None]
    q[:, 7:] = np.clip(q[:, 7:], model.lowerPositionLimit[7:], model.upperPositionLimit[7:])
    return q
