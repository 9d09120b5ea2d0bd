"""The radio's link table (for watchers and the recording) and a robot's own reception (whom it hears
this step), both diagnostic_msgs/DiagnosticArray.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Collection

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .. import topics
from ..records import (
    LinkTable,
    Reception,
)
from .diagnostics import _values
from .stamps import _header, _make_header
from .wire import Rejection, _expect, _guard, _int, _Invalid

LINKS_STATUS = "links"
RADIO_HARDWARE_ID = "radio"
LINK_TABLE_FRAME = ""
RECEPTION_STATUS = "reception"
_ID_LIST = re.compile(r"^(?:[1-9][0-9]{0,9}(?:,[1-9][0-9]{0,9})*)?$")
_LINK_LIST = re.compile(r"^(?:[1-9][0-9]{0,9}>[1-9][0-9]{0,9}(?:,[1-9][0-9]{0,9}>[1-9][0-9]{0,9})*)?$")


def encode_link_table(table: LinkTable) -> DiagnosticArray:
    """Encode a link table: one status ``links`` with values live = "1,2,3" and links = "1>2,2>1"."""
    live = ",".join(str(int(r)) for r in table.robot_ids)
    links = ",".join(f"{int(s)}>{int(r)}" for s, r in sorted(table.links))
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name=LINKS_STATUS, message="",
                              hardware_id=RADIO_HARDWARE_ID,
                              values=[KeyValue(key="live", value=live), KeyValue(key="links", value=links)])
    return DiagnosticArray(header=_make_header(table.stamp_s, LINK_TABLE_FRAME), status=[status])


@_guard("LinkTable")
def decode_link_table(msg: DiagnosticArray, dt_s: float,
                      robot_ids: Collection[int] | None = None) -> LinkTable | Rejection:
    """Decode a link table; live robots must be in ``robot_ids`` and links join live robots."""
    _expect(msg, DiagnosticArray)
    step, stamp_s = _header(msg.header, LINK_TABLE_FRAME, dt_s)
    statuses = list(msg.status)
    if len(statuses) != 1 or not isinstance(statuses[0], DiagnosticStatus) or statuses[0].name != LINKS_STATUS:
        raise _Invalid(f"expected exactly one status named {LINKS_STATUS!r}")
    values = _values(statuses[0], LINKS_STATUS)
    if set(values) != {"live", "links"}:
        raise _Invalid(f"keys {sorted(values)}; expected live, links")
    roster = None if robot_ids is None else (
        robot_ids if isinstance(robot_ids, frozenset) else frozenset(robot_ids))
    parsed = _parse_links(values["live"], values["links"], roster)  # cached: the radio graph rarely changes
    if isinstance(parsed, str):
        raise _Invalid(parsed)
    live, links = parsed
    return LinkTable(step, stamp_s, live, links)


@functools.lru_cache(maxsize=64)
def _parse_links(live_text: str, links_text: str,
                 roster: frozenset[int] | None) -> tuple[tuple[int, ...], frozenset[tuple[int, int]]] | str:
    """Return a link table's live robots and links from its two texts, or why they are invalid."""
    if not _ID_LIST.match(live_text) or not _LINK_LIST.match(links_text):
        return "live must read like '1,2,3' and links like '1>2,2>1'"
    try:
        live = tuple(_int(int(t), "robot id", 1) for t in live_text.split(",") if t)
        pairs = [tuple(_int(int(t), "robot id", 1) for t in p.split(">")) for p in links_text.split(",") if p]
    except _Invalid as exc:
        return str(exc)
    if len(set(live)) != len(live):
        return f"live robots {live} hold a duplicate"
    if roster is not None and not set(live) <= roster:
        return f"live robots {sorted(set(live) - roster)} are not in the roster"
    links = frozenset(pairs)
    if len(links) != len(pairs):
        return "links hold a duplicate pair"
    live_set = set(live)
    for s, r in links:
        if s == r or s not in live_set or r not in live_set:
            return f"link {s}>{r} must join two different live robots"
    return live, links


def encode_reception(reception: Reception) -> DiagnosticArray:
    """Encode one robot's reception: one status ``reception`` (hardware id = the robot's frame)
    with values senders = "2,5" and live = "1" | "0"."""
    senders = ",".join(str(int(s)) for s in reception.senders)
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name=RECEPTION_STATUS, message="",
                              hardware_id=topics.base_link(reception.robot_id),
                              values=[KeyValue(key="senders", value=senders),
                                      KeyValue(key="live", value="1" if reception.live else "0")])
    return DiagnosticArray(header=_make_header(reception.stamp_s, topics.base_link(reception.robot_id)),
                           status=[status])


@_guard("Reception")
def decode_reception(msg: DiagnosticArray, robot_id: int, dt_s: float,
                     robot_ids: Collection[int] | None = None) -> Reception | Rejection:
    """Decode one robot's reception; senders must be other robots of ``robot_ids``, ascending."""
    _expect(msg, DiagnosticArray)
    frame = topics.base_link(robot_id)
    step, stamp_s = _header(msg.header, frame, dt_s)
    statuses = list(msg.status)
    if len(statuses) != 1 or not isinstance(statuses[0], DiagnosticStatus) or statuses[0].name != RECEPTION_STATUS:
        raise _Invalid(f"expected exactly one status named {RECEPTION_STATUS!r}")
    if statuses[0].hardware_id != frame:
        raise _Invalid(f"hardware_id {statuses[0].hardware_id!r}; expected {frame!r}")
    values = _values(statuses[0], RECEPTION_STATUS)
    if set(values) != {"senders", "live"}:
        raise _Invalid(f"keys {sorted(values)}; expected live, senders")
    if values["live"] not in ("0", "1"):
        raise _Invalid(f"live is {values['live']!r}; expected '0' or '1'")
    if not _ID_LIST.match(values["senders"]):
        raise _Invalid("senders must read like '2,5'")
    senders = tuple(_int(int(t), "robot id", 1) for t in values["senders"].split(",") if t)
    if any(b <= a for a, b in zip(senders, senders[1:], strict=False)):
        raise _Invalid("senders must be ascending and unique")
    if robot_id in senders:
        raise _Invalid(f"robot {robot_id} is among its own senders")
    if robot_ids is not None and not set(senders) <= set(robot_ids):
        raise _Invalid(f"senders {sorted(set(senders) - set(robot_ids))} are not in the roster")
    live = values["live"] == "1"
    if senders and not live:
        raise _Invalid("a robot the world counts failed hears nobody")
    return Reception(robot_id, step, stamp_s, senders, live)
