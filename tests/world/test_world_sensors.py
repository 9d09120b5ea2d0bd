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
         camera_range=12.0, rng_seed=0, observer_id=1, spacing=1.0):
    robot_ids = [observer_id] + [100 + k for k in range(len(robots))]
    positions = np.vstack([np.asarray(position, float).reshape(1, 2), np.asarray(robots, float).reshape(-1, 2)])
    return camera_detections(
        observer_id, 3, 0.3, position_m=np.asarray(position, float), heading_rad=heading,
        camera_range_m=camera_range, covariance_m2=cov, rng=np.random.default_rng(rng_seed), robot_ids=robot_ids,
        robot_positions_m=positions, target_m=np.asarray(target, float),
        obstacle_ids=[50 + k for k in range(len(obstacles))],
        obstacle_positions_m=np.asarray(obstacles, float).reshape(-1, 2), extended=extended, occlusion=occlusion,
        sample_spacing_m=spacing)


def _ids(det):
    return [(d.kind, d.entity_id) for d in det.items]


def test_camera_sees_only_within_range_inclusive():
    det = _see((0, 0), target=(0, 12.0), robots=[(11.9, 0), (12.1, 0)], obstacles=[(-13, 0), (0, -5)])
    assert _ids(det) == [("target", TARGET_ID), ("robot", 100), ("obstacle", None)]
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
    assert _ids(det) == [("target", TARGET_ID), ("robot", 100), ("robot", 101), ("obstacle", None)]


def test_touching_a_vertex_or_running_along_an_edge_does_not_block():
    det = _see((0, 2), target=(10, 0), extended=WALL)  # the sight line grazes the vertex (5, 1)
    assert _ids(det) == [("target", TARGET_ID)]
    det = _see((0, 1), target=(10, 1), extended=WALL)  # along the top edge
    assert _ids(det) == [("target", TARGET_ID)]
    det = _see((0, 0.9), target=(10, 1.1), extended=WALL)  # just through the corner region
    assert _ids(det) == []


def test_only_the_facing_side_of_an_extended_obstacle_is_reported_in_the_detection_frame():
    det = _see((0, 0), target=(50, 50), extended=WALL)
    assert len(det.stretches) == 1 and det.frame == "map"
    st = det.stretches[0]
    assert st.frame == "map" and not hasattr(st, "entity_id")
    # The face x = 4 only (the back and the sides are edge-on or turned away), corners and midpoint.
    np.testing.assert_allclose(st.points_m, [(4, 1), (4, 0), (4, -1)], atol=1e-12)
    det = _see((0, 0), target=(50, 50), extended=WALL, heading=math.pi / 2)
    np.testing.assert_allclose(det.stretches[0].points_m, [(1, -4), (0, -4), (-1, -4)], atol=1e-12)
    assert det.stretches[0].frame == "body" and det.frame == "body"
    assert _see((-10, 0), target=(50, 50), extended=WALL, camera_range=13.9).stretches == ()


def test_from_a_corner_two_faces_are_seen_as_one_stretch_through_the_corner():
    det = _see((0, -3), target=(50, 50), extended=WALL)
    (st,) = det.stretches
    # Counter-clockwise: down the face x = 4, through the corner (4, −1), along y = −1 (relative to (0, −3)).
    np.testing.assert_allclose(st.points_m + (0, -3), [(4, 1), (4, 0), (4, -1), (5, -1)], atol=1e-12)


def test_parts_beyond_range_are_not_reported():
    long_wall = ExtendedObstacles.from_specs([ExtendedObstacleSpec(id=3, polygon_m=[(5, -20), (6, -20), (6, 20), (5, 20)])])
    (st,) = _see((0, 0), target=(50, 50), extended=long_wall, camera_range=10.0).stretches
    assert np.linalg.norm(st.points_m, axis=1).max() <= 10.0 + 1e-9
    assert st.points_m[:, 1].max() > 8.5 and st.points_m[:, 1].min() < -8.5  # up to the range (a 128-gon)
    np.testing.assert_allclose(st.points_m[:, 0], 5.0, atol=1e-12)
    assert np.abs(np.diff(st.points_m[:, 1])).max() <= 1.0 + 1e-9  # the spacing


def test_an_occluded_obstacle_and_the_hidden_part_of_a_partly_occluded_one_are_not_reported():
    both = ExtendedObstacles.from_specs([
        ExtendedObstacleSpec(id=1, polygon_m=[(2, -1), (4, -1), (4, 1), (2, 1)]),
        ExtendedObstacleSpec(id=2, polygon_m=[(6, -2.5), (7, -2.5), (7, 2.5), (6, 2.5)]),  # inside the shadow
    ])
    det = _see((0, 0), target=(50, 50), extended=both)
    (st,) = det.stretches
    np.testing.assert_allclose(st.points_m[:, 0], 2.0)
    taller = ExtendedObstacles.from_specs([
        ExtendedObstacleSpec(id=1, polygon_m=[(2, -1), (4, -1), (4, 1), (2, 1)]),
        ExtendedObstacleSpec(id=2, polygon_m=[(6, -5), (7, -5), (7, 5), (6, 5)]),  # sticks out above and below
    ])
    det = _see((0, 0), target=(50, 50), extended=taller)
    far = [st.points_m for st in det.stretches if np.allclose(st.points_m[:, 0], 6.0)]
    assert len(far) == 2  # above and below the shadow, which ends at |y| = 3 at x = 6
    for pts in far:
        assert np.abs(pts[:, 1]).min() == pytest.approx(3.0, abs=1e-9)
        assert np.abs(pts[:, 1]).max() == pytest.approx(5.0, abs=1e-9)


def test_a_concave_obstacle_hides_part_of_itself():
    # A U open to the right seen from its left: the inner faces are behind the outer one.
    u = ExtendedObstacles.from_specs([ExtendedObstacleSpec(id=1, polygon_m=[
        (4, -2), (8, -2), (8, -1), (5, -1), (5, 1), (8, 1), (8, 2), (4, 2)])])
    (st,) = _see((0, 0), target=(50, 50), extended=u).stretches
    np.testing.assert_allclose(st.points_m[:, 0], 4.0)


def test_stretch_samples_lie_on_the_true_boundary_within_the_noise():
    sigma = 0.05
    cov = sigma**2 * np.eye(2)
    poly = ExtendedObstacles.from_specs([ExtendedObstacleSpec(id=1, polygon_m=[(3, -2), (6, -3), (7, 2), (4, 3)])])
    boundary = poly.polygons[0].exterior
    from shapely.geometry import Point
    errors = []
    for seed in range(20):
        for st in _see((0, 0.5), target=(50, 50), extended=poly, cov=cov, rng_seed=seed, spacing=0.5).stretches:
            errors += [boundary.distance(Point(p + (0, 0.5))) for p in st.points_m]
    errors = np.array(errors)
    assert len(errors) > 100 and errors.max() < 5 * sigma and 0.3 * sigma < errors.mean() < 1.2 * sigma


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
    assert len(det[1].stretches) == 1  # the face of obstacle 8 turned to robot 1, with no id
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


def test_punctual_obstacles_carry_no_id_and_are_listed_nearest_first():
    det = _see((0, 0), target=(50, 50), obstacles=[(6, 0), (2, 0), (4, 0)])
    obstacles = [d for d in det.items if d.kind == "obstacle"]
    assert [d.entity_id for d in obstacles] == [None, None, None]
    np.testing.assert_allclose([d.relative_position_m[0] for d in obstacles], [2, 4, 6])  # not the file's order
