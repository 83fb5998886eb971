"""Throughput of ``vplan sweep``: cases per second for linear, refined and servo cases.

On the local cluster and on an existing scheduler with two workers:

1. The goal, the whole command: ``vplan sweep`` of 240 linear reconstruct+plan cases
   (paper and workcell scenes, noise 0.1 and 0.5 px, 60 seeds, 30 points) as a user runs it
   (a fresh process: start-up, LocalCluster, writing the table, summary and plots).
2. Per kind, through :func:`run_sweep` in this process: on a new LocalCluster (``local``),
   and on a cluster started as the README's two-machine run starts it, here on loopback
   (``dask scheduler`` + ``dask worker --nworkers 2``): ``scheduler``. Printed: cases, the
   wall time of the compute phase and of the whole call, and cases/s of each.

Run: .venv/bin/python benchmarks/bench_sweep.py [--seeds 60]
Timings depend on the machine's load (printed first): compare ratios across runs.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vplan_cli.sweep.runner import run_sweep  # noqa: E402

SCENES = [
    str(ROOT / "data" / "scenes" / "paper.json"),
    str(ROOT / "data" / "scenes" / "workcell.json"),
]
WORKCELL = [SCENES[1]]


def specs(seeds: int) -> dict[str, dict[str, object]]:
    """The spec of each kind of case."""
    return {
        "linear": {"scenes": SCENES, "noise_px": [0.1, 0.5], "seeds": seeds, "points": [30]},
        "refined": {
            "scenes": WORKCELL,
            "noise_px": [0.5],
            "seeds": max(4, seeds // 3),
            "refine": [True],
            "points": [30],
        },
        "servo": {
            "scenes": WORKCELL,
            "noise_px": [0.0],
            "seeds": max(4, seeds // 3),
            "points": [30],
            "servo": True,
            "jacobian": ["true", {"intrinsics_error": 0.05, "camera_rotation_error_deg": 5.0}],
        },
    }


def whole_command(tmp: Path, seeds: int) -> None:
    spec = tmp / "goal.json"
    spec.write_text(json.dumps(specs(seeds)["linear"]))
    vplan = Path(sys.executable).with_name("vplan")
    start = time.perf_counter()
    res = subprocess.run(
        [str(vplan), "sweep", str(spec), "--out", str(tmp / "goal")],
        capture_output=True,
        text=True,
        env={**os.environ, "VPLAN_SWEEP_TIMING": "1"},
        check=False,
    )
    wall = time.perf_counter() - start
    if res.returncode != 0:
        sys.exit(f"vplan sweep failed: {res.stderr}")
    cases = 4 * seeds
    print(
        f"whole command: {cases} linear cases in {wall:.1f} s = {cases / wall:.1f} cases/s "
        f"= {60 * cases / wall:.0f} cases/min (goal: 240 in < 15 s)"
    )
    print(f"  {res.stderr.strip().splitlines()[-1]}")
    cpu_cases = _case_cpu(tmp / "goal" / "results.csv")
    print(f"  CPU in the cases {cpu_cases:.2f} s ({1e3 * cpu_cases / cases:.1f} ms per case)")


def _case_cpu(results: Path) -> float:
    with results.open(newline="") as handle:
        return sum(float(row["case_cpu_s"]) for row in csv.DictReader(handle))


def start_cluster(tmp: Path) -> tuple[str, list[subprocess.Popen[bytes]]]:
    """``dask scheduler`` and ``dask worker --nworkers 2`` on loopback."""
    dask = Path(sys.executable).with_name("dask")
    info = tmp / "scheduler.json"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    scheduler = subprocess.Popen(
        [
            str(dask),
            "scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--no-dashboard",
            "--scheduler-file",
            str(info),
        ],
        **quiet,  # type: ignore[call-overload]
    )
    deadline = time.monotonic() + 60
    while not info.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    address = json.loads(info.read_text())["address"]
    workers = subprocess.Popen(
        [
            str(dask),
            "worker",
            address,
            "--nworkers",
            "2",
            "--nthreads",
            "1",
            "--host",
            "127.0.0.1",
            "--no-dashboard",
            "--local-directory",
            str(tmp / "workers"),
        ],
        **quiet,  # type: ignore[call-overload]
    )
    from distributed import Client

    with Client(address) as client:
        client.wait_for_workers(2, timeout=60)
    return address, [workers, scheduler]


def per_kind(tmp: Path, seeds: int, where: str, address: str | None) -> None:
    for kind, spec in specs(seeds).items():
        path = tmp / f"{kind}.json"
        path.write_text(json.dumps(spec))
        out = tmp / f"{where}-{kind}"
        start = time.perf_counter()
        result = run_sweep(
            path, out, scheduler=address, workers=None if address else 2, plot_format=None
        )
        wall = time.perf_counter() - start
        compute = result.phases.get("compute", float("nan"))
        cpu = _case_cpu(out / "results.csv")
        print(
            f"{where:<9} {kind:<8} {result.cases:>5} cases: compute {compute:6.2f} s = "
            f"{result.cases / compute:7.1f} cases/s; whole call {wall:6.2f} s = "
            f"{result.cases / wall:7.1f} cases/s; {1e3 * cpu / result.cases:6.1f} ms CPU per "
            f"case ({result.summary.ok} ok)"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=60)
    args = parser.parse_args()
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} (1 min) at the start")
    tmp = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    procs: list[subprocess.Popen[bytes]] = []
    try:
        whole_command(tmp, args.seeds)
        per_kind(tmp, args.seeds, "local", None)
        address, procs = start_cluster(tmp)
        per_kind(tmp, args.seeds, "scheduler", address)
        print(f"load average {os.getloadavg()[0]:.1f} (1 min) at the end")
    finally:
        for proc in procs:
            proc.terminate()
            proc.wait(timeout=30)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
