"""A numpy renderer that reproduces the PushT images of Diffusion Policy's dataset.

The original drew the scene with pygame on a 512 × 512 canvas (integer vertices, pygame's
scanline polygon fill, 4 px Bresenham lines, even-diameter circles) and shrank it with OpenCV's
default bilinear resize. Emulating both closely matters: re-rendering a recorded pose the
original way differs from the dataset image by ~0.08 (0–255 scale), a 5 px shift of the block
costs 0.72, and a plain anti-aliasing-free numpy drawing ~0.25.

Every primitive is a horizontal *span* per canvas row, so a frame is painted by computing spans
for the sampled rows, turning them into per-pixel coverage with one bincount and a cumulative
sum, and blending. For an output smaller than 512 only the canvas pixels that the bilinear resize
reads are evaluated — two rows and two columns per output pixel — and only around the block and
the agent. The canvas is kept as colour indices (3 bits), so the resize of a region is one table
look-up per output pixel, keyed by its four samples and its resize phase. The goal and walls are
precomputed, and the block layer is kept between frames: it is repainted only when the block's
integer geometry (rounded corners and outline offsets, all that pygame saw) changed, and then
only over the output pixels its old and new bounding boxes cover.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from tas_sb3.envs.pusht_geometry import BAR_BOX, GOAL_POSE, STEM_BOX

__all__ = ["CANVAS", "PushTRenderer"]

CANVAS = 512

# Colours read off the dataset (pygame's named colours; fills are the "light" variants).
_WHITE = (255, 255, 255)
_GOAL = (144, 238, 144)
_BLOCK_FILL = (143, 163, 184)
_BLOCK_OUTLINE = (119, 136, 153)
_AGENT = (65, 105, 225)
_AGENT_INNER = (78, 126, 255)
_WALL = (211, 211, 211)
_WALLS = (((5, 506), (5, 5)), ((5, 5), (506, 5)), ((506, 5), (506, 506)), ((5, 506), (506, 506)))
_OUTLINE_RADIUS = 2  # of the fat segments drawn along every polygon edge
_AGENT_RADII = (15, 11)
# Walls cover canvas pixels 3–7 and 504–508: regions strictly inside need no wall repaint.
_INSIDE_WALLS = (8, CANVAS - 9)
_BIG = np.float32(1 << 20)
_COEF_SCALE = 2048  # OpenCV's INTER_RESIZE_COEF_SCALE for 8-bit bilinear resize


def _corners(box: tuple[float, float, float, float]) -> list[tuple[float, float]]:
    xmin, xmax, ymin, ymax = box
    # pymunk's vertex order for these boxes, which fixes each outline's drawing direction
    return [(xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax)]


_BOX_CORNERS = _corners(BAR_BOX) + _corners(STEM_BOX)

# Paint order (the later draw wins): bar fill, bar outline, stem fill, stem outline. Block spans
# are listed as 10 quads (2 fills, 8 outline parallelograms) and the 16 boxes of the 8 corner
# dots; the 8 lines follow, steep ones as row spans and shallow ones as column spans.
_BAR_FILL, _BAR_LINE, _STEM_FILL, _STEM_LINE = 1, 2, 3, 4
_BLOCK_GROUPS = np.array(
    [_BAR_FILL, _STEM_FILL] + [_BAR_LINE] * 4 + [_STEM_LINE] * 4 + [_BAR_LINE] * 8
    + [_STEM_LINE] * 8
)
_LINE_GROUPS = np.array([_BAR_LINE] * 4 + [_STEM_LINE] * 4)
# pygame's radius-2 disc at (x0, y0): rows y0-1..y0 span x0-2..x0+1, rows y0-2 and y0+1 span
# x0-1..x0 — two boxes (x_lo, x_hi, y_lo, y_hi), ends included.
_DOT_BOXES = np.array([(-2, 1, -1, 0), (-1, 0, -2, 1)], dtype=np.float32)


# The canvas layers hold colour indices (3 bits). They are ordered so that np.maximum paints:
# the block (3, 4) over the background (0–2), the agent (5, 6) over both; walls, drawn last, are
# repainted where a region reaches them.
_I_WHITE, _I_GOAL, _I_WALL, _I_FILL, _I_LINE, _I_AGENT, _I_AGENT_INNER = range(7)
_RGB = np.array([_WHITE, _GOAL, _WALL, _BLOCK_FILL, _BLOCK_OUTLINE, _AGENT, _AGENT_INNER, _WHITE],
                dtype=np.uint8)
_INDEX = np.uint16  # dtype of the index layers
# The block's colour by the frexp exponent of its coverage (one base-16 digit per paint group,
# see _paint): exponent 4g-3 .. 4g is group g; 0 is no coverage.
_TOP_COLOUR = np.array([_I_WHITE] + [c for c in (_I_FILL, _I_LINE, _I_FILL, _I_LINE)
                                     for _ in range(4)], dtype=_INDEX)
# The block's row spans, in the order _paint_block lists them: 10 quads (the bar and stem fills,
# 8 outline parallelograms), the 16 boxes of the 8 corner dots and the 8 lines. The lo spans add
# their group's digit, the hi spans take it away.
_BLOCK_SPAN_GROUPS = np.concatenate([_BLOCK_GROUPS, _LINE_GROUPS])
_BLOCK_SPAN_WEIGHTS = np.concatenate([16.0 ** (_BLOCK_SPAN_GROUPS - 1),
                                      -(16.0 ** (_BLOCK_SPAN_GROUPS - 1))])
_NEXT_CORNER = np.array([1, 2, 3, 0, 5, 6, 7, 4])
_PREV_VERTEX = np.array([3, 0, 1, 2])  # each box edge runs from corner i to i + 1
# Quad vertices as corner + sign · outline offset: the 2 fills, then per edge i the
# parallelogram p1 - o, p1 + o, p2 + o, p2 - o (p1 = corner i, p2 = the next corner).
_QUAD_CORNER = np.concatenate([np.arange(8).reshape(2, 4),
                               np.stack([np.arange(8), np.arange(8), _NEXT_CORNER, _NEXT_CORNER],
                                        axis=1)])
_QUAD_EDGE = np.concatenate([np.zeros((2, 4), np.intp), np.repeat(np.arange(8), 4).reshape(8, 4)])
_QUAD_SIGN = np.concatenate([np.zeros((2, 4), np.float32),
                             np.tile(np.float32([-1, 1, 1, -1]), (8, 1))])[..., None]
# The corner dots' boxes (x_lo, x_hi, y_lo, y_hi) as flat corner coordinates plus offsets.
_DOT_GATHER = np.array([[2 * k, 2 * k, 2 * k + 1, 2 * k + 1] for k in range(8) for _ in (0, 1)])
_DOT_OFFSETS = np.tile(_DOT_BOXES, (8, 1))


def _circle_table(radius: int) -> list[tuple[int, int]]:
    """Row spans of pygame 2's filled circle: ``table[dy + radius] = (x_lo, x_hi)`` offsets.

    pygame's midpoint algorithm draws a disc 2·radius pixels wide, from x0 - r to x0 + r - 1.
    """
    table = [(1 << 20, -(1 << 20))] * (2 * radius)

    def hline(x_lo: int, y: int, x_hi: int) -> None:
        lo, hi = table[y + radius]
        table[y + radius] = (min(lo, x_lo), max(hi, x_hi))

    f, ddf_x, ddf_y, x, y = 1 - radius, 0, -2 * radius, 0, radius
    while x < y:
        if f >= 0:
            y -= 1
            ddf_y += 2
            f += ddf_y
        x += 1
        ddf_x += 2
        f += ddf_x + 1
        if f >= 0:
            hline(-x, y - 1, x - 1)
            hline(-x, -y, x - 1)
        hline(-y, x - 1, y - 1)
        hline(-y, -x, y - 1)
    return table


def _quad_spans(quads: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """pygame's ``draw_fillpoly`` for convex quads with integer vertices, at canvas ``rows``.

    An edge covers ``y_top <= y < y_bottom`` (the polygon's bottom row included), its x comes
    from C's truncating integer division, and a row is filled between its intersections, ends
    included. Horizontal edges only matter at the top or bottom row, where their end points are
    intersections of the neighbouring edges anyway.
    :param quads: ``(Q, 4, 2)`` integer-valued floats. :return: ``lo, hi`` of shape ``(Q, R)``,
        NaN at rows the quad does not cover.
    """
    v = quads.transpose(1, 0, 2)  # (4, Q, 2): edge i runs from vertex i - 1 to vertex i
    w = v[_PREV_VERTEX]
    x1, y1, x2, y2 = v[..., 0], v[..., 1], w[..., 0], w[..., 1]
    down = y1 <= y2
    xa, ya = np.where(down, x1, x2), np.minimum(y1, y2)  # the upper end point
    dx = x2 - x1
    dx[~down] *= -1
    yb = np.maximum(y1, y2)
    yb += yb == y1.max(axis=0)
    # x per edge and row, NaN where the edge does not cross the row: fmin / fmax skip those
    x = rows - ya[..., None]
    np.copyto(x, np.float32(np.nan), where=(x < 0) | (rows >= yb[..., None]))
    x *= dx[..., None]
    x /= np.maximum(np.abs(y2 - y1), np.float32(1))[..., None]
    np.trunc(x, out=x)
    x += xa[..., None]
    return (np.fmin(np.fmin(x[0], x[1]), np.fmin(x[2], x[3])),
            np.fmax(np.fmax(x[0], x[1]), np.fmax(x[2], x[3])))


def _line_runs(p1: np.ndarray, p2: np.ndarray, coords: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """pygame 2's 4 px thick lines: Bresenham, with a run of 4 across the minor axis per step.

    The end points ``p1, p2 (L, 2)`` are given as (minor, major) coordinates — (x, y) for steep
    lines (|dx| <= |dy|), (y, x) for shallow ones. After k major steps the minor offset is
    ``(k * d_minor + (d_major - 1) // 2) // d_major``, and the run covers minor coordinates
    ``[c - 1, c + 2]``. :return: ``lo, hi (L, M)`` along the minor axis at major ``coords (M,)``.
    """
    n1, m1 = p1[:, 0:1], p1[:, 1:2]
    dn, dm = np.abs(p2[:, 0:1] - n1), np.abs(p2[:, 1:2] - m1)
    one = np.float32(1)
    k = (coords - m1) * np.where(p2[:, 1:2] > m1, one, -one)
    # floor(a / b) is exact here in float32: the quotient is below 2^10, so its rounding error
    # (< 2^-14) cannot cross an integer, which a non-integer quotient misses by >= 1 / d_major
    quotient = np.floor((k * dn + (dm - 1) // 2) / np.maximum(dm, one))
    centre = n1 + np.where(p2[:, 0:1] > n1, one, -one) * quotient
    on = (k >= 0) & (k <= dm)
    return np.where(on, centre - 1, _BIG), np.where(on, centre + 2, -_BIG)


def _line_row_spans(p1: np.ndarray, p2: np.ndarray, rows: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Row spans ``lo, hi (L, R)`` of pygame 2's 4 px thick lines of any slope at canvas ``rows``
    (NaN, or lo > hi, where a line misses a row).

    The lines of :func:`_line_runs` between integer end points ``p1, p2 (L, 2)`` (x, y). A steep
    line (|dx| <= |dy|) covers one run ``[c - 1, c + 2]`` per row. A shallow one covers rows
    ``[c - 1, c + 2]`` per column, with c non-decreasing along its steps k = 0..|dx|, so per row
    it covers the contiguous steps whose c lies within 2 below to 1 above the row: inverting
    ``q(k) = floor((k·|dy| + h) / |dx|)`` (h = (|dx| - 1) // 2), ``q(k) >= t`` ⇔
    ``k >= (t·|dx| - h) / |dy|`` and ``q(k) <= t`` ⇔ ``k < ((t + 1)·|dx| - h) / |dy|``. The
    ceilings are exact in float32 for the same reason as in :func:`_line_runs`; a horizontal line
    divides by a tiny number instead of zero, which sends every bound past its end but 0 / tiny.
    Both rules are evaluated for every line and the right one picked.
    """
    x1, y1 = p1[:, 0:1], p1[:, 1:2]
    dx, dy = p2[:, 0:1] - x1, p2[:, 1:2] - y1
    adx, ady = np.abs(dx), np.abs(dy)
    one = np.float32(1)
    sx, sy = np.where(dx > 0, one, -one), np.where(dy > 0, one, -one)
    k = (rows - y1) * sy  # steps along y (steep) and the row's offset along the minor axis
    # steep: the run at each row
    centre = k * adx
    centre += (ady - 1) // 2
    centre /= np.maximum(ady, one)
    np.floor(centre, out=centre)
    centre *= sx
    centre += x1
    np.copyto(centre, np.float32(np.nan), where=(k < 0) | (k > ady))
    # shallow: the steps whose runs (c - 1 .. c + 2, c = y1 + sy·q) meet the row
    t = k - (np.float32(1.5) + np.float32(0.5) * sy)  # smallest q that reaches the row
    half = (adx - 1) // 2
    run = np.maximum(ady, np.float32(2.0 ** -20))
    k_lo = np.maximum(np.ceil((t * adx - half) / run), 0)
    k_hi = np.minimum(np.ceil(((t + 4) * adx - half) / run) - 1, adx)
    forward = sx > 0
    steep = adx <= ady
    lo = np.where(steep, centre - 1, x1 + np.where(forward, k_lo, -k_hi))
    hi = np.where(steep, centre + 2, x1 + np.where(forward, k_hi, -k_lo))
    return lo, hi


def _box_spans(boxes: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row spans ``(K, R)`` of integer boxes ``(K, 4)`` = (x_lo, x_hi, y_lo, y_hi), ends
    included; NaN at the rows a box misses."""
    lo = np.where((rows >= boxes[:, 2:3]) & (rows <= boxes[:, 3:4]), boxes[:, 0:1],
                  np.float32(np.nan))
    return lo, lo + (boxes[:, 1:2] - boxes[:, 0:1])


def _fat_segments(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The original's ``draw_fat_segment`` (radius 2) for float segments ``a, b (E, 2)``.

    It draws a 4 px line between the rounded end points, a parallelogram offset by the rounded
    2 px long vector ``(|dy|, |dx|)`` — perpendicular only when dx and dy differ in sign, a quirk
    kept here — and a radius-2 disc at each rounded end point.
    :return: rounded end points ``p1, p2 (E, 2)`` and the parallelograms ``(E, 4, 2)``.
    """
    p1, p2 = np.rint(a), np.rint(b)
    orth = np.abs(b - a)[:, ::-1]
    orth = np.rint(orth * (_OUTLINE_RADIUS / np.hypot(orth[:, 0:1], orth[:, 1:2])))
    return p1, p2, np.stack([p1 - orth, p1 + orth, p2 + orth, p2 - orth], axis=1)


def _span_depth(first: np.ndarray, after: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                weight: np.ndarray, start: int, n_lines: int, n_samples: int) -> np.ndarray:
    """Coverage ``(n_lines, n_samples)`` of spans ``lo/hi (P, n_lines)`` weighted ``(P,)``.

    The spans run along sampled positions ``start .. start + n_samples - 1``; ``first[v + 1]`` /
    ``after[v + 1]`` index the first sample ≥ v / > v. Each span adds +w at its first sample
    and -w after its last, and a cumulative sum turns that into coverage.
    """
    lo, hi = np.fmin(lo, _BIG), np.fmin(hi, _BIG)  # NaN: no span
    a = np.minimum(np.maximum(first.take((lo + 1).astype(np.intp), mode="clip") - start, 0),
                   n_samples)
    b = np.minimum(np.maximum(after.take((hi + 1).astype(np.intp), mode="clip") - start, a),
                   n_samples)
    line = np.arange(0, n_lines * (n_samples + 1), n_samples + 1)
    w = np.repeat(weight, n_lines)
    flat = np.bincount(np.concatenate([(line + a).ravel(), (line + b).ravel()]),
                       weights=np.concatenate([w, -w]), minlength=n_lines * (n_samples + 1))
    return flat.reshape(n_lines, n_samples + 1)[:, :n_samples].cumsum(axis=1)


def _paint(samples: np.ndarray, first: np.ndarray, after: np.ndarray, origin: tuple[int, int],
           row_spans: tuple[np.ndarray, np.ndarray, np.ndarray],
           col_spans: tuple[np.ndarray, np.ndarray, np.ndarray] | None,
           palette: np.ndarray) -> np.ndarray:
    """Paint spans of paint-order groups (each ≥ 1) onto ``samples (R, C)`` (colour indices).

    ``samples`` holds the canvas at sampled rows and columns starting at sample index
    ``origin = (row0, col0)``. ``row_spans = (lo, hi, groups)`` are x ranges per sampled row,
    ``col_spans`` y ranges per sampled column (the shallow lines). Coverage is one base-16 digit
    per group (≤ 15 overlapping spans each), so the highest non-zero digit of the summed
    coverage is the group painted last, and ``palette[g]`` its colour.
    """
    n_rows, n_cols = samples.shape
    lo, hi, groups = row_spans
    depth = _span_depth(first, after, lo, hi, 16.0 ** (groups - 1), origin[1], n_rows, n_cols)
    if col_spans is not None:
        lo, hi, groups = col_spans
        depth += _span_depth(first, after, lo, hi, 16.0 ** (groups - 1), origin[0], n_cols,
                             n_rows).T
    top = (np.frexp(depth)[1] + 3) >> 2
    return np.where(top > 0, palette.take(top), samples)


class PushTRenderer:
    """Renders PushT scenes as the original did: pygame at 512 × 512, then cv2 bilinear resize.

    :param size: output side in pixels: 512 gives the canvas itself, a smaller size the emulated
        ``cv2.resize(canvas, (size, size))`` (``INTER_LINEAR``); the observation uses 96. The
        resize's sample grid must repeat within 32 canvas px (96, 128, 160, 192, 224, 256, ...:
        ``512 / gcd(512, size) <= 32``), because the agent's look is precomputed per phase.

    The goal T is drawn filled, the block T as two filled boxes each outlined by 4 px fat segments
    (so the bar/stem seam shows), then the agent as two discs and the walls. The small contact
    markers of pymunk's debug draw, drawn while bodies touch, are left out.
    """

    def __init__(self, size: int = 96) -> None:
        if not isinstance(size, int | np.integer) or not 16 <= size <= CANVAS \
                or CANVAS // math.gcd(CANVAS, int(size)) > 32:
            raise ValueError(f"render size must be an integer in [16, {CANVAS}] with 512 / "
                             f"gcd(512, size) <= 32 (e.g. 96, 128, 256, 512), got {size!r}")
        self.size = int(size)
        if self.size == CANVAS:
            self._per, coords = 1, np.arange(CANVAS)
        else:
            self._per, (x0, self._w0, self._w1) = 2, _resize_coefficients(self.size)
            coords = np.stack([x0, x0 + 1], axis=1).reshape(-1)
        # float32 is exact for the integer arithmetic of the span formulas (|values| < 2^24) and
        # twice as fast as float64.
        self._coords = coords.astype(np.float32)
        self._coord_list = coords.tolist()
        grid = np.arange(-1, CANVAS + 2)
        self._first = np.searchsorted(coords, grid, side="left")
        self._after = np.searchsorted(coords, grid, side="right")
        n = len(coords)
        goal = np.rint(_world_corners(*GOAL_POSE)).reshape(2, 4, 2)
        lo, hi = _quad_spans(goal, self._coords)
        background = _paint(np.full((n, n), _I_WHITE, _INDEX), self._first, self._after, (0, 0),
                            (lo, hi, np.ones(2)), None, np.array([_I_WHITE, _I_GOAL], _INDEX))
        wall_a = np.array([w[0] for w in _WALLS], dtype=float)
        wall_b = np.array([w[1] for w in _WALLS], dtype=float)
        p1, p2, paras = _fat_segments(wall_a, wall_b)
        ends = np.concatenate([p1, p2])
        paras, p1, p2 = _f32(paras, p1, p2)
        steep, shallow = _split_lines(p1, p2)
        spans = (_quad_spans(paras, self._coords), _dot_spans(ends, self._coords),
                 _line_runs(*steep, self._coords))
        lo, hi = np.concatenate([s[0] for s in spans]), np.concatenate([s[1] for s in spans])
        col_lo, col_hi = _line_runs(*shallow, self._coords)
        self._walls = _paint(np.zeros((n, n), np.uint8), self._first, self._after, (0, 0),
                             (lo, hi, np.ones(len(lo))), (col_lo, col_hi, np.ones(len(col_lo))),
                             np.array([0, 1], np.uint8)) > 0
        background[self._walls] = _I_WALL
        self._background = background
        self._build_resize_table()
        self._empty = self._downsample(background, 0, self.size, 0, self.size)
        self._build_agent_masks(coords)
        # The block layer: background + block (+ walls over it) and its downsampled image.
        self._layer = background.copy()
        self._layer_out = self._empty.copy()
        self._block_pose: tuple[float, float, float] | None = None
        self._block_key: bytes | None = None
        self._block_box: tuple[int, int, int, int] | None = None
        self._span_weights: dict[int, np.ndarray] = {}

    def render(self, agent_pos, block_pose) -> np.ndarray:
        """The ``(size, size, 3) uint8`` image of the agent at ``agent_pos = (x, y)`` and the
        block at ``block_pose = (x, y, angle)``."""
        pose = (float(block_pose[0]), float(block_pose[1]), float(block_pose[2]))
        if pose != self._block_pose:
            self._paint_block(pose)
        out = self._layer_out.copy()
        # The sample grid repeats every `period` canvas px, so the agent's discs as sampled
        # depend only on its rounded centre modulo the period: masks precomputed per phase.
        qx, px = divmod(round(float(agent_pos[0])), self._period)
        qy, py = divmod(round(float(agent_pos[1])), self._period)
        c0 = self._agent_o0[px] + qx * self._period_out
        r0 = self._agent_o0[py] + qy * self._period_out
        mask = self._agent_masks[py][px]
        per = self._per
        c1, r1 = c0 + mask.shape[1] // per, r0 + mask.shape[0] // per
        box = (max(c0, 0), min(c1, self.size), max(r0, 0), min(r1, self.size))
        region = self._region(box)
        if region is not None:
            rows, cols, _ = region
            mask = mask[rows.start - r0 * per:rows.stop - r0 * per,
                        cols.start - c0 * per:cols.stop - c0 * per]
            samples = np.maximum(mask, self._layer[rows, cols])
            self._repaint_walls(samples, rows, cols)
            out[box[2]:box[3], box[0]:box[1]] = self._downsample(samples, *box)
        return out

    def _build_resize_table(self) -> None:
        """The look-up table of the resize: the output RGB by resize phase and 4 sample colours.

        Output pixel (r, c) reads samples (2r + i, 2c + j) with weights that depend only on the
        phases of r and c; its code is ``_phase[r, c] + (s00 << 9 | s01 << 6 | s10 << 3 | s11)``.
        The table's RGB is computed with cv2's fixed-point arithmetic. Without a short phase
        period (> 64 phase pairs) the resize is computed per pixel instead.
        """
        self._lut = None
        if self.size == CANVAS:
            return
        w_classes, w_class = np.unique(self._w0, return_inverse=True)
        n_w = len(w_classes)
        if n_w * n_w > 64:
            return
        w0, w1 = w_classes.astype(np.int64), _COEF_SCALE - w_classes.astype(np.int64)
        code = np.arange(4096)
        rgb = [_RGB.astype(np.int64)[(code >> shift) & 7] for shift in (9, 6, 3, 0)]  # (4096, 3)
        tables = []
        for rc in range(n_w):
            for cc in range(n_w):
                top = (rgb[0] * w0[cc] + rgb[1] * w1[cc]) >> 4
                bottom = (rgb[2] * w0[cc] + rgb[3] * w1[cc]) >> 4
                v = ((top * w0[rc]) >> 16) + ((bottom * w1[rc]) >> 16)
                tables.append(((v + 2) >> 2).astype(np.uint8))
        self._lut = np.concatenate(tables)
        dtype = np.uint16 if n_w * n_w <= 16 else np.uint32
        self._phase = ((w_class[:, None] * n_w + w_class[None, :]) * 4096).astype(dtype)

    def _build_agent_masks(self, coords: np.ndarray) -> None:
        """Agent masks (colour indices, 0 outside) for each phase of its centre.

        ``_agent_o0[p]`` is the first output pixel the agent touches when centred at canvas
        coordinate p; centred at ``p + q * period`` it is ``q * period_out`` further.
        """
        g = math.gcd(CANVAS, self.size)
        self._period, self._period_out = CANVAS // g, self.size // g
        spp = self._per * self._period_out  # samples per period
        r = _AGENT_RADII[0]
        # sampled coordinates of the virtual outputs -q..q around the origin, periodically
        q = (r // self._period + 2) * self._period_out
        virtual = np.array([coords[j % spp] + (j // spp) * self._period
                            for j in range(-q * self._per, q * self._per)])
        axis = []
        for phase in range(self._period):
            hit = np.flatnonzero((virtual >= phase - r) & (virtual <= phase + r - 1))
            o0, o1 = hit[0] // self._per, hit[-1] // self._per + 1
            axis.append((o0 - q, virtual[o0 * self._per:o1 * self._per] - phase))
        self._agent_o0 = [o0 for o0, _ in axis]
        tables = [np.array(_circle_table(radius)) for radius in _AGENT_RADII]
        self._agent_masks = []
        for _, dys in axis:
            row = []
            for _, dxs in axis:
                mask = np.zeros((len(dys), len(dxs)), _INDEX)
                for value, radius, table in zip((_I_AGENT, _I_AGENT_INNER), _AGENT_RADII, tables,
                                                strict=True):
                    idx = dys + radius
                    on = (idx >= 0) & (idx < 2 * radius)
                    span = table[np.clip(idx, 0, 2 * radius - 1)]
                    inside = on[:, None] & (dxs >= span[:, 0:1]) & (dxs <= span[:, 1:2])
                    mask[inside] = value
                row.append(mask)
            self._agent_masks.append(row)

    def _paint_block(self, pose: tuple[float, float, float]) -> None:
        self._block_pose = pose
        world = _world_corners(*pose)
        corners = np.rint(world)
        # the outline offsets of draw_fat_segment (see _fat_segments), edge i from corner i
        orth = np.abs(world[_NEXT_CORNER] - world)[:, ::-1]
        orth = np.rint(orth * (_OUTLINE_RADIUS / np.hypot(orth[:, 0:1], orth[:, 1:2])))
        # pygame saw integers only: the same rounded geometry is the same picture
        key = corners.tobytes() + orth.tobytes()
        if key == self._block_key:
            return
        self._block_key = key
        x_lo, y_lo = corners.min(axis=0) - _OUTLINE_RADIUS
        x_hi, y_hi = corners.max(axis=0) + _OUTLINE_RADIUS
        box = self._output_box(int(x_lo), int(x_hi), int(y_lo), int(y_hi))
        old, self._block_box = self._block_box, box
        if old is not None and self._region(old) is not None:
            union = (min(box[0], old[0]), max(box[1], old[1]), min(box[2], old[2]),
                     max(box[3], old[3]))
            if self._region(box) is not None and _area(union) < _area(box) + _area(old):
                box = union  # a small move: repaint both boxes in one go
            else:  # erase the block where it was
                c0, c1, r0, r1 = old
                per = self._per
                self._layer[r0 * per:r1 * per, c0 * per:c1 * per] = \
                    self._background[r0 * per:r1 * per, c0 * per:c1 * per]
                self._layer_out[r0:r1, c0:c1] = self._empty[r0:r1, c0:c1]
        region = self._region(box)
        if region is None:
            return
        rows, cols, ys = region
        c32, o32 = corners.astype(np.float32), orth.astype(np.float32)
        quads = c32[_QUAD_CORNER] + _QUAD_SIGN * o32[_QUAD_EDGE]
        dots = c32.reshape(-1)[_DOT_GATHER] + _DOT_OFFSETS
        q_lo, q_hi = _quad_spans(quads, ys)
        d_lo, d_hi = _box_spans(dots, ys)
        l_lo, l_hi = _line_row_spans(c32, c32[_NEXT_CORNER], ys)
        n_spans, n_rows, n_cols = len(_BLOCK_SPAN_GROUPS), len(ys), cols.stop - cols.start
        # the spans as sample columns: [first sample >= lo, first sample > hi); every non-empty
        # span lies inside the region, and an empty one adds and takes away at the same bin
        idx = np.concatenate([q_lo, d_lo, l_lo, q_hi, d_hi, l_hi])
        np.fmin(idx, _BIG, out=idx)  # no span (NaN): lo = hi = BIG, an empty span
        idx += 1
        idx = idx.astype(np.intp)
        ends = np.empty_like(idx)
        self._first.take(idx[:n_spans], out=ends[:n_spans], mode="clip")
        self._after.take(idx[n_spans:], out=ends[n_spans:], mode="clip")
        np.maximum(ends[n_spans:], ends[:n_spans], out=ends[n_spans:])
        ends += np.arange(-cols.start, n_rows * (n_cols + 1) - cols.start, n_cols + 1)
        weights = self._span_weights.get(n_rows)
        if weights is None:
            weights = self._span_weights[n_rows] = np.repeat(_BLOCK_SPAN_WEIGHTS, n_rows)
        flat = np.bincount(ends.reshape(-1), weights, minlength=n_rows * (n_cols + 1))
        depth = flat[:n_rows * (n_cols + 1)].reshape(n_rows, n_cols + 1).cumsum(axis=1)
        top = _TOP_COLOUR.take(np.frexp(depth[:, :n_cols])[1])
        samples = np.maximum(top, self._background[rows, cols])
        self._repaint_walls(samples, rows, cols)
        self._layer[rows, cols] = samples
        c0, c1, r0, r1 = box
        self._layer_out[r0:r1, c0:c1] = self._downsample(samples, *box)

    def _output_box(self, x0: int, x1: int, y0: int, y1: int) -> tuple[int, int, int, int]:
        """Output pixels ``[c0, c1) × [r0, r1)`` whose samples meet canvas box x0..x1, y0..y1."""
        per, coords = self._per, self._coord_list
        c0 = bisect.bisect_left(coords, x0) // per
        c1 = (bisect.bisect_right(coords, x1) + per - 1) // per
        r0 = bisect.bisect_left(coords, y0) // per
        r1 = (bisect.bisect_right(coords, y1) + per - 1) // per
        return c0, c1, r0, r1

    def _region(self, box: tuple[int, int, int, int]) -> tuple[slice, slice, np.ndarray] | None:
        """Sample rows, columns and the rows' canvas y of an output box; None if it is empty."""
        c0, c1, r0, r1 = box
        if c0 >= c1 or r0 >= r1:
            return None
        per = self._per
        rows, cols = slice(r0 * per, r1 * per), slice(c0 * per, c1 * per)
        return rows, cols, self._coords[rows]

    def _repaint_walls(self, samples: np.ndarray, rows: slice, cols: slice) -> None:
        lo, hi = _INSIDE_WALLS
        ys, xs = self._coord_list[rows], self._coord_list[cols]
        if ys[0] < lo or ys[-1] > hi or xs[0] < lo or xs[-1] > hi:
            samples[self._walls[rows, cols]] = _I_WALL

    def _downsample(self, samples: np.ndarray, c0: int, c1: int, r0: int, r1: int) -> np.ndarray:
        """cv2 INTER_LINEAR of the sampled canvas (colour indices), bit-exact with its 8-bit
        fixed-point path: the RGB image of output pixels ``[c0, c1) × [r0, r1)``."""
        if self.size == CANVAS:
            return _RGB.take(samples, axis=0)
        if self._lut is not None:
            pairs = samples[:, 0::2] << 3
            pairs |= samples[:, 1::2]
            code = pairs[0::2] << 6
            code |= pairs[1::2]
            code = code + self._phase[r0:r1, c0:c1]
            return self._lut.take(code, axis=0)
        rgb = _RGB.take(samples, axis=0)
        h = (rgb[:, 0::2] * self._w0[c0:c1, None] + rgb[:, 1::2] * self._w1[c0:c1, None]) >> 4
        v = ((h[0::2] * self._w0[r0:r1, None, None]) >> 16) \
            + ((h[1::2] * self._w1[r0:r1, None, None]) >> 16)
        return ((v + 2) >> 2).astype(np.uint8)


def _area(box: tuple[int, int, int, int]) -> int:
    return max(box[1] - box[0], 0) * max(box[3] - box[2], 0)


def _world_corners(x: float, y: float, angle: float) -> np.ndarray:
    """World corners ``(8, 2)`` of bar then stem, computed as pymunk's body transform does."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([(c * u + -s * v + x, s * u + c * v + y) for u, v in _BOX_CORNERS])


def _dot_spans(centres: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row spans ``(2K, R)`` of pygame's radius-2 discs at integer ``centres (K, 2)``."""
    boxes = np.repeat(centres, 2, axis=0)[:, (0, 0, 1, 1)] + np.tile(_DOT_BOXES, (len(centres), 1))
    boxes = boxes.astype(np.float32)[..., None]
    on = (rows >= boxes[:, 2]) & (rows <= boxes[:, 3])
    return np.where(on, boxes[:, 0], _BIG), np.where(on, boxes[:, 1], -_BIG)


def _split_lines(p1: np.ndarray, p2: np.ndarray, steep: np.ndarray | None = None):
    """Steep lines as (x, y) end points and shallow ones as (y, x): (minor, major) for
    :func:`_line_runs`."""
    if steep is None:
        steep = np.abs(p2[:, 0] - p1[:, 0]) <= np.abs(p2[:, 1] - p1[:, 1])
    flat = ~steep
    return (p1[steep], p2[steep]), (p1[flat][:, ::-1], p2[flat][:, ::-1])


def _f32(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    return tuple(a.astype(np.float32) for a in arrays)


def _resize_coefficients(size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Source column ``x0`` and fixed-point weights of cv2's INTER_LINEAR from 512 to ``size``."""
    src = (np.arange(size) + 0.5) * (CANVAS / size) - 0.5
    x0 = np.floor(src).astype(np.int64)
    frac = np.where(x0 < 0, 0.0, src - x0)
    x0 = np.clip(x0, 0, CANVAS - 2)
    w1 = np.rint(frac * _COEF_SCALE).astype(np.int32)
    return x0, (_COEF_SCALE - w1).astype(np.int32), w1
