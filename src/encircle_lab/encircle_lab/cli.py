"""``encircle``: the project's command line (``./scripts/encircle``).

Sub-commands: ``run`` (the demo: a scenario through the ROS 2 system or the in-process
harness; ``--report`` makes its report at the end), ``report`` (plots and animation of a run
folder, from its recording), ``experiment`` (the paper's experiments over many seeds, locally or
on a Dask cluster), ``results`` (``tables``: the docs' result tables from the results files;
``check``: results older than their code),
``check-scenario`` (validate and print a resolved scenario), ``repair`` (rewrite a recording cut
short by a crash into a whole one), ``soak`` (a long ROS run watched for leaks), ``bench`` (steps/s, stage times,
rounds, bytes and memory of the harness and the ROS layouts, against the raw round floor) and ``topic``
(``list|echo|hz`` on live topics, see ``encircle_msgs_py.topic_tool``). Exit codes: 0
success, 1 a run failed (collision, the world process failed), 2 bad input, 3 the run never
started, 4 degraded (the run ended but a robot failed and did not rejoin, or a robot process
died), 130 interrupted (``launcher.EXIT_*``).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from encircle_msgs_py.scenario import ScenarioError, load_scenario
from encircle_msgs_py.scenario import cli as scenario_cli
from encircle_world.envelope import design_envelope, envelope_warning
from encircle_world.run_files import RunFolderError, RunFolderWriteError, default_run_dir, metrics_table

from . import progress as progress_bar


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="encircle", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a scenario and write its run folder")
    run.add_argument("--scenario", default="default", help="scenario name or path (default: default)")
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--robots", type=int, help="keep only the first N robots")
    run.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    run.add_argument("--out", type=Path, help="run folder (default: runs/<time>-<scenario>-s<seed>); "
                                               "must be new or empty unless --force")
    run.add_argument("--force", action="store_true",
                     help="--out names an earlier run's folder: delete its contents first, then run")
    run.add_argument("--mode", choices=("ros", "harness"), default="ros",
                     help="ros (default): the world and every robot as ROS 2 nodes in their own "
                          "processes; harness: every core in this process, no ROS")
    run.add_argument("--robots-in-one-process", action="store_true",
                     help="ros mode: host every robot node in one process and one executor")
    run.add_argument("--realtime", action="store_true",
                     help="ros mode: the world ticks on the wall clock; a late robot keeps its last command")
    run.add_argument("--respawn", action="store_true",
                     help="ros mode: start a robot process again if it dies during the run (it rejoins)")
    run.add_argument("--respawn-delay", type=float, metavar="S", default=0.0,
                     help="ros mode, with --respawn: wait S s after a robot process died before starting it "
                          "again (default 0)")
    run.add_argument("--command-timeout", type=float, metavar="S",
                     help="ros mode: the world declares a robot failed after S s without its command (default 10)")
    run.add_argument("--world-timeout", type=float, metavar="S",
                     help="ros mode: a robot exits after S s without input from the world (default 30)")
    run.add_argument("--round-timeout", type=float, metavar="S",
                     help="ros mode: a robot re-sends a consensus round after S s, gives up after 2 S (default 2)")
    run.add_argument("--namespace", metavar="NS",
                     help="ros mode: the team namespace: the world in NS, robot i in NS/robot_<i>, the shared "
                          "topics under NS, so several runs share a ROS domain (default /)")
    run.add_argument("--only", choices=("world", "robots"),
                     help="ros mode, across machines: start only the world, or only robots, on this host "
                          "(needs ROS_DOMAIN_ID; see README, Running across machines)")
    run.add_argument("--robot-ids", type=_id_list, metavar="ID,ID,...",
                     help="ros mode: start only these robots on this host (default: all of the scenario's)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--report", action="store_true", help="make the report (plots, animation) at the end")

    check = sub.add_parser("check-scenario", help="validate a scenario and print it resolved")
    check.add_argument("scenario", help="scenario name or path")
    check.add_argument("--seed", type=int)
    check.add_argument("--robot", type=int, metavar="ID", help="print robot ID's configuration: what it knows")

    report = sub.add_parser("report", help="make a run's report (plots, animation) from its recording")
    report.add_argument("run_dir", type=Path, help="the run folder")
    report.add_argument("--robot", type=int, help="the robot of the localisation plot (default: first unicycle)")
    report.add_argument("--no-animation", action="store_true", help="plots only, no GIF/MP4")
    report.add_argument("--format", dest="fmt", choices=("png", "pdf", "svg"), default="png",
                        help="the plots' file format (default png; the animation stays GIF/MP4)")
    report.add_argument("--dpi", type=_positive_number, default=200, help="the plots' resolution (default 200)")
    report.add_argument("--quiet", action="store_true", help="no progress line")

    repair = sub.add_parser("repair", help="rewrite a recording cut short by a crash into a whole one, in place")
    repair.add_argument("run_dir", type=Path, help="the run folder")

    soak = sub.add_parser("soak", help="run the default scenario in ROS for M minutes, target path looped; "
                                       "fail on memory growth or a falling step rate")
    soak.add_argument("--minutes", type=float, required=True, help="how long to run (wall minutes)")
    soak.add_argument("--sample-s", type=float, default=60.0, help="seconds between samples (default 60)")
    soak.add_argument("--warmup-minutes", type=float, default=5.0,
                      help="judge growth from the sample at this minute to the end (default 5)")
    soak.add_argument("--scenario", default="default", help="scenario name or path (default: default)")
    soak.add_argument("--robots", type=int, help="keep only the first N robots")
    soak.add_argument("--out", type=Path, help="run folder (default: runs/soak-<time>-<scenario>-s<seed>)")

    experiment = sub.add_parser("experiment", help="run one of the paper's experiments over many seeds")
    experiment.add_argument("name", choices=("fig5", "table1", "table2", "table3", "fig7", "loss", "safety", "all"))
    experiment.add_argument("--seeds", type=int,
                            help="how many seeds (default: 20 for fig5/table1/safety, 10 for tables, "
                                 "10 per level for loss)")
    experiment.add_argument("--jobs", type=int, help="parallel processes (default: every core)")
    experiment.add_argument("--cluster", metavar="ADDRESS",
                            help="run the runs on the Dask cluster whose scheduler listens at ADDRESS "
                                 "(tcp://host:8786; see docs/studies.md) instead of local processes")
    experiment.add_argument("--cluster-timeout", type=float, default=10.0, metavar="S",
                            help="with --cluster: give up connecting to the scheduler after S s (default 10)")
    experiment.add_argument("--out", type=Path, default=Path("results"), help="results folder (default: results)")
    experiment.add_argument("--tiny", "--quick", action="store_true", help="a few steps and two seeds (for tests)")
    experiment.add_argument("--quiet", action="store_true", help="no progress line")
    experiment.add_argument("--no-detection-bound", dest="detection_bound", action="store_false",
                            help="safety: run with cell.detection_bound off (the paper's cell; see README)")
    again = experiment.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="take the runs already recorded under the results folder with the same scenario, "
                            "seed and code version, make only the missing ones (the default)")
    again.add_argument("--fresh", action="store_true", help="ignore the recorded runs: make every run again")

    results = sub.add_parser("results", help="the docs' result tables and the results' provenance")
    results_sub = results.add_subparsers(dest="results_command", required=True)
    tables = results_sub.add_parser("tables", help="rewrite the <!-- results:NAME --> blocks of README.md and "
                                                   "docs/*.md from the results files")
    tables.add_argument("--check", action="store_true", help="change nothing; exit 1 if a block is out of date")
    for each in (tables, results_sub.add_parser("check", help="list the results older than the code they "
                                                              "depend on (exit 1 if any)")):
        each.add_argument("--results", type=Path, help="results folder (default: results/ of the repository)")
        each.add_argument("--root", type=Path, help="the repository (default: the one holding this source)")

    bench = sub.add_parser("bench", help="benchmark the harness and the ROS layouts against the raw round floor")
    from .bench import add_arguments as add_bench_arguments

    add_bench_arguments(bench)

    topic = sub.add_parser("topic", add_help=False, help="list, echo or measure live topics (try: topic --help)")
    topic.add_argument("topic_args", nargs=argparse.REMAINDER)
    return parser


def _positive_number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive number")
    return value


def _id_list(text: str) -> tuple[int, ...]:
    try:
        ids = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of robot ids") from None
    if not ids:
        raise argparse.ArgumentTypeError("no robot ids given")
    return ids


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["topic"]:  # every later argument, options included, is the topic tool's
        from encircle_msgs_py.topic_tool import main as topic_main

        return topic_main(argv[1:])
    args = build_parser().parse_args(argv)
    if args.command == "check-scenario":
        extra = ["--seed", str(args.seed)] if args.seed is not None else []
        extra += ["--robot", str(args.robot)] if args.robot is not None else []
        return scenario_cli.main([args.scenario, *extra])
    if args.command == "run":
        return _run(args)
    if args.command == "report":
        return _report(args.run_dir, args.robot, not args.no_animation, args.fmt, args.dpi, args.quiet)
    if args.command == "soak":
        return _soak(args)
    if args.command == "repair":
        return _repair(args.run_dir)
    if args.command == "experiment":
        return _experiment(args, argv)
    if args.command == "results":
        from .results_docs import main_from_args as results_main

        return results_main(args)
    if args.command == "bench":
        from .bench import main_from_args

        return main_from_args(args)
    return 2


def _load(args: argparse.Namespace):
    overrides: dict = {}
    if args.duration is not None:
        overrides["end"] = {"kind": "duration", "duration_s": args.duration}
    scenario = load_scenario(args.scenario, seed=args.seed, overrides=overrides or None)
    if args.robots is not None:
        from encircle_msgs_py.scenario.loader import with_robot_count

        try:
            scenario = with_robot_count(scenario, args.robots)
        except ValueError as err:
            raise ScenarioError([f"--robots: {err}"]) from None
    return scenario


ROS_ONLY_OPTIONS = ("robots_in_one_process", "realtime", "respawn", "respawn_delay", "command_timeout",
                    "world_timeout", "round_timeout", "only", "robot_ids", "namespace")


def _option_problem(args: argparse.Namespace) -> str:
    """Return what is wrong with ``run``'s options before any scenario is read ('' if nothing)."""
    if args.duration is not None and not 0.0 < args.duration < float("inf"):
        return f"--duration: {args.duration:g} is not a positive number of seconds"
    if args.mode == "harness":
        given = [f"--{name.replace('_', '-')}" for name in ROS_ONLY_OPTIONS
                 if getattr(args, name) not in (None, False, 0.0)]
        if given:
            return f"{', '.join(given)}: only with --mode ros (the harness runs every core in this process)"
    return ""


