"""What the world publishes at the start of step k, as messages: the clock, each robot's inputs, the links, the step.

Each robot's radio is told whom it hears (its reception), and nothing of the others' links;
a robot the world failed gets its reception but no GPS fix nor detections.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Header

from ..records import Detections, GpsFix, LinkTable, Reception
from .announcements import encode_clock, encode_step
from .detections import encode_detections
from .links import encode_link_table, encode_reception
from .poses import encode_gps_fix
from .stamps import sim_time_s


@dataclass(frozen=True)
class StepInputs:
    """Step k's messages: ``gps`` and ``detections`` per live robot, ``receptions`` per robot."""

    clock: Clock
    gps: Mapping[int, PoseWithCovarianceStamped]
    detections: Mapping[int, DiagnosticArray]
    receptions: Mapping[int, DiagnosticArray]
    links: DiagnosticArray
    step: Header


def encode_step_inputs(step: int, dt_s: float, robot_ids: Sequence[int], gps: Mapping[int, GpsFix],
                       detections: Mapping[int, Detections], links: LinkTable) -> StepInputs:
    """Encode step ``step``'s inputs, all stamped t_k; ``gps`` and ``detections`` hold the live robots."""
    return StepInputs(clock=encode_clock(sim_time_s(step, dt_s)),
                      gps={i: encode_gps_fix(gps[i]) for i in robot_ids if i in gps},
                      detections={i: encode_detections(detections[i]) for i in robot_ids if i in gps},
                      receptions={i: encode_reception(Reception.of(links, i)) for i in robot_ids},
                      links=encode_link_table(links), step=encode_step(step, dt_s))
