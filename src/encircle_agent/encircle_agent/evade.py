"""Keep out of the movers' way: a short-horizon check of the command against the target and moving obstacles.

Beyond the paper. The target ignores the robots (docs/original_implementation.md §11.8), and the cell alone does not
keep a robot safe from it: the cell's motion compensation assumes the robot can always step
away, but a unicycle side-on to the target cannot step sideways (eq. 3), and a robot whose goal
lies across the target's path moves slowly under eq. 21's cos γ. Measured in this project:
every robot–target contact in the safety and packet-loss sweeps was a robot standing in the
target's path while the target came on (after a corner, or from behind).

Each step, after the nominal command (eq. 20–22), the robot predicts the target and every
moving obstacle it sees straight on at their estimated velocities over a horizon of H steps,
and itself under a constant command, held where it would first touch a body or an obstacle
stretch it knows (``EscapeSpace``, below): the cell will stop it there, and a command that runs
ahead of the target into a wall is a robot standing at the wall while the target comes on. If
the nominal command comes within a mover's safe distance plus a buffer (one step of the target),
it picks among a small set of commands the one with the largest worst slack (capped at the buffer, so that among the safe ones it takes
the one nearest the nominal command), among those whose first step stays in its cell (the
cell still bounds every other robot and obstacle) and comes no nearer what it knows besides the
cell than its contact distance, or than now (a cell whose inflation is scaled down because x̂
lies inside an obstacle's full margin reaches nearer the wall than that).

The least-bad escape (``EscapeSpace``). When every in-cell candidate is predicted to come within
a mover's safe distance (a unicycle whose cell is a sliver between a wall, its teammates and the
oncoming target; a target that comes out of an obstacle next to the robot), staying in the cell
means contact. The cell is conservative: it gives up the space up to the teammates' bisectors and
the obstacles' linearised margins. The candidates are then scored again against what the robot
knows besides the cell: its teammates and point obstacles as it estimates them (each at its
contact distance; a point obstacle one step of its speed bound further off; a teammate, which
stays in its own cell, by half of it short of the bisector) and the obstacle stretches its camera
sees. A candidate is admissible if its first step keeps those distances (or those of now, if
the robot already is nearer); its score is the mover slack of its held path. The best of them
replaces the in-cell pick only if its score is higher.

The last resort. A teammate known only through a loose fused estimate carries its coverage in
its contact distance: under the paper's noise a teammate 10 m away can be owed 12 m, so every
first step that comes nearer any of three such teammates is inadmissible, and a robot with a
point obstacle a metre off stood while it came on. When every admissible candidate still
meets a mover it sees, the candidates are scored once more with the bodies' bare contact
distances (``bare_contact_m``: the radii, the teammates' bisector rule on half of them) and
the same stretches: the mover's contact is predicted, a teammate's is only not ruled out.

Written by hand: it is a dozen array operations over ~60–75 candidate commands (no library
does this "dynamic window" step for two robot models in a shapely cell).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Point, Polygon
from shapely.geometry.base import BaseGeometry

from .planner import tolerant_cell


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
    predicted_slack_m: float  # worst predicted (distance − safe distance) over movers and horizon (a lower bound if clear by far)
    left_cell: bool = False  # the least-bad escape: its first step leaves the cell


@dataclass(frozen=True)
class EscapeSpace:
    """What the robot knows besides its cell, for the least-bad escape (module docstring)."""

    bodies_m: np.ndarray  # (B, 2) teammates and point obstacles as the robot estimates them
    contact_m: np.ndarray  # (B,) the centre distance of contact with each: radii plus coverage
    reach_m: np.ndarray  # (B,) how far each may move in one step: a point obstacle's bound, 0 for teammates
    obstacles: BaseGeometry | None  # the obstacle stretches seen, None if none
    obstacle_contact_m: float  # the robot's radius plus the stretches' coverage
    teammate: np.ndarray | None = None  # (B,) bool: a robot that stays in its own cell (None: none is)
    bare_contact_m: np.ndarray | None = None
    """(B,) the contact distances without the estimates' coverage (the radii): the last resort's (module docstring)."""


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
    ends = np.asarray(first, float).reshape(-1, 2)
    # A step to or from a non-finite point is not in the cell (GEOS's answer for NaN coordinates
    # depends on whether the polygon is prepared). The others in one call: a step that does not
    # move (``allclose``, rtol 1e-5, atol 1e-8) is the point x, any other the segment x→end.
    finite = np.isfinite(ends).all(axis=1) & bool(np.isfinite(x).all())
    ok = np.zeros(len(ends), dtype=bool)
    if finite.any():
        moved = ends[finite]
        still = (np.abs(moved - x) <= 1e-8 + 1e-5 * np.abs(x)).all(axis=1)
        steps = shapely.linestrings(np.stack([np.broadcast_to(x, moved.shape), moved], axis=1))
        steps[still] = Point(x)
        ok[finite] = shapely.covers(tolerant, steps)
    return ok


def _closest_per_step(rel: np.ndarray) -> np.ndarray:
    """Return, per step, the least distance of the relative position over the step (..., H + 1, 2) → (..., H).

    Both move straight within a step (eq. 1, eq. 2 by Euler), so the relative position runs along
    a segment; a robot and a mover that pass each other between two samples (14 m/s of closing
    speed is 1.4 m a step) would be missed by the samples alone.
    """
    a, b = rel[..., :-1, :], rel[..., 1:, :]
    d = b - a
    dd = np.einsum("...i,...i->...", d, d)
    t = np.clip(-np.einsum("...i,...i->...", a, d) / np.where(dd > 0.0, dd, 1.0), 0.0, 1.0)
    # A step's start is the step before's end (or now, which no command changes): count its end.
    t = np.where(t > 0.0, t, 1.0)
    return np.linalg.norm(a + t[..., None] * d, axis=-1)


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
    escape: Callable[[], EscapeSpace] | None = None,
    escape_from: np.ndarray | None = None,
) -> EvadeResult:
    """Return the nominal command if it keeps every mover beyond its safe distance by the buffer, else the best escape.

    ``movers_m`` (M, 2), ``velocities_mps`` (M, 2), ``safe_distances_m`` (M,): the target and
    the moving obstacles, each predicted straight on. A candidate's score is its worst slack,
    min over movers and steps of (distance − safe distance), capped at ``slack_buffer_m``; a
    nominal command clear of every mover by far reports a lower bound of its slack instead.
    ``escape``: returns where to look when no in-cell candidate keeps its slack ≥ 0 (module docstring);
    ``escape_from`` (M,) bool: the movers that may send the robot out of its cell (all if None),
    the others count in the cell only.
    """
    x = np.asarray(position_m, float).reshape(2)
    movers = np.asarray(movers_m, float).reshape(-1, 2)
    vel = np.asarray(velocities_mps, float).reshape(-1, 2)
    safe = np.asarray(safe_distances_m, float).reshape(-1)
    nominal_lin = np.asarray(linear_mps, float).reshape(2)
    buffer = float(params.slack_buffer_m)
    if len(movers):
        # Whatever path either takes at its speed, the distance over the horizon shrinks by at
        # most (|v_robot| + |v_mover|)·H·Δt (eq. 1 and 2 move the robot |v|·Δt a step): a mover
        # beyond its safe distance and the buffer by more than that leaves the nominal command
        # as it is, with this lower bound of its slack, and no path need be predicted.
        reach = (float(np.linalg.norm(nominal_lin)) + np.linalg.norm(vel, axis=1)) * (params.horizon_steps * params.dt_s)
        bound = float((np.linalg.norm(movers - x, axis=1) - safe - reach).min())
        if bound >= buffer:
            return EvadeResult(nominal_lin, float(angular_radps), False, bound)
    k = np.arange(1, params.horizon_steps + 1)
    paths_m = movers[:, None, :] + vel[:, None, :] * (k[None, :, None] * params.dt_s)  # (M, H, 2)

    movers_then = np.concatenate([movers[:, None, :], paths_m], axis=1)  # (M, H + 1, 2), now first

    def slack(robot_paths: np.ndarray, which: np.ndarray | None = None) -> np.ndarray:  # (K, H, 2) → (K,)
        robot_then = np.concatenate([np.broadcast_to(x, (len(robot_paths), 1, 2)), robot_paths], axis=1)
        then, margin = (movers_then, safe) if which is None else (movers_then[which], safe[which])
        rel = robot_then[:, None, :, :] - then[None, :, :, :]  # (K, M, H + 1, 2)
        return (_closest_per_step(rel) - margin[None, :, None]).min(axis=(1, 2))

    space = escape() if escape is not None else None  # what the robot knows besides the cell

    def held(robot_paths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # → admissible (K,), held paths
        if space is None:
            return np.ones(len(robot_paths), dtype=bool), robot_paths
        admissible, free = _clear_of_what_it_knows(x, robot_paths, space)
        return admissible, _held_paths(x, robot_paths, free)

    nominal = held(_paths(x, heading_rad, nominal_lin[None, :], np.array([angular_radps]), params))[1]
    nominal_slack = float(slack(nominal)[0]) if len(movers) else math.inf
    if nominal_slack >= buffer or cell.is_empty:
        return EvadeResult(nominal_lin, float(angular_radps), False, nominal_slack)
    lin, ang = _with_nominal(params, nominal_lin, angular_radps)
    admissible, paths = held(_paths(x, heading_rad, lin, ang, params))  # (K,), (K, H, 2)
    margin = slack(paths)
    # In the cell, and no nearer what the robot knows than its contact distance (or than now): a cell
    # whose obstacle inflation is scaled down (x̂ inside the full margin) lets a fast step run along
    # the wall into it.
    ok = _first_step_in_cell(cell, x, paths[:, 0, :]) & admissible
    ok[:2] = True  # the nominal command was checked against the cell by the controller; standing still moves nothing
    score = np.where(ok, np.minimum(margin, buffer), -np.inf)
    which = np.ones(len(movers), dtype=bool) if escape_from is None else np.asarray(escape_from, bool).reshape(-1)
    if space is not None and score.max() < 0.0 and which.any():
        against = slack(paths, which)
        inside = np.where(ok, against, -np.inf)  # the in-cell best against those movers alone
        if inside.max() < 0.0:
            outside = np.minimum(np.where(admissible, against, -np.inf), buffer)
            if outside.max() > inside.max() + 1e-9:
                score, margin = outside, np.minimum(margin, outside)
            best = max(inside.max(), outside.max())
            if best < 0.0 and space.bare_contact_m is not None:
                bare = dataclasses.replace(space, contact_m=np.asarray(space.bare_contact_m, float))
                raw = _paths(x, heading_rad, lin, ang, params)
                loose, free = _clear_of_what_it_knows(x, raw, bare)
                last = np.minimum(np.where(loose, slack(_held_paths(x, raw, free), which), -np.inf), buffer)
                if last.max() > best + 1e-9:
                    score, margin = last, np.minimum(slack(_held_paths(x, raw, free)), last)
    pick = _best_nearest_nominal(score, lin, ang, params)
    return EvadeResult(lin[pick].copy(), float(ang[pick]), pick != 0, float(margin[pick]), not bool(ok[pick]))


def _with_nominal(params: EvadeParams, nominal_lin: np.ndarray, angular_radps: float) -> tuple[np.ndarray, np.ndarray]:
    """Return the candidate commands with the nominal one first (index 0) and standing second."""
    lin, ang = _candidates(params)
    return np.vstack([nominal_lin, lin]), np.concatenate([[angular_radps], ang])


def _best_nearest_nominal(score: np.ndarray, lin: np.ndarray, ang: np.ndarray, params: EvadeParams) -> int:
    """Return the index of the best score; among the equally good, the one nearest the nominal command (index 0).

    Speed and turn are measured in units of their maxima."""
    best = np.flatnonzero(score >= score.max() - 1e-9)
    change = (np.linalg.norm(lin[best] - lin[0], axis=1) / params.max_speed_mps
              + np.abs(ang[best] - ang[0]) / max(params.max_turn_rate_radps, 1e-9))
    return int(best[np.argmin(change)])


def _held_paths(x: np.ndarray, paths: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Return the paths (K, H, 2) held at their last free position: the robot stands where it would touch what it knows.

    ``free`` (K, H): whether each step keeps off the bodies and stretches (``_clear_of_what_it_knows``).
    A full reverse into a wall one metre behind is then predicted as standing at the wall while
    the target comes on, not as the long run away the unobstructed path promises; and a nominal
    command straight at a wall, which the cell will stop at its margin, as standing there.
    """
    if free.all():
        return paths  # nothing to hold: the same positions
    k, h, _ = paths.shape
    blocked = np.where(free.all(axis=1), h, np.argmin(free, axis=1))  # first step not free, H if none
    held = np.minimum(np.arange(h)[None, :], (blocked - 1)[:, None])  # (K, H): the step whose position is kept
    return np.where((held >= 0)[:, :, None], paths[np.arange(k)[:, None], np.clip(held, 0, None)], x[None, None, :])


