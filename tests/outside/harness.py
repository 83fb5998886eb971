"""The outside check: every command of docs/contract.md run as a user would, from a shell.

``python -m tests.outside.harness [--work DIR] [--only CATEGORY] [--jobs N]`` builds the
inputs with ``vplan`` itself, then runs a few hundred cases in subprocesses:

- ``file``: every input file empty, truncated, binary garbage, a directory, missing, the
  wrong kind of file (a params file given as features, ...), JSON ``null``/``[]``/a BOM;
- ``field``: every field of every JSON input (first item of each list) missing, of the wrong
  type, ``NaN``, ``Infinity``, huge, negative, zero; duplicate and mismatched ids;
- ``output``: outputs equal to an input (same path, symlink, hard link), in an unwritable
  place, under a parent that is a file, on a non-empty directory, on a FIFO;
- ``number``: every numeric option at 0, negative, huge, nan, inf, not a number;
- ``signal``: SIGINT and SIGTERM at random moments of each command.

A case passes when: exit 0 (and then every file there before is unchanged unless it is
an output), or exit 1/2 with exactly one stderr line ``error: ...`` (no traceback, no
``internal error``) and every file as it was; a signal gives exit 130/143 and the one line
``error: interrupted`` (or the command had finished). No ``.vplan-`` temporary is left in
any case. It prints a table of counts per category and every failure with its command.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
VPLAN = [str(REPO / ".venv" / "bin" / "vplan")]
SCENES = REPO / "data" / "scenes"
TIMEOUT_S = 120.0


@dataclass
class Case:
    """One command run in its own directory."""

    category: str
    name: str
    argv: list[str]
    files: dict[str, str] = field(default_factory=dict)  # name in case dir -> base name
    setup: Callable[[Path], None] | None = None
    outputs: tuple[str, ...] = ()  # names an exit 0 may create or replace
    ok_codes: tuple[int, ...] = (0, 1, 2)
    signal_after: tuple[int, float] | None = None  # (signal, seconds)
    expect_fail: bool = False  # exit 0 is a failure


@dataclass
class Outcome:
    case: Case
    code: int
    stderr: str
    problems: list[str]
    seconds: float


def snapshot(root: Path) -> dict[str, str]:
    """Every path under root -> a digest (files), 'dir', or 'link:target'."""
    found: dict[str, str] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            rel = str(p.relative_to(root))
            if p.is_symlink():
                found[rel] = "link:" + os.readlink(p)
            elif p.is_dir():
                found[rel] = "dir"
            elif p.is_file():
                found[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
            else:
                found[rel] = "special"
    return found


def stage_case(case: Case, base: Path, where: Path) -> None:
    """Lay out a case's input files (copied from ``base``) in ``where``, then its set-up."""
    where.mkdir(parents=True)
    for name, src in case.files.items():
        s, d = base / src, where / name
        d.parent.mkdir(parents=True, exist_ok=True)
        if s.is_dir():
            shutil.copytree(s, d)
        else:
            shutil.copy2(s, d)
    if case.setup is not None:
        case.setup(where)


def run_case(case: Case, base: Path, work: Path, index: int) -> Outcome:
    where = work / f"{index:04d}-{case.category}"
    if where.exists():
        subprocess.run(["chattr", "-R", "-i", str(where)], check=False, capture_output=True)
        shutil.rmtree(where)
    stage_case(case, base, where)
    before = snapshot(where)
    t0 = time.monotonic()
    proc = subprocess.Popen(
        VPLAN + case.argv,
        cwd=where,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "COLUMNS": "100", "NO_COLOR": "1"},
    )
    if case.signal_after is not None:
        sig, delay = case.signal_after
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.send_signal(sig)
    try:
        _out, err = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        _out, err = proc.communicate()
        return Outcome(case, -999, err, [f"hang: killed after {TIMEOUT_S:.0f} s"], TIMEOUT_S)
    seconds = time.monotonic() - t0
    code = proc.returncode
    after = snapshot(where)
    problems = judge(case, code, err, before, after)
    for place in PLACES.values():
        left = [p.name for p in Path(place).iterdir() if ".vplan-" in p.name]
        if left:
            problems.append(f"temporaries left in {place}: {left[:3]}")
    subprocess.run(["chattr", "-R", "-i", str(where)], check=False, capture_output=True)
    (where / "result.json").write_text(
        json.dumps(
            {
                "name": case.name,
                "argv": case.argv,
                "code": code,
                "stderr": err[-2000:],
                "problems": problems,
            }
        )
    )
    return Outcome(case, code, err, problems, seconds)


