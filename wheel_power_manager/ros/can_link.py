"""The CAN side of the suite, without ROS: a python-can bus, the driveline codec, a
receive thread, and the assembly of per-drive status frames into wheel samples.

Received frames are queued by the receive thread and handled on the caller's thread
(``drain``), so the pipeline only ever runs on the executor thread.  ``send_zero`` works
whatever state ROS is in: it is the last thing that goes out on shutdown.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np

from msg_adapters.can_codec import DriveFault, DrivelineCodec, DriveState, DriveStatus, SuiteState
from msg_adapters.ros_inputs import WheelReading

from ..core.vehicle import FloatArray
from ..errors import CanError
from ..io.can_bus import CanBus, CanBusConfig, CanBusStatus
from .params import CanParams


@dataclass
class DriveReport:
    """The newest status of one drive."""

    t_s: float = -np.inf
    state: DriveState = DriveState.OFF
    faults: DriveFault = DriveFault.NONE
    temperature_c: float = float("nan")


class WheelAssembler:
    """Per-drive status frames → one WheelReading per cycle: emitted when every wheel has
    reported since the last emission, or, when some drive fell silent, once the oldest
    pending report is ``max_wait_s`` old (the silent wheels are NaN, so the estimator marks
    them invalid instead of the loop freezing)."""

    def __init__(self, n_wheels: int, max_wait_s: float) -> None:
        self.n = n_wheels
        self.max_wait_s = max_wait_s
        self.speed = np.full(n_wheels, np.nan)
        self.torque = np.full(n_wheels, np.nan)
        self.fresh = np.zeros(n_wheels, dtype=bool)
        self.first_t_s = np.inf
        self.drives = [DriveReport() for _ in range(n_wheels)]

    def add(self, st: DriveStatus, t_s: float) -> WheelReading | None:
        i = st.wheel_index
        if self.fresh[i]:
            # A second frame from a drive before the set is complete: emit what we have.
            out = self.emit()
            self.add(st, t_s)
            return out
        self.speed[i] = st.speed_radps
        self.torque[i] = st.torque_nm
        self.fresh[i] = True
        self.first_t_s = min(self.first_t_s, t_s)
        self.drives[i] = DriveReport(t_s, st.state, st.faults, st.temperature_c)
        return self.emit() if bool(np.all(self.fresh)) else None

    def poll(self, t_s: float) -> WheelReading | None:
        if np.any(self.fresh) and t_s - self.first_t_s >= self.max_wait_s:
            return self.emit()
        return None

    def emit(self) -> WheelReading:
        speed = np.where(self.fresh, self.speed, np.nan)
        torque = np.where(self.fresh, self.torque, np.nan)
        self.fresh[:] = False
        self.first_t_s = np.inf
        return WheelReading(stamp_s=None, speed_radps=speed, torque_nm=torque)


class CanLink:
    """Bus (:class:`~wheel_power_manager.io.can_bus.CanBus`) + codec + a receive thread
    for one driveline."""

    def __init__(self, params: CanParams, wheel_names: tuple[str, ...], *,
                 max_wait_s: float, wake: Callable[[], None] | None = None) -> None:
        self.params = params
        self.codec = DrivelineCodec.from_yaml(params.map_path, wheel_names, fd=params.fd,
                                              dbc_override=params.dbc_path)
        self.assembler = WheelAssembler(len(wheel_names), max_wait_s)
        config = CanBusConfig(interface=params.interface, channel=params.channel,
                              fd=params.fd,
                              bitrate=None if params.interface == "socketcan"
                              else params.bitrate)
        self.bus = CanBus(config, tx_ids=(*self.codec.command_ids, self.codec.heartbeat_id))
        self.tx_failures = 0
        self.last_error = ""
        self._rx: collections.deque[can.Message] = collections.deque(maxlen=4096)
        self._wake = wake
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._rx_loop, name="wpm-can-rx", daemon=True)
        self._thread.start()

    # -- transmit ----------------------------------------------------------------------------
    def send_torque(self, torque_nm: FloatArray, enable: bool = True) -> None:
        """Encode (strict: CanError on a bad value) and send one cycle's command frames."""
        self._send(self.codec.encode_command(torque_nm, enable=enable))

    def send_zero(self) -> None:
        """Zero torque, enable cleared; never raises (it is the shutdown path)."""
        try:
            self._send(self.codec.zero_command())
        except CanError as exc:
            self.last_error = str(exc)

    def send_heartbeat(self, state: SuiteState) -> None:
        self._send((self.codec.encode_heartbeat(state, min(self.tx_failures, 255)),))

    def _send(self, frames: tuple[can.Message, ...]) -> None:
        report = self.bus.send(frames)
        if not report.ok:
            self.tx_failures += report.failed
            self.last_error = "; ".join(report.errors) or "send failed"

    # -- receive -----------------------------------------------------------------------------
    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msgs = self.bus.receive(timeout_s=0.05)
            except CanError as exc:
                self.last_error = f"receive failed: {exc}"
                self._stop.wait(0.05)
                continue
            if msgs:
                self._rx.extend(msgs)
                if self._wake is not None:
                    self._wake()

    def drain(self, t_s: float) -> list[WheelReading]:
        """Decode the queued frames (on the caller's thread) → complete wheel samples."""
        out: list[WheelReading] = []
        while self._rx:
            decoded = self.codec.decode(self._rx.popleft(), t_s)
            if isinstance(decoded, DriveStatus):
                reading = self.assembler.add(decoded, t_s)
                if reading is not None:
                    out.append(reading)
        late = self.assembler.poll(t_s)
        if late is not None:
            out.append(late)
        return out

    def status(self) -> CanBusStatus:
        return self.bus.status()

    # -- shutdown ----------------------------------------------------------------------------
    def close(self) -> None:
        """Zero torque, stop the receive thread, shut the bus down (idempotent)."""
        if not self.bus.is_open:
            return
        self.send_zero()
        self._stop.set()
        self._thread.join(timeout=1.0)
        self.bus.shutdown()
