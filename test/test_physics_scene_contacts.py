"""Stage III with body-scene contacts besides the soles (issue 8: a seat carries a sitter)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pytest

from mocap_nodes.core.body_model import G, build_body
from mocap_nodes.core.physics import ContactState, PhysicsParams, PhysicsStage

DT = 0.04


@dataclass(frozen=True)
class Contact:
    link_frame: str
    p_link: tuple
    normal_world: tuple
    scene_point_world_m: tuple
    probability: float = 1.0


@pytest.fixture(scope="module")
def body():
    return build_body()


def _weight(body):
    return body.total_mass * G


def _raised_pose(body, lift_m=0.3):
    """Neutral pose with the feet ``lift_m`` above the floor: only a seat can carry it."""
    q = body.neutral_q()
    q[2] += lift_m
    return q


def _seat_contacts(body, q, spread_m=0.08, depth_m=0.0):
    """Four points under the pelvis (body frame) on a horizontal seat through them (or
    ``depth_m`` below them)."""
    model, _ = body.pinocchio
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    name = body.name("body")
    oMf = data.oMf[model.getFrameId(name)]
    out = []
    for dx, dy in ((spread_m, spread_m), (spread_m, -spread_m), (-spread_m, spread_m), (-spread_m, -spread_m)):
        p_link = np.array([dx, dy, -0.05])
        p_w = oMf.act(p_link)
        out.append(Contact(name, tuple(p_link), (0.0, 0.0, 1.0), tuple(p_w - [0.0, 0.0, depth_m])))
    return out


def test_seat_carries_the_weight_without_root_force(body):
    q0 = _raised_pose(body)
    stage = PhysicsStage(body, PhysicsParams())
    stage.reset(q0)
    seat = _seat_contacts(body, q0)
    for _ in range(25):
        r = stage.step(q0, None, ContactState.no_contacts(), DT, stationary=True, extra_contacts=seat)
    assert r.fallback is None and r.solver_status == "ok"
    assert r.extra_contact_force_world_N.shape == (4, 3)
    assert r.extra_contact_frames == (body.name("body"),) * 4
    total = r.extra_contact_force_world_N.sum(axis=0)
    assert total[2] == pytest.approx(_weight(body), rel=0.01)
    assert np.linalg.norm(total[:2]) < 0.01 * _weight(body)
    assert np.all(r.foot_force_world_N == 0.0)
    assert np.linalg.norm(r.root_residual_force_world_N) < 0.01 * _weight(body)
    # forces inside the friction pyramid, pushing (normal component >= 0)
    F = r.extra_contact_force_world_N
    assert np.all(F[:, 2] >= -1e-6)
    assert np.all(np.abs(F[:, :2]) <= 0.8 * F[:, 2:3] + 1e-6)
    assert np.abs(r.q - q0).max() < 5e-3


def test_without_the_seat_the_body_falls(body):
    q0 = _raised_pose(body)
    stage = PhysicsStage(body, PhysicsParams())
    stage.reset(q0)
    r = stage.step(q0, None, ContactState.no_contacts(), DT, stationary=True)
    assert r.extra_contact_force_world_N.shape == (0, 3)
    assert r.q[2] < q0[2] - 0.003  # it drops (or the root force holds it, expensively)
    assert np.linalg.norm(r.root_residual_force_world_N) > 0.5 * _weight(body) or r.qdd[2] < -0.5 * G


def test_seat_is_not_penetrated_by_a_target_below_it(body):
    q0 = _raised_pose(body)
    stage = PhysicsStage(body, PhysicsParams())
    stage.reset(q0)
    seat = _seat_contacts(body, q0)
    target = q0.copy()
    target[2] -= 0.05  # the kinematic estimate sinks 5 cm into the seat
    model, _ = body.pinocchio
    data = model.createData()
    for _ in range(25):
        r = stage.step(target, None, ContactState.no_contacts(), DT, stationary=True, extra_contacts=seat)
    assert r.fallback is None
    pin.framesForwardKinematics(model, data, r.q)
    oMf = data.oMf[model.getFrameId(body.name("body"))]
    for c in seat:
        assert oMf.act(np.asarray(c.p_link))[2] >= c.scene_point_world_m[2] - 2e-3
    assert r.extra_contact_force_world_N[:, 2].sum() > 0.9 * _weight(body)


def test_seat_within_psi_carries_the_weight(body):
    """A seat 2 cm below the pelvis points: within psi (eq. 3.5, as for the soles) the
    asserted contact carries the weight without the body sinking into the seat."""
    q0 = _raised_pose(body)
    stage = PhysicsStage(body, PhysicsParams())
    stage.reset(q0)
    seat = _seat_contacts(body, q0, depth_m=0.02)
    fz = []
    for _ in range(40):
        r = stage.step(q0, None, ContactState.no_contacts(), DT, stationary=True, extra_contacts=seat)
        fz.append(r.extra_contact_force_world_N[:, 2].sum())
    assert r.fallback is None
    rest = r.q[2] - (q0[2] - 0.02)  # height above "pelvis points on the seat"
    assert -1e-3 <= rest <= PhysicsParams().contact_height_psi_m
    assert np.mean(fz[-10:]) == pytest.approx(_weight(body), rel=0.05)
    assert np.linalg.norm(r.root_residual_force_world_N) < 0.02 * _weight(body)


def test_seat_beyond_psi_carries_nothing(body):
    q0 = _raised_pose(body)
    stage = PhysicsStage(body, PhysicsParams())
    stage.reset(q0)
    seat = _seat_contacts(body, q0, depth_m=0.25)
    r = stage.step(q0, None, ContactState.no_contacts(), DT, stationary=True, extra_contacts=seat)
    assert np.all(r.extra_contact_force_world_N == 0.0)


def test_feet_and_seat_share_the_load(body):
    """Standing pose on the floor plus a seat at the pelvis: both carry, the sum is the weight."""
    q0 = body.neutral_q()
    stage = PhysicsStage(body, PhysicsParams())
    stage.reset(q0)
    seat = _seat_contacts(body, q0)
    for _ in range(25):
        r = stage.step(q0, None, ContactState.all_contacts(), DT, stationary=True, extra_contacts=seat)
    total = r.extra_contact_force_world_N[:, 2].sum() + r.foot_force_world_N[:, 2].sum()
    assert total == pytest.approx(_weight(body), rel=0.01)
    assert np.linalg.norm(r.root_residual_force_world_N) < 0.01 * _weight(body)


def test_bad_and_surplus_extra_contacts_are_counted(body):
    q0 = _raised_pose(body)
    stage = PhysicsStage(body, PhysicsParams(max_extra_contacts=3))
    stage.reset(q0)
    seat = _seat_contacts(body, q0)
    bad = [Contact("no_such_frame", (0, 0, 0), (0, 0, 1), (0, 0, 0)),
           Contact(seat[0].link_frame, (np.nan, 0, 0), (0, 0, 1), (0, 0, 0)),
           Contact(seat[0].link_frame, (0, 0, 0), (0, 0, 0), (0, 0, 0)),
           "not a contact"]
    r = stage.step(q0, None, ContactState.no_contacts(), DT, stationary=True, extra_contacts=seat + bad)
    assert r.counters["bad_extra_contact"] == 4
    assert r.counters["extra_contacts_dropped"] == 1
    assert r.extra_contact_force_world_N.shape == (3, 3)
    # none left: plain foot-only stage, no exception
    r = stage.step(q0, None, ContactState.no_contacts(), DT, stationary=True, extra_contacts=bad)
    assert r.extra_contact_force_world_N.shape == (0, 3)
    # disabled
    stage0 = PhysicsStage(body, PhysicsParams(max_extra_contacts=0))
    stage0.reset(q0)
    r = stage0.step(q0, None, ContactState.no_contacts(), DT, stationary=True, extra_contacts=seat)
    assert r.extra_contact_force_world_N.shape == (0, 3)
