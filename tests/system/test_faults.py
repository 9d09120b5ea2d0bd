"""Faults, each through the launcher with one OS process per node (issue 7 §1).

A robot's process killed mid-run, a robot restarted (within the command timeout and after
being declared failed), the world's process killed, and a ROS run at 30 % packet loss. Every
wait has a deadline; the run folder must be complete in every case.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")

from encircle_agent.agent import Agent  # noqa: E402
from encircle_lab.harness import run_harness  # noqa: E402
from encircle_lab.launcher import EXIT_DEGRADED, EXIT_FAILED, EXIT_OK  # noqa: E402
from encircle_lab.recording_reader import read_recording  # noqa: E402
from encircle_msgs_py.records import GpsFix  # noqa: E402
from encircle_msgs_py.robot_config import robot_config  # noqa: E402
from encircle_msgs_py.scenario import load_scenario, resolved_yaml  # noqa: E402
from encircle_msgs_py.scenario.loader import with_robot_count  # noqa: E402

from tests.support.processes import alive, launcher_env  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

START_TIMEOUT_S = 90.0  # until the lockstep starts (processes import rclpy and discover each other)
RUN_TIMEOUT_S = 240.0  # a whole run, shared 2-core machine
COMMAND_TIMEOUT_S = 3.0
ROUND_TIMEOUT_S = 0.3  # a robot gives up on a silent neighbour after 2 × this, well within the command timeout
WORLD_TIMEOUT_S = 3.0
ROBOT_EXIT_BOUND_S = 9.0  # world timeout + the longest step a robot may still be in + slack; < ROBOT_EXIT_S
TWO_PI = 2.0 * math.pi


def fault_scenario(duration_s: float, **overrides):
    """Four linear robots starting near the circle (table2_linear), exact flooding consensus: fast in ROS."""
    return with_robot_count(load_scenario("table2_linear", overrides={
        "consensus": {"method": "flooding"}, "end": {"kind": "duration", "duration_s": duration_s}, **overrides}), 4)


def start_launcher(tmp_path: Path, scenario, *options: str) -> tuple[subprocess.Popen, Path]:
    scenario_path = tmp_path / "scenario_in.yaml"
    scenario_path.write_text(resolved_yaml(scenario))
    out = tmp_path / "run"
    command = [sys.executable, "-m", "encircle_lab.cli", "run", "--mode", "ros", "--scenario", str(scenario_path),
               "--out", str(out), "--quiet", "--round-timeout", str(ROUND_TIMEOUT_S), *options]
    process = subprocess.Popen(command, env=launcher_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, start_new_session=True)
    return process, out


def wait_for_log(launcher: subprocess.Popen, log: Path, text: str, timeout_s: float = START_TIMEOUT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not (log.exists() and text in log.read_text()):
        assert launcher.poll() is None, launcher.communicate()[1][-3000:]
        assert time.monotonic() < deadline, f"{text!r} never appeared in {log}"
        time.sleep(0.05)


def finish(launcher: subprocess.Popen, timeout_s: float = RUN_TIMEOUT_S) -> tuple[int, str]:
    try:
        _, stderr = launcher.communicate(timeout=timeout_s)
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
    return launcher.returncode, stderr


def node_pid(launcher_pid: int, pattern: str) -> int:
    """Return the pid of the launcher's child whose command line matches ``pattern``."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (entry / "cmdline").read_text().replace("\0", " ")
        except (OSError, IndexError, ValueError):
            continue
        if ppid == launcher_pid and re.search(pattern, cmdline):
            return int(entry.name)
    raise AssertionError(f"no child of {launcher_pid} matches {pattern!r}")


def log_time_s(log: Path, text: str) -> float:
    """Return the wall time (from the ROS log line's stamp) of the first line containing ``text``."""
    for line in log.read_text().splitlines():
        if text in line:
            return float(re.search(r"\[(\d+\.\d+)\]", line).group(1))
    raise AssertionError(f"{text!r} not in {log}")


