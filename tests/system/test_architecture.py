"""The shape docs/architecture.md asks for: pure cores, thin nodes, robots blind to the truth."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2] / "src"
NODE_MODULES = {"robot_node.py", "world_node.py", "launcher.py", "markers.py", "topic_tool.py", "recording.py",
                "round_floor_node.py",
                "codecs.py", "qos.py", "transforms.py"}
ROS_PACKAGES = {"rclpy", "std_msgs", "geometry_msgs", "sensor_msgs", "visualization_msgs",
                "diagnostic_msgs", "rosgraph_msgs", "builtin_interfaces", "nav_msgs", "rosbags", "tf2_msgs"}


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


def test_core_modules_import_no_ros():
    for package in ("encircle_msgs_py", "encircle_agent", "encircle_world"):
        for path in _modules(package):
            if path.name in NODE_MODULES:
                continue
            ros = _imports(path) & ROS_PACKAGES
            assert not ros, f"{path.relative_to(ROOT)} is core but imports {ros}"


def test_the_robot_package_never_imports_the_world_package():
    for path in _modules("encircle_agent"):
        assert "encircle_world" not in _imports(path), f"{path.relative_to(ROOT)} imports the truth"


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
