"""Entry point: runs the typer app and maps every known error to one line and an exit code.

This is the only place where exceptions become exit codes:
``VplanError`` -> its ``exit_code`` (1 input/stage, 2 usage); typer usage errors -> 2;
SIGINT -> 130 and SIGTERM -> 143 with ``error: interrupted`` (whatever the interrupt became
on its way up: typer turns Ctrl-C into ``Exit(130)``, a finaliser may swallow it).
"""

from __future__ import annotations

import os
import sys
from contextlib import suppress

from vplan_cli import interrupts


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _interrupted(program: bool) -> None:
    """One line, and out.

    The cleanup has run (every ``with`` block is left); a program
    (``argv`` from the command line) leaves at once with ``os._exit``, because interpreter
    finalisation after an interrupt can crash in C extensions' threads.
    """
    with suppress(OSError, ValueError):
        sys.stdout.flush()
    with suppress(OSError, ValueError):
        sys.stderr.write("error: interrupted\n")
        sys.stderr.flush()
    if not program:  # called in-process (tests): SystemExit
        sys.exit(interrupts.exit_code())
    os._exit(interrupts.exit_code())


def main(argv: list[str] | None = None) -> None:
    """Run ``vplan``; never lets a traceback reach the user for a known error.

    The signal handlers come first, before any heavy import.
    """
    old = interrupts.install()
    try:
        _run(argv)
    except SystemExit:
        if interrupts.received() is not None:
            _interrupted(argv is None)
        raise
    except KeyboardInterrupt:
        _interrupted(argv is None)
    finally:
        if argv is None:  # a program: finished, only finalisation is left
            interrupts.ignore(old)
        else:  # in-process (tests, the Python API): the caller goes on running
            interrupts.restore(old)
        if interrupts.received() is not None:  # swallowed on its way up
            _interrupted(argv is None)


def _run(argv: list[str] | None) -> None:
    import typer

    from vplan_cli.cli.app import app
    from vplan_cli.errors import VplanError

    try:
        code = app(args=argv, standalone_mode=False, prog_name="vplan")
    except VplanError as err:
        interrupts.check()  # an error raised while unwinding from a signal is the signal
        from vplan_cli.cli.flags import render

        text, exit_code = render(err)
        typer.echo(f"error: {_one_line(text)}", err=True)
        sys.exit(exit_code)
    except typer.Abort:
        interrupts.check()
        typer.echo("error: aborted", err=True)
        sys.exit(1)
    except typer.TyperException as err:
        interrupts.check()
        param = getattr(err, "param", None)
        opts = getattr(param, "opts", None) or [getattr(param, "name", None)]
        if getattr(param, "param_type_name", None) == "argument":  # as --help names it
            opts = [getattr(param, "metavar", None) or opts[0]]
        hint = getattr(err, "param_hint", None) or opts[0] or getattr(err, "option_name", None)
        prefix = f"{hint}: " if isinstance(hint, str) else ""
        typer.echo(f"error: {prefix}{_one_line(err.format_message())}", err=True)
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        raise
    except Exception as err:  # the contract: one line, no traceback, even for a bug
        interrupts.check()
        if os.environ.get("VPLAN_DEBUG"):
            raise
        typer.echo(
            f"error: internal error ({type(err).__name__}: {_one_line(str(err))}); "
            "set VPLAN_DEBUG=1 for the traceback and please report it",
            err=True,
        )
        sys.exit(1)
    interrupts.check()  # typer returns Ctrl-C as exit code 130
    sys.exit(code if isinstance(code, int) else 0)
