"""Image-space geometry of the BlazePose pipeline: SSD anchors, rotated ROIs, letterboxing.

Conventions: pixel coordinates [px] as OpenCV and MediaPipe use them: integer values at pixel
centres (pixel (0, 0) is centred at (0, 0)), x right, y down. A :class:`Roi` is a rotated square/rectangle in *image pixels*; its
``rotation`` [rad] follows MediaPipe's ``NormalizedRect.rotation`` (positive = clockwise
on screen, since y points down). A point ``p`` in unit crop coordinates ([0, 1]^2) maps to
the image as ``c + R(rotation) @ ((p - 0.5) * (w, h))`` - the same mapping as MediaPipe's
``LandmarkProjectionCalculator`` and ``ImageToTensorCalculator`` (facts from their sources).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InputShapeError

# pose_detection_cpu.pbtxt (MediaPipe 0.8.4+): SsdAnchorsCalculatorOptions
POSE_DETECTOR_ANCHORS = dict(num_layers=5, min_scale=0.1484375, max_scale=0.75,
                             input_size=224, anchor_offset=0.5, strides=(8, 16, 32, 32, 32),
                             aspect_ratios=(1.0,), interpolated_scale_aspect_ratio=1.0,
                             fixed_anchor_size=True)


def normalize_angle(a: float) -> float:
    """Wrap an angle [rad] into [-pi, pi); NaN for a non-finite angle (a ROI built from
    non-finite points is then rejected as unusable instead of raising here)."""
    if not math.isfinite(a):
        return math.nan
    return a - 2.0 * math.pi * math.floor((a + math.pi) / (2.0 * math.pi))


def ssd_anchors(num_layers=5, min_scale=0.1484375, max_scale=0.75, input_size=224,
                anchor_offset=0.5, strides=(8, 16, 32, 32, 32), aspect_ratios=(1.0,),
                interpolated_scale_aspect_ratio=1.0, fixed_anchor_size=True) -> np.ndarray:
    """SSD anchors as MediaPipe's ``SsdAnchorsCalculator`` generates them.

    Returns (N, 4) float32 rows (x_center, y_center, w, h), normalised to [0, 1]. Layers
    with the same stride are merged (their anchors are interleaved per feature-map cell).
    """
    def scale_of(i):
        if len(strides) == 1:
            return (min_scale + max_scale) * 0.5
        return min_scale + (max_scale - min_scale) * i / (len(strides) - 1.0)

    out = []
    layer = 0
    while layer < num_layers:
        ws, hs = [], []
        last = layer
        while last < len(strides) and strides[last] == strides[layer]:
            scale = scale_of(last)
            for ar in aspect_ratios:
                r = math.sqrt(ar)
                hs.append(scale / r)
                ws.append(scale * r)
            if interpolated_scale_aspect_ratio > 0.0:
                nxt = 1.0 if last == len(strides) - 1 else scale_of(last + 1)
                s = math.sqrt(scale * nxt)
                r = math.sqrt(interpolated_scale_aspect_ratio)
                hs.append(s / r)
                ws.append(s * r)
            last += 1
        fm = int(math.ceil(input_size / strides[layer]))
        for y in range(fm):
            for x in range(fm):
                for w, h in zip(ws, hs):
                    cx = (x + anchor_offset) / fm
                    cy = (y + anchor_offset) / fm
                    out.append((cx, cy, 1.0, 1.0) if fixed_anchor_size else (cx, cy, w, h))
        layer = last
    return np.asarray(out, dtype=np.float32)


@dataclass
class Roi:
    """A rotated rectangle in image pixels: centre, size [px] and rotation [rad]."""
    cx: float
    cy: float
    w: float
    h: float
    rotation: float = 0.0

    def corners(self) -> np.ndarray:
        """(4, 2) corners in image pixels (crop TL, TR, BR, BL)."""
        unit = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
        return crop_to_image(unit, self)

    def aabb(self) -> tuple[float, float, float, float]:
        """Axis-aligned bounds of the rotated ROI in image pixels: (x_min, y_min, x_max, y_max) [px]."""
        c = self.corners()
        return float(c[:, 0].min()), float(c[:, 1].min()), float(c[:, 0].max()), float(c[:, 1].max())


def _rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def crop_to_image(p_unit: np.ndarray, roi: Roi) -> np.ndarray:
    """Map (N, 2) unit crop coordinates ([0,1]^2) to image pixels through ``roi``."""
    p = (np.asarray(p_unit, float) - 0.5) * np.array([roi.w, roi.h])
    return p @ _rot(roi.rotation).T + np.array([roi.cx, roi.cy])


def image_to_crop(p_img: np.ndarray, roi: Roi) -> np.ndarray:
    """Inverse of :func:`crop_to_image`."""
    p = (np.asarray(p_img, float) - np.array([roi.cx, roi.cy])) @ _rot(roi.rotation)
    return p / np.array([roi.w, roi.h]) + 0.5


def roi_affine(roi: Roi, out_w: int, out_h: int) -> np.ndarray:
    """2x3 affine matrix (for ``cv2.warpAffine``) taking image pixels to crop pixels.

    Same mapping as MediaPipe's CPU ``ImageToTensorCalculator`` (``cv::boxPoints`` of the
    rotated rect -> corners (0, 0) ... (out_w, out_h), ``getPerspectiveTransform``): crop
    pixel (i, j) samples the unit crop coordinate (i / out_w, j / out_h). Verified against
    MediaPipe 0.10 on the astronaut photo (landmarks agree to a median 0.15 px).
    """
    rt = _rot(roi.rotation).T
    s = np.diag([out_w / roi.w, out_h / roi.h])
    a = s @ rt
    b = -a @ np.array([roi.cx, roi.cy]) + np.array([out_w * 0.5, out_h * 0.5])
    return np.hstack([a, b[:, None]]).astype(np.float64)


def rect_from_alignment(center_xy, scale_xy, target_angle: float = math.pi / 2,
                        scale: float = 1.25) -> Roi:
    """MediaPipe ``AlignmentPointsRectsCalculator`` + ``RectTransformationCalculator``
    (``scale_x = scale_y = scale``, ``square_long: true``), computed in image pixels.

    ``center_xy``: the alignment centre (mid-hip for the pose detector / auxiliary landmark
    33); ``scale_xy``: the point that encodes size and rotation (keypoint 1 / landmark 34).
    The raw box side is twice their distance; the rotation turns the centre->scale vector
    to ``target_angle`` (90 deg = pointing up, y flipped as in MediaPipe).
    """
    x0, y0 = float(center_xy[0]), float(center_xy[1])
    x1, y1 = float(scale_xy[0]), float(scale_xy[1])
    size = 2.0 * math.hypot(x1 - x0, y1 - y0)
    rotation = normalize_angle(target_angle - math.atan2(-(y1 - y0), x1 - x0))
    side = size * scale  # square_long of a square stays square
    return Roi(x0, y0, side, side, rotation)


@dataclass
class Letterbox:
    """Keep-aspect resize of an image into a square (or W x H) model input, zero-padded.

    ``scale`` [model px / image px]; ``pad_x``, ``pad_y`` [model px] on the left/top.
    """
    scale: float
    pad_x: float
    pad_y: float
    out_w: int
    out_h: int

    @classmethod
    def fit(cls, img_w: int, img_h: int, out_w: int, out_h: int) -> "Letterbox":
        """The keep-aspect scaling of an ``img_w`` x ``img_h`` image into an ``out_w`` x
        ``out_h`` model input [px], centred with equal padding; InputShapeError for an empty image."""
        if img_w <= 0 or img_h <= 0:
            raise InputShapeError(f"image size: expected > 0, got {img_w}x{img_h}")
        s = min(out_w / img_w, out_h / img_h)
        return cls(s, (out_w - img_w * s) / 2.0, (out_h - img_h * s) / 2.0, out_w, out_h)

    def affine(self) -> np.ndarray:
        """2x3 matrix image px -> model px (MediaPipe's keep-aspect ImageToTensor mapping)."""
        s = self.scale
        return np.array([[s, 0.0, self.pad_x], [0.0, s, self.pad_y]])

    def to_image(self, xy_model: np.ndarray) -> np.ndarray:
        """Model-input pixel coordinates -> image pixel coordinates."""
        xy = np.asarray(xy_model, float)
        return (xy - np.array([self.pad_x, self.pad_y])) / self.scale

    def to_model(self, xy_img: np.ndarray) -> np.ndarray:
        """Image pixel coordinates (..., 2) [px] -> model-input pixel coordinates [px]."""
        return np.asarray(xy_img, float) * self.scale + np.array([self.pad_x, self.pad_y])
