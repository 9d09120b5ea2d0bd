"""When the world writes a checkpoint of its run folder (metrics.json, trajectories.npz) during a run.

A checkpoint is due every ``every_steps`` steps. Its cost grows with the run (it writes every
step so far), so on a long run a due checkpoint waits while the last one cost more than
``budget_fraction`` of the wall time since it: the run never spends more than that share of
its time on checkpoints, and a crash loses at most the steps since the last one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

CHECKPOINT_STEPS = 50  # the world log's heartbeat
BUDGET_FRACTION = 0.01


@dataclass
class CheckpointSchedule:
    """Say when a checkpoint is due and account for what they cost (wall seconds)."""

    every_steps: int = CHECKPOINT_STEPS
    budget_fraction: float = BUDGET_FRACTION
    last_step: int = 0
    count: int = 0
    total_cost_s: float = 0.0
    _last_cost_s: float = field(default=0.0, repr=False)
    _last_end_s: float | None = field(default=None, repr=False)

    def due(self, step: int, now_s: float) -> bool:
        """Return whether step ``step`` (just completed) writes a checkpoint."""
        if self.every_steps <= 0 or step - self.last_step < self.every_steps:
            return False
        return self._last_end_s is None or self._last_cost_s <= self.budget_fraction * (now_s - self._last_end_s)

    def done(self, step: int, started_s: float, ended_s: float) -> None:
        """Record a checkpoint of step ``step`` that ran from ``started_s`` to ``ended_s``."""
        self.last_step = step
        self.count += 1
        self._last_cost_s = ended_s - started_s
        self.total_cost_s += self._last_cost_s
        self._last_end_s = ended_s
