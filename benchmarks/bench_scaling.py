"""Scaling of ``reconstruct`` in the number of features N (issue 9: it must be linear).

For N random non-coplanar features (a 0.4 m box 1.5 m from a 1000 px camera with skew; a
10 cm learning translation, two 30 deg learning rotations, a rigid desired motion;
noise-free, or with ``--noise`` px), times the linear reconstruction (default centre
``origin`` so that every system of eq. 21-24 runs) and, with ``--refine``, the refined one,
and records their peak memory (tracemalloc: numpy's allocations) and the accuracy
(largest error of the recovered initial depths against the truth, relative).

Timings on a shared machine are noisy: compare the ratios between successive N (linear
cost: time x N/N_prev).

The refinement is linear in N too (issue 9: Levenberg–Marquardt and the uncertainty on the
per-feature block structure, core/schur.py); it also records the evaluations.

Run: .venv/bin/python benchmarks/bench_scaling.py [--sizes 100 300 1000 3000 10000]
     [--refine-sizes 100 300 1000 3000 10000] [--noise 0.0] [--center origin]
"""

from __future__ import annotations

import argparse
import sys
import time
import tracemalloc
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TypeVar

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vplan_cli.core.geometry import transform
from vplan_cli.core.reconstruction import Center, reconstruct
from vplan_cli.core.refinement import refined_reconstruction
from vplan_cli.core.simulation import (
    LearningMotions,
    as_point_maps,
    learning_poses,
    simulate_images,
)

T = TypeVar("T")


def scene(
    n: int, noise: float, seed: int = 0
) -> tuple[dict[str, dict[int, tuple[float, float]]], np.ndarray]:
    """The learning images of ``n`` random features, and their true initial depths."""
    rng = np.random.default_rng(seed)
    K = np.array([[1000.0, 5.0, 640.0], [0.0, 1010.0, 512.0], [0.0, 0.0, 1.0]])
    model = rng.uniform(-0.2, 0.2, (n, 3))
    cT0 = transform(Rotation.from_rotvec([0.4, -0.3, 0.2]).as_matrix(), np.array([0.0, 0.0, 1.5]))
    cT1 = cT0 @ transform(
        Rotation.from_rotvec([0.3, -0.5, 0.4]).as_matrix(), np.array([0.1, -0.1, 0.1])
    )
    motions = LearningMotions(
        translation=np.array([0.1, 0.05, -0.05]),
        rotation=np.radians([0.0, 0.0, 30.0]),
        rotation2=np.radians([30.0, 0.0, 0.0]),
    )
    images = simulate_images(K, np.eye(4), learning_poses(cT0, cT1, motions), model)
    images = {r: uv + rng.normal(0.0, noise, uv.shape) for r, uv in images.items()}
    depths = (model @ cT0[:3, :3].T + cT0[:3, 3])[:, 2]
    return as_point_maps(np.arange(n), images), depths


def measured(fn: Callable[[], T]) -> tuple[T, float, float]:
    """``fn()``, its wall time (s) and its peak traced memory (MB)."""
    tracemalloc.start()
    start = time.perf_counter()
    out = fn()
    elapsed = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    return out, elapsed, peak


def depth_error(z: np.ndarray, truth: np.ndarray) -> float:
    """Largest relative error of depths known up to scale."""
    z = z * (truth @ z) / (z @ z)
    return float(np.max(np.abs(z - truth) / truth))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[100, 300, 1000, 3000, 10000])
    parser.add_argument(
        "--refine-sizes", type=int, nargs="*", default=[100, 300, 1000, 3000, 10000]
    )
    parser.add_argument("--noise", type=float, default=0.0)
    parser.add_argument("--center", default="origin", choices=[c.value for c in Center])
    args = parser.parse_args()
    print("| N | method | time (s) | peak memory (MB) | max depth error (relative) |")
    print("|---|---|---|---|---|")
    for n in sorted(set(args.sizes) | set(args.refine_sizes)):
        images, truth = scene(n, args.noise)
        if n in args.sizes:
            rec, t, mem = measured(partial(reconstruct, images, Center(args.center)))
            err = depth_error(rec.initial_depths, truth)
            print(f"| {n} | linear | {t:.3g} | {mem:.3g} | {err:.2g} |", flush=True)
        if n in args.refine_sizes:
            (ref, report), t, mem = measured(
                partial(refined_reconstruction, images, Center(args.center))
            )
            err = depth_error(ref.initial_depths, truth)
            print(
                f"| {n} | refined ({report.evaluations} evaluations) | {t:.3g} | {mem:.3g} "
                f"| {err:.2g} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
