"""Detection of AprilTag 36h11 tags and their feature points.

The feature point of a tag is its centre, taken as the intersection of the tag's two
diagonals: a homography maps lines to lines, so this is the exact image of the centre,
unlike the mean of the four corners (biased under perspective).

Corners: the detector's quad refined by edge profiles (:func:`refine_by_edges`); where
that fails from every start, or on a small tag whose blur spans half a cell or more, by a
photometric fit of the tag's known code (:mod:`vplan_cli.core.tag_fit`), accepted only when
its checks pass; a tag neither can refine keeps the detector's corners and is flagged.

Pixel convention: integer ``(u, v)`` is the centre of pixel ``(row v, column u)`` (OpenCV's;
the AprilTag C library puts pixel centres at ``i + 0.5``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np

from vplan_cli.errors import DegenerateGeometryError

if TYPE_CHECKING:
    import cv2  # annotations only: OpenCV is imported where a detector is made


class Refinement(StrEnum):
    """Corner refinement of :func:`detect_tags`.

    ``edges`` (line fits to the tag sides) or OpenCV's own (``subpix`` is cornerSubPix,
    ``apriltag`` corrected by -0.5 px).
    """

    edges = "edges"
    subpix = "subpix"
    apriltag = "apriltag"
    contour = "contour"
    none = "none"


REFINEMENTS: tuple[Refinement, ...] = tuple(Refinement)

TAG_CELLS = 8
"""Cells across the black square of a 36h11 tag: 6 data bits and a one-cell black border."""

EDGE_PROFILE_CELLS = 0.5
"""Half-length of an intensity profile across a side of the black square, in tag cells
(the black border and the white quiet zone are one cell wide each)."""

EDGE_PROFILE_MARGIN = 0.1
"""An edge found in the outer part of its profile (this fraction at either end) is not
trusted: the profile did not straddle the edge."""

EDGE_LEVEL_CELLS = (0.55, 0.5, 0.45)
"""Where the black and white levels of the area rule are read, in cells from the edge (the
border cell's and the quiet-zone cell's middles). Nearer the edge its blur leaks into the
levels through the bilinear interpolation, by an amount that depends on the edge's phase on
the pixel grid and does not average out along a side parallel to a pixel axis: reading at
0.35..0.65 cells put noise-free centres of 5 px cells up to 0.02 px off (40 tilted renders,
0.7 px blur: RMS 0.0069 -> 0.0046 px, max 0.021 -> 0.011 px; ``benchmarks/bench_recording.py``)."""

EDGE_SPAN = (0.15, 0.85)
"""Part of each side, as fractions of its length, where edge points are sampled (off corners)."""

STEP_FIT_CELLS = (0.4, 0.6)
"""Inward and outward reach of the profiles of the blurred-step fit, in cells."""

STEP_FIT_BELOW_PX = 4.0
"""Sides whose cells are narrower than this (px, across the side) are fitted with a blurred
step in the final pass; they take their final edge points from it when the levels read at
the cell centres are not plateaus (see :data:`PLATEAU_SIGMAS`). Wider cells keep the area
rule, exact for any symmetric blur."""

PLATEAU_SIGMAS = 3.0
"""A side whose half cell spans at least this many blur sigmas (the step fit's) keeps the
area rule's points even below :data:`STEP_FIT_BELOW_PX`: its cell-centre levels are
plateaus, read locally along the side. The step fit shares one black level and contrast
along the side, so shading along a side becomes a slope error: on ``dt_rotation_-70`` (a
sharp photograph, sigma 0.45 px, 3.3 px cells, the black border 22..40 grey from one end
to the other) its points were 0.17 px steeper at the ends and the centre 1.06 px from
AprilTag 3's; with the area rule 0.68 px. Fitting the shading (linear levels along the
side) instead regressed the 65..70 degree renders (0.096 -> 0.12..0.39 px: on 2..3 px cells
a level slope and an edge slope are nearly the same change of the profiles)."""

NEIGHBOUR_EDGES = True
"""The blurred-step fit models the blur of the two neighbouring edges (border to data
bit one cell inward, quiet zone to its surround one cell outward): at 70 degrees of tilt
(cells 2-3 px across) leaving them out put the edge points 0.05..0.1 px off where a
neighbouring data bit is white."""

EDGE_MAX_SHIFT_CELLS = 2.0
"""A refined corner further than this from the detector's (in cells, at least 1.5 px) means
a side locked on to something else: the refinement failed. Two cells, not one: the raw
quads of real photographs put a corner one to two cells off on tags turned 60..70 degrees
(3 of the 11 flagged tags of the photographs then refine well: p90 0.455 -> 0.44 px)."""

EDGE_SETTLED_PX = 0.01
"""Sampling passes of :func:`refine_by_edges` stop (with the final pass) once no corner
moved more than this (px) in a pass."""

EDGE_MAX_RMS_CELLS = 0.15
"""Edge points further from their fitted line than this RMS (in cells, at least 0.3 px):
the side is not a straight edge (occlusion, glare)."""

APRILTAG_REFINE_OFFSET = -0.5
"""OpenCV's CORNER_REFINE_APRILTAG returns corners in the AprilTag convention (pixel
centres at i + 0.5): this is added to them. Measured on exact renders, the raw offset is
(+0.47, +0.48) px (``benchmarks/bench_markers.py``)."""


@dataclass(frozen=True)
class DetectorSettings:
    """OpenCV ArucoDetector parameters that differ from its defaults, chosen by measurement.

    Measured with ``benchmarks/bench_markers.py --photos`` (24 photographs, 110 AprilTag 3
    tags, 72 at least 20 px wide; a false positive is a detection neither in reference.json
    nor among the real tags AprilTag 3 misses, more_tags.json; and renders of 16 tags tilted
    0..65 degrees over clutter, blur 0.5..1.5 px, noise 1..4 grey, and the clutter alone).
    OpenCV's defaults find 97 tags; an adaptive window up to 33 px and 8 px per cell in the
    bit sampling find 103 (70 of the 72 wide), the 10 detections AprilTag 3 does not report
    all real tags (cube faces in the NASA photographs, checked by eye); an error correction
    rate of 0.8 finds 105 (not taken: more decodes of noise; 1.0 made a false positive on
    the clutter renders); ``minDistanceToBorder`` 0 instead of 3 finds two clear 50 px
    render tags whose quiet zones come within 4..8 px of the image border;
    ``minMarkerDistanceRate`` 0.01 doubles 34 tags (nested candidates), not taken.

    ``upscaled_pass``: a second detection on the image upscaled by this factor (cubic;
    1 = none) adds the tags the first pass missed (a tag whose corner mean lies inside a
    first-pass quad, or contains one's, is the same tag; its corners then serve as another
    start of a failed edge refinement). 2x finds all 72 wide tags (dt_rotation_70's 72 px
    tag turned 70 degrees and a NASA tag 9 px high) and 107 of the 110, no false positive on
    the photographs or the renders (158 of 192 render tags, 154 with one pass), at 1.4..1.5x the
    CPU time per photograph. Measured and not taken, as second passes: adaptive-threshold
    constant 12 or 17 (finds dt_rotation_70 only), a window sweep 5..63 step 4 (the same, 4x
    the time), ``polygonalApproxAccuracyRate`` 0.06, ``useAruco3Detection``,
    ``minMarkerPerimeterRate`` 0.01 (nothing new), linear upscaling (misses the NASA tag).
    The pass is left out where the upscaled image would exceed ``upscaled_max_pixels``
    (a 10 Mpx image at 2x; memory and time), where tags are seldom that small.

    ``pattern_fit``: the photometric fit of the tag's code (:mod:`vplan_cli.core.tag_fit`)
    for tags whose edge refinement fails from every start (photographs: the 36 x 9 px tag
    of dt_multiple_09 1.01 -> 0.45 px from AprilTag 3; flagged 2 -> 1) and for small tags
    whose fitted blur is at least :data:`PATTERN_FIT_SIGMA_CELLS` (renders with
    2-3 px cells and 1.2-1.8 px blur: max 0.22 -> 0.014 px). See docs/pitfalls.md.
    """

    adaptive_window_max: int = 33
    adaptive_window_step: int = 10
    error_correction_rate: float = 0.6
    pixels_per_cell: int = 8
    ignored_margin_per_cell: float = 0.13
    polygon_accuracy_rate: float = 0.03
    min_perimeter_rate: float = 0.03
    min_marker_distance_rate: float = 0.125
    min_distance_to_border: int = 0
    upscaled_pass: float = 2.0
    upscaled_max_pixels: int = 40_000_000
    pattern_fit: bool = True


DEFAULT_SETTINGS = DetectorSettings()


@dataclass(frozen=True)
class TagQuad:
    """One detected tag.

    Attributes:
        id: tag id.
        corners: (4, 2) corners of the black square, top-left, top-right, bottom-right,
            bottom-left as read (pixels).
        failure: why the requested refinement failed (the corners are then the detector's
            own), or None.
    """

    id: int
    corners: np.ndarray
    failure: str | None = None

    @property
    def width_px(self) -> float:
        """Mean side length, px."""
        return float(np.mean(np.linalg.norm(self.corners - np.roll(self.corners, -1, 0), axis=1)))


@dataclass(frozen=True)
class Detections:
    """The tags found in one image.

    Attributes:
        corners: id -> (4, 2) corners, top-left, top-right, bottom-right, bottom-left as read.
        duplicates: ids found more than once (left out of ``corners``).
        unrefined: id -> why its refinement failed; its corners (in ``corners``) are then
            the detector's own, less accurate.
    """

    corners: dict[int, np.ndarray]
    duplicates: tuple[int, ...] = ()
    unrefined: dict[int, str] = field(default_factory=dict)

    def centres(self) -> dict[int, np.ndarray]:
        """Id -> (2,) tag centre, the intersection of the diagonals."""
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
        msg = "tag diagonals do not intersect (degenerate corners)"
        raise DegenerateGeometryError(msg)
    return np.asarray(p[:2] / p[2])


def _aruco_detector(refinement: Refinement, settings: DetectorSettings) -> cv2.aruco.ArucoDetector:
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = {
        "edges": cv2.aruco.CORNER_REFINE_NONE,
        "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
        "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
        "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
        "none": cv2.aruco.CORNER_REFINE_NONE,
    }[Refinement(refinement)]
    params.cornerRefinementWinSize = 4
    params.relativeCornerRefinmentWinSize = 0.3
    params.cornerRefinementMaxIterations = 100
    params.cornerRefinementMinAccuracy = 0.001
    params.adaptiveThreshWinSizeMax = settings.adaptive_window_max
    params.adaptiveThreshWinSizeStep = settings.adaptive_window_step
    params.errorCorrectionRate = settings.error_correction_rate
    params.perspectiveRemovePixelPerCell = settings.pixels_per_cell
    params.perspectiveRemoveIgnoredMarginPerCell = settings.ignored_margin_per_cell
    params.polygonalApproxAccuracyRate = settings.polygon_accuracy_rate
    params.minMarkerPerimeterRate = settings.min_perimeter_rate
    params.minMarkerDistanceRate = settings.min_marker_distance_rate
    params.minDistanceToBorder = settings.min_distance_to_border
    return cv2.aruco.ArucoDetector(dictionary, params)


def find_tags(
    grey: np.ndarray,
    refinement: Refinement = Refinement.edges,
    settings: DetectorSettings = DEFAULT_SETTINGS,
) -> list[TagQuad]:
    """Every AprilTag 36h11 tag in an 8-bit grey image (duplicate ids included).

    Args:
        grey: (H, W) uint8 image.
        refinement: ``edges`` (default): lines fitted to sub-pixel points of the black
            square's four sides, corners at their intersections (:func:`refine_by_edges`),
            started from the detector's raw quad (cornerSubPix moved the corners of small
            foreshortened tags 1.3 px off, beyond the refinement's reach);
            otherwise OpenCV's corner refinement alone (``subpix`` is cornerSubPix,
            ``apriltag`` is corrected by :data:`APRILTAG_REFINE_OFFSET`).
        settings: the detector's parameters; with ``upscaled_pass`` > 1 a second detection
            on the upscaled image adds the tags the first missed (see
            :class:`DetectorSettings`), and a tag whose edge refinement fails from one
            pass's corners is refined from the other's (the same checks).

    Returns:
        The tags in the order the detector reports them, the first pass's first.
    """
    import cv2

    detector = _aruco_detector(refinement, settings)
    image8 = np.ascontiguousarray(grey)
    offset = APRILTAG_REFINE_OFFSET if refinement == "apriltag" else 0.0
    first = [(i, q + offset) for i, q in _detect(detector, image8)]
    # Per tag: id, corners, and the other pass's corners of the same tag (other starts for
    # the edge refinement).
    quads: list[tuple[int, np.ndarray, list[np.ndarray]]] = [(i, q, []) for i, q in first]
    scale = settings.upscaled_pass
    if scale > 1.0 and image8.size * scale**2 <= settings.upscaled_max_pixels:
        up = cv2.resize(image8, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
        for tag_id, q in _detect(detector, up):
            # pixel centres: i in the image is (i + 0.5) s - 0.5 in the upscaled one
            quad = (q + offset + 0.5) / scale - 0.5
            same = [k for k, (i, other) in enumerate(first) if _overlap(quad, other)]
            for k in same:
                if quads[k][0] == tag_id:
                    quads[k][2].append(quad)
            if not same:
                quads.append((tag_id, quad, []))
    if refinement != "edges":
        return [TagQuad(id=tag_id, corners=c) for tag_id, c, _ in quads]
    image = np.asarray(grey, dtype=float)
    tags = []
    for tag_id, c, others in quads:
        fit = _refined(image, c, tag_id)
        for start in others if fit.failure is not None else []:
            retry = _refined(image, start, tag_id)
            if retry.failure is None:
                fit = retry
                break
        if fit.failure is not None and settings.pattern_fit:
            fit = _pattern_fitted(image, [c, *others], tag_id, fit)
        elif settings.pattern_fit and fit.blur_cells >= PATTERN_FIT_GATE_CELLS:
            fit = _heavy_blur_fitted(image, fit, tag_id)
        tags.append(TagQuad(id=tag_id, corners=fit.corners, failure=fit.failure))
    return tags


def _refined(image: np.ndarray, corners: np.ndarray, tag_id: int) -> EdgeFit:
    """The edge refinement of one start, a failure if its corners misread the tag's cells."""
    fit = refine_by_edges(image, corners)
    if fit.failure is None:
        wrong = misread_cells(image, fit.corners, tag_id)
        if wrong > MAX_MISREAD_CELLS:
            return EdgeFit(corners, f"the refined corners misread {wrong} of 64 cells of the tag")
    return fit


