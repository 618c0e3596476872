"""ArUco object pose on synthetic images rendered through known intrinsics and pose."""
import cv2
import numpy as np
import pytest
from transforms3d.euler import euler2mat

from mocap_nodes.core.aruco import (DIST_COEFF_LENGTHS, ArucoPoseEstimator, check_dist_coeffs, marker_object_points,
                                    pinhole_dist_coeffs)
from mocap_nodes.core.errors import InputShapeError, InputValueError, ParameterError

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
LENGTH = 0.08  # marker side [m]


def render(T_cam_marker: np.ndarray, marker_id: int = 7, dictionary=cv2.aruco.DICT_4X4_50) -> np.ndarray:
    """Grey 640x480 image of one marker (with a white quiet zone) seen at T_cam_marker."""
    d = cv2.aruco.getPredefinedDictionary(dictionary)
    n, border = 200, 50
    tex = np.full((n + 2 * border, n + 2 * border), 255, np.uint8)
    tex[border:border + n, border:border + n] = cv2.aruco.generateImageMarker(d, marker_id, n)
    # texture pixel (u, v) -> marker-plane point (x right, y up) [m]; pixel centres at
    # integers, so the marker spans [border - 0.5, border + n - 0.5]
    s, c = LENGTH / n, border + n / 2 - 0.5
    A = np.array([[s, 0.0, -c * s], [0.0, -s, c * s], [0.0, 0.0, 1.0]])
    H = K @ np.column_stack([T_cam_marker[:3, 0], T_cam_marker[:3, 1], T_cam_marker[:3, 3]]) @ A
    return cv2.warpPerspective(tex, H / H[2, 2], (640, 480), flags=cv2.INTER_LINEAR, borderValue=128)


def pose(rx, ry, rz, t):
    T = np.eye(4)
    T[:3, :3] = euler2mat(rx, ry, rz)
    T[:3, 3] = t
    return T


@pytest.mark.parametrize("T_true", [
    pose(np.pi, 0.0, 0.0, [0.0, 0.0, 0.8]),            # facing the camera
    pose(np.pi + 0.5, 0.3, 0.2, [0.1, -0.05, 1.0]),    # tilted, off-centre
    pose(np.pi - 0.4, -0.5, 1.0, [-0.12, 0.08, 0.7]),
])
@pytest.mark.parametrize("dictionary", ["DICT_4X4_50", "DICT_APRILTAG_36h11"])   # ArUco and AprilTag markers
def test_pose_recovered(T_true, dictionary):
    est = ArucoPoseEstimator(LENGTH, dictionary, marker_id=7)
    poses = est.detect(render(T_true, dictionary=getattr(cv2.aruco, dictionary)), K)
    assert len(poses) == 1 and poses[0].marker_id == 7
    T = poses[0].T_cam_marker
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.01            # [m]
    ang = np.arccos(np.clip((np.trace(T[:3, :3].T @ T_true[:3, :3]) - 1) / 2, -1, 1))
    assert np.degrees(ang) < 3.0
    assert poses[0].reprojection_error_px < 1.0


def test_object_offset_and_id_filter():
    T_true = pose(np.pi + 0.2, 0.1, 0.0, [0.0, 0.02, 0.9])
    T_mo = pose(0, 0, 0, [0.0, 0.0, -0.05])  # object centre 5 cm behind the marker
    img = render(T_true)
    T = ArucoPoseEstimator(LENGTH, marker_id=7, T_marker_object=T_mo).object_pose(img, K)
    assert np.linalg.norm(T[:3, 3] - (T_true @ T_mo)[:3, 3]) < 0.01
    assert ArucoPoseEstimator(LENGTH, marker_id=3).object_pose(img, K) is None   # other id
    assert ArucoPoseEstimator(LENGTH).object_pose(np.full((480, 640), 200, np.uint8), K) is None


