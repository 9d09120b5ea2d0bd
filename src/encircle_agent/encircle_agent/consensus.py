"""Distributed weighted least squares by average consensus in information form (paper §III-B).

Every robot holds one 2×2 block per entity of the fixed roster (the robots in ascending id
order, then the target, ``TARGET_ID``, last): its information F_j = C_j⁻¹ and information
vector a_j = C_j⁻¹ z_j (eq. 4 in information form). Rounds of x_i ← x_i + Σ_j w_ij (x_j − x_i)
with doubly stochastic weights (eq. 5) drive every robot of a connected component G to the
averages (1/|G|)·ΣF and (1/|G|)·Σa, so Z = F⁻¹a is the centralised WLS estimate
(docs/original_implementation.md §5.2). The blocks are independent, so each entity is fused on its own.

The consensus output is kept in a ``Belief`` for the next step's unseen entities; nothing of
it ever goes back into the EKF (paper §III-B: no correlated inputs).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from encircle_msgs_py.records import TARGET_ID, ConsensusPacket
from encircle_msgs_py.scenario.model import ConsensusSpec

Measurement = tuple[np.ndarray, np.ndarray]  # z (2,), C (2, 2), in the map frame


class Radio(Protocol):
    """How a robot exchanges consensus packets with its linked neighbours.

    The in-process harness provides one over an in-memory channel, the ROS robot node one over
    the ``/radio/consensus`` topic through its radio layer (``radio_layer.py``); the consensus
    core only sees this interface, never a link table.
    """

    def send(self, packet: ConsensusPacket) -> None:
        """Broadcast this robot's packet of one round."""

    def receive(self, step: int, round: int) -> Mapping[int, ConsensusPacket]:
        """Return this round's packets the radio delivered, keyed by sender.

        May be incomplete when packets are lost or late.
        """


def entity_order(roster: Sequence[int]) -> tuple[int, ...]:
    """Return the consensus layout: the robot ids ascending, then the target."""
    ids = tuple(sorted(int(r) for r in roster))
    if TARGET_ID in ids:
        raise ValueError(f"robot ids must differ from the target's id {TARGET_ID}: {ids}")
    if len(set(ids)) != len(ids):
        raise ValueError(f"robot ids must be unique: {ids}")
    return ids + (TARGET_ID,)


@dataclass(frozen=True)
class Fused:
    """One robot's consensus output: a position and covariance per entity."""

    entity_ids: tuple[int, ...]  # (K,)
    positions: np.ndarray  # (K, 2)
    covariances: np.ndarray  # (K, 2, 2)
    component_size_estimate: float  # ĝ, the estimate of |G|

    def index(self, entity_id: int) -> int:
        return self.entity_ids.index(entity_id)

    def block(self, entity_id: int) -> tuple[np.ndarray, np.ndarray]:
        """Return (z (2,), C (2, 2)) of one entity."""
        k = self.index(entity_id)
        return self.positions[k], self.covariances[k]


