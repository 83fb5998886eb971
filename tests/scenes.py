"""Random ground-truth scenes and an independent pose fit, for the property tests.

The camera frame is the world frame here (``bTc = I``): the reconstruction never sees it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from vplan_cli.core.geometry import invert, transform
from vplan_cli.core.rigidity import fit_rigid_motions
from vplan_cli.core.simulation import (
    LearningMotions,
    as_point_maps,
    learning_poses,
    simulate_images,
)
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene, learning_motions


@dataclass(frozen=True)
class TrueScene:
    """Everything the reconstruction should recover, with the images it is given."""

    K: np.ndarray
    cT0: np.ndarray
    cT1: np.ndarray
    model: np.ndarray
    motions: LearningMotions
    images: dict[str, np.ndarray]

    @property
    def ids(self) -> np.ndarray:
        return np.arange(10, 10 + len(self.model))

    def image_dicts(
        self, roles: tuple[str, ...] | None = None
    ) -> dict[str, dict[int, tuple[float, float]]]:
        roles = roles or tuple(self.images)
        return as_point_maps(self.ids, {r: self.images[r] for r in roles})

    def camera_points(self, cTe: np.ndarray) -> np.ndarray:
        return np.asarray(self.model @ cTe[:3, :3].T + cTe[:3, 3])

    @property
    def motion(self) -> np.ndarray:
        """``0T1``: the desired motion in the initial end-effector frame."""
        return np.asarray(invert(self.cT0) @ self.cT1)


def _unit(v: np.ndarray) -> np.ndarray:
    return np.asarray(v / np.linalg.norm(v))


def rotvec_strategy(min_deg: float, max_deg: float) -> st.SearchStrategy[np.ndarray]:
    """A rotation vector with a uniform random axis and an angle in the range."""
    axis = (
        st.tuples(*[st.floats(-1, 1)] * 3).map(np.array).filter(lambda a: np.linalg.norm(a) > 0.2)
    )
    angle = st.floats(np.radians(min_deg), np.radians(max_deg))
    return st.builds(lambda a, t: _unit(a) * t, axis, angle)


@st.composite
def true_scenes(
    draw: st.DrawFn, with_rotation2: bool = True, max_desired_deg: float = 150.0
) -> TrueScene:
    """Random intrinsics (with skew), camera pose, 6–12 non-coplanar points, motions."""
    f = draw(st.floats(400, 2000))
    K = np.array(
        [
            [f, draw(st.floats(-150, 150)), draw(st.floats(200, 1200))],
            [0, f * draw(st.floats(0.8, 1.25)), draw(st.floats(200, 1000))],
            [0, 0, 1],
        ]
    )
    n = draw(st.integers(6, 12))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    model = rng.uniform(-0.1, 0.1, (n, 3)) + rng.uniform(-0.05, 0.05, 3)
    spread = np.linalg.svd(model - model.mean(0), compute_uv=False)
    assume(spread[-1] > 0.1 * spread[0])
    R0 = Rotation.from_rotvec(draw(rotvec_strategy(0, 180))).as_matrix()
    t0 = np.array(
        [draw(st.floats(-0.3, 0.3)), draw(st.floats(-0.3, 0.3)), draw(st.floats(1.0, 3.0))]
    )
    cT0 = transform(R0, t0)
    r1 = draw(rotvec_strategy(0, max_desired_deg))
    t1 = _unit(rng.normal(size=3)) * draw(st.floats(0.0, 0.4))
    cT1 = cT0 @ transform(Rotation.from_rotvec(r1).as_matrix(), t1)
    translation = _unit(rng.normal(size=3)) * draw(st.floats(0.05, 0.3))
    rot = draw(rotvec_strategy(10, 60))
    rot2 = None
    if with_rotation2:
        rot2 = draw(rotvec_strategy(10, 60))
        cos = abs(float(_unit(rot) @ _unit(rot2)))
        assume(cos < np.cos(np.radians(30)))
    motions = LearningMotions(translation=translation, rotation=rot, rotation2=rot2)
    poses = learning_poses(cT0, cT1, motions)
    for cTe in poses.values():
        z = (model @ cTe[:3, :3].T + cTe[:3, 3])[:, 2]
        assume(bool(np.all(z > 0.3)))
    images = simulate_images(K, np.eye(4), poses, model)
    return TrueScene(K=K, cT0=cT0, cT1=cT1, model=model, motions=motions, images=images)


@dataclass(frozen=True)
class PoseFit:
    """A pose fitted to one image with the true K and model points."""

    cTe: np.ndarray
    rms_px: float


def fit_pose(K: np.ndarray, model: np.ndarray, uv: np.ndarray) -> PoseFit:
    """The nearest rigid motion of the true model to one image (pixel residuals, skew included).

    ``vplan_cli.core.rigidity`` (tested against scipy in tests/core/test_rigidity.py): it is
    independent of the reconstruction and planning code under test, and of OpenCV.
    """
    fit = fit_rigid_motions(K, model, np.asarray(uv, dtype=float)[None])
    return PoseFit(cTe=fit.cTe[0], rms_px=float(fit.rms_px[0]))


def rotation_angle_between(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Geodesic angle of ``Ra^T Rb`` (rad)."""
    return float(np.linalg.norm(Rotation.from_matrix(Ra.T @ Rb).as_rotvec()))


