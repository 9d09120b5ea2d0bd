"""The world's side of the lockstep protocol, as a pure state machine (no ROS).

``WorldLockstep`` is what the world node runs (docs/architecture.md, "One time step k"). It is
driven by events (a ready announcement, a decoded command, the timer's tick, so deadlines may
have passed) and answers each with the actions the node carries out (publish step k's inputs,
re-send them to robot j, record a command, the step was applied, robot j declared failed or
taken back, the run ended, write the run folder). After ``StepApplied`` the node publishes the
step's results and puts them on disk, then calls ``next_step`` (or ``stop`` when the disk
failed). When ``next_step`` simply starts the next step (its only action is ``PublishInputs``),
the node carries that out first: the robots compute step k + 1 while the world decodes and
records step k's outputs, publishes its watch topics and flushes the recording (none of which
changes what step k + 1's inputs hold). Otherwise (the run ends, a robot rejoins) everything of
step k comes first. Deadlines use ``now()`` (the node: ``time.monotonic``).

1. Start-up: wait (``start_timeout_s``) until every robot announced ready on
   ``/robots/ready`` and the world's own per-robot topics are matched.
2. Step k: hand out ``/clock`` = t_k, each live robot's gps and detections, each robot's
   reception (whom it hears; ``live`` false for a failed one), the link table (for watchers
   and the recording: robots do not read it) and ``/world/step``, all stamped t_k; collect every live robot's ``cmd_vel`` stamped t_k. A
   robot silent for ``command_timeout_s`` (from the publication of step k) is declared failed:
   it stops and stays a body. Then ``World.apply``, publish ``/world/truth``,
   ``/world/markers`` and ``/world/metrics`` (stamped t_{k+1}) and go on with step k+1.
   With ``realtime`` the world ticks every dt on the wall clock instead, and a late robot
   keeps its last command.
   Rejoin: every robot process stamps its ready announcements with its own start time (its
   incarnation). A ready from a failed robot, or from a live one with a new incarnation (a
   process restarted before the timeout), asks to rejoin: the world stops waiting for that
   robot's command of the current step, makes it live again from the next step (it is given
   that step's readings and links like everyone), and re-sends it the step's inputs while it
   keeps announcing (its first inputs may have gone out before its subscriptions matched).
3. End: publish the summary (``/world/summary``, latched) and the shutdown order
   (``/robots/shutdown``, latched), then write ``metrics.json`` and ``trajectories.npz`` to
   the run folder ``out``. Interrupted (Ctrl-C, SIGTERM), it writes them too, with
   ``"interrupted": true``.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from encircle_msgs_py.lockstep_actions import Drop, Finish, Log
from encircle_msgs_py.records import Command, Detections, GpsFix, LinkTable

from .world import World

COMMAND_TIMEOUT_S = 10.0
START_TIMEOUT_S = 60.0
FINISH_LINGER_S = 2.0  # how long the world waits for the last step's watch messages
EXIT_START_TIMEOUT = 3

WAITING, RUNNING, APPLIED, FINISHING, DONE = "waiting", "running", "applied", "finishing", "done"


# -- the actions the node carries out ----------------------------------------------------------------

@dataclass(frozen=True)
class PublishInputs:
    """Publish step ``step``'s clock, each live robot's gps and detections, every reception and the links."""

    step: int
    gps: Mapping[int, GpsFix]
    detections: Mapping[int, Detections]
    links: LinkTable


@dataclass(frozen=True)
class ResendInputs:
    """Re-send robot ``robot_id`` the inputs of the step in progress (it may have missed them)."""

    robot_id: int


@dataclass(frozen=True)
class AcceptCommand:
    """Robot ``robot_id``'s command of ``step`` will be applied: record it."""

    robot_id: int
    step: int


@dataclass(frozen=True)
class StepApplied:
    """The world integrated a step with ``commands``: publish and keep it, then call ``next_step``."""

    commands: Mapping[int, Command]


@dataclass(frozen=True)
class DeclaredFailed:
    """Robot ``robot_id`` was declared failed (``why``): it stops and stays a body."""

    robot_id: int
    why: str


@dataclass(frozen=True)
class Rejoined:
    """Robot ``robot_id`` is live again from step ``step``."""

    robot_id: int
    step: int


@dataclass(frozen=True)
class StartRealtime:
    """The run started in real time: tick ``on_realtime_tick`` every dt."""


@dataclass(frozen=True)
class EndRun:
    """The world is done: publish the summary and the shutdown order."""


