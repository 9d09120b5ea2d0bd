"""The shape docs/architecture.md asks for: four rooms, pure cores, thin adapters, robots blind to the truth.

Rooms: ``encircle_msgs_py`` (the contract) imports no other encircle package; ``encircle_agent``
(one robot's mind) and ``encircle_world`` (the truth and its node) import only the contract,
never each other; ``encircle_lab`` (what drives runs and studies them) may import all three.

Which modules may import ROS (rclpy, message packages, rosbags) follows from what a module is,
not from a list of exceptions: a module is a ROS adapter when

1. it is a node: its file is ``<name>_node.py``, a process that spins rclpy;
2. it is a codec: a module of the package ``encircle_msgs_py.codecs``, which converts between
   records and ROS messages;
3. it is named for the one ROS thing it adapts (``ROS_THINGS``): the node runtime every node
   shares, the QoS profiles, TF, the topic tool, RViz markers, the rosbag2 recording and
   its reader. Each must really import ROS, so the names cannot go stale.

Every other module is core and imports no ROS, and the cores of the robot and the world do not
import an adapter either.
"""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2] / "src"
PACKAGES = ("encircle_msgs_py", "encircle_agent", "encircle_world", "encircle_lab")
MAY_IMPORT = {  # package → the encircle packages it may import (besides itself)
    "encircle_msgs_py": set(),
    "encircle_agent": {"encircle_msgs_py"},
    "encircle_world": {"encircle_msgs_py"},
    "encircle_lab": {"encircle_msgs_py", "encircle_agent", "encircle_world"},
}
ROS_PACKAGES = {"rclpy", "std_msgs", "geometry_msgs", "sensor_msgs", "visualization_msgs",
                "diagnostic_msgs", "rosgraph_msgs", "builtin_interfaces", "nav_msgs", "rosbags", "tf2_msgs",
                "rcl_interfaces", "rosidl_runtime_py"}
