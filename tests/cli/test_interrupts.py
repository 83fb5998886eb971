"""SIGTERM and SIGINT at random moments of real ``vplan`` processes (issue 9).

Each interrupted run must print exactly ``error: interrupted``, exit 143 (SIGTERM) or 130
(SIGINT), and leave its destinations either as they were or (a signal that came after the
commit) wholly new, with no temporary left. The runs go in parallel to keep the suite quick.
"""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.cli.conftest import PAPER_SCENE
from tests.io.test_outputs import temporaries
from vplan_cli.cli.main import main


def _handles_signals(pid: int) -> bool:
    """Whether the process has installed its SIGINT and SIGTERM handlers (SigCgt)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return True  # gone already
    caught = int(next(line for line in status.splitlines() if line.startswith("SigCgt:"))[7:], 16)
    return all(caught >> (sig - 1) & 1 for sig in (signal.SIGINT, signal.SIGTERM))


def _vplan(*args: object) -> None:
    with pytest.raises(SystemExit) as exc:  # main() always ends in sys.exit
        main([str(a) for a in args])
    assert exc.value.code == 0


def test_signals_at_random_moments_leave_the_old_files(tmp_path: Path) -> None:
    rng = random.Random()
    _vplan("simulate", PAPER_SCENE, "--out", tmp_path)
    _vplan("reconstruct", tmp_path / "features.json", "--out", tmp_path / "p.json")
    _vplan("plan", tmp_path / "p.json", "--points", 2, "--out", tmp_path / "t.csv")
    old_run = tmp_path / "old"
    old_run.mkdir()
    servo = ["servo", tmp_path / "t.csv", "--scene", PAPER_SCENE]
    # the earlier run followed another plan, so that a finished job's outputs differ from it
    _vplan("plan", tmp_path / "p.json", "--points", 3, "--out", tmp_path / "t_old.csv")
    old_servo = ["servo", tmp_path / "t_old.csv", "--scene", PAPER_SCENE]
    _vplan(*old_servo, "--out", old_run / "run.mcap", "--summary", old_run / "s.json")
    jobs = []
    for k, sig in enumerate([signal.SIGTERM, signal.SIGINT, signal.SIGTERM, signal.SIGINT]):
        work = tmp_path / f"job{k}"
        work.mkdir()
        if k < 2:  # plan: one big CSV
            (work / "t.csv").write_bytes((tmp_path / "t.csv").read_bytes())
            args = ["plan", tmp_path / "p.json", "--points", 30000, "--out", work / "t.csv"]
            outputs = [work / "t.csv"]
        else:  # servo: a bag log and a summary, committed together
            for name in ("run.mcap", "s.json"):
                (work / name).write_bytes((old_run / name).read_bytes())
            args = [*servo, "--out", work / "run.mcap", "--summary", work / "s.json"]
            outputs = [work / "run.mcap", work / "s.json"]
        old = [p.read_bytes() for p in outputs]
        cmd = [sys.executable, "-m", "vplan_cli", *map(str, args)]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        jobs.append((proc, sig, rng.uniform(0.0, 3.0), work, outputs, old))
    for proc, *_ in jobs:  # before its handlers, a signal kills Python the default way
        while not _handles_signals(proc.pid):
            time.sleep(0.01)
    start = time.monotonic()
    for proc, sig, delay, *_ in sorted(jobs, key=lambda j: j[2]):
        time.sleep(max(0.0, delay - (time.monotonic() - start)))
        proc.send_signal(sig)
    for proc, sig, delay, work, outputs, old in jobs:
        _, err = proc.communicate(timeout=120)
        assert isinstance(proc.args, list)
        where = f"{proc.args[3]} {sig!r} after {delay:.2f} s: {err!r}"
        if proc.returncode == 0:  # finished before the signal came
            assert all(p.read_bytes() != o for p, o in zip(outputs, old, strict=True)), where
        else:
            assert proc.returncode == 128 + sig, where
            assert err == "error: interrupted\n", where
            now = [p.read_bytes() for p in outputs]
            unchanged = [n == o for n, o in zip(now, old, strict=True)]
            assert all(unchanged) or not any(unchanged), f"half committed: {where}"
        assert temporaries(work) == [], where
