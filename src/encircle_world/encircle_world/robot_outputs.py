"""What the robots published, as the world hears it: their latest mode, cell and goal, and how far each output got.

The world node draws the markers and the progress line from the latest cell, goal and mode of
each robot, logs the per-step estimates, target estimates and goals into ``trajectories.npz``
(``TrajectoryLog``), and at the end of a run waits until every live robot's outputs of the last
step are in (``all_heard``). No ROS here: the node hands in decoded records.

The watch outputs come in serialised and wait in a ``WatchQueue``: the world records the bytes
as they came (as ``ros2 bag record`` does: no decode and re-encode) and decodes them only after
the next step's inputs went out, off the lockstep's critical path. The node hands the queue its
decoder and its recorder as functions.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable, Collection, Sequence

import numpy as np

from .trajectory_log import TrajectoryLog

# The watch outputs of a step, each on its own topic (cell stages too when due).
OUTPUTS = ("estimate", "target_estimate", "goal", "cell", "mode")


class RobotOutputs:
    """The robots' watch outputs (module docstring); ``add`` returns the step an output answers."""

    def __init__(self, robot_ids: Sequence[int], trajectory: TrajectoryLog, cell_stage_steps: int,
                 realtime: bool = False) -> None:
        self.ids = tuple(robot_ids)
        self.trajectory = trajectory
        self.cell_stage_steps = int(cell_stage_steps)
        self.realtime = bool(realtime)
        self.modes: dict[int, str] = {}
        self.cells: dict[int, np.ndarray] = {}
        self.goals: dict[int, np.ndarray] = {}
        self._last_estimate_step: dict[int, int] = {}
        self._mode_counts: Counter[int] = Counter()
        self._steps: dict[tuple[int, str], int] = {}  # (robot, output) → the last step heard

    def add(self, name: str, robot_id: int, record) -> int:
        """Note robot ``robot_id``'s output ``name`` (a decoded record); return the step it answers."""
        if name == "mode":
            self.modes[robot_id] = record.mode
            # A mode is unstamped: in lockstep the n-th mode answers step n − 1; in real time
            # (a late robot skips steps) it follows the robot's last estimate.
            self._mode_counts[robot_id] += 1
            step = (self._last_estimate_step.get(robot_id, 0) if self.realtime
                    else self._mode_counts[robot_id] - 1)
        else:
            step = record.step
        if name == "estimate":
            self.trajectory.output("estimates_m", step, robot_id, record.position_m)
            self._last_estimate_step[robot_id] = max(step, self._last_estimate_step.get(robot_id, -1))
        elif name == "target_estimate":
            self.trajectory.output("target_estimates_m", step, robot_id, record.position_m)
        elif name == "goal":
            self.goals[robot_id] = record.position_m
            self.trajectory.output("goals_m", step, robot_id, record.position_m)
        elif name == "cell":
            self.cells[robot_id] = record.vertices_m
        self._steps[(robot_id, name)] = max(step, self._steps.get((robot_id, name), -1))
        return step

    def rejoined(self, robot_id: int, step: int) -> None:
        """Robot ``robot_id`` is live again from ``step``: its next mode answers that step."""
        self._mode_counts[robot_id] = step

    def all_heard(self, robot_id: int, step: int) -> bool:
        """Return whether every output of ``robot_id`` for ``step`` has arrived (cell stages if due)."""
        names = list(OUTPUTS)
        if self.cell_stage_steps > 0 and step % self.cell_stage_steps == 0:
            names.append("cell_stages")
        return all(self._steps.get((robot_id, name), -1) >= step for name in names)

    def mode_counts(self, live_ids: Collection[int]) -> Counter:
        """Return the robots per mode, as last reported (``failed`` for robots the world failed)."""
        return Counter(self.modes.get(i, "search") if i in live_ids else "failed" for i in self.ids)


class WatchQueue:
    """The robots' serialised watch outputs, waiting to be decoded, noted and recorded (module docstring).

    ``decode(name, robot_id, raw)`` returns the record, or None for a message it dropped;
    ``on_mode(robot_id, mode)`` hears every mode (the smoothness metric); ``record(name,
    robot_id, raw, step)`` records the bytes stamped with the step they answer.
    """

    def __init__(self, outputs: RobotOutputs, decode: Callable[[str, int, bytes], object | None],
                 on_mode: Callable[[int, str], None],
                 record: Callable[[str, int, bytes, int], None] | None = None) -> None:
        self.outputs = outputs
        self.decode = decode
        self.on_mode = on_mode
        self.record = record
        self.pending: deque[tuple[str, int, bytes]] = deque()

    def put(self, name: str, robot_id: int, raw: bytes) -> None:
        """Queue robot ``robot_id``'s serialised output ``name``; nothing else on the critical path."""
        self.pending.append((name, robot_id, raw))

    def drain(self) -> None:
        """Decode, note and record every queued output, in arrival order (a mode's step is its count)."""
        while self.pending:
            name, robot_id, raw = self.pending.popleft()
            record = self.decode(name, robot_id, raw)
            if record is None:
                continue
            if name == "mode":
                self.on_mode(robot_id, record.mode)  # mode_switches_per_10s
            step = self.outputs.add(name, robot_id, record)
            if self.record is not None:
                self.record(name, robot_id, raw, step)
