"""keypoint_node over real rclpy / DDS in-process: images in, keypoints out (stamps match),
bad input never crashes, config YAML == declared parameters."""
import cv2
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
from std_msgs.msg import Header, String
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from skimage import data

from mocap_nodes.core.errors import ModelNotFoundError, ParameterError
from mocap_nodes.core.ids import decode_id
from mocap_nodes.nodes.keypoint_node import PARAMETERS, KeypointNode
from mocap_nodes.ros_io.keypoints import msg_to_keypoint_frame
from mocap_nodes.ros_io.stamps import ns_to_stamp, stamp_to_ns
from mocap_nodes.ros_io.pointcloud import pointcloud2_to_array
from node_harness import NodeHarness, assert_config_yaml_matches
from test_keypoint_models import dot_heatmap_model

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def test_yaml_keys_equal_declared_parameters():
    assert_config_yaml_matches("keypoint.yaml", "keypoint_node", PARAMETERS)


class Harness(NodeHarness):
    def __init__(self, ctx, **params):
        super().__init__(ctx, KeypointNode, "kp_test_peer", params, spin_period=0.05, default_timeout=20.0)
        self.kp, self.ids, self.diag = [], [], []
        self.peer.create_subscription(PointCloud2, "/mocap/keypoints", self.kp.append, RELIABLE)
        self.peer.create_subscription(String, "/humans/bodies/tracked", self.ids.append, RELIABLE)
        self.peer.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, 10)
        self.pub_img = self.peer.create_publisher(Image, "image", RELIABLE)
        self.pub_cmp = self.peer.create_publisher(CompressedImage, "image/compressed", RELIABLE)
        self.pub_info = self.peer.create_publisher(CameraInfo, "camera_info", RELIABLE)

    def wait_matched(self):
        assert self.spin_until(lambda: self.pub_img.get_subscription_count() + self.pub_cmp.get_subscription_count() > 0
                               and self.node.pub_kp.get_subscription_count() > 0, 10.0)

    def burst(self, rgb, n: int, first_stamp_ns: int) -> dict:
        """Publish ``n`` images at once (stamps from ``first_stamp_ns``) once matched; the
        node's counters (live) for the caller's waits."""
        self.wait_matched()
        for i in range(n):
            self.pub_img.publish(image_msg(rgb, first_stamp_ns + i))
        return self.node.counters


def image_msg(rgb, stamp_ns, encoding="rgb8", frame="cam_optical"):
    if encoding == "bgr8":
        buf = rgb[..., ::-1].copy()
    else:
        buf = rgb
    m = Image(header=Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame), height=rgb.shape[0],
              width=rgb.shape[1], encoding=encoding, is_bigendian=0, step=rgb.shape[1] * 3)
    m.data = buf.tobytes()
    return m


def camera_info(w=512, h=512, f=600.0):
    ci = CameraInfo(width=w, height=h)
    ci.k = [f, 0.0, w / 2, 0.0, f, h / 2, 0.0, 0.0, 1.0]
    return ci


@pytest.fixture
def astronaut():
    return np.ascontiguousarray(data.astronaut())


def test_node_publishes_keypoints_with_image_stamp(ros_context, astronaut):
    h = Harness(ros_context, id_seed=4)
    try:
        h.wait_matched()
        h.pub_info.publish(camera_info())
        assert h.spin_until(lambda: h.node.intrinsics is not None, 5.0)
        stamp = 1_234_567_890_123
        h.pub_img.publish(image_msg(astronaut, stamp, "bgr8"))
        assert h.spin_until(lambda: len(h.kp) >= 1 and len(h.ids) >= 1)
        msg = h.kp[0]
        assert stamp_to_ns(msg.header.stamp) == stamp and msg.header.frame_id == "cam_optical"
        assert msg.width == 33
        frame = msg_to_keypoint_frame(msg)
        p = frame.persons[0]
        assert np.hypot(*(p.uv_px[0] - (222.3, 127.0))) < 12.0            # nose
        assert p.xyz_cam_m is not None and np.all(np.isfinite(p.xyz_cam_m))
        assert 0.5 < p.xyz_cam_m[0, 2] < 10.0                              # in front of the camera
        np.testing.assert_allclose(p.xyz_cam_m - p.xyz_cam_m[[23, 24]].mean(0), p.xyz_rel_cam_m, atol=1e-5)
        assert h.ids[0].data == p.person_id and len(p.person_id) == 5
        # a second frame: tracking keeps the id; stamp follows the new image
        h.pub_img.publish(image_msg(astronaut, stamp + 33_000_000))
        assert h.spin_until(lambda: len(h.kp) >= 2)
        assert stamp_to_ns(h.kp[1].header.stamp) == stamp + 33_000_000
        assert msg_to_keypoint_frame(h.kp[1]).persons[0].person_id == p.person_id
        assert h.node.pipeline.stats["detector_runs"] == 1
        assert h.spin_until(lambda: len(h.diag) >= 1, 5.0)
        keys = {kv.key for kv in h.diag[-1].status[0].values}
        assert {"input_fps", "processed_fps", "dropped_frames", "inference_ms"} <= keys
    finally:
        h.close()


