"""The world's run folder during a run: the recording flushed every step, checkpoints, the final files.

At the end of every step the recording (``recording.Recorder``) is flushed; every
``checkpoint_steps`` steps (``checkpoint.py``) ``metrics.json`` (``"interrupted"``,
``"last_completed_step"``) and ``trajectories.npz`` are replaced atomically, so a world killed
mid-run leaves the run up to its last checkpoint and a recording up to its last step. A write
that fails (a full disk) sets ``write_error``: the world node then ends the run at once.

Memory stays bounded on a long run: at each checkpoint the steps older than one checkpoint
interval leave the trajectory log for ``trajectories.parts/steps_<first step>.npz``; the whole
``trajectories.npz`` (checkpoints and the end) is made from the parts and the steps in
memory, a checkpoint's one block at a time (``write_trajectories_in_blocks``). Once the final
``trajectories.npz`` is written the parts are removed, so a finished run folder holds what it
always held; a killed run's folder may keep them beside its last whole
checkpoint, which readers use as before.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Protocol

import numpy as np

from .checkpoint import CheckpointSchedule
from .run_files import replace_atomically, write_metrics, write_trajectories, write_trajectories_in_blocks
from .trajectory_log import TrajectoryLog
from .world import World

PARTS_DIR = "trajectories.parts"


class Recording(Protocol):
    """What ``RunOnDisk`` needs of the recording (``recording.Recorder``)."""

    path: Path
    error: OSError | None

    def flush(self) -> None: ...

    def close(self) -> None: ...


class RunOnDisk:
    """Keep ``run_dir`` up to date with ``world`` and its ``trajectory`` (module docstring)."""

    def __init__(self, run_dir: Path, world: World, trajectory: TrajectoryLog, checkpoints: CheckpointSchedule,
                 recorder: Recording | None = None) -> None:
        self.run_dir = Path(run_dir)
        self.world = world
        self.trajectory = trajectory
        self.checkpoints = checkpoints
        self.recorder = recorder
        self.write_error = ""  # why the run folder stopped taking writes (a full disk), if it did
        self.flush_s = 0.0  # wall time spent putting the recording on disk at each step's end
        self.written = False  # the final files are written (or must not be: the disk failed)
        self._final: dict[str, np.ndarray] | None = None  # the whole trajectories, once the parts are gone

    def after_step(self) -> None:
        """Flush the recording (every step) and write a checkpoint when one is due."""
        if self.recorder is not None:
            flush_started_s = time.perf_counter()
            self.recorder.flush()
            self.flush_s += time.perf_counter() - flush_started_s
            if self.recorder.error is not None:
                self.write_error = f"{self.recorder.path}: {self.recorder.error.strerror or self.recorder.error}"
                return
        started_s = time.perf_counter()
        if not self.world.done and self.checkpoints.due(self.world.step, started_s):
            try:
                self.write_checkpoint()
            except OSError as err:
                self.write_error = f"{self.run_dir}: {err.strerror or err} (writing a checkpoint)"
                return
            self.checkpoints.done(self.world.step, started_s, time.perf_counter())

    def write_checkpoint(self) -> None:
        """Write metrics.json (``"interrupted"``, ``"last_completed_step"``) and trajectories.npz of the run so far.

        Each file replaces the last atomically: a crash leaves the previous checkpoint whole.
        """
        summary = self.world.metrics.summary()
        summary.update({"interrupted": True, "last_completed_step": self.world.step})
        write_metrics(self.run_dir, summary)
        self._stream_out()
        write_trajectories_in_blocks(self.run_dir, self._parts(), self.trajectory.arrays())

    def _stream_out(self) -> None:
        """Write the steps older than one checkpoint interval to a part file and drop them from memory.

        One interval stays in memory: a robot's outputs of a step may arrive after the world
        moved on (a late robot in real time), and an output of a step streamed out is dropped.
        """
        before = self.world.step - self.checkpoints.every_steps
        rows = self.trajectory.rows_before(before)
        if rows is None:
            return
        path = self.run_dir / PARTS_DIR / f"steps_{self.trajectory.first_step:07d}.npz"
        path.parent.mkdir(exist_ok=True)
        replace_atomically(path, lambda f: np.savez(f, **rows))
        self.trajectory.forget_before(before)

    def _parts(self) -> list[Path]:
        return sorted((self.run_dir / PARTS_DIR).glob("steps_*.npz"))

    def trajectories(self) -> dict[str, np.ndarray]:
        """Return the whole run so far: the parts on disk, then the steps in memory."""
        if self._final is not None:
            return self._final
        parts = []
        for path in self._parts():
            with np.load(path) as part:
                parts.append({name: part[name] for name in part.files})
        return self.trajectory.arrays(parts)

    def write_final(self, interrupted: bool = False) -> bool:
        """Write ``metrics.json`` (+ ``metrics.md``) and ``trajectories.npz`` once; False if the disk refused them."""
        if self.written:
            return True
        self.written = True
        summary = self.world.metrics.summary()
        if interrupted and not self.world.done:
            summary.update({"interrupted": True, "last_completed_step": self.world.step})
        try:
            write_metrics(self.run_dir, summary)
            arrays = self.trajectories()
            write_trajectories(self.run_dir, **arrays)
        except OSError as err:  # a full disk: the last checkpoint stays in place, whole
            self.write_error = f"{self.run_dir}: {err.strerror or err} (writing the final metrics)"
            return False
        if (self.run_dir / PARTS_DIR).exists():  # trajectories.npz is whole: the parts are redundant
            self._final = arrays
            shutil.rmtree(self.run_dir / PARTS_DIR, ignore_errors=True)
        return True

    def cost_line(self, run_s: float) -> str:
        """Return what keeping the run on disk cost, in all and per step of ``run_s`` wall seconds."""
        steps, cost_s = max(self.world.step, 1), self.checkpoints.total_cost_s + self.flush_s
        run_s = max(run_s, 1e-9)
        return (f"keeping the run on disk: {self.checkpoints.count} checkpoints (every "
                f"{self.checkpoints.every_steps} steps) {self.checkpoints.total_cost_s * 1e3:.1f} ms in all, "
                f"recording flushes {self.flush_s * 1e3:.1f} ms in all; per step "
                f"{cost_s / steps * 1e3:.3f} ms of {run_s / steps * 1e3:.1f} ms = "
                f"{100 * cost_s / run_s:.2f} % of the run's wall time")

    def stopped_line(self) -> str:
        """Return why the run stops after a failed write, and what the folder holds."""
        return (f"the run folder stopped taking writes at step {self.world.step}: {self.write_error}; "
                f"run stopped, metrics.json holds step {self.checkpoints.last_step} (the last checkpoint)")

    def final_failed_line(self) -> str:
        """Return why the final files are missing, and what the folder holds instead."""
        return (f"could not write the run's final files: {self.write_error}; "
                f"metrics.json holds step {self.checkpoints.last_step} (the last checkpoint)")

    def give_up(self) -> None:
        """Take no more writes after a failed one and close the recording: what is on disk stays readable."""
        self.written = True  # a final write would fail too, or leave a half file: keep the checkpoint
        self.close()

    def close(self) -> None:
        """Close the recording (complete and readable); safe to call twice."""
        if self.recorder is not None:
            self.recorder.close()
