"""A run's rosbag2 recording in MCAP, written with rosbags and read back with it.

The recording is a folder ``<run>/recording/`` (``metadata.yaml`` plus one ``.mcap`` file)
that opens in Foxglove, PlotJuggler and ``ros2 bag``. Messages are the same standard ROS 2
messages the nodes publish: they are serialised to CDR with rclpy and written as raw bytes
with the Jazzy type definitions of rosbags' typestore, so the harness (which has no topics)
and the world node produce identical files. The report is made from this recording alone.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

RECORDING_DIR = "recording"
_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def ros_type_name(msg: Any) -> str:
    """Return ``pkg/msg/Type`` for an rclpy message instance."""
    module = type(msg).__module__.split(".")
    return f"{module[0]}/msg/{type(msg).__name__}"


class Recorder:
    """Append messages to an MCAP rosbag2; one connection per topic, created on first use."""

    def __init__(self, run_dir: Path) -> None:
        self.path = Path(run_dir) / RECORDING_DIR
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists; a run folder is recorded once")
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self.counts: Counter[str] = Counter()
        self.closed = False

    def write(self, topic: str, msg: Any, stamp_ns: int) -> None:
        """Record ``msg`` on ``topic`` at ``stamp_ns`` (sim time in nanoseconds)."""
        if self.closed:
            return
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, ros_type_name(msg), typestore=_TYPESTORE)
            self._connections[topic] = conn
        self._writer.write(conn, int(stamp_ns), serialize_message(msg))
        self.counts[topic] += 1

    def close(self) -> None:
        """Finish the file (metadata and MCAP summary); safe to call twice."""
        if not self.closed:
            self.closed = True
            self._writer.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_recording(run_dir: Path, topics: set[str] | None = None) -> Iterator[tuple[str, int, Any]]:
    """Yield (topic, stamp_ns, message) from a run's recording, deserialised with rosbags."""
    path = Path(run_dir)
    if (path / RECORDING_DIR).exists():
        path = path / RECORDING_DIR
    with Reader(path) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, stamp, raw in reader.messages(connections=conns):
            yield conn.topic, stamp, _TYPESTORE.deserialize_cdr(raw, conn.msgtype)


def message_counts(run_dir: Path) -> dict[str, int]:
    """Return how many messages each topic of a recording holds (from its metadata)."""
    path = Path(run_dir)
    if (path / RECORDING_DIR).exists():
        path = path / RECORDING_DIR
    with Reader(path) as reader:
        return {c.topic: c.msgcount for c in reader.connections}
