"""Offline processing (mocap-process): keypoint and image bags, damaged bags, records, report."""
from __future__ import annotations

import io
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from mocap_nodes.core.contacts import WINDOW
from mocap_nodes.core.errors import InputShapeError, ParameterError

REPO = Path(__file__).resolve().parents[1]
DEMO_BAG = REPO / "bench" / "data" / "bags" / "demo_stand_sway"
N_SHORT = 40


@pytest.fixture(scope="module")
def demo():
    """(messages of the first N_SHORT frames of the demo bag, ground truth)."""
    from bench.bags import load_ground_truth
    from mocap_nodes.bag.io import read_bag
    from mocap_nodes.tools.demo import ensure_demo_bag
    ensure_demo_bag(DEMO_BAG)
    gt = load_ground_truth(DEMO_BAG)
    last = int(gt["stamps_ns"][N_SHORT - 1])
    msgs = [(t, st, m) for t, st, m in read_bag(DEMO_BAG) if st <= last and t != "/humans/bodies/tracked"]
    return msgs, gt


def _write(path, msgs, storage="mcap"):
    from mocap_nodes.bag.io import BagWriter
    with BagWriter(path, storage=storage) as w:
        for item in msgs:
            if item[0] == "raw":
                w.write_raw(*item[1:])
            else:
                w.write(item[0], item[2], item[1])
    return path


def _config(gt, **kw):
    from mocap_nodes.core.pipeline import PipelineConfig
    from mocap_nodes.offline.processor import ProcessConfig
    return ProcessConfig(pipeline=PipelineConfig(height_m=float(gt["height_m"]), mass_kg=float(gt["mass_kg"]),
                                                 ground_mode="transform",
                                                 T_world_cam=np.linalg.inv(gt["camera_T_cam_world"])), **kw)


def test_keypoint_bag_to_mcap_records_and_report(demo, tmp_path):
    from mocap_nodes.bag.io import read_bag
    from mocap_nodes.offline.processor import OfflineProcessor
    from mocap_nodes.offline.readback import accuracy_against_ground_truth, load_person_outputs
    msgs, gt = demo
    bag = _write(tmp_path / "in", msgs)
    frames = []
    s = OfflineProcessor(_config(gt)).process(bag, tmp_path / "out", tmp_path / "r.html", progress=False,
                                              on_frame=lambda i, f: frames.append(f))
    assert s.mode == "keypoints" and s.frames_in == s.frames_processed == N_SHORT and not s.skipped
    assert s.persons == ["simsm"] and s.contact_estimator.startswith("learned") and len(frames) == N_SHORT
    ns = "/humans/bodies/simsm/"
    for suffix in ("joint_states", "joint_states_kinematic", "com", "cop", "base_of_support", "foot_contacts"):
        assert s.written[ns + suffix] >= N_SHORT - 5, suffix
    # forces from the first valid contact estimate on (the learned estimator's window fills
    # first; until then Stage III passes the fit through: PipelineConfig.contact_warmup_s)
    for suffix in ("left_foot_wrench", "right_foot_wrench", "root_residual", "contacts"):
        assert N_SHORT - WINDOW - 5 <= s.written[ns + suffix] <= N_SHORT - WINDOW + 1, suffix
    assert s.written[ns + "urdf"] == 1 and s.written["/mocap/frames"] == N_SHORT
    assert s.written["/mocap/keypoints"] == s.written["/camera/camera_info"] == N_SHORT
    # the records decode from the definitions embedded in the bag (no build, fresh typestore)
    recs = [m for _, _, m in read_bag(tmp_path / "out", ["/mocap/frames"], rosbags_fallback=True)]
    assert len(recs) == N_SHORT and [r.frame_index for r in recs] == list(range(N_SHORT))
    last = recs[-1].persons[0]
    st = frames[-1].persons[0]
    np.testing.assert_allclose(last.q_phys, st.physics.q)
    np.testing.assert_allclose(last.tau_joint, st.physics.tau_joint_Nm)
    np.testing.assert_allclose(last.foot_force_world, st.physics.foot_force_world_N.ravel())
    assert len(last.joint_names) == 35 and last.person_id == "simsm" and last.header.frame_id == "mocap_world"
    # standing person: the physics carries about the body weight
    fz = np.array([r.persons[0].foot_force_world[[2, 5]].sum() for r in recs[10:]])
    assert 0.5 < np.nanmedian(fz) / (55 * 9.81) < 1.5
    # accuracy scored from the standard topics matches the frames
    acc = accuracy_against_ground_truth(load_person_outputs(tmp_path / "out", "simsm"), gt)
    assert acc["matched_frames"] >= N_SHORT - 5 and acc["pa_mpjpe_mm"] < 150
    html = (tmp_path / "r.html").read_text()
    assert html.count("<svg") == 5 and "Vertical GRF per foot" in html and "CoM vs base of support" in html
    import xml.etree.ElementTree as ET
    for svg in re.findall(r"<svg.*?</svg>", html, re.S):
        ET.fromstring(svg)  # well-formed


