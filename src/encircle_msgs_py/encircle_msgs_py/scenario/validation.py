"""Cross-field checks on a parsed scenario: what the schema alone cannot see.

``validate_scenario`` returns every problem as ``(field_path, message)``, the message saying
what is wrong and what is allowed (``"0.5 is out of range; allowed: ..."``). The loader
prefixes the file name. Nothing here raises on a well-typed Scenario, however odd its numbers.

It also fixes the geometry of the parametric target paths (``path_points_m``), which the
bounds and start-overlap checks need:

* ``circle``: centre ``center_m``, radius ``radius_m``, starting at angle ``heading_rad``,
  counter-clockwise;
* ``figure_eight``: the lemniscate of Gerono (2r·sin s, r·sin 2s) rotated by ``heading_rad``
  about ``center_m``, starting at the centre: two lobes of half-width r along the long axis;
* ``line``: the segment of length ``length_m`` through its midpoint ``center_m`` in direction
  ``heading_rad``, starting at ``center_m − (length_m / 2)·u``.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
import shapely.errors
from shapely.geometry import LinearRing, Polygon
from shapely.validation import explain_validity

from .model import (
    ExtendedObstacleSpec,
    MapSpec,
    ParametricPath,
    RobotGeneratorSpec,
    Scenario,
    WaypointPath,
)

Problem = tuple[str, str]

MAX_ROBOTS = 200
MAX_ROBOT_ID = 999  # RobotSpec.id's upper bound
SPEED_RATIO_MIN = 1.0  # eq. 7
SPEED_RATIO_MAX = 2.5  # eq. 7
RADIUS_MIN_M = 0.2  # paper §IV-A1: δ ∈ [0.2, 0.4] m
RADIUS_MAX_M = 0.4
SLACK = 1e-9


def _num(value: float) -> str:
    """Format a number for a message: short, but never misleading."""
    return f"{value:.6g}"


def _pt(point: tuple[float, float] | np.ndarray) -> str:
    return f"[{_num(float(point[0]))}, {_num(float(point[1]))}]"


def _map_text(m: MapSpec) -> str:
    return f"{_num(m.x_min_m)} ≤ x ≤ {_num(m.x_max_m)} and {_num(m.y_min_m)} ≤ y ≤ {_num(m.y_max_m)}"


def path_points_m(path: WaypointPath | ParametricPath, samples: int = 256) -> np.ndarray:
    """Return (K, 2) points along the target's path, its start first (see the module docstring)."""
    if isinstance(path, WaypointPath):
        return np.asarray(path.waypoints_m, dtype=float)
    centre = np.asarray(path.center_m, dtype=float)
    h = path.heading_rad
    if path.kind == "line":
        u = np.array([math.cos(h), math.sin(h)])
        s = np.linspace(-0.5, 0.5, 2)[:, None] * path.length_m
        return centre + s * u
    s = np.linspace(0.0, 2.0 * math.pi, samples)
    r = path.radius_m
    if path.kind == "circle":
        return centre + r * np.column_stack([np.cos(h + s), np.sin(h + s)])
    local = np.column_stack([2.0 * r * np.sin(s), r * np.sin(2.0 * s)])  # lemniscate of Gerono
    rot = np.array([[math.cos(h), -math.sin(h)], [math.sin(h), math.cos(h)]])
    return centre + local @ rot.T


def target_start_m(path: WaypointPath | ParametricPath) -> np.ndarray:
    """Return the target's (2,) start position."""
    return path_points_m(path, samples=2)[0]


def _collinear(xy: np.ndarray) -> bool:
    """Return True if the (K, 2) points lie on one line (or are one point)."""
    with np.errstate(all="ignore"):
        scale = np.max(np.abs(xy))
        centred = (xy - xy[0]) / scale if scale > 0 else xy
        if not np.isfinite(centred).all():
            return False
        try:
            return bool(np.linalg.matrix_rank(centred) < 2)
        except np.linalg.LinAlgError:
            return False


def polygon_problem(coords: list[tuple[float, float]]) -> str | None:
    """Return why ``coords`` is not a simple polygon with non-zero area, or None if it is one."""
    try:
        ring = LinearRing(coords)
        poly = Polygon(coords)
    except (ValueError, shapely.errors.GEOSException) as exc:
        return f"not a polygon ({exc})"
    if _collinear(np.asarray(coords, dtype=float)):
        return "the polygon has zero area (its vertices are collinear or repeated)"
    if not ring.is_simple:
        return "the polygon's edges cross or touch (self-intersecting)"
    if not poly.is_valid:
        return f"the polygon is not valid ({explain_validity(poly)})"
    if not poly.area > 0.0:
        return "the polygon has zero area"
    return None


