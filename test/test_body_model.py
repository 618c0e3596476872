"""Body model: anthropometry, URDF/pinocchio, MJCF/MuJoCo agreement, bad parameters."""
from __future__ import annotations

import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from mocap_nodes.core.body_model import CONTACT_POINTS, build_body
from mocap_nodes.core.errors import MocapError, ParameterError
from mocap_nodes.core.landmarks import NUM_LANDMARKS
from mocap_nodes.core.mujoco_bridge import MujocoBridge

SUBJECTS = [(1.70, 70.0), (1.55, 48.0), (1.92, 105.0)]


def _random_q(body, rng):
    model, _ = body.pinocchio
    q = pin.randomConfiguration(model, np.r_[-np.ones(3), -np.ones(4), model.lowerPositionLimit[7:]],
                                np.r_[np.ones(3), np.ones(4), model.upperPositionLimit[7:]])
    # pinocchio's randomConfiguration uses its own RNG: overwrite with ours for determinism
    q[:3] = rng.uniform(-1, 1, 3)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    q[7:] = rng.uniform(model.lowerPositionLimit[7:], model.upperPositionLimit[7:])
    return q


@pytest.mark.parametrize("height,mass", SUBJECTS)
def test_total_mass_and_com_height(height, mass):
    body = build_body(height, mass)
    model, _ = body.pinocchio
    assert body.total_mass == pytest.approx(mass, rel=1e-12)
    assert pin.computeTotalMass(model) == pytest.approx(mass, rel=1e-12)
    ratio = body.com_height_neutral() / height
    assert 0.53 <= ratio <= 0.58, ratio


def test_dof_and_names():
    body = build_body(person_id="abcde")
    model, geom = body.pinocchio
    assert 40 <= model.nv <= 46 and model.nv == body.nv and model.nq == body.nq
    for c in CONTACT_POINTS:
        assert model.existFrame(f"{c}_abcde")
    assert all(n.endswith("_abcde") for n in model.names[1:] if n != "root_joint")
    assert model.existFrame("body_abcde")
    assert len(geom.geometryObjects) > 16
    assert len(body.landmarks) == NUM_LANDMARKS
    for _, _, frame, link, _ in body.landmark_table():
        assert model.existFrame(frame) and model.existFrame(link)


def test_neutral_pose_stands_on_floor():
    body = build_body()
    model, _ = body.pinocchio
    data = model.createData()
    pin.framesForwardKinematics(model, data, body.neutral_q())
    for name in body.contact_frame_names:
        assert data.oMf[model.getFrameId(name)].translation[2] == pytest.approx(0.0, abs=1e-9)
    head_top = data.oMf[model.getFrameId(body.name("head"))].translation[2] + body.segment_length["head"]
    assert head_top == pytest.approx(1.70, abs=1e-9)


def test_link_lengths_scale_with_height():
    a, b = build_body(1.60, 60.0), build_body(1.92, 60.0)
    for name, la in a.segment_length.items():
        assert b.segment_length[name] / la == pytest.approx(1.92 / 1.60, rel=1e-12)
    ma, _ = a.pinocchio
    mb, _ = b.pinocchio
    for jid in range(1, ma.njoints):
        pa, pb = ma.jointPlacements[jid].translation, mb.jointPlacements[jid].translation
        np.testing.assert_allclose(pb, pa * 1.92 / 1.60, atol=1e-12)


def test_joint_limits_are_ordered_and_include_zero():
    body = build_body()
    for name, (lo, hi) in body.joint_limits().items():
        assert lo < 0.0 < hi or (lo <= 0.0 < hi), name
        assert hi - lo <= 2 * math.pi


