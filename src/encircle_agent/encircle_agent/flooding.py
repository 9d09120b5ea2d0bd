"""Exact fusion by flooding: every robot relays measurement records instead of averages.

Each robot starts a step with its own record (the 2×2 information blocks F_j = C_j⁻¹ and
vectors a_j = C_j⁻¹ z_j of the entities that robot measured this step, its own EKF block
included) and relays every record it learns (each origin once) until it holds the record of
every robot that can reach it over this step's links (its component). Then Σ_origins F and
Σ_origins a are exactly the centralised WLS sums (eq. 4 in information form), and
Z = (ΣF)⁻¹Σa is computed locally, exactly, in every robot of a component alike.

The core is handed, each round, the packets its radio delivered, and nothing else: no link
table, not whom its own packets reached. It stops from what it holds (docs/radio.md):

* Rounds are synchronous and the links fixed within a step, so after absorbing round r a
  robot holds every origin within r + 1 hops of it. Distances to a robot form a contiguous
  range (the robot before the last on a shortest path is one hop nearer), so the first
  round that brings no new origin means every origin that can reach the robot has: it is
  done. Holding a record of every roster member makes it done at once.
* Every robot not done sends a packet every round, empty when it learned nothing new: the
  empty packet is the "nothing new" signal, so silence never has to be read.
* A robot that is done sends one last packet marked done (its last relays, which robots
  farther away may still need) and stays silent for the rest of the step; receivers stop
  waiting for a sender that said done (the radio layer's part, ``radio_layer.py``).

A robot of eccentricity e (the longest shortest path to it) holds its component after round
e − 1, finds round e empty, and sends its done packet in round e + 1: e + 2 packets, or e + 1
when its component is the whole roster. Each record is relayed once by each robot.

Entities no robot of the component measured this step keep the robot's own stale belief
(inflated, saturated; docs/original_implementation.md §5.1), so a lost target still grows uncertain.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from encircle_msgs_py.records import FloodPacket
from encircle_msgs_py.scenario.model import ConsensusSpec

from .consensus import Fused, entity_order


class FloodingConsensus:
    """One robot's side of the flooding fusion (module docstring); same protocol as ``WlsConsensus``.

    ``start`` / ``packet`` / ``absorb`` / ``finished`` / ``result``. ``packet`` of a done robot
    is its last: the step's fusion is finished once it is taken.
    """

    def __init__(self, own_id: int, roster: Sequence[int], spec: ConsensusSpec) -> None:
        self.own_id = int(own_id)
        self.spec = spec
        self.entity_ids = entity_order(roster)
        self.robot_ids = self.entity_ids[:-1]
        if self.own_id not in self.robot_ids:
            raise ValueError(f"robot {own_id} is not in the roster {self.robot_ids}")
        self.team_size = len(self.robot_ids)
        self._roster = frozenset(self.robot_ids)
        self._index = {e: k for k, e in enumerate(self.entity_ids)}
        # The done packet goes out by round N − 1 at the latest (eccentricity ≤ N − 1, and a
        # component smaller than the roster has eccentricity ≤ N − 2): this never binds.
        self.max_rounds = self.team_size + 1
        self.step = -1
        self._known: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # origin → (idx, F, a)
        self._pending: list[int] = []
        self._heard: set[int] = set()
        self._prior: tuple[np.ndarray, np.ndarray] | None = None
        self._done = False
        self._rounds_done = 0
        self._finished = False
        self._packet: FloodPacket | None = None
        self.records_sent = 0  # this step: records, rows and packets sent (for the benchmark)
        self.rows_sent = 0
        self.packets_sent = 0
        self.known_sent = 0

    def start(self, step: int, entity_ids: Sequence[int], F: np.ndarray, a: np.ndarray,
              prior: tuple[np.ndarray, np.ndarray]) -> None:
        """Begin a step from this robot's record: the entities it measured, F (m, 2, 2), a (m, 2).

        ``prior`` = (Z (K, 2), C (K, 2, 2)): the estimate kept for entities nobody measured.
        """
        idx = np.array([self._index[int(e)] for e in entity_ids], dtype=np.int64)
        F = np.array(F, dtype=float).reshape(len(idx), 2, 2)
        a = np.array(a, dtype=float).reshape(len(idx), 2)
        if len(set(idx.tolist())) != len(idx):
            raise ValueError(f"record entities must be unique: {tuple(entity_ids)}")
        self.step = int(step)
        self._known = {self.own_id: (idx, F, a)}
        self._pending = [self.own_id]
        self._heard = set()
        self._prior = (np.asarray(prior[0], dtype=float), np.asarray(prior[1], dtype=float))
        self._done = self._complete()  # a team of one: its first packet is its last
        self._rounds_done = 0
        self._finished = False
        self._packet = None
        self.records_sent = self.rows_sent = self.packets_sent = self.known_sent = 0

    @property
    def rounds_done(self) -> int:
        """The rounds this robot took part in this step (its done packet's round included)."""
        return self._rounds_done

    @property
    def finished(self) -> bool:
        return self._finished

    @property
    def done(self) -> bool:
        """Whether this robot holds every origin that can reach it (its next packet says so)."""
        return self._done

    @property
    def known_origins(self) -> tuple[int, ...]:
        return tuple(sorted(self._known))

    @property
    def heard(self) -> tuple[int, ...]:
        """The robots whose packets the radio delivered this step, ascending."""
        return tuple(sorted(self._heard))

    def _complete(self) -> bool:
        return self._known.keys() >= self._roster

    def packet(self) -> FloodPacket | None:
        """Return this round's packet: the records learned last round and the known origins.

        Empty of records when nothing new came (the "nothing new" signal). A done robot's
        packet is marked done and is its last: taking it finishes the step. None once finished.
        """
        if self._finished:
            return None
        if self._packet is None:
            relay = sorted(self._pending)
            self.records_sent += len(relay)
            self.packets_sent += 1
            if relay:
                idx = np.concatenate([self._known[o][0] for o in relay])
                origins = tuple(o for o in relay for _ in range(len(self._known[o][0])))
                information = np.concatenate([self._known[o][1] for o in relay])
                vector = np.concatenate([self._known[o][2] for o in relay])
            else:
                idx, origins = np.zeros(0, dtype=np.int64), ()
                information, vector = np.zeros((0, 2, 2)), np.zeros((0, 2))
            self._packet = FloodPacket(
                sender_id=self.own_id, step=self.step, round=self._rounds_done, origin_ids=origins,
                entity_ids=tuple(self.entity_ids[k] for k in idx.tolist()), information=information,
                information_vector=vector, known_origins=self.known_origins, done=self._done)
            self.rows_sent += len(origins)
            self.known_sent += len(self._packet.known_origins)
        packet = self._packet
        if self._done:  # the last packet: nothing more to absorb this step
            self._finished = True
            self._rounds_done += 1
            self._packet = None
        return packet

    def _accepts(self, packet: FloodPacket) -> bool:
        return (isinstance(packet, FloodPacket) and packet.sender_id != self.own_id
                and packet.sender_id in self._roster and packet.step == self.step
                and packet.round == self._rounds_done)

    def absorb(self, packets: Mapping[int, FloodPacket]) -> None:
        """Advance one round with the packets the radio delivered for this step and round (sender order).

        New origins are kept (each once: an origin's record is the same whoever relays it) and
        queued for relaying; holding every roster member, or a round with no new origin, makes
        the robot done: its next packet is its last. Once finished this does nothing.
        """
        if self._finished or self._done:
            return
        new: list[int] = []
        for s in sorted(packets):
            p = packets[s]
            if not self._accepts(p):
                continue
            self._heard.add(s)
            origins = np.asarray(p.origin_ids, dtype=np.int64)
            if not len(origins):
                continue
            # Each origin's block: where the id changes (np.r_'s index machinery cost a third of absorb).
            starts = np.flatnonzero(np.concatenate(([True], origins[1:] != origins[:-1])))
            ends = np.append(starts[1:], len(origins))
            for b, e in zip(starts.tolist(), ends.tolist(), strict=True):
                o = int(origins[b])
                if o in self._known or o not in self._roster:
                    continue
                idx = np.array([self._index[int(x)] for x in p.entity_ids[b:e]], dtype=np.int64)
                self._known[o] = (idx, np.asarray(p.information[b:e], dtype=float),
                                  np.asarray(p.information_vector[b:e], dtype=float))
                new.append(o)
        self._pending = new
        self._rounds_done += 1
        # Nothing new: no origin at this distance, hence none farther (distances are contiguous).
        self._done = not new or self._complete() or self._rounds_done + 1 >= self.max_rounds
        self._packet = None

    @property
    def component_size_estimate(self) -> float:
        """ĝ: the number of origins held (exactly |G| once done)."""
        return float(len(self._known))

    def result(self) -> Fused:
        """Return Z = (ΣF)⁻¹Σa and (ΣF)⁻¹ per measured entity, the prior for the others.

        Sums run over the origins in ascending id order, so every robot that holds the same
        origins gets the same bits.
        """
        if self._prior is None:
            raise RuntimeError("result() before start()")
        k = len(self.entity_ids)
        F = np.zeros((k, 2, 2))
        a = np.zeros((k, 2))
        for o in sorted(self._known):
            idx, Fo, ao = self._known[o]
            F[idx] += Fo  # an origin's entities are unique, so this fancy add is exact
            a[idx] += ao
        seen = np.zeros(k, dtype=bool)
        for idx, _, _ in self._known.values():
            seen[idx] = True
        positions = np.array(self._prior[0], dtype=float)
        covariances = np.array(self._prior[1], dtype=float)
        if seen.any():
            positions[seen] = np.linalg.solve(F[seen], a[seen][..., None])[..., 0]  # Z = F⁻¹ a
            C = np.linalg.inv(F[seen])
            covariances[seen] = 0.5 * (C + C.transpose(0, 2, 1))
        return Fused(self.entity_ids, positions, covariances, self.component_size_estimate)
