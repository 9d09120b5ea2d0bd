"""Project camera detections into the map frame, with their covariance (paper §III-B).

A detection m is the entity's position relative to the robot: in the map frame for linear
robots, in the body frame (x forward, y left) for unicycles. The map-frame measurement is
z = x̂ + R(θ̂)·m, and to first order its covariance is C = J P Jᵀ + R C_cam Rᵀ with
J = [I₂ | dR/dθ·m], so the heading's uncertainty and the x/y–θ correlation of the EKF enter
through the Jacobian. A linear robot gets C = P_xy + C_cam (docs/original_implementation.md §5.1).
"""

from __future__ import annotations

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
