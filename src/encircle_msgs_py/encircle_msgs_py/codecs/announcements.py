"""The lockstep announcements: ``/clock``, the world's step, a robot's ready, and the run's summary.
"""

from __future__ import annotations

from collections.abc import Collection

from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header, String

from .. import topics
from .stamps import MAX_STAMP_S, NS_PER_S, _header, _make_header, sim_time_s, stamp_from_seconds
from .wire import Rejection, _expect, _guard, _int, _Invalid


def encode_clock(stamp_s: float) -> Clock:
    """Encode the sim time for ``/clock``."""
    return Clock(clock=stamp_from_seconds(stamp_s))


def encode_step(step: int, dt_s: float) -> Header:
    """Encode the world's announcement that step k's inputs are published: its stamp, ``map``."""
    return _make_header(sim_time_s(int(step), dt_s), topics.MAP_FRAME)


@_guard("step")
def decode_step(msg: Header, dt_s: float) -> int | Rejection:
    """Decode a step announcement into its step k."""
    _expect(msg, Header)
    step, _ = _header(msg, topics.MAP_FRAME, dt_s)
    return step


def encode_ready(robot_id: int, stamp_s: float = 0.0) -> Header:
    """Encode a robot's announcement that it is up: its base_link frame, stamped."""
    return _make_header(stamp_s, topics.base_link(robot_id))


@_guard("ready")
def decode_ready(msg: Header, robot_ids: Collection[int] | None = None) -> int | Rejection:
    """Decode a ready announcement into the robot id; it must be in ``robot_ids``."""
    _expect(msg, Header)
    robot_id = topics.robot_id_from_frame(msg.frame_id)
    if robot_id is None:
        raise _Invalid(f"frame_id {msg.frame_id!r}; expected robot_<id>/base_link")
    if robot_ids is not None and robot_id not in robot_ids:
        raise _Invalid(f"robot {robot_id} is not in the roster")
    if not isinstance(msg.stamp, Time):
        raise _Invalid("stamp must be builtin_interfaces/Time")
    _int(msg.stamp.sec, "stamp.sec", 0, MAX_STAMP_S)
    _int(msg.stamp.nanosec, "stamp.nanosec", 0, NS_PER_S - 1)
    return robot_id


def encode_summary(text: str) -> String:
    """Return the run's final summary (the metrics.json text) as a std_msgs/String."""
    return String(data=text)
