"""A run's rosbag2 recording in MCAP, written with rosbags and read back with it.

The recording is a folder ``<run>/recording/`` (``metadata.yaml`` plus one ``.mcap`` file)
that opens in Foxglove, PlotJuggler and ``ros2 bag``. Messages are the same standard ROS 2
messages the nodes publish: they are serialised to CDR with rclpy and written as raw bytes
with the Jazzy type definitions of rosbags' typestore, so the harness (which has no topics)
and the world node produce identical files. The report is made from this recording alone.

Recorded topics (``recorded_topics``), every message stamped with its step's sim time:
``/world/truth``, ``/world/markers``, ``/world/metrics`` (t_{k+1}, after step k) and
``/world/summary`` (once, at the end); per robot ``estimate``, ``target_estimate``, ``cell``,
``goal``, ``mode`` and ``cmd_vel`` (t_k, one per step) and ``cell_stages`` (t_k, every
``CELL_STAGE_STEPS`` steps, Fig. 6). The world node records what it publishes and what it
receives from the robots; the harness records the same messages built with the same codecs
(``HarnessRecording``, ``run_recorded``). A recorder is closed on Ctrl-C too, so an
interrupted run's recording is complete up to its last step.

A writer that dies cannot close its file: ``metadata.yaml`` is therefore written at the start,
the MCAP chunk is flushed at every step's end, and a recording without its footer is read
with recovery (``recording_recovery``) and made whole by ``repair`` (docs/recordings.md).
"""

from __future__ import annotations

import contextlib
import json
import shutil
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from encircle_agent.agent import Agent
from encircle_msgs_py.codecs import CELL_STAGE_STEPS, encode_cell_stages, encode_command, encode_report
from encircle_msgs_py.records import AgentReport, Command
from encircle_msgs_py.scenario import Scenario
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_typestore

from encircle_msgs_py import codecs, qos, topics

from . import markers
from . import recording_recovery as recovery
from .harness import HarnessObserver, HarnessResult, run_harness
from .metrics import json_ready
from .run_folder import RunFolderWriteError, claim_run_dir, write_metrics, write_scenario, write_trajectories
from .world import World

RECORDING_DIR = "recording"
ROBOT_OUTPUTS = ("estimate", "target_estimate", "cell", "goal", "mode", "cmd_vel")
WORLD_TOPICS = (topics.WORLD_TRUTH, topics.WORLD_MARKERS, topics.WORLD_METRICS)
_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def offered_qos(topic: str) -> Qos:
    """Return the QoS a recorded topic is published with, for ``metadata.yaml``.

    ``ros2 bag play`` offers each topic as recorded: without this it would republish the
    latched ``/world/markers`` and ``/world/summary`` as volatile, and RViz started after the
    first message would never see them.
    """
    latched = topic in (topics.WORLD_MARKERS, topics.WORLD_SUMMARY)
    profile = qos.LATCHED if latched else (qos.COMMAND if topic.endswith("/cmd_vel") else qos.WATCH)
    durability = QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE
    forever = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)  # rmw's "infinite" as rosbag2 writes it
    return Qos(history=QosHistory.KEEP_LAST, depth=profile.depth, reliability=QosReliability.RELIABLE,
               durability=durability, deadline=forever, lifespan=forever, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=forever, avoid_ros_namespace_conventions=False)


def ros_type_name(msg: Any) -> str:
    """Return ``pkg/msg/Type`` for an rclpy message instance."""
    module = type(msg).__module__.split(".")
    return f"{module[0]}/msg/{type(msg).__name__}"


class _StepChunkedMcap(McapWriter):
    """rosbags' MCAP storage, whose chunk can also be closed on demand (``flush``), not only at 1 MiB.

    A chunk is written to the file only when it closes; held in memory until 1 MiB, a killed
    writer lost up to its last few hundred steps. Closed at every step, a crash costs one step.
    """

    def flush(self) -> None:
        if self.chunk.msgs:
            self.close_chunk()
        self.bio.flush()


class _MetadataOnly:
    """A stand-in storage for ``Writer.close``: it writes metadata.yaml and leaves the real storage open."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def close(self, version: int, metadata: str) -> None:
        pass


class _RecordingWriter(Writer):
    """rosbags' rosbag2 writer with step-chunked MCAP and a ``metadata.yaml`` written while recording."""

    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _StepChunkedMcap}

    def flush(self) -> None:
        assert isinstance(self.storage, _StepChunkedMcap)
        self.storage.flush()

    def write_metadata(self) -> None:
        """Write ``metadata.yaml`` for what is recorded so far (rosbags' own format, via its close)."""
        storage, custom = self.storage, dict(self.custom_data)
        assert storage is not None
        self.storage = _MetadataOnly(storage.path)
        self.custom_data = {**custom, "encircle.recording": OPEN_MARK}
        try:
            self.close()
        finally:
            self.storage, self.custom_data = storage, custom


