"""High-level planner: choose the mode and the goal inside the safe cell (paper §IV-E).

Modes (docs/original_implementation.md §7.1, with the single λmax test and hysteresis of §11.11):

* ``search`` while the target is lost: a Gaussian at the cell's far side (§IV-E1, docs/original_implementation.md §11.12);
* ``reach`` when the target is known but the robot is off the circle: eq. 16 as the code reads it;
* ``keep`` when the robot is on the circle (eq. 17): Algorithm 1 (docs/original_implementation.md §7.4).

The goal is the weighted centroid of eq. 15 over the cell, clipped back into the cell
along the ray from x̂ when it falls outside (docs/original_implementation.md §11.6).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
import shapely
from encircle_msgs_py.scenario.model import FormationSpec, PlannerSpec
from shapely.geometry import LineString, Point, Polygon

from encircle_agent.centroid import weighted_centroid
from encircle_agent.spectrum import vector_norm

PlanMode = Literal["search", "reach", "keep"]

TWO_PI = 2.0 * math.pi
GOAL_TOLERANCE_M = 1.0e-9


@dataclass(frozen=True)
class Plan:
    """One planning result.

    ``reference_m`` is the Gaussian's centre c (search: the chosen far point of the cell;
    reach: T̂; keep: the spacing point, or T̂ without neighbours). ``alpha_new`` is
    Algorithm 1's angle (keep mode with neighbours only). ``neighbours_on_circle`` lists the
    spacing neighbours' ids in ascending (counter-clockwise) angle order.
    """

    mode: PlanMode
    goal_m: np.ndarray  # (2,)
    reference_m: np.ndarray  # (2,)
    alpha_new: float | None = None
    neighbours_on_circle: tuple[int, ...] = ()


def largest_eigenvalue(covariance: np.ndarray) -> float:
    """Return λmax of a symmetric 2×2 matrix; +inf when it is not finite."""
    c = covariance if type(covariance) is np.ndarray and covariance.dtype == np.float64 and covariance.shape == (2, 2) \
        else np.asarray(covariance, dtype=float).reshape(2, 2)
    (a, b1), (b2, d) = c.tolist()
    if not (math.isfinite(a) and math.isfinite(b1) and math.isfinite(b2) and math.isfinite(d)):
        return math.inf
    # largest_eigenvalues' formula term for term, in plain floats (numpy's hypot, as there)
    return float(0.5 * (a + d) + np.hypot(0.5 * (a - d), 0.5 * (b1 + b2)))


def unit(v: np.ndarray, default: np.ndarray | None = None) -> np.ndarray:
    """Return v/‖v‖, or ``default`` (the x axis) for a zero vector."""
    n = float(np.linalg.norm(v))
    if n > 0.0 and math.isfinite(n):
        return np.asarray(v, dtype=float) / n
    return np.array([1.0, 0.0]) if default is None else default


def spacing_angle(own_angle: float, neighbour_angles: list[float]) -> float:
    """Return Algorithm 1's α_new: the midpoint of the ccw arc from the predecessor to the successor.

    Angles in [0, 2π). Ties sort the robot after its neighbours, so a neighbour at the same
    angle is its predecessor; a zero-length arc counts as the whole circle (one neighbour →
    its antipode), fixing the reference's 2π gap for equal angles (docs/original_implementation.md §11.13).
    """
    ordered = sorted(neighbour_angles)
    k = int(np.searchsorted(ordered, own_angle, side="right"))
    eta = ordered[k - 1]  # k == 0 wraps to the last one
    beta = ordered[k % len(ordered)]
    arc = (beta - eta) % TWO_PI
    if arc <= 1e-12:
        arc = TWO_PI
    return (eta + 0.5 * arc) % TWO_PI


def ray_exit(cell: Polygon, origin: np.ndarray, direction: np.ndarray, length_m: float) -> np.ndarray:
    """Return the last point of the cell on the ray from ``origin`` along ``direction`` (unit), continuously from it."""
    end = origin + length_m * direction
    return clip_to_cell(cell, origin, end)


def allclose(a: np.ndarray, b: np.ndarray) -> bool:
    """Return ``numpy.allclose(a, b)`` (rtol 1e-5, atol 1e-8): in plain floats for two finite 2-vectors."""
    if a.shape == (2,) and b.shape == (2,):
        (a0, a1), (b0, b1) = a.tolist(), b.tolist()
        if math.isfinite(a0) and math.isfinite(a1) and math.isfinite(b0) and math.isfinite(b1):
            return abs(a0 - b0) <= 1e-8 + 1e-5 * abs(b0) and abs(a1 - b1) <= 1e-8 + 1e-5 * abs(b1)
    return bool(np.allclose(a, b))


_tolerant_cache: tuple = (None, None)  # the last cell and its buffer by GOAL_TOLERANCE_M, replaced as one pair


def tolerant_cell(cell: Polygon) -> Polygon:
    """Return ``cell.buffer(GOAL_TOLERANCE_M)``, built once per cell (the plan, its clips and the controller ask for it)."""
    global _tolerant_cache
    last, buffered = _tolerant_cache  # one read: a consistent pair even if another thread replaces it
    if last is not cell:
        buffered = cell.buffer(GOAL_TOLERANCE_M)
        _tolerant_cache = (cell, buffered)
    return buffered


def clip_to_cell(cell: Polygon, origin: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Return ``point`` if the segment origin→point lies in the cell, else the last point inside along it."""
    origin = np.asarray(origin, dtype=float)
    point = np.asarray(point, dtype=float)
    # covers(Point(p)) is intersects_xy(p): a point has no interior to leave outside.
    # The buffered cell contains the cell: what the cell covers, it covers, and the common case
    # (a goal inside the cell) needs no buffer, which costs a third of the plan.
    if allclose(origin, point):
        if shapely.intersects_xy(cell, point[0], point[1]):
            return point.copy()
        return point.copy() if shapely.intersects_xy(tolerant_cell(cell), point[0], point[1]) else origin.copy()
    segment = LineString([origin, point])
    if cell.covers(segment):
        return point.copy()
    tolerant = tolerant_cell(cell)
    if tolerant.covers(segment):
        return point.copy() if shapely.intersects_xy(tolerant, point[0], point[1]) else origin.copy()
    if not shapely.intersects_xy(tolerant, origin[0], origin[1]):
        return origin.copy()
    inside = cell.intersection(segment)
    best = 0.0
    total = float(np.linalg.norm(point - origin))
    robot = Point(origin)
    for piece in getattr(inside, "geoms", [inside]):
        if isinstance(piece, LineString) and not piece.is_empty and piece.distance(robot) <= GOAL_TOLERANCE_M:
            coords = np.asarray(piece.coords)
            best = max(best, float(np.linalg.norm(coords - origin, axis=1).max()))
    fraction = min(1.0, best / total) if total > 0.0 else 0.0
    return origin + fraction * (point - origin)


