"""Build a robot's safe cell: a compensated Voronoi cell, closed by a disc, minus obstacles.

Paper eq. 6 and 10–14 (§III-C, §IV-D); docs/original_implementation.md §6 and §11.5, §11.7, §11.8.

Every generator (another robot, the target, a point obstacle) is pulled toward the robot
along the ray from the robot's estimate x̂ to the generator's estimate ẑ, by amounts that
account for its uncertainty, its motion, our own uncertainty and our body. The cell is the
closing disc intersected with the half-planes on x̂'s side of the bisectors of [x̂, z], with
the map bounds (shrunk by our body and uncertainty) and with the space that extended
obstacles leave visible from x̂. The cell is therefore star-shaped from x̂.

Coverage radius λ(M) of a covariance M, two conventions (``CellParams.coverage_convention``):

* ``paper``: λ(M) = κ·√λmax(M), "three times the largest semi-axis" (3σ with κ = 3, §IV-D).
* ``reference``: λ(M) = √(κ·λmax(M)), what the original code computes (√3·σ with κ = 3,
  the χ²₂ = 3 ellipse; docs/original_implementation.md §1.3).

Inside an obstacle's margin (the robot's estimate nearer than the full inflation, which the
drift of the truth or a fresh outline can bring about) the cell keeps x̂ from coming nearer,
and ``CellResult.retreat`` says where the goal should go to leave the margin again (beyond
the paper: without it, each step's drift inward is kept and nothing pushes the robot out).

Degenerate input never raises: the cell then falls back to a tiny disc around x̂ (see
``build_cell``), flagged in ``CellResult.fallback`` with a reason for the caller to log.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import shapely
from encircle_msgs_py.scenario.model import CellSpec, MapSpec, RobotSpec
from shapely.geometry import LineString, MultiPolygon, Point, Polygon, box
from shapely.geometry.base import BaseGeometry

from .convex_clip import clip_ring
from .spectrum import largest_eigenvalue, largest_eigenvalues

GeneratorKind = Literal["robot", "target", "obstacle"]

GUARD_M = 1.0e-4
"""A generator that passed the robot is put this far in front of it (docs/original_implementation.md §6.2d)."""
DISC_QUAD_SEGS = 32
"""Closing disc as a 128-gon inscribed in the circle (finer than the reference's 100-gon)."""
INFLATION_FACTORS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1, 0.0)
"""Obstacle inflation tried at these fractions when x̂ lies inside it (docs/original_implementation.md §6.5 step 4.3)."""
FALLBACK_RADIUS_M = 1.0e-3
"""Largest radius of the fallback disc: at most this far in one step."""
MIN_FALLBACK_RADIUS_M = 1.0e-6
"""Smallest radius of the fallback disc, so that it stays a valid polygon."""
CONTAINS_TOLERANCE_M = 1.0e-9
ROUND_JOIN_QUAD_SEGS = 4
ROUND_JOIN_CIRCUMSCRIBE = 1.0 / math.cos(math.pi / (4 * ROUND_JOIN_QUAD_SEGS))
"""A buffer's arcs are chords between points on the circle, up to 1 − cos(π/16) ≈ 1.9 % inside it
at an obstacle's corners; the full inflation is drawn at r / cos(π/16) so that it contains the
true offset. Inside the margin (inflation = x̂'s distance) the inscribed one keeps x̂ out.
"""


@dataclass(frozen=True)
class Generator:
    """One Voronoi generator as robot i estimates it, in the map frame.

    ``max_step_m`` is the largest one-step displacement of a non-cooperating mover (the
    target: v_T·dt, a dynamic obstacle: v_o·dt); 0 for static obstacles and for robots,
    which stay in their own cells.

    ``relative``: the position is x̂ plus a fresh relative measurement (a camera detection), so
    its error with respect to x̂ is the covariance alone and x̂'s own error cancels: the pull
    by the robot's uncertainty (eq. 11) does not apply to it.
    """

    position_m: np.ndarray  # (2,)
    covariance_m2: np.ndarray  # (2, 2)
    kind: GeneratorKind
    max_step_m: float = 0.0
    relative: bool = False


@dataclass(frozen=True)
class ObstacleShape:
    """A visible stretch of an extended obstacle's boundary as measured: an open polyline in the map frame.

    ``points_m`` (S, 2), the samples in order along the stretch (docs/camera.md); the caller
    decides what ``point_covariance_m2`` holds (the camera's C_cam as in the paper, or
    C_cam + P_i as in the reference); its coverage radius is λ_CAM. What lies behind the
    stretch as seen from x̂ is removed with it (its shadow), so the obstacle's hidden back
    need not be known: it lies in the shadow of its visible front (see ``_remove_obstacles``).
    """

    points_m: np.ndarray  # (S, 2)
    point_covariance_m2: np.ndarray  # (2, 2)


