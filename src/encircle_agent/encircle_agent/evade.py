"""Keep out of the movers' way: a short-horizon check of the command against the target and moving obstacles.

Beyond the paper. The target ignores the robots (docs/original_implementation.md §11.8), and the cell alone does not
keep a robot safe from it: the cell's motion compensation assumes the robot can always step
away, but a unicycle side-on to the target cannot step sideways (eq. 3), and a robot whose goal
lies across the target's path moves slowly under eq. 21's cos γ. Measured in this project:
every robot–target contact in the safety and packet-loss sweeps was a robot standing in the
target's path while the target came on (after a corner, or from behind).

Each step, after the nominal command (eq. 20–22), the robot predicts the target and every
moving obstacle it sees straight on at their estimated velocities over a horizon of H steps,
and itself under a constant command. If the nominal command comes within a mover's safe
distance plus a buffer (one step of the target), it picks among a small set of commands the
one with the largest worst slack (capped at the buffer, so that among the safe ones it takes
the one nearest the nominal command), among those whose first step stays in its cell: the
cell still bounds every other robot and obstacle.

Written by hand: it is a dozen array operations over ~60–75 candidate commands (no library
does this "dynamic window" step for two robot models in a shapely cell).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Point, Polygon

from .planner import allclose, tolerant_cell


@dataclass(frozen=True)
class EvadeParams:
    """What the check needs to know of the robot and the target."""

    unicycle: bool
    max_speed_mps: float
    max_turn_rate_radps: float
    dt_s: float
    horizon_steps: int
    slack_buffer_m: float = 0.0
    """The nominal command is kept only with at least this much slack, and the escape sought up
    to it; the agent uses one step of the target, v_T·dt. A robot that keeps only a few
    centimetres of slack can find, one step later, its speed cut by a teammate's half-plane and
    no in-cell command left to get out of the way; with the buffer it turns off a step earlier."""


@dataclass(frozen=True)
class EvadeResult:
    """The command to apply and whether it differs from the nominal one (and why)."""

    linear_mps: np.ndarray  # (2,): map frame for linear robots, (v, 0) for unicycles
    angular_radps: float
    evading: bool
    predicted_slack_m: float  # worst predicted (distance − safe distance) over movers and horizon


def _candidates(p: EvadeParams) -> tuple[np.ndarray, np.ndarray]:
    """Return candidate commands: (K, 2) linear parts and (K,) angular rates, the zero command first."""
    if p.unicycle:
        # Reversing is a candidate like any other: it is scored against the movers too.
        speeds = np.linspace(-p.max_speed_mps, p.max_speed_mps, 9)
        turns = np.linspace(-p.max_turn_rate_radps, p.max_turn_rate_radps, 7)
        v, w = np.meshgrid(speeds, turns, indexing="ij")
        lin = np.stack([v.ravel(), np.zeros(v.size)], axis=1)
        return np.vstack([[0.0, 0.0], lin]), np.concatenate([[0.0], w.ravel()])
    # 24 directions: in a corner the way out along a wall is a narrow fan.
    angles = np.linspace(0.0, 2.0 * math.pi, 24, endpoint=False)
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    lin = np.vstack([[0.0, 0.0], dirs * p.max_speed_mps, dirs * (0.5 * p.max_speed_mps),
                     dirs * (0.25 * p.max_speed_mps)])
    return lin, np.zeros(len(lin))


def _paths(x: np.ndarray, heading: float | None, lin: np.ndarray, ang: np.ndarray, p: EvadeParams) -> np.ndarray:
    """Return the robot's predicted positions (K, H, 2) under each constant command (eq. 1 / eq. 2 by Euler)."""
    h = p.horizon_steps
    k = np.arange(1, h + 1)
    if not p.unicycle:
        return x[None, None, :] + lin[:, None, :] * (k[None, :, None] * p.dt_s)
    theta = float(heading) + ang[:, None] * (np.arange(h)[None, :] * p.dt_s)  # heading before each step
    step = lin[:, 0:1] * p.dt_s
    dx = np.cumsum(step * np.cos(theta), axis=1)
    dy = np.cumsum(step * np.sin(theta), axis=1)
    return x[None, None, :] + np.stack([dx, dy], axis=2)


