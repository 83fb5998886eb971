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
from vplan_cli import pipeline
from vplan_cli.core.reconstruction import Center
from vplan_cli.errors import VplanError
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import AxisAngle, Learning, Scene

SCENE = read_model(Path(__file__).resolve().parents[1] / "data" / "scenes" / "paper.json", Scene)


def trial(learning: Learning, center: Center, sigma: float, seeds: int) -> str:
    scene = SCENE.model_copy(update={"learning": learning})
    K, model = np.asarray(scene.camera.K), scene.model_points()
    residuals = []
    for seed in range(seeds):
        try:
            features = pipeline.simulate(scene, sigma, seed).features
            plan = pipeline.plan(pipeline.reconstruct(features, center), 10).uv
        except VplanError:
            continue
        residuals.append(np.median([fit_pose(K, model, p).rms_px for p in plan[1:-1]]))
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
        m = Learning(
            translation=[metres / np.sqrt(3)] * 3, rotation=AxisAngle(axis=[0, 0, 1], angle_deg=0)
        )
        print(
            f"{metres:<14.2f}"
            + "".join(f"  {trial(m, Center.centroid, s, args.seeds)}" for s in sigmas)
        )
    print("\nlearning rotations about z and x (both), 17 cm translation, origin centre")
    print(f"{'rotation deg':<14}{head}")
    for degrees in (5, 10, 20, 30, 45):
        m = Learning(
            translation=[0.1, 0.1, 0.1],
            rotation=AxisAngle(axis=[0, 0, 1], angle_deg=degrees),
            rotation2=AxisAngle(axis=[1, 0, 0], angle_deg=degrees),
        )
        print(
            f"{degrees:<14}"
            + "".join(f"  {trial(m, Center.origin, s, args.seeds)}" for s in sigmas)
        )


if __name__ == "__main__":
    main()
