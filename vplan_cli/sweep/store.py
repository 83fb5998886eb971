"""The sweep's directory: its manifest, and the results table that makes it resumable.

``DIR/sweep.json`` records the spec (and the scenes' content) the directory was started
with; ``DIR/results.csv`` is appended one line per finished case, flushed and fsynced as
the cases come back, so a killed sweep loses nothing that was finished (a torn last line is
dropped on the next run). When every case is done the table is rewritten in case order.
"""

from __future__ import annotations

import csv
import hashlib
import io
import os
from pathlib import Path
from typing import IO, Annotated, Literal

from pydantic import Field, FiniteFloat, ValidationError

from vplan_cli.errors import InputError, StageError
from vplan_cli.io.common import Model
from vplan_cli.io.files import atomic_output, describe_validation_error, read_model, write_model
from vplan_cli.sweep.spec import Case, EstimatedJacobian, SweepSpec

Status = Literal["ok", "refused", "failed"]

RESULTS = "results.csv"
MANIFEST = "sweep.json"


class SweepRow(Model):
    """One row of ``results.csv``: one case (the schema of the CSV's columns)."""

    case: int = Field(ge=0, description="index of the case in the spec's grid")
    scene: str = Field(description="the scene file, as the spec names it")
    noise_px: FiniteFloat = Field(ge=0)
    seed: int = Field(ge=0)
    center: Literal["centroid", "origin", "paper"]
    refine: bool
    points: int = Field(ge=0, description="plan --points")
    learning_translation_m: FiniteFloat = Field(description="length of the learning translation")
    learning_rotation_deg: FiniteFloat = Field(description="angle of the learning rotation")
    jacobian: Literal["true", "estimated"] | None = Field(None, description="servo cases")
    intrinsics_error: FiniteFloat | None = None
    camera_rotation_error_deg: FiniteFloat | None = None
    camera_translation_error_m: FiniteFloat | None = None
    depth: Literal["planned", "constant", "true"] | None = None
    depth_error: FiniteFloat | None = None
    status: Status = Field(
        description="ok; refused: the method rejected the data (bad geometry, detected); "
        "failed: a stage failed (refinement did not converge, an internal error)"
    )
    reason: str = Field("", description="why the case was refused or failed (stage: message)")
    rotation_angle_deg: FiniteFloat | None = Field(
        None, description="the reconstructed rotation angle theta of G01"
    )
    plan_error_max_px: FiniteFloat | None = Field(
        None,
        description="largest over the waypoints of the RMS distance to the nearest rigid "
        "motion of the true model (pose fitted with the true K and model points)",
    )
    plan_error_rms_px: FiniteFloat | None = Field(
        None, description="RMS over the waypoints of the same distance"
    )
    refinement_rms_px: FiniteFloat | None = Field(
        None, description="reprojection RMS after the refinement"
    )
    refinement_time_s: FiniteFloat | None = None
    converged: bool | None = None
    stop_reason: Literal["converged", "iteration_cap", "stalled", "diverged"] | None = None
    iterations: int | None = None
    final_feature_error_px: FiniteFloat | None = None
    final_position_error_m: FiniteFloat | None = None
    final_rotation_error_rad: FiniteFloat | None = None
    joints_within_limits: bool | None = None
    case_time_s: FiniteFloat = Field(description="wall time of the case in its worker, s")
    case_cpu_s: FiniteFloat | None = Field(
        None, description="CPU time of the case in its worker process, s"
    )


COLUMNS: tuple[str, ...] = tuple(SweepRow.model_fields)
CASE_COLUMNS = (
    "case",
    "scene",
    "noise_px",
    "seed",
    "center",
    "refine",
    "points",
    "learning_translation_m",
    "learning_rotation_deg",
    "jacobian",
    "intrinsics_error",
    "camera_rotation_error_deg",
    "camera_translation_error_m",
    "depth",
    "depth_error",
)
"""The columns a case's values fill (the rest are measured)."""


class SceneDigest(Model):
    """A scene of the sweep, by content."""

    path: str
    sha256: str


