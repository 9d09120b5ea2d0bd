"""The test suite's shape: folders that mirror the packages, and every ROS-starting test marked slow.

``./scripts/test -m "not slow"`` is the fast loop: it must never start a ROS node or a launcher,
whose discovery and processes take seconds each. A test starts ROS if it, a fixture it asks for or
a function of its module or of ``tests/support`` that it calls (followed by name) inits rclpy,
builds a node or an executor, asks for the ``context`` fixture, calls one of the project's
functions that start ROS processes, or hands ``subprocess`` a command line with ``--mode ros``,
``ros2`` or ``colcon`` (a refusal of ``--mode ros`` checked in-process starts nothing).
"""

from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
FOLDERS = ("msgs", "agent", "world", "lab", "system")
TOP_LEVEL = {"__init__.py", "conftest.py", "support"}  # besides the five folders
STARTERS = {"WorldNode", "RobotNode", "RoundFloorNode", "make_executor", "SingleThreadedExecutor",
            "MultiThreadedExecutor",
            "run_floor", "run_ros_case"}  # the benchmark's process starters (run_ros: tests stub its _start)
COMMANDS = ("ros2", "colcon")
SUBPROCESS = {"run", "Popen", "call", "check_call", "check_output"}


def _test_files() -> list[Path]:
    return sorted(p for p in TESTS.rglob("*.py") if p.name.startswith("test_") or p.name.endswith("_test.py"))


def test_every_test_file_lives_in_one_of_the_five_folders():
    misplaced = [str(p.relative_to(TESTS)) for p in _test_files() if p.parent.parent != TESTS
                 or p.parent.name not in FOLDERS]
    assert not misplaced, f"move these into tests/{{{','.join(FOLDERS)}}}/: {misplaced}"
    assert {p.name for p in TESTS.iterdir() if p.name != "__pycache__"} == TOP_LEVEL | set(FOLDERS)
    for folder in (*FOLDERS, "support"):  # packages: equal basenames in two folders cannot collide
        assert (TESTS / folder / "__init__.py").is_file(), folder


def _starts_ros_itself(node: ast.AST) -> bool:
    """Return whether a function or class body starts ROS by itself (module docstring)."""
    if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
        if "context" in {a.arg for a in [*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs]}:
            return True
    for n in ast.walk(node):
        if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "rclpy" \
                and n.attr in ("init", "create_node"):
            return True
        if isinstance(n, ast.Name) and n.id in STARTERS or isinstance(n, ast.Attribute) and n.attr in STARTERS:
            return True
    return False


def _is_ros_command(expr: ast.AST) -> bool:
    """Return whether an expression holds a command line that starts ROS."""
    for n in ast.walk(expr):
        if isinstance(n, ast.List | ast.Tuple):
            words = [e.value if isinstance(e, ast.Constant) else None for e in n.elts]
            if any(a == "--mode" and b == "ros" for a, b in zip(words, words[1:], strict=False)):
                return True
        if isinstance(n, ast.Constant) and isinstance(n.value, str) and n.value.split(" ")[0] in COMMANDS:
            return True
    return False


def _commands(node: ast.AST) -> list[ast.AST]:
    """Return what a body hands ``subprocess``: the first arguments, and what their names were assigned."""
    handed = [n.args[0] for n in ast.walk(node) if isinstance(n, ast.Call) and n.args
              and isinstance(n.func, ast.Attribute) and n.func.attr in SUBPROCESS
              and isinstance(n.func.value, ast.Name) and n.func.value.id == "subprocess"]
    names = {m.id for arg in handed for m in ast.walk(arg) if isinstance(m, ast.Name)}
    assigned = [n.value for n in ast.walk(node) if isinstance(n, ast.Assign)
                and any(isinstance(m, ast.Name) and m.id in names for t in n.targets for m in ast.walk(t))]
    return handed + assigned


def _referenced(node: ast.AST) -> set[str]:
    """Return the names a function or class refers to, its parameters (fixtures) included."""
    names = {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}
    if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
        names |= {a.arg for a in [*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs]}
    return names


