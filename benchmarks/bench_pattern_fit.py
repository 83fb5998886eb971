"""The photometric pattern fit (``core/tag_fit.py``) on small, heavily blurred tags.

Renders one tag per draw (4 grey levels of background contrast: white 255, black 0, surround
120; 2 grey levels of noise), cells ``--cells`` px across, Gaussian blur ``--blur`` px,
tilted 0..50 degrees, and prints, binned by blur sigma per cell, the centre error against
the exact centre of: the detector's raw corners, the edge refinement (``find_tags``
without the fallback; flagged tags counted apart), and the pattern fit started from the
detector's raw corners (refused fits counted apart). Draws the detector misses are counted.

Run: .venv/bin/python benchmarks/bench_pattern_fit.py [--draws N]
"""

from __future__ import annotations

import argparse
import itertools
import math
import time
from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from vplan_cli.core.detection import DEFAULT_SETTINGS, diagonal_intersection, find_tags
from vplan_cli.core.geometry import transform
from vplan_cli.core.rendering import (
    TagModel,
    apply_homography,
    render_tags,
    sensor_image,
    tag_frame,
    tag_views,
)
from vplan_cli.core.tag_fit import fit_tag_pattern

K = np.array([[900.0, 0.0, 320.4], [0.0, 900.0, 239.6], [0.0, 0.0, 1.0]])
BINS = (0.0, 0.3, 0.45, 0.6, 0.75, 1.0)


def draw(seed: int, cells: tuple[float, float], blur: tuple[float, float]) -> dict[str, object]:
    """One render and the three centre errors (nan where a method gave nothing)."""
    rng = np.random.default_rng([seed, 4711])
    cell_px, blur_px = rng.uniform(*cells), rng.uniform(*blur)
    tilt, phi = rng.uniform(0, 50), rng.uniform(0, 2 * math.pi)
    normal = Rotation.from_rotvec(math.radians(tilt) * np.array([math.cos(phi), math.sin(phi), 0]))
    centre = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), 0.0])
    tag_id = int(rng.integers(0, 587))
    tag = TagModel(
        id=tag_id,
        eTt=tag_frame(centre, normal.apply([0, 0, 1.0]), [rng.uniform(-1, 1), 1, 0]),
        size_m=cell_px * 8 * 0.8 / 900.0,
    )
    cam = transform(Rotation.from_rotvec([math.pi, 0, 0]).as_matrix(), np.array([0, 0, 0.8]))
    views = tag_views(K, cam, np.eye(4), [tag])
    grey = sensor_image(render_tags(640, 480, views, 120.0), blur_px, 2.0, rng)
    truth = apply_homography(views[0].H, np.array([[5.0, 5.0]]))[0]
    out: dict[str, object] = {"ratio": blur_px / cell_px}
    raw = [t for t in find_tags(grey, "none") if t.id == tag_id]
    edges = [
        t
        for t in find_tags(grey, "edges", replace(DEFAULT_SETTINGS, pattern_fit=False))
        if t.id == tag_id
    ]
    if not raw or not edges:
        return out

    def error(corners: np.ndarray) -> float:
        return float(np.linalg.norm(diagonal_intersection(corners) - truth))

    out["raw"] = error(raw[0].corners)
    out["edges"] = error(edges[0].corners)
    out["edges_flagged"] = edges[0].failure is not None
    t0 = time.process_time()
    fit = fit_tag_pattern(grey.astype(float), raw[0].corners, tag_id)
    out["ms"] = (time.process_time() - t0) * 1000
    out["fit"] = error(fit.corners)
    out["fit_refused"] = fit.failure is not None
    return out


def summary(values: list[float]) -> str:
    if not values:
        return f"{'-':>20}"
    a = np.asarray(values)
    return f"{np.median(a):6.3f} {np.percentile(a, 90):6.3f} {a.max():6.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=120)
    parser.add_argument("--cells", type=float, nargs=2, default=(2.0, 5.0))
    parser.add_argument("--blur", type=float, nargs=2, default=(0.6, 1.8))
    args = parser.parse_args()
    rows = [draw(s, tuple(args.cells), tuple(args.blur)) for s in range(args.draws)]
    found = [r for r in rows if "raw" in r]
    print(
        f"{args.draws} draws, cells {args.cells[0]}..{args.cells[1]} px, blur"
        f" {args.blur[0]}..{args.blur[1]} px, noise 2 grey: detector found {len(found)}"
    )
    print("centre error to the exact centre (px): median p90 max; flagged/refused counted apart")
    print(
        f"{'blur/cell':>10} | {'n':>3} | {'raw corners':>20} | {'edge refinement':>20} flag"
        f" | {'pattern fit':>20} refused | ms"
    )
    for lo, hi in itertools.pairwise(BINS):
        sel = [r for r in found if lo <= float(r["ratio"]) < hi]  # type: ignore[arg-type]
        if not sel:
            continue
        edges = [float(r["edges"]) for r in sel if not r["edges_flagged"]]  # type: ignore[arg-type]
        fit = [float(r["fit"]) for r in sel if not r["fit_refused"]]  # type: ignore[arg-type]
        ms = np.mean([float(r["ms"]) for r in sel])  # type: ignore[arg-type]
        print(
            f"{lo:4.2f}-{hi:4.2f} | {len(sel):3d} | {summary([float(r['raw']) for r in sel])} |"  # type: ignore[arg-type]
            f" {summary(edges)} {len(sel) - len(edges):4d} | {summary(fit)}"
            f" {len(sel) - len(fit):7d} | {ms:3.0f}"
        )


if __name__ == "__main__":
    main()
