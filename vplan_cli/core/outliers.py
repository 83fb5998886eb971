"""Points far from the others in an image: the likely cause of a degenerate reconstruction."""

from __future__ import annotations

import numpy as np

OUTLIER_FACTOR = 20.0
"""A point farther from the image's median point than this many times the median distance."""


def far_points(images: dict[str, dict[int, tuple[float, float]]]) -> list[tuple[str, int, float]]:
    """``(role, id, distance / median distance)`` of every outlying point, worst first.

    The distance of each point from the per-image median point, against the median of those
    distances (robust: one feature at 5e6 px does not move either).
    """
    found: list[tuple[str, int, float]] = []
    for role, points in images.items():
        if len(points) < 3:
            continue
        ids = list(points)
        uv = np.array([points[i] for i in ids], dtype=float)
        dist = np.linalg.norm(uv - np.median(uv, axis=0), axis=1)
        scale = float(np.median(dist))
        if not scale > 0:
            continue
        for i, d in zip(ids, dist, strict=True):
            if d > OUTLIER_FACTOR * scale:
                found.append((role, int(i), float(d / scale)))
    return sorted(found, key=lambda f: -f[2])
