"""Exact fusion by flooding: the centralised WLS of each component, in eccentricity + 1 packets."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from encircle_agent.consensus import Belief, centralised_wls, entity_order, run_lockstep
from encircle_agent.flooding import FloodingConsensus
from encircle_msgs_py.records import TARGET_ID, FloodPacket, LinkTable
from encircle_msgs_py.scenario.model import ConsensusSpec
from radio_channel import Channel

SPEC = ConsensusSpec(method="flooding")


def undirected(roster, edges, step=0) -> LinkTable:
    pairs = {(i, j) for i, j in edges} | {(j, i) for i, j in edges}
    return LinkTable(step, 0.0, tuple(roster), frozenset(pairs))


def random_graph(rng, n, p):
    roster = tuple(range(1, n + 1))
    edges = [(i, j) for i in roster for j in roster if i < j and rng.random() < p]
    return roster, edges


def distances(links: LinkTable, source: int) -> dict[int, int]:
    """Hop counts from ``source`` to every robot it can reach (BFS over receivers)."""
    seen = {source: 0}
    queue = deque([source])
    while queue:
        i = queue.popleft()
        for j in links.receivers_of(i):
            if j not in seen:
                seen[j] = seen[i] + 1
                queue.append(j)
    return seen


def random_records(rng, roster, p_measure=0.4):
    """Per robot: its own block plus a random subset of the other entities, as (ids, F, a)."""
    entities = entity_order(roster)
    records = {}
    for i in roster:
        ids = [e for e in entities if e == i or (e != i and rng.random() < p_measure)]
        A = rng.normal(size=(len(ids), 2, 2))
        F = A @ A.transpose(0, 2, 1) + 0.2 * np.eye(2)
        a = rng.normal(size=(len(ids), 2)) * 10.0
        records[i] = (ids, F, a)
    return records


def prior(roster, rng):
    k = len(entity_order(roster))
    return rng.normal(size=(k, 2)), np.broadcast_to(np.eye(2) * 7.0, (k, 2, 2)).copy()


def run(roster, links, records, priors, step=0):
    team = []
    for i in roster:
        c = FloodingConsensus(i, roster, SPEC)
        ids, F, a = records[i]
        c.start(step, ids, F, a, links, priors[i])
        team.append(c)
    channel = Channel(links)
    fused = run_lockstep(team, {c.own_id: channel.endpoint(c.own_id) for c in team})
    return team, fused, channel


def dense(roster, record):
    """Scatter a record into the (K, 2, 2), (K, 2) layout, zeros where it measured nothing."""
    entities = entity_order(roster)
    F = np.zeros((len(entities), 2, 2))
    a = np.zeros((len(entities), 2))
    ids, Fr, ar = record
    for e, f, v in zip(ids, Fr, ar, strict=True):
        F[entities.index(e)] = f
        a[entities.index(e)] = v
    return F, a


@pytest.mark.parametrize("seed", range(12))
def test_flooding_equals_the_centralised_wls_of_each_component(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 13))
    roster, edges = random_graph(rng, n, p=float(rng.uniform(0.05, 0.6)))  # often disconnected
    links = undirected(roster, edges, step=seed)
    records = random_records(rng, roster)
    priors = {i: prior(roster, rng) for i in roster}
    _, fused, _ = run(roster, links, records, priors, step=seed)
    entities = entity_order(roster)
    for i in roster:
        component = sorted(distances(links, i))
        blocks = [dense(roster, records[j]) for j in component]
        F = np.sum([b[0] for b in blocks], axis=0)
        measured = np.abs(F).sum(axis=(1, 2)) > 0
        Z, C = centralised_wls([b[0][measured] for b in blocks], [b[1][measured] for b in blocks])
        np.testing.assert_allclose(fused[i].positions[measured], Z, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fused[i].covariances[measured], C, rtol=0, atol=1e-9)
        # Nobody in the component measured these: the robot's own prior, untouched.
        np.testing.assert_array_equal(fused[i].positions[~measured], priors[i][0][~measured])
        np.testing.assert_array_equal(fused[i].covariances[~measured], priors[i][1][~measured])
        assert fused[i].component_size_estimate == len(component)
        assert fused[i].entity_ids == entities


def silent(links: LinkTable, robot_id: int, eccentricity: dict[int, int]) -> bool:
    """Whether no receiver of ``robot_id`` waits for its done packet (none more eccentric)."""
    return all(eccentricity[j] <= eccentricity[robot_id] for j in links.receivers_of(robot_id))


@pytest.mark.parametrize("seed", range(8))
def test_every_robot_sends_its_eccentricity_plus_one_packets_the_last_one_done_if_awaited(seed):
    rng = np.random.default_rng(100 + seed)
    roster, edges = random_graph(rng, int(rng.integers(3, 12)), p=0.3)
    links = undirected(roster, edges)
    team, _, channel = run(roster, links, random_records(rng, roster), {i: prior(roster, rng) for i in roster})
    eccentricity = {i: max(distances(links, i).values()) for i in roster}  # undirected: in = out
    for c in team:
        e = eccentricity[c.own_id]
        sent = [p for p in channel.sent if p.sender_id == c.own_id]
        # Holding its whole component after round e − 1, a robot's next packet is its last:
        # marked done, or not sent at all when no receiver is more eccentric (nobody waits for it).
        if silent(links, c.own_id, eccentricity):
            assert [p.round for p in sent] == list(range(e))
            assert not any(p.done for p in sent)
        else:
            assert [p.round for p in sent] == list(range(e + 1))
            assert [p.done for p in sent] == [False] * e + [True]
        assert c.rounds_done == e + 1
    # A step takes diameter + 1 rounds of the most eccentric robots.
    diameter = max(eccentricity.values())
    assert max(c.rounds_done for c in team) == diameter + 1


def _end_of_a_line(seed: int) -> FloodingConsensus:
    """Robot 1 at the end of the line 1 – 2 – 3, started on step 0's random records."""
    roster = (1, 2, 3)
    links = undirected(roster, [(1, 2), (2, 3)])
    rng = np.random.default_rng(seed)
    records = random_records(rng, roster)
    c1 = FloodingConsensus(1, roster, SPEC)
    c1.start(0, *records[1], links, prior(roster, rng))
    return c1


