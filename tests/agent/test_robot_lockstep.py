"""The robot's lockstep protocol without ROS (``encircle_agent.robot_lockstep``).

Three ``RobotLockstep`` machines on a test bus: the world core makes their inputs (the machines
only see the records a node would decode), every ``SendPacket`` reaches the others, and a fake
steady clock drives the deadlines.
"""

from dataclasses import replace

import numpy as np
import pytest
from encircle_agent.radio_layer import RadioLayer
from encircle_agent.robot_lockstep import (
    MAX_PENDING_STEPS,
    READY_PERIOD_S,
    AnnounceReady,
    BeginStep,
    Drop,
    Finish,
    Log,
    PublishOutputs,
    RobotLockstep,
    SendPacket,
    hold,
)
from encircle_lab.harness import run_harness
from encircle_msgs_py.records import TARGET_ID, Reception
from encircle_msgs_py.robot_config import robot_config
from encircle_world.world import World

from encircle_msgs_py import codecs
from tests.support.scenarios import tiny_scenario

ROUND_TIMEOUT_S = 2.0


class FakeClock:
    """A steady clock the test moves by hand."""

    def __init__(self) -> None:
        self.t_s = 100.0

    def __call__(self) -> float:
        return self.t_s




def make_lockstep(scenario, robot_id: int, now: FakeClock, drops: list | None = None, **kwargs) -> RobotLockstep:
    config = robot_config(scenario, robot_id)
    roster = frozenset(config.team.ids)
    radio = RadioLayer(robot_id, config.team.ids, lambda raw: codecs.peek_packet(raw),
                       lambda raws: codecs.decode_packets(raws, False, roster, roster | {TARGET_ID}),
                       MAX_PENDING_STEPS * 5, (drops if drops is not None else []).append)
    return RobotLockstep(config, radio, codecs.serialize_consensus_packet, cell_stage_steps=10,
                         round_timeout_s=ROUND_TIMEOUT_S, now=now, **kwargs)


class Team:
    """Robots on a bus: each one's packets reach every other robot (the radio layer filters by reception)."""

    def __init__(self, scenario, now: FakeClock, **kwargs) -> None:
        self.world = World(scenario)
        self.robots = {i: make_lockstep(scenario, i, now, **kwargs) for i in scenario.robot_ids}
        self.actions: dict[int, list] = {i: [] for i in self.robots}

    def run(self, robot_id: int, actions: list) -> list:
        """Record a robot's actions and deliver its packets to the others (and theirs, in turn)."""
        self.actions[robot_id] += actions
        for action in actions:
            if isinstance(action, SendPacket):
                for j, other in self.robots.items():
                    if j != robot_id:
                        self.run(j, other.on_packet(action.raw))
        return actions

    def inputs(self, robot_id: int):
        gps, detections, links = self.world.sense()
        return gps[robot_id], detections[robot_id], Reception.of(links, robot_id)

    def deliver(self, robot_id: int, order: str = "gdr") -> None:
        gps, dets, reception = self.inputs(robot_id)
        robot = self.robots[robot_id]
        events = {"g": lambda: robot.on_gps(gps), "d": lambda: robot.on_detections(dets),
                  "r": lambda: robot.on_reception(reception)}
        for key in order:
            self.run(robot_id, events[key]())

    def outputs(self, robot_id: int) -> list[PublishOutputs]:
        return [a for a in self.actions[robot_id] if isinstance(a, PublishOutputs)]

    def step(self) -> dict:
        """Deliver the world's step to every robot; apply the commands they published."""
        for i in self.robots:
            self.deliver(i)
        commands = {i: self.outputs(i)[-1].command for i in self.robots}
        assert all(c.step == self.world.step for c in commands.values())
        self.world.apply(commands)
        return commands


def test_three_robots_run_steps_and_command_what_the_harness_commands():
    scenario = tiny_scenario()
    team = Team(scenario, FakeClock())
    expected = run_harness(scenario, max_steps=3).commands
    for k in range(3):
        commands = team.step()
        got = np.array([[*c.linear_mps, c.angular_radps] for c in (commands[i] for i in scenario.robot_ids)])
        np.testing.assert_array_equal(got, expected[k])  # bit for bit: the protocol changes nothing
    for i, robot in team.robots.items():
        kinds = [type(a).__name__ for a in team.actions[i]]
        assert kinds.count("BeginStep") == kinds.count("PublishOutputs") == 3
        assert robot.last_step == 2 and robot.step is None and robot.joined_at == 0
        rounds = [a.rounds for a in team.outputs(i)]
        assert rounds == [3, 3, 3]


