"""Generic numpy structured array <-> ``sensor_msgs/PointCloud2``.

Any 1-D (``height = 1``) or 2-D (``height x width``) structured array whose fields are
scalars of the eight PointCloud2 datatypes (INT8 ... FLOAT64) converts, field offsets and
``point_step`` taken from the dtype (so padding/alignment is preserved), little-endian,
``row_step = width * point_step``. The reverse direction validates the message: data size
== ``row_step * height``, ``row_step >= width * point_step``, every field inside the point,
a known datatype, ``count == 1``; violations raise :class:`InputShapeError` /
:class:`InputValueError` with "expected X, got Y" messages instead of garbage arrays.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from ..core.errors import InputShapeError, InputValueError

# PointField datatype constant -> numpy base type (sensor_msgs/PointField.msg)
DATATYPE_TO_NUMPY = {
    PointField.INT8: np.dtype("i1"), PointField.UINT8: np.dtype("u1"),
    PointField.INT16: np.dtype("i2"), PointField.UINT16: np.dtype("u2"),
    PointField.INT32: np.dtype("i4"), PointField.UINT32: np.dtype("u4"),
    PointField.FLOAT32: np.dtype("f4"), PointField.FLOAT64: np.dtype("f8"),
}
_KIND_SIZE_TO_DATATYPE = {(v.kind, v.itemsize): k for k, v in DATATYPE_TO_NUMPY.items()}


#: Largest point_step accepted [bytes] (a point of 65536 B is no point cloud of ours).
MAX_POINT_STEP = 65536


def dtype_to_fields(dtype: np.dtype) -> list[PointField]:
    """PointFields (name, offset, datatype, count=1) of a structured dtype."""
    dtype = np.dtype(dtype)
    if dtype.fields is None:
        raise InputValueError(f"point dtype: expected a structured dtype, got {dtype}")
    fields = []
    for name, (ft, offset, *_) in sorted(dtype.fields.items(), key=lambda kv: kv[1][1]):
        if ft.shape != () or (ft.kind, ft.itemsize) not in _KIND_SIZE_TO_DATATYPE:
            raise InputValueError(f"field {name!r}: expected a scalar int8..uint32/float32/float64, got {ft}")
        if ft.byteorder == ">":
            raise InputValueError(f"field {name!r}: big-endian dtypes are not written, convert first")
        fields.append(PointField(name=name, offset=int(offset),
                                 datatype=_KIND_SIZE_TO_DATATYPE[(ft.kind, ft.itemsize)], count=1))
    return fields


def fields_to_dtype(fields: Sequence[PointField], point_step: int, big_endian: bool = False) -> np.dtype:
    """Structured dtype (itemsize = point_step) for a message's fields, validated."""
    if not 0 < point_step <= MAX_POINT_STEP:
        raise InputShapeError(f"PointCloud2 point_step: expected 1..{MAX_POINT_STEP} bytes, got {point_step}")
    names, formats, offsets = [], [], []
    for f in fields:
        if f.datatype not in DATATYPE_TO_NUMPY:
            raise InputValueError(f"field {f.name!r}: unknown PointField datatype {f.datatype}")
        if f.count != 1:
            raise InputValueError(f"field {f.name!r}: expected count 1, got {f.count}")
        base = DATATYPE_TO_NUMPY[f.datatype].newbyteorder(">" if big_endian else "<")
        if f.offset < 0 or f.offset + base.itemsize > point_step:
            raise InputShapeError(f"field {f.name!r}: expected offset+size <= point_step {point_step}, "
                                  f"got offset {f.offset} + {base.itemsize}")
        if f.name in names:
            raise InputValueError(f"field {f.name!r} appears twice")
        for other, fmt, off in zip(names, formats, offsets):  # two fields on the same bytes
            if f.offset < off + fmt.itemsize and off < f.offset + base.itemsize:
                raise InputShapeError(f"field {f.name!r} (offset {f.offset}, {base.itemsize} B) overlaps "
                                      f"field {other!r} (offset {off}, {fmt.itemsize} B)")
        names.append(f.name)
        formats.append(base)
        offsets.append(f.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})


def array_to_pointcloud2(points: np.ndarray, header: Optional[Header] = None,
                         is_dense: bool = False) -> PointCloud2:
    """Structured array (N,) or (H, W) -> PointCloud2 (copying the header if given)."""
    pts = np.asarray(points)
    if pts.dtype.fields is None:
        raise InputValueError(f"points: expected a structured array, got dtype {pts.dtype}")
    if pts.ndim == 1:
        height, width = 1, pts.shape[0]
    elif pts.ndim == 2:
        height, width = pts.shape
    else:
        raise InputShapeError(f"points: expected shape (N,) or (H, W), got {pts.shape}")
    msg = PointCloud2()
    if header is not None:
        msg.header = header
    msg.height, msg.width = int(height), int(width)
    msg.fields = dtype_to_fields(pts.dtype)
    msg.is_bigendian = False
    msg.point_step = int(pts.dtype.itemsize)
    msg.row_step = int(pts.dtype.itemsize * width)
    msg.is_dense = bool(is_dense)
    msg.data = np.ascontiguousarray(pts).tobytes()
    return msg


def pointcloud2_to_array(msg: PointCloud2, required: Sequence[str] = ()) -> np.ndarray:
    """PointCloud2 -> structured array of shape (width,) if height == 1 else (H, W).

    ``required``: field names that must be present (:class:`InputValueError` otherwise).
    """
    dtype = fields_to_dtype(msg.fields, int(msg.point_step), bool(msg.is_bigendian))
    missing = [n for n in required if n not in dtype.names]
    if missing:
        raise InputValueError(f"PointCloud2: expected fields {list(required)}, missing {missing} "
                              f"(has {list(dtype.names)})")
    h, w, step, row = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    if w and row < w * step:
        raise InputShapeError(f"PointCloud2 row_step: expected >= width*point_step = {w * step}, got {row}")
    data = bytes(msg.data) if not isinstance(msg.data, (bytes, bytearray)) else msg.data
    if len(data) != row * h:
        raise InputShapeError(f"PointCloud2 data: expected row_step*height = {row * h} bytes "
                              f"({h}x{w} points of {step} B), got {len(data)}")
    if h * w == 0:
        out = np.zeros((0,) if h <= 1 else (h, 0), dtype=dtype)
        return out
    buf = np.frombuffer(data, dtype=np.uint8).reshape(h, row)[:, :w * step]
    arr = np.ascontiguousarray(buf).view(dtype).reshape(h, w)
    if msg.is_bigendian:
        arr = arr.astype(arr.dtype.newbyteorder("<"))
    return arr[0].copy() if h == 1 else arr.copy()
