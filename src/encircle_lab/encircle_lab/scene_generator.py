"""Generate a benchmark scene from a seed: obstacles, a target path that meets them, a mixed team.

``generate_scene(seed, convention)`` returns a validated ``Scenario`` (through the project's
own loader, so every scene passes the checks a scenario file passes) and ``scene_features``
says what its target path does at which obstacle. Everything is drawn from
``numpy.random.default_rng([seed, STREAM])``: the same seed gives the same scene, under either
noise convention (the convention changes the noise only, not the geometry).

A scene (docs/benchmark.md):

* a layout, ``corridors`` (two or three long parallel walls 8–14 m apart, and one large
  polygon) or ``polygons`` (three to five large convex polygons, 4 m or more apart);
* a target path of waypoints that visits three obstacles, one visit of each kind, in a random order:
  ``through`` (a straight segment across the obstacle's interior), ``close`` (a straight pass
  0.8–2.5 m from its boundary) and ``behind`` (around its far side at 0.8–2.5 m, so that the
  obstacle stands between the target and where it came from). The target ignores obstacles (it is a kinematic point), then holds its end point for
  ``HOLD_S`` so that the team can close the circle;
* a team of 3–15 robots, linear and unicycle, in an annulus 4–10 m around the target's start,
  each at least δ + 1 m from every polygon, apart from each other, clear of the first 2 s of
  the target's path, and connected by radio (R_c = 12 m) at the start;
* one to four point obstacles, moving (random walk or a back-and-forth path), 14 m or more
  from the target's start.

Feasible by construction: the target's speed is 60–100 % of the team's design bound
(``design.assumed_target_max_speed_mps``), every robot's v_max is between 1.3× that bound and
2.5× the target's speed (eq. 7), the point obstacles move at most at their design bound, and
the team starts in contact with itself and within camera range of the target's start.
Nothing here is tuned to any seed: a draw that breaks a rule is drawn again from the same
stream (bounded attempts; a scene that cannot be made is an error naming the seed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from encircle_msgs_py.scenario.loader import load_scenario_data
from encircle_msgs_py.scenario.model import OBSTACLE_SPEED_MPS, TARGET_SPEED_MPS, Scenario
from shapely.geometry import LineString, Point, Polygon

STREAM = 0x5CE4E  # the generator's own stream, apart from the scenario's noise streams
CONVENTIONS = ("reference", "paper")
LAYOUTS = ("corridors", "polygons")
VISIT_KINDS = ("through", "close", "behind")
MAP_HALF_M = 50.0
OBSTACLE_HALF_M = 36.0  # obstacle centres within ±this, so that the paths around them stay in the map
PATH_HALF_M = 47.0  # every waypoint within ±this
PASS_OFFSET_M = (0.8, 2.5)  # how far a close or behind pass runs from the boundary
TEAM_SIZE = (3, 15)
TEAM_ANNULUS_M = (4.0, 10.0)
COMM_RANGE_M = 12.0
HOLD_S = 12.0
TARGET_SPEED_FRACTION = (0.6, 1.0)
ROBOT_SPEED_OVER_DESIGN = 1.3
ATTEMPTS = 200


class SceneError(ValueError):
    """A seed for which no scene could be drawn within the attempts."""


@dataclass(frozen=True)
class Visit:
    """One thing the target's path does at one obstacle."""

    kind: str  # "through", "close" or "behind"
    obstacle_id: int
    approach_m: tuple[float, float]
    """Where the path comes from before the visit (from there the obstacle hides a ``behind`` pass)."""
    offset_m: float
    """For close and behind: the planned distance from the boundary."""
    first_waypoint: int
    last_waypoint: int
    """The visit's stretch of the path: waypoints first_waypoint..last_waypoint (the one before included)."""


@dataclass(frozen=True)
class SceneFeatures:
    """What a generated scene holds, for its tests and the scoreboard."""

    seed: int
    layout: str
    visits: tuple[Visit, ...]
    robots: int
    unicycles: int
    point_obstacles: int


def _convex(rng: np.random.Generator, centre: np.ndarray, radius_m: float) -> Polygon:
    """Return a large convex polygon: the hull of 7–11 points in a disc."""
    n = int(rng.integers(7, 12))
    angle = rng.uniform(0.0, 2.0 * math.pi, n)
    r = radius_m * np.sqrt(rng.uniform(0.35, 1.0, n))
    pts = centre + np.c_[r * np.cos(angle), r * np.sin(angle)]
    return shapely.convex_hull(shapely.multipoints(pts))