def _inside(points: np.ndarray, m: MapSpec) -> np.ndarray:
    return (
        (points[:, 0] >= m.x_min_m)
        & (points[:, 0] <= m.x_max_m)
        & (points[:, 1] >= m.y_min_m)
        & (points[:, 1] <= m.y_max_m)
    )


def _check_map(m: MapSpec) -> list[Problem]:
    problems = []
    if not m.x_min_m < m.x_max_m:
        problems.append(("map.x_max_m", f"{_num(m.x_max_m)} is out of range; allowed: value > map.x_min_m ({_num(m.x_min_m)})"))
    if not m.y_min_m < m.y_max_m:
        problems.append(("map.y_max_m", f"{_num(m.y_max_m)} is out of range; allowed: value > map.y_min_m ({_num(m.y_min_m)})"))
    return problems


def _check_ids(sc: Scenario) -> list[Problem]:
    problems: list[Problem] = []
    seen: dict[int, str] = {}
    for i, r in enumerate(sc.robots):
        here = f"robots[{i}]"
        if r.id in seen:
            problems.append((f"{here}.id", f"{r.id} is already used by {seen[r.id]}; allowed: a robot id no other robot has"))
        else:
            seen[r.id] = here
    # Punctual and extended obstacles share one id space (an obstacle id names one obstacle).
    obstacle_seen: dict[int, str] = {}
    for kind, items in (("punctual_obstacles", sc.punctual_obstacles), ("extended_obstacles", sc.extended_obstacles)):
        for i, ob in enumerate(items):
            here = f"{kind}[{i}]"
            if ob.id in obstacle_seen:
                problems.append(
                    (f"{here}.id", f"{ob.id} is already used by {obstacle_seen[ob.id]}; allowed: an id no other obstacle has")
                )
            else:
                obstacle_seen[ob.id] = here
    return problems


def _speed_range_text(v_target: float) -> str:
    lo, hi = SPEED_RATIO_MIN * v_target, SPEED_RATIO_MAX * v_target
    return f"{_num(lo)} ≤ value ≤ {_num(hi)} (1 ≤ v_max / v_target ≤ 2.5 with v_target = {_num(v_target)}, eq. 7)"


def _check_speed_ratios(sc: Scenario) -> list[Problem]:
    problems = []
    v_t = sc.target.speed_mps
    for i, r in enumerate(sc.robots):
        ratio = r.max_speed_mps / v_t
        if not (SPEED_RATIO_MIN - SLACK <= ratio <= SPEED_RATIO_MAX + SLACK):
            problems.append(
                (f"robots[{i}].max_speed_mps", f"{_num(r.max_speed_mps)} is out of range; allowed: {_speed_range_text(v_t)}")
            )
    return problems


def _check_polygons(sc: Scenario) -> tuple[list[Problem], dict[int, Polygon]]:
    """Check every extended obstacle; return the problems and the valid polygons by index."""
    problems = []
    valid: dict[int, Polygon] = {}
    for i, ob in enumerate(sc.extended_obstacles):
        why = polygon_problem(ob.polygon_m)
        if why is None:
            valid[i] = Polygon(ob.polygon_m)
        else:
            problems.append(
                (f"extended_obstacles[{i}].polygon_m", f"{why}; allowed: a simple polygon with non-zero area")
            )
    return problems, valid


def _check_bounds(sc: Scenario) -> list[Problem]:
    m = sc.map
    if not (m.x_min_m < m.x_max_m and m.y_min_m < m.y_max_m):
        return []  # already reported by _check_map
    allowed = f"allowed: inside the map, {_map_text(m)}"
    problems: list[Problem] = []

    def points(prefix: str, pts: list[tuple[float, float]], indexed: bool) -> None:
        if not pts:
            return
        arr = np.asarray(pts, dtype=float).reshape(-1, 2)
        for k in np.flatnonzero(~_inside(arr, m)):
            where = f"{prefix}[{k}]" if indexed else prefix
            problems.append((where, f"{_pt(arr[k])} is outside the map; {allowed}"))

    for i, r in enumerate(sc.robots):
        points(f"robots[{i}].position_m", [r.position_m], indexed=False)
    for i, ob in enumerate(sc.punctual_obstacles):
        points(f"punctual_obstacles[{i}].position_m", [ob.position_m], indexed=False)
        points(f"punctual_obstacles[{i}].waypoints_m", ob.waypoints_m or [], indexed=True)
    for i, ob in enumerate(sc.extended_obstacles):
        points(f"extended_obstacles[{i}].polygon_m", ob.polygon_m, indexed=True)
    path = sc.target.path
    if isinstance(path, WaypointPath):
        points("target.path.waypoints_m", path.waypoints_m, indexed=True)
    else:
        with np.errstate(all="ignore"):
            arr = path_points_m(path)
        out = ~_inside(arr, m)
        if out.any():
            k = int(np.flatnonzero(out)[0])
            problems.append(("target.path", f"the {path.kind} path leaves the map at {_pt(arr[k])}; {allowed}"))
    return problems


