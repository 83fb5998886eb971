"""What a sweep found: ``DIR/summary.json`` per grid cell, and its plots.

A grid cell is every axis but the seed. Statistics are over the cases of the cell whose
status is ``ok``; rates are over all its cases. matplotlib is imported only to plot.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, FiniteFloat

from vplan_cli.core.reconstruction import Center
from vplan_cli.io.common import Model
from vplan_cli.sweep.spec import Case, JacobianAxis, SweepSpec
from vplan_cli.sweep.store import SweepRow

Rate = Annotated[float, Field(ge=0, le=1)]
PlotFormat = Literal["png", "pdf", "svg"]


class Spread(Model):
    """Median and 90th percentile over the ``ok`` cases of a cell (null when there are none)."""

    median: FiniteFloat | None = None
    p90: FiniteFloat | None = None


class Cell(Model):
    """One grid cell: the axes' values (null = the scene's own) and what its cases gave."""

    scene: str
    noise_px: FiniteFloat
    center: Center
    refine: bool
    points: int
    learning_translation_m: FiniteFloat | None = None
    learning_rotation_deg: FiniteFloat | None = None
    jacobian: JacobianAxis | None = None
    cases: int = Field(ge=1, description="seeds")
    ok: int = Field(ge=0)
    refused: int = Field(ge=0)
    failed: int = Field(ge=0)
    success_rate: Rate = Field(description="ok / cases")
    plan_error_max_px: Spread
    plan_error_rms_px: Spread
    refinement_rms_px: Spread | None = None
    converged: int | None = Field(None, description="servo cases that converged")
    converged_rate: Rate | None = Field(None, description="converged / cases")
    final_feature_error_px: Spread | None = None
    final_position_error_m: Spread | None = None
    final_rotation_error_rad: Spread | None = None


class SweepSummary(Model):
    """``DIR/summary.json``: the sweep's grid cells."""

    format: Literal["vplan.sweep-summary"] = "vplan.sweep-summary"
    version: Literal[1] = 1
    cases: int = Field(ge=1)
    ok: int = Field(ge=0)
    refused: int = Field(ge=0)
    failed: int = Field(ge=0)
    cells: list[Cell]


def _spread(values: list[float | None]) -> Spread:
    data = np.array([v for v in values if v is not None], dtype=float)
    if data.size == 0:
        return Spread()
    return Spread(median=float(np.median(data)), p90=float(np.percentile(data, 90)))


def summarise(spec: SweepSpec, cases: list[Case], rows: list[SweepRow]) -> SweepSummary:
    """The per-cell summary of a finished sweep (``rows`` in case order, one per case)."""
    per_cell = len(spec.seed_list())
    cells = []
    for start in range(0, len(cases), per_cell):
        case, block = cases[start], rows[start : start + per_cell]
        ok = [r for r in block if r.status == "ok"]
        servo = spec.servo
        converged = sum(bool(r.converged) for r in ok) if servo else None
        cells.append(
            Cell(
                scene=spec.scenes[case.scene],
                noise_px=case.noise_px,
                center=case.center,
                refine=case.refine,
                points=case.points,
                learning_translation_m=case.learning_translation_m,
                learning_rotation_deg=case.learning_rotation_deg,
                jacobian=case.jacobian,
                cases=len(block),
                ok=len(ok),
                refused=sum(r.status == "refused" for r in block),
                failed=sum(r.status == "failed" for r in block),
                success_rate=len(ok) / len(block),
                plan_error_max_px=_spread([r.plan_error_max_px for r in ok]),
                plan_error_rms_px=_spread([r.plan_error_rms_px for r in ok]),
                refinement_rms_px=_spread([r.refinement_rms_px for r in ok])
                if case.refine
                else None,
                converged=converged,
                converged_rate=None if converged is None else converged / len(block),
                final_feature_error_px=_spread([r.final_feature_error_px for r in ok])
                if servo
                else None,
                final_position_error_m=_spread([r.final_position_error_m for r in ok])
                if servo
                else None,
                final_rotation_error_rad=_spread([r.final_rotation_error_rad for r in ok])
                if servo
                else None,
            )
        )
    return SweepSummary(
        cases=len(rows),
        ok=sum(r.status == "ok" for r in rows),
        refused=sum(r.status == "refused" for r in rows),
        failed=sum(r.status == "failed" for r in rows),
        cells=cells,
    )


