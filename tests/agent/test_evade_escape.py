"""The least-bad escape (evade.py, ``EscapeSpace``): out of the cell only when staying in it means contact."""

import numpy as np
from encircle_agent.evade import EscapeSpace, EvadeParams, check_command
from encircle_agent.tracking import MoverFit
from shapely.geometry import LineString, Point, box

TARGET_SPEED = 20.0 / 3.6
LINEAR = EvadeParams(unicycle=False, max_speed_mps=4.0, max_turn_rate_radps=0.0, dt_s=0.1, horizon_steps=10,
                     slack_buffer_m=0.55)
UNICYCLE = EvadeParams(unicycle=True, max_speed_mps=8.9, max_turn_rate_radps=1.3, dt_s=0.1, horizon_steps=10,
                       slack_buffer_m=0.55)
SLIVER = box(-0.05, -0.05, 0.05, 3.0)  # the cell: a strip straight up the target's path
TARGET, VELOCITY, SAFE = np.array([[0.0, -1.6]]), np.array([[0.0, TARGET_SPEED]]), np.array([1.0])


def _space(bodies=(), contact=(), reach=(), walls=None, wall_contact=0.3, teammate=None):
    return lambda: EscapeSpace(np.array(bodies, float).reshape(-1, 2), np.array(contact, float),
                               np.array(reach, float), walls, wall_contact,
                               None if teammate is None else np.array(teammate, bool))


def _end(result, x=np.zeros(2)):
    return x + result.linear_mps * LINEAR.dt_s


def test_with_no_way_out_in_the_cell_the_robot_leaves_it_sideways():
    # The target comes up the strip faster than the robot can run up it: in the cell every
    # candidate meets it; sideways, out of the cell, none does.
    inside = check_command(np.zeros(2), None, np.zeros(2), 0.0, TARGET, VELOCITY, SAFE, SLIVER, LINEAR)
    assert inside.predicted_slack_m < 0.0 and not inside.left_cell
    out = check_command(np.zeros(2), None, np.zeros(2), 0.0, TARGET, VELOCITY, SAFE, SLIVER, LINEAR, _space())
    assert out.evading and out.left_cell
    assert out.predicted_slack_m > inside.predicted_slack_m
    assert abs(out.linear_mps[0]) > abs(out.linear_mps[1])  # off the path, not along it


def test_the_escape_does_not_leave_the_cell_while_the_cell_has_a_safe_command():
    cell = box(-3.0, -0.05, 0.05, 3.0)
    result = check_command(np.zeros(2), None, np.zeros(2), 0.0, TARGET, VELOCITY, SAFE, cell, LINEAR, _space())
    assert result.evading and not result.left_cell and result.predicted_slack_m >= 0.0


def test_the_escape_space_is_not_built_for_a_mover_out_of_reach():
    calls = []

    def space():
        calls.append(1)
        return _space()()

    far = np.array([[0.0, -30.0]])
    result = check_command(np.zeros(2), None, np.zeros(2), 0.0, far, VELOCITY, SAFE, SLIVER, LINEAR, space)
    assert not result.evading and not calls


def test_a_command_into_a_wall_is_predicted_standing_at_it_while_the_target_comes_on():
    # Running ahead of the target at its own speed, 2 m in front of it, keeps the margin on an
    # open floor. With a wall 1.5 m ahead the robot will stand at the wall after a few steps (the
    # cell stops it there) and the target comes on: the command is no longer kept, and the robot
    # turns off the target's path while it still has the room.
    x, nominal = np.zeros(2), np.array([0.0, TARGET_SPEED])
    target = np.array([[0.0, -2.0]])
    wall = LineString([(-5.0, 1.5), (5.0, 1.5)])
    cell = box(-3.0, -0.5, 3.0, 1.2)
    open_floor = check_command(x, None, nominal, 0.0, target, VELOCITY, SAFE, cell, LINEAR, _space())
    assert not open_floor.evading and open_floor.predicted_slack_m >= LINEAR.slack_buffer_m
    walled = check_command(x, None, nominal, 0.0, target, VELOCITY, SAFE, cell, LINEAR,
                           _space(walls=wall, wall_contact=0.3))
    assert walled.evading and not walled.left_cell
    assert abs(walled.linear_mps[0]) > abs(walled.linear_mps[1])  # sideways, off the target's path
    assert walled.predicted_slack_m >= 0.0


def test_the_escape_keeps_a_movers_reach_off():
    # A point obstacle 1.2 m to the right: contact at 0.6 m, one step of its own 0.6 m further.
    # Every first step to the right ends nearer than that: the escape goes left.
    mate = [[1.2, 0.0]]
    result = check_command(np.zeros(2), None, np.zeros(2), 0.0, TARGET, VELOCITY, SAFE, SLIVER, LINEAR,
                           _space(mate, [0.6], [0.6]))
    assert result.left_cell
    end = _end(result)
    assert np.linalg.norm(end - mate[0]) >= 1.2 - 1e-9
    assert end[0] < 0.0


