"""Random scenes whose default plan may leave the image, and an independent brute force.

The brute force knows the true K, poses and model (the planner does not): a grid of
centres rigidly attached to the end-effector, each with synchronous, rotate-first and
translate-first timing, every waypoint a true rigid pose projected with K. It answers
"does a simple search find an in-view plan?", the premise of issue 12's goal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from tests.scenes import TrueScene
from vplan_cli.core.geometry import transform
from vplan_cli.core.simulation import LearningMotions, learning_poses, simulate_images

WIDTH, HEIGHT = 1280, 1024

TIMINGS: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "synchronous": ((0.0, 1.0), (0.0, 1.0)),
    "rotate-first": ((0.0, 0.5), (0.5, 1.0)),
    "translate-first": ((0.5, 1.0), (0.0, 0.5)),
}


@dataclass(frozen=True)
class InViewScene:
    """A true scene with the image size its ends are inside."""

    scene: TrueScene
    width: int = WIDTH
    height: int = HEIGHT


def _inside(uv: np.ndarray, z: np.ndarray, width: int, height: int) -> bool:
    return bool(
        np.all(z > 0)
        and np.all(uv[..., 0] >= 0)
        and np.all(uv[..., 0] <= width - 1)
        and np.all(uv[..., 1] >= 0)
        and np.all(uv[..., 1] <= height - 1)
    )


def random_inview_scene(rng: np.random.Generator, noise_px: float = 0.0) -> InViewScene | None:
    """A 1280x1024 camera, 6–12 points of a 15–40 cm fixture 0.5–1.4 m away, both ends in view.

    The ends are placed anywhere in the image (often near its edges) and the desired
    rotation is up to 150 deg, so that the default plan often swings features out.
    Returns None when the draw is rejected (an end outside the image, a learning image
    behind the camera).
    """
    f = rng.uniform(600, 1400)
    K = np.array([[f, 0.0, WIDTH / 2 - 0.5], [0.0, f, HEIGHT / 2 - 0.5], [0.0, 0.0, 1.0]])
    n = int(rng.integers(6, 13))
    size = rng.uniform(0.15, 0.4)
    model = rng.uniform(-size / 2, size / 2, (n, 3))
    spread = np.linalg.svd(model - model.mean(0), compute_uv=False)
    if spread[-1] < 0.2 * spread[0]:
        return None

    def pose(R: np.ndarray) -> np.ndarray:
        z = rng.uniform(0.5, 1.4)
        u, v = rng.uniform(0, WIDTH), rng.uniform(0, HEIGHT)
        centre = z * np.linalg.solve(K, [u, v, 1.0])
        return transform(R, centre - R @ model.mean(0))

    R0 = Rotation.random(random_state=rng).as_matrix()
    cT0 = pose(R0)
    angle = rng.uniform(0, np.radians(150))
    axis = rng.normal(size=3)
    R1 = R0 @ Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()
    cT1 = pose(R1)
    translation = rng.normal(size=3)
    translation *= rng.uniform(0.05, 0.15) / np.linalg.norm(translation)
    rotations = []
    for _ in range(2):
        a = rng.normal(size=3)
        rotations.append(a / np.linalg.norm(a) * np.radians(rng.uniform(20, 40)))
    motions = LearningMotions(
        translation=translation, rotation=rotations[0], rotation2=rotations[1]
    )
    poses = learning_poses(cT0, cT1, motions)
    for role, cTe in poses.items():
        X = model @ cTe[:3, :3].T + cTe[:3, 3]
        if np.any(X[:, 2] < 0.2):
            return None
        if role in ("initial", "desired"):
            w = X @ K.T
            if not _inside(w[:, :2] / w[:, 2:], w[:, 2], WIDTH, HEIGHT):
                return None
    images = simulate_images(K, np.eye(4), poses, model, noise_px, rng)
    for role in ("initial", "desired"):  # the observed (noisy) ends must be inside too
        if not _inside(images[role], np.ones(n), WIDTH, HEIGHT):
            return None
    return InViewScene(
        TrueScene(K=K, cT0=cT0, cT1=cT1, model=model, motions=motions, images=images)
    )


def true_plan_images(
    scene: TrueScene,
    centres: np.ndarray,
    timing: tuple[tuple[float, float], tuple[float, float]],
    sigmas: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Images (C, S, N, 2) and depths (C, S, N) of the true rigid plans about centres (C, 3).

    Centre ``Y`` (end-effector frame) moves on a straight line while the orientation runs
    on the geodesic from ``R0`` to ``R1``, each on its own profile of σ.
    """

    def ramp(interval: tuple[float, float]) -> np.ndarray:
        return np.clip((sigmas - interval[0]) / (interval[1] - interval[0]), 0.0, 1.0)

    alpha, beta = ramp(timing[0]), ramp(timing[1])
    R0, R1 = scene.cT0[:3, :3], scene.cT1[:3, :3]
    rotvec = Rotation.from_matrix(R0.T @ R1).as_rotvec()
    Rs = R0 @ Rotation.from_rotvec(alpha[:, None] * rotvec).as_matrix()  # (S, 3, 3)
    p0 = centres @ R0.T + scene.cT0[:3, 3]
    p1 = centres @ R1.T + scene.cT1[:3, 3]
    pc = p0[:, None] + beta[None, :, None] * (p1 - p0)[:, None]  # (C, S, 3)
    # X = R (Y_model - Y_c) + p_c
    rel = scene.model[None, :, :] - centres[:, None, :]  # (C, N, 3)
    X = np.einsum("sjk,cnk->csnj", Rs, rel) + pc[:, :, None, :]
    w = X @ scene.K.T
    return w[..., :2] / w[..., 2:], w[..., 2]


