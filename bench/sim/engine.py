"""Forward simulation of a scenario in MuJoCo and recording of the ground truth at ``fps``."""
from __future__ import annotations

import hashlib
import json
import math
import os
import time
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from mocap_nodes.core.body_model import G, BodyModel, build_body
from mocap_nodes.core.errors import ParameterError
from mocap_nodes.core.mujoco_bridge import MujocoBridge

from .controller import WholeBodyController
from .references import BUILDERS, Reference
from .scenes import scene_json

GENERATOR_VERSION = "sim-0.3"
SUBJECTS = {"small": (1.60, 55.0), "large": (1.85, 90.0)}
PERSON_IDS = {"small": "simsm", "large": "simlg", "longlegs": "simll", "shortlegs": "simsl"}
#: Subjects with proportions other than de Leva's (``build_body(proportions=...)``), for the
#: ``bones`` benchmark only (not in SUBJECTS: the other benchmarks keep their records): leg
#: segments about +-7 % and the trunk, arms and widths the other way, roughly 1.5-2 standard
#: deviations of adult segment-to-stature ratios.
PROPORTION_SUBJECTS = {
    "longlegs": (1.75, 70.0, {"thigh": 1.07, "shank": 1.07, "trunk": 0.94, "upper_arm": 1.04,
                              "forearm": 1.04, "shoulder_width": 0.95, "hip_width": 0.94}),
    "shortlegs": (1.70, 75.0, {"thigh": 0.93, "shank": 0.93, "trunk": 1.06, "upper_arm": 0.96,
                               "forearm": 0.96, "shoulder_width": 1.06, "hip_width": 1.07}),
}
DEFAULT_DURATION_S = {"stand_sway": 10.0, "squat": 9.0}
SIM_DT_TARGET = 0.002   # [s]; the actual step divides 1/fps exactly
PREROLL_S = 0.5         # settling on the floor before t = 0 (not recorded)
CONTACT_THRESHOLD_N = 1.0
ROLL_FRICTION_PER_HEIGHT = 0.018  # floor rolling friction [m] per stature [m] (~sole half-width)
SPIN_FRICTION_PER_HEIGHT = 0.012  # floor torsional friction [m] per stature [m] (~sole patch)
CONTACT_POINTS = ("l_heel", "l_forefoot", "r_heel", "r_forefoot")
ASSIST_LIMIT_BW_PCT = 3.0
MAX_ROOT_DEVIATION_M = 0.15
MAX_OBJECT_MASS_KG = 20.0  # lift_and_hold_<m>kg: any object mass up to this [kg]


def build_model(body: BodyModel, ref: Reference, dt: float) -> mujoco.MjModel:
    """MJCF of body + scene + object (with weld constraints hand<->object, inactive)."""
    extra = "".join(p.mjcf() for p in ref.prims)
    if ref.obj is not None:
        extra += ref.obj.mjcf()
    xml = body.mjcf(extra_worldbody=extra, timestep=dt, armature=0.01)
    root = ET.fromstring(xml)
    opt = root.find("option")
    opt.set("jacobian", "dense")
    if ref.floor_patch:
        # optional (per scenario): floor contacts with torsional and rolling friction, so the
        # two centre-line contact spheres per foot act like a sole patch of half-width
        # ROLL_FRICTION_PER_HEIGHT * stature (see docs/sim.md); elliptic cones so that the
        # spin/rolling torques do not share the tangential force's L1 budget
        for geom in root.iter("geom"):
            if geom.get("name") == "floor":
                geom.set("condim", "6")
                geom.set("friction", f"1 {SPIN_FRICTION_PER_HEIGHT * body.params.height_m:.6g} "
                                     f"{ROLL_FRICTION_PER_HEIGHT * body.params.height_m:.6g}")
        opt.set("cone", "elliptic")
    excl = [(p.name, body.name(link)) for p in ref.prims for link in p.no_contact_with]
    if excl:
        contact = ET.SubElement(root, "contact")
        for b1, b2 in excl:
            ET.SubElement(contact, "exclude", body1=b1, body2=b2)
    if ref.obj is not None:
        eq = ET.SubElement(root, "equality")
        for s in "lr":
            ET.SubElement(eq, "weld", name=f"weld_{s}", body1=body.name(f"{s}_hand"), body2=ref.obj.name,
                          active="false", solref="0.01 1")
            ET.SubElement(eq, "connect", name=f"connect_{s}", body1=body.name(f"{s}_hand"),
                          body2=ref.obj.name, anchor="0 0 0", active="false", solref="0.01 1")
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