def test_the_escape_stays_off_the_walls_it_sees_along_its_path():
    # Walls close on both sides but the left one ends 0.5 m up: the way out is up and left.
    walls = LineString([(0.45, -5.0), (0.45, 5.0)]).union(LineString([(-0.45, -5.0), (-0.45, 0.5)]))
    result = check_command(np.zeros(2), None, np.zeros(2), 0.0, TARGET, VELOCITY, SAFE, SLIVER, LINEAR,
                           _space(walls=walls, wall_contact=0.3))
    end = _end(result)
    assert walls.distance(LineString([(0.0, 0.0), tuple(end)])) >= 0.3 - 1e-9


def test_a_unicycle_does_not_reverse_through_a_wall_behind_it():
    # Facing the target coming head-on, a wall 1 m behind. Unobstructed, full reverse outruns the
    # target; with the wall, that path stops at the wall after one step and the target comes on:
    # it is no longer the pick, and the pick's first step keeps off the wall.
    wall = LineString([(-1.0, -5.0), (-1.0, 5.0)])
    target, velocity = np.array([[2.0, 0.0]]), np.array([[-TARGET_SPEED, 0.0]])
    cell = Point(0.0, 0.0).buffer(0.06)
    free = check_command(np.zeros(2), 0.0, np.zeros(2), 0.0, target, velocity, SAFE, cell, UNICYCLE, _space())
    assert free.linear_mps[0] < -0.7 * UNICYCLE.max_speed_mps and free.predicted_slack_m >= 0.0
    walled = check_command(np.zeros(2), 0.0, np.zeros(2), 0.0, target, velocity, SAFE, cell, UNICYCLE,
                           _space(walls=wall, wall_contact=0.3))
    assert walled.linear_mps[0] > free.linear_mps[0] and walled.predicted_slack_m < 0.0
    end = walled.linear_mps[0] * UNICYCLE.dt_s
    assert end - (-1.0) >= 0.3 - 1e-9


def test_a_robot_and_a_mover_passing_between_two_steps_count_as_meeting():
    from encircle_agent.evade import _closest_per_step

    rel = np.array([[[-0.7, 0.05], [0.7, 0.05]]])  # from one side to the other in one step
    assert _closest_per_step(rel)[0, 0] == np.float64(0.05)
    assert _closest_per_step(np.array([[[1.0, 0.0], [2.0, 0.0]]]))[0, 0] == 2.0  # now is not counted


def test_a_target_first_seen_has_no_fitted_velocity():
    fit = MoverFit(0.1)
    assert fit.samples(0) == 0
    fit.add(5, {0: (np.zeros(2), 0.05, 5.5)})
    assert fit.samples(0) == 1 and np.array_equal(fit.velocities[0], np.zeros(2))
    fit.add(6, {0: (np.array([0.5, 0.0]), 0.05, 5.5)})
    assert fit.samples(0) == 2


def test_the_agent_predicts_a_target_it_has_no_velocity_for_coming_straight_at_it(monkeypatch):
    # A target first seen this step (out of an obstacle next to the robot, say) has no fitted
    # velocity: predicted standing, the robot would wait for it. It is predicted coming at v_T.
    import encircle_agent.agent as agent_module
    from encircle_agent.agent import TARGET_ID, Agent
    from encircle_msgs_py.robot_config import robot_config
    from encircle_msgs_py.scenario import load_scenario

    agent = Agent(robot_config(load_scenario("table3_mixed"), 1))
    seen = []
    real = agent_module.check_command

    def spy(*args):
        seen.append(np.array(args[5]))
        return real(*args)

    monkeypatch.setattr(agent_module, "check_command", spy)
    x, z = np.zeros(2), np.array([3.0, 4.0])
    call = (x, None, 0.01 * np.eye(2), np.zeros(2), 0.0, z, 0.01 * np.eye(2), Point(0, 0).buffer(2.0), "")
    agent._target_fit.add(10, {TARGET_ID: (z, 0.01, agent._target_speed_mps)})
    agent._avoid_movers(*call)
    np.testing.assert_allclose(seen[-1][0], -z / 5.0 * agent._target_speed_mps)
    agent._target_fit.add(11, {TARGET_ID: (z + [0.1, 0.0], 0.01, agent._target_speed_mps)})
    agent._avoid_movers(*call)
    np.testing.assert_allclose(seen[-1][0], agent._target_fit.velocities[TARGET_ID])
    assert seen[-1][0][0] > 0.0


