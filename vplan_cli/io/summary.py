"""The summary of a servo run (docs/contract.md, "Servo summary")."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, FiniteFloat

from vplan_cli.core.jacobian import DepthSource, JacobianSource
from vplan_cli.core.servo import Inverse, StopReason
from vplan_cli.io.common import Model

JointList = Annotated[list[FiniteFloat], Field(min_length=1)]
Limits = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)]


class ControllerReport(Model):
    """The controller the run used (eq. 45/46 and the reference switching of §4)."""

    jacobian: JacobianSource
    inverse: Inverse
    gain: FiniteFloat = Field(description="λ, 1/s")
    step_s: FiniteFloat = Field(description="integration step Δt, s")
    damping: FiniteFloat = Field(description="μ of the damped least squares, px/rad")
    max_joint_step_rad: FiniteFloat | None = None
    threshold_px: FiniteFloat
    final_threshold_px: FiniteFloat
    max_iterations: int
    stall_window: int
    stall_ratio: FiniteFloat
    reference_rule: str = Field(
        "error or reducible error below the threshold",
        description="when a reference counts as reached: its error, or the error the "
        "controller can still remove (‖J J⁺ f̃‖, the rest being irreducible: the least-squares "
        "minimum), below threshold_px (final_threshold_px for the last)",
    )


class EstimateReport(Model):
    """The errors of the estimated Jacobian (eq. 46), when ``jacobian`` is ``estimated``."""

    intrinsics_error: FiniteFloat = Field(
        description="relative: f, skew x (1+e), principal point x (1-e)"
    )
    camera_rotation_error_deg: FiniteFloat
    camera_translation_error_m: FiniteFloat
    depth: DepthSource
    depth_error: FiniteFloat = Field(description="relative, multiplies the depths used")
    depth_scale_m: FiniteFloat | None = Field(
        None,
        description="metres per unit scaled depth (planned/constant): the estimated camera's "
        "depth of the end-effector origin at the start",
    )


class Summary(Model):
    """What a servo run reached and how (``vplan servo --summary``)."""

    format: Literal["vplan.servo-summary"] = "vplan.servo-summary"
    version: Literal[1] = 1
    converged: bool
    iterations: int = Field(ge=0)
    stop_reason: StopReason
    stop_detail: str = Field(description="where and why the run stopped")
    final_feature_error_px: FiniteFloat = Field(
        description="norm of the 2N error vector against the trajectory's last (desired) image"
    )
    final_position_error_m: FiniteFloat = Field(description="against the scene's desired pose")
    final_rotation_error_rad: FiniteFloat = Field(description="against the scene's desired pose")
    reference_count: int = Field(description="references in the trajectory (steps 0..N+1)")
    reference_reached: int = Field(description="last reference whose threshold was met (-1: none)")
    first_reference: int = Field(
        0, description="the reference regulated first: the nearest to the start image, never step 0"
    )
    references_at_minimum: int = Field(
        0,
        ge=0,
        description="references left at their least-squares minimum (error above the "
        "threshold, reducible error below it)",
    )
    largest_minimum_error_px: FiniteFloat = Field(
        0.0, ge=0, description="the largest error remaining at such a reference, px"
    )
    singular_steps: int = Field(
        0,
        ge=0,
        description="iterations where J^T J + mu^2 I was singular (damping 0 at a "
        "singular pose): the truncated pseudo-inverse was used",
    )
    reference_at_stop: int = Field(description="the reference being regulated when the run stopped")
    final_reference_error_px: FiniteFloat = Field(description="error against reference_at_stop")
    joint_min: JointList = Field(description="rad, whole run")
    joint_max: JointList = Field(description="rad, whole run")
    joint_limits: list[Limits] = Field(description="the scene's limits used, rad")
    joints_within_limits: bool = Field(description="every joint stayed inside the scene's limits")
    joints_within_pi: bool = Field(description="every joint stayed inside (-pi, pi)")
    start_image_offset_px: FiniteFloat = Field(
        description="largest distance between the trajectory's step 0 and the scene's initial image"
    )
    desired_image_offset_px: FiniteFloat = Field(
        description="largest distance between the trajectory's last step and the scene's "
        "desired image"
    )
    wall_time_s: FiniteFloat = Field(description="the servo loop alone")
    time_per_iteration_us: FiniteFloat
    simulated_time_s: FiniteFloat
    controller: ControllerReport
    estimate: EstimateReport | None = None
    trajectory: str
    scene: str
    log: str
