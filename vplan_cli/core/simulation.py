"""Analytic simulation of the learning images: the exact projections of the feature model."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vplan_cli.core.geometry import invert, project, rotation_matrix, transform
from vplan_cli.core.lens import Lens
from vplan_cli.errors import DegenerateGeometryError


@dataclass(frozen=True)
class LearningMotions:
    """The learning motions, expressed in the initial end-effector frame E0."""

    translation: np.ndarray
    rotation: np.ndarray
    rotation2: np.ndarray | None = None


def learning_poses(
    bT0: np.ndarray, bT1: np.ndarray, motions: LearningMotions
) -> dict[str, np.ndarray]:
    """End-effector poses ``bTe`` of every learning image, by role.

    ``translated`` is ``bT0 Trans(t)`` (a pure translation, §2.1), ``rotated`` is
    ``bT0 Rot(r)`` (a pure rotation about the end-effector origin, §2.2).
    """
    poses = {
        "initial": bT0,
        "translated": bT0 @ transform(np.eye(3), motions.translation),
        "rotated": bT0 @ transform(rotation_matrix(motions.rotation), np.zeros(3)),
        "desired": bT1,
    }
    if motions.rotation2 is not None:
        poses["rotated2"] = bT0 @ transform(rotation_matrix(motions.rotation2), np.zeros(3))
    return poses


def features_in_camera(bTc: np.ndarray, bTe: np.ndarray, model_points: np.ndarray) -> np.ndarray:
    """Camera-frame coordinates ``cX = cTb bTe X`` (eq. 1) of (N, 3) model points."""
    cTe = invert(bTc) @ bTe
    return np.asarray(model_points @ cTe[:3, :3].T + cTe[:3, 3])


def simulate_images(
    K: np.ndarray,
    bTc: np.ndarray,
    poses: dict[str, np.ndarray],
    model_points: np.ndarray,
    noise_px: float = 0.0,
    rng: np.random.Generator | None = None,
    lens: Lens | None = None,
) -> dict[str, np.ndarray]:
    """Pixel coordinates (N, 2) of the model points in each image, plus Gaussian noise.

    With a ``lens`` (whose ``K`` is the camera's) the pinhole pixels are distorted by it:
    the real pixels the sensor records.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    images = {}
    for role, bTe in poses.items():
        try:
            uv, _ = project(K, features_in_camera(bTc, bTe, model_points))
            if lens is not None:
                uv = distort_checked(lens, uv, "feature projections")
        except DegenerateGeometryError as err:
            msg = f"{role} image: {err.message}"
            raise DegenerateGeometryError(msg) from None
        if noise_px > 0:
            uv = uv + rng.normal(0.0, noise_px, uv.shape)
        images[role] = uv
    return images


def distort_checked(lens: Lens, uv: np.ndarray, what: str) -> np.ndarray:
    """Real pixels of ideal pixels ``uv`` (N, 2), refusing points beyond the valid radius.

    Raises:
        DegenerateGeometryError: a point lies where the lens model folds over.
    """
    lens.check_valid(lens.normalise(uv), what)
    return lens.distort(uv)


def as_point_maps(
    ids: np.ndarray, images: dict[str, np.ndarray]
) -> dict[str, dict[int, tuple[float, float]]]:
    """Per role, a map id -> (u, v): the form :func:`reconstruct` takes."""
    return {
        role: {int(i): (float(u), float(v)) for i, (u, v) in zip(ids, uv, strict=True)}
        for role, uv in images.items()
    }