class SweepManifest(Model):
    """``DIR/sweep.json``: what the directory's results were computed from."""

    format: Literal["vplan.sweep"] = "vplan.sweep"
    version: Literal[1] = 1
    spec: SweepSpec
    scenes: list[SceneDigest]
    cases: Annotated[int, Field(ge=1)]
    columns: list[str]


def scene_digest(path: str) -> SceneDigest:
    """The digest of a scene file (read as bytes)."""
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        msg = f"cannot read: {err.strerror}"
        raise InputError(msg, path) from None
    return SceneDigest(path=path, sha256=hashlib.sha256(data).hexdigest())


def case_values(
    case: Case, spec: SweepSpec, translation_m: float, rotation_deg: float
) -> dict[str, object]:
    """The case's own columns (``translation_m`` and ``rotation_deg``: the motions used)."""
    values: dict[str, object] = {
        "case": case.index,
        "scene": spec.scenes[case.scene],
        "noise_px": case.noise_px,
        "seed": case.seed,
        "center": case.center,
        "refine": case.refine,
        "points": case.points,
        "learning_translation_m": translation_m,
        "learning_rotation_deg": rotation_deg,
    }
    if case.servo:
        jac = case.jacobian
        values["jacobian"] = "estimated" if isinstance(jac, EstimatedJacobian) else "true"
        if isinstance(jac, EstimatedJacobian):
            values.update(jac.model_dump())
    return values


def format_value(value: object) -> str:
    """A CSV cell: floats round-trip exactly, booleans ``true``/``false``, ``None`` empty."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def format_line(values: dict[str, object]) -> str:
    """One CSV line (newline included) of a row's values, in :data:`COLUMNS` order."""
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow([format_value(values.get(c)) for c in COLUMNS])
    return buffer.getvalue()


def parse_line(line: str) -> SweepRow:
    """A row from one CSV line; ``ValueError`` when it is not one."""
    cells = next(csv.reader([line]))
    if len(cells) != len(COLUMNS):
        msg = f"{len(cells)} cells, expected {len(COLUMNS)}"
        raise ValueError(msg)
    raw = {c: v for c, v in zip(COLUMNS, cells, strict=True) if v != "" or c == "reason"}
    try:
        return SweepRow.model_validate(raw, strict=False)  # CSV cells are text
    except ValidationError as err:
        raise ValueError(describe_validation_error(err)) from None


