"""Reference tag centres of the photographs here, from the AprilTag 3 C library.

Runs pupil-apriltags (Python bindings of AprilTag 3, a dev dependency) on every image of
this folder: family tag36h11, no decimation, edge refinement on, default decode sharpening.
AprilTag puts pixel centres at ``i + 0.5``; vplan (like OpenCV) at ``i``, so 0.5 px is taken
off every coordinate. Writes ``reference.json`` beside this script.

Run: .venv/bin/python tests/data/apriltag_photos/make_reference.py
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from pupil_apriltags import Detector

HERE = Path(__file__).resolve().parent
APRILTAG_TO_OPENCV = -0.5
"""AprilTag's pixel (i + 0.5) is OpenCV's pixel i."""


def main() -> None:
    detector = Detector(
        families="tag36h11",
        nthreads=1,
        quad_decimate=1.0,
        refine_edges=True,
        decode_sharpening=0.25,
    )
    reference: dict[str, list[dict[str, object]]] = {}
    for path in sorted([*HERE.glob("*.png"), *HERE.glob("*.jpg")]):
        grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        tags = []
        for det in detector.detect(grey):
            corners = np.asarray(det.corners, dtype=float) + APRILTAG_TO_OPENCV
            centre = np.asarray(det.center, dtype=float) + APRILTAG_TO_OPENCV
            width = float(np.mean(np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)))
            tags.append(
                {
                    "id": int(det.tag_id),
                    "centre": [round(float(x), 4) for x in centre],
                    "corners": [[round(float(x), 4) for x in c] for c in corners],
                    "width_px": round(width, 1),
                    "hamming": int(det.hamming),
                    "decision_margin": round(float(det.decision_margin), 1),
                }
            )
        reference[path.name] = tags
    (HERE / "reference.json").write_text(json.dumps(reference, indent=1) + "\n")
    print(f"wrote {HERE / 'reference.json'}: {sum(map(len, reference.values()))} tags")


if __name__ == "__main__":
    main()
