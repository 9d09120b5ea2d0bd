"""A run's rosbag2 recording in MCAP, written with rosbags: the writer and the messages it records.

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
(``encircle_lab.harness_recording``). A recorder is closed on Ctrl-C too, so an
interrupted run's recording is complete up to its last step.

A writer that dies cannot close its file: ``metadata.yaml`` is therefore written at the start
and the MCAP chunk is flushed at every step's end; reading a recording, with recovery when it
has no footer, and ``repair`` are the lab's (``encircle_lab.recording_reader``, docs/recordings.md).
"""

from __future__ import annotations

import contextlib
import json
import tempfile
from collections import Counter
from collections.abc import Callable, Iterator, Mapping
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_typestore

from encircle_msgs_py import codecs, qos, topics

from . import markers
from .metrics import json_ready
from .world import World

RECORDING_DIR = "recording"
ROBOT_OUTPUTS = ("estimate", "target_estimate", "cell", "goal", "mode", "cmd_vel")
WORLD_TOPICS = (topics.WORLD_TRUTH, topics.WORLD_MARKERS, topics.WORLD_METRICS)
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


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


# The robots' watch outputs' type names (``pkg/msg/Type``), by topic name: the world records their bytes.
WATCH_TYPES = {name: ros_type_name(kind()) for name, kind in codecs.WATCH_OUTPUTS.items()}


class _SpilledChunkIndexes:
    """The MCAP chunk index records of a file being written, kept in an unlinked temporary file.

    The MCAP summary lists one chunk index per chunk, and rosbags' writer keeps them all in
    memory (``McapWriter.chunks``) until it closes the file. With a chunk every step that is
    about 0.5 KB a step for as long as the run lasts; on disk the writer's memory stays flat.
    The writer only appends, counts and (at ``close``) iterates them in order.
    """

    def __init__(self) -> None:
        self._file = tempfile.TemporaryFile()  # noqa: SIM115 — closed by close(); gone on a crash
        self._count = 0

    def append(self, record: BytesIO) -> None:
        data = record.getvalue()
        self._file.write(len(data).to_bytes(8, "little"))
        self._file.write(data)
        self._count += 1

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[BytesIO]:
        self._file.flush()
        self._file.seek(0)
        try:
            for _ in range(self._count):
                record = BytesIO()
                record.write(self._file.read(int.from_bytes(self._file.read(8), "little")))
                yield record  # write_record reads tell() and getbuffer()
        finally:
            self._file.seek(0, 2)

    def close(self) -> None:
        self._file.close()


class _StepChunkedMcap(McapWriter):
    """rosbags' MCAP storage, whose chunk can also be closed on demand (``flush``), not only at 1 MiB.

    A chunk is written to the file only when it closes; held in memory until 1 MiB, a killed
    writer lost up to its last few hundred steps. Closed at every step, a crash costs one step.
    The chunk indexes wait for the summary on disk (``_SpilledChunkIndexes``), not in memory.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.chunks = _SpilledChunkIndexes()  # type: ignore[assignment]

    def flush(self) -> None:
        if self.chunk.msgs:
            self.close_chunk()
        self.bio.flush()

    def close(self, version: int, metadata: str) -> None:
        try:
            super().close(version, metadata)
        finally:
            self.chunks.close()

    def abort(self) -> None:
        try:
            super().abort()
        finally:
            self.chunks.close()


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
        if not self.closed:
            self.write_serialized(topic, ros_type_name(msg), codecs.serialize(msg), stamp_ns)

    def open_topic(self, topic: str, type_name: str) -> None:
        """Add ``topic``'s connection now (rosbags writes its QoS as YAML: ~15 ms each), not at its first message."""
        if not self.closed and topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, type_name, typestore=TYPESTORE,
                                                                   offered_qos_profiles=(offered_qos(topic),))

    def open_robot_topics(self, robot_ids: tuple[int, ...], cell_stages: bool) -> None:
        """Open every robot topic's connection before the run, so that no step pays for its first message.

        ``cell_stages``: whether the robots publish their cell stages.
        """
        produced = {name: t for name, t in WATCH_TYPES.items() if name != "cell_stages" or cell_stages}
        for i in robot_ids:
            self.open_topic(topics.cmd_vel(i), "geometry_msgs/msg/TwistStamped")
            for name, type_name in produced.items():
                self.open_topic(getattr(topics, name)(i), type_name)

    def write_serialized(self, topic: str, type_name: str, raw: bytes, stamp_ns: int) -> None:
        """Record CDR bytes of type ``type_name`` (``pkg/msg/Type``) as they came off the wire, like ``ros2 bag record``."""
        if self.closed:
            return
        self.open_topic(topic, type_name)
        conn = self._connections[topic]
        self._guarded(lambda: self._writer.write(conn, int(stamp_ns), raw))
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