@pytest.mark.parametrize("height,mass", SUBJECTS[:2])
def test_pinocchio_and_mujoco_agree(height, mass):
    body = build_body(height, mass, "abcde")
    model, _ = body.pinocchio
    data = model.createData()
    mj = mujoco.MjModel.from_xml_string(body.mjcf())
    md = mujoco.MjData(mj)
    bridge = MujocoBridge(body, mj)
    assert float(np.sum(mj.body_mass)) == pytest.approx(pin.computeTotalMass(model), rel=1e-9)
    rng = np.random.default_rng(1234)
    site_names = body.contact_frame_names + body.landmark_frame_names
    max_pos_err, max_M_err = 0.0, 0.0
    for _ in range(100):
        q = _random_q(body, rng)
        pin.framesForwardKinematics(model, data, q)
        md.qpos[:] = bridge.q_to_qpos(q)
        mujoco.mj_forward(mj, md)
        for name in site_names:
            p_pin = data.oMf[model.getFrameId(name)].translation
            p_mj = md.site(name).xpos
            max_pos_err = max(max_pos_err, float(np.max(np.abs(p_pin - p_mj))))
        M_pin = pin.crba(model, data, q)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        M_mj = np.zeros((mj.nv, mj.nv))
        mujoco.mj_fullM(mj, md, M_mj)
        T = bridge.velocity_map(q)
        M_from_mj = T.T @ M_mj @ T
        rel = np.linalg.norm(M_from_mj - M_pin) / np.linalg.norm(M_pin)
        max_M_err = max(max_M_err, rel)
        np.testing.assert_allclose(bridge.qpos_to_q(md.qpos), q, atol=1e-12)
    assert max_pos_err < 1e-6, max_pos_err
    assert max_M_err < 1e-6, max_M_err


def test_velocity_map_round_trip():
    body = build_body()
    mj = mujoco.MjModel.from_xml_string(body.mjcf())
    bridge = MujocoBridge(body, mj)
    rng = np.random.default_rng(7)
    q = _random_q(body, rng)
    v = rng.normal(size=body.nv)
    np.testing.assert_allclose(bridge.qvel_to_v(q, bridge.v_to_qvel(q, v)), v, atol=1e-12)


@pytest.mark.parametrize("height,mass", [(0.0, 70.0), (-1.7, 70.0), (1.7, 0.0), (1.7, -3.0),
                                         (float("nan"), 70.0), (1.7, float("nan")),
                                         (float("inf"), 70.0), ("tall", 70.0), (9.0, 70.0)])
def test_bad_parameters_raise_clear_error(height, mass):
    with pytest.raises(ParameterError) as exc:
        build_body(height, mass)
    assert isinstance(exc.value, MocapError)
    assert ("height" in str(exc.value)) or ("mass" in str(exc.value))


def test_bad_person_id():
    with pytest.raises(ParameterError):
        build_body(person_id="bad id!")


def test_urdf_is_wellformed_and_has_inertias():
    import xml.etree.ElementTree as ET
    body = build_body(person_id="qwert")
    root = ET.fromstring(body.urdf())
    masses = [float(m.get("value")) for m in root.iter("mass")]
    assert sum(masses) == pytest.approx(70.0)
    assert all(m > 0 for m in masses)
    revolute = [j for j in root.iter("joint") if j.get("type") == "revolute"]
    assert len(revolute) == body.nv - 6
    for j in revolute:
        lim = j.find("limit")
        assert float(lim.get("lower")) < float(lim.get("upper"))


def test_cli_writes_files(tmp_path, capsys):
    from mocap_nodes.tools.body_cli import main
    assert main(["--height", "1.8", "--mass", "80", "--urdf", str(tmp_path / "h.urdf"),
                 "--mjcf", str(tmp_path / "h.xml")]) == 0
    out = capsys.readouterr().out
    assert "DoF: 41" in out and "80.00 kg" in out
    assert (tmp_path / "h.urdf").read_text().startswith("<?xml")
    mujoco.MjModel.from_xml_path(str(tmp_path / "h.xml"))
    assert main(["--height", "-1"]) == 2
    capsys.readouterr()
    # --id: a REP-155 person id as the nodes publish it (or the generic default), nothing else
    assert main(["--id", "abcde", "--urdf", str(tmp_path / "p.urdf")]) == 0
    assert "_abcde\"" in (tmp_path / "p.urdf").read_text()
    capsys.readouterr()
    for bad in ("ABCDE", "ab", "abcdef", "abc_1"):
        assert main(["--id", bad]) == 2, bad
        assert "expected a person id of 5 lowercase letters" in capsys.readouterr().err


