"""Kinematic image-based visual servoing of the fixed camera along planned references.

Paper §3, eq. 45–46, and the point-to-point regulation of §4.

The plant is simulated exactly: the manipulator's forward kinematics place the feature
model, the true camera projects it. The controller sees only the pixels, and builds its
Jacobian from a camera model (true or estimated, eq. 46) and depths (true or estimated).
Pure numerics: no files, no terminal; the run comes back as arrays.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

import numpy as np

from vplan_cli.core.geometry import invert, project
from vplan_cli.core.jacobian import FeatureJacobian, through_lens
from vplan_cli.core.kinematics import Manipulator
from vplan_cli.core.lens import Lens
from vplan_cli.core.simulation import features_in_camera


class Inverse(StrEnum):
    """The J⁺ of eq. (45): ``dls`` damped least squares, ``pinv`` the paper's pseudo-inverse."""

    dls = "dls"
    pinv = "pinv"


SINGULAR_RCOND = 1e-6
"""Relative singular-value cut of the pseudo-inverse used where ``JᵀJ + μ²I`` is singular."""


StopReason = Literal["converged", "iteration_cap", "stalled", "diverged"]


@dataclass(frozen=True)
class ServoSettings:
    """The controller of eq. (45) and the reference switching of §4.

    Attributes:
        gain: λ of eq. (45), 1/s.
        step: the fixed integration step Δt, s (``q ← q + Δt q̇``); ``gain * step`` is the
            fraction of the error removed per iteration to first order.
        threshold_px: switch to the next reference when ``‖f - f_ref‖`` falls below this.
        final_threshold_px: converged when the error to the last reference falls below this.
        max_iterations: the iteration cap.
        inverse: ``dls`` damped least squares ``(JᵀJ + μ²I)⁻¹Jᵀ``; ``pinv`` the paper's
            Moore–Penrose pseudo-inverse.
        damping: μ of ``dls``, px/rad.
        max_joint_step: if set, ``Δq`` is scaled so that no joint moves more than this, rad.
        stall_window: stop as stalled when the error to the current reference has not
            fallen below ``stall_ratio`` times its best value for this many iterations.
        stall_ratio: see ``stall_window``.
        minimum_step: on the last reference, within ``threshold_px``, a joint update whose
            largest component is below this (rad) means the error has reached its least-
            squares minimum (``Jᵀ f̃ ≈ 0``): the desired image is not exactly reachable, as
            with noisy learned images. The run then counts as converged there.

    "As close as it can get" (every reference): the controller's own prediction of the
    error it can still remove, ``‖J (JᵀJ + μ²I)⁻¹ Jᵀ f̃‖`` (``J J⁺ f̃`` for ``pinv``), is the
    reducible error; the rest is orthogonal to every feature motion the robot can make
    (noise in the planned image). A reference counts as reached when the error or the
    reducible error falls below its threshold (``threshold_px``; ``final_threshold_px``
    for the last): on exact references the two agree, on noisy ones the robot stops at
    the least-squares minimum instead of stalling.
    """

    gain: float = 20.0
    step: float = 0.01
    threshold_px: float = 0.5
    final_threshold_px: float = 0.01
    max_iterations: int = 20000
    inverse: Inverse = Inverse.dls
    damping: float = 0.5
    max_joint_step: float | None = None
    stall_window: int = 500
    stall_ratio: float = 0.99
    minimum_step: float = 1e-9

    def problems(self) -> list[tuple[str, str]]:
        """``(option, what is wrong)`` for every invalid setting (empty when valid)."""
        out: list[tuple[str, str]] = []
        positive = {
            "gain": self.gain,
            "step": self.step,
            "threshold_px": self.threshold_px,
            "final_threshold_px": self.final_threshold_px,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                out.append((name, f"must be a finite number > 0, got {value}"))
        if self.max_iterations < 1:
            out.append(("max_iterations", f"must be >= 1, got {self.max_iterations}"))
        if not (math.isfinite(self.damping) and self.damping >= 0):
            out.append(("damping", f"must be a finite number >= 0, got {self.damping}"))
        if self.max_joint_step is not None and not (
            math.isfinite(self.max_joint_step) and self.max_joint_step > 0
        ):
            out.append(
                ("max_joint_step", f"must be a finite number > 0, got {self.max_joint_step}")
            )
        if self.stall_window < 1:
            out.append(("stall_window", f"must be >= 1, got {self.stall_window}"))
        if not (0 < self.stall_ratio < 1):
            out.append(("stall_ratio", f"must be in (0, 1), got {self.stall_ratio}"))
        return out


@dataclass(frozen=True)
class Plant:
    """The simulated robot and camera: what the servo acts on and what the camera sees.

    Attributes:
        robot: the manipulator.
        K: true intrinsics.
        bTc: true camera pose in the base frame.
        model_points: (N, 3) features in the end-effector frame, in id order.
        lens: the camera's lens (its ``K`` is ``K``); ``None`` = a pinhole. The camera then
            records the distorted pixels, and the servo regulates those.
    """

    robot: Manipulator
    K: np.ndarray
    bTc: np.ndarray
    model_points: np.ndarray
    lens: Lens | None = None

    def project(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) the camera records, and depths (N,), of the features at joints ``q``.

        Raises:
            DegenerateGeometryError: a feature is not in front of the camera, or (with a
                lens) beyond its valid radius.
        """
        uv, z = project(
            self.K, features_in_camera(self.bTc, self.robot.fkine(q), self.model_points)
        )
        if self.lens is not None:
            self.lens.check_valid(self.lens.normalise(uv), "start image")
            uv = self.lens.distort(uv)
        return uv, z

    def projection_matrix(self) -> np.ndarray:
        """The true 4 x 4 ``[K cT_b; 0 0 0 1]``: base-frame points to ``(z u, z v, z, 1)``."""
        G = np.eye(4)
        G[:3] = self.K @ invert(self.bTc)[:3]
        return G

    def homogeneous_points(self) -> np.ndarray:
        """(N, 4) ``model_points`` with a column of ones (end-effector frame)."""
        return np.hstack([self.model_points, np.ones((len(self.model_points), 1))])


@dataclass(frozen=True)
class Estimate:
    """What the controller knows (eq. 46). ``None`` fields mean the true value.

    Attributes:
        K: estimated intrinsics ``K̂``.
        bTc: estimated camera pose ``bT̂_c``.
        reference_depths: (S, N) depths ``ẑ`` used while regulating each reference, m;
            ``None`` = the true current depths.
        depth_factor: multiplies the true depths when ``reference_depths`` is ``None``.
    """

    K: np.ndarray | None = None
    bTc: np.ndarray | None = None
    reference_depths: np.ndarray | None = None
    depth_factor: float = 1.0


@dataclass(frozen=True)
class ServoRun:
    """A servo run, one row per iteration ``k = 0..iterations`` (row 0 = the start).

    Attributes:
        time: (K+1,) simulated clock, s (``k Δt``).
        q: (K+1, n) joints, rad.
        poses: (K+1, 4, 4) end-effector poses ``bT_e``.
        features: (K+1, 2N) pixels ``u0, v0, u1, v1, ...``.
        reference_index: (K+1,) reference regulated at each iteration.
        error_norm: (K+1,) ``‖f - f_ref‖`` against that reference, px.
        converged: the last reference was reached to ``final_threshold_px``.
        stop_reason: why the loop ended.
        stop_detail: one sentence saying where and why.
        reference_reached: the last reference whose threshold was met (-1: none).
        wall_time_s: the loop alone, s.
        references_at_minimum: references left at their least-squares minimum (the
            reducible error below the threshold, the error itself above it).
        largest_minimum_error_px: the largest error remaining at such a switch (0: none).
        first_reference: the reference regulated first (never step 0 when there are more).
        singular_steps: iterations where ``JᵀJ + μ²I`` was singular (damping 0 at a
            singular pose) and the truncated pseudo-inverse was used instead.
    """

    time: np.ndarray
    q: np.ndarray
    poses: np.ndarray
    features: np.ndarray
    reference_index: np.ndarray
    error_norm: np.ndarray
    converged: bool
    stop_reason: StopReason
    stop_detail: str
    reference_reached: int
    wall_time_s: float
    references_at_minimum: int = 0
    largest_minimum_error_px: float = 0.0
    first_reference: int = 0
    singular_steps: int = 0

    @property
    def iterations(self) -> int:
        """Number of control steps taken."""
        return len(self.time) - 1


def nearest_reference(f: np.ndarray, references: np.ndarray) -> int:
    """Index of the reference image nearest ``f`` (2N,) among ``references`` (S, 2N)."""
    return int(np.argmin(np.linalg.norm(references - f, axis=1)))


def servo(
    plant: Plant,
    q0: np.ndarray,
    references: np.ndarray,
    settings: ServoSettings,
    estimate: Estimate | None = None,
) -> ServoRun:
    """Regulate the features through ``references`` with ``q̇ = -λ J⁺ f̃`` (eq. 45/46).

    With a lens in the plant the camera records distorted pixels, the references are in
    those pixels, and the Jacobian is chained through the lens's 2x2 Jacobian
    (:func:`through_lens`) at the ideal pixels, which a controller that knows the lens gets
    by undistorting what it measures (here: from the simulation, exactly).

    The reference nearest the start image is regulated first, but never step 0 (the
    image the robot already shows: from noisy learned images it is not exactly
    reproducible); whenever the error or the reducible error (see
    :class:`ServoSettings`) falls below ``threshold_px`` the next one is taken (§4), and
    the run converges when the last is within ``final_threshold_px`` the same way. It
    stops early when the error to the current reference stalls, or when a feature
    leaves the front of the camera or the numbers stop being finite.

    Args:
        plant: the simulated robot and camera.
        q0: (n,) initial joints, rad.
        references: (S, N, 2) reference images, pixels, in the plant's point order.
        settings: controller settings.
        estimate: the controller's camera model and depths (eq. 46); ``None`` = true.

    Returns:
        The run, arrays truncated to the iterations taken.
    """
    est = estimate if estimate is not None else Estimate()
    robot = plant.robot
    S, N = references.shape[:2]
    refs = np.ascontiguousarray(references.reshape(S, 2 * N), dtype=float)
    jac_model = FeatureJacobian.from_pose(
        plant.K if est.K is None else est.K, plant.bTc if est.bTc is None else est.bTc
    )
    true_depths = est.reference_depths is None and est.depth_factor == 1.0
    ref_depths = est.reference_depths
    depth_factor = float(est.depth_factor)

    G = plant.projection_matrix()
    lens = None if plant.lens is None or plant.lens.is_pinhole else plant.lens
    P1 = plant.homogeneous_points()
    n = robot.n
    cap = settings.max_iterations
    rows = min(cap, 4095) + 1  # grown by doubling up to cap + 1
    Q = np.empty((rows, n))
    T_log = np.empty((rows, 4, 4))
    F = np.empty((rows, 2 * N))
    R_idx = np.empty(rows, dtype=np.int64)
    E = np.empty(rows)
    fk, jac0 = robot.fkine, robot.jacob0
    gain_dt = settings.gain * settings.step
    D = settings.damping**2 * np.eye(n)
    use_pinv = settings.inverse == Inverse.pinv
    max_step = settings.max_joint_step
    thr, thr_last = settings.threshold_px, settings.final_threshold_px
    window, ratio = settings.stall_window, settings.stall_ratio
    from scipy.linalg.lapack import dposv

    q = np.array(q0, dtype=float)
    plant.project(q)  # raises when the start is not in front of the camera
    last = S - 1
    ref = -1
    reached = -1
    best = math.inf
    best_at = 0
    at_minimum, minimum_error, first, singular = 0, 0.0, 0, 0
    reason: StopReason = "iteration_cap"
    detail = ""
    k = 0
    t_start = time.perf_counter()
    while True:
        T = fk(q)
        zp1 = P1 @ (G @ T).T  # [z u, z v, z, 1]
        z = zp1[:, 2]
        if not z.min() > 0.0:  # also catches NaN
            reason, detail = "diverged", _behind(z, k)
            k -= 1
            break
        p1z = zp1 / z[:, None]  # [u, v, 1, 1/z]
        uv = p1z[:, :2]
        if lens is None:
            f = uv.reshape(-1)
        else:
            r = np.hypot(*lens.normalise(uv).T)
            if not r.max() < lens.valid_radius:
                reason = "diverged"
                detail = f"a feature left the lens's valid region at iteration {k}"
                k -= 1
                break
            f = lens.distort(uv).reshape(-1)
        if ref < 0:
            ref = first = max(nearest_reference(f, refs), min(1, last))
        e = f - refs[ref]
        err = math.sqrt(float(e @ e))
        if not math.isfinite(err):
            reason, detail = "diverged", f"features not finite at iteration {k}"
            k -= 1
            break
        while ref < last and err < thr:
            reached = ref
            ref += 1
            e = f - refs[ref]
            err = math.sqrt(float(e @ e))
            best, best_at = math.inf, k
        if k == rows:
            rows = min(2 * rows, cap + 1)
            Q, T_log, F, R_idx, E = (_grown(a, rows) for a in (Q, T_log, F, R_idx, E))
        Q[k] = q
        T_log[k] = T
        F[k] = f
        R_idx[k] = ref
        E[k] = err
        if ref == last and err < thr_last:
            reached = ref
            reason = "converged"
            detail = f"reached the last reference ({last}) to {err:.3g} px after {k} iterations"
            break
        if err < ratio * best:
            best, best_at = err, k
        elif k - best_at >= window:
            reason = "stalled"
            detail = (
                f"stalled on reference {ref} of 0..{last}: the error has stayed at or above "
                f"{ratio:g} x {best:.4g} px for {window} iterations (now {err:.4g} px)"
            )
            break
        if k == cap:
            detail = (
                f"iteration cap {cap} reached while regulating reference {ref} of 0..{last} "
                f"(error {err:.4g} px)"
            )
            break
        J0 = jac0(q)
        if true_depths:
            J = jac_model.evaluate(p1z, J0, T)
        else:
            zh = ref_depths[ref] if ref_depths is not None else z * depth_factor
            J = jac_model(uv, zh, J0, T)
        if lens is not None:
            J = through_lens(J, lens, uv)
        if use_pinv:
            dq = np.linalg.pinv(J) @ e
        else:
            _, dq, info = dposv(J.T @ J + D, J.T @ e)
            if info != 0:  # μ = 0 at a singular pose: the truncated pseudo-inverse
                dq = np.linalg.lstsq(J, e, rcond=SINGULAR_RCOND)[0]
                singular += 1
        if not np.all(np.isfinite(dq)):
            reason, detail = "diverged", f"joint update not finite at iteration {k}"
            break
        reducible = math.sqrt(float(np.sum((J @ dq) ** 2)))
        if reducible < (thr_last if ref == last else thr):  # err is above it here
            # the least-squares minimum of this reference: as close as the robot can get
            at_minimum += 1
            minimum_error = max(minimum_error, err)
            reached = ref
            if ref == last:
                reason = "converged"
                detail = (
                    f"reached the least-squares minimum of the last reference ({last}) after "
                    f"{k} iterations: {err:.3g} px remain, of which {reducible:.2g} px "
                    "reducible (the desired image is not exactly reachable, e.g. noise in "
                    "the learned images)"
                )
                break
            ref += 1
            best, best_at = math.inf, k
            continue
        dq *= -gain_dt
        if max_step is not None:
            big = float(np.abs(dq).max())
            if big > max_step:
                dq *= max_step / big
        if ref == last and err < thr and float(np.abs(dq).max()) < settings.minimum_step:
            reached = ref
            reason = "converged"
            detail = (
                f"reached the least-squares minimum of the last reference ({last}) after {k} "
                f"iterations: {err:.3g} px remain, more than {thr_last:g} px (the desired "
                "image is not exactly reachable, e.g. noise in the learned images)"
            )
            break
        q = q + dq
        k += 1
    wall = time.perf_counter() - t_start
    K1 = k + 1
    return ServoRun(
        time=np.arange(K1) * settings.step,
        q=Q[:K1].copy(),
        poses=T_log[:K1].copy(),
        features=F[:K1].copy(),
        reference_index=R_idx[:K1].copy(),
        error_norm=E[:K1].copy(),
        converged=reason == "converged",
        stop_reason=reason,
        stop_detail=detail,
        reference_reached=reached,
        wall_time_s=wall,
        references_at_minimum=at_minimum,
        largest_minimum_error_px=minimum_error,
        first_reference=first,
        singular_steps=singular,
    )


def _grown(a: np.ndarray, rows: int) -> np.ndarray:
    out = np.empty((rows, *a.shape[1:]), dtype=a.dtype)
    out[: len(a)] = a
    return out


def _behind(z: np.ndarray, k: int) -> str:
    if not np.all(np.isfinite(z)):
        return f"features not finite at iteration {k} (joints diverged)"
    bad = int(np.sum(z <= 0))
    return f"{bad} feature point(s) left the front of the camera at iteration {k}"
