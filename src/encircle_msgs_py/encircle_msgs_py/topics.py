"""Topic names and frame ids of the encircle system (pure Python, no ROS import).

Per-robot topics live under the namespace ``/robot_<id>``; shared topics under ``/radio``,
``/world`` and ``/robots``. Those are the names in the default team namespace ``/``: a team
run in namespace ``/team_a`` (``encircle run --namespace /team_a``) has its world in
``/team_a``, robot i in ``/team_a/robot_<i>`` and every shared topic under ``/team_a``
(``in_team``). A robot node uses relative names for its own topics (``OWN_TOPICS``), so
``--ros-args -r __ns:=...`` and remappings move it, and finds its team as the parent of its
namespace (``team_of``). Frames follow REP 103/105: ``map`` for the world and
``robot_<id>/base_link`` for a robot's body (x forward, y left). The message type of every
topic is given in ``codecs.py`` and its QoS profile in ``qos.py``.
"""

from __future__ import annotations

import re

CLOCK = "/clock"
RADIO_LINKS = "/radio/links"
RADIO_CONSENSUS = "/radio/consensus"
WORLD_TRUTH = "/world/truth"
WORLD_MARKERS = "/world/markers"
WORLD_METRICS = "/world/metrics"
WORLD_STEP = "/world/step"  # the world's announcement that step k's inputs are published
ROBOT_READY = "/robots/ready"  # each robot announces it is up
ROBOTS_SHUTDOWN = "/robots/shutdown"  # the world's end-of-run order to the robots (latched)
WORLD_SUMMARY = "/world/summary"  # the final metrics.json text (latched)
TF = "/tf"  # map → robot_<i>/base_link from each robot's own estimate, where tf2_msgs is installed

MAP_FRAME = "map"

# A robot's own topics, relative to its namespace (``/robot_<i>`` by default).
OWN_TOPICS = {"gps": "gps", "detections": "detections", "reception": "radio_reception", "cmd_vel": "cmd_vel",
              "estimate": "estimate", "target_estimate": "target_estimate", "goal": "goal", "cell": "cell",
              "mode": "mode", "cell_stages": "cell_stages"}

_NAMESPACE = re.compile(r"^/$|^(/[A-Za-z][A-Za-z0-9_]*)+$")


def check_namespace(namespace: str) -> str:
    """Return an absolute ROS namespace as given (``/`` or ``/a/b``); raise ValueError naming what is allowed."""
    if not isinstance(namespace, str) or not _NAMESPACE.match(namespace) or "__" in namespace:
        raise ValueError(f"namespace {namespace!r}: expected '/' or an absolute name such as /team_a "
                         "(tokens of letters, digits and single underscores, each starting with a letter)")
    return namespace


def in_team(name: str, team_namespace: str = "/") -> str:
    """Return a default-namespace topic name (``/radio/consensus``) in a team namespace (``/team_a/radio/consensus``)."""
    team = check_namespace(team_namespace)
    return name if team == "/" else f"{team}{name}"


def relative(name: str) -> str:
    """Return a default-namespace name relative to a node's namespace (``/world/truth`` → ``world/truth``)."""
    return name.lstrip("/")


def team_of(robot_namespace_: str) -> str:
    """Return the team namespace of a robot node's namespace: its parent (``/team_a/robot_1`` → ``/team_a``)."""
    parent = robot_namespace_.rstrip("/").rsplit("/", 1)[0]
    return parent or "/"

ROBOT_PREFIX = "robot_"

_ROBOT_TOPIC = re.compile(r"^/robot_([1-9][0-9]{0,8})(?:/|$)")
_ROBOT_FRAME = re.compile(r"^robot_([1-9][0-9]{0,8})/base_link$")


def _check_id(robot_id: int) -> int:
    if isinstance(robot_id, bool) or not isinstance(robot_id, int) or robot_id < 1:
        raise ValueError(f"robot id must be an integer ≥ 1, got {robot_id!r}")
    return robot_id


def robot_namespace(robot_id: int) -> str:
    """Return the namespace of one robot, ``/robot_<id>``."""
    return f"/{ROBOT_PREFIX}{_check_id(robot_id)}"


def gps(robot_id: int) -> str:
    """Return the robot's GPS fix topic (world → robot)."""
    return f"{robot_namespace(robot_id)}/gps"


def detections(robot_id: int) -> str:
    """Return the robot's camera detections topic (world → robot)."""
    return f"{robot_namespace(robot_id)}/detections"


def reception(robot_id: int) -> str:
    """Return the robot's radio reception topic: whom it hears this step (world → its radio layer)."""
    return f"{robot_namespace(robot_id)}/radio_reception"


def cmd_vel(robot_id: int) -> str:
    """Return the robot's velocity command topic (robot → world)."""
    return f"{robot_namespace(robot_id)}/cmd_vel"


def estimate(robot_id: int) -> str:
    """Return the robot's self-estimate topic (robot → watchers)."""
    return f"{robot_namespace(robot_id)}/estimate"


def target_estimate(robot_id: int) -> str:
    """Return the robot's target-estimate topic (robot → watchers)."""
    return f"{robot_namespace(robot_id)}/target_estimate"


def goal(robot_id: int) -> str:
    """Return the robot's goal topic (robot → watchers)."""
    return f"{robot_namespace(robot_id)}/goal"


def cell(robot_id: int) -> str:
    """Return the robot's safe-cell topic (robot → watchers)."""
    return f"{robot_namespace(robot_id)}/cell"


def mode(robot_id: int) -> str:
    """Return the robot's mode topic (robot → watchers)."""
    return f"{robot_namespace(robot_id)}/mode"


def cell_stages(robot_id: int) -> str:
    """Return the robot's cell-construction stages topic, every few steps (robot → watchers)."""
    return f"{robot_namespace(robot_id)}/cell_stages"


def base_link(robot_id: int) -> str:
    """Return the robot's body frame id, ``robot_<id>/base_link`` (REP 105)."""
    return f"{ROBOT_PREFIX}{_check_id(robot_id)}/base_link"


def robot_id_from_topic(topic: str) -> int | None:
    """Return the robot id of a ``/robot_<id>/...`` topic, or None for any other name."""
    match = _ROBOT_TOPIC.match(topic) if isinstance(topic, str) else None
    return int(match.group(1)) if match else None


def robot_id_from_frame(frame_id: str) -> int | None:
    """Return the robot id of a ``robot_<id>/base_link`` frame, or None for any other frame."""
    match = _ROBOT_FRAME.match(frame_id) if isinstance(frame_id, str) else None
    return int(match.group(1)) if match else None


def robot_topics(robot_id: int) -> dict[str, str]:
    """Return every per-robot topic of one robot, keyed by its short name."""
    return {
        name: fn(robot_id)
        for name, fn in (
            ("gps", gps), ("detections", detections), ("reception", reception), ("cmd_vel", cmd_vel), ("estimate", estimate),
            ("target_estimate", target_estimate), ("goal", goal), ("cell", cell), ("mode", mode),
        )
    }
