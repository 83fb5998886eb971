"""Centre error of edge-refined tags on noise-free renders, per supersample (issue: diagonal).

Random fronto-parallel tags (cell 4.8..7 px, any angle, any sub-pixel phase), rendered
noise-free with ``s x s`` samples per pixel, 0.7 px blur, not quantised; the centre is the
corners' diagonal intersection after :func:`refine_by_edges`. Prints max and RMS per ``s``.
Run: ``make bench-supersample`` (or ``python benchmarks/bench_supersample.py [tags]``).
"""

from __future__ import annotations

import math
import sys

import cv2
import numpy as np

from vplan_cli.core.detection import diagonal_intersection, refine_by_edges
from vplan_cli.core.rendering import TagView, apply_homography, render_tags, tag_pattern

SQUARE = np.array([[0.0, 0], [10, 0], [10, 10], [0, 10]])
BLACK = np.array([[1.0, 1], [9, 1], [9, 9], [1, 9]])


def centre_errors(supersample: int, tags: int, seed: int = 0) -> np.ndarray:
    """Centre errors (px) of ``tags`` random tags rendered at ``supersample``."""
    rng = np.random.default_rng(seed)
    errors = []
    for _ in range(tags):
        cell, a = rng.uniform(4.8, 7.0), rng.uniform(0, 2 * math.pi)
        H = np.array(
            [
                [cell * math.cos(a), -cell * math.sin(a), 0],
                [cell * math.sin(a), cell * math.cos(a), 0],
                [0, 0, 1.0],
            ]
        )
        H[:2, 2] = 8 - apply_homography(H, SQUARE).min(axis=0) + rng.uniform(0, 1, 2)
        size = int(apply_homography(H, SQUARE).max()) + 9
        view = TagView(id=7, pattern=tag_pattern(7), H=H, depth=1.0)
        irradiance = render_tags(size, size, [view], 110.0, supersample)
        image = cv2.GaussianBlur(irradiance.astype(np.float32), (0, 0), 0.7).astype(float)
        exact = apply_homography(H, BLACK)
        fit = refine_by_edges(image, exact + rng.uniform(-0.3, 0.3, (4, 2)))
        centre = diagonal_intersection(fit.corners)
        errors.append(float(np.linalg.norm(centre - diagonal_intersection(exact))))
    return np.array(errors)


def main() -> None:
    tags = int(sys.argv[1]) if len(sys.argv) > 1 else 40
    print(f"centre error (px) of {tags} noise-free tags, 0.7 px blur")
    for s in (2, 3, 4, 8, 12, 16, 18, 30):
        e = centre_errors(s, tags)
        print(f"supersample {s:2d}: max {e.max():.4f}  rms {np.sqrt(np.mean(e**2)):.4f}")


if __name__ == "__main__":
    main()
