"""The kept-in-view figure: the image rectangle is drawn, every path is plotted, the file is written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.patches import Rectangle

from vplan_cli.errors import StageError
from vplan_cli.plots.inview import kept_in_view_figure, save


def _paths() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = np.linspace(0, 1, 12)[:, None, None]
    start = np.array([[100.0, 100.0], [200.0, 150.0], [150.0, 300.0]])[None]
    end = start + np.array([600.0, 400.0])
    kept = start + s * (end - start)
    default = kept + np.sin(np.pi * s) * np.array([0.0, 900.0])
    return default, kept, kept[::2] + 0.5


def test_the_figure_draws_the_image_and_every_path(tmp_path: Path) -> None:
    default, kept, run = _paths()
    fig = kept_in_view_figure(default, kept, 1280, 1024, 20.0, run)
    ax = fig.axes[0]
    rects = [p for p in ax.patches if type(p) is Rectangle]
    assert [(r.get_width(), r.get_height()) for r in rects] == [(1279, 1023), (1239, 983)]
    assert len(ax.lines) == 3 * kept.shape[1]
    labels = ax.get_legend_handles_labels()[1]
    assert "default: outside" in labels
    assert "servo run" in labels
    out = tmp_path / "fig.png"
    save(fig, out, dpi=60)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(StageError, match="unknown figure format"):
        save(fig, tmp_path / "fig.bmp")
