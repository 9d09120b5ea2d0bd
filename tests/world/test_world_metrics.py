"""World core: the paper's metrics (eq. 23) on hand-computed configurations, and metrics.json."""

import json
import math

import numpy as np
import pytest
from encircle_msgs_py.scenario.model import MetricsSpec, RobotSpec, Scenario, TargetSpec, WaypointPath
from encircle_world.collisions import clearances
from encircle_world.metrics import MetricsRecorder, spacing_errors

R = 3.0


def _scenario(n=4, **metrics) -> Scenario:
    return Scenario(name="metrics-test", seed=42,
                    target=TargetSpec(path=WaypointPath(waypoints_m=[(0, 0), (20, 0)])),
                    robots=[RobotSpec(id=i, position_m=(float(i), 10.0)) for i in range(1, n + 1)],
                    metrics=MetricsSpec(**metrics))


def _on_circle(center, angles, radii=None):
    radii = np.full(len(angles), R) if radii is None else np.asarray(radii, float)
    c = np.asarray(center, float)
    return {i + 1: c + radii[i] * np.array([math.cos(a), math.sin(a)]) for i, a in enumerate(angles)}


def test_equal_angles_on_the_circle_give_zero_errors():
    rec = MetricsRecorder(_scenario(4))
    for k in range(5):
        center = np.array([1.0 + k, 2.0])
        rec.record(k, 0.1 * (k + 1), _on_circle(center, [0.3 + j * math.pi / 2 for j in range(4)]), center,
                   [1, 2, 3, 4], None)
    s = rec.summary()
    for r in s["robots"].values():
        assert r["mu_distance"] == pytest.approx(0.0, abs=1e-12)
        assert r["sigma_distance"] == pytest.approx(0.0, abs=1e-12)
        assert r["mu_angle"] == pytest.approx(0.0, abs=1e-12)
        assert r["sigma_angle"] == pytest.approx(0.0, abs=1e-12)
        assert r["steps_on_circle"] == 5 and r["steps_in_range"] == 5
    assert s["time_to_encircle_s"] == pytest.approx(0.1)
    assert s["steps"] == 5


def test_known_gaps_give_the_counter_clockwise_error():
    # Angles 0, π/4, π/2: ccw gaps succ (π/4, π/4, 3π/2) and pred (3π/2, π/4, π/4).
    pos = np.array(list(_on_circle((0, 0), [0.0, math.pi / 4, math.pi / 2]).values()))
    on, err = spacing_errors(pos, np.zeros(2), R, R / 2)
    assert on.all()
    np.testing.assert_allclose(err, [-5 * math.pi / 4, 0.0, 5 * math.pi / 4], atol=1e-12)
    # Order of the input does not matter, only the angles.
    on, err = spacing_errors(pos[[2, 0, 1]], np.zeros(2), R, R / 2)
    np.testing.assert_allclose(err, [5 * math.pi / 4, -5 * math.pi / 4, 0.0], atol=1e-12)


def test_two_robots_on_the_circle_are_scored_with_ccw_gaps():
    pos = np.array(list(_on_circle((0, 0), [0.0, math.pi / 2]).values()))
    _, err = spacing_errors(pos, np.zeros(2), R, R / 2)
    np.testing.assert_allclose(err, [-math.pi, math.pi])
    pos = np.array(list(_on_circle((0, 0), [0.2, 0.2 + math.pi]).values()))
    _, err = spacing_errors(pos, np.zeros(2), R, R / 2)
    np.testing.assert_allclose(err, [0.0, 0.0], atol=1e-12)


def test_robots_off_the_circle_get_no_angle_error():
    pos = np.array(list(_on_circle((0, 0), [0.0, 1.0, 2.0], radii=[3.0, 5.0, 2.0]).values()))
    on, err = spacing_errors(pos, np.zeros(2), R, R / 2)
    np.testing.assert_array_equal(on, [True, False, True])
    assert math.isnan(err[1])
    np.testing.assert_allclose(err[[0, 2]], [2.0 - (2 * math.pi - 2.0), (2 * math.pi - 2.0) - 2.0])
    on, err = spacing_errors(pos[:2], np.zeros(2), R, R / 2)  # |S| = 1: nobody is scored
    assert np.isnan(err).all()


def test_band_edges_are_inclusive():
    pos = np.array([[1.5, 0.0], [-4.5, 0.0], [0.0, 4.51]])
    on, _ = spacing_errors(pos, np.zeros(2), R, 1.5)
    np.testing.assert_array_equal(on, [True, True, False])


