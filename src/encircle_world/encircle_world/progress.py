"""A one-line progress bar on stderr: sim time, robots per mode, minimum clearance."""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping

from encircle_msgs_py.scenario import Scenario


def expected_duration_s(scenario: Scenario) -> float | None:
    """Return how long the run should last in sim time, if it can be known up front."""
    if scenario.end.kind == "duration":
        return scenario.end.duration_s
    return None


class ProgressBar:
    """Redraw one line in place when stderr is a terminal, else print every tenth."""

    def __init__(self, scenario: Scenario, total_s: float | None = None, stream=sys.stderr) -> None:
        self.total_s = total_s if total_s is not None else expected_duration_s(scenario)
        self.stream = stream
        self.tty = stream.isatty()
        self._last_decile = -1
        self.min_clearance = math.inf

    def update(self, t_s: float, modes: Mapping[str, int], clearance_m: float) -> None:
        if math.isfinite(clearance_m):
            self.min_clearance = min(self.min_clearance, clearance_m)
        frac = min(1.0, t_s / self.total_s) if self.total_s else None
        bar = ""
        if frac is not None:
            filled = int(frac * 24)
            bar = "[" + "#" * filled + "." * (24 - filled) + f"] {100 * frac:5.1f}% "
        mode_text = " ".join(f"{m}:{n}" for m, n in sorted(modes.items()))
        line = f"{bar}t={t_s:7.1f}s  {mode_text}  min clearance {self.min_clearance:6.2f} m"
        if self.tty:
            self.stream.write("\r" + line.ljust(100))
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
