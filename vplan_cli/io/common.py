"""Field types shared by the file models."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, model_validator

Vec2 = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]
Matrix3 = Annotated[list[Vec3], Field(min_length=3, max_length=3)]

ORTHONORMAL_TOL = 1e-6


class Model(BaseModel):
    """Base of every file model: unknown keys are ignored (the contract allows them)."""

    model_config = ConfigDict(extra="ignore", frozen=True)


class Pose(Model):
    """A rigid transform ``aTb``: the pose of frame b in frame a (metres)."""

    translation: Vec3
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
