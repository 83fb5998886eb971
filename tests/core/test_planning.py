"""The geodesic of eq. (28) against scipy's Schur–Padé fractional power, and the plan's edges."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import fractional_matrix_power

from tests.scenes import rotvec_strategy
from vplan_cli.core import planning
from vplan_cli.core.geometry import rotation_matrix
from vplan_cli.core.planning import projective_rotation_path, sigmas_for
from vplan_cli.errors import DegenerateGeometryError


def _similar_to_rotation(rotvec: np.ndarray, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    return np.asarray(M @ rotation_matrix(rotvec) @ np.linalg.inv(M))


@settings(max_examples=25, deadline=None)
@given(rotvec=rotvec_strategy(0.5, 170), seed=st.integers(0, 2**31))
def test_geodesic_equals_scipy_fractional_power(rotvec: np.ndarray, seed: int) -> None:
    G = _similar_to_rotation(rotvec, seed)
    sigmas = np.linspace(0, 1, 5)
    path = projective_rotation_path(G, sigmas)
    for s, Gs in zip(sigmas, path, strict=True):
        np.testing.assert_allclose(Gs, np.real(fractional_matrix_power(G, s)), atol=1e-9)
    np.testing.assert_allclose(path[0], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(path[-1], G, atol=1e-9)
    half = projective_rotation_path(G, np.array([0.5]))[0]
    np.testing.assert_allclose(half @ half, G, atol=1e-9)


def test_ill_conditioned_eigenvectors_fall_back_to_scipy(monkeypatch: pytest.MonkeyPatch) -> None:
    G = _similar_to_rotation(np.array([0.0, 0.3, 0.4]), 1)
    sigmas = np.linspace(0, 1, 5)
    fast = projective_rotation_path(G, sigmas)
    monkeypatch.setattr(planning, "EIG_COND_MAX", 0.0)
    slow = projective_rotation_path(G, sigmas)
    np.testing.assert_allclose(fast, slow, atol=1e-10)


def test_half_turn_has_no_unique_geodesic() -> None:
    G = _similar_to_rotation(np.array([np.pi, 0.0, 0.0]), 2)
    with pytest.raises(DegenerateGeometryError, match="180 deg"):
        planning.plan_image_trajectory(
            G, np.zeros(3), np.zeros(3), np.ones((6, 2)), np.ones(6), sigmas_for(3)
        )


def test_sigmas_of_the_contract() -> None:
    np.testing.assert_allclose(sigmas_for(0), [0, 1])
    np.testing.assert_allclose(sigmas_for(3), [0, 0.25, 0.5, 0.75, 1])
