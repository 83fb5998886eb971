"""Regenerate data/scenes/workcell_lens.json: the workcell seen through a barrel lens.

Everything is workcell.json's; the camera gains a plumb_bob lens, D = [-0.25, 0.03, 0, 0, 0]
(a webcam-like barrel distortion: the tags' images bend by up to ~20 px). ``vplan simulate``
renders the tags through it and records it (capture.json, the bag's CameraInfo, the
features file's camera), so ``make demo-lens`` runs capture -> extract -> reconstruct ->
plan -> servo with the lens known, and again with it estimated (``--omit-lens``,
``reconstruct --refine --distortion k1k2``).

Run: .venv/bin/python data/scenes/make_workcell_lens_scene.py
"""

from __future__ import annotations

import json
from pathlib import Path

HERE = Path(__file__).resolve().parent
D = [-0.25, 0.03, 0.0, 0.0, 0.0]


def main() -> None:
    scene = json.loads((HERE / "workcell.json").read_text())
    scene["name"] = "workcell_lens"
    scene["description"] = (
        "workcell.json seen through a plumb_bob barrel lens (data/scenes/make_workcell_lens_scene.py)"
    )
    scene["camera"]["distortion_model"] = "plumb_bob"
    scene["camera"]["D"] = D
    out = HERE / "workcell_lens.json"
    out.write_text(json.dumps(scene, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
