"""Weighted centroid of a cell: the goal integral of eq. 15, on a regular grid.

x_D = ∫ φ(q) q dA / ∫ φ(q) dA over the cell (paper eq. 15; docs/original_implementation.md §7.5). The integral is
the midpoint rule on a regular grid clipped to the cell by ``shapely.contains_xy``. Weights
are handled in the log domain and shifted by their maximum before ``exp`` (docs/original_implementation.md §11.9), so a
target far away never makes every weight underflow to zero.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import shapely
from shapely.geometry import Polygon

MAX_GRID_POINTS = 40_000
"""Cap on grid points over the bounding box; the spacing is coarsened to respect it."""
MIN_POINTS_PER_SIDE = 32
"""Small cells get a finer grid than ``resolution_m``, at least this many points across."""
MAX_CROSSING_TESTS = 400_000
"""Above this many row-edge pairs, ``shapely.contains_xy`` tests the grid instead."""

LogWeight = Callable[[np.ndarray], np.ndarray]
"""log φ: (M, 2) points → (M,) log-weights (−inf allowed)."""


def grid_spacing_m(bounds: tuple[float, float, float, float], resolution_m: float) -> float:
    """Return the grid spacing for a bounding box: ≤ resolution, finer for small boxes, capped in count."""
    width, height = bounds[2] - bounds[0], bounds[3] - bounds[1]
    spacing = min(resolution_m, max(width, height) / MIN_POINTS_PER_SIDE)
    if not spacing > 0.0:
        return resolution_m
    while math.ceil(width / spacing) * math.ceil(height / spacing) > MAX_GRID_POINTS:
        spacing *= 1.1
    return spacing


def cell_grid(polygon: Polygon, resolution_m: float) -> np.ndarray:
    """Return the grid points (M, 2) inside ``polygon``: cell centres of a regular grid on its bounds."""
    bounds = polygon.bounds
    spacing = grid_spacing_m(bounds, resolution_m)
    nx = max(1, math.ceil((bounds[2] - bounds[0]) / spacing))
    ny = max(1, math.ceil((bounds[3] - bounds[1]) / spacing))
    # Centre the grid on the box so that the residual margin is split evenly on both sides.
    xs = 0.5 * (bounds[0] + bounds[2]) + (np.arange(nx) - 0.5 * (nx - 1)) * spacing
    ys = 0.5 * (bounds[1] + bounds[3]) + (np.arange(ny) - 0.5 * (ny - 1)) * spacing
    inside = _inside_rows(polygon, xs, ys)
    if inside is None:
        gx, gy = np.meshgrid(xs, ys)
        inside = shapely.contains_xy(polygon, gx.ravel(), gy.ravel()).reshape(gx.shape)
    row, col = np.nonzero(inside)  # row by row, as the raveled grid
    return np.stack([xs[col], ys[row]], axis=1)


def _inside_rows(polygon: Polygon, xs: np.ndarray, ys: np.ndarray) -> np.ndarray | None:
    """Return which grid points (rows ys × columns xs) lie inside, by crossings; None if too many edges.

    Why not ``shapely.contains_xy``: it tests each of the ~1,500 points on its own (~0.1 ms a
    cell). Along a grid row, the polygon's edges cross once each or not at all, and a point is
    inside where an odd number of crossings lie to its left (the even-odd rule, holes
    included): between the first and second crossing, the third and fourth, and so on, so a
    row's answer is one comparison of its points per pair of crossings. A point
    exactly on an edge may come out either way, where ``contains_xy`` says outside; grid points
    are centres of grid cells and meet an edge with probability zero.
    """
    rings = [polygon.exterior, *polygon.interiors]
    coords = [np.asarray(r.coords) for r in rings]
    a = np.concatenate([c[:-1] for c in coords])
    b = np.concatenate([c[1:] for c in coords])
    if len(ys) * len(a) > MAX_CROSSING_TESTS:
        return None
    y = ys[:, None]
    crosses = (a[:, 1] <= y) != (b[:, 1] <= y)  # (rows, edges): one end on or below the row, one above
    dy = np.where(a[:, 1] != b[:, 1], b[:, 1] - a[:, 1], 1.0)
    at = np.where(crosses, a[:, 0] + (y - a[:, 1]) * ((b[:, 0] - a[:, 0]) / dy), np.inf)
    at.sort(axis=1)  # each row's crossings from the left, the rows' missing ones (inf) last
    pieces = int(np.isfinite(at).sum(axis=1).max()) // 2  # a convex cell: one piece per row
    inside = np.zeros((len(ys), len(xs)), bool)
    for j in range(pieces):  # inside between the (2j)th and (2j + 1)th crossing
        inside |= (xs > at[:, 2 * j, None]) & (xs < at[:, 2 * j + 1, None])
    return inside


def weighted_centroid(
    polygon: Polygon,
    log_weight: LogWeight,
    resolution_m: float,
    reference_point: np.ndarray | None = None,
    robot_position: np.ndarray | None = None,
    beyond_weight: float = 1.0e-2,
) -> np.ndarray:
    """Return the φ-weighted centroid (2,) of ``polygon`` (eq. 15).

    With both ``reference_point`` p* and ``robot_position`` x̂, points farther from p* than
    x̂ is get their weight multiplied by ``beyond_weight`` (docs/original_implementation.md §7.5 step 3). A cell
    that holds no grid point gives its centroid (or a representative point when the
    centroid falls outside); an empty polygon gives x̂ (or the origin). Never NaN.
    """
    fallback = np.zeros(2) if robot_position is None else np.asarray(robot_position, dtype=float).reshape(2)
    if polygon.is_empty or not np.isfinite(polygon.bounds).all():
        return fallback.copy()
    points = cell_grid(polygon, resolution_m)
    if len(points) == 0:
        return _small_cell_point(polygon, fallback)
    log_w = np.asarray(log_weight(points), dtype=float).reshape(len(points))
    log_w = np.where(np.isnan(log_w), -np.inf, log_w)
    if reference_point is not None and robot_position is not None:
        ref = np.asarray(reference_point, dtype=float).reshape(2)
        robot_distance = np.linalg.norm(fallback - ref)
        beyond = np.linalg.norm(points - ref, axis=1) > robot_distance
        log_w = log_w + np.where(beyond, math.log(beyond_weight), 0.0)  # docs/original_implementation.md §7.5 step 3
    top = log_w.max()
    if not np.isfinite(top):
        weights = np.ones(len(points))  # every weight zero or infinite: fall back to the plain centroid
    else:
        weights = np.exp(log_w - top)  # docs/original_implementation.md §11.9: shift by the maximum, no underflow
    centroid = weights @ points / weights.sum()
    return centroid if np.isfinite(centroid).all() else _small_cell_point(polygon, fallback)


def _small_cell_point(polygon: Polygon, fallback: np.ndarray) -> np.ndarray:
    """Return the polygon's centroid if it lies inside, else a point surely inside it."""
    centroid = polygon.centroid
    if not centroid.is_empty and polygon.covers(centroid):
        point = np.array(centroid.coords[0])
    else:
        point = np.array(polygon.representative_point().coords[0])
    return point if np.isfinite(point).all() else fallback.copy()
