"""Image files for tests: OpenCV's ``imread`` checked (it returns None for a bad file)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from vplan_cli.core.lens import Lens
from vplan_cli.core.rendering import TagView, _sampled, pixel_box


def imread(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """The image at ``path`` as OpenCV reads it with ``flags``; fails the test if unreadable."""
    image = cv2.imread(str(path), flags)
    assert image is not None, f"cannot read {path}"
    return np.asarray(image)


def sampled_everywhere(
    width: int, height: int, views: list[TagView], grey: float, s: int, lens: Lens | None
) -> np.ndarray:
    """The reference renderer: every pixel of every tag's box sampled, composited far to near.

    What ``render_tags`` did before it sampled only the pixels that meet more than one
    pattern cell (tests and ``benchmarks/bench_render.py`` compare the two).
    """
    image = np.full((height, width), grey)
    for view in sorted(views, key=lambda v: -v.depth):
        box = pixel_box(view, lens, width, height)
        if box is None:
            continue
        u0, v0, u1, v1 = box
        iu, iv = (a.ravel() for a in np.meshgrid(np.arange(u0, u1), np.arange(v0, v1)))
        centres = (iu.astype(float), iv.astype(float))
        Ju = None
        if lens is not None:
            ideal = lens.undistort(np.column_stack(centres))
            Ju = np.linalg.inv(lens.pixel_jacobian(ideal))
            centres = (ideal[:, 0], ideal[:, 1])
        alpha, value = _sampled(view, iu, iv, centres, Ju, s)
        shape = (v1 - v0, u1 - u0)
        window = image[v0:v1, u0:u1]
        image[v0:v1, u0:u1] = window * (1.0 - alpha.reshape(shape)) + value.reshape(shape)
    return image


def clutter(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A background of 120 random dark, bright and grey rectangles (quads that are no tag)."""
    image = np.full((height, width), float(rng.uniform(60, 180)))
    for _ in range(120):
        centre = (float(rng.uniform(0, width)), float(rng.uniform(0, height)))
        size = (float(rng.uniform(3, 80)), float(rng.uniform(3, 80)))
        box = cv2.boxPoints((centre, size, float(rng.uniform(0, 180)))).astype(np.int32)
        grey = rng.choice([rng.uniform(0, 40), rng.uniform(200, 255), rng.uniform(0, 255)])
        cv2.fillPoly(image, [box], float(grey))
    return image
