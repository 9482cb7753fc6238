"""ament_python package: ``colcon build`` puts the executables in lib/esc_ros (setup.cfg) for
``ros2 run``; ``pip install .`` puts the same entry points on PATH."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "esc_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["esc_ros", "esc_ros.*", "plant_sim", "plant_sim.*",
                                    "esc_common", "esc_common.*"]),
    package_data={PACKAGE: ["config/*.yaml", "config/*.xml", "config/sweeps/*.yaml",
                           "config/foxglove/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("esc_ros/config/*.yaml") + glob("esc_ros/config/*.xml")),
        (f"share/{PACKAGE}/config/sweeps", glob("esc_ros/config/sweeps/*.yaml")),
        (f"share/{PACKAGE}/foxglove", glob("esc_ros/config/foxglove/*.json")),
    ],
    python_requires=">=3.10",
    install_requires=["numpy", "scipy", "filterpy", "mcap", "mcap-ros2-support", "pyyaml",
                      "zstandard", "foxglove-sdk"],
    extras_require={"dask": ["distributed"]},  # esc_ros sweep --dask
    zip_safe=False,
    maintainer="esc_ros maintainers",
    description="Extremum seeking control with attenuated steady-state oscillations for ROS 2",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "esc_ros = esc_ros.cli:main",
            "plant = esc_ros.nodes.plant:main",
            "controller = esc_ros.nodes.controller:main",
            "managed_controller = esc_ros.nodes.managed_controller:main",
            "recorder = esc_ros.nodes.recorder:main",
            "pair = esc_ros.nodes.pair:main",
            "tune = esc_ros.nodes.tune:main",
            "bridge = esc_ros.nodes.bridge:main",
        ],
    },
)
