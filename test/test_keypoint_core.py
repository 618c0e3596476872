"""Pure core tests of the keypoint pipeline maths: anchors, decoding, NMS, ROI, letterbox,
rotation, landmark projection, flip averaging, root translation, image decoding (synthetic
cases)."""
import math
import subprocess
import sys

import cv2
import numpy as np
import pytest

from mocap_nodes.core.errors import InputShapeError, InputValueError
from mocap_nodes.core.keypoints.blazepose import (MIRROR_MODEL, NUM_MODEL_LANDMARKS, PipelineConfig,
                                                  decode_detections, decode_landmarks, merge_flipped,
                                                  mirrored_roi, refine_from_heatmap, weighted_nms)
from mocap_nodes.core.errors import ParameterError
from mocap_nodes.core.landmarks import BLAZEPOSE_NAMES
from mocap_nodes.core.keypoints.geometry import (POSE_DETECTOR_ANCHORS, Letterbox, Roi, crop_to_image,
                                                 image_to_crop, normalize_angle, rect_from_alignment,
                                                 roi_affine, ssd_anchors)
from mocap_nodes.core.keypoints.image import decode_raw, encode_rgb_to_yuv422
from mocap_nodes.core.keypoints.tflite_onnx import ConversionError, densify
from mocap_nodes.core.types import CameraIntrinsics


