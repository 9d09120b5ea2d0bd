"""``encircle results tables`` and ``encircle results check``: the docs' numbers from the results files.

``tables`` rewrites every block ``<!-- results:NAME -->...<!-- /results -->`` of README.md and
docs/*.md with what ``BLOCKS[NAME]`` makes of the results files, so no number in those blocks
is typed by hand (``--check``: change nothing, exit 1 if a block is out of date).

``check`` lists every committed result whose code changed after it was made. An experiment's
code is decided from ``experiments.SOURCES``: the modules its runs call, every project module
they import (followed transitively through their import statements, read with ``ast``), the
module that defines the experiment and, for the scenario experiments, the packaged scenarios.
A result is stale when the last commit touching those paths (``git log -1 -- PATHS``) is not an
ancestor of the result's commit (``git merge-base --is-ancestor``), when it was made with
uncommitted changes to those paths, or when it records no commit at all.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from .provenance import PACKAGES, package_dir, repo_root

BLOCK = re.compile(r"(<!-- results:(?P<name>[a-z0-9-]+) -->)(?P<body>.*?)(<!-- /results -->)", re.S)
RESULT_FILES = {"fig5": "fig5/fig5.json", "table1": "table1/table1.json", "table2": "table2/table2.json",
                "table3": "table3/table3.json", "fig7": "fig7/fig7.json", "loss": "loss/loss.json",
                "safety": "safety/safety.json", "bench": "bench/bench.json",
                "soak": "soak/soak.json", "benchmark": "benchmark/benchmark.json"}
OWN_SOURCES = {"bench": (("encircle_lab.bench",), "encircle_lab.bench", True),
               "soak": (("encircle_lab.launcher", "encircle_world.world_node", "encircle_agent.robot_node"),
                        "encircle_lab.soak", True)}
"""Results made by a command other than ``experiment`` (``bench --json results/bench/bench.json``)."""
DOC_FILES = ("README.md", "docs/*.md")


def load(results: Path, name: str) -> dict:
    """Return one experiment's results file."""
    return json.loads((Path(results) / RESULT_FILES[name]).read_text())


def num(value: float | None, fmt: str = "{:.3f}") -> str:
    """Return ``value`` formatted with a typographic minus; – for none."""
    if value is None or not math.isfinite(value):
        return "–"
    return fmt.format(value).replace("-", "−")


def pm(pair, fmt: str = "{:.3f}", std_fmt: str = "{:.3f}") -> str:
    mean, std = pair
    return "–" if mean is None else f"{num(mean, fmt)} ± {num(std, std_fmt)}"


def made(data: dict) -> str:
    """Return ``commit abc12345, 2026-12-18`` from a results file's provenance, or that it has none."""
    p = data.get("provenance")
    if not p:
        return "not recorded"
    commit = (p.get("commit") or "unknown")[:8] + ("" if p.get("clean") else "+dirty")
    return f"`{commit}`, {p['date_utc'][:10]}"


# -- the blocks ------------------------------------------------------------------------------------------

GLANCE = (  # name or None, figures, what, details
    (None, "`results/demo/scene.png`, `results/demo/animation.gif`", "the default scenario, seed 1: the scene and the run",
     "`results/demo/metrics.md`"),
    (None, "`results/demo/cell_construction.png`", "one robot's safe cell built step by step (Fig. 6)", ""),
    ("fig5", "`results/fig5/fig5.png`", "robot 1's target error against N (Fig. 5)", "`results/fig5/fig5.md`"),
    ("table1", "`results/table1/table1.png`", "σ before and after one consensus (Table I)", "`results/table1/table1.md`"),
    ("table2", "`results/table2/table2.png`", "per-robot distance and spacing errors (Table II)",
     "`results/table2/table2.md`"),
    ("table3", "`results/table3/table3.png`", "the same, mixed team (Table III)", "`results/table3/table3.md`"),
    ("fig7", "`results/fig7/fig7.png`", "linear and unicycle paths to a goal (Fig. 7)", "`results/fig7/fig7.md`"),
    ("safety", "`results/safety/safety.png`", "clearances over every shipped scenario, both noise conventions",
     "`results/safety/summary.md`"),
    ("loss", "`results/loss/loss.png`", "fusion and formation under radio packet loss", "`results/loss/loss.md`"),
    ("benchmark", "`results/benchmark/benchmark.md`", "the scoreboard of generated scenes, both noise conventions",
     "[docs/benchmark.md](docs/benchmark.md)"),
)


