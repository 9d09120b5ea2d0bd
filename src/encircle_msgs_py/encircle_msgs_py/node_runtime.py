"""The node runtime every encircle node shares: executor, spin loop, stop signal, parameters, QoS.

ROS plumbing only, no protocol: the robot node, the world node and the round floor run their
executors with ``make_executor`` and ``spin_until`` (their ``main`` with ``run_nodes``), turn signals into a polled flag with
``StopRequest``, read float parameters with ``declare_float``, log a lockstep's lines with
``log_line`` and drop a codec's rejections with ``dropped``. It lives in the contract
package so that ``encircle_agent`` and ``encircle_world`` share it without importing each other.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.task import Future

from . import qos
from .codecs import Rejection
from .rejections import RejectionLog
from .robot_config import RobotConfig


def make_executor(context: rclpy.context.Context | None = None) -> Executor:
    """Return rclpy's EventsExecutor when this installation has one, else a SingleThreadedExecutor."""
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


SPIN_SLICE_S = 0.05  # only how soon the loop sees done(): callbacks run within a slice


def spin_until(executor: Executor, done: Callable[[], bool], timeout_s: float | None = None,
               slice_s: float | None = None) -> bool:
    """Spin until ``done()`` holds; return False if ``timeout_s`` (wall clock) passed first.

    By default ``done()`` is checked after every callback. With ``slice_s`` (the nodes' main
    loops: ``SPIN_SLICE_S``) the executor runs in slices of that length
    (``spin_until_future_complete`` on a future that never completes) and ``done()`` is checked
    between them: the EventsExecutor then dispatches a slice's events in C++ instead of
    returning to Python after each one (about a quarter more rounds per second over the raw
    round barrier).
    """
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    never = Future()
    while not done():
        if deadline is not None and time.monotonic() > deadline:
            return False
        if slice_s is None:
            executor.spin_once(timeout_sec=0.05)
        else:
            executor.spin_until_future_complete(never, timeout_sec=slice_s)
    return True


class StopRequest:
    """Turn SIGINT and SIGTERM into a flag the spin loop polls, so no exception hits a callback.

    A second signal raises ``KeyboardInterrupt`` (the impatient Ctrl-C). Use with
    ``rclpy.init(signal_handler_options=SignalHandlerOptions.NO)``.
    """

    def __init__(self) -> None:
        self.signal: int | None = None

    def install(self, exit_after_s: float | None = None) -> StopRequest:
        """Install the handlers; with ``exit_after_s``, also end the process that long after a signal.

        A Python handler runs only when the main thread runs Python: a process stuck inside a C
        call never sees the flag. The C-level handler still writes the signal to the wakeup fd,
        and a watchdog thread reading it exits the process (status 0, as an interrupt) with
        every thread's stack in its log if it is still there ``exit_after_s`` later. Only for a
        process with nothing to write on the way out (a robot): the world writes its run folder.
        """
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        if exit_after_s is not None:
            reader, writer = socket.socketpair()
            writer.setblocking(False)
            signal.set_wakeup_fd(writer.fileno(), warn_on_full_buffer=False)
            self._wakeup = (reader, writer)  # kept open for the process's life

            def watch() -> None:
                try:
                    reader.recv(1)
                except OSError:
                    return
                _exit_unless_done("exit after a stop signal", exit_after_s, lambda: 0)

            threading.Thread(target=watch, name="stop-watchdog", daemon=True).start()
        return self

    def _on_signal(self, signum: int, frame: object) -> None:
        if self.signal is not None:
            raise KeyboardInterrupt
        self.signal = signum

    @property
    def requested(self) -> bool:
        return self.signal is not None


def publisher_count(node: Node, subscription: Subscription) -> int:
    """Return how many publishers a subscription is matched with (graph count on older rclpy)."""
    try:
        return subscription.get_publisher_count()
    except AttributeError:
        return node.count_publishers(subscription.topic_name)


def consensus_qos(config: RobotConfig) -> QoSProfile:
    """Return ``qos.CONSENSUS(N)``, deep enough also for one sender's burst of a whole step.

    A robot that hears nobody runs all its rounds at once; its readers must not lose the
    early ones. Depth does not take part in QoS matching, so watchers may use the plain profile.
    """
    n = len(config.team.ids)
    profile = qos.CONSENSUS(n)
    rounds = config.mission.consensus.rounds + config.mission.consensus.warmup_rounds
    profile.depth = max(profile.depth, n * (rounds + 2))
    return profile


