"""Unit tests of mocap_nodes.core.camera (projection, look_at, naive root placement)."""
from __future__ import annotations

import numpy as np
import pytest

from mocap_nodes.core.camera import (check_transform, cross, invert_transform, look_at,
                                     project_cam_points, project_points, skew,
                                     solve_root_translation, transform_points)
from mocap_nodes.core.errors import (InputShapeError, InputValueError, ParameterError,
                                     SolverError)
from mocap_nodes.core.types import CameraIntrinsics

K = CameraIntrinsics(fx=600.0, fy=610.0, cx=320.0, cy=240.0, width=640, height=480).K


def _body(seed=3):
    """33 root-relative landmarks in camera axes [m], roughly person-sized."""
    rng = np.random.default_rng(seed)
    return rng.uniform([-0.3, -0.9, -0.15], [0.3, 0.9, 0.15], size=(33, 3))


def test_project_known_pixel():
    X = np.array([[0.1, -0.2, 2.0]])
    uv = project_cam_points(X, K)
    np.testing.assert_allclose(uv, [[320 + 600 * 0.05, 240 - 610 * 0.1]])
    T = np.eye(4)
    np.testing.assert_allclose(project_points(X, K, T), uv)
    intr = CameraIntrinsics(fx=600.0, fy=610.0, cx=320.0, cy=240.0, width=640, height=480)
    np.testing.assert_allclose(project_cam_points(X, intr), uv)  # intrinsics object accepted


def test_project_behind_camera():
    X = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    with pytest.raises(InputValueError, match="behind"):
        project_cam_points(X, K)
    uv = project_cam_points(X, K, allow_behind=True)
    assert np.all(np.isnan(uv[0])) and np.allclose(uv[1], [320, 240])


def test_look_at_axes_and_projection():
    eye, target = np.array([0.0, -5.0, 1.0]), np.array([0.0, 0.0, 1.0])
    T_cw = look_at(eye, target)
    np.testing.assert_allclose(transform_points(T_cw, eye), 0.0, atol=1e-12)
    np.testing.assert_allclose(transform_points(T_cw, target), [0, 0, 5.0], atol=1e-12)
    # world +z (up) appears upwards in the image (smaller v), world +x to the right
    uv = project_points(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [1.0, 0.0, 1.0]]), K, T_cw)
    assert uv[1, 1] < uv[0, 1] and uv[2, 0] > uv[0, 0]
    np.testing.assert_allclose(invert_transform(T_cw) @ T_cw, np.eye(4), atol=1e-12)
    assert np.linalg.det(T_cw[:3, :3]) == pytest.approx(1.0)


def test_look_at_degenerate():
    with pytest.raises(ParameterError):
        look_at([1, 2, 3], [1, 2, 3])
    with pytest.raises(ParameterError):
        look_at([0, 0, 5], [0, 0, 0])  # looking straight down along -up


def test_transform_checks():
    with pytest.raises(InputShapeError):
        transform_points(np.eye(3), np.zeros(3))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InputValueError):
        transform_points(bad, np.zeros(3))
    with pytest.raises(InputShapeError):
        project_cam_points(np.zeros((3, 2)), K)


@pytest.mark.parametrize("t_true", [(0.0, 0.0, 3.0), (0.4, -0.3, 2.2), (-1.0, 0.5, 6.0)])
def test_root_translation_exact_on_noise_free_data(t_true):
    X = _body()
    uv = project_cam_points(X + np.array(t_true), K)
    conf = np.random.default_rng(0).uniform(0.2, 1.0, size=33)
    t = solve_root_translation(X, uv, conf, K)
    np.testing.assert_allclose(t, t_true, atol=1e-9)
    two = np.zeros(33)
    two[[3, 20]] = 1.0  # the minimum: two distinct valid points
    np.testing.assert_allclose(solve_root_translation(X, uv, two, K), t_true, atol=1e-9)
    # linear step alone is exact too on noise-free data
    np.testing.assert_allclose(solve_root_translation(X, uv, conf, K, gauss_newton_iters=0),
                               t_true, atol=1e-9)


