"""Benchmark ``e2e``: the whole node graph on images over real rclpy / DDS in one process.

``python -m bench.run e2e`` (``make bench-e2e``) writes ``bench/results/e2e.json``.

Input: 640x480 rgb8 ``sensor_msgs/Image`` at 30 fps + CameraInfo (fx = fy = 500 px, centred),
frames made from the real photograph ``skimage.data.astronaut()`` pasted on a grey canvas,
moved and scaled from frame to frame (a 2 s cycle of 60 precomputed frames; scale 0.75-0.95,
+-60 px horizontal, +-20 px vertical). The photograph shows the upper body only, so the
lower-body landmarks are low-confidence: this measures throughput, latency and memory, not
accuracy (see ``bench/scenarios.py`` and the demo for accuracy). No foot is observed, so the
physics node runs with ``unobserved_feet_passthrough_s`` -1: Stage III simulates every
frame (its default would pass the fit through, which costs less than simulating).

Graph (:mod:`mocap_nodes.bringup`, one executor thread per node, all in this process):
keypoint_node (BlazePose ``full``), contact_node, physics_node, with their package configs.
``MOCAP_E2E_GRAPH=processes`` / ``both`` runs the same soak with every node in its own
process (as ``ros2 launch`` starts them; key ``processes``, RSS = this process + the node
processes, ``rss_mb_node_processes_end`` the node processes alone), with the package's Fast
DDS profile (docs/bringup.md). The image publisher stamps
every image with the wall clock at publication; the monitor takes latency = arrival time of
``/humans/bodies/<id>/joint_states`` minus its stamp (the image stamp it copies).

Keys (top level): ``latency_ms_p50``, ``latency_ms_p95`` (over the soak, after a warm-up),
``processed_fps`` (joint_states per second of the soak), ``keypoints_fps`` and
``keypoints_latency_ms_p50/p95`` (the keypoint stage alone, image stamp to /mocap/keypoints), ``input_fps``
(images actually published per second), ``dropped_pct`` (images published during the soak
whose stamp no joint_states output carries, counted after a 1 s drain so that frames still
in flight at the end are not counted as dropped), ``rss_mb_start`` / ``rss_mb_end``
(process RSS after the warm-up and at the end), ``rss_growth_pct``, ``soak_s``, ``offline_frames_per_s`` (``mocap-process`` on the demo
keypoint bag, whole loop incl. reading and writing), ``load_avg_1min`` at the start and end
(other processes share the 2 cores), ``targets`` and ``targets_met``. Soak length:
``MOCAP_E2E_SOAK_S`` (default 600 s).
"""
from __future__ import annotations

import os
import shutil
import tempfile
import threading
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

TARGETS = {"latency_ms_p95_max": 60.0, "processed_fps_min": 25.0, "rss_growth_pct_max": 5.0,
           "offline_frames_per_s_min": 40.0}
WIDTH, HEIGHT, FPS = 640, 480, 30.0
FX = FY = 500.0


def make_frames(n: int = 60) -> list[bytes]:
    """``n`` rgb8 640x480 frames of the astronaut photograph, moved and scaled (one cycle)."""
    import cv2
    from skimage import data
    src = np.ascontiguousarray(data.astronaut())  # 512 x 512 RGB
    out = []
    for k in range(n):
        ph = 2 * np.pi * k / n
        s = 0.85 + 0.10 * np.sin(ph)
        dx, dy = 60.0 * np.sin(ph), 20.0 * np.sin(2 * ph)
        M = np.array([[s, 0, WIDTH / 2 - s * 256 + dx], [0, s, HEIGHT / 2 - s * 256 + dy]])
        img = cv2.warpAffine(src, M, (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR, borderValue=(110, 110, 110))
        out.append(img.tobytes())
    return out


def rss_mb(pids: Sequence[int] = (), include_self: bool = True) -> float:
    """Resident set size of this process (``include_self``) plus the processes ``pids`` [MB]
    (Linux /proc)."""
    total = 0.0
    for who in (["self"] if include_self else []) + [str(p) for p in pids]:
        try:
            with open(f"/proc/{who}/status") as f:
                total += next(float(line.split()[1]) / 1024.0 for line in f if line.startswith("VmRSS:"))
        except (OSError, StopIteration):
            return float("nan")
    return total


class ImageSource:
    """Publishes the frames at ``fps`` on ``image`` / ``camera_info`` from a thread, stamped
    with the wall clock at publication (``time.time_ns``)."""

    def __init__(self, node, frames: list[bytes], image_topic="/camera/image_raw",
                 info_topic="/camera/camera_info", fps: float = FPS):
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import CameraInfo, Image
        from mocap_nodes.core.types import CameraIntrinsics
        from mocap_nodes.ros_io.camera_info import camera_info_from_intrinsics
        self.node, self.frames, self.period = node, frames, 1.0 / fps
        self.pub = node.create_publisher(Image, image_topic, qos_profile_sensor_data)
        # RELIABLE camera_info matches reliable and best-effort subscribers alike
        self.info_pub = node.create_publisher(CameraInfo, info_topic, 10)
        self._Image = Image
        self._info = lambda st: camera_info_from_intrinsics(
            CameraIntrinsics(FX, FY, WIDTH / 2, HEIGHT / 2, WIDTH, HEIGHT), st, "camera_optical")
        self.published = 0
        self.stamps_ns: list[int] = []  # of every published image, in order
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None

    def _run(self) -> None:
        from mocap_nodes.ros_io.stamps import ns_to_stamp
        t_next = time.perf_counter()
        k = 0
        while not self._stop.is_set():
            st = time.time_ns()
            msg = self._Image(height=HEIGHT, width=WIDTH, encoding="rgb8", is_bigendian=0, step=WIDTH * 3,
                              data=self.frames[k % len(self.frames)])
            msg.header.stamp = ns_to_stamp(st)
            msg.header.frame_id = "camera_optical"
            self.info_pub.publish(self._info(st))
            self.pub.publish(msg)
            self.stamps_ns.append(st)
            self.published += 1
            k += 1
            t_next += self.period
            delay = t_next - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            else:
                t_next = time.perf_counter()  # fell behind: do not burst

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="image_source", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)


