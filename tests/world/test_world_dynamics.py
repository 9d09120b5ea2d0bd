"""World core: true dynamics (eq. 1–3) and command saturation."""

import math

import numpy as np
import pytest
from encircle_msgs_py.records import Command
from encircle_msgs_py.scenario.model import NoiseSpec, RobotSpec, Scenario, TargetSpec, WaypointPath
from encircle_world.dynamics import saturate_command, step_linear, step_unicycle, wrap_angle
from encircle_world.world import World

LINEAR = RobotSpec(id=1, position_m=(0.0, 0.0), max_speed_mps=8.0)
UNICYCLE = RobotSpec(id=2, dynamics="unicycle", position_m=(0.0, 0.0), max_speed_mps=8.0, max_turn_rate_radps=1.3)


def test_linear_step_is_exact_euler_without_noise():
    x = step_linear(np.array([1.0, 2.0]), np.array([3.0, -4.0]), 0.1, None)
    np.testing.assert_allclose(x, [1.3, 1.6], atol=1e-15)


def test_linear_step_adds_the_noise_drawn_by_the_caller():
    x = step_linear(np.array([1.0, 2.0]), np.array([0.0, 0.0]), 0.1, np.array([0.5, -0.25]))
    np.testing.assert_allclose(x, [1.5, 1.75])


def test_unicycle_translates_along_the_old_heading():
    p, th = step_unicycle(np.array([0.0, 0.0]), 0.0, 2.0, 1.0, 0.5, None)
    np.testing.assert_allclose(p, [1.0, 0.0], atol=1e-15)  # uses θ_k = 0, not θ_{k+1} = 0.5
    assert th == pytest.approx(0.5)


