"""User-supplied top-down COCO-17 keypoint models (RTMPose / HRNet / ViTPose style ONNX).

Model contract (what the usual exports of those families look like):

* input: one float32 tensor ``1 x 3 x H x W`` (NCHW, RGB; batch 1 or dynamic, H, W static),
  values ``(pixel/255 - mean) / std`` per channel; defaults are the ImageNet statistics
  mean = (0.485, 0.456, 0.406), std = (0.229, 0.224, 0.225) (i.e. mmpose's 123.675/58.395
  ... on 0..255).
* output, either
  - heatmaps: ``1 x 17 x h x w`` (any stride H/h; HRNet, ViTPose, SimpleBaseline), decoded
    by arg-max plus the customary quarter-cell shift towards the larger neighbour, the
    confidence being the peak value clipped to [0, 1]; or
  - SimCC (RTMPose): two outputs ``1 x 17 x (W*k)`` and ``1 x 17 x (H*k)``, decoded by
    arg-max on each axis (k from the shapes), confidence = min of the two peaks clipped.
* outputs are float; all of this is checked at load (one inference on a zero input), a
  model that does not fit is a :class:`ModelNotFoundError`;
* keypoint order COCO-17 (nose, eyes, ears, shoulders, elbows, wrists, hips, knees,
  ankles; left before right); they are placed at the matching BlazePose-33 indices, the
  other BlazePose landmarks get confidence 0 and NaN coordinates; no 3D (NaN).

The person crop is an axis-aligned box with the model's aspect ratio, ``padding`` (1.25)
times the person box, taken from the BlazePose person detector when available, else the
whole image (one person).
"""
from __future__ import annotations

import time
from typing import Optional

import numpy as np

from ..distortion import undistort_pixels
from ..errors import ModelNotFoundError, ParameterError, check_finite_positive
from ..ids import IdGenerator
from ..landmarks import NUM_LANDMARKS
from ..types import CameraIntrinsics, KeypointFrame, PersonKeypoints
from .blazepose import (PoseDetector, box_iou, check_common_parameters, check_image, check_outputs,
                        make_session, model_input, probe_outputs)
from .geometry import Roi, crop_to_image, roi_affine

