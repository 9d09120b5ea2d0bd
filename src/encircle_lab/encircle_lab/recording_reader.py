"""Reading a run's recording back, with recovery when its writer died, repairing it, and an empty one.

The recording (``encircle_world.recording``) is read with rosbags; one without its MCAP footer
(the writer was killed) is read with recovery instead (``recording_recovery``): every complete
message up to the crash. ``repair`` rewrites such a recording into one every reader opens
(docs/recordings.md).
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from encircle_world.recording import RECORDING_DIR, TYPESTORE, offered_qos
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from encircle_msgs_py import topics

from . import recording_recovery as recovery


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
                yield channel.topic, message.log_time, TYPESTORE.deserialize_cdr(message.data, msgtype)
        return
    with Reader(path) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, stamp, raw in reader.messages(connections=conns):
            yield conn.topic, stamp, TYPESTORE.deserialize_cdr(raw, conn.msgtype)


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
                conn = writer.add_connection(channel.topic, msgtype, typestore=TYPESTORE,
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


def write_empty_recording(recording: Path) -> None:
    """Write an empty MCAP rosbag2 folder (it still opens with rosbags and ``ros2 bag``)."""
    writer = Writer(recording, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    writer.close()
