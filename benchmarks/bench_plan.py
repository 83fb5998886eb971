"""Speed of reconstruct + plan on the paper scene (8 points, 80 waypoints), and of the commands.

Run: .venv/bin/python benchmarks/bench_plan.py   (or `make bench`)
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

from vplan_cli import pipeline
from vplan_cli.core.planning import plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import CENTERS, reconstruct
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene

REPO = Path(__file__).resolve().parents[1]
SCENE = REPO / "data" / "scenes" / "paper.json"


def best_of(fn: object, number: int = 200, repeat: int = 7) -> float:
    """Best mean time per call (s) over ``repeat`` runs of ``number`` calls."""
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number  # type: ignore[arg-type]


def main() -> None:
    scene = read_model(SCENE, Scene)
    features = pipeline.simulate(scene).features
    images = {role: img.as_dict() for role, img in features.roles().items()}
    sigmas = sigmas_for(80)

    print("in-process, paper scene, 8 features, 80 intermediate points (82 steps)")
    print("core: reconstruct + plan_reconstruction; API: pipeline.reconstruct + pipeline.plan")
    print("(with the file models: Features in, Params, Trajectory out)")
    print(f"{'centre':<10}{'reconstruct':>14}{'plan':>12}{'total':>12}{'API total':>12}")
    for center in CENTERS:
        rec = reconstruct(images, center)
        t_rec = best_of(lambda c=center: reconstruct(images, c))  # type: ignore[misc]
        t_plan = best_of(lambda r=rec: plan_reconstruction(r, sigmas))  # type: ignore[misc]
        t_api = best_of(
            lambda c=center: pipeline.plan(pipeline.reconstruct(features, c), 80)  # type: ignore[misc]
        )
        print(
            f"{center:<10}{t_rec * 1e3:>11.3f} ms{t_plan * 1e3:>9.3f} ms"
            f"{(t_rec + t_plan) * 1e3:>9.3f} ms{t_api * 1e3:>9.3f} ms"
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
