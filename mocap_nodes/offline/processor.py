"""Offline processing: a bag in, an MCAP of every output + the rich records + a report out.

The frame loop runs the same core as the live graph, without ROS:

    Image/CompressedImage --BlazePosePipeline (keypoint_node's core)--> KeypointFrame --+
    keypoint PointCloud2 (bags of keypoints: the keypoint stage is skipped) ------------+
       --> LearnedContactEstimator (contact_node's core; geometric fallback if no model)
       --> MocapPipeline (physics_node's core: Stage I fit, Stage III physics)

as fast as the CPU allows. Input: a rosbag2 folder or file (MCAP or sqlite3) holding
``sensor_msgs/CameraInfo`` and either keypoint clouds (``/mocap/keypoints`` wire format) or
images; topics are found by type when not given (several of a kind: an error naming them).
Output (MCAP, definitions embedded):

* the input ``camera_info`` and the keypoint clouds (input or computed);
* per person ``/humans/bodies/<id>/``: ``joint_states``, ``joint_states_kinematic``,
  ``root_pose``, ``root_pose_kinematic``, ``root_twist``, ``root_twist_kinematic``,
  ``physics_status``, ``scene_contact_forces``, ``left_foot_wrench``, ``right_foot_wrench``,
  ``root_residual``, ``contacts``, ``com``, ``cop``, ``base_of_support``, ``foot_contacts``,
  ``urdf`` (once, and again when the bone-length calibration rebuilt the body), and
  ``/mocap/markers``
  (:mod:`mocap_nodes.ros_io.physics`, the physics node's topics and encoders);
* ``/mocap/frames`` (``mocap_nodes/msg/MocapFrame``: per frame all ``PersonFrame`` records).

Robustness: undecodable records and unknown types are skipped by the reader; frames read
just before the first camera_info wait for it (:func:`camera_info_first`); frames without
camera_info, frames whose stamp does not increase, and frames the stages reject are skipped
and counted; a storage error ends the loop early. Everything lands in
:class:`ProcessSummary`.
"""
from __future__ import annotations

import copy
import math
from contextlib import contextmanager
import shutil
import operator
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from ..bag.io import BagReader, BagWriter, make_typestore
from ..core.errors import MocapError, ParameterError, TransformUnavailable
from ..core.pipeline import MocapPipeline, PersonState, PipelineConfig
from ..core.types import CameraIntrinsics, KeypointFrame, stamp_to_ns
from . import records
from .progress import ProgressBar
from ..ros_io.physics import MARKERS_TOPIC
from ..ros_io.topics import BODIES_PREFIX, person_topic
from .report import ReportSeries, torque_columns, write_html_report

TYPE_CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TYPE_IMAGE = "sensor_msgs/msg/Image"
TYPE_COMPRESSED = "sensor_msgs/msg/CompressedImage"
TYPE_CLOUD = "sensor_msgs/msg/PointCloud2"
FRAMES_TOPIC = "/mocap/frames"


