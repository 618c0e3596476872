"""MuJoCo scenario generator (bench.sim): a small fixed subset, a few seconds of simulation.

Physics checks use MuJoCo's own contact forces; kinematic checks compare the recorded
landmarks with pinocchio forward kinematics of the recorded q (two independent engines).
"""
from __future__ import annotations

import json
import os

import numpy as np
import pinocchio as pin
import pytest

from bench.sim import SCENARIOS, SUBJECTS, generate, generate_to_file, load
from bench.sim.references import handling_plan
from mocap_nodes.core.body_model import G, build_body
from mocap_nodes.core.errors import ParameterError

WEIGHT_TOL = 0.03  # static force balance tolerance (fraction of body weight)


@pytest.fixture(scope="module")
def stand():
    return generate("stand_sway", "small", seed=0, duration_s=1.5)


@pytest.fixture(scope="module")
def squat():
    return generate("squat", "small", seed=0, duration_s=3.5)


def test_interface_names():
    assert {"stand_sway", "squat", "jump", "sit_on_box"} <= set(SCENARIOS)
    assert any(s.startswith("lift_and_hold") for s in SCENARIOS)
    assert SUBJECTS["small"] == (1.60, 55.0) and SUBJECTS["large"] == (1.85, 90.0)


def test_record_shapes(stand):
    r = stand
    T = len(r["t_s"])
    assert T == int(1.5 * 30) + 1
    np.testing.assert_allclose(np.diff(r["t_s"]), 1 / 30.0)
    shapes = {"q": (T, 42), "v": (T, 41), "landmarks_world": (T, 33, 3), "contact_labels": (T, 4),
              "contact_force_world": (T, 4, 3), "foot_force_world": (T, 2, 3), "tau": (T, 41),
              "root_assist_bw_pct": (T,), "com_world": (T, 3), "object_pos_world": (T, 3),
              "object_quat_wxyz": (T, 4), "held": (T,), "hands_holding": (T, 2)}
    for k, s in shapes.items():
        assert r[k].shape == s, k
    assert r["contact_labels"].dtype == bool and r["held"].dtype == bool
    assert np.isnan(r["object_mass_kg"]) and np.all(np.isnan(r["object_pos_world"]))
    scene = json.loads(r["scene"])
    assert scene[0]["name"] == "floor" and scene[0]["type"] == "plane"
    assert r["mass_kg"] == pytest.approx(55.0) and r["height_m"] == pytest.approx(1.60)


def test_static_forces_sum_to_body_weight(stand):
    r = stand
    W = r["mass_kg"] * G
    fz = r["foot_force_world"][:, :, 2].sum(axis=1)
    assert abs(fz.mean() / W - 1.0) < 0.01
    assert np.all(np.abs(fz / W - 1.0) < WEIGHT_TOL)
    # horizontal forces of quiet standing are small
    assert np.all(np.abs(r["foot_force_world"][:, :, :2].sum(axis=1)) < 0.05 * W)
    # per-point forces add up to the per-foot forces
    np.testing.assert_allclose(r["contact_force_world"][:, 0:2].sum(axis=1), r["foot_force_world"][:, 0], atol=1e-9)
    np.testing.assert_allclose(r["contact_force_world"][:, 2:4].sum(axis=1), r["foot_force_world"][:, 1], atol=1e-9)


def test_standing_labels_and_no_root_assist(stand):
    assert stand["contact_labels"].all()
    assert stand["root_residual_bw_pct"] < 3.0
    assert np.all(stand["tau"][:, 0:6] == 0.0)  # no assist wrench was applied at all
    assert stand["consistent"]


def test_landmarks_match_pinocchio_fk(stand, squat):
    body = build_body(1.60, 55.0, stand["person_id"])
    model, _ = body.pinocchio
    data = model.createData()
    fids = [model.getFrameId(n) for n in body.landmark_frame_names]
    for r in (stand, squat):
        for i in range(0, len(r["q"]), 7):
            pin.framesForwardKinematics(model, data, r["q"][i])
            fk = np.array([data.oMf[f].translation for f in fids])
            assert np.max(np.abs(fk - r["landmarks_world"][i])) < 1e-6


def test_com_matches_pinocchio(stand):
    body = build_body(1.60, 55.0, stand["person_id"])
    model, _ = body.pinocchio
    data = model.createData()
    for i in (0, len(stand["q"]) - 1):
        np.testing.assert_allclose(pin.centerOfMass(model, data, stand["q"][i]), stand["com_world"][i], atol=1e-6)


