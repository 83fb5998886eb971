"""Marker accuracy on the workcell scene: detected tag centres against the exact projections.

Renders the five learning images of data/scenes/workcell.json (1280x1024) at several sensor
noise and blur levels and prints the RMS and largest error of the extracted feature points
(edge-fit corners, the default of ``vplan extract``, and OpenCV's cornerSubPix for comparison).
Goal (issue 3): RMS <= 0.1 px noise-free, <= 0.3 px at sigma = 2 grey levels.

Run: .venv/bin/python benchmarks/bench_markers.py [--seeds N] [--supersample S]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from vplan_cli import pipeline
from vplan_cli.core.detection import detect_tags
from vplan_cli.core.rendering import render_tags, sensor_image, tag_models, tag_views
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene

SCENE = Path(__file__).resolve().parents[1] / "data" / "scenes" / "workcell.json"
NOISE_GREY = (0.0, 1.0, 2.0, 4.0)
BLUR_PX = (0.0, 0.7, 1.5, 2.5)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2, help="noise draws per level")
    parser.add_argument("--supersample", type=int, default=8)
    args = parser.parse_args()

    scene = read_model(SCENE, Scene)
    assert scene.markers is not None and scene.camera.width and scene.camera.height
    K = np.asarray(scene.camera.K, dtype=float)
    bTc = scene.camera.pose.matrix()
    poses = pipeline.learning_poses_of(scene)
    ids = scene.feature_ids()
    exact = pipeline.simulate(scene, render=False).features.roles()
    truth = {role: np.array([[p.u, p.v] for p in img.points]) for role, img in exact.items()}
    models = tag_models(ids, scene.model_points(), *scene.tag_axes(), scene.markers.size_m)
    background = scene.imaging.background_grey if scene.imaging else 128
    t0 = time.perf_counter()
    irradiance = {
        role: render_tags(
            scene.camera.width,
            scene.camera.height,
            tag_views(K, bTc, bTe, models, scene.markers.quiet_zone_cells),
            background,
            args.supersample,
        )
        for role, bTe in poses.items()
    }
    render_s = (time.perf_counter() - t0) / len(poses)
    print(
        f"workcell: {len(poses)} images {scene.camera.width}x{scene.camera.height}, {len(ids)} tags, "
        f"supersample {args.supersample} ({render_s:.2f} s per image), {args.seeds} noise draws per level"
    )
    print(
        f"{'noise':>6} {'blur':>5} | {'edges RMS':>9} {'max':>6} | {'subpix RMS':>10} {'max':>6} | found"
    )
    for noise in NOISE_GREY:
        for blur in BLUR_PX:
            errors: dict[str, list[float]] = {"edges": [], "subpix": []}
            found = total = 0
            for seed in range(args.seeds if noise > 0 else 1):
                rng = np.random.default_rng([seed, int(noise * 10), int(blur * 10)])
                for role, image in irradiance.items():
                    grey = sensor_image(image, blur, noise, rng)
                    for method, errs in errors.items():
                        centres = detect_tags(grey, method).centres()  # type: ignore[arg-type]
                        for k, i in enumerate(ids):
                            if int(i) in centres:
                                errs.append(float(np.linalg.norm(centres[int(i)] - truth[role][k])))
                        if method == "edges":
                            found += sum(int(i) in centres for i in ids)
                            total += len(ids)
            row = f"{noise:6.1f} {blur:5.1f} |"
            for errs in errors.values():
                e = np.asarray(errs)
                row += (
                    f" {np.sqrt(np.mean(e**2)):9.4f} {e.max():6.3f} |"
                    if e.size
                    else "       n/a    n/a |"
                )
            print(f"{row} {found}/{total}")
    imaging = scene.imaging
    noise, blur = (imaging.noise_grey, imaging.blur_px) if imaging else (0.0, 0.0)
    print(f"the scene's own imaging (noise {noise} grey, blur {blur} px) through CompressedImage:")
    rng = np.random.default_rng(99)
    grey = {role: sensor_image(image, blur, noise, rng) for role, image in irradiance.items()}
    for label, ext, flags in (
        ("png", ".png", []),
        ("jpeg q95", ".jpg", [cv2.IMWRITE_JPEG_QUALITY, 95]),
        ("jpeg q75", ".jpg", [cv2.IMWRITE_JPEG_QUALITY, 75]),
    ):
        errs = []
        for role, image in grey.items():
            _, buf = cv2.imencode(ext, image, flags)
            centres = detect_tags(cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)).centres()
            errs += [
                float(np.linalg.norm(centres[int(i)] - truth[role][k]))
                for k, i in enumerate(ids)
                if int(i) in centres
            ]
        e = np.asarray(errs)
        print(
            f"  {label:9s} RMS {np.sqrt(np.mean(e**2)):.4f} px, max {e.max():.3f} px, {e.size}/{len(ids) * len(grey)} found"
        )


if __name__ == "__main__":
    main()
