"""A robot's self-localisation: an EKF on its own commands and GPS fixes (paper §III-B, §IV-B).

Linear robots: state s = [x, y], input u = v·dt (map frame), f(s, u) = s + u (eq. 1).
Unicycles: state s = [x, y, θ], input u = [Δs, Δθ] = [v·dt, ω·dt], Euler with the old heading
(eq. 2). The prediction is noise-free and P⁻ = J P Jᵀ + Q (eq. 9); the process noise lives in
the world's truth (docs/original_implementation.md §11.1). The unicycle Jacobian carries the Δs factor
(docs/original_implementation.md §11.2); ``jacobian="paper"`` keeps eq. 8's unit entries to reproduce Fig. 4.

Nothing from the consensus is ever fed back into this filter (paper §III-B): it runs only on
the robot's own commands and GPS fixes.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import scipy.linalg
from encircle_msgs_py.records import Command, Estimate, GpsFix
from encircle_msgs_py.scenario.noise import RobotNoise

Dynamics = Literal["linear", "unicycle"]
JacobianConvention = Literal["exact", "paper"]


def wrap_angle(angle: float | np.ndarray) -> float | np.ndarray:
    """Map an angle to (−π, π]."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


def command_input(dynamics: Dynamics, command: Command | None, dt_s: float) -> np.ndarray:
    """Return the per-step input u: v·dt (linear, (2,)) or [Δs, Δθ] (unicycle, (2,))."""
    if command is None:
        return np.zeros(2)
    if dynamics == "linear":
        return np.asarray(command.linear_mps, dtype=float) * dt_s
    # Unicycles move along the heading only: linear_mps = (v, 0); a lateral part is ignored.
    return np.array([float(command.linear_mps[0]) * dt_s, float(command.angular_radps) * dt_s])


def linear_motion(state: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Return f(s, u) = s + u (eq. 1 without noise)."""
    return np.asarray(state, dtype=float) + u


def unicycle_motion(state: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Return f(s, u) = s + G(θ)·u with the old heading, θ wrapped (eq. 2 without noise)."""
    x, y, theta = np.asarray(state, dtype=float)
    ds, dtheta = u
    return np.array([x + ds * np.cos(theta), y + ds * np.sin(theta),
                     wrap_angle(theta + dtheta)])


def unicycle_jacobian(state: np.ndarray, u: np.ndarray,
                      convention: JacobianConvention = "exact") -> np.ndarray:
    """Return ∂f/∂s at the prior state (docs/original_implementation.md §11.2; eq. 8 for ``paper``)."""
    theta = float(state[2])
    ds = float(u[0]) if convention == "exact" else 1.0
    return np.array([[1.0, 0.0, -ds * np.sin(theta)],
                     [0.0, 1.0, ds * np.cos(theta)],
                     [0.0, 0.0, 1.0]])


class _Filter:
    """The EKF's state and its two steps, in the operations and order of filterpy's ExtendedKalmanFilter.

    filterpy's filter is general (any dimension, callables, logs of every intermediate) and
    costs ~0.2 ms a step in that generality, a fifth of a robot's step budget; a 2- or
    3-state filter with H = [I₂ | 0] needs only the arithmetic. The products are filterpy's,
    term for term (``numpy.dot`` in the same association, ``scipy.linalg.inv`` of S), so the
    estimates are the same bits; tests/agent/test_agent_ekf.py runs both on random sequences.
    """

    def __init__(self, dim_x: int, unicycle: bool) -> None:
        self._unicycle = unicycle
        self.x = np.zeros((dim_x, 1))  # a column, as filterpy keeps it
        self.P = np.eye(dim_x)
        self.F = np.eye(dim_x)
        self.Q = np.eye(dim_x)
        self.R = np.eye(2)
        self._I = np.eye(dim_x)

    def predict(self, u: np.ndarray) -> None:
        """x = f(x, u), P = F P Fᵀ + Q (eq. 9)."""
        s = self.x[:, 0]
        nxt = unicycle_motion(s, u) if self._unicycle else linear_motion(s, u)
        self.x = nxt.reshape(-1, 1)
        self.P = np.dot(self.F, self.P).dot(self.F.T) + self.Q

    def update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray) -> None:
        """Fuse z = H x + v, v ~ N(0, R), with the Joseph form of P."""
        PHT = np.dot(self.P, H.T)
        S = np.dot(H, PHT) + R
        K = PHT.dot(scipy.linalg.inv(S))
        self.x = self.x + np.dot(K, z - H @ self.x)
        I_KH = self._I - np.dot(K, H)
        self.P = np.dot(I_KH, self.P).dot(I_KH.T) + np.dot(K, R).dot(K.T)


