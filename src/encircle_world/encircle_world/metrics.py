"""The paper's metrics (§V-E, eq. 23; docs/original_implementation.md §9) plus safety figures, and ``metrics.json``.

Per step k the world calls ``record`` once, after integrating, with the truth at t_{k+1}.
Pairing (``scenario.metrics.pairing``): ``same_time`` scores the robots at t_{k+1} against the
target at t_{k+1}; ``one_step_offset`` against the target at t_k, as the reference's tables
did (docs/original_implementation.md §3 snapshot aliasing, §11.14), for comparing with Tables II/III. Only live
robots are scored; a robot is no longer scored from the step it fails.

Definitions (T the true target, R the formation radius, ε its tolerance):

* err_dist_j = ‖x_j − T‖ − R (signed). μ/σ_distance over the steps with ‖x_j − T‖ ≤ R_c,j
  (``distance_filter`` "in_range", the paper's text) or over every step ("all", the tables).
* On-circle set S = {j : R − ε ≤ ‖x_j − T‖ ≤ R + ε} (eq. 17). If |S| ≥ 2, sort S by angle
  about T (counter-clockwise, ties by roster order); err_angle_j = Δ⁺ − Δ⁻ = (β − α) − (α − η)
  (eq. 23) with the counter-clockwise gaps to the successor and from the predecessor, each in
  (0, 2π] (a zero gap counts 2π): the controller's convention (docs/original_implementation.md §7.4), not the
  reference metric's shortest arcs (docs/original_implementation.md §11.14). With |S| = 2 both gaps are counter-clockwise, so
  the error is 2·Δ⁺ − 2π, zero only for antipodal robots. μ/σ_angle over the steps where
  j ∈ S and |S| ≥ 2.
* σ is the sample standard deviation (ddof = 1); a statistic without enough samples is NaN
  (JSON null), never a sentinel.
* time_to_encircle_s: the first recorded t at which every live robot is in S and, if |S| ≥ 2,
  max_j |err_angle_j| < ``encircle_spacing_threshold_rad``; null if never.
* Clearances (``collisions.py``): the minima over all recorded steps. ``collisions`` counts
  contact onsets: a contact (kind, robot, other) that persists over consecutive steps counts
  once; each onset is listed in ``collision_events``.

The ``metrics.json`` schema, every key with its meaning: docs/metrics.md (``SCHEMA_VERSION``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
from encircle_msgs_py.scenario.model import Scenario

from .collisions import Clearance
from .envelope import design_envelope
from .smoothness import SmoothnessRecorder

SCHEMA_VERSION = 1
_TWO_PI = 2.0 * math.pi


def spacing_errors(positions_m: np.ndarray, center_m: np.ndarray, radius_m: float,
                   tolerance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Return (on_circle (K,) bools, err_angle (K,) with NaN off the circle or when |S| < 2)."""
    rel = np.asarray(positions_m, dtype=float).reshape(-1, 2) - np.asarray(center_m, dtype=float)
    d = np.linalg.norm(rel, axis=1)
    on = (d >= radius_m - tolerance_m) & (d <= radius_m + tolerance_m)  # eq. 17
    err = np.full(len(rel), np.nan)
    idx = np.flatnonzero(on)
    if len(idx) >= 2:
        angle = np.mod(np.arctan2(rel[idx, 1], rel[idx, 0]), _TWO_PI)
        order = np.argsort(angle, kind="stable")
        a = angle[order]
        gap_plus = np.mod(np.roll(a, -1) - a, _TWO_PI)  # β − α, counter-clockwise
        gap_minus = np.mod(a - np.roll(a, 1), _TWO_PI)  # α − η, counter-clockwise
        gap_plus[gap_plus == 0.0] = _TWO_PI
        gap_minus[gap_minus == 0.0] = _TWO_PI
        err[idx[order]] = gap_plus - gap_minus  # eq. 23
    return on, err


