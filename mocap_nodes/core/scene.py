"""HULC scene contacts (dissertation ch. 5): scene geometry, body surface, dense contacts.

Frames: ``world`` = ground-aligned, z up, floor z = 0 [m] (DESIGN.md); every array named
``*_world`` is in it. Scene clouds in another frame are mapped with ``T_world_frame``.

* :class:`ScenePrimitive` - a static plane or box (half extents) with an analytic signed
  distance, or a triangle mesh file (:class:`TriangleMesh`, read by coal's assimp loader,
  exact signed distance with pseudo-normals); :func:`parse_scene` reads the benchmark's JSON
  scene / config lists.
* :class:`SceneGeometry` - the scene of one update: primitives and/or a point cloud.
  Clouds are voxel down-sampled, indexed in a ``scipy.spatial.cKDTree`` and given PCA
  normals ONCE per scene update (:meth:`SceneGeometry.from_cloud`), never per frame. Signed
  distance (inside = negative): analytic for planes / boxes, exact point-triangle distance
  for meshes; for clouds the point-to-plane distance to the nearest scene point along its
  normal.
* :class:`BodySurface` - about 600 points with outward normals sampled on the collision
  proxies (boxes / cylinders / spheres) of ``body.pinocchio``'s GeometryModel (HULC down-samples
  SMPL-X to N = 655 vertices, Sec. 5.3.1), interior points (inside another proxy) dropped, even
  coverage by farthest-point sampling, plus the 4 sole contact frames; posed by pinocchio forward kinematics (per-joint rigid
  transforms applied to point blocks, vectorised), optionally scaled by h about the root.
* :class:`DenseContactEstimator` - per body point a contact probability from the signed
  distance, the tangential speed relative to the (static) scene and the normal agreement, with
  hysteresis; per-link and per-region flags; the scene contact map (probability per scene
  point near body contacts). HULC predicts these labels with image networks (5.3.3) trained
  on data we do not have; this is a geometric estimator on the current pose estimate instead
  (documented substitution, docs/scene.md).
* :func:`extra_contact_points` - scene contacts other than the floor as point contacts
  (link frame, point in the link frame, world normal) for the physics stage.

No ROS import (core module).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Iterable, Optional, Sequence

import numpy as np
import pinocchio as pin
from scipy.spatial import cKDTree
from transforms3d.quaternions import quat2mat

from .body_model import BodyModel
from .errors import (InputShapeError, InputValueError, ParameterError, check_finite_positive, check_int,
                     check_number, check_shape)

__all__ = ["ScenePrimitive", "PRIMITIVE_TYPES", "TriangleMesh", "parse_scene", "SceneGeometry", "voxel_downsample",
           "estimate_normals",
           "sample_primitive_surface", "BodySurface", "BodyPoints", "ContactParams", "DenseContacts",
           "DenseContactEstimator", "ExtraContact", "extra_contact_points", "REGIONS",
           "box_signed_distance"]

_EPS = 1e-12

#: body regions (per-link groups) of the contact summary; link base names of build_body
REGIONS = {
    "feet": ("l_foot", "r_foot"),
    "pelvis": ("body",),
    "back": ("abdomen", "torso"),
    "thighs": ("l_thigh", "r_thigh"),
    "shanks": ("l_shank", "r_shank"),
    "hands": ("l_hand", "r_hand"),
    "arms": ("l_upper_arm", "l_forearm", "r_upper_arm", "r_forearm"),
    "head": ("head",),
}


def _points(name: str, X) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputShapeError(f"{name}: expected shape (N, 3), got {X.shape}")
    return X


# ----------------------------------------------------------------------------- primitives
def box_signed_distance(p_local: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed distance [m] (inside < 0) and outward unit normal (local axes) of points
    ``p_local`` (..., 3) to an axis-aligned box of half extents ``half`` (3,) or (..., 3)."""
    a = np.abs(p_local)
    qd = a - half
    outside = np.maximum(qd, 0.0)
    out_norm = np.linalg.norm(outside, axis=-1)
    inside = np.minimum(qd.max(axis=-1), 0.0)
    d = out_norm + inside
    sgn = np.where(p_local < 0.0, -1.0, 1.0)
    n_out = outside * sgn / np.maximum(out_norm, _EPS)[..., None]
    k = np.argmax(qd, axis=-1)
    n_in = np.zeros_like(p_local)
    np.put_along_axis(n_in, k[..., None], np.take_along_axis(sgn, k[..., None], axis=-1), axis=-1)
    n = np.where((out_norm > _EPS)[..., None], n_out, n_in)  # on the surface: the face normal
    return d, n


def _closest_on_triangles(P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray):
    """Closest points (..., 3) on triangles ABC to points P (all (..., 3)) and the feature
    they lie on (..., int): 0 = face interior, 1/2/3 = vertex A/B/C, 4/5/6 = edge AB/BC/CA
    (the region tests of Ericson, Real-Time Collision Detection, 5.1.5)."""
    ab, ac, ap, bp, cp = B - A, C - A, P - A, P - B, P - C
    dot = lambda u, v: np.einsum("...i,...i->...", u, v)  # noqa: E731
    d1, d2, d3, d4, d5, d6 = dot(ab, ap), dot(ac, ap), dot(ab, bp), dot(ac, bp), dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = np.nan_to_num(d1 / (d1 - d3))
        t_ca = np.nan_to_num(d2 / (d2 - d6))
        t_bc = np.nan_to_num((d4 - d3) / ((d4 - d3) + (d5 - d6)))
        den = va + vb + vc
        v, w = np.nan_to_num(vb / den), np.nan_to_num(vc / den)
    conds = [(d1 <= 0) & (d2 <= 0), (d3 >= 0) & (d4 <= d3), (vc <= 0) & (d1 >= 0) & (d3 <= 0),
             (d6 >= 0) & (d5 <= d6), (vb <= 0) & (d2 >= 0) & (d6 <= 0),
             (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)]
    feature = np.select(conds, [1, 2, 4, 3, 6, 5], 0)
    closest = np.select([c[..., None] for c in conds],
                        [A, B, A + t_ab[..., None] * ab, C, A + t_ca[..., None] * ac,
                         B + t_bc[..., None] * (C - B)], A + v[..., None] * ab + w[..., None] * ac)
    return closest, feature


def _sample_triangles(V: np.ndarray, F: np.ndarray, spacing_m: float, max_samples: int = 2_000_000):
    """Regular samples of triangles: each triangle split into n^2 similar sub-triangles
    (n = ceil(longest edge / spacing)), one sample at each centroid; returns points (M, 3),
    triangle index (M,). The spacing grows if more than ``max_samples`` would result."""
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    edge = np.max(np.stack([np.linalg.norm(B - A, axis=1), np.linalg.norm(C - B, axis=1),
                            np.linalg.norm(A - C, axis=1)]), axis=0)
    n = np.maximum(1, np.ceil(edge / spacing_m)).astype(int)
    total = int(np.sum(n * n))
    if total > max_samples:
        n = np.maximum(1, np.ceil(n * math.sqrt(max_samples / total))).astype(int)
    pts, tri = [], []
    for k in np.unique(n):
        i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        up = (i + j) < k            # upright sub-triangles: k (k + 1) / 2
        dn = (i + j) < k - 1        # inverted ones: k (k - 1) / 2
        u = np.r_[(i[up] + 1 / 3) / k, (i[dn] + 2 / 3) / k]
        w = np.r_[(j[up] + 1 / 3) / k, (j[dn] + 2 / 3) / k]
        t = np.flatnonzero(n == k)
        P = (A[t, None] + u[None, :, None] * (B - A)[t, None] + w[None, :, None] * (C - A)[t, None])
        pts.append(P.reshape(-1, 3))
        tri.append(np.repeat(t, u.size))
    return np.concatenate(pts), np.concatenate(tri)


