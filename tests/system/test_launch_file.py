"""``encircle run --mode ros`` and ``launch/encircle.launch.py`` start the same node commands.

Both take their nodes from ``launcher.node_specs``; the launch file only where launch_ros is
installed (a ROS 2 Jazzy install: the PyPI wheels have no launch).
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
from encircle_msgs_py.scenario import load_scenario

from encircle_lab import launcher

ROOT = Path(__file__).resolve().parents[2]
LAUNCH_FILE = ROOT / "src" / "encircle_lab" / "launch" / "encircle.launch.py"


def _without_progress(command: list[str]) -> list[str]:
    """Drop the world's ``-p progress:=...`` (the launcher reads progress lines, a launch does not)."""
    out = list(command)
    for k in range(len(out) - 1):
        if out[k] == "-p" and out[k + 1].startswith("progress:="):
            return out[:k] + out[k + 2:]
    return out


def _started_by_run_ros(monkeypatch, tmp_path: Path, **options) -> list[tuple[str, list[str]]]:
    """Return (name, command) of every node ``run_ros`` starts (stopped by Ctrl-C once the world is up)."""
    started: list[tuple[str, list[str]]] = []

    def fake_start(name, command, env, logs, pipe_stdout=False):
        started.append((name, list(command)))
        if name == "world":
            raise KeyboardInterrupt
        process = subprocess.Popen([sys.executable, "-c", "pass"])
        return launcher.Child(name, process, open(logs / f"{name}.log", "a"), tuple(command))  # noqa: SIM115

    monkeypatch.setattr(launcher, "_start", fake_start)
    scenario = load_scenario("default", seed=4)
    assert launcher.run_ros(scenario, tmp_path / "run", quiet=True, **options) == launcher.EXIT_INTERRUPTED
    return started


def test_run_ros_starts_exactly_the_node_specs(monkeypatch, tmp_path):
    started = _started_by_run_ros(monkeypatch, tmp_path, world_params={"command_timeout_s": 12.0})
    run = (tmp_path / "run").resolve()
    ids = load_scenario("default").robot_ids
    specs = launcher.node_specs(run / "scenario.yaml", run, ids, world_params={"command_timeout_s": 12.0})
    assert started == [(s.name, s.command()) for s in specs]
    assert [name for name, _ in started] == [*(f"robot_{i}" for i in ids), "world"]
    world = started[-1][1]
    assert world[:3] == [sys.executable, "-m", "encircle_world.world_node"]
    assert world[3:] == ["--ros-args", "-p", f"scenario:={run / 'scenario.yaml'}", "-p", f"out:={run}",
                         "-p", "progress:=true", "-p", "realtime:=false",
                         "-p", "command_timeout_s:=12.0"]
    # A robot node gets its own configuration file, never the scenario (docs/robot_config.md).
    # No use_sim_time: no node reads the ROS clock, and it would subscribe each one to /clock.
    assert started[0][1][3:] == ["--ros-args", "-p", f"config:={run / 'robot_configs' / 'robot_1.yaml'}"]


def test_robots_in_one_process_is_one_node_spec(monkeypatch, tmp_path):
    started = _started_by_run_ros(monkeypatch, tmp_path, robots_in_one_process=True, robot_ids=(2, 3))
    assert [name for name, _ in started] == ["robots", "world"]
    assert started[0][1][3:6] == ["--ids", "2,3", "--ros-args"]


def test_the_launch_plan_is_the_launchers_node_list_for_the_same_arguments(monkeypatch, tmp_path):
    run_dir, specs = launcher.launch_plan("default", seed=4, robots=3, out=tmp_path / "run")
    assert (run_dir / "scenario.yaml").exists() and load_scenario(run_dir / "scenario.yaml").seed == 4
    scenario = load_scenario(run_dir / "scenario.yaml")
    same = launcher.node_specs(run_dir / "scenario.yaml", run_dir, scenario.robot_ids)
    assert [_without_progress(s.command()) for s in specs] == [_without_progress(s.command()) for s in same]
    assert [s.name for s in specs] == ["robot_1", "robot_2", "robot_3", "world"]
    assert all((run_dir / "robot_configs" / f"robot_{i}.yaml").exists() for i in (1, 2, 3))
    assert ("progress", False) in specs[-1].parameters  # ros2 launch would echo one line per step


def test_the_launch_plan_names_a_bad_argument(tmp_path):
    from encircle_msgs_py.scenario import ScenarioError

    with pytest.raises(ScenarioError, match="robots"):
        launcher.launch_plan("default", robots=99, out=tmp_path / "run")


def test_the_launch_file_makes_the_same_node_commands(tmp_path):
    pytest.importorskip("launch_ros", reason="launch_ros is not installed (it comes with a ROS 2 Jazzy install, "
                                             "not with the PyPI wheels)")
    from launch import LaunchContext
    from launch.utilities import perform_substitutions

    spec = importlib.util.spec_from_file_location("encircle_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    context = LaunchContext()
    arguments = {"scenario": "table2_linear", "seed": "7", "robots": "2", "out": str(tmp_path / "run")}
    for action in description.entities:
        if type(action).__name__ == "DeclareLaunchArgument":
            context.launch_configurations[action.name] = arguments[action.name]
    opaque = description.entities[-1]
    nodes = opaque.execute(context)
    _, specs = launcher.launch_plan("table2_linear", seed=7, robots=2, out=tmp_path / "run")
    assert [(n.node_package, n.node_executable) for n in nodes] == [(s.package, s.executable) for s in specs]
    for node, s in zip(nodes, specs, strict=True):
        tail = [perform_substitutions(context, part) for part in node.cmd[1:]]
        # launch_ros appends one more --ros-args for its own remappings (none here)
        assert tail == s.command()[3:] + ["--ros-args"]


def test_a_team_namespace_moves_the_world_and_the_robots_and_their_clock():
    run = Path("/tmp/run")
    specs = launcher.node_specs(run / "scenario.yaml", run, (1, 2), namespace="/team_a")
    robot, world = specs[0], specs[-1]
    assert robot.arguments == ("--team-namespace", "/team_a")
    assert robot.ros_arguments()[-2:] == ["-r", "/clock:=/team_a/clock"]
    assert world.ros_arguments()[-4:] == ["-r", "__ns:=/team_a", "-r", "/clock:=/team_a/clock"]
    assert launcher.node_specs(run / "scenario.yaml", run, (1, 2)) == launcher.node_specs(
        run / "scenario.yaml", run, (1, 2), namespace="/")  # the default team: no remapping at all
    with pytest.raises(ValueError, match="namespace 'team_a'"):
        launcher.node_specs(run / "scenario.yaml", run, (1,), namespace="team_a")


def test_a_bad_namespace_is_refused_naming_the_option(tmp_path):
    from encircle_lab import cli

    assert cli.main(["run", "--namespace", "/9lives", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert not (tmp_path / "x").exists()
