"""Real-model tests: BlazePose on the astronaut photo (real photograph), rotation and
letterbox consistency, tracking/ids, model cache integrity, the COCO-17 heatmap family
(with a small ONNX model built here)."""
import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from skimage import data

from mocap_nodes.core.errors import ModelNotFoundError, ParameterError
from mocap_nodes.core.keypoints import models as M
from mocap_nodes.core.keypoints.blazepose import BlazePosePipeline, PipelineConfig
from mocap_nodes.core.keypoints.heatmap import COCO17_TO_BLAZEPOSE, HeatmapPipeline, decode_heatmaps
from mocap_nodes.core.types import CameraIntrinsics
from mocap_nodes.tools import fetch_models

REPO = Path(__file__).resolve().parents[1]
LABELS = json.loads((REPO / "bench" / "labels" / "astronaut.json").read_text())["points"]
FACE = ("nose", "left_eye", "right_eye")


@pytest.fixture(scope="module")
def astronaut():
    return np.ascontiguousarray(data.astronaut())


@pytest.fixture(scope="module")
def pipe():
    return BlazePosePipeline(PipelineConfig(landmark_model="full", id_seed=0))


def _err(uv, name):
    v = LABELS[name]
    return float(np.hypot(*(uv[v["index"]] - np.asarray(v["uv"]))))


def test_astronaut_real_photo(pipe, astronaut):
    pipe.reset()
    frame = pipe.process(astronaut, 7, "cam", CameraIntrinsics(500, 500, 256, 256, 512, 512))
    assert len(frame.persons) == 1 and frame.stamp_ns == 7
    p = frame.persons[0]
    p.validate()
    for name in FACE:
        assert _err(p.uv_px, name) < 12.0, name
    for name in ("left_shoulder", "right_shoulder"):
        assert _err(p.uv_px, name) < 25.0, name
    assert p.confidence[0] > 0.9 and p.confidence[[11, 12]].min() > 0.5
    # metric, hip-centred, plausible body size: shoulder width 0.25..0.6 m
    assert np.allclose(p.xyz_rel_cam_m[[23, 24]].mean(0), 0.0, atol=1e-9)
    assert 0.25 < np.linalg.norm(p.xyz_rel_cam_m[11] - p.xyz_rel_cam_m[12]) < 0.6
    assert p.xyz_rel_cam_m[0, 1] < p.xyz_rel_cam_m[23, 1] - 0.3        # head above hips (y down)
    # absolute 3D reprojects onto the 2D landmarks (root translation LS)
    xyz = p.xyz_cam_m
    uv = np.stack([500 * xyz[:, 0] / xyz[:, 2] + 256, 500 * xyz[:, 1] / xyz[:, 2] + 256], 1)
    good = p.confidence > 0.5
    assert np.median(np.hypot(*(uv - p.uv_px)[good].T)) < 25.0


@pytest.mark.parametrize("k", [1, 2, 3])
def test_rotated_photo_gives_rotated_landmarks(pipe, astronaut, k):
    """Rotate the photo by k*90 deg: the detector's rotated ROI must follow, and the face
    landmarks mapped back must match the upright result."""
    pipe.reset()
    up = pipe.process(astronaut).persons[0].uv_px
    rot = np.ascontiguousarray(np.rot90(astronaut, k))     # counter-clockwise
    pipe.reset()
    res = pipe.process(rot).persons
    assert len(res) == 1
    uv = res[0].uv_px
    n = 511.0
    back = uv.copy()
    for _ in range(k):                                     # undo one CCW rotation: (x, y) -> (n - y, x)
        back = np.stack([n - back[:, 1], back[:, 0]], 1)
    d = np.hypot(*(back - up).T)
    assert d[[0, 2, 5]].max() < 8.0, d[[0, 2, 5]]
    assert d[[11, 12]].max() < 25.0


def test_letterboxed_non_square_input(pipe, astronaut):
    """The astronaut pasted into a 800x600 frame: landmarks shift by the paste offset."""
    pipe.reset()
    ref = pipe.process(astronaut).persons[0].uv_px
    big = np.zeros((600, 800, 3), np.uint8)
    big[50:562, 200:712] = astronaut
    pipe.reset()
    uv = pipe.process(big).persons[0].uv_px
    d = np.hypot(*(uv - ref - (200, 50)).T)
    assert d[[0, 2, 5]].max() < 8.0


