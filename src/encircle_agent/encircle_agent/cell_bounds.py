"""What bounds a robot's cell: the cell's parameters, the truth's drift margins, and which generators enter.

The agent hands this step's fused estimates and detections over; everything that decides
how they become the cell's generators (``bound_by``), how far the truth may drift beyond the
robot's own motion model (``drift_margin``, ``seen_from_here``) and the coverage radius of a
covariance under the cell's convention (``pull``) lives here, beside ``cell.py``.
"""

from __future__ import annotations

import math

import numpy as np
from encircle_msgs_py.robot_config import RobotConfig
from encircle_msgs_py.scenario.noise import RobotNoise

from .cell import CellParams, Generator, coverage_radius
from .relative import Projection, rotation
from .spectrum import vector_norm


class CellBounds:
    """One robot's cell parameters and drift margins, and the rule that turns estimates into generators."""

    def __init__(self, config: RobotConfig, noise: RobotNoise) -> None:
        mission = config.mission
        spec = config.robot
        self.config = config
        self.noise = noise
        unicycle = spec.dynamics == "unicycle"
        m = mission.map
        cell = mission.cell
        closing = cell.closing_radius_m or spec.camera_range_m / 2.0
        self.params = CellParams(
            coverage_factor=cell.coverage_factor,
            coverage_convention=cell.coverage_convention,
            closing_radius_m=closing,
            body_radius_m=spec.radius_m,
            max_speed_mps=spec.max_speed_mps,
            dt_s=mission.dt_s,
            body_compensation=cell.body_compensation if unicycle else "scalar",
            max_turn_rate_radps=spec.max_turn_rate_radps,
            compensate_moving_generators=cell.compensate_moving_generators,
            map_bounds=(m.x_min_m, m.y_min_m, m.x_max_m, m.y_max_m),
            obstacle_uncertainty_m=self._obstacle_uncertainty(),
            retreat_from_margin=cell.retreat_from_margin,
            drift_margin_m=self._drift_margin(),
        )
        # The truth's one-step drift (eq. 1–2 noise) that the robot's own motion model does not know.
        self.drift_full = (np.asarray(noise.process, dtype=float).copy()
                           if mission.noise.process_noise_on == "truth"
                           else np.zeros_like(np.asarray(noise.process, dtype=float)))
        # Its coverage at κσ whatever the cell's convention: √(3λ) covers 1.7σ, and a robot at an
        # obstacle's margin meets that one-sided tail every step it stands there, so sooner or
        # later a push beyond a √(3λ) margin carries it into the obstacle. Scaled so that the
        # cell's coverage radius of the point obstacles' covariance includes the same κσ.
        drift_xy = self.drift_full[:2, :2]
        own = float(coverage_radius(drift_xy, cell.coverage_factor, cell.coverage_convention))
        scale = (self._drift_margin() / own) ** 2 if own > 0.0 else 0.0
        self.drift_cov = scale * drift_xy

    def _obstacle_uncertainty(self) -> float | None:
        """Return the extended obstacles' margin besides δ + λ_CAM (``cell.obstacle_margin``).

        ``relative``: the outline is seen from x̂ this step, so only the truth's own drift is left
        (``_drift_margin``), and nothing when the process noise is on the estimate. A linear robot
        steps straight out of a margin the drift carried it into, so one step's drift covers it;
        a unicycle whose axis lies along the wall can leave only after turning it, up to a
        quarter turn, ``turn_steps``, and the drift goes on meanwhile: its margin covers the drift
        of that many steps, κσ·√n (a random walk).
        """
        if self.config.mission.cell.obstacle_margin == "paper":
            return None
        return self._drift_margin() * math.sqrt(self.turn_steps())

    def turn_steps(self) -> int:
        """Return how many steps a unicycle needs to turn its axis by a quarter turn at ω_max (1 for a linear robot)."""
        spec = self.config.robot
        if spec.dynamics != "unicycle":
            return 1
        return max(1, math.ceil((0.5 * math.pi) / (spec.max_turn_rate_radps * self.config.mission.dt_s) - 1e-9))

    def _drift_margin(self) -> float:
        """Return the truth's one-step drift at κσ, κ·√λmax(Q_xy) (0 with the process noise on the estimate)."""
        mission = self.config.mission
        if mission.noise.process_noise_on != "truth":
            return 0.0
        return float(coverage_radius(self.noise.process[:2, :2], mission.cell.coverage_factor, "paper"))

    def seen_from_here(self, camera_cov: np.ndarray, frame: str, heading: float | None,
                       projection: Projection | None = None) -> np.ndarray:
        """Return the covariance of an obstacle's detection relative to x̂: the camera's, plus the truth's drift.

        The world seen from x̂ in the body frame is the truth turned by the heading error about
        x̂, and so is the unicycle's command (eq. 1), so for what only the camera sees (an
        obstacle) neither x̂'s error nor θ̂'s enters the cell: what is left is the camera
        noise and, with the process noise on the truth, one step of drift at κσ. Without
        this, a point obstacle far away is pulled past x̂ by 2λ_P (λ_P ≈ 3.5 m under paper
        noise) and its half-plane, flipped through x̂, can leave a robot in the target's path
        with no room to move.
        """
        if projection is not None and projection.heading == heading:
            return projection.camera_in_map(camera_cov, frame) + self.drift_cov  # the same R C Rᵀ, computed once
        return camera_in_map(camera_cov, frame, heading) + self.drift_cov

    def bound_by(self, generators: list[Generator], seen: tuple[np.ndarray, np.ndarray] | None, z: np.ndarray,
                 cov: np.ndarray, kind: str, position: np.ndarray, pos_cov: np.ndarray,
                 max_step_m: float = 0.0, seen_camera_cov: np.ndarray | None = None,
                 lam_p: float | None = None) -> None:
        """Add the generators of one robot or the target: its fused block and, if ``seen``, its detection.

        ``seen``: this step's detection of it relative to x̂ (z, C), None if the camera did not see it.
        ``lam_p``: ``pull(pos_cov)`` when the caller has it already (the same for every generator of a step).

        ``cell.detection_bound``: the cell's guarantee needs a covariance that bounds the
        generator's error. The consensus covariance does so only once the averaging has
        converged (50 MDW rounds do not at 50 robots: errors of 5σ), so an entity seen this
        step also bounds the cell with its own detection z = x̂_i + m. Relative to x̂_i, around
        which the cell is built and from which the command is taken, z is off by the camera
        noise and the heading error only, not by x̂_i's error, so no λ_P pull: two robots that
        see each other keep apart whatever their EKF and consensus errors.

        Both half-planes are kept (the cell is never larger than the paper's), with two
        exceptions. A detection whose own pull exceeds the fused block's (a unicycle that does
        not know its heading yet: 5 m away, σ_θ = 1 rad is a 9 m coverage radius) would
        collapse the cell onto x̂ and freeze the robot: left out. A fused block whose pulls
        exceed the distance (λ_j + 2λ_P ≥ ‖ẑ − x̂‖: the paper's σ, P0 = I at the start) has
        no valid bisector: its half-plane is put through x̂ facing a direction its errors make
        arbitrary, and with three such the cell is a sliver. It is left out where the
        detection, which does not flip, stands in for it.

        ``seen_camera_cov`` (the target, ``cell.target_bound: detection``): the detection's
        covariance seen from x̂ (the camera's, no heading part; the robot's own drift is the
        cell's ``drift_margin_m``). Where the detection is used, it alone bounds the cell with it. Relative
        to x̂ the detection's error is the camera's: the world seen from x̂ and the unicycle's
        command are turned alike by θ̂'s error, so the true step toward the target along the
        line of sight is the planned one (the same argument as for obstacles, ``seen_from_here``),
        and the target's own step is a disc (v_T·Δt). The fused block would add λ_T + 2λ_P for
        errors that cancel here, and its half-plane, not the detection's, then ends the cell
        0.5–1 m short of the circle: the Gaussian of eq. 15 truncated there puts the goal outside.
        """
        fused = Generator(z, cov, kind, max_step_m=max_step_m)
        seen = seen if self.config.mission.cell.detection_bound else None
        if seen is None:
            generators.append(fused)
            return
        z_rel, c_rel = seen
        if lam_p is None:
            lam_p = self.pull(pos_cov)
        fused_pull = self.pull(cov) + 2.0 * lam_p
        if self.pull(c_rel) > fused_pull:
            generators.append(fused)
            return
        if kind == "target" and seen_camera_cov is not None and self.config.mission.cell.target_bound == "detection":
            generators.append(Generator(z_rel, seen_camera_cov, kind, max_step_m=max_step_m, relative=True))
            return
        relative = Generator(z_rel, c_rel, kind, max_step_m=max_step_m, relative=True)
        gap = vector_norm(np.asarray(z, float) - position) - fused_pull - max_step_m
        if gap > 2.0 * self.config.robot.radius_m:  # eq. 10–13 leave a positive s: a valid bisector
            generators.append(fused)
        generators.append(relative)

    def pull(self, covariance: np.ndarray) -> float:
        """Return the coverage radius λ of a covariance under the cell's convention."""
        p = self.params
        return float(coverage_radius(covariance, p.coverage_factor, p.coverage_convention))


def camera_in_map(camera_cov: np.ndarray, frame: str, heading: float | None) -> np.ndarray:
    """Return a camera covariance turned from the detection's frame into the map's (R C Rᵀ for "body")."""
    cam = np.asarray(camera_cov, dtype=float)
    if frame == "body" and heading is not None:
        rot = rotation(heading)
        cam = rot @ cam @ rot.T
    return cam
