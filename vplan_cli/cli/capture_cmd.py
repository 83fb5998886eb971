"""The capture and extract commands, and the image path of ``vplan simulate``.

``capture`` picks learning frames out of a recorded bag into ``DIR/capture.json`` + images;
``extract`` finds the AprilTag centres in them (a features file); ``simulate`` calls
:func:`render_learning` to render the frames of a scene with markers (and record a bag).
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from vplan_cli.errors import InputError, UsageError, about

if TYPE_CHECKING:
    import numpy as np

    from vplan_cli.io.imagebag import Progress
    from vplan_cli.io.scene import Scene

SIM_EPOCH_NS = 1_700_000_000 * 1_000_000_000
"""Header stamp of the first simulated frame."""

SIM_PERIOD_NS = 2_000_000_000
"""Time between simulated frames in a recorded bag (2 s: the robot moving between poses)."""


class BagStorageChoice(StrEnum):
    """``--bag-storage`` values for ROS2 bags (a ``*.bag`` path is always ROS1)."""

    mcap = "mcap"
    sqlite3 = "sqlite3"


class RefinementChoice(StrEnum):
    """``--refine`` values of ``vplan extract``."""

    edges = "edges"
    subpix = "subpix"
    apriltag = "apriltag"
    contour = "contour"
    none = "none"


def _warn(text: str) -> None:
    typer.echo(f"warning: {' '.join(text.split())}", err=True)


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


def render_learning(
    scene_path: Path,
    scn: Scene,
    poses: dict[str, np.ndarray],
    out: Path,
    seed: int,
    bag: Path | None,
    bag_storage: str | None,
) -> list[str]:
    """Render the learning images of a scene with markers; write them, capture.json, the bag.

    The simulated robot is moved through the learning poses first (every pose must be
    reachable within the joint limits); the joints are kept in capture.json.

    A tag not wholly inside the image, or overlapping another, is a warning on stderr (the
    images are still written: ``vplan extract`` will then name the missing tags).

    Returns:
        Report lines for the user (empty when the scene has no markers and no bag was asked).

    Raises:
        InputError: ``--bag`` for a scene without markers, no sensor size, ``q_initial``
            not at the initial pose, a pose out of reach, a tag behind the camera or
            showing its back.
        UsageError: ``--bag-storage`` without ``--bag``.
    """
    import numpy as np

    from vplan_cli.core.rendering import (
        render_tags,
        robot_through_poses,
        sensor_image,
        tag_models,
        tag_views,
        visibility_problems,
    )
    from vplan_cli.io.capture import (
        CapturedImage,
        CaptureSource,
        capture_of,
        encode_png,
        write_capture,
    )
    from vplan_cli.io.imagebag import IMAGE_TOPIC, Frame, storage_for, write_image_bag

    if bag is None and bag_storage is not None:
        raise UsageError("needs --bag", "--bag-storage")
    if scn.markers is None:
        if bag is not None:
            msg = f"scene {scn.name!r} has no markers: no images to record (only features.json)"
            raise InputError(msg, "--bag")
        return []
    storage = storage_for(bag, bag_storage) if bag is not None else None
    cam = scn.camera
    with about(scene_path):
        if cam.width is None or cam.height is None:
            raise InputError("camera.width and camera.height are needed to render the markers")
        joints: dict[str, np.ndarray] = {}
        if scn.robot is not None:
            joints = robot_through_poses(
                np.asarray(scn.robot.q_initial),
                poses,
                scn.robot.limits(),
                scn.robot.remove_pedestal,
            )
        markers = scn.markers
        ids = scn.feature_ids()
        models = tag_models(ids, scn.model_points(), *scn.tag_axes(), markers.size_m)
        imaging = scn.imaging
        K = np.asarray(cam.K, dtype=float)
        bTc = cam.pose.matrix()
        rng = np.random.default_rng([seed, 1])
        images: dict[str, np.ndarray] = {}
        warnings: list[str] = []
        for role, bTe in poses.items():
            with about(f"{scene_path}: image {role}"):
                views = tag_views(K, bTc, bTe, models, markers.quiet_zone_cells)
            warnings += [
                f"{scene_path}: image {role}: {p}"
                for p in visibility_problems(cam.width, cam.height, views)
            ]
            irradiance = render_tags(
                cam.width,
                cam.height,
                views,
                imaging.background_grey if imaging else 128,
                imaging.supersample if imaging else 8,
            )
            images[role] = sensor_image(
                irradiance,
                imaging.blur_px if imaging else 0.0,
                imaging.noise_grey if imaging else 0.0,
                rng,
            )
    stamps = {role: SIM_EPOCH_NS + k * SIM_PERIOD_NS for k, role in enumerate(images)}
    if bag is not None:
        assert storage is not None
        frames = [
            Frame(image=img, stamp_ns=stamps[role], sensor_size=(cam.width, cam.height), K=K)
            for role, img in images.items()
        ]
        write_image_bag(bag, frames, storage)
    entries = {
        role: CapturedImage(
            file=f"{role}.png",
            width=cam.width,
            height=cam.height,
            encoding="mono8",
            index=k,
            stamp_ns=stamps[role],
            bag_time_s=(stamps[role] - SIM_EPOCH_NS) / 1e9,
            joints=joints[role].tolist() if role in joints else None,
        )
        for k, role in enumerate(images)
    }
    source = CaptureSource(
        kind="simulation",
        scene=str(scene_path),
        bag=None if bag is None else str(bag),
        storage=storage,
        topic=IMAGE_TOPIC if bag is not None else None,
        message_type="sensor_msgs/msg/Image" if bag is not None else None,
    )
    target = write_capture(
        out,
        capture_of(entries, source),
        {e.file: encode_png(images[r]) for r, e in entries.items()},
    )
    for text in warnings:
        _warn(text)
    lines = [
        f"wrote {target}: {len(images)} rendered {cam.width}x{cam.height} images "
        f"({', '.join(images)})"
    ]
    if bag is not None:
        spec = " ".join(f"--frame {role}={k}" for k, role in enumerate(images))
        lines.append(
            f"wrote {bag} ({storage}): {IMAGE_TOPIC} (Image), {IMAGE_TOPIC}/compressed (png), "
            f"/camera/camera_info; capture with: {spec}"
        )
    return lines


# ----------------------------------------------------------------------------------------
# capture


def _parse_frames(frames: list[str]) -> dict[str, object]:
    from vplan_cli.io.features import ROLES
    from vplan_cli.io.imagebag import FrameSpec

    specs: dict[str, object] = {}
    for item in frames:
        role, sep, text = item.partition("=")
        role = role.strip()
        if not sep:
            raise UsageError(
                f"expected ROLE=SPEC (initial=3 or initial=@12.5), got {item!r}", "--frame"
            )
        if role not in ROLES:
            raise UsageError(
                f"unknown role {role!r} in {item!r} (roles: {', '.join(ROLES)})", "--frame"
            )
        if role in specs:
            raise UsageError(f"role {role!r} given twice", "--frame")
        try:
            specs[role] = FrameSpec.parse(text)
        except ValueError as err:
            raise UsageError(f"{role}: {err}", "--frame") from None
    missing = [r for r in ("initial", "translated", "desired") if r not in specs]
    if missing:
        raise UsageError(
            f"need frames for {', '.join(missing)} (initial, translated, desired required)",
            "--frame",
        )
    return specs


def capture(
    bag: Annotated[
        Path,
        typer.Argument(
            help="Recorded bag: ROS1 *.bag, ROS2 directory (mcap or sqlite3), *.mcap or *.db3."
        ),
    ],
    topic: Annotated[
        str, typer.Option("--topic", help="Image topic (sensor_msgs/Image or CompressedImage).")
    ],
    frame: Annotated[
        list[str],
        typer.Option(
            "--frame",
            help="ROLE=SPEC: a 0-based message index (initial=3) or @seconds from the bag's "
            "start (initial=@12.5). Repeat per role.",
        ),
    ],
    out: Annotated[Path, typer.Option("--out", help="Output directory (images + capture.json).")],
    camera_info: Annotated[
        str | None,
        typer.Option(
            "--camera-info", help="CameraInfo topic: ROI offsets of each frame (nearest in time)."
        ),
    ] = None,
) -> None:
    """Pick the learning frames out of a recorded bag: DIR/<role>.png|jpg + DIR/capture.json."""
    from vplan_cli.io.capture import (
        CameraRecord,
        CapturedImage,
        CaptureSource,
        Roi,
        capture_of,
        encode_png,
        write_capture,
    )
    from vplan_cli.io.imagebag import FrameSpec, read_bag_frames

    specs = {
        role: spec for role, spec in _parse_frames(frame).items() if isinstance(spec, FrameSpec)
    }
    with _progress_bar(f"reading {bag.name}") as progress:
        read = read_bag_frames(bag, topic, specs, camera_info, progress)
    entries = {}
    files = {}
    for role, got in read.frames.items():
        if got.encoded is not None:
            name = f"{role}.{'png' if got.encoding == 'png' else 'jpg'}"
            files[name] = got.encoded
        else:
            name = f"{role}.png"
            files[name] = encode_png(got.image)
        cam = got.camera
        entries[role] = CapturedImage(
            file=name,
            width=int(got.image.shape[1]),
            height=int(got.image.shape[0]),
            encoding=got.encoding,
            roi=Roi(x_offset=got.roi_offset[0], y_offset=got.roi_offset[1]),
            index=got.index,
            stamp_ns=got.stamp_ns,
            bag_time_s=got.bag_time_s,
            camera=None
            if cam is None
            else CameraRecord(
                width=cam.width,
                height=cam.height,
                K=None if cam.K is None else cam.K.tolist(),
                distortion_model=cam.distortion_model,
                D=list(cam.D),
                frame_id=cam.frame_id,
            ),
        )
    source = CaptureSource(
        kind="bag",
        bag=str(bag),
        storage=read.storage,
        topic=topic,
        message_type=read.message_type,
        camera_info_topic=camera_info,
    )
    target = write_capture(out, capture_of(entries, source), files)
    picked = ", ".join(f"{r}=#{f.index} @{f.bag_time_s:.3f}s" for r, f in read.frames.items())
    typer.echo(
        f"wrote {target}: {len(entries)} frames of {read.message_count} on {topic} "
        f"({read.storage}): {picked}"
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
    ] = RefinementChoice.edges,
) -> None:
    """Find the AprilTag 36h11 centres (diagonal intersections) in every image: a features file."""
    import numpy as np

    from vplan_cli.core.detection import detect_tags, to_grey
    from vplan_cli.io.capture import load_image, read_capture
    from vplan_cli.io.features import Features, ImageFeatures, Images
    from vplan_cli.io.files import write_model

    cap = read_capture(capture_file)
    centres: dict[str, dict[int, np.ndarray]] = {}
    for role, entry in cap.roles().items():
        image = load_image(capture_file, role, entry)
        with about(capture_file):
            found = detect_tags(to_grey(image), refine.value)
        if found.duplicates:
            dup = list(found.duplicates)
            msg = f"images.{role} ({entry.file}): tag ids {dup} detected more than once"
            raise InputError(msg, capture_file)
        if not found.corners:
            raise InputError(
                f"images.{role} ({entry.file}): no AprilTag 36h11 tag found", capture_file
            )
        offset = np.array([entry.roi.x_offset, entry.roi.y_offset], dtype=float)
        with about(capture_file):
            centres[role] = {i: c + offset for i, c in found.centres().items()}
    every = set().union(*(set(c) for c in centres.values()))
    missing = {role: sorted(every - set(c)) for role, c in centres.items() if every - set(c)}
    if missing:
        files = cap.roles()
        listing = "; ".join(f"{files[r].file} ({r}) lacks ids {ids}" for r, ids in missing.items())
        if not allow_missing:
            raise InputError(
                f"tags not found in every image: {listing} (--allow-missing drops them)",
                capture_file,
            )
        dropped = sorted(set().union(*(set(v) for v in missing.values())))
        _warn(f"{capture_file}: dropped tags {dropped} from every image: {listing}")
        centres = {r: {i: p for i, p in c.items() if i not in dropped} for r, c in centres.items()}
    ids = np.array(sorted(every - {i for v in missing.values() for i in v}), dtype=int)
    if ids.size == 0:
        raise InputError("no tag is found in every image", capture_file)
    images = Images(
        **{
            r: ImageFeatures.from_arrays(ids, np.array([c[int(i)] for i in ids]))
            for r, c in centres.items()
        }
    )
    write_model(out, Features(images=images))
    typer.echo(
        f"wrote {out}: {len(ids)} tags (ids {ids.tolist()}) in {len(centres)} images "
        f"({', '.join(centres)})"
    )