OPEN_MARK = "open: rewritten when the recording closes; if it never was, see encircle repair"


class Recorder:
    """Append messages to an MCAP rosbag2; one connection per topic, created on first use.

    ``metadata.yaml`` is written at once (no topics yet) and again at ``close``; ``flush`` (every step)
    puts everything recorded so far on disk as whole MCAP chunks, so a writer killed between
    steps leaves a file ``recording_recovery`` reads and repairs up to that step. A write that
    fails (a full disk) stops the recording: ``error`` holds why, and every later write is a no-op.
    """

    def __init__(self, run_dir: Path) -> None:
        self.path = Path(run_dir) / RECORDING_DIR
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists; a run folder is recorded once")
        self._writer = _RecordingWriter(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self.counts: Counter[str] = Counter()
        self.closed = False
        self.error: OSError | None = None
        self._guarded(self._writer.write_metadata)

    def _guarded(self, action: Callable[[], None]) -> None:
        try:
            action()
        except OSError as err:
            self.error = err
            self.closed = True
            with contextlib.suppress(OSError, WriterError, AssertionError):
                self._writer.abort()  # closes the file; what reached it stays readable (recording_recovery)

    def write(self, topic: str, msg: Any, stamp_ns: int) -> None:
        """Record ``msg`` on ``topic`` at ``stamp_ns`` (sim time in nanoseconds)."""
        if self.closed:
            return
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, ros_type_name(msg), typestore=_TYPESTORE,
                                               offered_qos_profiles=(offered_qos(topic),))
            self._connections[topic] = conn
        self._guarded(lambda: self._writer.write(conn, int(stamp_ns), codecs.serialize(msg)))
        if not self.closed:
            self.counts[topic] += 1

    def flush(self) -> None:
        """Put every message recorded so far in the file, as whole chunks (a step's end)."""
        if not self.closed:
            self._guarded(self._writer.flush)

    def close(self) -> None:
        """Finish the file (metadata and MCAP summary); safe to call twice."""
        if not self.closed:
            self._guarded(self._writer.close)
            self.closed = True

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _bag_dir(run_dir: Path) -> Path:
    path = Path(run_dir)
    return path / RECORDING_DIR if (path / RECORDING_DIR).exists() else path


def is_cut_short(run_dir: Path) -> bool:
    """Return whether a run's recording was never finished by its writer (no MCAP footer)."""
    return not recovery.is_complete(recovery.mcap_file(_bag_dir(run_dir)))


def read_recording(run_dir: Path, topics: set[str] | None = None) -> Iterator[tuple[str, int, Any]]:
    """Yield (topic, stamp_ns, message) from a run's recording, deserialised with rosbags.

    A recording cut short (its writer died) is read with recovery instead: every complete
    message up to the crash, in file order (``recording_recovery``).
    """
    path = _bag_dir(run_dir)
    if is_cut_short(path):
        for channel, schema, message in recovery.recover_messages(path):
            if topics is None or channel.topic in topics:
                msgtype = schema.name if schema is not None else ""
                yield channel.topic, message.log_time, _TYPESTORE.deserialize_cdr(message.data, msgtype)
        return
    with Reader(path) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, stamp, raw in reader.messages(connections=conns):
            yield conn.topic, stamp, _TYPESTORE.deserialize_cdr(raw, conn.msgtype)


def message_counts(run_dir: Path) -> dict[str, int]:
    """Return how many messages each topic of a recording holds (from its metadata; counted if cut short)."""
    path = _bag_dir(run_dir)
    if is_cut_short(path):
        return dict(recovery.scan(path).counts)
    with Reader(path) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def cut_short_note(run_dir: Path) -> str:
    """Return '' for a finished recording, else where a cut-short one ends and what it keeps."""
    path = _bag_dir(run_dir)
    if not is_cut_short(path):
        return ""
    found = recovery.scan(path)
    end = "no message" if found.last_stamp_ns is None else f"t = {found.last_stamp_ns / 1e9:.2f} s"
    return (f"the recording was cut short (its writer died before closing it): its last complete message is "
            f"at {end}, after {found.counts.get(topics.WORLD_TRUTH, 0)} steps of {topics.WORLD_TRUTH}; "
            + (f"{found.dropped_bytes} bytes of a torn last record are left out" if found.dropped_bytes
               else "no record was torn"))


