"""``ContactEstimate`` <-> ``sensor_msgs/PointCloud2`` (the foot-contact wire format).

Topic ``/humans/bodies/<id>/foot_contacts`` (REP-155 per-body namespace). One message per
person and keypoint frame, header stamp = the keypoint (image) stamp, ``frame_id`` = the frame
of x, y, z (the keypoints' camera optical frame when the positions come from the keypoints).
Height 1, width 4, one point per contact point in the fixed order ``point`` = 0 l_heel,
1 l_forefoot, 2 r_heel, 3 r_forefoot (names :data:`CONTACT_POINTS`; BlazePose landmarks
29, 31, 30, 32 stand for them). The motion state (one per person) is repeated on every point
so a single stamped message carries the whole Stage II state ``b_t``. Fields:

====================== ======= ==============================================================
name                   type    meaning
====================== ======= ==============================================================
x, y, z                FLOAT32 contact point position [m] in ``frame_id``; NaN if unknown
probability            FLOAT32 contact probability in [0, 1]
stationary_probability FLOAT32 probability that the pose is stationary, in [0, 1]
contact                UINT8   1 = in contact (the estimator's decision), 0 = not
point                  UINT8   0 l_heel, 1 l_forefoot, 2 r_heel, 3 r_forefoot
stationary             UINT8   1 = stationary, 0 = non-stationary (dissertation Sec. 3.4.2)
valid                  UINT8   0 while the estimator warms up (window not full), else 1
====================== ======= ==============================================================

is_dense = False (positions may be NaN).
"""
from __future__ import annotations

from typing import Optional

import numpy as np
from sensor_msgs.msg import PointCloud2

from ..core.contacts import CONTACT_POINTS, ContactEstimate
from ..core.errors import InputShapeError, InputValueError
from .stamps import stamp_to_ns, stamped_header
from .topics import person_topic
from .pointcloud import array_to_pointcloud2, pointcloud2_to_array

TOPIC_NAME = "foot_contacts"
CONTACT_FIELDS = ("x", "y", "z", "probability", "stationary_probability", "contact", "point",
                  "stationary", "valid")
CONTACT_DTYPE = np.dtype({
    "names": list(CONTACT_FIELDS),
    "formats": ["<f4"] * 5 + ["u1"] * 4,
    "offsets": [0, 4, 8, 12, 16, 20, 21, 22, 23],
    "itemsize": 24,
})


def contact_topic(prefix: str, person_id: str) -> str:
    """``<prefix>/<id>/foot_contacts``, e.g. ``/humans/bodies/abcde/foot_contacts``."""
    return person_topic(prefix, person_id, TOPIC_NAME)


def contact_estimate_to_msg(est: ContactEstimate, frame_id: str = "",
                            positions_m: Optional[np.ndarray] = None) -> PointCloud2:
    """Build the 4-point cloud; ``positions_m`` (4, 3) in ``frame_id`` (NaN rows = unknown)
    overrides ``est.position_world_m``."""
    prob = np.asarray(est.prob, float)
    if prob.shape != (len(CONTACT_POINTS),) or np.asarray(est.contact).shape != (len(CONTACT_POINTS),):
        raise InputShapeError(f"contact estimate: expected prob/contact of shape (4,), got {prob.shape}")
    if not (np.all(np.isfinite(prob)) and np.isfinite(est.stationary_prob)):
        raise InputValueError("contact estimate: probabilities must be finite")
    pos = positions_m if positions_m is not None else est.position_world_m
    pos = np.full((4, 3), np.nan) if pos is None else np.asarray(pos, float)
    if pos.shape != (4, 3):
        raise InputShapeError(f"positions_m: expected shape (4, 3), got {pos.shape}")
    arr = np.zeros(4, dtype=CONTACT_DTYPE)
    arr["x"], arr["y"], arr["z"] = pos[:, 0], pos[:, 1], pos[:, 2]
    arr["probability"] = np.clip(prob, 0.0, 1.0)
    arr["stationary_probability"] = float(np.clip(est.stationary_prob, 0.0, 1.0))
    arr["contact"] = np.asarray(est.contact, bool)
    arr["point"] = np.arange(4)
    arr["stationary"] = bool(est.stationary)
    arr["valid"] = bool(est.valid)
    header = stamped_header(est.stamp_ns, frame_id)
    return array_to_pointcloud2(arr, header, is_dense=False)


#: Contact point coordinates beyond this [m] are no reading.
MAX_CONTACT_COORD_M = 1.0e4


def msg_to_contact_estimate(msg: PointCloud2, person_id: str = "") -> ContactEstimate:
    """Parse a foot-contact cloud (points in any order, each index 0..3 once). Raises
    InputShapeError / InputValueError for another shape, flags other than 0 / 1, positions
    that are infinite or beyond :data:`MAX_CONTACT_COORD_M`, or (when ``valid``)
    probabilities outside [0, 1] or NaN."""
    arr = pointcloud2_to_array(msg, required=CONTACT_FIELDS)
    if arr.ndim != 1 or len(arr) != 4:
        raise InputShapeError(f"foot-contact cloud: expected 1x4 points, got {msg.height}x{msg.width}")
    arr = arr[np.argsort(arr["point"], kind="stable")]
    if not np.array_equal(arr["point"], np.arange(4)):
        raise InputValueError(f"foot-contact cloud: expected points 0..3 once each, got {sorted(arr['point'].tolist())}")
    for name in ("contact", "stationary", "valid"):
        flags = arr[name].astype(float)
        if not np.all((flags == 0) | (flags == 1)):
            raise InputValueError(f"foot-contact cloud: {name} must be 0 or 1, got {flags.tolist()}")
    if bool(arr["valid"][0]):
        for name in ("probability", "stationary_probability"):
            p = arr[name].astype(float)
            if not np.all((p >= 0.0) & (p <= 1.0)):  # NaN fails too
                raise InputValueError(f"foot-contact cloud: {name} must be within [0, 1], got {p.tolist()}")
    pos = np.stack([arr["x"], arr["y"], arr["z"]], 1).astype(float)
    if not np.all(np.isnan(pos) | (np.abs(pos) <= MAX_CONTACT_COORD_M)):  # NaN: unknown; inf / absurd: no reading
        raise InputValueError(f"foot-contact cloud: positions must be NaN (unknown) or within "
                              f"{MAX_CONTACT_COORD_M:g} m, got {pos.tolist()}")
    return ContactEstimate(
        stamp_ns=stamp_to_ns(msg.header.stamp), person_id=person_id,
        prob=arr["probability"].astype(float), contact=arr["contact"].astype(bool),
        stationary_prob=float(arr["stationary_probability"][0]), stationary=bool(arr["stationary"][0]),
        valid=bool(arr["valid"][0]), position_world_m=None if np.all(np.isnan(pos)) else pos)