def block_glance(results: Path) -> str:
    rows = ["| figure | what | runs | made at | details |", "|---|---|---|---|---|"]
    for name, figures, what, details in GLANCE:
        if name is None:
            rows.append(f"| {figures} | {what} | 1 | | {details} |")
            continue
        data = load(results, name)
        runs = len(data.get("runs") or data.get("results") or [])
        rows.append(f"| {figures} | {what} | {runs} | {made(data)} | {details} |")
    return "\n".join(rows)


def _collisions(n: int, none: str) -> str:
    """Return "1 collision", "n collisions", or ``none`` for 0."""
    return none if n == 0 else f"{n} collision{'' if n == 1 else 's'}"


def block_safety_headline(results: Path) -> str:
    s = load(results, "safety")["summary"]
    found = _collisions(s["collisions_total"], "no collision")
    return (f"The committed safety sweep ([docs/safety.md](docs/safety.md)) had {found} in {s['runs']} runs of the "
            "shipped scenarios and generated scenes under both noise conventions; that is evidence over those runs, "
            "not a proof.")


FIG5_COLUMNS = (1, 2, 4, 7, 10, 15)


def block_fig5(results: Path) -> str:
    d = load(results, "fig5")
    ref = d["summary"]["reference"]
    head = (f"**Fig. 5** — robot 1's target error against N, {d['config']['seeds']} seeds, "
            f"{d['config']['steps']}-step path:\n![](../results/fig5/fig5.png)\n")
    rows = ["| N | " + " | ".join(str(n) for n in FIG5_COLUMNS) + " |", "|---" * (len(FIG5_COLUMNS) + 1) + "|",
            "| paper [m] | " + " | ".join(num(d["paper_mean_m"][n - 1]) for n in FIG5_COLUMNS) + " |",
            "| ours [m] | " + " | ".join(pm((ref["mean_m"][n - 1], ref["std_m"][n - 1])) for n in FIG5_COLUMNS) + " |"]
    return head + "\n" + "\n".join(rows)


def block_table1(results: Path) -> str:
    d = load(results, "table1")
    c, s = d["config"], d["summary"]["faithful"]
    head = (f"**Table I** — robot 1's blocks, σ_x before → after consensus, N = 4 (faithful covariance, mean\n"
            f"over steps {c['skip_steps']}–{int(round(c['duration_s'] * 10)) - 1}, {c['seeds']} seeds; the corrected "
            "covariance gives half these \"after\" values):\n![](../results/table1/table1.png)\n")
    labels = d["labels"]
    rows = ["| | " + " | ".join(labels) + " |", "|---" * (len(labels) + 1) + "|",
            "| paper σ_x | " + " | ".join(f"{num(d['paper'][lb][0], '{:.2f}')} → {num(d['paper'][lb][2], '{:.2f}')}"
                                         for lb in labels) + " |",
            "| ours σ_x | " + " | ".join(f"{num(s['before_mean'][k][0], '{:.2f}')} → {num(s['after_mean'][k][0], '{:.2f}')}"
                                        for k in range(len(labels))) + " |"]
    return head + "\n" + "\n".join(rows)


def _metric_rows(d: dict, keys: tuple[str, ...], fmt: str, std_fmt: str) -> list[str]:
    from .experiments import METRIC_LABELS

    ids = sorted(d["summary"]["mu_distance"], key=int)
    rows = ["| | " + " | ".join(f"R{i}" for i in ids) + " |", "|---" * (len(ids) + 1) + "|"]
    for key in keys:
        signed = "{:+" + fmt[2:] if key.startswith("mu") else fmt
        rows.append(f"| {METRIC_LABELS[key]} paper | " + " | ".join(num(v, "{:.3f}") for v in d["paper"][key]) + " |")
        rows.append(f"| {METRIC_LABELS[key]} ours | "
                    + " | ".join(pm(d["summary"][key][i], signed, std_fmt) for i in ids) + " |")
    return rows


