"""Encoders of the physics outputs (one place, used by the physics node and offline processing).

Per person under ``/humans/bodies/<id>/`` (REP-155 namespace):

* ``joint_states`` / ``joint_states_kinematic``: sensor_msgs/JointState (see
  :mod:`.joint_state`; physics effort = joint torque [N m]);
* ``left_foot_wrench`` / ``right_foot_wrench``: geometry_msgs/WrenchStamped, the foot's
  ground-reaction wrench in the foot link frame (``l_foot_<id>``, ``r_foot_<id>``), moment
  about the ankle [N, N m];
* ``contacts``: sensor_msgs/PointCloud2 of the 4 sole contact points in the world frame:
  fields x, y, z [m], fx, fy, fz [N] (force on the body, world frame), active (UINT8,
  refined contact of the physics stage), point (UINT8: 0 l_heel, 1 l_forefoot, 2 r_heel,
  3 r_forefoot), link (UINT16, the body link the point belongs to: index into
  :data:`mocap_nodes.ros_io.scene.LINK_NAMES`, ``l_foot`` / ``r_foot``; links are suffixed
  ``_<id>`` in the URDF and TF);
* ``scene_contact_forces``: sensor_msgs/PointCloud2 of the body-scene contact points Stage III
  used (seat, table; from the scene-contact node), world frame: x, y, z [m] (body point),
  fx, fy, fz [N] (force on the body), link (UINT16, index into
  :data:`mocap_nodes.ros_io.scene.LINK_NAMES`); an empty cloud when there are none;
* ``root_pose``: geometry_msgs/PoseStamped, pose of ``body_<id>`` (hip midpoint) in the world
  (physics state; with ``joint_states`` the full configuration); ``root_pose_kinematic``: the
  same of the Stage I fit (with ``joint_states_kinematic`` its full configuration);
* ``root_twist`` / ``root_twist_kinematic``: geometry_msgs/TwistStamped, the root's velocity
  (physics / Stage I) in ``body_<id>``: linear [m/s] and angular [rad/s] of the hip midpoint,
  in the body frame's axes (pinocchio's free-flyer velocity; with the joint states' velocities
  the full qd);
* ``physics_status``: diagnostic_msgs/DiagnosticArray, one status per frame (stamped like the
  other outputs; what ``/diagnostics`` reports once a second for the last frame): level OK,
  WARN (a fallback: ``passthrough`` / ``reinit``, a failed solve, the contact stream
  interrupted: the person had foot contacts from the contact node and this frame has none,
  contacts from the geometric rule: no contact node estimate for the frame, e.g. no contact
  node running (from one camera the rule is poor: body GRF errors of 90 % BW were measured),
  or no foot observed: both feet out of the image or below the landmark confidence, so the
  per-foot forces, leg torques and base of support are the landmark model's guess of the
  legs, and after ``unobserved_feet_passthrough_s`` the kinematic fit is passed through
  without forces, fallback ``passthrough``)
  or ERROR (``hold``); message = the solver status (and the interruption, the unobserved
  feet); values ``balanced``, ``solver_status``, ``fallback``, ``pose_corrected``,
  ``contacts_source`` (node / held / geometric), ``contacts_interrupted``, ``substeps``,
  ``feet_observed`` (both / left / right / none / unknown,
  :func:`mocap_nodes.core.landmarks.sides_observed_label`), ``arms_observed`` (the same of the
  arms: elbow and wrist confident and inside the image; an arm not observed, e.g. outside the
  image, is the landmark model's guess; no level change). A tracked person whose
  keypoints in a frame cannot be used (bad keypoints, a refused id) gets
  only this status, level ERROR, "skipped: <why>", value ``fallback`` skipped
  (:func:`physics_skipped_msg`); a forgotten one a last STALE status;
* ``com``: geometry_msgs/PointStamped, whole-body CoM in the world frame [m];
* ``base_of_support``: geometry_msgs/PolygonStamped, base of support (world x, y at the
  floor, z = 0); ``cop``: geometry_msgs/PointStamped, the centre of pressure (NaN without
  contact force);
* ``root_residual``: geometry_msgs/WrenchStamped, the residual ("virtual") root wrench in
  ``body_<id>`` [N, N m];
* ``/mocap/markers``: visualization_msgs/MarkerArray (skeleton, GRF arrows, CoM, base of
  support) — display only.
"""
from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import (Point, Point32, PointStamped, PolygonStamped, PoseStamped, Quaternion,
                               TransformStamped, TwistStamped, Vector3, WrenchStamped)
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from typing import Collection, Optional

