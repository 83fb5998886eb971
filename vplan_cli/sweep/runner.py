"""Run a sweep's pending cases on Dask and record each as it comes back.

Cases go to the workers in chunks (one task per chunk: the scheduler's overhead is per
task), the scenes once (scattered). By default a ``LocalCluster`` of processes on the
loopback interface, one single-threaded worker per core; with a scheduler address, the
workers of that cluster (each with vplan installed).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vplan_cli.errors import InputError, StageError, UsageError
from vplan_cli.io.files import read_model, write_model
from vplan_cli.io.scene import Scene
from vplan_cli.sweep.spec import Case, SweepSpec
from vplan_cli.sweep.store import (
    COLUMNS,
    ResultsStore,
    SweepManifest,
    case_values,
    scene_digest,
)

if TYPE_CHECKING:
    from distributed import Client

    from vplan_cli.sweep.report import PlotFormat, SweepSummary

CHUNK_CAP = {"linear": 64, "refined": 4, "servo": 1}
"""Most cases per task, by kind: a task should take well under a second of work."""

TASKS_PER_WORKER = 8
"""Aim for this many tasks per worker (load balance and a live progress bar)."""

CONNECT_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class Loaded:
    """A sweep's spec and scenes, checked."""

    spec: SweepSpec
    scenes: list[Scene]
    manifest: SweepManifest
    cases: list[Case]


@dataclass
class Tally:
    """Counts of the cases recorded in this run."""

    done: int = 0
    refused: int = 0
    failed: int = 0


@dataclass(frozen=True)
class SweepOutcome:
    """What a sweep run did."""

    cases: int
    resumed: int
    computed: int
    summary: SweepSummary
    outputs: list[Path]
    seconds: float
    workers: int
    """Worker threads (task slots) the cases ran on (0: nothing to compute)."""
    phases: dict[str, float]
    """Wall time of each phase, s: start (the cluster), compute, stop, write."""


Progress = Callable[[int, Tally], None]
"""Called with the number of cases to compute, then after every recorded chunk."""


def load(spec_path: Path) -> Loaded:
    """Read the spec and its scenes (relative to the current directory)."""
    spec = read_model(spec_path, SweepSpec)
    scenes = []
    for path in spec.scenes:
        scene = read_model(Path(path), Scene)
        if spec.servo and scene.robot is None:
            msg = "has no robot: the spec's servo: true needs robot.model and robot.q_initial"
            raise InputError(msg, path)
        scenes.append(scene)
    manifest = SweepManifest(
        spec=spec,
        scenes=[scene_digest(p) for p in spec.scenes],
        cases=spec.case_count(),
        columns=list(COLUMNS),
    )
    return Loaded(spec=spec, scenes=scenes, manifest=manifest, cases=spec.cases())


def chunks(cases: list[Case], workers: int) -> list[list[Case]]:
    """Consecutive cases of one kind per task; the costliest kinds first."""
    out: list[list[Case]] = []
    for kind in ("servo", "refined", "linear"):
        group = [c for c in cases if c.kind == kind]
        if not group:
            continue
        size = max(1, min(CHUNK_CAP[kind], math.ceil(len(group) / (TASKS_PER_WORKER * workers))))
        out.extend(group[i : i + size] for i in range(0, len(group), size))
    return out


def learning_magnitudes(scene: Scene, case: Case) -> tuple[float, float]:
    """The length (m) and angle (deg) of the case's learning motions."""
    t = case.learning_translation_m
    r = case.learning_rotation_deg
    return (
        float(np.linalg.norm(scene.learning.translation)) if t is None else t,
        scene.learning.rotation.angle_deg if r is None else r,
    )


