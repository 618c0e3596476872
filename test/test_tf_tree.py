"""core.tf_tree: recorded TF as a transform tree over time (tf2 is not a wheel here)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap_nodes.core.errors import InputValueError, TransformUnavailable
from mocap_nodes.core.tf_tree import TransformTree

S = 1_000_000_000


def _T(yaw: float, xyz) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    T[:3, 3] = xyz
    return T


def test_chains_inverts_and_interpolates_like_tf2():
    tree = TransformTree()
    tree.add("odom", "base", 1 * S, _T(0.0, [0.0, 0.0, 0.0]))
    tree.add("odom", "base", 3 * S, _T(1.0, [2.0, 0.0, 0.0]))
    tree.add("/base", "head", 0, _T(0.0, [0.0, 0.0, 1.5]), static=True)    # leading '/' ignored
    tree.add("head", "cam", 0, _T(-0.5, [0.1, 0.0, 0.0]), static=True)
    # at a sample: the exact chain odom <- base <- head <- cam
    np.testing.assert_allclose(tree.lookup("odom", "cam", 3 * S),
                               _T(1.0, [2.0, 0.0, 0.0]) @ _T(0.0, [0, 0, 1.5]) @ _T(-0.5, [0.1, 0, 0]), atol=1e-12)
    # between samples: translation linear, rotation slerp (here: half the yaw)
    mid = tree.lookup("odom", "base", 2 * S)
    np.testing.assert_allclose(mid, _T(0.5, [1.0, 0.0, 0.0]), atol=1e-12)
    # the other direction is the inverse; a frame with itself is the identity
    np.testing.assert_allclose(tree.lookup("cam", "odom", 2 * S) @ tree.lookup("odom", "cam", 2 * S), np.eye(4),
                               atol=1e-12)
    np.testing.assert_allclose(tree.lookup("head", "head", 5 * S), np.eye(4))
    assert tree.frames == {"odom", "base", "head", "cam"}


def test_no_extrapolation_unknown_frames_and_bad_transforms():
    tree = TransformTree()
    tree.add("odom", "base", 1 * S, _T(0.0, [0, 0, 0]))
    tree.add("odom", "base", 2 * S, _T(0.0, [1, 0, 0]))
    tree.add("map", "elsewhere", 0, np.eye(4), static=True)
    with pytest.raises(TransformUnavailable, match="recorded for"):
        tree.lookup("odom", "base", 3 * S)                 # after the last sample
    with pytest.raises(TransformUnavailable, match="not in the recorded TF"):
        tree.lookup("odom", "cam", 1 * S)
    with pytest.raises(TransformUnavailable, match="no TF path"):
        tree.lookup("odom", "elsewhere", 1 * S)
    np.testing.assert_allclose(tree.lookup("odom", "base", 2 * S)[:3, 3], [1, 0, 0])       # the last sample itself
    loose = TransformTree(tolerance_ns=S)
    loose.add("odom", "base", 1 * S, _T(0.0, [0, 0, 0]))
    np.testing.assert_allclose(loose.lookup("odom", "base", S + S // 2), np.eye(4))   # within the tolerance
    with pytest.raises(InputValueError):
        tree.add("odom", "bad", 0, np.full((4, 4), np.nan))
    tree.add("odom", "base", 2 * S, _T(0.0, [5, 0, 0]))   # a repeated stamp replaces the sample
    np.testing.assert_allclose(tree.lookup("odom", "base", 2 * S)[:3, 3], [5, 0, 0])
