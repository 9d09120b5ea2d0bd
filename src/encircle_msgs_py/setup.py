from glob import glob

from setuptools import find_packages, setup

package_name = "encircle_msgs_py"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["scenarios/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/scenarios", glob(package_name + "/scenarios/*.yaml")),
    ],
    install_requires=["setuptools", "numpy", "pyyaml", "pydantic>=2", "shapely>=2"],
    zip_safe=True,
    maintainer="encircle developers",
    maintainer_email="encircle@example.org",
    description="Records, scenario contract, topics, QoS and codecs for encircle.",
    license="MIT",
    entry_points={
        "console_scripts": [
            "check_scenario = encircle_msgs_py.scenario.cli:main",
        ],
    },
)
