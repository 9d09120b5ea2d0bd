"""Tests of the low-level controllers (paper §IV-F, eq. 18–22; docs/original_implementation.md §8, §10.7)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from encircle_agent.cell import CellParams, Generator, ObstacleShape, build_cell
from encircle_agent.control import STEP_FACTORS, linear_velocity, unicycle_velocity, wrap_to_pi
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point, box

DT = 0.1
KP = 1.0 / DT
GOAL = np.array([10.0, 10.0])


def drive_unicycle(max_speed, max_turn, heading, weighting, stop_within, steps=50):
    """Integrate the world's unicycle contract (Euler, old heading) from the true state, no cell."""
    x = np.zeros(2)
    path = []
    for _ in range(steps):
        if np.linalg.norm(GOAL - x) < stop_within:
            break
        v, omega = unicycle_velocity(x, heading, GOAL, max_speed, max_turn, KP, DT, None, weighting)
        x = x + v * DT * np.array([math.cos(heading), math.sin(heading)])
        heading += omega * DT
        path.append(x)
    return np.array(path)


def drive_linear(max_speed, stop_within=0.1, steps=50):
    x = np.zeros(2)
    path = []
    for _ in range(steps):
        if np.linalg.norm(GOAL - x) < stop_within:
            break
        x = x + linear_velocity(x, GOAL, max_speed, KP) * DT
        path.append(x)
    return np.array(path)


# --- Fig. 7 (docs/original_implementation.md §10.7) --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("case", "max_speed", "heading", "weighting", "stop_within", "first", "steps"),
    [
        ("7a blue", 13.89, 2 * math.pi / 3, "cosine", 0.1, [(-0.180, 0.311), (-0.365, 0.882), (-0.449, 1.681)], 14),
        ("7a black", 13.89, -math.pi / 2, "cosine", 0.2, [(0.0, 0.982), (-0.145, 1.662), (-0.295, 2.000)], 18),
        ("7b unweighted", 9.72, -math.pi / 2, "none", 0.2, [(0.0, -0.972), (0.202, -1.923)], 27),
        ("weighted panel", 9.72, -math.pi / 2, "cosine", 0.1, [(0.0, 0.687), (-0.104, 1.177)], 22),
    ],
)
def test_fig7_unicycle_paths_match_the_reference(case, max_speed, heading, weighting, stop_within, first, steps):
    path = drive_unicycle(max_speed, 2.094, heading, weighting, stop_within)
    np.testing.assert_allclose(path[: len(first)], first, atol=5e-3, err_msg=case)
    assert len(path) == steps, case
    assert np.linalg.norm(path[-1] - GOAL) < stop_within


def test_fig7b_unweighted_path_swings_down_to_minus_5_14():
    path = drive_unicycle(9.72, 2.094, -math.pi / 2, "none", 0.2)
    assert path[:, 1].min() == pytest.approx(-5.14, abs=5e-3)


def test_fig7a_linear_robot_moves_1_389_m_per_step_in_11_steps():
    path = drive_linear(13.89)
    steps = np.linalg.norm(np.diff(np.vstack([np.zeros(2), path]), axis=0), axis=1)
    np.testing.assert_allclose(steps[:-1], 1.389, atol=1e-9)
    assert len(path) == 11
    np.testing.assert_allclose(path[-1], GOAL, atol=1e-9)


# --- linear ---------------------------------------------------------------------------------------


def test_linear_velocity_saturates_the_norm_and_keeps_the_direction():
    u = linear_velocity(np.zeros(2), np.array([30.0, 40.0]), 5.0, KP)
    assert np.linalg.norm(u) == pytest.approx(5.0)
    np.testing.assert_allclose(u / np.linalg.norm(u), [0.6, 0.8])


