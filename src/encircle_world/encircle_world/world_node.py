"""The world node: the ``World`` core behind ROS 2 topics, stepping in lockstep with the robots.

A thin adapter (docs/architecture.md, "One time step k"), a state machine run by subscription
callbacks and a 50 ms timer on the steady clock; no callback ever blocks.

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
from .world import World

COMMAND_TIMEOUT_S = 10.0
START_TIMEOUT_S = 60.0
TICK_S = 0.05  # deadlines only: steps are driven by the commands
FINISH_LINGER_S = 2.0  # how long the world waits for the last step's watch messages
LOG_EVERY_STEPS = 50
EXIT_START_TIMEOUT = 3

WAITING, RUNNING, FINISHING, DONE = "waiting", "running", "finishing", "done"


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

        self._state = WAITING
        self._step_wall_s: list[float] = []  # perf_counter time each step's inputs went out
        self._step_cpu_s: list[float] = []  # and the process's CPU time then
        self._ready: set[int] = set()
        self._incarnation: dict[int, int] = {}  # robot → the stamp of its process's ready announcements
        self._rejoining: set[int] = set()  # asked to rejoin; live again from the next step
        self.rejoin_commands_ignored: Counter[int] = Counter()  # per robot: commands sent while rejoining
        self._admitted: dict[int, int] = {}  # rejoined robot → its first step, until its first command
        self._step_inputs: dict[int, tuple] = {}  # robot → (gps, detections, reception) messages of the step
        self._links_msg = None
        self._live_since_s: dict[int, float] = {}  # real time: when a rejoined robot became live
        self._commands: dict[int, Command] = {}
        self._latest: dict[int, tuple[Command, float]] = {}  # realtime: last command and its arrival
        self._deadline_s = 0.0
        self._started_s = time.monotonic()
        self._run_started_s = self._started_s
        self._written = False
        self.finished = False
        self.exit_code = 0
        # What the robots published, for markers, progress and trajectories.npz.
        self._modes: dict[int, str] = {}
        self._cells: dict[int, np.ndarray] = {}
        self._goals: dict[int, np.ndarray] = {}
        self._estimates: dict[tuple[int, int], np.ndarray] = {}
        self._target_estimates: dict[tuple[int, int], np.ndarray] = {}
        self._goal_log: dict[tuple[int, int], np.ndarray] = {}
        self._last_estimate_step: dict[int, int] = {}
        truth = self.world.truth()
        self._times = [self.world.t_s]
        self._positions = [truth.robot_positions_m.copy()]
        self._headings = [truth.robot_headings_rad.copy()]
        self._target = [truth.target_m.copy()]
        self._obstacles = [truth.obstacle_positions_m.copy()]
        self._applied: list[np.ndarray] = []  # (N, 3) per step: linear x, linear y, angular z
        self._clearance: list[float] = []
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(TICK_S, self._on_tick, clock=steady)
        self._steady = steady
        self._tick_timer = None  # real time: the step timer, from the start of the run
        self.get_logger().info(f"world up: scenario {scenario.name!r}, seed {scenario.seed}, {n} robots, "
                               f"{'real time' if self.realtime else 'lockstep'}; run folder {self.run_dir}")

    # -- start-up ----------------------------------------------------------------------------------

    def _on_ready(self, msg: Header) -> None:
        robot_id = codecs.decode_ready(msg, self.ids)
        if self._rejected(robot_id, "ready"):
            return
        incarnation = codecs.nanoseconds_from_stamp(msg.stamp)
        if self._state == WAITING:
            self._incarnation[robot_id] = incarnation
            if robot_id not in self._ready:
                self._ready.add(robot_id)
                self.get_logger().info(f"robot {robot_id} ready ({len(self._ready)}/{len(self.ids)})")
            return
        if self._state != RUNNING:
            return
        restarted = incarnation != self._incarnation.get(robot_id)
        if robot_id in self._rejoining:
            return
        if robot_id not in self.world.live_ids or restarted:
            self._incarnation[robot_id] = incarnation
            self._rejoining.add(robot_id)
            self._admitted.pop(robot_id, None)
            how = ("was declared failed" if robot_id not in self.world.live_ids
                   else "restarted within the timeout, new process")
            self.get_logger().warning(f"robot {robot_id} asks to rejoin at step {self.world.step} ({how}): "
                                      "live again from the next step")
            if not self.realtime and self._all_commands_in():
                self._advance()
        elif robot_id in self._admitted and robot_id not in self._commands:
            self._resend_inputs(robot_id)  # still announcing: it may have missed this step's inputs

    def _resend_inputs(self, robot_id: int) -> None:
        gps, detections, reception = self._step_inputs.get(robot_id, (None, None, None))
        for pub, msg in ((self._gps_pub[robot_id], gps), (self._detections_pub[robot_id], detections),
                         (self._reception_pub[robot_id], reception), (self._links_pub, self._links_msg)):
            if msg is not None:
                pub.publish(msg)

    def _expected(self) -> frozenset[int]:
        """Return the robots whose command of this step the world waits for (live, not rejoining)."""
        return self.world.live_ids - self._rejoining

    def _all_commands_in(self) -> bool:
        return self._expected() <= self._commands.keys()

    def _admit_rejoining(self) -> None:
        """Make the robots that asked to rejoin live from the step about to be published."""
        for i in sorted(self._rejoining):
            self.world.rejoin(i)  # no-op if it was still live (restarted within the timeout)
            self._admitted[i] = self.world.step
            self._mode_counts[i] = self.world.step  # its next mode answers this step
            self._live_since_s[i] = time.monotonic()
            self.get_logger().info(f"robot {i} rejoined at step {self.world.step}")
        self._rejoining.clear()

    def _unmatched(self) -> list[str]:
        """Return what still keeps the run from starting (empty when every peer is matched)."""
        missing = [f"robot {i} not ready" for i in self.ids if i not in self._ready]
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

    def _start(self) -> None:
        self.get_logger().info(f"all {len(self.ids)} robots ready and matched: starting step 0")
        self._state = RUNNING
        self._run_started_s = time.monotonic()
        self._publish_step()
        if self.realtime:
            self._tick_timer = self.create_timer(self.dt_s, self._on_realtime_tick, clock=self._steady)

    # -- one step ----------------------------------------------------------------------------------

    def _publish_step(self) -> None:
        """Publish step k's clock, sensor readings, link table and announcement, all stamped t_k."""
        k = self.world.step
        self._step_wall_s.append(time.perf_counter())
        self._step_cpu_s.append(cpu_s())
        stamp_s = codecs.sim_time_s(k, self.dt_s)
        gps, detections, links = self.world.sense()
        self._clock_pub.publish(codecs.encode_clock(stamp_s))
        self._step_inputs = {}
        for i in self.ids:
            # Each robot's radio is told whom it hears, and nothing of the others' links.
            reception = codecs.encode_reception(Reception.of(links, i))
            if i in gps:
                self._step_inputs[i] = (codecs.encode_gps_fix(gps[i]), codecs.encode_detections(detections[i]),
                                        reception)
                self._gps_pub[i].publish(self._step_inputs[i][0])
                self._detections_pub[i].publish(self._step_inputs[i][1])
            self._reception_pub[i].publish(reception)
        self._links_msg = codecs.encode_link_table(links)
        self._links_pub.publish(self._links_msg)
        self._step_pub.publish(codecs.encode_step(k, self.dt_s))
        self._commands = {}
        self._deadline_s = time.monotonic() + self.command_timeout_s

    def _on_command(self, robot_id: int, msg: TwistStamped) -> None:
        command = codecs.decode_command(msg, robot_id, self.dt_s, self._specs[robot_id].dynamics)
        if self._rejected(command, f"cmd_vel of robot {robot_id}"):
            return
        if self._state != RUNNING or robot_id not in self.world.live_ids:
            return
        if command.step > self.world.step or (not self.realtime and command.step != self.world.step):
            self.rejections.drop(f"cmd_vel of robot {robot_id}",
                                 f"a command for step {command.step} during step {self.world.step}")
            return
        if not self.realtime and robot_id in self._rejoining:
            # Not a bad message: the restarted robot ran the step it was re-sent, and is taken
            # back at the next one. Counted apart from the rejections, logged at debug level.
            self.rejoin_commands_ignored[robot_id] += 1
            self.get_logger().debug(f"robot {robot_id} is rejoining: its command of step {command.step} "
                                    "is not applied; it is taken back at the next step")
            return
        self._log_output(robot_id, "cmd_vel", msg, command.step)  # only what the world may apply
        if self.realtime:
            self._latest[robot_id] = (command, time.monotonic())
            return
        self._commands[robot_id] = command
        self._admitted.pop(robot_id, None)
        if self._all_commands_in():
            self._advance()

    def _advance(self) -> None:
        """Integrate with the held commands, publish the truth and go on (or end the run)."""
        live = self.world.live_ids
        commands = {i: self._commands[i] for i in self.ids if i in live and i in self._commands}
        self.world.apply(commands)
        self._record(commands)
        self._publish_watch()
        self._keep_on_disk()
        if self.world.step % LOG_EVERY_STEPS == 0:  # a heartbeat in world.log, for whoever reads it later
            saved = " (checkpoint written)" if self.checkpoints.last_step == self.world.step else ""
            self.get_logger().info(f"step {self.world.step} done (t = {self.world.t_s:.1f} s){saved}: "
                                   f"{dict(sorted(self.mode_counts().items()))}, min clearance "
                                   f"{float(self.world.last_clearance.min_clearance_m):.2f} m")
        if self.write_error:
            self._stop_on_write_error()
        elif self.world.done:
            self._end_run()
        else:
            self._admit_rejoining()
            self._publish_step()

    def _on_tick(self) -> None:
        now = time.monotonic()
        if self._state == WAITING:
            missing = self._unmatched()
            if not missing:
                self._start()
            elif now - self._started_s > self.start_timeout_s:
                self.get_logger().error(f"the run did not start within {self.start_timeout_s:.0f} s: "
                                        + "; ".join(missing))
                self.exit_code = EXIT_START_TIMEOUT
                self.finished = True
                self._state = DONE
        elif self._state == RUNNING and not self.realtime:
            if self._all_commands_in():
                self._advance()  # nobody left to wait for
            elif now > self._deadline_s:
                for i in sorted(self._expected() - self._commands.keys()):
                    self._declare_failed(i, f"sent no command for step {self.world.step} within "
                                            f"{self.command_timeout_s:.1f} s")
                self._advance()
        elif self._state == FINISHING:
            last = self.world.step - 1
            heard = all(self._outputs_heard(i, last) for i in self.world.live_ids)
            if heard or now > self._deadline_s:
                self.write_outputs()
                self._state = DONE
                self.finished = True

    def _on_realtime_tick(self) -> None:
        if self._state != RUNNING:
            return
        now = time.monotonic()
        for i in sorted(self.world.live_ids):
            last_s = self._latest[i][1] if i in self._latest else self._live_since_s.get(i, self._run_started_s)
            if now - last_s > self.command_timeout_s:
                self._declare_failed(i, f"sent no command for {self.command_timeout_s:.1f} s")
        self._commands = {i: c for i, (c, _) in self._latest.items() if i in self.world.live_ids}
        self._advance()

    def _declare_failed(self, robot_id: int, why: str) -> None:
        self.world.fail(robot_id)  # also marks it failed in the metrics
        self._latest.pop(robot_id, None)
        self._admitted.pop(robot_id, None)
        self.get_logger().error(f"robot {robot_id} {why}: declared failed at step {self.world.step}; "
                                "it stops and stays an obstacle")

    # -- what the world publishes after a step ------------------------------------------------------

    def _record(self, commands: dict[int, Command]) -> None:
        truth = self.world.truth()
        self._times.append(self.world.t_s)
        self._positions.append(truth.robot_positions_m.copy())
        self._headings.append(truth.robot_headings_rad.copy())
        self._target.append(truth.target_m.copy())
        self._obstacles.append(truth.obstacle_positions_m.copy())
        applied = np.zeros((len(self.ids), 3))
        for n, i in enumerate(self.ids):
            if i in commands:
                c = commands[i]
                applied[n] = (c.linear_mps[0], c.linear_mps[1], c.angular_radps)
        self._applied.append(applied)
        self._clearance.append(float(self.world.last_clearance.min_clearance_m))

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
        self.exit_code = 1
        self._written = True  # a final write would fail too, or leave a half file: keep the checkpoint
        if self.recorder is not None:
            self.recorder.close()
        self._state = DONE
        self.finished = True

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
        self._state = FINISHING
        self._deadline_s = time.monotonic() + FINISH_LINGER_S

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
            self._estimates[(estimate.step, robot_id)] = estimate.position_m
            self._last_estimate_step[robot_id] = max(estimate.step, self._last_estimate_step.get(robot_id, -1))

    def _on_target_estimate(self, robot_id: int, msg: PoseWithCovarianceStamped) -> None:
        target = codecs.decode_target_estimate(msg, robot_id, self.dt_s)
        if not self._rejected(target, f"target estimate of robot {robot_id}"):
            self._log_output(robot_id, "target_estimate", msg, target.step)
            self._target_estimates[(target.step, robot_id)] = target.position_m

    def _on_goal(self, robot_id: int, msg: PointStamped) -> None:
        goal = codecs.decode_goal(msg, robot_id, self.dt_s)
        if not self._rejected(goal, f"goal of robot {robot_id}"):
            assert isinstance(goal, GoalPoint)
            self._log_output(robot_id, "goal", msg, goal.step)
            self._goals[robot_id] = goal.position_m
            self._goal_log[(goal.step, robot_id)] = goal.position_m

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
        n, steps = len(self.ids), len(self._applied)

        def per_step(log: dict[tuple[int, int], np.ndarray]) -> np.ndarray:
            out = np.full((steps, n, 2), np.nan)
            for (k, i), xy in log.items():
                if 0 <= k < steps:
                    out[k, self.ids.index(i)] = xy
            return out

        return {
            "times_s": np.asarray(self._times),
            "positions_m": np.asarray(self._positions).reshape(-1, n, 2),
            "headings_rad": np.asarray(self._headings).reshape(-1, n),
            "target_m": np.asarray(self._target).reshape(-1, 2),
            "obstacles_m": np.asarray(self._obstacles).reshape(len(self._obstacles), -1, 2),
            "commands": np.asarray(self._applied).reshape(steps, n, 3),
            "min_clearance_m": np.asarray(self._clearance),
            "estimates_m": per_step(self._estimates),
            "target_estimates_m": per_step(self._target_estimates),
            "goals_m": per_step(self._goal_log),
        }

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
                self.exit_code = 1
            if self.world.step:
                run_s = max(time.monotonic() - self._run_started_s, 1e-9)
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
