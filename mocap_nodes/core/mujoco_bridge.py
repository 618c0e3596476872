"""Coordinate bridge between the pinocchio model and the MuJoCo export of the same body.

pinocchio (free flyer): q = [p_world (3), quat (x, y, z, w), joints in pinocchio order],
v = [v_lin (body frame), omega (body frame), joint rates].
MuJoCo (free joint): qpos = [p_world (3), quat (w, x, y, z), joints in MJCF order],
qvel = [v_lin (world frame), omega (body frame), joint rates].
Joints are matched by name, never by position, so the two orders may differ.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .body_model import BodyModel
from .errors import InputShapeError


class MujocoBridge:
    """Maps configurations/velocities between a :class:`BodyModel`'s pinocchio model and a
    ``mujoco.MjModel`` compiled from ``body.mjcf(...)`` (possibly with extra scene bodies)."""

    def __init__(self, body: BodyModel, mj_model):
        import mujoco
        self.body = body
        model, _ = body.pinocchio
        self.nq, self.nv = model.nq, model.nv
        root = mj_model.joint(body.name("root"))
        self.mj_root_qpos = int(root.qposadr[0])
        self.mj_root_qvel = int(root.dofadr[0])
        pin_q, mj_q, pin_v, mj_v = [], [], [], []
        for jid in range(2, model.njoints):
            name = model.names[jid]
            mj_j = mj_model.joint(name)
            if int(mj_j.type[0]) != int(mujoco.mjtJoint.mjJNT_HINGE):
                raise InputShapeError(f"joint {name}: expected a hinge in the MJCF")
            pin_q.append(model.idx_qs[jid]); mj_q.append(int(mj_j.qposadr[0]))
            pin_v.append(model.idx_vs[jid]); mj_v.append(int(mj_j.dofadr[0]))
        self._pin_q = np.array(pin_q); self._mj_q = np.array(mj_q)
        self._pin_v = np.array(pin_v); self._mj_v = np.array(mj_v)
        self.mj_nq, self.mj_nv = mj_model.nq, mj_model.nv

    def q_to_qpos(self, q: np.ndarray, qpos: np.ndarray | None = None) -> np.ndarray:
        """pinocchio q (nq,) -> MuJoCo qpos (mj_nq,), writing into ``qpos`` if given
        (other entries, e.g. scene objects, are left untouched)."""
        q = np.asarray(q, float)
        if q.shape != (self.nq,):
            raise InputShapeError(f"q: expected shape ({self.nq},), got {q.shape}")
        out = np.zeros(self.mj_nq) if qpos is None else qpos
        r = self.mj_root_qpos
        out[r:r + 3] = q[:3]
        out[r + 3] = q[6]
        out[r + 4:r + 7] = q[3:6]
        out[self._mj_q] = q[self._pin_q]
        return out

    def qpos_to_q(self, qpos: np.ndarray) -> np.ndarray:
        """MuJoCo qpos -> pinocchio q (quaternion normalised)."""
        qpos = np.asarray(qpos, float)
        q = np.zeros(self.nq)
        r = self.mj_root_qpos
        q[:3] = qpos[r:r + 3]
        quat_wxyz = qpos[r + 3:r + 7] / np.linalg.norm(qpos[r + 3:r + 7])
        q[3:6] = quat_wxyz[1:]
        q[6] = quat_wxyz[0]
        q[self._pin_q] = qpos[self._mj_q]
        return q

    def _root_rotation(self, q: np.ndarray) -> np.ndarray:
        return Rotation.from_quat(q[3:7]).as_matrix()  # pinocchio's free flyer: x, y, z, w

    def velocity_map(self, q: np.ndarray) -> np.ndarray:
        """T (mj_nv x nv) with qvel = T v at configuration q (pinocchio) for the body DoF."""
        T = np.zeros((self.mj_nv, self.nv))
        r = self.mj_root_qvel
        T[r:r + 3, 0:3] = self._root_rotation(np.asarray(q, float))
        T[r + 3:r + 6, 3:6] = np.eye(3)
        T[self._mj_v, self._pin_v] = 1.0
        return T

    def v_to_qvel(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return self.velocity_map(q) @ np.asarray(v, float)

    def qvel_to_v(self, q: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """MuJoCo qvel -> pinocchio v (T has orthonormal blocks: v = T^T qvel)."""
        return self.velocity_map(q).T @ np.asarray(qvel, float)
