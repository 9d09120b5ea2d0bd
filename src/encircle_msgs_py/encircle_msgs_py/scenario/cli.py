"""``check-scenario PATH_OR_NAME [--seed K] [--robot ID]``: validate a scenario and print it resolved.

With ``--robot ID``: print instead what robot ID knows, its configuration (``robot_config``),
as the launcher ships it to the robot's node. Exit code 0 with the YAML on stdout, or 2 with
one problem per line on stderr.
"""

from __future__ import annotations

import argparse
import sys

from .loader import ScenarioError, available_scenarios, load_scenario, resolved_yaml

COMMAND = "check-scenario"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"encircle {COMMAND}",
        description="Validate a scenario file and print it with every default filled in.",
        epilog="Packaged scenarios: " + (", ".join(available_scenarios()) or "(none)"),
    )
    parser.add_argument("scenario", metavar="PATH_OR_NAME", help="a .yaml file, or the name of a packaged scenario")
    parser.add_argument("--seed", type=int, default=None, help="replace the file's seed (before the robot generator runs)")
    parser.add_argument("--robot", type=int, default=None, metavar="ID",
                        help="print robot ID's configuration (what it knows) instead of the scenario")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``check-scenario``; return 0 if the scenario is valid, 2 otherwise."""
    args_in = list(sys.argv[1:] if argv is None else argv)
    if args_in[:1] == [COMMAND]:
        args_in = args_in[1:]
    try:
        args = _parser().parse_args(args_in)
    except SystemExit as exc:  # argparse has printed the usage and the error
        return 0 if exc.code in (0, None) else 2
    try:
        scenario = load_scenario(args.scenario, seed=args.seed)
    except ScenarioError as exc:
        for line in exc.problems:
            print(line, file=sys.stderr)
        return 2
    if args.robot is None:
        sys.stdout.write(resolved_yaml(scenario))
        return 0
    from ..robot_config import robot_config  # it imports the loader: not at module level

    if args.robot not in scenario.robot_ids:
        print(f"--robot: {args.robot} is not a robot of scenario {scenario.name!r}; allowed: "
              f"{', '.join(map(str, scenario.robot_ids))}", file=sys.stderr)
        return 2
    sys.stdout.write(robot_config(scenario, args.robot).to_yaml())
    return 0


if __name__ == "__main__":
    sys.exit(main())
