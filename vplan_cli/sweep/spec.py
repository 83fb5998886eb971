"""The sweep spec file and the grid of cases it defines (docs/contract.md, "Sweep spec")."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Annotated, Literal

from pydantic import (
    ConfigDict,
    Discriminator,
    Field,
    FiniteFloat,
    Tag,
    field_validator,
    model_validator,
)

from vplan_cli.core.reconstruction import DEFAULT_CENTER, Center
from vplan_cli.io.common import Model

MAX_CASES = 10_000_000
"""A grid larger than this is a mistake in the spec, not a study."""

NoisePx = Annotated[float, Field(ge=0, le=1e3, allow_inf_nan=False)]
Seed = Annotated[int, Field(ge=0, le=2**63 - 1)]
Points = Annotated[int, Field(ge=0, le=100_000)]
Length = Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)]
Angle = Annotated[float, Field(gt=0, lt=180, allow_inf_nan=False)]


def _unique(values: list[object], what: str) -> None:
    seen: list[object] = []
    for v in values:
        if v in seen:
            msg = f"{what}: {v!r} appears twice (every list is a grid axis)"
            raise ValueError(msg)
        seen.append(v)


class EstimatedJacobian(Model):
    """The servo's estimated Jacobian and its calibration errors (eq. 46).

    As ``vplan servo --jacobian estimated`` takes them.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    intrinsics_error: Annotated[float, Field(gt=-1, lt=1, allow_inf_nan=False)] = Field(
        0.0, description="relative: focal lengths and skew x (1+e), principal point x (1-e)"
    )
    camera_rotation_error_deg: FiniteFloat = Field(0.0, description="camera pose rotated, deg")
    camera_translation_error_m: FiniteFloat = Field(0.0, description="camera pose shifted, m")
    depth: Literal["planned", "constant", "true"] = Field(
        "planned", description="the depths of the estimated Jacobian"
    )
    depth_error: Annotated[float, Field(gt=-1, allow_inf_nan=False)] = Field(
        0.0, description="relative, multiplies the depths used"
    )


def _jacobian_kind(value: object) -> str:
    return "true" if isinstance(value, str) else "estimated"


JacobianAxis = Annotated[
    Annotated[Literal["true"], Tag("true")] | Annotated[EstimatedJacobian, Tag("estimated")],
    Discriminator(_jacobian_kind),
]
"""``"true"`` (eq. 45) or the errors of an estimated Jacobian (eq. 46)."""


class SweepSpec(Model):
    """A sweep: every list is a grid axis; the cases are the product of the axes.

    Unknown keys are an error here (a misspelt axis would silently run its default).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    format: Literal["vplan.sweep-spec"] = "vplan.sweep-spec"
    scenes: list[str] = Field(
        min_length=1, description="scene files, relative to the current directory"
    )
    noise_px: list[NoisePx] = Field(
        min_length=1, description="Gaussian pixel noise sigmas, drawn as vplan simulate draws it"
    )
    seeds: Annotated[int, Field(ge=1, le=MAX_CASES)] | list[Seed] = Field(
        description="a count n (seeds 0..n-1) or a list of seeds"
    )
    centers: list[Center] = Field(
        [DEFAULT_CENTER], min_length=1, description="reconstruct --center"
    )
    refine: list[bool] = Field([False], min_length=1, description="reconstruct --refine")
    points: list[Points] = Field([30], min_length=1, description="plan --points")
    servo: bool = Field(False, description="servo every plan with the scene's robot")
    learning_translation_m: list[Length] | None = Field(
        None,
        min_length=1,
        description="length of the learning translation, along the scene's direction; "
        "null: the scene's own",
    )
    learning_rotation_deg: list[Angle] | None = Field(
        None,
        min_length=1,
        description="angle of the learning rotations (rotated and rotated2), about the "
        "scene's axes; null: the scene's own",
    )
    jacobian: list[JacobianAxis] | None = Field(
        None,
        min_length=1,
        description='the servo\'s Jacobian: "true" (eq. 45) or the calibration errors of an '
        "estimated one (eq. 46); null: the true one. Needs servo: true",
    )

    @field_validator(
        "scenes",
        "noise_px",
        "centers",
        "refine",
        "points",
        "learning_translation_m",
        "learning_rotation_deg",
        "jacobian",
    )
    @classmethod
    def _no_repeats(cls, values: list[object] | None) -> list[object] | None:
        if values is not None:
            _unique(values, "values")
        return values

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, seeds: int | list[int]) -> int | list[int]:
        if isinstance(seeds, list):
            if not seeds:
                msg = "needs at least one seed"
                raise ValueError(msg)
            _unique(list(seeds), "seeds")
        return seeds

    @model_validator(mode="after")
    def _consistent(self) -> SweepSpec:
        if self.jacobian is not None and not self.servo:
            msg = "jacobian: is an axis of the servo; set servo: true or remove it"
            raise ValueError(msg)
        if self.case_count() > MAX_CASES:
            msg = f"the grid has {self.case_count()} cases (at most {MAX_CASES})"
            raise ValueError(msg)
        return self

    def seed_list(self) -> list[int]:
        """The seeds, in order."""
        return list(range(self.seeds)) if isinstance(self.seeds, int) else list(self.seeds)

    def case_count(self) -> int:
        """The number of cases of the grid."""
        n = self.seeds if isinstance(self.seeds, int) else len(self.seeds)
        for size in self._axis_sizes():
            n *= size
        return n

    def _axis_sizes(self) -> tuple[int, ...]:
        return (
            len(self.scenes),
            len(self.noise_px),
            len(self.centers),
            len(self.refine),
            len(self.points),
            len(self.learning_translation_m or [None]),
            len(self.learning_rotation_deg or [None]),
            len(self.jacobian or [None]) if self.servo else 1,
        )

    def cases(self) -> list[Case]:
        """Every case, in the grid's order (seeds vary fastest: a grid cell is contiguous)."""
        translations: list[float | None] = [None]
        if self.learning_translation_m is not None:
            translations = list(self.learning_translation_m)
        rotations: list[float | None] = [None]
        if self.learning_rotation_deg is not None:
            rotations = list(self.learning_rotation_deg)
        jacobians: list[JacobianAxis | None] = [None]
        if self.servo and self.jacobian is not None:
            jacobians = list(self.jacobian)
        seeds = self.seed_list()
        grid = itertools.product(*(range(n) for n in self._axis_sizes()), range(len(seeds)))
        return [
            Case(
                index=index,
                scene=s,
                noise_px=float(self.noise_px[n]),
                seed=seeds[k],
                center=self.centers[c],
                refine=self.refine[r],
                points=self.points[p],
                learning_translation_m=translations[t],
                learning_rotation_deg=rotations[a],
                jacobian=jacobians[j],
                servo=self.servo,
            )
            for index, (s, n, c, r, p, t, a, j, k) in enumerate(grid)
        ]


@dataclass(frozen=True)
class Case:
    """One case of the grid: deterministic from its values (the noise from its seed)."""

    index: int
    scene: int
    noise_px: float
    seed: int
    center: Center
    refine: bool
    points: int
    learning_translation_m: float | None
    learning_rotation_deg: float | None
    jacobian: JacobianAxis | None
    servo: bool

    @property
    def kind(self) -> Literal["linear", "refined", "servo"]:
        """What dominates the case's cost."""
        return "servo" if self.servo else "refined" if self.refine else "linear"
