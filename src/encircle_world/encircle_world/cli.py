"""``encircle``: the project's command line (``./scripts/encircle``).

Sub-commands: ``run`` (the demo: a scenario through the ROS 2 system or the in-process
harness), ``check-scenario`` (validate and print a resolved scenario) and ``topic``
(``list|echo|hz`` on live topics, see ``encircle_msgs_py.topic_tool``). Exit codes: 0
success, 1 a run failed (collision, dead node), 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from encircle_msgs_py.scenario import ScenarioError, load_scenario
from encircle_msgs_py.scenario import cli as scenario_cli

from . import progress as progress_bar
from .run_folder import default_run_dir, metrics_table, write_metrics, write_scenario, write_trajectories


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="encircle", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a scenario and write its run folder")
    run.add_argument("--scenario", default="default", help="scenario name or path (default: default)")
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--robots", type=int, help="keep only the first N robots")
    run.add_argument("--duration", type=float, help="stop after this many simulated seconds")
    run.add_argument("--out", type=Path, help="run folder (default: runs/<time>-<scenario>-s<seed>)")
    run.add_argument("--mode", choices=("ros", "harness"), default="ros",
                     help="ros (default): the world and every robot as ROS 2 nodes in their own "
                          "processes; harness: every core in this process, no ROS")
    run.add_argument("--robots-in-one-process", action="store_true",
                     help="ros mode: host every robot node in one process and one executor")
    run.add_argument("--realtime", action="store_true",
                     help="ros mode: the world ticks on the wall clock; a late robot keeps its last command")
    run.add_argument("--quiet", action="store_true", help="no progress bar")

    check = sub.add_parser("check-scenario", help="validate a scenario and print it resolved")
    check.add_argument("scenario", help="scenario name or path")
    check.add_argument("--seed", type=int)

    topic = sub.add_parser("topic", add_help=False, help="list, echo or measure live topics (try: topic --help)")
    topic.add_argument("topic_args", nargs=argparse.REMAINDER)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["topic"]:  # every later argument, options included, is the topic tool's
        from encircle_msgs_py.topic_tool import main as topic_main

        return topic_main(argv[1:])
    args = build_parser().parse_args(argv)
    if args.command == "check-scenario":
        extra = ["--seed", str(args.seed)] if args.seed is not None else []
        return scenario_cli.main([args.scenario, *extra])
    if args.command == "run":
        return _run(args)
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


def _run(args: argparse.Namespace) -> int:
    try:
        scenario = _load(args)
    except ScenarioError as err:
        for problem in err.problems:
            print(problem, file=sys.stderr)
        return 2
    run_dir = args.out if args.out is not None else default_run_dir(scenario)
    if args.mode == "ros":
        from .launcher import run_ros

        return run_ros(scenario, run_dir, robots_in_one_process=args.robots_in_one_process,
                       realtime=args.realtime, quiet=args.quiet)
    from .harness import run_harness

    write_scenario(run_dir, scenario)
    bar = None if args.quiet else progress_bar.ProgressBar(scenario)

    def on_step(world, modes):
        if bar is not None:
            bar.update(world.t_s, Counter(modes.values()), world.last_clearance.min_clearance_m)

    try:
        result = run_harness(scenario, progress=on_step)
    except KeyboardInterrupt:
        print("\nencircle: interrupted", file=sys.stderr)
        return 130
    finally:
        if bar is not None:
            bar.close()
    write_metrics(run_dir, result.metrics)
    write_trajectories(run_dir, times_s=result.times_s, positions_m=result.positions_m,
                       headings_rad=result.headings_rad, target_m=result.target_m,
                       estimates_m=result.estimates_m, target_estimates_m=result.target_estimates_m,
                       goals_m=result.goals_m, min_clearance_m=result.min_clearance_m)
    print(metrics_table(result.metrics))
    print(f"run folder: {run_dir}")
    return 1 if result.metrics.get("collisions", 0) else 0


if __name__ == "__main__":
    sys.exit(main())