def test_root_translation_gauss_newton_reduces_pixel_error_with_noise():
    rng = np.random.default_rng(11)
    X = _body()
    t_true = np.array([0.2, 0.1, 2.0])
    uv = project_cam_points(X + t_true, K) + rng.normal(scale=2.0, size=(33, 2))
    conf = np.ones(33)

    def cost(t):
        return float(np.sum((project_cam_points(X + t, K) - uv) ** 2))

    t_lin = solve_root_translation(X, uv, conf, K, gauss_newton_iters=0)
    t_gn = solve_root_translation(X, uv, conf, K, gauss_newton_iters=3)
    assert cost(t_gn) <= cost(t_lin)
    assert np.linalg.norm(t_gn - t_true) < 0.05


def test_root_translation_ignores_zero_confidence_outliers():
    X = _body()
    t_true = np.array([0.1, 0.0, 3.0])
    uv = project_cam_points(X + t_true, K)
    uv[:5] += 300.0  # gross outliers ...
    conf = np.ones(33)
    conf[:5] = 0.0   # ... that the detector flagged as dropped
    uv[5] = np.nan   # and a NaN pixel with confidence 1 is invalid too
    np.testing.assert_allclose(solve_root_translation(X, uv, conf, K), t_true, atol=1e-9)


def test_root_translation_degenerate_inputs():
    X = _body()
    uv = project_cam_points(X + [0, 0, 3.0], K)
    with pytest.raises(InputValueError, match="at least 2"):
        solve_root_translation(X, uv, np.zeros(33), K)
    one = np.zeros(33)
    one[4] = 1.0
    with pytest.raises(InputValueError, match="got 1"):
        solve_root_translation(X, uv, one, K)
    # two valid points at the same spot: depth is unobservable -> rank deficient
    X2 = X.copy()
    X2[1] = X2[0]
    uv2 = project_cam_points(X2 + [0, 0, 3.0], K)
    two = np.zeros(33)
    two[:2] = 1.0
    with pytest.raises(SolverError):
        solve_root_translation(X2, uv2, two, K)
    with pytest.raises(InputShapeError, match="expected"):
        solve_root_translation(X, uv[:30], np.ones(33), K)
    with pytest.raises(InputValueError):
        solve_root_translation(X, uv, -np.ones(33), K)
    with pytest.raises(InputShapeError):
        solve_root_translation(X, uv, np.ones(33), K[:2])


def test_check_transform_rejects_reflections_and_non_rotations():
    T = np.eye(4)
    T[0, 0] = -1.0  # orthogonal, det -1
    with pytest.raises(InputValueError):
        check_transform("T", T)
    T = np.eye(4)
    T[0, 1] = 0.01  # not orthogonal
    with pytest.raises(InputValueError):
        check_transform("T", T)
    T = np.eye(4)
    T[3, 0] = 1e-3  # bad last row
    with pytest.raises(InputValueError):
        check_transform("T", T)


def test_skew_is_the_cross_product_batched():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", skew(a), b), np.cross(a, b), atol=1e-12)
    np.testing.assert_allclose(skew(a[0]) @ b[0], np.cross(a[0], b[0]), atol=1e-12)


def test_cross_equals_numpy_cross_with_broadcasting():
    rng = np.random.default_rng(3)
    for sa, sb in (((3,), (3,)), ((40, 3), (3,)), ((3,), (40, 3)), ((5, 40, 3), (40, 3)), ((2, 1, 3), (4, 3))):
        a, b = rng.normal(size=sa), rng.normal(size=sb)
        np.testing.assert_array_equal(cross(a, b), np.cross(a, b))
    assert cross([1, 0, 0], [0, 1, 0]).tolist() == [0.0, 0.0, 1.0]
