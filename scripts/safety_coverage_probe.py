#!/usr/bin/env python3
"""Probe: the safety sweep's `reference`-noise half with the paper's 3σ cell coverage.

Every shipped scenario × 20 seeds in the harness with ``noise.convention: reference`` and
``cell.coverage_convention: paper`` (λ = 3·√λmax instead of √(3·λmax)); one JSON line per run
(collisions, min clearance) to ``results/safety_coverage/runs.jsonl``. Run inside the project
venv: ``.venv/bin/python scripts/safety_coverage_probe.py``. Not yet an ``experiment``
subcommand: it answers one question (is the √3σ margin the weak link?) for README.
"""

import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from encircle_msgs_py.scenario import load_scenario
from encircle_world.harness import run_harness
from encircle_world.safety import available_scenarios

OUT = Path(__file__).resolve().parent.parent / "results" / "safety_coverage" / "runs.jsonl"


def one(case: tuple[str, int]) -> dict:
    name, seed = case
    scenario = load_scenario(name, seed=seed, overrides={"noise": {"convention": "reference"},
                                                         "cell": {"coverage_convention": "paper"}})
    metrics = run_harness(scenario).metrics
    return {"scenario": name, "seed": seed, "collisions": metrics["collisions"],
            "min_clearance_m": metrics.get("min_clearance_m")}


if __name__ == "__main__":
    names = sorted(available_scenarios(), key=lambda n: n != "crowded")
    cases = [(n, s) for s in range(20) for n in names]
    OUT.parent.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(2) as pool, OUT.open("w") as out:
        for record in pool.map(one, cases):
            out.write(json.dumps(record) + "\n")
            out.flush()
