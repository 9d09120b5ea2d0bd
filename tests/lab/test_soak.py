"""``encircle soak``: the verdict on memory growth and step rate, the growing-file tally, a short real soak."""

import json
import os
import subprocess
import sys

import pytest
from encircle_lab.harness_recording import run_recorded
from encircle_lab.recording_reader import message_counts
from encircle_lab.recording_recovery import mcap_file
from encircle_lab.soak import MessageTally, Sample, judge, processes, rss_mb
from encircle_world.recording import RECORDING_DIR

from encircle_msgs_py import topics
from tests.support.processes import launcher_env
from tests.support.scenarios import tiny_scenario


def sample(t_s: float, world_mb: float, steps_per_s: float) -> Sample:
    return Sample(t_s, {"world": world_mb, "robot_1": 100.0}, steps_per_s, 100.0, int(t_s * steps_per_s))


def test_a_soak_fails_on_memory_growth_or_a_falling_step_rate_after_the_warm_up():
    steady = [sample(60 * m, 100.0 + m, 5.0) for m in range(1, 11)]
    assert judge(steady, warmup_s=300) == []  # 105 → 110 MB from minute 5: under 10 %
    leaking = [sample(60 * m, 100.0 + 5 * m, 5.0) for m in range(1, 11)]
    assert any("world grew" in p for p in judge(leaking, warmup_s=300))  # 125 → 150 MB
    early_growth_only = [sample(60 * m, 200.0 if m >= 5 else 100.0, 5.0) for m in range(1, 11)]
    assert judge(early_growth_only, warmup_s=300) == []  # the warm-up is not judged
    slowing = [sample(60 * m, 100.0, 5.0 if m < 8 else 4.0) for m in range(1, 11)]  # the last three minutes
    assert any("step rate fell from 5.00 to 4.00" in p for p in judge(slowing, warmup_s=300))
    # One slow period at the end is the lockstep's noise, not a slowing run: the ends are means.
    noisy_end = [sample(60 * m, 100.0, 5.0 if m < 10 else 4.4) for m in range(1, 11)]
    assert judge(noisy_end, warmup_s=300) == []
    assert judge(steady[:1], warmup_s=300)  # one sample judges nothing: a failure, not a pass


def test_the_tally_counts_a_recording_as_it_grows(tmp_path):
    run_recorded(tiny_scenario(1.0), tmp_path / "run")
    whole = mcap_file(tmp_path / "run" / RECORDING_DIR).read_bytes()
    growing = tmp_path / "growing.mcap"
    growing.write_bytes(whole[:len(whole) // 2])
    tally = MessageTally(growing)
    half = dict(tally.update())
    assert 0 < half[topics.WORLD_TRUTH] < 10
    growing.write_bytes(whole)
    assert dict(tally.update()) == message_counts(tmp_path / "run")


def test_the_process_table_names_the_launcher_and_its_nodes():
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)", "encircle_world.world_node"])
    try:
        found = processes(os.getpid())
        assert found["launcher"] == os.getpid() and found["world"] == child.pid
        assert rss_mb(child.pid) > 1.0
    finally:
        child.kill()
        child.wait(timeout=10)


@pytest.mark.ros
@pytest.mark.slow
def test_a_short_soak_samples_every_process_and_writes_its_verdict(tmp_path):
    out = tmp_path / "soak"
    command = [sys.executable, "-m", "encircle_lab.cli", "soak", "--minutes", "0.4", "--sample-s", "4",
               "--warmup-minutes", "0", "--robots", "3", "--out", str(out)]
    done = subprocess.run(command, env=launcher_env(), capture_output=True, text=True, timeout=180)
    assert done.returncode in (0, 1), done.stderr[-3000:]  # 4 s windows on a shared machine: either verdict
    lines = [line for line in done.stdout.splitlines() if "steps/s" in line]
    assert len(lines) >= 2, done.stdout
    for name in ("launcher", "world", "robot_1", "robot_2", "robot_3"):
        assert f"{name} " in lines[-1]
    verdict = json.loads((out / "soak.json").read_text())
    assert len(verdict["samples"]) == len(lines)
    assert all(s["steps_per_s"] > 0 and s["messages_per_s"] > s["steps_per_s"] for s in verdict["samples"])
    assert (done.returncode == 1) == bool(verdict["problems"])
    assert json.loads((out / "metrics.json").read_text())["steps"] > 0  # the run was stopped as by Ctrl-C
