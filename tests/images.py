"""Image files for tests: OpenCV's ``imread`` checked (it returns None for a bad file)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from vplan_cli.core.lens import Lens
from vplan_cli.core.rendering import TagView, _sampled, real_outline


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
        outline = real_outline(view, lens)
        u0 = max(int(np.floor(outline[:, 0].min())) - 1, 0)
        v0 = max(int(np.floor(outline[:, 1].min())) - 1, 0)
        u1 = min(int(np.ceil(outline[:, 0].max())) + 2, width)
        v1 = min(int(np.ceil(outline[:, 1].max())) + 2, height)
        if u1 <= u0 or v1 <= v0:
            continue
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
