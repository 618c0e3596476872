"""Scenario bags: a ground-truth record seen through the monocular error model, as rosbag2.

One bag = record x camera placement x error seed. It carries exactly what the live
pipeline carries (so downstream nodes and offline processing replay it unchanged):

========================== ============================ ===================================
topic                      type                         content
========================== ============================ ===================================
``/camera/camera_info``    sensor_msgs/msg/CameraInfo   every frame; frame_id
                                                        ``camera_optical``; K, P, no
                                                        distortion (``plumb_bob``, D = 0)
``/mocap/keypoints``       sensor_msgs/msg/PointCloud2  the keypoint wire format
                                                        (``mocap_nodes.ros_io.keypoints``);
                                                        x, y, z = hip-centred 3D + the naive
                                                        reprojection-LS root (NaN if none)
``/humans/bodies/tracked`` std_msgs/msg/String          tracked ids, space separated (as
                                                        ``keypoint_node``)
``/mocap/object_pose``     geometry_msgs/msg/PoseStamped records with a hand-held object
                                                        (``lift_and_hold``) only: its position
                                                        in ``mocap_world`` with the mass
                                                        benchmark's tracker noise
                                                        (``bench.mass.OBJECT_NOISE``, seed =
                                                        error seed + 1), what ``mass_cue_node``
                                                        reads (``object_source: pose``)
========================== ============================ ===================================

Stamps (header and log time) = :data:`EPOCH_NS` + the record's ``t_s``. The ground truth
goes beside the bag folder as ``<bag>.gt.npz`` (:func:`load_ground_truth`): every array /
scalar / string of the record, the cameras (``camera_K``, ``camera_T_cam_world``, the same
for every placement as ``cam_<name>_*``), the error-model parameters (``error_model_json``)
and seed, the exact and the noisy observation (``obs_*``) and the stamps.

CLI: ``python -m bench.bags`` writes the demo bag ``bench/data/bags/demo_stand_sway`` and one
bag per ``bench.sim`` scenario x subject (frontal camera, error seed 0); see ``--help``.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Optional

import numpy as np
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header, String

from mocap_nodes.bag.io import BagWriter
from mocap_nodes.core.errors import MocapError, ParameterError
from mocap_nodes.core.ids import is_valid_id
from mocap_nodes.ros_io.keypoints import DEFAULT_TOPIC, keypoint_frame_to_msg
from mocap_nodes.ros_io.stamps import ns_to_stamp

from .monocular import (Camera, CameraRig, MonocularErrorModel, MonocularObservation, check_record,
                        error_seed_for)
from .scenarios import SIM_CACHE_DIR, naive_world

__all__ = ["EPOCH_NS", "TOPICS", "DEFAULT_OUT_DIR", "ScenarioBag", "stamps_ns", "camera_info_msg",
           "gt_path_of", "write_scenario_bag", "load_ground_truth", "main"]

EPOCH_NS = 1_767_225_600 * 1_000_000_000
"""Stamp of record time 0: 2026-01-01T00:00:00Z [ns] (any fixed epoch > 0 works)."""

TOPICS = {"camera_info": "/camera/camera_info", "keypoints": DEFAULT_TOPIC,
          "tracked": "/humans/bodies/tracked", "object_pose": "/mocap/object_pose"}
WORLD_FRAME = "mocap_world"  #: frame of the object pose (the physics node's default world frame)
DEFAULT_OUT_DIR = Path(__file__).resolve().parent / "data" / "bags"


@dataclass(frozen=True)
class ScenarioBag:
    """Paths and size of a written scenario bag."""
    bag_path: Path   #: rosbag2 folder
    gt_path: Path    #: ``<bag>.gt.npz``
    num_frames: int
    camera: str


def stamps_ns(t_s) -> np.ndarray:
    """(T,) int64 stamps [ns] of record times ``t_s`` [s]: ``EPOCH_NS + round(t_s * 1e9)``."""
    t = np.asarray(t_s, dtype=float)
    return EPOCH_NS + np.round(t * 1e9).astype(np.int64)


def camera_info_msg(camera: Camera, stamp_ns: int) -> CameraInfo:
    """``sensor_msgs/CameraInfo`` of a rectified pinhole camera (D = 0, R = I, P = [K | 0])."""
    K = camera.K
    P = np.zeros((3, 4))
    P[:, :3] = K
    return CameraInfo(header=Header(stamp=ns_to_stamp(stamp_ns), frame_id=camera.frame_id),
                      height=int(camera.intrinsics.height), width=int(camera.intrinsics.width),
                      distortion_model="plumb_bob", d=[0.0] * 5, k=K.ravel().tolist(),
                      r=np.eye(3).ravel().tolist(), p=P.ravel().tolist())


def gt_path_of(bag_path) -> Path:
    """``<bag>.gt.npz`` beside the bag folder."""
    p = Path(bag_path)
    return p.with_name(p.name + ".gt.npz")


def _npz_value(v):
    """Record value -> something ``np.savez`` stores without pickling, or None to skip."""
    if v is None:
        return None
    if isinstance(v, (str, bool, int, float, np.generic)):
        return np.asarray(v)
    a = np.asarray(v)
    return None if a.dtype == object else a


def _gt_arrays(record: Mapping, rig: CameraRig, camera: Camera, obs: MonocularObservation,
               model: MonocularErrorModel, seed: int, stamps: np.ndarray, xyz_cam: np.ndarray) -> dict:
    out: dict = {}
    skipped = []
    for k, v in record.items():
        a = _npz_value(v)
        if a is None:
            skipped.append(k)
        else:
            out[k] = a
    out.update({
        "camera_name": np.asarray(camera.name), "camera_frame_id": np.asarray(camera.frame_id),
        "camera_K": camera.K, "camera_T_cam_world": camera.T_cam_world,
        "camera_width": np.asarray(camera.intrinsics.width),
        "camera_height": np.asarray(camera.intrinsics.height),
        "camera_names_json": np.asarray(json.dumps(sorted(rig.cameras))),
        "error_model_json": np.asarray(model.to_json()), "error_seed": np.asarray(int(seed)),
        "epoch_ns": np.asarray(EPOCH_NS, dtype=np.int64), "stamps_ns": stamps,
        "topics_json": np.asarray(json.dumps(TOPICS, sort_keys=True)),
        "obs_uv_px": obs.uv_px, "obs_confidence": obs.confidence,
        "obs_xyz_rel_cam_m": obs.xyz_rel_cam_m, "obs_xyz_cam_m": xyz_cam,
        "obs_uv_gt_px": obs.uv_gt_px, "obs_xyz_rel_cam_gt_m": obs.xyz_rel_cam_gt_m,
        "obs_sigma_uv_px": obs.sigma_uv_px, "obs_dropped": obs.dropped,
        "obs_occluded": obs.occluded, "obs_outside": obs.outside,
        "obs_scale": np.asarray(obs.scale), "obs_lean_rad": obs.lean_rad,
        "obs_bursts_json": np.asarray(json.dumps([b.__dict__ for b in obs.bursts])),
        "gt_skipped_keys_json": np.asarray(json.dumps(skipped)),
    })
    for name, cam in rig.cameras.items():
        out[f"cam_{name}_K"] = cam.K
        out[f"cam_{name}_T_cam_world"] = cam.T_cam_world
    return out


def write_scenario_bag(record: Mapping, bag_path, camera: str = "frontal",
                       model: Optional[MonocularErrorModel] = None, error_seed: int = 0,
                       rig: Optional[CameraRig] = None, storage: str = "mcap",
                       overwrite: bool = False) -> ScenarioBag:
    """Write ``record`` seen by ``rig[camera]`` through ``model`` (seed ``error_seed``) as
    a rosbag2 folder ``bag_path`` plus ``<bag_path>.gt.npz``.

    ``rig`` default :meth:`CameraRig.for_record`; ``model`` default
    :class:`MonocularErrorModel` (). ``overwrite`` replaces an existing bag folder (only one
    with a ``metadata.yaml``, i.e. a rosbag2 folder) and its npz; otherwise an existing
    path is a :class:`ParameterError`. The person id is the record's ``person_id`` (must be
    a 5-letter REP-155 id).
    """
    check_record(record)
    bag_path = Path(bag_path)
    gt_path = gt_path_of(bag_path)
    if bag_path.exists():
        if not overwrite:
            raise ParameterError(f"bag {bag_path} exists; pass overwrite=True to replace it")
        if not (bag_path / "metadata.yaml").is_file():
            raise ParameterError(f"{bag_path} exists and is not a rosbag2 folder: not replacing it")
        shutil.rmtree(bag_path)
    pid = str(record.get("person_id", ""))
    if not is_valid_id(pid):
        raise ParameterError(f"record['person_id']: expected 5 lowercase letters, got {pid!r}")
    rig = CameraRig.for_record(record) if rig is None else rig
    model = MonocularErrorModel() if model is None else model
    cam = rig[camera]
    obs = model.apply(record, cam, error_seed)
    placement = naive_world(obs, cam)
    xyz_cam = obs.xyz_rel_cam_m + placement.root_cam_m[:, None, :]  # NaN rows: no root
    stamps = stamps_ns(obs.t_s)
    frames = obs.keypoint_frames(stamps, cam.frame_id, xyz_cam, pid)
    objects = _object_poses(record, cam, error_seed, stamps)
    bag_path.parent.mkdir(parents=True, exist_ok=True)
    with BagWriter(bag_path, storage=storage) as bag:
        for st, frame in zip(stamps, frames):
            st = int(st)
            bag.write(TOPICS["camera_info"], camera_info_msg(cam, st), st)
            bag.write(TOPICS["keypoints"], keypoint_frame_to_msg(frame), st)
            bag.write(TOPICS["tracked"], String(data=" ".join(p.person_id for p in frame.persons)), st)
            if objects is not None:
                bag.write(TOPICS["object_pose"], objects[st], st)
    tmp = gt_path.with_name(gt_path.name + ".tmp.npz")
    np.savez_compressed(tmp, **_gt_arrays(record, rig, cam, obs, model, error_seed, stamps, xyz_cam))
    tmp.replace(gt_path)
    return ScenarioBag(bag_path, gt_path, obs.num_frames, camera)


def _object_poses(record: Mapping, cam: Camera, error_seed: int, stamps: np.ndarray) -> Optional[dict]:
    """{stamp: PoseStamped} of the record's hand-held object as a tracker sees it (the mass
    benchmark's observation model), or None for a record without an object."""
    m = record.get("object_mass_kg")
    if m is None or not np.isfinite(float(m)) or float(m) <= 0.0 or "object_pos_world" not in record:
        return None
    from geometry_msgs.msg import PoseStamped

    from .mass import _object_observation
    pos = _object_observation(record, cam, error_seed + 1)
    quat = np.asarray(record.get("object_quat_wxyz", np.tile([1.0, 0, 0, 0], (len(pos), 1))), float)
    out = {}
    for k, st in enumerate(stamps):
        msg = PoseStamped(header=Header(stamp=ns_to_stamp(int(st)), frame_id=WORLD_FRAME))
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pos[k])
        msg.pose.orientation.w, msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z = (
            float(v) for v in quat[k])
        out[int(st)] = msg
    return out


