"""Where a result came from: the code version, the commit, the machine, the libraries, the command.

``code_version()`` keys the run records (``run_records.py``): a SHA-256 over the source files of
the four packages (every ``.py`` and packaged ``.yaml``, by path relative to its package) and
the versions of the libraries whose arithmetic reaches the numbers (Python, numpy, shapely,
filterpy, scipy). It is taken from the files, not from git, because a Dask worker runs an
installed copy that may have no ``.git`` and because a dirty tree's changes must change the key
(a commit + dirty flag cannot tell two different dirty trees apart); commits that touch only
docs or results leave it unchanged, so they do not throw the records away. ``git_state`` gives
the commit and whether the tree was clean for the results files, where a reader wants a commit.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import importlib.util
import os
import platform
import socket
import subprocess
import sys
from pathlib import Path

PACKAGES = ("encircle_msgs_py", "encircle_agent", "encircle_world", "encircle_lab")
SOURCE_SUFFIXES = (".py", ".yaml")
VERSIONED = ("numpy", "shapely", "filterpy", "scipy")
"""Libraries in the code version: their arithmetic reaches the numbers."""
REPORTED = ("numpy", "shapely", "filterpy", "rclpy")
"""Libraries each results file names (rclpy may be absent on a worker: it is not needed there)."""


def package_dir(name: str) -> Path:
    """Return the folder of one of the project's packages (without importing it)."""
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError(f"package {name!r} is not installed")
    return Path(next(iter(spec.submodule_search_locations)))


def source_files() -> list[tuple[str, Path]]:
    """Return ``(package/relative path, file)`` of every source file of the four packages, sorted."""
    files = []
    for name in PACKAGES:
        root = package_dir(name)
        for path in root.rglob("*"):
            if path.suffix in SOURCE_SUFFIXES and path.is_file() and "__pycache__" not in path.parts:
                files.append((f"{name}/{path.relative_to(root).as_posix()}", path))
    return sorted(files)


def library_version(dist: str) -> str:
    """Return an installed distribution's version, ``present`` if importable without metadata, else ``absent``."""
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        pass
    try:
        found = importlib.util.find_spec(dist) is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        return "absent"
    try:  # a sourced ROS 2 install: the version is in the package's package.xml
        import re

        from ament_index_python.packages import get_package_share_directory

        xml = (Path(get_package_share_directory(dist)) / "package.xml").read_text()
        return re.search(r"<version>([^<]+)</version>", xml).group(1)
    except Exception:  # noqa: BLE001 - no ament index, no package.xml: still present
        return "present (version unknown)"


def library_versions(names=REPORTED) -> dict[str, str]:
    """Return Python's version and each library's (``absent`` where it is not installed)."""
    return {"python": platform.python_version(), **{n: library_version(n) for n in names}}


@functools.cache
def code_version() -> str:
    """Return the SHA-256 (hex) of the packages' sources and the numeric libraries' versions (module docstring)."""
    digest = hashlib.sha256()
    for rel, path in source_files():
        digest.update(rel.encode() + b"\0" + path.read_bytes() + b"\0")
    for name, version in sorted(library_versions(VERSIONED).items()):
        digest.update(f"{name}=={version}\0".encode())
    return digest.hexdigest()


def machine() -> dict:
    """Return this machine: host name, CPU model, cores, memory, OS."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        memory_gib = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (ValueError, OSError, AttributeError):
        memory_gib = None
    return {"host": socket.gethostname(), "cpu": cpu, "cores": os.cpu_count(), "memory_gib": memory_gib,
            "os": platform.platform()}


def worker_info() -> dict:
    """Return what a results file records of each Dask worker (run there by ``Client.run``)."""
    return {"machine": machine(), "versions": library_versions(), "code_version": code_version()}


def repo_root() -> Path | None:
    """Return the git work tree holding this source, or None (an installed copy)."""
    try:
        out = subprocess.run(["git", "-C", str(package_dir("encircle_lab")), "rev-parse", "--show-toplevel"],
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return Path(out.stdout.strip()) if out.returncode == 0 else None


def git_state(exclude: Path | None = None) -> dict:
    """Return the commit and whether the tree was clean, ignoring the results folder ``exclude`` being written."""
    root = repo_root()
    if root is None:
        return {"commit": None, "clean": None, "dirty_paths": []}
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
    spec = ["--", "."]
    if exclude is not None:
        try:
            spec.append(f":(exclude){Path(exclude).resolve().relative_to(root.resolve()).as_posix()}")
        except ValueError:
            pass  # the results go outside the tree: nothing to leave out
    status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", *spec],
                            capture_output=True, text=True, timeout=30)
    dirty = [line[3:] for line in status.stdout.splitlines() if line.strip()]
    return {"commit": head.stdout.strip() or None, "clean": not dirty if status.returncode == 0 else None,
            "dirty_paths": dirty[:20]}


def provenance(command: str, started_utc: str, wall_s: float, executor: dict, runs: dict,
               out: Path | None = None) -> dict:
    """Return the provenance block of a results file (JSON ``provenance``; ``provenance_lines`` for the .md)."""
    return {**git_state(out), "code_version": code_version(), "command": command, "machine": machine(),
            "versions": library_versions(), "date_utc": started_utc, "wall_s": round(wall_s, 3),
            "executor": executor, "runs": runs}


def provenance_lines(p: dict) -> list[str]:
    """Return the markdown section that ends every results .md file."""
    m, v = p["machine"], p["versions"]
    clean = {True: "clean tree", False: "tree with uncommitted changes", None: "not a git checkout"}[p["clean"]]
    ex = p["executor"]
    where = (f"local pool, {ex['jobs']} process(es)" if ex["kind"] == "local"
             else f"Dask cluster {ex['scheduler']}, {len(ex['workers'])} worker(s) on "
                  + ", ".join(sorted({w['machine']['host'] for w in ex["workers"].values()})))
    r = p["runs"]
    return ["", "## Provenance", "",
            f"- commit `{p['commit'] or 'unknown'}` ({clean}); code version `{p['code_version'][:16]}`",
            f"- command `{p['command']}`",
            f"- machine {m['host']}: {m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB; {m['os']}",
            "- " + ", ".join(f"{name} {version}" for name, version in v.items()),
            f"- {p['date_utc']}, wall time {p['wall_s']:.1f} s; {where}; {r['total']} runs, "
            f"{r['cached']} from earlier records"]


def command_line(argv: list[str] | None) -> str:
    """Return the command as typed (``encircle ...``), or this process's argv."""
    import shlex

    return shlex.join(["encircle", *argv]) if argv is not None else shlex.join(sys.argv)