@dataclass(frozen=True)
class CellParams:
    """Everything the cell needs to know about the robot and the method.

    ``body_compensation``: ``scalar`` compares with v_max·dt + δ (eq. 13); ``faithful_vector``
    reproduces the reference bug for unicycles (docs/original_implementation.md §6.2c, §11.5) where the threshold
    is min(v_max·dt, ω_max·dt) + δ; it needs ``max_turn_rate_radps`` (None: a linear robot,
    for which the reference had no bug, so the scalar rule applies).
    ``map_bounds``: (x_min, y_min, x_max, y_max) or None for an unbounded map.
    """

    coverage_factor: float = 3.0
    coverage_convention: Literal["paper", "reference"] = "reference"
    closing_radius_m: float = 6.0
    body_radius_m: float = 0.3
    max_speed_mps: float = 11.1
    dt_s: float = 0.1
    body_compensation: Literal["scalar", "faithful_vector"] = "scalar"
    max_turn_rate_radps: float | None = None
    compensate_moving_generators: bool = True
    map_bounds: tuple[float, float, float, float] | None = None
    obstacle_uncertainty_m: float | None = None
    """Uncertainty margin of the extended obstacles besides δ and λ_CAM. None: λ_P, in tenths
    while x̂ lies inside (the paper, docs/original_implementation.md §6.5). A number (``obstacle_margin: relative``):
    that margin, and never an inflation beyond x̂'s current distance."""
    retreat_from_margin: bool = True
    """Set ``CellResult.retreat`` while x̂ lies inside an obstacle's full margin or a seen teammate's."""
    drift_margin_m: float = 0.0
    """The robot's own one-step drift beyond its command (the truth's process noise at κσ,
    ``CellBounds``), kept from every robot and the target it sees: each robot's half of the gap
    a detection leaves shrinks by its own drift, so a robot at a common boundary stays off by
    the camera's λ plus the drift. Not from the fused blocks: they are pulled by λ_j + 2λ_P
    (eq. 10–11, about 1 m under reference noise), which already exceeds the root-sum-square of
    the errors and the drifts; moving them too held `table2_linear`'s robots 0.2–0.7 m outside
    the circle (for the target, λ_T + v_T·Δt + 2λ_P + 2δ + 2κσ then exceeds a 3 m radius).
    Obstacles carry the drift in their covariance (``CellBounds.seen_from_here``)."""

    @classmethod
    def from_spec(
        cls, cell: CellSpec, robot: RobotSpec, dt_s: float, map_spec: MapSpec | None = None
    ) -> CellParams:
        """Build the parameters of one robot from the scenario (R_s = R_cam / 2 unless set)."""
        closing = cell.closing_radius_m if cell.closing_radius_m is not None else robot.camera_range_m / 2.0
        bounds = (
            None
            if map_spec is None
            else (map_spec.x_min_m, map_spec.y_min_m, map_spec.x_max_m, map_spec.y_max_m)
        )
        return cls(
            coverage_factor=cell.coverage_factor,
            coverage_convention=cell.coverage_convention,
            closing_radius_m=closing,
            body_radius_m=robot.radius_m,
            max_speed_mps=robot.max_speed_mps,
            dt_s=dt_s,
            body_compensation=cell.body_compensation,
            max_turn_rate_radps=robot.max_turn_rate_radps if robot.dynamics == "unicycle" else None,
            compensate_moving_generators=cell.compensate_moving_generators,
            map_bounds=bounds,
            retreat_from_margin=cell.retreat_from_margin,
        )


@dataclass(frozen=True)
class CellResult:
    """The safe cell and the intermediate cells of Fig. 6.

    ``raw``: the Voronoi cell of the uncompensated estimates ∩ the disc R_s (obstacles not
    inflated). ``after_encumbrance``: the body compensation only (κ = 0). Both are None
    when ``build_cell`` was asked not to compute them. ``compensated_generators`` (K, 2):
    the z̃_j that bound ``polygon`` (NaN rows where they could not be computed).
    """

    polygon: Polygon
    raw: Polygon | None
    after_encumbrance: Polygon | None
    compensated_generators: np.ndarray  # (K, 2)
    fallback: bool
    reason: str
    retreat: Polygon | None = None
    """While x̂ lies inside an obstacle's full margin: the part of the cell outside every full
    inflation (its piece nearest x̂), where the planner puts the goal so that the robot leaves
    the margin. None outside every margin, or when no part of the cell lies outside them."""
    trapped: BaseGeometry | None = None
    """The full obstacle margins x̂ lies inside when no part of the cell lies outside them (the
    cell squeezed to nothing between the obstacle and the teammates): the agent then takes the
    least-bad step out of them (``evade.step_out``) instead of standing while the truth's drift
    carries it in. None otherwise."""


