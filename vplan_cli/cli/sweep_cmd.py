"""The ``vplan sweep`` command: a Monte Carlo study on a local or an existing Dask cluster."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from vplan_cli.errors import UsageError

if TYPE_CHECKING:
    from vplan_cli.sweep.report import PlotFormat
    from vplan_cli.sweep.runner import Progress


class PlotFormatChoice(StrEnum):
    """``--plot-format`` (``vplan_cli.sweep.report.PlotFormat``)."""

    png = "png"
    pdf = "pdf"
    svg = "svg"


def sweep(
    spec: Annotated[Path, typer.Argument(help="Sweep spec (JSON): the grid's axes.")],
    out: Annotated[
        Path, typer.Option("--out", help="Directory of the results (rerun into it to resume).")
    ],
    scheduler: Annotated[
        str | None,
        typer.Option("--scheduler", help="Use the Dask cluster at this address (tcp://HOST:PORT)."),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option("--workers", help="Worker processes of the local cluster (default: cores)."),
    ] = None,
    plot_format: Annotated[
        PlotFormatChoice, typer.Option("--plot-format", help="Format of the plots.")
    ] = PlotFormatChoice.png,
    dpi: Annotated[int, typer.Option("--dpi", help="Resolution of raster plots.")] = 150,
    plots: Annotated[
        bool, typer.Option("--plots/--no-plots", help="Write the plots (matplotlib).")
    ] = True,
) -> None:
    """Run every case of SPEC (simulate, reconstruct, plan, servo) on Dask into DIR.

    DIR/results.csv gets one row per case as it finishes; a rerun computes only the
    missing cases. Then DIR/summary.json (per grid cell) and the plots.
    """
    from vplan_cli.sweep.runner import run_sweep

    if not 10 <= dpi <= 2400:
        msg = f"must be in 10..2400, got {dpi}"
        raise UsageError(msg, "--dpi")
    if spec.resolve() == out.resolve():
        msg = "must not be the spec file"
        raise UsageError(msg, "--out")
    _quiet_resource_tracker()
    with _progress_bar() as progress:
        fmt: PlotFormat | None = plot_format.value if plots else None
        result = run_sweep(spec, out, scheduler, workers, progress, fmt, dpi)
    s = result.summary
    rate = result.computed / result.seconds if result.seconds > 0 else float("inf")
    where = f" on {result.workers} worker threads" if result.computed else ""
    typer.echo(
        f"{result.cases} cases ({result.resumed} already done, {result.computed} computed"
        f"{where}, {rate:.1f} cases/s overall in {result.seconds:.1f} s): {s.ok} ok, "
        f"{s.refused} refused, {s.failed} failed"
    )
    typer.echo("wrote " + ", ".join(str(p) for p in result.outputs))
    if os.environ.get("VPLAN_SWEEP_TIMING"):
        phases = ", ".join(f"{k} {v:.2f}" for k, v in result.phases.items())
        typer.echo(f"phases (s): {phases}", err=True)


TRACKER_WARNINGS = "ignore::UserWarning:multiprocessing.resource_tracker"
"""The resource tracker outlives an interrupted sweep and warns of the workers' semaphores."""


def _quiet_resource_tracker() -> None:
    """Keep multiprocessing's resource tracker (a process of its own) off stderr.

    After SIGINT/SIGTERM the sweep leaves at once (``error: interrupted``); the tracker then
    reports the local cluster's "leaked semaphore objects" (it removes them itself), which
    would be more lines than the contract's one. It reads ``PYTHONWARNINGS`` when it starts.
    """
    known = os.environ.get("PYTHONWARNINGS", "")
    if TRACKER_WARNINGS not in known:
        os.environ["PYTHONWARNINGS"] = f"{known},{TRACKER_WARNINGS}" if known else TRACKER_WARNINGS


@contextmanager
def _progress_bar() -> Iterator[Progress]:
    """A rich progress bar on stderr: cases done, failures, refusals and the rate."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.progress import Progress as Bar

    from vplan_cli.sweep.runner import Tally

    console = Console(stderr=True)
    bar = Bar(
        TextColumn("sweep"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[failed]} failed, {task.fields[refused]} refused"),
        TextColumn("{task.fields[rate]} cases/s"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=not sys.stderr.isatty(),
    )
    task = None
    start = time.perf_counter()

    def update(total: int, tally: Tally) -> None:
        nonlocal task
        if task is None:
            task = bar.add_task("sweep", total=total, failed=0, refused=0, rate="-")
        elapsed = time.perf_counter() - start
        rate = f"{tally.done / elapsed:.1f}" if tally.done and elapsed > 0 else "-"
        bar.update(
            task, completed=tally.done, failed=tally.failed, refused=tally.refused, rate=rate
        )

    with bar:
        yield update
