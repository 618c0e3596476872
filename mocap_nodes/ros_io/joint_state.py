"""sensor_msgs/JointState <-> model configuration (REP-155 ``/humans/bodies/<id>/joint_states``).

Names are the model's hinge joint names (``l_knee_flexion_<id>``, ...) in the body
description order; ``position`` [rad], ``velocity`` [rad/s], ``effort`` = joint torque [N m],
each array in that name order (the torques arrive in pinocchio's velocity order, ``tau[6:]``,
and are permuted like the velocities).
The floating base is not a joint: its pose goes to TF / PoseStamped (frame ``body_<id>``).
"""
from __future__ import annotations

from typing import Optional

import numpy as np
from sensor_msgs.msg import JointState

from ..core.body_model import BodyModel
from ..core.errors import InputShapeError
from .stamps import ns_to_stamp


class JointStateCodec:
    """Converts between pinocchio (q, v, tau) of a :class:`BodyModel` and JointState."""

    def __init__(self, body: BodyModel):
        model, _ = body.pinocchio
        self.body = body
        self.names = [body.name(h) for h in body.hinge_names]
        self._idx_q = np.array([model.idx_qs[model.getJointId(n)] for n in self.names])
        self._idx_v = np.array([model.idx_vs[model.getJointId(n)] for n in self.names])
        #: each named joint's entry in a joint-torque vector, which is in pinocchio's velocity
        #: order without the free flyer (``tau[6:]``, e.g. ``PhysicsResult.tau_joint_Nm``)
        self._idx_tau = self._idx_v - 6

    def to_msg(self, stamp_ns: int, q: np.ndarray, v: Optional[np.ndarray] = None,
               tau_joint_Nm: Optional[np.ndarray] = None, frame_id: str = "") -> JointState:
        """Build a JointState; ``q`` (nq,), ``v`` (nv,), ``tau_joint_Nm`` (35,) [N m] in
        pinocchio's velocity order without the free flyer (``tau[6:]``); every array goes out
        in :attr:`names` order."""
        q = np.asarray(q, float)
        if q.shape != (self.body.nq,):
            raise InputShapeError(f"q: expected shape ({self.body.nq},), got {q.shape}")
        msg = JointState()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.header.frame_id = frame_id
        msg.name = list(self.names)
        msg.position = q[self._idx_q].tolist()
        if v is not None:
            v = np.asarray(v, float)
            if v.shape != (self.body.nv,):
                raise InputShapeError(f"v: expected shape ({self.body.nv},), got {v.shape}")
            msg.velocity = v[self._idx_v].tolist()
        if tau_joint_Nm is not None:
            tau = np.asarray(tau_joint_Nm, float)
            if tau.shape != (len(self.names),):
                raise InputShapeError(f"tau_joint_Nm: expected shape ({len(self.names)},), got {tau.shape}")
            msg.effort = tau[self._idx_tau].tolist()
        return msg

    def from_msg(self, msg: JointState, q_root: Optional[np.ndarray] = None):
        """JointState -> (q (nq,), v (nv,) or None, tau (35,) [N m] or None, in the orders
        :meth:`to_msg` takes); joints matched by name.

        ``q_root`` (7,) = root position + quaternion (x, y, z, w); identity at the origin if None.
        """
        index = {n: i for i, n in enumerate(msg.name)}
        missing = [n for n in self.names if n not in index]
        if missing:
            raise InputShapeError(f"JointState: expected joints {missing[:3]}... , got {list(msg.name)[:3]}...")
        order = np.array([index[n] for n in self.names])
        q = np.zeros(self.body.nq)
        q[:7] = [0, 0, 0, 0, 0, 0, 1] if q_root is None else np.asarray(q_root, float)
        pos = np.asarray(msg.position, float)
        if pos.shape != (len(msg.name),):
            raise InputShapeError(f"JointState.position: expected {len(msg.name)} values, got {pos.shape[0]}")
        q[self._idx_q] = pos[order]
        v = tau = None
        if len(msg.velocity) == len(msg.name):
            v = np.zeros(self.body.nv)
            v[self._idx_v] = np.asarray(msg.velocity, float)[order]
        if len(msg.effort) == len(msg.name):
            tau = np.zeros(len(self.names))
            tau[self._idx_tau] = np.asarray(msg.effort, float)[order]
        return q, v, tau
