"""How the CLI words the library's remedies and settings: as its command-line flags.

The core and the pipeline name stage parameters (``center``, ``refine``, ...) and
:class:`~vplan_cli.errors.Remedy` values, never flags; ``cli/main.py`` renders an error's
remedy and setting through these tables.
"""

from __future__ import annotations

from typing import Any

import typer
import typer.core
from typer._click import Context as ClickContext  # what typer's commands are given

from vplan_cli.errors import Remedy, VplanError

REMEDY_FLAGS: dict[Remedy, str] = {
    Remedy.centroid_center: "or use --center centroid, which needs no rotation image",
    Remedy.refine: "or try --refine",
    Remedy.linear: "run without --refine for the linear result",
    Remedy.allow_missing: "--allow-missing drops them",
    Remedy.start_tolerance: "if it is not, raise --start-tolerance",
    Remedy.depth_not_planned: "use --depth constant or --depth true",
    Remedy.fewer_lens_terms: "or estimate k1 alone (--distortion k1)",
}

SETTING_FLAGS: dict[str, str] = {
    "noise": "--noise",
    "center": "--center",
    "refine": "--refine",
    "points": "--points",
    "start_tolerance_px": "--start-tolerance",
    "intrinsics_error": "--intrinsics-error",
    "camera_rotation_error_deg": "--camera-rotation-error",
    "camera_translation_error_m": "--camera-translation-error",
    "depth": "--depth",
    "depth_error": "--depth-error",
    "gain": "--gain",
    "step": "--step",
    "threshold_px": "--threshold",
    "final_threshold_px": "--final-threshold",
    "max_iterations": "--max-iterations",
    "damping": "--damping",
    "max_joint_step": "--max-joint-step",
    "stall_window": "--stall-window",
    "stall_ratio": "--stall-ratio",
    "format": "--format",
    "image_size": "--keep-in-view",
    "margin_px": "--margin",
    "fps": "--fps",
    "hold": "--hold",
    "move": "--move",
    "still": "--still",
    "min_still": "--min-still",
    "still_tolerance": "--still-tolerance",
    "workers": "--workers",
    "distortion": "--distortion",
}
"""Stage parameter -> the flag that sets it."""

USAGE_EXIT = 2


def render(err: VplanError) -> tuple[str, int]:
    """The error's line (remedy and setting as flags) and its exit code.

    An error about a setting given on the command line is a usage error (exit 2).
    """
    text = err.describe(REMEDY_FLAGS, SETTING_FLAGS)
    code = USAGE_EXIT if err.source is None and err.setting in SETTING_FLAGS else err.exit_code
    return text, code


# ----------------------------------------------------------------------------------------
# How --help names the values: the contract's names (docs/contract.md), never typer's types

OUT_METAVARS: dict[str, str] = {
    "simulate": "DIR",
    "capture": "DIR",
    "extract": "FEATURES",
    "reconstruct": "PARAMS",
    "plan": "TRAJ.csv",
    "servo": "RUNBAG",
    "figures": "DIR",
    "sweep": "DIR",
}
"""``--out`` per command."""

METAVARS: dict[str, str] = {
    "--noise": "PX",
    "--seed": "N",
    "--bag": "BAG",
    "--fps": "F",
    "--hold": "S",
    "--move": "S",
    "--topic": "TOPIC",
    "--camera-info": "TOPIC",
    "--frame": "ROLE=SPEC",
    "--still": "ROLE,ROLE,...",
    "--min-still": "S",
    "--still-tolerance": "PX",
    "--points": "N",
    "--keep-in-view": "WxH|auto",
    "--margin": "PX",
    "--scene": "SCENE",
    "--summary": "SUMMARY.json",
    "--gain": "LAMBDA",
    "--step": "S",
    "--threshold": "PX",
    "--final-threshold": "PX",
    "--max-iterations": "N",
    "--damping": "MU",
    "--max-joint-step": "RAD",
    "--stall-window": "N",
    "--stall-ratio": "R",
    "--intrinsics-error": "E",
    "--camera-rotation-error": "DEG",
    "--camera-translation-error": "M",
    "--depth-error": "E",
    "--start-tolerance": "PX",
    "--trajectory": "TRAJ.csv",
    "--label": "TEXT",
    "--dpi": "N",
    "--scheduler": "ADDRESS",
    "--workers": "N",
}
"""Every option that takes a value and is not a choice: the contract's name of the value."""

ARGUMENT_METAVARS: dict[str, str] = {
    "simulate": "SCENE",
    "capture": "BAG",
    "extract": "CAPTURE",
    "reconstruct": "FEATURES",
    "plan": "PARAMS",
    "servo": "TRAJ.csv",
    "figures": "RUNBAG",
    "sweep": "SPEC",
}
"""The positional argument of each command."""


def _no_type(ctx: object) -> None:
    """A type column left empty (a flag, or an argument already named by its metavar)."""
    del ctx


def _tidy(command: str, param: typer.core.TyperArgument | typer.core.TyperOption) -> None:
    """Name ``param``'s value in --help as the contract does.

    Raises:
        KeyError: an option that takes a value has no name here (a test runs every --help).
    """
    if isinstance(param, typer.core.TyperArgument):
        param.metavar = ARGUMENT_METAVARS[command]
        setattr(param, "display_type_rich", _no_type)  # noqa: B010 (typer has no hook)
        return
    if param.is_flag or param.count:
        param.metavar = ""
        return
    choices = param.type_descriptor.choices if param.type_descriptor.is_choice else None
    if choices is not None:
        param.metavar = "|".join(str(getattr(c, "value", c)) for c in choices)
        return
    name = next(o for o in param.opts if o.startswith("--"))
    param.metavar = OUT_METAVARS[command] if name == "--out" else METAVARS[name]


class VplanCommand(typer.core.TyperCommand):
    """A command whose --help and usage line name values as the contract does.

    ``Usage: vplan simulate [OPTIONS] SCENE`` (``[RUNBAG ...]`` for an optional, repeated
    argument), with ``--out DIR``, ``--noise PX``, choices as ``a|b`` and no type after a
    flag (typer would print ``{SCENE}``, ``[RUNBAG]...``, ``<path>``, ``<bool>``).
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """Build the typer command, then rename its values."""
        super().__init__(*args, **kwargs)
        for param in self.params:
            if isinstance(param, typer.core.TyperArgument | typer.core.TyperOption):
                _tidy(self.name or "", param)

    def get_help_option(self, ctx: ClickContext) -> typer.core.TyperOption | None:
        """``--help``, a flag: no type after it."""
        option = super().get_help_option(ctx)
        if option is not None:
            option.metavar = ""
        return option

    def collect_usage_pieces(self, ctx: ClickContext) -> list[str]:
        """``[OPTIONS] NAME`` or ``[OPTIONS] [NAME ...]``."""
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if isinstance(param, typer.core.TyperArgument):
                name = param.metavar or (param.name or "").upper()
                repeated = param.nargs != 1
                if param.required:
                    pieces.append(f"{name} ..." if repeated else name)
                else:
                    pieces.append(f"[{name} ...]" if repeated else f"[{name}]")
        return pieces


class VplanGroup(typer.core.TyperGroup):
    """The ``vplan`` group: its --help flag without a type, like every command's."""

    def get_help_option(self, ctx: ClickContext) -> typer.core.TyperOption | None:
        """``--help``, a flag: no type after it."""
        option = super().get_help_option(ctx)
        if option is not None:
            option.metavar = ""
        return option
