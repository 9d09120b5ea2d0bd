"""The files the world writes in its run's folder: the resolved scenario, the metrics and the trajectories.

``runs/<UTC timestamp>-<scenario>-s<seed>/`` unless the user names one with ``--out``:
``scenario.yaml`` (resolved, with its seed — it reloads to the same scenario),
``metrics.json`` (schema in ``metrics.py``), ``metrics.md`` (a per-robot table) and
``trajectories.npz`` (true and estimated paths, for plots). Every file is replaced atomically,
so a reader (or a crash) never sees half of one. Claiming a folder for a new run is the lab's
(``encircle_lab.run_folder``).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
import time
import zipfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO

import numpy as np
from encircle_msgs_py.scenario import Scenario, resolved_yaml

from .envelope import envelope_warning


def default_run_dir(scenario: Scenario, root: Path = Path("runs")) -> Path:
    """Return ``runs/<timestamp>-<scenario>-s<seed>``, made unique if it exists."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    base = root / f"{stamp}-{scenario.name}-s{scenario.seed}"
    path, k = base, 1
    while path.exists():
        path, k = Path(f"{base}-{k}"), k + 1
    return path


_UMASK = os.umask(0o022)
os.umask(_UMASK)


class RunFolderError(ValueError):
    """A run folder that cannot take a new run (the message names ``--out``)."""


class RunFolderWriteError(RuntimeError):
    """A run folder that stopped taking writes during a run (a full disk): the run stops, its files stay readable."""


def write_scenario(run_dir: Path, scenario: Scenario) -> None:
    """Write ``scenario.yaml`` (``RunFolderError`` naming ``--out`` if the folder cannot take it)."""
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        replace_atomically(run_dir / "scenario.yaml", lambda f: f.write(resolved_yaml(scenario).encode()))
    except OSError as err:
        raise RunFolderError(f"--out {run_dir}: cannot be written ({err.strerror or err})") from None


def open_run_dir(run_dir: Path, scenario: Scenario, recording_dir: str | None) -> None:
    """Make ``run_dir`` the run's folder: refuse one holding an earlier recording, write scenario.yaml.

    ``recording_dir``: the recording's folder name when the run records, else None.
    """
    if recording_dir is not None and (run_dir / recording_dir).exists():
        # The launcher refuses such a folder first; started alone, the world refuses it too
        # rather than mixing its files with an earlier run's.
        raise ValueError(f"out {run_dir}: holds an earlier run's {recording_dir}/; "
                         "name a new folder (encircle run --force replaces one)")
    if not (run_dir / "scenario.yaml").exists():
        write_scenario(run_dir, scenario)


def replace_atomically(path: Path, write: Callable[[IO[bytes]], None]) -> None:
    """Write ``path`` through ``write`` into a temporary file beside it, then rename it over ``path``.

    A reader (or a crash) sees the old file or the new one, never half of one; on an error
    (a full disk) the temporary file is removed and the old file stays as it was.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes it private; the run's other files follow the umask
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_metrics(run_dir: Path, metrics: dict) -> None:
    """Write ``metrics.json`` (NaN as null) and the ``metrics.md`` table, each atomically."""
    run_dir.mkdir(parents=True, exist_ok=True)
    text = json.dumps(_nan_to_none(metrics), indent=2, sort_keys=True) + "\n"
    replace_atomically(run_dir / "metrics.json", lambda f: f.write(text.encode()))
    replace_atomically(run_dir / "metrics.md", lambda f: f.write((metrics_table(metrics) + "\n").encode()))


def write_trajectories(run_dir: Path, compressed: bool = True, **arrays: np.ndarray) -> None:
    """Write ``trajectories.npz`` atomically (``compressed`` False: faster, for checkpoints)."""
    save = np.savez_compressed if compressed else np.savez
    replace_atomically(run_dir / "trajectories.npz", lambda f: save(f, **arrays))


def write_trajectories_in_blocks(run_dir: Path, parts: Sequence[Path], held: Mapping[str, np.ndarray]) -> None:
    """Write an uncompressed ``trajectories.npz`` atomically: each array the part files' blocks, then ``held``'s.

    The same file as ``write_trajectories(compressed=False, **concatenated)`` (``np.savez``'s
    layout: one ``<name>.npy`` per array in a zip), written one block at a time, so that a
    checkpoint late in a long run needs the memory of one part, not of the whole run.
    ``parts``: ``.npz`` files holding every array of ``held`` with the same trailing shape.
    """
    def rows(path: Path, name: str) -> int:
        with zipfile.ZipFile(path) as archive, archive.open(f"{name}.npy") as f:
            version = np.lib.format.read_magic(f)
            read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            return int(read(f)[0][0])

    def write(f: IO[bytes]) -> None:
        with zipfile.ZipFile(f, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as archive:
            for name, last in held.items():
                total = sum(rows(p, name) for p in parts) + len(last)
                header = {"descr": np.lib.format.dtype_to_descr(last.dtype), "fortran_order": False,
                          "shape": (total, *last.shape[1:])}
                with archive.open(f"{name}.npy", mode="w", force_zip64=True) as out:
                    np.lib.format.write_array_header_1_0(out, header)
                    for p in parts:
                        with np.load(p) as part:
                            out.write(np.ascontiguousarray(part[name], dtype=last.dtype).tobytes())
                    out.write(np.ascontiguousarray(last).tobytes())

    replace_atomically(run_dir / "trajectories.npz", write)


def metrics_table(metrics: dict) -> str:
    """Return the per-robot table of the paper's Tables II/III plus the run's safety figures."""
    robots = metrics.get("robots", {})
    ids = sorted(robots, key=lambda k: int(k))
    rows = [
        ("dynamics", "dynamics", "{}"),
        ("μ_distance [m]", "mu_distance", "{:+.3f}"),
        ("σ_distance [m]", "sigma_distance", "{:.3f}"),
        ("μ_angle [rad]", "mu_angle", "{:+.3f}"),
        ("σ_angle [rad]", "sigma_angle", "{:.3f}"),
    ]
    lines = ["| | " + " | ".join(f"R{i}" for i in ids) + " |", "|---" * (len(ids) + 1) + "|"]
    for label, key, fmt in rows:
        cells = []
        for i in ids:
            v = robots[i].get(key)
            cells.append("–" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    tte = metrics.get("time_to_encircle_s")
    steps = metrics.get("steps")
    lines += [
        "",
        f"- scenario `{metrics.get('scenario')}`, seed {metrics.get('seed')}, {steps} steps",
        f"- collisions: {metrics.get('collisions')}",
        f"- minimum clearance: {_fmt(metrics.get('min_clearance_m'))} m",
        f"- time to encircle: {'never' if tte is None else f'{tte:.1f} s'}",
    ]
    envelope = metrics.get("design_envelope")
    if envelope is not None:
        lines.append(f"- design envelope: {envelope_warning(envelope) or 'inside (the truth within the design bounds)'}")
    if metrics.get("interrupted"):
        lines.append(f"- interrupted: these are the metrics of steps 1–{metrics.get('last_completed_step', steps)}"
                     " (a checkpoint, or where the run stopped)")
    return "\n".join(lines)


def _fmt(v: float | None) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"


def _nan_to_none(obj):
    if isinstance(obj, dict):
        return {str(k): _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nan_to_none(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return None if not math.isfinite(float(obj)) else float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
