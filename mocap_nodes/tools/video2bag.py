"""`mocap-video2bag VIDEO -o BAG`: a video file or a webcam as an image bag (images + camera_info).

    mocap-video2bag clip.mp4 -o clip_bag --camera-info calib.yaml
    mocap-video2bag 0 -o webcam_bag --hfov-deg 70 --duration 10      # webcam 0 for 10 s
    mocap-process clip_bag -o clip_out.mcap --camera-height 1.1      # then the pipeline offline
    mocap-bringup use_sim_time:=true --bag clip_bag                   # or the live graph

The pip set-up has no camera driver and `mocap-process` reads rosbag2 only: this turns a
recording into the bag they take (OpenCV decodes it, `cv2.VideoCapture`). Images go to
``--image-topic`` (default ``/camera/image_raw``; ``--compressed``: JPEG CompressedImage on
``<topic>/compressed``), a CameraInfo per frame to ``--camera-info-topic``; frame_id
``--frame-id``. Stamps: ``--start-s`` plus the video's own frame times relative to its first
frame (its position in milliseconds; the frame index / ``--fps`` with an explicit ``--fps``,
where the container gives none, or a non-increasing one); a webcam's frames are stamped by the
wall clock since the first. A frame that fails to decode in the middle of a file is skipped
(exit code 3 at the end: the video is damaged). The intrinsics come
from a calibration YAML (``--camera-info``, camera_calibration format; its size must be the
video's) or, as an explicit guess, from a horizontal field of view (``--hfov-deg``: pinhole,
principal point at the centre, no distortion): one of the two is required, the metric 3D and
the physics depend on it. Exit code 0 = written, 1 = no frame read, 2 = a bad argument, an
unreadable video or calibration, 3 = written, but frames of the video could not be decoded,
130 = Ctrl-C or SIGTERM (the frames so far are kept).
"""
from __future__ import annotations

import math
import shutil
import sys
import time

from .cli import ToolParser

#: [s] default stamp of the first frame: after 1970 (a stamp before is refused downstream)
DEFAULT_START_S = 1.0


def build_parser() -> ToolParser:
    ap = ToolParser(prog="mocap-video2bag", description=__doc__.splitlines()[0])
    ap.add_argument("video", help="video file (anything OpenCV's VideoCapture opens), or a webcam index (0, 1, ...)")
    ap.add_argument("-o", "--output", required=True, help="output rosbag2 folder (must not exist; MCAP inside)")
    cam = ap.add_mutually_exclusive_group(required=True)
    cam.add_argument("--camera-info", metavar="CALIBRATION_YAML",
                     help="intrinsics from a camera calibration YAML (camera_calibration / camera_info_manager)")
    cam.add_argument("--hfov-deg", type=float,
                     help="no calibration: a pinhole camera with this horizontal field of view [deg], principal "
                          "point at the image centre, no distortion (a guess: calibrate for metric results)")
    ap.add_argument("--fps", type=float, default=None,
                    help="frame rate of the stamps (frame index / fps), instead of the video's own frame times "
                         "(default: those; where it has none the container's rate, else 30)")
    ap.add_argument("--start-s", type=float, default=DEFAULT_START_S, help="stamp of the first frame [s]")
    ap.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0 = all)")
    ap.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds of video (0 = all; "
                                                                  "a webcam needs it or --max-frames)")
    ap.add_argument("--compressed", action="store_true", help="JPEG CompressedImage instead of raw rgb8 Image")
    ap.add_argument("--image-topic", default="/camera/image_raw", help="image topic (default /camera/image_raw)")
    ap.add_argument("--camera-info-topic", default="/camera/camera_info", help="camera_info topic")
    ap.add_argument("--frame-id", default="camera_optical", help="frame_id of the images (default camera_optical)")
    return ap


def pinhole_intrinsics(width: int, height: int, hfov_deg: float):
    """:class:`~mocap_nodes.core.types.CameraIntrinsics` of a distortion-free pinhole camera
    ``width`` x ``height`` [px] with horizontal field of view ``hfov_deg`` (0-180 deg,
    exclusive) and the principal point at the image centre; ParameterError otherwise."""
    from ..core.errors import MocapError, ParameterError, check_number
    from ..core.types import CameraIntrinsics
    check_number("--hfov-deg", hfov_deg, 0.0, 180.0, low_open=True, high_open=True)
    f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2.0)
    intr = CameraIntrinsics(f, f, (width - 1) / 2.0, (height - 1) / 2.0, int(width), int(height))
    try:
        intr.validate()
    except MocapError as exc:  # e.g. a field of view so wide that the focal length is implausible
        raise ParameterError(f"--hfov-deg {hfov_deg:g}: {exc}") from None
    return intr


