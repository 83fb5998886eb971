"""How far from a rigid motion are the planned image trajectories under pixel noise?

For the paper's scene (data/scenes/paper.json, ~35 px wide) and a realistic one
(1280x1024 camera, K = [[1000, 0, 640], [0, 1000, 512], [0, 0, 1]], 12 features
spanning ~200 px at 1.3 m), over many seeds: add Gaussian noise of sigma px to
the exact learning images, reconstruct (linear §2.1–2.3, and linear + ML
refinement) for each centre, plan 60 points, and at every waypoint fit a pose
with the TRUE K and model points (vplan_cli.core.rigidity: the nearest rigid
motion in pixels, skew included; the plan error of vplan sweep). Reported: the median and p90
over all waypoints of the RMS pixel residual of that fit (0 = exactly rigid),
the median end-effector position error of the fitted final pose (mm; the plan
ends on the observed desired image, so this is the noise floor, equal for both
methods) and the median over runs of the largest distance of the fitted
end-effector origin from the ideal path of the chosen centre (mm).

Run: .venv/bin/python benchmarks/bench_noise.py [--seeds 20] [--points 60]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: threads only contend

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.linalg import expm, logm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.scenes import TrueScene, paper_scene, realistic_scene, true_centre
from vplan_cli.core.geometry import invert
from vplan_cli.core.planning import plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import CENTERS, Center, reconstruct
from vplan_cli.core.refinement import refine_reconstruction, usable_images
from vplan_cli.core.rigidity import fit_rigid_motions
from vplan_cli.errors import VplanError

ROOT = Path(__file__).resolve().parents[1]


Truth = TrueScene
NAMES = {"paper": paper_scene, "realistic": realistic_scene}


# --------------------------------------------------------------------------- ground truth of a plan


def ideal_origins(truth: Truth, center: Center, sigmas: np.ndarray) -> np.ndarray:
    """(S, 3) camera-frame end-effector origins along the ideal rigid path of the centre."""
    T01 = invert(truth.cT0) @ truth.cT1
    R, t = T01[:3, :3], T01[:3, 3]
    c = true_centre(truth, center)
    L = np.real(logm(R))
    origins = []
    for s in sigmas:
        o = -expm(s * L) @ c + c + s * (R @ c + t - c)  # the image of the origin (X = 0)
        origins.append(truth.cT0[:3, :3] @ o + truth.cT0[:3, 3])
    return np.asarray(origins)


# --------------------------------------------------------------------------- pose fits


# --------------------------------------------------------------------------- the runs


@dataclass
class Tally:
    """Pooled results of one (scene, sigma, centre, method)."""

    runs: int = 0
    failures: int = 0
    residuals: list[np.ndarray] = field(default_factory=list)
    final_position_mm: list[float] = field(default_factory=list)
    path_deviation_mm: list[float] = field(default_factory=list)

    def row(self) -> str:
        if not self.residuals:
            return (
                f"{self.runs - self.failures:>3}/{self.runs:<3} {'-':>8} {'-':>8} {'-':>7} {'-':>7}"
            )
        res = np.concatenate(self.residuals)
        return (
            f"{self.runs - self.failures:>3}/{self.runs:<3} {np.median(res):8.3g} {np.percentile(res, 90):8.3g} "
            f"{np.median(self.final_position_mm):7.3g} {np.median(self.path_deviation_mm):7.3g}"
        )


def evaluate(
    truth: Truth, uv: np.ndarray, center: Center, sigmas: np.ndarray, tally: Tally
) -> None:
    fit = fit_rigid_motions(truth.K, truth.model, uv)
    origins = fit.cTe[:, :3, 3]
    tally.residuals.append(fit.rms_px)
    tally.final_position_mm.append(1e3 * float(np.linalg.norm(origins[-1] - truth.cT1[:3, 3])))
    ideal = ideal_origins(truth, center, sigmas)
    tally.path_deviation_mm.append(1e3 * float(np.linalg.norm(origins - ideal, axis=1).max()))


def run(truth: Truth, sigma: float, seeds: int, points: int) -> dict[tuple[str, str], Tally]:
    sigmas = sigmas_for(points)
    tallies = {(c, m): Tally() for c in CENTERS for m in ("linear", "refined")}
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        ids = np.arange(len(truth.model))
        images = {
            role: {
                int(i): (float(u), float(v))
                for i, (u, v) in zip(ids, uv + rng.normal(0, sigma, uv.shape), strict=True)
            }
            for role, uv in truth.images.items()
        }
        for center in CENTERS:
            lin, ref = tallies[center, "linear"], tallies[center, "refined"]
            lin.runs += 1
            try:
                rec = reconstruct(images, center)
            except VplanError:
                lin.failures += 1
                continue
            ref.runs += 1  # the refinement is tried on every linear reconstruction
            for method, tally in (("linear", lin), ("refined", ref)):
                try:
                    if method == "refined":
                        rec, _ = refine_reconstruction(rec.ids, usable_images(images, rec.ids), rec)
                    uv = plan_reconstruction(rec, sigmas)[..., :2]
                except VplanError:
                    tally.failures += 1
                    continue
                evaluate(truth, uv, center, sigmas, tally)
    return tallies


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--points", type=int, default=60)
    parser.add_argument("--sigmas", type=float, nargs="+", default=[0.1, 0.5, 1.0])
    parser.add_argument(
        "--scenes", nargs="+", default=["paper", "realistic"], choices=["paper", "realistic"]
    )
    args = parser.parse_args()
    print(
        f"{args.seeds} seeds, {args.points} points; per method: ok/runs, median and p90 over waypoints of "
        "the RMS residual (px) of a rigid pose fit with the true K and model, median final EE position "
        "error (mm), median largest EE distance from the ideal path of the centre (mm)"
    )
    header = f"{'scene':<10} {'sigma':>5} {'centre':<8} | {'linear':^43} | {'refined':^43}"
    print(header)
    print("-" * len(header))
    for name in args.scenes:
        truth = NAMES[name]()
        for sigma in args.sigmas:
            start = time.perf_counter()
            tallies = run(truth, sigma, args.seeds, args.points)
            for center in CENTERS:
                print(
                    f"{name:<10} {sigma:5.2f} {center:<8} | {tallies[center, 'linear'].row()} | "
                    f"{tallies[center, 'refined'].row()}"
                )
            print(f"  ({time.perf_counter() - start:.1f} s)", file=sys.stderr)
    print(
        "columns per method: ok/runs  median_px  p90_px  final_EE_mm  path_dev_mm; linear ok/runs: "
        "seeds where the linear reconstruction and plan succeeded (it refuses data it cannot fit); "
        "refined ok/runs: refinements that converged, of the linear reconstructions"
    )


if __name__ == "__main__":
    main()
