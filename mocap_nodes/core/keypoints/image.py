"""Decode raw ``sensor_msgs/Image`` / ``CompressedImage`` payloads into RGB uint8 arrays.

Pure numpy/cv2 (no ROS import): the node passes the message fields in. Supported raw
encodings (names of ROS ``sensor_msgs/image_encodings.hpp``): rgb8, bgr8, rgba8, bgra8,
mono8, and the packed YUV 4:2:2 formats ``yuv422`` (= UYVY) and ``yuv422_yuy2`` (= YUYV).
Compressed: JPEG by simplejpeg (libjpeg-turbo) in strict mode (corrupt data is an error)
unless asked otherwise, everything else (png, ...) by ``cv2.imdecode``.
"""
from __future__ import annotations

import os
import struct

import numpy as np

from ..errors import InputShapeError, InputValueError

#: Largest decoded image accepted [pixels] (8K UHD is 33 MP): a compressed image declaring
#: more (e.g. a 250 kB PNG of 16000 x 16000) is refused before it is decoded.
MAX_IMAGE_PIXELS = 50_000_000
# OpenCV's own limit for the formats whose header is not read here (its default is 2^30);
# mocap_nodes/__init__.py sets it before cv2 loads (OpenCV reads it once, at load)
os.environ.setdefault("OPENCV_IO_MAX_IMAGE_PIXELS", str(MAX_IMAGE_PIXELS))

_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1,
             "yuv422": 2, "uyvy": 2, "yuv422_yuy2": 2, "yuyv": 2}
SUPPORTED_ENCODINGS = tuple(sorted(_CHANNELS))


def decode_raw(encoding: str, width: int, height: int, step: int, data, is_bigendian: int = 0) -> np.ndarray:
    """Return an (height, width, 3) uint8 RGB array (a copy), or raise
    :class:`InputValueError` (unsupported encoding) / :class:`InputShapeError` (size/step)."""
    import cv2
    enc = str(encoding).lower()
    if enc not in _CHANNELS:
        raise InputValueError(f"image encoding: expected one of {list(SUPPORTED_ENCODINGS)}, got {encoding!r}")
    ch = _CHANNELS[enc]
    w, h, step = int(width), int(height), int(step)
    if w <= 0 or h <= 0:
        raise InputShapeError(f"image size: expected width, height > 0, got {w}x{h}")
    if ch == 2 and w % 2:
        raise InputShapeError(f"{enc} image: expected an even width, got {w}")
    if step < w * ch:
        raise InputShapeError(f"image step: expected >= width*{ch} = {w * ch}, got {step}")
    buf = np.frombuffer(bytes(data) if not isinstance(data, (bytes, bytearray, memoryview)) else data,
                        dtype=np.uint8)
    if buf.size != step * h:
        raise InputShapeError(f"image data: expected step*height = {step * h} bytes, got {buf.size}")
    img = buf.reshape(h, step)[:, :w * ch].reshape(h, w, ch) if ch > 1 else buf.reshape(h, step)[:, :w]
    if enc == "rgb8":
        return np.ascontiguousarray(img)
    if enc == "bgr8":
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if enc == "rgba8":
        return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGBA2RGB)
    if enc == "bgra8":
        return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGRA2RGB)
    if enc == "mono8":
        return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_GRAY2RGB)
    if enc in ("yuv422", "uyvy"):
        return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_YUV2RGB_UYVY)
    return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_YUV2RGB_YUYV)


def compressed_image_size(raw: bytes):
    """(width, height) [px] from a PNG or JPEG header, None for other or truncated data."""
    if raw[:8] == b"\x89PNG\r\n\x1a\n" and len(raw) >= 24 and raw[12:16] == b"IHDR":
        return struct.unpack(">II", raw[16:24])
    if raw[:2] == b"\xff\xd8":  # JPEG: walk the marker segments to the frame header (SOFn)
        i = 2
        while i + 9 <= len(raw):
            if raw[i] != 0xFF:
                return None
            marker = raw[i + 1]
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length field
                i += 2
                continue
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                h, w = struct.unpack(">HH", raw[i + 5:i + 9])
                return w, h
            i += 2 + struct.unpack(">H", raw[i + 2:i + 4])[0]
    return None


