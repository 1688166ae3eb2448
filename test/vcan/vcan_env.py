"""Helpers of the real-SocketCAN suite (interface checks, ip/tc, subprocess env)."""

from __future__ import annotations

import os
import socket
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def socketcan_problem(channel: str) -> str | None:
    """None when ``channel`` is a SocketCAN interface that is up, else why not."""
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (OSError, AttributeError) as exc:
        return (f"this kernel has no SocketCAN ({exc}); run tools/vcan_qemu/run.sh to run "
                "this suite in a QEMU guest")
    try:
        s.bind((channel,))
    except OSError as exc:
        return (f"no SocketCAN interface {channel} ({exc}); create it with "
                f"`sudo ip link add dev {channel} type vcan && sudo ip link set {channel} up`")
    finally:
        s.close()
    flags = Path(f"/sys/class/net/{channel}/flags")
    if flags.is_file() and not int(flags.read_text(), 16) & 0x1:
        return f"{channel} is down: `sudo ip link set {channel} up`"
    return None


def ip(*args: str) -> None:
    """Run ``ip`` (or ``tc`` when args[0] == 'tc'); raise with its stderr on failure."""
    cmd = list(args) if args[0] == "tc" else ["ip", *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: {r.stderr.strip()}")


def python_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH")) if p)
    return env
