"""Garbage at a running system: the world and three robots (in-process nodes) on their real topics.

A garbage node publishes, every 50 ms, one bad message on every topic a node of the system
subscribes to: fuzzed messages each decoder rejects (wrong lengths, NaN, inf, huge values, wrong
ids, wrong frames, off-grid stamps), well-formed messages with stale or far-future stamps, raw
garbage bytes (on ``/radio/consensus``, which the robots read serialised, and on typed topics,
which rmw cannot deserialise), wrong-layout arrays and packets from senders outside the roster.
The run must end, every node finish, every bad message be dropped with a per-topic throttled
warning, and the trajectories equal the clean in-process harness's (the lockstep is
deterministic: garbage that is dropped changes nothing).

A second run corrupts one robot's EKF mid-run: its ``cmd_vel`` stays finite (zero while its
estimate is not), its mode says why, and the run equals the harness with the same corruption.
"""

from __future__ import annotations

import copy
import json
import math
import os

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from encircle_agent.robot_node import RobotNode  # noqa: E402
from encircle_lab.harness import HarnessObserver, run_harness  # noqa: E402
from encircle_msgs_py.codecs import CellPolygon, GoalPoint, Rejection  # noqa: E402
from encircle_msgs_py.node_runtime import consensus_qos, make_executor, spin_until  # noqa: E402
from encircle_msgs_py.records import (  # noqa: E402
    TARGET_ID,
    Command,
    ConsensusPacket,
    Detection,
    Detections,
    Estimate,
    GpsFix,
    Reception,
    TargetEstimate,
)
from encircle_msgs_py.rejections import WARN_PERIOD_S  # noqa: E402
from encircle_msgs_py.robot_config import robot_config  # noqa: E402
from encircle_world.world_node import WorldNode  # noqa: E402
from geometry_msgs.msg import PointStamped, PolygonStamped, PoseWithCovarianceStamped, TwistStamped  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension, MultiArrayLayout, String  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from encircle_msgs_py import codecs, qos, topics  # noqa: E402
from tests.support.scenarios import tiny_scenario  # noqa: E402
from tests.support.system_run import run_system  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.filterwarnings("ignore::RuntimeWarning")]

RUN_S = 3.0
STEPS = 30
RUN_TIMEOUT_S = 90.0
GARBAGE_PERIOD_S = 0.02
POOL = 24  # fuzzed messages per topic, sent in turn
FAR_FUTURE = 1_000_000  # steps: never reached by a 10-step run
ROBOT_KINDS = ("gps", "detections", "reception", "consensus")
WORLD_KINDS = ("cmd_vel", "estimate", "target estimate", "goal", "cell", "mode", "cell stages")


# ---------------------------------------------------------------------------------------------
# Garbage: mutations of valid messages that their decoder rejects


_BAD = [math.nan, math.inf, -math.inf, 1e300, -1e13, 2.0**40, -1.0, 0.0, 99.0, 0.5]
_BAD_TEXT = ["", "nan", "1e400", "odom", "robot_99/base_link", "robot/99", "target/7", "1,1", "1>1", "9>1",
             "dancing", "x" * 2000, "é"]


def _paths(msg, path=()):
    """Every settable field of a message: (path, value)."""
    for name in msg.get_fields_and_field_types():
        value = getattr(msg, name)
        here = path + (name,)
        if hasattr(value, "get_fields_and_field_types"):
            yield from _paths(value, here)
        elif isinstance(value, list):
            for i, item in enumerate(value):
                if hasattr(item, "get_fields_and_field_types"):
                    yield from _paths(item, here + (i,))
        elif hasattr(value, "__len__") and not isinstance(value, str):  # arrays of numbers
            for i in range(len(value)):
                yield here + (i,), value[i]
        else:
            yield here, value


def _set(msg, path, value) -> bool:
    parent = msg
    for p in path[:-1]:
        parent = parent[p] if isinstance(p, int) else getattr(parent, p)
    try:
        if isinstance(path[-1], int):
            parent[path[-1]] = value
        else:
            setattr(parent, path[-1], value)
    except Exception:
        return False
    return True


