"""Typed records that flow between the stages (DESIGN.md §2: every arrow is a dataclass).

Frames: ``cam`` = camera optical frame (x right, y down, z forward) [m];
``world`` = the ground-aligned world frame (z up, floor at z = 0) [m]; pixels [px].
Stamps are integer nanoseconds (the input image stamp, copied to every output).
"""
from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .errors import InputShapeError, InputValueError
from .landmarks import NUM_LANDMARKS


NS_PER_S = 1_000_000_000


def stamp_to_ns(stamp) -> int:
    """A ROS time (anything with integer ``sec`` and ``nanosec``: builtin_interfaces/Time, a
    rosbags typestore Time) -> integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def ns_to_sec_nanosec(ns: int) -> tuple[int, int]:
    """Integer nanoseconds -> (sec, nanosec) of a ROS time (nanosec in [0, 1e9), also for
    negative ``ns``)."""
    ns = int(ns)
    return ns // NS_PER_S, ns % NS_PER_S


def stamp_after(stamp_ns: int, last_ns: int) -> bool:
    """``stamp_ns`` after ``last_ns`` [ns], also as float seconds (the fit's time: stamps
    closer than a float's resolution of seconds since 1970, ~240 ns, are the same time)."""
    return stamp_ns > last_ns and stamp_ns * 1e-9 > last_ns * 1e-9


class StampGate:
    """The frame-order rule of one person's stream (the physics pipeline, the scene node).

    :meth:`holds_back` says whether a frame is skipped as out of order: a stamp not after
    the last accepted one is held back once (a single reordered or repeated frame must not
    restart the stream's state); the next frame decides. A second such frame in a row (a
    bag loop, a clock reset) and a frame back on the timeline that a frame stamped more than
    ``max_gap_s`` [s] ahead left are not held back: the caller sees them as not
    :meth:`after_last` and restarts. :meth:`accept` records a processed frame's stamp."""

    def __init__(self, max_gap_s: float) -> None:
        self.max_gap_s = float(max_gap_s)
        self.last_ns: Optional[int] = None
        self.prev_ns: Optional[int] = None  # the accepted stamp before last_ns
        self._held_back = False  # the previous frame was held back

    def after_last(self, stamp_ns: int) -> bool:
        """True for the first frame and for a stamp after the last accepted one."""
        return self.last_ns is None or stamp_after(stamp_ns, self.last_ns)

    def holds_back(self, stamp_ns: int) -> bool:
        """Whether the frame at ``stamp_ns`` [ns] is skipped (see the class)."""
        last, prev = self.last_ns, self.prev_ns
        if self.after_last(stamp_ns):
            self._held_back = False
            return False
        # back on the timeline a frame stamped far ahead left: after the stamp before it and
        # close to it (a duplicate of the far frame itself is no return)
        returns = (prev is not None and (last - prev) * 1e-9 > self.max_gap_s
                   and stamp_after(stamp_ns, prev) and stamp_ns < last and (stamp_ns - prev) * 1e-9 <= self.max_gap_s)
        if returns or self._held_back:
            self._held_back = False
            return False
        self._held_back = True
        return True

    def accept(self, stamp_ns: int) -> None:
        """Record the stamp [ns] of a frame that was processed."""
        self.prev_ns, self.last_ns = self.last_ns, int(stamp_ns)


#: a frame is a jump ahead of the stream only if its gap is also this many times the
#: stream's previous frame interval (a 2 Hz stream whose intervals jitter around max_gap_s,
#: or a sparse 1 fps one, has none)
JUMP_INTERVAL_FACTOR = 4.0


class FrameJumpGate:
    """The rule of a frame stream (all persons of a camera) for a stamp far ahead: a clock
    glitch of one frame, or a real time jump (a paused camera, a gap in a bag).

    :meth:`jumped_ahead` says whether a frame is the first one more than ``max_gap_s`` [s]
    and more than :data:`JUMP_INTERVAL_FACTOR` previous intervals after the stream's
    previous frame. The caller handles that frame apart without touching its per-person
    state; the next frame decides: back on the old timeline it goes on as if the far frame
    had been lost; after the far frame (a time jump) it is processed after a gap. A person
    missing from frames that go on (an occlusion) is no jump of the stream. A caller that
    drops frames before the gate (a busy node's queue) records every arriving frame with
    :meth:`received`: a frame is then judged against the one that arrived just before it,
    so dropped frames are no jump (judged against the last processed frame, a worker's
    stall of 0.8 s had made its next frame a "clock glitch"). :meth:`accept` records every
    other frame the caller processed: a single one not after the last (reordered) is left
    out, a second in a row (a bag loop) restarts the record. :meth:`received` may be called
    from another thread than the other methods."""

    RECEIVED_HISTORY = 1024  #: arrival stamps kept (more than any node's frame queue)

    def __init__(self, max_gap_s: float) -> None:
        self.max_gap_s = float(max_gap_s)
        self.last_ns: Optional[int] = None
        self.prev_ns: Optional[int] = None
        self._pending_ns: Optional[int] = None  # the frame found ahead, until the next one
        self._back = False  # the last accept() was of a stamp not after the last one
        self._received: deque = deque(maxlen=self.RECEIVED_HISTORY)  # arrival order (received())
        self._lock = threading.Lock()

    def received(self, stamp_ns: int) -> None:
        """Record the stamp [ns] of a frame as it arrives, before any queue may drop it."""
        with self._lock:
            self._received.append(int(stamp_ns))

    def _arrived_before(self, stamp_ns: int) -> Optional[tuple]:
        """(stamp of the frame that arrived just before ``stamp_ns``, the one before that or
        None), from :meth:`received`; None when ``stamp_ns`` was not recorded."""
        with self._lock:
            rec = list(self._received)
        for i in range(len(rec) - 1, 0, -1):
            if rec[i] == stamp_ns:
                return rec[i - 1], (rec[i - 2] if i >= 2 else None)
        return None

    def jumped_ahead(self, stamp_ns: int) -> bool:
        """Whether the frame at ``stamp_ns`` [ns] is the first of a jump ahead (see the class)."""
        pending, self._pending_ns = self._pending_ns, None
        last, prev = self.last_ns, self.prev_ns
        arrived = self._arrived_before(int(stamp_ns))
        if arrived is not None:
            last, prev = arrived
            pending = None  # the arrival order decides: the frame after a far one arrived after it
        if last is None or prev is None or not stamp_after(stamp_ns, last) or not last > prev:
            return False
        gap_s = (stamp_ns - last) * 1e-9
        confirms = pending is not None and stamp_after(stamp_ns, pending)
        if gap_s > max(self.max_gap_s, JUMP_INTERVAL_FACTOR * (last - prev) * 1e-9) and not confirms:
            self._pending_ns = int(stamp_ns)
            return True
        return False

    def accept(self, stamp_ns: int) -> None:
        """Record the stamp [ns] of a processed frame (not one :meth:`jumped_ahead` found)."""
        stamp_ns = int(stamp_ns)
        if self.last_ns is None or stamp_after(stamp_ns, self.last_ns):
            self.prev_ns, self.last_ns, self._back = self.last_ns, stamp_ns, False
        elif stamp_ns != self.last_ns:
            if self._back:  # a second one back in a row: the stream restarted there
                self.prev_ns, self.last_ns, self._back = None, stamp_ns, False
            else:
                self._back = True


#: Keypoint coordinates beyond these magnitudes are no reading (pixels; metres).
MAX_PIXEL_COORD = 1e6
MAX_METRIC_COORD_M = 1e4
#: smallest extent (bounding-box diagonal) of a person's confident landmarks: in the image [px]
#: and hip-relative in 3D [m] (a body spans ~1.7 m; a collapsed detection spans ~0)
MIN_PERSON_EXTENT_PX = 2.0
MIN_PERSON_EXTENT_M = 0.05
#: fx / width and fy / height of a usable pinhole camera: a horizontal field of view from
#: about 0.3 to 175 degrees.
FOCAL_PER_SIZE_BOUNDS = (0.02, 200.0)


@dataclass
class CameraIntrinsics:
    """Pinhole intrinsics of the image [px]; ``dist_coeffs``: the raw image's lens distortion
    (OpenCV order, :mod:`~mocap_nodes.core.distortion`; empty = none / rectified). Keypoint
    pixels are undistorted to ``K`` by the keypoint stage, so later stages use ``K`` alone."""
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist_coeffs: tuple = ()

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def size_differs(self, width: int, height: int) -> bool:
        """True when this camera's image size is known and is not ``width`` x ``height`` [px]:
        intrinsics of another resolution would give wrong metric poses."""
        return bool(self.width and self.height) and (self.width, self.height) != (int(width), int(height))

    def validate(self) -> None:
        vals = np.array([self.fx, self.fy, self.cx, self.cy], float)
        if not np.all(np.isfinite(vals)) or self.fx <= 0 or self.fy <= 0:
            raise InputValueError(f"camera intrinsics must be finite with fx, fy > 0, got {vals}")
        if self.width <= 0 or self.height <= 0:
            raise InputValueError(f"image size must be > 0, got {self.width}x{self.height}")
        # a focal length far outside any lens's (1e300 px, 1e-300 px): a wrong K
        lo, hi = FOCAL_PER_SIZE_BOUNDS
        if not (lo <= self.fx / self.width <= hi and lo <= self.fy / self.height <= hi):
            raise InputValueError(f"focal lengths fx {self.fx:g}, fy {self.fy:g} px are implausible for a "
                                  f"{self.width}x{self.height} image (expected {lo:g}..{hi:g} x its width / height)")
        # a principal point well outside the image is a wrong K (e.g. of another resolution)
        if not (-0.5 * self.width <= self.cx <= 1.5 * self.width and -0.5 * self.height <= self.cy <= 1.5 * self.height):
            raise InputValueError(f"principal point ({self.cx}, {self.cy}) px lies far outside the "
                                  f"{self.width}x{self.height} image")
        from .distortion import check_distortion_over_image
        check_distortion_over_image(self.K, self.dist_coeffs, self.width, self.height)


@dataclass
class PersonKeypoints:
    """One person's BlazePose-33 keypoints in one image.

    uv_px: (33, 2) pixel coordinates; confidence: (33,) in [0, 1] (0 = dropped);
    xyz_rel_cam_m: (33, 3) hip-centred metric landmarks, axes of the camera optical frame;
    xyz_cam_m: (33, 3) absolute camera-frame landmarks, or None without intrinsics.
    """
    person_id: str
    uv_px: np.ndarray
    confidence: np.ndarray
    xyz_rel_cam_m: np.ndarray
    xyz_cam_m: Optional[np.ndarray] = None

    def validate(self, body_extent: bool = True) -> None:
        """Raise InputShapeError / InputValueError for wrong shapes, confidences outside [0, 1],
        infinite or absurd coordinates and (``body_extent``) a body collapsed to a point: its
        confident landmarks spanning less than MIN_PERSON_EXTENT_PX in the image (the keypoint
        encoder passes False: it publishes what the model saw; the consumers refuse such a
        person). The 3D extent: :meth:`check_metric_extent`."""
        for name, arr, shape in (("uv_px", self.uv_px, (NUM_LANDMARKS, 2)),
                                 ("confidence", self.confidence, (NUM_LANDMARKS,)),
                                 ("xyz_rel_cam_m", self.xyz_rel_cam_m, (NUM_LANDMARKS, 3))):
            if getattr(arr, "shape", None) != shape:
                raise InputShapeError(f"{name}: expected shape {shape}, got {getattr(arr, 'shape', None)}")
        if self.xyz_cam_m is not None and getattr(self.xyz_cam_m, "shape", None) != (NUM_LANDMARKS, 3):
            raise InputShapeError(f"xyz_cam_m: expected shape {(NUM_LANDMARKS, 3)}, "
                                  f"got {getattr(self.xyz_cam_m, 'shape', type(self.xyz_cam_m).__name__)}")
        c = self.confidence
        if np.any(~np.isfinite(c)) or np.any(c < 0) or np.any(c > 1):
            raise InputValueError("confidence must be finite and in [0, 1]")
        # NaN marks a landmark that is not there; +-inf or an absurd magnitude is no reading
        for name, arr, bound in (("uv_px", self.uv_px, MAX_PIXEL_COORD), ("xyz_rel_cam_m", self.xyz_rel_cam_m,
                                                                         MAX_METRIC_COORD_M),
                                 ("xyz_cam_m", self.xyz_cam_m, MAX_METRIC_COORD_M)):
            if arr is not None:
                with np.errstate(invalid="ignore"):
                    if np.any(np.abs(np.asarray(arr, float)) > bound):
                        raise InputValueError(f"{name}: values beyond +-{bound:g} (or infinite); NaN marks a "
                                              "missing landmark")
        if body_extent:  # a body collapsed to one pixel: a detector / driver failure, not a person
            self._check_extent("uv_px", self.uv_px, MIN_PERSON_EXTENT_PX, "px")

    def check_metric_extent(self) -> None:
        """Raise InputValueError when the confident hip-relative 3D landmarks span less than
        MIN_PERSON_EXTENT_M (all zero, say): for the stages that fit a body to them (Stage I)."""
        self._check_extent("xyz_rel_cam_m", self.xyz_rel_cam_m, MIN_PERSON_EXTENT_M, "m")

    def _check_extent(self, name: str, arr, least: float, unit: str) -> None:
        arr = np.asarray(arr, float)
        pts = arr[(np.asarray(self.confidence) > 0.0) & np.all(np.isfinite(arr), axis=1)]
        if len(pts) >= 4:
            extent = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
            if extent < least:
                raise InputValueError(f"{name}: the {len(pts)} landmarks with confidence > 0 span only "
                                      f"{extent:.3g} {unit} (at least {least:g} {unit} for a body): "
                                      "a collapsed detection")


@dataclass
class KeypointFrame:
    """All persons detected in one image; ``stamp_ns`` is the image stamp."""
    stamp_ns: int
    frame_id: str
    persons: list[PersonKeypoints] = field(default_factory=list)
