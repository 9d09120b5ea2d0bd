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

The reported covariance is R_CAM in that frame. Punctual obstacles carry no id (``entity_id``
None) and are listed by measured distance: the camera does not tell one from another, nor
whether it moves; the robot tracks them itself (encircle_agent/tracking.py).

Extended obstacles (docs/camera.md): only the parts of their boundary in line of sight from
the true position (every polygon occludes, its own back faces included) and within R_cam,
as ``BoundaryStretch`` polylines of noisy samples, each with independent N(0, R_CAM) noise in
the same frame: the stretch's two ends, every corner it turns at, and on each edge the points
that divide the edge into equal parts no longer than ``sample_spacing_m``, anchored at its
corners (so the same physical points are seen step after step while they stay in view).
Corners must be samples: a chord across a convex corner lies inside the obstacle. Stretches
carry no id and are listed by the measured distance of their nearest sample.

Order of the noise draws from the robot's "camera" stream: the target, robots by ascending
id, punctual obstacles by ascending id; then the stretches, polygon by polygon in id order,
counter-clockwise.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from encircle_msgs_py.records import TARGET_ID, BoundaryStretch, Detection, Detections, GpsFix
from encircle_msgs_py.scenario.noise import gaussian_factor, sample_gaussian  # noqa: F401 (re-exported)

from .obstacles import EdgePiece, ExtendedObstacles

DEFAULT_SAMPLE_SPACING_M = 2.0
"""Longest gap between two samples along an edge (``camera.sample_spacing_m``)."""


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
    sample_spacing_m: float = DEFAULT_SAMPLE_SPACING_M,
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
    named = [n for n, k in enumerate(idx) if kinds[k] != "obstacle"]
    anonymous = sorted((n for n, k in enumerate(idx) if kinds[k] == "obstacle"),
                       key=lambda n: float(np.linalg.norm(rel[n])))
    items = tuple(
        Detection(kind=kinds[idx[n]], entity_id=None if kinds[idx[n]] == "obstacle" else int(ids[idx[n]]),
                  relative_position_m=rel[n], covariance_m2=cov.copy(), frame=frame)
        for n in named + anonymous
    )
    stretches: list[BoundaryStretch] = []
    if extended is not None and len(extended) > 0:
        for chain in extended.visible_boundary(x, camera_range_m):
            true = sample_stretch(chain, sample_spacing_m)
            noisy = _to_frame(true - x, heading_rad) + sample_gaussian(rng, cov, len(true))
            stretches.append(BoundaryStretch(points_m=noisy, covariance_m2=cov.copy(), frame=frame))
    stretches.sort(key=lambda st: float(np.linalg.norm(st.points_m, axis=1).min()))
    return Detections(robot_id=robot_id, step=step, stamp_s=stamp_s, items=items, stretches=tuple(stretches),
                      frame=frame)


def sample_stretch(chain: list[EdgePiece], spacing_m: float) -> np.ndarray:
    """Return the samples (S, 2) of one visible stretch: its ends, its corners and the anchored points between.

    On each edge the samples are the points a + (k/n)(b − a), n = ⌈‖b − a‖ / spacing⌉, that fall
    inside the visible piece: fixed on the obstacle, so a robot that moves sees the same ones.
    """
    pts = [chain[0].a_m + chain[0].t0 * (chain[0].b_m - chain[0].a_m)]
    for q in chain:
        n = max(1, math.ceil(float(np.linalg.norm(q.b_m - q.a_m)) / spacing_m))
        t = np.arange(1, n) / n
        t = t[(t > q.t0 + 1e-9) & (t < q.t1 - 1e-9)]
        pts.extend(q.a_m + t[:, None] * (q.b_m - q.a_m))
        pts.append(q.a_m + q.t1 * (q.b_m - q.a_m))
    return np.array(pts)
