"""A robot seen by the camera bounds the safe cell by the detection, whatever the consensus says.

Regression of `crowded` with 50 robots and 50 MDW rounds: the averaging had not converged, so a
neighbour's consensus covariance was 5× too small for its error (σ 0.012 m, error 0.06 m) and two
robots whose own EKF errors sat at the edge of their coverage touched (−8 cm at steps 250 and 254).
The cell's guarantee assumes every generator's covariance bounds its error; a fresh detection's
C = P_i + C_cam does so without any consensus.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from encircle_agent.agent import Agent
from encircle_agent.cell import build_cell
from encircle_msgs_py.records import Detection, Detections, GpsFix
from encircle_msgs_py.robot_config import robot_config
from encircle_msgs_py.scenario import load_scenario
from encircle_msgs_py.scenario.loader import with_robot_count

CAM = 0.01 * np.eye(2)


def _agent_with_wrong_consensus(shift_m: float, detection_bound: bool = True) -> tuple[Agent, np.ndarray]:
    """Robot 1 sees robot 2 1.2 m away; the consensus puts robot 2 ``shift_m`` farther, overconfident."""
    overrides = {"cell": {"detection_bound": detection_bound}}
    scenario = with_robot_count(load_scenario("table2_linear", overrides=overrides), 2)
    agent = Agent(robot_config(scenario, 1))
    x1 = np.asarray(scenario.robot(1).position_m, dtype=float)
    rel = np.array([1.2, 0.0])
    gps = GpsFix(1, 0, 0.0, x1.copy(), 0.04 * np.eye(2))
    seen = Detections(1, 0, 0.0, (Detection("robot", 2, rel, CAM, "map"),))
    agent.begin_step(0, 0.0, gps, seen)
    while not agent.consensus_finished:
        agent.consensus_absorb({})
    fused = agent.consensus.result()
    k = fused.index(2)
    positions, covariances = fused.positions.copy(), fused.covariances.copy()
    positions[k] = x1 + rel + np.array([shift_m, 0.0])  # wrong by 200σ
    covariances[k] = 1e-4 * np.eye(2)
    wrong = dataclasses.replace(fused, positions=positions, covariances=covariances)
    agent.consensus.result = lambda: wrong  # what a non-converged averaging may hand over
    return agent, x1 + rel


def test_a_seen_robot_bounds_the_cell_even_when_the_consensus_is_overconfident_and_wrong():
    agent, x2 = _agent_with_wrong_consensus(shift_m=2.0)
    agent.finish_step()
    cell = agent.diagnostics.cell.polygon
    x1 = agent.estimator.position
    delta = agent.spec.radius_m
    reach = np.asarray(cell.exterior.coords)[:, 0].max() - x1[0]
    # Robot 1 may not advance beyond the midpoint toward what it saw, minus its body.
    assert reach < 0.5 * (x2[0] - x1[0]) - delta
    # The consensus block alone (the paper's generator) would have let it drive into robot 2.
    params = agent._cell_params
    fused = agent.diagnostics.fused
    k = fused.index(2)
    from encircle_agent.cell import Generator

    alone = build_cell(x1, agent.estimator.position_covariance,
                       [Generator(fused.positions[k], fused.covariances[k], "robot")], [], params,
                       with_diagnostics=False).polygon
    assert np.asarray(alone.exterior.coords)[:, 0].max() - x1[0] > x2[0] - x1[0] - delta


def test_an_honest_consensus_leaves_the_cell_as_the_detection_allows():
    agent, x2 = _agent_with_wrong_consensus(shift_m=0.0)
    agent.finish_step()
    cell = agent.diagnostics.cell.polygon
    assert cell.area > 0.0 and agent.contains(agent.estimator.position)



def test_the_detection_bound_is_on_by_default_and_off_gives_the_papers_cell():
    assert load_scenario("table2_linear").cell.detection_bound is True
    agent, x2 = _agent_with_wrong_consensus(shift_m=2.0, detection_bound=False)
    agent.finish_step()
    x1 = agent.estimator.position
    reach = np.asarray(agent.diagnostics.cell.polygon.exterior.coords)[:, 0].max() - x1[0]
    # Only the (wrong) fused block bounds the cell: it reaches past the midpoint to what was seen.
    assert reach > 0.5 * (x2[0] - x1[0])


def _agent_unsure_of_itself(detection_bound: bool) -> Agent:
    """Robot 1 (P = 4 I: λ_P = 6 m with 3σ) sees robots 2 and 3 about 1.5 m away, left and right."""
    # No truth drift: the cell's drift margin (tested in test_agent_cell.py) would shrink both cells alike.
    scenario = with_robot_count(load_scenario("table2_linear", overrides={
        "cell": {"detection_bound": detection_bound, "coverage_convention": "paper"},
        "noise": {"process_noise_on": "estimate"}}), 3)
    agent = Agent(robot_config(scenario, 1))
    x1 = np.asarray(scenario.robot(1).position_m, dtype=float)
    gps = GpsFix(1, 0, 0.0, x1.copy(), 100.0 * np.eye(2))  # an uninformative fix: P stays ≈ P0 = I
    seen = Detections(1, 0, 0.0, (Detection("robot", 2, np.array([1.5, 0.0]), CAM, "map"),
                                  Detection("robot", 3, np.array([-1.4, 0.3]), CAM, "map")))
    agent.begin_step(0, 0.0, gps, seen)
    while not agent.consensus_finished:
        agent.consensus_absorb({})
    agent.finish_step()
    return agent


def test_a_fused_block_whose_margins_exceed_the_distance_gives_way_to_the_detection():
    # With the paper's σ a robot's own λ_P exceeds the spacing: the fused bisectors flip and the
    # paper's cell shrinks to slivers through x̂, and a robot in the target's path cannot move.
    # The detections, relative to x̂, still give a valid cell.
    fused_only = _agent_unsure_of_itself(detection_bound=False).diagnostics.cell.polygon
    agent = _agent_unsure_of_itself(detection_bound=True)
    cell = agent.diagnostics.cell.polygon
    x1 = agent.estimator.position
    assert cell.area > 3.0 * fused_only.area  # with the flipped half-planes kept it could not exceed it
    corners = np.asarray(cell.exterior.coords)
    for rel in (np.array([1.5, 0.0]), np.array([-1.4, 0.3])):  # on x̂'s side of both detections' bisectors
        assert np.all((corners - (x1 + 0.5 * rel)) @ rel <= 1e-9)


def _reach_toward_a_point_obstacle(margin: str) -> tuple[float, float]:
    """Robot 1 (λ_P = 3 m: the prior, paper σ) sees a static point obstacle 7 m ahead; return its cell's reach and R_s."""
    overrides = {"noise": {"convention": "paper"}, "cell": {"obstacle_margin": margin}}
    scenario = with_robot_count(load_scenario("table2_linear", overrides=overrides), 2)
    agent = Agent(robot_config(scenario, 1))
    rel = np.array([7.0, 0.0])
    agent.begin_step(0, 0.0, None, Detections(1, 0, 0.0, (Detection("obstacle", None, rel, 0.09 * np.eye(2), "map"),)))
    while not agent.consensus_finished:
        agent.consensus_absorb({})
    agent.finish_step()
    x1 = agent.estimator.position
    cell = agent.diagnostics.cell.polygon
    return float(np.asarray(cell.exterior.coords)[:, 0].max() - x1[0]), agent._cell_params.closing_radius_m


def test_a_point_obstacle_is_seen_from_the_estimate_so_a_far_one_does_not_pin_the_robot():
    # A point obstacle 12 m away, pulled by 2λ_P (eq. 11) past the robot under paper noise, puts a
    # half-plane through x̂; with the target's it can leave a unicycle a sliver of cell in the
    # target's path. Seen from x̂ only the camera's λ is left.
    reach, closing = _reach_toward_a_point_obstacle("relative")
    assert reach > 2.0  # up to the bisector of x̂ and the obstacle pulled by λ_CAM = 0.9 m (and δ)
    assert reach < 0.5 * (7.0 - 0.9)
    pinned, _ = _reach_toward_a_point_obstacle("paper")
    assert pinned < 0.01  # the paper's pull flips it onto x̂ (the guard)
