"""The params file: the projective motion parameters of eq. (10) and their diagnostics."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

import numpy as np
from pydantic import Field, FiniteFloat, model_validator

from vplan_cli.core.reconstruction import Center, LinearFit, ProjectiveReconstruction
from vplan_cli.io.common import MAX_FEATURES, Id, Matrix3, Model, PixelPoint, Vec3
from vplan_cli.io.features import ImageSize

DEPTH_BOUND = 1e6
"""Scaled depths (mean initial depth 1): a ratio beyond this is no rigid scene."""

CONDITION_BOUND = 1e12
"""Largest condition number of ``G01`` and ``normalisation`` that the planner can invert."""

Depth = Annotated[float, Field(gt=0, le=DEPTH_BOUND, allow_inf_nan=False)]

if TYPE_CHECKING:
    from vplan_cli.core import refinement

Complex = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2, description="[re, im]")]


class FitReport(Model):
    """One linear system: its singular values and the reprojection residual of its fit."""

    singular_values: list[FiniteFloat] = Field(description="descending; the last is the null space")
    residual_rms_px: FiniteFloat
    residual_max_px: FiniteFloat

    @classmethod
    def of(cls, fit: LinearFit) -> FitReport:
        """From the core's :class:`LinearFit`."""
        return cls(
            singular_values=fit.singular_values.tolist(),
            residual_rms_px=fit.residual_rms_px,
            residual_max_px=fit.residual_max_px,
        )


class RotationReport(Model):
    """One pure learning rotation (eq. 22–23)."""

    G0r: Matrix3 = Field(description="projective rotation, pixels")
    g_bar: Vec3 = Field(description="(I - G0r) g0, pixels")
    angle_deg: FiniteFloat
    eigenvalues: list[Complex]
    axis_singular_values: Vec3 = Field(description="of I - G0r; the last is ~0 (the axis)")


class RefinementReport(Model):
    """The maximum-likelihood refinement over the rigid model (``vplan reconstruct --refine``)."""

    roles: list[str] = Field(description="the images fitted together")
    initial_rms_px: FiniteFloat = Field(
        description="reprojection RMS over all images of the rigid model at the linear solution"
    )
    final_rms_px: FiniteFloat = Field(description="reprojection RMS over all images, refined")
    image_rms_px: dict[str, FiniteFloat] = Field(description="refined reprojection RMS per image")
    evaluations: Annotated[int, Field(ge=0)]
    iterations: Annotated[int, Field(ge=0)]
    status: int = Field(description="scipy least_squares status (> 0: converged)")
    message: str
    intrinsics: Matrix3 | None = Field(
        None, description="estimated K, pixels (when a learning rotation fixes it)"
    )

    @classmethod
    def of(cls, report: refinement.RefinementReport) -> RefinementReport:
        """From the core's report."""
        return cls(
            roles=list(report.roles),
            initial_rms_px=report.initial_rms_px,
            final_rms_px=report.final_rms_px,
            image_rms_px=report.image_rms_px,
            evaluations=report.evaluations,
            iterations=report.iterations,
            status=report.status,
            message=report.message,
            intrinsics=None if report.intrinsics is None else report.intrinsics.tolist(),
        )