@settings(max_examples=100, deadline=None, derandomize=True)
@given(
    goal=st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
    speed=st.floats(0.1, 20.0),
    gain=st.floats(0.1, 1.0),
)
def test_linear_step_never_overshoots_the_goal(goal, speed, gain):
    goal = np.array(goal)
    step = linear_velocity(np.zeros(2), goal, speed, gain * KP) * DT
    assert np.linalg.norm(step) <= np.linalg.norm(goal) + 1e-12
    assert np.linalg.norm(goal - step) <= np.linalg.norm(goal) + 1e-12


# --- unicycle ----------------------------------------------------------------------------------------


def test_goal_at_the_robot_gives_zero_command():
    assert unicycle_velocity(np.ones(2), 0.3, np.ones(2), 5.0, 1.3, KP, DT, None) == (0.0, 0.0)


@pytest.mark.parametrize(("goal", "reverses"), [((-1.0, 0.1), True), ((1.0, 0.5), False), ((-0.1, 1.0), True), ((0.1, -1.0), False)])
def test_unicycle_reverses_exactly_when_the_goal_is_more_than_90_degrees_off(goal, reverses):
    v, _ = unicycle_velocity(np.zeros(2), 0.0, np.array(goal), 5.0, 1.3, KP, DT, None)
    assert (v < 0.0) == reverses
    v_unweighted, _ = unicycle_velocity(np.zeros(2), 0.0, np.array(goal), 5.0, 1.3, KP, DT, None, "none")
    assert v_unweighted > 0.0


@pytest.mark.parametrize(("heading", "goal", "sign"), [(0.0, (0.0, 1.0), 1.0), (0.0, (0.0, -1.0), -1.0), (3.0, (1.0, -0.5), 1.0), (-math.pi / 2, (1.0, 1.0), 1.0)])
def test_unicycle_turns_the_short_way(heading, goal, sign):
    _, omega = unicycle_velocity(np.zeros(2), heading, np.array(goal), 5.0, 1.3, KP, DT, None)
    assert math.copysign(1.0, omega) == sign
    assert abs(omega) <= 1.3


def test_wrap_to_pi_maps_to_the_half_open_interval():
    assert wrap_to_pi(math.pi) == pytest.approx(math.pi)
    assert wrap_to_pi(-math.pi) == pytest.approx(math.pi)
    assert wrap_to_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)


def test_step_reduction_sequence_is_bounded_and_ends_at_exactly_zero():
    assert STEP_FACTORS[0] == 1.0 and STEP_FACTORS[-1] == 0.0
    assert all(a > b for a, b in zip(STEP_FACTORS, STEP_FACTORS[1:], strict=False))


def test_unicycle_blocked_ahead_backs_away_inside_the_cell_and_still_turns():
    cell = box(-1.0, -1.0, 0.0, 1.0)  # the robot sits on the edge it faces
    v, omega = unicycle_velocity(np.zeros(2), 0.0, np.array([-0.5, 0.9]), 5.0, 1.3, KP, DT, cell)
    free_v, _ = unicycle_velocity(np.zeros(2), 0.0, np.array([-0.5, 0.9]), 5.0, 1.3, KP, DT, None)
    assert free_v < 0.0 and v == pytest.approx(free_v)  # reversing into the cell is allowed
    v, omega = unicycle_velocity(np.zeros(2), 0.0, np.array([0.5, 0.9]), 5.0, 1.3, KP, DT, cell)
    assert v == pytest.approx(-5.0) and omega > 0.0  # forward leaves the cell: back off at v_max
    slab = box(-0.1, -1.0, 0.0, 1.0)
    v, _ = unicycle_velocity(np.zeros(2), 0.0, np.array([0.5, 0.9]), 5.0, 1.3, KP, DT, slab)
    assert -v * DT <= 0.1 + 1e-9  # only as far as the cell allows
    nowhere = box(-1e-6, -1e-6, 1e-6, 1e-6)
    v, _ = unicycle_velocity(np.zeros(2), 0.0, np.array([0.5, 0.9]), 5.0, 1.3, KP, DT, nowhere)
    assert v == 0.0


