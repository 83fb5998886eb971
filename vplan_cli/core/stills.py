"""Still segments of a continuous recording, and feature points estimated over many frames.

A recording of the learning poses (the robot holds each pose, moves smoothly in between)
is scanned frame by frame. A frame is *still* when every tag seen in it and in the previous
frame moved less than ``tolerance_px`` since that frame, and less than twice that since
the first frame of the current run (a slow drift is motion too). A still segment is a run
of still frames lasting at least ``min_still_s``. The tracker keeps only the current run's
first and last centres: memory does not grow with the recording.

Averaging the centres over the ``M`` frames of a segment divides the image noise's standard
deviation by ``sqrt(M)``.

Frames are compared in full-sensor pixels (each frame's ROI offset added), so a camera ROI
that changes within a hold does not end it and its frames are averaged correctly. A change
of the camera itself (:class:`FrameGeometry`: sensor size, intrinsics, lens, binning, or an
image size that changes without a CameraInfo ROI saying where the crop is) ends the run:
frames of different geometry are never averaged together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vplan_cli.errors import InputError

MIN_STILL_S = 1.0
"""Default shortest hold that counts as a still segment, s."""

STILL_TOLERANCE_PX = 0.25
"""Default largest frame-to-frame motion of a tag centre that is still image noise, px
(edge-refined centres jitter by about 0.05 px at 3 grey levels of noise)."""


@dataclass(frozen=True)
class StillSegment:
    """One still segment.

    Attributes:
        first: index of its first frame (0-based, on the image topic).
        last: index of its last frame.
        start_s: time of its first frame, s from the recording's start.
        end_s: time of its last frame, s.
    """

    first: int
    last: int
    start_s: float
    end_s: float

    @property
    def frame_count(self) -> int:
        """Frames in the segment."""
        return self.last - self.first + 1

    def describe(self) -> str:
        """``12.30-13.50 s`` (for messages)."""
        return f"{self.start_s:.2f}-{self.end_s:.2f} s"


@dataclass(frozen=True)
class FrameGeometry:
    """Where a frame's pixels are on the sensor, and the camera that took it.

    Attributes:
        width: image width, px.
        height: image height, px.
        x_offset: the image's column 0 on the full sensor (CameraInfo ROI), px.
        y_offset: its row 0, px.
        camera: what must not change for frames to be averaged (sensor size, intrinsics,
            lens, binning), or None without CameraInfo.
        roi_size: the CameraInfo ROI's width and height ((0, 0): none given).
    """

    width: int
    height: int
    x_offset: int = 0
    y_offset: int = 0
    camera: tuple[object, ...] | None = None
    roi_size: tuple[int, int] = (0, 0)

    def describe(self) -> str:
        """``640x512 at (100, 40)`` (for messages)."""
        return f"{self.width}x{self.height} at ({self.x_offset}, {self.y_offset})"

    def change_from(self, before: FrameGeometry) -> str | None:
        """Why a frame of this geometry cannot be averaged with one of ``before``, or None.

        An ROI that moves or resizes is fine when CameraInfo says so (its ROI is the image's
        size in both frames: the offsets put both in full-sensor pixels); the camera
        changing, or the image size changing without such a ROI, is not.
        """
        if self.camera != before.camera:
            return "the camera changed (CameraInfo size, K, D or binning)"
        if (self.width, self.height) != (before.width, before.height):
            said = self.camera is not None and all(
                g.roi_size == (g.width, g.height) for g in (self, before)
            )
            if not said:
                return (
                    f"the image size changed from {before.width}x{before.height} to "
                    f"{self.width}x{self.height} without a CameraInfo ROI saying where"
                )
        return None


@dataclass(frozen=True)
class GeometryChange:
    """A frame where the geometry changed (:meth:`FrameGeometry.change_from`)."""

    index: int
    time_s: float
    why: str

    def describe(self) -> str:
        """``at 12.30 s (message 123): why``."""
        return f"at {self.time_s:.2f} s (message {self.index}): {self.why}"


def _largest_motion(a: dict[int, np.ndarray], b: dict[int, np.ndarray]) -> float:
    """Largest displacement between two frames' centres over their common ids (inf if none)."""
    common = a.keys() & b.keys()
    if not common:
        return float("inf")
    return max(float(np.linalg.norm(a[i] - b[i])) for i in common)


