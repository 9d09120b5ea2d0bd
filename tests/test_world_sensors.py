"""World core: GPS fixes and camera detections (range, occlusion, frames, noise)."""

import math

import numpy as np
import pytest
from encircle_msgs_py.records import TARGET_ID
from encircle_msgs_py.scenario.model import (
    ExtendedObstacleSpec,
    PunctualObstacleSpec,
    RobotSpec,
    Scenario,
    TargetSpec,
    WaypointPath,
)
from encircle_world.obstacles import ExtendedObstacles
from encircle_world.sensors import camera_detections, gps_fix, sample_gaussian
from encircle_world.world import World

ZERO = np.zeros((2, 2))
WALL = ExtendedObstacles.from_specs([ExtendedObstacleSpec(id=9, polygon_m=[(4, -1), (5, -1), (5, 1), (4, 1)])])


def _see(position, target, robots=(), obstacles=(), heading=None, cov=ZERO, extended=None, occlusion=True,
         camera_range=12.0, rng_seed=0, observer_id=1):
    robot_ids = [observer_id] + [100 + k for k in range(len(robots))]
    positions = np.vstack([np.asarray(position, float).reshape(1, 2), np.asarray(robots, float).reshape(-1, 2)])
    return camera_detections(
        observer_id, 3, 0.3, position_m=np.asarray(position, float), heading_rad=heading,
        camera_range_m=camera_range, covariance_m2=cov, rng=np.random.default_rng(rng_seed), robot_ids=robot_ids,
        robot_positions_m=positions, target_m=np.asarray(target, float),
        obstacle_ids=[50 + k for k in range(len(obstacles))],
        obstacle_positions_m=np.asarray(obstacles, float).reshape(-1, 2), extended=extended, occlusion=occlusion)


def _ids(det):
    return [(d.kind, d.entity_id) for d in det.items]


def test_camera_sees_only_within_range_inclusive():
    det = _see((0, 0), target=(0, 12.0), robots=[(11.9, 0), (12.1, 0)], obstacles=[(-13, 0), (0, -5)])
    assert _ids(det) == [("target", TARGET_ID), ("robot", 100), ("obstacle", 51)]
    assert det.robot_id == 1 and det.step == 3 and det.stamp_s == 0.3


def test_camera_never_reports_the_observer_itself():
    det = _see((0, 0), target=(50, 50))
    assert det.items == ()


def test_linear_robot_detection_is_relative_in_map_axes_without_noise():
    det = _see((1, 1), target=(4, 5), robots=[(0, 3)])
    assert all(d.frame == "map" for d in det.items)
    np.testing.assert_allclose(det.items[0].relative_position_m, [3, 4])
    np.testing.assert_allclose(det.items[1].relative_position_m, [-1, 2])


def test_unicycle_detection_is_rotated_into_the_body_frame():
    # Facing +y: the target 2 m ahead is (2, 0); a robot 1 m to the map's −x is on the left: (0, 1).
    det = _see((1, 1), target=(1, 3), robots=[(0, 1)], heading=math.pi / 2)
    assert all(d.frame == "body" for d in det.items)
    np.testing.assert_allclose(det.items[0].relative_position_m, [2, 0], atol=1e-12)
    np.testing.assert_allclose(det.items[1].relative_position_m, [0, 1], atol=1e-12)
    det = _see((0, 0), target=(1, 1), heading=-math.pi / 4)
    np.testing.assert_allclose(det.items[0].relative_position_m, [0, math.sqrt(2)], atol=1e-12)


def test_a_wall_hides_what_is_behind_it():
    det = _see((0, 0), target=(10, 0), robots=[(10, 5), (8, 0.5)], obstacles=[(7, -0.5)], extended=WALL)
    assert _ids(det) == [("robot", 100)]
    det = _see((0, 0), target=(10, 0), robots=[(10, 5), (8, 0.5)], obstacles=[(7, -0.5)], extended=WALL,
               occlusion=False)
    assert _ids(det) == [("target", TARGET_ID), ("robot", 100), ("robot", 101), ("obstacle", 50)]


def test_touching_a_vertex_or_running_along_an_edge_does_not_block():
    det = _see((0, 2), target=(10, 0), extended=WALL)  # the sight line grazes the vertex (5, 1)
    assert _ids(det) == [("target", TARGET_ID)]
    det = _see((0, 1), target=(10, 1), extended=WALL)  # along the top edge
    assert _ids(det) == [("target", TARGET_ID)]
    det = _see((0, 0.9), target=(10, 1.1), extended=WALL)  # just through the corner region
    assert _ids(det) == []


