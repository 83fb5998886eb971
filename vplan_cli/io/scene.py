"""The scene file: camera, feature model, poses, learning motions, robot, markers."""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, FiniteFloat, field_validator, model_validator

from vplan_cli.core.lens import DistortionModel, Lens
from vplan_cli.core.simulation import LearningMotions
from vplan_cli.errors import InputError
from vplan_cli.io.common import (
    MAX_FEATURES,
    SENSOR_BOUND,
    Id,
    Matrix3,
    Model,
    Pose,
    Position,
    Radians,
    Vec3,
)

FOCAL_BOUND_PX = 1e6
"""Focal lengths, skew and principal point of ``K``, px (a 1e6 px focal length is a telescope)."""

MARKER_BOUND_M = 10.0
"""Marker side, m."""

BLUR_BOUND_PX = 25.0
"""Gaussian blur sigma, px: beyond, the tags are smeared into the background (and OpenCV's
kernel takes minutes, then crashes near 1e4)."""

Sensor = Annotated[int, Field(gt=0, le=SENSOR_BOUND)]

APRILTAG_36H11_COUNT = 587
"""Number of ids in the AprilTag 36h11 family."""


class Camera(Model):
    """A pinhole camera fixed in the robot base frame (eye-to-hand)."""

    K: Matrix3 = Field(
        description="intrinsics, upper triangular with K[2] = [0, 0, 1]; skew allowed; "
        f"focal lengths in [1, {FOCAL_BOUND_PX:g}] px, |skew|, |principal point| <= "
        f"{FOCAL_BOUND_PX:g} px"
    )
    pose: Pose = Field(description="bTc: the camera frame in the robot base frame")
    width: Sensor | None = Field(None, description=f"sensor width, px (<= {SENSOR_BOUND})")
    height: Sensor | None = Field(None, description=f"sensor height, px (<= {SENSOR_BOUND})")
    distortion_model: DistortionModel | None = Field(
        None, description="lens distortion model (CameraInfo names); none = a pinhole"
    )
    D: list[FiniteFloat] | None = Field(
        None, description="distortion coefficients, CameraInfo order (with distortion_model)"
    )

    @field_validator("K")
    @classmethod
    def _intrinsics(cls, K: list[list[float]]) -> list[list[float]]:
        if K[1][0] != 0 or K[2] != [0, 0, 1] or K[0][0] <= 0 or K[1][1] <= 0:
            msg = "must be upper triangular with positive focal lengths and last row [0, 0, 1]"
            raise ValueError(msg)
        for r, c in ((0, 0), (1, 1)):
            if not 1 <= K[r][c] <= FOCAL_BOUND_PX:
                bound = f"[1, {FOCAL_BOUND_PX:g}] px"
                msg = f"K[{r}][{c}] = {K[r][c]:g}: a focal length must be in {bound}"
                raise ValueError(msg)
        for r, c in ((0, 1), (0, 2), (1, 2)):
            if abs(K[r][c]) > FOCAL_BOUND_PX:
                msg = f"K[{r}][{c}] = {K[r][c]:g}: must be within +-{FOCAL_BOUND_PX:g} px"
                raise ValueError(msg)
        return K

    @model_validator(mode="after")
    def _distortion(self) -> Camera:
        if (self.distortion_model is None) != (self.D is None):
            msg = "distortion_model and D go together (give both or neither)"
            raise ValueError(msg)
        try:
            self.lens()
        except InputError as err:
            raise ValueError(err.message) from None
        return self

    def lens(self) -> Lens | None:
        """The camera's lens, or ``None`` for a pinhole camera (no distortion given)."""
        if self.distortion_model is None or self.D is None:
            return None
        return Lens(np.asarray(self.K, dtype=float), self.distortion_model, np.asarray(self.D))


class FeaturePoint(Model):
    """A feature point rigidly attached to the end-effector."""

    id: Id
    position: Position = Field(description="in the end-effector frame, metres")


