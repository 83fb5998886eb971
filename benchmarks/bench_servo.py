"""Time per servo iteration on the paper scene (60 planned points), and where it goes.

Prints, best and median of several repeats (this machine is shared: the best is the
figure that measures the code, the median what a run sees):

- the whole loop of ``vplan_cli.core.servo.servo`` per iteration (FK, projection,
  vectorised Jacobian of eq. 35-44, damped least squares, bookkeeping);
- its parts: roboticstoolbox's ``ETS.eval``/``ETS.jacob0`` against the C facades the
  loop calls, the vectorised Jacobian against the literal product of eq. (40)-(44);
- the same iteration written as a plain per-point Python loop over the same C-backed
  kinematics (the public ``ETS.eval``/``ETS.jacob0``, ``J_img,u/v`` and ``J_cst`` per point).

Run: .venv/bin/python benchmarks/bench_servo.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import timeit
from collections.abc import Callable
from pathlib import Path

import numpy as np

from vplan_cli import pipeline
from vplan_cli.core.geometry import invert, skew
from vplan_cli.core.jacobian import FeatureJacobian, feature_jacobian_literal
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene

SCENE_PATH = Path(__file__).resolve().parents[1] / "data" / "scenes" / "paper.json"


def per_point_iteration(
    ets: object,
    K: np.ndarray,
    cTb: np.ndarray,
    P: np.ndarray,
    q: np.ndarray,
    ref: np.ndarray,
    mu: float,
) -> np.ndarray:
    """One servo step, point by point, as eq. (35)-(45) read (with k2 in the v rows)."""
    T = ets.eval(q)  # type: ignore[attr-defined]
    J0 = ets.jacob0(q)  # type: ignore[attr-defined]
    K_inv = np.linalg.inv(K)
    R, t = cTb[:3, :3], cTb[:3, 3]
    J_cst = np.zeros((6, 6))
    J_cst[:3, :3], J_cst[:3, 3:], J_cst[3:, 3:] = R, skew(t) @ R, R
    S = np.eye(6)
    S[:3, 3:] = skew(T[:3, 3])
    M = J_cst @ S @ J0
    rows, f = [], []
    for X in P:
        cX = cTb[:3, :3] @ (T[:3, :3] @ X + T[:3, 3]) + cTb[:3, 3]
        w = K @ cX
        z = w[2]
        u, v = w[0] / z, w[1] / z
        m = K_inv @ np.array([u, v, 1.0])
        for value, k in ((u, K[0]), (v, K[1])):
            a = k - value * K[2]
            J_img = np.concatenate([a / z, -a @ skew(m)])
            rows.append(J_img @ M)
        f += [u, v]
    J = np.array(rows)
    e = np.array(f) - ref
    return q - 0.2 * np.linalg.solve(J.T @ J + mu**2 * np.eye(6), J.T @ e)


def best_median(fn: Callable[[], object], number: int, repeats: int) -> tuple[float, float]:
    times = [t / number * 1e6 for t in timeit.repeat(fn, number=number, repeat=repeats)]
    return min(times), statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()

    scene = read_model(SCENE_PATH, Scene)
    trajectory = pipeline.plan(pipeline.reconstruct(pipeline.simulate(scene).features), 60)
    setup = pipeline.servo_setup(trajectory, scene)
    plant, q0, uv = setup.plant, setup.q0, trajectory.uv
    robot, K, P = plant.robot, plant.K, plant.model_points
    cTb = invert(plant.bTc)

    per_iter = []
    for _ in range(args.repeats):
        run = pipeline.servo(trajectory, scene).run  # wall_time_s: the loop alone
        per_iter.append(run.wall_time_s / run.iterations * 1e6)
    print(f"servo loop, 60 points, {run.iterations} iterations ({run.stop_reason}):")
    print(
        f"  {min(per_iter):7.1f} us/iteration best, {statistics.median(per_iter):7.1f} median of {args.repeats}"
    )

    q = q0 + 0.3
    T = robot.fkine(q)
    J0 = robot.jacob0(q)
    uv_now, z = plant.project(q)
    fast = FeatureJacobian(K, cTb)
    p1z = np.column_stack([uv_now, np.ones(len(z)), 1.0 / z])
    ref = uv[1].ravel()
    parts = {
        "ETS.eval (public)": lambda: robot.ets.eval(q),
        "ETS.jacob0 (public)": lambda: robot.ets.jacob0(q),
        "fkine (C facade, used)": lambda: robot.fkine(q),
        "jacob0 (C facade, used)": lambda: robot.jacob0(q),
        "FeatureJacobian(uv, z, ...) (vectorised)": lambda: fast(uv_now, z, J0, T),
        "FeatureJacobian.evaluate (as the loop calls it)": lambda: fast.evaluate(p1z, J0, T),
        "eq. (40)-(44) literal products": lambda: feature_jacobian_literal(
            K, cTb, uv_now, z, J0, T[:3, 3]
        ),
        "per-point Python loop, one iteration": lambda: per_point_iteration(
            robot.ets, K, cTb, P, q, ref, 0.5
        ),
    }
    print("parts (us per call, best / median):")
    for name, fn in parts.items():
        b, m = best_median(fn, 2000, args.repeats)
        print(f"  {b:7.1f} / {m:7.1f}  {name}")


if __name__ == "__main__":
    main()