def test_damaged_sqlite_bag_is_processed_as_far_as_possible(demo, tmp_path):
    from mocap_nodes.tools.process import main
    msgs, gt = demo
    kp = [(t, st, m) for t, st, m in msgs if t == "/mocap/keypoints"]
    info = [(t, st, m) for t, st, m in msgs if t == "/camera/camera_info"]
    bad = list(kp[:3])                              # 3 frames before any camera_info
    bad += [x for pair in zip(info[3:], kp[3:]) for x in pair]
    bad.insert(12, ("raw", "/mocap/keypoints", "sensor_msgs/msg/PointCloud2", b"\x00\x01\x00\x00garbage",
                    int(kp[5][1]) + 1))            # an undecodable record
    back = kp[4]                                    # a frame whose header stamp goes back
    bad.insert(20, (back[0], int(kp[9][1]) + 2, back[2]))
    import copy
    neg = copy.deepcopy(info[-1][2])                # a negative focal length, last: no frame after it
    neg.k[0] = -500.0
    bad.append((info[-1][0], int(kp[-1][1]) + 3, neg))
    bag = _write(tmp_path / "damaged", bad, storage="sqlite3")
    js = tmp_path / "summary.json"
    rc = main([str(bag), "-o", str(tmp_path / "out"), "--height", "1.6", "--mass", "55",
               "--camera-from-gt", str(DEMO_BAG) + ".gt.npz", "--summary-json", str(js), "--no-progress",
               "--no-records"])
    assert rc == 0
    s = json.loads(js.read_text())
    # the 3 frames before the first camera_info wait for it (they are not lost)
    assert s["skipped"] == {"stamp not increasing": 1, "bad camera_info": 1}
    assert "fx, fy > 0" in s["skip_examples"]["bad camera_info"]   # what was wrong, not only how often
    assert s["bag"]["skipped_corrupt"] == {"/mocap/keypoints": 1}
    assert s["bag"]["storage"] == "sqlite3"
    assert s["frames_processed"] == N_SHORT and "/mocap/frames" not in s["written"]
    assert Path(str(tmp_path / "out") + ".report.html").is_file()


def test_frames_before_the_first_camera_info_wait_for_it():
    from mocap_nodes.offline.processor import camera_info_first
    seq = [("kp", 1, "a"), ("kp", 2, "b"), ("ci", 3, "i"), ("kp", 4, "c"), ("ci", 5, "j")]
    assert [m for _, _, m in camera_info_first(iter(seq), "ci")] == ["i", "a", "b", "c", "j"]
    # no camera_info soon enough: everything as read (the frames are then skipped, counted)
    late = [("kp", k, k) for k in range(5)] + [("ci", 9, "i"), ("kp", 10, 10)]
    assert [m for _, _, m in camera_info_first(iter(late), "ci", max_held=3)] == [0, 1, 2, 3, 4, "i", 10]
    assert [m for _, _, m in camera_info_first(iter(late[:2]), "ci")] == [0, 1]   # none at all: as read
    assert [m for _, _, m in camera_info_first(iter(seq), None)] == ["a", "b", "i", "c", "j"]


def test_image_bag_runs_the_keypoint_stage(tmp_path, capsys):
    import cv2
    from sensor_msgs.msg import Image
    from skimage import data

    from mocap_nodes.core.types import CameraIntrinsics
    from mocap_nodes.offline.processor import OfflineProcessor, ProcessConfig
    from mocap_nodes.ros_io.camera_info import camera_info_from_intrinsics
    from mocap_nodes.ros_io.stamps import ns_to_stamp
    img = cv2.resize(np.ascontiguousarray(data.astronaut()), (480, 480))
    canvas = np.full((480, 640, 3), 100, np.uint8)
    canvas[:, 80:560] = img
    intr = CameraIntrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)
    msgs = []
    for k in range(4):
        st = 1_000_000_000 + k * 33_333_333
        m = Image(height=480, width=640, encoding="rgb8", step=640 * 3, data=canvas.tobytes())
        m.header.stamp = ns_to_stamp(st)
        m.header.frame_id = "cam"
        msgs += [("/cam/camera_info", st, camera_info_from_intrinsics(intr, st, "cam")), ("/cam/image", st, m)]
    bag = _write(tmp_path / "imgs", msgs)
    s = OfflineProcessor(ProcessConfig(keypoint_model="lite")).process(bag, tmp_path / "out", None, progress=False)
    assert s.mode == "images" and s.topics["image"] == "/cam/image" and s.frames_processed == 4
    assert s.written["/mocap/keypoints"] == 4 and len(s.persons) == 1  # the astronaut is found
    assert s.report == ""
    # camera_info of another resolution: metric poses would be wrong, so the frames are skipped
    big = CameraIntrinsics(1000.0, 1000.0, 640.0, 480.0, 1280, 960)
    bad = _write(tmp_path / "imgs_big_info",
                 [(t, st, camera_info_from_intrinsics(big, st, "cam") if t.endswith("camera_info") else m)
                  for t, st, m in msgs])
    s = OfflineProcessor(ProcessConfig(keypoint_model="lite")).process(bad, tmp_path / "out2", None, progress=False)
    assert s.frames_processed == 0 and s.skipped == {"camera_info size differs from the image": 4}
    assert s.skip_examples["camera_info size differs from the image"].startswith("camera_info 1280 x 960 px, image ")
    # the CLI: nothing processed is exit 1 with the reasons on stderr
    from mocap_nodes.tools.process import main
    assert main([str(bad), "-o", str(tmp_path / "out3"), "--no-progress", "--report", ""]) == 1
    err = capsys.readouterr().err
    assert "no frame was processed (camera_info size differs from the image: 4)" in err, err


