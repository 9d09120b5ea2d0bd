"""Target avoidance (evade.py) and the relative obstacle margin (cell.py): the two fixes of the safety sweep."""

import dataclasses
import math

import numpy as np
import pytest
from encircle_agent.cell import CellParams, Generator, ObstacleShape, build_cell
from encircle_agent.evade import EvadeParams, check_command
from encircle_agent.tracking import mover_velocity, velocity_samples
from encircle_msgs_py.robot_config import robot_config
from shapely.geometry import Point, Polygon, box

TARGET_SPEED = 20.0 / 3.6
UNICYCLE = EvadeParams(unicycle=True, max_speed_mps=8.9, max_turn_rate_radps=1.3, dt_s=0.1, horizon_steps=10)
LINEAR = EvadeParams(unicycle=False, max_speed_mps=6.0, max_turn_rate_radps=0.0, dt_s=0.1, horizon_steps=10)
OPEN = Point(0.0, 0.0).buffer(6.0)


def test_mover_velocity_is_the_least_squares_slope_capped_at_the_top_speed():
    steps = np.arange(10.0)
    line = np.stack([0.3 * steps, 0.4 * steps], axis=1)
    np.testing.assert_allclose(mover_velocity(steps[:2], line[:2], 0.1, 10.0), [3.0, 4.0])
    np.testing.assert_allclose(mover_velocity(steps, line, 0.1, 10.0), [3.0, 4.0])
    v = mover_velocity(steps[:2], 10.0 * line[:2], 0.1, TARGET_SPEED)
    assert math.isclose(float(np.linalg.norm(v)), TARGET_SPEED)
    np.testing.assert_array_equal(mover_velocity(steps[:1], line[:1], 0.1, 5.0), [0.0, 0.0])  # first seen: standing
    gap = line.copy()
    gap[3] = np.nan  # a non-finite sample is left out, not spread
    np.testing.assert_allclose(mover_velocity(steps, gap, 0.1, 10.0), [3.0, 4.0])


def test_precise_estimates_follow_a_corner_at_once():
    # Estimates 5 cm off (reference noise), the target turns from +y to −x onto a robot; a
    # ten-sample fit would still say +y two steps after the corner.
    steps = np.arange(10.0)
    before = np.stack([np.zeros(8), TARGET_SPEED * 0.1 * steps[:8]], axis=1)
    after = before[-1] + np.array([[-TARGET_SPEED * 0.1, 0.0], [-2 * TARGET_SPEED * 0.1, 0.0]])
    track = np.vstack([before, after])
    assert velocity_samples(0.05, 0.1, TARGET_SPEED) == 2 and velocity_samples(1.0, 0.1, TARGET_SPEED) >= 8
    np.testing.assert_allclose(mover_velocity(steps, track, 0.1, TARGET_SPEED, sigma_m=0.05), [-TARGET_SPEED, 0.0])
    lagging = mover_velocity(steps, track, 0.1, TARGET_SPEED, sigma_m=1.0)
    assert lagging[1] > 0.0  # the long fit, right for noisy estimates, still sees +y here


def test_mover_velocity_over_the_window_keeps_the_direction_of_noisy_estimates():
    # Fused target estimates ~1 m off each step (paper noise). Two of them give a velocity of any
    # direction; the slope over the window points along the true motion.
    rng = np.random.default_rng(3)
    steps = np.arange(10.0)
    truth = np.stack([np.zeros(10), TARGET_SPEED * 0.1 * steps], axis=1)
    window = pair = 0
    for _ in range(200):
        z = truth + rng.normal(0.0, 1.0, truth.shape)
        for name, v in (("window", mover_velocity(steps, z, 0.1, TARGET_SPEED, sigma_m=1.0)),
                        ("pair", mover_velocity(steps[-2:], z[-2:], 0.1, TARGET_SPEED))):
            within_45 = v[1] / np.linalg.norm(v) > math.cos(math.radians(45.0))
            window += int(within_45 and name == "window")
            pair += int(within_45 and name == "pair")
    assert window >= 190 and pair <= 120


