"""The world node: the ``World`` core behind ROS 2 topics, stepping in lockstep with the robots.

A thin adapter (docs/architecture.md, "One time step k"). The protocol (start-up, step k,
deadlines, rejoin, end) is ``WorldLockstep`` (``world_lockstep.py``, no ROS): the node decodes each message, hands the
record to it from subscription callbacks and a 50 ms timer on the steady clock, and carries out
the actions it returns; no callback ever blocks. ``TrajectoryLog`` (``trajectory_log.py``, as
the harness's) collects what ``trajectories.npz`` holds.

On disk during the run (``run_on_disk.py``, docs/recordings.md): the recording is flushed every
step, and every ``checkpoint_steps`` steps (default 50) a checkpoint replaces ``metrics.json``
and ``trajectories.npz``. A write that fails (a full disk) ends the run at once: the robots
get the shutdown order, the reason goes to stdout (``format_stopped``) and the log, exit status 1.

Recording (``record``, default on): the run folder's ``recording/`` (MCAP, ``recording.py``)
holds what the world publishes (truth, markers, metrics, summary) and what it receives from
the robots (cmd_vel, estimate, target_estimate, goal, cell, mode, cell_stages), each stamped
with its step's sim time; at the end the world waits (at most ``FINISH_LINGER_S``) for every
live robot's outputs of the last step, and the recording is closed on interruption too. The
robots' watch outputs arrive serialised, are recorded as those bytes (as ``ros2 bag record``
does) and are decoded only after the next step's inputs went out (``_after_step``).

No node sets ``use_sim_time``: stamps are t_k from the step and deadlines use the steady
clock, so nothing subscribes to ``/clock`` (which the world still publishes, for tools).

Run: ``python -m encircle_world.world_node --ros-args -p scenario:=<path|name> -p out:=<dir>``
(or ``ros2 run encircle_world world_node ...``).
"""

from __future__ import annotations

import sys
import time
from collections import Counter, deque
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from encircle_msgs_py.codecs import Rejection
from encircle_msgs_py.node_runtime import (
    SPIN_SLICE_S,
    StopRequest,
    declare_float,
    make_executor,
    publisher_count,
    spin_until,
)
from encircle_msgs_py.records import Command, Reception
from encircle_msgs_py.rejections import WARN_PERIOD_S, RejectionLog
from encircle_msgs_py.scenario import Scenario, ScenarioError, load_scenario
from encircle_msgs_py.step_profile import StepProfile, cpu_s, dump_cprofile, profile_dir, start_cprofile
from geometry_msgs.msg import PointStamped, PolygonStamped, PoseArray, PoseWithCovarianceStamped, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Header, String
from visualization_msgs.msg import MarkerArray

from encircle_msgs_py import codecs, qos, topics

from .checkpoint import CHECKPOINT_STEPS, CheckpointSchedule
from .metrics import json_ready
from .recording import RECORDING_DIR, Recorder, ros_type_name, step_stamp_ns, summary_message, world_watch
from .robot_outputs import RobotOutputs
from .run_files import default_run_dir, write_scenario
from .run_on_disk import RunOnDisk
from .status_lines import format_progress, format_stopped
from .trajectory_log import TrajectoryLog
from .world import World
from .world_lockstep import (
    COMMAND_TIMEOUT_S,
    START_TIMEOUT_S,
    AcceptCommand,
    DeclaredFailed,
    Drop,
    EndRun,
    Log,
    PublishInputs,
    Rejoined,
    ResendInputs,
    StartRealtime,
    StepApplied,
    WorldLockstep,
    WriteOutputs,
)

TICK_S = 0.05  # deadlines only: steps are driven by the commands
WATCH_OUTPUTS = {"estimate": PoseWithCovarianceStamped, "target_estimate": PoseWithCovarianceStamped,
                 "goal": PointStamped, "cell": PolygonStamped, "mode": String, "cell_stages": MarkerArray}
LOG_EVERY_STEPS = 50