class RunningMoments:
    """Count, mean and sample standard deviation of a stream, in constant memory (Welford's update).

    A run of any length keeps three numbers per statistic, not one sample per step (the soak's
    flat memory). Hand-written because numpy has no streaming moments; the figures agree with
    ``np.mean`` / ``np.std(ddof=1)`` of the same samples to rounding (tests/world/test_bounded_memory.py).
    """

    __slots__ = ("count", "_mean", "_m2")

    def __init__(self) -> None:
        self.count = 0
        self._mean = 0.0
        self._m2 = 0.0

    def add(self, value: float) -> None:
        self.count += 1
        delta = value - self._mean
        self._mean += delta / self.count
        self._m2 += delta * (value - self._mean)

    @property
    def mean(self) -> float:
        """The mean; NaN without samples."""
        return self._mean if self.count else math.nan

    @property
    def std(self) -> float:
        """The sample standard deviation (ddof = 1); NaN with fewer than two samples."""
        return math.sqrt(max(self._m2, 0.0) / (self.count - 1)) if self.count >= 2 else math.nan


def json_ready(obj):
    """Return ``obj`` with numpy scalars as Python numbers, NaN/inf as None, keys as str."""
    if isinstance(obj, Mapping):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(float(obj)) else None
    return obj


class MetricsRecorder:
    """Accumulate the per-step metrics of one run and summarise them."""

    def __init__(self, scenario: Scenario, initial_target_m: np.ndarray | None = None) -> None:
        self.scenario = scenario
        self.robot_ids = scenario.robot_ids
        self._radius = float(scenario.formation.radius_m)
        self._tolerance = float(scenario.formation.tolerance)
        self._threshold = float(scenario.metrics.encircle_spacing_threshold_rad)
        self._pairing = scenario.metrics.pairing
        self._filter = scenario.metrics.distance_filter
        self._specs = {i: scenario.robot(i) for i in self.robot_ids}
        self._prev_target = None if initial_target_m is None else np.asarray(initial_target_m, float).copy()
        self._dist = {i: RunningMoments() for i in self.robot_ids}
        self._angle = {i: RunningMoments() for i in self.robot_ids}
        self._in_range = dict.fromkeys(self.robot_ids, 0)
        self._on_circle = dict.fromkeys(self.robot_ids, 0)
        self._steps = 0
        self._last_t_s = 0.0
        self._time_to_encircle: float | None = None
        self._min = {"all": math.inf, "robot": math.inf, "obstacle": math.inf}
        self._active: set[tuple[str, int, int]] = set()
        self._events: list[dict] = []
        self._failed: list[dict] = []
        self._rejoined: list[dict] = []
        self._live_at_end: set[int] = set(self.robot_ids)
        self.smoothness = SmoothnessRecorder({i: self._specs[i].dynamics for i in self.robot_ids},
                                             {i: self._specs[i].max_turn_rate_radps for i in self.robot_ids},
                                             scenario.dt_s)

    def mark_failed(self, robot_id: int, step: int) -> None:
        """Note that ``robot_id`` failed at ``step`` (listed in ``failed_robots``)."""
        self._failed.append({"robot_id": int(robot_id), "step": int(step)})
        self._live_at_end.discard(int(robot_id))

    def mark_rejoined(self, robot_id: int, step: int) -> None:
        """Note that a failed ``robot_id`` is live again from ``step`` (listed in ``rejoined_robots``)."""
        self._rejoined.append({"robot_id": int(robot_id), "step": int(step)})
        self._live_at_end.add(int(robot_id))

    def record(self, step: int, t_s: float, robot_positions: Mapping[int, np.ndarray], target_position: np.ndarray,
               live_ids: Iterable[int], clearance: Clearance | None) -> None:
        """Score step ``step``: robot truth and target at ``t_s`` (t_{k+1}), plus its clearances."""
        target_now = np.asarray(target_position, dtype=float).copy()
        target = target_now if self._pairing == "same_time" else self._prev_target
        self._prev_target = target_now
        self._steps += 1
        self._last_t_s = float(t_s)
        if target is not None:
            self._score(float(t_s), robot_positions, target, live_ids)
        if clearance is not None:
            self._record_clearance(step, float(t_s), clearance)

    def _score(self, t_s: float, robot_positions: Mapping[int, np.ndarray], target: np.ndarray,
               live_ids: Iterable[int]) -> None:
        ids = [i for i in sorted(set(live_ids)) if i in self._dist and i in robot_positions]
        if not ids:
            return
        x = np.array([np.asarray(robot_positions[i], dtype=float).reshape(2) for i in ids])
        d = np.linalg.norm(x - target, axis=1)
        on, err_angle = spacing_errors(x, target, self._radius, self._tolerance)
        for k, i in enumerate(ids):
            in_range = d[k] <= self._specs[i].comm_range_m  # paper §V-E: target within R_c
            self._in_range[i] += int(in_range)
            if in_range or self._filter == "all":
                self._dist[i].add(float(d[k] - self._radius))
            if on[k]:
                self._on_circle[i] += 1
            if not math.isnan(err_angle[k]):
                self._angle[i].add(float(err_angle[k]))
        if self._time_to_encircle is None and on.all():
            if on.sum() < 2 or float(np.max(np.abs(err_angle))) < self._threshold:
                self._time_to_encircle = t_s

    def _record_clearance(self, step: int, t_s: float, clearance: Clearance) -> None:
        self._min["all"] = min(self._min["all"], clearance.min_clearance_m)
        self._min["robot"] = min(self._min["robot"], clearance.min_robot_clearance_m)
        self._min["obstacle"] = min(self._min["obstacle"], clearance.min_obstacle_clearance_m)
        active = {e.key for e in clearance.events}
        for e in clearance.events:
            if e.key not in self._active:  # a new contact, not one that persists
                self._events.append({"step": int(step), "t_s": t_s, "kind": e.kind, "robot_id": int(e.robot_id),
                                     "other_id": int(e.other_id), "clearance_m": float(e.clearance_m)})
        self._active = active

    def summary(self) -> dict:
        """Return the metrics.json content (schema: docs/metrics.md)."""
        s = self.scenario
        robots = {
            str(i): {
                "dynamics": self._specs[i].dynamics,
                "mu_distance": self._dist[i].mean,
                "sigma_distance": self._dist[i].std,
                "mu_angle": self._angle[i].mean,
                "sigma_angle": self._angle[i].std,
                "steps_in_range": self._in_range[i],
                "steps_on_circle": self._on_circle[i],
            }
            for i in self.robot_ids
        }
        for i, figures in self.smoothness.summary(self._last_t_s).items():  # smoothness.py
            robots[i].update(figures)
        return {
            "schema_version": SCHEMA_VERSION,
            "scenario": s.name,
            "seed": int(s.seed),
            "steps": self._steps,
            "duration_s": self._last_t_s,
            "noise_convention": s.noise.convention,
            "process_noise_on": s.noise.process_noise_on,
            "pairing": self._pairing,
            "distance_filter": self._filter,
            "collisions": len(self._events),
            "collision_events": list(self._events),
            "min_clearance_m": self._min["all"],
            "min_robot_clearance_m": self._min["robot"],
            "min_obstacle_clearance_m": self._min["obstacle"],
            "time_to_encircle_s": self._time_to_encircle,
            "failed_robots": list(self._failed),
            "rejoined_robots": list(self._rejoined),
            "live_at_end": sorted(self._live_at_end),
            "design_envelope": design_envelope(s),
            "robots": robots,
        }

    def write_json(self, path: str | Path) -> None:
        """Write the summary to ``path`` (NaN/inf as null, sorted keys, indent 2)."""
        text = json.dumps(json_ready(self.summary()), sort_keys=True, indent=2, allow_nan=False)
        Path(path).write_text(text + "\n")