def test_extended_obstacle_outline_is_reported_within_range_in_the_detection_frame():
    det = _see((0, 0), target=(50, 50), extended=WALL)
    assert len(det.outlines) == 1
    out = det.outlines[0]
    assert out.entity_id == 9 and out.frame == "map"
    np.testing.assert_allclose(out.vertices_m, [(4, -1), (5, -1), (5, 1), (4, 1)])
    det = _see((0, 0), target=(50, 50), extended=WALL, heading=math.pi / 2)
    np.testing.assert_allclose(det.outlines[0].vertices_m, [(-1, -4), (-1, -5), (1, -5), (1, -4)], atol=1e-12)
    assert det.outlines[0].frame == "body"
    assert _see((-10, 0), target=(50, 50), extended=WALL, camera_range=13.9).outlines == ()
    assert len(_see((-10, 0), target=(50, 50), extended=WALL, camera_range=14.0).outlines) == 1


def test_camera_noise_has_covariance_r_cam_in_the_body_frame():
    cov = np.array([[0.04, 0.01], [0.01, 0.09]])
    rng = np.random.default_rng(11)
    truth_body = np.array([2.0, 0.0])
    errs = []
    for _ in range(4000):
        det = camera_detections(
            1, 0, 0.0, position_m=np.array([1.0, 1.0]), heading_rad=math.pi / 2, camera_range_m=12.0,
            covariance_m2=cov, rng=rng, robot_ids=[1], robot_positions_m=np.array([[1.0, 1.0]]),
            target_m=np.array([1.0, 3.0]))
        errs.append(det.items[0].relative_position_m - truth_body)
        np.testing.assert_allclose(det.items[0].covariance_m2, cov)
    errs = np.array(errs)
    np.testing.assert_allclose(errs.mean(axis=0), 0.0, atol=0.015)
    np.testing.assert_allclose(np.cov(errs.T), cov, atol=0.006)


def test_gps_noise_statistics_match_the_covariance():
    cov = np.array([[4.0, 1.0], [1.0, 2.0]])
    rng = np.random.default_rng(5)
    fixes = [gps_fix(2, 7, 0.7, np.array([3.0, -1.0]), cov, rng) for _ in range(20000)]
    z = np.array([f.position_m for f in fixes])
    np.testing.assert_allclose(z.mean(axis=0), [3.0, -1.0], atol=0.05)
    np.testing.assert_allclose(np.cov(z.T), cov, rtol=0.05, atol=0.05)
    assert fixes[0].robot_id == 2 and fixes[0].step == 7
    np.testing.assert_allclose(fixes[0].covariance_m2, cov)


def test_zero_covariance_draws_zero_noise():
    np.testing.assert_array_equal(sample_gaussian(np.random.default_rng(0), ZERO, 5), np.zeros((5, 2)))


def _world_scenario() -> Scenario:
    return Scenario(
        target=TargetSpec(path=WaypointPath(waypoints_m=[(0, 0), (20, 0)])),
        robots=[RobotSpec(id=1, position_m=(5, 0)), RobotSpec(id=2, position_m=(-5, 0)),
                RobotSpec(id=3, dynamics="unicycle", position_m=(0, 5), heading_rad=1.0)],
        punctual_obstacles=[PunctualObstacleSpec(id=4, position_m=(2, 2))],
        extended_obstacles=[ExtendedObstacleSpec(id=8, polygon_m=[(-2, -8), (2, -8), (2, -6), (-2, -6)])],
    )


def test_world_sense_gives_each_live_robot_its_readings_and_failed_robots_stay_visible():
    w = World(_world_scenario())
    gps, det, links = w.sense()
    assert sorted(gps) == [1, 2, 3] and sorted(det) == [1, 2, 3]
    assert {d.entity_id for d in det[1].items if d.kind == "robot"} == {2, 3}
    assert det[3].items[0].frame == "body"
    assert [o.entity_id for o in det[1].outlines] == [8]
    w.apply({})
    w.fail(2)
    gps, det, links = w.sense()
    assert sorted(gps) == [1, 3] and 2 not in det
    assert 2 in {d.entity_id for d in det[1].items if d.kind == "robot"}
    assert all(2 not in link for link in links.links) and 2 not in links.robot_ids


def test_world_sense_twice_in_a_step_returns_the_same_readings():
    w = World(_world_scenario())
    a = w.sense()
    b = w.sense()
    np.testing.assert_array_equal(a[0][1].position_m, b[0][1].position_m)
    w.apply({})
    c = w.sense()
    assert c[0][1].step == 1
    assert not np.array_equal(a[0][1].position_m, c[0][1].position_m)


def test_gps_fix_uses_the_robot_noise_covariance_in_the_world():
    w = World(_world_scenario())
    gps, _, _ = w.sense()
    np.testing.assert_allclose(gps[1].covariance_m2, 9.0 * np.eye(2))
    assert gps[1].position_m.shape == (2,)
    assert pytest.approx(w.t_s) == gps[1].stamp_s