def test_core_does_not_import_rclpy():
    code = ("import sys, mocap_nodes.core.keypoints.blazepose, mocap_nodes.core.keypoints.heatmap, "
            "mocap_nodes.core.keypoints.tflite_onnx, mocap_nodes.core.keypoints.image, mocap_nodes.core.ids; "
            "bad=[m for m in sys.modules if m.split('.')[0] in ('rclpy','sensor_msgs','std_msgs')]; "
            "sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_anchors_layout():
    a = ssd_anchors(**POSE_DETECTOR_ANCHORS)
    assert a.shape == (2254, 4)               # 28*28*2 + 14*14*2 + 7*7*6
    np.testing.assert_allclose(a[0], [0.5 / 28, 0.5 / 28, 1, 1], atol=1e-7)
    np.testing.assert_allclose(a[1], a[0])     # two anchors per cell on the stride-8 layer
    np.testing.assert_allclose(a[2], [1.5 / 28, 0.5 / 28, 1, 1], atol=1e-7)
    np.testing.assert_allclose(a[1568], [0.5 / 14, 0.5 / 14, 1, 1], atol=1e-7)
    last = a[1568 + 392:]
    assert len(last) == 294 and np.all(last[:6] == last[0])   # 3 merged stride-32 layers x 2
    np.testing.assert_allclose(a[-1], [6.5 / 7, 6.5 / 7, 1, 1], atol=1e-6)


def _raw_for(anchors, i, box_px, kps_px):
    """Raw SSD regression for anchor i reproducing a box centre/size and keypoints [px]."""
    ax, ay = anchors[i, 0] * 224, anchors[i, 1] * 224
    cx, cy, w, h = box_px
    row = [cx - ax, cy - ay, w, h]
    for kx, ky in kps_px:
        row += [kx - ax, ky - ay]
    return np.array(row, np.float32)


def test_decode_detections_and_weighted_nms():
    anchors = ssd_anchors(**POSE_DETECTOR_ANCHORS)
    raw = np.zeros((2254, 12), np.float32)
    scores = np.full(2254, -10.0, np.float32)
    kps = [(100, 150), (100, 40), (100, 90), (100, 20)]
    raw[500] = _raw_for(anchors, 500, (100, 60, 40, 40), kps)
    raw[501] = _raw_for(anchors, 501, (104, 60, 40, 40), [(x + 4, y) for x, y in kps])
    raw[2000] = _raw_for(anchors, 2000, (30, 30, 20, 20), [(30, 30)] * 4)
    scores[[500, 501, 2000]] = [2.0, 0.0, 1.0]     # sigmoid: 0.881, 0.5, 0.731
    s, boxes, k = decode_detections(raw, scores, anchors, min_score=0.5)
    assert len(s) == 3
    dets = weighted_nms(s, boxes, k, 0.3)
    assert len(dets) == 2
    score, box, kp = dets[0]
    assert score == pytest.approx(1 / (1 + math.exp(-2)), rel=1e-5)
    w0, w1 = 1 / (1 + math.exp(-2)), 0.5
    exp_cx = (100 * w0 + 104 * w1) / (w0 + w1) / 224
    assert (box[0] + box[2]) / 2 == pytest.approx(exp_cx, abs=1e-5)
    assert kp[0, 1] == pytest.approx(150 / 224, abs=1e-5)
    assert dets[1][2][0, 0] == pytest.approx(30 / 224, abs=1e-5)
    with pytest.raises(InputShapeError):
        decode_detections(raw[:100], scores, anchors)


@pytest.mark.parametrize("deg", [0, 30, 90, -45, 180, 137])
def test_rect_from_alignment_rotations(deg):
    # body "up" vector rotated by deg clockwise on screen (y down): the ROI rotation is deg
    c = np.array([200.0, 300.0])
    a = math.radians(deg)
    up = np.array([math.sin(a), -math.cos(a)]) * 80.0
    roi = rect_from_alignment(c, c + up, math.pi / 2, 1.25)
    assert roi.w == pytest.approx(2 * 80 * 1.25) and roi.h == roi.w
    assert normalize_angle(roi.rotation - a) == pytest.approx(0.0, abs=1e-9)
    # the crop's top-centre lies along the body up direction
    top = crop_to_image(np.array([[0.5, 0.0]]), roi)[0]
    np.testing.assert_allclose(top, c + up / 80.0 * roi.h / 2, atol=1e-9)


@pytest.mark.parametrize("deg", [0.0, 25.0, 90.0, -120.0])
def test_roi_affine_matches_projection_exactly(deg):
    """A bright dot in the image appears in the warped crop where image_to_crop says."""
    img = np.zeros((240, 320, 3), np.uint8)
    dot = np.array([190.0, 100.0])
    cv2.circle(img, (190, 100), 3, (255, 255, 255), -1)
    roi = Roi(160, 120, 150, 150, math.radians(deg))
    crop = cv2.warpAffine(img, roi_affine(roi, 256, 256), (256, 256), flags=cv2.INTER_LINEAR)
    g = crop[..., 0].astype(float)
    ys, xs = np.mgrid[:256, :256]
    found = np.array([(xs * g).sum() / g.sum(), (ys * g).sum() / g.sum()])
    expected = image_to_crop(dot[None], roi)[0] * 256
    np.testing.assert_allclose(found, expected, atol=0.15)
    np.testing.assert_allclose(crop_to_image(image_to_crop(dot[None], roi), roi)[0], dot, atol=1e-9)


def test_letterbox_roundtrip_and_warp():
    lb = Letterbox.fit(640, 480, 224, 224)
    assert lb.scale == pytest.approx(224 / 640) and lb.pad_x == 0 and lb.pad_y == pytest.approx(28.0)
    p = np.array([[0.0, 0.0], [640.0, 480.0], [123.4, 321.0]])
    np.testing.assert_allclose(lb.to_image(lb.to_model(p)), p)
    np.testing.assert_allclose(lb.to_model(p[:2]), [[0, 28], [224, 196]])
    ys, xs = np.mgrid[:480, :640]
    blob = 255 * np.exp(-((xs - 420.3) ** 2 + (ys - 219.7) ** 2) / (2 * 12.0 ** 2))   # smooth: centroid survives resampling
    img = np.repeat(blob[..., None], 3, axis=2).astype(np.float32)
    out = cv2.warpAffine(img, lb.affine(), (224, 224))
    g = out[..., 0].astype(float)
    ys, xs = np.mgrid[:224, :224]
    c = np.array([(xs * g).sum() / g.sum(), (ys * g).sum() / g.sum()])
    np.testing.assert_allclose(lb.to_image(c), [420.3, 219.7], atol=0.1)
    with pytest.raises(InputShapeError):
        Letterbox.fit(0, 10, 224, 224)


@pytest.mark.parametrize("deg", [0.0, 40.0, -90.0])
def test_decode_landmarks_projection_and_world_rotation(deg):
    roi = Roi(300.0, 200.0, 256.0 * 2, 256.0 * 2, math.radians(deg))
    raw = np.zeros((NUM_MODEL_LANDMARKS, 5))
    raw[:, :2] = 128.0                       # crop centre
    raw[1, :2] = (256.0, 128.0)              # right edge centre of the crop
    raw[:, 3:] = 0.0                         # logits -> 0.5
    world = np.zeros((NUM_MODEL_LANDMARKS, 3))
    world[0] = (1.0, 0.0, 0.5)
    world[23], world[24] = (0.1, 0.0, 0.0), (-0.1, 0.0, 0.0)
    res = decode_landmarks(raw.ravel(), world.ravel(), 0.9, roi)
    np.testing.assert_allclose(res.uv[0], [300, 200], atol=1e-9)
    a = math.radians(deg)
    np.testing.assert_allclose(res.uv[1], [300 + 256 * math.cos(a), 200 + 256 * math.sin(a)], atol=1e-9)
    np.testing.assert_allclose(res.world[0], [math.cos(a), math.sin(a), 0.5], atol=1e-9)
    np.testing.assert_allclose(0.5 * (res.world[23] + res.world[24]), 0, atol=1e-12)
    np.testing.assert_allclose(res.visibility, 0.5)
    assert res.world.shape == (33, 3)


def test_flip_permutation_is_an_involution_swapping_sides():
    perm = np.asarray(MIRROR_MODEL)
    assert sorted(perm) == list(range(NUM_MODEL_LANDMARKS))
    np.testing.assert_array_equal(perm[perm], np.arange(NUM_MODEL_LANDMARKS))
    for i, n in enumerate(BLAZEPOSE_NAMES):
        m = BLAZEPOSE_NAMES[perm[i]]
        assert m == n.replace("left", "#").replace("right", "left").replace("#", "right"), (n, m)
    assert [i for i in range(NUM_MODEL_LANDMARKS) if perm[i] == i] == [0, 33, 34]


@pytest.mark.parametrize("deg", [0.0, 25.0, -120.0])
def test_mirrored_roi_samples_the_mirrored_crop(deg):
    """The mirrored ROI maps unit crop (u, v) where the ROI maps (1 - u, v), and its warp is
    the left-right flip of the ROI's crop (a dot lands at the mirrored crop pixel)."""
    roi = Roi(210.0, 170.0, 160.0, 160.0, math.radians(deg))
    u = np.random.default_rng(3).uniform(0, 1, (20, 2))
    np.testing.assert_allclose(crop_to_image(u, mirrored_roi(roi)), crop_to_image(u * (-1, 1) + (1, 0), roi), atol=1e-9)
    img = np.zeros((400, 400), np.float32)
    dot = crop_to_image(np.array([[0.25, 0.375]]), roi)[0]
    img[int(round(dot[1])), int(round(dot[0]))] = 1.0
    dot = np.round(dot)
    for r, expect in ((roi, 0.25), (mirrored_roi(roi), 0.75)):
        crop = cv2.warpAffine(img, roi_affine(r, 64, 64), (64, 64), flags=cv2.INTER_LINEAR)
        yx = np.unravel_index(np.argmax(crop), crop.shape)
        assert abs(yx[1] / 64 - image_to_crop(dot[None], r)[0, 0]) <= 1.5 / 64
        assert abs(image_to_crop(dot[None], r)[0, 0] - expect) < 0.02


def _raw(rng):
    raw = np.zeros((NUM_MODEL_LANDMARKS, 5))
    raw[:, :2] = rng.uniform(20, 236, (NUM_MODEL_LANDMARKS, 2))
    raw[:, 2] = rng.normal(0, 10, NUM_MODEL_LANDMARKS)
    raw[:, 3:] = rng.normal(1, 2, (NUM_MODEL_LANDMARKS, 2))
    return raw, rng.normal(0, 0.3, (NUM_MODEL_LANDMARKS, 3))


@pytest.mark.parametrize("deg", [0.0, 30.0, 170.0])
def test_flip_average_of_a_mirror_consistent_model_changes_nothing(deg):
    """A model whose output on the mirrored crop is exactly the mirror image of its direct
    output (x -> 256 - x, world x -> -x, left/right rows swapped) gives back the direct
    result after flip averaging: pixels, z, world, visibility."""
    rng = np.random.default_rng(5)
    roi = Roi(300.0, 260.0, 420.0, 420.0, math.radians(deg))
    raw, world = _raw(rng)
    perm = list(MIRROR_MODEL)
    raw_m, world_m = raw[perm].copy(), world[perm].copy()
    raw_m[:, 0] = 256.0 - raw_m[:, 0]
    world_m[:, 0] = -world_m[:, 0]
    a = decode_landmarks(raw.ravel(), world.ravel(), 0.8, roi)
    b = decode_landmarks(raw_m.ravel(), world_m.ravel(), 0.6, mirrored_roi(roi))
    m = merge_flipped(a, b)
    np.testing.assert_allclose(m.uv, a.uv, atol=1e-9)
    np.testing.assert_allclose(m.z, a.z, atol=1e-9)
    np.testing.assert_allclose(m.world, a.world, atol=1e-9)
    np.testing.assert_allclose(m.visibility, a.visibility, atol=1e-12)
    assert m.pose_score == pytest.approx(0.7) and m.roi == roi
    # a mirrored pass that disagrees by d px: the result is the visibility-weighted mean
    raw_m[:, 0] -= 8.0                        # 8 crop px = 8 * 420 / 256 image px along the crop x axis
    b = decode_landmarks(raw_m.ravel(), world_m.ravel(), 0.6, mirrored_roi(roi))
    m = merge_flipped(a, b)
    d = np.hypot(*(m.uv - a.uv).T)
    wa, wb = a.visibility, b.visibility[perm]
    np.testing.assert_allclose(d, 8.0 * 420 / 256 * wb / (wa + wb), rtol=1e-9)


def test_roi_refine_passes_validated():
    PipelineConfig(roi_refine_passes=5).validate()
    with pytest.raises(ParameterError):
        PipelineConfig(roi_refine_passes=6).validate()


def test_refine_from_heatmap_moves_to_peak():
    hm = np.full((64, 64, 39), -10.0)
    hm[20, 30, 0] = 5.0
    hm[20, 31, 0] = 5.0
    xy = np.full((39, 2), 0.5)
    xy[0] = (30 / 64, 20 / 64)
    out = refine_from_heatmap(xy, hm)
    assert out[0, 0] == pytest.approx(30.5 / 64, abs=2e-3) and out[0, 1] == pytest.approx(20 / 64, abs=2e-3)
    np.testing.assert_allclose(out[1:], xy[1:])   # low-confidence windows unchanged


def test_refine_from_heatmap_at_the_border_and_bad_points():
    """Windows are clipped at the heatmap border (cells past it weigh nothing); landmarks
    outside the heatmap or not finite keep their position; fewer heatmap channels than
    landmarks refine only the first ones."""
    hm = np.full((64, 64, 3), -10.0)
    hm[0, 0, 0] = 5.0          # corner peak: window rows/cols 0..3 only
    hm[0, 1, 0] = 5.0
    hm[10, 10, 1] = 5.0
    xy = np.array([[0.5 / 64, 0.5 / 64], [np.nan, 0.2], [1.2, 0.5], [10 / 64, 10 / 64]])
    out = refine_from_heatmap(xy, hm)
    w = 1.0 / (1.0 + np.exp(-5.0))      # the two peak cells' confidence
    e = 1.0 / (1.0 + np.exp(10.0))      # every other cell of the 4 x 4 clipped window
    s = 2 * w + 14 * e
    col = (w * 1 + e * (sum(c for r in range(4) for c in range(4)) - 1)) / s
    row = (e * (sum(r for r in range(4) for c in range(4)))) / s
    assert out[0, 0] == pytest.approx(col / 64, rel=1e-9) and out[0, 1] == pytest.approx(row / 64, rel=1e-9)
    assert np.isnan(out[1, 0]) and out[1, 1] == 0.2      # not finite: unchanged, no error
    np.testing.assert_array_equal(out[2], xy[2])         # outside the heatmap
    np.testing.assert_array_equal(out[3], xy[3])         # no heatmap channel for it


def test_person_gets_absolute_xyz_from_root_placement():
    """The pipeline's camera-frame x, y, z = hip-centred 3D + the least-squares root
    (core.camera.solve_root_translation); without enough confident points they stay None."""
    from mocap_nodes.core.keypoints.blazepose import BlazePosePipeline, LandmarkResult
    rng = np.random.default_rng(0)
    rel = rng.normal(scale=0.4, size=(39, 3))
    t = np.array([0.3, -0.2, 3.5])
    intr = CameraIntrinsics(600, 610, 320, 240, 640, 480)
    p = rel + t
    uv = np.stack([600 * p[:, 0] / p[:, 2] + 320, 610 * p[:, 1] / p[:, 2] + 240], 1)
    res = LandmarkResult(uv=uv, z=np.zeros(39), visibility=np.ones(39), presence=np.ones(39),
                         pose_score=1.0, world=rel[:33], roi=None)
    person = BlazePosePipeline._to_person("abcde", res, intr)
    np.testing.assert_allclose(person.xyz_cam_m, rel[:33] + t, atol=1e-6)
    res.visibility[3:] = 0.0  # only 3 confident landmarks
    assert BlazePosePipeline._to_person("abcde", res, intr).xyz_cam_m is None
    assert BlazePosePipeline._to_person("abcde", res, None).xyz_cam_m is None


def test_distorted_camera_pixels_are_published_undistorted_to_K():
    """With lens distortion in the intrinsics (CameraInfo D), the pixels the landmark model
    finds in the raw image are published as the pinhole pixels of K (what every later stage
    projects with), and the root placement sees them so: the exact translation comes back."""
    import cv2
    from mocap_nodes.core.keypoints.blazepose import BlazePosePipeline, LandmarkResult
    rng = np.random.default_rng(1)
    rel = rng.normal(scale=0.4, size=(39, 3))
    t = np.array([0.6, -0.3, 3.0])
    D = (-0.28, 0.09, 0.001, -0.0005, -0.012)          # a wide-angle lens (plumb_bob)
    intr = CameraIntrinsics(600, 610, 320, 240, 640, 480, D)
    raw, _ = cv2.projectPoints((rel + t).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), intr.K, np.array(D))
    raw = raw.reshape(-1, 2)
    p = rel + t
    ideal = np.stack([600 * p[:, 0] / p[:, 2] + 320, 610 * p[:, 1] / p[:, 2] + 240], 1)
    assert np.abs(raw - ideal).max() > 20.0             # the distortion matters at these points
    res = LandmarkResult(uv=raw, z=np.zeros(39), visibility=np.ones(39), presence=np.ones(39),
                         pose_score=1.0, world=rel[:33], roi=None)
    person = BlazePosePipeline._to_person("abcde", res, intr)
    np.testing.assert_allclose(person.uv_px, ideal[:33], atol=1e-3)
    np.testing.assert_allclose(person.xyz_cam_m, rel[:33] + t, atol=1e-5)
    np.testing.assert_array_equal(res.uv, raw)          # tracking keeps the raw pixels
    # without intrinsics the pixels stay the raw ones
    np.testing.assert_array_equal(BlazePosePipeline._to_person("abcde", res, None).uv_px, raw[:33])


