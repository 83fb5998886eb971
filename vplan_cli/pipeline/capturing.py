"""Stage ``capture``: the learning frames picked out of a recorded camera bag, by role."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from vplan_cli.core.stills import MIN_STILL_S, STILL_TOLERANCE_PX

if TYPE_CHECKING:
    from vplan_cli.io.capture import Capture
    from vplan_cli.io.imagebag import BagRead, FrameSpec, Progress
    from vplan_cli.io.still_capture import StillCapture


@dataclass(frozen=True)
class CapturedFrames:
    """What :func:`capture` picked from a bag.

    Attributes:
        capture: the capture file (``ROLE.png`` or ``ROLE.jpg`` by role, and the source).
        files: the encoded image bytes by file name (compressed frames unchanged, raw ones
            as PNG).
        read: the frames as read, and what the bag held (storage, message type and count).
    """

    capture: Capture
    files: dict[str, bytes]
    read: BagRead


def capture(
    bag: Path,
    topic: str,
    frames: Mapping[str, FrameSpec],
    camera_info: str | None = None,
    progress: Progress | None = None,
) -> CapturedFrames:
    """Pick one frame per learning role from a bag (one pass over the image topic).

    Args:
        bag: a ROS1 ``*.bag``, a ROS2 bag directory, or a bare ``*.mcap``/``*.db3``.
        topic: the image topic (``sensor_msgs/Image`` or ``CompressedImage``).
        frames: which message for each role (``initial``, ``translated`` and ``desired``
            are required).
        camera_info: a CameraInfo topic: the message nearest in time to each frame gives its
            ROI offsets and is recorded.
        progress: called as ``progress(done, total)`` while the bag is read.

    Raises:
        InputError: a missing or unreadable bag or topic, a wrong message type, a frame out
            of range, bad image data, a required role missing.
    """
    from vplan_cli.io.capture import capture_of
    from vplan_cli.io.imagebag import read_bag_frames
    from vplan_cli.io.still_capture import bag_source, captured_image, image_file

    read = read_bag_frames(bag, topic, frames, camera_info, progress)
    entries = {}
    files = {}
    for role, got in read.frames.items():
        name, data = image_file(got, role)
        files[name] = data
        entries[role] = captured_image(got, name)
    source = bag_source(bag, topic, read.storage, read.message_type, camera_info)
    return CapturedFrames(capture=capture_of(entries, source), files=files, read=read)


def capture_still(
    bag: Path,
    topic: str,
    roles: Sequence[str],
    out: Path,
    camera_info: str | None = None,
    min_still_s: float = MIN_STILL_S,
    tolerance_px: float = STILL_TOLERANCE_PX,
    progress: Progress | None = None,
) -> StillCapture:
    """The learning images from a continuous recording: its still segments, by role.

    Two streamed passes over the image topic (bounded memory): the still segments (tags
    moving less than ``tolerance_px`` per frame for at least ``min_still_s``) are found,
    assigned in time order to ``roles``, and every frame of each is written to
    ``out/ROLE/INDEX.png|jpg`` with ``out/capture.json`` (all or nothing). ``extract``
    then averages each segment.

    Raises:
        InputError: the number of segments differs from the roles (the message lists the
            segments found); a missing or unreadable bag or topic; bad settings.
    """
    from vplan_cli.io.still_capture import capture_stills

    return capture_stills(bag, topic, roles, out, camera_info, min_still_s, tolerance_px, progress)
