"""The one error hierarchy of mocap_nodes.

Every error the package raises on purpose derives from :class:`MocapError`, so callers
(nodes, tools) can catch one base class and report a clear message instead of a traceback.
"""
from __future__ import annotations

import math
import numbers
from typing import Optional

import numpy as np


class MocapError(Exception):
    """Base class of every deliberate mocap_nodes error."""


class ParameterError(MocapError, ValueError):
    """A parameter (height, mass, gain, ...) is out of its valid range or not finite."""


class InputShapeError(MocapError, ValueError):
    """An input array or message has the wrong shape/size: message says 'expected X, got Y'."""


class InputValueError(MocapError, ValueError):
    """An input holds invalid values (NaN, inf, negative confidence, ...)."""


class ModelNotFoundError(MocapError, FileNotFoundError):
    """A model file is missing or corrupt; the message names the command that fetches it."""


class SolverError(MocapError, RuntimeError):
    """A numerical solver (QP, least squares) failed or returned a non-finite result."""


class StampError(MocapError, ValueError):
    """A time stamp jumped or went backwards."""


class TransformUnavailable(MocapError, LookupError):
    """No transform between two frames at the asked time (TF: unknown frame, no path, or a
    time outside the recorded ones)."""


def _interval(low, high, low_open: bool, high_open: bool) -> str:
    if high is None:
        return f"{'>' if low_open else '>='} {low:g}"
    if low is None:
        return f"{'<' if high_open else '<='} {high:g}"
    return f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def check_number(name: str, value, low: Optional[float] = None, high: Optional[float] = None, *,
                 low_open: bool = False, high_open: bool = False) -> float:
    """Return ``float(value)`` or raise :class:`ParameterError` unless ``value`` is a real
    number (not a bool), finite, and within [``low``, ``high``] (None = unbounded on that
    side; ``low_open`` / ``high_open``: that bound excluded)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ParameterError(f"{name}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{name}: expected a finite number, got {v}")
    if (low is not None and (v < low or (low_open and v == low))) or \
            (high is not None and (v > high or (high_open and v == high))):
        raise ParameterError(f"{name}: expected a number {_interval(low, high, low_open, high_open)}, got {v:g}")
    return v


def check_finite_positive(name: str, value) -> float:
    """Return ``float(value)`` or raise :class:`ParameterError` unless it is a finite number > 0."""
    return check_number(name, value, 0.0, low_open=True)


def check_int(name: str, value, low: int, high: Optional[int] = None) -> int:
    """Return ``int(value)`` or raise :class:`ParameterError` ("{name}: expected an integer
    in low..high" / ">= low") unless it is an integer (not a bool, numpy integers too) with
    ``low <= value (<= high)``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low \
            or (high is not None and value > high):
        want = f"in {low}..{high}" if high is not None else f">= {low}"
        raise ParameterError(f"{name}: expected an integer {want}, got {value!r}")
    return int(value)


def check_bool(name: str, value) -> bool:
    """Return ``bool(value)`` or raise :class:`ParameterError` unless it is a bool (numpy's too)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(f"{name}: expected a bool, got {value!r}")
    return bool(value)


def check_shape(name: str, array, expected: tuple) -> None:
    """Raise :class:`InputShapeError` unless ``array.shape`` matches ``expected``.

    ``None`` in ``expected`` matches any size on that axis.
    """
    shape = getattr(array, "shape", None)
    ok = shape is not None and len(shape) == len(expected) and all(
        e is None or e == s for e, s in zip(expected, shape))
    if not ok:
        exp = "(" + ", ".join("N" if e is None else str(e) for e in expected) + ")"
        raise InputShapeError(f"{name}: expected shape {exp}, got {shape}")