def _no_news(sender: int, known_origins: tuple[int, ...], done: bool) -> FloodPacket:
    """A round-0 packet that relays no record."""
    return FloodPacket(sender, 0, 0, (), (), np.zeros((0, 2, 2)), np.zeros((0, 2)),
                       known_origins=known_origins, done=done)


def test_a_robot_that_hears_no_new_origin_is_done_without_the_link_table_reach():
    """The fallback for a lost sender: a round with nothing new ends the fusion just the same."""
    c1 = _end_of_a_line(21)
    c1.packet()
    empty = _no_news(2, (2,), done=False)
    c1.absorb({2: empty})  # robot 2 brought nothing: 3 never arrives, yet robot 1 stops
    assert c1.done and c1.packet().done
    c1.absorb({})
    assert c1.finished and c1.known_origins == (1,)


def test_a_line_relays_each_origin_once_and_each_robot_keeps_each_record_once():
    roster = (1, 2, 3, 4, 5)
    links = undirected(roster, [(1, 2), (2, 3), (3, 4), (4, 5)])
    rng = np.random.default_rng(3)
    team, fused, channel = run(roster, links, random_records(rng, roster), {i: prior(roster, rng) for i in roster})
    for i in roster:
        relayed = [o for p in channel.sent if p.sender_id == i for o in dict.fromkeys(p.origin_ids)]
        assert len(relayed) == len(set(relayed))  # deduplicated by origin
        assert len(relayed) <= len(roster)
    assert all(c.known_origins == roster for c in team)
    # Robot 3 hears origin 1 only from 2 and origin 5 only from 4; origin 2 reaches 3 from 2 only once.
    middle = next(c for c in team if c.own_id == 3)
    assert middle.rounds_done == 2 + 1  # eccentricity 2: its third packet is its last


def test_a_complete_graph_carries_records_only_in_round_zero():
    roster = tuple(range(1, 9))
    links = undirected(roster, [(i, j) for i in roster for j in roster if i < j])
    rng = np.random.default_rng(5)
    team, _, channel = run(roster, links, random_records(rng, roster), {i: prior(roster, rng) for i in roster})
    assert {p.round for p in channel.sent if p.origin_ids} == {0}
    assert all(c.rounds_done == 2 for c in team)  # round 0 brings everyone: all done after one exchange
    # Nobody waits for anybody's done packet: one packet per robot and step, its own record.
    assert sorted(p.sender_id for p in channel.sent) == list(roster)
    assert not any(p.done for p in channel.sent)
    assert all(c.records_sent == 1 for c in team)


