"""One case of a sweep, run in a Dask worker: the stages of ``vplan_cli.pipeline`` in process.

simulate (the features ``vplan simulate --noise --seed`` writes, no renders), reconstruct,
plan, and the plan's distance from the truth the scene holds; servo when asked. Each case
is deterministic from its values. A case never raises: whatever goes wrong becomes its
``status`` and ``reason``. Only servo cases load the robot (roboticstoolbox); nothing here
imports OpenCV or matplotlib.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from vplan_cli.core.jacobian import DepthSource
from vplan_cli.errors import InputError, VplanError
from vplan_cli.sweep.spec import Case, EstimatedJacobian

if TYPE_CHECKING:
    from vplan_cli.io.features import Features
    from vplan_cli.io.params import Params
    from vplan_cli.io.scene import Scene
    from vplan_cli.io.trajectory import Trajectory

Outcome = dict[str, object]
"""The measured columns of one case (see ``store.SweepRow``), by name."""


def case_scene(scene: Scene, case: Case) -> Scene:
    """The scene with its learning motions rescaled by the case's learning axes.

    ``learning_translation_m``: the translation's length, along the scene's direction;
    ``learning_rotation_deg``: the angle of ``rotation`` (and ``rotation2``), same axes.
    """
    if case.learning_translation_m is None and case.learning_rotation_deg is None:
        return scene
    learning = scene.learning
    update: dict[str, object] = {}
    if case.learning_translation_m is not None:
        t = np.asarray(learning.translation, dtype=float)
        norm = float(np.linalg.norm(t))
        if norm < 1e-12:
            msg = "learning.translation is zero: learning_translation_m has no direction to scale"
            raise InputError(msg)
        update["translation"] = (t / norm * case.learning_translation_m).tolist()
    if case.learning_rotation_deg is not None:
        angle = case.learning_rotation_deg
        update["rotation"] = learning.rotation.model_copy(update={"angle_deg": angle})
        if learning.rotation2 is not None:
            update["rotation2"] = learning.rotation2.model_copy(update={"angle_deg": angle})
    return scene.model_copy(update={"learning": learning.model_copy(update=update)})


def case_features(scene: Scene, case: Case) -> Features:
    """The case's learning images: ``vplan simulate --noise --seed`` of the case's scene."""
    from vplan_cli.pipeline import simulate

    return simulate(case_scene(scene, case), case.noise_px, case.seed, render=False).features


def model_in_id_order(scene: Scene, ids: np.ndarray) -> np.ndarray:
    """(N, 3) the scene's feature points in the order of ``ids``."""
    by_id = {f.id: f.position for f in scene.features}
    return np.array([by_id[int(i)] for i in ids], dtype=float)


def run_case(scene: Scene, case: Case) -> Outcome:
    """Run one case; every failure is returned as ``status`` and ``reason``, never raised."""
    start, cpu = time.perf_counter(), time.process_time()
    out: Outcome = {}
    stage = "simulate"
    try:
        features = case_features(scene, case)
        stage = "reconstruct"
        params = _reconstruct(features, case, out)
        stage = "plan"
        trajectory = _plan(scene, params, case, out)
        if case.servo:
            stage = "servo"
            out.update(_servo(scene, case, trajectory))
        out["status"], out["reason"] = "ok", ""
    except InputError as err:
        out["status"], out["reason"] = "refused", f"{stage}: {_one_line(str(err))}"
    except VplanError as err:
        out["status"], out["reason"] = "failed", f"{stage}: {_one_line(str(err))}"
    except Exception as err:  # noqa: BLE001  a case never crashes the sweep: the bug is its reason
        text = _one_line(f"{type(err).__name__}: {err}")
        out["status"], out["reason"] = "failed", f"{stage}: internal error ({text})"
    out["case_time_s"] = time.perf_counter() - start
    out["case_cpu_s"] = time.process_time() - cpu
    return out


def run_chunk(scenes: list[Scene], cases: list[Case]) -> list[tuple[int, Outcome]]:
    """The Dask task: a chunk of cases (one task per chunk keeps the scheduler's load low)."""
    return [(case.index, run_case(scenes[case.scene], case)) for case in cases]


def _reconstruct(features: Features, case: Case, out: Outcome) -> Params:
    from vplan_cli.pipeline import reconstruct

    start = time.perf_counter()
    try:
        params = reconstruct(features, case.center, case.refine)
    finally:
        if case.refine:
            out["refinement_time_s"] = time.perf_counter() - start
    out["rotation_angle_deg"] = params.rotation_angle_deg
    if params.refinement is not None:
        out["refinement_rms_px"] = params.refinement.final_rms_px
    return params


def _plan(scene: Scene, params: Params, case: Case, out: Outcome) -> Trajectory:
    """The plan, and its distance from the nearest rigid motions of the true model."""
    from vplan_cli.core.rigidity import distance_from_rigid_motion
    from vplan_cli.pipeline import plan

    trajectory = plan(params, case.points)
    K = np.asarray(scene.camera.K, dtype=float)
    model = model_in_id_order(scene, trajectory.ids)
    worst, rms = distance_from_rigid_motion(K, model, trajectory.uv)
    out["plan_error_max_px"], out["plan_error_rms_px"] = worst, rms
    return trajectory


def _servo(scene: Scene, case: Case, trajectory: Trajectory) -> Outcome:
    """Servo the scene's robot along the plan (eq. 45, or eq. 46 with the case's errors)."""
    from vplan_cli.pipeline import EstimateErrors, servo

    jac = case.jacobian
    errors = None
    if isinstance(jac, EstimatedJacobian):
        errors = EstimateErrors(
            intrinsics_error=jac.intrinsics_error,
            camera_rotation_error_deg=jac.camera_rotation_error_deg,
            camera_translation_error_m=jac.camera_translation_error_m,
            depth=DepthSource(jac.depth),
            depth_error=jac.depth_error,
        )
    summary = servo(trajectory, scene, estimate=errors, warn=_ignore).summary
    return {
        "converged": summary.converged,
        "stop_reason": summary.stop_reason,
        "iterations": summary.iterations,
        "final_feature_error_px": summary.final_feature_error_px,
        "final_position_error_m": summary.final_position_error_m,
        "final_rotation_error_rad": summary.final_rotation_error_rad,
        "joints_within_limits": summary.joints_within_limits,
    }


def _ignore(message: str) -> None:
    """Warnings of a case (e.g. the noisy plan's last step off the desired image): none."""


def _one_line(text: str) -> str:
    return " ".join(text.split())
