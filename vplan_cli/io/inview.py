"""The plan sidecar ``TRAJ.plan.json`` of ``vplan plan --keep-in-view``: what was chosen and why."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, FiniteFloat

from vplan_cli.core.visibility import ImageRectangle, KeptInViewPlan, Visibility
from vplan_cli.io.common import SENSOR_BOUND, Model, Vec2, Vec3
from vplan_cli.io.features import ImageSize
from vplan_cli.io.params import Params

Fraction = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]


class ViewRectangle(ImageSize):
    """The rectangle the features had to stay in: pixel centres ``0..width-1``, less a margin."""

    margin_px: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0


class CentreRecord(Model):
    """The centre that moves on a straight line: ``c = depth (u, v, 1)`` in scaled pixel space."""

    w: Vec3 = Field(description="the centre as a scaled pixel vector (the g0 of eq. 12)")
    image: Vec2 | None = Field(
        None, description="its image (u, v), px; absent when its depth is zero"
    )
    depth: FiniteFloat = Field(description="its scaled depth (mean initial feature depth 1)")


class TimingRecord(Model):
    """The two monotone profiles of σ: linear over their interval, constant outside."""

    name: str
    rotation: Annotated[list[Fraction], Field(min_length=2, max_length=2)] = Field(
        description="σ interval over which the rotation runs"
    )
    translation: Annotated[list[Fraction], Field(min_length=2, max_length=2)] = Field(
        description="σ interval over which the centre moves"
    )


class ViaRecord(Model):
    """A via orientation ``G01^a G0r^b G0r2^c``, reached at fraction ``at`` of the rotation."""

    name: str
    exponents: Vec3 = Field(description="a, b, c")
    at: Fraction


class VisibilityRecord(Model):
    """Where a plan came closest to the image edge."""

    worst_margin_px: float = Field(
        description="smallest distance of any waypoint to the image edge (negative: outside; "
        "-inf is written as null when a feature was behind the camera)"
    )
    feature_id: int = Field(description="the feature at the worst margin")
    step: Annotated[int, Field(ge=0)]
    min_depth: FiniteFloat = Field(description="smallest scaled depth of any waypoint")
    behind_camera: bool
    path_length_px: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        description="summed image path of all features"
    )

    @classmethod
    def of(cls, vis: Visibility, ids: np.ndarray, length: float) -> VisibilityRecord:
        """From the core's :class:`Visibility`."""
        margin = vis.worst_margin_px
        return cls(
            worst_margin_px=margin if np.isfinite(margin) else -1e300,
            feature_id=int(ids[vis.feature]),
            step=vis.step,
            min_depth=vis.min_depth,
            behind_camera=vis.behind_camera,
            path_length_px=length if np.isfinite(length) else 1e300,
        )


class PlanRecord(Model):
    """A plan sidecar (``vplan plan --keep-in-view``): the choices behind TRAJ.csv."""

    format: Literal["vplan.plan"] = "vplan.plan"
    version: Literal[1] = 1
    trajectory: str = Field(description="the trajectory CSV this describes (file name)")
    image: ViewRectangle
    searched: bool = Field(description="false: the default plan already stayed in view")
    centre: CentreRecord
    timing: TimingRecord
    via: ViaRecord | None = None
    chosen: VisibilityRecord = Field(description="the written plan")
    default: VisibilityRecord = Field(description="the default plan (params centre, synchronous)")
    programmes: Annotated[int, Field(ge=0)] = Field(
        0, description="linear programmes solved (one per timing / via pose)"
    )
    feasible: list[str] = Field(
        default_factory=list, description="the timings / via poses that had an in-view centre"
    )

    @classmethod
    def of(
        cls, plan: KeptInViewPlan, rect: ImageRectangle, ids: np.ndarray, trajectory: str
    ) -> PlanRecord:
        """From the core's :class:`KeptInViewPlan`."""
        choice = plan.choice
        u, v, z = choice.centre_image
        via = choice.via
        return cls(
            trajectory=trajectory,
            image=ViewRectangle(width=rect.width, height=rect.height, margin_px=rect.margin_px),
            searched=plan.searched,
            centre=CentreRecord(
                w=[float(x) for x in choice.centre],
                image=[u, v] if np.isfinite(u) and np.isfinite(v) else None,
                depth=z,
            ),
            timing=TimingRecord(
                name=choice.timing.name,
                rotation=list(choice.timing.rotation),
                translation=list(choice.timing.translation),
            ),
            via=None
            if via is None
            else ViaRecord(name=via.name, exponents=list(via.exponents), at=via.at),
            chosen=VisibilityRecord.of(plan.visibility, ids, plan.path_length_px),
            default=VisibilityRecord.of(plan.default_visibility, ids, plan.default_path_length_px),
            programmes=plan.candidates,
            feasible=plan.feasible,
        )


def sidecar_path(trajectory: Path) -> Path:
    """``TRAJ.csv`` -> ``TRAJ.plan.json`` (beside it)."""
    return trajectory.with_name(f"{trajectory.stem}.plan.json")


def parse_image_size(text: str) -> tuple[int, int]:
    """``"1280x1024"`` -> ``(1280, 1024)``.

    Raises:
        ValueError: not ``WxH`` with positive integers.
    """
    parts = text.lower().replace("×", "x").split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        msg = f"expected WIDTHxHEIGHT in pixels, like 1280x1024, got {text!r}"
        raise ValueError(msg)
    w, h = (int(p) for p in parts)
    if w <= 1 or h <= 1:
        msg = f"width and height must be > 1 px, got {text!r}"
        raise ValueError(msg)
    if max(w, h) > SENSOR_BOUND:
        msg = f"width and height must be <= {SENSOR_BOUND} px (a sensor's size), got {text!r}"
        raise ValueError(msg)
    return w, h


def commit_together(writers: list[tuple[Path, Callable[[Path], None]]]) -> None:
    """Write several outputs all or none, through the one output transaction (io/files).

    ``writers`` pairs each destination with ``write(tmp_path)``.
    """
    from vplan_cli.io.files import Outputs

    with Outputs() as outs:
        for dest, _ in writers:
            outs.file(dest)
        for dest, write in writers:
            write(outs.stage(dest))
        outs.commit()


def plan_params_in_view(prm: Params, sigmas: np.ndarray, rect: ImageRectangle) -> KeptInViewPlan:
    """:func:`plan_in_view` of a params file (its learning rotations give the via poses)."""
    from vplan_cli.core.visibility import plan_in_view

    rotations = {role: np.asarray(r.G0r, dtype=float) for role, r in prm.rotations.items()}
    return plan_in_view(prm.arrays(), sigmas, rect, rotations, np.asarray(prm.ids))