from ..core.errors import InputShapeError, InputValueError
from ..core.landmarks import BLAZEPOSE_EDGES, sides_observed_label
from ..core.pipeline import FEET_UNOBSERVED_STATUS, FootWrenches, PersonState
from .joint_state import JointStateCodec
from .stamps import stamped_header
from .pointcloud import array_to_pointcloud2

CONTACT_CLOUD_DTYPE = np.dtype({
    "names": ["x", "y", "z", "fx", "fy", "fz", "active", "point", "link"],
    "formats": ["<f4"] * 6 + ["u1", "u1", "<u2"],
    "offsets": [0, 4, 8, 12, 16, 20, 24, 25, 26],
    "itemsize": 28,
})
CONTACT_POINT_LINKS = ("l_foot", "l_foot", "r_foot", "r_foot")  #: link of each sole point, order of ``point``
SCENE_FORCE_DTYPE = np.dtype({
    "names": ["x", "y", "z", "fx", "fy", "fz", "link"],
    "formats": ["<f4"] * 6 + ["<u2"],
    "offsets": [0, 4, 8, 12, 16, 20, 24],
    "itemsize": 28,
})
GRF_ARROW_SCALE_M_PER_N = 0.001  # marker arrow length per newton
#: [s] display markers expire this long after their frame (they are republished every frame):
#: a person who left does not stay in RViz
MARKER_LIFETIME_S = 1.0


def with_lifetime(markers: MarkerArray) -> MarkerArray:
    """``markers`` with every marker's lifetime set to :data:`MARKER_LIFETIME_S`."""
    from builtin_interfaces.msg import Duration
    sec = int(MARKER_LIFETIME_S)
    for m in markers.markers:
        m.lifetime = Duration(sec=sec, nanosec=int(round((MARKER_LIFETIME_S - sec) * 1e9)))
    return markers
MARKERS_TOPIC = "/mocap/markers"  #: absolute topic of the display markers



def wrench_msg(stamp_ns: int, frame_id: str, wrench: np.ndarray) -> WrenchStamped:
    """(6,) [force N, moment N m] -> WrenchStamped."""
    w = np.asarray(wrench, float)
    if w.shape != (6,):
        raise InputShapeError(f"wrench: expected shape (6,), got {w.shape}")
    msg = WrenchStamped(header=stamped_header(stamp_ns, frame_id))
    msg.wrench.force = Vector3(x=float(w[0]), y=float(w[1]), z=float(w[2]))
    msg.wrench.torque = Vector3(x=float(w[3]), y=float(w[4]), z=float(w[5]))
    return msg


def contact_cloud_msg(stamp_ns: int, frame_id: str, positions_m: np.ndarray, forces_N: np.ndarray,
                      active: np.ndarray) -> PointCloud2:
    """The 4 sole contact points with their forces (see the module docstring)."""
    p, f, a = np.asarray(positions_m, float), np.asarray(forces_N, float), np.asarray(active, bool)
    if p.shape != (4, 3) or f.shape != (4, 3) or a.shape != (4,):
        raise InputShapeError(f"contact cloud: expected (4, 3), (4, 3), (4,), got {p.shape}, {f.shape}, {a.shape}")
    arr = np.zeros(4, CONTACT_CLOUD_DTYPE)
    arr["x"], arr["y"], arr["z"] = p.T
    arr["fx"], arr["fy"], arr["fz"] = f.T
    arr["active"] = a
    arr["point"] = np.arange(4)
    from .scene import LINK_NAMES
    arr["link"] = [LINK_NAMES.index(n) for n in CONTACT_POINT_LINKS]
    return array_to_pointcloud2(arr, stamped_header(stamp_ns, frame_id), is_dense=bool(np.all(np.isfinite(f))))