def test_unicycle_step_is_shortened_to_fit_the_cell():
    cell = box(-1.0, -1.0, 0.22, 1.0)
    v, _ = unicycle_velocity(np.zeros(2), 0.0, np.array([5.0, 0.0]), 5.0, 1.3, KP, DT, cell)
    assert v * DT == pytest.approx(0.2)  # 0.5 m wanted, 0.4 of it fits


coordinate = st.floats(-6.0, 6.0, allow_nan=False)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(
    x=st.tuples(coordinate, coordinate),
    heading=st.floats(-2 * math.pi, 2 * math.pi),
    goal=st.tuples(coordinate, coordinate),
    others=st.lists(st.tuples(coordinate, coordinate), max_size=4),
    wall=st.tuples(coordinate, coordinate, st.floats(0.2, 3.0), st.floats(0.2, 3.0)),
    speed=st.floats(1.0, 14.0),
    weighting=st.sampled_from(["cosine", "none"]),
)
def test_unicycle_step_stays_inside_the_cell(x, heading, goal, others, wall, speed, weighting):
    x = np.array(x)
    cx, cy, w, h = wall
    obstacle = ObstacleShape(np.array([[cx, cy], [cx + w, cy], [cx + w, cy + h], [cx, cy + h], [cx, cy]]), 0.01 * np.eye(2))
    generators = [Generator(np.array(o), 0.01 * np.eye(2), "robot") for o in others]
    cell = build_cell(x, 0.01 * np.eye(2), generators, [obstacle], CellParams(closing_radius_m=6.0), with_diagnostics=False).polygon
    v, omega = unicycle_velocity(x, heading, np.array(goal), speed, 1.3, KP, DT, cell, weighting)
    end = x + v * DT * np.array([math.cos(heading), math.sin(heading)])
    segment = LineString([x, end]) if v != 0.0 else Point(x)
    assert cell.buffer(1e-7).covers(segment)
    assert abs(omega) <= 1.3 + 1e-12


def test_the_arc_controller_turns_smoothly_toward_a_goal_moving_with_the_target():
    # A goal 4 m ahead and 1 m off the axis, riding at 5 m/s along it: eq. 22 (k_p = 1/Δt) turns
    # at ω_max; the arc controller picks an arc between, and keeps its turn's sense next step.
    from encircle_agent.control import unicycle_arc_velocity, unicycle_velocity

    x, heading, goal, gv = np.zeros(2), 0.0, np.array([4.0, 1.0]), np.array([5.0, 0.0])
    _, w_paper = unicycle_velocity(x, heading, goal, 10.0, 1.3, 10.0, 0.1)
    v, w = unicycle_arc_velocity(x, heading, goal, gv, 10.0, 1.3, 0.1, 5, 0.0)
    assert abs(w_paper) == pytest.approx(1.3)
    assert 0.0 < w < 0.6 and v > 0.0
    _, w2 = unicycle_arc_velocity(x, heading, goal + np.array([0.0, -0.05]), gv, 10.0, 1.3, 0.1, 5, w)
    assert w2 > 0.0


def test_the_arc_controller_keeps_its_first_step_in_the_cell():
    from encircle_agent.control import unicycle_arc_velocity
    from shapely.geometry import box

    cell = box(-0.05, -1.0, 0.05, 1.0)  # nothing ahead or behind on the axis but a few centimetres
    v, _ = unicycle_arc_velocity(np.zeros(2), 0.0, np.array([5.0, 0.0]), np.zeros(2), 10.0, 1.3, 0.1, 5, 0.0, cell)
    assert abs(v) * 0.1 <= 0.05 + 1e-9


