"""mass_cue_node over real rclpy / DDS in-process (grasp -> lift -> hold -> release, outputs
only while carried, keypoint stamps), the mass-estimate wire format, config YAML == declared
parameters."""
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import InertiaStamped, Point32, PointStamped, PolygonStamped, PoseStamped, WrenchStamped
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from mocap_nodes.core.body_model import G
from mocap_nodes.core.errors import InputShapeError, InputValueError, ParameterError
from mocap_nodes.core.mass import CueEstimate, MassEstimate
from mocap_nodes.core.landmarks import SOLE_LANDMARKS
from mocap_nodes.core.mass_hands import HAND_LANDMARKS
from mocap_nodes.core.types import KeypointFrame, PersonKeypoints
from mocap_nodes.nodes.mass_cue_node import PARAMETERS, MassCueNode
from mocap_nodes.ros_io.keypoints import keypoint_frame_to_msg
from mocap_nodes.ros_io.stamps import ns_to_stamp, stamp_to_ns
from mocap_nodes.ros_io.mass import (ESTIMATE_DTYPE, ESTIMATE_FIELDS, MAX_MASS_KG, NO_PERSON, estimate_from_msg,
                                     estimate_to_msgs, mass_topics)
from mocap_nodes.ros_io.physics import contact_cloud_msg
from mocap_nodes.ros_io.pointcloud import array_to_pointcloud2
from node_harness import NodeHarness, assert_config_yaml_matches

RELIABLE = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
T0 = 10_000_000_000
DT = 33_333_333
MB, MO = 70.0, 3.0


def test_yaml_keys_equal_declared_parameters():
    assert_config_yaml_matches("mass_cue.yaml", "mass_cue_node", PARAMETERS)


def _estimate():
    return MassEstimate(1.0, 2.5, 0.4, (2.1, 2.9), "medium", np.array([0.05, 0.8, 0.15]),
                        np.array([0.4, -0.1, 1.1]), {"static_balance": CueEstimate("static_balance", 2.4, 0.5),
                                                     "grf_load": CueEstimate("grf_load", float("nan"))},
                        None, np.array([False, True]))


def test_wire_format_round_trip_and_bad_clouds():
    inertia, cloud = estimate_to_msgs(_estimate(), T0 + 5, "world")
    assert inertia.inertia.m == pytest.approx(2.5) and inertia.header.frame_id == "world"
    assert (inertia.inertia.com.x, inertia.inertia.com.z) == pytest.approx((0.4, 1.1))
    assert inertia.inertia.ixx == 0.0 and stamp_to_ns(inertia.header.stamp) == T0 + 5
    d = estimate_from_msg(cloud)
    assert d["mass_kg"] == pytest.approx(2.5) and (d["lo_kg"], d["hi_kg"]) == pytest.approx((2.1, 2.9))
    assert d["mass_class"] == "medium" and d["hands"] == (False, True) and d["cues"] == ("static_balance",)
    assert d["p_medium"] == pytest.approx(0.8) and d["stamp_ns"] == T0 + 5
    assert d["person"] == ""                                       # holder unknown
    assert estimate_from_msg(estimate_to_msgs(_estimate(), T0, "world", "qwert")[1])["person"] == "qwert"
    assert mass_topics("/mocap/mass/", "box") == ("/mocap/mass/box/inertia", "/mocap/mass/box/estimate")
    with pytest.raises(InputShapeError):
        estimate_from_msg(array_to_pointcloud2(np.zeros(2, ESTIMATE_DTYPE), Header()))


def _estimate_cloud(formats=None, **values):
    """A 1-point estimate cloud with the documented fields, ``formats`` {name: numpy type}
    overriding their datatypes, ``values`` theirs (default: a valid 3 kg estimate)."""
    fmts = {k: ESTIMATE_DTYPE[k].str for k in ESTIMATE_FIELDS}
    fmts.update(formats or {})
    a = np.zeros(1, np.dtype([(k, fmts[k]) for k in ESTIMATE_FIELDS]))
    a["mass_kg"], a["hands"], a["person"] = 3.0, 3, NO_PERSON if fmts["person"] == "<u4" else 0
    for k, v in values.items():
        a[k] = v
    return array_to_pointcloud2(a, Header())


@pytest.mark.parametrize("formats, values, match", [
    ({"hands": "<f4"}, {"hands": 3.0}, "hands FLOAT32 \\(expected UINT8\\)"),
    ({"mass_class": "<f4"}, {"mass_class": np.nan}, "mass_class FLOAT32"),
    ({"person": "<f8"}, {"person": np.nan}, "person FLOAT64 \\(expected UINT32\\)"),
    ({"mass_class": "i1"}, {"mass_class": -1}, "mass_class INT8"),   # was MASS_CLASSES[-1] = "heavy"
    ({"mass_kg": "<f8"}, {}, "mass_kg FLOAT64"),
    ({}, {"mass_kg": 1e6}, "mass_kg: expected 0 < m <= 100"),
    ({}, {"mass_kg": 0.0}, "mass_kg: expected 0 < m"),
    ({}, {"mass_kg": -2.0}, "mass_kg: expected 0 < m"),
    ({}, {"mass_kg": np.inf}, "finite"),
    ({}, {"x": np.nan}, "x nan"),
    ({}, {"mass_class": 7}, "mass_class: expected 0..2"),
    ({}, {"hands": 4}, "hands: expected 0..3"),
    ({}, {"cues": 16}, "cues: expected 0..15"),
    ({}, {"person": 26 ** 5}, "person code"),
])
def test_estimate_decoder_rejects_bad_fields(formats, values, match):
    """Datatypes other than the documented ones and out-of-range values are a clear
    InputValueError (MocapError: every caller counts it), never a TypeError or a wrong answer."""
    with pytest.raises(InputValueError, match=match):
        estimate_from_msg(_estimate_cloud(formats, **values))


def test_estimate_decoder_accepts_the_limits():
    d = estimate_from_msg(_estimate_cloud(mass_kg=MAX_MASS_KG, mass_class=2, hands=1, cues=15))
    assert d["mass_kg"] == MAX_MASS_KG and d["mass_class"] == "heavy" and d["hands"] == (True, False)
    assert len(d["cues"]) == 4 and d["person"] == ""


def _person(right_palm_world, pid="abcde", hands_seen=True, feet_seen=True):
    """Keypoints in the camera frame = world (identity camera pose in the test);
    ``hands_seen`` / ``feet_seen`` False: the hand / sole landmarks' confidence 0.1 (out of view)."""
    rng = np.random.default_rng(0)
    xyz = np.array([0.0, 0.0, 1.0]) + rng.normal(0, 0.05, (33, 3))
    xyz[list(HAND_LANDMARKS["l"])] = [0.0, 0.3, 0.8]
    xyz[list(HAND_LANDMARKS["r"])] = right_palm_world
    uv = 100.0 + 500.0 * xyz[:, :2] / xyz[:, 2:3]   # the pixels of those points (a body spans pixels)
    conf = np.full(33, 0.9)
    if not hands_seen:
        conf[list(HAND_LANDMARKS["l"]) + list(HAND_LANDMARKS["r"])] = 0.1
    if not feet_seen:
        conf[list(SOLE_LANDMARKS)] = 0.1
    return PersonKeypoints(pid, uv, conf, xyz - xyz[23:25].mean(0), xyz)


