"""``KeypointFrame`` <-> ``sensor_msgs/PointCloud2`` (the project's keypoint wire format).

One point per (person, landmark): height 1, width = 33 x persons (0 when nobody is seen -
a processed frame is always published). Header = the image header (stamp, frame_id =
camera optical frame). Fields:

========== ======= ======================================================================
name       type    meaning
========== ======= ======================================================================
u, v       FLOAT32 pixel coordinates [px] in the input image (undistorted to K when its
                   camera_info has a non-zero D)
confidence FLOAT32 per-landmark confidence in [0, 1] (BlazePose: visibility x presence)
x, y, z    FLOAT32 absolute position [m] in the camera optical frame (NaN: no intrinsics
                   or no root estimate); root translation is an approximate LS estimate
rx, ry, rz FLOAT32 hip-centred position [m] (origin = hip midpoint), camera optical axes
landmark   UINT16  BlazePose landmark index 0..32
person     UINT32  person id code (base-26 value of the 5-letter id, core/ids.py)
========== ======= ======================================================================

is_dense = False. Points are grouped per person, landmarks in index order.
"""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from ..core.errors import InputShapeError, InputValueError, MocapError
from ..core.ids import decode_id, encode_id
from ..core.landmarks import NUM_LANDMARKS
from ..core.types import KeypointFrame, PersonKeypoints
from .stamps import stamp_to_ns, stamped_header
from .pointcloud import array_to_pointcloud2, pointcloud2_to_array

DEFAULT_TOPIC = "/mocap/keypoints"
#: Most persons a keypoint cloud may carry (more is refused as malformed: every person costs
#: each subscriber a fit, a physics stage and its topics).
MAX_PERSONS = 32
KEYPOINT_FIELDS = ("u", "v", "confidence", "x", "y", "z", "rx", "ry", "rz", "landmark", "person")
KEYPOINT_DTYPE = np.dtype({
    "names": list(KEYPOINT_FIELDS),
    "formats": ["<f4"] * 9 + ["<u2", "<u4"],
    "offsets": [0, 4, 8, 12, 16, 20, 24, 28, 32, 36, 40],
    "itemsize": 44,
})


def keypoint_frame_to_array(frame: KeypointFrame) -> np.ndarray:
    """The wire format's structured array (:data:`KEYPOINT_DTYPE`, 33 rows per person):
    ``u, v`` [px], ``confidence``, ``x, y, z`` [m] in the camera optical frame (NaN without
    intrinsics), ``rx, ry, rz`` [m] hip-centred in camera axes, ``landmark``, ``person`` (the
    id's code). Raises InputShapeError / InputValueError for a malformed person."""
    n = len(frame.persons)
    arr = np.zeros(n * NUM_LANDMARKS, dtype=KEYPOINT_DTYPE)
    for k, p in enumerate(frame.persons):
        p.validate(body_extent=False)  # published as detected; the consumers refuse collapsed bodies
        s = slice(k * NUM_LANDMARKS, (k + 1) * NUM_LANDMARKS)
        arr["u"][s], arr["v"][s] = p.uv_px[:, 0], p.uv_px[:, 1]
        arr["confidence"][s] = p.confidence
        xyz = p.xyz_cam_m if p.xyz_cam_m is not None else np.full((NUM_LANDMARKS, 3), np.nan)
        arr["x"][s], arr["y"][s], arr["z"][s] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        rel = p.xyz_rel_cam_m
        arr["rx"][s], arr["ry"][s], arr["rz"][s] = rel[:, 0], rel[:, 1], rel[:, 2]
        arr["landmark"][s] = np.arange(NUM_LANDMARKS)
        arr["person"][s] = encode_id(p.person_id)
    return arr


def keypoint_frame_to_msg(frame: KeypointFrame, header: Header | None = None) -> PointCloud2:
    """Build the keypoint cloud; ``header`` (the image header) wins over the frame's own
    stamp/frame_id when given."""
    if header is None:
        header = stamped_header(frame.stamp_ns, frame.frame_id)
    return array_to_pointcloud2(keypoint_frame_to_array(frame), header, is_dense=False)


def msg_to_keypoint_frame(msg: PointCloud2, on_bad_person=None) -> KeypointFrame:
    """Parse a keypoint cloud back; raises on missing fields or a wrong shape. A person whose
    landmarks are not 0..32 once each (or whose id code is invalid) raises too, unless
    ``on_bad_person(code, error)`` is given: then that person is left out and reported."""
    arr = pointcloud2_to_array(msg, required=KEYPOINT_FIELDS)
    if arr.ndim != 1:
        raise InputShapeError(f"keypoint cloud: expected height 1, got {msg.height}")
    for name in ("landmark", "person"):
        if arr.dtype[name].kind not in "iu":
            raise InputValueError(f"keypoint cloud: field {name!r} must be an integer type, got {arr.dtype[name]}")
    if len(arr) > MAX_PERSONS * NUM_LANDMARKS:
        raise InputShapeError(f"keypoint cloud: {len(arr)} points, more than {MAX_PERSONS} persons x {NUM_LANDMARKS}")
    persons = []
    codes, first = np.unique(arr["person"], return_index=True)
    for code in codes[np.argsort(first)]:
        rows = arr[arr["person"] == code]
        rows = rows[np.argsort(rows["landmark"], kind="stable")]
        try:
            if len(rows) != NUM_LANDMARKS or not np.array_equal(rows["landmark"], np.arange(NUM_LANDMARKS)):
                raise InputValueError(f"keypoint cloud: person {code}: expected landmarks 0..32 once each, "
                                      f"got {sorted(rows['landmark'].tolist())}")
            person_id = decode_id(int(code))
        except MocapError as exc:
            if on_bad_person is None:
                raise
            on_bad_person(int(code), exc)
            continue
        xyz = np.stack([rows["x"], rows["y"], rows["z"]], 1).astype(float)
        persons.append(PersonKeypoints(
            person_id=person_id,
            uv_px=np.stack([rows["u"], rows["v"]], 1).astype(float),
            confidence=rows["confidence"].astype(float),
            xyz_rel_cam_m=np.stack([rows["rx"], rows["ry"], rows["rz"]], 1).astype(float),
            xyz_cam_m=None if np.all(np.isnan(xyz)) else xyz))
    return KeypointFrame(stamp_to_ns(msg.header.stamp), msg.header.frame_id, persons)
