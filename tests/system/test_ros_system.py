"""The ROS 2 system in one process: the world node and three robot nodes on one executor.

One module-scoped run of a tiny scenario (3 robots, 3 consensus rounds, 1 s) with a probe
node that records every topic and keeps injecting malformed messages; the tests then check
the message flow, the stamps, the lockstep, the robots' blindness to the truth and that the
run reproduces the in-process harness to 1e-9 m.
"""

from __future__ import annotations

import json
import os
from collections import defaultdict

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from encircle_agent.robot_node import RobotNode  # noqa: E402
from encircle_lab.harness import run_harness  # noqa: E402
from encircle_msgs_py.node_runtime import make_executor, spin_until  # noqa: E402
from encircle_msgs_py.records import Reception  # noqa: E402
from encircle_world.world_node import WorldNode  # noqa: E402
from geometry_msgs.msg import (  # noqa: E402
    PointStamped,
    PolygonStamped,
    PoseArray,
    PoseWithCovarianceStamped,
    TwistStamped,
)
from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension, MultiArrayLayout, String  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from encircle_msgs_py import codecs, qos, topics  # noqa: E402
from tests.support.scenarios import tiny_scenario  # noqa: E402
from tests.support.system_run import RUN_TIMEOUT_S, run_system, shipped_config, system_nodes  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NS = 1_000_000_000
OFF_GRID_NS = 123  # the stamp of every malformed message the probe sends


def _probe_qos(durability: DurabilityPolicy = DurabilityPolicy.VOLATILE) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=durability)


def _stamp_ns(msg) -> int | None:
    if isinstance(msg, Clock):
        return codecs.nanoseconds_from_stamp(msg.clock)
    if isinstance(msg, Header):
        return codecs.nanoseconds_from_stamp(msg.stamp)
    header = getattr(msg, "header", None)
    return codecs.nanoseconds_from_stamp(header.stamp) if header is not None else None


class Probe(Node):
    """Records every topic of the system, and publishes malformed messages to the nodes."""

    def __init__(self, robot_ids, **kwargs) -> None:
        super().__init__("probe", **kwargs)
        self.stamps: dict[str, list[int | None]] = defaultdict(list)
        self.messages: dict[str, list] = defaultdict(list)
        latched = _probe_qos(DurabilityPolicy.TRANSIENT_LOCAL)
        specs = [(Clock, topics.CLOCK, _probe_qos()), (DiagnosticArray, topics.RADIO_LINKS, _probe_qos()),
                 (Float64MultiArray, topics.RADIO_CONSENSUS, _probe_qos()), (Header, topics.WORLD_STEP, _probe_qos()),
                 (PoseArray, topics.WORLD_TRUTH, _probe_qos()), (MarkerArray, topics.WORLD_MARKERS, latched),
                 (DiagnosticArray, topics.WORLD_METRICS, _probe_qos()), (String, topics.WORLD_SUMMARY, latched),
                 (Header, topics.ROBOTS_SHUTDOWN, latched), (Header, topics.ROBOT_READY, latched)]
        for i in robot_ids:
            specs += [(PoseWithCovarianceStamped, topics.gps(i), _probe_qos()),
                      (DiagnosticArray, topics.detections(i), _probe_qos()),
                      (DiagnosticArray, topics.reception(i), _probe_qos()),
                      (TwistStamped, topics.cmd_vel(i), _probe_qos()),
                      (PoseWithCovarianceStamped, topics.estimate(i), _probe_qos()),
                      (PoseWithCovarianceStamped, topics.target_estimate(i), _probe_qos()),
                      (PointStamped, topics.goal(i), _probe_qos()), (PolygonStamped, topics.cell(i), _probe_qos()),
                      (String, topics.mode(i), _probe_qos())]
        self.subs = [self.create_subscription(t, name, lambda m, name=name: self._record(name, m), q)
                     for t, name, q in specs]
        first = robot_ids[0]
        self._junk_packet = self.create_publisher(Float64MultiArray, topics.RADIO_CONSENSUS, _probe_qos())
        self._junk_cmd = self.create_publisher(TwistStamped, topics.cmd_vel(first), qos.COMMAND)
        self._junk_links = self.create_publisher(DiagnosticArray, topics.RADIO_LINKS, qos.SENSOR)
        self._junk_reception = self.create_publisher(DiagnosticArray, topics.reception(first), qos.SENSOR)
        self._junk_gps = self.create_publisher(PoseWithCovarianceStamped, topics.gps(first), qos.SENSOR)
        self.junk_sent = 0

    def _record(self, name: str, msg) -> None:
        self.stamps[name].append(_stamp_ns(msg))
        self.messages[name].append(msg)

    def matched(self) -> bool:
        return all(s.get_publisher_count() >= 1 for s in self.subs)

    def send(self) -> None:
        """Publish one malformed message of each kind the nodes decode."""
        dims = [MultiArrayDimension(label="bogus", size=2, stride=0)]
        self._junk_packet.publish(Float64MultiArray(layout=MultiArrayLayout(dim=dims), data=[float("nan")] * 2))
        bad = TwistStamped()
        bad.header.frame_id = "somewhere"
        bad.header.stamp.nanosec = OFF_GRID_NS
        bad.twist.linear.x = float("inf")
        self._junk_cmd.publish(bad)
        status = DiagnosticStatus(name="links", values=[KeyValue(key="live", value="1,1")])
        links = DiagnosticArray(status=[status])
        links.header.stamp.nanosec = OFF_GRID_NS
        self._junk_links.publish(links)
        self._junk_reception.publish(links)  # not a reception: dropped by the robot's radio layer
        fix = PoseWithCovarianceStamped()
        fix.header.frame_id = "map"
        fix.header.stamp.nanosec = OFF_GRID_NS
        self._junk_gps.publish(fix)
        self.junk_sent += 1


