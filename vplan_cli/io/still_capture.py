"""Capture entries from bag frames: one frame per role, or a still segment per role.

``vplan capture --frame`` picks one message per role (:func:`captured_image` of it);
``vplan capture --still`` makes two streamed passes over the image topic (memory stays
bounded however long the bag): the first detects the tags in every frame and finds the
still segments (:class:`vplan_cli.core.stills.StillTracker`, in full-sensor pixels); the
second writes every frame of each segment to ``DIR/<role>/<index>.png|jpg`` as it is read.
``capture.json`` records each role's segment (time range, frame count, files, and every
frame's ROI when the camera ROI changes within it); ``vplan extract`` averages the frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vplan_cli.core.stills import (
    MIN_STILL_S,
    STILL_TOLERANCE_PX,
    FrameGeometry,
    GeometryChange,
    StillSegment,
    StillTracker,
)
from vplan_cli.errors import InputError
from vplan_cli.io.capture import (
    CameraRecord,
    CapturedImage,
    CaptureSource,
    CaptureWriter,
    FrameRoi,
    Roi,
    StillSegmentRecord,
    capture_of,
    encode_png,
)
from vplan_cli.io.features import REQUIRED_ROLES, ROLES
from vplan_cli.io.imagebag import BagImage, BagStorage, Progress, TopicInfo, stream_bag_images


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


def camera_record(got: BagImage) -> CameraRecord | None:
    """The CameraInfo of a frame as the capture file records it (None without one)."""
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


def image_file(got: BagImage, stem: str) -> tuple[str, bytes]:
    """``STEM.png|jpg`` and its bytes: a compressed frame unchanged, a raw one as PNG."""
    if got.encoded is not None:
        return f"{stem}.{'png' if got.encoding == 'png' else 'jpg'}", got.encoded
    return f"{stem}.png", encode_png(got.image)


def captured_image(
    got: BagImage, file: str, segment: StillSegmentRecord | None = None
) -> CapturedImage:
    """The capture entry of a frame read from a bag (the first of its segment, if any)."""
    return CapturedImage(
        file=file,
        width=int(got.image.shape[1]),
        height=int(got.image.shape[0]),
        encoding=got.encoding,
        roi=Roi(x_offset=got.roi_offset[0], y_offset=got.roi_offset[1]),
        index=got.index,
        stamp_ns=got.stamp_ns,
        bag_time_s=got.bag_time_s,
        camera=camera_record(got),
        segment=segment,
    )


def bag_source(
    bag: Path, topic: str, storage: BagStorage, message_type: str, camera_info_topic: str | None
) -> CaptureSource:
    """Where a capture's frames came from: a bag's image topic."""
    return CaptureSource(
        kind="bag",
        bag=str(bag),
        storage=storage,
        topic=topic,
        message_type=message_type,
        camera_info_topic=camera_info_topic,
    )


def frame_geometry(got: BagImage) -> FrameGeometry:
    """A frame's size, its ROI offsets and what identifies the camera (see FrameGeometry)."""
    cam = got.camera
    h, w = got.image.shape[:2]
    if cam is None:
        return FrameGeometry(w, h)
    K = None if cam.K is None else tuple(cam.K.ravel().tolist())
    camera = (cam.width, cam.height, cam.binning, K, cam.distortion_model, cam.D)
    x0, y0 = got.roi_offset
    return FrameGeometry(w, h, x0, y0, camera, cam.roi_size)


def find_still_segments(
    bag: Path,
    topic: str,
    camera_info_topic: str | None = None,
    min_still_s: float = MIN_STILL_S,
    tolerance_px: float = STILL_TOLERANCE_PX,
    progress: Progress | None = None,
) -> tuple[TopicInfo, list[StillSegment], list[GeometryChange]]:
    """Scan a recording: its still segments in time order, and where the geometry changed.

    The first streamed pass: tags are tracked in full-sensor pixels (each frame's ROI offset
    added); a frame whose camera differs from the previous one's ends the run.
    """
    from vplan_cli.core.detection import Refinement, detect_tags, to_grey

    tracker = StillTracker(min_still_s, tolerance_px)
    info: TopicInfo | None = None
    for item in stream_bag_images(bag, topic, camera_info_topic, progress=progress):
        if isinstance(item, TopicInfo):
            info = item
            continue
        found = detect_tags(to_grey(item.image), Refinement.edges)
        offset = np.asarray(item.roi_offset, dtype=float)
        centres = {i: q.mean(axis=0) + offset for i, q in found.corners.items()}
        tracker.add(item.index, item.bag_time_s, centres, frame_geometry(item))
    assert info is not None
    return info, tracker.finish(), list(tracker.changes)


def _count_error(
    topic: str,
    roles: Sequence[str],
    segments: list[StillSegment],
    changes: list[GeometryChange],
    min_still_s: float,
    tolerance_px: float,
) -> str:
    found = ", ".join(s.describe() for s in segments) or "none"
    msg = (
        f"{len(segments)} still segments on {topic} of at least {min_still_s:g} s "
        f"(markers moving less than {tolerance_px:g} px per frame) for {len(roles)} roles "
        f"({', '.join(roles)}); found: {found}"
    )
    if changes:
        listed = "; ".join(c.describe() for c in changes[:3])
        more = f" and {len(changes) - 3} more" if len(changes) > 3 else ""
        msg += f"; runs were split where frames cannot be averaged: {listed}{more}"
    return msg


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
            message lists the segments found, and where the camera changed), or the bag
            cannot be read; a shortest hold or a tolerance that is not positive.
    """

    def scan_progress(done: int, count: int) -> None:
        if progress is not None:
            progress(done, 2 * count)

    info, segments, changes = find_still_segments(
        bag, topic, camera_info_topic, min_still_s, tolerance_px, scan_progress
    )
    if len(segments) != len(roles):
        msg = _count_error(topic, roles, segments, changes, min_still_s, tolerance_px)
        raise InputError(msg, bag)
    by_role = dict(zip(roles, segments, strict=True))
    role_of = {k: role for role, seg in by_role.items() for k in range(seg.first, seg.last + 1)}

    def write_progress(done: int, count: int) -> None:
        if progress is not None:
            progress(count + done, 2 * count)

    files: dict[str, list[str]] = {role: [] for role in roles}
    rois: dict[str, list[FrameRoi]] = {role: [] for role in roles}
    firsts: dict[str, BagImage] = {}
    with CaptureWriter(out, [bag]) as writer:
        for item in stream_bag_images(
            bag, topic, camera_info_topic, wanted=role_of.__contains__, progress=write_progress
        ):
            if isinstance(item, TopicInfo):
                continue
            role = role_of[item.index]
            name, data = image_file(item, f"{role}/{item.index:06d}")
            writer.add(name, data)
            files[role].append(name)
            h, w = item.image.shape[:2]
            x0, y0 = item.roi_offset
            rois[role].append(FrameRoi(width=w, height=h, x_offset=x0, y_offset=y0))
            firsts.setdefault(role, item)
        entries = {}
        for role, seg in by_role.items():
            changing = len(set(rois[role])) > 1
            record = StillSegmentRecord(
                start_s=seg.start_s,
                end_s=seg.end_s,
                frame_count=len(files[role]),
                first_index=seg.first,
                frames=files[role],
                frame_rois=rois[role] if changing else None,
            )
            entries[role] = captured_image(firsts[role], files[role][0], record)
        source = bag_source(bag, topic, info.storage, info.message_type, camera_info_topic)
        target = writer.commit(capture_of(entries, source))
    return StillCapture(target=target, segments=by_role, info=info)
