"""Tests of the safe cell (paper eq. 6, 10–14; docs/original_implementation.md §6, §11.5, §11.7, §11.8)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from encircle_agent.cell import (
    CellParams,
    Generator,
    ObstacleShape,
    build_cell,
    coverage_radius,
)
from encircle_msgs_py.scenario.model import CellSpec, MapSpec, RobotSpec
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point, Polygon, box

ORIGIN = np.zeros(2)
ZERO = np.zeros((2, 2))


def params(**overrides) -> CellParams:
    base = dict(
        coverage_factor=3.0, coverage_convention="reference", closing_radius_m=10.0, body_radius_m=0.2,
        max_speed_mps=1.0, dt_s=0.1, body_compensation="scalar", max_turn_rate_radps=None,
        compensate_moving_generators=True, map_bounds=None,
    )
    base.update(overrides)
    return CellParams(**base)


def robot(x: float, y: float, var: float = 0.0, kind: str = "robot", step: float = 0.0) -> Generator:
    return Generator(np.array([x, y]), var * np.eye(2), kind, step)


def contains_robot(polygon: Polygon, x: np.ndarray) -> bool:
    return polygon.distance(Point(x)) <= 1e-9


def is_star_shaped_from(polygon: Polygon, x: np.ndarray, tolerance: float = 1e-7) -> bool:
    tolerant = polygon.buffer(tolerance)
    return all(tolerant.covers(LineString([x, v])) for v in np.asarray(polygon.exterior.coords)[:-1])


def max_x(polygon: Polygon) -> float:
    return polygon.bounds[2]


# --- eq. 6 and the closing disc -------------------------------------------------------------


def test_raw_cell_of_two_robots_is_half_plane_intersected_with_disc():
    result = build_cell(ORIGIN, 0.01 * np.eye(2), [robot(4.0, 0.0, 0.04)], [], params(closing_radius_m=6.0))
    expected = Point(0, 0).buffer(6.0, quad_segs=32).intersection(box(-10, -10, 2.0, 10))
    assert result.raw.symmetric_difference(expected).area < 1e-9
    assert not result.fallback


def test_no_generator_gives_disc_of_closing_radius_minus_lambda_p():
    cov = 0.25 * np.eye(2)
    result = build_cell(ORIGIN, cov, [], [], params(closing_radius_m=6.0))
    lam_p = math.sqrt(3.0 * 0.25)  # eq. 12, reference convention
    assert max_x(result.polygon) == pytest.approx(6.0 - lam_p, abs=1e-9)
    assert result.polygon.area == pytest.approx(Point(0, 0).buffer(6.0 - lam_p, quad_segs=32).area)


# --- eq. 10–11 ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("convention", "lam_c", "lam_p"),
    [("paper", 3.0 * 0.2, 3.0 * 0.1), ("reference", math.sqrt(3 * 0.04), math.sqrt(3 * 0.01))],
)
def test_uncertainty_compensation_moves_bisector_by_half_the_pulls(convention, lam_c, lam_p):
    p = params(coverage_convention=convention)
    result = build_cell(ORIGIN, 0.01 * np.eye(2), [robot(6.0, 0.0, 0.04)], [], p)
    pulled = 6.0 - lam_c - 2.0 * lam_p  # eq. 10, 11
    np.testing.assert_allclose(result.compensated_generators, [[pulled, 0.0]], atol=1e-12)
    assert max_x(result.polygon) == pytest.approx(pulled / 2.0, abs=1e-9)


def test_coverage_radius_uses_largest_eigenvalue_of_a_rotated_covariance():
    rotation = np.array([[math.cos(0.7), -math.sin(0.7)], [math.sin(0.7), math.cos(0.7)]])
    cov = rotation @ np.diag([0.09, 0.01]) @ rotation.T
    assert coverage_radius(cov, 3.0, "paper") == pytest.approx(0.9)
    assert coverage_radius(cov, 3.0, "reference") == pytest.approx(math.sqrt(0.27))


# --- eq. 13 -------------------------------------------------------------------------------


@pytest.mark.parametrize(("speed", "fires"), [(5.0, False), (8.0, True)])
def test_encumbrance_fires_only_when_half_distance_is_below_vdt_plus_delta(speed, fires):
    # ‖x̂ − z‖/2 = 1.0 against v·dt + δ = 0.8 (no) or 1.1 (yes).
    p = params(max_speed_mps=speed, body_radius_m=0.3)
    result = build_cell(ORIGIN, ZERO, [robot(2.0, 0.0)], [], p)
    assert max_x(result.polygon) == pytest.approx(0.7 if fires else 1.0, abs=1e-9)
    # eq. 13b: the closing radius loses δ once when the rule fired.
    assert result.polygon.bounds[0] == pytest.approx(-(10.0 - 0.3) if fires else -10.0, abs=1e-9)


def test_faithful_vector_reproduces_the_unicycle_threshold_bug():
    scalar = params(max_speed_mps=8.0, body_radius_m=0.3, max_turn_rate_radps=1.3)
    faithful = params(max_speed_mps=8.0, body_radius_m=0.3, max_turn_rate_radps=1.3, body_compensation="faithful_vector")
    # Threshold min(0.8, 0.13) + 0.3 = 0.43 < 1.0: the bug keeps the cell unshrunk.
    assert max_x(build_cell(ORIGIN, ZERO, [robot(2.0, 0.0)], [], scalar).polygon) == pytest.approx(0.7, abs=1e-9)
    assert max_x(build_cell(ORIGIN, ZERO, [robot(2.0, 0.0)], [], faithful).polygon) == pytest.approx(1.0, abs=1e-9)
    # ... but it fires once the half-distance drops below 0.43.
    assert max_x(build_cell(ORIGIN, ZERO, [robot(0.8, 0.0)], [], faithful).polygon) == pytest.approx(0.1, abs=1e-9)


def test_closing_radius_loses_delta_when_vdt_plus_delta_exceeds_it():
    result = build_cell(ORIGIN, ZERO, [], [], params(closing_radius_m=1.0, max_speed_mps=10.0, body_radius_m=0.3))
    assert max_x(result.polygon) == pytest.approx(0.7, abs=1e-9)


def test_generator_that_passes_the_robot_is_held_just_in_front():
    result = build_cell(ORIGIN, ZERO, [robot(1.0, 0.0, 1.0)], [], params())  # λ_C = √3 > 1
    np.testing.assert_allclose(result.compensated_generators, [[1e-4, 0.0]], atol=1e-15)
    assert max_x(result.polygon) == pytest.approx(5e-5, abs=1e-12)
    assert contains_robot(result.polygon, ORIGIN)


# --- docs/original_implementation.md §11.8 ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("compensate", "expected"), [(True, 1.75), (False, 2.0)])
def test_moving_generator_is_shifted_by_its_largest_step(compensate, expected):
    target = robot(4.0, 0.0, kind="target", step=0.5)
    result = build_cell(ORIGIN, ZERO, [target], [], params(compensate_moving_generators=compensate))
    assert max_x(result.polygon) == pytest.approx(expected, abs=1e-9)


# --- map bounds -------------------------------------------------------------------------------


def test_map_bounds_are_shrunk_by_body_and_uncertainty():
    p = params(map_bounds=(-1.0, -50.0, 50.0, 50.0))
    result = build_cell(ORIGIN, 0.01 * np.eye(2), [], [], p)
    assert result.polygon.bounds[0] == pytest.approx(-1.0 + 0.2 + math.sqrt(0.03), abs=1e-9)


def test_robot_beyond_the_shrunk_bounds_keeps_a_cell_containing_it():
    result = build_cell(ORIGIN, ZERO, [], [], params(map_bounds=(-0.1, -50.0, 50.0, 50.0)))
    assert contains_robot(result.polygon, ORIGIN)
    assert result.polygon.bounds[0] == pytest.approx(-5e-5, abs=1e-12)


# --- extended obstacles (docs/original_implementation.md §11.7) ------------------------------------------------------------------


WALL = ObstacleShape(np.array([[2.0, 1.0], [2.0, 0.0], [2.0, -1.0]]), 0.01 * np.eye(2))  # its face seen from x̂


def test_wall_removes_the_region_behind_it_and_keeps_the_cell_star_shaped():
    cov = 0.01 * np.eye(2)
    result = build_cell(ORIGIN, cov, [], [WALL], params())
    r = 0.2 + math.sqrt(0.03) + math.sqrt(0.03)  # δ + λ_P + λ_CAM
    cell = result.polygon
    assert cell.contains(Point(2.0 - r - 0.01, 0.0))
    assert not cell.contains(Point(2.0 - r + 0.01, 0.0))
    for behind in [(4.0, 0.0), (3.0, 0.5), (6.0, -2.5), (8.0, 3.5)]:
        assert not cell.contains(Point(behind)), behind
    for beside in [(0.0, 3.0), (2.1, 3.0), (-5.0, 0.0)]:
        assert cell.contains(Point(beside)), beside
    assert is_star_shaped_from(cell, ORIGIN)
    assert not result.fallback


def test_raw_cell_removes_the_uninflated_wall_and_its_shadow():
    result = build_cell(ORIGIN, 0.01 * np.eye(2), [], [WALL], params())
    assert result.raw.contains(Point(1.99, 0.0))
    assert not result.raw.contains(Point(2.01, 0.0))
    assert result.after_encumbrance.contains(Point(1.79, 0.0))
    assert not result.after_encumbrance.contains(Point(1.81, 0.0))


def test_estimate_within_the_margin_scales_the_inflation_down():
    wall = ObstacleShape(np.array([[0.3, 1.0], [0.3, -1.0]]), ZERO)
    result = build_cell(ORIGIN, ZERO, [], [wall], params(body_radius_m=0.5))
    assert result.fallback and "scaled to 0.5" in result.reason
    assert result.polygon.contains(Point(0.04, 0.0))
    assert not result.polygon.contains(Point(0.06, 0.0))


def test_room_closed_by_the_inflation_keeps_the_robot_inside_it():
    # A square frame with a 0.01 m slit on top (like the reference's border wall): the inflation
    # closes the slit, so the robot sits in a hole of the inflated obstacle.
    outer, inner, slit = 3.0, 2.0, 0.005
    frame = np.array([
        [slit, inner], [inner, inner], [inner, -inner], [-inner, -inner], [-inner, inner], [-slit, inner],
        [-slit, outer], [-outer, outer], [-outer, -outer], [outer, -outer], [outer, outer], [slit, outer],
    ])
    ring = np.vstack([frame, frame[:1]])  # a closed stretch (the robot inside sees all around)
    result = build_cell(ORIGIN, ZERO, [], [ObstacleShape(ring, ZERO)], params(body_radius_m=0.2))
    assert not result.fallback
    assert result.polygon.contains(Point(1.75, 1.75)) and not result.polygon.contains(Point(1.85, 0.0))
    assert not result.polygon.contains(Point(0.0, 2.5)) and not result.polygon.contains(Point(0.0, 5.0))
    assert is_star_shaped_from(result.polygon, ORIGIN)


def test_self_intersecting_stretch_is_removed():
    bowtie = ObstacleShape(np.array([[2.0, -1.0], [3.0, 1.0], [3.0, -1.0], [2.0, 1.0]]), ZERO)
    result = build_cell(ORIGIN, ZERO, [], [bowtie], params())
    assert not result.polygon.contains(Point(2.6, 0.6))
    assert not result.polygon.contains(Point(5.0, 0.0))
    assert is_star_shaped_from(result.polygon, ORIGIN)


# --- degenerate inputs ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "case",
    ["generator_on_robot", "nan_robot_cov", "nan_generator_cov", "empty_obstacle", "robot_inside_obstacle", "nan_obstacle_cov"],
)
def test_degenerate_input_never_raises_and_gives_a_fallback_cell_containing_the_robot(case):
    x = np.array([1.0, -2.0])
    cov = 0.01 * np.eye(2)
    generators = [robot(4.0, 0.0, 0.01)]
    obstacles: list[ObstacleShape] = []
    if case == "generator_on_robot":
        generators.append(Generator(x.copy(), cov, "robot"))
    elif case == "nan_robot_cov":
        cov = np.full((2, 2), np.nan)
    elif case == "nan_generator_cov":
        generators.append(Generator(np.array([0.0, 0.0]), np.full((2, 2), np.nan), "target"))
    elif case == "empty_obstacle":
        obstacles.append(ObstacleShape(np.empty((0, 2)), cov))
    elif case == "robot_inside_obstacle":
        obstacles.append(ObstacleShape(np.array([[0.0, -2.0], [2.0, -2.0]]), cov))  # through x̂
    else:
        obstacles.append(ObstacleShape(np.array([[3.0, -3.0], [4.0, -3.0], [4.0, -1.0]]), np.full((2, 2), np.nan)))
    result = build_cell(x, cov, generators, obstacles, params())
    assert result.fallback and result.reason
    assert isinstance(result.polygon, Polygon) and result.polygon.is_valid and result.polygon.area > 0.0
    assert contains_robot(result.polygon, x)
    assert contains_robot(result.raw, x) and contains_robot(result.after_encumbrance, x)


def test_fallback_disc_is_at_most_a_millimetre_wide():
    result = build_cell(ORIGIN, np.full((2, 2), np.nan), [], [], params())
    assert max_x(result.polygon) <= 1e-3 + 1e-12


def test_collinear_samples_act_as_a_segment():
    line = ObstacleShape(np.array([[2.0, -1.0], [2.0, 0.0], [2.0, 1.0]]), ZERO)
    result = build_cell(ORIGIN, ZERO, [], [line], params(body_radius_m=0.2))
    assert not result.polygon.contains(Point(3.0, 0.0))
    assert result.polygon.contains(Point(1.7, 0.0))
    assert contains_robot(result.polygon, ORIGIN)


def test_params_from_spec_use_half_the_camera_range_and_unicycle_turn_rate():
    spec = RobotSpec(id=1, dynamics="unicycle", position_m=(0.0, 0.0), camera_range_m=12.0, radius_m=0.25)
    p = CellParams.from_spec(CellSpec(), spec, 0.1, MapSpec())
    assert p.closing_radius_m == 6.0 and p.body_radius_m == 0.25 and p.max_turn_rate_radps == 1.3
    assert p.map_bounds == (-50.0, -50.0, 50.0, 50.0)


# --- properties ---------------------------------------------------------------------------------

coordinate = st.floats(-8.0, 8.0, allow_nan=False)
variance = st.floats(0.0, 0.5, allow_nan=False)


@st.composite
def covariances(draw) -> np.ndarray:
    entry = st.floats(-0.4, 0.4)
    a = np.array([[draw(entry), draw(entry)], [draw(entry), draw(entry)]])
    return a @ a.T


@st.composite
def generators(draw) -> Generator:
    kind = draw(st.sampled_from(["robot", "target", "obstacle"]))
    step = 0.0 if kind == "robot" else draw(st.floats(0.0, 0.6))
    return Generator(np.array([draw(coordinate), draw(coordinate)]), draw(covariances()), kind, step)


@st.composite
def obstacles(draw) -> ObstacleShape:
    cx, cy = draw(coordinate), draw(coordinate)
    count = draw(st.integers(3, 6))
    vertices = np.array([[cx + draw(st.floats(-3.0, 3.0)), cy + draw(st.floats(-3.0, 3.0))] for _ in range(count)])
    return ObstacleShape(vertices, draw(covariances()))


@st.composite
def cell_params(draw) -> CellParams:
    return params(
        coverage_convention=draw(st.sampled_from(["paper", "reference"])),
        closing_radius_m=draw(st.floats(3.0, 8.0)),
        body_radius_m=draw(st.floats(0.2, 0.4)),
        max_speed_mps=draw(st.floats(0.5, 14.0)),
        body_compensation=draw(st.sampled_from(["scalar", "faithful_vector"])),
        max_turn_rate_radps=draw(st.sampled_from([None, 1.3])),
        map_bounds=draw(st.sampled_from([None, (-6.0, -6.0, 6.0, 6.0)])),
    )


@settings(max_examples=150, deadline=None, derandomize=True)
@given(
    x=st.tuples(coordinate, coordinate),
    cov=covariances(),
    gens=st.lists(generators(), max_size=6),
    obs=st.lists(obstacles(), max_size=2),
    p=cell_params(),
)
def test_cell_contains_the_estimate_and_is_star_shaped_from_it(x, cov, gens, obs, p):
    x = np.array(x)
    result = build_cell(x, cov, gens, obs, p)
    assert isinstance(result.polygon, Polygon) and result.polygon.is_valid
    assert contains_robot(result.polygon, x)
    assert is_star_shaped_from(result.polygon, x)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    a=st.tuples(coordinate, coordinate),
    b=st.tuples(coordinate, coordinate),
    cov_a=covariances(),
    cov_b=covariances(),
    p_a=cell_params(),
    p_b=cell_params(),
)
def test_two_robots_sharing_estimates_get_cells_that_never_overlap(a, b, cov_a, cov_b, p_a, p_b):
    a, b = np.array(a), np.array(b)
    cell_a = build_cell(a, cov_a, [Generator(b, cov_b, "robot")], [], p_a, with_diagnostics=False).polygon
    cell_b = build_cell(b, cov_b, [Generator(a, cov_a, "robot")], [], p_b, with_diagnostics=False).polygon
    assert cell_a.intersection(cell_b).area <= 1e-9


def test_the_closed_form_largest_eigenvalue_agrees_with_lapack():
    from encircle_agent.spectrum import largest_eigenvalue, largest_eigenvalues

    rng = np.random.default_rng(7)
    a = rng.normal(size=(500, 2, 2)) * rng.uniform(1e-4, 1e3, size=(500, 1, 1))
    covs = a @ a.transpose(0, 2, 1)
    expected = np.linalg.eigvalsh(covs)[:, -1]
    np.testing.assert_allclose(largest_eigenvalues(covs), expected, rtol=1e-12, atol=0.0)
    for c, e in zip(covs[:50], expected[:50], strict=True):
        assert largest_eigenvalue(c) == pytest.approx(e, rel=1e-12)
    # An asymmetric input is symmetrised first, as eigvalsh of 0.5 (C + Cᵀ).
    c = np.array([[2.0, 1.0], [0.0, 1.0]])
    assert largest_eigenvalue(c) == pytest.approx(np.linalg.eigvalsh(0.5 * (c + c.T))[-1], rel=1e-14)
    assert np.isnan(coverage_radius(np.full((2, 2), np.nan), 3.0, "reference"))
    assert coverage_radius(np.diag([np.inf, 1.0]), 3.0, "paper") == np.inf


# --- the robot's own drift (beyond the paper) ---------------------------------------------


@pytest.mark.parametrize("kind", ["robot", "target"])
def test_the_robots_own_drift_moves_a_seen_robots_or_targets_bisector_by_it(kind):
    # Two robots (or a robot and the target) at their common boundary after a step, the robot
    # then drifting by its process noise: its half of the gap the detection leaves shrinks by its
    # own drift, so they stay apart by the camera's λ plus the drift.
    seen = Generator(np.array([6.0, 0.0]), 0.04 * np.eye(2), kind, relative=True)
    plain = build_cell(ORIGIN, ZERO, [seen], [], params())
    drifting = build_cell(ORIGIN, ZERO, [seen], [], params(drift_margin_m=0.3))
    np.testing.assert_allclose(drifting.compensated_generators, plain.compensated_generators - [[0.6, 0.0]],
                               atol=1e-12)
    assert max_x(drifting.polygon) == pytest.approx(max_x(plain.polygon) - 0.3, abs=1e-9)


@pytest.mark.parametrize("kind", ["robot", "target", "obstacle"])
def test_the_drift_margin_leaves_fused_blocks_and_obstacles_alone(kind):
    # A fused block's λ_j + 2λ_P covers the drift; obstacles carry it in their covariance
    # (CellParams.drift_margin_m).
    plain = build_cell(ORIGIN, ZERO, [robot(6.0, 0.0, 0.04, kind=kind)], [], params())
    drifting = build_cell(ORIGIN, ZERO, [robot(6.0, 0.0, 0.04, kind=kind)], [], params(drift_margin_m=0.3))
    np.testing.assert_allclose(drifting.compensated_generators, plain.compensated_generators, atol=1e-12)


def test_the_drift_margin_is_the_truths_one_step_drift_at_kappa_sigma():
    from encircle_agent.cell_bounds import CellBounds
    from encircle_msgs_py.robot_config import robot_config
    from encircle_msgs_py.scenario import load_scenario

    for noise_on, expect_zero in (("truth", False), ("estimate", True)):
        scenario = load_scenario("table3_mixed", overrides={"noise": {"process_noise_on": noise_on}})
        config = robot_config(scenario, 4)
        bounds = CellBounds(config, config.noise.matrices())
        q = config.noise.matrices().process[:2, :2]
        expected = 0.0 if expect_zero else 3.0 * math.sqrt(np.linalg.eigvalsh(q).max())
        assert bounds.params.drift_margin_m == pytest.approx(expected, rel=1e-12)


def test_a_unicycles_wall_margin_covers_the_drift_while_it_turns_a_quarter_turn():
    from encircle_agent.cell_bounds import CellBounds
    from encircle_msgs_py.robot_config import robot_config
    from encircle_msgs_py.scenario import load_scenario

    scenario = load_scenario("table3_mixed")  # reference noise, on the truth; R4 a unicycle, R1 linear
    margins = {}
    for rid in (1, 4):
        config = robot_config(scenario, rid)
        bounds = CellBounds(config, config.noise.matrices())
        margins[rid] = (bounds.params.obstacle_uncertainty_m, bounds.params.drift_margin_m, bounds.turn_steps())
    assert margins[1][2] == 1 and margins[1][0] == pytest.approx(margins[1][1], rel=1e-12)
    spec = scenario.robot(4)
    n = math.ceil(0.5 * math.pi / (spec.max_turn_rate_radps * scenario.dt_s) - 1e-9)
    assert margins[4][2] == n > 1
    assert margins[4][0] == pytest.approx(math.sqrt(n) * margins[4][1], rel=1e-12)
