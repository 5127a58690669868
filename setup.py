"""ament_python package irld_ros (also pip-installable into a plain venv)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "irld_ros"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "benchmarks"]),
    package_data={package_name: ["py.typed"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml") + glob("config/*.xml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.*")),
        ("share/" + package_name + "/launch/rviz", glob("launch/rviz/*.rviz")),
        ("share/" + package_name + "/maps", glob("maps/*.yaml") + glob("maps/*.pgm") + ["maps/README.md"]),
        ("share/" + package_name + "/bags", glob("bags/*.mcap")),
        # pip ignores setup.cfg's script dir: install the node executable where
        # `ros2 run irld_ros estimator` looks for it.
        ("lib/" + package_name, ["bin/estimator"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="irld_ros team",
    maintainer_email="team@irld-ros.invalid",
    description="Inverse Reinforcement Learning for Dynamics on ROS 2",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "irld-ros = irld_ros.cli:main",
            "estimator = irld_ros.ros.estimator_node:main",
        ],
    },
)