class WorldNode(Node):
    """The world of one run (module docstring)."""

    def __init__(self, scenario: Scenario | None = None, **node_kwargs) -> None:
        super().__init__("world", **node_kwargs)
        path = self.declare_parameter("scenario", "default").value
        seed = int(self.declare_parameter("seed", -1).value)
        out = str(self.declare_parameter("out", "").value)
        self.command_timeout_s = declare_float(self, "command_timeout_s", COMMAND_TIMEOUT_S)
        self.start_timeout_s = declare_float(self, "start_timeout_s", START_TIMEOUT_S)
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
        if record and (self.run_dir / RECORDING_DIR).exists():
            # The launcher refuses such a folder first; started alone, the world refuses it too
            # rather than mixing its files with an earlier run's.
            raise ValueError(f"out {self.run_dir}: holds an earlier run's {RECORDING_DIR}/; "
                             "name a new folder (encircle run --force replaces one)")
        if not (self.run_dir / "scenario.yaml").exists():
            write_scenario(self.run_dir, scenario)
        self._specs = {i: scenario.robot(i) for i in self.ids}
        self._radii = {i: s.radius_m for i, s in self._specs.items()}
        self._extended = {o.id: np.asarray(o.polygon_m, dtype=float) for o in scenario.extended_obstacles}
        n = len(self.ids)
        self.recorder = Recorder(self.run_dir) if record else None
        self.rejections = RejectionLog(self.get_logger().warning, WARN_PERIOD_S)

        # Every name relative: the world lives in its team's namespace (``-r __ns:=/team_a``; default /).
        here = topics.relative
        self._clock_pub = self.create_publisher(ClockMsg, here(topics.CLOCK), qos.SENSOR)
        self._gps_pub = {i: self.create_publisher(PoseWithCovarianceStamped, here(topics.gps(i)), qos.SENSOR)
                         for i in self.ids}
        self._detections_pub = {i: self.create_publisher(DiagnosticArray, here(topics.detections(i)), qos.SENSOR)
                                for i in self.ids}
        self._links_pub = self.create_publisher(DiagnosticArray, here(topics.RADIO_LINKS), qos.SENSOR)
        self._reception_pub = {i: self.create_publisher(DiagnosticArray, here(topics.reception(i)), qos.SENSOR)
                               for i in self.ids}
        self._step_pub = self.create_publisher(Header, here(topics.WORLD_STEP), qos.STEP)
        self._truth_pub = self.create_publisher(PoseArray, here(topics.WORLD_TRUTH), qos.WATCH)
        self._markers_pub = self.create_publisher(MarkerArray, here(topics.WORLD_MARKERS), qos.LATCHED)
        self._metrics_pub = self.create_publisher(DiagnosticArray, here(topics.WORLD_METRICS), qos.WATCH)
        self._summary_pub = self.create_publisher(String, here(topics.WORLD_SUMMARY), qos.LATCHED)
        self._shutdown_pub = self.create_publisher(Header, here(topics.ROBOTS_SHUTDOWN), qos.LATCHED)
        self._ready_sub = self.create_subscription(Header, here(topics.ROBOT_READY), self._on_ready, qos.READY(n))
        self._cmd_sub = {i: self.create_subscription(TwistStamped, here(topics.cmd_vel(i)),
                                                     lambda m, i=i: self._on_command(i, m), qos.COMMAND)
                         for i in self.ids}
        # The watch outputs come in serialised and wait in a queue: the world records the bytes
        # as they came (no decode and re-encode) and decodes them after the next step's inputs
        # went out, off the lockstep's critical path (``_drain_outputs``).
        self._pending_outputs: deque[tuple[str, int, bytes]] = deque()
        self._watch_types = {name: ros_type_name(kind()) for name, kind in WATCH_OUTPUTS.items()}
        for i in self.ids:
            for name, kind in WATCH_OUTPUTS.items():
                self.create_subscription(kind, here(getattr(topics, name)(i)),
                                         lambda m, i=i, name=name: self._on_output(name, i, m), qos.WATCH,
                                         raw=True)
        self.deliveries: Counter[str] = Counter()  # messages handed to the subscriptions, by kind
        if self.recorder is not None:
            # Every robot topic's connection before the run, so that no step pays for its first message.
            produced = {name: t for name, t in self._watch_types.items()
                        if name != "cell_stages" or self.cell_stage_steps > 0}
            for i in self.ids:
                self.recorder.open_topic(topics.cmd_vel(i), ros_type_name(TwistStamped()))
                for name, type_name in produced.items():
                    self.recorder.open_topic(getattr(topics, name)(i), type_name)

        self.lockstep = WorldLockstep(self.world, command_timeout_s=self.command_timeout_s,
                                      start_timeout_s=self.start_timeout_s, realtime=self.realtime)
        self._step_wall_s: list[float] = []  # perf_counter time each step's inputs went out
        self._step_cpu_s: list[float] = []  # and the process's CPU time then
        self._step_deliveries: list[dict[str, int]] = []  # and the deliveries so far
        self.clock_subscribers = 0  # /clock readers in the graph at step 1 (each takes one message a step)
        self._step_inputs: dict[int, tuple] = {}  # robot → (gps, detections, reception) messages of the step
        self._links_msg = None
        self.trajectory = TrajectoryLog(self.world)
        # What the robots published, for markers, progress and trajectories.npz.
        self.outputs = RobotOutputs(self.ids, self.trajectory, self.cell_stage_steps, self.realtime)
        self.disk = RunOnDisk(self.run_dir, self.world, self.trajectory, self.checkpoints, self.recorder)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(TICK_S, self._on_tick, clock=steady)
        self._steady = steady
        self._tick_timer = None  # real time: the step timer, from the start of the run
        self.get_logger().info(f"world up: scenario {scenario.name!r}, seed {scenario.seed}, {n} robots, "
                               f"{'real time' if self.realtime else 'lockstep'}; run folder {self.run_dir}")

    # What the lockstep knows, as the node's attributes (tests and the launcher read them).
    finished = property(lambda self: self.lockstep.finished)
    exit_code = property(lambda self: self.lockstep.exit_code)
    rejoin_commands_ignored = property(lambda self: self.lockstep.rejoin_commands_ignored)

    # -- messages in: decode, hand the record to the lockstep ------------------------------------------

    def _on_ready(self, msg: Header) -> None:
        self.deliveries["ready"] += 1
        robot_id = codecs.decode_ready(msg, self.ids)
        if not self._rejected(robot_id, "ready"):
            self._execute(self.lockstep.on_ready(robot_id, codecs.nanoseconds_from_stamp(msg.stamp)))

    def _on_command(self, robot_id: int, msg: TwistStamped) -> None:
        self.deliveries["commands"] += 1
        command = codecs.decode_command(msg, robot_id, self.dt_s, self._specs[robot_id].dynamics)
        if not self._rejected(command, f"cmd_vel of robot {robot_id}"):
            self._execute(self.lockstep.on_command(robot_id, command), command_msg=msg)

    def _on_tick(self) -> None:
        self._drain_outputs()  # the finish waits for every robot's last outputs (all_heard)
        self._execute(self.lockstep.on_tick(self._unmatched, self.outputs.all_heard))

    def _on_realtime_tick(self) -> None:
        self._execute(self.lockstep.on_realtime_tick())

    def _unmatched(self) -> list[str]:
        """Return what still keeps the run from starting (empty when every peer is matched)."""
        missing = [f"robot {i} not ready" for i in self.ids if i not in self.lockstep.ready]
        for i in self.ids:
            if self._gps_pub[i].get_subscription_count() < 1:
                missing.append(f"{topics.gps(i)} has no subscriber")
            if self._detections_pub[i].get_subscription_count() < 1:
                missing.append(f"{topics.detections(i)} has no subscriber")
            if self._reception_pub[i].get_subscription_count() < 1:
                missing.append(f"{topics.reception(i)} has no subscriber")
            if publisher_count(self, self._cmd_sub[i]) < 1:
                missing.append(f"{topics.cmd_vel(i)} has no publisher")
        return missing

    # -- actions out ----------------------------------------------------------------------------------

    def _execute(self, actions: list, command_msg: TwistStamped | None = None) -> None:
        logger = self.get_logger()
        for action in actions:
            if isinstance(action, PublishInputs):
                self._publish_step(action)
            elif isinstance(action, ResendInputs):
                self._resend_inputs(action.robot_id)
            elif isinstance(action, AcceptCommand):
                self._log_output(action.robot_id, "cmd_vel", command_msg, action.step)
            elif isinstance(action, StepApplied):
                self._after_step(action.commands)
            elif isinstance(action, DeclaredFailed):
                logger.error(f"robot {action.robot_id} {action.why}: declared failed at step {self.world.step}; "
                             "it stops and stays an obstacle")
            elif isinstance(action, Rejoined):
                self.outputs.rejoined(action.robot_id, action.step)
                logger.info(f"robot {action.robot_id} rejoined at step {action.step}")
            elif isinstance(action, StartRealtime):
                self._tick_timer = self.create_timer(self.dt_s, self._on_realtime_tick, clock=self._steady)
            elif isinstance(action, EndRun):
                self._end_run()
            elif isinstance(action, WriteOutputs):
                self.write_outputs()
            elif isinstance(action, Log):
                self._log_line(action)
            elif isinstance(action, Drop):
                self.rejections.drop(action.what, action.reason)

    def _log_line(self, line: Log) -> None:
        # One call site per severity: rclpy's logger refuses a call site whose severity changes.
        if line.level == "error":
            self.get_logger().error(line.message)
        elif line.level == "warning":
            self.get_logger().warning(line.message)
        elif line.level == "info":
            self.get_logger().info(line.message)
        else:
            self.get_logger().debug(line.message)

    def _publish_step(self, inputs: PublishInputs) -> None:
        """Publish step k's clock, sensor readings, link table and announcement, all stamped t_k."""
        k = inputs.step
        self._step_wall_s.append(time.perf_counter())
        self._step_cpu_s.append(cpu_s())
        self._step_deliveries.append(dict(self.deliveries))
        if k == 1:
            self.clock_subscribers = self._clock_pub.get_subscription_count()
        self._clock_pub.publish(codecs.encode_clock(codecs.sim_time_s(k, self.dt_s)))
        self._step_inputs = {}
        for i in self.ids:
            # Each robot's radio is told whom it hears, and nothing of the others' links.
            reception = codecs.encode_reception(Reception.of(inputs.links, i))
            if i in inputs.gps:
                self._step_inputs[i] = (codecs.encode_gps_fix(inputs.gps[i]),
                                        codecs.encode_detections(inputs.detections[i]), reception)
                self._gps_pub[i].publish(self._step_inputs[i][0])
                self._detections_pub[i].publish(self._step_inputs[i][1])
            self._reception_pub[i].publish(reception)
        self._links_msg = codecs.encode_link_table(inputs.links)
        self._links_pub.publish(self._links_msg)
        self._step_pub.publish(codecs.encode_step(k, self.dt_s))

    def _resend_inputs(self, robot_id: int) -> None:
        gps, detections, reception = self._step_inputs.get(robot_id, (None, None, None))
        for pub, msg in ((self._gps_pub[robot_id], gps), (self._detections_pub[robot_id], detections),
                         (self._reception_pub[robot_id], reception), (self._links_pub, self._links_msg)):
            if msg is not None:
                pub.publish(msg)

    def _after_step(self, commands: Mapping[int, Command]) -> None:
        """Log, publish and keep the step just applied; then the lockstep goes on (or the run stops).

        When the next step simply starts, its inputs go out first: the robots compute step k + 1
        while the world decodes and records step k's outputs, publishes its watch topics and
        flushes the recording (none of which changes what step k + 1's inputs hold). Otherwise
        (the run ends, a robot rejoins) everything of step k comes first, as before.
        """
        self.trajectory.step_done(commands)
        following = self.lockstep.next_step()
        if len(following) == 1 and isinstance(following[0], PublishInputs):
            self._execute(following)
            following = []
        self._drain_outputs()
        self._publish_watch()
        self.disk.after_step()
        if self.world.step % LOG_EVERY_STEPS == 0:  # a heartbeat in world.log, for whoever reads it later
            saved = " (checkpoint written)" if self.checkpoints.last_step == self.world.step else ""
            self.get_logger().info(f"step {self.world.step} done (t = {self.world.t_s:.1f} s){saved}: "
                                   f"{dict(sorted(self.mode_counts().items()))}, min clearance "
                                   f"{float(self.world.last_clearance.min_clearance_m):.2f} m")
        if self.disk.write_error:
            self._stop_on_write_error()
        else:
            self._execute(following)

    # -- what the world publishes after a step ------------------------------------------------------

    def _publish_watch(self) -> None:
        modes = self.mode_counts()
        watch = world_watch(self.world, self._radii, self.scenario.formation.radius_m, self.outputs.cells, self.outputs.goals,
                            modes, self._extended)
        publishers = {topics.WORLD_TRUTH: self._truth_pub, topics.WORLD_MARKERS: self._markers_pub,
                      topics.WORLD_METRICS: self._metrics_pub}
        stamp_ns = step_stamp_ns(self.world.step, self.dt_s)
        for topic, msg in watch.items():
            publishers[topic].publish(msg)
            self._log(topic, msg, stamp_ns)
        if self.progress:
            print(format_progress(self.world.t_s, modes, float(self.world.last_clearance.min_clearance_m)), flush=True)

    def _stop_on_write_error(self) -> None:
        """End the run at once: the run folder takes no more writes; what is on disk stays readable."""
        why = (f"the run folder stopped taking writes at step {self.world.step}: {self.disk.write_error}; "
               f"run stopped, metrics.json holds step {self.checkpoints.last_step} (the last checkpoint)")
        self.get_logger().error(why)
        print(format_stopped(why), flush=True)
        self._shutdown_pub.publish(codecs.encode_step(self.world.step, self.dt_s))
        self.disk.written = True  # a final write would fail too, or leave a half file: keep the checkpoint
        self.disk.close()
        self._execute(self.lockstep.stop(exit_code=1))

    def mode_counts(self) -> Counter:
        """Return the robots per mode, as last reported (``failed`` for robots the world failed)."""
        return self.outputs.mode_counts(self.world.live_ids)

    def _end_run(self) -> None:
        self._drain_outputs()
        summary = json_ready(self.world.metrics.summary())
        message = summary_message(summary)
        self._summary_pub.publish(message)
        self._log(topics.WORLD_SUMMARY, message, step_stamp_ns(self.world.step, self.dt_s))
        self._shutdown_pub.publish(codecs.encode_step(self.world.step, self.dt_s))
        self.get_logger().info(f"run ended at t = {self.world.t_s:.2f} s ({self.world.step} steps): "
                               f"{summary['collisions']} collisions, min clearance {summary['min_clearance_m']}")

    # -- the robots' watch topics -------------------------------------------------------------------

    def _rejected(self, record: object, what: str) -> bool:
        """Drop a rejected message with a per-topic throttled warning (``RejectionLog``)."""
        if isinstance(record, Rejection):
            self.rejections.drop(what, record.reason)
            return True
        return False

    def _on_output(self, name: str, robot_id: int, raw: bytes) -> None:
        """Queue a robot's serialised watch output for ``_drain_outputs``; nothing else on the critical path."""
        self.deliveries["watch"] += 1
        self._pending_outputs.append((name, robot_id, raw))

    def _drain_outputs(self) -> None:
        """Decode, note and record every queued watch output, in arrival order (a mode's step is its count)."""
        while self._pending_outputs:
            name, robot_id, raw = self._pending_outputs.popleft()
            self._take_output(name, robot_id, raw)

    def _take_output(self, name: str, robot_id: int, raw: bytes) -> None:
        """Decode a robot's watch output, note it (``RobotOutputs``) and record its bytes stamped with its step."""
        msg = deserialize_message(raw, WATCH_OUTPUTS[name])
        if name == "estimate":
            record = codecs.decode_estimate(msg, robot_id, self.dt_s, self._specs[robot_id].dynamics)
        elif name == "mode":
            record = codecs.decode_mode(msg)
        else:
            record = getattr(codecs, f"decode_{name}")(msg, robot_id, self.dt_s)
        if not self._rejected(record, f"{name.replace('_', ' ')} of robot {robot_id}"):
            if name == "mode":
                self.world.metrics.smoothness.record_mode(robot_id, record.mode)  # mode_switches_per_10s
            step = self.outputs.add(name, robot_id, record)
            if self.recorder is not None:
                self.recorder.write_serialized(getattr(topics, name)(robot_id), self._watch_types[name], raw,
                                               step_stamp_ns(step, self.dt_s))

    # -- the recording -------------------------------------------------------------------------------

    def _log(self, topic: str, msg: object, stamp_ns: int) -> None:
        if self.recorder is not None:
            self.recorder.write(topic, msg, stamp_ns)

    def _log_output(self, robot_id: int, name: str, msg: object, step: int) -> None:
        """Record a robot's output of step ``step`` on its topic, stamped t_step."""
        self._log(getattr(topics, name)(robot_id), msg, step_stamp_ns(step, self.dt_s))

    def close_recording(self) -> None:
        """Close the recording (complete and readable); safe to call twice."""
        self.disk.close()

    # -- the run folder ------------------------------------------------------------------------------

    def trajectories(self) -> dict[str, np.ndarray]:
        """Return the run so far: the truth per step (T+1), the applied commands and estimates (T)."""
        return self.disk.trajectories()

    def write_outputs(self, interrupted: bool = False) -> Path:
        """Write ``metrics.json`` (+ ``metrics.md``) and ``trajectories.npz`` once; return the folder."""
        if self.disk.written:
            return self.run_dir
        self._drain_outputs()
        if not self.disk.write_final(interrupted):
            self.get_logger().error(f"could not write the run's final files: {self.disk.write_error}; "
                                    f"metrics.json holds step {self.checkpoints.last_step} (the last checkpoint)")
            print(format_stopped(self.disk.write_error), flush=True)
            self.lockstep.exit_code = 1
        if self.world.step:
            self.get_logger().info(self.disk.cost_line(time.monotonic() - self.lockstep.run_started_s))
        folder = profile_dir()
        if folder is not None:  # for the benchmark: when each step began, on the wall clock
            self._step_wall_s.append(time.perf_counter())
            self._step_cpu_s.append(cpu_s())
            self._step_deliveries.append(dict(self.deliveries))
            StepProfile("world").write(folder, step_start_s=self._step_wall_s, step_start_cpu_s=self._step_cpu_s,
                                       step_deliveries=self._step_deliveries, clock_subscribers=self.clock_subscribers,
                                       steps=self.world.step)
        self.close_recording()
        return self.run_dir