def test_two_marker_ids_without_a_marker_id_are_ambiguous():
    """Any id accepted (marker_id None / -1) and markers 3 and 7 in one image: which is the
    object's is unknown (an error, not the better-fitting one); with the id set, that one."""
    from mocap_nodes.core.aruco import AmbiguousMarkers
    a, b = render(pose(np.pi, 0.0, 0.0, [-0.15, 0.0, 0.8]), 7), render(pose(np.pi, 0.0, 0.0, [0.15, 0.0, 0.8]), 3)
    img = np.where(np.abs(a.astype(int) - 128) > np.abs(b.astype(int) - 128), a, b).astype(np.uint8)
    assert sorted(p.marker_id for p in ArucoPoseEstimator(LENGTH).detect(img, K)) == [3, 7]
    with pytest.raises(AmbiguousMarkers, match="ids 3, 7"):
        ArucoPoseEstimator(LENGTH, marker_id=-1).object_pose(img, K)
    for mid, x in ((7, -0.15), (3, 0.15)):
        T = ArucoPoseEstimator(LENGTH, marker_id=mid).object_pose(img, K)
        assert abs(T[0, 3] - x) < 0.01
    assert ArucoPoseEstimator(LENGTH).object_pose(a, K) is not None      # one id: no ambiguity


def test_bad_inputs():
    with pytest.raises(ParameterError):
        ArucoPoseEstimator(LENGTH, "NOT_A_DICT")
    with pytest.raises(ParameterError):
        ArucoPoseEstimator(-0.1)
    est = ArucoPoseEstimator(LENGTH)
    with pytest.raises(InputShapeError):
        est.detect(np.zeros((4, 4, 4), np.uint8), K)
    with pytest.raises(InputShapeError):
        est.detect(np.zeros((48, 64), np.uint8), np.eye(2))
    assert marker_object_points(0.1).shape == (4, 3)


def test_bad_images_and_distortion_are_mocap_errors():
    """What OpenCV asserts on (empty image, a distortion length it does not take) is a clear
    MocapError, and so is a cv2.error that still comes out of OpenCV."""
    est = ArucoPoseEstimator(LENGTH, marker_id=7)
    img = render(pose(np.pi + 0.2, 0.1, 0.0, [0.05, 0.02, 0.9]))
    for bad in (np.zeros((0, 0), np.uint8), np.zeros((0, 640, 3), np.uint8)):
        with pytest.raises(InputShapeError, match="H, W > 0"):
            est.detect(bad, K)
    with pytest.raises(InputValueError, match="uint8"):
        est.detect(img.astype(np.float32), K)
    with pytest.raises(InputValueError, match="fx, fy > 0"):
        est.detect(img, np.full((3, 3), np.nan))
    with pytest.raises(InputShapeError, match="got 3"):
        est.detect(img, K, [0.01, 0.0, 0.0])        # OpenCV: undistortPoints assertion
    with pytest.raises(InputValueError, match="finite"):
        est.detect(img, K, [np.nan, 0.0, 0.0, 0.0, 0.0])
    p0 = est.object_pose(img, K)
    for n in DIST_COEFF_LENGTHS:                     # every length OpenCV takes (zeros: the same pose)
        assert np.allclose(est.object_pose(img, K, np.zeros(n)), p0, atol=1e-6)

    class Failing:
        def detectMarkers(self, image):
            return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(0)).detectMarkers(np.zeros((0, 0), np.uint8))
    est.detector = Failing()
    with pytest.raises(InputValueError, match="OpenCV rejected the input: !_image.empty"):
        est.detect(img, K)


def test_pinhole_dist_coeffs_of_camera_info_models():
    """plumb_bob / rational_polynomial D are OpenCV's; an all-zero or empty D is none whatever
    the model; any other model (fisheye) with a non-zero D is refused, as is a bad length."""
    d5 = [0.1, -0.05, 0.001, 0.002, 0.01]
    assert np.array_equal(pinhole_dist_coeffs("plumb_bob", d5), d5)
    assert pinhole_dist_coeffs("rational_polynomial", np.r_[d5, 0.0, 0.0, 0.001]).shape == (8,)
    for model, d in (("plumb_bob", []), ("", []), ("equidistant", [0.0] * 4), ("", [0.0] * 5)):
        assert pinhole_dist_coeffs(model, d) is None
    for model in ("equidistant", "fisheye", ""):
        with pytest.raises(InputValueError, match="distortion_model"):
            pinhole_dist_coeffs(model, [0.3, 0.1, 0.05, 0.02])
    with pytest.raises(InputShapeError):
        pinhole_dist_coeffs("plumb_bob", [0.1, 0.0, 0.0])
    assert check_dist_coeffs(None) is None and check_dist_coeffs([]) is None
