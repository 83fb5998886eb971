"""Planned trajectories through real lenses, against the path the rigid motion really shows.

Random scenes (tests/lens_scenes.py: skew-free K, f 500–1200 px, every feature of every
learning image within a normalised radius of 0.8, features spanning at least half of it)
seen through plumb_bob lenses with k1 in {-0.1, -0.2, -0.3, -0.4} and k2 uniform in
[-0.03, 0.03]. For each scene and lens, four ways to plan 20 points (--center centroid):

- pinhole: the pipeline as before, the distorted points taken as pinhole points (linear,
  and with --refine);
- D known: the features file's camera lens; points undistorted, linear reconstruct, plan
  distorted back (and the same with --refine);
- D estimated: `reconstruct --refine --distortion k1k2` on the distorted points.

Error of a plan: the distance of every waypoint from the real (distorted) pixels of the
rigid motion that moves the centroid straight and turns on the geodesic; reported as the
median and max over all waypoints of all scenes, plus the number of scenes refused. For
noisy images (sigma px on the distorted pixels), the same scenes and noise seen through a
pinhole (k = 0) are the reference: the ratio of median errors is the cost of the lens.

Run: .venv/bin/python benchmarks/bench_lens.py [--scenes 8] [--noise 0.5]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.lens_scenes import LensScene, lens_scene
from vplan_cli.core.lens import distort_path, undistort_images
from vplan_cli.core.lens_refinement import refine_with_distortion
from vplan_cli.core.planning import plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import reconstruct
from vplan_cli.core.refinement import refine_reconstruction, usable_images
from vplan_cli.errors import VplanError

Planner = Callable[[LensScene, np.ndarray], np.ndarray]


def _pinhole(refine: bool) -> Planner:
    def plan(scene: LensScene, sigmas: np.ndarray) -> np.ndarray:
        images = scene.image_dicts()
        rec = reconstruct(images, "centroid")
        if refine:
            rec, _ = refine_reconstruction(rec.ids, usable_images(images, rec.ids), rec)
        return plan_reconstruction(rec, sigmas)[..., :2]

    return plan


def _known(refine: bool) -> Planner:
    def plan(scene: LensScene, sigmas: np.ndarray) -> np.ndarray:
        images = undistort_images(scene.lens, scene.image_dicts())
        rec = reconstruct(images, "centroid")
        if refine:
            rec, _ = refine_reconstruction(rec.ids, usable_images(images, rec.ids), rec)
        return distort_path(scene.lens, plan_reconstruction(rec, sigmas)[..., :2])

    return plan


def _estimated(terms: int) -> Planner:
    def plan(scene: LensScene, sigmas: np.ndarray) -> np.ndarray:
        images = scene.image_dicts()
        rec = reconstruct(images, "centroid")
        rec, _, lens = refine_with_distortion(rec.ids, usable_images(images, rec.ids), rec, terms)
        return distort_path(lens, plan_reconstruction(rec, sigmas)[..., :2])

    return plan


METHODS: dict[str, Planner] = {
    "pinhole, linear": _pinhole(False),
    "pinhole, --refine": _pinhole(True),
    "D known, linear": _known(False),
    "D known, --refine": _known(True),
    "--refine --distortion k1k2": _estimated(2),
}


def _errors(method: Planner, scenes: list[LensScene], sigmas: np.ndarray) -> tuple[np.ndarray, int]:
    errs, refused = [], 0
    for scene in scenes:
        try:
            planned = method(scene, sigmas)
        except VplanError:
            refused += 1
            continue
        errs.append(np.linalg.norm(planned - scene.rigid_path(sigmas), axis=-1).ravel())
    return (np.concatenate(errs) if errs else np.array([np.nan])), refused


def _scenes(k1: float, count: int, noise: float) -> list[LensScene]:
    out = []
    for seed in range(count):
        rng = np.random.default_rng([seed, 13])
        k2 = np.random.default_rng([seed, 14]).uniform(-0.03, 0.03)
        D = np.array([k1, k2 if k1 != 0 else 0.0, 0.0, 0.0, 0.0])
        out.append(lens_scene(rng, D, noise_px=noise))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=8, help="scenes per lens")
    parser.add_argument("--noise", type=float, default=0.5, help="sigma of the noisy rows, px")
    parser.add_argument("--points", type=int, default=20)
    args = parser.parse_args()
    sigmas = sigmas_for(args.points)
    print(
        f"{args.scenes} random scenes per lens, {args.points} points, --center centroid; "
        "waypoint error against the real rigid path, px (median / max), refused"
    )
    print()
    print("| k1 | noise px | method | median px | max px | refused | median / pinhole camera |")
    print("|---|---|---|---|---|---|---|")
    for noise in (0.0, args.noise):
        reference = {}
        if noise > 0:
            flat = _scenes(0.0, args.scenes, noise)
            for name in ("D known, linear", "D known, --refine", "--refine --distortion k1k2"):
                errs, _ = _errors(METHODS[name], flat, sigmas)
                reference[name] = float(np.median(errs))
            for name, value in reference.items():
                print(f"| 0 (pinhole camera) | {noise:g} | {name} | {value:.3g} | | | 1 |")
        for k1 in (-0.1, -0.2, -0.3, -0.4):
            scenes = _scenes(k1, args.scenes, noise)
            for name, method in METHODS.items():
                if noise > 0 and name.startswith("pinhole"):
                    continue
                errs, refused = _errors(method, scenes, sigmas)
                med = float(np.median(errs))
                ratio = f"{med / reference[name]:.2f}" if name in reference else ""
                print(
                    f"| {k1:g} | {noise:g} | {name} | {med:.3g} | {np.nanmax(errs):.3g} | "
                    f"{refused}/{len(scenes)} | {ratio} |"
                )
            sys.stdout.flush()


if __name__ == "__main__":
    main()
