"""The core and everything up to the pipeline must work without ROS, CAN or bag libraries
(design.md §2).  Checked two ways: by importing them with those libraries blocked, and by
reading every module's imports."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BANNED = ("rclpy", "can", "cantools", "rosbags", "std_msgs", "sensor_msgs", "geometry_msgs",
          "nav_msgs", "diagnostic_msgs", "builtin_interfaces", "rosgraph_msgs")
#: subpackages allowed to talk to the outside world
IO_LAYERS = ("io", "ros", "cli", "replay", "sim_io")
PURE_MODULES = [
    "wheel_power_manager.core.vehicle", "wheel_power_manager.core.tire",
    "wheel_power_manager.core.loads", "wheel_power_manager.core.dynamics",
    "wheel_power_manager.core.efficiency", "wheel_power_manager.core.types",
    "wheel_power_manager.core.terrain", "wheel_power_manager.config",
    "wheel_power_manager.safety", "wheel_power_manager.diagnostics",
    "wheel_power_manager.allocation", "wheel_power_manager.estimation",
    "wheel_power_manager.pipeline",
]

BLOCKER = """
import sys, importlib.abc
BANNED = {banned!r}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in BANNED:
            raise ImportError('blocked for the layering test: ' + name)
        return None
sys.meta_path.insert(0, Block())
import importlib
for m in {modules!r}:
    importlib.import_module(m)
    print('ok', m)
"""


def test_pure_layers_import_with_io_libraries_blocked() -> None:
    code = BLOCKER.format(banned=BANNED, modules=PURE_MODULES)
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("ok ") == len(PURE_MODULES)


def test_blocker_really_blocks() -> None:
    """The test above would be worthless if the blocker let things through."""
    code = BLOCKER.format(banned=BANNED, modules=["rclpy"])
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and "blocked for the layering test" in proc.stderr


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_no_module_outside_the_io_layers_imports_io_libraries() -> None:
    offenders = []
    for path in sorted((REPO / "wheel_power_manager").rglob("*.py")):
        rel = path.relative_to(REPO / "wheel_power_manager")
        if rel.parts[0] in IO_LAYERS:
            continue
        bad = _imports(path) & set(BANNED)
        if bad:
            offenders.append(f"{rel}: {sorted(bad)}")
    assert not offenders, "pure modules importing I/O libraries:\n" + "\n".join(offenders)
