"""The simulate, reconstruct and plan commands."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from vplan_cli.cli.capture_cmd import BagStorageChoice
from vplan_cli.core.reconstruction import DEFAULT_CENTER, Center
from vplan_cli.errors import InputError, UsageError, about

CenterChoice = Center
"""``--center`` values (see README: why centroid is the default)."""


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
    fps: Annotated[
        float | None,
        typer.Option(
            "--fps",
            help="Record --bag as a continuous recording at this frame rate: the robot holds "
            "each learning pose and moves smoothly in between (for capture --still).",
        ),
    ] = None,
    hold: Annotated[
        float, typer.Option("--hold", help="With --fps: hold at each learning pose, s.")
    ] = 1.2,
    move: Annotated[
        float, typer.Option("--move", help="With --fps: smooth motion between poses, s.")
    ] = 1.0,
) -> None:
    """Simulate the learning images of a scene: DIR/features.json (exact projections + noise).

    A scene with markers is also rendered: DIR/<role>.png and DIR/capture.json (imaging noise
    and blur from the scene; --noise applies to features.json only), and with --bag a bag.
    """
    import numpy as np

    from vplan_cli.cli.capture_cmd import write_rendered
    from vplan_cli.io.files import read_model, write_model
    from vplan_cli.io.imagebag import storage_for
    from vplan_cli.io.scene import Scene
    from vplan_cli.pipeline import simulate as run

    if noise < 0 or not np.isfinite(noise):
        raise UsageError(f"must be a finite number >= 0, got {noise}", "--noise")
    scn = read_model(scene, Scene)
    if bag is None and bag_storage is not None:
        raise UsageError("needs --bag", "--bag-storage")
    if bag is not None and scn.markers is None:
        msg = f"scene {scn.name!r} has no markers: no images to record (only features.json)"
        raise InputError(msg, "--bag")
    storage = (
        None
        if bag is None
        else storage_for(bag, None if bag_storage is None else bag_storage.value)
    )
    with about(scene):
        sim = run(scn, noise, seed, warn=lambda _text: None)  # warned after writing
    if fps is not None and bag is None:
        raise UsageError("needs --bag", "--fps")
    recording = None if fps is None else (scn, fps, hold, move, seed)
    rendered = (
        []
        if sim.rendered is None
        else write_rendered(scene, sim.rendered, out, bag, storage, recording)
    )
    roles = list(sim.features.roles())
    target = out / "features.json"
    write_model(target, sim.features)
    n = len(sim.features.images.initial.points)
    typer.echo(f"wrote {target}: {n} features in {len(roles)} images ({', '.join(roles)})")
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
    ] = DEFAULT_CENTER,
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
    from vplan_cli.io.features import Features
    from vplan_cli.io.files import read_model, write_model
    from vplan_cli.pipeline import reconstruct as run

    feats = read_model(features, Features)
    with about(features):
        params = run(feats, center, refine)
    write_model(out, params)
    report = params.refinement
    worst = max(params.fits.items(), key=lambda kv: kv[1].residual_max_px)
    modulus = params.G01_complex_modulus
    refined = ""
    if report is not None:
        noise = report.noise_estimate_px
        refined = (
            f", refined: RMS {report.initial_rms_px:.3g} -> {report.final_rms_px:.3g} px "
            f"({report.start} start), noise estimate "
            f"{'-' if noise is None else f'{noise:.3g}'} px"
        )
    typer.echo(
        f"wrote {out}: {len(params.ids)} features, centre {params.center}, rotation "
        f"{params.rotation_angle_deg:.2f} deg, |G01 eigenvalues| "
        f"{'-' if modulus is None else f'{modulus:.4g}'}, worst fit {worst[0]} "
        f"{worst[1].residual_max_px:.3g} px"
        f"{refined}"
    )
    for warning in params.fit_warnings():
        typer.echo(f"warning: {out}: {warning}", err=True)


def plan(
    params: Annotated[Path, typer.Argument(help="Params file (JSON).")],
    points: Annotated[int, typer.Option("--points", help="Intermediate points N (steps 0..N+1).")],
    out: Annotated[Path, typer.Option("--out", help="Trajectory CSV to write.")],
    keep_in_view: Annotated[
        str | None,
        typer.Option(
            "--keep-in-view",
            help="WxH (e.g. 1280x1024) or 'auto' (the image size recorded with the features): "
            "if the default plan leaves this image or puts a feature behind the camera, search "
            "centres, timings and via poses for the shortest rigid plan that stays inside; also "
            "writes TRAJ.plan.json. Exit 1 if none exists.",
        ),
    ] = None,
    margin: Annotated[
        float,
        typer.Option("--margin", help="With --keep-in-view: stay this many px inside the edge."),
    ] = 0.0,
) -> None:
    """Plan an image trajectory (eq. 14, 17, 28, 29) into a CSV."""
    from vplan_cli.io.files import read_model
    from vplan_cli.io.params import Params
    from vplan_cli.io.trajectory import write_trajectory
    from vplan_cli.pipeline import plan as run

    if points < 0:
        raise UsageError(f"must be >= 0, got {points}", "--points")
    if keep_in_view is None and margin != 0.0:
        raise UsageError("needs --keep-in-view", "--margin")
    if keep_in_view is not None:
        _plan_in_view(params, points, out, keep_in_view, margin)
        return
    prm = read_model(params, Params)
    with about(params):
        traj = run(prm, points)
    write_trajectory(out, traj)
    span = traj.uv.reshape(-1, 2)
    typer.echo(
        f"wrote {out}: {len(traj.sigmas)} steps x {len(traj.ids)} features, rotation "
        f"{prm.rotation_angle_deg:.2f} deg about the {prm.center} centre, image span "
        f"u [{span[:, 0].min():.1f}, {span[:, 0].max():.1f}] "
        f"v [{span[:, 1].min():.1f}, {span[:, 1].max():.1f}] px"
    )


def _plan_in_view(params: Path, points: int, out: Path, size: str, margin: float) -> None:
    """``plan --keep-in-view``: the trajectory and its sidecar, committed together."""
    from vplan_cli.io.files import read_model, write_model
    from vplan_cli.io.inview import commit_together, parse_image_size, sidecar_path
    from vplan_cli.io.params import Params
    from vplan_cli.io.trajectory import write_trajectory
    from vplan_cli.pipeline import plan_in_view

    image_size = None
    if size.strip().lower() != "auto":
        try:
            image_size = parse_image_size(size)
        except ValueError as err:
            raise UsageError(str(err), "--keep-in-view") from None
    sidecar = sidecar_path(out)
    if params.resolve() in (out.resolve(), sidecar.resolve()):
        raise UsageError(f"would overwrite the input {params}", "--out")
    prm = read_model(params, Params)
    with about(params):
        if image_size is None and prm.image_size is None:
            msg = "auto: the params file records no image size (features not from images)"
            raise UsageError(f"{msg}; give it as WxH", "--keep-in-view")
        kept = plan_in_view(prm, points, image_size, margin, out.name)
    traj, record = kept.trajectory, kept.record
    commit_together(
        [
            (out, lambda tmp: write_trajectory(tmp, traj)),
            (sidecar, lambda tmp: write_model(tmp, record)),
        ]
    )
    chosen, d = record.chosen, record.default
    if record.searched:
        how = (
            f"the default plan leaves the image (feature id {d.feature_id} at step {d.step}: "
            + ("behind the camera" if d.behind_camera else f"margin {d.worst_margin_px:.1f} px")
            + f"); chose {record.timing.name}"
            + ("" if record.via is None else f" via {record.via.name}")
            + f", path {chosen.path_length_px:.0f} px (default {d.path_length_px:.0f} px)"
        )
    else:
        how = "the default plan stays in view"
    img = record.image
    typer.echo(
        f"wrote {out} and {sidecar}: {len(traj.sigmas)} steps x {len(traj.ids)} features in "
        f"{img.width}x{img.height} less {img.margin_px:g} px; {how}; worst margin "
        f"{chosen.worst_margin_px:.2f} px (feature id {chosen.feature_id}, step {chosen.step})"
    )
