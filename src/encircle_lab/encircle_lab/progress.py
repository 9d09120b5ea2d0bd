"""One-line progress on stderr: a run's (sim time, percent and ETA, robots per mode, minimum
clearance) and a report's (which figure, the animation's frames)."""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Mapping

from encircle_msgs_py.scenario import Scenario

MIN_FRACTION_FOR_ETA = 0.02  # below this the wall-clock rate is mostly start-up, not the run


def expected_duration_s(scenario: Scenario) -> float | None:
    """Return how long the run lasts in sim time: its ``end.duration_s``, or where the target's path ends.

    None when it cannot be known up front (a looping path without ``end.duration_s``).
    """
    from encircle_world.target import TargetPath

    end = scenario.end
    if end.kind == "duration":
        return end.duration_s
    limit = TargetPath(scenario.target).duration_s
    if end.duration_s is not None:
        limit = min(limit, float(end.duration_s))
    return limit if math.isfinite(limit) else None


def format_duration(seconds: float) -> str:
    """Return ``1h02m``, ``3m07s`` or ``42s``."""
    s = max(0, round(seconds))
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


class ProgressBar:
    """Redraw one line in place when stderr is a terminal, else print every tenth.

    With a known end: a bar, the percent done and an ETA from the wall-clock rate so far.
    """

    def __init__(self, scenario: Scenario, total_s: float | None = None, stream=sys.stderr,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.total_s = total_s if total_s is not None else expected_duration_s(scenario)
        self.stream = stream
        self.tty = stream.isatty()
        self.clock = clock
        self._started = clock()
        self._last_decile = -1
        self.min_clearance = math.inf

    def eta_s(self, frac: float) -> float | None:
        """Return the wall-clock seconds left at fraction ``frac`` done, None while too early to tell."""
        if frac < MIN_FRACTION_FOR_ETA:
            return None
        return (self.clock() - self._started) * (1.0 - frac) / frac

    def line(self, t_s: float, modes: Mapping[str, int], clearance_m: float) -> str:
        """Return the progress line for sim time ``t_s`` (and note the clearance)."""
        if math.isfinite(clearance_m):
            self.min_clearance = min(self.min_clearance, clearance_m)
        frac = min(1.0, t_s / self.total_s) if self.total_s else None
        bar = ""
        if frac is not None:
            filled = int(frac * 24)
            eta = self.eta_s(frac)
            bar = ("[" + "#" * filled + "." * (24 - filled) + f"] {100 * frac:5.1f}% "
                   + (f"ETA {format_duration(eta):>6}  " if eta is not None else "ETA     ?  "))
        mode_text = " ".join(f"{m}:{n}" for m, n in sorted(modes.items()))
        return f"{bar}t={t_s:7.1f}s  {mode_text}  min clearance {self.min_clearance:6.2f} m"

    def update(self, t_s: float, modes: Mapping[str, int], clearance_m: float) -> None:
        line = self.line(t_s, modes, clearance_m)
        frac = min(1.0, t_s / self.total_s) if self.total_s else None
        if self.tty:
            self.stream.write("\r" + line.ljust(110))
            self.stream.flush()
        else:
            decile = int(10 * frac) if frac is not None else int(t_s // 10)
            if decile != self._last_decile:
                self._last_decile = decile
                self.stream.write(line + "\n")

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


class TaskProgress:
    """A report's progress: ``report: animation.gif  frame 40/120``, redrawn in place on a terminal.

    Called as ``progress(what, done, total)``; off a terminal it prints each new ``what`` once
    and every quarter of its steps.
    """

    def __init__(self, prefix: str = "report", stream=sys.stderr) -> None:
        self.prefix = prefix
        self.stream = stream
        self.tty = stream.isatty()
        self._last: tuple[str, int] | None = None

    def __call__(self, what: str, done: int, total: int) -> None:
        steps = f"  {done}/{total}" if total > 1 else ""
        line = f"{self.prefix}: {what}{steps}"
        if self.tty:
            self.stream.write("\r" + line.ljust(80))
            self.stream.flush()
            return
        quarter = 4 * done // total if total > 0 else 0
        if self._last != (what, quarter):
            self._last = (what, quarter)
            self.stream.write(line + "\n")

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
