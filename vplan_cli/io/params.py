"""The params file: the projective motion parameters of eq. (10) and their diagnostics."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

import numpy as np
from pydantic import Field, FiniteFloat, model_validator

from vplan_cli.core.planning import PlanCovariance
from vplan_cli.core.reconstruction import Center, LinearFit, ProjectiveReconstruction
from vplan_cli.errors import InputError
from vplan_cli.io.common import MAX_FEATURES, Id, Matrix3, Model, PixelPoint, Vec3
from vplan_cli.io.features import ImageSize
from vplan_cli.io.lens import CameraLens

DEPTH_BOUND = 1e6
"""Scaled depths (mean initial depth 1): a ratio beyond this is no rigid scene."""

CONDITION_BOUND = 1e12
"""Largest condition number of ``G01`` and ``normalisation`` that the planner can invert."""

Depth = Annotated[float, Field(gt=0, le=DEPTH_BOUND, allow_inf_nan=False)]

if TYPE_CHECKING:
    from vplan_cli.core import refinement
    from vplan_cli.core.planning import PlanArrays

Complex = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2, description="[re, im]")]


MODULUS_TOLERANCE = 0.05
"""|modulus - 1| of G01's complex eigenvalues above which the fit is not a rotation."""

NOISE_WARNING_PX = 3.0
"""A refined noise estimate above this (px per coordinate) means the model does not fit."""

IMAGE_RMS_RATIO = 2.5
"""One image fitting this many times worse than the whole refined fit is suspect."""


def complex_modulus(eig: np.ndarray) -> float | None:
    """Modulus of the complex pair among three eigenvalues (None when all are real)."""
    pair = eig[np.abs(eig.imag) > 1e-12 * np.abs(eig).max()]
    return float(np.abs(pair).mean()) if len(pair) else None


class FitReport(Model):
    """One linear system: its singular values and the reprojection residual of its fit."""

    singular_values: list[FiniteFloat] = Field(
        description="the system's largest singular value, then its smallest few (at most 3; "
        "not the whole spectrum since the O(N) solver), descending; the last is the null "
        "space (empty when the linear method refused and the refined residuals stand in, "
        "refinement.linear_refusal)"
    )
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