def judge(
    case: Case, code: int, err: str, before: dict[str, str], after: dict[str, str]
) -> list[str]:
    problems: list[str] = []
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if "Traceback" in err:
        problems.append("traceback")
    if "internal error" in err:
        problems.append("internal error")
    temps = [p for p in after if ".vplan-" in Path(p).name]
    if temps:
        problems.append(f"temporaries left: {temps[:3]}")
    interrupted = case.signal_after is not None
    finished = code == 0 or code == 3
    if interrupted:
        want = 130 if case.signal_after and case.signal_after[0] == signal.SIGINT else 143
        if code == want:
            if lines != ["error: interrupted"]:
                problems.append(f"stderr is not one 'error: interrupted' line: {lines[-3:]}")
        elif not finished and code not in (1, 2):
            problems.append(f"exit {code}, expected {want} (or a finished run)")
    elif code not in case.ok_codes:
        problems.append(f"exit {code}, expected one of {case.ok_codes}")
    if code == 0 and case.expect_fail:
        problems.append("exit 0 on a case that must fail")
    mine = [k for k in before if Path(k).name == "notes.txt" and after.get(k) != before[k]]
    if mine:
        problems.append(f"the user's own file was removed or changed: {mine}")
    failed = code not in (0, 3)
    if failed and not interrupted and (len(lines) != 1 or not lines[0].startswith("error: ")):
        problems.append(f"stderr is not one 'error: ' line: {lines[:3]}")
    if failed:
        changed = [k for k in set(before) | set(after) if before.get(k) != after.get(k)]
        changed = [k for k in changed if ".vplan-" not in k]
        if changed:
            problems.append(f"files changed on failure: {sorted(changed)[:4]}")
    else:
        lost = [k for k in before if k not in after and not _under(k, case.outputs)]
        altered = [
            k
            for k in before
            if k in after and before[k] != after[k] and not _under(k, case.outputs)
        ]
        if lost:
            problems.append(f"files removed: {lost[:4]}")
        if altered:
            problems.append(f"inputs altered: {altered[:4]}")
    return problems


def _under(rel: str, outputs: tuple[str, ...]) -> bool:
    return any(rel == o or rel.startswith(o.rstrip("/") + "/") for o in outputs)


# ----------------------------------------------------------------------------------------
# The base inputs, made with vplan itself


def build_base(base: Path) -> None:
    base.mkdir(parents=True, exist_ok=True)
    if (base / "done").exists():
        return

    def v(*args: str) -> None:
        subprocess.run(VPLAN + list(args), cwd=base, check=True, capture_output=True)

    shutil.copy2(SCENES / "workcell.json", base / "scene.json")
    shutil.copy2(SCENES / "paper.json", base / "paper.json")
    v("simulate", "scene.json", "--out", "sim", "--bag", "cam.bag")
    v("simulate", "scene.json", "--out", "sim2", "--bag", "cam_ros2")
    v("extract", "sim/capture.json", "--out", "features.json")
    v("reconstruct", "features.json", "--out", "params.json")
    v("reconstruct", "features.json", "--out", "params_refined.json", "--refine")
    v("plan", "params.json", "--points", "10", "--out", "traj.csv")
    v("servo", "traj.csv", "--scene", "scene.json", "--out", "run.mcap", "--summary", "sum.json")
    v("simulate", "paper.json", "--out", "psim")
    v("reconstruct", "psim/features.json", "--out", "pparams.json")
    v("plan", "pparams.json", "--points", "5", "--out", "ptraj.csv")
    v("servo", "ptraj.csv", "--scene", "paper.json", "--out", "prun.bag")
    spec = {
        "scenes": ["paper.json"],
        "noise_px": [0.0],
        "seeds": 1,
        "centers": ["centroid"],
        "refine": [False],
        "points": [5],
        "servo": False,
    }
    (base / "spec.json").write_text(json.dumps(spec))
    (base / "done").write_text("")


# ----------------------------------------------------------------------------------------
# The commands, with the role of each file argument


@dataclass
class Command:
    name: str
    argv: list[str]  # with {IN}/{OUT} placeholders resolved by files
    files: dict[str, str]
    outputs: tuple[str, ...]
    inputs: dict[str, str]  # argv token (case file name) -> kind, for corruption
    numbers: list[str] = field(default_factory=list)  # numeric options to abuse
    runtime_s: float = 3.0