def _rectangle(centre: np.ndarray, direction: np.ndarray, length_m: float, width_m: float) -> Polygon:
    n = np.array([-direction[1], direction[0]])
    a, b = 0.5 * length_m * direction, 0.5 * width_m * n
    return Polygon([centre - a - b, centre + a - b, centre + a + b, centre - a + b])


def _layout(rng: np.random.Generator, layout: str) -> list[Polygon]:
    """Draw the extended obstacles of a layout; convex, inside ±OBSTACLE_HALF_M, ≥ 4 m apart."""
    for _ in range(ATTEMPTS):
        polys: list[Polygon] = []
        if layout == "corridors":
            heading = rng.uniform(0.0, math.pi)
            d = np.array([math.cos(heading), math.sin(heading)])
            n = np.array([-d[1], d[0]])
            origin = rng.uniform(-12.0, 12.0, 2)
            offset = 0.0
            for _ in range(int(rng.integers(2, 4))):
                length, width = rng.uniform(22.0, 40.0), rng.uniform(0.5, 1.5)
                centre = origin + offset * n + rng.uniform(-4.0, 4.0) * d
                polys.append(_rectangle(centre, d, length, width))
                offset += rng.uniform(8.0, 14.0)
            polys.append(_convex(rng, rng.uniform(-OBSTACLE_HALF_M, OBSTACLE_HALF_M, 2), rng.uniform(5.0, 8.0)))
        else:
            for _ in range(int(rng.integers(3, 6))):
                polys.append(_convex(rng, rng.uniform(-OBSTACLE_HALF_M, OBSTACLE_HALF_M, 2), rng.uniform(4.0, 9.0)))
        inside = all(max(abs(c) for xy in p.exterior.coords for c in xy) <= OBSTACLE_HALF_M + 6.0 for p in polys)
        apart = all(polys[i].distance(polys[j]) >= 4.0 for i in range(len(polys)) for j in range(i))
        if inside and apart:
            return polys
    raise SceneError(f"no {layout} layout within {ATTEMPTS} attempts")


def _unit(v: np.ndarray) -> np.ndarray:
    norm = float(np.linalg.norm(v))
    return v / norm if norm > 0.0 else np.array([1.0, 0.0])


def _support(poly: Polygon, direction: np.ndarray) -> float:
    """Return max over the polygon's vertices of v·direction."""
    return float((np.asarray(poly.exterior.coords) @ direction).max())


def _visit_waypoints(kind: str, poly: Polygon, prev: np.ndarray, offset: float, side: float) -> list[np.ndarray]:
    """Return the waypoints of one visit, coming from ``prev``."""
    c = np.asarray(poly.centroid.coords[0])
    u = _unit(c - prev)
    n = side * np.array([-u[1], u[0]])
    reach_m = float(np.linalg.norm(np.asarray(poly.exterior.coords) - c, axis=1).max())
    if kind == "through":  # across the interior, through the centroid
        return [c - (reach_m + 3.0) * u, c + (reach_m + 3.0) * u]
    if kind == "close":  # a straight line parallel to u at ``offset`` from the (convex) boundary
        h = _support(poly, n) + offset
        q = c + (h - float(c @ n)) * n
        return [q - (reach_m + 3.0) * u, q + (reach_m + 3.0) * u]
    # behind: along the offset contour from the side (n) round to the far side (u) and beyond (−n);
    # a convex polygon's offset contour stays ``offset`` from it, chords between its samples nearly so
    ring = np.asarray(poly.buffer(offset, quad_segs=4).exterior.coords)[:-1]
    rel = ring - c
    start = math.atan2(n[1], n[0])
    sweep = math.pi * side  # from n through u to −n: counter-clockwise when n is u turned clockwise
    angle = np.mod((np.arctan2(rel[:, 1], rel[:, 0]) - start) * np.sign(-sweep), 2.0 * math.pi)
    chosen = ring[np.argsort(angle)][angle[np.argsort(angle)] <= math.pi]
    if len(chosen) < 2:
        return []
    a = c + (_support(poly, n) + offset) * n - (reach_m + 3.0) * u
    tail = chosen[-1] + 6.0 * _unit(chosen[-1] - c)
    return [a, *chosen, tail]


