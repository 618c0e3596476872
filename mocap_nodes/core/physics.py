"""PhysCap Stage III: physically plausible global pose (dissertation 3.4.3, DESIGN.md §3).

Per video frame, given the kinematic estimate ``q_kin`` (Stage I) and the foot contact /
motion state (Stage II), :meth:`PhysicsStage.step` runs

1. pose correction of stationary, unbalanced targets (3.4.3.1, :class:`PoseCorrector`);
2. then ``n`` times (steps ii-v of 3.4.3):
   a. desired accelerations by the PD rule (eq. 3.4) with pinocchio.difference for the
      free flyer: ``qdd_des = qdd_kin + kp (q_kin (-) q) + kd (qd_kin - qd)``;
   b. contact refinement (eq. 3.5): point j is active if (flag_j and h_j < psi) or its
      contact sphere collides with the floor;
   c. GRF QP (eq. 3.6): ``min_l ||M_1 qdd_des + c_1 - J_1^T l||^2 + eps ||l||^2`` over the
      active points' forces in the linearised friction pyramid (eq. 2.5);
   d. pose QP (eq. 3.9): ``min ||qdd - qdd_des||^2 + tau^T W tau`` subject to the equation of
      motion ``M qdd - tau = J^T l - c`` and, per active point, ``0 <= v_n``,
      ``|v_t|, |v_b| <= sigma`` for the point velocity ``J_j (qd + phi qdd)`` (eq. 3.8);
   e. semi-implicit Euler (eq. 3.1): ``qd += phi qdd``, ``q = integrate(q, phi qd)``.

Dynamics come from pinocchio (CRBA, non-linear effects, frame Jacobians); both QPs are
casadi ``conic`` problems built once (:class:`~mocap_nodes.core.physics_qp.DenseQP`).

Implementation notes (where this differs from, or makes precise, the dissertation):

* ``J^T G lambda``: with point-contact Jacobians (linear rows, world-aligned) ``J_j^T f_j``
  is exactly the generalised force of the point force ``f_j``; the dissertation's ``G``
  (force to wrench about the CoM) is the same mapping written for link Jacobians.
* Pose QP: ``tau`` is eliminated through the equality (``tau = M qdd + c - J^T lambda``),
  leaving a 41-variable QP in ``qdd``; this is the same optimum with the equation of motion
  satisfied exactly, at a fraction of the cost. ``tau`` is recovered from it.
* Step size: ``phi = dt / n`` (the dissertation's ``phi = 0.01 s, n = 4`` at its 25 fps,
  i.e. ``n phi`` = one frame), unless ``step_s`` fixes phi; sub-steps are added when
  ``dt / n > max_step_s`` (low frame rates) so the explicit PD stays stable.
* Floor collision (eq. 3.5, PyBullet in the dissertation): the signed distance of each
  foot contact sphere (the body model's collision proxies) to the floor plane,
  ``n . c - offset - r``, computed in closed form; this is what coal returns for a
  sphere/half-space pair (checked in the tests), without the call overhead.
* Normal velocity rows: an active point on the floor gets ``v_n >= 0`` (eq. 3.8); one
  hovering at height h > 0 may descend onto the floor (``v_n >= -h / phi``), a penetrating
  one is pushed out by ``penetration_recovery`` of its depth per sub-step; a
  Stage-II-flagged point may lift off at most at ``liftoff_sigma_mps`` (unless the target point is rising, ``liftoff_target_speed_mps``). Points *not* in
  contact get ``h + phi v_n >= 0`` (never below the floor; ``nonpenetration_all_points``).
  All but ``v_n >= 0`` are additions (the dissertation relies on PyBullet).
* The GRF QP is fed ``qdd_des`` corrected for the contact bounds
  (``grf_contact_consistent``), and the target velocity is low-passed
  (``target_velocity_cutoff_hz``); ``qdd_kin`` is off by default. See PhysicsParams.
* Reported forces and torques are the means over the frame's sub-steps (the average over
  the frame interval); ``q``/``qd`` are the last sub-step's, as in the dissertation.

Failures never raise out of :meth:`PhysicsStage.step` (only programmer errors such as wrong
shapes raise :class:`~mocap_nodes.core.errors.InputShapeError`); see ``docs/physics.md``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

from .balance import (BalanceState, FloorPlane, LeanPrior, PoseCorrector, centre_of_pressure, tangent_basis,
                      support_polygon)
from .body_model import G
from .camera import cross, skew
from .errors import InputShapeError, ParameterError, check_bool, check_number, check_shape
from .filters import cascade_lowpass_update, root_jumped, smoothing_factor
from .landmarks import HAND_LANDMARKS
from .physics_qp import QP_SOLVERS, DenseQP

N_CONTACTS = 4           # contact links (heel, forefoot per foot)
N_POINTS = 2 * N_CONTACTS  # force points: two edges of each contact link
N_ROWS = 4 * N_CONTACTS  # pose-QP velocity rows: t, b of the link centre, n of both edges
CONTACT_ORDER = ("l_heel", "l_forefoot", "r_heel", "r_forefoot")
MAX_ITERATIONS = 100   # sub-step repetitions per frame (PhysicsParams.iterations)
MIN_STEP_S = 1e-3      # [s] smallest sub-step (PhysicsParams.max_step_s, step_s)
MIN_DT_S = 1e-6        # [s] frames closer than this count as a repeated stamp


@dataclass(frozen=True)
class PhysicsParams:
    """Parameters of Stage III. Defaults are the dissertation's values where it gives one.

    Gains (3.5.1 "Implementation", "used in all experiments"):
      kp_joint / kd_joint = 900 / 60 [1/s^2, 1/s]: all joints (thesis: 300 / 20).
      kp_root_angular / kd_root_angular = 1000 / 60: root orientation (thesis: 340 / 30).
        The thesis gains lag the joints by ~1-2 frames at walking frequencies; with Stage I's
        E_floor (FitParams.w_floor = 10) and w_track_root_angular = 100, bench physics
        (12-record subset, 2026-12-17): 300/20 + 340/30: MPJPE 62.2 mm, GRF 51.3 % BW,
        e_smooth 10.6 mm; 900/60: 56.9, 50.1, 8.9; + root 1000/60: 56.0, 49.7, 8.5;
        joints 2500/100: 56.2 mm but GRF 64 % BW and root residual 7.2 % BW (not taken).
      kp_root_linear / kd_root_linear = 1000 / 63: root position (thesis: 1000 / 80; 63 =
        critical damping). 2026-12-18, bench physics (18 records, the other defaults as now):
        500 / 50 -> 1000 / 63: root error 44.2 -> 43.5 mm, MPJPE 51.2 -> 50.2 mm, e_smooth
        7.5 -> 7.8 mm, sliding 4.9 -> 4.9 mm, per-foot GRF 46.0 -> 48.6 % BW; 2000 / 90:
        root 43.9, sliding 5.6 mm (above 0.5 x one_euro); 250 / 35: root 50.1 mm. (Session 1,
        with the thesis' joint gains and no E_floor, 500 / 50 had been better: Stage I's
        root jittered 4-10 mm per frame then.)
    Integration (3.3, eq. 3.1; 3.4.3):
      iterations = 3: n, PD/GRF/pose-QP/integration repetitions per frame (thesis: 4 at 25 fps,
        i.e. phi = 0.01 s). At 30 fps n = 3 keeps phi = 0.011 s, the thesis' step; bench
        physics subset (2026-12-17): n = 4 -> 3: MPJPE 49.4 -> 49.0 mm, sliding 4.5 -> 4.7,
        GRF 47.4 -> 46.7 % BW, Stage III 4/3 x faster. Lower frame rates get more sub-steps
        (max_step_s).
      step_s = None: phi [s]; None = frame dt / n, which is the dissertation's 0.01 s at its
        25 fps (n phi = one frame). A number fixes phi (the frame then covers n phi s).
      max_step_s = 0.0125 [s]: upper bound on phi; more sub-steps are taken when dt / n is
        larger (explicit PD with kp = 1000 is unstable for phi >~ 0.03 s). Not in the thesis.
        ``iterations`` <= MAX_ITERATIONS (100) and ``max_step_s``, ``step_s`` >= MIN_STEP_S
        (1 ms) keep a frame's cost bounded.
    Contacts (3.4.3.3-5):
      contact_height_psi_m = 0.1 [m]: psi of eq. 3.5.
      contact_threshold = 0.5: a contact probability >= this is the flag b_j = 1.
      floor_collision_margin_m = 0.001 [m]: a contact sphere closer than this to the floor
        "collides" (PyBullet's contact test in the thesis; margin chosen here).
      friction_mu = 0.8: friction coefficient of the pyramid (eq. 2.5); PhysCap gives no
        value, 0.8 is Neural PhysCap's (4.3.4).
      sliding_sigma_mps = 0.02 [m/s]: sigma of eq. 3.8, "a small tangential velocity"
        without a value in the thesis; chosen below the 5 cm/s contact-labelling speed of
        3.4.2.
      sliding_height_m = 0.01 [m]: active links whose centre is less than this above the
        floor "touch" it: only they get the tangential (no-slide) bounds (addition: a flagged
        foot still hovering within psi would otherwise be frozen in the air at the wrong
        place; synthetic walk MPJPE 21.8 -> 17.7 mm) and, with grf_touching_only, forces.
      contact_drift_rate_hz = 8.0 [1/s], contact_drift_max_mps = 0.2 [m/s],
        contact_drift_deadband_m = 0.0 [m]: a touching link's no-slide bounds are widened
        towards its kinematic target position by rate x (horizontal offset beyond the
        dead band), at most max (addition; rate 0 = the plain +-sigma of eq. 3.8). Without
        it a foot planted at a wrong place (e.g. the first frame's estimate) stays there
        while the root follows the target: bench physics stand_sway large had the heel
        10-15 cm behind its target relative to the hip for the whole record. bench
        physics: MPJPE 64.4 -> 61.7 mm, PA 31.0 -> 29.9, MPE 17.2 -> 16.3, sliding 10.2 ->
        10.2 mm. The dead band keeps target jitter from sliding planted feet (0 / 0.01 m:
        MPJPE 61.1 / 61.4, but 2 mm root jitter then slides a standing foot faster than
        sigma); rate 3: 61.3; max 0.3 m/s: 60.5 (without dead band; not taken). Re-measured
        with the current defaults (12-record subset): rate 1 / dead band 0.02 m: MPJPE 55.5
        mm, sliding 4.0 mm; rate 3 / 0: 53.9, 4.7; rate 5 / 0: 53.8, 5.0; rate 10, max 0.3
        m/s: 52.3, 5.7 (sliding above 0.5 x one_euro's 10.3 mm). With w_track_root_linear =
        100 and the speed-based contact test: rate 5 / max 0.1: 51.3, 4.0; 8 / 0.2: 49.9, 4.6
        (taken); 10 / 0.3: 49.4, 4.9.
      contact_target_speed_mps = 0.5 [m/s]: a Stage-II-flagged link whose kinematic target
        moves over the floor faster than this (its positions low-passed at
        target_velocity_cutoff_hz, so that frame-to-frame jitter does not count) is treated
        as not in contact
        (addition: 3.4.2 defines contacts by height *and* velocity; the learned contact
        estimator flags the low swing foot of the MuJoCo walks, precision 0.77, and a swing
        foot held planted lagged its target by 10+ cm: walk large MPJPE 88.5 -> 75.3 mm;
        subset MPJPE 56.0 -> 55.5 mm; 0.25 m/s: 62.6 mm, it frees planted feet on target
        jitter). None = off.
      grf_touching_only = False: True = GRF only at touching active links (addition;
        False = eq. 3.5's active set, flagged links up to psi above the floor included).
        Tried against forces at hovering links lifting the body; made the real-pipeline
        runs worse (stand_sway MPJPE 119 vs 96 mm), so off.
      penetration_recovery = 0.5: fraction of a contact point's floor penetration removed
        per sub-step (addition; 0 = the thesis' plain v_n >= 0).
      penetration_recovery_max_mps = 0.1 [m/s]: the push-out speed is capped at this
        (addition: a kinematic estimate with the feet centimetres below the floor otherwise
        launches the character); (re-)initialisation also lifts the root so that no
        contact point starts below the floor.
      init_on_floor = True: on (re-)initialisation with a Stage-II-flagged contact, also
        lower a floating estimate until its lowest contact point rests on the floor
        (addition: the monocular fit's first frames float 3-10 cm above it, and starting
        there the unsupported body fell and folded its legs until the tracking check reset
        it, 0.2 s later).
      floor_clearance_m = 1e-4 [m]: contact points rest this far above the plane, so that
        rounding (~1e-11 m) never shows up as penetration in a zero-tolerance PNP count.
      nonpenetration_all_points = True: keep non-contact foot points above the floor too
        (addition).
      liftoff_sigma_mps = 0.02 [m/s]: a Stage-II-flagged active point may separate from the
        floor at most this fast unless its kinematic target point rises faster than
        liftoff_target_speed_mps = 0.1 [m/s] (frame-to-frame) (addition; None = no cap, the
        thesis' plain v_n >= 0). The cap keeps noisy or floating kinematic feet from
        launching the character (without it the large MuJoCo subject of the real pipeline
        hopped and diverged: stand_sway MPJPE 381 vs 115 mm); the rising-target exception
        frees a foot that Stage II wrongly flags while the kinematics lift it (an
        unconditional cap glues it to the floor: MuJoCo walk MPJPE 96 mm).
      hold_contacts_when_stationary = True: while Stage II reports the person stationary,
        its contact flags outrank the target's foot motion: neither a rising target
        (liftoff_target_speed_mps) nor a fast one (contact_target_speed_mps) frees a
        flagged link (addition). A monocular glitch lifted a standing person's target heel
        15 cm for 25 frames with all four links flagged, and the physics foot followed it.
        bench physics (2026-12-20): MPJPE 48.68 -> 48.31 mm, root 42.93 -> 42.85, sliding
        4.28 -> 3.48, MPE 4.93 -> 3.54, per-foot GRF 19.6 -> 17.9 % BW (walking 36.6 ->
        32.8); better in each of five error draws. Cost: a swing foot that Stage II flags
        in a slow walk (its "stationary" means root speed < 0.2 m/s) is held too (walk
        large MPJPE 61.4 -> 65.0).
    QP weights (eq. 3.9 writes ||qdd - qdd_des|| + ||tau|| without weights):
      w_tau_joint = 1e-4 [1/(N m)^2 relative to (rad/s^2)^2]: joint torque regulariser;
        with weight 1 the character sags visibly (gravity torques ~100 N m dominate the
        tracking term), so it is small.
      w_tau_root = 1.0 [1/N^2]: weight of the root residual *force* ("virtual" root
        force; 3.4.3.4: "keep this direct root actuation as small as possible"); 1 as in
        eq. 3.9. A body without contact falls (qdd_root ~ g).
      w_tau_root_moment = 3e-3 [1/(N m)^2]: weight of the root residual *moment*; None =
        w_tau_root. Lower than the force weight (addition): heel/forefoot contacts cannot
        always produce the roll/pitch moment a not exactly consistent kinematic target
        needs (single support), and without this the character tips over (synthetic walk:
        MPJPE 90 mm at 0.3 vs 22 mm at 0.03; docs/physics.md). The force residual, which
        is what explains the body weight, stays expensive. 0.03 -> 3e-3 on bench physics
        (real Stage I input, no pose correction): MPJPE 70.4 -> 62.3 mm, root 76.5 -> 77.2
        mm (the physics root drifted 5-7 deg from its target orientation, worst on the
        large subject whose moments are larger). 3e-4: 61.1 mm, but eq. 3.6 then needs
        grf_regularisation 1e-6, with which daqp fails on large force targets.
      grf_regularisation = 1e-5: eps ||lambda||^2 added to eq. 3.6 so that the force split
        between points is unique (6 equations, up to 24 unknowns). Addition. Relative to
        the moment-row weight (3e-3 by default) it pulls towards an even split, which is
        wrong when the CoM is not over the middle of the feet: eps / moment weight =
        3.3e-3 (1e-4 / 0.03 before, 1e-5 / 3e-3 now) keeps a static stance's CoP within
        ~2 mm of under its CoM; 1e-4 with moment weight 3e-4 puts it 37 mm off.
      grf_temporal_weight = 0.0: w_s ||lambda - lambda_prev||^2 added to eq. 3.6, the GRF
        smoothness term of Neural PhysCap (eq. 4.11, lambda_prev = the previous sub-step's
        forces); it damps the force noise that noisy kinematic targets cause, but the lag
        it puts into the PD loop costs tracking: bench physics w_s = 1: GRF RMSE 52 -> 36 %
        BW, MPJPE 75.6 -> 86.4 mm; w_s = 100: MPJPE 108 mm. Off. (A first-order low-pass
        of eq. 3.6's target wrench, 3 Hz, was worse still: oscillation, e_smooth 26 mm.)
      grf_split_prior_weight = 1e-3 [1/N^2]: weight of a load-distribution prior added to
        eq. 3.6 while both feet carry force: w ((1 - s) F_R - s F_L)^2 on the feet's normal
        forces, s = the right foot's quasi-static share, the lever rule of the CoM's floor
        projection between the two loaded soles' centres. Addition: eq. 3.6 fixes the total
        wrench, not how double support divides it (each foot's CoP may move within its
        sole), and from monocular input the dynamic moment rows that decide it are noisy.
        0 = off. bench physics (2026-12-20): per-foot GRF 23.4 -> 19.6 % BW (stand / squat
        / lift: 3-6 % BW better each; walking 36.8 -> 36.6), root residual force unchanged;
        with exact MuJoCo kinematics (double support in gait is not quasi-static) walking
        14.7 / 16.1 -> 15.0 / 16.6, standing 1.0 -> 1.5 % BW (docs/physics.md).
      grf_moment_weight = None: weight of the moment rows of eq. 3.6 relative to the force
        rows; None = w_tau_root_moment / w_tau_root (the pose QP's ratio), 1 = as printed.
        (Lower ratios, or a larger grf_regularisation, split the load more evenly and lower
        the benchmark's GRF RMSE (37 % BW at ratio 3e-5 with eps 1e-4) only because the
        even split is a good guess; they put a static stance's CoP centimetres away from
        under its CoM, so not used.)
      grf_contact_consistent = True: eq. 3.6 is evaluated at qdd_des plus the acceleration
        that contact forces would add to make the active points respect the pose QP's
        velocity bounds (Gauss' principle); False = qdd_des as printed. Addition: without
        it each frame's first sub-step shows large root-residual spikes.
      grf_from_realised = True: after the pose QP, eq. 3.6 is solved once more at the
        accelerations the pose QP realised, and those forces are the published ones (and
        give the joint torques and the root residual); the motion is the one solved with
        the first forces. Addition: the first forces balance the *desired* accelerations,
        which planted feet and the root tracking may not let happen (a standing body whose
        knee targets it cannot reach stays still, but those forces put its CoP 4-5 cm from
        under its CoM, the root residual moment making up the difference). One more GRF
        solve per sub-step (Stage III ~11 % slower). Exact MuJoCo kinematics and contact
        labels, per-foot GRF unfiltered, False -> True: stand_sway small 6.2 -> 1.0, walk
        small / large 20.2 / 21.9 -> 14.7 / 16.1 % BW, root residual force ~0; bench
        physics: see docs/physics.md.
    Pose correction (3.4.3.1):
      pose_correction = True: correct a stationary kinematic pose whose CoM projection lies
        outside the base of support (the thesis' lean towards the support, then straightening).
      lean_rate = 10: the lean angle theta is applied as theta / 10 per frame.
      lean_done_rad = 0.05 [rad]: "theta already very small" (no value given) -> start
        straightening knees and hips.
      pose_correction_margin_m = 0.1 [m]: a stationary kinematic pose is corrected only
        if its CoM projection lies more than this outside the base of support (addition;
        0 = the thesis' test). Stage I noise and unmodelled supports (sit_on_box) put the
        kinematic CoM a few cm outside; correcting those leaned the whole character
        (bench physics MPJPE 65.8 (0) / 65.0 (0.05) -> 61.1 mm; sit_on_box small 108 ->
        62 mm). At 0.1 m no benchmark frame is corrected.
      lean_prior = True: the balance prior on the lean one camera cannot see (addition;
        :class:`~mocap_nodes.core.balance.LeanPrior`, needs the camera position, which the
        pipeline passes): monocular 3D leans the body towards or away from the camera by
        a few degrees ("unnatural body leaning", 3.5.3.2), which keeps the CoM inside the
        base of support, so the thesis' test above never fires. While the person stands
        still on both feet, the angle between the vertical and the line from the soles'
        centre to the CoM, along the horizontal camera-to-person direction, is averaged;
        every frame's target is rotated back by that mean, about the horizontal axis across
        the viewing direction through the point above the soles' centre that moves the
        body least in the image. Assumes that a person standing still keeps the CoM above
        the middle of the sole points (heel / forefoot) on average; a real offset of d
        along the viewing direction is put in as a lean of about d / (0.9 m). bench physics
        (2026-12-20): MPJPE 48.3 -> 37.4 mm, root 42.9 -> 35.6 mm (one_euro 47.6 / 42.7),
        walking / stand-squat-walk vertical per-foot GRF 32.8 / 16.1 -> 31.2 / 14.9 % BW; on
        the benchmark the MuJoCo plans put the standing CoM over the soles' centre and the
        error model's lean is constant per sequence plus a slow drift, so these gains are
        an upper bound (docs/physics.md). The estimate is kept when the stage re-initialises
        (it describes how the keypoint estimator sees this person, not the physics state);
        passthrough frames output the kinematic estimate as it is.
      lean_prior_tau_s = 10 [s]: forgetting time of the mean (longer than sway and than the
        error drifts of a per-frame 3D estimator).
      lean_prior_frames = 15: the mean is shrunk towards no lean by this many frames of
        zero lean (the first seconds are corrected partly).
      lean_prior_min_com_height_ratio = 0.8: frames count only while the CoM is at least
        this fraction of the standing CoM height above the floor (not while seated or in
        a squat, where the CoM is not above the feet's middle or the pose is in motion).
      lean_prior_max_hand_reach_m = 0.25 [m]: ... and while each wrist is within this
        horizontal distance of the same side's hip (arms by the body; a hand out in front may
        hold a load that the body leans back against, which is not lean; None = no test).
      lean_prior_max_rad = 0.2 [rad]: ... and while the frame's lean is at most this (0.2 rad
        puts the CoM ~18 cm from the feet's middle, outside a standing base of support: a
        failed fit, not a lean; monocular leans are a few degrees).
      contact_half_width_m = None [m]: each contact link (heel, forefoot) carries its force
        at two edge points this far to either side of the link centre along the foot's
        lateral axis, and the base of support uses the same points. None = half the body
        model's sole width (~4 cm). 0 = the thesis' single point per link, which cannot hold
        a roll moment in single support (the character then tips sideways unless the root
        residual holds it).
    Tracking weights (eq. 3.9 weighs every DoF's ||qdd - qdd_des|| alike):
      w_track_root_angular = 300: weight of the root orientation rows of the tracking term
        (all other DoF 1; addition). When planted feet and the joint targets are not
        consistent (monocular targets never are), the thesis' equal weights let the QP tilt
        the whole body (physics root 4-5 deg mean, up to 20 deg, from its target), which
        costs every landmark; with a heavy root weight the legs absorb it. Subset MPJPE
        67.7 -> 62.4 (10) -> 62.2 mm (100), with the thesis gains. 300 with the linear
        weight 1000: see below.
      w_track_root_linear = 1000: the same for the root position rows while any contact point
        may carry force (addition; without contact the weight is 1, so that a body in flight
        falls, qdd = g, instead of being held by the root residual). Subset
        (drift rate 5 / max 0.1): 1 -> 100: MPJPE 53.3 -> 51.3 mm, root error 42.9 -> 41.3,
        e_smooth 8.7 -> 7.6, GRF 50.1 -> 49.4 % BW. 2026-12-19, bench physics over five
        error draws (chosen on draws 0-2, checked on 3-4), 100/100 -> 1000/300
        (linear/angular): physics-minus-one_euro root error +0.22 / +0.95 / +0.82 / +0.94 /
        +1.06 -> +0.20 / +0.56 / +0.65 / +0.75 / +0.85 mm, MPJPE -0.1 to -0.5 mm, per-foot
        GRF -0.4 to -0.8 % BW, residual 2.1 -> 2.4 % BW; 3000/100: root +0.17 / +0.72 /
        +0.61 but residual 3.7-4.0 % BW.
      grf_angular_momentum_scale = 1.0: eq. 3.6 is solved about the CoM with the rate of the
        centroidal angular momentum dL/dt scaled by this (1 = the root rows as printed; the
        same balance). 0 (quasi-static CoP): GRF 55.1 -> 52.6 % BW, MPJPE +0.5 mm; the
        force error is not dominated by dL/dt noise (docs/physics.md), so left at 1.
    Misc (not in the thesis):
      feedforward_acceleration = False: True includes qdd_kin of eq. 3.4 (finite
        differences of the target velocity across frames); off by default because the
        twice-differenced noisy target adds jitter (measured, docs/physics.md).
      target_velocity_cutoff_hz = 3.0 [Hz]: first-order low-pass of the target velocity
        qd_kin (given or finite-differenced), > 0; None = off (contact_target_speed_mps then
        low-passes its positions at 3 Hz). Cuts the GRF noise that
        kd (qd_kin - qd) injects; lags very fast motions.
      contact_force_threshold_N = 10 [N]: centre of pressure only above this normal force.
      output_force_cutoff_hz = 6.0 [Hz]: the published forces and torques (contact / foot
        forces, CoP, joint torques, root residual) are low-passed causally, two cascaded
        first-order stages at this cut-off (delay about 2 / (2 pi f_c) = 53 ms at 30 fps);
        0 = off. A link that carried no force in the frame publishes zero (no tail). The
        motion (q, v) is not affected. Why: the root follows Stage I's depth jitter (about
        10 mm frame to frame) with the PD gains above, and the forces that
        realise that follow it at up to the frame rate (standing: horizontal force noise of
        36 % BW RMS, the per-foot split swinging by +-40 % BW between frames), while human
        ground reaction forces are mostly below 6 Hz (the cut-off commonly used for gait
        kinematics). The per-sub-step forces that move the character are unchanged; the
        unfiltered frame means stay available as ``foot_force_raw_world_N`` /
        ``root_residual_raw_wrench``. Scene contact forces are not filtered (their points
        change from frame to frame). Measured in docs/physics.md.
      output_horizontal_force_cutoff_hz = 1.0 [Hz]: the soles' *total* horizontal force
        (the sum over both feet, along the floor) is published low-passed at this cut-off
        (two cascaded first-order stages on the unfiltered frame means) and divided over
        the loaded sole points in proportion to their published normal forces (bounded by
        the friction pyramid); the published joint torques and root residual change by
        -J^T (the change of the point forces), so the published forces, torques and
        residual still satisfy the equation of motion of the realised motion. 0 = off.
        The normal forces, the CoP and the motion (q, v) are unchanged. Why: the body's
        horizontal GRF is m times its CoM's horizontal acceleration, and a monocular CoM's
        horizontal acceleration is noise at the frequencies the 6 Hz low-pass passes (its
        depth jitter); the horizontal GRF of standing, squatting and walking is a fraction
        of that noise. Measured offline on the benchmark records (2026-12-20, 0.5 / 1 / 2 Hz
        alike): per-foot GRF -4 to -5 % BW on every scenario, the leg joint torques'
        RMSE against MuJoCo halved on stand / squat (docs/physics.md).
      qp_solver = "daqp": one of QP_SOLVERS; daqp is the fastest robust one here (see
        docs/physics.md for measured figures). qp_tol = 1e-8: solver tolerance.
      max_gap_s = 0.5 [s]: a frame interval above this re-initialises from q_kin.
      min_confidence = 0.2: a frame whose kinematic confidence is below this is held.
      max_speed = 100 [m/s or rad/s]: a physics state faster than this counts as diverged.
      max_root_error_m = 0.3 [m]: a physics root further than this from the kinematic
        root counts as "tracking lost" (e.g. support by a scene object the stage does not
        model): kinematic passthrough and re-initialisation.
      target_jump_distance_m = 0.3 [m], target_jump_speed_mps = 12.0 [m/s]: a kinematic root
        farther than target_jump_distance_m from where the last two targets' velocity puts it
        (without two: farther than max(target_jump_distance_m, target_jump_speed_mps x dt) from
        the last, 12 m/s being a sprinter's top speed; a run at any speed is no jump) is another person under the same id (a
        tracker's id swap), not a motion: the stage re-initialises there with a passthrough
        frame ("target jumped", ``reinit_target_jump``) instead of dragging the body across
        with forces of many body weights under status OK. None = off.
    Scene contacts (addition, issue 8; :meth:`PhysicsStage.step` ``extra_contacts``):
      max_extra_contacts = 16: at most this many body-scene contact points (seat, table,
        wall) per frame besides the sole points; more are dropped by lowest probability
        (counted in ``extra_contacts_dropped``). 0 disables them. Each point gets the sole
        points' treatment about its own scene normal (the contact is asserted by the scene
        stage, like a Stage-II-flagged sole point): force inside the friction pyramid
        (friction_mu) while within contact_height_psi_m of the surface (eq. 3.5) with lift-off
        at most liftoff_sigma_mps, v_n >= -gap / phi (never into the scene, penetration
        recovery as on the floor), |v_t| <= sliding_sigma_mps while touching (gap <
        sliding_height_m). A frame with scene contacts skips the pose correction (its base of
        support is not the feet alone).
    """
    kp_joint: float = 900.0
    kd_joint: float = 60.0
    kp_root_angular: float = 1000.0
    kd_root_angular: float = 60.0
    kp_root_linear: float = 1000.0
    kd_root_linear: float = 63.0
    iterations: int = 3
    step_s: Optional[float] = None
    max_step_s: float = 0.0125
    contact_height_psi_m: float = 0.1
    contact_threshold: float = 0.5
    floor_collision_margin_m: float = 0.001
    friction_mu: float = 0.8
    sliding_sigma_mps: float = 0.02
    penetration_recovery: float = 0.5
    floor_clearance_m: float = 1e-4
    init_on_floor: bool = True
    penetration_recovery_max_mps: float = 0.1
    liftoff_sigma_mps: Optional[float] = 0.02
    liftoff_target_speed_mps: float = 0.1
    hold_contacts_when_stationary: bool = True
    contact_target_speed_mps: Optional[float] = 0.5
    sliding_height_m: float = 0.01
    contact_drift_rate_hz: float = 8.0
    contact_drift_max_mps: float = 0.2
    contact_drift_deadband_m: float = 0.0
    grf_touching_only: bool = False
    nonpenetration_all_points: bool = True
    w_tau_joint: float = 1e-4
    w_tau_root: float = 1.0
    w_tau_root_moment: Optional[float] = 3e-3
    grf_regularisation: float = 1e-5
    grf_contact_consistent: bool = True
    grf_from_realised: bool = True
    grf_moment_weight: Optional[float] = None
    grf_temporal_weight: float = 0.0
    grf_split_prior_weight: float = 1e-3
    grf_angular_momentum_scale: float = 1.0
    w_track_root_angular: float = 300.0
    w_track_root_linear: float = 1000.0
    pose_correction: bool = True
    lean_rate: float = 10.0
    lean_done_rad: float = 0.05
    pose_correction_margin_m: float = 0.1
    lean_prior: bool = True
    lean_prior_tau_s: float = 10.0
    lean_prior_frames: float = 15.0
    lean_prior_min_com_height_ratio: float = 0.8
    lean_prior_max_hand_reach_m: Optional[float] = 0.25
    lean_prior_max_rad: float = 0.2
    contact_half_width_m: Optional[float] = None
    feedforward_acceleration: bool = False
    target_velocity_cutoff_hz: Optional[float] = 3.0
    contact_force_threshold_N: float = 10.0
    output_force_cutoff_hz: float = 6.0
    output_horizontal_force_cutoff_hz: float = 1.0
    qp_solver: str = "daqp"
    qp_tol: float = 1e-8
    max_gap_s: float = 0.5
    min_confidence: float = 0.2
    max_speed: float = 100.0
    max_root_error_m: float = 0.3
    target_jump_distance_m: Optional[float] = 0.3
    target_jump_speed_mps: float = 12.0
    max_extra_contacts: int = 16

    def validated(self) -> "PhysicsParams":
        """Return self or raise :class:`ParameterError` naming the bad field."""
        def num(name, lo=None, lo_open=False, hi=None):
            check_number(name, getattr(self, name), lo, hi, low_open=lo_open)
        for name in ("kp_joint", "kd_joint", "kp_root_angular", "kd_root_angular",
                     "kp_root_linear", "kd_root_linear", "contact_height_psi_m",
                     "floor_collision_margin_m", "friction_mu", "sliding_sigma_mps",
                     "w_tau_joint", "grf_regularisation", "contact_force_threshold_N",
                     "floor_clearance_m", "sliding_height_m", "grf_temporal_weight",
                     "grf_split_prior_weight",
                     "liftoff_target_speed_mps", "penetration_recovery_max_mps",
                     "pose_correction_margin_m", "contact_drift_rate_hz", "grf_angular_momentum_scale",
                     "contact_drift_max_mps", "contact_drift_deadband_m", "output_force_cutoff_hz",
                     "output_horizontal_force_cutoff_hz"):
            num(name, 0.0)
        for name in ("max_step_s", "w_tau_root", "w_track_root_angular", "w_track_root_linear", "lean_rate", "lean_done_rad", "qp_tol",
                     "max_gap_s", "max_speed", "max_root_error_m", "lean_prior_tau_s", "lean_prior_max_rad",
                     "target_jump_speed_mps"):
            num(name, 0.0, lo_open=True)
        if self.target_jump_distance_m is not None:
            num("target_jump_distance_m", 0.0, lo_open=True)
        num("contact_threshold", 0.0, hi=1.0)
        num("lean_prior_frames", 0.0)
        num("lean_prior_min_com_height_ratio", 0.0, hi=1.5)
        if self.lean_prior_max_hand_reach_m is not None:
            num("lean_prior_max_hand_reach_m", 0.0, lo_open=True)
        num("min_confidence", 0.0, hi=1.0)
        num("penetration_recovery", 0.0, hi=1.0)
        if (isinstance(self.iterations, bool) or not isinstance(self.iterations, int)
                or not 1 <= self.iterations <= MAX_ITERATIONS):
            raise ParameterError(f"iterations: expected an integer in [1, {MAX_ITERATIONS}], got {self.iterations!r}")
        # a frame's sub-steps are bounded (ceil(max_gap_s / max_step_s)): a tiny step would
        # take minutes per frame; a tiny fixed step would advance the body by nothing
        num("max_step_s", MIN_STEP_S)
        if (isinstance(self.max_extra_contacts, bool) or not isinstance(self.max_extra_contacts, int)
                or self.max_extra_contacts < 0):
            raise ParameterError(f"max_extra_contacts: expected an integer >= 0, got {self.max_extra_contacts!r}")
        if self.step_s is not None:
            num("step_s", MIN_STEP_S)
        if self.target_velocity_cutoff_hz is not None:
            num("target_velocity_cutoff_hz", 0.0, lo_open=True)
        if self.contact_target_speed_mps is not None:
            num("contact_target_speed_mps", 0.0, lo_open=True)
        if self.liftoff_sigma_mps is not None:
            num("liftoff_sigma_mps", 0.0)
        if self.grf_moment_weight is not None:
            num("grf_moment_weight", 0.0)
        if self.w_tau_root_moment is not None:
            num("w_tau_root_moment", 0.0, lo_open=True)
        if self.contact_half_width_m is not None:
            num("contact_half_width_m", 0.0)
        if self.qp_solver not in QP_SOLVERS:
            raise ParameterError(f"qp_solver: expected one of {QP_SOLVERS}, got {self.qp_solver!r}")
        for name in ("nonpenetration_all_points", "pose_correction", "feedforward_acceleration",
                     "grf_contact_consistent", "grf_from_realised", "grf_touching_only",
                     "hold_contacts_when_stationary", "lean_prior"):
            check_bool(name, getattr(self, name))
        return self


@dataclass
class ContactState:
    """Stage II output for one frame: contact probability (or 0/1 flag) per point, in the
    order ``CONTACT_ORDER`` = (l_heel, l_forefoot, r_heel, r_forefoot). NaN = unknown (0)."""
    probability: np.ndarray

    def __post_init__(self):
        p = np.asarray(self.probability, float).reshape(-1) if np.ndim(self.probability) else None
        if p is None or p.shape != (N_CONTACTS,):
            raise InputShapeError(f"ContactState.probability: expected shape ({N_CONTACTS},), "
                                  f"got {np.shape(self.probability)}")
        self.probability = p

    @classmethod
    def from_flags(cls, l_heel: bool, l_forefoot: bool, r_heel: bool, r_forefoot: bool) -> "ContactState":
        return cls(np.array([l_heel, l_forefoot, r_heel, r_forefoot], float))

    @classmethod
    def all_contacts(cls) -> "ContactState":
        return cls(np.ones(N_CONTACTS))

    @classmethod
    def no_contacts(cls) -> "ContactState":
        return cls(np.zeros(N_CONTACTS))


@dataclass
class PhysicsResult:
    """Stage III output of one frame.

    Configuration/velocity in pinocchio convention: ``q`` (42,) = [position of the body
    origin in the world [m], quaternion (x, y, z, w) of R_world_body, 35 joint angles [rad]
    in ``PhysicsStage.joint_names`` order]; ``v`` (41,) = [linear velocity of the body origin [m/s] and angular velocity
    [rad/s], both in the body frame ``body_<id>``, 35 joint rates [rad/s]]; ``qdd`` (41,)
    likewise [m/s^2, rad/s^2] (last sub-step).
    ``q_target`` (42,): the kinematic target after pose correction; ``v_target`` (41,) its
    velocity (body frame of ``q_target``).
    Forces/torques (means over the frame's sub-steps, low-passed at
    ``PhysicsParams.output_force_cutoff_hz``; NaN on fallback frames):
    ``tau_joint_Nm`` (35,); ``root_residual_wrench`` (6,) = the free-flyer entries of tau,
    [force [N], moment [N m] about the body origin], expressed in the body frame
    ``body_<id>`` (see :attr:`root_residual_force_world_N`);
    ``contact_force_world_N`` (4, 3) per contact link (CONTACT_ORDER; the sum of its two
    sole-edge points), ``foot_force_world_N`` (2, 3) per foot (left, right), world frame.
    Balance (physics state): ``com_world_m`` (3,); ``cop_world_m`` (3,) centre of pressure on
    the floor or NaN without contact force; ``support_polygon_world_m`` (K, 2) world x, y of
    the base-of-support hull vertices; ``balanced``: CoM projection inside it.
    ``contact_active`` (4,): refined contact mask of the last sub-step.
    ``contact_point_world_m`` (4, 3) [m, world]: where each contact link's force acts, its
    two sole-edge points weighted by their normal forces (the link's contact frame when it
    carries none; None when not computed): the per-point forces at these points have the
    centre of pressure ``cop_world_m`` and the moments of the edge forces' normal parts.
    ``extra_contact_force_world_N`` (K, 3) [N, world]: forces at the frame's scene contacts
    (``extra_contact_frames`` (K,) their link frames, ``extra_contact_points_world_m`` (K, 3)
    the body points at ``q``; empty without scene contacts; the CoP
    and base of support are those of the feet only).
    ``foot_force_raw_world_N`` (2, 3) / ``root_residual_raw_wrench`` (6,): the same before
    the output low-pass.
    ``solver_status``: "ok", or what failed; ``fallback``: None, "hold", "passthrough" or
    "reinit" (see docs/physics.md); ``counters``: copy of ``PhysicsStage.counters``.
    """
    q: np.ndarray
    v: np.ndarray
    qdd: np.ndarray
    q_target: np.ndarray
    v_target: np.ndarray
    tau_joint_Nm: np.ndarray
    root_residual_wrench: np.ndarray
    contact_force_world_N: np.ndarray
    foot_force_world_N: np.ndarray
    contact_active: np.ndarray
    com_world_m: np.ndarray
    cop_world_m: np.ndarray
    support_polygon_world_m: np.ndarray
    balanced: bool
    solver_status: str
    fallback: Optional[str]
    pose_corrected: bool
    substeps: int
    step_s: float
    counters: dict = field(default_factory=dict)
    extra_contact_force_world_N: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    extra_contact_frames: tuple = ()
    extra_contact_points_world_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    foot_force_raw_world_N: Optional[np.ndarray] = None
    root_residual_raw_wrench: Optional[np.ndarray] = None
    contact_point_world_m: Optional[np.ndarray] = None

    @property
    def root_residual_force_world_N(self) -> np.ndarray:
        """Root residual force (3,) [N] rotated into the world frame."""
        return _quat_to_R(self.q[3:7]) @ self.root_residual_wrench[:3]


def force_application_points(edges_world_m: np.ndarray, normal_force_N: np.ndarray,
                             frames_world_m: np.ndarray) -> np.ndarray:
    """(4, 3) [m] where each contact link's force acts: its two sole-edge points
    ``edges_world_m`` (8, 3) (pairs in CONTACT_ORDER) weighted by their normal forces
    ``normal_force_N`` (8,) [N] (negative ones count 0); the link's contact frame position
    ``frames_world_m`` (4, 3) where the pair carries no normal force (or a NaN one)."""
    fn = np.clip(np.asarray(normal_force_N, float).reshape(N_CONTACTS, 2), 0.0, None)
    e = np.asarray(edges_world_m, float).reshape(N_CONTACTS, 2, 3)
    total = fn.sum(axis=1)
    out = np.asarray(frames_world_m, float).reshape(N_CONTACTS, 3).copy()
    ok = np.isfinite(total) & (total > 0.0)
    out[ok] = np.einsum("ke,kei->ki", fn[ok], e[ok]) / total[ok, None]
    return out


def held_object_load(mass_kg: float, holding, up_world=(0.0, 0.0, 1.0), g_mps2: float = G) -> np.ndarray:
    """(2, 3) forces [N, world] on the left / right palm of a body holding a still object of
    ``mass_kg`` [kg] with the hands ``holding`` (2,) bool: its weight ``-m g up`` split evenly
    over the holding hands (zeros when none holds it) - the ``hand_load_world_N`` of
    :meth:`PhysicsStage.step`. The object's own acceleration is not included (slow lifts:
    a few % of g). Raises ParameterError for a negative or non-finite mass."""
    m = float(mass_kg)
    if not (math.isfinite(m) and m >= 0.0):
        raise ParameterError(f"held_object_load: expected a mass >= 0 kg, got {mass_kg!r}")
    h = np.asarray(holding, bool).reshape(2)
    up = np.asarray(up_world, float).reshape(3)
    up = up / np.linalg.norm(up)
    out = np.zeros((2, 3))
    if h.any():
        out[h] = -m * g_mps2 * up / h.sum()
    return out


def _foot_forces(link_forces: np.ndarray) -> np.ndarray:
    """Per-foot forces (2, 3) (left, right) from per-link forces (4, 3) in CONTACT_ORDER."""
    return np.stack([link_forces[0] + link_forces[1], link_forces[2] + link_forces[3]])


def _quat_to_R(quat_xyzw: np.ndarray) -> np.ndarray:
    import pinocchio as pin
    x, y, z, w = (float(c) for c in quat_xyzw)
    return pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()


def finite_difference_velocity(model, q_prev: np.ndarray, q: np.ndarray, dt_s: float) -> np.ndarray:
    """Backward-difference velocity at ``q`` [pinocchio v, body frame of ``q``] on the
    configuration manifold: ``-difference(q, q_prev) / dt`` (``model``: pinocchio.Model)."""
    import pinocchio as pin
    if not (dt_s > 0.0 and math.isfinite(dt_s)):
        raise ParameterError(f"dt_s: expected a finite value > 0, got {dt_s}")
    return -pin.difference(model, q, q_prev) / dt_s


@dataclass
class _ExtraContacts:
    """Validated scene contacts of one frame: frame ids (K,), body points in their frames
    ``p_link`` (K, 3) [m], contact axes ``R_world_contact`` (K, 3, 3) (columns t, b, n),
    points on the scene surface (K, 3) [m, world], frame names (K,)."""
    fid: list
    p_link: np.ndarray
    R_world_contact: np.ndarray
    scene_point_world_m: np.ndarray
    frames: tuple


@dataclass
class _ContactGeometry:
    """Contact links at one configuration: centre heights (4,) [m], floor-collision flags
    (4,), centres (4, 3) and edge points (8, 3) world [m], edge heights (4, 2) [m], linear
    Jacobians of the centres (4, 3, nv) and edges (8, 3, nv) in plane axes (t, b, n)."""
    height_m: np.ndarray
    collides: np.ndarray
    centre_world_m: np.ndarray
    edge_world_m: np.ndarray
    edge_height_m: np.ndarray
    J_centre_plane: np.ndarray
    J_edge_plane: np.ndarray


COUNTER_KEYS = ("frames", "init", "hold_no_fit", "reinit_stamp_backwards", "reinit_time_jump",
                "reinit_after_hold", "hold_nonfinite_input", "hold_low_confidence",
                "bad_contact_input", "grf_qp_failed", "pose_qp_failed", "diverged",
                "tracking_lost", "passthrough", "pose_corrections", "bad_extra_contact",
                "extra_contacts_dropped", "grf_realised_failed", "lean_prior_updates", "feet_unobserved",
                "bad_camera_position", "bad_hand_load", "hand_load_frames", "target_velocity_reset",
                "reinit_target_jump")


class PhysicsStage:
    """PhysCap Stage III for one person (``body`` from :func:`~mocap_nodes.core.body_model.build_body`).

    ``ground_plane``: None (world floor z = 0), a :class:`FloorPlane`, or an object with
    ``normal``/``offset`` or ``T_world_plane`` (see :meth:`FloorPlane.from_any`).
    Use :meth:`reset` to start from a known state (otherwise the first valid frame
    initialises from ``q_kin``), then :meth:`step` once per frame.
    """

    def __init__(self, body, params: Optional[PhysicsParams] = None, ground_plane=None):
        import pinocchio as pin
        self._pin = pin
        self.body = body
        self.params = (params or PhysicsParams()).validated()
        self.plane = FloorPlane.from_any(ground_plane)
        model, geom = body.pinocchio
        self.model, self.data = model, model.createData()
        self.nq, self.nv = model.nq, model.nv
        if (self.nq, self.nv) != (body.nq, body.nv):
            raise ParameterError(f"body model: expected nq={body.nq}, nv={body.nv}, got {self.nq}, {self.nv}")
        #: actuated joint names in q/v order (pinocchio order, with the person-id suffix)
        self.joint_names = [model.names[i] for i in range(2, model.njoints)]
        self._fid = [model.getFrameId(n) for n in body.contact_frame_names]
        self._total_mass = float(sum(model.inertias[i].mass for i in range(model.njoints)))
        # contact spheres: centres (4, 3) in the contact frames [m], radii (4,) [m]
        self._sphere_c, self._sphere_r = self._contact_spheres(model, geom)
        # scratch of _contact_geometry
        self._geo_J6 = np.empty((N_CONTACTS, 6, self.nv))
        self._geo_T = np.empty((N_CONTACTS, 4, 4))
        self._zero_tb = np.zeros((N_CONTACTS, 2))  # no drift
        self._balance_eval: Optional[tuple[np.ndarray, np.ndarray]] = None  # (q, contact positions)
        self._columns_cache: dict[bytes, tuple] = {}  # pt_active pattern -> _loaded_columns
        p = self.params
        self._kp = np.full(self.nv, p.kp_joint)
        self._kd = np.full(self.nv, p.kd_joint)
        self._kp[:3], self._kd[:3] = p.kp_root_linear, p.kd_root_linear
        self._kp[3:6], self._kd[3:6] = p.kp_root_angular, p.kd_root_angular
        self._w = np.full(self.nv, p.w_tau_joint)
        self._w[:3] = p.w_tau_root
        self._w[3:6] = p.w_tau_root if p.w_tau_root_moment is None else p.w_tau_root_moment
        r = p.grf_moment_weight
        if r is None:  # the pose QP's moment/force weight ratio
            r = self._w[3] / self._w[0]
        self._grf_row_w = np.array([1.0, 1.0, 1.0, r, r, r])
        if p.contact_half_width_m is None:
            sole = body.link("l_foot").geoms[0]
            self._half_width = 0.5 * float(sole.size[1])
        else:
            self._half_width = float(p.contact_half_width_m)
        neck = model.getJointId(body.name("neck_flexion"))
        self._neck_joint = neck if neck < model.njoints else None
        straighten = {}
        for side in "lr":
            for j in ("knee_flexion", "hip_flexion"):
                jid = model.getJointId(body.name(f"{side}_{j}"))
                straighten[f"{side}_{j}"] = model.joints[jid].idx_q
        self._corrector = PoseCorrector(self._balance_state, self._apply_lean, self._shift_root,
                                        straighten, p.lean_rate, p.lean_done_rad,
                                        p.pose_correction_margin_m)
        self._qps: dict[int, DenseQP] = {}  # pose QPs per scene-slot count
        self._grf_qps: dict[int, DenseQP] = {}  # GRF QPs per loaded-point count
        self._pose_qp(0)  # the sole rows; a larger one is built on the first scene contact
        for k in (2, 4, 6, 8):  # the sole points' usual counts: no solver set-up mid-sequence
            self._grf_qp(k)
        self._edge_sign = np.array([1.0, -1.0])[None, :, None]
        self._w_track = np.ones(self.nv)  # tracking weights of eq. 3.9 per DoF
        self._w_track[:3] = p.w_track_root_linear
        self._w_track[3:6] = p.w_track_root_angular
        self._w_track_flight = self._w_track.copy()  # no contact: the root translation is ballistic
        self._w_track_flight[:3] = 1.0
        self.counters = {k: 0 for k in COUNTER_KEYS}
        self._flags_for_balance = np.zeros(N_CONTACTS, bool)
        self._lean = (LeanPrior(p.lean_prior_tau_s, p.lean_prior_frames, p.lean_prior_min_com_height_ratio,
                                max_lean_rad=p.lean_prior_max_rad) if p.lean_prior else None)
        self._lean_reach_joints = [(model.getJointId(body.name(f"{side}_wrist_flexion")),
                                    model.getJointId(body.name(f"{side}_hip_flexion"))) for side in "lr"]
        lm_frames = body.landmark_frame_names
        self._hand_fids = [[model.getFrameId(lm_frames[i]) for i in HAND_LANDMARKS[side]] for side in "lr"]
        self._hand_load: Optional[np.ndarray] = None
        com0, pos0, _ = self._kinematics(pin.neutral(model))
        self._standing_com_height_m = float(com0[2] - pos0[:, 2].min())  # neutral pose, soles down
        self._clear_state()

    # ----------------------------------------------------------------- set-up helpers
    def _contact_spheres(self, model, geom) -> tuple[np.ndarray, np.ndarray]:
        """(centres (4, 3) in the contact frames [m], radii (4,) [m]) of each contact frame's
        nearest contact sphere proxy on the same joint."""
        import coal
        out = []
        for fid in self._fid:
            fr = model.frames[fid]
            best = None
            for go in geom.geometryObjects:
                if go.parentJoint != fr.parentJoint or not isinstance(go.geometry, coal.Sphere):
                    continue
                c_in_frame = fr.placement.actInv(go.placement).translation
                d = float(np.linalg.norm(c_in_frame))
                if best is None or d < best[0]:
                    best = (d, c_in_frame.copy(), float(go.geometry.radius))
            if best is None:
                raise ParameterError(f"body model: no contact sphere on the joint of frame {fr.name}")
            out.append((best[1], best[2]))
        return np.array([c for c, _ in out]), np.array([r for _, r in out])

    def _pose_qp(self, extra_slots: int) -> DenseQP:
        """Pose QP (eq. 3.9) for the sole rows + ``extra_slots`` scene contact slots, built
        once per size (casadi structure fixed; unused slots are free rows)."""
        qp = self._qps.get(extra_slots)
        if qp is None:
            p = self.params
            qp = self._qps[extra_slots] = DenseQP(self.nv, N_ROWS + 3 * extra_slots, p.qp_solver,
                                                  p.qp_tol, name="pose")
        return qp

    def _grf_qp(self, n_loaded: int) -> DenseQP:
        """GRF QP (eq. 3.6) over the forces of ``n_loaded`` loaded contact points, each in its
        own contact axes (t, b, n), built once per count: friction pyramid rows
        +-l_t - mu l_n <= 0, +-l_b - mu l_n <= 0 and l_n >= 0 (constant). Unloaded points are
        left out of the problem (their force is 0), so a single stance solves a QP of 4
        points instead of 8."""
        qp = self._grf_qps.get(n_loaded)
        if qp is None:
            p = self.params
            qp = DenseQP(3 * n_loaded, 4 * n_loaded, p.qp_solver, p.qp_tol, name="grf")
            mu = p.friction_mu
            qp.A[:] = 0.0
            for j in range(n_loaded):
                for k, (axis, sgn) in enumerate(((0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0))):
                    qp.A[4 * j + k, 3 * j + axis] = sgn
                    qp.A[4 * j + k, 3 * j + 2] = -mu
            qp.lba[:] = -np.inf
            qp.uba[:] = 0.0
            lbx = np.full((n_loaded, 3), -np.inf)
            lbx[:, 2] = 0.0
            qp.lbx[:] = lbx.ravel()
            qp.ubx[:] = np.inf
            self._grf_qps[n_loaded] = qp
        return qp

    def _loaded_columns(self, pt_active: np.ndarray) -> tuple[np.ndarray, Optional[tuple]]:
        """Force-vector indices (3 k,) of the loaded points ``pt_active`` (n_pts,) and the
        constant part of :meth:`_split_prior_row` for them (None unless both feet carry
        force), cached per pattern."""
        key = pt_active.tobytes()
        entry = self._columns_cache.get(key)
        if entry is None:
            if len(self._columns_cache) >= 1024:  # many scene contact slots: stay bounded
                self._columns_cache.clear()
            pts = np.flatnonzero(pt_active)
            idx = (3 * pts[:, None] + np.arange(3)).ravel()
            split = None
            left, right = pt_active[0:4], pt_active[4:N_POINTS]  # points 0-3 left foot, 4-7 right
            if left.any() and right.any():
                a_l, a_r = np.zeros(len(idx)), np.zeros(len(idx))  # normal components per foot
                a_l[2::3], a_r[2::3] = pts < 4, (pts >= 4) & (pts < N_POINTS)
                split = (left / left.sum(), right / right.sum(), a_l + a_r, a_r)
            entry = self._columns_cache[key] = (idx, split)
        return entry

    def _clear_state(self) -> None:
        self._q = None
        self._v = None
        self._prev_q_kin = None
        self._prev_root_v: Optional[np.ndarray] = None  # [m/s, world] the target root's last step / dt
        self._prev_v_kin = None
        self._held_s = 0.0
        self._prev_tgt_h = None  # kinematic target contact heights of the previous frame [m]
        self._prev_tgt_tb = None  # low-passed target link centres (plane t, b) [m]
        self._lam_prev = {}  # per QP size: previous sub-step's forces (contact axes)
        self._out_lp = None  # output low-pass state: (2, 8 x 3 + nv) [N, N m]
        self._out_h_lp = None  # the soles' total horizontal force, low-pass state (2, 3) [N, world]
        self._last = None
        self._corrector.reset()
        for qp in (*self._qps.values(), *self._grf_qps.values()):
            qp.reset_warm_start()

    # ----------------------------------------------------------------- public API
    def reset(self, q0: np.ndarray, v0: Optional[np.ndarray] = None) -> None:
        """Start from configuration ``q0`` (42,) and velocity ``v0`` (41,) (default zero)."""
        q0 = np.asarray(q0, float)
        check_shape("q0", q0, (self.nq,))
        v0 = np.zeros(self.nv) if v0 is None else np.asarray(v0, float)
        check_shape("v0", v0, (self.nv,))
        if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(v0))):
            raise ParameterError("reset: expected finite q0 and v0")
        if not 1e-6 <= math.hypot(*q0[3:7]) < math.inf:
            raise ParameterError(f"reset: expected a non-zero root quaternion q0[3:7], got {q0[3:7]}")
        self._clear_state()
        self._q = self._normalised(q0)
        self._v = v0.copy()

    @property
    def state(self) -> tuple[Optional[np.ndarray], Optional[np.ndarray]]:
        """Current physics (q, v), None before initialisation."""
        return (None if self._q is None else self._q.copy(), None if self._v is None else self._v.copy())

    def _checked_kinematics(self, q_kin, qd_kin) -> tuple[np.ndarray, Optional[np.ndarray]]:
        """``q_kin`` (nq,) and ``qd_kin`` (nv,) or None as float arrays; wrong shapes raise
        :class:`InputShapeError`."""
        q_kin = np.asarray(q_kin, float)
        check_shape("q_kin", q_kin, (self.nq,))
        if qd_kin is not None:
            qd_kin = np.asarray(qd_kin, float)
            check_shape("qd_kin", qd_kin, (self.nv,))
        return q_kin, qd_kin

    def passthrough(self, q_kin: np.ndarray, qd_kin: Optional[np.ndarray], status: str) -> PhysicsResult:
        """Output the kinematic estimate ``q_kin`` (42,) / ``qd_kin`` (41,) for this frame
        without simulating (fallback "passthrough", forces NaN), for a caller that knows the
        physics cannot run yet (e.g. no contact estimate has arrived); any physics state is
        dropped, so the next :meth:`step` (re-)initialises. Counted in ``passthrough``."""
        q_kin, qd_kin = self._checked_kinematics(q_kin, qd_kin)
        self.counters["frames"] += 1
        self._clear_state()
        return self._passthrough(q_kin, qd_kin, np.zeros(N_CONTACTS, bool), "passthrough", str(status))

    def hold(self, dt_s: float, status: str) -> PhysicsResult:
        """Hold the last physics state (fallback "hold", ``status`` as the solver status) for
        a frame the caller has no kinematic estimate for (Stage I found no valid fit); held
        longer than ``max_gap_s`` in all, the next :meth:`step` re-initialises. Counted in
        ``hold_no_fit``."""
        self.counters["frames"] += 1
        self.counters["hold_no_fit"] += 1
        try:
            dt = float(dt_s)
        except (TypeError, ValueError):
            dt = float("nan")
        return self._hold(dt, str(status))

    def step(self, q_kin: np.ndarray, qd_kin: Optional[np.ndarray], contacts, dt_s: float,
             stationary: bool, confidence: float = 1.0, extra_contacts=None,
             camera_position_world_m=None, hand_load_world_N=None, feet_observed=None) -> PhysicsResult:
        """Advance one frame towards the kinematic estimate.

        ``q_kin`` (42,) kinematic configuration; ``qd_kin`` (41,) its velocity (body frame
        of ``q_kin``) or None (backward finite difference of consecutive ``q_kin``);
        ``contacts``: :class:`ContactState` or (4,) probabilities; ``dt_s`` [s] since the
        previous frame (from the image stamps); ``stationary``: Stage II motion state;
        ``confidence`` in [0, 1]: kinematic reliability of the frame (e.g. mean keypoint
        confidence); below ``min_confidence`` the frame is held.
        ``extra_contacts``: body-scene contacts besides the soles (a seat, a table), a
        sequence of objects with ``link_frame`` (pinocchio frame name), ``p_link`` (3,) [m]
        (the body point in that frame), ``normal_world`` (3,) (the scene's outward normal)
        and ``scene_point_world_m`` (3,) [m] (a point of the scene surface there), optionally
        ``probability`` — e.g. :func:`mocap_nodes.core.scene.extra_contact_points`. Each
        becomes a contact point on the half-space through ``scene_point_world_m`` (see
        ``max_extra_contacts`` in :class:`PhysicsParams`); malformed entries are counted in
        ``bad_extra_contact`` and skipped.
        ``camera_position_world_m`` (3,) [m]: the camera centre, for the lean prior
        (``PhysicsParams.lean_prior``; None = no lean prior this frame; a non-finite or
        malformed one is counted in ``bad_camera_position`` and ignored).
        ``hand_load_world_N`` (2, 3) [N, world]: external forces on the body at the left /
        right palm (the mean of each hand's wrist, index, pinky and thumb landmark frames),
        e.g. the weight of a held object (:func:`held_object_load`); they enter the equation
        of motion of eqs. 3.6 / 3.9 (so the soles carry the object too and the joint torques
        hold it), and the lean prior does not learn while a load is applied. None = none; a
        non-finite or malformed one is counted in ``bad_hand_load`` and ignored.
        ``feet_observed`` (2,) bool [left, right]: whether the camera saw each foot
        (:func:`mocap_nodes.core.landmarks.feet_observed`); None = both. The two balance rules
        that read the target's feet as an observation, the lean prior's learning and the pose
        correction, pause while no foot is observed (counted ``feet_unobserved``): in an
        upper-body view, or behind a table, the feet are the landmark model's guess (one
        occluded foot does not pause them).
        Raises only :class:`InputShapeError` (wrong shapes); bad data -> fallbacks.
        """
        q_kin, qd_kin = self._checked_kinematics(q_kin, qd_kin)
        if not isinstance(contacts, ContactState):
            contacts = ContactState(contacts)
        c = self.counters
        c["frames"] += 1
        flags = contacts.probability
        if not np.isfinite(flags).all():
            c["bad_contact_input"] += 1
            flags = np.nan_to_num(flags, nan=0.0, posinf=1.0, neginf=0.0)
        flags = flags >= self.params.contact_threshold
        try:
            dt = float(dt_s)
        except (TypeError, ValueError):
            dt = float("nan")
        try:
            conf = float(confidence)
        except (TypeError, ValueError):
            conf = float("nan")

        quat_norm = math.hypot(*q_kin[3:7]) if np.isfinite(q_kin).all() else 0.0
        if not 1e-6 <= quat_norm < math.inf or (qd_kin is not None and not np.isfinite(qd_kin).all()):
            c["hold_nonfinite_input"] += 1
            return self._hold(dt, "nonfinite input")
        if not conf >= self.params.min_confidence:  # also catches NaN
            c["hold_low_confidence"] += 1
            return self._hold(dt, "low confidence")
        q_kin = self._normalised(q_kin)

        fallback = None
        dt_ok = math.isfinite(dt) and MIN_DT_S <= dt <= self.params.max_gap_s
        if self._q is None:
            c["init"] += 1
            fallback = "reinit"
            self._reinit(q_kin, qd_kin, flags=flags)
        elif not (math.isfinite(dt) and dt >= MIN_DT_S):
            c["reinit_stamp_backwards"] += 1
            self._reinit(q_kin, qd_kin, flags=flags)
            return self._passthrough(q_kin, qd_kin, flags, "reinit", "stamp not increasing")
        elif dt > self.params.max_gap_s:
            c["reinit_time_jump"] += 1
            self._reinit(q_kin, qd_kin, flags=flags)
            return self._passthrough(q_kin, qd_kin, flags, "reinit", "time jump")
        elif self._held_s + dt > self.params.max_gap_s:
            c["reinit_after_hold"] += 1
            self._reinit(q_kin, qd_kin, flags=flags)
            return self._passthrough(q_kin, qd_kin, flags, "reinit", "held too long")
        elif self._prev_q_kin is not None and dt_ok and root_jumped(
                self._prev_q_kin[:3], q_kin[:3], self._held_s + dt, self.params.target_jump_distance_m,
                self.params.target_jump_speed_mps, self._prev_root_v if self._held_s == 0.0 else None):
            c["reinit_target_jump"] += 1
            self._held_s = 0.0
            self._reinit(q_kin, qd_kin, flags=flags)
            return self._passthrough(q_kin, qd_kin, flags, "reinit", "target jumped (another person under this id?)")
        self._held_s = 0.0
        if not dt_ok:
            return self._passthrough(q_kin, qd_kin, flags, fallback, "first frame without dt")

        # kinematic velocity / acceleration targets (body frame of q_kin)
        if qd_kin is None:
            if self._prev_q_kin is not None:
                qd_kin = finite_difference_velocity(self.model, self._prev_q_kin, q_kin, dt)
            else:
                qd_kin = np.zeros(self.nv)
        if not self._plausible_speed(qd_kin):
            # a jump of the target beyond max_speed (one absurd frame): no velocity target
            # from it, and the velocity low-pass restarts (it would keep it for many frames)
            c["target_velocity_reset"] += 1
            qd_kin = np.zeros(self.nv)
            self._prev_v_kin = None
        fc = self.params.target_velocity_cutoff_hz
        if fc is not None and self._prev_v_kin is not None:
            a = float(smoothing_factor(fc, dt))
            qd_kin = a * qd_kin + (1.0 - a) * self._prev_v_kin
        qdd_kin = None  # feed-forward acceleration, None = off
        if self.params.feedforward_acceleration and self._prev_v_kin is not None:
            qdd_kin = (qd_kin - self._prev_v_kin) / dt
        self._prev_root_v = None if self._prev_q_kin is None else (q_kin[:3] - self._prev_q_kin[:3]) / dt
        self._prev_q_kin, self._prev_v_kin = q_kin, qd_kin

        extra = self._prepare_extra(extra_contacts)
        self._hand_load = self._checked_hand_load(hand_load_world_N)
        if self._hand_load is not None:
            c["hand_load_frames"] += 1
        feet_seen = True
        if feet_observed is not None:
            seen = np.asarray(feet_observed)
            if seen.shape != (2,):
                raise InputShapeError(f"feet_observed: expected shape (2,), got {seen.shape}")
            feet_seen = bool(np.any(seen.astype(bool)))
        if not feet_seen:
            c["feet_unobserved"] += 1
        q_tgt, corrected = q_kin, False
        if self._lean is not None and camera_position_world_m is not None:
            q_tgt = self._lean_corrected(q_kin, flags, bool(stationary) and extra is None and self._hand_load is None
                                         and feet_seen, dt, camera_position_world_m)
        self._balance_eval = None
        if self.params.pose_correction and extra is None and feet_seen:
            self._flags_for_balance = flags
            q_tgt, corrected = self._corrector.correct(q_tgt, bool(stationary))
            if corrected:
                c["pose_corrections"] += 1
        hold = bool(stationary) and self.params.hold_contacts_when_stationary
        return self._simulate(q_tgt, qd_kin, qdd_kin, flags, dt, corrected, fallback, extra, hold)

    @property
    def lean_prior_rad(self) -> float:
        """The lean prior's current estimate [rad] (removed from every target; positive: the
        kinematic CoM leans away from the camera), 0 when ``lean_prior`` is off."""
        return 0.0 if self._lean is None else self._lean.lean_rad

    def _lean_corrected(self, q_kin: np.ndarray, flags: np.ndarray, stationary: bool, dt: float,
                        camera_position_world_m) -> np.ndarray:
        """The lean prior (:class:`~mocap_nodes.core.balance.LeanPrior`): update its estimate
        from ``q_kin`` when the person stands still on both feet, and return ``q_kin`` with
        the estimated lean removed."""
        try:
            cam = np.asarray(camera_position_world_m, float).reshape(3)
        except (TypeError, ValueError):
            cam = None
        if cam is None or not np.isfinite(cam).all():
            self.counters["bad_camera_position"] += 1
            return q_kin
        com, pos, _ = self._kinematics(q_kin)  # FK of q_kin now in self.data
        plane = self.plane
        centre = plane.from_plane_2d(plane.to_plane_2d(pos.mean(axis=0)))
        e = self._lean.viewing_axis(centre, cam, plane)
        if e is None:
            return q_kin
        qualifies = stationary and bool(flags[:2].any()) and bool(flags[2:].any())
        reach = self.params.lean_prior_max_hand_reach_m
        if qualifies and reach is not None:
            # quiet stance only: a hand out in front may hold a load the body leans against
            oMi, axes = self.data.oMi, plane.R_world_plane[:, :2]
            for wrist, hip in self._lean_reach_joints:
                d = (oMi[wrist].translation - oMi[hip].translation) @ axes
                if float(d @ d) > reach * reach:
                    qualifies = False
                    break
        if self._lean.update(dt, com, centre, e, plane, self._standing_com_height_m, qualifies):
            self.counters["lean_prior_updates"] += 1
        lean = self._lean.lean_rad
        if lean == 0.0:
            return q_kin
        pts = np.vstack([np.array([T.translation for T in self.data.oMi[1:]]), pos])
        pivot = LeanPrior.pivot(pts, cam, centre, e, plane)
        return self._apply_lean(q_kin, cross(plane.normal_world, e), pivot, -lean)

    def _checked_hand_load(self, load) -> Optional[np.ndarray]:
        """(2, 3) hand forces [N, world] or None (none / all zero / malformed: counted)."""
        if load is None:
            return None
        try:
            f = np.asarray(load, float).reshape(2, 3)
        except (TypeError, ValueError):
            f = None
        if f is None or not np.isfinite(f).all():
            self.counters["bad_hand_load"] += 1
            return None
        return f if np.any(f != 0.0) else None

    def _hand_load_generalised(self) -> np.ndarray:
        """J^T F (nv,) of :attr:`_hand_load` at the palm points (frame Jacobians of the
        current ``self.data``: after computeJointJacobians + updateFramePlacements)."""
        pin, out = self._pin, np.zeros(self.nv)
        for side, fids in enumerate(self._hand_fids):
            f = self._hand_load[side] / len(fids)
            if not np.any(f):
                continue
            for fid in fids:
                J = pin.getFrameJacobian(self.model, self.data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
                out += J.T @ f
        return out

    def _prepare_extra(self, extra_contacts) -> Optional[_ExtraContacts]:
        """Validate scene contacts into arrays (None when there are none)."""
        kmax = self.params.max_extra_contacts
        if extra_contacts is None or kmax == 0:
            return None
        rows = []
        for e in extra_contacts:
            try:
                fid = self.model.getFrameId(str(e.link_frame))
                p_link = np.asarray(e.p_link, float).reshape(3)
                n = np.asarray(e.normal_world, float).reshape(3)
                s_w = np.asarray(e.scene_point_world_m, float).reshape(3)
                prob = float(getattr(e, "probability", 1.0))
            except (AttributeError, TypeError, ValueError):
                self.counters["bad_extra_contact"] += 1
                continue
            norm = float(np.linalg.norm(n)) if np.all(np.isfinite(n)) else 0.0
            if (fid >= self.model.nframes or norm < 1e-6 or not np.all(np.isfinite(p_link))
                    or not np.all(np.isfinite(s_w)) or not math.isfinite(prob)):
                self.counters["bad_extra_contact"] += 1
                continue
            rows.append((prob, fid, p_link, n / norm, s_w))
        if not rows:
            return None
        if len(rows) > kmax:
            self.counters["extra_contacts_dropped"] += len(rows) - kmax
            rows = sorted(rows, key=lambda r: -r[0])[:kmax]
        n = np.array([r[3] for r in rows])
        R = tangent_basis(n)  # (K, 3, 3) columns t, b, n in world
        return _ExtraContacts(fid=[r[1] for r in rows], p_link=np.array([r[2] for r in rows]),
                              R_world_contact=R, scene_point_world_m=np.array([r[4] for r in rows]),
                              frames=tuple(self.model.frames[r[1]].name for r in rows))

    def _extra_geometry(self, X: _ExtraContacts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """At the last joint Jacobians / frame placements: scene gaps (K,) [m] (along each
        normal, minus floor_clearance_m), point Jacobians (K, 3, nv) in contact axes and the
        points (K, 3) [m, world]."""
        pin, model, data = self._pin, self.model, self.data
        K = len(X.fid)
        gap = np.empty(K)
        P = np.empty((K, 3))
        J = np.empty((K, 3, self.nv))
        for i, fid in enumerate(X.fid):
            oMf = data.oMf[fid]
            r = oMf.rotation @ X.p_link[i]
            J6 = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            J_lin = J6[:3] - skew(r) @ J6[3:]
            R = X.R_world_contact[i]
            J[i] = R.T @ J_lin
            P[i] = oMf.translation + r
            gap[i] = float(R[:, 2] @ (P[i] - X.scene_point_world_m[i]))
        return gap - self.params.floor_clearance_m, J, P

    # ----------------------------------------------------------------- the physics loop
    def _simulate(self, q_tgt, v_tgt, a_tgt, flags, dt, corrected, fallback, extra=None,
                  hold_flagged: bool = False) -> PhysicsResult:
        pin, model, data, p = self._pin, self.model, self.data, self.params
        if p.step_s is None:
            n = max(p.iterations, int(math.ceil(dt / p.max_step_s - 1e-9)))
            phi = dt / n
        else:
            phi = min(p.step_s, p.max_step_s)
            n = p.iterations
        R_pl = self.plane.R_world_plane
        q, v = self._q, self._v
        nv = self.nv
        # target velocity/acceleration rotated from q_tgt's body frame into q's (per sub-step)
        R_tgt = _quat_to_R(q_tgt[3:7])
        tau_sum = np.zeros(nv)
        K = 0 if extra is None else len(extra.fid)
        slots = 0 if extra is None else self.params.max_extra_contacts
        n_pts = N_POINTS + slots
        pose = self._pose_qp(slots)
        lam_sum = np.zeros((n_pts, 3))
        lam_prev = self._lam_prev.get(slots, np.zeros(3 * n_pts))
        sigma = p.sliding_sigma_mps
        status = "ok"
        active = np.zeros(N_CONTACTS, bool)
        qdd = np.zeros(nv)
        if self._balance_eval is not None and self._balance_eval[0] is q_tgt:
            pos_tgt = self._balance_eval[1]  # the pose corrector's FK of this very array
        else:
            _, pos_tgt, _ = self._kinematics(q_tgt)
        h_tgt = self.plane.height(pos_tgt)  # target contact heights (4,) [m]
        tb_tgt = pos_tgt @ R_pl[:, :2]  # target contact positions in plane axes (4, 2) [m]
        if p.contact_target_speed_mps is not None:
            # a flagged link whose target slides over the floor faster than this is moving,
            # not planted (the contact definition of 3.4.2 needs a low velocity too); speed
            # of the target positions low-passed at target_velocity_cutoff_hz (3 Hz if None)
            if self._prev_tgt_tb is None:
                self._prev_tgt_tb = tb_tgt
            fc = 3.0 if p.target_velocity_cutoff_hz is None else p.target_velocity_cutoff_hz
            a = float(smoothing_factor(fc, dt))
            tb_lp = self._prev_tgt_tb + a * (tb_tgt - self._prev_tgt_tb)
            step_tb = tb_lp - self._prev_tgt_tb
            fast = np.sqrt(np.einsum("ij,ij->i", step_tb, step_tb)) / dt > p.contact_target_speed_mps
            if not hold_flagged:  # stationary: Stage II's contact outranks the target's motion
                flags = flags & ~fast
            self._prev_tgt_tb = tb_lp
        rising = ((h_tgt - self._prev_tgt_h) / dt > p.liftoff_target_speed_mps
                  if self._prev_tgt_h is not None else np.zeros(N_CONTACTS, bool))
        self._prev_tgt_h = h_tgt
        if hold_flagged:
            rising[:] = False
        for _ in range(n):
            M = pin.crba(model, data, q)
            h_nle = pin.nonLinearEffects(model, data, q, v)
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacements(model, data)
            if self._hand_load is not None:  # external hand forces: M qdd + h = tau + J_c^T lambda + J_h^T F
                h_nle = h_nle - self._hand_load_generalised()
            R_q = data.oMi[1].rotation
            Rrel = R_q.T @ R_tgt
            vt = v_tgt.copy()
            vt[:6] = np.matmul(v_tgt[:6].reshape(2, 3), Rrel.T).ravel()  # root linear, angular
            qdd_des = self._kp * pin.difference(model, q, q_tgt) + self._kd * (vt - v)
            if a_tgt is not None:
                qdd_des += a_tgt
                qdd_des[:3] += Rrel @ a_tgt[:3] - a_tgt[:3]
                qdd_des[3:6] += Rrel @ a_tgt[3:6] - a_tgt[3:6]
            geo = self._contact_geometry()
            height, collide, h_edge = geo.height_m, geo.collides, geo.edge_height_m - p.floor_clearance_m
            active = (flags & (height < p.contact_height_psi_m)) | collide
            Jc_pl, J_edge_pl = geo.J_centre_plane, geo.J_edge_plane
            # velocity rows per link: t, b of the centre, n of both edges (eq. 3.8)
            rows = np.empty((N_CONTACTS, 4, nv))
            rows[:, 0:2] = Jc_pl[:, 0:2]
            rows[:, 2:4] = J_edge_pl[:, 2].reshape(N_CONTACTS, 2, nv)
            rows = rows.reshape(N_ROWS, nv)
            r0 = rows @ v  # current row velocities [m/s]
            low_n = self._normal_speed_floor(h_edge, phi)  # (4, 2)
            touching = active & (height < p.sliding_height_m)  # no-slide rows: on the floor only
            drift = self._zero_tb
            if p.contact_drift_rate_hz > 0.0 and np.count_nonzero(touching):
                # a planted link may creep towards its kinematic target position
                e = tb_tgt - geo.centre_world_m @ R_pl[:, :2]
                if p.contact_drift_deadband_m > 0.0:
                    e = np.sign(e) * np.maximum(np.abs(e) - p.contact_drift_deadband_m, 0.0)
                drift = np.minimum(np.maximum(p.contact_drift_rate_hz * e, -p.contact_drift_max_mps),
                                   p.contact_drift_max_mps)
            lo = np.empty((N_CONTACTS, 4))
            hi = np.empty((N_CONTACTS, 4))
            lo[:, 0:2] = np.where(touching[:, None], np.minimum(drift, 0.0) - sigma, -np.inf)
            hi[:, 0:2] = np.where(touching[:, None], np.maximum(drift, 0.0) + sigma, np.inf)
            # normal rows: >= low_n (= 0 on the floor, eq. 3.8; may descend onto it)
            lo[:, 2:4] = low_n if p.nonpenetration_all_points else np.where(active[:, None], low_n, -np.inf)
            if p.liftoff_sigma_mps is not None:
                # Stage II says "in contact" and the kinematic target point is not rising:
                # lift-off speed bounded (a target foot lifting off may rise freely)
                capped = active & flags & ~rising
                hi[:, 2:4] = np.where(capped[:, None], np.maximum(low_n, 0.0) + p.liftoff_sigma_mps, np.inf)
            else:
                hi[:, 2:4] = np.inf
            lo, hi = lo.reshape(-1), hi.reshape(-1)
            # links that may carry force: active and touching the floor (a flagged link still
            # hovering within psi gets no force: it would hold the body up in the air)
            loaded = touching if p.grf_touching_only else active
            row_active = np.repeat(loaded, 4)
            pt_active = np.repeat(loaded, 2)
            J_pts = J_edge_pl  # (points, 3, nv), each in its contact axes (t, b, n)
            P_pts, R_pts = geo.edge_world_m, None  # points [m, world]; contact axes (None: plane)
            if slots:  # scene contacts: rows t, b, n per slot; unused slots free / unloaded
                gap_x, J_x, P_x = self._extra_geometry(extra)
                touch_x = np.zeros(slots, bool)  # on the surface: no-slide rows
                touch_x[:K] = gap_x < p.sliding_height_m
                load_x = np.zeros(slots, bool)  # asserted and within psi: may carry force (eq. 3.5)
                load_x[:K] = gap_x < p.contact_height_psi_m
                Jx = np.zeros((slots, 3, nv))
                Jx[:K] = J_x
                lo_x = np.full((slots, 3), -np.inf)
                hi_x = np.full((slots, 3), np.inf)
                lo_x[:K, 2] = self._normal_speed_floor(gap_x, phi)
                lo_x[touch_x, 0:2] = -sigma
                hi_x[touch_x, 0:2] = sigma
                if p.liftoff_sigma_mps is not None:  # asserted contacts: bounded lift-off
                    hi_x[load_x, 2] = np.maximum(lo_x[load_x, 2], 0.0) + p.liftoff_sigma_mps
                rows = np.concatenate([rows, Jx.reshape(3 * slots, nv)])
                r0 = rows @ v
                lo = np.concatenate([lo, lo_x.reshape(-1)])
                hi = np.concatenate([hi, hi_x.reshape(-1)])
                row_active = np.concatenate([row_active, np.repeat(load_x, 3)])
                pt_active = np.concatenate([pt_active, load_x])
                J_pts = np.concatenate([J_edge_pl, Jx])
                P_pts = np.concatenate([geo.edge_world_m, np.zeros((slots, 3))])
                P_pts[N_POINTS:N_POINTS + K] = P_x
                R_pts = np.concatenate([np.broadcast_to(R_pl, (N_POINTS, 3, 3)),
                                        np.broadcast_to(np.eye(3), (slots, 3, 3))])
                R_pts[N_POINTS:N_POINTS + K] = extra.R_world_contact
            J_edge_flat = J_pts.reshape(3 * n_pts, nv)
            # --- GRF QP (eq. 3.6)
            lam = np.zeros(3 * n_pts)
            any_loaded = bool(np.count_nonzero(pt_active))
            if any_loaded:
                qdd_grf = qdd_des
                if p.grf_contact_consistent:
                    qdd_grf = self._contact_consistent(q, M, rows[row_active], r0[row_active], qdd_des,
                                                       lo[row_active], hi[row_active], phi)
                cols, split = self._loaded_columns(pt_active)  # the loaded points' force components
                grf = self._grf_qp(len(cols) // 3)
                R_grf = R_pl if R_pts is None else R_pts
                if p.grf_angular_momentum_scale == 1.0:
                    A6 = J_edge_flat[cols, :6].T  # (6, 3 k): J_1^T R per loaded point
                    b6 = M[:6] @ qdd_grf + h_nle[:6]
                else:
                    A6, b6 = self._centroidal_rows(q, v, qdd_grf, P_pts, R_grf)
                    A6 = A6[:, cols]
                WA = A6 * self._grf_row_w[:, None]  # row weights: force rows 1, moment rows r
                grf.H[:] = 2.0 * (A6.T @ WA)
                grf.H.flat[::len(cols) + 1] += 2.0 * (p.grf_regularisation + p.grf_temporal_weight)
                if p.grf_split_prior_weight > 0.0 and split is not None:
                    # CoM from the composite inertia of the whole body (the free-flyer block of
                    # M, root frame: M[:3, 3:6] = -m [c]x), no extra kinematics pass
                    S = M[:3, 3:6] / M[0, 0]
                    com_w = data.oMi[1].act(np.array([S[1, 2], -S[0, 2], S[0, 1]]))
                    a_split = self._split_prior_row(com_w, P_pts, split)
                    grf.H[:] += 2.0 * p.grf_split_prior_weight * np.outer(a_split, a_split)
                grf.g[:] = -2.0 * (WA.T @ b6 + p.grf_temporal_weight * lam_prev[cols])
                res = grf.solve()
                if not res.success:
                    self.counters["grf_qp_failed"] += 1
                    status = f"grf_failed: {res.status}"
                    break
                lam[cols] = grf.x
            lam_prev = lam
            # --- pose QP (eq. 3.9 with tau eliminated)
            JtL = lam @ J_edge_flat  # J^T G lambda
            MW = M * self._w
            w_trk = self._w_track if any_loaded else self._w_track_flight
            pose.H[:] = 2.0 * (MW @ M)
            pose.H.flat[::nv + 1] += 2.0 * w_trk
            pose.g[:] = 2.0 * (MW @ (h_nle - JtL) - w_trk * qdd_des)
            pose.A[:] = phi * rows
            np.subtract(lo, r0, out=pose.lba)
            np.subtract(hi, r0, out=pose.uba)
            res = pose.solve()
            if not res.success:
                self.counters["pose_qp_failed"] += 1
                status = f"pose_failed: {res.status}"
                break
            qdd = pose.x.copy()
            if any_loaded and p.grf_from_realised:
                # the forces of the motion the pose QP realised: eq. 3.6 again at its qdd (the
                # same QP and rows A6, only the target b6 changes); they give the published
                # forces, joint torques and root residual, the motion stays as solved
                b6 = (M[:6] @ qdd + h_nle[:6] if p.grf_angular_momentum_scale == 1.0
                      else self._centroidal_rows(q, v, qdd, P_pts, R_grf)[1])
                grf.g[:] = -2.0 * (WA.T @ b6 + p.grf_temporal_weight * lam_prev[cols])
                res = grf.solve()
                if res.success:
                    lam = np.zeros(3 * n_pts)
                    lam[cols] = grf.x
                    lam_prev = lam
                    JtL = lam @ J_edge_flat
                else:  # keep the first forces (the motion was solved with them)
                    self.counters["grf_realised_failed"] += 1
            tau_sum += M @ qdd + h_nle - JtL
            lam_sum += lam.reshape(n_pts, 3)
            # --- semi-implicit Euler (eq. 3.1)
            v = v + phi * qdd
            q = pin.integrate(model, q, phi * v)
        if status == "ok" and not (np.isfinite(q).all() and np.isfinite(v).all()
                                   and float(np.abs(v).max()) <= p.max_speed):
            self.counters["diverged"] += 1
            status = "diverged"
        d_root = q[:3] - q_tgt[:3]
        if status == "ok" and math.sqrt(float(d_root @ d_root)) > p.max_root_error_m:
            self.counters["tracking_lost"] += 1
            status = "tracking lost"
        if status != "ok":
            self._reinit(q_tgt, v_tgt, keep_history=True, flags=flags)
            r = self._passthrough(q_tgt, v_tgt, flags, "passthrough", status)
            r.pose_corrected = corrected
            return r
        self._q, self._v = q, v
        self._lam_prev[slots] = lam_prev
        tau_raw = tau_sum / n
        lam_mean = lam_sum / n
        lam_raw = lam_mean[:N_POINTS] @ R_pl.T  # (8, 3) world, per edge point
        lam_w, tau = self._output_lowpass(lam_raw, tau_raw, J_edge_pl, R_pl, dt)
        lam_w, tau = self._output_horizontal_total(lam_w, lam_raw, tau, J_edge_pl, R_pl, dt)
        res = self._result(q, v, qdd, q_tgt, v_tgt, tau, lam_w, active, status, fallback,
                           corrected, n, phi)
        res.foot_force_raw_world_N = _foot_forces(lam_raw.reshape(N_CONTACTS, 2, 3).sum(axis=1))
        res.root_residual_raw_wrench = tau_raw[:6].copy()
        if K:
            res.extra_contact_force_world_N = np.einsum("kij,kj->ki", extra.R_world_contact,
                                                        lam_mean[N_POINTS:N_POINTS + K])
            res.extra_contact_frames = extra.frames
            # FK of q is current in self.data (computed by _result)
            res.extra_contact_points_world_m = np.array(
                [self.data.oMf[f].act(extra.p_link[i]) for i, f in enumerate(extra.fid)])
        return res

    def _split_prior_row(self, com_world_m: np.ndarray, P_pts: np.ndarray, split: tuple) -> np.ndarray:
        """Row a (3 k,) over the loaded force components (contact axes) with a @ lambda =
        (1 - s) F_R,n - s F_L,n [N], s = the right foot's quasi-static share in [0, 1]: the
        lever rule of the floor projection of ``com_world_m`` (3,) between the loaded sole
        points' centres of each foot (``P_pts`` [m, world], sole points first; ``split``
        from :meth:`_loaded_columns`; PhysicsParams.grf_split_prior_weight)."""
        w_l, w_r, a_both, a_r = split
        c_l = w_l @ P_pts[0:4]
        axes = self.plane.R_world_plane[:, :2]
        d = (w_r @ P_pts[4:N_POINTS] - c_l) @ axes
        share = float((com_world_m - c_l) @ axes @ d) / max(float(d @ d), 1e-9)
        return a_r - min(max(share, 0.0), 1.0) * a_both

    def _contact_geometry(self) -> "_ContactGeometry":
        """Contact links at the configuration of the last forward kinematics / joint
        Jacobians in ``self.data``: per link its frame (centre) and two edge points
        +-``contact_half_width_m`` along the foot's lateral axis l (forces there can hold a
        roll moment). Linear Jacobians in plane axes (t, b, n); edge velocity
        ``v_c + omega x (+-w l) = J_lin v -+ w [l]x J_ang v``."""
        pin, model, data = self._pin, self.model, self.data
        nrm = self.plane.normal_world
        J6, T = self._geo_J6, self._geo_T
        for j, fid in enumerate(self._fid):
            J6[j] = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
            T[j] = data.oMf[fid].homogeneous
        pc, R_f = T[:, :3, 3], T[:, :3, :3]
        height, sphere_dist = self._heights(pc, R_f)
        collide = sphere_dist <= self.params.floor_collision_margin_m
        lat = R_f[:, :, 1]
        w = self._half_width
        R_plT = self.plane.R_world_plane.T
        J_lin = np.matmul(R_plT, J6[:, :3])  # (4, 3, nv) centre, plane axes
        X = np.matmul(np.matmul(R_plT, skew(lat)), J6[:, 3:])  # [l]x J_ang in plane axes
        J_edge = np.empty((N_CONTACTS, 2) + J_lin.shape[1:])
        np.subtract(J_lin, w * X, out=J_edge[:, 0])  # edge +w l
        np.add(J_lin, w * X, out=J_edge[:, 1])  # edge -w l
        E = w * lat[:, None, :] * self._edge_sign  # (4, 2, 3) edge offsets [m]
        return _ContactGeometry(
            height_m=height, collides=collide, centre_world_m=pc.copy(),
            edge_world_m=(pc[:, None, :] + E).reshape(N_POINTS, 3),
            edge_height_m=height[:, None] + E @ nrm,
            J_centre_plane=J_lin, J_edge_plane=J_edge.reshape(N_POINTS, 3, self.nv))

    def _normal_speed_floor(self, gap_m: np.ndarray, phi: float) -> np.ndarray:
        """Lower bound of a contact point's normal velocity [m/s] for gaps ``gap_m`` [m]: a
        point above the surface may reach it within the sub-step (-gap / phi), a penetrating
        one is pushed out by ``penetration_recovery`` of its depth, at most
        ``penetration_recovery_max_mps``."""
        p = self.params
        reach = gap_m * (-1.0 / phi)
        return np.where(gap_m >= 0.0, reach,
                        np.minimum(p.penetration_recovery * reach, p.penetration_recovery_max_mps))

    def _centroidal_rows(self, q, v, qdd, P_world, R_world_contact):
        """Eq. 3.6's six equations written about the CoM in the world frame (the same
        Newton-Euler balance of the whole body as the root rows M_1 qdd + c_1):
        ``sum f_i = m (a_com - g)`` and ``sum (p_i - c) x f_i = s dL/dt`` with the rate of the
        centroidal angular momentum scaled by ``grf_angular_momentum_scale`` = s. Returns
        (A (6, 3 n), b (6,)) for forces in contact axes ``R_world_contact`` ((3, 3) for all
        points or (n, 3, 3))."""
        pin, model, data = self._pin, self.model, self.data
        pin.computeCentroidalMomentumTimeVariation(model, data, q, v, qdd)
        dh = data.dhg
        c = data.com[0]
        m = self._total_mass
        b = np.concatenate([np.asarray(dh.linear) - m * np.asarray(model.gravity.linear),
                            self.params.grf_angular_momentum_scale * np.asarray(dh.angular)])
        R = np.broadcast_to(R_world_contact, (P_world.shape[0], 3, 3))
        A = np.empty((6, P_world.shape[0], 3))
        A[:3] = R.transpose(1, 0, 2)
        A[3:] = np.matmul(skew(P_world - c), R).transpose(1, 0, 2)
        return A.reshape(6, -1), b

    def _contact_consistent(self, q, M, rows, r0, qdd_des, lo, hi, phi) -> np.ndarray:
        """qdd_des plus the acceleration that contact forces along the active velocity
        ``rows`` would add (Gauss' principle: ``qdd = qdd_des + M^-1 J_a^T mu``) so that the
        row velocities after the sub-step, ``r0 + phi rows qdd``, are clipped into [lo, hi]."""
        u = r0 + phi * (rows @ qdd_des)
        du = np.minimum(np.maximum(u, lo), hi) - u
        if not np.count_nonzero(du):
            return qdd_des
        _, MiJt, info = _dposv(M, rows.T)  # M^-1 J_a^T by a Cholesky solve of M (SPD)
        if info != 0:
            MiJt = self._pin.computeMinverse(self.model, self.data, q) @ rows.T
        G = rows @ MiJt
        G.flat[::G.shape[0] + 1] += 1e-9 * (1.0 + G.trace())  # rows of one foot are dependent
        _, mu, info = _dposv(G, du / phi)  # LAPACK Cholesky solve: ~5x less overhead than numpy's
        if info != 0:  # not positive definite (cannot happen with M^-1 > 0; be safe)
            mu = np.linalg.lstsq(G, du / phi, rcond=None)[0]
        return qdd_des + MiJt @ mu

    # ----------------------------------------------------------------- outputs
    def _kinematics(self, q: np.ndarray):
        """FK at q (``self.data`` then holds it): (CoM [m], contact frame positions (4, 3)
        [m], contact frame rotations (4, 3, 3))."""
        pin = self._pin
        com = pin.centerOfMass(self.model, self.data, q).copy()  # also runs forward kinematics
        pin.updateFramePlacements(self.model, self.data)
        T = np.array([self.data.oMf[f].homogeneous for f in self._fid])
        return com, T[:, :3, 3], T[:, :3, :3]

    def _heights(self, pos: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(contact frame heights (4,) [m], contact sphere signed floor distances (4,) [m])
        from the contact frames' positions (4, 3) and rotations (4, 3, 3)."""
        centres = pos + np.matmul(rot, self._sphere_c[:, :, None])[:, :, 0]
        return self.plane.height(pos), self.plane.height(centres) - self._sphere_r

    def _result(self, q, v, qdd, q_tgt, v_tgt, tau, lam_pts_w, active, status, fallback,
                corrected, n, phi) -> PhysicsResult:
        """Assemble the frame's result; ``lam_pts_w`` (8, 3) [N] world forces per edge point."""
        com, pos, rot = self._kinematics(q)
        lat = rot[:, :, 1]
        poly = support_polygon(pos[active], lat[active], self._half_width, self.plane)
        balanced = poly.contains(self.plane.to_plane_2d(com))
        edges = (pos[:, None, :] + self._half_width * lat[:, None, :] * self._edge_sign).reshape(N_POINTS, 3)
        fn = lam_pts_w @ self.plane.normal_world
        cop = centre_of_pressure(edges, fn, self.plane, self.params.contact_force_threshold_N)
        application = force_application_points(edges, fn, pos)
        lam_w = lam_pts_w.reshape(N_CONTACTS, 2, 3).sum(axis=1)
        hull_w = self.plane.from_plane_2d(poly.vertices_2d)[:, :2] if len(poly.vertices_2d) else np.zeros((0, 2))
        res = PhysicsResult(
            q=q.copy(), v=v.copy(), qdd=qdd.copy(), q_target=q_tgt.copy(),
            v_target=v_tgt.copy(), tau_joint_Nm=tau[6:].copy(), root_residual_wrench=tau[:6].copy(),
            contact_force_world_N=lam_w, foot_force_world_N=_foot_forces(lam_w),
            contact_active=active.copy(), com_world_m=com, cop_world_m=cop,
            support_polygon_world_m=hull_w, balanced=bool(balanced), solver_status=status,
            fallback=fallback, pose_corrected=corrected, substeps=n, step_s=phi,
            counters=dict(self.counters), contact_point_world_m=application)
        self._last = res
        return res

    def _output_lowpass(self, lam_pts_w: np.ndarray, tau: np.ndarray, J_edge_pl: np.ndarray,
                        R_pl: np.ndarray, dt: float):
        """(edge-point forces (8, 3) [N], tau (nv,)) after the causal output low-pass
        (PhysicsParams.output_force_cutoff_hz; two cascaded first-order stages, restarted with
        the physics state). A link that carried no force in this frame publishes none (no
        filter tail on a lifted foot; the filter state runs on), and tau gains that tail's
        J^T (tau = M qdd + h - J^T lambda; ``J_edge_pl``, ``R_pl`` as in
        :meth:`_output_horizontal_total`), so that forces and torques stay one filtered
        equation of motion: the force the filtered motion still needs goes to the root
        residual and the joints."""
        fc = self.params.output_force_cutoff_hz
        if fc <= 0.0:
            return lam_pts_w, tau
        x = np.concatenate([lam_pts_w.ravel(), tau])
        if self._out_lp is None or not (math.isfinite(dt) and dt > 0.0):
            self._out_lp = np.stack([x, x])
        else:
            cascade_lowpass_update(self._out_lp, x, fc, dt)
        y = self._out_lp[1]
        lam = y[:3 * N_POINTS].reshape(N_POINTS, 3).copy()
        tau_lp = y[3 * N_POINTS:].copy()
        unloaded = ~np.any(lam_pts_w.reshape(N_CONTACTS, 6) != 0.0, axis=1)  # per link
        if unloaded.any():
            tail = np.zeros((N_CONTACTS, 2, 3))
            tail[unloaded] = lam.reshape(N_CONTACTS, 2, 3)[unloaded]
            lam.reshape(N_CONTACTS, 2, 3)[unloaded] = 0.0
            # tau = M qdd + h - J^T lambda: a force taken away adds its J^T back
            tau_lp += np.einsum("pi,pin->n", tail.reshape(N_POINTS, 3) @ R_pl, J_edge_pl[:N_POINTS])
        return lam, tau_lp

    def _output_horizontal_total(self, lam_w: np.ndarray, lam_raw: np.ndarray, tau: np.ndarray,
                                 J_edge_pl: np.ndarray, R_pl: np.ndarray, dt: float):
        """(edge-point forces (8, 3) [N, world], tau (nv,)) with the soles' total horizontal
        force low-passed (PhysicsParams.output_horizontal_force_cutoff_hz) and divided over
        the points by their share of the normal force in ``lam_w``; tau changes by -J^T of the
        force change (``J_edge_pl`` (>= 8, 3, nv): the points' Jacobians in the plane axes
        ``R_pl`` (3, 3), world <- plane, of the frame's last sub-step) so that the equation of
        motion still holds with the published forces. ``lam_raw``: unfiltered frame means."""
        fc = self.params.output_horizontal_force_cutoff_hz
        if fc <= 0.0:
            return lam_w, tau
        n = self.plane.normal_world
        h = lam_raw.sum(axis=0)
        h = h - float(h @ n) * n  # total horizontal force of the frame [N, world]
        if self._out_h_lp is None:
            # starts from 0, the horizontal force of a body that is not accelerating: the
            # first frames of a track are the noisiest (a start at their value decays for ~1 s)
            self._out_h_lp = np.zeros((2, 3))
        if math.isfinite(dt) and dt > 0.0:
            cascade_lowpass_update(self._out_h_lp, h, fc, dt)
        fn_signed = lam_w @ n  # (8,) published normal forces [N]
        fn = np.maximum(fn_signed, 0.0)
        total_n = float(fn.sum())
        if total_n <= self.params.contact_force_threshold_N:
            return lam_w, tau
        h_lp = self._out_h_lp[1].copy()
        cap = self.params.friction_mu * total_n  # |t|, |b| <= mu n at every point (eq. 2.5)
        norm = float(np.linalg.norm(h_lp))
        if norm > cap:
            h_lp *= cap / norm
        lam = np.outer(fn_signed, n) + np.outer(fn / total_n, h_lp)
        d_pl = (lam - lam_w) @ R_pl  # (8, 3) force change in the plane axes
        tau = tau - np.einsum("pi,pin->n", d_pl, J_edge_pl[:N_POINTS])
        return lam, tau

    def _nan_result(self, q, v, q_tgt, v_tgt, flags, status, fallback) -> PhysicsResult:
        """A result whose forces/torques are unknown (NaN): hold / passthrough frames. The
        contact mask is eq. 3.5 evaluated at ``q``; the CoP is NaN (no force estimate)."""
        nan = np.full(self.nv, np.nan)
        lam = np.full((N_POINTS, 3), np.nan)
        active = self._refined_mask(q, flags)
        return self._result(q, v, nan, q_tgt, v_tgt, nan, lam, active, status, fallback, False, 0, 0.0)

    def _passthrough(self, q_kin, qd_kin, flags, fallback, status) -> PhysicsResult:
        """Kinematic passthrough: output the kinematic estimate for this frame."""
        self.counters["passthrough"] += 1
        v = np.zeros(self.nv) if qd_kin is None else qd_kin
        return self._nan_result(q_kin, v, q_kin, v, flags, status, fallback)

    def _hold(self, dt: float, status: str) -> PhysicsResult:
        """Hold the last physics state (velocity zeroed) for an unusable frame."""
        if math.isfinite(dt) and dt > 0.0:
            self._held_s += dt
        if self._q is None:
            nanq, nanv = np.full(self.nq, np.nan), np.full(self.nv, np.nan)
            lam = np.full((N_CONTACTS, 3), np.nan)
            return PhysicsResult(nanq, nanv, nanv.copy(), nanq.copy(), nanv.copy(),
                                 np.full(self.nv - 6, np.nan), np.full(6, np.nan), lam,
                                 np.full((2, 3), np.nan), np.zeros(N_CONTACTS, bool), np.full(3, np.nan),
                                 np.full(3, np.nan), np.zeros((0, 2)), False, status, "hold", False, 0, 0.0,
                                 dict(self.counters))
        self._v = np.zeros(self.nv)
        flags = self._last.contact_active if self._last is not None else np.zeros(N_CONTACTS, bool)
        last_tgt = self._last.q_target if self._last is not None else self._q
        return self._nan_result(self._q, self._v, last_tgt, np.zeros(self.nv), flags, status, "hold")

    # ----------------------------------------------------------------- helpers
    def _reinit(self, q_kin, qd_kin, keep_history: bool = False, flags=None) -> None:
        """Restart the physics state at the kinematic estimate (velocity qd_kin or 0),
        placed on the floor (:meth:`_placed_on_floor`)."""
        hist = (self._prev_q_kin, self._prev_v_kin)
        self._clear_state()
        if keep_history and hist[1] is not None and self._plausible_speed(hist[1]):
            self._prev_q_kin, self._prev_v_kin = hist
        self._q = self._placed_on_floor(q_kin, flags)
        self._v = qd_kin.copy() if qd_kin is not None and self._plausible_speed(qd_kin) else np.zeros(self.nv)

    def _plausible_speed(self, v: np.ndarray) -> bool:
        """``v`` (nv,) finite and no component above PhysicsParams.max_speed."""
        return bool(np.all(np.isfinite(v))) and float(np.abs(v).max()) <= self.params.max_speed

    def _placed_on_floor(self, q: np.ndarray, flags=None) -> np.ndarray:
        """``q`` shifted along the floor normal: raised so that no contact point is below
        the floor (a kinematic estimate often is; starting the physics there would push the
        feet out at once), and, when ``PhysicsParams.init_on_floor`` and Stage II flags a
        contact (``flags`` (4,) bool), lowered until the lowest contact point rests on it
        (a monocular fit's first frames often float centimetres above the floor; starting
        there, the body falls without support and the legs fold)."""
        h, _ = self.contact_heights(q)
        low = float(np.min(h)) - self.params.floor_clearance_m
        lower = self.params.init_on_floor and flags is not None and bool(np.any(flags))
        if not (low < 0.0 or (lower and low > 0.0)):
            return q.copy()
        out = q.copy()
        out[:3] -= low * self.plane.normal_world
        return out

    @staticmethod
    def _normalised(q: np.ndarray) -> np.ndarray:
        q = q.copy()
        q[3:7] /= math.sqrt(float(q[3:7] @ q[3:7]))
        return q

    def contact_heights(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(contact frame heights (4,) [m], contact sphere signed floor distances (4,) [m]) at q."""
        _, pos, rot = self._kinematics(q)
        return self._heights(pos, rot)

    def _mask(self, h: np.ndarray, d: np.ndarray, flags: np.ndarray) -> np.ndarray:
        """Eq. 3.5 from contact heights ``h`` and sphere floor distances ``d`` (4,) [m]."""
        p = self.params
        return (np.asarray(flags, bool) & (h < p.contact_height_psi_m)) | (d <= p.floor_collision_margin_m)

    def _refined_mask(self, q: np.ndarray, flags: np.ndarray) -> np.ndarray:
        """Eq. 3.5 at configuration q."""
        return self._mask(*self.contact_heights(q), flags)

    def _balance_state(self, q: np.ndarray) -> BalanceState:
        """Callback of the pose corrector: balance-related kinematics of a target pose."""
        com, pos, rot = self._kinematics(q)
        h, d = self._heights(pos, rot)
        active = self._mask(h, d, self._flags_for_balance)
        root = self.data.oMi[1].translation
        if self._neck_joint is not None:
            spine = self.data.oMi[self._neck_joint].translation - root
        else:
            spine = self.data.oMi[1].rotation[:, 2].copy()
        poly = support_polygon(pos[active], rot[active, :, 1], self._half_width, self.plane)
        self._balance_eval = (q, pos)  # q arrays are never modified in place
        return BalanceState(com, spine.copy(), poly, h, active, self.plane)

    def _apply_lean(self, q: np.ndarray, axis: np.ndarray, pivot: np.ndarray, angle: float) -> np.ndarray:
        """Rotate the whole character by ``angle`` [rad] about the world ``axis`` through
        ``pivot`` [m] (pose correction)."""
        pin = self._pin
        R = pin.exp3(axis * angle)
        T = pin.SE3(R, pivot - R @ pivot)
        out = q.copy()
        out[:7] = pin.SE3ToXYZQUAT(T * pin.XYZQUATToSE3(q[:7]))
        return out

    @staticmethod
    def _shift_root(q: np.ndarray, delta_world: np.ndarray) -> np.ndarray:
        out = q.copy()
        out[:3] += delta_world
        return out
