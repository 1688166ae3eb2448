"""The ROS-workspace path: `colcon build` of this package in a temporary workspace against the
pip-installed Jazzy, then the installed tree has what `ros2 run` / `ros2 launch` need."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
EXECUTABLES = ("wpm", "wheel_state_estimator", "torque_allocator", "can_bridge",
               "power_monitor", "wheel_power_manager")


def test_colcon_build_installs_a_complete_package(tmp_path: Path) -> None:
    colcon = Path(sys.executable).parent / "colcon"
    assert colcon.exists(), "colcon is part of requirements-dev.txt"
    src = tmp_path / "ws" / "src" / "wheel_power_manager"
    # The source as a user checks it out: files git knows (tracked or not ignored), no venv
    # or build products.
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout.split()
    if not files:  # not a git checkout: copy the package parts
        files = [str(p.relative_to(REPO)) for p in REPO.rglob("*") if p.is_file()
                 and ".venv" not in p.parts]
    for f in files:
        if (REPO / f).is_file():
            (src / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / f, src / f)
    env = dict(os.environ, PATH=f"{colcon.parent}{os.pathsep}{os.environ.get('PATH', '')}")
    proc = subprocess.run([str(colcon), "build", "--base-paths", "src"], cwd=tmp_path / "ws",
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    inst = tmp_path / "ws" / "install" / "wheel_power_manager"
    for exe in EXECUTABLES:
        assert (inst / "lib" / "wheel_power_manager" / exe).is_file(), exe
    share = inst / "share" / "wheel_power_manager"
    assert (inst / "share" / "ament_index" / "resource_index" / "packages"
            / "wheel_power_manager").is_file()
    assert (share / "package.xml").is_file()
    assert (share / "config" / "terrains.yaml").is_file()
    for v in ("man_10t_8x8", "hmmwv_4x4", "man_7t_6x6", "robot_4x4"):
        assert (share / "config" / "vehicles" / f"{v}.yaml").is_file()
    # The installed package finds its installed config (not the source tree's).
    site = next(inst.glob("lib/python3*/site-packages"))
    probe = ("import wheel_power_manager.config as c; print(c.config_dir()); "
             "print(c.load_vehicle('man_10t_8x8').n_wheels)")
    out = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path,
                         env=dict(env, PYTHONPATH=str(site)), capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split()
    assert lines[0] == str(share / "config") and lines[1] == "8"
    # The console script runs from the install space.
    out = subprocess.run([str(inst / "lib" / "wheel_power_manager" / "wpm"), "info", "robot_4x4"],
                         env=dict(env, PYTHONPATH=str(site)), capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and "robot_4x4: 2 axles, 4 wheels" in out.stdout, out.stderr