def _joint_state_topics(stats: dict) -> list[str]:
    return [t for t in stats if t.startswith("/humans/bodies/") and t.endswith("/joint_states")]


def run_graph_soak(soak_s: float, warmup_s: float = 8.0, landmark_model: str = "full",
                   processes: bool = False) -> dict:
    """Run the image-fed graph for ``warmup_s`` + ``soak_s`` seconds; the figures cover the
    soak only. ``processes``: every node in its own process (as ``ros2 launch`` starts
    them; node counters then come from their last /diagnostics), else all in this one."""
    from mocap_nodes.launch_config import node_specs, parse_launch_args, use_node_environment
    use_node_environment()  # the image source's participant: the nodes' Fast DDS profile
    import rclpy

    from mocap_nodes.bringup import Bringup, TopicMonitor
    from mocap_nodes.core.types import stamp_to_ns
    specs = node_specs(parse_launch_args({"nodes": "keypoint_node,contact_node,physics_node"}))
    for s in specs:
        if s.name == "keypoint_node":
            s.parameters.update({"landmark_model": landmark_model, "id_seed": 7})
        elif s.name == "physics_node":
            # the photograph shows no feet: by default the physics node would pass the fit
            # through after 0.2 s; this benchmark times the whole path, Stage III included
            s.parameters["unobserved_feet_passthrough_s"] = -1.0
    frames = make_frames()
    res: dict = {}
    out_stamps: set = set()  # image stamps that came out as joint_states (any person)

    diag: dict = {}  # node name -> its last diagnostics values

    def on_message(topic, msg, _arrival):
        if topic == "/diagnostics":
            for st in msg.status:
                diag[st.name] = {kv.key: kv.value for kv in st.values}
        elif topic.endswith("/joint_states"):
            out_stamps.add(stamp_to_ns(msg.header.stamp))

    with Bringup(specs, processes=processes) as graph:
        mon = graph.add(TopicMonitor(context=graph.context, prefixes=("/humans/bodies/",),
                                     suffixes=("/joint_states",), topics=("/mocap/keypoints", "/diagnostics"),
                                     latency=True,
                                     on_message=on_message))
        src_node = graph.add(rclpy.create_node("e2e_image_source", context=graph.context))
        src = ImageSource(src_node, frames)
        deadline = time.monotonic() + 60.0  # the keypoint node subscribes once its models are loaded
        while src.pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        src.start()
        time.sleep(warmup_s)
        base = mon.stats()
        pub0, t0 = src.published, time.perf_counter()
        pids = [p.popen.pid for p in graph.processes.values()]
        res["rss_mb_start"] = rss_mb(pids)
        res["load_avg_1min_start"] = os.getloadavg()[0]
        time.sleep(soak_s)
        end = mon.stats()
        pub1, t1 = src.published, time.perf_counter()
        res["rss_mb_end"] = rss_mb(pids)
        if pids:  # the node processes alone (this one also holds what earlier runs left)
            res["rss_mb_node_processes_end"] = rss_mb(pids, include_self=False)
        res["load_avg_1min_end"] = os.getloadavg()[0]
        time.sleep(1.0)  # the soak's last frames are still in the graph
        src.stop()
        window = src.stamps_ns[pub0:pub1]
        n_out = len(out_stamps.intersection(window))
        counters = ({n: dict(diag.get(n, {})) for n in graph.processes} if processes else
                    {n: dict(getattr(node, "counters", {})) for n, node in graph.nodes.items()})
    dur = t1 - t0
    js = _joint_state_topics(end)
    n_js = sum(end[t].count - (base[t].count if t in base else 0) for t in js)
    lat = []
    for t in js:
        skip = len(base[t].latencies_ms) if t in base else 0
        lat += end[t].latencies_ms[skip:]
    kp = "/mocap/keypoints"
    n_kp = end[kp].count - (base[kp].count if kp in base else 0) if kp in end else 0
    kp_lat = end[kp].latencies_ms[len(base[kp].latencies_ms) if kp in base else 0:] if kp in end else []
    n_img = pub1 - pub0
    res.update({
        "soak_s": dur, "input_fps": n_img / dur, "processed_fps": n_js / dur, "keypoints_fps": n_kp / dur,
        "dropped_pct": 100.0 * (1.0 - n_out / len(window)) if window else None,
        "latency_ms_p50": float(np.percentile(lat, 50)) if lat else None,
        "latency_ms_p95": float(np.percentile(lat, 95)) if lat else None,
        "keypoints_latency_ms_p50": float(np.percentile(kp_lat, 50)) if kp_lat else None,
        "keypoints_latency_ms_p95": float(np.percentile(kp_lat, 95)) if kp_lat else None,
        "persons": sorted(t.split("/")[3] for t in js), "node_counters": counters,
        "images_published": src.published, "graph": "processes" if processes else "in_process",
    })
    res["rss_growth_pct"] = 100.0 * (res["rss_mb_end"] / res["rss_mb_start"] - 1.0)
    return res