def block_table2(results: Path) -> str:
    d = load(results, "table2")
    head = (f"**Table II** — five linear robots, {d['config']['seeds']} seeds "
            "([`results/table2/table2.md`](../results/table2/table2.md)):\n"
            "![](../results/table2/table2.png)\n")
    return head + "\n" + block_table2_rows(results)


def block_table2_rows(results: Path) -> str:
    """Return every row of Table II, the paper's beside ours (for README, no figure)."""
    from .experiments import METRIC_KEYS

    return "\n".join(_metric_rows(load(results, "table2"), METRIC_KEYS, "{:.3f}", "{:.3f}"))


def block_table3(results: Path) -> str:
    d = load(results, "table3")
    robots = d["runs"][0]["metrics"]["robots"]  # the team as run: table3_mixed changed R3 to linear
    kinds = {k: [f"R{i}" for i in sorted(robots, key=int) if robots[i]["dynamics"] == k] for k in ("linear", "unicycle")}
    team = "; ".join(f"{_span(names)} {kind}{'s' if kind == 'unicycle' else ''}" for kind, names in kinds.items() if names)
    head = (f"**Table III** — {team}, {d['config']['seeds']} seeds:\n"
            "![](../results/table3/table3.png)\n")
    return head + "\n" + block_table3_rows(results)


def block_table3_rows(results: Path) -> str:
    """Return every row of Table III, the paper's beside ours (for README, no figure)."""
    from .experiments import METRIC_KEYS

    return "\n".join(_metric_rows(load(results, "table3"), METRIC_KEYS, "{:.2f}", "{:.2f}"))


def _span(names: list[str]) -> str:
    """Return "R1, R2" for two names, "R3–R5" for three or more consecutive ones."""
    return f"{names[0]}–{names[-1]}" if len(names) >= 3 else ", ".join(names)


def block_tables_safety(results: Path) -> str:
    t2, t3 = load(results, "table2")["safety"], load(results, "table3")["safety"]
    found = ("No collisions in any of these runs" if t2["collisions_total"] + t3["collisions_total"] == 0 else
             f"Collisions: {t2['collisions_total']} in Table II's runs, {t3['collisions_total']} in Table III's")
    return (f"{found}; minimum clearance {pm(t2['min_clearance_m'], '{:.2f}', '{:.2f}')} m in Table II and\n"
            f"{pm(t3['min_clearance_m'], '{:.2f}', '{:.2f}')} m in Table III; the team fully encircles in "
            f"{100 * t2['encircled_share']:.0f} % and {100 * t3['encircled_share']:.0f} % of the runs.")


def block_fig7(results: Path) -> str:
    d = load(results, "fig7")
    rows = ["| case | steps: paper / ours | path length [m]: paper / ours | first positions: max deviation [m] |"
            " lowest y [m] |", "|---|---|---|---|---|"]
    for r in d["results"]:
        c = r["case"]
        rows.append(f"| {c['name']} | {c['ref_steps']} / {r['steps']} | {num(c['ref_length_m'], '{:.2f}')} / "
                    f"{num(r['length_m'], '{:.2f}')} | {num(r['first_error_m'], '{:.4f}')} | "
                    f"{num(r['min_y_m'], '{:.2f}')} |")
    return ("**Fig. 7** — our paths against the paper's, as re-simulated from the original rule:\n"
            "![](../results/fig7/fig7.png)\n\n" + "\n".join(rows))


def block_loss(results: Path) -> str:
    from .experiments import LOSS_COLUMNS

    d = load(results, "loss")
    rows = ["| packet loss | collisions | " + " | ".join(label.replace("|", "\\|") for _, label, _ in LOSS_COLUMNS)
            + " | encircled |", "|---" * (len(LOSS_COLUMNS) + 3) + "|"]
    for level in d["config"]["levels"]:
        row = d["summary"][f"{level:g}"]
        rows.append(f"| {100 * level:.0f} % | {row['collisions_total']} | "
                    + " | ".join(pm(row[key], fmt) for key, _, fmt in LOSS_COLUMNS)
                    + f" | {100 * row['encircled_share']:.0f} % |")
    return (f"`./scripts/encircle experiment loss --seeds {d['config']['seeds']}` (`results/loss/`): harness runs\n"
            f"of `{d['config']['scenario']}` ({d['runs'][0]['steps']} steps), {d['config']['seeds']} seeds per level, "
            "mean ± std over seeds:\n"
            "![](../results/loss/loss.png)\n\n" + "\n".join(rows))


