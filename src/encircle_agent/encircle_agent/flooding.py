"""Exact fusion in a few rounds: flood the step's measurements, then solve the WLS locally.

Beyond the paper (which averages for m = 50 rounds, §III-B): every robot relays the records
it learned (one per origin robot: the 2×2 information blocks F_j = C_j⁻¹ and vectors
a_j = C_j⁻¹ z_j of the entities that robot measured this step, its own EKF block included),
each origin once, until it holds the record of every robot of its connected component. Then
Σ_origins F and Σ_origins a are exactly the centralised WLS sums (eq. 4 in information form,
docs/original_implementation.md §5.2), and Z = (ΣF)⁻¹Σa is computed locally, exactly, in every robot alike.

Rounds (synchronous, like the averaging rounds): after absorbing round r a robot holds every
origin within r + 1 hops. The step's link table, which every robot receives, says which
robots can reach it at all (its component, over directed links): a robot that holds all of
them is done at once, after absorbing round ecc(i) − 1 (its eccentricity; a lone robot before
round 0). Without that knowledge (a sender lost in real time) the first round that brings no
new origin still makes it done. Its next packet carries what it learned last (its neighbours
may still lack it) and says ``done``; then it stops, and neighbours stop waiting for a sender
once its packet said done. So a robot sends ecc(i) + 1 packets, the last one marked done, and
waits for ecc(i) rounds: at most diameter + 1 packets per step.

That last packet is only needed by a receiver still waiting in round ecc(i), i.e. one of
larger eccentricity. When no receiver has one (the link table tells every robot everybody's
eccentricity), the robot stays silent instead, and its neighbours know from the same table
not to wait for it from that round on: on a complete graph every robot sends one packet per
step (its own record) and is done after one exchange round.

Relaying is suppressed where it is surely useless: an origin is left out of a packet when
every receiver already holds it, because the receiver is the origin, is done, listed it among
its known origins, or is linked (link table of the step) to a sender whose packet of the
previous round carried it. The first-learned path is never suppressed, so the hop count
above holds; on a complete graph only round 0 carries records.

Entities no robot of the component measured this step keep the robot's own stale belief
(inflated, saturated; docs/original_implementation.md §5.1), so a lost target still grows uncertain.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence

import numpy as np
from encircle_msgs_py.records import FloodPacket, LinkTable
from encircle_msgs_py.scenario.model import ConsensusSpec

from .consensus import Fused, entity_order


class Schedule:
    """What a step's directed links imply for every robot when nothing is lost.

    ``reach[i]``: the robots with a directed path to i (i included), the origins it can hold;
    ``ecc[i]``: the longest such path, in hops (i holds ``reach[i]`` after absorbing round
    ecc[i] − 1; its done packet is round ecc[i]); ``silent[i]``: no receiver of i has a larger
    eccentricity, so nobody waits for i's done packet and i does not send it. A robot absent
    from the links has reach {i}, eccentricity 0, and is silent.
    """

    def __init__(self, links: frozenset[tuple[int, int]]) -> None:
        senders: dict[int, list[int]] = {}
        receivers: dict[int, list[int]] = {}
        for s, r in links:
            senders.setdefault(r, []).append(s)
            receivers.setdefault(s, []).append(r)
        self.reach: dict[int, frozenset[int]] = {}
        self.ecc: dict[int, int] = {}
        for robot in senders.keys() | receivers.keys():
            hops = {robot: 0}
            frontier = [robot]
            while frontier:
                nxt = []
                for r in frontier:
                    for s in senders.get(r, ()):
                        if s not in hops:
                            hops[s] = hops[r] + 1
                            nxt.append(s)
                frontier = nxt
            self.reach[robot] = frozenset(hops)
            self.ecc[robot] = max(hops.values())
        self.silent = {i: all(self.ecc[j] <= self.ecc[i] for j in receivers.get(i, ())) for i in self.ecc}

    def reach_of(self, robot_id: int) -> frozenset[int]:
        return self.reach.get(robot_id, frozenset((robot_id,)))

    def ecc_of(self, robot_id: int) -> int:
        return self.ecc.get(robot_id, 0)

    def silent_from(self, robot_id: int) -> int | None:
        """Return the round from which ``robot_id`` sends nothing more (None: it says done)."""
        return self.ecc.get(robot_id, 0) if self.silent.get(robot_id, True) else None


@functools.lru_cache(maxsize=16)
def schedule(links: frozenset[tuple[int, int]]) -> Schedule:
    """Return the step's ``Schedule`` (cached: the radio graph rarely changes between steps)."""
    return Schedule(links)