class StillTracker:
    """Finds still segments in a stream of frames (:meth:`add` each frame, then :meth:`finish`)."""

    def __init__(
        self, min_still_s: float = MIN_STILL_S, tolerance_px: float = STILL_TOLERANCE_PX
    ) -> None:
        """Track with the shortest hold ``min_still_s`` (s) and the motion ``tolerance_px``."""
        if not (np.isfinite(min_still_s) and min_still_s > 0):
            msg = f"the shortest hold must be a positive number of seconds, got {min_still_s}"
            raise InputError(msg, setting="min_still")
        if not (np.isfinite(tolerance_px) and tolerance_px > 0):
            msg = f"the motion tolerance must be a positive number of pixels, got {tolerance_px}"
            raise InputError(msg, setting="still_tolerance")
        self.min_still_s = min_still_s
        self.tolerance_px = tolerance_px
        self.segments: list[StillSegment] = []
        self.changes: list[GeometryChange] = []
        self._run: tuple[int, float, dict[int, np.ndarray]] | None = None
        self._last: tuple[int, float, dict[int, np.ndarray]] | None = None
        self._geometry: FrameGeometry | None = None

    def add(
        self,
        index: int,
        time_s: float,
        centres: dict[int, np.ndarray],
        geometry: FrameGeometry | None = None,
    ) -> None:
        """Feed one frame: its index, time (s), full-sensor tag centres by id (may be empty).

        A frame whose ``geometry`` cannot be averaged with the previous frame's ends the
        run (recorded in :attr:`changes`).
        """
        still = False
        if geometry is not None:
            why = None if self._geometry is None else geometry.change_from(self._geometry)
            self._geometry = geometry
            if why is not None:
                self.changes.append(GeometryChange(index, time_s, why))
                self._close()
                self._last = None
        if self._last is not None and self._run is not None and centres:
            still = (
                _largest_motion(centres, self._last[2]) < self.tolerance_px
                and _largest_motion(centres, self._run[2]) < 2.0 * self.tolerance_px
            )
        if not still:
            self._close()
            self._run = (index, time_s, centres) if centres else None
        self._last = (index, time_s, centres)

    def _close(self) -> None:
        if self._run is None or self._last is None:
            return
        first, start, _ = self._run
        last, end, _ = self._last
        if end - start >= self.min_still_s - 1e-9:
            self.segments.append(StillSegment(first, last, start, end))
        self._run = None

    def finish(self) -> list[StillSegment]:
        """The still segments in time order (the last run is closed)."""
        self._close()
        return list(self.segments)


TRIM_FACTOR = 3.0
"""A frame of a segment whose tags lie further from the segment's median centres than this
many times the median such distance (RMS over its tags) is trimmed: it was still moving
(the first or last frames of a hold, below the tracker's per-frame tolerance) or is a bad
detection. For noise alone the distances concentrate near the median: 3x lies far in the tail."""

TAG_TRIM_FACTOR = 5.0
"""A tag's measurement further from its median over the segment than this many times its
median such distance is dropped (a bad detection). Larger than :data:`TRIM_FACTOR`: one
tag's distances are not averaged over tags, and with a dozen frames the median distance
from the sample median runs low (at 3 grey levels, 13 frames: legitimate measurements up to
4x it were seen; a bad detection is tens of times the noise)."""

TRIM_FLOOR_PX = 0.01
"""Distances below this (px) are never trimmed (noise-free, identical frames)."""


