"""The image Jacobian of eq. (35)–(44) against finite differences, and its fast form."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vplan_cli.core.geometry import invert, project, rotation_angle, skew
from vplan_cli.core.jacobian import (
    POSE_ERROR_AXIS,
    FeatureJacobian,
    feature_jacobian_literal,
    image_jacobian,
    interaction_rows,
    perturbed_intrinsics,
    perturbed_pose,
    twist_transform,
)
from vplan_cli.core.kinematics import puma560
from vplan_cli.core.simulation import features_in_camera
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene

SCENE = read_model(Path(__file__).resolve().parents[2] / "data" / "scenes" / "paper.json", Scene)
K = np.asarray(SCENE.camera.K, dtype=float)
bTc = SCENE.camera.pose.matrix()
POINTS = SCENE.model_points()
ROBOT = puma560()
Q_DESIRED = np.array(
    [1.891, 2.686, -0.754, 1.453, -1.401, -0.869]
)  # ikine 'lun' (docs/pitfalls.md)

intrinsics = st.tuples(
    st.floats(300, 1500),
    st.floats(300, 1500),
    st.floats(-200, 200),
    st.floats(-500, 1000),
    st.floats(-500, 1000),
).map(lambda p: np.array([[p[0], p[2], p[3]], [0.0, p[1], p[4]], [0.0, 0.0, 1.0]]))
rotations = st.integers(0, 2**32 - 1).map(lambda s: Rotation.random(random_state=s).as_matrix())
vectors = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array)


def pixels(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return project(K, features_in_camera(bTc, ROBOT.fkine(q), POINTS))


def chain(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(fast J, central finite differences of the projected forward kinematics)."""
    uv, z = pixels(q)
    T = ROBOT.fkine(q)
    J = FeatureJacobian.from_pose(K, bTc)(uv, z, ROBOT.jacob0(q), T)
    h = 1e-6
    J_fd = np.empty_like(J)
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        J_fd[:, j] = (pixels(q + d)[0].ravel() - pixels(q - d)[0].ravel()) / (2 * h)
    return J, J_fd


def relative_error(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.linalg.norm(A - B) / np.linalg.norm(B))


def test_whole_chain_against_finite_differences_at_the_paper_poses() -> None:
    for q in (ROBOT.qr, Q_DESIRED):
        J, J_fd = chain(q)
        assert relative_error(J, J_fd) <= 1e-6


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6).map(np.array), st.floats(0, 1))
def test_whole_chain_against_finite_differences(offset: np.ndarray, s: float) -> None:
    q = (1 - s) * ROBOT.qr + s * Q_DESIRED + offset
    cX = features_in_camera(bTc, ROBOT.fkine(q), POINTS)
    assume(bool(np.all(cX[:, 2] > 0.2)))
    J, J_fd = chain(q)
    assert relative_error(J, J_fd) <= 1e-6


@settings(max_examples=60, deadline=None)
@given(intrinsics, rotations, vectors, st.integers(1, 12), st.integers(0, 2**32 - 1))
def test_fast_form_equals_the_literal_product(
    K_hat: np.ndarray, R: np.ndarray, t: np.ndarray, N: int, seed: int
) -> None:
    """Also with depths unrelated to the pixels: the estimated Jacobian of eq. (46)."""
    rng = np.random.default_rng(seed)
    cTb = np.eye(4)
    cTb[:3, :3], cTb[:3, 3] = R, 3 * t
    uv = rng.uniform(-1000, 1000, (N, 2))
    z = rng.uniform(0.2, 5.0, N)
    J0 = rng.normal(size=(6, 6))
    bTe = np.eye(4)
    bTe[:3, :3], bTe[:3, 3] = Rotation.random(random_state=seed).as_matrix(), rng.normal(size=3)
    fast = FeatureJacobian(K_hat, cTb)
    literal = feature_jacobian_literal(K_hat, cTb, uv, z, J0, bTe[:3, 3])
    np.testing.assert_allclose(
        fast(uv, z, J0, bTe), literal, rtol=1e-9, atol=1e-9 * np.abs(literal).max()
    )
    assert fast(uv, z, J0, bTe).shape == (2 * N, 6)


