"""ament_python package set-up for delta_twin.

Executables end up in ``<prefix>/lib/delta_twin/`` where ``ros2 run`` looks for them: colcon
puts the console scripts there through ``setup.cfg``; a plain ``pip install .`` (a wheel)
ignores ``setup.cfg`` and puts them in ``bin/``, so the same entry points are also shipped
as small executable files under ``lib/delta_twin`` (``data_files`` keep the mode).
"""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "delta_twin"
NODES = ["trajectory", "plant", "monitor", "recorder", "player"]
#: executables whose module is not <name>_node (the Foxglove relay)
OTHER_EXECUTABLES = {"foxglove": "delta_twin.ros.foxglove_relay:main"}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["tests", "tests.*"]),
    package_data={PACKAGE: ["data/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.xml") + glob("config/*.json")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/config/variants", glob("config/variants/*.yaml")),
        (f"share/{PACKAGE}/config/sweeps", glob("config/sweeps/*.yaml")),
        (f"lib/{PACKAGE}", [f"scripts/{n}" for n in [*NODES, *OTHER_EXECUTABLES]]),
    ],
    install_requires=["setuptools", "numpy", "scipy", "pyyaml", "matplotlib", "rosbags", "pin",
                      "tqdm", "dask[distributed]", "pyarrow", "numba"],
    zip_safe=True,
    maintainer="delta_twin maintainers",
    maintainer_email="maintainers@delta-twin.invalid",
    description="Digital twin of a Delta parallel robot (ROS 2, Pinocchio)",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "delta-twin = delta_twin.cli.main:main",
        ] + [f"{n} = delta_twin.ros.{n}_node:main" for n in NODES]
          + [f"{n} = {target}" for n, target in OTHER_EXECUTABLES.items()],
    },
)
