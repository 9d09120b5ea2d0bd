"""Remember the extended obstacles' boundary over the steps it stays in view (beyond the paper).

The camera reports the visible boundary as anonymous stretches of noisy samples (docs/camera.md).
Built from one step's samples alone, the cell inherits fresh noise every step, and a robot
that waits beside an obstacle draws, step after step, until one sample lies far enough off to
let it in: with σ_CAM = 0.3 m per sample, two draws of 2σ–3σ in a row carry a robot waiting a
few decimetres from a corner into it. Obstacles are static and a robot knows its own motion
(it sent the command), so it averages what it saw: a memory of boundary points, each a Kalman
filter in the robot's current frame (body for unicycles, map axes for linear robots), moved by
the robot's own step, with the truth's drift as process noise and a floor that keeps about
``window_steps`` measurements.

No identity crosses from the camera: this step's samples are associated with the remembered
points by position alone: each sample with its nearest point within a χ² gate on the
innovation, nearest pairs first, one sample per point. The camera samples fixed points of the
boundary (corners and points anchored at them, at most ``camera.sample_spacing_m`` apart), so
the same point is met again while it stays in view; a stretch's end where a shadow or the
range cuts it slides along its edge, and an average of points of one edge stays on that edge.
A sample paired with its neighbour's point would put the neighbour's place in its own (across
a corner, the polyline would cut a chord inside the obstacle where a face is); that takes a
draw of half the spacing toward the neighbour, 3.3σ at the default 2 m and the paper's σ of
0.3 m, rarer than the 3σ draw that already escapes the inflation of a raw sample; and two
neighbours matched in reverse order are caught (``_keep_order``). A sample no point's gate
holds starts a new point from the measurement: the average is never trusted over the camera.
The cell is built on this step's
stretches with each sample replaced by its average: the topology is always this step's view,
the memory only removes noise. The inflation still covers one measurement (λ_CAM), so the
margin is unchanged and a single draw of the camera's tail no longer carries the boundary
with it. Points unseen for ``window_steps`` steps are forgotten.
"""

from __future__ import annotations

import numpy as np

from .relative import rotation

GATE_CHI2 = 18.42
"""Mahalanobis² of a sample's innovation beyond which it is not a remembered point (χ²₂ at 99.99 %).

A tighter gate rejects the camera's own tail too (at 99 %, one sample in twenty of a
five-sample stretch each step starts afresh and passes its raw noise to the cell)."""


