"""A lost target searched for where it is likely to be, near the team (encircle_agent/search.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from encircle_agent.planner import Planner
from encircle_agent.search import ORBIT_MIN_M, PREDICT_HORIZON_S, TEAM_LEASH, SearchGuide
from encircle_msgs_py.scenario.model import FormationSpec, PlannerSpec
from shapely.geometry import Polygon

DT = 0.1


def guide() -> SearchGuide:
    return SearchGuide(DT, usable_variance_m2=4.0, design_speed_mps=5.0, comm_range_m=12.0, camera_range_m=12.0,
                       unseen_inflation=10.0)


def test_without_a_usable_sighting_there_is_no_search_point():
    g = guide()
    assert g.search_point(0, np.zeros(2), []) is None
    g.observe(0, np.array([1.0, 1.0]), 50.0 * np.eye(2), None)  # too uncertain to remember
    g.observe(1, np.array([np.nan, 1.0]), 0.1 * np.eye(2), None)
    assert g.last is None and g.search_point(2, np.zeros(2), []) is None


def test_a_coasting_estimate_is_not_a_sighting_and_a_measured_one_is():
    g = guide()
    g.observe(10, np.array([0.0, 0.0]), 0.001 * np.eye(2), np.array([4.0, 0.0]))
    # Nobody sees it: the consensus carries the same position on, λmax ×10 a step, and the fit decays.
    g.observe(11, np.array([0.0, 0.0]), 0.01 * np.eye(2), np.array([2.0, 0.0]))
    g.observe(12, np.array([0.0, 0.0]), 0.1 * np.eye(2), np.array([1.0, 0.0]))
    assert g.last.step == 10 and g.last.velocity_mps == pytest.approx([4.0, 0.0])
    # Seen again: λmax falls, the sighting is this one (its λmax may grow a little, as a measured one does).
    g.observe(13, np.array([1.0, 0.0]), 0.002 * np.eye(2), np.array([3.0, 0.0]))
    g.observe(14, np.array([1.3, 0.0]), 0.003 * np.eye(2), np.array([3.0, 0.0]))
    assert g.last.step == 14 and g.last.position_m == pytest.approx([1.3, 0.0])
    # Without inflation the consensus cannot tell coasting, so every usable estimate counts.
    plain = SearchGuide(DT, 4.0, 5.0, 12.0, 12.0, unseen_inflation=1.0)
    plain.observe(1, np.zeros(2), 0.001 * np.eye(2), None)
    plain.observe(2, np.ones(2), 1.0 * np.eye(2), None)
    assert plain.last.step == 2


def test_the_last_estimate_moves_on_with_its_velocity_up_to_the_horizon_and_the_design_speed():
    g = guide()
    g.observe(10, np.array([0.0, 0.0]), 0.1 * np.eye(2), np.array([20.0, 0.0]))  # capped at 5 m/s
    far = np.array([-40.0, 0.0])
    # 1 s later: the predicted point (5, 0), approached at the orbit's rim on the robot's side (5 m of doubt)
    assert g.search_point(20, far, []) == pytest.approx([0.0, 0.0])
    # 10 s: the horizon's 20 m, the orbit capped at R_cam/2
    assert g.search_point(10 + 100, far, []) == pytest.approx([5.0 * PREDICT_HORIZON_S - 6.0, 0.0])


def test_near_the_predicted_point_the_robot_is_led_round_it_at_a_growing_radius():
    g = guide()
    g.observe(0, np.zeros(2), 0.1 * np.eye(2), np.zeros(2))
    p = g.search_point(1, np.array([1.0, 0.0]), [])
    assert np.linalg.norm(p) == pytest.approx(ORBIT_MIN_M)
    assert math.atan2(p[1], p[0]) > 0.0  # ahead of the robot's own bearing, counter-clockwise
    later = g.search_point(20, np.array([6.0, 0.0]), [])  # 2 s: 10 m of doubt, capped at R_cam/2
    assert np.linalg.norm(later) == pytest.approx(6.0)


def test_the_search_point_stays_within_radio_reach_of_the_heard_team():
    g = guide()
    g.observe(0, np.array([30.0, 0.0]), 0.1 * np.eye(2), np.zeros(2))
    mates = [np.array([0.0, 1.0]), np.array([0.0, -1.0])]
    p = g.search_point(5, np.zeros(2), mates)
    assert p == pytest.approx([TEAM_LEASH * 12.0, 0.0])
    assert g.search_point(5, np.zeros(2), []) == pytest.approx([30.0 - ORBIT_MIN_M, 0.0])  # alone: straight there


def test_the_planner_searches_toward_the_given_point_and_falls_back_to_the_paper_without_one():
    spec = PlannerSpec()
    cell = Polygon([(-3, -3), (3, -3), (3, 3), (-3, 3)])
    lost = 1e6 * np.eye(2)
    planner = Planner(spec, FormationSpec(), 12.0, np.random.default_rng(0))
    plan = planner.plan(np.zeros(2), cell, np.zeros(2), lost, {}, search_point=np.array([0.0, 20.0]))
    assert plan.mode == "search"
    assert plan.goal_m[1] > 2.0 and abs(plan.goal_m[0]) < 0.5  # toward +y, at the cell's edge
    paper = Planner(spec, FormationSpec(), 12.0, np.random.default_rng(0)).plan(np.zeros(2), cell, np.zeros(2),
                                                                                 lost, {})
    assert paper.mode == "search" and np.linalg.norm(paper.goal_m) > 2.0  # a far corner, as before


def test_the_agent_uses_the_guide_by_default_and_not_with_the_papers_search():
    from encircle_agent.agent import Agent
    from encircle_msgs_py.robot_config import robot_config
    from encircle_msgs_py.scenario import load_scenario

    paper = Agent(robot_config(load_scenario("default", overrides={"planner": {"search_method": "paper"}}), 1))
    predicted = Agent(robot_config(load_scenario("default"), 1))  # the default
    assert paper._search is None and isinstance(predicted._search, SearchGuide)
    predicted._search.observe(0, np.array([1.0, 2.0]), 0.1 * np.eye(2), None)
    point = predicted._search_point(np.array([1.0, 2.0]), 1e6 * np.eye(2), np.array([30.0, 2.0]), {})
    assert point is not None and np.linalg.norm(point - [1.0, 2.0]) == pytest.approx(ORBIT_MIN_M)
