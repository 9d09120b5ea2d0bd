"""The paper's experiments, one command each: ``encircle experiment NAME`` (docs/original_implementation.md §10.6, §10.7, §12).

| name | what | runs |
|---|---|---|
| ``fig5`` | robot 1's target-estimation error against N = 1..15 (Fig. 5, docs/original_implementation.md §10.6) | consensus core, per seed |
| ``table1`` | σ_x, σ_y of robot 1's consensus blocks before and after a consensus, N = 4 (Table I) | harness, per seed |
| ``table2`` | the paper's metrics, five linear robots (Table II) | harness, ``table2_linear`` per seed |
| ``table3`` | the same, mixed team (Table III) | harness, ``table3_mixed`` per seed |
| ``fig7`` | linear and unicycle paths to a goal (Fig. 7, docs/original_implementation.md §10.7) | controller + dynamics, deterministic |
| ``loss`` | how the metrics degrade with radio packet loss 0, 10, 30, 50 % (beyond the paper) | harness, ``default`` per seed and loss |
| ``safety`` | collisions and minimum clearance, every shipped scenario × both noise conventions (``safety.py``) | harness, per scenario, convention and seed |

Seeds run in parallel on the machine's cores (``ProcessPoolExecutor``) or on a Dask cluster
(``cluster=ADDRESS``), with a progress line (``study.py``); every run is a record under
``<out>/<name>/runs/`` keyed by its resolved scenario, seed and code version, so a re-run takes
the runs it already has (``fresh`` makes them again). Each experiment writes ``<out>/<name>/<name>.png`` (the figure), ``<name>.md`` (paper value
against ours as mean ± std over seeds, and the noise convention used) and ``<name>.json``
(configuration, per-seed raw numbers, the summary and the provenance: commit, command,
machine, library versions, date, wall time). ``tiny`` shrinks every experiment to a
few steps and two seeds, for the test suite. ``safety`` writes its own files (``safety.py``) and
is not part of ``all``.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from encircle_agent.consensus import Belief, WlsConsensus, run_lockstep
from encircle_agent.control import linear_velocity, unicycle_velocity
from encircle_agent.relative import project_detection
from encircle_msgs_py.records import TARGET_ID, Detection, LinkTable
from encircle_msgs_py.scenario import load_scenario
from encircle_msgs_py.scenario.loader import load_scenario_text, resolved_yaml, with_robot_count
from encircle_msgs_py.scenario.model import ConsensusSpec
from encircle_world.dynamics import step_linear, step_unicycle
from encircle_world.metrics import json_ready
from matplotlib.figure import Figure

from .figures import DPI, new_figure
from .harness import HarnessObserver, InMemoryRadio, run_harness
from .provenance import command_line, provenance_lines
from .run_records import RunSpec
from .study import Study
from .task_pool import TaskProgress, run_tasks  # noqa: F401 - the experiments' runner, imported from here

EXPERIMENTS = ("fig5", "table1", "table2", "table3", "fig7", "loss")
DEFAULT_SEEDS = {"fig5": 20, "table1": 20, "table2": 10, "table3": 10, "fig7": 1, "loss": 10}
_HARNESS = ("encircle_lab.harness",)
SOURCES = {  # name: (modules its runs call, the module defining it, whether it loads packaged scenarios)
    "fig5": (("encircle_agent.consensus", "encircle_agent.relative", "encircle_lab.harness"),
             "encircle_lab.experiments", False),
    "table1": (_HARNESS, "encircle_lab.experiments", True),
    "table2": (_HARNESS, "encircle_lab.experiments", True),
    "table3": (_HARNESS, "encircle_lab.experiments", True),
    "fig7": (("encircle_agent.control", "encircle_world.dynamics"), "encircle_lab.experiments", False),
    "loss": (_HARNESS, "encircle_lab.experiments", True),
    "safety": (_HARNESS + ("encircle_world.collisions",), "encircle_lab.safety", True),
}
"""What each experiment's results depend on, for ``encircle results check`` (``results_docs.py``)."""
LOSS_LEVELS = (0.0, 0.1, 0.3, 0.5)
LOSS_SCENARIO = "default"

# -- the paper's numbers (docs/original_implementation.md §12) ----------------------------------------------------------

FIG5_PAPER_MEAN_M = (0.131, 0.087, 0.075, 0.064, 0.057, 0.050, 0.047, 0.042, 0.042, 0.040, 0.038, 0.036, 0.034,
                     0.033, 0.032)  # report macros, N = 1..15 (docs/original_implementation.md §12.2)
FIG5_PATH_STEPS = 365  # the hand-clicked path is ≈ 365 steps long (docs/original_implementation.md §12.2)
FIG5_SIGMA_M = {"reference": 0.1, "paper": 0.3}  # R_dist = 0.01·I (docs/original_implementation.md §10.6); the paper's σ_CAM
TABLE1_PAPER = {  # (before σ_x, σ_y, after σ_x, σ_y) of robot 1's blocks (docs/original_implementation.md §12.3)
    "R1 (self)": (0.21, 0.22, 0.15, 0.15), "R2": (0.21, 0.22, 0.12, 0.11), "R3": (0.28, 0.27, 0.13, 0.12),
    "R4": (0.26, 0.25, 0.12, 0.12), "T": (0.22, 0.23, 0.13, 0.12)}
