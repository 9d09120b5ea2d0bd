"""Distributed WLS consensus: convergence to the centralised WLS, conservation, Fig. 5, Table I."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
from encircle_agent.consensus import (
    Belief,
    Fused,
    WlsConsensus,
    centralised_wls,
    entity_order,
    run_consensus,
    run_lockstep,
)
from encircle_agent.relative import project_detection
from encircle_msgs_py.records import TARGET_ID, ConsensusPacket, Detection
from encircle_msgs_py.scenario.model import ConsensusSpec
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.support.radio import RecordingRadio

# -- helpers --------------------------------------------------------------------------------


def _neighbours(edges, i):
    return tuple(sorted({b for a, b in edges if a == i} | {a for a, b in edges if b == i}))


def _random_blocks(rng, n, k):
    A = rng.normal(size=(n, k, 2, 2))
    F = A @ A.transpose(0, 1, 3, 2) + 0.1 * np.eye(2)
    a = rng.normal(size=(n, k, 2)) * 5.0
    return F, a


def _run_team(roster, F, a, edges, method="mdw", covariance="corrected", rounds=800, step=3):
    spec = ConsensusSpec(method=method, covariance=covariance, rounds=min(rounds, 1000))
    channel = RecordingRadio(edges)
    team = []
    for n, rid in enumerate(roster):
        c = WlsConsensus(rid, roster, spec)
        c.start(step, F[n], a[n], rounds=rounds)
        team.append(c)
    fused = run_lockstep(team, {rid: channel.endpoint(rid) for rid in roster})
    return fused, channel


def _path(ids):
    return [(ids[n], ids[n + 1]) for n in range(len(ids) - 1)]


def _ring(ids):
    return _path(ids) + [(ids[-1], ids[0])]


def _connected(ids, edges):
    seen, todo = {ids[0]}, [ids[0]]
    while todo:
        i = todo.pop()
        for j in _neighbours(edges, i):
            if j not in seen:
                seen.add(j)
                todo.append(j)
    return len(seen) == len(ids)


def _geometric(ids, seed, radius=0.45):
    rng = np.random.default_rng(seed)
    while True:
        xy = rng.random((len(ids), 2))
        edges = [(ids[p], ids[q]) for p, q in itertools.combinations(range(len(ids)), 2)
                 if np.linalg.norm(xy[p] - xy[q]) <= radius]
        if _connected(ids, edges):
            return edges


GRAPHS = {
    "path5": ((1, 2, 3, 4, 5), _path((1, 2, 3, 4, 5))),
    "ring6": ((2, 4, 6, 8, 10, 12), _ring((2, 4, 6, 8, 10, 12))),
    "geometric7a": ((1, 3, 5, 7, 9, 11, 13), _geometric((1, 3, 5, 7, 9, 11, 13), 1)),
    "geometric7b": ((1, 2, 3, 4, 5, 6, 7), _geometric((1, 2, 3, 4, 5, 6, 7), 2)),
}


# -- (a) convergence to the centralised WLS -------------------------------------------------


@pytest.mark.parametrize("method", ["mdw", "metropolis"])
@pytest.mark.parametrize("graph", sorted(GRAPHS))
def test_converges_to_the_centralised_wls_on_connected_graphs(graph, method):
    roster, edges = GRAPHS[graph]
    rng = np.random.default_rng(len(graph))
    F, a = _random_blocks(rng, len(roster), len(roster) + 1)
    Z, C = centralised_wls(F, a)
    corrected, _ = _run_team(roster, F, a, edges, method, "corrected")
    faithful, _ = _run_team(roster, F, a, edges, method, "faithful")
    for rid in roster:
        np.testing.assert_allclose(corrected[rid].positions, Z, rtol=0, atol=1e-9)
        np.testing.assert_allclose(corrected[rid].covariances, C, rtol=0, atol=1e-9)
        assert corrected[rid].component_size_estimate == pytest.approx(len(roster), abs=1e-9)
        np.testing.assert_allclose(faithful[rid].positions, Z, rtol=0, atol=1e-9)
        np.testing.assert_allclose(faithful[rid].covariances, len(roster) * C, rtol=0, atol=1e-9)
        assert corrected[rid].entity_ids == entity_order(roster)


def test_layout_is_robots_ascending_then_the_target():
    assert entity_order((5, 2, 9)) == (2, 5, 9, TARGET_ID)
    with pytest.raises(ValueError):
        entity_order((0, 1))


# -- (b) conservation of the team's information ---------------------------------------------


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 7), method=st.sampled_from(["mdw", "metropolis"]))
def test_a_round_preserves_the_total_information(seed, n, method):
    rng = np.random.default_rng(seed)
    roster = tuple(int(r) for r in np.sort(rng.choice(np.arange(1, 50), size=n, replace=False)))
    edges = [(roster[p], roster[q]) for p, q in itertools.combinations(range(n), 2) if rng.random() < 0.5]
    F, a = _random_blocks(rng, n, n + 1)
    spec = ConsensusSpec(method=method, rounds=1)
    team = [WlsConsensus(rid, roster, spec) for rid in roster]
    for c, Fi, ai in zip(team, F, a, strict=True):
        c.start(0, Fi, ai)
    for _ in range(team[0].rounds_total):  # metropolis: the hello round first
        packets = [c.packet() for c in team]
        for c in team:
            c.absorb({p.sender_id: p for p in packets if p.sender_id in _neighbours(edges, c.own_id)})
    after = [c.packet() for c in team]
    np.testing.assert_allclose(sum(p.information for p in after), F.sum(axis=0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sum(p.information_vector for p in after), a.sum(axis=0),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sum(p.component_indicator for p in after), np.ones(n), atol=1e-12)
    assert all(c.finished and c.rounds_done == (2 if method == "metropolis" else 1) for c in team)


# -- (c) disconnected components ------------------------------------------------------------


@pytest.mark.parametrize("method", ["mdw", "metropolis"])
def test_disconnected_components_converge_separately(method):
    roster = (1, 2, 3, 4, 5, 6)
    groups = [(1, 3, 4), (2, 6), (5,)]
    edges = [(1, 3), (3, 4), (2, 6)]
    F, a = _random_blocks(np.random.default_rng(5), 6, 7)
    fused, _ = _run_team(roster, F, a, edges, method, "corrected")
    for group in groups:
        rows = [roster.index(r) for r in group]
        Z, C = centralised_wls(F[rows], a[rows])
        for rid in group:
            np.testing.assert_allclose(fused[rid].positions, Z, atol=1e-9)
            np.testing.assert_allclose(fused[rid].covariances, C, atol=1e-9)
            assert fused[rid].component_size_estimate == pytest.approx(len(group), abs=1e-9)


def test_an_isolated_robot_keeps_its_local_estimate():
    roster = (1, 2)
    F, a = _random_blocks(np.random.default_rng(1), 2, 3)
    fused, _ = _run_team(roster, F, a, [], rounds=50)
    np.testing.assert_allclose(fused[1].covariances, np.linalg.inv(F[0]))
    assert fused[1].component_size_estimate == 1.0


# -- run_consensus through a radio ----------------------------------------------------------


class _Replay:
    """A radio that hands back the packets a lockstep run recorded, as a blocking radio would."""

    def __init__(self, channel, robot_id):
        self.endpoint = channel.endpoint(robot_id)
        self.sent: list[ConsensusPacket] = []

    def send(self, packet):
        self.sent.append(packet)

    def receive(self, step, round):
        return self.endpoint.receive(step, round)


def test_run_consensus_equals_the_lockstep_run():
    roster, edges = GRAPHS["path5"]
    F, a = _random_blocks(np.random.default_rng(9), 5, 6)
    fused, channel = _run_team(roster, F, a, edges, rounds=30)
    spec = ConsensusSpec(rounds=30)
    for n, rid in enumerate(roster):
        c = WlsConsensus(rid, roster, spec)
        c.start(3, F[n], a[n])
        radio = _Replay(channel, rid)
        result = run_consensus(c, radio)
        assert len(radio.sent) == 30
        np.testing.assert_array_equal(result.positions, fused[rid].positions)
        np.testing.assert_array_equal(result.covariances, fused[rid].covariances)


# -- (d) Fig. 5: error against the number of robots -----------------------------------------


def _fig5_mean_error(n_robots: int, steps: int = 300) -> float:
    rng = np.random.default_rng(100 + n_robots)
    roster = tuple(range(1, n_robots + 1))
    spec = ConsensusSpec(method="mdw", rounds=1, covariance="faithful")
    positions = rng.random((n_robots, 2))  # U[0,1]², x̂ = x, P = I (docs/original_implementation.md §10.6)
    beliefs = {rid: Belief(roster, spec) for rid in roster}
    team = [WlsConsensus(rid, roster, spec) for rid in roster]
    everyone = [(p, q) for p, q in itertools.combinations(roster, 2)]  # Rc = 1e5: complete graph
    cam = 0.01 * np.eye(2)  # R_dist = 0.01·I, σ = 0.1 m
    errors = []
    for k in range(steps):
        phi = 2 * math.pi * k / steps
        target = np.array([20.0 * math.cos(phi), 10.0 * math.sin(2 * phi)])
        channel = RecordingRadio(everyone)
        for c, rid in zip(team, roster, strict=True):
            x = positions[rid - 1]
            det = Detection("target", TARGET_ID, target - x + rng.multivariate_normal(np.zeros(2), cam),
                            cam, "map")
            z, C = project_detection(det, x, None, np.eye(2))
            F, a = beliefs[rid].local(rid, x, np.eye(2), {TARGET_ID: (z, C)})
            c.start(k, F, a)
        fused = run_lockstep(team, {rid: channel.endpoint(rid) for rid in roster})
        for rid in roster:
            beliefs[rid].store(fused[rid])
        errors.append(np.linalg.norm(fused[1].block(TARGET_ID)[0] - target))
    return float(np.mean(errors))


def test_fig5_target_error_falls_as_one_over_root_n():
    means = {n: _fig5_mean_error(n) for n in (1, 4, 9, 15)}
    for n, mean in means.items():
        expected = 0.1 * math.sqrt(math.pi / 2) / math.sqrt(n)  # 0.1253/√N (docs/original_implementation.md §12.2)
        assert mean == pytest.approx(expected, rel=0.25)
    values = [means[n] for n in (1, 4, 9, 15)]
    assert all(b < a for a, b in itertools.pairwise(values))


# -- (e) Table I: covariance before and after one consensus ---------------------------------


def _step(roster, beliefs, P, truth, seen, spec, step, rng, cam):
    """One consensus step of 4 robots: local information from what each sees, then fuse."""
    everyone = list(itertools.combinations(roster, 2))
    channel = RecordingRadio(everyone)
    team, before = [], {}
    for rid in roster:
        meas = {}
        for j in seen[rid]:
            m = truth[j] - truth[rid] + rng.multivariate_normal(np.zeros(2), cam)
            z, C = project_detection(Detection("robot", j, m, cam, "map"), truth[rid], None, P[rid])
            meas[j] = (z, C)
        F, a = beliefs[rid].local(rid, truth[rid], P[rid], meas)
        before[rid] = np.linalg.inv(F)
        c = WlsConsensus(rid, roster, spec)
        c.start(step, F, a)
        team.append(c)
    fused = run_lockstep(team, {rid: channel.endpoint(rid) for rid in roster})
    for rid in roster:
        beliefs[rid].store(fused[rid])
    return before, fused


def test_table1_consensus_shrinks_every_block_of_robot_1_with_faithful_covariance():
    roster = (1, 2, 3, 4)
    spec = ConsensusSpec(covariance="faithful", rounds=50)
    rng = np.random.default_rng(11)
    cam = 0.04**2 * np.eye(2)
    P = {1: 0.21**2 * np.eye(2), 2: 0.12**2 * np.eye(2), 3: 0.10**2 * np.eye(2), 4: 0.11**2 * np.eye(2)}
    truth = {1: np.array([0.0, 0.0]), 2: np.array([3.0, 1.0]), 3: np.array([-2.0, 4.0]),
             4: np.array([1.0, -3.0]), TARGET_ID: np.array([1.0, 1.5])}
    beliefs = {rid: Belief(roster, spec) for rid in roster}
    all_seen = {rid: [j for j in (*roster, TARGET_ID) if j != rid] for rid in roster}
    _, first = _step(roster, beliefs, P, truth, all_seen, spec, 0, rng, cam)
    seen = dict(all_seen)
    seen[1] = [2, TARGET_ID]  # robot 1 does not see R3, R4 this step
    before, fused = _step(roster, beliefs, P, truth, seen, spec, 1, rng, cam)
    sigma_before = np.sqrt(np.diagonal(before[1], axis1=1, axis2=2))
    sigma_after = np.sqrt(np.diagonal(fused[1].covariances, axis1=1, axis2=2))
    assert np.all(sigma_after <= sigma_before)
    # The unseen blocks start from √5 × the previous output (docs/original_implementation.md §12.3's reading).
    for j in (3, 4):
        k = fused[1].index(j)
        np.testing.assert_allclose(before[1][k], 5 * first[1].covariances[k])
    assert sigma_before[fused[1].index(1)] == pytest.approx([0.21, 0.21])


# -- (f) unseen inflation and saturation ------------------------------------------------------


def _stored_belief(spec, cov_robot, cov_target, stale_share=None):
    roster = (1, 2, 3)
    belief = Belief(roster, spec, stale_share=stale_share)
    covs = np.array([cov_robot, cov_robot, cov_robot, cov_target], dtype=float)
    positions = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0], [7.0, 8.0]])
    belief.store(Fused(belief.entity_ids, positions, covs, 3.0))
    return belief


@pytest.mark.parametrize("covariance", ["faithful", "corrected"])
def test_unseen_blocks_are_inflated_5x_robots_and_10x_target(covariance):
    spec = ConsensusSpec(covariance=covariance)
    c0 = np.array([[0.04, 0.01], [0.01, 0.03]])
    belief = _stored_belief(spec, c0, c0, stale_share=False)
    own_cov = 0.2 * np.eye(2)
    F, a = belief.local(1, np.array([0.5, 0.5]), own_cov, {})
    C = np.linalg.inv(F)
    np.testing.assert_allclose(C[0], own_cov)  # own block: the EKF estimate
    np.testing.assert_allclose(C[1], 5 * c0)
    np.testing.assert_allclose(C[2], 5 * c0)
    np.testing.assert_allclose(C[3], 10 * c0)
    np.testing.assert_allclose(np.linalg.solve(F, a[..., None])[..., 0],
                               [[0.5, 0.5], [3.0, 4.0], [5.0, 6.0], [7.0, 8.0]])


def test_inflation_saturates_at_1e6_by_the_spectral_norm():
    spec = ConsensusSpec(covariance="faithful")
    near = np.diag([1.9e5, 1.0])  # ‖5·C‖₂ = 9.5e5 < 1e6: kept
    belief = _stored_belief(spec, near, np.diag([1e5, 1.0]))  # ‖10·C‖₂ = 1e6: saturated
    _, C = belief.stale()
    np.testing.assert_allclose(C[1], 5 * near)
    np.testing.assert_allclose(C[3], 1e6 * np.eye(2))
    belief = _stored_belief(spec, np.diag([2.0e5, 1.0]), np.eye(2))
    _, C = belief.stale()
    np.testing.assert_allclose(C[1], 1e6 * np.eye(2))


def test_a_fresh_belief_knows_nothing():
    spec = ConsensusSpec()
    belief = Belief((1, 2), spec)
    np.testing.assert_allclose(belief.covariances, np.broadcast_to(1e6 * np.eye(2), (3, 2, 2)))
    F, _ = belief.local(1, np.zeros(2), np.eye(2), {})
    np.testing.assert_allclose(F[1:], np.broadcast_to(1e-6 * np.eye(2), (2, 2, 2)))


def test_several_measurements_of_one_entity_add_their_information():
    spec = ConsensusSpec(covariance="faithful")
    belief = Belief((1, 2, 3), spec)
    z1, c1 = np.array([1.0, 0.0]), np.diag([0.1, 0.2])
    z2, c2 = np.array([1.2, 0.4]), np.diag([0.3, 0.1])
    meas = {3: [(z1, c1), (z2, c2)], 1: (np.array([9.0, 9.0]), np.eye(2)), 77: (z1, c1)}
    F, a = belief.local(1, np.array([0.0, 0.0]), 0.5 * np.eye(2), meas)
    k = belief.index(3)
    np.testing.assert_allclose(F[k], np.linalg.inv(c1) + np.linalg.inv(c2))
    np.testing.assert_allclose(a[k], np.linalg.inv(c1) @ z1 + np.linalg.inv(c2) @ z2)
    np.testing.assert_allclose(F[0], 2 * np.eye(2))  # own measurement ignored: the EKF's P
    np.testing.assert_allclose(a[0], [0.0, 0.0])
    single, _ = belief.local(1, np.zeros(2), np.eye(2), {3: (z1, c1)})
    np.testing.assert_allclose(single[k], np.linalg.inv(c1))


def test_stale_share_lets_a_lost_target_grow_uncertain_in_a_large_team():
    roster = tuple(range(1, 11))
    edges = list(itertools.combinations(roster, 2))

    def lost_target_growth(stale_share):
        spec = ConsensusSpec(covariance="corrected", rounds=5)
        beliefs = {rid: Belief(roster, spec, stale_share=stale_share) for rid in roster}
        variances = []
        for step in range(4):
            channel = RecordingRadio(edges)
            team = []
            for rid in roster:
                meas = {TARGET_ID: (np.zeros(2), 0.01 * np.eye(2))} if step == 0 else {}
                F, a = beliefs[rid].local(rid, np.array([rid, 0.0]), 0.01 * np.eye(2), meas)
                c = WlsConsensus(rid, roster, spec)
                c.start(step, F, a)
                team.append(c)
            fused = run_lockstep(team, {rid: channel.endpoint(rid) for rid in roster})
            for rid in roster:
                beliefs[rid].store(fused[rid])
            variances.append(fused[1].block(TARGET_ID)[1][0, 0])
        return np.array(variances)

    shared = lost_target_growth(True)
    np.testing.assert_allclose(shared[1:] / shared[:-1], 10.0, rtol=1e-6)  # ×10 per unseen step
    naive = lost_target_growth(False)
    np.testing.assert_allclose(naive[1:] / naive[:-1], 1.0, rtol=1e-6)  # counted |G| = 10 times


# -- (g) packet filtering and order ---------------------------------------------------------


def _packet(sender, step, rnd, F, a, roster, degree=2):
    ind = np.zeros(len(roster))
    ind[roster.index(sender)] = 1.0
    return ConsensusPacket(sender, step, rnd, entity_order(roster), F, a, degree, ind)


def test_packets_from_outside_the_roster_or_other_steps_or_rounds_are_ignored():
    roster = (1, 2, 3, 4)
    rng = np.random.default_rng(4)
    F, a = _random_blocks(rng, 4, 5)
    spec = ConsensusSpec(rounds=3)

    def fresh():
        c = WlsConsensus(1, roster, spec)
        c.start(7, F[0], a[0])
        return c

    good = _packet(2, 7, 0, F[1], a[1], roster)
    outsider = _packet(2, 7, 0, F[3], a[3], roster)
    outsider = ConsensusPacket(9, 7, 0, outsider.entity_ids, outsider.information, outsider.information_vector, 2,
                               outsider.component_indicator)
    noise = {
        9: outsider,  # not a robot of the roster
        3: _packet(3, 6, 0, F[2], a[2], roster),  # wrong step
        1: _packet(1, 7, 0, F[3], a[3], roster),  # its own packet, echoed
    }
    reference = fresh()
    reference.absorb({2: good})
    c = fresh()
    c.absorb({**noise, 2: good})
    np.testing.assert_array_equal(c.packet().information, reference.packet().information)
    np.testing.assert_array_equal(c.packet().information_vector, reference.packet().information_vector)
    late = fresh()
    late.absorb({2: good, 3: _packet(3, 7, 1, F[2], a[2], roster)})  # wrong round
    np.testing.assert_array_equal(late.packet().information, reference.packet().information)
    assert c.rounds_done == 1 and c.packet().round == 1 and c.heard == (2,)
    alone = fresh()
    alone.absorb({})  # a round with no packet changes nothing
    np.testing.assert_array_equal(alone.packet().information, F[0])
    assert alone.rounds_done == 1


def test_processing_does_not_depend_on_arrival_order():
    roster = (1, 2, 3, 4, 5)
    F, a = _random_blocks(np.random.default_rng(8), 5, 6)
    packets = [_packet(s, 0, 0, F[s - 1], a[s - 1], roster, degree=4) for s in (2, 3, 4, 5)]
    results = []
    for method in ("mdw", "metropolis"):
        for order in (packets, packets[::-1], [packets[2], packets[0], packets[3], packets[1]]):
            c = WlsConsensus(1, roster, ConsensusSpec(method=method))
            c.start(0, F[0], a[0])
            if method == "metropolis":
                c.absorb({p.sender_id: dataclasses.replace(p, round=0) for p in order})  # hello
                order = [dataclasses.replace(p, round=1) for p in order]
            c.absorb({p.sender_id: p for p in order})
            results.append((method, c.packet()))
    for (m1, p1), (m2, p2) in itertools.combinations(results, 2):
        if m1 == m2:
            np.testing.assert_array_equal(p1.information, p2.information)
            np.testing.assert_array_equal(p1.information_vector, p2.information_vector)
            np.testing.assert_array_equal(p1.component_indicator, p2.component_indicator)


def test_packet_carries_degree_indicator_and_round():
    roster = (3, 5, 8)
    c = WlsConsensus(5, roster, ConsensusSpec(rounds=2))
    F, a = _random_blocks(np.random.default_rng(0), 1, 4)
    c.start(12, F[0], a[0], heard_steps=np.array([4.0, -1.0, 9.0]))
    p = c.packet()
    assert (p.sender_id, p.step, p.round, p.degree) == (5, 12, 0, 0)  # it has heard nobody yet
    assert p.entity_ids == (3, 5, 8, TARGET_ID)
    np.testing.assert_array_equal(p.component_indicator, [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(p.heard_steps, [4.0, 12.0, 9.0])  # its own entry: this step
    assert c.rounds_total == 2 and not c.finished
    c.absorb({3: dataclasses.replace(p, sender_id=3, heard_steps=np.array([12.0, 10.0, 2.0]))})
    assert c.packet().degree == 1 and c.heard == (3,)
    np.testing.assert_array_equal(c.heard_steps, [12.0, 12.0, 9.0])  # merged by max
    c.absorb({})
    assert c.finished and c.packet().done
    c.absorb({})  # after the last round: nothing happens
    assert c.rounds_done == 2


@pytest.mark.parametrize("method", ["mdw", "metropolis"])
def test_team_rounds_give_the_per_robot_rounds_bit_for_bit(method):
    from encircle_agent.consensus import run_team_rounds

    rng = np.random.default_rng(21)
    roster = (1, 2, 3, 4, 5, 6)
    edges = [(1, 2), (2, 3), (3, 1), (3, 4), (5, 6)]
    F, a = _random_blocks(rng, len(roster), len(roster) + 1)
    spec = ConsensusSpec(method=method, rounds=17)
    teams = []
    for _ in range(2):
        team = [WlsConsensus(i, roster, spec) for i in roster]
        for k, c in enumerate(team):
            c.start(4, F[k], a[k], heard_steps=np.arange(6.0) - k)
        teams.append(team)
    channel = RecordingRadio(edges)
    per_robot = run_lockstep(teams[0], {c.own_id: channel.endpoint(c.own_id) for c in teams[0]})
    senders = {i: _neighbours(edges, i) for i in roster}  # the radio's table, never the cores'
    rounds = 17 + (1 if method == "metropolis" else 0)  # metropolis: the hello round
    assert run_team_rounds(teams[1], senders) == len(roster) * rounds
    for c, d in zip(teams[1], teams[0], strict=True):
        assert c.finished
        fused = c.result()
        np.testing.assert_array_equal(fused.positions, per_robot[c.own_id].positions)
        np.testing.assert_array_equal(fused.covariances, per_robot[c.own_id].covariances)
        np.testing.assert_array_equal(c.heard_steps, d.heard_steps)
        assert c.heard == d.heard == _neighbours(edges, c.own_id) and c.degree == d.degree
