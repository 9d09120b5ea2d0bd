"""The world's lockstep protocol without ROS (``encircle_world.world_lockstep``).

A ``WorldLockstep`` over the world core of a three-robot scenario, fed the events a world node
would hand it (ready announcements, decoded commands, timer ticks) on a fake steady clock.
"""

import numpy as np
import pytest
from encircle_msgs_py.records import Command
from encircle_world.world import World
from encircle_world.world_lockstep import (
    APPLIED,
    DONE,
    EXIT_START_TIMEOUT,
    FINISH_LINGER_S,
    FINISHING,
    RUNNING,
    AcceptCommand,
    DeclaredFailed,
    Drop,
    EndRun,
    Finish,
    Log,
    PublishInputs,
    Rejoined,
    ResendInputs,
    StartRealtime,
    StepApplied,
    WorldLockstep,
    WriteOutputs,
)

from tests.support.scenarios import tiny_scenario

TIMEOUT_S = 10.0


class FakeClock:
    """A steady clock the test moves by hand."""

    def __init__(self) -> None:
        self.t_s = 100.0

    def __call__(self) -> float:
        return self.t_s


def matched() -> list[str]:
    return []


def heard(robot_id: int, step: int) -> bool:
    return True


def command(robot_id: int, step: int, vx: float = 0.1) -> Command:
    return Command(robot_id, step, 0.1 * step, np.array([vx, 0.0]), 0.0)


def started(realtime: bool = False, now: FakeClock | None = None) -> WorldLockstep:
    """Return a lockstep whose three robots announced ready and whose run began (step 0's inputs out)."""
    lockstep = WorldLockstep(World(tiny_scenario()),
                             command_timeout_s=TIMEOUT_S, realtime=realtime, now=now or FakeClock())
    for i in lockstep.ids:
        lockstep.on_ready(i, incarnation=1000 + i)
    actions = lockstep.on_tick(matched, heard)
    assert [type(a) for a in actions if not isinstance(a, Log)] == [PublishInputs] + ([StartRealtime] if realtime else [])
    return lockstep


def step_with(lockstep: WorldLockstep, commands: dict[int, Command]) -> list:
    """Hand in commands; carry out ``StepApplied`` as the node would (``next_step``)."""
    actions = []
    for i, c in commands.items():
        actions += lockstep.on_command(i, c)
    if actions and isinstance(actions[-1], StepApplied):
        actions += lockstep.next_step()
    return actions


def test_the_run_starts_once_every_robot_is_ready_and_matched():
    now = FakeClock()
    lockstep = WorldLockstep(World(tiny_scenario()), now=now)
    assert lockstep.on_ready(1, 5) == [Log("info", "robot 1 ready (1/3)")]
    assert lockstep.on_ready(1, 5) == []  # said once
    assert lockstep.on_tick(lambda: ["robot 2 not ready"], heard) == []
    lockstep.on_ready(2, 6), lockstep.on_ready(3, 7)
    assert lockstep.on_tick(lambda: ["/robot_2/gps has no subscriber"], heard) == []
    actions = lockstep.on_tick(matched, heard)
    [inputs] = [a for a in actions if isinstance(a, PublishInputs)]
    assert inputs.step == 0 and sorted(inputs.gps) == sorted(inputs.detections) == [1, 2, 3]
    assert lockstep.state == RUNNING


def test_a_run_that_never_starts_ends_with_status_3():
    now = FakeClock()
    lockstep = WorldLockstep(World(tiny_scenario()),
                             start_timeout_s=60.0, now=now)
    now.t_s += 59.0
    assert lockstep.on_tick(lambda: ["robot 1 not ready"], heard) == []
    now.t_s += 2.0
    actions = lockstep.on_tick(lambda: ["robot 1 not ready"], heard)
    assert "robot 1 not ready" in actions[0].message and actions[-1] == Finish(EXIT_START_TIMEOUT)
    assert lockstep.finished and lockstep.exit_code == EXIT_START_TIMEOUT and lockstep.state == DONE


