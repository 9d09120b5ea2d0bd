"""What a robot publishes each step: its command (geometry_msgs/TwistStamped) and the watch topics
goal, cell and mode, and the watch messages of a whole ``AgentReport``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, get_args

import numpy as np
from geometry_msgs.msg import (
    Point,
    Point32,
    PointStamped,
    Polygon,
    PolygonStamped,
    PoseWithCovarianceStamped,
    Twist,
    TwistStamped,
    Vector3,
)
from std_msgs.msg import String

from .. import topics
from ..records import (
    AgentReport,
    Command,
    Mode,
)
from .poses import encode_estimate, encode_target_estimate
from .stamps import _header, _make_header
from .wire import MAX_TEXT, MAX_VERTICES, DynamicsKind, Rejection, _expect, _floats, _guard, _Invalid, _real

MODES: tuple[str, ...] = get_args(Mode)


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