def fuzzed(msg, decode, rng: np.random.Generator, n: int = POOL) -> list:
    """Return ``n`` mutations of ``msg`` (one to three fields each) that ``decode`` rejects."""
    out, tries = [], 0
    while len(out) < n and tries < 50 * n:
        tries += 1
        m = copy.deepcopy(msg)
        paths = list(_paths(m))
        for _ in range(int(rng.integers(1, 4))):
            path, value = paths[int(rng.integers(len(paths)))]
            pool = _BAD_TEXT if isinstance(value, str) else _BAD
            bad = pool[int(rng.integers(len(pool)))]
            if isinstance(value, int) and not isinstance(value, bool) and isinstance(bad, float):
                bad = int(bad) if math.isfinite(bad) and abs(bad) < 2**31 else 2**31 - 1
            _set(m, path, bad)
        if isinstance(decode(m), Rejection):
            out.append(m)
    assert len(out) == n, f"only {len(out)} rejected mutations of {type(msg).__name__}"
    return out


def _spd(scale: float = 1.0) -> np.ndarray:
    return np.array([[2.0, 0.3], [0.3, 1.0]]) * scale


class Garbage(Node):
    """Publishes bad messages on every topic the system's nodes read (module docstring)."""

    def __init__(self, scenario, **kwargs) -> None:
        super().__init__("garbage", **kwargs)
        ids, dt, n = scenario.robot_ids, scenario.dt_s, len(scenario.robot_ids)
        rng = np.random.default_rng(7)
        self.step = 0  # the world's step, as announced on /world/step
        self.create_subscription(Header, topics.WORLD_STEP, self._on_step, qos.STEP)
        self.sent = 0
        self.rounds = scenario.consensus.rounds
        self.ids = ids
        self.dt = dt
        self.dynamics = {i: scenario.robot(i).dynamics for i in ids}
        self.streams: list[tuple[object, list]] = []  # (publisher, messages sent in turn)

        def stream(msg_type, topic, profile, messages) -> None:
            order = rng.permutation(len(messages))  # every kind of garbage early in the run
            self.streams.append((self.create_publisher(msg_type, topic, profile), [messages[k] for k in order]))

        t = codecs.sim_time_s(5, dt)
        for i in ids:
            frame = "body" if scenario.robot(i).dynamics == "unicycle" else "map"
            dynamics = scenario.robot(i).dynamics
            gps = codecs.encode_gps_fix(GpsFix(i, 5, t, np.array([1.0, 2.0]), _spd()))
            dets = codecs.encode_detections(Detections(i, 5, t, (
                Detection("target", TARGET_ID, np.array([3.0, 1.0]), _spd(0.1), frame),
                Detection("robot", ids[0] if ids[0] != i else ids[1], np.array([-1.0, 1.0]), _spd(0.1), frame)),
                frame=frame))
            cmd = codecs.encode_command(Command(i, 5, t, np.array([1.0, 0.0]), 0.0), dynamics)
            estimate = codecs.encode_estimate(Estimate(i, 5, t, np.array([1.0, 2.0]),
                                                       0.5 if dynamics == "unicycle" else None,
                                                       np.eye(3) if dynamics == "unicycle" else np.eye(2)))
            target = codecs.encode_target_estimate(TargetEstimate(i, 5, t, np.array([4.0, 4.0]), _spd()))
            goal = codecs.encode_goal(GoalPoint(i, 5, t, np.array([0.5, 0.5])))
            cell = codecs.encode_cell(CellPolygon(i, 5, t, np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])))
            square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
            stages = codecs.encode_cell_stages(i, 10, codecs.sim_time_s(10, dt), raw=square, final=square)
            stream(PoseWithCovarianceStamped, topics.gps(i), qos.SENSOR,
                   fuzzed(gps, lambda m, i=i: codecs.decode_gps_fix(m, i, dt), rng)
                   + [self._future(gps, 3 * k) for k in range(4)] + [b"\x00\x01\x00\x00garbage", b"junk"])
            stream(DiagnosticArray, topics.detections(i), qos.SENSOR,
                   fuzzed(dets, lambda m, i=i: codecs.decode_detections(m, i, dt, ids), rng)
                   + [self._future(dets, 3 * k + 1) for k in range(4)])
            stream(TwistStamped, topics.cmd_vel(i), qos.COMMAND,
                   fuzzed(cmd, lambda m, i=i, d=dynamics: codecs.decode_command(m, i, dt, d), rng)
                   + [self._future(cmd, k) for k in range(4)] + ["stale", "stale", b"\xff" * 40])
            stream(PoseWithCovarianceStamped, topics.estimate(i), qos.WATCH,
                   fuzzed(estimate, lambda m, i=i, d=dynamics: codecs.decode_estimate(m, i, dt, d), rng))
            stream(PoseWithCovarianceStamped, topics.target_estimate(i), qos.WATCH,
                   fuzzed(target, lambda m, i=i: codecs.decode_target_estimate(m, i, dt), rng))
            stream(PointStamped, topics.goal(i), qos.WATCH, fuzzed(goal, lambda m, i=i: codecs.decode_goal(m, i, dt), rng))
            stream(PolygonStamped, topics.cell(i), qos.WATCH, fuzzed(cell, lambda m, i=i: codecs.decode_cell(m, i, dt), rng))
            stream(String, topics.mode(i), qos.WATCH, [String(data=s) for s in
                                                       ("dancing", "Keep", "", " keep", "keep" + "!" * 2000, "stop")])
            stream(MarkerArray, topics.cell_stages(i), qos.WATCH,
                   fuzzed(stages, lambda m, i=i: codecs.decode_cell_stages(m, i, dt), rng))
        for i in ids:
            reception = codecs.encode_reception(Reception(i, 5, t, tuple(j for j in ids[:2] if j != i)))
            stream(DiagnosticArray, topics.reception(i), qos.SENSOR,
                   fuzzed(reception, lambda m, i=i: codecs.decode_reception(m, i, dt, ids), rng)
                   + [self._future(reception, 3 * k + 2) for k in range(4)])
        packet = ConsensusPacket(ids[1], 5, 1, (*ids, TARGET_ID), np.stack([np.eye(2)] * (n + 1)),
                                 np.ones((n + 1, 2)), degree=1)
        typed = codecs.encode_consensus_packet(packet)
        raw = codecs.serialize_consensus_packet(packet)
        wrong_layout = [Float64MultiArray(layout=MultiArrayLayout(dim=[MultiArrayDimension(label="bogus", size=2)]),
                                          data=[math.nan, 1.0]),
                        Float64MultiArray(data=[1.0] * 7)]
        outsider = codecs.serialize_consensus_packet(ConsensusPacket(99, 5, 1, packet.entity_ids, packet.information,
                                                                     packet.information_vector))
        stream(Float64MultiArray, topics.RADIO_CONSENSUS, consensus_qos(robot_config(scenario, scenario.robot_ids[0])),
               fuzzed(typed, lambda m: codecs.decode_consensus_packet(m, ids), rng)
               + wrong_layout + [outsider, raw[:-8], raw[:30], raw + b"\x00" * 8, b"", b"\x00\x01\x00\x00" + bytes(64)]
               + [bytes(rng.integers(0, 256, int(rng.integers(1, 200)), dtype=np.uint8)) for _ in range(8)]
               + ["stale packet"] * 4)
        ready = [Header(frame_id=f) for f in ("robot_99/base_link", "robot_0/base_link", "map", "", "robot_1")]
        stream(Header, topics.ROBOT_READY, qos.READY(n), ready)
        stream(Header, topics.ROBOTS_SHUTDOWN, qos.LATCHED,
               [Header(frame_id="robot_1/base_link"), Header(frame_id="map", stamp=Time(nanosec=50_000_123)),
                "stale shutdown"])
        stream(Clock, topics.CLOCK, qos.SENSOR, [Clock(), b"junk"])
        stream(Header, topics.WORLD_STEP, qos.STEP, [Header(frame_id="odom")])
        self._turn = 0

    def _future(self, msg, offset: int):
        """A well-formed copy stamped far in the future (distinct steps per topic: never a whole step)."""
        m = copy.deepcopy(msg)
        m.header.stamp = codecs.stamp_from_seconds(codecs.sim_time_s(FAR_FUTURE + 12 * offset, self.dt))
        return m

    def _on_step(self, msg: Header) -> None:
        step = codecs.decode_step(msg, self.dt)
        if not isinstance(step, Rejection):
            self.step = max(self.step, step)

    def _stale(self, publisher, marker: str):
        """A well-formed message of a step already past (dropped by step), or None before step 1."""
        if self.step < 1:
            return None
        k = self.step - 1
        t = codecs.sim_time_s(k, self.dt)
        if marker == "stale packet":
            sender = self.ids[self._turn % len(self.ids)]
            n = len(self.ids)
            return codecs.serialize_consensus_packet(ConsensusPacket(
                sender, k, self._turn % self.rounds, (*self.ids, TARGET_ID), np.stack([np.eye(2)] * (n + 1)),
                np.ones((n + 1, 2)), degree=1))
        if marker == "stale shutdown":
            return codecs.encode_step(k, self.dt)
        robot_id = topics.robot_id_from_topic(publisher.topic_name)
        return codecs.encode_command(Command(robot_id, k, t, np.zeros(2), 0.0), self.dynamics[robot_id])

    def matched(self) -> bool:
        return all(p.get_subscription_count() >= 1 for p, _ in self.streams
                   if p.topic_name not in (topics.CLOCK, topics.WORLD_STEP))

    def send(self) -> None:
        """Publish the next bad message of every stream."""
        for publisher, messages in self.streams:
            msg = messages[self._turn % len(messages)]
            if isinstance(msg, str):
                msg = self._stale(publisher, msg)
                if msg is None:
                    continue
            try:
                publisher.publish(msg)
            except Exception:  # a mutation rclpy cannot serialise never reaches the wire
                continue
            self.sent += 1
        self._turn += 1


