"""Generic structured array <-> PointCloud2, and the keypoint wire format."""
import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from mocap_nodes.core.errors import InputShapeError, InputValueError
from mocap_nodes.core.ids import encode_id
from mocap_nodes.core.types import KeypointFrame, PersonKeypoints
from mocap_nodes.ros_io.keypoints import KEYPOINT_FIELDS, keypoint_frame_to_msg, msg_to_keypoint_frame
from mocap_nodes.ros_io.pointcloud import array_to_pointcloud2, pointcloud2_to_array
from mocap_nodes.ros_io.stamps import ns_to_stamp, stamp_to_ns

ALL = np.dtype({"names": ["a", "b", "c", "d", "e", "f", "g", "h"],
                "formats": ["i1", "u1", "<i2", "<u2", "<i4", "<u4", "<f4", "<f8"],
                "offsets": [0, 1, 2, 4, 8, 12, 16, 24], "itemsize": 40})


def _sample(n, dtype=ALL, seed=0):
    rng = np.random.default_rng(seed)
    arr = np.zeros(n, dtype)
    for name in dtype.names:
        ft = dtype.fields[name][0]
        if ft.kind == "f":
            arr[name] = rng.normal(size=n)
        else:
            info = np.iinfo(ft)
            arr[name] = rng.integers(info.min, info.max, size=n, endpoint=True)
    return arr


def test_roundtrip_all_types_and_layout():
    arr = _sample(17)
    msg = array_to_pointcloud2(arr, Header(frame_id="f"), is_dense=True)
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, 17, 40, 680)
    assert [f.datatype for f in msg.fields] == [PointField.INT8, PointField.UINT8, PointField.INT16,
                                                 PointField.UINT16, PointField.INT32, PointField.UINT32,
                                                 PointField.FLOAT32, PointField.FLOAT64]
    assert [f.offset for f in msg.fields] == [0, 1, 2, 4, 8, 12, 16, 24]
    assert not msg.is_bigendian and msg.is_dense and len(msg.data) == 680
    back = pointcloud2_to_array(msg)
    assert back.dtype.names == ALL.names
    for n in ALL.names:
        np.testing.assert_array_equal(back[n], arr[n])


def test_roundtrip_2d_and_row_padding():
    arr = _sample(12).reshape(3, 4)
    msg = array_to_pointcloud2(arr)
    assert (msg.height, msg.width) == (3, 4)
    np.testing.assert_array_equal(pointcloud2_to_array(msg)["f"], arr["f"])
    # a producer with padded rows (row_step > width * point_step) must still parse
    step = msg.point_step * 4
    padded = b"".join(bytes(msg.data[r * step:(r + 1) * step]) + b"\0" * 8 for r in range(3))
    msg.row_step, msg.data = step + 8, padded
    np.testing.assert_array_equal(pointcloud2_to_array(msg)["h"], arr["h"])


def test_big_endian_input():
    be = np.dtype({"names": ["x", "i"], "formats": [">f4", ">u2"], "offsets": [0, 4], "itemsize": 8})
    arr = np.zeros(3, be)
    arr["x"], arr["i"] = [1.5, -2.0, 3.25], [1, 258, 65535]
    msg = PointCloud2(height=1, width=3, point_step=8, row_step=24, is_bigendian=True,
                      fields=[PointField(name="x", offset=0, datatype=PointField.FLOAT32, count=1),
                              PointField(name="i", offset=4, datatype=PointField.UINT16, count=1)])
    msg.data = arr.tobytes()
    back = pointcloud2_to_array(msg)
    np.testing.assert_array_equal(back["x"], [1.5, -2.0, 3.25])
    np.testing.assert_array_equal(back["i"], [1, 258, 65535])


