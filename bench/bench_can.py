"""Benchmark of the CAN path (issue 7 §6).

1. Cost per control cycle for 8 wheels on python-can ``virtual`` (two buses back to back,
   receive through the Notifier thread and queue, as on the vehicle):
   - suite side: encode + send the torque command (3 classic frames, or 1 CAN FD frame);
   - suite side: receive + decode the 8 drive status frames (E2E check included);
   - drive side: receive + decode the command frames;
   - one-way latency: ``send()`` returns → the frame is in the other bus's receive queue.
   p50 / p99 / max in µs. The codec's share (encode; decode with the E2E check) is printed
   under each row: the rest is ``CanBus.send``/``receive`` and python-can's virtual bus
   (a ``deepcopy`` of every frame and a queue hand-off to the Notifier thread).
2. Bus load in % with the default DBC at 100 Hz, 500 Hz and 1 kHz, classic CAN at 500 kbit/s
   and CAN FD at 500 kbit/s / 2 Mbit/s (BRS), from frame bit lengths with worst-case stuffing:

   classic, 11-bit ID, n data bytes:  bits = 47 + 8n + floor((34 + 8n − 1) / 4)
     (Davis, Burns, Bril, Lukkien 2007; 47 = SOF..EOF + 3-bit intermission, 34 = bits exposed
     to stuffing besides the data)
   CAN FD, 11-bit ID, n data bytes, BRS:
     nominal rate: 17 arbitration bits (SOF, ID, RRS, IDE, FDF, res, BRS) + floor(16/4) = 4
                   stuff bits, + 12 (ACK slot, ACK delimiter, 7 EOF, 3 intermission)
     data rate:    ESI + DLC + 8n + floor((5 + 8n − 1)/4) stuff bits + 4 stuff count
                   + CRC (17 bits for n ≤ 16, 21 above) + ceil((4 + CRC)/4) fixed stuff bits
                   + 1 CRC delimiter
   Load = Σ frames per second × frame time. The drives' status frames are classic 8-byte
   frames in both layouts (every drive is its own ECU: they cannot be packed together).

Run: ``.venv/bin/python bench/bench_can.py`` (``--quick`` for a short run). The figures
are noisy on a shared machine; the printout says which machine it ran on.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import numpy as np

from msg_adapters.can_codec import DrivelineCodec, default_map_path
from wheel_power_manager.io.can_bus import CanBus, CanBusConfig

RATES_HZ = (100, 500, 1000)
HEARTBEAT_HZ = 10


def classic_bits(n_bytes: int) -> int:
    return 47 + 8 * n_bytes + (34 + 8 * n_bytes - 1) // 4


def fd_frame_time_s(n_bytes: int, nominal_bps: float, data_bps: float) -> float:
    crc = 17 if n_bytes <= 16 else 21
    nominal = 17 + 16 // 4 + 12
    data = 5 + 8 * n_bytes + (5 + 8 * n_bytes - 1) // 4 + 4 + crc + math.ceil((4 + crc) / 4) + 1
    return nominal / nominal_bps + data / data_bps


def frame_time_s(n_bytes: int, is_fd: bool, nominal_bps: float, data_bps: float) -> float:
    if is_fd:
        return fd_frame_time_s(n_bytes, nominal_bps, data_bps)
    return classic_bits(n_bytes) / nominal_bps


def bus_load(fd: bool, nominal_bps: float = 500e3, data_bps: float = 2e6) -> None:
    codec = DrivelineCodec.from_yaml(default_map_path(), fd=fd)
    db = codec.map.db
    cmd = [db.get_message_by_frame_id(i) for i in codec.command_ids]
    status = [db.get_message_by_frame_id(i) for i in codec.status_ids]
    hb = db.get_message_by_frame_id(codec.heartbeat_id)
    t_cmd = sum(frame_time_s(m.length, m.is_fd, nominal_bps, data_bps) for m in cmd)
    t_status = sum(frame_time_s(m.length, m.is_fd, nominal_bps, data_bps) for m in status)
    t_hb = frame_time_s(hb.length, hb.is_fd, nominal_bps, data_bps) * HEARTBEAT_HZ
    name = "CAN FD 500k/2M" if fd else "classic 500k"
    layout = ("1 FD frame x 20 B" if fd else f"{len(cmd)} frames x 8 B")
    print(f"\n{name}: commands {layout} = {t_cmd * 1e6:.1f} us per cycle; "
          f"8 status frames = {t_status * 1e6:.1f} us; heartbeat {HEARTBEAT_HZ} Hz")
    print(f"  {'rate':>6}  {'commands only':>14}  {'+ status at rate':>17}  "
          f"{'+ status at 100 Hz':>19}")
    for hz in RATES_HZ:
        only = hz * t_cmd + t_hb
        all_at_rate = only + hz * t_status
        status_100 = only + 100 * t_status
        print(f"  {hz:>4} Hz  {_load(only):>14}  {_load(all_at_rate):>17}  "
              f"{_load(status_100):>19}")


def _load(x: float) -> str:
    return f"{100 * x:7.1f} %" + (" !" if x > 1.0 else "  ")


def _pct(xs: list[float]) -> str:
    a = np.asarray(xs) * 1e6
    return (f"p50 {np.percentile(a, 50):7.1f}  p99 {np.percentile(a, 99):7.1f}  "
            f"max {a.max():8.1f} us")


def _wait_queued(bus: CanBus, n: int, timeout_s: float = 2.0) -> None:
    deadline = time.perf_counter() + timeout_s
    while bus.rx_queued < n:
        if time.perf_counter() > deadline:
            raise RuntimeError("frames did not arrive")
        time.sleep(0)


def cycle_costs(n_cycles: int, fd: bool) -> None:
    suite = DrivelineCodec.from_yaml(default_map_path(), fd=fd)
    drive = DrivelineCodec.from_yaml(default_map_path(), fd=fd)
    cfg = CanBusConfig(interface="virtual", channel=f"bench-{os.getpid()}-{fd}", fd=fd)
    enc, dec_status, dec_cmd, latency = [], [], [], []
    # the codec's share alone (encode / decode of already received frames)
    enc_only, dec_status_only = [], []
    rng = np.random.default_rng(7)
    with CanBus(cfg, tx_ids=suite.command_ids) as sb, CanBus(cfg) as db:
        for k in range(n_cycles):
            t_s = 0.01 * k
            torque = rng.uniform(-5000.0, 5000.0, 8)
            t0 = time.perf_counter()
            msgs = suite.encode_command(torque)
            ta = time.perf_counter()
            report = sb.send(msgs)
            t1 = time.perf_counter()
            assert report.ok
            enc.append(t1 - t0)
            enc_only.append(ta - t0)
            _wait_queued(db, len(suite.command_ids))
            latency.append(time.perf_counter() - t1)
            t2 = time.perf_counter()
            got = [drive.decode(m, t_s) for m in db.receive()]
            dec_cmd.append(time.perf_counter() - t2)
            assert all(g is not None for g in got)
            db.send([drive.encode_status(i, speed_radps=10.0, torque_nm=float(torque[i]))
                     for i in range(8)])
            _wait_queued(sb, 8)
            t3 = time.perf_counter()
            frames = sb.receive()
            tb = time.perf_counter()
            st = [suite.decode(m, t_s) for m in frames]
            t4 = time.perf_counter()
            dec_status.append(t4 - t3)
            dec_status_only.append(t4 - tb)
            assert len(st) == 8 and all(s is not None for s in st)
    kind = "CAN FD (1 frame)" if fd else "classic (3 frames)"
    print(f"\n8 wheels, {kind}, {n_cycles} cycles on python-can virtual:")
    print(f"  suite  encode+send command      {_pct(enc)}")
    print(f"    of which encode (codec)       {_pct(enc_only)}")
    print(f"  suite  receive+decode 8 status  {_pct(dec_status)}")
    print(f"    of which decode (codec, E2E)  {_pct(dec_status_only)}")
    print(f"  drive  receive+decode command   {_pct(dec_cmd)}")
    print(f"  one-way latency send->queued    {_pct(latency)}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cycles", type=int, default=5000)
    p.add_argument("--quick", action="store_true", help="500 cycles")
    a = p.parse_args()
    n = 500 if a.quick else a.cycles
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
          f"load {os.getloadavg()[0]:.1f} (shared: figures are noisy)")
    for fd in (False, True):
        cycle_costs(n, fd)
    print("\nbus load (worst-case bit stuffing; '!' = over 100 %, does not fit):")
    bus_load(False)
    bus_load(True)


if __name__ == "__main__":
    main()
