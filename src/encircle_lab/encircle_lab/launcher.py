"""The launcher behind ``encircle run --mode ros``: one world process and the robot processes.

No rclpy here: it starts ``encircle_world.world_node`` and ``encircle_agent.robot_node`` (one
process per robot, or every robot in one process) with ``sys.executable``, each in its own
process group, on a private ``ROS_DOMAIN_ID`` (random in 100–199 unless set) with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (unless set). It draws the progress bar from the
progress lines the world prints on its stdout, writes every node's output to
``<run>/logs/<node>.log``, and on Ctrl-C (or SIGTERM) sends SIGINT to every node's group, then
SIGTERM after a grace period, then SIGKILL; the world writes ``metrics.json`` in any case.

The nodes come from ``node_specs`` (pure: the commands and parameters of a run's nodes), which
``launch/encircle.launch.py`` uses too (through ``launch_plan``), so ``ros2 launch`` starts the
same commands.

Faults: a robot process that dies is reported at once and the run goes on (the world declares
the robot failed after ``command_timeout_s`` and it stays an obstacle); with ``respawn`` the
launcher starts it again (at most ``MAX_RESPAWNS`` times per robot, ``respawn_delay_s`` after it
died, like launch_ros's ``respawn_delay``) and it rejoins. When the
world process ends, the robots get ``ROBOT_EXIT_S`` to obey its shutdown order (or to notice
it is gone), then they are stopped. Nothing is waited for without a deadline.

Across machines (README, "Running across machines"): ``only="world"`` starts the world alone,
``only="robots"`` with ``robot_ids`` some of the robots alone; each host runs its part with the
same scenario and seed, the same ``ROS_DOMAIN_ID`` (required then: a random one would differ per
host) and a discovery range and ``ROS_STATIC_PEERS`` that reach the other hosts. A robots-only
host exits 0 when its robots all exited 0, 1 otherwise, 130 when interrupted; the world's host
holds the metrics and the codes below.

Exit status (``EXIT_*``):

* 0 — the run ended, every robot live at the end, no collision;
* 1 — a collision happened, or the world process failed (died, crashed, wrote no metrics);
* 2 — bad input (the scenario or an option; from the nodes too);
* 3 — the run never started (the world's ``start_timeout_s``);
* 4 — degraded: the run ended and its folder is complete, but a robot failed and did not
  rejoin, or a robot process died and was not restarted;
* 130 — interrupted (Ctrl-C or SIGTERM); the folder is complete, ``metrics.json`` says
  ``"interrupted": true``.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from encircle_msgs_py.robot_config import CONFIG_FOLDER, config_path, write_robot_configs
from encircle_msgs_py.scenario import Scenario
from encircle_world.metrics import MetricsRecorder
from encircle_world.run_files import metrics_table, write_metrics, write_scenario
from encircle_world.status_lines import STOPPED_PREFIX, parse_progress

from encircle_msgs_py import topics

from . import progress as progress_bar
from .run_folder import claim_run_dir

DOMAIN_RANGE = (100, 199)
INTERRUPT_GRACE_S = 5.0  # after SIGINT, before SIGTERM
TERMINATE_GRACE_S = 3.0  # after SIGTERM, before SIGKILL
ROBOT_EXIT_S = 10.0  # how long robots may take to obey the world's shutdown
POLL_S = 0.1
MAX_RESPAWNS = 3  # per robot, with respawn

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_NOT_STARTED, EXIT_DEGRADED, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130


def ros_environment(base: Mapping[str, str] | None = None, rng: random.Random | None = None) -> dict[str, str]:
    """Return the nodes' environment: a private domain and localhost-only discovery unless set."""
    env = dict(os.environ if base is None else base)
    if not env.get("ROS_DOMAIN_ID"):
        env["ROS_DOMAIN_ID"] = str((rng or random.SystemRandom()).randint(*DOMAIN_RANGE))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def respawn_environment(env: Mapping[str, str]) -> dict[str, str]:
    """Return the environment of a robot process started again: Fast DDS over UDP only, unless set.

    Fast DDS 2.14's shared-memory transport does not survive a killed process restarted on its
    port: the new process opens a fresh segment under the old name while the world and the other
    robots keep writing into the one they mapped, so it matches every topic and hears nothing
    (eProsima/Fast-DDS#5053, #4728; seen here: a robot respawned under load announced ready for
    60 s without an input). Over UDP (loopback under LOCALHOST) it has no port to inherit.
    """
    out = dict(env)
    if out.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") in ("rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp"):
        out.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")
    return out