def test_only_a_mover_seen_this_step_sends_the_robot_out_of_its_cell():
    # The same oncoming target as a fused estimate (not seen this step): the robot stays in the cell.
    args = (np.zeros(2), None, np.zeros(2), 0.0, TARGET, VELOCITY, SAFE, SLIVER, LINEAR, _space())
    assert check_command(*args, np.array([True])).left_cell
    assert not check_command(*args, np.array([False])).left_cell


def test_the_escape_keeps_to_its_side_of_a_teammates_bisector():
    # A teammate 1.0 m to the right stays in its own cell: the step may go toward it, but not past
    # half the contact distance short of the bisector (0.5 − 0.3 = 0.2 m to the right at most).
    mate = [[1.0, 0.0]]
    for walls in (None, LineString([(-0.3, -5.0), (-0.3, 5.0)])):  # with a wall on the left too
        result = check_command(np.zeros(2), None, np.zeros(2), 0.0, TARGET, VELOCITY, SAFE, SLIVER, LINEAR,
                               _space(mate, [0.6], [0.0], walls=walls, wall_contact=0.25, teammate=[True]))
        end = _end(result)
        assert end[0] <= 0.5 - 0.3 + 1e-9
        if walls is not None:
            assert end[0] > 0.0 and result.left_cell


def test_trapped_in_a_margin_the_robot_takes_the_least_deep_step_its_teammates_leave():
    # A wall 0.45 m below (its full margin 0.8 m), two teammates up left and up right 1.3 m off:
    # straight up leaves the margin fastest and keeps to this side of both bisectors.
    from encircle_agent.evade import step_out

    wall = LineString([(-5.0, -0.45), (5.0, -0.45)])
    margin = wall.buffer(0.8)
    mates = [[-0.9, 0.95], [0.95, 0.9]]
    space = _space(mates, [0.7, 0.7], [0.0, 0.0], walls=wall, wall_contact=0.35, teammate=[True, True])()
    result = step_out(np.zeros(2), None, np.zeros(2), 0.0, margin, space, LINEAR)
    assert result.evading
    end = _end(result)
    assert end[1] > 0.2 and wall.distance(Point(end)) > 0.45 + 0.2
    for m in mates:  # on this side of each bisector by half the contact
        u = np.array(m) / np.linalg.norm(m)
        assert 0.5 * np.linalg.norm(m) - end @ u >= 0.35 - 1e-9
    # Standing is kept when no step is shallower.
    assert not step_out(np.zeros(2), None, np.zeros(2), 0.0, Point(5.0, 5.0).buffer(0.1), space, LINEAR).evading


def test_the_cell_says_when_it_leaves_no_way_out_of_an_obstacles_margin():
    # 0.25 m inside a long wall's full margin with a seen teammate 1.05 m behind: its bisector
    # cuts the cell off before the margin ends, so no retreat region, and the margin comes back.
    from encircle_agent.cell import CellParams, Generator, ObstacleShape, build_cell

    wall = ObstacleShape(np.array([[1.0, -50.0], [1.4, -50.0], [1.4, 50.0], [1.0, 50.0], [1.0, -50.0]]),
                         0.0001 * np.eye(2))
    params = CellParams(body_radius_m=0.3, obstacle_uncertainty_m=0.2)
    mate = Generator(np.array([-0.3, 0.0]), 0.0004 * np.eye(2), "robot", relative=True)
    x = np.array([0.75, 0.0])
    squeezed = build_cell(x, 0.01 * np.eye(2), [mate], [wall], params, with_diagnostics=False)
    assert squeezed.retreat is None and squeezed.trapped is not None
    assert squeezed.trapped.contains(Point(x)) and squeezed.trapped.distance(Point(0.4, 0.0)) > 0.0
    alone = build_cell(x, 0.01 * np.eye(2), [], [wall], params, with_diagnostics=False)
    assert alone.retreat is not None and alone.trapped is None


