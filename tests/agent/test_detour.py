"""Round the obstacle that hides the goal: the tangent rule on the camera's stretches (encircle_agent/detour.py)."""

from __future__ import annotations

import numpy as np
import pytest
from encircle_agent.detour import Barriers, Detour, detour_clearance
from encircle_agent.planner import Planner
from encircle_msgs_py.scenario.model import FormationSpec, PlannerSpec
from shapely.geometry import Point, Polygon


def wall(x0: float, x1: float, y: float, n: int = 9) -> np.ndarray:
    """A stretch along y = const from x0 to x1 (the face the robot below it sees)."""
    return np.column_stack([np.linspace(x0, x1, n), np.full(n, y)])


def test_a_goal_in_the_open_needs_no_detour():
    d = Detour()
    assert d.waypoint(np.zeros(2), np.array([0.0, 10.0]), Barriers([], 1.0)) is None
    assert d.waypoint(np.zeros(2), np.array([0.0, 10.0]), Barriers([wall(2.0, 8.0, 5.0)], 1.0)) is None  # beside the way
    assert d.side == 0


def test_a_hidden_goal_is_reached_round_the_nearer_end_of_the_wall_at_the_clearance():
    d = Detour()
    # A wall from x = −2 to x = 8 at y = 5 between the robot and the goal: the left end is nearer.
    w = d.waypoint(np.zeros(2), np.array([0.0, 10.0]), Barriers([wall(-2.0, 8.0, 5.0)], 1.0))
    assert w is not None and d.side == 1  # left of the way (x < 0)
    assert w[0] < -2.0 and np.linalg.norm(w - [-2.0, 5.0]) == pytest.approx(1.0)
    # Outside the wall's reach: the segment from x̂ to the waypoint passes the end at the clearance.
    from shapely.geometry import LineString
    assert LineString([(0.0, 0.0), tuple(w)]).distance(LineString(wall(-2.0, 8.0, 5.0))) > 0.5


def test_the_side_chosen_is_kept_until_the_other_is_much_shorter():
    d = Detour()
    stretch = [wall(-4.0, 4.5, 5.0)]
    first = d.waypoint(np.zeros(2), np.array([0.0, 10.0]), Barriers(stretch, 1.0))
    assert d.side == 1 and first[0] < -4.0  # left: −4 is nearer than 4.5
    # The robot moved a little right: the right end is now a bit shorter, the side is kept.
    kept = d.waypoint(np.array([0.6, 0.0]), np.array([0.6, 10.0]), Barriers(stretch, 1.0))
    assert d.side == 1 and kept[0] < -4.0
    # Far to the right: the right end is much shorter, the side changes.
    moved = d.waypoint(np.array([4.0, 0.0]), np.array([4.0, 10.0]), Barriers(stretch, 1.0))
    assert d.side == -1 and moved[0] > 4.5


def test_stretches_closer_than_the_robot_can_pass_are_one_barrier():
    d = Detour()
    # Two stretches with a 1 m gap at x = 0 (2 · clearance = 2 m): no way through the gap.
    stretches = [wall(-6.0, -0.5, 5.0), wall(0.5, 3.0, 5.0)]
    w = d.waypoint(np.zeros(2), np.array([0.0, 10.0]), Barriers(stretches, 1.0))
    assert w is not None and abs(w[0]) > 3.0  # round an outer end, not into the gap
    assert w[0] > 3.0  # the right end (3) is nearer than the left (−6)
    # With a wide gap the stretches are two barriers: the one crossed is passed at its own end.
    wide = [wall(-6.0, -3.0, 5.0), wall(0.5 - 0.6, 3.0, 5.0)]
    w2 = Detour().waypoint(np.array([1.0, 0.0]), np.array([1.0, 10.0]), Barriers(wide, 1.0))
    assert w2 is not None and -3.0 < w2[0] < 0.0  # into the gap, past the crossed stretch's left end


