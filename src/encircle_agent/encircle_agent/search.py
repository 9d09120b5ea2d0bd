"""Where a robot that has lost the target looks for it: the last fused estimate, moved on, near the team.

The paper's search (planner.py, §IV-E1) heads for a random far corner of the cell, which takes a
robot away from where the target went and, in a few searches, out of radio range of its team.
This guide (beyond the paper, the default ``planner.search_method: predicted``) remembers the robot's own
last usable fused target estimate (one the planner would act on: λmax below
``planner.found_threshold_m2``) — its own detections and what its teammates fused into the
packets its radio delivered, nothing else — and, while the robot is lost, returns a point to
search at.

Only an estimate that a measurement informed counts as a sighting. Once nobody in the robot's
component sees the target, the consensus carries it on as the stale block, inflated
(``consensus.unseen_target_inflation``, ×10 a step by default): the same position, λmax ×10. Such
an estimate stays usable for a few steps, and taking it would stamp the frozen position with a
later step and fit the velocity to the frozen samples (four coasting steps leave about a third
of a target's speed, and the prediction two seconds on several metres behind it). So an estimate whose λmax grew by more than √inflation since the step before is coasting
and leaves the last sighting as it is; one a measurement informed shrinks or keeps its λmax.

The search point:

1. the last estimate p moved on by its fitted velocity v (capped at the design bound) for the
   time since, up to ``PREDICT_HORIZON_S`` (the target's path turns; beyond a few seconds a
   straight extrapolation is worth less than staying near where it was seen);
2. a circle about that point whose radius grows with the uncertainty (the design speed times
   the time since), from ``ORBIT_MIN_M`` up to half the camera range: from afar the robot heads
   for the circle's point on its own side (a lost team does not converge on one point), on it
   the robot walks round it and looks behind what hides the target;
3. drawn toward the team: when the point lies more than ``TEAM_LEASH`` · R_c from the centroid
   of the teammates it still hears (their fused positions, from the packets it received), it is
   moved onto that circle, so the robot keeps radio contact and the news of a teammate that
   finds the target reaches it.

A robot that never held the target has no estimate to search at: the planner's own search
applies. Everything here is the robot's own state (THE RULE: no truth, no link table).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .spectrum import largest_eigenvalue

PREDICT_HORIZON_S = 4.0
ORBIT_MIN_M = 3.0
ORBIT_STEP_RAD = math.radians(50.0)
"""How far round the predicted point the orbit goal leads the robot (ahead of its own bearing)."""
TEAM_LEASH = 0.7
"""The search point stays within this share of R_c of the heard teammates' centroid."""


@dataclass(frozen=True)
class LastSighting:
    """The robot's last usable fused target estimate: step, position, fitted velocity."""

    step: int
    position_m: np.ndarray
    velocity_mps: np.ndarray


class SearchGuide:
    """Remember the last usable target estimate; while lost, return the point to search at (module docstring)."""

    def __init__(self, dt_s: float, usable_variance_m2: float, design_speed_mps: float, comm_range_m: float,
                 camera_range_m: float, unseen_inflation: float) -> None:
        """``unseen_inflation``: the consensus's growth of an unseen target's covariance a step (1: none, no coasting test)."""
        self.dt_s = float(dt_s)
        self.usable_variance_m2 = float(usable_variance_m2)
        self.design_speed_mps = float(design_speed_mps)
        self.comm_range_m = float(comm_range_m)
        self.camera_range_m = float(camera_range_m)
        inflation = float(unseen_inflation)
        self.coast_growth = math.sqrt(inflation) if inflation > 1.0 else math.inf
        """λmax growing by more than this factor in one step: nobody measured the target (module docstring)."""
        self.last: LastSighting | None = None
        self._previous_variance_m2 = math.inf

    def observe(self, step: int, target_m: np.ndarray, target_cov: np.ndarray, velocity_mps: np.ndarray | None) -> None:
        """Keep this step's fused target estimate if it is usable (λmax ≤ ``usable_variance_m2``) and not coasting.

        The agent passes ``planner.found_threshold_m2``: an estimate the planner itself would act on.
        Coasting: λmax grew by more than ``coast_growth`` since the previous call (module docstring).
        """
        p = np.asarray(target_m, dtype=float).reshape(2)
        variance = largest_eigenvalue(target_cov)
        coasting = variance > self._previous_variance_m2 * self.coast_growth
        self._previous_variance_m2 = variance if math.isfinite(variance) else math.inf
        if coasting or not np.isfinite(p).all() or not variance <= self.usable_variance_m2:
            return
        v = np.zeros(2) if velocity_mps is None else np.asarray(velocity_mps, dtype=float).reshape(2)
        if not np.isfinite(v).all():
            v = np.zeros(2)
        speed = float(np.linalg.norm(v))
        if speed > self.design_speed_mps > 0.0:
            v = v * (self.design_speed_mps / speed)
        self.last = LastSighting(int(step), p.copy(), v.copy())

    def search_point(self, step: int, position_m: np.ndarray, teammates_m: list[np.ndarray]) -> np.ndarray | None:
        """Return where to search this step, or None without a last estimate (the planner's own search)."""
        if self.last is None:
            return None
        x = np.asarray(position_m, dtype=float).reshape(2)
        elapsed = max(0.0, (step - self.last.step) * self.dt_s)
        predicted = self.last.position_m + self.last.velocity_mps * min(elapsed, PREDICT_HORIZON_S)
        orbit = float(min(max(self.design_speed_mps * elapsed, ORBIT_MIN_M), 0.5 * self.camera_range_m))  # np.clip's
        rel = x - predicted
        distance = float(np.linalg.norm(rel))
        bearing = math.atan2(rel[1], rel[0]) if distance > 1e-9 else 0.0
        # Far off: the rim of the orbit on the robot's own side, not the centre itself, so that a lost
        # team does not converge on one point (the camera covers the centre from the rim, R_cam ≥ 2·orbit).
        # Near it: lead round the predicted point at the orbit radius.
        angle = bearing + (ORBIT_STEP_RAD if distance <= orbit + 1.0 else 0.0)
        point = predicted + orbit * np.array([math.cos(angle), math.sin(angle)])
        mates = [m if type(m) is np.ndarray and m.dtype == np.float64 and m.shape == (2,)
                 else np.asarray(m, dtype=float).reshape(2) for m in teammates_m]
        mates = [m for m in mates if math.isfinite(m[0]) and math.isfinite(m[1])]
        if mates:
            centroid = np.mean(mates, axis=0)
            leash = TEAM_LEASH * self.comm_range_m
            away = point - centroid
            gap = float(np.linalg.norm(away))
            if gap > leash:
                point = centroid + away * (leash / gap)
        return point
