"""The capture file: the learning images by role, where they came from, and their ROI offsets.

``DIR/capture.json`` is written by ``vplan capture`` (frames picked from a recorded bag)
and by ``vplan simulate`` (rendered frames); ``vplan extract`` reads it. Image files are
named relative to the JSON file.
"""

from __future__ import annotations

from collections.abc import Mapping
from contextlib import suppress
from pathlib import Path, PurePosixPath
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, FiniteFloat, field_validator

from vplan_cli.errors import InputError, StageError
from vplan_cli.io.common import Matrix3, Model
from vplan_cli.io.features import REQUIRED_ROLES, ImageSize, Role, RoleImages
from vplan_cli.io.files import atomic_path, read_model, write_model

CAPTURE_NAME = "capture.json"


class Roi(Model):
    """Region of interest of the sensor the image was read from (``sensor_msgs/RegionOfInterest``).

    Image pixel ``(u, v)`` is full-sensor pixel ``(u + x_offset, v + y_offset)``.
    """

    x_offset: Annotated[int, Field(ge=0)] = 0
    y_offset: Annotated[int, Field(ge=0)] = 0


class CameraRecord(Model):
    """What a ``sensor_msgs/CameraInfo`` message (or a simulated camera) says about the sensor."""

    width: Annotated[int, Field(ge=0)] | None = Field(
        default=None, description="full sensor width, px"
    )
    height: Annotated[int, Field(ge=0)] | None = Field(
        default=None, description="full sensor height, px"
    )
    K: Matrix3 | None = Field(
        default=None, description="intrinsics as recorded (not used by the planner)"
    )
    distortion_model: str | None = None
    D: list[FiniteFloat] | None = None
    frame_id: str | None = None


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

    file: str = Field(description="image file, relative to the capture file")
    width: Annotated[int, Field(gt=0)]
    height: Annotated[int, Field(gt=0)]
    encoding: str = Field(description="as received: mono8, bgr8, rgb8, png or jpeg")
    roi: Roi = Field(default_factory=Roi)
    index: Annotated[int, Field(ge=0)] | None = Field(
        None, description="0-based message index on the topic"
    )
    stamp_ns: int | None = Field(default=None, description="header stamp, ns")
    bag_time_s: FiniteFloat | None = Field(
        default=None, description="log time from the bag's start, s"
    )
    camera: CameraRecord | None = Field(
        default=None, description="the CameraInfo nearest in time, if any"
    )
    joints: list[FiniteFloat] | None = Field(
        default=None, description="simulated robot joints, rad"
    )
    segment: StillSegmentRecord | None = Field(
        default=None, description="capture --still: the still segment of this role"
    )

    def frame_files(self) -> list[str]:
        """The image files of this role: every frame of its segment, else ``file`` alone."""
        return list(self.segment.frames) if self.segment is not None else [self.file]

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
        raise InputError(
            f"need frames for {', '.join(missing)} (initial, translated and desired are required)"
        )
    return Capture(images=CaptureImages(**dict(entries)), source=source)


def write_capture(directory: Path, capture: Capture, files: Mapping[str, bytes]) -> Path:
    """Write the image files, then ``capture.json``; each atomically, none left on failure.

    Args:
        directory: output directory (created).
        capture: the capture model; its file names must be the keys of ``files``.
        files: encoded image bytes by file name (relative to ``directory``).

    Returns:
        The path of the capture file.
    """
    written: list[Path] = []
    target = directory / CAPTURE_NAME
    try:
        for name, data in files.items():
            path = directory / name
            with atomic_path(path) as tmp:
                tmp.write_bytes(data)
            written.append(path)
        write_model(target, capture)
    except OSError as err:
        for path in written:
            path.unlink(missing_ok=True)
        raise StageError(f"cannot write: {err.strerror}", directory) from None
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        raise
    return target


class CaptureWriter:
    """Writes image files one at a time (bounded memory), then ``capture.json``; all or none.

    Use as a context manager: on any exception (or without :meth:`commit`), every file it
    wrote is removed again.
    """

    def __init__(self, directory: Path) -> None:
        """Write into ``directory`` (created)."""
        self.directory = directory
        self.written: list[Path] = []
        self.target: Path | None = None

    def __enter__(self) -> CaptureWriter:
        """Start writing."""
        return self

    def add(self, name: str, data: bytes) -> None:
        """Write one file (relative name) atomically.

        Raises:
            StageError: it cannot be written.
        """
        path = self.directory / name
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                tmp.write_bytes(data)
        except OSError as err:
            raise StageError(f"cannot write {name}: {err.strerror}", self.directory) from None
        self.written.append(path)

    def commit(self, capture: Capture) -> Path:
        """Write ``capture.json`` last; the capture is complete."""
        target = self.directory / CAPTURE_NAME
        try:
            write_model(target, capture)
        except OSError as err:
            raise StageError(f"cannot write: {err.strerror}", self.directory) from None
        self.target = target
        return target

    def __exit__(self, *exc: object) -> None:
        """Remove what was written unless committed."""
        if self.target is None:
            for path in reversed(self.written):
                path.unlink(missing_ok=True)
                with suppress(OSError):
                    if path.parent != self.directory:
                        path.parent.rmdir()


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
        raise InputError(f"images.{role}: image file {name} not found", capture_path)
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(f"images.{role}: cannot decode image file {name}", capture_path)
    if image.dtype != np.uint8:
        raise InputError(
            f"images.{role}: {name} is not an 8-bit image ({image.dtype})", capture_path
        )
    h, w = image.shape[:2]
    if (w, h) != (entry.width, entry.height):
        msg = f"images.{role}: {name} is {w}x{h}, the capture says {entry.width}x{entry.height}"
        raise InputError(msg, capture_path)
    return np.asarray(image)


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an 8-bit grey or BGR image."""
    import cv2

    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise StageError("cannot encode PNG")
    return bytes(buf.tobytes())