def test_undistort_and_distort_pixels_invert_each_other():
    from mocap_nodes.core.distortion import distort_pixels, pinhole_dist_coeffs, undistort_pixels
    from mocap_nodes.core.errors import InputShapeError, InputValueError
    K = CameraIntrinsics(500, 500, 320, 240, 640, 480).K
    D = (-0.3, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.01)       # rational_polynomial
    uv = np.array([[5.0, 5.0], [320.0, 240.0], [630.0, 470.0], [np.nan, 1.0]])
    back = undistort_pixels(distort_pixels(uv, K, D), K, D)
    np.testing.assert_allclose(back[:3], uv[:3], atol=1e-3)
    assert np.isnan(back[3, 0])
    np.testing.assert_allclose(distort_pixels(uv, K, D)[1], [320.0, 240.0], atol=1e-9)  # the centre stays
    np.testing.assert_array_equal(undistort_pixels(uv[:3], K, ()), uv[:3])
    assert pinhole_dist_coeffs("equidistant", [0.0] * 4) is None
    with pytest.raises(InputValueError, match="distortion_model"):
        pinhole_dist_coeffs("equidistant", [0.1, 0.0, 0.0, 0.0])
    with pytest.raises(InputShapeError):
        CameraIntrinsics(500, 500, 320, 240, 640, 480, (0.1, 0.2, 0.3)).validate()
    with pytest.raises(InputShapeError):
        undistort_pixels(np.zeros(4), K, D)


