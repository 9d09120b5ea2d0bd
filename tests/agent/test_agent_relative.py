"""Projection of camera detections into the map frame, and its first-order covariance."""

from __future__ import annotations

import math

import numpy as np
import pytest
from encircle_agent.relative import project_detection, project_points, rotation
from encircle_msgs_py.records import Detection


def _detection(rel, cov, frame):
    return Detection(kind="target", entity_id=0, relative_position_m=np.asarray(rel, float),
                     covariance_m2=np.asarray(cov, float), frame=frame)


def test_map_frame_detection_is_added_to_the_position_exactly():
    det = _detection([3.0, -4.0], np.eye(2) * 0.01, "map")
    P = np.array([[0.2, 0.05], [0.05, 0.3]])
    z, C = project_detection(det, np.array([1.0, 2.0]), None, P)
    np.testing.assert_allclose(z, [4.0, -2.0])
    np.testing.assert_allclose(C, P + 0.01 * np.eye(2))  # C = P_xy + C_cam (docs/original_implementation.md §5.1)


def test_body_frame_detection_is_rotated_by_the_heading_exactly():
    truth, theta, target = np.array([2.0, -1.0]), 2.2, np.array([-3.0, 4.5])
    rel = rotation(theta).T @ (target - truth)  # what a noise-free camera reports (body frame)
    det = _detection(rel, np.eye(2) * 1e-4, "body")
    z, C = project_detection(det, truth, theta, np.eye(3) * 1e-3)
    np.testing.assert_allclose(z, target, atol=1e-12)
    assert C.shape == (2, 2)
    np.testing.assert_allclose(C, C.T)
    # forward is the heading: 1 m ahead of a robot facing +y lands 1 m up
    z, _ = project_detection(_detection([1.0, 0.0], np.eye(2), "body"), np.zeros(2), math.pi / 2,
                             np.eye(3))
    np.testing.assert_allclose(z, [0.0, 1.0], atol=1e-12)


def test_body_frame_needs_a_heading():
    with pytest.raises(ValueError, match="heading"):
        project_detection(_detection([1.0, 0.0], np.eye(2), "body"), np.zeros(2), None, np.eye(2))


def test_project_points_is_the_vectorised_projection():
    rng = np.random.default_rng(0)
    rel = rng.normal(size=(7, 2)) * 4
    P = np.array([[0.04, 0.01, 0.003], [0.01, 0.05, -0.002], [0.003, -0.002, 0.01]])
    cam = np.array([[0.02, 0.005], [0.005, 0.01]])
    points, covs = project_points(rel, "body", np.array([1.0, 1.0]), 0.7, P, cam)
    assert points.shape == (7, 2) and covs.shape == (7, 2, 2)
    for v in range(7):
        z, C = project_detection(_detection(rel[v], cam, "body"), np.array([1.0, 1.0]), 0.7, P)
        np.testing.assert_allclose(points[v], z)
        np.testing.assert_allclose(covs[v], C)


@pytest.mark.parametrize("frame", ["map", "body"])
def test_covariance_matches_monte_carlo_within_10_percent(frame):
    rng = np.random.default_rng(42)
    est_pos, est_theta = np.array([1.0, 2.0]), 0.6
    target = np.array([7.0, 5.0])
    cam = np.array([[0.04, 0.01], [0.01, 0.02]])
    if frame == "body":
        P = np.array([[0.05, 0.01, 0.004], [0.01, 0.04, -0.006], [0.004, -0.006, 0.0025]])
    else:
        P = np.array([[0.05, 0.01], [0.01, 0.04]])
    n = 40_000
    # The truth is the estimate minus an error drawn from P; the camera sees the truth.
    err = rng.multivariate_normal(np.zeros(len(P)), P, size=n)
    true_pos = est_pos - err[:, :2]
    noise = rng.multivariate_normal(np.zeros(2), cam, size=n)
    rel_true = target - true_pos
    if frame == "body":
        true_theta = est_theta - err[:, 2]
        c, s = np.cos(true_theta), np.sin(true_theta)
        rel = np.column_stack([c * rel_true[:, 0] + s * rel_true[:, 1],
                               -s * rel_true[:, 0] + c * rel_true[:, 1]]) + noise
        heading = est_theta
    else:
        rel = rel_true + noise
        heading = None
    z = np.array([project_detection(_detection(m, cam, frame), est_pos, heading, P)[0]
                  for m in rel[:2000]])
    points, _ = project_points(rel, frame, est_pos, heading, P, cam)
    np.testing.assert_allclose(points[:2000], z)
    _, C = project_detection(_detection(rel[0], cam, frame), est_pos, heading, P)
    empirical = np.cov((points - target).T)
    assert np.linalg.norm(empirical - C, 2) < 0.1 * np.linalg.norm(C, 2)
    np.testing.assert_allclose(np.diag(empirical), np.diag(C), rtol=0.1)


