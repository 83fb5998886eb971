"""Learning images from a continuous recording: still segments found, features averaged.

The goal of issue 8: a 10 Hz 1280x1024 mono8 recording of 4 cm tags at about 1.3 m with 3
grey levels of noise per frame, holds of 1.2 s and smooth 1.0 s motions in between; all
four still segments found and the features within 0.02 px RMS of the exact projections
(one frame alone: about 0.04 px). The workcell scene is used with 4 cm tags and its focal
length scaled by 0.95/1.3 (its tags are 0.95 m away): they image as 4 cm tags at 1.3 m
with f = 1450 px do (about 45 px wide).

Runs ``vplan simulate --bag --fps 10 --hold 1.2 --move 1.0``, ``vplan capture --still``
and ``vplan extract`` in a temporary directory and prints the RMS error per role, against
the single-frame extraction of the same scene.

``--decompose K`` then measures, in process, where the residual comes from over K random
views of the same fixture (the camera turned about its optical axis by any angle and tilted
by up to 3 degrees, each with its own noise seed), per role, against the exact projections:
one frame; the per-frame detections averaged (what ``extract`` does, moving frames trimmed);
their per-corner median; the frames' mean image (float) detected and edge-refined once;
one noise-free frame (the detector's and the renderer's own bias, quantised to 8 bits); the
noise-free irradiance at 3x the supersampling, blurred, not quantised (the detector's bias).

Run: .venv/bin/python benchmarks/bench_recording.py [--fps F] [--hold S] [--move S]
     [--decompose K] [--no-chain]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
ROLES = "initial,translated,rotated,desired"


def vplan(*args: object) -> str:
    """Run one vplan command; its stdout."""
    cmd = [sys.executable, "-m", "vplan_cli", *map(str, args)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        msg = f"vplan {' '.join(map(str, args))}: {done.stderr.strip()}"
        raise SystemExit(msg)
    return done.stdout


def rms(features: Path, truth: Path) -> dict[str, float]:
    """RMS pixel error per role against the exact projections."""
    got = json.loads(features.read_text())["images"]
    exact = json.loads(truth.read_text())["images"]
    out = {}
    for role, img in got.items():
        ref = {p["id"]: (p["u"], p["v"]) for p in exact[role]["points"]}
        e = np.array([np.subtract((p["u"], p["v"]), ref[p["id"]]) for p in img["points"]])
        out[role] = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    return out


def bench_scene(noise: float) -> dict[str, Any]:
    """The workcell scene with 4 cm tags imaged as at 1.3 m, ``noise`` grey levels per frame."""
    scene: dict[str, Any] = json.loads((REPO / "data" / "scenes" / "workcell.json").read_text())
    scale = 0.95 / 1.3
    K = scene["camera"]["K"]
    scene["camera"]["K"] = [
        [K[0][0] * scale, K[0][1] * scale, K[0][2]],
        [0, K[1][1] * scale, K[1][2]],
        [0, 0, 1],
    ]
    scene["markers"]["size_m"] = 0.04
    scene["imaging"]["noise_grey"] = noise
    scene["learning"].pop("rotation2", None)
    return scene


def _rms(centres: dict[int, np.ndarray], exact: dict[int, np.ndarray]) -> float:
    e = np.array([centres[i] - exact[i] for i in exact if i in centres])
    if len(e) < len(exact):
        return float("nan")  # a tag lost
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def _mean_image_centres(frames: list[np.ndarray]) -> dict[int, np.ndarray]:
    """Detect on the frames' mean (rounded for the quad detector), edge-refine on the float mean."""
    from vplan_cli.core.detection import (
        Refinement,
        diagonal_intersection,
        find_tags,
        refine_by_edges,
    )

    mean = np.mean(np.stack(frames).astype(float), axis=0)
    quads = find_tags(np.clip(np.rint(mean), 0, 255).astype(np.uint8), Refinement.none)
    return {t.id: diagonal_intersection(refine_by_edges(mean, t.corners).corners) for t in quads}


