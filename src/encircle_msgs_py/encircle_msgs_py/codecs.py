"""Codecs between the encircle records and standard ROS 2 messages.

Every record has an ``encode_<record>(record, ...) -> msg`` and a
``decode_<record>(msg, ...) -> record | Rejection``. Encoders trust their input (it comes from
our own cores) and raise ``ValueError`` on a record that cannot go on the wire. Decoders trust
nothing: a malformed message (wrong type, wrong frame or label, non-finite or implausible
numbers, an asymmetric or indefinite covariance, an unknown id, a stamp off the step grid)
decodes to a ``Rejection`` with a reason, and no decoder ever raises.

| record | message | frame |
|---|---|---|
| ``GpsFix`` | geometry_msgs/PoseWithCovarianceStamped | ``map`` |
| ``Detections`` | diagnostic_msgs/DiagnosticArray | ``robot_<i>/base_link`` (unicycle) or ``map`` (linear) |
| ``LinkTable`` | diagnostic_msgs/DiagnosticArray | ``""`` (not spatial) |
| ``ConsensusPacket`` | std_msgs/Float64MultiArray | (unstamped; carries step and round) |
| ``FloodPacket`` | std_msgs/Float64MultiArray (other labels) | (unstamped; carries step and round) |
| ``Command`` | geometry_msgs/TwistStamped | ``robot_<i>/base_link`` (unicycle) or ``map`` (linear) |
| ``Estimate`` | geometry_msgs/PoseWithCovarianceStamped | ``map`` |
| ``TargetEstimate`` | geometry_msgs/PoseWithCovarianceStamped | ``map`` |
| ``GoalPoint`` | geometry_msgs/PointStamped | ``map`` |
| ``CellPolygon`` | geometry_msgs/PolygonStamped (float32 vertices) | ``map`` |
| ``ModeStatus`` | std_msgs/String (``"mode"`` or ``"mode: reason"``, unstamped) | |
| ``CellStages`` | visualization_msgs/MarkerArray (closed LINE_STRIPs ``raw``, ``encumbrance``, ``final``) | ``map`` |
| step announcement | std_msgs/Header (stamp of the step) | ``map`` |
| ready announcement | std_msgs/Header | ``robot_<i>/base_link`` |

Time: step k is stamped t_k = k·dt_s (``sim_time_s``), written as integer nanoseconds
round(t·1e9). A decoder takes ``dt_s``, recovers k = round(t/dt) (rejecting stamps more than
``STAMP_TOLERANCE_NS`` off the grid) and returns ``stamp_s = k·dt_s``, so records whose stamp
is ``sim_time_s(step, dt_s)`` round-trip bit-exactly. Floats round-trip bit-exactly everywhere
except cells (float32 on the wire) and headings (a yaw quaternion, exact to one ulp).

Covariances in PoseWithCovariance use the row-major 6×6 layout over (x, y, z, roll, pitch,
yaw): the x, y block sits at flat indices 0, 1, 6, 7, the yaw row and column at 5 and 30..35.
Every other entry is 0 (z, roll and pitch are not estimated), except that an estimate without
heading (a linear robot) marks its yaw variance (index 35) with ``UNKNOWN_VARIANCE`` (1e9 rad²,
"unknown": PoseWithCovariance defines no "no data" mark, and a huge variance is what RViz and
other consumers read as "no information"). Decoders also accept the -1 of older recordings.
"""

from __future__ import annotations

import array
import functools
import math
import re
import struct
from collections.abc import Callable, Collection, Iterable, Sequence
from dataclasses import dataclass
from functools import wraps
from typing import Any, Literal, NamedTuple, TypeVar, get_args

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import (
    Point,
    Point32,
    PointStamped,
    Polygon,
    PolygonStamped,
    Pose,
    PoseWithCovariance,
    PoseWithCovarianceStamped,
    Quaternion,
    Twist,
    TwistStamped,
    Vector3,
)
from rosgraph_msgs.msg import Clock
from std_msgs.msg import ColorRGBA, Float64MultiArray, Header, MultiArrayDimension, MultiArrayLayout, String
from visualization_msgs.msg import Marker, MarkerArray

from . import topics
from .cdr import KnownLayout, pack_multiarray, unpack_multiarray
from .records import (
    TARGET_ID,
    AgentReport,
    BoundaryStretch,
    Command,
    ConsensusPacket,
    Detection,
    Detections,
    Estimate,
    FloodPacket,
    GpsFix,
    LinkTable,
    Mode,
    Reception,
    TargetEstimate,
)

NS_PER_S = 1_000_000_000
MAX_STAMP_S = 2**31 - 1  # builtin_interfaces/Time.sec is int32
STAMP_TOLERANCE_NS = 1_000  # a stamp may be this far off the step grid k·dt
MAX_ABS_M = 1.0e6  # plausible positions, velocities and vertices
MAX_ABS_COVARIANCE = 1.0e12  # m², rad², m·rad
MAX_ABS_INFORMATION = 1.0e12  # information blocks and vectors of the consensus
MAX_ENTITIES = 1000  # entities per consensus packet
MAX_STATUSES = 10_000  # detections per DiagnosticArray
MAX_VERTICES = 10_000  # points per boundary stretch, vertices per cell
MAX_ID = 2**31 - 1
MAX_TEXT = 1_000  # characters of a mode message
SYMMETRY_TOLERANCE = 1.0e-9  # relative to the largest entry of the matrix
UNKNOWN_VARIANCE = 1.0e9  # rad²: a linear robot's yaw, "unknown" (far beyond (2π)², so no consumer trusts it)
LEGACY_UNKNOWN_VARIANCE = -1.0  # the mark of recordings made before: sensor_msgs' "no data", not PoseWithCovariance's

