"""keypoint_node: camera images -> BlazePose 2D + metric 3D keypoints (PointCloud2).

Subscribes ``image`` (sensor_msgs/Image, or sensor_msgs/CompressedImage on
``image/compressed`` when ``image_transport: compressed``) with sensor-data QoS and
``camera_info``; keeps only the latest frame (``queue_size`` 1; deeper for replays) and
processes it on a worker thread; publishes
per processed frame, stamped with the image header:

* ``keypoints_topic`` (default ``/mocap/keypoints``), sensor_msgs/PointCloud2 - the keypoint
  wire format of :mod:`mocap_nodes.ros_io.keypoints` (always published, width 0 if nobody);
* ``tracked_topic`` (default ``/humans/bodies/tracked``), std_msgs/String - the REP-155
  tracked body ids, space separated (hri_msgs/IdsList cannot be built here);
* ``debug_image`` (sensor_msgs/Image bgr8, only if ``publish_debug_image`` and subscribed);
* ``/diagnostics`` (diagnostic_msgs/DiagnosticArray): input/processed fps, dropped frames,
  inference ms, bad frames, camera_info state.

Lifecycle-style: parameters are declared in ``__init__``; :meth:`configure` validates them
and builds the onnxruntime sessions (clear error for a bad model path); :meth:`activate`
creates the interfaces and starts the worker. ``main()`` does both.
"""
from __future__ import annotations

import time
from collections import deque
from typing import Optional

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image, PointCloud2
from std_msgs.msg import String

from mocap_nodes.core.distortion import distort_pixels
from mocap_nodes.core.errors import MocapError, ParameterError
from mocap_nodes.core.keypoints import models as M
from mocap_nodes.core.keypoints.blazepose import check_image
from mocap_nodes.core.keypoints.image import STRICT_JPEG_AVAILABLE, decode_compressed, decode_raw
from mocap_nodes.core.landmarks import BLAZEPOSE_EDGES
from mocap_nodes.core.types import CameraIntrinsics, KeypointFrame
from mocap_nodes.ros_io.keypoints import DEFAULT_TOPIC, keypoint_frame_to_msg

from .base import MocapNode, run_node

NODE_NAME = "keypoint_node"
#: [s] without any image (since start-up or the last one): warned, WARN diagnostics naming the topic
NO_IMAGES_WARN_S = 5.0

# name -> (default, description). Must equal config/keypoint.yaml (a test checks).
PARAMETERS: dict[str, tuple[object, str]] = {
    "model_family": ("blazepose", "blazepose (built-in two-stage MediaPipe BlazePose) or "
                                  "heatmap_coco17 (user ONNX top-down COCO-17 model, 2D only)"),
    "landmark_model": ("full", "BlazePose landmark model: lite | full | heavy, or a path to an .onnx file"),
    "detector_model": ("", "person detector .onnx path; empty = the cached pose_detection.onnx"),
    "models_dir": ("", "model cache directory; empty = $MOCAP_MODELS_DIR, else <repo>/models in a source checkout, "
                       "else ~/.cache/mocap_nodes/models"),
    "heatmap_model": ("", "path of the COCO-17 heatmap/SimCC .onnx model (model_family heatmap_coco17)"),
    "heatmap_use_detector": (True, "heatmap_coco17: crop persons with the BlazePose detector "
                                   "(false = one person filling the image)"),
    "heatmap_mean": ([0.485, 0.456, 0.406], "heatmap_coco17: per-channel RGB mean on 0..1 pixels"),
    "heatmap_std": ([0.229, 0.224, 0.225], "heatmap_coco17: per-channel RGB std on 0..1 pixels"),
    "max_people": (1, "maximum number of persons tracked at once (1..16)"),
    "tracking": (True, "derive the next ROI from the current landmarks; run the detector "
                       "only when a person is lost"),
    "min_detection_score": (0.5, "person detector score threshold (0..1)"),
    "min_presence": (0.5, "pose presence threshold below which a track is dropped (0..1)"),
    "detect_interval": (10, "frames between detector runs while fewer than max_people are tracked"),
    "lost_ttl": (15, "frames during which a lost person's id may be re-used by a new detection"),
    "num_threads": (1, "onnxruntime intra-op threads"),
    "refine_heatmap": (True, "refine BlazePose landmarks with the model's heatmaps (as MediaPipe)"),
    "flip_average": (False, "BlazePose: also run the landmark model on the mirrored crop and average "
                            "(left/right swapped back, visibility-weighted); 2x landmark cost"),
    "roi_refine_passes": (0, "BlazePose: extra landmark passes (0..5) on a new detection, each on the "
                             "ROI re-derived from the previous pass"),
    "id_seed": (-1, "seed of the random person-id generator; -1 = random"),
    "image_transport": ("raw", "raw (sensor_msgs/Image on 'image') or compressed "
                               "(sensor_msgs/CompressedImage on 'image/compressed')"),
    "image_reliability": ("best_effort", "QoS reliability of the image subscription: best_effort or reliable"),
    "strict_jpeg": (True, "compressed transport: a JPEG whose data libjpeg-turbo reports corrupt (a damaged "
                          "MJPEG frame) is bad input, skipped and counted; false = decoded as well as "
                          "possible (for cameras whose every frame carries a harmless warning)"),
    "keypoints_topic": (DEFAULT_TOPIC, "output topic of the keypoint PointCloud2"),
    "tracked_topic": ("/humans/bodies/tracked", "output topic of the tracked ids (std_msgs/String, space separated)"),
    "frame_id": ("", "override of the output frame_id; empty = the image header frame_id"),
    "publish_debug_image": (False, "publish an annotated bgr8 image on 'debug_image' (only when subscribed)"),
    "queue_size": (1, "images waiting for the models (1 = only the newest, what a live camera wants); older ones "
                      "are dropped (counted dropped); the launch's replay:=true sets it deeper so that a replayed "
                      "image bag loses no frame (a queued 640x480 rgb8 image holds 0.9 MB)"),
    "diagnostics_period": (1.0, "period of /diagnostics messages [s]"),
    "log_throttle_sec": (5.0, "minimum interval between repeated warnings of one kind [s]"),
}