class Harness(NodeHarness):
    def __init__(self, ctx, **params):
        base = {"T_world_cam": [float(x) for x in np.eye(4).ravel()],  # camera frame = world
                "body_mass_kg": MB, "grf_topic": "/test/grf", "cop_topic": "/test/cop",
                "object_half_extents_m": [0.05, 0.05, 0.05]}
        base.update(params)
        super().__init__(ctx, MassCueNode, "mass_test_peer", base, spin_period=0.01, default_timeout=10.0)
        self.inertia: list[InertiaStamped] = []
        self.estimates: list[PointCloud2] = []
        self.extra_bodies: dict = {}
        t_i, t_e = mass_topics("/mocap/mass", "object")
        self.peer.create_subscription(InertiaStamped, t_i, self.inertia.append, RELIABLE)
        self.peer.create_subscription(PointCloud2, t_e, self.estimates.append, RELIABLE)
        # the physics node's per-person topics (defaults: <bodies_prefix>/<id>/com, .../base_of_support)
        self.pubs = {k: self.peer.create_publisher(t, topic, RELIABLE) for k, (t, topic) in {
            "kp": (PointCloud2, "/mocap/keypoints"), "obj": (PoseStamped, "/mocap/object_pose"),
            "com": (PointStamped, "/humans/bodies/abcde/com"),
            "bos": (PolygonStamped, "/humans/bodies/abcde/base_of_support"),
            "feet": (PointCloud2, "/humans/bodies/abcde/contacts"),
            "grf": (WrenchStamped, "/test/grf"), "cop": (PointStamped, "/test/cop")}.items()}
        if not params.get("person_id"):
            # person_id empty: the body inputs are subscribed once the person shows up
            assert self.spin_until(lambda: self.matched(self.pubs["kp"]))
            assert self.node._body_topic_names is None
            self.pubs["kp"].publish(keypoint_frame_to_msg(KeypointFrame(T0 - DT, "cam", [_person([0.0, -0.4, 0.8])])))
            assert self.spin_until(lambda: self.node.counters["keypoint_frames"] == 1)
        assert self.spin_until(lambda: self.matched(*[v for k, v in self.pubs.items()
                                                      if params.get("grf_topic", "x") or k not in ("grf", "cop")]))

    def body_person(self, pid):
        """Publish the body inputs (com, base_of_support, contacts) also as person ``pid``'s."""
        self.extra_bodies[pid] = {key: self.peer.create_publisher(t, f"/humans/bodies/{pid}/{name}", RELIABLE)
                                  for key, (t, name) in {"com": (PointStamped, "com"),
                                                         "bos": (PolygonStamped, "base_of_support"),
                                                         "feet": (PointCloud2, "contacts")}.items()}

    def _publish_body(self, key, msg):
        self.pubs[key].publish(msg)
        followed = self.node._followed
        for pid, pubs in self.extra_bodies.items():
            if pid == followed:  # the node subscribes them once it follows pid
                assert self.spin_until(lambda: self.matched(pubs[key]))
            pubs[key].publish(msg)

    def frame(self, k, obj_z, palm, bad_object=None, pid="abcde", others=(), hands_seen=True, feet_seen=True):
        """One frame ``k``; ``bad_object`` (x, y, z, stamp offset [ns]) replaces the object pose;
        ``pid``: the id of the person in the keypoint frame (the body inputs stay those of
        :meth:`body_person`, abcde's by default; ``hands_seen``: its hands in view); ``others``:
        more (right palm, id) persons."""
        stamp = T0 + k * DT
        hdr = Header(stamp=ns_to_stamp(stamp), frame_id="mocap_world")
        x_obj = np.array([0.45, -0.1, obj_z])
        p = np.array([0.12, 0.0])                  # CoP 4.5 cm ahead of the BoS centroid
        carried = obj_z > 1.0
        c = p - MO / MB * (x_obj[:2] - p) if carried else p   # balanced hold / standing
        pose = PoseStamped(header=hdr)
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = x_obj if bad_object is None else bad_object[:3]
        if bad_object is not None:
            pose.header = Header(stamp=ns_to_stamp(stamp + bad_object[3]), frame_id="mocap_world")
        n_obj = self.node.counters["object_poses"]
        self.pubs["obj"].publish(pose)
        self._publish_body("com", PointStamped(header=hdr, point=_pt(c[0], c[1], 1.0)))
        poly = PolygonStamped(header=hdr)
        poly.polygon.points = [Point32(x=float(a), y=float(b), z=0.0)
                               for a, b in [(-0.05, -0.15), (0.2, -0.15), (0.2, 0.15), (-0.05, 0.15)]]
        self._publish_body("bos", poly)
        soles = np.array([[-0.05, -0.1, 0.0], [0.2, -0.1, 0.0], [-0.05, 0.1, 0.0], [0.2, 0.1, 0.0]])
        self._publish_body("feet", contact_cloud_msg(stamp, "mocap_world", soles, np.zeros((4, 3)), np.ones(4, bool)))
        w = WrenchStamped(header=hdr)
        w.wrench.force.z = (MB + (MO if carried else 0.0)) * G
        self.pubs["grf"].publish(w)
        self.pubs["cop"].publish(PointStamped(header=hdr, point=_pt(p[0], p[1], 0.0)))
        keys = ("object",) * (bad_object is None) + ("com", "bos", "feet") + (("grf", "cop") if self.node.p("grf_topic")
                                                                             else ())
        assert self.spin_until(lambda: all(self.node._latest.get(k, (0,))[0] == stamp for k in keys)
                               and self.node.counters["object_poses"] == n_obj + 1)
        n = self.node.counters["keypoint_frames"]
        self.pubs["kp"].publish(keypoint_frame_to_msg(KeypointFrame(
            stamp, "cam", [_person(palm, pid, hands_seen, feet_seen)] + [_person(q, other) for q, other in others])))
        assert self.spin_until(lambda: self.node.counters["keypoint_frames"] == n + 1)
        return stamp


def _pt(x, y, z):
    from geometry_msgs.msg import Point
    return Point(x=float(x), y=float(y), z=float(z))


