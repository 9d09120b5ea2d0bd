"""End to end: ``encircle run --mode ros`` runs the world and the robots as separate processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from encircle_lab.harness import run_harness  # noqa: E402
from encircle_lab.launcher import (  # noqa: E402
    EXIT_DEGRADED,
    EXIT_FAILED,
    EXIT_OK,
    respawn_environment,
    robot_command,
    ros_environment,
)
from encircle_lab.recording_reader import read_recording  # noqa: E402
from encircle_msgs_py.robot_config import CONFIG_FOLDER, config_path, load_robot_config, robot_config  # noqa: E402
from encircle_msgs_py.scenario import load_scenario, resolved_yaml  # noqa: E402
from encircle_world.status_lines import format_progress, parse_progress  # noqa: E402

from encircle_lab import cli  # noqa: E402
from tests.support.processes import alive, children_of, launcher_env  # noqa: E402
from tests.support.scenarios import tiny_scenario  # noqa: E402

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
RUN_TIMEOUT_S = 120.0
STOP_TIMEOUT_S = 15.0
SCHEMA_KEYS = {"schema_version", "scenario", "seed", "steps", "duration_s", "noise_convention", "process_noise_on", "pairing",
               "distance_filter", "collisions", "collision_events", "min_clearance_m", "min_robot_clearance_m",
               "min_obstacle_clearance_m", "time_to_encircle_s", "failed_robots", "robots"}


def launcher_command(tmp_path: Path, duration_s: float, *extra: str) -> tuple[list[str], Path]:
    scenario_path = tmp_path / "tiny.yaml"
    scenario_path.write_text(resolved_yaml(tiny_scenario(duration_s)))
    out = tmp_path / "run"
    return [sys.executable, "-m", "encircle_lab.cli", "run", "--mode", "ros", "--scenario", str(scenario_path),
            "--out", str(out), "--quiet", *extra], out


@pytest.fixture(scope="module")
def harness_positions():
    return run_harness(tiny_scenario(1.0)).positions_m


# The one-process run also runs in a team namespace (the world in /team_a, robot i in
# /team_a/robot_<i>): the same trajectories as the harness.
@pytest.mark.parametrize("extra", [(), ("--robots-in-one-process", "--namespace", "/team_a")],
                         ids=["process_per_robot", "one_process_in_a_namespace"])
@pytest.mark.slow
def test_the_launcher_runs_the_system_and_writes_the_run_folder(tmp_path, extra, harness_positions):
    command, out = launcher_command(tmp_path, 1.0, *extra)
    result = subprocess.run(command, env=launcher_env(), capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert result.returncode == 0, result.stderr[-3000:]
    assert load_scenario(out / "scenario.yaml") == tiny_scenario(1.0)
    metrics = json.loads((out / "metrics.json").read_text())
    assert SCHEMA_KEYS <= set(metrics)
    assert metrics["steps"] == 10 and metrics["failed_robots"] == [] and "interrupted" not in metrics
    logs = {p.name for p in (out / "logs").glob("*.log")}
    assert logs == ({"world.log", "robots.log"} if extra else {"world.log", "robot_1.log", "robot_2.log",
                                                               "robot_3.log"})
    assert "starting step 0" in (out / "logs" / "world.log").read_text()
    assert "ROS_DOMAIN_ID=1" in result.stderr  # a private domain in 100–199
    # Each robot node got its own config file, cut from the scenario, and never the scenario.
    scenario = tiny_scenario(1.0)
    for i in scenario.robot_ids:
        assert load_robot_config(config_path(out / CONFIG_FOLDER, i)) == robot_config(scenario, i)
    assert robot_command(out / CONFIG_FOLDER, 2)[-2:] == ["-p", f"config:={config_path(out / CONFIG_FOLDER, 2)}"]
    assert not any("scenario" in part for part in robot_command(out / CONFIG_FOLDER, None, ids=[1, 2]))
    assert metrics["design_envelope"] == {"inside": True, "violations": []}
    assert "- design envelope: inside" in result.stdout  # the printed summary, as in harness mode
    # Separate processes, same lockstep: the harness's trajectories.
    positions = np.load(out / "trajectories.npz")["positions_m"]
    np.testing.assert_allclose(positions, harness_positions, rtol=0, atol=1e-9)


# When Ctrl-C lands: as soon as the nodes are spawned (the world is still importing), while they
# discover each other (the world node is up, step 0 not begun: one robot is held with SIGSTOP
# so that discovery cannot finish, and released with SIGCONT after the Ctrl-C), mid-run, and
# after the world ended the run (it is writing the folder and the robots are exiting).
CTRL_C_MOMENTS = {"startup": (60.0, None), "discovery": (60.0, "world up"), "mid_run": (60.0, "step 50 done"),
                  "near_end": (3.0, "run ended at t")}


def _is_robot(pid: int) -> bool:
    try:
        return b"encircle_agent.robot_node" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


@pytest.mark.parametrize("moment", list(CTRL_C_MOMENTS))
@pytest.mark.slow
def test_ctrl_c_at_any_moment_stops_every_process_and_leaves_a_readable_folder(tmp_path, moment):
    duration_s, cue = CTRL_C_MOMENTS[moment]
    command, out = launcher_command(tmp_path, duration_s)
    launcher = subprocess.Popen(command, env=launcher_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, start_new_session=True)
    nodes: set[int] = set()
    held: int | None = None
    try:
        world_log = out / "logs" / "world.log"
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while not (world_log.exists() and (cue is None or cue in world_log.read_text())):
            assert launcher.poll() is None, launcher.communicate()[1][-3000:]
            assert time.monotonic() < deadline, f"never reached {moment}"
            nodes.update(children_of(launcher.pid))
            robots = [pid for pid in nodes if _is_robot(pid)]
            if moment == "discovery" and held is None and robots:
                # A robot, found by its command line: pids wrap (pid_max), so the smallest pid
                # is not always the first spawned, and holding the world would stop the cue.
                held = robots[0]
                os.kill(held, signal.SIGSTOP)
            time.sleep(0.02)
        if held is not None:
            time.sleep(1.0)  # the world is up and waiting for the held robot
        started = "starting step 0" in world_log.read_text()
        nodes.update(children_of(launcher.pid))
        launcher.send_signal(signal.SIGINT)
        if held is not None:
            time.sleep(0.2)
            os.kill(held, signal.SIGCONT)  # it now takes the launcher's SIGINT
        _, stderr = launcher.communicate(timeout=STOP_TIMEOUT_S)
    finally:
        if held is not None and alive(held):
            os.kill(held, signal.SIGCONT)
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
    assert launcher.returncode == 130, stderr[-3000:]
    assert len(nodes) == 4  # the world and three robots were running
    assert not [pid for pid in nodes if alive(pid)]
    metrics = json.loads((out / "metrics.json").read_text())
    truth = [m for _, _, m in read_recording(out, {"/world/truth"})]  # readable with rosbags
    assert len(truth) == metrics["steps"]
    if moment in ("startup", "discovery"):
        assert not started and metrics["steps"] == 0 and metrics["interrupted"] is True
    elif moment == "mid_run":
        assert metrics["interrupted"] is True and 50 <= metrics["steps"] < 600
    else:  # the run had ended: the world's complete metrics, not an interrupted run
        assert metrics["steps"] == 30 and "interrupted" not in metrics


def test_the_progress_line_round_trips():
    line = format_progress(1.2, {"keep": 2, "search": 1}, 0.53)
    assert parse_progress(line) == (1.2, {"keep": 2, "search": 1}, 0.53)
    assert parse_progress("[INFO] [world]: something else") is None


def test_the_launcher_keeps_a_domain_the_user_set_and_picks_a_private_one_otherwise():
    assert ros_environment({"ROS_DOMAIN_ID": "7"})["ROS_DOMAIN_ID"] == "7"
    env = ros_environment({})
    assert 100 <= int(env["ROS_DOMAIN_ID"]) <= 199 and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert ros_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"})["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"


def test_a_respawned_robot_talks_fast_dds_over_udp_unless_the_user_chose_the_transports():
    base = ros_environment({"ROS_DOMAIN_ID": "7"})
    assert respawn_environment(base) == {**base, "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
    assert "FASTDDS_BUILTIN_TRANSPORTS" not in base  # first starts keep Fast DDS's shared memory
    assert respawn_environment({**base, "FASTDDS_BUILTIN_TRANSPORTS": "SHM"})["FASTDDS_BUILTIN_TRANSPORTS"] == "SHM"
    assert "FASTDDS_BUILTIN_TRANSPORTS" not in respawn_environment({**base, "RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"})


def test_the_cli_hands_topic_to_the_topic_tool(capsys):
    assert cli.main(["topic", "--help"]) == 0
    assert "echo" in capsys.readouterr().out


class _Done:
    """A finished process, as far as the launcher's outcome looks at it."""

    def __init__(self, returncode: int) -> None:
        self.returncode = returncode
        self.pid = 0

    def poll(self) -> int:
        return self.returncode


