"""One case of a sweep, run in a Dask worker: simulate, reconstruct, plan (and servo).

Each case is deterministic from its values: the learning images are the scene's exact
projections plus the noise that ``vplan simulate --noise --seed`` draws. A case never
raises: whatever goes wrong becomes its ``status`` and ``reason``. Only servo cases load
the robot (roboticstoolbox); nothing here imports OpenCV or matplotlib.
"""

from __future__ import annotations

import math
import time
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from vplan_cli.core.simulation import LearningMotions
from vplan_cli.errors import InputError, VplanError
from vplan_cli.sweep.spec import Case, EstimatedJacobian

if TYPE_CHECKING:
    from vplan_cli.core.kinematics import Manipulator
    from vplan_cli.core.reconstruction import ProjectiveReconstruction
    from vplan_cli.io.scene import Scene

Outcome = dict[str, object]
"""The measured columns of one case (see ``store.SweepRow``), by name."""


def case_motions(scene: Scene, case: Case) -> LearningMotions:
    """The scene's learning motions, rescaled by the case's learning axes."""
    from vplan_cli.io.scene import learning_motions

    motions = learning_motions(scene)
    translation, rotation, rotation2 = motions.translation, motions.rotation, motions.rotation2
    if case.learning_translation_m is not None:
        norm = float(np.linalg.norm(translation))
        if norm < 1e-12:
            msg = "learning.translation is zero: learning_translation_m has no direction to scale"
            raise InputError(msg)
        translation = translation / norm * case.learning_translation_m
    if case.learning_rotation_deg is not None:
        angle = math.radians(case.learning_rotation_deg)
        rotation = rotation / np.linalg.norm(rotation) * angle
        if rotation2 is not None:
            rotation2 = rotation2 / np.linalg.norm(rotation2) * angle
    return LearningMotions(translation=translation, rotation=rotation, rotation2=rotation2)


def simulate_case(scene: Scene, case: Case) -> dict[str, dict[int, tuple[float, float]]]:
    """The case's learning images, per role: id -> (u, v) (as ``vplan simulate`` draws them)."""
    from vplan_cli.core.simulation import as_point_maps, learning_poses, simulate_images

    K = np.asarray(scene.camera.K, dtype=float)
    poses = learning_poses(
        scene.initial_pose.matrix(), scene.desired_pose.matrix(), case_motions(scene, case)
    )
    uv = simulate_images(
        K,
        scene.camera.pose.matrix(),
        poses,
        scene.model_points(),
        case.noise_px,
        np.random.default_rng(case.seed),
    )
    return as_point_maps(scene.feature_ids(), uv)


def model_in_id_order(scene: Scene, ids: np.ndarray) -> np.ndarray:
    """(N, 3) the scene's feature points in the order of ``ids``."""
    by_id = {f.id: f.position for f in scene.features}
    return np.array([by_id[int(i)] for i in ids], dtype=float)


def run_case(scene: Scene, case: Case) -> Outcome:
    """Run one case; every failure is returned as ``status`` and ``reason``, never raised."""
    start = time.perf_counter()
    out: Outcome = {}
    stage = "simulate"
    try:
        images = simulate_case(scene, case)
        stage = "reconstruct"
        rec = _reconstruct(images, case, out)
        stage = "plan"
        _plan(scene, rec, case, out)
        out["status"], out["reason"] = "ok", ""
    except InputError as err:
        out["status"], out["reason"] = "refused", f"{stage}: {_one_line(str(err))}"
    except VplanError as err:
        out["status"], out["reason"] = "failed", f"{stage}: {_one_line(str(err))}"
    except Exception as err:  # a case never crashes the sweep: the bug is its reason
        text = _one_line(f"{type(err).__name__}: {err}")
        out["status"], out["reason"] = "failed", f"{stage}: internal error ({text})"
    out["case_time_s"] = time.perf_counter() - start
    return out


def run_chunk(scenes: list[Scene], cases: list[Case]) -> list[tuple[int, Outcome]]:
    """The Dask task: a chunk of cases (one task per chunk keeps the scheduler's load low)."""
    return [(case.index, run_case(scenes[case.scene], case)) for case in cases]


