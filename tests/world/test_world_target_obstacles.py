"""World core: the target's paths and the punctual obstacles' motion."""

import math

import numpy as np
import pytest
from encircle_msgs_py.scenario.model import (
    ExtendedObstacleSpec,
    MapSpec,
    ParametricPath,
    PunctualObstacleSpec,
    TargetSpec,
    WaypointPath,
)
from encircle_msgs_py.scenario.noise import entity_rng
from encircle_world.obstacles import ExtendedObstacles, PunctualObstacle
from encircle_world.target import TargetPath
from shapely.geometry import Point, Polygon

DT = 0.1


def _speeds(path: TargetPath, t_end: float, dt: float = DT) -> np.ndarray:
    t = np.arange(0.0, t_end, dt)
    p = np.array([path.position_at(s) for s in t])
    return np.linalg.norm(np.diff(p, axis=0), axis=1) / dt


def test_waypoint_path_runs_at_constant_speed_and_ends_on_time():
    spec = TargetSpec(path=WaypointPath(waypoints_m=[(0, 0), (10, 0), (10, 10)]), speed_mps=2.0)
    path = TargetPath(spec)
    assert path.duration_s == pytest.approx(10.0)
    np.testing.assert_allclose(path.position_at(0.0), [0, 0])
    np.testing.assert_allclose(path.position_at(2.5), [5, 0])
    np.testing.assert_allclose(path.position_at(7.5), [10, 5])
    np.testing.assert_allclose(path.position_at(99.0), [10, 10])
    # Away from the corner every step covers exactly speed·dt.
    for t0, t1 in [(0.0, 1.0), (1.0, 2.0), (2.0, 5.0), (5.0, 6.0), (6.5, 10.0)]:
        step = np.linalg.norm(path.position_at(t1) - path.position_at(t0))
        assert step == pytest.approx(2.0 * (t1 - t0))
    np.testing.assert_allclose(path.velocity_at(1.0), [2.0, 0.0])
    np.testing.assert_allclose(path.velocity_at(6.0), [0.0, 2.0])
    np.testing.assert_allclose(path.velocity_at(11.0), [0.0, 0.0])


def test_start_delay_holds_the_start_point():
    path = TargetPath(TargetSpec(path=WaypointPath(waypoints_m=[(0, 0), (10, 0)]), speed_mps=1.0,
                                 start_delay_s=3.0))
    assert path.duration_s == pytest.approx(13.0)
    np.testing.assert_allclose(path.position_at(2.0), [0, 0])
    np.testing.assert_allclose(path.position_at(4.0), [1, 0])
    np.testing.assert_allclose(path.velocity_at(2.0), [0, 0])


def test_looping_waypoints_return_to_the_start_and_never_end():
    path = TargetPath(TargetSpec(path=WaypointPath(waypoints_m=[(0, 0), (4, 0), (4, 3)], loop=True),
                                 speed_mps=1.0))
    assert math.isinf(path.duration_s)
    np.testing.assert_allclose(path.position_at(12.0), [0, 0], atol=1e-12)  # lap = 4 + 3 + 5
    np.testing.assert_allclose(path.position_at(14.0), [2, 0], atol=1e-12)
    np.testing.assert_allclose(path.position_at(9.5), [2, 1.5], atol=1e-12)  # on the closing side


@pytest.mark.parametrize("kind", ["circle", "figure_eight", "line"])
def test_parametric_paths_keep_constant_speed_within_one_percent(kind):
    spec = TargetSpec(path=ParametricPath(kind=kind, center_m=(1.0, -2.0), radius_m=8.0, heading_rad=0.4,
                                          length_m=30.0, laps=1.5), speed_mps=5.0)
    path = TargetPath(spec)
    speeds = _speeds(path, path.duration_s)
    np.testing.assert_allclose(speeds, 5.0, rtol=0.01)