@pytest.mark.parametrize(("world", "robots", "metrics", "expected"), [
    (0, [0, 0], {"collisions": 0, "failed_robots": [], "live_at_end": [1, 2]}, EXIT_OK),
    (0, [0, -9], {"collisions": 0, "failed_robots": [{"robot_id": 2, "step": 5}], "live_at_end": [1]},
     EXIT_DEGRADED),
    (0, [0, 0], {"collisions": 0, "failed_robots": [{"robot_id": 2, "step": 5}],
                 "rejoined_robots": [{"robot_id": 2, "step": 9}], "live_at_end": [1, 2]}, EXIT_OK),
    (0, [0, -9], {"collisions": 1, "failed_robots": [{"robot_id": 2, "step": 5}], "live_at_end": [1]},
     EXIT_FAILED),
    (-9, [1, 1], None, EXIT_FAILED),
    (3, [0, 0], {"collisions": 0, "failed_robots": [], "live_at_end": [1, 2]}, 3),
    (0, [2, 0], {"collisions": 0, "failed_robots": [], "live_at_end": [1, 2]}, 2),
], ids=["clean", "robot_killed", "robot_rejoined", "collision_wins", "world_killed", "never_started", "bad_input"])
def test_the_exit_code_says_how_the_run_went(tmp_path, world, robots, metrics, expected):
    from encircle_lab.launcher import Child, _outcome

    if metrics is not None:
        (tmp_path / "metrics.json").write_text(json.dumps({"robots": {"1": {}, "2": {}}, **metrics}))
    log = open(os.devnull, "w")  # noqa: SIM115
    try:
        children = [Child(name, _Done(code), log) for name, code in
                    [("robot_1", robots[0]), ("robot_2", robots[1])]]
        assert _outcome(tmp_path, Child("world", _Done(world), log), children, False, metrics is None) == expected
        assert _outcome(tmp_path, Child("world", _Done(world), log), children, True, metrics is None) == 130
    finally:
        log.close()


def test_only_needs_a_domain_shared_by_every_host(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    command, out = launcher_command(tmp_path, 0.3, "--only", "world")
    assert cli.main(command[3:]) == 2
    assert "ROS_DOMAIN_ID" in capsys.readouterr().err
    assert not (out / "logs").exists()  # nothing was started


@pytest.mark.parametrize("ids", ["4", "1,9", "0"])
def test_robot_ids_outside_the_roster_are_a_clear_error(tmp_path, monkeypatch, capsys, ids):
    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    command, _ = launcher_command(tmp_path, 0.3, "--only", "robots", "--robot-ids", ids)
    assert cli.main(command[3:]) == 2
    err = capsys.readouterr().err
    assert "not in the scenario" in err and "Traceback" not in err


def test_robot_ids_must_be_a_list_of_integers(tmp_path, capsys):
    command, _ = launcher_command(tmp_path, 0.3, "--robot-ids", "one,two")
    with pytest.raises(SystemExit) as info:
        cli.main(command[3:])
    assert info.value.code == 2
    assert "comma-separated list of robot ids" in capsys.readouterr().err