def load_ground_truth(bag_or_npz) -> dict:
    """Load ``<bag>.gt.npz`` (given the bag folder or the npz path): 0-d arrays become
    Python scalars / strings, ``*_json`` entries are decoded into ``<name>`` without the
    suffix (e.g. ``error_model``, ``obs_bursts``)."""
    p = Path(bag_or_npz)
    if not p.name.endswith(".gt.npz"):
        p = gt_path_of(p)
    if not p.is_file():
        raise ParameterError(f"ground truth {p} does not exist")
    out = {}
    with np.load(p, allow_pickle=False) as z:
        for k in z.files:
            a = z[k]
            out[k] = a.item() if a.ndim == 0 else a
    for k in [k for k in out if k.endswith("_json")]:
        out[k[:-5]] = json.loads(out[k])
    return out


# ----------------------------------------------------------------------------- CLI
DEMO_NAME = "demo_stand_sway"
DEMO_ARGS = {"scenario": "stand_sway", "subject": "small", "duration_s": 5.0}


def main(argv: Optional[list] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.bags", description=(
        "Write scenario bags (MCAP) + ground truth npz from bench.sim records through the "
        "monocular error model."))
    ap.add_argument("--out", default=str(DEFAULT_OUT_DIR), help="output folder [%(default)s]")
    ap.add_argument("--scenarios", nargs="*", default=None, help="scenarios (default: all of bench.sim)")
    ap.add_argument("--subjects", nargs="*", default=None, help="subjects (default: all of bench.sim)")
    ap.add_argument("--camera", default="frontal", help="input camera placement [%(default)s]")
    ap.add_argument("--error-seed", type=int, default=0, help=(
        "base error-model seed; each bag uses error_seed_for(<bag name>, base) like the "
        "scenarios benchmark [%(default)s]"))
    ap.add_argument("--sim-seed", type=int, default=0, help="bench.sim seed [%(default)s]")
    ap.add_argument("--storage", default="mcap", choices=("mcap", "sqlite3"))
    ap.add_argument("--demo-only", action="store_true", help=f"only the demo bag {DEMO_NAME}")
    ap.add_argument("--no-demo", action="store_true", help="skip the demo bag")
    args = ap.parse_args(argv)
    from bench import sim

    out = Path(args.out)
    jobs = []
    if not args.no_demo:
        jobs.append((DEMO_NAME, DEMO_ARGS["scenario"], DEMO_ARGS["subject"], DEMO_ARGS["duration_s"]))
    if not args.demo_only:
        for sc in (args.scenarios or list(sim.SCENARIOS)):
            for su in (args.subjects or list(sim.SUBJECTS)):
                name = f"{sc}__{su}" + ("" if args.camera == "frontal" else f"__{args.camera}")
                jobs.append((name, sc, su, None))
    t_all = time.perf_counter()
    failed: list = []
    for name, sc, su, dur in jobs:
        t0 = time.perf_counter()
        record = sim.load(sim.generate_to_file(sc, su, args.sim_seed, dur,
                                                out_dir=str(SIM_CACHE_DIR)))
        try:
            res = write_scenario_bag(record, out / name, args.camera,
                                     error_seed=error_seed_for(name, args.error_seed),
                                     storage=args.storage, overwrite=True)
        except MocapError as exc:
            failed.append(name)
            print(f"bench.bags: SKIPPED {name}: {exc} (record notes: {record.get('notes', '')})",
                  file=sys.stderr)
            continue
        print(f"bench.bags: {res.bag_path} ({res.num_frames} frames, camera {res.camera}, "
              f"generated in {time.perf_counter() - t0:.1f} s) + {res.gt_path.name}", file=sys.stderr)
    print(f"bench.bags: {len(jobs) - len(failed)} bag(s) in {time.perf_counter() - t_all:.1f} s"
          + (f", {len(failed)} skipped: {' '.join(failed)}" if failed else ""), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
