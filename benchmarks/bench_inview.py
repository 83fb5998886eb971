"""How often the default plan leaves the image, and how often ``--keep-in-view`` finds a plan.

Two families of random scenes, both with the start and end images inside the image:

- ``camera``: a 1280x1024 camera (f 600–1400 px), a 15–40 cm fixture of 6–12 points
  0.5–1.4 m away, the ends anywhere in the image, desired rotations up to 150 deg
  (tests/inview_scenes.py); the default plan rarely leaves this image, so scenes are
  drawn until ``--scenes`` of them do;
- ``cropped``: the same scenes seen through a camera cropped to the ends' bounding box
  plus 2–30 px (a shifted principal point), where the default plan often leaves.

For every scene whose default plan (centroid, synchronous, ``--points``) leaves: the
brute force of tests/inview_scenes.py (true poses, 125 centres on a 1 m cube about the
fixture, synchronous / rotate-first / translate-first) and ``plan_reconstruction_in_view``. Reported:
how often the default leaves, how often the brute force and the search find a plan,
the search's success rate where the brute force succeeds (goal >= 95 %), plans returned
that leave the image (goal 0), the largest rigidity residual of returned plans (pose
fit with the true K and model on a sample), and the time per search (wall clock, and
the process's CPU time, which a loaded machine inflates less).

Under noise (``--noise PX [--refine]``; refined only where the linear plan leaves, and
counted where the refined plan still leaves) the brute force still uses the true geometry, so
"where the brute force does" compares against plans the noisy reconstruction cannot know
exactly; the rigidity residual is then at the noise level of the reconstruction.

Run: .venv/bin/python benchmarks/bench_inview.py [--scenes 60] [--points 60] [--noise 0] [--refine]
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

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.inview_scenes import (
    InViewScene,
    brute_force_in_view,
    random_inview_scene,
    tight_view,
)
from tests.scenes import fit_pose
from vplan_cli.core.planning import plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import reconstruct
from vplan_cli.core.refinement import refine_reconstruction, usable_images
from vplan_cli.core.visibility import (
    ImageRectangle,
    plan_reconstruction_in_view,
    visibility_of,
)
from vplan_cli.errors import StageError, VplanError


@dataclass
class Tally:
    """Counts over one family of scenes."""

    scenes: int = 0
    leaves: int = 0
    brute: int = 0
    found: int = 0
    found_where_brute: int = 0
    returned_outside: int = 0
    rigid_max_px: float = 0.0
    times_ms: list[float] = field(default_factory=list)
    cpu_ms: list[float] = field(default_factory=list)
    misses: list[str] = field(default_factory=list)


def run_one(
    view: InViewScene, sigmas: np.ndarray, tally: Tally, check_rigid: bool, refine: bool
) -> None:
    """Reconstruct, plan, and if the default leaves: brute force and search."""
    try:
        maps = view.scene.image_dicts()
        rec = reconstruct(maps, "centroid")
        default = plan_reconstruction(rec, sigmas)
    except VplanError:
        return
    tally.scenes += 1
    rect = ImageRectangle(view.width, view.height)
    vis = visibility_of(default, rect)
    if not vis.behind_camera and vis.worst_margin_px >= 0:
        return
    if refine:  # only where the linear plan leaves: the refinement is the slow part
        try:
            rec, _ = refine_reconstruction(rec.ids, usable_images(maps, rec.ids), rec)
            default = plan_reconstruction(rec, sigmas)
        except VplanError:
            return
        vis = visibility_of(default, rect)
        if not vis.behind_camera and vis.worst_margin_px >= 0:
            return
    tally.leaves += 1
    brute = brute_force_in_view(view, sigmas)
    tally.brute += brute
    start, cpu = time.perf_counter(), time.process_time()
    try:
        result = plan_reconstruction_in_view(rec, sigmas, rect)
    except StageError as err:
        tally.times_ms.append(1e3 * (time.perf_counter() - start))
        tally.cpu_ms.append(1e3 * (time.process_time() - cpu))
        if brute:
            tally.misses.append(str(err))
        return
    tally.times_ms.append(1e3 * (time.perf_counter() - start))
    tally.cpu_ms.append(1e3 * (time.process_time() - cpu))
    tally.found += 1
    tally.found_where_brute += brute
    uv, depth = result.planned[..., :2], result.planned[..., 2]
    outside = (
        np.any(depth <= 0)
        or np.any(uv < 0)
        or np.any(uv[..., 0] > view.width - 1)
        or np.any(uv[..., 1] > view.height - 1)
    )
    tally.returned_outside += int(outside)
    if check_rigid:
        worst = max(fit_pose(view.scene.K, view.scene.model, p).rms_px for p in uv)
        tally.rigid_max_px = max(tally.rigid_max_px, worst)


def report(name: str, t: Tally) -> None:
    """Print one family's figures."""
    pct = lambda a, b: f"{100 * a / b:.1f} %" if b else "n/a"  # noqa: E731
    print(f"\n{name}: {t.scenes} scenes reconstructed")
    print(f"  default plan leaves the image: {t.leaves} ({pct(t.leaves, t.scenes)})")
    print(f"  brute force (125 centres x 3 timings) finds a plan: {t.brute} of {t.leaves}")
    print(f"  --keep-in-view finds a plan: {t.found} of {t.leaves}")
    print(
        f"  ... where the brute force does: {t.found_where_brute} of {t.brute} "
        f"({pct(t.found_where_brute, t.brute)}, goal >= 95 %)"
    )
    print(f"  returned plans that leave the image: {t.returned_outside} (goal 0)")
    print(
        f"  largest rigidity residual of returned plans (true K, pose fit): {t.rigid_max_px:.2g} px"
    )
    if t.times_ms:
        p50, p90, top = np.percentile(t.times_ms, [50, 90, 100])
        c50, c90, ctop = np.percentile(t.cpu_ms, [50, 90, 100])
        print(
            f"  time per search (wall): median {p50:.1f} ms, p90 {p90:.1f} ms, max {top:.1f} ms; "
            f"CPU: median {c50:.1f} ms, p90 {c90:.1f} ms, max {ctop:.1f} ms (goal < 50 ms)"
        )
    for miss in t.misses[:5]:
        print(f"  missed: {miss}")


