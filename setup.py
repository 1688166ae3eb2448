"""ament_python package wheel_power_manager: installs with colcon in a ROS workspace and
with pip into a virtual environment (then the shipped config is found under
<prefix>/share/wheel_power_manager/config)."""

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "wheel_power_manager"
HERE = Path(__file__).resolve().parent


def tree(folder: str, patterns: tuple[str, ...]) -> list[tuple[str, list[str]]]:
    """data_files entries that keep the folder structure under share/<package>/."""
    entries: dict[str, list[str]] = {}
    for pattern in patterns:
        for path in sorted((HERE / folder).rglob(pattern)):
            if path.is_file():
                rel = path.relative_to(HERE)
                entries.setdefault(f"share/{PACKAGE}/{rel.parent.as_posix()}", []).append(
                    rel.as_posix())
    return sorted(entries.items())


NODES = {
    "wheel_state_estimator": "wheel_power_manager.ros.estimator_node:main",
    "torque_allocator": "wheel_power_manager.ros.allocator_node:main",
    "can_bridge": "wheel_power_manager.ros.can_bridge_node:main",
    "power_monitor": "wheel_power_manager.ros.power_monitor_node:main",
    "wheel_power_manager": "wheel_power_manager.ros.composed:main",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*", "msg_adapters", "msg_adapters.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        *tree("config", ("*.yaml", "*.dbc")),
        *tree("launch", ("*.py",)),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="wheel_power_manager maintainers",
    maintainer_email="wpm-maintainers@example.com",
    description="Onboard wheel power management for multi-wheel-drive vehicles",
    license="Apache-2.0",
    tests_require=["pytest"],
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "wpm = wheel_power_manager.cli:main",
            *(f"{name} = {target}" for name, target in NODES.items()),
        ],
    },
)