def test_squat_is_dynamically_consistent(squat):
    r = squat
    assert r["consistent"] and r["root_residual_bw_pct"] < 3.0
    body = build_body(1.60, 55.0, r["person_id"])
    model, _ = body.pinocchio
    knee = r["q"][:, model.idx_qs[model.getJointId(body.name("l_knee_flexion"))]]
    assert np.degrees(knee.max() - knee.min()) > 40.0  # it really squats
    W = r["mass_kg"] * G
    fz = r["foot_force_world"][:, :, 2].sum(axis=1)
    assert abs(fz.mean() / W - 1.0) < 0.01  # no net vertical momentum change over the run
    # Newton: total GRF = m (a_com - g), with a_com from the recorded CoM (central differences)
    a = (r["com_world"][2:, 2] - 2 * r["com_world"][1:-1, 2] + r["com_world"][:-2, 2]) * r["fps"] ** 2
    np.testing.assert_allclose(fz[1:-1], r["mass_kg"] * (a + G), atol=0.08 * W)
    # CoM stays over the feet (support between heel and forefoot points)
    assert np.all(np.abs(r["com_world"][:, 0] - r["com_world"][0, 0]) < 0.04)
    assert r["contact_labels"].mean() > 0.95


def test_deterministic_for_a_seed():
    a = generate("stand_sway", "small", seed=3, duration_s=0.6)
    b = generate("stand_sway", "small", seed=3, duration_s=0.6)
    for k in ("q", "v", "contact_force_world", "tau", "landmarks_world"):
        np.testing.assert_array_equal(a[k], b[k])
    c = generate("stand_sway", "small", seed=4, duration_s=0.6)
    assert c["notes"] != a["notes"]  # a different seed draws a different sway


def test_generate_to_file_caches(tmp_path):
    out = str(tmp_path)
    p = generate_to_file("stand_sway", "large", seed=1, duration_s=0.5, out_dir=out)
    assert os.path.basename(p) == "stand_sway__large__s1.npz"
    mtime = os.path.getmtime(p)
    p2 = generate_to_file("stand_sway", "large", seed=1, duration_s=0.5, out_dir=out)
    assert p2 == p and os.path.getmtime(p2) == mtime  # reused, not regenerated
    rec = load(p)
    assert rec["subject"] == "large" and rec["height_m"] == pytest.approx(1.85)
    assert rec["q"].shape == (16, 42) and bool(rec["consistent"])


def test_handling_plan_behaviour_model():
    light, heavy = handling_plan(0.2), handling_plan(10.0)
    assert light["hands"] == ("r",) and heavy["hands"] == ("l", "r")
    assert heavy["t_lift"] > light["t_lift"] and heavy["t_reach"] > light["t_reach"]
    assert heavy["hold_forward"] < light["hold_forward"]  # heavier: held closer to the body


