"""Consensus packets (std_msgs/Float64MultiArray, the hot path): the WLS consensus packet and the flood
packet of exact fusion, their labelled layouts, and decoding a whole round of raw packets at once.
"""

from __future__ import annotations

import array
import functools
import struct
from collections.abc import Collection, Sequence

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

from ..cdr import KnownLayout, pack_multiarray, unpack_multiarray
from ..records import (
    ConsensusPacket,
    FloodPacket,
)
from .wire import (
    MAX_ABS_INFORMATION,
    MAX_ENTITIES,
    MAX_ID,
    SYMMETRY_TOLERANCE,
    Rejection,
    _expect,
    _floats,
    _guard,
    _int,
    _Invalid,
)

# Float64MultiArray layout of a ConsensusPacket: the header as labelled dimensions, then K rows
# of CONSENSUS_ROW_FIELDS, then the N indicator values, then the N last-heard steps.
CONSENSUS_LABELS: tuple[str, ...] = ("sender", "step", "round", "degree", "done", "entities", "indicator",
                                     "heard")
CONSENSUS_ROW_FIELDS: tuple[str, ...] = ("entity_id", "F00", "F01", "F10", "F11", "a0", "a1")
CONSENSUS_ROW = len(CONSENSUS_ROW_FIELDS)
_CONSENSUS_STRIDES = (0, 0, 0, 0, 0, CONSENSUS_ROW, 1, 1)
# Float64MultiArray layout of a FloodPacket: the header as labelled dimensions, then R rows of
# FLOOD_ROW_FIELDS (records grouped by origin), then the M known origin ids.
FLOOD_LABELS: tuple[str, ...] = ("sender", "step", "round", "done", "records", "known")
FLOOD_ROW_FIELDS: tuple[str, ...] = ("origin_id", "entity_id", "F00", "F01", "F10", "F11", "a0", "a1")
FLOOD_ROW = len(FLOOD_ROW_FIELDS)
_FLOOD_STRIDES = (0, 0, 0, 0, FLOOD_ROW, 1)


def _consensus_wire(packet: ConsensusPacket) -> tuple[list[int], np.ndarray]:
    """Return the dimension sizes and the data of a consensus packet (``encode_consensus_packet``)."""
    ids = np.asarray(packet.entity_ids, dtype=np.float64).reshape(-1, 1)
    k = len(ids)
    information = np.asarray(packet.information, dtype=np.float64)
    vector = np.asarray(packet.information_vector, dtype=np.float64)
    if information.shape != (k, 2, 2) or vector.shape != (k, 2):
        raise ValueError(f"information must be ({k}, 2, 2) and ({k}, 2), got {information.shape}, {vector.shape}")
    indicator = (np.zeros(0) if packet.component_indicator is None
                 else np.asarray(packet.component_indicator, dtype=np.float64).ravel())
    heard = (np.zeros(0) if packet.heard_steps is None
             else np.asarray(packet.heard_steps, dtype=np.float64).ravel())
    data = np.concatenate([np.hstack([ids, information.reshape(k, 4), vector]).ravel(), indicator, heard])
    header = [int(packet.sender_id), int(packet.step), int(packet.round), int(packet.degree), int(bool(packet.done))]
    if min(header) < 0 or max(header) >= 2**32:
        raise ValueError(f"sender, step, round and degree must be in [0, 2³²), got {header[:4]}")
    return [*header, k, len(indicator), len(heard)], data


def _message(labels: tuple[str, ...], sizes: list[int], strides: tuple[int, ...], data: np.ndarray) -> Float64MultiArray:
    dims = [MultiArrayDimension(label=label, size=size, stride=stride)
            for label, size, stride in zip(labels, sizes, strides, strict=True)]
    msg = Float64MultiArray(layout=MultiArrayLayout(dim=dims, data_offset=0))
    msg.data = array.array("d", data.tobytes())
    return msg


def encode_consensus_packet(packet: ConsensusPacket) -> Float64MultiArray:
    """Encode a consensus packet as a flat float64 array, bit-exact.

    ``layout.dim`` carries the header as labelled dimensions, in this order:
    sender (size = sender id), step (size = k), round (size = r), degree (size = d),
    done (size = 0 | 1), entities (size = K, stride = 7), indicator (size = N or 0, stride = 1),
    heard (size = N or 0, stride = 1); the scalar ones have stride 0. ``data`` holds K rows of
    [entity_id, F00, F01, F10, F11, a0, a1] (F_j = C_j⁻¹ row-major, a_j = C_j⁻¹ z_j, eq. 4),
    then the N indicator values, then the N last-heard steps (−1: never); ``data_offset`` is 0.
    No indicator (None), no last-heard steps (None): size 0.
    """
    sizes, data = _consensus_wire(packet)
    return _message(CONSENSUS_LABELS, sizes, _CONSENSUS_STRIDES, data)


