"""Outline memory (outlines.py, ``cell.outline_memory_steps``): extended obstacles averaged in the robot's own frame."""

import numpy as np
import pytest
from encircle_agent.agent import Agent
from encircle_agent.outlines import OutlineTracker
from encircle_msgs_py.records import Detections, ObstacleOutline
from encircle_msgs_py.robot_config import robot_config
from encircle_msgs_py.scenario import load_scenario

SQUARE = np.array([[2.0, -1.0], [4.0, -1.0], [4.0, 1.0], [2.0, 1.0]])  # relative to the robot
R_CAM = 0.09 * np.eye(2)  # the paper's 0.3 m


def _rot(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _unicycle_walk(rng, steps):
    """Yield (u, true relative vertices in the body frame) for a unicycle driving and turning past SQUARE."""
    pose, theta = np.zeros(2), 0.0
    world = SQUARE.copy()
    for _ in range(steps):
        u = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.13, 0.13)])  # (Δs, Δθ) of one step
        pose = pose + u[0] * np.array([np.cos(theta), np.sin(theta)])  # eq. 2: along the old heading
        theta += u[1]
        yield u, (world - pose) @ _rot(-theta).T


def test_a_unicycle_carries_the_outline_through_its_own_motion_exactly():
    rng = np.random.default_rng(0)
    tracker = OutlineTracker(unicycle=True, window_steps=10, drift_cov=np.zeros((2, 2)))
    tracker.fuse(7, SQUARE, R_CAM)  # noise-free first sight
    for u, truth in _unicycle_walk(rng, 30):
        tracker.move(u)
        # A measurement equal to the truth leaves the track on the truth: the motion was carried exactly.
        np.testing.assert_allclose(tracker.fuse(7, truth, R_CAM), truth, atol=1e-9)


def test_the_average_is_several_times_nearer_the_truth_than_one_outline():
    rng = np.random.default_rng(1)
    tracker = OutlineTracker(unicycle=True, window_steps=10, drift_cov=np.zeros((2, 2)))
    single, fused = [], []
    for k, (u, truth) in enumerate(_unicycle_walk(rng, 400)):
        tracker.move(u)
        z = truth + rng.normal(0.0, 0.3, truth.shape)
        out = tracker.fuse(7, z, R_CAM)
        if k >= 20:
            single.append(np.abs(z - truth).max())
            fused.append(np.abs(out - truth).max())
    assert np.mean(fused) < 0.45 * np.mean(single)  # ~1/√10 of one outline's, with a floor on the memory
    assert max(fused) < 0.6 * max(single)  # and no draw of the tail gets through whole
    assert tracker.restarts == 0


def test_a_linear_robot_moves_its_map_aligned_outline_by_v_dt():
    tracker = OutlineTracker(unicycle=False, window_steps=10, drift_cov=np.zeros((2, 2)))
    tracker.fuse(3, SQUARE, R_CAM)
    tracker.move(np.array([0.5, -0.2]))
    np.testing.assert_allclose(tracker.fuse(3, SQUARE - [0.5, -0.2], R_CAM), SQUARE - [0.5, -0.2], atol=1e-12)


def test_a_jump_beyond_the_gate_restarts_the_outline_from_the_camera():
    tracker = OutlineTracker(unicycle=False, window_steps=10, drift_cov=np.zeros((2, 2)))
    for _ in range(10):
        tracker.fuse(3, SQUARE, R_CAM)
    moved = SQUARE + [3.0, 0.0]  # a command that was never executed, a restart of the world
    np.testing.assert_array_equal(tracker.fuse(3, moved, R_CAM), moved)
    assert tracker.restarts == 1


def test_an_outline_out_of_view_starts_afresh_and_memory_one_is_the_paper():
    tracker = OutlineTracker(unicycle=False, window_steps=10, drift_cov=np.zeros((2, 2)))
    tracker.fuse(3, SQUARE, R_CAM)
    tracker.keep_only([])
    np.testing.assert_array_equal(tracker.fuse(3, SQUARE + 0.5, R_CAM), SQUARE + 0.5)
    paper = OutlineTracker(unicycle=False, window_steps=1, drift_cov=np.zeros((2, 2)))
    for k in range(3):
        np.testing.assert_array_equal(paper.fuse(3, SQUARE + k, R_CAM), SQUARE + k)
    tracker.fuse(4, SQUARE, R_CAM)
    tracker.move(np.array([np.nan, 0.0]))  # a motion that is not a number forgets rather than corrupts
    np.testing.assert_array_equal(tracker.fuse(4, SQUARE + 0.2, R_CAM), SQUARE + 0.2)


def test_the_truths_drift_keeps_the_memory_short():
    # With process noise on the truth the robot's own model drifts from it: old outlines count less.
    drifting = OutlineTracker(unicycle=False, window_steps=10, drift_cov=0.05 * np.eye(2))
    exact = OutlineTracker(unicycle=False, window_steps=10, drift_cov=np.zeros((2, 2)))
    for t in (drifting, exact):
        for _ in range(20):
            t.move(np.zeros(2))
            t.fuse(1, SQUARE, R_CAM)
    step = SQUARE + 0.4  # within the gate of both
    assert np.abs(drifting.fuse(1, step, R_CAM) - SQUARE).max() > 1.5 * np.abs(exact.fuse(1, step, R_CAM) - SQUARE).max()


@pytest.mark.parametrize("memory", [1, 10])
def test_the_agent_builds_its_cell_from_the_averaged_outline(memory):
    # A robot standing still beside a wall: with memory its measured outline is the average, so its
    # vertices stay near the truth (relative to x̂) step after step; with 1 each step's draw passes.
    scenario = load_scenario("default", overrides={"noise": {"convention": "paper"},
                                                   "cell": {"outline_memory_steps": memory}})
    rid = scenario.robot_ids[0]
    agent = Agent(robot_config(scenario, rid))
    rng = np.random.default_rng(5)
    frame = "body" if agent.unicycle else "map"
    truth = SQUARE.copy()  # the agent never moves (no command yet: the first steps)
    errors = []
    for step in range(40):
        noisy = truth + rng.normal(0.0, 0.3, truth.shape)
        detections = Detections(robot_id=rid, step=step, stamp_s=0.1 * step, items=(),
                                outlines=(ObstacleOutline(entity_id=50, vertices_m=noisy, covariance_m2=R_CAM, frame=frame),))
        agent.begin_step(step, 0.1 * step, None, detections)
        agent.last_command = None  # stands still: nothing to carry the outline through
        shape = agent._obstacle_shapes[0]
        heading = agent.estimator.heading
        rel = shape.vertices_m - agent.estimator.position
        if heading is not None:
            rel = rel @ _rot(heading)  # back into the body frame: x_body = Rᵀ·x_map
        if step >= 10:
            errors.append(np.abs(rel - truth).max())
    if memory == 1:
        assert np.mean(errors) > 0.35
    else:
        assert np.mean(errors) < 0.2