def test_distance_filter_in_range_or_all():
    # Robot 1 at distances 4, 20, 5 from the target (R_c = 12): errors 1, 17, 2.
    dists = [4.0, 20.0, 5.0]
    summaries = {}
    for flt in ("in_range", "all"):
        rec = MetricsRecorder(_scenario(1, distance_filter=flt))
        for k, d in enumerate(dists):
            rec.record(k, 0.1 * (k + 1), {1: np.array([d, 0.0])}, np.zeros(2), [1], None)
        summaries[flt] = rec.summary()["robots"]["1"]
    assert summaries["in_range"]["mu_distance"] == pytest.approx(1.5)
    assert summaries["in_range"]["sigma_distance"] == pytest.approx(np.std([1.0, 2.0], ddof=1))
    assert summaries["all"]["mu_distance"] == pytest.approx(20.0 / 3.0)
    assert summaries["all"]["sigma_distance"] == pytest.approx(np.std([1.0, 17.0, 2.0], ddof=1))
    assert summaries["in_range"]["steps_in_range"] == 2
    assert math.isnan(summaries["all"]["mu_angle"])  # a lone robot has no spacing error


def test_one_step_offset_pairs_with_the_previous_target():
    targets = [np.array([1.0, 0.0]), np.array([2.0, 0.0])]
    robot = {1: np.array([4.0, 0.0])}
    out = {}
    for pairing in ("same_time", "one_step_offset"):
        rec = MetricsRecorder(_scenario(1, pairing=pairing, distance_filter="all"), initial_target_m=np.zeros(2))
        for k, t in enumerate(targets):
            rec.record(k, 0.1 * (k + 1), robot, t, [1], None)
        out[pairing] = rec.summary()
    assert out["same_time"]["robots"]["1"]["mu_distance"] == pytest.approx((0.0 + -1.0) / 2)
    assert out["one_step_offset"]["robots"]["1"]["mu_distance"] == pytest.approx((1.0 + 0.0) / 2)
    assert out["one_step_offset"]["pairing"] == "one_step_offset"


def test_time_to_encircle_needs_the_band_and_even_spacing():
    rec = MetricsRecorder(_scenario(3, encircle_spacing_threshold_rad=0.2))
    center = np.zeros(2)
    frames = [
        _on_circle(center, [0.0, 2.0, 4.0], radii=[3.0, 3.0, 6.0]),  # robot 3 off the band
        _on_circle(center, [0.0, 1.0, 4.0]),  # uneven: errors up to ~2 rad
        _on_circle(center, [0.0, 2.1, 4.2]),  # max |err| = 0.1 + ... below 0.2
        _on_circle(center, [0.0, 2.0, 4.0]),
    ]
    _, err = spacing_errors(np.array(list(frames[2].values())), center, R, R / 2)
    assert np.max(np.abs(err)) < 0.2
    for k, f in enumerate(frames):
        rec.record(k, 0.5 * (k + 1), f, center, [1, 2, 3], None)
    assert rec.summary()["time_to_encircle_s"] == pytest.approx(1.5)


def test_failed_robots_are_excluded_from_the_encircle_test_and_scoring():
    rec = MetricsRecorder(_scenario(3))
    center = np.zeros(2)
    frame = _on_circle(center, [0.0, math.pi], radii=[3.0, 3.0])
    frame[3] = np.array([40.0, 40.0])
    rec.mark_failed(3, 0)
    rec.record(0, 0.1, frame, center, [1, 2], None)
    s = rec.summary()
    assert s["time_to_encircle_s"] == pytest.approx(0.1)
    assert s["failed_robots"] == [{"robot_id": 3, "step": 0}]
    assert s["robots"]["3"]["steps_in_range"] == 0 and math.isnan(s["robots"]["3"]["mu_distance"])


def test_a_failed_robot_on_the_circle_does_not_count_in_the_live_robots_spacing():
    # Three live robots at 2π/3 apart, the failed fourth one sits on the circle between two of them:
    # the spacing is judged for N − 1 = 3 robots, so every error is zero and the team is encircled.
    rec = MetricsRecorder(_scenario(4))
    center = np.zeros(2)
    frame = _on_circle(center, [0.0, 2 * math.pi / 3, 4 * math.pi / 3, math.pi / 3], radii=[3.0] * 4)
    rec.mark_failed(4, 0)
    rec.record(0, 0.1, frame, center, [1, 2, 3], None)
    rec.record(1, 0.2, frame, center, [1, 2, 3], None)
    s = rec.summary()
    assert s["time_to_encircle_s"] == pytest.approx(0.1)
    for i in ("1", "2", "3"):
        assert s["robots"][i]["mu_angle"] == pytest.approx(0.0, abs=1e-12)
    assert s["robots"]["4"]["steps_on_circle"] == 0
    assert s["live_at_end"] == [1, 2, 3]