def test_densify_csr():
    dense = np.array([[[[0, 1.5, 0, 2.0]]], [[[0, 0, 0, 0]]], [[[3.0, 0, 0, 4.0]]]], np.float16)

    class Vec:
        def __init__(self, v):
            self.v = np.asarray(v)

        def ValuesAsNumpy(self):
            return self.v

    import mocap_nodes.core.keypoints.tflite_onnx as T

    class DM:
        def __init__(self, fmt, seg=None, idx=None):
            self.fmt, self.seg, self.idx = fmt, seg, idx

        def Format(self):
            return self.fmt

    class SP:
        def TraversalOrderLength(self):
            return 4

        def TraversalOrderAsNumpy(self):
            return np.arange(4)

        def BlockMapLength(self):
            return 0

        def DimMetadataLength(self):
            return 4

        def DimMetadata(self, i):
            return DM(1 if i == 3 else 0, [0, 2, 2, 4], [1, 3, 0, 3])

    orig = T._sparse_index_vector
    T._sparse_index_vector = lambda dm, which: np.asarray(dm.seg if which == "Segments" else dm.idx)
    try:
        out = densify(np.array([1.5, 2.0, 3.0, 4.0], np.float16), dense.shape, SP())
        np.testing.assert_array_equal(out, dense)
        with pytest.raises(ConversionError):
            densify(np.array([1.5, 2.0, 3.0], np.float16), dense.shape, SP())
    finally:
        T._sparse_index_vector = orig


