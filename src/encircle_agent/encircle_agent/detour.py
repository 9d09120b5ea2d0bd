"""Round an obstacle that hides the goal: head for the end of the boundary in the way (beyond the paper).

The paper's reach goal (eq. 16) is the weighted centroid of a ring about the target over the
cell; when a wall stands between the robot and the target, the cell ends at the wall's face and
the centroid lies on that face: the robot waits there, pressed against the wall, for as long as
the target stays behind it (a local minimum of every goal-seeking rule that looks only at the
straight line). The same holds for a search point behind a wall.

This is the tangent rule of the Bug family of planners (Kamon, Rivlin and Rimon, "TangentBug",
1998), restricted to what the robot has: the visible stretches of the extended obstacles'
boundary its own camera reports this step (``ObstacleShape``, map frame), nothing of the map.

1. Stretches whose ends lie within ``2 · clearance`` of another stretch are one barrier (the
   robot cannot pass between them); the barrier's free ends (an end no other stretch of it
   comes near) are the places the robot can pass it. An end cut by the camera's range slides
   along the wall as the robot moves, which walks it along the wall to the real end.
2. The goal is *hidden* when the segment x̂ → goal crosses a stretch or a gap of a barrier.
3. Each free end e gives a waypoint w = e + clearance · n, with n perpendicular to x̂ → e on
   the side away from the barrier, so the robot passes the end at ``clearance``.
4. The waypoint with the shortest way x̂ → w → goal is taken; while the goal stays hidden the
   side chosen last (left or right of x̂ → goal) is kept unless the other side's way is shorter
   by ``SWITCH_RATIO``: a Bug robot that changes its mind every step walks back and forth along
   the wall.

The planner then puts its Gaussian on the waypoint instead of the ring (planner.py). The cell
still decides where the robot may go: the waypoint only chooses which way round.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from shapely import STRtree
from shapely.geometry import LineString, Point

SWITCH_RATIO = 0.7
"""The other side is taken only when its way is shorter than this share of the kept side's."""


def _geometry(points: np.ndarray) -> LineString | Point:
    return LineString(points) if len(points) >= 2 else Point(points[0])


class Barriers:
    """One step's visible stretches as barriers for a given clearance (items 1–2 of the module docstring).

    Built once per step and shared by every goal the robot checks: the geometries, the groups
    (union–find on ends within ``2 · clearance`` of another stretch), the bridges across the
    gaps too narrow to pass and the free ends are computed once, the groups only when a goal is
    hidden.
    """

    def __init__(self, stretches: Sequence[np.ndarray], clearance_m: float) -> None:
        if not clearance_m > 0.0:
            raise ValueError(f"clearance_m: expected > 0, got {clearance_m!r}")
        self.clearance_m = float(clearance_m)
        self.join_m = 2.0 * self.clearance_m
        self.points = [np.asarray(s, dtype=float).reshape(-1, 2) for s in stretches if len(s) >= 1]
        self.lines = [_geometry(p) for p in self.points]
        self._groups: tuple[list[list[int]], list[tuple[int, LineString]], dict[int, list[np.ndarray]]] | None = None

    def groups(self) -> tuple[list[list[int]], list[tuple[int, LineString]], dict[int, list[np.ndarray]]]:
        """Return the barriers (lists of stretch indices), the bridges (stretch, segment) and each stretch's free ends."""
        if self._groups is None:
            parent = list(range(len(self.lines)))

            def find(i: int) -> int:
                while parent[i] != i:
                    parent[i] = parent[parent[i]]
                    i = parent[i]
                return i

            tree = STRtree(self.lines)
            bridges: list[tuple[int, LineString]] = []
            free: dict[int, list[np.ndarray]] = {}
            for i, pts in enumerate(self.points):
                for end in (pts[0], pts[-1]):
                    tip = Point(end)
                    joined = False
                    for j in tree.query(tip.buffer(self.join_m)):
                        j = int(j)
                        line = self.lines[j]
                        if j != i and line.distance(tip) <= self.join_m:
                            joined = True
                            parent[find(i)] = find(j)
                            other = line.interpolate(line.project(tip)) if isinstance(line, LineString) else line
                            bridges.append((i, LineString([tip, other])))
                    if not joined:  # an end no other stretch comes near: a place to pass the barrier
                        free.setdefault(i, []).append(np.asarray(end, dtype=float))
            members: dict[int, list[int]] = {}
            for i in range(len(self.lines)):
                members.setdefault(find(i), []).append(i)
            self._groups = (list(members.values()), bridges, free)
        return self._groups


class Detour:
    """The waypoint round the barrier that hides a goal, and the side kept between steps (module docstring)."""

    def __init__(self) -> None:
        self.side = 0  # +1 left of x̂ → goal, −1 right, 0 none chosen (the goal was in view)

    def waypoint(self, position_m: np.ndarray, goal_m: np.ndarray, barriers: Barriers) -> np.ndarray | None:
        """Return where to head instead of ``goal_m``, or None when no stretch hides it."""
        x = np.asarray(position_m, dtype=float).reshape(2)
        goal = np.asarray(goal_m, dtype=float).reshape(2)
        pts, lines = barriers.points, barriers.lines
        if not pts or float(np.linalg.norm(goal - x)) < 1e-9 or not np.isfinite(goal).all():
            self.side = 0
            return None
        segment = LineString([x, goal])
        if not any(segment.distance(line) <= barriers.join_m for line in lines):
            self.side = 0
            return None
        groups, bridges, free = barriers.groups()
        # Where the way crosses a stretch, or a gap of a barrier too narrow to pass.
        crossings = [(i, segment.intersection(line)) for i, line in enumerate(lines) if isinstance(line, LineString)]
        crossings += [(i, segment.intersection(b)) for i, b in bridges]
        crossings = [(i, c) for i, c in crossings if not c.is_empty]
        if not crossings:
            self.side = 0
            return None
        # The first barrier along the way is the one to pass now.
        first = min(crossings, key=lambda ic: segment.project(ic[1].centroid))[0]
        members = next(b for b in groups if first in b)
        along = goal - x
        cloud = np.vstack([pts[i] for i in members])
        clearance = barriers.clearance_m
        best: dict[int, tuple[float, np.ndarray]] = {}
        for end in (e for i in members for e in free.get(i, [])):
            ray = end - x
            length = float(np.linalg.norm(ray))
            if length < 1e-9:
                continue
            normal = np.array([-ray[1], ray[0]]) / length  # left of x̂ → e
            # Away from the barrier: the side of the ray its other points are not on.
            lean = float(np.mean((cloud - x) @ normal))
            w = end + (clearance if lean <= 0.0 else -clearance) * normal
            side = 1 if along[0] * (w - x)[1] - along[1] * (w - x)[0] >= 0.0 else -1
            cost = float(np.linalg.norm(w - x) + np.linalg.norm(goal - w))
            if side not in best or cost < best[side][0]:
                best[side] = (cost, w)
        if not best:  # every end joined (the barrier closes round the goal): no way round it in view
            return None
        choice = min(best, key=lambda s: best[s][0])
        if self.side in best and choice != self.side and not best[choice][0] < SWITCH_RATIO * best[self.side][0]:
            choice = self.side
        self.side = choice
        return best[choice][1].copy()


def detour_clearance(body_radius_m: float, camera_coverage_m: float) -> float:
    """Return how far from a barrier's end the robot passes it: its body, the camera's λ and as much again."""
    return 2.0 * (float(body_radius_m) + float(camera_coverage_m))
