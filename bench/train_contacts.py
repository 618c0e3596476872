"""Training recipe of the learned contact / motion-state CNN (issue 6), and its data.

``python -m bench.train_contacts [--out mocap_nodes/data/contact_cnn.onnx] [--sim-seeds 3]
[--kinematic-seeds 8] [--quick]`` (the defaults shown; they made the packaged model)

Data (all synthetic, from the benchmark's generators; nothing from the evaluation split):

* MuJoCo records of **every** benchmark scenario (``bench.sim.SCENARIOS``: stand_sway, squat,
  walk, jump, sit_on_box, lift_and_hold_{0.2,2,5,10}kg) x subjects ``small`` / ``large`` x
  sim seeds ``1..--sim-seeds`` (seed 0 is the physics / scenarios benchmarks' seed, 1000+
  the contacts benchmark's), natural scenario lengths, cached in ``bench/data/scenarios``.
  The sim seed draws the motion parameters (sway amplitude/frequency, squat depth/period,
  step length/turn/timing, jump depth/height, ...; ``bench/sim/references.py``), so
  different seeds are different motions.
* Augmentation (``--kinematic-seeds N``, default 8; 0 = off): the *kinematic*
  families ``walk``, ``march``, ``jump``, ``heel_toe``, ``one_leg`` built here with the
  benchmark's inverse kinematics (``bench.sim.ik.PoseIK``) from procedural footstep plans
  (toe-off about the forefoot, swing, heel strike about the heel; jumps land forefoot
  first), recorded with ``bench.monocular.kinematic_record`` (pinocchio FK), no dynamics;
  ``sidestep`` is never trained. They were the bulk of the data before ``bench.sim`` had
  locomotion; with/without is measured in ``docs/contacts.md``.
* Views: ``bench.monocular.MonocularErrorModel`` (default parameters) through pinhole cameras.
* Labels: the dissertation's rule (Sec. 3.4.2, :func:`mocap_nodes.core.contacts.label_sequence`)
  on the ground-truth sole contact frames (pinocchio FK of the record's ``q``) and the root.
  For the MuJoCo records the agreement of the rule labels with MuJoCo's force-based
  ``contact_labels`` is stored per scenario in the model JSON (``rule_vs_mujoco``).

Split (documented in ``docs/contacts.md`` and the model's JSON):

* train: sim seeds 1..n (both subjects, every scenario); kinematic augmentation seeds
  0..m-1, heights U(1.50, 1.95) m except within 1 cm of 1.60 / 1.85; cameras at random
  azimuths in [-180, 180] deg except within 10 deg of 0 and +-45 deg (the evaluation rig's
  placements ``frontal`` / ``oblique45``), height U(0.7, 2.0) m, distance U(2.5, 6) m
  (moved back until the person fits), HFOV U(50, 75) deg; error-model seeds 10 000-19 999.
* evaluation (``bench/contacts.py``): sim seeds 1000+, the rig cameras ``frontal`` (0 deg)
  and ``oblique45`` at 1.3 m, error-model seeds 20 000+; plus the kinematic families at
  seeds 1000+ (heights 1.60 / 1.85 m), including the never-trained ``sidestep``.

Deterministic: the same seed gives the same data and weights (numpy only, one thread of
BLAS recommended: ``OMP_NUM_THREADS=1``).
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")        # tiny matrices: threads only contend
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import transforms3d
from scipy.ndimage import gaussian_filter1d

from mocap_nodes.core.body_model import BodyModel, build_body
from mocap_nodes.core.camera import look_at
from mocap_nodes.core.contact_cnn import OUTPUT_NAMES, TrainConfig, train
from mocap_nodes.core.contacts import DEFAULT_MODEL, WINDOW, ContactRule, label_sequence, sequence_features

REPO = Path(__file__).resolve().parents[1]
FPS = 30.0
KINEMATIC_FAMILIES = ("walk", "march", "jump", "heel_toe", "one_leg", "sidestep")
#: The MuJoCo benchmark scenarios (``bench.sim.SCENARIOS``; kept literal so importing this
#: module does not import MuJoCo; :func:`build_dataset` checks they agree).
SIM_FAMILIES = ("stand_sway", "squat", "walk", "jump", "sit_on_box", "lift_and_hold_0.2kg", "lift_and_hold_2kg",
                "lift_and_hold_5kg", "lift_and_hold_10kg")
SIM_SUBJECTS = ("small", "large")
HELD_OUT_FAMILIES = ("sidestep",)
AUG_FAMILIES = tuple(f for f in KINEMATIC_FAMILIES if f not in HELD_OUT_FAMILIES)
EVAL_SUBJECTS = {"small": 1.60, "large": 1.85}
EVAL_SEED0 = 1000
#: Sim seeds the physics / scenarios benchmarks use (never trained on).
BENCH_SIM_SEEDS = (0,)
#: Training cameras keep this far [deg] from the evaluation rig's azimuths (0, +-45).
CAMERA_EXCLUSION_DEG = 10.0
EVAL_AZIMUTHS_DEG = (0.0, 45.0, -45.0)
RULE = ContactRule()


def _smooth(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


def _rz(a):
    return transforms3d.euler.euler2mat(0.0, 0.0, a, "sxyz")


def _ry(a):
    return transforms3d.euler.euler2mat(0.0, a, 0.0, "sxyz")


# ----------------------------------------------------------------------------- foot plans
class FootPlan:
    """One foot's sole trajectory: heel contact point (x, y, z), yaw, pitch as a function of t.

    A sequence of key sole poses (heel x, y, yaw, flat on the floor) and moves between them.
    Pitch > 0 lifts the heel (rotation about the forefoot), < 0 lifts the toes (about the heel).
    """

    def __init__(self, heel_xy, yaw, foot_len):
        self.L = foot_len
        self.pose = (np.asarray(heel_xy, float), float(yaw))
        self.start = self.pose
        self.moves = []   # (t0, t1, kind, params)

    def step(self, t0, t1, to_xy, to_yaw, clearance, pitch_off, pitch_land):
        self.moves.append((t0, t1, "step", dict(a=self.pose, b=(np.asarray(to_xy, float), float(to_yaw)),
                                                 c=clearance, off=pitch_off, land=pitch_land)))
        self.pose = (np.asarray(to_xy, float), float(to_yaw))

    def pivot(self, t0, t1, pitch, hold_frac=0.5):
        """Rise to ``pitch`` (heel raise > 0 / toe raise < 0), hold, go back (a bump)."""
        self.moves.append((t0, t1, "pivot", dict(a=self.pose, pitch=pitch, hold=hold_frac)))

    def _fore(self, heel, yaw, pitch):
        return heel + _rz(yaw) @ _ry(pitch) @ np.array([self.L, 0.0, 0.0])

    def _about_fore(self, fore, yaw, pitch):
        return fore - _rz(yaw) @ _ry(pitch) @ np.array([self.L, 0.0, 0.0])

    def at(self, t):
        """(heel (3,), yaw, pitch) at time t; flat on the floor between moves."""
        pose = self.start
        for t0, t1, kind, p in self.moves:
            if t < t0:
                break
            if t < t1:
                return self._move(kind, p, (t - t0) / (t1 - t0))
            pose = p.get("b", p["a"])
        return np.r_[pose[0], 0.0], pose[1], 0.0

    def _move(self, kind, p, u):
        (xa, ya_), (xb, yb_) = p["a"], p.get("b", p["a"])
        ha = np.r_[xa, 0.0]
        if kind == "pivot":
            hold = p["hold"]
            r = (1 - hold) / 2
            s = _smooth(u / r) if u < r else (1.0 if u < 1 - r else _smooth((1 - u) / r))
            pitch = p["pitch"] * s
            if pitch >= 0:
                return self._about_fore(self._fore(ha, ya_, 0.0), ya_, pitch), ya_, pitch
            return ha, ya_, pitch
        hb = np.r_[xb, 0.0]
        a = 0.25 if p["off"] > 0 else 0.0
        b = 0.2 if p["land"] != 0 else 0.0
        fore_a = self._fore(ha, ya_, 0.0)
        h1 = self._about_fore(fore_a, ya_, p["off"])              # heel after toe-off
        if p["land"] < 0:
            h2 = hb                                               # heel strike: heel on B
        else:
            h2 = self._about_fore(self._fore(hb, yb_, 0.0), yb_, p["land"])  # forefoot landing
        if u < a:
            pitch = p["off"] * _smooth(u / a)
            return self._about_fore(fore_a, ya_, pitch), ya_, pitch
        if u > 1 - b:
            w = 1 - _smooth((u - (1 - b)) / b)
            pitch = p["land"] * w
            if p["land"] < 0:
                return hb, yb_, pitch
            return self._about_fore(self._fore(hb, yb_, 0.0), yb_, pitch), yb_, pitch
        w = _smooth((u - a) / max(1 - a - b, 1e-9))
        heel = (1 - w) * h1 + w * h2
        heel[2] += p["c"] * math.sin(math.pi * w)
        pitch = (1 - w) * p["off"] + w * p["land"]
        yaw = (1 - w) * ya_ + w * yb_
        return heel, yaw, pitch


class KinematicPlanner:
    """Builds q(t) for a subject from two foot plans, a root height profile and arm motion."""

    def __init__(self, body: BodyModel):
        from bench.sim.ik import PoseIK
        self.body, self.ik = body, PoseIK(body)
        m, d = self.ik.model, self.ik.data
        q0 = body.neutral_q()
        pin.framesForwardKinematics(m, d, q0)
        self.k = body.params.height_m / 1.70
        self.heel0 = {s: d.oMf[m.getFrameId(body.name(f"{s}_heel"))].translation.copy() for s in "lr"}
        fore0 = d.oMf[m.getFrameId(body.name("l_forefoot"))].translation
        self.foot_len = float(fore0[0] - self.heel0["l"][0])
        # foot link pose in the sole frame (origin heel contact point, axes of the world at neutral)
        self.F_sole = {s: pin.SE3(np.eye(3), self.heel0[s]).inverse() * self.ik.foot_placement(q0, s) for s in "lr"}
        ankle = d.oMf[m.getFrameId(body.landmark_frame_names[27])].translation
        self.ankle_in_sole = ankle - self.heel0["l"]
        self.z_stand = body.pelvis_height_m - 0.012 * self.k
        self.q_start = q0.copy()
        for s in "lr":
            for h, a in (("hip_flexion", 8.0), ("knee_flexion", 16.0), ("ankle_flexion", 8.0)):
                self.q_start[int(m.idx_qs[m.getJointId(body.name(f'{s}_{h}'))])] = math.radians(a)

    def plans(self, yaw0=0.0):
        L = self.foot_len
        return {s: FootPlan(self.heel0[s][:2], yaw0, L) for s in "lr"}

    def solve(self, plans, duration_s, crouch=lambda t: 0.0, arms=None, rng=None, fps=FPS):
        from bench.sim.ik import IKTargets
        times = np.arange(int(round(duration_s * fps))) / fps
        feet = {s: [plans[s].at(t) for t in times] for s in "lr"}
        ankles = {s: np.array([h + _rz(y) @ _ry(p) @ self.ankle_in_sole for h, y, p in feet[s]]) for s in "lr"}
        # root: above the mean ankle position (smoothed), height from the lowest ankle lift
        mid = gaussian_filter1d(0.5 * (ankles["l"][:, :2] + ankles["r"][:, :2]), 0.35 * fps, axis=0, mode="nearest")
        lift = np.minimum(ankles["l"][:, 2], ankles["r"][:, 2]) - self.ankle_in_sole[2]
        spread = np.linalg.norm(ankles["l"][:, :2] - ankles["r"][:, :2], axis=1)
        dip = np.clip(spread - 0.25 * self.k, 0.0, None) * 0.25      # lower the hips in long strides
        yaw = np.array([0.5 * (feet["l"][i][1] + feet["r"][i][1]) for i in range(len(times))])
        zc = np.array([crouch(t) for t in times])
        z = gaussian_filter1d(self.z_stand + lift - dip - zc, 0.05 * fps, mode="nearest")
        out = np.zeros((len(times), self.body.nq))
        q = self.q_start.copy()
        for i, t in enumerate(times):
            tg = IKTargets(feet={s: pin.SE3(_rz(feet[s][i][1]) @ _ry(feet[s][i][2]), feet[s][i][0]) * self.F_sole[s]
                                 for s in "lr"},
                           root_pos=np.r_[mid[i], z[i]], root_pos_mask=(True, True, True), root_rot=_rz(yaw[i]),
                           posture=arms(t) if arms else {}, w_root_pos=10.0)
            q = self.ik.solve(q, tg, iters=40 if i == 0 else 6)
            out[i] = q
        return out


def _arms(rng, amp_deg=(5, 60)):
    """Random slow arm motion (posture targets, hinge base name -> angle [rad])."""
    a = {j: math.radians(rng.uniform(*amp_deg)) for j in ("l_shoulder_flexion", "r_shoulder_flexion")}
    f = rng.uniform(0.2, 1.0, 2)
    ph = rng.uniform(0, 2 * np.pi, 2)
    el = math.radians(rng.uniform(10, 60))
    return lambda t: {"l_shoulder_flexion": a["l_shoulder_flexion"] * math.sin(2 * np.pi * f[0] * t + ph[0]),
                      "r_shoulder_flexion": a["r_shoulder_flexion"] * math.sin(2 * np.pi * f[1] * t + ph[1]),
                      "l_elbow_flexion": el, "r_elbow_flexion": el,
                      "l_shoulder_abduction": math.radians(8), "r_shoulder_abduction": math.radians(8)}


def kinematic_q(family: str, body: BodyModel, rng: np.random.Generator) -> np.ndarray:
    """Procedural trajectory (T, 42) of a kinematic family (starts and ends standing)."""
    P = KinematicPlanner(body)
    k = P.k
    plans = P.plans()
    t = rng.uniform(0.8, 1.5)        # initial quiet standing: the rule's reference frames
    crouch = lambda tt: 0.0           # noqa: E731
    if family in ("walk", "sidestep"):
        Tp = rng.uniform(0.5, 0.7)    # step period [s]
        n = int(rng.integers(4, 9))
        side = "l" if rng.random() < 0.5 else "r"
        if family == "walk":
            Ls = k * rng.uniform(0.2, 0.5)      # step length [m]
            curv = rng.uniform(-0.35, 0.35)     # path curvature [1/m]
            pos = {s: 0.0 for s in "lr"}
            for i in range(n + 1):
                s_f = side if i % 2 == 0 else ("r" if side == "l" else "l")
                target = min((i + 1) * Ls, n * Ls) if i < n else pos["l" if s_f == "r" else "r"]
                lat = P.heel0[s_f][1]
                yaw = curv * target
                # heel point of the foot on the curved path (lateral offset along the normal)
                cx = math.sin(yaw) / curv if abs(curv) > 1e-6 else target
                cy = (1 - math.cos(yaw)) / curv if abs(curv) > 1e-6 else 0.0
                xy = np.array([cx - math.sin(yaw) * lat, cy + math.cos(yaw) * lat]) + \
                    _rz(yaw)[:2, :2] @ np.array([P.heel0[s_f][0], 0.0])
                plans[s_f].step(t, t + 0.8 * Tp, xy, yaw, k * rng.uniform(0.04, 0.1),
                                math.radians(rng.uniform(10, 30)), -math.radians(rng.uniform(5, 20)))
                pos[s_f] = target
                t += Tp
        else:
            w = k * rng.uniform(0.15, 0.3)
            dirn = 1.0 if rng.random() < 0.5 else -1.0
            lead = "l" if dirn > 0 else "r"
            trail = "r" if lead == "l" else "l"
            for i in range(n):
                y_lead = P.heel0[lead][1] + dirn * w * (i + 1)
                plans[lead].step(t, t + 0.6 * Tp, [P.heel0[lead][0], y_lead], 0.0, k * rng.uniform(0.03, 0.08),
                                 0.0, 0.0)
                t += 0.6 * Tp
                plans[trail].step(t, t + 0.6 * Tp, [P.heel0[trail][0], P.heel0[trail][1] + dirn * w * (i + 1)], 0.0,
                                  k * rng.uniform(0.03, 0.08), 0.0, 0.0)
                t += Tp
    elif family == "march":
        Tp = rng.uniform(0.45, 0.8)
        for i in range(int(rng.integers(4, 10))):
            s = "lr"[i % 2]
            pl = plans[s]
            pl.step(t, t + 0.7 * Tp, pl.pose[0], pl.pose[1], k * rng.uniform(0.06, 0.25),
                    math.radians(rng.uniform(0, 25)), math.radians(rng.uniform(0, 15)))
            t += Tp
    elif family == "jump":
        crouches = []
        for _ in range(int(rng.integers(1, 4))):
            dx = k * rng.uniform(0.0, 0.4)
            h = k * rng.uniform(0.05, 0.2)
            prep, flight = rng.uniform(0.35, 0.6), 0.2 + 0.9 * math.sqrt(h)
            depth = k * rng.uniform(0.06, 0.15)
            crouches.append((t, t + prep, t + prep + flight, depth))
            t += prep
            for s in "lr":
                pl = plans[s]
                pl.step(t - 0.1, t + flight, pl.pose[0] + np.array([dx, 0.0]), pl.pose[1], h,
                        math.radians(rng.uniform(20, 35)), math.radians(rng.uniform(5, 20)))
            t += flight + rng.uniform(0.6, 1.2)

        def crouch(tt):
            z = 0.0
            for a, b, c, d in crouches:
                if a <= tt < b:
                    z += d * math.sin(0.5 * math.pi * (tt - a) / (b - a)) * (1 - _smooth((tt - b + 0.12) / 0.12))
                elif c <= tt < c + 0.5:
                    z += d * math.sin(math.pi * (tt - c) / 0.5)
            return z
    elif family == "heel_toe":
        for _ in range(int(rng.integers(2, 5))):
            dur = rng.uniform(0.8, 2.0)
            pitch = math.radians(rng.uniform(12, 30)) * (1 if rng.random() < 0.65 else -0.6)
            which = rng.choice(["l", "r", "lr", "lr"])
            for s in which:
                plans[s].pivot(t, t + dur, pitch, rng.uniform(0.2, 0.6))
            t += dur + rng.uniform(0.3, 1.0)
    elif family == "one_leg":
        for _ in range(int(rng.integers(1, 3))):
            s = "l" if rng.random() < 0.5 else "r"
            pl = plans[s]
            up, hold = rng.uniform(0.4, 0.8), rng.uniform(0.8, 2.5)
            h = k * rng.uniform(0.08, 0.35)
            x0 = pl.pose[0].copy()
            fwd = np.array([k * rng.uniform(-0.15, 0.3), 0.0])
            pl.step(t, t + up + hold, x0 + 0.0, pl.pose[1], h, math.radians(rng.uniform(0, 20)), 0.0)
            t += up + hold + rng.uniform(0.5, 1.2)
            del fwd
    else:
        raise ValueError(f"family: expected one of {KINEMATIC_FAMILIES}, got {family!r}")
    duration = t + rng.uniform(0.8, 1.5)
    return P.solve(plans, duration, crouch=crouch, arms=_arms(rng))


# ----------------------------------------------------------------------------- records / views
def contact_positions(body: BodyModel, q: np.ndarray) -> np.ndarray:
    """(T, 4, 3) world positions of the sole contact frames [m] by pinocchio FK."""
    m, _ = body.pinocchio
    d = m.createData()
    ids = [m.getFrameId(n) for n in body.contact_frame_names]
    out = np.zeros((len(q), 4, 3))
    for i, qi in enumerate(q):
        pin.framesForwardKinematics(m, d, qi)
        out[i] = [d.oMf[j].translation for j in ids]
    return out


def make_record(family: str, height_m: float, seed: int, person_id: str = "human", kind: str = "auto") -> dict:
    """A ground-truth record plus ``contact_position_world``.

    ``kind``: ``"sim"`` (MuJoCo ``bench.sim`` scenario ``family``, subject ``small`` if
    ``height_m`` < 1.72 else ``large``), ``"kinematic"`` (a kinematic family of this module), or
    ``"auto"`` (sim if ``family`` is a sim scenario, else kinematic; ``walk`` / ``jump`` are
    then the MuJoCo scenarios)."""
    from bench.monocular import kinematic_record
    if kind not in ("auto", "sim", "kinematic"):
        raise ValueError(f"kind: expected auto/sim/kinematic, got {kind!r}")
    if kind == "sim" or (kind == "auto" and family in SIM_FAMILIES):
        from bench.sim import generate_to_file, load
        subject = "small" if height_m < 1.72 else "large"
        rec = load(generate_to_file(family, subject, seed))
        body = build_body(rec["height_m"], rec["mass_kg"], rec["person_id"])
    else:
        body = build_body(height_m, 70.0 * (height_m / 1.70) ** 2, person_id)
        rng = np.random.default_rng([seed, KINEMATIC_FAMILIES.index(family), int(height_m * 1000)])
        rec = kinematic_record(kinematic_q(family, body, rng), FPS, body, scenario=family, seed=seed)
    rec["contact_position_world"] = contact_positions(body, np.asarray(rec["q"]))
    return rec


def rule_labels(rec: dict):
    """Rule labels (contact (T, 4), stationary (T,)) of a record's ground truth."""
    return label_sequence(rec["contact_position_world"], np.asarray(rec["q"])[:, :3], float(rec["fps"]), RULE)


