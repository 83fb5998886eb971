"""Regenerate data/scenes/workcell_edge.json: the workcell with a desired pose near the image edge.

The robot, fixture, camera and learning motions are those of workcell.json; only the
desired pose changes, and the tags are left out (features only: ``vplan simulate`` writes
exact projections). The desired motion is the first of a fixed, seeded list of draws
(large rotations, the fixture ending near the image edge) for which:

- the desired pose is reachable (analytic IK within the joint limits);
- every feature is at least 30 px inside the 1280x1024 image at both ends;
- the default plan (centroid, synchronous, 60 points) leaves the image by more than 15 px;
- ``plan --keep-in-view 1280x1024 --margin 20`` finds a rigid plan inside.

It is the scenario of issue 12: the servo follows the kept-in-view plan and every feature
stays in view (tests/cli/test_keep_in_view_cli.py, benchmarks/bench_inview.py).

Run: .venv/bin/python data/scenes/make_workcell_edge_scene.py
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from vplan_cli.core.geometry import invert, transform
from vplan_cli.core.kinematics import puma560_model
from vplan_cli.core.planning import plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import reconstruct
from vplan_cli.core.rendering import robot_through_poses
from vplan_cli.core.simulation import as_point_maps, learning_poses, simulate_images
from vplan_cli.core.visibility import ImageRectangle, plan_reconstruction_in_view
from vplan_cli.errors import VplanError
from vplan_cli.io.scene import Scene, learning_motions

HERE = Path(__file__).resolve().parent
WIDTH, HEIGHT = 1280, 1024
END_MARGIN_PX = 30.0
PLAN_MARGIN_PX = 20.0
DEFAULT_OUT_PX = 15.0

base = json.loads((HERE / "workcell.json").read_text())
base.pop("markers")
base.pop("imaging")
scene0 = Scene.model_validate(base)
K = np.asarray(scene0.camera.K)
bTc = scene0.camera.pose.matrix()
model = scene0.model_points()
assert scene0.robot is not None
limits = scene0.robot.limits()


def inside(uv: np.ndarray, margin: float) -> bool:
    return bool(
        np.all(uv[..., 0] >= margin)
        and np.all(uv[..., 0] <= WIDTH - 1 - margin)
        and np.all(uv[..., 1] >= margin)
        and np.all(uv[..., 1] <= HEIGHT - 1 - margin)
    )


def pose(T: np.ndarray) -> dict[str, list[float] | list[list[float]]]:
    return {"translation": T[:3, 3].tolist(), "rotation": T[:3, :3].tolist()}


puma = puma560_model()
q_base = np.asarray(scene0.robot.q_initial)
centroid = model.mean(axis=0)
rng = np.random.default_rng(12)
for draw in range(20000):  # noqa: B007 (the draw is reported)
    # the initial pose: the workcell's, with the first three joints moved so that the
    # fixture starts near an edge of the image (the initial pose and q_initial change too)
    q0 = q_base + np.r_[rng.uniform(-0.35, 0.35, 3), 0.0, 0.0, 0.0]
    bT0 = np.asarray(puma.fkine(q0).A)
    cT0 = invert(bTc) @ bT0
    c0 = cT0[:3, :3] @ centroid + cT0[:3, 3]
    u0, v0 = (K @ c0)[:2] / c0[2]
    insets = np.array([u0, WIDTH - 1 - u0, v0, HEIGHT - 1 - v0])
    edge = int(np.argmin(insets))
    if not 120 < insets[edge] < 400:
        continue
    # the desired pose: 300-700 px along the same edge, turned by 80-160 deg
    step = rng.choice([-1.0, 1.0]) * rng.uniform(300, 700)
    if edge < 2:
        u1, v1 = u0 + rng.uniform(-40, 40), v0 + step
    else:
        u1, v1 = u0 + step, v0 + rng.uniform(-40, 40)
    depth = c0[2] + rng.uniform(-0.1, 0.1)
    axis = rng.normal(size=3)
    turn = Rotation.from_rotvec(np.radians(rng.uniform(80, 160)) * axis / np.linalg.norm(axis))
    R1 = cT0[:3, :3] @ turn.as_matrix()
    p1 = depth * np.linalg.solve(K, [u1, v1, 1.0])
    bT1 = bTc @ transform(R1, p1 - R1 @ centroid)
    poses = learning_poses(bT0, bT1, learning_motions(scene0))
    cT = {r: invert(bTc) @ T for r, T in poses.items()}
    if any(np.any((model @ T[:3, :3].T + T[:3, 3])[:, 2] < 0.3) for T in cT.values()):
        continue
    images = simulate_images(K, bTc, poses, model)
    if not (inside(images["initial"], END_MARGIN_PX) and inside(images["desired"], END_MARGIN_PX)):
        continue
    try:
        rec = reconstruct(as_point_maps(scene0.feature_ids(), images), "centroid")
        sigmas = sigmas_for(60)
        default = plan_reconstruction(rec, sigmas)
        if inside(default[..., :2], -DEFAULT_OUT_PX):
            continue
        kept = plan_reconstruction_in_view(
            rec, sigmas, ImageRectangle(WIDTH, HEIGHT, PLAN_MARGIN_PX)
        )
        robot_through_poses(q0, poses, limits)
    except VplanError:
        continue
    break
else:
    msg = "no draw satisfied the conditions"
    raise SystemExit(msg)

scene = dict(base)
scene["name"] = "workcell_edge"
vis = kept.default_visibility
scene["description"] = (
    "The workcell of workcell.json (same PUMA560, fixture points, camera and learning motions; "
    "no tags: features only) with a desired pose whose default plan leaves the 1280x1024 image "
    "while a kept-in-view plan exists (issue 12). Generated by make_workcell_edge_scene.py "
    f"(draw {draw}): the default plan reaches {vis.worst_margin_px:.0f} px from the edge "
    f"(feature {int(scene0.feature_ids()[vis.feature])}, step {vis.step}); the kept-in-view "
    f"plan is {kept.choice.timing.name}, worst margin {kept.visibility.worst_margin_px:.0f} px."
)
scene["desired_pose"] = pose(bT1)
scene["initial_pose"] = pose(bT0)
scene["robot"] = {**base["robot"], "q_initial": q0.tolist()}
Scene.model_validate(scene)
out = HERE / "workcell_edge.json"
out.write_text(json.dumps(scene, indent=2) + "\n")
print(f"draw {draw}: {scene['description']}")
print(f"wrote {out}")