# -- losing and finding the target, and the encircled share (the benchmark's per-robot figures) ---------------

SEARCH_MODE = "search"
INACTIVE_MODES = frozenset({"failed", "stopped"})
REACQUIRE_GOAL_S = 15.0
"""Issue 14's goal: a loss event counts as found again quickly if the robot reacquires within this."""


def loss_metrics(modes: Sequence[Sequence[str]], robot_ids: Sequence[int], dt_s: float) -> dict[int, dict]:
    """Return per robot its ``lost_share``, ``loss_events`` and ``reacquire_s`` from its own reported modes.

    What the robot itself knows decides: it is lost while its planner is in ``search`` mode, i.e.
    from the step its fused target covariance exceeds ``planner.lost_threshold_m2`` (no
    detection of its own and none in the packets its radio delivered for a few steps) until it
    falls below ``planner.found_threshold_m2`` (docs/metrics.md). Before its first non-search
    step the robot has not acquired the target yet: that is not a loss. A loss event starts at
    a step in ``search`` that follows a step in another live mode; its ``reacquire_s`` is the
    time to the first later step not in ``search`` ((steps) · dt), null if the run ends first.
    ``lost_share``: search steps over the robot's live steps from its first acquisition (null
    if it never acquired). Steps ``failed`` or ``stopped`` count in neither.
    ``modes[k][n]`` is robot ``robot_ids[n]``'s mode at step k (``HarnessResult.modes``).
    """
    out: dict[int, dict] = {}
    for n, robot_id in enumerate(robot_ids):
        column = [row[n] for row in modes]
        acquired, live_steps, lost_steps = False, 0, 0
        events: list[dict] = []
        onset: int | None = None
        previous = None
        for k, mode in enumerate(column):
            if mode in INACTIVE_MODES:
                continue
            lost = mode == SEARCH_MODE
            if not acquired and not lost:
                acquired = True
            if acquired:
                live_steps += 1
                lost_steps += int(lost)
                if lost and previous is not None and previous != SEARCH_MODE and onset is None:
                    onset = k
                elif not lost and onset is not None:
                    events.append({"t_s": onset * dt_s, "reacquire_s": (k - onset) * dt_s})
                    onset = None
            previous = mode
        if onset is not None:
            events.append({"t_s": onset * dt_s, "reacquire_s": None})
        out[int(robot_id)] = {
            "lost_share": lost_steps / live_steps if live_steps else math.nan,
            "loss_events": events,
            "reacquire_s": [e["reacquire_s"] for e in events],
        }
    return out


