"""Exact fusion by flooding: the centralised WLS of each component, stopping from local information only.

The cores never see the link table: the test radio (the harness's mailbox) alone uses it to deliver.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from encircle_agent.consensus import Belief, centralised_wls, entity_order, run_lockstep
from encircle_agent.flooding import FloodingConsensus
from encircle_msgs_py.records import TARGET_ID, FloodPacket, LinkTable
from encircle_msgs_py.scenario.model import ConsensusSpec

from tests.support.radio import RecordingRadio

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
        c.start(step, ids, F, a, priors[i])
        team.append(c)
    channel = RecordingRadio(links)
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


def senders(links: LinkTable, robot_id: int) -> tuple[int, ...]:
    return links.senders_to(robot_id)


@pytest.mark.parametrize("seed", range(8))
def test_every_robot_stops_two_rounds_after_its_eccentricity_one_when_it_holds_the_roster(seed):
    rng = np.random.default_rng(100 + seed)
    roster, edges = random_graph(rng, int(rng.integers(3, 12)), p=0.3)
    links = undirected(roster, edges)
    team, _, channel = run(roster, links, random_records(rng, roster), {i: prior(roster, rng) for i in roster})
    reach = {i: distances(links, i) for i in roster}  # undirected: who reaches i = whom i reaches
    for c in team:
        e = max(reach[c.own_id].values())
        whole_roster = len(reach[c.own_id]) == len(roster)
        sent = [p for p in channel.sent if p.sender_id == c.own_id]
        # It holds its component after round e − 1: with the whole roster it is done at once,
        # else round e brings nothing new. Its next packet is its last, marked done; every
        # packet before it was sent, empty or not.
        last = e if whole_roster else e + 1
        assert [p.round for p in sent] == list(range(last + 1))
        assert [p.done for p in sent] == [False] * last + [True]
        assert c.rounds_done == last + 1
        assert c.heard == senders(links, c.own_id)
        assert c.known_origins == tuple(sorted(reach[c.own_id]))
        # Each origin relayed once, the last-learned ones in the done packet.
        relayed = [o for p in sent for o in dict.fromkeys(p.origin_ids)]
        assert sorted(relayed) == sorted(reach[c.own_id])


def _end_of_a_line(seed: int) -> FloodingConsensus:
    """Robot 1 at the end of the line 1 – 2 – 3, started on step 0's random records."""
    roster = (1, 2, 3)
    rng = np.random.default_rng(seed)
    records = random_records(rng, roster)
    c1 = FloodingConsensus(1, roster, SPEC)
    c1.start(0, *records[1], prior(roster, rng))
    return c1


def _no_news(sender: int, known_origins: tuple[int, ...], done: bool, rnd: int = 0) -> FloodPacket:
    """A packet that relays no record."""
    return FloodPacket(sender, 0, rnd, (), (), np.zeros((0, 2, 2)), np.zeros((0, 2)),
                       known_origins=known_origins, done=done)


def test_a_round_that_brings_no_new_origin_makes_a_robot_done():
    c1 = _end_of_a_line(21)
    assert not c1.packet().done
    c1.absorb({2: _no_news(2, (2,), done=False)})  # robot 2 brought nothing: 3 cannot reach robot 1
    assert c1.done and not c1.finished and c1.heard == (2,)
    last = c1.packet()
    assert last.done and last.round == 1 and not last.origin_ids  # nothing left to relay
    assert c1.finished and c1.packet() is None  # silent from then on
    c1.absorb({2: _no_news(2, (2,), done=False, rnd=1)})  # nothing more is absorbed
    assert c1.rounds_done == 2 and c1.known_origins == (1,)


def test_a_robot_that_hears_nobody_is_done_after_round_zero():
    c1 = _end_of_a_line(22)
    c1.packet()
    c1.absorb({})
    assert c1.done and c1.packet().done and c1.finished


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
    middle = next(c for c in team if c.own_id == 3)
    assert middle.rounds_done == 2 + 1  # eccentricity 2, the whole roster: its third packet is its last


def test_a_complete_graph_is_done_after_one_exchange():
    roster = tuple(range(1, 9))
    links = undirected(roster, [(i, j) for i in roster for j in roster if i < j])
    rng = np.random.default_rng(5)
    team, _, channel = run(roster, links, random_records(rng, roster), {i: prior(roster, rng) for i in roster})
    assert all(c.rounds_done == 2 for c in team)  # round 0 brings the whole roster: done at once
    # Two packets per robot: its own record, then the done packet with what it learned (a
    # robot cannot know that its receivers heard the same, so it relays).
    assert sorted(p.sender_id for p in channel.sent) == sorted(roster * 2)
    assert [p.done for p in channel.sent if p.round == 1] == [True] * len(roster)
    assert not any(p.done for p in channel.sent if p.round == 0)


def test_a_lone_robot_fuses_its_own_record_and_says_done_once():
    roster = (1, 2, 3)
    links = undirected(roster, [(1, 2)])
    rng = np.random.default_rng(8)
    records = random_records(rng, roster, p_measure=0.0)
    team, fused, channel = run(roster, links, records, {i: prior(roster, rng) for i in roster})
    lone = next(c for c in team if c.own_id == 3)
    assert lone.rounds_done == 2 and lone.known_origins == (3,) and lone.heard == ()
    assert [(p.round, p.done) for p in channel.sent if p.sender_id == 3] == [(0, False), (1, True)]
    F, a = dense(roster, records[3])
    k = entity_order(roster).index(3)
    np.testing.assert_allclose(fused[3].positions[k], np.linalg.solve(F[k], a[k]), atol=1e-12)


def test_a_team_of_one_sends_one_done_packet():
    c = FloodingConsensus(4, (4,), SPEC)
    rng = np.random.default_rng(2)
    c.start(3, *random_records(rng, (4,))[4], prior((4,), rng))
    assert c.done and c.packet().done and c.finished and c.rounds_done == 1


def test_a_record_missed_in_round_zero_arrives_with_a_done_packet():
    """Complete graph of 3; robot 3 missed robot 1's round-0 packet (given up on in real time)."""
    roster = (1, 2, 3)
    rng = np.random.default_rng(12)
    records = random_records(rng, roster)
    c3 = FloodingConsensus(3, roster, SPEC)
    c3.start(0, *records[3], prior(roster, rng))
    c3.packet()
    ids, F, a = records[2]
    from_2 = FloodPacket(2, 0, 0, (2,) * len(ids), tuple(ids), F, a, known_origins=(2,))
    c3.absorb({2: from_2})
    assert not c3.done and c3.known_origins == (2, 3)
    assert not c3.packet().done
    ids, F, a = records[1]
    done_2 = FloodPacket(2, 0, 1, (1,) * len(ids), tuple(ids), F, a, known_origins=(1, 2, 3), done=True)
    c3.absorb({2: done_2})  # robot 2 was done after round 0 and relays robot 1's record
    assert c3.done and c3.known_origins == (1, 2, 3)
    assert c3.packet().done and c3.finished


def test_packets_of_other_steps_rounds_or_outside_the_roster_are_ignored():
    c1 = _end_of_a_line(9)
    c1.packet()
    other_step = FloodPacket(2, 1, 0, (), (), np.zeros((0, 2, 2)), np.zeros((0, 2)), known_origins=(2,))
    c1.absorb({2: other_step, 9: _no_news(9, (9,), done=False), 1: _no_news(1, (1,), done=False)})
    assert c1.heard == () and c1.done  # nothing accepted: as a round that brought nothing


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