def commands() -> list[Command]:
    return [
        Command(
            "simulate",
            ["simulate", "scene.json", "--out", "out"],
            {"scene.json": "scene.json"},
            ("out",),
            {"scene.json": "scene"},
            ["--noise", "--seed"],
            4.0,
        ),
        Command(
            "simulate-bag",
            ["simulate", "scene.json", "--out", "out", "--bag", "b.bag", "--fps", "5"],
            {"scene.json": "scene.json"},
            ("out", "b.bag"),
            {},
            ["--fps", "--hold", "--move"],
            15.0,
        ),
        Command(
            "capture",
            [
                "capture",
                "cam.bag",
                "--topic",
                "/camera/image_raw",
                "--frame",
                "initial=0",
                "--frame",
                "translated=1",
                "--frame",
                "rotated=2",
                "--frame",
                "desired=3",
                "--out",
                "cap",
            ],
            {"cam.bag": "cam.bag"},
            ("cap",),
            {"cam.bag": "bag"},
            [],
            3.0,
        ),
        Command(
            "capture-still",
            [
                "capture",
                "cam.bag",
                "--topic",
                "/camera/image_raw",
                "--still",
                "initial,translated",
                "--out",
                "cap",
            ],
            {"cam.bag": "cam.bag"},
            ("cap",),
            {},
            ["--min-still", "--still-tolerance"],
            3.0,
        ),
        Command(
            "extract",
            ["extract", "sim/capture.json", "--out", "f.json"],
            {"sim": "sim"},
            ("f.json",),
            {"sim/capture.json": "capture", "sim/initial.png": "png"},
            [],
            3.0,
        ),
        Command(
            "reconstruct",
            ["reconstruct", "features.json", "--out", "p.json"],
            {"features.json": "features.json"},
            ("p.json",),
            {"features.json": "features"},
            [],
            1.5,
        ),
        Command(
            "reconstruct-refine",
            ["reconstruct", "features.json", "--out", "p.json", "--refine"],
            {"features.json": "features.json"},
            ("p.json",),
            {},
            [],
            3.0,
        ),
        Command(
            "plan",
            ["plan", "params.json", "--points", "20", "--out", "t.csv"],
            {"params.json": "params.json"},
            ("t.csv",),
            {"params.json": "params"},
            ["--points"],
            1.5,
        ),
        Command(
            "plan-refined",
            [
                "plan",
                "params.json",
                "--points",
                "20",
                "--out",
                "t.csv",
                "--keep-in-view",
                "auto",
                "--margin",
                "5",
            ],
            {"params.json": "params_refined.json"},
            ("t.csv", "t.plan.json"),
            {"params.json": "params_refined"},
            ["--margin"],
            2.0,
        ),
        Command(
            "servo",
            [
                "servo",
                "traj.csv",
                "--scene",
                "scene.json",
                "--out",
                "r.mcap",
                "--summary",
                "s.json",
            ],
            {"traj.csv": "traj.csv", "scene.json": "scene.json"},
            ("r.mcap", "s.json"),
            {"traj.csv": "traj", "scene.json": "scene"},
            [
                "--gain",
                "--step",
                "--threshold",
                "--final-threshold",
                "--max-iterations",
                "--damping",
                "--max-joint-step",
                "--stall-window",
                "--stall-ratio",
                "--start-tolerance",
            ],
            4.0,
        ),
        Command(
            "servo-estimated",
            [
                "servo",
                "traj.csv",
                "--scene",
                "scene.json",
                "--out",
                "r.bag",
                "--jacobian",
                "estimated",
            ],
            {"traj.csv": "traj.csv", "scene.json": "scene.json"},
            ("r.bag",),
            {},
            [
                "--intrinsics-error",
                "--camera-rotation-error",
                "--camera-translation-error",
                "--depth-error",
            ],
            4.0,
        ),
        Command(
            "figures",
            ["figures", "run.mcap", "-t", "traj.csv", "--scene", "scene.json", "--out", "figs"],
            {"run.mcap": "run.mcap", "traj.csv": "traj.csv", "scene.json": "scene.json"},
            ("figs",),
            {"run.mcap": "runlog", "traj.csv": "traj", "scene.json": "scene"},
            ["--dpi"],
            12.0,
        ),
        Command(
            "sweep",
            ["sweep", "spec.json", "--out", "sw", "--workers", "1", "--no-plots"],
            {"spec.json": "spec.json", "paper.json": "paper.json"},
            ("sw",),
            {"spec.json": "spec"},
            ["--workers"],
            15.0,
        ),
    ]


KIND_FILES = {
    "scene": "scene.json",
    "features": "features.json",
    "params": "params.json",
    "capture": "sim/capture.json",
    "traj": "traj.csv",
    "summary": "sum.json",
    "spec": "spec.json",
    "runlog": "run.mcap",
    "bag": "cam.bag",
    "png": "sim/initial.png",
}


def _writer(rel: str, data: bytes) -> Callable[[Path], None]:
    def setup(where: Path) -> None:
        p = where / rel
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)

    return setup