def method_label(cell: Cell, spec: SweepSpec) -> str:
    """What distinguishes a cell's method from the others of its scene (noise aside)."""
    parts = [cell.center + (" + refine" if cell.refine else "")]
    if len(spec.points) > 1:
        parts.append(f"{cell.points} points")
    if spec.learning_translation_m is not None and len(spec.learning_translation_m) > 1:
        parts.append(f"t {cell.learning_translation_m:g} m")
    if spec.learning_rotation_deg is not None and len(spec.learning_rotation_deg) > 1:
        parts.append(f"r {cell.learning_rotation_deg:g} deg")
    if spec.jacobian is not None and len(spec.jacobian) > 1:
        jac = cell.jacobian
        parts.append("J true" if jac is None or jac == "true" else f"J est. #{_index(spec, jac)}")
    return ", ".join(parts)


def _index(spec: SweepSpec, jac: JacobianAxis) -> int:
    assert spec.jacobian is not None
    return spec.jacobian.index(jac)


PLOTS = ("error_vs_noise", "success_rates")


def _value(v: float | None) -> float:
    return np.nan if v is None else v


def _positive(values: object) -> bool:
    data = np.asarray(values, dtype=float)
    return bool(np.any(np.isfinite(data) & (data > 0)))


def write_plots(
    summary: SweepSummary, spec: SweepSpec, directory: Path, fmt: PlotFormat = "png", dpi: int = 150
) -> list[Path]:
    """``DIR/error_vs_noise.<fmt>`` and ``DIR/success_rates.<fmt>``, per scene.

    The median and p90 plan error per method against the noise, and the success rates (ok,
    and converged with servo, per method).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vplan_cli.plots.figures import save_atomically

    scenes = list(spec.scenes)
    series: dict[tuple[str, str], list[Cell]] = {}
    for cell in summary.cells:
        series.setdefault((cell.scene, method_label(cell, spec)), []).append(cell)
    written = []
    for name in PLOTS:
        fig, axes = plt.subplots(
            1, len(scenes), figsize=(5.0 * len(scenes), 4.0), squeeze=False, sharey=False
        )
        for ax, scene in zip(axes[0], scenes, strict=True):
            for (cell_scene, label), cells in series.items():
                if cell_scene != scene:
                    continue
                cells = sorted(cells, key=lambda c: c.noise_px)
                x = [c.noise_px for c in cells]
                if name == "error_vs_noise":
                    med = [_value(c.plan_error_rms_px.median) for c in cells]
                    p90 = [_value(c.plan_error_rms_px.p90) for c in cells]
                    (line,) = ax.plot(x, med, marker="o", label=label)
                    ax.plot(x, p90, ls=":", color=line.get_color())
                else:
                    (line,) = ax.plot(x, [c.success_rate for c in cells], marker="o", label=label)
                    if spec.servo:
                        rate = [c.converged_rate or 0.0 for c in cells]
                        ax.plot(x, rate, ls="--", marker="x", color=line.get_color())
            ax.set_title(Path(scene).stem)
            ax.set_xlabel("pixel noise sigma (px)")
            if name == "error_vs_noise":
                ax.set_ylabel("plan error, RMS over waypoints (px): median, p90 dotted")
                if any(_positive(line.get_ydata()) for line in ax.get_lines()):
                    ax.set_yscale("log")
            else:
                ylabel = "success rate" + (" (converged dashed)" if spec.servo else "")
                ax.set_ylabel(ylabel)
                ax.set_ylim(-0.05, 1.05)
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize="small")
        fig.subplots_adjust(
            left=0.9 / fig.get_figwidth(), right=0.98, bottom=0.13, top=0.92, wspace=0.25
        )
        target = directory / f"{name}.{fmt}"
        try:
            save_atomically(fig, target, fmt, dpi)
        finally:
            plt.close(fig)
        written.append(target)
    return written
