"""World core: the radio link table and the collision / clearance checks."""

import numpy as np
import pytest
from encircle_msgs_py.records import TARGET_ID
from encircle_msgs_py.scenario.model import (
    ExtendedObstacleSpec,
    NoiseSpec,
    PunctualObstacleSpec,
    RobotSpec,
    Scenario,
    TargetSpec,
    WaypointPath,
)
from encircle_world.collisions import clearances
from encircle_world.radio import link_table
from encircle_world.world import World
from shapely.geometry import Polygon


def _table(positions, ranges, live=None, loss=0.0, seed=0, step=0):
    ids = list(positions) if live is None else live
    return link_table(step, 0.1 * step, ids, {i: np.asarray(p, float) for i, p in positions.items()}, ranges, loss,
                      np.random.default_rng(seed))


def test_links_are_symmetric_without_loss():
    rng = np.random.default_rng(2)
    positions = {i: rng.uniform(-20, 20, 2) for i in range(1, 16)}
    t = _table(positions, dict.fromkeys(positions, 12.0))
    assert t.links
    assert all((r, s) in t.links for (s, r) in t.links)
    for i in positions:
        for j in positions:
            near = i != j and np.linalg.norm(positions[i] - positions[j]) <= 12.0
            assert ((i, j) in t.links) == near


def test_link_needs_the_distance_within_both_ranges():
    positions = {1: (0, 0), 2: (10, 0), 3: (0, 5)}
    t = _table(positions, {1: 12.0, 2: 8.0, 3: 12.0})
    assert (1, 2) not in t.links and (2, 1) not in t.links  # 10 m > min(12, 8)
    assert {(1, 3), (3, 1)} <= t.links
    t = _table({1: (0, 0), 2: (8, 0)}, {1: 12.0, 2: 8.0})
    assert t.links == frozenset({(1, 2), (2, 1)})  # exactly at range counts


def test_failed_robots_have_no_links():
    positions = {1: (0, 0), 2: (1, 0), 3: (2, 0)}
    t = _table(positions, dict.fromkeys(positions, 12.0), live=[1, 3])
    assert t.robot_ids == (1, 3)
    assert t.links == frozenset({(1, 3), (3, 1)})
    assert t.degree(1) == 1 and t.senders_to(3) == (1,)


def test_packet_loss_rate_is_close_to_p_and_may_be_asymmetric():
    positions = {i: (float(i), 0.0) for i in range(1, 7)}  # all within range: 30 directed links
    rng = np.random.default_rng(9)
    kept, asymmetric = 0, 0
    steps = 400
    for k in range(steps):
        t = link_table(k, 0.1 * k, positions, {i: np.array(p) for i, p in positions.items()},
                       dict.fromkeys(positions, 12.0), 0.3, rng)
        kept += len(t.links)
        asymmetric += sum((r, s) not in t.links for (s, r) in t.links)
    assert kept / (30 * steps) == pytest.approx(0.7, abs=0.02)
    assert asymmetric > 0


def test_packet_loss_is_reproducible_from_the_seed():
    positions = {i: (float(i), 0.0) for i in range(1, 6)}
    a = _table(positions, dict.fromkeys(positions, 12.0), loss=0.5, seed=4)
    b = _table(positions, dict.fromkeys(positions, 12.0), loss=0.5, seed=4)
    assert a.links == b.links


SQUARE = Polygon([(10, -1), (12, -1), (12, 1), (10, 1)])


def test_robot_robot_collision_uses_the_sum_of_radii():
    c = clearances(np.array([[0, 0], [0.5, 0], [5, 0]]), np.array([0.3, 0.3, 0.2]), np.array([50, 50]),
                   np.zeros((0, 2)), [], robot_ids=[4, 5, 6])
    np.testing.assert_allclose(c.robot_robot_m, [-0.1, -0.1, 4.0])
    assert [(e.kind, e.robot_id, e.other_id) for e in c.events] == [("robot_robot", 4, 5)]
    assert c.events[0].clearance_m == pytest.approx(-0.1)
    assert c.min_robot_clearance_m == pytest.approx(-0.1)
    c = clearances(np.array([[0, 0], [0.61, 0]]), np.array([0.3, 0.3]), np.array([50, 50]), np.zeros((0, 2)), [])
    assert c.events == () and c.min_robot_clearance_m == pytest.approx(0.01)


def test_robot_target_and_punctual_collisions():
    c = clearances(np.array([[0, 0], [3, 0]]), np.array([0.3, 0.4]), np.array([0.2, 0]),
                   np.array([[3.3, 0], [-7, 0]]), [], robot_ids=[1, 2], punctual_ids=[11, 12])
    np.testing.assert_allclose(c.robot_target_m, [-0.1, 2.4])
    np.testing.assert_allclose(c.robot_punctual_m, [3.0, -0.1])
    keys = [(e.kind, e.robot_id, e.other_id) for e in c.events]
    assert keys == [("robot_punctual", 2, 11), ("robot_target", 1, TARGET_ID)]
    assert c.min_clearance_m == pytest.approx(-0.1)
    assert c.min_obstacle_clearance_m == pytest.approx(-0.1)
    assert c.min_target_clearance_m == pytest.approx(-0.1)


def test_robot_extended_clearance_is_signed_and_detects_contact():
    x = np.array([[9.0, 0.0], [9.8, 0.0], [11.0, 0.5], [13.0, 2.0]])
    c = clearances(x, np.full(4, 0.3), np.array([50, 50]), np.zeros((0, 2)), [SQUARE], extended_ids=[77])
    np.testing.assert_allclose(c.robot_extended_m, [0.7, -0.1, -0.8, np.sqrt(2) - 0.3])
    assert [(e.kind, e.robot_id, e.other_id) for e in c.events] == [("robot_extended", 2, 77),
                                                                      ("robot_extended", 3, 77)]


def test_clearance_without_other_bodies_is_infinite():
    c = clearances(np.array([[0.0, 0.0]]), np.array([0.3]), np.array([3.0, 4.0]), np.zeros((0, 2)), [])
    assert c.robot_robot_m[0] == np.inf and c.robot_punctual_m[0] == np.inf and c.robot_extended_m[0] == np.inf
    assert c.min_clearance_m == pytest.approx(4.7)
    assert c.min_obstacle_clearance_m == np.inf


def test_world_counts_a_persisting_contact_once():
    sc = Scenario(target=TargetSpec(path=WaypointPath(waypoints_m=[(30, 0), (40, 0)])),
                  robots=[RobotSpec(id=1, position_m=(0, 0)), RobotSpec(id=2, position_m=(0.5, 0))],
                  punctual_obstacles=[PunctualObstacleSpec(id=3, position_m=(-5, 5))],
                  extended_obstacles=[ExtendedObstacleSpec(id=5, polygon_m=[(-5, -5), (5, -5), (5, -4), (-5, -4)])],
                  noise=NoiseSpec(model_sigma_m=0.0, model_sigma_theta_rad=0.0))
    w = World(sc)
    for _ in range(5):
        w.apply({})
    assert w.last_clearance.min_robot_clearance_m == pytest.approx(-0.1)
    s = w.metrics.summary()
    assert s["collisions"] == 1
    assert s["collision_events"][0]["kind"] == "robot_robot" and s["collision_events"][0]["step"] == 0
    assert s["min_clearance_m"] == pytest.approx(-0.1)
    assert s["min_obstacle_clearance_m"] == pytest.approx(3.7)
