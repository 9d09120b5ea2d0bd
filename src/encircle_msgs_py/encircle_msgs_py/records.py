"""The records that cross between the world and the robots, and between robots.

Plain frozen dataclasses over numpy arrays, with no ROS in them: the world core produces
them, the agent core consumes them, the in-process harness passes them directly and the ROS
nodes carry them through the codecs in ``codecs.py``. Shapes are noted per field.

Entity ids: robots are numbered from 1 (the scenario's ids); in the consensus state the
target is entity ``TARGET_ID`` = 0. The camera does not know which punctual obstacle it sees
(kind "obstacle", ``entity_id`` None), nor which extended obstacle a boundary stretch belongs to.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np

TARGET_ID = 0

EntityKind = Literal["robot", "target", "obstacle"]
DetectionFrame = Literal["map", "body"]
Mode = Literal["search", "reach", "keep", "failed", "stopped"]


@dataclass(frozen=True)
class GpsFix:
    """An absolute position fix of one robot at step ``step``."""

    robot_id: int
    step: int
    stamp_s: float
    position_m: np.ndarray  # (2,)
    covariance_m2: np.ndarray  # (2, 2)


@dataclass(frozen=True)
class Detection:
    """One camera detection: the relative position of an entity seen by a robot.

    ``frame`` is ``map`` for linear robots (map-aligned axes, no heading) and ``body`` for
    unicycles (x forward, y left, REP 103). ``entity_id``: a robot's id or ``TARGET_ID``; None
    for a punctual obstacle (the camera does not tell one obstacle from another).
    """

    kind: EntityKind
    entity_id: int | None
    relative_position_m: np.ndarray  # (2,)
    covariance_m2: np.ndarray  # (2, 2), in the same frame
    frame: DetectionFrame


@dataclass(frozen=True)
class BoundaryStretch:
    """One stretch of an extended obstacle's boundary in the camera's line of sight and range.

    ``points_m`` are noisy samples along the stretch in order (an open polyline: its ends, its
    visible corners and points in between, see docs/camera.md), relative to the robot in
    ``frame`` (as ``Detection``); each carries the camera covariance. No identity: the same
    obstacle seen in two stretches, or in two steps, gives unrelated records.
    """

    points_m: np.ndarray  # (S, 2), S ≥ 2, relative to the robot, in ``frame``
    covariance_m2: np.ndarray  # (2, 2), per point, in ``frame``
    frame: DetectionFrame


@dataclass(frozen=True)
class Detections:
    """Everything one robot's camera saw at one step: point entities and boundary stretches.

    ``frame``: the frame of every item and stretch (``map`` axes for linear robots, ``body``
    for unicycles), so that an empty frame still says where it was taken. ``dropped``: the
    reasons a decoder dropped malformed stretches (the rest of the frame stands).
    """

    robot_id: int
    step: int
    stamp_s: float
    items: tuple[Detection, ...] = ()
    stretches: tuple[BoundaryStretch, ...] = ()
    frame: DetectionFrame = "map"
    dropped: tuple[str, ...] = ()  # why a decoder dropped a malformed stretch (never sent)


@dataclass(frozen=True)
class LinkTable:
    """Who hears whom this step: directed pairs (sender, receiver) that deliver packets.

    ``robot_ids`` lists the robots that are live this step (failed robots are absent).
    """

    step: int
    stamp_s: float
    robot_ids: tuple[int, ...]
    links: frozenset[tuple[int, int]] = field(default_factory=frozenset)

    @cached_property
    def _senders(self) -> dict[int, tuple[int, ...]]:
        table: dict[int, list[int]] = {}
        for s, r in self.links:
            table.setdefault(r, []).append(s)
        return {r: tuple(sorted(ss)) for r, ss in table.items()}

    def senders_to(self, receiver: int) -> tuple[int, ...]:
        """Return the robots whose packets reach ``receiver`` this step, ascending."""
        return self._senders.get(receiver, ())

    @cached_property
    def _receivers(self) -> dict[int, tuple[int, ...]]:
        table: dict[int, list[int]] = {}
        for s, r in self.links:
            table.setdefault(s, []).append(r)
        return {s: tuple(sorted(rs)) for s, rs in table.items()}

    def receivers_of(self, sender: int) -> tuple[int, ...]:
        """Return the robots that hear ``sender`` this step, ascending."""
        return self._receivers.get(sender, ())

    def degree(self, robot_id: int) -> int:
        """Return how many robots ``robot_id`` hears this step."""
        return len(self.senders_to(robot_id))


@dataclass(frozen=True)
class Reception:
    """What one robot's radio can hear this step: the medium's side of the link table, for it only.

    ``senders``: the robots whose packets reach ``robot_id`` this step (ascending); ``live``:
    whether the world counts this robot itself live (False: it was declared failed and must
    ask to rejoin). It tells the robot node's radio layer when a round's deliveries are
    complete; it is never handed to the agent core (docs/radio.md).
    """

    robot_id: int
    step: int
    stamp_s: float
    senders: tuple[int, ...] = ()
    live: bool = True

    @staticmethod
    def of(table: LinkTable, robot_id: int) -> Reception:
        """Return one robot's part of a link table."""
        return Reception(robot_id, table.step, table.stamp_s, table.senders_to(robot_id),
                         robot_id in table.robot_ids)