class _RefSampler:
    """Reference (qpos, qvel, qacc) in MuJoCo coordinates at any time (linear interpolation)."""

    def __init__(self, m: mujoco.MjModel, bridge: MujocoBridge, ref: Reference, qpos_base: np.ndarray):
        N, dt = len(ref.q), ref.dt
        self.dt, self.N = dt, N
        self.qpos = np.array([bridge.q_to_qpos(q, qpos_base.copy()) for q in ref.q])
        v = np.zeros((N, m.nv))
        tmp = np.zeros(m.nv)
        for i in range(N):
            a, b = max(i - 1, 0), min(i + 1, N - 1)
            mujoco.mj_differentiatePos(m, tmp, (b - a) * dt, self.qpos[a], self.qpos[b])
            v[i] = tmp
        acc = np.gradient(v, dt, axis=0)
        self.qvel, self.qacc = v, acc
        self.quat_adr = [int(m.jnt_qposadr[j]) + 3 for j in range(m.njnt)
                         if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]

    def __call__(self, t: float):
        x = min(max(t / self.dt, 0.0), self.N - 1.0)
        i = min(int(x), self.N - 2)
        a = x - i
        qp = (1 - a) * self.qpos[i] + a * self.qpos[i + 1]
        for k in self.quat_adr:
            qp[k:k + 4] /= np.linalg.norm(qp[k:k + 4])
        return qp, (1 - a) * self.qvel[i] + a * self.qvel[i + 1], (1 - a) * self.qacc[i] + a * self.qacc[i + 1]