def test_tracking_runs_detector_only_when_lost(astronaut):
    pipe = BlazePosePipeline(PipelineConfig(landmark_model="lite", id_seed=1))
    ids = [pipe.process(astronaut).persons[0].person_id for _ in range(4)]
    assert len(set(ids)) == 1 and pipe.stats["detector_runs"] == 1
    assert pipe.process(np.zeros((512, 512, 3), np.uint8)).persons == []
    assert pipe.stats["detector_runs"] == 2                   # presence dropped -> detector
    again = pipe.process(astronaut).persons[0].person_id
    assert again == ids[0]                                    # re-identified within lost_ttl
    nontrack = BlazePosePipeline(PipelineConfig(landmark_model="lite", tracking=False, id_seed=1))
    for _ in range(3):
        nontrack.process(astronaut)
    assert nontrack.stats["detector_runs"] == 3


def test_two_people_get_distinct_stable_ids(astronaut):
    gap = np.zeros((512, 256, 3), np.uint8)
    pair = np.ascontiguousarray(np.concatenate([astronaut, gap, astronaut[:, ::-1]], axis=1))   # 1280 x 512
    pipe = BlazePosePipeline(PipelineConfig(landmark_model="lite", max_people=2, id_seed=2))
    first = pipe.process(pair).persons
    assert len(first) == 2
    ids = {p.person_id: p.uv_px[0, 0] for p in first}
    assert len(ids) == 2
    left_id = min(ids, key=ids.get)
    for _ in range(3):
        now = {p.person_id: p.uv_px[0, 0] for p in pipe.process(pair).persons}
        assert set(now) == set(ids)
        assert min(now, key=now.get) == left_id
    one = pipe.process(np.concatenate([astronaut, gap, np.zeros_like(astronaut)], axis=1)).persons
    assert [p.person_id for p in one] == [left_id]


def test_cached_models_and_manifest():
    d = M.models_dir()
    t0 = time.perf_counter()
    assert fetch_models.main([]) == 0                      # valid cache: fast, re-hashed
    assert time.perf_counter() - t0 < 2.0
    man = M.read_manifest()
    assert man["source"]["version"] == M.NPM_VERSION and man["source"]["license"] == "Apache-2.0"
    for name, entry in man["files"].items():
        assert M.sha256_file(d / name) == entry["sha256"]
        ver = entry["verification_vs_litert"]
        coord = ver.get("max_abs_landmark_px", ver.get("max_abs_coord_px"))
        assert coord < 0.05 and ver.get("max_abs_presence", ver.get("max_abs_score")) < 1e-3


def test_missing_or_corrupt_model_is_a_clear_error(tmp_path):
    src = M.models_dir()
    shutil.copy(src / M.MANIFEST_NAME, tmp_path / M.MANIFEST_NAME)
    shutil.copy(src / "pose_landmark_lite.onnx", tmp_path / "pose_landmark_lite.onnx")
    assert M.verified_model_path("pose_landmark_lite.onnx", tmp_path).is_file()
    with pytest.raises(ModelNotFoundError, match="missing.*make models"):
        M.verified_model_path("pose_landmark_full.onnx", tmp_path)
    with open(tmp_path / "pose_landmark_lite.onnx", "r+b") as f:
        f.seek(1000)
        f.write(b"\xff\x00\xff")
    with pytest.raises(ModelNotFoundError, match="corrupt.*make models"):
        M.verified_model_path("pose_landmark_lite.onnx", tmp_path)
    assert not fetch_models.cache_is_valid(tmp_path)
    with pytest.raises(ModelNotFoundError, match="make models"):
        M.verified_model_path("pose_landmark_lite.onnx", tmp_path / "empty")
    with pytest.raises(ModelNotFoundError, match="make models"):
        BlazePosePipeline(PipelineConfig(models_dir=str(tmp_path), landmark_model="lite"))
    with pytest.raises(ParameterError):
        BlazePosePipeline(PipelineConfig(landmark_model="medium"))
    # valid JSON of the wrong shape: the same clear error, and an invalid cache
    for text in ("[]", '{"source": "x", "files": {}}', '{"files": null}', '{"files": {"a.onnx": "x"}}'):
        (tmp_path / M.MANIFEST_NAME).write_text(text)
        with pytest.raises(ModelNotFoundError, match="not a manifest.*make models"):
            M.verified_model_path("pose_landmark_lite.onnx", tmp_path)
        assert not fetch_models.cache_is_valid(tmp_path)


