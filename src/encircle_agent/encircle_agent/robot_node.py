"""The robot node: one agent core behind its ROS 2 topics, in lockstep with the world.

A thin adapter (docs/architecture.md, "One time step k"): it buffers the world's inputs by step,
drives ``Agent``'s consensus rounds from ``/radio/consensus`` through its radio layer
(``radio_layer.py``, docs/radio.md) and publishes the command and the watch topics. It is a state machine run by subscription callbacks and a 100 ms timer on
the steady clock; no callback ever blocks.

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

A robot knows only its own configuration (``encircle_msgs_py.robot_config``). Run one robot:
``python -m encircle_agent.robot_node --ros-args -p config:=<run>/robot_configs/robot_1.yaml``
(what ``encircle run`` does; or ``ros2 run encircle_agent robot_node ...``). By hand from a
scenario: ``-p robot_id:=1 -p scenario:=<path|name> [-p seed:=K]``: the node cuts the robot's
configuration from it and drops the scenario at once. Several robots in one process and one
executor: ``--ids 1,2,3`` or ``--all`` (every robot of the scenario, or every config file of
the folder ``-p config:=<run>/robot_configs``).
Several robots in one process share one ``/radio/consensus`` subscription
(``ConsensusInbox``): each packet is taken from DDS once and handed to every node of the
process but its sender, instead of once per node.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from encircle_msgs_py.codecs import Rejection
from encircle_msgs_py.node_runtime import (
    SPIN_SLICE_S,
    StopRequest,
    consensus_qos,
    declare_float,
    make_executor,
    publisher_count,
    spin_until,
)
from encircle_msgs_py.records import TARGET_ID, Detections, GpsFix, Reception
from encircle_msgs_py.rejections import WARN_PERIOD_S, RejectionLog
from encircle_msgs_py.robot_config import (
    RobotConfig,
    RobotConfigError,
    ScenarioError,
    config_path,
    configs_from_scenario,
    load_robot_config,
)
from encircle_msgs_py.step_profile import StepProfile, profile_dir
from encircle_msgs_py.transforms import tf_message_type, transform_from_estimate
from geometry_msgs.msg import PointStamped, PolygonStamped, PoseWithCovarianceStamped, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.utilities import remove_ros_args
from std_msgs.msg import Float64MultiArray, Header, String
from visualization_msgs.msg import MarkerArray

from encircle_msgs_py import codecs, qos, topics

from .agent import Agent
from .radio_layer import RadioLayer

ROUND_TIMEOUT_S = 2.0
WORLD_TIMEOUT_S = 30.0
REJOIN_HOLD_STEPS = 10
TICK_S = 0.1  # deadlines only (round timeout 2 s, ready every 0.5 s): the inputs drive the steps
READY_PERIOD_S = 0.5
MAX_PENDING_STEPS = 16  # inputs held per topic for steps not begun yet (beyond: the farthest is dropped)


class RobotNode(Node):
    """One robot: the ``Agent`` core driven by its subscriptions (module docstring)."""

    def __init__(self, config: RobotConfig, own_inbox: bool = True, **node_kwargs) -> None:
        """``own_inbox=False``: no own consensus subscription; a ``ConsensusInbox`` feeds this node."""
        robot_id = config.robot_id
        node_kwargs.setdefault("namespace", topics.robot_namespace(robot_id))
        super().__init__(f"{topics.ROBOT_PREFIX}{robot_id}", **node_kwargs)
        self.robot_id = robot_id
        # Its own topics are relative to its namespace; the shared ones live in its team's, the
        # parent of its namespace (``-r __ns:=/team_a/robot_1`` moves both).
        self.team_namespace = topics.team_of(self.get_namespace())
        self.consensus_topic = topics.in_team(topics.RADIO_CONSENSUS, self.team_namespace)
        self.declare_parameter("robot_id", robot_id)
        self.round_timeout_s = declare_float(self, "round_timeout_s", ROUND_TIMEOUT_S)
        self.world_timeout_s = declare_float(self, "world_timeout_s", WORLD_TIMEOUT_S)
        self.rejoin_hold_steps = int(self.declare_parameter("rejoin_hold_steps", REJOIN_HOLD_STEPS).value)
        self.cell_stage_steps = int(self.declare_parameter("cell_stage_steps", codecs.CELL_STAGE_STEPS).value)
        self.config = config
        self.roster = config.team.ids
        self.dt_s = float(config.mission.dt_s)
        self.dynamics = config.robot.dynamics
        self.agent = Agent(config)
        self._roster_set = frozenset(self.roster)
        self._entities = self._roster_set | {TARGET_ID}
        # Averaging (mdw, metropolis) and flooding packets share the topic with their own layouts.
        # They go out and come in serialised: no rclpy message objects on the hot path (cdr.py).
        self._encode_packet = (codecs.serialize_flood_packet if self.agent.flooding
                               else codecs.serialize_consensus_packet)

        own = topics.OWN_TOPICS
        self._consensus_pub = self.create_publisher(Float64MultiArray, self.consensus_topic,
                                                    consensus_qos(config))
        self._cmd_pub = self.create_publisher(TwistStamped, own["cmd_vel"], qos.COMMAND)
        self._estimate_pub = self.create_publisher(PoseWithCovarianceStamped, own["estimate"], qos.WATCH)
        self._target_pub = self.create_publisher(PoseWithCovarianceStamped, own["target_estimate"], qos.WATCH)
        self._goal_pub = self.create_publisher(PointStamped, own["goal"], qos.WATCH)
        self._cell_pub = self.create_publisher(PolygonStamped, own["cell"], qos.WATCH)
        self._mode_pub = self.create_publisher(String, own["mode"], qos.WATCH)
        self._stages_pub = self.create_publisher(MarkerArray, own["cell_stages"], qos.WATCH)
        self._tf_type = tf_message_type()  # None without tf2_msgs (the PyPI wheels): no TF then
        self._tf_pub = None if self._tf_type is None else self.create_publisher(self._tf_type, topics.TF, qos.TF)
        self._ready_pub = self.create_publisher(Header, topics.in_team(topics.ROBOT_READY, self.team_namespace), qos.READY(len(self.roster)))
        self._gps_sub = self.create_subscription(PoseWithCovarianceStamped, own["gps"], self._on_gps,
                                                 qos.SENSOR)
        self._detections_sub = self.create_subscription(DiagnosticArray, own["detections"],
                                                        self._on_detections, qos.SENSOR)
        self._reception_sub = self.create_subscription(DiagnosticArray, own["reception"], self._on_reception,
                                                       qos.SENSOR)
        self._consensus_sub: Subscription | None = None
        self._shared_inbox = not own_inbox
        if own_inbox:
            self._consensus_sub = self.create_subscription(Float64MultiArray, self.consensus_topic,
                                                           self._on_packet, consensus_qos(config), raw=True)
        self._shutdown_sub = self.create_subscription(Header, topics.in_team(topics.ROBOTS_SHUTDOWN, self.team_namespace),
                                                      self._on_shutdown,
                                                      qos.LATCHED_ORDER)

        self.rejections = RejectionLog(self.get_logger().warning, WARN_PERIOD_S)
        rounds = config.mission.consensus.rounds + config.mission.consensus.warmup_rounds
        self._max_mailboxes = MAX_PENDING_STEPS * (rounds + 2)  # (step, round) boxes held, like the inputs
        self._gps: dict[int, GpsFix] = {}
        self._detections: dict[int, Detections] = {}
        self._receptions: dict[int, Reception] = {}
        self.radio = self._make_radio()
        self._step: int | None = None  # the step in progress; None while waiting for inputs
        self._last_step = -1  # the last step commanded
        self._own_packet: bytes | None = None
        self._round_sent_s = 0.0
        self._resent = False
        self._heard_world = False
        self._idle_since_s = time.monotonic()
        self._last_ready_s = -float("inf")
        self._announced = False
        self.incarnation_s = time.time()  # tells the world a restarted process from the one it knew
        self._joining = False  # a run is in progress and this process is not (yet) in it
        self.joined_at: int | None = None  # the first step this process took part in
        self.declared_failed = False
        self.times_declared_failed = 0
        self.gave_up: Counter[int] = Counter()  # per sender: steps this robot went on without it
        self.finished = False
        self.exit_code = 0
        self._codec_s = 0.0  # encode and decode time since the last step ended
        self.profile = StepProfile(self.get_name()) if profile_dir() is not None else None
        # Profiled, 15 processes share 2 cores: CPU time per stage, wall time only for the phases.
        self._clock = time.thread_time if self.profile is not None else time.perf_counter
        self.agent.clock = self._clock
        self.radio.clock = self._clock
        self._timer = self.create_timer(TICK_S, self._on_tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"robot {robot_id} up: mission {config.mission.name!r}, "
                               f"{len(self.roster)} robots; waiting for peers and the world")

    # -- inputs -----------------------------------------------------------------------------------

    def _rejected(self, record: object, what: str) -> bool:
        """Drop a rejected message with a per-topic throttled warning (``RejectionLog``)."""
        if isinstance(record, Rejection):
            self.rejections.drop(what, record.reason)
            return True
        return False

    @staticmethod
    def _hold(buffer: dict, step: int, item: object) -> None:
        """Buffer an input for a step not begun yet, keeping at most ``MAX_PENDING_STEPS`` steps.

        The farthest step goes first: the next step to begin is the nearest, and a flood of
        far-future stamps must neither grow the buffer nor push out the real inputs.
        """
        buffer[step] = item
        if len(buffer) > MAX_PENDING_STEPS:
            del buffer[max(buffer)]

    def _world_input(self) -> None:
        self._heard_world = True
        self._idle_since_s = time.monotonic()

    def _on_gps(self, msg: PoseWithCovarianceStamped) -> None:
        fix = codecs.decode_gps_fix(msg, self.robot_id, self.dt_s)
        if self._rejected(fix, "gps"):
            return
        self._world_input()
        if fix.step > self._last_step and fix.step != self._step:
            self._hold(self._gps, fix.step, fix)
            self._advance()

    def _on_detections(self, msg: DiagnosticArray) -> None:
        dets = codecs.decode_detections(msg, self.robot_id, self.dt_s, self.roster)
        if self._rejected(dets, "detections"):
            return
        for reason in dets.dropped:  # a malformed stretch is dropped alone
            self.rejections.drop("detections stretch", reason)
        self._world_input()
        if dets.step > self._last_step and dets.step != self._step:
            self._hold(self._detections, dets.step, dets)
            self._advance()

    def _make_radio(self) -> RadioLayer:
        flooding = self.agent.flooding
        return RadioLayer(
            self.robot_id, self.roster, lambda raw: codecs.peek_packet(raw, flooding),
            lambda raws: codecs.decode_packets(raws, flooding, self._roster_set, self._entities),
            self._max_mailboxes, lambda reason: self.rejections.drop("consensus", reason))

    def _on_reception(self, msg: DiagnosticArray) -> None:
        reception = codecs.decode_reception(msg, self.robot_id, self.dt_s, self._roster_set)
        if self._rejected(reception, "reception"):
            return
        self._world_input()
        if reception.step <= self._last_step or reception.step == self._step:
            return
        if not reception.live:
            if self.joined_at is None:  # a new process (restarted) and the world counts this robot failed
                if not self._joining:
                    self._joining = True
                    self.get_logger().warning(f"robot {self.robot_id}: the run is at step {reception.step} and "
                                              "the world counts this robot failed; asking to rejoin")
                return
            # Declared failed while this process lives on (it was too slow): start over from the
            # prior and ask to rejoin, as a restarted process would.
            self.declared_failed = True
            self.times_declared_failed += 1
            self.get_logger().error(f"the world declared robot {self.robot_id} failed (its reception of step "
                                    f"{reception.step} says so); starting over from the prior and asking to rejoin")
            self._start_over()
            return
        self._hold(self._receptions, reception.step, reception)
        self._advance()

    def _start_over(self) -> None:
        """Drop the step in progress and the agent's state; announce again (the world takes it back)."""
        self._step = None
        self.radio.clear()
        self._gps.clear()
        self._detections.clear()
        self._receptions.clear()
        self.agent = Agent(self.config)
        self.agent.clock = self._clock
        self.joined_at = None
        self._joining = True
        self._last_ready_s = -float("inf")
        self._idle_since_s = time.monotonic()

    def _on_packet(self, msg: bytes) -> None:
        """Hand a packet of the shared topic to the radio layer; go on if it may complete the round."""
        if codecs.packet_sender(msg) == self.robot_id:
            return  # our own packet, echoed by the shared topic
        event = self.radio.receive(msg, self.agent.consensus_round)
        if event == "resent":  # a heard sender is alive but held up: wait anew
            self._round_sent_s = time.monotonic()
            self._resent = False
        elif event == "complete?" and self._step is not None:
            self._advance()

    def _on_shutdown(self, msg: Header) -> None:
        step = codecs.decode_step(msg, self.dt_s)
        if self._rejected(step, "shutdown"):
            return
        if not self._heard_world:  # latched by a world of an earlier run on this domain
            self.rejections.drop("shutdown", f"a shutdown order (step {step}) received before this run began")
            return
        if step <= self._last_step or (self._step is not None and step <= self._step):
            # The world ends a run after the last step every live robot commanded: this is stale.
            self.rejections.drop("shutdown", f"a shutdown order for step {step}, not after this robot's "
                                             f"step {self._step if self._step is not None else self._last_step}")
            return
        if not self.finished:
            self.get_logger().info(f"the world ended the run at step {step}; robot {self.robot_id} exits")
            self.finished = True

    # -- the step state machine ---------------------------------------------------------------------

    def _advance(self) -> None:
        """Run the step as far as the held inputs and packets allow."""
        while not self.finished:
            if self._step is None:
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
                self.get_logger().warning(f"robot {self.robot_id}: joined the run at step {step} from the prior; "
                                          f"standing still for {self.rejoin_hold_steps} steps to re-localise")
        self.agent.begin_step(step, gps.stamp_s, gps, dets)
        self._step = step
        if self.profile is not None:
            self.profile.consensus_started()
        self._send_round()

    def _send_round(self) -> None:
        """Publish this round's own packet (before handling anyone else's)."""
        if self.agent.consensus_finished:
            return
        packet = self.agent.consensus_packet()
        if packet is None:
            return
        t0 = self._clock()
        self._own_packet = self._encode_packet(packet)
        self._codec_s += self._clock() - t0
        self._consensus_pub.publish(self._own_packet)
        if self.profile is not None:
            self.profile.add_sent(len(self._own_packet))
        self._round_sent_s = time.monotonic()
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
        self.agent.keep_cell_diagnostics = self._cell_stages_due()
        consensus_end_s, rounds = time.perf_counter(), self.agent.consensus_round
        command, report = self.agent.finish_step()
        if report.mode == "stopped":  # the core stopped the robot (a non-finite estimate): say why
            self.get_logger().warning(f"robot {self.robot_id} step {self._step}: {report.reason}",
                                      throttle_duration_sec=WARN_PERIOD_S)
        self._cmd_pub.publish(codecs.encode_command(command, self.dynamics))
        watch = codecs.encode_report(report)
        self._estimate_pub.publish(watch.estimate)
        self._target_pub.publish(watch.target)
        self._goal_pub.publish(watch.goal)
        self._cell_pub.publish(watch.cell)
        self._mode_pub.publish(watch.mode)
        if self._tf_pub is not None:
            self._tf_pub.publish(self._tf_type(transforms=[transform_from_estimate(watch.estimate, self.robot_id)]))
        self._publish_cell_stages()
        if self.profile is not None:
            self.profile.add_codec(self._codec_s + self.radio.codec_s)
            self.profile.step_done(self._step, self.agent.stage_s, rounds, consensus_end_s)
        self._codec_s = self.radio.codec_s = 0.0
        self.radio.end()
        self._last_step, self._step = self._step, None
        self._idle_since_s = time.monotonic()

    def _cell_stages_due(self) -> bool:
        return self.cell_stage_steps > 0 and self._step % self.cell_stage_steps == 0

    def _publish_cell_stages(self) -> None:
        """Publish the raw, body-only and final cells of this step when they were built (Fig. 6)."""
        diagnostics = self.agent.diagnostics
        if not self.agent.keep_cell_diagnostics or diagnostics is None:
            return
        cell = diagnostics.cell
        self._stages_pub.publish(codecs.encode_cell_stages(
            self.robot_id, self._step, codecs.sim_time_s(self._step, self.dt_s),
            raw=cell.raw, encumbrance=cell.after_encumbrance, final=cell.polygon))

    # -- deadlines ---------------------------------------------------------------------------------

    def _robots_discovered(self) -> set[int]:
        """Return the roster's robot nodes that DDS discovery shows (this one included)."""
        nodes = set(self.get_node_names_and_namespaces())
        return {i for i in self.roster
                if (f"{topics.ROBOT_PREFIX}{i}", topics.in_team(topics.robot_namespace(i), self.team_namespace))
                in nodes} | {self.robot_id}

    def _matched(self) -> bool:
        # Before a run: every robot of the roster. A process joining a run in progress matches
        # the robot nodes it discovers (a failed robot's process may be gone); it is told no
        # list of live robots.
        n = len(self._robots_discovered()) if self._joining else len(self.roster)
        if self._consensus_sub is None:
            return False
        # One subscription per robot, or (shared inbox) per process: then every one in the graph.
        readers = max(1, self.count_subscribers(self.consensus_topic)) if self._shared_inbox else n
        return (self._consensus_pub.get_subscription_count() >= readers
                and publisher_count(self, self._consensus_sub) >= n
                and self._cmd_pub.get_subscription_count() >= 1
                and all(publisher_count(self, s) >= 1 for s in (self._gps_sub, self._detections_sub,
                                                                 self._reception_sub, self._shutdown_sub)))

    def _on_tick(self) -> None:
        if self.finished:
            return
        now = time.monotonic()
        # Until its first step begins (``joined_at``; reset when the world declared it failed): a
        # stray input (a watcher's message on our gps topic) must not end the announcements.
        if self.joined_at is None and now - self._last_ready_s >= READY_PERIOD_S and self._matched():
            self._ready_pub.publish(codecs.encode_ready(self.robot_id, self.incarnation_s))
            self._last_ready_s = now
            if not self._announced:
                self._announced = True
                n = len(self._robots_discovered()) if self._joining else len(self.roster)
                self.get_logger().info(f"robot {self.robot_id}: matched {n} robots and the world; ready")
        if self._step is not None and not self.agent.consensus_finished:
            if now - self._round_sent_s > self.round_timeout_s:
                self._on_round_timeout(now)
        elif self._step is None:
            limit = self.world_timeout_s if self._heard_world else 2.0 * self.world_timeout_s
            if now - self._idle_since_s > limit:
                self.get_logger().error(f"robot {self.robot_id}: no input from the world for {limit:g} s "
                                        "(the world process is gone or stuck); exiting")
                self.finished = True
                self.exit_code = 1

    def _on_round_timeout(self, now: float) -> None:
        r = self.agent.consensus_round
        if not self._resent:
            self._consensus_pub.publish(self._own_packet)
            self._resent = True
            self._round_sent_s = now
            return
        missing = list(self.radio.missing(r))
        self.get_logger().warning(f"step {self._step} round {r}: no packet from {missing} after "
                                  f"{2 * self.round_timeout_s:.1f} s; going on without them this step",
                                  throttle_duration_sec=WARN_PERIOD_S)
        self.radio.give_up(missing)
        self.gave_up.update(missing)
        self._advance()