def random_camera(rec: dict, rng: np.random.Generator):
    """A training camera: random azimuth (held-out bands excluded), height and distance."""
    from bench.monocular import Camera, make_intrinsics
    X = np.asarray(rec["landmarks_world"])
    hip = X[:15, 23] - X[:15, 24]
    fwd = np.cross(hip.mean(0), [0, 0, 1.0])
    fwd /= np.linalg.norm(fwd)
    while True:   # any direction except near the rig's frontal / oblique45 placements
        az = rng.uniform(-180, 180)
        if min(abs(az - e) for e in EVAL_AZIMUTHS_DEG) > CAMERA_EXCLUSION_DEG:
            break
    az = math.radians(az)
    flat = X.reshape(-1, 3)
    target = 0.5 * (flat.min(0) + flat.max(0))
    intr = make_intrinsics(640, 480, rng.uniform(50, 75))
    d = rng.uniform(2.5, 6.0)
    direction = _rz(az) @ fwd
    for _ in range(60):
        eye = np.array([target[0], target[1], 0.0]) + d * direction
        eye[2] = rng.uniform(0.7, 2.0)
        cam = Camera("train", intr, look_at(eye, target))
        if np.all(cam.to_cam(flat)[:, 2] > 0.3) and np.all(cam.in_image(cam.project(flat), 10)):
            return cam
        d += 0.5
    return cam


