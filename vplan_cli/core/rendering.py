"""Rendering of the learning images: AprilTag fiducials seen by a pinhole camera with skew.

Each tag is drawn as its true perspective image. The tag plane maps to the image by the
homography ``H = K [r1 r2 t]`` (the plane-induced form of eq. 8, skew included: OpenCV's
projection ignores skew, so none of it is used here). Every pixel is the mean of
``s x s`` point samples of the ideal tag pattern (box-filter anti-aliasing), tags are
composited over a uniform background, then optionally blurred (optics) and corrupted by
Gaussian sensor noise before quantisation to 8 bits.

Pixel convention: integer ``(u, v)`` is the centre of pixel ``(row v, column u)``, the
convention of OpenCV's detectors, so that detected corners compare directly with
:func:`vplan_cli.core.geometry.project`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from vplan_cli.core.geometry import invert, transform
from vplan_cli.core.lens import Lens
from vplan_cli.errors import DegenerateGeometryError, InputError

APRILTAG_36H11_BITS = 6
"""Data bits per side of an AprilTag 36h11 tag; with its black border the square has 8 cells."""


@dataclass(frozen=True)
class TagModel:
    """A square tag rigidly attached to the end-effector.

    Attributes:
        id: tag id (= feature id).
        eTt: (4, 4) pose of the tag frame in the end-effector frame: origin at the tag
            centre, x to the right and y up as the tag is read, z along the outward normal.
        size_m: side of the black square, metres.
    """

    id: int
    eTt: np.ndarray
    size_m: float


@dataclass(frozen=True)
class TagView:
    """One tag in one image: its pattern and the homography from pattern cells to pixels."""

    id: int
    pattern: np.ndarray
    H: np.ndarray
    depth: float

    def outline(self) -> np.ndarray:
        """(4, 2) pixels of the pattern's outer corners (quiet zone included), clockwise."""
        n = self.pattern.shape[0]
        return apply_homography(self.H, np.array([[0.0, 0.0], [n, 0.0], [n, n], [0.0, n]]))

    def black_corners(self, border_cells: int) -> np.ndarray:
        """(4, 2) pixels of the black square's corners in the order OpenCV's aruco reports them.

        Top-left, top-right, bottom-right, bottom-left of the tag as read.
        """
        n = self.pattern.shape[0]
        a, b = float(border_cells), float(n - border_cells)
        return apply_homography(self.H, np.array([[a, a], [b, a], [b, b], [a, b]]))


def tag_frame(centre: ArrayLike, normal: ArrayLike, up: ArrayLike) -> np.ndarray:
    """The tag frame ``eTt`` from its centre, outward normal and up direction.

    ``up`` is projected onto the tag plane; ``right = up x normal`` so that the frame
    (right, up, normal) is right-handed.

    Raises:
        InputError: ``normal`` is zero or ``up`` is (nearly) parallel to it.
    """
    n = np.asarray(normal, dtype=float)
    if np.linalg.norm(n) < 1e-12:
        msg = "tag normal must be non-zero"
        raise InputError(msg)
    n = n / np.linalg.norm(n)
    u = np.asarray(up, dtype=float)
    u = u - (u @ n) * n
    if np.linalg.norm(u) < 1e-3 * float(np.linalg.norm(up)):
        msg = "tag up direction must not be parallel to its normal"
        raise InputError(msg)
    u = u / np.linalg.norm(u)
    r = np.cross(u, n)
    return transform(np.column_stack([r, u, n]), np.asarray(centre, dtype=float))


def tag_models(
    ids: np.ndarray, centres: np.ndarray, normals: np.ndarray, ups: np.ndarray, size_m: float
) -> list[TagModel]:
    """Tags from (N,) ids and (N, 3) centres, normals and up directions (end-effector frame).

    Raises:
        InputError: a normal is zero or an up direction is parallel to its normal.
    """
    models = []
    for tag_id, c, n, u in zip(ids, centres, normals, ups, strict=True):
        try:
            eTt = tag_frame(c, n, u)
        except InputError as err:
            msg = f"markers.tags id {int(tag_id)}: {err.message}"
            raise InputError(msg) from None
        models.append(TagModel(id=int(tag_id), eTt=eTt, size_m=size_m))
    return models


