"""Rendering cost: pixels sampled only where a pixel meets more than one pattern cell (issue 9).

``python benchmarks/bench_render.py`` renders the learning images of the workcell scene and of
the same scene with 0.5 m tags (which overlap and leave the image: the case that took ~59 s in
``vplan simulate``), with ``render_tags`` and with the reference that samples every pixel of
every tag's box, and prints the CPU time of each and the largest difference between the images.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.images import sampled_everywhere
from vplan_cli.core.rendering import render_tags, tag_models, tag_views
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene
from vplan_cli.pipeline import learning_poses_of

SCENE = Path(__file__).resolve().parents[1] / "data" / "scenes" / "workcell.json"


def main() -> None:
    """Print one row per (scene, renderer)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--roles", type=int, default=5, help="learning images to render")
    parser.add_argument("--skip-reference", action="store_true", help="the fast renderer only")
    args = parser.parse_args()
    print("| tag size | images | render_tags CPU s | every pixel CPU s | ratio | max diff |")
    print("|---|---|---|---|---|---|")
    for size in (None, 0.5):
        scene = read_model(SCENE, Scene)
        assert scene.markers is not None
        if size is not None:
            scene = scene.model_copy(
                update={"markers": scene.markers.model_copy(update={"size_m": size})}
            )
        markers = scene.markers
        assert markers is not None
        cam = scene.camera
        assert cam.width is not None
        assert cam.height is not None
        K = np.asarray(cam.K, dtype=float)
        models = tag_models(
            scene.feature_ids(), scene.model_points(), *scene.tag_axes(), markers.size_m
        )
        poses = list(learning_poses_of(scene).values())[: args.roles]
        views = [
            tag_views(K, cam.pose.matrix(), T, models, markers.quiet_zone_cells) for T in poses
        ]
        t0 = time.process_time()
        fast = [render_tags(cam.width, cam.height, v, 128.0, 8) for v in views]
        t_fast = time.process_time() - t0
        if args.skip_reference:
            print(f"| {markers.size_m} m | {len(views)} | {t_fast:.2f} | - | - | - |")
            continue
        t0 = time.process_time()
        slow = [sampled_everywhere(cam.width, cam.height, v, 128.0, 8, None) for v in views]
        t_slow = time.process_time() - t0
        diff = max(float(np.abs(a - b).max()) for a, b in zip(fast, slow, strict=True))
        print(
            f"| {markers.size_m} m | {len(views)} | {t_fast:.2f} | {t_slow:.2f} | "
            f"{t_slow / t_fast:.1f} | {diff:.1e} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