def test_a_side_on_unicycle_in_the_targets_path_backs_out_of_it():
    # The default-scenario contact (30 % loss, seed 3): the target turned a corner onto a robot
    # heading across its new path, whose own goal lay ahead of the target (cos γ ≈ 0: v ≈ 0).
    x, heading = np.array([0.0, 0.0]), 0.0
    target, velocity = np.array([0.0, -1.5]), np.array([0.0, TARGET_SPEED])
    result = check_command(x, heading, np.array([0.05, 0.0]), 1.3, target[None], velocity[None], [1.2], OPEN, UNICYCLE)
    assert result.evading
    assert abs(result.linear_mps[0]) > 0.5 * UNICYCLE.max_speed_mps  # runs along its axis, off the path
    assert result.predicted_slack_m >= -1e-9


def test_a_safe_command_is_left_alone():
    x = np.array([0.0, 0.0])
    result = check_command(x, None, np.array([1.0, 0.0]), 0.0, np.array([[0.0, -3.0]]), np.array([[TARGET_SPEED, 0.0]]),
                           [1.2], OPEN, LINEAR)
    assert not result.evading
    np.testing.assert_array_equal(result.linear_mps, [1.0, 0.0])


def test_the_escape_stays_in_the_cell():
    # The target comes from below; the only free side is the left (x < 0) half-strip of the cell.
    x = np.array([0.0, 0.0])
    cell = box(-3.0, -0.2, 0.05, 0.2)
    result = check_command(x, None, np.zeros(2), 0.0, np.array([[0.0, -1.6]]), np.array([[0.0, TARGET_SPEED]]),
                           [1.3], cell, LINEAR)
    assert result.evading
    end = x + result.linear_mps * LINEAR.dt_s
    assert cell.buffer(1e-9).covers(Point(end))
    assert result.linear_mps[0] < 0.0


def _wall_cell(x, uncertainty):
    wall = ObstacleShape(np.array([[1.0, -5.0], [1.4, -5.0], [1.4, 5.0], [1.0, 5.0], [1.0, -5.0]]), 0.0001 * np.eye(2))
    params = CellParams(body_radius_m=0.3, obstacle_uncertainty_m=uncertainty)
    return build_cell(np.asarray(x, float), 4.0 * np.eye(2), [], [wall], params, with_diagnostics=False)


def test_every_mover_counts_a_moving_obstacle_as_much_as_the_target():
    # A slow obstacle coming from the left and the target passing far below: the obstacle decides.
    x = np.array([0.0, 0.0])
    movers = np.array([[-1.2, 0.0], [0.0, -6.0]])
    velocities = np.array([[2.8, 0.0], [TARGET_SPEED, 0.0]])
    result = check_command(x, None, np.zeros(2), 0.0, movers, velocities, [0.9, 1.2], OPEN, LINEAR)
    assert result.evading and result.predicted_slack_m >= -1e-9
    assert abs(result.linear_mps[1]) > 0.0 or result.linear_mps[0] > 0.0  # off the obstacle's line, or ahead of it
    alone = check_command(x, None, np.zeros(2), 0.0, movers[1:], velocities[1:], [1.2], OPEN, LINEAR)
    assert not alone.evading


def test_a_relative_obstacle_margin_ignores_the_robots_own_uncertainty():
    # λ_P = √(3·4) ≈ 3.5 m would swallow the robot; the outline is seen from x̂, so δ + λ_CAM suffices.
    cell = _wall_cell([0.0, 0.0], 0.0).polygon
    assert cell.bounds[2] <= 1.0 - 0.3 + 1e-6
    assert cell.bounds[2] >= 1.0 - 0.3 - 0.05


def test_inside_the_margin_no_step_brings_the_estimate_nearer_the_obstacle():
    # x̂ is 0.2 m from the wall, inside δ = 0.3: the paper's way scales the inflation in tenths down
    # to 0 (the robot may then touch); the relative margin inflates by the current distance instead.
    result = _wall_cell([0.8, 0.0], 0.0)
    assert result.fallback and "inflation scaled" in result.reason
    assert result.polygon.bounds[2] <= 0.8 + 1e-6
    paper = _wall_cell([0.8, 0.0], None).polygon
    assert paper.bounds[2] > 0.8  # what the relative margin prevents