def main(args: list[str] | None = None) -> int:
    """Run the world node until the run ends; exit 0, 2 on a bad scenario, 3 if the run never started."""
    stop = StopRequest().install()
    rclpy.init(args=sys.argv if args is None else args, signal_handler_options=SignalHandlerOptions.NO)
    node: WorldNode | None = None
    executor = None
    code = 0
    profiler = start_cprofile()  # ENCIRCLE_CPROFILE_DIR: where the world's serial time goes (bench)
    try:
        node = WorldNode()
        executor = make_executor()
        executor.add_node(node)
        spin_until(executor, lambda: stop.requested or node.finished, slice_s=SPIN_SLICE_S)
        if stop.requested:
            raise KeyboardInterrupt
        code = node.exit_code
    except (KeyboardInterrupt, ExternalShutdownException):
        if node is not None:
            folder = node.write_outputs(interrupted=True)
            print(f"world: interrupted at step {node.world.step}; wrote {folder / 'metrics.json'}",
                  file=sys.stderr)
    except (ScenarioError, ValueError) as err:
        print(f"world_node: {err}", file=sys.stderr)
        code = 2
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.close_recording()
            node.destroy_node()
        rclpy.try_shutdown()
        dump_cprofile(profiler, "world")
    return code


if __name__ == "__main__":
    sys.exit(main())
