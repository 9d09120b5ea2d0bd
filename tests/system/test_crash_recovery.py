"""Nothing lost when a process dies or a disk fills: recordings read and repaired after a crash, checkpoints."""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from encircle_lab.harness_recording import run_recorded
from encircle_lab.recording_reader import cut_short_note, is_cut_short, message_counts, read_recording, repair
from encircle_lab.recording_recovery import complete_records_end, mcap_file
from encircle_msgs_py.scenario import resolved_yaml
from encircle_world.checkpoint import CheckpointSchedule
from encircle_world.recording import RECORDING_DIR
from encircle_world.run_files import replace_atomically
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from encircle_lab import cli
from encircle_msgs_py import topics
from tests.support.processes import launcher_env
from tests.support.scenarios import tiny_scenario

RUN_TIMEOUT_S = 150
KILL_AT_STEP = 100


def truth_steps(run_dir: Path, dt_s: float = 0.1) -> list[int]:
    return [round(stamp / (dt_s * 1e9)) for _, stamp, _ in read_recording(run_dir, {topics.WORLD_TRUTH})]


def read_with_rosbags_and_mcap(run_dir: Path) -> tuple[list[int], int]:
    """Return the truth steps (rosbags) and the message count (the ``mcap`` package's indexed reader)."""
    with Reader(run_dir / RECORDING_DIR) as reader:
        conns = [c for c in reader.connections if c.topic == topics.WORLD_TRUTH]
        steps = [round(stamp / 1e8) for _, stamp, _ in reader.messages(connections=conns)]
        total = reader.message_count
    with mcap_file(run_dir / RECORDING_DIR).open("rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == total
    return steps, total


@pytest.fixture(scope="module")
def whole_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole") / "run"
    run_recorded(tiny_scenario(2.0), out)
    return out


def torn_copy(whole: Path, folder: Path, keep_fraction: float) -> Path:
    """A copy of a run whose recording stops at ``keep_fraction`` of its bytes (inside a record), no metadata.yaml."""
    out = folder / f"torn-{keep_fraction}"
    subprocess.run(["cp", "-a", str(whole), str(out)], check=True, timeout=30)
    mcap = mcap_file(out / RECORDING_DIR)
    data = mcap.read_bytes()
    mcap.write_bytes(data[:int(len(data) * keep_fraction)])
    (out / RECORDING_DIR / "metadata.yaml").unlink()
    return out


def test_a_finished_recording_is_whole_and_repair_leaves_it_alone(whole_run):
    assert not is_cut_short(whole_run) and cut_short_note(whole_run) == ""
    assert "encircle.recording" not in (whole_run / RECORDING_DIR / "metadata.yaml").read_text()
    before = hashlib.sha256(mcap_file(whole_run / RECORDING_DIR).read_bytes()).hexdigest()
    assert repair(whole_run).was_complete
    assert hashlib.sha256(mcap_file(whole_run / RECORDING_DIR).read_bytes()).hexdigest() == before


@pytest.mark.parametrize("keep_fraction", [0.35, 0.8])
def test_a_torn_recording_reads_with_recovery_and_repairs_into_a_whole_one(whole_run, tmp_path, keep_fraction):
    out = torn_copy(whole_run, tmp_path, keep_fraction)
    with pytest.raises(Exception):  # noqa: B017 — what rosbags itself says of a file without a footer
        with Reader(out / RECORDING_DIR):
            pass
    assert is_cut_short(out)
    steps = truth_steps(out)
    assert steps == list(range(1, len(steps) + 1)) and len(steps) >= 3  # per-step chunks: only the torn one lost
    assert "cut short" in cut_short_note(out)
    counts = message_counts(out)
    assert cli.main(["repair", str(out)]) == 0
    assert not is_cut_short(out)
    repaired_steps, total = read_with_rosbags_and_mcap(out)
    assert repaired_steps == steps and total == sum(counts.values())
    assert sorted(p.name for p in (out / RECORDING_DIR).iterdir()) == ["metadata.yaml", "recording.mcap"]
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(RECORDING_DIR)) == [RECORDING_DIR]


def test_recovery_stops_before_a_zeroed_tail(whole_run, tmp_path):
    out = torn_copy(whole_run, tmp_path, 0.5)
    mcap = mcap_file(out / RECORDING_DIR)
    end, steps = complete_records_end(mcap), truth_steps(out)
    with mcap.open("ab") as f:
        f.write(bytes(4096))  # blocks the file system allocated but the writer never filled
    assert complete_records_end(mcap) == end
    assert truth_steps(out) == steps


def test_replace_atomically_keeps_the_old_file_when_the_write_fails(tmp_path):
    path = tmp_path / "metrics.json"
    path.write_text("old")

    def half_then_fail(f):
        f.write(b"new, half")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError):
        replace_atomically(path, half_then_fail)
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]  # no temporary file left behind


def test_checkpoints_are_due_every_n_steps_and_wait_when_they_cost_too_much():
    schedule = CheckpointSchedule(every_steps=50, budget_fraction=0.01)
    assert not schedule.due(49, 1.0) and schedule.due(50, 1.0)
    schedule.done(50, 1.0, 1.05)  # 50 ms
    assert not schedule.due(99, 10.0)
    assert not schedule.due(100, 5.0)  # 50 ms is more than 1 % of the 3.95 s since
    assert schedule.due(101, 6.1)
    assert not CheckpointSchedule(every_steps=0).due(1000, 1.0)


