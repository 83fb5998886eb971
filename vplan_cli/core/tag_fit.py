"""Photometric fit of a tag's known code pattern: the fallback of the edge refinement.

Where :func:`vplan_cli.core.detection.refine_by_edges` finds no usable edge (small, heavily
blurred tags whose cells are 2-3 px across and whose blur spans most of a cell), the tag's
corners are fitted directly to the pixels: the tag's 8x8 code (its id is known from the
decoding) is rendered through the homography of the four corners, blurred by a Gaussian of
sigma ``s`` px, between a black and a white level with a linear shading, and the corners,
``s`` and the levels are fitted by least squares to the image inside the black square plus
half a cell of the quiet zone (the black border's outer edge lies there).

The blurred pattern is smooth in the parameters: each cell edge is an ``erf`` of its
signed distance, ``Phi((x - x_k) / (s |grad x|))`` with ``x`` the pixel's tag coordinate
(through the inverse homography) and ``|grad x|`` its image gradient, so the step across
an edge is the exact blurred step of the locally affine map; a cell is the product of its
two 1-D steps (exact for an axis-aligned blur, close at the corners otherwise).

Pixel convention: integer ``(u, v)`` is the centre of pixel ``(row v, column u)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vplan_cli.errors import DegenerateGeometryError

FIT_MARGIN_CELLS = 0.5
"""Quiet-zone band fitted outside the black square, in cells (the quiet zone is one cell;
beyond it the surround is unknown)."""

FIT_MAX_SHIFT_CELLS = 1.0
"""A fitted corner further than this from its start (cells, at least 1 px) is refused."""

FIT_MAX_RESIDUAL_NOISE = 3.0
"""The fit's RMS residual may be at most this many times the image noise (estimated on
the tag's bounding box), or :data:`FIT_MAX_RESIDUAL_CONTRAST` of the contrast."""

FIT_MAX_RESIDUAL_CONTRAST = 0.08
"""See :data:`FIT_MAX_RESIDUAL_NOISE`."""


@dataclass(frozen=True)
class PatternFit:
    """Result of :func:`fit_tag_pattern`.

    Attributes:
        corners: (4, 2) fitted corners, or the start corners when the fit was refused.
        failure: why it was refused, or None.
        sigma_px: the fitted blur sigma (px).
        rms: RMS residual (grey levels).
        noise: the image noise estimated near the tag (grey levels).
    """

    corners: np.ndarray
    failure: str | None
    sigma_px: float = float("nan")
    rms: float = float("nan")
    noise: float = float("nan")


def _homography(corners: np.ndarray) -> np.ndarray:
    from vplan_cli.core.detection import square_homography

    return square_homography(corners)


def image_noise(window: np.ndarray) -> float:
    """Gaussian noise sigma of an image window (Immerkaer's Laplacian-difference estimate)."""
    from scipy.ndimage import convolve

    if min(window.shape) < 3:
        return 0.0
    kernel = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])
    response = convolve(np.asarray(window, float), kernel, mode="nearest")[1:-1, 1:-1]
    return float(np.sqrt(np.pi / 2.0) / 6.0 * np.mean(np.abs(response)))


