"""Rigid image plans that keep every feature in view (the paper's stated future work, §5).

The paper plans one trajectory per centre and leaves visibility open. Much of an
uncalibrated plan is free without knowing ``K`` or the camera pose, and every choice
below is still the image of a rigid motion at every waypoint (eq. 10, 14, 17):

- the centre ``c``: any point rigidly attached to the end-effector. In the scaled
  pixel space ``w = z (u, v, 1)`` of the reconstruction it is any 3-vector
  ``c = z_c (u_c, v_c, 1)`` (its image and its scaled depth); the centroid, the
  origin and κ = 0 of ``vplan reconstruct --center`` are three such points;
- the timing: the rotation follows ``α(σ)`` and the centre's straight line ``β(σ)``,
  two monotone profiles from 0 to 1 (rotate first, translate first, synchronous, ...);
- a via orientation ``Gv = G01^a G0r^b G0r2^c`` (a product of powers of the known
  projective rotations is again a conjugate ``M R M^-1`` of a real rotation): the
  rotation runs on the geodesic ``I -> Gv``, then on ``Gv -> G01``.

With ``Q(σ)`` the projective rotation at σ and ``w1 = G01 w0 + b`` the fitted desired
image (eq. 10), the plan is ``w(σ) = Q(σ)(w0 - c) + c + β(σ)(b + (G01 - I) c)``: for a
fixed rotation path and timing every image coordinate is a linear-fractional function
of ``c``, so "inside the rectangle and in front of the camera at every waypoint" is a
set of linear inequalities in ``c`` (a convex polyhedron) and one linear programme per
(timing, via pose) finds a centre inside it, or the centre that comes closest.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vplan_cli.core.geometry import dehomogenise, homogeneous
from vplan_cli.core.planning import (
    MAX_ANGLE_RAD,
    PlanArrays,
    plan_arrays,
    plan_image_trajectory,
    projective_rotation_path,
)
from vplan_cli.core.reconstruction import ProjectiveReconstruction
from vplan_cli.errors import DegenerateGeometryError, InputError, StageError

MIN_DEPTH_FRACTION = 1e-3
"""A feature counts as in front of the camera when its scaled depth exceeds this fraction
of the smallest depth at the two ends."""

CENTRE_BOX = 1e3
"""The search box of the centre, in the normalised space (the image is about ±1.4 there
and the initial depths have mean 1)."""

SLACK = 1e-3
"""Every waypoint stays this far inside the allowed region (px times scaled depth), so
that rounding cannot put it on the wrong side of the edge."""

MAX_CUTS = 12
"""Rounds of the cutting-plane programme before the whole programme is solved instead."""

REPORT_BOX = 10.0
"""The box (normalised space) in which the closest miss is looked for when nothing fits."""


@dataclass(frozen=True)
class ImageRectangle:
    """The image the features must stay in: pixel centres ``0..width-1``, less a margin."""

    width: int
    height: int
    margin_px: float = 0.0

    def __post_init__(self) -> None:
        if self.width <= 1 or self.height <= 1:
            msg = f"width and height must be > 1 px, got {self.width}x{self.height}"
            raise InputError(msg, setting="image_size")
        if not np.isfinite(self.margin_px) or self.margin_px < 0:
            msg = f"must be a finite number >= 0, got {self.margin_px}"
            raise InputError(msg, setting="margin_px")
        if 2 * self.margin_px >= min(self.width, self.height) - 1:
            msg = f"{self.margin_px:g} px leaves nothing of the {self.width}x{self.height} image"
            raise InputError(msg, setting="margin_px")

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``u_min, u_max, v_min, v_max`` of the allowed region (px)."""
        m = self.margin_px
        return m, self.width - 1 - m, m, self.height - 1 - m