ROS_THINGS = {  # module name → the ROS thing it adapts (rule 3)
    "node_runtime": "executors, the spin loop, signals and parameters of every node",
    "qos": "QoS profiles",
    "transforms": "TF messages",
    "topic_tool": "watching topics from the command line",
    "markers": "RViz markers and diagnostics of the truth",
    "recording": "writing the rosbag2 recording",
    "recording_reader": "reading and repairing the rosbag2 recording",
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def _modules(package: str):
    return sorted((ROOT / package / package).rglob("*.py"))


def is_adapter(path: Path) -> bool:
    """Return whether a module is a ROS adapter by the rules of the module docstring."""
    return path.name.endswith("_node.py") or "codecs" in path.parent.parts or path.stem in ROS_THINGS


def _project_imports(path: Path, package: str) -> set[str]:
    """Return the dotted encircle modules a module imports (relative imports resolved, names included)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    here = list(path.relative_to(ROOT / package).with_suffix("").parts)
    if here[-1] == "__init__":
        here = here[:-1]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = here[: len(here) - node.level] if path.name != "__init__.py" else here[: len(here) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names}
    return {name for name in found if name.split(".")[0] in PACKAGES}


def _module_path(dotted: str) -> Path | None:
    top = dotted.split(".")[0]
    base = ROOT / top / Path(*dotted.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def test_every_package_imports_only_the_packages_below_it():
    for package in PACKAGES:
        for path in _modules(package):
            others = (_imports(path) & set(PACKAGES)) - {package}
            assert others <= MAY_IMPORT[package], f"{path.relative_to(ROOT)} imports {others - MAY_IMPORT[package]}"


def test_the_robot_package_never_imports_the_world_package():
    for path in _modules("encircle_agent"):
        assert "encircle_world" not in _imports(path), f"{path.relative_to(ROOT)} imports the truth"


def test_the_world_package_never_imports_the_robot_package():
    for path in _modules("encircle_world"):
        assert "encircle_agent" not in _imports(path), f"{path.relative_to(ROOT)} imports a robot's mind"
        assert "encircle_lab" not in _imports(path), f"{path.relative_to(ROOT)} imports the lab"


def test_core_modules_import_no_ros():
    for package in PACKAGES:
        for path in _modules(package):
            if is_adapter(path):
                continue
            ros = _imports(path) & ROS_PACKAGES
            assert not ros, f"{path.relative_to(ROOT)} is core but imports {ros}"


def test_every_module_named_for_a_ros_thing_is_one_and_exists():
    found = {path.stem: path for package in PACKAGES for path in _modules(package) if path.stem in ROS_THINGS}
    assert set(found) == set(ROS_THINGS), f"no module for {set(ROS_THINGS) - set(found)}"
    for name, path in found.items():
        assert _imports(path) & ROS_PACKAGES, f"{path.relative_to(ROOT)} imports no ROS: not an adapter of {name}"
    nodes = [path for package in PACKAGES for path in _modules(package) if path.name.endswith("_node.py")]
    for path in nodes:
        assert "rclpy" in _imports(path), f"{path.relative_to(ROOT)} is named a node but runs no rclpy"


def test_the_cores_of_the_robot_and_the_world_import_no_adapter():
    for package in ("encircle_agent", "encircle_world"):
        for path in _modules(package):
            if is_adapter(path):
                continue
            for dotted in _project_imports(path, package):
                target = _module_path(dotted)
                assert target is None or not is_adapter(target), f"{path.relative_to(ROOT)} imports the adapter {dotted}"


def test_the_rules_see_a_violation(tmp_path):
    """The checks above would catch a core module importing ROS, and a world module importing a robot's mind."""
    bad = tmp_path / "planner_extra.py"
    bad.write_text("import rclpy\nfrom encircle_agent.agent import Agent\n")
    assert not is_adapter(bad) and _imports(bad) & ROS_PACKAGES
    assert "encircle_agent" in _imports(bad) and "encircle_agent" not in MAY_IMPORT["encircle_world"]
    assert is_adapter(tmp_path / "camera_node.py") and is_adapter(ROOT / "encircle_msgs_py" / "encircle_msgs_py"
                                                                  / "codecs" / "poses.py")


def test_no_robot_module_names_a_world_topic():
    for path in _modules("encircle_agent"):
        text = path.read_text()
        assert "/world/" not in text and "WORLD_TRUTH" not in text, path.name


# What a robot may not reach: the scenario (truth included), its loader, and what is derived
# from the scenario's seed or the whole scenario (robot_noise, entity_rng). It gets a RobotConfig.
SCENARIO_NAMES = {"Scenario", "load_scenario", "load_scenario_text", "load_scenario_data", "robot_noise",
                  "entity_rng", "write_robot_configs", "resolved_yaml", "with_robot_count"}


def _names(path: Path) -> set[str]:
    """Return every name a module imports or refers to (imports, names, attributes, module paths)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            names |= {a.name for a in node.names} | set((node.module or "").split("."))
        elif isinstance(node, ast.Import):
            names |= {part for a in node.names for part in a.name.split(".")}
        elif isinstance(node, ast.Name):
            names.add(node.id)
        elif isinstance(node, ast.Attribute):
            names.add(node.attr)
    return names


def test_no_robot_module_reaches_the_scenario():
    for path in _modules("encircle_agent"):
        names = _names(path)
        assert not names & SCENARIO_NAMES, f"{path.relative_to(ROOT)} refers to {names & SCENARIO_NAMES}"
        assert "loader" not in names, f"{path.relative_to(ROOT)} imports the scenario loader"


def test_the_check_sees_a_scenario_reference(tmp_path):
    """The check above would catch a robot module that loads a scenario."""
    bad = tmp_path / "bad.py"
    bad.write_text("from encircle_msgs_py import scenario\n\ndef f(p):\n    return scenario.load_scenario(p).target\n")
    assert "load_scenario" in _names(bad)


def test_no_robot_module_sees_the_link_table():
    # The radio medium (world, harness, the node's reception) decides what is delivered; the
    # robot's code is handed packets only (docs/radio.md).
    for path in _modules("encircle_agent"):
        text = path.read_text()
        for name in ("LinkTable", "senders_to", "receivers_of", "RADIO_LINKS", "link_table"):
            assert name not in text, (path.name, name)


def test_no_two_modules_import_each_other():
    """The module import graph (imports inside functions included) has no cycle, so each room reads bottom-up."""
    graph: dict[Path, set[Path]] = {}
    for package in PACKAGES:
        for path in _modules(package):
            targets = {_module_path(dotted) for dotted in _project_imports(path, package)}
            graph[path] = {t for t in targets if t is not None and t != path and t.name != "__init__.py"}
    done: set[Path] = set()

    def visit(path: Path, stack: list[Path]) -> None:
        if path in stack:
            cycle = stack[stack.index(path):] + [path]
            raise AssertionError("import cycle: " + " → ".join(str(p.relative_to(ROOT)) for p in cycle))
        if path in done:
            return
        for target in graph.get(path, ()):
            visit(target, [*stack, path])
        done.add(path)

    for path in graph:
        visit(path, [])


NODE_MAX_LINES = 320  # a node is ROS wiring only (docs/architecture.md, "The nodes"); more means logic crept in


def test_every_node_file_stays_thin():
    nodes = [path for package in PACKAGES for path in _modules(package) if path.name.endswith("_node.py")]
    assert nodes, "no *_node.py found"
    for path in nodes:
        lines = len(path.read_text().splitlines())
        assert lines <= NODE_MAX_LINES, (f"{path.relative_to(ROOT)} has {lines} lines (at most {NODE_MAX_LINES}): "
                                         "move what is not ROS wiring into a core module beside it")