@pytest.mark.parametrize("kwargs, match", [
    ({"scenario": "moonwalk"}, "scenario"),
    ({"scenario": "squat", "subject": "giant"}, "subject"),
    ({"scenario": "squat", "fps": -5.0}, "fps"),
    ({"scenario": "squat", "duration_s": 0.1}, "duration_s"),
    ({"scenario": "squat", "duration_s": float("nan")}, "duration_s"),
])
def test_bad_arguments(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        generate(**kwargs)


def test_held_object_loads_the_body_through_mujoco():
    """5 kg held with both hands (ball-joint grips): during the static hold the floor carries
    person + object, the body leans back so that the combined CoM stays over the feet."""
    r = generate("lift_and_hold_5kg", "small", seed=0, duration_s=7.5)
    ph = json.loads(r["phases"])
    t = r["t_s"]
    hold = (t > ph["hold"] + 0.5) & (t < min(ph["place"], t[-1]))
    assert hold.sum() > 30 and r["held"][hold].all() and r["hands_holding"][hold].all()
    mo = r["object_mass_kg"]
    assert mo == pytest.approx(5.0)
    fz = r["foot_force_world"][hold, :, 2].sum(axis=1)
    np.testing.assert_allclose(fz, (r["mass_kg"] + mo) * G, rtol=0.02)
    table_top = [p for p in json.loads(r["scene"]) if p["name"] == "table"][0]
    assert np.all(r["object_pos_world"][hold, 2] > table_top["pos"][2] + table_top["size"][2] + 0.1)
    # lean: the body's own CoM moves back, the combined CoM stays near the standing CoM
    c_body = r["com_world"][hold, 0].mean()
    c_all = (r["mass_kg"] * c_body + mo * r["object_pos_world"][hold, 0].mean()) / (r["mass_kg"] + mo)
    assert c_body < r["com_world"][0, 0] - 0.01
    assert abs(c_all - r["com_world"][0, 0]) < 0.02
    assert r["consistent"] and r["root_residual_bw_pct"] < 3.0


def test_jump_has_a_flight_phase():
    r = generate("jump", "small", seed=0, duration_s=2.6)
    ph = json.loads(r["phases"])
    airborne = ~r["contact_labels"].any(axis=1)
    assert airborne.sum() >= 3  # >= 0.1 s of flight at 30 fps
    t_air = r["t_s"][airborne]
    assert abs(t_air.min() - ph["flight"]) < 0.1
    fz = r["foot_force_world"][:, :, 2].sum(axis=1)
    assert np.all(fz[airborne] < 1.0)  # nothing touches the floor in flight
    assert fz.max() > 1.5 * r["mass_kg"] * G  # push-off / landing peaks
    assert r["consistent"]


def test_lipm_com_follows_its_zmp_reference():
    from bench.sim.references import _lipm_com
    dt, z_c = 0.01, 0.85
    t = np.arange(600) * dt
    zmp = np.zeros((len(t), 2))
    zmp[:, 0] = np.clip((t - 1.0) * 0.25, 0.0, 1.0)                 # walking forward
    zmp[:, 1] = np.where((t > 1.0) & (t < 4.6), 0.08 * np.sign(np.sin(np.pi * (t - 1.0) / 0.6)), 0.0)
    c = _lipm_com(zmp, dt, z_c, np.zeros(2), np.array([1.0, 0.0]))
    p = c - z_c / 9.81 * np.gradient(np.gradient(c, dt, axis=0), dt, axis=0)
    assert np.median(np.abs(p - zmp)) < 0.005                          # tracks the ZMP
    assert np.abs(c[:, 1]).max() < 0.08                               # CoM swings less than the ZMP
    np.testing.assert_allclose(c[0], [0.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(c[-1], [1.0, 0.0], atol=1e-3)


def test_multibody_zmp_of_a_static_pose_is_the_com_projection():
    from bench.sim.ik import PoseIK
    from bench.sim.references import _multibody_zmp
    body = build_body(1.60, 55.0, "simsm")
    ik = PoseIK(body)
    q = np.tile(body.neutral_q(), (20, 1))
    p = _multibody_zmp(ik, q, 0.01)
    np.testing.assert_allclose(p, np.tile(ik.com(q[0])[:2], (20, 1)), atol=1e-9)


def test_lift_and_hold_any_object_mass():
    """lift_and_hold_<m>kg for a mass that is not listed: same builder, the object has that mass;
    the listed masses keep their names (hence their seeds and records)."""
    from bench.sim import lift_and_hold_scenario
    assert lift_and_hold_scenario(2.0) == "lift_and_hold_2kg" and lift_and_hold_scenario(0.2) == "lift_and_hold_0.2kg"
    assert {lift_and_hold_scenario(m) for m in (0.2, 2, 5, 10)} <= set(SCENARIOS)
    name = lift_and_hold_scenario(0.5)
    assert name == "lift_and_hold_0.5kg" and name not in SCENARIOS
    r = generate(name, "small", seed=0, duration_s=0.6)
    assert r["object_mass_kg"] == pytest.approx(0.5) and r["scenario"] == name and bool(r["consistent"])
    for bad in (0.0, -1.0, float("nan"), 100.0):
        with pytest.raises(ParameterError, match="mass_kg"):
            lift_and_hold_scenario(bad)
    for bad in ("lift_and_hold_0kg", "lift_and_hold_xkg", "lift_and_hold_500kg"):
        with pytest.raises(ParameterError, match="scenario"):
            generate(bad, "small", duration_s=0.6)


def test_proportion_subject_is_simulated_with_its_own_body():
    """The bones study's subjects: MuJoCo runs the body with their proportions (landmarks =
    pinocchio FK of that body), not de Leva's."""
    from bench.sim.engine import PROPORTION_SUBJECTS
    rec = generate("stand_sway", "longlegs", seed=0, duration_s=0.5)
    h, m, props = PROPORTION_SUBJECTS["longlegs"]
    body = build_body(h, m, rec["person_id"], props)
    model, _ = body.pinocchio
    data = model.createData()
    pin.framesForwardKinematics(model, data, rec["q"][-1])
    lm = np.array([data.oMf[model.getFrameId(n)].translation for n in body.landmark_frame_names])
    np.testing.assert_allclose(rec["landmarks_world"][-1], lm, atol=2e-3)
    assert rec["height_m"] == h and "longlegs" not in SUBJECTS  # the other benchmarks keep their subjects
