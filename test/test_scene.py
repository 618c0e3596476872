"""Unit tests of the HULC scene core (mocap_nodes.core.scene / scene_fit)."""
from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from mocap_nodes.core.body_model import build_body
from mocap_nodes.core.camera import invert_transform, look_at, project_points
from mocap_nodes.core.errors import InputShapeError, InputValueError, ParameterError
from mocap_nodes.core.scene import (BodySurface, ContactParams, DenseContactEstimator, SceneGeometry,
                                    ScenePrimitive, TriangleMesh, box_signed_distance,
                                    extra_contact_points, parse_scene, voxel_downsample)
from mocap_nodes.core.scene_fit import (BatchedKinematics, CollisionResolver, ContactLocalizer,
                                        LocalizationFrame, ResolveParams, SceneContactTracker,
                                        TrackerParams, _Attached)

FLOOR = ScenePrimitive("floor", "plane", (0.0, 0.0, 0.0))
K = np.array([[554.0, 0.0, 320.0], [0.0, 554.0, 240.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def body():
    return build_body(1.70, 70.0, "scene")


@pytest.fixture(scope="module")
def surface(body):
    return BodySurface(body)


@pytest.fixture(scope="module")
def floor_scene():
    return SceneGeometry.from_primitives([FLOOR])


def _random_q(model, rng, spread=1.0):
    q = np.r_[rng.uniform(-spread, spread, 3), rng.normal(size=4), rng.uniform(-spread, spread, model.nq - 7)]
    q[3:7] /= np.linalg.norm(q[3:7])
    return q


def _set(body, q, hinge, value):
    model, _ = body.pinocchio
    q[model.idx_qs[model.getJointId(body.name(hinge))]] = value


def _sitting(body, surface):
    """A seated configuration (thighs horizontal, shanks vertical, feet on the floor) and a
    box whose top touches the underside of the thighs."""
    q = body.neutral_q()
    for side in "lr":
        _set(body, q, f"{side}_hip_flexion", 1.5)
        _set(body, q, f"{side}_knee_flexion", 1.5)
    X = surface.pose(q).points_world_m
    q[2] -= X[:, 2].min()
    X = surface.pose(q).points_world_m
    thigh = surface.link_mask(["l_thigh", "r_thigh"])
    top = X[thigh, 2].min()
    box = ScenePrimitive("seat", "box", (q[0] + 0.05, 0.0, top / 2), (0.18, 0.25, top / 2))
    return q, box


# ----------------------------------------------------------------------------- primitives
def test_box_signed_distance_inside_outside_and_normals():
    half = np.array([1.0, 2.0, 3.0])
    P = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, -2.5, 0.0], [2.0, 3.0, 0.0], [0.9, 0.0, 0.0]])
    d, n = box_signed_distance(P, half)
    np.testing.assert_allclose(d, [-1.0, 1.0, 0.5, np.sqrt(2.0), -0.1], atol=1e-12)
    np.testing.assert_allclose(n[1], [1, 0, 0])
    np.testing.assert_allclose(n[2], [0, -1, 0])
    np.testing.assert_allclose(n[3], np.array([1, 1, 0]) / np.sqrt(2))
    np.testing.assert_allclose(n[4], [1, 0, 0])


def test_primitive_geometry_is_computed_once_and_read_only():
    box = ScenePrimitive("b", "box", (1.0, 2.0, 0.5), (0.2, 0.3, 0.5), (0.0, 0.0, 0.0, 2.0))
    assert box.R_world_local is box.R_world_local  # not recomputed per query
    np.testing.assert_allclose(box.R_world_local, np.diag([-1.0, -1.0, 1.0]), atol=1e-12)
    with pytest.raises(ValueError):
        box.R_world_local[0, 0] = 5.0
    assert box == ScenePrimitive("b", "box", (1.0, 2.0, 0.5), (0.2, 0.3, 0.5), (0.0, 0.0, 0.0, 2.0))