@pytest.mark.parametrize("forces", [True, False])
def test_node_grasp_lift_hold_release(ros_context, forces):
    """With measured forces (GRF + CoP topics) and without: then the balance cue uses the CoP
    calibrated on the frames before the grasp (off the BoS centroid here)."""
    h = Harness(ros_context, **({} if forces else {"grf_topic": "", "cop_topic": "", "use_kinematic": False,
                                                   "com_bias_sigma_m": 1e-6}))   # exact synthetic body
    try:
        stamps = {}
        # standing 1.5 s (calibrates the CoP reference: > calib_guard_s before the lift)
        for k in range(110):
            if k < 45:
                z, palm = 1.0, [0.0, -0.4, 0.8]          # hand away, object on the table
            elif k < 55:
                z, palm = 1.0, [0.45, -0.18, 1.0]        # hand at the object, not lifted
            elif k < 95:
                z, palm = 1.1, [0.45, -0.18, 1.1]        # lifted, held still
            else:
                z, palm = 1.0, [0.0, -0.4, 0.8]          # put down, hand away
            stamps[k] = h.frame(k, z, palm)
            if k == 54:
                h.spin_until(lambda: False, 0.05)
                assert h.inertia == [] and h.estimates == []   # nothing before the lift
        assert h.spin_until(lambda: len(h.estimates) == h.node.counters["estimates"] and len(h.inertia) ==
                            h.node.counters["estimates"])
        n = len(h.inertia)
        # carried from ~k 56 (low-passed lift > 2 cm) to the release ~0.2 s after the put-down
        # at k 95 (the height low-pass lags a 10 cm step by ~0.35 s)
        assert 35 <= n <= 47
        got = [stamp_to_ns(m.header.stamp) for m in h.inertia]
        assert set(got) <= {stamps[k] for k in range(55, 103)}      # only carried frames
        last = estimate_from_msg(h.estimates[-1])
        assert last["lo_kg"] < MO < last["hi_kg"] and last["hands"] == (False, True)
        sb = h.node.last_estimate.cues["static_balance"]
        if forces:
            assert last["mass_kg"] == pytest.approx(MO, abs=0.3)
            assert set(last["cues"]) >= {"static_balance", "grf_load"} and sb.note == "measured CoP"
        else:
            assert sb.note.startswith("CoP reference") and "sole points" in sb.note
            assert sb.mass_kg == pytest.approx(MO, abs=1e-3)
            assert "grf_load" not in last["cues"]
        assert h.inertia[-1].inertia.m == pytest.approx(last["mass_kg"], abs=1e-4)
        assert h.node.counters["grasps"] == 1 and h.node.counters["releases"] == 1
        # no physics joint states here: the default hand_source physics used the keypoints
        assert h.node.counters["hands_from_keypoints"] >= 110 and h.node.counters["hands_from_physics"] == 0
        vals = {kv.key: kv.value for kv in h.node.diagnostics_status().values}
        assert vals["carried"] == "False" and vals["estimates"] == str(n)
        # another person once abcde has been gone for follow_switch_after_s (1 s): its own body
        # topics, the old ones are dropped
        h.pubs["kp"].publish(keypoint_frame_to_msg(KeypointFrame(T0 + 150 * DT, "cam", [_person([0, 0, 1], "fghij")])))
        assert h.spin_until(lambda: h.node._followed == "fghij")
        assert h.node._body_topic_names == {"com": "/humans/bodies/fghij/com",
                                            "bos": "/humans/bodies/fghij/base_of_support",
                                            "feet": "/humans/bodies/fghij/contacts",
                                            "js": "/humans/bodies/fghij/joint_states",
                                            "root": "/humans/bodies/fghij/root_pose",
                                            "urdf": "/humans/bodies/fghij/urdf"}
        assert "com" not in h.node._latest and len(h.node._body_subs) == 6
    finally:
        h.close()


def _stand_lift_hold(h, ks, **kw):
    """Frames ``ks`` of a 45-frame stand, a 10-frame grasp and a hold (lifted from the 56th)."""
    for i, k in enumerate(ks):
        z, palm = ((1.0, [0.0, -0.4, 0.8]) if i < 45 else (1.0, [0.45, -0.18, 1.0]) if i < 55
                   else (1.1, [0.45, -0.18, 1.1]))
        h.frame(k, z, palm, **kw)


def test_frames_without_an_observed_foot_give_no_balance_cue(ros_context):
    """The person's feet out of view (sole landmarks at confidence 0.1): the physics base of
    support and sole points rest on guessed legs, so those frames neither calibrate the CoP
    reference nor give the balance cue (counted no_foot_observed, /diagnostics WARN); the
    estimate comes from the kinematic cue alone. With the feet in view the same frames give
    the balance cue (test_node_grasp_lift_hold_release)."""
    h = Harness(ros_context, grf_topic="", cop_topic="")
    try:
        _stand_lift_hold(h, range(80), feet_seen=False)
        assert h.spin_until(lambda: h.node.counters["estimates"] > 0 and len(h.estimates) == h.node.counters["estimates"])
        assert h.node.counters["no_foot_observed"] >= 75 and h.node.counters["errors"] == 0
        cues = estimate_from_msg(h.estimates[-1])["cues"]
        assert "static_balance" not in cues and "kinematic" in cues, cues
        level, message, _ = h.node.diagnostics_values()
        assert level == DiagnosticStatus.WARN and "frames without an observed foot" in message
    finally:
        h.close()


def test_a_bag_loop_restarts_the_estimate_and_an_absurd_grf_is_left_out(ros_context):
    # a stray stamp costs one frame; stamps jump back (bag play --loop): counted, warned, the
    # hand state and estimate restart and the next lift is estimated again; a GRF reading of
    # 1e9 N inside the hold is left out (implausible_inputs), the estimate stays right
    h = Harness(ros_context)
    try:
        _stand_lift_hold(h, range(75))
        assert h.spin_until(lambda: h.node.counters["estimates"] >= 15)
        assert h.node.last_estimate.mass_kg == pytest.approx(MO, abs=0.3)
        # one stray stamp (+1 h) in the hold: that frame is skipped, the hold goes on
        n = h.node.counters["keypoint_frames"]
        h.pubs["kp"].publish(keypoint_frame_to_msg(KeypointFrame(T0 + 3600 * 10 ** 9, "cam",
                                                                 [_person([0.45, -0.18, 1.1])])))
        assert h.spin_until(lambda: h.node.counters["keypoint_frames"] == n + 1)
        before = h.node.counters["estimates"]
        for k in range(75, 85):
            h.frame(k, 1.1, [0.45, -0.18, 1.1])
        assert h.spin_until(lambda: h.node.counters["estimates"] >= before + 9)
        assert h.node.counters["stamp_jumps"] == 1
        first = h.node.counters["estimates"]
        orig = h.node._keep

        def keep(key, stamp, value):     # the measured GRF of one held frame is garbage
            if key == "grf" and stamp == T0 + 1065 * DT:
                value.wrench.force.z = 1e9
            orig(key, stamp, value)

        h.node._keep = keep
        _stand_lift_hold(h, range(1000, 1075))  # 30 s later (a pause): a new episode
        assert h.node.counters["stamp_jumps"] == 2 and h.node.counters["implausible_inputs"] == 1
        assert h.spin_until(lambda: h.node.counters["estimates"] >= first + 15)
        assert h.node.last_estimate.mass_kg == pytest.approx(MO, abs=0.3)
        h.node._keep = orig
        _stand_lift_hold(h, range(75))           # back to the first stamps: the loop
        assert h.node.counters["stamp_jumps"] == 3
        assert h.spin_until(lambda: h.node.counters["estimates"] >= first + 30)
        assert h.node.last_estimate.mass_kg == pytest.approx(MO, abs=0.3)
        assert h.node.counters["errors"] == 0 and h.node.counters["bad_input"] == 0
    finally:
        h.close()


