"""The colcon workspace builds the four ament_python packages and an entry point runs."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("encircle_msgs_py", "encircle_agent", "encircle_world", "encircle_lab")


def test_every_package_is_a_format3_ament_python_package():
    import xml.etree.ElementTree as ET

    for name in PACKAGES:
        pkg = ROOT / "src" / name
        root = ET.parse(pkg / "package.xml").getroot()
        assert root.get("format") == "3"
        assert root.findtext("name") == name
        assert root.find("export/build_type").text == "ament_python"
        assert (pkg / "resource" / name).exists()
        assert (ROOT / "ros2_ws" / "src" / name).resolve() == pkg.resolve()


@pytest.mark.slow
def test_colcon_builds_the_workspace_and_an_installed_entry_point_runs(tmp_path):
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.exists():
        colcon = shutil.which("colcon")
    assert colcon, "colcon is not installed (requirements/dev.txt)"
    ws = ROOT / "ros2_ws"
    build = subprocess.run(
        [str(colcon), "--log-base", str(tmp_path / "log"), "build",
         "--build-base", str(tmp_path / "build"), "--install-base", str(tmp_path / "install"),
         "--event-handlers", "console_direct-"],
        cwd=ws, capture_output=True, text=True, timeout=600,
    )
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    for name in PACKAGES:
        assert (tmp_path / "install" / name / "share" / name / "package.xml").exists()
    assert (tmp_path / "install" / "encircle_msgs_py" / "share" / "encircle_msgs_py" / "scenarios"
            / "default.yaml").exists()
    assert (tmp_path / "install" / "encircle_world" / "share" / "encircle_world" / "rviz"
            / "encircle.rviz").exists()
    assert (tmp_path / "install" / "encircle_lab" / "share" / "encircle_lab" / "launch"
            / "encircle.launch.py").exists()
    for package, script in (("encircle_agent", "robot_node"), ("encircle_world", "world_node"),
                            ("encircle_lab", "encircle")):
        assert (tmp_path / "install" / package / "lib" / package / script).exists(), script
    # Source the workspace and run an installed console script from a neutral directory, the
    # way `ros2 run encircle_msgs_py check_scenario` would (scripts live in lib/<package>/), as
    # docs/architecture.md says, with a clean PATH: no venv on it, so nothing of the venv's own
    # install can stand in for the workspace's.
    env = {k: v for k, v in os.environ.items() if k.startswith("ROS_") or k in ("HOME", "LANG")}
    env["PATH"] = "/usr/bin:/bin"
    script = (f"source {tmp_path / 'install' / 'setup.bash'} && "
              "$COLCON_PREFIX_PATH/encircle_msgs_py/lib/encircle_msgs_py/check_scenario default"
              " > /dev/null && "
              f"{sys.executable} -c 'import encircle_msgs_py; print(encircle_msgs_py.__file__)'")
    run = subprocess.run(["bash", "-c", script], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert str(tmp_path / "install") in run.stdout
