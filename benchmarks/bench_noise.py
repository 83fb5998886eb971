"""Noise: how far from a rigid motion are the plans, and does the servo still converge?

Part 1 (reconstruction; `--part plan`): for the paper scene as shipped, the paper scene
with a 20 cm learning translation and a 20 deg learning rotation about a random axis (a new
draw per seed, no second rotation), and the workcell scene, over many seeds: Gaussian
noise of sigma px on every learning image, reconstruct with the default centre (linear
§2.1–2.3, and `refine=True`), plan 30 points, and fit at every waypoint a pose with the
TRUE K and model (PnP on K^-1-normalised points, then Levenberg–Marquardt on pixel
residuals with the skewed K). Reported per (scene, sigma, method): refusals, and the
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
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.scenes import TrueScene, scene_from_file
from vplan_cli.core.planning import plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import reconstruct
from vplan_cli.core.refinement import refined_reconstruction
from vplan_cli.core.simulation import LearningMotions, learning_poses, simulate_images
from vplan_cli.errors import VplanError

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "data" / "scenes" / "paper.json"
WORKCELL = ROOT / "data" / "scenes" / "workcell.json"
POINTS = 30


def paper_20_20(rng: np.random.Generator) -> TrueScene:
    """The paper scene with a 20 cm learning translation and a 20 deg rotation, random axes."""
    base = scene_from_file(PAPER)
    axis, direction = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 3)))
    motions = LearningMotions(translation=0.2 * direction, rotation=np.radians(20.0) * axis)
    images = simulate_images(
        base.K, np.eye(4), learning_poses(base.cT0, base.cT1, motions), base.model
    )
    return TrueScene(
        K=base.K, cT0=base.cT0, cT1=base.cT1, model=base.model, motions=motions, images=images
    )


SCENES: dict[str, Callable[[np.random.Generator], TrueScene]] = {
    "paper": lambda rng: scene_from_file(PAPER),
    "paper 20cm/20deg": paper_20_20,
    "workcell": lambda rng: scene_from_file(WORKCELL),
}


def project(K: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Pixels of (..., N, 3) camera-frame points, skew included."""
    w = X @ K.T
    return np.asarray(w[..., :2] / w[..., 2:3])


def fit_poses(
    K: np.ndarray, model: np.ndarray, uv: np.ndarray, iterations: int = 60
) -> tuple[np.ndarray, np.ndarray]:
    """Fit a pose to each of (B, N, 2) images with the true K and model.

    PnP (SQPnP) on ``K^-1``-normalised points, then a batched Levenberg–Marquardt on
    pixel residuals. Returns (B, 6) rotation vectors and translations, (B,) RMS px.
    """
    import cv2

    K_inv = np.linalg.inv(K)
    x = np.concatenate([uv, np.ones((*uv.shape[:-1], 1))], axis=-1) @ K_inv.T
    x = x[..., :2] / x[..., 2:]
    scale = 1e3  # SQPnP wants spread-out points: pixels of an ideal camera f = 1000
    camera = np.diag([scale, scale, 1.0])
    params = np.zeros((len(uv), 6))
    previous = np.r_[np.zeros(5), 1.0]
    for b, xb in enumerate(x * scale):
        params[b] = previous
        for flags in (cv2.SOLVEPNP_SQPNP, cv2.SOLVEPNP_EPNP):
            try:
                ok, rvec, tvec = cv2.solvePnP(model, xb, camera, None, flags=flags)
            except cv2.error:
                continue
            if ok:
                params[b] = previous = np.r_[rvec.ravel(), tvec.ravel()]
                break

    def residual(p: np.ndarray) -> np.ndarray:
        R = Rotation.from_rotvec(p[:, :3]).as_matrix()
        X = np.einsum("bij,nj->bni", R, model) + p[:, None, 3:]
        return (project(K, X) - uv).reshape(len(p), -1)

    lam = np.full(len(uv), 1e-3)
    r = residual(params)
    cost = np.sum(r**2, axis=1)
    for _ in range(iterations):
        h = 1e-7
        J = np.stack(
            [(residual(params + h * e) - residual(params - h * e)) / (2 * h) for e in np.eye(6)],
            axis=-1,
        )
        JtJ = np.einsum("bki,bkj->bij", J, J)
        g = np.einsum("bki,bk->bi", J, r)
        A = JtJ + lam[:, None, None] * (
            np.eye(6) * np.einsum("bii->bi", JtJ)[:, :, None] + 1e-12 * np.eye(6)
        )
        step = -np.linalg.solve(A, g[..., None])[..., 0]
        trial = params + step
        r_trial = residual(trial)
        cost_trial = np.sum(r_trial**2, axis=1)
        better = np.isfinite(cost_trial) & (cost_trial < cost)
        params[better], r[better], cost[better] = trial[better], r_trial[better], cost_trial[better]
        lam = np.where(better, lam / 3, lam * 4)
        if np.all(np.abs(step).max(axis=1) < 1e-12):
            break
    rms = np.sqrt(cost / len(model))
    return params, rms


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
            _, rms = fit_poses(truth.K, truth.model, uv)
            tally.residuals.append(rms)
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
    from vplan_cli.core.geometry import invert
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
                fit, _ = fit_poses(truth.K, truth.model, desired[None])
                cTe = np.eye(4)
                cTe[:3, :3] = Rotation.from_rotvec(fit[0, :3]).as_matrix()
                cTe[:3, 3] = fit[0, 3:]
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
    _ = invert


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
