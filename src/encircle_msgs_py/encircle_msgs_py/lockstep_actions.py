"""The actions both lockstep state machines return alike (robot_lockstep.py, world_lockstep.py).

Pure data, no ROS: the nodes execute them (log a line, note a dropped message, exit).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class Log:
    """Log a line."""

    level: Literal["debug", "info", "warning", "error"]
    message: str


@dataclass(frozen=True)
class Drop:
    """Drop a message of ``what`` for ``reason`` (the node's rejection log)."""

    what: str
    reason: str


@dataclass(frozen=True)
class Finish:
    """The node is done: exit with ``exit_code``."""

    exit_code: int