def test_inside_the_margin_the_cell_says_where_the_margin_ends():
    result = _wall_cell([0.8, 0.0], 0.0)  # 0.2 m from the wall, margin δ + λ_CAM ≈ 0.32 m
    margin = 0.3 + math.sqrt(3.0 * 0.0001)
    wall = box(1.0, -5.0, 1.4, 5.0)
    retreat = result.retreat
    assert retreat is not None and retreat.area > 1.0
    assert result.polygon.buffer(1e-9).covers(retreat)
    assert wall.distance(retreat) >= margin - 1e-9  # all of it outside the full margin
    assert _wall_cell([0.0, 0.0], 0.0).retreat is None  # outside the margin: nothing to leave
    off = CellParams(body_radius_m=0.3, obstacle_uncertainty_m=0.0, retreat_from_margin=False)
    shape = ObstacleShape(np.array([[1.0, -5.0], [1.4, -5.0], [1.4, 5.0], [1.0, 5.0], [1.0, -5.0]]), 0.0001 * np.eye(2))
    assert build_cell(np.array([0.8, 0.0]), 4.0 * np.eye(2), [], [shape], off, with_diagnostics=False).retreat is None


def test_the_truths_drift_cannot_carry_a_robot_into_an_obstacle_when_the_goal_leads_out_of_the_margin():
    # A linear robot 0.2 m from a wall, its goal pulled into it (p* of eq. 16 lies in the wall,
    # ξ small), the truth drifting 3 cm a step toward it. The cell alone keeps the *command* from
    # bringing it nearer, so every drift inward is kept: it is carried into the wall. With the
    # retreat region the goal lies outside the margin and the robot steps back out.
    from encircle_agent.control import linear_velocity
    from encircle_agent.planner import Planner
    from encircle_msgs_py.scenario import load_scenario

    scenario = load_scenario("default")
    shape = ObstacleShape(np.array([[1.0, -5.0], [1.4, -5.0], [1.4, 5.0], [1.0, 5.0], [1.0, -5.0]]), 0.0001 * np.eye(2))
    margin = 0.3 + 0.1 + math.sqrt(3.0 * 0.0001)
    target, drift = np.array([4.2, 0.0]), np.array([0.03, 0.0])

    def gaps(retreat: bool) -> np.ndarray:
        params = CellParams(body_radius_m=0.3, obstacle_uncertainty_m=0.1, retreat_from_margin=retreat)
        planner = Planner(scenario.planner.model_copy(update={"xi": 0.1}), scenario.formation, 12.0,
                          np.random.default_rng(0))
        x, out = np.array([0.8, 0.0]), []
        for _ in range(40):
            cell = build_cell(x, 0.01 * np.eye(2), [], [shape], params, with_diagnostics=False)
            goal = planner.plan(x, cell.polygon, target, 0.01 * np.eye(2), {}, cell.retreat).goal_m
            x = x + linear_velocity(x, goal, 6.0, 10.0) * 0.1 + drift
            out.append(1.0 - x[0])
        return np.array(out)

    with_retreat, without = gaps(True), gaps(False)
    assert with_retreat[5:].min() >= margin - drift[0] - 1e-6  # out of the margin, pushed back one drift at most
    assert without[-1] < 0.0  # the ratchet: in contact, and beyond


def test_the_full_margin_holds_at_an_obstacles_corners_too():
    # The buffer's arcs are chords: drawn at the margin itself they cut up to 1.9 % into it at a
    # corner, which a robot working round the corner takes step after step.
    corner = ObstacleShape(np.array([[2.0, 2.0], [4.0, 2.0], [4.0, 4.0], [2.0, 4.0], [2.0, 2.0]]), 0.0001 * np.eye(2))
    params = CellParams(body_radius_m=0.3, obstacle_uncertainty_m=1.0, closing_radius_m=6.0)
    cell = build_cell(np.zeros(2), 4.0 * np.eye(2), [], [corner], params, with_diagnostics=False).polygon
    margin = 0.3 + 1.0 + float(np.sqrt(3.0 * 0.0001))  # δ + uncertainty + λ_CAM (reference coverage)
    outline = Polygon(corner.points_m)
    boundary = np.asarray(cell.exterior.coords)
    dense = np.concatenate([np.linspace(a, b, 50) for a, b in zip(boundary[:-1], boundary[1:], strict=True)])
    gaps = np.array([outline.distance(Point(q)) for q in dense])
    assert gaps.min() >= margin - 1e-9
    assert gaps.min() <= margin * 1.02  # and not much more