def point_msg(stamp_ns: int, frame_id: str, p: np.ndarray) -> PointStamped:
    """PointStamped of the point ``p`` (3,) [m] given in ``frame_id`` (CoM, CoP: the world
    frame), stamped ``stamp_ns`` [ns]; NaN stays NaN."""
    p = np.asarray(p, float)
    return PointStamped(header=stamped_header(stamp_ns, frame_id), point=Point(x=float(p[0]), y=float(p[1]), z=float(p[2])))


def root_pose_msg(stamp_ns: int, frame_id: str, q: np.ndarray) -> PoseStamped:
    """Pose of ``body_<id>`` (hip midpoint) in the world from a pinocchio configuration
    (position [m], quaternion x, y, z, w): with ``joint_states`` the full body state."""
    q = np.asarray(q, float)
    msg = PoseStamped(header=stamped_header(stamp_ns, frame_id))
    msg.pose.position = Point(x=float(q[0]), y=float(q[1]), z=float(q[2]))
    msg.pose.orientation = Quaternion(x=float(q[3]), y=float(q[4]), z=float(q[5]), w=float(q[6]))
    return msg


def root_twist_msg(stamp_ns: int, frame_id: str, v: np.ndarray) -> TwistStamped:
    """Root velocity from a pinocchio velocity ``v`` (41,): the free-flyer's linear [m/s] and
    angular [rad/s] velocity in the root frame ``frame_id`` (``body_<id>``)."""
    v = np.asarray(v, float)
    msg = TwistStamped(header=stamped_header(stamp_ns, frame_id))
    msg.twist.linear = Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))
    msg.twist.angular = Vector3(x=float(v[3]), y=float(v[4]), z=float(v[5]))
    return msg


#: the physics status' words for a frame without an observed foot, simulated / passed through
NO_FOOT_OBSERVED = "no foot observed: per-foot forces, leg torques and base of support are guessed"
NO_FOOT_PASSTHROUGH = "no foot observed: the kinematic fit is passed through, no forces"


def simulated_with_geometric_rule(st: PersonState) -> bool:
    """Whether Stage III simulated the frame with the geometric contact rule (no contact
    node estimate; not a passthrough or hold frame)."""
    return str(st.contacts_source) == "geometric" and st.physics.fallback not in ("passthrough", "hold")


def physics_status_name(person_id: str) -> str:
    """The ``name`` of a person's per-frame physics status."""
    return f"physics/{person_id}"


def _status_only_msg(stamp_ns: int, person_id: str, level: int, message: str, values: dict) -> DiagnosticArray:
    status = DiagnosticStatus(level=level, name=physics_status_name(person_id), hardware_id=person_id,
                              message=message, values=[KeyValue(key=k, value=v) for k, v in values.items()])
    return DiagnosticArray(header=stamped_header(stamp_ns, ""), status=[status])


def physics_forgotten_msg(stamp_ns: int, person_id: str, reason: str) -> DiagnosticArray:
    """A forgotten person's last ``physics_status``: level STALE, "person forgotten (``reason``):
    its topics are released", stamped ``stamp_ns`` (the frame that forgot it)."""
    return _status_only_msg(stamp_ns, person_id, DiagnosticStatus.STALE,
                            f"person forgotten ({reason}): its topics are released", {})


def physics_skipped_msg(stamp_ns: int, person_id: str, reason: str) -> DiagnosticArray:
    """The ``physics_status`` of a tracked person the frame stamped ``stamp_ns`` had but could
    not use (``reason``, e.g. bad keypoints): level ERROR, "skipped: ...", value ``fallback``
    skipped; none of the person's other outputs has this frame."""
    return _status_only_msg(stamp_ns, person_id, DiagnosticStatus.ERROR, f"skipped: {reason}",
                            {"fallback": "skipped"})