def _safety_groups(d: dict) -> dict:
    out = {}
    for conv in d["config"]["conventions"]:
        groups = [by[conv] for by in d["summary"]["per_scenario"].values() if conv in by]
        out[conv] = (sum(g["runs"] for g in groups), sum(g["runs_with_collisions"] for g in groups))
    return out


def block_safety_intro(results: Path) -> str:
    d = load(results, "safety")
    c, s = d["config"], d["summary"]
    steps = f"{s['robot_steps']:,}".replace(",", " ")
    return f"({s['runs']} runs, {steps} robot-steps; {c['wall_s'] / 60:.0f} min wall with {c['jobs']} worker processes)"


def block_safety(results: Path) -> str:
    d = load(results, "safety")
    s, groups = d["summary"], _safety_groups(d)
    rows = ["| noise | collisions (runs with any) | robot–robot min / p1 / p50 [m] | "
            "robot–obstacle min / p1 / p50 [m] | robot–target min / p1 / p50 [m] |", "|---|---|---|---|---|"]
    for conv in d["config"]["conventions"]:
        k = s["per_convention"][conv]
        cells = [" / ".join(num(k["classes"][c][key], "{:.2f}") for key in ("min_m", "p1_m", "p50_m"))
                 for c in ("robot_robot", "robot_obstacle", "robot_target")]
        runs, hit = groups[conv]
        rows.append(f"| `{conv}` | **{k['collisions']}** ({hit} of {runs}) | " + " | ".join(cells) + " |")
    total = s["collisions_total"]
    headline = f"**{_collisions(total, 'Zero collisions')} in {s['runs']} runs**"
    pc = s["per_convention"]

    def smallest(cls: str) -> str:
        return num(min(pc[c]["classes"][cls]["min_m"] for c in pc if pc[c]["classes"][cls]["min_m"] is not None),
                   "{:.2f}")

    medians = {c: " / ".join(num(pc[c]["classes"][cls]["median_run_min_m"], "{:.2f}")
                             for cls in ("robot_robot", "robot_obstacle", "robot_target"))
               for c in d["config"]["conventions"]}
    text = (f"{headline}, under both noise conventions (per scenario in\n[`summary.md`](../results/safety/summary.md)). "
            f"The smallest clearance of any robot-step is {smallest('robot_robot')} m\nbetween robots, "
            f"{smallest('robot_obstacle')} m to an obstacle and {smallest('robot_target')} m to the target; the "
            "median over runs of each\nrun's smallest is " + " and ".join(f"{m} m (`{c}`)" for c, m in medians.items())
            + ".")
    return "\n".join(rows) + "\n\n" + text


def block_benchmark(results: Path) -> str:
    """Return the generated scenes' scoreboard (``experiment benchmark``), with where it was made."""
    from .scene_benchmark import scoreboard_table

    data = load(results, "benchmark")
    rows = [line for line in scoreboard_table(data).splitlines() if line.startswith("|")]
    return ("\n".join(rows) + f"\n\nScenes 0..{data['config']['seeds'] - 1}, each under both noise conventions "
            f"({made(data)}; per-scene contacts in `results/benchmark/benchmark.md`).")


