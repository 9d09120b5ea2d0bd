"""std_msgs/Float64MultiArray ↔ its serialised CDR bytes, without building rclpy message objects.

The consensus packets are the hot path of the ROS system: every robot receives every linked
robot's packet every round (50 rounds a step). Turning a received sample into rclpy message
objects (one per layout dimension, the layout, the message) costs more than the whole packet
check, so the robot nodes publish and subscribe to ``/radio/consensus`` serialised
(``publish(bytes)``, ``create_subscription(..., raw=True)``) and use these two functions. The
bytes are exactly what rclpy's ``serialize_message`` writes (tests check it), so any other
subscriber (``ros2 topic echo``, the recorder) sees an ordinary Float64MultiArray.

Layout (XCDR1, little-endian, as rmw_fastrtps writes it): a 4-byte encapsulation header
``00 01 00 00``, then, aligned relative to the end of that header: ``uint32`` number of
dimensions; per dimension a string (``uint32`` length with the NUL, the bytes, the NUL) and
``uint32`` size and stride (aligned to 4); ``uint32`` data_offset; ``uint32`` number of values,
padding to 8, the float64 values (the payload always ends on a multiple of 8).
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

ENCAPSULATION_LE = b"\x00\x01\x00\x00"
MAX_DIMENSIONS = 64
MAX_LABEL = 256
_U32 = struct.Struct("<I")
_U32x2 = struct.Struct("<II")


class MultiArray(NamedTuple):
    """A decoded Float64MultiArray: its layout and a read-only float64 view of its data."""

    labels: tuple[str, ...]
    sizes: tuple[int, ...]
    strides: tuple[int, ...]
    data_offset: int
    data: np.ndarray  # (n,) float64, read-only, a view of the bytes


def _pad(n: int, align: int) -> int:
    return (-n) % align


def pack_multiarray(labels: Sequence[str], sizes: Sequence[int], strides: Sequence[int], data: np.ndarray,
                    data_offset: int = 0) -> bytes:
    """Return the serialised Float64MultiArray, byte for byte what ``serialize_message`` writes."""
    parts = [ENCAPSULATION_LE, _U32.pack(len(labels))]
    pos = 4  # payload bytes written so far
    for label, size, stride in zip(labels, sizes, strides, strict=True):
        text = label.encode() + b"\x00"
        parts.append(_U32.pack(len(text)))
        parts.append(text)
        pos += 4 + len(text)
        pad = _pad(pos, 4)
        parts.append(b"\x00" * pad)
        pos += pad
        parts.append(_U32x2.pack(size, stride))
        pos += 8
    values = np.ascontiguousarray(data, dtype="<f8").reshape(-1)
    parts.append(_U32x2.pack(data_offset, len(values)))
    pos += 8
    parts.append(b"\x00" * _pad(pos, 8))  # before the values, or the payload's final padding
    parts.append(values.tobytes())
    return b"".join(parts)


def unpack_multiarray(raw: bytes) -> MultiArray:
    """Parse a serialised Float64MultiArray; raise ValueError on anything malformed."""
    if not isinstance(raw, bytes | bytearray | memoryview):
        raise ValueError(f"expected serialised bytes, got {type(raw).__name__}")
    view = memoryview(raw)
    if len(view) < 16 or bytes(view[:2]) != ENCAPSULATION_LE[:2]:
        raise ValueError("not a little-endian CDR sample")
    payload = view[4:]
    end = len(payload)
    (count,), pos = _U32.unpack_from(payload, 0), 4
    if count > MAX_DIMENSIONS:
        raise ValueError(f"{count} dimensions; at most {MAX_DIMENSIONS}")
    labels, sizes, strides = [], [], []
    for _ in range(count):
        if pos + 4 > end:
            raise ValueError("truncated layout")
        (length,) = _U32.unpack_from(payload, pos)
        pos += 4
        if not 1 <= length <= MAX_LABEL or pos + length > end or payload[pos + length - 1] != 0:
            raise ValueError("malformed dimension label")
        labels.append(bytes(payload[pos: pos + length - 1]).decode())
        pos += length
        pos += _pad(pos, 4)
        if pos + 8 > end:
            raise ValueError("truncated layout")
        size, stride = _U32x2.unpack_from(payload, pos)
        sizes.append(size)
        strides.append(stride)
        pos += 8
    if pos + 8 > end:
        raise ValueError("truncated layout")
    data_offset, n = _U32x2.unpack_from(payload, pos)
    pos += 8
    pos += _pad(pos, 8)  # before the values, or the payload's final padding when there are none
    if not 0 <= end - (pos + 8 * n) < 8 or (n and end != pos + 8 * n):
        raise ValueError(f"data holds {max(end - pos, 0) // 8} values' bytes for a length of {n}")
    data = np.frombuffer(payload, dtype="<f8", count=n, offset=pos) if n else np.zeros(0)
    return MultiArray(tuple(labels), tuple(sizes), tuple(strides), data_offset, data)


class KnownLayout:
    """The serialised header of every Float64MultiArray with these labels, parsed by one struct.

    Messages of one kind differ only in their dimensions' sizes, strides and data: ``parse``
    reads all of them with a single ``unpack_from`` and checks the constant part (number of
    dimensions, label lengths and labels) with one comparison. It returns None for anything
    else, so the caller falls back to ``unpack_multiarray`` (and its precise error).
    """

    def __init__(self, labels: Sequence[str]) -> None:
        self.labels = tuple(labels)
        fmt, constant, pos = ["<I"], [len(self.labels)], 4
        const_index, size_index, stride_index, index = [0], [], [], 1
        for label in self.labels:
            text = label.encode() + b"\x00"
            pad = _pad(pos + 4 + len(text), 4)
            fmt.append(f"I{len(text)}s{pad}xII")
            constant += [len(text), text]
            const_index += [index, index + 1]
            size_index.append(index + 2)
            stride_index.append(index + 3)
            index += 4
            pos += 4 + len(text) + pad + 8
        fmt.append("II")
        pos += 8
        self._struct = struct.Struct("".join(fmt))
        self._constant = tuple(constant)
        self._const = operator.itemgetter(*const_index)
        self._sizes = operator.itemgetter(*size_index) if size_index else lambda fields: ()
        self._strides = operator.itemgetter(*stride_index) if stride_index else lambda fields: ()
        self._offset_index = index
        self.data_start = 4 + pos + _pad(pos, 8)  # in the whole sample, encapsulation included

    def sizes(self, raw: bytes) -> tuple[int, ...] | None:
        """Return the dimensions' sizes if ``raw`` starts like a sample with these labels, else None."""
        if len(raw) < self.data_start:
            return None
        fields = self._struct.unpack_from(raw, 4)
        if self._const(fields) != self._constant:
            return None
        sizes = self._sizes(fields)
        return (sizes,) if len(self.labels) == 1 else sizes

    def parse(self, raw: bytes) -> MultiArray | None:
        """Return the array if ``raw`` is a well-formed sample with these labels, else None."""
        if len(raw) < self.data_start or raw[:2] != ENCAPSULATION_LE[:2]:
            return None
        fields = self._struct.unpack_from(raw, 4)
        if self._const(fields) != self._constant:
            return None
        data_offset, n = fields[self._offset_index], fields[self._offset_index + 1]
        end = self.data_start + 8 * n
        if len(raw) != end and not (n == 0 and len(raw) - end < 8):
            return None
        data = np.frombuffer(raw, dtype="<f8", count=n, offset=self.data_start) if n else np.zeros(0)
        sizes, strides = self._sizes(fields), self._strides(fields)
        if len(self.labels) == 1:
            sizes, strides = (sizes,), (strides,)
        return MultiArray(self.labels, tuple(sizes), tuple(strides), data_offset, data)