def _features(rec, rng, em, views, seed0):
    X = []
    for v in range(views):
        cam = random_camera(rec, rng)
        obs = em.apply(rec, cam, seed=seed0 + v)
        X.append(sequence_features(obs.uv_px, obs.confidence, cam.K))
    return X


def build_dataset(sim_seeds: int, kinematic_seeds: int = 0, seed: int = 0, views_per_record: int = 3,
                  sim_scenarios=SIM_FAMILIES, log=print):
    """Training windows: MuJoCo scenarios x subjects x sim seeds 1..sim_seeds, plus (optional)
    kinematic families x seeds 0..kinematic_seeds-1; ``views_per_record`` random training
    cameras each. Returns (X (N, C, W), Y (N, 5), info per sequence, rule-vs-MuJoCo stats)."""
    from bench.monocular import MonocularErrorModel
    from bench.sim import SCENARIOS
    from mocap_nodes.core.metrics import contact_scores
    if tuple(SCENARIOS) != SIM_FAMILIES:
        raise RuntimeError(f"SIM_FAMILIES {SIM_FAMILIES} out of date: bench.sim.SCENARIOS is {SCENARIOS}")
    em = MonocularErrorModel()
    rng = np.random.default_rng(seed)
    X, Y, info, mj = [], [], [], {}
    for si, scen in enumerate(sim_scenarios):
        for ui, subject in enumerate(SIM_SUBJECTS):
            for s in range(1, sim_seeds + 1):
                rec = make_record(scen, EVAL_SUBJECTS[subject], s, "train", kind="sim")
                c, st = rule_labels(rec)
                y = np.c_[c, st].astype(np.float32)
                feats = _features(rec, rng, em, views_per_record, 10_000 + 1000 * si + 500 * ui + 10 * s)
                X += feats
                Y += [y] * len(feats)
                g = np.asarray(rec["contact_labels"], bool)
                mj.setdefault(scen, []).append((c, g))
                info.append({"source": "mujoco", "family": scen, "subject": subject, "seed": s,
                             "height_m": round(float(rec["height_m"]), 3), "frames": int(len(y)),
                             "contact_rate": np.round(c.mean(0), 3).tolist(),
                             "mujoco_contact_rate": np.round(g.mean(0), 3).tolist(),
                             "stationary_rate": round(float(st.mean()), 3)})
                log(f"  sim {scen:<20} {subject:<5} seed {s:2d}  T={len(y)}  rule {np.round(c.mean(0), 2)}"
                    f"  mujoco {np.round(g.mean(0), 2)}  stationary {st.mean():.2f}")
    for fi, fam in enumerate(AUG_FAMILIES):
        for s in range(kinematic_seeds):
            while True:
                h = rng.uniform(1.50, 1.95)
                if min(abs(h - v) for v in EVAL_SUBJECTS.values()) > 0.01:
                    break
            rec = make_record(fam, h, s, "train", kind="kinematic")
            c, st = rule_labels(rec)
            y = np.c_[c, st].astype(np.float32)
            feats = _features(rec, rng, em, views_per_record, 15_000 + 500 * fi + 10 * s)
            X += feats
            Y += [y] * len(feats)
            info.append({"source": "kinematic", "family": fam, "seed": s, "height_m": round(float(rec["height_m"]), 3),
                         "frames": int(len(y)), "contact_rate": np.round(c.mean(0), 3).tolist(),
                         "stationary_rate": round(float(st.mean()), 3)})
            log(f"  kin {fam:<10} seed {s:3d} h {rec['height_m']:.2f} m  T={len(y)}  contact {np.round(c.mean(0), 2)}"
                f"  stationary {st.mean():.2f}")
    rule_vs_mujoco = {}
    for scen, pairs in mj.items():
        a, b = np.concatenate([p[0] for p in pairs]), np.concatenate([p[1] for p in pairs])
        rule_vs_mujoco[scen] = {"f1_rule_vs_mujoco": round(contact_scores(a, b).f1, 4),
                                "agreement": round(float(np.mean(a == b)), 4),
                                "rule_contact_rate": round(float(a.mean()), 4),
                                "mujoco_contact_rate": round(float(b.mean()), 4)}
    return np.concatenate(X), np.concatenate(Y), info, rule_vs_mujoco


