"""When each of the world's steps began, for the benchmark's step profile (``ENCIRCLE_PROFILE_DIR``).

The world node marks the moment each step's inputs go out (wall clock and the process's CPU
time) with the messages its subscriptions were handed so far; at the end of a run, when the
profile folder is set, ``write`` adds the end as a last mark and writes the world's
``StepProfile``. With profiling off (no folder) it keeps nothing: a long run's memory stays
flat. No ROS here.
"""

from __future__ import annotations

import time
from collections.abc import Mapping

from encircle_msgs_py.step_profile import StepProfile, cpu_s, profile_dir


class StepTimes:
    """The start of every step: wall time (``perf_counter``), CPU time and deliveries so far."""

    def __init__(self) -> None:
        self.folder = profile_dir()  # None: profiling off, nothing kept
        self.wall_s: list[float] = []
        self.cpu_s: list[float] = []
        self.deliveries: list[dict[str, int]] = []

    def mark(self, deliveries: Mapping[str, int]) -> None:
        """Note that a step begins now, with ``deliveries`` handed to the subscriptions so far."""
        if self.folder is None:
            return
        self.wall_s.append(time.perf_counter())
        self.cpu_s.append(cpu_s())
        self.deliveries.append(dict(deliveries))

    def write(self, deliveries: Mapping[str, int], clock_subscribers: int, steps: int) -> None:
        """Mark the end and write the world's step profile, when a profile folder is set."""
        if self.folder is None:
            return
        self.mark(deliveries)
        StepProfile("world").write(self.folder, step_start_s=self.wall_s, step_start_cpu_s=self.cpu_s,
                                   step_deliveries=self.deliveries, clock_subscribers=clock_subscribers,
                                   steps=steps)
