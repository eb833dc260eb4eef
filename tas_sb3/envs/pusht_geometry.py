"""Geometry of the PushT block: the T's two boxes, its 9 keypoints, the goal and coverage.

Everything here follows Diffusion Policy's PushT (Chi et al. 2023), the environment the human
demonstrations were recorded in. Poses are ``(x, y, angle)`` of the block's body origin — the
midpoint of the bar's top edge — in the 512 × 512 world (y down when rendered), angle in radians.

Coverage is computed by exact clipping of convex boxes in plain Python (no shapely): it is called
every environment step and dominates the step time otherwise.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "BAR_BOX",
    "BLOCK_CENTER_OF_GRAVITY",
    "BLOCK_MASS",
    "BLOCK_MOMENT",
    "GOAL_POSE",
    "KEYPOINTS_BODY",
    "STEM_BOX",
    "SUCCESS_THRESHOLD",
    "T_AREA",
    "coverage",
    "keypoints_world",
    "t_polygons_world",
]

BAR_BOX = (-60.0, 60.0, 0.0, 30.0)
"""The bar of the T in the body frame, ``(xmin, xmax, ymin, ymax)`` (scale 30: 4 × 1 units)."""
STEM_BOX = (-15.0, 15.0, 30.0, 120.0)
"""The stem of the T in the body frame, ``(xmin, xmax, ymin, ymax)``."""
T_AREA = 6300.0

# The original set the centre of gravity to the mean of the two boxes' centres, not the true
# centroid (0, 40.71), and summed two moments taken about the body origin (1275 + 15² each);
# the recorded trajectories only replay with these values.
BLOCK_CENTER_OF_GRAVITY = (0.0, 45.0)
BLOCK_MASS = 1.0
BLOCK_MOMENT = 3000.0

GOAL_POSE = (256.0, 256.0, math.pi / 4)
SUCCESS_THRESHOLD = 0.95
"""An episode succeeds (and terminates) when coverage exceeds this; reward is coverage / this."""

KEYPOINTS_BODY = np.array(
    [
        (9.270, 90.041),
        (-60.984, -1.187),
        (60.913, -1.393),
        (-0.271, 25.544),
        (-14.065, 122.816),
        (39.003, 32.857),
        (-39.966, 32.730),
        (-16.824, 62.863),
        (23.542, -1.700),
    ]
)
"""The 9 keypoints of Diffusion Policy's low-dim PushT observation, in the body frame.

Recovered from the dataset (median of the recorded keypoints mapped back through the recorded
pose; per-point spread ≤ 0.03 px), in the order the observation lists them.
"""


def _box_corners(box: tuple[float, float, float, float]) -> tuple[tuple[float, float], ...]:
    xmin, xmax, ymin, ymax = box
    return ((xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax))


_BAR_CORNERS = _box_corners(BAR_BOX)
_STEM_CORNERS = _box_corners(STEM_BOX)
_BAR_AREA = (BAR_BOX[1] - BAR_BOX[0]) * (BAR_BOX[3] - BAR_BOX[2])
_STEM_AREA = (STEM_BOX[1] - STEM_BOX[0]) * (STEM_BOX[3] - STEM_BOX[2])


def t_polygons_world(x: float, y: float, angle: float) -> np.ndarray:
    """World corners of the T's bar and stem at pose ``(x, y, angle)``: shape ``(2, 4, 2)``."""
    c, s = math.cos(angle), math.sin(angle)
    local = np.array([_BAR_CORNERS, _STEM_CORNERS])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([x, y])


def keypoints_world(x: float, y: float, angle: float) -> np.ndarray:
    """The 9 block keypoints in world coordinates at pose ``(x, y, angle)``: shape ``(9, 2)``."""
    c, s = math.cos(angle), math.sin(angle)
    return KEYPOINTS_BODY @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def coverage(
    x: float, y: float, angle: float, goal: tuple[float, float, float] = GOAL_POSE
) -> float:
    """Fraction of the goal T's area covered by the block T at pose ``(x, y, angle)``.

    Exact: both T's are unions of two interior-disjoint boxes, so the overlap is the sum of the
    four box-box overlaps. The block's boxes are expressed in the goal's body frame, where the
    goal boxes are axis-aligned, and clipped against them (Sutherland–Hodgman).
    """
    gx, gy, ga = goal
    gc, gs = math.cos(ga), math.sin(ga)
    # Block pose relative to the goal body: rotation by (angle - ga), origin R(-ga)·(p - g).
    dx, dy = x - gx, y - gy
    tx, ty = gc * dx + gs * dy, -gs * dx + gc * dy
    c, s = math.cos(angle - ga), math.sin(angle - ga)
    # Cheap rejection: the T lies within 84.86 px of its body point (0, 60).
    cx, cy = tx - 60.0 * s, ty + 60.0 * c
    if (cx - 0.0) ** 2 + (cy - 60.0) ** 2 > (2 * 84.86) ** 2:
        return 0.0
    area = 0.0
    for corners, box_area in ((_BAR_CORNERS, _BAR_AREA), (_STEM_CORNERS, _STEM_AREA)):
        quad = [(c * u - s * v + tx, s * u + c * v + ty) for u, v in corners]
        area += _overlap_with_box(quad, box_area, BAR_BOX)
        area += _overlap_with_box(quad, box_area, STEM_BOX)
    return area / T_AREA


def _overlap_with_box(
    quad: list[tuple[float, float]], quad_area: float, box: tuple[float, float, float, float]
) -> float:
    """Area of a convex polygon inside an axis-aligned box."""
    xmin, xmax, ymin, ymax = box
    xs = [p[0] for p in quad]
    ys = [p[1] for p in quad]
    qx0, qx1, qy0, qy1 = min(xs), max(xs), min(ys), max(ys)
    if qx1 <= xmin or qx0 >= xmax or qy1 <= ymin or qy0 >= ymax:
        return 0.0
    if qx0 >= xmin and qx1 <= xmax and qy0 >= ymin and qy1 <= ymax:
        return quad_area
    poly = quad
    if qx0 < xmin:
        poly = _clip(poly, 0, xmin, True)
    if qx1 > xmax and poly:
        poly = _clip(poly, 0, xmax, False)
    if qy0 < ymin and poly:
        poly = _clip(poly, 1, ymin, True)
    if qy1 > ymax and poly:
        poly = _clip(poly, 1, ymax, False)
    if len(poly) < 3:
        return 0.0
    twice = 0.0
    px, py = poly[-1]
    for qx, qy in poly:
        twice += px * qy - qx * py
        px, py = qx, qy
    return abs(twice) * 0.5


def _clip(
    poly: list[tuple[float, float]], axis: int, bound: float, keep_above: bool
) -> list[tuple[float, float]]:
    """Clip a polygon to the half-plane ``p[axis] >= bound`` (or ``<=`` if not keep_above)."""
    out: list[tuple[float, float]] = []
    prev = poly[-1]
    prev_in = (prev[axis] >= bound) if keep_above else (prev[axis] <= bound)
    for cur in poly:
        cur_in = (cur[axis] >= bound) if keep_above else (cur[axis] <= bound)
        if cur_in != prev_in:
            t = (bound - prev[axis]) / (cur[axis] - prev[axis])
            if axis == 0:
                out.append((bound, prev[1] + t * (cur[1] - prev[1])))
            else:
                out.append((prev[0] + t * (cur[0] - prev[0]), bound))
        if cur_in:
            out.append(cur)
        prev, prev_in = cur, cur_in
    return out
