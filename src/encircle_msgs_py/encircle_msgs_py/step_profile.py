"""Per-step timing of a node, for the benchmark (``encircle bench``); off unless asked for.

A node whose environment sets ``ENCIRCLE_PROFILE_DIR`` keeps one row per step (the agent's
stage times, the consensus phase's wall time, codec time, rounds, bytes sent, and the messages
its subscriptions were handed by kind, ``deliveries``) and writes them with its peak memory and
CPU time to ``<dir>/<name>.json`` when it exits.
"""

from __future__ import annotations

import cProfile
import json
import os
import resource
import time
from collections import Counter
from pathlib import Path

PROFILE_ENV = "ENCIRCLE_PROFILE_DIR"
CPROFILE_ENV = "ENCIRCLE_CPROFILE_DIR"  # a folder: the world node runs under cProfile, stats to <dir>/world.prof


def profile_dir() -> Path | None:
    """Return the profile folder named by ``ENCIRCLE_PROFILE_DIR``, or None when profiling is off."""
    value = os.environ.get(PROFILE_ENV, "")
    return Path(value) if value else None


def start_cprofile() -> cProfile.Profile | None:
    """Return a running ``cProfile.Profile`` when ``ENCIRCLE_CPROFILE_DIR`` is set, else None."""
    if not os.environ.get(CPROFILE_ENV):
        return None
    profiler = cProfile.Profile()
    profiler.enable()
    return profiler


def dump_cprofile(profiler: cProfile.Profile | None, name: str) -> None:
    """Stop ``profiler`` and write its stats to ``<ENCIRCLE_CPROFILE_DIR>/<name>.prof`` (``pstats`` reads them)."""
    if profiler is None:
        return
    profiler.disable()
    folder = Path(os.environ[CPROFILE_ENV])
    folder.mkdir(parents=True, exist_ok=True)
    profiler.dump_stats(str(folder / f"{name}.prof"))


def peak_memory_mb() -> float:
    """Return this process's peak resident memory in MiB (``ru_maxrss`` is KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def cpu_s() -> float:
    """Return the CPU time this process used so far (user + system)."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


class StepProfile:
    """Rows of per-step timings of one node; every method is cheap (a clock read, a sum)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.rows: list[dict[str, float]] = []
        self._codec_s = 0.0
        self._bytes = 0
        self._packets = 0
        self._phase_start_s = 0.0
        self._deliveries: Counter[str] = Counter()
        self.marks: dict[str, float] = {}

    def delivered(self, kind: str) -> None:
        """Count one message a subscription was handed (``kind``: inputs, packets, own_echo, ...)."""
        self._deliveries[kind] += 1

    def add_codec(self, seconds: float) -> None:
        """Charge encode/decode time to the step in progress (or the next one)."""
        self._codec_s += seconds

    def add_sent(self, payload_bytes: int) -> None:
        self._bytes += payload_bytes
        self._packets += 1

    def consensus_started(self) -> None:
        self._phase_start_s = time.perf_counter()

    def step_done(self, step: int, stages: dict[str, float], rounds: int, consensus_end_s: float) -> None:
        """Close a step: ``consensus_end_s`` is the perf_counter time the consensus finished."""
        row = {"step": step, **stages, "consensus_wall": consensus_end_s - self._phase_start_s,
               "codec": self._codec_s, "rounds": rounds, "bytes_sent": self._bytes, "packets_sent": self._packets,
               "deliveries": dict(self._deliveries), "wall_end": time.perf_counter(), "cpu_end": cpu_s()}
        self.rows.append(row)
        self._codec_s = 0.0
        self._bytes = 0
        self._packets = 0
        self._deliveries = Counter()

    def write(self, folder: Path, **extra: object) -> Path:
        """Write the rows, the peak memory and ``extra`` to ``<folder>/<name>.json``."""
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{self.name}.json"
        path.write_text(json.dumps({"name": self.name, "pid": os.getpid(), "peak_memory_mb": peak_memory_mb(),
                                    "cpu_s": cpu_s(),
                                    "rows": self.rows, **extra}))
        return path
