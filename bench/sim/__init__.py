"""MuJoCo scenario generator: ground truth from an engine independent of the estimator.

The body model's MJCF export is simulated in MuJoCo with an unactuated root, driven by a
whole-body QP tracking controller (``controller.py``) following procedural kinematic plans
(``references.py``); MuJoCo's own contact solver produces the contact forces. See
``docs/sim.md`` for the controller, the plans and the behaviour model of object handling.

Public API: :data:`SCENARIOS`, :data:`SUBJECTS`, :func:`generate`, :func:`generate_to_file`,
:func:`load`, :func:`lift_and_hold_scenario` (``lift_and_hold`` with any object mass, e.g. the
mass benchmark's held-out masses; ``generate`` accepts those names too). Record keys are documented in :func:`generate`'s module (``engine.py``) and
in ``docs/sim.md``.
"""
from __future__ import annotations

from .engine import GENERATOR_VERSION, SUBJECTS, generate, generate_to_file, lift_and_hold_scenario, load

SCENARIOS = ("stand_sway", "squat", "walk", "jump", "sit_on_box", "lift_and_hold_0.2kg", "lift_and_hold_2kg", "lift_and_hold_5kg",
             "lift_and_hold_10kg")

__all__ = ["SCENARIOS", "SUBJECTS", "GENERATOR_VERSION", "generate", "generate_to_file", "lift_and_hold_scenario",
           "load"]
