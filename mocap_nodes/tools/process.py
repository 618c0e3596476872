"""`mocap-process INPUT_BAG -o OUTPUT.mcap`: run the pipeline over a bag without a ROS graph.

    mocap-process bench/data/bags/demo_stand_sway -o out/demo_processed --height 1.6 --mass 55 \\
        --camera-from-gt bench/data/bags/demo_stand_sway.gt.npz

Input: rosbag2 (MCAP or sqlite3) with CameraInfo + keypoint clouds or images (the keypoint
stage runs only for images). Output: one MCAP file (``-o X.mcap``; ``ros2 bag``, Foxglove and
this package read it as it is) or an MCAP rosbag2 folder (any other name) with every output topic and the
``msg/`` records (``/mocap/frames``), plus an HTML report (``--report``, default
``<OUTPUT>.report.html``). Runs as fast as the CPU allows; prints a summary of what was
processed and skipped (``--summary-json`` writes it as JSON). Exit status 0 when at least one
frame was processed, 1 when none, 2 on errors, 3 when frames were processed but the input
bag is damaged (storage errors, or fewer messages than its index lists: some were lost), 130
after Ctrl-C (the output then holds the frames processed until then, and the summary says so).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .cli import ToolParser


def _camera_pose(a) -> dict:
    """PipelineConfig camera fields from the CLI options (one way of giving the camera pose:
    two of --camera-from-gt, --T-world-cam, --camera-tf, --ground-mode auto are an error)."""
    import numpy as np
    from ..core.errors import ParameterError
    given = [opt for opt, v in (("--camera-from-gt", a.camera_from_gt), ("--T-world-cam", a.T_world_cam),
                                ("--camera-tf", a.camera_tf), ("--ground-mode auto", a.ground_mode == "auto")) if v]
    if len(given) > 1:
        raise ParameterError(f"camera pose: {' and '.join(given)} are alternatives; give one")
    hpr = [opt for opt, v in (("--camera-height", a.camera_height), ("--camera-pitch", a.camera_pitch),
                              ("--camera-roll", a.camera_roll)) if v is not None]
    if hpr and (a.camera_from_gt or a.T_world_cam):
        raise ParameterError(f"camera pose: {' / '.join(hpr)} would be ignored with "
                             f"{'--camera-from-gt' if a.camera_from_gt else '--T-world-cam'}; give one way")
    a.camera_pose_given = bool(given or hpr)
    from ..core.pipeline import DEFAULT_CAMERA_HEIGHT_M
    a.camera_height = DEFAULT_CAMERA_HEIGHT_M if a.camera_height is None else a.camera_height
    a.camera_pitch = 0.0 if a.camera_pitch is None else a.camera_pitch
    a.camera_roll = 0.0 if a.camera_roll is None else a.camera_roll
    if a.camera_from_gt:
        try:
            with np.load(a.camera_from_gt, allow_pickle=False) as z:
                T_cam_world = np.asarray(z["camera_T_cam_world"], float)
        except (OSError, KeyError, ValueError) as exc:
            raise ParameterError(f"--camera-from-gt: expected an npz with camera_T_cam_world, got {a.camera_from_gt}: {exc}") from exc
        try:
            if T_cam_world.shape != (4, 4) or not np.all(np.isfinite(T_cam_world)):
                raise ValueError(f"expected a finite 4x4 matrix, got shape {T_cam_world.shape}")
            T_world_cam = np.linalg.inv(T_cam_world)
        except (ValueError, np.linalg.LinAlgError) as exc:
            raise ParameterError(f"--camera-from-gt {a.camera_from_gt}: camera_T_cam_world is not a "
                                 f"usable transform ({exc})") from exc
        return {"ground_mode": "transform", "T_world_cam": T_world_cam}
    if a.T_world_cam:
        return {"ground_mode": "transform", "T_world_cam": np.asarray(a.T_world_cam, float).reshape(4, 4)}
    if a.camera_tf:  # every frame's pose from the recorded TF; height/pitch/roll until the first
        from ..core.ground_plane import GroundPlane
        return {"ground_mode": "transform", "T_world_cam": GroundPlane.from_camera_height_pitch(
            a.camera_height, a.camera_pitch, a.camera_roll).T_world_cam()}
    return {"ground_mode": a.ground_mode, "camera_height_m": a.camera_height, "camera_pitch_rad": a.camera_pitch,
            "camera_roll_rad": a.camera_roll}


def _non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return v


def check_writable(option: str, path, protected=()) -> None:
    """ParameterError unless the file ``path`` (of CLI ``option``) can be written: not a
    directory, not the input bag or inside it, not the output bag folder or inside it, not
    another output file (``protected``: ``(what, path)`` pairs), its folder exists or can be
    created, and a file can be created in it (or the existing file opened for writing).
    Checked before the processing, which takes long; no folder is created here."""
    import os
    import tempfile

    from ..core.errors import ParameterError
    f = Path(path)
    if f.is_dir():
        raise ParameterError(f"{option} {path}: is a directory; expected a file path")
    target = f.resolve()
    for what, other in protected:
        o = Path(other).resolve()
        if target == o or o in target.parents:
            raise ParameterError(f"{option} {path}: would overwrite or write into the {what} ({other})")
    folder = next((p for p in (target.parent, *target.parent.parents) if p.exists()), None)
    try:
        if folder is None or not folder.is_dir():
            raise NotADirectoryError(20, "Not a directory")
        if target.parent.exists():
            if f.exists():
                if not os.access(f, os.W_OK):
                    raise PermissionError(13, "Permission denied")
            else:
                with tempfile.TemporaryFile(dir=target.parent):
                    pass
        elif not os.access(folder, os.W_OK):  # the writer creates the missing folders there
            raise PermissionError(13, "Permission denied")
    except OSError as exc:
        raise ParameterError(f"{option} {path}: cannot write there ({exc.strerror or exc})") from None


def _camera_pose_text(a) -> str:
    """Where the run's camera pose came from (for the summary and the report)."""
    if a.camera_from_gt:
        return f"from the ground truth {a.camera_from_gt}"
    if a.T_world_cam:
        return "--T-world-cam"
    hpr = f"height {a.camera_height:g} m, pitch {a.camera_pitch:g} rad, roll {a.camera_roll:g} rad"
    if a.camera_tf:
        return f"per frame from the bag's TF ({a.camera_tf} <- camera), {hpr} until the first transform"
    if a.ground_mode == "auto":
        return f"automatic floor estimate (initial guess {hpr})"
    if a.camera_pose_given:
        return hpr
    return (f"ASSUMED {hpr} (the default; a wrong camera pose makes Stage III fall back: give --camera-height / "
            "--camera-pitch, --T-world-cam, --camera-tf or --camera-from-gt)")


