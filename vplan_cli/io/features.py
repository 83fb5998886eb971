"""The features file: image points of each learning image, by feature id (docs/contract.md)."""

from __future__ import annotations

from typing import Annotated, Generic, TypeVar

import numpy as np
from pydantic import Field, field_validator

from vplan_cli.core.roles import REQUIRED_ROLES, ROLES, Role
from vplan_cli.io.common import MAX_FEATURES, SENSOR_BOUND, Id, Model, Pixel
from vplan_cli.io.lens import CameraLens

Sensor = Annotated[int, Field(gt=0, le=SENSOR_BOUND)]

__all__ = ["REQUIRED_ROLES", "ROLES", "Role"]

T = TypeVar("T")


class ImagePoint(Model):
    """One feature in one image, in full-sensor pixel coordinates."""

    id: Id
    u: Pixel
    v: Pixel


class ImageFeatures(Model):
    """The points of one image; their order is not significant."""

    points: list[ImagePoint] = Field(max_length=MAX_FEATURES)
    unrefined: list[Id] = Field(
        default_factory=list,
        description="ids whose sub-pixel refinement failed in this image (vplan extract): "
        "their points come from the detector's own corners, less accurate",
    )
    frames: Annotated[int, Field(ge=1, lt=2**63)] | None = Field(
        default=None,
        description="frames of a still segment the points are the mean of (capture --still)",
    )

    @field_validator("points")
    @classmethod
    def _unique_ids(cls, points: list[ImagePoint]) -> list[ImagePoint]:
        seen: set[int] = set()
        for point in points:
            if point.id in seen:
                msg = f"duplicate id {point.id}"
                raise ValueError(msg)
            seen.add(point.id)
        return points

    def as_dict(self) -> dict[int, tuple[float, float]]:
        """Map id -> (u, v)."""
        return {p.id: (p.u, p.v) for p in self.points}

    @classmethod
    def from_arrays(cls, ids: np.ndarray, uv: np.ndarray) -> ImageFeatures:
        """From ids (N,) and pixel coordinates (N, 2)."""
        return cls(
            points=[
                ImagePoint(id=int(i), u=float(u), v=float(v))
                for i, (u, v) in zip(ids, uv, strict=True)
            ]
        )


class RoleImages(Model, Generic[T]):
    """Something per learning image, by role (core/roles.py); the required roles first."""

    initial: T
    translated: T
    desired: T
    rotated: T | None = None
    rotated2: T | None = None

    def roles(self) -> dict[str, T]:
        """The images present, by role, in the order of ``ROLES``."""
        return {r: img for r in ROLES if (img := getattr(self, r)) is not None}


class Images(RoleImages[ImageFeatures]):
    """The learning images by role. ``initial``, ``translated`` and ``desired`` are required."""


class ImageSize(Model):
    """The full sensor size the pixel coordinates refer to."""

    width: Sensor
    height: Sensor


class Features(Model):
    """A features file."""

    images: Images
    image_size: ImageSize | None = Field(
        None,
        description="full sensor size, px, when the features came from images (the default "
        "of plan --keep-in-view)",
    )
    camera: CameraLens | None = Field(
        None,
        description="the lens the images were taken through (CameraInfo K, distortion_model, "
        "D); when present, reconstruct undistorts the points and plan writes real pixels",
    )

    def roles(self) -> dict[str, ImageFeatures]:
        """The images present, by role."""
        return self.images.roles()
