"""The explicit configuration of a :class:`~wheel_power_manager.io.can_bus.CanBus`, and how
a python-can interface is opened from it without python-can's implicit configuration."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from ..errors import CanError, ConfigError


@dataclass(frozen=True)
class CanBusConfig:
    """Everything the bus needs, nothing read from files or the environment."""

    interface: str = "socketcan"
    channel: str = "can0"
    fd: bool = False
    #: passed to the interface when set (socketcan takes the bitrate from `ip link`)
    bitrate: int | None = None
    #: further interface keyword arguments, e.g. (("preserve_timestamps", True),)
    options: tuple[tuple[str, Any], ...] = ()
    #: per-frame send timeout handed to python-can, s
    send_timeout_s: float = 0.001
    #: total time one :meth:`CanBus.send` may spend retrying a full queue, s
    tx_budget_s: float = 0.002
    tx_retry_delay_s: float = 0.0002
    rx_queue_size: int = 4096
    notifier_timeout_s: float = 0.05
    reopen_backoff_s: float = 0.1
    reopen_backoff_max_s: float = 2.0
    supervisor_period_s: float = 0.02

    def __post_init__(self) -> None:
        if self.interface not in can.interfaces.BACKENDS:
            raise ConfigError("<CanBusConfig>", "interface",
                              f"unknown python-can interface {self.interface!r}")
        for name in ("send_timeout_s", "tx_budget_s", "tx_retry_delay_s", "notifier_timeout_s",
                     "reopen_backoff_s", "reopen_backoff_max_s", "supervisor_period_s"):
            if not getattr(self, name) >= 0.0:
                raise ConfigError("<CanBusConfig>", name, "must be >= 0")
        if self.rx_queue_size < 1:
            raise ConfigError("<CanBusConfig>", "rx_queue_size", "must be >= 1")


BusFactory = Callable[[CanBusConfig], can.BusABC]


def open_python_can_bus(config: CanBusConfig) -> can.BusABC:
    """Instantiate the python-can interface class directly (no implicit configuration)."""
    module_name, class_name = can.interfaces.BACKENDS[config.interface]
    cls = getattr(importlib.import_module(module_name), class_name)
    kwargs: dict[str, Any] = dict(config.options)
    kwargs["receive_own_messages"] = False
    if config.fd:
        kwargs["fd"] = True
    if config.bitrate is not None:
        kwargs["bitrate"] = config.bitrate
    if config.interface == "socketcan":
        kwargs.setdefault("ignore_rx_error_frames", False)  # error frames on: bus-off etc.
    if config.interface == "virtual" and config.fd:
        kwargs.pop("fd")
        kwargs.setdefault("protocol", can.CanProtocol.CAN_FD)
    try:
        bus: can.BusABC = cls(channel=config.channel, **kwargs)
    except (can.CanError, OSError, ValueError) as exc:
        raise CanError(f"cannot open {config.interface}:{config.channel}: {exc}") from exc
    return bus
