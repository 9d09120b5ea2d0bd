"""The world node: the ``World`` core behind ROS 2 topics, stepping in lockstep with the robots.

A thin adapter (docs/architecture.md, "One time step k"). The protocol below is
``WorldLockstep`` (``world_lockstep.py``, no ROS): the node decodes each message, hands the
record to it from subscription callbacks and a 50 ms timer on the steady clock, and carries out
the actions it returns; no callback ever blocks. ``TrajectoryLog`` (``trajectory_log.py``, as
the harness's) collects what ``trajectories.npz`` holds.

1. Start-up: wait (``start_timeout_s``) until every robot announced ready on
   ``/robots/ready`` and the world's own per-robot topics are matched.
2. Step k: publish ``/clock`` = t_k, each live robot's gps and detections, each robot's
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

On disk during the run (docs/recordings.md): the recording is flushed at the end of every step,
and every ``checkpoint_steps`` steps (default 50) ``metrics.json`` (``"interrupted"``,
``"last_completed_step"``) and ``trajectories.npz`` are replaced atomically, so a world killed
mid-run leaves the run up to its last checkpoint and a recording up to its last step. A write
that fails (a full disk) ends the run at once: the robots get the shutdown order, the reason
goes to stdout (``launcher.format_stopped``) and the log, the exit status is 1.

Recording (``record``, default on): the run folder's ``recording/`` (MCAP, ``recording.py``)
holds what the world publishes (truth, markers, metrics, summary) and what it receives from
the robots (cmd_vel, estimate, target_estimate, goal, cell, mode, cell_stages), each stamped
with its step's sim time; at the end the world waits (at most ``FINISH_LINGER_S``) for every
live robot's outputs of the last step, and the recording is closed on interruption too.

Run: ``python -m encircle_world.world_node --ros-args -p scenario:=<path|name> -p out:=<dir>``
(or ``ros2 run encircle_world world_node ...``).
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from encircle_msgs_py.codecs import CellPolygon, GoalPoint, Rejection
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
from encircle_msgs_py.step_profile import StepProfile, cpu_s, profile_dir
from geometry_msgs.msg import PointStamped, PolygonStamped, PoseArray, PoseWithCovarianceStamped, TwistStamped
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Header, String
from visualization_msgs.msg import MarkerArray

from encircle_msgs_py import codecs, qos, topics

from .checkpoint import CHECKPOINT_STEPS, CheckpointSchedule
from .metrics import json_ready
from .recording import RECORDING_DIR, Recorder, step_stamp_ns, summary_message, wants_cell_stages, world_watch
from .run_files import default_run_dir, write_metrics, write_scenario, write_trajectories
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
        self.write_error = ""  # why the run folder stopped taking writes (a full disk), if it did
        self._flush_s = 0.0  # wall time spent putting the recording on disk at each step's end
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
        self._output_steps: dict[tuple[int, str], int] = {}  # (robot, output) → last step recorded
        self._mode_counts: Counter[int] = Counter()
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
        for i in self.ids:
            self.create_subscription(PoseWithCovarianceStamped, here(topics.estimate(i)),
                                     lambda m, i=i: self._on_estimate(i, m), qos.WATCH)
            self.create_subscription(PoseWithCovarianceStamped, here(topics.target_estimate(i)),
                                     lambda m, i=i: self._on_target_estimate(i, m), qos.WATCH)
            self.create_subscription(PointStamped, here(topics.goal(i)), lambda m, i=i: self._on_goal(i, m), qos.WATCH)
            self.create_subscription(PolygonStamped, here(topics.cell(i)), lambda m, i=i: self._on_cell(i, m), qos.WATCH)
            self.create_subscription(String, here(topics.mode(i)), lambda m, i=i: self._on_mode(i, m), qos.WATCH)
            self.create_subscription(MarkerArray, here(topics.cell_stages(i)), lambda m, i=i: self._on_cell_stages(i, m),
                                     qos.WATCH)

        self.lockstep = WorldLockstep(self.world, command_timeout_s=self.command_timeout_s,
                                      start_timeout_s=self.start_timeout_s, realtime=self.realtime)
        self._step_wall_s: list[float] = []  # perf_counter time each step's inputs went out
        self._step_cpu_s: list[float] = []  # and the process's CPU time then
        self._step_inputs: dict[int, tuple] = {}  # robot → (gps, detections, reception) messages of the step
        self._links_msg = None
        self._written = False
        # What the robots published, for markers, progress and trajectories.npz.
        self._modes: dict[int, str] = {}
        self._cells: dict[int, np.ndarray] = {}
        self._goals: dict[int, np.ndarray] = {}
        self._last_estimate_step: dict[int, int] = {}
        self.trajectory = TrajectoryLog(self.world)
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
        robot_id = codecs.decode_ready(msg, self.ids)
        if not self._rejected(robot_id, "ready"):
            self._execute(self.lockstep.on_ready(robot_id, codecs.nanoseconds_from_stamp(msg.stamp)))

    def _on_command(self, robot_id: int, msg: TwistStamped) -> None:
        command = codecs.decode_command(msg, robot_id, self.dt_s, self._specs[robot_id].dynamics)
        if not self._rejected(command, f"cmd_vel of robot {robot_id}"):
            self._execute(self.lockstep.on_command(robot_id, command), command_msg=msg)

    def _on_tick(self) -> None:
        self._execute(self.lockstep.on_tick(self._unmatched, self._outputs_heard))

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
                self._mode_counts[action.robot_id] = action.step  # its next mode answers this step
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
        """Log, publish and keep the step just applied; then the lockstep goes on (or the run stops)."""
        self.trajectory.step_done(commands)
        self._publish_watch()
        self._keep_on_disk()
        if self.world.step % LOG_EVERY_STEPS == 0:  # a heartbeat in world.log, for whoever reads it later
            saved = " (checkpoint written)" if self.checkpoints.last_step == self.world.step else ""
            self.get_logger().info(f"step {self.world.step} done (t = {self.world.t_s:.1f} s){saved}: "
                                   f"{dict(sorted(self.mode_counts().items()))}, min clearance "
                                   f"{float(self.world.last_clearance.min_clearance_m):.2f} m")
        if self.write_error:
            self._stop_on_write_error()
        else:
            self._execute(self.lockstep.next_step())

    # -- what the world publishes after a step ------------------------------------------------------

    def _publish_watch(self) -> None:
        modes = self.mode_counts()
        watch = world_watch(self.world, self._radii, self.scenario.formation.radius_m, self._cells, self._goals,
                            modes, self._extended)
        publishers = {topics.WORLD_TRUTH: self._truth_pub, topics.WORLD_MARKERS: self._markers_pub,
                      topics.WORLD_METRICS: self._metrics_pub}
        stamp_ns = step_stamp_ns(self.world.step, self.dt_s)
        for topic, msg in watch.items():
            publishers[topic].publish(msg)
            self._log(topic, msg, stamp_ns)
        if self.progress:
            print(format_progress(self.world.t_s, modes, float(self.world.last_clearance.min_clearance_m)), flush=True)

    def _keep_on_disk(self) -> None:
        """Flush the recording (every step) and write a checkpoint when one is due (``checkpoint.py``)."""
        if self.recorder is not None:
            flush_started_s = time.perf_counter()
            self.recorder.flush()
            self._flush_s += time.perf_counter() - flush_started_s
            if self.recorder.error is not None:
                self.write_error = f"{self.recorder.path}: {self.recorder.error.strerror or self.recorder.error}"
                return
        started_s = time.perf_counter()
        if not self.world.done and self.checkpoints.due(self.world.step, started_s):
            try:
                self.write_checkpoint()
            except OSError as err:
                self.write_error = f"{self.run_dir}: {err.strerror or err} (writing a checkpoint)"
                return
            self.checkpoints.done(self.world.step, started_s, time.perf_counter())

    def write_checkpoint(self) -> None:
        """Write metrics.json (``"interrupted"``, ``"last_completed_step"``) and trajectories.npz of the run so far.

        Each file replaces the last atomically: a crash leaves the previous checkpoint whole.
        """
        summary = self.world.metrics.summary()
        summary.update({"interrupted": True, "last_completed_step": self.world.step})
        write_metrics(self.run_dir, summary)
        write_trajectories(self.run_dir, compressed=False, **self.trajectories())

    def _stop_on_write_error(self) -> None:
        """End the run at once: the run folder takes no more writes; what is on disk stays readable."""
        why = (f"the run folder stopped taking writes at step {self.world.step}: {self.write_error}; "
               f"run stopped, metrics.json holds step {self.checkpoints.last_step} (the last checkpoint)")
        self.get_logger().error(why)
        print(format_stopped(why), flush=True)
        self._shutdown_pub.publish(codecs.encode_step(self.world.step, self.dt_s))
        self._written = True  # a final write would fail too, or leave a half file: keep the checkpoint
        if self.recorder is not None:
            self.recorder.close()
        self._execute(self.lockstep.stop(exit_code=1))

    def mode_counts(self) -> Counter:
        """Return the robots per mode, as last reported (``failed`` for robots the world failed)."""
        live = self.world.live_ids
        return Counter(self._modes.get(i, "search") if i in live else "failed" for i in self.ids)

    def _end_run(self) -> None:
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

    def _on_estimate(self, robot_id: int, msg: PoseWithCovarianceStamped) -> None:
        estimate = codecs.decode_estimate(msg, robot_id, self.dt_s, self._specs[robot_id].dynamics)
        if not self._rejected(estimate, f"estimate of robot {robot_id}"):
            self._log_output(robot_id, "estimate", msg, estimate.step)
            self.trajectory.output("estimates_m", estimate.step, robot_id, estimate.position_m)
            self._last_estimate_step[robot_id] = max(estimate.step, self._last_estimate_step.get(robot_id, -1))

    def _on_target_estimate(self, robot_id: int, msg: PoseWithCovarianceStamped) -> None:
        target = codecs.decode_target_estimate(msg, robot_id, self.dt_s)
        if not self._rejected(target, f"target estimate of robot {robot_id}"):
            self._log_output(robot_id, "target_estimate", msg, target.step)
            self.trajectory.output("target_estimates_m", target.step, robot_id, target.position_m)

    def _on_goal(self, robot_id: int, msg: PointStamped) -> None:
        goal = codecs.decode_goal(msg, robot_id, self.dt_s)
        if not self._rejected(goal, f"goal of robot {robot_id}"):
            assert isinstance(goal, GoalPoint)
            self._log_output(robot_id, "goal", msg, goal.step)
            self._goals[robot_id] = goal.position_m
            self.trajectory.output("goals_m", goal.step, robot_id, goal.position_m)

    def _on_cell(self, robot_id: int, msg: PolygonStamped) -> None:
        cell = codecs.decode_cell(msg, robot_id, self.dt_s)
        if not self._rejected(cell, f"cell of robot {robot_id}"):
            assert isinstance(cell, CellPolygon)
            self._log_output(robot_id, "cell", msg, cell.step)
            self._cells[robot_id] = cell.vertices_m

    def _on_mode(self, robot_id: int, msg: String) -> None:
        status = codecs.decode_mode(msg)
        if not self._rejected(status, f"mode of robot {robot_id}"):
            self._modes[robot_id] = status.mode
            # A mode is unstamped: in lockstep the n-th mode answers step n − 1; in real time
            # (a late robot skips steps) it follows the robot's last estimate.
            self._mode_counts[robot_id] += 1
            step = (self._last_estimate_step.get(robot_id, 0) if self.realtime
                    else self._mode_counts[robot_id] - 1)
            self._log_output(robot_id, "mode", msg, step)

    def _on_cell_stages(self, robot_id: int, msg: MarkerArray) -> None:
        stages = codecs.decode_cell_stages(msg, robot_id, self.dt_s)
        if not self._rejected(stages, f"cell stages of robot {robot_id}"):
            self._log_output(robot_id, "cell_stages", msg, stages.step)

    # -- the recording -------------------------------------------------------------------------------

    def _log(self, topic: str, msg: object, stamp_ns: int) -> None:
        if self.recorder is not None:
            self.recorder.write(topic, msg, stamp_ns)

    def _log_output(self, robot_id: int, name: str, msg: object, step: int) -> None:
        """Record a robot's output of step ``step`` on its topic, stamped t_step."""
        self._output_steps[(robot_id, name)] = max(step, self._output_steps.get((robot_id, name), -1))
        self._log(getattr(topics, name)(robot_id), msg, step_stamp_ns(step, self.dt_s))

    def _outputs_heard(self, robot_id: int, step: int) -> bool:
        """Return whether every output of ``robot_id`` for ``step`` has arrived (cell stages if due)."""
        names = ["estimate", "target_estimate", "goal", "cell", "mode"]
        if wants_cell_stages(step, self.cell_stage_steps):
            names.append("cell_stages")
        return all(self._output_steps.get((robot_id, name), -1) >= step for name in names)

    def close_recording(self) -> None:
        """Close the recording (complete and readable); safe to call twice."""
        if self.recorder is not None:
            self.recorder.close()

    # -- the run folder ------------------------------------------------------------------------------

    def trajectories(self) -> dict[str, np.ndarray]:
        """Return the run so far: the truth per step (T+1), the applied commands and estimates (T)."""
        return self.trajectory.arrays()

    def write_outputs(self, interrupted: bool = False) -> Path:
        """Write ``metrics.json`` (+ ``metrics.md``) and ``trajectories.npz`` once; return the folder."""
        if not self._written:
            self._written = True
            summary = self.world.metrics.summary()
            if interrupted and not self.world.done:
                summary.update({"interrupted": True, "last_completed_step": self.world.step})
            try:
                write_metrics(self.run_dir, summary)
                write_trajectories(self.run_dir, **self.trajectories())
            except OSError as err:  # a full disk: the last checkpoint stays in place, whole
                self.write_error = f"{self.run_dir}: {err.strerror or err} (writing the final metrics)"
                self.get_logger().error(f"could not write the run's final files: {self.write_error}; "
                                        f"metrics.json holds step {self.checkpoints.last_step} (the last checkpoint)")
                print(format_stopped(self.write_error), flush=True)
                self.lockstep.exit_code = 1
            if self.world.step:
                run_s = max(time.monotonic() - self.lockstep.run_started_s, 1e-9)
                steps = self.world.step
                self.get_logger().info(
                    f"keeping the run on disk: {self.checkpoints.count} checkpoints (every "
                    f"{self.checkpoints.every_steps} steps) {self.checkpoints.total_cost_s * 1e3:.1f} ms in all, "
                    f"recording flushes {self._flush_s * 1e3:.1f} ms in all; per step "
                    f"{(self.checkpoints.total_cost_s + self._flush_s) / steps * 1e3:.3f} ms of "
                    f"{run_s / steps * 1e3:.1f} ms = "
                    f"{100 * (self.checkpoints.total_cost_s + self._flush_s) / run_s:.2f} % of the run's wall time")
            folder = profile_dir()
            if folder is not None:  # for the benchmark: when each step began, on the wall clock
                self._step_wall_s.append(time.perf_counter())
                self._step_cpu_s.append(cpu_s())
                StepProfile("world").write(folder, step_start_s=self._step_wall_s, step_start_cpu_s=self._step_cpu_s,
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
    return code


if __name__ == "__main__":
    sys.exit(main())