def _basis(corners: np.ndarray, sigma: float, darkness: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, 5) model terms at pixels ``uv``: 1, x - 1/2, y - 1/2, -dark, -surround.

    The grey level is their combination with (white, shading x, shading y, contrast, drop):
    ``dark`` is the blurred black of the code's cells, ``surround`` the blurred indicator of
    beyond the one-cell quiet zone.
    """
    from scipy.special import ndtr

    G = np.linalg.inv(_homography(corners))
    h = uv @ G[:, :2].T + G[:, 2]
    w = h[:, 2]
    x, y = h[:, 0] / w, h[:, 1] / w
    # blur sigma in tag units across x- and y-edges: sigma times the coordinates' gradients
    sx = sigma * np.hypot(G[0, 0] - x * G[2, 0], G[0, 1] - x * G[2, 1]) / np.abs(w)
    sy = sigma * np.hypot(G[1, 0] - y * G[2, 0], G[1, 1] - y * G[2, 1]) / np.abs(w)
    n = darkness.shape[0]
    k = np.arange(n + 1) / n
    ex = ndtr((x[:, None] - k[None, :]) / sx[:, None])
    ey = ndtr((y[:, None] - k[None, :]) / sy[:, None])
    bx = ex[:, :-1] - ex[:, 1:]  # (N, n): inside column i
    by = ey[:, :-1] - ey[:, 1:]
    dark = np.einsum("ni,ji,nj->n", bx, darkness, by)
    q = 1.0 / n
    zone = (ndtr((x + q) / sx) - ndtr((x - 1 - q) / sx)) * (
        ndtr((y + q) / sy) - ndtr((y - 1 - q) / sy)
    )
    return np.column_stack([np.ones_like(x), x - 0.5, y - 0.5, -dark, zone - 1.0])


def render_pattern(params: np.ndarray, darkness: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Blurred model grey levels at pixels ``uv`` (N, 2).

    ``params``: 8 corner coordinates, sigma (px), white level, contrast, shading in x and
    y (grey per tag side), the drop from white to the surround beyond the quiet zone;
    ``darkness`` (8, 8): 1 where a cell is black (row y, column x).
    """
    sigma, white, contrast, gx, gy, drop = params[8:14]
    levels = np.array([white, gx, gy, contrast, drop])
    return np.asarray(_basis(params[:8].reshape(4, 2), sigma, darkness, uv) @ levels)