METRIC_KEYS = ("mu_distance", "sigma_distance", "mu_angle", "sigma_angle")
METRIC_LABELS = {"mu_distance": "μ_distance [m]", "sigma_distance": "σ_distance [m]", "mu_angle": "μ_angle [rad]",
                 "sigma_angle": "σ_angle [rad]"}
TABLE_PAPER = {  # docs/original_implementation.md §12.4, R1..R5
    "table2": {"mu_distance": (-0.017, 0.108, 0.057, 0.026, 0.037), "sigma_distance": (0.092, 0.163, 0.286, 0.066, 0.136),
               "mu_angle": (0.003, 0.028, -0.028, -0.014, 0.010), "sigma_angle": (0.135, 0.234, 0.138, 0.208, 0.159)},
    "table3": {"mu_distance": (-0.008, 0.041, 1.769, 0.714, 0.554), "sigma_distance": (0.134, 0.163, 1.397, 1.493, 1.146),
               "mu_angle": (0.008, 0.026, -0.076, 0.025, -0.025), "sigma_angle": (0.481, 0.454, 0.759, 0.466, 0.635)},
}
TABLE_SCENARIOS = {"table2": "table2_linear", "table3": "table3_mixed"}


@dataclass(frozen=True)
class Fig7Case:
    """One Fig. 7 path: start (0, 0), goal (10, 10), dt 0.1 s, at most 50 steps (docs/original_implementation.md §10.7)."""

    name: str
    dynamics: str
    max_speed_mps: float
    heading_rad: float
    weighting: str
    stop_within_m: float
    ref_steps: int
    ref_length_m: float
    ref_first_m: tuple[tuple[float, float], ...]


FIG7_CASES = (
    Fig7Case("7a blue (unicycle)", "unicycle", 13.89, 2 * math.pi / 3, "cosine", 0.1, 14, 15.9,
             ((-0.180, 0.311), (-0.365, 0.882), (-0.449, 1.681))),
    Fig7Case("7a black (unicycle)", "unicycle", 13.89, -math.pi / 2, "cosine", 0.2, 18, 17.0,
             ((0.0, 0.982), (-0.145, 1.662), (-0.295, 2.000))),
    Fig7Case("7a red (linear)", "linear", 13.89, 0.0, "cosine", 0.1, 11, 14.14, ((0.982, 0.982),)),
    Fig7Case("7b unweighted (unicycle)", "unicycle", 9.72, -math.pi / 2, "none", 0.2, 27, 25.6,
             ((0.0, -0.972), (0.202, -1.923))),
    Fig7Case("7b weighted (unicycle)", "unicycle", 9.72, -math.pi / 2, "cosine", 0.1, 22, 16.1,
             ((0.0, 0.687), (-0.104, 1.177))),
)
FIG7_GOAL_M = (10.0, 10.0)
FIG7_TURN_RATE_RADPS = 2.094
FIG7_DT_S = 0.1
FIG7_MAX_STEPS = 50


# -- running tasks over seeds ------------------------------------------------------------------------


def scenario_run(fn, scenario, variant: str = "", params: dict | None = None) -> RunSpec:
    """Return the run of ``fn`` on a resolved scenario: it gets the YAML text (and ``params``), keyed by both."""
    text = resolved_yaml(scenario)
    spec = text if not params else text + "\n# task parameters: " + json.dumps(params, sort_keys=True) + "\n"
    return RunSpec(fn, (text, params) if params else text, scenario.name, scenario.seed, spec, variant)


