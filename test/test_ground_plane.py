"""Unit tests of mocap_nodes.core.ground_plane (parametric plane, automatic RANSAC estimate)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mocap_nodes.core.camera import invert_transform, look_at, transform_points
from mocap_nodes.core.errors import InputShapeError, InputValueError, ParameterError
from mocap_nodes.core.ground_plane import (GroundPlane, GroundPlaneEstimator,
                                           GroundPlaneEstimatorParams)

TRUE = GroundPlane.from_camera_height_pitch(1.4, math.radians(15.0), math.radians(3.0))
T_CW = invert_transform(TRUE.T_world_cam())


def _to_cam(P_world):
    return transform_points(T_CW, np.asarray(P_world, float))


def _walk_points(rng, steps=12, reps=10, noise=0.01):
    """Stance positions (heel + toe) of a straight walk, repeated samples, camera frame."""
    pts = []
    for k in range(steps):
        x, y = 2.0 + 0.35 * k, (0.1 if k % 2 else -0.1)
        for dx in (0.0, 0.18):
            pts += [[x + dx, y, 0.0]] * reps
    return _to_cam(pts) + rng.normal(0.0, noise, (len(pts), 3))


# ---------------------------------------------------------------- parametric plane
@pytest.mark.parametrize("pitch_deg", [0.0, 20.0, 45.0, 89.0])
def test_height_pitch_matches_look_at(pitch_deg):
    h, p = 1.5, math.radians(pitch_deg)
    g = GroundPlane.from_camera_height_pitch(h, p)
    target = [1.0, 0.0, h - math.tan(p)]
    np.testing.assert_allclose(g.T_world_cam(), invert_transform(look_at([0, 0, h], target)),
                               atol=1e-9)
    assert g.camera_height_m == pytest.approx(h)
    assert g.pitch_rad == pytest.approx(p)
    floor = _to_cam_of(g, [[2.0, 0.5, 0.0], [5.0, -1.0, 0.0]])
    np.testing.assert_allclose(g.height_of(floor), 0.0, atol=1e-9)


def _to_cam_of(g, P_world):
    return transform_points(invert_transform(g.T_world_cam()), np.asarray(P_world, float))


def test_roll_rotates_about_optical_axis():
    g0 = GroundPlane.from_camera_height_pitch(1.2, 0.3)
    g1 = GroundPlane.from_camera_height_pitch(1.2, 0.3, 0.25)
    # the optical axis (cam z in world) is unchanged by roll, the image x axis is not
    np.testing.assert_allclose(g1.T_world_cam()[:3, 2], g0.T_world_cam()[:3, 2], atol=1e-12)
    ang = math.acos(g0.T_world_cam()[:3, 0] @ g1.T_world_cam()[:3, 0])
    assert ang == pytest.approx(0.25)
    assert g1.pitch_rad == pytest.approx(0.3)  # roll keeps the tilt of the optical axis
    assert g1.angle_to(g0) > 0.05  # but moves the floor normal in camera coordinates


def test_from_transform_keeps_pose_and_gives_plane():
    T_wc = invert_transform(look_at([3.0, -2.0, 2.2], [0.0, 0.5, 0.8]))
    g = GroundPlane.from_transform(T_wc)
    np.testing.assert_allclose(g.T_world_cam(), T_wc)
    assert g.camera_height_m == pytest.approx(2.2)
    P = np.array([[0.3, 0.2, 0.0], [1.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(g.height_of(transform_points(invert_transform(T_wc), P)),
                               P[:, 2], atol=1e-9)


def test_canonical_transform_from_normal_offset():
    g = GroundPlane.from_normal_offset(-TRUE.normal_cam * 2.0, -TRUE.offset_m)  # flipped sign
    assert g.offset_m == pytest.approx(TRUE.offset_m)
    np.testing.assert_allclose(g.normal_cam, TRUE.normal_cam, atol=1e-12)
    T = g.T_world_cam()
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.0, TRUE.offset_m])  # camera above origin
    # floor points of the true plane land on world z = 0; world x is horizontal-forward
    floor_cam = _to_cam([[2.0, 0.3, 0.0], [4.0, -1.0, 0.0]])
    np.testing.assert_allclose(transform_points(T, floor_cam)[:, 2], 0.0, atol=1e-9)
    assert T[1, 2] == pytest.approx(0.0, abs=1e-12) and T[0, 2] > 0  # optical axis in x-z


def test_parametric_bad_inputs():
    with pytest.raises(ParameterError):
        GroundPlane.from_camera_height_pitch(0.0, 0.2)
    with pytest.raises(ParameterError):
        GroundPlane.from_camera_height_pitch(1.0, float("nan"))
    with pytest.raises(ParameterError):
        GroundPlane.from_camera_height_pitch(1.0, 2.0)
    with pytest.raises(ParameterError):
        GroundPlane(np.zeros(3), 1.0)
    with pytest.raises(InputShapeError):
        GroundPlane(np.ones(2), 1.0)
    with pytest.raises(InputValueError):
        GroundPlane(np.array([0.0, np.nan, 1.0]), 1.0)
    with pytest.raises(ParameterError):
        GroundPlane(np.array([0.0, -1.0, 0.0]), 1.0, confidence=1.5)
    below = np.eye(4)
    below[2, 3] = -0.5
    with pytest.raises(ParameterError):
        GroundPlane.from_transform(below)
    with pytest.raises(InputShapeError):
        GroundPlane.from_transform(np.eye(3))
    with pytest.raises(InputShapeError):
        TRUE.height_of(np.zeros((4, 2)))


# ---------------------------------------------------------------- automatic estimate
def test_estimator_recovers_plane_with_noise_and_outliers():
    rng = np.random.default_rng(0)
    pts = _walk_points(rng)
    outliers = rng.uniform([-1.0, -1.0, 2.0], [1.0, 1.0, 7.0], (60, 3))  # ~21 % outliers
    est = GroundPlaneEstimator()
    est.add_support_points(np.vstack([pts, outliers]))
    r = est.estimate()
    assert r.plane is not None
    assert math.degrees(r.plane.angle_to(TRUE)) < 2.0
    assert abs(r.plane.offset_m - TRUE.offset_m) < 0.02
    assert r.plane.confidence == pytest.approx(r.confidence)
    assert 0.3 < r.confidence <= 1.0
    assert r.inlier_ratio == pytest.approx(len(pts) / (len(pts) + 60), abs=0.05)


def test_a_plane_through_the_camera_is_not_a_floor():
    # support points spread over a plane that contains the camera centre (offset 0): no
    # plane, with the reason, instead of a confident floor at the camera
    rng = np.random.default_rng(2)
    uv = rng.uniform(-2.0, 2.0, (300, 2))
    pts = np.stack([uv[:, 0], np.zeros(300), 2.0 + uv[:, 1]], axis=1)     # the plane y = 0
    est = GroundPlaneEstimator()
    est.add_support_points(pts)
    r = est.estimate(up_hint_cam=np.array([0.0, -1.0, 0.0]))
    assert r.plane is None and r.confidence == 0.0 and "from the camera" in r.reason


def test_estimator_is_deterministic():
    rng = np.random.default_rng(4)
    pts = np.vstack([_walk_points(rng), rng.uniform(-2, 6, (40, 3))])
    a, b = GroundPlaneEstimator(), GroundPlaneEstimator()
    a.add_support_points(pts)
    b.add_support_points(pts)
    ra, rb = a.estimate(), b.estimate()
    np.testing.assert_array_equal(ra.plane.normal_cam, rb.plane.normal_cam)
    assert ra.confidence == rb.confidence


def test_one_foot_position_gives_no_plane():
    rng = np.random.default_rng(1)
    est = GroundPlaneEstimator()
    est.add_support_points(_to_cam([[3.0, 0.1, 0.0]] * 50) + rng.normal(0, 0.01, (50, 3)))
    r = est.estimate()
    assert r.plane is None and r.confidence == 0.0
    assert "distinct" in r.reason


def test_collinear_track_gives_no_plane():
    """One foot point sliding along a line: the tilt about that line is unobservable."""
    rng = np.random.default_rng(2)
    line = [[2.0 + 0.3 * k, 0.0, 0.0] for k in range(15)]
    est = GroundPlaneEstimator()
    est.add_support_points(_to_cam(line) + rng.normal(0, 0.003, (15, 3)))
    r = est.estimate()
    assert r.plane is None and r.confidence == 0.0
    assert r.n_distinct >= 3 and "collinear" in r.reason


def test_standing_support_is_less_confident_than_walking():
    rng = np.random.default_rng(3)
    feet = [[3.0, 0.1, 0.0], [3.18, 0.1, 0.0], [3.0, -0.1, 0.0], [3.18, -0.1, 0.0]] * 20
    stand = GroundPlaneEstimator()
    stand.add_support_points(_to_cam(feet) + rng.normal(0, 0.01, (80, 3)))
    walk = GroundPlaneEstimator()
    walk.add_support_points(_walk_points(rng))
    rs, rw = stand.estimate(), walk.estimate()
    assert rs.plane is not None and rw.plane is not None
    assert rs.confidence < rw.confidence
    assert rs.normal_std_rad > rw.normal_std_rad


def test_add_foot_points_keeps_only_stationary_points():
    rng = np.random.default_rng(5)
    est = GroundPlaneEstimator(GroundPlaneEstimatorParams(stationary_window=4))
    stance = _to_cam([[3.0, 0.1, 0.0]])[0]
    added = 0
    for k in range(10):
        swing = _to_cam([[2.0 + 0.05 * k, -0.1, 0.1]])[0]  # moves 5 cm per frame
        frame = np.stack([stance + rng.normal(0, 0.003, 3), swing, [np.nan] * 3])
        added += est.add_foot_points(frame, stamp_s=k / 30.0)
    assert added == 7 and est.n_points == 7  # only the stance point, from frame 4 on
    assert np.all(np.abs(TRUE.height_of(np.array(est._points))) < 0.01)
    with pytest.raises(InputShapeError):
        est.add_foot_points(np.zeros((4, 2)))


def test_estimator_bad_inputs_and_params():
    est = GroundPlaneEstimator()
    assert est.estimate().plane is None  # nothing yet
    with pytest.raises(InputShapeError):
        est.add_support_points(np.zeros(3))
    est.add_support_points(np.array([[np.nan, 0.0, 1.0], [0.0, 1.0, 3.0]]))
    assert est.n_points == 1  # the non-finite row is skipped
    est.reset()
    assert est.n_points == 0
    for bad in (dict(inlier_threshold_m=0.0), dict(ransac_iterations=0),
                dict(min_distinct_positions=2), dict(angle_ref_rad=float("nan")),
                dict(stationary_window=True)):
        with pytest.raises(ParameterError):
            GroundPlaneEstimator(GroundPlaneEstimatorParams(**bad))


def test_random_cloud_has_low_confidence():
    rng = np.random.default_rng(6)
    est = GroundPlaneEstimator()
    est.add_support_points(rng.uniform([-1.0, -1.0, 2.0], [1.0, 1.0, 6.0], (300, 3)))
    r = est.estimate()
    assert r.confidence < 0.15 and r.inlier_ratio < 0.2


def test_up_hint_rejects_a_wall_with_more_points():
    rng = np.random.default_rng(7)
    floor = _walk_points(rng)                                   # 240 floor points
    wall_w = np.c_[np.full(400, 7.0), rng.uniform(-1.5, 1.5, 400), rng.uniform(0.2, 2.0, 400)]
    pts = np.vstack([floor, _to_cam(wall_w) + rng.normal(0, 0.005, (400, 3))])
    est = GroundPlaneEstimator()
    est.add_support_points(pts)
    assert math.degrees(est.estimate().plane.angle_to(TRUE)) > 45.0  # the wall wins
    tilt = GroundPlane.from_camera_height_pitch(1.4, math.radians(25.0))  # hint 10 deg off
    r = est.estimate(up_hint_cam=tilt.normal_cam)
    assert math.degrees(r.plane.angle_to(TRUE)) < 2.0
    with pytest.raises(InputShapeError):
        est.estimate(up_hint_cam=np.ones(2))
    with pytest.raises(InputValueError):
        est.estimate(up_hint_cam=np.zeros(3))