class _Stamps:
    """Frame stamps [ns]: ``start_s`` + the video's frame time (relative to its first
    frame's) where it increases and ``use_times``, else the frame index / ``fps``; a webcam
    (``wall``): the wall clock since the first frame."""

    def __init__(self, start_s: float, fps: float, wall: bool, use_times: bool = True):
        self.start_ns, self.fps, self.wall, self.use_times = int(round(start_s * 1e9)), fps, wall, use_times
        self.last: int | None = None
        self.t0 = None
        self.pos0_ms: float | None = None  # the first frame's own time

    def peek(self, index: int, pos_ms: float) -> int:
        """The stamp [ns] of frame ``index`` (``pos_ms``: the video's time of it [ms]); the
        caller sets :attr:`last` to it once the frame is taken."""
        if self.wall:
            now = time.monotonic()
            self.t0 = now if self.t0 is None else self.t0
            rel_ns = int(round((now - self.t0) * 1e9))
        elif self.use_times and math.isfinite(pos_ms) and pos_ms >= 0:
            self.pos0_ms = pos_ms if self.pos0_ms is None else self.pos0_ms
            rel_ns = int(round((pos_ms - self.pos0_ms) * 1e6))
        else:
            rel_ns = int(round(index / self.fps * 1e9))
        stamp = self.start_ns + rel_ns
        if self.last is not None and stamp <= self.last:  # a container's repeated / unordered time
            stamp = self.last + int(round(1e9 / self.fps))
        return stamp


#: consecutive frames that fail to decode before the video counts as ended (a damaged
#: stretch in the middle is skipped, counted, and makes the exit code 3)
MAX_BAD_FRAMES = 30
#: smallest frame the keypoint stage takes [px]
MIN_SIDE_PX = 8