@pytest.mark.slow  # a whole harness run: seconds
def test_the_avoidance_runs_in_the_closed_loop_and_its_horizon_switches_it_off():
    """default, 30 % packet loss, seed 3: a run where a unicycle meets the target after a corner.

    The contact itself is not replayed: it needs the exact trajectory, and another machine's
    last-bit rounding gives another one (docs/architecture.md, Reproducibility). What holds on every machine
    is that the robots evade the target again and again in this run (48 robot-steps of 130
    measured) and never with ``target_avoidance_horizon_s: 0``; the mechanism is
    ``test_a_side_on_unicycle_in_the_targets_path_backs_out_of_it``.
    """
    from encircle_lab.harness import run_harness
    from encircle_msgs_py.scenario import load_scenario

    def evading_robot_steps(control: dict) -> tuple[int, dict]:
        scenario = load_scenario("default", seed=3, overrides={"radio": {"packet_loss": 0.3}, "control": control})
        result = run_harness(scenario, max_steps=130, keep_reports=True)
        count = sum("evading a mover" in report.reason for step in result.reports for report in step.values())
        return count, result.metrics

    evading, metrics = evading_robot_steps({})
    assert evading >= 5, f"the avoidance engaged in {evading} robot-steps"
    assert metrics["collisions"] == 0, metrics["collision_events"]
    assert evading_robot_steps({"target_avoidance_horizon_s": 0.0})[0] == 0


def test_the_truths_drift_is_covered_at_three_sigma_whatever_the_cells_convention():
    # √(3λ) covers 1.7σ of the drift, and a robot standing at a wall's margin meets that one-sided
    # tail every step: the drift's margin must be 3σ whatever the cell's convention.
    from encircle_agent.agent import Agent
    from encircle_agent.cell import coverage_radius
    from encircle_msgs_py.scenario import load_scenario

    scenario = load_scenario("crowded", seed=10)
    assert scenario.noise.process_noise_on == "truth" and scenario.cell.coverage_convention == "reference"
    agent = Agent(robot_config(scenario, scenario.robot_ids[0]))
    q = agent.noise.process[:2, :2]
    three_sigma = 3.0 * math.sqrt(np.linalg.eigvalsh(q).max())
    assert math.isclose(agent._cell_params.obstacle_uncertainty_m, three_sigma)
    seen = agent._bounds.seen_from_here(np.zeros((2, 2)), "map", None)  # a point obstacle's covariance
    assert math.isclose(float(coverage_radius(seen, 3.0, "reference")), three_sigma)
    on_estimate = Agent(robot_config(load_scenario("crowded", seed=10, overrides={"noise": {"convention": "paper"}}), 1))
    assert on_estimate._cell_params.obstacle_uncertainty_m == 0.0  # the truth is exact then


def test_a_command_with_less_slack_than_the_buffer_is_replaced_by_one_with_more():
    # A few centimetres of slack kept can leave no way out once the next step's cell is cut by a
    # teammate. With a buffer of one target step the robot looks for more room while it has it.
    x = np.array([0.0, 0.0])
    target, velocity = np.array([1.0, 0.0]), np.array([-TARGET_SPEED, 0.0])  # from behind, along −x
    nominal = np.array([-TARGET_SPEED, 0.0])  # running ahead of it at its own speed: slack 1.0 − 0.75
    safe = [0.75]
    plain = check_command(x, None, nominal, 0.0, target[None], velocity[None], safe, OPEN, LINEAR)
    assert not plain.evading and 0.0 <= plain.predicted_slack_m < 0.56
    buffered = dataclasses.replace(LINEAR, slack_buffer_m=0.56)
    result = check_command(x, None, nominal, 0.0, target[None], velocity[None], safe, OPEN, buffered)
    assert result.evading and result.predicted_slack_m > plain.predicted_slack_m + 0.03
    assert result.linear_mps[0] < -TARGET_SPEED  # faster ahead of it (v_max 6 m/s)