def test_a_bad_object_pose_costs_one_frame_not_the_hold(ros_context):
    # without a force plate the estimate rests on the object position: one NaN pose, one
    # 1e6 m away and one stamped an hour late are each a miss, the hold and its estimate go on
    h = Harness(ros_context, grf_topic="", cop_topic="")
    try:
        _stand_lift_hold(h, range(75))
        assert h.spin_until(lambda: h.node.counters["estimates"] >= 15)
        want = h.node.last_estimate.mass_kg   # ~0.9 kg here (BoS prior, no measured CoP)
        assert 0.5 < want < 2 * MO
        for k, bad in zip(range(75, 78), ([np.nan, 0.0, 1.1, 0], [1e6, -0.1, 1.1, 0], [0.45, -0.1, 1.1, 3600 * 10 ** 9])):
            h.frame(k, 1.1, [0.45, -0.18, 1.1], bad_object=bad)
        for k in range(78, 90):
            h.frame(k, 1.1, [0.45, -0.18, 1.1])
        assert h.spin_until(lambda: h.node.counters["estimates"] >= 15 + 12)
        assert h.node.counters["bad_object_pose"] == 2 and h.node.estimator.episodes == 1
        assert h.node.last_estimate.mass_kg == pytest.approx(want, rel=0.05)
        assert h.node.counters["errors"] == 0
    finally:
        h.close()


def test_inputs_in_another_frame_are_skipped_not_taken_as_world_or_camera(ros_context):
    """The CoM / support polygon / forces are world inputs: one stamped in another frame (a
    force plate's, odom) is skipped (``wrong_frame``); without TF an object pose must be in
    the world or the camera frame (the keypoints'): one in 'map' is skipped, not taken as
    the camera's."""
    h = Harness(ros_context, person_id="abcde")
    try:
        h.frame(0, 1.0, [0.0, -0.4, 0.8])  # keypoints in "cam", everything else in mocap_world
        assert h.node.counters["wrong_frame"] == 0
        stamp = T0 + DT
        h.pubs["com"].publish(PointStamped(header=Header(stamp=ns_to_stamp(stamp), frame_id="odom"),
                                           point=_pt(0.0, 0.0, 1.0)))
        w = WrenchStamped(header=Header(stamp=ns_to_stamp(stamp), frame_id="force_plate"))
        w.wrench.force.z = 700.0
        h.pubs["grf"].publish(w)
        pose = PoseStamped(header=Header(stamp=ns_to_stamp(stamp), frame_id="map"))
        pose.pose.position.z = 1.0
        h.pubs["obj"].publish(pose)
        assert h.spin_until(lambda: h.node.counters["wrong_frame"] == 3)
        status = h.node.diagnostics_status()   # skipped input is a WARN, not just a counter
        assert status.level == DiagnosticStatus.WARN and "3 inputs in another frame skipped" in status.message
        assert h.node._latest["com"][0] == T0 and h.node._latest["grf"][0] == T0
        assert h.node._latest["object"][0] == T0
        pose.header.frame_id = "cam"  # the camera's frame: transformed (identity here)
        h.pubs["obj"].publish(pose)
        assert h.spin_until(lambda: h.node._latest["object"][0] == stamp)
        assert h.node.counters["wrong_frame"] == 3 and h.node.counters["errors"] == 0
        # a sole cloud with a NaN point: skipped and counted, the last good one stays
        soles = np.array([[-0.05, -0.1, 0.0], [np.nan, -0.1, 0.0], [-0.05, 0.1, 0.0], [0.2, 0.1, 0.0]])
        h.pubs["feet"].publish(contact_cloud_msg(stamp, "mocap_world", soles, np.zeros((4, 3)), np.ones(4, bool)))
        assert h.spin_until(lambda: h.node.counters["bad_feet"] == 1)
        assert h.node._latest["feet"][0] == T0 and np.all(np.isfinite(h.node._latest["feet"][1]))
    finally:
        h.close()


def test_a_one_frame_id_flicker_does_not_end_the_estimate(ros_context):
    """person_id empty: a keypoint frame whose only person has another id (the tracker's id
    flickering for one frame) is skipped (followed_absent, warned), the followed person's hold
    and estimate go on; only after follow_switch_after_s without it is another one followed
    (person_switches, the estimate restarts)."""
    h = Harness(ros_context, follow_switch_after_s=0.2)
    try:
        _stand_lift_hold(h, range(75))
        assert h.spin_until(lambda: h.node.counters["estimates"] >= 15)
        n = h.node.counters["estimates"]
        h.frame(75, 1.1, [0.45, -0.18, 1.1], pid="zzzzz")
        assert h.node.counters["followed_absent"] == 1 and h.node._followed == "abcde"
        assert "zzzzz" in h.node.last_error
        for k in range(76, 88):
            h.frame(k, 1.1, [0.45, -0.18, 1.1])
        assert h.spin_until(lambda: h.node.counters["estimates"] >= n + 12)
        assert h.node.estimator.episodes == 1 and h.node.counters["person_switches"] == 0
        assert h.node.last_estimate.mass_kg == pytest.approx(MO, rel=0.1)
        # gone for longer than follow_switch_after_s (0.2 s = 6 frames): the other one is followed
        for k in range(88, 96):
            stamp = T0 + k * DT
            c = h.node.counters["keypoint_frames"]
            h.pubs["kp"].publish(keypoint_frame_to_msg(KeypointFrame(stamp, "cam", [_person([0.0, -0.4, 0.8], "zzzzz")])))
            assert h.spin_until(lambda: h.node.counters["keypoint_frames"] == c + 1)
        assert h.spin_until(lambda: h.node._followed == "zzzzz")
        assert h.node.counters["person_switches"] == 1 and h.node.counters["followed_absent"] == 1 + 6
        assert h.node.counters["errors"] == 0
    finally:
        h.close()


