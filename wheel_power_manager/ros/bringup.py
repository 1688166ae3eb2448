"""Plain-Python bring-up: what ``launch/wheel_power_manager.launch.py`` does, without
``launch`` (not on PyPI) — and what the tests run.

``composed`` (default): one process, the ``wheel_power_manager`` executable.
``split``: one process per node (``wheel_state_estimator``, ``torque_allocator``,
``power_monitor``, and ``can_bridge`` when ``can.enabled``), talking over DDS.

Usage::

    python -m wheel_power_manager.ros.bringup [--mode split] [--params-file F]
        [--namespace NS] [-p name:=value ...]
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..config import config_dir

#: executable name → module (setup.py installs the same names as console scripts)
NODE_MODULES = {
    "wheel_power_manager": "wheel_power_manager.ros.composed",
    "wheel_state_estimator": "wheel_power_manager.ros.estimator_node",
    "torque_allocator": "wheel_power_manager.ros.allocator_node",
    "can_bridge": "wheel_power_manager.ros.can_bridge_node",
    "power_monitor": "wheel_power_manager.ros.power_monitor_node",
}
SPLIT = ("wheel_state_estimator", "torque_allocator", "power_monitor")


def default_params_file() -> Path:
    return config_dir() / "wheel_power_manager.params.yaml"


@dataclass(frozen=True)
class BringupSpec:
    mode: str = "composed"
    params_file: Path | None = None
    namespace: str = ""
    overrides: tuple[str, ...] = ()
    can_enabled: bool = False

    def executables(self) -> tuple[str, ...]:
        if self.mode == "composed":
            return ("wheel_power_manager",)
        if self.mode == "split":
            return (*SPLIT, "can_bridge") if self.can_enabled else SPLIT
        raise ValueError(f"unknown mode {self.mode!r} (composed or split)")


def command_line(executable: str, spec: BringupSpec, python: str = sys.executable
                 ) -> list[str]:
    """The argv that starts one node: ``python -m module --ros-args ...``."""
    args = [python, "-m", NODE_MODULES[executable], "--ros-args"]
    params = spec.params_file or default_params_file()
    args += ["--params-file", str(params)]
    if spec.namespace:
        args += ["-r", f"__ns:={spec.namespace}"]
    for o in spec.overrides:
        args += ["-p", o]
    return args


def start(spec: BringupSpec, env: dict[str, str] | None = None) -> list[subprocess.Popen[bytes]]:
    """Start every process of ``spec``; the caller stops them with :func:`stop`."""
    return [subprocess.Popen(command_line(exe, spec), env=env)
            for exe in spec.executables()]


def stop(procs: Sequence[subprocess.Popen[bytes]], timeout_s: float = 5.0) -> list[int]:
    """SIGINT each process (their shutdown path sends zero torque), wait, kill stragglers."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    deadline = time.monotonic() + timeout_s
    codes = []
    for p in procs:
        try:
            codes.append(p.wait(timeout=max(0.1, deadline - time.monotonic())))
        except subprocess.TimeoutExpired:
            p.kill()
            codes.append(p.wait())
    return codes


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="wpm-bringup", description=__doc__.split("\n\n")[0])
    ap.add_argument("--mode", choices=("composed", "split"), default="composed")
    ap.add_argument("--params-file", type=Path, default=None)
    ap.add_argument("--namespace", default="")
    ap.add_argument("--can", action="store_true", help="also start can_bridge (split mode)")
    ap.add_argument("-p", dest="overrides", action="append", default=[],
                    metavar="NAME:=VALUE", help="parameter override, repeatable")
    a = ap.parse_args(argv)
    spec = BringupSpec(mode=a.mode, params_file=a.params_file, namespace=a.namespace,
                       overrides=tuple(a.overrides), can_enabled=a.can)
    procs = start(spec)
    try:
        while all(p.poll() is None for p in procs):
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    codes = stop(procs)
    return max(codes, default=0)


if __name__ == "__main__":
    sys.exit(main())
