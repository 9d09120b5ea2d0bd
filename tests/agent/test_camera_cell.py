"""The camera's visible stretches (world) in the robot's cell (agent): the obstacle stays out, back included."""

import numpy as np
import pytest
from encircle_agent.cell import CellParams, ObstacleShape, build_cell
from encircle_msgs_py.scenario.model import ExtendedObstacleSpec
from encircle_world.obstacles import ExtendedObstacles
from encircle_world.sensors import camera_detections
from shapely.geometry import Point

SHAPES = {
    "box": [(2.0, -1.0), (4.0, -1.0), (4.0, 1.0), (2.0, 1.0)],
    "triangle": [(2.0, -2.0), (5.0, 0.0), (2.0, 2.0)],
    "u_shape": [(3.0, -2.0), (6.0, -2.0), (6.0, -1.0), (4.0, -1.0), (4.0, 1.0), (6.0, 1.0), (6.0, 2.0), (3.0, 2.0)],
}


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_the_cell_built_on_the_visible_stretches_keeps_the_body_off_the_whole_obstacle(name):
    extended = ExtendedObstacles.from_specs([ExtendedObstacleSpec(id=1, polygon_m=SHAPES[name])])
    truth = extended.polygons[0]
    sigma = 0.05
    cov = sigma**2 * np.eye(2)
    params = CellParams(body_radius_m=0.3, closing_radius_m=6.0, obstacle_uncertainty_m=0.0, coverage_factor=3.0,
                        coverage_convention="paper")
    rng = np.random.default_rng(7)
    checked = 0
    for angle in np.linspace(0.0, 2.0 * np.pi, 24, endpoint=False):
        x = np.array([3.5, 0.0]) + rng.uniform(2.5, 5.0) * np.array([np.cos(angle), np.sin(angle)])
        if truth.distance(Point(x)) < 1.0:
            continue
        det = camera_detections(1, 0, 0.0, position_m=x, heading_rad=None, camera_range_m=12.0, covariance_m2=cov,
                                rng=rng, robot_ids=[1], robot_positions_m=x[None], target_m=np.array([99.0, 99.0]),
                                extended=extended)
        assert det.stretches, angle
        shapes = [ObstacleShape(x + st.points_m, st.covariance_m2) for st in det.stretches]
        cell = build_cell(x, np.zeros((2, 2)), [], shapes, params).polygon
        # The cell keeps x̂ (= x here) δ away from the true polygon, its unseen back included.
        assert cell.distance(truth) >= params.body_radius_m - 1e-6, (name, angle, cell.distance(truth))
        assert not cell.intersects(truth)
        checked += 1
    assert checked >= 12