@dataclass(frozen=True)
class SegmentEstimate:
    """Feature points of one segment, each the mean over the frames where it was measured.

    Attributes:
        centres: id -> (2,) mean centre.
        counts: id -> number of frames averaged.
        std_px: id -> standard deviation of the per-frame centres (px, RMS of the two axes).
        unrefined: ids never refined in any frame (their mean is over unrefined centres).
        trimmed: positions (0-based, in the segment) of the frames left out as moving.
    """

    centres: dict[int, np.ndarray]
    counts: dict[int, int]
    std_px: dict[int, float]
    unrefined: tuple[int, ...]
    trimmed: tuple[int, ...] = ()


def moving_frames(frames: list[dict[int, np.ndarray]]) -> tuple[int, ...]:
    """Frames of a segment that sit away from its median centres: still moving, or bad.

    Each tag's distance from its median centre over the segment is divided by the median
    of that distance (its own noise scale, at least :data:`TRIM_FLOOR_PX`); a frame whose
    RMS of these ratios over its tags exceeds :data:`TRIM_FACTOR` is out. For noise alone
    a ratio exceeds 3 with probability 0.2 % (Rayleigh); a frame that moved by a few times
    the noise is out. Needs 3 frames at least (else none).
    """
    if len(frames) < 3:
        return ()
    ids = set().union(*(set(c) for c in frames))
    median = {i: np.median([c[i] for c in frames if i in c], axis=0) for i in ids}
    dist = {i: [float(np.linalg.norm(c[i] - median[i])) for c in frames if i in c] for i in ids}
    scale = {i: max(float(np.median(d)), TRIM_FLOOR_PX) for i, d in dist.items()}
    score = [
        np.sqrt(np.mean([np.sum((c[i] - median[i]) ** 2) / scale[i] ** 2 for i in c]))
        if c
        else np.inf
        for c in frames
    ]
    return tuple(k for k, z in enumerate(score) if z > TRIM_FACTOR)


def segment_estimate(
    frames: list[tuple[dict[int, np.ndarray], set[int]]], min_fraction: float = 0.5
) -> SegmentEstimate:
    """Mean tag centres over the frames of a segment, moving frames and outliers trimmed.

    Args:
        frames: per frame, (centres by id, ids whose refinement failed there).
        min_fraction: an id must be seen in at least this fraction of the frames.

    Returns:
        The estimate. Frames that still move (:func:`moving_frames`) are left out, then
        each tag's measurements beyond :data:`TAG_TRIM_FACTOR` times its median distance
        from its median; a refined measurement of an id is preferred: frames where its
        refinement failed are left out unless it failed in every frame.
    """
    trimmed = moving_frames([{i: p for i, p in c.items() if i not in bad} for c, bad in frames])
    kept = [f for k, f in enumerate(frames) if k not in trimmed]
    ids = sorted(set().union(*(set(c) for c, _ in kept))) if kept else []
    centres: dict[int, np.ndarray] = {}
    counts: dict[int, int] = {}
    spread: dict[int, float] = {}
    unrefined: list[int] = []
    for i in ids:
        seen = [(c[i], i in bad) for c, bad in kept if i in c]
        if len(seen) < min_fraction * len(frames):
            continue
        good = [p for p, bad in seen if not bad]
        if not good:
            unrefined.append(i)
            good = [p for p, _ in seen]
        pts = np.asarray(good, dtype=float)
        if len(pts) >= 3:
            d = np.linalg.norm(pts - np.median(pts, axis=0), axis=1)
            inlier = d <= max(TAG_TRIM_FACTOR * float(np.median(d)), TRIM_FLOOR_PX)
            pts = pts[inlier]
        centres[i] = pts.mean(axis=0)
        counts[i] = len(pts)
        spread[i] = float(np.sqrt(np.mean(pts.var(axis=0)))) if len(pts) > 1 else 0.0
    return SegmentEstimate(centres, counts, spread, tuple(unrefined), trimmed)