def _clear_of_what_it_knows(x: np.ndarray, paths: np.ndarray, escape: EscapeSpace) -> tuple[np.ndarray, np.ndarray]:
    """Return (K,) whether each first step is admissible and (K, H) whether each step is free of contact.

    Admissible: the first step ends no nearer a body than its contact distance plus its reach
    (or than now, if it is nearer already), on its own side of each teammate's bisector by half
    the contact distance (the teammate keeps to its side: it stays in its cell), and keeps off the
    stretches by their contact distance (or by the distance now). Free: each step keeps the bodies (standing) and the stretches at
    the same distances, without the reach.
    """
    k, h, _ = paths.shape
    first = paths[:, 0, :]
    admissible = np.ones(k, dtype=bool)
    free = np.ones((k, h), dtype=bool)
    if len(escape.bodies_m):
        bodies = np.asarray(escape.bodies_m, float).reshape(-1, 2)
        contact = np.asarray(escape.contact_m, float).reshape(-1)
        now = np.linalg.norm(bodies - x, axis=1)  # (B,)
        after = np.linalg.norm(first[:, None, :] - bodies[None, :, :], axis=2)  # (K, B)
        admissible &= (after >= np.minimum(contact + np.asarray(escape.reach_m, float), now)[None, :] - 1e-9).all(axis=1)
        if escape.teammate is not None and np.any(escape.teammate):
            # A teammate stays in its own cell, on its side of the bisector: the step keeps on this
            # side by half the contact distance (or goes no farther across than now).
            mates = np.asarray(escape.teammate, bool).reshape(-1) & (now > 1e-9)
            u = (bodies[mates] - x) / now[mates, None]
            side_now = 0.5 * now[mates]
            side = side_now[None, :] - (first - x) @ u.T  # (K, B'): the end's distance short of the bisector
            admissible &= (side >= np.minimum(0.5 * contact[mates], side_now)[None, :] - 1e-9).all(axis=1)
        along = np.linalg.norm(paths[:, :, None, :] - bodies[None, None, :, :], axis=3)  # (K, H, B)
        free &= (along >= np.minimum(contact, now)[None, None, :] - 1e-9).all(axis=2)
    if escape.obstacles is not None and not escape.obstacles.is_empty:
        walls, contact = escape.obstacles, float(escape.obstacle_contact_m)
        here = float(walls.distance(Point(x)))
        least = min(contact, here)
        # A step that stays within r of x stays at least here − r off the stretches (the triangle
        # inequality): only the steps that may come nearer than ``least`` need GEOS, and the
        # micrometre spares the answer any rounding of the two distances.
        reach = np.linalg.norm(paths - x, axis=2)  # (K, H): each step's end from x
        reach = np.maximum(reach, np.concatenate([np.zeros((k, 1)), reach[:, :-1]], axis=1))  # and its start
        clear = np.ones((k, h), dtype=bool)
        near = ~(here - reach >= least + 1e-6)  # NaN: near, GEOS decides
        if near.any():
            starts = np.concatenate([np.broadcast_to(x, (k, 1, 2)), paths[:, :-1, :]], axis=1)
            segments = shapely.linestrings(np.stack([starts[near], paths[near]], axis=1))  # each step's stretch
            clear[near] = shapely.distance(walls, segments) >= least - 1e-9
        admissible &= clear[:, 0]
        free &= clear
    return admissible, free