def _child_pid(parent: int, marker: bytes) -> int | None:
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            if int(stat.rsplit(")", 1)[1].split()[1]) == parent and marker in Path(
                    f"/proc/{entry}/cmdline").read_bytes():
                return int(entry)
        except (OSError, ValueError, IndexError):
            continue
    return None


@pytest.mark.ros
@pytest.mark.slow
def test_a_world_killed_mid_run_leaves_checkpoints_and_a_recording_that_repairs(tmp_path, capsys):
    """SIGKILL the world of a small ROS run right after step 100: nothing before it is lost."""
    scenario_path = tmp_path / "tiny.yaml"
    scenario_path.write_text(resolved_yaml(tiny_scenario(30.0)))
    out = tmp_path / "run"
    command = [sys.executable, "-m", "encircle_lab.cli", "run", "--mode", "ros", "--quiet", "--world-timeout", "3",
               "--scenario", str(scenario_path), "--out", str(out)]
    launcher = subprocess.Popen(command, env=launcher_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
    try:
        log = out / "logs" / "world.log"
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while not (log.exists() and f"step {KILL_AT_STEP} done" in log.read_text()):
            assert time.monotonic() < deadline and launcher.poll() is None, "the run never reached the kill step"
            time.sleep(0.02)
        world = _child_pid(launcher.pid, b"encircle_world.world_node")
        assert world is not None
        os.kill(world, signal.SIGKILL)
        _, stderr = launcher.communicate(timeout=RUN_TIMEOUT_S)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.communicate(timeout=30)
    assert launcher.returncode == 1, stderr[-3000:]
    assert "killed by SIGKILL" in stderr and "cut short" in stderr and "encircle repair" in stderr

    # Checkpoints: the metrics of the steps that ran, per robot, and the trajectories.
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["interrupted"] is True
    assert metrics["steps"] == metrics["last_completed_step"] >= KILL_AT_STEP  # the step-100 checkpoint
    assert set(metrics["robots"]) == {"1", "2", "3"}
    assert all(r["mu_distance"] is not None for r in metrics["robots"].values())
    trajectories = np.load(out / "trajectories.npz")
    assert trajectories["positions_m"].shape == (metrics["steps"] + 1, 3, 2)
    assert np.isfinite(trajectories["positions_m"]).all()

    # The recording: metadata.yaml from the start, every step's truth up to the kill.
    assert (out / RECORDING_DIR / "metadata.yaml").exists() and is_cut_short(out)
    steps = truth_steps(out)
    assert steps == list(range(1, len(steps) + 1)) and len(steps) >= KILL_AT_STEP
    capsys.readouterr()
    assert cli.main(["report", str(out), "--no-animation"]) == 0
    assert "cut short" in capsys.readouterr().err
    assert (out / "report" / "scene.png").stat().st_size > 10_000
    assert cli.main(["repair", str(out)]) == 0
    repaired, _ = read_with_rosbags_and_mcap(out)
    assert repaired == steps


# -- a disk that fills ---------------------------------------------------------------------------------


@pytest.fixture
def small_disk(tmp_path):
    """A 1.5 MB tmpfs mounted for the test (skipped where mounting is not allowed)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command here")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1536k", "tmpfs", str(mount)],
                          capture_output=True, text=True, timeout=10)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {done.stderr.strip() or done.returncode}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True, timeout=30)


def test_a_disk_that_fills_stops_a_harness_run_cleanly(small_disk, tmp_path, capsys):
    scenario_path = tmp_path / "tiny.yaml"
    scenario_path.write_text(resolved_yaml(tiny_scenario(30.0)))  # ~20 kB of recording a step: fills at ~70
    out = small_disk / "run"
    code = cli.main(["run", "--mode", "harness", "--quiet", "--scenario", str(scenario_path), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 1
    assert len(err.splitlines()) == 1 and "No space left on device" in err and "stopped" in err, err
    assert (out / "scenario.yaml").read_text() == scenario_path.read_text()
    steps = truth_steps(out)
    assert len(steps) >= 10 and steps == list(range(1, len(steps) + 1))
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]


@pytest.mark.ros
@pytest.mark.slow
def test_a_disk_that_fills_stops_a_ros_run_cleanly(small_disk, tmp_path):
    scenario_path = tmp_path / "tiny.yaml"
    scenario_path.write_text(resolved_yaml(tiny_scenario(30.0)))
    out = small_disk / "run"
    env = launcher_env()
    env["ROS_LOG_DIR"] = str(tmp_path / "ros-logs")  # ROS's own logs elsewhere: the run folder fills first
    command = [sys.executable, "-m", "encircle_lab.cli", "run", "--mode", "ros", "--quiet",
               "--scenario", str(scenario_path), "--out", str(out)]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 1, done.stderr[-3000:]
    assert "stopped taking writes" in done.stderr and "No space left on device" in done.stderr, done.stderr[-3000:]
    metrics = json.loads((out / "metrics.json").read_text())  # the last checkpoint, whole
    assert metrics["interrupted"] is True and metrics["steps"] >= 50
    assert np.load(out / "trajectories.npz")["positions_m"].shape[0] == metrics["steps"] + 1
    steps = truth_steps(out)
    assert len(steps) >= metrics["steps"] and steps == list(range(1, len(steps) + 1))
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]
