"""Round trip of bench.bags: a short synthetic scenario bag read back with
mocap_nodes.bag.io and the keypoint decoder (no bench.sim, no MuJoCo)."""
from __future__ import annotations

import numpy as np
import pytest

from bench.bags import (EPOCH_NS, TOPICS, gt_path_of, load_ground_truth, stamps_ns,
                        write_scenario_bag)
from bench.monocular import CameraRig, MonocularErrorModel, kinematic_record
from mocap_nodes.bag.io import BagSummary, read_bag
from mocap_nodes.core.body_model import build_body
from mocap_nodes.core.errors import ParameterError
from mocap_nodes.ros_io.keypoints import msg_to_keypoint_frame
from mocap_nodes.ros_io.stamps import stamp_to_ns

T = 24


@pytest.fixture(scope="module")
def record():
    body = build_body()
    q = np.tile(body.neutral_q(), (T, 1))
    q[:, 7 + body.hinge_names.index("r_elbow_flexion")] = np.linspace(0.0, 1.2, T)
    return kinematic_record(q, 30.0, body)


def _read(path):
    summary = BagSummary()
    msgs = {}
    for topic, stamp, msg in read_bag(path, summary=summary):
        msgs.setdefault(topic, []).append((stamp, msg))
    return msgs, summary


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip(tmp_path, record, storage):
    model = MonocularErrorModel(dropout_prob=0.05)
    res = write_scenario_bag(record, tmp_path / "demo", "oblique45", model, error_seed=3,
                             storage=storage)
    assert res.num_frames == T and res.gt_path == tmp_path / "demo.gt.npz"
    msgs, summary = _read(res.bag_path)
    assert summary.ok and summary.storage == storage
    assert set(msgs) == set(TOPICS.values()) - {TOPICS["object_pose"]}   # no object in this record
    expected_stamps = EPOCH_NS + np.round(record["t_s"] * 1e9).astype(np.int64)
    for topic in msgs:
        assert [s for s, _ in msgs[topic]] == expected_stamps.tolist(), topic

    gt = load_ground_truth(res.bag_path)
    rig = CameraRig.for_record(record)
    cam = rig["oblique45"]
    np.testing.assert_allclose(gt["camera_K"], cam.K)
    np.testing.assert_allclose(gt["camera_T_cam_world"], cam.T_cam_world)
    for stamp, info in msgs[TOPICS["camera_info"]]:
        assert stamp_to_ns(info.header.stamp) == stamp and info.header.frame_id == "camera_optical"
        np.testing.assert_allclose(np.reshape(info.k, (3, 3)), cam.K)
        assert (info.width, info.height) == (640, 480) and list(info.d) == [0.0] * 5

    # the same observation as applying the model directly (seeded), within float32
    obs = model.apply(record, cam, seed=3)
    for k, (stamp, cloud) in enumerate(msgs[TOPICS["keypoints"]]):
        frame = msg_to_keypoint_frame(cloud)
        assert frame.stamp_ns == stamp and frame.frame_id == "camera_optical"
        (p,) = frame.persons
        assert p.person_id == "human"
        np.testing.assert_allclose(p.uv_px, obs.uv_px[k], rtol=1e-6, atol=1e-4)
        np.testing.assert_allclose(p.confidence, obs.confidence[k], atol=1e-7)
        np.testing.assert_allclose(p.xyz_rel_cam_m, obs.xyz_rel_cam_m[k], atol=1e-6)
        np.testing.assert_allclose(p.xyz_cam_m, gt["obs_xyz_cam_m"][k], atol=1e-5)
    assert [m.data for _, m in msgs[TOPICS["tracked"]]] == ["human"] * T

    # ground truth beside the bag
    np.testing.assert_array_equal(gt["landmarks_world"], record["landmarks_world"])
    np.testing.assert_array_equal(gt["stamps_ns"], expected_stamps)
    np.testing.assert_array_equal(gt["obs_uv_px"], obs.uv_px)
    assert MonocularErrorModel.from_dict(gt["error_model"]) == model
    assert gt["error_seed"] == 3 and gt["camera_name"] == "oblique45"
    assert gt["person_id"] == "human" and gt["fps"] == 30.0


def test_absolute_xyz_matches_world(tmp_path, record):
    """Zero noise: the bag's absolute camera-frame x, y, z map back to the true landmarks."""
    res = write_scenario_bag(record, tmp_path / "exact", model=MonocularErrorModel.zero())
    gt = load_ground_truth(res.gt_path)
    T_world_cam = np.linalg.inv(gt["camera_T_cam_world"])
    X = gt["obs_xyz_cam_m"] @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    np.testing.assert_allclose(X, record["landmarks_world"], atol=1e-9)


def test_overwrite_rules(tmp_path, record):
    path = tmp_path / "b"
    write_scenario_bag(record, path, model=MonocularErrorModel.zero())
    with pytest.raises(ParameterError, match="exists"):
        write_scenario_bag(record, path)
    res = write_scenario_bag(record, path, overwrite=True)  # replaces a bag folder
    assert res.gt_path.is_file()
    other = tmp_path / "not_a_bag"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    with pytest.raises(ParameterError, match="not a rosbag2"):
        write_scenario_bag(record, other, overwrite=True)
    assert (other / "keep.txt").is_file()


def test_bad_inputs(tmp_path, record):
    with pytest.raises(ParameterError, match="person_id"):
        write_scenario_bag(dict(record, person_id="Human_1"), tmp_path / "x")
    with pytest.raises(ParameterError, match="expected one of"):
        write_scenario_bag(record, tmp_path / "y", camera="ceiling")
    with pytest.raises(ParameterError, match="does not exist"):
        load_ground_truth(tmp_path / "missing")
    assert gt_path_of(tmp_path / "z").name == "z.gt.npz"
    assert stamps_ns([0.0, 1.5])[1] - stamps_ns([0.0, 1.5])[0] == 1_500_000_000


def test_object_pose_of_a_record_with_an_object(tmp_path, record):
    """A record with a hand-held object also carries its tracked pose (world frame, every
    frame's stamp, within the tracker noise of the truth)."""
    from bench.bags import WORLD_FRAME
    rec = dict(record)
    rec["object_mass_kg"] = 2.0
    rec["object_pos_world"] = np.tile([0.4, -0.1, 1.0], (T, 1)) + np.linspace(0, 0.1, T)[:, None] * [0, 0, 1]
    res = write_scenario_bag(rec, tmp_path / "obj", error_seed=3)
    msgs, summary = _read(res.bag_path)
    poses = msgs[TOPICS["object_pose"]]
    assert [st for st, _ in poses] == [st for st, _ in msgs[TOPICS["keypoints"]]]
    p = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in poses])
    assert all(m.header.frame_id == WORLD_FRAME for _, m in poses)
    err = np.linalg.norm(p - rec["object_pos_world"], axis=1)
    assert np.all(err < 0.15) and np.all(err > 0.0)      # noisy, like a tracker, not the truth