def _check_robot_placement(sc: Scenario, polygons: dict[int, Polygon]) -> list[Problem]:
    """Robots must not start in or near an extended obstacle, on each other, on a point obstacle or the target."""
    robots = sc.robots
    if not robots:
        return []
    problems: list[Problem] = []
    xy = np.asarray([r.position_m for r in robots], dtype=float)
    delta = np.asarray([r.radius_m for r in robots], dtype=float)
    pts = shapely.points(xy)
    for k, poly in polygons.items():
        ob = sc.extended_obstacles[k]
        label = f"extended_obstacles[{k}]" + (f" ({ob.name!r})" if ob.name else "")
        inside = shapely.contains_xy(poly, xy[:, 0], xy[:, 1])
        dist = shapely.distance(pts, poly)
        for i in np.flatnonzero(inside | (dist < delta)):
            what = "is inside" if inside[i] else f"is {_num(dist[i])} m from"
            problems.append(
                (
                    f"robots[{i}].position_m",
                    f"{_pt(xy[i])} {what} {label}; allowed: at least radius_m ({_num(delta[i])} m) outside every extended obstacle",
                )
            )
    with np.errstate(all="ignore"):
        gap = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
    need = delta[:, None] + delta[None, :]
    for i, j in zip(*np.nonzero(np.triu(gap < need, k=1)), strict=True):
        problems.append(
            (
                f"robots[{j}].position_m",
                f"{_pt(xy[j])} overlaps robots[{i}] (centres {_num(gap[i, j])} m apart); "
                f"allowed: centres at least radius_m + radius_m = {_num(need[i, j])} m apart",
            )
        )
    others = [(f"punctual_obstacles[{k}]", ob.position_m) for k, ob in enumerate(sc.punctual_obstacles)]
    others.append(("the target's start", tuple(target_start_m(sc.target.path))))
    for label, p in others:
        with np.errstate(all="ignore"):
            d = np.linalg.norm(xy - np.asarray(p, dtype=float), axis=1)
        for i in np.flatnonzero(d < delta):
            problems.append(
                (
                    f"robots[{i}].position_m",
                    f"{_pt(xy[i])} overlaps {label} at {_pt(p)}; allowed: at least radius_m ({_num(delta[i])} m) from it",
                )
            )
    return problems


def _check_obstacle_motion(sc: Scenario) -> list[Problem]:
    problems = []
    for i, ob in enumerate(sc.punctual_obstacles):
        here = f"punctual_obstacles[{i}].waypoints_m"
        if ob.motion == "path":
            if ob.waypoints_m is None:
                problems.append((here, "required with motion 'path'; allowed: a list of at least 2 points [x, y]"))
            elif len(ob.waypoints_m) < 2:
                problems.append(
                    (here, f"{len(ob.waypoints_m)} point(s) are too few; allowed: a list of at least 2 points [x, y]")
                )
        elif ob.waypoints_m is not None:
            problems.append((here, f"unused with motion {ob.motion!r}; allowed: waypoints_m only with motion 'path'"))
    return problems


def _range_problems(where: str, value: tuple[float, float], lo: float, hi: float, what: str) -> list[Problem]:
    a, b = value
    if lo - SLACK <= a <= b <= hi + SLACK:
        return []
    return [(where, f"[{_num(a)}, {_num(b)}] is out of range; allowed: {lo:g} ≤ low ≤ high ≤ {hi:g} ({what})")]


def check_generator(gen: RobotGeneratorSpec, sc: Scenario) -> list[Problem]:
    """Check a robot generator before it is expanded (region, ranges, ids)."""
    problems: list[Problem] = []
    x0, y0, x1, y1 = gen.region
    m = sc.map
    with np.errstate(all="ignore"):
        finite = bool(np.isfinite(x1 - x0) and np.isfinite(y1 - y0))
    if not (x0 < x1 and y0 < y1 and finite):
        problems.append(
            ("robot_generator.region", f"{list(gen.region)} is not a box; allowed: [x_min, y_min, x_max, y_max] with x_min < x_max, y_min < y_max")
        )
    elif not (m.x_min_m <= x0 and x1 <= m.x_max_m and m.y_min_m <= y0 and y1 <= m.y_max_m):
        problems.append(("robot_generator.region", f"{list(gen.region)} is not inside the map; allowed: {_map_text(m)}"))
    problems += _range_problems(
        "robot_generator.radius_range_m", gen.radius_range_m, RADIUS_MIN_M, RADIUS_MAX_M, "body radius δ in metres"
    )
    problems += _range_problems(
        "robot_generator.speed_ratio_range", gen.speed_ratio_range, SPEED_RATIO_MIN, SPEED_RATIO_MAX, "v_max / v_target, eq. 7"
    )
    last_id = gen.first_id + gen.count - 1
    if last_id > MAX_ROBOT_ID:
        problems.append(
            ("robot_generator.first_id", f"{gen.first_id} is out of range; allowed: first_id + count − 1 ≤ {MAX_ROBOT_ID}")
        )
    taken = sorted({r.id for r in sc.robots} & set(range(gen.first_id, last_id + 1)))
    if taken:
        problems.append(
            (
                "robot_generator.first_id",
                f"{gen.first_id} gives ids {gen.first_id}..{last_id}, but robots already uses {taken}; "
                "allowed: a first_id whose range no explicit robot uses",
            )
        )
    return problems


