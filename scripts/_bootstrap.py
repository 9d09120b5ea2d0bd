"""Create or reuse the project venv, install the pinned requirements, re-exec inside it.

Two flavours: with a sourced ROS 2 Jazzy (ROS_DISTRO=jazzy and its rclpy importable) the venv
sees the system site-packages and takes rclpy and the messages from ROS; otherwise it gets
them from the ``ros-jazzy-*`` wheels on PyPI. A stamp of the requirement files makes a
second call skip the install and start in seconds.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
REQ = ROOT / "requirements"
PACKAGES = ["encircle_msgs_py", "encircle_agent", "encircle_world", "encircle_lab"]


def _system_ros_jazzy() -> bool:
    if os.environ.get("ROS_DISTRO") != "jazzy":
        return False
    probe = subprocess.run(
        ["python3", "-c", "import rclpy, std_msgs.msg"],
        capture_output=True,
        env={k: v for k, v in os.environ.items() if k != "VIRTUAL_ENV"},
    )
    return probe.returncode == 0


def _requirement_files(dev: bool, system_ros: bool) -> list[Path]:
    files = [REQ / "python.txt"]
    if not system_ros:
        files.insert(0, REQ / "ros-wheels.txt")
    if dev:
        files.append(REQ / "dev.txt")
    return files


def _stamp(files: list[Path]) -> str:
    digest = hashlib.sha256()
    # The checkout too: the packages are installed editable, pointing at this tree, so a venv
    # filled from another checkout (a copy, a worktree sharing it) must be filled again.
    digest.update(str(ROOT).encode())
    for path in files + [REQ / "constraints.txt"] + [ROOT / "src" / p / "setup.py" for p in PACKAGES]:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _run(cmd: list[str]) -> None:
    result = subprocess.run(cmd)
    if result.returncode != 0:
        sys.exit(f"encircle: set-up failed: {' '.join(cmd)} exited {result.returncode}")


def ensure_venv(dev: bool) -> Path:
    """Return the venv's python, creating and filling the venv when needed."""
    system_ros = _system_ros_jazzy()
    venv = ROOT / (".venv-ros-jazzy" if system_ros else ".venv")
    python = venv / "bin" / "python"
    files = _requirement_files(dev, system_ros)
    stamp_file = venv / (".encircle-dev-stamp" if dev else ".encircle-stamp")
    stamp = _stamp(files)
    if python.exists() and stamp_file.exists() and stamp_file.read_text() == stamp:
        return python
    print(f"encircle: preparing {venv.name} ({'system ROS 2 Jazzy' if system_ros else 'ROS 2 wheels'}) ...",
          file=sys.stderr)
    if not python.exists():
        cmd = [sys.executable, "-m", "venv", str(venv)]
        if system_ros:
            cmd.insert(3, "--system-site-packages")
        _run(cmd)
    pip = [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    constraints = ["-c", str(REQ / "constraints.txt")]
    _run(pip + constraints + ["pip", "setuptools", "wheel"])
    reqs: list[str] = []
    for f in files:
        reqs += ["-r", str(f)]
    _run(pip + constraints + reqs)
    editable: list[str] = []
    for p in PACKAGES:
        editable += ["-e", str(ROOT / "src" / p)]
    _run(pip + ["--no-deps", "--no-build-isolation"] + editable)
    stamp_file.write_text(stamp)
    return python


def reexec_in_venv(script: str, argv: list[str], dev: bool = False) -> None:
    """Re-exec ``script`` with the venv's python unless already running in it."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    python = ensure_venv(dev)
    if Path(sys.prefix).resolve() == python.parent.parent.resolve():
        return
    os.execv(str(python), [str(python), script, *argv])
