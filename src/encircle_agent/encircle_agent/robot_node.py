"""The robot node: one agent core behind its ROS 2 topics, in lockstep with the world.

ROS wiring only (docs/architecture.md, "The nodes"): the protocol is ``RobotLockstep``
(``robot_lockstep.py``), the consensus rounds its ``RadioLayer`` (``radio_layer.py``), which
robots a process hosts ``hosted_robots.py``. A robot knows only its own configuration. Run:
``python -m encircle_agent.robot_node --ros-args -p config:=<run>/robot_configs/robot_1.yaml``.
"""

from __future__ import annotations

import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from encircle_msgs_py.node_runtime import (
    consensus_qos,
    declare_float,
    dropped,
    log_line,
    publisher_count,
    run_nodes,
)
from encircle_msgs_py.records import TARGET_ID
from encircle_msgs_py.rejections import WARN_PERIOD_S, RejectionLog
from encircle_msgs_py.robot_config import RobotConfig, RobotConfigError, ScenarioError
from encircle_msgs_py.step_profile import StepProfile, profile_dir
from encircle_msgs_py.transforms import tf_message_type, transform_from_estimate
from geometry_msgs.msg import PointStamped, PolygonStamped, PoseWithCovarianceStamped, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.subscription import Subscription
from rclpy.utilities import remove_ros_args
from std_msgs.msg import Float64MultiArray, Header, String
from visualization_msgs.msg import MarkerArray

from encircle_msgs_py import codecs, qos, topics

from . import robot_lockstep as protocol
from .hosted_robots import parse_options, read_configs
from .radio_layer import RadioLayer

EXIT_AFTER_SIGNAL_S = 4.0
"""A robot process still there this long after SIGINT or SIGTERM exits by itself (``StopRequest``): the
launcher sends SIGTERM 5 s after SIGINT and SIGKILL 3 s later, which reads as a failed robot."""
TICK_S = 0.1  # deadlines only (round timeout 2 s, ready every 0.5 s): the inputs drive the steps


