"""The generated scenes, the benchmark's scoreboard, and the loss metrics (issue 14, items 5 and 3)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import shapely
from encircle_lab.scene_generator import (
    PASS_OFFSET_M,
    TEAM_SIZE,
    generate_scene,
    scene_data,
    scene_features,
    visit_holds,
)
from encircle_msgs_py.scenario.loader import load_scenario_text, resolved_yaml
from encircle_msgs_py.scenario.model import TARGET_SPEED_MPS
from encircle_world.metrics import add_loss_metrics, encircled_share, loss_metrics
from shapely.geometry import LineString, Point, Polygon

SEEDS = range(12)


def test_the_same_seed_gives_the_same_scene_and_another_seed_another():
    assert resolved_yaml(generate_scene(3)) == resolved_yaml(generate_scene(3))
    assert scene_data(3)[0] == scene_data(3)[0]
    assert scene_data(3)[0]["extended_obstacles"] != scene_data(4)[0]["extended_obstacles"]
    ref, pap = scene_data(5, "reference")[0], scene_data(5, "paper")[0]
    assert ref["noise"] == {"convention": "reference"} and pap["noise"] == {"convention": "paper"}
    assert {k: v for k, v in ref.items() if k != "noise"} == {k: v for k, v in pap.items() if k != "noise"}


@pytest.mark.parametrize("seed", SEEDS)
def test_every_scene_is_valid_feasible_and_its_path_does_what_it_says(seed):
    sc = generate_scene(seed, "paper")
    assert load_scenario_text(resolved_yaml(sc)) == sc  # passes the loader's validation as a file
    f = scene_features(seed)
    polys = {o.id: Polygon(o.polygon_m) for o in sc.extended_obstacles}
    walls = shapely.union_all(list(polys.values()))
    assert TEAM_SIZE[0] <= len(sc.robots) <= TEAM_SIZE[1]
    for r in sc.robots:
        assert walls.distance(Point(r.position_m)) >= r.radius_m + 1.0
        assert TARGET_SPEED_MPS * 1.3 - 1e-6 <= r.max_speed_mps <= 2.5 * sc.target.speed_mps + 1e-6
    xy = np.array([r.position_m for r in sc.robots])
    delta = np.array([r.radius_m for r in sc.robots])
    gap = np.linalg.norm(xy[:, None] - xy[None, :], axis=-1) - delta[:, None] - delta[None, :]
    assert gap[np.triu_indices(len(xy), 1)].min() > 0.0
    assert sc.target.speed_mps <= sc.design.assumed_target_max_speed_mps
    assert all(0.0 < p.speed_mps <= sc.design.assumed_obstacle_max_speed_mps and p.motion != "static"
               for p in sc.punctual_obstacles) and sc.punctual_obstacles
    assert {v.kind for v in f.visits} == {"through", "close", "behind"}
    waypoints = np.array(sc.target.path.waypoints_m)
    path = LineString(waypoints)
    for v in f.visits:
        poly = polys[v.obstacle_id]
        assert visit_holds(v, waypoints, poly), (seed, v)
        stretch = LineString(waypoints[v.first_waypoint: v.last_waypoint + 1])
        if v.kind == "through":
            assert stretch.intersection(poly).length > 0.0
        else:
            assert stretch.intersection(poly).length == 0.0 and stretch.distance(poly) <= PASS_OFFSET_M[1] + 0.1
    assert path.length > 0.0 and sc.end.kind == "duration"
    assert sc.end.duration_s > path.length / sc.target.speed_mps  # the target then holds its end point


def test_a_behind_check_fails_for_a_path_in_plain_sight():
    from encircle_lab.scene_generator import Visit

    box = Polygon([(0, 0), (4, 0), (4, 4), (0, 4)])
    waypoints = np.array([[-10.0, -2.0], [-5.0, -2.0], [10.0, -2.0]])  # 2 m below the box, seen from (−10, −2)
    seen = Visit("behind", 1, (-10.0, -2.0), 2.0, 1, 2)
    assert not visit_holds(seen, waypoints, box)
    hidden = Visit("behind", 1, (2.0, -10.0), 2.0, 1, 3)
    around = np.array([[2.0, -10.0], [-2.0, -1.0], [-2.0, 6.0], [2.0, 6.0]])  # round the far side from (2, −10)
    assert visit_holds(hidden, around, box)


def test_loss_events_and_reacquisition_come_from_the_robots_own_modes():
    modes = [["search", "reach"], ["reach", "reach"], ["keep", "search"], ["search", "search"],
             ["search", "search"], ["keep", "search"], ["failed", "search"], ["search", "search"]]
    out = loss_metrics(modes, (1, 2), 0.1)
    # robot 1: the first step's search is before it acquired; one loss at step 3 found at step 5; one at step 7 open
    assert [e["t_s"] for e in out[1]["loss_events"]] == pytest.approx([0.3, 0.7])
    assert out[1]["reacquire_s"][0] == pytest.approx(0.2) and out[1]["reacquire_s"][1] is None
    assert out[1]["lost_share"] == pytest.approx(3 / 6)  # steps 1..7 live, the failed one left out
    # robot 2: lost from step 2 to the end, never found again
    assert out[2]["reacquire_s"] == [None] and out[2]["lost_share"] == pytest.approx(6 / 8)
    never = loss_metrics([["search"], ["search"]], (7,), 0.1)[7]
    assert never["loss_events"] == [] and math.isnan(never["lost_share"])
    merged = add_loss_metrics({"robots": {"1": {"mu_distance": 0.1}, "2": {}}}, modes, (1, 2), 0.1)
    assert merged["robots"]["1"]["mu_distance"] == 0.1 and merged["robots"]["2"]["reacquire_s"] == [None]


def test_the_encircled_share_counts_from_the_first_encirclement():
    target = np.zeros((4, 2))
    on = np.array([[3.0, 0.0], [-3.0, 0.0]])
    off = np.array([[3.0, 0.0], [9.0, 0.0]])
    positions = np.array([off, on, off, on])
    live = np.ones((4, 2), dtype=bool)
    assert encircled_share(positions, target, live, 3.0, 1.5, 0.35) == pytest.approx(2 / 3)
    assert math.isnan(encircled_share(np.array([off, off]), target[:2], live[:2], 3.0, 1.5, 0.35))


def test_a_tiny_benchmark_writes_the_scoreboard_with_every_column(tmp_path):
    from encircle_lab.scene_benchmark import CHATTER_KEYS, SCOREBOARD

    from encircle_lab import cli

    assert cli.main(["experiment", "benchmark", "--seeds", "2", "--tiny", "--jobs", "1", "--out", str(tmp_path),
                     "--quiet"]) == 0
    data = json.loads((tmp_path / "benchmark" / "benchmark.json").read_text())
    assert set(data["scoreboard"]) == {"reference", "paper"}
    for board in data["scoreboard"].values():
        assert board["runs"] == 2 and {k for k, _, _ in SCOREBOARD} <= set(board)
    text = (tmp_path / "benchmark" / "benchmark.md").read_text()
    for key, label, _ in SCOREBOARD:
        if key not in CHATTER_KEYS:
            assert f"| {label} |" in text
    assert len(data["runs"]) == 4 and all(r["steps"] == 10 for r in data["runs"])
    robot = next(iter(data["runs"][0]["robots_metrics"].values()))
    assert "lost_share" in robot and "reacquire_s" in robot


def test_a_loss_the_run_ended_too_soon_after_is_left_out_of_the_reacquisition_share():
    from encircle_lab.scene_benchmark import scoreboard

    def run(events, duration_s=60.0):
        robot = {"dynamics": "linear", "reacquire_s": [e[1] for e in events],
                 "loss_events": [{"t_s": t, "reacquire_s": r} for t, r in events]}
        return {"collisions": 0, "classes": {c: {"min_m": 1.0} for c in ("robot_robot", "robot_obstacle",
                                                                          "robot_target")},
                "time_to_encircle_s": None, "encircled_share": None, "end_within_2r": False,
                "duration_s": duration_s, "robots_metrics": {"1": robot}}

    # found in 2 s; open for 30 s at the end (a failure); open for 5 s at the end (undecided)
    board = scoreboard([run([(10.0, 2.0), (30.0, None), (55.0, None)])])
    assert board["loss_events"] == 3 and board["never_reacquired"] == 2 and board["undecided_losses"] == 1
    assert board["reacquired_15s"] == pytest.approx(1 / 2)
    older = run([(10.0, 2.0), (55.0, None)])
    del older["duration_s"]  # a record from before onsets were kept: every open loss counts against
    assert scoreboard([older])["reacquired_15s"] == pytest.approx(1 / 2)
    assert scoreboard([run([(55.0, None)])])["reacquired_15s"] is None  # nothing decided
