"""The robot node's radio layer: only heard senders' packets reach the agent, rounds complete from its reception."""

from __future__ import annotations

import numpy as np
from encircle_agent.consensus import entity_order
from encircle_agent.radio_layer import RadioLayer
from encircle_msgs_py.records import TARGET_ID, ConsensusPacket, FloodPacket

from encircle_msgs_py import codecs

ROSTER = (1, 2, 3, 4)
ENTITIES = frozenset(ROSTER) | {TARGET_ID}


def layer(flooding: bool = False, robot_id: int = 1) -> tuple[RadioLayer, list[str]]:
    drops: list[str] = []
    radio = RadioLayer(robot_id, ROSTER, lambda raw: codecs.peek_packet(raw, flooding),
                       lambda raws: codecs.decode_packets(raws, flooding, frozenset(ROSTER), ENTITIES),
                       max_boxes=64, drop=drops.append)
    return radio, drops


def averaging(sender: int, step: int, rnd: int) -> bytes:
    k = len(entity_order(ROSTER))
    return codecs.serialize_consensus_packet(ConsensusPacket(
        sender, step, rnd, entity_order(ROSTER), np.stack([np.eye(2)] * k), np.full((k, 2), float(sender))))


def flood(sender: int, step: int, rnd: int, done: bool = False) -> bytes:
    return codecs.serialize_flood_packet(FloodPacket(sender, step, rnd, (), (), np.zeros((0, 2, 2)), np.zeros((0, 2)),
                                                     known_origins=(sender,), done=done))


def test_only_the_senders_this_robot_hears_are_delivered_and_a_round_waits_for_all_of_them():
    radio, _ = layer()
    radio.begin(7, (2, 3))
    assert radio.receive(averaging(4, 7, 0), 0) == ""  # on the shared topic, but not heard: dropped
    assert radio.receive(averaging(2, 7, 0), 0) == "complete?"
    assert radio.deliver(0) is None and radio.missing(0) == (3,)
    assert radio.receive(averaging(1, 7, 0), 0) == ""  # its own packet, echoed
    radio.receive(averaging(3, 7, 0), 0)
    packets = radio.deliver(0)
    assert list(packets) == [2, 3] and all(isinstance(p, ConsensusPacket) for p in packets.values())
    assert radio.delivered == 2


def test_a_sender_that_said_done_is_no_longer_awaited():
    radio, _ = layer(flooding=True)
    radio.begin(0, (2, 3))
    radio.receive(flood(2, 0, 0, done=True), 0)
    radio.receive(flood(3, 0, 0), 0)
    assert list(radio.deliver(0)) == [2, 3]
    assert radio.awaited() == (3,)
    radio.receive(flood(3, 0, 1), 1)
    assert list(radio.deliver(1)) == [3]


def test_given_up_senders_and_senders_at_a_later_step_are_not_awaited():
    radio, _ = layer()
    radio.begin(5, (2, 3, 4))
    radio.give_up([2])
    assert radio.receive(averaging(3, 6, 0), 0) == "complete?"  # robot 3 has moved on
    assert radio.awaited() == (4,)
    radio.receive(averaging(4, 5, 0), 0)
    assert list(radio.deliver(0)) == [4]
    assert radio.receive(averaging(4, 5, 0), 1) == "resent"  # an earlier round again: alive, held up
    assert radio.receive(averaging(2, 4, 0), 1) == ""  # a past step


def test_garbage_from_a_heard_sender_is_dropped_and_the_round_waits_for_the_real_packet():
    radio, drops = layer()
    radio.begin(2, (2,))
    good = averaging(2, 2, 0)
    bad = bytearray(good)
    bad[-8:] = np.float64(np.nan).tobytes()
    radio.receive(bytes(bad), 0)
    assert radio.deliver(0) is None and drops  # dropped, reported
    assert radio.missing(0) == (2,)
    radio.receive(good, 0)
    assert list(radio.deliver(0)) == [2]
    radio.receive(b"junk", 1)
    assert len(drops) == 2


def test_packets_of_the_next_step_wait_for_it():
    radio, _ = layer()
    radio.begin(0, (2,))
    radio.receive(averaging(3, 1, 0), 0)  # not heard at step 0, but maybe at step 1
    radio.end()
    radio.begin(1, (3,))
    assert list(radio.deliver(0)) == [3]
