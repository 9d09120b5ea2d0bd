"""Every package.xml declares, by a real rosdep key, every package its modules import.

``rosdep install --from-paths src`` on a ROS 2 Jazzy install then brings everything the nodes
need. The keys are in ``tests/support/rosdep_keys.py``, each checked against ros/rosdistro.
"""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from tests.support.rosdep_keys import NO_ROSDEP_KEY, PYTHON_KEYS, ROS_PACKAGES, TEST_KEYS, rosdep_key

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("encircle_msgs_py", "encircle_agent", "encircle_world", "encircle_lab")


def imports(package: str) -> dict[str, set[str]]:
    """Return every absolute top-level import of a package's modules and launch files → the files."""
    root = ROOT / "src" / package
    found: dict[str, set[str]] = {}
    for path in [*(root / package).rglob("*.py"), *(root / "launch").glob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
            for name in names:
                found.setdefault(name.split(".")[0], set()).add(str(path.relative_to(ROOT)))
    return {name: files for name, files in found.items() if name not in sys.stdlib_module_names}


def declared(package: str) -> dict[str, set[str]]:
    root = ET.parse(ROOT / "src" / package / "package.xml").getroot()
    out: dict[str, set[str]] = {}
    for tag in ("depend", "exec_depend", "build_depend", "test_depend"):
        out[tag] = {e.text.strip() for e in root.findall(tag)}
    return out


@pytest.mark.parametrize("package", PACKAGES)
def test_every_import_is_declared_with_its_rosdep_key(package):
    deps = declared(package)
    runtime = deps["exec_depend"] | deps["depend"]
    missing, unknown = [], []
    for name, files in sorted(imports(package).items()):
        if name == package or name in NO_ROSDEP_KEY:
            continue
        key = name if name in PACKAGES else rosdep_key(name)
        if key is None:
            unknown.append(f"{name} (in {', '.join(sorted(files))})")
        elif key not in runtime:
            missing.append(f"<exec_depend>{key}</exec_depend> for {name} (in {', '.join(sorted(files))})")
    assert not unknown, f"{package}: add these imports to tests/support/rosdep_keys.py, checked against rosdistro: {unknown}"
    assert not missing, f"{package}/package.xml misses {missing}"


@pytest.mark.parametrize("package", PACKAGES)
def test_every_declared_key_is_a_known_rosdep_key(package):
    known = set(PYTHON_KEYS.values()) | set(ROS_PACKAGES) | set(PACKAGES) | TEST_KEYS
    for tag, keys in declared(package).items():
        assert keys <= known, f"{package}/package.xml <{tag}>: not rosdep keys checked here: {sorted(keys - known)}"


def test_the_scan_sees_imports_inside_functions_and_the_launch_file():
    lab = imports("encircle_lab")
    assert "src/encircle_lab/launch/encircle.launch.py" in lab["launch_ros"]
    assert "rosbags" in lab and "matplotlib" in lab  # imported inside functions