def run_sweep(
    spec_path: Path,
    out: Path,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: Progress | None = None,
    plot_format: PlotFormat | None = "png",
    dpi: int = 150,
) -> SweepOutcome:
    """Compute the cases of ``spec_path`` missing from ``out`` and write the results.

    ``plot_format`` None: no plots.

    Raises:
        InputError: a bad spec or scene, a directory started with another spec.
        UsageError: ``workers`` with ``scheduler``, or a bad worker count.
        StageError: the cluster cannot run vplan, or an output cannot be written.
    """
    from vplan_cli.sweep.report import summarise, write_plots

    started = time.perf_counter()
    if scheduler is not None and workers is not None:
        msg = "are the local cluster's; a scheduler's cluster has its own workers"
        raise UsageError(msg, setting="workers")
    if workers is not None and not 1 <= workers <= 1024:
        msg_0 = f"must be in 1..1024, got {workers}"
        raise UsageError(msg_0, setting="workers")
    loaded = load(spec_path)
    store = ResultsStore.open(out, loaded.manifest, loaded.cases)
    pending = store.pending(loaded.cases)
    resumed = len(loaded.cases) - len(pending)
    n_workers = 0
    phases = {"load": time.perf_counter() - started}
    try:
        if pending:
            mark = time.perf_counter()
            with _client(scheduler, workers) as client:
                n_workers = sum(client.nthreads().values())  # task slots
                store.start()
                phases["start"] = time.perf_counter() - mark
                if plot_format is not None:
                    _import_matplotlib_meanwhile()
                mark = time.perf_counter()
                _compute(client, loaded, store, pending, n_workers, progress)
                phases["compute"] = time.perf_counter() - mark
                mark = time.perf_counter()
            phases["stop"] = time.perf_counter() - mark
    finally:
        store.close()
    if missing := store.pending(loaded.cases):
        msg = f"{len(missing)} cases were not computed (first: case {missing[0].index}); rerun"
        raise StageError(msg, out)
    mark = time.perf_counter()
    rows = store.finish()
    summary = summarise(loaded.spec, loaded.cases, rows)
    write_model(out / "summary.json", summary)
    phases["summary"] = time.perf_counter() - mark
    mark = time.perf_counter()
    plots = [] if plot_format is None else write_plots(summary, loaded.spec, out, plot_format, dpi)
    phases["plots"] = time.perf_counter() - mark
    return SweepOutcome(
        cases=len(loaded.cases),
        resumed=resumed,
        computed=len(pending),
        summary=summary,
        outputs=[store.path, out / "summary.json", *plots],
        seconds=time.perf_counter() - started,
        workers=n_workers,
        phases=phases,
    )


def _import_matplotlib_meanwhile() -> None:
    """Import matplotlib (~1 s) in a thread while the cases run: the client only waits then."""
    import threading

    def load() -> None:
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot
        except (ImportError, OSError, RuntimeError, ValueError):  # the plots will say what is wrong
            return

    threading.Thread(target=load, name="vplan-sweep-matplotlib", daemon=True).start()


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@contextmanager
def _client(scheduler: str | None, workers: int | None) -> Iterator[Client]:
    """A client of a new local cluster, or of the cluster at ``scheduler``.

    The local cluster's scratch space is a temporary directory removed on every exit.
    """
    import logging

    import dask
    from distributed import Client, LocalCluster

    scratch = Path(tempfile.mkdtemp(prefix="vplan-sweep-")) if scheduler is None else None
    import multiprocessing

    forkserver = "forkserver" in multiprocessing.get_all_start_methods()  # not on Windows
    config = {
        "distributed.worker.multiprocessing-method": "forkserver" if forkserver else "spawn",
        "distributed.admin.tick.limit": "10s",
    }
    if scratch is not None:
        config["temporary-directory"] = str(scratch)
    with dask.config.set(config):
        if scheduler is not None:
            try:
                client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
            except (OSError, ValueError, TypeError) as err:
                msg = f"cannot connect to the scheduler: {err}"
                raise InputError(msg, scheduler) from None
            try:
                _check_workers(client, scheduler)
                yield client
            finally:
                client.close()
            return
        assert scratch is not None
        cluster = None
        if forkserver:
            _preload_workers()
        try:
            cluster = LocalCluster(
                n_workers=workers or default_workers(),
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address="127.0.0.1:0",  # loopback only, never the usual :8787
                silence_logs=logging.CRITICAL,
                local_directory=str(scratch),
            )
            client = Client(cluster)
            try:
                yield client
            finally:
                client.close()
        finally:
            if cluster is not None:
                cluster.close()
            shutil.rmtree(scratch, ignore_errors=True)


WORKER_PRELOAD = (
    "distributed",
    "numpy",
    "scipy.linalg",
    "pydantic",
    "vplan_cli.io.scene",
    "vplan_cli.core.reconstruction",
    "vplan_cli.core.planning",
    "vplan_cli.core.rigidity",
    "vplan_cli.sweep.case",
)
"""Imported once by the fork server that starts the local workers (each starts warm)."""


def _preload_workers() -> None:
    """Local workers fork from a server that has imported what a linear case needs.

    ``forkserver`` (not ``spawn``, which imports everything again in every process, nor
    ``fork`` of this threaded process): measured 2x faster start-up and 10x faster shut-down
    than ``spawn`` for 2 workers. Never the robot or OpenCV: only servo cases load those.
    """
    import multiprocessing

    try:
        from distributed.utils import get_mp_context

        get_mp_context()  # distributed sets its own preload list once; ours replaces it
    except ImportError:  # another distributed: its list, if any, is set later (workers import)
        pass
    multiprocessing.get_context("forkserver").set_forkserver_preload(list(WORKER_PRELOAD))


