"""The world node: the ``World`` core behind ROS 2 topics, stepping in lockstep with the robots.

ROS wiring only (docs/architecture.md, "The nodes"): the protocol is ``WorldLockstep``
(``world_lockstep.py``), the run folder ``RunOnDisk`` (``run_on_disk.py``), the robots' watch
outputs ``RobotOutputs`` and ``WatchQueue`` (``robot_outputs.py``). Run:
``python -m encircle_world.world_node --ros-args -p scenario:=<path|name> -p out:=<dir>``.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from encircle_msgs_py.node_runtime import declare_float, dropped, log_line, publisher_count, run_nodes
from encircle_msgs_py.records import Command
from encircle_msgs_py.rejections import WARN_PERIOD_S, RejectionLog
from encircle_msgs_py.scenario import Scenario, ScenarioError, load_scenario
from encircle_msgs_py.step_profile import dump_cprofile, start_cprofile
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Header, String
from visualization_msgs.msg import MarkerArray

from encircle_msgs_py import codecs, qos, topics

from . import world_lockstep as protocol
from .checkpoint import CHECKPOINT_STEPS, CheckpointSchedule
from .metrics import json_ready
from .recording import RECORDING_DIR, WATCH_TYPES, Recorder, step_stamp_ns, summary_message, world_watch
from .robot_outputs import RobotOutputs, WatchQueue
from .run_files import default_run_dir, open_run_dir
from .run_on_disk import RunOnDisk
from .status_lines import format_heartbeat, format_progress, format_stopped
from .step_times import StepTimes
from .trajectory_log import TrajectoryLog
from .world import World

TICK_S = 0.05  # deadlines only: steps are driven by the commands
LOG_EVERY_STEPS = 50


class WorldNode(Node):
    """The world of one run (module docstring)."""

    def __init__(self, scenario: Scenario | None = None, **node_kwargs) -> None:
        super().__init__("world", **node_kwargs)
        path = self.declare_parameter("scenario", "default").value
        seed = int(self.declare_parameter("seed", -1).value)
        out = str(self.declare_parameter("out", "").value)
        self.command_timeout_s = declare_float(self, "command_timeout_s", protocol.COMMAND_TIMEOUT_S)
        self.start_timeout_s = declare_float(self, "start_timeout_s", protocol.START_TIMEOUT_S)
        self.realtime = bool(self.declare_parameter("realtime", False).value)
        self.progress = bool(self.declare_parameter("progress", False).value)
        record = bool(self.declare_parameter("record", True).value)
        self.cell_stage_steps = int(self.declare_parameter("cell_stage_steps", codecs.CELL_STAGE_STEPS).value)
        self.checkpoints = CheckpointSchedule(int(self.declare_parameter("checkpoint_steps", CHECKPOINT_STEPS).value))
        if scenario is None:
            scenario = load_scenario(path, seed=None if seed < 0 else seed)
        self.scenario = scenario
        self.world = World(scenario)
        self.ids = self.world.robot_ids
        self.dt_s = self.world.dt_s
        self.run_dir = Path(out) if out else default_run_dir(scenario)
        open_run_dir(self.run_dir, scenario, RECORDING_DIR if record else None)
        self._specs = {i: scenario.robot(i) for i in self.ids}
        self._radii = {i: s.radius_m for i, s in self._specs.items()}
        self._extended = {o.id: np.asarray(o.polygon_m, dtype=float) for o in scenario.extended_obstacles}
        self.recorder = Recorder(self.run_dir) if record else None
        self.rejections = RejectionLog(self.get_logger().warning, WARN_PERIOD_S)

        # Every name relative: the world lives in its team's namespace (``-r __ns:=/team_a``; default /).
        here = topics.relative
        def per_robot(kind: type, topic) -> dict:
            return {i: self.create_publisher(kind, here(topic(i)), qos.SENSOR) for i in self.ids}

        self._clock_pub = self.create_publisher(ClockMsg, here(topics.CLOCK), qos.SENSOR)
        self._gps_pub = per_robot(PoseWithCovarianceStamped, topics.gps)
        self._detections_pub = per_robot(DiagnosticArray, topics.detections)
        self._links_pub = self.create_publisher(DiagnosticArray, here(topics.RADIO_LINKS), qos.SENSOR)
        self._reception_pub = per_robot(DiagnosticArray, topics.reception)
        self._step_pub = self.create_publisher(Header, here(topics.WORLD_STEP), qos.STEP)
        self._watch_pubs = {topic: self.create_publisher(kind, here(topic), profile) for topic, kind, profile in (
            (topics.WORLD_TRUTH, PoseArray, qos.WATCH), (topics.WORLD_MARKERS, MarkerArray, qos.LATCHED),
            (topics.WORLD_METRICS, DiagnosticArray, qos.WATCH))}
        self._summary_pub = self.create_publisher(String, here(topics.WORLD_SUMMARY), qos.LATCHED)
        self._shutdown_pub = self.create_publisher(Header, here(topics.ROBOTS_SHUTDOWN), qos.LATCHED)
        self._ready_sub = self.create_subscription(Header, here(topics.ROBOT_READY), self._on_ready, qos.READY(len(self.ids)))
        self._cmd_sub = {i: self.create_subscription(TwistStamped, here(topics.cmd_vel(i)),
                                                     lambda m, i=i: self._on_command(i, m), qos.COMMAND) for i in self.ids}
        for i in self.ids:  # serialised: they wait in ``WatchQueue`` (robot_outputs.py)
            for name, kind in codecs.WATCH_OUTPUTS.items():
                self.create_subscription(kind, here(getattr(topics, name)(i)),
                                         lambda m, i=i, name=name: self._on_output(name, i, m), qos.WATCH, raw=True)
        self.deliveries: Counter[str] = Counter()  # messages handed to the subscriptions, by kind
        if self.recorder is not None:
            self.recorder.open_robot_topics(self.ids, self.cell_stage_steps > 0)

        self.lockstep = protocol.WorldLockstep(self.world, command_timeout_s=self.command_timeout_s,
                                               start_timeout_s=self.start_timeout_s, realtime=self.realtime)
        self.step_times = StepTimes()  # when each step's inputs went out, for the benchmark
        self.clock_subscribers = 0  # /clock readers in the graph at step 1 (each takes one message a step)
        self._sent: codecs.StepInputs | None = None  # the messages of the step in progress, for re-sends
        self.trajectory = TrajectoryLog(self.world)
        # What the robots published, for markers, progress and trajectories.npz.
        self.outputs = RobotOutputs(self.ids, self.trajectory, self.cell_stage_steps, self.realtime)
        self.watch = WatchQueue(self.outputs, self._decode_output, self.world.metrics.smoothness.record_mode,
                                None if self.recorder is None else self._record_output)
        self.disk = RunOnDisk(self.run_dir, self.world, self.trajectory, self.checkpoints, self.recorder)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(TICK_S, self._on_tick, clock=self._steady)
        self._tick_timer = None  # real time: the step timer, from the start of the run
        self.get_logger().info(f"world up: scenario {scenario.name!r}, seed {scenario.seed}, {len(self.ids)} robots, "
                               f"{'real time' if self.realtime else 'lockstep'}; run folder {self.run_dir}")

    # What the lockstep knows, as the node's attributes (tests and the launcher read them).
    finished = property(lambda self: self.lockstep.finished)
    exit_code = property(lambda self: self.lockstep.exit_code)
    rejoin_commands_ignored = property(lambda self: self.lockstep.rejoin_commands_ignored)

    def _on_ready(self, msg: Header) -> None:
        self.deliveries["ready"] += 1
        robot_id = codecs.decode_ready(msg, self.ids)
        if not dropped(self.rejections, robot_id, "ready"):
            self._execute(self.lockstep.on_ready(robot_id, codecs.nanoseconds_from_stamp(msg.stamp)))

    def _on_command(self, robot_id: int, msg: TwistStamped) -> None:
        self.deliveries["commands"] += 1
        command = codecs.decode_command(msg, robot_id, self.dt_s, self._specs[robot_id].dynamics)
        if not dropped(self.rejections, command, f"cmd_vel of robot {robot_id}"):
            self._execute(self.lockstep.on_command(robot_id, command), command_msg=msg)

    def _on_tick(self) -> None:
        self.watch.drain()  # the finish waits for every robot's last outputs (all_heard)
        self._execute(self.lockstep.on_tick(self._unmatched, self.outputs.all_heard))

    def _unmatched(self) -> list[str]:
        """Return what still keeps the run from starting (empty when every peer is matched)."""
        missing = [f"robot {i} not ready" for i in self.ids if i not in self.lockstep.ready]
        for i in self.ids:
            for topic, pub in ((topics.gps(i), self._gps_pub[i]), (topics.detections(i), self._detections_pub[i]),
                               (topics.reception(i), self._reception_pub[i])):
                if pub.get_subscription_count() < 1:
                    missing.append(f"{topic} has no subscriber")
            if publisher_count(self, self._cmd_sub[i]) < 1:
                missing.append(f"{topics.cmd_vel(i)} has no publisher")
        return missing

    def _execute(self, actions: list, command_msg: TwistStamped | None = None) -> None:
        logger = self.get_logger()
        for action in actions:
            if isinstance(action, protocol.PublishInputs):
                self._publish_step(action)
            elif isinstance(action, protocol.ResendInputs):
                self._resend_inputs(action.robot_id)
            elif isinstance(action, protocol.AcceptCommand):
                self._record(topics.cmd_vel(action.robot_id), command_msg, action.step)
            elif isinstance(action, protocol.StepApplied):
                self._after_step(action.commands)
            elif isinstance(action, protocol.DeclaredFailed):
                logger.error(f"robot {action.robot_id} {action.why}: declared failed at step {self.world.step}; "
                             "it stops and stays an obstacle")
            elif isinstance(action, protocol.Rejoined):
                self.outputs.rejoined(action.robot_id, action.step)
                logger.info(f"robot {action.robot_id} rejoined at step {action.step}")
            elif isinstance(action, protocol.StartRealtime):
                self._tick_timer = self.create_timer(
                    self.dt_s, lambda: self._execute(self.lockstep.on_realtime_tick()), clock=self._steady)
            elif isinstance(action, protocol.EndRun):
                self._end_run()
            elif isinstance(action, protocol.WriteOutputs):
                self.write_outputs()
            elif isinstance(action, protocol.Log):
                log_line(logger, action.level, action.message)
            elif isinstance(action, protocol.Drop):
                self.rejections.drop(action.what, action.reason)

    def _publish_step(self, inputs: protocol.PublishInputs) -> None:
        """Publish step k's clock, sensor readings, link table and announcement, all stamped t_k."""
        self.step_times.mark(self.deliveries)
        if inputs.step == 1:
            self.clock_subscribers = self._clock_pub.get_subscription_count()
        sent = self._sent = codecs.encode_step_inputs(inputs.step, self.dt_s, self.ids, inputs.gps, inputs.detections, inputs.links)
        self._clock_pub.publish(sent.clock)
        for i in self.ids:
            if i in sent.gps:
                self._gps_pub[i].publish(sent.gps[i])
                self._detections_pub[i].publish(sent.detections[i])
            self._reception_pub[i].publish(sent.receptions[i])
        self._links_pub.publish(sent.links)
        self._step_pub.publish(sent.step)

    def _resend_inputs(self, robot_id: int) -> None:
        """Re-send the step's inputs to ``robot_id`` (a live one's, that is) and the link table."""
        if (sent := self._sent) is not None:
            if robot_id in sent.gps:
                for pub, msgs in ((self._gps_pub, sent.gps), (self._detections_pub, sent.detections),
                                  (self._reception_pub, sent.receptions)):
                    pub[robot_id].publish(msgs[robot_id])
            self._links_pub.publish(sent.links)

    def _after_step(self, commands: Mapping[int, Command]) -> None:
        """Log, publish and keep the step just applied, then go on (a plain next step's inputs first: world_lockstep.py)."""
        self.trajectory.step_done(commands)
        following = self.lockstep.next_step()
        if len(following) == 1 and isinstance(following[0], protocol.PublishInputs):
            self._execute(following)
            following = []
        self.watch.drain()
        self._publish_watch()
        self.disk.after_step()
        if self.world.step % LOG_EVERY_STEPS == 0:
            self.get_logger().info(format_heartbeat(self.world, self.mode_counts(), self.checkpoints.last_step == self.world.step))
        if self.disk.write_error:
            self._stop_on_write_error()
        else:
            self._execute(following)

    def _publish_watch(self) -> None:
        modes = self.mode_counts()
        watch = world_watch(self.world, self._radii, self.scenario.formation.radius_m, self.outputs.cells, self.outputs.goals,
                            modes, self._extended)
        for topic, msg in watch.items():
            self._watch_pubs[topic].publish(msg)
            self._record(topic, msg, self.world.step)
        if self.progress:
            print(format_progress(self.world.t_s, modes, float(self.world.last_clearance.min_clearance_m)), flush=True)

    def _stop_on_write_error(self) -> None:
        """End the run at once: the run folder takes no more writes; what is on disk stays readable."""
        why = self.disk.stopped_line()
        self.get_logger().error(why)
        print(format_stopped(why), flush=True)
        self._shutdown_pub.publish(codecs.encode_step(self.world.step, self.dt_s))
        self.disk.give_up()
        self._execute(self.lockstep.stop(exit_code=1))

    def mode_counts(self) -> Counter:
        """Return the robots per mode, as last reported (``failed`` for robots the world failed)."""
        return self.outputs.mode_counts(self.world.live_ids)

    def _end_run(self) -> None:
        self.watch.drain()
        summary = json_ready(self.world.metrics.summary())
        message = summary_message(summary)
        self._summary_pub.publish(message)
        self._record(topics.WORLD_SUMMARY, message, self.world.step)
        self._shutdown_pub.publish(codecs.encode_step(self.world.step, self.dt_s))
        self.get_logger().info(f"run ended at t = {self.world.t_s:.2f} s ({self.world.step} steps): "
                               f"{summary['collisions']} collisions, min clearance {summary['min_clearance_m']}")

    def _on_output(self, name: str, robot_id: int, raw: bytes) -> None:
        self.deliveries["watch"] += 1
        self.watch.put(name, robot_id, raw)

    def _decode_output(self, name: str, robot_id: int, raw: bytes) -> object | None:
        """Return a robot's serialised watch output as its record, or None (dropped with a warning)."""
        record = codecs.decode_watch_output(name, raw, robot_id, self.dt_s, self._specs[robot_id].dynamics)
        return None if dropped(self.rejections, record, f"{name.replace('_', ' ')} of robot {robot_id}") else record

    def _record_output(self, name: str, robot_id: int, raw: bytes, step: int) -> None:
        self.recorder.write_serialized(getattr(topics, name)(robot_id), WATCH_TYPES[name], raw, step_stamp_ns(step, self.dt_s))

    def _record(self, topic: str, msg: object, step: int) -> None:
        """Record ``msg`` on ``topic`` stamped t_step (the step it answers or, for the world's, its step)."""
        if self.recorder is not None:
            self.recorder.write(topic, msg, step_stamp_ns(step, self.dt_s))

    def close_recording(self) -> None:
        """Close the recording (complete and readable); safe to call twice."""
        self.disk.close()

    def trajectories(self) -> dict[str, np.ndarray]:
        """Return the run so far: the truth per step (T+1), the applied commands and estimates (T)."""
        return self.disk.trajectories()

    def write_outputs(self, interrupted: bool = False) -> Path:
        """Write ``metrics.json`` (+ ``metrics.md``) and ``trajectories.npz`` once; return the folder."""
        if not self.disk.written:
            self.watch.drain()
            if not self.disk.write_final(interrupted):
                self.get_logger().error(self.disk.final_failed_line())
                print(format_stopped(self.disk.write_error), flush=True)
                self.lockstep.exit_code = 1
            if self.world.step:
                self.get_logger().info(self.disk.cost_line(time.monotonic() - self.lockstep.run_started_s))
            self.step_times.write(self.deliveries, self.clock_subscribers, self.world.step)
            self.close_recording()
        return self.run_dir


def main(args: list[str] | None = None) -> int:
    """Run the world node until the run ends; exit 0, 2 on a bad scenario, 3 if the run never started."""

    def interrupted(nodes: list[WorldNode]) -> None:
        for node in nodes:
            folder = node.write_outputs(interrupted=True)
            print(f"world: interrupted at step {node.world.step}; wrote {folder / 'metrics.json'}", file=sys.stderr)

    def close(nodes: list[WorldNode]) -> None:
        for node in nodes:
            node.close_recording()

    profiler = start_cprofile()  # ENCIRCLE_CPROFILE_DIR: where the world's serial time goes (bench)
    try:
        return run_nodes(sys.argv if args is None else args, lambda: [WorldNode()], "world_node",
                         (ScenarioError, ValueError), on_interrupt=interrupted, on_exit=close)
    finally:
        dump_cprofile(profiler, "world")


if __name__ == "__main__":
    sys.exit(main())