class ConsensusInbox:
    """One raw ``/radio/consensus`` subscription for the robot nodes of one process.

    DDS delivers each packet to the process once; the inbox hands the same bytes to every
    node but the sender (``RobotNode._on_packet``), which sorts and later checks them exactly
    as with its own subscription.
    """

    def __init__(self, nodes: list[RobotNode]) -> None:
        self.nodes = list(nodes)
        host = self.nodes[0]
        self.subscription = host.create_subscription(Float64MultiArray, host.consensus_topic, self._on_packet,
                                                     consensus_qos(host.config), raw=True)
        for node in self.nodes:
            node._consensus_sub = self.subscription

    def _on_packet(self, msg: bytes) -> None:
        sender = codecs.packet_sender(msg)
        for node in self.nodes:
            if node.robot_id != sender:
                node._on_packet(msg)


def _config_folder_ids(folder: Path) -> tuple[int, ...]:
    """Return the robot ids of a folder of config files (``robot_<id>.yaml``), ascending."""
    ids = []
    for path in folder.glob("robot_*.yaml"):
        tail = path.stem[len("robot_"):]
        if tail.isdigit():
            ids.append(int(tail))
    if not ids:
        raise RobotConfigError([f"{folder}: no robot_<id>.yaml config file in this folder"])
    return tuple(sorted(ids))


