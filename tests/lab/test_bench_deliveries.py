"""``encircle bench`` counts what the subscriptions are handed per robot-step, by kind (no timing asserted)."""

from __future__ import annotations

import pytest

from encircle_lab import bench


def test_deliveries_per_robot_step_average_the_robots_rows_and_the_worlds_marks():
    rows = [{"step": 0, "deliveries": {"inputs": 9, "packets": 90}},  # step 0 (warm-up) is left out
            {"step": 1, "deliveries": {"inputs": 3, "packets": 8, "own_echo": 4}},
            {"step": 2, "deliveries": {"inputs": 3, "packets": 6, "own_echo": 3}}]
    marks = [{}, {"commands": 2, "watch": 10}, {"commands": 4, "watch": 20}, {"commands": 6, "watch": 30}]
    d = bench.deliveries_per_robot_step(rows, {"step_deliveries": marks, "clock_subscribers": 0}, robots=2)
    assert tuple(d) == bench.DELIVERY_KINDS
    assert d["inputs"] == 3 and d["packets"] == 7 and d["own_echo"] == 3.5 and d["clock"] == 0
    assert d["commands"] == pytest.approx(1.0) and d["watch"] == pytest.approx(5.0)


@pytest.mark.slow
@pytest.mark.ros
def test_a_tiny_ros_bench_counts_plausible_deliveries(tmp_path):
    pytest.importorskip("rclpy")
    case = bench.run_ros_case(3, "flooding", 4, "ros_procs", tmp_path, step_budget_s=20.0)
    assert case["finished"], case
    d = case["deliveries"]
    assert d["inputs"] == 3  # GPS, detections, reception: one each per step
    assert d["clock"] == 0  # no node reads the ROS clock: nobody subscribes to /clock
    assert d["packets"] >= 2  # each hears its two peers at least once a step
    assert d["own_echo"] >= 1  # the shared topic hands a robot its own packets back
    assert d["commands"] == pytest.approx(1.0)  # one cmd_vel per robot-step at the world
    assert d["watch"] >= 5  # estimate, target estimate, goal, cell, mode (+ cell stages when due)
    print(bench.format_deliveries([case]))
