"""A robot's own configuration (robot_config.py): what it knows, the design bounds and the envelope."""

from __future__ import annotations

import io
from contextlib import redirect_stderr, redirect_stdout

import numpy as np
import pytest
import yaml
from encircle_agent.agent import Agent
from encircle_lab.cli import main as encircle_main
from encircle_lab.harness import run_harness
from encircle_msgs_py.records import Detection, Detections, GpsFix
from encircle_msgs_py.robot_config import (
    RobotConfig,
    RobotConfigError,
    load_robot_config,
    robot_config,
    write_robot_configs,
)
from encircle_msgs_py.scenario import ScenarioError, load_scenario, resolved_yaml
from encircle_msgs_py.scenario import cli as scenario_cli
from encircle_msgs_py.scenario.loader import load_scenario_text, with_robot_count
from encircle_world.envelope import design_envelope
from encircle_world.run_files import metrics_table

SHORT = {"consensus": {"rounds": 5, "warmup_rounds": 2}, "end": {"kind": "duration", "duration_s": 3.0}}


def _keys(data) -> set[str]:
    if isinstance(data, dict):
        return set(data) | set().union(*(_keys(v) for v in data.values()))
    if isinstance(data, list):
        return set().union(*(_keys(v) for v in data)) if data else set()
    return set()


@pytest.mark.parametrize("name", ["default", "crowded", "table3_mixed"])
def test_a_config_written_to_yaml_loads_back_equal(name, tmp_path):
    scenario = load_scenario(name)
    paths = write_robot_configs(scenario, tmp_path)
    assert sorted(paths) == list(scenario.robot_ids)
    for i, path in paths.items():
        assert path.name == f"robot_{i}.yaml"
        config = load_robot_config(path)
        assert config == robot_config(scenario, i)  # every float bit for bit
        np.testing.assert_array_equal(config.noise.matrices().process, robot_config(scenario, i).noise.matrices().process)


def test_the_config_streams_are_the_robots_own_and_reproducible():
    scenario = load_scenario("default")
    config = RobotConfig.from_yaml(robot_config(scenario, 2).to_yaml())
    a, b = config.random_streams.planner.generator(), config.random_streams.planner.generator()
    assert np.array_equal(a.random(5), b.random(5))  # each generator starts the stream over
    other = robot_config(scenario, 3).random_streams
    assert other.planner != config.random_streams.planner and other.estimate_motion != config.random_streams.estimate_motion


def _mutated_truth(robot_id: int) -> list[dict]:
    """Overrides of default that change only what robot ``robot_id`` may not know."""
    base = load_scenario("default")
    others = [r.model_dump() for r in base.robots]
    for r in others:
        if r["id"] != robot_id:
            r["position_m"] = [r["position_m"][0] + 0.7, r["position_m"][1] - 0.4]
            r["heading_rad"] = r["heading_rad"] + 0.5
    obstacles = [o.model_dump() for o in base.punctual_obstacles]
    for o in obstacles:
        o["position_m"] = [o["position_m"][0] + 1.0, o["position_m"][1]]
        o["motion"] = "random_walk" if o["motion"] == "static" else "static"
        o["speed_mps"], o["hold_steps"] = 1.0, 5
    walls = [w.model_dump() for w in base.extended_obstacles]
    walls[1]["polygon_m"] = [[x + 1.0, y] for x, y in walls[1]["polygon_m"]]
    waypoints = [[x, y + 1.0] for x, y in base.target.path.waypoints_m]
    return [
        {"robots": others},
        {"target": {"path": {"kind": "waypoints", "waypoints_m": waypoints}}},
        {"target": {"speed_mps": 6.2, "start_delay_s": 1.5}},
        {"punctual_obstacles": obstacles},
        {"punctual_obstacles": []},
        {"extended_obstacles": walls},
        {"radio": {"packet_loss": 0.3}, "camera": {"occlusion": False}},
        {"metrics": {"pairing": "one_step_offset", "distance_filter": "all"}},
        {"end": {"kind": "duration", "duration_s": 5.0}, "description": "another truth"},
    ]


@pytest.mark.parametrize("robot_id", [1, 3])
def test_changing_the_truth_leaves_every_robot_config_equal(robot_id):
    config = robot_config(load_scenario("default"), robot_id)
    for overrides in _mutated_truth(robot_id):
        mutated = load_scenario("default", overrides=overrides)
        assert robot_config(mutated, robot_id) == config, overrides