def simulate(body: BodyModel, ref: Reference, fps: float, scenario: str, subject: str, seed: int) -> dict:
    """Run the controller on ``ref`` in MuJoCo and record the ground truth (see ``bench.sim``)."""
    steps_per_frame = max(1, int(round(1.0 / (fps * SIM_DT_TARGET))))
    dt = 1.0 / (fps * steps_per_frame)
    m = build_model(body, ref, dt)
    d = mujoco.MjData(m)
    bridge = MujocoBridge(body, m)
    root_name = body.name(body.root_link)
    root_bid = m.body(root_name).id
    body_dofs = np.concatenate([np.arange(bridge.mj_root_qvel, bridge.mj_root_qvel + 6), bridge._mj_v])
    body_geoms = np.nonzero(m.body_rootid[m.geom_bodyid] == root_bid)[0]
    mass = body.total_mass
    ctrl = WholeBodyController(m, root_name, body_dofs, body_geoms, mass, ref.gains)
    palm_local = np.array([0.0, 0.0, -0.55 * body.segment_length["l_hand"]])  # as PoseIK
    if ref.obj is not None:
        ctrl.set_object(ref.obj.name, palm_local)
    hand_bids = [m.body(body.name(f"{s}_hand")).id for s in "lr"]
    qpos_base = d.qpos.copy()  # object at its initial pose
    sampler = _RefSampler(m, bridge, ref, qpos_base)

    # geom -> contact point index (spheres); foot boxes go to the nearer point of their foot
    point_of_geom = {m.geom(body.name(f"{c}_sphere")).id: i for i, c in enumerate(CONTACT_POINTS)}
    foot_box = {m.geom(body.name(f"{s}_foot_geom0")).id: (2 * k, 2 * k + 1) for k, s in enumerate("lr")}
    site_ids = np.array([m.site(n).id for n in body.landmark_frame_names])
    cpt_site = np.array([m.site(n).id for n in body.contact_frame_names])
    obj_bid = m.body(ref.obj.name).id if ref.obj is not None else -1
    if ref.grasp is not None:
        eq_ids = {s: m.equality(f"{ref.grasp.kind}_{s}").id for s in "lr"}

    n_frames = int(math.floor(ref.duration_s * fps + 1e-9)) + 1
    rec = {k: [] for k in ("q", "v", "landmarks_world", "contact_labels", "contact_force_world",
                           "contact_torque_world",
                           "foot_force_world", "tau", "assist", "com_world", "object_pos_world",
                           "object_quat_wxyz", "held", "hands_holding", "scene_contact_force_world",
                           "root_dev")}
    d.qpos[:] = sampler(0.0)[0]
    mujoco.mj_forward(m, d)
    n_pre = int(round(PREROLL_S / dt))
    n_total = n_pre + (n_frames - 1) * steps_per_frame + 1
    fc = np.zeros(6)
    holding = np.zeros(2, bool)
    t_wall = time.perf_counter()
    failure = ""
    for k in range(n_total):
        t = (k - n_pre) * dt
        # grasp events (weld switched on with the current relative pose)
        if ref.grasp is not None:
            want = ref.grasp.t_on <= t < ref.grasp.t_off
            for j, s in enumerate("lr"):
                on = want and s in ref.grasp.hands
                if on != holding[j]:
                    if on:
                        _attach(m, d, ref.grasp.kind, eq_ids[s], m.body(body.name(f"{s}_hand")).id, obj_bid,
                                palm_local)
                    d.eq_active[eq_ids[s]] = int(on)
                    holding[j] = on
        mujoco.mj_step1(m, d)
        record = k >= n_pre and (k - n_pre) % steps_per_frame == 0
        qp_ref, qv_ref, qa_ref = sampler(max(t, 0.0))
        if record:
            q = bridge.qpos_to_q(d.qpos)
            rec["q"].append(q)
            rec["v"].append(bridge.qvel_to_v(q, d.qvel))
            rec["landmarks_world"].append(d.site_xpos[site_ids].copy())
            rec["com_world"].append(d.subtree_com[root_bid].copy())
            if obj_bid >= 0:
                rec["object_pos_world"].append(d.xpos[obj_bid].copy())
                rec["object_quat_wxyz"].append(d.xquat[obj_bid].copy())
            rec["held"].append(bool(holding.any()))
            rec["hands_holding"].append(holding.copy())
            rec["root_dev"].append(d.qpos[bridge.mj_root_qpos:bridge.mj_root_qpos + 3] - qp_ref[
                bridge.mj_root_qpos:bridge.mj_root_qpos + 3])
        load = 0.0
        if ref.object_load is not None:
            load = float(np.interp(max(t, 0.0), np.arange(len(ref.object_load)) * ref.dt, ref.object_load))
        out = ctrl.compute(d, qp_ref, qv_ref, qa_ref, tuple(hand_bids[j] for j in range(2) if holding[j]), load,
                           rigid=ref.grasp is None or ref.grasp.kind == "weld")
        d.qfrc_applied[:] = 0.0
        d.qfrc_applied[body_dofs] = out.qfrc_body
        mujoco.mj_step2(m, d)
        if record:
            pf = np.zeros((4, 3)); pt = np.zeros((4, 3)); pn = np.zeros(4); other = np.zeros(3)
            cpos = d.site_xpos[cpt_site]
            for i in range(d.ncon):
                c = d.contact[i]
                b1, b2 = ctrl.is_body_geom[c.geom1], ctrl.is_body_geom[c.geom2]
                if b1 == b2:
                    continue
                mujoco.mj_contactForce(m, d, i, fc)
                f_world = c.frame.reshape(3, 3).T @ fc[:3]  # force of geom1 on geom2
                t_world = c.frame.reshape(3, 3).T @ fc[3:6] if c.dim > 3 else np.zeros(3)
                g_body = c.geom2 if b2 else c.geom1
                f_body = f_world if b2 else -f_world
                t_body = t_world if b2 else -t_world
                if g_body in point_of_geom:
                    idx = point_of_geom[g_body]
                elif g_body in foot_box:
                    a, b = foot_box[g_body]
                    idx = a if np.linalg.norm(c.pos - cpos[a]) <= np.linalg.norm(c.pos - cpos[b]) else b
                else:
                    other += f_body
                    continue
                pf[idx] += f_body
                pt[idx] += t_body
                pn[idx] += fc[0]
            rec["contact_force_world"].append(pf)
            rec["contact_torque_world"].append(pt)
            rec["contact_labels"].append(pn > CONTACT_THRESHOLD_N)
            rec["foot_force_world"].append(np.stack([pf[0] + pf[1], pf[2] + pf[3]]))
            rec["scene_contact_force_world"].append(other)
            tau = np.zeros(body.nv)
            tau[bridge._pin_v] = d.qfrc_applied[bridge._mj_v]
            tau[0:3], tau[3:6] = out.assist_force_world, out.assist_torque_world
            rec["tau"].append(tau)
        if not np.all(np.isfinite(d.qpos)):
            failure = f"simulation diverged at t = {t:.2f} s"
            break
    wall = time.perf_counter() - t_wall
    T = len(rec["q"])
    arr = {k: np.asarray(v) for k, v in rec.items() if k not in ("object_pos_world", "object_quat_wxyz")}
    for k in ("contact_force_world", "contact_torque_world", "foot_force_world", "tau",
              "scene_contact_force_world", "contact_labels"):
        arr[k] = arr[k][:T]
    assist_pct = np.linalg.norm(arr["tau"][:, 0:3], axis=1) / (mass * G) * 100.0
    root_dev = np.linalg.norm(arr.pop("root_dev"), axis=1)
    if obj_bid >= 0:
        obj_pos, obj_quat = np.asarray(rec["object_pos_world"]), np.asarray(rec["object_quat_wxyz"])
    else:
        obj_pos, obj_quat = np.full((T, 3), np.nan), np.full((T, 4), np.nan)
    mean_assist = float(np.mean(assist_pct)) if T else float("nan")
    reasons = []
    if failure:
        reasons.append(failure)
    if T < n_frames:
        reasons.append(f"only {T} of {n_frames} frames")
    if not (mean_assist < ASSIST_LIMIT_BW_PCT):
        reasons.append(f"root assist {mean_assist:.2f} % BW >= {ASSIST_LIMIT_BW_PCT} %")
    if T and np.max(root_dev) > MAX_ROOT_DEVIATION_M:
        reasons.append(f"root left the plan by {np.max(root_dev):.3f} m (fall / lost balance)")
    if T and np.any(np.linalg.norm(arr["scene_contact_force_world"], axis=1) > 5.0) and not ref.prims:
        reasons.append("a body part other than the feet touched the floor")
    consistent = not reasons
    extra = []
    if T and np.any(assist_pct > 0):
        clip = 100.0 * ref.gains.assist_max_bw
        extra.append(f"root assist used: mean {mean_assist:.2f} % BW, max {assist_pct.max():.2f} % BW, "
                     f"at its {clip:.1f} % clip in {100.0 * np.mean(assist_pct > clip - 1e-6):.0f} % of frames "
                     f"(GRF ground truth includes its effect)")
    if T:
        extra.append(f"max root deviation from the plan {np.max(root_dev):.3f} m")
    notes = "; ".join([ref.notes] + extra + (["NOT CONSISTENT: " + ", ".join(reasons)] if reasons else []))
    return {
        "fps": float(fps), "t_s": np.arange(T) / fps, "height_m": body.params.height_m,
        "mass_kg": mass, "person_id": body.params.person_id, "scenario": scenario,
        "subject": subject, "seed": int(seed), "q": arr["q"], "v": arr["v"],
        "landmarks_world": arr["landmarks_world"], "contact_labels": arr["contact_labels"].astype(bool),
        "contact_force_world": arr["contact_force_world"], "foot_force_world": arr["foot_force_world"],
        "contact_torque_world": arr["contact_torque_world"],
        "tau": arr["tau"], "root_assist_bw_pct": assist_pct, "root_residual_bw_pct": mean_assist,
        "com_world": arr["com_world"],
        "object_mass_kg": float(ref.obj.mass_kg) if ref.obj is not None else float("nan"),
        "object_pos_world": obj_pos, "object_quat_wxyz": obj_quat,
        "held": arr["held"].astype(bool), "hands_holding": arr["hands_holding"].astype(bool).reshape(T, 2),
        "scene": scene_json(ref.prims), "consistent": bool(consistent), "notes": notes,
        "phases": json.dumps({k: round(float(v), 4) for k, v in ref.phases.items()}),
        "scene_contact_force_world": arr["scene_contact_force_world"],
        "root_plan_deviation_m": root_dev, "sim_dt_s": dt, "sim_wall_s": wall,
        "generator_version": GENERATOR_VERSION,
    }


