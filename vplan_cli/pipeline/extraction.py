"""Stage ``extract``: the AprilTag 36h11 centres of the learning images, as a features file.

Each tag's feature point is the intersection of its diagonals (``core/detection.py``); the
features file keeps only the tags found in every image (the tag-id consensus).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, overload

import numpy as np

from vplan_cli.core.detection import Refinement
from vplan_cli.errors import InputError, Remedy, Warn, warner
from vplan_cli.io.features import Features, ImageFeatures, Images, ImageSize
from vplan_cli.io.lens import lens_of_capture

if TYPE_CHECKING:
    from vplan_cli.core.lens import Lens
    from vplan_cli.io.capture import Capture, CapturedImage


@dataclass(frozen=True)
class Extraction:
    """What :func:`extract` found.

    Attributes:
        features: the centres of the tags found in every image, full-sensor pixels.
        dropped: ids left out because some image lacks them (only with ``allow_missing``).
        missing: by role, the ids that image lacks (empty when every tag is everywhere).
    """

    features: Features
    dropped: tuple[int, ...] = ()
    missing: Mapping[str, tuple[int, ...]] | None = None

    @property
    def ids(self) -> np.ndarray:
        """(N,) the feature ids, ascending."""
        return np.array([p.id for p in self.features.images.initial.points], dtype=int)


def load_images(capture_file: Path, capture: Capture) -> dict[str, np.ndarray]:
    """The 8-bit images of a capture by role, read relative to its file.

    Raises:
        InputError: a missing or unreadable image, or one not the size the capture says.
    """
    from vplan_cli.io.capture import load_image

    return {role: load_image(capture_file, role, e) for role, e in capture.roles().items()}


class SegmentFrames(Sequence[np.ndarray]):
    """The frames of one role, read from their files one at a time when indexed (bounded memory).

    Raises (when indexed):
        InputError: a missing or unreadable image, or one not the size the capture says.
    """

    def __init__(self, capture_file: Path, role: str, entry: CapturedImage) -> None:
        """The frames of ``entry`` (``role``) of the capture file ``capture_file``."""
        self.capture_file = capture_file
        self.role = role
        self.entry = entry
        self.files = entry.frame_files()

    def __len__(self) -> int:
        """Frames in the segment (1 for a single image)."""
        return len(self.files)

    @overload
    def __getitem__(self, k: int) -> np.ndarray: ...
    @overload
    def __getitem__(self, k: slice) -> list[np.ndarray]: ...
    def __getitem__(self, k: int | slice) -> np.ndarray | list[np.ndarray]:
        """Frame ``k``, read now."""
        from vplan_cli.io.capture import load_image

        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        return load_image(self.capture_file, self.role, self.entry, self.files[k])


def load_frames(capture_file: Path, capture: Capture) -> dict[str, SegmentFrames]:
    """Every frame of every role, each read when it is measured (one at a time).

    The frames of its still segment (``capture --still``), else its one image.
    """
    return {role: SegmentFrames(capture_file, role, e) for role, e in capture.roles().items()}


@dataclass(frozen=True)
class RoleCentres:
    """The tag centres of one role.

    Attributes:
        centres: id -> (2,) full-sensor pixel centre (the mean over a segment's frames).
        unrefined: id -> why its sub-pixel refinement failed (in every frame of a segment):
            its centre comes from the detector's own corners.
        frames: frames measured.
        trimmed: the files of the segment's frames left out as still moving (or bad).
    """

    centres: dict[int, np.ndarray]
    unrefined: dict[int, str]
    frames: int
    trimmed: tuple[str, ...] = ()


def role_centres(
    role: str,
    entry: CapturedImage,
    frames: Sequence[np.ndarray],
    refinement: Refinement = Refinement.edges,
    lens: Lens | None = None,
) -> RoleCentres:
    """Detect the tags in every frame of one role and estimate each tag's centre.

    With the camera's ``lens`` each tag's diagonals are intersected in its ideal pixels
    (where the tag's image is a true perspective quad) and the centre is distorted back.

    A segment's centre of a tag is the mean over the frames where it was refined, moving
    frames and outliers trimmed (:func:`vplan_cli.core.stills.segment_estimate`): the noise
    shrinks as 1/sqrt(frames). Each frame's centres are put in full-sensor pixels with its
    own ROI offsets (a camera ROI that changed within the segment).

    Raises:
        InputError: a frame with a tag id seen twice; no tag at all.
    """
    from vplan_cli.core.detection import detect_tags, diagonal_intersection, to_grey
    from vplan_cli.core.stills import segment_estimate

    files = entry.frame_files()
    rois = entry.frame_rois() if len(frames) == len(files) else []
    per_frame: list[tuple[dict[int, np.ndarray], set[int]]] = []
    reasons: dict[int, str] = {}
    for k, image in enumerate(frames):
        roi = rois[k] if rois else entry.roi
        offset = np.array([roi.x_offset, roi.y_offset], dtype=float)
        found = detect_tags(to_grey(image), refinement)
        if found.duplicates:
            dup = list(found.duplicates)
            name = files[k] if k < len(files) else entry.file
            msg = f"images.{role} ({name}): tag ids {dup} detected more than once"
            raise InputError(msg)
        if lens is None:
            centres = {i: c + offset for i, c in found.centres().items()}
        else:
            centres = {
                i: lens.distort(diagonal_intersection(lens.undistort(c + offset))[None])[0]
                for i, c in found.corners.items()
            }
        per_frame.append((centres, set(found.unrefined)))
        for i, why in found.unrefined.items():
            reasons.setdefault(i, why)
    if not any(c for c, _ in per_frame):
        msg = f"images.{role} ({entry.file}): no AprilTag 36h11 tag found"
        raise InputError(msg)
    if len(per_frame) == 1:
        only, bad = per_frame[0]
        return RoleCentres(only, {i: reasons[i] for i in sorted(bad)}, 1)
    est = segment_estimate(per_frame)
    unrefined = {i: reasons.get(i, "refinement failed") for i in est.unrefined}
    trimmed = tuple(files[k] if k < len(files) else str(k) for k in est.trimmed)
    return RoleCentres(est.centres, unrefined, len(per_frame), trimmed)


def measure_roles(
    capture: Capture,
    images: Mapping[str, np.ndarray | Sequence[np.ndarray]],
    refinement: Refinement = Refinement.edges,
    lens: Lens | None = None,
) -> dict[str, RoleCentres]:
    """The tag centres of every role (one image, or the frames of a still segment).

    Raises:
        InputError: an image without any tag, or with a tag id seen twice.
    """
    out = {}
    for role, entry in capture.roles().items():
        got = images[role]
        frames: Sequence[np.ndarray] = [got] if isinstance(got, np.ndarray) else got
        out[role] = role_centres(role, entry, frames, refinement, lens)
    return out


def tag_centres(
    capture: Capture,
    images: Mapping[str, np.ndarray | Sequence[np.ndarray]],
    refinement: Refinement = Refinement.edges,
) -> dict[str, dict[int, np.ndarray]]:
    """Id -> (2,) full-sensor pixel centre of every tag of every image, by role.

    Raises:
        InputError: an image without any tag, or with a tag id seen twice.
    """
    return {role: got.centres for role, got in measure_roles(capture, images, refinement).items()}


def _sensor_size(capture: Capture) -> ImageSize | None:
    from vplan_cli.io.capture import sensor_size

    return sensor_size(capture)


def extract(
    capture: Capture,
    images: Mapping[str, np.ndarray | Sequence[np.ndarray]],
    refinement: Refinement = Refinement.edges,
    allow_missing: bool = False,
    *,
    warn: Warn | None = None,
) -> Extraction:
    """Find the AprilTag 36h11 centres in every image of a capture: a features file.

    The camera's lens recorded in the capture (CameraInfo ``k``, ``distortion_model``, ``d``)
    goes into the features file's ``camera``, and the centres are found through it.

    Args:
        capture: the capture (its ROI offsets and file names).
        images: the 8-bit image of every role of the capture (see :func:`load_images`), or
            every frame of its still segment (see :func:`load_frames`): averaged.
        refinement: corner refinement of :func:`~vplan_cli.core.detection.detect_tags`.
        allow_missing: drop a tag missing from some image from every image (a warning)
            instead of failing.
        warn: receives that warning (default: a ``VplanWarning``).

    Raises:
        InputError: an image without tags or with a duplicate id; a tag missing from some
            image (without ``allow_missing``); no tag found in every image; images that
            disagree about the lens, or an unknown distortion model.
    """
    camera = lens_of_capture({r: e.camera for r, e in capture.roles().items()})
    measured = measure_roles(capture, images, refinement, None if camera is None else camera.lens())
    for role, got in measured.items():
        if got.trimmed:
            warner(warn)(
                f"images.{role}: {len(got.trimmed)} of {got.frames} frames of the segment left "
                f"out, their tags away from the others' (still moving?): "
                f"{', '.join(got.trimmed)}"
            )
        if got.unrefined:
            reasons = "; ".join(f"tag {i}: {why}" for i, why in sorted(got.unrefined.items()))
            warner(warn)(
                f"images.{role} ({capture.roles()[role].file}): refinement failed, detector "
                f"corners kept and flagged in the features file (unrefined): {reasons}"
            )
    centres = {role: got.centres for role, got in measured.items()}
    every = set().union(*(set(c) for c in centres.values()))
    missing = {role: sorted(every - set(c)) for role, c in centres.items() if every - set(c)}
    dropped: list[int] = []
    if missing:
        files = capture.roles()
        listing = "; ".join(f"{files[r].file} ({r}) lacks ids {ids}" for r, ids in missing.items())
        if not allow_missing:
            msg = f"tags not found in every image: {listing}"
            raise InputError(msg, remedy=Remedy.allow_missing)
        dropped = sorted(set().union(*(set(v) for v in missing.values())))
        warner(warn)(f"dropped tags {dropped} from every image: {listing}")
        centres = {r: {i: p for i, p in c.items() if i not in dropped} for r, c in centres.items()}
    ids = np.array(sorted(every - {i for v in missing.values() for i in v}), dtype=int)
    if ids.size == 0:
        msg_0 = "no tag is found in every image"
        raise InputError(msg_0)
    kept = set(ids.tolist())
    feature_images = Images(
        **{
            r: ImageFeatures.from_arrays(ids, np.array([c[int(i)] for i in ids])).model_copy(
                update={
                    "unrefined": [i for i in sorted(measured[r].unrefined) if i in kept],
                    "frames": measured[r].frames if measured[r].frames > 1 else None,
                }
            )
            for r, c in centres.items()
        }
    )
    return Extraction(
        features=Features(images=feature_images, image_size=_sensor_size(capture), camera=camera),
        dropped=tuple(dropped),
        missing={r: tuple(v) for r, v in missing.items()},
    )
