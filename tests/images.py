"""Image files for tests: OpenCV's ``imread`` checked (it returns None for a bad file)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def imread(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """The image at ``path`` as OpenCV reads it with ``flags``; fails the test if unreadable."""
    image = cv2.imread(str(path), flags)
    assert image is not None, f"cannot read {path}"
    return np.asarray(image)
