"""``encircle bench``: steps per second, time per stage, rounds, bytes and memory, against the raw floor.

For each team size N (the first N robots of ``crowded``) and each consensus method (``mdw``, the
paper's 50 averaging rounds, and ``flooding``, exact, stopping from local information) it runs

* ``harness``: every core in this process (the in-process lockstep);
* ``ros_one``: the world node and all robot nodes in one process (one executor);
* ``ros_procs``: the world node and one process per robot (the deployed layout);

and, for each ROS layout, the raw rclpy round barrier (``round_floor_node``) with the same packet size,
team and process layout, measured in the same run. Per case it reports steps/s and the
real-time factor (steps/s · dt), the median time per robot-step of each stage (EKF, consensus,
cell, planning, control, messaging), consensus rounds and payload bytes per step, memory per
process, and for ROS the messaging time per step over the floor's time for as many rounds, and
the deliveries per robot-step by kind (``DELIVERY_KINDS``: what the subscriptions were handed).
``--scale`` adds ``crowded`` with 50 robots run to its end (ROS with several robots per process,
and the harness).

Definitions. Step 0 (the warm-up rounds) is left out of every rate. A robot-step's messaging
time is the wall time of its consensus phase (first packet sent → last round absorbed) minus
its own consensus computation: encoding, publishing, DDS, decoding and waiting for the slowest
neighbour, i.e. what the floor measures plus the codecs. The ROS stage times are CPU time
(``time.thread_time``: 15 processes share 2 cores, so wall time would mostly count the others),
the harness's wall time. Bytes are the serialised packets (CDR, as published) summed over the
team. Two floors run per ROS layout: ``plain`` (typed rclpy messages, the target's reference)
and ``raw`` (serialised both ways, as the robot nodes do). All times come from one run on one
machine: compare ratios, not absolute figures across runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from encircle_agent.agent import STAGES, Agent
from encircle_msgs_py.cdr import pack_multiarray
from encircle_msgs_py.codecs import CONSENSUS_LABELS, CONSENSUS_ROW, FLOOD_LABELS, FLOOD_ROW
from encircle_msgs_py.records import AgentReport, Command
from encircle_msgs_py.robot_config import CONFIG_FOLDER, write_robot_configs
from encircle_msgs_py.scenario import Scenario, load_scenario
from encircle_msgs_py.scenario.loader import with_robot_count
from encircle_msgs_py.step_profile import CPROFILE_ENV, PROFILE_ENV, peak_memory_mb
from encircle_world.run_files import write_scenario
from encircle_world.world import World

from .harness import HarnessObserver, run_harness
from .launcher import Child, robot_command, ros_environment, stop, world_command

SCENARIO = "crowded"
LAYOUTS = ("harness", "ros_one", "ros_procs")
METHODS = ("mdw", "flooding")
COMPUTE_STAGES = ("ekf", "cell", "planning", "control")
SCALE_ROBOTS = 50
SCALE_GROUPS = 5
START_GRACE_S = 120.0  # discovery and start-up of a ROS case, on top of its steps
FLOOR_ROUNDS = 200
# Messages handed to subscriptions per robot-step: a robot's inputs (GPS, detections, reception),
# /clock (one per subscriber and step), others' packets, its own packets echoed back by the shared
# topic, and at the world the commands and the robots' watch outputs (estimate ... cell stages).
DELIVERY_KINDS = ("inputs", "clock", "packets", "own_echo", "commands", "watch")


# -- scenario ----------------------------------------------------------------------------------


def bench_scenario(robots: int, method: str, steps: int | None, name: str = SCENARIO) -> Scenario:
    """Return ``name`` with ``robots`` robots, consensus ``method`` and ``steps`` steps (None: to its end)."""
    overrides: dict = {"consensus": {"method": method}}
    if steps is not None:
        base = load_scenario(name)
        overrides["end"] = {"kind": "duration", "duration_s": steps * base.dt_s}
    base = load_scenario(name, overrides=overrides)
    if robots > len(base.robots):  # a generator scenario draws more (crowded: 15 by default)
        return load_scenario(name, overrides={**overrides, "robot_generator": {"count": robots}})
    return with_robot_count(base, robots)


def packet_doubles(robots: int) -> int:
    """Return the data doubles of one averaging packet: K = N + 1 rows, N indicator values, N heard steps."""
    return CONSENSUS_ROW * (robots + 1) + 2 * robots


def packet_bytes(labels: Sequence[str], doubles: int) -> int:
    """Return the serialised size of a packet of ``doubles`` values (what the robots publish)."""
    return len(pack_multiarray(labels, [2**31] * len(labels), [0] * len(labels), np.zeros(doubles)))


# -- statistics --------------------------------------------------------------------------------


def _median(values: Sequence[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def _rate(starts: Sequence[float]) -> float:
    """Return steps/s from the wall times at which steps 0..S began, plus the end time (step 0 left out)."""
    if len(starts) < 3:
        return float("nan")
    return (len(starts) - 2) / (starts[-1] - starts[1])


def summarise_rows(rows: Sequence[Mapping[str, float]]) -> dict:
    """Return the medians per robot-step (ms) of the stages, compute, messaging, codec; rounds."""
    rows = [r for r in rows if r.get("step", 1) >= 1]
    out: dict = {"stage_ms": {}}
    for stage in (*STAGES, "messaging", "codec"):
        values = [1e3 * r[stage] for r in rows if stage in r]
        if values:
            out["stage_ms"][stage] = _median(values)
    out["compute_ms_median"] = _median([1e3 * sum(r[s] for s in COMPUTE_STAGES) for r in rows])
    out["rounds_per_step"] = _median([r["rounds"] for r in rows])
    return out


# -- harness -----------------------------------------------------------------------------------


class _Watch(HarnessObserver):
    """Collect every agent's stage times, rounds and payload per step, and the step wall times."""

    def __init__(self) -> None:
        self.agents: Mapping[int, Agent] = {}
        self.rows: list[dict] = []
        self.step_bytes: list[int] = []
        self.step_end_s: list[float] = []
        self.spreads: list[float] = []

    def start(self, world: World, agents: Mapping[int, Agent]) -> None:
        self.agents = agents
        self.step_end_s.append(time.perf_counter())

    def step_done(self, world: World, reports: Mapping[int, AgentReport], commands: Mapping[int, Command]) -> None:
        self.step_end_s.append(time.perf_counter())
        step = world.step - 1
        total = 0
        for i in reports:
            agent = self.agents[i]
            c = agent.consensus
            if agent.flooding:
                sent = (packet_bytes(FLOOD_LABELS, 0) * c.packets_sent
                        + 8 * (FLOOD_ROW * c.rows_sent + c.known_sent))
            else:
                sent = packet_bytes(CONSENSUS_LABELS, packet_doubles(len(agent.roster))) * c.rounds_done
            total += sent
            self.rows.append({"step": step, **agent.stage_s, "rounds": c.rounds_done, "bytes_sent": sent})
        self.step_bytes.append(total)
        if step >= 1 and reports:
            estimates = np.array([r.target.position_m for r in reports.values()])
            self.spreads.append(float(np.max(np.linalg.norm(estimates - estimates.mean(axis=0), axis=1))))


