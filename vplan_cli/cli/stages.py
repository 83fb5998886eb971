"""The simulate, reconstruct and plan commands."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from vplan_cli.cli.capture_cmd import BagStorageChoice, render_learning
from vplan_cli.errors import UsageError, about


class CenterChoice(StrEnum):
    """``--center`` values (see README: why centroid is the default)."""

    centroid = "centroid"
    origin = "origin"
    paper = "paper"


def simulate(
    scene: Annotated[Path, typer.Argument(help="Scene file (JSON).")],
    out: Annotated[Path, typer.Option("--out", help="Output directory.")],
    noise: Annotated[float, typer.Option("--noise", help="Gaussian pixel noise sigma, px.")] = 0.0,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the noise.")] = 0,
    bag: Annotated[
        Path | None,
        typer.Option(
            "--bag",
            help="Also record the rendered frames as a bag: *.bag ROS1, else a ROS2 directory.",
        ),
    ] = None,
    bag_storage: Annotated[
        BagStorageChoice | None,
        typer.Option("--bag-storage", help="ROS2 storage of --bag (default mcap)."),
    ] = None,
) -> None:
    """Simulate the learning images of a scene: DIR/features.json (exact projections + noise).

    A scene with markers is also rendered: DIR/<role>.png and DIR/capture.json (imaging noise
    and blur from the scene; --noise applies to features.json only), and with --bag a bag.
    """
    import numpy as np

    from vplan_cli.core.simulation import learning_poses, simulate_images
    from vplan_cli.io.features import Features, ImageFeatures, Images
    from vplan_cli.io.files import read_model, write_model
    from vplan_cli.io.scene import Scene, learning_motions

    if noise < 0 or not np.isfinite(noise):
        raise UsageError(f"must be a finite number >= 0, got {noise}", "--noise")
    scn = read_model(scene, Scene)
    with about(scene):
        K = np.asarray(scn.camera.K, dtype=float)
        poses = learning_poses(
            scn.initial_pose.matrix(), scn.desired_pose.matrix(), learning_motions(scn)
        )
        uv = simulate_images(
            K,
            scn.camera.pose.matrix(),
            poses,
            scn.model_points(),
            noise,
            np.random.default_rng(seed),
        )
    rendered = render_learning(
        scene, scn, poses, out, seed, bag, None if bag_storage is None else bag_storage.value
    )
    ids = scn.feature_ids()
    images = Images(**{role: ImageFeatures.from_arrays(ids, pts) for role, pts in uv.items()})
    target = out / "features.json"
    write_model(target, Features(images=images))
    typer.echo(f"wrote {target}: {len(ids)} features in {len(uv)} images ({', '.join(uv)})")
    for line in rendered:
        typer.echo(line)


def reconstruct(
    features: Annotated[Path, typer.Argument(help="Features file (JSON).")],
    out: Annotated[Path, typer.Option("--out", help="Params file to write (JSON).")],
    center: Annotated[
        CenterChoice,
        typer.Option(
            "--center",
            help="Point moved in a straight line: centroid, origin (needs rotated2) or "
            "paper (kappa = 0).",
        ),
    ] = CenterChoice.centroid,
    refine: Annotated[
        bool,
        typer.Option(
            "--refine",
            help="Refine by maximum likelihood over the rigid model (pixel reprojection error in "
            "every image). If it does not converge the command fails (exit 1, no output): rerun "
            "without --refine for the linear result.",
        ),
    ] = False,
) -> None:
    """Recover the projective motion parameters (paper §2.1-2.3) into a params file."""
    from vplan_cli.core.reconstruction import reconstruct as run
    from vplan_cli.io.features import Features
    from vplan_cli.io.files import read_model, write_model
    from vplan_cli.io.params import Params, RefinementReport

    feats = read_model(features, Features)
    images = {role: img.as_dict() for role, img in feats.roles().items()}
    with about(features):
        rec = run(images, center.value)
        report = None
        if refine:
            from vplan_cli.core.refinement import refine_reconstruction, usable_images

            rec, report = refine_reconstruction(rec.ids, usable_images(images, rec.ids), rec)
    params = Params.of(rec)
    if report is not None:
        summary = RefinementReport.of(report)
        params = params.model_copy(update={"refined": True, "refinement": summary})
    write_model(out, params)
    worst = max(params.fits.items(), key=lambda kv: kv[1].residual_max_px)
    refined = (
        ""
        if report is None
        else f", refined: RMS {report.initial_rms_px:.3g} -> {report.final_rms_px:.3g} px"
    )
    typer.echo(
        f"wrote {out}: {len(params.ids)} features, centre {params.center}, rotation "
        f"{params.rotation_angle_deg:.2f} deg, worst fit {worst[0]} "
        f"{worst[1].residual_max_px:.3g} px"
        f"{refined}"
    )


def plan(
    params: Annotated[Path, typer.Argument(help="Params file (JSON).")],
    points: Annotated[int, typer.Option("--points", help="Intermediate points N (steps 0..N+1).")],
    out: Annotated[Path, typer.Option("--out", help="Trajectory CSV to write.")],
) -> None:
    """Plan an image trajectory (eq. 14, 17, 28, 29) into a CSV."""
    import numpy as np

    from vplan_cli.core.planning import plan_image_trajectory, sigmas_for
    from vplan_cli.io.files import read_model
    from vplan_cli.io.params import Params
    from vplan_cli.io.trajectory import Trajectory, write_trajectory

    if points < 0:
        raise UsageError(f"must be >= 0, got {points}", "--points")
    prm = read_model(params, Params)
    sigmas = sigmas_for(points)
    with about(params):
        planned = plan_image_trajectory(sigmas=sigmas, **prm.arrays())
    ids = np.asarray(prm.ids)
    write_trajectory(
        out, Trajectory(sigmas=sigmas, ids=ids, uv=planned[..., :2], depths=planned[..., 2])
    )
    span = planned[..., :2].reshape(-1, 2)
    typer.echo(
        f"wrote {out}: {len(sigmas)} steps x {len(ids)} features, rotation "
        f"{prm.rotation_angle_deg:.2f} deg about the {prm.center} centre, image span "
        f"u [{span[:, 0].min():.1f}, {span[:, 0].max():.1f}] "
        f"v [{span[:, 1].min():.1f}, {span[:, 1].max():.1f}] px"
    )