class _Degenerate(Exception):
    """Raised inside the construction when the inputs admit no regular cell."""


def coverage_radius(covariance: np.ndarray, factor: float, convention: str) -> np.ndarray:
    """Return λ(M) for one (2, 2) or a stack (K, 2, 2) of covariances (see the module docstring)."""
    shape = covariance.shape if type(covariance) is np.ndarray else np.shape(covariance)
    if shape == (2, 2):  # the common case, in plain floats
        lam = largest_eigenvalue(covariance)
        lam = 0.0 if lam < 0.0 else lam  # NaN stays NaN
        if convention == "paper":
            return factor * math.sqrt(lam)
        if convention == "reference":
            return math.sqrt(factor * lam)
    else:
        lam_max = np.clip(largest_eigenvalues(covariance), 0.0, None)
        if convention == "paper":
            return factor * np.sqrt(lam_max)
        if convention == "reference":
            return np.sqrt(factor * lam_max)
    raise ValueError(f"coverage_convention: expected 'paper' or 'reference', got {convention!r}")


def encumbrance_threshold_m(params: CellParams) -> float:
    """Return the half-distance below which the body compensation fires (eq. 13)."""
    step = params.max_speed_mps * params.dt_s
    if params.body_compensation == "faithful_vector" and params.max_turn_rate_radps is not None:
        # docs/original_implementation.md §6.2c: a MATLAB `if` on [v_max, ω_max]·dt holds only if both elements hold.
        step = min(step, params.max_turn_rate_radps * params.dt_s)
    return step + params.body_radius_m


def build_cell(
    position_m: np.ndarray,
    position_cov_m2: np.ndarray,
    generators: Sequence[Generator],
    obstacles: Sequence[ObstacleShape],
    params: CellParams,
    *,
    with_diagnostics: bool = True,
) -> CellResult:
    """Build robot i's safe cell around its estimate ``position_m`` (eq. 6, 10–14).

    Never raises on degenerate input (generators on top of the robot, NaN, an estimate
    inside an obstacle, empty results): the cell is then a disc around x̂ of radius
    clip(min_j ‖x̂ − z_j‖ / 2, 1e-6, 1e-3) m over the compensated z̃_j that could be computed
    and the raw ẑ_j (so inside every such half-plane, and at most 1 mm wide), and
    ``fallback`` is set with a reason. Degraded steps that still give a regular cell (an
    obstacle inflation scaled down, an obstacle with no finite vertex ignored) set
    ``fallback`` too, with their reasons.
    A non-finite x̂ gives that disc at the NaN-zeroed position (a caller bug).
    With ``with_diagnostics`` the raw and body-only cells are built too (Fig. 6).
    """
    x = np.asarray(position_m, dtype=float).reshape(2)
    retreat = trapped = None
    try:
        polygon, z, notes, retreat, trapped = _construct(
            x, position_cov_m2, generators, obstacles, params,
            kappa=params.coverage_factor, delta=params.body_radius_m,
            compensate_moving=params.compensate_moving_generators,
        )
        fallback = bool(notes)
        reason = "; ".join(notes)
    except Exception as exc:  # any geometry failure must still give a safe cell
        z = _try_compensated(x, position_cov_m2, generators, params)
        polygon = _fallback_disc(x, np.concatenate([z, _raw_positions(generators)]))
        fallback = True
        reason = f"fallback disc: {exc}" if isinstance(exc, _Degenerate) else f"fallback disc: {type(exc).__name__}: {exc}"
    raw = after = None
    if with_diagnostics:
        raw = _diagnostic(x, position_cov_m2, generators, obstacles, params, delta=0.0)
        after = _diagnostic(x, position_cov_m2, generators, obstacles, params, delta=params.body_radius_m)
    return CellResult(polygon, raw, after, z, fallback, reason, retreat, trapped)


