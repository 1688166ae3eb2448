"""A fake set of wheel-drive ECUs speaking the driveline DBC (for the demo and the tests).

It accepts torque-command frames only when CRC and alive counter check out
(:class:`msg_adapters.can_codec.DrivelineCodec`), applies the commanded torque to each wheel
(clamped to the drive's own limit), falls back to zero torque for a wheel whose last valid
command is older than ``command_timeout_s`` (100 ms) or whose command has the enable bit
cleared, and sends one status frame per drive: the wheel speed and measured torque supplied
by whoever runs it (:meth:`DriveSimulator.set_wheel_state`), the state and fault bits.

Two ways to run it: from a caller-supplied clock (:meth:`DriveSimulator.step` with ``t_s``,
deterministic, for the closed-loop simulator and tests), or in its own thread on the
monotonic clock (:meth:`DriveSimulator.start`, for the real-time demo and the vcan suite).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import can
import numpy as np
import numpy.typing as npt

from msg_adapters.can_codec import CommandFrame, DriveFault, DrivelineCodec, DriveState
from msg_adapters.e2e import E2EStatus

from ..errors import CanError, ConfigError
from .can_bus import CanBus

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class DriveSimSettings:
    #: no valid command for longer than this → zero torque, state TIMEOUT, s
    command_timeout_s: float = 0.1
    status_period_s: float = 0.01
    #: the drive's own torque limit, N·m (a command beyond it is clamped, not rejected)
    max_torque_nm: float = math.inf
    temperature_c: float = 40.0
    #: loop period of the own-thread mode, s
    thread_period_s: float = 0.001

    def __post_init__(self) -> None:
        for name in ("command_timeout_s", "status_period_s", "thread_period_s"):
            if not getattr(self, name) > 0.0:
                raise ConfigError("<DriveSimSettings>", name, "must be > 0")
        if not self.max_torque_nm > 0.0:
            raise ConfigError("<DriveSimSettings>", "max_torque_nm", "must be > 0")


@dataclass
class DriveSimStats:
    accepted: int = 0
    rejected: int = 0
    #: wheel transitions into TIMEOUT (valid commands stopped arriving)
    timeouts: int = 0
    status_frames_sent: int = 0
    status_send_failures: int = 0


class DriveSimulator:
    """All drives of one vehicle. ``bus`` may be None when the caller moves frames itself
    (:meth:`handle_frame` in, :meth:`status_frames` out)."""

    def __init__(self, codec: DrivelineCodec, bus: CanBus | None = None,
                 settings: DriveSimSettings | None = None) -> None:
        self.codec = codec
        self.bus = bus
        self.settings = settings or DriveSimSettings()
        n = codec.n_wheels
        self.stats = DriveSimStats()
        self._lock = threading.RLock()
        self._cmd_nm = np.zeros(n)
        self._enable = np.zeros(n, dtype=bool)
        self._last_ok_t = np.full(n, -math.inf)
        self._timed_out = np.ones(n, dtype=bool)
        self._speed = np.zeros(n)
        self._measured: FloatArray | None = None
        self._faults = [DriveFault.NONE] * n
        self._next_status_t = -math.inf
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._t0 = 0.0

    @property
    def n_wheels(self) -> int:
        return self.codec.n_wheels

    # ------------------------------------------------------------------ inputs
    def handle_frame(self, msg: can.Message, t_s: float) -> bool:
        """Feed one received frame; True when it was an accepted torque command."""
        with self._lock:
            out = self.codec.decode(msg, t_s)
            if isinstance(out, CommandFrame):
                self.stats.accepted += 1
                for i, tq in zip(out.wheel_index, out.torque_nm, strict=True):
                    self._cmd_nm[i] = tq
                    self._enable[i] = out.enable
                    self._last_ok_t[i] = t_s
                    self._faults[i] &= ~(DriveFault.CMD_CRC | DriveFault.CMD_COUNTER)
                return True
            rej = self.codec.last_rejected
            if out is None and rej is not None and self.codec.command_wheels(rej[0]):
                self.codec.last_rejected = None
                self.stats.rejected += 1
                bit = DriveFault.CMD_CRC if rej[1] in (E2EStatus.BAD_CRC, E2EStatus.BAD_LENGTH) \
                    else DriveFault.CMD_COUNTER
                for i in self.codec.command_wheels(rej[0]):
                    self._faults[i] |= bit
            return False

    def set_wheel_state(self, speed_radps: npt.ArrayLike,
                        torque_nm: npt.ArrayLike | None = None) -> None:
        """What the drives measure: wheel speed (rad/s) and, optionally, torque (N·m;
        default: the torque the drive applies)."""
        s = np.asarray(speed_radps, dtype=np.float64)
        if s.shape != (self.n_wheels,):
            raise CanError(f"wheel speed shape {s.shape}, expected ({self.n_wheels},)")
        t = None if torque_nm is None else np.asarray(torque_nm, dtype=np.float64)
        if t is not None and t.shape != (self.n_wheels,):
            raise CanError(f"wheel torque shape {t.shape}, expected ({self.n_wheels},)")
        with self._lock:
            self._speed = s.copy()
            self._measured = None if t is None else t.copy()

    def inject_fault(self, wheel_index: int, fault: DriveFault) -> None:
        """Latch a drive fault (FAULT state, zero torque) until :meth:`clear_faults`."""
        with self._lock:
            self._faults[wheel_index] |= fault

    def clear_faults(self) -> None:
        with self._lock:
            self._faults = [DriveFault.NONE] * self.n_wheels

    # ------------------------------------------------------------------ outputs
    def applied_torque_nm(self, t_s: float) -> FloatArray:
        """The torque each drive applies at ``t_s``, N·m (0 on timeout, disable or fault)."""
        with self._lock:
            self._update_timeouts(t_s)
            ok = ~self._timed_out & self._enable & ~self._hard_fault()
            lim = self.settings.max_torque_nm
            return np.where(ok, np.clip(self._cmd_nm, -lim, lim), 0.0)

    def last_command_t_s(self) -> float:
        """When the most recent valid command frame arrived (-inf before the first)."""
        with self._lock:
            return float(np.max(self._last_ok_t))

    def wheel_states(self, t_s: float) -> tuple[DriveState, ...]:
        with self._lock:
            self._update_timeouts(t_s)
            hard = self._hard_fault()
            return tuple(
                DriveState.FAULT if hard[i] else DriveState.TIMEOUT if self._timed_out[i]
                else DriveState.ACTIVE if self._enable[i] else DriveState.READY
                for i in range(self.n_wheels))

    def status_frames(self, t_s: float) -> tuple[can.Message, ...]:
        """One status frame per drive, as of ``t_s``."""
        with self._lock:
            applied = self.applied_torque_nm(t_s)
            states = self.wheel_states(t_s)
            measured = applied if self._measured is None else self._measured
            out = []
            for i in range(self.n_wheels):
                faults = self._faults[i]
                if self._timed_out[i]:
                    faults |= DriveFault.CMD_TIMEOUT
                out.append(self.codec.encode_status(
                    i, speed_radps=float(self._speed[i]), torque_nm=float(measured[i]),
                    temperature_c=self.settings.temperature_c, state=states[i],
                    faults=faults))
            return tuple(out)

    def _hard_fault(self) -> npt.NDArray[np.bool_]:
        soft = DriveFault.CMD_CRC | DriveFault.CMD_COUNTER | DriveFault.CMD_TIMEOUT
        return np.array([bool(f & ~soft) for f in self._faults])

    def _update_timeouts(self, t_s: float) -> None:
        timed_out = (t_s - self._last_ok_t) > self.settings.command_timeout_s
        self.stats.timeouts += int(np.count_nonzero(timed_out & ~self._timed_out))
        self._timed_out = timed_out

    # ------------------------------------------------------------------ running
    def step(self, t_s: float) -> None:
        """One tick on the caller's clock: take what the bus received, send status if due."""
        if self.bus is None:
            raise CanError("step() needs a bus; use handle_frame()/status_frames() without one")
        for msg in self.bus.receive():
            self.handle_frame(msg, t_s)
        self._update_and_send(t_s)

    def _update_and_send(self, t_s: float) -> None:
        with self._lock:
            self._update_timeouts(t_s)
            due = t_s >= self._next_status_t
            if due:
                period = self.settings.status_period_s
                self._next_status_t = max(self._next_status_t + period, t_s)
                frames = self.status_frames(t_s)
        if due and self.bus is not None:
            report = self.bus.send(frames)
            self.stats.status_frames_sent += report.sent
            self.stats.status_send_failures += report.failed

    def start(self) -> None:
        """Run in an own thread on the monotonic clock (t_s = seconds since start)."""
        if self.bus is None:
            raise CanError("the threaded drive simulator needs a bus")
        if self._thread is not None:
            return
        self._stop.clear()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True, name="wpm-drive-sim")
        self._thread.start()

    def now_s(self) -> float:
        """The own-thread clock (seconds since :meth:`start`)."""
        return time.monotonic() - self._t0

    def _run(self) -> None:
        assert self.bus is not None
        period = self.settings.thread_period_s
        while not self._stop.is_set():
            for msg in self.bus.receive(timeout_s=period):
                self.handle_frame(msg, self.now_s())
            self._update_and_send(self.now_s())

    def stop(self) -> None:
        """Stop the own thread (idempotent). The bus belongs to the caller."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def __enter__(self) -> DriveSimulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    """``python -m wheel_power_manager.io.drive_sim``: the drives (with a simple wheel plant,
    J dω/dt = T − c ω) on a real bus, for the vcan suite and manual tests. Prints a JSON
    summary (stats, final speeds, states) on exit."""
    import argparse
    import json

    from .can_bus import CanBusConfig

    p = argparse.ArgumentParser(prog="python -m wheel_power_manager.io.drive_sim")
    p.add_argument("--interface", default="socketcan")
    p.add_argument("--channel", default="vcan0")
    p.add_argument("--map", default=None, help="driveline map YAML (default: shipped)")
    p.add_argument("--wheels", type=int, default=8)
    p.add_argument("--fd", action="store_true")
    p.add_argument("--duration-s", type=float, default=10.0)
    p.add_argument("--inertia", type=float, default=2.0, help="kg m^2 per wheel")
    p.add_argument("--damping", type=float, default=0.1, help="N m s per wheel")
    p.add_argument("--until-silent-s", type=float, default=None,
                   help="exit this long after the last valid command (once one arrived)")
    a = p.parse_args(argv)
    codec = DrivelineCodec.from_yaml(a.map, None, fd=a.fd)
    codec = DrivelineCodec(codec.map, codec.wheel_names[: a.wheels], fd=a.fd)
    cfg = CanBusConfig(interface=a.interface, channel=a.channel, fd=a.fd)
    status_ids = codec.status_ids
    with CanBus(cfg, tx_ids=status_ids) as bus, DriveSimulator(codec, bus) as sim:
        omega = np.zeros(codec.n_wheels)
        sim.start()
        print(json.dumps({"ready": True}), flush=True)
        t_prev = sim.now_s()
        while (t := sim.now_s()) < a.duration_s:
            if a.until_silent_s is not None and sim.stats.accepted and \
                    t - sim.last_command_t_s() > a.until_silent_s:
                break
            dt = t - t_prev
            t_prev = t
            omega += dt * (sim.applied_torque_nm(t) - a.damping * omega) / a.inertia
            sim.set_wheel_state(omega)
            time.sleep(0.002)
        sim.stop()
        st = bus.status()
        print(json.dumps({
            "accepted": sim.stats.accepted, "rejected": sim.stats.rejected,
            "timeouts": sim.stats.timeouts, "status_sent": sim.stats.status_frames_sent,
            "status_send_failures": sim.stats.status_send_failures,
            "omega_radps": omega.tolist(),
            "states": [s.name for s in sim.wheel_states(sim.now_s())],
            "bus_state": st.state.value, "foreign_tx_frames": st.foreign_tx_frames,
            "e2e_rejected": codec.rx_rejected,
        }), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