def _pattern_fitted(
    image: np.ndarray, starts: list[np.ndarray], tag_id: int, failed: EdgeFit
) -> EdgeFit:
    """The photometric fit's corners from the first start it accepts.

    Else ``failed``, with both reasons (see :mod:`vplan_cli.core.tag_fit`).
    """
    from vplan_cli.core.tag_fit import fit_tag_pattern

    reasons = []
    for start in starts:
        fitted = fit_tag_pattern(image, start, tag_id)
        if fitted.failure is None:
            return EdgeFit(fitted.corners)
        reasons.append(fitted.failure)
    return EdgeFit(failed.corners, f"{failed.failure}; {reasons[0]}")


PATTERN_FIT_SIGMA_CELLS = 0.45
"""A small tag (see :data:`PATTERN_FIT_GATE_CELLS`) whose photometric fit finds a blur
sigma of at least this many cells takes the fit's corners instead of the edge refinement's:
the blur of neighbouring cell edges overlaps and biases the edge profiles, while the fit
models every edge at once. On renders (``benchmarks/bench_pattern_fit.py``, blur 0.45..0.6
cell) the edge refinement is 0.06 px median, 0.14 px max off, the fit 0.011 / 0.028 px; no
photograph tag has a fitted sigma above 0.34 cell (there the fit, whose Gaussian blur does
not model sharpened or resampled images, is worse than the edges: median 0.125 against
0.085 px from AprilTag 3 over all tags), so they keep the edge refinement."""