def physics_status_msg(stamp_ns: int, name: str, st: PersonState) -> DiagnosticArray:
    """One frame's Stage III status as a DiagnosticArray with one status ``name`` (see the
    module docstring for levels and values)."""
    ph = st.physics
    interrupted = bool(getattr(st, "contacts_interrupted", False))
    feet = sides_observed_label(getattr(st, "feet_observed", None))
    geometric = str(st.contacts_source) == "geometric"
    if ph.fallback == "hold":
        level = DiagnosticStatus.ERROR
    elif ph.fallback is not None or ph.solver_status != "ok" or interrupted or feet == "none" or geometric:
        level = DiagnosticStatus.WARN
    else:
        level = DiagnosticStatus.OK
    message = str(ph.solver_status)
    if interrupted:
        message += f"; contact stream interrupted (contacts {st.contacts_source})"
    elif simulated_with_geometric_rule(st):
        message += "; no contact estimate: geometric contact rule"
    if feet == "none":
        if ph.solver_status == FEET_UNOBSERVED_STATUS:
            message = message.replace(FEET_UNOBSERVED_STATUS, NO_FOOT_PASSTHROUGH, 1)
        else:
            message += "; " + NO_FOOT_OBSERVED
    values = {"balanced": str(bool(ph.balanced)).lower(), "solver_status": str(ph.solver_status),
              "fallback": "none" if ph.fallback is None else str(ph.fallback),
              "pose_corrected": str(bool(ph.pose_corrected)).lower(),
              "contacts_source": str(st.contacts_source), "contacts_interrupted": str(interrupted).lower(),
              "substeps": str(int(ph.substeps)), "feet_observed": feet,
              "arms_observed": sides_observed_label(getattr(st, "arms_observed", None))}
    status = DiagnosticStatus(level=level, name=name, message=message, hardware_id=st.person_id,
                              values=[KeyValue(key=k, value=v) for k, v in values.items()])
    return DiagnosticArray(header=stamped_header(stamp_ns, ""), status=[status])


def root_transform_msg(root_pose: PoseStamped, child_frame_id: str) -> TransformStamped:
    """The root pose as a TF transform ``root_pose.header.frame_id -> child_frame_id``
    (``body_<id>``), same stamp."""
    p, o = root_pose.pose.position, root_pose.pose.orientation
    t = TransformStamped(header=root_pose.header, child_frame_id=child_frame_id)
    t.transform.translation = Vector3(x=p.x, y=p.y, z=p.z)
    t.transform.rotation = Quaternion(x=o.x, y=o.y, z=o.z, w=o.w)
    return t


def camera_transform_msg(stamp_ns: int, world_frame: str, camera_frame: str,
                         T_world_cam: np.ndarray) -> TransformStamped:
    """TF ``world_frame -> camera_frame`` (the camera optical frame of the images) from the
    4x4 camera pose ``T_world_cam`` [m]."""
    from transforms3d.quaternions import mat2quat
    T = np.asarray(T_world_cam, float)
    w, x, y, z = mat2quat(T[:3, :3])
    t = TransformStamped(header=stamped_header(stamp_ns, world_frame), child_frame_id=camera_frame)
    t.transform.translation = Vector3(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3]))
    t.transform.rotation = Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))
    return t


def transform_msg_to_matrix(t) -> np.ndarray:
    """4x4 pose [m] of a geometry_msgs/TransformStamped (or Transform): the child frame in
    the header frame (the quaternion normalised); the inverse of :func:`camera_transform_msg`.
    Raises InputValueError for a non-finite translation or a zero quaternion."""
    from transforms3d.quaternions import quat2mat
    tr = getattr(t, "transform", t)
    q = np.array([tr.rotation.w, tr.rotation.x, tr.rotation.y, tr.rotation.z], float)
    p = np.array([tr.translation.x, tr.translation.y, tr.translation.z], float)
    n = float(np.linalg.norm(q))
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(p))) or n < 1e-9:
        raise InputValueError(f"transform: expected a finite translation and a non-zero quaternion, got "
                              f"{p.tolist()} / {q.tolist()}")
    T = np.eye(4)
    T[:3, :3] = quat2mat(q / n)
    T[:3, 3] = p
    return T


def polygon_msg(stamp_ns: int, frame_id: str, xy: np.ndarray) -> PolygonStamped:
    """Base of support: (K, 2) world x, y [m] -> PolygonStamped at z = 0."""
    msg = PolygonStamped(header=stamped_header(stamp_ns, frame_id))
    msg.polygon.points = [Point32(x=float(x), y=float(y), z=0.0) for x, y in np.asarray(xy, float).reshape(-1, 2)]
    return msg