# ---------------------------------------------------------------------------------------
# COCO-17 heatmap model family, with an ONNX model built by the test
# ---------------------------------------------------------------------------------------
def dot_heatmap_model(path, in_h=64, in_w=48, stride=4, in_type=None, batch=1):
    """Heatmaps = AveragePool(stride) of the red channel, for all 17 joints: the peak sits
    where the input crop is brightest, so the decoded keypoints must land on a bright dot.
    ``in_type``: another input dtype (cast to float inside); ``batch``: int or a dim name."""
    import onnx
    from onnx import TensorProto, helper
    nodes = [
        helper.make_node("Slice", ["x", "s0", "s1", "ax"], ["red"]),
        helper.make_node("AveragePool", ["red"], ["pooled"], kernel_shape=[stride, stride], strides=[stride, stride]),
        helper.make_node("Tile", ["pooled", "reps"], ["heatmaps"]),
    ]
    nodes.insert(0, helper.make_node("Cast", ["input"], ["x"], to=TensorProto.FLOAT) if in_type else
                 helper.make_node("Identity", ["input"], ["x"]))
    inits = [helper.make_tensor("s0", TensorProto.INT64, [1], [0]), helper.make_tensor("s1", TensorProto.INT64, [1], [1]),
             helper.make_tensor("ax", TensorProto.INT64, [1], [1]),
             helper.make_tensor("reps", TensorProto.INT64, [4], [1, 17, 1, 1])]
    g = helper.make_graph(nodes, "dot", [helper.make_tensor_value_info("input", in_type or TensorProto.FLOAT,
                                                                       [batch, 3, in_h, in_w])],
                          [helper.make_tensor_value_info("heatmaps", TensorProto.FLOAT,
                                                         [batch, 17, in_h // stride, in_w // stride])], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    onnx.save(m, str(path))
    return path


def simcc_model(path, in_h=64, in_w=48, k=2, joints=(17, 17)):
    """An RTMPose-style SimCC model (two 1-D classification outputs per joint): x-logits =
    column profile of the red channel upsampled by ``k``, same for y; ``joints`` = the
    keypoint counts of the x and y outputs."""
    import onnx
    from onnx import TensorProto, helper
    nodes = [
        helper.make_node("Slice", ["input", "s0", "s1", "ax"], ["red"]),
        helper.make_node("ReduceMax", ["red"], ["colmax"], axes=[2], keepdims=0),       # 1 x 1 x W
        helper.make_node("ReduceMax", ["red"], ["rowmax"], axes=[3], keepdims=0),       # 1 x 1 x H
        helper.make_node("Resize", ["colmax", "", "scales"], ["cx"], mode="nearest"),
        helper.make_node("Resize", ["rowmax", "", "scales"], ["cy"], mode="nearest"),
        helper.make_node("Tile", ["cx", "reps_x"], ["simcc_x"]),
        helper.make_node("Tile", ["cy", "reps_y"], ["simcc_y"]),
    ]
    inits = [helper.make_tensor("s0", TensorProto.INT64, [1], [0]), helper.make_tensor("s1", TensorProto.INT64, [1], [1]),
             helper.make_tensor("ax", TensorProto.INT64, [1], [1]),
             helper.make_tensor("scales", TensorProto.FLOAT, [3], [1.0, 1.0, float(k)]),
             helper.make_tensor("reps_x", TensorProto.INT64, [3], [1, joints[0], 1]),
             helper.make_tensor("reps_y", TensorProto.INT64, [3], [1, joints[1], 1])]
    g = helper.make_graph(nodes, "simcc", [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, in_h, in_w])],
                          [helper.make_tensor_value_info("simcc_x", TensorProto.FLOAT, [1, joints[0], in_w * k]),
                           helper.make_tensor_value_info("simcc_y", TensorProto.FLOAT, [1, joints[1], in_h * k])], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    onnx.save(m, str(path))
    return path


def const_model(path, in_shape, out_shapes, in_type=None, out_types=None):
    """Input -> its mean, tiled to each of ``out_shapes`` (cast to ``out_types[i]`` if given):
    a model with exactly the declared input/output signature and nothing else."""
    import onnx
    from onnx import TensorProto, helper
    out_types = out_types or [TensorProto.FLOAT] * len(out_shapes)
    nodes = [helper.make_node("Cast", ["input"], ["x"], to=TensorProto.FLOAT),
             helper.make_node("ReduceMean", ["x"], ["m"], axes=list(range(len(in_shape))), keepdims=0)]
    inits, outs = [], []
    for i, (shape, typ) in enumerate(zip(out_shapes, out_types)):
        inits += [helper.make_tensor(f"r{i}", TensorProto.INT64, [len(shape)], [1] * len(shape)),
                  helper.make_tensor(f"t{i}", TensorProto.INT64, [len(shape)], list(shape))]
        nodes += [helper.make_node("Reshape", ["m", f"r{i}"], [f"m{i}"]),
                  helper.make_node("Tile", [f"m{i}", f"t{i}"], [f"f{i}"]),
                  helper.make_node("Cast", [f"f{i}"], [f"out{i}"], to=typ)]
        outs.append(helper.make_tensor_value_info(f"out{i}", typ, list(shape)))
    g = helper.make_graph(nodes, "const", [helper.make_tensor_value_info("input", in_type or TensorProto.FLOAT,
                                                                         list(in_shape))], outs, inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    onnx.save(m, str(path))
    return str(path)


def test_decode_heatmaps_subcell_shift():
    hm = np.zeros((2, 8, 8))
    hm[0, 3, 4], hm[0, 3, 5] = 1.0, 0.5           # right neighbour larger -> +0.25
    hm[1, 6, 2], hm[1, 5, 2] = 0.8, 0.3           # upper neighbour larger -> -0.25
    xy, peak = decode_heatmaps(hm)
    np.testing.assert_allclose(xy, [[4.25, 3.0], [2.0, 5.75]])
    np.testing.assert_allclose(peak, [1.0, 0.8])


@pytest.mark.parametrize("dot", [(44.0, 64.0), (20.0, 100.0), (70.0, 30.0)])
def test_heatmap_family_maps_back_to_image(tmp_path, dot):
    model = dot_heatmap_model(tmp_path / "dot.onnx")
    pipe = HeatmapPipeline(str(model), None, mean=(0, 0, 0), std=(1, 1, 1), padding=1.0, id_seed=3)
    img = np.zeros((128, 96, 3), np.uint8)                 # 96 x 128: the model's 3:4 aspect
    ys, xs = np.mgrid[:128, :96]
    img[..., 0] = (255 * np.exp(-((xs - dot[0]) ** 2 + (ys - dot[1]) ** 2) / (2 * 3.0 ** 2))).astype(np.uint8)
    frame = pipe.process(img, 5, "cam")
    assert len(frame.persons) == 1
    p = frame.persons[0]
    p.validate(body_extent=False)   # the test model puts every keypoint on the one dot
    idx = list(COCO17_TO_BLAZEPOSE)
    # crop = image scaled by 0.5 -> heatmap cells of 8 image px; sub-cell shift = 2 px
    assert np.abs(p.uv_px[idx] - dot).max() <= 4.0
    others = [i for i in range(33) if i not in idx]
    assert np.all(p.confidence[others] == 0) and np.all(np.isnan(p.uv_px[others]))
    assert np.all(np.isnan(p.xyz_rel_cam_m)) and p.xyz_cam_m is None
    assert pipe.process(img).persons[0].person_id == p.person_id


def test_heatmap_family_with_detector_on_photo(tmp_path, astronaut):
    model = dot_heatmap_model(tmp_path / "dot.onnx", 256, 192, 4)
    det = str(M.verified_model_path(M.DETECTOR_MODEL))
    pipe = HeatmapPipeline(str(model), det, max_people=1, id_seed=4)
    frame = pipe.process(astronaut)
    assert len(frame.persons) == 1 and pipe.stats["detector_runs"] == 1
    assert np.all(np.isfinite(frame.persons[0].uv_px[list(COCO17_TO_BLAZEPOSE)]))


def test_heatmap_family_rejects_wrong_contract(tmp_path):
    import onnx
    from onnx import TensorProto, helper
    g = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "bad",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 8, 8])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3, 8, 8])])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    onnx.save(m, str(tmp_path / "bad.onnx"))
    with pytest.raises(ModelNotFoundError, match=r"bad.onnx: output 0 \(heatmaps\): expected a float tensor 1x17xhxw"):
        HeatmapPipeline(str(tmp_path / "bad.onnx"))


