"""Follow the extended obstacles' outlines over the steps they stay in view (beyond the paper).

The paper builds each step's cell from that step's camera outline alone. Each vertex then
carries fresh noise every step, and a robot that waits beside an obstacle draws, step after
step, until one outline lies far enough off to let it in: with σ_CAM = 0.3 m per vertex, two
draws of 2σ–3σ in a row carry a robot waiting a few decimetres from a corner into it.
Obstacles are static, and a robot knows its own
motion (it sent the command), so it can average what it saw: each vertex is a Kalman filter
in the robot's current frame (body for unicycles, map axes for linear robots), moved by the
robot's own step, with the truth's drift as process noise and a floor that keeps about
``window_steps`` measurements in memory. The averaged vertex is about √window times more
precise; the cell still inflates by λ_CAM of one measurement, so the margin is unchanged
and a single draw of the camera's tail no longer carries the outline with it.

A vertex whose new measurement falls outside the gate (a missed command, a restart, a jump
of the world) restarts its outline from the measurement: the average is never trusted over
the camera.

Written by hand: a Kalman filter per vertex with a known, rigid, shared motion is a few array
operations (filterpy's KalmanFilter holds one state; a bank of them would be slower and no
clearer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .relative import rotation

GATE_CHI2 = 18.42
"""Mahalanobis² of a vertex's innovation beyond which its outline restarts (χ²₂ at 99.99 %)."""


@dataclass
class _Outline:
    vertices: np.ndarray  # (V, 2) relative to the robot, in its current frame
    covariances: np.ndarray  # (V, 2, 2)


class OutlineTracker:
    """Average each static obstacle's outline over the steps it stays in view, in the robot's own frame.

    ``unicycle``: vertices are in the body frame and the motion input is (Δs, Δθ) (eq. 2,
    translating along the old heading); otherwise map-aligned, and the input is v·dt (eq. 1).
    ``drift_cov`` (2, 2) and ``heading_drift_var``: the truth's one-step process noise that the
    robot's own motion model does not know (zero with the noise on the estimate).
    ``window_steps`` ≤ 1: no memory, every outline passes unchanged (the paper).
    """

    def __init__(self, unicycle: bool, window_steps: int, drift_cov: np.ndarray, heading_drift_var: float = 0.0):
        self.unicycle = unicycle
        self.window_steps = int(window_steps)
        self.drift_cov = np.asarray(drift_cov, dtype=float).reshape(2, 2)
        self.heading_drift_var = float(heading_drift_var) if unicycle else 0.0
        self._outlines: dict[int, _Outline] = {}
        self.restarts = 0  # outlines restarted by the gate, for diagnostics

    def reset(self) -> None:
        """Forget every outline (a restart: the robot no longer knows where it was)."""
        self._outlines = {}

    def move(self, u: np.ndarray) -> None:
        """Carry every outline through the robot's own step ``u`` (from ``ekf.command_input``)."""
        u = np.asarray(u, dtype=float).reshape(2)
        if not np.isfinite(u).all():
            self.reset()
            return
        for outline in self._outlines.values():
            if self.unicycle:
                ds, dtheta = u
                rot = rotation(-dtheta)
                outline.vertices = (outline.vertices - np.array([ds, 0.0])) @ rot.T
                outline.covariances = rot @ outline.covariances @ rot.T
                r2 = np.einsum("ij,ij->i", outline.vertices, outline.vertices)
                outline.covariances = outline.covariances + self.heading_drift_var * r2[:, None, None] * np.eye(2)
            else:
                outline.vertices = outline.vertices - u
            outline.covariances = outline.covariances + self.drift_cov

    def fuse(self, entity_id: int, vertices: np.ndarray, camera_cov: np.ndarray) -> np.ndarray:
        """Fuse this step's outline (V, 2), each vertex with ``camera_cov`` (2, 2) in the same frame; return the average (V, 2)."""
        z = np.asarray(vertices, dtype=float).reshape(-1, 2)
        R = np.asarray(camera_cov, dtype=float).reshape(2, 2)
        if self.window_steps <= 1:
            return z
        track = self._outlines.get(entity_id)
        if track is None or track.vertices.shape != z.shape:
            return self._start(entity_id, z, R)
        # The floor on the memory: process noise R/W² keeps about W measurements (steady
        # state P ≈ R/W of a scalar filter with q ≪ r).
        P = track.covariances + R / self.window_steps**2
        S = P + R
        innovation = z - track.vertices
        S_inv = np.linalg.inv(S)
        d2 = np.einsum("vi,vij,vj->v", innovation, S_inv, innovation)
        if not np.all(d2 <= GATE_CHI2):  # also catches NaN
            self.restarts += 1
            return self._start(entity_id, z, R)
        K = P @ S_inv
        track.vertices = track.vertices + np.einsum("vij,vj->vi", K, innovation)
        track.covariances = (np.eye(2) - K) @ P
        track.covariances = 0.5 * (track.covariances + track.covariances.transpose(0, 2, 1))
        return track.vertices.copy()

    def _start(self, entity_id: int, z: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Start an outline from this measurement alone and return it."""
        self._outlines[entity_id] = _Outline(z.copy(), np.broadcast_to(R, (len(z), 2, 2)).copy())
        return z.copy()

    def keep_only(self, entity_ids) -> None:
        """Drop the outlines not seen this step (out of range: a new sighting starts afresh)."""
        seen = set(entity_ids)
        self._outlines = {i: o for i, o in self._outlines.items() if i in seen}
