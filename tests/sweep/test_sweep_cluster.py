"""``vplan sweep`` on Dask clusters of processes on the loopback interface (small specs)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.cli.conftest import PAPER_SCENE, REPO, Vplan
from vplan_cli.errors import InputError
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene
from vplan_cli.sweep.case import run_case
from vplan_cli.sweep.runner import load, run_sweep

WORKCELL = REPO / "data" / "scenes" / "workcell.json"
TIMES = {
    "case_time_s",
    "case_cpu_s",
    "refinement_time_s",
}  # wall times: the only columns that may differ
HEAVY = ("cv2", "roboticstoolbox", "matplotlib", "rosbags")


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    """An existing cluster: a scheduler and two single-threaded worker processes."""
    import dask
    from distributed import LocalCluster

    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}):
        cluster = LocalCluster(
            n_workers=2,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",
            silence_logs=50,
        )
    try:
        yield str(cluster.scheduler_address)
    finally:
        cluster.close()


def _write(path: Path, spec: dict[str, object]) -> Path:
    path.write_text(json.dumps(spec))
    return path


def _table(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return [{k: v for k, v in row.items() if k not in TIMES} for row in csv.DictReader(handle)]


def test_local_and_scheduler_paths_give_the_same_table(
    tmp_path: Path, scheduler: str, vplan: Vplan
) -> None:
    spec = _write(
        tmp_path / "spec.json",
        {
            "scenes": [str(PAPER_SCENE), str(WORKCELL)],
            "noise_px": [0.0, 0.3],
            "seeds": 3,
            "centers": ["centroid", "paper"],
            "points": [10],
        },
    )
    local = run_sweep(spec, tmp_path / "local", workers=2)
    remote = run_sweep(spec, tmp_path / "remote", scheduler=scheduler, plot_format=None)
    assert local.computed == remote.computed == local.cases == 24
    table = _table(tmp_path / "local" / "results.csv")
    assert table == _table(tmp_path / "remote" / "results.csv")
    assert [int(r["case"]) for r in table] == list(range(24))
    assert all(r["status"] in {"ok", "refused", "failed"} for r in table)
    exact = [r for r in table if r["noise_px"] == "0.0"]
    assert all(r["status"] == "ok" and float(r["plan_error_max_px"]) < 1e-6 for r in exact)
    summary = json.loads((tmp_path / "local" / "summary.json").read_text())
    assert len(summary["cells"]) == 8
    assert sum(c["cases"] for c in summary["cells"]) == 24
    assert summary["ok"] + summary["refused"] + summary["failed"] == 24
    for name in ("error_vs_noise.png", "success_rates.png"):
        assert (tmp_path / "local" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # a rerun computes nothing; a different spec is refused with the axis that differs
    again = vplan(
        "sweep", spec, "--out", tmp_path / "remote", "--scheduler", scheduler, "--no-plots"
    )
    assert again.code == 0
    assert "24 already done, 0 computed" in again.out
    other = _write(
        tmp_path / "other.json", {**json.loads(spec.read_text()), "noise_px": [0.0, 0.4]}
    )
    res = vplan("sweep", other, "--out", tmp_path / "remote", "--scheduler", scheduler)
    assert res.code == 1
    assert res.err.startswith("error: ")
    assert res.err.count("\n") == 1
    assert "noise_px" in res.err
    assert "another spec" in res.err
    assert _table(tmp_path / "remote" / "results.csv") == table  # left as it was
    assert (
        vplan("sweep", spec, "--out", tmp_path / "x", "--scheduler", scheduler, "--workers", 2).code
        == 2
    )


def test_workers_of_linear_cases_import_no_robot_opencv_or_matplotlib(
    tmp_path: Path, scheduler: str
) -> None:
    from distributed import Client

    spec = _write(
        tmp_path / "spec.json", {"scenes": [str(WORKCELL)], "noise_px": [0.2], "seeds": 4}
    )
    run_sweep(spec, tmp_path / "out", scheduler=scheduler, plot_format=None)
    with Client(scheduler) as client:
        loaded = client.run(lambda: sorted(m for m in sys.modules if m.split(".")[0] in HEAVY))
    assert loaded, loaded
    assert all(mods == [] for mods in loaded.values()), loaded


def test_a_killed_sweep_resumes_with_only_the_missing_cases(tmp_path: Path, scheduler: str) -> None:
    spec = _write(
        tmp_path / "spec.json", {"scenes": [str(WORKCELL)], "noise_px": [0.2], "seeds": 150}
    )
    out = tmp_path / "out"
    results = out / "results.csv"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vplan_cli",
            "sweep",
            str(spec),
            "--out",
            str(out),
            "--scheduler",
            scheduler,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if results.exists() and results.read_bytes().count(b"\n") >= 2:
                break
            time.sleep(0.01)
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
        if proc.stderr is not None:
            proc.stderr.close()
    before = results.read_text().splitlines(keepends=True)
    complete = [line for line in before[1:] if line.endswith("\n")]
    assert 0 < len(complete) < 150, "the kill must land mid-sweep for this test to mean anything"

    outcome = run_sweep(spec, out, scheduler=scheduler, plot_format=None)
    assert outcome.resumed == len(complete)
    assert outcome.computed == 150 - len(complete)
    after = results.read_text().splitlines(keepends=True)
    assert len(after) == 151
    assert set(complete) <= set(after)
    table = _table(results)
    assert [int(r["case"]) for r in table] == list(range(150))
    # each row is its case, as computed in process
    loaded = load(spec)
    scene = read_model(WORKCELL, Scene)
    for index in (0, 75, 149):
        expected = run_case(scene, loaded.cases[index])
        row = table[index]
        assert row["status"] == expected["status"]
        if expected["status"] == "ok":
            assert float(row["plan_error_rms_px"]) == expected["plan_error_rms_px"]


def test_a_directory_that_is_not_a_sweep_is_left_alone(tmp_path: Path) -> None:
    spec = _write(
        tmp_path / "spec.json", {"scenes": [str(WORKCELL)], "noise_px": [0.2], "seeds": 1}
    )
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "results.csv").write_text("mine\n")
    with pytest.raises(InputError, match="not a directory vplan sweep started"):
        run_sweep(spec, tmp_path / "out")
    assert (tmp_path / "out" / "results.csv").read_text() == "mine\n"