class FloodingConsensus:
    """One robot's side of the flooding fusion (module docstring); same protocol as ``WlsConsensus``.

    ``start`` / ``packet`` / ``absorb`` / ``finished`` / ``result``, plus ``awaited``: the
    linked senders whose packet of the current round is still needed (not those already done).
    """

    def __init__(self, own_id: int, roster: Sequence[int], spec: ConsensusSpec) -> None:
        self.own_id = int(own_id)
        self.spec = spec
        self.entity_ids = entity_order(roster)
        self.robot_ids = self.entity_ids[:-1]
        if self.own_id not in self.robot_ids:
            raise ValueError(f"robot {own_id} is not in the roster {self.robot_ids}")
        self.team_size = len(self.robot_ids)
        self._index = {e: k for k, e in enumerate(self.entity_ids)}
        self.max_rounds = self.team_size + 1  # diameter ≤ N − 1, plus the done packet: never binding
        self.step = -1
        self.neighbours: tuple[int, ...] = ()
        self.receivers: tuple[int, ...] = ()
        self._links: frozenset[tuple[int, int]] = frozenset()
        self._reach: frozenset[int] = frozenset()  # every origin with a path to this robot
        self._silent_from: dict[int, int] = {}  # neighbour → the round from which it sends nothing
        self._own_silent_from: int | None = None
        self._known: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # origin → (idx, F, a)
        self._pending: list[int] = []
        self._carried: dict[int, set[int]] = {}  # origin → senders whose last packet carried it
        self._peer_known: dict[int, frozenset[int]] = {}
        self._peer_done: set[int] = set()
        self._prior: tuple[np.ndarray, np.ndarray] | None = None
        self._done = False
        self._rounds_done = 0
        self._finished = False
        self._packet: FloodPacket | None = None
        self.records_sent = 0  # this step: records, rows and packets sent (for the benchmark)
        self.rows_sent = 0
        self.packets_sent = 0
        self.known_sent = 0

    def start(self, step: int, entity_ids: Sequence[int], F: np.ndarray, a: np.ndarray, links: LinkTable,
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
        self.neighbours = tuple(s for s in links.senders_to(self.own_id) if s != self.own_id)
        self.receivers = tuple(r for r in links.receivers_of(self.own_id) if r != self.own_id)
        self._links = links.links
        plan = schedule(links.links)
        self._reach = plan.reach_of(self.own_id)
        self._own_silent_from = plan.silent_from(self.own_id)
        self._silent_from = {s: r for s in self.neighbours if (r := plan.silent_from(s)) is not None}
        self._known = {self.own_id: (idx, F, a)}
        self._pending = [self.own_id]
        self._carried = {}
        self._peer_known = {}
        self._peer_done = set()
        self._prior = (np.asarray(prior[0], dtype=float), np.asarray(prior[1], dtype=float))
        self._done = self._complete()  # a lone robot: its first packet is its last
        self._rounds_done = 0
        self._finished = False
        self._packet = None
        self.records_sent = self.rows_sent = self.packets_sent = self.known_sent = 0

    @property
    def rounds_done(self) -> int:
        return self._rounds_done

    @property
    def finished(self) -> bool:
        return self._finished

    @property
    def done(self) -> bool:
        """Whether this robot holds its whole component (its next packet says so)."""
        return self._done

    @property
    def known_origins(self) -> tuple[int, ...]:
        return tuple(sorted(self._known))

    @property
    def awaited(self) -> tuple[int, ...]:
        """Return the linked senders whose packet of this round is needed: none once done.

        Not those done, nor those that stay silent from this round on (``Schedule``).
        """
        if self._finished or self._done:
            return ()
        r = self._rounds_done
        return tuple(s for s in self.neighbours
                     if s not in self._peer_done and r < self._silent_from.get(s, r + 1))

    def _complete(self) -> bool:
        return self._known.keys() >= self._reach

    def _covered(self, receiver: int, origin: int) -> bool:
        if receiver == origin or receiver in self._peer_done or origin in self._peer_known.get(receiver, ()):
            return True
        return any((s, receiver) in self._links for s in self._carried.get(origin, ()))

    def packet(self) -> FloodPacket | None:
        """Return this round's packet: the pending records some receiver may lack, the known origins.

        None for the done packet nobody waits for (``Schedule.silent``): send nothing.
        """
        if self._done and self._own_silent_from is not None and self._rounds_done >= self._own_silent_from:
            return None
        if self._packet is None:
            relay = [o for o in sorted(self._pending)
                     if not all(self._covered(j, o) for j in self.receivers)]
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
        return self._packet

    def _accepts(self, packet: FloodPacket) -> bool:
        return (isinstance(packet, FloodPacket) and packet.sender_id in self.neighbours
                and packet.step == self.step and packet.round == self._rounds_done)

    def absorb(self, packets: Mapping[int, FloodPacket]) -> None:
        """Advance one round with the neighbours' packets of this step and round (sender order).

        New origins are kept (each once: an origin's record is the same whoever relays it) and
        queued for relaying; holding every origin that can reach this robot, or a round with no
        new origin, makes it done. The round after, its done packet (with the last relays) is
        out and the step's fusion is finished. After that this does nothing.
        """
        if self._finished:
            return
        if self._done or self._rounds_done + 1 >= self.max_rounds:
            self._finished = True
            self._rounds_done += 1
            self._packet = None
            return
        new: list[int] = []
        carried: dict[int, set[int]] = {}
        for s in sorted(packets):
            p = packets[s]
            if not self._accepts(p):
                continue
            self._peer_known[s] = frozenset(p.known_origins)
            if p.done:
                self._peer_done.add(s)
            origins = np.asarray(p.origin_ids, dtype=np.int64)
            if not len(origins):
                continue
            starts = np.flatnonzero(np.r_[True, origins[1:] != origins[:-1]])
            ends = np.r_[starts[1:], len(origins)]
            for b, e in zip(starts.tolist(), ends.tolist(), strict=True):
                o = int(origins[b])
                carried.setdefault(o, set()).add(s)
                if o in self._known:
                    continue
                idx = np.array([self._index[int(x)] for x in p.entity_ids[b:e]], dtype=np.int64)
                self._known[o] = (idx, np.asarray(p.information[b:e], dtype=float),
                                  np.asarray(p.information_vector[b:e], dtype=float))
                new.append(o)
        self._carried = carried
        self._pending = new
        self._done = not new or self._complete()
        self._rounds_done += 1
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