def markers_msg(stamp_ns: int, frame_id: str, person_id: str, landmarks_world: np.ndarray,
                contact_positions: np.ndarray, contact_forces: np.ndarray, com: np.ndarray,
                support_xy: np.ndarray, balanced: bool) -> MarkerArray:
    """Display markers of one person (namespace ``mocap/<id>``): skeleton lines, GRF arrows
    (1 mm per N), CoM sphere (green when balanced, red otherwise), base-of-support outline;
    each expires after :data:`MARKER_LIFETIME_S`."""
    h = stamped_header(stamp_ns, frame_id)
    ns = f"mocap/{person_id}"
    out = MarkerArray()
    L = np.asarray(landmarks_world, float)
    sk = Marker(header=h, ns=ns, id=0, type=Marker.LINE_LIST, action=Marker.ADD)
    sk.scale.x = 0.02
    sk.color = ColorRGBA(r=0.2, g=0.6, b=1.0, a=1.0)
    sk.points = [Point(x=float(L[i, 0]), y=float(L[i, 1]), z=float(L[i, 2]))
                 for e in BLAZEPOSE_EDGES for i in e if np.all(np.isfinite(L[list(e)]))]
    out.markers.append(sk)
    for k in range(4):
        p, f = np.asarray(contact_positions[k], float), np.asarray(contact_forces[k], float)
        arr = Marker(header=h, ns=ns, id=1 + k, type=Marker.ARROW, action=Marker.ADD)
        arr.scale = Vector3(x=0.015, y=0.03, z=0.03)
        arr.color = ColorRGBA(r=1.0, g=0.5, b=0.0, a=1.0)
        if np.all(np.isfinite(p)) and np.all(np.isfinite(f)) and np.linalg.norm(f) > 1.0:
            tip = p + GRF_ARROW_SCALE_M_PER_N * f
            arr.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                          Point(x=float(tip[0]), y=float(tip[1]), z=float(tip[2]))]
        else:
            arr.action = Marker.DELETE
        out.markers.append(arr)
    c = Marker(header=h, ns=ns, id=5, type=Marker.SPHERE, action=Marker.ADD)
    c.scale = Vector3(x=0.06, y=0.06, z=0.06)
    c.color = ColorRGBA(r=0.1, g=0.9, b=0.1, a=1.0) if balanced else ColorRGBA(r=0.9, g=0.1, b=0.1, a=1.0)
    com = np.asarray(com, float)
    if np.all(np.isfinite(com)):
        c.pose.position = Point(x=float(com[0]), y=float(com[1]), z=float(com[2]))
        c.pose.orientation.w = 1.0
    else:
        c.action = Marker.DELETE
    out.markers.append(c)
    bos = Marker(header=h, ns=ns, id=6, type=Marker.LINE_STRIP, action=Marker.ADD)
    bos.scale.x = 0.01
    bos.color = ColorRGBA(r=1.0, g=1.0, b=0.0, a=1.0)
    xy = np.asarray(support_xy, float).reshape(-1, 2)
    if len(xy) >= 2 and np.all(np.isfinite(xy)):
        bos.points = [Point(x=float(x), y=float(y), z=0.0) for x, y in np.vstack([xy, xy[:1]])]
    else:
        bos.action = Marker.DELETE
    out.markers.append(bos)
    return with_lifetime(out)


