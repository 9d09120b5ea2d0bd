"""How smoothly each robot moved: turn-rate saturation, turn sign changes and keep/reach switches (beyond the paper).

A unicycle under eq. 22 with k_p = 1/Δt turns at ω_max for any heading error above ω_max·Δt
and, near its goal, flips the sense of its turn whenever the goal's bearing crosses its axis:
the chatter these figures measure. They are scored from what the world applied (the command
after the body's saturation, eq. 20) and from the modes the robots reported.

* ``turn_rate_saturation_share``: the share of a unicycle's commanded steps with
  |ω| ≥ (1 − 1e-6)·ω_max; null for a linear robot.
* ``turn_sign_changes_per_s``: sign changes of ω between consecutive turning steps
  (|ω| > 1 % of ω_max; steps turning less are skipped, not counted as a change), per second of
  commanded steps; null for a linear robot.
* ``mode_switches_per_10s``: switches between ``keep`` and ``reach`` (either way; a pass through
  ``search`` or ``stopped`` in between counts when the mode on either side differs) per 10 s
  of the run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

SATURATED_FRACTION = 1.0 - 1.0e-6
TURNING_FRACTION = 0.01
_KEEP_REACH = ("keep", "reach")


class SmoothnessRecorder:
    """Accumulate per-robot turn rates and modes; summarise them as the three figures above."""

    def __init__(self, dynamics: Mapping[int, str], max_turn_rate_radps: Mapping[int, float], dt_s: float) -> None:
        self._dynamics = dict(dynamics)
        self._max_turn = {i: float(w) for i, w in max_turn_rate_radps.items()}
        self._dt = float(dt_s)
        self._steps = dict.fromkeys(self._dynamics, 0)
        self._saturated = dict.fromkeys(self._dynamics, 0)
        self._sign_changes = dict.fromkeys(self._dynamics, 0)
        self._last_sign = dict.fromkeys(self._dynamics, 0.0)
        self._last_mode: dict[int, str] = {}
        self._switches = dict.fromkeys(self._dynamics, 0)

    def record_turn(self, robot_id: int, angular_radps: float) -> None:
        """Note the turn rate the world applied to ``robot_id`` this step (after saturation)."""
        if robot_id not in self._steps or self._dynamics[robot_id] != "unicycle":
            return
        w, limit = float(angular_radps), self._max_turn[robot_id]
        self._steps[robot_id] += 1
        if abs(w) >= SATURATED_FRACTION * limit:
            self._saturated[robot_id] += 1
        if abs(w) > TURNING_FRACTION * limit:
            sign = math.copysign(1.0, w)
            if self._last_sign[robot_id] != 0.0 and sign != self._last_sign[robot_id]:
                self._sign_changes[robot_id] += 1
            self._last_sign[robot_id] = sign

    def record_mode(self, robot_id: int, mode: str) -> None:
        """Note the mode ``robot_id`` reported; a change between ``keep`` and ``reach`` counts as a switch."""
        if robot_id not in self._switches or mode not in _KEEP_REACH:
            return
        last = self._last_mode.get(robot_id)
        if last is not None and last != mode:
            self._switches[robot_id] += 1
        self._last_mode[robot_id] = mode

    def summary(self, duration_s: float) -> dict[str, dict[str, float | None]]:
        """Return ``{robot_id: {turn_rate_saturation_share, turn_sign_changes_per_s, mode_switches_per_10s}}``."""
        out = {}
        for i, dyn in self._dynamics.items():
            steps = self._steps[i]
            unicycle = dyn == "unicycle" and steps > 0
            out[str(i)] = {
                "turn_rate_saturation_share": self._saturated[i] / steps if unicycle else None,
                "turn_sign_changes_per_s": self._sign_changes[i] / (steps * self._dt) if unicycle else None,
                "mode_switches_per_10s": 10.0 * self._switches[i] / duration_s if duration_s > 0 else None,
            }
        return out