def _attach(m, d, kind: str, eq_id: int, hand_bid: int, obj_bid: int, palm_local: np.ndarray) -> None:
    """Set the equality data from the current poses so switching the constraint on is smooth.

    weld: the object's current pose in the hand frame (eq_data = anchor (3), relpose pos (3),
    relpose quat (4), torquescale); connect: a ball joint at the palm point (anchor in the
    hand frame, and the same point in the object frame)."""
    R_h = d.xmat[hand_bid].reshape(3, 3)
    R_o = d.xmat[obj_bid].reshape(3, 3)
    if kind == "weld":
        q_hand_inv = np.zeros(4); mujoco.mju_negQuat(q_hand_inv, d.xquat[hand_bid])
        q_rel = np.zeros(4); mujoco.mju_mulQuat(q_rel, q_hand_inv, d.xquat[obj_bid])
        m.eq_data[eq_id, 0:3] = 0.0
        m.eq_data[eq_id, 3:6] = R_h.T @ (d.xpos[obj_bid] - d.xpos[hand_bid])
        m.eq_data[eq_id, 6:10] = q_rel
        m.eq_data[eq_id, 10] = 1.0
    else:
        p_palm = d.xpos[hand_bid] + R_h @ palm_local
        m.eq_data[eq_id, 0:3] = palm_local
        m.eq_data[eq_id, 3:6] = R_o.T @ (p_palm - d.xpos[obj_bid])


