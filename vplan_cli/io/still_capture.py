"""``vplan capture --still``: the learning images from a continuous recording.

Two streamed passes over the image topic (memory stays bounded however long the bag):
the first detects the tags in every frame and finds the still segments
(:class:`vplan_cli.core.stills.StillTracker`); the second writes every frame of each
segment to ``DIR/<role>/<index>.png|jpg`` as it is read. ``capture.json`` records each
role's segment (time range, frame count, files); ``vplan extract`` averages the frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vplan_cli.core.stills import MIN_STILL_S, STILL_TOLERANCE_PX, StillSegment, StillTracker
from vplan_cli.errors import InputError
from vplan_cli.io.capture import (
    CameraRecord,
    CapturedImage,
    CaptureSource,
    CaptureWriter,
    Roi,
    StillSegmentRecord,
    capture_of,
    encode_png,
)
from vplan_cli.io.features import REQUIRED_ROLES, ROLES
from vplan_cli.io.imagebag import BagImage, Progress, TopicInfo, stream_bag_images


def parse_still_roles(text: str) -> list[str]:
    """``initial,translated,rotated,desired`` -> the roles in time order.

    Raises:
        InputError: an unknown or repeated role, or initial/translated/desired missing (about
            the setting ``still``).
    """
    roles = [r.strip() for r in text.split(",") if r.strip()]
    for role in roles:
        if role not in ROLES:
            msg = f"unknown role {role!r} (roles: {', '.join(ROLES)})"
            raise InputError(msg, setting="still")
    if len(set(roles)) != len(roles):
        msg_0 = f"a role is given twice in {text!r}"
        raise InputError(msg_0, setting="still")
    missing = [r for r in REQUIRED_ROLES if r not in roles]
    if missing:
        msg = f"need {', '.join(missing)} (initial, translated, desired are required)"
        raise InputError(msg, setting="still")
    return roles


@dataclass(frozen=True)
class StillCapture:
    """What ``capture --still`` wrote."""

    target: Path
    segments: dict[str, StillSegment]
    info: TopicInfo


def _camera(got: BagImage) -> CameraRecord | None:
    cam = got.camera
    if cam is None:
        return None
    return CameraRecord(
        width=cam.width,
        height=cam.height,
        K=None if cam.K is None else cam.K.tolist(),
        distortion_model=cam.distortion_model,
        D=list(cam.D),
        frame_id=cam.frame_id,
    )


def find_still_segments(
    bag: Path,
    topic: str,
    camera_info_topic: str | None = None,
    min_still_s: float = MIN_STILL_S,
    tolerance_px: float = STILL_TOLERANCE_PX,
    progress: Progress | None = None,
) -> tuple[TopicInfo, list[StillSegment]]:
    """Scan a recording: its still segments in time order (the first streamed pass)."""
    from vplan_cli.core.detection import Refinement, detect_tags, to_grey

    tracker = StillTracker(min_still_s, tolerance_px)
    info: TopicInfo | None = None
    for item in stream_bag_images(bag, topic, camera_info_topic, progress=progress):
        if isinstance(item, TopicInfo):
            info = item
            continue
        found = detect_tags(to_grey(item.image), Refinement.edges)
        offset = np.asarray(item.roi_offset, dtype=float)
        centres = {i: c + offset for i, c in found.corners.items()}
        tracker.add(item.index, item.bag_time_s, {i: q.mean(axis=0) for i, q in centres.items()})
    assert info is not None
    return info, tracker.finish()


def capture_stills(
    bag: Path,
    topic: str,
    roles: Sequence[str],
    out: Path,
    camera_info_topic: str | None = None,
    min_still_s: float = MIN_STILL_S,
    tolerance_px: float = STILL_TOLERANCE_PX,
    progress: Progress | None = None,
) -> StillCapture:
    """Find the still segments of a recording, assign them to the roles in time order, write.

    Raises:
        InputError: the number of still segments differs from the number of roles (the
            message lists the segments found), or the bag cannot be read; a shortest hold or
            a tolerance that is not positive.
    """
    total = [0]

    def scan_progress(done: int, count: int) -> None:
        total[0] = count
        if progress is not None:
            progress(done, 2 * count)

    info, segments = find_still_segments(
        bag, topic, camera_info_topic, min_still_s, tolerance_px, scan_progress
    )
    if len(segments) != len(roles):
        found = ", ".join(s.describe() for s in segments) or "none"
        msg = (
            f"{len(segments)} still segments of at least {min_still_s:g} s "
            f"(markers moving less than {tolerance_px:g} px per frame) for {len(roles)} roles "
            f"({', '.join(roles)}); found: {found}"
        )
        raise InputError(msg, bag)
    by_role = dict(zip(roles, segments, strict=True))
    role_of = {k: role for role, seg in by_role.items() for k in range(seg.first, seg.last + 1)}

    def write_progress(done: int, count: int) -> None:
        if progress is not None:
            progress(count + done, 2 * count)

    files: dict[str, list[str]] = {role: [] for role in roles}
    firsts: dict[str, BagImage] = {}
    with CaptureWriter(out, [bag]) as writer:
        for item in stream_bag_images(
            bag, topic, camera_info_topic, wanted=role_of.__contains__, progress=write_progress
        ):
            if isinstance(item, TopicInfo):
                continue
            role = role_of[item.index]
            if item.encoded is not None:
                name = f"{role}/{item.index:06d}.{'png' if item.encoding == 'png' else 'jpg'}"
                writer.add(name, item.encoded)
            else:
                name = f"{role}/{item.index:06d}.png"
                writer.add(name, encode_png(item.image))
            files[role].append(name)
            firsts.setdefault(role, item)
        entries = {}
        for role, seg in by_role.items():
            got = firsts[role]
            entries[role] = CapturedImage(
                file=files[role][0],
                width=int(got.image.shape[1]),
                height=int(got.image.shape[0]),
                encoding=got.encoding,
                roi=Roi(x_offset=got.roi_offset[0], y_offset=got.roi_offset[1]),
                index=got.index,
                stamp_ns=got.stamp_ns,
                bag_time_s=got.bag_time_s,
                camera=_camera(got),
                segment=StillSegmentRecord(
                    start_s=seg.start_s,
                    end_s=seg.end_s,
                    frame_count=len(files[role]),
                    first_index=seg.first,
                    frames=files[role],
                ),
            )
        source = CaptureSource(
            kind="bag",
            bag=str(bag),
            storage=info.storage,
            topic=topic,
            message_type=info.message_type,
            camera_info_topic=camera_info_topic,
        )
        target = writer.commit(capture_of(entries, source))
    return StillCapture(target=target, segments=by_role, info=info)
