"""A test radio for the consensus cores: an in-memory mailbox that keeps every packet sent.

Shared by the averaging (test_agent_consensus.py) and flooding (test_consensus_flooding.py)
tests; ``Channel(edges)`` links both ways along undirected edges, ``Channel(link_table)``
follows a LinkTable's directed links.
"""

from __future__ import annotations

from encircle_msgs_py.records import LinkTable


class Channel:
    """Deliver a packet of (step, round) to every robot linked to its sender; keep all in ``sent``."""

    def __init__(self, links):
        if isinstance(links, LinkTable):
            self._linked = lambda sender, receiver: sender in links.senders_to(receiver)
        else:
            pairs = {(i, j) for i, j in links} | {(j, i) for i, j in links}
            self._linked = lambda sender, receiver: (sender, receiver) in pairs
        self.box: dict[tuple[int, int], dict[int, object]] = {}
        self.sent: list = []

    def endpoint(self, robot_id: int) -> Endpoint:
        return Endpoint(self, robot_id)


class Endpoint:
    """One robot's side of the channel (the agent core's Radio protocol)."""

    def __init__(self, channel: Channel, robot_id: int) -> None:
        self.channel, self.robot_id = channel, robot_id

    def send(self, packet) -> None:
        self.channel.box.setdefault((packet.step, packet.round), {})[packet.sender_id] = packet
        self.channel.sent.append(packet)

    def receive(self, step: int, round: int) -> dict:
        got = self.channel.box.get((step, round), {})
        return {s: p for s, p in got.items() if self.channel._linked(s, self.robot_id)}
