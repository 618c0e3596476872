"""Wire formats of the scene-contact node (sensor_msgs/PointCloud2 with named fields).

All clouds are little-endian, ``height = 1``, stamped with the image stamp, in the scene /
world frame (``frame_id`` = the node's ``world_frame``: z up, floor z = 0) [m].

* ``SCENE_MAP_DTYPE`` (``/mocap/scene_contacts``): scene points with a contact probability
  > the node's ``map_min_probability``: x, y, z [m] (FLOAT32), probability (FLOAT32, 0..1),
  person (UINT32, base-26 code of the 5-letter id, :func:`mocap_nodes.core.ids.encode_id`).
* ``BODY_CONTACT_DTYPE`` (``<prefix>/<id>/scene_body_contacts``): the body surface points
  (about 600) of one person: x, y, z [m], nx, ny, nz (outward body normal), probability
  (FLOAT32), contact (UINT8, after hysteresis), link (UINT16, index into the link table
  :data:`LINK_NAMES`), signed_distance (FLOAT32 [m], inside the scene < 0).
* ``SUMMARY_DTYPE`` (``<prefix>/<id>/scene_contact_summary``): one row per body region
  (:data:`REGION_NAMES`, :data:`mocap_nodes.core.scene.REGIONS`): region (UINT16), contact
  (UINT8), probability (FLOAT32, max over the region's points), x, y, z [m] (centroid of the
  region's contact points, NaN without contact), nx, ny, nz (mean scene normal there, NaN).
* ``scene_correction`` (sensor_msgs/JointState, self-describing names): position =
  [root_correction_x, root_correction_y, root_correction_z] [m, world] and body_scale h
  [1] (the person is h x the model, about the root): the correction the physics stage can
  apply to its root translation and scale (there is no standard stamped "scale" message).
"""
from __future__ import annotations

import math

import numpy as np
from sensor_msgs.msg import JointState, PointCloud2

from ..core.errors import InputShapeError, InputValueError
from ..core.ids import decode_id, encode_id
from ..core.scene import REGIONS, BodySurface, DenseContacts
from .stamps import stamped_header
from .physics import root_pose_msg, with_lifetime  # noqa: F401 - root_pose_msg re-exported: the scene node publishes it too
from .pointcloud import array_to_pointcloud2, pointcloud2_to_array

SCENE_MAP_DTYPE = np.dtype({"names": ["x", "y", "z", "probability", "person"],
                            "formats": ["<f4", "<f4", "<f4", "<f4", "<u4"],
                            "offsets": [0, 4, 8, 12, 16], "itemsize": 20})
BODY_CONTACT_DTYPE = np.dtype({"names": ["x", "y", "z", "nx", "ny", "nz", "probability", "signed_distance",
                                         "contact", "link"],
                               "formats": ["<f4"] * 8 + ["u1", "<u2"],
                               "offsets": [0, 4, 8, 12, 16, 20, 24, 28, 32, 34], "itemsize": 36})
SUMMARY_DTYPE = np.dtype({"names": ["x", "y", "z", "nx", "ny", "nz", "probability", "region", "contact"],
                          "formats": ["<f4"] * 7 + ["<u2", "u1"],
                          "offsets": [0, 4, 8, 12, 16, 20, 24, 28, 30], "itemsize": 32})
REGION_NAMES = tuple(REGIONS)
#: link table of the ``link`` field: BodySurface.link_names of build_body (sorted base names)
LINK_NAMES = ("abdomen", "body", "head", "l_foot", "l_forearm", "l_hand", "l_shank", "l_thigh", "l_upper_arm",
              "r_foot", "r_forearm", "r_hand", "r_shank", "r_thigh", "r_upper_arm", "torso")
CORRECTION_NAMES = ("root_correction_x", "root_correction_y", "root_correction_z", "body_scale")



