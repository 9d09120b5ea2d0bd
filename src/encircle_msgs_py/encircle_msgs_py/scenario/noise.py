"""Seeded random streams and each robot's noise covariances, shared by world and robots.

Both sides must agree bit for bit: the world draws sensor noise with these covariances and
the robot's filter uses the same matrices (a consistent filter, docs/original_implementation.md §4.2). Every random
stream is a numpy Generator seeded from (scenario seed, stream, entity id), so one entity's
draws never depend on how many others exist or in which order they run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import Scenario

# One code per independent random stream. Never renumber: seeds of old runs depend on them.
STREAMS = {
    "noise_matrices": 1,
    "motion": 2,
    "gps": 3,
    "camera": 4,
    "radio": 5,
    "obstacle": 6,
    "agent": 7,
    "generator": 8,
    "estimate_motion": 9,
}


def entity_rng(seed: int, stream: str, entity_id: int = 0) -> np.random.Generator:
    """Return the Generator of ``stream`` for one entity, reproducible from the seed."""
    if stream not in STREAMS:
        raise KeyError(f"unknown random stream {stream!r}; allowed: {sorted(STREAMS)}")
    return np.random.default_rng([int(seed), STREAMS[stream], int(entity_id)])


@dataclass(frozen=True)
class RobotNoise:
    """The covariances that govern one robot's motion and sensors."""

    process: np.ndarray  # Q: (2, 2) linear, (3, 3) unicycle, per step
    gps: np.ndarray  # R_GPS (2, 2)
    camera: np.ndarray  # R_CAM (2, 2), in the camera's frame


def _random_spd(rng: np.random.Generator, scale: float) -> np.ndarray:
    # docs/original_implementation.md §2.6: M = A·Aᵀ with A_ij = (U(0,1) − 0.5)·scale, column-major fill.
    a = (rng.random(4) - 0.5) * scale
    a = a.reshape(2, 2, order="F")
    return a @ a.T


def robot_noise(scenario: Scenario, robot_id: int) -> RobotNoise:
    """Return robot ``robot_id``'s covariances under the scenario's noise convention."""
    spec = scenario.noise
    robot = scenario.robot(robot_id)
    unicycle = robot.dynamics == "unicycle"
    if spec.convention == "paper":
        q_xy = np.eye(2) * spec.model_sigma_m**2
        q_theta = spec.model_sigma_theta_rad**2
        gps = np.eye(2) * spec.gps_sigma_m**2
        cam = np.eye(2) * spec.camera_sigma_m**2
    else:
        # docs/original_implementation.md §1.3: scales σ/3 and random A·Aᵀ matrices, drawn in the constructor's
        # order (Q, [Q_θθ factor], R_gps, R_dist).
        rng = entity_rng(scenario.seed, "noise_matrices", robot_id)
        q_xy = _random_spd(rng, spec.model_sigma_m / 3.0)
        q_theta = spec.model_sigma_theta_rad**2 * rng.random()
        gps = _random_spd(rng, spec.gps_sigma_m / 3.0)
        cam = _random_spd(rng, spec.camera_sigma_m / 3.0)
        # A·Aᵀ can be nearly singular (docs/original_implementation.md §11.16); a floor keeps the filter sane
        # without changing the typical matrix.
        floor = 1e-6
        q_xy = q_xy + floor * np.eye(2)
        gps = gps + floor * np.eye(2)
        cam = cam + floor * np.eye(2)
    if unicycle:
        process = np.zeros((3, 3))
        process[:2, :2] = q_xy
        process[2, 2] = q_theta
    else:
        process = q_xy
    return RobotNoise(process=process, gps=gps, camera=cam)


def gaussian_factor(covariance: np.ndarray) -> np.ndarray:
    """Return L with L·Lᵀ = covariance (Cholesky, or an eigen factor if only semi-definite)."""
    cov = np.asarray(covariance, dtype=float)
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        w, v = np.linalg.eigh(0.5 * (cov + cov.T))
        return v * np.sqrt(np.clip(w, 0.0, None))


def sample_gaussian(rng: np.random.Generator, covariance: np.ndarray, count: int | None = None) -> np.ndarray:
    """Draw N(0, covariance) samples: shape (d,) or (count, d); a zero covariance gives zeros."""
    factor = gaussian_factor(covariance)
    d = factor.shape[0]
    z = rng.standard_normal(d if count is None else (count, d))
    return z @ factor.T