class Params(Model):
    """A params file (``vplan reconstruct`` -> ``vplan plan``): pixels, depths scaled."""

    format: Literal["vplan.params"] = "vplan.params"
    version: Literal[1] = 1
    center: Center
    ids: list[Id] = Field(min_length=6, max_length=MAX_FEATURES, description="unique")
    initial_points: list[PixelPoint] = Field(description="observed p_i^0, pixels, in ids order")
    desired_points: list[PixelPoint] = Field(description="observed p_i^1, pixels, in ids order")
    initial_depths: list[Depth] = Field(description="z_i^0 up to scale (mean 1), <= 1e6")
    desired_depths: list[Depth]
    G01: Matrix3 = Field(description="projective rotation, eq. (11), pixel frame, eigenvalue 1")
    g0: Vec3 = Field(
        description="virtual image point of the centre, eq. (12), pixel homogeneous, depth scale"
    )
    g01: Vec3 = Field(description="virtual epipole, eq. (13), pixel homogeneous, depth scale")
    normalisation: Matrix3 = Field(
        description="conditioning similarity T used by the solver: pixels -> normalised frame"
    )
    rotation_angle_deg: FiniteFloat = Field(description="θ of eq. (27)")
    G01_eigenvalues: list[Complex]
    fits: dict[str, FitReport]
    rotations: dict[str, RotationReport] = Field(default_factory=dict)
    axes_min_eigenvalue: FiniteFloat | None = None
    refined: bool = Field(False, description="refined by maximum likelihood (--refine)")
    refinement: RefinementReport | None = Field(None, description="present when refined")
    image_size: ImageSize | None = Field(
        None, description="full sensor size, px, carried from the features file"
    )

    @model_validator(mode="after")
    def _lengths(self) -> Params:
        n = len(self.ids)
        if len(set(self.ids)) != n:
            dup = sorted({i for i in self.ids if self.ids.count(i) > 1})
            msg = f"ids: duplicate ids {dup}"
            raise ValueError(msg)
        for name in ("initial_points", "desired_points", "initial_depths", "desired_depths"):
            if len(getattr(self, name)) != n:
                msg = f"{name} has {len(getattr(self, name))} entries, ids has {n}"
                raise ValueError(msg)
        for name in ("G01", "normalisation"):
            cond = float(np.linalg.cond(np.asarray(getattr(self, name), dtype=float)))
            if not cond < CONDITION_BOUND:
                msg = (
                    f"{name} is singular or nearly (condition number {cond:.3g} >= "
                    f"{CONDITION_BOUND:g}): "
                    "not a reconstruction; rerun vplan reconstruct"
                )
                raise ValueError(msg)
        return self

    @classmethod
    def of(cls, rec: ProjectiveReconstruction) -> Params:
        """From the core's reconstruction."""
        T_inv = np.linalg.inv(rec.normalisation)
        T = rec.normalisation

        def cplx(eig: np.ndarray) -> list[list[float]]:
            return [[float(e.real), float(e.imag)] for e in eig]

        return cls(
            center=rec.center,
            ids=rec.ids.tolist(),
            initial_points=rec.initial_points.tolist(),
            desired_points=rec.desired_points.tolist(),
            initial_depths=rec.initial_depths.tolist(),
            desired_depths=rec.desired_depths.tolist(),
            G01=rec.G01.tolist(),
            g0=rec.g0.tolist(),
            g01=rec.g01.tolist(),
            normalisation=T.tolist(),
            rotation_angle_deg=float(np.degrees(rec.rotation_angle_rad)),
            G01_eigenvalues=cplx(rec.G01_eigenvalues),
            fits={role: FitReport.of(fit) for role, fit in rec.fits.items()},
            rotations={
                role: RotationReport(
                    G0r=(T_inv @ est.G @ T).tolist(),
                    g_bar=(T_inv @ est.g_bar).tolist(),
                    angle_deg=float(np.degrees(est.angle_rad)),
                    eigenvalues=cplx(est.eigenvalues),
                    axis_singular_values=est.axis_singular_values.tolist(),
                )
                for role, est in rec.rotations.items()
            },
            axes_min_eigenvalue=rec.axes_min_eigenvalue,
        )

    def arrays(self) -> dict[str, np.ndarray]:
        """The quantities :func:`plan_image_trajectory` needs, as arrays."""
        return {
            "G01": np.asarray(self.G01, dtype=float),
            "g0": np.asarray(self.g0, dtype=float),
            "g01": np.asarray(self.g01, dtype=float),
            "initial_points": np.asarray(self.initial_points, dtype=float),
            "initial_depths": np.asarray(self.initial_depths, dtype=float),
            "normalisation": np.asarray(self.normalisation, dtype=float),
            "desired_points": np.asarray(self.desired_points, dtype=float),
        }