# ---------------------------------------------------------------------------------------------
# The runs


@pytest.fixture(scope="module")
def garbage_run(context, tmp_path_factory):
    scenario = tiny_scenario(RUN_S)
    out = tmp_path_factory.mktemp("garbage_run")
    run = run_system(scenario, out, context, intruder=Garbage, period_s=GARBAGE_PERIOD_S, send_at_once=True,
                     robots_first=True, observe_graph=False, round_timeout_s=None, command_timeout_s=None,
                     timeout_s=RUN_TIMEOUT_S)
    yield scenario, run.world, run.robots, run.intruder, run.finished, run.wall_s, out
    for node in run.nodes():
        node.destroy_node()


def test_the_run_under_garbage_ends_and_no_node_crashed(garbage_run):
    scenario, world, robots, junk, finished, wall_s, out = garbage_run
    assert finished, f"the run did not finish within {RUN_TIMEOUT_S} s"
    assert world.exit_code == 0 and world.world.done
    assert all(r.finished and r.exit_code == 0 for r in robots)
    assert not world.world.metrics.summary()["failed_robots"]
    assert all(not r.gave_up for r in robots)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == STEPS and metrics["collisions"] == 0 and "interrupted" not in metrics
    assert junk.sent > 10 * len(junk.streams)


def test_garbage_changes_nothing_the_run_equals_the_clean_harness(garbage_run):
    scenario, world, *_ = garbage_run
    harness = run_harness(scenario)
    ros = world.trajectories()
    np.testing.assert_array_equal(ros["commands"], harness.commands)
    np.testing.assert_allclose(ros["positions_m"], harness.positions_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ros["estimates_m"], harness.estimates_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ros["goals_m"], harness.goals_m, rtol=0, atol=1e-9)