DynamicsKind = Literal["linear", "unicycle"]
MODES: tuple[str, ...] = get_args(Mode)
KINDS: tuple[str, ...] = ("robot", "target", "obstacle")
FRAMES: tuple[str, ...] = ("map", "body")
STRETCH = "stretch"
LINKS_STATUS = "links"
RADIO_HARDWARE_ID = "radio"
LINK_TABLE_FRAME = ""
RECEPTION_STATUS = "reception"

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

_XY = (0, 1)
_XY_YAW = (0, 1, 5)
_IDENTITY_Q = (0.0, 0.0, 0.0, 1.0)
_QUATERNION_TOLERANCE = 1.0e-6
_STATUS_NAME = re.compile(r"^(robot|target|obstacle|stretch)/(0|[1-9][0-9]{0,9})$")
_ID_LIST = re.compile(r"^(?:[1-9][0-9]{0,9}(?:,[1-9][0-9]{0,9})*)?$")
_LINK_LIST = re.compile(r"^(?:[1-9][0-9]{0,9}>[1-9][0-9]{0,9}(?:,[1-9][0-9]{0,9}>[1-9][0-9]{0,9})*)?$")
_COV_KEYS = ("cov_xx", "cov_xy", "cov_yy")


@dataclass(frozen=True)
class Rejection:
    """Why a received message was not turned into a record."""

    reason: str


@dataclass(frozen=True)
class GoalPoint:
    """A robot's current goal, as published for watchers."""

    robot_id: int
    step: int
    stamp_s: float
    position_m: np.ndarray  # (2,)


@dataclass(frozen=True)
class CellPolygon:
    """A robot's safe cell, as published for watchers (float32 vertices on the wire)."""

    robot_id: int
    step: int
    stamp_s: float
    vertices_m: np.ndarray  # (V, 2) exterior, not closed; V = 0 for an empty cell


@dataclass(frozen=True)
class ModeStatus:
    """A robot's mode and, for ``failed``/``stopped`` typically, the reason."""

    mode: Mode
    reason: str = ""


class ReportMessages(NamedTuple):
    """The watch messages of one ``AgentReport``."""

    estimate: PoseWithCovarianceStamped
    target: PoseWithCovarianceStamped
    cell: PolygonStamped
    goal: PointStamped
    mode: String


class _Invalid(Exception):
    """Raised inside a decoder; turned into a ``Rejection`` by ``_guard``."""


R = TypeVar("R")


def _guard(what: str) -> Callable[[Callable[..., R]], Callable[..., R | Rejection]]:
    """Make a decoder total: every failure becomes a ``Rejection`` naming ``what``."""

    def wrap(decode: Callable[..., R]) -> Callable[..., R | Rejection]:
        @wraps(decode)
        def guarded(*args: object, **kwargs: object) -> R | Rejection:
            try:
                return decode(*args, **kwargs)
            except _Invalid as exc:
                return Rejection(f"{what}: {exc}")
            except Exception as exc:  # a wrong type or a broken field: never raise on receipt
                return Rejection(f"{what}: malformed message ({type(exc).__name__}: {str(exc)[:200]})")

        return guarded

    return wrap


# ---------------------------------------------------------------------------------------------
# Stamps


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


def _int(value: object, what: str, low: int = 0, high: int = MAX_ID) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise _Invalid(f"{what} must be an integer, got {type(value).__name__}")
    if not low <= int(value) <= high:
        raise _Invalid(f"{what} = {value} is out of range [{low}, {high}]")
    return int(value)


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


# ---------------------------------------------------------------------------------------------
# Numbers, covariances


def _type_name(cls: type) -> str:
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


def _expect(msg: object, cls: type) -> None:
    if not isinstance(msg, cls):
        raise _Invalid(f"expected {_type_name(cls)}, got {type(msg).__module__}.{type(msg).__name__}")