def test_a_bad_unicycle_controller_names_the_field_and_the_allowed_values():
    from encircle_msgs_py.scenario import load_scenario

    with pytest.raises(Exception) as err:
        load_scenario("default", overrides={"control": {"unicycle_controller": "mpc"}})
    text = str(err.value)
    assert "unicycle_controller" in text and "arc" in text and "paper" in text


def test_axis_extent_is_the_in_cell_interval_along_the_heading():
    from encircle_agent.control import axis_extent
    from shapely.geometry import box

    cell = box(-1.0, -0.5, 3.0, 0.5)
    behind, ahead = axis_extent(cell, np.zeros(2), 0.0)
    assert behind == pytest.approx(1.0, abs=1e-6) and ahead == pytest.approx(3.0, abs=1e-6)
    behind, ahead = axis_extent(cell, np.zeros(2), math.pi / 2)
    assert behind == pytest.approx(0.5, abs=1e-6) and ahead == pytest.approx(0.5, abs=1e-6)
    assert axis_extent(cell, np.array([5.0, 0.0]), 0.0) == (0.0, 0.0)  # x̂ outside the cell


def test_the_arc_controller_takes_the_short_step_a_tight_cell_allows():
    # Only 4 cm ahead: no grid speed fits (v_max·Δt/6 = 0.17 m); the first step is clipped, not dropped.
    from encircle_agent.control import unicycle_arc_velocity
    from shapely.geometry import box

    cell = box(-0.02, -1.0, 0.04, 1.0)
    v, _ = unicycle_arc_velocity(np.zeros(2), 0.0, np.array([5.0, 0.0]), np.zeros(2), 10.0, 1.3, 0.1, 5, 0.0, cell)
    assert 0.03 < v * 0.1 <= 0.04 + 1e-9


@pytest.mark.parametrize("controller", ["arc", "paper"])
def test_inside_a_margin_the_unicycle_steps_out_first(controller):
    # The goal rides away behind and to the side (with the target); the margin's way out lies
    # ahead along the axis. Turning in place toward the goal would leave the robot where the
    # truth's drift carries it into the wall; it steps forward out of the margin at once.
    from encircle_agent.control import unicycle_arc_velocity, unicycle_velocity
    from shapely.geometry import Point, box

    cell = box(-0.3, -0.3, 1.0, 0.3)
    retreat = box(0.4, -0.3, 1.0, 0.3)
    goal, goal_velocity = np.array([-0.2, -0.25]), np.array([-3.0, 0.0])
    if controller == "arc":
        v, _ = unicycle_arc_velocity(np.zeros(2), 0.0, goal, goal_velocity, 8.0, 1.3, 0.1, 5, 0.0, cell, retreat)
    else:
        v, _ = unicycle_velocity(np.zeros(2), 0.0, goal, 8.0, 1.3, 10.0, 0.1, cell, retreat=retreat)
    assert retreat.buffer(1e-3).covers(Point(v * 0.1, 0.0))
    assert cell.buffer(1e-9).covers(Point(v * 0.1, 0.0))
    # Without the retreat region both go for the goal behind instead.
    if controller == "arc":
        v0, _ = unicycle_arc_velocity(np.zeros(2), 0.0, goal, goal_velocity, 8.0, 1.3, 0.1, 5, 0.0, cell)
    else:
        v0, _ = unicycle_velocity(np.zeros(2), 0.0, goal, 8.0, 1.3, 10.0, 0.1, cell)
    assert v0 <= 0.0


def test_retreat_speed_is_as_slow_as_it_may_be_once_any_step_leaves_the_margin():
    from encircle_agent.control import retreat_speed
    from shapely.geometry import box

    cell = box(-0.3, -0.3, 1.0, 0.3)
    retreat = box(0.4, -0.3, 1.0, 0.3)
    v = retreat_speed(cell, retreat, np.zeros(2), 0.0, 0.1, preferred_mps=0.0)
    assert 0.4 - 1e-3 <= v * 0.1 <= 0.45  # the shortest step into the region