@dataclass
class ProcessConfig:
    """Options of :class:`OfflineProcessor`.

    ``pipeline``: the Stage I/III configuration (as the physics node's parameters).
    ``contact_estimator``: "learned" (the packaged CNN, as contact_node ``auto``; falls back
    to "pipeline" if the model cannot load), or "pipeline" (the pipeline's geometric rule).
    Topics: None = found by type (keypoints: ``/mocap/keypoints`` if present, else the
    first PointCloud2 with the keypoint fields). ``keypoint_model``: BlazePose landmark
    model for image bags. ``world_frame``: frame_id of world-frame outputs.
    ``write_standard_topics`` / ``write_records`` / ``write_markers``: what to write.
    ``camera_tf_world_frame``: a camera that moves (as the physics node's ``ground_mode:
    tf``): every frame's camera pose is this frame <- the image / keypoint frame_id from
    the bag's ``/tf`` and ``/tf_static`` at the frame's stamp (this frame's xy-plane must be
    the floor; needs ``pipeline.ground_mode`` "transform"); a frame without one is skipped
    ("no camera transform in the recorded TF"). "" = the pipeline's fixed / estimated pose.
    """
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    contact_estimator: str = "learned"
    camera_info_topic: Optional[str] = None
    keypoints_topic: Optional[str] = None
    image_topic: Optional[str] = None
    keypoint_model: str = "full"
    models_dir: str = ""
    world_frame: str = "mocap_world"
    write_standard_topics: bool = True
    write_records: bool = True
    write_markers: bool = True
    max_frames: int = 0            #: 0 = all
    camera_tf_world_frame: str = ""
    camera_pose_text: str = ""     #: where the camera pose came from (summary / report), e.g. "ASSUMED ..."
    #: a fixed sensor_msgs/CameraInfo for every frame (e.g. from a calibration YAML,
    #: ros_io.camera_info.camera_info_from_yaml) instead of the bag's camera_info topic
    camera_info: Optional[object] = None


@dataclass
class ProcessSummary:
    """What a run did. ``skipped``: frames not processed, per reason; ``bag``: the reader's
    summary (corrupt / unknown / non-monotonic records per topic, storage errors)."""
    input: str = ""
    output: str = ""
    report: str = ""
    mode: str = ""                    #: "keypoints" or "images"
    topics: dict = field(default_factory=dict)
    frames_in: int = 0
    frames_processed: int = 0
    person_frames: int = 0
    persons: list = field(default_factory=list)
    skipped: dict = field(default_factory=dict)
    skip_examples: dict = field(default_factory=dict)  #: reason -> the first occurrence's message
    #: person-frames where Stage III did not simulate ("<fallback>: <status>" -> count; its
    #: outputs there are the kinematic pose without forces, or the held state)
    physics_fallbacks: dict = field(default_factory=dict)
    camera_pose: str = ""             #: where the camera pose came from (the default is said so)
    contact_estimator: str = ""
    pipeline_counters: dict = field(default_factory=dict)
    written: dict = field(default_factory=dict)
    bag: dict = field(default_factory=dict)
    wall_s: float = 0.0
    interrupted: bool = False         #: stopped by Ctrl-C: the output holds the frames up to then
    frames_per_s: float = float("nan")
    processing_ms_mean: float = float("nan")

    def skip(self, reason: str, detail: object = None) -> None:
        """Count a skipped frame under ``reason``; ``detail`` (e.g. the exception): the first
        one per reason is kept (one line, at most 160 characters) to say what went wrong."""
        self.skipped[reason] = self.skipped.get(reason, 0) + 1
        if detail is not None and reason not in self.skip_examples:
            text = " ".join(str(detail).split())
            self.skip_examples[reason] = text if len(text) <= 160 else text[:157] + "..."

    def as_dict(self) -> dict:
        return asdict(self)

    def text(self) -> str:
        """A few human-readable lines."""
        lines = [f"input {self.input} ({self.mode}; {self.frames_in} frames, topics {self.topics})",
                 f"processed {self.frames_processed} frames ({self.person_frames} person-frames, persons "
                 f"{' '.join(self.persons) or '-'}) in {self.wall_s:.1f} s = {self.frames_per_s:.1f} frames/s",
                 f"contacts: {self.contact_estimator}; output {self.output}" + (f"; report {self.report}" if self.report else "")]
        skipped = dict(self.skipped)
        b = self.bag
        for k in ("skipped_corrupt", "skipped_unknown_type", "nonmonotonic_log", "nonmonotonic_header"):
            for topic, n in (b.get(k) or {}).items():
                skipped[f"{k} {topic}"] = n
        for e in b.get("errors", []):
            skipped[f"storage error: {e}"] = 1
        if self.camera_pose:
            lines.append(f"camera pose: {self.camera_pose}")
        if self.physics_fallbacks:
            n = sum(self.physics_fallbacks.values())
            lines.append(f"physics fallbacks: {n} of {self.person_frames} person-frames without simulation ("
                         + ", ".join(f"{k}: {v}" for k, v in self.physics_fallbacks.items()) + ")")
        lines.append("skipped: " + (", ".join(f"{k}: {v}" + (f" (first: {self.skip_examples[k]})"
                                                              if k in self.skip_examples else "")
                                              for k, v in skipped.items()) if skipped else "nothing"))
        if self.interrupted:
            lines.append(f"INTERRUPTED (Ctrl-C) after {self.frames_in} input frames: the output holds only those")
        return "\n".join(lines)