def _params(values: Mapping[str, object] | None) -> list[str]:
    out: list[str] = []
    for name, value in (values or {}).items():
        out += ["-p", f"{name}:={str(value).lower() if isinstance(value, bool) else value}"]
    return out


@dataclass(frozen=True)
class NodeSpec:
    """One node process of a run: what ``run_ros`` starts and ``launch/encircle.launch.py`` launches.

    ``package``/``executable`` name the console script (``ros2 run``, launch_ros's ``Node``),
    ``module`` the same entry point for ``python -m``; ``arguments`` go before ``--ros-args``.
    """

    name: str  # the process and log name: world, robot_<i>, robots
    package: str
    executable: str
    module: str
    arguments: tuple[str, ...]
    parameters: tuple[tuple[str, str | int | float | bool], ...]
    remaps: tuple[tuple[str, str], ...] = ()

    def ros_arguments(self) -> list[str]:
        """Return the parameters and remappings as ROS arguments: ``-p name:=value ... -r from:=to ...``."""
        return _params(dict(self.parameters)) + [a for old, new in self.remaps for a in ("-r", f"{old}:={new}")]

    def command(self) -> list[str]:
        """Return the node's command line with this interpreter."""
        return [sys.executable, "-m", self.module, *self.arguments, "--ros-args", *self.ros_arguments()]


def _param_items(base: Mapping[str, object], more: Mapping[str, object] | None) -> tuple[tuple[str, object], ...]:
    merged = {**base, **(more or {})}
    return tuple((k, str(v) if isinstance(v, Path) else v) for k, v in merged.items())


def _team_remaps(namespace: str) -> tuple[tuple[str, str], ...]:
    """Return the remappings of a node in a team namespace: sim time from the team's own clock."""
    return () if namespace == "/" else (("/clock", topics.in_team(topics.CLOCK, namespace)),)


def world_spec(scenario_path: Path, run_dir: Path, realtime: bool = False,
               params: Mapping[str, object] | None = None, progress: bool = True, namespace: str = "/") -> NodeSpec:
    """Return the world node (``params``: more node parameters, e.g. command_timeout_s), in ``namespace``."""
    # No use_sim_time: no node reads the ROS clock (stamps are t_k from the step, deadlines on the
    # steady clock), and with it rclpy would subscribe every node to /clock, one more delivery a step.
    base = {"scenario": scenario_path, "out": run_dir, "progress": progress,
            "realtime": realtime}
    remaps = () if namespace == "/" else (("__ns", namespace), *_team_remaps(namespace))
    return NodeSpec("world", "encircle_world", "world_node", "encircle_world.world_node", (),
                    _param_items(base, params), remaps)


def robot_spec(configs: Path, robot_id: int | None, params: Mapping[str, object] | None = None,
               ids: Sequence[int] | None = None, namespace: str = "/") -> NodeSpec:
    """Return one robot node, or (``robot_id`` None) every robot (or ``ids``) in one process.

    ``configs``: the folder of the robots' config files (``write_robot_configs``): a robot
    node gets its own file (or, hosting several, the folder), never the scenario.
    ``namespace``: the team's; robot i's node lives in ``<namespace>/robot_<i>``.
    """
    which = () if robot_id is not None else (("--ids", ",".join(str(i) for i in ids)) if ids else ("--all",))
    which += () if namespace == "/" else ("--team-namespace", namespace)
    config = configs if robot_id is None else config_path(configs, robot_id)
    base = {"config": config}  # no use_sim_time: see world_spec
    return NodeSpec("robots" if robot_id is None else f"robot_{robot_id}", "encircle_agent", "robot_node",
                    "encircle_agent.robot_node", which, _param_items(base, params), _team_remaps(namespace))


