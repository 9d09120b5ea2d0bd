"""The robot's own tracks of anonymous point obstacles (tracking.py): association, motion, speed cap."""

import numpy as np
from encircle_agent.agent import Agent
from encircle_agent.tracking import MIN_STATIC_UPDATES, UNASSOCIATED, ObstacleTracker
from encircle_msgs_py.records import Detection, Detections
from encircle_msgs_py.robot_config import robot_config
from encircle_msgs_py.scenario import load_scenario

DT = 0.1
V_MAX = 2.78
R = 0.05**2 * np.eye(2)


def _tracker(unicycle=False):
    return ObstacleTracker(unicycle, DT, V_MAX, np.zeros((2, 2)))


def test_two_crossing_obstacles_keep_their_tracks_under_noise():
    rng = np.random.default_rng(4)
    tracker = _tracker()
    swaps = 0
    for _ in range(5):
        tracker.reset()
        labels = None
        for k in range(60):
            t = k * DT
            # Two obstacles crossing at right angles at 2 m/s, nearest 0.35 m apart (7σ) at t = 3 s.
            a = np.array([-6.0 + 2.0 * t, 0.0])
            b = np.array([0.5, -6.0 + 2.0 * t])
            truth = np.array([a, b])
            order = rng.permutation(2)  # the camera lists them in no particular order
            z = truth[order] + rng.normal(0.0, 0.05, (2, 2))
            if k:
                tracker.move(np.zeros(2))
            out = tracker.update(z, R)
            ids = {int(order[n]): out[n].track_id for n in range(2)}
            if labels is None:
                labels = ids
            swaps += ids != labels
    assert swaps == 0


def test_a_mover_is_flagged_moving_with_its_velocity_and_a_static_one_static():
    rng = np.random.default_rng(0)
    tracker = _tracker()
    for k in range(30):
        if k:
            tracker.move(np.zeros(2))
        z = np.array([[5.0, 1.0], [-3.0 + 1.5 * k * DT, 4.0]]) + rng.normal(0.0, 0.05, (2, 2))
        static, mover = tracker.update(z, R)
        if k == 0:
            assert static.speed_bound_mps == mover.speed_bound_mps == V_MAX  # unknown yet: the design bound
            assert not static.confirmed_mover and not mover.confirmed_mover
    assert not static.confirmed_mover and static.speed_bound_mps < 0.25 * V_MAX
    assert mover.confirmed_mover and mover.speed_bound_mps == V_MAX
    np.testing.assert_allclose(mover.velocity, [1.5, 0.0], atol=0.25)
    assert np.linalg.norm(static.velocity) < 0.2


def test_a_static_obstacle_stays_static_while_the_robot_drives_and_turns():
    rng = np.random.default_rng(2)
    tracker = _tracker(unicycle=True)
    pose, theta = np.zeros(2), 0.0
    world = np.array([4.0, 2.0])
    for k in range(40):
        if k:
            u = np.array([0.2, 0.1])  # (Δs, Δθ)
            pose = pose + u[0] * np.array([np.cos(theta), np.sin(theta)])
            theta += u[1]
            tracker.move(u)
        c, s = np.cos(theta), np.sin(theta)
        body = np.array([[c, s], [-s, c]]) @ (world - pose)
        (out,) = tracker.update(body[None] + rng.normal(0.0, 0.05, (1, 2)), R)
        assert out.note in ("", "new track") and (out.note == "new track") == (k == 0)
    assert k + 1 > MIN_STATIC_UPDATES and not out.confirmed_mover and len(tracker) == 1
    assert out.speed_bound_mps < 0.25 * V_MAX


def test_a_mover_faster_than_the_design_bound_is_capped_and_kept_through_a_turn():
    tracker = _tracker()
    first = None
    for k in range(20):
        if k:
            tracker.move(np.zeros(2))
        x = 4.0 * k * DT if k < 12 else 4.0 * 1.1 - 4.0 * (k - 11) * DT  # 4 m/s, then straight back
        (out,) = tracker.update(np.array([[x, 0.0]]), R)
        first = out.track_id if first is None else first
        assert out.track_id == first  # the reversal keeps the track (its velocity restarts)
        assert np.linalg.norm(out.velocity) <= V_MAX + 1e-12
    assert out.confirmed_mover


def test_unassociable_detections_are_reported_and_never_crash():
    tracker = _tracker()
    tracker.update(np.array([[1.0, 1.0]]), R)
    tracker.move(np.zeros(2))
    out = tracker.update(np.array([[np.nan, 1.0], [9.0, 9.0]]), R)
    assert out[0].track_id == UNASSOCIATED and "not a number" in out[0].note and out[0].speed_bound_mps == V_MAX
    assert out[1].note == "new track"
    for _ in range(5):  # the first one, unseen, is dropped after coasting
        tracker.move(np.zeros(2))
        tracker.update(np.zeros((0, 2)), R)
    assert len(tracker) == 0
    tracker.move(np.array([np.inf, 0.0]))  # a motion that is not a number forgets the tracks
    assert len(tracker) == 0


def test_the_agent_compensates_by_the_design_bound_until_it_sees_an_obstacle_stand_still():
    scenario = load_scenario("default", overrides={"design": {"assumed_obstacle_max_speed_mps": 2.0}})
    rid = scenario.robot_ids[0]
    agent = Agent(robot_config(scenario, rid))
    frame = "body" if agent.unicycle else "map"
    steps = []
    for step in range(30):
        det = Detection("obstacle", None, np.array([4.0, 0.5]), 0.0004 * np.eye(2), frame)
        agent.begin_step(step, 0.1 * step, None, Detections(rid, step, 0.1 * step, (det,), frame=frame))
        agent.last_command = None  # stands still
        (gen,) = agent._obstacle_generators
        steps.append(gen.max_step_m)
    assert steps[0] == 2.0 * scenario.dt_s  # unknown: the design bound's step
    assert steps[-1] < 0.5 * steps[0]  # seen standing still: only the speed it cannot rule out