@pytest.mark.parametrize("order", ["rdg", "dgr", "grd"])
def test_a_step_begins_only_once_all_three_inputs_are_held_whatever_their_order(order):
    scenario = tiny_scenario(n_robots=1)
    now = FakeClock()
    team = Team(scenario, now)
    robot = team.robots[1]
    gps, dets, reception = team.inputs(1)
    events = {"g": lambda: robot.on_gps(gps), "d": lambda: robot.on_detections(dets),
              "r": lambda: robot.on_reception(reception)}
    assert events[order[0]]() == [] and events[order[1]]() == []
    actions = events[order[2]]()
    assert isinstance(actions[0], BeginStep) and actions[0].step == 0
    assert isinstance(actions[-1], PublishOutputs)  # alone, it runs every round at once


def test_inputs_of_the_next_step_are_held_until_this_one_is_done():
    scenario = tiny_scenario(n_robots=2)
    team = Team(scenario, FakeClock())
    team.deliver(1)  # robot 1 begins step 0 and waits for robot 2's round 0
    assert team.robots[1].step == 0 and not team.outputs(1)
    step0 = {i: team.inputs(i) for i in (1, 2)}
    team.world.apply({})  # the world moves on: step 1's inputs arrive before robot 2 even began step 0
    gps1, dets1, rec1 = team.inputs(1)
    for event in (team.robots[1].on_gps(gps1), team.robots[1].on_detections(dets1), team.robots[1].on_reception(rec1)):
        assert not [a for a in event if isinstance(a, BeginStep)]
    assert team.robots[1].step == 0
    gps, dets, rec = step0[2]
    team.run(2, team.robots[2].on_gps(gps))
    team.run(2, team.robots[2].on_detections(dets))
    team.run(2, team.robots[2].on_reception(rec))
    begun = [a.step for a in team.actions[1] if isinstance(a, BeginStep)]
    assert begun == [0, 1]  # step 0 finished, and step 1 (held) began at once
    assert [o.step for o in team.outputs(1)] == [0]


def test_stale_and_current_stamps_are_ignored():
    scenario = tiny_scenario(n_robots=1)
    team = Team(scenario, FakeClock())
    robot = team.robots[1]
    gps, dets, rec = team.inputs(1)
    team.deliver(1)
    assert robot.last_step == 0
    # Step 0's inputs again (a re-send, a duplicate): past, nothing happens.
    assert robot.on_gps(gps) == [] and robot.on_detections(dets) == [] and robot.on_reception(rec) == []
    assert robot._gps == robot._detections == robot._receptions == {}  # dropped, not held
    # A stale reception saying "not live" does not start the robot over either.
    assert robot.on_reception(replace(rec, live=False)) == []
    assert not robot.declared_failed and robot.joined_at == 0


def test_inputs_stamped_with_the_step_in_progress_are_dropped():
    scenario = tiny_scenario(n_robots=2)
    team = Team(scenario, FakeClock())
    robot = team.robots[1]
    team.deliver(1)  # step 0 in progress: robot 2 has not sent its round 0
    gps, dets, rec = team.inputs(1)
    assert robot.step == 0
    assert robot.on_gps(gps) == [] and robot.on_detections(dets) == [] and robot.on_reception(rec) == []
    assert robot._gps == robot._detections == robot._receptions == {}


def test_a_robot_late_by_steps_skips_to_the_newest_complete_step():
    scenario = tiny_scenario(n_robots=1)
    team = Team(scenario, FakeClock())
    robot = team.robots[1]
    held = []
    for _ in range(3):
        held.append(team.inputs(1))
        team.world.apply({})
    for gps, dets, _ in held:
        assert robot.on_gps(gps) == [] and robot.on_detections(dets) == []
    actions = []
    for _, _, rec in reversed(held):
        actions += robot.on_reception(rec)
    # The newest complete step begins; the older ones are dropped, and their late receptions ignored.
    assert [a.step for a in actions if isinstance(a, BeginStep)] == [2]
    assert robot.last_step == 2


