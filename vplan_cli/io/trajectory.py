"""The trajectory CSV: one row per (step, feature), columns ``step,sigma,id,u,v,depth[,std_px]``."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import Field, FiniteFloat

from vplan_cli.errors import InputError, StageError
from vplan_cli.io.common import ID_BOUND, PIXEL_BOUND, Id, Model, Pixel
from vplan_cli.io.files import Outputs, atomic_output

MAX_STEPS = 1_000_002
"""Steps of a trajectory (``vplan plan --points`` <= 1e6)."""

SIGMA_TOL = 1e-9
"""Tolerance of σ = 0 at step 0 and σ = 1 at the last step."""

REQUIRED_COLUMNS = ("step", "sigma", "id", "u", "v")
COLUMNS = (*REQUIRED_COLUMNS, "depth")
OPTIONAL_COLUMNS = ("depth", "std_px")


class TrajectoryRow(Model):
    """One row of the trajectory CSV (the schema of the CSV's columns)."""

    step: int = Field(ge=0, lt=MAX_STEPS, description="0 = initial image, N+1 = desired image")
    sigma: FiniteFloat = Field(
        ge=0, le=1, description="step / (N + 1): 0 at step 0, 1 at the last step"
    )
    id: Id = Field(description="feature id")
    u: Pixel = Field(description="pixels")
    v: Pixel = Field(description="pixels")
    depth: FiniteFloat | None = Field(
        None, gt=0, le=1e6, description="scaled depth z (mean initial depth 1)"
    )
    std_px: FiniteFloat | None = Field(
        None,
        ge=0,
        description="first-order standard deviation of (u, v), RMS over the two, px (plans "
        "from a refined params file)",
    )


@dataclass(frozen=True)
class Trajectory:
    """A planned image trajectory: ``uv[s, i]`` of ``ids[i]`` at ``sigmas[s]``."""

    sigmas: np.ndarray
    ids: np.ndarray
    uv: np.ndarray
    depths: np.ndarray | None = None
    std_px: np.ndarray | None = None


def write_trajectory(path: Path, traj: Trajectory, outputs: Outputs | None = None) -> None:
    """Write the CSV atomically, or staged in ``outputs`` (full float precision)."""
    S, N = traj.uv.shape[:2]
    try:
        with atomic_output(path, outputs=outputs) as handle:
            writer = csv.writer(handle, lineterminator="\n")
            header = list(COLUMNS if traj.depths is not None else REQUIRED_COLUMNS)
            if traj.std_px is not None:
                header.append("std_px")
            writer.writerow(header)
            for s in range(S):
                for i in range(N):
                    row = [
                        s,
                        repr(float(traj.sigmas[s])),
                        int(traj.ids[i]),
                        repr(float(traj.uv[s, i, 0])),
                        repr(float(traj.uv[s, i, 1])),
                    ]
                    if traj.depths is not None:
                        row.append(repr(float(traj.depths[s, i])))
                    if traj.std_px is not None:
                        row.append(repr(float(traj.std_px[s, i])))
                    writer.writerow(row)
    except OSError as err:
        msg = f"cannot write: {err.strerror}"
        raise StageError(msg, path) from None


def _cell(text: str, name: str, lineno: int, path: Path) -> float:
    """One number of the CSV, checked against the column's bounds."""
    where = f"line {lineno}: {name}"
    if name in ("step", "id"):
        try:
            number: float = int(text)
        except ValueError:
            msg = f"{where}: must be an integer, got {text!r}"
            raise InputError(msg, path) from None
        bound = MAX_STEPS if name == "step" else ID_BOUND
        if not 0 <= number <= bound:
            msg = f"{where}: must be in [0, {bound}], got {text}"
            raise InputError(msg, path)
        return number
    try:
        number = float(text)
    except ValueError:
        msg = f"{where}: not a number: {text!r}"
        raise InputError(msg, path) from None
    if not math.isfinite(number):
        msg = f"{where}: not a finite number: {text!r}"
        raise InputError(msg, path)
    if name in ("u", "v") and abs(number) > PIXEL_BOUND:
        msg = f"{where}: {text} px is beyond +-{PIXEL_BOUND:g} px"
        raise InputError(msg, path)
    if name == "depth" and not 0 < number <= 1e6:
        msg = f"{where}: must be in (0, 1e6], got {text}"
        raise InputError(msg, path)
    if name == "std_px" and not 0 <= number <= PIXEL_BOUND:
        msg = f"{where}: must be in [0, {PIXEL_BOUND:g}], got {text}"
        raise InputError(msg, path)
    return number


def read_trajectory(path: Path) -> Trajectory:
    """Read and check a trajectory CSV.

    Raises:
        InputError: naming the file, the line and the column that is wrong.
    """
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:  # a BOM is not a column
            rows = list(csv.reader(handle))
    except FileNotFoundError:
        msg = "no such file"
        raise InputError(msg, path) from None
    except (OSError, UnicodeDecodeError) as err:
        msg = f"cannot read: {err}"
        raise InputError(msg, path) from None
    if not rows:
        msg = "empty file, expected a header row"
        raise InputError(msg, path)
    header = [h.strip() for h in rows[0]]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        msg = f"header: missing column(s) {', '.join(missing)}"
        raise InputError(msg, path)
    col = {name: header.index(name) for name in header}
    has_depth = "depth" in col
    has_std = "std_px" in col
    optional = (*(("depth",) if has_depth else ()), *(("std_px",) if has_std else ()))
    records: list[tuple[int, float, int, float, float, float, float]] = []
    for lineno, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) < len(header):
            msg = f"line {lineno}: {len(row)} fields, header has {len(header)}"
            raise InputError(msg, path)
        values: dict[str, float] = {}
        for name in (*REQUIRED_COLUMNS, *optional):
            values[name] = _cell(row[col[name]].strip(), name, lineno, path)
        records.append(
            (
                int(values["step"]),
                values["sigma"],
                int(values["id"]),
                values["u"],
                values["v"],
                values.get("depth", math.nan),
                values.get("std_px", math.nan),
            )
        )
    if not records:
        msg = "no rows after the header"
        raise InputError(msg, path)
    if len(records) > MAX_STEPS * 1000:
        msg = f"more than {MAX_STEPS * 1000} rows"
        raise InputError(msg, path)
    arr = np.array(records, dtype=float)
    steps = np.unique(arr[:, 0]).astype(int)
    if steps[0] != 0 or not np.array_equal(steps, np.arange(len(steps))):
        msg = f"step: must run 0..{len(steps) - 1} without gaps"
        raise InputError(msg, path)
    ids = np.unique(arr[:, 2]).astype(int)
    S, N = len(steps), len(ids)
    if len(arr) != S * N:
        msg = f"every step must list the same {N} ids once each ({len(arr)} rows for {S} steps)"
        raise InputError(msg, path)
    order = np.lexsort((arr[:, 2], arr[:, 0]))
    arr = arr[order].reshape(S, N, 7)
    if not np.all(arr[:, :, 2] == ids[None, :]):
        msg = "id: every step must list the same ids once each"
        raise InputError(msg, path)
    sig = arr[:, :, 1]
    if not np.allclose(sig, sig[:, :1]):
        msg = "sigma: differs between rows of the same step"
        raise InputError(msg, path)
    if np.any(np.diff(sig[:, 0]) < 0) or sig[0, 0] < 0 or sig[-1, 0] > 1:
        msg = "sigma: must rise from 0 to 1 with the step"
        raise InputError(msg, path)
    if S < 2:
        msg = "has one step only: a trajectory runs from step 0 to the desired image"
        raise InputError(msg, path)
    if abs(sig[0, 0]) > SIGMA_TOL or abs(sig[-1, 0] - 1) > SIGMA_TOL:
        msg = (
            f"sigma: must be 0 at step 0 and 1 at the last step {S - 1} (the desired image), "
            f"got {sig[0, 0]:.6g} and {sig[-1, 0]:.6g}: is the file cut off?"
        )
        raise InputError(msg, path)
    return Trajectory(
        sigmas=sig[:, 0].copy(),
        ids=ids,
        uv=arr[:, :, 3:5].copy(),
        depths=arr[:, :, 5].copy() if has_depth else None,
        std_px=arr[:, :, 6].copy() if has_std else None,
    )