def test_unicycle_noise_adds_to_position_and_heading():
    p, th = step_unicycle(np.array([1.0, 1.0]), math.pi / 2, 1.0, 0.0, 1.0, np.array([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(p, [1.1, 2.2], atol=1e-12)
    assert th == pytest.approx(math.pi / 2 + 0.3)


def test_heading_wraps_to_minus_pi_pi():
    _, th = step_unicycle(np.zeros(2), 3.0, 0.0, 2.0, 0.1, None)
    assert th == pytest.approx(3.2 - 2 * math.pi)
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(7 * math.pi / 2) == pytest.approx(-math.pi / 2)
    for a in np.linspace(-20, 20, 101):
        w = wrap_angle(a)
        assert -math.pi < w <= math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-12)


def test_linear_saturation_clips_the_norm_and_keeps_direction():
    v, w = saturate_command(LINEAR, np.array([30.0, 40.0]), 2.0)
    np.testing.assert_allclose(v, [4.8, 6.4])
    assert np.linalg.norm(v) == pytest.approx(8.0)
    assert w == 0.0
    v, _ = saturate_command(LINEAR, np.array([1.0, -2.0]), 0.0)
    np.testing.assert_allclose(v, [1.0, -2.0])


def test_unicycle_saturation_clips_speed_turn_rate_and_drops_lateral():
    v, w = saturate_command(UNICYCLE, np.array([-20.0, 5.0]), -3.0)
    np.testing.assert_allclose(v, [-8.0, 0.0])
    assert w == pytest.approx(-1.3)
    v, w = saturate_command(UNICYCLE, np.array([2.0, 1.0]), 0.5)
    np.testing.assert_allclose(v, [2.0, 0.0])
    assert w == 0.5


def test_non_finite_command_is_treated_as_zero():
    v, w = saturate_command(UNICYCLE, np.array([np.nan, 1.0]), np.inf)
    np.testing.assert_allclose(v, [0.0, 0.0])
    assert w == 0.0


def _noise_free_scenario(*robots: RobotSpec) -> Scenario:
    return Scenario(target=TargetSpec(path=WaypointPath(waypoints_m=[(30.0, 0.0), (40.0, 0.0)])),
                    robots=list(robots), noise=NoiseSpec(model_sigma_m=0.0, model_sigma_theta_rad=0.0))


def test_world_integrates_both_kinds_exactly_with_noise_off():
    sc = _noise_free_scenario(RobotSpec(id=1, position_m=(0.0, 0.0), max_speed_mps=10.0),
                              RobotSpec(id=2, dynamics="unicycle", position_m=(0.0, 5.0), heading_rad=0.0,
                                        max_speed_mps=10.0, max_turn_rate_radps=2.0))
    w = World(sc)
    x1, x2, th = np.array([0.0, 0.0]), np.array([0.0, 5.0]), 0.0
    for k in range(20):
        cmds = {1: Command(1, k, w.t_s, np.array([1.0, 2.0])), 2: Command(2, k, w.t_s, np.array([3.0, 0.0]), 0.5)}
        w.apply(cmds)
        x1 = x1 + 0.1 * np.array([1.0, 2.0])
        x2 = x2 + 0.3 * np.array([math.cos(th), math.sin(th)])
        th = wrap_angle(th + 0.05)
    t = w.truth()
    np.testing.assert_allclose(t.robot_positions_m[0], x1, atol=1e-12)
    np.testing.assert_allclose(t.robot_positions_m[1], x2, atol=1e-12)
    assert t.robot_headings_rad[1] == pytest.approx(th)
    assert math.isnan(t.robot_headings_rad[0])
    assert w.step == 20 and w.t_s == pytest.approx(2.0)


def test_world_unicycle_never_moves_sideways():
    sc = _noise_free_scenario(RobotSpec(id=1, dynamics="unicycle", position_m=(0.0, 0.0), heading_rad=0.7))
    w = World(sc)
    rng = np.random.default_rng(3)
    for k in range(50):
        before = w.truth()
        w.apply({1: Command(1, k, w.t_s, rng.normal(size=2) * 5.0, float(rng.normal()))})
        after = w.truth()
        d = after.robot_positions_m[0] - before.robot_positions_m[0]
        th = before.robot_headings_rad[0]
        assert abs(-math.sin(th) * d[0] + math.cos(th) * d[1]) < 1e-12  # eq. 3


def test_world_missing_command_means_standing_still_and_saturation_applies():
    sc = _noise_free_scenario(RobotSpec(id=1, position_m=(0.0, 0.0), max_speed_mps=6.0),
                              RobotSpec(id=2, position_m=(0.0, 3.0)))
    w = World(sc)
    w.apply({1: Command(1, 0, 0.0, np.array([100.0, 0.0]))})
    np.testing.assert_allclose(w.truth().robot_positions_m, [[0.6, 0.0], [0.0, 3.0]], atol=1e-12)


def test_world_process_noise_moves_the_truth_with_covariance_q():
    sc = Scenario(target=TargetSpec(path=WaypointPath(waypoints_m=[(30.0, 0.0), (40.0, 0.0)])),
                  robots=[RobotSpec(id=1, position_m=(0.0, 0.0))],
                  noise=NoiseSpec(model_sigma_m=0.5, process_noise_on="truth"),
                  end={"kind": "duration", "duration_s": 1000.0})
    w = World(sc)
    steps = []
    for _ in range(2000):
        before = w.truth().robot_positions_m[0]
        w.apply({})
        steps.append(w.truth().robot_positions_m[0] - before)
    cov = np.cov(np.array(steps).T)
    np.testing.assert_allclose(cov, 0.25 * np.eye(2), atol=0.03)


def test_process_noise_on_the_estimate_leaves_the_truth_exact_and_kicks_the_ekf_prediction():
    """docs/original_implementation.md §4.2: the truth executes the command exactly, the robot adds w ~ N(0, Q) to its prediction."""
    from encircle_agent.ekf import make_estimator
    from encircle_msgs_py.scenario.noise import entity_rng, robot_noise, sample_gaussian

    sc = Scenario(target=TargetSpec(path=WaypointPath(waypoints_m=[(30.0, 0.0), (40.0, 0.0)])),
                  robots=[RobotSpec(id=1, position_m=(0.0, 0.0))], noise=NoiseSpec(model_sigma_m=0.5),
                  end={"kind": "duration", "duration_s": 1000.0})
    assert sc.noise.process_noise_on == "estimate"  # the paper convention's default
    w = World(sc)
    for _ in range(50):
        w.apply({})
    np.testing.assert_array_equal(w.truth().robot_positions_m[0], [0.0, 0.0])
    noise = robot_noise(sc, 1)
    rng = entity_rng(sc.seed, "estimate_motion", 1)
    steps = []
    ekf = make_estimator("linear", np.zeros(2), None, noise, 1.0)
    for _ in range(2000):
        before = ekf.position.copy()
        ekf.predict(None, sc.dt_s, sample_gaussian(rng, noise.process))
        steps.append(ekf.position - before)
    np.testing.assert_allclose(np.cov(np.array(steps).T), 0.25 * np.eye(2), atol=0.03)


def test_process_noise_placement_follows_the_noise_convention_unless_set():
    target = TargetSpec(path=WaypointPath(waypoints_m=[(30.0, 0.0), (40.0, 0.0)]))
    robots = [RobotSpec(id=1, position_m=(0.0, 0.0))]
    assert Scenario(target=target, robots=robots, noise={"convention": "reference"}).noise.process_noise_on == "truth"
    assert Scenario(target=target, robots=robots, noise={"convention": "paper"}).noise.process_noise_on == "estimate"
    chosen = Scenario(target=target, robots=robots, noise={"convention": "paper", "process_noise_on": "truth"})
    assert chosen.noise.process_noise_on == "truth"
    # and the cell's coverage convention follows the noise convention unless the file sets it
    assert Scenario(target=target, robots=robots, noise={"convention": "paper"}).cell.coverage_convention == "paper"
    assert Scenario(target=target, robots=robots, noise={"convention": "reference"}).cell.coverage_convention == "reference"
    kept = Scenario(target=target, robots=robots, noise={"convention": "paper"}, cell={"coverage_convention": "reference"})
    assert kept.cell.coverage_convention == "reference"
