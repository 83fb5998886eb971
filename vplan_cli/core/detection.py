"""Detection of AprilTag 36h11 tags and their feature points.

The feature point of a tag is its centre, taken as the intersection of the tag's two
diagonals: a homography maps lines to lines, so this is the exact image of the centre,
unlike the mean of the four corners (biased under perspective).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from vplan_cli.errors import DegenerateGeometryError


class Refinement(StrEnum):
    """Corner refinement of :func:`detect_tags`: ``edges`` (line fits to the tag sides) or
    OpenCV's own (``subpix`` is cornerSubPix)."""

    edges = "edges"
    subpix = "subpix"
    apriltag = "apriltag"
    contour = "contour"
    none = "none"


REFINEMENTS: tuple[Refinement, ...] = tuple(Refinement)

EDGE_PROFILE_CELLS = 0.5
"""Half-length of an intensity profile across an edge of the black square, in tag cells
(the white quiet zone and the black border are one cell wide each)."""

EDGE_SPAN = (0.15, 0.85)
"""Part of each side, as fractions of its length, where edge points are sampled (off corners)."""


@dataclass(frozen=True)
class Detections:
    """The tags found in one image.

    Attributes:
        corners: id -> (4, 2) corners, top-left, top-right, bottom-right, bottom-left as read.
        duplicates: ids found more than once (left out of ``corners``).
    """

    corners: dict[int, np.ndarray]
    duplicates: tuple[int, ...] = ()

    def centres(self) -> dict[int, np.ndarray]:
        """id -> (2,) tag centre, the intersection of the diagonals."""
        return {i: diagonal_intersection(c) for i, c in self.corners.items()}


def diagonal_intersection(corners: np.ndarray) -> np.ndarray:
    """The intersection of the diagonals c0-c2 and c1-c3 of a quadrilateral (4, 2).

    Raises:
        DegenerateGeometryError: the diagonals are parallel (a degenerate quadrilateral).
    """
    h = np.column_stack([np.asarray(corners, dtype=float), np.ones(4)])
    p = np.cross(np.cross(h[0], h[2]), np.cross(h[1], h[3]))
    scale = np.linalg.norm(h[0, :2] - h[2, :2]) * np.linalg.norm(h[1, :2] - h[3, :2])
    if abs(p[2]) <= 1e-12 * max(float(scale), 1.0):
        raise DegenerateGeometryError("tag diagonals do not intersect (degenerate corners)")
    return np.asarray(p[:2] / p[2])


def detect_tags(grey: np.ndarray, refinement: Refinement = Refinement.edges) -> Detections:
    """Detect AprilTag 36h11 tags in an 8-bit grey image with sub-pixel corners.

    Args:
        grey: (H, W) uint8 image.
        refinement: ``edges`` (default): lines fitted to sub-pixel points of the black
            square's four sides, corners at their intersections (:func:`refine_by_edges`);
            otherwise OpenCV's corner refinement alone (``subpix`` is cornerSubPix).

    Returns:
        The detections by id.
    """
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = {
        "edges": cv2.aruco.CORNER_REFINE_SUBPIX,
        "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
        "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
        "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
        "none": cv2.aruco.CORNER_REFINE_NONE,
    }[Refinement(refinement)]
    params.cornerRefinementWinSize = 4
    params.relativeCornerRefinmentWinSize = 0.3
    params.cornerRefinementMaxIterations = 100
    params.cornerRefinementMinAccuracy = 0.001
    detector = cv2.aruco.ArucoDetector(dictionary, params)
    corners, ids, _ = detector.detectMarkers(np.ascontiguousarray(grey))
    found: dict[int, np.ndarray] = {}
    duplicates: set[int] = set()
    if ids is not None:
        for quad, tag_id in zip(corners, ids.ravel(), strict=True):
            key = int(tag_id)
            if key in found:
                duplicates.add(key)
            found[key] = np.asarray(quad, dtype=float).reshape(4, 2)
    for key in duplicates:
        del found[key]
    if refinement == "edges":
        found = {key: refine_by_edges(grey, quad) for key, quad in found.items()}
    return Detections(corners=found, duplicates=tuple(sorted(duplicates)))