#: Geometric thresholds for noisy monocular 3D, the result of :func:`tune_geometric` (grid
#: search on training sequences; ``python -m bench.train_contacts --tune-geometric`` prints it).
#: Last run (kinematic fit of commit 9a9c417): F1 0.937, stationary 0.875 on the tuning set.
#: Not used by the learned model's training (changing it does not change the artefact).
TUNED = {"velocity_threshold_mps": 0.6, "height_margin_m": 0.05, "root_speed_threshold_mps": 0.4,
         "velocity_window": 3}
TUNE_GRID = {"velocity_threshold_mps": (0.05, 0.2, 0.4, 0.6, 0.8, 1.0, 1.3), "height_margin_m": (0.05, 0.08, 0.12),
             "velocity_window": (3, 5), "root_speed_threshold_mps": (0.2, 0.3, 0.4)}


def tune_geometric(n_seeds: int = 2, seed: int = 123, log=print) -> dict:
    """Grid search of the geometric rule's thresholds on kinematic-fit foot points of training
    sequences (kinematic families, training seeds, random training cameras); maximises
    contact F1, ties broken by stationary accuracy. Returns the best parameters and scores."""
    import itertools

    from bench.monocular import MonocularErrorModel
    from mocap_nodes.core.contacts import GeometricContactEstimator
    from mocap_nodes.core.kinematic_fit import KinematicFitter
    from mocap_nodes.core.metrics import contact_scores
    rng = np.random.default_rng(seed)
    seqs = []
    for fam in ("walk", "march", "jump", "heel_toe", "one_leg"):
        for s in range(n_seeds):
            rec = make_record(fam, rng.uniform(1.5, 1.95), s, "train", kind="kinematic")
            c, st = rule_labels(rec)
            cam = random_camera(rec, rng)
            obs = MonocularErrorModel().apply(rec, cam, seed=777 + s)
            body = build_body(rec["height_m"], rec["mass_kg"], "train")
            fitter = KinematicFitter(body)
            m, _ = body.pinocchio
            d = m.createData()
            ids = [m.getFrameId(n) for n in body.contact_frame_names]
            F, R = np.zeros((obs.num_frames, 4, 3)), np.zeros((obs.num_frames, 3))
            for k in range(obs.num_frames):
                r = fitter.fit(obs.person(k), cam.K, cam.T_world_cam, float(obs.t_s[k]))
                pin.framesForwardKinematics(m, d, r.q)
                F[k], R[k] = [d.oMf[i].translation for i in ids], r.q[:3]
            seqs.append((F, R, c, st, obs.t_s))
    rows = []
    for vth, hm, vw, rs in itertools.product(*(TUNE_GRID[k] for k in ("velocity_threshold_mps", "height_margin_m",
                                                                     "velocity_window", "root_speed_threshold_mps"))):
        P, S = [], []
        for F, R, _, _, t in seqs:
            g = GeometricContactEstimator(ContactRule(vth, hm, 10, rs, vw))
            for k in range(len(t)):
                e = g.update(int(t[k] * 1e9) + 1, F[k], R[k])
                P.append(e.contact)
                S.append(e.stationary)
        f1 = contact_scores(np.array(P), np.concatenate([q[2] for q in seqs])).f1
        sa = float(np.mean(np.array(S) == np.concatenate([q[3] for q in seqs])))
        rows.append((f1, sa, {"velocity_threshold_mps": vth, "height_margin_m": hm, "root_speed_threshold_mps": rs,
                              "velocity_window": vw}))
    rows.sort(key=lambda r: (-r[0], -r[1]))
    for f1, sa, prm in rows[:5]:
        log(f"  F1 {f1:.3f}  stationary {sa:.3f}  {prm}")
    return {"params": rows[0][2], "contact_f1": rows[0][0], "stationary_acc": rows[0][1]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(DEFAULT_MODEL))
    ap.add_argument("--sim-seeds", type=int, default=3, help="MuJoCo sim seeds 1..N per scenario and subject")
    ap.add_argument("--kinematic-seeds", type=int, default=8,
                    help="augmentation: sequences per kinematic family (0 = none)")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--views", type=int, default=3, help="camera views per training sequence")
    ap.add_argument("--quick", action="store_true", help="tiny run for a smoke test")
    ap.add_argument("--tune-geometric", action="store_true",
                    help="only run the geometric threshold grid search (prints the TUNED values)")
    a = ap.parse_args(argv)
    if a.tune_geometric:
        print(json.dumps(tune_geometric(), indent=1))
        return 0
    scenarios = SIM_FAMILIES
    if a.quick:
        a.sim_seeds, a.kinematic_seeds, a.epochs, a.views = 1, 0, 3, 1
        scenarios = ("stand_sway", "jump")
    if a.sim_seeds < 1 or a.kinematic_seeds < 0:
        ap.error("--sim-seeds must be >= 1, --kinematic-seeds >= 0")
    t0 = time.time()
    print(f"building training data (sim seeds 1..{a.sim_seeds}, {a.kinematic_seeds} seeds per kinematic family) ...")
    X, Y, info, rule_vs_mujoco = build_dataset(a.sim_seeds, a.kinematic_seeds, a.seed, a.views, scenarios)
    print(f"{len(X)} windows, label rates {np.round(Y.mean(0), 3)}; {time.time() - t0:.0f} s")
    print("rule vs MuJoCo contact labels:", json.dumps(rule_vs_mujoco))
    cfg = TrainConfig(epochs=a.epochs, seed=a.seed, hidden=a.hidden)
    model = train(X, Y, cfg, on_epoch=lambda e, loss, m: print(f"  epoch {e:3d}  loss {loss:.4f}"))
    prob = model.predict(X)
    acc = ((prob > 0.5) == (Y > 0.5)).mean(0)
    recipe = ["bench/train_contacts.py", "mocap_nodes/core/contacts.py", "mocap_nodes/core/contact_cnn.py"]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--", *recipe], cwd=REPO,
                                    capture_output=True, text=True).stdout.strip())
    except OSError:
        commit, dirty = "", True
    meta = {
        "model": "contact_cnn", "outputs": list(OUTPUT_NAMES), "window": WINDOW,
        "input": "features (N, 99, 7): keypoint_window_features of 2D keypoints (canonicalised, "
                 "root-relative to the last frame's hips, torso-scaled; x, y, confidence)",
        "fps_trained": FPS, "parameters": model.num_parameters, "hidden": cfg.hidden,
        "train_config": {k: v for k, v in vars(cfg).items() if k != "history"},
        "loss_history": [round(x, 5) for x in cfg.history],
        "train_accuracy": dict(zip(OUTPUT_NAMES, np.round(acc, 4).tolist())),
        "rule": {k: getattr(RULE, k) for k in RULE.__dataclass_fields__},
        "split": {"train_sim_scenarios": list(scenarios), "train_sim_subjects": list(SIM_SUBJECTS),
                  "train_sim_seeds": f"1..{a.sim_seeds}",
                  "train_kinematic_families": list(AUG_FAMILIES) if a.kinematic_seeds else [],
                  "train_kinematic_seeds": f"0..{a.kinematic_seeds - 1}" if a.kinematic_seeds else "none",
                  "held_out_families": list(HELD_OUT_FAMILIES) + ([] if a.kinematic_seeds else list(AUG_FAMILIES)),
                  "never_trained_sim_seeds": f"{list(BENCH_SIM_SEEDS)} (physics/scenarios benchmarks), "
                                             f">= {EVAL_SEED0} (contacts benchmark)",
                  "views_per_sequence": a.views,
                  "train_kinematic_heights_m": "U(1.50, 1.95) excluding 1.60 +- 0.01 and 1.85 +- 0.01",
                  "train_cameras": f"azimuth U(-180, 180) deg except within {CAMERA_EXCLUSION_DEG:g} deg of "
                                   f"{list(EVAL_AZIMUTHS_DEG)}, height U(0.7, 2.0) m, distance >= U(2.5, 6) m, "
                                   "HFOV U(50, 75) deg, 640x480; error-model seeds 10 000-19 999",
                  "eval": f"sim seeds >= {EVAL_SEED0} of every scenario x subject; kinematic families seeds >= "
                          f"{EVAL_SEED0}, heights {EVAL_SUBJECTS}; rig cameras frontal (0 deg) / oblique45 at 1.3 m, "
                          "60 deg HFOV; error-model seeds >= 20 000"},
        "rule_vs_mujoco": rule_vs_mujoco,
        "sequences": info, "windows": int(len(X)), "seed": a.seed,
        "git_commit": commit, "recipe_files_modified_since_commit": dirty, "command": "python -m bench.train_contacts " + " ".join(argv or sys.argv[1:]),
        "train_wall_s": round(time.time() - t0, 1),
    }
    out = Path(a.out)
    model.export_onnx(out, {"git_commit": commit, "seed": str(a.seed), "recipe": "bench/train_contacts.py"})
    out.with_suffix(".json").write_text(json.dumps(meta, indent=1) + "\n")
    print(f"wrote {out} ({out.stat().st_size} B) and {out.with_suffix('.json')}; train acc {np.round(acc, 3)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
