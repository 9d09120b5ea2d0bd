"""``encircle bench``: the harness cases and the raw round floor run and report (no timing asserted)."""

from __future__ import annotations

import json

import pytest
from encircle_lab.cli import main as encircle

from encircle_lab import bench


def test_the_harness_bench_prints_a_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert encircle(["bench", "--robots", "3", "--layouts", "harness", "--steps", "6", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| harness | mdw | 3 |" in printed and "| harness | flooding | 3 |" in printed
    results = json.loads(out.read_text())
    assert set(results) >= {"machine", "cases", "floors", "scale"}
    by_method = {c["method"]: c for c in results["cases"]}
    assert by_method["mdw"]["rounds_per_step"] == 50
    assert by_method["flooding"]["rounds_per_step"] < 50  # diameter + 1 packets, the last one done
    assert by_method["flooding"]["bytes_per_step"] < by_method["mdw"]["bytes_per_step"]
    for case in by_method.values():
        assert set(case["stage_ms"]) >= {"ekf", "consensus", "cell", "planning", "control"}
        assert case["steps"] == 6 and case["collisions"] == 0


def test_bad_bench_arguments_exit_2():
    assert encircle(["bench", "--layouts", "nowhere"]) == 2


def test_the_floor_ratio_uses_the_barrier_rounds():
    case = {"method": "flooding", "rounds_per_step": 3, "messaging_ms_per_step": 40.0}
    bench.attach_floor(case, {"kind": "plain", "rounds_per_s": 100.0, "cpu_ms_per_round": 5.0})
    assert case["floor_ms_per_step"] == pytest.approx(20.0)  # 2 barrier rounds: the done round waits for nobody
    assert case["messaging_to_floor"] == pytest.approx(2.0)
    assert bench.packet_doubles(15) == 7 * 16 + 2 * 15  # rows, indicator, last-heard steps


@pytest.mark.ros
@pytest.mark.slow
def test_the_round_floor_runs_a_barrier_in_one_process(tmp_path):
    pytest.importorskip("rclpy")
    floor = bench.run_floor(3, "ros_one", 20, tmp_path, rounds=30)
    assert floor["finished"] and floor["rounds_per_s"] > 0


def _processes_mentioning(text: str) -> list[int]:
    """Return the pids whose command line holds ``text`` (Linux /proc)."""
    import os
    from pathlib import Path

    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            if text in (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace"):
                pids.append(int(proc.name))
        except OSError:
            continue
    return pids


@pytest.mark.ros
@pytest.mark.slow
def test_sigterm_stops_the_bench_and_every_process_it_started(tmp_path):
    """The ROS cases run in sessions of their own: a SIGTERM to bench must still end them (exit 130)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    pytest.importorskip("rclpy")
    keep = tmp_path / "cases"
    bench_process = subprocess.Popen(
        [sys.executable, "-m", "encircle_lab.cli", "bench", "--robots", "2", "--layouts", "ros_procs",
         "--methods", "flooding", "--ros-steps-flooding", "100000", "--no-floor", "--keep", str(keep)],
        env=dict(os.environ), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 90.0
    while len(_processes_mentioning(str(keep))) < 3 and time.monotonic() < deadline:  # two robots and the world
        assert bench_process.poll() is None, bench_process.communicate()
        time.sleep(0.5)
    started = _processes_mentioning(str(keep))
    assert len(started) >= 3, "the ROS case did not start"
    bench_process.send_signal(signal.SIGTERM)
    try:
        _, err = bench_process.communicate(timeout=60.0)
    finally:
        if bench_process.poll() is None:
            bench_process.kill()
    deadline = time.monotonic() + 10.0
    while _processes_mentioning(str(keep)) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = _processes_mentioning(str(keep))
    for pid in left:  # a failure here must not leave the case's nodes running
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    assert not left, "a process of the ROS case outlived the bench"
    assert bench_process.returncode == 130, err
    assert "interrupted" in err