def test_every_kind_of_garbage_was_dropped_with_a_throttled_warning_per_topic(garbage_run):
    scenario, world, robots, junk, finished, wall_s, out = garbage_run
    # At most one warning per topic per period (plus the first), whatever the flood.
    allowed = 1 + math.ceil(wall_s / WARN_PERIOD_S)
    for node in [world, *robots]:
        log = node.rejections
        for kind, count in log.warnings.items():
            assert count <= allowed, (node.get_name(), kind, count, allowed)
            assert log.total[kind] >= count
    for robot in robots:
        for kind in ROBOT_KINDS:
            assert robot.rejections.total[kind] > 0, (robot.get_name(), kind, dict(robot.rejections.total))
        assert robot.rejections.total["consensus"] > robot.rejections.warnings["consensus"]  # throttled
    for i in scenario.robot_ids:
        for kind in WORLD_KINDS:
            assert world.rejections.total[f"{kind} of robot {i}"] > 0, (kind, i, dict(world.rejections.total))
    assert world.rejections.total["ready"] > 0
    assert sum(world.rejections.total.values()) > sum(world.rejections.warnings.values())


def test_a_flood_on_one_topic_leaves_the_others_warnings_alone():
    """The nodes' throttle is per topic (a RobotNode alone, no world: nothing else happens)."""
    ctx = Context()
    domain = 1 + (int(os.environ.get("ROS_DOMAIN_ID", "0")) + 50) % 200
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    scenario = tiny_scenario(RUN_S)
    robot = RobotNode(robot_config(scenario, 1), context=ctx)
    lines: list[str] = []
    robot.rejections._warn = lines.append
    robot.rejections.period_s = 600.0  # the flood may outlast 5 s on a loaded machine
    pub = Node("flood", context=ctx)
    gps = pub.create_publisher(PoseWithCovarianceStamped, topics.gps(1), qos.SENSOR)
    links = pub.create_publisher(DiagnosticArray, topics.reception(1), qos.SENSOR)
    executor = make_executor(context=ctx)
    try:
        executor.add_node(robot)
        executor.add_node(pub)
        assert spin_until(executor, lambda: gps.get_subscription_count() >= 1 and links.get_subscription_count() >= 1,
                          20.0)
        bad = PoseWithCovarianceStamped()
        bad.header.frame_id = "map"
        bad.pose.pose.position.x = math.nan
        for _ in range(200):
            gps.publish(bad)
            spin_until(executor, lambda: False, 0.002)
        links.publish(DiagnosticArray())
        assert spin_until(executor, lambda: robot.rejections.total["reception"] >= 1, 10.0)
        assert robot.rejections.total["gps"] >= 100  # a keep-last history may drop some of a flood
        assert robot.rejections.warnings["gps"] == 1
        assert [line.split(":")[0] for line in lines] == ["dropped a message (gps)", "dropped a message (reception)"]
    finally:
        executor.shutdown()
        robot.destroy_node()
        pub.destroy_node()
        rclpy.try_shutdown(context=ctx)