class Planner:
    """The high-level planner of one robot; it keeps the search state between calls.

    ``comm_range_m`` bounds the search ray (the reference looked R_c ahead, docs/original_implementation.md §7.2); the cell
    lies within R_s ≤ R_cam/2 so a ray of that length always leaves it.
    """

    def __init__(self, spec: PlannerSpec, formation: FormationSpec, comm_range_m: float, rng: np.random.Generator):
        self.spec = spec
        self.formation = formation
        self.comm_range_m = comm_range_m
        self.rng = rng
        self.lost = False
        self.search_counter = 0
        self.search_direction = np.array([1.0, 0.0])
        self.mode: PlanMode | None = None

    def select_mode(self, position_m: np.ndarray, target_position: np.ndarray, target_cov: np.ndarray) -> PlanMode:
        """Return the mode: search while lost (λmax hysteresis, docs/original_implementation.md §11.11), keep on the circle (eq. 17), else reach."""
        lam = largest_eigenvalue(target_cov)
        if not np.isfinite(np.asarray(target_position, dtype=float)).all():
            lam = math.inf
        if lam > self.spec.lost_threshold_m2:
            self.lost = True
        elif self.lost and lam < self.spec.found_threshold_m2:
            self.lost = False
        if self.lost:
            return "search"
        distance = float(np.linalg.norm(np.asarray(position_m, dtype=float) - target_position))
        if self.on_circle(distance, self.spec.keep_hysteresis_m if self.mode == "keep" else 0.0):
            return "keep"
        return "reach"

    def on_circle(self, distance_m: float, widen_m: float = 0.0) -> bool:
        """Return whether a distance from the target lies in [R − ε − widen, R + ε + widen] (eq. 17)."""
        r, eps = self.formation.radius_m, self.formation.tolerance + widen_m
        return r - eps <= distance_m <= r + eps

    def plan(
        self,
        position_m: np.ndarray,
        cell: Polygon,
        target_position: np.ndarray,
        target_cov: np.ndarray,
        neighbours: Mapping[int, tuple[np.ndarray, np.ndarray]],
        retreat: Polygon | None = None,
        search_point: np.ndarray | None = None,
        target_via: np.ndarray | None = None,
    ) -> Plan:
        """Choose the mode and the goal inside ``cell``.

        ``retreat`` (``CellResult.retreat``): while the robot is inside an obstacle's margin, the
        part of the cell outside it; the weighted centroid is taken over it instead, so the goal
        leads out of the margin (the cell alone only keeps the robot from coming nearer).

        ``neighbours`` maps other robots' ids to their consensus (position, covariance); the
        caller has already left out failed and stale robots, this method gates by eq. 17 and
        by ``neighbour_max_variance_m2``.

        ``search_point`` (``search.py``): where to search while lost; the search centre is then the
        cell's point nearest it (``_toward``). None: the paper's far-corner search.

        ``target_via`` (``detour.py``): in reach mode, where to head instead while an obstacle
        hides the target; the Gaussian of the search is put on the cell's point nearest it
        (``_toward``) instead of the ring (eq. 16). None: the target is in the open (the paper).
        """
        x = np.asarray(position_m, dtype=float).reshape(2)
        target = np.asarray(target_position, dtype=float).reshape(2)
        mode = self.select_mode(x, target, target_cov)
        if mode == "search" and self.mode != "search":
            self.search_counter = 0  # a new search starts (docs/original_implementation.md §11.12)
        self.mode = mode
        alpha_new: float | None = None
        ids: tuple[int, ...] = ()
        if mode == "search" and search_point is not None:
            centre, log_weight, reference = self._heading_for(cell, x, search_point)
        elif mode == "search":
            centre = self._search_point(x, cell)
            log_weight = _gaussian(centre, self.spec.search_sigma_m)
            reference = centre
        elif mode == "keep":
            ids, angles = self._circle_neighbours(target, neighbours)
            if ids:
                own = math.atan2(x[1] - target[1], x[0] - target[0]) % TWO_PI
                alpha_new = spacing_angle(own, angles)
                centre = target + self.formation.radius_m * np.array([math.cos(alpha_new), math.sin(alpha_new)])
                log_weight = _gaussian(centre, self.spec.spacing_sigma_m)
                reference = centre
            else:
                centre, log_weight, reference = self._reaching(x, target)
        elif target_via is not None:
            centre, log_weight, reference = self._heading_for(cell, x, target_via)
        else:
            centre, log_weight, reference = self._reaching(x, target)
        goal = weighted_centroid(
            cell if retreat is None else retreat, log_weight, self.spec.grid_resolution_m,
            reference_point=reference, robot_position=x, beyond_weight=self.spec.beyond_weight,
        )
        if mode != "search" and float(np.linalg.norm(x - target)) < self.spec.evade_radius_m:
            # Beyond the paper: the target ignores the robots, and a robot barely faster than it
            # (eq. 7 allows v_max = v_target) cannot escape by stepping to a centroid a few
            # decimetres away; it must run straight off. Take the cell's point farthest from T̂.
            goal = _farthest_point(cell, target)
        goal = clip_to_cell(cell, x, goal)
        return Plan(mode, goal, centre, alpha_new, ids)

    def _heading_for(self, cell: Polygon, x: np.ndarray, point: np.ndarray):
        """Return (c, log φ, p*) of heading for ``point``: the search's Gaussian where ``_toward`` heads."""
        centre = _toward(cell, x, np.asarray(point, dtype=float).reshape(2))
        return centre, _gaussian(centre, self.spec.search_sigma_m), centre

    def _reaching(self, x: np.ndarray, target: np.ndarray):
        """Return (c, log φ, p*) of target reaching: eq. 16 as the reference reads it (docs/original_implementation.md §7.3)."""
        r, xi = self.formation.radius_m, self.spec.xi

        def log_weight(q: np.ndarray) -> np.ndarray:
            return -(r / xi) * (np.linalg.norm(q - target, axis=1) - r) ** 2

        nearest_on_circle = target + r * unit(x - target)  # p*, docs/original_implementation.md §7.5 step 2
        return target.copy(), log_weight, nearest_on_circle

    def _search_point(self, x: np.ndarray, cell: Polygon) -> np.ndarray:
        """Return the far point of the cell in the held search direction (§IV-E1, docs/original_implementation.md §11.12)."""
        if self.search_counter == 0 or self.search_counter >= self.spec.search_hold_steps:
            self.search_counter = 0
            self.search_direction = self._new_search_direction(x, cell)
        self.search_counter += 1
        length = max(self.comm_range_m, _extent(cell, x)) + 1.0
        return ray_exit(cell, x, self.search_direction, length)

    def _new_search_direction(self, x: np.ndarray, cell: Polygon) -> np.ndarray:
        """Pick a random cell vertex among those at least ``search_near_max_fraction`` of the farthest."""
        vertices = np.asarray(cell.exterior.coords)[:-1] if not cell.is_empty else np.empty((0, 2))
        distances = np.linalg.norm(vertices - x, axis=1)
        if len(vertices) == 0 or not distances.max() > 0.0:
            angle = self.rng.uniform(0.0, TWO_PI)
            return np.array([math.cos(angle), math.sin(angle)])
        near_max = np.flatnonzero(distances >= self.spec.search_near_max_fraction * distances.max())
        chosen = vertices[self.rng.choice(near_max)]
        return unit(chosen - x)

    def _circle_neighbours(self, target: np.ndarray, neighbours: Mapping[int, tuple[np.ndarray, np.ndarray]]):
        """Return the spacing neighbours' ids and angles in [0, 2π), ascending (Algorithm 1, docs/original_implementation.md §11.13)."""
        found = []
        for robot_id, (position, covariance) in neighbours.items():
            p = np.asarray(position, dtype=float).reshape(2)
            if not np.isfinite(p).all() or largest_eigenvalue(covariance) > self.spec.neighbour_max_variance_m2:
                continue
            if self.on_circle(vector_norm(p - target)):
                found.append((math.atan2(p[1] - target[1], p[0] - target[0]) % TWO_PI, robot_id))
        found.sort()
        return tuple(i for _, i in found), [a for a, _ in found]