def probe(scenario, context) -> Probe:
    """The intruder of the module's run: it records every topic and keeps sending malformed messages."""
    return Probe(scenario.robot_ids, context=context)


@pytest.fixture(scope="module")
def system(context, tmp_path_factory):
    scenario = tiny_scenario()
    run = run_system(scenario, tmp_path_factory.mktemp("ros_run"), context, intruder=probe)
    yield run
    for node in run.nodes():
        node.destroy_node()


@pytest.fixture(scope="module")
def harness(system):
    return run_harness(system.scenario)


def _on_grid(system, name: str) -> list[int | None]:
    """Return a topic's stamps, without the probe's malformed messages (mode has no stamp)."""
    return [s for s in system.intruder.stamps[name] if s != OFF_GRID_NS]


def _steps(system) -> int:
    return len(system.world.trajectories()["commands"])


def test_the_run_ends_and_every_node_finishes(system):
    assert system.finished
    assert system.world.world.done and system.world.exit_code == 0
    assert all(r.finished and r.exit_code == 0 for r in system.robots)
    assert _steps(system) == 10


def test_every_topic_carries_one_message_per_step(system):
    steps = _steps(system)
    ids = system.scenario.robot_ids
    per_step = [topics.CLOCK, topics.WORLD_STEP, topics.WORLD_TRUTH, topics.WORLD_METRICS]
    for i in ids:
        per_step += [topics.gps(i), topics.detections(i), topics.reception(i), topics.cmd_vel(i), topics.estimate(i),
                     topics.target_estimate(i), topics.goal(i), topics.cell(i), topics.mode(i)]
    for name in per_step:
        assert len(_on_grid(system, name)) == steps, name
    links = [m for m in system.intruder.messages[topics.RADIO_LINKS]
             if not isinstance(codecs.decode_link_table(m, system.scenario.dt_s), codecs.Rejection)]
    assert len(links) == steps
    for i in ids:  # each robot's reception is its part of the link table, nothing more
        receptions = [r for m in system.intruder.messages[topics.reception(i)]
                      if not isinstance(r := codecs.decode_reception(m, i, system.scenario.dt_s), codecs.Rejection)]
        assert receptions == [Reception.of(codecs.decode_link_table(m, system.scenario.dt_s), i) for m in links]
    rounds = system.scenario.consensus.rounds
    packets = [codecs.decode_consensus_packet(m) for m in system.intruder.messages[topics.RADIO_CONSENSUS]]
    good = {(p.sender_id, p.step, p.round) for p in packets if not isinstance(p, codecs.Rejection)}
    assert good == {(i, k, r) for i in ids for k in range(steps) for r in range(rounds)}
    assert system.intruder.messages[topics.WORLD_MARKERS]
    assert len(system.intruder.messages[topics.ROBOTS_SHUTDOWN]) == 1
    assert {codecs.decode_ready(m) for m in system.intruder.messages[topics.ROBOT_READY]} == set(ids)


