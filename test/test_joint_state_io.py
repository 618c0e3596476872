"""JointState codec and a JointState exchange over real rclpy/DDS (the demo's exchange)."""
from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from mocap_nodes.core.body_model import build_body
from mocap_nodes.core.errors import InputShapeError
from mocap_nodes.ros_io.joint_state import JointStateCodec
from mocap_nodes.ros_io.stamps import ns_to_stamp, stamp_to_ns


@pytest.fixture(scope="module")
def body():
    return build_body(1.75, 72.0, "abcde")


def test_round_trip(body):
    codec = JointStateCodec(body)
    rng = np.random.default_rng(3)
    q = body.neutral_q()
    q[7:] = rng.uniform(-0.5, 0.5, body.nq - 7)
    v = rng.normal(size=body.nv)
    tau = rng.normal(size=body.nv - 6)
    msg = codec.to_msg(1_700_000_000_123_456_789, q, v, tau, "body_abcde")
    assert stamp_to_ns(msg.header.stamp) == 1_700_000_000_123_456_789
    assert msg.name[0].endswith("_abcde") and len(msg.name) == 35
    # shuffle the joint order: decoding must match by name
    perm = rng.permutation(len(msg.name))
    shuffled = JointState(name=[msg.name[i] for i in perm], position=[msg.position[i] for i in perm],
                          velocity=[msg.velocity[i] for i in perm], effort=[msg.effort[i] for i in perm])
    q2, v2, tau2 = codec.from_msg(shuffled, q_root=q[:7])
    np.testing.assert_allclose(q2, q)
    np.testing.assert_allclose(v2[6:], v[6:])
    np.testing.assert_allclose(tau2, tau)


def test_each_joint_gets_its_own_position_velocity_and_torque(body):
    """Every array of the message is in the name order: with q, v and tau carrying the same
    value per joint (tau in pinocchio's velocity order, tau[6:] of the dynamics), a joint's
    position, velocity and effort agree (before 2026-12-21 the effort went out in
    pinocchio's order under the names' order: 22 of 35 torques under another joint's name),
    and each name's value is pinocchio's for that joint."""
    model, _ = body.pinocchio
    codec = JointStateCodec(body)
    q = body.neutral_q()
    v = np.zeros(body.nv)
    for j in range(2, model.njoints):  # the 35 one-DoF joints after the free flyer
        val = 0.01 * j
        q[model.idx_qs[j]], v[model.idx_vs[j]] = val, val
    msg = codec.to_msg(0, q, v, v[6:].copy())
    np.testing.assert_allclose(msg.effort, msg.velocity)
    np.testing.assert_allclose(msg.position, msg.velocity)
    for name, e in zip(msg.name, msg.effort):
        assert e == pytest.approx(0.01 * model.getJointId(name))


def test_stamp_conversion_edges():
    for ns in (0, 1, 999_999_999, 1_000_000_000, 12_345_678_901_234):
        assert stamp_to_ns(ns_to_stamp(ns)) == ns


def test_bad_inputs(body):
    codec = JointStateCodec(body)
    with pytest.raises(InputShapeError, match="expected shape"):
        codec.to_msg(0, np.zeros(5))
    with pytest.raises(InputShapeError):
        codec.to_msg(0, body.neutral_q(), v=np.zeros(3))
    with pytest.raises(InputShapeError):
        codec.from_msg(JointState(name=["nope"], position=[0.0]))
    msg = codec.to_msg(0, body.neutral_q())
    msg.position = msg.position[:-1]
    with pytest.raises(InputShapeError):
        codec.from_msg(msg)


def test_demo_runs_the_graph_end_to_end(tmp_path, capsys):
    """The demo replays the scenario bag through contact_node + physics_node over DDS and
    scores the recorded outputs against the ground truth."""
    import json

    from mocap_nodes.offline.readback import load_person_outputs
    from mocap_nodes.tools.demo import main
    # half speed: the cores are shared with other work, the physics node drops frames it
    # cannot keep up with (latest-frame queue) - the test checks the plumbing, not the speed
    assert main(["--out", str(tmp_path), "--rate", "0.5"]) == 0
    out = capsys.readouterr().out
    assert "/humans/bodies/simsm/joint_states" in out and "accuracy of the graph outputs" in out
    acc = json.loads((tmp_path / "accuracy.json").read_text())
    assert acc["matched_frames"] >= 0.5 * acc["gt_frames"], acc
    assert acc["pa_mpjpe_mm"] is not None and 0 < acc["pa_mpjpe_mm"] < 150, acc
    assert acc["grf_rmse_vertical_pct_bw"] is not None and acc["root_residual_pct_bw"] is not None
    assert acc["joint_torque_rmse_Nm"] is not None and 0 < acc["joint_torque_rmse_Nm"] < 100, acc
    po = load_person_outputs(tmp_path / "graph_output", "simsm")
    assert po.counts["joint_states"] == acc["matched_frames"] and len(po.joint_names) == 35, (po.counts, acc)
    # the person stands: total vertical GRF about body weight on most frames (55 kg subject)
    fz = po.contact_force_world_N[:, :, 2].sum(1)
    assert 0.5 * 55 * 9.81 < np.nanmedian(fz) < 1.5 * 55 * 9.81, np.nanmedian(fz)
    html = (tmp_path / "report.html").read_text()
    assert html.count("<svg") == 5 and "Accuracy against ground truth" in html


def test_demo_finds_the_bench_package_from_any_directory(tmp_path):
    # the mocap-demo executable runs from anywhere: its generator / ground truth (bench/) is
    # found in the source checkout, not only when the current directory is the repository
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-c", "from mocap_nodes.tools.demo import _bench; "
                        "print(callable(_bench('bags').load_ground_truth))"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "True", r.stderr


def test_demo_bad_bag(tmp_path, capsys):
    from mocap_nodes.tools.demo import ensure_demo_bag, main
    with pytest.raises(FileNotFoundError):
        ensure_demo_bag(tmp_path / "nope")
    # the command line: one line and exit 2, nothing deleted
    (tmp_path / "plain").mkdir()
    inside = tmp_path / "o" / "graph_output"
    inside.mkdir(parents=True)
    (inside / "metadata.yaml").write_text("x")
    for args, msg in ((["--bag", str(tmp_path / "nope")], "does not exist"),
                      (["--bag", str(tmp_path / "plain")], "no metadata.yaml"),
                      (["--rate", "nan"], "--rate"), (["--rate", "0"], "--rate"),
                      (["--bag", str(inside), "--out", str(tmp_path / "o")], "inside the output"),
                      (["--out", str(inside / "metadata.yaml")], "is a file; expected an output folder")):
        assert main(args + ([] if "--out" in args else ["--out", str(tmp_path / "x")])) == 2, args
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, (args, err)
    assert (inside / "metadata.yaml").is_file()