class RobotNode(Node):
    """One robot: its ``RobotLockstep`` driven by its subscriptions (module docstring)."""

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
        round_timeout_s = declare_float(self, "round_timeout_s", protocol.ROUND_TIMEOUT_S)
        world_timeout_s = declare_float(self, "world_timeout_s", protocol.WORLD_TIMEOUT_S)
        rejoin_hold_steps = int(self.declare_parameter("rejoin_hold_steps", protocol.REJOIN_HOLD_STEPS).value)
        cell_stage_steps = int(self.declare_parameter("cell_stage_steps", codecs.CELL_STAGE_STEPS).value)
        self.config = config
        self.roster = config.team.ids
        self.dt_s = float(config.mission.dt_s)
        self.dynamics = config.robot.dynamics
        self._roster_set = frozenset(self.roster)
        self._entities = self._roster_set | {TARGET_ID}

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
        self.incarnation_s = time.time()  # tells the world a restarted process from the one it knew
        self.profile = StepProfile(self.get_name()) if profile_dir() is not None else None
        # Profiled, 15 processes share 2 cores: CPU time per stage, wall time only for the phases.
        clock = time.thread_time if self.profile is not None else time.perf_counter
        flooding = config.mission.consensus.method == "flooding"
        rounds = config.mission.consensus.rounds + config.mission.consensus.warmup_rounds
        radio = RadioLayer(
            self.robot_id, self.roster, lambda raw: codecs.peek_packet(raw, flooding),
            lambda raws: codecs.decode_packets(raws, flooding, self._roster_set, self._entities),
            protocol.MAX_PENDING_STEPS * (rounds + 2),  # (step, round) boxes held, like the inputs
            lambda reason: self.rejections.drop("consensus", reason), clock)
        # Averaging (mdw, metropolis) and flooding packets share the topic with their own layouts.
        # They go out and come in serialised: no rclpy message objects on the hot path (cdr.py).
        encode = codecs.serialize_flood_packet if flooding else codecs.serialize_consensus_packet
        self.lockstep = protocol.RobotLockstep(config, radio, encode, round_timeout_s=round_timeout_s,
                                      world_timeout_s=world_timeout_s, rejoin_hold_steps=rejoin_hold_steps,
                                      cell_stage_steps=cell_stage_steps, clock=clock, profile=self.profile)
        self._timer = self.create_timer(TICK_S, self._on_tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"robot {robot_id} up: mission {config.mission.name!r}, "
                               f"{len(self.roster)} robots; waiting for peers and the world")

    # What the lockstep knows, as the node's attributes (tests and the step profile read them).
    agent = property(lambda self: self.lockstep.agent)
    radio = property(lambda self: self.lockstep.radio)
    finished = property(lambda self: self.lockstep.finished)
    exit_code = property(lambda self: self.lockstep.exit_code)
    gave_up = property(lambda self: self.lockstep.gave_up)
    joined_at = property(lambda self: self.lockstep.joined_at)
    declared_failed = property(lambda self: self.lockstep.declared_failed)
    times_declared_failed = property(lambda self: self.lockstep.times_declared_failed)
    _announced = property(lambda self: self.lockstep.announced)

    # -- messages in: decode, hand the record to the lockstep ------------------------------------------

    def _delivered(self, kind: str) -> None:
        """Count a message handed to a subscription, for the benchmark (``bench``'s deliveries)."""
        if self.profile is not None:
            self.profile.delivered(kind)

    def _on_gps(self, msg: PoseWithCovarianceStamped) -> None:
        self._delivered("inputs")
        fix = codecs.decode_gps_fix(msg, self.robot_id, self.dt_s)
        if not dropped(self.rejections, fix, "gps"):
            self._execute(self.lockstep.on_gps(fix))

    def _on_detections(self, msg: DiagnosticArray) -> None:
        self._delivered("inputs")
        dets = codecs.decode_detections(msg, self.robot_id, self.dt_s, self.roster)
        if dropped(self.rejections, dets, "detections"):
            return
        for reason in dets.dropped:  # a malformed stretch is dropped alone
            self.rejections.drop("detections stretch", reason)
        self._execute(self.lockstep.on_detections(dets))

    def _on_reception(self, msg: DiagnosticArray) -> None:
        self._delivered("inputs")
        reception = codecs.decode_reception(msg, self.robot_id, self.dt_s, self._roster_set)
        if not dropped(self.rejections, reception, "reception"):
            self._execute(self.lockstep.on_reception(reception))

    def _on_packet(self, msg: bytes) -> None:
        if codecs.packet_sender(msg) != self.robot_id:  # not our own packet, echoed by the shared topic
            self._delivered("packets")
            self._execute(self.lockstep.on_packet(msg))
        else:
            self._delivered("own_echo")

    def _on_shutdown(self, msg: Header) -> None:
        self._delivered("shutdown")
        step = codecs.decode_step(msg, self.dt_s)
        if not dropped(self.rejections, step, "shutdown"):
            self._execute(self.lockstep.on_shutdown(step))

    def _on_tick(self) -> None:
        self._execute(self.lockstep.on_tick(self._matched))

    # -- actions out ----------------------------------------------------------------------------------

    def _execute(self, actions: list[protocol.Action]) -> None:
        for action in actions:
            if isinstance(action, protocol.SendPacket):
                self._consensus_pub.publish(action.raw)
            elif isinstance(action, protocol.PublishOutputs):
                self._publish_outputs(action)
            elif isinstance(action, protocol.AnnounceReady):
                self._ready_pub.publish(codecs.encode_ready(self.robot_id, self.incarnation_s))
                if action.first:
                    n = len(self._robots_discovered()) if self.lockstep.joining else len(self.roster)
                    self.get_logger().info(f"robot {self.robot_id}: matched {n} robots and the world; ready")
            elif isinstance(action, protocol.Log):
                log_line(self.get_logger(), action.level, action.message)
            elif isinstance(action, protocol.Drop):
                self.rejections.drop(action.what, action.reason)

    def _publish_outputs(self, out: protocol.PublishOutputs) -> None:
        """Publish the step's command, watch topics, TF and (when due) cell stages (Fig. 6)."""
        self._cmd_pub.publish(codecs.encode_command(out.command, self.dynamics))
        watch = codecs.encode_report(out.report)
        self._estimate_pub.publish(watch.estimate)
        self._target_pub.publish(watch.target)
        self._goal_pub.publish(watch.goal)
        self._cell_pub.publish(watch.cell)
        self._mode_pub.publish(watch.mode)
        if self._tf_pub is not None:
            self._tf_pub.publish(self._tf_type(transforms=[transform_from_estimate(watch.estimate, self.robot_id)]))
        if out.cell_stages is not None:
            cell = out.cell_stages
            self._stages_pub.publish(codecs.encode_cell_stages(
                self.robot_id, out.step, codecs.sim_time_s(out.step, self.dt_s),
                raw=cell.raw, encumbrance=cell.after_encumbrance, final=cell.polygon))
        if self.profile is not None:
            self.profile.add_codec(out.codec_s)
            self.profile.step_done(out.step, out.stage_s, out.rounds, out.consensus_end_s)

    # -- the graph ------------------------------------------------------------------------------------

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
        n = len(self._robots_discovered()) if self.lockstep.joining else len(self.roster)
        if self._consensus_sub is None:
            return False
        # One subscription per robot, or (shared inbox) per process: then every one in the graph.
        readers = max(1, self.count_subscribers(self.consensus_topic)) if self._shared_inbox else n
        return (self._consensus_pub.get_subscription_count() >= readers
                and publisher_count(self, self._consensus_sub) >= n
                and self._cmd_pub.get_subscription_count() >= 1
                and all(publisher_count(self, s) >= 1 for s in (self._gps_sub, self._detections_sub,
                                                                 self._reception_sub, self._shutdown_sub)))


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
        if any(node.robot_id == sender for node in self.nodes):
            self.nodes[0]._delivered("own_echo")  # a packet of this process, back from DDS
        for node in self.nodes:
            if node.robot_id != sender:
                node._on_packet(msg)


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
    options = parse_options(remove_ros_args(argv)[1:])
    try:
        topics.check_namespace(options.team_namespace)
    except ValueError as err:
        print(f"robot_node: --team-namespace: {err}", file=sys.stderr)
        return 2

    def write_profiles(nodes: list[RobotNode]) -> None:
        folder = profile_dir()
        for node in nodes:
            if folder is not None and node.profile is not None:
                # use_sim_time makes rclpy subscribe the node to /clock (one delivery a step).
                node.profile.write(folder, gave_up=sum(node.gave_up.values()),
                                   clock_subscribed=bool(node.get_parameter("use_sim_time").value))

    return run_nodes(argv, lambda: _make_nodes(options.all, options.ids, options.team_namespace), "robot_node",
                     (ScenarioError, RobotConfigError, ValueError), on_exit=write_profiles,
                     exit_after_signal_s=EXIT_AFTER_SIGNAL_S)


if __name__ == "__main__":
    sys.exit(main())
