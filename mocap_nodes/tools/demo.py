"""The demo (`make demo`, the README's first command): a scenario bag replayed through the
node graph over real DDS, end to end.

1. The default input is ``bench/data/bags/demo_stand_sway`` (5 s of a MuJoCo standing-sway
   scenario seen by a frontal camera through the monocular error model: keypoint clouds +
   camera_info, with its ground truth ``.gt.npz``); it is generated (~10 s) if missing.
2. ``contact_node`` and ``physics_node`` run in this process, each spun by its own
   single-threaded executor thread (:mod:`mocap_nodes.bringup`, real rclpy / Fast DDS, ``use_sim_time``); the bag is replayed
   at real speed with ``/clock`` (:class:`mocap_nodes.bag.player.BagPlayer`). The physics
   node is given the subject's height/mass and the camera pose of the ground truth (as
   every benchmark method knows the camera; see docs/bringup.md).
3. Every output topic is recorded into ``<out>/graph_output`` (MCAP); per-topic rates are
   printed; ``<out>/report.html`` plots GRF, torques, contacts and CoM vs base of support
   from the recorded topics; the accuracy of those outputs against the ground truth is
   printed and written to ``<out>/accuracy.json``.

The keypoint stage (images -> keypoints) is not part of this demo because the default bag
holds keypoints; the ``e2e`` benchmark runs it on images.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

from .cli import ToolParser

REPO = Path(__file__).resolve().parents[2]
DEFAULT_BAG = REPO / "bench" / "data" / "bags" / "demo_stand_sway"
NOT_IN_DEMO = ("keypoints from images (default bag holds keypoints; see `make bench-e2e`)",
               "scene contacts", "mass cues")


def _bench(module: str):
    """``bench.<module>`` of the source checkout: the demo's generator and ground truth live in
    the repository's ``bench/`` (not an installed package), so its root goes on ``sys.path``
    when the tool runs as the ``mocap-demo`` executable from anywhere."""
    import importlib
    if (REPO / "bench" / "__init__.py").is_file() and str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    return importlib.import_module(f"bench.{module}")


def ensure_demo_bag(bag: Path) -> float:
    """Generate the default demo bag with ``bench.bags`` if it is missing; returns the seconds
    spent (0 when it existed). Other bags must exist."""
    if (bag / "metadata.yaml").is_file():
        return 0.0
    if bag.resolve() != DEFAULT_BAG.resolve():
        if bag.exists():
            raise FileNotFoundError(f"bag {bag}: no metadata.yaml there (not a rosbag2 folder)")
        raise FileNotFoundError(f"bag {bag} does not exist")
    t0 = time.perf_counter()
    try:
        bench_bags = _bench("bags")
    except ImportError as exc:
        raise FileNotFoundError(f"{bag} is missing and the generator (bench/, a source checkout) is not "
                                f"importable: {exc}") from exc
    print(f"generating the demo bag {bag} (MuJoCo scenario + monocular error model) ...", flush=True)
    rc = bench_bags.main(["--demo-only", "--out", str(bag.parent)])
    if rc != 0 or not (bag / "metadata.yaml").is_file():
        from ..bag.io import BagError
        raise BagError(f"bench.bags could not write {bag} (exit {rc})")
    return time.perf_counter() - t0


def graph_specs(gt: dict):
    """contact_node + physics_node with sim time, replay queues (no frame dropped while the
    one-process graph is briefly slower than real time), the subject and the known camera pose."""
    import numpy as np

    from ..launch_config import node_specs, parse_launch_args
    args = parse_launch_args({"use_sim_time": "true", "replay": "true", "nodes": "contact_node,physics_node",
                              "height_m": str(gt["height_m"]), "mass_kg": str(gt["mass_kg"]),
                              "camera_info": "/camera/camera_info"})
    specs = node_specs(args)
    T_world_cam = np.linalg.inv(np.asarray(gt["camera_T_cam_world"], float))
    for s in specs:
        if s.name == "physics_node":
            s.parameters.update({"ground_mode": "transform",
                                 "T_world_cam": [float(x) for x in T_world_cam.ravel()]})
    return specs


def run_graph(bag: Path, gt: dict, out_bag: Path, rate: float = 1.0, drain_s: float = 1.5) -> dict:
    """Replay ``bag`` through the in-process graph, recording every output into ``out_bag``."""
    import rclpy

    from ..bag.io import BagWriter
    from ..bag.player import BagPlayer
    from ..bringup import Bringup, TopicMonitor
    if out_bag.exists():
        shutil.rmtree(out_bag)
    t0 = time.perf_counter()
    with BagWriter(out_bag) as writer, Bringup(graph_specs(gt)) as graph:
        mon = graph.add(TopicMonitor(context=graph.context, prefixes=("/humans/bodies/", "/mocap/"),
                                     writer=writer, use_sim_time=True))
        pnode = graph.add(rclpy.create_node("mocap_demo_player", context=graph.context))
        player = BagPlayer(pnode, str(bag), rate=rate, start_delay_s=2.0)
        t_setup = time.perf_counter() - t0
        player.start()
        while not player.join(0.1):
            pass
        mon.wait_quiet(drain_s, 30.0)  # the last frames are still in the nodes: until the outputs stop
        mon.detach_writer()
        stats = mon.stats()
        diag = {name: dict(getattr(node, "counters", {})) for name, node in graph.nodes.items()
                if name in ("contact_node", "physics_node")}
        pipe = getattr(graph.nodes.get("physics_node"), "pipeline", None)
        if pipe is not None:  # e.g. frames waiting for the contact node's first estimate
            diag["physics_node pipeline"] = dict(pipe.counters)
        pstats = player.stats
    return {"topics": stats, "setup_s": t_setup, "bag_span_s": pstats.bag_span_s,
            "played": dict(pstats.published), "node_counters": diag,
            "wall_s": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    ap = ToolParser(prog="mocap-demo", description=(
        "The demo: a scenario bag (keypoints + camera_info, with its ground truth) replayed through "
        "contact_node and physics_node over real DDS; outputs recorded, rates, a report and the accuracy printed."))
    ap.add_argument("--bag", default=str(DEFAULT_BAG), help="scenario bag with <bag>.gt.npz (default: the demo bag)")
    ap.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    ap.add_argument("--rate", type=float, default=1.0, help="replay speed (default 1.0 = real time)")
    args = ap.parse_args(argv)
    from ..core.errors import MocapError
    try:
        return _run(args)
    except (MocapError, OSError, ValueError, KeyError) as exc:  # a bad bag, ground truth or output folder
        print(f"mocap-demo: error: {exc}", file=sys.stderr)
        return 2


def _run(args) -> int:
    t0 = time.perf_counter()
    from ..core.errors import ParameterError
    if not (math.isfinite(args.rate) and 0 < args.rate <= 10):
        raise ParameterError(f"--rate: expected a replay speed in (0, 10] (as fast as possible, the nodes' input "
                             f"queues would overflow and lose frames), got {args.rate}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"--out {out}: is a file; expected an output folder")
    bag = Path(args.bag)
    graph_out = (out / "graph_output").resolve()
    if bag.resolve() == graph_out or graph_out in bag.resolve().parents:
        raise ParameterError(f"--bag {bag} is inside the output {graph_out}, which the demo replaces; "
                             "choose another --out")
    gen_s = ensure_demo_bag(bag)
    try:
        load_ground_truth = _bench("bags").load_ground_truth
    except ImportError:
        print("mocap-demo: error: the ground-truth loader (bench/) is not importable", file=sys.stderr)
        return 2
    gt = load_ground_truth(bag)
    out.mkdir(parents=True, exist_ok=True)
    from ..core.body_model import build_body
    body = build_body(float(gt["height_m"]), float(gt["mass_kg"]), str(gt["person_id"]))
    print(f"input: {bag} ({gt['scenario']}, subject {gt['subject']}: {gt['height_m']:.2f} m, "
          f"{gt['mass_kg']:.0f} kg, person {gt['person_id']}, {len(gt['stamps_ns'])} frames at "
          f"{gt['fps']:.0f} fps, camera {gt['camera_name']})" + (f"; generated in {gen_s:.1f} s" if gen_s else ""))
    print(f"body model: {body.nq - 7} joints + free flyer, {body.total_mass:.1f} kg; graph over DDS "
          f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}): contact_node, physics_node; replay at x{args.rate}")

    res = run_graph(bag, gt, out / "graph_output", rate=args.rate)
    span = res["bag_span_s"] or float("nan")
    print(f"replayed {span:.2f} s of bag (setup {res['setup_s']:.1f} s); per-topic output:")
    for topic, s in sorted(res["topics"].items()):
        print(f"  {topic:<52s} {s.count:5d} msgs  {s.count / span if span == span else float('nan'):5.1f} /s of bag time"
              f"  ({s.msgtype.split('/')[-1]})")
    from .bringup import print_counters, warn_lost_frames
    print_counters(res["node_counters"])
    warn_lost_frames(res["topics"], res["played"], res["node_counters"])  # e.g. a --rate faster than the graph

    from ..offline.readback import accuracy_against_ground_truth, load_person_outputs, persons_in_bag, report_series
    from ..offline.report import write_html_report
    pids = persons_in_bag(out / "graph_output")
    if str(gt["person_id"]) not in pids:
        print(f"mocap-demo: no joint_states of person {gt['person_id']} came out of the graph "
              f"(persons seen: {pids or 'none'})", file=sys.stderr)
        return 1
    po = load_person_outputs(out / "graph_output", str(gt["person_id"]))
    acc = accuracy_against_ground_truth(po, gt)
    summary = {"input bag": str(bag), "graph": "contact_node + physics_node, one process, real DDS",
               "bag time [s]": span, "frames in": len(gt["stamps_ns"]),
               "joint_states received": po.counts.get("joint_states", 0)}
    series = [report_series(po, body.total_mass * 9.81)]
    report = write_html_report(out / "report.html", series, f"mocap demo: {bag.name} through the graph",
                               summary=summary, accuracy=acc)
    (out / "accuracy.json").write_text(json.dumps(acc, indent=2))
    print(f"accuracy of the graph outputs against the ground truth ({acc['matched_frames']}/{acc['gt_frames']} frames):")
    labels = {"pa_mpjpe_mm": ("PA-MPJPE", "mm"), "joint_angle_mae_deg": ("joint angle MAE", "deg"),
              "grf_rmse_vertical_pct_bw": ("GRF RMSE vertical per foot", "% BW"),
              "grf_rmse_total_pct_bw": ("GRF RMSE total per foot", "% BW"),
              "joint_torque_rmse_Nm": ("joint torque RMSE", "N m"),
              "root_residual_pct_bw": ("root residual force (published)", "% BW"), "contact_f1": ("contact F1", "")}
    for k, (lab, unit) in labels.items():
        v = acc.get(k)
        print(f"  {lab:<32s} " + ("n/a" if v is None else f"{v:.3g} {unit}"))
    print(f"wrote {out / 'graph_output'} (MCAP), {report}, {out / 'accuracy.json'}")
    print("not in the demo: " + "; ".join(NOT_IN_DEMO))
    print(f"demo finished in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
