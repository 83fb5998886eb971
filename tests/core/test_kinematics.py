"""The PUMA560 of the paper's §4 through roboticstoolbox's C-backed ETS kinematics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vplan_cli.core.kinematics import PEDESTAL_M, manipulator, puma560
from vplan_cli.errors import InputError
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene

PAPER = Path(__file__).resolve().parents[2] / "data" / "scenes" / "paper.json"
ROBOT = puma560()
joints = st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6).map(np.array)


def test_ready_pose_is_the_papers_bT0() -> None:
    T = ROBOT.fkine(ROBOT.qr)
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-12)
    # bT0 of §4 (printed to 4 decimals) and the scene's initial pose (exact)
    np.testing.assert_allclose(T[:3, 3], [0.0203, -0.15, 0.8636], atol=1e-4)
    scene = read_model(PAPER, Scene)
    assert scene.robot is not None
    np.testing.assert_allclose(
        ROBOT.fkine(np.array(scene.robot.q_initial)), scene.initial_pose.matrix(), atol=1e-12
    )


def test_pedestal_is_d1() -> None:
    with_pedestal = puma560(remove_pedestal=False)
    q = np.array([0.3, 1.0, -0.5, 0.2, 0.4, -0.1])
    np.testing.assert_allclose(
        with_pedestal.fkine(q)[:3, 3] - ROBOT.fkine(q)[:3, 3], [0, 0, PEDESTAL_M], atol=1e-12
    )


@settings(max_examples=30, deadline=None)
@given(joints)
def test_fast_calls_equal_the_public_ets_methods(q: np.ndarray) -> None:
    np.testing.assert_allclose(ROBOT.fkine(q), ROBOT.ets.eval(q), atol=1e-13)
    np.testing.assert_allclose(ROBOT.jacob0(q), ROBOT.ets.jacob0(q), atol=1e-13)


@settings(max_examples=20, deadline=None)
@given(joints)
def test_jacob0_is_the_end_effector_origin_velocity(q: np.ndarray) -> None:
    """Rows [v; ω] of eq. (38): finite differences of the origin and of the orientation."""
    J = ROBOT.jacob0(q)
    h = 1e-6
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        Tp, Tm = ROBOT.fkine(q + d), ROBOT.fkine(q - d)
        v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        w = Rotation.from_matrix(Tp[:3, :3] @ Tm[:3, :3].T).as_rotvec() / (2 * h)
        np.testing.assert_allclose(J[:3, j], v, atol=1e-7)
        np.testing.assert_allclose(J[3:, j], w, atol=1e-7)


def test_ready_pose_is_a_wrist_singularity() -> None:
    s = np.linalg.svd(ROBOT.jacob0(ROBOT.qr), compute_uv=False)
    assert s[-1] < 1e-12 * s[0]
    assert s[-2] > 1e-3


def test_unknown_model() -> None:
    with pytest.raises(InputError, match="unknown robot model 'ur5'"):
        manipulator("ur5")