try:  # strict JPEG decoding (simplejpeg, libjpeg-turbo; in requirements.lock)
    from simplejpeg import decode_jpeg as _strict_jpeg
except ImportError:  # e.g. a colcon install without it: OpenCV decodes, corrupt data undetected
    _strict_jpeg = None
#: whether ``decode_compressed(strict_jpeg=True)`` can detect corrupt JPEG data (simplejpeg)
STRICT_JPEG_AVAILABLE = _strict_jpeg is not None


def decode_compressed(fmt: str, data, strict_jpeg: bool = True) -> np.ndarray:
    """Decode a CompressedImage payload to RGB uint8; raises :class:`InputValueError` (with
    ``strict_jpeg`` and simplejpeg installed also for a JPEG whose data libjpeg-turbo reports
    corrupt; False: OpenCV decodes it as well as it can, for cameras whose every frame
    carries a harmless warning)."""
    import cv2
    raw = bytes(data)
    buf = np.frombuffer(raw, dtype=np.uint8)
    if buf.size == 0:
        raise InputValueError(f"compressed image ({fmt!r}): expected data, got 0 bytes")
    size = compressed_image_size(raw)
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise InputShapeError(f"compressed image ({fmt!r}): {size[0]}x{size[1]} px is more than "
                              f"{MAX_IMAGE_PIXELS} pixels")
    if strict_jpeg and raw[:2] == b"\xff\xd8" and _strict_jpeg is not None:
        # libjpeg-turbo in strict mode: corrupt entropy data (a USB camera's damaged MJPEG
        # frame) is an error; OpenCV's decoder only prints libjpeg's warning and returns a
        # partly grey image
        try:
            return _strict_jpeg(raw, colorspace="RGB", strict=True)
        except ValueError as exc:
            raise InputValueError(f"compressed image ({fmt!r}): cannot decode {buf.size} bytes: corrupt JPEG data "
                                  f"({str(exc)[:160]}; "
                                  "strict_jpeg false decodes such frames anyway)") from None
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    except cv2.error as exc:  # e.g. OpenCV's own size limit (OPENCV_IO_MAX_IMAGE_PIXELS)
        raise InputShapeError(f"compressed image ({fmt!r}): refused by the decoder "
                              f"({str(exc).strip().splitlines()[-1][:160]})") from None
    if img is None:
        raise InputValueError(f"compressed image ({fmt!r}): cannot decode {buf.size} bytes")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def encode_rgb_to_yuv422(rgb: np.ndarray, fmt: str = "yuv422") -> np.ndarray:
    """RGB -> packed UYVY ('yuv422') or YUYV ('yuv422_yuy2') (H, W, 2) uint8, BT.601
    limited ("video") range, which OpenCV's YUV2RGB_UYVY/YUYV invert; for tests and tools."""
    f = rgb.astype(np.float64)
    r, g, b = f[..., 0], f[..., 1], f[..., 2]
    y = np.clip(np.rint(16 + 0.257 * r + 0.504 * g + 0.098 * b), 0, 255).astype(np.uint8)
    u = np.clip(np.rint(128 - 0.148 * r - 0.291 * g + 0.439 * b), 0, 255).astype(np.uint8)
    v = np.clip(np.rint(128 + 0.439 * r - 0.368 * g - 0.071 * b), 0, 255).astype(np.uint8)
    uu = ((u[:, 0::2].astype(np.uint16) + u[:, 1::2]) // 2).astype(np.uint8)
    vv = ((v[:, 0::2].astype(np.uint16) + v[:, 1::2]) // 2).astype(np.uint8)
    out = np.empty(rgb.shape[:2] + (2,), np.uint8)
    if fmt in ("yuv422", "uyvy"):
        out[:, 0::2, 0], out[:, 1::2, 0] = uu, vv
        out[..., 1] = y
    else:
        out[..., 0] = y
        out[:, 0::2, 1], out[:, 1::2, 1] = uu, vv
    return out