def _check_workers(client: Client, address: str) -> None:
    """The cluster has workers, and they run this version of vplan."""
    from vplan_cli import __version__

    try:
        client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
    except TimeoutError:
        msg = (
            f"the scheduler has no workers (waited {CONNECT_TIMEOUT_S:g} s): start "
            f"`dask worker {address}`"
        )
        raise StageError(msg, address) from None
    try:
        versions = client.run(_worker_version)
    except Exception as err:  # noqa: BLE001  distributed re-raises the worker's error, any type
        msg = (
            f"the workers cannot run vplan ({type(err).__name__}: {err}): install vplan on "
            "every worker"
        )
        raise StageError(msg, address) from None
    other = {w: v for w, v in versions.items() if v != __version__}
    if other:
        worker, version = next(iter(other.items()))
        msg = (
            f"worker {worker} runs vplan {version}, this client {__version__}: install the "
            "same vplan everywhere"
        )
        raise StageError(msg, address)


def _worker_version() -> str:
    from vplan_cli import __version__

    return __version__


def _compute(
    client: Client,
    loaded: Loaded,
    store: ResultsStore,
    pending: list[Case],
    n_workers: int,
    progress: Progress | None,
) -> None:
    """Submit the pending cases in chunks; record every chunk as it completes."""
    _Run(client, loaded, store).run(pending, n_workers, progress)


class _Run:
    """The chunks in flight, and what to do with each that comes back."""

    def __init__(self, client: Client, loaded: Loaded, store: ResultsStore) -> None:
        from distributed import as_completed

        self.client, self.loaded, self.store = client, loaded, store
        self.tally = Tally()
        self.token = uuid.uuid4().hex[:12]
        self.chunks: dict[str, list[Case]] = {}
        self.queue = as_completed([], with_results=False)
        self.futures: list[Any] = []
        self.scenes: Any = None

    def submit(self, key: str, chunk: list[Case]) -> None:
        from vplan_cli.sweep.case import run_chunk

        self.chunks[key] = chunk
        future = self.client.submit(run_chunk, self.scenes, chunk, key=key, pure=False)
        self.futures.append(future)
        self.queue.add(future)

    def run(self, pending: list[Case], n_workers: int, progress: Progress | None) -> None:
        if progress is not None:
            progress(len(pending), self.tally)
        [self.scenes] = self.client.scatter([self.loaded.scenes], broadcast=True)
        try:
            for i, chunk in enumerate(chunks(pending, max(1, n_workers))):
                self.submit(f"vplan-sweep-{self.token}-{i}", chunk)
            for future in self.queue:
                key = str(future.key)
                try:
                    results: list[tuple[int, dict[str, Any]]] = future.result()
                except Exception as err:  # noqa: BLE001  the worker's error, any type: lost() sorts it
                    self.lost(key, err)
                else:
                    self.record(results)
                future.release()
                if progress is not None:
                    progress(len(pending), self.tally)
        finally:
            self.client.cancel(self.futures)

    def lost(self, key: str, err: Exception) -> None:
        """A task that failed as a whole: its worker died, or the worker cannot run vplan."""
        from distributed import KilledWorker

        if not isinstance(err, KilledWorker):
            msg = (
                f"a task failed on the cluster ({type(err).__name__}: {err}); are vplan and "
                "its dependencies installed on every worker?"
            )
            raise StageError(msg) from None
        chunk = self.chunks[key]
        if len(chunk) > 1:  # find the case that kills its worker: one case per task
            for case in chunk:
                self.submit(f"{key}-{case.index}", [case])
            return
        outcome = {
            "status": "failed",
            "reason": f"worker: the case killed its worker process ({_one_line(str(err))})",
            "case_time_s": 0.0,
        }
        self.record([(chunk[0].index, outcome)])

    def record(self, results: list[tuple[int, dict[str, Any]]]) -> None:
        """Append the chunk's rows to the table (fsynced) and count them."""
        rows = []
        for index, outcome in results:
            case = self.loaded.cases[index]
            trans, rot = learning_magnitudes(self.loaded.scenes[case.scene], case)
            rows.append({**case_values(case, self.loaded.spec, trans, rot), **outcome})
            self.tally.done += 1
            self.tally.refused += outcome["status"] == "refused"
            self.tally.failed += outcome["status"] == "failed"
        self.store.append(rows)


def _one_line(text: str) -> str:
    return " ".join(text.split())
