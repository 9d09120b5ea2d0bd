"""The shape docs/architecture.md asks for: pure cores, thin nodes, robots blind to the truth."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent / "src"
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
