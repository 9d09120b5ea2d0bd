"""The world's watch messages: RViz markers, the truth as poses, the per-step metrics.

Pure functions from the world's truth and the robots' published records to standard ROS 2
messages (an adapter module: it imports message types, never rclpy). All in the ``map``
frame, metres and radians (REP 103).

``/world/truth`` (geometry_msgs/PoseArray): ``poses[0..N-1]`` the robots in roster order
(heading as a yaw quaternion, identity for linear robots), ``poses[N]`` the target, then the
punctual obstacles in id order. ``/world/markers`` (visualization_msgs/MarkerArray), one
namespace per kind, marker id = entity id: ``robots`` (cylinders of the body radius, grey
once failed), ``headings`` (arrows, unicycles), ``target`` (sphere), ``formation`` (the circle
of radius R about the true target), ``obstacles`` (punctual, spheres), ``extended`` (closed
LINE_STRIPs, static), ``cells`` (each robot's published safe cell, closed LINE_STRIP) and
``goals`` (spheres). ``/world/metrics`` (diagnostic_msgs/DiagnosticArray): one status
``world`` with the step, time, clearances, contacts, collisions and robots per mode.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from encircle_msgs_py.codecs import quaternion_from_yaw
from geometry_msgs.msg import Point, Pose, PoseArray, Quaternion, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from encircle_msgs_py import topics

from .world import WorldTruth

CIRCLE_POINTS = 72
LINE_WIDTH_M = 0.08
BODY_HEIGHT_M = 0.3
ARROW_LENGTH_M = 1.0
TARGET_DIAMETER_M = 0.6
OBSTACLE_DIAMETER_M = 0.5
GOAL_DIAMETER_M = 0.3

_ROBOT = ColorRGBA(r=0.12, g=0.47, b=0.71, a=0.9)
_FAILED = ColorRGBA(r=0.5, g=0.5, b=0.5, a=0.9)
_TARGET = ColorRGBA(r=0.84, g=0.15, b=0.16, a=1.0)
_FORMATION = ColorRGBA(r=0.84, g=0.15, b=0.16, a=0.6)
_OBSTACLE = ColorRGBA(r=0.2, g=0.2, b=0.2, a=1.0)
_EXTENDED = ColorRGBA(r=0.35, g=0.25, b=0.1, a=1.0)
_CELL = ColorRGBA(r=0.17, g=0.63, b=0.17, a=0.8)
_GOAL = ColorRGBA(r=1.0, g=0.5, b=0.05, a=0.9)
_FOREVER = Duration(sec=0, nanosec=0)


def _header(stamp: Time) -> Header:
    return Header(stamp=stamp, frame_id=topics.MAP_FRAME)


def _pose(xy: np.ndarray, yaw_rad: float | None = None) -> Pose:
    q = Quaternion() if yaw_rad is None or not np.isfinite(yaw_rad) else quaternion_from_yaw(yaw_rad)
    return Pose(position=Point(x=float(xy[0]), y=float(xy[1]), z=0.0), orientation=q)


def _marker(ns: str, marker_id: int, kind: int, stamp: Time, color: ColorRGBA, scale: Vector3,
            pose: Pose | None = None, points: Iterable[Point] = ()) -> Marker:
    return Marker(header=_header(stamp), ns=ns, id=int(marker_id), type=kind, action=Marker.ADD,
                  pose=pose if pose is not None else Pose(), scale=scale, color=color,
                  lifetime=_FOREVER, points=list(points))


def _delete(ns: str, marker_id: int, stamp: Time) -> Marker:
    return Marker(header=_header(stamp), ns=ns, id=int(marker_id), action=Marker.DELETE)


def _ring(xy: np.ndarray, closed: bool = True) -> list[Point]:
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if closed and len(xy):
        xy = np.vstack([xy, xy[:1]])
    return [Point(x=float(x), y=float(y), z=0.0) for x, y in xy]


def truth_poses(truth: WorldTruth, stamp: Time) -> PoseArray:
    """Return the truth as poses: robots (roster order), the target, then punctual obstacles."""
    poses = [_pose(p, h) for p, h in zip(truth.robot_positions_m, truth.robot_headings_rad, strict=True)]
    poses.append(_pose(truth.target_m))
    poses += [_pose(p) for p in truth.obstacle_positions_m]
    return PoseArray(header=_header(stamp), poses=poses)


def robot_markers(truth: WorldTruth, radii_m: Mapping[int, float], stamp: Time) -> list[Marker]:
    """Return a cylinder of the body radius per robot and a heading arrow per unicycle."""
    out = []
    for i, p, h in zip(truth.robot_ids, truth.robot_positions_m, truth.robot_headings_rad, strict=True):
        d = 2.0 * float(radii_m[i])
        color = _ROBOT if i in truth.live_ids else _FAILED
        body = _pose(p)
        body.position.z = BODY_HEIGHT_M / 2.0
        out.append(_marker("robots", i, Marker.CYLINDER, stamp, color, Vector3(x=d, y=d, z=BODY_HEIGHT_M), body))
        if np.isfinite(h):
            out.append(_marker("headings", i, Marker.ARROW, stamp, color,
                               Vector3(x=ARROW_LENGTH_M, y=0.1, z=0.1), _pose(p, float(h))))
    return out


def target_markers(truth: WorldTruth, formation_radius_m: float, stamp: Time) -> list[Marker]:
    """Return the target (sphere) and the formation circle of radius R about it."""
    d = TARGET_DIAMETER_M
    angles = np.linspace(0.0, 2.0 * np.pi, CIRCLE_POINTS, endpoint=False)
    circle = truth.target_m + formation_radius_m * np.column_stack([np.cos(angles), np.sin(angles)])
    return [
        _marker("target", 0, Marker.SPHERE, stamp, _TARGET, Vector3(x=d, y=d, z=d), _pose(truth.target_m)),
        _marker("formation", 0, Marker.LINE_STRIP, stamp, _FORMATION, Vector3(x=LINE_WIDTH_M), points=_ring(circle)),
    ]


def obstacle_markers(truth: WorldTruth, stamp: Time) -> list[Marker]:
    """Return a sphere per punctual obstacle."""
    d = OBSTACLE_DIAMETER_M
    return [_marker("obstacles", j, Marker.SPHERE, stamp, _OBSTACLE, Vector3(x=d, y=d, z=d), _pose(p))
            for j, p in zip(truth.obstacle_ids, truth.obstacle_positions_m, strict=True)]


def extended_obstacle_markers(polygons_m: Mapping[int, np.ndarray], stamp: Time) -> list[Marker]:
    """Return a closed LINE_STRIP per extended obstacle (static: publish rarely or latched)."""
    return [_marker("extended", j, Marker.LINE_STRIP, stamp, _EXTENDED, Vector3(x=2 * LINE_WIDTH_M),
                    points=_ring(xy)) for j, xy in sorted(polygons_m.items())]


def cell_markers(cells_m: Mapping[int, np.ndarray], stamp: Time) -> list[Marker]:
    """Return each robot's safe cell as a closed LINE_STRIP; an empty cell deletes its marker."""
    out = []
    for i, xy in sorted(cells_m.items()):
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        if len(xy) < 3:
            out.append(_delete("cells", i, stamp))
        else:
            out.append(_marker("cells", i, Marker.LINE_STRIP, stamp, _CELL, Vector3(x=LINE_WIDTH_M),
                               points=_ring(xy)))
    return out


