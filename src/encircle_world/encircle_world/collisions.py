"""Clearances and collisions from the truth (docs/original_implementation.md §9, §11.10).

Clearance = distance minus the radii involved: robot–robot ``‖x_i − x_j‖ − (δ_i + δ_j)``,
robot–target and robot–punctual obstacle ``‖x_i − p‖ − δ_i`` (points have radius 0), and
robot–extended obstacle ``d(x_i, polygon) − δ_i`` with d the signed distance to the
polygon's boundary (negative inside). A clearance < 0 is a collision event. Classes with
nothing to measure against have clearance +inf.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import shapely
from encircle_msgs_py.records import TARGET_ID
from shapely.geometry import Polygon

CollisionKind = Literal["robot_robot", "robot_target", "robot_punctual", "robot_extended"]


@dataclass(frozen=True)
class CollisionEvent:
    """One contact: robot ``robot_id`` with ``other_id`` (a robot, TARGET_ID or an obstacle id)."""

    kind: CollisionKind
    robot_id: int
    other_id: int
    clearance_m: float

    @property
    def key(self) -> tuple[str, int, int]:
        return (self.kind, self.robot_id, self.other_id)


@dataclass(frozen=True)
class Clearance:
    """Per-robot minimum clearance to each class of body, in roster order, and the contacts."""

    robot_ids: tuple[int, ...]
    robot_robot_m: np.ndarray  # (N,) to the nearest other robot
    robot_target_m: np.ndarray  # (N,)
    robot_punctual_m: np.ndarray  # (N,) to the nearest punctual obstacle
    robot_extended_m: np.ndarray  # (N,) to the nearest extended obstacle
    events: tuple[CollisionEvent, ...] = field(default_factory=tuple)

    @property
    def per_robot_m(self) -> np.ndarray:
        """(N,) each robot's clearance to anything."""
        stack = np.vstack([self.robot_robot_m, self.robot_target_m, self.robot_punctual_m, self.robot_extended_m])
        return stack.min(axis=0) if stack.shape[1] else np.zeros(0)

    @property
    def min_clearance_m(self) -> float:
        """The smallest clearance of any robot to anything (+inf without robots)."""
        return _min(self.per_robot_m)

    @property
    def min_robot_clearance_m(self) -> float:
        return _min(self.robot_robot_m)

    @property
    def min_target_clearance_m(self) -> float:
        return _min(self.robot_target_m)

    @property
    def min_obstacle_clearance_m(self) -> float:
        """The smallest clearance to a punctual or extended obstacle."""
        return min(_min(self.robot_punctual_m), _min(self.robot_extended_m))


def _min(values: np.ndarray) -> float:
    return float(np.min(values)) if len(values) else float("inf")


def _signed_distance(points: np.ndarray, polygon: Polygon) -> np.ndarray:
    d = shapely.distance(shapely.points(points), polygon.boundary)
    inside = shapely.contains_xy(polygon, points[:, 0], points[:, 1])
    return np.where(inside, -d, d)


def clearances(robot_positions: np.ndarray, robot_radii: np.ndarray, target_position: np.ndarray,
               punctual_positions: np.ndarray, extended_polygons: Sequence[Polygon], *,
               robot_ids: Sequence[int] | None = None, punctual_ids: Sequence[int] | None = None,
               extended_ids: Sequence[int] | None = None) -> Clearance:
    """Return every robot's clearances and the collision events (clearance < 0).

    Ids default to 1…N, 1…M and 1…P in the order given.
    """
    x = np.asarray(robot_positions, dtype=float).reshape(-1, 2)
    r = np.asarray(robot_radii, dtype=float).reshape(-1)
    n = len(x)
    pts = np.asarray(punctual_positions, dtype=float).reshape(-1, 2)
    rids = tuple(robot_ids) if robot_ids is not None else tuple(range(1, n + 1))
    pids = tuple(punctual_ids) if punctual_ids is not None else tuple(range(1, len(pts) + 1))
    eids = tuple(extended_ids) if extended_ids is not None else tuple(range(1, len(extended_polygons) + 1))
    events: list[CollisionEvent] = []

    # Robot–robot: ‖x_i − x_j‖ − (δ_i + δ_j).
    rr = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=2) - (r[:, None] + r[None, :])
    np.fill_diagonal(rr, np.inf)
    robot_robot = rr.min(axis=1) if n > 1 else np.full(n, np.inf)
    for i, j in zip(*np.nonzero(np.triu(rr < 0.0, k=1)), strict=True):
        events.append(CollisionEvent("robot_robot", rids[i], rids[j], float(rr[i, j])))

    # Robot–target: ‖x_i − T‖ − δ_i.
    rt = np.linalg.norm(x - np.asarray(target_position, dtype=float).reshape(1, 2), axis=1) - r
    for i in np.flatnonzero(rt < 0.0):
        events.append(CollisionEvent("robot_target", rids[i], TARGET_ID, float(rt[i])))

    # Robot–punctual obstacle: ‖x_i − p_m‖ − δ_i.
    if len(pts):
        rp = np.linalg.norm(x[:, None, :] - pts[None, :, :], axis=2) - r[:, None]
        robot_punctual = rp.min(axis=1)
        for i, m in zip(*np.nonzero(rp < 0.0), strict=True):
            events.append(CollisionEvent("robot_punctual", rids[i], pids[m], float(rp[i, m])))
    else:
        robot_punctual = np.full(n, np.inf)

    # Robot–extended obstacle: signed distance to the polygon − δ_i.
    robot_extended = np.full(n, np.inf)
    if n:
        for k, poly in enumerate(extended_polygons):
            re = _signed_distance(x, poly) - r
            robot_extended = np.minimum(robot_extended, re)
            for i in np.flatnonzero(re < 0.0):
                events.append(CollisionEvent("robot_extended", rids[i], eids[k], float(re[i])))

    events.sort(key=lambda e: (e.kind, e.robot_id, e.other_id))
    return Clearance(robot_ids=rids, robot_robot_m=robot_robot, robot_target_m=rt,
                     robot_punctual_m=robot_punctual, robot_extended_m=robot_extended, events=tuple(events))
