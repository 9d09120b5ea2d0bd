from setuptools import find_packages, setup

package_name = "encircle_lab"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", ["launch/encircle.launch.py"]),
    ],
    install_requires=["setuptools", "numpy", "pyyaml", "encircle_msgs_py", "encircle_agent", "encircle_world"],
    zip_safe=True,
    maintainer="encircle developers",
    maintainer_email="encircle@example.org",
    description="The encircle lab: harness, launcher, CLI, run folders, recordings, report, experiments, benchmark.",
    license="MIT",
    entry_points={
        "console_scripts": [
            "encircle = encircle_lab.cli:main",
        ],
    },
)