def build_parser() -> ToolParser:
    from ..core.pipeline import DEFAULT_CAMERA_HEIGHT_M
    ap = ToolParser(prog="mocap-process", description=__doc__.splitlines()[0])
    ap.add_argument("input", help="input rosbag2 folder or .mcap / .db3 file")
    ap.add_argument("-o", "--output", required=True,
                    help="output bag (must not exist): X.mcap = one MCAP file; else a rosbag2 folder (MCAP inside)")
    ap.add_argument("--report", default=None, help="HTML report path (default <OUTPUT>.report.html; '' = none)")
    ap.add_argument("--summary-json", default=None, help="also write the summary as JSON here")
    ap.add_argument("--height", type=float, default=1.70, help="subject height [m] (default 1.70)")
    ap.add_argument("--mass", type=float, default=70.0, help="subject mass [kg] (default 70)")
    ap.add_argument("--ground-mode", default="height_pitch", choices=("height_pitch", "auto"),
                    help="camera pose from --camera-height/pitch/roll, or auto floor estimate")
    ap.add_argument("--camera-height", type=float, default=None,
                    help=f"camera height above the floor [m] (default {DEFAULT_CAMERA_HEIGHT_M}; with --camera-tf or "
                         "--ground-mode auto: until the first transform / estimate)")
    ap.add_argument("--camera-pitch", type=float, default=None, help="camera downward pitch [rad] (default 0)")
    ap.add_argument("--camera-roll", type=float, default=None, help="camera roll [rad] (default 0)")
    ap.add_argument("--T-world-cam", type=float, nargs=16, default=None,
                    help="camera pose in the world, 16 numbers row-major (ground mode transform)")
    ap.add_argument("--camera-tf", default="", metavar="WORLD_FRAME",
                    help="a moving camera: each frame's camera pose = WORLD_FRAME <- the images' frame from the "
                         "bag's /tf and /tf_static (WORLD_FRAME's xy-plane must be the floor, e.g. odom)")
    ap.add_argument("--camera-from-gt", default=None,
                    help="take T_world_cam from a scenario ground-truth npz (bench.bags)")
    ap.add_argument("--camera-info", default=None, metavar="CALIBRATION_YAML",
                    help="intrinsics from a camera calibration YAML (camera_calibration / camera_info_manager "
                         "format) for every frame, instead of the bag's camera_info topic")
    ap.add_argument("--camera-info-topic", default=None, metavar="TOPIC",
                    help="the CameraInfo topic to use (default: the bag's only one; several: an error)")
    ap.add_argument("--keypoints-topic", default=None, metavar="TOPIC",
                    help="the keypoint PointCloud2 topic (default /mocap/keypoints, else the bag's only "
                         "keypoint cloud)")
    ap.add_argument("--image-topic", default=None, metavar="TOPIC",
                    help="the image topic of an image bag (default: the bag's only Image / CompressedImage topic)")
    ap.add_argument("--contacts", default="learned", choices=("learned", "pipeline"),
                    help="learned = contact_node's CNN (default); pipeline = geometric rule")
    ap.add_argument("--calibrate-bone-lengths", action="store_true",
                    help="calibrate the body's proportions over the first 60 frames (the physics node's "
                         "fit.calibrate_bone_lengths; off by default, docs/kinematic_fit.md)")
    ap.add_argument("--keypoint-model", default="full", help="BlazePose landmark model for image bags")
    ap.add_argument("--models-dir", default="", help="model cache directory")
    ap.add_argument("--max-frames", type=_non_negative_int, default=0, help="stop after this many processed frames (0 = all)")
    ap.add_argument("--no-records", action="store_true", help="do not write /mocap/frames records")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    return ap


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:  # Ctrl-C outside the frame loop (imports, model loading, the report): no traceback
        print("mocap-process: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    a = build_parser().parse_args(argv)
    from ..core.errors import MocapError, ParameterError
    from ..core.kinematic_fit import FitParams
    from ..core.pipeline import PipelineConfig
    from ..offline.processor import OfflineProcessor, ProcessConfig
    from ..ros_io.camera_info import camera_info_from_yaml
    try:
        fit = FitParams(calibrate_bone_lengths=a.calibrate_bone_lengths)
        cfg = ProcessConfig(pipeline=PipelineConfig(height_m=a.height, mass_kg=a.mass, fit=fit, **_camera_pose(a)),
                            contact_estimator=a.contacts, keypoint_model=a.keypoint_model,
                            models_dir=a.models_dir, max_frames=a.max_frames, write_records=not a.no_records,
                            camera_tf_world_frame=a.camera_tf, camera_pose_text=_camera_pose_text(a),
                            camera_info=camera_info_from_yaml(a.camera_info) if a.camera_info else None,
                            camera_info_topic=a.camera_info_topic, keypoints_topic=a.keypoints_topic,
                            image_topic=a.image_topic)
        report = (str(Path(a.output)) + ".report.html") if a.report is None else (a.report or None)
        processor = OfflineProcessor(cfg)
        inputs = [("input bag", a.input), ("output bag", a.output)]
        out, inp = Path(a.output).resolve(), Path(a.input).resolve()
        if inp in out.parents:
            raise ParameterError(f"-o {a.output}: would write into the input bag ({a.input})")
        if not out.exists():  # (an existing one: the processor's own "exists" error)
            check_writable("-o", a.output)
        if report:
            check_writable("--report", report, inputs)
        if a.summary_json:
            check_writable("--summary-json", a.summary_json, inputs + ([("report", report)] if report else []))
        summary = processor.process(a.input, a.output, report, progress=not a.no_progress)
    except MocapError as exc:  # BagError too
        print(f"mocap-process: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # e.g. the disk is full, the report's folder vanished while processing
        where = exc.filename or a.output
        bag = (f"{a.output} is readable up to its last flush, about every second or 256 kB" if
               str(a.output).endswith(".mcap") else "the output bag is readable up to its last flush, about every "
               "second or 256 kB; it has no metadata.yaml")
        print(f"mocap-process: error: writing {where}: {exc.strerror or exc} ({bag})", file=sys.stderr)
        return 2
    print(summary.text())
    if a.calibrate_bone_lengths and not summary.pipeline_counters.get("bone_calibrations", 0):
        print(f"mocap-process: note: --calibrate-bone-lengths did not calibrate (a person needs "
              f"{fit.bone_calibration_frames} frames with valid fits first); the bodies keep de Leva's proportions",
              file=sys.stderr)
    if a.summary_json:
        try:
            Path(a.summary_json).parent.mkdir(parents=True, exist_ok=True)
            Path(a.summary_json).write_text(json.dumps(summary.as_dict(), indent=2, default=str))
        except OSError as exc:
            print(f"mocap-process: error: --summary-json: cannot write {a.summary_json}: "
                  f"{exc.strerror or exc}", file=sys.stderr)
            return 2
    if summary.interrupted:
        print("mocap-process: interrupted: the output bag and report hold the frames processed until then",
              file=sys.stderr)
        return 130
    if not summary.frames_processed:
        reasons = ", ".join(f"{k}: {v}" for k, v in summary.skipped.items()) if summary.skipped else \
            f"{summary.frames_in} frames in the bag's input topic"
        print(f"mocap-process: error: no frame was processed ({reasons})", file=sys.stderr)
        return 1
    if summary.bag.get("errors"):
        # the frames that could be read were processed, but the recording is damaged: say so
        # in the exit code too (a script must not take this for a complete run)
        print(f"mocap-process: warning: the input bag is damaged (messages may be lost): "
              f"{'; '.join(summary.bag['errors'])}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
