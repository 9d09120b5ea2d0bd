"""Read and repair an MCAP recording whose writer died (no summary, no footer, a torn last record).

A writer killed mid-run (SIGKILL, a crash, a full disk) leaves an MCAP file that ends inside
its data section: every chunk it finished is whole, the last record may be cut. rosbags and
the ``mcap`` package's indexed reader need the footer and refuse such a file. Here the file is
read as ``mcap recover`` (the mcap CLI) reads it: records in file order with the ``mcap``
package's ``StreamReader``, stopping before the first record whose bytes are not all there,
so every complete message up to the crash is kept and the torn tail is dropped.

``recording_reader.repair`` writes those messages into a fresh rosbag2 folder with rosbags' writer
(``staging_paths`` names the folders it uses on the way).
"""

from __future__ import annotations

import io
import struct
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

MAGIC = b"\x89MCAP0\r\n"
FOOTER_OPCODE = 0x02
FOOTER_LENGTH = 20  # summary start, summary offset start (uint64), summary crc (uint32)
RECORD_HEADER = struct.Struct("<BQ")  # opcode, record length
KNOWN_OPCODES = frozenset(range(0x01, 0x10))  # MCAP v0 record types; 0x00 is not one (zeroed tail)


def mcap_file(recording: Path) -> Path:
    """Return the ``.mcap`` file of a rosbag2 folder (or ``recording`` itself if it is one)."""
    recording = Path(recording)
    if recording.is_file():
        return recording
    files = sorted(recording.glob("*.mcap"))
    if not files:
        raise FileNotFoundError(f"{recording}: no .mcap file")
    return files[0]


def is_complete(path: Path) -> bool:
    """Return whether an MCAP file ends with its footer and closing magic (its writer finished)."""
    path = Path(path)
    size = path.stat().st_size
    tail = 1 + 8 + FOOTER_LENGTH + len(MAGIC)
    if size < len(MAGIC) + tail:
        return False
    with path.open("rb") as f:
        f.seek(size - tail)
        data = f.read(tail)
    opcode, length = RECORD_HEADER.unpack_from(data)
    return data.endswith(MAGIC) and opcode == FOOTER_OPCODE and length == FOOTER_LENGTH


def complete_records_end(path: Path) -> int:
    """Return the byte offset just past the last whole record (the start of the torn tail)."""
    size = Path(path).stat().st_size
    with Path(path).open("rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise ValueError(f"{path}: not an MCAP file (no magic at its start)")
        end = len(MAGIC)
        while end + RECORD_HEADER.size <= size:
            f.seek(end)
            opcode, length = RECORD_HEADER.unpack(f.read(RECORD_HEADER.size))
            record_end = end + RECORD_HEADER.size + length
            if opcode not in KNOWN_OPCODES or record_end > size:
                break  # a record cut by the crash, or bytes never written (zeros)
            end = record_end
            if opcode == FOOTER_OPCODE:
                break
        return end


@dataclass
class Recovered:
    """What a (possibly torn) MCAP file holds: its schemas, channels and where the whole records end."""

    path: Path
    complete: bool
    file_bytes: int
    kept_bytes: int
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    counts: Counter = field(default_factory=Counter)  # topic -> messages
    last_stamp_ns: int | None = None

    @property
    def dropped_bytes(self) -> int:
        return self.file_bytes - self.kept_bytes


class _Prefix(io.RawIOBase):
    """The first ``end`` bytes of a file: the reader meets a clean end of file, not the torn tail."""

    def __init__(self, path: Path, end: int) -> None:
        self._file = path.open("rb")
        self._end = end

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        n = min(len(buffer), self._end - self._file.tell())
        if n <= 0:
            return 0
        data = self._file.read(n)
        buffer[:len(data)] = data
        return len(data)

    def close(self) -> None:
        self._file.close()
        super().close()


def recover_messages(path: Path, into: Recovered | None = None) -> Iterator[tuple[Channel, Schema | None, Message]]:
    """Yield (channel, schema, message) for every complete message of an MCAP file, in file order.

    ``into`` (a ``Recovered``) collects the schemas, channels, counts and last stamp as they go by.
    """
    path = mcap_file(path)
    end = complete_records_end(path)
    prefix = _Prefix(path, end)
    reader = StreamReader(io.BufferedReader(prefix))
    schemas: dict[int, Schema] = {} if into is None else into.schemas
    channels: dict[int, Channel] = {} if into is None else into.channels
    try:
        for record in reader.records:
            if isinstance(record, Schema):
                schemas.setdefault(record.id, record)
            elif isinstance(record, Channel):
                channels.setdefault(record.id, record)
            elif isinstance(record, Message) and record.channel_id in channels:
                channel = channels[record.channel_id]
                if into is not None:
                    into.counts[channel.topic] += 1
                    into.last_stamp_ns = max(record.log_time, into.last_stamp_ns or record.log_time)
                yield channel, schemas.get(channel.schema_id), record
    except EndOfFile:
        pass  # the records of a torn file end without a footer
    except (McapError, struct.error, UnicodeDecodeError, ValueError):
        pass  # a whole record whose content is damaged: keep what came before it
    finally:
        prefix.close()


def scan(path: Path) -> Recovered:
    """Return what an MCAP file holds, reading it through once."""
    path = mcap_file(path)
    found = Recovered(path, is_complete(path), path.stat().st_size, complete_records_end(path))
    for _ in recover_messages(path, found):
        pass
    return found


def staging_paths(recording: Path) -> tuple[Path, Path]:
    """Return the folders a repair uses beside ``recording``: the new recording's, and the old one's while swapping."""
    return recording.with_name(recording.name + ".repairing"), recording.with_name(recording.name + ".torn")


@dataclass(frozen=True)
class Repair:
    """What ``repair_recording`` did."""

    recording: Path
    was_complete: bool
    messages: int
    dropped_bytes: int
    last_stamp_ns: int | None
