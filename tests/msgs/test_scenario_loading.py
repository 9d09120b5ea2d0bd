"""Loading scenarios: the shipped files, round trips, the generator, seeds, overrides, names."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from encircle_msgs_py.scenario import (
    Scenario,
    ScenarioError,
    available_scenarios,
    load_scenario,
    resolved_yaml,
)
from encircle_msgs_py.scenario.loader import load_scenario_text, with_robot_count
from encircle_msgs_py.scenario.model import TARGET_SPEED_MPS
from encircle_msgs_py.scenario.validation import path_points_m, target_start_m, validate_scenario
from shapely.geometry import LineString, Point, Polygon

SHIPPED = ["crowded", "default", "sweep_n", "table2_linear", "table3_mixed", "table3_script"]

GENERATOR_YAML = """
name: gen
seed: 4
robot_generator: {count: 8, region: [-10.0, -10.0, 10.0, 10.0], unicycle_share: 0.5}
target: {path: {kind: waypoints, waypoints_m: [[0.0, 0.0], [30.0, 0.0]]}}
punctual_obstacles: [{id: 1, position_m: [3.0, 3.0]}]
extended_obstacles: [{id: 2, polygon_m: [[-8.0, -8.0], [-4.0, -8.0], [-4.0, -4.0], [-8.0, -4.0]]}]
"""


def _path(scenario: Scenario) -> LineString:
    return LineString(path_points_m(scenario.target.path))


def test_every_shipped_scenario_is_listed():
    assert set(SHIPPED) <= set(available_scenarios())


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenario_loads_without_problems(name):
    scenario = load_scenario(name)
    assert scenario.name == name
    assert scenario.robot_generator is None
    assert validate_scenario(scenario) == []


@pytest.mark.parametrize("name", SHIPPED)
def test_resolved_yaml_loads_back_to_an_equal_scenario(name, tmp_path):
    scenario = load_scenario(name)
    text = resolved_yaml(scenario)
    assert load_scenario_text(text) == scenario
    path = tmp_path / f"{name}_resolved.yaml"
    path.write_text(text, encoding="utf-8")
    assert load_scenario(path) == scenario
    assert load_scenario(str(path)) == scenario


def test_resolved_yaml_fills_every_default():
    text = resolved_yaml(load_scenario("table2_linear"))
    for key in ("tolerance_m", "warmup_rounds", "coverage_convention", "packet_loss", "max_turn_rate_radps"):
        assert f"{key}:" in text


def test_default_scenario_has_the_demo_geometry():
    sc = load_scenario("default")
    kinds = [r.dynamics for r in sc.robots]
    assert kinds.count("linear") == 3 and kinds.count("unicycle") == 2
    assert sc.noise.convention == "reference"
    motions = [o.motion for o in sc.punctual_obstacles]
    assert motions.count("static") == 3 and motions.count("random_walk") == 2
    assert len(sc.extended_obstacles) == 2
    path = _path(sc)
    assert 40.0 <= path.length / sc.target.speed_mps <= 60.0
    assert min(path.distance(Polygon(o.polygon_m)) for o in sc.extended_obstacles) >= 6.0
    assert min(path.distance(Point(o.position_m)) for o in sc.punctual_obstacles) >= 8.0
    start = target_start_m(sc.target.path)
    xy = np.array([r.position_m for r in sc.robots])
    to_target = np.linalg.norm(xy - start, axis=1)
    assert ((to_target >= 6.0) & (to_target <= 15.0)).all()
    gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy)) * 1e9
    # Everyone sees the target or a robot that does: one connected group (R_c = 12 m).
    assert ((to_target <= 12.0) | (gaps.min(axis=1) <= 12.0)).all()
    assert (to_target > 12.0).any()


@pytest.mark.parametrize("name", ["table2_linear", "table3_mixed"])
def test_table_scenarios_follow_the_papers_setting(name):
    sc = load_scenario(name)
    assert len(sc.robots) == 5 and sc.formation.radius_m == 3.0
    assert sc.punctual_obstacles == [] and sc.extended_obstacles == []
    assert sc.metrics.distance_filter == "all" and sc.metrics.pairing == "one_step_offset"
    steps = _path(sc).length / (sc.target.speed_mps * sc.dt_s)
    assert 480 <= steps <= 500
    start = target_start_m(sc.target.path)
    assert all(np.hypot(*(np.array(r.position_m) - start)) <= 10.0 for r in sc.robots)


def test_table2_is_all_linear_with_spread_speed_ratios():
    sc = load_scenario("table2_linear")
    assert {r.dynamics for r in sc.robots} == {"linear"}
    ratios = [r.max_speed_mps / sc.target.speed_mps for r in sc.robots]
    assert min(ratios) >= 1.2 - 1e-3 and max(ratios) <= 2.5 and max(ratios) - min(ratios) > 1.0


def test_table3_follows_the_papers_text_r4_r5_unicycles_and_a_slow_linear_r3():
    t2, t3 = load_scenario("table2_linear"), load_scenario("table3_mixed")
    assert [r.dynamics for r in t3.robots] == ["linear", "linear", "linear", "unicycle", "unicycle"]
    assert [r.position_m for r in t3.robots] == [r.position_m for r in t2.robots]
    assert t3.target.path == t2.target.path
    assert t3.robot(3).max_speed_mps / t3.target.speed_mps == pytest.approx(1.05, abs=0.01)


def test_table3_script_matches_the_script_r3_to_r5_unicycles_and_a_slow_r3():
    t3, script = load_scenario("table3_mixed"), load_scenario("table3_script")
    assert [r.dynamics for r in script.robots] == ["linear", "linear", "unicycle", "unicycle", "unicycle"]
    assert [r.position_m for r in script.robots] == [r.position_m for r in t3.robots]
    assert script.target.path == t3.target.path
    assert script.robot(3).max_speed_mps / script.target.speed_mps == pytest.approx(1.05, abs=0.01)


def test_sweep_n_has_fifteen_linear_robots_on_a_complete_graph():
    sc = load_scenario("sweep_n")
    assert len(sc.robots) == 15 and {r.dynamics for r in sc.robots} == {"linear"}
    xy = np.array([r.position_m for r in sc.robots])
    span = np.linalg.norm(xy[:, None] - xy[None], axis=-1).max()
    assert min(r.comm_range_m for r in sc.robots) > span
    assert np.linalg.norm(xy - target_start_m(sc.target.path), axis=1).max() < 10.0
    assert _path(sc).length / sc.target.speed_mps == pytest.approx(36.0, abs=1.0)


def test_crowded_has_many_robots_and_obstacles_clear_of_the_path():
    sc = load_scenario("crowded")
    assert len(sc.robots) == 15
    assert 3 <= sum(r.dynamics == "unicycle" for r in sc.robots) <= 6
    assert len(sc.punctual_obstacles) >= 10 and any(o.motion != "static" for o in sc.punctual_obstacles)
    assert 4 <= len(sc.extended_obstacles) <= 6
    path = _path(sc)
    assert path.length / sc.target.speed_mps > 60.0
    assert min(path.distance(Polygon(o.polygon_m)) for o in sc.extended_obstacles) >= 5.0


def test_generator_expansion_is_deterministic_for_a_seed():
    a, b = load_scenario_text(GENERATOR_YAML), load_scenario_text(GENERATOR_YAML)
    assert a == b
    assert [r.id for r in a.robots] == list(range(1, 9))


def test_generator_expansion_differs_between_seeds():
    a = load_scenario_text(GENERATOR_YAML, seed=1)
    b = load_scenario_text(GENERATOR_YAML, seed=2)
    assert [r.position_m for r in a.robots] != [r.position_m for r in b.robots]


def test_generated_robots_keep_their_clearances_and_ranges():
    sc = load_scenario_text(GENERATOR_YAML)
    gen_spacing = 1.5  # RobotGeneratorSpec.min_spacing_m default
    xy = np.array([r.position_m for r in sc.robots])
    gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy)) * 1e9
    assert gaps.min() >= gen_spacing
    box = Polygon(sc.extended_obstacles[0].polygon_m)
    for r in sc.robots:
        assert -10.0 <= r.position_m[0] <= 10.0 and -10.0 <= r.position_m[1] <= 10.0
        assert 0.2 <= r.radius_m <= 0.4
        assert 1.0 <= r.max_speed_mps / TARGET_SPEED_MPS <= 2.5
        assert box.distance(Point(r.position_m)) >= r.radius_m + gen_spacing / 2
        assert np.hypot(r.position_m[0] - 3.0, r.position_m[1] - 3.0) >= r.radius_m + gen_spacing / 2


def test_generator_robots_follow_explicit_robots():
    text = GENERATOR_YAML.replace("name: gen", "name: gen\nrobots: [{id: 50, position_m: [20.0, 20.0]}]")
    sc = load_scenario_text(text)
    assert [r.id for r in sc.robots] == [50] + list(range(1, 9))


def test_generator_first_robots_do_not_depend_on_the_count():
    eight = load_scenario_text(GENERATOR_YAML)
    three = load_scenario_text(GENERATOR_YAML, overrides={"robot_generator": {"count": 3}})
    assert three.robots == eight.robots[:3]
    assert with_robot_count(eight, 3) == three


def test_with_robot_count_keeps_the_first_robots_of_an_explicit_scenario():
    sc = load_scenario("default")
    two = with_robot_count(sc, 2)
    assert two.robots == sc.robots[:2]
    assert two.target == sc.target
    with pytest.raises(ValueError):
        with_robot_count(sc, 6)
    with pytest.raises(ValueError):
        with_robot_count(sc, 0)


def test_with_robot_count_expands_an_unexpanded_generator():
    expanded = load_scenario_text(GENERATOR_YAML)
    raw = Scenario.model_validate(
        {
            "seed": 4,
            "robot_generator": {"count": 2, "region": [-10.0, -10.0, 10.0, 10.0], "unicycle_share": 0.5},
            "target": expanded.target.model_dump(),
            "punctual_obstacles": [o.model_dump() for o in expanded.punctual_obstacles],
            "extended_obstacles": [o.model_dump() for o in expanded.extended_obstacles],
            "name": "gen",
        }
    )
    assert with_robot_count(raw, 5).robots == expanded.robots[:5]


def test_seed_argument_replaces_the_files_seed():
    assert load_scenario("default").seed == 1
    assert load_scenario("default", seed=42).seed == 42
    assert load_scenario("sweep_n", seed=9) != load_scenario("sweep_n")


def test_overrides_are_deep_merged_before_validation():
    sc = load_scenario("default", overrides={"consensus": {"rounds": 5}, "noise": {"convention": "paper"}})
    base = load_scenario("default")
    assert sc.consensus.rounds == 5 and sc.consensus.method == base.consensus.method
    assert sc.noise.convention == "paper"
    assert sc.robots == base.robots


def test_overrides_are_validated_like_the_file():
    with pytest.raises(ScenarioError) as info:
        load_scenario("default", overrides={"consensus": {"rounds": -1}})
    assert info.value.problems == [
        "scenarios/default.yaml: consensus.rounds: -1 is out of range; allowed: 0 ≤ value ≤ 1000"
    ]


def test_bare_name_and_path_resolve_to_the_same_scenario():
    by_name = load_scenario("table3_mixed")
    folder = Path(__import__("encircle_msgs_py").__file__).parent / "scenarios"
    assert load_scenario(folder / "table3_mixed.yaml") == by_name


def test_unknown_name_lists_the_available_scenarios():
    with pytest.raises(ScenarioError) as info:
        load_scenario("no_such_scenario")
    (line,) = info.value.problems
    assert line.startswith("no_such_scenario: no packaged scenario")
    for name in SHIPPED:
        assert name in line


def test_the_generator_keeps_robots_off_the_targets_first_seconds_of_path():
    from shapely.geometry import LineString, Point

    head = LineString([(-40.0, -40.0), (-40.0 + 2.0 * 20.0 / 3.6, -40.0)])  # crowded: 2 s along +x
    for seed in range(6):
        sc = load_scenario("crowded", seed=seed)
        assert min(head.distance(Point(r.position_m)) - r.radius_m for r in sc.robots) >= 1.5 - 1e-9
    loose = load_scenario("crowded", seed=11, overrides={"robot_generator": {"target_path_clearance_m": 0.0}})
    assert min(head.distance(Point(r.position_m)) - r.radius_m for r in loose.robots) < 1.5
