"""The lens record shared by the features, params and scene files (docs/contract.md).

``{"K": [[...]], "distortion_model": "plumb_bob" | "rational_polynomial" | "equidistant",
"D": [...]}``: the lens as ROS ``sensor_msgs/CameraInfo`` gives it (``k``, ``distortion_model``,
``d``), see :mod:`vplan_cli.core.lens` for the models.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Protocol, cast

import numpy as np
from pydantic import Field, FiniteFloat, model_validator

from vplan_cli.core.lens import COEFFICIENTS, DistortionModel, Lens
from vplan_cli.errors import InputError
from vplan_cli.io.common import Matrix3, Model


class CameraLens(Model):
    """Intrinsics and lens distortion, in CameraInfo's terms (skew allowed in ``K``)."""

    K: Matrix3 = Field(description="intrinsics, upper triangular with K[2] = [0, 0, 1]")
    distortion_model: DistortionModel = Field(description="CameraInfo distortion_model")
    D: list[FiniteFloat] = Field(
        description="CameraInfo d: plumb_bob [k1, k2, p1, p2, k3], rational_polynomial "
        "[k1, k2, p1, p2, k3, k4, k5, k6], equidistant [k1, k2, k3, k4]; shorter lists are "
        "padded with zeros"
    )

    @model_validator(mode="after")
    def _valid(self) -> CameraLens:
        K = self.K
        if K[1][0] != 0 or K[2] != [0, 0, 1] or K[0][0] <= 0 or K[1][1] <= 0:
            msg = "K must be upper triangular with positive focal lengths and last row [0, 0, 1]"
            raise ValueError(msg)
        n = COEFFICIENTS[self.distortion_model]
        if len(self.D) > n and any(self.D[n:]):
            msg = f"D: {self.distortion_model} has {n} coefficients, got {len(self.D)}"
            raise ValueError(msg)
        try:
            self.lens()
        except InputError as err:
            raise ValueError(err.message) from None
        return self

    def lens(self) -> Lens:
        """The core's :class:`Lens`."""
        return Lens(np.asarray(self.K, dtype=float), self.distortion_model, np.asarray(self.D))

    @classmethod
    def of(cls, lens: Lens) -> CameraLens:
        """From the core's :class:`Lens`."""
        return cls(K=lens.K.tolist(), distortion_model=lens.model, D=lens.coefficients())

    @classmethod
    def from_camera_info(
        cls, K: Iterable[Iterable[float]] | None, distortion_model: str | None, D: Iterable[float]
    ) -> CameraLens | None:
        """From a recorded CameraInfo; ``None`` when it holds no usable calibration.

        An uncalibrated camera publishes ``K = 0`` and an empty ``D``: no lens. A model
        vplan does not know, with non-zero coefficients, is an error (``ValueError``).
        """
        d = [float(x) for x in D]
        if K is None:
            return None
        k = np.asarray([list(r) for r in K], dtype=float)
        if k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
            return None
        if distortion_model not in COEFFICIENTS:
            if any(d):
                msg = (
                    f"distortion model {distortion_model!r} is not supported "
                    f"(known: {', '.join(COEFFICIENTS)})"
                )
                raise ValueError(msg)
            distortion_model, d = "plumb_bob", []
        model = cast(DistortionModel, distortion_model)  # one of COEFFICIENTS: checked above
        return cls(K=(k / k[2, 2]).tolist(), distortion_model=model, D=d[: COEFFICIENTS[model]])


class _CameraInfoLike(Protocol):
    @property
    def K(self) -> list[list[float]] | None: ...
    @property
    def distortion_model(self) -> str | None: ...
    @property
    def D(self) -> list[float] | None: ...


def lens_of_capture(cameras: Mapping[str, _CameraInfoLike | None]) -> CameraLens | None:
    """The one lens of a capture's images (their recorded CameraInfo), or ``None``.

    Raises:
        InputError: the images disagree about the lens, or its model is unknown.
    """
    found: dict[str, CameraLens | None] = {}
    for role, cam in cameras.items():
        if cam is None:
            found[role] = None
            continue
        try:
            found[role] = CameraLens.from_camera_info(cam.K, cam.distortion_model, cam.D or [])
        except ValueError as err:
            msg = f"images.{role}.camera: {err}"
            raise InputError(msg) from None
    lenses = {role: lens for role, lens in found.items() if lens is not None}
    if not lenses:
        return None
    first_role, first = next(iter(lenses.items()))
    for role, lens in found.items():
        if lens != first:
            msg = (
                f"images.{role}.camera and images.{first_role}.camera record different lenses "
                "(K or D); the learning images must come from one calibrated camera"
            )
            raise InputError(msg)
    return first