def declare_float(node: Node, name: str, default: float) -> float:
    """Declare a float parameter that also accepts an integer value; return its value."""
    value = node.declare_parameter(name, float(default), ParameterDescriptor(dynamic_typing=True)).value
    return float(value)


def log_line(logger, level: str, message: str) -> None:
    """Log ``message`` on an rclpy logger at ``level`` (``debug``, ``info``, ``warning``, ``error``)."""
    # One call site per severity: rclpy's logger refuses a call site whose severity changes.
    if level == "error":
        logger.error(message)
    elif level == "warning":
        logger.warning(message)
    elif level == "debug":
        logger.debug(message)
    else:
        logger.info(message)


def dropped(rejections: RejectionLog, record: object, what: str) -> bool:
    """Return whether a decoded ``record`` is a ``Rejection``; drop it then, with a throttled warning."""
    if isinstance(record, Rejection):
        rejections.drop(what, record.reason)
        return True
    return False


TEARDOWN_TIMEOUT_S = 5.0  # destroying the nodes and rclpy's context; it takes well under a second


def _exit_unless_done(what: str, timeout_s: float, code: Callable[[], int]) -> threading.Timer:
    """Start a timer that exits with ``code()`` after ``timeout_s``, dumping every thread's stack; cancel it when done.

    For the steps of a process's way out that write nothing (destroying rclpy and DDS objects,
    or the whole exit after a stop signal): a middleware call that never returns there (rarely,
    under heavy load) would otherwise hold the process past its launcher's grace periods until
    a SIGKILL, which reads as a failed node.
    """
    def expire() -> None:
        print(f"{what} took over {timeout_s:g} s; the threads' stacks follow, then the process exits "
              f"with {code()}", file=sys.stderr, flush=True)
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        sys.stderr.flush()
        os._exit(code())

    timer = threading.Timer(timeout_s, expire)
    timer.daemon = True
    timer.start()
    return timer


@contextmanager
def _within(what: str, timeout_s: float, code: Callable[[], int]) -> Iterator[None]:
    """Run the block under ``_exit_unless_done``."""
    timer = _exit_unless_done(what, timeout_s, code)
    try:
        yield
    finally:
        timer.cancel()


def run_nodes(args: Sequence[str], make_nodes: Callable[[], Sequence[Node]], prog: str,
              errors: tuple[type[Exception], ...], on_interrupt: Callable[[Sequence[Node]], None] | None = None,
              on_exit: Callable[[Sequence[Node]], None] | None = None,
              exit_after_signal_s: float | None = None) -> int:
    """Run a node process: init rclpy, make the nodes, spin until all are ``finished`` or a signal came.

    Return the nodes' largest ``exit_code``; 0 after a signal (``on_interrupt`` runs first), 2
    after one of ``errors`` (printed as ``<prog>: <error>``). ``on_exit`` runs before the nodes
    are destroyed, whatever happened. ``exit_after_signal_s``: ``StopRequest.install``'s watchdog.
    """
    stop = StopRequest().install(exit_after_signal_s)
    # A process stuck inside a C call never runs a Python signal handler: SIGTERM (the
    # launcher's second request) then at least writes every thread's stack to the log.
    faulthandler.register(signal.SIGTERM, file=sys.stderr, all_threads=True, chain=True)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    nodes: Sequence[Node] = []
    executor = None
    code = 0
    try:
        nodes = make_nodes()
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        spin_until(executor, lambda: stop.requested or all(n.finished for n in nodes), slice_s=SPIN_SLICE_S)
        if stop.requested:
            raise KeyboardInterrupt
        code = max(n.exit_code for n in nodes)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
        if on_interrupt is not None:
            on_interrupt(nodes)
    except errors as err:
        print(f"{prog}: {err}", file=sys.stderr)
        code = 2
    finally:
        with _within("node teardown", TEARDOWN_TIMEOUT_S, lambda: code):
            if executor is not None:
                executor.shutdown()
        if on_exit is not None:
            on_exit(nodes)  # no deadline: it writes files
        with _within("node teardown", TEARDOWN_TIMEOUT_S, lambda: code):
            for node in nodes:
                node.destroy_node()
            rclpy.try_shutdown()
    return code
