"""ament_python package: `colcon build` installs the node scripts into lib/pam_actuator_ros
(for `ros2 run`); a plain pip install puts the same console scripts on PATH."""
import runpy
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "pam_actuator_ros"
# the node registry, read without importing the package
REGISTRY = runpy.run_path(f"{PACKAGE}/nodes/registry.py")

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["data/*.csv", "data/*.md"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.eds") + glob("config/*.xml")),
        (f"share/{PACKAGE}/config/scenarios", glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/config/plants", glob("config/plants/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="pam_actuator_ros developers",
    maintainer_email="dev@pam-actuator.invalid",
    description="Antagonistic pneumatic muscle rotary actuator: model, CANopen valves, control, simulation.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": REGISTRY["console_scripts"](),
    },
)
