"""Low-level control: velocities that take the robot toward its goal (paper §IV-F, eq. 18–22).

The world integrates them as the contract says: a linear robot moves by u·dt in the map
frame; a unicycle by Euler with the old heading, x += v·dt·cos θ_k, y += v·dt·sin θ_k,
θ += ω·dt. Gains are k_p ≤ 1/dt (eq. 19), so a step never overshoots the goal.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon

from .planner import GOAL_TOLERANCE_M, tolerant_cell

STEP_FACTORS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1, 0.0)
"""Forward-speed reductions tried by the unicycle's cell check; bounded and ending at exactly 0 (docs/original_implementation.md §11.6)."""
CELL_TOLERANCE_M = GOAL_TOLERANCE_M
"""The cell's buffer for the step checks: the planner's, so that both use one buffered cell (``tolerant_cell``)."""


def wrap_to_pi(angle: float) -> float:
    """Return the angle wrapped to (−π, π]."""
    return math.pi - (math.pi - angle) % (2.0 * math.pi)


def linear_velocity(position: np.ndarray, goal: np.ndarray, max_speed_mps: float, kp_per_s: float) -> np.ndarray:
    """Return the map-frame velocity (2,): u = k_p(x_D − x̂) with ‖u‖ saturated at v_max (eq. 18–20, docs/original_implementation.md §1.3)."""
    u = kp_per_s * (np.asarray(goal, dtype=float) - np.asarray(position, dtype=float))
    speed = float(np.linalg.norm(u))
    if speed > max_speed_mps:
        u *= max_speed_mps / speed  # eq. 20: saturate the norm, keep the direction
    return u


def unicycle_velocity(
    position: np.ndarray,
    heading: float,
    goal: np.ndarray,
    max_speed_mps: float,
    max_turn_rate_radps: float,
    kp_per_s: float,
    dt_s: float,
    cell: Polygon | None = None,
    weighting: Literal["cosine", "none"] = "cosine",
    retreat: Polygon | None = None,
) -> tuple[float, float]:
    """Return (v, ω) toward ``goal`` (eq. 21–22, docs/original_implementation.md §8.2).

    v = min(k_p‖x_D − x̂‖, v_max)·cos γ with γ = α − θ (``none``: without cos γ, Fig. 7b), so
    the robot reverses when |γ| > 90°; ω turns the short way, ω = sign(e)·min(k_p|e|, ω_max)
    with e = wrap(α − θ) ∈ (−π, π] (eq. 22). With a cell, v is scaled by the first factor of
    ``STEP_FACTORS`` whose straight step along the old heading stays in the cell; if none but
    0 does, the robot backs away along its axis at up to v_max as far as the cell allows.

    ``retreat`` (``CellResult.retreat``, beyond the paper): while x̂ lies inside an obstacle's
    margin, v is the in-cell speed along the axis whose step ends nearest the part of the cell
    outside the margin (``retreat_speed``); ω is eq. 22's. Eq. 21 would move at k_p‖x_D − x̂‖·cos γ
    toward a goal just outside the margin, a few centimetres a step, while the truth's drift
    carries the robot further in.
    """
    x = np.asarray(position, dtype=float)
    d = np.asarray(goal, dtype=float) - x
    distance = float(np.linalg.norm(d))
    if distance == 0.0:
        return 0.0, 0.0
    alpha = math.atan2(d[1], d[0])
    gamma = alpha - heading
    v = min(kp_per_s * distance, max_speed_mps)  # eq. 21
    if weighting == "cosine":
        v *= math.cos(gamma)
    error = wrap_to_pi(alpha - heading)  # eq. 22: the shortest rotation
    omega = math.copysign(min(kp_per_s * abs(error), max_turn_rate_radps), error) if error != 0.0 else 0.0
    if cell is None:
        return v, omega
    if retreat is not None and not retreat.is_empty:
        return retreat_speed(cell, retreat, x, heading, dt_s, preferred_mps=v), omega
    factor = _step_factor(cell, x, heading, v * dt_s)
    if factor == 0.0 and v != 0.0:
        # Blocked along the preferred sense: back away along the axis instead of standing still.
        # Standing still is not safe beside a non-cooperative mover (the target turning a corner
        # onto a robot that is side-on to it), and a unicycle cannot step sideways (eq. 3).
        escape = -math.copysign(max_speed_mps, v)
        return escape * _step_factor(cell, x, heading, escape * dt_s), omega
    return v * factor, omega