def gaps(positions_m: np.ndarray, target_m: np.ndarray) -> np.ndarray:
    """Return the counter-clockwise angular gaps (K,) between robots (K, 2) around the target."""
    rel = positions_m - target_m
    a = np.sort(np.mod(np.arctan2(rel[:, 1], rel[:, 0]), TWO_PI))
    return np.diff(np.r_[a, a[0] + TWO_PI])


def assert_complete_folder(out: Path, robot_logs: list[str]) -> dict:
    for name in ("scenario.yaml", "metrics.json", "metrics.md", "trajectories.npz"):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    truth = [m for topic, _, m in read_recording(out, {"/world/truth"})]
    assert len(truth) == metrics["steps"]  # readable with rosbags, one truth per step
    assert {p.name for p in (out / "logs").glob("*.log")} >= {"world.log", *robot_logs}
    return metrics


def test_a_killed_robot_is_declared_failed_stays_an_obstacle_and_the_others_respace(tmp_path):
    scenario = fault_scenario(40.0)
    launcher, out = start_launcher(tmp_path, scenario, "--command-timeout", str(COMMAND_TIMEOUT_S))
    world_log = out / "logs" / "world.log"
    wait_for_log(launcher, world_log, "step 100 done")
    victim = node_pid(launcher.pid, r"robot_4\.yaml\b")
    os.kill(victim, signal.SIGKILL)
    killed_s = time.time()
    code, stderr = finish(launcher)

    assert code == EXIT_DEGRADED, stderr[-3000:]
    assert "robot_4 exited early (killed by SIGKILL); the run goes on" in stderr
    metrics = assert_complete_folder(out, [f"robot_{i}.log" for i in (1, 2, 3, 4)])
    assert metrics["steps"] == 400 and metrics["collisions"] == 0
    [failure] = metrics["failed_robots"]
    assert failure["robot_id"] == 4 and metrics["live_at_end"] == [1, 2, 3] and metrics["rejoined_robots"] == []
    # Declared failed one command timeout after the step it missed began.
    declared_s = log_time_s(world_log, "robot 4 sent no command")
    print(f"\nkill → declared failed: {declared_s - killed_s:.2f} s (command timeout {COMMAND_TIMEOUT_S} s), "
          f"at step {failure['step']}")
    assert 0.0 < declared_s - killed_s < COMMAND_TIMEOUT_S + 3.0
    assert "it stops and stays an obstacle" in world_log.read_text()
    for i in (1, 2, 3):  # nobody else was failed; they gave up on the dead one only
        assert "declared failed" not in (out / "logs" / f"robot_{i}.log").read_text()

    traj = np.load(out / "trajectories.npz")
    pos, target = traj["positions_m"], traj["target_m"]
    k = failure["step"]
    assert 100 <= k <= 300, "the kill should land mid-run"
    assert np.all(pos[k:, 3] == pos[k, 3])  # it stopped where it was: a body, never moved again
    # It stays an obstacle: no live robot ever touched it (radii from the scenario).
    radii = np.array([scenario.robot(i).radius_m for i in scenario.robot_ids])
    distance = np.linalg.norm(pos[k + 1:, :3] - pos[k + 1:, 3:4], axis=2)
    assert np.all(distance > radii[:3] + radii[3])
    # Before the failure the three survivors left a gap of about π for robot 4; at the end they
    # are spread at 2π/(N − 1) = 2π/3 around the target, judged over the last 50 steps.
    before = np.array([gaps(pos[j, :3], target[j]).max() for j in range(k - 40, k)])
    after = np.array([np.abs(gaps(pos[j, :3], target[j]) - TWO_PI / 3).max() for j in range(len(pos) - 50, len(pos))])
    print(f"largest gap before: {before.mean():.2f} rad; |gap − 2π/3| over the last 50 steps: mean "
          f"{after.mean():.3f}, max {after.max():.3f} rad")
    assert before.mean() > 2.6
    assert after.mean() < 0.3
    # The metrics score the live robots' spacing only, so the survivors' μ_angle stays small.
    assert all(abs(metrics["robots"][str(i)]["mu_angle"]) < 0.15 for i in (1, 2, 3))