def test_pinned_between_a_wall_and_the_oncoming_target_the_unicycle_takes_the_least_bad_escape():
    # Facing a wall 0.35 m ahead, the target 1.5 m behind coming on at 5.5 m/s along the axis: no
    # command keeps the margin. Reversing (into the target) is scored like any other candidate;
    # the pick has the largest predicted slack of every in-cell candidate.
    from encircle_agent.evade import _candidates, _closest_per_step, _first_step_in_cell, _paths

    params = EvadeParams(True, 8.0, 1.3, 0.1, 10, 0.55)
    x, cell = np.zeros(2), box(-3.0, -3.0, 0.35, 3.0)
    target, velocity, safe = np.array([-1.5, 0.0]), np.array([5.5, 0.0]), np.array([0.9])
    result = check_command(x, 0.0, np.array([-8.0, 0.0]), 0.0, target[None], velocity[None], safe, cell, params)
    assert result.evading
    lin, ang = _candidates(params)
    paths = _paths(x, 0.0, lin, ang, params)
    ok = _first_step_in_cell(cell, x, paths[:, 0, :])
    steps = np.arange(0, 11)[:, None] * 0.1
    rel = np.concatenate([np.zeros((len(paths), 1, 2)), paths], axis=1) - (target + velocity * steps)[None]
    slack = _closest_per_step(rel).min(axis=1) - safe[0]  # over each step's segment, not its end alone
    assert result.predicted_slack_m >= slack[ok].max() - 1e-9
    assert result.linear_mps[0] > -8.0  # not the nominal full reverse into the target


PINNED_SCENES = {
    # A unicycle 1 m in front of a wall, facing it; the target comes from behind at 5.5 m/s on a
    # path straight through the robot and the wall: it can neither back off (the target) nor go
    # on (the wall), only turn away while creeping. Its start heading is known (a small prior):
    # with the paper's σ = 1 rad no detection places the target within metres of where it is.
    "unicycle_facing_a_wall": """
name: pinned_unicycle
dt_s: 0.1
end: {kind: duration, duration_s: 5.0}
noise: {convention: reference, heading_prior_sigma_rad: 0.05}
robots:
  - {id: 1, dynamics: unicycle, position_m: [1.0, 0.0], heading_rad: 0.0, radius_m: 0.3, max_speed_mps: 8.0}
target:
  speed_mps: 5.5
  path: {kind: waypoints, waypoints_m: [[-20.0, 0.0], [14.0, 0.0]]}
extended_obstacles:
  - {id: 11, name: wall, polygon_m: [[2.0, -6.0], [2.4, -6.0], [2.4, 6.0], [2.0, 6.0]]}
formation: {radius_m: 3.0}
""",
    # A linear robot in the inside corner of an L-shaped wall, the target coming at it along the
    # corner's diagonal and through the corner.
    "linear_in_a_corner": """
name: cornered_linear
dt_s: 0.1
end: {kind: duration, duration_s: 5.0}
noise: {convention: reference}
robots:
  - {id: 1, dynamics: linear, position_m: [0.9, 0.9], radius_m: 0.3, max_speed_mps: 8.0}
target:
  speed_mps: 5.5
  path: {kind: waypoints, waypoints_m: [[-14.0, -14.0], [6.0, 6.0]]}
extended_obstacles:
  - {id: 11, name: corner, polygon_m: [[1.6, -6.0], [2.0, -6.0], [2.0, 2.0], [-6.0, 2.0], [-6.0, 1.6], [1.6, 1.6]]}
formation: {radius_m: 3.0}
""",
}


@pytest.mark.parametrize(("scene", "controller"), [("linear_in_a_corner", "arc"), ("unicycle_facing_a_wall", "arc"),
                                                    ("unicycle_facing_a_wall", "paper")])
def test_a_robot_pinned_between_an_obstacle_and_the_oncoming_target_escapes_without_contact(scene, controller):
    # Closed loop through the harness (camera, EKF, cell, planner, controller, avoidance): the
    # escape must stay off both the wall and the target, and the avoidance must have been needed.
    # Under eq. 21–22 (``paper``) the blocked unicycle's reverse escape is checked like any command.
    from encircle_lab.harness import run_harness
    from encircle_msgs_py.scenario.loader import load_scenario_text

    text = PINNED_SCENES[scene] + f"control: {{unicycle_controller: {controller}}}\n"
    result = run_harness(load_scenario_text(text), keep_reports=True)
    evading = sum("evading a mover" in r.reason for step in result.reports for r in step.values())
    assert evading >= 1
    assert result.metrics["collisions"] == 0, result.metrics["collision_events"]
    assert result.metrics["min_clearance_m"] > 0.0