def test_simcc_family(tmp_path):
    simcc_model(tmp_path / "simcc.onnx")
    pipe = HeatmapPipeline(str(tmp_path / "simcc.onnx"), None, mean=(0, 0, 0), std=(1, 1, 1), padding=1.0)
    assert pipe.model.kind == "simcc"
    img = np.zeros((128, 96, 3), np.uint8)
    img[80:82, 30:32, 0] = 255                    # a 2x2 dot at image (30.5, 80.5) -> input (15.25, 40.25)
    p = pipe.process(img).persons[0]
    idx = list(COCO17_TO_BLAZEPOSE)
    assert np.abs(p.uv_px[idx] - (30.5, 80.5)).max() <= 1.5
    assert np.all(p.confidence[idx] > 0.9)


def test_heatmap_family_refuses_input_dtype_batch_and_simcc_joints_at_load(tmp_path):
    """The contract's input dtype, batch and both SimCC keypoint counts are checked at load,
    not on every frame."""
    from onnx import TensorProto
    img = np.zeros((128, 96, 3), np.uint8)
    for name, kw in (("fp16", dict(in_type=TensorProto.FLOAT16)), ("uint8", dict(in_type=TensorProto.UINT8)),
                     ("batch2", dict(batch=2))):
        path = dot_heatmap_model(tmp_path / f"{name}.onnx", **kw)
        with pytest.raises(ModelNotFoundError, match=rf"{name}.onnx: expected one float32 input 1x3xHxW"):
            HeatmapPipeline(str(path))
    dyn = HeatmapPipeline(str(dot_heatmap_model(tmp_path / "dyn.onnx", batch="N")), None)   # dynamic batch: fine
    assert len(dyn.process(img).persons) == 1
    with pytest.raises(ModelNotFoundError, match=r"y5.onnx: output 1 \(SimCC y\): expected a float tensor "
                                                 r"1x17xHk, got float32 \(1, 5, 128\)"):
        HeatmapPipeline(str(simcc_model(tmp_path / "y5.onnx", joints=(17, 5))))
    with pytest.raises(ModelNotFoundError, match=r"output 0 \(heatmaps\): expected a float tensor 1x17xhxw, "
                                                 r"got int64 \(1, 17, 16, 12\)"):
        HeatmapPipeline(const_model(tmp_path / "int.onnx", (1, 3, 64, 48), [(1, 17, 16, 12)],
                                    out_types=[TensorProto.INT64]))


