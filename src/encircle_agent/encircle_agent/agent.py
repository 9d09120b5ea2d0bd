"""One robot's mind through one lockstep step: EKF → consensus → safe cell → plan → command.

The step is split in three calls so that the same object runs in the in-process harness
(which drives every robot's consensus rounds in lockstep) and in the ROS robot node (which
drives them from its subscriptions):

1. ``begin_step`` — EKF predict with the last command and GPS update, project the camera's
   detections into the map frame, form the local information and start the consensus;
2. ``consensus_packet`` / ``consensus_absorb`` — once per round, until ``consensus_finished``;
3. ``finish_step`` — safe cell, planner and controller; returns the command and a report.

The agent is built from its own configuration only (``encircle_msgs_py.robot_config``: its
body, noise, random streams, the team manifest, the mission and the design bounds) and sees
only its own command, GPS fix, detections and what its radio delivered.
Each round it is handed the packets delivered to it, never a link table nor whom its own
packets reached (docs/radio.md). It learns that a teammate is gone only by no longer hearing or
seeing it (``planner.teammate_timeout_steps``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from encircle_msgs_py.records import (
    TARGET_ID,
    AgentReport,
    BoundaryStretch,
    Command,
    ConsensusPacket,
    Detection,
    Detections,
    Estimate,
    FloodPacket,
    GpsFix,
    TargetEstimate,
)
from encircle_msgs_py.robot_config import RobotConfig
from encircle_msgs_py.scenario.noise import sample_gaussian
import shapely
from shapely.geometry import Point, Polygon

from .cell import CellResult, Generator, ObstacleShape, build_cell, coverage_radius, obstacle_geometry
from .cell_bounds import CellBounds
from .consensus import Belief, Fused, WlsConsensus, run_team_rounds
from .control import linear_velocity, unicycle_arc_velocity, unicycle_velocity
from .detour import Barriers, Detour, detour_clearance
from .ekf import command_input, make_estimator
from .evade import EscapeSpace, EvadeParams, check_command, step_out
from .flooding import FloodingConsensus
from .outlines import BoundaryMemory
from .planner import Planner
from .relative import Projection, project_points, rotation
from .search import SearchGuide
from .spectrum import largest_eigenvalue
from .tracking import MoverFit, ObstacleTracker

STAGES: tuple[str, ...] = ("ekf", "consensus", "cell", "planning", "control")
"""The stages of ``Agent.stage_s``: wall seconds spent in each during the current step."""


@dataclass(frozen=True)
class StepDiagnostics:
    """What the agent computed in a step, beyond its report (for plots and tests)."""

    cell: CellResult
    fused: Fused
    measured_ids: tuple[int, ...]


class Agent:
    """The pure-core robot: owns its estimator, belief, consensus, planner and controller."""

    def __init__(self, config: RobotConfig) -> None:
        self.config = config
        mission = config.mission
        self.robot_id = robot_id = config.robot_id
        self.spec = config.robot
        self.roster = config.team.ids
        self._teammates = {r.id: r for r in config.team.robots if r.id != robot_id}
        self.dt_s = mission.dt_s
        self.noise = config.noise.matrices()
        # The raw and body-only cells (Fig. 6) cost two extra cell builds; off unless asked.
        self.keep_cell_diagnostics = False
        self.unicycle = self.spec.dynamics == "unicycle"
        self.flooding = mission.consensus.method == "flooding"
        self._consensus: WlsConsensus | FloodingConsensus = (
            FloodingConsensus(robot_id, self.roster, mission.consensus) if self.flooding
            else WlsConsensus(robot_id, self.roster, mission.consensus))
        # The target's true speed is the world's: the robot bounds it by the user's design bound.
        self._target_speed_mps = config.design.assumed_target_max_speed_mps
        # The design bound on a point obstacle's speed (what the robot may assume, not what it is).
        self._obstacle_max_speed_mps = config.design.assumed_obstacle_max_speed_mps
        # The cell's parameters, the truth's drift margins and which estimates bound the cell (cell_bounds.py).
        self._bounds = CellBounds(config, self.noise)
        self._cell_params = self._bounds.params
        self._drift_full = self._bounds.drift_full
        self._arc_horizon = max(1, int(round(mission.control.unicycle_arc_horizon_s / self.dt_s)))
        horizon = int(round(mission.control.target_avoidance_horizon_s / self.dt_s))
        if horizon > 0:
            # A unicycle side-on to a mover's path gets out of it only after turning its axis, up
            # to a quarter turn: a horizon shorter than that sees no way out until none is left.
            horizon += self._bounds.turn_steps() - 1
        self._evade = EvadeParams(self.unicycle, self.spec.max_speed_mps, self.spec.max_turn_rate_radps,
                                  self.dt_s, horizon, self._target_speed_mps * self.dt_s) if horizon > 0 else None
        self.reset()

    # -- life cycle -------------------------------------------------------------------------

    def reset(self) -> None:
        """Start from the prior: the configured start pose with P0 = I, nothing known of the others."""
        mission = self.config.mission
        self.estimator = make_estimator(
            self.spec.dynamics,
            np.asarray(self.spec.position_m, dtype=float),
            self.spec.heading_rad,
            self.noise,
            mission.noise.heading_prior_sigma_rad,
        )
        self.belief = Belief(self.roster, mission.consensus)
        self.planner = Planner(
            mission.planner,
            mission.formation,
            self.spec.comm_range_m,
            self.config.random_streams.planner.generator(),
        )
        self._search = (SearchGuide(self.dt_s, mission.planner.found_threshold_m2, self._target_speed_mps,
                                    self.spec.comm_range_m, self.spec.camera_range_m,
                                    mission.consensus.unseen_target_inflation)
                        if mission.planner.search_method == "predicted" else None)
        # One per goal that can hide behind an obstacle: each keeps the side it chose (detour.py).
        self._detours = (Detour(), Detour()) if mission.planner.detour else None
        self.last_command: Command | None = None
        self._estimate_rng = self.config.random_streams.estimate_motion.generator()
        heading_drift = float(self._drift_full[2, 2]) if self.unicycle else 0.0
        self._outlines = BoundaryMemory(self.unicycle, mission.cell.outline_memory_steps,
                                        self._drift_full[:2, :2], heading_drift)
        self._tracker = ObstacleTracker(self.unicycle, self.dt_s, self._obstacle_max_speed_mps,
                                        self._drift_full[:2, :2], heading_drift)
        # Obstacles seen moving this step, by the robot's own track label: z, C (map frame) and
        # the velocity in the map frame (for the evasion check).
        self._moving_obstacles: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._target_fit = MoverFit(self.dt_s)  # the target's velocity from its fused estimates
        self.dropped: list[str] = []  # this step's detections and stretches left out, and why
        self.step = -1
        self.stamp_s = 0.0
        self._measured: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._seen: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # robots and target: z, C relative to x̂
        self._seen_target_camera: np.ndarray | None = None
        self._obstacle_generators: list[Generator] = []
        self._obstacle_shapes: list[ObstacleShape] = []
        # Per roster robot (ascending): the last step its packet was heard (by this robot or,
        # relayed, by the team) and the last step this robot's camera saw it; −1: never.
        self._heard_steps = np.full(len(self.roster), -1.0)
        self._seen_steps = np.full(len(self.roster), -1.0)
        self._first_step: int | None = None  # every teammate counts as alive for a timeout from here
        self._fault = ""  # why this step's estimate cannot be trusted ("" when it can)
        self._last_heading = self.estimator.heading  # the last finite heading, for a restart
        self._started = False
        self.diagnostics: StepDiagnostics | None = None
        self.stage_s: dict[str, float] = dict.fromkeys(STAGES, 0.0)
        self.clock = time.perf_counter  # of stage_s; a node under CPU contention may use time.thread_time
        self._joined_mid_run = False
        self.hold_steps = 0  # steps left to stand still (a robot that joined a run in progress)

    def join_mid_run(self, hold_steps: int) -> None:
        """Prepare to join a run in progress (a restarted robot) from the prior, before the first step.

        The EKF starts from the prior (its configured start pose, P0) wherever the robot now is, so the
        robot stands still for ``hold_steps`` steps while its GPS updates pull the estimate to
        where it is; its first consensus has no warm-up rounds (the team has none to match).
        """
        if self._started:
            raise ValueError(f"robot {self.robot_id}: join_mid_run after the first step")
        self._joined_mid_run = True
        self.hold_steps = max(0, int(hold_steps))

    # -- 1. sensing and local information ----------------------------------------------------

    def begin_step(self, step: int, stamp_s: float, gps: GpsFix | None,
                   detections: Detections | None) -> None:
        """Run the EKF, project the detections and start this step's consensus."""
        if self._started and step <= self.step:
            raise ValueError(f"robot {self.robot_id}: step {step} does not follow step {self.step}")
        t0 = self.clock()
        self.stage_s = dict.fromkeys(STAGES, 0.0)
        if gps is not None and not (np.all(np.isfinite(gps.position_m)) and np.all(np.isfinite(gps.covariance_m2))):
            gps = None  # a fix that is not a number is no fix (the codecs never deliver one)
        if self._started:
            disturbance = None
            if self.config.mission.noise.process_noise_on == "estimate":  # docs/original_implementation.md §4.2
                disturbance = sample_gaussian(self._estimate_rng, self.noise.process)
            self.estimator.predict(self.last_command, self.dt_s, disturbance)
            u = command_input(self.spec.dynamics, self.last_command, self.dt_s)
            self._outlines.move(u)
            self._tracker.move(u)
        if gps is not None and self.estimator.is_finite():
            self.estimator.update_gps(gps)
        self._fault = self._check_estimator(gps)
        self.step, self.stamp_s = step, stamp_s
        if self._first_step is None:
            self._first_step = step
        position = self.estimator.position
        heading = self.estimator.heading
        cov = self.estimator.covariance
        self._measured = {}
        self._seen = {}
        self._seen_target_camera = None  # the target's detection seen from x̂ (no heading part)
        self._moving_obstacles = {}
        self._obstacle_generators = []
        self._obstacle_shapes = []
        self.dropped = [] if detections is None else [f"stretch dropped by the decoder: {r}" for r in detections.dropped]
        lost = bool(self._fault) and not self.estimator.is_finite()
        own_frame = "body" if self.unicycle else "map"
        obstacles: list[tuple[Detection, np.ndarray, np.ndarray]] = []
        proj = Projection(position, heading, cov)  # this step's detections, all seen from (x̂, θ̂, P)
        items = []
        for det in detections.items if detections is not None and not lost else ():
            if det.frame != own_frame:
                self.dropped.append(f"{det.kind} detection in frame {det.frame!r}, not this robot's {own_frame!r}")
            else:
                items.append(det)
        zs, cs, rels = proj.detections(items) if items else ((), (), ())
        finite = (np.isfinite(zs).all(axis=1) & np.isfinite(cs).all(axis=(1, 2))).tolist() if items else ()
        for det, z, c, c_rel, ok in zip(items, zs, cs, rels, finite):
            if not ok:
                self.dropped.append(f"{det.kind} detection not a number")
                continue
            if det.kind == "obstacle":
                obstacles.append((det, z, c))
            elif det.kind == "robot" and det.entity_id in self.roster and det.entity_id != self.robot_id:
                self._measured[det.entity_id] = (z, c)
                self._seen[det.entity_id] = (z, c_rel)
            elif det.kind == "target":
                self._measured[TARGET_ID] = (z, c)
                self._seen[TARGET_ID] = (z, c_rel)
                # The robot's own drift is the cell's to keep (CellParams.drift_margin_m), not the covariance's.
                self._seen_target_camera = proj.camera_in_map(det.covariance_m2, det.frame)
            else:
                self.dropped.append(f"{det.kind} {det.entity_id}: not in the roster")
        self._add_obstacles(obstacles, position, heading, cov, proj)
        stretches = [st for st in (detections.stretches if detections is not None and not lost else ())
                     if self._stretch_usable(st, own_frame)]
        if stretches:
            camera_cov = stretches[0].covariance_m2
            same = [st for st in stretches if np.array_equal(st.covariance_m2, camera_cov)]
            if len(same) < len(stretches):
                self.dropped.append(f"{len(stretches) - len(same)} stretch(es) with another camera covariance")
            fused = self._outlines.fuse([st.points_m for st in same], camera_cov)
            for st, pts in zip(same, fused, strict=True):
                points, _ = project_points(pts, st.frame, position, heading, cov, st.covariance_m2)
                self._obstacle_shapes.append(ObstacleShape(points, proj.camera_in_map(st.covariance_m2, st.frame)))
        else:
            self._outlines.fuse([], np.eye(2))
        self._saw_teammates(step)
        t1 = self.clock()
        self.stage_s["ekf"] = t1 - t0
        own_position, own_cov = position, self.estimator.position_covariance
        if lost:  # tell the others nothing of itself rather than a non-finite block
            own_position, own_cov = np.zeros(2), self.config.mission.consensus.saturation_m2 * np.eye(2)
        if self.flooding:
            idx, F, a = self.belief.measured(self.robot_id, own_position, own_cov, self._measured)
            self._consensus.start(step, [self.belief.entity_ids[k] for k in idx.tolist()], F, a,
                                  self.belief.stale())
            self._started = True
            self.stage_s["consensus"] += self.clock() - t1
            return
        F, a = self.belief.local(self.robot_id, own_position, own_cov, self._measured)
        rounds = self.config.mission.consensus.rounds
        if not self._started and not self._joined_mid_run:
            # docs/original_implementation.md §3: a warm-up of consensus before the first motion; here as extra
            # rounds of the first step's consensus.
            rounds += self.config.mission.consensus.warmup_rounds
        self._consensus.start(step, F, a, rounds, heard_steps=self._heard_steps)
        self._started = True
        self.stage_s["consensus"] += self.clock() - t1

    def _stretch_usable(self, stretch: BoundaryStretch, own_frame: str) -> bool:
        """Return whether a boundary stretch can enter the cell; note why not in ``dropped``."""
        pts = np.asarray(stretch.points_m, dtype=float)
        if stretch.frame != own_frame:
            self.dropped.append(f"stretch in frame {stretch.frame!r}, not this robot's {own_frame!r}")
        elif pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            self.dropped.append(f"stretch of shape {pts.shape}: need (S ≥ 2, 2) points")
        elif not (np.all(np.isfinite(pts)) and np.all(np.isfinite(stretch.covariance_m2))):
            self.dropped.append("stretch not a number")
        else:
            return True
        return False

    def _add_obstacles(self, detections: Sequence[tuple[Detection, np.ndarray, np.ndarray]],
                       position: np.ndarray, heading: float | None, cov: np.ndarray, proj: Projection) -> None:
        """Track this step's point-obstacle detections (tracking.py) and make them the cell's generators.

        ``detections``: each with its projection (z, C) from ``proj``.

        Each detection's generator is compensated by the step of the speed its track cannot rule
        out (the design bound v_max,obs for a mover or a new track, §11.8); one it has seen move
        also enters the evasion check with its tracked velocity.
        """
        if not detections:
            self._tracker.update(np.zeros((0, 2)), np.eye(2))
            return
        rel = np.array([np.asarray(d.relative_position_m, dtype=float) for d, _, _ in detections])
        # One camera: every detection carries the same covariance; the tracker takes the largest.
        R = max((np.asarray(d.covariance_m2, dtype=float) for d, _, _ in detections), key=lambda c: float(np.trace(c)))
        tracked = self._tracker.update(rel, R)
        for (det, z, c), info in zip(detections, tracked, strict=True):
            relative = self._cell_params.obstacle_uncertainty_m is not None
            if relative:  # cell.obstacle_margin: relative, as the outlines (see CellBounds.seen_from_here)
                c = self._bounds.seen_from_here(det.covariance_m2, det.frame, heading, proj)
            self._obstacle_generators.append(
                Generator(z, c, "obstacle", max_step_m=info.speed_bound_mps * self.dt_s, relative=relative))
            if info.confirmed_mover:
                velocity = info.velocity if heading is None else rotation(heading) @ info.velocity
                self._moving_obstacles[info.track_id] = (z, c, velocity)

    def _check_estimator(self, gps: GpsFix | None) -> str:
        """Return why the EKF cannot be trusted this step ("" if it can); restart it if it is not finite.

        A non-finite state or covariance restarts from the GPS fix (position = the fix, the
        last finite heading, P0 as at the start); without a fix it stays unknown and the robot
        stops until one arrives.
        """
        if self.estimator.is_finite():
            if self.estimator.heading is not None:
                self._last_heading = self.estimator.heading
            return ""
        if gps is None:
            return "non-finite estimate and no GPS fix: stopping"
        self.estimator.reset(np.asarray(gps.position_m, dtype=float), self._last_heading)
        return "non-finite estimate: stopping; EKF restarted from the GPS fix"

    # -- 2. consensus rounds --------------------------------------------------------------------

    @property
    def consensus_finished(self) -> bool:
        return self._consensus.finished

    @property
    def consensus_round(self) -> int:
        return self._consensus.rounds_done

    @property
    def consensus(self) -> WlsConsensus | FloodingConsensus:
        """This step's consensus (the harness may run a whole team's rounds on it at once)."""
        return self._consensus

    def consensus_packet(self) -> ConsensusPacket | FloodPacket | None:
        """Return this round's outgoing packet (None once finished; a flooding done packet finishes)."""
        t0 = self.clock()
        packet = self._consensus.packet()
        self.stage_s["consensus"] += self.clock() - t0
        return packet

    def consensus_absorb(self, packets: Mapping[int, ConsensusPacket | FloodPacket]) -> None:
        """Advance the consensus by one round with the packets the radio delivered."""
        t0 = self.clock()
        self._consensus.absorb(packets)
        self.stage_s["consensus"] += self.clock() - t0

    @property
    def neighbours(self) -> tuple[int, ...]:
        """The robots whose packets the radio delivered this step, ascending."""
        return self._consensus.heard

    def _saw_teammates(self, step: int) -> None:
        """Note the teammates the camera saw this step (liveness: seen counts as heard)."""
        for j in self._measured:
            if j != TARGET_ID:
                self._seen_steps[self.roster.index(j)] = step

    def _heard_this_step(self) -> None:
        """Keep this step's evidence of who is on the air from the finished consensus.

        Averaging: the last-heard steps the packets carried, merged by max. Flooding: every
        origin whose record of this step reached this robot was on the air this step.
        """
        if self.flooding:
            for o in self._consensus.known_origins:
                self._heard_steps[self.roster.index(o)] = self.step
        else:
            self._heard_steps = np.maximum(self._heard_steps, self._consensus.heard_steps)

    @property
    def teammates_alive(self) -> tuple[int, ...]:
        """The teammates heard or seen within ``planner.teammate_timeout_steps`` (self excluded)."""
        timeout = self.config.mission.planner.teammate_timeout_steps
        since = float(self._first_step if self._first_step is not None else self.step)
        last = np.maximum(np.maximum(self._heard_steps, self._seen_steps), since)
        return tuple(j for j, t in zip(self.roster, last, strict=True)
                     if j != self.robot_id and self.step - t <= timeout)

    # -- 3. cell, plan, command -------------------------------------------------------------

    def finish_step(self) -> tuple[Command, AgentReport]:
        """Build the safe cell, plan the goal and compute the command for this step."""
        t0 = self.clock()
        fused = self._consensus.result()
        self.belief.store(fused)
        self._heard_this_step()
        t1 = self.clock()
        self.stage_s["consensus"] += t1 - t0
        position = self.estimator.position
        heading = self.estimator.heading
        pos_cov = self.estimator.position_covariance
        index = {eid: k for k, eid in enumerate(fused.entity_ids)}
        target_pos = fused.positions[index[TARGET_ID]]
        target_cov = fused.covariances[index[TARGET_ID]]
        live = set(self.teammates_alive)
        fault = self._fault
        if not fault and not (self.estimator.is_finite() and np.all(np.isfinite(target_pos))
                              and np.all(np.isfinite(target_cov))):
            fault = "non-finite estimate: stopping"
        if fault:
            return self._stop(fused, fault, t1)

        generators = list(self._obstacle_generators)
        visible_robots = set(self.neighbours) | {j for j in self._measured if j != TARGET_ID}
        lam_p = self._bounds.pull(pos_cov)  # λ_P of this step, for every generator
        positions, covariances = fused.positions, fused.covariances
        for j in sorted(visible_robots):
            k = index[j]
            self._bounds.bound_by(generators, self._seen.get(j), positions[k], covariances[k], "robot",
                                  position, pos_cov, lam_p=lam_p)
        target_bounds = False
        if TARGET_ID in self._measured or _known(target_cov, self.config.mission.planner.lost_threshold_m2):
            if np.linalg.norm(target_pos - position) <= self.spec.comm_range_m:
                target_bounds = True
                self._bounds.bound_by(generators, self._seen.get(TARGET_ID), target_pos, target_cov, "target",
                                      position, pos_cov, self._target_speed_mps * self.dt_s,
                                      self._seen_target_camera if TARGET_ID in self._seen else None, lam_p=lam_p)
        movers = {}
        if target_bounds:
            movers[TARGET_ID] = (target_pos, _sigma(target_cov), self._target_speed_mps)
        self._target_fit.add(self.step, movers)
        cell = build_cell(position, pos_cov, generators, self._obstacle_shapes, self._cell_params,
                          with_diagnostics=self.keep_cell_diagnostics)
        t2 = self.clock()
        self.stage_s["cell"] = t2 - t1
        t3 = t2

        spacing = {}
        for j in self.roster:
            if j == self.robot_id or j not in live:
                continue
            k = index[j]
            spacing[j] = (fused.positions[k], fused.covariances[k])
        reason = cell.reason if cell.fallback else ""
        if self.hold_steps > 0:
            self.hold_steps -= 1
            mode, goal = "stopped", position.copy()
            linear, angular = np.zeros(2), 0.0
            reason = f"re-localising after a restart ({self.hold_steps} steps left)"
        else:
            search_point = self._search_point(target_pos, target_cov, position, spacing)
            target_via = None
            if self._detours is not None:
                target_via, search_via = self._around_obstacles(position, target_pos, search_point)
                search_point = search_via if search_via is not None else search_point
            plan = self.planner.plan(position, cell.polygon, target_pos, target_cov, spacing, cell.retreat,
                                     search_point, target_via)
            mode, goal = plan.mode, plan.goal_m
            t3 = self.clock()
            self.stage_s["planning"] = t3 - t2
            kp = self.config.mission.kp_per_s
            control = self.config.mission.control
            if self.unicycle and control.unicycle_controller == "arc":
                # The goal rides with the target in keep and reach: its fitted velocity (tracking.py).
                goal_velocity = self._target_fit.velocities.get(TARGET_ID, np.zeros(2)) if mode != "search" \
                    else np.zeros(2)
                previous = self.last_command.angular_radps if self.last_command is not None else 0.0
                v, w = unicycle_arc_velocity(position, heading, goal, goal_velocity, self.spec.max_speed_mps,
                                             self.spec.max_turn_rate_radps, self.dt_s, self._arc_horizon,
                                             previous, cell.polygon, cell.retreat)
                linear, angular = np.array([v, 0.0]), float(w)
            elif self.unicycle:
                v, w = unicycle_velocity(position, heading, goal, self.spec.max_speed_mps,
                                         self.spec.max_turn_rate_radps, kp, self.dt_s, cell.polygon,
                                         control.unicycle_speed_weighting, cell.retreat)
                linear, angular = np.array([v, 0.0]), float(w)
            else:
                linear = linear_velocity(position, goal, self.spec.max_speed_mps, kp)
                angular = 0.0
            if self._evade is not None:
                def escape() -> EscapeSpace:
                    return self._escape_space(position, pos_cov, fused, index, visible_robots)

                if cell.trapped is not None:
                    out = step_out(position, heading, linear, angular, cell.trapped, escape(), self._evade)
                    if out.evading:
                        linear, angular = out.linear_mps, out.angular_radps
                        why = "stepping out of an obstacle's margin the cell leaves no way out of"
                        reason = f"{reason}; {why}" if reason else why
                linear, angular, reason = self._avoid_movers(position, heading, pos_cov, linear, angular,
                                                             target_pos if target_bounds else None, target_cov,
                                                             cell.polygon, reason, escape)
            if not (np.all(np.isfinite(linear)) and np.isfinite(angular)):
                linear, angular, mode = np.zeros(2), 0.0, "stopped"
                reason = "non-finite command: stopping"
        command = Command(self.robot_id, self.step, self.stamp_s, np.asarray(linear, float), angular)
        self.last_command = command
        estimate = Estimate(self.robot_id, self.step, self.stamp_s, position.copy(), heading,
                            self.estimator.covariance.copy())
        target = TargetEstimate(self.robot_id, self.step, self.stamp_s, target_pos.copy(),
                                target_cov.copy())
        cell_xy = np.asarray(cell.polygon.exterior.coords, dtype=float)[:-1]
        report = AgentReport(estimate, target, cell_xy, np.asarray(goal, float), mode, reason)
        self.diagnostics = StepDiagnostics(cell, fused, tuple(sorted(self._measured)))
        self.stage_s["control"] = self.clock() - t3
        return command, report

    def _search_point(self, target_pos: np.ndarray, target_cov: np.ndarray, position: np.ndarray,
                      spacing: Mapping[int, tuple[np.ndarray, np.ndarray]]) -> np.ndarray | None:
        """Update the search guide with this step's fused target; return its search point (``search.py``).

        The team anchor: the fused positions of the teammates heard lately (``spacing``) that
        lie within radio range of x̂ and are known to half of it.
        """
        if self._search is None:
            return None
        self._search.observe(self.step, target_pos, target_cov, self._target_fit.velocities.get(TARGET_ID))
        reach = self.spec.comm_range_m
        known = (0.5 * reach) ** 2
        mates = []
        for p, c in spacing.values():
            d = p - position
            # ‖p − x̂‖ as numpy.linalg.norm computes it (the root of d·d)
            if math.isfinite(p[0]) and math.isfinite(p[1]) and math.sqrt(d.dot(d)) <= reach \
                    and largest_eigenvalue(c) <= known:
                mates.append(p)
        return self._search.search_point(self.step, position, mates)

    def _around_obstacles(self, position: np.ndarray, target_pos: np.ndarray, search_point: np.ndarray | None):
        """Return the waypoints round the obstacles that hide the target and the search point (detour.py).

        Only this step's visible stretches count (the robot has no map); the clearance is the
        robot's body and the camera's λ, twice: outside the cell's obstacle margin.
        """
        if not self._obstacle_shapes:
            for detour in self._detours:
                detour.side = 0  # nothing in view hides a goal
            return None, None
        coverage = self._bounds.pull(self._obstacle_shapes[0].point_covariance_m2)
        barriers = Barriers([shape.points_m for shape in self._obstacle_shapes],
                            detour_clearance(self.spec.radius_m, coverage))
        target_detour, search_detour = self._detours
        target_via = target_detour.waypoint(position, target_pos, barriers)
        search_via = search_detour.waypoint(position, search_point, barriers) if search_point is not None else None
        return target_via, search_via

    def _avoid_movers(self, position, heading, pos_cov, linear, angular, target_pos, target_cov,
                      cell: Polygon, reason: str, escape=None) -> tuple[np.ndarray, float, str]:
        """Replace the command by an escape if it would bring the robot too near a mover (evade.py).

        Movers: the target (when it bounds the cell) and every point obstacle seen this step that
        the robot's own tracker takes for a mover (``tracking.py``), at its tracked velocity, its
        reach bounded by the design's ``assumed_obstacle_max_speed_mps``.
        Safe distance δ + λ + v·dt: λ of the detection (relative to x̂, so no λ_P) for what is
        seen this step, λ_P + λ_T for the fused target estimate otherwise. A target the fit has
        no velocity for yet (first seen this step, say coming out of an obstacle next to the
        robot) is predicted coming straight at x̂ at v_T: standing is the worst case it cannot
        rule out. ``escape`` (a callable, built only when needed) gives the least-bad escape's
        view beyond the cell (``_escape_space``); only a mover seen this step can send the robot
        out of its cell: a fused target's λ_P + λ_T (tens of metres as it is being lost) predicts
        contact everywhere and would push it into an obstacle's margin for nothing.
        """
        movers, velocities, safe, seen_now = [], [], [], []
        if target_pos is not None:
            seen = self._seen.get(TARGET_ID) if self.config.mission.cell.detection_bound else None
            z, lam = target_pos, self._bounds.pull(pos_cov) + self._bounds.pull(target_cov)
            seen_now.append(seen is not None and self._bounds.pull(seen[1]) < lam)
            if seen_now[-1]:
                z, lam = seen[0], self._bounds.pull(seen[1])
            movers.append(z)
            velocity = self._target_fit.velocities[TARGET_ID]
            if self._target_fit.samples(TARGET_ID) < 2:
                toward = np.asarray(position, float) - np.asarray(z, float)
                norm = float(np.linalg.norm(toward))
                velocity = toward * (self._target_speed_mps / norm) if norm > 1e-9 else velocity
            velocities.append(velocity)
            safe.append(self.spec.radius_m + lam + self._target_speed_mps * self.dt_s)
        for _, (z, c, velocity) in sorted(self._moving_obstacles.items()):
            movers.append(z)
            velocities.append(velocity)
            safe.append(self.spec.radius_m + self._bounds.pull(c) + self._obstacle_max_speed_mps * self.dt_s)
            seen_now.append(True)
        if not movers:
            return linear, angular, reason
        result = check_command(position, heading, linear, angular, np.array(movers), np.array(velocities),
                               np.array(safe), cell, self._evade, escape, np.array(seen_now))
        if not result.evading:
            return linear, angular, reason
        why = f"evading a mover (predicted slack {result.predicted_slack_m:+.2f} m)"
        if result.left_cell:
            why += ", out of the cell"
        return result.linear_mps, result.angular_radps, f"{reason}; {why}" if reason else why

    def _escape_space(self, position, pos_cov, fused: Fused, index: Mapping[int, int],
                      visible_robots) -> EscapeSpace:
        """Return what the least-bad escape may use beyond the cell (evade.py): this robot's own view.

        Teammates it sees or hears: this step's detection (λ of the camera, relative to x̂, plus
        the robot's own drift, as the cell keeps it: ``CellParams.drift_margin_m``) or else the
        fused block (λ_j + λ_P), at the two radii (the manifest) plus that coverage, kept to this
        side of the bisector (a teammate stays in its own cell); point obstacles at δ + λ plus
        their step bound; the obstacle stretches its camera measured, at δ + their coverage plus
        the cell's obstacle margin (the truth's drift, or λ_P under ``obstacle_margin: paper``).
        Without the drift an escape may end at contact distance exactly, and the drift the robot
        cannot see carries it into the wall while it stands there. The last resort's bare contact
        distances: the teammates' radii alone, the point obstacles' as above.
        """
        radius = self.spec.radius_m
        lam_p = self._bounds.pull(pos_cov)
        drift = self._cell_params.drift_margin_m
        wall_margin = self._cell_params.obstacle_uncertainty_m
        wall_margin = lam_p if wall_margin is None else wall_margin
        bodies, contact, reach, bare = [], [], [], []
        for j in sorted(visible_robots):
            mate = self._teammates.get(j)
            if mate is None:
                continue
            seen = self._seen.get(j)
            if seen is not None:
                z, lam = seen[0], self._bounds.pull(seen[1]) + drift
            else:
                k = index[j]
                z, lam = fused.positions[k], self._bounds.pull(fused.covariances[k]) + lam_p
            if not (math.isfinite(z[0]) and math.isfinite(z[1]) and math.isfinite(lam)):  # z: a 2-vector
                continue
            bodies.append(np.asarray(z, float))
            contact.append(radius + mate.radius_m + lam)
            bare.append(radius + mate.radius_m)
            reach.append(0.0)
        mates = len(bodies)
        for g in self._obstacle_generators:
            lam = self._bounds.pull(g.covariance_m2) + (0.0 if g.relative else lam_p)
            bodies.append(np.asarray(g.position_m, float))
            contact.append(radius + lam)
            bare.append(radius + lam)  # seen this step: what the camera says of it, not a fused guess
            reach.append(g.max_step_m)
        walls, wall_contact, lines = None, radius + wall_margin, []
        for shape in self._obstacle_shapes:
            line = obstacle_geometry(shape.points_m)  # the cell's own geometry of a stretch
            if line is not None:
                lines.append(line)
                wall_contact = max(wall_contact, radius + wall_margin + self._bounds.pull(shape.point_covariance_m2))
        if lines:
            walls = shapely.union_all(lines)
        teammate = np.arange(len(bodies)) < mates
        return EscapeSpace(np.array(bodies).reshape(-1, 2), np.array(contact), np.array(reach), walls, wall_contact,
                           teammate, np.array(bare))

    def _stop(self, fused: Fused, reason: str, t1: float) -> tuple[Command, AgentReport]:
        """Return a zero command and a ``stopped`` report: this step's estimate is not finite.

        No cell, plan or control runs on a non-finite number. The report carries the estimate
        as it is (watchers' decoders drop its non-finite parts), an empty cell and the goal at
        the robot (or the origin when even its position is unknown).
        """
        position = self.estimator.position
        index = {eid: k for k, eid in enumerate(fused.entity_ids)}
        command = Command(self.robot_id, self.step, self.stamp_s, np.zeros(2), 0.0)
        self.last_command = command
        estimate = Estimate(self.robot_id, self.step, self.stamp_s, position.copy(), self.estimator.heading,
                            self.estimator.covariance.copy())
        target = TargetEstimate(self.robot_id, self.step, self.stamp_s, fused.positions[index[TARGET_ID]].copy(),
                                fused.covariances[index[TARGET_ID]].copy())
        goal = position.copy() if np.all(np.isfinite(position)) else np.zeros(2)
        report = AgentReport(estimate, target, np.zeros((0, 2)), goal, "stopped", reason)
        empty = CellResult(Polygon(), None, None, np.zeros((0, 2)), True, reason)
        self.diagnostics = StepDiagnostics(empty, fused, tuple(sorted(self._measured)))
        self.stage_s["control"] = self.clock() - t1
        return command, report

    def contains(self, point: np.ndarray) -> bool:
        """Return whether ``point`` lies in the last cell (for tests)."""
        if self.diagnostics is None:
            return False
        return bool(self.diagnostics.cell.polygon.buffer(1e-9).contains(Point(point)))


def _sigma(cov: np.ndarray) -> float:
    """Return √λmax of a 2×2 covariance (its 1σ coverage radius)."""
    return float(coverage_radius(cov, 1.0, "paper"))


def _known(cov: np.ndarray, threshold_m2: float) -> bool:
    return bool(np.all(np.isfinite(cov)) and np.linalg.eigvalsh(cov).max() < threshold_m2)


def run_team_consensus(agents: Sequence[Agent], senders: Mapping[int, Sequence[int]]) -> int:
    """Run the averaging rounds of a whole team at once (``run_team_rounds``); return the packets.

    For a radio that delivers every packet along its links (the in-process harness), which
    passes ``senders[i]``, whom robot i hears; the agents never see them. Each agent's
    consensus stage is charged an equal share of the time.
    """
    t0 = time.perf_counter()
    packets = run_team_rounds([a.consensus for a in agents], senders)
    share = (time.perf_counter() - t0) / max(len(agents), 1)
    for a in agents:
        a.stage_s["consensus"] += share
    return packets