def file_cases(base: Path) -> Iterator[Case]:
    for cmd in commands():
        for rel, kind in cmd.inputs.items():
            src = base / (KIND_FILES[kind] if kind != "params_refined" else "params_refined.json")
            blob = src.read_bytes() if src.is_file() else b""
            variants: dict[str, Callable[[Path], None]] = {
                "empty": _writer(rel, b""),
                "truncated": _writer(rel, blob[: len(blob) // 2]),
                "garbage": _writer(
                    rel, bytes(random.Random(7).randrange(256) for _ in range(4096))
                ),
                "null": _writer(rel, b"null"),
                "list": _writer(rel, b"[]"),
                "bom": _writer(rel, b"\xef\xbb\xbf" + blob),
                "nul-bytes": _writer(rel, b"\0" * 100),
                "latin1": _writer(rel, "caf\xe9".encode("latin-1")),
            }

            def missing(where: Path, rel: str = rel) -> None:
                p = where / rel
                if p.is_dir():
                    shutil.rmtree(p)
                elif p.exists() or p.is_symlink():
                    p.unlink()

            def as_dir(where: Path, rel: str = rel) -> None:
                missing(where, rel)
                (where / rel).mkdir(parents=True)

            def dangling(where: Path, rel: str = rel) -> None:
                missing(where, rel)
                (where / rel).symlink_to(where / "nowhere")

            variants["missing"] = missing
            variants["directory"] = as_dir
            variants["dangling-link"] = dangling
            for other, other_rel in KIND_FILES.items():
                if other in (kind, "png") or kind in ("png",):
                    continue
                osrc = base / other_rel
                if osrc.is_file():
                    variants[f"kind-{other}"] = _writer(rel, osrc.read_bytes())
            for vname, setup in variants.items():
                if kind == "bag" and vname in ("null", "list", "bom", "latin1"):
                    continue
                yield Case(
                    "file",
                    f"{cmd.name}: {rel} {vname}",
                    cmd.argv,
                    dict(cmd.files),
                    setup,
                    cmd.outputs,
                )


# ---- field mutations of JSON inputs

BAD_VALUES: dict[str, Any] = {
    "missing": None,
    "string": "12.5",
    "nan": float("nan"),
    "inf": float("inf"),
    "-inf": float("-inf"),
    "huge": 1e308,
    "negative": -1,
    "zero": 0,
    "bigint": 10**30,
    "null": None,
    "bool": True,
    "emptylist": [],
}


def _leaf_paths(node: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """A path to every key, and to the first item of each list (and a short list's every)."""
    if prefix:
        yield prefix
    if isinstance(node, dict):
        for k, child in node.items():
            yield from _leaf_paths(child, (*prefix, k))
    elif isinstance(node, list) and node:
        for k in range(min(len(node), 1 if isinstance(node[0], (dict, list)) else 3)):
            yield from _leaf_paths(node[k], (*prefix, k))


def _mutate(doc: Any, path: tuple[Any, ...], how: str) -> str:
    doc = json.loads(json.dumps(doc))
    parent = doc
    for part in path[:-1]:
        parent = parent[part]
    if how == "missing":
        del parent[path[-1]]
    else:
        parent[path[-1]] = BAD_VALUES[how]
    return json.dumps(doc)  # NaN/Infinity as JS literals, as Python writes them


def field_cases(base: Path, per_kind: int | None = None, seed: int = 1) -> Iterator[Case]:
    rng = random.Random(seed)
    targets = [
        ("paper-scene", "paper.json", ["simulate", "paper.json", "--out", "out"], ("out",)),
        (
            "paper-servo",
            "paper.json",
            ["servo", "ptraj.csv", "--scene", "paper.json", "--out", "r.mcap"],
            ("r.mcap",),
        ),
        ("scene", "scene.json", ["simulate", "scene.json", "--out", "out"], ("out",)),
        (
            "features",
            "features.json",
            ["reconstruct", "features.json", "--out", "p.json"],
            ("p.json",),
        ),
        (
            "params",
            "params.json",
            ["plan", "params.json", "--points", "5", "--out", "t.csv"],
            ("t.csv",),
        ),
        (
            "params_refined",
            "params_refined.json",
            ["plan", "params.json", "--points", "5", "--out", "t.csv"],
            ("t.csv",),
        ),
        (
            "capture",
            "sim/capture.json",
            ["extract", "sim/capture.json", "--out", "f.json"],
            ("f.json",),
        ),
        (
            "spec",
            "spec.json",
            ["sweep", "spec.json", "--out", "sw", "--workers", "1", "--no-plots"],
            ("sw",),
        ),
        (
            "servo-scene",
            "scene.json",
            ["servo", "traj.csv", "--scene", "scene.json", "--out", "r.mcap"],
            ("r.mcap",),
        ),
    ]
    for kind, rel, argv, outputs in targets:
        src = base / (rel if kind not in ("params_refined",) else "params_refined.json")
        doc = json.loads(src.read_text())
        files = {rel: src.name if "/" not in rel else rel}
        if kind == "capture":
            files = {"sim": "sim"}
        if kind == "params_refined":
            files = {"params.json": "params_refined.json"}
            rel = "params.json"
        if kind == "servo-scene":
            files = {"scene.json": "scene.json", "traj.csv": "traj.csv"}
        if kind == "paper-servo":
            files = {"paper.json": "paper.json", "ptraj.csv": "ptraj.csv"}
        if kind == "spec":
            files = {"spec.json": "spec.json", "paper.json": "paper.json"}
        combos = [(p, how) for p in _leaf_paths(doc) for how in BAD_VALUES]
        if per_kind is not None and len(combos) > per_kind:
            combos = rng.sample(combos, per_kind)
        for path, how in combos:
            text = _mutate(doc, path, how)
            yield Case(
                "field",
                f"{kind}: {'.'.join(map(str, path))} {how}",
                argv,
                files,
                _writer(rel, text.encode()),
                outputs,
            )
    # ids: duplicates and mismatches
    feats = json.loads((base / "features.json").read_text())
    dup = json.loads(json.dumps(feats))
    pts = dup["images"]["initial"]["points"]
    pts[1]["id"] = pts[0]["id"]
    mism = json.loads(json.dumps(feats))
    mism["images"]["desired"]["points"][0]["id"] = 999
    fewer = json.loads(json.dumps(feats))
    del fewer["images"]["rotated"]["points"][0]
    same = json.loads(json.dumps(feats))
    for role in same["images"]:
        if role != "initial":
            same["images"][role] = same["images"]["initial"]
    for name, doc in [
        ("duplicate ids", dup),
        ("mismatched ids", mism),
        ("missing id", fewer),
        ("identical images", same),
    ]:
        yield Case(
            "field",
            f"features: {name}",
            ["reconstruct", "features.json", "--out", "p.json"],
            {"features.json": "features.json"},
            _writer("features.json", json.dumps(doc).encode()),
            ("p.json",),
            expect_fail=name != "missing id",
        )
    # trajectory CSV
    traj = (base / "traj.csv").read_text().splitlines()
    header, rows = traj[0], traj[1:]
    variants = {
        "cut last step": "\n".join([header, *rows[:-8]]),
        "step 0 only": "\n".join([header, *rows[:8]]),
        "nan cell": "\n".join(
            [header, rows[0].replace(rows[0].split(",")[3], "nan", 1), *rows[1:]]
        ),
        "inf cell": "\n".join(
            [header, rows[0].replace(rows[0].split(",")[3], "inf", 1), *rows[1:]]
        ),
        "huge cell": "\n".join(
            [header, rows[0].replace(rows[0].split(",")[3], "1e300", 1), *rows[1:]]
        ),
        "text cell": "\n".join(
            [header, rows[0].replace(rows[0].split(",")[3], "abc", 1), *rows[1:]]
        ),
        "duplicate row": "\n".join([header, rows[0], *rows]),
        "missing column": "\n".join(
            [",".join(header.split(",")[:4])] + [",".join(r.split(",")[:4]) for r in rows]
        ),
        "header only": header,
        "bom": "\ufeff" + "\n".join(traj),
        "crlf": "\r\n".join(traj),
        "semicolons": "\n".join(x.replace(",", ";") for x in traj),
        "short row": "\n".join([header, rows[0].rsplit(",", 1)[0], *rows[1:]]),
        "extra id": "\n".join([*traj, rows[-1].replace(rows[-1].split(",")[2], "77", 1)]),
        "negative step": "\n".join([header, "-1" + rows[0][1:], *rows[1:]]),
        "unsorted": "\n".join([header, *rows[::-1]]),
    }
    for name, text in variants.items():
        yield Case(
            "field",
            f"traj: {name}",
            ["servo", "traj.csv", "--scene", "scene.json", "--out", "r.mcap"],
            {"traj.csv": "traj.csv", "scene.json": "scene.json"},
            _writer("traj.csv", text.encode()),
            ("r.mcap",),
            expect_fail=name not in ("crlf", "unsorted", "bom"),
        )
        yield Case(
            "field",
            f"traj(figures): {name}",
            ["figures", "-t", "traj.csv", "--out", "figs"],
            {"traj.csv": "traj.csv"},
            _writer("traj.csv", text.encode()),
            ("figs",),
            expect_fail=name not in ("crlf", "unsorted", "bom", "step 0 only", "cut last step"),
        )


# ---- outputs


TREE_OUTPUTS = ("r.mcap", "b.bag")
"""Outputs that replace a whole path (a bag); the others are directories written into."""

PLACES: dict[str, str] = {}
"""Unwritable places made by ``mount_places`` (root): a read-only and a full file system."""

_COUNTER = [0]


def index_name(out: str) -> str:
    _COUNTER[0] += 1
    return f"{_COUNTER[0]}-{Path(out).name}"


def mount_places(work: Path) -> None:
    """A read-only tmpfs and an almost full one (4 KB free), when mounting is allowed."""
    for name, opts in (("ro", "ro,size=1m"), ("full", "size=256k")):
        place = work / f"mnt-{name}"
        place.mkdir(parents=True, exist_ok=True)
        if subprocess.run(["mountpoint", "-q", str(place)], check=False).returncode != 0:
            done = subprocess.run(
                ["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(place)],
                check=False,
                capture_output=True,
            )
            if done.returncode != 0:
                continue
        PLACES[name] = str(place)
    if "full" in PLACES:
        filler = Path(PLACES["full"]) / "filler"
        fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        try:
            with contextlib.suppress(OSError):
                while True:
                    os.write(fd, b"x" * 4096)
        finally:
            os.close(fd)
        # leave a little room, so that small writes pass and large ones fail mid-way
        os.truncate(filler, max(filler.stat().st_size - 4096, 0))


def unmount_places() -> None:
    for place in PLACES.values():
        subprocess.run(["umount", place], check=False, capture_output=True)


def output_cases(base: Path) -> Iterator[Case]:
    for cmd in commands():
        list(cmd.files)
        outs = [
            cmd.argv[i + 1] for i, a in enumerate(cmd.argv) if a in ("--out", "--bag", "--summary")
        ]
        for out in outs:

            def replace(argv: list[str], new: str, out: str = out) -> list[str]:
                return [new if a == out else a for a in argv]

            first_in = next(
                (a for a in cmd.argv if a in cmd.files or a.split("/")[0] in cmd.files), None
            )
            if first_in is not None:
                yield Case(
                    "output",
                    f"{cmd.name}: {out} = input {first_in}",
                    replace(cmd.argv, first_in),
                    dict(cmd.files),
                    None,
                    (),
                    expect_fail=True,
                )

                def mklink(where: Path, first_in: str = first_in) -> None:
                    (where / "alias").symlink_to(where / first_in)

                def mkhard(where: Path, first_in: str = first_in) -> None:
                    if (where / first_in).is_file():
                        os.link(where / first_in, where / "alias")
                    else:
                        (where / "alias").symlink_to(where / first_in)

                yield Case(
                    "output",
                    f"{cmd.name}: {out} = symlink to input",
                    replace(cmd.argv, "alias"),
                    dict(cmd.files),
                    mklink,
                    (),
                    expect_fail=True,
                )
                yield Case(
                    "output",
                    f"{cmd.name}: {out} = hard link to input",
                    replace(cmd.argv, "alias"),
                    dict(cmd.files),
                    mkhard,
                    (),
                    expect_fail=True,
                )
            yield Case(
                "output",
                f"{cmd.name}: {out} unwritable (/proc)",
                replace(cmd.argv, "/proc/vplan_nowhere/" + Path(out).name),
                dict(cmd.files),
                None,
                (),
                expect_fail=True,
            )
            yield Case(
                "output",
                f"{cmd.name}: {out} = /dev/stdout",
                replace(cmd.argv, "/dev/stdout"),
                dict(cmd.files),
                None,
                (),
                expect_fail=True,
            )
            if PLACES.get("ro"):
                yield Case(
                    "output",
                    f"{cmd.name}: {out} on a read-only file system",
                    replace(cmd.argv, f"{PLACES['ro']}/{Path(out).name}"),
                    dict(cmd.files),
                    None,
                    (),
                    expect_fail=True,
                )
            if PLACES.get("full"):
                yield Case(
                    "output",
                    f"{cmd.name}: {out} on a full file system",
                    replace(cmd.argv, f"{PLACES['full']}/{index_name(out)}"),
                    dict(cmd.files),
                    None,
                    (),
                )

            def immutable(where: Path) -> None:
                (where / "locked").mkdir()
                subprocess.run(["chattr", "+i", str(where / "locked")], check=False)

            yield Case(
                "output",
                f"{cmd.name}: {out} in an immutable directory",
                replace(cmd.argv, "locked/" + Path(out).name),
                dict(cmd.files),
                immutable,
                (),
                expect_fail=True,
            )

            def old_in_immutable(where: Path, out: str = out) -> None:
                (where / "locked").mkdir()
                p = where / "locked" / Path(out).name
                if "." in p.name and not p.name.endswith((".mcap", ".bag")):
                    p.write_text("earlier output\n")
                subprocess.run(["chattr", "+i", str(where / "locked")], check=False)

            yield Case(
                "output",
                f"{cmd.name}: {out} replacing a file in an immutable directory",
                replace(cmd.argv, "locked/" + Path(out).name),
                dict(cmd.files),
                old_in_immutable,
                (),
                expect_fail=True,
            )

            def parent_file(where: Path) -> None:
                (where / "afile").write_text("keep me\n")

            yield Case(
                "output",
                f"{cmd.name}: {out} under a file",
                replace(cmd.argv, "afile/" + out),
                dict(cmd.files),
                parent_file,
                (),
                expect_fail=True,
            )

            def nonempty(where: Path, out: str = out) -> None:
                (where / out).mkdir(parents=True, exist_ok=True)
                (where / out / "notes.txt").write_text("mine\n")

            yield Case(
                "output",
                f"{cmd.name}: {out} non-empty foreign dir",
                cmd.argv,
                dict(cmd.files),
                nonempty,
                cmd.outputs,
                expect_fail=out in TREE_OUTPUTS,
            )

            def fifo(where: Path, out: str = out) -> None:
                os.mkfifo(where / out)

            yield Case(
                "output", f"{cmd.name}: {out} is a FIFO", cmd.argv, dict(cmd.files), fifo, ()
            )

            def readonly_mount_like(where: Path, out: str = out) -> None:
                # An existing earlier output that must survive: a regular file of the user
                p = where / out
                if "." in Path(out).name and not out.endswith(".mcap"):
                    p.write_text("old output\n")

            yield Case(
                "output",
                f"{cmd.name}: {out} over an old file",
                cmd.argv,
                dict(cmd.files),
                readonly_mount_like,
                cmd.outputs,
            )
        if len(outs) >= 2:
            yield Case(
                "output",
                f"{cmd.name}: two outputs the same",
                [outs[0] if a == outs[1] else a for a in cmd.argv],
                dict(cmd.files),
                None,
                (),
                expect_fail=True,
            )


# ---- numeric options

NUMBERS = [
    "0",
    "-1",
    "1e300",
    "-1e300",
    "nan",
    "inf",
    "-inf",
    "abc",
    "1e-300",
    "99999999999999999999",
    "0.5",
    "",
]


PLAN_5 = ["plan", "params.json", "--points", "5", "--out", "t.csv"]  # a 5-point plan


def number_cases(base: Path) -> Iterator[Case]:
    for cmd in commands():
        for opt in cmd.numbers:
            for value in NUMBERS:
                argv = list(cmd.argv)
                if opt in argv:
                    i = argv.index(opt)
                    argv[i + 1] = value
                else:
                    argv += [opt, value]
                yield Case(
                    "number",
                    f"{cmd.name}: {opt} {value!r}",
                    argv,
                    dict(cmd.files),
                    None,
                    cmd.outputs,
                    ok_codes=(0, 1, 2, 3),
                    expect_fail=value
                    in ("nan", "inf", "-inf", "abc", "", "1e300", "-1e300", "99999999999999999999"),
                )
    extra = [
        (
            "plan: --keep-in-view 0x0",
            [*PLAN_5, "--keep-in-view", "0x0"],
        ),
        (
            "plan: --keep-in-view -5x10",
            [*PLAN_5, "--keep-in-view", "-5x10"],
        ),
        (
            "plan: --keep-in-view 1e9x1e9",
            [*PLAN_5, "--keep-in-view", "1e9x1e9"],
        ),
        (
            "plan: --keep-in-view 99999999x99999999",
            [*PLAN_5, "--keep-in-view", "99999999x99999999"],
        ),
        (
            "plan: --keep-in-view nanxnan",
            [*PLAN_5, "--keep-in-view", "nanxnan"],
        ),
        (
            "plan: --keep-in-view auto (no size)",
            [*PLAN_5, "--keep-in-view", "auto"],
        ),
        (
            "plan: --margin 1e6",
            [*PLAN_5, "--keep-in-view", "1280x1024", "--margin", "1e6"],
        ),
    ]
    for name, argv in extra:
        yield Case(
            "number",
            name,
            argv,
            {"params.json": "params.json"},
            None,
            ("t.csv", "t.plan.json"),
            ok_codes=(0, 1, 2),
        )
    frames = [
        "initial=-1",
        "initial=999999",
        "initial=@-5",
        "initial=@nan",
        "initial=@inf",
        "initial=@1e300",
        "initial=abc",
        "initial=",
        "=3",
        "bogus=0",
        "initial=99999999999999999999",
    ]
    for fr in frames:
        argv = [
            "capture",
            "cam.bag",
            "--topic",
            "/camera/image_raw",
            "--frame",
            fr,
            "--frame",
            "translated=1",
            "--frame",
            "rotated=2",
            "--frame",
            "desired=3",
            "--out",
            "cap",
        ]
        yield Case(
            "number",
            f"capture: --frame {fr}",
            argv,
            {"cam.bag": "cam.bag"},
            None,
            ("cap",),
            expect_fail=True,
        )
    for name, argv in [
        (
            "capture: no such topic",
            ["capture", "cam.bag", "--topic", "/nope", "--frame", "initial=0", "--out", "cap"],
        ),
        (
            "capture: wrong type topic",
            [
                "capture",
                "cam.bag",
                "--topic",
                "/camera/camera_info",
                "--frame",
                "initial=0",
                "--out",
                "cap",
            ],
        ),
        (
            "capture: duplicate role",
            [
                "capture",
                "cam.bag",
                "--topic",
                "/camera/image_raw",
                "--frame",
                "initial=0",
                "--frame",
                "initial=1",
                "--out",
                "cap",
            ],
        ),
        (
            "capture: --still empty",
            ["capture", "cam.bag", "--topic", "/camera/image_raw", "--still", "", "--out", "cap"],
        ),
        (
            "capture: --still bogus role",
            [
                "capture",
                "cam.bag",
                "--topic",
                "/camera/image_raw",
                "--still",
                "foo,bar",
                "--out",
                "cap",
            ],
        ),
        (
            "capture: --still and --frame",
            [
                "capture",
                "cam.bag",
                "--topic",
                "/camera/image_raw",
                "--still",
                "initial",
                "--frame",
                "initial=0",
                "--out",
                "cap",
            ],
        ),
        (
            "capture: ros2 dir",
            [
                "capture",
                "cam_ros2",
                "--topic",
                "/camera/image_raw/compressed",
                "--frame",
                "initial=0",
                "--frame",
                "translated=1",
                "--frame",
                "rotated=2",
                "--frame",
                "desired=3",
                "--out",
                "cap",
            ],
        ),
    ]:
        yield Case(
            "number",
            name,
            argv,
            {"cam.bag": "cam.bag", "cam_ros2": "cam_ros2"},
            None,
            ("cap",),
            expect_fail=name != "capture: ros2 dir",
        )
    for name, argv in [
        (
            "figures: --label count",
            ["figures", "run.mcap", "--label", "a", "--label", "b", "--out", "figs"],
        ),
        (
            "figures: two trajectories one run",
            ["figures", "run.mcap", "-t", "traj.csv", "-t", "traj.csv", "--out", "figs"],
        ),
        (
            "figures: paper run + workcell traj",
            ["figures", "prun.bag", "-t", "traj.csv", "--out", "figs"],
        ),
        ("figures: no input", ["figures", "--out", "figs"]),
        ("figures: --format gif", ["figures", "run.mcap", "--out", "figs", "--format", "gif"]),
        ("figures: same run twice", ["figures", "run.mcap", "run.mcap", "--out", "figs"]),
        (
            "servo: --out run.json",
            ["servo", "traj.csv", "--scene", "scene.json", "--out", "run.json"],
        ),
        (
            "servo: paper traj on workcell",
            ["servo", "ptraj.csv", "--scene", "scene.json", "--out", "r.mcap"],
        ),
        (
            "servo: pinv + damping",
            [
                "servo",
                "traj.csv",
                "--scene",
                "scene.json",
                "--out",
                "r.mcap",
                "--inverse",
                "pinv",
                "--damping",
                "5",
            ],
        ),
        (
            "servo: estimated opts without estimated",
            [
                "servo",
                "traj.csv",
                "--scene",
                "scene.json",
                "--out",
                "r.mcap",
                "--depth-error",
                "0.1",
            ],
        ),
        (
            "reconstruct: --distortion without --refine",
            ["reconstruct", "features.json", "--out", "p.json", "--distortion", "k1"],
        ),
        (
            "reconstruct: --center origin",
            ["reconstruct", "features.json", "--out", "p.json", "--center", "origin"],
        ),
        (
            "reconstruct: --center bogus",
            ["reconstruct", "features.json", "--out", "p.json", "--center", "bogus"],
        ),
        (
            "simulate: --bag-storage bogus",
            ["simulate", "scene.json", "--out", "out", "--bag", "b", "--bag-storage", "zip"],
        ),
        (
            "simulate: --hold without --fps",
            ["simulate", "scene.json", "--out", "out", "--hold", "2"],
        ),
        ("unknown command", ["frobnicate"]),
        ("unknown option", [*PLAN_5, "--bogus"]),
        ("missing --out", ["plan", "params.json", "--points", "5"]),
    ]:
        files = {
            "run.mcap": "run.mcap",
            "traj.csv": "traj.csv",
            "prun.bag": "prun.bag",
            "ptraj.csv": "ptraj.csv",
            "scene.json": "scene.json",
            "features.json": "features.json",
            "params.json": "params.json",
        }
        yield Case(
            "number",
            name,
            argv,
            files,
            None,
            ("figs", "r.mcap", "p.json", "out", "b", "t.csv"),
            ok_codes=(0, 1, 2, 3),
            expect_fail=name not in ("reconstruct: --center origin",),
        )


# ---- signals


def signal_cases(base: Path, per_command: int = 4, seed: int | None = None) -> Iterator[Case]:
    rng = random.Random(int(os.environ.get("VPLAN_OUTSIDE_SEED", "3")) if seed is None else seed)
    for cmd in commands():
        for k in range(per_command):
            sig = signal.SIGINT if k % 2 == 0 else signal.SIGTERM
            delay = rng.uniform(0.05, cmd.runtime_s)

            def old_outputs(where: Path, cmd: Command = cmd) -> None:
                # earlier outputs that must survive an interrupted run
                for out in cmd.outputs:
                    p = where / out
                    if "." in Path(out).name and not out.endswith((".mcap", ".bag")):
                        p.write_text("earlier output\n")

            yield Case(
                "signal",
                f"{cmd.name}: {sig.name} at {delay:.2f} s",
                cmd.argv,
                dict(cmd.files),
                old_outputs,
                cmd.outputs,
                signal_after=(sig, delay),
            )


CATEGORIES = {
    "file": file_cases,
    "field": field_cases,
    "output": output_cases,
    "number": number_cases,
    "signal": signal_cases,
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/vplan-outside"))
    parser.add_argument("--only", action="append", choices=sorted(CATEGORIES))
    parser.add_argument("--match", default="")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--per-kind", type=int, default=None, help="field mutations per file kind")
    args = parser.parse_args()
    base = args.work / "base"
    build_base(base)
    mount_places(args.work)
    cases: list[Case] = []
    for name in args.only or sorted(CATEGORIES):
        found = list(
            field_cases(base, args.per_kind) if name == "field" else CATEGORIES[name](base)
        )
        cases += [c for c in found if args.match in c.name]
    runs = args.work / "runs"
    try:
        with ThreadPoolExecutor(args.jobs) as pool:
            outcomes = list(
                pool.map(lambda ic: run_case(ic[1], base, runs, ic[0]), enumerate(cases))
            )
    finally:
        unmount_places()
    tried: Counter[str] = Counter()
    failed: Counter[str] = Counter()
    for o in outcomes:
        tried[o.case.category] += 1
        if o.problems:
            failed[o.case.category] += 1
    print("| category | tried | failed |")
    print("|---|---|---|")
    for cat in sorted(tried):
        print(f"| {cat} | {tried[cat]} | {failed[cat]} |")
    print(f"| all | {sum(tried.values())} | {sum(failed.values())} |")
    slow = sorted(outcomes, key=lambda o: -o.seconds)[:3]
    print("slowest:", ", ".join(f"{o.case.name} {o.seconds:.1f} s" for o in slow))
    for i, o in enumerate(outcomes):
        if o.problems:
            last = o.stderr.strip().splitlines()[-1:] if o.stderr.strip() else []
            print(f"\nFAIL [{o.case.category}] {o.case.name}  (runs/{i:04d}-{o.case.category})")
            print("  $ vplan " + " ".join(o.case.argv))
            print(f"  exit {o.code}; " + "; ".join(o.problems))
            if last:
                print("  stderr: " + last[0][:300])
    return 1 if any(o.problems for o in outcomes) else 0


if __name__ == "__main__":
    sys.exit(main())
