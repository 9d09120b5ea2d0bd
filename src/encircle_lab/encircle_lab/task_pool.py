"""Where an experiment's runs execute: this process, a local process pool, or a Dask cluster.

``LocalPool(jobs)`` is a ``ProcessPoolExecutor`` (forkserver: no fork of a process that may
hold ROS threads); ``DaskPool(address)`` is a ``dask.distributed.Client`` on a running
scheduler (``dask scheduler``, ``dask worker ADDRESS`` on each machine, the project installed
on each). Both yield ``Outcome``s as the tasks finish, a failure as its error text (with the
traceback's last lines) instead of an exception, so the caller can name the run that failed
and still keep the others. A Dask task that raises is retried ``retries`` times (a flaky
worker); a task whose worker dies is rescheduled by the scheduler itself (up to its
``distributed.scheduler.allowed-failures``, default 3).
"""

from __future__ import annotations

import multiprocessing
import os
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

from .provenance import code_version, worker_info


class TaskProgress:
    """``label [####....] done/total  elapsed  ~left`` on stderr: redrawn on a terminal, one line per task otherwise.

    ``done`` may start above 0 (runs taken from records); the time left is estimated from the
    tasks finished since the start only.
    """

    def __init__(self, label: str, total: int, stream=sys.stderr, enabled: bool = True, done: int = 0) -> None:
        self.label, self.total, self.stream, self.enabled = label, total, stream, enabled
        self.done = self._first = done
        self.started = time.monotonic()
        self.tty = stream.isatty()
        self._draw()

    def advance(self) -> None:
        self.done += 1
        self._draw()

    def _draw(self) -> None:
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.started
        filled = int(24 * self.done / max(self.total, 1))
        fresh = self.done - self._first
        left = f"  ~{elapsed / fresh * (self.total - self.done):4.0f} s left" if fresh else ""
        line = (f"{self.label} [{'#' * filled}{'.' * (24 - filled)}] {self.done}/{self.total}  "
                f"{elapsed:5.0f} s{left}")
        if self.tty:
            self.stream.write("\r" + line.ljust(90) + ("\n" if self.done == self.total else ""))
            self.stream.flush()
        elif self.done:
            self.stream.write(line + "\n")


@dataclass(frozen=True)
class Outcome:
    """One finished task: its index in the submitted list, its value or its error, where it ran."""

    index: int
    value: object = None
    error: str | None = None
    host: str = ""
    code_version: str = ""
    wall_s: float = 0.0


def run_remote(fn: Callable, args: object) -> dict:
    """Run ``fn(args)`` where the task landed; return its value with the host, code version and run time."""
    t0 = time.perf_counter()
    value = fn(args)
    return {"value": value, "host": socket.gethostname(), "code_version": code_version(),
            "wall_s": time.perf_counter() - t0}


def _error_text(exc: BaseException, tb=None) -> str:
    """Return ``Type: message`` and where it was raised (the traceback's last frame)."""
    frames = traceback.extract_tb(tb if tb is not None else exc.__traceback__)
    where = f" (at {frames[-1].filename.rsplit('/', 1)[-1]}:{frames[-1].lineno} in {frames[-1].name})" if frames else ""
    return f"{type(exc).__name__}: {exc}{where}"


def _outcome(index: int, packed: dict) -> Outcome:
    return Outcome(index, packed["value"], None, packed["host"], packed["code_version"], packed["wall_s"])


class LocalPool:
    """Run tasks in this process (``jobs`` ≤ 1) or on ``jobs`` local processes."""

    kind = "local"

    def __init__(self, jobs: int) -> None:
        self.jobs = max(1, int(jobs))

    def describe(self) -> dict:
        return {"kind": "local", "jobs": self.jobs}

    def imap(self, fn: Callable, tasks: Sequence, keys: Sequence[str] | None = None) -> Iterator[Outcome]:
        """Yield an ``Outcome`` per task as each finishes (``keys``: unused, as ``DaskPool.imap``)."""
        if self.jobs <= 1 or len(tasks) <= 1:
            for n, t in enumerate(tasks):
                try:
                    yield _outcome(n, run_remote(fn, t))
                except Exception as exc:  # noqa: BLE001 - reported with the run's scenario and seed
                    yield Outcome(n, error=_error_text(exc))
            return
        context = multiprocessing.get_context("forkserver")
        with ProcessPoolExecutor(max_workers=min(self.jobs, len(tasks)), mp_context=context,
                                 initializer=_exit_with_parent, initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(run_remote, fn, t): n for n, t in enumerate(tasks)}
            for future in as_completed(futures):
                try:
                    yield _outcome(futures[future], future.result())
                except Exception as exc:  # noqa: BLE001 - as above
                    yield Outcome(futures[future], error=_error_text(exc))

    def close(self) -> None:
        pass


