"""Build script of the balloon_tools ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "balloon_tools"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={PACKAGE: ["config/*.yaml", "scenarios/*.yaml", "scenarios/faults/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        ("share/" + PACKAGE + "/config", glob(PACKAGE + "/config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="Balloon GNC team",
    maintainer_email="gnc-team@balloon-gnc.org",
    description="balloon CLI, in-process runner, recorder, analysis, replay, campaigns.",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "balloon = balloon_tools.cli:main",
            "recorder_node = balloon_tools.recorder_node:main",
            "chain_node = balloon_tools.chain_node:main",
        ],
    },
)
