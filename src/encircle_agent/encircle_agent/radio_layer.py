"""The robot node's radio layer: what its radio delivers from the shared ``/radio/consensus`` topic.

In the ROS system every packet travels on one shared topic, which every robot node reads; the
physics of the radio (who hears whom this step) is the world's. The world tells each robot
only whom it hears this step (``Reception`` on ``/robot_<i>/radio_reception``); this layer
stands in for the radio between the topic and the agent core (docs/radio.md):

* a packet is delivered only if its sender is among the robot's senders of the step; every
  other packet on the topic is dropped here and never reaches the agent;
* a round's deliveries are complete once a packet of that (step, round) is held from every
  sender still on the air: not one whose delivered packet said done (a flooding robot's
  last), nor one given up on (``give_up``), nor one already heard at a later step (it has
  moved on, in real time);
* ``deliver`` hands the round's packets, decoded and checked, in ascending sender order; a
  packet that does not decode is dropped (and reported) and the round waits on for the real
  one.

The agent core only ever sees what ``deliver`` returns. No ROS here: the node calls it and
hands it the packet codec (``peek``: sender, step, round from the raw bytes; ``decode``: a
list of raw packets to records, or to rejections with a ``reason``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection, Sequence

from encircle_msgs_py.records import ConsensusPacket, FloodPacket

Packet = ConsensusPacket | FloodPacket
Peek = Callable[[bytes], "tuple[int, int, int] | None"]
Decode = Callable[[Sequence[bytes]], list]  # → a packet or a rejection (with ``reason``) each


class RadioLayer:
    """One robot's radio over the shared topic: filter by this step's senders, tell when a round is complete.

    ``drop(reason)`` is called for every packet dropped as malformed (the node logs it).
    ``max_boxes``: how many (step, round) mailboxes are held at most (far-future ones go first).
    ``codec_s`` sums the time spent in ``peek`` and ``decode`` on ``clock``.
    """

    def __init__(self, robot_id: int, roster: Collection[int], peek: Peek, decode: Decode, max_boxes: int,
                 drop: Callable[[str], None], clock: Callable[[], float] = time.perf_counter) -> None:
        self.robot_id = int(robot_id)
        self.roster = frozenset(int(r) for r in roster)
        self._peek, self._decode = peek, decode
        self.max_boxes = max_boxes
        self._drop = drop
        self.clock = clock
        self.codec_s = 0.0
        self._mail: dict[tuple[int, int], dict[int, bytes]] = {}
        self.step: int | None = None  # the step in progress
        self.last_step = -1  # the last step finished
        self.senders: tuple[int, ...] = ()  # whom this robot hears this step (the world's physics)
        self._done: set[int] = set()  # senders whose delivered packet said done: off the air
        self._lost: set[int] = set()  # senders given up on, or heard at a later step
        self.delivered = 0  # packets handed to the agent (for tests and the benchmark)

    # -- the step ----------------------------------------------------------------------------

    def begin(self, step: int, senders: Sequence[int]) -> None:
        """Start a step: the robots this one hears during it (from its ``Reception``)."""
        self.step = int(step)
        self.senders = tuple(sorted(int(s) for s in senders if int(s) != self.robot_id))
        self._done = set()
        self._lost = set()
        for key in [key for key in self._mail if key[0] < step]:
            del self._mail[key]

    def end(self) -> None:
        """End the step in progress."""
        if self.step is not None:
            self.last_step = self.step
        self.step = None

    def clear(self) -> None:
        """Forget everything held (the robot starts over)."""
        self._mail.clear()
        self.step = None

    # -- arrivals -----------------------------------------------------------------------------

    def receive(self, raw: bytes, current_round: int) -> str:
        """Take one packet from the shared topic; return what it means for the step in progress.

        ``"complete?"``: it may complete the current round (or frees it from a sender that moved
        on); ``"resent"``: a sender this robot hears re-sent an earlier round (it is alive but
        held up by its own senders: wait anew); ``""``: nothing to do now (held for later,
        not for this robot, of a past step, or dropped).
        """
        t0 = self.clock()
        head = self._peek(raw)  # a round's packets are checked at once, in deliver
        self.codec_s += self.clock() - t0
        if head is None:
            self._valid(raw)  # reports why
            return ""
        sender, step, rnd = head
        if sender == self.robot_id:
            return ""  # its own packet, echoed by the shared topic
        if sender not in self.roster:
            self._drop(f"packet: sender {sender} is not a robot of the roster")
            return ""
        floor = self.step if self.step is not None else self.last_step + 1
        if step < floor:
            return ""  # a past step
        if step == self.step and sender not in self.senders:
            return ""  # this robot does not hear it this step: the packet never reaches it
        if step == self.step and rnd < current_round:
            return "resent" if self._valid(raw) else ""
        if not self._hold(step, rnd, sender, raw) or self.step is None:
            return ""
        if step > self.step and sender in self.senders:
            if self._valid(raw):
                self._lost.add(sender)  # it has moved on (real time: skipped this step)
                return "complete?"
            return ""
        return "complete?" if step == self.step and rnd == current_round else ""

    def _valid(self, raw: bytes) -> bool:
        """Decode one packet now; False (and a drop report) if it is rejected."""
        [packet] = self._decoded([raw])
        if not isinstance(packet, Packet):
            self._drop(packet.reason)
            return False
        return True

    def _decoded(self, raws: Sequence[bytes]) -> list:
        t0 = self.clock()
        out = self._decode(raws)
        self.codec_s += self.clock() - t0
        return out

    def _hold(self, step: int, rnd: int, sender: int, raw: bytes) -> bool:
        """Keep a packet for its (step, round); return False if it was not kept.

        One packet per sender and box: a different one for a sender already held (garbage
        with a valid-looking head, or the real packet after such garbage) decides by decoding
        the held one, which is kept if valid. Far-future boxes are dropped first.
        """
        box = self._mail.setdefault((step, rnd), {})
        held = box.get(sender)
        if held is not None and held != raw and self._valid(held):
            self._valid(raw)  # report the newcomer if it is garbage; the valid one stays
            return False
        box[sender] = raw
        if len(self._mail) > self.max_boxes:
            farthest = max(self._mail)
            del self._mail[farthest]
            if farthest == (step, rnd):
                return False
        return True

    # -- rounds -------------------------------------------------------------------------------

    def awaited(self) -> tuple[int, ...]:
        """Return the senders whose packet of a round is needed: heard, on the air, not given up on."""
        return tuple(s for s in self.senders if s not in self._done and s not in self._lost)

    def missing(self, rnd: int) -> tuple[int, ...]:
        """Return the awaited senders whose packet of round ``rnd`` is not held yet."""
        box = self._mail.get((self.step, rnd), {})
        return tuple(s for s in self.awaited() if s not in box)

    def give_up(self, senders: Sequence[int]) -> None:
        """Stop waiting for these senders for the rest of the step (a delivery timeout)."""
        self._lost.update(senders)

    def deliver(self, rnd: int) -> dict[int, Packet] | None:
        """Return round ``rnd``'s delivered packets by sender, or None.

        None while the round is incomplete, or when an awaited sender's packet did not decode
        (it is dropped and the round waits on for the real one). Only senders this robot hears
        are delivered; a delivered packet marked done takes its sender off the air.
        """
        if self.missing(rnd):
            return None
        box = self._mail.get((self.step, rnd), {})
        senders = [s for s in self.senders if s in box]  # ascending
        decoded = self._decoded([box[s] for s in senders])
        packets: dict[int, Packet] = {}
        for s, p in zip(senders, decoded, strict=True):
            if not isinstance(p, Packet):
                self._drop(p.reason)
                del box[s]
            else:
                packets[s] = p
        if self.missing(rnd):
            return None
        self._mail.pop((self.step, rnd), None)
        self._done.update(s for s, p in packets.items() if p.done)
        self.delivered += len(packets)
        return packets