def step_out(
    position_m: np.ndarray,
    heading_rad: float | None,
    linear_mps: np.ndarray,
    angular_radps: float,
    margin: BaseGeometry,
    escape: EscapeSpace,
    params: EvadeParams,
) -> EvadeResult:
    """Return the least-bad step out of obstacle margins the cell leaves no way out of (``CellResult.trapped``).

    Beyond the paper. A robot inside an obstacle's full margin whose cell the teammates' bisectors
    squeeze to nothing stands, and the truth's drift (which its motion model does not know) carries
    it into the obstacle. Among the candidate commands whose step is admissible by what the robot
    knows (``_clear_of_what_it_knows``: the teammates' contact distances plus their reach, the
    stretches), it takes the one whose step ends least deep inside ``margin`` (outside counts as
    0), the one nearest its own command among equals; its own command if none is better.
    """
    x = np.asarray(position_m, float).reshape(2)
    nominal_lin = np.asarray(linear_mps, float).reshape(2)
    lin, ang = _with_nominal(params, nominal_lin, angular_radps)
    one = _paths(x, heading_rad, lin, ang, dataclasses.replace(params, horizon_steps=1))  # (K, 1, 2)
    ends = one[:, 0, :]
    depth = shapely.distance(margin.boundary, shapely.points(ends))
    score = np.where(shapely.contains_xy(margin, ends[:, 0], ends[:, 1]), -depth, 0.0)
    admissible, _ = _clear_of_what_it_knows(x, one, escape)
    admissible[0] = True  # the command the controller chose is the default
    score = np.where(admissible, score, -np.inf)
    if score[0] >= score.max() - 1e-9:
        return EvadeResult(nominal_lin, float(angular_radps), False, float(score[0]))
    pick = _best_nearest_nominal(score, lin, ang, params)
    return EvadeResult(lin[pick].copy(), float(ang[pick]), True, float(score[pick]), True)
