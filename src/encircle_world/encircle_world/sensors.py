"""Sensors drawn from the truth: GPS fixes and camera detections (paper §II-A, docs/original_implementation.md §3).

GPS: ``z = x + v``, ``v ~ N(0, R_GPS)`` from the robot's "gps" stream.

Camera (a 360° sensor of range R_cam): every other robot (failed ones too), the target
(``entity_id`` TARGET_ID, kind "target") and every punctual obstacle whose true distance is
≤ R_cam and, if ``occlusion`` is on (beyond the paper), whose line of sight does not cross the
interior of an extended obstacle (touching a vertex is fine). The measurement is the relative
position plus ``n ~ N(0, R_CAM)`` drawn in the detection's frame:

* linear robots: map-aligned axes, frame "map": ``z = p − x + n``;
* unicycles: body frame (x forward, y left), frame "body": ``z = Rot(−θ)(p − x) + n``, θ the
  true heading.

The reported covariance is R_CAM in that frame. Extended obstacles whose polygon lies within
R_cam of the robot (no occlusion test) are reported as ``ObstacleOutline``: every exterior
vertex relative to the robot in the same frame, each with independent N(0, R_CAM) noise.

Order of items (and of the noise draws from the robot's "camera" stream): the target, robots
by ascending id, punctual obstacles by ascending id; then the outlines by ascending id.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from encircle_msgs_py.records import TARGET_ID, Detection, Detections, GpsFix, ObstacleOutline
from encircle_msgs_py.scenario.noise import gaussian_factor, sample_gaussian  # noqa: F401 (re-exported)

from .obstacles import ExtendedObstacles


def gps_fix(robot_id: int, step: int, stamp_s: float, true_position: np.ndarray, covariance: np.ndarray,
            rng: np.random.Generator) -> GpsFix:
    """Return a GPS fix of the true position with N(0, covariance) noise."""
    cov = np.asarray(covariance, dtype=float)
    z = np.asarray(true_position, dtype=float) + sample_gaussian(rng, cov)
    return GpsFix(robot_id=robot_id, step=step, stamp_s=stamp_s, position_m=z, covariance_m2=cov.copy())


def _to_frame(relative: np.ndarray, heading_rad: float | None) -> np.ndarray:
    if heading_rad is None or not math.isfinite(heading_rad):
        return relative
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    # Rot(−θ) applied to row vectors: [x c + y s, −x s + y c].
    return relative @ np.array([[c, -s], [s, c]])


def camera_detections(
    robot_id: int,
    step: int,
    stamp_s: float,
    *,
    position_m: np.ndarray,
    heading_rad: float | None,
    camera_range_m: float,
    covariance_m2: np.ndarray,
    rng: np.random.Generator,
    robot_ids: Sequence[int],
    robot_positions_m: np.ndarray,
    target_m: np.ndarray,
    obstacle_ids: Sequence[int] = (),
    obstacle_positions_m: np.ndarray | None = None,
    extended: ExtendedObstacles | None = None,
    occlusion: bool = True,
) -> Detections:
    """Return what robot ``robot_id`` at its true pose sees this step.

    ``heading_rad`` None (or NaN) means a linear robot (frame "map"); otherwise body frame.
    ``robot_positions_m`` (N, 2) lists every robot of ``robot_ids`` (the observer is skipped).
    """
    x = np.asarray(position_m, dtype=float)
    cov = np.asarray(covariance_m2, dtype=float)
    frame = "map" if heading_rad is None or not math.isfinite(heading_rad) else "body"
    obstacle_positions = (np.zeros((0, 2)) if obstacle_positions_m is None
                          else np.asarray(obstacle_positions_m, dtype=float).reshape(-1, 2))
    kinds = ["target"] + ["robot"] * len(robot_ids) + ["obstacle"] * len(obstacle_ids)
    ids = [TARGET_ID, *robot_ids, *obstacle_ids]
    points = np.vstack([np.asarray(target_m, dtype=float).reshape(1, 2),
                        np.asarray(robot_positions_m, dtype=float).reshape(-1, 2), obstacle_positions])
    not_self = np.array([not (k == "robot" and i == robot_id) for k, i in zip(kinds, ids, strict=True)])
    seen = not_self & (np.linalg.norm(points - x, axis=1) <= camera_range_m)
    if occlusion and extended is not None and len(extended) > 0 and seen.any():
        idx = np.flatnonzero(seen)
        seen[idx[extended.sight_blocked(x, points[idx])]] = False
    idx = np.flatnonzero(seen)
    rel = _to_frame(points[idx] - x, heading_rad) + sample_gaussian(rng, cov, len(idx))
    items = tuple(
        Detection(kind=kinds[k], entity_id=int(ids[k]), relative_position_m=rel[n], covariance_m2=cov.copy(),
                  frame=frame)
        for n, k in enumerate(idx)
    )
    outlines: list[ObstacleOutline] = []
    if extended is not None:
        for k in extended.within(x, camera_range_m):
            verts = extended.vertices(int(k))
            noisy = _to_frame(verts - x, heading_rad) + sample_gaussian(rng, cov, len(verts))
            outlines.append(ObstacleOutline(entity_id=extended.ids[int(k)], vertices_m=noisy,
                                            covariance_m2=cov.copy(), frame=frame))
    return Detections(robot_id=robot_id, step=step, stamp_s=stamp_s, items=items, outlines=tuple(outlines))