PARENT_POLL_S = 0.5
"""How often a pool worker checks that the process that started the pool is still there."""


def _exit_with_parent(parent_pid: int) -> None:
    """Pool worker initializer: leave as soon as the experiment's process is gone.

    A worker is a child of the forkserver, not of the experiment, and neither notices when the
    experiment is stopped by a signal other than Ctrl-C (which reaches the whole process group):
    without this, ``kill PID`` left both workers running their task to its end, holding the cores.
    """

    def watch() -> None:
        while True:
            time.sleep(PARENT_POLL_S)
            try:
                os.kill(parent_pid, 0)
            except ProcessLookupError:
                os._exit(1)
            except PermissionError:  # the pid was reused by another user's process: ours is gone
                os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


class ClusterError(RuntimeError):
    """The Dask cluster cannot be used (no scheduler at the address, no worker, another code version)."""


def _check_address(address: str) -> None:
    """Raise ClusterError unless ``address`` reads as a scheduler address (``tcp://HOST:PORT``, ``HOST:PORT``)."""
    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.comm.registry import get_backend

    try:
        scheme, location = parse_address(address)
        get_backend(scheme)
        if scheme in ("tcp", "tls"):
            parse_host_port(location, default_port=8786)
    except (ValueError, TypeError) as err:
        raise ClusterError(f"--cluster {address}: not a scheduler address ({err}); expected tcp://HOST:PORT") from None


class DaskPool:
    """Run tasks on the Dask cluster whose scheduler listens at ``address`` (``tcp://host:8786``)."""

    kind = "dask"

    def __init__(self, address: str, connect_timeout_s: float = 10.0, retries: int = 2,
                 wait_for_workers_s: float = 60.0) -> None:
        try:
            from distributed import Client
        except ImportError as err:
            raise ClusterError(f"--cluster needs dask[distributed] installed ({err})") from None
        self.address, self.retries = address, retries
        _check_address(address)  # before a Client exists: a bad one would fail again when collected
        try:
            self.client = Client(address, timeout=f"{connect_timeout_s}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as err:
            raise ClusterError(f"--cluster {address}: no Dask scheduler answered within {connect_timeout_s:g} s "
                               f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})") from None
        try:
            self.client.wait_for_workers(1, timeout=wait_for_workers_s)
            self.workers = self.client.run(worker_info)
        except (OSError, TimeoutError) as err:
            self.client.close()
            raise ClusterError(f"--cluster {address}: the scheduler has no worker ({err})") from None
        mine = code_version()
        other = {a: w["code_version"] for a, w in self.workers.items() if w["code_version"] != mine}
        if other:
            self.client.close()
            raise ClusterError(f"--cluster {address}: worker(s) {', '.join(sorted(other))} run other code (version "
                               f"{next(iter(other.values()))[:16]}, here {mine[:16]}); install this tree on every worker")

    def describe(self) -> dict:
        return {"kind": "dask", "scheduler": self.address, "retries": self.retries, "workers": self.workers}

    def imap(self, fn: Callable, tasks: Sequence, keys: Sequence[str] | None = None) -> Iterator[Outcome]:
        """Yield an ``Outcome`` per task as each finishes on the cluster."""
        from distributed import as_completed as dask_as_completed

        futures = {}
        for n, t in enumerate(tasks):
            key = f"{keys[n] if keys else 'task'}-{n}-{time.time_ns()}"  # unique: never a stale result
            futures[self.client.submit(run_remote, fn, t, key=key, pure=False, retries=self.retries)] = n
        try:
            for future in dask_as_completed(list(futures), loop=self.client.loop):
                n = futures[future]
                if future.status == "error":
                    exc = future.exception()
                    yield Outcome(n, error=_error_text(exc, future.traceback()))
                elif future.status == "cancelled":
                    yield Outcome(n, error="cancelled by the cluster (its worker was lost too often)")
                else:
                    yield _outcome(n, future.result())
        finally:
            for future in futures:
                future.release()

    def close(self) -> None:
        self.client.close()


def run_tasks(fn: Callable, tasks: Sequence, jobs: int, label: str, progress: bool = True) -> list:
    """Return ``[fn(t) for t in tasks]``, computed on ``jobs`` local processes (1: this one), with a progress line."""
    bar = TaskProgress(label, len(tasks), enabled=progress)
    results: list = [None] * len(tasks)
    for outcome in LocalPool(jobs).imap(fn, tasks):
        if outcome.error is not None:
            raise RuntimeError(f"{label}: task {outcome.index} failed: {outcome.error}")
        results[outcome.index] = outcome.value
        bar.advance()
    return results
