"""The self-localisation EKF: exact prediction, the Δs Jacobian, accuracy and consistency."""

from __future__ import annotations

import math

import numpy as np
import pytest
from encircle_agent.ekf import (
    command_input,
    linear_motion,
    make_estimator,
    unicycle_jacobian,
    unicycle_motion,
    wrap_angle,
)
from encircle_msgs_py.records import Command, GpsFix
from encircle_msgs_py.scenario import RobotNoise, Scenario, robot_noise
from encircle_msgs_py.scenario.model import NoiseSpec, ParametricPath, RobotSpec, TargetSpec

DT = 0.1
RADIUS = 5.0
SPEED = 1.5


def _scenario(seed: int = 8) -> Scenario:
    return Scenario(
        seed=seed,
        dt_s=DT,
        noise=NoiseSpec(convention="reference"),
        robots=[
            RobotSpec(id=1, dynamics="linear", position_m=(RADIUS, 0.0)),
            RobotSpec(id=2, dynamics="unicycle", position_m=(RADIUS, 0.0), heading_rad=math.pi / 2),
        ],
        target=TargetSpec(path=ParametricPath(kind="circle")),
    )


def _zero_noise(dim: int) -> RobotNoise:
    return RobotNoise(process=np.zeros((dim, dim)), gps=np.eye(2) * 1e-4, camera=np.eye(2) * 1e-4)


def _fix(step: int, position: np.ndarray, cov: np.ndarray) -> GpsFix:
    return GpsFix(robot_id=1, step=step, stamp_s=step * DT, position_m=np.asarray(position, float),
                  covariance_m2=cov)


def _circle_command(dynamics: str, step: int) -> Command:
    if dynamics == "linear":
        phi = SPEED / RADIUS * step * DT
        v = SPEED * np.array([-math.sin(phi), math.cos(phi)])
        return Command(1, step, step * DT, v, 0.0)
    return Command(1, step, step * DT, np.array([SPEED, 0.0]), SPEED / RADIUS)


def _simulate(dynamics: str, steps: int = 500, seed: int = 8, jacobian: str = "exact"):
    """Drive a circle with noisy truth (Q) and GPS (R); return truth and estimate histories."""
    scenario = _scenario(seed)
    robot_id = 1 if dynamics == "linear" else 2
    noise = robot_noise(scenario, robot_id)
    spec = scenario.robot(robot_id)
    rng = np.random.default_rng(seed)
    truth = np.array([*spec.position_m, spec.heading_rad][: 2 if dynamics == "linear" else 3])
    est = make_estimator(dynamics, np.array(spec.position_m), spec.heading_rad, noise,
                         scenario.noise.heading_prior_sigma_rad, jacobian=jacobian)
    truths, states, covs = [], [], []
    for k in range(steps):
        command = _circle_command(dynamics, k)
        u = command_input(dynamics, command, DT)
        w = rng.multivariate_normal(np.zeros(len(truth)), noise.process)
        truth = (linear_motion(truth, u) if dynamics == "linear" else unicycle_motion(truth, u)) + w
        gps = truth[:2] + rng.multivariate_normal(np.zeros(2), noise.gps)
        est.predict(command, DT)
        est.update_gps(_fix(k + 1, gps, noise.gps))
        truths.append(truth.copy())
        states.append(est.state)
        covs.append(est.covariance)
    return np.array(truths), np.array(states), np.array(covs)


def _errors(truths: np.ndarray, states: np.ndarray) -> np.ndarray:
    e = states - truths
    if e.shape[1] == 3:
        e[:, 2] = wrap_angle(e[:, 2])
    return e


def test_linear_prediction_follows_the_commanded_velocity_exactly():
    est = make_estimator("linear", np.array([1.0, 2.0]), None, _zero_noise(2), 1.0)
    truth = np.array([1.0, 2.0])
    for k in range(30):
        command = _circle_command("linear", k)
        truth = truth + command.linear_mps * DT  # the world: x += v·dt
        est.predict(command, DT)
    np.testing.assert_allclose(est.position, truth, atol=1e-12)
    assert est.heading is None
    assert est.covariance.shape == (2, 2)


def test_unicycle_prediction_is_euler_with_the_old_heading():
    est = make_estimator("unicycle", np.array([0.0, 0.0]), 0.3, _zero_noise(3), 1.0)
    x, y, th = 0.0, 0.0, 0.3
    for k in range(40):
        command = Command(1, k, k * DT, np.array([1.2, 0.0]), 0.7)
        x, y = x + 1.2 * DT * math.cos(th), y + 1.2 * DT * math.sin(th)  # the world's order
        th = th + 0.7 * DT
        est.predict(command, DT)
    np.testing.assert_allclose(est.position, [x, y], atol=1e-12)
    assert abs(wrap_angle(est.heading - th)) < 1e-12
    assert -math.pi < est.heading <= math.pi