def _run(args: argparse.Namespace) -> int:
    problem = _option_problem(args)
    if problem:
        print(f"encircle run: {problem}", file=sys.stderr)
        return 2
    try:
        scenario = _load(args)
    except ScenarioError as err:
        for problem in err.problems:
            print(problem, file=sys.stderr)
        return 2
    problem = _timeout_problem(args)
    if problem:
        print(f"encircle run: {problem}", file=sys.stderr)
        return 2
    run_dir = args.out if args.out is not None else default_run_dir(scenario)
    warning = envelope_warning(design_envelope(scenario))
    if warning:  # said before the run and again in its summary (metrics.json, the table)
        print(f"encircle run: WARNING: {warning}", file=sys.stderr)
    try:
        return _run_in(args, scenario, run_dir)
    except RunFolderError as err:
        print(f"encircle run: {err}", file=sys.stderr)
        return 2


def _run_in(args: argparse.Namespace, scenario, run_dir: Path) -> int:
    if args.mode == "ros":
        from .launcher import run_ros

        world_params = {} if args.command_timeout is None else {"command_timeout_s": args.command_timeout}
        robot_params = {name: value for name, value in (("world_timeout_s", args.world_timeout),
                                                         ("round_timeout_s", args.round_timeout)) if value is not None}
        code = run_ros(scenario, run_dir, robots_in_one_process=args.robots_in_one_process,
                       realtime=args.realtime, quiet=args.quiet, respawn=args.respawn,
                       respawn_delay_s=args.respawn_delay, world_params=world_params, robot_params=robot_params,
                       only=args.only, robot_ids=args.robot_ids, force=args.force,
                       namespace=args.namespace or "/")
        if args.report and code != 130:
            code = max(code, _report(Path(run_dir).resolve(), None, True))
        return code
    from .harness_recording import run_recorded

    bar = None if args.quiet else progress_bar.ProgressBar(scenario)
    stop = _StepInterrupt()

    def on_step(world, modes):
        if bar is not None:
            bar.update(world.t_s, Counter(modes.values()), world.last_clearance.min_clearance_m)
        if stop.requested:  # Ctrl-C lands between steps: the recording stays whole
            raise KeyboardInterrupt

    try:
        with stop:
            result = run_recorded(scenario, run_dir, progress=on_step, force=args.force)
    except KeyboardInterrupt:
        print(f"\nencircle: interrupted; run folder {run_dir} (recording closed)", file=sys.stderr)
        return 130
    except RunFolderWriteError as err:
        print(f"\nencircle run: the run folder stopped taking writes: {err}; run stopped, the files already "
              "written stay readable", file=sys.stderr)
        return 1
    finally:
        if bar is not None:
            bar.close()
    print(metrics_table(result.metrics))
    print(f"run folder: {run_dir}")
    code = 1 if result.metrics.get("collisions", 0) else 0
    if args.report:
        code = max(code, _report(run_dir, None, True))
    return code


