"""``encircle topic list|echo|hz``: inspect live topics with rclpy alone (no ros2 command line).

* ``list [--spin-time S]``: discover the graph for S seconds, print ``name [type]`` sorted.
* ``echo TOPIC [--once] [--count N] [--timeout S]``: print each message in the YAML form of
  ``ros2 topic echo``, each followed by ``---``.
* ``hz TOPIC [--window N] [--duration S]``: print the average rate, min, max and standard
  deviation of the message period every second, like ``ros2 topic hz`` (wall-clock arrival
  times).

The topic's type is resolved from the graph, and the subscription takes a QoS compatible with
every publisher (reliable only if all are, transient-local only if all are). Every wait is
bounded; Ctrl-C exits cleanly with status 0. Exit status 1: topic not found, or fewer messages
than asked for before the timeout; 2: bad arguments.
"""

from __future__ import annotations

import argparse
import array
import importlib
import os
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import rclpy
import yaml
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

DISCOVERY_TIMEOUT_S = 10.0  # how long echo and hz wait for a topic to appear, by default
SPIN_STEP_S = 0.05
ECHO_DEPTH = 100
REPORT_PERIOD_S = 1.0

try:  # the formatter of ``ros2 topic echo`` itself, when it is installed
    from rosidl_runtime_py import message_to_yaml as _ros_message_to_yaml
except ImportError:  # pragma: no cover - depends on the installation
    _ros_message_to_yaml = None


def _plain(value: Any) -> Any:
    """Return a message field as plain YAML data, as rosidl_runtime_py converts it."""
    if isinstance(value, bytes):
        return "".join(chr(c) for c in value)
    if isinstance(value, np.generic):  # before float: np.float64 is a float
        return value.item()
    if isinstance(value, str | bool | int | float) or value is None:
        return value
    if isinstance(value, list | tuple | array.array | np.ndarray):
        return [_plain(v) for v in value]
    if hasattr(value, "get_fields_and_field_types"):
        return {name: _plain(getattr(value, name)) for name in value.get_fields_and_field_types()}
    return str(value)


def message_to_yaml(msg: Any) -> str:
    """Return a message in the block YAML form ``ros2 topic echo`` prints."""
    if _ros_message_to_yaml is not None:
        return _ros_message_to_yaml(msg)
    return yaml.safe_dump(_plain(msg), allow_unicode=True, width=sys.maxsize,
                          default_flow_style=False, sort_keys=False)


def import_message_type(type_name: str) -> type:
    """Return the message class of ``pkg/msg/Type``."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise ValueError(f"not a message type name: {type_name!r} (expected pkg/msg/Type)")
    return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])


def compatible_qos(publishers: Sequence[Any], depth: int = ECHO_DEPTH) -> QoSProfile:
    """Return a subscription QoS that matches every publisher (as ``ros2 topic echo`` does)."""
    profiles = [p.qos_profile for p in publishers]
    reliable = bool(profiles) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in profiles)
    latched = bool(profiles) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable or not profiles else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class _Session:
    """A private rclpy context with one hidden node and its executor."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node(f"_encircle_topic_{os.getpid()}", context=self.context,
                         start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, deadline: float, done: Callable[[], bool] = lambda: False) -> bool:
        """Spin until ``done()`` or the monotonic ``deadline``; return ``done()``."""
        while not done():
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return done()
            self.executor.spin_once(timeout_sec=min(SPIN_STEP_S, remaining))
        return True

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def topic_types(self) -> dict[str, list[str]]:
        return dict(self.node.get_topic_names_and_types())

    def resolve(self, topic: str, deadline: float) -> tuple[type, QoSProfile] | str:
        """Wait for ``topic`` and its publishers; return (class, QoS) or an error text."""
        found: dict[str, list[str]] = {}

        def ready() -> bool:
            found.update(self.topic_types())
            return topic in found and bool(self.node.get_publishers_info_by_topic(topic))

        self.spin_until(deadline, ready)
        types = found.get(topic)
        if not types:
            return f"topic {topic} not found"
        if len(types) > 1:
            return f"topic {topic} carries several types: {', '.join(types)}"
        try:
            cls = import_message_type(types[0])
        except (ImportError, AttributeError, ValueError) as exc:
            return f"cannot load the type {types[0]} of {topic}: {exc}"
        return cls, compatible_qos(self.node.get_publishers_info_by_topic(topic))