def test_node_image_just_before_the_first_camera_info_waits_for_it(ros_context, astronaut):
    # the first image of a replay often comes before its camera_info: it gets metric 3D
    h = Harness(ros_context, id_seed=2)
    try:
        h.wait_matched()
        h.pub_img.publish(image_msg(astronaut, 10))
        h.spin_until(lambda: False, 0.1)
        h.pub_info.publish(camera_info())
        assert h.spin_until(lambda: len(h.kp) >= 1)
        assert np.all(np.isfinite(pointcloud2_to_array(h.kp[0])["x"])) and h.node.counters["no_camera_info"] == 0
    finally:
        h.close()


def test_node_without_camera_info_and_empty_frames(ros_context, astronaut):
    h = Harness(ros_context, id_seed=1)
    try:
        h.wait_matched()
        h.pub_img.publish(image_msg(astronaut, 10))
        assert h.spin_until(lambda: len(h.kp) >= 1 and len(h.ids) >= 1)
        arr = pointcloud2_to_array(h.kp[0])
        assert arr.size == 33 and np.all(np.isnan(arr["x"])) and np.all(np.isfinite(arr["rx"]))
        assert decode_id(int(arr["person"][0])) == h.ids[0].data
        assert h.node.counters["no_camera_info"] >= 1
        blank = np.zeros((240, 320, 3), np.uint8)
        h.pub_img.publish(image_msg(blank, 20))
        assert h.spin_until(lambda: len(h.kp) >= 2 and len(h.ids) >= 2)
        assert h.kp[1].width == 0 and stamp_to_ns(h.kp[1].header.stamp) == 20 and h.ids[1].data == ""
    finally:
        h.close()


def test_node_survives_bad_input(ros_context, astronaut):
    h = Harness(ros_context, id_seed=2)
    try:
        h.wait_matched()
        bad = image_msg(astronaut, 1)
        bad.encoding = "32FC1"
        short = image_msg(astronaut, 2)
        short.data = bytes(short.data)[:-7]
        step = image_msg(astronaut, 3)
        step.step = 100
        for i, m in enumerate((bad, short, step)):      # one at a time: the slot keeps only the latest
            h.pub_img.publish(m)
            assert h.spin_until(lambda: h.node.counters["bad_input"] >= i + 1, 10.0)
        assert h.kp == []
        badinfo = camera_info()
        badinfo.k = [0.0] * 9
        h.pub_info.publish(badinfo)
        assert h.spin_until(lambda: h.node.counters["bad_camera_info"] >= 1, 5.0)
        h.pub_img.publish(image_msg(astronaut, 4))                        # still alive
        assert h.spin_until(lambda: len(h.kp) >= 1)
        assert stamp_to_ns(h.kp[0].header.stamp) == 4
        assert h.node.diagnostics_status().level == DiagnosticStatus.WARN
    finally:
        h.close()