def _target_path(rng: np.random.Generator, polys: list[Polygon], ids: list[int]):
    """Return (waypoints, visits): three visits, one of each kind, in a random order."""
    walls = shapely.union_all(polys)
    for _ in range(ATTEMPTS):
        start = rng.uniform(-PATH_HALF_M + 5.0, PATH_HALF_M - 5.0, 2)
        if walls.distance(Point(start)) < TEAM_ANNULUS_M[1] + 2.0:
            continue
        kinds = list(VISIT_KINDS)
        rng.shuffle(kinds)
        count = len(kinds)
        order = list(rng.permutation(len(polys)))
        while len(order) < count:
            order += [k for k in rng.permutation(len(polys)) if k != order[-1]]
        waypoints, visits, prev = [start], [], start
        for kind, k in zip(kinds, order[:count], strict=True):
            offset = float(rng.uniform(*PASS_OFFSET_M))
            side = float(rng.choice([-1.0, 1.0]))
            wps = _visit_waypoints(kind, polys[k], prev, offset, side)
            if not wps:
                break
            visits.append(Visit(kind, ids[k], (float(prev[0]), float(prev[1])), offset if kind != "through" else 0.0,
                                len(waypoints), len(waypoints) + len(wps) - 1))
            waypoints += wps
            prev = wps[-1]
        else:
            xy = np.asarray(waypoints)
            if np.abs(xy).max() <= PATH_HALF_M and _visits_hold(xy, visits, polys, ids):
                return xy, tuple(visits)
    raise SceneError(f"no target path within {ATTEMPTS} attempts")


def visit_holds(visit: Visit, waypoints_m: np.ndarray, poly: Polygon) -> bool:
    """Return whether the visit's stretch of the path does at ``poly`` what ``visit`` says (tested)."""
    stretch = LineString(np.asarray(waypoints_m)[visit.first_waypoint: visit.last_waypoint + 1])
    crosses = stretch.intersection(poly).length > 0.0
    if visit.kind == "through":
        return crosses
    near = stretch.distance(poly) <= PASS_OFFSET_M[1] + 0.1
    if visit.kind == "close" or crosses or not near:
        return near and not crosses
    # behind: some point of the stretch is hidden by the obstacle from where the path came
    samples = [stretch.interpolate(s) for s in np.arange(0.0, stretch.length, 0.5)]
    approach = visit.approach_m
    return any(LineString([approach, (p.x, p.y)]).crosses(poly) for p in samples)


def _visits_hold(xy: np.ndarray, visits, polys, ids) -> bool:
    by_id = dict(zip(ids, polys, strict=True))
    return all(visit_holds(v, xy, by_id[v.obstacle_id]) for v in visits)


def _team(rng: np.random.Generator, start: np.ndarray, head: LineString, walls, target_speed: float,
          avoid: list[np.ndarray]):
    """Return robot dicts: 3–15 robots around ``start``, clear, apart and connected by radio."""
    v_design = TARGET_SPEED_MPS
    size = int(rng.integers(TEAM_SIZE[0], TEAM_SIZE[1] + 1))
    unicycle_share = float(rng.uniform(0.0, 0.6))
    for _ in range(ATTEMPTS):
        robots, xy = [], []
        for k in range(size):
            delta = float(rng.uniform(0.2, 0.4))
            placed = None
            for _ in range(ATTEMPTS):
                r = rng.uniform(*TEAM_ANNULUS_M)
                a = rng.uniform(0.0, 2.0 * math.pi)
                p = start + r * np.array([math.cos(a), math.sin(a)])
                if np.abs(p).max() > MAP_HALF_M - 2.0 or walls.distance(Point(p)) < delta + 1.0:
                    continue
                if head.distance(Point(p)) < delta + 1.5:
                    continue
                if any(np.linalg.norm(p - q) < max(1.5, delta + 0.4 + 0.5) for q in xy):
                    continue
                if any(np.linalg.norm(p - q) < 3.0 for q in avoid):
                    continue
                placed = p
                break
            if placed is None:
                break
            xy.append(placed)
            unicycle = bool(rng.random() < unicycle_share)
            v_max = float(rng.uniform(ROBOT_SPEED_OVER_DESIGN * v_design, 2.5 * target_speed))
            robots.append({"id": k + 1, "dynamics": "unicycle" if unicycle else "linear",
                           "position_m": [round(float(placed[0]), 3), round(float(placed[1]), 3)],
                           "heading_rad": round(float(rng.uniform(-math.pi, math.pi)), 4) if unicycle else 0.0,
                           "radius_m": round(delta, 3), "max_speed_mps": round(v_max, 3),
                           "comm_range_m": COMM_RANGE_M, "camera_range_m": COMM_RANGE_M})
        if len(robots) == size and _connected(np.asarray(xy), COMM_RANGE_M):
            return robots
    raise SceneError(f"no team of {size} within {ATTEMPTS} attempts")


