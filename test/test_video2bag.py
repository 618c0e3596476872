"""mocap-video2bag: a video file as an image bag that mocap-process (and the graph) take."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from skimage import data

from mocap_nodes.bag.io import BagReader
from mocap_nodes.ros_io.camera_info import intrinsics_from_camera_info
from mocap_nodes.ros_io.stamps import stamp_to_ns
from mocap_nodes.tools.video2bag import main, pinhole_intrinsics

FPS = 25.0


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """A 12-frame 640x480 MJPG clip of the astronaut photograph moving right."""
    path = tmp_path_factory.mktemp("video") / "clip.avi"
    face = cv2.resize(data.astronaut()[..., ::-1], (480, 480))
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (640, 480))
    assert w.isOpened()
    for k in range(12):
        canvas = np.full((480, 640, 3), 40, np.uint8)
        canvas[:, 40 + 4 * k:520 + 4 * k] = face
        w.write(canvas)
    w.release()
    return path


def _messages(bag):
    out: dict = {}
    for topic, _, msg in BagReader(bag):
        out.setdefault(topic, []).append(msg)
    return out


def test_a_video_becomes_images_and_camera_info_stamped_by_its_frame_times(clip, tmp_path, capsys):
    bag = tmp_path / "bag"
    assert main([str(clip), "-o", str(bag), "--hfov-deg", "60", "--start-s", "5"]) == 0
    assert "12 frames 640x480" in capsys.readouterr().out
    msgs = _messages(bag)
    imgs, infos = msgs["/camera/image_raw"], msgs["/camera/camera_info"]
    assert len(imgs) == len(infos) == 12
    stamps = [stamp_to_ns(m.header.stamp) for m in imgs]
    assert stamps[0] == 5 * 10**9 and stamps == [stamp_to_ns(m.header.stamp) for m in infos]
    assert np.allclose(np.diff(stamps), 1e9 / FPS, atol=1e6)  # the clip's 25 fps
    assert {m.header.frame_id for m in imgs + infos} == {"camera_optical"}
    assert (imgs[0].width, imgs[0].height, imgs[0].encoding) == (640, 480, "rgb8")
    intr = intrinsics_from_camera_info(infos[0])
    assert intr.fx == pytest.approx(320.0 / math.tan(math.radians(30.0)))
    # the pixels are the video's (MJPG: lossy, so close, not equal)
    cap = cv2.VideoCapture(str(clip))
    ok, bgr = cap.read()
    got = np.frombuffer(bytes(imgs[0].data), np.uint8).reshape(480, 640, 3)
    assert ok and np.abs(got.astype(int) - bgr[..., ::-1].astype(int)).mean() < 1.0


def test_compressed_frames_and_a_calibration_file(clip, tmp_path):
    calib = tmp_path / "calib.yaml"
    calib.write_text("image_width: 640\nimage_height: 480\ncamera_name: cam\n"
                     "camera_matrix: {rows: 3, cols: 3, data: [500, 0, 319.5, 0, 500, 239.5, 0, 0, 1]}\n"
                     "distortion_model: plumb_bob\ndistortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n")
    bag = tmp_path / "bag"
    assert main([str(clip), "-o", str(bag), "--camera-info", str(calib), "--compressed", "--max-frames", "5",
                 "--image-topic", "/cam/image"]) == 0
    msgs = _messages(bag)
    assert len(msgs["/cam/image/compressed"]) == 5 and msgs["/cam/image/compressed"][0].format == "jpeg"
    assert intrinsics_from_camera_info(msgs["/camera/camera_info"][0]).fx == 500.0


def test_bad_arguments_are_one_line_errors_and_leave_no_bag(clip, tmp_path, capsys):
    wrong = tmp_path / "wrong.yaml"  # another resolution's calibration
    wrong.write_text("image_width: 1280\nimage_height: 720\n"
                     "camera_matrix: {rows: 3, cols: 3, data: [900, 0, 639.5, 0, 900, 359.5, 0, 0, 1]}\n")
    cases = [([str(clip), "-o", str(tmp_path / "a")], "one of the arguments --camera-info --hfov-deg is required"),
             ([str(tmp_path / "none.mp4"), "-o", str(tmp_path / "b"), "--hfov-deg", "60"], "no such file"),
             ([str(clip), "-o", str(tmp_path / "c"), "--hfov-deg", "200"], "--hfov-deg"),
             ([str(clip), "-o", str(tmp_path / "d"), "--camera-info", str(wrong)], "another resolution"),
             (["0", "-o", str(tmp_path / "e"), "--hfov-deg", "60"], "a webcam needs --duration"),
             ([str(clip), "-o", str(clip), "--hfov-deg", "60"], "exists")]
    for argv, text in cases:
        try:
            rc = main(argv)
        except SystemExit as exc:  # argparse's own errors
            rc = exc.code
        assert rc == 2, argv
        err = capsys.readouterr().err
        assert text in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not any((tmp_path / n).exists() for n in "abcde")


def test_the_bag_goes_through_mocap_process(clip, tmp_path, capsys):
    """The converted video is an input of the offline pipeline (the pip set-up's way from a
    recording to the outputs): the astronaut is found in every frame."""
    from mocap_nodes.tools.process import main as process
    bag = tmp_path / "bag"
    assert main([str(clip), "-o", str(bag), "--hfov-deg", "60", "--max-frames", "6"]) == 0
    out = tmp_path / "out.mcap"
    assert process([str(bag), "-o", str(out), "--no-progress", "--report", ""]) == 0
    text = capsys.readouterr().out
    assert "processed 6 frames (6 person-frames" in text, text
    assert len(_messages(out)["/mocap/keypoints"]) == 6


def test_duration_keeps_the_frames_within_it(clip, tmp_path, capsys):
    bag = tmp_path / "bag"
    assert main([str(clip), "-o", str(bag), "--hfov-deg", "60", "--duration", "0.2"]) == 0
    assert "5 frames 640x480 over 0.16 s" in capsys.readouterr().out  # 0, 40, ..., 160 ms at 25 fps
    assert len(_messages(bag)["/camera/image_raw"]) == 5


def test_a_damaged_frame_mid_file_is_skipped_and_said(tmp_path, capsys, monkeypatch):
    """A frame that fails to decode in the middle (a capture that fails once, as OpenCV's
    does on a damaged MJPG frame): the frames after it are kept, the lost one is counted and
    the exit code is 3 (damaged), not a silently shorter bag; a cut file likewise."""
    class Capture:
        def __init__(self, fail_at, listed=12, readable=12):
            self.k, self.fail_at, self.listed, self.readable = 0, fail_at, listed, readable

        def isOpened(self):
            return True

        def get(self, prop):
            return {cv2.CAP_PROP_FRAME_COUNT: self.listed, cv2.CAP_PROP_FPS: FPS,
                    cv2.CAP_PROP_POS_MSEC: (self.k - 1) * 1000.0 / FPS}.get(prop, 0.0)

        def read(self):
            self.k += 1
            if self.k - 1 in self.fail_at or self.k > self.readable:
                return False, None
            return True, np.full((48, 64, 3), 7 * self.k, np.uint8)

        def release(self):
            pass
    video = tmp_path / "v.avi"
    video.write_bytes(b"x")
    for cap, n_kept, rc, text in ((Capture({5}), 11, 3, "1 frame(s) could not be decoded"),
                                  (Capture(set(), readable=7), 7, 3, "5 frame(s) could not be decoded"),
                                  (Capture(set()), 12, 0, "")):
        monkeypatch.setattr(cv2, "VideoCapture", lambda *a, cap=cap: cap)
        bag = tmp_path / f"bag{n_kept}"
        assert main([str(video), "-o", str(bag), "--hfov-deg", "60"]) == rc
        err = capsys.readouterr().err
        assert text in err and ("of the 12 the container lists" in err) == bool(text), err
        stamps = [stamp_to_ns(m.header.stamp) for m in _messages(bag)["/camera/image_raw"]]
        assert len(stamps) == n_kept and stamps == sorted(stamps)


def test_more_bad_arguments(clip, tmp_path, capsys):
    binary = tmp_path / "calib.bin"
    binary.write_bytes(bytes(range(256)) * 4)
    rows = tmp_path / "rows.yaml"
    rows.write_text("image_width: 640\nimage_height: 480\ncamera_matrix: {rows: x, cols: 3, data: [500, 0, 319.5, "
                    "0, 500, 239.5, 0, 0, 1]}\n")
    for k in range(3):  # a 4x4 image sequence (OpenCV's MJPG writer aborts on 4x4)
        cv2.imwrite(str(tmp_path / f"tiny_{k:03d}.png"), np.full((4, 4, 3), 9 * k, np.uint8))
    tiny = tmp_path / "tiny_%03d.png"
    cases = [(["--start-s", "2147483646"], "--start-s"),             # stamps would wrap in 2038
             (["--fps", "1e-9"], "--fps"),
             (["--image-topic", "bad topic!"], "not a valid absolute topic name"),
             (["--frame-id", " "], "--frame-id"),
             (["--camera-info", str(binary)], "cannot read it"),
             (["--camera-info", str(rows)], "camera_matrix")]
    for extra, text in cases:
        argv = [str(clip), "-o", str(tmp_path / "x")] + extra + ([] if "--camera-info" in extra else ["--hfov-deg", "60"])
        assert main(argv) == 2, extra
        err = capsys.readouterr().err
        assert text in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert main([str(tiny), "-o", str(tmp_path / "y"), "--hfov-deg", "60"]) == 2
    assert "at least 8x8" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_an_explicit_fps_sets_the_stamps(clip, tmp_path):
    bag = tmp_path / "bag"
    assert main([str(clip), "-o", str(bag), "--hfov-deg", "60", "--fps", "50", "--max-frames", "4"]) == 0
    stamps = [stamp_to_ns(m.header.stamp) for m in _messages(bag)["/camera/image_raw"]]
    assert np.allclose(np.diff(stamps), 2e7)  # 50 fps, not the clip's 25


def test_pinhole_intrinsics():
    intr = pinhole_intrinsics(640, 480, 90.0)
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == pytest.approx((320.0, 320.0, 319.5, 239.5))