def offline_speed(bag: Optional[Path] = None, max_frames: int = 0) -> dict:
    """``mocap-process`` frames/s on a keypoint bag (default: the demo bag with its GT camera)."""
    from bench.bags import DEFAULT_OUT_DIR, DEMO_NAME, load_ground_truth
    from mocap_nodes.core.pipeline import PipelineConfig
    from mocap_nodes.offline.processor import OfflineProcessor, ProcessConfig
    from mocap_nodes.tools.demo import ensure_demo_bag
    bag = Path(bag) if bag else DEFAULT_OUT_DIR / DEMO_NAME
    ensure_demo_bag(bag)
    gt = load_ground_truth(bag)
    cfg = ProcessConfig(pipeline=PipelineConfig(
        height_m=float(gt["height_m"]), mass_kg=float(gt["mass_kg"]), ground_mode="transform",
        T_world_cam=np.linalg.inv(np.asarray(gt["camera_T_cam_world"], float))), max_frames=max_frames)
    tmp = Path(tempfile.mkdtemp(prefix="mocap_e2e_"))
    try:
        s = OfflineProcessor(cfg).process(bag, tmp / "out", tmp / "report.html", progress=False)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"offline_frames_per_s": s.frames_per_s, "offline_frames": s.frames_processed,
            "offline_pipeline_ms_mean": s.processing_ms_mean, "offline_bag": str(bag)}


GRAPH_MODES = ("in_process", "processes", "both")


def run() -> dict:
    """The benchmark. ``MOCAP_E2E_GRAPH``: ``in_process`` (default: the checked figures, every
    node in this process), ``processes`` (every node in its own process, as ``ros2 launch``
    starts them; its figures under the key ``processes``) or ``both`` (the in-process
    soak, then the same soak with processes; targets on the in-process figures)."""
    soak = float(os.environ.get("MOCAP_E2E_SOAK_S", "600"))
    mode = os.environ.get("MOCAP_E2E_GRAPH", "in_process")
    if mode not in GRAPH_MODES:
        raise ValueError(f"MOCAP_E2E_GRAPH: expected one of {GRAPH_MODES}, got {mode!r}")
    out = {"description": "images 640x480 @ 30 fps -> keypoint_node -> contact_node -> physics_node, "
                          "one process, real rclpy/Fast DDS", "machine_cpus": os.cpu_count(), "graph": mode}
    out.update(offline_speed())
    if mode != "processes":
        out.update(run_graph_soak(soak))
    if mode != "in_process":
        out["processes"] = run_graph_soak(soak, processes=True)
    out["targets"] = TARGETS

    def ok(v, cmp):
        return None if v is None else bool(cmp(v))
    figures = out if mode != "processes" else {**out, **out["processes"]}
    out["targets_met"] = {
        "latency_ms_p95": ok(figures["latency_ms_p95"], lambda v: v <= TARGETS["latency_ms_p95_max"]),
        "processed_fps": ok(figures["processed_fps"], lambda v: v >= TARGETS["processed_fps_min"]),
        "rss_growth_pct": ok(figures["rss_growth_pct"], lambda v: v <= TARGETS["rss_growth_pct_max"]),
        "offline_frames_per_s": ok(out["offline_frames_per_s"], lambda v: v >= TARGETS["offline_frames_per_s_min"]),
    }
    return out


if __name__ == "__main__":
    import json
    os.environ.setdefault("MOCAP_E2E_SOAK_S", "20")
    print(json.dumps(run(), indent=2, default=str))