def _fit_line(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Total least-squares line (point, unit normal) through (M, 2) points, one outlier pass."""
    keep = np.ones(len(points), dtype=bool)
    for _ in range(2):
        centre = points[keep].mean(axis=0)
        _, _, Vt = np.linalg.svd(points[keep] - centre)
        normal = Vt[1]
        resid = np.abs((points - centre) @ normal)
        mad = float(np.median(resid[keep])) + 1e-9
        keep = resid <= max(4.0 * 1.4826 * mad, 1e-6)
        if keep.sum() < 3:
            break
    return centre, normal


def _edge_points(
    image: np.ndarray, a: np.ndarray, b: np.ndarray, outward: np.ndarray, half: float
) -> np.ndarray:
    """Sub-pixel points of the black-to-white edge near the segment a-b.

    Along each profile across the edge (black inside, white outside), the edge offset is
    ``e = L - integral of (I - black) / (white - black)``: exact for an ideal step seen
    through any symmetric blur, and robust to noise (no thresholding, no derivatives).
    """
    from scipy.ndimage import map_coordinates

    length = float(np.linalg.norm(b - a))
    count = max(int(length * (EDGE_SPAN[1] - EDGE_SPAN[0])), 4)
    t = np.linspace(EDGE_SPAN[0], EDGE_SPAN[1], count)
    s = np.linspace(-half, half, 2 * int(np.ceil(half / 0.25)) + 1)
    step = float(s[1] - s[0])
    base = a[None, :] + t[:, None] * (b - a)[None, :]
    pts = base[:, None, :] + s[None, :, None] * outward[None, None, :]
    prof = map_coordinates(
        image, [pts[..., 1].ravel(), pts[..., 0].ravel()], order=1, mode="nearest"
    )
    prof = prof.reshape(len(t), len(s))
    k = max(len(s) // 5, 2)
    black = prof[:, :k].mean(axis=1)
    white = prof[:, -k:].mean(axis=1)
    contrast = white - black
    ok = contrast > 0.25 * max(float(np.median(contrast)), 1e-9)
    frac = (prof - black[:, None]) / np.where(ok, contrast, 1.0)[:, None]
    area = (frac[:, 1:] + frac[:, :-1]).sum(axis=1) * step / 2  # trapezoid over [-L, L]
    offset = half - area
    return np.asarray((base + offset[:, None] * outward[None, :])[ok])


def refine_by_edges(grey: np.ndarray, corners: np.ndarray, iterations: int = 2) -> np.ndarray:
    """Corners of the black square refined as intersections of lines fitted to its sides.

    The sides are straight in the image (a homography maps lines to lines), so a line fit
    over many sub-pixel edge points is far more accurate than a corner detector.

    Args:
        grey: (H, W) image.
        corners: (4, 2) initial corners, good to about half a pixel.
        iterations: sampling passes, each centred on the previous lines.

    Returns:
        (4, 2) refined corners; the input when a side cannot be measured.
    """
    image = np.asarray(grey, dtype=float)
    quad = np.asarray(corners, dtype=float).copy()
    for _ in range(iterations):
        centre = quad.mean(axis=0)
        lines = []
        for i in range(4):
            a, b = quad[i], quad[(i + 1) % 4]
            d = (b - a) / np.linalg.norm(b - a)
            outward = np.array([d[1], -d[0]])
            if outward @ ((a + b) / 2 - centre) < 0:
                outward = -outward
            cell = float(np.linalg.norm(b - a)) / 8.0
            points = _edge_points(image, a, b, outward, max(EDGE_PROFILE_CELLS * cell, 1.5))
            if len(points) < 4:
                return np.asarray(corners, dtype=float)
            point, normal = _fit_line(points)
            lines.append(np.array([normal[0], normal[1], -normal @ point]))
        new = np.empty((4, 2))
        for i in range(4):
            p = np.cross(lines[i - 1], lines[i])
            if abs(p[2]) < 1e-12:
                return np.asarray(corners, dtype=float)
            new[i] = p[:2] / p[2]
        if np.abs(new - quad).max() > 3.0:  # a side locked on to something else
            return np.asarray(corners, dtype=float)
        quad = new
    return quad


def to_grey(image: np.ndarray) -> np.ndarray:
    """An 8-bit grey image from mono or BGR(A) input."""
    import cv2

    if image.ndim == 2:
        return image
    if image.shape[2] == 1:
        return np.asarray(image[:, :, 0])
    if image.shape[2] == 4:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY))
    return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))
