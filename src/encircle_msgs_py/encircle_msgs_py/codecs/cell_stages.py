"""The cell's construction stages (Fig. 6, watch topic ``/robot_<i>/cell_stages``):
closed LINE_STRIPs ``raw``, ``encumbrance`` and ``final`` in a visualization_msgs/MarkerArray.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import (
    Point,
    Vector3,
)
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from .. import topics
from .stamps import _header, _make_header, sim_time_s
from .wire import MAX_VERTICES, Rejection, _expect, _floats, _guard, _Invalid

CELL_STAGES: tuple[str, ...] = ("raw", "encumbrance", "final")
"""Marker namespaces: the raw Voronoi cell ∩ R_s disc, after the body compensation only, the safe cell."""
CELL_STAGE_STEPS = 10
"""Robots publish their cell stages every this many steps (steps k with k % 10 == 0)."""
_STAGE_COLOURS = {"raw": (0.5, 0.5, 0.5), "encumbrance": (1.0, 0.5, 0.05), "final": (0.17, 0.63, 0.17)}
_STAGE_WIDTH_M = 0.05


@dataclass(frozen=True)
class CellStages:
    """One robot's cell at the stages of its construction, at one step (paper Fig. 6)."""

    robot_id: int
    step: int
    stamp_s: float
    stages: dict[str, np.ndarray]  # name in CELL_STAGES → (V, 2) exterior, not closed


def _exterior(shape: object) -> np.ndarray | None:
    """Return the (V, 2) open exterior of a polygon (anything with ``exterior.coords``) or array."""
    if shape is None:
        return None
    coords = getattr(getattr(shape, "exterior", None), "coords", None)
    xy = np.asarray(coords if coords is not None else shape, dtype=np.float64)
    if xy.size == 0:
        return None
    xy = xy.reshape(-1, 2)
    if len(xy) > 1 and np.array_equal(xy[0], xy[-1]):
        xy = xy[:-1]
    return xy if len(xy) >= 3 else None


def encode_cell_stages(robot_id: int, step: int, stamp_s: float, **stages: object) -> MarkerArray:
    """Encode the stages given as ``raw=``, ``encumbrance=``, ``final=`` (polygons or (V, 2) arrays).

    One closed LINE_STRIP per stage present, namespace = stage name, id = ``robot_id``, frame
    ``map``; a stage that is None or empty is left out.
    """
    unknown = set(stages) - set(CELL_STAGES)
    if unknown:
        raise ValueError(f"unknown cell stages {sorted(unknown)}; expected {CELL_STAGES}")
    header = _make_header(stamp_s, topics.MAP_FRAME)
    markers = []
    for name in CELL_STAGES:
        xy = _exterior(stages.get(name))
        if xy is None:
            continue
        ring = np.vstack([xy, xy[:1]])
        r, g, b = _STAGE_COLOURS[name]
        markers.append(Marker(header=header, ns=name, id=int(robot_id), type=Marker.LINE_STRIP, action=Marker.ADD,
                              scale=Vector3(x=_STAGE_WIDTH_M, y=0.0, z=0.0),
                              color=ColorRGBA(r=r, g=g, b=b, a=1.0), points=[Point(x=float(x), y=float(y), z=0.0) for x, y in ring]))
    return MarkerArray(markers=markers)


@_guard("CellStages")
def decode_cell_stages(msg: MarkerArray, robot_id: int, dt_s: float) -> CellStages | Rejection:
    """Decode robot ``robot_id``'s cell stages; every marker must share one stamp.

    Each stage is one closed ring (its last point repeats its first) of planar points, at most
    one marker per stage, every marker's id ``robot_id``.
    """
    _expect(msg, MarkerArray)
    stages: dict[str, np.ndarray] = {}
    step = None
    for m in msg.markers:
        if not isinstance(m, Marker):
            raise _Invalid("markers must be visualization_msgs/Marker")
        if m.ns not in CELL_STAGES or m.type != Marker.LINE_STRIP:
            raise _Invalid(f"marker {m.ns!r} of type {m.type}; expected LINE_STRIPs {CELL_STAGES}")
        if m.ns in stages:
            raise _Invalid(f"stage {m.ns!r} appears twice")
        if m.id != robot_id:
            raise _Invalid(f"stage {m.ns!r} has id {m.id}; expected the robot's id {robot_id}")
        k, _ = _header(m.header, topics.MAP_FRAME, dt_s)
        if step is not None and k != step:
            raise _Invalid("the stages carry different stamps")
        step = k
        if len(m.points) < 4 or len(m.points) > MAX_VERTICES:
            raise _Invalid(f"stage {m.ns!r} has {len(m.points)} points; expected a closed ring of 4..{MAX_VERTICES}")
        xyz = _floats([c for p in m.points for c in (p.x, p.y, p.z)], f"stage {m.ns!r}").reshape(-1, 3)
        if np.any(xyz[:, 2] != 0.0):
            raise _Invalid(f"stage {m.ns!r}: point z must be 0 (planar)")
        xy = xyz[:, :2]
        if not np.array_equal(xy[0], xy[-1]) or np.array_equal(xy[0], xy[-2]):
            raise _Invalid(f"stage {m.ns!r} is not a closed ring (last point = first, the one before it not)")
        stages[m.ns] = xy[:-1]
    if step is None:
        raise _Invalid("no stage")
    return CellStages(robot_id, step, sim_time_s(step, dt_s), stages)
