"""The team's minimum clearance per class, each step of a harness run: what safety and the benchmark score."""

from __future__ import annotations

import math

import numpy as np

from .harness import HarnessObserver

CLASSES = ("robot_robot", "robot_obstacle", "robot_target")
CLASS_LABELS = {"robot_robot": "robot–robot", "robot_obstacle": "robot–obstacle", "robot_target": "robot–target"}
PERCENTILES = (1, 5, 50)
HIST_EDGES_M = np.round(np.arange(-0.5, 10.0 + 1e-9, 0.05), 6)
"""Histogram bins of the per-step minima [m]; values beyond the last edge count in the last bin."""


class ClearanceProbe(HarnessObserver):
    """Keep the team's minimum clearance per class, every step (after ``World.apply``)."""

    def __init__(self) -> None:
        self.series: dict[str, list[float]] = {c: [] for c in CLASSES}

    def step_done(self, world, reports, commands) -> None:
        c = world.last_clearance
        for cls, value in zip(CLASSES, (c.min_robot_clearance_m, c.min_obstacle_clearance_m,
                                        c.min_target_clearance_m), strict=True):
            self.series[cls].append(value if math.isfinite(value) else math.nan)


def class_summary(values: np.ndarray) -> dict:
    """Return min, percentiles and histogram counts of one class's per-step minima (NaN: nothing to measure)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"steps": 0, "min_m": None, **{f"p{p}_m": None for p in PERCENTILES}, "hist": None}
    counts, _ = np.histogram(np.clip(v, HIST_EDGES_M[0], HIST_EDGES_M[-1]), bins=HIST_EDGES_M)
    return {"steps": int(v.size), "min_m": float(v.min()),
            **{f"p{p}_m": float(np.percentile(v, p)) for p in PERCENTILES}, "hist": counts.tolist()}