# Restarted at once within a 30 s timeout; or restarted RESPAWN_DELAY_S after the kill, which is
# after the world declared it failed (within COMMAND_TIMEOUT_S of the step it missed). A 3 s
# timeout leaves the survivors 2.4 s beyond their 2 round timeouts; with 1 s, and twice in four
# whole-suite runs with 2 s, a loaded machine had the whole team declared failed in the step
# robot 3 died. Three robots run the
# steps after the kill faster than four: the later restart needs a longer run to land in.
RESPAWN_DELAY_S = COMMAND_TIMEOUT_S + 2.0


@pytest.mark.parametrize(("command_timeout_s", "respawn_delay_s", "duration_s"),
                         [(30.0, 0.0, 30.0), (COMMAND_TIMEOUT_S, RESPAWN_DELAY_S, 60.0)],
                         ids=["within_timeout", "after_declared_failed"])
def test_a_restarted_robot_rejoins_from_its_prior_and_the_run_goes_on(tmp_path, command_timeout_s, respawn_delay_s,
                                                                        duration_s):
    scenario = fault_scenario(duration_s)
    launcher, out = start_launcher(tmp_path, scenario, "--command-timeout", str(command_timeout_s), "--respawn",
                                   "--respawn-delay", str(respawn_delay_s))
    logs = out / "logs"
    wait_for_log(launcher, logs / "world.log", "step 50 done")
    os.kill(node_pid(launcher.pid, r"robot_3\.yaml\b"), signal.SIGKILL)
    killed_s = time.time()
    wait_for_log(launcher, logs / "world.log", "robot 3 rejoined at step", timeout_s=60.0)
    rejoined_s = log_time_s(logs / "world.log", "robot 3 rejoined at step")
    code, stderr = finish(launcher)

    assert code == EXIT_OK, stderr[-3000:]
    assert "started robot_3 again (1/3); it rejoins" in stderr
    metrics = assert_complete_folder(out, [f"robot_{i}.log" for i in (1, 2, 3, 4)])
    assert metrics["steps"] == round(duration_s / scenario.dt_s) and metrics["collisions"] == 0
    assert metrics["live_at_end"] == [1, 2, 3, 4]
    world_log = (logs / "world.log").read_text()
    joined = int(re.search(r"robot 3 rejoined at step (\d+)", world_log).group(1))
    if command_timeout_s > 10:  # back before the timeout: never declared failed
        assert metrics["failed_robots"] == [] and "restarted within the timeout" in world_log
    else:
        # Declared failed, taken back; under heavy load its slow first steps may get it declared
        # failed again, and it comes back again: it must be live at the end. Nobody else failed.
        failures, rejoins = metrics["failed_robots"], metrics["rejoined_robots"]
        assert {f["robot_id"] for f in failures} == {r["robot_id"] for r in rejoins} == {3}
        assert rejoins[0]["step"] == joined and joined > failures[0]["step"] and "was declared failed" in world_log
        assert rejoined_s - killed_s > respawn_delay_s
        assert "robot_3 exited early" in stderr and f"starting it again in {respawn_delay_s:g} s" in \
            (logs / "robot_3.log").read_text()
        assert rejoins[-1]["step"] > failures[-1]["step"]
    # The new process's first step: the one the world took it back at, or (restarted within the
    # timeout, the world still publishing to it) a step before the world read its announcement.
    first = int(re.search(r"robot 3: joined the run at step (\d+) from the prior",
                          (logs / "robot_3.log").read_text()).group(1))
    assert first <= joined
    print(f"\nkill → rejoined: {rejoined_s - killed_s:.1f} s, at step {joined} (its first step {first})")

    # The new process's EKF restarted from the prior: its first estimate has the covariance of
    # P0 = I after one GPS update, whatever the fix (linear robot), unlike the old process's.
    fresh = Agent(robot_config(scenario, 3))
    fresh.estimator.update_gps(GpsFix(3, 0, 0.0, np.zeros(2), fresh.noise.gps))
    expected = fresh.estimator.position_covariance
    stamps = {round(stamp / 1e8): m for topic, stamp, m in read_recording(out, {"/robot_3/estimate"})}
    def cov(m):  # noqa: E306
        c = np.asarray(m.pose.covariance).reshape(6, 6)
        return c[:2, :2]
    np.testing.assert_allclose(cov(stamps[first]), expected, rtol=0, atol=1e-9)
    assert not np.allclose(cov(stamps[40]), expected, rtol=0, atol=1e-6)  # the old process, before the kill
    # It stood still while it re-localised, then moved again.
    commands = np.load(out / "trajectories.npz")["commands"][:, 2]  # (T, 3) robot 3's applied commands
    assert np.all(commands[first:first + 10] == 0.0)
    assert np.abs(commands[first + 10:]).max() > 0.1


