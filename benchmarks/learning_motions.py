"""How the paper scene's results depend on the chosen learning motions (the paper gives none).

For a range of learning translations (centroid centre) and rotations (origin centre), adds
Gaussian pixel noise, reconstructs with the linear method, plans 10 points, and reports how
often the reconstruction succeeds and how far the planned waypoints are from the nearest
rigid motion (pose fit with the true K and model; median over seeds of the plan's median).
Run: .venv/bin/python benchmarks/learning_motions.py [--seeds 20]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.scenes import fit_pose
from vplan_cli.core.planning import plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import Center, reconstruct
from vplan_cli.core.simulation import (
    LearningMotions,
    as_point_maps,
    learning_poses,
    simulate_images,
)
from vplan_cli.errors import VplanError
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene

SCENE = read_model(Path(__file__).resolve().parents[1] / "data" / "scenes" / "paper.json", Scene)


def trial(motions: LearningMotions, center: Center, sigma: float, seeds: int) -> str:
    K, bTc, model = np.asarray(SCENE.camera.K), SCENE.camera.pose.matrix(), SCENE.model_points()
    poses = learning_poses(SCENE.initial_pose.matrix(), SCENE.desired_pose.matrix(), motions)
    residuals = []
    for seed in range(seeds):
        uv = simulate_images(K, bTc, poses, model, sigma, np.random.default_rng(seed))
        try:
            plan = plan_reconstruction(
                reconstruct(as_point_maps(SCENE.feature_ids(), uv), center), sigmas_for(10)
            )
        except VplanError:
            continue
        residuals.append(np.median([fit_pose(K, model, p[:, :2]).rms_px for p in plan[1:-1]]))
    ok = f"{len(residuals)}/{seeds}"
    return f"{ok:>6} {np.median(residuals):>8.2f}" if residuals else f"{ok:>6} {'-':>8}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    args = parser.parse_args()
    sigmas = (0.05, 0.1, 0.5)
    head = "".join(f"  σ={s:<4} ok  med px" for s in sigmas)
    print("learning translation along (1, 1, 1)/√3, centroid centre (no rotation used)")
    print(f"{'translation':<14}{head}")
    for metres in (0.05, 0.1, 0.17, 0.3, 0.5):
        m = LearningMotions(translation=np.full(3, metres / np.sqrt(3)), rotation=np.zeros(3))
        print(
            f"{metres:<14.2f}" + "".join(f"  {trial(m, 'centroid', s, args.seeds)}" for s in sigmas)
        )
    print("\nlearning rotations about z and x (both), 17 cm translation, origin centre")
    print(f"{'rotation deg':<14}{head}")
    for degrees in (5, 10, 20, 30, 45):
        r = np.radians(degrees)
        m = LearningMotions(
            translation=np.full(3, 0.1), rotation=np.array([0, 0, r]), rotation2=np.array([r, 0, 0])
        )
        print(f"{degrees:<14}" + "".join(f"  {trial(m, 'origin', s, args.seeds)}" for s in sigmas))


if __name__ == "__main__":
    main()
