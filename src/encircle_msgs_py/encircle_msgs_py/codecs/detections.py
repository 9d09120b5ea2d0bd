"""A robot's camera detections (diagnostic_msgs/DiagnosticArray): robots, the target, punctual
obstacles and boundary stretches of extended ones, in the body frame (unicycle) or ``map`` (linear).
"""

from __future__ import annotations

import re
from collections.abc import Collection

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from .. import topics
from ..records import (
    TARGET_ID,
    BoundaryStretch,
    Detection,
    Detections,
)
from .diagnostics import _COV_KEYS, _cov2, _cov_kvs, _kv, _number, _status, _values
from .stamps import _header, _make_header
from .wire import MAX_STATUSES, MAX_VERTICES, Rejection, _expect, _guard, _int, _Invalid

KINDS: tuple[str, ...] = ("robot", "target", "obstacle")
FRAMES: tuple[str, ...] = ("map", "body")
STRETCH = "stretch"
_STATUS_NAME = re.compile(r"^(robot|target|obstacle|stretch)/(0|[1-9][0-9]{0,9})$")


def detections_frame_id(robot_id: int, frame: str) -> str:
    """Return the header frame of a camera frame: ``map`` (map axes, linear robots) or ``robot_<i>/base_link``."""
    if frame == "map":
        return "map"
    if frame == "body":
        return topics.base_link(robot_id)
    raise ValueError(f"detection frame must be 'map' or 'body', got {frame!r}")