COCO17_TO_BLAZEPOSE = (0, 2, 5, 7, 8, 11, 12, 13, 14, 15, 16, 23, 24, 25, 26, 27, 28)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def decode_heatmaps(hm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, h, w) heatmaps -> (K, 2) sub-cell positions (x = column, y = row) and (K,) peaks."""
    k, h, w = hm.shape
    flat = hm.reshape(k, -1)
    idx = np.argmax(flat, axis=1)
    peak = flat[np.arange(k), idx]
    rows, cols = np.divmod(idx, w)
    x = cols.astype(float)
    y = rows.astype(float)
    for i in range(k):
        r, c = rows[i], cols[i]
        if 0 < c < w - 1:
            x[i] += 0.25 * np.sign(hm[i, r, c + 1] - hm[i, r, c - 1])
        if 0 < r < h - 1:
            y[i] += 0.25 * np.sign(hm[i, r + 1, c] - hm[i, r - 1, c])
    return np.stack([x, y], axis=1), peak


class HeatmapPoseModel:
    """ONNX top-down COCO-17 model (heatmap or SimCC head), see the module docstring."""

    def __init__(self, model_path, num_threads: int = 1, mean=IMAGENET_MEAN, std=IMAGENET_STD,
                 padding: float = 1.25):
        mean, std = np.asarray(mean, float).ravel(), np.asarray(std, float).ravel()
        if mean.size != 3 or std.size != 3 or not np.all(np.isfinite(mean)) or \
                not (np.all(np.isfinite(std)) and np.all(std > 0)):
            raise ParameterError(f"mean/std: expected 3 finite values each, std > 0, "
                                 f"got {mean.tolist()}, {std.tolist()}")
        self.mean, self.std = mean.astype(np.float32), std.astype(np.float32)
        self.padding = check_finite_positive("padding", padding)
        self.session = make_session(model_path, num_threads)
        what = f"heatmap model {model_path}"
        inp = model_input(self.session, what, (1, 3, "H", "W"))
        self.input_name = inp.name
        self.in_h, self.in_w = int(inp.shape[2]), int(inp.shape[3])
        outs = probe_outputs(self.session, what)
        if outs[0].ndim == 4:
            self.kind, expected = "heatmap", {"heatmaps": (1, 17, "h", "w")}
        elif len(outs) >= 2 and outs[0].ndim == outs[1].ndim == 3:
            self.kind, expected = "simcc", {"SimCC x": (1, 17, "Wk"), "SimCC y": (1, 17, "Hk")}
        else:
            raise ModelNotFoundError(f"{what}: expected output 1x17xhxw (heatmaps) "
                                     f"or two 1x17xL (SimCC), got {[a.shape for a in outs]}")
        check_outputs(what, outs, expected)

    def roi_for_box(self, box) -> Roi:
        """Axis-aligned ROI with the model's aspect, ``padding`` x the box (x0, y0, x1, y1)."""
        x0, y0, x1, y1 = [float(v) for v in box]
        w, h = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
        ar = self.in_w / self.in_h
        if w / h > ar:
            h = w / ar
        else:
            w = h * ar
        return Roi((x0 + x1) / 2, (y0 + y1) / 2, w * self.padding, h * self.padding, 0.0)

    def run(self, rgb: np.ndarray, roi: Roi) -> tuple[np.ndarray, np.ndarray]:
        """(17, 2) image pixels and (17,) confidences for the person in ``roi``."""
        import cv2
        crop = cv2.warpAffine(rgb, roi_affine(roi, self.in_w, self.in_h), (self.in_w, self.in_h),
                              flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        x = (crop.astype(np.float32) / 255.0 - self.mean) / self.std
        outs = self.session.run(None, {self.input_name: x.transpose(2, 0, 1)[None].astype(np.float32)})
        if self.kind == "heatmap":
            hm = np.asarray(outs[0])[0]
            xy_cells, peak = decode_heatmaps(hm)
            stride = np.array([self.in_w / hm.shape[2], self.in_h / hm.shape[1]])
            # cell (col, row) covers input pixels col*stride ... (col+1)*stride - 1
            xy_in = (xy_cells + 0.5) * stride - 0.5
        else:
            sx, sy = np.asarray(outs[0])[0], np.asarray(outs[1])[0]
            kx, ky = sx.shape[1] / self.in_w, sy.shape[1] / self.in_h     # SimCC split ratio
            xy_in = np.stack([sx.argmax(1) / kx, sy.argmax(1) / ky], 1)
            peak = np.minimum(sx.max(1), sy.max(1))
        unit = xy_in / np.array([self.in_w, self.in_h])
        return crop_to_image(unit, roi), np.clip(np.nan_to_num(peak), 0.0, 1.0)


class HeatmapPipeline:
    """Image in, :class:`KeypointFrame` out, for a COCO-17 model (2D only)."""

    def __init__(self, model_path, detector_path: Optional[str] = None, max_people: int = 1,
                 num_threads: int = 1, min_detection_score: float = 0.5, id_seed=None,
                 mean=IMAGENET_MEAN, std=IMAGENET_STD, padding: float = 1.25):
        check_common_parameters(max_people, min_detection_score, num_threads)
        self.model = HeatmapPoseModel(model_path, num_threads, mean, std, padding)
        self.detector = PoseDetector(detector_path, num_threads, min_detection_score) if detector_path else None
        self.max_people = int(max_people)
        self.ids = IdGenerator(id_seed)
        self._prev: list[tuple[str, np.ndarray]] = []
        self.stats = {"detector_runs": 0, "landmark_runs": 0, "last_inference_ms": 0.0}

    def reset(self) -> None:
        self._prev = []

    def process(self, rgb: np.ndarray, stamp_ns: int = 0, frame_id: str = "",
                intrinsics: Optional[CameraIntrinsics] = None) -> KeypointFrame:
        """One image ``rgb`` (H, W, 3) uint8 -> the frame's persons: the COCO-17 keypoints of the
        user's heatmap / SimCC model mapped onto the BlazePose landmarks (2D only: no metric
        3D), one person per detector box (or the whole image without a detector)."""
        rgb = check_image(rgb)
        t0 = time.perf_counter()
        h, w = rgb.shape[:2]
        if self.detector is None:
            boxes = [np.array([0.0, 0.0, w, h], float)]
            rois = [Roi(w / 2, h / 2, *self._fit(w, h), 0.0)]
        else:
            dets = self.detector.detect(rgb)[: self.max_people]
            self.stats["detector_runs"] += 1
            rois = [self.model.roi_for_box(d.roi().aabb()) for d in dets]
            boxes = [np.array(r.aabb()) for r in rois]
        persons, now = [], []
        taken = set()
        for roi, box in zip(rois, boxes):
            uv17, c17 = self.model.run(rgb, roi)
            self.stats["landmark_runs"] += 1
            pid = None
            for opid, obox in self._prev:
                if opid not in taken and float(box_iou(obox, box[None])[0]) > 0.3:
                    pid = opid
                    break
            if pid is None:
                pid = self.ids.new(taken=taken | {p for p, _ in self._prev})
            taken.add(pid)
            now.append((pid, box))
            uv = np.full((NUM_LANDMARKS, 2), np.nan)
            conf = np.zeros(NUM_LANDMARKS)
            uv[list(COCO17_TO_BLAZEPOSE)] = uv17 if intrinsics is None else \
                undistort_pixels(uv17, intrinsics.K, intrinsics.dist_coeffs)
            conf[list(COCO17_TO_BLAZEPOSE)] = c17
            persons.append(PersonKeypoints(pid, uv, conf, np.full((NUM_LANDMARKS, 3), np.nan), None))
        self._prev = now
        self.stats["last_inference_ms"] = (time.perf_counter() - t0) * 1000.0
        return KeypointFrame(int(stamp_ns), frame_id, persons)

    def _fit(self, w: float, h: float) -> tuple[float, float]:
        """Whole-image ROI size with the model's aspect, covering the image (no padding)."""
        ar = self.model.in_w / self.model.in_h
        return (w, w / ar) if w / h > ar else (h * ar, h)