def run_harness_case(robots: int, method: str, steps: int | None) -> dict:
    """Run the harness for ``steps`` steps and return its figures."""
    scenario = bench_scenario(robots, method, steps)
    watch = _Watch()
    t0 = time.perf_counter()
    result = run_harness(scenario, observer=watch)
    wall = time.perf_counter() - t0
    summary = summarise_rows(watch.rows)
    per_step = np.diff(watch.step_end_s)[1:]
    stage_sum = {}
    for r in watch.rows:
        if r["step"] >= 1:
            stage_sum[r["step"]] = stage_sum.get(r["step"], 0.0) + sum(r[s] for s in STAGES)
    other = [1e3 * (w - stage_sum.get(k + 1, 0.0)) for k, w in enumerate(per_step)]
    errors = np.linalg.norm(result.target_estimates_m - result.target_m[:-1, None, :], axis=2)[1:]
    rate = _rate(watch.step_end_s)
    return {
        "layout": "harness", "method": method, "robots": robots, "steps": len(result.times_s) - 1,
        "steps_per_s": rate, "real_time_factor": rate * scenario.dt_s, "wall_s": wall,
        **summary, "world_and_radio_ms_per_step": _median(other),
        "bytes_per_step": _median(watch.step_bytes[1:]), "memory_mb": peak_memory_mb(),
        "target_error_m": float(np.nanmedian(errors)), "target_error_mean_m": float(np.nanmean(errors)),
        "disagreement_m": _median(watch.spreads),
        "collisions": int(result.metrics.get("collisions", 0)),
    }