class PlanCovarianceBlocks(Model):
    """The covariance of what ``plan`` reads, by blocks (linear in the number of features)."""

    layout: str = Field(description="the order of the blocks' rows and columns")
    global_block: list[list[FiniteFloat]] = Field(
        min_length=15, max_length=15, description="15 x 15: G01 (9, row-major), g0, g01"
    )
    cross: list[list[list[FiniteFloat]]] = Field(
        description="per feature (ids order), 15 x 5: cov(globals, [initial depth, initial "
        "u, v, desired u, v])"
    )
    features: list[list[list[FiniteFloat]]] = Field(
        description="per feature (ids order), 5 x 5: cov([initial depth, initial u, v, "
        "desired u, v])"
    )

    @classmethod
    def of(cls, blocks: PlanCovariance, layout: str) -> PlanCovarianceBlocks:
        """From the core's blocks."""
        return cls(
            layout=layout,
            global_block=blocks.global_block.tolist(),
            cross=blocks.cross.tolist(),
            features=blocks.features.tolist(),
        )

    def arrays(self, n: int) -> PlanCovariance | None:
        """As the core's blocks, when they have the shapes for ``n`` features."""
        g = np.asarray(self.global_block, dtype=float)
        c = np.asarray(self.cross, dtype=float)
        f = np.asarray(self.features, dtype=float)
        if g.shape != (15, 15) or c.shape != (n, 15, 5) or f.shape != (n, 5, 5):
            return None
        return PlanCovariance(global_block=g, cross=c, features=f)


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
    start: Literal["linear", "affine"] = Field(
        "linear",
        description="the start that won: the linear solution (§2.1-2.3) or the affine "
        "factorisation of all learning images",
    )
    linear_refusal: str | None = Field(
        None, description="why the linear method refused these images (the refinement did not)"
    )
    noise_estimate_px: FiniteFloat | None = Field(
        None,
        ge=0,
        description="pixel noise per coordinate estimated from the refined residual, "
        "sqrt(sum r^2 / (residuals - free parameters))",
    )
    desired_std_px: list[Annotated[float, Field(ge=0, allow_inf_nan=False)]] | None = Field(
        None,
        description="per feature (ids order): standard deviation of the reprojected desired "
        "image, RMS over u and v, px (first order, from the Jacobian at the optimum)",
    )
    plan_covariance: list[list[FiniteFloat]] | None = Field(
        None,
        description="covariance of what plan reads, in the order of plan_parameter_layout "
        "(first order, from the Jacobian at the optimum)",
    )
    plan_parameter_layout: str | None = Field(
        None, description="the order of plan_covariance's rows and columns"
    )
    plan_covariance_blocks: PlanCovarianceBlocks | None = Field(
        None,
        description="the same covariance by blocks, all that plan needs (each waypoint "
        "depends on G01, g0, g01 and its own feature only); always written with the "
        "uncertainty, while plan_covariance, (5N+15)^2 entries, is written only up to "
        "100 features",
    )
    distortion: list[FiniteFloat] | None = Field(
        None,
        description="estimated radial terms [k1] or [k1, k2] (--distortion), about the "
        "estimated principal point, in the estimated K's normalised units",
    )
    distortion_std: list[FiniteFloat] | None = Field(
        None, description="their first-order standard deviations (from the residual RMS)"
    )

    @classmethod
    def of(cls, report: refinement.RefinementReport) -> RefinementReport:
        """From the core's report."""
        from vplan_cli.core.refinement import PLAN_BLOCKS_LAYOUT, PLAN_PARAMETER_LAYOUT

        u = report.uncertainty
        dense = None if u is None else u.plan_covariance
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
            start="affine" if report.start == "affine" else "linear",
            linear_refusal=report.linear_refusal,
            noise_estimate_px=None if u is None else u.noise_px,
            desired_std_px=None if u is None else u.desired_std_px.tolist(),
            plan_covariance=None if dense is None else dense.tolist(),
            plan_parameter_layout=None if dense is None else PLAN_PARAMETER_LAYOUT,
            plan_covariance_blocks=None
            if u is None
            else PlanCovarianceBlocks.of(u.plan_blocks, PLAN_BLOCKS_LAYOUT),
            distortion=None if report.distortion is None else report.distortion.tolist(),
            distortion_std=None
            if report.distortion_std is None
            else report.distortion_std.tolist(),
        )

    def plan_covariance_for(self, n: int) -> PlanCovariance | np.ndarray | None:
        """What ``plan`` propagates: the blocks, else (older files) the whole matrix."""
        if self.plan_covariance_blocks is not None:
            blocks = self.plan_covariance_blocks.arrays(n)
            if blocks is not None:
                return blocks
        return self.plan_covariance_array(n)

    def plan_covariance_array(self, n: int) -> np.ndarray | None:
        """``plan_covariance`` as an array, when present.

        Raises:
            InputError: it is not the (15 + 5N)² matrix of ``n`` features (a corrupt file).
        """
        if self.plan_covariance is None:
            return None
        size = 15 + 5 * n
        if len(self.plan_covariance) != size or any(len(r) != size for r in self.plan_covariance):
            msg = f"refinement.plan_covariance: must be {size}x{size} (15 + 5N, N = {n} features)"
            raise InputError(msg)
        return np.asarray(self.plan_covariance, dtype=float)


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
    G01_complex_modulus: FiniteFloat | None = Field(
        None,
        description="modulus of G01's complex eigenvalue pair (1 for a rotation, eq. 27); "
        "far from 1 the linear fit does not match a rigid motion",
    )
    refined: bool = Field(False, description="refined by maximum likelihood (--refine)")
    refinement: RefinementReport | None = Field(None, description="present when refined")
    image_size: ImageSize | None = Field(
        None, description="full sensor size, px, carried from the features file"
    )
    lens: CameraLens | None = Field(
        None,
        description="the lens the points were undistorted with: points, G01, g0, g01 are then "
        "in its ideal pinhole pixels, and plan distorts its waypoints back through it",
    )
    lens_source: Literal["features", "estimated"] | None = Field(
        None, description="features: the features file's camera; estimated: --distortion"
    )

    @model_validator(mode="after")
    def _lengths(self) -> Params:
        if (
            self.refinement is not None
            and self.refinement.desired_std_px is not None
            and len(self.refinement.desired_std_px) != len(self.ids)
        ):
            msg = "refinement.desired_std_px must have one entry per id"
            raise ValueError(msg)
        blocks = None if self.refinement is None else self.refinement.plan_covariance_blocks
        if blocks is not None and not (len(blocks.cross) == len(blocks.features) == len(self.ids)):
            msg = (
                "refinement.plan_covariance_blocks must have one cross and one features block "
                "per id"
            )
            raise ValueError(msg)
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
        pixel_rotations = rec.pixel_rotations()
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
                    G0r=pixel_rotations[role].tolist(),
                    g_bar=(T_inv @ est.g_bar).tolist(),
                    angle_deg=float(np.degrees(est.angle_rad)),
                    eigenvalues=cplx(est.eigenvalues),
                    axis_singular_values=est.axis_singular_values.tolist(),
                )
                for role, est in rec.rotations.items()
            },
            axes_min_eigenvalue=rec.axes_min_eigenvalue,
            G01_complex_modulus=complex_modulus(rec.G01_eigenvalues),
        )

    def fit_warnings(self) -> list[str]:
        """Warnings when the diagnostics say the model does not fit the images.

        ``G01``'s complex eigenvalues must have modulus 1 (a rotation, eq. 27): off by more
        than ``MODULUS_TOLERANCE`` the linear fit is not a rigid motion. Refined: a noise
        estimate above ``NOISE_WARNING_PX`` (no feature detector is that poor), or one
        image fitting ``IMAGE_RMS_RATIO`` times worse than all of them together.
        """
        out = []
        m = self.G01_complex_modulus
        if m is not None and abs(m - 1.0) > MODULUS_TOLERANCE:
            out.append(
                f"G01's complex eigenvalues have modulus {m:.4g}, not 1 as for a rotation: the "
                "fit is not a rigid motion (pixel noise, or learning motions that are not pure)"
            )
        r = self.refinement
        if r is None:
            return out
        if r.noise_estimate_px is not None and r.noise_estimate_px > NOISE_WARNING_PX:
            out.append(
                f"the refined fit leaves a noise estimate of {r.noise_estimate_px:.3g} px per "
                "coordinate: the rigid model does not fit (mismatched ids, lens distortion, or "
                "learning motions that are not pure)"
            )
        for role, rms in r.image_rms_px.items():
            if rms > IMAGE_RMS_RATIO * r.final_rms_px and rms > 0.5 * NOISE_WARNING_PX:
                out.append(
                    f"images.{role} fits the rigid model to {rms:.3g} px RMS, "
                    f"{rms / r.final_rms_px:.2g} x the whole fit: is it the pure motion its "
                    "role says?"
                )
        return out

    def arrays(self) -> PlanArrays:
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
