"""Learning images from a continuous recording: still segments found, features averaged.

The goal of issue 8: a 10 Hz 1280x1024 mono8 recording of 4 cm tags at about 1.3 m with 3
grey levels of noise per frame, holds of 1.2 s and smooth 1.0 s motions in between; all
four still segments found and the features within 0.02 px RMS of the exact projections
(one frame alone: about 0.04 px). The workcell scene is used with 4 cm tags and its focal
length scaled by 0.95/1.3 (its tags are 0.95 m away): they image as 4 cm tags at 1.3 m
with f = 1450 px do (about 45 px wide).

Runs ``vplan simulate --bag --fps 10 --hold 1.2 --move 1.0``, ``vplan capture --still``
and ``vplan extract`` in a temporary directory and prints the RMS error per role, against
the single-frame extraction of the same scene.

Run: .venv/bin/python benchmarks/bench_recording.py [--fps F] [--hold S] [--move S]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
ROLES = "initial,translated,rotated,desired"


def vplan(*args: object) -> str:
    """Run one vplan command; its stdout."""
    cmd = [sys.executable, "-m", "vplan_cli", *map(str, args)]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        msg = f"vplan {' '.join(map(str, args))}: {done.stderr.strip()}"
        raise SystemExit(msg)
    return done.stdout


def rms(features: Path, truth: Path) -> dict[str, float]:
    """RMS pixel error per role against the exact projections."""
    got = json.loads(features.read_text())["images"]
    exact = json.loads(truth.read_text())["images"]
    out = {}
    for role, img in got.items():
        ref = {p["id"]: (p["u"], p["v"]) for p in exact[role]["points"]}
        e = np.array([np.subtract((p["u"], p["v"]), ref[p["id"]]) for p in img["points"]])
        out[role] = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fps", type=float, default=10.0)
    parser.add_argument("--hold", type=float, default=1.2)
    parser.add_argument("--move", type=float, default=1.0)
    parser.add_argument("--noise", type=float, default=3.0, help="grey levels per frame")
    args = parser.parse_args()
    scene = json.loads((REPO / "data" / "scenes" / "workcell.json").read_text())
    scale = 0.95 / 1.3
    K = scene["camera"]["K"]
    scene["camera"]["K"] = [
        [K[0][0] * scale, K[0][1] * scale, K[0][2]],
        [0, K[1][1] * scale, K[1][2]],
        [0, 0, 1],
    ]
    scene["markers"]["size_m"] = 0.04
    scene["imaging"]["noise_grey"] = args.noise
    scene["learning"].pop("rotation2", None)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "scene.json").write_text(json.dumps(scene))
        t0 = time.perf_counter()
        vplan("simulate", root / "scene.json", "--out", root / "sim", "--bag", root / "rec.bag",
              "--fps", args.fps, "--hold", args.hold, "--move", args.move)  # fmt: skip
        t1 = time.perf_counter()
        out = vplan("capture", root / "rec.bag", "--topic", "/camera/image_raw", "--camera-info",
                    "/camera/camera_info", "--still", ROLES, "--out", root / "cap")  # fmt: skip
        t2 = time.perf_counter()
        vplan("extract", root / "cap" / "capture.json", "--out", root / "stills.json")
        t3 = time.perf_counter()
        vplan("extract", root / "sim" / "capture.json", "--out", root / "single.json")
        truth = root / "sim" / "features.json"
        many, one = rms(root / "stills.json", truth), rms(root / "single.json", truth)
        frames = {r: json.loads((root / "stills.json").read_text())["images"][r]["frames"]
                  for r in many}  # fmt: skip
    print(
        f"recording {args.fps:g} Hz, holds {args.hold:g} s, moves {args.move:g} s, "
        f"noise {args.noise:g} grey: simulate {t1 - t0:.0f} s, capture {t2 - t1:.0f} s, "
        f"extract {t3 - t2:.0f} s (wall, machine under load)"
    )
    print(out.strip())
    print(f"{'role':>10} | frames | segment RMS px | one frame RMS px")
    for role in many:
        print(f"{role:>10} | {frames[role]:6d} | {many[role]:14.4f} | {one[role]:16.4f}")
    all_many = np.sqrt(np.mean(np.square(list(many.values()))))
    all_one = np.sqrt(np.mean(np.square(list(one.values()))))
    print(f"{'all':>10} |        | {all_many:14.4f} | {all_one:16.4f}")


if __name__ == "__main__":
    main()