def tag_pattern(tag_id: int, border_cells: int = 1) -> np.ndarray:
    """The AprilTag 36h11 pattern of ``tag_id``, one pixel per cell, 0 black / 255 white.

    The 8x8 black-bordered code is surrounded by ``border_cells`` white quiet-zone cells
    (one cell is the AprilTag standard).

    Raises:
        InputError: the id is not in the dictionary.
    """
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    count = int(dictionary.bytesList.shape[0])
    if not 0 <= tag_id < count:
        msg = f"tag id {tag_id} is not in AprilTag 36h11 (ids 0..{count - 1})"
        raise InputError(msg)
    cells = APRILTAG_36H11_BITS + 2
    code = cv2.aruco.generateImageMarker(dictionary, tag_id, cells, borderBits=1)
    return np.pad(np.asarray(code, dtype=np.uint8), border_cells, constant_values=255)


def tag_homography(K: np.ndarray, cTt: np.ndarray, cell_m: float, n_cells: int) -> np.ndarray:
    """Homography from pattern cell coordinates to pixels, ``H = K [r1 r2 t] A``.

    Pattern coordinates ``(x, y)`` run over ``[0, n_cells]^2``, x to the right and y down
    as the tag is read; ``A`` maps them to the tag plane (metres, y up, origin at the centre).
    """
    half = n_cells * cell_m / 2.0
    A = np.array([[cell_m, 0.0, -half], [0.0, -cell_m, half], [0.0, 0.0, 1.0]])
    plane = np.column_stack([cTt[:3, 0], cTt[:3, 1], cTt[:3, 3]])
    return np.asarray(K @ plane @ A)