class SelfEstimator:
    """One robot's EKF over [x, y] (linear) or [x, y, θ] (unicycle)."""

    def __init__(self, dynamics: Dynamics, position_m: np.ndarray, heading_rad: float | None,
                 noise: RobotNoise, heading_prior_sigma_rad: float,
                 jacobian: JacobianConvention = "exact") -> None:
        if dynamics not in ("linear", "unicycle"):
            raise ValueError(f"dynamics must be 'linear' or 'unicycle', got {dynamics!r}")
        if jacobian not in ("exact", "paper"):
            raise ValueError(f"jacobian must be 'exact' or 'paper', got {jacobian!r}")
        self.dynamics: Dynamics = dynamics
        self.jacobian: JacobianConvention = jacobian
        self.unicycle = dynamics == "unicycle"
        self.dim = 3 if self.unicycle else 2
        q = np.asarray(noise.process, dtype=float)
        if q.shape != (self.dim, self.dim):
            raise ValueError(f"process noise Q must be {self.dim}×{self.dim} for a {dynamics} robot, "
                             f"got shape {q.shape}")
        self.heading_prior_sigma_rad = float(heading_prior_sigma_rad)
        self._ekf = _Filter(self.dim, self.unicycle)
        self._ekf.Q = q.copy()
        self._ekf.R = np.asarray(noise.gps, dtype=float).copy()
        self._H = np.eye(2, self.dim)  # h(s) = [x, y]: H = [I₂ | 0] (docs/original_implementation.md §4.1)
        self.reset(position_m, heading_rad)

    # -- state ------------------------------------------------------------------------------

    @property
    def position(self) -> np.ndarray:
        """The estimated position x̂ (2,)."""
        return self._ekf.x[:2, 0].copy()

    @property
    def heading(self) -> float | None:
        """The estimated heading θ̂ in (−π, π] (unicycles), else None."""
        return float(self._ekf.x[2, 0]) if self.unicycle else None

    @property
    def state(self) -> np.ndarray:
        """The whole state ŝ, (2,) or (3,)."""
        return self._ekf.x[:, 0].copy()

    @property
    def covariance(self) -> np.ndarray:
        """P, (2, 2) or (3, 3) over [x, y(, θ)]."""
        return self._ekf.P.copy()

    @property
    def position_covariance(self) -> np.ndarray:
        """P_xy, the (2, 2) position block of P."""
        return self._ekf.P[:2, :2].copy()

    def is_finite(self) -> bool:
        """Return whether the state and covariance hold only finite numbers."""
        return bool(np.isfinite(self._ekf.x).all() and np.isfinite(self._ekf.P).all())

    def as_estimate(self, robot_id: int, step: int, stamp_s: float) -> Estimate:
        """Return the current estimate as a record."""
        return Estimate(robot_id, step, stamp_s, self.position, self.heading, self.covariance)

    # -- filter -----------------------------------------------------------------------------

    def reset(self, position_m: np.ndarray, heading_rad: float | None) -> None:
        """Restart from the prior: ŝ = the given pose, P0 = diag(1, 1[, σ_θ²]) (paper §IV-A2)."""
        x = np.zeros(self.dim)
        x[:2] = np.asarray(position_m, dtype=float)
        p0 = np.eye(self.dim)
        if self.unicycle:
            x[2] = wrap_angle(float(heading_rad if heading_rad is not None else 0.0))
            p0[2, 2] = self.heading_prior_sigma_rad**2
        self._ekf.x = x.reshape(-1, 1)
        self._ekf.P = p0

    def predict(self, command: Command | None, dt_s: float, disturbance: np.ndarray | None = None) -> None:
        """Predict with the robot's own last command (None: no motion) (eq. 1/2, eq. 9).

        ``disturbance``: a drawn w added to the predicted state, for process noise on the
        estimate (docs/original_implementation.md §4.2, scenario ``noise.process_noise_on: estimate``).
        """
        u = command_input(self.dynamics, command, dt_s)
        if self.unicycle:
            self._ekf.F = unicycle_jacobian(self._ekf.x[:, 0], u, self.jacobian)
        else:
            self._ekf.F = np.eye(2)
        self._ekf.predict(u)  # x = f(x, u), P = F P Fᵀ + Q (eq. 9)
        if disturbance is not None:
            self._ekf.x = self._ekf.x + np.asarray(disturbance, dtype=float).reshape(-1, 1)
            if self.unicycle:
                self._ekf.x[2, 0] = wrap_angle(self._ekf.x[2, 0])
        self._ekf.P = _symmetrise(self._ekf.P)

    def update_gps(self, fix: GpsFix) -> None:
        """Fuse one GPS fix: H = [I₂ | 0], R = the fix's covariance (Joseph form)."""
        z = np.asarray(fix.position_m, dtype=float).reshape(2, 1)
        self._ekf.update(z, self._H, np.asarray(fix.covariance_m2, dtype=float))
        if self.unicycle:
            self._ekf.x[2, 0] = wrap_angle(self._ekf.x[2, 0])
        self._ekf.P = _symmetrise(self._ekf.P)


def make_estimator(dynamics: Dynamics, position_m: np.ndarray, heading_rad: float | None,
                   noise: RobotNoise, heading_prior_sigma_rad: float,
                   jacobian: JacobianConvention = "exact") -> SelfEstimator:
    """Return a robot's EKF, starting exactly at the given pose with P0 = I (paper §IV-A2)."""
    return SelfEstimator(dynamics, position_m, heading_rad, noise, heading_prior_sigma_rad, jacobian)


def _symmetrise(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)
