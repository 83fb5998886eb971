"""Noise: how far from a rigid motion are the plans, and does the servo still converge?

Part 1 (reconstruction; `--part plan`): for the paper scene as shipped, the paper scene
with a 20 cm learning translation and a 20 deg learning rotation about a random axis (a new
draw per seed, no second rotation), and the workcell scene, over many seeds: Gaussian
noise of sigma px on every learning image, reconstruct with the default centre (linear
§2.1–2.3, and `refine=True`), plan 30 points, and fit at every waypoint a pose with the
TRUE K and model (vplan_cli.core.rigidity.fit_rigid_motions: a calibrated DLT, then a
batched Levenberg–Marquardt on pixel residuals with the skewed K). Reported per (scene, sigma, method): refusals, and the
median and p90 over all waypoints of the RMS residual of that fit (0 = exactly rigid),
plus the refinement's time per call and its evaluations.

Part 2 (servo; `--part servo`): `simulate --noise` -> `reconstruct --refine` ->
`plan --points 30` -> `servo` with default settings through the library
(vplan_cli.pipeline), for the workcell at sigma 0.3/0.5/1.0 and the paper scene at
0.1/0.3: converged runs and the final position error against 1.5 x the irreducible
error (that of the pose fitted with the true model to the noisy desired image) + 0.5 mm.

Writes a Markdown table to stdout and, with --plot FILE, a plot of part 1.

Run: .venv/bin/python benchmarks/bench_noise.py [--seeds 25] [--part plan servo] [--plot F]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: threads only contend

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.scenes import TrueScene, paper_20_20, scene_from_file
from vplan_cli.core.planning import plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import reconstruct
from vplan_cli.core.refinement import refined_reconstruction
from vplan_cli.core.rigidity import fit_rigid_motions
from vplan_cli.errors import VplanError

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "data" / "scenes" / "paper.json"
WORKCELL = ROOT / "data" / "scenes" / "workcell.json"
POINTS = 30


SCENES: dict[str, Callable[[np.random.Generator], TrueScene]] = {
    "paper": lambda rng: scene_from_file(PAPER),
    "paper 20cm/20deg": paper_20_20,
    "workcell": lambda rng: scene_from_file(WORKCELL),
}


# --------------------------------------------------------------------------- the runs


@dataclass
class Tally:
    """Pooled results of one (scene, sigma, method)."""

    runs: int = 0
    refusals: int = 0
    residuals: list[np.ndarray] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)
    evaluations: list[int] = field(default_factory=list)

    def stats(self) -> tuple[float, float]:
        if not self.residuals:
            return float("nan"), float("nan")
        res = np.concatenate(self.residuals)
        return float(np.median(res)), float(np.percentile(res, 90))


def noisy(truth: TrueScene, sigma: float, rng: np.random.Generator) -> dict:
    ids = np.arange(1, len(truth.model) + 1)
    return {
        role: {
            int(i): (float(u), float(v))
            for i, (u, v) in zip(ids, uv + rng.normal(0, sigma, uv.shape), strict=True)
        }
        for role, uv in truth.images.items()
    }


def run_plans(name: str, sigma: float, seeds: int) -> dict[str, Tally]:
    tallies = {"linear": Tally(), "refined": Tally()}
    sigmas = sigmas_for(POINTS)
    for seed in range(seeds):
        rng = np.random.default_rng(1000 + seed)
        truth = SCENES[name](rng)
        images = noisy(truth, sigma, rng)
        for method, tally in tallies.items():
            tally.runs += 1
            try:
                start = time.perf_counter()
                if method == "linear":
                    rec = reconstruct(images, "centroid")
                else:
                    rec, report = refined_reconstruction(images, "centroid")
                    tally.seconds.append(time.perf_counter() - start)
                    tally.evaluations.append(report.evaluations)
                uv = plan_reconstruction(rec, sigmas)[..., :2]
            except VplanError as err:
                tally.refusals += 1
                if method == "refined":
                    print(f"  {name} sigma {sigma} seed {seed}: refused: {err}", file=sys.stderr)
                continue
            tally.residuals.append(fit_rigid_motions(truth.K, truth.model, uv).rms_px)
    return tallies


def part_plan(seeds: int, sigmas: list[float], plot: Path | None) -> None:
    print(f"\n### Plans under noise ({seeds} seeds, {POINTS} points, centroid centre)\n")
    print(
        "Distance of the planned waypoints from a rigid motion of the true model (pose "
        "fitted with the true K), px: refusals, median / p90.\n"
    )
    print(
        "| scene | σ px | linear: refused | median | p90 | refined: refused | median | p90 "
        "| s/call | evaluations |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    results: dict[tuple[str, float, str], tuple[float, float, int]] = {}
    for name in SCENES:
        for sigma in sigmas:
            t = run_plans(name, sigma, seeds)
            lin, ref = t["linear"], t["refined"]
            (lm, lp), (rm, rp) = lin.stats(), ref.stats()
            results[name, sigma, "linear"] = (lm, lp, lin.refusals)
            results[name, sigma, "refined"] = (rm, rp, ref.refusals)
            print(
                f"| {name} | {sigma:g} | {lin.refusals}/{lin.runs} | {lm:.3g} | {lp:.3g} | "
                f"{ref.refusals}/{ref.runs} | {rm:.3g} | {rp:.3g} | "
                f"{np.median(ref.seconds) if ref.seconds else float('nan'):.2f} | "
                f"{int(np.median(ref.evaluations)) if ref.evaluations else 0} |",
                flush=True,
            )
    if plot is not None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(SCENES), figsize=(4 * len(SCENES), 3.4), sharey=True)
        for ax, name in zip(axes, SCENES, strict=True):
            for method, colour in (("linear", "tab:red"), ("refined", "tab:blue")):
                p90 = [results[name, s, method][1] for s in sigmas]
                med = [results[name, s, method][0] for s in sigmas]
                ax.plot(sigmas, p90, "-o", color=colour, label=f"{method} p90")
                ax.plot(sigmas, med, "--", color=colour, label=f"{method} median")
                for s, y in zip(sigmas, p90, strict=True):
                    refused = results[name, s, method][2]
                    if refused and np.isfinite(y):
                        ax.annotate(f"{refused}", (s, y), fontsize=7, color=colour)
            ax.set_title(name)
            ax.set_xlabel("pixel noise σ (px)")
            ax.set_yscale("log")
            ax.grid(True, alpha=0.3)
        axes[0].set_ylabel("waypoint distance from a rigid motion (px)")
        axes[0].legend(fontsize=7)
        fig.suptitle(f"{seeds} seeds, {POINTS} points; numbers: refusals", fontsize=9)
        fig.tight_layout()
        fig.savefig(plot, dpi=120)
        print(f"\nwrote {plot}")


def part_servo(seeds: int) -> None:
    from vplan_cli.io.files import read_model
    from vplan_cli.io.scene import Scene
    from vplan_cli.pipeline import plan, servo, simulate
    from vplan_cli.pipeline import reconstruct as stage_reconstruct

    print(f"\n### Servo from noisy learned images ({seeds} seeds, {POINTS} points, defaults)\n")
    print(
        "| scene | σ px | converged | position error mm: median / max | irreducible mm: "
        "median | runs within 1.5 x irreducible + 0.5 mm |"
    )
    print("|---|---|---|---|---|---|")
    for path, noise_levels in ((WORKCELL, (0.3, 0.5, 1.0)), (PAPER, (0.1, 0.3))):
        scene = read_model(path, Scene)
        truth = scene_from_file(path)
        bTc = scene.camera.pose.matrix()
        goal = scene.desired_pose.matrix()[:3, 3]
        for sigma in noise_levels:
            converged, errors, floors, within = 0, [], [], 0
            for seed in range(seeds):
                features = simulate(scene, sigma, seed, render=False).features
                try:
                    params = stage_reconstruct(features, "centroid", refine=True)
                    result = servo(plan(params, POINTS), scene, warn=lambda _w: None)
                except VplanError as err:
                    print(f"  seed {seed}: refused: {err}", file=sys.stderr)
                    continue
                s = result.summary
                converged += s.converged
                desired = np.array(
                    [features.images.desired.as_dict()[int(i)] for i in scene.feature_ids()]
                )
                cTe = fit_rigid_motions(truth.K, truth.model, desired[None]).cTe[0]
                floor = float(np.linalg.norm((bTc @ cTe)[:3, 3] - goal))
                error = s.final_position_error_m
                errors.append(error * 1e3)
                floors.append(floor * 1e3)
                within += bool(s.converged and error <= 1.5 * floor + 0.5e-3)
            print(
                f"| {path.stem} | {sigma:g} | {converged}/{seeds} | "
                f"{np.median(errors):.3g} / {np.max(errors):.3g} | {np.median(floors):.3g} | "
                f"{within}/{seeds} |",
                flush=True,
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=25)
    parser.add_argument("--servo-seeds", type=int, default=5)
    parser.add_argument("--sigmas", type=float, nargs="+", default=[0.1, 0.25, 0.5, 1.0])
    parser.add_argument("--part", nargs="+", default=["plan", "servo"], choices=["plan", "servo"])
    parser.add_argument("--plot", type=Path, default=None)
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    args = parser.parse_args()
    print("Timings are under whatever load the machine has; compare ratios, not seconds.")
    for name in list(SCENES):
        if name not in args.scenes:
            del SCENES[name]
    if "plan" in args.part:
        part_plan(args.seeds, args.sigmas, args.plot)
    if "servo" in args.part:
        part_servo(args.servo_seeds)


if __name__ == "__main__":
    main()