def test_heatmap_family_validates_parameters(tmp_path):
    model = str(dot_heatmap_model(tmp_path / "dot.onnx"))
    for kw in (dict(std=(float("nan"), 1, 1)), dict(std=(0, 1, 1)), dict(mean=(float("inf"), 0, 0)),
               dict(mean=(0, 0)), dict(padding=float("inf")), dict(min_detection_score=1.5),
               dict(max_people=0), dict(num_threads=0)):
        with pytest.raises(ParameterError):
            HeatmapPipeline(model, None, **kw)


def test_user_detector_model_outputs_checked_at_load(tmp_path):
    """A user detector_model with the right input but outputs that do not match the 2254
    anchors (or are not float) is refused when loaded, not blamed on every image."""
    from onnx import TensorProto
    from mocap_nodes.core.keypoints.blazepose import PoseDetector
    inp = (1, 224, 224, 3)
    PoseDetector(const_model(tmp_path / "ok.onnx", inp, [(1, 2254, 12), (1, 2254, 1)]))
    for name, outs, kw, msg in (
            ("a100", [(1, 100, 12), (1, 100, 1)], {}, r"output 0 \(boxes, 2254 anchors x 12\): expected a float "
                                                      r"tensor with 27048 values, got float32 \(1, 100, 12\)"),
            ("s100", [(1, 2254, 12), (1, 100, 1)], {}, r"output 1 \(scores, 2254 anchors\)"),
            ("one", [(1, 2254, 12)], {}, r"expected 2 outputs"),
            ("int", [(1, 2254, 12), (1, 2254, 1)], dict(out_types=[TensorProto.FLOAT, TensorProto.INT64]),
             r"output 1 .* got int64"),
            ("fp16in", [(1, 2254, 12), (1, 2254, 1)], dict(in_type=TensorProto.FLOAT16),
             r"expected one float32 input 1x224x224x3")):
        with pytest.raises(ModelNotFoundError, match=rf"detector .*{name}.onnx: {msg}"):
            PoseDetector(const_model(tmp_path / f"{name}.onnx", inp, outs, **kw))
    with pytest.raises(ModelNotFoundError, match="2254 anchors"):                       # the user path
        BlazePosePipeline(PipelineConfig(detector_model=str(tmp_path / "a100.onnx")))


