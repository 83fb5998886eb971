"""Field types shared by the file models."""

from __future__ import annotations

import math
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

# Bounds: every number of every file is bounded to where the model is meaningful; a value
# beyond is a unit or file error, refused with the bound in the message.

METRES_BOUND = 100.0
"""Positions and translations, m: a robot cell is metres across, not hectometres."""

PIXEL_BOUND = 1e7
"""Pixel coordinates, px: no sensor is this large."""

SENSOR_BOUND = 65536
"""Sensor width and height, px."""

MATRIX_BOUND = 1e12
"""Entries of the projective matrices and vectors (pixels times pixels)."""

ID_BOUND = 2**31 - 1
"""Feature and tag ids."""

JOINT_BOUND_RAD = 4 * math.pi
"""Joint angles and limits, rad."""

MAX_FEATURES = 100_000
"""Features of one scene or image."""

Bounded = Annotated[float, Field(ge=-MATRIX_BOUND, le=MATRIX_BOUND, allow_inf_nan=False)]
Metres = Annotated[float, Field(ge=-METRES_BOUND, le=METRES_BOUND, allow_inf_nan=False)]
Pixel = Annotated[float, Field(ge=-PIXEL_BOUND, le=PIXEL_BOUND, allow_inf_nan=False)]
Id = Annotated[int, Field(ge=0, le=ID_BOUND)]
Radians = Annotated[float, Field(ge=-JOINT_BOUND_RAD, le=JOINT_BOUND_RAD, allow_inf_nan=False)]

Vec2 = Annotated[list[Bounded], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[Bounded], Field(min_length=3, max_length=3)]
Matrix3 = Annotated[list[Vec3], Field(min_length=3, max_length=3)]
Position = Annotated[list[Metres], Field(min_length=3, max_length=3)]
PixelPoint = Annotated[list[Pixel], Field(min_length=2, max_length=2)]

ORTHONORMAL_TOL = 1e-6


class Model(BaseModel):
    """Base of every file model: unknown keys are ignored (the contract allows them).

    Strict: a number must be a JSON number (``"12.5"`` and ``true`` are not), an integer an
    integer (``2.0`` is not).
    """

    model_config = ConfigDict(extra="ignore", frozen=True, strict=True)


class Pose(Model):
    """A rigid transform ``aTb``: the pose of frame b in frame a (metres)."""

    translation: Position = Field(description=f"metres, |each| <= {METRES_BOUND:g}")
    rotation: Matrix3 = Field(description="3x3 rotation matrix, rows first; must be orthonormal")

    @model_validator(mode="after")
    def _orthonormal(self) -> Pose:
        R = np.asarray(self.rotation)
        err = float(np.abs(R @ R.T - np.eye(3)).max())
        if err > ORTHONORMAL_TOL or np.linalg.det(R) < 0:
            msg = (
                f"rotation is not a proper rotation matrix (|R R^T - I| = {err:.2g}, "
                f"det = {np.linalg.det(R):.6f}); orthonormalise it (SVD)"
            )
            raise ValueError(msg)
        return self

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.translation
        return T

    @classmethod
    def from_matrix(cls, T: np.ndarray) -> Pose:
        """From a 4x4 homogeneous matrix."""
        return cls(translation=T[:3, 3].tolist(), rotation=T[:3, :3].tolist())
