"""The benchmark of generated scenes, ``encircle experiment benchmark --seeds K``: a scoreboard per noise convention.

Scene s (s = 0..K−1) is ``scene_generator.generate_scene(s, convention)``, run once in the
harness under each noise convention. Each run's record (``run_scene``) holds what the
scoreboard needs and what the safety experiment reads (``safety.py`` takes the first scenes'
runs from here: the same task and the same records, so both experiments together cost the
benchmark's runs once). Written to ``<out>/benchmark/``: ``runs/`` (one record per run,
``run_records.py``), ``benchmark.json`` (configuration, every run, the scoreboard, provenance)
and ``benchmark.md`` (the scoreboard). Columns: docs/benchmark.md.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
from encircle_msgs_py.scenario.loader import load_scenario_text, resolved_yaml
from encircle_world.metrics import REACQUIRE_GOAL_S, encircled_share, json_ready

from .clearance import CLASSES, ClearanceProbe, class_summary
from .harness import run_harness
from .provenance import provenance_lines
from .run_records import RunSpec
from .scene_generator import CONVENTIONS, generate_scene, scene_features
from .study import Study

NAME = "benchmark"
SCENARIO = "generated"  # the scenario name the safety experiment groups these runs under
DEFAULT_SEEDS = 10
TINY_OVERRIDES = {"end": {"kind": "duration", "duration_s": 1.0}, "consensus": {"rounds": 3, "warmup_rounds": 0}}
CHATTER_KEYS = ("turn_rate_saturation_share", "turn_sign_changes_per_s", "mode_switches_per_10s")
END_WITHIN_RADII = 2.0


def _mean(values) -> float | None:
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    return float(np.mean(v)) if v else None


def run_scene(task: tuple[int, str, str, bool]) -> dict:
    """Run one generated scene (its resolved YAML) in the harness and return its record."""
    seed, convention, text, tiny = task
    scenario = load_scenario_text(text, source=f"generated scene {seed}")
    probe = ClearanceProbe()
    t0 = time.perf_counter()
    result = run_harness(scenario, observer=probe)
    wall = time.perf_counter() - t0
    m = result.metrics
    live = np.array([[mode != "failed" for mode in row] for row in result.modes], dtype=bool).reshape(
        -1, len(result.robot_ids))
    radius, tol = scenario.formation.radius_m, scenario.formation.tolerance
    share = encircled_share(result.positions_m[1:], result.target_m[1:], live, radius, tol,
                            scenario.metrics.encircle_spacing_threshold_rad)
    final = np.linalg.norm(result.positions_m[-1] - result.target_m[-1], axis=1)
    final_live = live[-1] if len(live) else np.ones(len(result.robot_ids), dtype=bool)
    robots = m["robots"]
    f = scene_features(seed)
    return {
        "scenario": SCENARIO, "convention": convention, "seed": seed, "robots": len(scenario.robot_ids),
        "unicycles": f.unicycles, "layout": f.layout, "visits": [v.kind for v in f.visits],
        "steps": int(m["steps"]), "wall_s": wall, "tiny": tiny,
        "collisions": int(m["collisions"]), "collision_events": m["collision_events"],
        "min_clearance_m": m["min_clearance_m"],
        "classes": {c: class_summary(np.array(probe.series[c])) for c in CLASSES},
        "process_noise_on": scenario.noise.process_noise_on,
        "coverage_convention": scenario.cell.coverage_convention,
        "detection_bound": scenario.cell.detection_bound,
        "time_to_encircle_s": m["time_to_encircle_s"], "encircled_share": share,
        "end_within_2r": bool((final[final_live] <= END_WITHIN_RADII * radius).all()),
        "final_distance_max_m": float(final[final_live].max()) if final_live.any() else None,
        "duration_s": float(m["steps"]) * scenario.dt_s,
        "robots_metrics": {i: {k: r.get(k) for k in ("dynamics", "mu_distance", "sigma_angle", "lost_share",
                                                        "reacquire_s", "loss_events", *CHATTER_KEYS) if k in r}
                           for i, r in robots.items()},
    }


def benchmark_runs(seeds: int, tiny: bool, conventions=CONVENTIONS, detection_bound: bool = True) -> list[RunSpec]:
    """Return the runs of scenes 0..seeds−1 under each convention, scene by scene.

    ``detection_bound`` False: the safety experiment's variant with the paper's cell (other records).
    """
    overrides = {**(TINY_OVERRIDES if tiny else {}), **({} if detection_bound else {"cell": {"detection_bound": False}})}
    specs = []
    for s in range(seeds):
        for conv in conventions:
            text = resolved_yaml(generate_scene(s, conv, overrides=overrides or None))
            specs.append(RunSpec(run_scene, (s, conv, text, tiny), f"{SCENARIO}_{s}", s, text, conv))
    return specs


SCOREBOARD = (  # key, label, format
    ("runs", "runs", "{:d}"),
    ("collisions", "collisions", "{:d}"),
    ("min_robot_robot_m", "min clearance robot–robot [m]", "{:.2f}"),
    ("min_robot_obstacle_m", "min clearance robot–obstacle [m]", "{:.2f}"),
    ("min_robot_target_m", "min clearance robot–target [m]", "{:.2f}"),
    ("encircled_runs", "runs that encircled", "{:.0%}"),
    ("time_to_encircle_s", "time to encircle [s] (mean, runs that did)", "{:.1f}"),
    ("encircled_share", "encircled share (mean over runs; 0 if never)", "{:.0%}"),
    ("abs_mu_distance_m", "mean abs(μ_distance) [m]", "{:.3f}"),
    ("sigma_angle_rad", "mean σ_angle [rad]", "{:.3f}"),
    ("lost_share", "lost share (mean over robots)", "{:.1%}"),
    ("loss_events", "loss events", "{:d}"),
    ("reacquired_15s", f"loss events reacquired within {REACQUIRE_GOAL_S:g} s (of those decided)", "{:.0%}"),
    ("undecided_losses", f"loss events still open at a run's end less than {REACQUIRE_GOAL_S:g} s after they began "
                         "(not counted above)", "{:d}"),
    ("reacquire_median_s", "reacquisition time, median [s] (events reacquired)", "{:.1f}"),
    ("never_reacquired", "loss events never reacquired", "{:d}"),
    ("end_within_2r", "runs with every robot ending within 2R", "{:.0%}"),
    *((k, f"{k} (mean over robots)", "{:.3f}") for k in CHATTER_KEYS),
)


def _undecided(run: dict) -> int:
    """Return a run's loss events that were open at its end and began less than ``REACQUIRE_GOAL_S`` before it.

    Whether such a robot would have found the target within the goal's time is unknown (the
    run ended first: a right-censored event), so the reacquisition share leaves them out rather
    than count them as failures. A record without onsets (an older one) has none.
    """
    end_s = run.get("duration_s")
    if end_s is None:
        return 0
    return sum(1 for r in run["robots_metrics"].values() for e in (r.get("loss_events") or [])
               if e["reacquire_s"] is None and end_s - e["t_s"] < REACQUIRE_GOAL_S)


def scoreboard(runs: list[dict]) -> dict:
    """Return the scoreboard of one convention's runs (keys of ``SCOREBOARD``; None when nothing to count)."""
    robot_rows = [r for run in runs for r in run["robots_metrics"].values()]
    events = [e for r in robot_rows for e in (r.get("reacquire_s") or [])]
    found = [e for e in events if e is not None]
    undecided = sum(_undecided(run) for run in runs)

    def class_min(cls: str) -> float | None:
        v = [run["classes"][cls]["min_m"] for run in runs if run["classes"][cls]["min_m"] is not None]
        return float(min(v)) if v else None

    board = {
        "runs": len(runs),
        "collisions": int(sum(r["collisions"] for r in runs)),
        "runs_with_collisions": int(sum(r["collisions"] > 0 for r in runs)),
        "min_robot_robot_m": class_min("robot_robot"),
        "min_robot_obstacle_m": class_min("robot_obstacle"),
        "min_robot_target_m": class_min("robot_target"),
        "encircled_runs": _mean([r["time_to_encircle_s"] is not None for r in runs]),
        "time_to_encircle_s": _mean([r["time_to_encircle_s"] for r in runs]),
        "encircled_share": _mean([r["encircled_share"] if r["encircled_share"] is not None else 0.0 for r in runs]),
        "abs_mu_distance_m": _mean([abs(r["mu_distance"]) for r in robot_rows if r.get("mu_distance") is not None]),
        "sigma_angle_rad": _mean([r.get("sigma_angle") for r in robot_rows]),
        "lost_share": _mean([r.get("lost_share") for r in robot_rows]),
        "loss_events": len(events),
        "reacquired_15s": (sum(e <= REACQUIRE_GOAL_S for e in found) / (len(events) - undecided))
        if len(events) > undecided else None,
        "undecided_losses": undecided,
        "reacquire_median_s": float(np.median(found)) if found else None,
        "never_reacquired": len(events) - len(found),
        "end_within_2r": _mean([r["end_within_2r"] for r in runs]),
    }
    for key in CHATTER_KEYS:
        values = [r.get(key) for r in robot_rows if key in r]
        board[key] = _mean(values) if values else None
    return board


