"""Speed of reconstruct + plan on the paper scene (8 points, 80 waypoints), and of the commands.

Run: .venv/bin/python benchmarks/bench_plan.py   (or `make bench`)
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

import numpy as np

from vplan_cli.core.planning import plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import reconstruct
from vplan_cli.core.simulation import as_point_maps, learning_poses, simulate_images
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene, learning_motions

REPO = Path(__file__).resolve().parents[1]
SCENE = REPO / "data" / "scenes" / "paper.json"


def best_of(fn: object, number: int = 200, repeat: int = 7) -> float:
    """Best mean time per call (s) over ``repeat`` runs of ``number`` calls."""
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number  # type: ignore[arg-type]


def main() -> None:
    scene = read_model(SCENE, Scene)
    poses = learning_poses(
        scene.initial_pose.matrix(), scene.desired_pose.matrix(), learning_motions(scene)
    )
    uv = simulate_images(
        np.asarray(scene.camera.K), scene.camera.pose.matrix(), poses, scene.model_points()
    )
    images = as_point_maps(scene.feature_ids(), uv)
    sigmas = sigmas_for(80)

    print("in-process, paper scene, 8 features, 80 intermediate points (82 steps)")
    print(f"{'centre':<10}{'reconstruct':>14}{'plan':>12}{'total':>12}")
    for center in ("centroid", "origin", "paper"):
        rec = reconstruct(images, center)  # type: ignore[arg-type]
        t_rec = best_of(lambda c=center: reconstruct(images, c))  # type: ignore[misc]
        t_plan = best_of(lambda r=rec: plan_reconstruction(r, sigmas))  # type: ignore[misc]
        print(
            f"{center:<10}{t_rec * 1e3:>11.3f} ms{t_plan * 1e3:>9.3f} ms{(t_rec + t_plan) * 1e3:>9.3f} ms"
        )

    vplan = [sys.executable, "-m", "vplan_cli"]
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        commands = {
            "simulate": [*vplan, "simulate", str(SCENE), "--out", str(d)],
            "reconstruct": [
                *vplan,
                "reconstruct",
                str(d / "features.json"),
                "--out",
                str(d / "params.json"),
            ],
            "plan": [
                *vplan,
                "plan",
                str(d / "params.json"),
                "--points",
                "80",
                "--out",
                str(d / "t.csv"),
            ],
        }
        print("\nwall time of each command (best of 5, includes interpreter start-up)")
        for name, cmd in commands.items():
            subprocess.run(cmd, check=True, capture_output=True)
            t = min(
                timeit.repeat(
                    lambda c=cmd: subprocess.run(c, check=True, capture_output=True),
                    number=1,
                    repeat=5,
                )
            )  # type: ignore[misc]
            print(f"{name:<12}{t * 1e3:>8.0f} ms")
        t = min(
            timeit.repeat(
                lambda: subprocess.run([sys.executable, "-c", "pass"], check=True),
                number=1,
                repeat=5,
            )
        )
        print(f"{'(python -c pass)':<12}{t * 1e3:>8.0f} ms")


if __name__ == "__main__":
    main()
