"""On a real SocketCAN vcan: the suite-side codec + bus in this process, the simulated drives
in another process, closed loop for a few seconds; then the suite goes silent and the drives
must time out to zero torque on their own.

Under QEMU/TCG on a loaded host everything is 10–100× slower than native, so the loop runs
until the speeds have settled (bounded), and every wait on the other process is bounded."""

from __future__ import annotations

import json
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np

from msg_adapters.can_codec import DrivelineCodec, DriveState, DriveStatus, SuiteState
from wheel_power_manager.io.can_bus import BusState, CanBus, CanBusConfig

from .vcan_env import python_env

INERTIA, DAMPING, GAIN = 2.0, 0.1, 5.0
SETTLED_S, MAX_LOOP_S, START_TIMEOUT_S = 1.5, 120.0, 300.0


def test_frame_between_two_socketcan_buses(vcan0: str) -> None:
    cfg = CanBusConfig(interface="socketcan", channel=vcan0)
    with CanBus(cfg) as a, CanBus(cfg) as b:
        assert a.send([can.Message(arbitration_id=0x123, data=b"\x01\x02",
                                   is_extended_id=False)]).ok
        got = b.receive(timeout_s=5.0)
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x123, b"\x01\x02")]
        assert a.receive(timeout_s=0.2) == []  # receive_own_messages is off


def _lines(proc: subprocess.Popen[str]) -> queue.Queue[str]:
    q: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            q.put(line)
    threading.Thread(target=pump, daemon=True).start()
    return q


def test_closed_loop_with_drives_in_another_process(vcan0: str, tmp_path: Path) -> None:
    err_file = (tmp_path / "drives.stderr").open("w+")
    drives = subprocess.Popen(
        [sys.executable, "-m", "wheel_power_manager.io.drive_sim", "--channel", vcan0,
         "--duration-s", str(MAX_LOOP_S + 30.0), "--inertia", str(INERTIA),
         "--damping", str(DAMPING), "--until-silent-s", "1.0"],
        stdout=subprocess.PIPE, stderr=err_file, text=True, env=python_env())
    try:
        lines = _lines(drives)
        try:
            ready = lines.get(timeout=START_TIMEOUT_S)
        except queue.Empty:
            raise AssertionError(f"the drive process did not start in {START_TIMEOUT_S} s"
                                 ) from None
        assert json.loads(ready) == {"ready": True}, ready
        codec = DrivelineCodec.from_yaml()
        target = np.linspace(5.0, 40.0, 8)
        expected = target * GAIN / (GAIN + DAMPING)  # steady state of J ω' = K(ω*−ω) − cω
        measured = np.full(8, np.nan)
        states: dict[int, DriveState] = {}
        cfg = CanBusConfig(interface="socketcan", channel=vcan0)
        with CanBus(cfg, tx_ids=(*codec.command_ids, codec.heartbeat_id)) as bus:
            bus.start_heartbeat(lambda: codec.encode_heartbeat(SuiteState.RUN), 0.1)
            t0 = next_t = time.monotonic()
            settled_since: float | None = None
            cycles = 0
            while (t := time.monotonic()) - t0 < MAX_LOOP_S:
                for m in bus.receive():
                    s = codec.decode(m, t - t0)
                    if isinstance(s, DriveStatus):
                        measured[s.wheel_index] = s.speed_radps
                        states[s.wheel_index] = s.state
                cmd = np.where(np.isnan(measured), 0.0,
                               np.clip(GAIN * (target - measured), -2000.0, 2000.0))
                report = bus.send(codec.encode_command(cmd))
                assert report.ok, report.errors
                cycles += 1
                close = bool(np.all(np.abs(measured - expected) < 0.03 * expected))
                settled_since = (settled_since or t) if close else None
                if settled_since is not None and t - settled_since > SETTLED_S:
                    break
                next_t = max(next_t + 0.01, time.monotonic())
                time.sleep(max(0.0, next_t - time.monotonic()))
            loop_s = time.monotonic() - t0
            bus.stop_heartbeat()
            assert settled_since is not None, \
                f"speeds {measured.round(2)} did not settle at {expected.round(2)} " \
                f"in {loop_s:.0f} s ({cycles} cycles)"
            assert all(states[i] is DriveState.ACTIVE for i in range(8)), states
            # silence: within 100 ms (+ a status period + slack) the drives report TIMEOUT
            time.sleep(1.0)
            bus.receive()
            timed_out: dict[int, DriveStatus] = {}
            deadline = time.monotonic() + 30.0
            while len(timed_out) < 8 and time.monotonic() < deadline:
                for m in bus.receive(timeout_s=1.0):
                    s = codec.decode(m, 1000.0 + time.monotonic())
                    if isinstance(s, DriveStatus):
                        timed_out[s.wheel_index] = s
            assert {i: s.state for i, s in timed_out.items()} == \
                {i: DriveState.TIMEOUT for i in range(8)}
            assert all(s.torque_nm == 0.0 for s in timed_out.values())
            st = bus.status()
            assert st.state is BusState.ACTIVE and st.foreign_tx_frames == 0
            assert codec.rx_rejected == 0
        drives.wait(timeout=120)  # it exits after 1 s without commands
    finally:
        if drives.poll() is None:
            drives.kill()
            drives.wait(timeout=30)
        err_file.seek(0)
        err = err_file.read()
        err_file.close()
    assert drives.returncode == 0, err
    out = []
    while not lines.empty():
        out.append(lines.get())
    summary = json.loads(out[-1])
    print(f"closed loop: {cycles} cycles in {loop_s:.1f} s; drives: {summary}")
    assert summary["rejected"] == 0 and summary["e2e_rejected"] == 0
    assert summary["accepted"] >= 3 * cycles * 0.95  # three command frames per cycle
    assert summary["timeouts"] >= 8 and summary["states"] == ["TIMEOUT"] * 8
    assert summary["bus_state"] == "active" and summary["status_send_failures"] == 0