def node_specs(scenario_path: Path, run_dir: Path, ids: Sequence[int], *, with_world: bool = True,
               with_robots: bool = True, robots_in_one_process: bool = False, realtime: bool = False,
               progress: bool = True, world_params: Mapping[str, object] | None = None,
               robot_params: Mapping[str, object] | None = None, namespace: str = "/") -> list[NodeSpec]:
    """Return a run's nodes in start order: the robots (one per robot, or one for all), then the world.

    The one list behind ``run_ros`` and the ROS 2 launch file, so both start the same nodes.
    ``namespace``: the team namespace of the run (``topics.in_team``).
    """
    topics.check_namespace(namespace)
    specs: list[NodeSpec] = []
    configs = run_dir / CONFIG_FOLDER  # written by the caller (write_robot_configs)
    if with_robots and robots_in_one_process:
        specs.append(robot_spec(configs, None, robot_params, ids, namespace))
    elif with_robots:
        specs += [robot_spec(configs, i, robot_params, namespace=namespace) for i in ids]
    if with_world:
        specs.append(world_spec(scenario_path, run_dir, realtime, world_params, progress, namespace))
    return specs


def launch_plan(scenario: str = "default", seed: int | None = None, robots: int | None = None,
                out: Path | str | None = None, namespace: str = "/") -> tuple[Path, list[NodeSpec]]:
    """Resolve ``encircle run``'s ``--scenario/--seed/--robots/--out``, write the run's ``scenario.yaml``
    and return (run folder, its nodes): what ``launch/encircle.launch.py`` starts.

    The world prints no progress lines there (``ros2 launch`` would echo one per step).
    Raises ``ScenarioError`` on bad input, naming the argument.
    """
    from encircle_msgs_py.scenario import ScenarioError, load_scenario
    from encircle_msgs_py.scenario.loader import with_robot_count
    from encircle_world.run_files import default_run_dir

    resolved = load_scenario(scenario, seed=seed)
    if robots is not None:
        try:
            resolved = with_robot_count(resolved, robots)
        except ValueError as err:
            raise ScenarioError([f"robots: {err}"]) from None
    run_dir = (Path(out) if out else default_run_dir(resolved)).resolve()
    write_scenario(run_dir, resolved)
    write_robot_configs(resolved, run_dir / CONFIG_FOLDER, resolved.robot_ids)
    try:
        topics.check_namespace(namespace)
    except ValueError as err:
        raise ScenarioError([f"namespace: {err}"]) from None
    return run_dir, node_specs(run_dir / "scenario.yaml", run_dir, resolved.robot_ids, progress=False,
                               namespace=namespace)


def world_command(scenario_path: Path, run_dir: Path, realtime: bool = False,
                  params: Mapping[str, object] | None = None) -> list[str]:
    """Return the world node's command line (``params``: more node parameters, e.g. command_timeout_s)."""
    return world_spec(scenario_path, run_dir, realtime, params).command()


def robot_command(configs: Path, robot_id: int | None, params: Mapping[str, object] | None = None,
                  ids: Sequence[int] | None = None) -> list[str]:
    """Return one robot node's command line, or (``robot_id`` None) that of every robot (or ``ids``) in one process.

    ``configs``: the folder of the robots' config files (``write_robot_configs``): a robot
    node gets its own file, never the scenario.
    """
    return robot_spec(configs, robot_id, params, ids).command()


@dataclass
class Child:
    """One node process and its log."""

    name: str
    process: subprocess.Popen
    log: IO[str]
    command: tuple[str, ...] = ()
    respawns: int = 0

    @property
    def alive(self) -> bool:
        return self.process.poll() is None


def _start(name: str, command: list[str], env: dict[str, str], logs: Path, pipe_stdout: bool = False) -> Child:
    log = open(logs / f"{name}.log", "a", buffering=1)  # noqa: SIM115 — closed by _close
    process = subprocess.Popen(command, env=env, stdin=subprocess.DEVNULL,
                               stdout=subprocess.PIPE if pipe_stdout else log,
                               stderr=log, text=True, start_new_session=True)
    return Child(name, process, log, tuple(command))


def _signal(child: Child, sig: int) -> None:
    if child.alive:
        try:
            os.killpg(child.process.pid, sig)  # the child leads its own group (start_new_session)
        except ProcessLookupError:
            pass


def stop(children: list[Child], interrupt_grace_s: float = INTERRUPT_GRACE_S,
         terminate_grace_s: float = TERMINATE_GRACE_S) -> None:
    """Stop every child: SIGINT to its group, SIGTERM after a grace period, then SIGKILL."""
    for sig, grace in ((signal.SIGINT, interrupt_grace_s), (signal.SIGTERM, terminate_grace_s),
                       (signal.SIGKILL, None)):
        alive = [c for c in children if c.alive]
        if not alive:
            return
        for c in alive:
            _signal(c, sig)
        deadline = time.monotonic() + (grace if grace is not None else 5.0)
        while any(c.alive for c in alive) and time.monotonic() < deadline:
            time.sleep(0.05)
    for c in children:
        if c.alive:
            print(f"encircle: could not stop {c.name} (pid {c.process.pid})", file=sys.stderr)


