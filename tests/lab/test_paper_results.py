"""Whole-system runs through the harness that reproduce the paper's claims (issue §8).

Every run is a shipped scenario with a fixed seed under the scenario's own noise convention
(``reference`` for the tables, as the paper's figures were made with it). The runs are
shared by the tests of this module and spread over the machine's cores.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest
from encircle_msgs_py.scenario import available_scenarios, load_scenario

pytestmark = pytest.mark.slow

COLLISION_SEEDS = range(5)
TABLE2_SEEDS = range(6)
# A scenario with more than LARGE_TEAM robots (crowded, sweep_n: 15) costs 10-20 times a
# 5-robot one (about 60 s a run here): three seeds each keep the suite within CI's time;
# `experiment safety` runs all of them over 20 seeds.
LARGE_TEAM = 5
LARGE_TEAM_SEEDS = range(3)


# table3_script is table3_mixed with R3 a unicycle (the original script's team): two seeds keep
# the suite's time while every shipped scenario still runs.
VARIANT_SEEDS = {"table3_script": range(2)}


def _seeds(name: str) -> range:
    if name in VARIANT_SEEDS:
        return VARIANT_SEEDS[name]
    return LARGE_TEAM_SEEDS if len(load_scenario(name).robot_ids) > LARGE_TEAM else COLLISION_SEEDS


def _run(args: tuple[str, int]) -> dict:
    from encircle_lab.harness import run_harness

    name, seed = args
    scenario = load_scenario(name, seed=seed)
    result = run_harness(scenario, keep_reports=name == "table3_mixed")
    out = {"metrics": result.metrics, "min_clearance": float(np.nanmin(result.min_clearance_m))}
    if name == "table3_mixed":
        out["axis_error"] = np.abs(result.estimates_m - result.positions_m[:-1])  # (T, N, 2)
        heading_err = {}
        for k, rid in enumerate(result.robot_ids):
            if scenario.robot(rid).dynamics == "unicycle":
                est = np.array([reports[rid].estimate.heading_rad for reports in result.reports])
                heading_err[rid] = np.abs(np.angle(np.exp(1j * (est - result.headings_rad[:-1, k]))))
        out["heading_error"] = heading_err
    return out


@pytest.fixture(scope="module")
def runs() -> dict[tuple[str, int], dict]:
    jobs = [(name, seed) for name in available_scenarios() for seed in _seeds(name)]
    jobs += [("table2_linear", s) for s in TABLE2_SEEDS if s not in COLLISION_SEEDS]
    with ProcessPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1))) as pool:
        return dict(zip(jobs, pool.map(_run, jobs), strict=True))


def test_every_shipped_scenario_runs_its_seeds_without_a_collision(runs):
    for (name, seed), run in runs.items():
        m = run["metrics"]
        assert m["collisions"] == 0, f"{name} seed {seed}: {m['collision_events']}"
        assert run["min_clearance"] > 0.0, f"{name} seed {seed}"


def test_table2_linear_robots_stay_on_the_circle_at_equal_angles(runs):
    # Paper Table II: |μ_distance| ≲ 0.1 m and |μ_angle| ≲ 0.03 rad for an all-linear team. Our
    # per-robot means over six seeds must stay within 0.15 m and 0.05 rad (issue §8).
    per_robot: dict[str, list[tuple[float, float]]] = {}
    for seed in TABLE2_SEEDS:
        for rid, r in runs[("table2_linear", seed)]["metrics"]["robots"].items():
            assert r["dynamics"] == "linear"
            per_robot.setdefault(rid, []).append((r["mu_distance"], r["mu_angle"]))
    for rid, values in per_robot.items():
        mu_d, mu_a = np.mean(values, axis=0)
        assert abs(mu_d) <= 0.15, f"R{rid} μ_distance {mu_d:+.3f} m"
        assert abs(mu_a) <= 0.05, f"R{rid} μ_angle {mu_a:+.3f} rad"


def test_ekf_position_error_stays_within_the_papers_band(runs):
    # Paper Fig. 4: x and y errors within about ±0.6 m. With the reference's random GPS
    # covariances some robots draw a per-axis σ up to 0.7 m (the paper's ±0.6 m is one robot of
    # one run), so the band is a share, not a bound. The shares of single runs depend on the
    # exact trajectory, which another machine's rounding changes (a unicycle's share on how much
    # it turns): seeds 0–7 measured on two machines gave 99.4–100 % of a run's robot-steps,
    # 97.1–100 % of a robot's and a worst axis error of 0.93 m. The thresholds keep room for that.
    shares, worst = [], 0.0
    for seed in COLLISION_SEEDS:
        err = runs[("table3_mixed", seed)]["axis_error"][1:]
        inside = (err <= 0.6).all(axis=2)
        shares.append(inside.mean())
        assert inside.mean() >= 0.99, f"seed {seed}: share of robot-steps within ±0.6 m {inside.mean()}"
        assert (inside.mean(axis=0) >= 0.95).all(), f"seed {seed}: per robot {inside.mean(axis=0)}"
        worst = max(worst, float(err.max()))
    assert np.mean(shares) >= 0.995, f"share of robot-steps within ±0.6 m over the seeds {np.mean(shares)}"
    assert worst < 1.2, f"worst axis error {worst:.2f} m (twice the band)"


def test_unicycle_heading_stays_bounded_without_a_magnetometer(runs):
    # Paper §IV-B and Fig. 4: θ is observable only through the x/y–θ correlation of eq. 9.
    for seed in COLLISION_SEEDS:
        for rid, err in runs[("table3_mixed", seed)]["heading_error"].items():
            assert err[20:].max() < 0.5, f"seed {seed} R{rid}: heading error {err[20:].max():.2f} rad"