def _absolute(topic: str) -> str:
    return topic if topic.startswith("/") else "/" + topic


def _list(session: _Session, args: argparse.Namespace) -> int:
    session.spin_until(time.monotonic() + args.spin_time)
    for name, types in sorted(session.topic_types().items()):
        print(f"{name} [{', '.join(types)}]")
    return 0


def _echo(session: _Session, args: argparse.Namespace) -> int:
    start = time.monotonic()
    deadline = start + (args.timeout if args.timeout is not None else DISCOVERY_TIMEOUT_S)
    resolved = session.resolve(args.topic, deadline)
    if isinstance(resolved, str):
        print(resolved, file=sys.stderr)
        return 1
    cls, qos = resolved
    wanted = 1 if args.once else args.count
    printed = 0

    def on_message(msg: Any) -> None:
        nonlocal printed
        if wanted is None or printed < wanted:
            print(message_to_yaml(msg), end="")
            print("---", flush=True)
            printed += 1

    session.node.create_subscription(cls, args.topic, on_message, qos)
    end = start + args.timeout if args.timeout is not None else float("inf")
    session.spin_until(end, lambda: wanted is not None and printed >= wanted)
    if wanted is not None and printed < wanted:
        print(f"{printed} of {wanted} messages on {args.topic} before the timeout", file=sys.stderr)
        return 1
    return 0


def _hz_line(arrivals: deque[float]) -> str:
    periods = np.diff(np.asarray(arrivals))
    rate = 1.0 / float(np.mean(periods))
    return (f"average rate: {rate:.3f}\n\tmin: {np.min(periods):.3f}s max: {np.max(periods):.3f}s "
            f"std dev: {np.std(periods):.5f}s window: {len(arrivals)}")


def _hz(session: _Session, args: argparse.Namespace) -> int:
    start = time.monotonic()
    resolved = session.resolve(args.topic, start + DISCOVERY_TIMEOUT_S)
    if isinstance(resolved, str):
        print(resolved, file=sys.stderr)
        return 1
    cls, qos = resolved
    arrivals: deque[float] = deque(maxlen=args.window + 1)
    count = {"new": 0, "reports": 0}

    def on_message(_raw: bytes) -> None:
        arrivals.append(time.monotonic())
        count["new"] += 1

    session.node.create_subscription(cls, args.topic, on_message, qos, raw=True)
    end = time.monotonic() + args.duration if args.duration is not None else float("inf")
    while time.monotonic() < end:
        session.spin_until(min(end, time.monotonic() + REPORT_PERIOD_S))
        if count["new"] and len(arrivals) >= 2:
            print(_hz_line(arrivals), flush=True)
            count["reports"] += 1
        elif time.monotonic() < end:
            print("no new messages", flush=True)
        count["new"] = 0
    if not count["reports"]:
        print(f"fewer than two messages on {args.topic}", file=sys.stderr)
        return 1
    return 0


def _positive(kind: type) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        value = kind(text)
        if value <= 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {text}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="encircle topic", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="verb", required=True)
    ls = sub.add_parser("list", help="print every topic and its type")
    ls.add_argument("--spin-time", type=_positive(float), default=1.0,
                    help="seconds to discover the graph (default 1)")
    echo = sub.add_parser("echo", help="print the messages of a topic")
    echo.add_argument("topic", type=_absolute)
    echo.add_argument("--once", action="store_true", help="print one message and exit")
    echo.add_argument("--count", type=_positive(int), help="print N messages and exit")
    echo.add_argument("--timeout", type=_positive(float),
                      help=f"give up after S seconds (default: wait {DISCOVERY_TIMEOUT_S:g} s for the topic, "
                           "then print until Ctrl-C)")
    hz = sub.add_parser("hz", help="print the rate of a topic")
    hz.add_argument("topic", type=_absolute)
    hz.add_argument("--window", type=_positive(int), default=10_000, help="periods averaged (default 10000)")
    hz.add_argument("--duration", type=_positive(float), help="stop after S seconds (default: until Ctrl-C)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``encircle topic``; return the exit status."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help or a usage error
        return int(exc.code or 0)
    verbs = {"list": _list, "echo": _echo, "hz": _hz}
    session = _Session()
    try:
        return verbs[args.verb](session, args)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        session.close()


if __name__ == "__main__":
    sys.exit(main())
