"""How the CLI words the library's remedies and settings: as its command-line flags.

The core and the pipeline name stage parameters (``center``, ``refine``, ...) and
:class:`~vplan_cli.errors.Remedy` values, never flags; ``cli/main.py`` renders an error's
remedy and setting through these tables.
"""

from __future__ import annotations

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
