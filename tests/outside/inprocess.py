"""Every field mutation of the harness, run in one interpreter (``vplan_cli.cli.main.main``).

``python -m tests.outside.inprocess --work DIR [--kind features] [--limit N]``: the same
cases as ``harness.py --only field``, without a process start per case (about 20 times
faster), for the stages that take well under a second; judged the same way.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import random
import shutil
import sys
from collections import Counter
from pathlib import Path

from tests.outside.harness import Case, build_base, field_cases, judge, snapshot, stage_case
from vplan_cli.cli.main import main as vplan


def main() -> int:
    """Run the cases and print the failures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/vplan-outside"))
    parser.add_argument("--kind", action="append", default=None)
    parser.add_argument("--limit", type=int, default=None, help="cases per kind (sampled)")
    args = parser.parse_args()
    base = args.work / "base"
    build_base(base)
    by_kind: dict[str, list[Case]] = {}
    for case in field_cases(base):
        by_kind.setdefault(case.name.split(":")[0], []).append(case)
    kinds = args.kind or ["features", "params", "params_refined"]
    rng = random.Random(5)
    tried: Counter[str] = Counter()
    failed: Counter[str] = Counter()
    where = args.work / "inprocess"
    home = Path.cwd()
    for kind in kinds:
        cases = by_kind[kind]
        if args.limit is not None and len(cases) > args.limit:
            cases = rng.sample(cases, args.limit)
        for case in cases:
            if where.exists():
                shutil.rmtree(where)
            stage_case(case, base, where)
            before = snapshot(where)
            err = io.StringIO()
            os.chdir(where)
            try:
                with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                    try:
                        vplan(case.argv)
                        code = 0
                    except SystemExit as leave:
                        code = leave.code if isinstance(leave.code, int) else 1
            finally:
                os.chdir(home)
            problems = judge(case, code, err.getvalue(), before, snapshot(where))
            tried[kind] += 1
            if problems:
                failed[kind] += 1
                last = err.getvalue().strip().splitlines()[-1:] or [""]
                print(f"FAIL {case.name}: exit {code}; {'; '.join(problems)}; {last[0][:240]}")
    for kind in kinds:
        print(f"| {kind} | {tried[kind]} | {failed[kind]} |")
    return 1 if sum(failed.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