def test_robots_exit_with_a_clear_message_when_the_world_process_dies(tmp_path):
    scenario = fault_scenario(60.0)
    launcher, out = start_launcher(tmp_path, scenario, "--world-timeout", str(WORLD_TIMEOUT_S))
    logs = out / "logs"
    wait_for_log(launcher, logs / "world.log", "step 50 done")
    robots = {i: node_pid(launcher.pid, rf"robot_{i}\.yaml\b") for i in (1, 2, 3, 4)}
    os.kill(node_pid(launcher.pid, r"encircle_world\.world_node"), signal.SIGKILL)
    killed_s = time.monotonic()
    exit_s: dict[int, float] = {}
    while len(exit_s) < len(robots) and time.monotonic() - killed_s < 30.0:
        for i, pid in robots.items():
            if i not in exit_s and not alive(pid):
                exit_s[i] = time.monotonic() - killed_s
        time.sleep(0.05)
    code, stderr = finish(launcher, timeout_s=30.0)

    print(f"\nworld killed → robots exited after {', '.join(f'{t:.1f}' for _, t in sorted(exit_s.items()))} s "
          f"(world timeout {WORLD_TIMEOUT_S} s)")
    assert set(exit_s) == set(robots), "a robot outlived the world"
    assert all(WORLD_TIMEOUT_S - 0.5 < t < ROBOT_EXIT_BOUND_S for t in exit_s.values()), exit_s  # by themselves
    for i in robots:
        text = (logs / f"robot_{i}.log").read_text()
        assert (f"robot {i}: no input from the world for {WORLD_TIMEOUT_S:g} s (the world process is gone or "
                "stuck); exiting") in text
    assert code == EXIT_FAILED
    assert "the world process ended (killed by SIGKILL)" in stderr
    metrics = json.loads((out / "metrics.json").read_text())  # the world's step-50 checkpoint, whole
    assert metrics["interrupted"] is True and metrics["steps"] == metrics["last_completed_step"] >= 50
    assert "world_error" not in metrics  # no placeholder over it


def test_a_ros_run_at_30_percent_packet_loss_finishes_without_collisions(tmp_path):
    scenario = fault_scenario(15.0, radio={"packet_loss": 0.3})
    launcher, out = start_launcher(tmp_path, scenario)
    code, stderr = finish(launcher)
    assert code == EXIT_OK, stderr[-3000:]
    metrics = assert_complete_folder(out, [f"robot_{i}.log" for i in (1, 2, 3, 4)])
    assert metrics["steps"] == 150 and metrics["collisions"] == 0 and metrics["failed_robots"] == []
    assert metrics["min_clearance_m"] > 0
    # Lost packets are lost by the link table, not by DDS: the lockstep still equals the harness.
    np.testing.assert_allclose(np.load(out / "trajectories.npz")["positions_m"], run_harness(scenario).positions_m,
                               rtol=0, atol=1e-9)
