"""Entry point: runs the typer app and maps every known error to one line and an exit code.

This is the only place where exceptions become exit codes:
``VplanError`` -> its ``exit_code`` (1 input/stage, 2 usage); typer usage errors -> 2.
"""

from __future__ import annotations

import os
import sys

import typer

from vplan_cli.errors import VplanError


def _one_line(text: str) -> str:
    return " ".join(text.split())


def main(argv: list[str] | None = None) -> None:
    """Run ``vplan``; never lets a traceback reach the user for a known error."""
    from vplan_cli.cli.app import app

    try:
        code = app(args=argv, standalone_mode=False, prog_name="vplan")
    except VplanError as err:
        from vplan_cli.cli.flags import render

        text, exit_code = render(err)
        typer.echo(f"error: {_one_line(text)}", err=True)
        sys.exit(exit_code)
    except typer.Abort:
        typer.echo("error: aborted", err=True)
        sys.exit(1)
    except typer.TyperException as err:
        param = getattr(err, "param", None)
        opts = getattr(param, "opts", None) or [getattr(param, "name", None)]
        hint = getattr(err, "param_hint", None) or opts[0]
        prefix = f"{hint}: " if isinstance(hint, str) else ""
        typer.echo(f"error: {prefix}{_one_line(err.format_message())}", err=True)
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        typer.echo("error: interrupted", err=True)
        sys.exit(130)
    except Exception as err:  # the contract: one line, no traceback, even for a bug
        if os.environ.get("VPLAN_DEBUG"):
            raise
        typer.echo(
            f"error: internal error ({type(err).__name__}: {_one_line(str(err))}); "
            "set VPLAN_DEBUG=1 for the traceback and please report it",
            err=True,
        )
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)
