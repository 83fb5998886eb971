"""The capture file: the learning images by role, where they came from, and their ROI offsets.

``DIR/capture.json`` is written by ``vplan capture`` (frames picked from a recorded bag)
and by ``vplan simulate`` (rendered frames); ``vplan extract`` reads it. Image files are
named relative to the JSON file.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path, PurePosixPath
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, FiniteFloat, field_validator, model_validator

from vplan_cli.errors import InputError, StageError
from vplan_cli.io.common import SENSOR_BOUND, Matrix3, Model, Radians
from vplan_cli.io.features import REQUIRED_ROLES, ImageSize, Role, RoleImages
from vplan_cli.io.files import Outputs, c_library_stderr, read_model

CAPTURE_NAME = "capture.json"

Offset = Annotated[int, Field(ge=0, lt=SENSOR_BOUND)]
Side = Annotated[int, Field(gt=0, le=SENSOR_BOUND)]
Count = Annotated[int, Field(ge=0, lt=2**63)]
Seconds = Annotated[float, Field(ge=-1e10, le=1e10, allow_inf_nan=False)]


class Roi(Model):
    """Region of interest of the sensor the image was read from (``sensor_msgs/RegionOfInterest``).

    Image pixel ``(u, v)`` is full-sensor pixel ``(u + x_offset, v + y_offset)``.
    """

    x_offset: Offset = 0
    y_offset: Offset = 0


class CameraRecord(Model):
    """What a ``sensor_msgs/CameraInfo`` message (or a simulated camera) says about the sensor."""

    width: Annotated[int, Field(ge=0, le=SENSOR_BOUND)] | None = Field(
        default=None, description="full sensor width, px"
    )
    height: Annotated[int, Field(ge=0, le=SENSOR_BOUND)] | None = Field(
        default=None, description="full sensor height, px"
    )
    K: Matrix3 | None = Field(
        default=None, description="intrinsics as recorded (not used by the planner)"
    )
    distortion_model: str | None = None
    D: Annotated[list[FiniteFloat], Field(max_length=64)] | None = None
    frame_id: str | None = None


class FrameRoi(Model):
    """One frame's size and its place on the sensor (a camera ROI that changes in a segment)."""

    width: Side
    height: Side
    x_offset: Offset = 0
    y_offset: Offset = 0


class StillSegmentRecord(Model):
    """The still segment of a continuous recording that a role's frames come from."""

    start_s: FiniteFloat = Field(description="time of its first frame from the bag's start, s")
    end_s: FiniteFloat = Field(description="time of its last frame, s")
    frame_count: Annotated[int, Field(ge=1)]
    first_index: Annotated[int, Field(ge=0)] = Field(description="0-based message index")
    frames: list[str] = Field(
        description="every frame's image file, relative to the capture file, in time order "
        "(the first is the image's ``file``); extract averages them"
    )
    frame_rois: list[FrameRoi] | None = Field(
        default=None,
        description="only when the camera ROI changes within the segment: every frame's size "
        "and ROI offsets, in the order of ``frames`` (extract puts each frame's centres in "
        "full-sensor pixels with its own offsets); absent: every frame is the image's "
        "``width``, ``height`` and ``roi``",
    )

    @model_validator(mode="after")
    def _one_roi_per_frame(self) -> StillSegmentRecord:
        if self.frame_rois is not None and len(self.frame_rois) != len(self.frames):
            msg = f"frame_rois has {len(self.frame_rois)} entries for {len(self.frames)} frames"
            raise ValueError(msg)
        return self

    @field_validator("frames")
    @classmethod
    def _relative_frames(cls, frames: list[str]) -> list[str]:
        for file in frames:
            path = PurePosixPath(file)
            if not file or path.is_absolute() or ".." in path.parts:
                msg = f"must be paths inside the capture's directory, got {file!r}"
                raise ValueError(msg)
        return frames


