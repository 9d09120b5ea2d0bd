"""Safety evidence: every shipped scenario × seeds × both noise conventions, ``encircle experiment safety``.

Each run is a harness run of one packaged scenario (``available_scenarios()``) with seed s and
noise convention ``paper`` or ``reference``. Every step an observer reads the world's
clearances of the truth at t_{k+1} (``collisions.py``) and keeps the team's minimum per class:

* robot–robot: min over pairs of ‖x_i − x_j‖ − (δ_i + δ_j);
* robot–obstacle: min over robots of the clearance to any punctual or extended obstacle;
* robot–target: min over robots of ‖x_i − T‖ − δ_i.

A class with nothing to measure (no obstacles in the table scenarios) has no value (null). A
clearance below 0 is a contact; ``collisions`` counts contact onsets as ``metrics.json`` does.

Written to ``<out>/safety/``: ``runs/<scenario>-<convention>-s<seed>-<key>.json`` (one run's
record, ``run_records.py``: its collisions and events, minimum and percentiles of the per-step
minima per class, a histogram of them on ``HIST_EDGES_M``), ``runs.csv`` (one row per run), ``safety.json`` (configuration,
every run, the summary), ``summary.md`` and ``safety.png`` (histograms and per-run minima).
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from pathlib import Path

import numpy as np
from encircle_msgs_py.scenario import load_scenario
from encircle_msgs_py.scenario.loader import available_scenarios, load_scenario_text, resolved_yaml
from encircle_world.metrics import json_ready

from .harness import HarnessObserver, run_harness
from .provenance import provenance_lines
from .run_records import RunSpec
from .study import Study

NAME = "safety"
CONVENTIONS = ("reference", "paper")
CLASSES = ("robot_robot", "robot_obstacle", "robot_target")
CLASS_LABELS = {"robot_robot": "robot–robot", "robot_obstacle": "robot–obstacle", "robot_target": "robot–target"}
PERCENTILES = (1, 5, 50)
HIST_EDGES_M = np.round(np.arange(-0.5, 10.0 + 1e-9, 0.05), 6)
"""Histogram bins of the per-step minima [m]; values beyond the last edge count in the last bin."""
DEFAULT_SEEDS = 20
TINY_OVERRIDES = {"end": {"kind": "duration", "duration_s": 1.0}, "consensus": {"rounds": 3, "warmup_rounds": 0}}


class ClearanceProbe(HarnessObserver):
    """Keep the team's minimum clearance per class, every step (after ``World.apply``)."""

    def __init__(self) -> None:
        self.series: dict[str, list[float]] = {c: [] for c in CLASSES}

    def step_done(self, world, reports, commands) -> None:
        c = world.last_clearance
        for cls, value in zip(CLASSES, (c.min_robot_clearance_m, c.min_obstacle_clearance_m,
                                        c.min_target_clearance_m), strict=True):
            self.series[cls].append(value if math.isfinite(value) else math.nan)