class AxisAngle(Model):
    """A rotation about an axis through the end-effector origin."""

    axis: Vec3 = Field(description="in the initial end-effector frame; need not be unit")
    angle_deg: Annotated[float, Field(ge=-360, le=360, allow_inf_nan=False)] = Field(
        description="degrees, in [-360, 360]"
    )

    @field_validator("axis")
    @classmethod
    def _nonzero(cls, axis: list[float]) -> list[float]:
        if math.hypot(*axis) < 1e-12:
            msg = "axis must be non-zero"
            raise ValueError(msg)
        return axis

    def rotvec(self) -> np.ndarray:
        """The rotation vector (rad)."""
        a = np.asarray(self.axis, dtype=float)
        rotvec: np.ndarray = a / np.linalg.norm(a) * math.radians(self.angle_deg)
        return rotvec


class Learning(Model):
    """The learning motions from the initial pose (paper §2.1–2.2); the paper leaves them open."""

    translation: Position = Field(
        description="pure translation, initial end-effector frame, metres"
    )
    rotation: AxisAngle = Field(description="pure rotation about the end-effector origin")
    rotation2: AxisAngle | None = Field(
        None, description="a second pure rotation about a different axis (--center origin)"
    )
    notes: str | None = None


class Robot(Model):
    """The manipulator that carries the features."""

    model: Literal["puma560"] = "puma560"
    remove_pedestal: bool = Field(
        True,
        description="shift the base down by d1 so that the model matches the 1996 MATLAB "
        "toolbox used by the paper (docs/pitfalls.md)",
    )
    q_initial: Annotated[list[Radians], Field(min_length=6, max_length=6)] = Field(
        description="initial joints, rad (|each| <= 4 pi)"
    )
    joint_limits: list[Annotated[list[Radians], Field(min_length=2, max_length=2)]] | None = Field(
        None, description="[lower, upper] per joint, rad (|each| <= 4 pi); default (-pi, pi)"
    )

    @field_validator("joint_limits")
    @classmethod
    def _limits(cls, limits: list[list[float]] | None) -> list[list[float]] | None:
        if limits is not None:
            if len(limits) != 6:
                msg = f"need 6 [lower, upper] pairs, got {len(limits)}"
                raise ValueError(msg)
            for j, (lo, hi) in enumerate(limits):
                if not lo < hi:
                    msg = f"joint {j + 1}: lower {lo} is not below upper {hi}"
                    raise ValueError(msg)
        return limits

    def limits(self) -> np.ndarray:
        """(6, 2) joint limits, rad."""
        if self.joint_limits is None:
            return np.tile([-math.pi, math.pi], (6, 1))
        return np.asarray(self.joint_limits, dtype=float)


class Tag(Model):
    """A square fiducial whose centre is the feature point of the same id."""

    id: Id
    normal: Vec3 = Field(description="outward normal of the tag face, end-effector frame")
    up: Vec3 = Field(
        description="direction from the tag centre towards its top edge as the tag is read, "
        "end-effector frame (projected onto the tag plane; must not be parallel to normal)"
    )

    @model_validator(mode="after")
    def _frame(self) -> Tag:
        n, u = np.asarray(self.normal, dtype=float), np.asarray(self.up, dtype=float)
        if np.linalg.norm(n) < 1e-12:
            msg = "normal must be non-zero"
            raise ValueError(msg)
        cross, scale = float(np.linalg.norm(np.cross(n, u))), float(np.linalg.norm(n))
        if cross <= 1e-3 * scale * max(float(np.linalg.norm(u)), 1e-12):
            msg = "up must not be zero or parallel to normal"
            raise ValueError(msg)
        return self