class CapturedImage(Model):
    """One learning image."""

    file: str = Field(max_length=4096, description="image file, relative to the capture file")
    width: Side
    height: Side
    encoding: str = Field(description="as received: mono8, bgr8, rgb8, png or jpeg")
    roi: Roi = Field(default_factory=Roi)
    index: Count | None = Field(None, description="0-based message index on the topic")
    stamp_ns: Annotated[int, Field(ge=-(2**63), lt=2**63)] | None = Field(
        default=None, description="header stamp, ns"
    )
    bag_time_s: Seconds | None = Field(default=None, description="log time from the bag's start, s")
    camera: CameraRecord | None = Field(
        default=None, description="the CameraInfo nearest in time, if any"
    )
    joints: Annotated[list[Radians], Field(max_length=64)] | None = Field(
        default=None, description="simulated robot joints, rad"
    )
    segment: StillSegmentRecord | None = Field(
        default=None, description="capture --still: the still segment of this role"
    )

    def frame_files(self) -> list[str]:
        """The image files of this role: every frame of its segment, else ``file`` alone."""
        return list(self.segment.frames) if self.segment is not None else [self.file]

    def frame_rois(self) -> list[FrameRoi]:
        """Every frame's size and ROI offsets, in the order of :meth:`frame_files`."""
        seg = self.segment
        if seg is not None and seg.frame_rois is not None:
            return list(seg.frame_rois)
        own = FrameRoi(
            width=self.width,
            height=self.height,
            x_offset=self.roi.x_offset,
            y_offset=self.roi.y_offset,
        )
        return [own] * len(self.frame_files())

    @field_validator("file")
    @classmethod
    def _relative(cls, file: str) -> str:
        path = PurePosixPath(file)
        if not file or path.is_absolute() or ".." in path.parts:
            msg = f"must be a path inside the capture's directory, got {file!r}"
            raise ValueError(msg)
        return file


class CaptureImages(RoleImages[CapturedImage]):
    """The images by role; ``initial``, ``translated`` and ``desired`` are required."""


class CaptureSource(Model):
    """Where the frames came from."""

    kind: Literal["bag", "simulation"]
    bag: str | None = None
    storage: str | None = Field(default=None, description="ros1, mcap or sqlite3")
    topic: str | None = None
    message_type: str | None = None
    camera_info_topic: str | None = None
    scene: str | None = None


class Capture(Model):
    """A capture file."""

    images: CaptureImages
    source: CaptureSource

    def roles(self) -> dict[str, CapturedImage]:
        """The images present, by role."""
        return self.images.roles()


def sensor_size(capture: Capture) -> ImageSize | None:
    """The full sensor size of the initial image: its CameraInfo's, else the image's (no ROI).

    None when neither is known (a cropped image without CameraInfo).
    """
    entry = capture.images.initial
    cam = entry.camera
    if cam is not None and cam.width and cam.height:
        return ImageSize(width=cam.width, height=cam.height)
    if entry.roi.x_offset == 0 and entry.roi.y_offset == 0:
        return ImageSize(width=entry.width, height=entry.height)
    return None


def capture_of(entries: Mapping[str, CapturedImage], source: CaptureSource) -> Capture:
    """A capture from images by role.

    Raises:
        InputError: a required role is missing.
    """
    missing = [r for r in REQUIRED_ROLES if r not in entries]
    if missing:
        msg = f"need frames for {', '.join(missing)} (initial, translated and desired are required)"
        raise InputError(msg)
    return Capture(images=CaptureImages(**dict(entries)), source=source)


def capture_paths(directory: Path, capture: Capture) -> list[Path]:
    """The files :func:`write_capture` writes: the images, then ``capture.json``."""
    return [directory / img.file for img in capture.roles().values()] + [directory / CAPTURE_NAME]