def scene_map_msg(stamp_ns: int, frame_id: str, maps: list[tuple[str, np.ndarray, np.ndarray]],
                  min_probability: float = 0.05) -> PointCloud2:
    """``maps`` = [(person_id, scene points (K, 3) [m], probability (K,))] -> one cloud of all
    persons' contact-map points with probability > ``min_probability``."""
    rows = []
    for pid, pts, prob in maps:
        keep = np.asarray(prob) > min_probability
        a = np.zeros(int(keep.sum()), SCENE_MAP_DTYPE)
        P = np.asarray(pts, float).reshape(-1, 3)[keep]
        a["x"], a["y"], a["z"] = P[:, 0], P[:, 1], P[:, 2]
        a["probability"] = np.asarray(prob)[keep]
        a["person"] = encode_id(pid)
        rows.append(a)
    arr = np.concatenate(rows) if rows else np.zeros(0, SCENE_MAP_DTYPE)
    return array_to_pointcloud2(arr, stamped_header(stamp_ns, frame_id), is_dense=True)


def msg_to_scene_map(msg: PointCloud2) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Scene-map cloud -> {person_id: (points (K, 3) [m], probability (K,))}."""
    a = pointcloud2_to_array(msg, required=SCENE_MAP_DTYPE.names)
    out = {}
    for code in np.unique(a["person"]):
        r = a[a["person"] == code]
        out[decode_id(int(code))] = (np.c_[r["x"], r["y"], r["z"]].astype(float), r["probability"].astype(float))
    return out


def body_contacts_msg(stamp_ns: int, frame_id: str, surface: BodySurface, c: DenseContacts) -> PointCloud2:
    """Dense body contacts of one person (all surface points)."""
    if tuple(surface.link_names) != LINK_NAMES:
        raise InputShapeError(f"body links: expected {LINK_NAMES}, got {tuple(surface.link_names)}")
    X, N = c.points.points_world_m, c.points.normals_world
    a = np.zeros(X.shape[0], BODY_CONTACT_DTYPE)
    for i, k in enumerate("xyz"):
        a[k] = X[:, i]
        a["n" + k] = N[:, i]
    a["probability"] = c.probability
    a["signed_distance"] = np.where(np.isfinite(c.signed_distance_m), c.signed_distance_m, np.nan)
    a["contact"] = c.contact
    a["link"] = surface.point_link
    return array_to_pointcloud2(a, stamped_header(stamp_ns, frame_id))


def msg_to_body_contacts(msg: PointCloud2) -> np.ndarray:
    """Body-contact cloud -> structured array (fields of :data:`BODY_CONTACT_DTYPE`)."""
    return pointcloud2_to_array(msg, required=BODY_CONTACT_DTYPE.names)


def summary_msg(stamp_ns: int, frame_id: str, surface: BodySurface, c: DenseContacts) -> PointCloud2:
    """Per-region contact summary of one person (one row per :data:`REGION_NAMES`)."""
    a = np.zeros(len(REGION_NAMES), SUMMARY_DTYPE)
    for r, name in enumerate(REGION_NAMES):
        m = surface.link_mask(REGIONS[name])
        mc = m & c.contact
        a["region"][r] = r
        a["contact"][r] = bool(c.region_contact[name])
        a["probability"][r] = float(c.probability[m].max()) if m.any() else 0.0
        if mc.any():
            ctr = c.points.points_world_m[mc].mean(axis=0)
            nrm = c.scene_normal_world[mc].mean(axis=0)
            nrm = nrm / max(np.linalg.norm(nrm), 1e-12)
        else:
            ctr = nrm = np.full(3, np.nan)
        for i, k in enumerate("xyz"):
            a[k][r] = ctr[i]
            a["n" + k][r] = nrm[i]
    return array_to_pointcloud2(a, stamped_header(stamp_ns, frame_id))


def msg_to_summary(msg: PointCloud2) -> dict[str, dict]:
    """Summary cloud -> {region name: {contact, probability, point (3,), normal (3,)}}."""
    a = pointcloud2_to_array(msg, required=SUMMARY_DTYPE.names)
    out = {}
    for row in a:
        r = int(row["region"])
        if r >= len(REGION_NAMES):
            raise InputShapeError(f"summary region: expected < {len(REGION_NAMES)}, got {r}")
        out[REGION_NAMES[r]] = {"contact": bool(row["contact"]), "probability": float(row["probability"]),
                                "point": np.array([row["x"], row["y"], row["z"]], float),
                                "normal": np.array([row["nx"], row["ny"], row["nz"]], float)}
    return out


def correction_msg(stamp_ns: int, frame_id: str, root_correction_world_m: np.ndarray, scale: float) -> JointState:
    """Root translation correction [m, world] and body scale as a named JointState."""
    d = np.asarray(root_correction_world_m, float)
    if d.shape != (3,):
        raise InputShapeError(f"root_correction_world_m: expected shape (3,), got {d.shape}")
    return JointState(header=stamped_header(stamp_ns, frame_id), name=list(CORRECTION_NAMES),
                      position=[float(d[0]), float(d[1]), float(d[2]), float(scale)])


#: A scene root correction longer than this [m] is no reading (the physics pipeline also
#: bounds the move relative to the person's distance: core.pipeline.plausible_root_correction).
MAX_ROOT_CORRECTION_M = 50.0


def msg_to_correction(msg: JointState) -> tuple[np.ndarray, float]:
    """Inverse of :func:`correction_msg`: (root correction (3,) [m], scale); InputValueError
    for a non-finite correction, one longer than :data:`MAX_ROOT_CORRECTION_M`, or a scale
    that is not a finite number > 0."""
    idx = {n: i for i, n in enumerate(msg.name)}
    missing = [n for n in CORRECTION_NAMES if n not in idx]
    if missing or len(msg.position) != len(msg.name):
        raise InputShapeError(f"scene_correction: expected names {list(CORRECTION_NAMES)} with positions, "
                              f"got {list(msg.name)} / {len(msg.position)} positions")
    v = [float(msg.position[idx[n]]) for n in CORRECTION_NAMES]
    corr, scale = np.array(v[:3]), v[3]
    if not (np.all(np.isfinite(corr)) and float(np.linalg.norm(corr)) <= MAX_ROOT_CORRECTION_M):
        raise InputValueError(f"scene_correction: expected a finite root correction of at most "
                              f"{MAX_ROOT_CORRECTION_M:g} m, got {corr.tolist()}")
    if not (math.isfinite(scale) and scale > 0):
        raise InputValueError(f"scene_correction: expected a finite scale > 0, got {scale!r}")
    return corr, scale


#: scene cloud coordinates beyond this [m] (in the cloud's frame) are no reading
MAX_CLOUD_COORD_M = 1.0e4


def scene_points_from_cloud(msg: PointCloud2) -> tuple[np.ndarray, int]:
    """x, y, z of any PointCloud2 (depth camera, map) as (N, 3) float [m] with the non-finite
    points dropped (a depth camera's no-return pixels) and the number of finite points dropped
    as implausible (beyond :data:`MAX_CLOUD_COORD_M`: a driver glitch, not the room)."""
    a = pointcloud2_to_array(msg, required=("x", "y", "z"))
    P = np.c_[np.ravel(a["x"]), np.ravel(a["y"]), np.ravel(a["z"])].astype(float)
    finite = np.all(np.isfinite(P), axis=1)
    sane = finite & (np.abs(np.where(finite[:, None], P, 0.0)).max(axis=1, initial=0.0) <= MAX_CLOUD_COORD_M)
    return P[sane], int(np.count_nonzero(finite & ~sane))



def scene_markers_msg(stamp_ns: int, frame_id: str, person_id: str, c: DenseContacts,
                      scene_points_world: np.ndarray):
    """Display markers of one person (namespace ``mocap_scene/<id>``): body contact points
    (red spheres) and the person's scene contact-map points (yellow points); they expire
    after :data:`~mocap_nodes.ros_io.physics.MARKER_LIFETIME_S`. Display only."""
    from geometry_msgs.msg import Point, Vector3
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker, MarkerArray
    h = stamped_header(stamp_ns, frame_id)
    ns = f"mocap_scene/{person_id}"
    body = Marker(header=h, ns=ns, id=0, type=Marker.SPHERE_LIST, action=Marker.ADD)
    body.scale = Vector3(x=0.02, y=0.02, z=0.02)
    body.color = ColorRGBA(r=1.0, g=0.1, b=0.1, a=1.0)
    body.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in c.points.points_world_m[c.contact]]
    sc = Marker(header=h, ns=ns, id=1, type=Marker.POINTS, action=Marker.ADD)
    sc.scale = Vector3(x=0.015, y=0.015, z=0.015)
    sc.color = ColorRGBA(r=1.0, g=0.9, b=0.1, a=1.0)
    sc.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in np.asarray(scene_points_world)]
    return with_lifetime(MarkerArray(markers=[body, sc]))