def _rgb(h=6, w=8, seed=0):
    return np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)


def test_decode_raw_encodings_and_step_padding():
    rgb = _rgb()
    np.testing.assert_array_equal(decode_raw("rgb8", 8, 6, 24, rgb.tobytes()), rgb)
    np.testing.assert_array_equal(decode_raw("bgr8", 8, 6, 24, rgb[..., ::-1].tobytes()), rgb)
    padded = np.concatenate([rgb.reshape(6, 24), np.zeros((6, 8), np.uint8)], 1)
    np.testing.assert_array_equal(decode_raw("rgb8", 8, 6, 32, padded.tobytes()), rgb)
    mono = rgb[..., 0]
    out = decode_raw("mono8", 8, 6, 8, mono.tobytes())
    np.testing.assert_array_equal(out[..., 1], mono)
    smooth = np.full((6, 8, 3), (200, 120, 40), np.uint8)
    for fmt in ("yuv422", "yuv422_yuy2"):
        yuv = encode_rgb_to_yuv422(smooth, fmt)
        out = decode_raw(fmt, 8, 6, 16, yuv.tobytes())
        assert np.abs(out.astype(int) - smooth).max() <= 3


@pytest.mark.parametrize("enc,w,h,step,n,exc", [
    ("32FC1", 8, 6, 32, 192, InputValueError),
    ("rgb8", 8, 6, 24, 143, InputShapeError),      # data too short
    ("rgb8", 8, 6, 20, 120, InputShapeError),      # step < width*3
    ("rgb8", 0, 6, 0, 0, InputShapeError),
    ("yuv422", 7, 6, 14, 84, InputShapeError),     # odd width
])
def test_decode_raw_rejects(enc, w, h, step, n, exc):
    with pytest.raises(exc):
        decode_raw(enc, w, h, step, b"\0" * n)


