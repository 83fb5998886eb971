"""Real lenses: the distortion models of ROS ``sensor_msgs/CameraInfo`` (pure numerics, no I/O).

The paper's method (§2, eq. 1–10) assumes a pinhole camera ``p = K X / z``. A real lens
maps the pinhole's normalised point ``x = K⁻¹ p`` (the ideal ray, ``x = (X1/X3, X2/X3)``) to
a distorted one ``x_d = d(x)``, and the sensor records ``K [x_d; 1]``. Models, with the
coefficient order of CameraInfo's ``D`` (and OpenCV's):

- ``plumb_bob``: ``D = [k1, k2, p1, p2, k3]``, Brown–Conrady radial + tangential,
  ``x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + [2 p1 x y + p2 (r² + 2x²); p1 (r² + 2y²) + 2 p2 x y]``;
- ``rational_polynomial``: ``D = [k1, k2, p1, p2, k3, k4, k5, k6]``, the radial factor
  ``(1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)``;
- ``equidistant``: ``D = [k1, k2, k3, k4]``, Kannala–Brandt (OpenCV's ``fisheye``):
  ``θ = atan r``, ``θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)``, ``x_d = (θ_d / r) x``.

``K`` may have skew (the paper's example has): pixels are normalised with ``K⁻¹`` here,
never by OpenCV, whose models ignore ``K[0, 1]`` (docs/pitfalls.md). Undistortion is a
vectorised Newton iteration on the analytic 2x2 Jacobian, converged to 1e-13 in normalised
units (well below 1e-6 px for any sensor); it is only defined inside the *valid radius*, where
the radial map is still increasing (beyond it two rays give the same pixel).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal, get_args

import numpy as np

from vplan_cli.errors import DegenerateGeometryError, InputError

DistortionModel = Literal["plumb_bob", "rational_polynomial", "equidistant"]
DISTORTION_MODELS: tuple[DistortionModel, ...] = get_args(DistortionModel)

COEFFICIENTS: dict[DistortionModel, int] = {
    "plumb_bob": 5,
    "rational_polynomial": 8,
    "equidistant": 4,
}
"""Length of ``D`` per model (a shorter ``D`` is padded with zeros, as OpenCV does)."""


class DistortionTerms(StrEnum):
    """The radial lens terms the refinement can estimate (core/lens_refinement.py)."""

    k1 = "k1"
    k1k2 = "k1k2"


NEWTON_TOLERANCE = 1e-13
"""Undistortion stops when the Newton step is below this (normalised units)."""

NEWTON_ITERATIONS = 60

RADIUS_SEARCH = 20.0
"""Largest normalised radius searched for the end of the valid region (≈ 87° off axis)."""


def _radial_plumb(D: np.ndarray, r2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The radial factor ``a(r²)`` of plumb_bob / rational_polynomial and ``da/d(r²)``."""
    k1, k2, _, _, k3, k4, k5, k6 = D
    num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
    dnum = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    dden = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2)
    return num / den, (dnum * den - num * dden) / den**2