def _is_webcam(video: str) -> bool:
    """A webcam index ("0", "1", ...: ASCII digits) unless a file of that name exists."""
    from pathlib import Path
    return video.isascii() and video.isdigit() and not Path(video).exists()


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    import signal
    from pathlib import Path

    import cv2
    import numpy as np
    from rclpy.validate_full_topic_name import validate_full_topic_name
    from sensor_msgs.msg import CompressedImage, Image

    from ..bag.io import BagWriter
    from ..core.errors import MocapError, ParameterError, check_number
    from ..offline.processor import sigint_deferred
    from ..ros_io.camera_info import camera_info_from_intrinsics, camera_info_from_yaml, intrinsics_from_camera_info
    from ..ros_io.stamps import MAX_STAMP_SEC, ns_to_stamp

    def fail(text: str, code: int = 2) -> int:
        print(f"mocap-video2bag: error: {text}", file=sys.stderr)
        return code

    webcam = _is_webcam(a.video)
    image_topic = a.image_topic.rstrip("/") + ("/compressed" if a.compressed else "")
    try:
        check_number("--start-s", a.start_s, 0.0, MAX_STAMP_SEC / 2)  # room for the video after it
        if a.fps is not None:
            check_number("--fps", a.fps, 0.01, 1000.0)
        check_number("--duration", a.duration, 0.0, MAX_STAMP_SEC / 2)
        if a.max_frames < 0:
            raise ParameterError(f"--max-frames: expected >= 0, got {a.max_frames}")
        if webcam and not (a.duration > 0 or a.max_frames > 0):
            raise ParameterError("a webcam needs --duration or --max-frames (it does not end by itself)")
        for opt, topic in (("--image-topic", image_topic), ("--camera-info-topic", a.camera_info_topic)):
            try:
                validate_full_topic_name(topic)
            except Exception as exc:  # noqa: BLE001 - rclpy's InvalidTopicNameException
                why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise ParameterError(f"{opt} {topic!r}: not a valid absolute topic name ({why})") from None
        if not a.frame_id.strip():
            raise ParameterError("--frame-id: expected a frame name, got an empty one")
        if not a.output:
            raise ParameterError("-o: expected an output path, got an empty one")
        if Path(a.output).exists():
            raise ParameterError(f"output {a.output} exists: choose a new path")
        if not webcam and Path(a.video).is_dir():
            raise ParameterError(f"{a.video} is a directory, not a video (an image sequence: name its files, "
                                 "e.g. img_%03d.png)")
        calib = camera_info_from_yaml(a.camera_info) if a.camera_info else None
        if calib is not None:
            intrinsics_from_camera_info(calib)  # a calibration the nodes would refuse: refused here
    except MocapError as exc:
        return fail(str(exc))
    cap = cv2.VideoCapture(int(a.video) if webcam else a.video)
    if not cap.isOpened():
        where = "webcam " if webcam else ""
        why = "" if webcam or Path(a.video).is_file() or "%" in a.video else " (no such file)"
        return fail(f"cannot open {where}{a.video}{why}")
    listed = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if not webcam else 0
    container_fps = cap.get(cv2.CAP_PROP_FPS)
    fps = a.fps or (container_fps if 0 < container_fps <= 1000 else 30.0)
    # an explicit --fps wins over the container's frame times (an image sequence's are made up)
    stamps = _Stamps(a.start_s, fps, webcam, use_times=a.fps is None)
    info = None
    n = bad = 0
    size = None

    def on_sigterm(signum, frame):  # finish the bag (metadata.yaml) as for Ctrl-C
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, on_sigterm)
    interrupted = False
    try:
        with BagWriter(a.output) as bag:
            try:
                while not (a.max_frames and n >= a.max_frames):
                    ok, bgr = cap.read()
                    if not ok or bgr is None:
                        bad += 1
                        # a damaged frame mid-file: go on; the end (or a long run of them): stop
                        if webcam or not listed or n + bad >= listed or bad > MAX_BAD_FRAMES:
                            if webcam or not listed or n + bad > listed:
                                bad -= 1  # the read after the last frame: the end, not damage
                            break
                        continue
                    stamp = stamps.peek(n + bad, float(cap.get(cv2.CAP_PROP_POS_MSEC)))
                    if a.duration and stamp - stamps.start_ns >= a.duration * 1e9:
                        break  # frames in [start, start + duration)
                    if bgr.ndim == 2:
                        bgr = cv2.cvtColor(bgr, cv2.COLOR_GRAY2BGR)
                    h, w = bgr.shape[:2]
                    if info is None:
                        size = (w, h)
                        if w < MIN_SIDE_PX or h < MIN_SIDE_PX:
                            raise ParameterError(f"frames of {w}x{h} px: the keypoint stage needs at least "
                                                 f"{MIN_SIDE_PX}x{MIN_SIDE_PX}")
                        if calib is not None:
                            if (int(calib.width), int(calib.height)) != (w, h):
                                raise ParameterError(f"--camera-info is {calib.width}x{calib.height}, the video "
                                                     f"{w}x{h}: the calibration of another resolution")
                            info = calib
                        else:
                            info = camera_info_from_intrinsics(pinhole_intrinsics(w, h, a.hfov_deg), 0, a.frame_id)
                    elif (w, h) != size:
                        raise ParameterError(f"frame {n}: {w}x{h} px after {size[0]}x{size[1]}: the size changed")
                    header_stamp = ns_to_stamp(stamp)  # InputValueError beyond 2038
                    if a.compressed:
                        ok, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
                        msg = CompressedImage(format="jpeg", data=jpg.tobytes())
                    else:
                        rgb = np.ascontiguousarray(bgr[..., ::-1])
                        msg = Image(height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3,
                                    data=rgb.tobytes())
                    msg.header.stamp, msg.header.frame_id = header_stamp, a.frame_id
                    info.header.stamp, info.header.frame_id = header_stamp, a.frame_id
                    with sigint_deferred():  # a frame's camera_info and image are written together
                        bag.write(a.camera_info_topic, info, stamp)
                        bag.write(image_topic, msg, stamp)
                    stamps.last = stamp
                    n += 1
            except KeyboardInterrupt:
                interrupted = True
    except Exception as exc:  # noqa: BLE001 - a MocapError, or anything else: no half-converted bag left
        shutil.rmtree(a.output, ignore_errors=True)
        if not isinstance(exc, MocapError):
            raise
        return fail(str(exc))
    finally:
        cap.release()
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if n == 0:
        shutil.rmtree(a.output, ignore_errors=True)
        return 130 if interrupted else fail(f"no frame could be read from {a.video}", 1)
    span = (stamps.last - stamps.start_ns) * 1e-9
    print(f"wrote {a.output}: {n} frames {size[0]}x{size[1]} over {span:.2f} s "
          f"({'JPEG' if a.compressed else 'rgb8'} on {image_topic}, camera_info on {a.camera_info_topic}, "
          f"intrinsics {'from ' + a.camera_info if a.camera_info else f'ASSUMED: pinhole, {a.hfov_deg:g} deg horizontal'})")
    if interrupted:
        print(f"mocap-video2bag: interrupted after {n} frames (kept)", file=sys.stderr)
        return 130
    if bad:
        print(f"mocap-video2bag: warning: {bad} frame(s) could not be decoded and were skipped (read {n} of the "
              f"{listed} the container lists): the video is damaged", file=sys.stderr)
        return 3
    if listed and not a.max_frames and not a.duration and n < listed - 1:
        print(f"mocap-video2bag: warning: read {n} of the {listed} frames the container lists (a cut or damaged "
              "file?)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