def _check_team(sc: Scenario) -> list[Problem]:
    problems: list[Problem] = []
    total = len(sc.robots) + (sc.robot_generator.count if sc.robot_generator is not None else 0)
    if total < 1:
        problems.append(("robots", "no robots; allowed: at least 1 robot, in robots or from robot_generator"))
    if total > MAX_ROBOTS:
        problems.append(("robots", f"{total} robots are too many; allowed: at most {MAX_ROBOTS} (robots plus robot_generator.count)"))
    return problems


def _check_parameters(sc: Scenario) -> list[Problem]:
    problems: list[Problem] = []
    if sc.end.kind == "duration" and sc.end.duration_s is None:
        problems.append(("end.duration_s", "required when end.kind is 'duration'; allowed: a number of seconds > 0"))
    path = sc.target.path
    if isinstance(path, WaypointPath) and path.loop and sc.end.duration_s is None:
        problems.append(("end.duration_s", "required when target.path.loop is true (the path never ends); allowed: a number of seconds > 0"))
    f = sc.formation
    if f.tolerance_m is not None and not f.tolerance_m < f.radius_m:
        problems.append(
            ("formation.tolerance_m", f"{_num(f.tolerance_m)} is out of range; allowed: 0 < value < formation.radius_m ({_num(f.radius_m)})")
        )
    kp = sc.control.kp_per_s
    if kp is not None and kp > 1.0 / sc.dt_s * (1.0 + SLACK):
        problems.append(
            ("control.kp_per_s", f"{_num(kp)} is out of range; allowed: 0 < value ≤ 1 / dt_s = {_num(1.0 / sc.dt_s)} (eq. 19)")
        )
    rs = sc.cell.closing_radius_m
    if rs is not None and sc.robots:
        k = int(np.argmin([r.camera_range_m for r in sc.robots]))
        r_cam = sc.robots[k].camera_range_m
        if rs > r_cam:
            problems.append(
                (
                    "cell.closing_radius_m",
                    f"{_num(rs)} is out of range; allowed: 0 < value ≤ the smallest camera range ({_num(r_cam)}, robots[{k}].camera_range_m)",
                )
            )
    p = sc.planner
    if p.found_threshold_m2 > p.lost_threshold_m2:
        problems.append(
            (
                "planner.found_threshold_m2",
                f"{_num(p.found_threshold_m2)} is out of range; allowed: value ≤ planner.lost_threshold_m2 ({_num(p.lost_threshold_m2)})",
            )
        )
    return problems


def validate_scenario(scenario: Scenario) -> list[Problem]:
    """Return every cross-field problem of ``scenario`` as (field_path, message); empty if none."""
    with np.errstate(all="ignore"):  # absurd but finite numbers may overflow; the checks still hold
        return _all_problems(scenario)


def _all_problems(scenario: Scenario) -> list[Problem]:
    problems = _check_map(scenario.map)
    problems += _check_ids(scenario)
    problems += _check_speed_ratios(scenario)
    poly_problems, polygons = _check_polygons(scenario)
    problems += poly_problems
    problems += _check_bounds(scenario)
    problems += _check_robot_placement(scenario, polygons)
    problems += _check_obstacle_motion(scenario)
    problems += _check_team(scenario)
    if scenario.robot_generator is not None:
        problems += check_generator(scenario.robot_generator, scenario)
    problems += _check_parameters(scenario)
    return problems


def obstacle_polygons(obstacles: list[ExtendedObstacleSpec]) -> list[Polygon]:
    """Return the shapely polygon of each extended obstacle, in file order."""
    return [Polygon(ob.polygon_m) for ob in obstacles]


__all__ = [
    "Problem",
    "MAX_ROBOTS",
    "check_generator",
    "obstacle_polygons",
    "path_points_m",
    "polygon_problem",
    "target_start_m",
    "validate_scenario",
]
