"""Still segments of a continuous recording, the recording's timeline, multi-frame estimates."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vplan_cli.core.geometry import transform
from vplan_cli.core.recording import Timeline, interpolate_pose
from vplan_cli.core.stills import StillTracker, segment_estimate
from vplan_cli.errors import InputError


@given(
    fps=st.sampled_from([5.0, 10.0, 15.0]),
    hold=st.floats(1.21, 2.0),  # at least min_still + one frame period (5 Hz)
    move=st.floats(0.6, 1.5),
    roles=st.integers(3, 5),
    seed=st.integers(0, 1000),
)
@settings(max_examples=20, deadline=None)
def test_the_tracker_finds_every_hold_of_a_timeline(
    fps: float, hold: float, move: float, roles: int, seed: int
) -> None:
    """Tag centres that follow a timeline: one segment per hold, in order.

    Noise 0.03 px, as edge-refined centres at 3 grey levels.
    """
    rng = np.random.default_rng(seed)
    timeline = Timeline(tuple(f"r{k}" for k in range(roles)), fps, hold, move)
    anchors = rng.uniform(100, 500, (roles, 4, 2))
    tracker = StillTracker(min_still_s=1.0, tolerance_px=0.25)
    for n in range(timeline.frame_count()):
        t = n / fps
        k, s = timeline.at(t)
        nxt = anchors[min(k + 1, roles - 1)]
        pts = (1 - s) * anchors[k] + s * nxt + rng.normal(0, 0.03, (4, 2))
        tracker.add(n, t, {i: pts[i] for i in range(4)})
    segments = tracker.finish()
    assert len(segments) == roles
    period = hold + move
    for k, seg in enumerate(segments):
        assert seg.start_s == pytest.approx(k * period, abs=1.0 / fps + 1e-9)
        assert seg.end_s <= k * period + hold + 1.0 / fps + 1e-9  # a frame that moved < tol
        assert seg.end_s - seg.start_s >= 1.0 - 1e-9
        assert seg.frame_count >= round(fps * 1.0)


def test_short_holds_and_lost_tags_are_not_segments() -> None:
    tracker = StillTracker(min_still_s=1.0, tolerance_px=0.25)
    p = {0: np.array([10.0, 10.0])}
    for n in range(8):  # 0.7 s still at 10 Hz: too short
        tracker.add(n, n / 10, p)
    tracker.add(8, 0.8, {0: np.array([20.0, 10.0])})
    for n in range(9, 30):  # tags lost: no segment
        tracker.add(n, n / 10, {})
    assert tracker.finish() == []
    with pytest.raises(InputError, match="positive"):
        StillTracker(min_still_s=0.0)


def test_a_slow_drift_is_motion() -> None:
    tracker = StillTracker(min_still_s=1.0, tolerance_px=0.25)
    for n in range(40):  # 0.2 px per frame: each step under the tolerance, 8 px in all
        tracker.add(n, n / 10, {0: np.array([10.0 + 0.2 * n, 10.0])})
    segments = tracker.finish()
    assert all(seg.frame_count <= 4 for seg in segments)


def test_segment_estimate_averages_and_prefers_refined_frames() -> None:
    rng = np.random.default_rng(3)
    frames = []
    for k in range(40):
        c = {0: np.array([5.0, 6.0]) + rng.normal(0, 0.04, 2), 1: np.array([50.0, 60.0])}
        bad = {1} if k < 20 else set()
        if k < 20:
            c[1] = c[1] + 3.0  # the unrefined frames are off
        if k % 2:
            c[2] = np.array([1.0, 1.0])  # seen in half the frames
        frames.append((c, bad))
    frames.append(({3: np.array([0.0, 0.0])}, set()))  # seen once: dropped
    est = segment_estimate(frames)
    assert np.linalg.norm(est.centres[0] - [5.0, 6.0]) < 0.04 * 3 / np.sqrt(41)
    assert np.allclose(est.centres[1], [50.0, 60.0])
    assert est.counts[1] == 20
    assert 2 not in est.centres
    assert 3 not in est.centres
    assert est.unrefined == ()
    assert 0.02 < est.std_px[0] < 0.06


def test_timeline_starts_and_stops_at_rest_and_interpolates_poses() -> None:
    timeline = Timeline(("a", "b", "c"), 10.0, 1.2, 1.0)
    assert timeline.duration_s == pytest.approx(5.6)
    assert timeline.frame_count() == 57
    assert timeline.at(0.5) == (0, 0.0)
    assert timeline.hold_of(1.2) == "a"
    assert timeline.at(1.7)[1] == pytest.approx(0.5)
    assert timeline.hold_of(1.7) is None
    assert timeline.at(1.21)[1] < 1e-3
    assert timeline.at(2.19)[1] > 1 - 1e-3
    assert timeline.at(5.6) == (2, 0.0)
    a = transform(np.eye(3), np.zeros(3))
    b = transform(Rotation.from_rotvec([0, 0, 0.6]).as_matrix(), np.array([0.1, 0.0, 0.2]))
    assert np.allclose(interpolate_pose(a, b, 0.0), a)
    assert np.allclose(interpolate_pose(a, b, 1.0), b)
    mid = interpolate_pose(a, b, 0.5)
    assert np.allclose(Rotation.from_matrix(mid[:3, :3]).as_rotvec(), [0, 0, 0.3])
    with pytest.raises(InputError, match="positive") as err:
        Timeline(("a",), 0.0, 1.0, 1.0)
    assert err.value.setting == "fps"


@given(seed=st.integers(0, 10_000), tags=st.integers(4, 8), frames=st.integers(10, 30))
@settings(max_examples=25, deadline=None)
def test_noise_alone_trims_almost_nothing_and_moving_ends_are_trimmed(
    seed: int, tags: int, frames: int
) -> None:
    """A hold of 4..8 tags with 0.03 px of noise; then its first and last frames moved 0.2 px.

    0.2 px per frame is under the tracker's 0.25 px tolerance (the tracker keeps them), and
    seven times the noise: their mean would be biased by 0.4 / frames px.
    """
    from vplan_cli.core.stills import moving_frames

    rng = np.random.default_rng(seed)
    true = rng.uniform(100, 900, (tags, 2))
    noisy = [true + rng.normal(0, 0.03, (tags, 2)) for _ in range(frames)]
    hold = [{i: p[i] for i in range(tags)} for p in noisy]
    assert len(moving_frames(hold)) <= max(1, frames // 10)
    push = np.array([0.2, 0.0])
    moved = [dict(f) for f in hold]
    moved[0] = {i: p + push for i, p in hold[0].items()}
    moved[-1] = {i: p + push for i, p in hold[-1].items()}
    trimmed = moving_frames(moved)
    assert 0 in trimmed
    assert frames - 1 in trimmed
    est = segment_estimate([(f, set()) for f in moved])
    err = np.array([est.centres[i] - true[i] for i in range(tags)])
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) < 3 * 0.03 * np.sqrt(2 / (frames - 2))


def test_the_tracker_ends_a_run_where_the_camera_changes_not_where_the_roi_moves() -> None:
    from vplan_cli.core.stills import FrameGeometry

    tracker = StillTracker(min_still_s=1.0, tolerance_px=0.25)
    centre = {0: np.array([300.0, 200.0])}
    camera = (1280, 1024, (0, 0), (1000.0,), "plumb_bob", ())
    zoomed = (1280, 1024, (0, 0), (1100.0,), "plumb_bob", ())
    for n in range(40):  # full-sensor centres do not move; the ROI moves at frame 5
        roi = (0, 0) if n < 5 else (16, 8)
        cam = camera if n < 25 else zoomed  # the camera changes at 2.5 s
        tracker.add(n, n / 10, centre, FrameGeometry(640, 512, *roi, cam, (640, 512)))
    segments = tracker.finish()
    assert [(s.first, s.last) for s in segments] == [(0, 24), (25, 39)]
    assert len(tracker.changes) == 1
    change = tracker.changes[0]
    assert (change.index, change.time_s) == (25, 2.5)
    assert "camera changed" in change.describe()
    # without CameraInfo, an image size change is a crop of unknown place: the run ends
    blind = StillTracker(min_still_s=0.5, tolerance_px=0.25)
    for n in range(20):
        blind.add(n, n / 10, centre, FrameGeometry(640 if n < 10 else 600, 512))
    assert [(s.first, s.last) for s in blind.finish()] == [(0, 9), (10, 19)]
    assert "image size changed from 640x512 to 600x512" in blind.changes[0].why