def _tag_pixels(
    img: np.ndarray, start: np.ndarray, n: int
) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int, int]] | str:
    """Pixels (N, 2) and values of the black square plus the fitted margin, and the window."""
    from vplan_cli.core.detection import _map

    try:
        H = _homography(start)
    except DegenerateGeometryError:
        return "degenerate corners"
    m = FIT_MARGIN_CELLS / n
    outline = _map(H, np.array([[-m, -m], [1 + m, -m], [1 + m, 1 + m], [-m, 1 + m]]))
    u0, v0 = np.floor(outline.min(axis=0)).astype(int) - 1
    u1, v1 = np.ceil(outline.max(axis=0)).astype(int) + 2
    rows, cols = img.shape
    u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, cols), min(v1, rows)
    if u1 - u0 < 4 or v1 - v0 < 4:
        return "the tag is outside the image"
    uu, vv = np.meshgrid(np.arange(u0, u1, dtype=float), np.arange(v0, v1, dtype=float))
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    G = np.linalg.inv(H)
    h = uv @ G[:, :2].T + G[:, 2]
    xy = h[:, :2] / h[:, 2:3]
    w_centre = G[2] @ np.append(start.mean(axis=0), 1.0)
    inside = np.all((xy >= -m) & (xy <= 1 + m), axis=1) & (h[:, 2] * w_centre > 0)
    uv = uv[inside]
    if len(uv) < 40:
        return "too few pixels"
    values = img[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    return uv, values, (int(u0), int(v0), int(u1), int(v1))


def blur_estimate(image: np.ndarray, corners: np.ndarray, tag_id: int) -> float:
    """The blur sigma (px) of the pattern model with the corners held.

    The levels by linear least squares per sigma: a cheap first look before
    :func:`fit_tag_pattern`; nan if the tag has too few pixels.
    """
    from scipy.optimize import minimize_scalar

    from vplan_cli.core.rendering import tag_pattern

    img = np.asarray(image, dtype=float)
    start = np.asarray(corners, dtype=float)
    darkness = (tag_pattern(tag_id, border_cells=0) < 128).astype(float)
    got = _tag_pixels(img, start, darkness.shape[0])
    if isinstance(got, str):
        return float("nan")
    uv, values, _ = got
    cell = float(np.mean(np.linalg.norm(start - np.roll(start, -1, 0), axis=1))) / darkness.shape[0]

    def cost(sigma: float) -> float:
        A = _basis(start, sigma, darkness, uv)
        levels = np.linalg.lstsq(A, values, rcond=None)[0]
        return float(np.sum((A @ levels - values) ** 2))

    found = minimize_scalar(
        cost, bounds=(0.05, 3.0 * cell + 1.0), method="bounded", options={"xatol": 0.01}
    )
    return float(found.x)


def fit_tag_pattern(image: np.ndarray, corners: np.ndarray, tag_id: int) -> PatternFit:
    """Corners of tag ``tag_id`` fitted photometrically, started from ``corners`` (4, 2).

    Returns the fitted corners, or the start corners with the reason the fit was refused
    (not converged, residual above the image noise, corners moved more than
    :data:`FIT_MAX_SHIFT_CELLS`, the code misread, degenerate geometry).
    """
    from scipy.optimize import least_squares

    from vplan_cli.core.detection import MAX_MISREAD_CELLS
    from vplan_cli.core.rendering import tag_pattern

    img = np.asarray(image, dtype=float)
    start = np.asarray(corners, dtype=float)
    code = tag_pattern(tag_id, border_cells=0)
    n = code.shape[0]
    darkness = (code < 128).astype(float)
    got = _tag_pixels(img, start, n)
    if isinstance(got, str):
        return PatternFit(start, f"photometric fit: {got}")
    uv, values, (u0, v0, u1, v1) = got
    side = float(np.mean(np.linalg.norm(start - np.roll(start, -1, 0), axis=1)))
    cell = side / n
    # variable projection: the levels are linear, solved per evaluation; the corners and
    # sigma are the nonlinear parameters
    p0 = np.concatenate([start.ravel(), [0.3 * cell + 0.3]])
    lower = np.concatenate([start.ravel() - 2 * cell - 2, [0.05]])
    upper = np.concatenate([start.ravel() + 2 * cell + 2, [3.0 * cell + 1]])

    def levels_of(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        A = _basis(p[:8].reshape(4, 2), float(p[8]), darkness, uv)
        return A, np.linalg.lstsq(A, values, rcond=None)[0]

    def residuals(p: np.ndarray) -> np.ndarray:
        A, levels = levels_of(p)
        return np.asarray(A @ levels - values)

    try:
        result = least_squares(
            residuals, p0, bounds=(lower, upper), x_scale=0.1, method="trf", max_nfev=200
        )
        _, lv = levels_of(result.x)
    except (np.linalg.LinAlgError, DegenerateGeometryError, ValueError):
        return PatternFit(start, "photometric fit: degenerate corners during the fit")
    # (corners, sigma, white, contrast, shading x, shading y, drop), as render_pattern
    params = np.concatenate([result.x, [lv[0], lv[3], lv[1], lv[2], lv[4]]])
    fitted = result.x[:8].reshape(4, 2)
    sigma = float(result.x[8])
    rms = float(np.sqrt(np.mean(result.fun**2)))
    noise = image_noise(img[v0:v1, u0:u1])
    contrast = float(params[10])

    def refuse(why: str) -> PatternFit:
        return PatternFit(start, f"photometric fit: {why}", sigma, rms, noise)

    if result.status <= 0:
        return refuse("did not converge")
    if contrast < 5.0 * max(noise, 1.0):
        return refuse(f"contrast {contrast:.1f} grey is within the noise")
    if rms > max(FIT_MAX_RESIDUAL_NOISE * noise, FIT_MAX_RESIDUAL_CONTRAST * contrast):
        return refuse(f"residual {rms:.1f} grey against noise {noise:.1f} grey")
    shift = float(np.linalg.norm(fitted - start, axis=1).max())
    if shift > max(FIT_MAX_SHIFT_CELLS * cell, 1.0):
        return refuse(f"a corner moved {shift:.1f} px")
    wrong = model_misread_cells(img, params, darkness)
    if wrong > MAX_MISREAD_CELLS:
        return refuse(f"the fitted corners misread {wrong} of 64 cells")
    return PatternFit(fitted, None, sigma, rms, noise)


MODEL_MISREAD_CONTRAST = 0.25
"""A cell whose image value at its centre differs from the fitted model's by more than this
fraction of the contrast is misread (the blur-aware form of the detection's misread check:
under a blur of half a cell or more the plain threshold misreads about 15 of 64 cells of
exact corners)."""


def model_misread_cells(image: np.ndarray, params: np.ndarray, darkness: np.ndarray) -> int:
    """Cells of the 8x8 code whose centre's grey level disagrees with the fitted model."""
    from scipy.ndimage import map_coordinates

    from vplan_cli.core.detection import _map

    n = darkness.shape[0]
    g = (np.arange(n) + 0.5) / n
    at = _map(
        _homography(params[:8].reshape(4, 2)), np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    )
    seen = map_coordinates(np.asarray(image, float), [at[:, 1], at[:, 0]], order=1, mode="nearest")
    model = render_pattern(params, darkness, at)
    return int(np.sum(np.abs(seen - model) > MODEL_MISREAD_CONTRAST * params[10]))
