"""The nearest rigid motion of a known model: recovered exactly, and a true minimum."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from vplan_cli.core.rigidity import distance_from_rigid_motion, fit_rigid_motions

SETTINGS = settings(max_examples=15, deadline=None)


def _scene(seed: int, n: int, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Random skewed K, a non-coplanar model, B random poses in front of the camera."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(400, 2000)
    K = np.array(
        [
            [f, rng.uniform(-100, 100), rng.uniform(200, 1000)],
            [0, f * rng.uniform(0.8, 1.2), rng.uniform(200, 800)],
            [0, 0, 1],
        ]
    )
    model = rng.uniform(-0.1, 0.1, (n, 3)) + rng.uniform(-0.05, 0.05, 3)
    R = Rotation.random(b, random_state=seed).as_matrix()
    t = np.c_[rng.uniform(-0.3, 0.3, (b, 2)), rng.uniform(0.8, 3.0, b)]
    return K, model, R, t


def _project(K: np.ndarray, model: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    w = (np.einsum("bij,nj->bni", R, model) + t[:, None]) @ K.T
    return np.asarray(w[..., :2] / w[..., 2:])


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(6, 12))
def test_exact_images_give_their_pose_and_zero_residual(seed: int, n: int) -> None:
    K, model, R, t = _scene(seed, n, 5)
    fit = fit_rigid_motions(K, model, _project(K, model, R, t))
    assert fit.rms_px.max() < 1e-8
    np.testing.assert_allclose(fit.cTe[:, :3, :3], R, atol=1e-8)
    np.testing.assert_allclose(fit.cTe[:, :3, 3], t, atol=1e-8)


def _path(seed: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """B poses along a random geodesic, as the waypoints of a plan are."""
    _, _, R, t = _scene(seed, 6, 2)
    s = np.linspace(0, 1, b)
    delta = Rotation.from_matrix(R[0].T @ R[1]).as_rotvec()
    Rs = R[0] @ Rotation.from_rotvec(s[:, None] * delta).as_matrix()
    return Rs, t[0] + s[:, None] * (t[1] - t[0])


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), relative=st.floats(1e-4, 0.02))
def test_noisy_waypoints_reach_their_least_squares_minimum(seed: int, relative: float) -> None:
    """Noisy images along a path: the fit is no worse than the true poses.

    Noise up to 2 % of the image's span; scipy's LM started from the fit finds nothing
    better.
    """
    K, model, _, _ = _scene(seed, 8, 1)
    R, t = _path(seed, 12)
    exact = _project(K, model, R, t)
    sigma = relative * float(np.ptp(exact, axis=1).max(axis=-1).min())
    uv = exact + np.random.default_rng(seed).normal(0, sigma, (12, 8, 2))
    fit = fit_rigid_motions(K, model, uv)
    truth = np.sqrt(np.mean(np.sum((_project(K, model, R, t) - uv) ** 2, axis=-1), axis=1))
    assert np.all(fit.rms_px <= truth + 1e-9)
    for b in range(0, 12, 3):

        def residual(p: np.ndarray, b: int = b) -> np.ndarray:
            Rm = Rotation.from_rotvec(p[:3]).as_matrix()
            return np.asarray(_project(K, model, Rm[None], p[None, 3:])[0] - uv[b]).ravel()

        start = np.r_[Rotation.from_matrix(fit.cTe[b, :3, :3]).as_rotvec(), fit.cTe[b, :3, 3]]
        sol = least_squares(residual, start, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        best = np.sqrt(np.mean(np.sum(sol.fun.reshape(-1, 2) ** 2, axis=1)))
        assert fit.rms_px[b] <= best * (1 + 1e-7) + 1e-12


def test_distance_is_max_and_rms_over_images() -> None:
    K, model, R, t = _scene(3, 8, 6)
    uv = _project(K, model, R, t)
    uv[2] += np.random.default_rng(0).normal(0, 1.0, uv[2].shape)  # one image off-rigid
    per_image = fit_rigid_motions(K, model, uv).rms_px
    worst, rms = distance_from_rigid_motion(K, model, uv)
    assert worst == per_image[2] > 0.1
    assert rms == np.sqrt(np.mean(per_image**2))
    assert np.all(np.delete(per_image, 2) < 1e-8)
