"""Build script of the balloon_sensors ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "balloon_sensors"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["config/*.yaml", "config/*.msg"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob(PACKAGE + "/config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Balloon GNC team",
    maintainer_email="gnc-team@balloon-gnc.org",
    description="Emulated star tracker, rotary encoder and IMU with noise and faults.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "star_tracker_node = balloon_sensors.nodes:main_star_tracker",
            "encoder_node = balloon_sensors.nodes:main_encoder",
            "imu_node = balloon_sensors.nodes:main_imu",
            "sensors_node = balloon_sensors.nodes:main_sensors",
        ],
    },
)
