"""The target's motion: a kinematic point along its path at constant speed (docs/original_implementation.md §10.1).

Paths (``TargetSpec.path``):

* ``waypoints``: the polyline at constant speed by arc length; ``loop`` closes it back to the
  first waypoint and repeats it forever (``duration_s`` is then infinite, so the run needs
  ``end.duration_s``). Zero-length segments are dropped.
* ``circle``: counter-clockwise about ``center_m``, starting at the angle ``heading_rad``.
* ``figure_eight``: the lemniscate of Gerono ``(2r sin u, r sin 2u)`` rotated by
  ``heading_rad`` about ``center_m``: two lobes, each 2r long and 2r wide (half-width r),
  starting at the crossing point.
* ``line``: the segment of ``length_m`` centred on ``center_m`` along ``heading_rad``, run once
  (``laps`` does not apply to a line).

Circles and figure-eights run ``laps`` times (fractions allowed). Parametric paths are
re-parametrised by arc length from a dense sampling, so the speed is constant to ~1e-6.
The target holds its start point for ``start_delay_s`` and its end point after the path.
It follows the constant speed exactly: the reference's per-segment step rounding
(docs/original_implementation.md §2.5, §11.18) is not reproduced.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from encircle_msgs_py.scenario.model import ParametricPath, TargetSpec, WaypointPath

_SAMPLES_PER_LAP = 20001


def _rotation(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


class TargetPath:
    """The target's true position and velocity as functions of time."""

    def __init__(self, spec: TargetSpec) -> None:
        self.speed_mps = float(spec.speed_mps)
        self.start_delay_s = float(spec.start_delay_s)
        path = spec.path
        if isinstance(path, WaypointPath):
            self._init_polyline(path)
        else:
            self._init_parametric(path)
        self.duration_s = (
            math.inf if math.isinf(self._total_m) else self.start_delay_s + self._total_m / self.speed_mps
        )

    # -- construction -------------------------------------------------------------------------

    def _init_polyline(self, path: WaypointPath) -> None:
        pts = np.asarray(path.waypoints_m, dtype=float)
        if path.loop and np.any(pts[-1] != pts[0]):
            pts = np.vstack([pts, pts[:1]])
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 0.0])
        self._vertices = pts[keep]
        self._s_table = np.concatenate([[0.0], np.cumsum(seg[seg > 0.0])])
        self._lap_m = float(self._s_table[-1])
        self._shape: Callable[[np.ndarray], np.ndarray] | None = None
        self._tangent: Callable[[np.ndarray], np.ndarray] | None = None
        self._total_m = math.inf if (path.loop and self._lap_m > 0.0) else self._lap_m

    def _init_parametric(self, path: ParametricPath) -> None:
        c = np.asarray(path.center_m, dtype=float)
        r = float(path.radius_m)
        rot = _rotation(path.heading_rad)
        if path.kind == "circle":
            h = float(path.heading_rad)

            def shape(u):
                return c + r * np.stack([np.cos(h + u), np.sin(h + u)], axis=-1)

            def tangent(u):
                return r * np.stack([-np.sin(h + u), np.cos(h + u)], axis=-1)

            laps = float(path.laps)
        elif path.kind == "figure_eight":

            def shape(u):
                local = np.stack([2.0 * r * np.sin(u), r * np.sin(2.0 * u)], axis=-1)
                return c + local @ rot.T

            def tangent(u):
                local = np.stack([2.0 * r * np.cos(u), 2.0 * r * np.cos(2.0 * u)], axis=-1)
                return local @ rot.T

            laps = float(path.laps)
        else:  # line
            d = rot[:, 0]
            half = 0.5 * float(path.length_m)

            def shape(u):
                return c + np.multiply.outer((u / math.pi - 1.0) * half, d)

            def tangent(u):
                return np.multiply.outer(np.full_like(u, half / math.pi), d)

            laps = 1.0
        u = np.linspace(0.0, 2.0 * math.pi, _SAMPLES_PER_LAP)
        pts = shape(u)
        self._u_table = u
        self._s_table = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        self._lap_m = float(self._s_table[-1])
        self._shape, self._tangent = shape, tangent
        self._total_m = laps * self._lap_m

    # -- queries -----------------------------------------------------------------------------

    def _arc_length(self, t_s: float) -> float:
        return float(np.clip((t_s - self.start_delay_s) * self.speed_mps, 0.0, self._total_m))

    def _lap_position(self, s: float) -> float:
        if self._lap_m <= 0.0:
            return 0.0
        if s >= self._total_m and not math.isinf(self._total_m):
            laps = self._total_m / self._lap_m
            frac = laps - math.floor(laps)
            return self._lap_m if frac == 0.0 else frac * self._lap_m
        return s % self._lap_m

    def position_at(self, t_s: float) -> np.ndarray:
        """Return the target's true position (2,) at time ``t_s``."""
        s = self._lap_position(self._arc_length(t_s))
        if self._shape is None:
            return np.array([np.interp(s, self._s_table, self._vertices[:, k]) for k in range(2)])
        return self._shape(np.array(np.interp(s, self._s_table, self._u_table)))

    def velocity_at(self, t_s: float) -> np.ndarray:
        """Return the target's velocity (2,) at time ``t_s``: zero before its start and after its end."""
        s_raw = (t_s - self.start_delay_s) * self.speed_mps
        if s_raw < 0.0 or s_raw >= self._total_m or self._lap_m <= 0.0:
            return np.zeros(2)
        s = s_raw % self._lap_m
        if self._shape is None:
            k = int(np.clip(np.searchsorted(self._s_table, s, side="right") - 1, 0, len(self._vertices) - 2))
            d = self._vertices[k + 1] - self._vertices[k]
        else:
            d = self._tangent(np.array(np.interp(s, self._s_table, self._u_table)))
        return self.speed_mps * d / np.linalg.norm(d)