PATTERN_FIT_GATE_CELLS = 0.35
"""The photometric fit is tried on an edge-refined tag only where a side's blurred-step
fit (cells under :data:`STEP_FIT_BELOW_PX`) found a sigma of at least this many cells: on
renders (100 draws, cells 2..5 px, blur 0.6..1.8 px) that sigma was at least the pattern
fit's, and every tag whose fitted sigma reached :data:`PATTERN_FIT_SIGMA_CELLS` had one of
0.45 or more. It spares sharper tags the fit's cost."""


PATTERN_FIT_ESTIMATE_CELLS = (0.4, 1.5)
"""The full fit runs only where the cheap blur estimate with the corners held
(:func:`vplan_cli.core.tag_fit.blur_estimate`, 5 ms) is in this range, in cells: on renders
it is within 0.01 cell of the full fit's sigma near :data:`PATTERN_FIT_SIGMA_CELLS`; on
the photographs 41 of the 46 gated tags are below 0.4 (full fits 0.30..0.37) and 5 come out
at 1.6..3.4 cells, their model wrong (full fits 0.1 cell): 2 full fits over the 24
photographs instead of 46, CPU 452 -> 251 ms per photograph (194 without the pattern fit;
under load)."""


def _heavy_blur_fitted(image: np.ndarray, fit: EdgeFit, tag_id: int) -> EdgeFit:
    """The photometric fit's corners for a heavily blurred small tag, else ``fit``."""
    from vplan_cli.core.tag_fit import blur_estimate, fit_tag_pattern

    cell = TagQuad(tag_id, fit.corners).width_px / TAG_CELLS
    first = blur_estimate(image, fit.corners, tag_id) / cell
    if not PATTERN_FIT_ESTIMATE_CELLS[0] <= first <= PATTERN_FIT_ESTIMATE_CELLS[1]:
        return fit
    fitted = fit_tag_pattern(image, fit.corners, tag_id)
    if fitted.failure is None and fitted.sigma_px >= PATTERN_FIT_SIGMA_CELLS * cell:
        return EdgeFit(fitted.corners)
    return fit