@dataclass(frozen=True)
class WriteOutputs:
    """The last step's outputs are in (or the linger passed): write the run folder."""


Action = (PublishInputs | ResendInputs | AcceptCommand | StepApplied | DeclaredFailed | Rejoined | StartRealtime
          | EndRun | WriteOutputs | Log | Drop | Finish)


class WorldLockstep:
    """The world's step state machine over the ``World`` core (module docstring)."""

    def __init__(self, world: World, *, command_timeout_s: float = COMMAND_TIMEOUT_S,
                 start_timeout_s: float = START_TIMEOUT_S, realtime: bool = False,
                 now: Callable[[], float] = time.monotonic) -> None:
        self.world = world
        self.ids = world.robot_ids
        self.command_timeout_s = float(command_timeout_s)
        self.start_timeout_s = float(start_timeout_s)
        self.realtime = bool(realtime)
        self._now = now
        self.state = WAITING
        self.ready: set[int] = set()
        self.incarnation: dict[int, int] = {}  # robot → the stamp of its process's ready announcements
        self.rejoining: set[int] = set()  # asked to rejoin; live again from the next step
        self.rejoin_commands_ignored: Counter[int] = Counter()  # per robot: commands sent while rejoining
        self.admitted: dict[int, int] = {}  # rejoined robot → its first step, until its first command
        self.live_since_s: dict[int, float] = {}  # real time: when a rejoined robot became live
        self.commands: dict[int, Command] = {}
        self.latest: dict[int, tuple[Command, float]] = {}  # realtime: last command and its arrival
        self.deadline_s = 0.0
        self.started_s = now()
        self.run_started_s = self.started_s
        self.finished = False
        self.exit_code = 0

    # -- events ---------------------------------------------------------------------------------------

    def on_ready(self, robot_id: int, incarnation: int) -> list[Action]:
        """A robot announced ready, stamped with its process's incarnation."""
        if self.state == WAITING:
            self.incarnation[robot_id] = incarnation
            if robot_id in self.ready:
                return []
            self.ready.add(robot_id)
            return [Log("info", f"robot {robot_id} ready ({len(self.ready)}/{len(self.ids)})")]
        if self.state != RUNNING or robot_id in self.rejoining:
            return []
        restarted = incarnation != self.incarnation.get(robot_id)
        if robot_id not in self.world.live_ids or restarted:
            self.incarnation[robot_id] = incarnation
            self.rejoining.add(robot_id)
            self.admitted.pop(robot_id, None)
            how = ("was declared failed" if robot_id not in self.world.live_ids
                   else "restarted within the timeout, new process")
            actions: list[Action] = [Log("warning", f"robot {robot_id} asks to rejoin at step {self.world.step} "
                                                    f"({how}): live again from the next step")]
            if not self.realtime and self._all_commands_in():
                actions += self._advance()
            return actions
        if robot_id in self.admitted and robot_id not in self.commands:
            return [ResendInputs(robot_id)]  # still announcing: it may have missed this step's inputs
        return []

    def on_command(self, robot_id: int, command: Command) -> list[Action]:
        """A robot's command arrived (decoded and checked)."""
        if self.state != RUNNING or robot_id not in self.world.live_ids:
            return []
        step = self.world.step
        if command.step > step or (not self.realtime and command.step != step):
            return [Drop(f"cmd_vel of robot {robot_id}", f"a command for step {command.step} during step {step}")]
        if not self.realtime and robot_id in self.rejoining:
            # Not a bad message: the restarted robot ran the step it was re-sent, and is taken
            # back at the next one. Counted apart from the rejections, logged at debug level.
            self.rejoin_commands_ignored[robot_id] += 1
            return [Log("debug", f"robot {robot_id} is rejoining: its command of step {command.step} "
                                 "is not applied; it is taken back at the next step")]
        actions: list[Action] = [AcceptCommand(robot_id, command.step)]  # only what the world may apply
        if self.realtime:
            self.latest[robot_id] = (command, self._now())
            return actions
        self.commands[robot_id] = command
        self.admitted.pop(robot_id, None)
        if self._all_commands_in():
            actions += self._advance()
        return actions

    def on_tick(self, unmatched: Callable[[], list[str]], outputs_heard: Callable[[int, int], bool]) -> list[Action]:
        """The timer: start the run, act on passed deadlines, finish.

        ``unmatched()``: what still keeps the run from starting (empty when every peer is
        matched). ``outputs_heard(robot, step)``: whether every output of that step arrived.
        """
        now = self._now()
        if self.state == WAITING:
            missing = unmatched()
            if not missing:
                return self._start(now)
            if now - self.started_s > self.start_timeout_s:
                self.exit_code = EXIT_START_TIMEOUT
                self.finished = True
                self.state = DONE
                return [Log("error", f"the run did not start within {self.start_timeout_s:.0f} s: "
                                     + "; ".join(missing)), Finish(EXIT_START_TIMEOUT)]
        elif self.state == RUNNING and not self.realtime:
            if self._all_commands_in():
                return self._advance()  # nobody left to wait for
            if now > self.deadline_s:
                actions = [self._declare_failed(i, f"sent no command for step {self.world.step} within "
                                                   f"{self.command_timeout_s:.1f} s")
                           for i in sorted(self._expected() - self.commands.keys())]
                return actions + self._advance()
        elif self.state == FINISHING:
            last = self.world.step - 1
            heard = all(outputs_heard(i, last) for i in self.world.live_ids)
            if heard or now > self.deadline_s:
                self.state = DONE
                self.finished = True
                return [WriteOutputs(), Finish(self.exit_code)]
        return []

    def on_realtime_tick(self) -> list[Action]:
        """Real time: a dt passed; step with every live robot's last command."""
        if self.state != RUNNING:
            return []
        now = self._now()
        actions: list[Action] = []
        for i in sorted(self.world.live_ids):
            last_s = self.latest[i][1] if i in self.latest else self.live_since_s.get(i, self.run_started_s)
            if now - last_s > self.command_timeout_s:
                actions.append(self._declare_failed(i, f"sent no command for {self.command_timeout_s:.1f} s"))
        self.commands = {i: c for i, (c, _) in self.latest.items() if i in self.world.live_ids}
        return actions + self._advance()

    def next_step(self) -> list[Action]:
        """After ``StepApplied`` was carried out: end the run, or take back who asked to rejoin and hand out the next step."""
        assert self.state == APPLIED, f"next_step in state {self.state}"
        if self.world.done:
            self.state = FINISHING
            self.deadline_s = self._now() + FINISH_LINGER_S
            return [EndRun()]
        self.state = RUNNING
        return self._admit_rejoining() + [self._publish_step()]

    def stop(self, exit_code: int = 1) -> list[Action]:
        """End the run at once (the run folder took no more writes)."""
        self.exit_code = exit_code
        self.state = DONE
        self.finished = True
        return [Finish(exit_code)]

    # -- the protocol ------------------------------------------------------------------------------------

    def _expected(self) -> frozenset[int]:
        """Return the robots whose command of this step the world waits for (live, not rejoining)."""
        return self.world.live_ids - self.rejoining

    def _all_commands_in(self) -> bool:
        return self._expected() <= self.commands.keys()

    def _start(self, now: float) -> list[Action]:
        self.state = RUNNING
        self.run_started_s = now
        actions: list[Action] = [Log("info", f"all {len(self.ids)} robots ready and matched: starting step 0"),
                                 self._publish_step()]
        if self.realtime:
            actions.append(StartRealtime())
        return actions

    def _publish_step(self) -> PublishInputs:
        """Sense step k; its inputs go out and the wait for its commands begins."""
        gps, detections, links = self.world.sense()
        self.commands = {}
        self.deadline_s = self._now() + self.command_timeout_s
        return PublishInputs(self.world.step, gps, detections, links)

    def _advance(self) -> list[Action]:
        """Integrate with the held commands (the node then publishes and keeps the step, and calls ``next_step``)."""
        live = self.world.live_ids
        commands = {i: self.commands[i] for i in self.ids if i in live and i in self.commands}
        self.world.apply(commands)
        self.state = APPLIED
        return [StepApplied(commands)]

    def _admit_rejoining(self) -> list[Action]:
        """Make the robots that asked to rejoin live from the step about to be published."""
        actions: list[Action] = []
        for i in sorted(self.rejoining):
            self.world.rejoin(i)  # no-op if it was still live (restarted within the timeout)
            self.admitted[i] = self.world.step
            self.live_since_s[i] = self._now()
            actions.append(Rejoined(i, self.world.step))
        self.rejoining.clear()
        return actions

    def _declare_failed(self, robot_id: int, why: str) -> DeclaredFailed:
        self.world.fail(robot_id)  # also marks it failed in the metrics
        self.latest.pop(robot_id, None)
        self.admitted.pop(robot_id, None)
        return DeclaredFailed(robot_id, why)