CUBE = 0.1 * np.array(
    [[1, 0, 0], [1, 1, 0], [1, 1, 1], [0, 1, 1], [0, 1, 0], [0, 0, 0], [0, 0, 1], [1, 0, 1]], float
)


def fixed_scene(
    model: np.ndarray = CUBE,
    translation: tuple[float, float, float] = (0.1, 0.05, -0.05),
    rotation: tuple[float, float, float] = (0.0, 0.0, np.radians(30)),
    rotation2: tuple[float, float, float] | None = (np.radians(30), 0.0, 0.0),
    desired_rotvec: tuple[float, float, float] = (0.3, -0.8, 0.5),
    desired_translation: tuple[float, float, float] = (0.1, -0.15, 0.1),
) -> TrueScene:
    """A realistic deterministic scene: a 1280x1024 camera 1.5 m from a 10 cm cube."""
    K = np.array([[1000.0, 20.0, 640.0], [0.0, 1010.0, 512.0], [0.0, 0.0, 1.0]])
    cT0 = transform(
        Rotation.from_rotvec([0.4, -0.3, 0.2]).as_matrix(), np.array([-0.05, 0.02, 1.5])
    )
    cT1 = cT0 @ transform(
        Rotation.from_rotvec(desired_rotvec).as_matrix(), np.asarray(desired_translation)
    )
    motions = LearningMotions(
        translation=np.asarray(translation, float),
        rotation=np.asarray(rotation, float),
        rotation2=None if rotation2 is None else np.asarray(rotation2, float),
    )
    images = simulate_images(K, np.eye(4), learning_poses(cT0, cT1, motions), model)
    return TrueScene(K=K, cT0=cT0, cT1=cT1, model=model, motions=motions, images=images)


PAPER_SCENE_FILE = Path(__file__).resolve().parents[1] / "data" / "scenes" / "paper.json"


def paper_scene() -> TrueScene:
    """The paper's scene (data/scenes/paper.json) in camera coordinates."""
    return scene_from_file(PAPER_SCENE_FILE)


def paper_20_20(rng: np.random.Generator) -> TrueScene:
    """The paper scene, 20 cm learning translation and 20 deg rotation about random axes.

    One draw of ``rng`` for both directions; no second rotation.
    """
    base = paper_scene()
    axis, direction = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 3)))
    motions = LearningMotions(translation=0.2 * direction, rotation=np.radians(20.0) * axis)
    images = simulate_images(
        base.K, np.eye(4), learning_poses(base.cT0, base.cT1, motions), base.model
    )
    return TrueScene(
        K=base.K, cT0=base.cT0, cT1=base.cT1, model=base.model, motions=motions, images=images
    )


def scene_from_file(path: Path) -> TrueScene:
    """A scene file's ground truth in camera coordinates (features in the file's order)."""
    scn = read_model(path, Scene)
    cTb = invert(scn.camera.pose.matrix())
    cT0, cT1 = cTb @ scn.initial_pose.matrix(), cTb @ scn.desired_pose.matrix()
    motions = learning_motions(scn)
    K = np.asarray(scn.camera.K, dtype=float)
    images = simulate_images(K, np.eye(4), learning_poses(cT0, cT1, motions), scn.model_points())
    return TrueScene(
        K=K, cT0=cT0, cT1=cT1, model=scn.model_points(), motions=motions, images=images
    )


def realistic_scene() -> TrueScene:
    """A realistic scene: 1280x1024 camera, 12 features spanning ~200 px, 1.3 m away."""
    rng = np.random.default_rng(5)
    corners = np.array([[x, y, z] for x in (0, 0.25) for y in (0, 0.25) for z in (0, 0.25)])
    model = np.vstack([corners + rng.uniform(-0.03, 0.03, (8, 3)), rng.uniform(0, 0.25, (4, 3))])
    K = np.array([[1000.0, 0.0, 640.0], [0.0, 1000.0, 512.0], [0.0, 0.0, 1.0]])
    cT0 = transform(Rotation.from_rotvec([0.4, -0.3, 0.2]).as_matrix(), np.array([-0.1, -0.1, 1.3]))
    cT1 = cT0 @ transform(
        Rotation.from_rotvec([0.3, -0.8, 0.5]).as_matrix(), np.array([0.1, -0.15, 0.1])
    )
    motions = LearningMotions(
        translation=np.array([0.1, 0.05, -0.05]),
        rotation=np.radians([0.0, 0.0, 30.0]),
        rotation2=np.radians([30.0, 0.0, 0.0]),
    )
    images = simulate_images(K, np.eye(4), learning_poses(cT0, cT1, motions), model)
    return TrueScene(K=K, cT0=cT0, cT1=cT1, model=model, motions=motions, images=images)


def true_centre(scene: TrueScene, center: str) -> np.ndarray:
    """The centre of the plan in the initial end-effector frame, from the ground truth."""
    if center == "centroid":
        return np.asarray(scene.model.mean(axis=0))
    if center == "origin":
        return np.zeros(3)
    # paper: kappa = 0, the point of the rotation axis line nearest the origin of pixel w-space
    cR0, ct0 = scene.cT0[:3, :3], scene.cT0[:3, 3]
    a, d = scene.K @ ct0, scene.K @ cR0 @ scene.motions.rotation
    g0 = a - (a @ d) / (d @ d) * d
    return np.asarray(cR0.T @ (np.linalg.solve(scene.K, g0) - ct0))
