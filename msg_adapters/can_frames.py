"""The decoded driveline frames and their enums (shared by the codec, the drive simulator
and the ROS link; :mod:`msg_adapters.can_codec` re-exports them)."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from .e2e import E2EStatus


class DriveState(enum.IntEnum):
    OFF = 0
    READY = 1
    ACTIVE = 2
    FAULT = 3
    #: no valid command for the timeout: the drive applies zero torque
    TIMEOUT = 4


class DriveFault(enum.IntFlag):
    NONE = 0
    OVERTEMP = 1
    OVERCURRENT = 2
    ENCODER = 4
    CMD_TIMEOUT = 8
    CMD_CRC = 16
    CMD_COUNTER = 32
    UNDERVOLTAGE = 64
    INTERNAL = 128


class SuiteState(enum.IntEnum):
    INIT = 0
    RUN = 1
    DEGRADED = 2
    SAFE_STOP = 3
    SHUTDOWN = 4


@dataclass(frozen=True)
class CommandFrame:
    """One accepted torque-command frame: torques for the wheels it carries, N·m."""

    t_s: float
    message_name: str
    wheel_index: tuple[int, ...]
    torque_nm: tuple[float, ...]
    enable: bool
    e2e: E2EStatus


@dataclass(frozen=True)
class DriveStatus:
    """One accepted status frame of the drive of wheel ``wheel_index``."""

    t_s: float
    wheel_index: int
    speed_radps: float
    torque_nm: float
    temperature_c: float
    state: DriveState
    faults: DriveFault
    e2e: E2EStatus


@dataclass(frozen=True)
class Heartbeat:
    t_s: float
    state: SuiteState
    n_wheels: int
    tx_errors: int
    e2e: E2EStatus


Decoded = CommandFrame | DriveStatus | Heartbeat


def drive_status(t_s: float, wheel_index: int, speed_radps: float, torque_nm: float,
                 temperature_c: float, state: DriveState, faults: DriveFault, e2e: E2EStatus
                 ) -> DriveStatus:
    """A DriveStatus without the frozen ``__init__`` (one ``object.__setattr__`` per field,
    2.5 µs, a third of the per-frame status path): the same fields, still immutable."""
    o = object.__new__(DriveStatus)
    o.__dict__.update(t_s=t_s, wheel_index=wheel_index, speed_radps=speed_radps,
                      torque_nm=torque_nm, temperature_c=temperature_c, state=state,
                      faults=faults, e2e=e2e)
    return o


# enum construction by value costs µs (IntFlag composites most): look the members up instead
STATE_BY_RAW: dict[int, DriveState] = {int(m): m for m in DriveState}
FAULT_BY_RAW: tuple[DriveFault, ...] = tuple(DriveFault(i) for i in range(256))