def test_the_summary_is_the_metrics_json_of_the_run_folder(system):
    summary = json.loads(system.intruder.messages[topics.WORLD_SUMMARY][-1].data)
    on_disk = json.loads((system.world.run_dir / "metrics.json").read_text())
    assert summary == on_disk
    assert "interrupted" not in on_disk
    assert (system.world.run_dir / "trajectories.npz").exists()


def test_world_inputs_are_stamped_t_k_and_outputs_t_k_plus_1(system):
    dt_ns = round(system.scenario.dt_s * NS)
    steps = _steps(system)
    inputs = [k * dt_ns for k in range(steps)]
    for name in [topics.CLOCK, topics.WORLD_STEP, topics.gps(2), topics.detections(3)]:
        assert system.intruder.stamps[name] == inputs, name
    outputs = [(k + 1) * dt_ns for k in range(steps)]
    assert system.intruder.stamps[topics.WORLD_TRUTH] == outputs
    assert system.intruder.stamps[topics.WORLD_METRICS] == outputs


def test_every_command_answers_the_step_it_was_computed_for(system, harness):
    dt_ns = round(system.scenario.dt_s * NS)
    steps = _steps(system)
    for i in system.scenario.robot_ids:
        assert _on_grid(system, topics.cmd_vel(i)) == [k * dt_ns for k in range(steps)], i
        for name in (topics.estimate(i), topics.cell(i), topics.goal(i)):
            assert system.intruder.stamps[name] == [k * dt_ns for k in range(steps)], name
    # The world applied, at step k, exactly the command the harness computes at step k.
    np.testing.assert_array_equal(system.world.trajectories()["commands"], harness.commands)


def test_no_robot_node_subscribes_to_a_world_topic_nor_to_other_robots_links(system):
    # The radio layer learns whom its own robot hears (its reception topic); nothing a robot
    # node reads carries other robots' links or the world's list of live robots.
    allowed = {topics.RADIO_CONSENSUS, topics.ROBOTS_SHUTDOWN, topics.CLOCK, "/parameter_events"}
    for robot in system.robots:
        name = robot.get_name()
        own = {topics.gps(robot.robot_id), topics.detections(robot.robot_id), topics.reception(robot.robot_id)}
        for subscribed in (system.subscriptions[name], system.own_subscriptions[name]):
            assert not any(t.startswith("/world/") for t in subscribed), (name, subscribed)
            assert topics.RADIO_LINKS not in subscribed, (name, subscribed)
            assert subscribed <= allowed | own, (name, subscribed - allowed - own)
        assert system.subscriptions[name] >= own | {topics.RADIO_CONSENSUS}


def test_the_ros_run_reproduces_the_harness_trajectories(system, harness):
    ros = system.world.trajectories()
    assert ros["positions_m"].shape == harness.positions_m.shape
    np.testing.assert_allclose(ros["positions_m"], harness.positions_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ros["target_m"], harness.target_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ros["headings_rad"], harness.headings_rad, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ros["estimates_m"], harness.estimates_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ros["goals_m"], harness.goals_m, rtol=0, atol=1e-9)
    assert json.loads((system.world.run_dir / "metrics.json").read_text())["steps"] == harness.metrics["steps"]