def _theta_d(D: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``θ_d(θ)`` of the equidistant model and its derivative."""
    k1, k2, k3, k4 = D
    t2 = theta * theta
    poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
    dpoly = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
    return theta * poly, dpoly


@dataclass(frozen=True)
class Lens:
    """A camera with a real lens: intrinsics ``K`` (skew allowed) and a distortion model.

    Attributes:
        K: (3, 3) upper triangular intrinsics, ``K33 = 1``.
        model: the CameraInfo ``distortion_model``.
        D: the coefficients, CameraInfo order (padded to the model's length).
    """

    K: np.ndarray
    model: DistortionModel
    D: np.ndarray
    valid_radius: float = field(init=False)
    """Normalised radius up to which the radial map increases (``inf`` when it always does)."""

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=float)
        if K.shape != (3, 3) or K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
            msg = "lens: K must be upper triangular with K[2] = [0, 0, 1]"
            raise InputError(msg)
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            msg = "lens: K must have positive focal lengths"
            raise InputError(msg)
        if self.model not in COEFFICIENTS:
            msg = f"lens: unknown distortion model {self.model!r} (known: {DISTORTION_MODELS})"
            raise InputError(msg)
        n = COEFFICIENTS[self.model]
        D = np.asarray(self.D, dtype=float).ravel()
        if len(D) > n and not np.any(D[n:]):  # drivers pad D with zeros (e.g. 8 for plumb_bob)
            D = D[:n]
        if len(D) > n or not np.all(np.isfinite(D)):
            msg = (
                f"lens: {self.model} takes at most {n} finite coefficients (more only when "
                f"zero), got {len(D)}"
            )
            raise InputError(msg)
        D = np.concatenate([D, np.zeros(n - len(D))])
        if self.model == "plumb_bob":
            D = np.concatenate([D, np.zeros(3)])  # k4 = k5 = k6 = 0: the rational form
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "D", D)
        object.__setattr__(self, "valid_radius", self._valid_radius())

    # ----------------------------------------------------------------- normalised plane
    @property
    def is_pinhole(self) -> bool:
        """The lens is an ideal pinhole (an equidistant lens never is: ``θ_d = θ`` still bends)."""
        return self.model != "equidistant" and not np.any(self.D)

    def coefficients(self) -> list[float]:
        """``D`` as CameraInfo gives it for this model."""
        return [float(d) for d in self.D[: COEFFICIENTS[self.model]]]

    def _radial_map(self, r: np.ndarray) -> np.ndarray:
        """Distorted radius of a ray at normalised radius ``r`` (radial terms only)."""
        if self.model == "equidistant":
            return _theta_d(self.D, np.arctan(r))[0]
        return np.asarray(r * _radial_plumb(self.D, r * r)[0])

    def _valid_radius(self) -> float:
        if self.is_pinhole:
            return float("inf")

        def first_bad(r: np.ndarray) -> int | None:
            with np.errstate(all="ignore"):
                g = self._radial_map(r)
                ok = (np.diff(g) > 0) & np.isfinite(g[1:])
                if self.model != "equidistant":
                    D = self.D
                    ok &= 1.0 + r[1:] ** 2 * (D[5] + r[1:] ** 2 * (D[6] + r[1:] ** 2 * D[7])) > 0
            bad = np.flatnonzero(~ok)
            return None if bad.size == 0 else int(bad[0])

        r = np.linspace(0.0, RADIUS_SEARCH, 4001)
        i = first_bad(r)
        if i is None:
            return float("inf")
        fine = np.linspace(r[max(i - 1, 0)], r[i + 1], 4001)  # refine the bracket
        j = first_bad(fine)
        return float(fine[j] if j is not None else r[i])

    def distort_normalised(self, x: np.ndarray) -> np.ndarray:
        """``x_d = d(x)`` for (N, 2) normalised points."""
        return self._distort_and_jacobian(np.asarray(x, dtype=float), jacobian=False)[0]

    def normalised_jacobian(self, x: np.ndarray) -> np.ndarray:
        """``∂x_d/∂x``: (N, 2, 2) at (N, 2) normalised points."""
        J = self._distort_and_jacobian(np.asarray(x, dtype=float), jacobian=True)[1]
        assert J is not None
        return J

    def _distort_and_jacobian(
        self, x: np.ndarray, jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        X, Y = x[:, 0], x[:, 1]
        r2 = X * X + Y * Y
        J = np.empty((len(x), 2, 2)) if jacobian else None
        if self.model == "equidistant":
            r = np.sqrt(r2)
            theta = np.arctan(r)
            td, dtd = _theta_d(self.D, theta)
            small = r < 1e-8
            safe = np.where(small, 1.0, r)
            s = np.where(small, 1.0, td / safe)
            xd = x * s[:, None]
            if J is not None:
                # ds/dr / r; limit 2 (k1 - 1/3) at r -> 0 (s = 1 + (k1 - 1/3) r² + ...)
                ds_r = np.where(
                    small,
                    2.0 * (self.D[0] - 1.0 / 3.0),
                    (dtd / (1.0 + r2) * safe - td) / safe**3,
                )
                J[:] = s[:, None, None] * np.eye(2)
                J += ds_r[:, None, None] * x[:, :, None] * x[:, None, :]
            return xd, J
        p1, p2 = self.D[2], self.D[3]
        a, da = _radial_plumb(self.D, r2)
        xd = np.empty_like(x)
        xd[:, 0] = X * a + 2.0 * p1 * X * Y + p2 * (r2 + 2.0 * X * X)
        xd[:, 1] = Y * a + p1 * (r2 + 2.0 * Y * Y) + 2.0 * p2 * X * Y
        if J is not None:
            J[:, 0, 0] = a + 2.0 * X * X * da + 2.0 * p1 * Y + 6.0 * p2 * X
            J[:, 0, 1] = 2.0 * X * Y * da + 2.0 * p1 * X + 2.0 * p2 * Y
            J[:, 1, 0] = 2.0 * X * Y * da + 2.0 * p1 * X + 2.0 * p2 * Y
            J[:, 1, 1] = a + 2.0 * Y * Y * da + 6.0 * p1 * Y + 2.0 * p2 * X
        return xd, J

    def undistort_normalised(self, xd: np.ndarray) -> np.ndarray:
        """``x = d⁻¹(x_d)`` for (N, 2) distorted normalised points (Newton, vectorised).

        Raises:
            DegenerateGeometryError: a point lies beyond the image of the valid radius, or
                the iteration does not converge there.
        """
        xd = np.asarray(xd, dtype=float)
        if self.is_pinhole or len(xd) == 0:
            return xd.copy()
        self._check_distorted_radius(xd)
        x = xd.copy()
        active = np.ones(len(x), dtype=bool)
        for _ in range(NEWTON_ITERATIONS):
            xa = x[active]
            f, J = self._distort_and_jacobian(xa, jacobian=True)
            assert J is not None
            step = np.linalg.solve(J, (f - xd[active])[:, :, None])[:, :, 0]
            # keep inside the valid radius: halve steps that would leave it
            new = xa - step
            over = np.hypot(new[:, 0], new[:, 1]) >= self.valid_radius
            while np.any(over):
                step[over] *= 0.5
                new[over] = xa[over] - step[over]
                over = np.hypot(new[:, 0], new[:, 1]) >= self.valid_radius
            x[active] = new
            done = np.abs(step).max(axis=1) < NEWTON_TOLERANCE
            idx = np.flatnonzero(active)
            active[idx[done]] = False
            if not active.any():
                break
        residual = np.abs(self.distort_normalised(x) - xd).max(axis=1)
        if not np.all(residual < 1e3 * NEWTON_TOLERANCE) or not np.all(np.isfinite(x)):
            bad = int(np.argmax(np.where(np.isfinite(residual), residual, np.inf)))
            msg = (
                f"lens: undistortion of point {bad} did not converge (residual "
                f"{residual[bad]:.3g} normalised units): the point lies where the lens model "
                "folds over; check the distortion coefficients"
            )
            raise DegenerateGeometryError(msg)
        return x

    def _check_distorted_radius(self, xd: np.ndarray) -> None:
        if not np.isfinite(self.valid_radius):
            return
        limit = float(self._radial_map(np.array([self.valid_radius]))[0])
        rd = np.hypot(xd[:, 0], xd[:, 1])
        # the tangential terms shift the limit slightly; Newton's residual check catches the rest
        if np.any(rd >= limit):
            bad = int(np.argmax(rd))
            msg = (
                f"lens: a distorted point at normalised radius {rd[bad]:.4g} lies beyond the "
                f"lens model's valid region (radius {limit:.4g}, where the radial map stops "
                "increasing): the distortion coefficients do not describe this part of the image"
            )
            raise DegenerateGeometryError(msg)

    def check_valid(self, x: np.ndarray, what: str) -> None:
        """Raise when undistorted normalised points (N, 2) lie beyond the valid radius.

        Raises:
            DegenerateGeometryError: naming ``what`` and the radius.
        """
        r = np.hypot(x[:, 0], x[:, 1])
        if np.any(r >= self.valid_radius):
            msg = (
                f"{what}: a point at normalised radius {r.max():.4g} lies beyond the lens "
                f"model's valid radius {self.valid_radius:.4g} (where the distortion folds over)"
            )
            raise DegenerateGeometryError(msg)

    # ----------------------------------------------------------------- pixels
    def normalise(self, uv: np.ndarray) -> np.ndarray:
        """``K⁻¹ [u, v, 1]`` without the last coordinate: (N, 2) (skew handled)."""
        uv = np.asarray(uv, dtype=float)
        K = self.K
        y = (uv[:, 1] - K[1, 2]) / K[1, 1]
        x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.column_stack([x, y])

    def to_pixels(self, x: np.ndarray) -> np.ndarray:
        """``K [x, 1]`` without the last coordinate: (N, 2)."""
        K = self.K
        return np.column_stack(
            [K[0, 0] * x[:, 0] + K[0, 1] * x[:, 1] + K[0, 2], K[1, 1] * x[:, 1] + K[1, 2]]
        )

    def distort(self, uv: np.ndarray) -> np.ndarray:
        """Real (distorted) pixels of ideal pinhole pixels (N, 2)."""
        return self.to_pixels(self.distort_normalised(self.normalise(uv)))

    def undistort(self, uv: np.ndarray) -> np.ndarray:
        """Ideal pinhole pixels (N, 2) of real (distorted) pixels (N, 2).

        Raises:
            DegenerateGeometryError: see :meth:`undistort_normalised`.
        """
        return self.to_pixels(self.undistort_normalised(self.normalise(uv)))

    def pixel_jacobian(self, uv: np.ndarray) -> np.ndarray:
        """``∂p_d/∂p``: (N, 2, 2), the real pixels' derivative by the ideal pixels ``uv``.

        ``A J_d(K⁻¹p) A⁻¹`` with ``A = K[:2, :2]`` (the affine part of ``K``).
        """
        A = self.K[:2, :2]
        return np.asarray(A @ self.normalised_jacobian(self.normalise(uv)) @ np.linalg.inv(A))


def pinhole(K: np.ndarray) -> Lens:
    """A lens without distortion."""
    return Lens(np.asarray(K, dtype=float), "plumb_bob", np.zeros(5))


def radial_lens(K: np.ndarray, k: np.ndarray) -> Lens:
    """A plumb_bob lens with radial terms ``k1`` (and ``k2``) only."""
    D = np.zeros(5)
    D[: len(k)] = k
    return Lens(np.asarray(K, dtype=float), "plumb_bob", D)


def undistort_images(
    lens: Lens, images: dict[str, dict[int, tuple[float, float]]]
) -> dict[str, dict[int, tuple[float, float]]]:
    """Per role, id -> ideal pinhole pixels of the recorded (distorted) points.

    Raises:
        DegenerateGeometryError: a point lies beyond the lens model's valid region.
    """
    out = {}
    for role, points in images.items():
        ids = list(points)
        uv = np.array([points[i] for i in ids], dtype=float).reshape(-1, 2)
        try:
            ideal = lens.undistort(uv)
        except DegenerateGeometryError as err:
            msg = f"images.{role}: {err.message}"
            raise DegenerateGeometryError(msg) from None
        out[role] = {i: (float(p[0]), float(p[1])) for i, p in zip(ids, ideal, strict=True)}
    return out


def distort_path(lens: Lens, uv: np.ndarray) -> np.ndarray:
    """Real pixels of planned ideal pixels (..., 2) (the waypoints a controller regulates).

    Raises:
        DegenerateGeometryError: a waypoint lies beyond the lens model's valid radius.
    """
    flat = np.asarray(uv, dtype=float).reshape(-1, 2)
    lens.check_valid(lens.normalise(flat), "planned waypoints")
    return lens.distort(flat).reshape(np.shape(uv))
