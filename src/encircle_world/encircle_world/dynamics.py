"""True dynamics of the two robot kinds, with process noise on the truth (eq. 1–3).

The discrete model, shared with the agent's EKF prediction (this convention is a contract):

* linear robot (eq. 1): ``x_{k+1} = x_k + v_k·dt + w_k``, ``w_k ~ N(0, Q)`` (2×2);
* unicycle (eq. 2), explicit Euler with the OLD heading for the translation:
  ``x_{k+1} = x_k + v_k·dt·cos θ_k + w_x``, ``y_{k+1} = y_k + v_k·dt·sin θ_k + w_y``,
  ``θ_{k+1} = wrap(θ_k + ω_k·dt + w_θ)``, ``w ~ N(0, Q)`` (3×3), θ wrapped to (−π, π].

The noise w is drawn by the caller (the world, from the robot's "motion" stream) and added to
the truth, not to the estimate (docs/original_implementation.md §11.1). Commands are first saturated to the robot's
limits: a linear robot's speed norm to v_max (direction kept, docs/original_implementation.md §1.3 on eq. 20), a
unicycle's |v| ≤ v_max, |ω| ≤ ω_max and its lateral component dropped (eq. 3).
"""

from __future__ import annotations

import math

import numpy as np
from encircle_msgs_py.scenario.model import RobotSpec


def wrap_angle(angle_rad: float) -> float:
    """Return ``angle_rad`` wrapped to (−π, π]."""
    return float(math.pi - (math.pi - angle_rad) % (2.0 * math.pi))


def saturate_command(spec: RobotSpec, linear_mps: np.ndarray, angular_radps: float) -> tuple[np.ndarray, float]:
    """Return the command clipped to ``spec``'s limits; non-finite entries count as zero.

    Linear robots: (vx, vy) with ‖v‖ ≤ v_max, direction kept, ω = 0. Unicycles: (v, 0) with
    |v| ≤ v_max (reversing allowed) and |ω| ≤ ω_max; the lateral component is dropped (eq. 3).
    """
    v = np.nan_to_num(np.asarray(linear_mps, dtype=float).reshape(2), nan=0.0, posinf=0.0, neginf=0.0)
    w = float(angular_radps) if math.isfinite(float(angular_radps)) else 0.0
    if spec.dynamics == "linear":
        speed = float(np.hypot(v[0], v[1]))
        if speed > spec.max_speed_mps:
            v = v * (spec.max_speed_mps / speed)  # eq. 20: saturate the norm, keep the direction
        return v, 0.0
    forward = float(np.clip(v[0], -spec.max_speed_mps, spec.max_speed_mps))
    turn = float(np.clip(w, -spec.max_turn_rate_radps, spec.max_turn_rate_radps))
    return np.array([forward, 0.0]), turn  # eq. 3: no sideways motion


def step_linear(position: np.ndarray, velocity_mps: np.ndarray, dt: float,
                noise_xy: np.ndarray | None = None) -> np.ndarray:
    """Return the position after one step of eq. 1: x + v·dt + w."""
    new = np.asarray(position, dtype=float) + np.asarray(velocity_mps, dtype=float) * dt
    if noise_xy is not None:
        new = new + np.asarray(noise_xy, dtype=float)
    return new


def step_unicycle(position: np.ndarray, heading: float, v: float, omega: float, dt: float,
                  noise_xyt: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Return (position, heading) after one Euler step of eq. 2, translating along the old heading."""
    x = np.asarray(position, dtype=float)
    new = x + v * dt * np.array([math.cos(heading), math.sin(heading)])  # eq. 2 with θ_k
    theta = heading + omega * dt
    if noise_xyt is not None:
        n = np.asarray(noise_xyt, dtype=float)
        new = new + n[:2]
        theta = theta + n[2]
    return new, wrap_angle(theta)