@dataclass(frozen=True)
class ConsensusPacket:
    """One robot's consensus message for one round: block-diagonal information only.

    Per entity j: the 2×2 information block F_j = C_j⁻¹ and the information vector
    a_j = C_j⁻¹ z_j (paper eq. 4 in information form). ``degree`` is the sender's number of
    robots heard this step (for Metropolis–Hastings weights; 0 until it knows, in round 0).
    ``heard_steps`` (N, roster order): per teammate the latest step at which the sender or,
    relayed, anyone it heard from received that teammate's own packet (−1: never); merged by
    max, it tells the team who is still on the air (docs/radio.md).
    """

    sender_id: int
    step: int
    round: int
    entity_ids: tuple[int, ...]  # (K,)
    information: np.ndarray  # (K, 2, 2)
    information_vector: np.ndarray  # (K, 2)
    degree: int = 0
    component_indicator: np.ndarray | None = None  # (N,) indicator consensus, for |G|
    done: bool = False
    heard_steps: np.ndarray | None = None  # (N,) last step each robot was heard, −1: never


@dataclass(frozen=True)
class FloodPacket:
    """One robot's flooding message for one round: the measurement records it relays.

    A record is the local information of one origin robot this step: one row per entity it
    measured (its own EKF block included), F_j = C_j⁻¹ and a_j = C_j⁻¹ z_j (eq. 4 in
    information form). Rows are grouped by origin, origins ascending; each origin's record is
    relayed whole. ``known_origins`` lists every origin the sender holds (ascending), ``done``
    says the sender heard its whole component and sends no further round this step.
    """

    sender_id: int
    step: int
    round: int
    origin_ids: tuple[int, ...]  # (R,) the origin robot of each row
    entity_ids: tuple[int, ...]  # (R,)
    information: np.ndarray  # (R, 2, 2)
    information_vector: np.ndarray  # (R, 2)
    known_origins: tuple[int, ...] = ()  # (M,) ascending
    done: bool = False


@dataclass(frozen=True)
class Command:
    """A robot's velocity command for one step, answering the inputs of step ``step``.

    Linear robots: ``linear_mps`` is the map-frame velocity (vx, vy), ``angular_radps`` 0.
    Unicycles: ``linear_mps`` = (v, 0) along the heading (signed), ``angular_radps`` = ω.
    """

    robot_id: int
    step: int
    stamp_s: float
    linear_mps: np.ndarray  # (2,)
    angular_radps: float = 0.0


@dataclass(frozen=True)
class Estimate:
    """A robot's EKF self-estimate: position, heading (unicycles) and covariance."""

    robot_id: int
    step: int
    stamp_s: float
    position_m: np.ndarray  # (2,)
    heading_rad: float | None
    covariance: np.ndarray  # (2, 2) or (3, 3): [x, y(, θ)]


@dataclass(frozen=True)
class TargetEstimate:
    """A robot's consensus estimate of the target."""

    robot_id: int
    step: int
    stamp_s: float
    position_m: np.ndarray  # (2,)
    covariance_m2: np.ndarray  # (2, 2)


@dataclass(frozen=True)
class AgentReport:
    """What a robot publishes for anyone to watch after a step (besides its command)."""

    estimate: Estimate
    target: TargetEstimate
    cell_m: np.ndarray  # (V, 2) polygon exterior, not closed
    goal_m: np.ndarray  # (2,)
    mode: Mode
    reason: str = ""
