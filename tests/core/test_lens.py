"""The lens models of core/lens.py: OpenCV's conventions, round trips, Jacobians."""

from __future__ import annotations

from typing import get_args

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vplan_cli.core.lens import DistortionModel, Lens, pinhole
from vplan_cli.errors import DegenerateGeometryError, InputError


def _K(f: float, skew: float = 0.0) -> np.ndarray:
    return np.array([[f, skew, 640.0], [0.0, 0.9 * f, 480.0], [0.0, 0.0, 1.0]])


@st.composite
def lenses(draw: st.DrawFn, skew: bool = True) -> Lens:
    """Random lenses of every model in the ranges of real webcams and wide lenses."""
    model: DistortionModel = draw(st.sampled_from(get_args(DistortionModel)))
    f = draw(st.floats(300, 1500))
    K = _K(f, draw(st.floats(-80, 80)) if skew else 0.0)
    if model == "plumb_bob":
        D = [
            draw(st.floats(-0.4, 0.1)),
            draw(st.floats(-0.05, 0.05)),
            draw(st.floats(-2e-3, 2e-3)),
            draw(st.floats(-2e-3, 2e-3)),
            draw(st.floats(-0.01, 0.01)),
        ]
    elif model == "rational_polynomial":
        D = [draw(st.floats(-0.4, 0.4)), draw(st.floats(-0.05, 0.05)), 1e-3, -1e-3, 0.0]
        D += [draw(st.floats(0.0, 0.3)), draw(st.floats(-0.02, 0.02)), 0.0]
    else:
        D = [draw(st.floats(-0.1, 0.1)) for _ in range(2)] + [0.0, draw(st.floats(-0.01, 0.01))]
    return Lens(K, model, np.array(D))


def _inside(lens: Lens, n: int, rng: np.random.Generator, fraction: float = 0.8) -> np.ndarray:
    """Ideal pixels whose normalised radius is within ``fraction`` of min(0.8, valid radius)."""
    r_max = min(0.8, fraction * lens.valid_radius)
    r = r_max * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    return lens.to_pixels(np.column_stack([r * np.cos(a), r * np.sin(a)]))


@settings(max_examples=40, deadline=None)
@given(lens=lenses(), seed=st.integers(0, 2**31))
def test_round_trip_within_a_micropixel(lens: Lens, seed: int) -> None:
    uv = _inside(lens, 50, np.random.default_rng(seed))
    real = lens.distort(uv)
    assert np.abs(lens.undistort(real) - uv).max() < 1e-6
    assert np.abs(lens.distort(lens.undistort(real)) - real).max() < 1e-6


@settings(max_examples=30, deadline=None)
@given(lens=lenses(), seed=st.integers(0, 2**31))
def test_jacobian_matches_finite_differences(lens: Lens, seed: int) -> None:
    uv = _inside(lens, 20, np.random.default_rng(seed))
    J = lens.pixel_jacobian(uv)
    h = 1e-4
    for c in range(2):
        e = np.zeros(2)
        e[c] = h
        fd = (lens.distort(uv + e) - lens.distort(uv - e)) / (2 * h)
        assert np.abs(J[:, :, c] - fd).max() < 1e-6


def test_jacobian_at_the_centre_of_a_fisheye() -> None:
    lens = Lens(_K(500.0), "equidistant", np.array([0.05, -0.01, 0.0, 0.0]))
    uv = lens.to_pixels(np.array([[0.0, 0.0], [1e-9, 0.0]]))
    assert np.allclose(lens.pixel_jacobian(uv), np.eye(2), atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(lens=lenses(skew=False), seed=st.integers(0, 2**31))
def test_matches_opencv_without_skew(lens: Lens, seed: int) -> None:
    cv2 = pytest.importorskip("cv2")
    x = lens.normalise(_inside(lens, 30, np.random.default_rng(seed)))
    X = np.column_stack([x, np.ones(len(x))]).reshape(-1, 1, 3)
    if lens.model == "equidistant":
        cv = cv2.fisheye.projectPoints(X, np.zeros(3), np.zeros(3), lens.K, lens.D.reshape(1, 4))[
            0
        ].reshape(-1, 2)
    else:
        D = lens.coefficients()
        cv = cv2.projectPoints(X, np.zeros(3), np.zeros(3), lens.K, np.array(D))[0].reshape(-1, 2)
    ours = lens.to_pixels(lens.distort_normalised(x))
    assert np.abs(ours - cv).max() < 1e-6
    # OpenCV's pixels undistort back to the ideal ones (its own undistortImagePoints stops
    # at a fixed iteration count: up to 0.2 px off at k1 = -0.25, r = 0.8)
    assert np.abs(lens.undistort(cv) - lens.to_pixels(x)).max() < 1e-6


def test_skew_is_not_ignored() -> None:
    """With skew, normalising by K⁻¹ matters: a skewed K moves the distorted pixel."""
    D = np.array([-0.3, 0.05, 0.0, 0.0, 0.0])
    skewed, plain = Lens(_K(800.0, 100.0), "plumb_bob", D), Lens(_K(800.0), "plumb_bob", D)
    x = np.array([[0.4, -0.3]])
    uv = skewed.to_pixels(x)
    assert np.allclose(skewed.normalise(uv), x, atol=1e-15)
    expected = skewed.to_pixels(skewed.distort_normalised(x))
    assert np.abs(skewed.distort(uv) - expected).max() < 1e-9
    assert np.abs(plain.distort(plain.to_pixels(x)) - skewed.distort(uv)).max() > 10


def test_valid_radius_of_barrel_distortion() -> None:
    # r (1 - 0.4 r²) increases up to r = 1/sqrt(1.2)
    lens = Lens(_K(800.0), "plumb_bob", np.array([-0.4, 0, 0, 0, 0]))
    assert lens.valid_radius == pytest.approx(1 / np.sqrt(1.2), abs=1e-3)
    assert pinhole(_K(800.0)).valid_radius == np.inf
    far = lens.to_pixels(np.array([[0.6, 0.0]]))  # distorted radius 0.6 < 0.6086: fine
    assert np.abs(lens.distort(lens.undistort(far)) - far).max() < 1e-6
    beyond = lens.to_pixels(np.array([[0.62, 0.0]]))  # beyond the fold's image
    with pytest.raises(DegenerateGeometryError, match="valid region"):
        lens.undistort(beyond)


def test_bad_coefficients() -> None:
    with pytest.raises(InputError, match="at most 4"):
        Lens(_K(800.0), "equidistant", np.array([0.1, 0, 0, 0, 0.2]))
    # zero padding (some drivers publish 8 plumb_bob terms) is dropped
    assert Lens(_K(800.0), "plumb_bob", np.r_[-0.2, np.zeros(7)]).coefficients() == [
        -0.2,
        0.0,
        0.0,
        0.0,
        0.0,
    ]
    with pytest.raises(InputError, match="unknown"):
        Lens(_K(800.0), "fisheye", np.zeros(4))  # type: ignore[arg-type]  # not a model, on purpose
