"""MediaPipe BlazePose two-stage pipeline on onnxruntime (no MediaPipe dependency).

Stages, as MediaPipe's ``pose_landmark_cpu`` graph runs them (parameters taken from its
graph files, cited per constant below):

1. person detector (``pose_detection``): letterboxed 224x224 RGB in [-1, 1], SSD anchor
   decoding (2254 anchors, 12 coords: box + 4 keypoints), sigmoid scores, weighted NMS;
2. ROI from the detector's alignment keypoints (0 = mid-hip, 1 = size/rotation point):
   side = 2 |k1 - k0| * 1.25, rotated so k0->k1 points up;
3. landmark model (``pose_landmark_{lite,full,heavy}``) on the 256x256 rotated crop, RGB
   in [0, 1]: 39 x (x, y, z, visibility, presence) in crop pixels, pose presence score,
   64x64x39 heatmaps (optional refinement), 39 x 3 world landmarks [m];
4. landmarks projected back to image pixels; world landmarks rotated back by the ROI
   rotation (about the optical axis), re-centred on the hip midpoint;
5. tracking: the next ROI comes from auxiliary landmarks 33/34 the same way; the detector
   re-runs only when a track's presence drops below ``min_presence`` (or periodically
   while fewer than ``max_people`` are tracked).

Optional test-time refinements that MediaPipe does not do (both off by default; on the
astronaut photo neither lowers the max error, see docs/keypoints.md): ``flip_average``
(second inference on the mirrored crop, left/right swapped back, visibility-weighted mean)
and ``roi_refine_passes`` (a new detection's landmarks re-run on the ROI re-derived from
them, as the next tracked frame would).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Optional

import numpy as np
from scipy.special import expit

from ..camera import solve_root_translation
from ..distortion import undistort_pixels
from ..errors import InputShapeError, MocapError, ModelNotFoundError, ParameterError, check_int, check_number
from ..ids import IdGenerator
from ..landmarks import MIRROR, NUM_LANDMARKS
from ..types import CameraIntrinsics, KeypointFrame, PersonKeypoints
from . import models as M
from .geometry import (POSE_DETECTOR_ANCHORS, Letterbox, Roi, crop_to_image, rect_from_alignment,
                       roi_affine, ssd_anchors)

DETECTOR_INPUT = 224
LANDMARK_INPUT = 256
NUM_MODEL_LANDMARKS = 39          # 33 body + 6 auxiliary (33/34 = ROI alignment points)
ROI_SCALE = 1.25                  # pose_detection_to_roi / pose_landmarks_to_roi, MP >= 0.8.4
NMS_IOU = 0.3                     # pose_detection_cpu: min_suppression_threshold
SCORE_CLIP = 100.0                # pose_detection_cpu: score_clipping_thresh
HEATMAP_KERNEL = 7                # tensors_to_pose_landmarks_and_segmentation: kernel_size
HEATMAP_MIN_CONF = 0.5            # RefineLandmarksFromHeatmapCalculator default
ROOT_MIN_CONFIDENCE = 0.3         # landmarks used for the absolute root placement
ROOT_MIN_POINTS = 4


def make_session(path, num_threads: int = 1, keep_outputs: Optional[list] = None):
    """onnxruntime CPU session; a bad/corrupt file raises :class:`ModelNotFoundError`.

    ``keep_outputs``: output names to keep; the graph is pruned to what they need (e.g. the
    BlazePose segmentation head, unused here, costs a large part of the landmark model).
    """
    import onnxruntime as ort
    p = M.check_model_file(path)
    so = ort.SessionOptions()
    so.intra_op_num_threads = int(num_threads)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.log_severity_level = 3
    source = str(p)
    try:
        if keep_outputs:
            import onnx
            import onnx.utils
            proto = onnx.load(str(p))
            names = [o.name for o in proto.graph.output]
            if set(keep_outputs) <= set(names) and len(proto.graph.input) == 1:
                proto = onnx.utils.Extractor(proto).extract_model([proto.graph.input[0].name], list(keep_outputs))
                source = proto.SerializeToString()
        return ort.InferenceSession(source, so, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime / onnx raise their own exception types
        raise ModelNotFoundError(f"cannot load ONNX model {p}: {str(exc).splitlines()[0][:200]} "
                                 f"(for the built-in models run: {M.FETCH_COMMAND})") from exc


def _dims(spec) -> str:
    """``(1, 17, "h", "w")`` -> ``"1x17xhxw"`` (a str entry = any size)."""
    return "x".join(str(d) for d in spec)


def model_input(session, what: str, shape: tuple):
    """The one input of ``session``, which must be float32 of ``shape`` (int = that size, str
    = any static size; the batch, always 1 here, may also be dynamic); else
    :class:`ModelNotFoundError`."""
    ins = session.get_inputs()
    s = list(ins[0].shape) if len(ins) == 1 else []
    ok = (len(ins) == 1 and ins[0].type == "tensor(float)" and len(s) == len(shape)
          and (s[0] == 1 or not isinstance(s[0], int))
          and all(isinstance(d, int) and d > 0 and (isinstance(e, str) or d == e)
                  for d, e in zip(s[1:], shape[1:])))
    if not ok:
        got = ", ".join(f"{i.type} {i.shape}" for i in ins)
        raise ModelNotFoundError(f"{what}: expected one float32 input {_dims(shape)} (batch 1 or dynamic), got {got}")
    return ins[0]


def probe_outputs(session, what: str, names: Optional[list] = None) -> list[np.ndarray]:
    """Outputs ``names`` (None = all) of one inference on an all-zero batch-1 input (after
    :func:`model_input`): their real shapes and dtypes, known before the first frame."""
    inp = session.get_inputs()[0]
    x = np.zeros([1] + [int(d) for d in inp.shape[1:]], np.float32)
    try:
        return [np.asarray(o) for o in session.run(names, {inp.name: x})]
    except Exception as exc:  # onnxruntime raises its own exception types
        raise ModelNotFoundError(f"{what}: inference on a zero input failed: "
                                 f"{str(exc).splitlines()[0][:200]}") from exc


def check_outputs(what: str, outs: list, expected: dict) -> None:
    """:class:`ModelNotFoundError` unless the first outputs are floating point and match
    ``expected`` (label -> number of values (int) or shape (tuple, see :func:`model_input`))."""
    if len(outs) < len(expected):
        raise ModelNotFoundError(f"{what}: expected {len(expected)} outputs ({'; '.join(expected)}), "
                                 f"got {len(outs)}: {[a.shape for a in outs]}")
    for i, ((label, spec), a) in enumerate(zip(expected.items(), outs)):
        if isinstance(spec, int):
            ok, desc = a.size == spec, f"with {spec} values"
        else:
            ok = a.ndim == len(spec) and all(isinstance(e, str) or e == d for e, d in zip(spec, a.shape))
            desc = _dims(spec)
        if not (ok and np.issubdtype(a.dtype, np.floating)):
            raise ModelNotFoundError(f"{what}: output {i} ({label}): expected a float tensor {desc}, "
                                     f"got {a.dtype} {a.shape}")


def check_image(rgb) -> np.ndarray:
    """``rgb`` if it is a uint8 (H, W, 3) RGB image of at least 8 x 8 px, else
    InputShapeError naming what it is."""
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise InputShapeError(f"image: expected uint8 array (H, W, 3) RGB, got "
                              f"{getattr(rgb, 'dtype', type(rgb))} {getattr(rgb, 'shape', None)}")
    if rgb.shape[0] < 8 or rgb.shape[1] < 8:
        raise InputShapeError(f"image: expected at least 8x8 pixels, got {rgb.shape[1]}x{rgb.shape[0]}")
    return rgb


# --------------------------------------------------------------------------------------
# detector
# --------------------------------------------------------------------------------------
@dataclass
class Detection:
    """A person detection in image pixels: face box (x0, y0, x1, y1), 4 keypoints, score."""
    score: float
    box: np.ndarray
    keypoints: np.ndarray

    def roi(self, scale: float = ROI_SCALE) -> Roi:
        return rect_from_alignment(self.keypoints[0], self.keypoints[1], math.pi / 2, scale)


def decode_detections(raw_boxes: np.ndarray, raw_scores: np.ndarray, anchors: np.ndarray,
                      input_size: float = DETECTOR_INPUT, min_score: float = 0.5):
    """SSD decoding (MediaPipe ``TensorsToDetectionsCalculator``, ``reverse_output_order``,
    x/y/w/h scale = input size, anchors of fixed size 1). Returns (scores (K,),
    boxes (K, 4) as x0, y0, x1, y1 and keypoints (K, 4, 2)), all normalised to the
    (letterboxed) model input."""
    raw_boxes = np.asarray(raw_boxes, np.float32).reshape(-1, 12)
    raw_scores = np.asarray(raw_scores, np.float32).reshape(-1)
    if raw_boxes.shape[0] != anchors.shape[0] or raw_scores.shape[0] != anchors.shape[0]:
        raise InputShapeError(f"detector output: expected {anchors.shape[0]} boxes, got "
                              f"{raw_boxes.shape[0]} / {raw_scores.shape[0]}")
    scores = expit(np.clip(raw_scores, -SCORE_CLIP, SCORE_CLIP))
    keep = np.nonzero(scores >= min_score)[0]
    a = anchors[keep]
    r = raw_boxes[keep] / input_size
    cx = r[:, 0] * a[:, 2] + a[:, 0]
    cy = r[:, 1] * a[:, 3] + a[:, 1]
    w = r[:, 2] * a[:, 2]
    h = r[:, 3] * a[:, 3]
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    kp = r[:, 4:].reshape(-1, 4, 2) * a[:, None, 2:4] + a[:, None, 0:2]
    return scores[keep], boxes, kp


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of one box a (4,) against boxes b (N, 4), all as x0, y0, x1, y1."""
    b = np.atleast_2d(b)
    ix = np.clip(np.minimum(a[2], b[:, 2]) - np.maximum(a[0], b[:, 0]), 0, None)
    iy = np.clip(np.minimum(a[3], b[:, 3]) - np.maximum(a[1], b[:, 1]), 0, None)
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def weighted_nms(scores, boxes, keypoints, iou_threshold: float = NMS_IOU, max_out: int = 100):
    """MediaPipe's WEIGHTED non-max suppression: each kept detection is the score-weighted
    average (box and keypoints) of all remaining candidates overlapping the best one by
    IoU > threshold; its score stays the best one's. Returns a list of (score, box, kps)."""
    order = list(np.argsort(-np.asarray(scores), kind="stable"))
    out = []
    while order and len(out) < max_out:
        best = order[0]
        ious = box_iou(boxes[best], boxes[order])
        group = [order[i] for i in range(len(order)) if ious[i] > iou_threshold or i == 0]
        w = scores[group][:, None]
        box = (boxes[group] * w).sum(0) / w.sum()
        kps = (keypoints[group] * w[:, :, None]).sum(0) / w.sum()
        out.append((float(scores[best]), box, kps))
        gs = set(group)
        order = [i for i in order if i not in gs]
    return out


