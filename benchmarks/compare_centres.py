"""How each --center moves the end-effector on the paper scene (and why centroid is the default).

For every centre, plans 60 points, fits the pose of each waypoint with the TRUE K and model
(noise-free: the fit is exact), and reports the end-effector origin's path length against the
straight line, its largest detour from that line, and the features' image excursion.
Run: .venv/bin/python benchmarks/compare_centres.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.scenes import fit_pose
from vplan_cli import pipeline
from vplan_cli.core.reconstruction import CENTERS
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene

SCENE = Path(__file__).resolve().parents[1] / "data" / "scenes" / "paper.json"


def main() -> None:
    scene = read_model(SCENE, Scene)
    K, bTc = np.asarray(scene.camera.K), scene.camera.pose.matrix()
    poses = pipeline.learning_poses_of(scene)
    features = pipeline.simulate(scene).features
    model = scene.model_points()
    print(
        f"paper scene, 60 points; straight-line distance of the end-effector origin "
        f"{np.linalg.norm(poses['desired'][:3, 3] - poses['initial'][:3, 3]):.3f} m"
    )
    print(
        f"{'centre':<10}{'EE path m':>10}{'max detour m':>14}{'image u range px':>20}{'image v range px':>20}"
    )
    for center in CENTERS:
        planned = pipeline.plan(pipeline.reconstruct(features, center), 60).uv
        origins = np.array([(bTc @ fit_pose(K, model, p).cTe)[:3, 3] for p in planned])
        a, b = origins[0], origins[-1]
        d = (b - a) / np.linalg.norm(b - a)
        rel = origins - a
        detour = np.linalg.norm(rel - np.outer(rel @ d, d), axis=1).max()
        length = np.linalg.norm(np.diff(origins, axis=0), axis=1).sum()
        u, v = planned[..., 0], planned[..., 1]
        print(
            f"{center:<10}{length:>10.3f}{detour:>14.3f}{f'[{u.min():.0f}, {u.max():.0f}]':>20}{f'[{v.min():.0f}, {v.max():.0f}]':>20}"
        )


if __name__ == "__main__":
    main()