def test_user_landmark_model_outputs_checked_at_load(tmp_path):
    """A user landmark_model with the right input and 5 outputs (taken by position) of the
    wrong sizes is refused when loaded; the used outputs follow refine_heatmap."""
    from mocap_nodes.core.keypoints.blazepose import LandmarkModel
    inp = (1, 256, 256, 3)
    good = [(1, 195), (1, 1), (1, 256, 256, 1), (1, 64, 64, 39), (1, 117)]
    ok = const_model(tmp_path / "ok.onnx", inp, good)
    for refine in (True, False):
        LandmarkModel(ok, refine_heatmap=refine)
    for name, i, shape, msg in (("lm", 0, (1, 10), r"output 0 \(landmarks, 39 x 5\): expected a float tensor "
                                                   r"with 195 values, got float32 \(1, 10\)"),
                                ("flag", 1, (1, 4), r"output 1 \(pose flag\)"),
                                ("heat", 3, (1, 64, 64, 33), r"output 2 \(heatmaps\): expected a float tensor 1xhxwx39"),
                                ("world", 4, (1, 99), r"output 3 \(world landmarks, 39 x 3\)")):
        outs = list(good)
        outs[i] = shape
        with pytest.raises(ModelNotFoundError, match=rf"landmark model .*{name}.onnx: {msg}"):
            LandmarkModel(const_model(tmp_path / f"{name}.onnx", inp, outs))
    LandmarkModel(str(tmp_path / "heat.onnx"), refine_heatmap=False)      # heatmaps unused: fine
    with pytest.raises(ModelNotFoundError, match="195 values"):                          # the user path
        BlazePosePipeline(PipelineConfig(landmark_model=str(tmp_path / "lm.onnx")))


def test_landmark_stage_reproduces_mediapipe():
    """Given MediaPipe's own ROI, our crop + landmark decoding + heatmap refinement reproduce
    the landmarks MediaPipe 0.10.14 computed with the byte-identical full model (recorded in
    bench/labels/astronaut_mediapipe_0.10.14.json). A half-pixel crop offset or a missing
    refinement step moves the median by several pixels."""
    from mocap_nodes.core.keypoints.blazepose import LandmarkModel
    from mocap_nodes.core.keypoints.geometry import Roi
    ref = json.loads((REPO / "bench" / "labels" / "astronaut_mediapipe_0.10.14.json").read_text())
    r = ref["roi_px"]
    lm = LandmarkModel(M.verified_model_path("pose_landmark_full.onnx"))
    res = lm.run(np.ascontiguousarray(data.astronaut()), Roi(r["cx"], r["cy"], r["w"], r["h"], r["rotation"]))
    d = np.hypot(*(res.uv[:33] - np.asarray(ref["landmarks_uv_px"])).T)
    assert np.median(d) < 0.5 and np.percentile(d, 90) < 5.0, d.round(2)
    np.testing.assert_allclose(res.visibility[:33], ref["visibility"], atol=0.02)
    w = np.asarray(ref["world_m"])
    np.testing.assert_allclose(res.world, w - 0.5 * (w[23] + w[24]), atol=0.01)


def test_degenerate_tracked_roi_is_dropped_not_fatal(astronaut):
    from mocap_nodes.core.keypoints.geometry import Roi
    pipe = BlazePosePipeline(PipelineConfig(landmark_model="lite", id_seed=8))
    assert len(pipe.process(astronaut).persons) == 1
    pipe.tracks[0].roi = Roi(float("nan"), 10.0, 0.0, 0.0, 0.0)     # e.g. collapsed landmarks 33/34
    frame = pipe.process(astronaut)                                 # re-detected, same id, no exception
    assert len(frame.persons) == 1 and pipe.stats["detector_runs"] == 2