# -- ROS ---------------------------------------------------------------------------------------


def _groups(robot_ids: Sequence[int], layout: str, groups: int = SCALE_GROUPS) -> list[list[int]]:
    ids = list(robot_ids)
    if layout == "ros_one":
        return [ids]
    if layout == "ros_procs":
        return [[i] for i in ids]
    size = -(-len(ids) // groups)
    return [ids[k: k + size] for k in range(0, len(ids), size)]


def _spawn(name: str, command: list[str], env: Mapping[str, str], logs: Path) -> Child:
    log = open(logs / f"{name}.log", "a", buffering=1)  # noqa: SIM115 — closed after the case
    process = subprocess.Popen(command, env=dict(env), stdin=subprocess.DEVNULL, stdout=log, stderr=log,
                               text=True, start_new_session=True)
    return Child(name, process, log)


def _robot_command(configs: Path, group: list[int], layout: str) -> list[str]:
    if layout == "ros_procs":
        return robot_command(configs, group[0])
    return robot_command(configs, None, ids=group)


def _wait_all(children: Sequence[Child], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while any(c.alive for c in children):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


def run_ros_case(robots: int, method: str, steps: int | None, layout: str, folder: Path,
                 step_budget_s: float = 5.0, scenario: Scenario | None = None, cprofile_world: bool = False) -> dict:
    """Run the world and the robots as ROS processes for ``steps`` steps and return their figures."""
    scenario = scenario if scenario is not None else bench_scenario(robots, method, steps)
    run_dir = folder / f"{layout}-{method}-n{robots}"
    write_scenario(run_dir, scenario)
    profile = run_dir / "profile"
    logs = run_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    env = ros_environment()
    env[PROFILE_ENV] = str(profile)
    if cprofile_world:
        env[CPROFILE_ENV] = str(run_dir / "cprofile")
    env.setdefault("ROS_LOG_DIR", str(logs / "ros"))
    path = run_dir / "scenario.yaml"
    groups = _groups(scenario.robot_ids, layout)
    configs = run_dir / CONFIG_FOLDER
    write_robot_configs(scenario, configs)
    expected = steps if steps is not None else scenario_steps(scenario)
    spawned: list[Child] = []  # stopped whatever ends the case, an interrupt while spawning included
    try:
        for k, g in enumerate(groups):
            spawned.append(_spawn(f"robots_{k}", _robot_command(configs, g, layout), env, logs))
        children = list(spawned)
        world = _spawn("world", world_command(path, run_dir), env, logs)
        spawned.append(world)
        finished = _wait_all([world], START_GRACE_S + step_budget_s * expected)
        finished = _wait_all(children, 15.0) and finished
    finally:
        stop(spawned)
        for c in spawned:
            c.log.close()
    out: dict = {"layout": layout, "method": method, "robots": len(scenario.robot_ids), "processes": len(groups),
                 "finished": finished, "run_dir": str(run_dir)}
    world_file = profile / "world.json"
    if not world_file.exists():
        out["error"] = f"no world profile (see {logs})"
        return out
    world_profile = json.loads(world_file.read_text())
    starts = world_profile["step_start_s"]
    world_cpu = world_profile.get("step_start_cpu_s", [])
    world_cpu_ms = (1e3 * (world_cpu[-1] - world_cpu[1]) / (len(world_cpu) - 2)
                    if len(world_cpu) >= 3 else float("nan"))
    rows: list[dict] = []
    memories = []
    gave_up = 0
    cpu_by_process: dict[int, float] = {}
    for f in sorted(profile.glob("robot_*.json")):
        data = json.loads(f.read_text())
        memories.append(data["peak_memory_mb"])
        gave_up += int(data.get("gave_up", 0))
        timed = [r for r in data["rows"] if r["step"] >= 1]
        if len(timed) >= 2:  # CPU of the whole process per step, from step 1 on
            cpu_by_process[data.get("pid", f.name)] = (timed[-1]["cpu_end"] - timed[0]["cpu_end"]) / (len(timed) - 1)
        for r in data["rows"]:
            r["messaging"] = max(r["consensus_wall"] - r["consensus"], 0.0)
            rows.append(r)
    rate = _rate(starts)
    metrics_file = run_dir / "metrics.json"
    metrics = json.loads(metrics_file.read_text()) if metrics_file.exists() else {}
    by_step: dict[int, int] = {}
    for r in rows:
        by_step[r["step"]] = by_step.get(r["step"], 0) + int(r["bytes_sent"])
    messaging_step = [r["messaging"] for r in rows if r["step"] >= 1]
    out.update({
        "steps": world_profile.get("steps"), "steps_per_s": rate, "real_time_factor": rate * scenario.dt_s,
        **summarise_rows(rows), "messaging_ms_per_step": 1e3 * statistics.fmean(messaging_step) if messaging_step
        else float("nan"),
        "bytes_per_step": _median([b for k, b in by_step.items() if k >= 1]),
        "memory_mb": max(memories) if memories else float("nan"), "world_memory_mb": world_profile["peak_memory_mb"],
        "collisions": int(metrics.get("collisions", -1)), "gave_up": gave_up,
        "robot_cpu_ms_per_step": 1e3 * sum(cpu_by_process.values()) if cpu_by_process else float("nan"),
        "world_cpu_ms_per_step": world_cpu_ms,
        "deliveries": deliveries_per_robot_step(rows, world_profile, len(scenario.robot_ids)),
    })
    return out


def deliveries_per_robot_step(robot_rows: Sequence[Mapping], world_profile: Mapping, robots: int) -> dict:
    """Return the mean deliveries per robot-step by kind (``DELIVERY_KINDS``), from step 1 on.

    The robots count theirs per step; the world counts its own at each step's start
    (``step_deliveries``, cumulative) and the /clock readers in the graph (``clock_subscribers``).
    """
    rows = [r for r in robot_rows if r.get("step", 0) >= 1 and "deliveries" in r]
    out = {kind: statistics.fmean([r["deliveries"].get(kind, 0) for r in rows]) if rows else float("nan")
           for kind in ("inputs", "packets", "own_echo")}
    out["clock"] = world_profile.get("clock_subscribers", float("nan")) / robots
    marks = world_profile.get("step_deliveries", [])
    if len(marks) >= 3 and robots:
        steps = len(marks) - 2  # from step 1's start to the run's end
        for kind in ("commands", "watch"):
            out[kind] = (marks[-1].get(kind, 0) - marks[1].get(kind, 0)) / (steps * robots)
    else:
        out.update(commands=float("nan"), watch=float("nan"))
    return {kind: out[kind] for kind in DELIVERY_KINDS}


def format_deliveries(cases: Sequence[Mapping]) -> str:
    """Return a Markdown table of the ROS cases' deliveries per robot-step."""
    lines = ["| layout | method | N | " + " | ".join(DELIVERY_KINDS) + " |", "|" + "---|" * (3 + len(DELIVERY_KINDS))]
    for c in cases:
        if "deliveries" in c:
            d = c["deliveries"]
            lines.append(f"| {c['layout']} | {c['method']} | {c['robots']} | "
                         + " | ".join(_fmt(d.get(k), 1) for k in DELIVERY_KINDS) + " |")
    lines.append("")
    lines.append("Messages handed to subscriptions per robot-step (means from step 1): inputs, /clock, packets "
                 "and own echo at the robot, commands and watch outputs at the world.")
    return "\n".join(lines)


def scenario_steps(scenario: Scenario) -> int:
    """Return how many steps a scenario runs (its target path's end for ``path_end``)."""
    return round(World(scenario).end_s / scenario.dt_s)


# -- the raw floor -----------------------------------------------------------------------------


def run_floor(robots: int, layout: str, doubles: int, folder: Path, rounds: int = FLOOR_ROUNDS,
              groups: list[list[int]] | None = None, raw: bool = False) -> dict:
    """Run the rclpy round barrier for the team and process layout; return rounds/s."""
    ids = list(range(1, robots + 1))
    groups = groups if groups is not None else _groups(ids, layout)
    run_dir = folder / f"floor-{layout}-n{robots}{'-raw' if raw else ''}"
    run_dir.mkdir(parents=True, exist_ok=True)
    env = ros_environment()
    env.setdefault("ROS_LOG_DIR", str(run_dir / "ros"))
    children: list[Child] = []
    try:
        for k, g in enumerate(groups):
            command = [sys.executable, "-m", "encircle_lab.round_floor_node", "--team", str(robots),
                       "--ids", ",".join(map(str, g)), "--rounds", str(rounds), "--doubles", str(doubles),
                       "--out", str(run_dir / f"floor_{k}.json"), *(["--raw"] if raw else [])]
            children.append(_spawn(f"floor_{k}", command, env, run_dir))
        finished = _wait_all(children, START_GRACE_S + rounds)
    finally:
        stop(children)
        for c in children:
            c.log.close()
    rates = []
    cpu = 0.0
    for f in sorted(run_dir.glob("floor_*.json")):
        data = json.loads(f.read_text())
        rates += list(data["rounds_per_s"].values())
        cpu += data["process_cpu_s_per_round"]
    rate = _median(rates)
    return {"layout": layout, "kind": "raw" if raw else "plain", "robots": robots, "doubles": doubles,
            "rounds": rounds, "finished": finished, "rounds_per_s": rate,
            "ms_per_round": 1e3 / rate if rate > 0 else float("nan"), "cpu_ms_per_round": 1e3 * cpu}


def attach_floor(case: dict, floor: Mapping) -> None:
    """Add the floor for the case's rounds per step and the messaging-to-floor ratio.

    The plain floor (typed messages) is the target's reference; the raw one is reported beside
    it (``raw_``). A flooding robot's rounds count its done packet, whose round waits for nobody: the
    barrier rounds are one fewer.
    """
    if "rounds_per_step" not in case or not floor.get("rounds_per_s"):
        return
    prefix = "raw_" if floor.get("kind") == "raw" else ""
    barrier_rounds = case["rounds_per_step"] - (1 if case["method"] == "flooding" else 0)
    floor_ms = 1e3 * barrier_rounds / floor["rounds_per_s"]
    case[f"{prefix}floor_ms_per_step"] = floor_ms
    case[f"{prefix}floor_rounds_per_s"] = floor["rounds_per_s"]
    case[f"{prefix}messaging_to_floor"] = case["messaging_ms_per_step"] / floor_ms if floor_ms > 0 else float("nan")
    case[f"{prefix}floor_cpu_ms_per_step"] = floor["cpu_ms_per_round"] * barrier_rounds


# -- the report --------------------------------------------------------------------------------


def machine() -> dict:
    """Return what the benchmark ran on."""
    model = ""
    memory_gb = float("nan")
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                memory_gb = int(line.split()[1]) / 2**20
    except OSError:
        pass
    try:
        from encircle_msgs_py.node_runtime import make_executor

        executor = type(make_executor()).__name__
    except Exception:  # noqa: BLE001 — no rclpy: the harness still runs
        executor = "none"
    return {"cpu": model or platform.processor(), "cores": os.cpu_count(), "memory_gb": round(memory_gb, 1),
            "python": platform.python_version(), "executor": executor, "platform": platform.platform()}


def _fmt(value: object, digits: int = 1) -> str:
    if isinstance(value, float):
        return "–" if not np.isfinite(value) else f"{value:.{digits}f}"
    return "–" if value is None else str(value)


def format_table(cases: Sequence[Mapping]) -> str:
    """Return a Markdown table of the cases."""
    head = ("| layout | method | N | steps/s | RTF | rounds | KiB/step | EKF | cons. | cell | plan | ctrl "
            "| compute | msg/step | floor/step | msg/floor | msg/raw floor | CPU/step | MiB/proc |")
    lines = [head, "|" + "---|" * 19]
    for c in cases:
        st = c.get("stage_ms", {})
        lines.append("| " + " | ".join([
            c["layout"], c["method"], str(c["robots"]), _fmt(c.get("steps_per_s")), _fmt(c.get("real_time_factor"), 2),
            _fmt(c.get("rounds_per_step"), 0), _fmt(c.get("bytes_per_step", float("nan")) / 1024.0),
            _fmt(st.get("ekf"), 2), _fmt(st.get("consensus"), 2), _fmt(st.get("cell"), 2), _fmt(st.get("planning"), 2),
            _fmt(st.get("control"), 2), _fmt(c.get("compute_ms_median"), 2), _fmt(c.get("messaging_ms_per_step")),
            _fmt(c.get("floor_ms_per_step")), _fmt(c.get("messaging_to_floor"), 2),
            _fmt(c.get("raw_messaging_to_floor"), 2),
            _fmt(c.get("robot_cpu_ms_per_step", float("nan")) + c.get("world_cpu_ms_per_step", float("nan")), 0),
            _fmt(c.get("memory_mb"), 0),
        ]) + " |")
    lines.append("")
    lines.append("Stage times in ms per robot-step (medians; CPU time in the ROS layouts), msg/step and "
                 "floor/step in ms per step (mean over robots); RTF = steps/s × dt; KiB/step: every robot's "
                 "serialised packets; floor: plain rclpy (typed messages), raw floor: serialised both ways; "
                 "CPU/step: ms of CPU per step of every robot process and the world (2 cores: ≤ 2000 ms/s).")
    return "\n".join(lines)


# -- main --------------------------------------------------------------------------------------


def run_bench(robots: Sequence[int], layouts: Sequence[str], methods: Sequence[str], steps: int,
              ros_steps: Mapping[str, int], scale: bool, floor: bool, folder: Path,
              log=print, scale_ros_steps: int | None = None, cprofile_world: bool = False) -> dict:
    """Run every case and return the results (``cases``, ``floors``, ``scale``, ``machine``)."""
    out: dict = {"machine": machine(), "scenario": SCENARIO, "cases": [], "floors": [], "scale": []}
    for n in robots:
        for layout in layouts:
            floors = []
            if floor and layout != "harness":
                for raw in (False, True):
                    floors.append(run_floor(n, layout, packet_doubles(n), folder, raw=raw))
                    out["floors"].append(floors[-1])
                    log(f"floor {layout} {floors[-1]['kind']} N={n}: {floors[-1]['rounds_per_s']:.1f} rounds/s")
            for method in methods:
                if layout == "harness":
                    case = run_harness_case(n, method, steps)
                else:
                    case = run_ros_case(n, method, ros_steps[method], layout, folder, cprofile_world=cprofile_world)
                    for f in floors:
                        attach_floor(case, f)
                out["cases"].append(case)
                log(f"{layout} {method} N={n}: {_fmt(case.get('steps_per_s'))} steps/s"
                    + (f" ({case['error']})" if "error" in case else ""))
    if scale:
        n = SCALE_ROBOTS
        for method in ("mdw", "flooding"):
            case = run_harness_case(n, method, None)
            case["layout"] = "harness (to the end)"
            out["scale"].append(case)
            log(f"scale harness {method} N={n}: {_fmt(case['steps_per_s'])} steps/s, {case['collisions']} collisions")
        scenario = bench_scenario(n, "flooding", scale_ros_steps)
        case = run_ros_case(n, "flooding", scale_ros_steps, "ros_groups", folder, scenario=scenario)
        case["layout"] = (f"ros_groups ({SCALE_GROUPS} processes, "
                          f"{'to the end' if scale_ros_steps is None else f'{scale_ros_steps} steps'})")
        if floor:
            groups = _groups(list(range(1, n + 1)), "ros_groups")
            for raw in (False, True):
                floor_result = run_floor(n, "ros_groups", packet_doubles(n), folder, rounds=100, groups=groups,
                                         raw=raw)
                out["floors"].append(floor_result)
                attach_floor(case, floor_result)
        out["scale"].append(case)
        log(f"scale ROS flooding N={n}: {_fmt(case.get('steps_per_s'))} steps/s, {case.get('collisions')} collisions")
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="encircle bench", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return parser


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", default="5,10,15", help="team sizes, comma-separated (default 5,10,15)")
    parser.add_argument("--layouts", default=",".join(LAYOUTS), help=f"of {', '.join(LAYOUTS)}")
    parser.add_argument("--methods", default=",".join(METHODS), help=f"of {', '.join(METHODS)}")
    parser.add_argument("--steps", type=int, default=150, help="harness steps per case (default 150)")
    parser.add_argument("--ros-steps-mdw", type=int, default=20, help="ROS steps per MDW case (default 20)")
    parser.add_argument("--ros-steps-flooding", type=int, default=100,
                        help="ROS steps per flooding case (default 100)")
    parser.add_argument("--scale", action="store_true", help=f"add crowded with {SCALE_ROBOTS} robots, to its end")
    parser.add_argument("--scale-ros-steps", type=int,
                        help="with --scale: stop the ROS run after this many steps (default: to the end)")
    parser.add_argument("--no-floor", action="store_true", help="skip the raw round-barrier floor")
    parser.add_argument("--json", type=Path, help="also write the results to this file")
    parser.add_argument("--keep", type=Path, help="keep the ROS run folders here (default: a temporary folder)")
    parser.add_argument("--cprofile-world", action="store_true",
                        help="run each ROS case's world node under cProfile (<run folder>/cprofile/world.prof; "
                             "slows the world: profile in a run of its own, not beside timed cases)")


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main_from_args(args: argparse.Namespace) -> int:
    robots = [int(x) for x in args.robots.split(",") if x]
    layouts = [x for x in args.layouts.split(",") if x]
    methods = [x for x in args.methods.split(",") if x]
    bad = [x for x in layouts if x not in LAYOUTS] + [x for x in methods if x not in METHODS]
    if bad or not robots or min(robots) < 1:
        print(f"encircle bench: unknown layout or method {bad}, or bad --robots", file=sys.stderr)
        return 2
    ros_steps = {"mdw": args.ros_steps_mdw, "flooding": args.ros_steps_flooding}

    def log(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    started, started_utc = time.perf_counter(), datetime.now(UTC).isoformat(timespec="seconds")
    # SIGTERM takes Ctrl-C's way out: every ROS case stops its processes (they run in sessions of
    # their own, which a signal to this process alone does not reach) and the temporary folder goes.
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        with tempfile.TemporaryDirectory(prefix="encircle-bench-") as tmp:
            folder = args.keep if args.keep is not None else Path(tmp)
            results = run_bench(robots, layouts, methods, args.steps, ros_steps, args.scale, not args.no_floor,
                                folder, log, args.scale_ros_steps, args.cprofile_world)
    except KeyboardInterrupt:
        print("\nencircle bench: interrupted; every process it started is stopped", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    m = results["machine"]
    print(f"Machine: {m['cpu']}, {m['cores']} cores, {m['memory_gb']} GiB, Python {m['python']}, "
          f"executor {m['executor']}")
    print(format_table(results["cases"]))
    if any("deliveries" in c for c in results["cases"]):
        print()
        print(format_deliveries(results["cases"]))
    if results["scale"]:
        print()
        print(format_table(results["scale"]))
    if results["floors"]:
        print()
        print("| floor layout | kind | N | doubles | rounds/s | ms/round | CPU ms/round |\n|---|---|---|---|---|---|---|")
        for f in results["floors"]:
            print(f"| {f['layout']} | {f['kind']} | {f['robots']} | {f['doubles']} | {_fmt(f['rounds_per_s'])} | "
                  f"{_fmt(f['ms_per_round'], 2)} | {_fmt(f['cpu_ms_per_round'], 2)} |")
    if args.json is not None:
        from .provenance import provenance

        results["provenance"] = provenance(" ".join(["encircle bench", *sys.argv[2:]]), started_utc,
                                           time.perf_counter() - started, {"kind": "local", "jobs": 1},
                                           {"total": len(results["cases"]), "cached": 0}, out=args.json.parent)
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1, default=float))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return main_from_args(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
