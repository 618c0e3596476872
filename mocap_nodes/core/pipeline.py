"""The per-camera processing pipeline after the keypoint stage, without ROS.

    KeypointFrame --(per person)--> Stage I kinematic fit (q_kin) --> Stage II contacts
                  --> Stage III physics (q_phys, tau, GRF, CoM, CoP, balance)

One :class:`MocapPipeline` per camera stream; it keeps one :class:`PersonPipeline` per
tracked person id (created on first sight, dropped after ``forget_after_s`` without
keypoints). The physics node, offline processing (``mocap-process``), the benchmarks and
the tests all run this same code; the ROS node only moves its inputs and outputs on and off
the wire.

The camera pose in the world (``T_world_cam``; world z up, floor at z = 0) comes from the
configuration (a full transform, or camera height + pitch + roll) or, with
``ground_mode="auto"``, from :class:`~.ground_plane.GroundPlaneEstimator` over the fitted
stance-foot points: the pipeline starts with the configured guess, and switches to the
estimate once its confidence reaches ``auto_min_confidence`` (the fit is re-based and the
physics state re-initialised then; counted in ``counters['ground_updates']``).

Contacts: the contact node's estimates are used when given (``contacts`` argument, matched
by person id); otherwise the geometric rule on the kinematic fit's sole points
(:class:`~.contacts.GeometricContactEstimator`) — counted in ``counters['geometric_contacts']``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Optional

import numpy as np

from .body_model import PROPORTION_BOUNDS, BodyModel, BodyParams, build_body
from .camera import check_transform
from .contacts import ContactEstimate, GeometricContactEstimator
from .errors import InputShapeError, InputValueError, ParameterError, check_int, check_number
from .ground_plane import GroundPlane, GroundPlaneEstimator
from .ids import MAX_TRACKED_PERSONS, PersonRoster
from .kinematic_fit import FitParams, FitResult, KinematicFitter
from .landmarks import arms_observed, feet_observed, sole_points_observed
from .physics import ContactState, PhysicsParams, PhysicsResult, PhysicsStage
from .scene import ExtraContact
from .types import CameraIntrinsics, FrameJumpGate, KeypointFrame, PersonKeypoints, StampGate

GROUND_MODES = ("transform", "height_pitch", "auto")


#: [m] the camera height assumed when none is given (height_pitch ground mode)
DEFAULT_CAMERA_HEIGHT_M = 1.3


#: [m] a person whose fitted root stays this close (horizontally) to where it was at the last
#: contact estimate, which said "stationary", keeps that estimate for contact_hold_stationary_s
STATIONARY_HOLD_RADIUS_M = 0.05

#: Stage III steps of a person not counted in ``PersonPipeline.timing["physics_steady_*"]``
#: (the benchmarks' "after warm-up" speed: first QP solves, caches)
STAGE3_WARMUP_STEPS = 25


@dataclass
class PipelineConfig:
    """Configuration of :class:`MocapPipeline`.

    height_m [m], mass_kg [kg]: the subject (one body model per person; all persons get the
      same parameters unless ``MocapPipeline.set_subject`` is called).
    ground_mode: "transform" (``T_world_cam`` given), "height_pitch" (``camera_height_m``
      [m], ``camera_pitch_rad`` [rad, down positive], ``camera_roll_rad`` [rad]) or "auto"
      (start from height_pitch, then the automatic floor estimate).
    auto_min_confidence: confidence of the automatic estimate needed to adopt it (0.6: walking-
      like support reaches it; people standing in place give 0.1-0.35 with 1.4-4.6 deg normal
      error, which is not adopted — set the camera pose by parameters in such scenes).
    auto_update_period_s [s]: how often the automatic estimate is recomputed.
    fit, physics: the stage parameters (dissertation defaults, see their docstrings).
    forget_after_s [s]: a person unseen for longer is dropped (state freed); also one last
      seen more than this *after* the current stamp (stamps went back: a bag loop); either
      only once it has been missing from ids.FORGET_MIN_FRAMES frames (one stray stamp forgets
      nobody).
    max_persons: persons tracked at once (1..MAX_TRACKED_PERSONS). A new person beyond it
      takes the place of the one seen longest ago (counted ``evicted``); one that finds every
      place taken by a person of the same frame is skipped (counted ``too_many_persons``).
      Ids are not reused, so without a bound a stream of new ids would grow the state (and a
      node's topics) until ``forget_after_s``.
    contact_warmup_s [s]: for this long after a person's first frame (and after every
      (re-)initialisation of the fit on a frame without a valid Stage II estimate: a stamp
      jump, a gap), until the first valid Stage II estimate arrives (the contact node fills
      its window, its per-person topic is being connected), Stage III passes the kinematic
      estimate through (fallback "passthrough", status "waiting for contacts", counter
      ``contact_warmup_frames``) instead of simulating with the geometric rule on the fit's
      first, floating feet; afterwards a missing estimate falls back to the geometric rule.
      0 = off.
    contact_hold_s [s]: a frame without a valid Stage II estimate after the person has had
      one (the contact stream interrupted: frames lost between processes, a contact node
      behind) reuses the last valid estimate while it is at most this old (contacts source
      "held", counter ``contacts_held``; also for Stage I's E_floor); older, the geometric
      rule takes over (and never across a frame gap above ``physics.max_gap_s``, after which
      Stage III restarts and waits for fresh contacts). From
      monocular input the geometric rule on the fit's feet often sees
      no contact at all (their jitter exceeds its 5 cm/s), and the simulated person then
      falls (measured: a standing person with 0 N on both feet and 250 N m joint torques).
      Either way the frame's ``contacts_interrupted`` is set. 0 = off.
    contact_hold_stationary_s [s]: the same bridge while the last estimate said the person
      stands still and the fitted root has stayed within STATIONARY_HOLD_RADIUS_M (5 cm) of
      where it was then (a person standing near the robot keeps its feet where they were);
      never shorter than ``contact_hold_s``; with ``contact_hold_s`` 0 no estimate is held.
    unobserved_feet_passthrough_s [s]: once no foot of a person has been observed
      (:attr:`PersonState.feet_observed` none: an upper-body view, feet behind a table) for
      this long, Stage III passes the kinematic estimate through (fallback "passthrough",
      status "no foot observed", forces NaN, counter ``feet_unobserved_passthrough``) until a
      foot has been observed for as long again; then it re-initialises from the fit.
      Simulated on guessed legs,
      Stage III held the guessed feet on the floor and the upper body followed the images
      worse than the fit does (bench study ``feet_out_of_view``: upper-body MPJPE 75 vs 49
      mm), and its per-foot forces were the guess's (29 % BW). The first frames without an
      observed foot are still simulated, and a foot at the image border that flickers in or
      out does not restart Stage III every few frames. Frames with scene support contacts (a
      seat: the scene node) are simulated all the same. None = always simulate.
    """
    height_m: float = 1.70
    mass_kg: float = 70.0
    ground_mode: str = "height_pitch"
    T_world_cam: Optional[np.ndarray] = None
    camera_height_m: float = DEFAULT_CAMERA_HEIGHT_M
    camera_pitch_rad: float = 0.0
    camera_roll_rad: float = 0.0
    auto_min_confidence: float = 0.6
    auto_update_period_s: float = 1.0
    fit: FitParams = field(default_factory=FitParams)
    physics: PhysicsParams = field(default_factory=PhysicsParams)
    forget_after_s: float = 5.0
    contact_warmup_s: float = 0.5
    contact_hold_s: float = 0.5
    contact_hold_stationary_s: float = 5.0
    max_persons: int = 16
    unobserved_feet_passthrough_s: Optional[float] = 0.2

    def validated(self) -> "PipelineConfig":
        # the subject: the body model's accepted ranges (BodyParams.validated), checked here
        # so a bad value is one clear error up front, not a rejected frame per person
        BodyParams(self.height_m, self.mass_kg, "subject").validated()
        if self.ground_mode not in GROUND_MODES:
            raise ParameterError(f"ground_mode: expected one of {GROUND_MODES}, got {self.ground_mode!r}")
        if self.ground_mode == "transform" and self.T_world_cam is None:
            raise ParameterError("ground_mode 'transform' needs T_world_cam (4x4)")
        if self.ground_mode != "transform":  # the camera pose comes from these
            check_number("camera_height_m", self.camera_height_m, 0.0, low_open=True)
            check_number("camera_pitch_rad", self.camera_pitch_rad, -math.pi / 2, math.pi / 2)
            check_number("camera_roll_rad", self.camera_roll_rad, -math.pi, math.pi)
        for name in ("auto_update_period_s", "forget_after_s"):
            check_number(name, getattr(self, name), 0.0, low_open=True)
        check_int("max_persons", self.max_persons, 1, MAX_TRACKED_PERSONS)
        check_number("contact_warmup_s", self.contact_warmup_s, 0.0)
        check_number("contact_hold_s", self.contact_hold_s, 0.0)
        check_number("contact_hold_stationary_s", self.contact_hold_stationary_s, 0.0)
        if self.unobserved_feet_passthrough_s is not None:
            check_number("unobserved_feet_passthrough_s", self.unobserved_feet_passthrough_s, 0.0)
        check_number("auto_min_confidence", self.auto_min_confidence, 0.0, 1.0)
        self.fit.validated()
        self.physics.validated()
        return self

    def initial_ground(self) -> GroundPlane:
        if self.ground_mode == "transform":
            return GroundPlane.from_transform(np.asarray(self.T_world_cam, float))
        return GroundPlane.from_camera_height_pitch(self.camera_height_m, self.camera_pitch_rad,
                                                    self.camera_roll_rad)


#: Stage III's solver status on a frame passed through for want of an observed foot
#: (``PipelineConfig.unobserved_feet_passthrough_s``)
FEET_UNOBSERVED_STATUS = "no foot observed"


@dataclass
class PersonState:
    """All stage outputs of one person in one frame (``stamp_ns`` = the image stamp).

    ``fit``: Stage I result (``fit.q`` = q_kin, world frame); ``contacts``: the Stage II
    estimate used; ``contacts_source``: "node", "held" (the last valid one, within
    ``PipelineConfig.contact_hold_s``) or "geometric"; ``contacts_interrupted``: the person
    has had Stage II estimates and this frame has none (the stream is interrupted: the
    outputs are degraded); ``physics``: Stage III result (q_phys, tau, GRF, CoM, CoP,
    balance, solver status, fallback); ``T_world_cam``: the camera pose used;
    ``sole_observed`` (4,) bool: whether the camera saw each sole contact point's landmark
    (l_heel, l_forefoot, r_heel, r_forefoot; confident and inside the image,
    :func:`~mocap_nodes.core.landmarks.sole_points_observed` with
    ``FitParams.floor_min_confidence``); None = not known; ``arms_observed`` (2,) bool
    [left, right]: the elbow and wrist of each arm observed alike (an arm outside the image
    is the landmark model's guess); None = not known.
    """
    stamp_ns: int
    person_id: str
    fit: FitResult
    contacts: ContactEstimate
    contacts_source: str
    physics: PhysicsResult
    T_world_cam: np.ndarray
    contacts_interrupted: bool = False
    sole_observed: Optional[np.ndarray] = None
    arms_observed: Optional[np.ndarray] = None

    @property
    def feet_observed(self) -> Optional[np.ndarray]:
        """(2,) bool [left, right]: a foot is observed when its heel or forefoot point is
        (:func:`~mocap_nodes.core.landmarks.feet_observed`); None = not known. With no foot
        observed (an upper-body view, feet behind a table) the per-foot forces, the leg
        torques and the base of support are the landmark model's guess of the legs."""
        return None if self.sole_observed is None else feet_observed(self.sole_observed)

    @property
    def valid(self) -> bool:
        return bool(self.fit.valid) and self.physics.fallback != "hold"


@dataclass
class PipelineFrame:
    """Outputs of one processed image: one :class:`PersonState` per person seen;
    ``skipped``: person id -> (counter, why) for a person of the frame that has none: the
    pipeline counter it was counted in (``bad_person``: bad keypoints or an id the body model
    refuses; ``too_many_persons``; ``stamp_out_of_order``) and a short reason."""
    stamp_ns: int
    frame_id: str
    persons: list = field(default_factory=list)
    skipped: dict = field(default_factory=dict)


@dataclass
class SceneInput:
    """What the scene-contact stage (issue 8) tells Stage III about one person and frame.

    ``root_correction_world_m`` (3,) [m]: added to the kinematic root translation (the
    contact-guided localisation; the scene node's ``scene_correction``), None = none.
    Body-scene contacts (the scene node's ``scene_body_contacts`` points in contact, feet
    excluded): ``points_world_m`` (K, 3) [m] body surface points in the scene node's pose
    (= the corrected kinematic pose), ``body_normals_world`` (K, 3) outward body normals,
    ``signed_distance_m`` (K,) [m] to the scene (inside < 0), ``link_frames`` (K,)
    pinocchio frame names, ``probability`` (K,). The scene surface there is taken as the
    plane through ``x - d n_scene`` with ``n_scene = -n_body`` (touching surfaces face each
    other). At most ``max_per_link`` points per link (highest probability) are used.
    ``scale_ratio``: this pipeline's body height / the scene stage's model height (the
    correction was computed for the scene stage's own fit; see :func:`corrected_root`).
    """
    root_correction_world_m: Optional[np.ndarray] = None
    points_world_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    body_normals_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    signed_distance_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    link_frames: tuple = ()
    probability: np.ndarray = field(default_factory=lambda: np.zeros(0))
    max_per_link: int = 4
    scale_ratio: float = 1.0

    def check(self) -> None:
        """Raise :class:`InputValueError` unless the arrays have consistent shapes."""
        k = np.asarray(self.points_world_m).reshape(-1, 3).shape[0] if np.size(self.points_world_m) % 3 == 0 else -1
        sizes = (np.size(self.body_normals_world) // 3 if np.size(self.body_normals_world) % 3 == 0 else -2,
                 np.size(self.signed_distance_m), np.size(self.probability), len(self.link_frames))
        if k < 0 or any(n != k for n in sizes):
            raise InputValueError(f"scene contacts: inconsistent sizes points {k}, normals/distances/"
                                  f"probabilities/links {sizes}")
        if self.root_correction_world_m is not None and np.size(self.root_correction_world_m) != 3:
            raise InputValueError(f"scene root correction: expected 3 values, got {np.size(self.root_correction_world_m)}")
        try:
            ratio = float(self.scale_ratio)
        except (TypeError, ValueError):
            ratio = math.nan
        if not (math.isfinite(ratio) and ratio > 0):
            raise InputValueError(f"scene scale_ratio: expected > 0, got {self.scale_ratio!r}")
        if not all(isinstance(f, str) for f in self.link_frames):
            raise InputValueError(f"scene contacts: link_frames must be frame names, got {self.link_frames!r}")
        if isinstance(self.max_per_link, bool) or not isinstance(self.max_per_link, int) or self.max_per_link < 1:
            raise InputValueError(f"scene contacts: max_per_link must be an integer >= 1, got {self.max_per_link!r}")


def corrected_root(root_kin_world: np.ndarray, correction_world: np.ndarray, camera_world: np.ndarray,
                   scale_ratio: float = 1.0) -> np.ndarray:
    """Root [m, world] after the scene stage's translation correction. The correction was
    computed for a fit of the scene stage's model; a fit of a body ``scale_ratio`` times as
    tall puts the root ``scale_ratio`` times as far from the camera along the same ray, so the
    part of the correction that this already contains, ``(1 - 1/s) (root - camera)``, is
    removed (s = 1: plain addition)."""
    r = np.asarray(root_kin_world, float)
    s = float(scale_ratio)
    return r + np.asarray(correction_world, float) - (1.0 - 1.0 / s) * (r - np.asarray(camera_world, float))


#: A scene root correction may move the root by at most max(MIN, FRACTION x its distance to
#: the camera) [m]: what the monocular depth error can be (it grows with the distance; the
#: scene stage's scale bounds 0.75..1.3 alone move the root by up to 33 % of it before the
#: physics node adopts the scale).
MAX_ROOT_CORRECTION_MIN_M = 1.0
MAX_ROOT_CORRECTION_DEPTH_FRACTION = 0.5


def plausible_root_correction(root_kin_world: np.ndarray, root_world_m: np.ndarray, camera_world: np.ndarray,
                              plane) -> bool:
    """Whether the scene-corrected root ``root_world_m`` [m] may replace the kinematic root: all
    finite, moved by at most ``max(MAX_ROOT_CORRECTION_MIN_M, MAX_ROOT_CORRECTION_DEPTH_FRACTION
    x |root - camera|)`` and not below the floor ``plane`` (a :class:`.balance.FloorPlane`)."""
    r0, r1, cam = (np.asarray(v, float).reshape(3) for v in (root_kin_world, root_world_m, camera_world))
    if not (np.all(np.isfinite(r0)) and np.all(np.isfinite(r1))):
        return False
    limit = max(MAX_ROOT_CORRECTION_MIN_M, MAX_ROOT_CORRECTION_DEPTH_FRACTION * float(np.linalg.norm(r0 - cam)))
    return float(np.linalg.norm(r1 - r0)) <= limit and float(plane.height(r1)) >= 0.0


def scene_contact_points(model, data, q: np.ndarray, scene: SceneInput) -> list:
    """:class:`~.scene.ExtraContact` list (the physics stage's ``extra_contacts``) of
    ``scene`` at configuration ``q`` (pinocchio
    ``model``/``data``): each body point expressed in its link frame at ``q``. Points with
    non-finite values or unknown frames are skipped (the physics stage counts what it
    rejects; this pre-selection only keeps the best ``max_per_link`` per link).
    ``scene`` must pass :meth:`SceneInput.check`."""
    import pinocchio as pin
    X = np.asarray(scene.points_world_m, float).reshape(-1, 3)
    if X.shape[0] == 0:
        return []
    N = np.asarray(scene.body_normals_world, float).reshape(-1, 3)
    d = np.asarray(scene.signed_distance_m, float).reshape(-1)
    pr = np.asarray(scene.probability, float).reshape(-1)
    links = list(scene.link_frames)
    pin.framesForwardKinematics(model, data, np.asarray(q, float))
    by_link: dict = {}
    for i in np.argsort(-np.nan_to_num(pr, nan=-1.0)):
        if not (np.all(np.isfinite(X[i])) and np.all(np.isfinite(N[i])) and math.isfinite(d[i])):
            continue
        if len(by_link.setdefault(links[i], [])) < scene.max_per_link:
            by_link[links[i]].append(i)
    out = []
    for link, idx in by_link.items():
        if not model.existFrame(link):
            continue
        oMf = data.oMf[model.getFrameId(link)]
        for i in idx:
            n_scene = -N[i] / max(float(np.linalg.norm(N[i])), 1e-12)
            out.append(ExtraContact(link, tuple(oMf.rotation.T @ (X[i] - oMf.translation)), tuple(n_scene),
                                    tuple(X[i] - d[i] * n_scene), float(pr[i])))
    return out


class PersonPipeline:
    """Stage I + II (geometric fallback) + III for one person."""

    def __init__(self, person_id: str, body: BodyModel, config: PipelineConfig):
        self.person_id = person_id
        self.body = body
        self.config = config
        self.fitter = KinematicFitter(body, config.fit)
        self.physics = PhysicsStage(body, config.physics)
        self.geometric = GeometricContactEstimator(reference_height_m=np.zeros(4))
        self._scene_data = body.pinocchio[0].createData()
        self.stamps = StampGate(config.physics.max_gap_s)  # the frame-order rule (holds_back)
        self.first_stamp_ns: Optional[int] = None
        self.contacts_ready = False  #: a valid Stage II estimate has arrived for this person
        self._last_node_contacts: Optional[ContactEstimate] = None  # the last valid Stage II estimate
        self._had_node_contacts = False  # any valid Stage II estimate so far (the stream exists)
        self._root_at_contacts: Optional[np.ndarray] = None  # [m, world] the fit's root at that frame
        self._last_fit_root: Optional[np.ndarray] = None     # [m, world] the last valid fit's root
        # the unobserved-feet passthrough (PipelineConfig.unobserved_feet_passthrough_s): the first
        # stamp of the current run of frames without / with an observed foot, and whether it is on
        self._feet_unseen_since_ns: Optional[int] = None
        self._feet_seen_since_ns: Optional[int] = None
        self._feet_passthrough = False
        self.proportions_adopted = False  #: the body carries the fitter's calibrated proportions
        #: cumulative wall time per stage [s] and frames (diagnostics, benchmarks);
        #: ``physics_steady_s`` / ``physics_steady_frames``: Stage III simulation steps after
        #: the person's first :data:`STAGE3_WARMUP_STEPS` (no passthrough frames)
        self.timing = {"fit_s": 0.0, "contacts_s": 0.0, "physics_s": 0.0, "frames": 0,
                       "physics_steady_s": 0.0, "physics_steady_frames": 0}
        self._physics_steps = 0

    def restart_physics(self) -> None:
        """Drop the physics state (it re-initialises from the next kinematic fit)."""
        self.physics = PhysicsStage(self.body, self.config.physics)

    def _adopt_proportions(self, counters: dict) -> None:
        """Rebuild the body with the fitter's calibrated proportions (``FitParams.
        calibrate_bone_lengths``, once its calibration is done): same stature and mass; the
        fit goes on with its state, physics restarts from the next kinematic fit. Once per
        person: a later fitter reset (stamp going backwards) calibrates again, for the
        diagnostics only; the adopted body stays ("then fixed")."""
        self.proportions_adopted = True
        if all(f == 1.0 for f in self.fitter.calibration.proportions.values()):
            return  # nothing measured (too few samples): keep the body, no physics restart
        current = self.body.params.proportion
        lo, hi = PROPORTION_BOUNDS
        new = {k: float(np.clip(current[k] * f, lo, hi)) for k, f in self.fitter.calibration.proportions.items()}
        p = self.body.params
        self.body = build_body(p.height_m, p.mass_kg, p.person_id, new)
        self.fitter.set_body(self.body)
        self.restart_physics()
        self._scene_data = self.body.pinocchio[0].createData()
        counters["bone_calibrations"] += 1

    def _hold_limit_s(self, last: ContactEstimate) -> float:
        """[s] how long ``last`` (the last valid Stage II estimate) may bridge an interrupted
        contact stream: ``contact_hold_s``; ``contact_hold_stationary_s`` while it said the
        person stands still and the fit's root has stayed within
        :data:`STATIONARY_HOLD_RADIUS_M` (horizontally) of where it was then."""
        cfg = self.config
        a, b = self._root_at_contacts, self._last_fit_root
        if (cfg.contact_hold_s > 0 and last.stationary and a is not None and b is not None
                and float(np.hypot(*(b[:2] - a[:2]))) <= STATIONARY_HOLD_RADIUS_M):
            return max(cfg.contact_hold_s, cfg.contact_hold_stationary_s)
        return cfg.contact_hold_s

    def _unobserved_feet_passthrough(self, stamp_ns: int, seen: bool) -> bool:
        """Whether this frame is passed through for want of an observed foot: once no foot has
        been observed for ``unobserved_feet_passthrough_s``, until one has been observed for
        as long again (a foot at the image border that flickers in or out does not restart
        Stage III every few frames). Stamps going back restart the timing."""
        limit = self.config.unobserved_feet_passthrough_s
        if limit is None:
            self._feet_passthrough = False
            return False
        if seen:
            self._feet_unseen_since_ns = None
            since = self._feet_seen_since_ns
            if since is None or stamp_ns < since:
                since = self._feet_seen_since_ns = stamp_ns
            if self._feet_passthrough and (stamp_ns - since) * 1e-9 >= limit:
                self._feet_passthrough = False
        else:
            self._feet_seen_since_ns = None
            since = self._feet_unseen_since_ns
            if since is None or stamp_ns < since:
                since = self._feet_unseen_since_ns = stamp_ns
            if (stamp_ns - since) * 1e-9 >= limit:
                self._feet_passthrough = True
        return self._feet_passthrough

    def detached(self) -> "PersonPipeline":
        """A fresh pipeline of this person's body that starts with this one's input scale
        (fixed), for one frame processed on its own (:meth:`MocapPipeline.process`: a frame
        stamped far ahead of the frame stream); this pipeline's state is left as it is."""
        other = PersonPipeline(self.person_id, self.body, self.config)
        cal = self.fitter.calibration
        if cal.done or cal.frames_used > 0:
            other.fitter.calibration = replace(cal, done=True, bone_ratio=dict(cal.bone_ratio))
        other.proportions_adopted = True  # the body is this person's; nothing to rebuild
        other._had_node_contacts = self._had_node_contacts  # a missing estimate is an interruption
        other._feet_passthrough = self._feet_passthrough  # feet out of view: passed through there too
        return other

    @property
    def last_stamp_ns(self) -> Optional[int]:
        """[ns] stamp of this person's last processed frame (None before the first)."""
        return self.stamps.last_ns

    def holds_back(self, stamp_ns: int) -> bool:
        """Whether the frame at ``stamp_ns`` is skipped as out of order
        (:class:`~mocap_nodes.core.types.StampGate`, with :attr:`PhysicsParams.max_gap_s`):
        a single reordered or repeated frame is held back; a second one in a row goes to
        :meth:`step`, which restarts the fit (``stamp_backwards``). A frame stamped far ahead
        of the frame stream never reaches this pipeline's state (:meth:`MocapPipeline.process`),
        so the frame after it, back on the timeline, simply goes on."""
        return self.stamps.holds_back(stamp_ns)

    def step(self, stamp_ns: int, kp: PersonKeypoints, intrinsics: CameraIntrinsics,
             T_world_cam: np.ndarray, contacts: Optional[ContactEstimate],
             counters: dict, scene: Optional[SceneInput] = None,
             hand_load_world_N: Optional[np.ndarray] = None, camera_moves: bool = False) -> PersonState:
        """One frame of this person: Stage I fit of ``kp`` (pixels with ``intrinsics``, camera
        pose ``T_world_cam`` (4, 4), world <- camera optical), Stage II contacts (``contacts``
        from the contact node when valid, else the geometric rule on the fit), Stage III
        physics; ``scene`` (the scene stage's correction / contacts) and ``hand_load_world_N``
        (2, 3) [N, world] (held-object forces on the palms) are optional; ``camera_moves``:
        the camera pose changes from frame to frame (TF). ``stamp_ns`` [ns] must increase: a
        stamp not after the previous one restarts the fit (counted ``stamp_backwards`` in
        ``counters``, the pipeline's counter dict, which this updates). Returns the frame's
        :class:`PersonState`; the stages' fallbacks are in it, nothing raises for bad values."""
        stamp_s = stamp_ns * 1e-9
        dt_s = float("nan") if self.last_stamp_ns is None else (stamp_ns - self.last_stamp_ns) * 1e-9
        if not self.stamps.after_last(stamp_ns):
            # the fitter needs strictly increasing stamps: restart it (physics re-inits itself)
            counters["stamp_backwards"] += 1
            self.fitter.reset()
        self.stamps.accept(stamp_ns)
        valid_contacts = contacts is not None and bool(contacts.valid)
        last = self._last_node_contacts
        self._had_node_contacts |= valid_contacts
        interrupted = not valid_contacts and self._had_node_contacts
        if last is not None and math.isfinite(dt_s) and dt_s > self.config.physics.max_gap_s:
            last = self._last_node_contacts = None  # a gap Stage III restarts on: fresh contacts only
        held = None
        if valid_contacts:
            self._last_node_contacts = contacts
        elif last is not None and 0 < (stamp_ns - last.stamp_ns) * 1e-9 <= self._hold_limit_s(last):
            held = replace(last, stamp_ns=stamp_ns)  # the stream interrupted: bridge it
        t0 = time.perf_counter()
        # Stage II contacts for the fit's E_floor: only the contact node's (or the last of them,
        # held), which come from the keypoints; the geometric rule reads the fit's own sole
        # heights, so feeding its flags back would hold any flagged foot on the floor for good
        external = contacts if valid_contacts else held
        flags = np.asarray(external.contact, bool) if external is not None else None
        fit = self.fitter.fit(kp, intrinsics, T_world_cam, stamp_s, contact_flags=flags, camera_moves=camera_moves)
        if fit.jumped:
            counters["fit_jumps"] += 1  # another person under this id? Stage III re-initialises too
        if self.fitter.calibration.proportions is not None and not self.proportions_adopted:
            self._adopt_proportions(counters)
        if fit.valid and np.all(np.isfinite(fit.q[:3])):
            self._last_fit_root = fit.q[:3].copy()
            if valid_contacts:
                self._root_at_contacts = self._last_fit_root
        t1 = time.perf_counter()
        # the contact warm-up (re)starts with the fit: its first frames float, and the contact
        # node's window restarts on the same gaps and stamp jumps
        if self.first_stamp_ns is None or (fit.reinitialised and external is None):
            self.first_stamp_ns, self.contacts_ready = stamp_ns, False
        self.contacts_ready |= valid_contacts
        source = "node"
        if held is not None:
            source, contacts = "held", held
            counters["contacts_held"] += 1
        elif not valid_contacts:
            source = "geometric"
            counters["geometric_contacts"] += 1
            if fit.valid and np.all(np.isfinite(fit.q)):
                feet = self.fitter.contact_points_world(fit.q)
                contacts = self.geometric.update(stamp_ns, feet, fit.q[:3], self.person_id)
            else:
                contacts = ContactEstimate(stamp_ns, self.person_id, np.zeros(4), np.zeros(4, bool),
                                           0.0, False, False, np.full((4, 3), np.nan))
        conf = float(np.mean(kp.confidence)) if fit.valid else 0.0
        sole_seen = sole_points_observed(kp.confidence, kp.uv_px, (intrinsics.width, intrinsics.height),
                                         self.fitter.params.floor_min_confidence)
        feet_seen = feet_observed(sole_seen)
        if not feet_seen.any():
            counters["no_foot_observed"] += 1
        feet_gone = self._unobserved_feet_passthrough(stamp_ns, bool(feet_seen.any()))
        q_kin = fit.q if np.all(np.isfinite(fit.q)) else np.full(self.body.nq, np.nan)
        qd_kin = fit.qd if fit.valid and np.all(np.isfinite(fit.qd)) else None
        extra = None
        if scene is not None and np.all(np.isfinite(q_kin)):
            corr = scene.root_correction_world_m
            if corr is not None:
                corr = np.asarray(corr, float).reshape(3)
                root = corrected_root(q_kin[:3], corr, T_world_cam[:3, 3], scene.scale_ratio)
                if plausible_root_correction(q_kin[:3], root, T_world_cam[:3, 3], self.physics.plane):
                    q_kin = q_kin.copy()
                    q_kin[:3] = root
                    counters["scene_corrections"] += 1
                else:
                    counters["scene_correction_refused"] += 1
            extra = scene_contact_points(self.body.pinocchio[0], self._scene_data, q_kin, scene) or None
            if extra:
                counters["scene_contact_frames"] += 1
        t2 = time.perf_counter()
        if not (fit.valid and np.all(np.isfinite(q_kin))):  # no valid Stage I fit: nothing to simulate towards
            phys = self.physics.hold(dt_s, "no valid kinematic fit")
            stepped = False
        elif (not self.contacts_ready and fit.valid
                and (stamp_ns - self.first_stamp_ns) * 1e-9 < self.config.contact_warmup_s):
            counters["contact_warmup_frames"] += 1
            phys = self.physics.passthrough(q_kin, qd_kin, "waiting for contacts")
            stepped = False
        elif feet_gone and extra is None:  # scene supports (a seat) still carry the body: simulated
            counters["feet_unobserved_passthrough"] += 1
            phys = self.physics.passthrough(q_kin, qd_kin, FEET_UNOBSERVED_STATUS)
            stepped = False
        else:
            phys = self.physics.step(q_kin, qd_kin, ContactState(contacts.prob.astype(float)), dt_s,
                                     bool(contacts.stationary), confidence=conf, extra_contacts=extra,
                                     camera_position_world_m=T_world_cam[:3, 3],
                                     hand_load_world_N=hand_load_world_N, feet_observed=feet_seen)
            stepped = True
        t3 = time.perf_counter()
        tm = self.timing
        tm["fit_s"] += t1 - t0
        tm["contacts_s"] += t2 - t1
        tm["physics_s"] += t3 - t2
        tm["frames"] += 1
        if stepped:
            self._physics_steps += 1
            if self._physics_steps > STAGE3_WARMUP_STEPS:
                tm["physics_steady_s"] += t3 - t2
                tm["physics_steady_frames"] += 1
        arms = arms_observed(kp.confidence, kp.uv_px, (intrinsics.width, intrinsics.height),
                             self.fitter.params.floor_min_confidence)
        return PersonState(stamp_ns, self.person_id, fit, contacts, source, phys, T_world_cam.copy(), interrupted,
                           sole_seen, arms)


class MocapPipeline:
    """Runs :class:`PersonPipeline` for every person of each :class:`KeypointFrame`."""

    def __init__(self, config: Optional[PipelineConfig] = None):
        self.config = (config or PipelineConfig()).validated()
        self.ground = self.config.initial_ground()
        self.T_world_cam = self.ground.T_world_cam()
        self.ground_estimator = GroundPlaneEstimator() if self.config.ground_mode == "auto" else None
        self._last_ground_update_ns: Optional[int] = None
        self._last_ground_estimate = None  # the latest auto GroundPlaneEstimate (accepted or not)
        self.persons: dict[str, PersonPipeline] = {}
        self.roster = PersonRoster(self.config.max_persons, self.config.forget_after_s)  # whose state is kept
        self._bodies: dict[str, BodyModel] = {}
        self.counters = {"frames": 0, "persons": 0, "no_intrinsics": 0, "geometric_contacts": 0,
                         "stamp_backwards": 0, "ground_updates": 0, "forgotten": 0, "bad_person": 0,
                         "scene_corrections": 0, "scene_correction_refused": 0, "scene_contact_frames": 0,
                         "bad_scene_input": 0, "evicted": 0, "too_many_persons": 0,
                         "subject_changes": 0, "contact_warmup_frames": 0, "bone_calibrations": 0,
                         "bad_contact_input": 0, "duplicate_person": 0, "stamp_out_of_order": 0,
                         "contacts_held": 0, "fit_jumps": 0, "stamp_ahead": 0,
                         "stamp_ahead_new_person": 0, "no_foot_observed": 0, "feet_unobserved_passthrough": 0}
        #: the frame stream's rule for a stamp far ahead (:meth:`process`)
        self._stream = FrameJumpGate(self.config.physics.max_gap_s)

    def frame_received(self, stamp_ns: int) -> None:
        """Record a frame's stamp [ns] as it arrives, before a queue may drop it (thread-safe):
        a frame is then judged far ahead against the frame that arrived before it, not the
        last one processed (:class:`~mocap_nodes.core.types.FrameJumpGate`). Callers that
        process every frame need not call it."""
        self._stream.received(stamp_ns)

    def warm_up(self) -> None:
        """Build the per-person stages once for a throwaway body, so that the imports, the QP
        solver plug-in and the model caches load at start-up and not on the first frame of
        the first person (measured: first frame 65 -> 34 ms; in a loaded process the stall
        dropped a second of frames)."""
        PersonPipeline("warm_up", build_body(self.config.height_m, self.config.mass_kg, "warm_up"), self.config)

    def set_subject(self, person_id: str, height_m: float, mass_kg: Optional[float] = None) -> BodyModel:
        """Give one person its own body model (stature [m], mass [kg], default the config's
        mass), e.g. from the scene stage's scale estimate; calibrated proportions the person's
        body has are kept (the new fit calibrates them again, relative to these). The person's
        fit and physics restart (state belongs to the old body). Raises ParameterError on bad
        values."""
        h = float(height_m)
        m = float(self.config.mass_kg if mass_kg is None else mass_kg)
        if not (math.isfinite(h) and h > 0 and math.isfinite(m) and m > 0):
            raise ParameterError(f"set_subject: expected height and mass > 0, got {height_m!r}, {mass_kg!r}")
        old = self.persons.get(person_id)
        body = build_body(h, m, person_id, old.body.params.proportions if old is not None else None)
        self._bodies[person_id] = body
        if person_id in self.persons:
            self.persons[person_id] = PersonPipeline(person_id, body, self.config)
        self.counters["subject_changes"] += 1
        return body

    def body_for(self, person_id: str) -> BodyModel:
        """The body model of a person (built once, named with the person id; rebuilt by
        :meth:`set_subject` and by the bone-length calibration)."""
        pp = self.persons.get(person_id)
        if pp is not None:
            return pp.body
        if person_id not in self._bodies:
            self._bodies[person_id] = build_body(self.config.height_m, self.config.mass_kg, person_id)
        return self._bodies[person_id]

    def process(self, frame: KeypointFrame, intrinsics: Optional[CameraIntrinsics],
                contacts: Optional[dict] = None, scene: Optional[dict] = None,
                hand_loads: Optional[dict] = None, T_world_cam: Optional[np.ndarray] = None) -> PipelineFrame:
        """Process one keypoint frame. ``contacts``: {person_id: ContactEstimate} from the
        contact node (None/missing ids -> geometric rule); ``scene``: {person_id:
        :class:`SceneInput`} from the scene-contact node (optional); ``hand_loads``:
        {person_id: (2, 3) forces [N, world] at the left / right palm}, e.g. a held object's
        weight from the mass node (:func:`mocap_nodes.core.physics.held_object_load`);
        ``T_world_cam`` (4, 4): this frame's camera pose, for a camera that moves in a fixed
        world (e.g. from TF; ground_mode "transform" only: the world's xy-plane must be the
        floor; the persons' world-frame state is kept across the move), kept until the next one (InputValueError / InputShapeError if not a rigid transform). Without
        intrinsics nothing can be fitted (metric world poses need the camera): the frame is
        counted and returns empty."""
        if T_world_cam is not None:
            if self.config.ground_mode != "transform":
                raise ParameterError(f"a per-frame T_world_cam needs ground_mode 'transform', "
                                     f"not {self.config.ground_mode!r}")
            T = check_transform("T_world_cam", T_world_cam).copy()
            ground = GroundPlane.from_transform(T)  # may refuse it: then nothing changes
            self.T_world_cam, self.ground = T, ground
        self.counters["frames"] += 1
        self.roster.begin_frame()
        out = PipelineFrame(frame.stamp_ns, frame.frame_id)
        if intrinsics is None:
            self.counters["no_intrinsics"] += 1
            return out
        # a frame stamped far ahead of the stream (a clock glitch or a time jump): its persons
        # on fresh pipelines, no person's state, roster place or floor estimate touched; the
        # next frame decides (back on the timeline: the persons go on; after it: they restart
        # there, as after any gap)
        apart = self._stream.jumped_ahead(frame.stamp_ns)
        if apart:
            self.counters["stamp_ahead"] += 1
        else:
            self._stream.accept(frame.stamp_ns)
        contacts, scene, hand_loads = contacts or {}, scene or {}, hand_loads or {}
        in_frame = {kp.person_id for kp in frame.persons}  # none of them makes room for a new one
        for kp in self._checked_persons(frame, out):
            pp = self._apart_pipeline(kp.person_id, out) if apart else self._person_pipeline(kp, in_frame, out)
            if pp is None:
                continue
            if not apart and pp.holds_back(frame.stamp_ns):
                self.counters["stamp_out_of_order"] += 1  # one frame older than the last: skipped
                self.roster.seen(kp.person_id, frame.stamp_ns)
                out.skipped[kp.person_id] = ("stamp_out_of_order", "a frame out of order (held back)")
                continue
            state = pp.step(frame.stamp_ns, kp, intrinsics, self.T_world_cam,
                            self._checked_contacts(contacts.get(kp.person_id)), self.counters,
                            self._checked_scene(scene.get(kp.person_id)), hand_loads.get(kp.person_id),
                            camera_moves=T_world_cam is not None)
            out.persons.append(state)
            if apart:
                continue
            self.roster.seen(kp.person_id, frame.stamp_ns)
            if self.ground_estimator is not None and state.fit.valid:
                self._feed_ground(pp, state)
        if not apart:
            self._maybe_update_ground(frame.stamp_ns)
            for pid in self.roster.forget(frame.stamp_ns):
                self._drop(pid)
                self.counters["forgotten"] += 1
        for st in out.persons:  # an id twice, one copy bad: the good copy was processed
            out.skipped.pop(st.person_id, None)
        return out

    def _checked_persons(self, frame: KeypointFrame, out: PipelineFrame):
        """The frame's persons with valid keypoints, each id once (the first); the others
        counted (``bad_person``, ``duplicate_person``) and noted in ``out.skipped``."""
        seen: set = set()
        for kp in frame.persons:
            try:
                kp.validate()
                kp.check_metric_extent()  # Stage I fits the body to the hip-relative 3D
            except (InputShapeError, InputValueError) as exc:
                self.counters["bad_person"] += 1  # wrong sizes or confidences: skip this person
                out.skipped.setdefault(kp.person_id, ("bad_person", f"bad keypoints ({exc})"))
                continue
            if kp.person_id in seen:
                self.counters["duplicate_person"] += 1  # one id twice in a frame: the first counts
                continue
            seen.add(kp.person_id)
            yield kp

    def _person_pipeline(self, kp: PersonKeypoints, in_frame: set, out: PipelineFrame) -> Optional[PersonPipeline]:
        """The person's pipeline; a new person is admitted to the roster (evicting the one
        seen longest ago when full), or skipped (None, noted in ``out.skipped``)."""
        pp = self.persons.get(kp.person_id)
        if pp is not None:
            return pp
        admitted, evicted = self.roster.admit(kp.person_id, in_frame)
        if evicted is not None:
            self._drop(evicted)
            self.counters["evicted"] += 1
        if not admitted:
            self.counters["too_many_persons"] += 1
            out.skipped[kp.person_id] = ("too_many_persons", "no place among max_persons")
            return None
        pp = self._new_pipeline(kp.person_id, out)
        if pp is None:
            self.roster.remove(kp.person_id)
            return None
        self.persons[kp.person_id] = pp
        self.counters["persons"] += 1
        return pp

    def _apart_pipeline(self, pid: str, out: PipelineFrame) -> Optional[PersonPipeline]:
        """A throwaway pipeline for a frame stamped far ahead: the person's own one
        :meth:`PersonPipeline.detached`; a person not tracked yet waits for the next frame
        (None, counted ``stamp_ahead_new_person``, noted in ``out.skipped``)."""
        pp = self.persons.get(pid)
        if pp is None:
            self.counters["stamp_ahead_new_person"] += 1
            out.skipped[pid] = ("stamp_ahead", "first seen in a frame stamped far ahead: waits for the next frame")
            return None
        return pp.detached()

    def _new_pipeline(self, pid: str, out: PipelineFrame) -> Optional[PersonPipeline]:
        """A new pipeline of the person's body, or None (noted) for an id the body model refuses."""
        try:
            return PersonPipeline(pid, self.body_for(pid), self.config)
        except ParameterError as exc:
            self.counters["bad_person"] += 1  # an id the body model refuses (e.g. "p-1")
            out.skipped[pid] = ("bad_person", f"id refused ({exc})")
            return None

    def _checked_scene(self, sc: Optional[SceneInput]) -> Optional[SceneInput]:
        """``sc``, or None (counted ``bad_scene_input``: run without it) for a malformed one."""
        if sc is None:
            return None
        try:
            sc.check()
        except InputValueError:
            self.counters["bad_scene_input"] += 1
            return None
        return sc

    def _checked_contacts(self, ce: Optional[ContactEstimate]) -> Optional[ContactEstimate]:
        """``ce`` with ``prob`` (4,) float in [0, 1] and ``contact`` (4,) bool arrays, or None (the
        geometric rule) for a malformed one, counted in ``bad_contact_input``."""
        if ce is None:
            return None
        try:
            prob = np.asarray(ce.prob, float).reshape(-1)
            flags = np.asarray(ce.contact, bool).reshape(-1)
            ok = prob.shape == flags.shape == (4,) and bool(np.all((prob >= 0.0) & (prob <= 1.0)))
        except (TypeError, ValueError, AttributeError):
            ok = False
        if not ok:
            self.counters["bad_contact_input"] += 1
            return None
        return replace(ce, prob=prob, contact=flags)

    # ------------------------------------------------------------------ ground plane
    def _feed_ground(self, pp: PersonPipeline, state: PersonState) -> None:
        feet_w = pp.fitter.contact_points_world(state.fit.q)
        T_cw = np.linalg.inv(self.T_world_cam)
        feet_c = feet_w @ T_cw[:3, :3].T + T_cw[:3, 3]
        used = np.asarray(state.contacts.contact, bool)
        if state.sole_observed is not None:  # not the landmark model's guess of a foot out of view
            used = used & state.sole_observed
        feet_c[~used] = np.nan
        self.ground_estimator.add_foot_points(feet_c)

    def _maybe_update_ground(self, stamp_ns: int) -> None:
        if self.ground_estimator is None:
            return
        period_ns = int(self.config.auto_update_period_s * 1e9)
        last = self._last_ground_update_ns
        if last is not None and abs(stamp_ns - last) < period_ns:  # more than a period back (a bag loop): due
            return
        self._last_ground_update_ns = stamp_ns
        est = self.ground_estimator.estimate(up_hint_cam=self.ground.normal_cam)
        self._last_ground_estimate = est
        if est.plane is None or est.confidence < self.config.auto_min_confidence:
            return
        # keep the world origin below the camera and x along the view (canonical frame)
        self.ground = est.plane
        self.T_world_cam = est.plane.T_world_cam()
        self.counters["ground_updates"] += 1
        for pp in self.persons.values():
            pp.restart_physics()  # its world-frame state belonged to the old floor

    def ground_status(self) -> dict:
        """The floor in use, for diagnostics: ``mode`` (ground_mode), ``source``
        ("parameters"; auto: "initial guess" until an estimate reached
        ``auto_min_confidence``, then "estimated"), ``confidence`` of the plane in use (1 for
        parameters, 0 for the initial guess), ``latest_estimate_confidence`` (auto: the last
        estimate's, accepted or not; None before the first) and ``latest_estimate_reason``
        (why that estimate has no plane, else None), ``camera_height_m`` [m] and
        ``camera_pitch_rad`` [rad] of the camera above that floor."""
        auto = self.ground_estimator is not None
        source = ("estimated" if self.counters["ground_updates"] else "initial guess") if auto else "parameters"
        last = self._last_ground_estimate
        return {"mode": self.config.ground_mode, "source": source,
                "confidence": 0.0 if source == "initial guess" else float(self.ground.confidence),
                "latest_estimate_confidence": None if last is None else float(last.confidence),
                "latest_estimate_reason": None if last is None or last.plane is not None else str(last.reason),
                "camera_height_m": float(self.ground.camera_height_m),
                "camera_pitch_rad": float(self.ground.pitch_rad)}

    def _drop(self, pid: str) -> None:
        """Free a person's state (evicted or forgotten: the roster no longer has it)."""
        self.roster.remove(pid)
        self.persons.pop(pid, None)
        self._bodies.pop(pid, None)


class FootWrenches:
    """Per-foot ground-reaction wrench in the foot link frames from the contact forces.

    ``compute(q, contact_force_world_N)`` -> (2, 6) [force [N], moment [N m] about the foot
    link origin (the ankle)] in ``l_foot_<id>`` / ``r_foot_<id>`` (the frames of the
    WrenchStamped messages); contact points in CONTACT_ORDER (l_heel, l_forefoot, r_heel,
    r_forefoot). NaN forces give NaN wrenches.
    """

    def __init__(self, body: BodyModel):
        import pinocchio as pin
        self._pin = pin
        self.model, _ = body.pinocchio
        self.data = self.model.createData()
        self.foot_frames = [body.name("l_foot"), body.name("r_foot")]
        self._foot_ids = [self.model.getFrameId(n) for n in self.foot_frames]
        self._contact_ids = [self.model.getFrameId(n) for n in body.contact_frame_names]

    def compute(self, q: np.ndarray, contact_force_world_N: np.ndarray,
                points_world_m: Optional[np.ndarray] = None) -> np.ndarray:
        """(2, 6) wrenches [N, N m] (left, right foot) in the foot links' frames (``l_foot`` /
        ``r_foot``): force and moment about the link origin (the ankle) of the four sole
        points' forces ``contact_force_world_N`` (4, 3) [N, world] at configuration ``q``,
        acting at ``points_world_m`` (4, 3) [m, world] (``PhysicsResult.contact_point_world_m``)
        or, if None, at the contact frames."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        f = np.asarray(contact_force_world_N, float).reshape(4, 3)
        pts = None if points_world_m is None else np.asarray(points_world_m, float).reshape(4, 3)
        out = np.zeros((2, 6))
        for side in range(2):
            M = self.data.oMf[self._foot_ids[side]]
            R, o = M.rotation, M.translation
            for k in (2 * side, 2 * side + 1):
                p = self.data.oMf[self._contact_ids[k]].translation if pts is None else pts[k]
                out[side, :3] += R.T @ f[k]
                out[side, 3:] += R.T @ np.cross(p - o, f[k])
        return out
