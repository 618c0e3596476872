"""sensor_msgs/CameraInfo <-> :class:`~mocap_nodes.core.types.CameraIntrinsics` (pinhole K + OpenCV distortion)."""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header

from ..core.distortion import pinhole_dist_coeffs
from ..core.types import CameraIntrinsics
from .joint_state import ns_to_stamp


def intrinsics_from_camera_info(msg: CameraInfo) -> CameraIntrinsics:
    """K and the distortion of the message as :class:`CameraIntrinsics`; raises
    InputValueError / InputShapeError when invalid (zero/NaN focal lengths, zero image size,
    a D of another length than OpenCV's, a non-zero D of a model that is not OpenCV's
    pinhole one, e.g. ``equidistant``)."""
    k = list(msg.k)
    D = pinhole_dist_coeffs(str(msg.distortion_model), list(msg.d))
    intr = CameraIntrinsics(float(k[0]), float(k[4]), float(k[2]), float(k[5]), int(msg.width), int(msg.height),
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
    return CameraInfo(header=Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id),
                      height=int(intr.height), width=int(intr.width), distortion_model=model,
                      d=d, k=K.ravel().tolist(), r=np.eye(3).ravel().tolist(), p=P.ravel().tolist())