def generate(scenario: str, subject: str = "small", seed: int = 0, duration_s: float | None = None,
             fps: float = 30.0) -> dict:
    """Simulate ``scenario`` for ``subject`` and return the ground-truth record.

    ``scenario``: one of ``SCENARIOS`` or ``lift_and_hold_<m>kg`` for any object mass
    0 < m <= 20 kg (:func:`lift_and_hold_scenario`; same plan, controller and physics).

    ``duration_s=None`` uses the scenario's natural length (its plan); a shorter duration
    truncates the plan. Arrays have T frames at ``fps`` (frame k at t = k / fps, after a 0.5 s
    settling pre-roll that is not recorded). World frame: z up, floor z = 0.

    Keys: ``fps``, ``t_s`` (T,), ``height_m``, ``mass_kg`` (model total mass), ``person_id``,
    ``scenario``, ``subject``, ``seed``; ``q`` (T, 42) / ``v`` (T, 41) pinocchio convention;
    ``landmarks_world`` (T, 33, 3) [m] (MuJoCo sites = BlazePose landmarks); ``contact_labels``
    (T, 4) bool [l_heel, l_forefoot, r_heel, r_forefoot] (MuJoCo normal force > 1 N; sole-box
    contacts count for the nearer point); ``contact_force_world`` (T, 4, 3) [N] and
    ``contact_torque_world`` (T, 4, 3) [N m] (rolling/spin torques, zero unless the scenario
    uses the floor patch, i.e. walk) on the body per point; ``foot_force_world`` (T, 2, 3) [N]
    (left, right); ``scene_contact_force_world`` (T, 3) [N] (every other body-scene contact,
    e.g. the seat); ``tau`` (T, 41) [N, N m]: entries 0:3 / 3:6 = root assist force / torque
    actually applied (world frame, torque about the root origin), 6: = joint torques applied
    (pinocchio joint order); ``root_assist_bw_pct`` (T,) and ``root_residual_bw_pct`` (mean)
    [% body weight]; ``com_world`` (T, 3) [m] (person only); ``object_mass_kg`` (NaN if none),
    ``object_pos_world`` (T, 3) [m], ``object_quat_wxyz`` (T, 4) (NaN if none); ``held`` (T,),
    ``hands_holding`` (T, 2) [left, right] bool; ``scene`` (JSON list of primitives, floor
    first); ``phases`` (JSON: phase name -> start time [s]); ``consistent`` (bool), ``notes``;
    diagnostics ``root_plan_deviation_m`` (T,), ``sim_dt_s``, ``sim_wall_s``,
    ``generator_version``.
    """
    from . import SCENARIOS
    if scenario not in SCENARIOS and _lift_mass(scenario) is None:
        raise ParameterError(f"scenario: expected one of {SCENARIOS} or lift_and_hold_<m>kg "
                             f"(0 < m <= {MAX_OBJECT_MASS_KG:g}), got {scenario!r}")
    if subject not in SUBJECTS and subject not in PROPORTION_SUBJECTS:
        raise ParameterError(f"subject: expected one of {tuple(SUBJECTS) + tuple(PROPORTION_SUBJECTS)}, "
                             f"got {subject!r}")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and 1.0 <= fps <= 500.0):
        raise ParameterError(f"fps: expected a number in [1, 500], got {fps!r}")
    if duration_s is None:
        duration_s = DEFAULT_DURATION_S.get(_family(scenario))  # None: the plan's own length
    if duration_s is not None and not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s)
                                       and 0.5 <= duration_s <= 60.0):
        raise ParameterError(f"duration_s: expected a number in [0.5, 60] s or None, got {duration_s!r}")
    h, mkg, proportions = SUBJECTS[subject] + (None,) if subject in SUBJECTS else PROPORTION_SUBJECTS[subject]
    body = build_body(h, mkg, PERSON_IDS[subject], proportions)
    rng = np.random.default_rng(_seed_of(scenario, subject, seed))
    ref = BUILDERS[_family(scenario)](body, rng, None if duration_s is None else float(duration_s),
                                      **_variant_kwargs(scenario))
    return simulate(body, ref, float(fps), scenario, subject, seed)