def apply_homography(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(M, 2) points mapped by a 3x3 homography."""
    w = np.column_stack([xy, np.ones(len(xy))]) @ H.T
    return np.asarray(w[:, :2] / w[:, 2:3])


def tag_views(
    K: np.ndarray,
    bTc: np.ndarray,
    bTe: np.ndarray,
    tags: list[TagModel],
    border_cells: int = 1,
) -> list[TagView]:
    """Every tag as seen by the camera with the end-effector at ``bTe``.

    Raises:
        DegenerateGeometryError: a tag is (partly) behind the camera or shows its back.
    """
    cTe = invert(bTc) @ bTe
    views = []
    for tag in tags:
        cTt = cTe @ tag.eTt
        n_cells = APRILTAG_36H11_BITS + 2 + 2 * border_cells
        cell_m = tag.size_m / (APRILTAG_36H11_BITS + 2)
        half = n_cells * cell_m / 2.0
        corners = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]])
        depth = corners @ cTt[:3, :3].T + cTt[:3, 3]
        if np.any(depth[:, 2] <= 1e-6):
            msg = f"tag {tag.id} is (partly) behind the camera"
            raise DegenerateGeometryError(msg)
        if cTt[:3, 2] @ cTt[:3, 3] >= 0:
            msg = f"tag {tag.id} faces away from the camera"
            raise DegenerateGeometryError(msg)
        pattern = tag_pattern(tag.id, border_cells)
        H = tag_homography(K, cTt, cell_m, n_cells)
        views.append(TagView(id=tag.id, pattern=pattern, H=H, depth=float(cTt[2, 3])))
    return views


MIN_SHORTEST = 0.7
"""Least length of a sample lattice's shortest vector, in units of ``1 / s`` px.

The samples of a lattice lie on parallel lines ``1 / (s^2 |v|)`` px apart (``v`` its shortest
vector): an edge parallel to them is placed to about that. The densest lattice reaches
``1.07 / s``; the diagonal (generator 1) only ``1.41 / s^2``.
"""


def _shortest_vector(generator: int, m: int) -> float:
    """Length (px) of the shortest nonzero vector of the rank-1 lattice ``(k, g k) / m`` mod 1."""
    k = np.arange(1, m)
    x = k / m
    y = (k * generator % m) / m
    return float(np.hypot(np.minimum(x, 1 - x), np.minimum(y, 1 - y)).min())


def sample_generator(supersample: int) -> int:
    """The generator ``g`` of the n-rooks lattice of :func:`sample_offsets` (``s >= 3``).

    ``floor(0.618 s^2)`` (the golden ratio), else ``floor(0.38 s^2)`` (the historical
    choices, kept so that renders do not change), the first that is coprime to ``s^2`` and
    whose lattice's shortest vector is at least ``MIN_SHORTEST / s``; otherwise the
    generator coprime to ``s^2`` with the longest shortest vector (smallest on ties).
    Before, ``s = 12, 18, 30`` fell back to ``g = 1`` (all samples on the pixel's
    diagonal) and ``s = 23, 24`` kept a poor lattice (shortest vector 0.62 / s).
    """
    m = supersample * supersample
    for g in (int(0.6180339887 * m), int(0.38 * m)):
        if np.gcd(g, m) == 1 and _shortest_vector(g, m) * supersample >= MIN_SHORTEST:
            return g
    coprime = [g for g in range(1, m) if np.gcd(g, m) == 1]
    lengths = [_shortest_vector(g, m) for g in coprime]
    return coprime[int(np.argmax(lengths))]


def sample_offsets(supersample: int) -> np.ndarray:
    """(s^2, 2) sub-pixel sample offsets in (-0.5, 0.5): an n-rooks pattern.

    Every sample has its own column and its own row (of ``s^2``), so an edge of any
    direction sees ``s^2`` coverage levels, not ``s`` as with a regular grid: axis-aligned
    edges are placed to ``1 / s^2`` px. For ``s >= 3`` the rows are ``g k mod s^2`` (a rank-1
    lattice, see :func:`sample_generator`); every 4-sample lattice is a diagonal line, so
    ``s = 2`` uses the rotated grid (rows 1, 3, 0, 2).
    """
    m = supersample * supersample
    k = np.arange(m)
    if supersample == 1:
        perm = k
    elif supersample == 2:
        perm = np.array([1, 3, 0, 2])
    else:
        perm = (k * sample_generator(supersample)) % m
    return np.column_stack([(k + 0.5) / m - 0.5, (perm + 0.5) / m - 0.5])


def pixel_shifts(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel shifts in [0, 1) of the sample pattern (a Cranley-Patterson rotation).

    A fixed hash of the absolute pixel indices ``u``, ``v`` (integer arrays).
    Any fixed pattern of ``s^2`` samples is a lattice with a short vector (the n-rooks
    pattern of :func:`sample_offsets` at ``s = 8``: (5, 3)/64, about 31 degrees): an edge
    parallel to it sees the samples in rows about 0.17 px apart, the same in every pixel
    along it, and is rendered up to 0.085 px off its true position. Shifting the pattern
    by an independent amount in each pixel turns that coherent bias into zero-mean
    per-pixel noise that averages out along the edge. Deterministic: the same pixel always
    gets the same shift, whatever window is rendered.
    """
    x = (u.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) ^ (
        v.astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
    )
    out = []
    for salt in (0x165667B19E3779F9, 0x27D4EB2F165667C5):
        z = x ^ np.uint64(salt)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
        out.append((z >> np.uint64(11)).astype(float) / float(1 << 53))
    return out[0], out[1]


def _pattern_xy(
    Hinv: np.ndarray, us: np.ndarray, vs: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pattern coordinates ``x, y`` of (ideal) pixel positions, and the homogeneous ``den``."""
    den = Hinv[2, 0] * us + Hinv[2, 1] * vs + Hinv[2, 2]
    x = (Hinv[0, 0] * us + Hinv[0, 1] * vs + Hinv[0, 2]) / den
    y = (Hinv[1, 0] * us + Hinv[1, 1] * vs + Hinv[1, 2]) / den
    return x, y, den


def _sampled(
    view: TagView,
    iu: np.ndarray,
    iv: np.ndarray,
    centres: tuple[np.ndarray, np.ndarray],
    Ju: np.ndarray | None,
    supersample: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Coverage and premultiplied value of pixels (flat) by their ``s x s`` point samples.

    ``iu, iv``: the pixels' integer indices (for their pattern shifts); ``centres``: their
    (ideal) centres; ``Ju``: (M, 2, 2) the lens's inverse Jacobian there, or None.
    """
    Hinv = np.linalg.inv(view.H)
    n = view.pattern.shape[0]
    pattern = view.pattern.astype(float)
    uu, vv = centres
    alpha = np.zeros(iu.shape)
    value = np.zeros(iu.shape)
    su, sv = pixel_shifts(iu, iv)
    for du0, dv0 in sample_offsets(supersample):
        # the pattern shifted within the pixel, per pixel (see pixel_shifts)
        du = np.mod(du0 + 0.5 + su, 1.0) - 0.5
        dv = np.mod(dv0 + 0.5 + sv, 1.0) - 0.5
        if Ju is None:
            us, vs = uu + du, vv + dv
        else:
            us = uu + Ju[..., 0, 0] * du + Ju[..., 0, 1] * dv
            vs = vv + Ju[..., 1, 0] * du + Ju[..., 1, 1] * dv
        x, y, _ = _pattern_xy(Hinv, us, vs)
        inside = (x >= 0) & (x < n) & (y >= 0) & (y < n)
        ix = np.clip(np.floor(x).astype(int), 0, n - 1)
        iy = np.clip(np.floor(y).astype(int), 0, n - 1)
        alpha += inside
        value += np.where(inside, pattern[iy, ix], 0.0)
    count = supersample * supersample
    return alpha / count, value / count


EMPTY, ONE_CELL, MIXED = 0, 1, 2
"""What the samples of a pixel can see: none of the tag, one pattern cell, or more."""


def _classify(
    x: np.ndarray, y: np.ndarray, den: np.ndarray, n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Classes of pixels from the pattern coordinates of their sample regions' 4 corners.

    ``x, y, den``: (..., 4). A pixel's samples lie in the square ``[-0.5, 0.5)^2`` about its
    centre (its image in the ideal pixels, a parallelogram, with a lens); a homography maps
    it to the convex quadrilateral of its corners unless it crosses the line at infinity
    (``den`` changes sign). Inside one half-open cell (convex) at all 4 corners, every
    sample is in that cell; beyond one side of the tag at all 4, none is on the tag.
    Returns the class and the cell (row, column) of ``ONE_CELL`` pixels.
    """
    one_side = np.all(den > 0, axis=-1) | np.all(den < 0, axis=-1)
    with np.errstate(invalid="ignore"):
        fx, fy = np.floor(x), np.floor(y)
        same = np.all(fx == fx[..., :1], axis=-1) & np.all(fy == fy[..., :1], axis=-1)
        cx, cy = fx[..., 0], fy[..., 0]
        in_tag = (cx >= 0) & (cx < n) & (cy >= 0) & (cy < n)
        off = (
            np.all(x < 0, axis=-1)
            | np.all(x >= n, axis=-1)
            | np.all(y < 0, axis=-1)
            | np.all(y >= n, axis=-1)
        )
    kind = np.full(x.shape[:-1], MIXED, dtype=np.int8)
    kind[one_side & off] = EMPTY
    kind[one_side & same & in_tag] = ONE_CELL
    full = kind == ONE_CELL
    row = np.where(full, cy, 0).astype(int)
    col = np.where(full, cx, 0).astype(int)
    return kind, row, col


def _coverage(
    view: TagView,
    u0: int,
    v0: int,
    w: int,
    h: int,
    supersample: int,
    lens: Lens | None = None,
    wanted: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Area coverage and mean pattern value (premultiplied) of a tag over a pixel window.

    The mean of ``s x s`` point samples per pixel (see :func:`pixel_shifts`). Only the
    pixels whose sample region meets more than one pattern cell (the tag's edges and its
    cells' edges) are sampled; the others see one cell or nothing, exactly. ``wanted``
    (h, w) bool: the pixels to compute (the others get 0: hidden behind nearer tags).

    With a ``lens`` the window's pixels are real (distorted) ones: each pixel centre is
    undistorted exactly and its samples through the local inverse Jacobian (the lens is
    smooth: within half a pixel the error is ~1e-4 px).
    """
    Hinv = np.linalg.inv(view.H)
    n = view.pattern.shape[0]
    alpha = np.zeros((h, w))
    value = np.zeros((h, w))
    rows, cols = np.nonzero(np.ones((h, w), dtype=bool) if wanted is None else wanted)
    if rows.size == 0:
        return alpha, value
    iu, iv = cols + u0, rows + v0
    Ju: np.ndarray | None = None
    if lens is None:
        # the sample squares' corners are the pixel grid's corners: one evaluation each
        gu, gv = np.meshgrid(
            np.arange(u0, u0 + w + 1, dtype=float) - 0.5,
            np.arange(v0, v0 + h + 1, dtype=float) - 0.5,
        )
        gx, gy, gd = _pattern_xy(Hinv, gu, gv)
        corner = [(rows, cols), (rows, cols + 1), (rows + 1, cols), (rows + 1, cols + 1)]
        x = np.stack([gx[c] for c in corner], axis=-1)
        y = np.stack([gy[c] for c in corner], axis=-1)
        den = np.stack([gd[c] for c in corner], axis=-1)
        centres = (iu.astype(float), iv.astype(float))
    else:
        flat = np.column_stack([iu, iv]).astype(float)
        try:
            ideal = lens.undistort(flat)
        except DegenerateGeometryError as err:
            msg = f"tag {view.id}: {err.message}"
            raise DegenerateGeometryError(msg) from None
        Ju = np.linalg.inv(lens.pixel_jacobian(ideal))
        signs = np.array([[-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5], [0.5, 0.5]])
        cu = ideal[:, :1] + signs[:, 0] * Ju[:, 0, :1] + signs[:, 1] * Ju[:, 0, 1:]
        cv = ideal[:, 1:] + signs[:, 0] * Ju[:, 1, :1] + signs[:, 1] * Ju[:, 1, 1:]
        x, y, den = _pattern_xy(Hinv, cu, cv)
        centres = (ideal[:, 0], ideal[:, 1])
    kind, cell_row, cell_col = _classify(x, y, den, n)
    full = kind == ONE_CELL
    alpha[rows[full], cols[full]] = 1.0
    value[rows[full], cols[full]] = view.pattern[cell_row[full], cell_col[full]]
    mixed = np.flatnonzero(kind == MIXED)
    if mixed.size:
        a, v = _sampled(
            view,
            iu[mixed],
            iv[mixed],
            (centres[0][mixed], centres[1][mixed]),
            None if Ju is None else Ju[mixed],
            supersample,
        )
        alpha[rows[mixed], cols[mixed]] = a
        value[rows[mixed], cols[mixed]] = v
    return alpha, value


def pixel_box(
    view: TagView, lens: Lens | None, width: int, height: int
) -> tuple[int, int, int, int] | None:
    """The pixels ``[u0, u1) x [v0, v1)`` a tag can touch (1 px margin); None outside the image."""
    outline = real_outline(view, lens)
    u0 = max(int(np.floor(outline[:, 0].min())) - 1, 0)
    v0 = max(int(np.floor(outline[:, 1].min())) - 1, 0)
    u1 = min(int(np.ceil(outline[:, 0].max())) + 2, width)
    v1 = min(int(np.ceil(outline[:, 1].max())) + 2, height)
    if u1 <= u0 or v1 <= v0:
        return None
    return u0, v0, u1, v1


def real_outline(view: TagView, lens: Lens | None, per_edge: int = 32) -> np.ndarray:
    """The tag's outline in real pixels.

    The 4 corners, or (with a lens, whose image of a straight edge bends) ``4 * per_edge``
    points along the edges.
    """
    quad = view.outline()
    if lens is None:
        return quad
    t = np.linspace(0.0, 1.0, per_edge, endpoint=False)[:, None]
    edges = np.vstack([quad[i] + t * (quad[(i + 1) % 4] - quad[i]) for i in range(4)])
    lens.check_valid(lens.normalise(edges), f"tag {view.id}")
    return lens.distort(edges)


def render_tags(
    width: int,
    height: int,
    views: list[TagView],
    background_grey: float = 128.0,
    supersample: int = 8,
    lens: Lens | None = None,
) -> np.ndarray:
    """The noise-free irradiance image (float, grey levels) of the tags over the background.

    Through ``lens`` when given (the views' homographies then map to its ideal pixels).
    """
    if supersample < 1:
        msg = f"supersample must be >= 1, got {supersample}"
        raise InputError(msg)
    # front to back: a pixel that nearer tags cover wholly is not computed again
    light = np.ones((height, width))  # what still shows through the nearer tags
    image = np.zeros((height, width))
    for view in sorted(views, key=lambda v: -v.depth)[::-1]:  # near to far (ties: as before)
        box = pixel_box(view, lens, width, height)
        if box is None:
            continue
        u0, v0, u1, v1 = box
        through = light[v0:v1, u0:u1]
        alpha, value = _coverage(
            view, u0, v0, u1 - u0, v1 - v0, supersample, lens, wanted=through > 0
        )
        image[v0:v1, u0:u1] += through * value
        light[v0:v1, u0:u1] = through * (1.0 - alpha)
    return image + light * float(background_grey)


def sensor_image(
    irradiance: np.ndarray,
    blur_px: float = 0.0,
    noise_grey: float = 0.0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Optics blur (Gaussian, sigma in px), sensor noise (grey levels) and 8-bit quantisation."""
    import cv2

    image: np.ndarray = irradiance.astype(np.float32)
    if blur_px > 0:
        image = cv2.GaussianBlur(
            image, (0, 0), sigmaX=blur_px, sigmaY=blur_px, borderType=cv2.BORDER_REPLICATE
        )
    if noise_grey > 0:
        rng = rng if rng is not None else np.random.default_rng(0)
        image = image + rng.normal(0.0, noise_grey, image.shape).astype(np.float32)
    return np.asarray(np.clip(np.rint(image), 0, 255).astype(np.uint8))


def _convex_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two convex polygons (M, 2) overlap (separating axis theorem)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for ex, ey in edges:
            axis = np.array([-ey, ex])
            pa, pb = a @ axis, b @ axis
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


def visibility_problems(
    width: int,
    height: int,
    views: list[TagView],
    margin_px: float = 2.0,
    lens: Lens | None = None,
) -> list[str]:
    """What keeps the tags of one image from being detected: outside the sensor, overlapping.

    The outline includes the white quiet zone, which must be seen whole (with a lens, its
    corners in real pixels).
    """
    problems = []
    outlines = {v.id: v.outline() if lens is None else lens.distort(v.outline()) for v in views}
    for tag_id, quad in outlines.items():
        lo, hi = quad.min(axis=0), quad.max(axis=0)
        if (
            lo[0] < margin_px
            or lo[1] < margin_px
            or hi[0] > width - 1 - margin_px
            or hi[1] > height - 1 - margin_px
        ):
            problems.append(f"tag {tag_id} is not wholly inside the {width}x{height} image")
    ids = sorted(outlines)
    for i, a in enumerate(ids):
        for b in ids[i + 1 :]:
            if _convex_overlap(outlines[a], outlines[b]):
                problems.append(f"tags {a} and {b} overlap")
    return problems


PUMA560_CONFIGS = tuple(a + b + c for a in "lr" for b in "ud" for c in "nf")


def robot_through_poses(
    q_initial: np.ndarray,
    poses: dict[str, np.ndarray],
    limits: np.ndarray,
    remove_pedestal: bool = True,
    tolerance_m: float = 1e-6,
) -> dict[str, np.ndarray]:
    """Joints that put the PUMA560's end-effector at every learning pose (analytic IK).

    ``initial`` must be the forward kinematics of ``q_initial``; every other pose is
    solved with ``ikine_a`` in each of its 8 configurations and the solution within the
    joint limits nearest ``q_initial`` is kept.

    Raises:
        InputError: ``q_initial`` does not give the initial pose, or a pose is out of reach.
    """
    from spatialmath import SE3

    from vplan_cli.core.kinematics import puma560_model

    robot = puma560_model(remove_pedestal)
    q0 = np.asarray(q_initial, dtype=float)
    T0 = np.asarray(robot.fkine(q0).A)
    if "initial" in poses:
        dt = float(np.linalg.norm(T0[:3, 3] - poses["initial"][:3, 3]))
        dr = float(np.abs(T0[:3, :3] - poses["initial"][:3, :3]).max())
        if dt > tolerance_m or dr > 1e-6:
            msg = (
                f"robot.q_initial puts the end-effector {dt * 1000:.3g} mm / {dr:.2g} (rotation "
                "entries) away from initial_pose; they must agree"
            )
            raise InputError(msg)
    joints: dict[str, np.ndarray] = {}
    for role, T in poses.items():
        if role == "initial":
            joints[role] = q0
            continue
        best: np.ndarray | None = None
        for config in PUMA560_CONFIGS:
            sol = robot.ikine_a(SE3(T, check=False), config)
            if not sol.success:
                continue
            raw = np.asarray(sol.q, dtype=float)
            nearest = (raw - q0 + np.pi) % (2 * np.pi) - np.pi + q0  # the turns nearest q_initial
            for q in (nearest, raw):
                if np.abs(np.asarray(robot.fkine(q).A) - T).max() > tolerance_m:
                    continue
                if np.any(q < limits[:, 0]) or np.any(q > limits[:, 1]):
                    continue
                if best is None or np.abs(q - q0).sum() < np.abs(best - q0).sum():
                    best = q
        if best is None:
            msg = f"learning pose '{role}' is out of reach of the puma560 within the joint limits"
            raise InputError(msg)
        joints[role] = best
    return joints
