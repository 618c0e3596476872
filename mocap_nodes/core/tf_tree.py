"""A transform tree over time, for recorded TF (``/tf``, ``/tf_static`` of a bag) where
tf2 is not installed (it is not a pip wheel). No ROS import.

:class:`TransformTree` stores each edge ``parent -> child`` as the child's pose in the parent
[m] over time (static edges: one pose for all times) and answers ``lookup(target, source,
stamp_ns)`` = the pose (4, 4) of ``source`` in ``target`` by chaining the edges on the tree
path, each interpolated at ``stamp_ns`` as tf2 does (linear translation, spherical linear
rotation; no extrapolation beyond ``tolerance_ns`` past the first / last sample).
"""
from __future__ import annotations

import bisect
from collections import deque
from typing import Optional

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from .camera import check_transform, invert_transform
from .errors import TransformUnavailable

__all__ = ["TransformTree"]


class _Edge:
    def __init__(self, static: bool) -> None:
        self.static = static
        self.stamps: list[int] = []
        self.poses: list[np.ndarray] = []

    def add(self, stamp_ns: int, T: np.ndarray) -> None:
        if self.static:
            self.stamps, self.poses = [stamp_ns], [T]
            return
        i = bisect.bisect_left(self.stamps, stamp_ns)
        if i < len(self.stamps) and self.stamps[i] == stamp_ns:
            self.poses[i] = T
        else:
            self.stamps.insert(i, stamp_ns)
            self.poses.insert(i, T)

    def at(self, stamp_ns: int, tolerance_ns: int) -> Optional[np.ndarray]:
        if self.static:
            return self.poses[0]
        s = self.stamps
        i = bisect.bisect_left(s, stamp_ns)
        if i < len(s) and s[i] == stamp_ns:
            return self.poses[i]
        if i == 0:
            return self.poses[0] if s[0] - stamp_ns <= tolerance_ns else None
        if i == len(s):
            return self.poses[-1] if stamp_ns - s[-1] <= tolerance_ns else None
        a, b = self.poses[i - 1], self.poses[i]
        u = (stamp_ns - s[i - 1]) / (s[i] - s[i - 1])
        T = np.eye(4)
        T[:3, 3] = (1.0 - u) * a[:3, 3] + u * b[:3, 3]
        T[:3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix([a[:3, :3], b[:3, :3]]))(u).as_matrix()
        return T


class TransformTree:
    """Poses of frames relative to each other over time (see the module docstring).
    ``tolerance_ns``: how far before the first / after the last sample of a dynamic edge
    its nearest sample still counts (default 0: as tf2, no extrapolation)."""

    def __init__(self, tolerance_ns: int = 0) -> None:
        self.tolerance_ns = int(tolerance_ns)
        self._edges: dict[tuple[str, str], _Edge] = {}
        self._nbrs: dict[str, set] = {}

    def add(self, parent: str, child: str, stamp_ns: int, T_parent_child, static: bool = False) -> None:
        """The pose (4, 4) [m] of ``child`` in ``parent`` at ``stamp_ns`` (a static edge: at
        all times). InputValueError / InputShapeError for a non-rigid ``T``."""
        parent, child = str(parent).lstrip("/"), str(child).lstrip("/")
        T = check_transform(f"transform {parent} -> {child}", T_parent_child).copy()
        edge = self._edges.get((parent, child))
        if edge is None:
            edge = self._edges[(parent, child)] = _Edge(static)
            self._nbrs.setdefault(parent, set()).add(child)
            self._nbrs.setdefault(child, set()).add(parent)
        edge.add(int(stamp_ns), T)

    @property
    def frames(self) -> set:
        return set(self._nbrs)

    def _path(self, target: str, source: str) -> list[str]:
        prev = {target: None}
        todo = deque([target])
        while todo:
            f = todo.popleft()
            if f == source:
                break
            for n in self._nbrs.get(f, ()):
                if n not in prev:
                    prev[n] = f
                    todo.append(n)
        if source not in prev:
            raise TransformUnavailable(f"no TF path from {source!r} to {target!r} (known frames: "
                                       f"{sorted(self._nbrs) or 'none'})")
        path, f = [], source
        while f is not None:
            path.append(f)
            f = prev[f]
        return path[::-1]  # target ... source

    def lookup(self, target: str, source: str, stamp_ns: int) -> np.ndarray:
        """(4, 4) pose [m] of ``source`` in ``target`` at ``stamp_ns``; raises
        TransformUnavailable for an unknown frame, no path, or a time outside an edge's samples."""
        target, source = str(target).lstrip("/"), str(source).lstrip("/")
        for f in (target, source):
            if f not in self._nbrs:
                raise TransformUnavailable(f"frame {f!r} is not in the recorded TF (known: {sorted(self._nbrs) or 'none'})")
        path = self._path(target, source)
        T = np.eye(4)
        for a, b in zip(path[:-1], path[1:]):
            if (a, b) in self._edges:
                step = self._edges[(a, b)].at(int(stamp_ns), self.tolerance_ns)
            else:
                step = self._edges[(b, a)].at(int(stamp_ns), self.tolerance_ns)
                step = None if step is None else invert_transform(step)
            if step is None:
                e = self._edges.get((a, b)) or self._edges[(b, a)]
                raise TransformUnavailable(f"TF {a} <-> {b} is recorded for {e.stamps[0] * 1e-9:.3f}-"
                                           f"{e.stamps[-1] * 1e-9:.3f} s, not at {int(stamp_ns) * 1e-9:.3f} s")
            T = T @ step
        return T