def _read_world(stdout: IO[str], log: IO[str], bar: progress_bar.ProgressBar | None) -> None:
    # Drains the pipe to its end whatever happens to the log (a full disk): a full pipe would
    # block the world on its next progress line.
    for line in stdout:
        if line.startswith(STOPPED_PREFIX + " "):
            print(f"\nencircle: world: {line[len(STOPPED_PREFIX) + 1:].rstrip()}", file=sys.stderr)
        parsed = parse_progress(line)
        if parsed is None:
            with contextlib.suppress(OSError, ValueError):
                log.write(line)
        elif bar is not None:
            t_s, modes, clearance_m = parsed
            bar.update(t_s, modes, clearance_m)


class _Terminated(Exception):
    """SIGTERM reached the launcher."""


def _on_sigterm(signum, frame) -> None:
    raise _Terminated


@contextmanager
def _held_signals() -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM while a child is spawned and recorded; act on them once it is.

    A signal landing inside ``Popen`` (after the fork) or before the child is in the list
    orphaned it: the clean-up never knew it (test_launcher's Ctrl-C at start-up, a world left
    running). Python-level handlers are not inherited across exec, so the child starts with
    the default ones.
    """
    caught: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, frame: caught.append(signum))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if signal.SIGINT in caught:
        raise KeyboardInterrupt
    if caught:
        raise _Terminated


def _describe(returncode: int) -> str:
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"status {returncode}"


ONLY = ("world", "robots")


def run_ros(scenario: Scenario, run_dir: Path, *, robots_in_one_process: bool = False,
            realtime: bool = False, quiet: bool = False, respawn: bool = False,
            respawn_delay_s: float = 0.0, world_params: Mapping[str, object] | None = None,
            robot_params: Mapping[str, object] | None = None,
            only: str | None = None, robot_ids: Sequence[int] | None = None, force: bool = False,
            namespace: str = "/") -> int:
    """Run ``scenario`` as a ROS 2 system (one process per node) and return the exit status (``EXIT_*``).

    ``respawn``: start a robot process again when it dies during the run (it rejoins),
    ``respawn_delay_s`` after the launcher saw it die;
    ``world_params`` / ``robot_params``: more node parameters (``command_timeout_s``,
    ``world_timeout_s``, ``round_timeout_s``, ...);
    ``only``: start just the world (``"world"``) or just robots (``"robots"``) on this host;
    ``robot_ids``: which robots this host starts (default every robot of the scenario);
    ``force``: replace the contents of an earlier run's folder (``run_folder.claim_run_dir``;
    without it a non-empty ``run_dir`` raises ``RunFolderError`` before anything is written);
    ``namespace``: the team namespace (the world in it, robot i in ``<namespace>/robot_<i>``), so
    several runs share a ROS domain without hearing each other.
    """
    try:
        topics.check_namespace(namespace)
    except ValueError as err:
        print(f"encircle: --namespace: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if only is not None and only not in ONLY:
        raise ValueError(f"only must be one of {ONLY}, got {only!r}")
    if not respawn_delay_s >= 0.0:  # also NaN
        raise ValueError(f"respawn_delay_s must be a number of seconds >= 0, got {respawn_delay_s!r}")
    ids = tuple(scenario.robot_ids if robot_ids is None else robot_ids)
    unknown = sorted(set(ids) - set(scenario.robot_ids))
    if unknown or not ids:
        print(f"encircle: --robot-ids {','.join(map(str, ids))}: robots {unknown or 'none'} are not in the "
              f"scenario (roster: {','.join(map(str, scenario.robot_ids))})", file=sys.stderr)
        return EXIT_BAD_INPUT
    if only is not None and not os.environ.get("ROS_DOMAIN_ID"):
        print("encircle: --only needs ROS_DOMAIN_ID set, to the same value on every host of the run",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    with_world, with_robots = only != "robots", only != "world"
    run_dir = claim_run_dir(Path(run_dir).resolve(), force)
    write_scenario(run_dir, scenario)
    scenario_path = run_dir / "scenario.yaml"
    configs = run_dir / CONFIG_FOLDER
    if with_robots:
        write_robot_configs(scenario, configs, ids)
    logs = run_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    env = ros_environment()
    env.setdefault("ROS_LOG_DIR", str(logs / "ros"))
    parts = (["the world"] if with_world else []) + ([f"robots {','.join(map(str, ids))}"] if with_robots else [])
    print(f"encircle: ROS 2 run on ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} "
          f"(discovery {env['ROS_AUTOMATIC_DISCOVERY_RANGE']}"
          f"{', static peers ' + env['ROS_STATIC_PEERS'] if env.get('ROS_STATIC_PEERS') else ''}): "
          f"{' and '.join(parts)} of {len(scenario.robot_ids)} robots "
          f"({'one process' if robots_in_one_process else 'one process each'}), "
          f"{'real time' if realtime else 'lockstep'}; logs in {logs}", file=sys.stderr)
    bar = None if quiet or not with_world else progress_bar.ProgressBar(scenario)
    children: list[Child] = []
    world: Child | None = None
    reader = None
    interrupted = False
    previous_term = signal.signal(signal.SIGTERM, _on_sigterm)
    # Ctrl-C must reach us even when started with SIGINT ignored (a shell's background job);
    # the nodes then start with the default handlers too.
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        for spec in node_specs(scenario_path, run_dir, ids, with_world=with_world, with_robots=with_robots,
                               robots_in_one_process=robots_in_one_process, realtime=realtime,
                               world_params=world_params, robot_params=robot_params, namespace=namespace):
            with _held_signals():
                child = _start(spec.name, spec.command(), env, logs, pipe_stdout=spec.name == "world")
                if spec.name == "world":
                    world = child
                    children.insert(0, world)
                else:
                    children.append(child)
        if world is not None:
            reader = threading.Thread(target=_read_world, args=(world.process.stdout, world.log, bar),
                                      daemon=True)
            reader.start()
        first_robot = 1 if with_world else 0
        reported: set[int] = set()
        due_s: dict[int, float] = {}  # children index -> when to start that dead robot again

        def running() -> bool:
            # The world's host runs until the world ends; a robots-only host until its robots
            # exit (on the world's shutdown order, or their own timeout without a world).
            return world.alive if world is not None else any(c.alive for c in children)

        while running():
            for n, c in enumerate(children[first_robot:], start=first_robot):
                if c.alive or c.process.pid in reported or c.process.returncode == 0:
                    continue  # a robot that exits 0 obeyed the world's shutdown order
                reported.add(c.process.pid)
                print(f"\nencircle: {c.name} exited early ({_describe(c.process.returncode)}); the run goes on",
                      file=sys.stderr)
                if respawn and c.respawns < MAX_RESPAWNS:
                    c.log.write(f"[launcher] {c.name} {_describe(c.process.returncode)}: starting it again"
                                f"{f' in {respawn_delay_s:g} s' if respawn_delay_s else ''}\n")
                    due_s[n] = time.monotonic() + respawn_delay_s
            for n, when in list(due_s.items()):
                if time.monotonic() < when or not running():
                    continue
                del due_s[n]
                c = children[n]
                c.log.close()
                with _held_signals():
                    again = _start(c.name, list(c.command), respawn_environment(env), logs)
                    again.respawns = c.respawns + 1
                    children[n] = again
                print(f"encircle: started {c.name} again ({again.respawns}/{MAX_RESPAWNS}); it rejoins",
                      file=sys.stderr)
            time.sleep(POLL_S)
        if world is not None and world.process.returncode != 0:
            print(f"\nencircle: the world process ended ({_describe(world.process.returncode)}); "
                  f"the robots get {ROBOT_EXIT_S:.0f} s to exit", file=sys.stderr)
        deadline = time.monotonic() + ROBOT_EXIT_S
        while any(c.alive for c in children) and time.monotonic() < deadline:
            time.sleep(POLL_S)
    except (KeyboardInterrupt, _Terminated):
        interrupted = True
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # finish the clean-up first
        stop(children)
        signal.signal(signal.SIGINT, previous_int)
        signal.signal(signal.SIGTERM, previous_term)
        if reader is not None:
            reader.join(timeout=2.0)
        for c in children:
            c.log.close()
        if bar is not None:
            bar.close()
    if not with_world:
        return _robots_only_outcome(run_dir, children, interrupted)
    world_missing = not (run_dir / "metrics.json").exists()
    if world_missing:
        # The world died (or was stopped) before it could write anything: leave a folder that
        # still parses, and say why.
        code = world.process.returncode if world is not None else None
        write_placeholder(run_dir, scenario, "interrupted before the world node was up" if interrupted
                          else f"the world process ended ({_describe(code if code is not None else 0)}) "
                               "without writing metrics.json")
    if world is not None and world.process.returncode != 0:
        _say_if_cut_short(run_dir)
    return _outcome(run_dir, world, [c for c in children if c is not world], interrupted, world_missing)


def _say_if_cut_short(run_dir: Path) -> None:
    """Tell the user a world that died left its recording unfinished, and what to do with it."""
    from encircle_world.recording import RECORDING_DIR

    from .recording_reader import cut_short_note

    try:
        note = cut_short_note(run_dir) if (run_dir / RECORDING_DIR).is_dir() else ""
    except (OSError, ValueError):
        return
    if note:
        print(f"encircle: {note}; `encircle report {run_dir}` reads it as it is, "
              f"`encircle repair {run_dir}` rewrites it whole", file=sys.stderr)


def write_placeholder(run_dir: Path, scenario: Scenario, why: str) -> None:
    """Write what a world process that died before writing anything leaves out: metrics of no step, an empty recording.

    ``metrics.json`` then holds zero steps, ``"interrupted": true`` and ``"world_error": why``;
    ``recording/`` is an empty MCAP rosbag2 (it still opens with rosbags and ``ros2 bag``).
    """
    from .recording_reader import write_empty_recording

    if not (run_dir / "metrics.json").exists():
        summary = MetricsRecorder(scenario).summary()
        summary.update({"interrupted": True, "world_error": why})
        write_metrics(run_dir, summary)
    recording = run_dir / "recording"
    if not recording.exists():
        write_empty_recording(recording)


def _outcome(run_dir: Path, world: Child | None, robots: list[Child], interrupted: bool,
             world_missing: bool = False) -> int:
    metrics_path = run_dir / "metrics.json"
    metrics = json.loads(metrics_path.read_text()) if metrics_path.exists() else None
    if metrics is not None:
        print(metrics_table(metrics))
    print(f"run folder: {run_dir}")
    if interrupted:
        print("encircle: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    children = ([world] if world is not None else []) + robots
    for c in children:
        if c.process.returncode != 0:
            print(f"encircle: {c.name} exited with {_describe(c.process.returncode)} (log: "
                  f"{run_dir / 'logs' / (c.name + '.log')})", file=sys.stderr)
    if world is None:
        return EXIT_FAILED
    if world.process.returncode in (EXIT_BAD_INPUT, EXIT_NOT_STARTED):
        return world.process.returncode
    if any(c.process.returncode == EXIT_BAD_INPUT for c in robots):
        return EXIT_BAD_INPUT
    if metrics is None or world_missing:
        print(f"encircle: the world wrote no {metrics_path}", file=sys.stderr)
        return EXIT_FAILED
    if world.process.returncode != 0 or metrics.get("collisions", 0) or metrics.get("interrupted"):
        return EXIT_FAILED
    status = EXIT_OK
    failed = sorted({f["robot_id"] for f in metrics.get("failed_robots", [])}
                    - set(metrics.get("live_at_end", scenario_ids(metrics))))
    if metrics.get("failed_robots"):
        print(f"encircle: robots failed during the run: {metrics['failed_robots']}; rejoined: "
              f"{metrics.get('rejoined_robots', [])}", file=sys.stderr)
    if failed or any(c.process.returncode != 0 for c in robots):
        status = EXIT_DEGRADED
    return status


def _robots_only_outcome(run_dir: Path, children: list[Child], interrupted: bool) -> int:
    """A robots-only host (``only="robots"``): the world's host holds the metrics."""
    print(f"run folder: {run_dir} (robots only: metrics.json is written by the world's host)")
    if interrupted:
        print("encircle: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    failed = [c for c in children if c.process.returncode != 0]
    for c in failed:
        print(f"encircle: {c.name} exited with {_describe(c.process.returncode)} (log: "
              f"{run_dir / 'logs' / (c.name + '.log')})", file=sys.stderr)
    return EXIT_FAILED if failed else EXIT_OK


def scenario_ids(metrics: dict) -> list[int]:
    """Return the robot ids a metrics.json scores."""
    return [int(i) for i in metrics.get("robots", {})]