def block_soak(results: Path) -> str:
    """Return the soak's samples every five minutes and its verdict (``soak --out``'s soak.json)."""
    data = load(results, "soak")
    samples = data["samples"]
    names = sorted(samples[0]["rss_mb"], key=lambda n: (n != "launcher", n != "world", n))
    rows = ["| minute | step | steps/s | recorded msgs/s | " + " | ".join(f"{n} RSS [MB]" for n in names) + " |",
            "|---" * (4 + len(names)) + "|"]
    marks = [s for s in samples if round(s["t_s"] / 60) % 5 == 0 or s is samples[-1]]
    for s in marks:
        rows.append(f"| {s['t_s'] / 60:.0f} | {s['steps']} | {s['steps_per_s']:.2f} | {s['messages_per_s']:.0f} | "
                    + " | ".join(f"{s['rss_mb'][n]:.1f}" for n in names) + " |")
    c = data["config"]
    base = next((s for s in samples if s["t_s"] >= 60 * c["warmup_min"]), samples[0])
    last = samples[-1]
    growth = max(names, key=lambda n: (last["rss_mb"][n] - base["rss_mb"][n]) / base["rss_mb"][n])
    verdict = "passed" if not data["problems"] else "failed: " + "; ".join(data["problems"])
    return ("\n".join(rows) + f"\n\n{c['minutes']:g} minutes of `{c['scenario']}`, judged from minute "
            f"{c['warmup_min']:g} (the sample at {base['t_s'] / 60:.0f} min): {verdict}; the largest growth "
            f"is the {growth}'s, {base['rss_mb'][growth]:.1f} → {last['rss_mb'][growth]:.1f} MB "
            f"({made(data)})." + (f" It was {c['note']}." if c.get("note") else ""))