RETREAT_SPEEDS = 41
"""Speeds along the axis ``retreat_speed`` tries, evenly over the in-cell interval (0 included)."""


def retreat_speed(cell: Polygon, retreat: Polygon, x: np.ndarray, heading: float, dt_s: float,
                  preferred_mps: float = 0.0) -> float:
    """Return the in-cell speed along the axis whose step ends nearest ``retreat`` (the nearest to ``preferred_mps`` among ties).

    The step is straight along the old heading (eq. 2), limited by ``axis_extent``; a step that
    ends in the retreat region is as good as any other that does.
    """
    behind, ahead = axis_extent(cell, x, heading)
    steps = np.unique(np.concatenate([np.linspace(-behind, ahead, RETREAT_SPEEDS), [0.0]]))
    u = np.array([math.cos(heading), math.sin(heading)])
    out = shapely.distance(retreat, shapely.points(x + steps[:, None] * u))
    best = np.flatnonzero(out <= out.min() + RETREAT_TOLERANCE_M)
    speeds = steps[best] / dt_s
    return float(speeds[np.argmin(np.abs(speeds - preferred_mps))])


def _step_factor(cell: Polygon, x: np.ndarray, heading: float, step_m: float) -> float:
    """Return the first factor whose segment x̂ → x̂ + f·step·[cos θ, sin θ] lies in the cell (docs/original_implementation.md §8.2 step 3)."""
    tolerant = tolerant_cell(cell)
    direction = np.array([math.cos(heading), math.sin(heading)])
    for f in STEP_FACTORS:
        if f == 0.0:
            return 0.0
        end = x + f * step_m * direction
        segment = LineString([x, end]) if f * step_m != 0.0 else Point(x)
        if tolerant.covers(segment):
            return f
    return 0.0


ARC_SPEEDS = 13
"""Forward speeds the arc controller tries, evenly over [−v_max, v_max] (0 included)."""
ARC_TURNS = 15
"""Turn rates it tries, evenly over [−ω_max, ω_max] (0 included)."""
RETREAT_TOLERANCE_M = 1.0e-3
"""First steps that end this near the best one's distance from the retreat region count as leaving the margin as fast."""