def centre_grid(scene: TrueScene, half_width_m: float = 0.5, per_axis: int = 5) -> np.ndarray:
    """A cube of centres around the model's centroid, in the end-effector frame."""
    axis = np.linspace(-half_width_m, half_width_m, per_axis)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    return np.asarray(scene.model.mean(0) + grid)


def brute_force_in_view(
    scene: InViewScene,
    sigmas: np.ndarray,
    centres: np.ndarray | None = None,
    margin: float = 0.0,
) -> bool:
    """Whether any grid centre with any of the three timings keeps every feature in view.

    ``margin``: stay this many px inside the image (so that rounding cannot decide it).
    """
    grid = centre_grid(scene.scene) if centres is None else centres
    for timing in TIMINGS.values():
        uv, z = true_plan_images(scene.scene, grid, timing, sigmas)
        ok = (
            (z > 0).all(axis=(1, 2))
            & (uv[..., 0] >= margin).all(axis=(1, 2))
            & (uv[..., 0] <= scene.width - 1 - margin).all(axis=(1, 2))
            & (uv[..., 1] >= margin).all(axis=(1, 2))
            & (uv[..., 1] <= scene.height - 1 - margin).all(axis=(1, 2))
        )
        if ok.any():
            return True
    return False


def default_leaves(scene: InViewScene, planned: np.ndarray) -> bool:
    """Whether a planned (S, N, >=2) trajectory leaves the image or goes behind the camera."""
    depth = planned[..., 2] if planned.shape[-1] > 2 else np.ones(planned.shape[:2])
    return not _inside(planned[..., :2], depth, scene.width, scene.height)


def tight_view(scene: TrueScene, pad_px: float) -> InViewScene:
    """The scene seen by a camera cropped to the ends' bounding box plus ``pad_px``.

    Shifting the principal point shifts every image (a valid camera), so the crop is a
    scene whose ends are just inside the image and whose default plan often leaves it.
    """
    ends = np.vstack([scene.images["initial"], scene.images["desired"]])
    lo, hi = ends.min(axis=0) - pad_px, ends.max(axis=0) + pad_px
    shift = np.eye(3)
    shift[:2, 2] = -lo
    images = {r: uv - lo for r, uv in scene.images.items()}
    width, height = (int(np.ceil(x)) + 1 for x in hi - lo)
    moved = TrueScene(
        K=shift @ scene.K,
        cT0=scene.cT0,
        cT1=scene.cT1,
        model=scene.model,
        motions=scene.motions,
        images=images,
    )
    return InViewScene(moved, width, height)
