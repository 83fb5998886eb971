"""Tag detection against the exact projections of rendered tags."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from tests.images import clutter as clutter_image
from vplan_cli.core.detection import (
    Refinement,
    detect_tags,
    diagonal_intersection,
    refine_by_edges,
    to_grey,
)
from vplan_cli.core.geometry import transform
from vplan_cli.core.rendering import (
    TagModel,
    TagView,
    apply_homography,
    render_tags,
    sensor_image,
    tag_frame,
    tag_views,
)
from vplan_cli.errors import DegenerateGeometryError

K = np.array([[900.0, 0.0, 320.4], [0.0, 900.0, 239.6], [0.0, 0.0, 1.0]])
CAMERA = transform(Rotation.from_rotvec([math.pi, 0, 0]).as_matrix(), np.array([0.0, 0.0, 0.8]))


def _fixture() -> list[TagModel]:
    """Four 4 cm tags on a non-planar fixture, ids 3, 8, 21, 40."""
    tags = []
    for k, (tag_id, x, y, z, lean) in enumerate(
        [
            (3, -0.06, -0.05, 0.0, 0.2),
            (8, 0.06, -0.05, 0.03, -0.15),
            (21, -0.06, 0.05, 0.02, 0.1),
            (40, 0.06, 0.05, 0.0, 0.0),
        ]
    ):
        normal = [math.sin(lean), 0.1 * k - 0.15, 1.0]
        tags.append(
            TagModel(id=tag_id, eTt=tag_frame(np.array([x, y, z]), normal, [0, 1, 0]), size_m=0.04)
        )
    return tags


def _render(
    rotvec: np.ndarray, shift: np.ndarray, blur: float = 0.0, noise: float = 0.0, seed: int = 0
) -> tuple[np.ndarray, list[TagView]]:
    bTe = transform(Rotation.from_rotvec(rotvec).as_matrix(), shift)
    views = tag_views(K, CAMERA, bTe, _fixture())
    image = sensor_image(
        render_tags(640, 480, views, 120.0), blur, noise, np.random.default_rng(seed)
    )
    return image, views


@given(
    h=st.tuples(*[st.floats(-0.3, 0.3)] * 8),
    corners=st.tuples(*[st.floats(-1, 1)] * 8),
)
@settings(max_examples=100, deadline=None)
def test_diagonal_intersection_is_the_image_of_the_centre(
    h: tuple[float, ...], corners: tuple[float, ...]
) -> None:
    """Under any homography the diagonals of the image quad meet at the image of the centre."""
    H = np.eye(3) + np.array([[h[0], h[1], h[2]], [h[3], h[4], h[5]], [h[6] * 0.5, h[7] * 0.5, 0]])
    square = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    w = np.column_stack([square, np.ones(4)]) @ H.T
    if np.any(w[:, 2] <= 0.1) or abs(np.linalg.det(H)) < 0.1:
        return  # not a view of the square from its front
    quad = w[:, :2] / w[:, 2:3]
    centre = H @ np.array([0.0, 0.0, 1.0])
    assert np.allclose(diagonal_intersection(quad), centre[:2] / centre[2], atol=1e-7)


def test_corner_mean_is_biased_under_perspective_but_the_diagonals_are_not() -> None:
    H = np.array([[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.1, 0.0, 1.0]])
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    quad = apply_homography(H, square)
    truth = apply_homography(H, np.array([[0.5, 0.5]]))[0]
    assert np.allclose(diagonal_intersection(quad), truth)
    assert np.linalg.norm(quad.mean(axis=0) - truth) > 0.05


def test_degenerate_corners_are_refused() -> None:
    with pytest.raises(DegenerateGeometryError, match="diagonals"):
        diagonal_intersection(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]))


@given(
    rotvec=st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-math.pi, math.pi)).map(
        np.array
    ),
    shift=st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-0.1, 0.2)).map(
        np.array
    ),
)
@settings(max_examples=12, deadline=None)
# Failed (tag 3: 0.065 px) while the renderer used one sample pattern in every pixel: its
# side 2 ran along the pattern's lattice vector (5, 3) and was rendered 0.05 px out.
@example(rotvec=np.array([0.5, -0.25, -0.609375]), shift=np.array([0.0, 0.0, 0.125]))
def test_detected_centres_match_the_exact_projections(
    rotvec: np.ndarray, shift: np.ndarray
) -> None:
    image, views = _render(rotvec, shift)
    found = detect_tags(image)
    assert set(found.corners) == {v.id for v in views}
    errors = []
    for view in views:
        # corners come in the order aruco reports them: top-left, top-right, ... as read
        assert np.abs(found.corners[view.id] - view.black_corners(1)).max() < 0.15
        centre = apply_homography(view.H, np.array([[5.0, 5.0]]))[0]
        errors.append(np.linalg.norm(found.centres()[view.id] - centre))
    # Measured over 100 random views (400 tags, per-pixel-shifted render samples): largest
    # centre error per view median 0.011 px, max 0.029 px. Before the shifts, edges near 31
    # degrees (the sample lattice's direction) were rendered up to 0.085 px off (the @example).
    assert max(errors) < 0.06
    assert np.sqrt(np.mean(np.square(errors))) < 0.03


@pytest.mark.parametrize(
    ("blur", "noise", "bound"), [(1.0, 0.0, 0.05), (0.0, 2.0, 0.05), (1.0, 2.0, 0.08)]
)
def test_centres_stay_accurate_with_blur_and_noise(blur: float, noise: float, bound: float) -> None:
    errors = []
    for seed in range(3):
        rotvec = np.array([0.3, -0.2, 0.7 * seed])
        image, views = _render(rotvec, np.array([0.01, -0.02, 0.05]), blur, noise, seed)
        centres = detect_tags(image).centres()
        for view in views:
            errors.append(
                np.linalg.norm(
                    centres[view.id] - apply_homography(view.H, np.array([[5.0, 5.0]]))[0]
                )
            )
    assert np.sqrt(np.mean(np.square(errors))) < bound


def test_edge_refinement_beats_opencv_subpix() -> None:
    image, views = _render(np.array([0.35, 0.25, 0.4]), np.zeros(3))
    truth = {v.id: v.black_corners(1) for v in views}

    def rms(refinement: Refinement) -> float:
        found = detect_tags(image, refinement)
        return float(
            np.sqrt(
                np.mean([np.sum((found.corners[i] - c) ** 2, axis=1) for i, c in truth.items()])
            )
        )

    assert rms(Refinement.edges) < 0.5 * rms(Refinement.subpix)


def test_refinement_keeps_the_corners_it_cannot_measure() -> None:
    flat = np.full((100, 100), 128, dtype=np.uint8)
    quad = np.array([[30.0, 30.0], [70.0, 30.0], [70.0, 70.0], [30.0, 70.0]])
    fit = refine_by_edges(flat, quad)
    assert np.array_equal(fit.corners, quad)
    assert fit.failure is not None
    assert "side" in fit.failure


def test_a_tag_seen_twice_is_a_duplicate_and_an_empty_image_has_no_tags() -> None:
    frame = tag_frame(np.zeros(3), [0, 0, 1], [0, 1, 0])
    tags = [TagModel(5, frame, 0.04), TagModel(5, transform(np.eye(3), [0.08, 0, 0]) @ frame, 0.04)]
    views = tag_views(K, CAMERA, np.eye(4), tags)
    found = detect_tags(sensor_image(render_tags(640, 480, views)))
    assert found.duplicates == (5,)
    assert found.corners == {}
    assert detect_tags(np.full((100, 100), 128, dtype=np.uint8)).corners == {}


def test_to_grey_takes_mono_bgr_and_bgra() -> None:
    bgr = np.zeros((4, 4, 3), dtype=np.uint8)
    bgr[..., 1] = 200
    assert to_grey(bgr).shape == (4, 4)
    assert to_grey(bgr)[0, 0] == pytest.approx(0.587 * 200, abs=1)
    assert to_grey(np.dstack([bgr, np.full((4, 4), 255, np.uint8)]))[0, 0] == to_grey(bgr)[0, 0]
    assert to_grey(bgr[..., 1]).shape == (4, 4)


@given(seed=st.integers(0, 2**16))
@settings(max_examples=3, deadline=None)
@example(seed=0)
def test_no_false_positives_among_many_tilted_tags_on_clutter(seed: int) -> None:
    """No detection that is not a tag, among many tilted tags on clutter.

    Twelve tags (1.2..4.5 cm, tilted up to 65 degrees, random ids) over clutter, blur
    0.5..1.5 px, noise 1..4 grey: every detection is one of them near its true centre, each
    once; the clutter alone gives no detection (both passes, benchmarks/bench_markers.py).
    """
    rng = np.random.default_rng(seed)
    ids = rng.choice(587, 12, replace=False)
    tags = []
    for k, tag_id in enumerate(ids):
        x, y = -0.12 + 0.08 * (k % 4), -0.08 + 0.08 * (k // 4)
        tilt, phi = math.radians(rng.uniform(0, 65)), rng.uniform(0, 2 * math.pi)
        normal = Rotation.from_rotvec(tilt * np.array([math.cos(phi), math.sin(phi), 0.0]))
        frame = tag_frame(
            np.array([x, y, 0.0]), normal.apply([0, 0, 1.0]), [rng.uniform(-1, 1), 1, 0]
        )
        tags.append(TagModel(id=int(tag_id), eTt=frame, size_m=float(rng.uniform(0.012, 0.045))))
    views = tag_views(K, CAMERA, np.eye(4), tags)
    dark, bright = render_tags(640, 480, views, 0.0, 4), render_tags(640, 480, views, 255.0, 4)
    clutter = clutter_image(rng, 640, 480)
    scene = clutter * (bright - dark) / 255.0 + dark
    blur, noise = float(rng.uniform(0.5, 1.5)), float(rng.uniform(1, 4))
    found = detect_tags(sensor_image(scene, blur, noise, rng))
    truth = {v.id: apply_homography(v.H, np.array([[5.0, 5.0]]))[0] for v in views}
    assert not found.duplicates
    for tag_id, centre in found.centres().items():
        assert tag_id in truth, f"id {tag_id} is not in the scene"
        assert np.linalg.norm(centre - truth[tag_id]) < 2.0
    assert len(found.corners) >= 4  # not vacuous: 5..12 of the 12 found over 25 draws
    assert not detect_tags(sensor_image(clutter, blur, noise, rng)).corners


@given(
    cell=st.floats(4.8, 7.0),
    turn=st.floats(-4.0, 4.0),
    quarter=st.integers(0, 3),
    phase=st.tuples(st.floats(0, 1), st.floats(0, 1)),
)
@settings(max_examples=12, deadline=None)
def test_sides_near_a_pixel_axis_are_not_biased_by_the_pixel_phase(
    cell: float, turn: float, quarter: int, phase: tuple[float, float]
) -> None:
    """A tag within 4 degrees of a pixel axis, at any sub-pixel phase: centre within 0.01 px.

    Noise-free renders (supersample 16, 0.7 px blur, not quantised). Such sides keep one phase on the pixel grid along their length, so a phase-dependent
    error does not average out. With the levels read at 0.35..0.65 cells the edge's blur
    leaked into them: measured max 0.024 px over 64 such tags (0.0063 px now).
    """
    import cv2

    from vplan_cli.core.rendering import tag_pattern

    a = math.radians(turn + 90 * quarter)
    H = np.array(
        [
            [cell * math.cos(a), -cell * math.sin(a), 0],
            [cell * math.sin(a), cell * math.cos(a), 0],
            [0, 0, 1.0],
        ]
    )
    outline = apply_homography(H, np.array([[0.0, 0], [10, 0], [10, 10], [0, 10]]))
    H[:2, 2] = 8 - outline.min(axis=0) + np.array(phase)
    size = int(apply_homography(H, np.array([[0.0, 0], [10, 0], [10, 10], [0, 10]])).max()) + 9
    irradiance = render_tags(
        size, size, [TagView(id=7, pattern=tag_pattern(7), H=H, depth=1.0)], 110.0, 16
    )
    image = cv2.GaussianBlur(irradiance.astype(np.float32), (0, 0), 0.7).astype(float)
    exact = apply_homography(H, np.array([[1.0, 1], [9, 1], [9, 9], [1, 9]]))
    fit = refine_by_edges(
        image, exact + np.array([[0.3, -0.2], [-0.25, 0.3], [0.2, 0.25], [-0.3, -0.3]])
    )
    assert fit.failure is None
    err = np.linalg.norm(diagonal_intersection(fit.corners) - diagonal_intersection(exact))
    assert err < 0.01


def test_a_refinement_locked_on_another_edge_misreads_the_cells() -> None:
    """The refined corners must read the tag's own code; a quad one corner 2 cells off does not."""
    from vplan_cli.core.detection import MAX_MISREAD_CELLS, misread_cells
    from vplan_cli.core.rendering import tag_pattern

    H = np.array([[6.0, 0.0, 20.3], [0.0, 6.0, 15.6], [0.0, 0.0, 1.0]])
    view = TagView(id=21, pattern=tag_pattern(21), H=H, depth=1.0)
    image = sensor_image(render_tags(100, 100, [view], 110.0), 0.7, 2.0, np.random.default_rng(0))
    exact = apply_homography(H, np.array([[1.0, 1], [9, 1], [9, 9], [1, 9]]))
    assert misread_cells(image, exact, 21) == 0
    off = exact.copy()
    off[2] += [12.0, 12.0]  # bottom-right corner two cells out
    assert misread_cells(image, off, 21) > MAX_MISREAD_CELLS
    assert misread_cells(image, exact, 3) > MAX_MISREAD_CELLS  # another id's code