def main() -> None:
    """Draw the scenes and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=60, help="leaving scenes per family")
    parser.add_argument("--points", type=int, default=60)
    parser.add_argument("--noise", type=float, default=0.0, help="pixel noise sigma (px)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--refine", action="store_true", help="refine the reconstruction (ML)")
    parser.add_argument("--rigid-every", type=int, default=5, help="pose-fit every k-th plan")
    args = parser.parse_args()
    sigmas = sigmas_for(args.points)
    rng = np.random.default_rng(args.seed)
    camera, cropped = Tally(), Tally()
    started = time.perf_counter()
    while camera.leaves < args.scenes or cropped.leaves < args.scenes:
        view = random_inview_scene(rng, args.noise)
        if view is None:
            continue
        if camera.leaves < args.scenes:
            run_one(view, sigmas, camera, camera.found % args.rigid_every == 0, args.refine)
        if cropped.leaves < args.scenes:
            crop = tight_view(view.scene, float(rng.uniform(2, 30)))
            run_one(crop, sigmas, cropped, cropped.found % args.rigid_every == 0, args.refine)
    print(
        f"bench_inview: {args.points} points, noise {args.noise:g} px"
        f"{', refined' if args.refine else ''}, seed {args.seed} "
        f"({time.perf_counter() - started:.0f} s; timings on a shared machine: compare ratios)"
    )
    report("camera (1280x1024)", camera)
    report("cropped (ends' bounding box + 2-30 px)", cropped)


if __name__ == "__main__":
    main()