def test_the_clearance_is_the_body_and_the_cameras_margin_twice():
    assert detour_clearance(0.3, 0.5) == pytest.approx(1.6)
    with pytest.raises(ValueError, match="clearance_m"):
        Barriers([], 0.0)


def test_the_planner_heads_for_the_waypoint_in_reach_mode_and_the_ring_without_one():
    spec = PlannerSpec()
    # The cell: a robot at the origin below a wall at y = 2 (the cell ends at its face).
    cell = Polygon([(-5, -5), (5, -5), (5, 1.5), (-5, 1.5)])
    target = np.array([0.0, 10.0])
    known = 0.01 * np.eye(2)
    direct = Planner(spec, FormationSpec(), 12.0, np.random.default_rng(0)).plan(np.zeros(2), cell, target, known, {})
    assert direct.mode == "reach" and abs(direct.goal_m[0]) < 0.5  # pressed against the face, straight ahead
    via = np.array([-6.0, 3.0])
    round_ = Planner(spec, FormationSpec(), 12.0, np.random.default_rng(0)).plan(np.zeros(2), cell, target, known, {},
                                                                                target_via=via)
    assert round_.mode == "reach" and round_.goal_m[0] < -2.0  # along the face toward the wall's end
    assert cell.buffer(1e-9).contains(Point(round_.goal_m))


def test_a_robot_pressed_against_a_slanted_face_slides_along_it_toward_the_waypoint():
    """The straight way to the waypoint leaves the cell at x̂ itself: the goal follows the face instead of standing."""
    spec = PlannerSpec()
    # The cell's lower right side is an obstacle's margin slanting up to the right; the robot stands on it.
    cell = Polygon([(-5.0, -4.0), (-5.0, 5.0), (5.0, 5.0), (5.0, 4.0)])
    x = np.array([0.0, 0.0])  # on the face y = 0.8·x (from (−5, −4) to (5, 4))
    target, known = np.array([8.0, -6.0]), 0.01 * np.eye(2)
    via = np.array([6.0, 0.0])  # round the wall's end, due east: straight there leaves the cell at once
    plan = Planner(spec, FormationSpec(), 12.0, np.random.default_rng(0)).plan(x, cell, target, known, {},
                                                                              target_via=via)
    assert plan.mode == "reach"
    assert plan.goal_m[0] > 1.0 and plan.goal_m[1] > 0.5  # up the face toward its end, not standing at x̂
    assert cell.buffer(1e-9).contains(Point(plan.goal_m))


def test_a_robot_behind_a_wall_goes_round_it_to_the_target_in_the_harness():
    """A robot whose target waits behind a wall reaches the circle with the detour and not without."""
    from encircle_lab.harness import run_harness
    from encircle_msgs_py.scenario.loader import load_scenario_data

    def scene(detour: bool):
        # Robot 2 waits beside the target and sees it; robot 1 knows it from robot 2's packets only,
        # with a wall across the straight way.
        robot = {"dynamics": "linear", "radius_m": 0.3, "max_speed_mps": 2.5, "comm_range_m": 25.0,
                 "camera_range_m": 12.0}
        return load_scenario_data({
            "name": "behind_a_wall", "seed": 3, "dt_s": 0.1, "end": {"kind": "duration", "duration_s": 25.0},
            "noise": {"convention": "reference"},
            "robots": [{"id": 1, "position_m": [0.0, 0.0], **robot}, {"id": 2, "position_m": [0.0, 12.5], **robot}],
            "target": {"path": {"kind": "waypoints", "waypoints_m": [[0.0, 9.0], [0.5, 9.0]]}, "speed_mps": 1.0},
            "extended_obstacles": [{"id": 11, "polygon_m": [[-4.0, 3.0], [5.0, 3.0], [5.0, 4.0], [-4.0, 4.0]]}],
            "planner": {"detour": detour},
        })

    ends = {}
    for detour in (False, True):
        res = run_harness(scene(detour))
        ends[detour] = float(np.linalg.norm(res.positions_m[-1, 0] - res.target_m[-1]))
    assert ends[True] < 4.5 < ends[False]
