"""sensor_msgs/CameraInfo <-> :class:`~mocap_nodes.core.types.CameraIntrinsics` (pinhole K + OpenCV distortion)."""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header

from ..core.distortion import pinhole_dist_coeffs
from ..core.types import CameraIntrinsics
from .stamps import stamped_header


def intrinsics_from_camera_info(msg: CameraInfo) -> CameraIntrinsics:
    """K and the distortion of the message as :class:`CameraIntrinsics` of the image the camera
    publishes: with binning or a region of interest (REP-104: K, width and height describe the
    full-resolution sensor; the published image is the ROI ``roi`` of it, binned by
    ``binning_x`` x ``binning_y``; 0 = 1) K becomes ``fx / bx``, ``(cx - x_offset) / bx`` (the
    same in y) and the size ``roi size / binning``. Raises InputValueError / InputShapeError
    when invalid: zero/NaN focal lengths, zero image size, a K that is not a pinhole matrix
    ``[fx, 0, cx, 0, fy, cy, 0, 0, 1]`` (skew is not supported), an ROI outside the sensor, a D
    of another length than OpenCV's, a non-zero D of a model that is not OpenCV's pinhole one
    (e.g. ``equidistant``), a D that does not map the image consistently
    (:meth:`CameraIntrinsics.validate`)."""
    from ..core.errors import InputValueError
    k = [float(x) for x in msg.k]
    if len(k) != 9:
        raise InputValueError(f"camera_info K: expected 9 values, got {len(k)}")
    fx, fy = k[0], k[4]
    off = (abs(k[1]), abs(k[3]), abs(k[6]), abs(k[7]), abs(k[8] - 1.0))
    if all(map(np.isfinite, k)) and fx > 0.0 and fy > 0.0 and (
            off[0] > 1e-6 * fx or max(off[1:4]) > 1e-9 or off[4] > 1e-9):
        raise InputValueError(f"camera_info K: expected a pinhole matrix [fx, 0, cx, 0, fy, cy, 0, 0, 1] "
                              f"(row-major; skew is not supported), got {k}")
    D = pinhole_dist_coeffs(str(msg.distortion_model), list(msg.d))
    bx, by = int(msg.binning_x) or 1, int(msg.binning_y) or 1
    width, height = int(msg.width), int(msg.height)
    roi = msg.roi
    x0, y0, rw, rh = int(roi.x_offset), int(roi.y_offset), int(roi.width), int(roi.height)
    if rw == 0 and rh == 0:  # REP-104: ROI all zeros = the full resolution
        x0 = y0 = 0
        rw, rh = width, height
    if rw <= 0 or rh <= 0 or x0 + rw > width or y0 + rh > height:
        raise InputValueError(f"camera_info roi (x {x0}, y {y0}, {rw}x{rh}) does not lie within the "
                              f"{width}x{height} sensor")
    intr = CameraIntrinsics(fx / bx, fy / by, (k[2] - x0) / bx, (k[5] - y0) / by, rw // bx, rh // by,
                            () if D is None else tuple(float(x) for x in D))
    intr.validate()
    return intr


def camera_info_from_intrinsics(intr: CameraIntrinsics, stamp_ns: int, frame_id: str) -> CameraInfo:
    """CameraInfo of the camera (R = I, P = [K | 0]); D = ``intr.dist_coeffs`` as
    ``plumb_bob`` (5 values) or, when longer, ``rational_polynomial``."""
    K = intr.K
    P = np.zeros((3, 4))
    P[:, :3] = K
    d = [float(x) for x in intr.dist_coeffs]
    model = "plumb_bob" if len(d) <= 5 else "rational_polynomial"
    d = d + [0.0] * (5 - len(d)) if len(d) <= 5 else d
    return CameraInfo(header=stamped_header(stamp_ns, frame_id),
                      height=int(intr.height), width=int(intr.width), distortion_model=model,
                      d=d, k=K.ravel().tolist(), r=np.eye(3).ravel().tolist(), p=P.ravel().tolist())


def camera_info_from_yaml(path) -> CameraInfo:
    """A CameraInfo from a camera calibration YAML file as ``camera_calibration`` /
    ``camera_info_manager`` write it (``image_width``, ``image_height``, ``camera_matrix``
    ``{rows, cols, data}``, ``distortion_model``, ``distortion_coefficients {data}``; optional
    ``rectification_matrix``, ``projection_matrix``, ``camera_name`` as frame_id). Raises
    ParameterError naming the file and the field on a missing or malformed one; the
    intrinsics themselves are checked as any CameraInfo's (:func:`intrinsics_from_camera_info`)."""
    from pathlib import Path

    import yaml

    from ..core.errors import MocapError, ParameterError
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as exc:  # also a binary file
        what = " ".join(str(exc).split())  # the YAML parser's message is several lines
        raise ParameterError(f"camera calibration {path}: cannot read it: {what}") from exc

    def matrix(name: str, n: int, required: bool = True):
        """``name``'s numbers: ``{rows, cols, data}`` (rows x cols must match) or a plain list;
        ``n`` of them (0: any number); None when absent and not ``required``."""
        m = doc.get(name) if isinstance(doc, dict) else None
        if m is None and not required:
            return None
        data = m.get("data") if isinstance(m, dict) else m
        bad = ParameterError(f"camera calibration {path}: {name}: expected {{rows, cols, data: [{n or 'k'} numbers]}} "
                             f"or a list of {n or 'k'} numbers, got {m!r}")
        if not isinstance(data, (list, tuple)):
            raise bad
        try:
            v = [float(x) for x in data]
        except (TypeError, ValueError) as exc:
            raise bad from exc
        shape = (m.get("rows"), m.get("cols")) if isinstance(m, dict) else (None, None)
        try:
            size_ok = None in shape or int(shape[0]) * int(shape[1]) == len(v)
        except (TypeError, ValueError, OverflowError):  # rows: x, rows: .inf
            size_ok = False
        if (n and len(v) != n) or (not v and required) or not size_ok:
            raise bad
        return v

    if not isinstance(doc, dict):
        raise ParameterError(f"camera calibration {path}: expected a mapping (image_width, camera_matrix, ...)")
    try:
        width, height = int(doc["image_width"]), int(doc["image_height"])
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise ParameterError(f"camera calibration {path}: image_width / image_height: expected integers") from exc
    if width <= 0 or height <= 0:
        raise ParameterError(f"camera calibration {path}: image_width / image_height: expected > 0, got "
                             f"{width} x {height}")
    K = matrix("camera_matrix", 9)
    if K[1] != 0.0 or K[3] != 0.0 or K[6] != 0.0 or K[7] != 0.0 or K[8] != 1.0:
        raise ParameterError(f"camera calibration {path}: camera_matrix: expected a pinhole K "
                             f"[fx, 0, cx, 0, fy, cy, 0, 0, 1] (row-major), got {K}")
    D = matrix("distortion_coefficients", 0, required=False) or []
    R = matrix("rectification_matrix", 9, required=False) or np.eye(3).ravel().tolist()
    P = matrix("projection_matrix", 12, required=False) or np.c_[np.reshape(K, (3, 3)), np.zeros(3)].ravel().tolist()
    msg = CameraInfo(header=Header(frame_id=str(doc.get("camera_name", "") or "")), width=width, height=height,
                     distortion_model=str(doc.get("distortion_model", "plumb_bob") or "plumb_bob"),
                     d=D, k=K, r=R, p=P)
    try:
        intrinsics_from_camera_info(msg)
    except MocapError as exc:
        raise ParameterError(f"camera calibration {path}: {exc}") from exc
    return msg