def _stats(values: Sequence[float]) -> tuple[float, float]:
    """Return (mean, sample std) over the finite values; std 0 for one value, NaN for none."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def _pm(mean: float, std: float, fmt: str = "{:.3f}") -> str:
    return "–" if not math.isfinite(mean) else f"{fmt.format(mean)} ± {std:.3f}"


def _write(folder: Path, name: str, fig: Figure, table: str, data: dict, provenance: dict) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    fig.savefig(folder / f"{name}.png", dpi=DPI)
    (folder / f"{name}.md").write_text("\n".join([table.rstrip(), *provenance_lines(provenance)]) + "\n")
    data = {**data, "provenance": provenance}
    (folder / f"{name}.json").write_text(json.dumps(json_ready(data), indent=2, sort_keys=True) + "\n")
    return folder


# -- fig5 -----------------------------------------------------------------------------------------------


def fig5_target(step: int, steps: int) -> np.ndarray:
    """Return the target of step k on a figure-eight lap of ``steps`` steps (the original path is hand-clicked)."""
    phi = 2.0 * math.pi * step / steps
    return np.array([20.0 * math.cos(phi), 10.0 * math.sin(2.0 * phi)])


def fig5_errors(n_robots: int, steps: int, sigma_m: float, rng: np.random.Generator) -> np.ndarray:
    """Return robot 1's target error per step for a static team of N (docs/original_implementation.md §10.6).

    Robots at U[0,1]², x̂ = x, P = I, a complete graph (R_c = 1e5) and one MDW round with
    w = 1/N (exact on a complete graph), camera noise N(0, σ²·I), faithful covariance.
    """
    roster = tuple(range(1, n_robots + 1))
    spec = ConsensusSpec(method="mdw", rounds=1, covariance="faithful")
    positions = rng.random((n_robots, 2))
    beliefs = {i: Belief(roster, spec) for i in roster}
    team = [WlsConsensus(i, roster, spec) for i in roster]
    links = frozenset((a, b) for a, b in itertools.permutations(roster, 2))
    radio = InMemoryRadio()
    endpoints = {i: radio.endpoint(i) for i in roster}
    cam = sigma_m**2 * np.eye(2)
    errors = np.empty(steps)
    for k in range(steps):
        target = fig5_target(k, steps)
        radio.set_links(LinkTable(k, 0.0, roster, links))
        noise = rng.multivariate_normal(np.zeros(2), cam, size=n_robots)
        for c, i in zip(team, roster, strict=True):
            x = positions[i - 1]
            det = Detection("target", TARGET_ID, target - x + noise[i - 1], cam, "map")
            z, C = project_detection(det, x, None, np.eye(2))
            F, a = beliefs[i].local(i, x, np.eye(2), {TARGET_ID: (z, C)})
            c.start(k, F, a)
        fused = run_lockstep(team, endpoints)
        for i in roster:
            beliefs[i].store(fused[i])
        errors[k] = np.linalg.norm(fused[1].block(TARGET_ID)[0] - target)
    return errors


def _fig5_task(task: tuple[int, int, int]) -> dict:
    seed, steps, n_max = task
    out: dict = {"seed": seed, "mean_error_m": {}, "series": {}}
    for convention, sigma in FIG5_SIGMA_M.items():
        means = []
        for n in range(1, n_max + 1):
            errors = fig5_errors(n, steps, sigma, np.random.default_rng([seed, n, int(100 * sigma)]))
            means.append(float(errors.mean()))
            if seed == 0 and convention == "reference" and n in (1, 7, 15):
                out["series"][n] = errors.tolist()
        out["mean_error_m"][convention] = means
    return out


def experiment_fig5(seeds: int, tiny: bool, study: Study) -> tuple[Figure, str, dict]:
    steps = 20 if tiny else FIG5_PATH_STEPS
    n_max = 15
    params = json.dumps({"steps": steps, "n_max": n_max, "sigma_m": FIG5_SIGMA_M}, sort_keys=True)
    runs = study.run("fig5", [RunSpec(_fig5_task, (s, steps, n_max), "fig5-static-team", s, params)
                              for s in range(seeds)])
    ns = np.arange(1, n_max + 1)
    summary = {}
    for convention, sigma in FIG5_SIGMA_M.items():
        per_seed = np.array([r["mean_error_m"][convention] for r in runs])  # (S, 15)
        summary[convention] = {
            "sigma_cam_m": sigma,
            "mean_m": per_seed.mean(axis=0).tolist(),
            "std_m": (per_seed.std(axis=0, ddof=1) if len(runs) > 1 else np.zeros(n_max)).tolist(),
            "min_m": per_seed.min(axis=0).tolist(), "max_m": per_seed.max(axis=0).tolist(),
            "theory_m": (sigma * math.sqrt(math.pi / 2.0) / np.sqrt(ns)).tolist(),
        }
    fig = new_figure(1300, 550)
    left, right = fig.subplots(1, 2)
    series = runs[0]["series"]
    t = np.arange(steps) * 0.1
    for n, errors in sorted(series.items(), key=lambda kv: int(kv[0])):
        left.plot(t, errors, lw=1.0, label=f"N = {n}")
    left.set_xlabel("t [s]")
    left.set_ylabel("‖T̂₁ − T‖ [m]")
    left.set_title("robot 1's target error along the path (seed 0, σ = 0.1 m)")
    left.legend()
    ref = summary["reference"]
    mean, std = np.array(ref["mean_m"]), np.array(ref["std_m"])
    right.fill_between(ns, ref["min_m"], ref["max_m"], color="tab:blue", alpha=0.15, label="ours: min–max over seeds")
    right.errorbar(ns, mean, yerr=std, fmt="o-", color="tab:blue", capsize=3, label="ours: mean ± std over seeds")
    right.plot(ns, FIG5_PAPER_MEAN_M, "s--", color="tab:red", label="paper (report macros)")
    right.plot(ns, ref["theory_m"], ":", color="black", label="0.1·√(π/2)/√N")
    right.set_xlabel("N (robots)")
    right.set_ylabel("mean ‖T̂₁ − T‖ over the path [m]")
    right.set_title(f"mean target error against N ({len(runs)} seeds)")
    right.set_xticks(ns)
    right.legend()
    for ax in (left, right):
        ax.grid(True, alpha=0.3)
    paper = summary["paper"]
    rows = ["| N | paper [m] | theory 0.1253/√N [m] | ours, σ = 0.1 m [m] | ours, σ = 0.3 m [m] | theory 0.376/√N [m] |",
            "|---|---|---|---|---|---|"]
    for k, n in enumerate(ns):
        rows.append(f"| {n} | {FIG5_PAPER_MEAN_M[k]:.3f} | {ref['theory_m'][k]:.3f} | {_pm(mean[k], std[k])} | "
                    f"{_pm(paper['mean_m'][k], paper['std_m'][k])} | {paper['theory_m'][k]:.3f} |")
    table = "\n".join([
        "# Fig. 5: target-estimation error against the number of robots", "",
        *rows, "",
        f"Ours: mean ± std over {len(runs)} seeds of robot 1's error ‖T̂ − T‖ averaged over a {steps}-step "
        "figure-eight path. Set-up of the original script (docs/original_implementation.md §10.6): static robots at U[0,1]², "
        "x̂ = x, P = I, complete graph, one MDW round (w = 1/N), faithful covariance. Noise convention: "
        "`reference` (the script's R_dist = 0.01·I, isotropic σ = 0.1 m); the σ = 0.3 m column uses the paper's "
        "stated σ_CAM instead.",
    ])
    data = {"config": {"seeds": seeds, "steps": steps, "tiny": tiny}, "paper_mean_m": FIG5_PAPER_MEAN_M,
            "summary": summary, "runs": runs}
    return fig, table, data


# -- table1 ---------------------------------------------------------------------------------------------


class _Table1Probe(HarnessObserver):
    """Record robot 1's local covariance blocks before its consensus and the fused ones after."""

    def __init__(self, robot_id: int) -> None:
        self.robot_id = robot_id
        self.before: list[np.ndarray] = []  # per step (K, 2): σ_x, σ_y
        self.after: list[np.ndarray] = []
        self.seen: list[set[int]] = []
        self.entity_ids: tuple[int, ...] = ()
        self._agent = None

    def start(self, world, agents) -> None:
        self._agent = agents[self.robot_id]

    def consensus_started(self, world, agents) -> None:
        packet = self._agent.consensus_packet()  # round 0: the local information F (eq. 4)
        self.entity_ids = packet.entity_ids
        self.before.append(_sigmas(np.linalg.inv(packet.information)))

    def step_done(self, world, reports, commands) -> None:
        d = self._agent.diagnostics
        self.after.append(_sigmas(d.fused.covariances))
        self.seen.append(set(d.measured_ids))


