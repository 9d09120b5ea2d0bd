"""Obstacles: extended polygons (fixed) and punctual obstacles (static, random walk, path).

Punctual obstacle motions:

* ``static``: never moves.
* ``random_walk`` (docs/original_implementation.md §10.2): a heading φ ~ U[0, 2π) is drawn from the obstacle's own
  "obstacle" stream and held ``hold_steps`` steps, moving ``speed·dt`` per step. A step that
  would leave the map is clipped to the map edge and forces a new heading next step (as the
  reference's clip). Beyond the reference, a step whose segment would touch an extended
  obstacle is not taken: the obstacle stays put this step and draws a new heading next step.
* ``path``: back and forth along the polyline ``(position_m, *waypoints_m)`` at ``speed``
  (the first waypoint is skipped if it equals ``position_m``), so it starts at ``position_m``.
  A scripted path is not checked against the map or the polygons (the scenario's job).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from encircle_msgs_py.scenario.model import ExtendedObstacleSpec, MapSpec, PunctualObstacleSpec
from shapely.geometry import LineString, Polygon


@dataclass(frozen=True)
class EdgePiece:
    """The part t ∈ [t0, t1] of edge ``edge`` (from ``a_m`` to ``b_m``, of ``edges`` edges) of polygon ``polygon``."""

    polygon: int
    edge: int
    edges: int
    a_m: np.ndarray  # (2,)
    b_m: np.ndarray  # (2,)
    t0: float
    t1: float

    def continues_into(self, other: EdgePiece) -> bool:
        """Return whether ``other`` starts at the corner where this piece ends (the next edge of the same ring)."""
        return (self.polygon == other.polygon and other.edge == (self.edge + 1) % self.edges
                and self.t1 >= 1.0 - 1e-9 and other.t0 <= 1e-9)


@dataclass(frozen=True)
class ExtendedObstacles:
    """The extended obstacles' polygons with a spatial index, in id order."""

    ids: tuple[int, ...]
    polygons: tuple[Polygon, ...]
    tree: shapely.STRtree

    @classmethod
    def from_specs(cls, specs: Sequence[ExtendedObstacleSpec]) -> ExtendedObstacles:
        """Build the set from the scenario's specs, sorted by id."""
        ordered = sorted(specs, key=lambda s: s.id)
        polygons = tuple(Polygon(s.polygon_m) for s in ordered)
        for p in polygons:
            shapely.prepare(p)
        return cls(ids=tuple(s.id for s in ordered), polygons=polygons, tree=shapely.STRtree(polygons))

    def __len__(self) -> int:
        return len(self.polygons)

    def vertices(self, index: int) -> np.ndarray:
        """Return polygon ``index``'s exterior vertices (V, 2), not closed, in file order."""
        return np.asarray(self.polygons[index].exterior.coords, dtype=float)[:-1]

    def sight_blocked(self, origin: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Return (K,) bools: does the segment origin→point cross the interior of any polygon?

        Touching a vertex or running along an edge does not block.
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        blocked = np.zeros(len(pts), dtype=bool)
        if len(pts) == 0 or len(self.polygons) == 0:
            return blocked
        o = np.asarray(origin, dtype=float)
        nondegenerate = np.linalg.norm(pts - o, axis=1) > 1e-12
        idx = np.flatnonzero(nondegenerate)
        if len(idx) == 0:
            return blocked
        coords = np.stack([np.broadcast_to(o, (len(idx), 2)), pts[idx]], axis=1)
        segments = shapely.linestrings(coords)
        seg_i, poly_i = self.tree.query(segments, predicate="intersects")
        if len(seg_i) == 0:
            return blocked
        polys = np.asarray(self.polygons, dtype=object)[poly_i]
        crosses = shapely.relate_pattern(segments[seg_i], polys, "T********")  # interior ∩ interior
        blocked[idx[seg_i[crosses]]] = True
        return blocked

    @cached_property
    def _rings(self) -> tuple[np.ndarray, ...]:
        """Return every polygon's exterior ring (V + 1, 2), counter-clockwise."""
        return tuple(np.asarray(shapely.orient_polygons(p).exterior.coords, dtype=float) for p in self.polygons)

    def within(self, point: np.ndarray, range_m: float) -> np.ndarray:
        """Return the indices (ascending) of polygons at distance ≤ ``range_m`` from ``point``."""
        if len(self.polygons) == 0:
            return np.zeros(0, dtype=int)
        p = shapely.points(np.asarray(point, dtype=float))
        return np.sort(self.tree.query(p, predicate="dwithin", distance=float(range_m)))

    def visible_boundary(self, origin: np.ndarray, range_m: float) -> list[list[EdgePiece]]:
        """Return the stretches of boundary in line of sight from ``origin`` and within ``range_m``.

        A stretch is a chain of edge pieces of one polygon's exterior, in counter-clockwise
        order, each piece ending where the next begins (at a corner). A point of an edge is
        hidden when the segment from ``origin`` to it crosses the interior of a polygon, its own
        included: it then enters that polygon through an edge that faces ``origin``, and lies in
        that edge's shadow. So only edges that face ``origin`` are seen (back faces never), each
        clipped by the range disc (inscribed: never beyond the range) and by the shadows of the
        other facing edges. Holes are not seen (scenario polygons have none).
        """
        o = np.asarray(origin, dtype=float).reshape(2)
        near = self.within(o, range_m)
        if len(near) == 0:
            return []
        edges, owner = [], []
        for k in near:
            ring = self._rings[int(k)]
            a, b = ring[:-1], ring[1:]
            e = b - a
            cross = e[:, 0] * (o[1] - a[:, 1]) - e[:, 1] * (o[0] - a[:, 0])  # > 0: o on the interior's side
            facing = cross < -1e-12 * np.linalg.norm(e, axis=1)
            edges.append(np.stack([a[facing], b[facing]], axis=1))
            owner += [(int(k), int(j), len(a)) for j in np.flatnonzero(facing)]
        seg = np.concatenate(edges)
        if len(seg) == 0:
            return []
        seen = _clip_to_disc(seg, o, float(range_m))
        shadows = _edge_shadows(seg, o, 2.0 * float(range_m) + 1.0)
        hit_line, hit_shadow = shapely.STRtree(shadows).query(seen, predicate="intersects")
        others = hit_line != hit_shadow
        for e in np.unique(hit_line[others]):
            seen[e] = shapely.difference(seen[e], shapely.union_all(shadows[hit_shadow[others & (hit_line == e)]]))
        pieces = []
        for n, geom in enumerate(seen):
            a, b = seg[n]
            length2 = float((b - a) @ (b - a))
            for part in shapely.get_parts(geom):
                if not isinstance(part, LineString) or part.length <= 1e-9:
                    continue
                t = np.clip((np.asarray(part.coords, dtype=float)[[0, -1]] - a) @ (b - a) / length2, 0.0, 1.0)
                pieces.append(EdgePiece(owner[n][0], owner[n][1], owner[n][2], a, b, float(t.min()), float(t.max())))
        pieces.sort(key=lambda q: (q.polygon, q.edge, q.t0))
        chains: list[list[EdgePiece]] = []
        for q in pieces:
            if chains and chains[-1][-1].continues_into(q):
                chains[-1].append(q)
            else:
                chains.append([q])
        # The ring closes: a polygon's last chain may run on into its first one.
        out: list[list[EdgePiece]] = []
        for chain in chains:
            head = next((c for c in out if c[0].polygon == chain[0].polygon), None)
            if head is not None and head is not chain and chain[-1].continues_into(head[0]):
                head[:0] = chain
            else:
                out.append(chain)
        return out

    def segment_hits(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Return whether the segment a→b (or the point, if a = b) touches any polygon."""
        if len(self.polygons) == 0:
            return False
        geom = shapely.points(b) if np.allclose(a, b) else LineString([a, b])
        return len(self.tree.query(geom, predicate="intersects")) > 0


def _clip_to_disc(seg: np.ndarray, o: np.ndarray, radius: float) -> np.ndarray:
    """Return each segment (E, 2, 2) cut to the disc of ``radius`` about ``o`` (empty lines where it misses)."""
    a = seg[:, 0] - o
    d = seg[:, 1] - seg[:, 0]
    dd = np.einsum("ij,ij->i", d, d)
    ad = np.einsum("ij,ij->i", a, d)
    disc = ad**2 - dd * (np.einsum("ij,ij->i", a, a) - radius**2)  # |a + t d|² = r² has real roots
    root = np.sqrt(np.clip(disc, 0.0, None))
    t0 = np.clip((-ad - root) / dd, 0.0, 1.0)
    t1 = np.clip((-ad + root) / dd, 0.0, 1.0)
    hit = (disc > 0.0) & (t1 - t0 > 1e-12)
    lines = np.full(len(seg), shapely.LineString(), dtype=object)
    if hit.any():
        ends = seg[hit, 0][:, None, :] + np.stack([t0[hit], t1[hit]], axis=1)[:, :, None] * d[hit][:, None, :]
        lines[hit] = shapely.linestrings(ends)
    return lines


def _edge_shadows(seg: np.ndarray, o: np.ndarray, reach: float) -> np.ndarray:
    """Return, per segment (E, 2, 2) not through ``o``, the region behind it seen from ``o`` (its cone beyond it)."""
    a, b = seg[:, 0] - o, seg[:, 1] - o
    ua = a / np.linalg.norm(a, axis=1, keepdims=True)
    ub = b / np.linalg.norm(b, axis=1, keepdims=True)
    mid = ua + ub  # a facing edge spans less than 180°, so its bisector is defined
    mid /= np.maximum(np.linalg.norm(mid, axis=1, keepdims=True), 1e-300)
    # Far chain at `reach`: each chord spans ≤ 90°, so it stays ≥ reach/√2 from o.
    return shapely.make_valid(shapely.polygons(np.stack([a, b, reach * ub, reach * mid, reach * ua], axis=1) + o))


class PunctualObstacle:
    """One punctual obstacle's true position and motion."""

    def __init__(self, spec: PunctualObstacleSpec, rng: np.random.Generator, map_spec: MapSpec,
                 extended: ExtendedObstacles | Sequence[Polygon] = ()) -> None:
        self.id = spec.id
        self.motion = spec.motion
        self.speed_mps = float(spec.speed_mps)
        self.hold_steps = int(spec.hold_steps)
        self.position = np.asarray(spec.position_m, dtype=float).copy()
        self._rng = rng
        self._lo = np.array([map_spec.x_min_m, map_spec.y_min_m])
        self._hi = np.array([map_spec.x_max_m, map_spec.y_max_m])
        if not isinstance(extended, ExtendedObstacles):
            polys = tuple(extended)
            extended = ExtendedObstacles(ids=tuple(range(1, len(polys) + 1)), polygons=polys,
                                         tree=shapely.STRtree(polys))
        self._extended = extended
        self._heading_rad = 0.0
        self._held_steps = self.hold_steps  # forces a draw on the first step (docs/original_implementation.md §10.2)
        self._travelled_m = 0.0
        if self.motion == "path":
            if not spec.waypoints_m:
                raise ValueError(f"punctual obstacle {spec.id}: motion 'path' needs waypoints_m")
            pts = np.vstack([self.position, np.asarray(spec.waypoints_m, dtype=float)])
            seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            self._vertices = pts[np.concatenate([[True], seg > 0.0])]
            self._s_table = np.concatenate([[0.0], np.cumsum(seg[seg > 0.0])])

    @property
    def is_dynamic(self) -> bool:
        """Whether the obstacle can move at all."""
        if self.motion == "static" or self.speed_mps <= 0.0:
            return False
        return self.motion == "random_walk" or self._s_table[-1] > 0.0

    def max_step_m(self, dt: float) -> float:
        """Return the largest displacement in one step of ``dt`` seconds."""
        return self.speed_mps * dt if self.is_dynamic else 0.0

    def advance(self, dt: float) -> None:
        """Move the obstacle by one step of ``dt`` seconds."""
        if not self.is_dynamic:
            return
        if self.motion == "path":
            self._advance_path(dt)
        else:
            self._advance_random_walk(dt)

    def _advance_random_walk(self, dt: float) -> None:
        if self._held_steps >= self.hold_steps:  # docs/original_implementation.md §10.2: new heading every hold_steps steps
            self._heading_rad = float(self._rng.uniform(0.0, 2.0 * math.pi))
            self._held_steps = 0
        self._held_steps += 1
        step = self.speed_mps * dt * np.array([math.cos(self._heading_rad), math.sin(self._heading_rad)])
        candidate = self.position + step
        clipped = np.clip(candidate, self._lo, self._hi)
        if np.any(clipped != candidate):  # docs/original_implementation.md §10.2: clip to the map, redraw next step
            self._held_steps = self.hold_steps
        if self._extended.segment_hits(self.position, clipped):
            self._held_steps = self.hold_steps  # would enter an extended obstacle: stay put
            return
        self.position = clipped

    def _advance_path(self, dt: float) -> None:
        self._travelled_m += self.speed_mps * dt
        length = float(self._s_table[-1])
        phase = self._travelled_m % (2.0 * length)
        s = phase if phase <= length else 2.0 * length - phase  # back and forth
        self.position = np.array([np.interp(s, self._s_table, self._vertices[:, k]) for k in range(2)])
