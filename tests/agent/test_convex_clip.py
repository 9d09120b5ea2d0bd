"""The convex clipper of the closed cell against GEOS's overlay, its reference."""

import numpy as np
import pytest
import shapely
from shapely.geometry import Point, Polygon, box

from encircle_agent import cell as cell_mod
from encircle_agent.convex_clip import clip_ring


def _geos_cell(x, z, radius, bounds):
    """The closed cell as GEOS builds it: the buffered disc ∩ a box behind every bisector ∩ the map box."""
    disc = Point(x).buffer(radius, quad_segs=cell_mod.DISC_QUAD_SEGS)
    d = z - x
    s = np.linalg.norm(d, axis=1)
    cuts = 0.5 * s < radius
    geometry = disc
    if cuts.any():
        n = d[cuts] / s[cuts, None]
        m = 0.5 * (x + z[cuts])
        depth = (0.5 * s[cuts] + radius + 1.0)[:, None]
        geometry = shapely.intersection_all(
            np.concatenate([[disc], cell_mod._boxes_behind(m, n, radius + 1.0, depth)]))
    return geometry if bounds is None else geometry.intersection(box(*bounds))


def _random_case(rng):
    x = rng.uniform(-50.0, 50.0, 2)
    radius = rng.uniform(0.5, 12.0)
    k = int(rng.integers(0, 30))
    z = x + rng.normal(scale=radius, size=(k, 2))
    bounds = None
    if rng.random() < 0.5:
        lo = x - rng.uniform(0.1, 1.5 * radius, 2)
        hi = x + rng.uniform(0.1, 1.5 * radius, 2)
        bounds = (lo[0], lo[1], hi[0], hi[1])
    return x, z, radius, bounds


def test_the_closed_cell_is_geos_region_to_rounding():
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(400):
        x, z, radius, bounds = _random_case(rng)
        ours = cell_mod._closed_cell(x, z, radius, bounds)
        ref = _geos_cell(x, z, radius, bounds)
        assert ours.is_valid
        assert ours.is_empty == ref.is_empty
        if ref.is_empty:
            continue
        worst = max(worst, shapely.hausdorff_distance(ours, ref), abs(ours.area - ref.area))
        assert shapely.is_ccw(ours.exterior) == shapely.is_ccw(ref.exterior)  # GEOS's orientation kept
    assert worst < 1e-9


def test_a_cut_through_vertices_keeps_each_once():
    square = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]])  # clockwise
    diagonal = clip_ring(square, np.array([[0.0, 0.0]]), np.array([[1.0, -1.0]]) / np.sqrt(2.0))
    assert Polygon(diagonal).equals(Polygon([(0, 0), (0, 1), (1, 1)]))
    assert len(diagonal) == 3
    side = clip_ring(square, np.array([[0.5, 0.0]]), np.array([[1.0, 0.0]]))
    assert Polygon(side).equals(box(0.0, 0.0, 0.5, 1.0)) and len(side) == 4
    touching = clip_ring(square, np.array([[1.0, 0.0]]), np.array([[1.0, 0.0]]))  # the line on a side
    assert np.array_equal(touching, square)


def test_empty_and_uncut_results():
    square = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]])
    assert clip_ring(square, np.array([[-1.0, 0.0]]), np.array([[1.0, 0.0]])).shape == (0, 2)
    assert np.array_equal(clip_ring(square, np.array([[2.0, 0.0]]), np.array([[1.0, 0.0]])), square)
    x = np.array([3.0, 4.0])
    disc = cell_mod._closed_cell(x, np.empty((0, 2)), 2.0, None)
    assert shapely.hausdorff_distance(disc, Point(x).buffer(2.0, quad_segs=cell_mod.DISC_QUAD_SEGS)) < 1e-12


def test_deepest_first_does_not_depend_on_the_order():
    rng = np.random.default_rng(3)
    ring = 5.0 * cell_mod._UNIT_DISC
    normals = rng.normal(size=(12, 2))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    points = rng.uniform(0.5, 3.0, (12, 1)) * normals
    a = Polygon(clip_ring(ring, points, normals))
    order = rng.permutation(12)
    b = Polygon(clip_ring(ring, points[order], normals[order]))
    assert shapely.hausdorff_distance(a, b) < 1e-12


def test_a_non_convex_ring_is_left_to_geos():
    comb = np.array([[0.0, 0.0], [0.0, 2.0], [1.0, 0.5], [2.0, 2.0], [2.0, 0.0]])  # two teeth above y = 1
    assert clip_ring(comb, np.array([[0.0, 1.0]]), np.array([[0.0, 1.0]])) is None


@pytest.mark.parametrize("seed", range(3))
def test_the_disc_is_geos_buffer(seed):
    rng = np.random.default_rng(seed)
    x, r = rng.uniform(-100, 100, 2), rng.uniform(0.1, 20.0)
    ring = np.asarray(Point(x).buffer(r, quad_segs=cell_mod.DISC_QUAD_SEGS).exterior.coords)[:-1]
    assert np.abs(x + r * cell_mod._UNIT_DISC - ring).max() < 1e-12