def camera_motion_fd(K_: np.ndarray, X: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """d/dt of the pixels of camera-frame points moving as ``V + Ω × X`` (eq. 33)."""
    h = 1e-6

    def moved(s: float) -> np.ndarray:
        return project(K_, X + s * (twist[:3] + np.cross(twist[3:], X)))[0].ravel()

    return np.asarray((moved(h) - moved(-h)) / (2 * h))


@settings(max_examples=40, deadline=None)
@given(intrinsics, st.integers(0, 2**32 - 1))
def test_image_jacobian_maps_the_camera_twist(K_: np.ndarray, seed: int) -> None:
    rng = np.random.default_rng(seed)
    X = rng.uniform([-1, -1, 1], [1, 1, 4], (5, 3))
    twist = rng.normal(size=6)
    uv, z = project(K_, X)
    np.testing.assert_allclose(
        image_jacobian(K_, uv, z) @ twist, camera_motion_fd(K_, X, twist), rtol=1e-6, atol=1e-4
    )


def test_the_papers_printed_v_rows_are_a_typo() -> None:
    """The printed ``J_img,v`` repeats ``k1``: its v rows miss the true motion (docs/pitfalls.md)."""
    rng = np.random.default_rng(3)
    X = rng.uniform([-1, -1, 1], [1, 1, 4], (4, 3))
    twist = rng.normal(size=6)
    uv, z = project(K, X)
    fd = camera_motion_fd(K, X, twist)
    printed = image_jacobian(K, uv, z)
    rows = interaction_rows(K, uv)
    m = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(K).T
    for i in range(len(uv)):
        a = K[0] - uv[i, 1] * K[2]  # k1ᵀ - v k3ᵀ, as printed
        printed[2 * i + 1] = np.concatenate([a / z[i], -a @ skew(m[i])])
        assert np.allclose(rows[2 * i + 1], K[1] - uv[i, 1] * K[2])
    v_err = np.abs(printed @ twist - fd)[1::2]
    assert v_err.max() > 1.0
    np.testing.assert_allclose(image_jacobian(K, uv, z) @ twist, fd, rtol=1e-6, atol=1e-4)


@settings(max_examples=40, deadline=None)
@given(rotations, vectors, vectors, vectors, vectors)
def test_twist_transform_eq36(
    R: np.ndarray, t: np.ndarray, V_b: np.ndarray, W_b: np.ndarray, X_b: np.ndarray
) -> None:
    """A body point at ``X_b`` moving as ``V_b + Ω_b × X_b`` seen from the camera."""
    cTb = np.eye(4)
    cTb[:3, :3], cTb[:3, 3] = R, t
    cV = twist_transform(cTb) @ np.concatenate([V_b, W_b])
    X_c = R @ X_b + t
    np.testing.assert_allclose(
        cV[:3] + np.cross(cV[3:], X_c), R @ (V_b + np.cross(W_b, X_b)), atol=1e-12
    )


def test_perturbations() -> None:
    np.testing.assert_array_equal(perturbed_intrinsics(K, 0.0), K)
    Kh = perturbed_intrinsics(K, 0.3)
    np.testing.assert_allclose(np.diag(Kh)[:2], 1.3 * np.diag(K)[:2])
    np.testing.assert_allclose(Kh[:2, 2], 0.7 * K[:2, 2])
    assert Kh[1, 0] == 0
    assert list(Kh[2]) == [0, 0, 1]
    T = perturbed_pose(bTc, np.radians(10.0), 0.2)
    assert abs(rotation_angle(T[:3, :3].T @ bTc[:3, :3]) - np.radians(10.0)) < 1e-12
    np.testing.assert_allclose(T[:3, 3] - bTc[:3, 3], 0.2 * POSE_ERROR_AXIS, atol=1e-15)
    np.testing.assert_allclose(invert(perturbed_pose(bTc, 0.0, 0.0)), invert(bTc), atol=1e-15)


def test_eq36_needs_the_base_origin_twist_not_jacob0() -> None:
    """``jacob0`` gives the end-effector origin velocity, eq. (36) wants the base origin.

    Eq. (36) transforms the twist at the base origin. Fed straight in, the chain is far off
    (``spatial_jacobian`` fixes it).
    """
    for q in (ROBOT.qr, Q_DESIRED):
        uv, z = pixels(q)
        naive = image_jacobian(K, uv, z) @ twist_transform(invert(bTc)) @ ROBOT.jacob0(q)
        J, J_fd = chain(q)
        assert relative_error(naive, J_fd) > 0.5
        assert relative_error(J, J_fd) <= 1e-6