def class_summary(values: np.ndarray) -> dict:
    """Return min, percentiles and histogram counts of one class's per-step minima (NaN: nothing to measure)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"steps": 0, "min_m": None, **{f"p{p}_m": None for p in PERCENTILES}, "hist": None}
    counts, _ = np.histogram(np.clip(v, HIST_EDGES_M[0], HIST_EDGES_M[-1]), bins=HIST_EDGES_M)
    return {"steps": int(v.size), "min_m": float(v.min()),
            **{f"p{p}_m": float(np.percentile(v, p)) for p in PERCENTILES}, "hist": counts.tolist()}


def run_one(task: tuple[str, str, int, str, bool]) -> dict:
    """Run one resolved scenario (its YAML text) in the harness and return its record."""
    name, convention, seed, text, tiny = task
    scenario = load_scenario_text(text, source=name)
    probe = ClearanceProbe()
    t0 = time.perf_counter()
    result = run_harness(scenario, observer=probe)
    wall = time.perf_counter() - t0
    m = result.metrics
    return {
        "scenario": name, "convention": convention, "seed": seed, "robots": len(scenario.robot_ids),
        "steps": int(m["steps"]), "wall_s": wall,
        "collisions": int(m["collisions"]), "collision_events": m["collision_events"],
        "min_clearance_m": m["min_clearance_m"],  # metrics.json's: robot to anything
        "classes": {c: class_summary(np.array(probe.series[c])) for c in CLASSES},
        "tiny": tiny, "detection_bound": scenario.cell.detection_bound,
        "process_noise_on": scenario.noise.process_noise_on,
        "coverage_convention": scenario.cell.coverage_convention,
    }


def safety_runs(scenarios, seeds: int, tiny: bool, detection_bound: bool = True) -> list:
    """Return the runs seed by seed (the longest scenario first), so that a partial run covers whole seeds."""
    overrides = TINY_OVERRIDES if tiny else None
    order = sorted(scenarios, key=lambda n: n != "crowded")
    specs = []
    for s in range(seeds):
        for name in order:
            for conv in CONVENTIONS:
                merged = {**(overrides or {}), "noise": {"convention": conv},
                          "cell": {"detection_bound": bool(detection_bound)}}
                text = resolved_yaml(load_scenario(name, seed=s, overrides=merged))
                specs.append(RunSpec(run_one, (name, conv, s, text, tiny), name, s, text, conv))
    return specs


def _pooled(runs: list[dict], cls: str) -> dict:
    """Return the min, the pooled percentiles (from the histograms) and the summed histogram of one class."""
    mine = [r["classes"][cls] for r in runs if r["classes"][cls]["steps"]]
    if not mine:
        return {"runs": 0, "steps": 0, "min_m": None, "hist": None, "min_run_min_m": None,
                **{f"p{p}_m": None for p in PERCENTILES}}
    hist = np.sum([c["hist"] for c in mine], axis=0)
    cum = np.cumsum(hist) / hist.sum()
    out = {"runs": len(mine), "steps": int(hist.sum()), "min_m": float(min(c["min_m"] for c in mine)),
           "hist": hist.tolist()}
    for p in PERCENTILES:  # the upper edge of the bin holding the p-th percentile (0.05 m bins)
        out[f"p{p}_m"] = float(HIST_EDGES_M[1:][np.searchsorted(cum, p / 100.0)])
    per_run_min = np.array([c["min_m"] for c in mine])
    out["median_run_min_m"] = float(np.median(per_run_min))
    return out


def summarise(runs: list[dict]) -> dict:
    """Return the totals and per-(scenario, convention) summaries of the runs."""
    groups: dict = {}
    for r in runs:
        groups.setdefault(r["scenario"], {}).setdefault(r["convention"], []).append(r)
    per: dict = {}
    for name, by_conv in groups.items():
        per[name] = {}
        for conv, mine in by_conv.items():
            per[name][conv] = {"runs": len(mine), "robots": mine[0]["robots"], "steps": mine[0]["steps"],
                               "collisions": int(sum(r["collisions"] for r in mine)),
                               "runs_with_collisions": int(sum(r["collisions"] > 0 for r in mine)),
                               "classes": {c: _pooled(mine, c) for c in CLASSES}}
    by_conv = {conv: {"collisions": int(sum(r["collisions"] for r in runs if r["convention"] == conv)),
                      "classes": {c: _pooled([r for r in runs if r["convention"] == conv], c) for c in CLASSES}}
               for conv in CONVENTIONS}
    return {"runs": len(runs), "collisions_total": int(sum(r["collisions"] for r in runs)),
            "robot_steps": int(sum(r["steps"] * r["robots"] for r in runs)), "per_scenario": per,
            "per_convention": by_conv}


def _fmt(value) -> str:
    return "–" if value is None else f"{value:.2f}"


def summary_table(data: dict) -> str:
    """Return summary.md: the collisions and clearance minima per scenario and convention."""
    s, cfg = data["summary"], data["config"]
    rows = ["| scenario | noise | N | steps | runs | collisions | robot–robot min / p1 / p5 / p50 [m] | "
            "robot–obstacle min / p1 / p5 / p50 [m] | robot–target min / p1 / p5 / p50 [m] |",
            "|---|---|---|---|---|---|---|---|---|"]
    for name, by_conv in s["per_scenario"].items():
        for conv in CONVENTIONS:
            g = by_conv.get(conv)
            if g is None:
                continue
            cells = []
            for c in CLASSES:
                k = g["classes"][c]
                cells.append("–" if k["min_m"] is None else
                             " / ".join(_fmt(k[key]) for key in ("min_m", "p1_m", "p5_m", "p50_m")))
            rows.append(f"| {name} | {conv} | {g['robots']} | {g['steps']} | {g['runs']} | {g['collisions']} | "
                        + " | ".join(cells) + " |")
    events = [(r["scenario"], r["convention"], r["seed"], e) for r in data["runs"] for e in r["collision_events"]]
    lines = [
        "# Safety evidence: collisions and minimum clearance", "",
        f"{s['runs']} harness runs: every shipped scenario × {cfg['seeds']} seeds (0..{cfg['seeds'] - 1}) × noise "
        f"convention `reference` and `paper`" + (" (tiny: 1 s, 3 rounds)" if cfg["tiny"] else "")
        + ("" if cfg["detection_bound"] else ", with `cell.detection_bound` off")
        + f"; {s['robot_steps']} robot-steps. **Collisions: {s['collisions_total']}.**", "",
        *rows, "",
        "Clearance = distance minus the radii involved (robots δ_i, points 0, polygons by signed distance). "
        "min: the smallest over all steps of all runs; p1/p5/p50: percentiles of the per-step team minimum, "
        "pooled over the runs (upper edge of its 0.05 m bin). Robot–target is the robot's body to the target "
        "point; with R = 3 m the formation keeps it near 3 m − δ.", "",
        "Conventions as the scenario resolves them: `reference` = the original code's random covariances, "
        "process noise on the truth, coverage λ = √(3λmax); `paper` = the paper's σ (GPS 3 m, model 0.5 m "
        "per step, camera 0.3 m), process noise on the estimate (as the code behind the paper's figures; on "
        "the truth it would be ~5 m/s of random motion), coverage λ = 3σ. Per run: "
        + ", ".join(sorted({f"{r['convention']}: noise on {r.get('process_noise_on', '?')}, "
                            f"coverage {r.get('coverage_convention', '?')}" for r in data["runs"]})) + ".",
    ]
    if events:
        lines += ["", "Contacts:", ""]
        lines += [f"- {n} / {c} / seed {sd}: step {e['step']} {e['kind']} robot {e['robot_id']} – "
                  f"{e['other_id']}, clearance {e['clearance_m']:+.3f} m" for n, c, sd, e in events]
    lines += ["", f"Wall time {cfg['wall_s']:.0f} s on {cfg['jobs']} worker process(es)"
              + (f" ({cfg['resumed']} runs read back from earlier records)" if cfg.get("resumed") else "") + "."]
    return "\n".join(lines) + "\n"


def safety_figure(data: dict):
    """Return the figure: per-class histograms of the per-step minima, and every run's minimum."""
    from .figures import new_figure

    s = data["summary"]
    fig = new_figure(1400, 800)
    axes = fig.subplots(2, 2).ravel()
    centres = 0.5 * (HIST_EDGES_M[1:] + HIST_EDGES_M[:-1])
    colours = {"reference": "tab:blue", "paper": "tab:orange"}
    for ax, cls in zip(axes[:3], CLASSES, strict=True):
        for conv in CONVENTIONS:
            k = s["per_convention"][conv]["classes"][cls]
            if k["hist"] is None:
                continue
            ax.stairs(k["hist"], HIST_EDGES_M, color=colours[conv], lw=1.2,
                      label=f"{conv}: min {k['min_m']:.2f} m, p1 {k['p1_m']:.2f} m")
        ax.axvline(0.0, color="red", lw=1.0, ls="--", label="contact (0 m)")
        ax.set_yscale("log")
        ax.set_xlim(centres[0] - 0.05, HIST_EDGES_M[-1])
        ax.set_xlabel(f"per-step minimum {CLASS_LABELS[cls]} clearance [m] (last bin: ≥ {HIST_EDGES_M[-2]:.1f})")
        ax.set_ylabel("steps")
        ax.set_title(f"{CLASS_LABELS[cls]}, all runs")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    ax = axes[3]
    names = list(s["per_scenario"])
    for n, name in enumerate(names):
        for m, conv in enumerate(CONVENTIONS):
            mins = [min(v for v in (r["classes"][c]["min_m"] for c in CLASSES) if v is not None)
                    for r in data["runs"] if r["scenario"] == name and r["convention"] == conv]
            x = n + (m - 0.5) * 0.3 + np.linspace(-0.06, 0.06, len(mins)) if mins else []
            ax.plot(x, mins, ".", color=colours[conv], label=conv if n == 0 else None)
    ax.axhline(0.0, color="red", lw=1.0, ls="--")
    ax.set_xticks(range(len(names)), names)
    ax.set_ylabel("run's minimum clearance to anything [m]")
    ax.set_title(f"every run's minimum ({s['runs']} runs, {s['collisions_total']} collisions)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle("Safety evidence: minimum clearance over every shipped scenario, seed and noise convention")
    return fig


def _write_runs_csv(path: Path, runs: list[dict]) -> None:
    fields = ["scenario", "convention", "seed", "robots", "steps", "collisions", "wall_s"]
    fields += [f"{c}_{k}" for c in CLASSES for k in ("min_m", *(f"p{p}_m" for p in PERCENTILES))]
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(fields)
        for r in runs:
            row = [r[k] for k in fields[:6]] + [f"{r['wall_s']:.2f}"]
            for c in CLASSES:
                k = r["classes"][c]
                row += ["" if k[key] is None else f"{k[key]:.4f}" for key in ("min_m", *(f"p{p}_m" for p in PERCENTILES))]
            writer.writerow(row)


def experiment_safety(seeds: int | None = None, jobs: int | None = None, out: Path = Path("results"),
                      tiny: bool = False, progress: bool = True, scenarios=None, resume: bool = True,
                      detection_bound: bool = True, study: Study | None = None) -> Path:
    """Run the safety experiment and write ``<out>/safety/``; return that folder.

    Runs recorded earlier under ``<out>/safety/runs`` with the same key (resolved scenario, seed,
    code version) are read back; ``resume=False`` makes every run again. ``detection_bound``:
    ``cell.detection_bound`` (on, the default; off: the paper's cell). ``study``: the pool and
    records to use (default: a local one of ``jobs`` processes, 2 at most by default).
    """
    from .figures import DPI

    n_seeds = seeds if seeds is not None else (2 if tiny else DEFAULT_SEEDS)
    if n_seeds < 1:
        raise ValueError(f"seeds must be ≥ 1, got {n_seeds}")
    if study is None:
        from .provenance import command_line

        with Study(out, jobs, fresh=not resume, progress=progress, command=command_line(None)) as own:
            return experiment_safety(n_seeds, jobs, out, tiny, progress, scenarios, resume, detection_bound, own)
    n_jobs = jobs if jobs is not None else min(2, os.cpu_count() or 1)
    names = list(scenarios) if scenarios is not None else available_scenarios()
    folder = Path(out) / NAME
    folder.mkdir(parents=True, exist_ok=True)
    runs = study.run(NAME, safety_runs(names, n_seeds, tiny, detection_bound), default_jobs=n_jobs)
    runs.sort(key=lambda r: (names.index(r["scenario"]), CONVENTIONS.index(r["convention"]), r["seed"]))
    provenance = study.provenance(Path(out), jobs=n_jobs)
    workers = n_jobs if provenance["executor"]["kind"] == "local" else len(provenance["executor"]["workers"])
    data = {"config": {"scenarios": names, "conventions": list(CONVENTIONS), "seeds": n_seeds, "tiny": tiny,
                       "detection_bound": detection_bound,
                       "jobs": workers, "wall_s": provenance["wall_s"], "overrides": TINY_OVERRIDES if tiny else None,
                       "hist_edges_m": HIST_EDGES_M.tolist(), "classes": list(CLASSES),
                       "resumed": provenance["runs"]["cached"]},
            "summary": summarise(runs), "runs": runs, "provenance": provenance}
    _write_runs_csv(folder / "runs.csv", runs)
    lean = {**data, "runs": [{**r, "classes": {c: {k: v for k, v in r["classes"][c].items() if k != "hist"}
                                               for c in CLASSES}} for r in runs]}  # histograms: runs/*.json
    (folder / "safety.json").write_text(json.dumps(json_ready(lean), indent=1, sort_keys=True) + "\n")
    (folder / "summary.md").write_text(summary_table(data) + "\n".join(provenance_lines(provenance)) + "\n")
    safety_figure(data).savefig(folder / "safety.png", dpi=DPI)
    return folder
