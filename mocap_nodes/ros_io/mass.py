"""``MassEstimate`` -> ROS messages (the mass-cue wire format), and the node's inputs.

Per held object two messages with the same header (stamp = the keypoint/image stamp,
``frame_id`` = the world frame of the positions):

* ``<prefix>/<object>/inertia`` (geometry_msgs/InertiaStamped): ``inertia.m`` = estimated
  mass [kg] (posterior median), ``inertia.com`` = object position [m] in ``frame_id``; the
  inertia tensor is not estimated and is all zeros.
* ``<prefix>/<object>/estimate`` (sensor_msgs/PointCloud2, height 1, width 1, the fields
  below), the interval and class the standard message has no room for:

=============== ======= =====================================================================
name            type    meaning
=============== ======= =====================================================================
x, y, z         FLOAT32 object position [m] in ``frame_id`` (same as ``inertia.com``)
mass_kg         FLOAT32 posterior median [kg] (same as ``inertia.m``)
sigma_kg        FLOAT32 posterior standard deviation [kg]
lo_kg, hi_kg    FLOAT32 1-sigma interval (15.9 % / 84.1 % posterior quantiles) [kg]
p_light         FLOAT32 posterior probability of < 1 kg
p_medium        FLOAT32 posterior probability of 1-3 kg
p_heavy         FLOAT32 posterior probability of > 3 kg
mass_class      UINT8   0 light, 1 medium, 2 heavy (largest posterior probability)
hands           UINT8   bit 0 left hand holding, bit 1 right hand holding
cues            UINT8   cues that carried information: bit 0 static balance, bit 1 GRF
                        load, bit 2 kinematic prior, bit 3 dynamic (lift) balance
person          UINT32  the holder's REP-155 id, base-26 coded (``core.ids.encode_id``);
                        0xFFFFFFFF = unknown
=============== ======= =====================================================================

Nothing is published while no object is carried. :func:`estimate_from_msg` accepts exactly
these datatypes and finite floats, ``0 < mass_kg <=`` :data:`MAX_MASS_KG`, a ``mass_class``
0..2, ``hands`` 0..3, ``cues`` 0..15 and a valid ``person``; anything else raises
:class:`InputValueError` (a malformed estimate is dropped, never half-used).
"""
from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import InertiaStamped
from sensor_msgs.msg import PointCloud2

from ..core.errors import InputShapeError, InputValueError
from ..core.ids import decode_id, encode_id
from ..core.mass import MASS_CLASSES, MassEstimate
from .stamps import stamp_to_ns, stamped_header
from .pointcloud import array_to_pointcloud2, pointcloud2_to_array

ESTIMATE_FIELDS = ("x", "y", "z", "mass_kg", "sigma_kg", "lo_kg", "hi_kg", "p_light", "p_medium",
                   "p_heavy", "mass_class", "hands", "cues", "person")
ESTIMATE_DTYPE = np.dtype({
    "names": list(ESTIMATE_FIELDS),
    "formats": ["<f4"] * 10 + ["u1"] * 3 + ["<u4"],
    "offsets": [4 * i for i in range(10)] + [40, 41, 42, 44],
    "itemsize": 48,
})
NO_PERSON = 0xFFFFFFFF  #: ``person`` of an estimate whose holder is unknown
CUE_BITS = {"static_balance": 1, "grf_load": 2, "kinematic": 4, "dynamic_balance": 8}
#: largest ``mass_kg`` [kg] an estimate may carry: a hand-held object (the estimator's grid ends
#: at its ``max_mass_kg``, 40 kg by default, which mass_cue_node keeps <= this)
MAX_MASS_KG = 100.0


def mass_topics(prefix: str, object_name: str) -> tuple[str, str]:
    """(``<prefix>/<object>/inertia``, ``<prefix>/<object>/estimate``)."""
    base = f"{prefix.rstrip('/')}/{object_name}"
    return base + "/inertia", base + "/estimate"


