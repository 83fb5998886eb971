"""The figure of ``plan --keep-in-view``: default and kept plans, the servo run, the image drawn.

``python -m vplan_cli.plots.inview --default D.csv --kept K.csv [--run RUN.mcap]
--size 1280x1024 [--margin PX] --out FIG.png [--dpi N]`` (``make demo-inview``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import numpy as np
from matplotlib.figure import Figure

from vplan_cli.errors import StageError, VplanError
from vplan_cli.plots.figures import FORMATS, save_atomically


def _rectangle(ax: Any, width: int, height: int, margin: float) -> None:
    from matplotlib.patches import Rectangle

    ax.add_patch(
        Rectangle((0, 0), width - 1, height - 1, fill=False, lw=1.6, ec="k", label="image")
    )
    if margin > 0:
        ax.add_patch(
            Rectangle(
                (margin, margin),
                width - 1 - 2 * margin,
                height - 1 - 2 * margin,
                fill=False,
                lw=0.8,
                ls=":",
                ec="k",
                label=f"less {margin:g} px",
            )
        )


def kept_in_view_figure(
    default_uv: np.ndarray,
    kept_uv: np.ndarray,
    width: int,
    height: int,
    margin: float = 0.0,
    run_uv: np.ndarray | None = None,
    title: str = "",
) -> Figure:
    """Every feature's path: the default plan (dashed), the kept-in-view plan, the servo run.

    Args:
        default_uv: (S, N, 2) the default plan's images.
        kept_uv: (S, N, 2) the kept-in-view plan's images.
        width: the image width, px.
        height: the image height, px.
        margin: the margin drawn inside the image's edge, px (0: none).
        run_uv: (M, N, 2) the images the servo run followed, if any.
        title: the figure title.
    """
    fig = Figure(figsize=(7.6, 6.0), layout="constrained")
    ax = fig.add_subplot()
    _rectangle(ax, width, height, margin)
    n = kept_uv.shape[1]
    for i in range(n):
        ax.plot(
            *default_uv[:, i].T,
            ls="--",
            lw=0.9,
            c="tab:red",
            label="default plan" if i == 0 else None,
        )
        ax.plot(
            *kept_uv[:, i].T,
            lw=2.6,
            alpha=0.4,
            c="tab:blue",
            label="kept-in-view plan" if i == 0 else None,
        )
        if run_uv is not None:
            ax.plot(*run_uv[:, i].T, lw=0.8, ls=":", c="k", label="servo run" if i == 0 else None)
    out = (
        (default_uv[..., 0] < 0)
        | (default_uv[..., 0] > width - 1)
        | (default_uv[..., 1] < 0)
        | (default_uv[..., 1] > height - 1)
    )
    if out.any():
        ax.scatter(
            default_uv[out][:, 0],
            default_uv[out][:, 1],
            s=8,
            c="tab:red",
            marker="x",
            label="default: outside",
        )
    ax.scatter(kept_uv[0, :, 0], kept_uv[0, :, 1], s=18, c="k", marker="o", label="initial")
    ax.scatter(kept_uv[-1, :, 0], kept_uv[-1, :, 1], s=30, c="k", marker="*", label="desired")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()
    ax.grid(True, lw=0.3)
    ax.set_title(title or f"image trajectories in the {width}x{height} image")
    ax.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    return fig


def save(fig: Figure, path: Path, dpi: int = 150) -> None:
    """Write the figure atomically; the format follows the suffix (png, pdf, svg)."""
    fmt = path.suffix.lstrip(".").lower() or "png"
    if fmt not in FORMATS:
        msg = f"unknown figure format {fmt!r} (use {', '.join(FORMATS)})"
        raise StageError(msg, path)
    save_atomically(fig, path, fmt, dpi)


def main(argv: list[str] | None = None) -> int:
    """Draw the figure from a default and a kept trajectory CSV (and a servo bag)."""
    from vplan_cli.io.inview import parse_image_size
    from vplan_cli.io.trajectory import read_trajectory

    parser = argparse.ArgumentParser(prog="python -m vplan_cli.plots.inview")
    parser.add_argument("--default", type=Path, required=True, help="default plan CSV")
    parser.add_argument("--kept", type=Path, required=True, help="kept-in-view plan CSV")
    parser.add_argument("--run", type=Path, help="servo log (bag) along the kept plan")
    parser.add_argument("--size", required=True, help="WxH")
    parser.add_argument("--margin", type=float, default=0.0)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--dpi", type=int, default=150)
    args = parser.parse_args(argv)
    try:
        width, height = parse_image_size(args.size)
        default, kept = read_trajectory(args.default), read_trajectory(args.kept)
        run = None
        if args.run is not None:
            from vplan_cli.io.runlog_reader import read_run_log

            values = read_run_log(args.run).features.values
            run = values.reshape(len(values), -1, 2)
        fig = kept_in_view_figure(default.uv, kept.uv, width, height, args.margin, run)
        save(fig, args.out, args.dpi)
    except (VplanError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