def decompose(views: int, frames: int, noise: float, seed: int) -> None:
    """Per-role RMS of each estimator over random views (see the module docstring)."""
    import cv2
    from scipy.spatial.transform import Rotation

    from vplan_cli.core.detection import (
        Refinement,
        detect_tags,
        diagonal_intersection,
        find_tags,
        refine_by_edges,
    )
    from vplan_cli.core.rendering import render_tags, sensor_image, tag_models, tag_views
    from vplan_cli.core.stills import segment_estimate
    from vplan_cli.io.scene import Scene
    from vplan_cli.pipeline.simulation import learning_poses_of, simulate

    names = ["one frame", "mean (extract)", "median", "mean image", "noise-free", "detector"]
    rows: dict[str, list[float]] = {n: [] for n in names}
    rng = np.random.default_rng(seed)
    print(f"\n{views} random views x 4 roles, {frames} frames of {noise:g} grey levels each")
    print(f"{'view':>4} {'role':>10} | " + " | ".join(f"{n:>14}" for n in names))
    for v in range(views):
        raw = bench_scene(noise)
        base = Scene.model_validate(raw)
        turn = Rotation.from_rotvec([0, 0, rng.uniform(-np.pi, np.pi)]) * Rotation.from_rotvec(
            np.r_[rng.uniform(-1, 1, 2) * np.radians(3), 0.0]
        )
        bTc = base.camera.pose.matrix()
        bTc[:3, :3] = bTc[:3, :3] @ turn.as_matrix()
        raw["camera"]["pose"]["rotation"] = bTc[:3, :3].tolist()
        scene = Scene.model_validate(raw)
        assert scene.markers is not None
        assert scene.imaging is not None
        truth = simulate(scene, render=False).features.images
        models = tag_models(
            scene.feature_ids(), scene.model_points(), *scene.tag_axes(), scene.markers.size_m
        )
        K = np.asarray(scene.camera.K, dtype=float)
        w, h = scene.camera.width, scene.camera.height
        assert w is not None
        assert h is not None
        img = scene.imaging
        for role, bTe in learning_poses_of(scene).items():
            tags = tag_views(K, bTc, bTe, models, scene.markers.quiet_zone_cells)
            exact = {p.id: np.array([p.u, p.v]) for p in getattr(truth, role).points}
            irr = render_tags(w, h, tags, img.background_grey, img.supersample)
            shots = [sensor_image(irr, img.blur_px, noise, rng) for _ in range(frames)]
            per = [detect_tags(f).centres() for f in shots]
            ids = sorted(set.intersection(*(set(c) for c in per)))
            est = segment_estimate([(c, set()) for c in per])
            fine = render_tags(w, h, tags, img.background_grey, 3 * img.supersample)
            fine = cv2.GaussianBlur(fine.astype(np.float32), (0, 0), img.blur_px).astype(float)
            clean = sensor_image(irr, img.blur_px, 0.0)
            quads = find_tags(clean, Refinement.none)
            got = {
                "one frame": per[0],
                "mean (extract)": est.centres,
                "median": {i: np.median([c[i] for c in per], axis=0) for i in ids},
                "mean image": _mean_image_centres(shots),
                "noise-free": detect_tags(clean).centres(),
                "detector": {
                    t.id: diagonal_intersection(refine_by_edges(fine, t.corners).corners)
                    for t in quads
                },
            }
            errs = {n: _rms(c, exact) for n, c in got.items()}
            for n, e in errs.items():
                rows[n].append(e)
            print(f"{v:4d} {role:>10} | " + " | ".join(f"{errs[n]:14.4f}" for n in names))
    print(
        f"{'':>4} {'worst role':>10} | " + " | ".join(f"{np.nanmax(rows[n]):14.4f}" for n in names)
    )
    print(f"{'':>4} {'RMS':>10} | " + " | ".join(
        f"{np.sqrt(np.nanmean(np.square(rows[n]))):14.4f}" for n in names))  # fmt: skip
    lost = {n: int(np.sum(np.isnan(rows[n]))) for n in names}
    if any(lost.values()):
        print(f"roles with a tag lost: {lost}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fps", type=float, default=10.0)
    parser.add_argument("--hold", type=float, default=1.2)
    parser.add_argument("--move", type=float, default=1.0)
    parser.add_argument("--noise", type=float, default=3.0, help="grey levels per frame")
    parser.add_argument("--decompose", type=int, default=0, metavar="K", help="random views")
    parser.add_argument("--frames", type=int, default=13, help="frames per hold (--decompose)")
    parser.add_argument("--seed", type=int, default=0, help="of the views and noise")
    parser.add_argument("--no-chain", action="store_true", help="skip the CLI chain")
    args = parser.parse_args()
    if not args.no_chain:
        chain(args)
    if args.decompose:
        decompose(args.decompose, args.frames, args.noise, args.seed)


def chain(args: argparse.Namespace) -> None:
    """Simulate --bag, capture --still, extract: RMS per role against one frame's."""
    scene = bench_scene(args.noise)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "scene.json").write_text(json.dumps(scene))
        t0 = time.perf_counter()
        vplan("simulate", root / "scene.json", "--out", root / "sim", "--bag", root / "rec.bag",
              "--fps", args.fps, "--hold", args.hold, "--move", args.move)  # fmt: skip
        t1 = time.perf_counter()
        out = vplan("capture", root / "rec.bag", "--topic", "/camera/image_raw", "--camera-info",
                    "/camera/camera_info", "--still", ROLES, "--out", root / "cap")  # fmt: skip
        t2 = time.perf_counter()
        vplan("extract", root / "cap" / "capture.json", "--out", root / "stills.json")
        t3 = time.perf_counter()
        vplan("extract", root / "sim" / "capture.json", "--out", root / "single.json")
        truth = root / "sim" / "features.json"
        many, one = rms(root / "stills.json", truth), rms(root / "single.json", truth)
        frames = {r: json.loads((root / "stills.json").read_text())["images"][r]["frames"]
                  for r in many}  # fmt: skip
    print(
        f"recording {args.fps:g} Hz, holds {args.hold:g} s, moves {args.move:g} s, "
        f"noise {args.noise:g} grey: simulate {t1 - t0:.0f} s, capture {t2 - t1:.0f} s, "
        f"extract {t3 - t2:.0f} s (wall, machine under load)"
    )
    print(out.strip())
    print(f"{'role':>10} | frames | segment RMS px | one frame RMS px")
    for role in many:
        print(f"{role:>10} | {frames[role]:6d} | {many[role]:14.4f} | {one[role]:16.4f}")
    all_many = np.sqrt(np.mean(np.square(list(many.values()))))
    all_one = np.sqrt(np.mean(np.square(list(one.values()))))
    print(f"{'all':>10} |        | {all_many:14.4f} | {all_one:16.4f}")


if __name__ == "__main__":
    main()
