"""The progress lines: a path-end run's percent and ETA, a report's figure and frame count."""

from __future__ import annotations

import io

import pytest
from encircle_msgs_py.scenario import load_scenario
from encircle_world.target import TargetPath

from encircle_lab import progress


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def test_a_path_end_run_knows_its_end():
    scenario = load_scenario("table2_linear")
    assert scenario.end.kind == "path_end"
    expected = TargetPath(scenario.target).duration_s
    assert progress.expected_duration_s(scenario) == pytest.approx(expected)
    capped = load_scenario("table2_linear", overrides={"end": {"kind": "path_end", "duration_s": 5.0}})
    assert progress.expected_duration_s(capped) == 5.0


def test_the_line_shows_percent_and_an_eta_from_the_rate_so_far():
    clock = FakeClock()
    stream = io.StringIO()
    bar = progress.ProgressBar(load_scenario("table2_linear"), total_s=40.0, stream=stream, clock=clock)
    assert "ETA     ?" in bar.line(0.4, {"search": 5}, 2.0)  # 1 %: too early to tell
    clock.now_s += 30.0  # 10 s of sim in 30 s of wall clock: 30 s of sim left → 90 s
    line = bar.line(10.0, {"reach": 3, "keep": 2}, 1.5)
    assert " 25.0% " in line and "ETA  1m30s" in line and "keep:2 reach:3" in line
    bar.update(10.0, {"keep": 5}, 1.5)
    assert stream.getvalue().count("\n") == 1 and "%" in stream.getvalue()


def test_durations_read_as_minutes_and_hours():
    assert [progress.format_duration(s) for s in (4.4, 187, 3725)] == ["4s", "3m07s", "1h02m"]


def test_the_task_progress_prints_each_figure_and_quarters_of_the_frames():
    stream = io.StringIO()
    task = progress.TaskProgress(stream=stream)
    task("scene.png", 0, 1)
    for k in range(1, 121):
        task("animation.gif", k, 120)
    lines = stream.getvalue().splitlines()
    assert lines[0] == "report: scene.png"
    assert lines[-1] == "report: animation.gif  120/120" and len(lines) == 1 + 5
