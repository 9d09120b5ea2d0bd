"""Which rosdep key provides each Python import of the packages (read by tests/system/test_package_xml.py).

Checked by hand against ros/rosdistro at commit 8468e88 (2026-08-22), the keys ``rosdep install``
resolves for Jazzy:

* ``PYTHON_KEYS``: third-party Python modules, keys of ``rosdep/python.yaml``. filterpy and
  rosbags have no distribution package, only the pip keys (``python3-filterpy-pip``,
  ``python3-rosbags-pip``); ``python3-filterpy`` is not a key.
* ``ROS_PACKAGES``: ROS packages are keys by their own names; each is released for Jazzy in
  ``jazzy/distribution.yaml`` by the repository given.
"""

PYTHON_KEYS = {
    "filterpy": "python3-filterpy-pip",
    "matplotlib": "python3-matplotlib",
    "numpy": "python3-numpy",
    "pydantic": "python3-pydantic",
    "rosbags": "python3-rosbags-pip",
    "scipy": "python3-scipy",
    "shapely": "python3-shapely",
    "yaml": "python3-yaml",
}

ROS_PACKAGES = {  # import name (= package and key) → the Jazzy repository that releases it
    "ament_index_python": "ament_index",
    "builtin_interfaces": "rcl_interfaces",
    "diagnostic_msgs": "common_interfaces",
    "geometry_msgs": "common_interfaces",
    "launch": "launch",
    "launch_ros": "launch_ros",
    "rcl_interfaces": "rcl_interfaces",
    "rclpy": "rclpy",
    "rosgraph_msgs": "rcl_interfaces",
    "rosidl_runtime_py": "rosidl_runtime_py",
    "std_msgs": "common_interfaces",
    "tf2_msgs": "geometry2",
    "visualization_msgs": "common_interfaces",
}

# Imports that rosdistro (at 8468e88) has no key for, neither a distribution package nor a pip
# key: package.xml cannot declare them, so they come from requirements/python.txt (pip), as
# docs/architecture.md says for a ROS 2 install.
NO_ROSDEP_KEY = {
    "mcap": "reads a recording whose writer died (recording_recovery.py); no python3-mcap key",
    "dask": "experiments on a Dask cluster (task_pool.py); no python3-dask key",
    "distributed": "the Dask cluster client (task_pool.py); no key",
}

TEST_KEYS = {"python3-pytest"}  # test_depend keys (rosdep/python.yaml)


def rosdep_key(import_name: str) -> str | None:
    """Return the rosdep key of a top-level import, or None if it is not known here."""
    if import_name in ROS_PACKAGES:
        return import_name
    return PYTHON_KEYS.get(import_name)