class BoundaryMemory:
    """Average the boundary samples seen over the last steps, in the robot's own frame, with no ids.

    ``unicycle``: points are in the body frame and the motion input is (Δs, Δθ) (eq. 2,
    translating along the old heading); otherwise map-aligned, and the input is v·dt (eq. 1).
    ``drift_cov`` (2, 2) and ``heading_drift_var``: the truth's one-step process noise that the
    robot's own motion model does not know (zero with the noise on the estimate).
    ``window_steps`` ≤ 1: no memory, every stretch passes unchanged (the paper).
    """

    def __init__(self, unicycle: bool, window_steps: int, drift_cov: np.ndarray, heading_drift_var: float = 0.0):
        self.unicycle = unicycle
        self.window_steps = int(window_steps)
        self.drift_cov = np.asarray(drift_cov, dtype=float).reshape(2, 2)
        self.heading_drift_var = float(heading_drift_var) if unicycle else 0.0
        self.restarts = 0  # samples that started a new point although points were remembered, for diagnostics
        self.reset()

    def reset(self) -> None:
        """Forget every point (a restart: the robot no longer knows where it was)."""
        self.points = np.zeros((0, 2))  # (M, 2) relative to the robot, in its current frame
        self.covariances = np.zeros((0, 2, 2))
        self._unseen = np.zeros(0, dtype=int)

    def __len__(self) -> int:
        return len(self.points)

    def move(self, u: np.ndarray) -> None:
        """Carry every point through the robot's own step ``u`` (from ``ekf.command_input``)."""
        u = np.asarray(u, dtype=float).reshape(2)
        if not np.isfinite(u).all():
            self.reset()
            return
        if self.unicycle:
            ds, dtheta = u
            rot = rotation(-dtheta)
            self.points = (self.points - np.array([ds, 0.0])) @ rot.T
            self.covariances = rot @ self.covariances @ rot.T
            r2 = np.einsum("ij,ij->i", self.points, self.points)
            self.covariances = self.covariances + self.heading_drift_var * r2[:, None, None] * np.eye(2)
        else:
            self.points = self.points - u
        self.covariances = self.covariances + self.drift_cov

    def fuse(self, stretches: list[np.ndarray], camera_cov: np.ndarray) -> list[np.ndarray]:
        """Fuse this step's stretches (each (S, 2), every sample with ``camera_cov`` (2, 2)); return their averages."""
        R = np.asarray(camera_cov, dtype=float).reshape(2, 2)
        if self.window_steps <= 1 or not stretches:
            self._unseen += 1
            self._forget()
            return [np.asarray(s, dtype=float).reshape(-1, 2) for s in stretches]
        sizes = [len(s) for s in stretches]
        z = np.concatenate([np.asarray(s, dtype=float).reshape(-1, 2) for s in stretches])
        fused = z.copy()
        matched = np.zeros(len(z), dtype=bool)
        known = np.zeros(len(z), dtype=bool)  # within the gate of some point (matched or ambiguous)
        seen = np.zeros(len(self.points), dtype=bool)
        if len(self.points):
            # The floor on the memory: process noise R/W² keeps about W measurements (steady
            # state P ≈ R/W of a scalar filter with q ≪ r).
            P = self.covariances + R / self.window_steps**2
            S_inv = np.linalg.inv(P + R)
            d = z[None, :, :] - self.points[:, None, :]  # (M, N, 2)
            d2 = np.einsum("mni,mij,mnj->mn", d, S_inv, d)
            # Each sample pairs with its nearest point in the gate, nearest pairs first, one sample per point.
            valid = d2 <= GATE_CHI2  # NaN fails the gate too
            known = valid.any(axis=0)
            cols = np.arange(len(z))
            best = np.argmin(np.where(valid, d2, np.inf), axis=0)
            best_d2 = d2[best, cols]
            match = np.full(len(z), -1)
            taken = np.zeros(len(self.points), dtype=bool)
            for n in np.flatnonzero(known)[np.argsort(best_d2[known])]:
                if not taken[best[n]]:
                    match[n], taken[best[n]] = best[n], True
            match = self._keep_order(match, z, d2, np.cumsum(sizes)[:-1])
            ni = np.flatnonzero(match >= 0)
            mi = match[ni]
            K = P[mi] @ S_inv[mi]
            self.points[mi] = self.points[mi] + np.einsum("kij,kj->ki", K, d[mi, ni])
            C = (np.eye(2) - K) @ P[mi]
            self.covariances[mi] = 0.5 * (C + C.transpose(0, 2, 1))
            fused[ni] = self.points[mi]
            matched[ni] = True
            seen[mi] = True
            self.restarts += int((~matched).sum())
        self._unseen[seen] = 0
        self._unseen[~seen] += 1
        self._forget()
        new = ~known & np.isfinite(z).all(axis=1)  # an ambiguous sample starts no point: it would make more
        self.points = np.vstack([self.points, z[new]])
        self.covariances = np.concatenate([self.covariances, np.broadcast_to(R, (int(new.sum()), 2, 2))])
        self._unseen = np.concatenate([self._unseen, np.zeros(int(new.sum()), dtype=int)])
        return np.split(fused, np.cumsum(sizes)[:-1])

    def _keep_order(self, match: np.ndarray, z: np.ndarray, d2: np.ndarray, breaks: np.ndarray) -> np.ndarray:
        """Return ``match`` (sample → point, −1 none) with no two neighbours of a stretch swapped.

        The cell joins this step's samples in their order, so two neighbouring samples matched
        to points in the reverse order would draw the stretch back and forth (across a corner,
        a chord inside the obstacle in place of a face). Such a pair is matched the other way
        round if both stay in the gate, and left unmatched (raw samples) otherwise.
        """
        first = np.ones(len(z), dtype=bool)
        first[breaks] = False
        first[0] = False  # first[i]: sample i follows sample i − 1 on the same stretch
        for i in np.flatnonzero(first):
            a, b = match[i - 1], match[i]
            if a < 0 or b < 0 or (self.points[b] - self.points[a]) @ (z[i] - z[i - 1]) >= 0.0:
                continue
            if d2[b, i - 1] <= GATE_CHI2 and d2[a, i] <= GATE_CHI2:
                match[i - 1], match[i] = b, a
            else:
                match[i - 1] = match[i] = -1
        return match

    def _forget(self) -> None:
        """Drop the points unseen for the whole window."""
        keep = self._unseen < max(self.window_steps, 1)
        self.points, self.covariances, self._unseen = self.points[keep], self.covariances[keep], self._unseen[keep]