class Belief:
    """A robot's memory of the last consensus output, and its local information (docs/original_implementation.md §5.1).

    Starts "unknown": every position at the origin with covariance saturation·I (the reference
    uses 1e6 for both; the position is irrelevant at that covariance and zero stays well
    conditioned).

    ``stale_share``: in ``corrected`` mode every robot that does not see an entity re-injects
    the same stale block, which the corrected output would count |G| times, so a lost entity
    would never grow uncertain (or would shrink once |G| > inflation). With ``stale_share`` the
    stale information is divided by the last component-size estimate ĝ, so the team counts it
    about once. Defaults to on for ``corrected`` and off for ``faithful`` (the reference).
    """

    def __init__(self, roster: Sequence[int], spec: ConsensusSpec,
                 stale_share: bool | None = None) -> None:
        self.spec = spec
        self.entity_ids = entity_order(roster)
        k = len(self.entity_ids)
        self.stale_share = spec.covariance == "corrected" if stale_share is None else stale_share
        self._positions = np.zeros((k, 2))
        self._covariances = np.broadcast_to(spec.saturation_m2 * np.eye(2), (k, 2, 2)).copy()
        self._component_size = 1.0
        is_target = np.array([e == TARGET_ID for e in self.entity_ids])
        self._inflation = np.where(is_target, spec.unseen_target_inflation, spec.unseen_robot_inflation)

    @property
    def positions(self) -> np.ndarray:
        """The last consensus positions (K, 2)."""
        return self._positions.copy()

    @property
    def covariances(self) -> np.ndarray:
        """The last consensus covariances (K, 2, 2)."""
        return self._covariances.copy()

    @property
    def component_size_estimate(self) -> float:
        return self._component_size

    def index(self, entity_id: int) -> int:
        return self.entity_ids.index(entity_id)

    def stale(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the stored blocks inflated for one unseen step, saturated (docs/original_implementation.md §5.1)."""
        C = self._covariances * self._inflation[:, None, None]  # ×5 robots, ×10 target
        norms = np.linalg.norm(C, ord=2, axis=(1, 2))
        saturated = ~(norms < self.spec.saturation_m2)  # also catches NaN
        C[saturated] = self.spec.saturation_m2 * np.eye(2)
        return self._positions.copy(), C

    def local(self, own_id: int, own_position: np.ndarray, own_cov_xy: np.ndarray,
              measurements: Mapping[int, Measurement | Sequence[Measurement]],
              ) -> tuple[np.ndarray, np.ndarray]:
        """Return this robot's local information F (K, 2, 2), a (K, 2) before the consensus.

        Own block: the EKF estimate. Measured entities: their projected measurements (several
        of one entity are fused by adding information). Unseen: the inflated stale block.
        Measurements of the robot itself or of ids outside the roster are ignored.
        """
        Z, C = self.stale()
        F = np.linalg.inv(C)
        a = np.einsum("kij,kj->ki", F, Z)
        if self.stale_share:
            share = 1.0 / max(self._component_size, 1.0)
            F, a = F * share, a * share
        idx, Fm, am = self.measured(own_id, own_position, own_cov_xy, measurements)
        F[idx] = Fm
        a[idx] = am
        return F, a

    def measured(self, own_id: int, own_position: np.ndarray, own_cov_xy: np.ndarray,
                 measurements: Mapping[int, Measurement | Sequence[Measurement]],
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return this step's own information only: entity indices (m,), F (m, 2, 2), a (m, 2).

        The measured entities ascending by id, then the robot itself (its EKF block); no stale
        blocks. ``local`` is this plus the stale blocks of the entities not measured.
        """
        index = {e: k for k, e in enumerate(self.entity_ids)}
        rows: list[int] = []
        Fs: list[np.ndarray] = []
        As: list[np.ndarray] = []
        entries = []  # (row, its measurements' z (n, 2), their covariances (n, 2, 2))
        for entity_id in sorted(measurements):
            k = index.get(entity_id)
            if k is None or entity_id == own_id:
                continue
            items = _as_list(measurements[entity_id])
            if not items:
                continue
            zs = np.array([z for z, _ in items], dtype=float).reshape(-1, 2)
            entries.append((k, zs, np.array([c for _, c in items], dtype=float).reshape(-1, 2, 2)))
        if entries:
            # One inversion for all of them: numpy inverts a stack matrix by matrix, the same bits as one by one.
            all_infos = np.linalg.inv(np.concatenate([c for _, _, c in entries]))
            start = 0
            for k, zs, covs in entries:
                infos = all_infos[start:start + len(covs)]
                start += len(covs)
                rows.append(k)
                Fs.append(infos.sum(axis=0))
                As.append(np.einsum("nij,nj->i", infos, zs))
        F_own = np.linalg.inv(np.asarray(own_cov_xy, dtype=float))
        rows.append(index[own_id])
        Fs.append(F_own)
        As.append(F_own @ np.asarray(own_position, dtype=float))
        return np.array(rows, dtype=np.int64), np.array(Fs), np.array(As)

    def store(self, fused: Fused) -> None:
        """Keep a consensus output for the next step's unseen entities."""
        if tuple(fused.entity_ids) != self.entity_ids:
            raise ValueError(f"fused entities {fused.entity_ids} differ from the roster {self.entity_ids}")
        positions = np.array(fused.positions, dtype=float)
        covariances = np.array(fused.covariances, dtype=float)
        # A block that is not a number is not kept: the entity keeps its last finite block.
        finite = np.isfinite(positions).all(axis=1) & np.isfinite(covariances).all(axis=(1, 2))
        self._positions[finite] = positions[finite]
        self._covariances[finite] = covariances[finite]
        if np.isfinite(fused.component_size_estimate):
            self._component_size = float(fused.component_size_estimate)


def _as_list(value: Measurement | Sequence[Measurement]) -> list[Measurement]:
    # A single (z, C) pair starts with a point of shape (2,); a list of pairs with a pair.
    try:
        single = len(value) == 2 and np.asarray(value[0], dtype=float).shape == (2,)
    except (ValueError, TypeError):
        single = False
    return [value] if single else list(value)  # type: ignore[list-item, arg-type]


class WlsConsensus:
    """One robot's side of the distributed WLS: synchronous rounds with the robots it hears.

    The core is handed, each round, the packets its radio delivered; it never sees a link
    table. Its neighbours are the senders of those packets (``heard``).

    Weights (doubly stochastic on symmetric links, eq. 5):

    * ``mdw``: maximum-degree weights with the bound every robot knows, w = 1/N with N the
      team size from the roster: Δ ≤ N − 1 so 1/(1 + Δ) ≥ 1/N, and no global degree is needed
      (docs/original_implementation.md §11.3);
    * ``metropolis``: w_ij = 1/(1 + max(d_i, d_j)), with d_j from the neighbour's packet. A
      robot learns its degree d_i from whom it hears, so round 0 is a hello round (it only
      counts the senders) and the ``rounds`` averaging rounds follow: rounds + 1 in all.

    In parallel runs the indicator consensus e_own → 1/|G| on the component, whose inverse ĝ
    is the distributed estimate of the component size used by the ``corrected`` covariance,
    and the last-heard steps (``heard_steps``) spread by max: who is still on the air.
    """

    def __init__(self, own_id: int, roster: Sequence[int], spec: ConsensusSpec) -> None:
        self.own_id = int(own_id)
        self.spec = spec
        self.entity_ids = entity_order(roster)
        self.robot_ids = self.entity_ids[:-1]
        if self.own_id not in self.robot_ids:
            raise ValueError(f"robot {own_id} is not in the roster {self.robot_ids}")
        self.team_size = len(self.robot_ids)
        self._own_index = self.robot_ids.index(self.own_id)
        self._hello = spec.method == "metropolis"
        k = len(self.entity_ids)
        self.step = -1
        self._heard: set[int] = set()
        self._degree = 0
        self._F = np.broadcast_to(np.eye(2) / spec.saturation_m2, (k, 2, 2)).copy()
        self._a = np.zeros((k, 2))
        self._indicator = np.zeros(self.team_size)
        self._indicator[self._own_index] = 1.0
        self._heard_steps = np.full(self.team_size, -1.0)
        self._rounds_total = 0
        self._rounds_done = 0

    def start(self, step: int, F: np.ndarray, a: np.ndarray, rounds: int | None = None,
              heard_steps: np.ndarray | None = None) -> None:
        """Begin a step's consensus from the local information F (K, 2, 2), a (K, 2).

        ``heard_steps`` (N,): the robot's own last-heard steps per teammate (−1: never),
        spread through the team by max; its own entry becomes ``step``.
        """
        k = len(self.entity_ids)
        F = np.array(F, dtype=float)
        a = np.array(a, dtype=float)
        if F.shape != (k, 2, 2) or a.shape != (k, 2):
            raise ValueError(f"local information must be ({k}, 2, 2) and ({k}, 2), got {F.shape}, {a.shape}")
        self.step = int(step)
        self._heard = set()
        self._degree = 0
        self._F, self._a = F, a
        self._indicator = np.zeros(self.team_size)
        self._indicator[self._own_index] = 1.0
        self._heard_steps = (np.full(self.team_size, -1.0) if heard_steps is None
                             else np.array(heard_steps, dtype=float).reshape(self.team_size))
        self._heard_steps[self._own_index] = float(step)
        self._rounds_total = int(self.spec.rounds if rounds is None else rounds) + (1 if self._hello else 0)
        self._rounds_done = 0

    @property
    def rounds_total(self) -> int:
        return self._rounds_total

    @property
    def rounds_done(self) -> int:
        return self._rounds_done

    @property
    def finished(self) -> bool:
        return self._rounds_done >= self._rounds_total

    @property
    def degree(self) -> int:
        """How many robots this one heard this step (known after round 0)."""
        return self._degree

    @property
    def heard(self) -> tuple[int, ...]:
        """The robots whose packets the radio delivered this step, ascending."""
        return tuple(sorted(self._heard))

    @property
    def heard_steps(self) -> np.ndarray:
        """Per roster robot (ascending ids): the latest step it was heard by anyone reached (−1: never)."""
        return self._heard_steps.copy()

    def packet(self) -> ConsensusPacket:
        """Return the current iterate as this round's packet."""
        return ConsensusPacket(
            sender_id=self.own_id,
            step=self.step,
            round=self._rounds_done,
            entity_ids=self.entity_ids,
            # The state arrays are replaced, never mutated, so the packet may share them.
            information=self._F,
            information_vector=self._a,
            degree=self.degree,
            component_indicator=self._indicator,
            done=self.finished,
            heard_steps=self._heard_steps,
        )

    def _weight(self, packet: ConsensusPacket) -> float:
        if self.spec.method == "mdw":
            return 1.0 / self.team_size
        return 1.0 / (1.0 + max(self.degree, int(packet.degree)))

    def _accepts(self, packet: ConsensusPacket) -> bool:
        return (packet.sender_id != self.own_id and packet.sender_id in self.robot_ids and packet.step == self.step
                and packet.round == self._rounds_done and tuple(packet.entity_ids) == self.entity_ids)

    def absorb(self, packets: Mapping[int, ConsensusPacket]) -> None:
        """Advance one round with the packets the radio delivered for this step and round.

        Packets from outside the roster, of another step or round, or for another layout are
        ignored; a robot not heard this round contributes nothing. Senders are processed in
        ascending id order, never in arrival order. After the last round this does nothing.
        """
        if self.finished:
            return
        accepted = {p.sender_id: p for p in packets.values() if self._accepts(p)}
        self._heard.update(accepted)
        senders = [accepted[j] for j in sorted(accepted)]
        heard = [p.heard_steps for p in senders if p.heard_steps is not None]
        if heard:
            self._heard_steps = np.maximum(self._heard_steps, np.max(heard, axis=0))
        if self._hello and self._rounds_done == 0:
            self._degree = len(accepted)  # the hello round: only learn the degree
        elif accepted:
            # x_i ← x_i + Σ_j w_ij (x_j − x_i) = (1 − Σ_j w_ij) x_i + Σ_j w_ij x_j, stacked over
            # the senders in ascending id order: one vector operation per round, not per sender,
            # because the per-round cost is what limits a 50-round step. ``run_team_rounds``
            # (all robots at once) evaluates exactly this expression, so it gives the same bits.
            w = np.array([self._weight(p) for p in senders])
            X = np.array([np.concatenate((p.information.reshape(-1), p.information_vector.reshape(-1),
                                          p.component_indicator if p.component_indicator is not None
                                          else self._indicator)) for p in senders], dtype=float)
            self._set_state((1.0 - w.sum()) * self.state + w @ X)
        if not self._hello:
            self._degree = len(self._heard)
        self._rounds_done += 1

    @property
    def state(self) -> np.ndarray:
        """The iterate as one vector (6K + N,): F (K, 2, 2), a (K, 2), indicator (N,), flattened."""
        return np.concatenate((self._F.reshape(-1), self._a.reshape(-1), self._indicator))

    def _set_state(self, x: np.ndarray) -> None:
        k = len(self.entity_ids)
        self._F = x[: 4 * k].reshape(k, 2, 2)
        self._a = x[4 * k: 6 * k].reshape(k, 2)
        self._indicator = x[6 * k:]

    @property
    def component_size_estimate(self) -> float:
        """ĝ = 1/indicator[own], clipped to [1, N]."""
        own = self._indicator[self._own_index]
        if not own > 0.0:
            return float(self.team_size)
        return float(np.clip(1.0 / own, 1.0, self.team_size))

    def result(self) -> Fused:
        """Return Z = F⁻¹a per block and the covariance of the chosen convention (docs/original_implementation.md §11.3).

        ``faithful``: F⁻¹, the inverse average information (|G|× the WLS covariance, Table I);
        ``corrected``: (ĝ·F)⁻¹, the WLS covariance (ΣF)⁻¹ once converged.
        """
        g = self.component_size_estimate
        positions = np.linalg.solve(self._F, self._a[..., None])[..., 0]  # Z = F⁻¹ a
        covariances = np.linalg.inv(self._F)
        if self.spec.covariance == "corrected":
            covariances = covariances / g
        covariances = 0.5 * (covariances + covariances.transpose(0, 2, 1))
        return Fused(self.entity_ids, positions, covariances, g)


def run_team_rounds(team: Sequence[WlsConsensus], senders: Mapping[int, Sequence[int]]) -> int:
    """Run the remaining rounds of a whole team at once, every packet delivered; return the packets.

    The in-process fast path of the lockstep, for a radio that delivers every packet along
    its links (the harness's): ``senders[i]`` are the robots robot i hears this step (the
    radio's link table, never the cores'). No packet objects, one stacked state (N, 6K + N)
    and per robot per round the very expression of ``WlsConsensus.absorb`` on the rows of
    the robots it hears (same bits), the last-heard steps merged by max likewise. It
    requires every robot to be at round 0 of the same step with the same round count.
    """
    if not team:
        return 0
    first = team[0]
    members = {c.own_id: k for k, c in enumerate(team)}
    if any(c.step != first.step or c.rounds_done != 0 or c.rounds_total != first.rounds_total
           or c.entity_ids != first.entity_ids or c.spec.method != first.spec.method for c in team):
        raise ValueError("run_team_rounds needs every robot at round 0 of the same step")
    heard = {c.own_id: tuple(sorted(j for j in senders.get(c.own_id, ()) if j in members and j != c.own_id))
             for c in team}
    for c in team:
        c._heard = set(heard[c.own_id])
        c._degree = len(heard[c.own_id])
    rounds = first.rounds_total - (1 if first._hello else 0)
    plan = []  # per robot that hears someone: its row, the rows it hears, their weights, 1 − Σw
    for i, c in enumerate(team):
        if heard[c.own_id]:
            w = np.array([1.0 / c.team_size if c.spec.method == "mdw"
                          else 1.0 / (1.0 + max(c.degree, team[members[j]].degree)) for j in heard[c.own_id]])
            plan.append((i, np.array([members[j] for j in heard[c.own_id]]), w, 1.0 - w.sum()))
    X = np.stack([c.state for c in team])
    H = np.stack([c._heard_steps for c in team])
    for _ in range(first.rounds_total):
        newH = H.copy()
        for i, rows, _, _ in plan:
            newH[i] = np.maximum(H[i], H[rows].max(axis=0))
        H = newH
    for _ in range(rounds):
        new = X.copy()
        for i, rows, w, keep in plan:
            new[i] = keep * X[i] + w @ X[rows]
        X = new
    for i, _, _, _ in plan:
        team[i]._set_state(X[i].copy())
        team[i]._heard_steps = H[i].copy()
    for c in team:
        c._rounds_done = c.rounds_total
    return len(team) * first.rounds_total


def run_consensus(consensus: WlsConsensus, radio: Radio) -> Fused:
    """Run the remaining rounds through a radio: send, receive, absorb; return the result.

    For a radio whose ``receive`` waits for the round (threads, ROS); a single-threaded team
    uses ``run_lockstep``.
    """
    while not consensus.finished:
        radio.send(consensus.packet())
        if not consensus.finished:  # a flooding robot's done packet ends its step
            consensus.absorb(radio.receive(consensus.step, consensus.rounds_done))
    return consensus.result()


def run_lockstep(team: Sequence[WlsConsensus], radios: Mapping[int, Radio]) -> dict[int, Fused]:
    """Run a whole team's rounds in lockstep (every robot sends, then every robot absorbs).

    A flooding robot is finished once its done packet is out: it absorbs no more.
    """
    while not all(c.finished for c in team):
        running = [c for c in team if not c.finished]
        for c in running:
            if (packet := c.packet()) is not None:
                radios[c.own_id].send(packet)
        for c in running:
            if not c.finished:
                c.absorb(radios[c.own_id].receive(c.step, c.rounds_done))
    return {c.own_id: c.result() for c in team}


def centralised_wls(F_list: Sequence[np.ndarray], a_list: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Return the centralised WLS Z = (ΣF)⁻¹Σa (K, 2) and covariance (ΣF)⁻¹ (K, 2, 2)."""
    F = np.sum(np.asarray(F_list, dtype=float), axis=0)
    a = np.sum(np.asarray(a_list, dtype=float), axis=0)
    return np.linalg.solve(F, a[..., None])[..., 0], np.linalg.inv(F)