def _detect(detector: cv2.aruco.ArucoDetector, image: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """(id, (4, 2) corners) of every marker the detector finds in an 8-bit image."""
    corners, ids, _ = detector.detectMarkers(image)
    if ids is None:
        return []
    return [
        (int(i), np.asarray(q, dtype=float).reshape(4, 2))
        for q, i in zip(corners, ids.ravel(), strict=True)
    ]


def _inside(point: np.ndarray, quad: np.ndarray) -> bool:
    """Whether a point lies inside a convex quadrilateral (either orientation)."""
    edges = np.roll(quad, -1, axis=0) - quad
    rel = point[None, :] - quad
    cross = edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0]
    return bool(np.all(cross >= 0) or np.all(cross <= 0))


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two quads are the same tag: either's corner mean lies inside the other."""
    return _inside(a.mean(axis=0), b) or _inside(b.mean(axis=0), a)


def detect_tags(
    grey: np.ndarray,
    refinement: Refinement = Refinement.edges,
    settings: DetectorSettings = DEFAULT_SETTINGS,
) -> Detections:
    """Detect AprilTag 36h11 tags in an 8-bit grey image with sub-pixel corners, by id.

    See :func:`find_tags`. An id seen more than once is left out (in ``duplicates``); a
    tag whose refinement failed is kept with the detector's corners and named in
    ``unrefined``.
    """
    found: dict[int, np.ndarray] = {}
    unrefined: dict[int, str] = {}
    duplicates: set[int] = set()
    for tag in find_tags(grey, refinement, settings):
        if tag.id in found:
            duplicates.add(tag.id)
        found[tag.id] = tag.corners
        if tag.failure is not None:
            unrefined[tag.id] = tag.failure
    for key in duplicates:
        del found[key]
        unrefined.pop(key, None)
    return Detections(corners=found, duplicates=tuple(sorted(duplicates)), unrefined=unrefined)


