"""Poses with covariance: the GPS fix, a robot's estimate and its target estimate
(geometry_msgs/PoseWithCovarianceStamped, the 6×6 layout of the package docstring).
"""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import (
    Point,
    Pose,
    PoseWithCovariance,
    PoseWithCovarianceStamped,
    Quaternion,
)

from .. import topics
from ..records import (
    Estimate,
    GpsFix,
    TargetEstimate,
)
from .stamps import _header, _make_header
from .wire import (
    MAX_ABS_COVARIANCE,
    DynamicsKind,
    Rejection,
    _expect,
    _floats,
    _guard,
    _Invalid,
    _pack_covariance,
    _real,
    _unpack_covariance,
)

UNKNOWN_VARIANCE = 1.0e9  # rad²: a linear robot's yaw, "unknown" (far beyond (2π)², so no consumer trusts it)
LEGACY_UNKNOWN_VARIANCE = -1.0  # the mark of recordings made before: sensor_msgs' "no data", not PoseWithCovariance's
_XY = (0, 1)
_XY_YAW = (0, 1, 5)
_IDENTITY_Q = (0.0, 0.0, 0.0, 1.0)
_QUATERNION_TOLERANCE = 1.0e-6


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