def test_no_command_means_no_motion_but_growing_covariance():
    noise = RobotNoise(process=np.diag([0.01, 0.02, 0.001]), gps=np.eye(2), camera=np.eye(2))
    est = make_estimator("unicycle", np.array([3.0, -1.0]), -2.0, noise, 0.5)
    est.predict(None, DT)
    np.testing.assert_allclose(est.state, [3.0, -1.0, -2.0])
    np.testing.assert_allclose(est.covariance, np.diag([1.01, 1.02, 0.25 + 0.001]))


def test_exact_gps_fix_keeps_an_exact_estimate():
    est = make_estimator("unicycle", np.array([1.0, 1.0]), 1.0, _zero_noise(3), 1.0)
    command = Command(1, 0, 0.0, np.array([2.0, 0.0]), 0.5)
    truth = unicycle_motion(np.array([1.0, 1.0, 1.0]), command_input("unicycle", command, DT))
    est.predict(command, DT)
    est.update_gps(_fix(1, truth[:2], np.eye(2) * 1e-4))
    np.testing.assert_allclose(est.state, truth, atol=1e-12)


def test_initial_state_is_the_given_pose_with_unit_position_covariance():
    noise = RobotNoise(process=np.eye(3) * 1e-3, gps=np.eye(2), camera=np.eye(2))
    est = make_estimator("unicycle", np.array([4.0, 5.0]), 7.0, noise, 0.2)
    np.testing.assert_allclose(est.position, [4.0, 5.0])
    assert est.heading == pytest.approx(wrap_angle(7.0))
    np.testing.assert_allclose(est.covariance, np.diag([1.0, 1.0, 0.04]))
    np.testing.assert_allclose(est.position_covariance, np.eye(2))
    est.predict(Command(1, 0, 0.0, np.array([1.0, 0.0]), 1.0), DT)
    est.reset(np.array([0.0, 0.0]), 0.5)
    np.testing.assert_allclose(est.state, [0.0, 0.0, 0.5])
    np.testing.assert_allclose(est.covariance, np.diag([1.0, 1.0, 0.04]))
    assert est.is_finite()


@pytest.mark.parametrize("theta", [0.0, 0.4, 2.5, -1.9])
def test_unicycle_jacobian_matches_finite_differences_including_ds(theta):
    s = np.array([1.0, -2.0, theta])
    u = np.array([0.37, 0.05])
    J = unicycle_jacobian(s, u)
    h = 1e-6
    numeric = np.column_stack([
        (unicycle_motion(s + h * e, u) - unicycle_motion(s - h * e, u)) / (2 * h) for e in np.eye(3)
    ])
    np.testing.assert_allclose(J, numeric, atol=1e-8)
    assert J[0, 2] == pytest.approx(-0.37 * math.sin(theta))
    assert J[1, 2] == pytest.approx(0.37 * math.cos(theta))
    paper = unicycle_jacobian(s, u, "paper")  # eq. 8: unit entries
    assert paper[0, 2] == pytest.approx(-math.sin(theta))
    assert paper[1, 2] == pytest.approx(math.cos(theta))


@pytest.mark.parametrize("dynamics", ["linear", "unicycle"])
def test_position_error_stays_within_0_6_m_on_a_circle(dynamics):
    truths, states, _ = _simulate(dynamics)
    e = _errors(truths, states)
    assert np.abs(e[1:, :2]).max() < 0.6  # docs/original_implementation.md §12.1, one Fig. 4-like run


@pytest.mark.parametrize("dynamics", ["linear", "unicycle"])
def test_position_error_exceeds_0_6_m_in_under_1_percent_of_steps_over_seeds(dynamics):
    # The bound is statistical: the reference GPS σ per axis reaches 0.6 m for some seeds.
    for seed in range(6):
        truths, states, _ = _simulate(dynamics, seed=seed)
        e = _errors(truths, states)
        assert (np.abs(e[10:, :2]) > 0.6).any(axis=1).mean() < 0.01


def test_unicycle_heading_stays_bounded_without_a_magnetometer():
    truths, states, covs = _simulate("unicycle")
    e = _errors(truths, states)
    assert np.abs(e[20:, 2]).max() < 0.5
    assert np.all(np.sqrt(covs[20:, 2, 2]) < 0.5)  # heading observed through the motion


@pytest.mark.parametrize("dynamics", ["linear", "unicycle"])
def test_filter_is_consistent_by_nees(dynamics):
    truths, states, covs = _simulate(dynamics)
    e = _errors(truths, states)
    nees = np.einsum("ki,kij,kj->k", e, np.linalg.inv(covs), e)[20:]
    dim = e.shape[1]
    assert 0.5 * dim < nees.mean() < 2.0 * dim


