"""Follow what moves around the robot: its own tracks of the punctual obstacles, and the target's velocity.

The camera tells neither which punctual obstacle it sees nor whether it moves (docs/camera.md),
so each robot keeps its own tracks. A track is a constant-velocity Kalman filter (state: the
obstacle's position relative to the robot and its velocity, in the robot's own frame: body
axes for unicycles, map axes for linear robots), carried through the robot's own step as the
outline memory is (``outlines.py``: the robot sent the command, so it knows its motion; the
truth's drift enters as process noise). Each step the detections are associated with the
tracks' predictions by a χ² gate on the innovation and one-to-one assignment
(scipy's ``linear_sum_assignment`` on the Mahalanobis² costs), so two obstacles that cross or
pass near each other keep their tracks while their predictions tell them apart. A detection
outside every χ² gate but within the reach of a track's abrupt turn (a random walk redraws its
heading: the velocity may change by twice the design bound in one step) keeps the track,
restarts its velocity and makes it a mover; one beyond that starts a new track; a track not seen for
``COAST_STEPS`` steps is dropped.

What moves: a track is a mover once its velocity is significantly non-zero (v̂ᵀP_v⁻¹v̂ beyond
χ²₂ at 99.99 % and faster than ``MOVING_SPEED_FRACTION`` of the design bound) or once it left
its gate, and stays one (a random walk that paused is still a mover). A mover enters the
evasion check at its velocity, capped at the design bound ``assumed_obstacle_max_speed_mps``.
The cell compensates every track by the speed it cannot rule out: the design bound for a mover
and for a track followed fewer than ``MIN_STATIC_UPDATES`` times, otherwise ‖v̂‖ + 3σ_v (σ_v the
largest standard deviation of the velocity), capped at the bound. Why not a plain static label:
a unicycle's heading drift (reference noise, ~0.03 rad a step) makes an obstacle 8 m away
jitter by ~0.25 m a step, about a 10 km/h mover's step, and its track then tells a mover from a
static obstacle only slowly: a track of a random walk at full speed can show ‖v̂‖ well under
its σ_v after a dozen steps, which a static label after a few updates would let through as
standing still.

Written by hand over numpy: filterpy's KalmanFilter holds one state; a bank of a few filters
with a shared motion is a handful of batched array operations, and the association is scipy's.

The target keeps its identity (the consensus needs it), so its velocity is a least-squares
slope over its recent fused estimates (``MoverFit``, ``mover_velocity``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from .relative import rotation

GATE_CHI2 = 18.42
"""Mahalanobis² of an innovation beyond which a detection is not the track's next measurement (χ²₂ at 99.99 %)."""
SPEED_BOUND_SIGMAS = 3.0
"""The speed a track cannot rule out: ‖v̂‖ plus this many σ of its velocity."""
MOVING_CHI2 = 18.42
"""v̂ᵀP_v⁻¹v̂ beyond which a track's velocity is significantly non-zero (χ²₂ at 99.99 %)."""
MOVING_SPEED_FRACTION = 0.1
"""A mover must also be faster than this share of the design bound (a static obstacle's estimate wanders)."""
MIN_STATIC_UPDATES = 5
"""Updates before a track's speed bound may fall below the design bound."""
COAST_STEPS = 3
"""Steps a track survives unseen (a brief occlusion) before it is dropped."""
ACCELERATION_SIGMA_MPS2 = 0.5
"""White-acceleration process noise of the constant-velocity model (turns are handled by the reach gate)."""
UNASSOCIATED = -1


@dataclass(frozen=True)
class TrackedDetection:
    """What the tracker says of one of this step's detections."""

    track_id: int  # the robot's own label (never the world's id)
    speed_bound_mps: float  # the speed it cannot rule out (for the cell's compensation)
    confirmed_mover: bool  # seen to move (for the evasion check)
    velocity: np.ndarray  # (2,) in the robot's frame, capped at the design bound
    note: str = ""  # how it was associated: "", "new track", "velocity restarted (turn)"


