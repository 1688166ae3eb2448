"""Command/status codec for the driveline DBC (default: ``config/can/wpm_driveline.dbc``).

Both ends use it: the suite encodes torque commands and the heartbeat and decodes drive
status; a drive ECU (or :mod:`wheel_power_manager.io.drive_sim`) does the reverse. Which
frame and signal belongs to which wheel comes from the ``codec:`` section of the map YAML
(``config/can/wpm_driveline_map.yaml``), never from code.

Encoding is strict: a non-finite torque or one outside the DBC signal's range raises
:class:`CanError` (never a silent wrap or clamp). Decoding checks E2E (CRC + alive counter,
:mod:`msg_adapters.e2e`) first; a rejected frame yields ``None`` and is counted per message
in :meth:`DrivelineCodec.rx_counters`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np
import numpy.typing as npt

from wheel_power_manager.errors import CanError, ConfigError

from .can_frames import (
    FAULT_BY_RAW,
    STATE_BY_RAW,
    CommandFrame,
    Decoded,
    DriveFault,
    DriveState,
    DriveStatus,
    Heartbeat,
    SuiteState,
    drive_status,
)
from .can_layout import MessageLayout, build_layout
from .can_map import CanMap, load_can_map
from .e2e import ACCEPTED, E2ECounters, E2EReceiver, E2ESender, E2EStatus

__all__ = ["CommandFrame", "Decoded", "DriveFault", "DriveState", "DriveStatus",
           "DrivelineCodec", "Heartbeat", "SuiteState", "default_map_path"]

FloatArray = npt.NDArray[np.float64]
_TORQUE_UNITS = {"Nm", "N*m", "N.m", "N m"}


@dataclass(frozen=True)
class _CmdSpec:
    message: Any
    #: (signal name, codec wheel index or None for a map wheel this vehicle lacks)
    slots: tuple[tuple[str, int | None], ...]


@dataclass(frozen=True)
class _StatusSpec:
    message: Any
    wheel_index: int


def default_map_path() -> Path:
    """``config/can/wpm_driveline_map.yaml`` of this checkout or installation."""
    from wheel_power_manager.config import config_dir

    return config_dir() / "can" / "wpm_driveline_map.yaml"


class DrivelineCodec:
    """Encode/decode the driveline frames for the wheels ``wheel_names`` (vehicle order).

    ``wheel_names`` must be a subset of the map's wheels (default: all of them); command
    slots of map wheels the vehicle lacks are sent as 0 N·m. ``fd=True`` uses the map's
    ``commands.fd`` frames (CAN FD) instead of ``commands.classic``.
    """

    def __init__(
        self, can_map: CanMap, wheel_names: Sequence[str] | None = None, *, fd: bool = False
    ) -> None:
        self.map = can_map
        self.fd = fd
        self.wheel_names: tuple[str, ...] = tuple(wheel_names or can_map.wheel_names)
        src = can_map.source
        missing = [w for w in self.wheel_names if w not in can_map.wheel_names]
        if missing or not self.wheel_names:
            raise ConfigError(src, "wheel_names", f"wheels not in the CAN map: {missing}")
        cfg = can_map.codec_config
        if not cfg:
            raise ConfigError(src, "codec", "the map has no codec section")
        e2e = _section(cfg, "e2e", src)
        self._crc_sig = str(e2e.get("crc_signal", "CRC"))
        self._ctr_sig = str(e2e.get("counter_signal", "ALIVE_COUNTER"))
        self._max_delta = int(e2e.get("max_delta_counter", 3))
        self._timeout_s = float(e2e.get("timeout_s", 0.1))
        cmds = _section(cfg, "commands", src)
        self._enable_sig = str(cmds["enable_signal"]) if cmds.get("enable_signal") else None
        self._cmd_specs = {variant: self._cmd_frames(cmds, variant) for variant in ("classic", "fd")
                           if cmds.get(variant)}
        if ("fd" if fd else "classic") not in self._cmd_specs:
            raise ConfigError(src, "codec.commands", f"no {'fd' if fd else 'classic'} frames")
        covered = {i for s in self._tx_cmd_specs for _, i in s.slots if i is not None}
        if covered != set(range(self.n_wheels)):
            raise ConfigError(src, "codec.commands", "not every wheel has a command slot")
        status = _section(cfg, "status", src)
        self._status_sig = {str(k): str(v) for k, v in _section(status, "signals", src).items()}
        need = {"speed", "torque", "temperature", "state", "faults"} - set(self._status_sig)
        if need:
            raise ConfigError(src, "codec.status.signals", f"missing {sorted(need)}")
        self._status_specs: list[_StatusSpec] = []
        for k, fr in enumerate(status.get("frames") or []):
            w = fr.get("wheel")
            if w in self.wheel_names:
                m = self._message(fr.get("message"), f"codec.status.frames[{k}]")
                self._status_specs.append(_StatusSpec(m, self.wheel_names.index(w)))
        hb = _section(cfg, "heartbeat", src)
        self._hb_msg = self._message(hb.get("message"), "codec.heartbeat")
        self._hb_sig = {k: str(v) for k, v in hb.items() if k != "message"}
        need = {"state", "n_wheels", "tx_errors"} - set(self._hb_sig)
        if need:
            raise ConfigError(src, "codec.heartbeat", f"missing {sorted(need)}")
        self._by_id: dict[int, _CmdSpec | _StatusSpec | Any] = {}
        for specs in self._cmd_specs.values():
            for c in specs:
                self._by_id[c.message.frame_id] = c
        for st in self._status_specs:
            self._by_id[st.message.frame_id] = st
        self._by_id[self._hb_msg.frame_id] = self._hb_msg
        #: (frame ID, E2E status) of the last rejected frame, for fault attribution
        self.last_rejected: tuple[int, E2EStatus] | None = None
        self._senders = {fid: E2ESender(fid) for fid in self._by_id}
        self._fd_ids = frozenset(fid for fid in self._by_id if self._dbc_message(fid).is_fd)
        # signals no binding fills (spare slots, reserved bits) go out as raw 0
        self._defaults = {fid: {sg.name: _saturate(float(sg.offset), sg)
                                for sg in self._dbc_message(fid).signals}
                          for fid in self._by_id}
        # integer-arithmetic codecs where they reproduce cantools exactly, else cantools
        self._layouts: dict[int, MessageLayout | None] = {
            fid: build_layout(self._dbc_message(fid)) for fid in self._by_id}
        names = [self._status_sig[k] for k in ("speed", "torque", "temperature", "state",
                                                "faults")]
        self._status_readers = {st.message.frame_id: _reader(st.message, self._layouts[
            st.message.frame_id], names) for st in self._status_specs}
        # command frames: (wheel indices, reader of their torques [+ the enable bit last])
        self._cmd_readers = {
            c.message.frame_id: (tuple(i for _, i in c.slots if i is not None), _reader(
                c.message, self._layouts[c.message.frame_id],
                [sg for sg, i in c.slots if i is not None] + ([self._enable_sig]
                                                             if self._enable_sig else [])))
            for specs in self._cmd_specs.values() for c in specs}
        self._receivers = {
            fid: E2EReceiver(fid, self._length(fid), max_delta_counter=self._max_delta,
                             timeout_s=self._timeout_s)
            for fid in self._by_id
        }

    @classmethod
    def from_yaml(
        cls,
        path: str | Path | None = None,
        wheel_names: Sequence[str] | None = None,
        *,
        fd: bool = False,
        dbc_override: str | Path | None = None,
    ) -> DrivelineCodec:
        cm = load_can_map(path or default_map_path(), dbc_override=dbc_override)
        return cls(cm, wheel_names, fd=fd)

    # ------------------------------------------------------------------ config helpers
    def _message(self, name: Any, key: str) -> Any:
        try:
            m = self.map.db.get_message_by_name(str(name))
        except KeyError:
            raise ConfigError(self.map.source, key, f"no message {name!r} in DBC") from None
        sigs = {s.name: s for s in m.signals}
        crc, ctr = sigs.get(self._crc_sig), sigs.get(self._ctr_sig)
        # the E2E layout is fixed (byte 0 CRC, low nibble of byte 1 counter): check the DBC
        if (crc is None or crc.start != 0 or crc.length != 8 or crc.byte_order != "little_endian"
                or ctr is None or ctr.start != 8 or ctr.length != 4
                or ctr.byte_order != "little_endian"):
            raise ConfigError(self.map.source, key,
                              f"{m.name}: needs {self._crc_sig} at bits 0..7 and "
                              f"{self._ctr_sig} at bits 8..11 (Intel) for E2E")
        return m

    def _cmd_frames(self, cmds: Mapping[str, Any], variant: str) -> tuple[_CmdSpec, ...]:
        out = []
        for k, fr in enumerate(cmds.get(variant) or []):
            key = f"codec.commands.{variant}[{k}]"
            m = self._message(fr.get("message"), key)
            sigs = {s.name: s for s in m.signals}
            slots = []
            for sig, wheel in dict(fr.get("wheels") or {}).items():
                if sig not in sigs:
                    raise ConfigError(self.map.source, key, f"no signal {sig!r} in {m.name}")
                if sigs[sig].unit not in _TORQUE_UNITS:
                    raise ConfigError(self.map.source, key, f"{sig}: unit must be N*m")
                if wheel not in self.map.wheel_names:
                    raise ConfigError(self.map.source, key, f"unknown wheel {wheel!r}")
                idx = self.wheel_names.index(wheel) if wheel in self.wheel_names else None
                slots.append((str(sig), idx))
            out.append(_CmdSpec(m, tuple(slots)))
        return tuple(out)

    def _dbc_message(self, fid: int) -> Any:
        spec = self._by_id[fid]
        return spec.message if isinstance(spec, _CmdSpec | _StatusSpec) else spec

    def _length(self, fid: int) -> int:
        return int(self._dbc_message(fid).length)

    # ------------------------------------------------------------------ ids
    @property
    def n_wheels(self) -> int:
        return len(self.wheel_names)

    @property
    def _tx_cmd_specs(self) -> tuple[_CmdSpec, ...]:
        return self._cmd_specs["fd" if self.fd else "classic"]

    @property
    def command_ids(self) -> tuple[int, ...]:
        """IDs of the command frames this codec sends (one variant)."""
        return tuple(c.message.frame_id for c in self._tx_cmd_specs)

    @property
    def status_ids(self) -> tuple[int, ...]:
        return tuple(s.message.frame_id for s in self._status_specs)

    def command_wheels(self, frame_id: int) -> tuple[int, ...]:
        """Codec wheel indices a command frame ID carries (empty for other IDs)."""
        spec = self._by_id.get(frame_id)
        if not isinstance(spec, _CmdSpec):
            return ()
        return tuple(i for _, i in spec.slots if i is not None)

    @property
    def heartbeat_id(self) -> int:
        return int(self._hb_msg.frame_id)

    # ------------------------------------------------------------------ encoding
    def encode_command(self, torque_nm: npt.ArrayLike, *, enable: bool = True
                       ) -> tuple[can.Message, ...]:
        """The command frames for one cycle (torques in N·m, codec wheel order).

        Raises CanError for a wrong length, a non-finite torque or one outside the DBC range.
        """
        t = np.asarray(torque_nm, dtype=np.float64)
        if t.shape != (self.n_wheels,):
            raise CanError(f"torque command has shape {t.shape}, expected ({self.n_wheels},)")
        tl: list[float] = t.tolist()  # Python floats: per-element numpy costs µs per frame
        if not all(map(math.isfinite, tl)):
            raise CanError(f"non-finite torque command {tl}")
        en = 1 if enable else 0
        raws = []
        for spec in self._cmd_specs["fd" if self.fd else "classic"]:
            values = {sig: 0.0 if idx is None else tl[idx] for sig, idx in spec.slots}
            if self._enable_sig:
                values[self._enable_sig] = en
            raws.append((spec.message, self._encode_raw(spec.message, values)))
        # all frames encoded before any counter advances: a failed cycle leaves no gap
        return tuple(self._protect(m, raw) for m, raw in raws)

    def zero_command(self) -> tuple[can.Message, ...]:
        """Zero torque with the enable bit cleared (shutdown and safe-state paths)."""
        return self.encode_command(np.zeros(self.n_wheels), enable=False)

    def encode_status(
        self,
        wheel_index: int,
        *,
        speed_radps: float,
        torque_nm: float,
        temperature_c: float = 40.0,
        state: DriveState = DriveState.ACTIVE,
        faults: DriveFault = DriveFault.NONE,
    ) -> can.Message:
        """A drive status frame. Measurements beyond the signal range saturate (a sensor
        report, not a command); non-finite values raise CanError."""
        spec = next((s for s in self._status_specs if s.wheel_index == wheel_index), None)
        if spec is None:
            raise CanError(f"no status frame for wheel index {wheel_index}")
        sig = self._status_sig
        values: dict[str, float] = {self._crc_sig: 0, self._ctr_sig: 0,
                                    sig["state"]: int(state), sig["faults"]: int(faults)}
        for key, v in (("speed", speed_radps), ("torque", torque_nm),
                       ("temperature", temperature_c)):
            if not math.isfinite(v):
                raise CanError(f"non-finite {key} {v} for wheel {wheel_index}")
            s = spec.message.get_signal_by_name(sig[key])
            values[sig[key]] = _saturate(v, s)
        return self._encode(spec.message, values)

    def encode_heartbeat(self, state: SuiteState, tx_errors: int = 0) -> can.Message:
        s = self._hb_sig
        values: dict[str, float] = {self._crc_sig: 0, self._ctr_sig: 0, s["state"]: int(state),
                  s["n_wheels"]: self.n_wheels, s["tx_errors"]: min(max(tx_errors, 0), 255)}
        return self._encode(self._hb_msg, values)

    def _encode(self, m: Any, values: dict[str, float]) -> can.Message:
        return self._protect(m, self._encode_raw(m, values))

    def _encode_raw(self, m: Any, values: dict[str, float]) -> bytes:
        fid = m.frame_id
        lay = self._layouts[fid]
        try:
            if lay is not None and lay.can_encode:
                return lay.encode(self._defaults[fid] | values)
            return bytes(m.encode(self._defaults[fid] | dict(values), scaling=True,
                                  padding=False, strict=True))
        except Exception as exc:  # EncodeError (range), ValueError (NaN), OverflowError (inf)
            raise CanError(f"{m.name}: {exc}") from exc

    def _protect(self, m: Any, raw: bytes) -> can.Message:
        fid = m.frame_id
        fd = fid in self._fd_ids
        return can.Message(arbitration_id=fid, data=self._senders[fid].protect(raw),
                           is_extended_id=False, is_fd=fd, bitrate_switch=fd)

    # ------------------------------------------------------------------ decoding
    def decode(self, msg: can.Message, t_s: float) -> Decoded | None:
        """Check E2E and decode; None for foreign IDs and rejected frames (counted)."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return None
        fid = int(msg.arbitration_id)
        spec = self._by_id.get(fid)
        if spec is None:
            return None
        data = bytes(msg.data or b"")
        status = self._receivers[fid].check(data, t_s)
        if status not in ACCEPTED:
            self.last_rejected = (fid, status)
            return None
        if isinstance(spec, _StatusSpec):  # the per-cycle path: 8 frames, no dict
            sp, tq, temp, st, flt = self._status_readers[fid](data)
            return drive_status(t_s, spec.wheel_index, float(sp), float(tq), float(temp),
                                 STATE_BY_RAW.get(int(st), DriveState.FAULT),
                                 FAULT_BY_RAW[int(flt) & 0xFF], status)
        if isinstance(spec, _CmdSpec):
            idx, read = self._cmd_readers[fid]
            tq = read(data)
            en = bool(tq.pop()) if self._enable_sig else True
            return CommandFrame(t_s, spec.message.name, idx, tuple(map(float, tq)), en, status)
        lay = self._layouts[fid]
        v = (lay.decode(data) if lay is not None
             else self._dbc_message(fid).decode(data, decode_choices=False, scaling=True))
        s = self._hb_sig
        st = int(v[s["state"]])
        return Heartbeat(t_s, SuiteState(st) if st in SuiteState._value2member_map_
                         else SuiteState.DEGRADED, int(v[s["n_wheels"]]),
                         int(v[s["tx_errors"]]), status)

    def rx_counters(self) -> dict[str, E2ECounters]:
        """E2E outcome counters per received message name."""
        return {str(self._dbc_message(fid).name): rx.counters
                for fid, rx in self._receivers.items()}

    @property
    def rx_rejected(self) -> int:
        return sum(c.rejected for c in self.rx_counters().values())

    def reset_rx(self) -> None:
        """Forget counter references (after a bus reopen: the peer may have restarted)."""
        for rx in self._receivers.values():
            rx.reset()


def _section(cfg: Mapping[str, Any], key: str, src: str) -> Mapping[str, Any]:
    v = cfg.get(key)
    if not isinstance(v, Mapping):
        raise ConfigError(src, f"codec.{key}", "expected a mapping")
    return v


def _saturate(v: float, signal: Any) -> float:
    lo = signal.minimum if signal.minimum is not None else -math.inf
    hi = signal.maximum if signal.maximum is not None else math.inf
    return float(min(max(v, lo), hi))


def _reader(m: Any, lay: MessageLayout | None, names: list[str]
            ) -> Callable[[bytes], list[Any]]:
    if lay is not None:
        return lay.reader(names)

    def read(data: bytes) -> list[Any]:
        v = m.decode(data, decode_choices=False, scaling=True)
        return [v[n] for n in names]

    return read