def estimate_to_msgs(est: MassEstimate, stamp_ns: int, frame_id: str,
                     person_id: str = "") -> tuple[InertiaStamped, PointCloud2]:
    """The InertiaStamped and the 1-point estimate cloud of one estimate (held by
    ``person_id``, "" = unknown)."""
    header = stamped_header(stamp_ns, frame_id)
    pos = np.asarray(est.object_pos_world_m, float)
    if pos.shape != (3,):
        raise InputShapeError(f"object_pos_world_m: expected shape (3,), got {pos.shape}")
    inertia = InertiaStamped(header=header)
    inertia.inertia.m = float(est.mass_kg)
    inertia.inertia.com.x, inertia.inertia.com.y, inertia.inertia.com.z = (float(v) for v in pos)
    arr = np.zeros(1, ESTIMATE_DTYPE)
    arr["x"], arr["y"], arr["z"] = pos
    arr["mass_kg"], arr["sigma_kg"] = est.mass_kg, est.sigma_kg
    arr["lo_kg"], arr["hi_kg"] = est.interval_kg
    arr["p_light"], arr["p_medium"], arr["p_heavy"] = est.class_probabilities
    arr["mass_class"] = MASS_CLASSES.index(est.mass_class)
    h = np.asarray(est.hands_holding, bool)
    arr["hands"] = int(h[0]) | (int(h[1]) << 1)
    arr["cues"] = sum(bit for name, bit in CUE_BITS.items()
                      if name in est.cues and math.isfinite(est.cues[name].mass_kg))
    arr["person"] = encode_id(person_id) if person_id else NO_PERSON
    return inertia, array_to_pointcloud2(arr, header, is_dense=True)


def estimate_from_msg(msg: PointCloud2) -> dict:
    """Decode an estimate cloud: dict of the fields (floats/ints), ``mass_class`` as its
    name, ``hands`` as (left, right) bools, ``person`` as the holder's id ("" = unknown),
    ``stamp_ns`` and ``frame_id``."""
    arr = pointcloud2_to_array(msg, required=ESTIMATE_FIELDS).reshape(-1)
    if arr.shape != (1,):
        raise InputShapeError(f"mass estimate cloud: expected 1 point, got {arr.shape[0]}")
    wrong = [f"{k} {arr.dtype[k].name.upper()} (expected {ESTIMATE_DTYPE[k].name.upper()})"
             for k in ESTIMATE_FIELDS if arr.dtype[k].name != ESTIMATE_DTYPE[k].name]
    if wrong:
        raise InputValueError(f"mass estimate cloud: wrong field datatypes: {', '.join(wrong)}")
    r = arr[0]
    out = {k: float(r[k]) for k in ESTIMATE_FIELDS[:10]}
    bad = [k for k, v in out.items() if not math.isfinite(v)]
    if bad:
        raise InputValueError(f"mass estimate: expected finite values, got {', '.join(f'{k} {out[k]}' for k in bad)}")
    if not 0.0 < out["mass_kg"] <= MAX_MASS_KG:
        raise InputValueError(f"mass_kg: expected 0 < m <= {MAX_MASS_KG} kg, got {out['mass_kg']}")
    cls, hands, cues = int(r["mass_class"]), int(r["hands"]), int(r["cues"])
    for name, v, hi in (("mass_class", cls, len(MASS_CLASSES) - 1), ("hands", hands, 3),
                        ("cues", cues, sum(CUE_BITS.values()))):
        if v > hi:
            raise InputValueError(f"{name}: expected 0..{hi}, got {v}")
    out["mass_class"] = MASS_CLASSES[cls]
    out["hands"] = (bool(hands & 1), bool(hands & 2))
    out["cues"] = tuple(n for n, b in CUE_BITS.items() if cues & b)
    code = int(r["person"])
    out["person"] = "" if code == NO_PERSON else decode_id(code)
    out["stamp_ns"] = stamp_to_ns(msg.header.stamp)
    out["frame_id"] = msg.header.frame_id
    return out