def _timeout_problem(args: argparse.Namespace) -> str:
    """Return why the timeouts do not fit together ('' if they do)."""
    for name in ("command_timeout", "world_timeout", "round_timeout"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            return f"--{name.replace('_', '-')}: {value} is not a positive number of seconds"
    if not 0.0 <= args.respawn_delay < float("inf"):
        return f"--respawn-delay: {args.respawn_delay} is not a number of seconds >= 0"
    if args.respawn_delay and not args.respawn:
        return "--respawn-delay: only means something with --respawn"
    command = 10.0 if args.command_timeout is None else args.command_timeout
    round_ = 2.0 if args.round_timeout is None else args.round_timeout
    if command <= 2 * round_:
        # A robot waits 2 round timeouts for a silent neighbour before it goes on without it;
        # a shorter command timeout would declare the whole team failed with the one robot.
        return (f"--command-timeout ({command:g} s) must exceed twice the round timeout ({round_:g} s), "
                "or a robot waiting for a silent neighbour is declared failed with it")
    return ""


class _StepInterrupt:
    """While active, a first Ctrl-C only sets ``requested`` (acted on between steps); a second one raises."""

    def __init__(self) -> None:
        self.requested = False
        self._previous = None

    def __enter__(self) -> _StepInterrupt:
        self._previous = signal.signal(signal.SIGINT, self._on_signal)
        return self

    def __exit__(self, *exc: object) -> None:
        signal.signal(signal.SIGINT, self._previous)

    def _on_signal(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True


def _report(run_dir: Path, robot: int | None, animation: bool, fmt: str = "png", dpi: float = 200,
            quiet: bool = False) -> int:
    from .recording_reader import cut_short_note
    from .report import make_report

    task = None if quiet else progress_bar.TaskProgress()
    try:
        files = make_report(run_dir, robot_id=robot, with_animation=animation, fmt=fmt, dpi=dpi, progress=task)
        note = cut_short_note(run_dir)
    except (FileNotFoundError, ValueError) as err:
        print(f"encircle report: {err}", file=sys.stderr)
        return 2
    finally:
        if task is not None:
            task.close()
    if note:
        print(f"encircle report: {note}; the report shows every step up to there "
              f"(encircle repair {run_dir} makes the recording whole for other tools)", file=sys.stderr)
    for f in files:
        print(f"report: {f}")
    return 0


def _soak(args: argparse.Namespace) -> int:
    from .soak import run_soak

    for name in ("minutes", "sample_s"):
        value = getattr(args, name)
        if not 0 < value < float("inf"):
            print(f"encircle soak: --{name.replace('_', '-')}: {value} is not a positive number", file=sys.stderr)
            return 2
    if not 0 <= args.warmup_minutes < float("inf"):
        print(f"encircle soak: --warmup-minutes: {args.warmup_minutes} is not a number >= 0", file=sys.stderr)
        return 2
    try:
        return run_soak(args.minutes, args.sample_s, args.warmup_minutes, args.scenario, args.robots, args.out)
    except ScenarioError as err:
        for problem in err.problems:
            print(problem, file=sys.stderr)
        return 2


def _repair(run_dir: Path) -> int:
    from encircle_world.recording import RECORDING_DIR

    from .recording_reader import repair

    if not (run_dir / RECORDING_DIR).is_dir():
        print(f"encircle repair: {run_dir}: no {RECORDING_DIR}/ folder to repair", file=sys.stderr)
        return 2
    try:
        done = repair(run_dir)
    except (FileNotFoundError, ValueError) as err:
        print(f"encircle repair: {err}", file=sys.stderr)
        return 2
    end = "" if done.last_stamp_ns is None else f" up to t = {done.last_stamp_ns / 1e9:.2f} s"
    if done.was_complete:
        print(f"repair: {done.recording} is whole ({done.messages} messages{end}); nothing to do")
    else:
        print(f"repair: {done.recording}: kept {done.messages} complete messages{end}, dropped the torn tail "
              f"({done.dropped_bytes} bytes), wrote a fresh summary, footer and metadata.yaml")
    return 0


def _experiment(args: argparse.Namespace, argv: list[str]) -> int:
    from .experiments import run_experiment
    from .provenance import command_line
    from .study import RunsFailed
    from .task_pool import ClusterError

    if args.cluster is not None and not args.cluster_timeout > 0:
        print(f"encircle experiment: --cluster-timeout: {args.cluster_timeout} is not a positive number of seconds",
              file=sys.stderr)
        return 2
    try:
        folder = run_experiment(args.name, seeds=args.seeds, jobs=args.jobs, out=args.out, tiny=args.tiny,
                                progress=not args.quiet, fresh=args.fresh, detection_bound=args.detection_bound,
                                cluster=args.cluster, connect_timeout_s=args.cluster_timeout,
                                command=command_line(argv))
    except KeyboardInterrupt:
        print("\nencircle: interrupted (the finished runs are recorded; run again to go on)", file=sys.stderr)
        return 130
    except ClusterError as err:
        print(f"encircle experiment: {err}", file=sys.stderr)
        return 2
    except RunsFailed as err:
        print(f"encircle experiment: {err}", file=sys.stderr)
        return 1
    except ValueError as err:
        print(f"encircle experiment: {err}", file=sys.stderr)
        return 2
    from .experiments import EXPERIMENTS

    names = [args.name] if args.name != "all" else list(EXPERIMENTS)
    for name in names:
        print((args.out / name / ("summary.md" if name == "safety" else f"{name}.md")).read_text())
    print(f"results in {folder.parent if args.name == 'all' else folder}")
    return 0

if __name__ == "__main__":
    sys.exit(main())