def repair(run_dir: Path) -> recovery.Repair:
    """Rewrite a run's recording cut short by a crash, in place, into one every reader opens.

    Like ``mcap recover``: every complete message is kept (``recording_recovery``), the torn
    tail dropped, and a fresh summary, footer and ``metadata.yaml`` written, by rosbags'
    writer into ``recording.repairing/`` beside it; then renames swap the two folders (the old
    one is ``recording.torn/`` until the new one is in place) and the old one is removed. A
    whole recording is left as it is.
    """
    bag = _bag_dir(run_dir)
    source = recovery.mcap_file(bag)
    if recovery.is_complete(source):
        found = recovery.scan(source)
        return recovery.Repair(bag, True, sum(found.counts.values()), 0, found.last_stamp_ns)
    staging, aside = recovery.staging_paths(bag)
    for leftover in (staging, aside):
        if leftover.exists():
            shutil.rmtree(leftover)
    new_bag = staging / bag.name  # rosbags names the .mcap after its folder: recording.mcap again
    found = recovery.Recovered(source, False, source.stat().st_size, recovery.complete_records_end(source))
    writer = Writer(new_bag, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    connections: dict[int, Any] = {}
    try:
        for channel, schema, message in recovery.recover_messages(source, found):
            conn = connections.get(channel.id)
            if conn is None:
                msgtype = schema.name if schema is not None else ""
                conn = writer.add_connection(channel.topic, msgtype, typestore=_TYPESTORE,
                                             offered_qos_profiles=(offered_qos(channel.topic),))
                connections[channel.id] = conn
            writer.write(conn, message.log_time, message.data)
        writer.close()
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    bag.rename(aside)
    new_bag.rename(bag)
    shutil.rmtree(aside)
    shutil.rmtree(staging)
    return recovery.Repair(bag, False, sum(found.counts.values()), found.dropped_bytes, found.last_stamp_ns)


def recorded_topics(robot_ids: tuple[int, ...]) -> list[str]:
    """Return every topic a run records (``cell_stages`` included, ``/world/summary`` last)."""
    per_robot = [getattr(topics, name)(i) for i in robot_ids for name in (*ROBOT_OUTPUTS, "cell_stages")]
    return [*WORLD_TOPICS, *per_robot, topics.WORLD_SUMMARY]


def stamp_ns_of(msg: Any) -> int:
    """Return a stamped message's header stamp in nanoseconds."""
    return codecs.nanoseconds_from_stamp(msg.header.stamp)


def step_stamp_ns(step: int, dt_s: float) -> int:
    """Return the stamp of step k, t_k = k·dt, in nanoseconds (as the codecs write it)."""
    return codecs.nanoseconds_from_stamp(codecs.stamp_from_seconds(codecs.sim_time_s(step, dt_s)))


def world_watch(world: World, radii_m: Mapping[int, float], formation_radius_m: float,
                cells_m: Mapping[int, np.ndarray], goals_m: Mapping[int, np.ndarray],
                modes: Mapping[str, int], extended_m: Mapping[int, np.ndarray]) -> dict[str, Any]:
    """Return the world's watch messages after a step: truth, markers and metrics, stamped t_{k+1}.

    The extended obstacles ride in every marker array: ``/world/markers`` is latched with depth
    1, so RViz (or ``ros2 bag play``) started at any step gets the walls with the newest array.
    """
    truth = world.truth()
    stamp = codecs.stamp_from_seconds(codecs.sim_time_s(world.step, world.dt_s))
    clearance = world.last_clearance
    summary = world.metrics.summary()
    values: dict[str, object] = {
        "step": world.step, "t_s": world.t_s,
        "min_clearance_m": float(clearance.min_clearance_m),
        "run_min_clearance_m": float(summary["min_clearance_m"]),
        "contacts": len(clearance.events), "collisions": summary["collisions"],
        "live": len(truth.live_ids), "failed": len(world.robot_ids) - len(truth.live_ids),
    }
    values.update({f"mode/{m}": c for m, c in sorted(modes.items())})
    return {
        topics.WORLD_TRUTH: markers.truth_poses(truth, stamp),
        topics.WORLD_MARKERS: markers.world_markers(truth, radii_m, formation_radius_m, cells_m, goals_m, stamp,
                                                    extended_m),
        topics.WORLD_METRICS: markers.metrics_status(stamp, values, warn=bool(clearance.events)),
    }


def summary_message(summary: Mapping) -> Any:
    """Return the ``/world/summary`` message: the metrics.json text."""
    return codecs.encode_summary(json.dumps(json_ready(summary), sort_keys=True))


def wants_cell_stages(step: int, every_steps: int) -> bool:
    """Return whether step k records the cell stages (every ``every_steps`` steps; 0: never)."""
    return every_steps > 0 and step % every_steps == 0


class HarnessRecording(HarnessObserver):
    """Record a harness run as the world node records a ROS run (pass as ``run_harness(observer=)``)."""

    def __init__(self, run_dir: Path, scenario: Scenario, cell_stage_steps: int = CELL_STAGE_STEPS) -> None:
        self.recorder = Recorder(run_dir)
        self.scenario = scenario
        self.cell_stage_steps = int(cell_stage_steps)
        self._radii = {r.id: r.radius_m for r in scenario.robots}
        self._dynamics = {r.id: r.dynamics for r in scenario.robots}
        self._extended = {o.id: np.asarray(o.polygon_m, dtype=float) for o in scenario.extended_obstacles}
        self.world: World | None = None
        self._agents: Mapping[int, Agent] = {}

    def start(self, world: World, agents: Mapping[int, Agent]) -> None:
        self.world, self._agents = world, agents

    def consensus_started(self, world: World, agents: Mapping[int, Agent]) -> None:
        stages = wants_cell_stages(world.step, self.cell_stage_steps)
        for agent in agents.values():
            agent.keep_cell_diagnostics = stages  # the raw and body-only cells cost two extra builds

    def step_done(self, world: World, reports: Mapping[int, AgentReport], commands: Mapping[int, Command]) -> None:
        write = self.recorder.write
        for i in sorted(reports):
            watch = encode_report(reports[i])
            stamp = stamp_ns_of(watch.estimate)
            write(topics.cmd_vel(i), encode_command(commands[i], self._dynamics[i]), stamp)
            write(topics.estimate(i), watch.estimate, stamp)
            write(topics.target_estimate(i), watch.target, stamp)
            write(topics.goal(i), watch.goal, stamp)
            write(topics.cell(i), watch.cell, stamp)
            write(topics.mode(i), watch.mode, stamp)
            diagnostics = self._agents[i].diagnostics if i in self._agents else None
            if self._agents[i].keep_cell_diagnostics and diagnostics is not None:
                cell = diagnostics.cell
                e = reports[i].estimate
                write(topics.cell_stages(i), encode_cell_stages(i, e.step, e.stamp_s, raw=cell.raw,
                                                                encumbrance=cell.after_encumbrance,
                                                                final=cell.polygon), stamp)
        modes = Counter(reports[i].mode if i in reports else "failed" for i in world.robot_ids)
        cells = {i: r.cell_m for i, r in reports.items()}
        goals = {i: r.goal_m for i, r in reports.items()}
        stamp = step_stamp_ns(world.step, world.dt_s)
        for topic, msg in world_watch(world, self._radii, self.scenario.formation.radius_m, cells, goals, modes,
                                      self._extended).items():
            write(topic, msg, stamp)
        self.recorder.flush()
        if self.recorder.error is not None:
            raise RunFolderWriteError(f"{self.recorder.path}: {self.recorder.error.strerror or self.recorder.error}"
                                      f" at step {world.step}; the recording keeps the steps before")

    def finish(self, summary: Mapping) -> None:
        """Record ``/world/summary`` at the last step's stamp and close the recording."""
        if self.world is not None and not self.recorder.closed:
            stamp = step_stamp_ns(self.world.step, self.world.dt_s)
            self.recorder.write(topics.WORLD_SUMMARY, summary_message(summary), stamp)
        self.recorder.close()


def run_recorded(scenario: Scenario, run_dir: Path, progress: Callable[[World, Mapping[int, str]], None] | None = None,
                 cell_stage_steps: int = CELL_STAGE_STEPS, force: bool = False) -> HarnessResult:
    """Run ``scenario`` in the harness and write its whole run folder, recording included.

    ``run_dir`` must be new or empty (``RunFolderError`` before anything is written), unless
    ``force``: then an earlier run's contents are deleted first (``run_folder.claim_run_dir``).

    Interrupted (``KeyboardInterrupt``), it still closes the recording and writes
    ``metrics.json`` with ``"interrupted": true``, then re-raises.
    """
    run_dir = claim_run_dir(Path(run_dir), force)
    write_scenario(run_dir, scenario)
    recording = HarnessRecording(run_dir, scenario, cell_stage_steps)
    try:
        result = run_harness(scenario, progress=progress, observer=recording)
    except BaseException as exc:
        summary = recording.world.metrics.summary() if recording.world is not None else {}
        summary["interrupted"] = True
        if recording.world is not None:
            summary["last_completed_step"] = recording.world.step
        recording.finish(summary)
        if isinstance(exc, KeyboardInterrupt):
            write_metrics(run_dir, summary)
        elif isinstance(exc, RunFolderWriteError):
            with contextlib.suppress(OSError):  # atomic: the whole file or none
                write_metrics(run_dir, summary)
        raise
    recording.finish(result.metrics)
    error = recording.recorder.error
    try:
        if error is not None:
            raise error
        write_metrics(run_dir, result.metrics)
        write_trajectories(run_dir, **result.trajectories())
    except OSError as err:
        raise RunFolderWriteError(f"{run_dir}: {err.strerror or err} (writing the run's final files)") from None
    return result
