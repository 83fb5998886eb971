"""Small geometric helpers: skew matrices, rigid transforms, projection, normalisation."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from vplan_cli.errors import DegenerateGeometryError


def skew(a: np.ndarray) -> np.ndarray:
    """``[a]x`` of §3, for a (3,) vector or a stack (..., 3)."""
    a = np.asarray(a, dtype=float)
    out = np.zeros((*a.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -a[..., 2], a[..., 1]
    out[..., 1, 0], out[..., 1, 2] = a[..., 2], -a[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -a[..., 1], a[..., 0]
    return out


def transform(R: ArrayLike, t: ArrayLike) -> np.ndarray:
    """The 4x4 matrix of rotation R and translation t."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    R, t = T[:3, :3], T[:3, 3]
    return transform(R.T, -R.T @ t)


def rotation_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (rad)."""
    from scipy.spatial.transform import Rotation  # lazy: scipy.spatial costs ~0.2 s to import

    return np.asarray(Rotation.from_rotvec(rotvec).as_matrix())


def orthonormalise(R: np.ndarray) -> np.ndarray:
    """The rotation nearest R in the Frobenius norm (SVD), det +1."""
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return np.asarray(U @ D @ Vt)


def rotation_angle(R: np.ndarray) -> float:
    """Geodesic angle of a rotation matrix (rad)."""
    from scipy.spatial.transform import Rotation

    return float(np.linalg.norm(Rotation.from_matrix(orthonormalise(R)).as_rotvec()))


def rotation_angle_from_eigenvalues(eig: np.ndarray) -> float:
    """θ of eq. (25)/(27) from the eigenvalues ``s, s e^{±jθ}`` of a projective rotation.

    The largest eigenvalue argument, rad in [0, π].
    """
    return float(np.max(np.abs(np.angle(eig))))


def homogeneous(uv: np.ndarray) -> np.ndarray:
    """(..., 2) pixels to (..., 3) homogeneous points with last coordinate 1."""
    return np.concatenate([uv, np.ones((*uv.shape[:-1], 1))], axis=-1)


def dehomogenise(w: np.ndarray) -> np.ndarray:
    """``u = w1/w3, v = w2/w3`` (eq. 29) for (..., 3) vectors."""
    out: np.ndarray = w[..., :2] / w[..., 2:3]
    return out


def project(K: np.ndarray, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels and depths of camera-frame points, ``z p = K X`` (eq. 8), skew included.

    Raises:
        DegenerateGeometryError: a point is not in front of the camera.
    """
    w = points_cam @ K.T
    z = w[..., 2]
    if np.any(z <= 0):
        msg = f"{int(np.sum(z <= 0))} feature point(s) are behind the camera"
        raise DegenerateGeometryError(msg)
    return dehomogenise(w), z


def normalising_similarity(uv: np.ndarray) -> np.ndarray:
    """Hartley's conditioning similarity: centroid to the origin, mean distance sqrt(2).

    Args:
        uv: (M, 2) pixel coordinates (all images together).

    Returns:
        T (3x3) with last row [0, 0, 1], so that depths are unchanged: ``z (T p) = T (z p)``.
    """
    centre = uv.mean(axis=0)
    spread = float(np.linalg.norm(uv - centre, axis=1).mean())
    s = np.sqrt(2.0) / spread if spread > 0 else 1.0
    return np.array([[s, 0.0, -s * centre[0]], [0.0, s, -s * centre[1]], [0.0, 0.0, 1.0]])


def homography_residual_px(src: np.ndarray, dst: np.ndarray) -> float:
    """RMS transfer error (px) of the best homography ``dst ~ H src`` (normalised DLT).

    Args:
        src: (N, 2) pixels, N >= 4.
        dst: (N, 2) the pixels matched to ``src``.
    """
    Ts, Td = normalising_similarity(src), normalising_similarity(dst)
    a, b = homogeneous(src) @ Ts.T, homogeneous(dst) @ Td.T
    A = np.zeros((2 * len(a), 9))
    A[0::2, 3:6] = -b[:, 2:3] * a
    A[0::2, 6:9] = b[:, 1:2] * a
    A[1::2, 0:3] = b[:, 2:3] * a
    A[1::2, 6:9] = -b[:, 0:1] * a
    H = np.linalg.inv(Td) @ np.linalg.svd(A, full_matrices=False)[2][-1].reshape(3, 3) @ Ts
    mapped = homogeneous(src) @ H.T
    return float(np.sqrt(np.mean(np.sum((dehomogenise(mapped) - dst) ** 2, axis=1))))