def _reconstruct(
    images: dict[str, dict[int, tuple[float, float]]], case: Case, out: Outcome
) -> ProjectiveReconstruction:
    from vplan_cli.core.reconstruction import reconstruct

    rec = reconstruct(images, case.center)
    out["rotation_angle_deg"] = math.degrees(rec.rotation_angle_rad)
    if case.refine:
        from vplan_cli.core.refinement import refine_reconstruction, usable_images

        start = time.perf_counter()
        try:
            rec, report = refine_reconstruction(rec.ids, usable_images(images, rec.ids), rec)
        finally:
            out["refinement_time_s"] = time.perf_counter() - start
        out["refinement_rms_px"] = report.final_rms_px
    return rec


def _plan(scene: Scene, rec: ProjectiveReconstruction, case: Case, out: Outcome) -> None:
    from vplan_cli.core.planning import plan_reconstruction, sigmas_for
    from vplan_cli.core.rigidity import distance_from_rigid_motion

    planned = plan_reconstruction(rec, sigmas_for(case.points))
    K = np.asarray(scene.camera.K, dtype=float)
    worst, rms = distance_from_rigid_motion(K, model_in_id_order(scene, rec.ids), planned[..., :2])
    out["plan_error_max_px"], out["plan_error_rms_px"] = worst, rms
    if case.servo:
        out.update(_servo(scene, case, rec.ids, planned))


@lru_cache(maxsize=4)
def _robot(model: str, remove_pedestal: bool) -> Manipulator:
    """One manipulator per worker process (building it imports roboticstoolbox)."""
    from vplan_cli.core.kinematics import manipulator

    return manipulator(model, remove_pedestal)


def _servo(scene: Scene, case: Case, ids: np.ndarray, planned: np.ndarray) -> Outcome:
    """Servo the scene's robot along the plan (eq. 45, or eq. 46 with the case's errors)."""
    from vplan_cli.core.geometry import invert, rotation_angle
    from vplan_cli.core.jacobian import perturbed_intrinsics, perturbed_pose
    from vplan_cli.core.servo import Estimate, Plant, ServoSettings, servo

    if scene.robot is None:
        raise InputError("the scene has no robot: servo cases need robot.model and q_initial")
    robot = _robot(scene.robot.model, scene.robot.remove_pedestal)
    K = np.asarray(scene.camera.K, dtype=float)
    bTc = scene.camera.pose.matrix()
    plant = Plant(robot=robot, K=K, bTc=bTc, model_points=model_in_id_order(scene, ids))
    q0 = np.asarray(scene.robot.q_initial, dtype=float)
    estimate = None
    jac = case.jacobian
    if isinstance(jac, EstimatedJacobian):
        bTc_hat = perturbed_pose(
            bTc, math.radians(jac.camera_rotation_error_deg), jac.camera_translation_error_m
        )
        factor = 1.0 + jac.depth_error
        ref_depths = None
        if jac.depth != "true":
            scale = float((invert(bTc_hat) @ robot.fkine(q0))[2, 3])
            if not scale > 0:
                msg = "the estimated camera sees the end-effector behind it"
                raise InputError(msg)
            depths = planned[..., 2] if jac.depth == "planned" else np.ones(planned.shape[:2])
            ref_depths = depths * (scale * factor)
        estimate = Estimate(
            K=perturbed_intrinsics(K, jac.intrinsics_error),
            bTc=bTc_hat,
            reference_depths=ref_depths,
            depth_factor=factor,
        )
    run = servo(plant, q0, planned[..., :2], ServoSettings(), estimate)
    limits = scene.robot.limits()
    qmin, qmax = run.q.min(axis=0), run.q.max(axis=0)
    bT1, T_end = scene.desired_pose.matrix(), run.poses[-1]
    return {
        "converged": run.converged,
        "stop_reason": run.stop_reason,
        "iterations": run.iterations,
        "final_feature_error_px": float(
            np.linalg.norm(run.features[-1] - planned[-1, :, :2].ravel())
        ),
        "final_position_error_m": float(np.linalg.norm(T_end[:3, 3] - bT1[:3, 3])),
        "final_rotation_error_rad": rotation_angle(T_end[:3, :3].T @ bT1[:3, :3]),
        "joints_within_limits": bool(np.all(qmin > limits[:, 0]) and np.all(qmax < limits[:, 1])),
    }


def _one_line(text: str) -> str:
    return " ".join(text.split())