class ObstacleTracker:
    """Constant-velocity tracks of anonymous point detections, in the robot's own frame.

    ``unicycle``: body frame, motion input (Δs, Δθ); otherwise map axes, input v·dt (``ekf.command_input``).
    ``drift_cov`` (2, 2), ``heading_drift_var``: the truth's one-step drift the robot's motion model does not know.
    """

    def __init__(self, unicycle: bool, dt_s: float, max_speed_mps: float, drift_cov: np.ndarray,
                 heading_drift_var: float = 0.0) -> None:
        self.unicycle = unicycle
        self.dt_s = float(dt_s)
        self.max_speed_mps = float(max_speed_mps)
        self.drift_cov = np.asarray(drift_cov, dtype=float).reshape(2, 2)
        self.heading_drift_var = float(heading_drift_var) if unicycle else 0.0
        self.reset()

    def reset(self) -> None:
        """Forget every track."""
        self._x = np.zeros((0, 4))  # [rx, ry, vx, vy]
        self._P = np.zeros((0, 4, 4))
        self._ids = np.zeros(0, dtype=int)
        self._updates = np.zeros(0, dtype=int)
        self._missed = np.zeros(0, dtype=int)
        self._mover = np.zeros(0, dtype=bool)
        self._next_id = 1

    def __len__(self) -> int:
        return len(self._x)

    def move(self, u: np.ndarray) -> None:
        """Predict every track over one step and carry it through the robot's own step ``u``."""
        u = np.asarray(u, dtype=float).reshape(2)
        if not np.isfinite(u).all():
            self.reset()
            return
        if len(self._x) == 0:
            return
        dt = self.dt_s
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        q = ACCELERATION_SIGMA_MPS2**2
        Q = q * np.kron(np.array([[dt**4 / 4, dt**3 / 2], [dt**3 / 2, dt**2]]), np.eye(2))
        x = self._x @ F.T
        P = F @ self._P @ F.T + Q
        if self.unicycle:
            ds, dtheta = u
            rot = rotation(-dtheta)
            T = np.kron(np.eye(2), rot)
            x[:, :2] -= np.array([ds, 0.0])
            x = x @ T.T
            P = T @ P @ T.T
            r2 = np.einsum("ij,ij->i", x[:, :2], x[:, :2])
            P[:, :2, :2] += self.heading_drift_var * r2[:, None, None] * np.eye(2)
        else:
            x[:, :2] -= u
        P[:, :2, :2] += self.drift_cov
        self._x, self._P = x, P

    def update(self, z: np.ndarray, R: np.ndarray) -> list[TrackedDetection]:
        """Associate this step's detections ``z`` (K, 2), each with camera covariance ``R`` (2, 2), and update.

        Returns one ``TrackedDetection`` per row of ``z`` (non-finite rows start nothing and are
        reported unassociated, a reason in ``note``).
        """
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        R = np.asarray(R, dtype=float).reshape(2, 2)
        good = np.isfinite(z).all(axis=1) & bool(np.isfinite(R).all())
        out: list[TrackedDetection | None] = [None] * len(z)
        for k in np.flatnonzero(~good):
            out[k] = TrackedDetection(UNASSOCIATED, self.max_speed_mps, False, np.zeros(2), "not a number: not tracked")
        rows = np.flatnonzero(good)
        pairs: list[tuple[int, int, bool]] = []  # (track, detection, within the χ² gate)
        if len(self._x) and len(rows):
            S = self._P[:, :2, :2] + R
            S_inv = np.linalg.inv(S)
            d = z[rows][None, :, :] - self._x[:, None, :2]  # (T, K, 2)
            d2 = np.einsum("tki,tij,tkj->tk", d, S_inv, d)
            sigma = np.sqrt(np.clip(np.linalg.eigvalsh(S)[:, -1], 0.0, None))
            reach = 2.0 * self.max_speed_mps * self.dt_s + math.sqrt(GATE_CHI2) * sigma  # an abrupt turn
            dist = np.linalg.norm(d, axis=2)
            allowed = (d2 <= GATE_CHI2) | (dist <= reach[:, None])
            cost = np.where(allowed, np.minimum(d2, 1e6), 1e9)
            ti, ki = linear_sum_assignment(cost)
            for t, k in zip(ti, ki, strict=True):
                if allowed[t, k]:
                    pairs.append((int(t), int(k), bool(d2[t, k] <= GATE_CHI2)))
        seen = np.zeros(len(self._x), dtype=bool)
        H = np.zeros((2, 4))
        H[0, 0] = H[1, 1] = 1.0
        for t, k, gated in pairs:
            zk = z[rows[k]]
            note = ""
            if gated:
                P = self._P[t]
                S = H @ P @ H.T + R
                K = P @ H.T @ np.linalg.inv(S)
                self._x[t] = self._x[t] + K @ (zk - self._x[t, :2])
                P = (np.eye(4) - K @ H) @ P
                self._P[t] = 0.5 * (P + P.T)
            else:  # an abrupt turn: keep the track, restart its velocity from nothing
                self._x[t], self._P[t] = self._fresh(zk, R)
                self._mover[t] = True  # it left its gate: whatever it was called, it moves
                note = "velocity restarted (turn)"
            seen[t] = True
            self._updates[t] += 1
            self._missed[t] = 0
            out[rows[k]] = self._report(t, note)
        self._missed[~seen] += 1
        keep = self._missed <= COAST_STEPS
        self._x, self._P = self._x[keep], self._P[keep]
        self._ids, self._updates = self._ids[keep], self._updates[keep]
        self._missed, self._mover = self._missed[keep], self._mover[keep]
        taken = {p[1] for p in pairs}
        new = [rows[k] for k in range(len(rows)) if k not in taken]
        for k in new:
            x0, P0 = self._fresh(z[k], R)
            self._x = np.vstack([self._x, x0[None]])
            self._P = np.concatenate([self._P, P0[None]])
            self._ids = np.append(self._ids, self._next_id)
            self._next_id += 1
            self._updates = np.append(self._updates, 1)
            self._missed = np.append(self._missed, 0)
            self._mover = np.append(self._mover, False)
            out[k] = self._report(len(self._x) - 1, "new track")
        return out  # type: ignore[return-value]  # every row was reported above

    def _fresh(self, z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return a track's state at ``z`` with an unknown velocity within the design bound."""
        P = np.zeros((4, 4))
        P[:2, :2] = R
        P[2:, 2:] = self.max_speed_mps**2 * np.eye(2)
        return np.array([z[0], z[1], 0.0, 0.0]), P

    def _report(self, t: int, note: str) -> TrackedDetection:
        """Decide whether track ``t`` moves and how fast it may, and return what to say of its detection."""
        v = self._x[t, 2:].copy()
        Pv = self._P[t, 2:, 2:]
        speed = float(np.linalg.norm(v))
        significant = float(v @ np.linalg.solve(Pv, v)) > MOVING_CHI2 if speed > 0.0 else False
        if significant and speed > MOVING_SPEED_FRACTION * self.max_speed_mps:
            self._mover[t] = True
        if speed > self.max_speed_mps:
            v *= self.max_speed_mps / speed
        bound = self.max_speed_mps
        if not self._mover[t] and self._updates[t] >= MIN_STATIC_UPDATES:
            sigma_v = math.sqrt(max(float(np.linalg.eigvalsh(0.5 * (Pv + Pv.T))[-1]), 0.0))
            bound = min(bound, speed + SPEED_BOUND_SIGMAS * sigma_v)
        return TrackedDetection(int(self._ids[t]), float(bound), bool(self._mover[t]), v, note)


VELOCITY_WINDOW_STEPS = 10
"""Most estimates a mover's velocity is fitted over (1 s at dt = 0.1 s)."""
VELOCITY_NOISE_SHARE = 0.25
"""The fit takes the fewest recent estimates whose noise leaves a velocity error under this
share of the mover's top speed. A velocity from two consecutive fused estimates ~1 m off
(paper noise) points anywhere, so a robot can predict the target passing beside it while it
runs it down; one from ten lags a corner by half a second, so with estimates a few cm off a
robot predicts a turning target going on straight. The slope of n samples with noise σ has error
σ·√(12 / (n³ − n)) / dt."""


@functools.lru_cache(maxsize=256)  # a pure function of three floats, asked every step with the same ones
def velocity_samples(sigma_m: float, dt_s: float, max_speed_mps: float) -> int:
    """Return how many recent estimates of position noise ``sigma_m`` the velocity fit needs (2 … the window)."""
    if not (math.isfinite(sigma_m) and sigma_m > 0.0):
        return 2 if sigma_m == 0.0 else VELOCITY_WINDOW_STEPS
    tolerance = VELOCITY_NOISE_SHARE * max_speed_mps * dt_s / sigma_m
    for n in range(2, VELOCITY_WINDOW_STEPS + 1):
        if math.sqrt(12.0 / (n**3 - n)) <= tolerance:
            return n
    return VELOCITY_WINDOW_STEPS


def mover_velocity(steps: np.ndarray, positions_m: np.ndarray, dt_s: float, max_speed_mps: float,
                   sigma_m: float = 0.0) -> np.ndarray:
    """Return a mover's velocity: the least-squares slope of its latest estimates, capped at its top speed.

    ``steps`` (S,) the step numbers of the estimates ``positions_m`` (S, 2), oldest first;
    ``sigma_m`` their noise (per axis), which sets how many of the latest are fitted
    (``velocity_samples``). Fewer than two finite samples give zero (a mover first seen is
    predicted standing).
    """
    k = np.asarray(steps, dtype=float).reshape(-1)
    z = np.asarray(positions_m, dtype=float).reshape(-1, 2)
    good = np.isfinite(z).all(axis=1) & np.isfinite(k)
    k, z = k[good], z[good]
    n = velocity_samples(float(sigma_m), dt_s, max_speed_mps)
    k, z = k[-n:], z[-n:]
    if len(k) < 2 or np.ptp(k) <= 0.0:
        return np.zeros(2)
    t = (k - k.mean()) * dt_s
    v = (t @ (z - z.mean(axis=0))) / float(t @ t)
    speed = float(np.linalg.norm(v))
    if not math.isfinite(speed):
        return np.zeros(2)
    if speed > max_speed_mps:
        v *= max_speed_mps / speed
    return v


class MoverFit:
    """The velocity of movers that keep their identity (the target): a slope over their recent estimates.

    ``add`` this step's estimates (key → (z (2,), σ, top speed)); a key not added loses its
    track (seen again, it is first predicted standing).
    """

    def __init__(self, dt_s: float) -> None:
        self.dt_s = float(dt_s)
        self._tracks: dict[object, list[tuple[int, np.ndarray]]] = {}
        self.velocities: dict[object, np.ndarray] = {}

    def samples(self, key: object) -> int:
        """Return how many estimates of ``key`` its current track holds (0 if it has none)."""
        return len(self._tracks.get(key, ()))

    def add(self, step: int, movers: dict) -> None:
        """Add this step's estimates and fit every follower's velocity (``mover_velocity``)."""
        tracks, velocities = {}, {}
        for key, (z, sigma, max_speed) in movers.items():
            track = [s for s in self._tracks.get(key, []) if s[0] > step - VELOCITY_WINDOW_STEPS]
            track.append((step, np.asarray(z, dtype=float).copy()))
            tracks[key] = track
            velocities[key] = mover_velocity(np.array([k for k, _ in track], dtype=float),
                                             np.array([p for _, p in track]), self.dt_s, max_speed, sigma_m=sigma)
        self._tracks, self.velocities = tracks, velocities