def test_bad_inputs(demo, tmp_path):
    from mocap_nodes.offline.processor import OfflineProcessor, ProcessConfig
    from mocap_nodes.tools.process import main
    msgs, gt = demo
    no_info = _write(tmp_path / "noinfo", [x for x in msgs if x[0] != "/camera/camera_info"])
    with pytest.raises(ParameterError, match="no sensor_msgs/CameraInfo"):
        OfflineProcessor().process(no_info, tmp_path / "o1", progress=False)
    assert main([str(no_info), "-o", str(tmp_path / "o2"), "--no-progress"]) == 2
    assert main([str(tmp_path / "missing"), "-o", str(tmp_path / "o3")]) == 2
    good = _write(tmp_path / "good", msgs[:6])
    (tmp_path / "exists").mkdir()
    assert main([str(good), "-o", str(tmp_path / "exists"), "--no-progress"]) == 2
    assert main([str(good), "-o", str(tmp_path / "o4"), "--camera-from-gt", str(tmp_path / "nope.npz")]) == 2
    with pytest.raises(ParameterError, match="contact_estimator"):
        OfflineProcessor(ProcessConfig(contact_estimator="magic"))
    with pytest.raises(ParameterError, match="not in the bag"):
        OfflineProcessor(ProcessConfig(keypoints_topic="/nope")).process(good, tmp_path / "o5", progress=False)
    with pytest.raises(SystemExit):
        main([str(good), "-o", str(tmp_path / "o6"), "--T-world-cam", "1", "2"])
    s = OfflineProcessor(_config(gt, max_frames=2)).process(good, tmp_path / "o7", progress=False)
    assert s.frames_in == s.frames_processed == 2 and s.written["/mocap/frames"] == 2
    for mf in (-5, 1.5, "3", True):
        with pytest.raises(ParameterError, match="max_frames"):
            OfflineProcessor(_config(gt, max_frames=mf))


