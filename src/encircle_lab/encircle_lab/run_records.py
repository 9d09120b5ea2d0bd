"""One record per run of an experiment, so that a study is cached and resumable.

A run is keyed by what decides its numbers: the task (the function's qualified name), the
resolved scenario's YAML text together with any parameters outside the scenario (``spec``),
the seed and the code version (``provenance.code_version``). A record is written to
``<out>/<experiment>/runs/<slug>-<key16>.json`` as soon as its run finishes, by the process
that gathers the results (a Dask worker on another machine cannot reach the folder), so an
interrupted experiment keeps what it had. The full key is stored in the record and checked
when it is read; a record that cannot be read is ignored and its run made again.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from encircle_world.metrics import json_ready

from .provenance import code_version


@dataclass(frozen=True)
class RunSpec:
    """One run of an experiment: what to call, on what, and what decides its numbers.

    ``fn`` is a module-level function (pickled by reference to workers) called as ``fn(args)``;
    ``spec`` is the resolved scenario YAML (plus the task's other parameters) or, for runs without
    a scenario, those parameters as JSON; ``scenario`` and ``variant`` name the run in messages.
    """

    fn: Callable
    args: object
    scenario: str
    seed: int | None
    spec: str
    variant: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def task(self) -> str:
        return f"{self.fn.__module__}.{self.fn.__qualname__}"

    @property
    def label(self) -> str:
        """Return ``scenario S (variant), seed K`` for messages."""
        variant = f" ({self.variant})" if self.variant else ""
        seed = f", seed {self.seed}" if self.seed is not None else ""
        return f"scenario {self.scenario}{variant}{seed}"

    @property
    def slug(self) -> str:
        parts = [self.scenario, self.variant] + ([f"s{self.seed:02d}"] if self.seed is not None else [])
        return re.sub(r"[^A-Za-z0-9._-]+", "_", "-".join(p for p in parts if p)).strip("_")

    def key(self, version: str | None = None) -> dict:
        """Return the record's key: task, SHA-256 of the spec, seed, code version."""
        return {"task": self.task, "spec_sha256": hashlib.sha256(self.spec.encode()).hexdigest(),
                "seed": self.seed, "code_version": version or code_version()}


def key_hash(key: dict) -> str:
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()


class RunStore:
    """The records of one experiment's runs, under ``<out>/<experiment>/runs``."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)

    def path(self, spec: RunSpec, key: dict) -> Path:
        return self.folder / f"{spec.slug}-{key_hash(key)[:16]}.json"

    def get(self, spec: RunSpec, key: dict) -> dict | None:
        """Return the stored record of this run, or None (absent, unreadable or of another key)."""
        path = self.path(spec, key)
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        return record if record.get("key") == key else None

    def put(self, spec: RunSpec, key: dict, value: object, host: str, wall_s: float) -> Path:
        """Write one run's record atomically (a reader never sees half a file)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.path(spec, key)
        record = {"key": key, "scenario": spec.scenario, "variant": spec.variant, "seed": spec.seed,
                  "host": host, "wall_s": wall_s, "result": value}
        tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(json_ready(record), sort_keys=True) + "\n")
        os.replace(tmp, path)
        return path
