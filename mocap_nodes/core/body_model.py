"""The human body model: one description, parameterised by height [m] and mass [kg].

Everything else is generated from :func:`build_body`: URDF text (pinocchio, RViz,
robot_state_publisher), the pinocchio ``Model``/``GeometryModel``, an MJCF export of the
same body for MuJoCo (the benchmark's independent physics), and the mapping of MediaPipe
BlazePose's 33 landmarks onto model frames.

Frames and conventions
----------------------
* World: z up, floor at z = 0. Body frame ``body_<id>`` at the hip midpoint, x forward,
  y left, z up (REP-103 / REP-155). Neutral pose (q = 0): upright, arms hanging, palms
  facing the thighs, feet flat and parallel.
* Floating base + 35 revolute joints = 41 DoF (PhysCap's character has 43). Three-DoF
  joints (spine, neck, shoulders, hips) are three revolutes in the order flexion,
  abduction/lateral bend, axial rotation; in the URDF they are chained through massless
  links, in the MJCF they are three hinges of one body, which is the same kinematics.
* Joint axes carry a sign so that the anatomical motion named in the joint name is
  positive (e.g. ``l_knee_flexion`` > 0 bends the knee, ``l_hip_abduction`` > 0 moves the
  left leg outwards).
* Link and joint names are REP-155-shaped and suffixed with the person id
  (``l_thigh_abcde``, ``l_knee_flexion_abcde``).

Sources
-------
* Segment masses, CoM locations and radii of gyration: de Leva P. (1996), "Adjustments to
  Zatsiorsky-Seluyanov's segment inertia parameters", J. Biomech. 29(9):1223-1230,
  Table 4 (male values; segment lengths for the reference stature 1.741 m), transcribed
  into ``_DE_LEVA`` below. Inertia about the segment CoM is I = m (r L)^2 per principal axis.
* Joint ranges of motion: typical published active ranges (e.g. American Academy of
  Orthopaedic Surgeons, "Joint motion: method of measuring and recording", 1965; Soucie et
  al. 2011, Haemophilia 17:500-507), rounded and widened slightly; listed in ``_JOINTS``.
* Widths (hip and shoulder joint-centre separation, foot geometry, face points) are not in
  de Leva's table; they are anthropometric ratios of stature chosen here and documented
  where they are defined. They scale linearly with height like every length.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import cached_property
from typing import Optional

import numpy as np

from .errors import ParameterError, check_finite_positive, check_number
from .landmarks import BLAZEPOSE_NAMES, NUM_LANDMARKS

G = 9.81  # gravity [m/s^2], also written into the MJCF

# de Leva (1996) Table 4, males: segment -> (mass fraction of body mass,
# longitudinal CoM position as fraction of the segment length from its proximal end,
# radii of gyration as fractions of segment length: (sagittal, transverse, longitudinal),
# segment length at the reference stature [m] and its endpoints).
#   sagittal r: about the antero-posterior (x) axis; transverse r: about the medio-lateral
#   (y) axis; longitudinal r: about the segment's long axis.
_DE_LEVA = {
    #            mass    com     r_sag  r_trans r_long  length  endpoints
    "head":     (0.0694, 0.5002, 0.303, 0.315, 0.261, 0.2429),  # VERT-CERV (CoM from VERT)
    "upper_trunk": (0.1596, 0.2999, 0.505, 0.320, 0.465, 0.2421),  # CERV-XYPH
    "mid_trunk": (0.1633, 0.4502, 0.482, 0.383, 0.468, 0.2155),  # XYPH-OMPH
    "lower_trunk": (0.1117, 0.6115, 0.615, 0.551, 0.587, 0.1457),  # OMPH-MIDH
    "upper_arm": (0.0271, 0.5772, 0.285, 0.269, 0.158, 0.2817),  # SJC-EJC
    "forearm":  (0.0162, 0.4574, 0.276, 0.265, 0.121, 0.2689),  # EJC-WJC
    "hand":     (0.0061, 0.7900, 0.628, 0.513, 0.401, 0.0862),  # WJC-MET3
    "thigh":    (0.1416, 0.4095, 0.329, 0.329, 0.149, 0.4222),  # HJC-KJC
    "shank":    (0.0433, 0.4459, 0.255, 0.249, 0.103, 0.4340),  # KJC-LMAL
    "foot":     (0.0137, 0.4415, 0.257, 0.245, 0.124, 0.2581),  # HEEL-TTIP
}

# Ratios of stature chosen here (not in de Leva): ankle (lateral malleolus) height above the
# floor, hip- and shoulder-joint-centre half separations, shoulder drop below cervicale,
# heel position behind the ankle, forefoot (ball of the foot, MTP joints) along the foot.
_ANKLE_HEIGHT = 0.039    # malleolus height / stature (~68 mm at 1.74 m)
_HIP_HALF_WIDTH = 0.050  # HJC separation ~0.10 stature (~174 mm at 1.74 m)
_SHOULDER_HALF_WIDTH = 0.104  # SJC separation ~0.21 stature (~362 mm)
_SHOULDER_DROP = 0.030   # SJC below cervicale
_HEEL_BACK = 0.23        # heel point lies 23 % of foot length behind the ankle
_FOREFOOT_AT = 0.73      # ball of the foot at 73 % of foot length from the heel
_FOOT_WIDTH = 0.056      # foot width / stature (~98 mm)
_CONTACT_RADIUS = 0.012  # radius of the heel/forefoot contact spheres / stature (~21 mm)

_TOTAL_REF = (_DE_LEVA["head"][5] + _DE_LEVA["upper_trunk"][5] + _DE_LEVA["mid_trunk"][5]
              + _DE_LEVA["lower_trunk"][5] + _DE_LEVA["thigh"][5] + _DE_LEVA["shank"][5])


def _deg(lo: float, hi: float) -> tuple[float, float]:
    return (math.radians(lo), math.radians(hi))


#: Segments whose length :func:`build_body` can scale individually (``proportions``):
#: ``trunk`` = the three trunk segments and the shoulder drop (mid-hip to mid-shoulder),
#: ``shoulder_width`` / ``hip_width`` = the joint-centre separations; the others are the
#: de Leva segments of both sides.
PROPORTION_SEGMENTS = ("trunk", "upper_arm", "forearm", "thigh", "shank", "shoulder_width", "hip_width")
PROPORTION_BOUNDS = (0.7, 1.4)
"""Accepted range of a proportion factor (relative to de Leva's proportions)."""


#: The subjects the body model accepts (every tool and node checks against these).
HEIGHT_RANGE_M = (0.5, 2.6)
MASS_RANGE_KG = (5.0, 400.0)


@dataclass(frozen=True)
class BodyParams:
    """Subject parameters: stature [m], body mass [kg], the REP-155 person id and optional
    ``proportions``: sorted ((segment, factor), ...) over :data:`PROPORTION_SEGMENTS`,
    each segment's length relative to de Leva's proportions (the stature stays
    ``height_m``; empty = de Leva's proportions)."""
    height_m: float = 1.70
    mass_kg: float = 70.0
    person_id: str = "human"
    proportions: tuple = ()

    def validated(self) -> "BodyParams":
        h = check_finite_positive("height_m", self.height_m)
        m = check_finite_positive("mass_kg", self.mass_kg)
        if not (HEIGHT_RANGE_M[0] <= h <= HEIGHT_RANGE_M[1]):
            raise ParameterError(f"height_m must be within [{HEIGHT_RANGE_M[0]:g}, {HEIGHT_RANGE_M[1]:g}] m, got {h}")
        if not (MASS_RANGE_KG[0] <= m <= MASS_RANGE_KG[1]):
            raise ParameterError(f"mass_kg must be within [{MASS_RANGE_KG[0]:g}, {MASS_RANGE_KG[1]:g}] kg, got {m}")
        pid = str(self.person_id)
        if not pid or not all(c.isascii() and (c.isalnum() or c == "_") for c in pid):
            raise ParameterError(f"person_id must be a non-empty [A-Za-z0-9_] string, got {pid!r}")
        return BodyParams(h, m, pid, _checked_proportions(self.proportions))

    @property
    def proportion(self) -> dict:
        """{segment: factor} of every :data:`PROPORTION_SEGMENTS` entry (1.0 if not given)."""
        given = dict(self.proportions)
        return {k: float(given.get(k, 1.0)) for k in PROPORTION_SEGMENTS}


def _checked_proportions(proportions) -> tuple:
    """``proportions`` (a mapping or (segment, factor) pairs) as a sorted tuple of pairs with
    factors != 1; ParameterError for unknown segments or factors outside PROPORTION_BOUNDS."""
    items = dict(proportions.items() if hasattr(proportions, "items") else (proportions or ()))
    out = []
    lo, hi = PROPORTION_BOUNDS
    for key, value in items.items():
        if key not in PROPORTION_SEGMENTS:
            raise ParameterError(f"proportions: unknown segment {key!r} (expected one of {PROPORTION_SEGMENTS})")
        f = check_number(f"proportions[{key!r}]", value, lo, hi)
        if f != 1.0:
            out.append((str(key), f))
    return tuple(sorted(out))


@dataclass
class Geom:
    """A collision proxy in its link frame: 'box' (size = full extents [m]),
    'sphere' (size = (radius,)) or 'cylinder' (size = (radius, length), axis z)."""
    kind: str
    size: tuple
    pos: tuple = (0.0, 0.0, 0.0)
    rpy: tuple = (0.0, 0.0, 0.0)


@dataclass
class Link:
    """A rigid body: mass [kg], CoM in the link frame [m], principal inertia about the CoM
    along the link axes [kg m^2], collision proxies."""
    name: str
    mass: float
    com: np.ndarray
    inertia_diag: np.ndarray
    geoms: list = field(default_factory=list)


@dataclass
class Joint:
    """Revolute joint group from ``parent`` to ``child``: origin of the child frame in the
    parent frame at q = 0 [m], then the hinges applied in order (name, axis, limits [rad])."""
    parent: str
    child: str
    origin: np.ndarray
    hinges: list  # [(name, axis (3,), (lower, upper))]


@dataclass
class Frame:
    """A named point fixed to a link (contact frames, landmarks): offset in the link [m]."""
    name: str
    link: str
    offset: np.ndarray


CONTACT_POINTS = ("l_heel", "l_forefoot", "r_heel", "r_forefoot")


class BodyModel:
    """The generated human model. Build with :func:`build_body`."""

    def __init__(self, params: BodyParams, links: list, joints: list, frames: list,
                 landmarks: dict, pelvis_height_m: float, segment_length: dict):
        self.params = params
        self.links: list[Link] = links
        self.joints: list[Joint] = joints
        self.frames: list[Frame] = frames
        self.landmarks: dict[int, Frame] = landmarks
        self.segment_length: dict[str, float] = segment_length  # link base name -> [m]
        self._pelvis_height = pelvis_height_m
        self.suffix = "_" + params.person_id

    # ------------------------------------------------------------------ names
    def name(self, base: str) -> str:
        """Model name (link/joint/frame) of a base name: ``'l_thigh' -> 'l_thigh_<id>'``."""
        return base + self.suffix

    @property
    def root_link(self) -> str:
        return "body"

    @property
    def hinge_names(self) -> list[str]:
        """Base names of the 35 actuated DoF in description order."""
        return [h[0] for j in self.joints for h in j.hinges]

    @property
    def contact_frame_names(self) -> list[str]:
        return [self.name(c) for c in CONTACT_POINTS]

    @property
    def total_mass(self) -> float:
        return float(sum(l.mass for l in self.links))

    @property
    def nq(self) -> int:
        """Configuration size of the pinocchio model (free flyer quaternion: 7 + 35)."""
        return 7 + len(self.hinge_names)

    @property
    def nv(self) -> int:
        return 6 + len(self.hinge_names)

    def link(self, base: str) -> Link:
        """The link of base name ``base`` (``l_foot``, without the id suffix); ParameterError
        naming the links if there is none."""
        for l in self.links:
            if l.name == base:
                return l
        raise ParameterError(f"unknown link {base!r}; links: {', '.join(l.name for l in self.links)}")

    def joint_limits(self) -> dict[str, tuple[float, float]]:
        """Base hinge name -> (lower, upper) [rad]."""
        return {h[0]: h[2] for j in self.joints for h in j.hinges}

    # ------------------------------------------------------------------ URDF
    def urdf(self) -> str:
        """URDF text. The floating base is not part of URDF: pinocchio adds a free flyer
        (``build_pinocchio``), robot_state_publisher uses TF for ``body_<id>``."""
        return self._urdf_text

    @cached_property
    def _urdf_text(self) -> str:
        """The URDF, serialised once per BodyModel (about 50 ms)."""
        robot = ET.Element("robot", name=self.name("human"))
        for l in self.links:
            self._urdf_link(robot, l.name, l)
        for j in self.joints:
            prev = j.parent
            for k, (hname, axis, (lo, hi)) in enumerate(j.hinges):
                last = k == len(j.hinges) - 1
                child = j.child if last else f"{j.child}_dof{k}"
                if not last:
                    self._urdf_link(robot, child, None)
                je = ET.SubElement(robot, "joint", name=self.name(hname), type="revolute")
                ET.SubElement(je, "parent", link=self.name(prev))
                ET.SubElement(je, "child", link=self.name(child))
                xyz = j.origin if k == 0 else np.zeros(3)
                ET.SubElement(je, "origin", xyz=_fmt(xyz), rpy="0 0 0")
                ET.SubElement(je, "axis", xyz=_fmt(axis))
                ET.SubElement(je, "limit", lower=_f(lo), upper=_f(hi), effort=_f(self._effort(hname)),
                              velocity="20")
                prev = child
        for fr in self.frames:
            self._urdf_link(robot, fr.name, None)
            je = ET.SubElement(robot, "joint", name=self.name(fr.name + "_fixed"), type="fixed")
            ET.SubElement(je, "parent", link=self.name(fr.link))
            ET.SubElement(je, "child", link=self.name(fr.name))
            ET.SubElement(je, "origin", xyz=_fmt(fr.offset), rpy="0 0 0")
        ET.indent(robot)
        return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"

    def _effort(self, hinge: str) -> float:
        """Nominal torque limit [N m] for the URDF <limit effort>, scaled with body mass
        (informative only; the estimator does not clip torques with it)."""
        big = ("hip", "knee", "ankle_flexion", "lumbar", "thoracic")
        return (3.0 if any(b in hinge for b in big) else 1.2) * self.params.mass_kg

    def _urdf_link(self, robot, base: str, link: Optional[Link]):
        le = ET.SubElement(robot, "link", name=self.name(base))
        if link is None:
            return
        ine = ET.SubElement(le, "inertial")
        ET.SubElement(ine, "origin", xyz=_fmt(link.com), rpy="0 0 0")
        ET.SubElement(ine, "mass", value=_f(link.mass))
        I = link.inertia_diag
        ET.SubElement(ine, "inertia", ixx=_f(I[0]), iyy=_f(I[1]), izz=_f(I[2]), ixy="0", ixz="0", iyz="0")
        for tag in ("visual", "collision"):
            for g in link.geoms:
                ge = ET.SubElement(le, tag)
                ET.SubElement(ge, "origin", xyz=_fmt(g.pos), rpy=_fmt(g.rpy))
                geo = ET.SubElement(ge, "geometry")
                if g.kind == "box":
                    ET.SubElement(geo, "box", size=_fmt(g.size))
                elif g.kind == "sphere":
                    ET.SubElement(geo, "sphere", radius=_f(g.size[0]))
                else:
                    ET.SubElement(geo, "cylinder", radius=_f(g.size[0]), length=_f(g.size[1]))

    # ------------------------------------------------------------------ MJCF
    def mjcf(self, extra_worldbody: str = "", extra_asset: str = "", floor: bool = True,
             timestep: float = 0.002, armature: float = 0.0, damping: float = 0.0) -> str:
        """MJCF text of the same body (free joint root) for MuJoCo.

        ``armature``/``damping`` default to 0 so that the joint-space inertia equals the rigid
        body one (tests compare it with pinocchio); a simulation may raise them.
        ``extra_worldbody``/``extra_asset``: raw MJCF inserted into <worldbody>/<asset> (scene
        objects of the benchmark). Landmarks and contact frames become sites named like the
        URDF frames; the contact spheres are geoms named ``<frame>_<id>``.
        """
        root = ET.Element("mujoco", model=self.name("human"))
        ET.SubElement(root, "compiler", angle="radian", autolimits="true", eulerseq="XYZ")
        ET.SubElement(root, "option", timestep=_f(timestep), gravity=f"0 0 {-G}")
        ET.SubElement(root, "default")
        asset = ET.SubElement(root, "asset")
        wb = ET.SubElement(root, "worldbody")
        if floor:
            ET.SubElement(wb, "geom", name="floor", type="plane", size="0 0 0.05", pos="0 0 0",
                          condim="3", friction="1 0.005 0.0001", contype=str(MJ_SCENE_CONTYPE),
                          conaffinity=str(MJ_SCENE_CONAFFINITY))
        pelvis_height = self.pelvis_height_m
        bodies = {}
        root_link = self.link(self.root_link)
        rb = ET.SubElement(wb, "body", name=self.name(self.root_link), pos=_fmt((0, 0, pelvis_height)))
        ET.SubElement(rb, "freejoint", name=self.name("root"))
        self._mj_inertial(rb, root_link)
        bodies[self.root_link] = rb
        for j in self.joints:
            b = ET.SubElement(bodies[j.parent], "body", name=self.name(j.child), pos=_fmt(j.origin))
            for hname, axis, (lo, hi) in j.hinges:
                ET.SubElement(b, "joint", name=self.name(hname), type="hinge", axis=_fmt(axis),
                              range=f"{_f(lo)} {_f(hi)}", armature=_f(armature), damping=_f(damping),
                              limited="true")
            self._mj_inertial(b, self.link(j.child))
            bodies[j.child] = b
        for fr in self.frames:
            ET.SubElement(bodies[fr.link], "site", name=self.name(fr.name), pos=_fmt(fr.offset),
                          size="0.005")
        if extra_asset:
            for el in ET.fromstring(f"<a>{extra_asset}</a>"):
                asset.append(el)
        if extra_worldbody:
            for el in ET.fromstring(f"<w>{extra_worldbody}</w>"):
                wb.append(el)
        ET.indent(root)
        return ET.tostring(root, encoding="unicode") + "\n"

    def _mj_inertial(self, body_el, link: Link):
        I = link.inertia_diag
        ET.SubElement(body_el, "inertial", pos=_fmt(link.com), mass=_f(link.mass), diaginertia=_fmt(I))
        for k, g in enumerate(link.geoms):
            gname = g.contact_name if isinstance(g, _ContactGeom) else f"{link.name}_geom{k}"
            attrs = dict(name=self.name(gname), pos=_fmt(g.pos), group="1", density="0", condim="3",
                         contype=str(MJ_BODY_CONTYPE), conaffinity=str(MJ_BODY_CONAFFINITY))
            if any(g.rpy):
                attrs["euler"] = _fmt(g.rpy)  # compiler eulerseq="XYZ" == URDF rpy
            if g.kind == "box":
                attrs.update(type="box", size=_fmt(np.asarray(g.size) / 2.0))
            elif g.kind == "sphere":
                attrs.update(type="sphere", size=_f(g.size[0]))
            else:
                attrs.update(type="cylinder", size=f"{_f(g.size[0])} {_f(g.size[1] / 2.0)}")
            ET.SubElement(body_el, "geom", **attrs)

    # ------------------------------------------------------------------ geometry helpers
    @property
    def pelvis_height_m(self) -> float:
        """Height of the body frame (hip midpoint) above the floor at q = 0 [m]."""
        return self._pelvis_height

    def neutral_q(self) -> np.ndarray:
        """pinocchio configuration of the neutral standing pose, feet on the floor:
        [x, y, z, qx, qy, qz, qw, 35 joint angles]."""
        q = np.zeros(self.nq)
        q[2] = self.pelvis_height_m
        q[6] = 1.0
        return q

    # ------------------------------------------------------------------ pinocchio
    @cached_property
    def pinocchio(self):
        """(pinocchio.Model with a free-flyer root, GeometryModel of the collision proxies),
        with a frame per landmark / contact point. Built once per BodyModel."""
        import pinocchio as pin
        urdf = self.urdf()
        model = pin.buildModelFromXML(urdf, pin.JointModelFreeFlyer())
        geom = pin.buildGeomFromUrdfString(model, urdf, pin.GeometryType.COLLISION)
        return model, geom

    def summary(self) -> str:
        """Human-readable summary: parameters, DoF, masses, segment lengths, CoM height."""
        p = self.params
        lines = [f"mocap_nodes human body model  id={p.person_id}  height={p.height_m:.3f} m  "
                 f"mass={p.mass_kg:.2f} kg",
                 "  proportions: " + (", ".join(f"{k} {v:.3f}" for k, v in p.proportions) or "de Leva"),
                 f"  DoF: {self.nv} (floating base 6 + {len(self.hinge_names)} revolute), "
                 f"links with mass: {len(self.links)}, contact frames: {', '.join(CONTACT_POINTS)}",
                 f"  total mass {self.total_mass:.3f} kg; CoM height in neutral pose "
                 f"{self.com_height_neutral():.3f} m ({self.com_height_neutral() / p.height_m:.3f} of height); "
                 f"hip midpoint {self.pelvis_height_m:.3f} m",
                 "  link                mass[kg]  length[m]"]
        for l in self.links:
            lines.append(f"  {l.name:<18} {l.mass:8.3f}  {self.segment_length.get(l.name, float('nan')):8.3f}")
        return "\n".join(lines)

    def com_height_neutral(self) -> float:
        """Whole-body CoM height above the floor in the neutral pose [m] (pinocchio)."""
        import pinocchio as pin
        model, _ = self.pinocchio
        data = model.createData()
        return float(pin.centerOfMass(model, data, self.neutral_q())[2])

    def landmark_table(self) -> list[tuple[int, str, str, str, np.ndarray]]:
        """[(index, BlazePose name, landmark frame (URDF link / MJCF site), parent link,
        offset from the parent link origin [m])] in landmark order."""
        return [(i, BLAZEPOSE_NAMES[i], self.name(fr.name), self.name(fr.link), fr.offset.copy())
                for i, fr in sorted(self.landmarks.items())]

    @property
    def landmark_frame_names(self) -> list[str]:
        """Model frame name of each of the 33 BlazePose landmarks, in landmark order."""
        return [self.name(self.landmarks[i].name) for i in range(NUM_LANDMARKS)]


# MuJoCo collision filtering of the MJCF export: body geoms collide with scene geoms but not
# with each other (no self-collision); scene geoms added through ``extra_worldbody`` must use
# contype=MJ_SCENE_CONTYPE conaffinity=MJ_SCENE_CONAFFINITY to touch the body.
MJ_BODY_CONTYPE, MJ_BODY_CONAFFINITY = 2, 1
MJ_SCENE_CONTYPE, MJ_SCENE_CONAFFINITY = 1, 2


@dataclass
class _ContactGeom(Geom):
    """A foot contact sphere; its MJCF geom is named ``<contact_name>_<id>``."""
    contact_name: str = ""


def _f(x: float) -> str:
    return f"{float(x):.12g}"


def _fmt(v) -> str:
    return " ".join(_f(x) for x in v)


def _inertia(mass: float, length: float, r: tuple, long_axis: str) -> np.ndarray:
    """Principal inertia about the CoM [kg m^2] from de Leva radii of gyration (fractions of
    the segment length); axes ordered (x, y, z) of the link frame."""
    r_sag, r_trans, r_long = r
    ix, iy, il = (mass * (r_sag * length) ** 2, mass * (r_trans * length) ** 2,
                  mass * (r_long * length) ** 2)
    if long_axis == "z":
        return np.array([ix, iy, il])
    # long axis along x (foot): sagittal axis becomes z (vertical) for a horizontal segment
    return np.array([il, iy, ix])


def build_body(height_m: float = 1.70, mass_kg: float = 70.0, person_id: str = "human",
               proportions=None) -> BodyModel:
    """Generate the body model for a subject of stature ``height_m`` [m] and mass ``mass_kg`` [kg].

    ``proportions``: optional {segment: factor} over :data:`PROPORTION_SEGMENTS`, each
    segment's length relative to de Leva's proportions (e.g. Stage I's calibrated bone
    lengths). All lengths are then rescaled together so that the stature is still
    ``height_m``: the factors set the shape, the height the size. Segment masses stay de
    Leva's fractions of ``mass_kg``.

    Raises :class:`~mocap_nodes.core.errors.ParameterError` for non-finite or non-positive
    (or implausible) values.
    """
    p = BodyParams(height_m, mass_kg, person_id, proportions or ()).validated()
    H, M = p.height_m, p.mass_kg
    f = p.proportion
    # Longitudinal lengths: de Leva lengths (times the proportion factors) scaled so that
    # vertex height == stature (the stacked segments plus the ankle height reproduce the
    # stature exactly).
    seg_factor = {"upper_trunk": f["trunk"], "mid_trunk": f["trunk"], "lower_trunk": f["trunk"],
                  "upper_arm": f["upper_arm"], "forearm": f["forearm"], "thigh": f["thigh"],
                  "shank": f["shank"]}
    L0 = {k: v[5] * seg_factor.get(k, 1.0) for k, v in _DE_LEVA.items()}
    stack = sum(L0[k] for k in ("head", "upper_trunk", "mid_trunk", "lower_trunk", "thigh", "shank"))
    s = H * (1.0 - _ANKLE_HEIGHT) / stack
    c = s * _TOTAL_REF / (H * (1.0 - _ANKLE_HEIGHT))  # shape rescale of the widths (1 without factors)
    L = {k: v * s for k, v in L0.items()}
    ankle_h = _ANKLE_HEIGHT * H
    hip_w, sh_w = _HIP_HALF_WIDTH * H * f["hip_width"] * c, _SHOULDER_HALF_WIDTH * H * f["shoulder_width"] * c
    shoulder_drop = _SHOULDER_DROP * H * f["trunk"] * c
    foot_w = _FOOT_WIDTH * H
    r_c = _CONTACT_RADIUS * H
    pelvis_h = ankle_h + L["shank"] + L["thigh"]

    def seg(name, key, long_axis="z", direction=-1.0):
        """Link from de Leva row ``key``; CoM on the long axis, ``direction`` = +1 (segment
        extends along +axis from the joint) or -1 (along -axis)."""
        m_frac, com_frac, r_sag, r_tr, r_lo, _ = _DE_LEVA[key]
        mass = m_frac * M
        length = L[key]
        com = np.zeros(3)
        com[2 if long_axis == "z" else 0] = direction * com_frac * length
        return Link(name, mass, com, _inertia(mass, length, (r_sag, r_tr, r_lo), long_axis))

    links, joints, frames = [], [], []
    # --- trunk: pelvis (lower trunk) is the root, origin at the hip midpoint (MIDH)
    lt = _DE_LEVA["lower_trunk"]
    pelvis = Link("body", lt[0] * M, np.array([0.0, 0.0, (1.0 - lt[1]) * L["lower_trunk"]]),
                  _inertia(lt[0] * M, L["lower_trunk"], lt[2:5], "z"),
                  [Geom("box", (0.16 * H / 1.74, 2 * hip_w + 0.06 * H / 1.74, L["lower_trunk"] + 0.06 * H / 1.74),
                        (-0.01 * H, 0.0, 0.35 * L["lower_trunk"]))])
    links.append(pelvis)
    mt = seg("abdomen", "mid_trunk", direction=+1.0)
    mt.com[2] = (1.0 - _DE_LEVA["mid_trunk"][1]) * L["mid_trunk"]  # CoM measured from XYPH (distal end)
    mt.geoms = [Geom("box", (0.15 * H / 1.74, 0.26 * H / 1.74, L["mid_trunk"]), (0.0, 0.0, L["mid_trunk"] / 2))]
    links.append(mt)
    ut = seg("torso", "upper_trunk", direction=+1.0)
    ut.com[2] = (1.0 - _DE_LEVA["upper_trunk"][1]) * L["upper_trunk"]  # CoM measured from CERV
    ut.geoms = [Geom("box", (0.17 * H / 1.74, 0.30 * H / 1.74, L["upper_trunk"]), (0.0, 0.0, L["upper_trunk"] / 2))]
    links.append(ut)
    hd = seg("head", "head", direction=+1.0)
    hd.com[2] = (1.0 - _DE_LEVA["head"][1]) * L["head"]  # CoM measured from VERT
    hd.geoms = [Geom("sphere", (0.09 * H / 1.74,), (0.02 * H / 1.74, 0.0, 0.13 * H / 1.74))]
    links.append(hd)
    joints.append(Joint("body", "abdomen", np.array([0.0, 0.0, L["lower_trunk"]]),
                        _spine_hinges("lumbar", (-30, 60), (-30, 30), (-20, 20))))
    joints.append(Joint("abdomen", "torso", np.array([0.0, 0.0, L["mid_trunk"]]),
                        _spine_hinges("thoracic", (-25, 45), (-25, 25), (-35, 35))))
    joints.append(Joint("torso", "head", np.array([0.0, 0.0, L["upper_trunk"]]),
                        _spine_hinges("neck", (-60, 70), (-45, 45), (-80, 80))))

    for side, sy in (("l", 1.0), ("r", -1.0)):
        # --- arm: shoulder (3), elbow flexion + forearm pronation (2), wrist (2)
        ua = seg(f"{side}_upper_arm", "upper_arm")
        ua.geoms = [Geom("cylinder", (0.045 * H / 1.74, L["upper_arm"]), (0.0, 0.0, -L["upper_arm"] / 2))]
        fa = seg(f"{side}_forearm", "forearm")
        fa.geoms = [Geom("cylinder", (0.037 * H / 1.74, L["forearm"]), (0.0, 0.0, -L["forearm"] / 2))]
        hn = seg(f"{side}_hand", "hand")
        hn.geoms = [Geom("box", (0.09 * H / 1.74, 0.03 * H / 1.74, 1.6 * L["hand"]), (0.0, 0.0, -0.8 * L["hand"]))]
        links += [ua, fa, hn]
        joints.append(Joint("torso", f"{side}_upper_arm",
                            np.array([0.0, sy * sh_w, L["upper_trunk"] - shoulder_drop]), [
                                (f"{side}_shoulder_flexion", np.array([0.0, -1.0, 0.0]), _deg(-60, 180)),
                                (f"{side}_shoulder_abduction", np.array([sy, 0.0, 0.0]), _deg(-30, 180)),
                                (f"{side}_shoulder_rotation", np.array([0.0, 0.0, sy]), _deg(-90, 90))]))
        joints.append(Joint(f"{side}_upper_arm", f"{side}_forearm", np.array([0.0, 0.0, -L["upper_arm"]]), [
            (f"{side}_elbow_flexion", np.array([0.0, -1.0, 0.0]), _deg(-5, 150)),
            (f"{side}_forearm_pronation", np.array([0.0, 0.0, sy]), _deg(-90, 90))]))
        joints.append(Joint(f"{side}_forearm", f"{side}_hand", np.array([0.0, 0.0, -L["forearm"]]), [
            (f"{side}_wrist_flexion", np.array([sy, 0.0, 0.0]), _deg(-70, 80)),
            (f"{side}_wrist_deviation", np.array([0.0, 1.0, 0.0]), _deg(-30, 25))]))
        # --- leg: hip (3), knee (1), ankle (2)
        th = seg(f"{side}_thigh", "thigh")
        th.geoms = [Geom("cylinder", (0.075 * H / 1.74, L["thigh"]), (0.0, 0.0, -L["thigh"] / 2))]
        sh = seg(f"{side}_shank", "shank")
        sh.geoms = [Geom("cylinder", (0.05 * H / 1.74, L["shank"]), (0.0, 0.0, -L["shank"] / 2))]
        # foot: origin at the ankle joint, long axis x; CoM 44.15 % of HEEL-TTIP from the heel
        fm = _DE_LEVA["foot"]
        heel_x = -_HEEL_BACK * L["foot"]
        ft = Link(f"{side}_foot", fm[0] * M,
                  np.array([heel_x + fm[1] * L["foot"], 0.0, -0.5 * ankle_h]),
                  _inertia(fm[0] * M, L["foot"], fm[2:5], "x"))
        # the foot's collision proxies: a sole box above the contact spheres plus the two
        # contact spheres (heel, forefoot) whose lowest point touches the floor at q = 0
        sole_len = L["foot"] - 2 * r_c
        ft.geoms = [Geom("box", (sole_len, 0.8 * foot_w, 0.5 * ankle_h),
                         (heel_x + L["foot"] / 2, 0.0, -0.45 * ankle_h)),
                    _ContactGeom("sphere", (r_c,), (heel_x + r_c, 0.0, -ankle_h + r_c),
                                 contact_name=f"{side}_heel_sphere"),
                    _ContactGeom("sphere", (r_c,), (heel_x + _FOREFOOT_AT * L["foot"], 0.0, -ankle_h + r_c),
                                 contact_name=f"{side}_forefoot_sphere")]
        links += [th, sh, ft]
        joints.append(Joint("body", f"{side}_thigh", np.array([0.0, sy * hip_w, 0.0]), [
            (f"{side}_hip_flexion", np.array([0.0, -1.0, 0.0]), _deg(-20, 125)),
            (f"{side}_hip_abduction", np.array([sy, 0.0, 0.0]), _deg(-30, 50)),
            (f"{side}_hip_rotation", np.array([0.0, 0.0, sy]), _deg(-45, 45))]))
        joints.append(Joint(f"{side}_thigh", f"{side}_shank", np.array([0.0, 0.0, -L["thigh"]]), [
            (f"{side}_knee_flexion", np.array([0.0, 1.0, 0.0]), _deg(-5, 150))]))
        joints.append(Joint(f"{side}_shank", f"{side}_foot", np.array([0.0, 0.0, -L["shank"]]), [
            (f"{side}_ankle_flexion", np.array([0.0, -1.0, 0.0]), _deg(-50, 25)),  # dorsiflexion +
            (f"{side}_ankle_inversion", np.array([sy, 0.0, 0.0]), _deg(-25, 35))]))
        # contact frames on the sole (z = floor at q = 0), at the bottom of the contact spheres
        frames.append(Frame(f"{side}_heel", f"{side}_foot", np.array([heel_x + r_c, 0.0, -ankle_h])))
        frames.append(Frame(f"{side}_forefoot", f"{side}_foot",
                            np.array([heel_x + _FOREFOOT_AT * L["foot"], 0.0, -ankle_h])))

    landmarks = _landmarks(H, L, ankle_h, -_HEEL_BACK * L["foot"])
    frames.extend(landmarks.values())
    seg_len = {"body": L["lower_trunk"], "abdomen": L["mid_trunk"], "torso": L["upper_trunk"],
               "head": L["head"]}
    for side in "lr":
        for part in ("upper_arm", "forearm", "hand", "thigh", "shank", "foot"):
            seg_len[f"{side}_{part}"] = L[part]
    return BodyModel(p, links, joints, frames, landmarks, pelvis_h, seg_len)


def _spine_hinges(prefix: str, flexion, lateral, rotation) -> list:
    """Three hinges of a spinal/neck joint (limits in degrees): flexion (forward bend)
    about +y, lateral bend about +x, axial rotation about +z."""
    return [(f"{prefix}_flexion", np.array([0.0, 1.0, 0.0]), _deg(*flexion)),
            (f"{prefix}_lateral", np.array([1.0, 0.0, 0.0]), _deg(*lateral)),
            (f"{prefix}_rotation", np.array([0.0, 0.0, 1.0]), _deg(*rotation))]


def _landmarks(H: float, L: dict, ankle_h: float, heel_x: float) -> dict[int, Frame]:
    """BlazePose landmark -> (link, offset [m]) at the model's size.

    Joint-centre landmarks (shoulders, elbows, wrists, hips, knees, ankles) are placed at
    the joint centre: BlazePose's GHUM-derived landmarks approximate joint centres, the
    remaining offset (e.g. BlazePose hips sit slightly above/lateral of the true hip joint
    centre) is left to the kinematic fit's robust weights. Face, hand and foot landmarks are
    surface points with the offsets below (ratios of stature, chosen here from typical
    head/hand/foot proportions; x forward, y left, z up in the link frame at q = 0).
    """
    k = H / 1.74
    fr: dict[int, Frame] = {}

    def add(name, link, off):
        idx = BLAZEPOSE_NAMES.index(name)
        fr[idx] = Frame(f"lm_{name}", link, np.asarray(off, float))

    # head frame origin: cervicale (neck joint); vertex at +L['head']
    add("nose", "head", (0.105 * k, 0.0, 0.115 * k))
    for side, sy in (("left", 1.0), ("right", -1.0)):
        add(f"{side}_eye_inner", "head", (0.085 * k, sy * 0.016 * k, 0.145 * k))
        add(f"{side}_eye", "head", (0.082 * k, sy * 0.032 * k, 0.147 * k))
        add(f"{side}_eye_outer", "head", (0.075 * k, sy * 0.047 * k, 0.146 * k))
        add(f"{side}_ear", "head", (0.005 * k, sy * 0.075 * k, 0.125 * k))
        add(f"mouth_{side}", "head", (0.092 * k, sy * 0.024 * k, 0.075 * k))
        s = side[0]
        add(f"{side}_shoulder", f"{s}_upper_arm", (0.0, 0.0, 0.0))
        add(f"{side}_elbow", f"{s}_forearm", (0.0, 0.0, 0.0))
        add(f"{side}_wrist", f"{s}_hand", (0.0, 0.0, 0.0))
        # hand hangs with the palm towards the thigh: thumb forward (+x), fingers down (-z)
        add(f"{side}_index", f"{s}_hand", (0.025 * k, 0.0, -1.05 * L["hand"]))
        add(f"{side}_pinky", f"{s}_hand", (-0.030 * k, 0.0, -0.95 * L["hand"]))
        add(f"{side}_thumb", f"{s}_hand", (0.040 * k, 0.0, -0.45 * L["hand"]))
        add(f"{side}_hip", f"{s}_thigh", (0.0, 0.0, 0.0))
        add(f"{side}_knee", f"{s}_shank", (0.0, 0.0, 0.0))
        add(f"{side}_ankle", f"{s}_foot", (0.0, 0.0, 0.0))
        add(f"{side}_heel", f"{s}_foot", (heel_x, 0.0, -0.75 * ankle_h))
        add(f"{side}_foot_index", f"{s}_foot", (heel_x + L["foot"], 0.0, -0.8 * ankle_h))
    assert len(fr) == NUM_LANDMARKS
    return fr
