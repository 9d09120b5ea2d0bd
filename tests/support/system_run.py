"""The ROS 2 system in one process: the world node and one robot node per robot on one executor.

Shared by the system tests (``tests/system/test_ros_system.py``, ``test_bad_input_system.py``).
An optional intruder node (a probe that records every topic, a garbage publisher) joins before
the world spins and calls its ``send()`` on a timer while the system runs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from encircle_agent.robot_node import ConsensusInbox, RobotNode
from encircle_msgs_py.node_runtime import make_executor, spin_until
from encircle_msgs_py.robot_config import RobotConfig, robot_config
from encircle_world.world_node import WorldNode
from rclpy.node import Node
from rclpy.parameter import Parameter

from encircle_msgs_py import topics

RUN_TIMEOUT_S = 60.0


def shipped_config(scenario, robot_id: int) -> RobotConfig:
    """Return a robot's config as the launcher ships it: written to YAML and read back."""
    return RobotConfig.from_yaml(robot_config(scenario, robot_id).to_yaml())


def system_nodes(scenario, out, context, round_timeout_s: float | None = 2.0, command_timeout_s: float | None = 10.0,
                 shared_inbox: bool = False, team: str = "/", remaps: tuple[tuple[str, str], ...] = ()):
    """Return a run's world node and robot nodes, in team namespace ``team``, every node with ``remaps``.

    A timeout of None leaves the node's own default.
    """
    sim = Parameter("use_sim_time", value=True)
    remaps = (*remaps, *((("/clock", topics.in_team(topics.CLOCK, team)),) if team != "/" else ()))
    cli = ["--ros-args", *[a for old, new in remaps for a in ("-r", f"{old}:={new}")]] if remaps else None
    world_parameters = [sim, Parameter("out", value=str(out))]
    if command_timeout_s is not None:
        world_parameters.append(Parameter("command_timeout_s", value=command_timeout_s))
    robot_parameters = [sim]
    if round_timeout_s is not None:
        robot_parameters.append(Parameter("round_timeout_s", value=round_timeout_s))
    world = WorldNode(scenario, context=context, namespace=team, cli_args=cli, parameter_overrides=world_parameters)
    robots = [RobotNode(shipped_config(scenario, i), own_inbox=not shared_inbox, context=context,
                        namespace=topics.in_team(topics.robot_namespace(i), team), cli_args=cli,
                        parameter_overrides=robot_parameters)
              for i in scenario.robot_ids]
    return world, robots


@dataclass
class SystemRun:
    scenario: object
    world: WorldNode
    robots: list[RobotNode]
    intruder: Node | None = None
    subscriptions: dict[str, set[str]] = field(default_factory=dict)  # robot node → topics, from the graph
    own_subscriptions: dict[str, set[str]] = field(default_factory=dict)  # robot node → topics, from the node
    finished: bool = False
    wall_s: float = 0.0  # from the world's start to the end of the run

    def nodes(self) -> list[Node]:
        return [self.world, *self.robots, *([self.intruder] if self.intruder is not None else [])]


def run_system(scenario, out, context, *, intruder: Callable[..., Node] | None = None, period_s: float = 0.05,
               send_at_once: bool = False, robots_first: bool = False, observe_graph: bool = True,
               round_timeout_s: float | None = 2.0, command_timeout_s: float | None = 10.0,
               stop_robot_at_step: int | None = None, shared_inbox: bool = False,
               corrupt: Callable[[list[RobotNode]], None] | None = None,
               timeout_s: float = RUN_TIMEOUT_S) -> SystemRun:
    """Run the world and one node per robot on one executor until the world is done.

    ``intruder(scenario, context=...)`` makes a node with ``matched()`` and ``send()``: it is
    matched before the world spins (``robots_first``: after the robots matched each other, so that
    its publishers cannot stand in for a peer not there yet), sends once at once if
    ``send_at_once``, then every ``period_s``. ``observe_graph``: after the run, read each robot's
    subscriptions from the graph and let latched messages reach the intruder. ``shared_inbox``: the
    robots share one consensus subscription (``ConsensusInbox``), as in ``robot_node --all``.
    ``corrupt(robots)`` edits the robot nodes before they spin.
    """
    world, robots = system_nodes(scenario, out, context, round_timeout_s=round_timeout_s,
                                 command_timeout_s=command_timeout_s, shared_inbox=shared_inbox)
    if shared_inbox:
        ConsensusInbox(robots)
    if corrupt is not None:
        corrupt(robots)
    intruder_node = intruder(scenario, context=context) if intruder is not None else None
    executor = make_executor(context=context)
    run = SystemRun(scenario, world, robots, intruder_node)
    try:
        for node in robots:
            executor.add_node(node)
        if robots_first:
            assert spin_until(executor, lambda: all(r._announced for r in robots), 30.0), "robots never matched"
        if intruder_node is not None:  # it must hear step 0: match it before the world spins
            executor.add_node(intruder_node)
            assert spin_until(executor, intruder_node.matched, 30.0 if robots_first else 20.0), \
                "the intruder node never matched the system"
            if send_at_once:
                intruder_node.send()
            timer = intruder_node.create_timer(period_s, intruder_node.send)
        executor.add_node(world)
        if stop_robot_at_step is not None:
            assert spin_until(executor, lambda: world.world.step >= stop_robot_at_step, timeout_s)
            executor.remove_node(robots[-1])  # it goes silent mid-run
        t0 = time.monotonic()
        run.finished = spin_until(executor, lambda: world.finished and all(
            r.finished for r in robots if stop_robot_at_step is None or r is not robots[-1]), timeout_s)
        run.wall_s = time.monotonic() - t0
        if intruder_node is not None and observe_graph:
            timer.cancel()
            for r in robots:
                run.subscriptions[r.get_name()] = {name for name, _ in intruder_node.get_subscriber_names_and_types_by_node(
                    r.get_name(), r.get_namespace())}
                run.own_subscriptions[r.get_name()] = {s.topic_name for s in r.subscriptions}
            spin_until(executor, lambda: False, 0.2)  # let the latched summary reach the probe
    finally:
        executor.shutdown()
    return run
