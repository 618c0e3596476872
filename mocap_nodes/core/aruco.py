"""Object 6D pose from ArUco markers (OpenCV ``cv2.aruco``), as MACS tracked its objects.

:class:`ArucoPoseEstimator` detects the markers of one dictionary with
``cv2.aruco.ArucoDetector`` (sub-pixel corner refinement) and solves each marker's pose with ``cv2.solvePnP``
(``SOLVEPNP_IPPE_SQUARE``, the planar-square solver) from the known marker side length.
Marker frame (OpenCV convention): origin at the marker centre, x right, y up, z out of the
marker plane towards the camera; corners ordered top-left, top-right, bottom-right,
bottom-left. ``T_marker_object`` maps object coordinates into the marker frame (the marker's
placement on the object), so ``T_cam_object = T_cam_marker @ T_marker_object``.

Inputs are validated (image, K, distortion: :class:`InputShapeError` / :class:`InputValueError`)
and an error OpenCV still raises (``cv2.error``) becomes an :class:`InputValueError` with its
message, so a caller catches :class:`MocapError` alone. :func:`~mocap_nodes.core.distortion.pinhole_dist_coeffs` maps a
CameraInfo-style (distortion model, D) to OpenCV's distortion vector.
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np

from .distortion import DIST_COEFF_LENGTHS, PINHOLE_DISTORTION_MODELS, check_dist_coeffs, pinhole_dist_coeffs  # noqa: F401 (re-exported)
from .errors import InputShapeError, InputValueError, ParameterError, check_finite_positive

@dataclass
class MarkerPose:
    """One detected marker: ``T_cam_marker`` (4, 4) [m] (camera optical frame), image
    ``corners_px`` (4, 2), ``reprojection_error_px`` (RMS over the 4 corners)."""
    marker_id: int
    T_cam_marker: np.ndarray
    corners_px: np.ndarray
    reprojection_error_px: float


def marker_object_points(marker_length_m: float) -> np.ndarray:
    """(4, 3) corner coordinates [m] in the marker frame, in ArUco corner order."""
    h = 0.5 * check_finite_positive("marker_length_m", marker_length_m)
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


@contextmanager
def _opencv(what: str):
    """Re-raise a ``cv2.error`` of the block as :class:`InputValueError` naming ``what``."""
    try:
        yield
    except cv2.error as exc:
        detail = (getattr(exc, "err", None) or str(exc)).strip()
        raise InputValueError(f"{what}: OpenCV rejected the input: {detail}") from exc


def check_image(image: np.ndarray) -> np.ndarray:
    """``image`` as a contiguous (H, W) or (H, W, 3) uint8 array with H, W > 0; raises
    :class:`InputShapeError` / :class:`InputValueError` (dtype) otherwise."""
    img = np.asarray(image)
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)) or 0 in img.shape:
        raise InputShapeError(f"image: expected shape (H, W) or (H, W, 3) with H, W > 0, got {img.shape}")
    if img.dtype != np.uint8:
        raise InputValueError(f"image: expected dtype uint8, got {img.dtype}")
    return np.ascontiguousarray(img)


class ArucoPoseEstimator:
    """Detect markers of ``dictionary`` (a ``cv2.aruco`` predefined name, e.g. "DICT_4X4_50")
    and estimate their poses; ``marker_id`` None accepts every id."""

    def __init__(self, marker_length_m: float, dictionary: str = "DICT_4X4_50", marker_id: Optional[int] = None,
                 T_marker_object: Optional[np.ndarray] = None):
        self.marker_length_m = check_finite_positive("marker_length_m", marker_length_m)
        code = getattr(cv2.aruco, str(dictionary), None)
        if not str(dictionary).startswith("DICT_") or not isinstance(code, int):
            raise ParameterError(f"dictionary: expected a cv2.aruco DICT_* name, got {dictionary!r}")
        self.dictionary = cv2.aruco.getPredefinedDictionary(code)
        det = cv2.aruco.DetectorParameters()
        det.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX  # sub-pixel corners for the PnP
        self.detector = cv2.aruco.ArucoDetector(self.dictionary, det)
        self.marker_id = None if marker_id is None or int(marker_id) < 0 else int(marker_id)
        T = np.eye(4) if T_marker_object is None else np.asarray(T_marker_object, float)
        if T.shape != (4, 4):
            raise InputShapeError(f"T_marker_object: expected shape (4, 4), got {T.shape}")
        self.T_marker_object = T
        self._obj_pts = marker_object_points(self.marker_length_m)

    def detect(self, image: np.ndarray, K: np.ndarray, dist_coeffs: Optional[np.ndarray] = None) -> list[MarkerPose]:
        """Markers in ``image`` (H, W) grey or (H, W, 3) BGR uint8 with intrinsics ``K`` (3, 3)
        [px] and OpenCV ``dist_coeffs`` (:func:`check_dist_coeffs`; None = no distortion)."""
        img = check_image(image)
        K = np.asarray(K, float)
        if K.shape != (3, 3):
            raise InputShapeError(f"K: expected shape (3, 3), got {K.shape}")
        if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0):
            raise InputValueError(f"K: expected finite values with fx, fy > 0, got {K.tolist()}")
        D = check_dist_coeffs(dist_coeffs)
        with _opencv("ArUco detection"):
            if img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            corners, ids, _ = self.detector.detectMarkers(img)
        out = []
        if ids is None:
            return out
        for c, i in zip(corners, ids.reshape(-1)):
            if self.marker_id is not None and int(i) != self.marker_id:
                continue
            c = c.reshape(4, 2).astype(np.float64)
            with _opencv(f"marker {int(i)} pose"):
                ok, rvec, tvec = cv2.solvePnP(self._obj_pts, c, K, D, flags=cv2.SOLVEPNP_IPPE_SQUARE)
                if not ok:
                    continue
                proj, _ = cv2.projectPoints(self._obj_pts, rvec, tvec, K, D)
            err = float(np.sqrt(np.mean(np.sum((proj.reshape(4, 2) - c) ** 2, axis=1))))
            T = np.eye(4)
            T[:3, :3] = cv2.Rodrigues(rvec)[0]
            T[:3, 3] = tvec.reshape(3)
            out.append(MarkerPose(int(i), T, c, err))
        return out

    def object_pose(self, image: np.ndarray, K: np.ndarray, dist_coeffs: Optional[np.ndarray] = None
                    ) -> Optional[np.ndarray]:
        """``T_cam_object`` (4, 4) from the best (lowest reprojection error) accepted marker,
        or None when none is seen. Without a ``marker_id`` (any id), markers of several ids in
        one image raise :class:`AmbiguousMarkers`: which one is on the object is unknown, and
        taking the best one let the object jump between them from frame to frame."""
        poses = self.detect(image, K, dist_coeffs)
        if not poses:
            return None
        ids = sorted({p.marker_id for p in poses})
        if self.marker_id is None and len(ids) > 1:
            raise AmbiguousMarkers(f"markers of ids {', '.join(map(str, ids))} in one image and no marker id set: "
                                   "which one is the object's is ambiguous")
        best = min(poses, key=lambda p: p.reprojection_error_px)
        return best.T_cam_marker @ self.T_marker_object


class AmbiguousMarkers(InputValueError):
    """Several marker ids in one image for an :class:`ArucoPoseEstimator` that accepts any id."""