class _Modules:
    """Module-level definitions of test modules and of ``tests.support``, resolved by name."""

    def __init__(self) -> None:
        self._parsed: dict[Path, tuple[dict[str, ast.AST], dict[str, Path]]] = {}

    def parse(self, path: Path, source: str | None = None) -> tuple[dict[str, ast.AST], dict[str, Path]]:
        if path not in self._parsed:
            tree = ast.parse(source if source is not None else path.read_text(), filename=str(path))
            defs = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef)}
            imported = {}  # name → the tests/ module it comes from
            for n in tree.body:
                if isinstance(n, ast.ImportFrom) and n.module and n.module.startswith("tests."):
                    target = TESTS.parent.joinpath(*n.module.split(".")).with_suffix(".py")
                    imported |= {a.asname or a.name: target for a in n.names if target.is_file()}
            self._parsed[path] = (defs, imported)
        return self._parsed[path]

    def starts_ros(self, path: Path, node: ast.AST, seen: set[tuple[Path, str]]) -> bool:
        if _starts_ros_itself(node) or any(self.holds_ros_command(path, c, set()) for c in _commands(node)):
            return True
        return self._follow(path, _referenced(node), seen, self.starts_ros)

    def holds_ros_command(self, path: Path, expr: ast.AST, seen: set[tuple[Path, str]]) -> bool:
        """Return whether an expression (or a function it calls, followed by name) builds a ROS command."""
        if _is_ros_command(expr):
            return True
        return self._follow(path, _referenced(expr), seen, self.holds_ros_command)

    def _follow(self, path: Path, names: set[str], seen: set[tuple[Path, str]], check) -> bool:
        defs, imported = self.parse(path)
        for name in names:
            where = (path, name) if name in defs else (imported[name], name) if name in imported else None
            if where is None or where in seen:
                continue
            seen.add(where)
            target_defs, _ = self.parse(where[0])
            if name in target_defs and check(where[0], target_defs[name], seen):
                return True
        return False


def _is_slow(expr: ast.AST) -> bool:
    return any(isinstance(n, ast.Attribute) and n.attr == "slow" for n in ast.walk(expr))


def unmarked_ros_tests(path: Path, source: str | None = None, modules: _Modules | None = None) -> list[str]:
    """Return the tests of a module that start ROS without the ``slow`` marker."""
    modules = modules or _Modules()
    defs, _ = modules.parse(path, source)
    tree_slow = any(isinstance(n, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "pytestmark" for t in n.targets)
                    and _is_slow(n.value) for n in ast.parse(source if source is not None else path.read_text()).body)
    return [name for name, node in defs.items()
            if name.startswith("test_") and isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
            and not tree_slow and not any(_is_slow(d) for d in node.decorator_list)
            and modules.starts_ros(path, node, {(path, name)})]


def test_every_test_that_starts_ros_is_marked_slow():
    modules = _Modules()
    unmarked = {str(p.relative_to(TESTS)): names for p in _test_files() if (names := unmarked_ros_tests(p, modules=modules))}
    assert not unmarked, f"mark these @pytest.mark.slow (or the module's pytestmark): {unmarked}"


def test_the_check_follows_fixtures_helpers_and_the_support_package(tmp_path):
    """The check above would catch an unmarked test that starts ROS through a fixture or helper."""
    source = '''
import subprocess

import pytest
from tests.support.system_run import run_system

def _command(path):
    return ["python", "-m", "encircle_lab.cli", "run", "--mode", "ros", "--scenario", path]

def _launch(path):
    command = _command(path)
    return subprocess.run(command, timeout=60)

@pytest.fixture
def run(context, tmp_path):
    return run_system(None, tmp_path, context)

def test_a_node_through_a_fixture(run):
    assert run

def test_a_launcher_through_a_helper():
    assert _launch("x")

def test_support_directly(tmp_path):
    assert run_system

@pytest.mark.slow
def test_marked(run):
    assert run

def test_pure():
    assert 1 + 1 == 2

def test_a_refusal_in_process(capsys):
    assert main(_command("x")[3:] + ["--robots", "99"]) == 2
'''
    found = unmarked_ros_tests(tmp_path / "test_example.py", source)
    assert found == ["test_a_node_through_a_fixture", "test_a_launcher_through_a_helper", "test_support_directly"]
    marked = source.replace("import pytest\n", "import pytest\npytestmark = [pytest.mark.ros, pytest.mark.slow]\n", 1)
    assert unmarked_ros_tests(tmp_path / "test_marked.py", marked) == []