def block_bench(results: Path) -> str:
    """Return the benchmark's cases as a table (``bench --json``), with where it was made."""
    data = load(results, "bench")
    rows = ["| layout | method | N | steps/s | compute [ms] | EKF | consensus | cell | planning | control | "
            "target error [m] | MiB/process |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in data["cases"]:
        stage = c["stage_ms"]
        rows.append(f"| {c['layout']} | {c['method']} | {c['robots']} | {num(c['steps_per_s'], '{:.1f}')} | "
                    f"{num(c['compute_ms_median'], '{:.2f}')} | "
                    + " | ".join(num(stage[k], "{:.2f}") for k in ("ekf", "consensus", "cell", "planning", "control"))
                    + f" | {num(c.get('target_error_m'), '{:.4f}')} | {num(c['memory_mb'], '{:.0f}')} |")
    m = data["machine"]
    return ("\n".join(rows) + f"\n\n{m['cpu']}, {m['cores']} cores, {m['executor']}; made at {made(data)} "
            "(`results/bench/bench.json`, with the versions in its provenance).")


BLOCKS: dict[str, Callable[[Path], str]] = {
    "glance": block_glance, "safety-headline": block_safety_headline, "fig5": block_fig5, "table1": block_table1,
    "table2": block_table2, "table3": block_table3, "tables-safety": block_tables_safety, "fig7": block_fig7,
    "table2-rows": block_table2_rows, "table3-rows": block_table3_rows,
    "loss": block_loss, "safety-intro": block_safety_intro, "safety": block_safety, "bench": block_bench, "soak": block_soak, "benchmark": block_benchmark,
}
BLOCK_SOURCES = {"glance": tuple(n for n, *_ in GLANCE if n), "safety-headline": ("safety",),
                 "tables-safety": ("table2", "table3"), "safety-intro": ("safety",),
                 "table2-rows": ("table2",), "table3-rows": ("table3",)}
"""The results files each block reads (by default the one of its own name)."""


def doc_files(root: Path) -> list[Path]:
    files: list[Path] = []
    for pattern in DOC_FILES:
        files += sorted(root.glob(pattern))
    return files


def rewrite(text: str, results: Path) -> str:
    """Return ``text`` with every results block regenerated (the body keeps its leading/trailing newlines)."""
    def one(m: re.Match) -> str:
        name, body = m.group("name"), m.group("body")
        if name not in BLOCKS:
            raise ValueError(f"unknown results block {name!r}; known: {', '.join(BLOCKS)}")
        new = BLOCKS[name](results)
        if body.startswith("\n"):
            new = "\n" + new + "\n"
        return m.group(1) + new + m.group(4)

    return BLOCK.sub(one, text)


def blocks(text: str) -> list[tuple[str, str]]:
    """Return ``(name, body)`` of every results block in ``text``."""
    return [(m.group("name"), m.group("body")) for m in BLOCK.finditer(text)]


# -- staleness -------------------------------------------------------------------------------------------


def _module_file(module: str) -> Path | None:
    top, _, rest = module.partition(".")
    if top not in PACKAGES:
        return None
    base = package_dir(top).joinpath(*rest.split(".")) if rest else package_dir(top)
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def import_closure(modules) -> set[Path]:
    """Return the files of ``modules`` and of every project module they import, transitively."""
    seen: set[Path] = set()
    todo = list(modules)
    while todo:
        module = todo.pop()
        path = _module_file(module)
        if path is None or path in seen:
            continue
        seen.add(path)
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        parts = module.split(".")
        for top in range(1, len(parts)):  # a package's __init__ runs when its module is imported
            todo.append(".".join(parts[:top]))
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                todo += [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    anchor = package.split(".")
                    anchor = anchor[: len(anchor) - node.level + 1]
                    base = ".".join(anchor + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                todo.append(base)
                todo += [f"{base}.{a.name}" for a in node.names]  # names that are submodules
    return seen


def dependency_paths(name: str, root: Path) -> list[str]:
    """Return the repository paths one experiment's results depend on (module docstring)."""
    from .experiments import SOURCES

    modules, own, scenarios = OWN_SOURCES[name] if name in OWN_SOURCES else SOURCES[name]
    files = import_closure(modules) | {_module_file(own)}
    paths = {f.resolve().relative_to(root.resolve()).as_posix() for f in files if f is not None}
    if scenarios:
        paths.add((package_dir("encircle_msgs_py") / "scenarios").resolve().relative_to(root.resolve()).as_posix())
    return sorted(paths)


def _git(root: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=60)


def stale_results(root: Path, results: Path) -> list[str]:
    """Return one line per results file that is older than its code (or says nothing of its commit)."""
    lines = []
    for name, rel in RESULT_FILES.items():
        path = Path(results) / rel
        if not path.is_file():
            continue
        shown = path.resolve().relative_to(root.resolve()) if path.resolve().is_relative_to(root.resolve()) else path
        p = json.loads(path.read_text()).get("provenance") or {}
        deps = dependency_paths(name, root)
        last = _git(root, "log", "-1", "--format=%H %cs %s", "--", *deps).stdout.strip()
        last_commit, _, last_what = last.partition(" ")
        last_what = last_what if len(last_what) <= 72 else last_what[:71] + "…"
        commit = p.get("commit")
        if not commit:
            lines.append(f"{shown}: records no commit (made before results recorded their provenance); its code "
                         f"last changed in {last_commit[:8]} {last_what}")
            continue
        if p.get("clean") is False:
            dirty = [d for d in p.get("dirty_paths", []) if any(d == x or d.startswith(x + "/") for x in deps)]
            if dirty:
                lines.append(f"{shown}: made at {commit[:8]} with uncommitted changes to {', '.join(dirty)}")
                continue
        if not last_commit:
            continue
        check = _git(root, "merge-base", "--is-ancestor", last_commit, commit)
        if check.returncode == 1:
            lines.append(f"{shown}: made at {commit[:8]}; its code changed since in {last_commit[:8]} {last_what}")
        elif check.returncode != 0:
            lines.append(f"{shown}: made at {commit[:8]}, a commit this repository does not have")
    return lines


# -- command ---------------------------------------------------------------------------------------------


def main_from_args(args: argparse.Namespace) -> int:
    root = Path(args.root) if args.root else (repo_root() or Path.cwd())
    results = Path(args.results) if args.results else root / "results"
    if args.results_command == "check":
        lines = stale_results(root, results)
        for line in lines:
            print(line)
        print(f"{len(lines)} of {sum((results / r).is_file() for r in RESULT_FILES.values())} results older than "
              "their code" if lines else "every result is as new as its code")
        return 1 if lines else 0
    changed = []
    for path in doc_files(root):
        text = path.read_text()
        try:
            new = rewrite(text, results)
        except (OSError, KeyError, ValueError) as err:
            print(f"encircle results tables: {path}: {err}", file=sys.stderr)
            return 2
        if new != text:
            changed.append(path)
            if not args.check:
                path.write_text(new)
    for path in changed:
        print(f"{'out of date' if args.check else 'rewrote'}: {path.relative_to(root)}")
    return 1 if (args.check and changed) else 0
