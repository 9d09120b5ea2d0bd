"""Which robots one robot process hosts: the configs named by the node's parameters and options.

No ROS here: the robot node hands in its ``config``, ``robot_id``, ``scenario`` and ``seed``
parameters and its ``--all`` / ``--ids`` / ``--team-namespace`` options (``parse_options``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from encircle_msgs_py.robot_config import (
    RobotConfig,
    RobotConfigError,
    config_path,
    configs_from_scenario,
    load_robot_config,
)


def _config_folder_ids(folder: Path) -> tuple[int, ...]:
    """Return the robot ids of a folder of config files (``robot_<id>.yaml``), ascending."""
    ids = []
    for path in folder.glob("robot_*.yaml"):
        tail = path.stem[len("robot_"):]
        if tail.isdigit():
            ids.append(int(tail))
    if not ids:
        raise RobotConfigError([f"{folder}: no robot_<id>.yaml config file in this folder"])
    return tuple(sorted(ids))


def read_configs(config: str, robot_id: int, scenario: str, seed: int, all_robots: bool = False,
                 some: str = "") -> list[RobotConfig]:
    """Return the configs of the robots to host, from the node parameters and options.

    ``config``: a config file (one robot), or a folder of them (with ``--all``, ``--ids`` or
    ``robot_id``). Without it, ``scenario`` (+ ``seed`` ≥ 0) and ``robot_id`` / ``--ids`` /
    ``--all``: the configs are cut from the scenario, which is dropped at once.
    """
    ids: tuple[int, ...] | None = None
    if some:
        try:
            ids = tuple(int(i) for i in some.split(",") if i.strip())
        except ValueError:
            raise ValueError(f"--ids {some!r}: not a comma-separated list of robot ids") from None
    elif not all_robots and robot_id >= 1:
        ids = (robot_id,)
    if config:
        path = Path(config)
        if not path.is_dir():
            if all_robots or some:
                raise ValueError(f"config {config!r} is one robot's file; --all and --ids need a folder of them")
            loaded = load_robot_config(path)
            if robot_id >= 1 and robot_id != loaded.robot_id:
                raise ValueError(f"robot_id {robot_id} does not match config {config!r} (robot {loaded.robot_id})")
            return [loaded]
        ids = _config_folder_ids(path) if ids is None else ids
        return [load_robot_config(config_path(path, i)) for i in ids]
    if ids is None and not all_robots:
        raise ValueError("set the config parameter (--ros-args -p config:=<file>), or robot_id with scenario "
                         "(-p robot_id:=<id> -p scenario:=<path|name>), or pass --all")
    return list(configs_from_scenario(scenario, seed=None if seed < 0 else seed, robot_ids=ids).values())


def parse_options(argv: list[str]) -> argparse.Namespace:
    """Return the robot node's own options (``--all``, ``--ids``, ``--team-namespace``) from ``argv`` without ROS args."""
    parser = argparse.ArgumentParser(
        prog="robot_node", description="The robot node: one agent core behind its ROS 2 topics, in lockstep with the world.")
    parser.add_argument("--all", action="store_true", help="host every robot of the scenario in this process")
    parser.add_argument("--ids", default="", help="host these robots (comma-separated ids) in this process")
    parser.add_argument("--team-namespace", default="/", metavar="NS",
                        help="the team's namespace: robot i in NS/robot_<i>, the shared topics under NS (default /)")
    return parser.parse_args(argv)