def test_a_unicycle_looks_ahead_by_its_quarter_turn_beyond_the_horizon():
    from encircle_agent.agent import Agent
    from encircle_msgs_py.robot_config import robot_config
    from encircle_msgs_py.scenario import load_scenario

    scenario = load_scenario("table3_mixed")  # R1 linear, R4 a unicycle
    horizon = round(scenario.control.target_avoidance_horizon_s / scenario.dt_s)
    linear, unicycle = Agent(robot_config(scenario, 1)), Agent(robot_config(scenario, 4))
    assert linear._evade.horizon_steps == horizon
    turn = unicycle._bounds.turn_steps()
    assert turn > 1 and unicycle._evade.horizon_steps == horizon + turn - 1


def test_a_seen_teammate_inside_the_margin_gives_a_retreat_away_from_it_and_a_fused_one_does_not():
    """Two robots the drift carried inside each other's margin step apart (cell._teammate_margins)."""
    p = CellParams(closing_radius_m=6.0, body_radius_m=0.3, drift_margin_m=0.1)
    x = np.zeros(2)
    near = Generator(np.array([0.7, 0.0]), 0.01 * np.eye(2), "robot", relative=True)  # 0.1 m apart, bodies 0.3
    result = build_cell(x, 0.01 * np.eye(2), [near], [], p, with_diagnostics=False)
    retreat = result.retreat
    assert retreat is not None and retreat.area > 1.0
    assert retreat.bounds[2] < -0.05  # wholly on the far side of x̂ from the teammate
    assert result.polygon.buffer(1e-9).contains(retreat)
    # The same teammate known only by its fused block, or seen far enough away: nothing to leave.
    fused = Generator(np.array([0.7, 0.0]), 0.01 * np.eye(2), "robot")
    assert build_cell(x, 0.01 * np.eye(2), [fused], [], p, with_diagnostics=False).retreat is None
    far = Generator(np.array([3.0, 0.0]), 0.01 * np.eye(2), "robot", relative=True)
    assert build_cell(x, 0.01 * np.eye(2), [far], [], p, with_diagnostics=False).retreat is None
    # Without the retreat option the cell is the same and gives no retreat.
    off = CellParams(closing_radius_m=6.0, body_radius_m=0.3, drift_margin_m=0.1, retreat_from_margin=False)
    assert build_cell(x, 0.01 * np.eye(2), [near], [], off, with_diagnostics=False).retreat is None


@pytest.mark.parametrize("params", [LINEAR, UNICYCLE], ids=["linear", "unicycle"])
def test_a_mover_clear_by_far_keeps_the_command_with_a_lower_bound_of_its_slack(params):
    """The shortcut for movers out of reach decides as the predicted paths would, and reports no more slack than they give."""
    from encircle_agent import evade

    params = dataclasses.replace(params, slack_buffer_m=0.5)
    rng = np.random.default_rng(2)
    shortcuts = 0
    for _ in range(300):
        x = rng.uniform(-5, 5, 2)
        heading = float(rng.uniform(-math.pi, math.pi)) if params.unicycle else None
        speed = rng.uniform(-1, 1) * params.max_speed_mps
        lin = np.array([speed, 0.0]) if params.unicycle else rng.normal(size=2) * params.max_speed_mps / 2
        ang = float(rng.uniform(-1, 1) * params.max_turn_rate_radps) if params.unicycle else 0.0
        movers = x + rng.uniform(-40, 40, (2, 2))
        vel = rng.normal(size=(2, 2)) * TARGET_SPEED / 2
        safe = rng.uniform(0.5, 3.0, 2)
        result = check_command(x, heading, lin, ang, movers, vel, safe, OPEN, params)
        path = evade._paths(x, heading, lin[None, :], np.array([ang]), params)[0]  # (H, 2)
        k = np.arange(0, params.horizon_steps + 1)[:, None] * params.dt_s
        rel = np.concatenate([x[None], path])[None] - (movers[:, None, :] + vel[:, None, :] * k[None])
        exact = float((evade._closest_per_step(rel) - safe[:, None]).min())
        if exact >= params.slack_buffer_m:
            assert not result.evading and np.array_equal(result.linear_mps, lin)
        if not result.evading:  # an escape reports its own slack
            assert result.predicted_slack_m <= exact + 1e-12
            shortcuts += result.predicted_slack_m < exact - 1e-9
    assert shortcuts > 50  # the bound was taken, not only the prediction