def test_bad_arguments_fail_up_front(demo, tmp_path, capsys):
    """Subject, camera, --max-frames and unwritable --report / --summary-json: exit 2 with
    one line naming the problem, before the bag is processed (no output written)."""
    from mocap_nodes.tools.process import main
    msgs, _ = demo
    good = _write(tmp_path / "good", msgs[:6])
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    cases = [(["--height", "-1"], "height_m"), (["--mass", "nan"], "mass_kg"),
             (["--height", "9"], "height_m must be within"), (["--camera-height", "nan"], "camera_height_m"),
             (["--camera-pitch", "3"], "camera_pitch_rad"),
             (["--report", str(blocker / "r.html")], "--report"), (["--report", str(tmp_path)], "is a directory"),
             (["--summary-json", str(blocker / "s.json")], "--summary-json"),
             (["--summary-json", str(tmp_path)], "is a directory"),
             # never over the input recording, into the output bag, or over the report
             (["--report", str(good / "metadata.yaml")], "input bag"),
             (["--summary-json", str(next(good.glob("*.mcap")))], "input bag"),
             (["--summary-json", str(tmp_path / "outX" / "s.json")], "output bag"),
             (["--summary-json", str(tmp_path / "r.html"), "--report", str(tmp_path / "r.html")], "the report"),
             (["--camera-tf", "odom", "--ground-mode", "auto"], "alternatives"),
             (["--camera-tf", "odom", "--T-world-cam"] + ["1"] * 16, "alternatives")]
    meta = (good / "metadata.yaml").read_text()
    for i, (extra, msg) in enumerate(cases):
        out = tmp_path / ("outX" if "outX" in " ".join(extra) else f"out{i}")
        assert main([str(good), "-o", str(out), "--no-progress"] + extra) == 2, extra
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, (extra, err)
        assert not out.exists(), extra
    # an output that cannot be written: named as -o (the default report path was named before)
    for out in (blocker / "x.mcap", blocker / "folder"):
        assert main([str(good), "-o", str(out), "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"mocap-process: error: -o {out}: cannot write there"), err
    # a calibration file that is not YAML: one line
    garbage = tmp_path / "garbage.yaml"
    garbage.write_text("[[[\n")
    assert main([str(good), "-o", str(tmp_path / "gy"), "--camera-info", str(garbage), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "cannot read it" in err and len(err.strip().splitlines()) == 1, err
    # the output bag itself inside the input bag folder (the report elsewhere)
    assert main([str(good), "-o", str(good / "inner.mcap"), "--report", str(tmp_path / "r.html"),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "would write into the input bag" in err and len(err.strip().splitlines()) == 1, err
    assert not (good / "inner.mcap").exists() and not (tmp_path / "r.html").exists()
    assert (good / "metadata.yaml").read_text() == meta                     # the input untouched
    for i, T in enumerate((np.zeros((4, 4)), np.zeros(16))):                # singular, not 4x4
        gt = tmp_path / f"gt{i}.npz"
        np.savez(gt, camera_T_cam_world=T)
        assert main([str(good), "-o", str(tmp_path / f"gto{i}"), "--camera-from-gt", str(gt)]) == 2
        err = capsys.readouterr().err
        assert "not a usable transform" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:
        main([str(good), "-o", str(tmp_path / "neg"), "--max-frames", "-5"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--max-frames: expected an integer >= 0" in err
    assert err.count("\n") == 1 and "usage:" not in err                   # one line, no usage block
    assert not (tmp_path / "neg").exists()
    # writable paths in new folders work (the folders are created)
    rc = main([str(good), "-o", str(tmp_path / "ok"), "--no-progress", "--contacts", "pipeline",
               "--report", str(tmp_path / "new" / "r.html"), "--summary-json", str(tmp_path / "new2" / "s.json")])
    assert rc in (0, 1)
    assert (tmp_path / "new" / "r.html").is_file() and (tmp_path / "new2" / "s.json").is_file()


def test_report_and_progress_units(tmp_path):
    from mocap_nodes.offline.progress import ProgressBar
    from mocap_nodes.offline.report import ReportSeries, write_html_report
    T = 5
    with pytest.raises(InputShapeError, match="grf_z_N"):
        ReportSeries("abcde", np.arange(T), np.zeros((T, 3)), np.zeros((T, 4), bool), np.zeros((T, 0)), [],
                     np.zeros((T, 3)), np.zeros((T, 2)), np.zeros((T, 2)))
    s = ReportSeries("abcde", np.arange(T) / 30, np.full((T, 2), 300.0), np.ones((T, 4), bool),
                     np.zeros((T, 1)), ["l_knee_flexion"], np.zeros((T, 3)), -np.ones((T, 2)), np.ones((T, 2)),
                     600.0)
    p = write_html_report(tmp_path / "r.html", [s], "t <&>", summary={"x": float("nan")})
    text = p.read_text()
    assert "t &lt;&amp;&gt;" in text and "n/a" in text and text.count("<svg") == 5
    assert "No person" in write_html_report(tmp_path / "e.html", [], "empty").read_text()
    buf = io.StringIO()
    bar = ProgressBar(10, "x", stream=buf, min_interval_s=0.0)
    bar.update(5)
    bar.close()
    assert "5/10" in buf.getvalue() and "#" * 15 in buf.getvalue()
    quiet = io.StringIO()
    ProgressBar(10, stream=quiet, enabled=False).update(3)
    assert quiet.getvalue() == ""


def test_accuracy_joint_torque_rmse_on_hand_made_outputs():
    """accuracy_against_ground_truth scores the published torques against gt['tau'] in the
    joints' own order (pinocchio velocity indices), frames without torques left out."""
    from mocap_nodes.core.body_model import build_body
    from mocap_nodes.offline.readback import PersonOutputs, accuracy_against_ground_truth
    body = build_body(1.70, 70.0, "abcde")
    model, _ = body.pinocchio
    names = [model.names[j] for j in range(2, model.njoints)][::-1]  # not the model's order
    T = 6
    stamps = np.arange(T, dtype=np.int64) * 33_000_000 + 1_000_000_000
    rng = np.random.default_rng(3)
    tau_gt = np.zeros((T, model.nv))
    tau_gt[:, 6:] = rng.normal(0.0, 20.0, (T, model.nv - 6))
    idx_v = [model.idx_vs[model.getJointId(n)] for n in names]
    tau = tau_gt[:, idx_v] + 2.0                       # every joint off by 2 N m
    tau[4] = np.nan                                    # a frame without torques
    def nans(*shape):
        return np.full(shape, np.nan)
    po = PersonOutputs("abcde", stamps, names, nans(T, len(names)), tau, nans(T, 4, 3), np.zeros((T, 4), bool),
                       nans(T, 3), nans(T, 2), nans(T, 2), nans(T, 6))
    gt = {"stamps_ns": stamps, "mass_kg": 70.0, "height_m": 1.70, "person_id": "abcde",
          "q": np.tile(body.neutral_q(), (T, 1)), "tau": tau_gt, "consistent": False}
    acc = accuracy_against_ground_truth(po, gt)
    assert acc["matched_frames"] == T
    assert math.isclose(acc["joint_torque_rmse_Nm"], 2.0, rel_tol=1e-9)
    del gt["tau"]
    assert accuracy_against_ground_truth(po, gt)["joint_torque_rmse_Nm"] is None


def _tf_message(stamp_ns: int, parent: str, child: str, T: np.ndarray):
    """A tf2_msgs/TFMessage as a rosbags object (tf2_msgs has no rclpy wheel here)."""
    from rosbags.typesys.stores.ros2_jazzy import (builtin_interfaces__msg__Time as Time,
                                                   geometry_msgs__msg__Quaternion as Quaternion,
                                                   geometry_msgs__msg__Transform as Transform,
                                                   geometry_msgs__msg__TransformStamped as TransformStamped,
                                                   geometry_msgs__msg__Vector3 as Vector3,
                                                   std_msgs__msg__Header as Header,
                                                   tf2_msgs__msg__TFMessage as TFMessage)
    from transforms3d.quaternions import mat2quat
    w, x, y, z = mat2quat(T[:3, :3])
    tr = Transform(translation=Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
                   rotation=Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)))
    head = Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=parent)
    return TFMessage(transforms=[TransformStamped(header=head, child_frame_id=child, transform=tr)])


def test_recorded_tf_gives_a_moving_camera_its_pose_per_frame(tmp_path):
    """camera_tf_world_frame (CLI --camera-tf): a robot whose base drives 0.8 m sideways
    halfway through (odom -> base on /tf at 30 Hz, base -> camera on /tf_static): with the
    recorded TF the standing person's world root stays put; without it, it moves with the
    camera. A frame outside the recorded TF is skipped."""
    import dataclasses
    from bench.monocular import CameraRig, MonocularErrorModel, kinematic_record
    from mocap_nodes.core.body_model import build_body
    from mocap_nodes.core.pipeline import PipelineConfig
    from mocap_nodes.offline.processor import OfflineProcessor, ProcessConfig
    from mocap_nodes.ros_io.camera_info import camera_info_from_intrinsics
    from mocap_nodes.ros_io.keypoints import keypoint_frame_to_msg
    from mocap_nodes.tools.process import main
    n = 40
    body = build_body(1.70, 70.0, "qwert")
    rec = kinematic_record(np.tile(body.neutral_q(), (n, 1)), 30.0, body, person_id="qwert")
    front = CameraRig.for_record(rec)["frontal"]
    T_base_cam = front.T_world_cam.copy()                 # the camera on the base, base at the origin
    stamps = 10**18 + np.arange(n) * 33_333_333
    base_y = np.where(np.arange(n) < 20, 0.0, 0.8)
    msgs = []
    for k in range(n):
        T_odom_base = np.eye(4)
        T_odom_base[1, 3] = base_y[k]
        cam = dataclasses.replace(front, T_cam_world=np.linalg.inv(T_odom_base @ T_base_cam))
        fr = MonocularErrorModel.zero().apply(rec, cam, seed=0).keypoint_frames(stamps, person_id="qwert")[k]
        st = int(stamps[k])
        msgs += [("/camera/camera_info", st, camera_info_from_intrinsics(front.intrinsics, st, fr.frame_id)),
                 ("/tf", st, _tf_message(st, "odom", "base_link", T_odom_base)),
                 ("/mocap/keypoints", st, keypoint_frame_to_msg(fr))]
    msgs.insert(0, ("/tf_static", int(stamps[0]), _tf_message(int(stamps[0]), "base_link", fr.frame_id, T_base_cam)))
    msgs = [m for m in msgs if not (m[0] == "/tf" and m[1] == int(stamps[-1]))]   # the last frame: no TF
    bag = _write(tmp_path / "moving", msgs)

    def roots(**kw):
        cfg = ProcessConfig(pipeline=PipelineConfig(ground_mode="transform", T_world_cam=front.T_world_cam),
                            contact_estimator="pipeline", **kw)
        out = []
        s = OfflineProcessor(cfg).process(bag, tmp_path / f"out{len(kw)}", None, progress=False,
                                          on_frame=lambda i, o: out.append(o.persons[0].fit.q[:3]))
        return np.array(out), s
    with_tf, s = roots(camera_tf_world_frame="odom")
    assert s.frames_processed == n - 1 and s.skipped == {"no camera transform in the recorded TF": 1}
    assert np.linalg.norm(with_tf[10:] - rec["q"][0, :3], axis=1).max() < 0.03
    fixed, _ = roots()
    assert np.linalg.norm(fixed[30:] - rec["q"][0, :3], axis=1).min() > 0.6        # moved with the camera
    # the CLI; a world frame the TF does not have, and a bag without TF, are clear errors
    assert main([str(bag), "-o", str(tmp_path / "cli"), "--camera-tf", "odom", "--contacts", "pipeline",
                 "--no-progress", "--report", ""]) == 0
    assert main([str(bag), "-o", str(tmp_path / "cli2"), "--camera-tf", "map", "--no-progress"]) == 2
    no_tf = _write(tmp_path / "no_tf", [m for m in msgs if not m[0].startswith("/tf")])
    with pytest.raises(ParameterError, match="no /tf"):
        OfflineProcessor(ProcessConfig(pipeline=PipelineConfig(ground_mode="transform", T_world_cam=front.T_world_cam),
                                       camera_tf_world_frame="odom")).process(no_tf, tmp_path / "o", None,
                                                                              progress=False)


def test_bone_calibration_writes_the_rebuilt_urdf(demo, tmp_path):
    """--calibrate-bone-lengths (fit.calibrate_bone_lengths): the person's body is rebuilt after
    bone_calibration_frames and its URDF written again; the frames go on."""
    from mocap_nodes.bag.io import read_bag
    from mocap_nodes.core.kinematic_fit import FitParams
    from mocap_nodes.offline.processor import OfflineProcessor
    msgs, gt = demo
    bag = _write(tmp_path / "in", msgs)
    cfg = _config(gt)
    cfg.pipeline.fit = FitParams(calibrate_bone_lengths=True, bone_calibration_frames=10)
    s = OfflineProcessor(cfg).process(bag, tmp_path / "out", None, progress=False)
    assert s.frames_processed == N_SHORT and s.written["/humans/bodies/simsm/urdf"] == 2
    urdfs = [m.data for _, _, m in read_bag(tmp_path / "out", ["/humans/bodies/simsm/urdf"])]
    assert len(urdfs) == 2 and urdfs[0] != urdfs[1] and "<robot" in urdfs[1]


def test_negative_stamps_are_skipped_and_ctrl_c_keeps_the_output(demo, tmp_path, monkeypatch):
    # a frame stamped before 1970 is skipped (counted), the run goes on; Ctrl-C during the run
    # ends it with the frames processed so far written, the summary marked interrupted
    from mocap_nodes.offline.processor import OfflineProcessor
    from mocap_nodes.tools import process as cli
    import copy
    msgs, gt = demo
    msgs = copy.deepcopy(msgs[:16])                     # the fixture's messages stay as they are
    bad = [m for t, _, m in msgs if t == "/mocap/keypoints"][1]
    bad.header.stamp.sec = -1
    bag = _write(tmp_path / "neg", msgs)
    s = OfflineProcessor(_config(gt)).process(bag, tmp_path / "out", None, progress=False)
    assert s.skipped.get("negative stamp") == 1 and s.frames_processed >= 5
    calls = {"n": 0}
    real = OfflineProcessor._write_person

    def interrupt_third(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(OfflineProcessor, "_write_person", interrupt_third)
    assert cli.main([str(bag), "-o", str(tmp_path / "cut"), "--no-progress", "--report", "",
                     "--summary-json", str(tmp_path / "cut.json")]) == 130
    import json
    summary = json.loads((tmp_path / "cut.json").read_text())
    assert summary["interrupted"] and 2 <= summary["frames_processed"] <= 3
    from mocap_nodes.bag.io import BagReader
    assert sum(1 for t, _, _ in BagReader(tmp_path / "cut") if t == "/mocap/keypoints") == summary["frames_processed"]


@pytest.mark.parametrize("name", ["out", "out.mcap"])
def test_a_write_error_mid_run_keeps_the_frames_flushed_before(tmp_path, name):
    # the output's file may not grow beyond 400 kB (a full disk): the run ends with exit 2
    # and one line, and the output bag holds the frames written before (periodic flush)
    import resource
    import subprocess
    import sys
    from mocap_nodes.bag import BagReader

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (400 * 1024, 400 * 1024))

    out = tmp_path / name
    r = subprocess.run([sys.executable, "-m", "mocap_nodes.tools.process", str(DEMO_BAG), "-o", str(out),
                        "--camera-from-gt", str(DEMO_BAG) + ".gt.npz", "--no-progress", "--report", ""],
                       preexec_fn=limit, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "File too large" in r.stderr and "readable up to its last flush" in r.stderr
    if name.endswith(".mcap"):   # the one file is in place (not left in out.mcap.partial/)
        assert out.is_file() and not (tmp_path / "out.mcap.partial").exists(), list(tmp_path.iterdir())
    reader = BagReader(out)
    got = [m for m in reader if m.topic == "/mocap/keypoints"]
    assert len(got) >= 5 and reader.summary.read.get("/camera/camera_info", 0) >= len(got)


def test_the_summary_says_which_camera_pose_and_counts_physics_fallbacks(tmp_path, capsys):
    # no camera pose given: the summary says the default was assumed, and Stage III's
    # fallbacks are counted per reason (a wrong camera pose makes them frequent);
    # height / pitch with a full camera pose would be ignored: refused
    from mocap_nodes.tools.process import main
    js = tmp_path / "s.json"
    assert main([str(DEMO_BAG), "-o", str(tmp_path / "a"), "--summary-json", str(js), "--no-progress",
                 "--no-records", "--report", "", "--max-frames", "40"]) == 0
    s = json.loads(js.read_text())
    assert s["camera_pose"].startswith("ASSUMED height 1.3 m") and "camera pose: ASSUMED" in capsys.readouterr().out
    assert sum(s["physics_fallbacks"].values()) >= 1 and all(":" in k for k in s["physics_fallbacks"])
    assert main([str(DEMO_BAG), "-o", str(tmp_path / "b"), "--summary-json", str(js), "--no-progress",
                 "--no-records", "--report", "", "--max-frames", "5", "--camera-height", "1.2"]) == 0
    assert json.loads(js.read_text())["camera_pose"].startswith("height 1.2 m")
    # the automatic floor: whether its estimate ever replaced the initial guess
    assert main([str(DEMO_BAG), "-o", str(tmp_path / "e"), "--summary-json", str(js), "--no-progress",
                 "--no-records", "--report", "", "--max-frames", "5", "--ground-mode", "auto"]) == 0
    assert json.loads(js.read_text())["camera_pose"].endswith("never adopted (not confident enough): the initial "
                                                               "guess throughout")
    assert main([str(DEMO_BAG), "-o", str(tmp_path / "c"), "--camera-height", "1.2",
                 "--camera-from-gt", str(DEMO_BAG) + ".gt.npz"]) == 2
    assert "would be ignored" in capsys.readouterr().err
    assert main([str(DEMO_BAG), "-o", str(tmp_path / "d.db3")]) == 2       # the output is MCAP
    assert "the output is MCAP" in capsys.readouterr().err and not (tmp_path / "d.db3").exists()


def test_several_camera_info_topics_need_a_choice(demo, tmp_path, capsys):
    """Two CameraInfo topics (a second camera with other intrinsics): which one is meant is
    not guessed (it used to take the alphabetically first, silently); --camera-info-topic
    chooses."""
    import copy
    from mocap_nodes.tools.process import main
    msgs, _ = demo
    infos = [(t, st, m) for t, st, m in msgs if m.__class__.__name__ == "CameraInfo"]
    assert infos
    other = []
    for t, st, m in infos:
        wrong = copy.deepcopy(m)
        wrong.k = [2.0 * wrong.k[0], 0.0, wrong.k[2], 0.0, 2.0 * wrong.k[4], wrong.k[5], 0.0, 0.0, 1.0]
        other.append(("/a_cam/camera_info", st, wrong))
    bag = _write(tmp_path / "two", msgs + other)
    assert main([str(bag), "-o", str(tmp_path / "o1"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "2 camera_info topics" in err and "/a_cam/camera_info" in err and "--camera-info-topic" in err, err
    assert not (tmp_path / "o1").exists()
    real = infos[0][0]
    assert main([str(bag), "-o", str(tmp_path / "o2"), "--no-progress", "--camera-info-topic", real]) == 0
    out = capsys.readouterr().out
    assert f"'camera_info': '{real}'" in out


def test_output_mcap_file_name_writes_one_mcap_file(tmp_path, capsys):
    # mocap-process INPUT_BAG -o OUTPUT.mcap (issue 7): one MCAP file, readable as it is
    from mocap_nodes.bag import BagReader
    from mocap_nodes.tools.process import main
    out = tmp_path / "sub" / "OUT.mcap"
    js = tmp_path / "s.json"
    assert main([str(DEMO_BAG), "-o", str(out), "--no-progress", "--max-frames", "8", "--summary-json", str(js),
                 "--camera-from-gt", str(DEMO_BAG) + ".gt.npz"]) == 0
    assert out.is_file() and not (tmp_path / "sub" / "OUT.mcap.partial").exists()
    assert (tmp_path / "sub" / "OUT.mcap.report.html").is_file()
    s = json.loads(js.read_text())
    got = {}
    for topic, _, _ in BagReader(out, rosbags_fallback=True):   # /mocap/frames: the package's own records
        got[topic] = got.get(topic, 0) + 1
    assert got == s["written"] and got["/mocap/keypoints"] == 8, got
    capsys.readouterr()
    assert main([str(DEMO_BAG), "-o", str(out), "--no-progress", "--max-frames", "2"]) == 2   # exists
    assert "exists" in capsys.readouterr().err
    assert main([str(DEMO_BAG), "-o", str(tmp_path / "U.MCAP"), "--no-progress"]) == 2   # readers want .mcap
    assert "lower-case suffix .mcap" in capsys.readouterr().err and not (tmp_path / "U.MCAP").exists()
    (tmp_path / "K.mcap.partial").mkdir()                     # left by a killed run
    assert main([str(DEMO_BAG), "-o", str(tmp_path / "K.mcap"), "--no-progress"]) == 2
    assert "left by a run that was killed" in capsys.readouterr().err


def test_a_bag_without_camera_info_takes_a_calibration_yaml(demo, tmp_path, capsys):
    # no camera_info in the bag: the error names the remedy; --camera-info with a
    # camera_calibration YAML gives the intrinsics for every frame (and the output has them)
    from mocap_nodes.bag import BagReader
    from mocap_nodes.core.errors import ParameterError
    from mocap_nodes.ros_io.camera_info import camera_info_from_yaml
    from mocap_nodes.tools.process import main
    msgs, _ = demo
    info = next(m for t, _, m in msgs if t == "/camera/camera_info")
    bag = _write(tmp_path / "kp_only", [x for x in msgs if x[0] == "/mocap/keypoints"])
    assert main([str(bag), "-o", str(tmp_path / "a"), "--no-progress"]) == 2
    assert "--camera-info" in capsys.readouterr().err
    calib = tmp_path / "calib.yaml"
    k = [float(x) for x in info.k]
    calib.write_text(f"image_width: {info.width}\nimage_height: {info.height}\ncamera_name: cam\n"
                     f"camera_matrix: {{rows: 3, cols: 3, data: {k}}}\ndistortion_model: plumb_bob\n"
                     "distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n")
    js = tmp_path / "s.json"
    assert main([str(bag), "-o", str(tmp_path / "b"), "--camera-info", str(calib), "--summary-json", str(js),
                 "--no-progress", "--report", ""]) == 0
    s = json.loads(js.read_text())
    assert s["frames_processed"] == N_SHORT and not s["skipped"]
    out = [m for m in BagReader(tmp_path / "b") if m.topic == "/camera/camera_info"]
    assert len(out) == N_SHORT and list(out[0].msg.k) == pytest.approx(k)
    # a calibration of another resolution than the bag's own camera_info: refused
    calib.write_text(calib.read_text().replace(f"image_width: {info.width}", f"image_width: {2 * info.width}"))
    assert main([str(DEMO_BAG), "-o", str(tmp_path / "c"), "--camera-info", str(calib), "--no-progress"]) == 2
    assert "another resolution" in capsys.readouterr().err
    for text, field in (("image_width: 640\n", "image_height"), ("image_width: 640\nimage_height: 480\n", "camera_matrix"),
                        ("image_width: 640\nimage_height: 480\ncamera_matrix: {data: [0, 0, 320, 0, 0, 240, 0, 0, 1]}\n",
                         "fx"), ("[1, 2]", "mapping"),
                        (f"image_width: 640\nimage_height: 480\ncamera_matrix: {{data: {k}}}\n"
                         "distortion_coefficients: '0 0 0 0 0'\n", "distortion_coefficients"),
                        (f"image_width: 640\nimage_height: 480\ncamera_matrix: {{rows: 2, cols: 3, data: {k}}}\n",
                         "camera_matrix"),
                        ("image_width: 640\nimage_height: 480\ncamera_matrix: [500, 0, 0, 0, 500, 0, 320, 240, 1]\n",
                         "pinhole")):
        calib.write_text(text)
        with pytest.raises(ParameterError, match=field):
            camera_info_from_yaml(calib)


def test_tool_parser_takes_negative_numbers_in_exponent_notation():
    """A pasted matrix (numpy prints -3.9e-05) is values, not options; the value is exact."""
    from decimal import Decimal

    from mocap_nodes.tools.cli import plain_negative_numbers
    from mocap_nodes.tools.process import build_parser
    T = [1, 0, 0, 0, 0, 1, 0, "-3.88583189006031e-05", 0, 0, 1, 1.3, "-2E+2", 0, "-.5e1", 1]
    a = build_parser().parse_args(["bag", "-o", "x.mcap", "--T-world-cam", *map(str, T), "--camera-pitch", "-1e-3"])
    assert a.T_world_cam == [float(x) for x in T] and a.camera_pitch == -1e-3
    assert plain_negative_numbers(["-1e-05", "-o", "-3.5", "--x", "1e-5", "-e5", "-1e"]) == \
        ["-0.00001", "-o", "-3.5", "--x", "1e-5", "-e5", "-1e"]
    assert Decimal(plain_negative_numbers(["-3.88583189006031e-05"])[0]) == Decimal("-3.88583189006031e-05")


def test_ctrl_c_is_held_back_while_a_frame_is_written():
    """SIGINT inside sigint_deferred is raised as KeyboardInterrupt only after the block: a
    frame's messages go into the output whole (2 of 5 interrupted runs had left a frame's
    keypoints without its /mocap/frames record, and the summary counted it)."""
    import os
    import signal
    from mocap_nodes.offline.processor import sigint_deferred
    done = []
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # (a background job ignores it)
    try:
        with pytest.raises(KeyboardInterrupt):
            with sigint_deferred():
                os.kill(os.getpid(), signal.SIGINT)
                for k in range(1000):       # the signal is pending, not delivered, meanwhile
                    done.append(k)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert len(done) == 1000
    # from another thread (the OS may deliver SIGINT to any thread: onnxruntime's, DDS's)
    import threading
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with sigint_deferred():
                t = threading.Thread(target=lambda: signal.pthread_kill(threading.main_thread().ident, signal.SIGINT))
                t.start()
                t.join()
                os.kill(os.getpid(), signal.SIGINT)
                done.extend(range(1000))
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored
    finally:
        signal.signal(signal.SIGINT, previous)
    assert len(done) == 2000


def test_the_learned_contacts_get_the_camera_pose_for_its_roll(demo, tmp_path, monkeypatch):
    """mocap-process hands the learned contact estimator the camera pose it uses, so a rolled
    camera's keypoints are turned upright as in the contact node (core.contacts.upright_rotation)."""
    from mocap_nodes.core import contacts as contacts_module
    from mocap_nodes.offline.processor import OfflineProcessor
    msgs, gt = demo
    seen = []
    orig = contacts_module.LearnedContactEstimator.update_frame

    def update_frame(self, stamp_ns, persons, intrinsics, T_world_cam=None):
        seen.append(None if T_world_cam is None else np.array(T_world_cam, float))
        return orig(self, stamp_ns, persons, intrinsics, T_world_cam)

    monkeypatch.setattr(contacts_module.LearnedContactEstimator, "update_frame", update_frame)
    bag = _write(tmp_path / "in", msgs)
    cfg = _config(gt)
    OfflineProcessor(cfg).process(bag, tmp_path / "out", None, progress=False)
    assert len(seen) >= N_SHORT - 1 and all(T is not None for T in seen)
    np.testing.assert_allclose(seen[-1], np.linalg.inv(gt["camera_T_cam_world"]), atol=1e-9)