class TriangleMesh:
    """A triangle mesh in its local frame [m] with an exact signed distance (inside < 0).

    ``vertices`` (V, 3), ``triangles`` (F, 3) (counter-clockwise seen from outside: the
    outward normal follows the winding). Load with :meth:`load` (coal's assimp MeshLoader:
    OBJ, STL, PLY, DAE, ...). Built once per scene: face normals, angle-weighted vertex and
    edge pseudo-normals (Baerentzen & Aanaes 2005: the sign of ``(x - c) . n`` at the closest
    point ``c`` is exact for a closed mesh; an open mesh counts "behind the surface" as
    inside, like a plane) and a ``cKDTree`` over surface samples every ``index_spacing_m``.
    A query takes the triangles of the ``candidates`` nearest samples and the exact
    point-triangle distance to them: exact whenever the nearest triangle is among them
    (always for points near the surface, up to ties), else within the sample spacing.
    ``closed``: every edge has exactly two triangles; a closed mesh must be consistently
    wound (else ParameterError: its inside is undefined), and one wound inward throughout
    (negative signed volume) is turned outward (``flipped`` True).
    """

    def __init__(self, vertices, triangles, name: str = "mesh", index_spacing_m: float = 0.02,
                 candidates: int = 4) -> None:
        V = np.asarray(vertices, dtype=float)
        F = np.asarray(triangles)
        if V.ndim != 2 or V.shape[1] != 3 or not np.all(np.isfinite(V)):
            raise ParameterError(f"mesh {name!r}: expected finite vertices (V, 3), got shape {V.shape}")
        if F.ndim != 2 or F.shape[1] != 3 or (F.size and (F.min() < 0 or F.max() >= V.shape[0])):
            raise ParameterError(f"mesh {name!r}: expected triangles (F, 3) indexing {V.shape[0]} vertices")
        F = F.astype(np.int64)
        cr = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]) if F.size else np.zeros((0, 3))
        area2 = np.linalg.norm(cr, axis=1)
        keep = area2 > 1e-12 * max(1.0, float(np.ptp(V, axis=0).max()) ** 2) if F.size else np.zeros(0, bool)
        if not np.any(keep):
            raise ParameterError(f"mesh {name!r}: no triangles of non-zero area (empty mesh)")
        F = F[keep]
        # edges: each undirected edge of a closed mesh has exactly two faces; consistently wound,
        # they run along it in opposite directions
        D = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)
        _, eid, count = np.unique(np.sort(D, axis=1), axis=0, return_inverse=True, return_counts=True)
        self.closed = bool(np.all(count == 2))
        self.flipped = False
        self.inward_shells = 0  # closed shells wound inward beside outward ones (left as they are)
        if self.closed:
            forward = np.bincount(eid.ravel(), weights=(D[:, 0] < D[:, 1]).astype(float), minlength=count.size)
            bad = int(np.count_nonzero(forward != 1))
            if bad:
                raise ParameterError(f"mesh {name!r}: closed, but its faces are not consistently wound ({bad} of "
                                     f"{count.size} edges have both faces running the same way): inside and outside "
                                     "cannot be told apart; recompute the normals in the modelling tool (e.g. "
                                     "Blender: Mesh > Normals > Recalculate Outside)")
            # signed volume (divergence theorem) per shell (connected faces) < 0: wound inward
            # (an exporter's flipped normals); every shell inward: turned outward, else the
            # whole inside would read as outside; some inward, others not (a hollow object's
            # inner wall, or one flipped part): left, counted in ``inward_shells``
            from scipy.sparse import coo_matrix
            from scipy.sparse.csgraph import connected_components
            _, comp = connected_components(coo_matrix((np.ones(len(D)), (D[:, 0], D[:, 1])), shape=(len(V), len(V))),
                                           directed=False)
            vol = np.bincount(comp[F[:, 0]], weights=np.einsum("ij,ij->i", V[F[:, 0]],
                                                               np.cross(V[F[:, 1]], V[F[:, 2]])) / 6.0)
            shells = np.unique(comp[F[:, 0]])
            inward = int(np.count_nonzero(vol[shells] < 0.0))
            if inward == len(shells):
                F = F[:, [0, 2, 1]]
                # the flipped face's edges k = 0, 1, 2 are its old edges 2, 1, 0 (same ids)
                eid = eid.reshape(-1, 3)[:, [2, 1, 0]]
                self.flipped = True
            else:
                self.inward_shells = inward
        cr = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        area2 = np.linalg.norm(cr, axis=1)
        self.name, self.vertices, self.triangles = name, V, F
        self.face_normals = cr / area2[:, None]
        # vertex pseudo-normals: incident face normals weighted by the face's angle there
        vn = np.zeros_like(V)
        for k in range(3):
            e1 = V[F[:, (k + 1) % 3]] - V[F[:, k]]
            e2 = V[F[:, (k + 2) % 3]] - V[F[:, k]]
            cosang = np.einsum("ij,ij->i", e1, e2) / (np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1))
            np.add.at(vn, F[:, k], np.arccos(np.clip(cosang, -1.0, 1.0))[:, None] * self.face_normals)
        self.vertex_normals = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), _EPS)
        # edge pseudo-normals: sum of the adjacent face normals; edge k of a face = (v_k, v_k+1)
        self._edge_id = eid.reshape(-1, 3)
        en = np.zeros((count.size, 3))
        np.add.at(en, self._edge_id.ravel(), np.repeat(self.face_normals, 3, axis=0))
        self.edge_normals = en / np.maximum(np.linalg.norm(en, axis=1, keepdims=True), _EPS)
        if not isinstance(candidates, (int, np.integer)) or candidates < 1:
            raise ParameterError(f"mesh {name!r}: candidates expected an integer >= 1, got {candidates!r}")
        self.candidates = int(candidates)
        S, self._sample_tri = _sample_triangles(V, F, check_finite_positive("index_spacing_m", index_spacing_m))
        self._tree = cKDTree(S)

    @classmethod
    def load(cls, path: str, scale=(1.0, 1.0, 1.0), name: str = "mesh", **kw) -> "TriangleMesh":
        """Read a mesh file with coal's MeshLoader (assimp; identical vertices joined), its
        vertices scaled per axis by ``scale`` (3,) (file units -> [m]); ParameterError for a
        missing, unreadable or empty file."""
        import os
        import coal
        if not isinstance(path, str) or not path:
            raise ParameterError(f"mesh {name!r}: expected a file path, got {path!r}")
        path = os.path.expanduser(path)
        if not os.path.isfile(path):
            raise ParameterError(f"mesh {name!r}: file not found: {path}")
        try:
            bvh = coal.MeshLoader().load(path, np.asarray(scale, float))
        except (ValueError, RuntimeError) as exc:
            why = [ln for ln in str(exc).splitlines() if ln.strip() and not ln.startswith(("From", "in func", "at line",
                                                                                           "Hint"))]
            raise ParameterError(f"mesh {name!r}: cannot read {path}: {' / '.join(why) or exc}") from exc
        if bvh.num_tris == 0:
            raise ParameterError(f"mesh {name!r}: {path} has no triangles (empty mesh)")
        tri = [bvh.tri_indices(i) for i in range(bvh.num_tris)]
        F = np.array([[t[0], t[1], t[2]] for t in tri], dtype=np.int64)
        return cls(np.array(bvh.vertices(), float), F, name=name, **kw)

    def signed_distance(self, X_local) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance [m] (inside < 0) and outward unit normal (local axes) of points
        (N, 3): the direction from the closest surface point (its pseudo-normal on the surface)."""
        X = _points("X_local", X_local)
        if X.shape[0] == 0:
            return np.zeros(0), np.zeros((0, 3))
        k = min(self.candidates, self._tree.n)
        _, idx = self._tree.query(X, k=k)
        T = self._sample_tri[np.asarray(idx).reshape(X.shape[0], k)]
        F, V = self.triangles[T], self.vertices
        Xk = np.broadcast_to(X[:, None], (X.shape[0], k, 3))
        c, feat = _closest_on_triangles(Xk, V[F[..., 0]], V[F[..., 1]], V[F[..., 2]])
        dist = np.linalg.norm(Xk - c, axis=-1)
        best = np.argmin(dist, axis=1)[:, None]
        t = np.take_along_axis(T, best, 1)[:, 0]
        f = np.take_along_axis(feat, best, 1)[:, 0]
        c = np.take_along_axis(c, best[..., None], 1)[:, 0]
        dist = np.take_along_axis(dist, best, 1)[:, 0]
        pn = self.face_normals[t]
        vtx = (f >= 1) & (f <= 3)
        pn[vtx] = self.vertex_normals[self.triangles[t[vtx], f[vtx] - 1]]
        edg = f >= 4
        pn[edg] = self.edge_normals[self._edge_id[t[edg], f[edg] - 4]]
        diff = X - c
        sgn = np.where(np.einsum("ni,ni->n", diff, pn) < 0.0, -1.0, 1.0)
        n = np.where((dist > 1e-9)[:, None], sgn[:, None] * diff / np.maximum(dist, _EPS)[:, None], pn)
        n[f == 0] = self.face_normals[t[f == 0]]  # exact (and stable near the surface) in a face
        return sgn * dist, n

    def sample_surface(self, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Regular surface samples every ~``spacing_m`` [m] with their face (outward) normals
        (local frame, (M, 3) each)."""
        P, t = _sample_triangles(self.vertices, self.triangles, check_finite_positive("spacing_m", spacing_m))
        return P, self.face_normals[t]


