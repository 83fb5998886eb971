"""Rendering of AprilTag images against analytic ground truth: homographies, areas, noise, reach."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from tests.images import sampled_everywhere
from vplan_cli.core.geometry import project, transform
from vplan_cli.core.lens import Lens
from vplan_cli.core.rendering import (
    TagModel,
    TagView,
    apply_homography,
    pixel_shifts,
    render_tags,
    robot_through_poses,
    sample_offsets,
    sensor_image,
    tag_frame,
    tag_pattern,
    tag_views,
    visibility_problems,
)
from vplan_cli.errors import DegenerateGeometryError, InputError

SKEWED_K = np.array([[800.0, 100.0, 200.0], [0.0, 760.0, 180.0], [0.0, 0.0, 1.0]])
unit = st.tuples(*[st.floats(-1, 1)] * 3).map(np.array).filter(lambda v: np.linalg.norm(v) > 0.1)


def _camera_looking_down(distance: float = 1.0) -> np.ndarray:
    """bTc: the camera on the base z axis at ``distance``, looking down at the origin."""
    return transform(
        Rotation.from_rotvec([math.pi, 0, 0]).as_matrix(), np.array([0.0, 0.0, distance])
    )


@given(normal=unit, up=unit, centre=st.tuples(*[st.floats(-1, 1)] * 3).map(np.array))
@settings(max_examples=50, deadline=None)
def test_tag_frame_is_a_right_handed_frame_on_the_tag_plane(
    normal: np.ndarray, up: np.ndarray, centre: np.ndarray
) -> None:
    if np.linalg.norm(np.cross(normal, up)) < 1e-3 * np.linalg.norm(normal) * np.linalg.norm(up):
        with pytest.raises(InputError, match="parallel"):
            tag_frame(centre, normal, up)
        return
    T = tag_frame(centre, normal, up)
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R[:, 2], normal / np.linalg.norm(normal))
    assert R[:, 1] @ up > 0  # y points up, towards the top edge
    assert np.allclose(T[:3, 3], centre)


@given(
    rotvec=st.tuples(*[st.floats(-0.8, 0.8)] * 3).map(np.array),
    shift=st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(-0.2, 0.2)).map(np.array),
    xy=st.tuples(st.floats(0, 10), st.floats(0, 10)),
)
@settings(max_examples=60, deadline=None)
def test_tag_homography_is_the_skewed_projection_of_the_tag_plane(
    rotvec: np.ndarray, shift: np.ndarray, xy: tuple[float, float]
) -> None:
    size = 0.08
    tag = TagModel(id=5, eTt=tag_frame(np.zeros(3), [0, 0, 1], [0, 1, 0]), size_m=size)
    bTe = transform(Rotation.from_rotvec(rotvec).as_matrix(), shift)
    bTc = _camera_looking_down(1.0)
    try:
        (view,) = tag_views(SKEWED_K, bTc, bTe, [tag])
    except DegenerateGeometryError:
        return  # facing away: covered by its own test
    cell = size / 8
    # the pattern point (x, y) cells is the tag-plane point ((x - 5) cell, (5 - y) cell, 0)
    X = np.array([(xy[0] - 5) * cell, (5 - xy[1]) * cell, 0.0, 1.0])
    cX = (np.linalg.inv(bTc) @ bTe @ tag.eTt @ X)[:3]
    expected, _ = project(SKEWED_K, cX[None, :])
    assert np.allclose(apply_homography(view.H, np.array([xy])), expected, atol=1e-9)


def test_pattern_is_the_dictionary_code_with_a_white_quiet_zone() -> None:
    import cv2

    pattern = tag_pattern(7, border_cells=2)
    assert pattern.shape == (12, 12)
    assert np.all(pattern[:2] == 255)
    assert np.all(pattern[:, -2:] == 255)
    assert np.all(pattern[2, 2:10] == 0)  # the black border
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    assert np.array_equal(pattern[2:10, 2:10], cv2.aruco.generateImageMarker(dictionary, 7, 8))
    with pytest.raises(InputError, match="not in AprilTag 36h11"):
        tag_pattern(587)


SUPERSAMPLES = st.integers(1, 32)  # the bound of ImagingSettings.supersample (io/scene.py)


@given(s=SUPERSAMPLES)
@settings(max_examples=32, deadline=None)
def test_sample_offsets_are_n_rooks_and_spread_over_the_pixel(s: int) -> None:
    """Every one of the ``s^2`` columns and rows has one sample; no diagonal line of samples.

    Before, ``s = 2, 12, 18, 30`` put all the samples on the pixel's diagonal.
    """
    m = s * s
    offsets = sample_offsets(s)
    assert offsets.shape == (m, 2)
    assert np.all(np.abs(offsets) < 0.5)
    cells = np.floor((offsets + 0.5) * m).astype(int)
    assert np.array_equal(np.sort(cells[:, 0]), np.arange(m))
    assert np.array_equal(np.sort(cells[:, 1]), np.arange(m))
    if s == 1:
        return
    # not all on one line, and no two closer than 0.7 / s px on the torus (the per-pixel
    # shifts wrap the pattern around the pixel); the densest packing is 1.07 / s
    assert np.linalg.matrix_rank(offsets - offsets.mean(axis=0), tol=1e-9) == 2
    d = np.abs(offsets[:, None, :] - offsets[None, :, :])
    d = np.minimum(d, 1.0 - d)
    dist = np.hypot(d[..., 0], d[..., 1]) + np.eye(m)
    assert dist.min() * s >= 0.7


def _half_pixel_area(u: int, v: int, normal: np.ndarray, offset: float) -> float:
    """Exact area of ``{p : p . normal >= offset}`` within the unit pixel about ``(u, v)``."""
    square = np.array(
        [[u - 0.5, v - 0.5], [u + 0.5, v - 0.5], [u + 0.5, v + 0.5], [u - 0.5, v + 0.5]]
    )
    kept = []
    for i in range(4):
        a, b = square[i], square[(i + 1) % 4]
        fa, fb = a @ normal - offset, b @ normal - offset
        if fa >= 0:
            kept.append(a)
        if (fa >= 0) != (fb >= 0):
            kept.append(a + (b - a) * fa / (fa - fb))
    if len(kept) < 3:
        return 0.0
    x, y = np.array(kept).T
    return float(0.5 * abs(x @ np.roll(y, 1) - y @ np.roll(x, 1)))


@given(
    s=st.integers(2, 32),
    angle=st.floats(0.0, 2 * math.pi),
    phase=st.floats(0.0, 1.0),
)
@settings(max_examples=25, deadline=None)
def test_a_straight_edge_covers_each_pixel_by_its_exact_area(
    s: int, angle: float, phase: float
) -> None:
    """A straight edge at any angle and sub-pixel position is rendered by its exact area.

    Per pixel within 1.25 / s of the exact area; along 12 px, within 0.4 / s px of its place.

    Measured (150 edges each): per pixel up to 0.94 / s (s = 4), offset up to 0.26 / s; the
    old diagonal patterns (s = 12, 18, 30) were off by 0.3..0.5 per pixel, 0.05..0.09 px.
    """
    from vplan_cli.core.rendering import _coverage

    w, side = 12, 1000.0
    c, sn = math.cos(angle), math.sin(angle)
    e1, e2 = np.array([c, sn]), np.array([-sn, c])
    corner = np.array([w / 2, w / 2]) + phase * e1 - side / 2 * e2  # the edge x = 0
    H = np.array([[side * c, -side * sn, corner[0]], [side * sn, side * c, corner[1]], [0, 0, 1.0]])
    alpha, _ = _coverage(TagView(id=0, pattern=np.zeros((1, 1)), H=H, depth=1.0), 0, 0, w, w, s)
    exact = np.array(
        [[_half_pixel_area(u, v, e1, corner @ e1) for u in range(w)] for v in range(w)]
    )
    assert np.abs(alpha - exact).max() <= 1.25 / s
    assert abs(alpha.sum() - exact.sum()) / w <= 0.4 / s


def test_edges_along_the_sample_lattice_are_rendered_where_they_are() -> None:
    """A square whose sides run along the 8x8 n-rooks pattern's short lattice vector (5, 3).

    With the same pattern in every pixel its area was off by up to 0.075 px per unit of the
    side length (the edges rendered that far out); the per-pixel shifts remove it.
    """
    from vplan_cli.core.rendering import _coverage

    angle, side = math.atan2(3.0, 5.0), 60.0
    rng = np.random.default_rng(0)
    for _ in range(10):
        c, s = math.cos(angle) * side, math.sin(angle) * side
        t = np.array([40.0, 20.0]) + rng.uniform(0.0, 1.0, 2)
        H = np.array([[c, -s, t[0]], [s, c, t[1]], [0.0, 0.0, 1.0]])
        view = TagView(id=0, pattern=np.zeros((1, 1)), H=H, depth=1.0)
        alpha, _ = _coverage(view, 0, 0, 120, 120, 8)
        # the mean outward offset of the two sides along the lattice vector (px)
        assert abs(alpha.sum() - side * side) / (2 * side) < 0.01


def test_pixel_shifts_are_uniform_fixed_per_pixel_and_independent_of_the_window() -> None:
    u, v = np.meshgrid(np.arange(300), np.arange(200))
    su, sv = pixel_shifts(u, v)
    assert np.all((su >= 0) & (su < 1))
    assert np.all((sv >= 0) & (sv < 1))
    assert abs(su.mean() - 0.5) < 0.01
    assert abs(su.std() - math.sqrt(1 / 12)) < 0.01
    assert abs(np.corrcoef(su.ravel(), sv.ravel())[0, 1]) < 0.02
    assert abs(np.corrcoef(su[:, 1:].ravel(), su[:, :-1].ravel())[0, 1]) < 0.02
    part = pixel_shifts(u[50:60, 70:90], v[50:60, 70:90])
    assert np.array_equal(part[0], su[50:60, 70:90])
    assert np.array_equal(part[1], sv[50:60, 70:90])


@pytest.mark.parametrize("angle_deg", [0.0, 17.0, 45.0])
def test_rendered_dark_area_equals_the_projected_black_area(angle_deg: float) -> None:
    """Fronto-parallel tag on white: sum of darkness = black cells x cell area in px^2."""
    K = np.array([[1000.0, 0.0, 160.3], [0.0, 1000.0, 120.7], [0.0, 0.0, 1.0]])
    size, distance = 0.05, 0.5
    tag = TagModel(id=11, eTt=tag_frame(np.zeros(3), [0, 0, 1], [0, 1, 0]), size_m=size)
    bTe = transform(Rotation.from_rotvec([0, 0, math.radians(angle_deg)]).as_matrix(), np.zeros(3))
    views = tag_views(K, _camera_looking_down(distance), bTe, [tag])
    image = render_tags(320, 240, views, background_grey=255, supersample=8)
    cell_px = 1000.0 * size / 8 / distance
    black_cells = int(np.sum(tag_pattern(11) == 0))
    darkness = float(np.sum(255.0 - image) / 255.0)
    assert darkness == pytest.approx(black_cells * cell_px**2, rel=2e-3)


def test_sensor_noise_and_blur_have_the_asked_statistics() -> None:
    flat = np.full((400, 400), 100.0)
    noisy = sensor_image(flat, noise_grey=4.0, rng=np.random.default_rng(3)).astype(float)
    assert noisy.mean() == pytest.approx(100.0, abs=0.05)
    assert noisy.std() == pytest.approx(4.0, rel=0.03)  # quantisation adds 1/12 grey^2
    step = np.zeros((50, 200))
    step[:, 100:] = 200.0
    blurred = sensor_image(step, blur_px=3.0).astype(float)
    row = blurred[25]
    # a Gaussian-blurred step: 50 % at the edge, 84 % one sigma beyond
    assert row[99:101].mean() == pytest.approx(100.0, abs=2.0)
    assert np.interp(99.5 + 3.0, np.arange(200), row) == pytest.approx(200 * 0.8413, abs=1.5)
    assert sensor_image(np.full((4, 4), 300.0)).max() == 255


def test_tags_behind_or_facing_away_are_refused() -> None:
    tag = TagModel(id=0, eTt=tag_frame(np.zeros(3), [0, 0, 1], [0, 1, 0]), size_m=0.05)
    flipped = transform(Rotation.from_rotvec([math.pi, 0, 0]).as_matrix(), np.zeros(3))
    with pytest.raises(DegenerateGeometryError, match="faces away"):
        tag_views(SKEWED_K, _camera_looking_down(), flipped, [tag])
    with pytest.raises(DegenerateGeometryError, match="behind"):
        tag_views(SKEWED_K, _camera_looking_down(), transform(np.eye(3), [0, 0, 2.0]), [tag])


def test_visibility_problems_name_tags_outside_or_overlapping() -> None:
    K = np.array([[1000.0, 0.0, 160.0], [0.0, 1000.0, 120.0], [0.0, 0.0, 1.0]])
    frame = tag_frame(np.zeros(3), [0, 0, 1], [0, 1, 0])
    tags = [
        TagModel(id=0, eTt=frame, size_m=0.02),
        TagModel(id=1, eTt=transform(np.eye(3), [0.01, 0, 0]) @ frame, size_m=0.02),
        TagModel(id=2, eTt=transform(np.eye(3), [0.2, 0, 0]) @ frame, size_m=0.02),
    ]
    views = tag_views(K, _camera_looking_down(1.0), np.eye(4), tags)
    problems = visibility_problems(320, 240, views)
    assert "tags 0 and 1 overlap" in problems
    assert "tag 2 is not wholly inside the 320x240 image" in problems
    assert not any("tags 0 and 2" in p or "tags 1 and 2" in p for p in problems)
    assert visibility_problems(320, 240, views[:1]) == []


def test_robot_reaches_learning_poses_and_refuses_unreachable_ones() -> None:
    import roboticstoolbox as rtb
    from spatialmath import SE3

    puma = rtb.models.DH.Puma560()
    puma.base = SE3(0, 0, -0.6718)
    q0 = np.array([0.35, 0.45, -0.3, 0.4, 0.9, -0.3])
    T0 = np.asarray(puma.fkine(q0).A)
    up = T0 @ transform(np.eye(3), [0.05, 0.1, 0.08])
    turned = T0 @ transform(Rotation.from_rotvec([0, 0, 0.4]).as_matrix(), np.zeros(3))
    limits = np.tile([-math.pi, math.pi], (6, 1))
    joints = robot_through_poses(q0, {"initial": T0, "translated": up, "rotated": turned}, limits)
    for role, T in {"translated": up, "rotated": turned}.items():
        assert np.allclose(puma.fkine(joints[role]).A, T, atol=1e-9)
    # a pure rotation about the flange axis moves the last joint alone
    assert np.allclose(joints["rotated"][:5], q0[:5], atol=1e-9)
    assert joints["rotated"][5] - q0[5] == pytest.approx(0.4)
    far = T0 @ transform(np.eye(3), [0, 0, 2.0])
    with pytest.raises(InputError, match="'translated' is out of reach"):
        robot_through_poses(q0, {"initial": T0, "translated": far}, limits)
    with pytest.raises(InputError, match="q_initial puts the end-effector"):
        robot_through_poses(q0, {"initial": up}, limits)
    tight = limits.copy()
    tight[5] = [-0.31, -0.29]
    with pytest.raises(InputError, match="within the joint limits"):
        robot_through_poses(q0, {"initial": T0, "rotated": turned}, tight)


@given(
    seed=st.integers(0, 2**32 - 1),
    size=st.floats(0.02, 0.6),
    k1=st.sampled_from([None, -0.3, 0.1]),
)
@settings(max_examples=6, deadline=None)
def test_render_equals_sampling_every_pixel(seed: int, size: float, k1: float | None) -> None:
    """Sampling only the pixels that meet more than one cell changes no pixel.

    Random tags, large ones overlapping and leaving the image, with and without a lens:
    the image equals the reference that samples every pixel of every tag's box (up to the
    floating-point rounding of the front-to-back compositing).
    """
    rng = np.random.default_rng(seed)
    K = np.array([[300.0, 20.0, 80.0], [0.0, 290.0, 60.0], [0.0, 0.0, 1.0]])
    lens = None if k1 is None else Lens(K, "plumb_bob", np.array([k1, 0.0, 0.0, 0.0, 0.0]))
    tags = [
        TagModel(
            id=k,
            eTt=tag_frame(
                rng.uniform(-0.15, 0.15, 3) * [1, 1, 0.3],
                [*rng.uniform(-0.4, 0.4, 2), 1.0],
                [*rng.uniform(-1, 1, 2), 0.0],
            ),
            size_m=size,
        )
        for k in range(4)
    ]
    views = tag_views(K, _camera_looking_down(0.8), np.eye(4), tags)
    fast = render_tags(160, 120, views, 90.0, 4, lens)
    slow = sampled_everywhere(160, 120, views, 90.0, 4, lens)
    assert np.abs(fast - slow).max() < 1e-9