def serialize_consensus_packet(packet: ConsensusPacket) -> bytes:
    """Return ``encode_consensus_packet(packet)`` already serialised (for ``publish(bytes)``)."""
    sizes, data = _consensus_wire(packet)
    return pack_multiarray(CONSENSUS_LABELS, sizes, _CONSENSUS_STRIDES, data)


@functools.cache
def _known_layout(labels: tuple[str, ...]) -> KnownLayout:
    return KnownLayout(labels)


_SENDER_PREFIX = b"\x07\x00\x00\x00sender\x00"  # the first dimension's label, as CDR writes it


def packet_sender(raw: bytes) -> int | None:
    """Return the sender id of a serialised consensus or flood packet without decoding it.

    None when the bytes do not start like a packet (first dimension ``sender``); for dropping
    a robot's own packets, which the shared topic echoes, before any work.
    """
    if len(raw) < 24 or raw[8:19] != _SENDER_PREFIX or raw[4:8] == b"\x00\x00\x00\x00":
        return None
    return int.from_bytes(raw[20:24], "little")


def peek_packet(raw: bytes, flood: bool = False) -> tuple[int, int, int] | None:
    """Return (sender, step, round) of a serialised consensus (or flood) packet, checking only its layout.

    For sorting a round's packets on arrival; ``decode_packets`` checks them fully before use.
    None when the bytes are not a packet of that kind.
    """
    sizes = (_known_layout(FLOOD_LABELS if flood else CONSENSUS_LABELS).sizes(raw)
             if isinstance(raw, bytes) else None)
    return None if sizes is None else (sizes[0], sizes[1], sizes[2])


def _layout_sizes(msg: Float64MultiArray | bytes, labels: tuple[str, ...],
                  strides: tuple[int, ...]) -> tuple[list[int], object]:
    """Check a labelled Float64MultiArray layout; return the dimensions' sizes and the raw data.

    ``msg`` is the message or its serialised bytes (a raw subscription). One pass over the
    dimensions: labels and their order, integer sizes and strides in [0, 2³²), the expected
    strides, ``data_offset`` 0.
    """
    if isinstance(msg, bytes | bytearray | memoryview):
        parsed = _known_layout(labels).parse(msg)  # one struct for a packet of the expected kind
        if parsed is None:
            try:
                parsed = unpack_multiarray(msg)
            except (ValueError, UnicodeDecodeError, struct.error) as exc:
                raise _Invalid(f"malformed serialised Float64MultiArray ({exc})") from None
        got, sizes, got_strides, offset, data = parsed
    else:
        _expect(msg, Float64MultiArray)
        dims = msg.layout.dim
        if not all(isinstance(d, MultiArrayDimension) for d in dims):
            raise _Invalid("layout.dim entries must be std_msgs/MultiArrayDimension")
        got = tuple(d.label for d in dims)
        sizes = [d.size for d in dims]
        got_strides = [d.stride for d in dims]
        offset, data = msg.layout.data_offset, msg.data
        for label, size, stride in zip(labels, sizes, got_strides, strict=False):
            if type(size) is not int or type(stride) is not int or not (0 <= size < 2**32 and 0 <= stride < 2**32):
                _int(size, f"{label} size", 0, 2**32 - 1)
                _int(stride, f"{label} stride", 0, 2**32 - 1)
    # (Serialised sizes and strides are uint32 by construction.)
    if got != labels:
        raise _Invalid(f"layout labels {list(got)}; expected {list(labels)}")
    if offset != 0:
        raise _Invalid("layout.data_offset must be 0")
    if tuple(got_strides) != strides:
        raise _Invalid(f"strides {list(got_strides)}; expected {list(strides)}")
    return list(sizes), data


def _entity_ids(column: np.ndarray, entity_ids: Collection[int] | None) -> tuple[int, ...]:
    """Return a column of entity ids as ints: non-negative integers, unique, expected."""
    allowed = None if entity_ids is None else (
        entity_ids if isinstance(entity_ids, frozenset) else frozenset(entity_ids))
    ids = _valid_ids(column.tobytes(), allowed)  # every packet of a run has the same few layouts
    if isinstance(ids, str):
        raise _Invalid(ids)
    return ids


