"""The goal grid's row crossings against shapely.contains_xy, point by point."""

import math

import numpy as np
import shapely
from shapely.geometry import Point, Polygon

from encircle_agent import centroid


def _reference_grid(polygon, resolution_m):
    bounds = polygon.bounds
    spacing = centroid.grid_spacing_m(bounds, resolution_m)
    nx = max(1, math.ceil((bounds[2] - bounds[0]) / spacing))
    ny = max(1, math.ceil((bounds[3] - bounds[1]) / spacing))
    xs = 0.5 * (bounds[0] + bounds[2]) + (np.arange(nx) - 0.5 * (nx - 1)) * spacing
    ys = 0.5 * (bounds[1] + bounds[3]) + (np.arange(ny) - 0.5 * (ny - 1)) * spacing
    gx, gy = np.meshgrid(xs, ys)
    gx, gy = gx.ravel(), gy.ravel()
    inside = shapely.contains_xy(polygon, gx, gy)
    return np.stack([gx[inside], gy[inside]], axis=1)


def _shapes(rng):
    for _ in range(150):
        centre = rng.uniform(-40, 40, 2)
        star = rng.uniform(0.5, 6.0, int(rng.integers(3, 40)))  # a star-shaped ring, non-convex
        angles = np.sort(rng.uniform(0, 2 * np.pi, len(star)))
        ring = centre + star[:, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        yield shapely.make_valid(Polygon(ring))
        disc = Point(centre).buffer(rng.uniform(1.0, 8.0))
        hole = Point(centre + rng.normal(size=2)).buffer(0.5)
        yield disc.difference(hole)  # a cell with a hole


def test_row_crossings_pick_the_points_contains_xy_picks():
    rng = np.random.default_rng(5)
    checked = 0
    for shape in _shapes(rng):
        for polygon in shapely.get_parts(shape):
            if not isinstance(polygon, Polygon) or polygon.is_empty:
                continue
            for resolution in (0.05, 0.2, 1.0):
                np.testing.assert_array_equal(centroid.cell_grid(polygon, resolution),
                                              _reference_grid(polygon, resolution))
                checked += 1
    assert checked > 500


def test_a_polygon_of_many_edges_is_left_to_contains_xy(monkeypatch):
    polygon = Point(0, 0).buffer(5.0, quad_segs=64)
    monkeypatch.setattr(centroid, "MAX_CROSSING_TESTS", 10)
    assert centroid._inside_rows(polygon, np.arange(3.0), np.arange(3.0)) is None
    np.testing.assert_array_equal(centroid.cell_grid(polygon, 0.2), _reference_grid(polygon, 0.2))
