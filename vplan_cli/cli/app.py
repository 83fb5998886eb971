"""The ``vplan`` typer app: every command parses, calls the core through ``vplan_cli.io``, reports.

Heavy modules (roboticstoolbox, OpenCV, matplotlib, rosbags) are imported inside the
commands that need them, never at start-up.
"""

from __future__ import annotations

from typing import Annotated

import typer

from vplan_cli.cli import capture_cmd, stages
from vplan_cli.cli.figures_cmd import figures
from vplan_cli.cli.flags import VplanCommand, VplanGroup
from vplan_cli.cli.servo_cmd import servo
from vplan_cli.cli.sweep_cmd import sweep

app = typer.Typer(
    name="vplan",
    help="Uncalibrated image-space path planning and visual servoing with a fixed camera.",
    no_args_is_help=False,  # the callback prints the help and exits 0 (not "error:" + help)
    add_completion=False,
    pretty_exceptions_enable=False,
    cls=VplanGroup,
)

app.command("simulate", cls=VplanCommand)(stages.simulate)
app.command("capture", cls=VplanCommand)(capture_cmd.capture)
app.command("extract", cls=VplanCommand)(capture_cmd.extract)
app.command("reconstruct", cls=VplanCommand)(stages.reconstruct)
app.command("plan", cls=VplanCommand)(stages.plan)
app.command("figures", cls=VplanCommand)(figures)
app.command("servo", cls=VplanCommand)(servo)
app.command("sweep", cls=VplanCommand)(sweep)


@app.callback(invoke_without_command=True)
def _root(
    ctx: typer.Context,
    version: Annotated[
        bool, typer.Option("--version", help="Print the version and exit.", metavar="")
    ] = False,
) -> None:
    """Uncalibrated image-space path planning and visual servoing with a fixed camera."""
    if version:
        from vplan_cli import __version__

        typer.echo(__version__)
        raise typer.Exit(0)
    if ctx.invoked_subcommand is None:
        typer.echo(ctx.get_help())
        raise typer.Exit(0)