@pytest.mark.parametrize("frame", ["map", "body"])
def test_the_relative_covariance_is_the_projection_with_the_position_rows_zeroed_bit_for_bit(frame):
    # relative.relative_covariance writes J P Jᵀ out for a P with only σ_θ² left: the same bits
    # as the general projection, or the robots' trajectories change.
    from encircle_agent.relative import relative_covariance

    rng = np.random.default_rng(3)
    for _ in range(2000):
        a, b = rng.normal(size=(3, 3)), rng.normal(size=(2, 2))
        P = a @ a.T if frame == "body" else (a @ a.T)[:2, :2]
        det = _detection(rng.normal(scale=8.0, size=2), b @ b.T, frame)
        heading = float(rng.uniform(-4.0, 4.0)) if frame == "body" else None
        own = np.zeros_like(P)
        if frame == "body":
            own[2, 2] = P[2, 2]
        expected = project_detection(det, rng.normal(size=2), heading, own)[1]
        np.testing.assert_array_equal(relative_covariance(det, rng.normal(size=2), heading, P), expected)


@pytest.mark.parametrize("frame", ["map", "body"])
def test_one_pose_projection_gives_the_free_functions_bits(frame):
    """``Projection`` (one step's detections from one pose) is project_detection, relative_covariance, camera_in_map."""
    from encircle_agent.cell_bounds import camera_in_map
    from encircle_agent.relative import Projection, relative_covariance

    rng = np.random.default_rng(7)
    for _ in range(200):
        x = rng.normal(size=2) * 50
        a = rng.normal(size=(3, 3)) if frame == "body" else rng.normal(size=(2, 2))
        P = a @ a.T * rng.uniform(1e-4, 1.0)
        theta = float(rng.uniform(-math.pi, math.pi)) if frame == "body" else None
        b = rng.normal(size=(2, 2))
        cam = b @ b.T * rng.uniform(1e-4, 0.1)
        proj = Projection(x, theta, P)
        for _ in range(3):  # the camera term is cached by value: the second and third reuse it
            det = _detection(rng.normal(size=2) * 8, cam, frame)
            z, C = proj.detection(det)
            z0, C0 = project_detection(det, x, theta, P)
            np.testing.assert_array_equal(z, z0)
            np.testing.assert_array_equal(C, C0)
            np.testing.assert_array_equal(proj.relative_covariance(det), relative_covariance(det, x, theta, P))
            np.testing.assert_array_equal(proj.camera_in_map(cam, frame), camera_in_map(cam, frame, theta))


@pytest.mark.parametrize("frame", ["map", "body"])
def test_stacked_detections_are_one_at_a_time_bits(frame):
    """``Projection.detections`` (a step's detections at once) is ``detection`` and ``relative_covariance`` of each."""
    from encircle_agent.relative import Projection

    rng = np.random.default_rng(11)
    for _ in range(200):
        x = rng.normal(size=2) * 50
        a = rng.normal(size=(3, 3)) if frame == "body" else rng.normal(size=(2, 2))
        P = a @ a.T * rng.uniform(1e-4, 1.0)
        theta = float(rng.uniform(-math.pi, math.pi)) if frame == "body" else None
        proj = Projection(x, theta, P)
        dets = []
        for _ in range(int(rng.integers(1, 16))):
            b = rng.normal(size=(2, 2))
            dets.append(_detection(rng.normal(size=2) * 8, b @ b.T * rng.uniform(1e-4, 0.1), frame))
        _assert_stack_is_one_at_a_time(proj, dets)


def test_stacked_detections_refuse_what_one_at_a_time_refuses():
    """A body-frame detection with no heading is refused by the stack as by the single projection; mixed frames are projected one by one."""
    from encircle_agent.relative import Projection

    cam = 0.01 * np.eye(2)
    flat = Projection(np.array([1.0, 2.0]), None, 0.04 * np.eye(2))
    with pytest.raises(ValueError):
        flat.detection(_detection(np.array([1.0, 0.0]), cam, "body"))
    with pytest.raises(ValueError):
        flat.detections([_detection(np.array([1.0, 0.0]), cam, "body")])
    P = 0.04 * np.eye(3)
    turned = Projection(np.array([1.0, 2.0]), 0.3, P)
    dets = [_detection(np.array([1.0, 0.5]), cam, "body"), _detection(np.array([2.0, -1.0]), cam, "map")]
    _assert_stack_is_one_at_a_time(turned, dets)


def _assert_stack_is_one_at_a_time(proj, dets):
    """The stacked projection of ``dets`` gives each detection's bits as its own projection does."""
    zs, cs, rels = proj.detections(dets)
    for det, z, c, r in zip(dets, zs, cs, rels, strict=True):
        z0, c0 = proj.detection(det)
        np.testing.assert_array_equal(z, z0)
        np.testing.assert_array_equal(c, c0)
        np.testing.assert_array_equal(r, proj.relative_covariance(det))