class PersonMessageEncoder:
    """All standard output messages of one person and frame — the one mapping used by the
    physics node (publishing) and offline processing (writing a bag).

    ``messages(state, world_frame, markers, wanted=None)`` -> ``[(suffix, msg), ...]`` with
    suffixes relative to ``<bodies_prefix>/<id>/`` except :data:`MARKERS_TOPIC` (absolute);
    ``urdf`` is not included (published once per person and per rebuilt body); ``wanted``: the suffixes to build
    (None = all; the node passes the topics that have subscribers). Rules: physics joint
    states only with a finite physics state (effort/velocity dropped when not finite);
    kinematic joint states only for valid fits; wrenches, contacts and root residual only
    with finite contact forces.
    """

    def __init__(self, body, fitter):
        self.body = body
        self.fitter = fitter  # the person's KinematicFitter (forward kinematics helpers)
        self.codec = JointStateCodec(body)
        self.wrenches = FootWrenches(body)

    def messages(self, st: PersonState, world_frame: str, markers: bool = True,
                 wanted: Optional[Collection[str]] = None) -> list:
        """``[(suffix, msg), ...]`` of one person's frame ``st`` (the class docstring's rules);
        world-frame messages carry ``world_frame``, body-frame ones ``body_<id>`` / the foot
        links; every stamp is ``st.stamp_ns``; ``markers``: also the display markers."""
        ph, fit, stamp = st.physics, st.fit, st.stamp_ns
        out: list = []

        def want(suffix: str) -> bool:
            return wanted is None or suffix in wanted

        finite_q = bool(np.all(np.isfinite(ph.q)))
        if finite_q:
            if want("joint_states"):
                v = ph.v if np.all(np.isfinite(ph.v)) else None
                tau = ph.tau_joint_Nm if np.all(np.isfinite(ph.tau_joint_Nm)) else None
                out.append(("joint_states", self.codec.to_msg(stamp, ph.q, v, tau)))
            if want("root_pose"):
                out.append(("root_pose", root_pose_msg(stamp, world_frame, ph.q)))
            if want("root_twist") and np.all(np.isfinite(ph.v[:6])):
                out.append(("root_twist", root_twist_msg(stamp, self.body.name("body"), ph.v)))
        if fit.valid and np.all(np.isfinite(fit.q)):
            if want("joint_states_kinematic"):
                out.append(("joint_states_kinematic", self.codec.to_msg(stamp, fit.q, fit.qd)))
            if want("root_pose_kinematic"):
                out.append(("root_pose_kinematic", root_pose_msg(stamp, world_frame, fit.q)))
            if want("root_twist_kinematic") and np.all(np.isfinite(fit.qd[:6])):
                out.append(("root_twist_kinematic", root_twist_msg(stamp, self.body.name("body"), fit.qd)))
        if want("physics_status"):
            out.append(("physics_status", physics_status_msg(stamp, physics_status_name(st.person_id), st)))
        pos: Optional[np.ndarray] = None
        if finite_q and np.all(np.isfinite(ph.contact_force_world_N)):
            pos = self._application_points(ph)
            wrenches = ("left_foot_wrench", "right_foot_wrench")
            if any(want(name) for name in wrenches):
                w = self.wrenches.compute(ph.q, ph.contact_force_world_N, pos)
                out += [(name, wrench_msg(stamp, self.wrenches.foot_frames[side], w[side]))
                        for side, name in enumerate(wrenches) if want(name)]
            if want("contacts"):  # at the sole points (body-fixed: a foot reference for the mass node)
                out.append(("contacts", contact_cloud_msg(stamp, world_frame, self.fitter.contact_points_world(ph.q),
                                                          ph.contact_force_world_N, ph.contact_active)))
            if want("root_residual"):
                out.append(("root_residual", wrench_msg(stamp, self.body.name("body"), ph.root_residual_wrench)))
            if want("scene_contact_forces"):
                out.append(("scene_contact_forces", self._scene_forces_msg(stamp, world_frame, ph)))
        if want("com"):
            out.append(("com", point_msg(stamp, world_frame, ph.com_world_m)))
        if want("cop"):
            out.append(("cop", point_msg(stamp, world_frame, ph.cop_world_m)))
        if want("base_of_support"):
            out.append(("base_of_support", polygon_msg(stamp, world_frame, ph.support_polygon_world_m)))
        if markers and finite_q:
            if pos is None:
                pos = self.fitter.contact_points_world(ph.q)
            out.append((MARKERS_TOPIC, markers_msg(stamp, world_frame, st.person_id,
                                                   self.fitter.landmarks_world(ph.q), pos,
                                                   ph.contact_force_world_N, ph.com_world_m,
                                                   ph.support_polygon_world_m, ph.balanced)))
        return out

    def _application_points(self, ph) -> np.ndarray:
        """(4, 3) [m, world] where the sole contacts' forces act (``contact_point_world_m``),
        or the contact frames of ``ph.q`` where the stage gives none."""
        app = ph.contact_point_world_m
        if app is not None and np.all(np.isfinite(app)):
            return np.asarray(app, float)
        return self.fitter.contact_points_world(ph.q)

    def _scene_forces_msg(self, stamp: int, world_frame: str, ph) -> PointCloud2:
        from .scene import LINK_NAMES
        sfx = "_" + self.body.params.person_id
        links = [f[:-len(sfx)] if f.endswith(sfx) else f for f in ph.extra_contact_frames]
        arr = np.zeros(len(links), SCENE_FORCE_DTYPE)
        if len(links):
            arr["x"], arr["y"], arr["z"] = np.asarray(ph.extra_contact_points_world_m, float).T
            arr["fx"], arr["fy"], arr["fz"] = np.asarray(ph.extra_contact_force_world_N, float).T
            arr["link"] = [LINK_NAMES.index(n) if n in LINK_NAMES else 0xFFFF for n in links]
        return array_to_pointcloud2(arr, stamped_header(stamp, world_frame))