def _diagnostic(x, cov, generators, obstacles, params, *, delta: float) -> Polygon:
    """Build a cell with κ = 0 and no motion compensation (docs/original_implementation.md §6.5, note on Fig. 6)."""
    try:
        polygon, _, _, _, _ = _construct(x, cov, generators, obstacles, params, kappa=0.0, delta=delta,
                                      compensate_moving=False)
    except Exception:
        polygon = _fallback_disc(x, np.empty((0, 2)))
    return polygon


def _try_compensated(x, cov, generators, params) -> np.ndarray:
    """Return the compensated generators where they can be computed, NaN rows elsewhere."""
    z = np.full((len(generators), 2), np.nan)
    try:
        lam_p = float(coverage_radius(np.asarray(cov, dtype=float).reshape(2, 2), params.coverage_factor, params.coverage_convention))
    except Exception:
        return z
    for k, g in enumerate(generators):
        try:
            zk, _, _ = _compensate(x, lam_p, [g], params, params.coverage_factor, params.body_radius_m, params.compensate_moving_generators)
            z[k] = zk[0]
        except Exception:
            pass
    return z


def _raw_positions(generators: Sequence[Generator]) -> np.ndarray:
    """Return the generators' estimates (K, 2), NaN rows for malformed ones."""
    rows = []
    for g in generators:
        try:
            rows.append(np.asarray(g.position_m, dtype=float).reshape(2))
        except Exception:
            rows.append(np.full(2, np.nan))
    return np.array(rows).reshape(-1, 2)


def _fallback_disc(x: np.ndarray, z: np.ndarray) -> Polygon:
    """Return a tiny disc around x̂ within half the distance to every finite point of ``z``."""
    centre = np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
    radius = FALLBACK_RADIUS_M
    if z.size and np.isfinite(x).all():
        half = 0.5 * np.linalg.norm(z - centre, axis=1)
        half = half[np.isfinite(half)]
        if half.size:
            radius = min(radius, float(half.min()))
    radius = max(radius, MIN_FALLBACK_RADIUS_M)
    return Point(centre).buffer(radius, quad_segs=4)


def _compensate(
    x: np.ndarray,
    lam_p: float,
    generators: Sequence[Generator],
    params: CellParams,
    kappa: float,
    delta: float,
    compensate_moving: bool,
) -> tuple[np.ndarray, bool, np.ndarray]:
    """Pull every generator toward x̂ (eq. 10, 11, 13; docs/original_implementation.md §11.8); return z̃ (K, 2), whether eq. 13 fired and s.

    All pulls act along the fixed ray from ẑ to x̂ as one signed distance s, so a pull never
    pushes a generator back across the robot; s ≤ 0 means it passed the robot (flip guard).
    The returned s (K,) is before the guard: −s is how far x̂ lies inside that generator's margin.
    """
    try:  # the common case: every generator holds a (2,) and a (2, 2) array (the same values either way)
        zhat = np.array([g.position_m for g in generators], dtype=float)
        cov = np.array([g.covariance_m2 for g in generators], dtype=float)
    except ValueError:
        zhat = cov = None
    if zhat is None or zhat.shape != (len(generators), 2) or cov.shape != (len(generators), 2, 2):
        zhat = np.array([np.asarray(g.position_m, dtype=float).reshape(2) for g in generators])
        cov = np.array([np.asarray(g.covariance_m2, dtype=float).reshape(2, 2) for g in generators])
    step = np.array([float(g.max_step_m) for g in generators])
    if not (np.isfinite(zhat).all() and np.isfinite(cov).all() and np.isfinite(step).all()):
        bad = [k for k in range(len(generators)) if not (np.isfinite(zhat[k]).all() and np.isfinite(cov[k]).all() and np.isfinite(step[k]))]
        raise _Degenerate(f"non-finite generator estimate or covariance (generators {bad})")
    d = x - zhat
    dist0 = np.linalg.norm(d, axis=1)
    if (dist0 < 1e-12).any():
        raise _Degenerate(f"generator {int(np.argmin(dist0))} on top of the robot's estimate")
    toward = d / dist0[:, None]
    lam_c = coverage_radius(cov, kappa, params.coverage_convention)
    s = dist0 - lam_c  # eq. 10: uncertainty of j
    if compensate_moving:
        # docs/original_implementation.md §11.8: shift a mover by its largest one-step displacement d. A point mover does not
        # keep to its half-cell, but it has no body either: along the line of centres the gap
        # after one step is (D − d + λ_j + 2λ_P + 2δ)/2 ≥ δ + λ_j + λ_P while D ≥ d + λ_j.
        # A 2·d shift would be safe too but leaves the robot slower than the target it chases.
        s = s - np.clip(step, 0.0, None)
    relative = np.array([bool(g.relative) for g in generators])
    s = s - 2.0 * lam_p * ~relative  # eq. 11: our own uncertainty moves the bisector by λ_P
    if params.drift_margin_m > 0.0:
        # Beyond the paper: the truth drifts by the process noise after the command, which no λ
        # above covers (P is the covariance before the step). A detection of a robot or the
        # target, relative to x̂, leaves only the camera's λ at their common boundary, so its
        # bisector moves by the drift as by λ_P (CellParams.drift_margin_m).
        drifting = np.array([g.kind in ("robot", "target") and bool(g.relative) for g in generators])
        s = s - 2.0 * params.drift_margin_m * drifting
    fires = 0.5 * s < encumbrance_threshold_m(params) if delta > 0.0 else np.zeros(len(s), bool)
    s = s - 2.0 * delta * fires  # eq. 13
    # docs/original_implementation.md §6.2d flip guard (capped at half the raw distance so that two robots never overlap).
    guarded = np.where(s <= 0.0, np.minimum(GUARD_M, 0.5 * dist0), s)
    return x - guarded[:, None] * toward, bool(fires.any()), s