def _single_mcap_into_place(folder: Path, final_path: Path) -> None:
    """Move the MCAP file of the rosbag2 ``folder`` to ``final_path`` and remove the folder
    (nothing when the folder holds no single MCAP file, e.g. the writer never started)."""
    files = list(folder.glob("*.mcap")) if folder.is_dir() else []
    if len(files) != 1:
        return
    files[0].replace(final_path)
    shutil.rmtree(folder, ignore_errors=True)


#: frames read before a bag's first camera_info that are held for it (~1 s at 30 fps)
EARLY_FRAMES_HELD = 30


def camera_info_first(messages, info_topic: Optional[str], max_held: int = EARLY_FRAMES_HELD):
    """``(topic, log_ns, msg)`` as read, except that the frames read before the first message
    on ``info_topic`` (at most ``max_held``) come right after it: a recording's first image
    and its camera_info have no order (two topics), and without intrinsics the image would be
    skipped. With no camera_info among the first ``max_held + 1`` messages, everything passes
    as read (and the frames are skipped for want of intrinsics, counted)."""
    held: list = []
    holding = info_topic is not None
    for item in messages:
        if holding and item[0] == info_topic:
            holding = False
            yield item
            yield from held
            held = []
            continue
        if not holding:
            yield item
            continue
        held.append(item)
        if len(held) > max_held:
            holding = False
            yield from held
            held = []
    yield from held


def _is_keypoint_cloud_topic(reader: BagReader, topic: str) -> bool:
    from ..ros_io.keypoints import KEYPOINT_FIELDS
    for _, _, msg in BagReader(reader.path, [topic]):
        return {f.name for f in msg.fields} >= set(KEYPOINT_FIELDS)
    return False


@contextmanager
def sigint_deferred():
    """SIGINT (Ctrl-C) held back while the block runs and raised as KeyboardInterrupt right
    after it: one frame's messages go into the output bag together or not at all. (A Python
    handler that only notes the signal: Python runs signal handlers in the main thread, whichever
    thread the OS delivered it to. Outside the main thread, or when SIGINT is not Python's
    default handler (ignored, or the caller's own), nothing changes.)"""
    import signal
    import threading
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield
        return
    caught = []
    signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if caught:
        raise KeyboardInterrupt