def test_cli_unwritable_output_paths(tmp_path, capsys):
    """--urdf / --mjcf to a directory or a path that cannot be created: one line, exit 2."""
    from mocap_nodes.tools.body_cli import main
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    for opt in ("--urdf", "--mjcf"):
        for path in (tmp_path, blocker / "h.out"):
            assert main([opt, str(path)]) == 2, (opt, path)
            err = capsys.readouterr().err
            assert err.startswith(f"mocap-body: error: {opt}") and len(err.strip().splitlines()) == 1, err
            if path != tmp_path:   # the reason, not errno's "File exists"
                assert "is a file, not a folder" in err, err
    # nothing written before the check of every output path
    assert main(["--urdf", str(tmp_path / "ok.urdf"), "--mjcf", str(tmp_path)]) == 2
    assert not (tmp_path / "ok.urdf").exists()
    assert main(["--urdf", str(tmp_path / "same"), "--mjcf", str(tmp_path / "same")]) == 2
    assert "same file" in capsys.readouterr().err and not (tmp_path / "same").exists()


LONG_LEGS = {"thigh": 1.08, "shank": 1.08, "trunk": 0.95, "upper_arm": 0.94, "shoulder_width": 1.05}


def test_proportions_change_the_shape_but_keep_the_stature():
    base, alt = build_body(1.75, 70.0), build_body(1.75, 70.0, "human", LONG_LEGS)
    model, _ = alt.pinocchio
    data = model.createData()
    pin.framesForwardKinematics(model, data, alt.neutral_q())
    head_top = data.oMf[model.getFrameId(alt.name("head"))].translation[2] + alt.segment_length["head"]
    assert head_top == pytest.approx(1.75, abs=1e-9)  # stature from the height, not the factors
    for name in alt.contact_frame_names:  # still standing on the floor
        assert data.oMf[model.getFrameId(name)].translation[2] == pytest.approx(0.0, abs=1e-9)
    # ratios between segments follow the factors (one common rescale c for the stature)
    c = alt.segment_length["head"] / base.segment_length["head"]
    assert c < 1.0  # longer legs -> everything rescaled down to keep 1.75 m
    for link, key in (("l_thigh", "thigh"), ("r_shank", "shank"), ("torso", "trunk"), ("l_upper_arm", "upper_arm"),
                      ("l_forearm", None), ("l_foot", None)):
        expected = c * LONG_LEGS.get(key, 1.0)
        assert alt.segment_length[link] / base.segment_length[link] == pytest.approx(expected, rel=1e-12), link
    assert alt.pelvis_height_m > base.pelvis_height_m
    assert alt.total_mass == pytest.approx(base.total_mass)  # masses: de Leva's fractions
    assert alt.params.proportion["thigh"] == 1.08 and alt.params.proportion["hip_width"] == 1.0
    assert "thigh 1.080" in alt.summary()
    # no factors (or all 1) is exactly the de Leva body
    assert build_body(1.75, 70.0, "human", {"thigh": 1.0}).urdf() == base.urdf()


@pytest.mark.parametrize("bad", [{"femur": 1.1}, {"thigh": 1.6}, {"thigh": 0.5}, {"thigh": float("nan")},
                                 {"thigh": "long"}])
def test_bad_proportions_raise_clear_error(bad):
    with pytest.raises(ParameterError, match="proportions"):
        build_body(1.75, 70.0, "human", bad)
