"""MediaPipe BlazePose landmark topology (33 landmarks; GHUM-based, Apache-2.0 model).

Index order is the one the BlazePose landmark model outputs (first 33 of its 39 rows; rows
33-38 are auxiliary ROI points). Names follow MediaPipe's documentation.
"""
from __future__ import annotations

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