def test_a_lone_robot_fuses_its_own_record_in_one_packet():
    roster = (1, 2, 3)
    links = undirected(roster, [(1, 2)])
    rng = np.random.default_rng(8)
    records = random_records(rng, roster, p_measure=0.0)
    team, fused, channel = run(roster, links, records, {i: prior(roster, rng) for i in roster})
    lone = next(c for c in team if c.own_id == 3)
    assert lone.rounds_done == 1 and lone.known_origins == (3,)  # nobody can reach it: done at once
    assert not [p for p in channel.sent if p.sender_id == 3]  # and nobody hears it: it sends nothing
    F, a = dense(roster, records[3])
    k = entity_order(roster).index(3)
    np.testing.assert_allclose(fused[3].positions[k], np.linalg.solve(F[k], a[k]), atol=1e-12)


def test_a_robot_that_lost_a_packet_does_not_wait_for_silent_neighbours():
    """Complete graph of 3: everyone is silent after round 0; robot 3 missed robot 1's packet."""
    roster = (1, 2, 3)
    links = undirected(roster, [(1, 2), (1, 3), (2, 3)])
    rng = np.random.default_rng(12)
    records = random_records(rng, roster)
    c3 = FloodingConsensus(3, roster, SPEC)
    c3.start(0, *records[3], links, prior(roster, rng))
    assert c3.awaited == (1, 2)
    c3.packet()
    ids, F, a = records[2]
    from_2 = FloodPacket(2, 0, 0, (2,) * len(ids), tuple(ids), F, a, known_origins=(2,))
    c3.absorb({2: from_2})  # robot 1's round-0 packet was lost (given up on in real time)
    assert not c3.done and c3.known_origins == (2, 3)
    assert c3.awaited == ()  # 1 and 2 send nothing after round 0: nobody to wait for
    c3.packet()
    c3.absorb({})
    assert c3.done and c3.packet() is None  # nobody waits for robot 3's done packet either
    c3.absorb({})
    assert c3.finished and c3.known_origins == (2, 3)


def test_a_done_neighbour_is_no_longer_awaited():
    c1 = _end_of_a_line(9)
    assert c1.awaited == (2,)
    c1.absorb({2: _no_news(2, (1, 2, 3), done=True)})
    assert c1.awaited == ()  # robot 2 said done: robot 1 waits for nobody


def test_asymmetric_links_terminate_and_fuse_what_can_reach_each_robot():
    roster = (1, 2, 3, 4)
    links = LinkTable(0, 0.0, roster, frozenset({(1, 2), (2, 3), (3, 4), (4, 3), (3, 2)}))  # 1 hears nobody
    rng = np.random.default_rng(11)
    records = random_records(rng, roster)
    team, fused, _ = run(roster, links, records, {i: prior(roster, rng) for i in roster})
    by_id = {c.own_id: c for c in team}
    assert by_id[1].known_origins == (1,)
    assert by_id[4].known_origins == (1, 2, 3, 4)
    assert all(c.finished for c in team)


def test_the_same_origins_give_the_same_bits_in_every_robot():
    roster = tuple(range(1, 7))
    links = undirected(roster, [(1, 2), (2, 3), (3, 1), (3, 4), (4, 5), (5, 6), (6, 4)])
    rng = np.random.default_rng(13)
    records = random_records(rng, roster)
    same_prior = prior(roster, rng)
    _, fused, _ = run(roster, links, records, {i: same_prior for i in roster})
    for i in roster[1:]:
        np.testing.assert_array_equal(fused[i].positions, fused[1].positions)
        np.testing.assert_array_equal(fused[i].covariances, fused[1].covariances)


def test_belief_measured_is_the_local_information_without_stale_blocks():
    roster = (1, 2, 3)
    belief = Belief(roster, ConsensusSpec())
    z, c = np.array([1.0, 2.0]), np.diag([0.5, 0.25])
    idx, F, a = belief.measured(2, np.array([0.0, 1.0]), np.eye(2), {TARGET_ID: (z, c), 7: (z, c)})
    assert [belief.entity_ids[k] for k in idx] == [TARGET_ID, 2]  # unknown id 7 ignored, own block last
    F_local, a_local = belief.local(2, np.array([0.0, 1.0]), np.eye(2), {TARGET_ID: (z, c), 7: (z, c)})
    np.testing.assert_array_equal(F_local[idx], F)
    np.testing.assert_array_equal(a_local[idx], a)