def encode_detections(detections: Detections) -> DiagnosticArray:
    """Encode a camera frame: one DiagnosticStatus per detection and per boundary stretch.

    The header's frame is the detections' (REP 105): ``map`` when they are map-aligned vectors
    from the robot (linear robots), ``robot_<i>/base_link`` in the body frame (unicycles); every
    status's hardware_id repeats it. Detection: name ``<kind>/<id>`` (robots, the target) or
    ``obstacle/<n>`` with n = 1, 2, ... its place in this frame (obstacles have no identity),
    values x, y, cov_xx, cov_xy, cov_yy. Stretch: name ``stretch/<n>``, values px0, py0, px1,
    py1, ..., cov_xx, cov_xy, cov_yy. Floats are written with repr() so they parse back exactly.
    """
    frame_id = detections_frame_id(detections.robot_id, detections.frame)
    statuses = []
    obstacles = 0
    for d in detections.items:
        p = np.asarray(d.relative_position_m, dtype=np.float64)
        if p.shape != (2,):
            raise ValueError(f"detection {d.kind}/{d.entity_id}: position must have shape (2,)")
        if d.frame != detections.frame:
            raise ValueError(f"detection {d.kind}/{d.entity_id}: frame {d.frame!r} differs from the frame's {detections.frame!r}")
        if d.kind == "obstacle":
            obstacles += 1
            name = f"obstacle/{obstacles}"
        else:
            name = f"{d.kind}/{int(d.entity_id)}"
        statuses.append(_status(name, frame_id, [_kv("x", p[0]), _kv("y", p[1]), *_cov_kvs(d.covariance_m2)]))
    for n, o in enumerate(detections.stretches, start=1):
        v = np.asarray(o.points_m, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 2:
            raise ValueError(f"stretch {n}: points must have shape (S, 2), got {v.shape}")
        if o.frame != detections.frame:
            raise ValueError(f"stretch {n}: frame {o.frame!r} differs from the frame's {detections.frame!r}")
        values = [_kv(f"p{axis}{k}", v[k, j]) for k in range(len(v)) for j, axis in enumerate("xy")]
        statuses.append(_status(f"{STRETCH}/{n}", frame_id, values + _cov_kvs(o.covariance_m2)))
    return DiagnosticArray(header=_make_header(detections.stamp_s, frame_id), status=statuses)


def _detection(kind: str, entity_id: int, frame: str, values: dict[str, str], what: str,
               robot_ids: Collection[int] | None) -> Detection:
    if set(values) != {"x", "y", *_COV_KEYS}:
        raise _Invalid(f"{what}: keys {sorted(values)}; expected x, y, cov_xx, cov_xy, cov_yy")
    if kind == "target" and entity_id != TARGET_ID:
        raise _Invalid(f"{what}: the target's id is {TARGET_ID}")
    if kind != "target" and entity_id < 1:
        raise _Invalid(f"{what}: a {kind} id (or an obstacle's place) must be ≥ 1")
    if kind == "robot" and robot_ids is not None and entity_id not in robot_ids:
        raise _Invalid(f"{what}: robot {entity_id} is not in the roster")
    position = np.array([_number(values, "x", what), _number(values, "y", what)])
    return Detection(kind, None if kind == "obstacle" else entity_id, position, _cov2(values, what), frame)


def _stretch(frame: str, values: dict[str, str], what: str) -> BoundaryStretch:
    point_keys = [k for k in values if k not in _COV_KEYS]
    if not set(_COV_KEYS) <= set(values):
        raise _Invalid(f"{what}: missing cov_xx, cov_xy or cov_yy")
    n = len(point_keys) // 2
    if n < 2 or n > MAX_VERTICES or set(point_keys) != {f"p{a}{k}" for k in range(n) for a in "xy"}:
        raise _Invalid(f"{what}: point keys must be px0, py0, ..., px<S-1>, py<S-1> with 2 ≤ S ≤ {MAX_VERTICES}")
    points = np.array([[_number(values, f"p{a}{k}", what) for a in "xy"] for k in range(n)])
    return BoundaryStretch(points, _cov2(values, what), frame)


@_guard("Detections")
def decode_detections(msg: DiagnosticArray, robot_id: int, dt_s: float,
                      robot_ids: Collection[int] | None = None) -> Detections | Rejection:
    """Decode robot ``robot_id``'s camera frame; robot detections must be in ``robot_ids``.

    A malformed boundary stretch is dropped alone, its reason in ``Detections.dropped``: the
    rest of the frame still tells the robot what is around it.
    """
    _expect(msg, DiagnosticArray)
    frame_ids = {"map": "map", topics.base_link(robot_id): "body"}
    step, stamp_s = _header(msg.header, tuple(frame_ids), dt_s)
    frame = frame_ids[msg.header.frame_id]
    statuses = list(msg.status)
    if len(statuses) > MAX_STATUSES:
        raise _Invalid(f"{len(statuses)} statuses; at most {MAX_STATUSES}")
    items: list[Detection] = []
    stretches: list[BoundaryStretch] = []
    dropped: list[str] = []
    seen: set[str] = set()
    for s in statuses:
        if not isinstance(s, DiagnosticStatus):
            raise _Invalid("status entries must be diagnostic_msgs/DiagnosticStatus")
        match = _STATUS_NAME.match(s.name) if isinstance(s.name, str) else None
        if match is None:
            raise _Invalid(f"status name {s.name!r}; expected <robot|target|obstacle|stretch>/<n>")
        if s.name in seen:
            raise _Invalid(f"duplicate detection {s.name!r}")
        seen.add(s.name)
        kind, entity_id = match.group(1), _int(int(match.group(2)), f"{s.name} id")
        if s.hardware_id != msg.header.frame_id:
            raise _Invalid(f"{s.name}: hardware_id {s.hardware_id!r} differs from the header's frame "
                           f"{msg.header.frame_id!r}")
        if kind == STRETCH:
            try:
                stretches.append(_stretch(frame, _values(s, s.name), s.name))
            except _Invalid as exc:
                dropped.append(str(exc))
        else:
            items.append(_detection(kind, entity_id, frame, _values(s, s.name), s.name, robot_ids))
    return Detections(robot_id, step, stamp_s, tuple(items), tuple(stretches), frame, tuple(dropped))