def _sigmas(covariances: np.ndarray) -> np.ndarray:
    return np.sqrt(np.clip(np.diagonal(covariances, axis1=1, axis2=2), 0.0, None))


def _entity_label(entity_id: int, own_id: int) -> str:
    return "T" if entity_id == TARGET_ID else f"R{entity_id}" + (" (self)" if entity_id == own_id else "")


def _table1_task(task: tuple[str, dict]) -> dict:
    text, params = task
    scenario = load_scenario_text(text)
    seed, covariance, skip = scenario.seed, scenario.consensus.covariance, params["skip_steps"]
    probe = _Table1Probe(scenario.robot_ids[0])
    run_harness(scenario, observer=probe)
    before, after = np.array(probe.before[skip:]), np.array(probe.after[skip:])  # (T, K, 2)
    labels = [_entity_label(e, probe.robot_id) for e in probe.entity_ids]
    seen = [float(np.mean([e in s for s in probe.seen[skip:]])) for e in probe.entity_ids]
    return {"seed": seed, "covariance": covariance, "labels": labels, "steps": len(before),
            "before": before.mean(axis=0).tolist(), "after": after.mean(axis=0).tolist(), "seen_share": seen,
            "noise_convention": scenario.noise.convention}


def _table1_scenario(seed: int, duration_s: float, rounds: int, covariance: str):
    overrides = {"end": {"kind": "duration", "duration_s": duration_s},
                 "consensus": {"covariance": covariance, "rounds": rounds}}
    return with_robot_count(load_scenario("table2_linear", seed=seed, overrides=overrides), 4)


