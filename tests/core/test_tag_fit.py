"""The photometric pattern fit (core/tag_fit.py) against exact renders of small blurred tags."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vplan_cli.core.detection import (
    DEFAULT_SETTINGS,
    diagonal_intersection,
    find_tags,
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
from vplan_cli.core.tag_fit import fit_tag_pattern, image_noise

K = np.array([[900.0, 0.0, 320.4], [0.0, 900.0, 239.6], [0.0, 0.0, 1.0]])
CAMERA = transform(Rotation.from_rotvec([math.pi, 0, 0]).as_matrix(), np.array([0.0, 0.0, 0.8]))


def _render(
    tag_id: int, cell_px: float, blur: float, tilt: float, phi: float, rng: np.random.Generator
) -> tuple[np.ndarray, TagView]:
    normal = Rotation.from_rotvec(
        math.radians(tilt) * np.array([math.cos(phi), math.sin(phi), 0.0])
    ).apply([0, 0, 1.0])
    centre = [rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), 0.0]
    tag = TagModel(
        id=tag_id,
        eTt=tag_frame(centre, normal, [rng.uniform(-1, 1), 1, 0]),
        size_m=cell_px * 8 * 0.8 / 900.0,
    )
    view = tag_views(K, CAMERA, np.eye(4), [tag])[0]
    return sensor_image(render_tags(640, 480, [view], 120.0), blur, 2.0, rng), view


@given(
    tag_id=st.integers(0, 586),
    cell_px=st.floats(2.0, 3.0),
    blur=st.floats(1.2, 1.8),
    tilt=st.floats(0.0, 50.0),
    phi=st.floats(0.0, 2 * math.pi),
    seed=st.integers(0, 2**16),
)
@settings(max_examples=10, deadline=None)
def test_fit_of_small_blurred_tags_is_near_the_exact_centre(
    tag_id: int, cell_px: float, blur: float, tilt: float, phi: float, seed: int
) -> None:
    """Cells 2-3 px, blur 1.2-1.8 px, 2 grey of noise, start 0.5 px off per corner coordinate.

    Measured over 150 uniform draws: median 0.012, p99 0.05, max 0.056 px, none refused
    (the edge refinement: up to 0.22 px, ``benchmarks/bench_pattern_fit.py``); at the
    range's worst corner (2 px cells, 1.8 px blur, tilted 30..50 degrees: the blur wider
    than a foreshortened cell), 40 draws: median 0.030, p90 0.088, max 0.145 px.
    """
    rng = np.random.default_rng(seed)
    grey, view = _render(tag_id, cell_px, blur, tilt, phi, rng)
    truth = apply_homography(view.H, np.array([[5.0, 5.0]]))[0]
    start = view.black_corners(1) + rng.uniform(-0.5, 0.5, (4, 2))
    fit = fit_tag_pattern(grey, start, tag_id)
    assert fit.failure is None, fit.failure
    assert np.linalg.norm(diagonal_intersection(fit.corners) - truth) < 0.2
    assert abs(fit.sigma_px - blur) < 0.25 * blur  # the model's sigma absorbs the pixel box


def test_fit_of_the_wrong_code_is_refused() -> None:
    """No silent fallback: a fit of another tag's code does not pass its checks."""
    rng = np.random.default_rng(3)
    grey, view = _render(17, 2.6, 1.4, 20.0, 1.0, rng)
    fit = fit_tag_pattern(grey, view.black_corners(1), 18)
    assert fit.failure is not None
    assert np.array_equal(fit.corners, view.black_corners(1))


def test_detection_takes_the_fit_for_heavily_blurred_small_tags() -> None:
    """Through find_tags: the fit replaces the edge refinement where the blur spans cells."""
    from dataclasses import replace

    rng = np.random.default_rng(6)
    grey, view = _render(101, 3.6, 1.7, 15.0, 6.3, rng)  # edges 0.060 px, fit 0.009 px
    truth = apply_homography(view.H, np.array([[5.0, 5.0]]))[0]
    fitted = [t for t in find_tags(grey) if t.id == 101]
    unfitted = replace(DEFAULT_SETTINGS, pattern_fit=False)
    edges = [t for t in find_tags(grey, settings=unfitted) if t.id == 101]
    assert len(fitted) == 1
    assert fitted[0].failure is None
    err_fit = np.linalg.norm(diagonal_intersection(fitted[0].corners) - truth)
    err_edges = np.linalg.norm(diagonal_intersection(edges[0].corners) - truth)
    assert err_fit < 0.03
    assert err_fit < err_edges


def test_image_noise_estimate() -> None:
    rng = np.random.default_rng(0)
    flat = 100.0 + rng.normal(0.0, 3.0, (60, 60))
    assert abs(image_noise(flat) - 3.0) < 0.3