def read_configs(config: str, robot_id: int, scenario: str, seed: int, all_robots: bool = False,
                 some: str = "") -> list[RobotConfig]:
    """Return the configs of the robots to host, from the node parameters and options.

    ``config``: a config file (one robot), or a folder of them (with ``--all``, ``--ids`` or
    ``robot_id``). Without it, ``scenario`` (+ ``seed`` ≥ 0) and ``robot_id`` / ``--ids`` /
    ``--all``: the configs are cut from the scenario, which is dropped at once.
    """
    ids: tuple[int, ...] | None = None
    if some:
        try:
            ids = tuple(int(i) for i in some.split(",") if i.strip())
        except ValueError:
            raise ValueError(f"--ids {some!r}: not a comma-separated list of robot ids") from None
    elif not all_robots and robot_id >= 1:
        ids = (robot_id,)
    if config:
        path = Path(config)
        if not path.is_dir():
            if all_robots or some:
                raise ValueError(f"config {config!r} is one robot's file; --all and --ids need a folder of them")
            loaded = load_robot_config(path)
            if robot_id >= 1 and robot_id != loaded.robot_id:
                raise ValueError(f"robot_id {robot_id} does not match config {config!r} (robot {loaded.robot_id})")
            return [loaded]
        ids = _config_folder_ids(path) if ids is None else ids
        return [load_robot_config(config_path(path, i)) for i in ids]
    if ids is None and not all_robots:
        raise ValueError("set the config parameter (--ros-args -p config:=<file>), or robot_id with scenario "
                         "(-p robot_id:=<id> -p scenario:=<path|name>), or pass --all")
    return list(configs_from_scenario(scenario, seed=None if seed < 0 else seed, robot_ids=ids).values())


