from setuptools import find_packages, setup

package_name = "encircle_world"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/rviz", ["rviz/encircle.rviz"]),
    ],
    install_requires=["setuptools", "numpy", "shapely>=2", "pyyaml", "encircle_msgs_py"],
    zip_safe=True,
    maintainer="encircle developers",
    maintainer_email="encircle@example.org",
    description="The encircle world: truth, sensors, radio, collisions, metrics, and the world node.",
    license="MIT",
    entry_points={
        "console_scripts": [
            "world_node = encircle_world.world_node:main",
        ],
    },
)