def test_malformed_clouds():
    msg = array_to_pointcloud2(_sample(5))
    short = PointCloud2(header=msg.header, height=1, width=5, fields=msg.fields, point_step=40,
                        row_step=200, is_dense=False)
    short.data = bytes(msg.data)[:-1]
    with pytest.raises(InputShapeError, match="expected row_step\\*height = 200"):
        pointcloud2_to_array(short)
    bad_type = PointCloud2(height=1, width=1, point_step=4, row_step=4,
                           fields=[PointField(name="q", offset=0, datatype=42, count=1)])
    bad_type.data = b"\0" * 4
    with pytest.raises(InputValueError, match="unknown PointField datatype"):
        pointcloud2_to_array(bad_type)
    outside = PointCloud2(height=1, width=1, point_step=4, row_step=4,
                          fields=[PointField(name="q", offset=2, datatype=PointField.FLOAT32, count=1)])
    outside.data = b"\0" * 4
    with pytest.raises(InputShapeError, match="offset"):
        pointcloud2_to_array(outside)
    overlap = PointCloud2(height=1, width=1, point_step=8, row_step=8,   # v on u's bytes
                          fields=[PointField(name="u", offset=0, datatype=PointField.FLOAT32, count=1),
                                  PointField(name="v", offset=2, datatype=PointField.FLOAT32, count=1)])
    overlap.data = b"\0" * 8
    with pytest.raises(InputShapeError, match="overlaps field 'u'"):
        pointcloud2_to_array(overlap)
    overlap.fields[1].offset = 4                                         # adjacent: fine
    assert pointcloud2_to_array(overlap).dtype.names == ("u", "v")
    with pytest.raises(InputValueError, match="missing \\['zz'\\]"):
        pointcloud2_to_array(msg, required=["a", "zz"])
    with pytest.raises(InputValueError):
        array_to_pointcloud2(np.zeros(3))


def _person(pid, seed, with_abs=True):
    rng = np.random.default_rng(seed)
    return PersonKeypoints(pid, rng.uniform(0, 640, (33, 2)), rng.uniform(0, 1, 33),
                           rng.normal(size=(33, 3)), rng.normal(size=(33, 3)) + [0, 0, 3] if with_abs else None)


