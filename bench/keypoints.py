"""Benchmark `keypoints` (issue 5): BlazePose on onnxruntime, one CPU core.

Writes bench/results/keypoints.json (``python -m bench.keypoints``; ``bench.run`` calls
:func:`run`). Keys:

* ``landmark_ms_p50``: median latency of the full landmark model alone (256x256 input) as
  the pipeline runs it (segmentation head pruned), one onnxruntime thread, process pinned to
  one core (``landmark_ms_p50_with_segmentation_head``: the unpruned model, for reference);
* ``pipeline_fps_640x480``: frames per second of the whole pipeline
  (``BlazePosePipeline.process``: crop, landmark model, decoding, heatmap refinement,
  next-ROI, root translation) in tracking mode on a 640x480 sequence of the astronaut photo
  moving a few pixels per frame, one core;
* ``rss_mb``: peak resident set size of this process [MB] (numpy, OpenCV, onnxruntime,
  detector + full landmark model loaded, after the runs);
* ``astronaut_max_err_px``: max pixel error of the single-image result (detector +
  full landmark model, as MediaPipe's static-image mode) on ``skimage.data.astronaut()``
  (512 px) against the hand labels in ``bench/labels/astronaut.json`` (nose, eyes,
  shoulders, the visible right elbow and wrist), with per-landmark errors alongside.

Breakdowns (issue 5 accuracy study; the keys above stay those of the default configuration):

* ``astronaut_by_model.<lite|full|heavy>.<variant>``: max and per-landmark errors of the
  single-image result per landmark model and test-time variant: ``single`` (as MediaPipe),
  ``flip`` (``flip_average``), ``refine1`` / ``refine2`` (``roi_refine_passes``) and
  ``refine1_flip``;
* ``landmark_ms_p50_by_model``: latency of each landmark model alone (one core), ``wall``
  and ``cpu`` (process CPU time: without the waiting for a core shared with other work);
* ``pipeline_fps_640x480_by_variant``: tracking-mode fps (``wall``, ``cpu``) of each model
  with and without flip averaging, the six pipelines interleaved frame by frame on the
  same sequence (``pipeline_fps_640x480_cpu_time``: the default's CPU-time fps);
* ``astronaut_roi_sensitivity``: the full model on ROIs perturbed from the detector's by
  scale x0.92..1.08 and centre shifts of +-2 % of the side: per landmark the spread
  (max distance from the median prediction) and min/median/max error - how much of the
  error is the model's instability on this out-of-distribution portrait crop.
"""
from __future__ import annotations

import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
TARGETS = {"pipeline_fps_640x480": (">=", 30.0), "rss_mb": ("<=", 400.0), "astronaut_max_err_px": ("<=", 12.0)}


def _idle_jiffies() -> dict:
    out = {}
    try:
        with open("/proc/stat") as f:
            for line in f:
                if line.startswith("cpu") and line[3].isdigit():
                    parts = line.split()
                    out[int(parts[0][3:])] = int(parts[4]) + int(parts[5])   # idle + iowait
    except OSError:
        pass
    return out


def _pin_one_core():
    """Pin this process to one allowed CPU - the idlest over a 0.5 s sample, so that other
    work on a shared machine disturbs the measurement least; returns (label, previous)."""
    try:
        before = os.sched_getaffinity(0)
        a = _idle_jiffies()
        time.sleep(0.5)
        b = _idle_jiffies()
        cpu = max(sorted(before), key=lambda c: b.get(c, 0) - a.get(c, 0))
        os.sched_setaffinity(0, {cpu})
        return f"cpu{cpu}", before
    except (AttributeError, OSError):
        return "unpinned", None


def _labels() -> dict:
    return json.loads((HERE / "labels" / "astronaut.json").read_text())["points"]


def _errors(uv: np.ndarray, labels: dict) -> dict:
    return {name: round(float(np.hypot(*(uv[v["index"]] - np.asarray(v["uv"])))), 2) for name, v in labels.items()}


def _max(err: dict) -> float:
    return max(err.values())


def _variants(pipe, astro: np.ndarray, labels: dict) -> dict:
    """Single-image errors of the test-time variants on one pipeline's detection."""
    from mocap_nodes.core.keypoints.blazepose import merge_flipped, mirrored_roi, roi_from_landmarks
    lm = pipe.landmarks
    dets = pipe.detector.detect(astro)
    if not dets:
        return {}

    def passes(flip: bool, n: int):
        roi = dets[0].roi()
        for i in range(n + 1):
            res = lm.run_once(astro, roi)
            if flip:
                res = merge_flipped(res, lm.run_once(astro, mirrored_roi(roi)))
            roi = roi_from_landmarks(res)
        return res

    out = {}
    for name, flip, n in (("single", False, 0), ("flip", True, 0), ("refine1", False, 1),
                          ("refine2", False, 2), ("refine1_flip", True, 1)):
        err = _errors(passes(flip, n).uv, labels)
        out[name] = {"max_err_px": _max(err), "err_px": err}
    return out