def _construct(
    x: np.ndarray,
    position_cov_m2: np.ndarray,
    generators: Sequence[Generator],
    obstacles: Sequence[ObstacleShape],
    params: CellParams,
    *,
    kappa: float,
    delta: float,
    compensate_moving: bool,
) -> tuple[Polygon, np.ndarray, list[str], Polygon | None, BaseGeometry | None]:
    """Build the cell; return it, z̃ (K, 2), notes on degraded steps, the retreat region and the trapping margins.

    Raise on degenerate input."""
    if not np.isfinite(x).all():
        raise _Degenerate("non-finite robot position estimate")
    cov_p = np.asarray(position_cov_m2, dtype=float).reshape(2, 2)
    if not np.isfinite(cov_p).all():
        raise _Degenerate("non-finite robot covariance")
    lam_p = float(coverage_radius(cov_p, kappa, params.coverage_convention))
    radius = params.closing_radius_m - lam_p  # eq. 12
    z = np.empty((0, 2))
    fired = False
    margins: list = []  # the full margins x̂ lies inside of: obstacles' inflations, seen teammates' (below)
    if generators:
        z, fired, s = _compensate(x, lam_p, generators, params, kappa, delta, compensate_moving)
        margins.extend(_teammate_margins(x, generators, s, params.closing_radius_m))
    if delta > 0.0 and (fired or encumbrance_threshold_m(params) > radius):
        radius -= delta  # eq. 13b, once
    if not radius > 0.0:
        raise _Degenerate(f"closing radius {radius:.3g} m ≤ 0 after compensation")
    robot = Point(x)  # x̂ as a geometry, built once for the distance tests below
    bounds = None if params.map_bounds is None else _shrunk_bounds(x, params.map_bounds, delta + lam_p)
    cell = _closed_cell(x, z, radius, bounds)
    notes: list[str] = []
    teammate_margins = len(margins)
    if obstacles and not cell.is_empty:
        relative = params.obstacle_uncertainty_m is not None
        margin = delta + (params.obstacle_uncertainty_m if relative else lam_p)
        cell = _remove_obstacles(cell, x, obstacles, margin, kappa, params, radius, notes, continuous=relative,
                                 margins=margins, robot=robot)
    polygon = _piece_containing(cell, x, robot)
    if not params.retreat_from_margin:
        return polygon, z, notes, None, None
    retreat = _retreat_region(polygon, x, margins, robot)
    walls = margins[teammate_margins:]
    trapped = shapely.union_all(walls) if retreat is None and walls else None
    return polygon, z, notes, retreat, trapped


def _teammate_margins(x: np.ndarray, generators: Sequence[Generator], s: np.ndarray, reach_m: float) -> list[Polygon]:
    """Return, per teammate seen this step whose margin x̂ lies inside (s ≤ 0), the band to leave.

    Beyond the paper. A detection relative to x̂ leaves only the camera's λ, the bodies and the
    truth's drift between two robots, so s ≤ 0 means they are that close in truth; the flip
    guard then only keeps the cell from letting x̂ come nearer, and two robots standing there
    (each with its goal beyond the other) are carried into contact by the drift. The band is
    {q : (q − x̂)·u < −s}, u the unit vector from the teammate to x̂: leaving it restores s ≥ 0.
    Fused blocks are left out: their s carries 2λ_P, which under the paper's GPS flips for
    every teammate within ~9 m, and no detection says they are near.
    """
    seen = [k for k, g in enumerate(generators) if g.kind == "robot" and g.relative and s[k] <= 0.0]
    if not seen:
        return []
    d = x - np.array([np.asarray(generators[k].position_m, dtype=float).reshape(2) for k in seen])
    dist = np.array([np.linalg.norm(row) for row in d])  # row by row: the bits of the pairwise distance elsewhere
    keep = dist >= 1e-12
    if not keep.any():
        return []
    u = d[keep] / dist[keep, None]
    edge = x + (-s[seen][keep])[:, None] * u
    far = (reach_m + dist[keep] + 1.0)[:, None]
    return list(_boxes_behind(edge, u, far, 2.0 * far))