def test_a_step_is_applied_once_every_live_robots_command_is_in_whatever_their_order():
    lockstep = started()
    world = lockstep.world
    assert lockstep.on_command(3, command(3, 0)) == [AcceptCommand(3, 0)]
    assert lockstep.on_command(1, command(1, 0)) == [AcceptCommand(1, 0)]
    assert world.step == 0
    actions = lockstep.on_command(2, command(2, 0, vx=0.2))
    assert actions[0] == AcceptCommand(2, 0) and isinstance(actions[1], StepApplied)
    assert sorted(actions[1].commands) == [1, 2, 3] and world.step == 1 and lockstep.state == APPLIED
    [inputs] = lockstep.next_step()
    assert isinstance(inputs, PublishInputs) and inputs.step == 1 and lockstep.state == RUNNING
    assert lockstep.commands == {}


def test_commands_for_another_step_are_dropped_with_a_reason():
    lockstep = started()
    step_with(lockstep, {i: command(i, 0) for i in (1, 2, 3)})
    [stale] = lockstep.on_command(1, command(1, 0))
    assert isinstance(stale, Drop) and stale.reason == "a command for step 0 during step 1"
    [future] = lockstep.on_command(1, command(1, 2))
    assert isinstance(future, Drop) and future.what == "cmd_vel of robot 1"
    assert lockstep.commands == {}


def test_a_silent_robot_is_declared_failed_at_the_deadline_and_the_others_go_on():
    now = FakeClock()
    lockstep = started(now=now)
    lockstep.on_command(1, command(1, 0)), lockstep.on_command(2, command(2, 0))
    now.t_s += TIMEOUT_S - 0.5
    assert lockstep.on_tick(matched, heard) == []
    now.t_s += 1.0
    actions = lockstep.on_tick(matched, heard)
    assert actions[0] == DeclaredFailed(3, f"sent no command for step 0 within {TIMEOUT_S:.1f} s")
    assert isinstance(actions[1], StepApplied) and sorted(actions[1].commands) == [1, 2]
    assert 3 not in lockstep.world.live_ids
    [inputs] = lockstep.next_step()
    assert sorted(inputs.gps) == [1, 2]  # a failed robot gets no readings
    assert lockstep.on_command(3, command(3, 1)) == []  # nor is its command taken
    # The others alone make a step now.
    assert isinstance(step_with(lockstep, {1: command(1, 1), 2: command(2, 1)})[-1], PublishInputs)


def test_a_failed_robot_that_announces_again_is_taken_back_from_the_next_step():
    now = FakeClock()
    lockstep = started(now=now)
    lockstep.on_command(1, command(1, 0)), lockstep.on_command(2, command(2, 0))
    now.t_s += TIMEOUT_S + 1
    lockstep.on_tick(matched, heard)
    lockstep.next_step()  # step 1: robot 3 failed
    [ask] = lockstep.on_ready(3, incarnation=2003)
    assert ask.level == "warning" and "was declared failed" in ask.message and 3 in lockstep.rejoining
    assert lockstep.on_ready(3, incarnation=2003) == []  # asked already
    assert lockstep.on_command(3, command(3, 1)) == []  # failed: its command is not taken
    actions = step_with(lockstep, {1: command(1, 1), 2: command(2, 1)})
    assert sorted(actions[2].commands) == [1, 2]
    assert actions[3] == Rejoined(3, 2) and isinstance(actions[4], PublishInputs)
    assert sorted(actions[4].gps) == [1, 2, 3] and 3 in lockstep.world.live_ids
    # Still announcing (its subscriptions may have matched after the inputs went out): re-send them.
    assert lockstep.on_ready(3, incarnation=2003) == [ResendInputs(3)]
    lockstep.on_command(3, command(3, 2))
    assert lockstep.on_ready(3, incarnation=2003) == []  # its command came: no more re-sends
    assert isinstance(step_with(lockstep, {1: command(1, 2), 2: command(2, 2)})[-1], PublishInputs)
    assert lockstep.world.step == 3


def test_a_live_robot_restarted_within_the_timeout_rejoins_and_is_not_waited_for():
    lockstep = started()
    lockstep.on_command(1, command(1, 0)), lockstep.on_command(2, command(2, 0))
    actions = lockstep.on_ready(3, incarnation=9999)  # a new process: a new incarnation
    assert "restarted within the timeout" in actions[0].message
    assert isinstance(actions[-1], StepApplied)  # everyone else's command was in: the step goes on at once
    assert sorted(actions[-1].commands) == [1, 2]
    assert lockstep.next_step()[0] == Rejoined(3, 1)
    assert lockstep.on_ready(3, incarnation=9999) == [ResendInputs(3)]  # same incarnation: only a re-send