def _roi_sensitivity(pipe, astro: np.ndarray, labels: dict) -> dict:
    """Errors of the landmark model on ROIs perturbed around the detector's ROI."""
    from mocap_nodes.core.keypoints.geometry import Roi
    roi = pipe.detector.detect(astro)[0].roi()
    uvs = []
    for sc in (0.92, 0.96, 1.0, 1.04, 1.08):
        for dx, dy in ((0, 0), (0.02, 0), (-0.02, 0), (0, 0.02), (0, -0.02)):
            r = Roi(roi.cx + dx * roi.w, roi.cy + dy * roi.h, roi.w * sc, roi.h * sc, roi.rotation)
            uvs.append(pipe.landmarks.run_once(astro, r).uv)
    uvs = np.asarray(uvs)
    out = {}
    for name, v in labels.items():
        p = uvs[:, v["index"]]
        e = np.hypot(*(p - np.asarray(v["uv"])).T)
        med = np.median(p, axis=0)
        out[name] = {"spread_px": round(float(np.hypot(*(p - med).T).max()), 1),
                     "err_min_px": round(float(e.min()), 1), "err_median_px": round(float(np.median(e)), 1),
                     "err_max_px": round(float(e.max()), 1)}
    out["rois"] = len(uvs)
    return out


def _latency(session, input_name: str, x: np.ndarray, n: int) -> tuple[list, list]:
    """Per-run wall and process-CPU times [ms] of ``session`` on ``x`` (after 3 warm-ups)."""
    for _ in range(3):
        session.run(None, {input_name: x})
    wall, cpu = [], []
    for _ in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        session.run(None, {input_name: x})
        wall.append((time.perf_counter() - t0) * 1000.0)
        cpu.append((time.process_time() - c0) * 1000.0)
    return wall, cpu


def _tracking_fps(pipes: dict, frame, frames: int) -> dict:
    """Tracking-mode timing of several pipelines on the same sequence, interleaved frame by
    frame (so that other load on a shared machine affects all alike). Per pipeline:
    ``wall`` fps, ``cpu`` fps (process CPU time only: what the core would give without the
    waiting for other processes), ``wall_s``, ``seen`` (frames with a person) and
    ``detector_runs``."""
    acc = {}
    for k, pipe in pipes.items():
        pipe.reset()
        pipe.process(frame(0))
        acc[k] = {"wall_s": 0.0, "cpu_s": 0.0, "seen": 0, "det0": pipe.stats["detector_runs"]}
    for i in range(frames):
        f = frame(i)
        for k, pipe in pipes.items():
            t0, c0 = time.perf_counter(), time.process_time()
            n = len(pipe.process(f).persons)
            a = acc[k]
            a["wall_s"] += time.perf_counter() - t0
            a["cpu_s"] += time.process_time() - c0
            a["seen"] += n > 0
    return {k: {"wall": frames / a["wall_s"], "cpu": frames / a["cpu_s"], "wall_s": a["wall_s"],
                "seen": int(a["seen"]), "detector_runs": int(pipes[k].stats["detector_runs"] - a["det0"])}
            for k, a in acc.items()}


def run(frames: int = 300) -> dict:
    """Run the benchmark pinned to one core (the previous CPU affinity is restored)."""
    pinned, before = _pin_one_core()
    try:
        return _run(frames, pinned)
    finally:
        if before is not None:
            os.sched_setaffinity(0, before)