def add_loss_metrics(summary: dict, modes: Sequence[Sequence[str]], robot_ids: Sequence[int], dt_s: float) -> dict:
    """Return ``summary`` (a metrics.json dict) with ``loss_metrics`` merged into its ``robots`` entries."""
    per_robot = loss_metrics(modes, robot_ids, dt_s)
    robots = {key: {**value, **per_robot.get(int(key), {})} for key, value in summary["robots"].items()}
    return {**summary, "robots": robots}


def encircled_share(positions_m: np.ndarray, target_m: np.ndarray, live: np.ndarray, radius_m: float,
                    tolerance_m: float, threshold_rad: float) -> float:
    """Return the share of steps, from the first encirclement on, with the team encircling the target.

    A step is encircled when every live robot is within ±ε of the circle (eq. 17) and, with two
    or more, every spacing error |err_angle| (eq. 23) is below ``metrics.encircle_spacing_threshold_rad``:
    the definition of ``time_to_encircle_s``. Counted from the first such step to the last step;
    NaN if never. ``positions_m`` (T, N, 2), ``target_m`` (T, 2), ``live`` (T, N) bools.
    """
    ok = np.zeros(len(positions_m), dtype=bool)
    for k in range(len(positions_m)):
        x = positions_m[k][live[k]]
        if len(x) == 0:
            continue
        on, err = spacing_errors(x, target_m[k], radius_m, tolerance_m)
        ok[k] = bool(on.all()) and (len(x) < 2 or float(np.max(np.abs(err))) < threshold_rad)
    hits = np.flatnonzero(ok)
    return float(ok[hits[0]:].mean()) if hits.size else math.nan