def _retreat_region(cell: Polygon, x: np.ndarray, margins: list, robot: Point | None = None) -> Polygon | None:
    """Return the piece (nearest x̂) of the cell outside every full inflation x̂ lies in, None if no such piece."""
    if not margins:
        return None
    outside = cell.difference(shapely.union_all(margins))
    pieces = [q for q in shapely.get_parts(outside) if isinstance(q, Polygon) and q.area > 0.0]
    if not pieces:
        return None
    robot = Point(x) if robot is None else robot
    return min(pieces, key=lambda q: q.distance(robot))


def _closed_cell(x: np.ndarray, z: np.ndarray, radius: float,
                 bounds: tuple[float, float, float, float] | None) -> Polygon:
    """Return the closing disc (eq. 12) ∩ {q : (q − (x̂ + z)/2)·(z − x̂) ≤ 0} for every z (eq. 6) ∩ the box ``bounds``.

    Every piece is a half-plane of a convex ring, cut by ``convex_clip``; GEOS decides only
    where rounding leaves a cut ambiguous.
    """
    disc = x + radius * _UNIT_DISC
    m, n = _bisectors(x, z, radius)
    if bounds is not None:
        m, n = np.concatenate([m, _box_points(bounds)]), np.concatenate([n, _BOX_NORMALS])
    ring = clip_ring(disc, m, n) if len(n) else disc
    if ring is not None:
        return Polygon(ring) if len(ring) else Polygon()
    cell = Polygon(disc)
    k = len(n) - (0 if bounds is None else len(_BOX_NORMALS))
    if k:
        depth = (np.einsum("kj,kj->k", m[:k] - x, n[:k]) + radius + 1.0)[:, None]  # ‖z − x̂‖/2 + r + 1
        cell = shapely.intersection_all(np.concatenate([[cell], _boxes_behind(m[:k], n[:k], radius + 1.0, depth)]))
    return cell if bounds is None else cell.intersection(box(*bounds))


def _bisectors(x: np.ndarray, z: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Return the midpoints (K, 2) and unit normals (K, 2) toward z of the bisectors of [x̂, z] that cross the disc."""
    if len(z) == 0:
        return np.empty((0, 2)), np.empty((0, 2))
    d = z - x
    s = np.linalg.norm(d, axis=1)
    cuts = 0.5 * s < radius  # bisectors beyond the disc do not cut it
    return 0.5 * (x + z[cuts]), d[cuts] / s[cuts, None]


_UNIT_DISC = np.stack([np.cos(-2.0 * np.pi * np.arange(4 * DISC_QUAD_SEGS) / (4 * DISC_QUAD_SEGS)),
                       np.sin(-2.0 * np.pi * np.arange(4 * DISC_QUAD_SEGS) / (4 * DISC_QUAD_SEGS))], axis=1)
"""The closing disc's vertices on the unit circle, clockwise from angle 0 (as GEOS buffers a point)."""
_BOX_NORMALS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])


def _box_points(bounds: tuple[float, float, float, float]) -> np.ndarray:
    """Return a point on each side of the box, in the order of ``_BOX_NORMALS``."""
    x_min, y_min, x_max, y_max = bounds
    return np.array([[x_max, y_min], [x_min, y_max], [x_min, y_min], [x_min, y_min]])


def _boxes_behind(edge: np.ndarray, n: np.ndarray, width, depth) -> np.ndarray:
    """Return rectangles (K,) with one side on the line through ``edge`` ⟂ ``n``, ``width`` to each side, ``depth`` deep against ``n``.

    Each stands for the half-plane {q : (q − edge)·n ≤ 0} within a disc it covers (half-planes
    of eq. 6 and the teammates' margins).
    """
    t = np.empty_like(n)
    t[:, 0] = -n[:, 1]
    t[:, 1] = n[:, 0]
    wt = width * t
    dn = depth * n
    # The closed rings (K, 5, 2), corner by corner the same arithmetic as edge ± w·t (− d·n).
    rings = np.empty((len(n), 5, 2))
    np.add(edge, wt, out=rings[:, 0])
    np.subtract(edge, wt, out=rings[:, 1])
    np.subtract(rings[:, 1], dn, out=rings[:, 2])
    np.subtract(rings[:, 0], dn, out=rings[:, 3])
    rings[:, 4] = rings[:, 0]
    return shapely.polygons(shapely.linearrings(rings))


