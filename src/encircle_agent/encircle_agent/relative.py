"""Project camera detections into the map frame, with their covariance (paper §III-B).

A detection m is the entity's position relative to the robot: in the map frame for linear
robots, in the body frame (x forward, y left) for unicycles. The map-frame measurement is
z = x̂ + R(θ̂)·m, and to first order its covariance is C = J P Jᵀ + R C_cam Rᵀ with
J = [I₂ | dR/dθ·m], so the heading's uncertainty and the x/y–θ correlation of the EKF enter
through the Jacobian. A linear robot gets C = P_xy + C_cam (docs/original_implementation.md §5.1).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from encircle_msgs_py.records import Detection, DetectionFrame


def rotation(theta: float) -> np.ndarray:
    """Return R(θ), the body-to-map rotation (2, 2)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def project_points(rel: np.ndarray, frame: DetectionFrame, position: np.ndarray,
                   heading: float | None, covariance: np.ndarray,
                   cam_cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project relative points (V, 2) to map-frame points (V, 2) and covariances (V, 2, 2)."""
    rel = np.asarray(rel, dtype=float).reshape(-1, 2)
    x = np.asarray(position, dtype=float).reshape(2)
    P = np.asarray(covariance, dtype=float)
    C_cam = np.asarray(cam_cov, dtype=float)
    if frame == "map":
        return x + rel, np.broadcast_to(P[:2, :2] + C_cam, (len(rel), 2, 2)).copy()
    if frame != "body":
        raise ValueError(f"detection frame must be 'map' or 'body', got {frame!r}")
    if heading is None or P.shape != (3, 3):
        raise ValueError("a body-frame detection needs the robot's heading and its 3×3 covariance")
    rot = rotation(heading)
    drot = np.array([[-rot[1, 0], -rot[0, 0]], [rot[0, 0], -rot[1, 0]]])  # dR/dθ
    points = x + rel @ rot.T  # z = x̂ + R(θ̂)·m
    J = np.zeros((len(rel), 2, 3))
    J[:, :, :2] = np.eye(2)
    J[:, :, 2] = rel @ drot.T  # ∂z/∂θ = dR/dθ·m
    covs = J @ P @ J.transpose(0, 2, 1) + rot @ C_cam @ rot.T  # C = J P Jᵀ + R C_cam Rᵀ
    return points, 0.5 * (covs + covs.transpose(0, 2, 1))


def project_detection(det: Detection, position: np.ndarray, heading: float | None,
                      covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the map-frame measurement z (2,) of a detection and its covariance C (2, 2)."""
    points, covs = project_points(det.relative_position_m, det.frame, position, heading,
                                  covariance, det.covariance_m2)
    return points[0], covs[0]


def relative_covariance(det: Detection, position: np.ndarray, heading: float | None,
                        cov: np.ndarray) -> np.ndarray:
    """Return the covariance of a detection relative to x̂: R C_cam Rᵀ plus the heading's part.

    ``project_detection`` with P's position rows zeroed: J P Jᵀ is then σ_θ²·j jᵀ with j = ∂z/∂θ,
    written out here without the zero products (they add exact zeros, so the bits are the
    projection's; tests/agent/test_agent_relative.py compares the two).
    """
    cam = np.asarray(det.covariance_m2, dtype=float)
    P = np.asarray(cov, dtype=float)
    if det.frame == "map" and P.shape == (2, 2):
        return np.zeros((2, 2)) + cam
    if det.frame != "body" or heading is None or P.shape != (3, 3):
        own = np.zeros_like(P)
        if own.shape == (3, 3):
            own[2, 2] = P[2, 2]
        return project_detection(det, position, heading, own)[1]  # the general case (and its errors)
    rot = rotation(heading)
    drot = np.array([[-rot[1, 0], -rot[0, 0]], [rot[0, 0], -rot[1, 0]]])  # dR/dθ
    j = drot @ np.asarray(det.relative_position_m, dtype=float).reshape(2)
    covs = np.outer(j * P[2, 2], j) + rot @ cam @ rot.T
    return 0.5 * (covs + covs.T)


class Projection:
    """``project_detection``, ``relative_covariance`` and ``camera_in_map`` from one pose (x̂, θ̂, P).

    A step projects all its detections from the same estimate, so R(θ̂), dR/dθ and R C_cam Rᵀ
    (one camera: the same C_cam for every detection, cached by value) are computed once; each
    result is the free function's, operation for operation (tests/agent/test_agent_relative.py).
    """

    def __init__(self, position: np.ndarray, heading: float | None, covariance: np.ndarray) -> None:
        self.position = np.asarray(position, dtype=float).reshape(2)
        self.heading = heading
        self.covariance = np.asarray(covariance, dtype=float)
        self._body = heading is not None and self.covariance.shape == (3, 3)
        self._cam: dict[bytes, np.ndarray] = {}
        if heading is not None:
            self.rot = rotation(heading)
            self.rot_t = self.rot.T
            drot = np.array([[-self.rot[1, 0], -self.rot[0, 0]], [self.rot[0, 0], -self.rot[1, 0]]])  # dR/dθ
            self.drot = drot
            self.drot_t = drot.T
            self._jacobian = np.zeros((1, 2, 3))
            self._jacobian[:, :, :2] = np.eye(2)

    def camera_in_map(self, camera_cov: np.ndarray, frame: str) -> np.ndarray:
        """Return ``cell_bounds.camera_in_map(camera_cov, frame, θ̂)``: R C Rᵀ for ``body``, C otherwise (a copy)."""
        cam = np.asarray(camera_cov, dtype=float)
        if frame != "body" or self.heading is None:
            return cam
        return self._turned(cam).copy()

    def _turned(self, cam: np.ndarray) -> np.ndarray:
        """Return R C Rᵀ, cached by C's value (the cached array itself: not to be changed)."""
        key = cam.tobytes()
        turned = self._cam.get(key)
        if turned is None or cam.shape != (2, 2):
            turned = self.rot @ cam @ self.rot_t
            if cam.shape == (2, 2):
                self._cam[key] = turned
        return turned

    def detection(self, det: Detection) -> tuple[np.ndarray, np.ndarray]:
        """Return ``project_detection(det, x̂, θ̂, P)``: the map-frame z (2,) and C (2, 2)."""
        rel = np.asarray(det.relative_position_m, dtype=float).reshape(-1, 2)
        if len(rel) == 1 and det.frame == "map":  # project_points' map case, its first row
            return (self.position + rel)[0], self.covariance[:2, :2] + np.asarray(det.covariance_m2, dtype=float)
        if det.frame != "body" or not self._body or len(rel) != 1:
            return project_detection(det, self.position, self.heading, self.covariance)
        cam = np.asarray(det.covariance_m2, dtype=float)
        points = self.position + rel @ self.rot_t  # z = x̂ + R(θ̂)·m
        J = self._jacobian.copy()
        J[:, :, 2] = rel @ self.drot_t  # ∂z/∂θ = dR/dθ·m
        covs = J @ self.covariance @ J.transpose(0, 2, 1) + self._turned(cam)
        return points[0], (0.5 * (covs + covs.transpose(0, 2, 1)))[0]

    def detections(self, dets: Sequence[Detection]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``detection`` and ``relative_covariance`` of one frame's point detections at once: z (K, 2), C and C_rel (K, 2, 2).

        A step brings one detection per teammate in sight; one at a time, each paid a dozen
        numpy calls for a few additions. Stacked, they are the same operations on (K, ...)
        arrays (tests/agent/test_agent_relative.py compares the bits).
        """
        frames = {d.frame for d in dets}
        if len(frames) != 1 or (frames != {"map"} and not self._body):  # what the single projection would refuse
            pairs = [self.detection(d) for d in dets]
            return (np.array([z for z, _ in pairs]), np.array([c for _, c in pairs]),
                    np.array([self.relative_covariance(d) for d in dets]))
        rel = np.array([d.relative_position_m for d in dets], dtype=float).reshape(-1, 2)
        cams = np.array([d.covariance_m2 for d in dets], dtype=float).reshape(-1, 2, 2)
        if frames == {"map"}:  # z = x̂ + m, C = P_xy + C_cam
            return self.position + rel, self.covariance[:2, :2] + cams, np.zeros((2, 2)) + cams
        # Products as stacks of single ones: numpy sums a (K, 2) @ (2, 2) product otherwise than K
        # products (1, 2) @ (2, 2), and the bits would differ.
        row = rel[:, None, :]
        turned = self.rot @ cams @ self.rot_t
        points = self.position + (row @ self.rot_t)[:, 0, :]
        J = np.zeros((len(rel), 2, 3))
        J[:, :, :2] = np.eye(2)
        J[:, :, 2] = (row @ self.drot_t)[:, 0, :]
        covs = J @ self.covariance @ J.transpose(0, 2, 1) + turned
        j = (self.drot @ rel[:, :, None])[:, :, 0]  # (K, 2): dR/dθ·m
        own = (j * self.covariance[2, 2])[:, :, None] * j[:, None, :] + turned
        return points, 0.5 * (covs + covs.transpose(0, 2, 1)), 0.5 * (own + own.transpose(0, 2, 1))

    def relative_covariance(self, det: Detection) -> np.ndarray:
        """Return ``relative_covariance(det, x̂, θ̂, P)``: R C_cam Rᵀ plus the heading's part."""
        if det.frame != "body" or not self._body:
            return relative_covariance(det, self.position, self.heading, self.covariance)
        j = self.drot @ np.asarray(det.relative_position_m, dtype=float).reshape(2)
        covs = np.outer(j * self.covariance[2, 2], j) + self._turned(np.asarray(det.covariance_m2, dtype=float))
        return 0.5 * (covs + covs.T)