def _first_step_in_cell(cell: Polygon, x: np.ndarray, first: np.ndarray) -> np.ndarray:
    """Return, per candidate, whether its first step (a straight segment) lies in the cell."""
    tolerant = tolerant_cell(cell)  # cell.buffer(CELL_TOLERANCE_M), shared with the planner's clips
    shapely.prepare(tolerant)  # one polygon, tens of segments: the same answers, indexed
    ok = np.zeros(len(first), dtype=bool)
    for n, end in enumerate(first):
        seg = Point(x) if allclose(end, x) else LineString([x, end])
        ok[n] = tolerant.covers(seg)
    return ok


def check_command(
    position_m: np.ndarray,
    heading_rad: float | None,
    linear_mps: np.ndarray,
    angular_radps: float,
    movers_m: np.ndarray,
    velocities_mps: np.ndarray,
    safe_distances_m: np.ndarray,
    cell: Polygon,
    params: EvadeParams,
) -> EvadeResult:
    """Return the nominal command if it keeps every mover beyond its safe distance by the buffer, else the best escape.

    ``movers_m`` (M, 2), ``velocities_mps`` (M, 2), ``safe_distances_m`` (M,): the target and
    the moving obstacles, each predicted straight on. A candidate's score is its worst slack,
    min over movers and steps of (distance − safe distance), capped at ``slack_buffer_m``.
    """
    x = np.asarray(position_m, float).reshape(2)
    movers = np.asarray(movers_m, float).reshape(-1, 2)
    vel = np.asarray(velocities_mps, float).reshape(-1, 2)
    safe = np.asarray(safe_distances_m, float).reshape(-1)
    nominal_lin = np.asarray(linear_mps, float).reshape(2)
    k = np.arange(1, params.horizon_steps + 1)
    paths_m = movers[:, None, :] + vel[:, None, :] * (k[None, :, None] * params.dt_s)  # (M, H, 2)

    def slack(robot_paths: np.ndarray) -> np.ndarray:  # (K, H, 2) → (K,)
        d = np.linalg.norm(robot_paths[:, None, :, :] - paths_m[None, :, :, :], axis=3)  # (K, M, H)
        return (d - safe[None, :, None]).min(axis=(1, 2))

    nominal = _paths(x, heading_rad, nominal_lin[None, :], np.array([angular_radps]), params)
    nominal_slack = float(slack(nominal)[0]) if len(movers) else math.inf
    buffer = float(params.slack_buffer_m)
    if nominal_slack >= buffer or cell.is_empty:
        return EvadeResult(nominal_lin, float(angular_radps), False, nominal_slack)
    lin, ang = _candidates(params)
    lin = np.vstack([nominal_lin, lin])
    ang = np.concatenate([[angular_radps], ang])
    paths = _paths(x, heading_rad, lin, ang, params)  # (K, H, 2)
    margin = slack(paths)
    ok = _first_step_in_cell(cell, x, paths[:, 0, :])
    ok[:2] = True  # the nominal command was checked against the cell by the controller; standing still moves nothing
    score = np.where(ok, np.minimum(margin, buffer), -np.inf)
    best = np.flatnonzero(score >= score.max() - 1e-9)
    # Among the equally good, the one nearest the nominal command (speed and turn in units of their maxima).
    change = (np.linalg.norm(lin[best] - nominal_lin, axis=1) / params.max_speed_mps
              + np.abs(ang[best] - angular_radps) / max(params.max_turn_rate_radps, 1e-9))
    pick = int(best[np.argmin(change)])
    return EvadeResult(lin[pick].copy(), float(ang[pick]), pick != 0, float(margin[pick]))