class Markers(Model):
    """Fiducials that let a scene be rendered as images (AprilTag 36h11, docs/contract.md)."""

    dictionary: Literal["apriltag_36h11"] = "apriltag_36h11"
    size_m: Annotated[float, Field(gt=0, le=MARKER_BOUND_M, allow_inf_nan=False)] = Field(
        description=f"black square side (8 of the tag's 10 cells), metres (<= {MARKER_BOUND_M:g})"
    )
    quiet_zone_cells: Annotated[int, Field(ge=1, le=8)] = Field(
        1, description="white border around the black square, in tag cells (size_m / 8)"
    )
    tags: list[Tag] = Field(min_length=1, max_length=APRILTAG_36H11_COUNT)

    @field_validator("tags")
    @classmethod
    def _unique_ids(cls, tags: list[Tag]) -> list[Tag]:
        ids = [t.id for t in tags]
        if len(set(ids)) != len(ids):
            msg = f"duplicate tag ids {sorted({i for i in ids if ids.count(i) > 1})}"
            raise ValueError(msg)
        if max(ids) >= APRILTAG_36H11_COUNT:
            msg = f"AprilTag 36h11 has ids 0..{APRILTAG_36H11_COUNT - 1}, got {max(ids)}"
            raise ValueError(msg)
        return tags


class Imaging(Model):
    """Image formation settings for rendered scenes."""

    noise_grey: Annotated[float, Field(ge=0, le=255, allow_inf_nan=False)] = Field(
        0.0, description="sensor noise sigma, grey levels (<= 255)"
    )
    blur_px: Annotated[float, Field(ge=0, le=BLUR_BOUND_PX, allow_inf_nan=False)] = Field(
        0.0, description=f"Gaussian blur sigma, px (<= {BLUR_BOUND_PX:g})"
    )
    background_grey: Annotated[int, Field(ge=0, le=255)] = 128
    supersample: Annotated[int, Field(ge=1, le=32)] = Field(
        8, description="anti-aliasing: s x s point samples of the ideal tags per pixel"
    )


class Scene(Model):
    """A scene: everything needed to simulate the learning images and a servo run."""

    name: str
    description: str | None = None
    camera: Camera
    features: list[FeaturePoint] = Field(min_length=1, max_length=MAX_FEATURES)
    initial_pose: Pose = Field(description="bT0: initial end-effector pose in the base frame")
    desired_pose: Pose = Field(description="bT1: desired end-effector pose in the base frame")
    learning: Learning
    robot: Robot | None = None
    markers: Markers | None = None
    imaging: Imaging | None = None

    @field_validator("features")
    @classmethod
    def _unique_ids(cls, features: list[FeaturePoint]) -> list[FeaturePoint]:
        ids = [f.id for f in features]
        if len(set(ids)) != len(ids):
            dup = sorted({i for i in ids if ids.count(i) > 1})
            msg = f"duplicate feature ids {dup}"
            raise ValueError(msg)
        return features

    @model_validator(mode="after")
    def _markers_match_features(self) -> Scene:
        if self.markers is not None:
            tag_ids = {t.id for t in self.markers.tags}
            feature_ids = {f.id for f in self.features}
            if tag_ids != feature_ids:
                msg = (
                    f"markers.tags ids {sorted(tag_ids)} must equal the feature ids "
                    f"{sorted(feature_ids)} (the tag centre is the feature point)"
                )
                raise ValueError(msg)
        return self

    def feature_ids(self) -> np.ndarray:
        """(N,) feature ids in file order."""
        return np.array([f.id for f in self.features], dtype=int)

    def tag_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) tag normals and up directions in feature order (the scene must have markers)."""
        if self.markers is None:
            msg = "scene has no markers"
            raise ValueError(msg)
        by_id = {t.id: t for t in self.markers.tags}
        ids = self.feature_ids()
        normals = np.array([by_id[int(i)].normal for i in ids], dtype=float)
        ups = np.array([by_id[int(i)].up for i in ids], dtype=float)
        return normals, ups

    def model_points(self) -> np.ndarray:
        """(N, 3) feature positions in the end-effector frame."""
        return np.array([f.position for f in self.features], dtype=float)


def learning_motions(scene: Scene) -> LearningMotions:
    """The scene's learning motions as the core's :class:`LearningMotions`."""
    learning = scene.learning
    return LearningMotions(
        translation=np.asarray(learning.translation, dtype=float),
        rotation=learning.rotation.rotvec(),
        rotation2=None if learning.rotation2 is None else learning.rotation2.rotvec(),
    )