def experiment_table1(seeds: int, tiny: bool, study: Study) -> tuple[Figure, str, dict]:
    duration, rounds, skip = (1.0, 5, 2) if tiny else (20.0, 50, 10)
    specs = [scenario_run(_table1_task, _table1_scenario(s, duration, rounds, cov), cov, {"skip_steps": skip})
             for cov in ("faithful", "corrected") for s in range(seeds)]
    runs = study.run("table1", specs)
    labels = runs[0]["labels"]
    summary: dict = {}
    for cov in ("faithful", "corrected"):
        mine = [r for r in runs if r["covariance"] == cov]
        b = np.array([r["before"] for r in mine])  # (S, K, 2)
        a = np.array([r["after"] for r in mine])
        sd = (lambda x: x.std(axis=0, ddof=1)) if len(mine) > 1 else (lambda x: np.zeros(x.shape[1:]))
        summary[cov] = {"before_mean": b.mean(axis=0).tolist(), "before_std": sd(b).tolist(),
                        "after_mean": a.mean(axis=0).tolist(), "after_std": sd(a).tolist(),
                        "seen_share": np.mean([r["seen_share"] for r in mine], axis=0).tolist()}
    rows = ["| block | | before σ_x | before σ_y | after σ_x | after σ_y | seen by R1 |", "|---|---|---|---|---|---|---|"]
    for k, label in enumerate(labels):
        paper = TABLE1_PAPER.get(label)
        if paper is not None:
            rows.append(f"| {label} | paper | {paper[0]:.2f} | {paper[1]:.2f} | {paper[2]:.2f} | {paper[3]:.2f} | |")
        for cov in ("faithful", "corrected"):
            s = summary[cov]
            cells = [_pm(s["before_mean"][k][0], s["before_std"][k][0]), _pm(s["before_mean"][k][1], s["before_std"][k][1]),
                     _pm(s["after_mean"][k][0], s["after_std"][k][0]), _pm(s["after_mean"][k][1], s["after_std"][k][1])]
            seen = "own EKF" if label.endswith("(self)") else f"{100 * s['seen_share'][k]:.0f} % of steps"
            rows.append(f"| | ours, {cov} | " + " | ".join(cells) + f" | {seen} |")
    table = "\n".join([
        "# Table I: σ of robot 1's consensus blocks before and after one consensus (N = 4)", "",
        *rows, "",
        f"Ours: mean ± std over {seeds} seeds of the time average (steps {skip}..{int(duration * 10) - 1}) of √diag "
        "of robot 1's local covariance just before its consensus (the inverse of its round-0 information, eq. 4) "
        "and of the fused covariance after it, in a harness run of `table2_linear` cut to 4 linear robots "
        f"({duration:.0f} s, {rounds} rounds). `faithful`: the original's average-information covariance (what "
        "Table I was made with); `corrected`: ours, scaled by the component size. Noise convention: "
        f"`{runs[0]['noise_convention']}` (the original code's random covariances). The paper's row is one step.",
    ])
    fig = new_figure(1200, 500)
    axes = fig.subplots(1, 2, sharey=True)
    x = np.arange(len(labels))
    for ax, axis_name, axis in zip(axes, ("σ_x", "σ_y"), (0, 1), strict=True):
        width = 0.18
        paper_b = [TABLE1_PAPER.get(lbl, (math.nan,) * 4)[axis] for lbl in labels]
        paper_a = [TABLE1_PAPER.get(lbl, (math.nan,) * 4)[2 + axis] for lbl in labels]
        ax.bar(x - 1.5 * width, paper_b, width, color="tab:red", alpha=0.4, label="paper, before")
        ax.bar(x - 0.5 * width, paper_a, width, color="tab:red", label="paper, after")
        s = summary["faithful"]
        ax.bar(x + 0.5 * width, np.array(s["before_mean"])[:, axis], width, yerr=np.array(s["before_std"])[:, axis],
               color="tab:blue", alpha=0.4, capsize=2, label="ours (faithful), before")
        ax.bar(x + 1.5 * width, np.array(s["after_mean"])[:, axis], width, yerr=np.array(s["after_std"])[:, axis],
               color="tab:blue", capsize=2, label="ours (faithful), after")
        ax.set_xticks(x, labels)
        ax.set_title(f"{axis_name} of robot 1's blocks, before and after consensus")
        ax.grid(True, axis="y", alpha=0.3)
    axes[0].set_ylabel("σ [m]")
    axes[0].legend(fontsize=8)
    data = {"config": {"seeds": seeds, "duration_s": duration, "rounds": rounds, "skip_steps": skip, "tiny": tiny},
            "paper": TABLE1_PAPER, "labels": labels, "summary": summary, "runs": runs}
    return fig, table, data


# -- table2, table3 ---------------------------------------------------------------------------------------


def _table_task(text: str) -> dict:
    scenario = load_scenario_text(text)
    result = run_harness(scenario)
    return {"seed": scenario.seed, "metrics": result.metrics}