def test_the_person_taking_the_object_is_followed(ros_context):
    """person_id empty, two persons: the first one seen (abcde) stands away from the object;
    once fghij's palm has been nearer the object by holder_margin_m for holder_switch_after_s,
    fghij is followed (its body inputs, person_switches) and its hold is estimated; abcde's
    palm coming nearer while fghij holds the object does not take it back. With
    follow_holder false the node stays with abcde and publishes nothing."""
    far_a, far_b, near = [0.0, -0.4, 0.8], [0.9, -0.6, 0.8], [0.45, -0.18, 1.0]
    for follow in (True, False):
        h = Harness(ros_context, follow_holder=follow, grf_topic="", cop_topic="", use_kinematic=False)
        try:
            for k in range(20):      # both away from the object: the first one seen is followed;
                # abcde's hands out of view for 0.5 s: fghij, 0.58 m from the object, is no holder
                h.frame(k, 1.0, far_a, others=[(far_b, "fghij")], hands_seen=not 3 <= k < 18)
            assert h.node._followed == "abcde" and h.node.counters["person_switches"] == 0
            for k in range(20, 30):  # fghij comes within 0.15 m, nearer by 0.3 m: not yet 0.5 s
                h.frame(k, 1.0, far_a, others=[([0.45, -0.3, 1.0], "fghij")])
            assert h.node._followed == "abcde"
            h.body_person("fghij")
            for k in range(30, 110):  # at the object (grasp), lifted from k 55
                h.frame(k, 1.0 if k < 55 else 1.1, far_a if k < 80 else near,
                        others=[(near if k < 55 else [0.45, -0.18, 1.1], "fghij")])
            if not follow:
                assert h.node._followed == "abcde" and h.node.counters["estimates"] == 0 and h.estimates == []
                continue
            assert h.node._followed == "fghij" and h.node.counters["person_switches"] == 1
            assert h.node._body_topic_names["com"] == "/humans/bodies/fghij/com"
            assert "nearer the object" in h.node.last_error
            assert h.spin_until(lambda: len(h.estimates) == h.node.counters["estimates"] >= 30)
            last = estimate_from_msg(h.estimates[-1])
            assert last["person"] == "fghij" and last["hands"] == (False, True)
            assert h.node.counters["grasps"] == 1 and h.node.estimator.episodes == 1
        finally:
            h.close()
    # two people both near the object, neither taking it, the nearer one alternating every
    # 0.6 s: after a switch no other for follow_switch_after_s (it flip-flopped 6 times in 4 s)
    h = Harness(ros_context, grf_topic="", cop_topic="", use_kinematic=False)
    try:
        h.body_person("fghij")
        a, b = [0.45, -0.28, 1.0], [0.45, -0.42, 1.0]    # 0.13 / 0.27 m from the object's surface
        for k in range(120):
            first = (k // 18) % 2 == 0
            h.frame(k, 1.0, a if first else b, others=[(b if first else a, "fghij")])
        assert 1 <= h.node.counters["person_switches"] <= 3
    finally:
        h.close()


def test_marker_parameters_without_object_source_aruco_are_warned(ros_context, capfd):
    node = MassCueNode(context=ros_context, parameter_overrides=[Parameter("aruco_marker_id", value=3)])
    node.destroy_node()
    assert "aruco_marker_id set but object_source is 'pose': not used" in capfd.readouterr().err
    node = MassCueNode(context=ros_context)      # the defaults: nothing to say
    node.destroy_node()
    assert "not used" not in capfd.readouterr().err


def test_the_assumed_camera_pose_is_warned_when_the_node_uses_it(ros_context, capfd):
    """Keypoint hands (and ArUco objects) are placed with the camera pose: at its defaults the
    node says it assumes one; world-frame inputs only (the defaults) need none."""
    said = "camera pose parameters at their defaults"
    node = MassCueNode(context=ros_context, parameter_overrides=[Parameter("hand_source", value="keypoints")])
    node.destroy_node()
    assert said in capfd.readouterr().err
    node = MassCueNode(context=ros_context, parameter_overrides=[Parameter("hand_source", value="keypoints"),
                                                                 Parameter("camera_height_m", value=1.1)])
    node.destroy_node()
    assert said not in capfd.readouterr().err
    node = MassCueNode(context=ros_context)
    node.destroy_node()
    assert said not in capfd.readouterr().err


def test_node_bad_input_and_configuration_errors(ros_context):
    with pytest.raises(ParameterError):
        MassCueNode(context=ros_context, parameter_overrides=[Parameter("object_source", value="magic")])
    with pytest.raises(ParameterError):
        MassCueNode(context=ros_context, parameter_overrides=[Parameter("object_half_extents_m", value=[0.1, -1.0, 0.1])])
    with pytest.raises(ParameterError, match="^parameter aruco_dictionary: expected a cv2.aruco DICT_"):
        MassCueNode(context=ros_context, parameter_overrides=[Parameter("object_source", value="aruco"),
                                                              Parameter("aruco_dictionary", value="DICT_NOPE")])
    with pytest.raises(ParameterError, match="wire format"):   # its estimates would be refused downstream
        MassCueNode(context=ros_context, parameter_overrides=[Parameter("max_mass_kg", value=MAX_MASS_KG + 1)])
    # start-up checks every node shares (base.MocapNode) and this node's own id check
    for name, value, match in (("person_id", "ABCDE", "5 lowercase"), ("com_topic", "/bad topic!", "com_topic"),
                               ("world_frame", "", "world_frame"), ("diagnostics_period", 1e-9, "diagnostics_period"),
                               # per-person topics, checked at start-up (not at the first person)
                               ("bodies_prefix", "bad prefix!", "bodies_prefix"),
                               ("support_polygon_topic", "", "support_polygon_topic"), ("com_topic", "", "com_topic"),
                               ("object_name", "a+b", "object_name"), ("output_prefix", "/a//b", "output_prefix"),
                               ("urdf_topic", "~/x", "urdf_topic"),
                               # the core's fields named as the node's parameters
                               ("grasp_onset_s", 0.0, "^parameter grasp_onset_s: expected a number > 0"),
                               ("static_speed_mps", -1.0, "^parameter static_speed_mps: expected a number > 0")):
        with pytest.raises(ParameterError, match=match):
            MassCueNode(context=ros_context, parameter_overrides=[Parameter(name, value=value)])
    h = Harness(ros_context, person_id="abcde")   # subscribed to the person's topics from the start
    try:
        assert h.node._body_topic_names["com"] == "/humans/bodies/abcde/com"
        bad = PointCloud2(header=Header(stamp=ns_to_stamp(T0), frame_id="cam"), height=1, width=1,
                          point_step=4, row_step=4, data=bytes(4))
        h.pubs["kp"].publish(bad)
        assert h.spin_until(lambda: h.node.counters["bad_input"] == 1)
        # keypoints without absolute 3D: counted and skipped
        p = _person([0.0, 0.0, 1.0])
        p.xyz_cam_m = None
        h.pubs["kp"].publish(keypoint_frame_to_msg(KeypointFrame(T0 + DT, "cam", [p])))
        assert h.spin_until(lambda: h.node.counters["no_xyz"] == 1)
        h.frame(2, 1.0, [0.0, -0.4, 0.8])      # still alive afterwards
        assert h.node.counters["keypoint_frames"] == 3 and h.inertia == []
    finally:
        h.close()


class ArucoHarness(NodeHarness):
    """mass_cue_node with object_source aruco (marker 7 of test_aruco's renders) and the peer's
    image / camera_info publishers."""

    def __init__(self, ctx, marker_id=7):
        from sensor_msgs.msg import CameraInfo, Image
        from test_aruco import LENGTH
        super().__init__(ctx, MassCueNode, "mass_aruco_peer", {
            "object_source": "aruco", "aruco_marker_id": marker_id, "aruco_marker_length_m": LENGTH,
            "marker_to_object_m": [0.0, 0.0, -0.05],  # a level camera 1.3 m up at x = 1 m, looking along +x
            "T_world_cam": [0.0, 0.0, 1.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.3, 0.0, 0.0, 0.0, 1.0]},
            spin_period=0.01)
        self.pub_img = self.peer.create_publisher(Image, "/camera/image_raw", 10)
        self.pub_info = self.peer.create_publisher(CameraInfo, "/camera/camera_info", 10)
        assert self.spin_until(lambda: self.matched(self.pub_img, self.pub_info))

    @staticmethod
    def info(width=640, height=480, scale=1.0, model="plumb_bob", d=()):
        """CameraInfo of test_aruco's K (scaled by ``scale``) for a ``width`` x ``height`` image."""
        from sensor_msgs.msg import CameraInfo
        from test_aruco import K
        msg = CameraInfo(width=width, height=height, distortion_model=model, d=[float(v) for v in d])
        msg.k = (K * np.array([[scale], [scale], [1.0]])).reshape(-1).tolist()
        return msg

    @staticmethod
    def image(T, width=640, height=480, pixels=None):
        """mono8 image (stamp T0) of the marker at ``T`` (or of ``pixels``); another size: an
        empty one of that size."""
        from sensor_msgs.msg import Image
        from test_aruco import render
        data = (render(T) if pixels is None else pixels).tobytes() if (width, height) == (640, 480) \
            else bytes(width * height)
        return Image(header=Header(stamp=ns_to_stamp(T0), frame_id="cam"), height=height, width=width,
                     encoding="mono8", step=width, data=data)

    def send_until(self, cond, info=None, image=None) -> bool:
        """Publish ``info`` and / or ``image`` (again every few spins: best-effort subscriptions)
        until ``cond()``; an exception out of a node callback fails the test."""
        end = time.monotonic() + self.default_timeout
        while time.monotonic() < end and not cond():
            for pub, msg in ((self.pub_info, info), (self.pub_img, image)):
                if msg is not None:
                    pub.publish(msg)
            for _ in range(5):
                self.ex.spin_once(timeout_sec=self.spin_period)
        return bool(cond())


def test_node_aruco_object_pose(ros_context):
    """object_source aruco: a rendered marker image + CameraInfo -> object position in the world."""
    from test_aruco import pose

    h = ArucoHarness(ros_context)
    node = h.node
    try:
        T = pose(np.pi + 0.2, 0.1, 0.0, [0.05, 0.02, 0.9])
        assert h.send_until(lambda: "object" in node._latest, h.info(), h.image(T))
        stamp, p_world = node._latest["object"]
        assert stamp == T0
        p_cam = (T @ np.array([0.0, 0.0, -0.05, 1.0]))[:3]
        expected = node.T_world_cam[:3, :3] @ p_cam + node.T_world_cam[:3, 3]
        assert np.linalg.norm(p_world - expected) < 0.01
        # camera optical z (depth 0.9 m) is world +x from the camera at x = 1 m
        assert p_world[0] == pytest.approx(1.0 + p_cam[2], abs=0.01)
        for enc in ("rgb8", "bgr8"):                      # colour encodings: the same pose
            msg = h.image(T)
            msg.encoding, msg.step = enc, 3 * msg.width
            msg.data = np.repeat(np.frombuffer(bytes(msg.data), np.uint8), 3).tobytes()
            node._latest.pop("object")
            assert h.send_until(lambda: "object" in node._latest, image=msg)
            assert np.linalg.norm(node._latest["object"][1] - p_world) < 1e-6
    finally:
        h.close()


def test_node_aruco_bad_camera_info_and_images(ros_context):
    """A distortion OpenCV cannot use (3 coefficients; a fisheye model) is ignored, an image of
    another size than the CameraInfo's or an empty one skipped: each counted and warned, no
    object pose (no silently wrong one) and no exception out of the callbacks; a valid pair
    afterwards still gives the pose."""
    from test_aruco import pose

    h = ArucoHarness(ros_context)
    node, c = h.node, h.node.counters
    T = pose(np.pi + 0.2, 0.1, 0.0, [0.05, 0.02, 0.9])
    try:
        assert h.send_until(lambda: c["bad_camera_info"] >= 1, h.info(d=[0.01, 0.0, 0.0]))  # OpenCV asserts on 3
        assert h.send_until(lambda: c["no_camera_info"] >= 1, image=h.image(T))              # so no intrinsics
        assert h.send_until(lambda: "distortion_model" in node.last_error,
                            h.info(model="equidistant", d=[0.3, 0.1, 0.05, 0.02]))
        assert node.intrinsics is None
        # camera_info of 1280x960 (K doubled) with 640x480 images: depth would come out doubled
        assert h.send_until(lambda: node.intrinsics is not None, h.info(1280, 960, 2.0))
        assert h.send_until(lambda: "differs from the image 640x480" in node.last_error, image=h.image(T))
        # the right camera_info (rational_polynomial, zero D: no distortion), then an empty image
        assert h.send_until(lambda: node.intrinsics.width == 640, h.info(model="rational_polynomial", d=[0.0] * 8))
        assert h.send_until(lambda: c["bad_input"] >= 1, image=h.image(T, 0, 0))
        assert "object" not in node._latest and c["object_poses"] == 0 and c["errors"] == 0
        assert h.send_until(lambda: "object" in node._latest, image=h.image(T))
        p_cam = (T @ np.array([0.0, 0.0, -0.05, 1.0]))[:3]
        p_world = node.T_world_cam[:3, :3] @ p_cam + node.T_world_cam[:3, 3]
        assert np.linalg.norm(node._latest["object"][1] - p_world) < 0.01
        vals = {kv.key: kv.value for kv in node.diagnostics_status().values}
        assert vals["bad_camera_info"] == str(c["bad_camera_info"]) and vals["no_camera_info"] != "0"
    finally:
        h.close()


def test_node_aruco_two_marker_ids_without_a_marker_id_are_skipped(ros_context):
    """aruco_marker_id -1 (any) and markers 3 and 7 in the image: skipped, counted
    aruco_ambiguous, warned, /diagnostics WARN; one marker: its pose."""
    from test_aruco import pose, render
    a, b = render(pose(np.pi, 0.0, 0.0, [-0.15, 0.0, 0.8]), 7), render(pose(np.pi, 0.0, 0.0, [0.15, 0.0, 0.8]), 3)
    both = np.where(np.abs(a.astype(int) - 128) > np.abs(b.astype(int) - 128), a, b).astype(np.uint8)
    h = ArucoHarness(ros_context, marker_id=-1)
    node, c = h.node, h.node.counters
    try:
        assert h.send_until(lambda: c["aruco_ambiguous"] >= 1, h.info(), image=h.image(None, pixels=both))
        assert "object" not in node._latest and "ids 3, 7" in node.last_error and c["errors"] == 0
        status = node.diagnostics_status()
        assert status.level == DiagnosticStatus.WARN and "several marker ids" in status.message
        assert h.send_until(lambda: "object" in node._latest, image=h.image(None, pixels=a))
    finally:
        h.close()


def _js_names_positions(body, q):
    """Joint names and positions as the physics node's joint_states carries them."""
    model = body.pinocchio[0]
    return ([model.names[j] for j in range(2, model.njoints)], [q[model.joints[j].idx_q] for j in range(2, model.njoints)])


@pytest.mark.parametrize("hand_source", ["physics", "keypoints"])
def test_hands_from_the_physics_joint_state(ros_context, hand_source):
    """hand_source physics: the palms come from the physics node's urdf + joint_states +
    root_pose (here the only hand that reaches the object; the keypoint hands stay away), so
    the grasp and the estimate follow them; hand_source keypoints ignores them."""
    from rclpy.qos import DurabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from mocap_nodes.core.body_model import build_body
    from mocap_nodes.core.mass_hands import UrdfHandKinematics
    from mocap_nodes.ros_io.joint_state import JointStateCodec
    body = build_body(1.70, MB, "abcde")
    q0 = body.neutral_q()
    q0[:3] = 0.0
    palm_r0 = UrdfHandKinematics(body.urdf()).palms(*_js_names_positions(body, q0), q0[:3], q0[3:7])[1]
    h = Harness(ros_context, person_id="abcde", hand_source=hand_source, grf_topic="", cop_topic="")
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    urdf_pub = h.peer.create_publisher(String, "/humans/bodies/abcde/urdf", latched)
    js_pub = h.peer.create_publisher(JointState, "/humans/bodies/abcde/joint_states", RELIABLE)
    root_pub = h.peer.create_publisher(PoseStamped, "/humans/bodies/abcde/root_pose", RELIABLE)
    codec = JointStateCodec(body)
    try:
        urdf_pub.publish(String(data=body.urdf()))
        if hand_source == "physics":
            assert h.spin_until(lambda: h.matched(js_pub, root_pub) and h.node._hand_kin is not None)
        for k in range(90):
            stamp = T0 + k * DT
            z = 1.0 if k < 55 else 1.1
            palm_r = [0.0, -0.4, 0.8] if k < 40 else [0.45, -0.18, z]   # the physics body's right palm
            root = PoseStamped(header=Header(stamp=ns_to_stamp(stamp), frame_id="mocap_world"))
            root.pose.position = _pt(*(np.asarray(palm_r) - palm_r0))
            root.pose.orientation.w = 1.0
            root_pub.publish(root)
            js_pub.publish(codec.to_msg(stamp, q0))
            if hand_source == "physics":
                assert h.spin_until(lambda: h.node._latest.get("js", (0,))[0] == stamp
                                    and h.node._latest.get("root", (0,))[0] == stamp)
            h.frame(k, z, [0.0, -0.4, 0.8])                          # keypoint hands: always away
        c = h.node.counters
        if hand_source == "physics":
            assert c["hands_from_physics"] == 90 and c["hands_from_keypoints"] == 0
            assert c["grasps"] == 1 and c["estimates"] >= 20
            assert h.spin_until(lambda: len(h.estimates) == c["estimates"])
            assert estimate_from_msg(h.estimates[-1])["hands"] == (False, True)
            assert estimate_from_msg(h.estimates[-1])["person"] == "abcde"
        else:
            assert c["hands_from_physics"] == 0 and c["grasps"] == 0 and c["estimates"] == 0
        assert c["errors"] == 0 and c["bad_input"] == 0
    finally:
        h.close()


def test_joint_states_without_a_urdf_leave_the_keypoint_hands(ros_context):
    """hand_source physics, joint states but no URDF (no physics hands at all): the keypoint
    hands stay the one source, no frame is skipped."""
    from sensor_msgs.msg import JointState

    from mocap_nodes.core.body_model import build_body
    from mocap_nodes.ros_io.joint_state import JointStateCodec
    body = build_body(1.70, MB, "abcde")
    h = Harness(ros_context, person_id="abcde", grf_topic="", cop_topic="")
    js_pub = h.peer.create_publisher(JointState, "/humans/bodies/abcde/joint_states", RELIABLE)
    try:
        assert h.spin_until(lambda: h.matched(js_pub))
        for k in range(10):
            js_pub.publish(JointStateCodec(body).to_msg(T0 + k * DT, body.neutral_q()))
            assert h.spin_until(lambda: h.node._latest.get("js", (0,))[0] == T0 + k * DT)
            h.frame(k, 1.0, [0.0, -0.4, 0.8])
        c = h.node.counters
        assert c["hands_from_keypoints"] == 10 and c["no_hands"] == 0 and h.node._hand_kin is None
    finally:
        h.close()


def test_keypoint_frames_wait_for_the_physics_outputs_of_their_stamp(ros_context):
    """The physics outputs of a frame come after its keypoints (seconds later when the
    physics node runs behind): frames wait for the com / base_of_support of their own stamp
    and are then processed with them (paired), oldest first; with body_wait_s 0 at once."""
    for wait in (5.0, 0.0):
        h = Harness(ros_context, person_id="abcde", grf_topic="", cop_topic="", body_wait_s=wait)
        try:
            h.frame(0, 1.0, [0.0, -0.4, 0.8])              # the body inputs have been seen once
            base = dict(h.node.counters)
            stamps = [T0 + k * DT for k in range(1, 6)]
            for st in stamps:                              # keypoints of 5 frames first
                h.pubs["kp"].publish(keypoint_frame_to_msg(KeypointFrame(st, "cam", [_person([0.0, -0.4, 0.8])])))
            assert h.spin_until(lambda: h.node.counters["keypoint_frames"] == base["keypoint_frames"] + 5)
            processed = lambda: (h.node.counters["body_paired"] + h.node.counters["body_unpaired"]
                                 - base["body_paired"] - base["body_unpaired"])
            if wait:
                h.spin_until(lambda: False, 0.3)
                assert processed() == 0 and len(h.node._pending) == 5     # waiting for the physics outputs
            else:
                assert h.spin_until(lambda: processed() == 5) and not h.node._pending
            for st in stamps:                              # ... then the physics outputs
                hdr = Header(stamp=ns_to_stamp(st), frame_id="mocap_world")
                h.pubs["com"].publish(PointStamped(header=hdr, point=_pt(0.1, 0.0, 1.0)))
                poly = PolygonStamped(header=hdr)
                poly.polygon.points = [Point32(x=a, y=b, z=0.0) for a, b in [(-0.05, -0.15), (0.2, 0.0), (-0.05, 0.15)]]
                h.pubs["bos"].publish(poly)
            assert h.spin_until(lambda: processed() == 5) and not h.node._pending
            c = h.node.counters
            if wait:
                assert c["body_paired"] - base["body_paired"] == 5 and c["body_unpaired"] == base["body_unpaired"]
            else:
                assert c["body_unpaired"] - base["body_unpaired"] == 5
            assert c["errors"] == 0
        finally:
            h.close()


def test_camera_pose_from_tf_for_a_moving_camera(ros_context, monkeypatch):
    """camera_pose_source tf: object poses in a camera frame and keypoint hands are mapped
    with world_frame <- the message's frame_id from TF at its stamp (a stand-in tf2_ros:
    it is not a wheel); an input without a transform is skipped and counted. Without
    tf2_ros the mode is a clear start-up error."""
    import sys
    import types
    from mocap_nodes.ros_io.physics import camera_transform_msg
    tf_param = Parameter("camera_pose_source", value="tf")
    monkeypatch.setitem(sys.modules, "tf2_ros", None)
    with pytest.raises(ParameterError, match="tf2_ros"):
        MassCueNode(context=ros_context, parameter_overrides=[tf_param])
    with pytest.raises(ParameterError, match="camera_pose_source"):
        MassCueNode(context=ros_context, parameter_overrides=[Parameter("camera_pose_source", value="odom")])
    T_world_cam = np.eye(4)
    T_world_cam[:3, 3] = [1.0, 2.0, 0.5]   # the camera (optical axes = world axes here) moved
    calls = []

    class TransformException(Exception):
        pass

    class Buffer:
        def lookup_transform(self, target, source, time, timeout=None):
            calls.append((target, source, time.nanoseconds))
            if source != "head_camera":
                raise TransformException(f"no frame {source}")
            return camera_transform_msg(time.nanoseconds, target, source, T_world_cam)

    monkeypatch.setitem(sys.modules, "tf2_ros", types.SimpleNamespace(
        Buffer=Buffer, TransformListener=lambda buffer, node: None, TransformException=TransformException))
    node = MassCueNode(context=ros_context, parameter_overrides=[tf_param, Parameter("person_id", value="abcde"),
                                                                 Parameter("tf_timeout_s", value=0.01)])
    try:
        pose = PoseStamped(header=Header(stamp=ns_to_stamp(T0), frame_id="head_camera"))
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = 0.1, 0.2, 0.3
        node._on_object_pose(pose)
        np.testing.assert_allclose(node._latest["object"][1], [1.1, 2.2, 0.8])
        assert calls[-1] == ("mocap_world", "head_camera", T0)
        pose.header.frame_id, pose.header.stamp = "lost_camera", ns_to_stamp(T0 + DT)
        node._on_object_pose(pose)
        assert node.counters["camera_tf_unavailable"] == 1 and node._latest["object"][0] == T0
        pose.header.frame_id = "mocap_world"       # already in the world: no lookup
        n_calls = len(calls)
        node._on_object_pose(pose)
        assert len(calls) == n_calls and node._latest["object"][0] == T0 + DT
        seen = []
        real_update = node.tracker.update
        node.tracker.update = lambda t, palms, obj: (seen.append(np.array(palms)), real_update(t, palms, obj))[1]
        palm_cam = np.array([0.3, -0.2, 1.0])
        node._process(keypoint_frame_to_msg(KeypointFrame(T0 + 2 * DT, "head_camera", [_person(palm_cam)])))
        assert node.counters["hands_from_keypoints"] == 1
        np.testing.assert_allclose(seen[-1][1], palm_cam + [1.0, 2.0, 0.5], atol=1e-9)   # right palm in the world
        node._process(keypoint_frame_to_msg(KeypointFrame(T0 + 3 * DT, "lost_camera", [_person(palm_cam)])))
        assert node.counters["camera_tf_unavailable"] == 2 and node.counters["hands_from_keypoints"] == 1
        assert len(seen) == 1
    finally:
        node.destroy_node()


def test_a_republished_urdf_replaces_the_hand_kinematics(ros_context):
    """The physics node re-publishes <id>/urdf when it rebuilds the body (scene scale, bone
    calibration): the palms then come from the new body's arms."""
    from std_msgs.msg import String
    from mocap_nodes.core.body_model import build_body
    node = MassCueNode(context=ros_context, parameter_overrides=[Parameter("person_id", value="abcde")])
    try:
        old, new = build_body(1.70, 70.0, "abcde"), build_body(1.70, 70.0, "abcde", {"upper_arm": 1.1, "forearm": 1.1})
        names, pos = _js_names_positions(old, old.neutral_q())
        node._on_urdf(String(data=old.urdf()))
        p_old = node._hand_kin.palms(names, pos, [0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0])
        node._on_urdf(String(data=new.urdf()))
        p_new = node._hand_kin.palms(names, pos, [0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0])
        assert np.all(p_new[:, 2] < p_old[:, 2] - 0.02)   # longer arms: the hanging palms are lower
        node._on_urdf(String(data="<robot"))               # a malformed one is counted, the model kept
        assert node.counters["bad_input"] == 1 and node._hand_kin.palms(names, pos, [0.0, 0.0, 1.0],
                                                                        [0.0, 0.0, 0.0, 1.0])[0, 2] == p_new[0, 2]
    finally:
        node.destroy_node()


def test_the_first_hold_and_urdf_import_nothing_new(tmp_path):
    """In its own process (ros2 launch, mocap-bringup --processes) the node imports at
    start-up what its callbacks need: the first carried frame imported scipy.signal (5 s on a
    cold start, which stalled the node and lost most of the hold), the first URDF pinocchio."""
    import subprocess
    import sys
    from mocap_nodes.core.body_model import build_body
    (tmp_path / "body.urdf").write_text(build_body(1.7, MB, "abcde").urdf())
    script = f"""
import sys
import numpy as np
import rclpy
rclpy.init()
from mocap_nodes.nodes.mass_cue_node import MassCueNode
from mocap_nodes.core.mass import MassFrame
node = MassCueNode()
before = {{m.split(".")[0] for m in sys.modules}}
node._on_urdf(type("Msg", (), {{"data": open({str(tmp_path / "body.urdf")!r}).read()}})())
assert node._hand_kin is not None
foot = np.array([[-0.05, -0.15], [0.2, -0.15], [0.2, 0.15], [-0.05, 0.15]])
for k in range(60):
    frame = MassFrame(k / 30.0, [0.07, 0.0, 1.0], [0.45, -0.1, 1.1], foot, np.array([False, True]))
    est = node.estimator.update(frame, carried=True)
assert est is not None and np.isfinite(est.mass_kg)
new = sorted({{m.split(".")[0] for m in sys.modules}} - before)
print("NEW", new)
node.destroy_node()
rclpy.shutdown()
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "NEW []" in out.stdout, out.stdout