def test_far_future_stamps_are_bounded_and_never_push_out_the_next_step():
    buffer: dict[int, str] = {}
    hold(buffer, 1, "next")
    for k in range(1000, 1000 + 3 * MAX_PENDING_STEPS):
        hold(buffer, k, "far")
    assert len(buffer) == MAX_PENDING_STEPS and buffer[1] == "next"
    assert max(buffer) == 1000 + MAX_PENDING_STEPS - 2  # the farthest went first

    scenario = tiny_scenario(n_robots=1)
    team = Team(scenario, FakeClock())
    robot = team.robots[1]
    gps, dets, rec = team.inputs(1)
    for k in range(500, 500 + 3 * MAX_PENDING_STEPS):  # a flood of far-future fixes
        assert robot.on_gps(replace(gps, step=k)) == []
    robot.on_gps(gps)
    robot.on_detections(dets)
    assert any(isinstance(a, BeginStep) and a.step == 0 for a in robot.on_reception(rec))


def test_a_missing_packet_is_resent_once_then_the_robot_goes_on_without_its_sender():
    scenario = tiny_scenario(n_robots=2)
    now = FakeClock()
    team = Team(scenario, now)
    robot = team.robots[1]
    team.deliver(1)  # robot 2 never gets its inputs: it sends nothing
    [first] = [a for a in team.actions[1] if isinstance(a, SendPacket)]
    assert robot.step == 0 and robot.agent.consensus_round == 0
    now.t_s += ROUND_TIMEOUT_S / 2
    assert robot.on_tick(lambda: True) == []  # not yet
    now.t_s += ROUND_TIMEOUT_S
    assert robot.on_tick(lambda: True) == [SendPacket(first.raw, resend=True)]  # the same packet, once
    now.t_s += ROUND_TIMEOUT_S / 2
    assert robot.on_tick(lambda: True) == []
    now.t_s += ROUND_TIMEOUT_S
    actions = robot.on_tick(lambda: True)
    assert isinstance(actions[0], Log) and actions[0].level == "warning" and "no packet from [2]" in actions[0].message
    assert robot.gave_up[2] == 1
    assert isinstance(actions[-1], PublishOutputs) and actions[-1].step == 0  # every later round: without robot 2
    # The next step's give-up, within the warning period of the first, is not logged again.
    team.world.apply({})
    team.deliver(1)
    now.t_s += 1.05 * ROUND_TIMEOUT_S
    assert robot.on_tick(lambda: True)[0].resend
    now.t_s += 1.05 * ROUND_TIMEOUT_S
    again = robot.on_tick(lambda: True)
    assert robot.gave_up[2] == 2 and not [a for a in again if isinstance(a, Log)]
    assert isinstance(again[-1], PublishOutputs) and again[-1].step == 1


def test_a_heard_senders_resend_of_an_earlier_round_restarts_the_timeout():
    scenario = tiny_scenario(n_robots=2)
    now = FakeClock()
    team = Team(scenario, now)
    one, two = team.robots[1], team.robots[2]
    (gps1, dets1, rec1), (gps2, dets2, rec2) = team.inputs(1), team.inputs(2)
    one.on_gps(gps1), one.on_detections(dets1), one.on_reception(rec1)
    two.on_gps(gps2), two.on_detections(dets2)
    [round0] = [a for a in two.on_reception(rec2) if isinstance(a, SendPacket)]
    [round1] = [a for a in one.on_packet(round0.raw) if isinstance(a, SendPacket)]  # robot 1 moves to round 1
    assert one.agent.consensus_round == 1  # and waits for robot 2's round 1, which never comes
    now.t_s += 1.5 * ROUND_TIMEOUT_S
    assert one.on_tick(lambda: True) == [SendPacket(round1.raw, resend=True)]
    now.t_s += 0.9 * ROUND_TIMEOUT_S
    assert one.on_packet(round0.raw) == []  # robot 2 re-sends round 0: alive, held up by its own senders
    now.t_s += 0.9 * ROUND_TIMEOUT_S
    assert one.on_tick(lambda: True) == []  # the timeout began anew: no give-up
    now.t_s += 0.2 * ROUND_TIMEOUT_S
    assert one.on_tick(lambda: True) == [SendPacket(round1.raw, resend=True)]  # a first timeout again
    assert not one.gave_up