def experiment_table(name: str, seeds: int, tiny: bool, study: Study) -> tuple[Figure, str, dict]:
    scenario_name = TABLE_SCENARIOS[name]
    overrides = ({"end": {"kind": "duration", "duration_s": 1.0}, "consensus": {"rounds": 3, "warmup_rounds": 0}}
                 if tiny else None)
    runs = study.run(name, [scenario_run(_table_task, load_scenario(scenario_name, seed=s, overrides=overrides))
                            for s in range(seeds)])
    first = runs[0]["metrics"]
    ids = sorted(first["robots"], key=int)
    summary = {key: {i: _stats([r["metrics"]["robots"][i][key] for r in runs]) for i in ids} for key in METRIC_KEYS}
    safety = {
        "collisions_total": int(sum(r["metrics"]["collisions"] for r in runs)),
        "min_clearance_m": _stats([r["metrics"]["min_clearance_m"] for r in runs]),
        "time_to_encircle_s": _stats([r["metrics"]["time_to_encircle_s"] for r in runs]),
        "encircled_share": float(np.mean([r["metrics"]["time_to_encircle_s"] is not None for r in runs])),
    }
    paper = TABLE_PAPER[name]
    dynamics = [first["robots"][i]["dynamics"] for i in ids]
    rows = ["| | | " + " | ".join(f"R{i} ({d})" for i, d in zip(ids, dynamics, strict=True)) + " |",
            "|---|---|" + "---|" * len(ids)]
    for key in METRIC_KEYS:
        rows.append(f"| {METRIC_LABELS[key]} | paper | " + " | ".join(f"{v:+.3f}" if key.startswith("mu") else f"{v:.3f}"
                                                                 for v in paper[key]) + " |")
        fmt = "{:+.3f}" if key.startswith("mu") else "{:.3f}"
        rows.append("| | ours | " + " | ".join(_pm(*summary[key][i], fmt=fmt) for i in ids) + " |")
    tte = safety["time_to_encircle_s"]
    clearance = safety["min_clearance_m"]
    table = "\n".join([
        f"# {'Table II' if name == 'table2' else 'Table III'}: the paper's metrics, "
        f"{'five linear robots' if name == 'table2' else 'mixed team'} (`{scenario_name}`)", "",
        *rows, "",
        f"- ours: mean ± std over {len(runs)} seeds (0..{len(runs) - 1}) of harness runs of `{scenario_name}`"
        + (" (tiny: 1 s, 3 rounds)" if tiny else ""),
        f"- noise convention `{first['noise_convention']}`; metrics as the paper's tables: pairing "
        f"`{first['pairing']}`, distance over `{first['distance_filter']}` steps; spacing error with "
        "counter-clockwise gaps (eq. 23), not the original's shortest arcs",
        f"- collisions over all runs: {safety['collisions_total']}; minimum clearance {_pm(*clearance)} m; "
        f"time to encircle {_pm(*tte, fmt='{:.1f}')} s (reached in {100 * safety['encircled_share']:.0f} % of runs)",
    ])
    fig = new_figure(1200, 800)
    axes = fig.subplots(2, 2).ravel()
    x = np.arange(len(ids))
    for ax, key in zip(axes, METRIC_KEYS, strict=True):
        mean = np.array([summary[key][i][0] for i in ids])
        std = np.array([summary[key][i][1] for i in ids])
        per_seed = np.array([[r["metrics"]["robots"][i][key] if r["metrics"]["robots"][i][key] is not None
                              else np.nan for i in ids] for r in runs], dtype=float)
        for row in per_seed:
            ax.plot(x + 0.1, row, ".", color="tab:blue", alpha=0.3)
        ax.errorbar(x + 0.1, mean, yerr=std, fmt="o", color="tab:blue", capsize=4, label="ours: seeds, mean ± std")
        ax.plot(x - 0.1, paper[key], "s", color="tab:red", label="paper")
        ax.axhline(0.0, color="black", lw=0.5)
        ax.set_xticks(x, [f"R{i}\n{d}" for i, d in zip(ids, dynamics, strict=True)])
        ax.set_title(METRIC_LABELS[key])
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{'Table II' if name == 'table2' else 'Table III'} — {scenario_name}, {len(runs)} seeds")
    data = {"config": {"scenario": scenario_name, "seeds": seeds, "tiny": tiny, "overrides": overrides},
            "paper": paper, "summary": summary, "safety": safety, "runs": runs}
    return fig, table, data


# -- fig7 -------------------------------------------------------------------------------------------------


def fig7_path(case: Fig7Case) -> np.ndarray:
    """Return the positions after each step (S, 2), driven from the true state without a cell (docs/original_implementation.md §10.7)."""
    goal = np.array(FIG7_GOAL_M)
    kp = 1.0 / FIG7_DT_S
    x, heading = np.zeros(2), case.heading_rad
    path = []
    for _ in range(FIG7_MAX_STEPS):
        if np.linalg.norm(goal - x) < case.stop_within_m:
            break
        if case.dynamics == "linear":
            x = step_linear(x, linear_velocity(x, goal, case.max_speed_mps, kp), FIG7_DT_S)
        else:
            v, w = unicycle_velocity(x, heading, goal, case.max_speed_mps, FIG7_TURN_RATE_RADPS, kp, FIG7_DT_S,
                                     None, case.weighting)
            x, heading = step_unicycle(x, heading, v, w, FIG7_DT_S)
        path.append(x)
    return np.array(path).reshape(-1, 2)


def _fig7_task(case: Fig7Case) -> dict:
    path = fig7_path(case)
    full = np.vstack([np.zeros(2), path])
    length = float(np.linalg.norm(np.diff(full, axis=0), axis=1).sum())
    first = path[: len(case.ref_first_m)]
    return {"case": asdict(case), "path_m": path.tolist(), "steps": len(path), "length_m": length,
            "min_y_m": float(path[:, 1].min()),
            "first_error_m": float(np.max(np.abs(first - np.array(case.ref_first_m))))}


