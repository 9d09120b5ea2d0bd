from setuptools import find_packages, setup

package_name = "encircle_agent"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools", "numpy", "scipy", "shapely>=2", "filterpy", "encircle_msgs_py"],
    zip_safe=True,
    maintainer="encircle developers",
    maintainer_email="encircle@example.org",
    description="One encircle robot: EKF, consensus, safe cell, planner, controller and node.",
    license="MIT",
    entry_points={"console_scripts": ["robot_node = encircle_agent.robot_node:main"]},
)