def test_declared_failed_the_robot_starts_over_announces_and_rejoins_standing_still():
    scenario = tiny_scenario(n_robots=1)
    now = FakeClock()
    team = Team(scenario, now)
    robot = team.robots[1]
    first_agent = robot.agent
    team.deliver(1)
    assert robot.on_tick(lambda: True) == []  # in the run: no announcements
    team.world.apply({})
    gps, dets, rec = team.inputs(1)
    actions = robot.on_reception(replace(rec, live=False))
    assert [a.level for a in actions if isinstance(a, Log)] == ["error"]
    assert robot.declared_failed and robot.times_declared_failed == 1
    assert robot.joined_at is None and robot.joining and robot.step is None and robot.agent is not first_agent
    assert robot.on_tick(lambda: False) == []  # announces only once matched
    assert robot.on_tick(lambda: True) == [AnnounceReady(first=True)]
    now.t_s += READY_PERIOD_S / 2
    assert robot.on_tick(lambda: True) == []
    now.t_s += READY_PERIOD_S
    assert robot.on_tick(lambda: True) == [AnnounceReady(first=False)]
    # The world takes it back from a later step: it joins from the prior and holds still.
    for _ in range(2):
        team.world.apply({})
    for hold_step in range(3):
        team.deliver(1)
        assert robot.joined_at == 3
        out = team.outputs(1)[-1]
        assert out.step == 3 + hold_step and not np.any(out.command.linear_mps) and out.command.angular_radps == 0
        team.world.apply({})
    assert robot.on_tick(lambda: True) == []  # back in the run: no more announcements


def test_a_new_process_that_finds_itself_failed_asks_to_rejoin_once():
    scenario = tiny_scenario(n_robots=1)
    now = FakeClock()
    robot = make_lockstep(scenario, 1, now)
    world = World(scenario)
    for _ in range(4):
        world.apply({})
    _, _, links = world.sense()
    rec = Reception.of(links, 1)
    actions = robot.on_reception(replace(rec, live=False))
    assert len(actions) == 1 and actions[0].level == "warning" and robot.joining
    assert robot.on_reception(replace(rec, step=rec.step + 1, live=False)) == []  # said once
    assert not robot.declared_failed


def test_shutdown_orders_before_the_run_or_for_a_past_step_are_dropped():
    scenario = tiny_scenario(n_robots=1)
    now = FakeClock()
    team = Team(scenario, now)
    robot = team.robots[1]
    [drop] = robot.on_shutdown(7)  # latched by an earlier run's world
    assert isinstance(drop, Drop) and "before this run began" in drop.reason
    team.deliver(1)
    [stale] = robot.on_shutdown(0)
    assert isinstance(stale, Drop) and "not after this robot's step 0" in stale.reason
    assert not robot.finished
    actions = robot.on_shutdown(1)
    assert actions[-1] == Finish(0) and robot.finished and robot.exit_code == 0
    assert robot.on_shutdown(1) == [] and robot.on_tick(lambda: True) == []


def test_a_silent_world_ends_the_robot_with_status_1():
    scenario = tiny_scenario(n_robots=1)
    now = FakeClock()
    robot = make_lockstep(scenario, 1, now, world_timeout_s=30.0)
    now.t_s += 45.0
    assert not [a for a in robot.on_tick(lambda: False) if isinstance(a, Finish)]  # twice as long before any input
    now.t_s += 20.0
    actions = robot.on_tick(lambda: False)
    assert actions[-1] == Finish(1) and robot.exit_code == 1 and "no input from the world for 60 s" in actions[0].message
    other = make_lockstep(scenario, 1, now, world_timeout_s=30.0)
    world = World(scenario)
    gps = world.sense()[0][1]
    other.on_gps(gps)
    now.t_s += 31.0
    assert other.on_tick(lambda: False)[-1] == Finish(1)