def test_malformed_messages_are_dropped_without_harm(system):
    assert system.intruder.junk_sent >= 1
    assert system.finished  # and the trajectories still equal the harness's (test above)


@pytest.fixture
def other_domain():
    """A context on another domain, so that the module's finished run cannot meet this one."""
    ctx = Context()
    domain = 1 + (int(os.environ.get("ROS_DOMAIN_ID", "0")) + 100) % 200
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def test_a_silent_robot_is_declared_failed_and_the_others_go_on(other_domain, tmp_path):
    scenario = tiny_scenario(0.6)
    run = run_system(scenario, tmp_path, other_domain, round_timeout_s=0.1,
                     command_timeout_s=1.0, stop_robot_at_step=2)
    try:
        assert run.finished
        silent = scenario.robot_ids[-1]
        metrics = json.loads((tmp_path / "metrics.json").read_text())
        assert [f["robot_id"] for f in metrics["failed_robots"]] == [silent]
        assert silent not in run.world.world.live_ids
        for robot in run.robots[:-1]:  # nobody gave up on a live neighbour held up by the silent one
            assert set(robot.gave_up) <= {silent}, robot.gave_up
        assert metrics["steps"] == 6
        # The silent robot stopped where it was: it stays a body.
        positions = run.world.trajectories()["positions_m"][:, -1]
        assert np.all(positions[-1] == positions[-3])
    finally:
        for node in [run.world, *run.robots]:
            node.destroy_node()


def test_the_markers_draw_bodies_target_formation_obstacles_cells_and_goals(system):
    arrays = system.intruder.messages[topics.WORLD_MARKERS]
    namespaces = {m.ns for a in arrays for m in a.markers}
    assert namespaces == {"robots", "headings", "target", "formation", "obstacles", "extended", "cells", "goals"}
    first = {m.ns for m in arrays[0].markers}
    assert "extended" in first  # the static obstacles come with the first array
    bodies = [m for m in arrays[-1].markers if m.ns == "robots"]
    assert sorted(m.id for m in bodies) == list(system.scenario.robot_ids)
    assert all(m.scale.x == 2 * system.scenario.robot(m.id).radius_m for m in bodies)
    assert all(m.header.frame_id == topics.MAP_FRAME for a in arrays for m in a.markers)


@pytest.mark.parametrize("shared_inbox", [False, True], ids=["own_subscriptions", "shared_inbox"])
def test_a_flooding_run_reproduces_the_harness_bit_for_bit(other_domain, tmp_path, shared_inbox):
    scenario = tiny_scenario(n_robots=4, consensus={"method": "flooding"})
    run = run_system(scenario, tmp_path, other_domain, shared_inbox=shared_inbox)
    try:
        assert run.finished
        harness = run_harness(scenario)
        ros = run.world.trajectories()
        np.testing.assert_array_equal(ros["commands"], harness.commands)
        np.testing.assert_allclose(ros["positions_m"], harness.positions_m, rtol=0, atol=1e-9)
        np.testing.assert_allclose(ros["estimates_m"], harness.estimates_m, rtol=0, atol=1e-9)
        assert all(not r.gave_up for r in run.robots)
    finally:
        for node in [run.world, *run.robots]:
            node.destroy_node()


