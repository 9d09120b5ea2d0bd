"""Tests of the high-level planner and the weighted centroid (paper §IV-E, eq. 15–17, Algorithm 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from encircle_agent.cell import CellParams, Generator, ObstacleShape, build_cell
from encircle_agent.centroid import weighted_centroid
from encircle_agent.planner import Planner, spacing_angle
from encircle_msgs_py.scenario.model import FormationSpec, PlannerSpec
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Point, Polygon, box

ORIGIN = np.zeros(2)
SMALL = 0.01 * np.eye(2)
DISC = Point(0.0, 0.0).buffer(6.0, quad_segs=32)


def planner(seed: int = 0, **spec) -> Planner:
    return Planner(PlannerSpec(**spec), FormationSpec(radius_m=3.0), 12.0, np.random.default_rng(seed))


def in_cell(cell: Polygon, point: np.ndarray, tolerance: float = 1e-7) -> bool:
    return cell.buffer(tolerance).covers(Point(point))


# --- modes ----------------------------------------------------------------------------------


def test_mode_search_starts_above_lost_threshold_and_ends_only_below_found_threshold():
    p = planner()
    target = np.array([20.0, 0.0])
    modes = [p.plan(ORIGIN, DISC, target, var * np.eye(2), {}).mode for var in [1.0, 2000.0, 500.0, 150.0, 50.0, 500.0]]
    assert modes == ["reach", "search", "search", "search", "reach", "reach"]


def test_non_finite_target_means_search():
    p = planner()
    assert p.plan(ORIGIN, DISC, np.array([np.nan, 0.0]), SMALL, {}).mode == "search"


@pytest.mark.parametrize(("distance", "mode"), [(1.4, "reach"), (1.6, "keep"), (3.0, "keep"), (4.4, "keep"), (4.6, "reach")])
def test_keep_mode_holds_within_the_tolerance_band_of_eq_17(distance, mode):
    assert planner().plan(ORIGIN, DISC, np.array([distance, 0.0]), SMALL, {}).mode == mode


# --- search ---------------------------------------------------------------------------------


def test_search_picks_among_near_max_vertices_at_random():
    cell = box(-1.0, -1.0, 5.0, 1.0)
    chosen = set()
    for seed in range(20):
        plan = planner(seed).plan(ORIGIN, cell, ORIGIN, 1e4 * np.eye(2), {})
        chosen.add(tuple(np.round(plan.reference_m, 9)))
        assert in_cell(cell, plan.goal_m)
    assert chosen == {(5.0, 1.0), (5.0, -1.0)}


def test_search_holds_its_direction_for_hold_steps_calls_then_redraws():
    p = planner(seed=3, search_hold_steps=3)
    lost = 1e4 * np.eye(2)
    references = [p.plan(ORIGIN, DISC, ORIGIN, lost, {}).reference_m for _ in range(4)]
    np.testing.assert_allclose(references[1], references[0])
    np.testing.assert_allclose(references[2], references[0])
    assert not np.allclose(references[3], references[0])
    assert np.linalg.norm(references[0]) == pytest.approx(6.0)  # the far point of the cell, not 12 m out


def test_search_counter_resets_when_a_new_search_starts():
    p = planner(search_hold_steps=5)
    lost, found = 1e4 * np.eye(2), SMALL
    p.plan(ORIGIN, DISC, ORIGIN, lost, {})
    p.plan(ORIGIN, DISC, ORIGIN, lost, {})
    assert p.search_counter == 2
    p.plan(ORIGIN, DISC, np.array([20.0, 0.0]), found, {})
    p.plan(ORIGIN, DISC, ORIGIN, lost, {})
    assert p.search_counter == 1


def test_search_follows_the_held_direction_in_a_moved_cell():
    p = planner(seed=1)
    lost = 1e4 * np.eye(2)
    first = p.plan(ORIGIN, DISC, ORIGIN, lost, {})
    direction = first.reference_m / np.linalg.norm(first.reference_m)
    shifted = Point(1.0, 1.0).buffer(3.0, quad_segs=32)
    second = p.plan(np.array([1.0, 1.0]), shifted, ORIGIN, lost, {})
    step = second.reference_m - np.array([1.0, 1.0])
    np.testing.assert_allclose(step / np.linalg.norm(step), direction, atol=1e-9)


# --- reach ----------------------------------------------------------------------------------


def test_reach_goal_moves_toward_the_circle_from_outside():
    target = np.array([20.0, 0.0])
    plan = planner().plan(ORIGIN, DISC, target, SMALL, {})
    assert plan.mode == "reach"
    assert plan.goal_m[0] > 4.0 and abs(plan.goal_m[1]) < 1e-6
    assert np.linalg.norm(plan.goal_m - target) < np.linalg.norm(target)


def test_reach_goal_moves_outward_from_inside():
    target = np.array([1.0, 0.0])
    plan = planner().plan(ORIGIN, DISC, target, SMALL, {})
    assert plan.mode == "reach"
    assert np.linalg.norm(plan.goal_m - target) > 1.0 + 0.5


def test_reach_weight_never_underflows_for_a_target_100_m_away():
    target = np.array([100.0, 0.0])  # log φ ≈ −(0.3)·91² on the nearest cell point: exp underflows
    plan = planner().plan(ORIGIN, DISC, target, SMALL, {})
    assert np.isfinite(plan.goal_m).all()
    assert plan.goal_m[0] > 5.0


# --- keep: Algorithm 1 ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("own", "neighbours", "expected"),
    [
        (math.pi / 4, [0.0, math.pi / 2], math.pi / 4),  # already in the middle
        (0.3, [0.0, math.pi / 2], math.pi / 4),  # moves to the middle
        (0.1, [math.pi / 2, math.pi], 7 * math.pi / 4),  # arc from π ccw through 0 to π/2
        (1.0, [2.0], 2.0 + math.pi - 2 * math.pi),  # one neighbour → antipode
        (2.0, [2.0], 2.0 + math.pi),  # same angle → antipode, not a 2π gap (docs/original_implementation.md §11.13)
        (math.pi, [0.0, 0.0], math.pi),  # two at one angle: the whole circle
        (6.0, [0.5, 5.0], (5.0 + (0.5 + 2 * math.pi - 5.0) / 2) % (2 * math.pi)),
    ],
)
def test_spacing_angle_is_the_midpoint_of_the_ccw_arc_between_neighbours(own, neighbours, expected):
    assert spacing_angle(own, neighbours) == pytest.approx(expected % (2 * math.pi))


def test_keep_gates_neighbours_by_circle_band_and_covariance():
    target = np.array([3.0, 0.0])  # the robot at the origin sits at angle π on the circle
    neighbours = {
        2: (np.array([3.0, 3.0]), SMALL),  # on the circle at π/2
        3: (np.array([3.0, -3.0]), 10.0 * np.eye(2)),  # on the circle but too uncertain
        4: (np.array([3.0, -9.0]), SMALL),  # off the circle
    }
    plan = planner().plan(ORIGIN, DISC, target, SMALL, neighbours)
    assert plan.mode == "keep"
    assert plan.neighbours_on_circle == (2,)
    assert plan.alpha_new == pytest.approx(3 * math.pi / 2)
    np.testing.assert_allclose(plan.reference_m, [3.0, -3.0], atol=1e-12)
    assert plan.goal_m[1] < -1.0


def test_keep_without_neighbours_uses_the_reaching_weight():
    target = np.array([3.0, 0.0])
    plan = planner().plan(ORIGIN, DISC, target, SMALL, {})
    assert plan.mode == "keep" and plan.alpha_new is None and plan.neighbours_on_circle == ()
    np.testing.assert_allclose(plan.reference_m, target)


def test_keep_lists_neighbours_in_ccw_order():
    target = ORIGIN
    neighbours = {7: (np.array([0.0, -3.0]), SMALL), 5: (np.array([0.0, 3.0]), SMALL), 9: (np.array([-3.0, 0.0]), SMALL)}
    plan = planner().plan(np.array([3.0, 0.0]), Point(3.0, 0.0).buffer(3.0), target, SMALL, neighbours)
    assert plan.neighbours_on_circle == (5, 9, 7)


# --- centroid ---------------------------------------------------------------------------------


def test_constant_weight_centroid_equals_the_polygon_centroid():
    shape = Polygon([(0, 0), (6, 0), (6, 1), (1, 1), (1, 5), (0, 5)])  # an L
    centroid = weighted_centroid(shape, lambda q: np.zeros(len(q)), 0.2)
    np.testing.assert_allclose(centroid, shape.centroid.coords[0], atol=0.2)
    assert np.linalg.norm(centroid - np.array(shape.centroid.coords[0])) < 0.05


def test_centroid_log_weights_survive_huge_magnitudes():
    cell = box(0.0, 0.0, 1.0, 1.0)
    centroid = weighted_centroid(cell, lambda q: -1e6 - 1e3 * q[:, 0], 0.05)
    assert np.isfinite(centroid).all() and centroid[0] < 0.05


def test_centroid_downweights_points_beyond_the_reference():
    cell = box(-1.0, -1.0, 1.0, 1.0)
    centroid = weighted_centroid(cell, lambda q: np.zeros(len(q)), 0.05, reference_point=np.array([5.0, 0.0]), robot_position=ORIGIN)
    assert centroid[0] > 0.4


def test_centroid_of_a_tiny_cell_is_inside_it():
    tiny = Point(1.0, 2.0).buffer(1e-6, quad_segs=4)
    centroid = weighted_centroid(tiny, lambda q: np.zeros(len(q)), 0.2)
    np.testing.assert_allclose(centroid, [1.0, 2.0], atol=1e-6)


# --- property: the goal is always in the cell --------------------------------------------------

coordinate = st.floats(-8.0, 8.0, allow_nan=False)


@settings(max_examples=80, deadline=None, derandomize=True)
@given(
    x=st.tuples(coordinate, coordinate),
    others=st.lists(st.tuples(coordinate, coordinate), max_size=4),
    wall=st.tuples(coordinate, coordinate, st.floats(0.2, 4.0), st.floats(0.2, 4.0)),
    target=st.tuples(st.floats(-30.0, 30.0), st.floats(-30.0, 30.0)),
    target_var=st.sampled_from([0.01, 1.0, 1e4]),
    seed=st.integers(0, 1000),
)
def test_goal_always_lies_in_the_cell(x, others, wall, target, target_var, seed):
    x = np.array(x)
    cx, cy, w, h = wall
    obstacle = ObstacleShape(np.array([[cx, cy], [cx + w, cy], [cx + w, cy + h], [cx, cy + h], [cx, cy]]), SMALL)
    generators = [Generator(np.array(o), SMALL, "robot") for o in others]
    cell = build_cell(x, SMALL, generators, [obstacle], CellParams(closing_radius_m=6.0), with_diagnostics=False).polygon
    neighbours = {k + 1: (np.array(o), SMALL) for k, o in enumerate(others)}
    p = planner(seed)
    for _ in range(2):
        plan = p.plan(x, cell, np.array(target), target_var * np.eye(2), neighbours)
        assert np.isfinite(plan.goal_m).all()
        assert in_cell(cell, plan.goal_m)


def test_allclose_of_two_vectors_is_numpys():
    from encircle_agent.planner import allclose

    rng = np.random.default_rng(3)
    specials = [0.0, -0.0, 1e-8, -1e-8, 1e-300, math.inf, -math.inf, math.nan, 1e5, 1.00001e5]
    for _ in range(5000):
        a = rng.normal(size=2) * 10.0 ** rng.integers(-9, 6)
        b = a + rng.normal(size=2) * 10.0 ** rng.integers(-12, 1) * np.abs(a)
        if rng.random() < 0.1:
            a[rng.integers(2)] = specials[rng.integers(len(specials))]
        if rng.random() < 0.1:
            b[rng.integers(2)] = specials[rng.integers(len(specials))]
        assert allclose(a, b) == bool(np.allclose(a, b)), (a, b)


def test_largest_eigenvalue_of_a_float_block_is_the_stack_formulas():
    from encircle_agent.planner import largest_eigenvalue
    from encircle_agent.spectrum import largest_eigenvalues

    rng = np.random.default_rng(4)
    for _ in range(2000):
        a = rng.normal(size=(2, 2)) * 10.0 ** rng.integers(-4, 4)
        c = a @ a.T
        assert largest_eigenvalue(c) == float(largest_eigenvalues(c))
    assert largest_eigenvalue(np.array([[math.nan, 0.0], [0.0, 1.0]])) == math.inf