def _shrunk_bounds(x: np.ndarray, bounds: tuple[float, float, float, float], margin: float) -> tuple[float, float, float, float]:
    """Return the map box shrunk by ``margin``; a side x̂ already crossed is kept just behind x̂."""
    x_min, y_min, x_max, y_max = bounds
    half_guard = 0.5 * GUARD_M
    return (
        min(x_min + margin, x[0] - half_guard),
        min(y_min + margin, x[1] - half_guard),
        max(x_max - margin, x[0] + half_guard),
        max(y_max - margin, x[1] + half_guard),
    )


def obstacle_geometry(points: np.ndarray):
    """Return the measured stretch as an open polyline (a point if it has one finite sample), None if it has none.

    A non-finite sample is left out: the chord across the gap lies within the inflation only
    if the neighbours are near, so the caller should drop such stretches (the agent does).
    """
    v = np.asarray(points, dtype=float).reshape(-1, 2)
    v = v[np.isfinite(v).all(axis=1)]
    if len(v) == 0:
        return None
    if len(v) == 1 or np.ptp(v, axis=0).max() == 0.0:
        return Point(v[0])
    return LineString(v)


def _remove_obstacles(
    cell: Polygon,
    x: np.ndarray,
    obstacles: Sequence[ObstacleShape],
    margin_m: float,
    kappa: float,
    params: CellParams,
    radius: float,
    notes: list[str],
    continuous: bool = False,
    margins: list | None = None,
    robot: Point | None = None,
) -> Polygon:
    """Remove every inflated stretch and its shadow from x̂: cell ← cell ∩ visibility polygon (docs/original_implementation.md §11.7).

    Conservative with open stretches: the camera saw the stretch from x, and the agent places
    it at x̂ plus the same relative view, so from x̂ it hides what it hid from x, the obstacle's
    unseen back included. The inflated stretch contains the true stretch (to λ_CAM per sample:
    between two samples the true boundary is the straight segment between their true points,
    since every corner is a sample, and it lies within the larger of their errors of the
    chord), so its shadow contains the true stretch's, and a point within δ of the hidden back
    is within δ of the front's end or inside that shadow: the shadow of the disc of radius
    δ + λ at an end widens with distance, and the back lies beyond the front.

    When x̂ lies within an obstacle's inflation, it is scaled down in tenths (the reference) or,
    ``continuous``, to x̂'s distance from the obstacle, so that no step brings x̂ nearer; the
    full inflation of each such obstacle is appended to ``margins``.
    """
    robot = Point(x) if robot is None else robot
    frame = box(*cell.bounds).buffer(1e-6, join_style="mitre")
    reach = 4.0 * radius + 1.0  # far ends of the shadows, beyond the cell (which lies in the disc)
    removals = []
    for k, obstacle in enumerate(obstacles):
        shape = obstacle_geometry(obstacle.points_m)
        if shape is None:
            notes.append(f"obstacle {k} ignored: no finite point")
            continue
        lam_cam = float(coverage_radius(np.asarray(obstacle.point_covariance_m2, dtype=float).reshape(2, 2), kappa, params.coverage_convention))
        inflation = margin_m + lam_cam  # δ + λ_P + λ_CAM (§IV-D)
        if not np.isfinite(inflation):
            raise _Degenerate(f"obstacle {k}: non-finite covariance")
        factors = INFLATION_FACTORS
        if continuous and inflation > 0.0:
            gap = float(shape.distance(robot))
            full = inflation * ROUND_JOIN_CIRCUMSCRIBE
            factors = (1.0,) if gap > full else (max(gap - 10.0 * CONTAINS_TOLERANCE_M, 0.0) / inflation, 0.0)
        for f in factors:
            inflated = _inflate(shape, f * inflation, continuous, full=f == 1.0)
            if inflated.distance(robot) > CONTAINS_TOLERANCE_M:
                break
        else:
            raise _Degenerate(f"robot's estimate inside obstacle {k}")
        if f < 1.0 and inflation > 0.0:
            notes.append(f"obstacle {k}: inflation scaled to {f:.2f} (estimate within the margin)")
            if margins is not None:
                margins.append(_inflate(shape, inflation, continuous, full=True))
        local = inflated.intersection(frame)  # exact: the cell is star-shaped from x̂ (see module doc)
        if local.is_empty or not local.intersects(cell):
            continue
        removals.append(_shadowed_region(local, x, reach))
    if not removals:
        return cell
    return cell.difference(shapely.union_all(removals))