def test_circle_positions_and_duration():
    spec = TargetSpec(path=ParametricPath(kind="circle", center_m=(1.0, 2.0), radius_m=10.0, heading_rad=0.0,
                                          laps=2.0), speed_mps=5.0)
    path = TargetPath(spec)
    circumference = 2 * math.pi * 10.0
    assert path.duration_s == pytest.approx(2 * circumference / 5.0, rel=1e-6)
    np.testing.assert_allclose(path.position_at(0.0), [11.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(path.position_at(circumference / 4 / 5.0), [1.0, 12.0], atol=1e-4)  # ccw
    np.testing.assert_allclose(path.position_at(path.duration_s + 5.0), [11.0, 2.0], atol=1e-6)
    v = path.velocity_at(0.0)
    np.testing.assert_allclose(v, [0.0, 5.0], atol=1e-9)


def test_figure_eight_crosses_at_the_centre_and_is_oriented_by_heading():
    spec = TargetSpec(path=ParametricPath(kind="figure_eight", center_m=(0.0, 0.0), radius_m=5.0,
                                          heading_rad=math.pi / 2), speed_mps=4.0)
    path = TargetPath(spec)
    np.testing.assert_allclose(path.position_at(0.0), [0, 0], atol=1e-12)
    t = np.linspace(0.0, path.duration_s, 2001)
    p = np.array([path.position_at(s) for s in t])
    # Long axis along +y (heading π/2): y spans ±2r, x spans ±r.
    assert p[:, 1].max() == pytest.approx(10.0, abs=1e-3)
    assert p[:, 1].min() == pytest.approx(-10.0, abs=1e-3)
    assert np.abs(p[:, 0]).max() == pytest.approx(5.0, abs=1e-3)
    np.testing.assert_allclose(p[-1], [0, 0], atol=1e-6)


def test_line_is_centred_on_its_centre_along_its_heading():
    spec = TargetSpec(path=ParametricPath(kind="line", center_m=(5.0, 5.0), heading_rad=math.pi / 2,
                                          length_m=20.0), speed_mps=2.0)
    path = TargetPath(spec)
    assert path.duration_s == pytest.approx(10.0, rel=1e-6)
    np.testing.assert_allclose(path.position_at(0.0), [5, -5], atol=1e-9)
    np.testing.assert_allclose(path.position_at(5.0), [5, 5], atol=1e-6)
    np.testing.assert_allclose(path.position_at(10.0), [5, 15], atol=1e-9)
    np.testing.assert_allclose(path.velocity_at(3.0), [0, 2], atol=1e-9)


MAP = MapSpec(x_min_m=-10.0, x_max_m=10.0, y_min_m=-10.0, y_max_m=10.0)
BOXES = [
    ExtendedObstacleSpec(id=1, polygon_m=[(-2, -2), (2, -2), (2, 2), (-2, 2)]),
    ExtendedObstacleSpec(id=2, polygon_m=[(5, -10), (5.1, -10), (5.1, 3), (5, 3)]),  # a thin wall
]


def test_random_walk_stays_in_the_map_and_out_of_polygons():
    extended = ExtendedObstacles.from_specs(BOXES)
    spec = PunctualObstacleSpec(id=7, position_m=(-6.0, 6.0), motion="random_walk", speed_mps=3.0)
    ob = PunctualObstacle(spec, entity_rng(1, "obstacle", 7), MAP, extended)
    assert ob.is_dynamic and ob.max_step_m(DT) == pytest.approx(0.3)
    union = Polygon(BOXES[0].polygon_m).union(Polygon(BOXES[1].polygon_m))
    trail = [ob.position.copy()]
    for _ in range(2000):
        ob.advance(DT)
        trail.append(ob.position.copy())
    trail = np.array(trail)
    assert np.all(trail[:, 0] >= -10) and np.all(trail[:, 0] <= 10)
    assert np.all(trail[:, 1] >= -10) and np.all(trail[:, 1] <= 10)
    assert not any(union.intersects(Point(p)) for p in trail)
    steps = np.linalg.norm(np.diff(trail, axis=0), axis=1)
    assert np.all(steps <= 0.3 + 1e-12)
    # It moved around (not stuck), and never tunnelled through the thin wall to x > 5.1 below y = 3.
    assert np.ptp(trail[:, 0]) > 5.0
    a, b = trail[:-1], trail[1:]
    crossing = np.flatnonzero(np.sign(a[:, 0] - 5.05) != np.sign(b[:, 0] - 5.05))
    y_cross = a[crossing, 1] + (5.05 - a[crossing, 0]) * (b[crossing, 1] - a[crossing, 1]) / (
        b[crossing, 0] - a[crossing, 0])
    assert np.all(y_cross > 3.0)


def test_random_walk_holds_its_heading_for_hold_steps():
    spec = PunctualObstacleSpec(id=3, position_m=(0.0, 0.0), motion="random_walk", speed_mps=1.0, hold_steps=5)
    ob = PunctualObstacle(spec, entity_rng(0, "obstacle", 3), MapSpec(), [])
    trail = [ob.position.copy()]
    for _ in range(10):
        ob.advance(DT)
        trail.append(ob.position.copy())
    d = np.diff(np.array(trail), axis=0)
    ang = np.arctan2(d[:, 1], d[:, 0])
    np.testing.assert_allclose(ang[:5], ang[0])
    np.testing.assert_allclose(ang[5:], ang[5])
    assert abs(ang[5] - ang[0]) > 1e-6


def test_static_obstacle_never_moves():
    ob = PunctualObstacle(PunctualObstacleSpec(id=1, position_m=(1.0, 2.0)), entity_rng(0, "obstacle", 1), MAP)
    assert not ob.is_dynamic and ob.max_step_m(DT) == 0.0
    for _ in range(10):
        ob.advance(DT)
    np.testing.assert_allclose(ob.position, [1.0, 2.0])


def test_path_obstacle_goes_back_and_forth():
    spec = PunctualObstacleSpec(id=4, position_m=(0.0, 0.0), motion="path", speed_mps=1.0,
                                waypoints_m=[(1.0, 0.0), (1.0, 1.0)])
    ob = PunctualObstacle(spec, entity_rng(0, "obstacle", 4), MAP)
    pos = []
    for _ in range(40):
        ob.advance(DT)
        pos.append(ob.position.copy())
    pos = np.array(pos)
    np.testing.assert_allclose(pos[9], [1.0, 0.0], atol=1e-12)  # after 1 m
    np.testing.assert_allclose(pos[19], [1.0, 1.0], atol=1e-12)  # end of the path at 2 m
    np.testing.assert_allclose(pos[24], [1.0, 0.5], atol=1e-12)  # coming back
    np.testing.assert_allclose(pos[39], [0.0, 0.0], atol=1e-12)  # back at the start at 4 m
    np.testing.assert_allclose(np.linalg.norm(np.diff(pos, axis=0), axis=1), 0.1, atol=1e-12)
