"""The simulate, reconstruct and plan commands."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from vplan_cli import interrupts
from vplan_cli.cli.capture_cmd import BagStorageChoice
from vplan_cli.core.lens import DistortionTerms
from vplan_cli.core.reconstruction import DEFAULT_CENTER, Center
from vplan_cli.errors import DegenerateGeometryError, InputError, StageError, UsageError, about

if TYPE_CHECKING:
    from vplan_cli.io.features import Features
    from vplan_cli.io.scene import Scene

CenterChoice = Center
"""``--center`` values (see README: why centroid is the default)."""

MAX_POINTS = 1_000_000
"""``--points``: more intermediate images than a servo could ever follow."""

CSV_ROW_BYTES = 120
"""Memory and disk per trajectory row, bytes (six numbers at full precision, and their arrays)."""

RECONSTRUCT_BYTES = 24
"""Bytes per entry of reconstruct's dense 3N x (N + 12) systems: the matrix and the SVD's two."""

NOISE_BOUND_PX = 1e3
"""``--noise``: a pixel noise sigma beyond this is no image (the sensors are < 1e5 px)."""


@contextmanager
def _busy(text: str) -> Iterator[None]:
    """A spinner on stderr while long work runs (only when stderr is a terminal)."""
    if not sys.stderr.isatty():
        yield
        return
    from rich.console import Console

    with Console(stderr=True).status(text):
        yield


DEFAULT_HOLD_S = 1.2
DEFAULT_MOVE_S = 1.0
MAX_FPS = 1000.0
"""--fps bound, Hz (a fast machine-vision camera)."""
MAX_SEGMENT_S = 3600.0
"""--hold and --move bound, s."""
MAX_RECORDING_FRAMES = 1_000_000


def _check_recording(scene: Scene, fps: float, hold: float, move: float, bag: Path | None) -> None:
    """Bound the continuous recording's numbers, and its size by the free disk space.

    Raises:
        UsageError: a number out of its bound (naming the flag and the bound).
        StageError: the bag would not fit on its file system.
    """
    import math
    import shutil

    for value, flag, top in (
        (fps, "--fps", MAX_FPS),
        (hold, "--hold", MAX_SEGMENT_S),
        (move, "--move", MAX_SEGMENT_S),
    ):
        if not (math.isfinite(value) and 0 < value <= top):
            msg = f"must be in (0, {top:g}], got {value:g}"
            raise UsageError(msg, flag)
    cam = scene.camera
    if cam.width is None or cam.height is None or bag is None:
        return  # refused later, with the reason
    roles = 5 if scene.learning.rotation2 is not None else 4
    frames = math.floor(fps * (roles * hold + (roles - 1) * move)) + 1
    if frames > MAX_RECORDING_FRAMES:
        msg = (
            f"the recording would have {frames} frames (at most {MAX_RECORDING_FRAMES}): "
            "lower --fps, --hold or --move"
        )
        raise UsageError(msg, "--fps")
    need = frames * cam.width * cam.height  # mono8 Image messages
    place = Path(bag).absolute().parent
    while not place.exists() and place != place.parent:
        place = place.parent
    try:
        free = shutil.disk_usage(place).free
    except OSError:
        return
    if need > free:
        msg = (
            f"the recording needs about {need / 1e9:.3g} GB ({frames} frames of "
            f"{cam.width}x{cam.height}), {free / 1e9:.3g} GB are free there: lower --fps, "
            "--hold or --move"
        )
        raise StageError(msg, "--bag")


def simulate(
    scene: Annotated[Path, typer.Argument(metavar="SCENE", help="Scene file (JSON).")],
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
        float | None,
        typer.Option("--hold", help="With --fps: hold at each learning pose, s (default 1.2)."),
    ] = None,
    move: Annotated[
        float | None,
        typer.Option("--move", help="With --fps: smooth motion between poses, s (default 1.0)."),
    ] = None,
    omit_lens: Annotated[
        bool,
        typer.Option(
            "--omit-lens",
            help="Leave the scene camera's lens out of features.json (the points stay "
            "distorted): an uncalibrated camera, for reconstruct --refine --distortion.",
        ),
    ] = False,
) -> None:
    """Simulate the learning images of a scene: DIR/features.json (exact projections + noise).

    A scene whose camera has a lens (distortion_model, D) is seen and rendered through it,
    and features.json records the lens in its "camera" key (unless --omit-lens).

    A scene with markers is also rendered: DIR/<role>.png and DIR/capture.json (imaging noise
    and blur from the scene; --noise applies to features.json only), and with --bag a bag.
    """
    from vplan_cli.cli.capture_cmd import declare_rendered, write_rendered
    from vplan_cli.io.files import Outputs, read_model, write_model
    from vplan_cli.io.imagebag import storage_for
    from vplan_cli.io.scene import Scene
    from vplan_cli.pipeline import learning_poses_of
    from vplan_cli.pipeline import simulate as run

    if not (0 <= noise <= NOISE_BOUND_PX):
        msg = f"must be in [0, {NOISE_BOUND_PX:g}] px, got {noise}"
        raise UsageError(msg, "--noise")
    if not 0 <= seed < 2**63:
        msg = f"must be in [0, 2^63), got {seed}"
        raise UsageError(msg, "--seed")
    scn = read_model(scene, Scene)
    if bag is None and bag_storage is not None:
        msg = "needs --bag"
        raise UsageError(msg, "--bag-storage")
    if bag is not None and scn.markers is None:
        msg = f"scene {scn.name!r} has no markers: no images to record (only features.json)"
        raise InputError(msg, "--bag")
    storage = (
        None
        if bag is None
        else storage_for(bag, None if bag_storage is None else bag_storage.value)
    )
    if fps is not None and bag is None:
        msg_0 = "needs --bag"
        raise UsageError(msg_0, "--fps")
    for given, flag in ((hold, "--hold"), (move, "--move")):
        if given is not None and fps is None:
            msg_0 = "needs --fps (a continuous recording)"
            raise UsageError(msg_0, flag)
    hold = DEFAULT_HOLD_S if hold is None else hold
    move = DEFAULT_MOVE_S if move is None else move
    if fps is not None:
        _check_recording(scn, fps, hold, move, bag)
    recording = None if fps is None else (scn, fps, hold, move, seed)
    with Outputs(inputs=[scene]) as outs:
        target = outs.file(out / "features.json", "--out")
        if scn.markers is not None:
            with about(scene):
                roles = list(learning_poses_of(scn))
            declare_rendered(outs, roles, out, bag, storage)
        outs.check()
        with about(scene), _busy(f"simulating {scene.name}"):
            sim = run(scn, noise, seed, warn=lambda _text: None, omit_lens=omit_lens)
        rendered = (
            []
            if sim.rendered is None
            else write_rendered(scene, sim.rendered, out, bag, storage, recording, outs)
        )
        write_model(target, sim.features, outs)
        outs.commit()
        interrupts.finished()  # only the report is left
    roles = list(sim.features.roles())
    n = len(sim.features.images.initial.points)
    typer.echo(f"wrote {target}: {n} features in {len(roles)} images ({', '.join(roles)})")
    for line in rendered:
        typer.echo(line)


def reconstruct(
    features: Annotated[Path, typer.Argument(metavar="FEATURES", help="Features file (JSON).")],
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
            metavar="",
            help="Refine by maximum likelihood over the rigid model (pixel reprojection error in "
            "every image). If it does not converge the command fails (exit 1, no output): rerun "
            "without --refine for the linear result.",
        ),
    ] = False,
    distortion: Annotated[
        DistortionTerms | None,
        typer.Option(
            "--distortion",
            help="With --refine: also estimate radial lens terms (k1, or k1 and k2) about the "
            "estimated principal point, for features files without a camera lens; refused "
            "when the features span too little of the image to constrain them.",
        ),
    ] = None,
) -> None:
    """Recover the projective motion parameters (paper §2.1-2.3) into a params file."""
    from vplan_cli.core.memory import check_memory
    from vplan_cli.core.numerics import checked
    from vplan_cli.io.features import Features
    from vplan_cli.io.files import Outputs, read_model, write_model
    from vplan_cli.pipeline import reconstruct as run

    feats = read_model(features, Features)
    n = len(feats.images.initial.points)
    check_memory(
        RECONSTRUCT_BYTES * 3 * n * (12 + n),
        f"reconstructing {n} features (dense linear systems of 3N x (N + 12), eq. 21/24)",
        "use fewer features (a few dozen fix the motion)",
        str(features),
    )
    remedy = "check the features file (an outlier, or images that do not differ)"
    with Outputs(inputs=[features]) as outs:
        outs.file(out, "--out")
        outs.check()
        try:
            with (
                about(features),
                checked("reconstruction", remedy),
                _busy(f"reconstructing {n} features"),
            ):
                params = run(feats, center, refine, distortion)
        except DegenerateGeometryError as err:
            _blame_outlier(feats, err)
            raise
        write_model(out, params, outs)
        outs.commit()
        interrupts.finished()  # only the report is left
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
    if report is not None and report.distortion is not None and report.distortion_std:
        terms = ", ".join(
            f"k{j + 1} {k:.4g} ± {sd:.2g}"
            for j, (k, sd) in enumerate(zip(report.distortion, report.distortion_std, strict=True))
        )
        refined += f", lens {terms}"
    elif params.lens is not None:
        refined += f", points undistorted ({params.lens.distortion_model})"
    typer.echo(
        f"wrote {out}: {len(params.ids)} features, centre {params.center}, rotation "
        f"{params.rotation_angle_deg:.2f} deg, |G01 eigenvalues| "
        f"{'-' if modulus is None else f'{modulus:.4g}'}, worst fit {worst[0]} "
        f"{worst[1].residual_max_px:.3g} px"
        f"{refined}"
    )
    for warning in params.fit_warnings():
        typer.echo(f"warning: {out}: {warning}", err=True)


def _blame_outlier(feats: Features, err: DegenerateGeometryError) -> None:
    """Name the outlying feature when one is the likely cause of a degenerate reconstruction."""
    from vplan_cli.core.outliers import OUTLIER_FACTOR, far_points

    images = {role: img.as_dict() for role, img in feats.roles().items()}
    far = far_points(images)
    if far:
        role, fid, ratio = far[0]
        u, v = images[role][fid]
        msg = (
            f"images.{role}: feature {fid} at ({u:.6g}, {v:.6g}) px is {ratio:.3g} times as "
            f"far from the image's median point as the median feature (> {OUTLIER_FACTOR:g}): "
            f"an outlier? fix or remove it ({err.message})"
        )
        raise InputError(msg, err.source) from None


def plan(
    params: Annotated[Path, typer.Argument(metavar="PARAMS", help="Params file (JSON).")],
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
    from vplan_cli.core.memory import check_memory
    from vplan_cli.core.numerics import checked, require_finite
    from vplan_cli.io.common import PIXEL_BOUND
    from vplan_cli.io.files import Outputs, read_model
    from vplan_cli.io.params import Params
    from vplan_cli.io.trajectory import write_trajectory
    from vplan_cli.pipeline import plan as run

    if not 0 <= points <= MAX_POINTS:
        msg = f"must be in [0, {MAX_POINTS}], got {points}"
        raise UsageError(msg, "--points")
    if keep_in_view is None and margin != 0.0:
        msg = "needs --keep-in-view"
        raise UsageError(msg, "--margin")
    if keep_in_view is not None:
        _plan_in_view(params, points, out, keep_in_view, margin)
        return
    prm = read_model(params, Params)
    remedy = "the params are not a usable reconstruction: rerun vplan reconstruct"
    with Outputs(inputs=[params]) as outs:
        outs.file(out, "--out")
        outs.check()
        check_memory(
            (points + 2) * len(prm.ids) * CSV_ROW_BYTES,
            f"a trajectory of {points + 2} steps x {len(prm.ids)} features",
            "plan fewer --points",
            "--points",
        )
        with about(params), checked("planning", remedy):
            traj = run(prm, points)
            require_finite(traj.uv, PIXEL_BOUND, "planned waypoints (px)", remedy)
        write_trajectory(out, traj, outs)
        outs.commit()
        interrupts.finished()  # only the report is left
    span = traj.uv.reshape(-1, 2)
    typer.echo(
        f"wrote {out}: {len(traj.sigmas)} steps x {len(traj.ids)} features, rotation "
        f"{prm.rotation_angle_deg:.2f} deg about the {prm.center} centre, image span "
        f"u [{span[:, 0].min():.1f}, {span[:, 0].max():.1f}] "
        f"v [{span[:, 1].min():.1f}, {span[:, 1].max():.1f}] px"
    )


def _plan_in_view(params: Path, points: int, out: Path, size: str, margin: float) -> None:
    """``plan --keep-in-view``: the trajectory and its sidecar, committed together."""
    from vplan_cli.io.files import Outputs, read_model, write_model
    from vplan_cli.io.inview import parse_image_size, sidecar_path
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
    prm = read_model(params, Params)
    with Outputs(inputs=[params]) as outs:
        outs.file(out, "--out")
        outs.file(sidecar, "--out")
        outs.check()
        with about(params):
            if image_size is None and prm.image_size is None:
                msg = "auto: the params file records no image size (features not from images)"
                msg_0 = f"{msg}; give it as WxH"
                raise UsageError(msg_0, "--keep-in-view")
            kept = plan_in_view(prm, points, image_size, margin, out.name)
        traj, record = kept.trajectory, kept.record
        write_trajectory(out, traj, outs)
        write_model(sidecar, record, outs)
        outs.commit()
        interrupts.finished()  # only the report is left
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
