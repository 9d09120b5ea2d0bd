"""The lines the world node prints on its stdout for the launcher: progress, and why it stopped.

The launcher (``encircle_lab.launcher``) reads the world's stdout pipe and shows these lines
as the progress bar and as the reason a run stopped early; everything else the world says
goes to its log (its heartbeat: ``format_heartbeat``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the launcher reads these lines without loading the world
    from .world import World

PROGRESS_PREFIX = "ENCIRCLE_PROGRESS"


def format_progress(t_s: float, modes: Mapping[str, int], clearance_m: float) -> str:
    """Return the world's progress line: ``ENCIRCLE_PROGRESS t_s=1.2 clearance_m=0.53 modes=keep:2``."""
    mode_text = ",".join(f"{m}:{n}" for m, n in sorted(modes.items()))
    return f"{PROGRESS_PREFIX} t_s={t_s!r} clearance_m={clearance_m!r} modes={mode_text}"


def format_heartbeat(world: World, modes: Mapping[str, int], checkpoint_written: bool) -> str:
    """Return the world log's line every ``LOG_EVERY_STEPS`` steps, for whoever reads the log later."""
    saved = " (checkpoint written)" if checkpoint_written else ""
    return (f"step {world.step} done (t = {world.t_s:.1f} s){saved}: {dict(sorted(modes.items()))}, min clearance "
            f"{float(world.last_clearance.min_clearance_m):.2f} m")


STOPPED_PREFIX = "ENCIRCLE_STOPPED"


def format_stopped(why: str) -> str:
    """Return the world's line saying why it stopped the run early (the launcher shows it on stderr).

    It goes through the world's stdout pipe, not its log: a full disk may take the log too.
    """
    return f"{STOPPED_PREFIX} {why}"


def parse_progress(line: str) -> tuple[float, dict[str, int], float] | None:
    """Return (t_s, modes, clearance_m) of a progress line, or None for any other line."""
    if not line.startswith(PROGRESS_PREFIX + " "):
        return None
    try:
        fields = dict(part.split("=", 1) for part in line.split()[1:])
        modes = {}
        for item in filter(None, fields.get("modes", "").split(",")):
            name, count = item.split(":")
            modes[name] = int(count)
        return float(fields["t_s"]), modes, float(fields["clearance_m"])
    except (KeyError, ValueError):
        return None
