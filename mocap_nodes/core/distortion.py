"""Lens distortion of a pinhole camera (OpenCV's model, the one of CameraInfo's ``plumb_bob``
and ``rational_polynomial``).

The keypoint stage runs on the raw image; :func:`undistort_pixels` maps its pixel
coordinates to the ideal pinhole pixels of ``K`` (what every later stage projects with), and
:func:`distort_pixels` maps them back (drawing on the raw image). No ROS import.
"""
from __future__ import annotations

from functools import lru_cache
from typing import Optional, Sequence

import numpy as np

from .errors import InputShapeError, InputValueError

#: distortion vector lengths OpenCV accepts: k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [tx ty]]]]
DIST_COEFF_LENGTHS = (0, 4, 5, 8, 12, 14)
#: CameraInfo distortion models that are OpenCV's pinhole model (ROS image_geometry names)
PINHOLE_DISTORTION_MODELS = ("plumb_bob", "rational_polynomial")


def check_dist_coeffs(dist_coeffs: Optional[Sequence[float]]) -> Optional[np.ndarray]:
    """OpenCV distortion vector (n,) of ``dist_coeffs``, None when None or empty; raises
    :class:`InputShapeError` unless n is in :data:`DIST_COEFF_LENGTHS`, :class:`InputValueError`
    for non-finite coefficients."""
    if dist_coeffs is None:
        return None
    D = np.asarray(dist_coeffs, float).reshape(-1)
    if D.size not in DIST_COEFF_LENGTHS:
        raise InputShapeError(f"distortion coefficients: expected {' / '.join(map(str, DIST_COEFF_LENGTHS))} "
                              f"values (OpenCV pinhole model), got {D.size}")
    if not np.all(np.isfinite(D)):
        raise InputValueError(f"distortion coefficients: expected finite values, got {D.tolist()}")
    return D if D.size else None


#: bounds of the undistorted / distorted distance from the principal point at the image's
#: corners and edge midpoints: strong barrel (wide-angle) lenses reach ~2, pincushion ~0.8;
#: beyond these a D is not a lens of this image (e.g. k1 = 1e6, or D of another camera)
DISTORTION_RADIUS_RATIO_BOUNDS = (0.25, 4.0)
#: [px per px of the image diagonal] largest round-trip error (undistort, then distort) at
#: those points: OpenCV's iterative inverse does not converge for such a D
DISTORTION_ROUND_TRIP_TOL = 0.01


def check_distortion_over_image(K: np.ndarray, dist_coeffs: Optional[Sequence[float]], width: int,
                                height: int) -> Optional[np.ndarray]:
    """:func:`check_dist_coeffs`, then whether the distortion maps the ``width`` x ``height``
    image consistently: at its corners and edge midpoints the undistorted points must be
    finite, within :data:`DISTORTION_RADIUS_RATIO_BOUNDS` of their distance from the principal
    point, and distort back to where they came from (:data:`DISTORTION_ROUND_TRIP_TOL`);
    raises :class:`InputValueError` otherwise."""
    D = check_dist_coeffs(dist_coeffs)
    if D is None or not np.any(D):
        return D
    K = np.asarray(K, float)
    _check_distortion_cached(tuple(K.ravel().tolist()), tuple(D.tolist()), int(width), int(height))
    return D


@lru_cache(maxsize=64)  # a camera's intrinsics are checked per frame (~0.3 ms each time otherwise)
def _check_distortion_cached(K_flat: tuple, D_tuple: tuple, width: int, height: int) -> None:
    K, D = np.reshape(K_flat, (3, 3)), np.asarray(D_tuple, float)
    w, h = float(width), float(height)
    border = np.array([[0, 0], [w, 0], [0, h], [w, h], [w / 2, 0], [w / 2, h], [0, h / 2], [w, h / 2]])
    c = K[:2, 2]
    r_raw = np.linalg.norm(border - c, axis=1)
    keep = r_raw > 0.05 * np.hypot(w, h)  # a principal point on the border: no ratio there
    with np.errstate(all="ignore"):
        und = undistort_pixels(border, K, D)
        back = distort_pixels(und, K, D)
        ratio = np.linalg.norm(und - c, axis=1)[keep] / r_raw[keep]
        trip = np.linalg.norm(back - border, axis=1)
    lo, hi = DISTORTION_RADIUS_RATIO_BOUNDS
    if (not (np.all(np.isfinite(und)) and np.all(np.isfinite(back))) or np.any(ratio < lo) or np.any(ratio > hi)
            or float(trip.max()) > DISTORTION_ROUND_TRIP_TOL * np.hypot(w, h)):
        raise InputValueError(f"distortion coefficients {D.tolist()} do not map the {width}x{height} image "
                              f"consistently (undistorted / distorted radius at its border "
                              f"{np.round(ratio, 3).tolist()}, expected {lo:g}..{hi:g}; round-trip error up to "
                              f"{float(np.nanmax(trip)) if np.any(np.isfinite(trip)) else float('nan'):.3g} px): "
                              "a wrong D, or one of another camera")


def pinhole_dist_coeffs(model: str, dist_coeffs: Sequence[float]) -> Optional[np.ndarray]:
    """OpenCV distortion vector of a camera's (``model``, D) (sensor_msgs/CameraInfo
    ``distortion_model``, ``d``): None when D is empty or all zeros (any model), else the checked
    D of a :data:`PINHOLE_DISTORTION_MODELS` model; any other model with a non-zero D
    (equidistant fisheye, unnamed, ...) raises :class:`InputValueError`."""
    D = check_dist_coeffs(dist_coeffs)
    if D is None or not np.any(D):
        return None
    if model not in PINHOLE_DISTORTION_MODELS:
        raise InputValueError(f"distortion_model: expected {' / '.join(PINHOLE_DISTORTION_MODELS)} (or D all "
                              f"zeros), got {model!r} with D = {D.tolist()}")
    return D


def _finite_rows(uv_px) -> tuple[np.ndarray, np.ndarray]:
    uv = np.array(uv_px, float, copy=True)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InputShapeError(f"pixels: expected shape (N, 2), got {uv.shape}")
    return uv, np.all(np.isfinite(uv), axis=1)


def undistort_pixels(uv_px, K: np.ndarray, dist_coeffs: Optional[Sequence[float]]) -> np.ndarray:
    """(N, 2) raw-image pixels [px] -> the ideal pinhole pixels of ``K`` (OpenCV's iterative
    inverse of the distortion); rows with NaN stay NaN; no distortion: a copy."""
    import cv2
    uv, ok = _finite_rows(uv_px)
    D = check_dist_coeffs(dist_coeffs)
    if D is None or not np.any(D) or not ok.any():
        return uv
    K = np.asarray(K, float)
    pts = cv2.undistortPoints(uv[ok].reshape(-1, 1, 2), K, D, R=None, P=K,
                              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-8))
    uv[ok] = pts.reshape(-1, 2)
    return uv


def distort_pixels(uv_px, K: np.ndarray, dist_coeffs: Optional[Sequence[float]]) -> np.ndarray:
    """Inverse of :func:`undistort_pixels`: ideal pinhole pixels of ``K`` -> raw-image pixels."""
    import cv2
    uv, ok = _finite_rows(uv_px)
    D = check_dist_coeffs(dist_coeffs)
    if D is None or not np.any(D) or not ok.any():
        return uv
    K = np.asarray(K, float)
    rays = np.c_[(uv[ok] - K[:2, 2]) / np.diag(K)[:2], np.ones(ok.sum())]
    out, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, D)
    uv[ok] = out.reshape(-1, 2)
    return uv
