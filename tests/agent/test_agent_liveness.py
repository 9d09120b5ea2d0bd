"""A robot learns that a teammate is gone only by no longer hearing or seeing it (docs/radio.md)."""

from __future__ import annotations

import pytest
from encircle_lab.harness import HarnessObserver, run_harness
from encircle_msgs_py.scenario.loader import load_scenario_data

TIMEOUT = 5
FAIL_AT = 10


def line_scenario(method: str):
    """Robots 1 – 2 – 3 on a line 9 m apart (R_c 12 m: 1 and 3 do not hear each other), robot 4 out of reach.

    Slow robots and a far, slow target: the geometry barely changes over the test's steps.
    """
    robot = {"dynamics": "linear", "max_speed_mps": 0.2, "camera_range_m": 5.0, "comm_range_m": 12.0}
    return load_scenario_data({
        "name": "line", "seed": 3, "dt_s": 0.1, "end": {"kind": "duration", "duration_s": 2.0},
        "robots": [{"id": 1, "position_m": [0.0, 0.0], **robot}, {"id": 2, "position_m": [9.0, 0.0], **robot},
                   {"id": 3, "position_m": [18.0, 0.0], **robot}, {"id": 4, "position_m": [0.0, 40.0], **robot}],
        "target": {"speed_mps": 0.1, "path": {"kind": "waypoints", "waypoints_m": [[-40.0, -40.0], [-41.0, -40.0]]}},
        "consensus": {"method": method, "rounds": 10, "warmup_rounds": 0},
        "planner": {"teammate_timeout_steps": TIMEOUT},
    })


class _Alive(HarnessObserver):
    def __init__(self, robot_id: int) -> None:
        self.robot_id, self.alive = robot_id, []

    def start(self, world, agents) -> None:
        self.agent = agents[self.robot_id]

    def step_done(self, world, reports, commands) -> None:
        self.alive.append(set(self.agent.teammates_alive))


@pytest.mark.parametrize("method", ["mdw", "flooding"])
def test_a_failed_teammate_out_of_range_drops_out_of_spacing_only_after_the_timeout(method):
    scenario = line_scenario(method)
    probe = _Alive(1)
    run_harness(scenario, observer=probe, failures={3: FAIL_AT})
    for step, alive in enumerate(probe.alive):
        # Robot 3 is heard through robot 2 (relayed) until it fails at FAIL_AT; robot 1 is not
        # told of the failure, so 3 counts until its last news is older than the timeout.
        assert (3 in alive) == (step - (FAIL_AT - 1) <= TIMEOUT), (step, alive)
        assert 2 in alive
        # Robot 4 was never heard: it counts only while the start is within the timeout.
        assert (4 in alive) == (step <= TIMEOUT), (step, alive)
    assert 1 not in probe.alive[0]


def test_a_teammate_heard_directly_counts_from_its_own_packets():
    probe = _Alive(3)
    run_harness(line_scenario("mdw"), observer=probe, max_steps=FAIL_AT + TIMEOUT + 3)
    assert all({1, 2} <= alive and 4 not in alive for alive in probe.alive[TIMEOUT + 1:])