PRIMITIVE_TYPES = ("plane", "box", "mesh")


@dataclass(frozen=True)
class ScenePrimitive:
    """A static scene primitive in the world frame.

    type ``'plane'`` (the local xy-plane, normal = local +z, infinite), ``'box'`` or
    ``'mesh'``; ``pos_world_m`` (3,) [m] centre (mesh: its local origin); ``quat_wxyz`` (4,)
    orientation; ``size`` (3,) [m]: half extents for boxes (ignored otherwise). Meshes:
    ``file`` (any format coal's assimp MeshLoader reads: OBJ, STL, PLY, DAE, ...; ``~``
    expanded, relative paths from the working directory) and ``scale`` (3,) per local axis
    (file units -> [m]; one number = uniform), loaded into ``mesh`` (:class:`TriangleMesh`)
    when the primitive is made. Same fields as the benchmark's JSON scene.
    """
    name: str
    type: str
    pos_world_m: tuple
    size: tuple = (0.0, 0.0, 0.0)
    quat_wxyz: tuple = (1.0, 0.0, 0.0, 0.0)
    file: str = ""
    scale: tuple = (1.0, 1.0, 1.0)
    mesh: Optional[TriangleMesh] = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.type not in PRIMITIVE_TYPES:
            raise ParameterError(f"scene primitive {self.name!r}: expected type 'plane', 'box' or 'mesh', "
                                 f"got {self.type!r}")
        s = self.scale
        s = [s] if isinstance(s, (int, float, np.number)) and not isinstance(s, bool) else s
        try:
            s = np.asarray(s, dtype=float).ravel()
        except (TypeError, ValueError):
            s = np.zeros(0)
        if s.size == 1:
            s = np.repeat(s, 3)
        if s.shape != (3,) or not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise ParameterError(f"scene primitive {self.name!r}: scale expected one or 3 finite numbers > 0, "
                                 f"got {self.scale!r}")
        object.__setattr__(self, "scale", tuple(float(x) for x in s))
        if self.type == "mesh" and self.mesh is None:
            object.__setattr__(self, "mesh", TriangleMesh.load(self.file, self.scale, name=self.name))
        for fname, n in (("pos_world_m", 3), ("size", 3), ("quat_wxyz", 4)):
            try:
                v = np.asarray(getattr(self, fname), dtype=float)
            except (TypeError, ValueError):
                v = np.zeros(0)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ParameterError(f"scene primitive {self.name!r}: {fname} expected {n} finite numbers, got {getattr(self, fname)!r}")
        if self.type == "box" and np.any(np.asarray(self.size, float) <= 0):
            raise ParameterError(f"scene primitive {self.name!r}: box half extents must be > 0, got {self.size}")
        if np.linalg.norm(np.asarray(self.quat_wxyz, float)) < 1e-9:
            raise ParameterError(f"scene primitive {self.name!r}: quat_wxyz must be non-zero")
        # the geometry as read-only arrays, computed once (the distance queries run per sample)
        q = np.asarray(self.quat_wxyz, float)
        for name, value in (("_R", quat2mat(q / np.linalg.norm(q))), ("_pos", np.asarray(self.pos_world_m, float)),
                            ("_half", np.asarray(self.size, float))):
            value = np.array(value, float)
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def R_world_local(self) -> np.ndarray:
        """(3, 3) rotation world <- primitive (read-only)."""
        return self._R

    def to_local(self, X_world: np.ndarray) -> np.ndarray:
        """World points (N, 3) [m] in the primitive's own frame (its ``pos`` origin, its axes)."""
        return (X_world - self._pos) @ self._R

    def distance(self, X_world: np.ndarray) -> np.ndarray:
        """Signed distance only [m] of points (N, 3) (the fast path of :meth:`signed_distance`)."""
        if self.type == "plane":
            return (X_world - self._pos) @ self._R[:, 2]
        if self.type == "mesh":
            return self.mesh.signed_distance(self.to_local(X_world))[0]
        qd = np.abs(self.to_local(X_world)) - self._half
        return np.linalg.norm(np.maximum(qd, 0.0), axis=-1) + np.minimum(qd.max(axis=-1), 0.0)

    def signed_distance(self, X_world) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance [m] (inside < 0) and outward unit normal (world) of points (N, 3)."""
        X = _points("X_world", X_world)
        R = self._R
        if self.type == "plane":
            n = R[:, 2]
            return (X - self._pos) @ n, np.broadcast_to(n, X.shape).copy()
        if self.type == "mesh":
            d, n_loc = self.mesh.signed_distance(self.to_local(X))
        else:
            d, n_loc = box_signed_distance(self.to_local(X), self._half)
        return d, n_loc @ R.T

    def as_dict(self) -> dict:
        out = {"name": self.name, "type": self.type, "pos": [float(x) for x in self.pos_world_m],
               "quat_wxyz": [float(x) for x in self.quat_wxyz], "size": [float(x) for x in self.size]}
        if self.type == "mesh":
            out.update(file=self.file, scale=list(self.scale))
        return out


#: the keys of a scene primitive in JSON, per type (anything else is a mistake: refused);
#: ``size`` is used by boxes only (planes and meshes accept it, as :meth:`ScenePrimitive.as_dict`
#: and the benchmark's records write it)
PRIMITIVE_KEYS = {"plane": ("name", "type", "pos", "quat_wxyz", "size"),
                  "box": ("name", "type", "pos", "quat_wxyz", "size"),
                  "mesh": ("name", "type", "pos", "quat_wxyz", "size", "file", "scale")}


def _check_primitive_keys(i: int, p: dict) -> None:
    """ParameterError for a key ``p`` (primitive ``i``) does not use (a misspelt
    ``quat_xyzw`` or ``half_extents`` was silently ignored: a wrongly turned or sized seat),
    and for numbers given as strings or booleans."""
    import difflib
    allowed = PRIMITIVE_KEYS.get(str(p.get("type")))
    if allowed is None:
        return  # the type itself is refused by ScenePrimitive, with the list of types
    what = f"scene[{i}] ({p.get('type')} {p.get('name', f'prim{i}')!r})"
    for key in p:
        if key not in allowed:
            close = difflib.get_close_matches(str(key), [k for keys in PRIMITIVE_KEYS.values() for k in keys], 1, 0.6)
            hint = f" (did you mean {close[0]!r}?)" if close and close[0] in allowed else ""
            raise ParameterError(f"{what}: unknown key {key!r}{hint}; a {p['type']} takes {', '.join(allowed)}")
    for key, n in (("pos", "3"), ("quat_wxyz", "4"), ("size", "3"), ("scale", "one or 3")):
        v = p.get(key)
        vals = v if isinstance(v, (list, tuple)) else [v]
        if key in p and any(isinstance(x, (str, bool)) for x in vals):
            raise ParameterError(f"{what}: {key} expected {n} finite numbers, got {v!r}")


def parse_scene(scene) -> list[ScenePrimitive]:
    """Primitives from a JSON string or a list of dicts ``{name, type, pos, quat_wxyz, size}``
    (meshes: ``{name, type: mesh, file, pos, quat_wxyz, scale}``; the benchmark record's
    ``scene`` key and the node's ``scene_primitives_json`` parameter)."""
    if isinstance(scene, (str, bytes)):
        try:
            scene = json.loads(scene)
        except json.JSONDecodeError as exc:
            raise ParameterError(f"scene: expected a JSON list of primitives, got invalid JSON ({exc})") from exc
    if not isinstance(scene, (list, tuple)):
        raise ParameterError(f"scene: expected a list of primitives, got {type(scene).__name__}")
    out = []
    for i, p in enumerate(scene):
        if not isinstance(p, dict) or "type" not in p or "pos" not in p:
            raise ParameterError(f"scene[{i}]: expected a dict with 'type' and 'pos', got {p!r}")
        _check_primitive_keys(i, p)
        if p["type"] == "mesh" and not isinstance(p.get("file"), str):
            raise ParameterError(f"scene[{i}]: a mesh needs 'file' (a path string), got {p.get('file')!r}")
        def seq(key, default):  # a list of numbers stays one; anything else is refused below
            v = p.get(key, default)
            return tuple(v) if isinstance(v, (list, tuple)) else v
        out.append(ScenePrimitive(str(p.get("name", f"prim{i}")), str(p["type"]), seq("pos", None),
                                  seq("size", (0.0, 0.0, 0.0)), seq("quat_wxyz", (1.0, 0.0, 0.0, 0.0)),
                                  p.get("file", ""), p.get("scale", 1.0)))
    return out


def _grid_face(c, u, v, hu, hv, spacing, max_samples: int = 500_000):
    """Cell-centre samples of the rectangle c +- hu u +- hv v every ~``spacing`` [m]; the
    spacing grows if more than ``max_samples`` would result (as for meshes)."""
    nu, nv = max(1, int(math.ceil(2 * hu / spacing))), max(1, int(math.ceil(2 * hv / spacing)))
    if nu * nv > max_samples:
        f = math.sqrt(max_samples / (nu * nv))
        nu, nv = max(1, int(nu * f)), max(1, int(nv * f))
    a = (np.arange(nu) + 0.5) / nu * 2 * hu - hu
    b = (np.arange(nv) + 0.5) / nv * 2 * hv - hv
    A, B = np.meshgrid(a, b, indexing="ij")
    return c + A.reshape(-1, 1) * u + B.reshape(-1, 1) * v


def sample_primitive_surface(prim: ScenePrimitive, spacing_m: float, plane_half_extent_m: float = 3.0,
                             plane_center_world=None) -> tuple[np.ndarray, np.ndarray]:
    """Regular surface samples (points, outward normals; world, (M, 3) each) of a primitive at
    ``spacing_m`` [m] (meshes: triangle centroids of a regular subdivision, normals from the
    winding). Planes are sampled on a square of half size ``plane_half_extent_m``
    around ``plane_center_world`` projected on the plane (default: the plane origin). At most
    500 000 samples per box face or plane (21 m x 21 m at 3 cm) and 2 million per mesh:
    larger ones are sampled more coarsely."""
    spacing_m = check_finite_positive("spacing_m", spacing_m)
    plane_half_extent_m = check_finite_positive("plane_half_extent_m", plane_half_extent_m)
    R, c = prim.R_world_local, np.asarray(prim.pos_world_m, float)
    if prim.type == "plane":
        n = R[:, 2]
        ctr = c if plane_center_world is None else np.asarray(plane_center_world, float)
        ctr = ctr - ((ctr - c) @ n) * n
        P = _grid_face(ctr, R[:, 0], R[:, 1], plane_half_extent_m, plane_half_extent_m, spacing_m)
        return P, np.broadcast_to(n, P.shape).copy()
    if prim.type == "mesh":
        P, N = prim.mesh.sample_surface(spacing_m)
        return P @ R.T + c, N @ R.T
    h = np.asarray(prim.size, float)
    pts, nrm = [], []
    for ax in range(3):
        u, v = (ax + 1) % 3, (ax + 2) % 3
        for s in (-1.0, 1.0):
            P = _grid_face(c + s * h[ax] * R[:, ax], R[:, u], R[:, v], h[u], h[v], spacing_m)
            pts.append(P)
            nrm.append(np.broadcast_to(s * R[:, ax], P.shape))
    return np.concatenate(pts), np.concatenate(nrm)


# ----------------------------------------------------------------------------- clouds
def voxel_downsample(points, voxel_m: float) -> np.ndarray:
    """Centroids of the occupied ``voxel_m`` [m] cubes of a cloud (N, 3) (non-finite rows
    dropped), in first-occurrence order. Pure numpy (unique over integer voxel keys)."""
    X = _points("points", points)
    voxel_m = check_finite_positive("voxel_m", voxel_m)
    X = X[np.all(np.isfinite(X), axis=1)]
    if X.shape[0] == 0:
        return X
    keys = np.floor(X / voxel_m).astype(np.int64)
    _, first, inv = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    sums = np.zeros((first.size, 3))
    np.add.at(sums, inv, X)
    cnt = np.bincount(inv, minlength=first.size)[:, None]
    order = np.argsort(first)
    return (sums / cnt)[order]


def estimate_normals(points: np.ndarray, tree: cKDTree, k: int = 12,
                     viewpoint_world=None) -> np.ndarray:
    """Unit normals (N, 3) of a cloud by PCA over the ``k`` nearest neighbours (smallest
    eigenvector of the neighbourhood covariance, batched ``numpy.linalg.eigh``), oriented
    towards ``viewpoint_world`` (the sensor) or, without one, towards +z (world up)."""
    X = _points("points", points)
    k = int(min(max(3, k), X.shape[0]))
    _, idx = tree.query(X, k=k)
    nb = X[idx]
    nb = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    n = vecs[:, :, 0]
    ref = (np.asarray(viewpoint_world, float) - X) if viewpoint_world is not None else np.array([0.0, 0.0, 1.0])
    flip = np.einsum("ni,ni->n", n, np.broadcast_to(ref, X.shape)) < 0
    n[flip] *= -1.0
    return n


class SceneGeometry:
    """The static scene of one update (world frame): primitives and/or a cloud.

    ``points_world_m`` / ``normals_world`` (M, 3): the scene points of the contact map that are
    stored (the down-sampled cloud, regular samples of boxes and meshes every
    ``sample_spacing_m``), indexed by ``tree``. Planes are infinite: their map points are the
    plane's own lattice (cell centres every ``sample_spacing_m`` from its ``pos``) near the
    query points, made on demand (:meth:`surface_points_near`); a patch sampled around the
    plane origin had left the map empty for a person more than its half size away.
    Build with :meth:`from_primitives` or :meth:`from_cloud`; both do all per-scene work
    (down-sampling, normals, index) once.
    """

    def __init__(self, primitives: Sequence[ScenePrimitive] = (), cloud_world: Optional[np.ndarray] = None,
                 cloud_normals_world: Optional[np.ndarray] = None, sample_spacing_m: float = 0.03,
                 frame_id: str = "world") -> None:
        self.primitives = list(primitives)
        self.frame_id = frame_id
        self.sample_spacing_m = check_finite_positive("sample_spacing_m", sample_spacing_m)
        pts, nrm = [], []
        self.cloud_world = None
        self.cloud_normals_world = None
        self.cloud_tree = None
        if cloud_world is not None:
            C = _points("cloud_world", cloud_world)
            if cloud_normals_world is None:
                raise ParameterError("cloud_normals_world is required with cloud_world (use from_cloud)")
            check_shape("cloud_normals_world", cloud_normals_world, C.shape)
            self.cloud_world, self.cloud_normals_world = C, np.asarray(cloud_normals_world, float)
            self.cloud_tree = cKDTree(C) if C.shape[0] else None
            pts.append(C)
            nrm.append(self.cloud_normals_world)
        self.planes = [p for p in self.primitives if p.type == "plane"]
        for p in self.primitives:
            if p.type != "plane":
                P, N = sample_primitive_surface(p, self.sample_spacing_m)
                pts.append(P)
                nrm.append(N)
        self.points_world_m = np.concatenate(pts) if pts else np.zeros((0, 3))
        self.normals_world = np.concatenate(nrm) if nrm else np.zeros((0, 3))
        self.tree = cKDTree(self.points_world_m) if self.points_world_m.shape[0] else None

    @property
    def empty(self) -> bool:
        """No primitive and no cloud point: every signed distance is +inf, no contact."""
        return not self.primitives and self.cloud_tree is None

    @classmethod
    def from_primitives(cls, primitives, sample_spacing_m: float = 0.03) -> "SceneGeometry":
        prims = parse_scene(primitives) if not all(isinstance(p, ScenePrimitive) for p in primitives) else primitives
        return cls(prims, sample_spacing_m=sample_spacing_m)

    def surface_points_near(self, X_world, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Scene surface points within ``radius_m`` [m] of each query point (K, 3) [m]:
        (points (M, 3) [m, world], owner (M,) the index of the query point). Stored samples
        (cloud, boxes, meshes) and the planes' lattice points; a point near several query
        points appears once per query point."""
        X = _points("X_world", X_world)
        r = check_finite_positive("radius_m", radius_m)
        out_p, out_o = [np.zeros((0, 3))], [np.zeros(0, int)]
        if self.tree is not None and X.shape[0]:
            lists = self.tree.query_ball_point(X, r)
            lens = np.fromiter((len(x) for x in lists), int, len(lists))
            if lens.sum():
                out_p.append(self.points_world_m[np.concatenate([np.asarray(x, int) for x in lists])])
                out_o.append(np.repeat(np.arange(len(lists)), lens))
        s = self.sample_spacing_m
        k = int(math.ceil(r / s)) + 1
        off = np.arange(-k, k + 1, dtype=float)
        di, dj = [a.ravel() for a in np.meshgrid(off, off, indexing="ij")]
        for p in self.planes:
            R, c = p.R_world_local, np.asarray(p.pos_world_m, float)
            L = (X - c) @ R                                  # plane coordinates (a, b, height)
            near = np.flatnonzero(np.abs(L[:, 2]) <= r)
            if near.size == 0:
                continue
            # the nearest lattice cell centre (i + 0.5) s of each query point, and its neighbours
            i0, j0 = np.floor(L[near, 0] / s), np.floor(L[near, 1] / s)
            a = (i0[:, None] + di[None, :] + 0.5) * s
            b = (j0[:, None] + dj[None, :] + 0.5) * s
            d2 = (a - L[near, 0:1]) ** 2 + (b - L[near, 1:2]) ** 2 + L[near, 2:3] ** 2
            keep = d2 <= r * r
            rows = np.nonzero(keep)[0]
            P = c + a[keep][:, None] * R[:, 0] + b[keep][:, None] * R[:, 1]
            out_p.append(P)
            out_o.append(near[rows])
        return np.concatenate(out_p), np.concatenate(out_o)

    @classmethod
    def from_cloud(cls, points_frame, T_world_frame=None, voxel_m: float = 0.02, normal_neighbours: int = 12,
                   viewpoint_frame=None, primitives: Sequence[ScenePrimitive] = (), **kw) -> "SceneGeometry":
        """A scene from a cloud (N, 3) [m] in a sensor/map frame, mapped by ``T_world_frame``
        (4, 4) (identity if None), voxel down-sampled at ``voxel_m`` [m], normals from
        ``normal_neighbours`` neighbours oriented to ``viewpoint_frame`` (e.g. the sensor
        origin (0, 0, 0) for a depth camera; None = world up). ``primitives`` are added
        (e.g. a known floor)."""
        X = _points("points_frame", points_frame)
        T = np.eye(4) if T_world_frame is None else np.asarray(T_world_frame, float)
        check_shape("T_world_frame", T, (4, 4))
        if not np.all(np.isfinite(T)):
            raise InputValueError("T_world_frame must be finite")
        Xw = voxel_downsample(X, voxel_m) @ T[:3, :3].T + T[:3, 3]
        if Xw.shape[0] < 3:
            raise InputValueError(f"scene cloud: expected at least 3 finite points after down-sampling, got {Xw.shape[0]}")
        vp = None if viewpoint_frame is None else T[:3, :3] @ np.asarray(viewpoint_frame, float) + T[:3, 3]
        N = estimate_normals(Xw, cKDTree(Xw), normal_neighbours, vp)
        return cls(primitives, cloud_world=Xw, cloud_normals_world=N, **kw)

    @property
    def num_points(self) -> int:
        return int(self.points_world_m.shape[0])

    def distance(self, X_world) -> np.ndarray:
        """Signed distance only [m] (N,), as :meth:`signed_distance` (faster for primitives)."""
        X = _points("X_world", X_world)
        d = np.full(X.shape[0], np.inf)
        for p in self.primitives:
            d = np.minimum(d, p.distance(X))
        if self.cloud_tree is not None:
            dc, _ = self._cloud_distance(X)
            d = np.minimum(d, dc)
        return d

    def _cloud_distance(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dist, idx = self.cloud_tree.query(X)
        nn = self.cloud_normals_world[idx]
        diff = X - self.cloud_world[idx]
        along = np.einsum("ni,ni->n", diff, nn)
        lateral = np.linalg.norm(diff - along[:, None] * nn, axis=1)
        return np.where(lateral < 0.05, along, dist), nn

    def signed_distance(self, X_world) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance [m] (inside < 0) of points (N, 3) to the scene and the scene's
        outward unit normal at the closest feature (N, 3); +inf / zero normal for an empty
        scene. Cloud part: ``(x - p_nn) . n_nn`` when ``x`` is within 5 cm of the nearest
        point's tangent line (laterally), else the Euclidean distance (unknown side = outside)."""
        X = _points("X_world", X_world)
        d = np.full(X.shape[0], np.inf)
        n = np.zeros_like(X)
        for p in self.primitives:
            dp, npr = p.signed_distance(X)
            better = dp < d
            d[better], n[better] = dp[better], npr[better]
        if self.cloud_tree is not None:
            dc, nn = self._cloud_distance(X)
            better = dc < d
            d[better], n[better] = dc[better], nn[better]
        return d, n


# ----------------------------------------------------------------------------- body surface
@dataclass
class _Proxy:
    joint_id: int
    link: str               # link base name (no id suffix)
    kind: str               # box | cylinder | sphere
    M_joint_geom: pin.SE3   # placement in the parent joint frame
    dims: np.ndarray        # box half extents (3,), cylinder (radius, half length), sphere (radius,)


def _proxy_sdf(kind: str, p_local: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """Signed distance [m] of local points (..., 3) to a proxy (inside < 0)."""
    if kind == "box":
        return box_signed_distance(p_local, dims)[0]
    if kind == "sphere":
        return np.linalg.norm(p_local, axis=-1) - dims[0]
    r, hl = dims
    dr = np.linalg.norm(p_local[..., :2], axis=-1) - r
    dz = np.abs(p_local[..., 2]) - hl
    out = np.hypot(np.maximum(dr, 0.0), np.maximum(dz, 0.0))
    return out + np.minimum(np.maximum(dr, dz), 0.0)


def _sample_proxy(kind: str, dims: np.ndarray, n: int, rng: np.random.Generator):
    """``n`` uniform random surface points and outward normals of a proxy (local frame)."""
    if kind == "sphere":
        v = rng.standard_normal((n, 3))
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        return v * dims[0], v
    if kind == "cylinder":
        r, hl = dims
        a_side, a_cap = 2 * math.pi * r * 2 * hl, math.pi * r * r
        k = rng.choice(3, size=n, p=np.array([a_side, a_cap, a_cap]) / (a_side + 2 * a_cap))
        th = rng.uniform(0, 2 * math.pi, n)
        rad = np.where(k == 0, r, r * np.sqrt(rng.random(n)))
        z = np.where(k == 0, rng.uniform(-hl, hl, n), np.where(k == 1, hl, -hl))
        P = np.c_[rad * np.cos(th), rad * np.sin(th), z]
        N = np.where((k == 0)[:, None], np.c_[np.cos(th), np.sin(th), np.zeros(n)],
                     np.c_[np.zeros(n), np.zeros(n), np.where(k == 1, 1.0, -1.0)])
        return P, N
    h = dims
    areas = np.array([h[1] * h[2], h[0] * h[2], h[0] * h[1]] * 2)
    face = rng.choice(6, size=n, p=areas / areas.sum())
    ax, s = face % 3, np.where(face < 3, 1.0, -1.0)
    P = rng.uniform(-1, 1, (n, 3)) * h
    P[np.arange(n), ax] = s * h[ax]
    N = np.zeros((n, 3))
    N[np.arange(n), ax] = s
    return P, N


def _farthest_point_sample(X: np.ndarray, k: int, start: int = 0) -> np.ndarray:
    sel = np.empty(k, dtype=int)
    sel[0] = start
    d = np.linalg.norm(X - X[start], axis=1)
    for i in range(1, k):
        sel[i] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(X - X[sel[i]], axis=1))
    return sel


@dataclass
class BodyPoints:
    """Posed body surface points: ``points_world_m`` / ``normals_world`` (N, 3) [m], unit;
    ``root_world_m`` (3,) the root (hip midpoint) [m]; ``scale`` h applied about the root."""
    points_world_m: np.ndarray
    normals_world: np.ndarray
    root_world_m: np.ndarray
    scale: float = 1.0


class BodySurface:
    """About ``n_points`` surface points (with normals) on the body's collision proxies.

    Attributes: ``joint_id`` (N,) pinocchio joint each point is attached to, ``p_joint`` /
    ``n_joint`` (N, 3) in that joint's frame, ``point_link`` (N,) index into ``link_names``
    (link base names), ``proxies`` (for inside tests). Deterministic for a given ``seed``.
    """

    def __init__(self, body: BodyModel, n_points: int = 600, seed: int = 0, oversample: int = 4) -> None:
        if not isinstance(body, BodyModel):
            raise ParameterError(f"body: expected a BodyModel, got {type(body).__name__}")
        if not isinstance(n_points, (int, np.integer)) or not 50 <= n_points <= 20000:
            raise ParameterError(f"n_points: expected an integer in [50, 20000], got {n_points!r}")
        self.body = body
        self.model, self.geom = body.pinocchio
        self.data = self.model.createData()
        sfx = "_" + body.params.person_id
        self.proxies: list[_Proxy] = []
        for go in self.geom.geometryObjects:
            g = go.geometry
            link = self.model.frames[go.parentFrame].name
            link = link[: -len(sfx)] if link.endswith(sfx) else link
            name = type(g).__name__
            if name == "Box":
                kind, dims = "box", np.asarray(g.halfSide, float)
            elif name == "Cylinder":
                kind, dims = "cylinder", np.array([g.radius, g.halfLength])
            elif name == "Sphere":
                kind, dims = "sphere", np.array([g.radius])
            else:
                raise ParameterError(f"collision proxy {go.name}: unsupported geometry {name}")
            # geometry placement is relative to the parent joint in pinocchio
            self.proxies.append(_Proxy(int(go.parentJoint), link, kind, go.placement.copy(), dims))
        self.link_names = sorted({p.link for p in self.proxies})
        rng = np.random.default_rng(seed)
        areas = np.array([self._area(p) for p in self.proxies])
        counts = np.maximum(8, np.round(areas / areas.sum() * n_points * oversample)).astype(int)
        jid, pj, nj, lk = [], [], [], []
        for p, c in zip(self.proxies, counts):
            P, N = _sample_proxy(p.kind, p.dims, int(c), rng)
            R, t = p.M_joint_geom.rotation, p.M_joint_geom.translation
            pj.append(P @ R.T + t)
            nj.append(N @ R.T)
            jid.append(np.full(c, p.joint_id))
            lk.append(np.full(c, self.link_names.index(p.link)))
        jid, pj, nj, lk = map(np.concatenate, (jid, pj, nj, lk))
        # drop interior points (inside another proxy at the neutral pose: overlapping joints)
        q0 = body.neutral_q()
        Xw, _ = self._pose_arrays(q0, jid, pj, nj)
        keep = self.inside_depth(Xw, q0) <= 1e-3 + 1e-9
        # a point is always "inside" its own proxy boundary at depth 0: handled by the tolerance
        idx = np.flatnonzero(keep)
        if idx.size < n_points:
            idx = np.arange(jid.size)
        # the sole contact frames (heel / forefoot, z = 0 at neutral) are always included:
        # a random sample would rarely hit the lowest point of the small sole spheres
        pin.framesForwardKinematics(self.model, self.data, q0)
        sj, sp, sn, sl = [], [], [], []
        for fname in body.contact_frame_names:
            f = self.model.frames[self.model.getFrameId(fname)]
            Rj = self.data.oMi[f.parentJoint].rotation
            sj.append(f.parentJoint)
            sp.append(f.placement.translation)
            sn.append(Rj.T @ np.array([0.0, 0.0, -1.0]))
            base = fname[: -len(sfx)].split("_")[0]  # l / r
            sl.append(self.link_names.index(f"{base}_foot"))
        n_free = n_points - len(sj)
        sel = idx[_farthest_point_sample(Xw[idx], min(n_free, idx.size))]
        sel.sort()
        self.joint_id = np.r_[jid[sel], sj].astype(int)
        self.p_joint = np.r_[pj[sel], np.array(sp)]
        self.n_joint = np.r_[nj[sel], np.array(sn)]
        self.point_link = np.r_[lk[sel], sl].astype(int)
        #: indices of the 4 sole contact frames' points (l_heel, l_forefoot, r_heel, r_forefoot)
        self.sole_index = np.arange(self.num_points - len(sj), self.num_points)

    @staticmethod
    def _area(p: _Proxy) -> float:
        if p.kind == "box":
            a, b, c = 2 * p.dims
            return 2 * (a * b + b * c + a * c)
        if p.kind == "cylinder":
            r, hl = p.dims
            return 2 * math.pi * r * 2 * hl + 2 * math.pi * r * r
        return 4 * math.pi * p.dims[0] ** 2

    @property
    def num_points(self) -> int:
        return int(self.joint_id.size)

    def link_mask(self, links: Iterable[str]) -> np.ndarray:
        """(N,) bool: points on the given link base names (e.g. ``REGIONS['feet']``)."""
        ids = [self.link_names.index(k) for k in links if k in self.link_names]
        return np.isin(self.point_link, ids)

    def joint_transforms(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (njoints, 3, 3) and translations (njoints, 3) by pinocchio FK."""
        q = np.asarray(q, float)
        check_shape("q", q, (self.model.nq,))
        if not np.all(np.isfinite(q)):
            raise InputValueError("q must be finite")
        pin.forwardKinematics(self.model, self.data, q)
        R = np.array([M.rotation for M in self.data.oMi])
        t = np.array([M.translation for M in self.data.oMi])
        return R, t

    def _pose_arrays(self, q, jid, pj, nj):
        R, t = self.joint_transforms(q)
        return (np.einsum("nij,nj->ni", R[jid], pj) + t[jid], np.einsum("nij,nj->ni", R[jid], nj))

    def pose(self, q, scale: float = 1.0) -> BodyPoints:
        """Surface points and normals in the world for configuration ``q`` (42,), the body
        scaled by ``scale`` (h) about the root translation ``q[:3]``."""
        X, N = self._pose_arrays(q, self.joint_id, self.p_joint, self.n_joint)
        root = np.asarray(q[:3], float)
        if scale != 1.0:
            X = root + check_finite_positive("scale", scale) * (X - root)
        return BodyPoints(X, N, root.copy(), float(scale))

    def inside_depth(self, X_world, q, scale: float = 1.0) -> np.ndarray:
        """Penetration depth [m] (>= 0; 0 = outside) of world points (M, 3) into the body
        (union of the collision proxies) at ``q`` scaled by ``scale`` about the root."""
        X = _points("X_world", X_world)
        R, t = self.joint_transforms(q)
        root = np.asarray(q[:3], float)
        Xs = root + (X - root) / float(scale)      # scale the points instead of the body
        depth = np.zeros(X.shape[0])
        for p in self.proxies:
            Rg = R[p.joint_id] @ p.M_joint_geom.rotation
            tg = R[p.joint_id] @ p.M_joint_geom.translation + t[p.joint_id]
            rad = float(np.linalg.norm(p.dims)) + 1e-6
            near = np.flatnonzero(np.sum((Xs - tg) ** 2, axis=1) <= rad * rad)
            if near.size == 0:
                continue
            d = _proxy_sdf(p.kind, (Xs[near] - tg) @ Rg, p.dims) * float(scale)
            depth[near] = np.maximum(depth[near], -d)
        return depth


# ----------------------------------------------------------------------------- dense contacts
@dataclass(frozen=True)
class ContactParams:
    """Parameters of :class:`DenseContactEstimator` (HULC learns these labels; the geometric
    rule and its values here are choices, see docs/scene.md).

    distance_sigma_m = 0.02 [m]: p_dist = exp(-0.5 (d / sigma)^2) for signed distance d > 0,
      1 for d <= 0 (touching or penetrating), where the closest scene feature is a support
      (outward normal n_z > support_normal_min_z = 0.7: floor, seat, table top).
    non_support_margin_m = 0.02 [m], non_support_sigma_m = 0.01 [m]: against other features
      (a table front, a wall) p_dist = exp(-0.5 (max(d + margin, 0) / sigma)^2): the gap to a
      vertical face is the poorly observed depth direction (root error ~5 cm) while the height
      above a support is fixed by the localisation's support contacts, so such a contact needs
      the estimate to reach into the face (measured: thighs 1-2 cm in front of a table were
      flagged in 30-50 % of the frames, true gap 5-8 cm).
    max_distance_m = 0.06 [m]: points farther than this have probability 0.
    speed_sigma_mps = 1.0 [m/s]: p_static = exp(-0.5 (v_t / sigma)^2) of the tangential speed
      relative to the static scene: a contact is released by gross sliding (a swinging foot
      moves at 2-4 m/s). Not tighter: the fitted feet of a monocular estimate move ~0.15 m/s
      (up to 0.5 m/s) while the true feet are planted, and a tighter value lost those contacts
      (bench scene, estimator re-run on stored tracker poses: F1 0.84 -> 0.80 at 0.3 m/s).
      Static contacts (for pinning) are the stricter ``static`` flag of
      :class:`DenseContacts` (``static_speed_mps``).
    static_speed_mps = 0.3 [m/s]: a contact point is static when its tangential speed over the
      window is below this.
    normal_min_cos = -0.2: p_normal = clip((c - c_min) / (1 - c_min), 0, 1) with
      c = -n_body . n_scene (1 = facing each other); 1 for penetrating points (d < 0: the
      surfaces intersect, whatever the point's own normal).
    on_threshold = 0.6, off_threshold = 0.4: hysteresis of the per-point contact state.
    map_radius_m = 0.05 [m], map_sigma_m = 0.025 [m]: scene points within the radius of a
      body contact point get probability p_body exp(-0.5 (r / sigma)^2) (max over points).
    speed_window_frames = 6: the tangential speed is the displacement over the last 6 frames
      (0.2 s at 30 Hz) divided by their time span; per-frame differences of a monocular
      estimate (~1 cm jitter) would read as sliding.
    link_min_points = 1: a link is in contact with at least this many contact points (the
      proxies are convex: a cylinder resting on a seat touches along a line of few points).
    """
    distance_sigma_m: float = 0.02
    max_distance_m: float = 0.06
    speed_sigma_mps: float = 1.0
    static_speed_mps: float = 0.3
    support_normal_min_z: float = 0.7
    non_support_margin_m: float = 0.02
    non_support_sigma_m: float = 0.01
    normal_min_cos: float = -0.2
    on_threshold: float = 0.6
    off_threshold: float = 0.4
    map_radius_m: float = 0.05
    map_sigma_m: float = 0.025
    speed_window_frames: int = 6
    link_min_points: int = 1

    def validated(self) -> "ContactParams":
        for n in ("distance_sigma_m", "max_distance_m", "speed_sigma_mps", "static_speed_mps", "map_radius_m",
                  "map_sigma_m", "non_support_sigma_m"):
            check_finite_positive(n, getattr(self, n))
        check_number("non_support_margin_m", self.non_support_margin_m, 0.0)
        check_number("support_normal_min_z", self.support_normal_min_z, -1.0, 1.0)
        check_number("normal_min_cos", self.normal_min_cos, -1.0, 1.0, high_open=True)
        check_number("off_threshold", self.off_threshold, 0.0, 1.0, low_open=True, high_open=True)
        check_number("on_threshold", self.on_threshold, 0.0, 1.0, low_open=True, high_open=True)
        if not self.off_threshold <= self.on_threshold:
            raise ParameterError(f"thresholds: expected 0 < off <= on < 1, got off={self.off_threshold}, "
                                 f"on={self.on_threshold}")
        for n in ("link_min_points", "speed_window_frames"):
            check_int(n, getattr(self, n), 1)
        return self


@dataclass
class DenseContacts:
    """Dense contacts of one frame.

    Body (N = surface points): ``probability`` (N,), ``contact`` (N,) bool (after
    hysteresis), ``signed_distance_m`` (N,) [m] (inside < 0), ``scene_normal_world`` (N, 3),
    ``tangential_speed_mps`` (N,) (NaN on the first frame), ``points`` (:class:`BodyPoints`).
    Links: ``link_contact`` {link base name: bool}; ``region_contact`` {region: bool}.
    Scene map: ``scene_points_world_m`` (K, 3) [m] scene surface points near the body
    contacts (:meth:`SceneGeometry.surface_points_near`) with ``scene_probability`` (K,) > 0
    (all other scene points 0).
    Penetration: ``penetration_ratio`` = fraction of body points with d < -tol,
    ``max_penetration_m`` [m] (>= 0). ``static`` (N,) bool: contact points whose tangential
    speed is below ``ContactParams.static_speed_mps`` (not sliding; False on the first frame).
    """
    stamp_s: float
    points: BodyPoints
    probability: np.ndarray
    contact: np.ndarray
    signed_distance_m: np.ndarray
    scene_normal_world: np.ndarray
    tangential_speed_mps: np.ndarray
    link_contact: dict
    region_contact: dict
    scene_points_world_m: np.ndarray
    scene_probability: np.ndarray
    penetration_ratio: float
    max_penetration_m: float
    static: Optional[np.ndarray] = None

    def scene_contact_points(self, threshold: float = 0.5) -> np.ndarray:
        """World scene points (K', 3) with map probability > ``threshold`` (HULC's C_en)."""
        return self.scene_points_world_m[self.scene_probability > threshold]


class DenseContactEstimator:
    """Per-frame dense body/scene contacts with hysteresis (state across frames).

    ``update(body_points, scene, stamp_s)``: ``body_points`` from :meth:`BodySurface.pose`.
    Call :meth:`reset` on a track change. Not thread-safe (one per person).
    """

    def __init__(self, surface: BodySurface, params: Optional[ContactParams] = None,
                 penetration_tol_m: float = 0.005) -> None:
        self.surface = surface
        self.params = (params or ContactParams()).validated()
        self.penetration_tol_m = float(penetration_tol_m)
        self.reset()

    def reset(self) -> None:
        self._state = np.zeros(self.surface.num_points, bool)
        self._hist: list = []  # (stamp_s, points_world_m) of the last speed_window_frames frames

    def probabilities(self, bp: BodyPoints, scene: SceneGeometry, velocity_world: Optional[np.ndarray] = None):
        """Stateless part: (probability, signed distance, scene normal, tangential speed)."""
        P = self.params
        d, n_s = scene.signed_distance(bp.points_world_m)
        support = n_s[:, 2] > P.support_normal_min_z
        p_d = np.where(support, np.exp(-0.5 * (np.maximum(d, 0.0) / P.distance_sigma_m) ** 2),
                       np.exp(-0.5 * (np.maximum(d + P.non_support_margin_m, 0.0) / P.non_support_sigma_m) ** 2))
        p_d[d > P.max_distance_m] = 0.0
        c = -np.einsum("ni,ni->n", bp.normals_world, n_s)
        p_n = np.where(d < 0.0, 1.0, np.clip((c - P.normal_min_cos) / (1.0 - P.normal_min_cos), 0.0, 1.0))
        if velocity_world is None:
            vt = np.full(d.shape, np.nan)
            p_v = np.ones_like(d)
        else:
            vn = np.einsum("ni,ni->n", velocity_world, n_s)
            vt = np.linalg.norm(velocity_world - vn[:, None] * n_s, axis=1)
            p_v = np.exp(-0.5 * (vt / P.speed_sigma_mps) ** 2)
        return p_d * p_n * p_v, d, n_s, vt

    def update(self, bp: BodyPoints, scene: SceneGeometry, stamp_s: float) -> DenseContacts:
        """Dense body-scene contacts of one frame: ``bp`` the body surface points in the world
        [m], ``scene`` the scene, ``stamp_s`` [s] (the points' speeds come from the last
        ``speed_window_frames`` frames; a stamp not after the previous one restarts that
        window). InputShapeError when ``bp`` has another number of points than the surface."""
        if bp.points_world_m.shape != (self.surface.num_points, 3):
            raise InputShapeError(f"body points: expected shape ({self.surface.num_points}, 3), "
                                  f"got {bp.points_world_m.shape}")
        P = self.params
        vel = None
        if self._hist and stamp_s <= self._hist[-1][0]:
            self._hist = []  # time went backwards or repeated: restart the speed window
        if self._hist:
            t0, X0 = self._hist[0]
            vel = (bp.points_world_m - X0) / (stamp_s - t0)
        prob, d, n_s, vt = self.probabilities(bp, scene, vel)
        self._state = np.where(self._state, prob >= P.off_threshold, prob >= P.on_threshold)
        self._hist = (self._hist + [(float(stamp_s), bp.points_world_m.copy())])[-P.speed_window_frames:]
        links = {}
        for i, name in enumerate(self.surface.link_names):
            links[name] = bool(np.count_nonzero(self._state & (self.surface.point_link == i)) >= P.link_min_points)
        regions = {r: any(links.get(k, False) for k in ls) for r, ls in REGIONS.items()}
        s_pts, s_p = self.scene_map(bp.points_world_m[self._state], prob[self._state], scene)
        pen = d < -self.penetration_tol_m
        static = self._state & (np.nan_to_num(vt, nan=np.inf) < P.static_speed_mps)
        return DenseContacts(float(stamp_s), bp, prob, self._state.copy(), d, n_s, vt, links, regions,
                             s_pts, s_p, float(np.mean(pen)) if d.size else 0.0,
                             float(max(0.0, -np.min(d))) if d.size else 0.0, static)

    def scene_map(self, contact_points_world: np.ndarray, contact_prob: np.ndarray,
                  scene: SceneGeometry) -> tuple[np.ndarray, np.ndarray]:
        """Scene points near body contact points: (points (K, 3) [m, world], probabilities
        (K,)): each scene point within ``map_radius_m`` of a contact point, with the best
        contact probability x exp(-0.5 (r / map_sigma_m)^2) over those."""
        P = self.params
        if contact_points_world.shape[0] == 0:
            return np.zeros((0, 3)), np.zeros(0)
        pts, owner = scene.surface_points_near(contact_points_world, P.map_radius_m)
        if owner.size == 0:
            return np.zeros((0, 3)), np.zeros(0)
        r = np.linalg.norm(pts - contact_points_world[owner], axis=1)
        val = contact_prob[owner] * np.exp(-0.5 * (r / P.map_sigma_m) ** 2)
        # a point near several contact points: once, with its best value (lattice points and
        # stored samples are exact copies, so rounding to 0.1 mm only merges true duplicates)
        uniq, first, inv = np.unique(np.round(pts / 1e-4).astype(np.int64), axis=0, return_index=True,
                                     return_inverse=True)
        best = np.zeros(uniq.shape[0])
        np.maximum.at(best, inv.ravel(), val)
        return pts[first], best


# ----------------------------------------------------------------------------- physics hook
@dataclass(frozen=True)
class ExtraContact:
    """A scene contact for the physics stage: point ``p_link`` (3,) [m] in the frame of the
    link ``link_frame`` (pinocchio frame name, with the id suffix), the scene's outward normal
    ``normal_world`` (3,), the scene feature it touches (``scene_point_world_m`` (3,) [m]) and its
    ``probability``."""
    link_frame: str
    p_link: tuple
    normal_world: tuple
    scene_point_world_m: tuple
    probability: float


def extra_contact_points(surface: BodySurface, contacts: DenseContacts, q, max_per_link: int = 4,
                         exclude_links: Sequence[str] = ("l_foot", "r_foot"),
                         exclude_floor_normal_z: Optional[float] = None, scale: float = 1.0) -> list[ExtraContact]:
    """Non-foot body-scene contacts as point contacts for the physics stage.

    Per link in contact (feet excluded by default: the physics stage already has its sole
    points), up to ``max_per_link`` contact points spread by farthest-point sampling; each is
    expressed in its link's pinocchio frame at ``q`` (so a Jacobian can be taken) with the
    scene normal. ``exclude_floor_normal_z``: if set, drop points whose scene normal has
    z > this (e.g. 0.99 to keep only non-floor contacts; seats are also horizontal, so by
    default nothing is dropped).
    """
    if not isinstance(max_per_link, (int, np.integer)) or max_per_link < 1:
        raise ParameterError(f"max_per_link: expected an integer >= 1, got {max_per_link!r}")
    model, data = surface.model, surface.data
    pin.framesForwardKinematics(model, data, np.asarray(q, float))
    sfx = "_" + surface.body.params.person_id
    root = np.asarray(q[:3], float)
    X = contacts.points.points_world_m
    Xu = root + (X - root) / check_finite_positive("scale", scale)
    out = []
    for i, link in enumerate(surface.link_names):
        if link in exclude_links:
            continue
        m = contacts.contact & (surface.point_link == i)
        if exclude_floor_normal_z is not None:
            m &= contacts.scene_normal_world[:, 2] <= exclude_floor_normal_z
        idx = np.flatnonzero(m)
        if idx.size == 0:
            continue
        pick = idx[_farthest_point_sample(X[idx], min(max_per_link, idx.size))]
        fid = model.getFrameId(link + sfx)
        oMf = data.oMf[fid]
        for j in pick:
            n = contacts.scene_normal_world[j]
            x_scene = X[j] - contacts.signed_distance_m[j] * n
            p_link = oMf.rotation.T @ (Xu[j] - oMf.translation)
            out.append(ExtraContact(link + sfx, tuple(p_link), tuple(n), tuple(x_scene),
                                    float(contacts.probability[j])))
    return out
