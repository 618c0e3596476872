"""The one error hierarchy of mocap_nodes.

Every error the package raises on purpose derives from :class:`MocapError`, so callers
(nodes, tools) can catch one base class and report a clear message instead of a traceback.
"""
from __future__ import annotations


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


def check_finite_positive(name: str, value: float) -> float:
    """Return ``float(value)`` or raise :class:`ParameterError` unless it is finite and > 0."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name} must be a number, got {value!r}") from exc
    if not (v == v) or v in (float("inf"), float("-inf")):
        raise ParameterError(f"{name} must be finite, got {v}")
    if v <= 0.0:
        raise ParameterError(f"{name} must be > 0, got {v}")
    return v


def check_int_range(name: str, value, low: int, high: int) -> int:
    """Return ``value`` or raise :class:`ParameterError` ("{name}: expected an integer in
    low..high") unless it is an integer (not a bool) with ``low <= value <= high``."""
    import numbers
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not low <= value <= high:
        raise ParameterError(f"{name}: expected an integer in {low}..{high}, got {value!r}")
    return int(value)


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