def lift_and_hold_scenario(mass_kg: float) -> str:
    """Scenario name of a ``lift_and_hold`` with an object of any ``mass_kg`` (0 < m <=
    :data:`MAX_OBJECT_MASS_KG`), e.g. ``lift_and_hold_0.5kg``; :func:`generate` accepts it
    like the listed ones (the listed masses give the same name, hence the same records)."""
    m = float(mass_kg)
    if not (math.isfinite(m) and 0.0 < m <= MAX_OBJECT_MASS_KG):
        raise ParameterError(f"mass_kg: expected a number in (0, {MAX_OBJECT_MASS_KG:g}] kg, got {mass_kg!r}")
    return f"lift_and_hold_{m:g}kg"


def _lift_mass(scenario: str):
    """Object mass [kg] of a ``lift_and_hold_<m>kg`` name (``p`` allowed for the decimal
    point), None for any other name or an out-of-range mass."""
    if not (isinstance(scenario, str) and scenario.startswith("lift_and_hold_") and scenario.endswith("kg")):
        return None
    try:
        m = float(scenario[len("lift_and_hold_"):-2].replace("p", "."))
    except ValueError:
        return None
    return m if math.isfinite(m) and 0.0 < m <= MAX_OBJECT_MASS_KG else None


def _family(scenario: str) -> str:
    return "lift_and_hold" if scenario.startswith("lift_and_hold") else scenario


def _variant_kwargs(scenario: str) -> dict:
    if scenario.startswith("lift_and_hold_"):
        return {"object_mass_kg": float(scenario[len("lift_and_hold_"):].replace("kg", "").replace("p", "."))}
    return {}


def _seed_of(scenario: str, subject: str, seed: int) -> int:
    h = hashlib.sha256(f"{scenario}|{subject}|{int(seed)}".encode()).digest()
    return int.from_bytes(h[:8], "little")


def cache_key(scenario: str, subject: str, seed: int, duration_s, fps: float) -> str:
    return json.dumps([GENERATOR_VERSION, scenario, subject, int(seed), duration_s, float(fps)])


def output_path(scenario: str, subject: str, seed: int, out_dir: str = "bench/data/scenarios") -> str:
    """``<out_dir>/<scenario>__<subject>__s<seed>.npz``."""
    return os.path.join(out_dir, f"{scenario}__{subject}__s{int(seed)}.npz")


def generate_to_file(scenario: str, subject: str = "small", seed: int = 0, duration_s: float | None = None,
                     fps: float = 30.0, out_dir: str = "bench/data/scenarios") -> str:
    """Generate (or reuse the cached) record as ``<out_dir>/<scenario>__<subject>__s<seed>.npz``.

    The cache is valid when the stored key (generator version, arguments) matches."""
    os.makedirs(out_dir, exist_ok=True)
    path = output_path(scenario, subject, seed, out_dir)
    key = cache_key(scenario, subject, seed, duration_s, fps)
    if os.path.exists(path):
        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["cache_key"]) == key:
                    return path
        except (OSError, KeyError, ValueError):
            pass
    rec = generate(scenario, subject, seed, duration_s, fps)
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, cache_key=np.array(key), **{k: np.asarray(v) for k, v in rec.items()})
    os.replace(tmp, path)
    return path


def load(path: str) -> dict:
    """Load a record written by :func:`generate_to_file` (scalars back to Python types)."""
    with np.load(path, allow_pickle=False) as z:
        out = {}
        for k in z.files:
            a = z[k]
            out[k] = a.item() if a.ndim == 0 else a
    return out