def _gaussian(centre: np.ndarray, sigma_m: float):
    """Return log φ(q) = −‖q − c‖² / (2σ²) (σ = 1/√2 gives the reference's exp(−‖q − c‖²))."""
    scale = 1.0 / (2.0 * sigma_m**2)

    def log_weight(q: np.ndarray) -> np.ndarray:
        return -scale * np.sum((q - centre) ** 2, axis=1)

    return log_weight


def _toward(cell: Polygon, x: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Return where in the cell to head for ``point``: ``point`` itself if the cell holds the way, else the cell's point nearest it.

    Not the cell's last point on the straight way: for a robot pressed against an obstacle's
    margin (or a teammate's bisector) that lies across the way, that point is x̂ itself, and
    the robot stands at the wall's face while its detour's waypoint lies along it. The point
    of the cell nearest ``point`` slides along that face instead, as a Bug planner follows the
    boundary (detour.py); where the way is open the two are the same point.
    """
    gap = float(np.linalg.norm(point - x))
    if not gap > 1e-9:
        return x.copy()
    exit_ = ray_exit(cell, x, (point - x) / gap, gap)
    if cell.is_empty or allclose(exit_, point):
        return exit_
    nearest = np.asarray(shapely.shortest_line(cell, Point(point)).coords[0], dtype=float)
    return nearest if np.isfinite(nearest).all() else exit_


def _extent(cell: Polygon, x: np.ndarray) -> float:
    """Return the largest distance from x̂ to a corner of the cell's bounding box."""
    if cell.is_empty:
        return 0.0
    x0, y0, x1, y1 = cell.bounds
    corners = np.array([[x0, y0], [x0, y1], [x1, y0], [x1, y1]])
    return float(np.linalg.norm(corners - x, axis=1).max())


def _farthest_point(cell: Polygon, point: np.ndarray) -> np.ndarray:
    """Return the vertex of ``cell`` farthest from ``point`` (the farthest point of a polygon is a vertex)."""
    xy = np.asarray(cell.exterior.coords, dtype=float)[:-1]
    return xy[int(np.argmax(np.linalg.norm(xy - point, axis=1)))].copy()
