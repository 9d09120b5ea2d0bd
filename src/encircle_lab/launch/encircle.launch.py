"""``ros2 launch encircle_lab encircle.launch.py``: the world and one robot node per robot of a scenario.

Arguments as ``encircle run``'s options: ``scenario`` (a shipped name or a path, default
``default``), ``seed``, ``robots`` (keep the first N), ``out`` (the run folder, default
``runs/<time>-<scenario>-s<seed>``), ``namespace`` (the team namespace, default ``/``). The nodes are ``encircle_lab.launcher.node_specs``, the
list ``encircle run --mode ros`` starts too. Unlike ``encircle run`` this leaves
``ROS_DOMAIN_ID`` and the discovery range as the shell has them, shows no progress bar and
prints no metrics table: the run folder holds them.
"""

from __future__ import annotations

from encircle_lab.launcher import NodeSpec, launch_plan
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

ARGUMENTS = {
    "scenario": ("default", "scenario name or path"),
    "seed": ("", "override the scenario's seed (empty: the scenario's own)"),
    "robots": ("", "keep only the first N robots (empty: all)"),
    "out": ("", "run folder (empty: runs/<time>-<scenario>-s<seed>)"),
    "namespace": ("/", "team namespace: the world in it, robot i in <namespace>/robot_<i>"),
}


def ros_node(spec: NodeSpec) -> Node:
    """Return the launch_ros node of one of the run's nodes (its output labelled world, robot_<i>).

    No shutdown on the world's exit: the robots obey its shutdown order and exit 0 on their
    own (or after ``world_timeout_s`` without it), and the launch ends when every node has.
    """
    # Parameters as ``-p name:=value`` ROS arguments, not a params file: the command is then
    # exactly ``encircle run``'s, only the executable is looked up in the package.
    return Node(package=spec.package, executable=spec.executable, exec_name=spec.name, output="screen",
                arguments=list(spec.arguments), ros_arguments=spec.ros_arguments())


def _optional_int(context, name: str) -> int | None:
    text = LaunchConfiguration(name).perform(context).strip()
    if not text:
        return None
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"launch argument {name}: {text!r} is not an integer") from None


def _nodes(context, *args, **kwargs) -> list[Node]:
    _, specs = launch_plan(LaunchConfiguration("scenario").perform(context), _optional_int(context, "seed"),
                           _optional_int(context, "robots"), LaunchConfiguration("out").perform(context) or None,
                           LaunchConfiguration("namespace").perform(context) or "/")
    return [ros_node(spec) for spec in specs]


def generate_launch_description() -> LaunchDescription:
    """Declare the arguments; resolve the scenario and make the nodes when the launch runs."""
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=text)
          for name, (default, text) in ARGUMENTS.items()),
        OpaqueFunction(function=_nodes),
    ])
