"""MediaPipe BlazePose landmark topology (33 landmarks; GHUM-based, Apache-2.0 model).

Index order is the one the BlazePose landmark model outputs (first 33 of its 39 rows; rows
33-38 are auxiliary ROI points). Names follow MediaPipe's documentation.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

BLAZEPOSE_NAMES: tuple[str, ...] = (
    "nose",
    "left_eye_inner", "left_eye", "left_eye_outer",
    "right_eye_inner", "right_eye", "right_eye_outer",
    "left_ear", "right_ear",
    "mouth_left", "mouth_right",
    "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
    "left_pinky", "right_pinky",
    "left_index", "right_index",
    "left_thumb", "right_thumb",
    "left_hip", "right_hip",
    "left_knee", "right_knee",
    "left_ankle", "right_ankle",
    "left_heel", "right_heel",
    "left_foot_index", "right_foot_index",
)
NUM_LANDMARKS = 33
assert len(BLAZEPOSE_NAMES) == NUM_LANDMARKS
LANDMARK_INDEX: dict[str, int] = {n: i for i, n in enumerate(BLAZEPOSE_NAMES)}
HAND_LANDMARKS: dict[str, tuple[int, ...]] = {
    side: tuple(LANDMARK_INDEX[f"{name}_{part}"] for part in ("wrist", "index", "pinky", "thumb"))
    for side, name in (("l", "left"), ("r", "right"))
}
"""BlazePose indices (wrist, index, pinky, thumb) per hand ``l`` / ``r``: the palm point is their mean."""

# Skeleton edges for drawing (pairs of landmark indices).
BLAZEPOSE_EDGES: tuple[tuple[int, int], ...] = (
    (11, 12), (11, 13), (13, 15), (12, 14), (14, 16), (11, 23), (12, 24), (23, 24),
    (23, 25), (25, 27), (27, 29), (29, 31), (27, 31), (24, 26), (26, 28), (28, 30),
    (30, 32), (28, 32), (15, 17), (15, 19), (15, 21), (17, 19), (16, 18), (16, 20),
    (16, 22), (18, 20), (0, 1), (1, 2), (2, 3), (3, 7), (0, 4), (4, 5), (5, 6), (6, 8),
    (9, 10),
)
# Left/right swap permutation (for mirroring augmentation and symmetry checks).
MIRROR: tuple[int, ...] = tuple(
    LANDMARK_INDEX[n.replace("left", "@").replace("right", "left").replace("@", "right")]
    for n in BLAZEPOSE_NAMES)

SOLE_LANDMARKS: tuple[int, ...] = tuple(
    LANDMARK_INDEX[n] for n in ("left_heel", "left_foot_index", "right_heel", "right_foot_index"))
"""BlazePose landmarks that show the body model's four sole contact points, in the contact
links' order (left heel, left forefoot, right heel, right forefoot)."""

#: a sole landmark below this confidence is not observed (BlazePose guesses feet outside an
#: upper-body view, or behind a table, with visibility 0.1-0.4)
SOLE_MIN_CONFIDENCE = 0.5


ARM_LANDMARKS: tuple[tuple[int, ...], ...] = tuple(
    (LANDMARK_INDEX[f"{side}_elbow"], LANDMARK_INDEX[f"{side}_wrist"]) for side in ("left", "right"))
"""BlazePose elbow and wrist landmarks of the left and the right arm."""


def landmarks_observed(confidence, indices, uv_px=None, image_size: Optional[tuple] = None,
                       min_confidence: float = SOLE_MIN_CONFIDENCE) -> np.ndarray:
    """(len(indices),) bool: whether the camera saw each landmark ``indices`` of the 33, i.e.
    its confidence (33,) is at least ``min_confidence`` and, given ``uv_px`` (33, 2) [px] and
    ``image_size`` (width, height) [px] (both > 0), it lies inside the image. NaN confidences
    or pixels count as not observed."""
    idx = list(indices)
    conf = np.asarray(confidence, float).reshape(-1)[idx]
    with np.errstate(invalid="ignore"):
        seen = np.isfinite(conf) & (conf >= float(min_confidence))
        if uv_px is not None and image_size is not None and image_size[0] > 0 and image_size[1] > 0:
            u = np.asarray(uv_px, float).reshape(-1, 2)[idx]
            seen &= (u[:, 0] >= 0) & (u[:, 0] < image_size[0]) & (u[:, 1] >= 0) & (u[:, 1] < image_size[1])
    return seen


def sole_points_observed(confidence, uv_px=None, image_size: Optional[tuple] = None,
                         min_confidence: float = SOLE_MIN_CONFIDENCE) -> np.ndarray:
    """(4,) bool per sole contact point (:data:`SOLE_LANDMARKS` order): whether the camera
    saw its landmark (:func:`landmarks_observed`)."""
    return landmarks_observed(confidence, SOLE_LANDMARKS, uv_px, image_size, min_confidence)


def arms_observed(confidence, uv_px=None, image_size: Optional[tuple] = None,
                  min_confidence: float = SOLE_MIN_CONFIDENCE) -> np.ndarray:
    """(2,) bool [left, right]: an arm is observed when both its elbow and its wrist are
    (:func:`landmarks_observed`); otherwise its pose is the landmark model's guess."""
    seen = landmarks_observed(confidence, [i for arm in ARM_LANDMARKS for i in arm], uv_px, image_size,
                              min_confidence)
    return np.array([bool(seen[0] and seen[1]), bool(seen[2] and seen[3])])


def feet_observed(sole_observed) -> np.ndarray:
    """(2,) bool [left, right] from :func:`sole_points_observed`'s (4,): a foot is observed
    when its heel or forefoot point is."""
    s = np.asarray(sole_observed, bool).reshape(4)
    return np.array([s[0] or s[1], s[2] or s[3]])


def sides_observed_label(sides) -> str:
    """"both", "left", "right" or "none" for a (2,) [left, right] of :func:`feet_observed` or
    :func:`arms_observed`; "unknown" for None."""
    if sides is None:
        return "unknown"
    left, right = (bool(x) for x in np.asarray(sides, bool).reshape(2))
    return "both" if left and right else "left" if left else "right" if right else "none"