def test_standing_still_keeps_the_heading_with_the_exact_jacobian_only():
    scenario = _scenario()
    noise = robot_noise(scenario, 2)
    rng = np.random.default_rng(3)
    exact = make_estimator("unicycle", np.array([5.0, 0.0]), 1.0, noise, 1.0)
    paper = make_estimator("unicycle", np.array([5.0, 0.0]), 1.0, noise, 1.0, jacobian="paper")
    paper_headings = []
    for k in range(100):
        fix = _fix(k + 1, np.array([5.0, 0.0]) + rng.multivariate_normal(np.zeros(2), noise.gps),
                   noise.gps)
        for est in (exact, paper):
            est.predict(Command(2, k, k * DT, np.zeros(2), 0.0), DT)
            est.update_gps(fix)
        paper_headings.append(paper.heading)
        assert exact.heading == 1.0
        assert exact.covariance[:2, 2] == pytest.approx([0.0, 0.0], abs=0.0)
    assert np.max(np.abs(np.array(paper_headings) - 1.0)) > 0.05  # eq. 8's spurious coupling


class _FilterpyReference:
    """The EKF as filterpy runs it (the reference the plain-numpy filter must reproduce)."""

    def __init__(self, dynamics: str, position: np.ndarray, heading: float | None, noise: RobotNoise,
                 heading_sigma: float) -> None:
        from filterpy.kalman import ExtendedKalmanFilter

        self.unicycle = dynamics == "unicycle"
        dim = 3 if self.unicycle else 2
        self.dynamics = dynamics
        self.ekf = ExtendedKalmanFilter(dim_x=dim, dim_z=2)
        motion = unicycle_motion if self.unicycle else linear_motion

        def predict_x(u=0):
            self.ekf.x = motion(self.ekf.x[:, 0], u).reshape(-1, 1)

        self.ekf.predict_x = predict_x
        self.ekf.Q = np.asarray(noise.process, float).copy()
        x = np.zeros(dim)
        x[:2] = position
        P = np.eye(dim)
        if self.unicycle:
            x[2] = wrap_angle(heading)
            P[2, 2] = heading_sigma**2
        self.ekf.x, self.ekf.P = x.reshape(-1, 1), P
        self.H = np.eye(2, dim)

    def predict(self, command: Command, disturbance: np.ndarray | None) -> None:
        u = command_input(self.dynamics, command, DT)
        self.ekf.F = unicycle_jacobian(self.ekf.x[:, 0], u) if self.unicycle else np.eye(2)
        self.ekf.predict(u)
        if disturbance is not None:
            self.ekf.x = self.ekf.x + disturbance.reshape(-1, 1)
            if self.unicycle:
                self.ekf.x[2, 0] = wrap_angle(self.ekf.x[2, 0])
        self.ekf.P = 0.5 * (self.ekf.P + self.ekf.P.T)

    def update(self, fix: GpsFix) -> None:
        H = self.H
        self.ekf.update(fix.position_m.reshape(2, 1), HJacobian=lambda _x: H, Hx=lambda x: H @ x,
                        R=fix.covariance_m2)
        if self.unicycle:
            self.ekf.x[2, 0] = wrap_angle(self.ekf.x[2, 0])
        self.ekf.P = 0.5 * (self.ekf.P + self.ekf.P.T)


def _random_spd(rng: np.random.Generator, dim: int, scale: float) -> np.ndarray:
    a = rng.normal(scale=scale, size=(dim, dim))
    return a @ a.T + 1e-6 * np.eye(dim)


@pytest.mark.parametrize("dynamics", ["linear", "unicycle"])
@pytest.mark.parametrize("seed", range(5))
def test_the_numpy_filter_reproduces_filterpys_ekf_on_random_sequences(dynamics, seed):
    rng = np.random.default_rng(seed)
    dim = 3 if dynamics == "unicycle" else 2
    noise = RobotNoise(process=_random_spd(rng, dim, 0.2), gps=_random_spd(rng, 2, 1.0),
                       camera=np.eye(2))
    position, heading = rng.uniform(-40.0, 40.0, 2), float(rng.uniform(-math.pi, math.pi))
    ours = make_estimator(dynamics, position, heading, noise, 0.7)
    ref = _FilterpyReference(dynamics, position, heading, noise, 0.7)
    for step in range(200):
        linear = rng.normal(scale=5.0, size=2)
        command = Command(1, step, step * DT, linear if dynamics == "linear" else np.array([linear[0], 0.0]),
                          float(rng.normal(scale=1.0)))
        disturbance = rng.multivariate_normal(np.zeros(dim), noise.process) if step % 3 == 0 else None
        ours.predict(command, DT, disturbance)
        ref.predict(command, disturbance)
        if step % 4 != 1:  # some steps without a fix
            fix = GpsFix(1, step, step * DT, rng.normal(ours.position, 2.0), _random_spd(rng, 2, 1.5))
            ours.update_gps(fix)
            ref.update(fix)
        np.testing.assert_allclose(ours.state, ref.ekf.x[:, 0], rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(ours.covariance, ref.ekf.P, rtol=0.0, atol=1e-12)