#: Scene contact coordinates beyond this [m] (from the world origin) are no reading.
MAX_SCENE_COORD_M = 1000.0
#: A body point flagged in contact farther than this from the scene surface [m] is no reading
#: (the scene stage's contacts lie within 0.25 m, penetrations within 0.3 m).
MAX_CONTACT_SIGNED_DISTANCE_M = 1.0


def scene_contacts_from_cloud(arr: np.ndarray, person_id: str, exclude_links=("l_foot", "r_foot"),
                              min_support_normal_z: float = -1.0) -> dict:
    """The contact points of a scene node ``scene_body_contacts`` cloud (structured array of
    :data:`mocap_nodes.ros_io.scene.BODY_CONTACT_DTYPE`) as :class:`SceneInput` fields:
    points with ``contact`` set on links other than ``exclude_links`` (the physics stage has
    its own sole points) whose scene normal (taken as minus the outward body normal) has a
    world z component of at least ``min_support_normal_z`` (e.g. 0.7: seats and table tops,
    not walls), link indices -> pinocchio frame names ``<link>_<person_id>``.
    Raises :class:`InputShapeError` on an unknown link index, :class:`InputValueError` on
    non-finite or implausible values (the whole message is refused: counted ``scene_bad``)."""
    from .scene import LINK_NAMES
    arr = np.asarray(arr)
    link = np.asarray(arr["link"], int)
    if link.size and (link.min() < 0 or link.max() >= len(LINK_NAMES)):
        raise InputShapeError(f"scene_body_contacts: link index outside 0..{len(LINK_NAMES) - 1}")
    P = np.stack([arr["x"], arr["y"], arr["z"]], axis=-1).astype(float).reshape(-1, 3)
    N = np.stack([arr["nx"], arr["ny"], arr["nz"]], axis=-1).astype(float).reshape(-1, 3)
    prob, dist = np.asarray(arr["probability"], float), np.asarray(arr["signed_distance"], float)
    flag = np.asarray(arr["contact"]).astype(float)
    with np.errstate(invalid="ignore"):
        sane = (np.all(np.isfinite(P), axis=1) & (np.abs(P).max(axis=1, initial=0.0) <= MAX_SCENE_COORD_M)
                & np.all(np.isfinite(N), axis=1) & (np.abs(np.linalg.norm(N, axis=1) - 1.0) <= 0.1)
                & (prob >= 0.0) & (prob <= 1.0) & np.isfinite(dist) & (np.abs(dist) <= MAX_SCENE_COORD_M)
                & ((flag == 0) | ((flag == 1) & (np.abs(dist) <= MAX_CONTACT_SIGNED_DISTANCE_M))))
    if not np.all(sane):
        raise InputValueError(f"scene_body_contacts: {int(np.count_nonzero(~sane))} points with non-finite or "
                              f"implausible values (|x| > {MAX_SCENE_COORD_M:g} m, non-unit normal, probability "
                              f"outside [0, 1], contact flag not 0 / 1, a contact more than "
                              f"{MAX_CONTACT_SIGNED_DISTANCE_M:g} m from the scene)")
    keep = (flag == 1) & ~np.isin(link, [LINK_NAMES.index(n) for n in exclude_links])
    keep &= -np.asarray(arr["nz"], float) >= float(min_support_normal_z)
    a = arr[keep]
    return {"points_world_m": np.stack([a["x"], a["y"], a["z"]], axis=1).astype(float),
            "body_normals_world": np.stack([a["nx"], a["ny"], a["nz"]], axis=1).astype(float),
            "signed_distance_m": np.asarray(a["signed_distance"], float),
            "probability": np.asarray(a["probability"], float),
            "link_frames": tuple(f"{LINK_NAMES[i]}_{person_id}" for i in link[keep])}