def discover_topics(path, config: ProcessConfig) -> tuple[str, dict]:
    """(mode, {role: topic}) of an input bag; raises ParameterError if unusable."""
    reader = BagReader(path)
    types = reader.topic_types()
    if not types:  # e.g. an interrupted recording whose first chunk never completed
        why = f": {'; '.join(reader.open_errors)}" if reader.open_errors else ""
        raise ParameterError(f"{path}: no readable topic in the bag{why}")

    def of_type(t):
        return sorted(k for k, v in types.items() if v == t)

    def pick(role, given, candidates):
        if given:
            if given not in types:
                raise ParameterError(f"topic {given} ({role}) is not in the bag; it has {sorted(types)}")
            return given
        if len(candidates) > 1:  # which one is meant: never a silent guess
            raise ParameterError(f"{path}: {len(candidates)} {role} topics ({', '.join(candidates)}): choose one "
                                 f"(mocap-process --{role.replace('_', '-')}-topic TOPIC)")
        return candidates[0] if candidates else None

    from ..ros_io.keypoints import DEFAULT_TOPIC
    infos = of_type(TYPE_CAMERA_INFO)
    if config.camera_info is not None and not config.camera_info_topic and len(infos) > 1:
        infos = []  # the calibration is given: no need to choose among the bag's own
    info = pick("camera_info", config.camera_info_topic, infos)
    clouds = of_type(TYPE_CLOUD)
    if config.keypoints_topic is None:
        clouds = [DEFAULT_TOPIC] if DEFAULT_TOPIC in clouds else [c for c in clouds if _is_keypoint_cloud_topic(reader, c)]
    kp = pick("keypoints", config.keypoints_topic, clouds) if not config.image_topic else None
    img = (pick("image", config.image_topic, of_type(TYPE_IMAGE) + of_type(TYPE_COMPRESSED))
           if kp is None else None)  # keypoint clouds are used when the bag has them
    bag_info = info
    if config.camera_info is not None:
        info = ""  # given: the bag's camera_info (if any) is not used, only checked for its size
    if info is None:
        why = f" (the bag opened with storage errors: {'; '.join(reader.open_errors)})" if reader.open_errors else ""
        raise ParameterError(f"{path}: no sensor_msgs/CameraInfo topic: the pipeline needs the intrinsics{why} "
                             "(mocap-process --camera-info CALIBRATION.yaml gives them)")
    extra = {"bag_camera_info": bag_info} if config.camera_info is not None and bag_info else {}
    if kp is not None:
        return "keypoints", {"camera_info": info, "keypoints": kp, **extra}
    if img is not None:
        return "images", {"camera_info": info, "image": img, "image_type": types[img], **extra}
    raise ParameterError(f"{path}: neither a keypoint PointCloud2 nor an image topic; topics {types}")


class _SeriesBuilder:
    """Collects the report time series of one person."""

    def __init__(self, person_id: str, joint_names: list, weight_N: float):
        self.person_id = person_id
        self.tau_idx, self.tau_names = torque_columns(joint_names, person_id)
        self.weight_N = weight_N
        self.rows: list = []

    def add(self, st: PersonState) -> None:
        ph = st.physics
        poly = np.asarray(ph.support_polygon_world_m, float).reshape(-1, 2)
        poly = poly[np.all(np.isfinite(poly), 1)] if poly.size else poly
        lo = poly.min(0) if len(poly) else np.full(2, np.nan)
        hi = poly.max(0) if len(poly) else np.full(2, np.nan)
        self.rows.append((st.stamp_ns, np.asarray(ph.foot_force_world_N, float)[:, 2],
                          np.asarray(ph.contact_active, bool), np.asarray(ph.tau_joint_Nm, float)[self.tau_idx],
                          np.asarray(ph.com_world_m, float), lo, hi))

    def series(self) -> ReportSeries:
        st = np.array([r[0] for r in self.rows], dtype=np.int64)
        t = (st - st[0]) * 1e-9 if len(st) else np.zeros(0)
        stack = lambda k, w: np.array([r[k] for r in self.rows], float).reshape(len(self.rows), w)  # noqa: E731
        return ReportSeries(self.person_id, t, stack(1, 2), stack(2, 4).astype(bool),
                            stack(3, len(self.tau_idx)), self.tau_names, stack(4, 3), stack(5, 2),
                            stack(6, 2), self.weight_N)