class KeypointNode(MocapNode):
    """See the module docstring."""

    def __init__(self, node_name: str = NODE_NAME, autostart: bool = True, **kwargs) -> None:
        super().__init__(node_name, PARAMETERS, ("received", "processed", "dropped", "bad_input", "errors",
                                                 "no_camera_info"), **kwargs)
        self.pipeline = None
        self.active = False
        self._queue: deque = deque()   # unprocessed ((kind, msg), monotonic arrival [s]), guarded by _cv
        self._rx_times: deque = deque(maxlen=120)
        self._t_activated = time.monotonic()
        self._image_topic = "image"
        self._proc_times: deque = deque(maxlen=120)
        self._infer_ms: deque = deque(maxlen=120)
        if autostart:
            self.configure()
            self.activate()

    # -- lifecycle ---------------------------------------------------------------------------
    def configure(self) -> None:
        """Validate parameters and build the model sessions; raises MocapError on bad ones."""
        from mocap_nodes.core.keypoints.blazepose import BlazePosePipeline, PipelineConfig
        fam = str(self.p("model_family"))
        for name, allowed in (("model_family", ("blazepose", "heatmap_coco17")),
                              ("image_transport", ("raw", "compressed")),
                              ("image_reliability", ("best_effort", "reliable"))):
            if str(self.p(name)) not in allowed:
                raise ParameterError(f"parameter {name}: expected one of {allowed}, got {self.p(name)!r}")
        self.positive("diagnostics_period", "log_throttle_sec", "queue_size")
        seed = int(self.p("id_seed"))
        seed = None if seed < 0 else seed
        cfg = PipelineConfig(
            landmark_model=str(self.p("landmark_model")), detector_model=str(self.p("detector_model")),
            models_dir=str(self.p("models_dir")), max_people=int(self.p("max_people")),
            tracking=bool(self.p("tracking")), min_detection_score=float(self.p("min_detection_score")),
            min_presence=float(self.p("min_presence")), detect_interval=int(self.p("detect_interval")),
            lost_ttl=int(self.p("lost_ttl")), num_threads=int(self.p("num_threads")),
            refine_heatmap=bool(self.p("refine_heatmap")), flip_average=bool(self.p("flip_average")),
            roi_refine_passes=int(self.p("roi_refine_passes")), id_seed=seed)
        cfg.validate()          # every numeric parameter, whichever family uses it
        if fam == "blazepose":
            self.pipeline = BlazePosePipeline(cfg)
        else:
            from mocap_nodes.core.keypoints.heatmap import HeatmapPipeline
            path = str(self.p("heatmap_model"))
            if not path:
                raise ParameterError("model_family heatmap_coco17 needs the parameter heatmap_model (an .onnx path)")
            det = None
            if bool(self.p("heatmap_use_detector")):
                det = str(M.check_model_file(cfg.detector_model)) if cfg.detector_model else \
                    str(M.verified_model_path(M.DETECTOR_MODEL, cfg.models_dir or None))
            self.pipeline = HeatmapPipeline(
                path, det, cfg.max_people, cfg.num_threads, cfg.min_detection_score, seed,
                list(self.p("heatmap_mean")), list(self.p("heatmap_std")))
        if self._strict_jpeg_unavailable():
            self.get_logger().warning("strict_jpeg is true but simplejpeg is not installed (pip install simplejpeg, "
                                      "requirements.lock): corrupt JPEG frames are decoded by OpenCV as well as "
                                      "it can, not refused")
        self.get_logger().info(f"configured: {fam} ({self.p('landmark_model') if fam == 'blazepose' else self.p('heatmap_model')})")

    def activate(self) -> None:
        if self.pipeline is None:
            raise MocapError("activate() before configure()")
        rel = (ReliabilityPolicy.RELIABLE if self.p("image_reliability") == "reliable"
               else ReliabilityPolicy.BEST_EFFORT)
        img_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=qos_profile_sensor_data.depth,
                             reliability=rel, durability=qos_profile_sensor_data.durability)
        out_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE)
        if self.p("image_transport") == "compressed":
            self.create_lossy_subscription(CompressedImage, "image/compressed", self._on_compressed, img_qos, "image")
            self._image_topic = self.resolve_topic_name("image/compressed")
        else:
            self.create_lossy_subscription(Image, "image", self._on_image, img_qos, "image")
            self._image_topic = self.resolve_topic_name("image")
        self._t_activated = time.monotonic()
        self.subscribe_camera_info("camera_info")
        self.pub_kp = self.create_publisher(PointCloud2, str(self.p("keypoints_topic")), out_qos)
        self.pub_ids = self.create_publisher(String, str(self.p("tracked_topic")), out_qos)
        self.pub_dbg = self.create_publisher(Image, "debug_image", qos_profile_sensor_data) \
            if bool(self.p("publish_debug_image")) else None
        self.start_diagnostics(float(self.p("diagnostics_period")))
        self.start_worker(self._run_worker, "keypoint_worker")
        self.active = True

    def destroy_node(self):
        self.active = False
        return super().destroy_node()  # stops and joins the worker

    # -- callbacks (cheap: store the latest frame) --------------------------------------------
    def _store(self, kind: str, msg) -> None:
        with self._cv:
            self.count("received")
            self._rx_times.append(time.monotonic())
            self.enqueue_frame(self._queue, (kind, msg))

    def _on_image(self, msg: Image) -> None:
        self._store("raw", msg)

    def _on_compressed(self, msg: CompressedImage) -> None:
        self._store("compressed", msg)

    # -- worker -------------------------------------------------------------------------------
    def _run_worker(self) -> None:
        while True:
            with self._cv:
                got = self.next_frame(self._queue)
            if got is None:  # stopping (a frame held for camera_info goes)
                return
            (kind, msg), _ = got
            self.guarded("a frame", self._process, kind, msg)

    def _intrinsics_for(self, w: int, h: int) -> Optional[CameraIntrinsics]:
        intr = self.intrinsics
        if intr is None:
            self.count("no_camera_info")
            self.warn(f"{self.no_intrinsics_reason()}: publishing hip-centred 3D (rx, ry, rz) only; "
                       "absolute x, y, z need the intrinsics and stay NaN")
            return None
        if intr.size_differs(w, h):
            self.count("bad_camera_info")
            self.warn(f"camera_info size {intr.width}x{intr.height} differs from the image {w}x{h}: "
                       "not using it (x, y, z = NaN)")
            return None
        return intr

    def _process(self, kind: str, msg) -> None:
        if kind == "raw":
            rgb = decode_raw(msg.encoding, msg.width, msg.height, msg.step, msg.data, msg.is_bigendian)
        else:
            rgb = decode_compressed(msg.format, msg.data, bool(self.p("strict_jpeg")))
        rgb = check_image(rgb)  # an unusable image (e.g. 1 x 1) is one bad input, before its camera_info
        h, w = rgb.shape[:2]
        intr = self._intrinsics_for(w, h)
        header = msg.header
        if self.p("frame_id"):
            header.frame_id = str(self.p("frame_id"))
        t0 = time.perf_counter()
        frame: KeypointFrame = self.pipeline.process(rgb, 0, header.frame_id, intr)
        self._infer_ms.append((time.perf_counter() - t0) * 1000.0)
        self.pub_kp.publish(keypoint_frame_to_msg(frame, header))
        self.pub_ids.publish(String(data=" ".join(p.person_id for p in frame.persons)))
        if self.pub_dbg is not None and self.pub_dbg.get_subscription_count() > 0:
            self.pub_dbg.publish(self._debug_image(rgb, frame, header, intr))
        self.count("processed")
        self._proc_times.append(time.monotonic())

    @staticmethod
    def _debug_image(rgb: np.ndarray, frame: KeypointFrame, header, intr: Optional[CameraIntrinsics] = None) -> Image:
        import cv2
        img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        for p in frame.persons:
            # published pixels are undistorted to K; drawn where they are in the raw image
            uv = p.uv_px if intr is None else distort_pixels(p.uv_px, intr.K, intr.dist_coeffs)
            for a, b in BLAZEPOSE_EDGES:
                if p.confidence[a] > 0.3 and p.confidence[b] > 0.3 and np.all(np.isfinite(uv[[a, b]])):
                    cv2.line(img, tuple(int(v) for v in uv[a]), tuple(int(v) for v in uv[b]), (0, 255, 0), 2)
            for i in range(len(uv)):
                if p.confidence[i] > 0.3 and np.all(np.isfinite(uv[i])):
                    cv2.circle(img, (int(uv[i, 0]), int(uv[i, 1])), 3, (0, 0, 255), -1)
            if np.isfinite(uv[0]).all():
                cv2.putText(img, p.person_id, (int(uv[0, 0]) + 6, int(uv[0, 1])), cv2.FONT_HERSHEY_SIMPLEX,
                            0.6, (255, 255, 0), 2)
        out = Image(header=header, height=img.shape[0], width=img.shape[1], encoding="bgr8",
                    is_bigendian=0, step=img.shape[1] * 3)
        out.data = img.tobytes()
        return out

    # -- diagnostics ---------------------------------------------------------------------------
    def _strict_jpeg_unavailable(self) -> bool:
        """strict_jpeg asked for on the compressed transport, but simplejpeg is missing."""
        return (bool(self.p("strict_jpeg")) and str(self.p("image_transport")) == "compressed"
                and not STRICT_JPEG_AVAILABLE)

    @staticmethod
    def _rate(times: deque, window: float = 5.0) -> float:
        now = time.monotonic()
        recent = [t for t in list(times) if now - t <= window]  # list(): one step, the worker appends
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-6)

    def diagnostics_values(self):
        c = self.counters
        infer = float(np.mean(self._infer_ms)) if self._infer_ms else 0.0
        in_fps = self._rate(self._rx_times)
        values = {"input_fps": f"{in_fps:.2f}",
                  "processed_fps": f"{self._rate(self._proc_times):.2f}",
                  "inference_ms": f"{infer:.2f}",
                  "dropped_frames": str(c["dropped"]),
                  "camera_info": "yes" if self.intrinsics is not None else "no"}
        if self._strict_jpeg_unavailable():
            values["strict_jpeg"] = "unavailable (simplejpeg not installed)"
        stats = getattr(self.pipeline, "stats", {})
        for k in ("detector_runs", "landmark_runs", "nonfinite_landmarks"):
            if k in stats:
                values[k] = str(stats[k])
        level, message = DiagnosticStatus.OK, "ok"
        if self.intrinsics is None:
            level, message = DiagnosticStatus.WARN, f"no camera_info on {self.camera_info_topic}: absolute 3D unavailable"
        since = time.monotonic() - (self._rx_times[-1] if self._rx_times else self._t_activated)
        if since >= NO_IMAGES_WARN_S:
            # a wrong topic (or remapping), a stopped camera: say which topic is silent
            message = f"no images on {self._image_topic} for {since:.0f} s"
            level = DiagnosticStatus.WARN
            self.warn(f"{message} (check the image topic / remapping and image_transport)", key="no_images")
        if c["image_incompatible_publishers"] and in_fps == 0.0:
            level, message = DiagnosticStatus.WARN, ("no images: an image publisher offers incompatible QoS "
                                                     "(see image_reliability)")
        if self.recent_transport_loss():
            level, message = DiagnosticStatus.WARN, (f"{c['image_lost_in_transport']} images lost in transport "
                                                     f"(see the log for the remedy)")
        problems = self.recent_problems()
        if problems:
            level, message = DiagnosticStatus.WARN, problems
        return level, message, values


def main(args=None) -> int:
    return run_node(KeypointNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