def goal_markers(goals_m: Mapping[int, np.ndarray], stamp: Time) -> list[Marker]:
    """Return a small sphere at each robot's published goal."""
    d = GOAL_DIAMETER_M
    return [_marker("goals", i, Marker.SPHERE, stamp, _GOAL, Vector3(x=d, y=d, z=d), _pose(xy))
            for i, xy in sorted(goals_m.items())]


def world_markers(truth: WorldTruth, radii_m: Mapping[int, float], formation_radius_m: float,
                  cells_m: Mapping[int, np.ndarray], goals_m: Mapping[int, np.ndarray], stamp: Time,
                  extended_m: Mapping[int, np.ndarray] | None = None) -> MarkerArray:
    """Return every marker of one step; the static extended obstacles only when given."""
    markers = (robot_markers(truth, radii_m, stamp) + target_markers(truth, formation_radius_m, stamp)
               + obstacle_markers(truth, stamp) + cell_markers(cells_m, stamp) + goal_markers(goals_m, stamp))
    if extended_m is not None:
        markers += extended_obstacle_markers(extended_m, stamp)
    return MarkerArray(markers=markers)


def metrics_status(stamp: Time, values: Mapping[str, object], warn: bool = False) -> DiagnosticArray:
    """Return the per-step metrics as one DiagnosticStatus ``world`` (floats written with repr).

    ``warn`` raises the level to WARN (a contact this step).
    """
    kvs = [KeyValue(key=k, value=repr(float(v)) if isinstance(v, float) else str(v)) for k, v in values.items()]
    level = DiagnosticStatus.WARN if warn else DiagnosticStatus.OK
    status = DiagnosticStatus(level=level, name="world", message="", hardware_id="world",
                              values=kvs)
    return DiagnosticArray(header=Header(stamp=stamp, frame_id=""), status=[status])