class ResultsStore:
    """The results table of one sweep directory: resume, append, finish."""

    def __init__(self, directory: Path, manifest: SweepManifest) -> None:
        self.directory = directory
        self.manifest = manifest
        self.path = directory / RESULTS
        self.lines: dict[int, str] = {}
        self._handle: IO[str] | None = None
        self._started = False
        self._torn = False

    @classmethod
    def open(cls, directory: Path, manifest: SweepManifest, cases: list[Case]) -> ResultsStore:
        """Check ``directory`` for ``manifest`` and read the cases it holds.

        Writes nothing: :meth:`start` does, once the cluster is there.

        Raises:
            InputError: the directory was started with another spec, or its table is not
                one that ``vplan sweep`` wrote.
        """
        store = cls(directory, manifest)
        target = directory / MANIFEST
        if directory.exists() and not directory.is_dir():
            msg = "exists and is not a directory"
            raise InputError(msg, directory)
        if target.exists():
            _check_same(read_model(target, SweepManifest), manifest, target)
            store._started = True
        elif store.path.exists():
            msg = f"has a {RESULTS} but no {MANIFEST}: not a directory vplan sweep started"
            raise InputError(msg, directory)
        if store.path.exists():
            store._resume(cases)
        return store

    def start(self) -> None:
        """Write the manifest of a new directory; drop a torn last line of a killed run."""
        if not self._started:
            write_model(self.directory / MANIFEST, self.manifest)
            self._started = True
        if self._torn:
            self._rewrite(unordered=True)
            self._torn = False

    def _resume(self, cases: list[Case]) -> None:
        """Read the finished cases; drop a torn last line (the run was killed mid-write)."""
        try:
            data = self.path.read_bytes()
        except OSError as err:
            msg = f"cannot read: {err.strerror}"
            raise InputError(msg, self.path) from None
        complete = data[: data.rfind(b"\n") + 1]
        text = complete.decode("utf-8", errors="replace")
        lines = text.splitlines(keepends=True)
        header = format_line(dict(zip(COLUMNS, COLUMNS, strict=True)))
        if lines and lines[0] != header:
            msg = "its header is not the columns this vplan writes (another version?)"
            raise InputError(msg, self.path)
        for number, line in enumerate(lines[1:], start=2):
            try:
                row = parse_line(line)
            except ValueError as err:
                msg_0 = f"line {number}: {err}"
                raise InputError(msg_0, self.path) from None
            if row.case >= len(cases) or not _matches(row, cases[row.case], self.manifest.spec):
                msg = f"line {number}: case {row.case} is not the spec's case {row.case}"
                raise InputError(msg, self.path)
            self.lines.setdefault(row.case, line)
        self._torn = len(complete) != len(data) or not lines  # rewritten by start()

    def pending(self, cases: list[Case]) -> list[Case]:
        """The cases not yet in the table."""
        return [c for c in cases if c.index not in self.lines]

    def append(self, rows: list[dict[str, object]]) -> None:
        """Record finished cases: write, flush and fsync before returning."""
        try:
            if self._handle is None:
                new = not self.path.exists()
                self._handle = self.path.open("a", encoding="utf-8", newline="")
                if new:
                    self._handle.write(format_line(dict(zip(COLUMNS, COLUMNS, strict=True))))
            text = []
            for values in rows:
                line = format_line(values)
                self.lines[int(str(values["case"]))] = line
                text.append(line)
            self._handle.write("".join(text))
            self._handle.flush()
            os.fsync(self._handle.fileno())
        except OSError as err:
            msg = f"cannot write: {err.strerror}"
            raise StageError(msg, self.path) from None

    def close(self) -> None:
        """Close the table (what was appended is already on disk)."""
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def finish(self) -> list[SweepRow]:
        """Rewrite the table in case order (atomically) and return its rows."""
        self.close()
        self.start()
        self._rewrite(unordered=False)
        return [parse_line(self.lines[i]) for i in sorted(self.lines)]

    def _rewrite(self, unordered: bool) -> None:
        keys = list(self.lines) if unordered else sorted(self.lines)
        try:
            with atomic_output(self.path) as handle:
                handle.write(format_line(dict(zip(COLUMNS, COLUMNS, strict=True))))
                handle.write("".join(self.lines[k] for k in keys))
        except OSError as err:
            msg = f"cannot write: {err.strerror}"
            raise StageError(msg, self.path) from None


def _matches(row: SweepRow, case: Case, spec: SweepSpec) -> bool:
    """The row's case columns are those of ``case`` (the table belongs to the spec)."""
    expected = case_values(case, spec, row.learning_translation_m, row.learning_rotation_deg)
    got = row.model_dump()
    return all(got[k] == v for k, v in expected.items())


def _check_same(started: SweepManifest, now: SweepManifest, source: Path) -> None:
    """A directory resumes only the sweep it was started with."""
    if started.columns != now.columns:
        msg = "was written by another version of vplan sweep (other columns); use a new --out"
        raise InputError(msg, source)
    old, new = started.spec.model_dump(), now.spec.model_dump()
    for key in new:
        if old.get(key) != new[key]:
            msg = (
                f"the sweep in this directory was started with another spec: {key} was "
                f"{old.get(key)!r}, the spec now says {new[key]!r}; use a new --out, or the "
                "spec it was started with"
            )
            raise InputError(msg, source)
    for before, after in zip(started.scenes, now.scenes, strict=True):
        if before.sha256 != after.sha256:
            msg = (
                f"the scene {after.path} has changed since this sweep was started; use a new "
                "--out, or restore the scene"
            )
            raise InputError(msg, source)