def test_non_finite_model_outputs_drop_the_track_not_the_node(astronaut):
    # a detector keypoint or a confident landmark output that is NaN: no exception, no NaN
    # person published, the track is dropped and counted; the next good frame is tracked again
    from mocap_nodes.core.keypoints.blazepose import Detection
    from mocap_nodes.core.keypoints.geometry import normalize_angle, rect_from_alignment
    assert np.isnan(normalize_angle(float("nan"))) and np.isnan(normalize_angle(float("inf")))
    assert np.isnan(rect_from_alignment([320.0, 300.0], [np.nan, np.nan]).rotation)
    pipe = BlazePosePipeline(PipelineConfig(landmark_model="lite", id_seed=9))
    real_detect = pipe.detector.detect
    pipe.detector.detect = lambda rgb: [Detection(0.9, np.array([300.0, 200, 340, 240]),
                                                  np.array([[320.0, 300], [np.nan, np.nan], [0, 0], [0, 0]]))]
    assert pipe.process(astronaut).persons == []
    pipe.detector.detect = real_detect
    assert len(pipe.process(astronaut).persons) == 1
    real_run = pipe.landmarks.session.run

    def nan_outputs(names, feeds):
        outs = real_run(names, feeds)
        return [np.full_like(o, np.nan) if i != 1 else o for i, o in enumerate(outs)]  # output 1: the pose flag

    pipe.landmarks.session.run = nan_outputs
    assert pipe.process(astronaut).persons == [] and pipe.tracks == []
    assert pipe.stats["nonfinite_landmarks"] >= 1
    pipe.landmarks.session.run = real_run
    frame = pipe.process(astronaut)
    assert len(frame.persons) == 1 and np.all(np.isfinite(frame.persons[0].uv_px))


def test_flip_average_of_mirrored_image_gives_mirrored_landmarks(astronaut):
    """Flip averaging on the mirrored photo with the mirrored ROI gives the mirror image of
    the result on the photo (left/right swapped): the two passes see the same two crops."""
    from mocap_nodes.core.keypoints.blazepose import MIRROR_MODEL, LandmarkModel
    from mocap_nodes.core.keypoints.geometry import Roi
    lm = LandmarkModel(M.verified_model_path("pose_landmark_lite.onnx"), flip_average=True)
    roi = Roi(200.3, 300.7, 700.0, 700.0, 0.3)
    mirror = np.ascontiguousarray(astronaut[:, ::-1])
    a = lm.run(astronaut, roi)
    b = lm.run(mirror, Roi(511.0 - roi.cx, roi.cy, roi.w, roi.h, -roi.rotation))
    perm = list(MIRROR_MODEL)
    back = b.uv[perm] * (-1, 1) + (511.0, 0)
    assert np.abs(back - a.uv).max() < 0.2
    np.testing.assert_allclose(b.world[perm[:33]] * (-1, 1, 1), a.world, atol=2e-3)
    np.testing.assert_allclose(b.visibility[perm], a.visibility, atol=2e-3)
    # and it is not the single pass: the mirrored pass does change the result
    assert np.abs(lm.run_once(astronaut, roi).uv - a.uv).max() > 1.0


def test_roi_refine_passes_rerun_on_the_landmark_roi(astronaut):
    from mocap_nodes.core.keypoints.blazepose import roi_from_landmarks
    one = BlazePosePipeline(PipelineConfig(landmark_model="lite", id_seed=2))
    two = BlazePosePipeline(PipelineConfig(landmark_model="lite", id_seed=2, roi_refine_passes=1))
    first = one.process(astronaut).persons[0]
    refined = two.process(astronaut).persons[0]
    assert one.stats["landmark_runs"] == 1 and two.stats["landmark_runs"] == 2
    expect = two.landmarks.run(astronaut, roi_from_landmarks(one.tracks[0].result))
    np.testing.assert_allclose(refined.uv_px, expect.uv[:33], atol=1e-6)
    assert np.abs(refined.uv_px - first.uv_px).max() > 0.5
    two.process(astronaut)                                      # tracked frame: no extra passes
    assert two.stats["landmark_runs"] == 3
