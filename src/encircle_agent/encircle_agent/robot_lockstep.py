"""One robot's side of the lockstep protocol, as a pure state machine (no ROS).

``RobotLockstep`` is what the robot node runs (docs/architecture.md, "One time step k"). It is
driven by events (an input of step k arrived: gps, detections or reception; a packet arrived;
the shutdown order arrived; the timer ticked, so deadlines may have passed) and answers each
with the actions the node carries out (send this packet, step k began, publish step k's
outputs, announce ready, log, drop a message with a reason, exit). The node converts messages
with ``encircle_msgs_py.codecs`` and hands in records; deadlines use ``now()`` (the node:
``time.monotonic``), so nothing here touches a message, DDS or the wall clock.

1. Start-up: announce ready on ``/robots/ready`` (every 0.5 s until the first step begins),
   stamped with the process's start time (its incarnation), once the consensus topic is
   matched with every robot (publishers and subscriptions; once a run is in progress, with
   the robot nodes DDS discovery shows) and the world's topics are matched. A process whose
   first reception shows a run in progress (a restarted robot) keeps announcing: the world
   takes it back from its next step. Its EKF starts from the prior (its configured pose, P0), so it
   stands still for ``rejoin_hold_steps`` steps (default 10) while GPS pulls the estimate to
   where it is, and its first consensus has no warm-up rounds. A live process whose reception
   says it is not live (the world declared it failed: it stalled past the command timeout)
   drops its step and its state and does the same.
2. Step k: once gps(k), detections(k) and its reception(k) (whom it hears this step, never
   anyone else's links) are held, ``begin_step``; per round r, send the own packet first,
   then hand the agent the round's deliveries once the radio layer has them from every sender
   it hears that is still on the air (``RadioLayer``). Packets travel serialised (a raw
   subscription, ``publish(bytes)``) and are checked a whole round at a time
   (``codecs.decode_packets``); early packets of later rounds or of step k+1 are
   buffered, packets of past steps dropped. Only a packet that decodes completes a round
   (a rejected one is dropped and the round waits on for the real one); every drop is
   counted and warned about once per topic per 5 s (``RejectionLog``). A round still incomplete after ``round_timeout_s``
   re-sends the own packet once; after a second timeout it absorbs what it has and stops
   waiting for the missing senders for the rest of the step (as it does at once for a sender
   already heard at a later step). A heard sender's re-send of an earlier round shows it is
   alive but held up by its own senders, and restarts the timeout. Then ``finish_step`` and publish
   ``cmd_vel`` (stamped t_k), estimate, target_estimate, goal, cell and mode, and every
   ``cell_stage_steps`` steps (default 10, 0: never) the cell's construction stages (Fig. 6).
3. End: exit on the world's ``/robots/shutdown``, or after ``world_timeout_s`` without any
   world input while idle (twice that before the first input), with exit status 1 and the
   error "no input from the world for N s (the world process is gone or stuck); exiting".
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from encircle_msgs_py.lockstep_actions import Drop, Finish, Log
from encircle_msgs_py.records import (
    AgentReport,
    Command,
    ConsensusPacket,
    Detections,
    FloodPacket,
    GpsFix,
    Reception,
)
from encircle_msgs_py.robot_config import RobotConfig
from encircle_msgs_py.step_profile import StepProfile

from .agent import Agent
from .radio_layer import RadioLayer

ROUND_TIMEOUT_S = 2.0
WORLD_TIMEOUT_S = 30.0
REJOIN_HOLD_STEPS = 10
READY_PERIOD_S = 0.5
WARN_PERIOD_S = 5.0  # a repeated warning (a stopped robot, a silent sender) is logged once per period
MAX_PENDING_STEPS = 16  # inputs held per topic for steps not begun yet (beyond: the farthest is dropped)


# -- the actions the node carries out ----------------------------------------------------------------

@dataclass(frozen=True)
class SendPacket:
    """Publish this serialised consensus packet on the shared topic (``resend``: the round's second try)."""

    raw: bytes
    resend: bool = False


@dataclass(frozen=True)
class BeginStep:
    """Step ``step`` began on the agent core (its first round's packet follows)."""

    step: int


@dataclass(frozen=True)
class PublishOutputs:
    """Publish step ``step``'s command and watch topics; ``cell_stages`` (raw, body-only, final) when due.

    ``rounds``, ``consensus_end_s``, ``stage_s`` and ``codec_s`` are for the step profile.
    """

    step: int
    command: Command
    report: AgentReport
    cell_stages: object | None
    rounds: int
    consensus_end_s: float
    stage_s: dict
    codec_s: float


@dataclass(frozen=True)
class AnnounceReady:
    """Publish the ready announcement (``first``: the first one of this process)."""

    first: bool


Action = SendPacket | BeginStep | PublishOutputs | AnnounceReady | Log | Drop | Finish
Encode = Callable[[ConsensusPacket | FloodPacket], bytes]


def hold(buffer: dict, step: int, item: object) -> None:
    """Buffer an input for a step not begun yet, keeping at most ``MAX_PENDING_STEPS`` steps.

    The farthest step goes first: the next step to begin is the nearest, and a flood of
    far-future stamps must neither grow the buffer nor push out the real inputs.
    """
    buffer[step] = item
    if len(buffer) > MAX_PENDING_STEPS:
        del buffer[max(buffer)]


class RobotLockstep:
    """The robot's step state machine over its ``Agent`` and ``RadioLayer`` (module docstring).

    ``encode``: a packet to the bytes the shared topic carries. ``clock``: the CPU or wall
    clock of the codec and stage timings; ``now``: the steady clock of the deadlines.
    """

    def __init__(self, config: RobotConfig, radio: RadioLayer, encode: Encode, *, cell_stage_steps: int,
                 round_timeout_s: float = ROUND_TIMEOUT_S, world_timeout_s: float = WORLD_TIMEOUT_S,
                 rejoin_hold_steps: int = REJOIN_HOLD_STEPS,
                 now: Callable[[], float] = time.monotonic, clock: Callable[[], float] = time.perf_counter,
                 profile: StepProfile | None = None) -> None:
        self.config = config
        self.robot_id = config.robot_id
        self.radio = radio
        self._encode = encode
        self.round_timeout_s = float(round_timeout_s)
        self.world_timeout_s = float(world_timeout_s)
        self.rejoin_hold_steps = int(rejoin_hold_steps)
        self.cell_stage_steps = int(cell_stage_steps)
        self._now = now
        self.clock = clock
        self.profile = profile
        self.agent = self._new_agent()
        self._gps: dict[int, GpsFix] = {}
        self._detections: dict[int, Detections] = {}
        self._receptions: dict[int, Reception] = {}
        self.step: int | None = None  # the step in progress; None while waiting for inputs
        self.last_step = -1  # the last step commanded
        self._own_packet: bytes | None = None
        self._round_sent_s = 0.0
        self._resent = False
        self.heard_world = False
        self._idle_since_s = now()
        self._last_ready_s = -float("inf")
        self.announced = False
        self.joining = False  # a run is in progress and this process is not (yet) in it
        self.joined_at: int | None = None  # the first step this process took part in
        self.declared_failed = False
        self.times_declared_failed = 0
        self.gave_up: Counter[int] = Counter()  # per sender: steps this robot went on without it
        self.finished = False
        self.exit_code = 0
        self.codec_s = 0.0  # encode time since the last step ended
        self._actions: list[Action] = []
        self._warned_s: dict[str, float] = {}  # kind of warning → when it was last logged

    def _new_agent(self) -> Agent:
        agent = Agent(self.config)
        agent.clock = self.clock
        return agent

    def _take(self) -> list[Action]:
        actions, self._actions = self._actions, []
        return actions

    # -- events ---------------------------------------------------------------------------------------

    def on_gps(self, fix: GpsFix) -> list[Action]:
        """A GPS fix arrived: hold it for its step (a past or current step's is ignored)."""
        return self._on_input(self._gps, fix.step, fix)

    def on_detections(self, detections: Detections) -> list[Action]:
        """Camera detections arrived: hold them for their step."""
        return self._on_input(self._detections, detections.step, detections)

    def _on_input(self, buffer: dict, step: int, item: object) -> list[Action]:
        self._world_input()
        if step > self.last_step and step != self.step:
            hold(buffer, step, item)
            self._advance()
        return self._take()

    def on_reception(self, reception: Reception) -> list[Action]:
        """This robot's reception of a step arrived: whom it hears, and whether the world counts it live."""
        self._world_input()
        if reception.step <= self.last_step or reception.step == self.step:
            return []
        if not reception.live:
            if self.joined_at is None:  # a new process (restarted) and the world counts this robot failed
                if not self.joining:
                    self.joining = True
                    self._log("warning", f"robot {self.robot_id}: the run is at step {reception.step} and "
                                         "the world counts this robot failed; asking to rejoin")
                return self._take()
            # Declared failed while this process lives on (it was too slow): start over from the
            # prior and ask to rejoin, as a restarted process would.
            self.declared_failed = True
            self.times_declared_failed += 1
            self._log("error", f"the world declared robot {self.robot_id} failed (its reception of step "
                               f"{reception.step} says so); starting over from the prior and asking to rejoin")
            self._start_over()
            return self._take()
        hold(self._receptions, reception.step, reception)
        self._advance()
        return self._take()

    def on_packet(self, raw: bytes) -> list[Action]:
        """A packet of the shared topic arrived: hand it to the radio layer; go on if it may complete the round."""
        event = self.radio.receive(raw, self.agent.consensus_round)
        if event == "resent":  # a heard sender is alive but held up: wait anew
            self._round_sent_s = self._now()
            self._resent = False
        elif event == "complete?" and self.step is not None:
            self._advance()
        return self._take()

    def on_shutdown(self, step: int) -> list[Action]:
        """The world's shutdown order (stamped with its last step) arrived."""
        if not self.heard_world:  # latched by a world of an earlier run on this domain
            return [Drop("shutdown", f"a shutdown order (step {step}) received before this run began")]
        if step <= self.last_step or (self.step is not None and step <= self.step):
            # The world ends a run after the last step every live robot commanded: this is stale.
            return [Drop("shutdown", f"a shutdown order for step {step}, not after this robot's "
                                     f"step {self.step if self.step is not None else self.last_step}")]
        if self.finished:
            return []
        self.finished = True
        return [Log("info", f"the world ended the run at step {step}; robot {self.robot_id} exits"), Finish(0)]

    def on_tick(self, matched: Callable[[], bool]) -> list[Action]:
        """The timer: announce ready while not in a run, and act on passed deadlines.

        ``matched()`` says whether the consensus topic and the world's topics are matched (asked
        only when an announcement is due).
        """
        if self.finished:
            return []
        now = self._now()
        # Until its first step begins (``joined_at``; reset when the world declared it failed): a
        # stray input (a watcher's message on our gps topic) must not end the announcements.
        if self.joined_at is None and now - self._last_ready_s >= READY_PERIOD_S and matched():
            self._actions.append(AnnounceReady(first=not self.announced))
            self._last_ready_s = now
            self.announced = True
        if self.step is not None and not self.agent.consensus_finished:
            if now - self._round_sent_s > self.round_timeout_s:
                self._on_round_timeout(now)
        elif self.step is None:
            limit = self.world_timeout_s if self.heard_world else 2.0 * self.world_timeout_s
            if now - self._idle_since_s > limit:
                self._log("error", f"robot {self.robot_id}: no input from the world for {limit:g} s "
                                   "(the world process is gone or stuck); exiting")
                self.finished = True
                self.exit_code = 1
                self._actions.append(Finish(1))
        return self._take()

    # -- the step ----------------------------------------------------------------------------------------

    def _log(self, level: Literal["info", "warning", "error"], message: str, throttle: str = "") -> None:
        """Log a line; with ``throttle`` (a kind of warning) at most once per ``WARN_PERIOD_S`` of that kind."""
        if throttle:
            now = self._now()
            if now - self._warned_s.get(throttle, -float("inf")) < WARN_PERIOD_S:
                return
            self._warned_s[throttle] = now
        self._actions.append(Log(level, message))

    def _world_input(self) -> None:
        self.heard_world = True
        self._idle_since_s = self._now()

    def _start_over(self) -> None:
        """Drop the step in progress and the agent's state; announce again (the world takes it back)."""
        self.step = None
        self.radio.clear()
        self._gps.clear()
        self._detections.clear()
        self._receptions.clear()
        self.agent = self._new_agent()
        self.joined_at = None
        self.joining = True
        self._last_ready_s = -float("inf")
        self._idle_since_s = self._now()

    def _advance(self) -> None:
        """Run the step as far as the held inputs and packets allow."""
        while not self.finished:
            if self.step is None:
                step = self._complete_step()
                if step is None:
                    return
                self._begin(step)
            elif self.agent.consensus_finished:
                self._finish()
            elif not self._absorb():
                return

    def _complete_step(self) -> int | None:
        """Return the newest step whose gps, detections and reception are all held (a late robot skips)."""
        complete = self._gps.keys() & self._detections.keys() & self._receptions.keys()
        return max(complete) if complete else None

    def _begin(self, step: int) -> None:
        gps, dets, reception = self._gps[step], self._detections[step], self._receptions[step]
        for buffer in (self._gps, self._detections, self._receptions):
            for k in [k for k in buffer if k <= step]:
                del buffer[k]
        self.radio.begin(step, reception.senders)  # the radio's physics; the agent never sees it
        if self.joined_at is None:
            self.joined_at = step
            if step > 0:
                self.agent.join_mid_run(self.rejoin_hold_steps)
                self._log("warning", f"robot {self.robot_id}: joined the run at step {step} from the prior; "
                                     f"standing still for {self.rejoin_hold_steps} steps to re-localise")
        self.agent.begin_step(step, gps.stamp_s, gps, dets)
        self.step = step
        self._actions.append(BeginStep(step))
        if self.profile is not None:
            self.profile.consensus_started()
        self._send_round()

    def _send_round(self) -> None:
        """Send this round's own packet (before handling anyone else's)."""
        if self.agent.consensus_finished:
            return
        packet = self.agent.consensus_packet()
        if packet is None:
            return
        t0 = self.clock()
        self._own_packet = self._encode(packet)
        self.codec_s += self.clock() - t0
        self._actions.append(SendPacket(self._own_packet))
        if self.profile is not None:
            self.profile.add_sent(len(self._own_packet))
        self._round_sent_s = self._now()
        self._resent = False

    def _absorb(self) -> bool:
        """Hand the agent the round's deliveries and send the next round; False while incomplete.

        A rejected packet of an awaited sender is dropped and the round waits on for the real
        one (or the round timeout), so garbage never stands in for a sender.
        """
        packets = self.radio.deliver(self.agent.consensus_round)
        if packets is None:
            return False
        self.agent.consensus_absorb(packets)
        self._send_round()
        return True

    def _finish(self) -> None:
        step = self.step
        assert step is not None
        self.agent.keep_cell_diagnostics = self.cell_stage_steps > 0 and step % self.cell_stage_steps == 0
        consensus_end_s, rounds = time.perf_counter(), self.agent.consensus_round
        command, report = self.agent.finish_step()
        if report.mode == "stopped":  # the core stopped the robot (a non-finite estimate): say why
            self._log("warning", f"robot {self.robot_id} step {step}: {report.reason}", throttle="stopped")
        diagnostics = self.agent.diagnostics
        stages = diagnostics.cell if self.agent.keep_cell_diagnostics and diagnostics is not None else None
        self._actions.append(PublishOutputs(step, command, report, stages, rounds, consensus_end_s,
                                            self.agent.stage_s, self.codec_s + self.radio.codec_s))
        self.codec_s = self.radio.codec_s = 0.0
        self.radio.end()
        self.last_step, self.step = step, None
        self._idle_since_s = self._now()

    def _on_round_timeout(self, now: float) -> None:
        r = self.agent.consensus_round
        if not self._resent:
            self._actions.append(SendPacket(self._own_packet, resend=True))
            self._resent = True
            self._round_sent_s = now
            return
        missing = list(self.radio.missing(r))
        self._log("warning", f"step {self.step} round {r}: no packet from {missing} after "
                             f"{2 * self.round_timeout_s:.1f} s; going on without them this step",
                  throttle="round timeout")
        self.radio.give_up(missing)
        self.gave_up.update(missing)
        self._advance()
