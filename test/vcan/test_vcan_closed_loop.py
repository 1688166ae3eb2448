"""On a real SocketCAN vcan: the suite-side codec + bus in this process, the simulated drives
in another process, closed loop for a few seconds; then the suite goes silent and the drives
must time out to zero torque on their own."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import can
import numpy as np

from msg_adapters.can_codec import DrivelineCodec, DriveState, DriveStatus, SuiteState
from wheel_power_manager.io.can_bus import BusState, CanBus, CanBusConfig

from .vcan_env import python_env

INERTIA, DAMPING, GAIN = 2.0, 0.1, 20.0


def test_frame_between_two_socketcan_buses(vcan0: str) -> None:
    cfg = CanBusConfig(interface="socketcan", channel=vcan0)
    with CanBus(cfg) as a, CanBus(cfg) as b:
        assert a.send([can.Message(arbitration_id=0x123, data=b"\x01\x02",
                                   is_extended_id=False)]).ok
        got = b.receive(timeout_s=2.0)
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(0x123, b"\x01\x02")]
        assert a.receive(timeout_s=0.2) == []  # receive_own_messages is off


def test_closed_loop_with_drives_in_another_process(vcan0: str) -> None:
    duration_s, loop_s = 9.0, 4.0
    drives = subprocess.Popen(
        [sys.executable, "-m", "wheel_power_manager.io.drive_sim", "--channel", vcan0,
         "--duration-s", str(duration_s), "--inertia", str(INERTIA),
         "--damping", str(DAMPING)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=python_env())
    try:
        assert drives.stdout is not None
        ready = drives.stdout.readline()  # imports over 9p under TCG take a while
        assert json.loads(ready) == {"ready": True}, drives.stderr.read() if drives.stderr \
            else ready
        codec = DrivelineCodec.from_yaml()
        target = np.linspace(5.0, 40.0, 8)
        measured = np.full(8, np.nan)
        states: dict[int, DriveState] = {}
        cfg = CanBusConfig(interface="socketcan", channel=vcan0)
        with CanBus(cfg, tx_ids=(*codec.command_ids, codec.heartbeat_id)) as bus:
            bus.start_heartbeat(lambda: codec.encode_heartbeat(SuiteState.RUN), 0.1)
            t0 = time.monotonic()
            next_t = t0
            cycles = 0
            while (t := time.monotonic()) - t0 < loop_s:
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
                next_t += 0.01
                time.sleep(max(0.0, next_t - time.monotonic()))
            bus.stop_heartbeat()
            # steady state of J dω/dt = K (ω* − ω) − c ω, within what TCG timing allows
            np.testing.assert_allclose(measured, target * GAIN / (GAIN + DAMPING), rtol=0.05)
            assert all(states[i] is DriveState.ACTIVE for i in range(8))
            # silence: within 100 ms (+ a status period + slack) the drives report TIMEOUT
            time.sleep(0.5)
            timed_out: dict[int, DriveStatus] = {}
            for m in bus.receive(timeout_s=1.0, min_frames=8):
                s = codec.decode(m, 100.0)
                if isinstance(s, DriveStatus):
                    timed_out[s.wheel_index] = s
            assert {i: s.state for i, s in timed_out.items()} == \
                {i: DriveState.TIMEOUT for i in range(8)}
            assert all(s.torque_nm == 0.0 for s in timed_out.values())
            st = bus.status()
            assert st.state is BusState.ACTIVE and st.foreign_tx_frames == 0
            assert codec.rx_rejected == 0
        out, err = drives.communicate(timeout=60)
    finally:
        if drives.poll() is None:
            drives.kill()
            drives.wait(timeout=10)
    assert drives.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["rejected"] == 0 and summary["e2e_rejected"] == 0
    assert summary["accepted"] >= 3 * cycles * 0.95  # three command frames per cycle
    assert summary["timeouts"] == 8 and summary["states"] == ["TIMEOUT"] * 8
    assert summary["bus_state"] == "active" and summary["status_send_failures"] == 0
