"""Random scenes seen through real lenses, and the rigid path the lens really shows.

Skew-free K, every feature of every learning image within a normalised radius of 0.8 (the
region a plumb_bob calibration covers), features spread over much of that disc.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from vplan_cli.core.geometry import invert, transform
from vplan_cli.core.lens import DistortionModel, Lens, pinhole, radial_lens
from vplan_cli.core.simulation import LearningMotions, as_point_maps, learning_poses

MAX_RADIUS = 0.8


@dataclass(frozen=True)
class LensScene:
    """A scene, its lens and its learning images in real (distorted) pixels."""

    K: np.ndarray
    lens: Lens
    cT0: np.ndarray
    cT1: np.ndarray
    model: np.ndarray
    motions: LearningMotions
    images: dict[str, np.ndarray]
    """Real pixels, with noise when asked."""

    @property
    def ids(self) -> np.ndarray:
        return np.arange(len(self.model))

    def image_dicts(self) -> dict[str, dict[int, tuple[float, float]]]:
        return as_point_maps(self.ids, self.images)

    def rigid_path(self, sigmas: np.ndarray, lens: Lens | None = None) -> np.ndarray:
        """(S, N, 2) real pixels of the plan's target rigid motion, through ``lens``.

        The motion moves the centroid straight and turns on the geodesic (the plan's target,
        ``--center centroid``); ``lens`` defaults to the scene's.
        """
        lens = self.lens if lens is None else lens
        motion = invert(self.cT0) @ self.cT1
        R, t = motion[:3, :3], motion[:3, 3]
        c = self.model.mean(axis=0)
        phi = Rotation.from_matrix(R).as_rotvec()
        out = []
        for s in sigmas:
            Rs = Rotation.from_rotvec(s * phi).as_matrix()
            Ms = transform(Rs, c + s * (R @ c + t - c) - Rs @ c)
            X = self.model @ (self.cT0 @ Ms)[:3, :3].T + (self.cT0 @ Ms)[:3, 3]
            uv = X[:, :2] / X[:, 2:] @ self.K[:2, :2].T + self.K[:2, 2]
            out.append(lens.distort(uv))
        return np.asarray(out)


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v / np.linalg.norm(v))


def _rot(rng: np.random.Generator, deg_lo: float, deg_hi: float) -> np.ndarray:
    return np.asarray(_unit(rng.normal(size=3)) * np.radians(rng.uniform(deg_lo, deg_hi)))


def lens_scene(
    rng: np.random.Generator,
    D: np.ndarray | None = None,
    noise_px: float = 0.0,
    n_features: int = 10,
    distance: float = 1.0,
    min_span: float = 0.5,
    model: DistortionModel = "plumb_bob",
) -> LensScene:
    """A random scene through a lens ``D`` of ``model``.

    By default plumb_bob, k1 in [-0.4, 0], small k2.

    Rejection-samples poses until every feature of every image (and of the true path) lies
    in front of the camera within :data:`MAX_RADIUS` and the features span at least
    ``min_span`` of that radius. ``distance`` > 1 moves the scene (and its motions' effect)
    that many times further away: the features then cover only the middle of the image.
    """
    if D is None:
        D = np.array([rng.uniform(-0.4, 0.0), rng.uniform(-0.03, 0.03), 0.0, 0.0, 0.0])
    f = rng.uniform(500, 1200)
    K = np.array([[f, 0.0, rng.uniform(600, 680)], [0, f * rng.uniform(0.95, 1.05), 0], [0, 0, 1]])
    K[1, 2] = rng.uniform(440, 520)
    lens = Lens(K, model, np.asarray(D, dtype=float))
    for _ in range(10000):
        n = n_features
        size = rng.uniform(0.3, 0.6)
        points = rng.uniform(-size / 2, size / 2, (n, 3))
        spread = np.linalg.svd(points - points.mean(0), compute_uv=False)
        if spread[-1] < 0.15 * spread[0]:
            continue
        z0 = rng.uniform(0.8, 1.4)
        cT0 = transform(
            Rotation.from_rotvec(_rot(rng, 0, 180)).as_matrix(),
            distance * np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15), z0]),
        )
        cT1 = cT0 @ transform(
            Rotation.from_rotvec(_rot(rng, 10, 60)).as_matrix(),
            _unit(rng.normal(size=3)) * rng.uniform(0.05, 0.25),
        )
        motions = LearningMotions(
            translation=_unit(rng.normal(size=3)) * rng.uniform(0.08, 0.2),
            rotation=_rot(rng, 20, 40),
            rotation2=_rot(rng, 20, 40),
        )
        poses = learning_poses(cT0, cT1, motions)
        ok = True
        radii = []
        for cTe in poses.values():
            X = points @ cTe[:3, :3].T + cTe[:3, 3]
            if X[:, 2].min() < 0.3:
                ok = False
                break
            radii.append(np.hypot(X[:, 0] / X[:, 2], X[:, 1] / X[:, 2]))
        if not ok or max(r.max() for r in radii) > MAX_RADIUS:
            continue
        if np.ptp(np.concatenate(radii)) < min_span * MAX_RADIUS:
            continue
        scene = LensScene(K, lens, cT0, cT1, points, motions, {})
        path = scene.rigid_path(np.linspace(0, 1, 11), pinhole(K))
        x = (path - K[:2, 2]) / np.diag(K)[:2]
        if np.hypot(x[..., 0], x[..., 1]).max() > MAX_RADIUS:
            continue
        images = {}
        for role, cTe in poses.items():
            X = points @ cTe[:3, :3].T + cTe[:3, 3]
            uv = lens.distort(X[:, :2] / X[:, 2:] @ K[:2, :2].T + K[:2, 2])
            images[role] = uv + rng.normal(0.0, noise_px, uv.shape) if noise_px > 0 else uv
        return LensScene(K, lens, cT0, cT1, points, motions, images)
    msg = "no scene found"
    raise RuntimeError(msg)


def with_lens(scene: LensScene, D: np.ndarray) -> LensScene:
    """The same scene and noise-free images through another radial lens (``D = [k1, k2]``)."""
    lens = radial_lens(scene.K, np.asarray(D))
    poses = learning_poses(scene.cT0, scene.cT1, scene.motions)
    images = {}
    for role, cTe in poses.items():
        X = scene.model @ cTe[:3, :3].T + cTe[:3, 3]
        images[role] = lens.distort(X[:, :2] / X[:, 2:] @ scene.K[:2, :2].T + scene.K[:2, 2])
    return LensScene(scene.K, lens, scene.cT0, scene.cT1, scene.model, scene.motions, images)