def _cell(value, fmt: str) -> str:
    if value is None:
        return "–"
    return fmt.format(int(value)) if fmt == "{:d}" else fmt.format(value)


def scoreboard_table(data: dict) -> str:
    """Return benchmark.md: one column per noise convention, one row per figure."""
    boards, cfg = data["scoreboard"], data["config"]
    shown = [(k, label, fmt) for k, label, fmt in SCOREBOARD
             if k not in CHATTER_KEYS or any(boards[c].get(k) is not None for c in boards)]
    convs = list(boards)
    rows = ["| | " + " | ".join(f"`{c}` noise" for c in convs) + " |", "|---|" + "---|" * len(convs)]
    rows += [f"| {label} | " + " | ".join(_cell(boards[c].get(k), fmt) for c in convs) + " |" for k, label, fmt in shown]
    lines = [
        "# Benchmark of generated scenes: the scoreboard", "",
        f"Scenes 0..{cfg['seeds'] - 1} of `scene_generator.py` (docs/benchmark.md), each run in the harness under "
        "both noise conventions" + (" (tiny: 1 s, 3 rounds)" if cfg["tiny"] else "") + ".", "",
        *rows, "",
        "Clearances: the smallest over all steps of all runs. Encircled share: per run, the share of steps from "
        "its first encirclement with every live robot within ±ε of the circle and every spacing error below "
        "the threshold (as `time_to_encircle_s`). Loss events: per robot, from its own planner mode "
        "(docs/metrics.md). 2R: every live robot's final distance to the target ≤ 2R.",
    ]
    events = [(r["convention"], r["seed"], e) for r in data["runs"] for e in r["collision_events"]]
    if events:
        lines += ["", "Contacts:", ""]
        lines += [f"- {c} / scene {s}: step {e['step']} {e['kind']} robot {e['robot_id']} – {e['other_id']}, "
                  f"clearance {e['clearance_m']:+.3f} m" for c, s, e in events]
    return "\n".join(lines) + "\n"


