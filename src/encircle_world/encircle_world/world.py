"""The world: the truth of one run, stepped in lockstep (docs/architecture.md, docs/original_implementation.md §3).

One step k: ``sense()`` draws the GPS fixes, camera detections and link table of the truth at
t_k (cached, so a second call in the same step returns the same readings); ``apply(commands)``
saturates and integrates every live robot to t_{k+1} with process noise on the truth
(eq. 1–2, docs/original_implementation.md §11.1), moves the target to its position at t_{k+1} and the punctual
obstacles, advances the clock, computes the clearances and records the metrics.

Randomness: one Generator per entity and stream (``entity_rng``): "motion", "gps" and
"camera" per robot, "radio" once (entity 0), "obstacle" per punctual obstacle. A live robot
draws its process noise every step, moving or not; a failed robot draws nothing.
Robots start exactly at their scenario pose. A failed robot stops but stays a body: it is
detected, collidable, and has no radio links, until ``rejoin`` makes it live again (a
restarted robot process) from where it stands.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from encircle_msgs_py.records import Command, Detections, GpsFix, LinkTable
from encircle_msgs_py.scenario.model import Scenario
from encircle_msgs_py.scenario.noise import entity_rng, robot_noise

from .collisions import Clearance, clearances
from .dynamics import saturate_command, step_linear, step_unicycle, wrap_angle
from .metrics import MetricsRecorder
from .obstacles import ExtendedObstacles, PunctualObstacle
from .radio import link_table
from .sensors import camera_detections, gps_fix, sample_gaussian
from .target import TargetPath

_TIME_TOLERANCE_S = 1e-9


@dataclass(frozen=True)
class WorldTruth:
    """A snapshot of the truth at ``t_s`` (roster order for robots, id order for obstacles)."""

    t_s: float
    step: int
    robot_ids: tuple[int, ...]
    robot_positions_m: np.ndarray  # (N, 2)
    robot_headings_rad: np.ndarray  # (N,), NaN for linear robots
    target_m: np.ndarray  # (2,)
    obstacle_ids: tuple[int, ...]
    obstacle_positions_m: np.ndarray  # (M, 2)
    live_ids: frozenset[int]


class World:
    """The truth of one scenario run."""

    def __init__(self, scenario: Scenario) -> None:
        if not scenario.robots and scenario.robot_generator is not None:
            raise ValueError("scenario.robot_generator is not resolved: load the scenario with load_scenario")
        self.scenario = scenario
        self.dt_s = float(scenario.dt_s)
        self.step = 0
        self.robot_ids: tuple[int, ...] = scenario.robot_ids
        self._specs = [scenario.robot(i) for i in self.robot_ids]
        self._noise = {i: robot_noise(scenario, i) for i in self.robot_ids}
        self._noise_on_truth = scenario.noise.process_noise_on == "truth"
        seed = scenario.seed
        self._motion_rng = {i: entity_rng(seed, "motion", i) for i in self.robot_ids}
        self._gps_rng = {i: entity_rng(seed, "gps", i) for i in self.robot_ids}
        self._camera_rng = {i: entity_rng(seed, "camera", i) for i in self.robot_ids}
        self._radio_rng = entity_rng(seed, "radio", 0)
        self._positions = np.array([s.position_m for s in self._specs], dtype=float).reshape(-1, 2)
        self._headings = np.array(
            [wrap_angle(s.heading_rad) if s.dynamics == "unicycle" else math.nan for s in self._specs], dtype=float)
        self._radii = np.array([s.radius_m for s in self._specs], dtype=float)
        self._live: set[int] = set(self.robot_ids)
        self.target = TargetPath(scenario.target)
        self._target = self.target.position_at(0.0)
        self.extended = ExtendedObstacles.from_specs(scenario.extended_obstacles)
        self.obstacles = [
            PunctualObstacle(spec, entity_rng(seed, "obstacle", spec.id), scenario.map, self.extended)
            for spec in sorted(scenario.punctual_obstacles, key=lambda s: s.id)
        ]
        self._end_s = self._end_time_s()
        self.metrics = MetricsRecorder(scenario, initial_target_m=self._target)
        self.last_clearance: Clearance = self._clearance()
        self._sensed: tuple[int, tuple[dict[int, GpsFix], dict[int, Detections], LinkTable]] | None = None

    # -- state ---------------------------------------------------------------------------------

    @property
    def t_s(self) -> float:
        """Sim time of the current step, t_k = k·dt (rounded to 1e-12 s, so 3·0.1 is 0.3)."""
        return round(self.step * self.dt_s, 12)

    @property
    def live_ids(self) -> frozenset[int]:
        """The robots that have not failed."""
        return frozenset(self._live)

    @property
    def done(self) -> bool:
        """Whether the run has reached its end (``scenario.end``)."""
        return self.t_s >= self._end_s - _TIME_TOLERANCE_S * max(1.0, self._end_s)

    @property
    def end_s(self) -> float:
        """The simulated time at which the run ends (``scenario.end``)."""
        return self._end_s

    def _end_time_s(self) -> float:
        end = self.scenario.end
        if end.kind == "duration":
            if end.duration_s is None:
                raise ValueError("end.kind 'duration' needs end.duration_s")
            return float(end.duration_s)
        limit = self.target.duration_s
        if end.duration_s is not None:
            limit = min(limit, float(end.duration_s))
        if math.isinf(limit):
            raise ValueError("the target's path never ends (loop): set end.duration_s")
        return limit

    def truth(self) -> WorldTruth:
        """Return a snapshot of the current truth."""
        return WorldTruth(
            t_s=self.t_s,
            step=self.step,
            robot_ids=self.robot_ids,
            robot_positions_m=self._positions.copy(),
            robot_headings_rad=self._headings.copy(),
            target_m=self._target.copy(),
            obstacle_ids=tuple(o.id for o in self.obstacles),
            obstacle_positions_m=self._obstacle_positions(),
            live_ids=self.live_ids,
        )

    def _obstacle_positions(self) -> np.ndarray:
        return np.array([o.position for o in self.obstacles], dtype=float).reshape(-1, 2)

    def _position_map(self) -> dict[int, np.ndarray]:
        return {i: self._positions[k].copy() for k, i in enumerate(self.robot_ids)}

    # -- step ----------------------------------------------------------------------------------

    def sense(self) -> tuple[dict[int, GpsFix], dict[int, Detections], LinkTable]:
        """Return this step's GPS fixes, camera detections (live robots only) and link table."""
        if self._sensed is not None and self._sensed[0] == self.step:
            return self._live_only(*self._sensed[1])
        k, t = self.step, self.t_s
        obstacle_ids = tuple(o.id for o in self.obstacles)
        obstacle_positions = self._obstacle_positions()
        gps: dict[int, GpsFix] = {}
        detections: dict[int, Detections] = {}
        for n, i in enumerate(self.robot_ids):
            if i not in self._live:
                continue
            spec, noise = self._specs[n], self._noise[i]
            gps[i] = gps_fix(i, k, t, self._positions[n], noise.gps, self._gps_rng[i])
            heading = None if spec.dynamics == "linear" else float(self._headings[n])
            detections[i] = camera_detections(
                i, k, t, position_m=self._positions[n], heading_rad=heading, camera_range_m=spec.camera_range_m,
                covariance_m2=noise.camera, rng=self._camera_rng[i], robot_ids=self.robot_ids,
                robot_positions_m=self._positions, target_m=self._target, obstacle_ids=obstacle_ids,
                obstacle_positions_m=obstacle_positions, extended=self.extended,
                occlusion=self.scenario.camera.occlusion, sample_spacing_m=self.scenario.camera.sample_spacing_m)
        links = link_table(k, t, self._live, self._position_map(), {s.id: s.comm_range_m for s in self._specs},
                           self.scenario.radio.packet_loss, self._radio_rng)
        result = (gps, detections, links)
        self._sensed = (k, result)
        return result

    def apply(self, commands: Mapping[int, Command]) -> None:
        """Integrate every live robot with its command, then the target and obstacles; advance to k+1.

        A live robot without a command stands still (still drifting by its process noise); a
        failed robot's command is ignored; a command for an id not in the roster is an error.
        """
        unknown = set(commands) - set(self.robot_ids)
        if unknown:
            raise ValueError(f"commands for unknown robots {sorted(unknown)} (roster: {list(self.robot_ids)})")
        dt = self.dt_s
        for n, i in enumerate(self.robot_ids):
            if i not in self._live:
                continue
            spec = self._specs[n]
            cmd = commands.get(i)
            linear = np.zeros(2) if cmd is None else cmd.linear_mps
            angular = 0.0 if cmd is None else cmd.angular_radps
            v, w = saturate_command(spec, linear, angular)
            if cmd is not None:
                self.metrics.smoothness.record_turn(i, w)
            noise = None  # process_noise_on "estimate": the robot's EKF draws it (docs/original_implementation.md §4.2)
            if self._noise_on_truth:
                noise = sample_gaussian(self._motion_rng[i], self._noise[i].process)  # docs/original_implementation.md §11.1: on the truth
            if spec.dynamics == "linear":
                self._positions[n] = step_linear(self._positions[n], v, dt, noise)  # eq. 1
            else:
                self._positions[n], self._headings[n] = step_unicycle(
                    self._positions[n], float(self._headings[n]), float(v[0]), w, dt, noise)  # eq. 2
        k = self.step
        self.step += 1
        self._target = self.target.position_at(self.t_s)
        for obstacle in self.obstacles:
            obstacle.advance(dt)
        self.last_clearance = self._clearance()
        self.metrics.record(k, self.t_s, self._position_map(), self._target, self._live, self.last_clearance)

    def fail(self, robot_id: int) -> None:
        """Mark ``robot_id`` failed: it stops and stays a body (detected, collidable) until ``rejoin``."""
        if robot_id not in self.robot_ids:
            raise KeyError(f"no robot with id {robot_id} (roster: {list(self.robot_ids)})")
        if robot_id in self._live:
            self._live.discard(robot_id)
            self.metrics.mark_failed(robot_id, self.step)

    def rejoin(self, robot_id: int) -> None:
        """Make a failed ``robot_id`` live again from the next ``sense()`` on (it moves from where it stopped)."""
        if robot_id not in self.robot_ids:
            raise KeyError(f"no robot with id {robot_id} (roster: {list(self.robot_ids)})")
        if robot_id not in self._live:
            self._live.add(robot_id)
            self.metrics.mark_rejoined(robot_id, self.step)

    def _live_only(self, gps: dict[int, GpsFix], detections: dict[int, Detections],
                   links: LinkTable) -> tuple[dict[int, GpsFix], dict[int, Detections], LinkTable]:
        # A robot that failed after this step's sensing loses its readings and links.
        live = self._live
        kept = frozenset((s, r) for (s, r) in links.links if s in live and r in live)
        table = LinkTable(step=links.step, stamp_s=links.stamp_s,
                          robot_ids=tuple(i for i in links.robot_ids if i in live), links=kept)
        return ({i: g for i, g in gps.items() if i in live}, {i: d for i, d in detections.items() if i in live},
                table)

    def _clearance(self) -> Clearance:
        return clearances(
            self._positions, self._radii, self._target, self._obstacle_positions(), self.extended.polygons,
            robot_ids=self.robot_ids, punctual_ids=tuple(o.id for o in self.obstacles),
            extended_ids=self.extended.ids)