def experiment_fig7(seeds: int, tiny: bool, study: Study) -> tuple[Figure, str, dict]:
    specs = [RunSpec(_fig7_task, case, "fig7-" + case.name.split(" (")[0].replace(" ", "-"), None,
                     json.dumps(asdict(case), sort_keys=True)) for case in FIG7_CASES]
    results = study.run("fig7", specs, default_jobs=1)  # microseconds each: no pool
    rows = ["| case | v_max [m/s] | θ₀ [rad] | steps: paper / ours | path length [m]: paper / ours | "
            "first positions: max deviation from the paper's [m] |", "|---|---|---|---|---|---|"]
    for r in results:
        c = r["case"]
        theta = "–" if c["dynamics"] == "linear" else f"{c['heading_rad']:+.3f}"
        rows.append(f"| {c['name']} | {c['max_speed_mps']:.2f} | {theta} | {c['ref_steps']} / {r['steps']} | "
                    f"{c['ref_length_m']:.2f} / {r['length_m']:.2f} | {r['first_error_m']:.4f} |")
    unweighted = next(r for r in results if r["case"]["weighting"] == "none")
    table = "\n".join([
        "# Fig. 7: linear and unicycle trajectories to a goal", "",
        *rows, "",
        f"Start (0, 0), goal {FIG7_GOAL_M}, dt {FIG7_DT_S} s, ω_max {FIG7_TURN_RATE_RADPS} rad/s, the controller of "
        "eq. 18–22 on the true state without a cell, integrated with the world's dynamics (eq. 1–2) without noise. "
        "Paper values: the published Fig. 7 paths as re-simulated from the original rule in docs/original_implementation.md §10.7 "
        f"(the figure has no numbers). 7b's unweighted path swings down to y = {unweighted['min_y_m']:.2f} m "
        "(paper −5.14 m). Deterministic: "
        "no noise reaches these paths, so seeds do not apply (one run, std 0). Noise convention: none.",
    ])
    fig = new_figure(1200, 600)
    left, right = fig.subplots(1, 2)
    colours = {"7a blue (unicycle)": "tab:blue", "7a black (unicycle)": "black", "7a red (linear)": "tab:red",
               "7b unweighted (unicycle)": "tab:purple", "7b weighted (unicycle)": "tab:green"}
    for r in results:
        c = r["case"]
        ax = left if c["name"].startswith("7a") else right
        path = np.vstack([np.zeros(2), np.array(r["path_m"])])
        ax.plot(path[:, 0], path[:, 1], ".-", color=colours[c["name"]], label=f"{c['name']}: {r['steps']} steps")
        if c["dynamics"] == "unicycle":
            d = 0.8 * np.array([math.cos(c["heading_rad"]), math.sin(c["heading_rad"])])
            ax.annotate("", xy=d, xytext=(0, 0), arrowprops={"arrowstyle": "->", "color": colours[c["name"]]})
    for ax, title in ((left, "Fig. 7a: v_max 13.89 m/s"), (right, "Fig. 7b: v_max 9.72 m/s, with and without cos γ")):
        ax.plot(*FIG7_GOAL_M, "*", color="orange", ms=14, label="goal")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.set_title(title)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.legend(fontsize=8)
    data = {"config": {"goal_m": FIG7_GOAL_M, "dt_s": FIG7_DT_S, "max_steps": FIG7_MAX_STEPS, "tiny": tiny},
            "results": results}
    return fig, table, data


# -- loss -------------------------------------------------------------------------------------------------


def _loss_task(text: str) -> dict:
    scenario = load_scenario_text(text)
    seed, loss = scenario.seed, scenario.radio.packet_loss
    result = run_harness(scenario)
    m = result.metrics
    robots = m["robots"].values()

    def mean_abs(key: str) -> float | None:
        values = [abs(r[key]) for r in robots if r[key] is not None and math.isfinite(r[key])]
        return float(np.mean(values)) if values else None

    # Target error: ‖T̂_i(t_k) − T(t_k)‖ over every robot-step once the robot holds a finite estimate.
    error = np.linalg.norm(result.target_estimates_m - result.target_m[:-1, None, :], axis=2)
    error = error[np.isfinite(error)]
    return {"seed": seed, "packet_loss": loss, "collisions": m["collisions"],
            "mean_abs_mu_distance_m": mean_abs("mu_distance"), "mean_sigma_distance_m": mean_abs("sigma_distance"),
            "mean_abs_mu_angle_rad": mean_abs("mu_angle"), "mean_sigma_angle_rad": mean_abs("sigma_angle"),
            "time_to_encircle_s": m["time_to_encircle_s"], "min_clearance_m": m["min_clearance_m"],
            "target_error_median_m": float(np.median(error)) if error.size else None,
            "target_error_p95_m": float(np.percentile(error, 95)) if error.size else None,
            "steps": m["steps"], "noise_convention": m["noise_convention"]}


LOSS_COLUMNS = (  # key, label, format
    ("mean_abs_mu_distance_m", "mean |μ_distance| [m]", "{:.3f}"),
    ("mean_abs_mu_angle_rad", "mean |μ_angle| [rad]", "{:.3f}"),
    ("mean_sigma_angle_rad", "mean σ_angle [rad]", "{:.3f}"),
    ("time_to_encircle_s", "time to encircle [s]", "{:.1f}"),
    ("min_clearance_m", "min clearance [m]", "{:.2f}"),
    ("target_error_median_m", "target error, median [m]", "{:.3f}"),
    ("target_error_p95_m", "target error, 95th pct [m]", "{:.3f}"),
)


