"""The capture and extract commands, and the image path of ``vplan simulate``.

``capture`` picks learning frames out of a recorded bag into ``DIR/capture.json`` + images;
``extract`` finds the AprilTag centres in them (a features file); ``simulate`` calls
:func:`write_rendered` to write the frames rendered from a scene with markers (and a bag).
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from vplan_cli import interrupts
from vplan_cli.core.detection import Refinement
from vplan_cli.core.stills import MIN_STILL_S, STILL_TOLERANCE_PX
from vplan_cli.errors import UsageError, about

if TYPE_CHECKING:
    from vplan_cli.io.files import Outputs
    from vplan_cli.io.imagebag import BagStorage, Frame, Progress
    from vplan_cli.io.scene import Scene
    from vplan_cli.pipeline import RenderedLearning


class BagStorageChoice(StrEnum):
    """``--bag-storage`` values for ROS2 bags (a ``*.bag`` path is always ROS1)."""

    mcap = "mcap"
    sqlite3 = "sqlite3"


RefinementChoice = Refinement
"""``--refine`` values of ``vplan extract``."""


def _warn(text: str) -> None:
    typer.echo(f"warning: {' '.join(text.split())}", err=True)


def _warn_once(source: str, problems: list[str], what: str, shown: int = 3) -> None:
    """Many problems of one kind as one warning line: the count and the first few."""
    if not problems:
        return
    head = "; ".join(problems[:shown])
    more = f" (and {len(problems) - shown} more)" if len(problems) > shown else ""
    count = f"{len(problems)} {what}{'s' if len(problems) > 1 else ''}"
    _warn(f"{source}: {count}: {head}{more}")


@contextmanager
def _progress_bar(description: str) -> Iterator[Progress]:
    """A rich progress bar on stderr (hidden when stderr is not a terminal)."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,
        disable=not sys.stderr.isatty(),
    )
    with bar:
        task = bar.add_task(description, total=None)

        def update(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        yield update


# ----------------------------------------------------------------------------------------
# simulate: the image path


def declare_rendered(
    outs: Outputs, roles: list[str], out: Path, bag: Path | None, storage: BagStorage | None
) -> None:
    """Declare the files :func:`write_rendered` writes: DIR/ROLE.png, DIR/capture.json, the bag."""
    from vplan_cli.io.capture import CAPTURE_NAME
    from vplan_cli.io.files import is_ros2_bag_dir

    for role in roles:
        outs.file(out / f"{role}.png", "--out")
    outs.file(out / CAPTURE_NAME, "--out")
    if bag is not None and storage == "ros1":
        outs.file(bag, "--bag")
    elif bag is not None:
        outs.tree(bag, "ROS2 bag", is_ros2_bag_dir, "--bag")


def write_rendered(
    scene_path: Path,
    rendered: RenderedLearning,
    out: Path,
    bag: Path | None,
    storage: BagStorage | None,
    recording: tuple[Scene, float, float, float, int] | None = None,
    outs: Outputs | None = None,
) -> list[str]:
    """Write the rendered images, capture.json and the bag of ``vplan simulate``; warn.

    With ``recording`` = (scene, fps, hold s, move s, seed) the bag is a continuous
    recording of the learning poses (``pipeline.recording_frames``), rendered frame by frame.
    With ``outs`` everything is staged in that transaction (the caller commits).

    Returns:
        Report lines for the user.
    """
    from vplan_cli.io.capture import write_capture
    from vplan_cli.io.imagebag import IMAGE_TOPIC, write_image_bag

    if bag is not None and recording is not None:
        from vplan_cli.pipeline import recording_frames, recording_length

        assert storage is not None
        scene, fps, hold, move, seed = recording
        with about(scene_path):
            total = recording_length(scene, fps, hold, move)
            frames = recording_frames(scene, fps, hold, move, seed)
            with _progress_bar(f"recording {bag.name}") as progress:

                def counted() -> Iterator[Frame]:
                    for n, item in enumerate(frames):
                        progress(n + 1, total)
                        yield item

                write_image_bag(bag, counted(), storage, compressed_topic=None, outputs=outs)
    elif bag is not None:
        assert storage is not None
        write_image_bag(bag, rendered.frames(), storage, outputs=outs)
    target = write_capture(
        out, rendered.capture(scene_path, bag, storage), rendered.png_files(), outs
    )
    _warn_once(str(scene_path), list(rendered.warnings), "tag visibility problem")
    roles = list(rendered.images)
    lines = [
        f"wrote {target}: {len(roles)} rendered {rendered.width}x{rendered.height} images "
        f"({', '.join(roles)})"
    ]
    if bag is not None and recording is not None:
        _, fps, hold, move, _ = recording
        lines.append(
            f"wrote {bag} ({storage}): a continuous recording at {fps:g} Hz, holds of {hold:g} s, "
            f"moves of {move:g} s, {IMAGE_TOPIC} (Image), /camera/camera_info; capture with: "
            f"--still {','.join(roles)}"
        )
    elif bag is not None:
        spec = " ".join(f"--frame {role}={k}" for k, role in enumerate(roles))
        lines.append(
            f"wrote {bag} ({storage}): {IMAGE_TOPIC} (Image), {IMAGE_TOPIC}/compressed (png), "
            f"/camera/camera_info; capture with: {spec}"
        )
    return lines


# ----------------------------------------------------------------------------------------
# capture


def _parse_frames(frames: list[str]) -> dict[str, object]:
    from vplan_cli.io.features import REQUIRED_ROLES, ROLES
    from vplan_cli.io.imagebag import FrameSpec

    specs: dict[str, object] = {}
    for item in frames:
        role, sep, text = item.partition("=")
        role = role.strip()
        if not sep:
            msg = f"expected ROLE=SPEC (initial=3 or initial=@12.5), got {item!r}"
            raise UsageError(msg, "--frame")
        if role not in ROLES:
            msg = f"unknown role {role!r} in {item!r} (roles: {', '.join(ROLES)})"
            raise UsageError(msg, "--frame")
        if role in specs:
            msg = f"role {role!r} given twice"
            raise UsageError(msg, "--frame")
        try:
            specs[role] = FrameSpec.parse(text)
        except ValueError as err:
            msg = f"{role}: {err}"
            raise UsageError(msg, "--frame") from None
    missing = [r for r in REQUIRED_ROLES if r not in specs]
    if missing:
        msg = f"need frames for {', '.join(missing)} (initial, translated, desired required)"
        raise UsageError(msg, "--frame")
    return specs


def capture(
    bag: Annotated[
        Path,
        typer.Argument(
            metavar="BAG",
            help="Recorded bag: ROS1 *.bag, ROS2 directory (mcap or sqlite3), *.mcap or *.db3.",
        ),
    ],
    topic: Annotated[
        str, typer.Option("--topic", help="Image topic (sensor_msgs/Image or CompressedImage).")
    ],
    out: Annotated[Path, typer.Option("--out", help="Output directory (images + capture.json).")],
    frame: Annotated[
        list[str] | None,
        typer.Option(
            "--frame",
            metavar="ROLE=SPEC",
            help="ROLE=SPEC: a 0-based message index (initial=3) or @seconds from the bag's "
            "start (initial=@12.5). Repeat per role.",
        ),
    ] = None,
    still: Annotated[
        str | None,
        typer.Option(
            "--still",
            help="ROLE,ROLE,...: find the recording's still segments and assign them in time "
            "order to these roles (instead of --frame); extract averages each segment.",
        ),
    ] = None,
    min_still: Annotated[
        float,
        typer.Option("--min-still", help="Shortest hold that is a still segment, s (--still)."),
    ] = MIN_STILL_S,
    still_tolerance: Annotated[
        float,
        typer.Option(
            "--still-tolerance",
            help="Largest frame-to-frame motion of a tag centre that is still noise, px.",
        ),
    ] = STILL_TOLERANCE_PX,
    camera_info: Annotated[
        str | None,
        typer.Option(
            "--camera-info", help="CameraInfo topic: ROI offsets of each frame (nearest in time)."
        ),
    ] = None,
) -> None:
    """Pick the learning frames out of a recorded bag: DIR/<role>.png|jpg + DIR/capture.json."""
    if still is not None:
        if frame:
            msg = "give --frame or --still, not both"
            raise UsageError(msg, "--still")
        _capture_still(bag, topic, still, out, camera_info, min_still, still_tolerance)
        return
    if not frame:
        msg = "need --frame ROLE=SPEC per role, or --still ROLE,ROLE,..."
        raise UsageError(msg, "--frame")
    from vplan_cli.io.capture import CAPTURE_NAME, write_capture
    from vplan_cli.io.files import Outputs
    from vplan_cli.io.imagebag import FrameSpec
    from vplan_cli.pipeline import capture as run

    specs = {
        role: spec for role, spec in _parse_frames(frame).items() if isinstance(spec, FrameSpec)
    }
    with Outputs(inputs=[bag]) as outs:
        outs.file(out / CAPTURE_NAME, "--out")
        outs.check()
        with _progress_bar(f"reading {bag.name}") as progress:
            got = run(bag, topic, specs, camera_info, progress)
        for name in got.files:
            outs.file(out / name, "--out")
        target = write_capture(out, got.capture, got.files, outs)
        outs.commit()
        interrupts.finished()  # only the report is left
    read = got.read
    picked = ", ".join(f"{r}=#{f.index} @{f.bag_time_s:.3f}s" for r, f in read.frames.items())
    typer.echo(
        f"wrote {target}: {len(got.files)} frames of {read.message_count} on {topic} "
        f"({read.storage}): {picked}"
    )


def _capture_still(
    bag: Path,
    topic: str,
    still: str,
    out: Path,
    camera_info: str | None,
    min_still: float,
    tolerance: float,
) -> None:
    from vplan_cli.io.still_capture import parse_still_roles
    from vplan_cli.pipeline import capture_still

    roles = parse_still_roles(still)
    with _progress_bar(f"scanning {bag.name}") as progress:
        done = capture_still(bag, topic, roles, out, camera_info, min_still, tolerance, progress)
    listing = ", ".join(
        f"{role} {seg.describe()} ({seg.frame_count} frames)" for role, seg in done.segments.items()
    )
    typer.echo(
        f"wrote {done.target}: {len(done.segments)} still segments of "
        f"{done.info.message_count} frames on {topic} ({done.info.storage}): {listing}"
    )


# ----------------------------------------------------------------------------------------
# extract


def extract(
    capture_file: Annotated[
        Path, typer.Argument(metavar="CAPTURE", help="DIR/capture.json (from capture or simulate).")
    ],
    out: Annotated[Path, typer.Option("--out", help="Features file to write (JSON).")],
    allow_missing: Annotated[
        bool,
        typer.Option(
            "--allow-missing",
            metavar="",
            help="Drop tags missing from some image from every image (warn) instead of failing.",
        ),
    ] = False,
    refine: Annotated[
        RefinementChoice,
        typer.Option(
            "--refine",
            help="Corner refinement: edges (line fits to the tag sides), or OpenCV's subpix, "
            "apriltag, contour, none.",
        ),
    ] = Refinement.edges,
) -> None:
    """Find the AprilTag 36h11 centres (diagonal intersections) in every image: a features file."""
    from vplan_cli.io.capture import read_capture
    from vplan_cli.io.files import Outputs, write_model
    from vplan_cli.pipeline import extract as run
    from vplan_cli.pipeline import load_frames

    cap = read_capture(capture_file)
    with Outputs(inputs=[capture_file]) as outs:
        outs.file(out, "--out")
        for entry in cap.roles().values():
            for file in entry.frame_files():
                outs.input(capture_file.parent / file)
        outs.check()
        with about(capture_file):
            images = load_frames(capture_file, cap)
            found = run(
                cap,
                images,
                refine,
                allow_missing,
                warn=lambda text: _warn(f"{capture_file}: {text}"),
            )
        write_model(out, found.features, outs)
        outs.commit()
        interrupts.finished()  # only the report is left
    ids = found.ids
    roles = list(found.features.roles())
    typer.echo(
        f"wrote {out}: {len(ids)} tags (ids {ids.tolist()}) in {len(roles)} images "
        f"({', '.join(roles)})"
    )