# ---------------------------------------------------------------------------------------------
# A non-finite estimate in a robot node never reaches cmd_vel

CORRUPT_ROBOT, CORRUPT_AT = 3, 3


def _corrupt_ekf(agent) -> None:
    agent.estimator._ekf.x[0, 0] = math.nan


class _CorruptInHarness(HarnessObserver):
    def consensus_started(self, world, agents) -> None:
        if world.step == CORRUPT_AT:
            _corrupt_ekf(agents[CORRUPT_ROBOT])


def _corrupt_robot_node(robots) -> None:
    robot = next(r for r in robots if r.robot_id == CORRUPT_ROBOT)
    begin = robot.agent.begin_step

    def begin_step(step, *args):
        begin(step, *args)
        if step == CORRUPT_AT:
            _corrupt_ekf(robot.agent)

    robot.agent.begin_step = begin_step
    robot.warnings = []
    logger = robot.get_logger()
    warning = logger.warning
    logger.warning = lambda text, **kw: (robot.warnings.append(text), warning(text, **kw))
    robot.sent_modes, robot.sent_commands = [], []
    publish_mode, publish_cmd = robot._mode_pub.publish, robot._cmd_pub.publish
    robot._mode_pub.publish = lambda m: (robot.sent_modes.append(m.data), publish_mode(m))
    robot._cmd_pub.publish = lambda m: (robot.sent_commands.append(m), publish_cmd(m))