class PoseDetector:
    """BlazePose person detector (``pose_detection.onnx``)."""

    def __init__(self, model_path, num_threads: int = 1, min_score: float = 0.5,
                 nms_iou: float = NMS_IOU):
        self.session = make_session(model_path, num_threads)
        what = f"detector {model_path}"
        self.input_name = model_input(self.session, what, (1, DETECTOR_INPUT, DETECTOR_INPUT, 3)).name
        self.anchors = ssd_anchors(**POSE_DETECTOR_ANCHORS)
        n = len(self.anchors)
        self._outputs = [o.name for o in self.session.get_outputs()][:2]
        check_outputs(what, probe_outputs(self.session, what, self._outputs),
                      {f"boxes, {n} anchors x 12": n * 12, f"scores, {n} anchors": n})
        self.min_score = float(min_score)
        self.nms_iou = float(nms_iou)

    def detect(self, rgb: np.ndarray) -> list[Detection]:
        """Persons in ``rgb`` (H, W, 3) uint8, best first: score, box and the 4 alignment
        keypoints in image pixels (letterboxed 224 x 224 input, SSD anchors, weighted NMS)."""
        import cv2
        h, w = rgb.shape[:2]
        lb = Letterbox.fit(w, h, DETECTOR_INPUT, DETECTOR_INPUT)
        x = cv2.warpAffine(rgb, lb.affine(), (DETECTOR_INPUT, DETECTOR_INPUT), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
        x = x.astype(np.float32) * (2.0 / 255.0) - 1.0
        raw_boxes, raw_scores = self.session.run(self._outputs, {self.input_name: x[None]})
        scores, boxes, kps = decode_detections(raw_boxes, raw_scores, self.anchors,
                                               DETECTOR_INPUT, self.min_score)
        dets = []
        for s, b, k in weighted_nms(scores, boxes, kps, self.nms_iou):
            b_img = lb.to_image(b.reshape(2, 2) * DETECTOR_INPUT).reshape(4)
            k_img = lb.to_image(k * DETECTOR_INPUT)
            dets.append(Detection(s, b_img, k_img))
        return dets


# --------------------------------------------------------------------------------------
# landmark model
# --------------------------------------------------------------------------------------
@dataclass
class LandmarkResult:
    """Landmark model output mapped to the image: ``uv`` (39, 2) [px], ``z`` (39,) [px,
    relative depth scaled like x], ``visibility``/``presence`` (39,) in [0, 1],
    ``pose_score`` in [0, 1], ``world`` (33, 3) [m] hip-centred in camera-aligned axes."""
    uv: np.ndarray
    z: np.ndarray
    visibility: np.ndarray
    presence: np.ndarray
    pose_score: float
    world: np.ndarray
    roi: Roi


def refine_from_heatmap(xy_unit: np.ndarray, heatmap: np.ndarray, kernel: int = HEATMAP_KERNEL,
                        min_conf: float = HEATMAP_MIN_CONF) -> np.ndarray:
    """MediaPipe ``RefineLandmarksFromHeatmapCalculator``: replace each landmark by the
    sigmoid-confidence-weighted mean position in a kernel x kernel heatmap window around it
    (clipped at the heatmap's border), if the window's max confidence >= ``min_conf``.
    ``xy_unit`` (N, 2) in [0, 1], ``heatmap`` (Hh, Wh, N) raw logits. Landmarks outside the
    heatmap or not finite keep their position. All windows at once (one gather)."""
    hh, hw, n = heatmap.shape
    out = np.array(xy_unit, dtype=float, copy=True)
    m = min(n, len(out))
    if m == 0:
        return out
    xy = out[:m]
    finite = np.all(np.isfinite(xy), axis=1)
    cc = np.where(finite, xy[:, 0] * hw, -1.0).astype(np.int64)  # truncation as int()
    cr = np.where(finite, xy[:, 1] * hh, -1.0).astype(np.int64)
    inside = finite & (cc >= 0) & (cc < hw) & (cr >= 0) & (cr < hh)
    off = np.arange(kernel) - (kernel - 1) // 2
    rows, cols = cr[:, None] + off, cc[:, None] + off  # (m, k) window indices
    valid = (((rows >= 0) & (rows < hh))[:, :, None] & ((cols >= 0) & (cols < hw))[:, None, :])
    win = heatmap[np.clip(rows, 0, hh - 1)[:, :, None], np.clip(cols, 0, hw - 1)[:, None, :],
                  np.arange(m)[:, None, None]]
    conf = expit(win.astype(np.float64)) * valid  # (m, k, k); cells past the border weigh 0
    s = conf.sum(axis=(1, 2))
    ok = inside & (conf.max(axis=(1, 2)) >= min_conf) & (s > 0)
    if ok.any():
        s_ok = s[ok]
        xy[ok, 0] = np.einsum("mrc,mc->m", conf[ok], cols[ok]) / hw / s_ok
        xy[ok, 1] = np.einsum("mrc,mr->m", conf[ok], rows[ok]) / hh / s_ok
    return out


def decode_landmarks(raw_landmarks: np.ndarray, raw_world: np.ndarray, pose_score: float,
                     roi: Roi, heatmap: Optional[np.ndarray] = None,
                     input_size: int = LANDMARK_INPUT) -> LandmarkResult:
    """Map raw landmark-model outputs (crop pixels) back to the image through ``roi``.

    A ``roi`` with negative width is a horizontally mirrored crop (see
    :func:`mirrored_roi`): pixels map back through it exactly, world x is negated in the
    crop frame; the landmark order stays the model's (left/right as seen in the mirror).
    """
    lm = np.asarray(raw_landmarks, np.float64).reshape(NUM_MODEL_LANDMARKS, 5)
    world = np.asarray(raw_world, np.float64).reshape(NUM_MODEL_LANDMARKS, 3)[:NUM_LANDMARKS].copy()
    xy_unit = lm[:, :2] / input_size
    if heatmap is not None:
        xy_unit = refine_from_heatmap(xy_unit, np.asarray(heatmap)[0] if np.ndim(heatmap) == 4 else heatmap)
    uv = crop_to_image(xy_unit, roi)
    z = lm[:, 2] / input_size * abs(roi.w)
    if roi.w < 0:
        world[:, 0] = -world[:, 0]
    c, s = math.cos(roi.rotation), math.sin(roi.rotation)
    wx = c * world[:, 0] - s * world[:, 1]
    wy = s * world[:, 0] + c * world[:, 1]
    world_rot = np.stack([wx, wy, world[:, 2]], axis=1)
    world_rot -= 0.5 * (world_rot[23] + world_rot[24])   # exact hip-midpoint origin
    return LandmarkResult(uv, z, expit(lm[:, 3]), expit(lm[:, 4]), float(pose_score),
                          world_rot, roi)


# Left/right swap of the 39 model rows: the 33 body landmarks as landmarks.MIRROR; rows
# 33/34 (hip centre, body scale/rotation point) lie on the body's symmetry axis and map to
# themselves; the auxiliary pairs 35/36 and 37/38 (one per side: on the astronaut photo the
# mirrored pass puts its 35/36 where the direct pass has 37/38) swap.
MIRROR_MODEL: tuple[int, ...] = tuple(MIRROR) + (33, 34, 37, 38, 35, 36)


def mirrored_roi(roi: Roi) -> Roi:
    """The same rotated rectangle sampled left-right mirrored (negative width)."""
    return Roi(roi.cx, roi.cy, -roi.w, roi.h, roi.rotation)


def merge_flipped(res: LandmarkResult, mirrored: LandmarkResult) -> LandmarkResult:
    """Test-time flip averaging: ``mirrored`` (the landmark model on the mirrored crop of the
    same ROI, decoded through :func:`mirrored_roi`) is re-ordered by the left/right
    permutation :data:`MIRROR_MODEL` and averaged with ``res`` per landmark, weighted by
    visibility (pixels, z, world); visibility, presence and pose score are the plain means."""
    perm = np.asarray(MIRROR_MODEL)
    wa = np.clip(res.visibility, 1e-6, None)
    wb = np.clip(mirrored.visibility[perm], 1e-6, None)

    def avg(a, b):
        k = len(a)
        w1, w2 = (wa[:k], wb[:k]) if a.ndim == 1 else (wa[:k, None], wb[:k, None])
        return (a * w1 + b * w2) / (w1 + w2)

    uv = avg(res.uv, mirrored.uv[perm])
    z = avg(res.z, mirrored.z[perm])
    vis = 0.5 * (res.visibility + mirrored.visibility[perm])
    pres = 0.5 * (res.presence + mirrored.presence[perm])
    world = avg(res.world, mirrored.world[perm[:NUM_LANDMARKS]])
    world -= 0.5 * (world[23] + world[24])
    return LandmarkResult(uv, z, vis, pres, 0.5 * (res.pose_score + mirrored.pose_score), world, res.roi)


class LandmarkModel:
    """BlazePose landmark model (``pose_landmark_{lite,full,heavy}.onnx``).

    ``flip_average``: run the model a second time on the mirrored crop and average the two
    (:func:`merge_flipped`); costs a second inference.
    """

    OUTPUTS = ("Identity", "Identity_1", "Identity_2", "Identity_3", "Identity_4")  # lm, flag, seg, heat, world

    def __init__(self, model_path, num_threads: int = 1, refine_heatmap: bool = True,
                 flip_average: bool = False):
        self.refine_heatmap = bool(refine_heatmap)
        self.flip_average = bool(flip_average)
        keep = [self.OUTPUTS[i] for i in ((0, 1, 3, 4) if self.refine_heatmap else (0, 1, 4))]
        self.session = make_session(model_path, num_threads, keep_outputs=keep)
        what = f"landmark model {model_path}"
        self.input_name = model_input(self.session, what, (1, LANDMARK_INPUT, LANDMARK_INPUT, 3)).name
        names = [o.name for o in self.session.get_outputs()]
        if names == keep:
            self._outputs = keep
        elif len(names) == 5:                 # foreign export with other names: positional
            self._outputs = [names[i] for i in ((0, 1, 3, 4) if self.refine_heatmap else (0, 1, 4))]
        else:
            raise ModelNotFoundError(f"{what}: expected the 5 BlazePose outputs, got {names}")
        n = NUM_MODEL_LANDMARKS
        expected = {f"landmarks, {n} x 5": n * 5, "pose flag": 1}
        if self.refine_heatmap:
            expected["heatmaps"] = (1, "h", "w", n)
        expected[f"world landmarks, {n} x 3"] = n * 3
        check_outputs(what, probe_outputs(self.session, what, self._outputs), expected)

    def crop(self, rgb: np.ndarray, roi: Roi) -> np.ndarray:
        """256x256 RGB crop of the rotated ROI; outside the image the border is replicated
        (MediaPipe's default border mode; the ROI of a portrait is mostly outside it)."""
        import cv2
        return cv2.warpAffine(rgb, roi_affine(roi, LANDMARK_INPUT, LANDMARK_INPUT),
                              (LANDMARK_INPUT, LANDMARK_INPUT), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE)

    def run_once(self, rgb: np.ndarray, roi: Roi) -> LandmarkResult:
        """One inference on the crop of ``roi`` (mirrored if ``roi.w < 0``)."""
        x = self.crop(rgb, roi).astype(np.float32) * (1.0 / 255.0)
        outs = self.session.run(self._outputs, {self.input_name: x[None]})
        lm, flag, world = outs[0], outs[1], outs[-1]
        heat = outs[2] if self.refine_heatmap else None
        return decode_landmarks(lm, world, float(np.ravel(flag)[0]), roi, heat)

    def run(self, rgb: np.ndarray, roi: Roi) -> LandmarkResult:
        res = self.run_once(rgb, roi)
        if self.flip_average:
            res = merge_flipped(res, self.run_once(rgb, mirrored_roi(roi)))
        return res


# --------------------------------------------------------------------------------------
# pipeline with tracking and ids
# --------------------------------------------------------------------------------------
def check_common_parameters(max_people: int, min_detection_score: float, num_threads: int) -> None:
    """The ranges both model families need (:class:`ParameterError`): max_people 1..16,
    min_detection_score in (0, 1), num_threads >= 1."""
    check_int("max_people", max_people, 1, 16)
    check_number("min_detection_score", min_detection_score, 0.0, 1.0, low_open=True, high_open=True)
    check_int("num_threads", num_threads, 1)


@dataclass
class PipelineConfig:
    landmark_model: str = "full"          # lite | full | heavy | path to an .onnx file
    detector_model: str = ""              # "" = the cached pose_detection.onnx
    models_dir: str = ""                  # "" = default model cache
    max_people: int = 1
    tracking: bool = True
    min_detection_score: float = 0.5
    min_presence: float = 0.5
    detect_interval: int = 10             # frames between detector runs while < max_people tracked
    lost_ttl: int = 15                    # frames a lost id may be re-used by a new detection
    num_threads: int = 1
    refine_heatmap: bool = True
    flip_average: bool = False            # 2nd landmark inference on the mirrored crop, averaged
    roi_refine_passes: int = 0            # extra landmark passes on a new detection, each on the
                                          # ROI re-derived from the previous pass' landmarks
    id_seed: Optional[int] = None

    def validate(self) -> None:
        check_common_parameters(self.max_people, self.min_detection_score, self.num_threads)
        if not 0.0 < float(self.min_presence) < 1.0:
            raise ParameterError(f"min_presence must be in (0, 1), got {self.min_presence}")
        if int(self.detect_interval) < 1 or int(self.lost_ttl) < 0:
            raise ParameterError(f"detect_interval >= 1 and lost_ttl >= 0 required, got "
                                 f"{self.detect_interval}, {self.lost_ttl}")
        if not 0 <= int(self.roi_refine_passes) <= 5:
            raise ParameterError(f"roi_refine_passes must be in 0..5, got {self.roi_refine_passes}")


def roi_from_landmarks(res: LandmarkResult) -> Roi:
    """Next ROI from auxiliary landmarks 33/34 (MediaPipe ``pose_landmarks_to_roi``)."""
    return rect_from_alignment(res.uv[33], res.uv[34], math.pi / 2, ROI_SCALE)


@dataclass
class Track:
    person_id: str
    roi: Roi
    result: Optional[LandmarkResult] = None
    age: int = 0


def _roi_ok(roi: Roi) -> bool:
    """A usable crop: finite, at least 4 px and at most 1e5 px wide."""
    v = np.array([roi.cx, roi.cy, roi.w, roi.h, roi.rotation], float)
    return bool(np.all(np.isfinite(v)) and 4.0 <= roi.w <= 1e5 and 4.0 <= roi.h <= 1e5)


def _resolve(name: str, models_dir: str, table: dict) -> str:
    d = models_dir or None
    if name in table:
        return str(M.verified_model_path(table[name], d))
    if name.endswith(".onnx") or "/" in name:
        return str(M.check_model_file(name))
    raise ParameterError(f"model {name!r}: expected one of {sorted(table)} or a path to an .onnx file")


class BlazePosePipeline:
    """Image in, :class:`KeypointFrame` out. Not thread-safe (one caller at a time)."""

    def __init__(self, config: Optional[PipelineConfig] = None):
        config = PipelineConfig() if config is None else config
        config.validate()
        self.cfg = config
        lm_path = _resolve(config.landmark_model, config.models_dir, M.LANDMARK_MODELS)
        det_path = _resolve(config.detector_model or "pose_detection", config.models_dir,
                            {"pose_detection": M.DETECTOR_MODEL})
        self.detector = PoseDetector(det_path, config.num_threads, config.min_detection_score)
        self.landmarks = LandmarkModel(lm_path, config.num_threads, config.refine_heatmap,
                                       config.flip_average)
        self.ids = IdGenerator(config.id_seed)
        self.tracks: list[Track] = []
        self._lost: list[tuple[str, np.ndarray, int]] = []   # (id, aabb, frame index lost)
        self._frame = 0
        self._since_detect = 10 ** 9
        self.stats = {"detector_runs": 0, "landmark_runs": 0, "nonfinite_landmarks": 0, "last_inference_ms": 0.0}

    def reset(self) -> None:
        self.tracks.clear()
        self._lost.clear()
        self._since_detect = 10 ** 9

    @staticmethod
    def _aabb(res: LandmarkResult) -> np.ndarray:
        uv = res.uv[:NUM_LANDMARKS]
        return np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])

    @staticmethod
    def _face_box(res: LandmarkResult) -> np.ndarray:
        """Square box around face landmarks 0..10, comparable to the detector's face box."""
        f = res.uv[:11]
        c = f.mean(0)
        half = max(np.ptp(f[:, 0]), np.ptp(f[:, 1]), 1.0) * 0.75
        return np.array([c[0] - half, c[1] - half, c[0] + half, c[1] + half])

    def _claim_id(self, box: np.ndarray) -> str:
        best, best_iou = None, 0.3
        for i, (pid, lbox, _) in enumerate(self._lost):
            iou = float(box_iou(lbox, box[None])[0])
            if iou > best_iou:
                best, best_iou = i, iou
        if best is not None:
            return self._lost.pop(best)[0]
        return self.ids.new(taken=[t.person_id for t in self.tracks])

    def _usable(self, res: LandmarkResult) -> bool:
        """A person is present (pose score >= min_presence) and the model's outputs are
        finite; non-finite outputs of a confident model are counted (``nonfinite_landmarks``)
        and the track is dropped like a lost one."""
        if not res.pose_score >= self.cfg.min_presence:  # also NaN
            return False
        if all(np.all(np.isfinite(a)) for a in (res.uv, res.world, res.visibility, res.presence)):
            return True
        self.stats["nonfinite_landmarks"] += 1
        return False

    def _lose(self, t: Track) -> None:
        if t.result is not None:
            self._lost.append((t.person_id, self._aabb(t.result), self._frame))

    def process(self, rgb: np.ndarray, stamp_ns: int = 0, frame_id: str = "",
                intrinsics: Optional[CameraIntrinsics] = None) -> KeypointFrame:
        """One image ``rgb`` (H, W, 3) uint8 -> the frame's persons (stamp ``stamp_ns`` [ns] and
        ``frame_id`` copied): tracked persons from their last ROI, the detector when a track
        was lost or for new persons (up to ``max_people``), stable ids. Pixels in ``rgb``'s
        coordinates (undistorted to K when ``intrinsics`` has distortion); metric x, y, z in the
        camera optical frame only with ``intrinsics`` (else None: root-relative 3D only)."""
        rgb = check_image(rgb)
        if intrinsics is not None:
            intrinsics.validate()
        t0 = time.perf_counter()
        self._frame += 1
        self._lost = [x for x in self._lost if self._frame - x[2] <= self.cfg.lost_ttl]
        if not self.cfg.tracking:
            for t in self.tracks:
                self._lose(t)
            self.tracks = []

        # 1. tracked persons: landmark model on the ROI predicted from the last frame
        kept: list[Track] = []
        for t in self.tracks:
            if not _roi_ok(t.roi):
                self._lose(t)
                continue
            res = self.landmarks.run(rgb, t.roi)
            self.stats["landmark_runs"] += 1
            if self._usable(res):
                t.result, t.age = res, t.age + 1
                kept.append(t)
            else:
                self._lose(t)
        self.tracks = kept

        # 2. detector when nobody / not enough people are tracked
        self._since_detect += 1
        run_detector = len(kept) == 0 or (len(kept) < self.cfg.max_people and
                                          self._since_detect >= self.cfg.detect_interval)
        if run_detector:
            self._since_detect = 0
            dets = self.detector.detect(rgb)
            self.stats["detector_runs"] += 1
            for d in dets:
                if len(self.tracks) >= self.cfg.max_people:
                    break
                roi = d.roi()
                if not _roi_ok(roi):
                    continue
                # already tracked? compare the detector's face box with the tracks' faces
                if any(float(box_iou(d.box, self._face_box(t.result)[None])[0]) > 0.2 for t in self.tracks):
                    continue
                res = self.landmarks.run(rgb, roi)
                self.stats["landmark_runs"] += 1
                for _ in range(int(self.cfg.roi_refine_passes)):
                    if not self._usable(res) or not _roi_ok(roi_from_landmarks(res)):
                        break
                    roi = roi_from_landmarks(res)
                    res = self.landmarks.run(rgb, roi)
                    self.stats["landmark_runs"] += 1
                if not self._usable(res):
                    continue
                box = self._aabb(res)
                if any(float(box_iou(box, self._aabb(t.result)[None])[0]) > 0.5 for t in self.tracks):
                    continue
                self.tracks.append(Track(self._claim_id(box), roi, res))

        # 3. de-duplicate tracks that converged onto the same person (keep the older one)
        uniq: list[Track] = []
        for t in self.tracks:
            if any(float(box_iou(self._aabb(t.result), self._aabb(u.result)[None])[0]) > 0.6 for u in uniq):
                continue
            uniq.append(t)
        self.tracks = uniq

        persons = []
        for t in self.tracks:
            persons.append(self._to_person(t.person_id, t.result, intrinsics))
            t.roi = roi_from_landmarks(t.result)
        self.stats["last_inference_ms"] = (time.perf_counter() - t0) * 1000.0
        return KeypointFrame(int(stamp_ns), frame_id, persons)

    @staticmethod
    def _to_person(pid: str, res: LandmarkResult, intr: Optional[CameraIntrinsics]) -> PersonKeypoints:
        conf = np.clip(res.visibility[:NUM_LANDMARKS] * res.presence[:NUM_LANDMARKS], 0.0, 1.0)
        uv = res.uv[:NUM_LANDMARKS].copy()
        rel = res.world.copy()
        xyz = None
        if intr is not None:
            # raw-image pixels -> the pinhole pixels of K (tracking keeps the raw ones)
            uv = undistort_pixels(uv, intr.K, intr.dist_coeffs)
            # approximate absolute placement: least-squares reprojection of the hip-centred
            # 3D landmarks (landmarks below ROOT_MIN_CONFIDENCE are left out)
            w = np.where(conf >= ROOT_MIN_CONFIDENCE, conf, 0.0)
            try:
                xyz = rel + solve_root_translation(rel, uv, w, intr, min_points=ROOT_MIN_POINTS)
            except MocapError:
                xyz = None  # not determinable this frame: x, y, z stay NaN on the wire
        return PersonKeypoints(pid, uv, conf, rel, xyz)
