"""Quantities of a servo run derived from its logged arrays (paper §4, Figs. 3–12).

Pure numerics on arrays: no files, no plotting. The run regulates, in turn, each
reference image of the planned trajectory (the point-to-point strategy of §4): an
iteration ``k`` regulates the last reference published at or before its stamp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RegulationPeriod:
    """The iterations ``first..last`` during which one reference was regulated.

    Attributes:
        reference: index of the reference message that started the period.
        first: first iteration of the period.
        last: last iteration of the period.
        end_iteration: the iteration at which the period ended (see :func:`regulation_periods`).
        end_error: ``||f_k - f_ref||`` at ``end_iteration``, pixels.
    """

    reference: int
    first: int
    last: int
    end_iteration: int
    end_error: float


def last_at_or_before(stamps: np.ndarray, clock: np.ndarray) -> np.ndarray:
    """For each stamp, the index of the last ``clock`` entry at or before it (-1 if none)."""
    return np.searchsorted(np.asarray(clock), np.asarray(stamps), side="right") - 1


def iterations_of(stamps: np.ndarray, feature_stamps: np.ndarray) -> np.ndarray:
    """Iteration numbers of a topic's messages on the clock of ``/vplan/features``.

    A topic with one message per iteration (as many messages as the features topic) is
    numbered by message index; any other is mapped through its stamps.
    """
    if len(stamps) == len(feature_stamps):
        return np.arange(len(stamps))
    return np.asarray(np.maximum(last_at_or_before(stamps, feature_stamps), 0))


def feature_error(features: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """``||f_k - f_d||`` (the regulation error of eq. 45 for a constant ``f_d``) per iteration."""
    return np.asarray(np.linalg.norm(np.asarray(features) - np.asarray(desired)[None, :], axis=1))


def active_references(feature_stamps: np.ndarray, reference_stamps: np.ndarray) -> np.ndarray:
    """Index of the reference being regulated at each iteration (-1 before the first one)."""
    return last_at_or_before(feature_stamps, reference_stamps)


def regulation_periods(
    features: np.ndarray, references: np.ndarray, active: np.ndarray
) -> list[RegulationPeriod]:
    """Split a run into regulation periods and measure the error at the end of each (Fig. 10).

    A period is a maximal run of consecutive iterations whose active references have equal
    values (a writer that republishes the same reference every iteration yields one period
    per reference). Whether a log publishes the next reference at the switching iteration
    or one iteration later, the error that triggered the switch is the smallest error to
    the period's reference over its iterations and the first iteration of the next
    period; that minimum is ``end_error``. The last period ends at its smallest error too.

    Args:
        features: (M, 2N) current features.
        references: (R, 2N) published references.
        active: (M,) index into ``references`` per iteration, -1 for none.

    Returns:
        The periods in order; iterations before the first reference belong to none.
    """
    feats = np.asarray(features, dtype=float)
    refs = np.asarray(references, dtype=float)
    idx = np.asarray(active)
    M = len(idx)
    periods: list[RegulationPeriod] = []
    k = 0
    while k < M:
        if idx[k] < 0:
            k += 1
            continue
        first, value = k, refs[idx[k]]
        while k + 1 < M and idx[k + 1] >= 0 and np.array_equal(refs[idx[k + 1]], value):
            k += 1
        last = k
        window = np.arange(first, min(last + 2, M))
        errors = np.linalg.norm(feats[window] - value[None, :], axis=1)
        best = int(np.argmin(errors))
        periods.append(
            RegulationPeriod(int(idx[first]), first, last, int(window[best]), float(errors[best]))
        )
        k = last + 1
    return periods


def trajectory_steps(
    references: np.ndarray, planned: np.ndarray, atol_px: float = 1e-6
) -> np.ndarray | None:
    """The step of a planned trajectory equal to each reference, or None if one matches none.

    Args:
        references: (P, 2N) reference images.
        planned: (S, 2N) the planned trajectory, one row per step.
        atol_px: largest difference of a matching pixel coordinate.
    """
    refs, plan = np.asarray(references, dtype=float), np.asarray(planned, dtype=float)
    if refs.shape[1:] != plan.shape[1:]:
        return None
    diff = np.abs(refs[:, None, :] - plan[None, :, :]).max(axis=2)
    steps = np.argmin(diff, axis=1)
    if np.any(diff[np.arange(len(refs)), steps] > atol_px):
        return None
    return np.asarray(steps)


def quaternion_matrices(quaternions: np.ndarray) -> np.ndarray:
    """(M, 3, 3) rotation matrices of (M, 4) quaternions ``qx, qy, qz, qw`` (normalised first)."""
    q = np.asarray(quaternions, dtype=float)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def rotation_vectors(R: np.ndarray) -> np.ndarray:
    """(M, 3) rotation vectors ``theta u`` of (M, 3, 3) rotation matrices (log map, any angle)."""
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_matrix(np.asarray(R)).as_rotvec())


def pose_errors(
    positions: np.ndarray, quaternions: np.ndarray, bT1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """End-effector errors against the desired pose ``bT1`` (Fig. 11), in the base frame.

    Returns:
        ``(translation, rotation)``: (M, 3) ``p - p_1`` in metres and (M, 3) the rotation
        vector of ``R R_1^T`` in radians (zero exactly at the desired orientation).
    """
    R = quaternion_matrices(quaternions)
    translation = np.asarray(positions, dtype=float) - np.asarray(bT1)[None, :3, 3]
    rotation = rotation_vectors(R @ np.asarray(bT1)[:3, :3].T[None])
    return translation, rotation


def joint_ranges(joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest value of each joint over a run (NaNs ignored)."""
    q = np.asarray(joints, dtype=float)
    return np.nanmin(q, axis=0), np.nanmax(q, axis=0)


def path_deviation(followed: np.ndarray, planned: np.ndarray, chunk: int = 1024) -> np.ndarray:
    """Distance of each followed feature to its planned polyline (Fig. 9 against Fig. 2).

    Args:
        followed: (M, N, 2) current features per iteration, pixels.
        planned: (S, N, 2) planned trajectory, pixels; consecutive steps are joined by
            straight segments.
        chunk: iterations handled at once (bounds the memory to chunk x S x N).

    Returns:
        (M, N) the distance of every followed point to the nearest point of its feature's
        planned polyline, pixels.
    """
    f = np.asarray(followed, dtype=float)
    p = np.asarray(planned, dtype=float)
    if len(p) == 1:
        return np.asarray(np.linalg.norm(f - p[0][None], axis=2))
    start, seg = p[:-1], p[1:] - p[:-1]  # (S-1, N, 2)
    length2 = np.sum(seg * seg, axis=-1)  # (S-1, N)
    safe = np.where(length2 > 0, length2, 1.0)
    out = np.empty(f.shape[:2])
    for k in range(0, len(f), chunk):
        rel = f[k : k + chunk, None] - start[None]  # (m, S-1, N, 2)
        t = np.clip(np.sum(rel * seg[None], axis=-1) / safe[None], 0.0, 1.0)
        dist = np.linalg.norm(rel - t[..., None] * seg[None], axis=-1)
        out[k : k + chunk] = dist.min(axis=1)
    return out
