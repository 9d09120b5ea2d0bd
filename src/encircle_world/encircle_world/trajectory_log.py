"""A run's trajectories, step by step: what ``trajectories.npz`` holds, for the harness and the world node alike.

The truth at every step (T+1: before step 0 and after each step), the commands the world
applied and each robot's published estimate, target estimate and goal per step (T; NaN where
a robot gave none: failed, or its message never came). The harness and the world node log the
same quantities through ``TrajectoryLog``, so a scenario and seed give the same arrays on both
paths. On a long run the world streams the older steps out of memory (``rows_before``, then
``forget_before``; ``run_on_disk.py`` writes them to the run folder) and hands them back to
``arrays`` when it writes the whole file.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from encircle_msgs_py.records import Command

from .world import World

# The per-robot outputs, keyed as ``trajectories.npz`` names them.
OUTPUTS = ("estimates_m", "target_estimates_m", "goals_m")
TRAJECTORY_FIELDS = ("times_s", "positions_m", "headings_rad", "target_m", "obstacles_m", "commands",
                     "min_clearance_m", *OUTPUTS)  # what trajectories.npz holds


class TrajectoryLog:
    """Collect the truth after each step of ``world`` and the robots' outputs per step; ``arrays()`` is the npz."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.ids: tuple[int, ...] = tuple(world.robot_ids)
        self._column = {i: n for n, i in enumerate(self.ids)}
        self._times: list[float] = []
        self._positions: list[np.ndarray] = []
        self._headings: list[np.ndarray] = []
        self._target: list[np.ndarray] = []
        self._obstacles: list[np.ndarray] = []
        self._applied: list[np.ndarray] = []  # (N, 3) per step: linear x, linear y, angular z
        self._clearance: list[float] = []
        self._outputs: dict[str, dict[tuple[int, int], np.ndarray]] = {name: {} for name in OUTPUTS}
        self.first_step = 0  # the first step still in memory (the earlier ones were streamed out)
        self.late_outputs = 0  # outputs of steps already streamed out, dropped
        self._truth()

    @property
    def steps(self) -> int:
        """Return how many steps were logged."""
        return self.first_step + len(self._applied)

    def _truth(self) -> None:
        truth = self.world.truth()
        self._times.append(self.world.t_s)
        self._positions.append(truth.robot_positions_m.copy())
        self._headings.append(truth.robot_headings_rad.copy())
        self._target.append(truth.target_m.copy())
        self._obstacles.append(truth.obstacle_positions_m.copy())

    def output(self, name: str, step: int, robot_id: int, xy: Sequence[float] | np.ndarray) -> None:
        """Log robot ``robot_id``'s output ``name`` (one of ``OUTPUTS``) of step ``step`` (the latest one wins)."""
        if step < self.first_step:
            self.late_outputs += 1
            return
        self._outputs[name][(step, robot_id)] = np.asarray(xy, dtype=float)

    def step_done(self, commands: Mapping[int, Command]) -> None:
        """Log a step the world just applied with ``commands`` (a robot without one applied zero)."""
        applied = np.zeros((len(self.ids), 3))
        for n, i in enumerate(self.ids):
            if i in commands:
                c = commands[i]
                applied[n] = (c.linear_mps[0], c.linear_mps[1], c.angular_radps)
        self._applied.append(applied)
        clearance = self.world.last_clearance
        self._clearance.append(float(clearance.min_clearance_m) if clearance is not None else np.nan)
        self._truth()

    def _per_step(self, log: Mapping[tuple[int, int], np.ndarray], end: int) -> np.ndarray:
        first = self.first_step
        out = np.full((end - first, len(self.ids), 2), np.nan)
        for (k, i), xy in log.items():
            if first <= k < end:
                out[k - first, self._column[i]] = xy
        return out

    def _block(self, steps: int, truth_rows: int) -> dict[str, np.ndarray]:
        """Return the first ``steps`` per-step rows and ``truth_rows`` truth rows held in memory."""
        n = len(self.ids)
        return {
            "times_s": np.asarray(self._times[:truth_rows]),
            "positions_m": np.asarray(self._positions[:truth_rows]).reshape(-1, n, 2),
            "headings_rad": np.asarray(self._headings[:truth_rows]).reshape(-1, n),
            "target_m": np.asarray(self._target[:truth_rows]).reshape(-1, 2),
            "obstacles_m": np.asarray(self._obstacles[:truth_rows]).reshape(truth_rows, -1, 2),
            "commands": np.asarray(self._applied[:steps]).reshape(steps, n, 3),
            "min_clearance_m": np.asarray(self._clearance[:steps], dtype=float),
            **{name: self._per_step(self._outputs[name], self.first_step + steps) for name in OUTPUTS},
        }

    def arrays(self, earlier: Sequence[Mapping[str, np.ndarray]] = ()) -> dict[str, np.ndarray]:
        """Return the run so far as ``trajectories.npz`` holds it: the truth per step (T+1), the rest per step (T).

        ``earlier``: the blocks streamed out of memory (``rows_before``), in step order.
        """
        held = self._block(len(self._applied), len(self._times))
        if not earlier:
            return held
        return {name: np.concatenate([*(block[name] for block in earlier), held[name]]) for name in TRAJECTORY_FIELDS}

    def rows_before(self, step: int) -> dict[str, np.ndarray] | None:
        """Return the rows of the steps from ``first_step`` to before ``step`` (None if there are none)."""
        count = min(step, self.steps) - self.first_step
        return self._block(count, count) if count > 0 else None

    def forget_before(self, step: int) -> None:
        """Drop the rows of the steps before ``step`` from memory (``rows_before`` handed them out)."""
        count = min(step, self.steps) - self.first_step
        if count <= 0:
            return
        for rows in (self._times, self._positions, self._headings, self._target, self._obstacles, self._applied,
                     self._clearance):
            del rows[:count]
        self.first_step += count
        for log in self._outputs.values():
            for key in [key for key in log if key[0] < self.first_step]:
                del log[key]