def _real(value: object, what: str, limit: float = MAX_ABS_M) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise _Invalid(f"{what} must be a number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v):
        raise _Invalid(f"{what} is not finite ({v})")
    if abs(v) >= limit:
        raise _Invalid(f"{what} = {v} is implausibly large (|value| ≥ {limit:g})")
    return v


def _floats(values: object, what: str, size: int | None = None, limit: float = MAX_ABS_M) -> np.ndarray:
    """Return a float64 copy of a numeric sequence, checked finite and bounded."""
    if isinstance(values, array.array) and values.typecode == "d":  # what rclpy delivers: no conversion
        arr = np.frombuffer(values, dtype=np.float64).copy()
    else:
        arr = np.array(values, copy=True)
        if arr.dtype.kind not in "fiu" or arr.ndim != 1:
            raise _Invalid(f"{what} must be a flat sequence of numbers")
        arr = arr.astype(np.float64)
    if size is not None and arr.size != size:
        raise _Invalid(f"{what} has {arr.size} values; expected {size}")
    if arr.size and not np.abs(arr).max() < limit:  # False for NaN too
        if not np.all(np.isfinite(arr)):
            raise _Invalid(f"{what} holds a non-finite value")
        raise _Invalid(f"{what} holds an implausibly large value (|value| ≥ {limit:g})")
    return arr


def _check_covariance(c: np.ndarray, what: str) -> np.ndarray:
    """Check that a covariance is finite, bounded, symmetric and positive semi-definite."""
    if not np.all(np.isfinite(c)):
        raise _Invalid(f"{what} holds a non-finite value")
    scale = float(np.max(np.abs(c))) if c.size else 0.0
    if scale >= MAX_ABS_COVARIANCE:
        raise _Invalid(f"{what} holds an implausibly large value (|value| ≥ {MAX_ABS_COVARIANCE:g})")
    tol = SYMMETRY_TOLERANCE * scale
    if np.max(np.abs(c - c.T)) > tol:
        raise _Invalid(f"{what} is not symmetric")
    if np.min(np.linalg.eigvalsh(c)) < -tol:
        raise _Invalid(f"{what} is not positive semi-definite")
    return c


def _pack_covariance(c: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
    """Return the flat 6×6 covariance with ``c`` on ``axes`` of (x, y, z, roll, pitch, yaw)."""
    c = np.asarray(c, dtype=np.float64)
    if c.shape != (len(axes), len(axes)):
        raise ValueError(f"covariance must be {len(axes)}×{len(axes)}, got shape {c.shape}")
    full = np.zeros((6, 6))
    full[np.ix_(axes, axes)] = c
    return full.ravel()


def _unpack_covariance(flat: object, axes: tuple[int, ...], what: str,
                       markers: Iterable[int] = ()) -> np.ndarray:
    """Return the block of ``axes`` of a flat 6×6 covariance; every other entry must be 0."""
    full = _floats(flat, what, 36, limit=MAX_ABS_COVARIANCE).reshape(6, 6)
    block = full[np.ix_(axes, axes)].copy()
    rest = full.copy()
    rest[np.ix_(axes, axes)] = 0.0
    for k in markers:
        rest[k, k] = 0.0
    if np.any(rest != 0.0):
        names = ("x", "y", "z", "roll", "pitch", "yaw")
        raise _Invalid(f"{what} has entries outside the {', '.join(names[a] for a in axes)} block")
    return _check_covariance(block, what)


def _cov2_values(c: np.ndarray) -> tuple[float, float, float]:
    c = np.asarray(c, dtype=np.float64)
    if c.shape != (2, 2):
        raise ValueError(f"covariance must be 2×2, got shape {c.shape}")
    return float(c[0, 0]), float(0.5 * (c[0, 1] + c[1, 0])), float(c[1, 1])


# ---------------------------------------------------------------------------------------------
# Poses


def quaternion_from_yaw(yaw_rad: float) -> Quaternion:
    """Return the rotation by ``yaw_rad`` about z."""
    half = 0.5 * float(yaw_rad)
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def yaw_from_quaternion(q: Quaternion) -> float:
    """Return the yaw of a rotation about z, 2·atan2(z, w).

    This inverts ``quaternion_from_yaw`` to within one ulp: (sin, cos) of neighbouring doubles
    can round to the same pair, so no decoder can be bit-exact for every heading.
    """
    return 2.0 * math.atan2(float(q.z), float(q.w))


def _pose_message(stamp_s: float, position_m: np.ndarray, orientation: Quaternion,
                  covariance: np.ndarray) -> PoseWithCovarianceStamped:
    p = np.asarray(position_m, dtype=np.float64)
    if p.shape != (2,):
        raise ValueError(f"position must have shape (2,), got {p.shape}")
    pose = Pose(position=Point(x=float(p[0]), y=float(p[1]), z=0.0), orientation=orientation)
    return PoseWithCovarianceStamped(
        header=_make_header(stamp_s, topics.MAP_FRAME),
        pose=PoseWithCovariance(pose=pose, covariance=covariance),
    )


def _pose_fields(msg: PoseWithCovarianceStamped, dt_s: float) -> tuple[int, float, np.ndarray, Quaternion]:
    """Check a map-frame pose message; return step, stamp_s, position (2,) and orientation."""
    _expect(msg, PoseWithCovarianceStamped)
    step, stamp_s = _header(msg.header, topics.MAP_FRAME, dt_s)
    position = msg.pose.pose.position
    x = _real(position.x, "position.x")
    y = _real(position.y, "position.y")
    if _real(position.z, "position.z") != 0.0:
        raise _Invalid("position.z must be 0 (planar)")
    q = msg.pose.pose.orientation
    for name in ("x", "y", "z", "w"):
        _real(getattr(q, name), f"orientation.{name}", limit=1.0 + _QUATERNION_TOLERANCE)
    return step, stamp_s, np.array([x, y]), q


def _check_identity(q: Quaternion) -> None:
    if (float(q.x), float(q.y), float(q.z), float(q.w)) != _IDENTITY_Q:
        raise _Invalid("orientation must be the identity quaternion (no heading)")


def _check_yaw_quaternion(q: Quaternion) -> None:
    if float(q.x) != 0.0 or float(q.y) != 0.0:
        raise _Invalid("orientation must be a rotation about z (x = y = 0)")
    if abs(float(q.z) ** 2 + float(q.w) ** 2 - 1.0) > _QUATERNION_TOLERANCE:
        raise _Invalid("orientation is not a unit quaternion")


def encode_gps_fix(fix: GpsFix) -> PoseWithCovarianceStamped:
    """Encode a GPS fix: map-frame position, identity orientation, the 2×2 block at 0, 1, 6, 7."""
    return _pose_message(fix.stamp_s, fix.position_m, Quaternion(), _pack_covariance(fix.covariance_m2, _XY))


@_guard("GpsFix")
def decode_gps_fix(msg: PoseWithCovarianceStamped, robot_id: int, dt_s: float) -> GpsFix | Rejection:
    """Decode the GPS fix of robot ``robot_id`` (the topic's robot)."""
    step, stamp_s, position, q = _pose_fields(msg, dt_s)
    _check_identity(q)
    cov = _unpack_covariance(msg.pose.covariance, _XY, "covariance")
    return GpsFix(robot_id, step, stamp_s, position, cov)


def yaw_variance_unknown(variance: float) -> bool:
    """Return whether an estimate's yaw variance (flat index 35) marks "no heading"."""
    return variance in (UNKNOWN_VARIANCE, LEGACY_UNKNOWN_VARIANCE)


def encode_estimate(estimate: Estimate) -> PoseWithCovarianceStamped:
    """Encode a self-estimate: heading as a yaw quaternion, covariance of (x, y, yaw).

    A linear robot (``heading_rad`` None) gets the identity orientation and yaw variance
    ``UNKNOWN_VARIANCE``.
    """
    if estimate.heading_rad is None:
        flat = _pack_covariance(estimate.covariance, _XY)
        flat[35] = UNKNOWN_VARIANCE
        orientation = Quaternion()
    else:
        flat = _pack_covariance(estimate.covariance, _XY_YAW)
        orientation = quaternion_from_yaw(estimate.heading_rad)
    return _pose_message(estimate.stamp_s, estimate.position_m, orientation, flat)


@_guard("Estimate")
def decode_estimate(msg: PoseWithCovarianceStamped, robot_id: int, dt_s: float,
                    dynamics: DynamicsKind | None = None) -> Estimate | Rejection:
    """Decode robot ``robot_id``'s self-estimate; with ``dynamics``, require its shape."""
    step, stamp_s, position, q = _pose_fields(msg, dt_s)
    flat = _floats(msg.pose.covariance, "covariance", 36, limit=MAX_ABS_COVARIANCE)
    if yaw_variance_unknown(flat[35]):
        _check_identity(q)
        cov = _unpack_covariance(flat, _XY, "covariance", markers=(5,))
        heading = None
    else:
        _check_yaw_quaternion(q)
        cov = _unpack_covariance(flat, _XY_YAW, "covariance")
        heading = yaw_from_quaternion(q)
    if dynamics == "linear" and heading is not None:
        raise _Invalid(f"a linear robot's estimate must carry no heading (yaw variance {UNKNOWN_VARIANCE:g})")
    if dynamics == "unicycle" and heading is None:
        raise _Invalid("a unicycle's estimate must carry a heading")
    return Estimate(robot_id, step, stamp_s, position, heading, cov)


def encode_target_estimate(target: TargetEstimate) -> PoseWithCovarianceStamped:
    """Encode a target estimate like a GPS fix (RViz shows its covariance ellipse)."""
    return _pose_message(target.stamp_s, target.position_m, Quaternion(),
                         _pack_covariance(target.covariance_m2, _XY))


@_guard("TargetEstimate")
def decode_target_estimate(msg: PoseWithCovarianceStamped, robot_id: int,
                           dt_s: float) -> TargetEstimate | Rejection:
    """Decode robot ``robot_id``'s estimate of the target."""
    step, stamp_s, position, q = _pose_fields(msg, dt_s)
    _check_identity(q)
    cov = _unpack_covariance(msg.pose.covariance, _XY, "covariance")
    return TargetEstimate(robot_id, step, stamp_s, position, cov)


# ---------------------------------------------------------------------------------------------
# Detections and link table (DiagnosticArray)


def _kv(key: str, value: float) -> KeyValue:
    return KeyValue(key=key, value=repr(float(value)))


def _status(name: str, hardware_id: str, values: list[KeyValue]) -> DiagnosticStatus:
    return DiagnosticStatus(level=DiagnosticStatus.OK, name=name, message="", hardware_id=hardware_id,
                            values=values)


def _cov_kvs(c: np.ndarray) -> list[KeyValue]:
    return [_kv(k, v) for k, v in zip(_COV_KEYS, _cov2_values(c), strict=True)]


def detections_frame_id(robot_id: int, frame: str) -> str:
    """Return the header frame of a camera frame: ``map`` (map axes, linear robots) or ``robot_<i>/base_link``."""
    if frame == "map":
        return "map"
    if frame == "body":
        return topics.base_link(robot_id)
    raise ValueError(f"detection frame must be 'map' or 'body', got {frame!r}")


def encode_detections(detections: Detections) -> DiagnosticArray:
    """Encode a camera frame: one DiagnosticStatus per detection and per boundary stretch.

    The header's frame is the detections' (REP 105): ``map`` when they are map-aligned vectors
    from the robot (linear robots), ``robot_<i>/base_link`` in the body frame (unicycles); every
    status's hardware_id repeats it. Detection: name ``<kind>/<id>`` (robots, the target) or
    ``obstacle/<n>`` with n = 1, 2, ... its place in this frame (obstacles have no identity),
    values x, y, cov_xx, cov_xy, cov_yy. Stretch: name ``stretch/<n>``, values px0, py0, px1,
    py1, ..., cov_xx, cov_xy, cov_yy. Floats are written with repr() so they parse back exactly.
    """
    frame_id = detections_frame_id(detections.robot_id, detections.frame)
    statuses = []
    obstacles = 0
    for d in detections.items:
        p = np.asarray(d.relative_position_m, dtype=np.float64)
        if p.shape != (2,):
            raise ValueError(f"detection {d.kind}/{d.entity_id}: position must have shape (2,)")
        if d.frame != detections.frame:
            raise ValueError(f"detection {d.kind}/{d.entity_id}: frame {d.frame!r} differs from the frame's {detections.frame!r}")
        if d.kind == "obstacle":
            obstacles += 1
            name = f"obstacle/{obstacles}"
        else:
            name = f"{d.kind}/{int(d.entity_id)}"
        statuses.append(_status(name, frame_id, [_kv("x", p[0]), _kv("y", p[1]), *_cov_kvs(d.covariance_m2)]))
    for n, o in enumerate(detections.stretches, start=1):
        v = np.asarray(o.points_m, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 2:
            raise ValueError(f"stretch {n}: points must have shape (S, 2), got {v.shape}")
        if o.frame != detections.frame:
            raise ValueError(f"stretch {n}: frame {o.frame!r} differs from the frame's {detections.frame!r}")
        values = [_kv(f"p{axis}{k}", v[k, j]) for k in range(len(v)) for j, axis in enumerate("xy")]
        statuses.append(_status(f"{STRETCH}/{n}", frame_id, values + _cov_kvs(o.covariance_m2)))
    return DiagnosticArray(header=_make_header(detections.stamp_s, frame_id), status=statuses)


def _values(status: DiagnosticStatus, what: str) -> dict[str, str]:
    """Return a status's key/value pairs; keys must be unique strings."""
    out: dict[str, str] = {}
    for kv in status.values:
        if not isinstance(kv, KeyValue) or not isinstance(kv.key, str) or not isinstance(kv.value, str):
            raise _Invalid(f"{what}: values must be diagnostic_msgs/KeyValue strings")
        if kv.key in out:
            raise _Invalid(f"{what}: duplicate key {kv.key!r}")
        out[kv.key] = kv.value
    return out


def _number(values: dict[str, str], key: str, what: str, limit: float = MAX_ABS_M) -> float:
    text = values[key]
    if len(text) > 64:
        raise _Invalid(f"{what}.{key} is too long to be a number")
    try:
        v = float(text)
    except ValueError:
        raise _Invalid(f"{what}.{key} = {text!r} is not a number") from None
    return _real(v, f"{what}.{key}", limit)


def _cov2(values: dict[str, str], what: str) -> np.ndarray:
    xx, xy, yy = (_number(values, k, what, MAX_ABS_COVARIANCE) for k in _COV_KEYS)
    return _check_covariance(np.array([[xx, xy], [xy, yy]]), f"{what} covariance")


def _detection(kind: str, entity_id: int, frame: str, values: dict[str, str], what: str,
               robot_ids: Collection[int] | None) -> Detection:
    if set(values) != {"x", "y", *_COV_KEYS}:
        raise _Invalid(f"{what}: keys {sorted(values)}; expected x, y, cov_xx, cov_xy, cov_yy")
    if kind == "target" and entity_id != TARGET_ID:
        raise _Invalid(f"{what}: the target's id is {TARGET_ID}")
    if kind != "target" and entity_id < 1:
        raise _Invalid(f"{what}: a {kind} id (or an obstacle's place) must be ≥ 1")
    if kind == "robot" and robot_ids is not None and entity_id not in robot_ids:
        raise _Invalid(f"{what}: robot {entity_id} is not in the roster")
    position = np.array([_number(values, "x", what), _number(values, "y", what)])
    return Detection(kind, None if kind == "obstacle" else entity_id, position, _cov2(values, what), frame)


def _stretch(frame: str, values: dict[str, str], what: str) -> BoundaryStretch:
    point_keys = [k for k in values if k not in _COV_KEYS]
    if not set(_COV_KEYS) <= set(values):
        raise _Invalid(f"{what}: missing cov_xx, cov_xy or cov_yy")
    n = len(point_keys) // 2
    if n < 2 or n > MAX_VERTICES or set(point_keys) != {f"p{a}{k}" for k in range(n) for a in "xy"}:
        raise _Invalid(f"{what}: point keys must be px0, py0, ..., px<S-1>, py<S-1> with 2 ≤ S ≤ {MAX_VERTICES}")
    points = np.array([[_number(values, f"p{a}{k}", what) for a in "xy"] for k in range(n)])
    return BoundaryStretch(points, _cov2(values, what), frame)


@_guard("Detections")
def decode_detections(msg: DiagnosticArray, robot_id: int, dt_s: float,
                      robot_ids: Collection[int] | None = None) -> Detections | Rejection:
    """Decode robot ``robot_id``'s camera frame; robot detections must be in ``robot_ids``.

    A malformed boundary stretch is dropped alone, its reason in ``Detections.dropped``: the
    rest of the frame still tells the robot what is around it.
    """
    _expect(msg, DiagnosticArray)
    frame_ids = {"map": "map", topics.base_link(robot_id): "body"}
    step, stamp_s = _header(msg.header, tuple(frame_ids), dt_s)
    frame = frame_ids[msg.header.frame_id]
    statuses = list(msg.status)
    if len(statuses) > MAX_STATUSES:
        raise _Invalid(f"{len(statuses)} statuses; at most {MAX_STATUSES}")
    items: list[Detection] = []
    stretches: list[BoundaryStretch] = []
    dropped: list[str] = []
    seen: set[str] = set()
    for s in statuses:
        if not isinstance(s, DiagnosticStatus):
            raise _Invalid("status entries must be diagnostic_msgs/DiagnosticStatus")
        match = _STATUS_NAME.match(s.name) if isinstance(s.name, str) else None
        if match is None:
            raise _Invalid(f"status name {s.name!r}; expected <robot|target|obstacle|stretch>/<n>")
        if s.name in seen:
            raise _Invalid(f"duplicate detection {s.name!r}")
        seen.add(s.name)
        kind, entity_id = match.group(1), _int(int(match.group(2)), f"{s.name} id")
        if s.hardware_id != msg.header.frame_id:
            raise _Invalid(f"{s.name}: hardware_id {s.hardware_id!r} differs from the header's frame "
                           f"{msg.header.frame_id!r}")
        if kind == STRETCH:
            try:
                stretches.append(_stretch(frame, _values(s, s.name), s.name))
            except _Invalid as exc:
                dropped.append(str(exc))
        else:
            items.append(_detection(kind, entity_id, frame, _values(s, s.name), s.name, robot_ids))
    return Detections(robot_id, step, stamp_s, tuple(items), tuple(stretches), frame, tuple(dropped))


def encode_link_table(table: LinkTable) -> DiagnosticArray:
    """Encode a link table: one status ``links`` with values live = "1,2,3" and links = "1>2,2>1"."""
    live = ",".join(str(int(r)) for r in table.robot_ids)
    links = ",".join(f"{int(s)}>{int(r)}" for s, r in sorted(table.links))
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name=LINKS_STATUS, message="",
                              hardware_id=RADIO_HARDWARE_ID,
                              values=[KeyValue(key="live", value=live), KeyValue(key="links", value=links)])
    return DiagnosticArray(header=_make_header(table.stamp_s, LINK_TABLE_FRAME), status=[status])


@_guard("LinkTable")
def decode_link_table(msg: DiagnosticArray, dt_s: float,
                      robot_ids: Collection[int] | None = None) -> LinkTable | Rejection:
    """Decode a link table; live robots must be in ``robot_ids`` and links join live robots."""
    _expect(msg, DiagnosticArray)
    step, stamp_s = _header(msg.header, LINK_TABLE_FRAME, dt_s)
    statuses = list(msg.status)
    if len(statuses) != 1 or not isinstance(statuses[0], DiagnosticStatus) or statuses[0].name != LINKS_STATUS:
        raise _Invalid(f"expected exactly one status named {LINKS_STATUS!r}")
    values = _values(statuses[0], LINKS_STATUS)
    if set(values) != {"live", "links"}:
        raise _Invalid(f"keys {sorted(values)}; expected live, links")
    roster = None if robot_ids is None else (
        robot_ids if isinstance(robot_ids, frozenset) else frozenset(robot_ids))
    parsed = _parse_links(values["live"], values["links"], roster)  # cached: the radio graph rarely changes
    if isinstance(parsed, str):
        raise _Invalid(parsed)
    live, links = parsed
    return LinkTable(step, stamp_s, live, links)


@functools.lru_cache(maxsize=64)
def _parse_links(live_text: str, links_text: str,
                 roster: frozenset[int] | None) -> tuple[tuple[int, ...], frozenset[tuple[int, int]]] | str:
    """Return a link table's live robots and links from its two texts, or why they are invalid."""
    if not _ID_LIST.match(live_text) or not _LINK_LIST.match(links_text):
        return "live must read like '1,2,3' and links like '1>2,2>1'"
    try:
        live = tuple(_int(int(t), "robot id", 1) for t in live_text.split(",") if t)
        pairs = [tuple(_int(int(t), "robot id", 1) for t in p.split(">")) for p in links_text.split(",") if p]
    except _Invalid as exc:
        return str(exc)
    if len(set(live)) != len(live):
        return f"live robots {live} hold a duplicate"
    if roster is not None and not set(live) <= roster:
        return f"live robots {sorted(set(live) - roster)} are not in the roster"
    links = frozenset(pairs)
    if len(links) != len(pairs):
        return "links hold a duplicate pair"
    live_set = set(live)
    for s, r in links:
        if s == r or s not in live_set or r not in live_set:
            return f"link {s}>{r} must join two different live robots"
    return live, links


def encode_reception(reception: Reception) -> DiagnosticArray:
    """Encode one robot's reception: one status ``reception`` (hardware id = the robot's frame)
    with values senders = "2,5" and live = "1" | "0"."""
    senders = ",".join(str(int(s)) for s in reception.senders)
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name=RECEPTION_STATUS, message="",
                              hardware_id=topics.base_link(reception.robot_id),
                              values=[KeyValue(key="senders", value=senders),
                                      KeyValue(key="live", value="1" if reception.live else "0")])
    return DiagnosticArray(header=_make_header(reception.stamp_s, topics.base_link(reception.robot_id)),
                           status=[status])


@_guard("Reception")
def decode_reception(msg: DiagnosticArray, robot_id: int, dt_s: float,
                     robot_ids: Collection[int] | None = None) -> Reception | Rejection:
    """Decode one robot's reception; senders must be other robots of ``robot_ids``, ascending."""
    _expect(msg, DiagnosticArray)
    frame = topics.base_link(robot_id)
    step, stamp_s = _header(msg.header, frame, dt_s)
    statuses = list(msg.status)
    if len(statuses) != 1 or not isinstance(statuses[0], DiagnosticStatus) or statuses[0].name != RECEPTION_STATUS:
        raise _Invalid(f"expected exactly one status named {RECEPTION_STATUS!r}")
    if statuses[0].hardware_id != frame:
        raise _Invalid(f"hardware_id {statuses[0].hardware_id!r}; expected {frame!r}")
    values = _values(statuses[0], RECEPTION_STATUS)
    if set(values) != {"senders", "live"}:
        raise _Invalid(f"keys {sorted(values)}; expected live, senders")
    if values["live"] not in ("0", "1"):
        raise _Invalid(f"live is {values['live']!r}; expected '0' or '1'")
    if not _ID_LIST.match(values["senders"]):
        raise _Invalid("senders must read like '2,5'")
    senders = tuple(_int(int(t), "robot id", 1) for t in values["senders"].split(",") if t)
    if any(b <= a for a, b in zip(senders, senders[1:], strict=False)):
        raise _Invalid("senders must be ascending and unique")
    if robot_id in senders:
        raise _Invalid(f"robot {robot_id} is among its own senders")
    if robot_ids is not None and not set(senders) <= set(robot_ids):
        raise _Invalid(f"senders {sorted(set(senders) - set(robot_ids))} are not in the roster")
    live = values["live"] == "1"
    if senders and not live:
        raise _Invalid("a robot the world counts failed hears nobody")
    return Reception(robot_id, step, stamp_s, senders, live)


# ---------------------------------------------------------------------------------------------
# Consensus packet (Float64MultiArray, the hot path)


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


# ---------------------------------------------------------------------------------------------
# Flood packet (Float64MultiArray, exact fusion by flooding)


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


# ---------------------------------------------------------------------------------------------
# Command (TwistStamped)


def command_frame(robot_id: int, dynamics: DynamicsKind) -> str:
    """Return the frame of a command: the body for a unicycle, ``map`` for a linear robot."""
    if dynamics not in ("linear", "unicycle"):
        raise ValueError(f"dynamics must be 'linear' or 'unicycle', got {dynamics!r}")
    return topics.base_link(robot_id) if dynamics == "unicycle" else topics.MAP_FRAME


def encode_command(command: Command, dynamics: DynamicsKind) -> TwistStamped:
    """Encode a command stamped with the step it answers: linear.x/y and angular.z."""
    v = np.asarray(command.linear_mps, dtype=np.float64)
    if v.shape != (2,):
        raise ValueError(f"linear_mps must have shape (2,), got {v.shape}")
    twist = Twist(linear=Vector3(x=float(v[0]), y=float(v[1]), z=0.0),
                  angular=Vector3(x=0.0, y=0.0, z=float(command.angular_radps)))
    return TwistStamped(header=_make_header(command.stamp_s, command_frame(command.robot_id, dynamics)),
                        twist=twist)


@_guard("Command")
def decode_command(msg: TwistStamped, robot_id: int, dt_s: float,
                   dynamics: DynamicsKind | None = None) -> Command | Rejection:
    """Decode robot ``robot_id``'s command; with ``dynamics``, require its frame.

    A map-frame (linear robot) command has angular.z = 0; a body-frame (unicycle) command
    has linear.y = 0 (it moves along its heading only).
    """
    _expect(msg, TwistStamped)
    frames = ((command_frame(robot_id, dynamics),) if dynamics is not None
              else (topics.MAP_FRAME, topics.base_link(robot_id)))
    step, stamp_s = _header(msg.header, frames, dt_s)
    lin, ang = msg.twist.linear, msg.twist.angular
    vx, vy = _real(lin.x, "linear.x"), _real(lin.y, "linear.y")
    omega = _real(ang.z, "angular.z")
    if _real(lin.z, "linear.z") != 0.0 or _real(ang.x, "angular.x") != 0.0 or _real(ang.y, "angular.y") != 0.0:
        raise _Invalid("linear.z, angular.x and angular.y must be 0 (planar)")
    if msg.header.frame_id == topics.MAP_FRAME and omega != 0.0:
        raise _Invalid("a map-frame (linear robot) command must have angular.z = 0")
    if msg.header.frame_id != topics.MAP_FRAME and vy != 0.0:
        raise _Invalid("a body-frame (unicycle) command must have linear.y = 0")
    return Command(robot_id, step, stamp_s, np.array([vx, vy]), omega)


# ---------------------------------------------------------------------------------------------
# Goal, cell, mode (watch topics)


def encode_goal(goal: GoalPoint) -> PointStamped:
    """Encode a goal as a map-frame point."""
    p = np.asarray(goal.position_m, dtype=np.float64)
    if p.shape != (2,):
        raise ValueError(f"goal must have shape (2,), got {p.shape}")
    return PointStamped(header=_make_header(goal.stamp_s, topics.MAP_FRAME),
                        point=Point(x=float(p[0]), y=float(p[1]), z=0.0))


@_guard("GoalPoint")
def decode_goal(msg: PointStamped, robot_id: int, dt_s: float) -> GoalPoint | Rejection:
    """Decode robot ``robot_id``'s goal."""
    _expect(msg, PointStamped)
    step, stamp_s = _header(msg.header, topics.MAP_FRAME, dt_s)
    x, y = _real(msg.point.x, "point.x"), _real(msg.point.y, "point.y")
    if _real(msg.point.z, "point.z") != 0.0:
        raise _Invalid("point.z must be 0 (planar)")
    return GoalPoint(robot_id, step, stamp_s, np.array([x, y]))


def encode_cell(cell: CellPolygon) -> PolygonStamped:
    """Encode a cell as a map-frame polygon; vertices are rounded to float32 (Point32).

    No algorithm consumes a cell from the wire: it is published for watchers only.
    """
    v = np.asarray(cell.vertices_m, dtype=np.float64).reshape(-1, 2).astype(np.float32)
    points = [Point32(x=float(x), y=float(y), z=0.0) for x, y in v]
    return PolygonStamped(header=_make_header(cell.stamp_s, topics.MAP_FRAME), polygon=Polygon(points=points))


@_guard("CellPolygon")
def decode_cell(msg: PolygonStamped, robot_id: int, dt_s: float) -> CellPolygon | Rejection:
    """Decode robot ``robot_id``'s cell: no vertices (empty) or at least three."""
    _expect(msg, PolygonStamped)
    step, stamp_s = _header(msg.header, topics.MAP_FRAME, dt_s)
    points = list(msg.polygon.points)
    if len(points) in (1, 2) or len(points) > MAX_VERTICES:
        raise _Invalid(f"{len(points)} vertices; expected 0 or 3..{MAX_VERTICES}")
    if not all(isinstance(p, Point32) for p in points):
        raise _Invalid("vertices must be geometry_msgs/Point32")
    flat = _floats([c for p in points for c in (p.x, p.y, p.z)], "vertices")
    xyz = flat.reshape(-1, 3)
    if np.any(xyz[:, 2] != 0.0):
        raise _Invalid("vertex z must be 0 (planar)")
    # What the wire delivers: float32 (a message built in-process may hold float64 values).
    return CellPolygon(robot_id, step, stamp_s, xyz[:, :2].astype(np.float32).astype(np.float64))


def encode_mode(status: ModeStatus) -> String:
    """Encode a mode as plain text: ``"keep"``, or ``"stopped: non-finite estimate"``."""
    if status.mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {status.mode!r}")
    return String(data=f"{status.mode}: {status.reason}" if status.reason else status.mode)


@_guard("ModeStatus")
def decode_mode(msg: String) -> ModeStatus | Rejection:
    """Decode a mode text; the mode must be one of ``MODES``."""
    _expect(msg, String)
    text = msg.data
    if not isinstance(text, str) or len(text) > MAX_TEXT:
        raise _Invalid(f"data must be text of at most {MAX_TEXT} characters")
    mode, colon, reason = text.partition(":")
    if mode not in MODES:
        raise _Invalid(f"mode {mode!r}; expected one of {', '.join(MODES)}")
    if colon and reason.startswith(" "):
        reason = reason[1:]
    return ModeStatus(mode, reason)


def encode_report(report: AgentReport) -> ReportMessages:
    """Encode everything a robot publishes for watchers after a step."""
    e = report.estimate
    return ReportMessages(
        estimate=encode_estimate(e),
        target=encode_target_estimate(report.target),
        cell=encode_cell(CellPolygon(e.robot_id, e.step, e.stamp_s, report.cell_m)),
        goal=encode_goal(GoalPoint(e.robot_id, e.step, e.stamp_s, report.goal_m)),
        mode=encode_mode(ModeStatus(report.mode, report.reason)),
    )


# ---------------------------------------------------------------------------------------------
# Clock, step and ready announcements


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


# ---------------------------------------------------------------------------------------------
# Cell construction stages (Fig. 6, watch topic ``/robot_<i>/cell_stages``)

CELL_STAGES: tuple[str, ...] = ("raw", "encumbrance", "final")
"""Marker namespaces: the raw Voronoi cell ∩ R_s disc, after the body compensation only, the safe cell."""
CELL_STAGE_STEPS = 10
"""Robots publish their cell stages every this many steps (steps k with k % 10 == 0)."""
_STAGE_COLOURS = {"raw": (0.5, 0.5, 0.5), "encumbrance": (1.0, 0.5, 0.05), "final": (0.17, 0.63, 0.17)}
_STAGE_WIDTH_M = 0.05


@dataclass(frozen=True)
class CellStages:
    """One robot's cell at the stages of its construction, at one step (paper Fig. 6)."""

    robot_id: int
    step: int
    stamp_s: float
    stages: dict[str, np.ndarray]  # name in CELL_STAGES → (V, 2) exterior, not closed


def _exterior(shape: object) -> np.ndarray | None:
    """Return the (V, 2) open exterior of a polygon (anything with ``exterior.coords``) or array."""
    if shape is None:
        return None
    coords = getattr(getattr(shape, "exterior", None), "coords", None)
    xy = np.asarray(coords if coords is not None else shape, dtype=np.float64)
    if xy.size == 0:
        return None
    xy = xy.reshape(-1, 2)
    if len(xy) > 1 and np.array_equal(xy[0], xy[-1]):
        xy = xy[:-1]
    return xy if len(xy) >= 3 else None


def encode_cell_stages(robot_id: int, step: int, stamp_s: float, **stages: object) -> MarkerArray:
    """Encode the stages given as ``raw=``, ``encumbrance=``, ``final=`` (polygons or (V, 2) arrays).

    One closed LINE_STRIP per stage present, namespace = stage name, id = ``robot_id``, frame
    ``map``; a stage that is None or empty is left out.
    """
    unknown = set(stages) - set(CELL_STAGES)
    if unknown:
        raise ValueError(f"unknown cell stages {sorted(unknown)}; expected {CELL_STAGES}")
    header = _make_header(stamp_s, topics.MAP_FRAME)
    markers = []
    for name in CELL_STAGES:
        xy = _exterior(stages.get(name))
        if xy is None:
            continue
        ring = np.vstack([xy, xy[:1]])
        r, g, b = _STAGE_COLOURS[name]
        markers.append(Marker(header=header, ns=name, id=int(robot_id), type=Marker.LINE_STRIP, action=Marker.ADD,
                              scale=Vector3(x=_STAGE_WIDTH_M, y=0.0, z=0.0),
                              color=ColorRGBA(r=r, g=g, b=b, a=1.0), points=[Point(x=float(x), y=float(y), z=0.0) for x, y in ring]))
    return MarkerArray(markers=markers)


@_guard("CellStages")
def decode_cell_stages(msg: MarkerArray, robot_id: int, dt_s: float) -> CellStages | Rejection:
    """Decode robot ``robot_id``'s cell stages; every marker must share one stamp.

    Each stage is one closed ring (its last point repeats its first) of planar points, at most
    one marker per stage, every marker's id ``robot_id``.
    """
    _expect(msg, MarkerArray)
    stages: dict[str, np.ndarray] = {}
    step = None
    for m in msg.markers:
        if not isinstance(m, Marker):
            raise _Invalid("markers must be visualization_msgs/Marker")
        if m.ns not in CELL_STAGES or m.type != Marker.LINE_STRIP:
            raise _Invalid(f"marker {m.ns!r} of type {m.type}; expected LINE_STRIPs {CELL_STAGES}")
        if m.ns in stages:
            raise _Invalid(f"stage {m.ns!r} appears twice")
        if m.id != robot_id:
            raise _Invalid(f"stage {m.ns!r} has id {m.id}; expected the robot's id {robot_id}")
        k, _ = _header(m.header, topics.MAP_FRAME, dt_s)
        if step is not None and k != step:
            raise _Invalid("the stages carry different stamps")
        step = k
        if len(m.points) < 4 or len(m.points) > MAX_VERTICES:
            raise _Invalid(f"stage {m.ns!r} has {len(m.points)} points; expected a closed ring of 4..{MAX_VERTICES}")
        xyz = _floats([c for p in m.points for c in (p.x, p.y, p.z)], f"stage {m.ns!r}").reshape(-1, 3)
        if np.any(xyz[:, 2] != 0.0):
            raise _Invalid(f"stage {m.ns!r}: point z must be 0 (planar)")
        xy = xyz[:, :2]
        if not np.array_equal(xy[0], xy[-1]) or np.array_equal(xy[0], xy[-2]):
            raise _Invalid(f"stage {m.ns!r} is not a closed ring (last point = first, the one before it not)")
        stages[m.ns] = xy[:-1]
    if step is None:
        raise _Invalid("no stage")
    return CellStages(robot_id, step, sim_time_s(step, dt_s), stages)


def serialize(msg: Any) -> bytes:
    """Return ``msg`` as CDR bytes, exactly as a ROS 2 publisher puts it on the wire (for recordings)."""
    from rclpy.serialization import serialize_message

    return serialize_message(msg)


def encode_summary(text: str) -> String:
    """Return the run's final summary (the metrics.json text) as a std_msgs/String."""
    return String(data=text)