class OfflineProcessor:
    """Process bags with :class:`ProcessConfig` (one instance may process several bags;
    each :meth:`process` starts from a fresh pipeline)."""

    def __init__(self, config: Optional[ProcessConfig] = None):
        self.config = config or ProcessConfig()
        if self.config.contact_estimator not in ("learned", "pipeline"):
            raise ParameterError(f"contact_estimator: expected learned | pipeline, "
                                 f"got {self.config.contact_estimator!r}")
        mf = self.config.max_frames
        try:
            ok = not isinstance(mf, bool) and operator.index(mf) >= 0
        except TypeError:
            ok = False
        if not ok:
            raise ParameterError(f"max_frames: expected an integer >= 0 (0 = all), got {mf!r}")
        self.config.pipeline.validated()

    # -- stages --------------------------------------------------------------------------
    def _contact_stage(self, summary: ProcessSummary):
        if self.config.contact_estimator == "learned":
            from ..core.contacts import LearnedContactEstimator
            try:
                est = LearnedContactEstimator()
                summary.contact_estimator = "learned (packaged CNN, as contact_node)"
                return est
            except MocapError as exc:
                summary.contact_estimator = f"pipeline geometric rule (no contact model: {exc})"
                return None
        summary.contact_estimator = "pipeline geometric rule"
        return None

    def _keypoint_stage(self):
        from ..core.keypoints.blazepose import BlazePosePipeline
        from ..core.keypoints.blazepose import PipelineConfig as KpConfig
        return BlazePosePipeline(KpConfig(landmark_model=self.config.keypoint_model,
                                          models_dir=self.config.models_dir,
                                          max_people=1, id_seed=0))

    # -- outputs -------------------------------------------------------------------------
    def _write_person(self, bag: BagWriter, st: PersonState, pipe: MocapPipeline, header_frame: str) -> None:
        """Every standard output topic of one person (as the live graph publishes them)."""
        from std_msgs.msg import String

        from ..ros_io.contacts import contact_estimate_to_msg
        from ..ros_io.physics import PersonMessageEncoder
        pid, t = st.person_id, st.stamp_ns
        body = pipe.body_for(pid)
        body_enc = self._outputs.get(pid)
        if body_enc is None or body_enc[0] is not body:  # new person, or its body rebuilt (bone lengths)
            body_enc = self._outputs[pid] = (body, PersonMessageEncoder(body, pipe.persons[pid].fitter))
            bag.write(person_topic(BODIES_PREFIX, pid, "urdf"), String(data=body.urdf()), t)
        enc = body_enc[1]
        # Stage II output, as contact_node publishes it (keypoint frame)
        bag.write(person_topic(BODIES_PREFIX, pid, "foot_contacts"), contact_estimate_to_msg(st.contacts, header_frame), t)
        for suffix, msg in enc.messages(st, self.config.world_frame, self.config.write_markers):
            bag.write(suffix if suffix == MARKERS_TOPIC else person_topic(BODIES_PREFIX, pid, suffix), msg, t)

    # -- the loop ------------------------------------------------------------------------
    def process(self, input_bag, output_bag, report_path=None, progress: bool = True,
                on_frame: Optional[Callable] = None) -> ProcessSummary:
        """Process ``input_bag`` into the new MCAP bag ``output_bag`` (must not exist: a rosbag2
        folder, or with a ``.mcap`` suffix one MCAP file, which ``ros2 bag``, Foxglove and
        :class:`~mocap_nodes.bag.io.BagReader` read as it is; it is written as the folder
        ``<output_bag>.partial`` and moved into place at the end) and,
        if ``report_path``, the HTML report. ``on_frame(index, PipelineFrame)`` is called
        per processed frame. Returns the :class:`ProcessSummary`."""
        from ..ros_io.camera_info import intrinsics_from_camera_info
        from ..ros_io.keypoints import keypoint_frame_to_msg, msg_to_keypoint_frame
        cfg = self.config
        summary = ProcessSummary(input=str(input_bag), output=str(output_bag))
        mode, topics = discover_topics(input_bag, cfg)
        summary.mode, summary.topics = mode, {k: v for k, v in topics.items() if not k.endswith("_type") and v}
        final_path = Path(output_bag)
        if final_path.suffix.lower() == ".db3":
            raise ParameterError(f"output {final_path}: the output is MCAP; name a rosbag2 folder or an .mcap file")
        single_file = final_path.suffix.lower() == ".mcap"
        if single_file and final_path.suffix != ".mcap":
            raise ParameterError(f"output {final_path}: use the lower-case suffix .mcap (rosbag2 readers recognise "
                                 "only that)")
        out_path = final_path.with_name(final_path.name + ".partial") if single_file else final_path
        if final_path.exists():
            raise ParameterError(f"output {final_path} exists: choose a new path")
        if out_path.exists():
            raise ParameterError(f"{out_path} exists (left by a run that was killed: a readable rosbag2 folder "
                                 "up to its last flush); remove it or choose a new output path")
        pipe = MocapPipeline(cfg.pipeline)
        tf_tree = self._recorded_tf(input_bag, summary) if cfg.camera_tf_world_frame else None
        contacts = self._contact_stage(summary)
        kp_stage = self._keypoint_stage() if mode == "images" else None
        self._outputs = {}
        builders: dict[str, _SeriesBuilder] = {}
        wanted = [topics["camera_info"], topics.get("keypoints") or topics.get("image")]
        reader = BagReader(input_bag, [t for t in wanted if t])
        # a copy: each frame's header goes on it, the caller's message stays as given
        fixed_info = None if cfg.camera_info is None else copy.deepcopy(cfg.camera_info)
        if fixed_info is not None and topics.get("bag_camera_info"):
            # the calibration must be of the camera the bag's pixels come from
            first = next(iter(BagReader(input_bag, [topics["bag_camera_info"]])), None)
            if first is not None and (int(first.msg.width), int(first.msg.height)) != (
                    int(fixed_info.width), int(fixed_info.height)):
                raise ParameterError(f"--camera-info is {fixed_info.width}x{fixed_info.height}, the bag's "
                                     f"{topics['bag_camera_info']} {first.msg.width}x{first.msg.height}: another "
                                     "resolution (the keypoints' pixels would be misread)")
        total = None
        try:
            import yaml
            meta = Path(input_bag) / "metadata.yaml"
            if meta.is_file():
                info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
                total = sum(t["message_count"] for t in info["topics_with_message_count"]
                            if t["topic_metadata"]["name"] == wanted[1])
        except Exception:  # noqa: BLE001 - the count is only for the progress bar
            total = None
        bar = ProgressBar(total, "mocap-process", enabled=progress)
        ts = make_typestore(msg_files=records.msg_files())
        intr: Optional[CameraIntrinsics] = None if fixed_info is None else intrinsics_from_camera_info(fixed_info)
        last_stamp: Optional[int] = None
        proc_ms: list = []
        t0 = time.perf_counter()
        try:
            with BagWriter(out_path, typestore=ts) as bag:
                try:
                    for topic, log_ns, msg in (reader if fixed_info is not None
                                               else camera_info_first(reader, topics["camera_info"])):
                        if topic == topics["camera_info"]:
                            try:
                                intr = intrinsics_from_camera_info(msg)
                            except MocapError as exc:
                                intr = None  # as the nodes: not the previous one either
                                summary.skip("bad camera_info", exc)
                                continue
                            bag.write(topic, msg, log_ns)
                            continue
                        if cfg.max_frames and summary.frames_processed >= cfg.max_frames:
                            break
                        summary.frames_in += 1
                        bar.update(summary.frames_in)
                        stamp = stamp_to_ns(msg.header.stamp)
                        if intr is None:
                            summary.skip("no camera_info yet")
                            continue
                        if stamp < 0:  # before 1970: no valid stamp (and no valid output message)
                            summary.skip("negative stamp")
                            continue
                        if last_stamp is not None and stamp <= last_stamp:
                            summary.skip("stamp not increasing")
                            continue
                        if fixed_info is not None:  # the given calibration, stamped like the frame
                            fixed_info.header = msg.header
                            bag.write("/camera/camera_info", fixed_info, log_ns)
                        tf = time.perf_counter()
                        try:
                            if mode == "keypoints":
                                frame: KeypointFrame = msg_to_keypoint_frame(
                                    msg, on_bad_person=lambda code, exc: summary.skip("person left out: bad keypoints", exc))
                            else:
                                rgb = self._decode_image(msg, topics["image_type"])
                                if intr.size_differs(rgb.shape[1], rgb.shape[0]):
                                    # intrinsics of another resolution would give wrong metric poses
                                    summary.skip("camera_info size differs from the image",
                                                 f"camera_info {intr.width} x {intr.height} px"
                                                 + (" (--camera-info file)" if fixed_info is not None else "")
                                                 + f", image {rgb.shape[1]} x {rgb.shape[0]} px")
                                    continue
                                frame = kp_stage.process(rgb, stamp, msg.header.frame_id, intr)
                            T_world_cam = None
                            if tf_tree is not None:
                                try:
                                    T_world_cam = tf_tree.lookup(cfg.camera_tf_world_frame, frame.frame_id, stamp)
                                except TransformUnavailable:
                                    summary.skip("no camera transform in the recorded TF")
                                    continue
                            est = {}
                            if contacts is not None and frame.persons:
                                for p in frame.persons:
                                    p.validate()
                                pose = T_world_cam if T_world_cam is not None else pipe.T_world_cam  # its roll
                                est = {e.person_id: e for e in contacts.update_frame(stamp, frame.persons, intr,
                                                                                     pose)}
                            out = pipe.process(frame, intr, est, T_world_cam=T_world_cam)
                        except MocapError as exc:
                            summary.skip(f"rejected frame ({type(exc).__name__})", exc)
                            continue
                        with sigint_deferred():  # a frame's outputs are written whole (Ctrl-C)
                            proc_ms.append((time.perf_counter() - tf) * 1e3)
                            last_stamp = stamp
                            summary.frames_processed += 1
                            bag.write(topics.get("keypoints", "/mocap/keypoints"),
                                      msg if mode == "keypoints" else keypoint_frame_to_msg(frame, msg.header), log_ns)
                            person_records = []
                            for st in out.persons:
                                summary.person_frames += 1
                                if st.physics.fallback is not None:
                                    key = f"{st.physics.fallback}: {st.physics.solver_status}"
                                    summary.physics_fallbacks[key] = summary.physics_fallbacks.get(key, 0) + 1
                                body = pipe.body_for(st.person_id)
                                names = pipe.persons[st.person_id].physics.joint_names
                                if st.person_id not in builders:
                                    builders[st.person_id] = _SeriesBuilder(st.person_id, names, body.total_mass * 9.81)
                                builders[st.person_id].add(st)
                                if cfg.write_standard_topics:
                                    self._write_person(bag, st, pipe, frame.frame_id)
                                if cfg.write_records:
                                    person_records.append(records.person_frame(ts, st, names, body.total_mass,
                                                                               cfg.world_frame))
                            if cfg.write_records:
                                bag.write(FRAMES_TOPIC, records.mocap_frame(ts, stamp, frame.frame_id,
                                                                            summary.frames_in - 1, proc_ms[-1],
                                                                            person_records), log_ns)
                        if on_frame is not None:
                            on_frame(summary.frames_in - 1, out)
                except KeyboardInterrupt:  # Ctrl-C: keep what was processed, say so
                    summary.interrupted = True
                summary.written = dict(bag.counts)
        finally:
            if single_file:  # the one MCAP file of the folder becomes the output (also after an
                _single_mcap_into_place(out_path, final_path)  # error: readable to its last flush)
        bar.close()
        summary.wall_s = time.perf_counter() - t0
        summary.frames_per_s = summary.frames_processed / summary.wall_s if summary.wall_s > 0 else math.nan
        summary.processing_ms_mean = float(np.mean(proc_ms)) if proc_ms else math.nan
        summary.persons = sorted(builders)
        summary.pipeline_counters = dict(pipe.counters)
        summary.camera_pose = self.config.camera_pose_text
        if cfg.pipeline.ground_mode == "auto":  # whether the estimate ever replaced the guess
            n = int(pipe.counters.get("ground_updates", 0))
            summary.camera_pose += (f"; the floor estimate was adopted {n} time{'s' * (n != 1)}" if n else
                                    "; the floor estimate was never adopted (not confident enough): the initial "
                                    "guess throughout")
        summary.bag = reader.summary.as_dict()
        self.series = [b.series() for b in builders.values()]
        if report_path:
            summary.report = str(report_path)
            write_html_report(report_path, self.series, f"mocap-process: {Path(input_bag).name}",
                              summary=report_summary(summary))
        return summary

    def _recorded_tf(self, input_bag, summary: ProcessSummary):
        """The bag's ``/tf`` and ``/tf_static`` as a :class:`TransformTree` (read once, before
        the frames); ParameterError when it has none or the pipeline's ground mode is not
        "transform"."""
        from ..core.tf_tree import TransformTree
        from ..ros_io.tf import add_tf_message
        if self.config.pipeline.ground_mode != "transform":
            raise ParameterError("camera_tf_world_frame needs the pipeline's ground_mode 'transform' (the initial "
                                 f"camera pose), not {self.config.pipeline.ground_mode!r}")
        tree = TransformTree()
        n = 0
        for topic, _, msg in BagReader(input_bag, ["/tf", "/tf_static"], rosbags_fallback=True):
            try:
                n += add_tf_message(tree, msg, static=topic == "/tf_static")
            except MocapError:
                summary.skip("bad TF message")
        if not n:
            raise ParameterError(f"{input_bag}: no /tf or /tf_static transforms: the camera pose from TF "
                                 f"({self.config.camera_tf_world_frame} <- camera) needs them")
        if self.config.camera_tf_world_frame.lstrip("/") not in tree.frames:
            raise ParameterError(f"camera_tf_world_frame {self.config.camera_tf_world_frame!r} is not in the "
                                 f"recorded TF (frames: {sorted(tree.frames)})")
        return tree

    @staticmethod
    def _decode_image(msg, msgtype: str) -> np.ndarray:
        """The (H, W, 3) uint8 RGB image of an Image / CompressedImage message."""
        from ..core.keypoints.image import decode_compressed, decode_raw
        if msgtype == TYPE_COMPRESSED:
            return decode_compressed(msg.format, msg.data)
        return decode_raw(msg.encoding, msg.width, msg.height, msg.step, msg.data, msg.is_bigendian)


def report_summary(s: ProcessSummary) -> dict:
    """The rows of the report's processing table."""
    rows = {"input": s.input, "mode": s.mode, "frames in": s.frames_in,
            "frames processed": s.frames_processed, "person-frames": s.person_frames,
            "frames/s (whole loop incl. I/O)": s.frames_per_s,
            "pipeline ms per frame (mean)": s.processing_ms_mean,
            "contact estimator": s.contact_estimator, "camera pose": s.camera_pose or "-",
            "skipped frames": s.skipped or "none",
            "physics fallbacks (person-frames without simulation)": s.physics_fallbacks or "none",
            "pipeline counters": s.pipeline_counters}
    b = s.bag
    for k in ("skipped_corrupt", "skipped_unknown_type", "nonmonotonic_log", "nonmonotonic_header"):
        if b.get(k):
            rows[f"bag: {k}"] = b[k]
    if b.get("errors"):
        rows["bag: storage errors"] = "; ".join(b["errors"])
    if s.interrupted:
        rows["INTERRUPTED"] = "stopped by Ctrl-C: only the frames up to then are in the output"
    return rows
