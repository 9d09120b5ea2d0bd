"""The test radio: the harness's in-memory radio over one fixed link table, keeping every packet sent.

The consensus cores' tests (averaging and flooding) deliver through the same mailbox the
harness uses; ``sent`` adds only what the tests inspect, the packets in the order they left.
"""

from __future__ import annotations

from collections.abc import Iterable

from encircle_lab.harness import InMemoryRadio
from encircle_msgs_py.records import ConsensusPacket, LinkTable


class RecordingRadio(InMemoryRadio):
    """Deliver a packet of (step, round) to every robot linked to its sender; keep all in ``sent``.

    ``RecordingRadio(link_table)`` follows a LinkTable's directed links; ``RecordingRadio(edges)``
    links both ways along undirected (i, j) edges.
    """

    def __init__(self, links: LinkTable | Iterable[tuple[int, int]]) -> None:
        super().__init__()
        if not isinstance(links, LinkTable):
            pairs = frozenset((i, j) for a, b in links for i, j in ((a, b), (b, a)))
            links = LinkTable(step=0, stamp_s=0.0, robot_ids=tuple(sorted({i for pair in pairs for i in pair})),
                              links=pairs)
        self.set_links(links)
        self.sent: list[ConsensusPacket] = []

    def send(self, packet: ConsensusPacket) -> None:
        super().send(packet)
        self.sent.append(packet)