def test_the_seed_reaches_a_robot_only_as_its_own_streams():
    """The seed also drives the world's noise: the robot gets its own streams' states, not the seed."""
    paper = {"noise": {"convention": "paper"}}
    seed = 987_654_321
    a = robot_config(load_scenario("default", seed=seed, overrides=paper), 2)
    b = robot_config(load_scenario("default", seed=seed + 1, overrides=paper), 2)
    assert str(seed) not in a.to_yaml() and "seed" not in _keys(yaml.safe_load(a.to_yaml()))
    assert a.model_copy(update={"random_streams": b.random_streams}) == b


def test_check_scenario_robot_prints_what_the_robot_knows_and_no_truth():
    out = io.StringIO()
    with redirect_stdout(out):
        assert scenario_cli.main(["default", "--robot", "3"]) == 0
    scenario = load_scenario("default")
    assert RobotConfig.from_yaml(out.getvalue()) == robot_config(scenario, 3)
    data = yaml.safe_load(out.getvalue())
    keys = _keys(data)
    assert not keys & {"target", "path", "waypoints_m", "punctual_obstacles", "extended_obstacles", "seed",
                       "speed_mps", "radio", "camera", "polygon_m"}
    assert [r for r in data["team"]["robots"] if "position_m" in r] == []  # no teammate's pose
    assert data["robot"]["position_m"] == list(scenario.robot(3).position_m)  # its own prior
    err = io.StringIO()
    with redirect_stderr(err):
        assert scenario_cli.main(["default", "--robot", "42"]) == 2
    assert "--robot: 42" in err.getvalue() and "allowed: 1, 2, 3, 4, 5" in err.getvalue()


@pytest.mark.parametrize("field", ["assumed_target_max_speed_mps", "assumed_obstacle_max_speed_mps"])
@pytest.mark.parametrize("value", ["-1.0", ".inf", ".nan"])
def test_a_bad_design_bound_is_a_clear_error(field, value):
    text = resolved_yaml(load_scenario("table2_linear")) + f"design: {{{field}: {value}}}\n"
    text = text.replace("design: {assumed_target_max_speed_mps: 5.555555555555555, assumed_obstacle_max_speed_mps: "
                        "2.7777777777777777}\n", "", 1)
    with pytest.raises(ScenarioError) as info:
        load_scenario_text(text, source="s.yaml")
    assert any(line.startswith(f"s.yaml: design.{field}: ") and "allowed:" in line for line in info.value.problems), \
        info.value.problems


def test_the_design_bounds_default_to_the_papers_speeds():
    design = load_scenario("table2_linear").design
    assert design.assumed_target_max_speed_mps == pytest.approx(20.0 / 3.6)
    assert design.assumed_obstacle_max_speed_mps == pytest.approx(0.2778 / 0.1, abs=1e-3)


def test_a_bad_config_file_is_a_clear_error(tmp_path):
    text = robot_config(load_scenario("default"), 1).to_yaml().replace("radius_m: 0.25", "radius_m: 0.9", 1)
    (tmp_path / "r.yaml").write_text(text)
    with pytest.raises(RobotConfigError) as info:
        load_robot_config(tmp_path / "r.yaml")
    assert any("robot.radius_m: 0.9 is out of range" in p for p in info.value.problems), info.value.problems
    with pytest.raises(RobotConfigError):
        load_robot_config(tmp_path / "missing.yaml")


def _first_step_obstacle_steps(design: dict) -> list[float]:
    """Robot 1 of table2_linear sees one point obstacle 3 m ahead: the max_step_m its cell gives it."""
    scenario = with_robot_count(load_scenario("table2_linear", overrides={"design": design}), 1)
    agent = Agent(robot_config(scenario, 1))
    x1 = np.asarray(scenario.robot(1).position_m, dtype=float)
    seen = Detections(1, 0, 0.0, (Detection("obstacle", None, np.array([3.0, 0.0]), 0.01 * np.eye(2), "map"),))
    agent.begin_step(0, 0.0, GpsFix(1, 0, 0.0, x1, 0.04 * np.eye(2)), seen)
    return [g.max_step_m for g in agent._obstacle_generators]


def test_every_point_obstacle_is_bounded_by_the_assumed_speed():
    assert _first_step_obstacle_steps({}) == [pytest.approx(0.1 * 10.0 / 3.6)]
    assert _first_step_obstacle_steps({"assumed_obstacle_max_speed_mps": 0.0}) == [0.0]
    assert _first_step_obstacle_steps({"assumed_obstacle_max_speed_mps": 5.0}) == [pytest.approx(0.5)]