def test_keypoint_frame_roundtrip():
    frame = KeypointFrame(1_700_000_000_123_456_789, "cam_optical", [_person("abcde", 0), _person("zzzzz", 1, False)])
    msg = keypoint_frame_to_msg(frame)
    assert [f.name for f in msg.fields] == list(KEYPOINT_FIELDS)
    assert [f.datatype for f in msg.fields] == [PointField.FLOAT32] * 9 + [PointField.UINT16, PointField.UINT32]
    assert (msg.height, msg.width, msg.is_dense) == (1, 66, False)
    assert msg.header.frame_id == "cam_optical" and stamp_to_ns(msg.header.stamp) == frame.stamp_ns
    arr = pointcloud2_to_array(msg)
    assert arr["person"][0] == encode_id("abcde") and arr["person"][33] == encode_id("zzzzz")
    np.testing.assert_array_equal(arr["landmark"][:33], np.arange(33))
    assert np.all(np.isnan(arr["x"][33:]))
    back = msg_to_keypoint_frame(msg)
    assert [p.person_id for p in back.persons] == ["abcde", "zzzzz"]
    np.testing.assert_allclose(back.persons[0].uv_px, frame.persons[0].uv_px, rtol=1e-6)
    np.testing.assert_allclose(back.persons[0].xyz_cam_m, frame.persons[0].xyz_cam_m, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(back.persons[1].xyz_rel_cam_m, frame.persons[1].xyz_rel_cam_m, rtol=1e-6, atol=1e-6)
    assert back.persons[1].xyz_cam_m is None


def test_empty_frame_and_header_override():
    msg = keypoint_frame_to_msg(KeypointFrame(5, "x", []), Header(stamp=ns_to_stamp(42), frame_id="cam"))
    assert msg.width == 0 and len(msg.data) == 0 and stamp_to_ns(msg.header.stamp) == 42
    assert msg_to_keypoint_frame(msg).persons == []


def test_incomplete_person_rejected():
    msg = keypoint_frame_to_msg(KeypointFrame(0, "c", [_person("abcde", 2)]))
    arr = pointcloud2_to_array(msg)[:-1]
    bad = array_to_pointcloud2(arr, msg.header)
    with pytest.raises(InputValueError, match="landmarks 0..32"):
        msg_to_keypoint_frame(bad)


def test_keypoint_cloud_field_types_size_and_point_step_are_checked():
    from mocap_nodes.ros_io.keypoints import MAX_PERSONS
    arr = pointcloud2_to_array(keypoint_frame_to_msg(KeypointFrame(0, "c", [_person("abcde", 2)])))
    floaty = np.zeros(arr.shape, [(n, "<f4") for n in arr.dtype.names])   # person as float32
    for n in arr.dtype.names:
        floaty[n] = arr[n]
    with pytest.raises(InputValueError, match="integer type"):
        msg_to_keypoint_frame(array_to_pointcloud2(floaty))
    crowd = np.concatenate([arr] * (MAX_PERSONS + 1))
    crowd["person"] = np.repeat(np.arange(MAX_PERSONS + 1), len(arr))
    with pytest.raises(InputShapeError, match="persons"):
        msg_to_keypoint_frame(array_to_pointcloud2(crowd))
    msg = keypoint_frame_to_msg(KeypointFrame(0, "c", [_person("abcde", 2)]))
    msg.point_step = 2 ** 31
    with pytest.raises(InputShapeError, match="point_step"):
        pointcloud2_to_array(msg)


def test_incomplete_person_left_out_when_asked():
    # with on_bad_person, a person with a missing / duplicated landmark or an invalid id code
    # is reported and left out; the other persons of the message are kept
    msg = keypoint_frame_to_msg(KeypointFrame(0, "c", [_person("abcde", 2), _person("fghij", 3), _person("klmno", 4)]))
    arr = pointcloud2_to_array(msg)
    arr["landmark"][33 + 5] = 4                 # fghij: landmark 4 twice, 5 missing
    arr["person"][66:] = 26 ** 5 + 7            # klmno's code -> outside the id space
    bad = array_to_pointcloud2(arr, msg.header)
    reported = []
    frame = msg_to_keypoint_frame(bad, on_bad_person=lambda code, exc: reported.append((code, type(exc))))
    assert [p.person_id for p in frame.persons] == ["abcde"]
    assert reported == [(encode_id("fghij"), InputValueError), (26 ** 5 + 7, InputValueError)]
    with pytest.raises(InputValueError):
        msg_to_keypoint_frame(bad)


def test_camera_info_round_trip_with_distortion_and_bad_ones():
    from mocap_nodes.core.errors import InputShapeError
    from mocap_nodes.core.types import CameraIntrinsics
    from mocap_nodes.ros_io.camera_info import camera_info_from_intrinsics, intrinsics_from_camera_info
    for D, model in (((), "plumb_bob"), ((-0.2, 0.05, 0.001, 0.0, -0.01), "plumb_bob"),
                     ((-0.2, 0.05, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0), "rational_polynomial")):
        intr = CameraIntrinsics(600.0, 610.0, 320.0, 240.0, 640, 480, D)
        msg = camera_info_from_intrinsics(intr, 5, "cam")
        assert msg.distortion_model == model
        back = intrinsics_from_camera_info(msg)
        assert back.K.tolist() == intr.K.tolist() and back.dist_coeffs == pytest.approx(D)
    msg = camera_info_from_intrinsics(CameraIntrinsics(600.0, 610.0, 320.0, 240.0, 640, 480), 5, "cam")
    msg.distortion_model, msg.d = "equidistant", [0.1, 0.0, 0.0, 0.0]   # fisheye: rectify first
    with pytest.raises(InputValueError, match="distortion_model"):
        intrinsics_from_camera_info(msg)
    msg.distortion_model, msg.d = "plumb_bob", [0.1, 0.0, 0.0]
    with pytest.raises(InputShapeError):
        intrinsics_from_camera_info(msg)
    msg.d = [float("nan")] * 5
    with pytest.raises(InputValueError):
        intrinsics_from_camera_info(msg)
    msg.d = [0.0] * 5
    msg.k[2] = -5000.0                                # principal point far outside the image
    with pytest.raises(InputValueError, match="principal point"):
        intrinsics_from_camera_info(msg)
    msg.k[2] = 320.0
    for f in (1e300, 1e-300, 1.0):                    # no lens: a wrong K
        msg.k[0] = f
        with pytest.raises(InputValueError, match="implausible"):
            intrinsics_from_camera_info(msg)
    msg.k[0] = 130.0                                  # a 135 deg wide angle is fine
    assert intrinsics_from_camera_info(msg).fx == 130.0


def test_camera_info_binning_roi_skew_and_implausible_distortion():
    """REP-104 binning / ROI give the intrinsics of the published image; a skewed or
    non-normalised K, an ROI outside the sensor and a D that does not map the image (a
    coefficient of 1e6; a barrel model that folds back before the corners) are refused."""
    from mocap_nodes.core.distortion import check_distortion_over_image
    from mocap_nodes.core.types import CameraIntrinsics
    from mocap_nodes.ros_io.camera_info import camera_info_from_intrinsics, intrinsics_from_camera_info
    full = camera_info_from_intrinsics(CameraIntrinsics(1000.0, 1010.0, 640.0, 480.0, 1280, 960), 5, "cam")
    full.binning_x = full.binning_y = 2                 # a driver binning 2x2: 640x480 images
    i = intrinsics_from_camera_info(full)
    assert (i.fx, i.fy, i.cx, i.cy, i.width, i.height) == (500.0, 505.0, 320.0, 240.0, 640, 480)
    full.roi.x_offset, full.roi.y_offset, full.roi.width, full.roi.height = 320, 160, 640, 480
    i = intrinsics_from_camera_info(full)                # ROI, then binning: 320x240 images
    assert (i.fx, i.cx, i.cy, i.width, i.height) == (500.0, 160.0, 160.0, 320, 240)
    full.roi.width = 1000                               # 320 + 1000 > 1280
    with pytest.raises(InputValueError, match="roi"):
        intrinsics_from_camera_info(full)
    msg = camera_info_from_intrinsics(CameraIntrinsics(500.0, 500.0, 320.0, 240.0, 640, 480), 5, "cam")
    for index, value in ((1, 300.0), (8, 0.0), (6, 1.0)):
        bad = camera_info_from_intrinsics(CameraIntrinsics(500.0, 500.0, 320.0, 240.0, 640, 480), 5, "cam")
        bad.k[index] = value
        with pytest.raises(InputValueError, match="pinhole matrix"):
            intrinsics_from_camera_info(bad)
    K = CameraIntrinsics(500.0, 500.0, 320.0, 240.0, 640, 480).K
    for D in ((-0.3, 0.1, 0.0, 0.0, 0.0), (0.5, 0.0, 0.0, 0.0, 0.0), (-0.2, 0.05, 0.001, 0.0, -0.01)):
        assert check_distortion_over_image(K, D, 640, 480) is not None          # real lenses
    for D in ((1e6, 0.0, 0.0, 0.0, 0.0), (-0.45, 0.25, 0.0, 0.0, -0.08)):
        msg.d = list(D)
        with pytest.raises(InputValueError, match="do not map"):
            intrinsics_from_camera_info(msg)


def test_scene_inputs_of_the_physics_node_are_range_checked():
    # a root correction of 1e6 m, a contact point at 1e30 m, a probability of 7: refused
    # (the physics node counts scene_bad) instead of moving the published body
    from mocap_nodes.ros_io.physics import scene_contacts_from_cloud
    from mocap_nodes.ros_io.scene import BODY_CONTACT_DTYPE, correction_msg, msg_to_correction
    corr, scale = msg_to_correction(correction_msg(0, "w", np.array([0.1, 0.0, -0.2]), 1.05))
    assert corr.tolist() == pytest.approx([0.1, 0.0, -0.2]) and scale == pytest.approx(1.05)
    for bad in (np.array([1e6, 0.0, 0.0]), np.array([np.nan, 0.0, 0.0])):
        with pytest.raises(InputValueError, match="root correction"):
            msg_to_correction(correction_msg(0, "w", bad, 1.0))
    a = np.zeros(3, BODY_CONTACT_DTYPE)
    a["nz"], a["probability"], a["contact"] = -1.0, 0.9, True
    assert len(scene_contacts_from_cloud(a, "abcde")["probability"]) == 3
    for bad_scale in (np.nan, -1.0, 0.0):
        with pytest.raises(InputValueError, match="scale"):
            msg_to_correction(correction_msg(0, "w", np.zeros(3), bad_scale))
    # a contact flag other than 0 / 1, a contact 100 m from the scene surface: refused
    for field, value in (("x", 1e30), ("probability", 7.0), ("nz", 0.0), ("signed_distance", np.nan),
                         ("contact", 9), ("signed_distance", -100.0)):
        b = a.copy()
        b[field][1] = value
        with pytest.raises(InputValueError, match="implausible"):
            scene_contacts_from_cloud(b, "abcde")