def write_capture(
    directory: Path,
    capture: Capture,
    files: Mapping[str, bytes],
    outputs: Outputs | None = None,
) -> Path:
    """Write the image files and ``capture.json``: all of them or none.

    Args:
        directory: output directory (created).
        capture: the capture model; its file names must be the keys of ``files``.
        files: encoded image bytes by file name (relative to ``directory``).
        outputs: the command's transaction to stage into (committed by the caller);
            without it, the capture is committed on its own.

    Returns:
        The path of the capture file.
    """
    target = directory / CAPTURE_NAME
    with Outputs() as own:
        outs = own if outputs is None else outputs
        for path in capture_paths(directory, capture):
            if path not in outs.paths:
                outs.file(path)
        for name, data in files.items():
            outs.write_bytes(directory / name, data)
        outs.write_model(target, capture)
        if outputs is None:
            outs.commit()
    return target


class CaptureWriter:
    """Writes image files one at a time (bounded memory), then ``capture.json``; all or none.

    Every file is staged beside its destination in one output transaction
    (:class:`~vplan_cli.io.files.Outputs`) and renamed when :meth:`commit` writes
    ``capture.json``: an earlier capture in the directory stays whole until then, and
    whole if anything fails (the files of this run are the only ones removed).
    """

    def __init__(self, directory: Path, inputs: list[Path] | None = None) -> None:
        """Write into ``directory`` (created); ``inputs`` may not be overwritten."""
        self.directory = directory
        self.written: list[Path] = []
        self.target: Path | None = None
        self._outputs = Outputs(inputs or [])
        self._outputs.file(directory / CAPTURE_NAME, "--out")
        self._outputs.check()

    def __enter__(self) -> CaptureWriter:
        """Start writing."""
        return self

    def add(self, name: str, data: bytes) -> None:
        """Stage one file (relative name).

        Raises:
            StageError: it cannot be written.
        """
        path = self.directory / name
        self._outputs.file(path, "--out")
        self._outputs.write_bytes(path, data)
        self.written.append(path)

    def commit(self, capture: Capture) -> Path:
        """Stage ``capture.json`` and rename every file into place; the capture is complete."""
        target = self.directory / CAPTURE_NAME
        self._outputs.write_model(target, capture)
        self._outputs.commit()
        self.target = target
        return target

    def __exit__(self, *exc: object) -> None:
        """Remove every temporary; nothing is renamed unless committed."""
        self._outputs.abort()


def read_capture(path: Path) -> Capture:
    """Read and validate a capture file."""
    return read_model(path, Capture)


def load_image(
    capture_path: Path, role: Role | str, entry: CapturedImage, file: str | None = None
) -> np.ndarray:
    """The 8-bit image of one entry (grey or BGR), checked against the recorded size.

    Args:
        capture_path: the capture file.
        role: the entry's role (for messages).
        entry: the entry.
        file: one of the entry's segment frames instead of its ``file``.

    Raises:
        InputError: the file is missing, unreadable, or not the size the capture says.
    """
    import cv2

    name = entry.file if file is None else file
    path = capture_path.parent / name
    if not path.is_file():
        msg = f"images.{role}: image file {name} not found"
        raise InputError(msg, capture_path)
    with c_library_stderr() as said:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        why = f" ({said[-1]})" if said else ""
        msg = f"images.{role}: cannot decode image file {name}{why}"
        raise InputError(msg, capture_path)
    if image.dtype != np.uint8:
        msg = f"images.{role}: {name} is not an 8-bit image ({image.dtype})"
        raise InputError(msg, capture_path)
    h, w = image.shape[:2]
    size = (entry.width, entry.height)
    if file is not None:
        size = {
            f: (r.width, r.height)
            for f, r in zip(entry.frame_files(), entry.frame_rois(), strict=True)
        }.get(file, size)
    if (w, h) != size:
        msg = f"images.{role}: {name} is {w}x{h}, the capture says {size[0]}x{size[1]}"
        raise InputError(msg, capture_path)
    return np.asarray(image)


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an 8-bit grey or BGR image."""
    import cv2

    ok, buf = cv2.imencode(".png", image)
    if not ok:
        msg = "cannot encode PNG"
        raise StageError(msg)
    return bytes(buf.tobytes())