def test_a_non_finite_estimate_in_a_robot_node_never_reaches_cmd_vel(tmp_path):
    ctx = Context()
    domain = 1 + (int(os.environ.get("ROS_DOMAIN_ID", "0")) + 100) % 200
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    scenario = tiny_scenario(RUN_S)
    try:
        run = run_system(scenario, tmp_path, ctx, round_timeout_s=None, command_timeout_s=None,
                         corrupt=_corrupt_robot_node, timeout_s=RUN_TIMEOUT_S)
        world, robots = run.world, run.robots
        assert run.finished
        robot = next(r for r in robots if r.robot_id == CORRUPT_ROBOT)
        twists = [(m.twist.linear.x, m.twist.linear.y, m.twist.angular.z) for m in robot.sent_commands]
        assert len(twists) == STEPS and np.all(np.isfinite(twists))
        assert twists[CORRUPT_AT] == (0.0, 0.0, 0.0) and twists[CORRUPT_AT + 1] == (0.0, 0.0, 0.0)
        assert robot.sent_modes[CORRUPT_AT].startswith("stopped: non-finite estimate")
        assert "restarted from the GPS fix" in robot.sent_modes[CORRUPT_AT + 1]
        assert not robot.sent_modes[CORRUPT_AT + 2].startswith("stopped")
        assert f"robot {CORRUPT_ROBOT} step {CORRUPT_AT}: non-finite estimate: stopping" in robot.warnings
        # The world applied every command (none was rejected) and nobody was declared failed.
        assert world.rejections.total[f"cmd_vel of robot {CORRUPT_ROBOT}"] == 0
        assert not world.world.metrics.summary()["failed_robots"]
        # Watchers drop the non-finite estimate it published at the corrupted step.
        assert world.rejections.total[f"estimate of robot {CORRUPT_ROBOT}"] >= 1
        harness = run_harness(scenario, observer=_CorruptInHarness())
        np.testing.assert_array_equal(world.trajectories()["commands"], harness.commands)
        for node in [world, *robots]:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_a_rejoining_robots_command_is_counted_apart_and_not_applied(context, tmp_path):
    # Not a bad message: a restarted robot ran the step it was re-sent; the world takes it back at
    # the next step. It must neither be applied nor show up among the rejections.
    scenario = tiny_scenario(RUN_S)
    world = WorldNode(scenario, context=context,
                      parameter_overrides=[Parameter("use_sim_time", value=True), Parameter("out", value=str(tmp_path))])
    try:
        rid = scenario.robot_ids[0]
        world.lockstep.state = "running"
        world.lockstep.rejoining.add(rid)
        dynamics = scenario.robot(rid).dynamics
        msg = codecs.encode_command(Command(rid, world.world.step, 0.0, np.array([0.5, 0.0]), 0.0), dynamics)
        world._on_command(rid, msg)
        world._on_command(rid, msg)
        assert world.rejoin_commands_ignored[rid] == 2
        assert rid not in world.lockstep.commands
        assert sum(world.rejections.total.values()) == 0
        world.lockstep.rejoining.clear()
        world._on_command(rid, msg)  # taken back: the same command is applied now
        assert rid in world.lockstep.commands and world.rejoin_commands_ignored[rid] == 2
    finally:
        world.destroy_node()
