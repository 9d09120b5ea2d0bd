"""Boundary memory (outlines.py, ``cell.outline_memory_steps``): anonymous boundary samples averaged in the robot's own frame."""

import numpy as np
import pytest
from encircle_agent.agent import Agent
from encircle_agent.outlines import BoundaryMemory
from encircle_msgs_py.records import BoundaryStretch, Detections
from encircle_msgs_py.robot_config import robot_config
from encircle_msgs_py.scenario import load_scenario

# Two faces of a 4 m box seen from near its corner, relative to the robot: samples 2 m apart (the
# camera's default spacing), the corner included.
SQUARE = np.array([[2.0, 2.0], [2.0, 0.0], [2.0, -2.0], [4.0, -2.0], [6.0, -2.0]])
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


def test_a_unicycle_carries_the_boundary_through_its_own_motion_exactly():
    rng = np.random.default_rng(0)
    memory = BoundaryMemory(unicycle=True, window_steps=10, drift_cov=np.zeros((2, 2)))
    memory.fuse([SQUARE], R_CAM)  # noise-free first sight
    for u, truth in _unicycle_walk(rng, 30):
        memory.move(u)
        # A measurement equal to the truth leaves the points on the truth: the motion was carried exactly.
        (out,) = memory.fuse([truth], R_CAM)
        np.testing.assert_allclose(out, truth, atol=1e-9)
    assert len(memory) == len(SQUARE)


def test_the_average_is_several_times_nearer_the_truth_than_one_view():
    rng = np.random.default_rng(1)
    memory = BoundaryMemory(unicycle=True, window_steps=10, drift_cov=np.zeros((2, 2)))
    single, fused = [], []
    for k, (u, truth) in enumerate(_unicycle_walk(rng, 400)):
        memory.move(u)
        z = truth + rng.normal(0.0, 0.3, truth.shape)
        (out,) = memory.fuse([z], R_CAM)
        if k >= 20:
            single.append(np.abs(z - truth).max())
            fused.append(np.abs(out - truth).max())
    assert np.mean(fused) < 0.5 * np.mean(single)  # ~1/√10 of one view's, with a floor on the memory
    assert np.percentile(fused, 99) < 0.6 * np.percentile(single, 99)  # the camera's tail does not get through


def test_no_identity_is_needed_the_samples_are_associated_by_position():
    # The same points, met as one stretch, then as two stretches in the other order and direction.
    memory = BoundaryMemory(unicycle=False, window_steps=10, drift_cov=np.zeros((2, 2)))
    rng = np.random.default_rng(3)
    errs = []
    for k in range(60):
        z = SQUARE + rng.normal(0.0, 0.3, SQUARE.shape)
        if k % 2:
            out = np.concatenate(memory.fuse([z], R_CAM))
        else:
            tail, head = memory.fuse([z[3:][::-1], z[:3]], R_CAM)
            out = np.concatenate([head, tail[::-1]])
        if k >= 20:
            errs.append(np.abs(out - SQUARE).mean())
    assert np.mean(errs) < 0.5 * 0.3 * np.sqrt(2.0 / np.pi)  # |N(0, σ)| averages 0.8σ for one view
    assert len(memory) < 2 * len(SQUARE)  # the views met the same points


def test_a_linear_robot_moves_its_map_aligned_points_by_v_dt():
    memory = BoundaryMemory(unicycle=False, window_steps=10, drift_cov=np.zeros((2, 2)))
    memory.fuse([SQUARE], R_CAM)
    memory.move(np.array([0.5, -0.2]))
    np.testing.assert_allclose(memory.points, SQUARE - [0.5, -0.2], atol=1e-12)
    (out,) = memory.fuse([SQUARE - [0.5, -0.2]], R_CAM)
    np.testing.assert_allclose(out, SQUARE - [0.5, -0.2], atol=1e-12)


def test_a_jump_beyond_the_gate_starts_new_points_from_the_camera():
    memory = BoundaryMemory(unicycle=False, window_steps=10, drift_cov=np.zeros((2, 2)))
    for _ in range(10):
        memory.fuse([SQUARE], R_CAM)
    moved = SQUARE + [0.0, 10.0]  # a command that was never executed, a restart of the world
    np.testing.assert_array_equal(memory.fuse([moved], R_CAM)[0], moved)
    assert memory.restarts == len(SQUARE)


def test_points_out_of_view_are_forgotten_and_memory_one_is_the_paper():
    memory = BoundaryMemory(unicycle=False, window_steps=3, drift_cov=np.zeros((2, 2)))
    memory.fuse([SQUARE], R_CAM)
    for _ in range(3):
        memory.fuse([], R_CAM)
    assert len(memory) == 0
    np.testing.assert_array_equal(memory.fuse([SQUARE + 0.5], R_CAM)[0], SQUARE + 0.5)
    paper = BoundaryMemory(unicycle=False, window_steps=1, drift_cov=np.zeros((2, 2)))
    for k in range(3):
        np.testing.assert_array_equal(paper.fuse([SQUARE + 0.1 * k], R_CAM)[0], SQUARE + 0.1 * k)
    memory.move(np.array([np.nan, 0.0]))  # a motion that is not a number forgets rather than corrupts
    assert len(memory) == 0


def test_the_truths_drift_keeps_the_memory_short():
    # With process noise on the truth the robot's own model drifts from it: old views count less.
    drifting = BoundaryMemory(unicycle=False, window_steps=10, drift_cov=0.05 * np.eye(2))
    exact = BoundaryMemory(unicycle=False, window_steps=10, drift_cov=np.zeros((2, 2)))
    for m in (drifting, exact):
        for _ in range(20):
            m.move(np.zeros(2))
            m.fuse([SQUARE], R_CAM)
    step = SQUARE + 0.4  # within the gate of both
    assert (np.abs(drifting.fuse([step], R_CAM)[0] - SQUARE).max()
            > 1.5 * np.abs(exact.fuse([step], R_CAM)[0] - SQUARE).max())


@pytest.mark.parametrize("memory", [1, 10])
def test_the_agent_builds_its_cell_from_the_averaged_boundary(memory):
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
        detections = Detections(robot_id=rid, step=step, stamp_s=0.1 * step, items=(), frame=frame,
                                stretches=(BoundaryStretch(points_m=noisy, covariance_m2=R_CAM, frame=frame),))
        agent.begin_step(step, 0.1 * step, None, detections)
        agent.last_command = None  # stands still: nothing to carry the outline through
        shape = agent._obstacle_shapes[0]
        heading = agent.estimator.heading
        rel = shape.points_m - agent.estimator.position
        if heading is not None:
            rel = rel @ _rot(heading)  # back into the body frame: x_body = Rᵀ·x_map
        if step >= 10:
            errors.append(np.abs(rel - truth).max())
    if memory == 1:
        assert np.mean(errors) > 0.35
    else:
        assert np.mean(errors) < 0.2
