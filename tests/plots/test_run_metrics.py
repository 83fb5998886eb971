"""Run metrics against constructed runs whose periods, errors and poses are known."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vplan_cli.plots import run_metrics as rm


def _regulated_run(
    lengths: list[int], seed: int, publish_late: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[float]]:
    """Features that approach each reference in turn, switching after a known count.

    Period j regulates reference j for ``lengths[j]`` iterations; the measurement that
    ends it (and triggers the switch) is the first iteration of period j + 1. The log
    publishes reference j at that switching iteration, or with ``publish_late`` one
    iteration later. Returns feature stamps, features, reference stamps, references and
    the true error to each reference at the end of its period.
    """
    rng = np.random.default_rng(seed)
    refs = rng.uniform(-100, 100, (len(lengths), 4))
    f = rng.uniform(-100, 100, 4)
    feats: list[np.ndarray] = []
    switch: list[int] = []
    end_errors: list[float] = []
    for j, n in enumerate(lengths):
        if j:
            end_errors.append(float(np.linalg.norm(f - refs[j - 1])))
        switch.append(len(feats))
        for _ in range(n):
            feats.append(f.copy())
            f = f + 0.9 * (refs[j] - f)
    feats.append(f.copy())
    end_errors.append(float(np.linalg.norm(f - refs[-1])))
    stamps = np.arange(len(feats), dtype=np.int64) * 7 + 100
    late = [s + 1 if publish_late and j else s for j, s in enumerate(switch)]
    return stamps, np.array(feats), stamps[late], refs, end_errors


@settings(max_examples=40, deadline=None)
@given(
    lengths=st.lists(st.integers(2, 8), min_size=1, max_size=6),
    seed=st.integers(0, 2**16),
    publish_late=st.booleans(),
    republish=st.booleans(),
)
def test_regulation_periods_find_the_switching_errors(
    lengths: list[int], seed: int, publish_late: bool, republish: bool
) -> None:
    stamps, feats, ref_stamps, refs, end_errors = _regulated_run(lengths, seed, publish_late)
    references = refs
    if republish:  # a writer that publishes the active reference at every iteration
        idx = rm.active_references(stamps, ref_stamps)
        ref_stamps, references = stamps, refs[idx]
    active = rm.active_references(stamps, ref_stamps)
    periods = rm.regulation_periods(feats, references, active)
    assert len(periods) == len(lengths)
    got = np.array([p.end_error for p in periods])
    np.testing.assert_allclose(got, end_errors, rtol=1e-12)
    assert periods[0].first == 0
    assert periods[-1].last == len(feats) - 1
    assert [p.reference for p in periods] == (
        [] if republish else list(range(len(lengths)))
    ) or republish


def test_regulation_periods_by_hand() -> None:
    refs = np.array([[0.0, 0.0], [10.0, 0.0]])
    feats = np.array([[4.0, 0.0], [2.0, 0.0], [1.0, 0.0], [5.0, 0.0], [9.0, 0.0], [9.5, 0.0]])
    active = np.array([0, 0, 0, 1, 1, 1])
    periods = rm.regulation_periods(feats, refs, active)
    assert [(p.reference, p.first, p.last) for p in periods] == [(0, 0, 2), (1, 3, 5)]
    assert [p.end_iteration for p in periods] == [2, 5]
    assert [p.end_error for p in periods] == [1.0, 0.5]
    # switched at iteration 2 (logged there as the next reference): still 1 px for period 0
    active = np.array([0, 0, 1, 1, 1, 1])
    periods = rm.regulation_periods(feats, refs, active)
    assert [(p.first, p.last, p.end_iteration, p.end_error) for p in periods] == [
        (0, 1, 2, 1.0),
        (2, 5, 5, 0.5),
    ]


def test_iterations_before_the_first_reference_belong_to_no_period() -> None:
    feats = np.zeros((4, 2))
    periods = rm.regulation_periods(feats, np.ones((1, 2)), np.array([-1, -1, 0, 0]))
    assert [(p.first, p.last) for p in periods] == [(2, 3)]
    assert rm.regulation_periods(feats, np.ones((1, 2)), np.array([-1, -1, -1, -1])) == []


def test_active_references_and_iterations() -> None:
    fstamps = np.array([10, 20, 30, 40])
    np.testing.assert_array_equal(rm.active_references(fstamps, np.array([10, 30])), [0, 0, 1, 1])
    np.testing.assert_array_equal(rm.active_references(fstamps, np.array([15])), [-1, 0, 0, 0])
    np.testing.assert_array_equal(rm.iterations_of(np.array([1, 2, 3, 4]), fstamps), [0, 1, 2, 3])
    np.testing.assert_array_equal(rm.iterations_of(np.array([5, 20, 35]), fstamps), [0, 1, 2])


def test_feature_error_and_joint_ranges() -> None:
    f = np.array([[3.0, 4.0], [0.0, 0.0], [1.0, 1.0]])
    np.testing.assert_allclose(rm.feature_error(f, np.zeros(2)), [5.0, 0.0, np.sqrt(2)])
    lo, hi = rm.joint_ranges(np.array([[1.0, -2.0], [np.nan, 5.0], [-3.0, 0.0]]))
    np.testing.assert_array_equal(lo, [-3.0, -2.0])
    np.testing.assert_array_equal(hi, [1.0, 5.0])


@settings(max_examples=60, deadline=None)
@given(
    rv=st.lists(st.floats(-1.8, 1.8), min_size=3, max_size=3),
    rv1=st.lists(st.floats(-1.8, 1.8), min_size=3, max_size=3),
    t=st.lists(st.floats(-1, 1), min_size=3, max_size=3),
)
def test_pose_errors_against_scipy(rv: list[float], rv1: list[float], t: list[float]) -> None:
    R = Rotation.from_rotvec(rv)
    R1 = Rotation.from_rotvec(rv1)
    bT1 = np.eye(4)
    bT1[:3, :3] = R1.as_matrix()
    bT1[:3, 3] = [0.3, -0.2, 0.1]
    q = R.as_quat()[None] * 2.5  # not normalised on purpose
    trans, rot = rm.pose_errors(np.array([t]), q, bT1)
    np.testing.assert_allclose(trans[0], np.array(t) - bT1[:3, 3])
    np.testing.assert_allclose(rot[0], (R * R1.inv()).as_rotvec(), atol=1e-9)
    np.testing.assert_allclose(rm.quaternion_matrices(q)[0], R.as_matrix(), atol=1e-12)


def test_pose_errors_vanish_at_the_desired_pose() -> None:
    R1 = Rotation.from_rotvec([0.3, -1.2, 2.0])
    bT1 = np.eye(4)
    bT1[:3, :3] = R1.as_matrix()
    bT1[:3, 3] = [0.39, -0.71, 0.06]
    trans, rot = rm.pose_errors(bT1[None, :3, 3], R1.as_quat()[None], bT1)
    np.testing.assert_allclose(trans, 0.0, atol=1e-15)
    np.testing.assert_allclose(rot, 0.0, atol=1e-12)


def test_trajectory_steps_match_references_to_planned_steps() -> None:
    rng = np.random.default_rng(3)
    planned = rng.uniform(-900, -300, (12, 16))
    steps = np.array([1, 2, 5, 11])
    np.testing.assert_array_equal(rm.trajectory_steps(planned[steps], planned), steps)
    off = planned[steps].copy()
    off[2, 7] += 1e-3  # no longer a step of the plan
    assert rm.trajectory_steps(off, planned) is None
    assert rm.trajectory_steps(planned[:, :8], planned) is None