def test_node_compressed_and_yuv(ros_context, astronaut):
    h = Harness(ros_context, image_transport="compressed", id_seed=3)
    try:
        h.wait_matched()
        ok, jpg = cv2.imencode(".jpg", astronaut[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
        m = CompressedImage(header=Header(stamp=ns_to_stamp(77), frame_id="cam"), format="jpeg")
        m.data = jpg.tobytes()
        h.pub_cmp.publish(m)
        assert h.spin_until(lambda: len(h.kp) >= 1)
        assert stamp_to_ns(h.kp[0].header.stamp) == 77 and h.kp[0].width == 33
        assert "strict_jpeg" not in h.node.diagnostics_values()[2]  # simplejpeg is installed
    finally:
        h.close()


def test_strict_jpeg_without_simplejpeg_is_said(ros_context, monkeypatch):
    """A ROS install without simplejpeg cannot refuse corrupt JPEG data: the node says so
    (start-up warning, a /diagnostics value) instead of ignoring strict_jpeg silently."""
    import mocap_nodes.nodes.keypoint_node as kn
    monkeypatch.setattr(kn, "STRICT_JPEG_AVAILABLE", False)
    h = Harness(ros_context, image_transport="compressed", id_seed=3)
    try:
        assert h.node.diagnostics_values()[2]["strict_jpeg"].startswith("unavailable")
    finally:
        h.close()
    h = Harness(ros_context, image_transport="raw", id_seed=3)  # raw images: nothing to say
    try:
        assert "strict_jpeg" not in h.node.diagnostics_values()[2]
    finally:
        h.close()


def test_node_yuv422_input(ros_context, astronaut):
    from mocap_nodes.core.keypoints.image import encode_rgb_to_yuv422
    h = Harness(ros_context, id_seed=5)
    try:
        h.wait_matched()
        yuv = encode_rgb_to_yuv422(astronaut, "yuv422")
        m = Image(header=Header(stamp=ns_to_stamp(99), frame_id="cam"), height=512, width=512,
                  encoding="yuv422", is_bigendian=0, step=1024)
        m.data = yuv.tobytes()
        h.pub_img.publish(m)
        assert h.spin_until(lambda: len(h.kp) >= 1)
        p = msg_to_keypoint_frame(h.kp[0]).persons[0]
        assert np.hypot(*(p.uv_px[0] - (222.3, 127.0))) < 15.0
    finally:
        h.close()


def test_bad_parameters_and_model_path(ros_context, tmp_path):
    with pytest.raises(ModelNotFoundError, match="make models"):
        KeypointNode(context=ros_context, parameter_overrides=[
            Parameter("landmark_model", value=str(tmp_path / "missing.onnx"))]).destroy_node()
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ModelNotFoundError, match="cannot load ONNX model"):
        KeypointNode(context=ros_context, parameter_overrides=[Parameter("landmark_model", value=str(junk))])
    with pytest.raises(ParameterError):
        KeypointNode(context=ros_context, parameter_overrides=[Parameter("max_people", value=0)])
    with pytest.raises(ParameterError):
        KeypointNode(context=ros_context, parameter_overrides=[Parameter("image_transport", value="theora")])


def test_debug_image_dropped_frames_and_sim_time(ros_context, astronaut):
    h = Harness(ros_context, id_seed=6, publish_debug_image=True, use_sim_time=True, landmark_model="lite")
    dbg = []
    h.peer.create_subscription(Image, "debug_image", dbg.append, qos_profile_sensor_data)
    try:
        h.wait_matched()
        assert h.spin_until(lambda: h.node.pub_dbg.get_subscription_count() > 0, 10.0)
        for i in range(8):                                   # a burst: the one-frame slot drops some
            h.pub_img.publish(image_msg(astronaut, 1000 + i))
        c = h.node.counters
        assert h.spin_until(lambda: len(h.kp) >= 1 and stamp_to_ns(h.kp[-1].header.stamp) == 1007
                            and len(dbg) >= 1 and c["processed"] + c["dropped"] == c["received"]
                            and len(h.kp) == c["processed"], 20.0)
        # (the sensor-data subscription itself keeps at most 5 queued messages)
        assert 2 <= c["received"] <= 8 and c["processed"] + c["dropped"] == c["received"]
        assert c["dropped"] >= 1 and len(h.kp) == c["processed"]
        stamps = [stamp_to_ns(m.header.stamp) for m in h.kp]
        assert stamps == sorted(stamps) and stamps[-1] == 1007      # the latest frame is never dropped
        assert dbg[0].encoding == "bgr8" and (dbg[0].width, dbg[0].height) == (512, 512)
        assert stamp_to_ns(dbg[0].header.stamp) in stamps
        diff = np.frombuffer(bytes(dbg[0].data), np.uint8).reshape(512, 512, 3)[..., ::-1].astype(int) - astronaut
        assert np.count_nonzero(np.abs(diff).sum(2)) > 500          # something was drawn
        assert h.node.get_parameter("use_sim_time").value is True
        # a one-frame slot drops by design (live: the newest frame): no "falling behind";
        # the queue's figures are in the values
        status = h.node.diagnostics_status()
        vals = {kv.key: kv.value for kv in status.values}
        assert "falling behind" not in status.message, status.message
        assert vals["queue_depth"] == "0" and float(vals["queue_wait_ms_max"]) >= 0.0
    finally:
        h.close()


def test_a_deeper_queue_that_overflows_makes_the_status_warn(ros_context, astronaut):
    """queue_size > 1 (a replay: frames should not be lost): a drop makes /diagnostics WARN,
    "falling behind", for a while, and is warned."""
    h = Harness(ros_context, id_seed=8, landmark_model="lite", queue_size=2)
    try:
        c = h.burst(astronaut, 10, 2000)
        assert h.spin_until(lambda: c["received"] >= 4 and c["processed"] + c["dropped"] == c["received"]
                            and c["dropped"] >= 1, 20.0), dict(c)
        status = h.node.diagnostics_status()
        assert status.level >= DiagnosticStatus.WARN and "falling behind" in status.message, status.message
    finally:
        h.close()


def test_queue_size_keeps_a_burst_of_images(ros_context, astronaut):
    """queue_size > 1 (replay:=true): a burst the model cannot keep up with is delayed, not
    dropped; every image received is processed in order."""
    h = Harness(ros_context, id_seed=7, landmark_model="lite", queue_size=16)
    try:
        c = h.burst(astronaut, 8, 2000)
        assert h.spin_until(lambda: c["received"] >= 5 and len(h.kp) == c["received"]
                            and stamp_to_ns(h.kp[-1].header.stamp) == 2007, 30.0)
        assert c["dropped"] == 0 and c["processed"] == c["received"]
        stamps = [stamp_to_ns(m.header.stamp) for m in h.kp]
        assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    finally:
        h.close()


def test_node_with_user_heatmap_model(ros_context, tmp_path):
    """model_family heatmap_coco17 with a small COCO-17 heatmap ONNX model built here."""
    dot_heatmap_model(tmp_path / "dot.onnx")
    h = Harness(ros_context, model_family="heatmap_coco17", heatmap_model=str(tmp_path / "dot.onnx"),
                heatmap_use_detector=False, heatmap_mean=[0.0, 0.0, 0.0], heatmap_std=[1.0, 1.0, 1.0], id_seed=9)
    try:
        h.wait_matched()
        img = np.zeros((128, 96, 3), np.uint8)
        ys, xs = np.mgrid[:128, :96]
        img[..., 0] = (255 * np.exp(-((xs - 40.0) ** 2 + (ys - 70.0) ** 2) / 18.0)).astype(np.uint8)
        h.pub_img.publish(image_msg(img, 555))
        assert h.spin_until(lambda: len(h.kp) >= 1)
        arr = pointcloud2_to_array(h.kp[0])
        assert arr.size == 33 and stamp_to_ns(h.kp[0].header.stamp) == 555
        mapped = arr["confidence"] > 0
        assert mapped.sum() == 17 and np.all(np.isnan(arr["u"][~mapped]))
        assert np.abs(arr["u"][mapped] - 40.0).max() <= 4.0 and np.abs(arr["v"][mapped] - 70.0).max() <= 4.0
        assert np.all(np.isnan(arr["rx"]))
    finally:
        h.close()
    with pytest.raises(ParameterError, match="heatmap_model"):
        KeypointNode(context=ros_context, parameter_overrides=[Parameter("model_family", value="heatmap_coco17")])


@pytest.mark.parametrize("params", [
    dict(min_detection_score=1.5), dict(min_detection_score=1.5, heatmap_use_detector=True),
    dict(min_presence=0.0), dict(detect_interval=0), dict(lost_ttl=-1), dict(roi_refine_passes=6),
    dict(num_threads=0), dict(max_people=17), dict(diagnostics_period=float("inf")),
    dict(heatmap_std=[float("nan"), 1.0, 1.0]), dict(heatmap_std=[0.0, 1.0, 1.0]),
    dict(heatmap_mean=[float("nan"), 0.0, 0.0]), dict(tracked_topic="")])
def test_heatmap_family_validates_every_parameter(ros_context, tmp_path, params):
    """heatmap_coco17 checks the same ranges as blazepose (and a finite heatmap_mean/std > 0)
    at start-up, whether or not its pipeline uses the parameter."""
    model = str(dot_heatmap_model(tmp_path / "dot.onnx"))
    base = dict(model_family="heatmap_coco17", heatmap_model=model, heatmap_use_detector=False)
    with pytest.raises(ParameterError, match="|".join(list(params) + ["mean/std"])):
        KeypointNode(context=ros_context, parameter_overrides=[
            Parameter(k, value=v) for k, v in {**base, **params}.items()])


def test_transport_losses_are_counted_and_warned(ros_context):
    """The image subscription reports the RMW's message-lost events (best-effort samples
    that never arrived whole): counted, warned with the remedy, diagnostics WARN."""
    from types import SimpleNamespace

    from rclpy.event_handler import QoSSubscriptionEventType
    h = Harness(ros_context, id_seed=3)
    try:
        assert h.node.counters["image_lost_in_transport"] == 0
        assert not h.node.recent_transport_loss()
        subs = [s for s in h.node.subscriptions if s.topic_name == "/image"]
        assert len(subs) == 1
        lost = [e for e in subs[0].event_handlers
                if e.event_type == QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST]
        assert len(lost) == 1  # Fast DDS reports the event
        lost[0].callback(SimpleNamespace(total_count=7, total_count_change=7))
        lost[0].callback(SimpleNamespace(total_count=9, total_count_change=2))
        assert h.node.counters["image_lost_in_transport"] == 9
        assert h.node.recent_transport_loss()
        st = h.node.diagnostics_status()
        assert st.level == DiagnosticStatus.WARN and "9 images lost in transport" in st.message
        assert "config/fastdds_large_data.xml" in h.node.last_error and "<mocap_nodes share>" not in h.node.last_error
        assert "on /image " in h.node.last_error       # the resolved topic
    finally:
        h.close()


def test_no_images_on_the_topic_is_warned_with_its_name(ros_context, monkeypatch):
    # a wrong image topic (or remapping): after NO_IMAGES_WARN_S without an image the
    # diagnostics are WARN and the log says which topic is silent, camera_info or not
    import mocap_nodes.nodes.keypoint_node as kn
    h = Harness(ros_context, id_seed=5)
    try:
        assert not h.node.diagnostics_status().message.startswith("no images")   # just started
        monkeypatch.setattr(kn, "NO_IMAGES_WARN_S", 0.0)
        st = h.node.diagnostics_status()
        assert st.level == DiagnosticStatus.WARN and st.message.startswith("no images on /image for")
        assert "no images on /image" in h.node.last_error
    finally:
        h.close()


def test_incompatible_image_publisher_is_counted(ros_context):
    """image_reliability reliable against a best-effort camera: nothing can arrive; the node
    says so (counter, warning naming the parameter) instead of staying silent."""
    h = Harness(ros_context, id_seed=4, image_reliability="reliable")
    try:
        be = h.peer.create_publisher(Image, "image", qos_profile_sensor_data)  # best effort
        assert h.spin_until(lambda: h.node.counters["image_incompatible_publishers"] >= 1, 10.0)
        assert "image_reliability" in h.node.last_error and "RELIABILITY" in h.node.last_error.upper()
        assert be.get_subscription_count() == 0
        st = h.node.diagnostics_status()
        assert st.level == DiagnosticStatus.WARN and "incompatible QoS" in st.message
    finally:
        h.close()


def test_reliable_images_still_take_a_best_effort_camera_info(ros_context):
    """image_reliability only concerns the images: camera_info is subscribed with sensor-data
    QoS (best effort), so a best-effort camera_info publisher is heard with reliable images
    too (before 2026-12-21 it was subscribed reliable then, and metric 3D never came)."""
    h = Harness(ros_context, id_seed=5, image_reliability="reliable")
    try:
        be = h.peer.create_publisher(CameraInfo, "camera_info", qos_profile_sensor_data)
        assert h.spin_until(lambda: be.get_subscription_count() == 1, 10.0)
        assert h.node.camera_info_topic.endswith("camera_info")
        be.publish(camera_info())
        assert h.spin_until(lambda: h.node.intrinsics is not None, 10.0)
    finally:
        h.close()