def _inflate(shape, radius_m: float, continuous: bool, full: bool):
    """Return the obstacle grown by ``radius_m``: round joins (``continuous``; circumscribed when ``full``) or mitred."""
    if not radius_m > 0.0:
        return shape
    with np.errstate(all="ignore"):  # GEOS flags subnormal coordinates; the caller checks the result
        if continuous:  # round joins: the points within the distance (x̂ on the edge at most)
            return shape.buffer(radius_m * (ROUND_JOIN_CIRCUMSCRIBE if full else 1.0), quad_segs=ROUND_JOIN_QUAD_SEGS)
        return shape.buffer(radius_m, join_style="mitre", mitre_limit=2.0)


def _shadowed_region(shape, x: np.ndarray, reach: float):
    """Return ``shape`` with everything behind it as seen from x̂: the union of the shadows of all its edges.

    A segment from x̂ that meets the shape first crosses one of its boundary edges (of an
    exterior or, when x̂ sits in a hole such as a room closed by the inflation, an interior
    ring), so the union is exactly {q : [x̂, q] meets the shape}.
    """
    rings = []
    polygons = []
    for part in shapely.get_parts(shape):
        if isinstance(part, Polygon):
            polygons.append(part)
            rings += [np.asarray(part.exterior.coords)] + [np.asarray(r.coords) for r in part.interiors]
        elif isinstance(part, LineString):
            rings.append(np.asarray(part.coords))
    segments = [np.stack([r[:-1], r[1:]], axis=1) for r in rings if len(r) >= 2]
    if not segments:
        return shapely.union_all(polygons) if polygons else Polygon()
    seg = np.concatenate(segments)
    a, b = seg[:, 0] - x, seg[:, 1] - x
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    keep = np.abs(cross) > 1e-15 * (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-300)
    a, b = a[keep], b[keep]
    ua = a / np.linalg.norm(a, axis=1, keepdims=True)
    ub = b / np.linalg.norm(b, axis=1, keepdims=True)
    mid = ua + ub
    mid_norm = np.linalg.norm(mid, axis=1, keepdims=True)
    # Edges seen at almost 180°: the cone's axis is the edge normal pointing away from x̂.
    normal = np.stack([-(b - a)[:, 1], (b - a)[:, 0]], axis=1)
    normal *= np.where(np.einsum("ij,ij->i", normal, a) < 0.0, -1.0, 1.0)[:, None]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    mid = np.where(mid_norm > 1e-6, mid / np.maximum(mid_norm, 1e-300), normal)
    # Far chain at distance `reach`; each of its two chords spans ≤ 90°, so it stays ≥ reach/√2 from x̂.
    quads = np.stack([a, b, reach * ub, reach * mid, reach * ua], axis=1) + x
    shadows = shapely.make_valid(shapely.polygons(quads))
    return shapely.union_all(np.concatenate([shadows, np.asarray(polygons, dtype=object)]))


def _piece_containing(geometry, x: np.ndarray, robot: Point | None = None) -> Polygon:
    """Return the polygonal piece of ``geometry`` that contains (or is nearest to) x̂."""
    if not geometry.is_valid:
        geometry = shapely.make_valid(geometry)
    robot = Point(x) if robot is None else robot
    if isinstance(geometry, Polygon) and not geometry.is_empty:
        best = geometry  # the common case: one piece (get_parts would give a copy of it)
        gap = best.distance(robot)
    else:
        parts = shapely.get_parts(geometry)
        pieces = [p for p in parts if isinstance(p, Polygon) and not p.is_empty]
        pieces += [q for p in parts if isinstance(p, MultiPolygon) for q in p.geoms]
        if not pieces:
            raise _Degenerate("empty cell")
        gaps = [p.distance(robot) for p in pieces]
        k = min(range(len(pieces)), key=gaps.__getitem__)  # the first nearest, as min over the pieces
        best, gap = pieces[k], gaps[k]
    if gap > CONTAINS_TOLERANCE_M:
        raise _Degenerate(f"cell does not contain the robot (distance {gap:.3g} m)")
    if not math.isfinite(best.area) or best.area <= 0.0:
        raise _Degenerate("cell of zero area")
    return best