def test_a_rejoined_robot_is_scored_again_and_listed():
    rec = MetricsRecorder(_scenario(3))
    center = np.zeros(2)
    frame = _on_circle(center, [0.0, 2 * math.pi / 3, 4 * math.pi / 3], radii=[3.0] * 3)
    rec.mark_failed(3, 0)
    rec.record(0, 0.1, frame, center, [1, 2], None)
    rec.mark_rejoined(3, 1)
    rec.record(1, 0.2, frame, center, [1, 2, 3], None)
    s = rec.summary()
    assert s["rejoined_robots"] == [{"robot_id": 3, "step": 1}] and s["live_at_end"] == [1, 2, 3]
    assert s["robots"]["3"]["steps_on_circle"] == 1


def test_metrics_json_has_the_schema_and_null_for_nan(tmp_path):
    rec = MetricsRecorder(_scenario(2))
    c = clearances(np.array([[0, 0], [0.5, 0]]), np.array([0.3, 0.3]), np.array([10, 0]), np.zeros((0, 2)), [],
                   robot_ids=[1, 2])
    rec.record(0, 0.1, {1: np.array([0.0, 0.0]), 2: np.array([0.5, 0.0])}, np.array([10.0, 0.0]), [1, 2], c)
    rec.record(1, 0.2, {1: np.array([0.0, 0.0]), 2: np.array([0.5, 0.0])}, np.array([10.0, 0.0]), [1, 2], c)
    path = tmp_path / "metrics.json"
    rec.write_json(path)
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    data = json.loads(text)
    assert set(data) == {
        "schema_version", "scenario", "seed", "steps", "duration_s", "noise_convention", "process_noise_on", "pairing",
        "distance_filter", "collisions", "collision_events", "min_clearance_m", "min_robot_clearance_m",
        "min_obstacle_clearance_m", "time_to_encircle_s", "failed_robots", "rejoined_robots", "live_at_end",
        "design_envelope", "robots",
    }
    assert data["schema_version"] == 1 and data["scenario"] == "metrics-test" and data["seed"] == 42
    assert data["steps"] == 2 and data["duration_s"] == pytest.approx(0.2)
    assert data["collisions"] == 1 and len(data["collision_events"]) == 1  # persisting contact counted once
    assert data["min_obstacle_clearance_m"] is None  # no obstacles: +inf → null
    assert data["time_to_encircle_s"] is None
    assert set(data["robots"]) == {"1", "2"}
    r1 = data["robots"]["1"]
    assert set(r1) == {"dynamics", "mu_distance", "sigma_distance", "mu_angle", "sigma_angle",
                       "steps_in_range", "steps_on_circle", "turn_rate_saturation_share", "turn_sign_changes_per_s",
                       "mode_switches_per_10s"}
    assert r1["dynamics"] == "linear"
    assert r1["mu_angle"] is None and r1["sigma_angle"] is None
    assert r1["mu_distance"] == pytest.approx(7.0) and r1["sigma_distance"] == pytest.approx(0.0)
    assert text == json.dumps(data, sort_keys=True, indent=2) + "\n"


def test_smoothness_counts_saturated_turns_sign_changes_and_keep_reach_switches():
    from encircle_world.smoothness import SmoothnessRecorder

    rec = SmoothnessRecorder({1: "unicycle", 2: "linear"}, {1: 1.0, 2: 1.0}, 0.1)
    for w in (1.0, -1.0, 0.5, 0.0, -0.5, -0.2, 1.0, 0.001, 1.0, -0.3):  # 4 at the limit; sign flips: 5
        rec.record_turn(1, w)
        rec.record_turn(2, 0.0)
    for mode in ("reach", "keep", "keep", "search", "reach", "reach", "keep"):  # keep/reach switches: 3
        rec.record_mode(1, mode)
    out = rec.summary(duration_s=5.0)
    assert out["1"]["turn_rate_saturation_share"] == pytest.approx(0.4)
    assert out["1"]["turn_sign_changes_per_s"] == pytest.approx(5 / 1.0)
    assert out["1"]["mode_switches_per_10s"] == pytest.approx(6.0)
    assert out["2"]["turn_rate_saturation_share"] is None and out["2"]["turn_sign_changes_per_s"] is None
    assert out["2"]["mode_switches_per_10s"] == 0.0
