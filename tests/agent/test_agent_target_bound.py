"""A seen target bounds the cell by its detection alone (``cell.target_bound: detection``).

The fused block's half-plane is pulled by λ_T + 2λ_P, errors that cancel in a detection relative
to x̂ (and θ̂'s too, for a unicycle): with it the cell of a robot on the circle ended short of the
circle, the Gaussian of eq. 15 truncated there put the goal outside, and the robot sat 0.5–1 m out.
"""

from __future__ import annotations

import numpy as np
import pytest
from encircle_agent.cell import build_cell
from encircle_agent.cell_bounds import CellBounds
from encircle_msgs_py.robot_config import robot_config
from encircle_msgs_py.scenario import load_scenario
from encircle_msgs_py.scenario.loader import ScenarioError
from shapely.geometry import LineString

R_M = 3.0
CAM = 0.003 * np.eye(2)
HEADING_PART = np.diag([0.0, 0.09])  # σ_θ 0.1 rad at 3 m, across the line of sight


def _bounds(target_bound: str, robot_id: int = 5) -> CellBounds:
    scenario = load_scenario("table3_mixed", overrides={"cell": {"target_bound": target_bound}})
    config = robot_config(scenario, robot_id)
    return CellBounds(config, config.noise.matrices())


def _cell(bounds: CellBounds):
    """Robot at the origin, the target seen R ahead on +x; a fused block as the consensus gives it."""
    x = np.zeros(2)
    pos_cov = 0.1 * np.eye(2)  # λ_P ≈ 0.55 m (reference convention)
    z = np.array([R_M, 0.0])
    step = 5.556 * 0.1
    generators = []
    bounds.bound_by(generators, (z, CAM + HEADING_PART), z + [0.05, 0.0], 0.01 * np.eye(2), "target", x, pos_cov,
                    step, CAM)
    cell = build_cell(x, pos_cov, generators, [], bounds.params, with_diagnostics=False).polygon
    reach = float(LineString([x, z]).intersection(cell).length)  # how far toward the target the cell goes
    return generators, reach, step


def test_detection_alone_bounds_the_cell_with_the_cameras_covariance():
    bounds = _bounds("detection")
    generators, reach, step = _cell(bounds)
    assert len(generators) == 1 and generators[0].relative
    np.testing.assert_allclose(generators[0].covariance_m2, CAM)  # no heading part, no λ_P
    # Safe: never past half the gap the detection leaves, less the body (eq. 10, 13) and the
    # robot's own one-step drift (CellParams.drift_margin_m, counted on its side of the bisector).
    delta = bounds.params.body_radius_m
    drift = bounds.params.drift_margin_m
    assert drift > 0.0  # table3_mixed: reference noise, on the truth
    lam = bounds.pull(CAM)
    assert reach <= 0.5 * (R_M - lam - step) - delta - drift + 1e-9
    # and close to it.
    assert reach > 0.5 * (R_M - lam - step) - delta - drift - 1e-3


def test_both_keeps_the_fused_block_whose_pull_ends_the_cell_short():
    generators, reach_both, _ = _cell(_bounds("both"))
    assert len(generators) == 2
    _, reach_detection, _ = _cell(_bounds("detection"))
    # λ_T + 2λ_P ≈ 1.3 m of pull against the camera's ~0.2 m: the fused bisector ends the cell
    # farther back than the detection's, drift and all.
    assert reach_detection - reach_both > 0.2


def test_default_and_bad_value():
    assert load_scenario("table3_mixed").cell.target_bound == "detection"
    with pytest.raises(ScenarioError, match="cell.target_bound: 'fused' is not allowed"):
        load_scenario("table3_mixed", overrides={"cell": {"target_bound": "fused"}})