# ----------------------------------------------------------------------------------------
# Edge refinement

UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
"""The black square in tag coordinates, corners in the order of the detector's corners."""


def square_homography(corners: np.ndarray) -> np.ndarray:
    """The 3x3 homography mapping :data:`UNIT_SQUARE` to the (4, 2) image corners.

    Raises:
        DegenerateGeometryError: three corners on a line.
    """
    A = np.zeros((8, 8))
    b = np.zeros(8)
    for k, ((x, y), (u, v)) in enumerate(zip(UNIT_SQUARE, np.asarray(corners, float), strict=True)):
        A[2 * k] = [x, y, 1, 0, 0, 0, -u * x, -u * y]
        A[2 * k + 1] = [0, 0, 0, x, y, 1, -v * x, -v * y]
        b[2 * k], b[2 * k + 1] = u, v
    if np.linalg.cond(A) > 1e12:
        msg = "tag corners are degenerate (three on a line)"
        raise DegenerateGeometryError(msg)
    h = np.linalg.solve(A, b)
    return np.append(h, 1.0).reshape(3, 3)


def _map(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(..., 2) points mapped by a homography."""
    w = xy @ H[:, :2].T + H[:, 2]
    return np.asarray(w[..., :2] / w[..., 2:3])


@dataclass(frozen=True)
class EdgeFit:
    """Corners from :func:`refine_by_edges`.

    Attributes:
        corners: (4, 2) refined corners, or the input corners when the refinement failed.
        failure: why it failed, or None.
    """

    corners: np.ndarray
    failure: str | None = None
    blur_cells: float = 0.0
    """The largest blur sigma of the final pass's blurred-step fits, in cells of its side
    (0 where no side was step-fitted)."""


def _side_points(image: np.ndarray, H: np.ndarray, side: int) -> tuple[np.ndarray, float]:
    """Sub-pixel points of one side's black-to-white edge, and the local cell size (px).

    Each profile runs across the side along the image of the tag's own normal direction
    (through the homography), half a cell inward and half a cell outward, so its length
    follows the adjacent sides: under foreshortening it stays within the black border and
    the white quiet zone. The black and white levels are read at the centres of the border
    cell and of the quiet-zone cell (a running median along the side). Along each profile
    the edge position from the inner end is ``e = R (1 - integral of (I - black) /
    (white - black))``: exact for an ideal step seen through any symmetric blur (the tails
    cut off at both ends cancel), and robust to noise (no thresholding, no derivatives).
    """
    from scipy.ndimage import map_coordinates, median_filter

    a, b = UNIT_SQUARE[side], UNIT_SQUARE[(side + 1) % 4]
    outward = 2.0 * ((a + b) / 2 - 0.5)
    ends = _map(H, np.array([a, b]))
    length = float(np.linalg.norm(ends[1] - ends[0]))
    count = max(int(length * (EDGE_SPAN[1] - EDGE_SPAN[0])), 8)
    t = np.linspace(EDGE_SPAN[0], EDGE_SPAN[1], count)
    base = a[None, :] + t[:, None] * (b - a)[None, :]
    cell = 1.0 / TAG_CELLS
    on_edge = _map(H, base)
    local = np.linalg.norm(_map(H, base + cell * outward) - on_edge, axis=1)
    half = EDGE_PROFILE_CELLS * cell
    inner = _map(H, base - half * outward)
    outer = _map(H, base + half * outward)
    span = float(np.max(np.linalg.norm(outer - inner, axis=1)))
    rho = np.linspace(0.0, 1.0, max(int(np.ceil(span / 0.2)) + 1, 9))
    pts = inner[:, None, :] + rho[None, :, None] * (outer - inner)[:, None, :]
    levels = np.concatenate([-np.asarray(EDGE_LEVEL_CELLS), EDGE_LEVEL_CELLS]) * cell
    lpts = _map(H, base[:, None, :] + levels[None, :, None] * outward[None, None, :])
    every = np.concatenate([pts, lpts], axis=1)
    values = map_coordinates(
        image, [every[..., 1].ravel(), every[..., 0].ravel()], order=1, mode="nearest"
    ).reshape(len(t), -1)
    prof, lv = values[:, : len(rho)], values[:, len(rho) :]
    width = min(5, len(t))
    black = median_filter(lv[:, :3].mean(axis=1), size=width, mode="nearest")
    white = median_filter(lv[:, 3:].mean(axis=1), size=width, mode="nearest")
    contrast = white - black
    inside = (every[..., 0] >= 0) & (every[..., 0] <= image.shape[1] - 1)
    inside &= (every[..., 1] >= 0) & (every[..., 1] <= image.shape[0] - 1)
    ok = (contrast > 0.25 * max(float(np.median(contrast)), 1e-9)) & inside.all(axis=1)
    ok &= contrast > 0
    frac = (prof - black[:, None]) / np.where(ok, contrast, 1.0)[:, None]
    area = (frac[:, 1:] + frac[:, :-1]).sum(axis=1) * (rho[1] - rho[0]) / 2
    where = 1.0 - area
    ok &= (where > EDGE_PROFILE_MARGIN) & (where < 1.0 - EDGE_PROFILE_MARGIN)
    points = inner + where[:, None] * (outer - inner)
    return np.asarray(points[ok]), float(np.median(local))


def _fit_blurred_step(
    image: np.ndarray, H: np.ndarray, side: int, reach: tuple[float, float] = (0.4, 0.6)
) -> tuple[np.ndarray, float] | None:
    """Edge points of one side and the blur sigma (px), from one blurred step fit.

    The step is fitted to all the side's profiles at once; None: no step found.

    Model along each profile (signed distance ``s`` in px across the side, outward):
    ``I = black + contrast * Phi((s - e_j) / sigma)``, with ``e_j`` on a straight line along
    the side and ``black``, ``contrast``, ``sigma`` shared by the side. The profiles reach
    ``reach`` cells inward and outward (by default :data:`STEP_FIT_CELLS`: 0.4 cell inward,
    short of the data bits' blur, and 0.6 cell outward). This removes the
    bias the levels read at the cell centres leave on small or foreshortened cells.
    """
    from scipy.ndimage import map_coordinates
    from scipy.optimize import least_squares
    from scipy.special import ndtr

    a, b = UNIT_SQUARE[side], UNIT_SQUARE[(side + 1) % 4]
    outward = 2.0 * ((a + b) / 2 - 0.5)
    cell = 1.0 / TAG_CELLS
    ends = _map(H, np.array([a, b]))
    count = max(int(np.linalg.norm(ends[1] - ends[0]) * (EDGE_SPAN[1] - EDGE_SPAN[0])), 8)
    t = np.linspace(EDGE_SPAN[0], EDGE_SPAN[1], count)
    base = a[None, :] + t[:, None] * (b - a)[None, :]
    on_edge = _map(H, base)
    inner = _map(H, base - reach[0] * cell * outward)
    outer = _map(H, base + reach[1] * cell * outward)
    direction = outer - inner
    length = np.linalg.norm(direction, axis=1)
    direction = direction / length[:, None]
    s_in = np.einsum("ij,ij->i", inner - on_edge, direction)
    n = max(int(np.ceil(float(length.max()) / 0.2)) + 1, 7)
    rho = np.linspace(0.0, 1.0, n)
    s = s_in[:, None] + rho[None, :] * length[:, None]
    pts = on_edge[:, None, :] + s[:, :, None] * direction[:, None, :]
    inside = (pts[..., 0] >= 0) & (pts[..., 0] <= image.shape[1] - 1)
    inside &= (pts[..., 1] >= 0) & (pts[..., 1] <= image.shape[0] - 1)
    keep = inside.all(axis=1)
    if keep.sum() < 6:
        return None
    s, pts, on_edge, direction, tc = s[keep], pts[keep], on_edge[keep], direction[keep], t[keep]
    values = map_coordinates(
        image, [pts[..., 1].ravel(), pts[..., 0].ravel()], order=1, mode="nearest"
    ).reshape(s.shape)
    lo, hi = float(np.percentile(values, 5)), float(np.percentile(values, 95))
    x = tc - 0.5
    # The neighbouring edges one cell inward (border to data bit) and one cell outward
    # (quiet zone to whatever lies beyond) at their positions along each profile, with the
    # levels beyond them read at the next cells' centres: on cells of a few pixels their
    # blur reaches this edge's profiles and the plateau levels (see NEIGHBOUR_EDGES).
    bt = base[keep]
    near = []
    for offset, level_at in ((-cell, -1.5 * cell), (cell, 1.5 * cell)):
        at = _map(H, bt + offset * outward) - on_edge
        far = _map(H, bt + level_at * outward)
        inside_far = (far[:, 0] >= 0) & (far[:, 0] <= image.shape[1] - 1)
        inside_far &= (far[:, 1] >= 0) & (far[:, 1] <= image.shape[0] - 1)
        level = map_coordinates(image, [far[:, 1], far[:, 0]], order=1, mode="nearest")
        near.append((np.einsum("ij,ij->i", at, direction)[:, None], level[:, None], inside_far))
    (s_in, l_in, ok_in), (s_out, l_out, ok_out) = near
    use_in = (ok_in[:, None] & NEIGHBOUR_EDGES).astype(float)
    use_out = (ok_out[:, None] & NEIGHBOUR_EDGES).astype(float)

    def neighbours(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Added intensity of the neighbouring edges, its derivatives by black and contrast.

        The derivative by sigma is left out: a small term's small derivative.
        """
        a_in = use_in * (1.0 - ndtr((s - s_in) / p[4]))
        a_out = use_out * ndtr((s - s_out) / p[4])
        add = a_in * (l_in - p[2]) + a_out * (l_out - p[2] - p[3])
        return add, -a_in - a_out, -a_out

    def residuals(p: np.ndarray) -> np.ndarray:
        e = p[0] + p[1] * x
        model = p[2] + p[3] * ndtr((s - e[:, None]) / p[4]) + neighbours(p)[0]
        return np.asarray((model - values).ravel())

    def jacobian(p: np.ndarray) -> np.ndarray:
        z = (s - (p[0] + p[1] * x)[:, None]) / p[4]
        slope = p[3] * np.exp(-0.5 * z * z) / np.sqrt(2.0 * np.pi) / p[4]
        _, d_black, d_contrast = neighbours(p)
        J = np.empty((z.size, 5))
        J[:, 0] = -slope.ravel()
        J[:, 1] = -(slope * x[:, None]).ravel()
        J[:, 2] = 1.0 + d_black.ravel()
        J[:, 3] = (ndtr(z) + d_contrast).ravel()
        J[:, 4] = -(slope * z).ravel()
        return J

    start = np.array([0.0, 0.0, lo, max(hi - lo, 1.0), 0.8])
    lower = [-np.inf, -np.inf, -np.inf, 1e-3, 0.2]
    upper = [np.inf, np.inf, np.inf, np.inf, 5.0]
    fit = least_squares(residuals, start, jac=jacobian, bounds=(lower, upper), x_scale="jac")
    if not fit.success or fit.x[3] < 0.25 * max(hi - lo, 1.0):
        return None
    e = fit.x[0] + fit.x[1] * x
    if np.any(e <= s[:, 0]) or np.any(e >= s[:, -1]):
        return None  # the step is not inside the profiles: not this side's edge
    # With the fitted plateau levels, the area rule over a profile centred on the fitted
    # edge is exact for any symmetric blur (pixel box filter included), unlike the model.
    half = np.minimum(e - s[:, 0], s[:, -1] - e)
    u = e[:, None] + half[:, None] * np.linspace(-1.0, 1.0, n)[None, :]
    upts = on_edge[:, None, :] + u[:, :, None] * direction[:, None, :]
    prof = map_coordinates(
        image, [upts[..., 1].ravel(), upts[..., 0].ravel()], order=1, mode="nearest"
    ).reshape(u.shape)
    p = fit.x
    a_in = use_in * (1.0 - ndtr((u - s_in) / p[4]))
    a_out = use_out * ndtr((u - s_out) / p[4])
    prof = prof - a_in * (l_in - p[2]) - a_out * (l_out - p[2] - p[3])
    frac = (prof - p[2]) / p[3]
    area = (frac[:, 1:] + frac[:, :-1]).sum(axis=1) * (u[:, 1] - u[:, 0]) / 2
    edge = u[:, -1] - area
    return np.asarray(on_edge + edge[:, None] * direction), float(p[4])


def _fit_line(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Total least-squares line (point, unit normal, RMS residual) through (M, 2) points.

    Two passes; the second drops points beyond 4 robust standard deviations.
    """
    keep = np.ones(len(points), dtype=bool)
    centre = points.mean(axis=0)
    normal = np.array([0.0, 1.0])
    for _ in range(2):
        centre = points[keep].mean(axis=0)
        _, _, Vt = np.linalg.svd(points[keep] - centre)
        normal = Vt[1]
        resid = np.abs((points - centre) @ normal)
        mad = float(np.median(resid[keep])) + 1e-9
        new = resid <= max(4.0 * 1.4826 * mad, 1e-6)
        if new.sum() < 3:
            break
        keep = new
    rms = float(np.sqrt(np.mean(((points[keep] - centre) @ normal) ** 2)))
    return centre, normal, rms


def refine_by_edges(grey: np.ndarray, corners: np.ndarray, iterations: int = 5) -> EdgeFit:
    """Corners of the black square refined as intersections of lines fitted to its sides.

    The sides are straight in the image (a homography maps lines to lines), so a line fit
    over many sub-pixel edge points is far more accurate than a corner detector. Each pass
    samples the sides through the homography of the previous pass's corners.

    Args:
        grey: (H, W) image.
        corners: (4, 2) initial corners, good to about half a pixel.
        iterations: sampling passes at most (fewer once the corners settle).

    Returns:
        The refined corners, or the input corners with the reason the refinement failed
        (too few edge points on a side, a side that is not straight, corners that moved
        too far, degenerate lines).
    """
    image = np.asarray(grey, dtype=float)
    start = np.asarray(corners, dtype=float)
    quad = start.copy()
    settled = False
    for k in range(iterations):
        final = k == iterations - 1 or settled
        try:
            H = square_homography(quad)
        except DegenerateGeometryError:
            return EdgeFit(start, "degenerate corners")
        lines = []
        cell = np.inf
        blur_cells = 0.0
        for side in range(4):
            sampled, side_cell = _side_points(image, H, side)
            points: np.ndarray | None = sampled
            cell = min(cell, side_cell)
            if final and side_cell < STEP_FIT_BELOW_PX:
                stepped = _fit_blurred_step(image, H, side, STEP_FIT_CELLS)
                if stepped is None:  # no step inside the profiles: on cells of about 1 px
                    # they reach under a pixel; the wide fit of the earlier passes
                    # (5 of 7 such photograph tags refined, then 0.16..0.63 px off AprilTag 3)
                    stepped = _fit_blurred_step(image, H, side, (0.9, 0.9))
                if stepped is not None:
                    blur_cells = max(blur_cells, stepped[1] / side_cell)
                if stepped is None:
                    points = None
                elif len(sampled) < 6 or 0.5 * side_cell < PLATEAU_SIGMAS * stepped[1]:
                    points = stepped[0]
            elif len(sampled) < 6:  # the sampled band missed the edge: a wider step fit
                wide = _fit_blurred_step(image, H, side, (0.9, 0.9))
                points = None if wide is None else wide[0]
            if points is None or len(points) < 6:
                return EdgeFit(start, f"side {side}: no edge found across it")
            point, normal, rms = _fit_line(points)
            if final and rms > max(EDGE_MAX_RMS_CELLS * side_cell, 0.3):
                return EdgeFit(start, f"side {side} is not a straight edge (rms {rms:.2f} px)")
            lines.append(np.array([normal[0], normal[1], -normal @ point]))
        new = np.empty((4, 2))
        for i in range(4):
            p = np.cross(lines[i - 1], lines[i])
            if abs(p[2]) < 1e-12:
                return EdgeFit(start, "adjacent sides are parallel")
            new[i] = p[:2] / p[2]
        shift = float(np.linalg.norm(new - start, axis=1).max())
        if shift > max(EDGE_MAX_SHIFT_CELLS * cell, 1.5):
            return EdgeFit(start, f"a corner moved {shift:.1f} px from the detector's")
        settled = float(np.abs(new - quad).max()) < EDGE_SETTLED_PX
        quad = new
        if final:
            break
    return EdgeFit(quad, blur_cells=blur_cells)


MAX_MISREAD_CELLS = 8
"""A refinement whose corners read more of the tag's 8x8 cells wrong than this (at the cell
centres, threshold halfway between the 10th and 90th percentiles) locked on to another edge.
Measured on the photographs: correctly refined tags misread at most 5 cells (a 35 px tag);
a 85 px tag whose raw quad had a corner on the quiet zone's outer corner refined 5.3 px
off and misreads 12; the two 20 px false detections misread 13 and 16."""


def misread_cells(image: np.ndarray, corners: np.ndarray, tag_id: int) -> int:
    """How many of the 8x8 cells of tag ``tag_id`` (border included) the quad reads wrong."""
    import cv2
    from scipy.ndimage import map_coordinates

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    code = cv2.aruco.generateImageMarker(dictionary, tag_id, TAG_CELLS, borderBits=1) > 127
    try:
        H = square_homography(corners)
    except DegenerateGeometryError:
        return TAG_CELLS * TAG_CELLS
    g = (np.arange(TAG_CELLS) + 0.5) / TAG_CELLS
    at = _map(H, np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2))
    values = map_coordinates(
        np.asarray(image, float), [at[:, 1], at[:, 0]], order=1, mode="nearest"
    )
    threshold = (np.percentile(values, 10) + np.percentile(values, 90)) / 2
    return int(np.sum((values.reshape(code.shape) > threshold) != code))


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