def _connected(xy: np.ndarray, range_m: float) -> bool:
    """Return whether the disc graph of ``xy`` with ``range_m`` is connected."""
    near = np.linalg.norm(xy[:, None] - xy[None, :], axis=-1) <= range_m
    seen = np.zeros(len(xy), dtype=bool)
    seen[0] = True
    for _ in range(len(xy)):
        grown = near[seen].any(axis=0) | seen
        if (grown == seen).all():
            break
        seen = grown
    return bool(seen.all())


def _point_obstacles(rng: np.random.Generator, start: np.ndarray, walls) -> list[dict]:
    """Return 1–4 moving point obstacles, ≥ 14 m from the target's start and ≥ 1 m from the polygons."""
    out = []
    for k in range(int(rng.integers(1, 5))):
        for _ in range(ATTEMPTS):
            p = rng.uniform(-PATH_HALF_M, PATH_HALF_M, 2)
            if np.linalg.norm(p - start) < 14.0 or walls.distance(Point(p)) < 1.0:
                continue
            speed = round(float(rng.uniform(0.5, 1.0) * OBSTACLE_SPEED_MPS), 3)
            spec = {"id": 101 + k, "position_m": [round(float(p[0]), 3), round(float(p[1]), 3)], "speed_mps": speed}
            if rng.random() < 0.5:
                spec["motion"] = "random_walk"
            else:
                q = p + rng.uniform(8.0, 20.0) * _unit(rng.normal(size=2))
                if np.abs(q).max() > PATH_HALF_M or walls.distance(LineString([p, q])) < 1.0:
                    continue
                spec |= {"motion": "path", "waypoints_m": [list(spec["position_m"]),
                                                           [round(float(q[0]), 3), round(float(q[1]), 3)]]}
            out.append(spec)
            break
    return out


def scene_data(seed: int, convention: str = "reference") -> tuple[dict, SceneFeatures]:
    """Return the scene of ``seed`` as plain scenario data (what a YAML file holds) and its features."""
    if convention not in CONVENTIONS:
        raise ValueError(f"noise convention {convention!r} is not allowed; allowed: {', '.join(CONVENTIONS)}")
    if not 0 <= int(seed) <= 2**32 - 1:
        raise ValueError(f"seed {seed} is out of range; allowed: 0 ≤ seed ≤ 2³² − 1")
    rng = np.random.default_rng([int(seed), STREAM])
    layout = LAYOUTS[int(rng.integers(0, len(LAYOUTS)))]
    polys = _layout(rng, layout)
    ids = [11 + k for k in range(len(polys))]
    walls = shapely.union_all(polys)
    waypoints, visits = _target_path(rng, polys, ids)
    speed = float(rng.uniform(*TARGET_SPEED_FRACTION) * TARGET_SPEED_MPS)
    path = LineString(waypoints)
    head = shapely.ops.substring(path, 0.0, min(path.length, 2.0 * speed))
    points = _point_obstacles(rng, waypoints[0], walls)
    robots = _team(rng, waypoints[0], head, walls, speed, [np.asarray(p["position_m"]) for p in points])
    duration = path.length / speed + HOLD_S
    data = {
        "name": f"generated_{int(seed)}",
        "description": f"generated scene {int(seed)}: {layout}, {len(robots)} robots, "
                       + ", ".join(f"{v.kind} {v.obstacle_id}" for v in visits),
        "seed": int(seed),
        "end": {"kind": "duration", "duration_s": round(duration, 1)},
        "noise": {"convention": convention},
        "robots": robots,
        "target": {"speed_mps": round(speed, 3),
                   "path": {"kind": "waypoints", "waypoints_m": [[round(float(x), 3), round(float(y), 3)]
                                                                 for x, y in waypoints]}},
        "punctual_obstacles": points,
        "extended_obstacles": [{"id": i, "name": f"{layout[:-1]} {i}",
                                "polygon_m": [[round(float(x), 3), round(float(y), 3)]
                                              for x, y in np.asarray(p.exterior.coords)[:-1]]}
                               for i, p in zip(ids, polys, strict=True)],
    }
    features = SceneFeatures(int(seed), layout, visits, len(robots),
                             sum(r["dynamics"] == "unicycle" for r in robots), len(points))
    return data, features


def generate_scene(seed: int, convention: str = "reference", overrides: dict | None = None) -> Scenario:
    """Return the validated scene of ``seed`` under a noise convention (``overrides``: deep-merged, as the loader's)."""
    data, _ = scene_data(seed, convention)
    return load_scenario_data(data, source=f"generated scene {int(seed)}", overrides=overrides)


def scene_features(seed: int) -> SceneFeatures:
    """Return what the scene of ``seed`` holds (the same for either convention)."""
    return scene_data(seed)[1]