@pytest.mark.parametrize("comeback", ["new_node", "same_node_resumes"])
def test_a_robot_declared_failed_rejoins_when_it_comes_back(other_domain, tmp_path, comeback):
    # In one process and one executor: robot 3 goes silent at step 2 and is declared failed; then
    # either a new node of robot 3 comes up (a restarted process: new incarnation, EKF from the
    # prior), or the stalled node itself resumes, sees that it was failed and starts over from
    # the prior. Either way the world takes it back.
    scenario = tiny_scenario(2.0)
    sim = Parameter("use_sim_time", value=True)
    world = WorldNode(scenario, context=other_domain, parameter_overrides=[
        sim, Parameter("out", value=str(tmp_path)), Parameter("command_timeout_s", value=1.0)])
    robots = [RobotNode(shipped_config(scenario, i), context=other_domain, parameter_overrides=[
        sim, Parameter("round_timeout_s", value=0.1), Parameter("rejoin_hold_steps", value=3)])
        for i in scenario.robot_ids]
    executor = make_executor(context=other_domain)
    silent = robots[-1]
    nodes = [world, *robots]
    try:
        for node in [*robots, world]:
            executor.add_node(node)
        assert spin_until(executor, lambda: world.world.step >= 2, RUN_TIMEOUT_S)
        executor.remove_node(silent)
        assert spin_until(executor, lambda: silent.robot_id not in world.world.live_ids, RUN_TIMEOUT_S)
        if comeback == "new_node":
            silent.destroy_node()
            nodes.remove(silent)
            fresh = RobotNode(shipped_config(scenario, silent.robot_id), context=other_domain, parameter_overrides=[
                sim, Parameter("round_timeout_s", value=0.1), Parameter("rejoin_hold_steps", value=3)])
            nodes.append(fresh)
            assert fresh.incarnation_s != silent.incarnation_s
        else:
            fresh = silent
        executor.add_node(fresh)
        done = spin_until(executor, lambda: world.finished and all(r.finished for r in [*robots[:-1], fresh]),
                          RUN_TIMEOUT_S)
        assert done
        metrics = json.loads((tmp_path / "metrics.json").read_text())
        [failure] = metrics["failed_robots"]
        [rejoin] = metrics["rejoined_robots"]
        assert failure["robot_id"] == rejoin["robot_id"] == fresh.robot_id and rejoin["step"] > failure["step"]
        assert metrics["live_at_end"] == list(scenario.robot_ids) and metrics["steps"] == 20
        assert fresh.joined_at == rejoin["step"]
        assert fresh.times_declared_failed == (0 if comeback == "new_node" else 1)
        commands = world.trajectories()["commands"][:, -1]
        assert np.all(commands[rejoin["step"]:rejoin["step"] + 3] == 0.0)  # it held still to re-localise
        assert np.any(commands[rejoin["step"] + 3:] != 0.0)
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()


def test_two_teams_in_their_own_namespaces_share_a_domain_and_each_reproduces_the_harness(other_domain, tmp_path):
    """A team in /team_a and one in /team_b (robots in <team>/robot_<i>, the second with its
    consensus topic remapped) on one domain: had either heard the other's readies, commands or
    packets (the same robot ids), its run would differ from the harness or stall."""
    scenario = tiny_scenario(n_robots=3, consensus={"method": "flooding"})
    teams = {"/team_a": (), "/team_b": (("/team_b/radio/consensus", "/team_b/radio/packets"),)}
    runs = {team: system_nodes(scenario, tmp_path / team.strip("/"), other_domain, team=team, remaps=remaps)
            for team, remaps in teams.items()}
    nodes = [n for world, robots in runs.values() for n in (world, *robots)]
    executor = make_executor(context=other_domain)
    try:
        for node in nodes:
            executor.add_node(node)
        assert spin_until(executor, lambda: all(n.finished for n in nodes), RUN_TIMEOUT_S)
    finally:
        executor.shutdown()
    try:
        harness = run_harness(scenario)
        for team, (world, robots) in runs.items():
            assert world.get_namespace() == team
            assert {r.get_namespace() for r in robots} == {f"{team}/robot_{i}" for i in scenario.robot_ids}
            ros = world.trajectories()
            np.testing.assert_array_equal(ros["commands"], harness.commands)
            np.testing.assert_allclose(ros["positions_m"], harness.positions_m, rtol=0, atol=1e-9)
            np.testing.assert_allclose(ros["estimates_m"], harness.estimates_m, rtol=0, atol=1e-9)
        published = {name for name, _ in runs["/team_b"][1][0].get_publisher_names_and_types_by_node(
            "robot_1", "/team_b/robot_1")}
        assert {"/team_b/robot_1/cmd_vel", "/team_b/radio/packets"} <= published, published
        assert not any(name.startswith("/team_a") for name in published)
    finally:
        for node in nodes:
            node.destroy_node()
