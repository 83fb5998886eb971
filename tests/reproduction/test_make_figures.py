"""``make figures`` on a reduced set: fig2..fig12 by number and REPRODUCTION.md from the runs."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vplan_cli.reproduction import render

ROOT = Path(__file__).resolve().parents[2]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_make_figures_on_a_reduced_set(tmp_path: Path) -> None:
    stamp = tmp_path / "stamp"  # the venv running the tests counts as set up
    stamp.touch()
    report = tmp_path / "REPRODUCTION.md"
    proc = subprocess.run(
        [
            "make",
            "--no-print-directory",
            "figures",
            f"VENV={Path(sys.executable).parent.parent}",
            f"STAMP={stamp}",
            f"OUT={tmp_path / 'out'}",
            "FIGURE_POINTS=0 3",
            "FIGURE_DPI=30",
            "SERVO_OPTS=--max-iterations 200",
            f"REPRODUCTION={report}",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    figs = tmp_path / "out" / "figures"
    # 0 and 3 points: Fig. 3 (and its plain-pinv twin) and the figures of the longest count,
    # for the main run and its 0.1 px and kappa = 0 twins; Figs. 4-8 need 30..80 points
    numbered = {p.name for p in figs.glob("fig*.png")}
    longest = (2, 9, 10, 11, 12)
    expected = {f"fig{n}.png" for n in (3, *longest)} | {"fig3_run_0_pinv.png"}
    expected |= {f"fig{n}_run_{twin}.png" for n in longest for twin in ("threshold01", "kappa0")}
    assert numbered == expected
    assert all((figs / n).read_bytes()[:8] == PNG for n in numbered)
    assert (figs / "comparison_joint_ranges.png").exists()  # the comparisons stay beside

    text = report.read_text(encoding="utf-8")
    assert "${" not in text
    runs = tmp_path / "out" / "paper-runs"
    for key, label in (("0", "0 points"), ("3", "3 points"), ("0_pinv", "0 points, plain pinv")):
        s = json.loads((runs / f"summary_{key}.json").read_text())
        row = next(line for line in text.splitlines() if line.startswith(f"| {label} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[1] == s["controller"]["inverse"]
        assert int(cells[4]) == s["iterations"]
        assert float(cells[5]) == pytest.approx(s["final_feature_error_px"], rel=2e-3)
        lo, hi = (float(x) for x in re.findall(r"-?\d+\.\d+", cells[8]))
        assert lo == pytest.approx(min(s["joint_min"]), abs=6e-3)
        assert hi == pytest.approx(max(s["joint_max"]), abs=6e-3)
    assert "- Fig. 7 (not drawn): 60 points: not run." in text
    # the regulation error at the end of every reference of the 3-point run: steps 1..4
    line = next(ln for ln in text.splitlines() if ln.startswith("- **3 points**"))
    steps = [int(k) for k in re.findall(r"\b(\d+): [\d.e+-]+", line)]
    reached = json.loads((runs / "summary_3.json").read_text())["reference_reached"]
    assert steps == list(range(1, reached + 1))


def test_unknown_placeholder_is_an_error() -> None:
    from vplan_cli.errors import InputError

    assert render("a ${x} b", {"x": "1"}) == "a 1 b"
    with pytest.raises(InputError, match=r"\$\{y\}"):
        render("a ${y}", {"x": "1"})


def test_jacobian_check_tells_the_typo_and_the_reference_point() -> None:
    from vplan_cli.io.files import read_model
    from vplan_cli.io.scene import Scene
    from vplan_cli.reproduction import jacobian_check

    scene = read_model(ROOT / "data" / "scenes" / "paper.json", Scene)
    assert scene.robot is not None
    q = np.asarray(scene.robot.q_initial) + np.array([0.1, -0.2, 0.3, 0.2, 0.4, -0.1])
    check = jacobian_check(scene, q)
    assert check.ours < 1e-6
    assert check.typo > 0.05
    assert check.unshifted > 0.05
