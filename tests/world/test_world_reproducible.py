"""World core: a scenario and its seed fix the whole truth."""

import numpy as np
from encircle_msgs_py.records import Command
from encircle_msgs_py.scenario.model import (
    ExtendedObstacleSpec,
    PunctualObstacleSpec,
    RadioSpec,
    RobotSpec,
    Scenario,
    TargetSpec,
    WaypointPath,
)
from encircle_world.world import World


def _scenario(seed: int) -> Scenario:
    return Scenario(
        seed=seed,
        target=TargetSpec(path=WaypointPath(waypoints_m=[(0, 0), (20, 0), (20, 20)])),
        robots=[RobotSpec(id=1, position_m=(5, 0)), RobotSpec(id=2, position_m=(-5, 3)),
                RobotSpec(id=3, dynamics="unicycle", position_m=(0, -6), heading_rad=2.0)],
        punctual_obstacles=[PunctualObstacleSpec(id=1, position_m=(3, 8), motion="random_walk"),
                            PunctualObstacleSpec(id=2, position_m=(-8, -8))],
        extended_obstacles=[ExtendedObstacleSpec(id=1, polygon_m=[(10, 5), (14, 5), (14, 7), (10, 7)])],
        radio=RadioSpec(packet_loss=0.2),
        noise={"process_noise_on": "truth"},  # the truth's own noise is what this file checks
    )


def _run(seed: int, steps: int = 50):
    w = World(_scenario(seed))
    rng = np.random.default_rng(123)  # the commands are the same for every run
    readings = []
    for k in range(steps):
        gps, det, links = w.sense()
        readings.append((gps[1].position_m.copy(), links.links,
                         [d.relative_position_m.copy() for d in det[3].items]))
        cmds = {i: Command(i, k, w.t_s, rng.normal(size=2) * 4.0, float(rng.normal())) for i in w.robot_ids}
        w.apply(cmds)
    return w.truth(), readings, w.metrics.summary()


def test_same_scenario_and_seed_give_identical_truth_and_readings():
    a, ra, sa = _run(7)
    b, rb, sb = _run(7)
    np.testing.assert_array_equal(a.robot_positions_m, b.robot_positions_m)
    np.testing.assert_array_equal(a.robot_headings_rad, b.robot_headings_rad)
    np.testing.assert_array_equal(a.obstacle_positions_m, b.obstacle_positions_m)
    np.testing.assert_array_equal(a.target_m, b.target_m)
    for (ga, la, da), (gb, lb, db) in zip(ra, rb, strict=True):
        np.testing.assert_array_equal(ga, gb)
        assert la == lb
        assert len(da) == len(db)
        for x, y in zip(da, db, strict=True):
            np.testing.assert_array_equal(x, y)
    assert sa == sb or str(sa) == str(sb)  # NaN != NaN, so fall back to the text


def test_a_different_seed_gives_a_different_truth():
    a, _, _ = _run(7)
    b, _, _ = _run(8)
    assert not np.array_equal(a.robot_positions_m, b.robot_positions_m)
    assert not np.array_equal(a.obstacle_positions_m, b.obstacle_positions_m)
    np.testing.assert_array_equal(a.target_m, b.target_m)  # the target's path has no randomness


def test_world_ends_at_the_end_of_the_target_path():
    w = World(_scenario(0))
    assert w.dt_s == 0.1 and w.step == 0 and w.t_s == 0.0
    n = 0
    while not w.done:
        w.apply({})
        n += 1
    assert abs(w.t_s - 40.0 / (20 / 3.6)) < 0.1 + 1e-9
    np.testing.assert_allclose(w.truth().target_m, [20, 20])
    assert w.metrics.summary()["steps"] == n