def test_rotated_box_primitive_and_plane():
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    # long axis (local x, half 1.0) turned 90 deg about z: along world y
    box = ScenePrimitive("b", "box", (1.0, 0.0, 0.5), (1.0, 0.2, 0.5), (c, 0.0, 0.0, s))
    P = np.array([[1.0, 1.5, 0.5], [1.5, 0.0, 0.5], [1.0, 0.0, 0.4]])
    d, n = box.signed_distance(P)
    np.testing.assert_allclose(d, [0.5, 0.3, -0.2], atol=1e-9)
    np.testing.assert_allclose(n[0], [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(n[1], [1, 0, 0], atol=1e-9)
    np.testing.assert_allclose(box.distance(P), d, atol=1e-12)
    dp, npl = FLOOR.signed_distance(np.array([[3.0, 2.0, -0.2]]))
    assert dp[0] == pytest.approx(-0.2) and np.allclose(npl[0], [0, 0, 1])


def test_parse_scene_json_and_bad_inputs():
    prims = parse_scene(json.dumps([{"name": "floor", "type": "plane", "pos": [0, 0, 0]},
                                    {"name": "box", "type": "box", "pos": [1, 0, 0.2], "size": [0.2, 0.2, 0.2]}]))
    assert [p.type for p in prims] == ["plane", "box"]
    with pytest.raises(ParameterError, match="JSON"):
        parse_scene("[{not json")
    with pytest.raises(ParameterError, match="expected type"):
        parse_scene([{"type": "sphere", "pos": [0, 0, 0]}])
    with pytest.raises(ParameterError, match="half extents"):
        ScenePrimitive("b", "box", (0, 0, 0), (0.1, -0.1, 0.1))
    with pytest.raises(ParameterError):
        parse_scene({"type": "box"})
    for bad in ({"pos": "abc"}, {"pos": 5}, {"pos": [0, 0, 0], "size": None}, {"pos": [0, 0, "x"]}):
        with pytest.raises(ParameterError, match="expected 3 finite numbers"):
            parse_scene([{"name": "b", "type": "box", "size": [0.1, 0.1, 0.1], **bad}])
    with pytest.raises(ParameterError, match="sample_spacing_m"):
        SceneGeometry.from_primitives(prims, sample_spacing_m=-1.0)
    # a huge box is sampled more coarsely (bounded memory and time), not refused
    big = SceneGeometry.from_primitives([ScenePrimitive("hall", "box", (0, 0, 0), (50.0, 50.0, 50.0))])
    assert len(big.points_world_m) <= 6 * 500_000


def test_bad_mesh_specs_raise_parameter_error(tmp_path):
    good = write_mesh(tmp_path / "cube.obj", CUBE_V, CUBE_F)
    (tmp_path / "garbage.obj").write_text("this is not a mesh\n")
    (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    cases = [({"file": str(tmp_path / "missing.obj")}, "not found"),
             ({"file": str(tmp_path / "garbage.obj")}, "cannot read"),
             ({"file": str(tmp_path / "points.obj")}, "cannot read"),
             ({"file": str(tmp_path / "flat.obj")}, "empty mesh"),
             ({}, "needs 'file'"), ({"file": 3}, "needs 'file'"), ({"file": ""}, "file path"),
             ({"file": good, "scale": 0.0}, "scale"), ({"file": good, "scale": [1.0, -1.0, 1.0]}, "scale"),
             ({"file": good, "scale": [1.0, 2.0]}, "scale"), ({"file": good, "scale": "big"}, "scale"),
             ({"file": good, "scale": [1.0, float("nan"), 1.0]}, "scale")]
    for extra, match in cases:
        with pytest.raises(ParameterError, match=match):
            parse_scene([{"name": "m", "type": "mesh", "pos": [0, 0, 0], **extra}])
    prims = parse_scene(json.dumps([{"name": "m", "type": "mesh", "pos": [0, 0, 0.5], "file": good, "scale": 0.5}]))
    assert prims[0].scale == (0.5, 0.5, 0.5) and prims[0].as_dict()["file"] == good
    assert prims[0].distance(np.array([[0.0, 0.0, 1.5]]))[0] == pytest.approx(0.5)


# ----------------------------------------------------------------------------- meshes
#: the unit cube [-1, 1]^3 as 8 vertices and 12 triangles, counter-clockwise seen from outside
CUBE_V = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                   [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
CUBE_F = np.array([[0, 3, 2], [0, 2, 1], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                   [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]])


def write_mesh(path, V, F, fmt="obj"):
    """An ASCII OBJ / STL / PLY file of a triangle mesh (test asset, written to tmp_path)."""
    with open(path, "w") as f:
        if fmt == "obj":
            f.writelines([f"v {a} {b} {c}\n" for a, b, c in V] + [f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F])
        elif fmt == "stl":
            f.write("solid m\n")
            for t in F:
                a, b, c = V[t]
                n = np.cross(b - a, c - a)
                n /= np.linalg.norm(n)
                f.write(f"facet normal {n[0]} {n[1]} {n[2]}\n outer loop\n"
                        + "".join(f"  vertex {x} {y} {z}\n" for x, y, z in (a, b, c)) + " endloop\nendfacet\n")
            f.write("endsolid m\n")
        else:
            f.write(f"ply\nformat ascii 1.0\nelement vertex {len(V)}\nproperty float x\nproperty float y\n"
                    f"property float z\nelement face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n")
            f.writelines([f"{a} {b} {c}\n" for a, b, c in V] + [f"3 {a} {b} {c}\n" for a, b, c in F])
    return str(path)


def _box_and_mesh(tmp_path, fmt="obj"):
    half = (0.3, 0.2, 0.25)
    q = np.array([np.cos(0.3), 0.0, 0.2 * np.sin(0.3), np.sin(0.3)])
    q = tuple(q / np.linalg.norm(q))
    box = ScenePrimitive("b", "box", (1.0, 0.2, 0.25), half, q)
    mesh = ScenePrimitive("m", "mesh", (1.0, 0.2, 0.25), quat_wxyz=q,
                          file=write_mesh(tmp_path / f"cube.{fmt}", CUBE_V, CUBE_F, fmt), scale=half)
    return box, mesh


@pytest.mark.parametrize("fmt", ["obj", "stl", "ply"])
def test_mesh_box_signed_distance_equals_box_primitive(tmp_path, fmt):
    """A box written as a 12-triangle mesh (scaled, rotated) gives the box primitive's signed
    distances and outward normals: random points around it and points near its edges and
    corners (where the pseudo-normals decide inside / outside)."""
    box, mesh = _box_and_mesh(tmp_path, fmt)
    assert mesh.mesh.closed and mesh.mesh.triangles.shape == (12, 3)
    rng = np.random.default_rng(0)
    X_local = np.r_[rng.uniform(-0.6, 0.6, (4000, 3)),
                    np.array(box.size) * np.sign(rng.uniform(-1, 1, (4000, 3))) + rng.normal(0, 0.01, (4000, 3))]
    X = X_local @ box.R_world_local.T + np.asarray(box.pos_world_m)
    d_box, n_box = box.signed_distance(X)
    d_mesh, n_mesh = mesh.signed_distance(X)
    assert np.count_nonzero(d_box < 0) > 500 and np.count_nonzero(np.abs(d_box) < 0.01) > 1000
    np.testing.assert_allclose(d_mesh, d_box, atol=1e-9)
    np.testing.assert_allclose(n_mesh, n_box, atol=1e-6)
    np.testing.assert_allclose(mesh.distance(X), d_box, atol=1e-9)
    # the contact-map samples lie on the surface with the box's outward normals
    g = SceneGeometry.from_primitives([mesh], sample_spacing_m=0.05)
    P, N = g.points_world_m, g.normals_world
    d, n = box.signed_distance(P)
    assert P.shape[0] > 50 and np.abs(d).max() < 1e-9 and np.allclose(N, n, atol=1e-9)


def test_mesh_scene_contacts_and_resolution_equal_box(tmp_path, body, surface):
    """Through the API the tracker uses (SceneGeometry signed distances, dense contacts, the
    collision resolver) a mesh seat gives the box seat's contacts and penetration results."""
    q, seat = _sitting(body, surface)
    path = write_mesh(tmp_path / "seat.obj", CUBE_V * np.asarray(seat.size), CUBE_F)
    mesh = ScenePrimitive("seat", "mesh", seat.pos_world_m, file=path)
    scenes = [SceneGeometry.from_primitives([FLOOR, p]) for p in (seat, mesh)]
    q_low = q.copy()
    q_low[2] -= 0.03   # 3 cm into the seat and the floor
    out = []
    for scene in scenes:
        c = DenseContactEstimator(surface).update(surface.pose(q_low), scene, 0.0)
        T_cw = look_at([3.5, 0.0, 1.3], [0.0, 0.0, 0.6])
        uv = project_points(_Attached(surface).pose(q[None])[0][0], K, T_cw)
        r = CollisionResolver(surface, ResolveParams(n_samples=60)).resolve(
            q_low, 1.0, scene, uv, np.full(33, 0.9), K, invert_transform(T_cw), (640, 480))
        out.append((c, r))
    (cb, rb), (cm, rm) = out
    assert cb.penetration_ratio > 0 and cb.link_contact["l_thigh"]
    # assimp reads vertices in single precision: ~1e-8 m here
    np.testing.assert_allclose(cm.signed_distance_m, cb.signed_distance_m, atol=1e-6)
    np.testing.assert_allclose(cm.probability, cb.probability, atol=1e-5)
    assert np.array_equal(cm.contact, cb.contact) and cm.link_contact == cb.link_contact
    assert cm.penetration_ratio == cb.penetration_ratio
    assert cm.max_penetration_m == pytest.approx(cb.max_penetration_m, abs=1e-6)
    assert rb.inside_before > 0 and (rm.inside_before, rm.inside_after) == (rb.inside_before, rb.inside_after)
    np.testing.assert_allclose(rm.q, rb.q, atol=1e-4)


def test_concave_closed_mesh_inside_outside(tmp_path):
    """An L-shaped prism (concave edges): the sign of the mesh distance is the exact
    inside / outside of the solid (point-in-polygon of the L times the height)."""
    L = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)  # counter-clockwise
    n = len(L)
    V = np.r_[np.c_[L, np.zeros(n)], np.c_[L, np.ones(n)]]
    fan = [(3, k, k + 1) for k in (4, 0, 1)] + [(3, 5, 0)]  # from the reflex vertex 3
    F = [(a, c, b) for a, b, c in fan] + [(a + n, b + n, c + n) for a, b, c in fan]
    for k in range(n):
        j = (k + 1) % n
        F += [(k, j, j + n), (k, j + n, k + n)]
    mesh = TriangleMesh.load(write_mesh(tmp_path / "l.obj", V, np.array(F)), name="L")
    assert mesh.closed
    X = np.random.default_rng(1).uniform(-0.5, 2.5, (20000, 3))
    X[:, 2] = np.random.default_rng(2).uniform(-0.5, 1.5, 20000)
    x, y, z = X.T
    inside = (0 < z) & (z < 1) & (((0 < x) & (x < 2) & (0 < y) & (y < 1)) | ((0 < x) & (x < 1) & (0 < y) & (y < 2)))
    d, nrm = mesh.signed_distance(X)
    clear = np.abs(d) > 1e-6
    assert np.array_equal((d < 0)[clear], inside[clear]) and clear.mean() > 0.99
    # next to the reflex edge (x = y = 1): in the notch outside, across the edge inside
    d, nrm = mesh.signed_distance(np.array([[1.01, 1.01, 0.5], [0.99, 0.99, 0.5]]))
    assert d[0] == pytest.approx(0.01) and d[1] < 0
    # equidistant from the notch faces x = 1 and y = 1: either outward normal
    assert min(np.abs(nrm[0] - [1, 0, 0]).max(), np.abs(nrm[0] - [0, 1, 0]).max()) < 1e-9


# ----------------------------------------------------------------------------- clouds
def test_voxel_downsample_centroids():
    X = np.array([[0.01, 0.01, 0.01], [0.03, 0.01, 0.01], [0.51, 0.0, 0.0], [np.nan, 0, 0]])
    V = voxel_downsample(X, 0.1)
    np.testing.assert_allclose(V, [[0.02, 0.01, 0.01], [0.51, 0.0, 0.0]])
    with pytest.raises(ParameterError):
        voxel_downsample(X, 0.0)
    with pytest.raises(InputShapeError):
        voxel_downsample(np.zeros((4, 2)), 0.1)


def test_cloud_scene_normals_and_signed_distance():
    rng = np.random.default_rng(0)
    # a tilted-camera view of the floor: points in a sensor frame 2 m above, looking down
    P_world = np.c_[rng.uniform(-1, 1, (5000, 2)), np.zeros(5000)]
    T_world_sensor = np.eye(4)
    T_world_sensor[:3, 3] = [0.0, 0.0, 2.0]
    P_sensor = P_world - [0.0, 0.0, 2.0]
    scene = SceneGeometry.from_cloud(P_sensor, T_world_sensor, voxel_m=0.02, viewpoint_frame=(0, 0, 0))
    assert scene.num_points < 5000
    assert np.all(scene.normals_world[:, 2] > 0.99)  # oriented towards the sensor (up)
    d, n = scene.signed_distance(np.array([[0.1, 0.2, 0.3], [0.0, 0.0, -0.05]]))
    np.testing.assert_allclose(d, [0.3, -0.05], atol=0.005)
    assert np.allclose(scene.distance(np.array([[0.1, 0.2, 0.3]])), d[:1])
    with pytest.raises(InputValueError):
        SceneGeometry.from_cloud(np.full((10, 3), np.nan))


# ----------------------------------------------------------------------------- body surface
def test_body_surface_sampling(body, surface):
    assert surface.num_points == 600
    assert set(surface.link_names) == {"body", "abdomen", "torso", "head", "l_upper_arm", "l_forearm", "l_hand",
                                       "l_thigh", "l_shank", "l_foot", "r_upper_arm", "r_forearm", "r_hand",
                                       "r_thigh", "r_shank", "r_foot"}
    assert len(np.unique(surface.point_link)) == 16
    bp = surface.pose(body.neutral_q())
    np.testing.assert_allclose(np.linalg.norm(bp.normals_world, axis=1), 1.0, atol=1e-9)
    assert bp.points_world_m[:, 2].min() == pytest.approx(0.0, abs=1e-6)  # sole frames included
    # no sampled point lies inside another proxy (interior points dropped)
    assert surface.inside_depth(bp.points_world_m, body.neutral_q()).max() < 2e-3
    with pytest.raises(ParameterError):
        BodySurface(body, n_points=10)


def test_body_surface_pose_matches_pinocchio_and_scale(body, surface):
    model, _ = body.pinocchio
    data = model.createData()
    q = _random_q(model, np.random.default_rng(1))
    pin.forwardKinematics(model, data, q)
    bp = surface.pose(q)
    k = 123
    M = data.oMi[int(surface.joint_id[k])]
    np.testing.assert_allclose(bp.points_world_m[k], M.rotation @ surface.p_joint[k] + M.translation, atol=1e-12)
    bs = surface.pose(q, scale=0.9)
    np.testing.assert_allclose(bs.points_world_m - q[:3], 0.9 * (bp.points_world_m - q[:3]), atol=1e-12)
    inside = surface.inside_depth(np.array([q[:3], q[:3] + [5.0, 0, 0]]), q)
    assert inside[0] > 0.02 and inside[1] == 0.0


# ----------------------------------------------------------------------------- dense contacts
def test_dense_contacts_standing_feet_only(body, surface, floor_scene):
    est = DenseContactEstimator(surface)
    q = body.neutral_q()
    c = est.update(surface.pose(q), floor_scene, 0.0)
    assert c.region_contact["feet"] and not c.region_contact["hands"] and not c.region_contact["pelvis"]
    assert c.link_contact["l_foot"] and c.link_contact["r_foot"]
    assert c.scene_probability.size > 0 and np.all(c.scene_probability > 0)
    near = c.scene_points_world_m
    assert near.shape == (c.scene_probability.size, 3) and np.all(np.abs(near[:, 2]) < 1e-12)
    assert c.penetration_ratio == 0.0
    # lowered 3 cm: the feet penetrate
    q2 = q.copy()
    q2[2] -= 0.03
    c2 = DenseContactEstimator(surface).update(surface.pose(q2), floor_scene, 0.0)
    assert c2.penetration_ratio > 0.0 and c2.max_penetration_m == pytest.approx(0.03, abs=1e-6)


def test_dense_contacts_sliding_and_hysteresis(body, surface, floor_scene):
    est = DenseContactEstimator(surface, ContactParams(speed_sigma_mps=0.1))
    q = body.neutral_q()
    assert est.update(surface.pose(q), floor_scene, 0.0).link_contact["l_foot"]
    q2 = q.copy()
    q2[0] += 0.05  # 1.5 m/s at 30 Hz: sliding, not a static contact
    c = est.update(surface.pose(q2), floor_scene, 1.0 / 30.0)
    assert not c.link_contact["l_foot"] and np.nanmax(c.tangential_speed_mps) > 1.0
    # hysteresis: a point at probability between off and on keeps its state
    est2 = DenseContactEstimator(surface, ContactParams(on_threshold=0.9, off_threshold=0.2))
    q3 = q.copy()
    q3[2] += 0.03  # p_dist = exp(-0.5 (0.03 / 0.02)^2) ~ 0.32 for the sole points
    assert not est2.update(surface.pose(q3), floor_scene, 0.0).link_contact["l_foot"]
    est2.update(surface.pose(q), floor_scene, 0.1)
    assert est2.update(surface.pose(q3), floor_scene, 0.2).link_contact["l_foot"]
    with pytest.raises(ParameterError):
        ContactParams(on_threshold=0.3, off_threshold=0.5).validated()


def test_extra_contact_points_on_seat(body, surface):
    q, box = _sitting(body, surface)
    scene = SceneGeometry.from_primitives([FLOOR, box])
    c = DenseContactEstimator(surface).update(surface.pose(q), scene, 0.0)
    assert c.link_contact["l_thigh"] and c.link_contact["r_thigh"] and c.region_contact["feet"]
    extra = extra_contact_points(surface, c, q)
    links = {e.link_frame for e in extra}
    assert {"l_thigh_scene", "r_thigh_scene"} <= links and not any("foot" in k for k in links)
    model, _ = body.pinocchio
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    for e in extra:
        M = data.oMf[model.getFrameId(e.link_frame)]
        x = M.rotation @ np.asarray(e.p_link) + M.translation
        # on the seat surface; other points may be inside it (the hanging hands of this pose
        # reach into the box: penetration counts as contact)
        dist = box.distance(x[None])[0]
        assert (abs(dist) < 0.02) if "thigh" in e.link_frame else (dist < 0.02)
        assert np.linalg.norm(e.normal_world) == pytest.approx(1.0) and e.normal_world[2] > 0.5
    with pytest.raises(ParameterError):
        extra_contact_points(surface, c, q, max_per_link=0)


# ----------------------------------------------------------------------------- fitting
def test_batched_kinematics_matches_pinocchio(body):
    model, _ = body.pinocchio
    data = model.createData()
    fk = BatchedKinematics(model)
    rng = np.random.default_rng(2)
    Q = np.stack([_random_q(model, rng, 2.0) for _ in range(4)])
    R, t = fk.transforms(Q)
    for s in range(4):
        pin.forwardKinematics(model, data, Q[s])
        for j in range(model.njoints):
            np.testing.assert_allclose(R[s, j], data.oMi[j].rotation, atol=1e-10)
            np.testing.assert_allclose(t[s, j], data.oMi[j].translation, atol=1e-10)
    with pytest.raises(InputShapeError):
        fk.transforms(np.zeros((2, 5)))


def test_batched_kinematics_few_configurations_equal_the_batched_path(body):
    """Fewer than PINOCCHIO_MAX_S configurations go through pinocchio, more through the numpy
    loop: the same transforms, also for a root quaternion of another norm."""
    model, _ = body.pinocchio
    fk = BatchedKinematics(model)
    rng = np.random.default_rng(7)
    Q = np.stack([_random_q(model, rng, 2.0) for _ in range(fk.PINOCCHIO_MAX_S)])
    Q[:, 3:7] *= np.array([3.0, 0.2, 1.0, 7.5])[:, None]
    R_all, t_all = fk.transforms(Q)
    for S in range(1, fk.PINOCCHIO_MAX_S):
        R, t = fk.transforms(Q[:S])
        np.testing.assert_allclose(R, R_all[:S], atol=1e-12)
        np.testing.assert_allclose(t, t_all[:S], atol=1e-12)


def test_projection_jacobian_matches_finite_differences():
    from mocap_nodes.core.scene_fit import _project, _project_jacobian
    T_cw = look_at([3.5, 0.3, 1.3], [0.0, 0.0, 0.9])
    X = np.random.default_rng(3).uniform(-0.5, 0.5, (7, 3)) + [0.0, 0.0, 0.9]
    J = _project_jacobian(X, K, T_cw)
    eps = 1e-6
    for a in range(3):
        dX = np.zeros(3)
        dX[a] = eps
        fd = (_project(X + dX, K, T_cw) - _project(X - dX, K, T_cw)) / (2 * eps)
        np.testing.assert_allclose(J[:, :, a], fd, rtol=1e-6, atol=1e-4)


def test_hinge_confidence_with_precomputed_groups(surface):
    from mocap_nodes.core.scene_fit import hinge_confidence, hinge_landmarks
    conf = np.random.default_rng(4).uniform(0.0, 1.0, 33)
    groups = hinge_landmarks(surface)
    w = hinge_confidence(surface, conf)
    np.testing.assert_array_equal(hinge_confidence(surface, conf, groups), w)
    assert w.shape == (surface.model.nq - 7,)
    # a hinge carrying no landmark has weight 1; the others the mean of their landmarks
    for ks, wi in zip(groups, w):
        assert wi == (np.mean(conf[ks]) if ks.size else 1.0)
    with pytest.raises(InputShapeError):
        hinge_confidence(surface, conf[:5])


def _scale_depth_case(surface):
    """A 1.60 m person seen by a camera; the estimate is the 1.70 m model placed where it
    reprojects identically (scaled about the camera centre: the scale-depth ambiguity)."""
    true = build_body(1.60, 55.0, "scene")
    q_true = true.neutral_q()
    L_true = _Attached(BodySurface(true, n_points=100)).pose(q_true[None])[0][0]
    T_cam_world = look_at([3.5, 0.3, 1.3], [0.0, 0.0, 0.9])
    T_world_cam = invert_transform(T_cam_world)
    uv = project_points(L_true, K, T_cam_world)
    cam = T_world_cam[:3, 3]
    q_est = surface.body.neutral_q()
    q_est[:3] = cam + (1.70 / 1.60) * (q_true[:3] - cam)
    return q_true, q_est, uv, T_world_cam


def test_localizer_breaks_scale_depth_ambiguity(surface, floor_scene):
    q_true, q_est, uv, T_wc = _scale_depth_case(surface)
    assert np.linalg.norm(q_est[:3] - q_true[:3]) > 0.2
    frames = [LocalizationFrame(q_est, uv, np.full(33, 0.9))] * 5
    res = ContactLocalizer(surface).solve(frames, floor_scene, K, T_wc, (640, 480))
    assert res.success and res.cost < res.cost_initial
    assert res.scale * 1.70 == pytest.approx(1.60, abs=0.02)
    assert np.linalg.norm(res.root_world_m[0] - q_true[:3]) < 0.02
    assert np.all(res.n_body_contacts > 0)
    # fix_scale: h stays scale0, only the roots move (the tracker's per-frame solve)
    fixed = ContactLocalizer(surface).solve(frames[:1], floor_scene, K, T_wc, (640, 480), scale0=1.6 / 1.7,
                                            multistart=False, fix_scale=True)
    assert fixed.success and fixed.scale == 1.6 / 1.7
    assert np.linalg.norm(fixed.root_world_m[0] - q_true[:3]) < 0.02
    with pytest.raises(InputShapeError):
        ContactLocalizer(surface).solve([], floor_scene, K, T_wc, (640, 480))
    with pytest.raises(ParameterError):
        ContactLocalizer(surface).solve(frames, floor_scene, K, T_wc, (0, 480))
    # no usable 2D keypoint in the window: the input unchanged, not a success at a bound
    blind = ContactLocalizer(surface).solve([LocalizationFrame(q_est, uv, np.zeros(33))] * 5, floor_scene, K, T_wc,
                                            (640, 480))
    assert not blind.success and "2D" in blind.message and blind.scale == 1.0
    np.testing.assert_array_equal(blind.root_world_m, np.tile(q_est[:3], (5, 1)))
    zero_quat = q_est.copy()
    zero_quat[3:7] = 0.0
    with pytest.raises(InputValueError, match="quaternion"):
        ContactLocalizer(surface).solve([LocalizationFrame(zero_quat, uv, np.full(33, 0.9))] * 5, floor_scene, K,
                                        T_wc, (640, 480))


def test_collision_resolver_removes_penetration(body, surface, floor_scene):
    q = body.neutral_q()
    T_cw = look_at([3.5, 0.0, 1.3], [0.0, 0.0, 0.9])
    T_wc = invert_transform(T_cw)
    L = _Attached(surface).pose(q[None])[0][0]
    uv = project_points(L, K, T_cw)
    res = CollisionResolver(surface, ResolveParams(n_samples=120))
    ok = res.resolve(q, 1.0, floor_scene, uv, np.full(33, 0.9), K, T_wc, (640, 480))
    assert ok.inside_before == 0 and np.allclose(ok.q, q)  # nothing to resolve: unchanged
    q_low = q.copy()
    q_low[2] -= 0.04
    r = res.resolve(q_low, 1.0, floor_scene, uv, np.full(33, 0.9), K, T_wc, (640, 480))
    assert r.inside_before > 0 and r.inside_after == 0 and r.resolved
    assert r.max_depth_after_m < r.max_depth_before_m
    assert abs(r.q[2] - q[2]) < 0.03  # lifted back towards the floor contact
    with pytest.raises(ParameterError):
        ResolveParams(elites=500, n_samples=100).validated()


def test_tracker_streams_and_converges_scale(surface, floor_scene):
    q_true, q_est, uv, T_wc = _scale_depth_case(surface)
    tr = SceneContactTracker(surface, floor_scene, params=TrackerParams(window=3, ramp_frames=1, resolve=False))
    out = [tr.step(q_est, uv, np.full(33, 0.9), K, T_wc, (640, 480), k / 30.0) for k in range(15)]
    assert out[2].localized and out[-1].scale * 1.70 == pytest.approx(1.60, abs=0.02)
    assert np.linalg.norm(out[-1].q[:3] - q_true[:3]) < 0.03
    # static once the correction has settled (the 6-frame speed window no longer sees the jump)
    assert out[-1].contacts.region_contact["feet"] and not out[-1].contacts.region_contact["hands"]
    with pytest.raises(InputValueError):
        tr.step(np.full(42, np.nan), uv, np.full(33, 0.9), K, T_wc, (640, 480), 1.0)
    # a scaled (even huge) root quaternion is normalised, not turned into NaN contacts
    huge = q_est.copy()
    huge[3:7] *= 1e200
    r = tr.step(huge, uv, np.full(33, 0.9), K, T_wc, (640, 480), 16 / 30.0)
    assert np.all(np.isfinite(r.contacts.probability)) and np.linalg.norm(r.q[3:7]) == pytest.approx(1.0)
    with pytest.raises(ParameterError):
        TrackerParams(window=0).validated()


def test_tracker_starts_the_frame_state_afresh_after_a_gap(body, surface, floor_scene):
    """A person out of view for 1 s (over max_gap_s) comes back 0.8 m to the side: its first
    frame is not smoothed towards the root from before the gap, nor pinned to old anchors
    (before, the corrected root was pulled ~0.7 m back for two frames)."""
    T_cw = look_at([3.5, 0.0, 1.3], [0.0, 0.0, 0.9])
    T_wc = invert_transform(T_cw)
    q = body.neutral_q()
    q[2] -= surface.pose(q).points_world_m[:, 2].min()  # standing on the floor
    att = _Attached(surface)
    conf = np.full(33, 0.9)
    tr = SceneContactTracker(surface, floor_scene)
    for k in range(15):
        tr.step(q, project_points(att.pose(q[None])[0][0], K, T_cw), conf, K, T_wc, (640, 480), k / 30.0)
    moved = q.copy()
    moved[1] += 0.8
    uv = project_points(att.pose(moved[None])[0][0], K, T_cw)
    r = tr.step(moved, uv, conf, K, T_wc, (640, 480), 14 / 30.0 + 1.0)
    assert tr.gaps == 1 and abs(r.q[1] - moved[1]) < 0.05
    # the same without a gap (an id swap; the scene node calls this on the fit's jump)
    tr = SceneContactTracker(surface, floor_scene)
    for k in range(15):
        tr.step(q, project_points(att.pose(q[None])[0][0], K, T_cw), conf, K, T_wc, (640, 480), k / 30.0)
    tr.restart_frame_state()
    r = tr.step(moved, uv, conf, K, T_wc, (640, 480), 15 / 30.0)
    assert tr.gaps == 0 and abs(r.q[1] - moved[1]) < 0.05
    with pytest.raises(ParameterError):
        TrackerParams(max_gap_s=0.0).validated()


def test_tracker_spread_window_solve_gives_the_window_result_rounds_later(surface, floor_scene):
    """spread_window_solve: one correspondence round per frame; the window's result is the
    one solve() gives, taken rounds - 1 frames after the window filled."""
    q_true, q_est, uv, T_wc = _scale_depth_case(surface)
    conf = np.full(33, 0.9)
    args = (K, T_wc, (640, 480))
    tp = dict(window=3, ramp_frames=1, resolve=False, per_frame_root=False)
    plain = SceneContactTracker(surface, floor_scene, params=TrackerParams(**tp))
    spread = SceneContactTracker(surface, floor_scene, params=TrackerParams(spread_window_solve=True, **tp))
    rounds = spread.localizer.params.rounds
    out_p = [plain.step(q_est, uv, conf, *args, k / 30.0) for k in range(3)]
    out_s = [spread.step(q_est, uv, conf, *args, k / 30.0) for k in range(3 + rounds - 1)]
    assert out_p[2].localized and [r.localized for r in out_s] == [False] * (2 + rounds - 1) + [True]
    assert out_s[-1].scale == out_p[2].scale and out_s[-1].scale * 1.70 == pytest.approx(1.60, abs=0.02)
    np.testing.assert_allclose(out_s[-1].root_correction_world_m, out_p[2].root_correction_world_m, atol=1e-12)
    # solve() is the rounds run at once
    frames = [LocalizationFrame(q_est, uv, conf)] * 3
    gen = spread.localizer.solve_rounds(frames, floor_scene, *args)
    for _ in range(rounds - 1):
        assert next(gen) is None
    with pytest.raises(StopIteration) as done:
        next(gen)
    direct = spread.localizer.solve(frames, floor_scene, *args)
    assert done.value.value.scale == direct.scale
    np.testing.assert_array_equal(done.value.value.root_world_m, direct.root_world_m)


@pytest.mark.parametrize("spread", [False, True])
def test_tracker_recovers_after_a_malformed_frame_that_fills_the_window(surface, floor_scene, spread):
    """A bad K on the frame that starts a window solve is an error for that frame only: the
    next window is solved normally (no half-run solve left behind)."""
    q_true, q_est, uv, T_wc = _scale_depth_case(surface)
    conf = np.full(33, 0.9)
    tr = SceneContactTracker(surface, floor_scene, params=TrackerParams(
        window=3, ramp_frames=1, resolve=False, per_frame_root=False, spread_window_solve=spread))
    for k in range(2):
        tr.step(q_est, uv, conf, K, T_wc, (640, 480), k / 30.0)
    with pytest.raises(InputValueError):
        tr.step(q_est, uv, conf, np.full((3, 3), np.nan), T_wc, (640, 480), 2 / 30.0)
    out = [tr.step(q_est, uv, conf, K, T_wc, (640, 480), k / 30.0) for k in range(3, 12)]
    assert any(r.localized for r in out) and out[-1].scale * 1.70 == pytest.approx(1.60, abs=0.02)


def test_planes_are_infinite_in_the_contact_map(body, surface, floor_scene):
    """A person 12 m from the floor's origin gets floor map points under the feet (a patch
    sampled around the origin had left the map empty beyond its 3 m half size); the plane's
    lattice near query points lies on the plane, within the radius, spaced sample_spacing_m."""
    q = body.neutral_q()
    q[:2] = [12.0, -7.5]
    c = DenseContactEstimator(surface).update(surface.pose(q), floor_scene, 0.0)
    assert c.region_contact["feet"] and c.scene_probability.size > 0
    P = c.scene_points_world_m
    assert np.all(np.abs(P[:, 2]) < 1e-12) and np.all(np.abs(P[:, :2] - [12.0, -7.5]).max(axis=1) < 0.5)
    assert len(np.unique(np.round(P / 1e-4), axis=0)) == len(P)            # each point once
    tilted = ScenePrimitive("ramp", "plane", (1.0, 2.0, 0.3), quat_wxyz=(0.96, 0.2, -0.1, 0.0))
    scene = SceneGeometry.from_primitives([tilted], sample_spacing_m=0.02)
    n = tilted.R_world_local[:, 2]
    X = np.array([[30.0, -20.0, 0.0], [1.0, 2.0, 0.3]])
    X = X - ((X - tilted.pos_world_m) @ n)[:, None] * n + 0.03 * n        # 3 cm above the plane
    pts, owner = scene.surface_points_near(X, 0.05)
    assert set(owner.tolist()) == {0, 1}
    assert np.all(np.abs((pts - tilted.pos_world_m) @ n) < 1e-9)           # on the plane
    assert np.all(np.linalg.norm(pts - X[owner], axis=1) <= 0.05 + 1e-12)
    for k in (0, 1):  # the disc of radius 4 cm around the foot of the point, cells of 2 cm: ~12.6
        assert 8 <= np.count_nonzero(owner == k) <= 20
    far = X + 0.2 * n                                                      # 20 cm above: nothing
    assert scene.surface_points_near(far, 0.05)[1].size == 0


def _cube():
    """Unit cube centred at the origin, 12 faces wound counter-clockwise seen from outside."""
    V = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return V, F


def test_mesh_winding_inward_is_turned_outward_and_mixed_is_refused():
    V, F = _cube()
    X = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.8]])
    good = TriangleMesh(V, F)
    assert good.closed and not good.flipped
    np.testing.assert_allclose(good.signed_distance(X)[0], [-0.5, 0.3], atol=1e-9)
    inward = TriangleMesh(V, F[:, [0, 2, 1]])           # an exporter's flipped normals
    assert inward.flipped
    np.testing.assert_allclose(inward.signed_distance(X)[0], [-0.5, 0.3], atol=1e-9)
    # nearest an edge or a vertex (their pseudo-normals): the same as the mesh wound outward
    Y = np.array([[0.7, 0.7, 0.0], [0.45, 0.45, 0.1], [0.8, 0.8, 0.8], [0.45, 0.45, 0.45]])
    for a, b in zip(inward.signed_distance(Y), good.signed_distance(Y)):
        np.testing.assert_allclose(a, b, atol=1e-9)
    np.testing.assert_allclose(good.signed_distance(Y)[0][[0, 2]], [np.hypot(0.2, 0.2), np.sqrt(3 * 0.09)],
                               atol=1e-9)
    assert np.all(good.signed_distance(Y)[0][[1, 3]] < 0)
    for m in (good, inward):   # each face's edge k = (v_k, v_k+1) has its own two faces' normal
        for f, tri in enumerate(m.triangles):
            for k in range(3):
                e = {tri[k], tri[(k + 1) % 3]}
                adj = [g for g, t in enumerate(m.triangles) if e <= set(t)]
                want = m.face_normals[adj].sum(axis=0)
                np.testing.assert_allclose(m.edge_normals[m._edge_id[f, k]], want / np.linalg.norm(want), atol=1e-12)
    mixed = F.copy()
    mixed[:4] = mixed[:4, [0, 2, 1]]                     # 4 of 12 faces reversed
    with pytest.raises(ParameterError, match="not consistently wound"):
        TriangleMesh(V, mixed)
    opened = TriangleMesh(V, F[:-1])                     # one face missing: open, taken as it is
    assert not opened.closed and not opened.flipped
    # two shells: a 2 m cube outward around a 0.5 m one wound inward (a hollow object's inner
    # wall, or one flipped part): left as it is, counted
    two = TriangleMesh(np.r_[2 * V, 0.5 * V], np.r_[F, len(V) + F[:, [0, 2, 1]]])
    assert two.closed and not two.flipped and two.inward_shells == 1
    both_in = TriangleMesh(np.r_[2 * V, 0.5 * V + 3.0], np.r_[F, len(V) + F][:, [0, 2, 1]])
    assert both_in.flipped and both_in.inward_shells == 0


@pytest.mark.parametrize("extra, match", [
    ({"quat_xyzw": [0, 0, 0, 1]}, "unknown key 'quat_xyzw' \\(did you mean 'quat_wxyz'\\?\\)"),
    ({"half_extents": [0.2, 0.2, 0.2]}, "unknown key 'half_extents'"),
    ({"position": [1, 0, 0]}, "unknown key 'position'"),
    ({"scale": 0.01}, "unknown key 'scale'; a box takes"),          # a mesh's key on a box
    ({"size": ["0.2", 0.2, 0.2]}, "size expected 3 finite numbers"),
    ({"pos": [0, 0, True]}, "pos expected 3 finite numbers"),
])
def test_misspelt_or_foreign_primitive_keys_are_refused(extra, match):
    box = {"name": "seat", "type": "box", "pos": [0.5, 0.0, 0.2], "size": [0.2, 0.2, 0.2]}
    with pytest.raises(ParameterError, match=match):
        parse_scene([{**box, **extra}])
    plane = {"name": "floor", "type": "plane", "pos": [0, 0, 0], "size": [0, 0, 0.05]}   # as the records write it
    assert parse_scene([plane, box])[1].size == (0.2, 0.2, 0.2)
