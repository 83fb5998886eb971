"""Regenerate data/scenes/paper.json from the numbers of the paper's section 4.

Run: .venv/bin/python data/scenes/make_paper_scene.py
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from vplan_cli.core.geometry import orthonormalise
from vplan_cli.core.kinematics import puma560_model

puma = puma560_model(remove_pedestal=True)  # docs/pitfalls.md: the paper's model has no pedestal
bT0 = np.asarray(puma.fkine(puma.qr).A)

bT1_printed = np.array(
    [
        [-0.1194, -0.4845, -0.8666, 0.3936],
        [0.3010, 0.8141, -0.4966, -0.7112],
        [0.9461, -0.3201, 0.0486, 0.0568],
        [0, 0, 0, 1],
    ]
)
bT1 = bT1_printed.copy()
bT1[:3, :3] = orthonormalise(bT1_printed[:3, :3])

bRc = Rotation.from_euler("ZYX", [2 * math.pi / 5, 2 * math.pi / 3, 2 * math.pi / 3]).as_matrix()
btc = [-0.2056, 1.1440, -2.3236]
chi = 0.08
cube = [
    [chi, 0, 0],
    [chi, chi, 0],
    [chi, chi, chi],
    [0, chi, chi],
    [0, chi, 0],
    [0, 0, 0],
    [0, 0, chi],
    [chi, 0, chi],
]


def pose(T: np.ndarray) -> dict[str, list[float] | list[list[float]]]:
    return {"translation": T[:3, 3].tolist(), "rotation": T[:3, :3].tolist()}


scene = {
    "name": "paper",
    "description": (
        "Liang, Huang, Wang (2013) section 4: PUMA560 from its ready pose qr to bT1 (orthonormalised "
        "by SVD: the printed matrix has det 0.99995), camera K with skew 100, bRc = Rz(2pi/5) "
        "Ry(2pi/3) Rx(2pi/3), features the 8 vertices of a 0.08 m cube in the paper's order "
        "(ids 1..8). The features project to negative pixel coordinates and span ~35 px: an "
        "analytic scene, not renderable."
    ),
    "camera": {
        "K": [[800, 100, 200], [0, 800, 200], [0, 0, 1]],
        "pose": {"translation": btc, "rotation": bRc.tolist()},
    },
    "features": [{"id": i + 1, "position": p} for i, p in enumerate(cube)],
    "initial_pose": pose(bT0),
    "desired_pose": pose(bT1),
    "learning": {
        "translation": [0.1, 0.1, 0.1],
        "rotation": {"axis": [0, 0, 1], "angle_deg": 30},
        "rotation2": {"axis": [1, 0, 0], "angle_deg": 30},
        "notes": (
            "The paper does not give its learning motions. Chosen here: a 17 cm translation "
            "(0.1, 0.1, 0.1) m and 30 deg rotations about the end-effector z and x axes, all in "
            "the initial end-effector frame. Larger motions make every estimator less sensitive "
            "to pixel noise; noise-free, any non-degenerate choice gives the same plan."
        ),
    },
    "robot": {"model": "puma560", "remove_pedestal": True, "q_initial": puma.qr.tolist()},
}
out = Path(__file__).with_name("paper.json")
out.write_text(json.dumps(scene, indent=2) + "\n")
print(f"wrote {out}")