def _make_nodes(all_robots: bool, some: str = "", team: str = "/") -> list[RobotNode]:
    """Read config / robot_id / scenario / seed once, then create one node (one per robot with --all or --ids).

    ``team``: the team namespace; robot i's node is created in ``<team>/robot_<i>``.
    """
    boot = Node("robot_node", start_parameter_services=False, enable_rosout=False)
    try:
        config = str(boot.declare_parameter("config", "").value)
        robot_id = int(boot.declare_parameter("robot_id", 0).value)
        path = boot.declare_parameter("scenario", "default").value
        seed = int(boot.declare_parameter("seed", -1).value)
    finally:
        boot.destroy_node()
    configs = read_configs(config, robot_id, path, seed, all_robots, some)

    def namespace(c: RobotConfig) -> str:
        return topics.in_team(topics.robot_namespace(c.robot_id), team)

    if len(configs) == 1:
        return [RobotNode(configs[0], namespace=namespace(configs[0]))]
    nodes = [RobotNode(c, own_inbox=False, namespace=namespace(c)) for c in configs]
    ConsensusInbox(nodes)
    return nodes


def main(args: list[str] | None = None) -> int:
    """Run one robot node, or every robot of the scenario in one executor with ``--all``."""
    argv = sys.argv if args is None else args
    parser = argparse.ArgumentParser(prog="robot_node", description=__doc__.splitlines()[0])
    parser.add_argument("--all", action="store_true", help="host every robot of the scenario in this process")
    parser.add_argument("--ids", default="", help="host these robots (comma-separated ids) in this process")
    parser.add_argument("--team-namespace", default="/", metavar="NS",
                        help="the team's namespace: robot i in NS/robot_<i>, the shared topics under NS (default /)")
    options = parser.parse_args(remove_ros_args(argv)[1:])
    try:
        topics.check_namespace(options.team_namespace)
    except ValueError as err:
        print(f"robot_node: --team-namespace: {err}", file=sys.stderr)
        return 2
    stop = StopRequest().install()
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    nodes: list[RobotNode] = []
    executor = None
    code = 0
    try:
        nodes = _make_nodes(options.all, options.ids, options.team_namespace)
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        spin_until(executor, lambda: stop.requested or all(n.finished for n in nodes), slice_s=SPIN_SLICE_S)
        code = 0 if stop.requested else max(n.exit_code for n in nodes)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    except (ScenarioError, RobotConfigError, ValueError) as err:
        print(f"robot_node: {err}", file=sys.stderr)
        code = 2
    finally:
        if executor is not None:
            executor.shutdown()
        folder = profile_dir()
        for node in nodes:
            if folder is not None and node.profile is not None:
                node.profile.write(folder, gave_up=sum(node.gave_up.values()))
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