def test_the_envelope_lists_each_truth_speed_above_its_bound():
    scenario = load_scenario("default", overrides={"design": {"assumed_obstacle_max_speed_mps": 2.0}})
    env = design_envelope(scenario)
    assert not env["inside"]
    assert {(v["kind"], v["id"]) for v in env["violations"]} == {("punctual_obstacle", 4), ("punctual_obstacle", 5)}
    assert design_envelope(load_scenario("default"))["inside"]  # static ones never count
    slow = load_scenario("default", overrides={"design": {"assumed_target_max_speed_mps": 5.0}})
    assert design_envelope(slow)["violations"][0] == {"kind": "target", "id": 0, "true_speed_mps": pytest.approx(20 / 3.6),
                                                      "assumed_max_speed_mps": 5.0}


def _short(target_speed_mps: float):
    """Three robots of default for 3 s (the first three: v_max / v_target stays within [1, 2.5])."""
    robots = [r.model_dump() for r in load_scenario("default").robots[:3]]
    return load_scenario("default", overrides={**SHORT, "robots": robots, "target": {"speed_mps": target_speed_mps}})


def test_a_target_slower_than_the_bound_is_inside_and_collision_free():
    result = run_harness(_short(5.0))
    assert result.metrics["design_envelope"] == {"inside": True, "violations": []}
    assert result.metrics["collisions"] == 0
    assert "- design envelope: inside" in metrics_table(result.metrics)


def test_a_target_faster_than_the_bound_is_reported_outside_the_envelope(tmp_path):
    scenario = _short(6.5)
    path = tmp_path / "fast.yaml"
    path.write_text(resolved_yaml(scenario))
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        encircle_main(["run", "--mode", "harness", "--quiet", "--scenario", str(path), "--out", str(tmp_path / "run")])
    metrics = yaml.safe_load((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["design_envelope"]["inside"] is False
    assert metrics["design_envelope"]["violations"] == [
        {"kind": "target", "id": 0, "true_speed_mps": 6.5, "assumed_max_speed_mps": pytest.approx(20 / 3.6)}]
    assert "WARNING: OUTSIDE the design envelope: the target moves at 6.500 m/s" in err.getvalue()
    assert "- design envelope: OUTSIDE the design envelope: the target moves at 6.500 m/s" in out.getvalue()
    assert "OUTSIDE the design envelope" in (tmp_path / "run" / "metrics.md").read_text()


def test_a_robot_node_reads_its_config_file_or_cuts_it_from_a_scenario_by_hand(tmp_path):
    read_configs = pytest.importorskip("encircle_agent.robot_node").read_configs
    scenario = load_scenario("default", seed=4)
    paths = write_robot_configs(scenario, tmp_path)
    assert read_configs(str(paths[2]), 0, "default", -1) == [robot_config(scenario, 2)]
    assert read_configs(str(tmp_path), 0, "", -1, all_robots=True) == [robot_config(scenario, i) for i in range(1, 6)]
    assert read_configs(str(tmp_path), 0, "", -1, some="4,1") == [robot_config(scenario, 4), robot_config(scenario, 1)]
    assert read_configs("", 3, "default", 4) == [robot_config(scenario, 3)]  # the old scenario + robot_id way
    with pytest.raises(ValueError, match="does not match"):
        read_configs(str(paths[2]), 3, "", -1)
    with pytest.raises(ValueError, match="set the config parameter"):
        read_configs("", 0, "default", -1)
    with pytest.raises(RobotConfigError, match="robot_id 9 is not in scenario"):
        read_configs("", 9, "default", -1)
    (tmp_path / "empty").mkdir()
    with pytest.raises(RobotConfigError, match="no robot_<id>.yaml"):
        read_configs(str(tmp_path / "empty"), 0, "", -1, all_robots=True)


def test_no_scenario_is_reachable_from_an_agent():
    from encircle_msgs_py.scenario import Scenario

    agent = Agent(robot_config(load_scenario("default"), 2))
    seen, todo = set(), [agent]
    while todo:
        obj = todo.pop()
        if id(obj) in seen or isinstance(obj, (str, bytes, int, float, np.ndarray)):
            continue
        seen.add(id(obj))
        assert not isinstance(obj, Scenario), "an agent holds a Scenario"
        if isinstance(obj, dict):
            todo += list(obj.values())
        elif isinstance(obj, (list, tuple, set, frozenset)):
            todo += list(obj)
        elif hasattr(obj, "__dict__") and not isinstance(obj, type):
            todo += list(vars(obj).values())
    assert len(seen) > 50  # the walk went through the agent's parts