def unicycle_arc_velocity(
    position: np.ndarray,
    heading: float,
    goal: np.ndarray,
    goal_velocity_mps: np.ndarray,
    max_speed_mps: float,
    max_turn_rate_radps: float,
    dt_s: float,
    horizon_steps: int,
    previous_turn_radps: float,
    cell: Polygon | None = None,
    retreat: Polygon | None = None,
) -> tuple[float, float]:
    """Return (v, ω): the feasible arc whose predicted path best follows the moving goal (beyond the paper).

    A small sampled model-predictive step, the paper's outlook (§VI) for unicycles. Each
    candidate (v, ω) of a grid over [−v_max, v_max] × [−ω_max, ω_max] is held for
    ``horizon_steps`` steps of eq. 2 (Euler, as the world integrates); the goal is predicted
    straight on at ``goal_velocity_mps`` (the target's fitted velocity: in keep and reach the
    goal rides with the target). Cost: the mean squared distance of the path to the predicted
    goal, plus a penalty on the change of ω from the last step and on |ω| (one step's reach,
    (v_max·Δt)², per unit of ω_max), so that among arcs that follow the goal about equally
    well the robot keeps its turn and does not swing its axis to every small shift of the goal:
    eq. 22 with k_p = 1/Δt turns at ω_max for any bearing error above ω_max·Δt and flips its
    sense whenever the goal crosses the axis.

    The cell: the first step is a straight segment along the old heading (eq. 2), so which
    speeds keep it in the cell depends on v alone; ``axis_extent`` gives the exact interval
    and every candidate's first-step speed is clipped into it, as eq. 21's check scales v down
    (continuously here, not by ``STEP_FACTORS``). The later steps are predicted at the
    candidate's own speed: what the robot can do once its turn has freed the way. Without that,
    a unicycle whose axis is blocked both ways has every candidate standing still, the cost
    cannot tell its turns apart, and it keeps turning slowly while the truth's drift carries it
    into the obstacle it stands beside.

    ``retreat`` (``CellResult.retreat``): while x̂ lies inside an obstacle's margin, the part of
    the cell outside it. Leaving the margin then comes first: only the candidates whose first
    step ends nearest the retreat region (within ``RETREAT_TOLERANCE_M``; in it, where any
    can) are scored, so the robot steps out along its axis at once where it can rather than
    turning in place, drifting, until it faces a goal that rides away with the target.
    """
    x = np.asarray(position, dtype=float).reshape(2)
    g = np.asarray(goal, dtype=float).reshape(2)
    gv = np.asarray(goal_velocity_mps, dtype=float).reshape(2)
    if not np.all(np.isfinite(gv)):
        gv = np.zeros(2)
    v = np.linspace(-max_speed_mps, max_speed_mps, ARC_SPEEDS)
    w = np.linspace(-max_turn_rate_radps, max_turn_rate_radps, ARC_TURNS)
    vv, ww = (a.ravel() for a in np.meshgrid(v, w, indexing="ij"))
    first_v = vv
    if cell is not None:
        back_m, ahead_m = axis_extent(cell, x, heading)
        first_v = np.clip(vv, -back_m / dt_s, ahead_m / dt_s)
    h = max(1, int(horizon_steps))
    theta = heading + ww[:, None] * (np.arange(h)[None, :] * dt_s)  # heading before each step
    speeds = np.repeat(vv[:, None], h, axis=1)
    speeds[:, 0] = first_v
    dx = np.cumsum(speeds * dt_s * np.cos(theta), axis=1)
    dy = np.cumsum(speeds * dt_s * np.sin(theta), axis=1)
    paths = x + np.stack([dx, dy], axis=2)  # (K, H, 2)
    goals = g + gv * (np.arange(1, h + 1)[:, None] * dt_s)  # (H, 2)
    # Later steps count more: the first step alone cannot reach a goal beside the axis.
    weights = np.arange(1, h + 1, dtype=float)
    cost = (np.sum(np.sum((paths - goals) ** 2, axis=2) * weights, axis=1) / weights.sum())
    reach2 = (max_speed_mps * dt_s) ** 2
    scale = max(max_turn_rate_radps, 1e-9)
    cost += reach2 * (((ww - previous_turn_radps) / scale) ** 2 + 0.25 * (ww / scale) ** 2)
    if retreat is not None and not retreat.is_empty:
        # Leaving the margin first: only the candidates whose first step ends nearest the retreat
        # region (out of it where any can), then the cost among them.
        out = shapely.distance(retreat, shapely.points(paths[:, 0, :]))
        cost = np.where(out <= out.min() + RETREAT_TOLERANCE_M, cost, np.inf)
    k = int(np.argmin(cost))
    return float(first_v[k]), float(ww[k])


def axis_extent(cell: Polygon, x: np.ndarray, heading: float) -> tuple[float, float]:
    """Return (behind, ahead): how far x̂ may move back and forth along its axis and stay in the cell.

    The cell is star-shaped from x̂ (cell.py), so the axis line meets it, around x̂, in one
    segment; its ends are the exact limits of a straight first step (eq. 2). (0, 0) when x̂
    itself lies outside the cell (by more than the tolerance).
    """
    tolerant = tolerant_cell(cell)
    if not shapely.intersects_xy(tolerant, x[0], x[1]):  # covers(Point(x))
        return 0.0, 0.0
    minx, miny, maxx, maxy = tolerant.bounds
    reach = math.hypot(maxx - minx, maxy - miny) + 1.0
    u = np.array([math.cos(heading), math.sin(heading)])
    piece = tolerant.intersection(LineString([x - reach * u, x + reach * u]))
    behind = ahead = 0.0
    for part in shapely.get_parts(piece):
        coords = np.asarray(part.coords, dtype=float)
        if len(coords) < 2:
            continue
        s = (coords - x) @ u
        lo, hi = float(s.min()), float(s.max())
        if lo <= CELL_TOLERANCE_M and hi >= -CELL_TOLERANCE_M:
            behind, ahead = max(0.0, -lo), max(0.0, hi)
    # A hair inside, so that the clipped step passes the same tolerant check as eq. 21's.
    shrink = 1.0 - 1e-9
    return behind * shrink, ahead * shrink