@functools.lru_cache(maxsize=256)
def _valid_ids(raw: bytes, allowed: frozenset[int] | None) -> tuple[int, ...] | str:
    """Return the float64 ids in ``raw`` as ints, or why they are invalid (cached by value)."""
    column = np.frombuffer(raw, dtype=np.float64)
    ints = column.astype(np.int64)  # exact: |values| < MAX_ABS_INFORMATION, checked before
    if len(ints) and not (np.array_equal(ints, column) and 0 <= ints.min() and ints.max() <= MAX_ID):
        return "entity ids must be non-negative integers"
    ids = tuple(ints.tolist())
    unique = set(ids)
    if len(unique) != len(ids):
        return "entity ids hold a duplicate"
    if allowed is not None and not unique <= allowed:
        return f"entities {sorted(unique - allowed)} are not expected"
    return ids


def _information_faults(blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return per (R, 4) row-major 2×2 information block: asymmetric (R,), indefinite (R,).

    Tolerances are relative to each block's largest entry.
    """
    f00, f01, f10, f11 = blocks.T
    scale = np.abs(blocks).max(axis=1, initial=0.0)
    tol = SYMMETRY_TOLERANCE * scale
    asymmetric = np.abs(f01 - f10) > tol
    # A symmetric 2×2 block is PSD iff its diagonal and determinant are non-negative.
    indefinite = (np.minimum(f00, f11) < -tol) | (f00 * f11 - f01 * f10 < -tol * scale)
    return asymmetric, indefinite


def _check_information(blocks: np.ndarray) -> None:
    """Check (R, 4) row-major 2×2 information blocks: symmetric and positive semi-definite."""
    asymmetric, indefinite = _information_faults(blocks)
    if asymmetric.any():
        raise _Invalid("an information block is not symmetric")
    if indefinite.any():
        raise _Invalid("an information block is not positive semi-definite")


def decode_packets(msgs: Sequence[Float64MultiArray | bytes], flood: bool = False,
                   robot_ids: Collection[int] | None = None,
                   entity_ids: Collection[int] | None = None) -> list[ConsensusPacket | FloodPacket | Rejection]:
    """Decode a round's consensus (or, ``flood``, flooding) packets at once: the same checks.

    Each message is checked as ``decode_consensus_packet`` / ``decode_flood_packet`` does, but the
    information blocks of all of them in one vectorised pass (the per-call cost of the array
    checks, not their size, is what a round of many small packets pays).
    """
    decode = decode_flood_packet if flood else decode_consensus_packet
    what = "FloodPacket" if flood else "ConsensusPacket"
    out: list = [decode(m, robot_ids, entity_ids, check_blocks=False) for m in msgs]
    kept = [i for i, p in enumerate(out) if not isinstance(p, Rejection) and len(p.information)]
    if not kept:
        return out
    blocks = np.concatenate([out[i].information.reshape(-1, 4) for i in kept])
    asymmetric, indefinite = _information_faults(blocks)
    if not (asymmetric.any() or indefinite.any()):
        return out
    starts = np.cumsum([0] + [len(out[i].information) for i in kept[:-1]])
    bad_asymmetric = np.logical_or.reduceat(asymmetric, starts)
    bad_indefinite = np.logical_or.reduceat(indefinite, starts)
    for i, a, d in zip(kept, bad_asymmetric, bad_indefinite, strict=True):
        if a:
            out[i] = Rejection(f"{what}: an information block is not symmetric")
        elif d:
            out[i] = Rejection(f"{what}: an information block is not positive semi-definite")
    return out


@_guard("ConsensusPacket")
def decode_consensus_packet(msg: Float64MultiArray | bytes, robot_ids: Collection[int] | None = None,
                            entity_ids: Collection[int] | None = None,
                            check_blocks: bool = True) -> ConsensusPacket | Rejection:
    """Decode a consensus packet (the message, or its serialised bytes from a raw subscription).

    The sender must be in ``robot_ids``, the entities in ``entity_ids``.

    Checks the labels and their order, sizes against len(data), finite and bounded values,
    integer unique entity ids, K ≤ MAX_ENTITIES, and symmetric positive semi-definite F blocks;
    the array checks are vectorised (this runs for every packet of every round).
    ``check_blocks=False`` leaves the F blocks to the caller (``decode_packets`` checks a whole
    round's at once).
    """
    (sender, step, rnd, degree, done, k, n, h), raw = _layout_sizes(msg, CONSENSUS_LABELS, _CONSENSUS_STRIDES)
    if sender < 1 or sender > MAX_ID or (robot_ids is not None and sender not in robot_ids):
        raise _Invalid(f"sender {sender} is not a robot of the roster")
    if done > 1:
        raise _Invalid(f"done is {done}; expected 0 or 1")
    if k > MAX_ENTITIES:
        raise _Invalid(f"{k} entities; at most {MAX_ENTITIES}")
    if robot_ids is not None:
        if degree > max(len(robot_ids) - 1, 0):
            raise _Invalid(f"degree {degree} exceeds the roster's {len(robot_ids) - 1} other robots")
        if n not in (0, len(robot_ids)):
            raise _Invalid(f"indicator has {n} values; expected 0 or {len(robot_ids)}")
        if h not in (0, len(robot_ids)):
            raise _Invalid(f"heard has {h} values; expected 0 or {len(robot_ids)}")
    data = _floats(raw, "data", CONSENSUS_ROW * k + n + h, limit=MAX_ABS_INFORMATION)
    rows = data[: CONSENSUS_ROW * k].reshape(k, CONSENSUS_ROW)
    id_tuple = _entity_ids(rows[:, 0], entity_ids)
    heard = data[CONSENSUS_ROW * k + n:]
    if h and not (np.array_equal(heard, np.round(heard)) and heard.min() >= -1.0):
        raise _Invalid("heard steps must be integers ≥ −1")
    if check_blocks:
        _check_information(rows[:, 1:5])
    # ``data`` is a fresh copy: the record's arrays may be views of it.
    return ConsensusPacket(
        sender_id=sender, step=step, round=rnd, entity_ids=id_tuple,
        information=rows[:, 1:5].reshape(k, 2, 2), information_vector=rows[:, 5:7],
        degree=degree, component_indicator=data[CONSENSUS_ROW * k: CONSENSUS_ROW * k + n] if n else None,
        done=bool(done), heard_steps=heard if h else None,
    )


def _flood_wire(packet: FloodPacket) -> tuple[list[int], np.ndarray]:
    """Return the dimension sizes and the data of a flooding packet (``encode_flood_packet``)."""
    r = len(packet.origin_ids)
    information = np.asarray(packet.information, dtype=np.float64).reshape(-1, 4)
    vector = np.asarray(packet.information_vector, dtype=np.float64).reshape(-1, 2)
    if len(packet.entity_ids) != r or information.shape != (r, 4) or vector.shape != (r, 2):
        raise ValueError(f"a flood packet of {r} rows needs {r} entity ids, ({r}, 2, 2) information and "
                         f"({r}, 2) vectors; got {len(packet.entity_ids)}, {information.shape}, {vector.shape}")
    if any(b < a for a, b in zip(packet.origin_ids, packet.origin_ids[1:], strict=False)):
        raise ValueError("flood packet rows must be grouped by origin, origins ascending")
    header = [int(packet.sender_id), int(packet.step), int(packet.round), int(bool(packet.done))]
    if min(header) < 0 or max(header) >= 2**32:
        raise ValueError(f"sender, step and round must be in [0, 2³²), got {header[:3]}")
    known = np.asarray(packet.known_origins, dtype=np.float64)
    data = np.empty(FLOOD_ROW * r + len(known))
    rows = data[: FLOOD_ROW * r].reshape(r, FLOOD_ROW)
    rows[:, 0] = packet.origin_ids
    rows[:, 1] = packet.entity_ids
    rows[:, 2:6] = information
    rows[:, 6:8] = vector
    data[FLOOD_ROW * r:] = known
    return [*header, r, len(known)], data


def encode_flood_packet(packet: FloodPacket) -> Float64MultiArray:
    """Encode a flooding packet as a flat float64 array, bit-exact.

    ``layout.dim`` carries the header as labelled dimensions, in this order: sender (size =
    sender id), step (size = k), round (size = r), done (size = 0 | 1), all stride 0; records
    (size = R rows, stride = 8); known (size = M, stride = 1). ``data`` holds R rows of
    [origin_id, entity_id, F00, F01, F10, F11, a0, a1] (F_j = C_j⁻¹ row-major, a_j = C_j⁻¹ z_j,
    eq. 4), grouped by origin with origins ascending, then the M known origin ids ascending.
    """
    sizes, data = _flood_wire(packet)
    return _message(FLOOD_LABELS, sizes, _FLOOD_STRIDES, data)


def serialize_flood_packet(packet: FloodPacket) -> bytes:
    """Return ``encode_flood_packet(packet)`` already serialised (for ``publish(bytes)``)."""
    sizes, data = _flood_wire(packet)
    return pack_multiarray(FLOOD_LABELS, sizes, _FLOOD_STRIDES, data)


@functools.lru_cache(maxsize=1024)
def _flood_ids(id_rows: bytes, known_bytes: bytes, sender: int, robot_ids: frozenset[int] | None,
               entity_ids: frozenset[int] | None) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]] | str:
    """Check a flood packet's (origin, entity) columns and known origins; return them as ints, or why not.

    ``id_rows``: the R × 2 float64 [origin_id, entity_id] columns; ``known_bytes``: the M known
    origins (``decode_flood_packet``). Cached by value: the ids repeat from step to step.
    """
    pairs = np.frombuffer(id_rows, dtype=np.float64).reshape(-1, 2)
    known_column = np.frombuffer(known_bytes, dtype=np.float64)
    if np.any((known_column != np.round(known_column)) | (known_column < 1) | (known_column > MAX_ID)):
        return "known origins must be positive integers"
    known = tuple(known_column.astype(np.int64).tolist())
    if any(b <= a for a, b in zip(known, known[1:], strict=False)):
        return "known origins must be ascending and unique"
    known_set = set(known)
    if sender not in known_set:
        return f"the sender {sender} is not among its known origins"
    if robot_ids is not None and not known_set <= robot_ids:
        return f"origins {sorted(known_set - robot_ids)} are not robots of the roster"
    origins = pairs[:, 0]
    if np.any((origins != np.round(origins)) | (origins < 1) | (origins > MAX_ID)):
        return "record origins must be positive integers"
    origin_ids = tuple(origins.astype(np.int64).tolist())
    if any(b < a for a, b in zip(origin_ids, origin_ids[1:], strict=False)):
        return "records must be grouped by origin, origins ascending"
    if not set(origin_ids) <= known_set:
        return f"record origins {sorted(set(origin_ids) - known_set)} are not among the known origins"
    column = pairs[:, 1]
    if np.any((column != np.round(column)) | (column < 0) | (column > MAX_ID)):
        return "entity ids must be non-negative integers"
    ids = tuple(column.astype(np.int64).tolist())
    if len(set(zip(origin_ids, ids, strict=True))) != len(ids):
        return "an origin's record holds an entity twice"
    if entity_ids is not None and not set(ids) <= entity_ids:
        return f"entities {sorted(set(ids) - entity_ids)} are not expected"
    return origin_ids, ids, known


@_guard("FloodPacket")
def decode_flood_packet(msg: Float64MultiArray | bytes, robot_ids: Collection[int] | None = None,
                        entity_ids: Collection[int] | None = None, check_blocks: bool = True) -> FloodPacket | Rejection:
    """Decode a flooding packet (the message, or its serialised bytes from a raw subscription).

    Sender and origins must be in ``robot_ids``, entities in ``entity_ids``.

    Checks the labels and their order, sizes against len(data), finite and bounded values,
    integer ids, rows grouped by ascending origin with no (origin, entity) pair twice, every
    origin (and the sender) among the known origins, known origins ascending and unique,
    R ≤ MAX_ENTITIES², and symmetric positive semi-definite F blocks (vectorised).
    """
    (sender, step, rnd, done, r, m), raw = _layout_sizes(msg, FLOOD_LABELS, _FLOOD_STRIDES)
    if sender < 1 or sender > MAX_ID or (robot_ids is not None and sender not in robot_ids):
        raise _Invalid(f"sender {sender} is not a robot of the roster")
    if done > 1:
        raise _Invalid(f"done is {done}; expected 0 or 1")
    if r > MAX_ENTITIES * MAX_ENTITIES or m > MAX_ENTITIES:
        raise _Invalid(f"{r} records and {m} known origins; at most {MAX_ENTITIES ** 2} and {MAX_ENTITIES}")
    data = _floats(raw, "data", FLOOD_ROW * r + m, limit=MAX_ABS_INFORMATION)
    rows = data[: FLOOD_ROW * r].reshape(r, FLOOD_ROW)
    # Every packet of a run has one of a few id layouts: their checks are cached by value.
    roster = None if robot_ids is None else robot_ids if isinstance(robot_ids, frozenset) else frozenset(robot_ids)
    expected = None if entity_ids is None else entity_ids if isinstance(entity_ids, frozenset) else frozenset(entity_ids)
    checked = _flood_ids(rows[:, :2].tobytes(), data[FLOOD_ROW * r:].tobytes(), sender, roster, expected)
    if isinstance(checked, str):
        raise _Invalid(checked)
    origin_ids, ids, known = checked
    if check_blocks:
        _check_information(rows[:, 2:6])
    return FloodPacket(
        sender_id=sender, step=step, round=rnd, origin_ids=origin_ids, entity_ids=ids,
        information=rows[:, 2:6].reshape(r, 2, 2), information_vector=rows[:, 6:8],
        known_origins=known, done=bool(done),
    )
