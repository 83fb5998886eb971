"""Stage ``simulate``: the learning images of a scene, as features and (with markers) renders.

The exact projections of the scene's features in every learning pose (paper §2, the
learning motions of docs/contract.md), plus Gaussian pixel noise; a scene with markers is
also rendered as 8-bit sensor images of its AprilTags, with the robot's joints at each pose.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from vplan_cli.core.lens import Lens
from vplan_cli.errors import InputError, Warn, warner, within
from vplan_cli.io.features import Features, ImageFeatures, Images, ImageSize
from vplan_cli.io.lens import CameraLens

if TYPE_CHECKING:
    from vplan_cli.io.capture import Capture
    from vplan_cli.io.imagebag import BagStorage, Frame
    from vplan_cli.io.scene import Scene

SIM_EPOCH_NS = 1_700_000_000 * 1_000_000_000
"""Header stamp of the first simulated frame."""

RENDER_BYTES_PER_PIXEL = 160
"""Peak memory of rendering one image, bytes per pixel (the float64 sample arrays)."""

SIM_PERIOD_NS = 2_000_000_000
"""Time between simulated frames in a recorded bag (2 s: the robot moving between poses)."""


@dataclass(frozen=True)
class RenderedLearning:
    """The rendered learning images of a scene with markers.

    Attributes:
        images: (height, width) uint8 sensor images by role, in pose order.
        stamps_ns: header stamp of each image, ns (``SIM_EPOCH_NS + k SIM_PERIOD_NS``).
        joints: robot joints at each pose, rad (empty when the scene has no robot).
        width: sensor width, px.
        height: sensor height, px.
        K: (3, 3) intrinsics of the full sensor, px.
        warnings: ``image ROLE: problem`` for every tag not wholly visible or overlapping.
        lens: the camera's lens the images were rendered through (``None``: a pinhole).
    """

    images: dict[str, np.ndarray]
    stamps_ns: dict[str, int]
    joints: dict[str, np.ndarray]
    width: int
    height: int
    K: np.ndarray
    warnings: tuple[str, ...] = ()
    lens: Lens | None = None

    def capture(
        self, scene: str | Path | None, bag: Path | None = None, storage: BagStorage | None = None
    ) -> Capture:
        """The capture file of these images (``ROLE.png``), naming the scene and bag they are in."""
        from vplan_cli.io.capture import CameraRecord, CapturedImage, CaptureSource, capture_of
        from vplan_cli.io.imagebag import IMAGE, IMAGE_TOPIC

        lens = self.lens
        camera = (
            None
            if lens is None
            else CameraRecord(
                width=self.width,
                height=self.height,
                K=lens.K.tolist(),
                distortion_model=lens.model,
                D=lens.coefficients(),
            )
        )
        entries = {
            role: CapturedImage(
                file=f"{role}.png",
                width=self.width,
                height=self.height,
                encoding="mono8",
                index=k,
                stamp_ns=self.stamps_ns[role],
                bag_time_s=(self.stamps_ns[role] - SIM_EPOCH_NS) / 1e9,
                joints=self.joints[role].tolist() if role in self.joints else None,
                camera=camera,
            )
            for k, role in enumerate(self.images)
        }
        source = CaptureSource(
            kind="simulation",
            scene=None if scene is None else str(scene),
            bag=None if bag is None else str(bag),
            storage=storage,
            topic=IMAGE_TOPIC if bag is not None else None,
            message_type=IMAGE if bag is not None else None,
        )
        return capture_of(entries, source)

    def png_files(self) -> dict[str, bytes]:
        """PNG bytes of every image, by the file name :meth:`capture` gives it."""
        from vplan_cli.io.capture import encode_png

        return {f"{role}.png": encode_png(img) for role, img in self.images.items()}

    def frames(self) -> list[Frame]:
        """The images as bag frames (with the camera's size and K), in pose order."""
        from vplan_cli.io.imagebag import Frame

        return [
            Frame(
                image=img,
                stamp_ns=self.stamps_ns[role],
                sensor_size=(self.width, self.height),
                K=self.K,
                distortion_model="plumb_bob" if self.lens is None else self.lens.model,
                D=None if self.lens is None else np.asarray(self.lens.coefficients()),
            )
            for role, img in self.images.items()
        ]


@dataclass(frozen=True)
class Simulation:
    """What :func:`simulate` makes of a scene.

    Attributes:
        features: the exact projections (+ noise) of the features in every learning image.
        rendered: the rendered images, when the scene has markers (else ``None``).
    """

    features: Features
    rendered: RenderedLearning | None = field(default=None)


def learning_poses_of(scene: Scene) -> dict[str, np.ndarray]:
    """The end-effector pose ``bT_e`` (4, 4) of every learning image of a scene, by role."""
    from vplan_cli.core.simulation import learning_poses
    from vplan_cli.io.scene import learning_motions

    return learning_poses(
        scene.initial_pose.matrix(), scene.desired_pose.matrix(), learning_motions(scene)
    )


def simulate(
    scene: Scene,
    noise: float = 0.0,
    seed: int = 0,
    *,
    render: bool = True,
    warn: Warn | None = None,
    omit_lens: bool = False,
) -> Simulation:
    """Simulate the learning images of a scene.

    Args:
        scene: the scene.
        noise: Gaussian pixel noise sigma of the features, px (not of the renders).
        seed: seed of the feature noise and of the imaging noise of the renders.
        render: also render the images when the scene has markers.
        warn: receives the visibility warnings of the renders as they are found (default:
            a :class:`~vplan_cli.errors.VplanWarning`); they are in the result too.
        omit_lens: a scene camera with a lens is seen through it (real, distorted pixels,
            renders included) and the features record it (their ``camera``), unless this
            is set: an uncalibrated camera, for the refinement to estimate the lens.

    Raises:
        InputError: ``noise`` negative or not finite; a render without the sensor size,
            ``q_initial`` not at the initial pose, a pose out of reach, a tag behind the
            camera or showing its back.
        DegenerateGeometryError: a feature behind the camera.
    """
    from vplan_cli.core.simulation import simulate_images

    if noise < 0 or not np.isfinite(noise):
        msg = f"must be a finite number >= 0, got {noise}"
        raise InputError(msg, setting="noise")
    K = np.asarray(scene.camera.K, dtype=float)
    poses = learning_poses_of(scene)
    uv = simulate_images(
        K,
        scene.camera.pose.matrix(),
        poses,
        scene.model_points(),
        noise,
        np.random.default_rng(seed),
        scene.camera.lens(),
    )
    rendered = None
    if render and scene.markers is not None:
        rendered = render_learning(scene, poses, seed, warn=warn)
    ids = scene.feature_ids()
    images = Images(**{role: ImageFeatures.from_arrays(ids, pts) for role, pts in uv.items()})
    size = None
    if scene.camera.width is not None and scene.camera.height is not None:
        size = ImageSize(width=scene.camera.width, height=scene.camera.height)
    lens = scene.camera.lens()
    camera = None if lens is None or omit_lens else CameraLens.of(lens)
    return Simulation(
        features=Features(images=images, image_size=size, camera=camera), rendered=rendered
    )


def render_learning(
    scene: Scene,
    poses: dict[str, np.ndarray] | None = None,
    seed: int = 0,
    *,
    warn: Warn | None = None,
) -> RenderedLearning:
    """Render the learning images of a scene with markers.

    The simulated robot is moved through the learning poses first (every pose must be
    reachable within the joint limits). A tag not wholly inside the image, or overlapping
    another, is a warning (the images are still made: extraction will name the missing tags).

    Args:
        scene: a scene with markers and the camera's sensor size.
        poses: ``bT_e`` by role (default :func:`learning_poses_of`).
        seed: the imaging noise is drawn from ``default_rng([seed, 1])``.
        warn: receives each warning as it is found (default: a ``VplanWarning``).

    Raises:
        InputError: no markers, no sensor size, ``q_initial`` not at the initial pose, a
            pose out of reach, a tag behind the camera or showing its back (``image ROLE: ...``).
    """
    from vplan_cli.core.rendering import (
        render_tags,
        robot_through_poses,
        sensor_image,
        tag_models,
        tag_views,
        visibility_problems,
    )

    if scene.markers is None:
        msg = f"scene {scene.name!r} has no markers: no images to render"
        raise InputError(msg)
    if poses is None:
        poses = learning_poses_of(scene)
    cam = scene.camera
    if cam.width is None or cam.height is None:
        msg = "camera.width and camera.height are needed to render the markers"
        raise InputError(msg)
    from vplan_cli.core.memory import check_memory

    check_memory(
        cam.width * cam.height * RENDER_BYTES_PER_PIXEL,
        f"rendering a {cam.width}x{cam.height} image",
        "use a smaller camera.width and camera.height",
    )
    joints: dict[str, np.ndarray] = {}
    if scene.robot is not None:
        joints = robot_through_poses(
            np.asarray(scene.robot.q_initial),
            poses,
            scene.robot.limits(),
            scene.robot.remove_pedestal,
        )
    markers = scene.markers
    ids = scene.feature_ids()
    models = tag_models(ids, scene.model_points(), *scene.tag_axes(), markers.size_m)
    imaging = scene.imaging
    K = np.asarray(cam.K, dtype=float)
    lens = cam.lens()
    bTc = cam.pose.matrix()
    rng = np.random.default_rng([seed, 1])
    images: dict[str, np.ndarray] = {}
    found: list[str] = []
    emit = warner(warn)
    for role, bTe in poses.items():
        with within(f"image {role}"):
            views = tag_views(K, bTc, bTe, models, markers.quiet_zone_cells)
        for problem in visibility_problems(cam.width, cam.height, views, lens=lens):
            found.append(f"image {role}: {problem}")
            emit(found[-1])
        with within(f"image {role}"):
            irradiance = render_tags(
                cam.width,
                cam.height,
                views,
                imaging.background_grey if imaging else 128,
                imaging.supersample if imaging else 8,
                lens,
            )
        images[role] = sensor_image(
            irradiance,
            imaging.blur_px if imaging else 0.0,
            imaging.noise_grey if imaging else 0.0,
            rng,
        )
    stamps = {role: SIM_EPOCH_NS + k * SIM_PERIOD_NS for k, role in enumerate(images)}
    return RenderedLearning(
        images=images,
        stamps_ns=stamps,
        joints=joints,
        width=cam.width,
        height=cam.height,
        K=K,
        warnings=tuple(found),
        lens=lens,
    )


def recording_frames(
    scene: Scene,
    fps: float,
    hold_s: float,
    move_s: float,
    seed: int = 0,
    poses: dict[str, np.ndarray] | None = None,
) -> Iterator[Frame]:
    """A continuous recording of the learning poses, one bag frame at a time (bounded memory).

    The robot holds each learning pose for ``hold_s`` and moves smoothly to the next in
    ``move_s`` (:mod:`vplan_cli.core.recording`); every frame is rendered with its own sensor
    noise (``default_rng([seed, 2])``). Stamps start at :data:`SIM_EPOCH_NS`.

    Raises:
        InputError: no markers or sensor size; ``fps``, ``hold_s``, ``move_s`` not positive.
    """
    from vplan_cli.core.recording import Timeline
    from vplan_cli.core.recording import recording_frames as frames_of
    from vplan_cli.core.rendering import render_tags, sensor_image, tag_models, tag_views
    from vplan_cli.io.imagebag import Frame

    if scene.markers is None:
        msg = f"scene {scene.name!r} has no markers: no images to record"
        raise InputError(msg)
    cam = scene.camera
    if cam.width is None or cam.height is None:
        msg = "camera.width and camera.height are needed to render the markers"
        raise InputError(msg)
    if poses is None:
        poses = learning_poses_of(scene)
    timeline = Timeline(tuple(poses), fps, hold_s, move_s)
    markers = scene.markers
    models = tag_models(
        scene.feature_ids(), scene.model_points(), *scene.tag_axes(), markers.size_m
    )
    imaging = scene.imaging
    K = np.asarray(cam.K, dtype=float)
    lens = cam.lens()  # rendered through, and recorded in the CameraInfo
    bTc = cam.pose.matrix()
    width, height = cam.width, cam.height
    rng = np.random.default_rng([seed, 2])

    def irradiance_at(bTe: np.ndarray) -> np.ndarray:
        views = tag_views(K, bTc, bTe, models, markers.quiet_zone_cells)
        background = imaging.background_grey if imaging else 128
        return render_tags(
            width, height, views, background, imaging.supersample if imaging else 8, lens
        )

    def sensor(irradiance: np.ndarray) -> np.ndarray:
        blur = imaging.blur_px if imaging else 0.0
        return sensor_image(irradiance, blur, imaging.noise_grey if imaging else 0.0, rng)

    for t, _, image in frames_of(timeline, poses, irradiance_at, sensor):
        yield Frame(
            image=image,
            stamp_ns=SIM_EPOCH_NS + round(t * 1e9),
            sensor_size=(width, height),
            K=K,
            distortion_model="plumb_bob" if lens is None else lens.model,
            D=None if lens is None else np.asarray(lens.coefficients()),
        )


def recording_length(scene: Scene, fps: float, hold_s: float, move_s: float) -> int:
    """Frames of :func:`recording_frames` (for a progress bar)."""
    from vplan_cli.core.recording import Timeline

    return Timeline(tuple(learning_poses_of(scene)), fps, hold_s, move_s).frame_count()
