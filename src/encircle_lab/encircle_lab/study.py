"""A study: the runs of one or more experiments, taken from records or computed, locally or on a cluster.

``Study.run(experiment, specs)`` returns the runs' results in the order of ``specs``: a run
with a record of the same key (``run_records.py``) is read back, the others are computed on the
study's pool (``task_pool.py``) and recorded as they finish, with one progress line per
experiment. Every result passes through JSON (NaN → null, keys → str), so a recorded run and a
computed one are the same value. A run that fails does not stop the others; once every run has
finished, ``RunsFailed`` names each failed run's scenario and seed with its error.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

from encircle_world.metrics import json_ready

from .provenance import code_version, provenance
from .run_records import RunSpec, RunStore
from .task_pool import DaskPool, LocalPool, TaskProgress


class RunsFailed(RuntimeError):
    """Some runs of an experiment raised; ``failures`` holds ``(RunSpec.label, error text)``."""

    def __init__(self, experiment: str, failures: list[tuple[str, str]], total: int) -> None:
        self.experiment, self.failures = experiment, failures
        lines = [f"{len(failures)} of {total} run(s) of {experiment} failed:"]
        lines += [f"  {label}: {error}" for label, error in failures]
        super().__init__("\n".join(lines))


def _plain(value: object) -> object:
    return json.loads(json.dumps(json_ready(value)))


class Study:
    """Run experiments' runs with records under ``out``; on ``cluster`` (a Dask scheduler address) or ``jobs`` processes."""

    def __init__(self, out: Path, jobs: int | None = None, cluster: str | None = None, fresh: bool = False,
                 progress: bool = True, connect_timeout_s: float = 10.0, retries: int = 2,
                 command: str = "") -> None:
        self.out, self.jobs, self.fresh, self.progress = Path(out), jobs, fresh, progress
        self.command = command
        self.pool = DaskPool(cluster, connect_timeout_s, retries) if cluster else None
        self.stats = {"total": 0, "cached": 0, "computed": 0, "compute_s": 0.0}
        self.hosts: set[str] = set()
        self.started = time.perf_counter()
        self.started_utc = datetime.now(UTC).isoformat(timespec="seconds")

    def __enter__(self) -> Study:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()

    def begin(self) -> None:
        """Start counting a new experiment's runs and wall time (for its provenance)."""
        self.stats = {"total": 0, "cached": 0, "computed": 0, "compute_s": 0.0}
        self.hosts = set()
        self.started = time.perf_counter()
        self.started_utc = datetime.now(UTC).isoformat(timespec="seconds")

    def run(self, experiment: str, specs: Sequence[RunSpec], default_jobs: int | None = None) -> list:
        """Return every run's result in order; raise ``RunsFailed`` after all finished if any failed."""
        store = RunStore(self.out / experiment / "runs")
        version = code_version()
        keys = [s.key(version) for s in specs]
        results: list = [None] * len(specs)
        todo = []
        for n, (spec, key) in enumerate(zip(specs, keys, strict=True)):
            record = None if self.fresh else store.get(spec, key)
            if record is None:
                todo.append(n)
            else:
                results[n] = record["result"]
                self.stats["compute_s"] += record.get("wall_s") or 0.0
        self.stats["total"] += len(specs)
        self.stats["cached"] += len(specs) - len(todo)
        bar = TaskProgress(experiment, len(specs), enabled=self.progress, done=len(specs) - len(todo))
        pool = self.pool or LocalPool(self.jobs or default_jobs or os.cpu_count() or 1)
        failures: list[tuple[str, str]] = []
        fn = {specs[n].fn for n in todo}
        for group in fn:  # one function per experiment in practice; grouped so that each submit has one fn
            mine = [n for n in todo if specs[n].fn is group]
            for outcome in pool.imap(group, [specs[n].args for n in mine], [specs[n].slug for n in mine]):
                n = mine[outcome.index]
                spec = specs[n]
                if outcome.error is None and outcome.code_version != version:
                    outcome_error = (f"ran on {outcome.host} with code version {outcome.code_version[:16]}, "
                                     f"not this tree's {version[:16]}")
                else:
                    outcome_error = outcome.error
                if outcome_error is not None:
                    failures.append((spec.label, outcome_error))
                else:
                    results[n] = _plain(outcome.value)
                    store.put(spec, keys[n], results[n], outcome.host, outcome.wall_s)
                    self.stats["computed"] += 1
                    self.stats["compute_s"] += outcome.wall_s
                    self.hosts.add(outcome.host)
                bar.advance()
        if failures:
            order = {s.label: n for n, s in enumerate(specs)}
            raise RunsFailed(experiment, sorted(failures, key=lambda f: order.get(f[0], 0)), len(specs))
        return results

    def executor(self) -> dict:
        """Return where the runs ran (for the provenance)."""
        if self.pool is not None:
            return self.pool.describe()
        return {"kind": "local", "jobs": self.jobs or os.cpu_count() or 1}

    def provenance(self, out_folder: Path | None = None, jobs: int | None = None) -> dict:
        """Return the provenance of the experiment begun last (``begin``)."""
        executor = self.executor()
        if executor["kind"] == "local" and jobs is not None and self.jobs is None:
            executor["jobs"] = jobs
        runs = {**self.stats, "compute_s": round(self.stats["compute_s"], 3), "hosts": sorted(self.hosts)}
        return provenance(self.command, self.started_utc, time.perf_counter() - self.started, executor, runs,
                          out=out_folder if out_folder is not None else self.out)
