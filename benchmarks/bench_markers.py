"""Marker accuracy on the workcell scene: detected tag centres against the exact projections.

Renders the five learning images of data/scenes/workcell.json (1280x1024) at several sensor
noise and blur levels and prints the RMS and largest error of the extracted feature points
(edge-fit corners, the default of ``vplan extract``, and OpenCV's cornerSubPix for comparison).
Goal (issue 3): RMS <= 0.1 px noise-free, <= 0.3 px at sigma = 2 grey levels.

With ``--photos``: per ``--refine`` mode, recall and centre difference on the real
photographs of tests/data/apriltag_photos against AprilTag 3's centres (reference.json),
detections AprilTag 3 does not report (real tags listed in more_tags.json, or false), tags
flagged unrefined, CPU time; false positives and recall on renders of many tilted tags over
clutter; and the centre error on exact renders of a 4 cm tag tilted 0..70 degrees away from
the camera (0.7 px blur, 2 grey levels of noise).

Run: .venv/bin/python benchmarks/bench_markers.py [--seeds N] [--supersample S] [--photos]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.images import clutter as clutter_image
from vplan_cli import pipeline
from vplan_cli.core.detection import detect_tags
from vplan_cli.core.rendering import render_tags, sensor_image, tag_models, tag_views
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene

SCENE = Path(__file__).resolve().parents[1] / "data" / "scenes" / "workcell.json"
NOISE_GREY = (0.0, 1.0, 2.0, 4.0)
BLUR_PX = (0.0, 0.7, 1.5, 2.5)


PHOTOS = Path(__file__).resolve().parents[1] / "tests" / "data" / "apriltag_photos"
MODES = ("edges", "subpix", "apriltag", "contour", "none")


def photos() -> None:
    """Recall and centre difference against AprilTag 3 on the real photographs, per mode."""
    import json
    from dataclasses import replace

    from vplan_cli.core.detection import DEFAULT_SETTINGS, diagonal_intersection, find_tags

    reference = json.loads((PHOTOS / "reference.json").read_text())
    more = json.loads((PHOTOS / "more_tags.json").read_text())
    images = {name: cv2.imread(str(PHOTOS / name), cv2.IMREAD_GRAYSCALE) for name in reference}
    total = sum(map(len, reference.values()))
    wide = sum(t["width_px"] >= 20 for tags in reference.values() for t in tags)
    print(f"{len(images)} photographs, {total} AprilTag 3 tags ({wide} at least 20 px wide)")
    print("centre difference to AprilTag 3 (px) of all found tags / of the refined ones only;")
    print("real: detections AprilTag 3 does not report that are real tags (more_tags.json,")
    print("checked by eye); false: any other detection; ms: CPU per photograph")
    print(
        f"{'mode':>14} | found | >=20px | median    p90    max | refined median p90 max"
        " | real false unrefined |   ms"
    )
    one_pass = replace(DEFAULT_SETTINGS, upscaled_pass=1.0)
    runs = [(m, m, DEFAULT_SETTINGS) for m in MODES] + [("edges 1 pass", "edges", one_pass)]
    for label, mode, settings in runs:
        errors, refined, real, false, unrefined, found_wide = [], [], 0, 0, 0, 0
        cpu = 0.0
        for name, tags in reference.items():
            t0 = time.process_time()
            found = find_tags(images[name], mode, settings)  # type: ignore[arg-type]
            cpu += time.process_time() - t0
            used: set[int] = set()
            for tag in tags:
                centre = np.asarray(tag["centre"])
                best = None
                for k, quad in enumerate(found):
                    if quad.id != tag["id"] or k in used:
                        continue
                    d = float(np.linalg.norm(diagonal_intersection(quad.corners) - centre))
                    if d < 0.25 * tag["width_px"] and (best is None or d < best[0]):
                        best = (d, k)
                if best is None:
                    continue
                used.add(best[1])
                errors.append(best[0])
                found_wide += tag["width_px"] >= 20
                if found[best[1]].failure is None:
                    refined.append(best[0])
                else:
                    unrefined += 1
            for k, quad in enumerate(found):
                if k in used:
                    continue
                c = diagonal_intersection(quad.corners)
                known = any(
                    t["id"] == quad.id and np.linalg.norm(c - t["centre"]) < 0.25 * t["width_px"]
                    for t in more.get(name, [])
                )
                real += known
                false += not known
        e, r = np.asarray(errors), np.asarray(refined)
        print(
            f"{label:>14} | {e.size:5d} | {found_wide:6d} | {np.median(e):6.3f} "
            f"{np.percentile(e, 90):6.3f} {e.max():6.3f} | {np.median(r):6.3f} "
            f"{np.percentile(r, 90):6.3f} {r.max():6.3f} | {real:4d} {false:5d} {unrefined:9d} "
            f"| {cpu / len(images) * 1000:4.0f}"
        )
    clutter_renders()
    print("renders: 4 cm tag at 0.8 m tilted away from the camera, blur 0.7 px, noise 2 grey")
    import math

    from scipy.spatial.transform import Rotation

    from vplan_cli.core.geometry import transform
    from vplan_cli.core.rendering import TagModel, apply_homography, tag_frame

    K = np.array([[900.0, 0.0, 320.4], [0.0, 900.0, 239.6], [0.0, 0.0, 1.0]])
    cam = transform(Rotation.from_rotvec([math.pi, 0, 0]).as_matrix(), np.array([0, 0, 0.8]))
    print(f"{'tilt':>5} | " + " | ".join(f"{m:>8} max  unref" for m in MODES))
    for tilt in (0, 20, 40, 55, 65, 70):
        stats: dict[str, list[float]] = {m: [] for m in MODES}
        flags = dict.fromkeys(MODES, 0)
        for seed in range(8):
            rng = np.random.default_rng([seed, tilt])
            phi = rng.uniform(0, 2 * math.pi)
            axis = np.array([math.cos(phi), math.sin(phi), 0.0])
            normal = Rotation.from_rotvec(math.radians(tilt) * axis).apply([0, 0, 1.0])
            centre = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), 0.0])
            up = [rng.uniform(-1, 1), 1, 0]
            tag = TagModel(id=5, eTt=tag_frame(centre, normal, up), size_m=0.04)
            views = tag_views(K, cam, np.eye(4), [tag])
            grey = sensor_image(render_tags(640, 480, views, 120.0), 0.7, 2.0, rng)
            truth = apply_homography(views[0].H, np.array([[5.0, 5.0]]))[0]
            for mode in MODES:
                det = detect_tags(grey, mode)  # type: ignore[arg-type]
                if 5 in det.corners:
                    stats[mode].append(float(np.linalg.norm(det.centres()[5] - truth)))
                    flags[mode] += 5 in det.unrefined
        print(
            f"{tilt:5d} | "
            + " | ".join(
                f"{max(stats[m]) if stats[m] else float('nan'):13.3f} {flags[m]:5d}" for m in MODES
            )
        )


def clutter_renders(scenes: int = 12) -> None:
    """False positives and recall on renders of 16 tilted tags over clutter, and clutter alone."""
    import math
    from dataclasses import replace

    from scipy.spatial.transform import Rotation

    from vplan_cli.core.detection import DEFAULT_SETTINGS, diagonal_intersection, find_tags
    from vplan_cli.core.geometry import transform
    from vplan_cli.core.rendering import TagModel, apply_homography, tag_frame

    K = np.array([[900.0, 0.0, 400.3], [0.0, 900.0, 299.7], [0.0, 0.0, 1.0]])
    cam = transform(Rotation.from_rotvec([math.pi, 0, 0]).as_matrix(), np.array([0, 0, 0.8]))
    corners = np.array([[1.0, 1.0], [9.0, 1.0], [9.0, 9.0], [1.0, 9.0]])
    print(
        f"renders: {scenes} scenes 800x600 of 16 tags (1.2..4.5 cm at 0.8 m, tilted 0..65 deg)"
        " over clutter, blur 0.5..1.5 px, noise 1..4 grey; then the clutter alone"
    )
    print(
        f"{'settings':>12} | found | >=20px | false | on clutter | refined median  p99   max | ms"
    )
    variants = [
        ("default", DEFAULT_SETTINGS),
        ("1 pass", replace(DEFAULT_SETTINGS, upscaled_pass=1.0)),
        ("ecr 1.0", replace(DEFAULT_SETTINGS, error_correction_rate=1.0)),
    ]
    for label, settings in variants:
        found_n = total = wide = wide_total = false = on_clutter = 0
        errors: list[float] = []
        cpu = 0.0
        for seed in range(scenes):
            rng = np.random.default_rng([seed, 77])
            ids = rng.choice(587, 16, replace=False)
            tags = []
            for k, tag_id in enumerate(ids):
                x, y = -0.15 + 0.1 * (k % 4), -0.11 + 0.22 / 3 * (k // 4)
                tilt, phi = math.radians(rng.uniform(0, 65)), rng.uniform(0, 2 * math.pi)
                axis = np.array([math.cos(phi), math.sin(phi), 0.0])
                normal = Rotation.from_rotvec(tilt * axis).apply([0, 0, 1.0])
                centre = np.array([x + rng.uniform(-0.01, 0.01), y + rng.uniform(-0.01, 0.01), 0])
                frame = tag_frame(centre, normal, [rng.uniform(-1, 1), 1, 0])
                size = float(rng.uniform(0.012, 0.045))
                tags.append(TagModel(id=int(tag_id), eTt=frame, size_m=size))
            views = tag_views(K, cam, np.eye(4), tags)
            dark, bright = (
                render_tags(800, 600, views, 0.0, 4),
                render_tags(800, 600, views, 255.0, 4),
            )
            clutter = clutter_image(rng, 800, 600)
            blur, noise = float(rng.uniform(0.5, 1.5)), float(rng.uniform(1, 4))
            grey = sensor_image(clutter * (bright - dark) / 255.0 + dark, blur, noise, rng)
            truth = {v.id: apply_homography(v.H, np.array([[5.0, 5.0]]))[0] for v in views}
            width = {}
            for v in views:
                q = apply_homography(v.H, corners)
                width[v.id] = float(np.mean(np.linalg.norm(q - np.roll(q, -1, 0), axis=1)))
            total += len(truth)
            wide_total += sum(w >= 20 for w in width.values())
            t0 = time.process_time()
            found = find_tags(grey, "edges", settings)  # type: ignore[arg-type]
            alone = find_tags(sensor_image(clutter, blur, noise, rng), "edges", settings)  # type: ignore[arg-type]
            cpu += time.process_time() - t0
            on_clutter += len(alone)
            seen: set[int] = set()
            for quad in found:
                c = diagonal_intersection(quad.corners)
                ok = quad.id in truth and quad.id not in seen
                if ok and np.linalg.norm(c - truth[quad.id]) < 0.25 * width[quad.id]:
                    seen.add(quad.id)
                    found_n += 1
                    wide += width[quad.id] >= 20
                    if quad.failure is None:
                        errors.append(float(np.linalg.norm(c - truth[quad.id])))
                else:
                    false += 1
        e = np.asarray(errors)
        print(
            f"{label:>12} | {found_n:5d} | {wide:3d}/{wide_total:<3d}| {false:5d} | {on_clutter:10d} |"
            f" {np.median(e):14.3f} {np.percentile(e, 99):5.3f} {e.max():5.3f} |"
            f" {cpu / scenes / 2 * 1000:3.0f}"
        )
    print(f"of {total} tags")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2, help="noise draws per level")
    parser.add_argument("--supersample", type=int, default=8)
    parser.add_argument("--photos", action="store_true", help="real photographs and tilts")
    args = parser.parse_args()
    if args.photos:
        photos()
        return

    scene = read_model(SCENE, Scene)
    assert scene.markers is not None
    assert scene.camera.width
    assert scene.camera.height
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
