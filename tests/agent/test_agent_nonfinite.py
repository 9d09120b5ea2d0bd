"""A NaN or inf anywhere in an estimate never reaches a command: the robot stops and says why.

Each test runs the in-process harness on a small scenario and corrupts one robot mid-run (its
EKF state or covariance, its consensus output, a neighbour's packet, a detection, a GPS fix),
then checks every command of every robot is finite, the corrupted robot's is zero while its
estimate is non-finite, and its report says ``stopped`` with the reason.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from encircle_agent.agent import Agent
from encircle_agent.consensus import Fused
from encircle_lab.harness import HarnessObserver, run_harness
from encircle_msgs_py.records import Detection, Detections, GpsFix
from encircle_msgs_py.scenario import load_scenario
from encircle_msgs_py.scenario.loader import with_robot_count

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")  # sin(inf), inf - inf: on purpose

CORRUPT_AT = 3  # the step whose estimate is corrupted
STEPS = 8
BAD = [math.nan, math.inf, -math.inf]


UNICYCLE, LINEAR = 3, 1  # robots 1 and 2 of the default scenario are linear, robot 3 a unicycle


def scenario():
    s = load_scenario("default", overrides={"consensus": {"rounds": 3, "warmup_rounds": 0},
                                            "end": {"kind": "duration", "duration_s": STEPS * 0.1}})
    s = with_robot_count(s, 3)
    assert s.robot(UNICYCLE).dynamics == "unicycle" and s.robot(LINEAR).dynamics == "linear"
    return s


class Corrupt(HarnessObserver):
    """Apply ``corrupt(agent)`` to one robot after its ``begin_step`` of step ``CORRUPT_AT``."""

    def __init__(self, corrupt, robot: int = UNICYCLE) -> None:
        self.corrupt = corrupt
        self.robot = robot

    def consensus_started(self, world, agents) -> None:
        if world.step == CORRUPT_AT:
            self.corrupt(agents[self.robot])


def run(corrupt, robot: int = UNICYCLE):
    result = run_harness(scenario(), keep_reports=True, observer=Corrupt(corrupt, robot))
    assert len(result.reports) == STEPS
    return result


def assert_safe(result, robot: int = UNICYCLE, stopped_from: int = CORRUPT_AT, words: str = "non-finite"):
    """Every command finite; robot ``robot`` stopped (zero command, mode, reason) from ``stopped_from``."""
    assert np.all(np.isfinite(result.commands)), "a non-finite number reached a command"
    k = result.robot_ids.index(robot)
    for step in range(stopped_from, STEPS):
        report = result.reports[step][robot]
        if np.all(np.isfinite(report.estimate.position_m)) and np.all(np.isfinite(report.estimate.covariance)) \
                and np.all(np.isfinite(report.target.position_m)):
            continue  # recovered
        assert np.all(result.commands[step, k] == 0.0), (step, result.commands[step, k])
        assert report.mode == "stopped", (step, report.mode)
        assert words in report.reason, report.reason
    # The others never moved on a non-finite number either, and the world stayed finite.
    assert np.all(np.isfinite(result.positions_m))


def assert_restarted(result, robot: int = UNICYCLE) -> None:
    """The robot stopped at the corrupted step and the next, then went on from the GPS fix."""
    reports = [r[robot] for r in result.reports]
    assert reports[CORRUPT_AT].mode == "stopped" and "non-finite estimate" in reports[CORRUPT_AT].reason
    assert reports[CORRUPT_AT + 1].mode == "stopped" and "restarted from the GPS fix" in reports[CORRUPT_AT + 1].reason
    for r in reports[CORRUPT_AT + 2:]:
        assert r.mode != "stopped" and np.all(np.isfinite(r.estimate.position_m)), (r.mode, r.reason)


def _set_state(index: int, value: float):
    def corrupt(agent: Agent) -> None:
        agent.estimator._ekf.x[index, 0] = value
    return corrupt


def _set_covariance(i: int, j: int, value: float):
    def corrupt(agent: Agent) -> None:
        agent.estimator._ekf.P[i, j] = value
    return corrupt


@pytest.mark.parametrize("value", BAD)
@pytest.mark.parametrize("index", [0, 1, 2], ids=["x", "y", "heading"])
def test_a_non_finite_ekf_state_stops_the_robot(index, value):
    result = run(_set_state(index, value))
    assert_safe(result)
    assert_restarted(result)


@pytest.mark.parametrize("value", BAD)
@pytest.mark.parametrize("entry", [(0, 0), (0, 1), (2, 2)])
def test_a_non_finite_ekf_covariance_stops_the_robot(entry, value):
    result = run(_set_covariance(*entry, value))
    assert_safe(result)
    assert_restarted(result)


@pytest.mark.parametrize("value", BAD)
def test_a_linear_robot_with_a_non_finite_state_stops(value):
    result = run(_set_state(0, value), LINEAR)
    assert_safe(result, LINEAR)
    assert_restarted(result, LINEAR)


@pytest.mark.parametrize("value", BAD)
@pytest.mark.parametrize("what", ["target_position", "target_covariance", "robot_position"])
def test_a_non_finite_consensus_estimate_stops_the_robot(what, value):
    def corrupt(agent: Agent) -> None:
        consensus = agent._consensus
        result = consensus.result

        def poisoned() -> Fused:
            fused = result()
            positions, covariances = fused.positions.copy(), fused.covariances.copy()
            if what == "target_position":
                positions[-1, 0] = value
            elif what == "target_covariance":
                covariances[-1, 0, 1] = covariances[-1, 1, 0] = value
            else:
                positions[fused.index(2), 1] = value
            return dataclasses.replace(fused, positions=positions, covariances=covariances)

        consensus.result = poisoned
    result = run(corrupt)
    assert_safe(result)
    if what != "robot_position":
        assert result.reports[CORRUPT_AT][UNICYCLE].mode == "stopped"


@pytest.mark.parametrize("value", BAD)
def test_a_non_finite_neighbour_packet_never_reaches_a_command(value):
    def corrupt(agent: Agent) -> None:
        consensus = agent._consensus
        absorb = consensus.absorb

        def poisoned(packets):
            packets = {s: dataclasses.replace(p, information_vector=np.full_like(p.information_vector, value))
                       for s, p in packets.items()}
            return absorb(packets)

        consensus.absorb = poisoned
    result = run(corrupt)
    assert_safe(result)


@pytest.mark.parametrize("value", BAD)
def test_a_non_finite_detection_never_reaches_a_command(value):
    # Corrupt what robot 1 is handed at step CORRUPT_AT: a detection and a GPS fix (the ROS
    # codecs reject such messages; the core must also hold when handed them directly).
    original = Agent.begin_step

    def begin_step(self, step, stamp_s, gps, detections):
        if self.robot_id == UNICYCLE and step == CORRUPT_AT:
            bad = Detection("target", 0, np.array([value, 1.0]), np.eye(2), "body")
            items = tuple(d for d in detections.items if d.kind != "target") + (bad,)
            detections = Detections(UNICYCLE, step, stamp_s, items, detections.stretches, detections.frame)
        return original(self, step, stamp_s, gps, detections)

    Agent.begin_step = begin_step
    try:
        result = run_harness(scenario(), keep_reports=True)
    finally:
        Agent.begin_step = original
    assert_safe(result)


@pytest.mark.parametrize("value", BAD)
def test_a_non_finite_gps_fix_never_reaches_a_command(value):
    original = Agent.begin_step

    def begin_step(self, step, stamp_s, gps, detections):
        if self.robot_id == UNICYCLE and step == CORRUPT_AT and gps is not None:
            gps = GpsFix(UNICYCLE, step, stamp_s, np.array([value, 0.0]), gps.covariance_m2)
        return original(self, step, stamp_s, gps, detections)

    Agent.begin_step = begin_step
    try:
        result = run_harness(scenario(), keep_reports=True)
    finally:
        Agent.begin_step = original
    assert_safe(result)  # the fix is ignored: the EKF only predicts this step
    assert np.all(np.isfinite(result.estimates_m))