def test_compressed_images_are_sized_before_decoding():
    # the PNG / JPEG header gives the size; one declaring more than MAX_IMAGE_PIXELS (a
    # "decompression bomb": 94 kB of PNG for 81 MP) is refused without decoding it
    from mocap_nodes.core.keypoints.image import MAX_IMAGE_PIXELS, compressed_image_size, decode_compressed
    img = np.zeros((37, 53, 3), np.uint8)
    for ext in (".png", ".jpg"):
        data = cv2.imencode(ext, img)[1].tobytes()
        assert compressed_image_size(data) == (53, 37) and decode_compressed(ext, data).shape == (37, 53, 3)
        assert compressed_image_size(data[:10]) is None            # truncated: left to the decoder
    bomb = cv2.imencode(".png", np.zeros((9000, 9000), np.uint8))[1].tobytes()
    assert len(bomb) < 200_000 and 9000 * 9000 > MAX_IMAGE_PIXELS
    with pytest.raises(InputShapeError, match="pixels"):
        decode_compressed("png", bomb)
    with pytest.raises(InputValueError, match="cannot decode"):
        decode_compressed("jpeg", b"\xff\xd8\xff\xe0 not a jpeg")


def test_a_jpeg_with_corrupt_data_is_bad_input():
    """2000 bytes of a JPEG's entropy data zeroed (a damaged MJPEG frame of a USB camera):
    OpenCV decodes it with only libjpeg's warning on stderr (a partly wrong image); the strict
    decoder refuses it. strict_jpeg=False decodes it anyway; good JPEGs decode as OpenCV does."""
    from skimage import data as skdata
    from mocap_nodes.core.keypoints.image import decode_compressed
    rgb = np.ascontiguousarray(skdata.astronaut())
    good = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
    ref = cv2.cvtColor(cv2.imdecode(np.frombuffer(good, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    out = decode_compressed("jpeg", good)
    assert out.shape == ref.shape and out.dtype == np.uint8
    assert np.abs(out.astype(int) - ref).max() <= 2          # same image (IDCT rounding may differ)
    bad = bytearray(good)
    bad[len(bad) // 2:len(bad) // 2 + 2000] = bytes(2000)
    with pytest.raises(InputValueError, match="corrupt JPEG data"):
        decode_compressed("jpeg", bytes(bad))
    lenient = decode_compressed("jpeg", bytes(bad), strict_jpeg=False)
    assert lenient.shape == ref.shape and (np.abs(lenient.astype(int) - ref).max(axis=2) > 40).mean() > 0.1