def test_a_rejoining_robots_command_is_counted_apart_and_not_applied():
    lockstep = started()
    lockstep.on_ready(3, incarnation=9999)  # restarted before anyone's command of step 0
    # It ran the inputs it was re-sent: not a bad message, not applied; it is taken back next step.
    [ignored] = lockstep.on_command(3, command(3, 0))
    assert ignored.level == "debug" and lockstep.rejoin_commands_ignored[3] == 1 and 3 not in lockstep.commands
    actions = step_with(lockstep, {1: command(1, 0), 2: command(2, 0)})
    [applied] = [a for a in actions if isinstance(a, StepApplied)]
    assert sorted(applied.commands) == [1, 2] and Rejoined(3, 1) in actions
    assert lockstep.on_command(3, command(3, 1)) == [AcceptCommand(3, 1)]  # taken back


def test_the_run_ends_when_the_world_is_done_and_the_last_outputs_are_in_or_the_linger_passed():
    now = FakeClock()
    lockstep = started(now=now)
    while not lockstep.world.done:
        k = lockstep.world.step
        actions = step_with(lockstep, {i: command(i, k) for i in (1, 2, 3)})
    assert actions[-1] == EndRun() and lockstep.state == FINISHING
    outputs_in = {1, 2}
    assert lockstep.on_tick(matched, lambda i, k: i in outputs_in) == []  # robot 3's last outputs: not yet
    outputs_in.add(3)
    assert lockstep.on_tick(matched, lambda i, k: i in outputs_in) == [WriteOutputs(), Finish(0)]
    assert lockstep.finished and lockstep.state == DONE
    assert lockstep.on_command(1, command(1, lockstep.world.step)) == []  # over: nothing is taken

    other = started(now=now)
    while not other.world.done:
        k = other.world.step
        step_with(other, {i: command(i, k) for i in (1, 2, 3)})
    assert other.on_tick(matched, lambda i, k: False) == []
    now.t_s += FINISH_LINGER_S + 0.1
    assert other.on_tick(matched, lambda i, k: False)[0] == WriteOutputs()


def test_stop_ends_the_run_at_once_with_status_1():
    lockstep = started()
    lockstep.on_command(1, command(1, 0)), lockstep.on_command(2, command(2, 0))
    assert isinstance(lockstep.on_command(3, command(3, 0))[-1], StepApplied)
    assert lockstep.stop(exit_code=1) == [Finish(1)]
    assert lockstep.finished and lockstep.exit_code == 1 and lockstep.state == DONE
    assert lockstep.on_tick(matched, heard) == []


def test_real_time_steps_on_the_clock_with_the_last_commands_and_fails_a_silent_robot():
    now = FakeClock()
    lockstep = started(realtime=True, now=now)
    assert lockstep.on_command(1, command(1, 0)) == [AcceptCommand(1, 0)]  # held, not applied yet
    assert lockstep.world.step == 0
    actions = lockstep.on_realtime_tick()
    assert isinstance(actions[0], StepApplied) and sorted(actions[0].commands) == [1]
    lockstep.next_step()
    assert lockstep.on_command(1, command(1, 0))[0] == AcceptCommand(1, 0)  # late but not future: kept
    [future] = lockstep.on_command(2, command(2, 5))
    assert isinstance(future, Drop)
    now.t_s += TIMEOUT_S + 1
    lockstep.on_command(1, command(1, 1))
    actions = lockstep.on_realtime_tick()
    assert [a.robot_id for a in actions if isinstance(a, DeclaredFailed)] == [2, 3]
    assert lockstep.world.live_ids == frozenset({1})


@pytest.mark.parametrize("state", ["waiting", "finishing"])
def test_commands_outside_a_running_step_are_ignored(state):
    lockstep = started()
    lockstep.state = state
    assert lockstep.on_command(1, command(1, 0)) == []
    assert lockstep.commands == {}
