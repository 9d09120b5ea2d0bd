"""Stamps: step k is t_k = k·dt_s, written as integer nanoseconds; decoders recover k and reject a stamp
off the step grid (package docstring, "Time").
"""

from __future__ import annotations

import math
from collections.abc import Collection

import numpy as np
from builtin_interfaces.msg import Time
from std_msgs.msg import Header

from .wire import _guard, _int, _Invalid

NS_PER_S = 1_000_000_000
MAX_STAMP_S = 2**31 - 1  # builtin_interfaces/Time.sec is int32
STAMP_TOLERANCE_NS = 1_000  # a stamp may be this far off the step grid k·dt


def sim_time_s(step: int, dt_s: float) -> float:
    """Return the canonical sim time of step k, t_k = k·dt_s (the stamp_s of its records)."""
    return step * dt_s


def stamp_from_seconds(t_s: float) -> Time:
    """Return the ROS time of sim time ``t_s`` ≥ 0, as integer nanoseconds round(t·1e9)."""
    t = float(t_s)
    if not math.isfinite(t) or t < 0.0:
        raise ValueError(f"stamp must be finite and non-negative, got {t_s!r}")
    sec, nanosec = divmod(round(t * 1e9), NS_PER_S)
    if sec > MAX_STAMP_S:
        raise ValueError(f"stamp {t_s!r} s is beyond builtin_interfaces/Time ({MAX_STAMP_S} s)")
    return Time(sec=int(sec), nanosec=int(nanosec))


def nanoseconds_from_stamp(stamp: Time) -> int:
    """Return a ROS time as integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def seconds_from_stamp(stamp: Time) -> float:
    """Return a ROS time in seconds (the inverse of ``stamp_from_seconds`` to the nanosecond)."""
    return nanoseconds_from_stamp(stamp) / NS_PER_S


def _step_of(stamp: Time, dt_s: float) -> int:
    """Return the step k of a stamp on the grid k·dt_s, or raise ``_Invalid``."""
    if not isinstance(stamp, Time):
        raise _Invalid(f"stamp must be builtin_interfaces/Time, got {type(stamp).__name__}")
    if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and dt_s > 0.0):
        raise _Invalid(f"dt_s must be a positive number, got {dt_s!r}")
    sec = stamp.sec
    if isinstance(sec, int | np.integer) and not isinstance(sec, bool) and sec < 0:
        raise _Invalid(f"stamp is negative ({sec} s)")
    sec = _int(sec, "stamp.sec", 0, MAX_STAMP_S)
    nanosec = _int(stamp.nanosec, "stamp.nanosec", 0, NS_PER_S - 1)
    ns = sec * NS_PER_S + nanosec
    step = round(ns / (dt_s * 1e9))
    expected = round(sim_time_s(step, dt_s) * 1e9)
    if abs(ns - expected) > STAMP_TOLERANCE_NS:
        raise _Invalid(f"stamp {ns / NS_PER_S!r} s is not on the step grid k·dt_s (dt_s = {dt_s!r})")
    return step


@_guard("stamp")
def step_from_stamp(stamp: Time, dt_s: float) -> int:
    """Return the step k whose stamp is k·dt_s, or a Rejection for a stamp off the grid."""
    return _step_of(stamp, dt_s)


def _header(header: Header, frame_id: str | Collection[str], dt_s: float) -> tuple[int, float]:
    """Check a header's frame; return (step, stamp_s) of its stamp."""
    if not isinstance(header, Header):
        raise _Invalid(f"header must be std_msgs/Header, got {type(header).__name__}")
    frames = (frame_id,) if isinstance(frame_id, str) else tuple(frame_id)
    if header.frame_id not in frames:
        raise _Invalid(f"frame_id is {header.frame_id!r}; expected {' or '.join(repr(f) for f in frames)}")
    step = _step_of(header.stamp, dt_s)
    return step, sim_time_s(step, dt_s)


def _make_header(stamp_s: float, frame_id: str) -> Header:
    return Header(stamp=stamp_from_seconds(stamp_s), frame_id=frame_id)