def experiment_benchmark(seeds: int | None, tiny: bool, study: Study, out: Path, jobs: int | None = None) -> Path:
    """Run the benchmark and write ``<out>/benchmark/``; return that folder."""
    n = seeds if seeds is not None else (2 if tiny else DEFAULT_SEEDS)
    if n < 1:
        raise ValueError(f"seeds must be ≥ 1, got {n}")
    runs = study.run(NAME, benchmark_runs(n, tiny), default_jobs=jobs)
    runs.sort(key=lambda r: (CONVENTIONS.index(r["convention"]), r["seed"]))
    boards = {c: scoreboard([r for r in runs if r["convention"] == c]) for c in CONVENTIONS}
    provenance = study.provenance(Path(out), jobs=jobs)
    data = {"config": {"seeds": n, "tiny": tiny, "conventions": list(CONVENTIONS),
                       "overrides": TINY_OVERRIDES if tiny else None, "reacquire_goal_s": REACQUIRE_GOAL_S},
            "scoreboard": boards, "runs": runs}
    folder = Path(out) / NAME
    folder.mkdir(parents=True, exist_ok=True)
    table = scoreboard_table(data)
    lean = {**data, "runs": [{**r, "classes": {c: {k: v for k, v in r["classes"][c].items() if k != "hist"}
                                               for c in CLASSES}} for r in runs], "provenance": provenance}
    (folder / f"{NAME}.json").write_text(json.dumps(json_ready(lean), indent=1, sort_keys=True) + "\n")
    (folder / f"{NAME}.md").write_text(table + "\n".join(provenance_lines(provenance)) + "\n")
    return folder
