"""The O(N) solver of the per-point systems equals the dense SVD it replaces (eq. 18, 23, 24)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.scenes import fixed_scene
from vplan_cli.core.reconstruction import Center, reconstruct
from vplan_cli.core.separable import null_vector


def _dense(M: np.ndarray, Q: np.ndarray) -> np.ndarray:
    n, _, k = M.shape
    p = Q.shape[2]
    A = np.zeros((3 * n, k + p * n))
    for i in range(n):
        A[3 * i : 3 * i + 3, :k] = M[i]
        A[3 * i : 3 * i + 3, k + p * i : k + p * (i + 1)] = Q[i]
    return A


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(6, 40),
    shape=st.sampled_from([(12, 1), (3, 2), (5, 1)]),
    near_null=st.floats(0.0, 1e-2),
)
def test_same_vector_and_singular_values_as_the_dense_svd(
    seed: int, n: int, shape: tuple[int, int], near_null: float
) -> None:
    """Random systems, exactly or nearly rank-deficient: same minimiser, same singular values."""
    k, p = shape
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, 3, k))
    Q = rng.normal(size=(n, 3, p))
    # a near null vector: make every point's rows almost consistent with one (m, x)
    m0, x0 = rng.normal(size=k), rng.normal(size=(n, p))
    resid = np.einsum("nrk,k->nr", M, m0) + np.einsum("nrp,np->nr", Q, x0)
    M[:, :, 0] -= (resid / m0[0]) * (1 - near_null)
    A = _dense(M, Q)
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    sol = null_vector(M, Q)
    v = np.concatenate([sol.m, sol.x.ravel()])
    v *= np.sign(v @ Vt[-1])
    tol = 1e-8 * s[0]
    if s[-2] - s[-1] > 1e-6 * s[0]:  # a unique minimiser
        np.testing.assert_allclose(v, Vt[-1], atol=1e-7)
    got = sol.singular_values
    np.testing.assert_allclose(got[0], s[0], rtol=1e-10)
    small = got[1:][::-1]
    np.testing.assert_allclose(small, s[::-1][: len(small)], atol=tol)
    # every singular value below the per-point bound is reported, up to the count
    bound = np.linalg.svd(Q, compute_uv=False).min()
    expected = min(int(np.sum(s < bound * (1 - 1e-9))), 3)
    assert len(small) >= expected


def test_3000_features_linear_reconstruct() -> None:
    """A large fixture: the linear reconstruction is O(N) (was a dense 9000 × 3012 SVD)."""
    rng = np.random.default_rng(3)
    model = rng.uniform(-0.2, 0.2, (3000, 3))
    scene = fixed_scene(model=model)
    rec = reconstruct(scene.image_dicts(), Center.origin)
    z0 = (scene.model @ scene.cT0[:3, :3].T + scene.cT0[:3, 3])[:, 2]
    np.testing.assert_allclose(rec.initial_depths * z0.mean(), z0, rtol=1e-9)
    for fit in rec.fits.values():
        assert fit.residual_max_px < 1e-6
        assert fit.singular_values[-1] < 1e-10 * fit.singular_values[0]


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(6, 40), noise=st.floats(0.0, 0.05))
def test_cyclic_system_of_eq_21_as_the_dense_svd(seed: int, n: int, noise: float) -> None:
    """Eq. (21)'s ``[B(pt) -B(p0)]``: the sparse iteration gives the dense SVD's vector."""
    from vplan_cli.core.reconstruction import _cyclic_null_vector

    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 3)) + np.array([0.0, 0.0, 4.0])
    t = rng.normal(size=3) * 0.5
    p0 = X / X[:, 2:3]
    pt = (X + t) / (X + t)[:, 2:3] + np.c_[rng.normal(0, noise, (n, 2)), np.zeros(n)]

    def B(p: np.ndarray) -> np.ndarray:
        out = np.zeros((3 * n, n))
        for k in range(n):
            out[3 * k : 3 * k + 3, k] = p[k]
            out[3 * k : 3 * k + 3, (k + 1) % n] = -p[(k + 1) % n]
        return out

    _, s, Vt = np.linalg.svd(np.hstack([B(pt), -B(p0)]), full_matrices=False)
    x, got = _cyclic_null_vector(p0, pt)
    np.testing.assert_allclose(got[0], s[0], rtol=1e-8)
    np.testing.assert_allclose(got[1:], s[-2:], rtol=1e-6, atol=1e-12 * s[0])
    if s[-2] > 1.5 * s[-1]:  # a well-separated minimiser (the iteration converges)
        np.testing.assert_allclose(x * np.sign(x @ Vt[-1]), Vt[-1], atol=1e-8)