@dataclass(frozen=True)
class Timing:
    """Monotone profiles of σ: the rotation runs over ``rotation``, the centre over ``translation``.

    Each profile is linear from 0 to 1 over its interval of σ and constant outside it.
    """

    rotation: tuple[float, float] = (0.0, 1.0)
    translation: tuple[float, float] = (0.0, 1.0)

    @property
    def name(self) -> str:
        """``synchronous``, ``rotate-first``, ``translate-first`` or the two intervals."""
        named = {
            ((0.0, 1.0), (0.0, 1.0)): "synchronous",
            ((0.0, 0.5), (0.5, 1.0)): "rotate-first",
            ((0.5, 1.0), (0.0, 0.5)): "translate-first",
        }
        key = (self.rotation, self.translation)
        if key in named:
            return named[key]
        r, t = self.rotation, self.translation
        return f"rotate {r[0]:g}-{r[1]:g}, translate {t[0]:g}-{t[1]:g}"

    def profiles(self, sigmas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``α(σ)``, ``β(σ)``: exactly 0 at σ = 0 and 1 at σ = 1."""

        def ramp(interval: tuple[float, float]) -> np.ndarray:
            lo, hi = interval
            return np.clip((sigmas - lo) / (hi - lo), 0.0, 1.0)

        return ramp(self.rotation), ramp(self.translation)


SYNCHRONOUS = Timing()
ROTATE_FIRST = Timing((0.0, 0.5), (0.5, 1.0))
TRANSLATE_FIRST = Timing((0.5, 1.0), (0.0, 0.5))
TIMINGS: tuple[Timing, ...] = (
    SYNCHRONOUS,
    ROTATE_FIRST,
    TRANSLATE_FIRST,
    Timing((0.0, 0.5), (0.0, 1.0)),
    Timing((0.0, 1.0), (0.5, 1.0)),
    Timing((0.5, 1.0), (0.0, 1.0)),
    Timing((0.0, 1.0), (0.0, 0.5)),
    Timing((0.0, 0.25), (0.25, 1.0)),
    Timing((0.75, 1.0), (0.0, 0.75)),
)
"""The timings searched, the three canonical ones first."""


@dataclass(frozen=True)
class ViaPose:
    """A via orientation ``G01^a G0r^b G0r2^c``, reached when the rotation profile is at ``at``."""

    exponents: tuple[float, float, float]
    at: float = 0.5

    @property
    def name(self) -> str:
        """``G01^a G0r^b G0r2^c`` with the zero powers left out."""
        parts = [
            f"{n}^{e:g}"
            for n, e in zip(("G01", "G0r", "G0r2"), self.exponents, strict=True)
            if e != 0
        ]
        return " ".join(parts) or "I"


def _via_poses(have_rotated: bool, have_rotated2: bool) -> tuple[ViaPose, ...]:
    """The via orientations searched when no direct geodesic stays in view."""
    out: list[ViaPose] = []
    learn = [(1, have_rotated), (2, have_rotated2)]
    for a in (0.5, 0.0):
        for k, present in learn:
            if not present:
                continue
            for e in (0.5, -0.5, 1.0, -1.0):
                ex = [a, 0.0, 0.0]
                ex[k] = e
                out.append(ViaPose((ex[0], ex[1], ex[2])))
    return tuple(out)


@dataclass(frozen=True)
class Visibility:
    """Where a plan comes closest to the rectangle's edge (or behind the camera)."""

    worst_margin_px: float
    """Smallest distance of any waypoint to the image edge (negative: outside the image)."""
    feature: int
    """Index of that feature (in the params' ids order)."""
    step: int
    min_depth: float
    """Smallest scaled depth of any feature at any waypoint."""
    behind_camera: bool


@dataclass(frozen=True)
class PlanChoice:
    """What the search chose: centre (scaled pixel space), timing and via orientation."""

    centre: np.ndarray
    timing: Timing
    via: ViaPose | None = None

    @property
    def centre_image(self) -> tuple[float, float, float]:
        """The centre as image point and scaled depth: ``u, v, z`` with ``c = z (u, v, 1)``."""
        z = float(self.centre[2])
        if abs(z) < 1e-12:
            return float("inf"), float("inf"), z
        return float(self.centre[0] / z), float(self.centre[1] / z), z


@dataclass(frozen=True)
class KeptInViewPlan:
    """A plan that stays in the rectangle, and how the default plan did."""

    planned: np.ndarray
    """(S, N, 3): ``u, v`` and scaled depth of every feature at every σ."""
    choice: PlanChoice
    visibility: Visibility
    path_length_px: float
    """Summed image path of all features (px)."""
    default_visibility: Visibility
    default_path_length_px: float
    searched: bool
    """False when the default plan already stayed inside."""
    candidates: int = 0
    """How many (timing, via pose) programmes were solved."""
    feasible: list[str] = field(default_factory=list)
    """Names of the (timing, via pose) families that had an in-view centre."""


@dataclass(frozen=True)
class _Problem:
    """The plan of eq. (14)/(29) as ``w(σ) = A(σ) + B(σ) c`` in normalised space."""

    G: np.ndarray
    b: np.ndarray
    w0: np.ndarray
    T: np.ndarray
    T_inv: np.ndarray
    sigmas: np.ndarray
    offset: np.ndarray
    """(S, N, 2): the blend ``σ r`` that makes the plan end on the observed desired image."""
    rotations: dict[str, np.ndarray]
    """``G0r``, ``G0r2`` (normalised space) by learning role, ``rotated`` and ``rotated2``."""
    initial_points: np.ndarray
    desired_points: np.ndarray
    min_depth: float


def _problem(arrays: PlanArrays, sigmas: np.ndarray, rotations: dict[str, np.ndarray]) -> _Problem:
    T = arrays["normalisation"]
    initial_points, desired_points = arrays["initial_points"], arrays["desired_points"]
    T_inv = np.linalg.inv(T)
    G = T @ arrays["G01"] @ T_inv
    a, d = T @ arrays["g0"], T @ arrays["g01"]
    b = a + d - G @ a
    w0 = arrays["initial_depths"][:, None] * homogeneous(initial_points) @ T.T
    w1 = w0 @ G.T + b
    residual = desired_points - dehomogenise(w1 @ T_inv.T)
    depths_end = np.concatenate([w0[:, 2], w1[:, 2]])
    if np.any(depths_end <= 0):
        msg = "the fitted desired image puts a feature behind the camera"
        raise DegenerateGeometryError(msg)
    return _Problem(
        G=G,
        b=b,
        w0=w0,
        T=T,
        T_inv=T_inv,
        sigmas=sigmas,
        offset=sigmas[:, None, None] * residual[None],
        rotations={k: T @ R @ T_inv for k, R in rotations.items()},
        initial_points=initial_points,
        desired_points=desired_points,
        min_depth=MIN_DEPTH_FRACTION * float(depths_end.min()),
    )


def _angle(G: np.ndarray) -> float:
    return float(np.max(np.abs(np.angle(np.linalg.eigvals(G)))))


def _rotation_path(prob: _Problem, alpha: np.ndarray, via: ViaPose | None) -> np.ndarray:
    """``Q(σ)``: the geodesic ``G^α`` (eq. 28), or the two geodesics through ``via``."""
    if via is None:
        return projective_rotation_path(prob.G, alpha)
    Gv = np.eye(3)
    for role, e in zip(("desired", "rotated", "rotated2"), via.exponents, strict=True):
        if e == 0:
            continue
        base = prob.G if role == "desired" else prob.rotations[role]
        if e < 0:
            base, e = np.linalg.inv(base), -e
        Gv = Gv @ projective_rotation_path(base, np.array([e]))[0]
    H = prob.G @ np.linalg.inv(Gv)
    if _angle(Gv) > MAX_ANGLE_RAD or _angle(H) > MAX_ANGLE_RAD:
        msg = f"via pose {via.name}: a leg turns by 180 deg"
        raise DegenerateGeometryError(msg)
    first = alpha <= via.at
    Q = np.empty((len(alpha), 3, 3))
    Q[first] = projective_rotation_path(Gv, alpha[first] / via.at)
    Q[~first] = projective_rotation_path(H, (alpha[~first] - via.at) / (1 - via.at)) @ Gv
    return Q


def _affine_plan(
    prob: _Problem, timing: Timing, via: ViaPose | None
) -> tuple[np.ndarray, np.ndarray]:
    """``A`` (S, N, 3) and ``B`` (S, 3, 3) of ``w(σ) = A + B c``, in scaled pixel space."""
    alpha, beta = timing.profiles(prob.sigmas)
    Q = _rotation_path(prob, alpha, via)
    A = prob.w0 @ Q.transpose(0, 2, 1) + beta[:, None, None] * prob.b
    B = np.eye(3) - Q + beta[:, None, None] * (prob.G - np.eye(3))
    return A @ prob.T_inv.T, prob.T_inv @ B @ prob.T


def _evaluate(
    prob: _Problem, A: np.ndarray, B: np.ndarray, centres: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (C, S, N, 2) with the end blend, and scaled depths (C, S, N), of centres (C, 3)."""
    w = A[None] + np.einsum("sjk,ck->csj", B, centres)[:, :, None, :]
    depth = w[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = w[..., :2] / depth[..., None] + prob.offset[None]
    return uv, depth


def _margins(uv: np.ndarray, depth: np.ndarray, rect: ImageRectangle) -> np.ndarray:
    """Signed distance (px) of every point to the allowed region's edge; -inf behind the camera."""
    u0, u1, v0, v1 = rect.bounds
    m = np.minimum.reduce([uv[..., 0] - u0, u1 - uv[..., 0], uv[..., 1] - v0, v1 - uv[..., 1]])
    return np.where(depth > 0, np.nan_to_num(m, nan=-np.inf), -np.inf)


def visibility_of(planned: np.ndarray, rect: ImageRectangle) -> Visibility:
    """Worst margin (to the image edge, px) and smallest depth of a planned (S, N, 3) trajectory."""
    uv, depth = planned[..., :2], planned[..., 2]
    m = _margins(uv, depth, rect)
    s, i = np.unravel_index(int(np.argmin(m)), m.shape)
    return Visibility(
        worst_margin_px=float(m[s, i]) + rect.margin_px,
        feature=int(i),
        step=int(s),
        min_depth=float(depth.min()),
        behind_camera=bool(np.any(depth <= 0)),
    )


def path_length_px(planned: np.ndarray) -> float:
    """Summed image path of all features (px)."""
    return float(np.linalg.norm(np.diff(planned[..., :2], axis=0), axis=-1).sum())


def _constraints(
    prob: _Problem, A: np.ndarray, B: np.ndarray, rect: ImageRectangle
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows ``L c + k >= n t`` of "inside the rectangle and in front", interior steps only.

    ``u - lo >= 0`` is ``w1 - (lo - σ r_u) w3 >= 0``: linear in ``c`` (``w3 > 0``).
    """
    u0, u1, v0, v1 = rect.bounds
    A, B, off = A[1:-1], B[1:-1], prob.offset[1:-1]
    S, N = A.shape[:2]
    lo_u, hi_u = u0 - off[..., 0], u1 - off[..., 0]
    lo_v, hi_v = v0 - off[..., 1], v1 - off[..., 1]
    ell = np.zeros((S, N, 5, 3))
    ell[..., 0, 0], ell[..., 0, 2] = 1.0, -lo_u
    ell[..., 1, 0], ell[..., 1, 2] = -1.0, hi_u
    ell[..., 2, 1], ell[..., 2, 2] = 1.0, -lo_v
    ell[..., 3, 1], ell[..., 3, 2] = -1.0, hi_v
    ell[..., 4, 2] = 1.0
    k = np.einsum("snrj,snj->snr", ell, A)
    L = np.einsum("snrj,sjk->snrk", ell, B)
    n = np.ones((S, N, 5))
    n[..., 4] = 0.0
    k[..., 4] -= prob.min_depth
    return L.reshape(-1, 3), k.reshape(-1), n.reshape(-1)


def _linprog(
    c: np.ndarray,
    A_ub: np.ndarray,
    b_ub: np.ndarray,
    bounds: list[tuple[float | None, float | None]],
) -> np.ndarray | None:
    """Scipy's HiGHS (without presolve: these programmes are small and dense)."""
    from scipy.optimize import linprog  # lazy: only the search needs scipy.optimize

    res = linprog(
        c, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs", options={"presolve": False}
    )
    return None if res.status != 0 else np.asarray(res.x)


def _closest_feasible_centre(
    L: np.ndarray, k: np.ndarray, n: np.ndarray, c_ref: np.ndarray, T: np.ndarray
) -> np.ndarray | None:
    """The centre nearest ``c_ref`` (L1, normalised space) with ``L c + k >= n SLACK``, or None.

    Cutting planes: the programme starts from the rows of a few waypoints and those
    violated at ``c_ref``, and adds the violated rows until every row holds, so that
    each linear programme stays small.
    """
    T_inv = np.linalg.inv(T)
    Ln = L @ T_inv
    scale = np.maximum(np.abs(Ln).max(axis=1), 1e-12)
    Ln, kn, nn = Ln / scale[:, None], k / scale, SLACK * n / scale
    x_ref = T @ c_ref
    value = Ln @ x_ref + kn - nn
    rows = np.zeros(len(Ln), dtype=bool)
    rows[np.argsort(value)[:64]] = True
    objective = np.r_[0.0, 0.0, 0.0, 1.0, 1.0, 1.0]
    eye = np.eye(3)
    abs_rows = np.block([[eye, -eye], [-eye, -eye]])
    abs_rhs = np.r_[x_ref, -x_ref]
    bounds: list[tuple[float | None, float | None]] = [
        (x - CENTRE_BOX, x + CENTRE_BOX) for x in x_ref
    ] + [(0.0, None)] * 3
    for _ in range(MAX_CUTS):
        A_ub = np.vstack([np.hstack([-Ln[rows], np.zeros((rows.sum(), 3))]), abs_rows])
        b_ub = np.r_[kn[rows] - nn[rows], abs_rhs]
        x = _linprog(objective, A_ub, b_ub, bounds)
        if x is None:
            return None
        value = Ln @ x[:3] + kn - nn
        violated = value < -1e-9
        if not violated.any():
            return np.asarray(T_inv @ x[:3])
        worst = np.argsort(value)[: max(64, int(violated.sum()) // 4)]
        rows[worst[value[worst] < -1e-9]] = True
    # the cuts did not settle: the whole programme
    A_ub = np.vstack([np.hstack([-Ln, np.zeros((len(Ln), 3))]), abs_rows])
    x = _linprog(objective, A_ub, np.r_[kn - nn, abs_rhs], bounds)
    return None if x is None else np.asarray(T_inv @ x[:3])


def _largest_slack_centre(
    L: np.ndarray, k: np.ndarray, n: np.ndarray, c_ref: np.ndarray, T: np.ndarray
) -> np.ndarray | None:
    """The centre of largest slack ``t`` (``L c + k >= n t``, px times depth) near ``c_ref``.

    Only for the message when no centre is in view: how close the family comes.
    """
    T_inv = np.linalg.inv(T)
    Ln = L @ T_inv
    scale = np.maximum(np.abs(Ln).max(axis=1), 1e-12)
    A_ub = np.hstack([-Ln, n[:, None]]) / scale[:, None]
    x_ref = T @ c_ref
    bounds: list[tuple[float | None, float | None]] = [
        (x - REPORT_BOX, x + REPORT_BOX) for x in x_ref
    ] + [(None, 1e4)]
    x = _linprog(np.array([0.0, 0.0, 0.0, -1.0]), A_ub, k / scale, bounds)
    return None if x is None else np.asarray(T_inv @ x[:3])


def _planned(prob: _Problem, A: np.ndarray, B: np.ndarray, centre: np.ndarray) -> np.ndarray:
    uv, depth = _evaluate(prob, A, B, centre[None])
    out = np.empty((*uv.shape[1:3], 3))
    out[..., :2], out[..., 2] = uv[0], depth[0]
    if prob.sigmas[0] == 0:
        out[0, :, :2] = prob.initial_points
    if prob.sigmas[-1] == 1:
        out[-1, :, :2] = prob.desired_points
    return out


def plan_in_view(
    arrays: PlanArrays,
    sigmas: np.ndarray,
    rect: ImageRectangle,
    rotations: dict[str, np.ndarray] | None = None,
    ids: np.ndarray | None = None,
) -> KeptInViewPlan:
    """The default plan if it stays in ``rect``, else the shortest rigid plan that does.

    Searches the centre (any 3-vector, by one linear programme per family), the timings
    :data:`TIMINGS` and, if none of them has an in-view centre, via orientations built
    from ``rotations`` (``G0r``, ``G0r2`` in pixels, as in the params file). Every plan
    ends exactly on the observed images (the residual of eq. 24 blended in as ``σ r``).

    Args:
        arrays: what the plan is computed from (``Params.arrays()``, :func:`plan_arrays`).
        sigmas: (S,) from 0 to 1.
        rect: the image the features must stay in.
        rotations: the learning rotations by role, pixels (for the via poses).
        ids: the feature ids, for messages only.

    Raises:
        StageError: no plan of the family stays in view; the message names the feature,
            the step and how many px the best plan came outside.
    """
    if len(sigmas) < 2 or sigmas[0] != 0 or sigmas[-1] != 1:
        msg = "sigmas must run from 0 to 1"
        raise InputError(msg)
    prob = _problem(arrays, sigmas, rotations or {})
    names = np.arange(len(arrays["initial_points"])) if ids is None else np.asarray(ids)
    c_default = np.asarray(arrays["g0"], dtype=float)

    if _angle(prob.G) > MAX_ANGLE_RAD:
        msg = "the desired rotation is 180 deg: its geodesic is not unique; add a waypoint pose"
        raise DegenerateGeometryError(msg)
    A, B = _affine_plan(prob, SYNCHRONOUS, None)
    default = _planned(prob, A, B, c_default)
    default_vis = visibility_of(default, rect)
    default_len = path_length_px(default)
    if _inside(default_vis, rect):
        # exactly what the plan without the search writes
        default = plan_image_trajectory(sigmas=sigmas, **arrays)
        return KeptInViewPlan(
            planned=default,
            choice=PlanChoice(c_default, SYNCHRONOUS),
            visibility=default_vis,
            path_length_px=default_len,
            default_visibility=default_vis,
            default_path_length_px=default_len,
            searched=False,
        )
    ends = np.stack([default[0], default[-1]])
    ends_vis = visibility_of(ends, rect)
    if not _inside(ends_vis, rect):
        role = "initial" if ends_vis.step == 0 else "desired"
        msg = (
            f"no plan can keep the features in view: feature id {names[ends_vis.feature]} is "
            f"{rect.margin_px - ends_vis.worst_margin_px:.3g} px outside the "
            f"{rect.width}x{rect.height} image less {rect.margin_px:g} px in the observed "
            f"{role} image itself (a smaller margin or a larger image is needed)"
        )
        raise StageError(msg)

    best: tuple[float, PlanChoice, np.ndarray, float] | None = None
    closest: tuple[float, PlanChoice, np.ndarray] | None = None
    feasible: list[str] = []
    misses: list[
        tuple[Timing, ViaPose | None, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    ] = []
    candidates = 0
    families: list[tuple[Timing, ViaPose | None]] = [(t, None) for t in TIMINGS]
    for stage in (0, 1):
        if stage == 1:
            if best is not None:
                break
            vias = _via_poses("rotated" in prob.rotations, "rotated2" in prob.rotations)
            families = [(t, v) for v in vias for t in (SYNCHRONOUS, ROTATE_FIRST, TRANSLATE_FIRST)]
        for timing, via in families:
            try:
                A, B = _affine_plan(prob, timing, via)
            except DegenerateGeometryError:
                continue
            candidates += 1
            L, k, n = _constraints(prob, A, B, rect)
            centre = _closest_feasible_centre(L, k, n, c_default, prob.T)
            if centre is None:
                if stage == 0:
                    misses.append((timing, via, A, B, L, k, n))
                continue
            planned = _planned(prob, A, B, centre)
            if not _inside(visibility_of(planned, rect), rect):
                continue
            feasible.append(timing.name if via is None else f"{timing.name} via {via.name}")
            length = path_length_px(planned)
            if best is None or length < best[0]:
                best = (length, PlanChoice(centre, timing, via), planned, 0.0)
    if best is None:
        # how close the direct geodesics came (only now: these programmes are the large ones)
        for timing, via, A, B, L, k, n in misses:
            miss = _largest_slack_centre(L, k, n, c_default, prob.T)
            if miss is not None:
                planned = _planned(prob, A, B, miss)
                margin = visibility_of(planned, rect).worst_margin_px
                if closest is None or margin > closest[0]:
                    closest = (margin, PlanChoice(miss, timing, via), planned)
        if closest is None:
            msg = (
                "no plan of the family keeps every feature in front of the camera "
                f"(default plan: feature id {names[default_vis.feature]} at step "
                f"{default_vis.step}); plan with a smaller rotation or add a waypoint"
            )
            raise StageError(msg)
        vis = visibility_of(closest[2], rect)
        if default_vis.worst_margin_px > vis.worst_margin_px:
            vis, label = default_vis, "the default plan"
        else:
            c = closest[1]
            label = f"{c.timing.name}" + ("" if c.via is None else f" via {c.via.name}")
        where = (
            f"feature id {names[vis.feature]} behind the camera"
            if vis.behind_camera
            else f"feature id {names[vis.feature]} {rect.margin_px - vis.worst_margin_px:.3g} px "
            "outside"
        )
        msg = (
            f"no rigid plan keeps every feature in the {rect.width}x{rect.height} image less "
            f"{rect.margin_px:g} px: the closest ({label}) has {where} at step {vis.step} "
            f"(searched {candidates} timings/via poses over every centre)"
        )
        raise StageError(msg)
    length, choice, planned, _ = best
    vis = visibility_of(planned, rect)
    if not _inside(vis, rect):  # the final check on the very numbers written
        msg = f"internal: the chosen plan leaves the image by {-vis.worst_margin_px:.3g} px"
        raise StageError(msg)
    return KeptInViewPlan(
        planned=planned,
        choice=choice,
        visibility=vis,
        path_length_px=path_length_px(planned),
        default_visibility=default_vis,
        default_path_length_px=default_len,
        searched=True,
        candidates=candidates,
        feasible=feasible,
    )


def plan_reconstruction_in_view(
    rec: ProjectiveReconstruction, sigmas: np.ndarray, rect: ImageRectangle
) -> KeptInViewPlan:
    """:func:`plan_in_view` of a reconstruction (its learning rotations give the via poses)."""
    return plan_in_view(plan_arrays(rec), sigmas, rect, rec.pixel_rotations(), rec.ids)


def _inside(vis: Visibility, rect: ImageRectangle) -> bool:
    return not vis.behind_camera and vis.worst_margin_px >= rect.margin_px