def experiment_loss(seeds: int, tiny: bool, study: Study) -> tuple[Figure, str, dict]:
    overrides = ({"end": {"kind": "duration", "duration_s": 1.0}, "consensus": {"rounds": 3, "warmup_rounds": 0}}
                 if tiny else None)
    specs = [scenario_run(_loss_task, load_scenario(LOSS_SCENARIO, seed=s,
                                                    overrides={**(overrides or {}), "radio": {"packet_loss": loss}}),
                          f"loss{loss:g}") for loss in LOSS_LEVELS for s in range(seeds)]
    runs = study.run("loss", specs)
    summary: dict = {}
    for loss in LOSS_LEVELS:
        mine = [r for r in runs if r["packet_loss"] == loss]
        row = {key: _stats([r[key] for r in mine]) for key, _, _ in LOSS_COLUMNS}
        row["collisions_total"] = int(sum(r["collisions"] for r in mine))
        row["encircled_share"] = float(np.mean([r["time_to_encircle_s"] is not None for r in mine]))
        summary[f"{loss:g}"] = row
    header = "| packet loss | collisions | " + " | ".join(label for _, label, _ in LOSS_COLUMNS) + " | encircled |"
    rows = [header, "|---" * (len(LOSS_COLUMNS) + 3) + "|"]
    for loss in LOSS_LEVELS:
        row = summary[f"{loss:g}"]
        cells = [_pm(*row[key], fmt=fmt) for key, _, fmt in LOSS_COLUMNS]
        rows.append(f"| {100 * loss:.0f} % | {row['collisions_total']} | " + " | ".join(cells)
                    + f" | {100 * row['encircled_share']:.0f} % |")
    table = "\n".join([
        f"# Radio packet loss: how the metrics degrade (`{LOSS_SCENARIO}`)", "",
        *rows, "",
        f"Ours: mean ± std over {seeds} seeds (0..{seeds - 1}) of harness runs of `{LOSS_SCENARIO}`"
        + (" (tiny: 1 s, 3 rounds)" if tiny else "") + " with `radio.packet_loss` set: each directed link is "
        "down for a whole step with that probability. Per run: |μ| and σ averaged over the robots, time to "
        "encircle over the runs that reached it, minimum clearance over the run, the target error "
        "‖T̂ − T‖ over every robot-step. No paper values: the paper has no packet loss. "
        f"Noise convention: `{runs[0]['noise_convention']}`.",
    ])
    fig = new_figure(1200, 800)
    axes = fig.subplots(2, 3).ravel()
    x = 100 * np.array(LOSS_LEVELS)
    for ax, (key, label, _) in zip(axes, [c for c in LOSS_COLUMNS if c[0] != "target_error_p95_m"], strict=True):
        per_seed = np.array([[r[key] if r[key] is not None else np.nan for r in runs if r["packet_loss"] == loss]
                             for loss in LOSS_LEVELS], dtype=float)  # (levels, seeds)
        for column in per_seed.T:
            ax.plot(x, column, ".", color="tab:blue", alpha=0.3)
        mean = np.array([summary[f"{loss:g}"][key][0] for loss in LOSS_LEVELS])
        std = np.array([summary[f"{loss:g}"][key][1] for loss in LOSS_LEVELS])
        ax.errorbar(x, mean, yerr=std, fmt="o-", color="tab:blue", capsize=4)
        ax.set_xticks(x)
        ax.set_xlabel("packet loss [%]")
        ax.set_title(label)
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"packet loss — {LOSS_SCENARIO}, {seeds} seeds per level (ours; the paper has no packet loss)")
    data = {"config": {"scenario": LOSS_SCENARIO, "levels": LOSS_LEVELS, "seeds": seeds, "tiny": tiny,
                       "overrides": overrides},
            "summary": summary, "runs": runs}
    return fig, table, data


# -- entry point -------------------------------------------------------------------------------------------


def run_experiment(name: str, seeds: int | None = None, jobs: int | None = None, out: Path = Path("results"),
                   tiny: bool = False, progress: bool = True, resume: bool = True,
                   detection_bound: bool = True, cluster: str | None = None, fresh: bool = False,
                   command: str | None = None, study: Study | None = None,
                   connect_timeout_s: float = 10.0) -> Path:
    """Run one experiment (or ``all``) and write its figure, table and data; return the (last) folder.

    Runs already recorded under ``out`` with the same key are read back unless ``fresh`` (or
    ``resume`` is False); ``cluster``: a Dask scheduler's address to run the runs on instead of
    ``jobs`` local processes; ``command``: the command line the provenance names.
    """
    if name != "all" and name != "safety" and name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; expected one of {', '.join(EXPERIMENTS)}, safety or all")
    if study is None:
        with Study(out, jobs, cluster, fresh=fresh or not resume, progress=progress,
                   connect_timeout_s=connect_timeout_s, command=command_line(None) if command is None else command
                   ) as own:
            return run_experiment(name, seeds, jobs, out, tiny, progress, resume, detection_bound, study=own)
    if name == "all":
        folder = Path(out)
        for each in EXPERIMENTS:
            folder = run_experiment(each, seeds, jobs, out, tiny, progress, study=study)
        return folder
    study.begin()
    if name == "safety":
        from .safety import experiment_safety

        return experiment_safety(seeds, jobs, out, tiny, progress, detection_bound=detection_bound, study=study)
    n_seeds = seeds if seeds is not None else (2 if tiny else DEFAULT_SEEDS[name])
    if n_seeds < 1:
        raise ValueError(f"seeds must be ≥ 1, got {n_seeds}")
    if name in TABLE_SCENARIOS:
        fig, table, data = experiment_table(name, n_seeds, tiny, study)
    else:
        fig, table, data = {"fig5": experiment_fig5, "table1": experiment_table1, "fig7": experiment_fig7,
                            "loss": experiment_loss}[name](n_seeds, tiny, study)
    folder = Path(out) / name
    return _write(folder, name, fig, table, data, study.provenance(Path(out), jobs=os.cpu_count() or 1))