def test_the_agents_escape_space_is_its_own_view_with_the_manifests_bodies():
    # A teammate seen this step enters by its detection plus the robot's own drift, one only
    # heard by its fused block plus λ_P; both at the two radii of the manifest plus that
    # coverage, bounded by their bisectors. The walls keep the cell's obstacle margin too.
    from encircle_agent.agent import Agent
    from encircle_agent.cell import ObstacleShape
    from encircle_agent.consensus import Fused
    from encircle_msgs_py.robot_config import robot_config
    from encircle_msgs_py.scenario import load_scenario

    scenario = load_scenario("table3_mixed")
    agent = Agent(robot_config(scenario, 1))
    radius = {r.id: r.radius_m for r in scenario.robots}
    ids = (0, 1, 2, 3, 4, 5)
    positions = np.array([[9.0, 9.0], [0.0, 0.0], [2.0, 0.0], [0.0, 3.0], [5.0, 5.0], [7.0, 7.0]])
    covs = np.stack([0.04 * np.eye(2)] * 6)
    fused = Fused(ids, positions, covs, 5.0)
    agent._seen = {2: (np.array([2.1, 0.0]), 0.01 * np.eye(2))}
    agent._obstacle_shapes = [ObstacleShape(np.array([[-1.0, -5.0], [-1.0, 5.0]]), 0.01 * np.eye(2))]
    pos_cov = 0.09 * np.eye(2)
    space = agent._escape_space(np.zeros(2), pos_cov, fused, {e: k for k, e in enumerate(ids)}, {2, 3})
    np.testing.assert_array_equal(space.bodies_m, [[2.1, 0.0], [0.0, 3.0]])
    pull = agent._bounds.pull
    drift, wall_margin = agent._cell_params.drift_margin_m, agent._cell_params.obstacle_uncertainty_m
    assert drift > 0.0 and wall_margin >= drift  # the truth's drift, which the escape keeps off as the cell does
    np.testing.assert_allclose(space.contact_m, [radius[1] + radius[2] + pull(0.01 * np.eye(2)) + drift,
                                                 radius[1] + radius[3] + pull(0.04 * np.eye(2)) + pull(pos_cov)])
    assert list(space.teammate) == [True, True] and list(space.reach_m) == [0.0, 0.0]
    assert space.obstacles.distance(Point(0.0, 0.0)) == 1.0
    assert space.obstacle_contact_m == radius[1] + wall_margin + pull(0.01 * np.eye(2))


def test_an_in_cell_evasion_comes_no_nearer_a_wall_than_its_contact_distance():
    # x̂ inside a wall's full margin: the cell's inflation is scaled down and the cell reaches to
    # 0.1 m of the wall. The target comes down from above; the nominal command runs along the
    # wall with too little slack. The in-cell candidate nearest it among those with slack to
    # spare dips toward the wall and ends 0.45 m from it, short of the contact distance (0.5 m)
    # and of the 0.55 m of now: it is not taken.
    x = np.zeros(2)
    wall = LineString([(-10.0, -0.55), (10.0, -0.55)])
    cell = box(-3.0, -0.45, 3.0, 3.0)
    target, velocity = np.array([[0.37, 2.94]]), np.array([[3.58, -4.25]])
    nominal = np.array([3.37, -0.06])
    result = check_command(x, None, nominal, 0.0, target, velocity, SAFE, cell, LINEAR,
                           _space(walls=wall, wall_contact=0.5))
    assert result.evading and not result.left_cell and result.predicted_slack_m >= LINEAR.slack_buffer_m
    assert wall.distance(Point(_end(result))) >= 0.5 - 1e-9


def test_a_loose_teammate_estimate_does_not_hold_a_robot_in_a_movers_way():
    # Three teammates some 9–10 m off, each known only to ±11 m (a fused block under the paper's
    # noise): every first step that comes nearer one of them is inadmissible, and the escape
    # with those contact distances stands while a point obstacle a metre off comes on. With the
    # bare radii as the last resort the robot steps off its path.
    mates = [[9.0, 0.0], [-4.5, 8.5], [-4.5, -8.5]]
    obstacle, velocity = np.array([[0.0, -1.0]]), np.array([[0.0, 2.0]])
    safe = np.array([1.4])
    cell = box(-0.01, -0.01, 0.01, 0.01)  # squeezed to x̂ by the same loose bisectors
    bodies = mates + [[0.0, -1.0]]
    contact, reach, teammate = [11.9, 11.9, 11.9, 1.1], [0.0, 0.0, 0.0, 0.2], [True, True, True, False]

    def space(bare):
        return lambda: EscapeSpace(np.array(bodies, float), np.array(contact, float), np.array(reach, float), None,
                                   0.3, np.array(teammate, bool), None if bare is None else np.array(bare, float))

    held = check_command(np.zeros(2), None, np.zeros(2), 0.0, obstacle, velocity, safe, cell, LINEAR, space(None))
    assert held.predicted_slack_m < 0.0
    out = check_command(np.zeros(2), None, np.zeros(2), 0.0, obstacle, velocity, safe, cell, LINEAR,
                        space([0.6, 0.6, 0.6, 1.1]))
    assert out.evading and out.left_cell
    assert out.predicted_slack_m > held.predicted_slack_m
    end = _end(out)
    assert min(np.linalg.norm(np.array(mates) - end, axis=1)) >= 0.6  # the bare contact kept