def _run(frames: int, pinned: str) -> dict:
    import cv2
    from skimage import data

    from mocap_nodes.core.keypoints import models as M
    from mocap_nodes.core.keypoints.blazepose import BlazePosePipeline, PipelineConfig
    from mocap_nodes.core.keypoints.geometry import Roi

    cv2.setNumThreads(1)
    astro = np.ascontiguousarray(data.astronaut())
    labels = _labels()

    # 1. accuracy on the astronaut photo: single image, then after 10 tracked frames
    pipe = BlazePosePipeline(PipelineConfig(landmark_model="full", num_threads=1, id_seed=0))
    single = pipe.process(astro).persons
    err_single = _errors(single[0].uv_px, labels) if single else {k: float("inf") for k in labels}
    for _ in range(9):
        tracked = pipe.process(astro).persons
    err_tracked = _errors(tracked[0].uv_px, labels) if tracked else {k: float("inf") for k in labels}

    # 2. landmark model alone (the pipeline's own session)
    lm = pipe.landmarks
    x = lm.crop(astro, Roi(256, 256, 512, 512, 0.0)).astype(np.float32)[None] / 255.0
    lat, lat_cpu = _latency(lm.session, lm.input_name, x, 100)

    # 2b. for reference: the unpruned model (with the unused segmentation head)
    from mocap_nodes.core.keypoints.blazepose import make_session
    full = make_session(M.verified_model_path(M.LANDMARK_MODELS["full"]), 1)
    lat_full, _ = _latency(full, lm.input_name, x, 50)
    del full

    # 3. pipeline fps, tracking mode, 640x480 sequence (person moving 0..40 px); frames are
    #    rendered outside the timed section
    small = cv2.resize(astro, (448, 448), interpolation=cv2.INTER_AREA)

    def frame(i: int) -> np.ndarray:
        f = np.zeros((480, 640, 3), np.uint8)
        dx = int(20 + 20 * np.sin(i / 15.0))
        f[16:464, 60 + dx:508 + dx] = small
        return f

    t = _tracking_fps({"full": pipe}, frame, frames)["full"]
    fps, fps_cpu, dt, seen, det_runs = t["wall"], t["cpu"], t["wall_s"], t["seen"], t["detector_runs"]
    rss_default = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    # 4. breakdowns: per model and test-time variant (accuracy, latency, tracking fps)
    by_model, ms_by_model = {}, {}
    sensitivity = _roi_sensitivity(pipe, astro, labels)

    def p50(v):
        return round(float(np.percentile(v, 50)), 2)

    timed = {}
    for name in ("lite", "full", "heavy"):
        p = pipe if name == "full" else BlazePosePipeline(PipelineConfig(landmark_model=name, num_threads=1, id_seed=0))
        by_model[name] = _variants(p, astro, labels)
        w, c = (lat, lat_cpu) if name == "full" else _latency(p.landmarks.session, lm.input_name, x, 30)
        ms_by_model[name] = {"wall": p50(w), "cpu": p50(c)}
        timed[name] = p
        timed[f"{name}_flip"] = BlazePosePipeline(PipelineConfig(landmark_model=name, num_threads=1,
                                                                 id_seed=0, flip_average=True))
    fps_by_variant = {k: {"wall": round(v["wall"], 1), "cpu": round(v["cpu"], 1)}
                      for k, v in _tracking_fps(timed, frame, frames // 3).items()}
    del timed

    res = {
        "landmark_ms_p50": round(float(np.percentile(lat, 50)), 2),
        "landmark_ms_p90": round(float(np.percentile(lat, 90)), 2),
        "landmark_cpu_ms_p50": p50(lat_cpu),
        "landmark_ms_p50_with_segmentation_head": round(float(np.percentile(lat_full, 50)), 2),
        "landmark_model_variant": "full, segmentation head pruned at load (as the pipeline runs it)",
        "pipeline_fps_640x480": round(fps, 1),
        "pipeline_fps_640x480_cpu_time": round(fps_cpu, 1),
        "pipeline_ms_mean_640x480": round(dt / frames * 1000.0, 2),
        "pipeline_frames": frames,
        "pipeline_frames_with_person": seen,
        "pipeline_detector_runs": det_runs,
        "rss_mb": round(rss_default, 1),
        "rss_mb_note": "peak RSS before the per-model breakdown loads the other models",
        "astronaut_max_err_px": max(err_single.values()),
        "astronaut_err_px": err_single,
        "astronaut_max_err_face_px": max(err_single[k] for k in ("nose", "left_eye", "right_eye")),
        "astronaut_tracked_max_err_px": max(err_tracked.values()),
        "astronaut_tracked_err_px": err_tracked,
        "astronaut_by_model": by_model,
        "landmark_ms_p50_by_model": ms_by_model,
        "pipeline_fps_640x480_by_variant": fps_by_variant,
        "astronaut_roi_sensitivity": sensitivity,
        "label_radius_px": {k: v["radius_px"] for k, v in labels.items()},
        "labels": "bench/labels/astronaut.json",
        "model": "pose_landmark_full (MediaPipe BlazePose GHUM, @mediapipe/pose " + M.NPM_VERSION + ")",
        "threads": 1,
        "cpu": pinned,
        "loadavg_1min_at_end": round(os.getloadavg()[0], 2),   # other load on this machine skews the timings
    }
    res["targets"] = {k: f"{op} {v}" for k, (op, v) in TARGETS.items()}
    res["targets_met"] = {k: (res[k] >= v if op == ">=" else res[k] <= v) for k, (op, v) in TARGETS.items()}
    return res


def main() -> int:
    res = run()
    out = HERE / "results" / "keypoints.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
