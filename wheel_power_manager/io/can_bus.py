"""A python-can bus for the control loop: explicit configuration, receive off the control
thread, bounded sends, and every bus fault counted and reported.

- The interface class is looked up in ``can.interfaces.BACKENDS`` and built with exactly
  the arguments of :class:`CanBusConfig`: python-can's implicit configuration (``~/.canrc``,
  ``can.ini``, ``CAN_*`` environment variables) is never consulted.
- Receive: a ``can.Notifier`` thread feeds a bounded queue; the control thread drains it with
  :meth:`CanBus.receive`. Error frames never reach the queue: they update the bus state.
- Send: :meth:`CanBus.send` (public) wraps the :meth:`CanBus._send_once` hook. A full
  transmit queue (ENOBUFS, or python-can's "Transmit buffer full") is counted and retried
  inside the cycle within ``tx_budget_s``; what still fails is kept as *pending*, one frame
  per ID, so only the newest command survives and the next cycle's frame supersedes it.
- Interface down / gone: the state goes DOWN; :meth:`service` (called by the supervisor
  thread, or by the caller) reopens the bus with exponential backoff; the first frame that
  goes through (or arrives) brings it back to ACTIVE.
- Another node sending one of our transmit IDs (we never receive our own frames) is
  detected and reported: two masters for the same torque command must not go unnoticed.
"""

from __future__ import annotations

import contextlib
import errno
import queue
import threading
import time
import weakref
from collections.abc import Callable, Iterable, Sequence
from typing import ClassVar

import can

from ..errors import CanError, ConfigError
from .can_config import BusFactory, CanBusConfig, open_python_can_bus
from .can_status import (
    LINK_DOWN_ERRNOS,
    BusCounters,
    BusState,
    CanBusStatus,
    ErrorFrameInfo,
    TxReport,
    link_info,
    parse_error_frame,
)

__all__ = ["BusState", "CanBus", "CanBusConfig", "CanBusStatus", "TxReport",
           "open_python_can_bus"]

class _Listener(can.Listener):
    def __init__(self, owner: CanBus) -> None:
        self._owner = weakref.ref(owner)

    def on_message_received(self, msg: can.Message) -> None:
        owner = self._owner()
        if owner is not None:
            owner._on_rx(msg)

    def on_error(self, exc: Exception) -> None:
        owner = self._owner()
        if owner is not None:
            owner._on_rx_error(exc)
        time.sleep(0.01)  # a dead socket errors on every recv: do not spin the notifier

    def stop(self) -> None:
        pass


class CanBus:
    """The suite's (or a simulated drive's) CAN connection. Use as a context manager or call
    :meth:`shutdown`; ``tx_ids`` are the IDs this node sends (for foreign-sender detection)."""

    _open: ClassVar[weakref.WeakSet[CanBus]] = weakref.WeakSet()

    def __init__(self, config: CanBusConfig, *, tx_ids: Iterable[int] = (),
                 bus_factory: BusFactory | None = None) -> None:
        self.config = config
        self.tx_ids = frozenset(int(i) for i in tx_ids)
        self._factory = bus_factory or open_python_can_bus
        self._lock = threading.RLock()
        self._c = BusCounters()
        self._state = BusState.CLOSED
        self._rxq: queue.Queue[can.Message] = queue.Queue(maxsize=config.rx_queue_size)
        self._pending: dict[int, can.Message] = {}
        self._stop = threading.Event()
        self._bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._next_reopen_t = 0.0
        self._backoff_s = config.reopen_backoff_s
        self._heartbeat: tuple[Callable[[], can.Message], float] | None = None
        self._next_hb_t = 0.0
        self._closed = False
        self._ifindex: int | None = None
        self._bus, self._notifier = self._open_bus()  # raises CanError: nothing left open
        self._state = BusState.ACTIVE
        CanBus._open.add(self)
        self._supervisor = threading.Thread(target=self._supervise, daemon=True,
                                            name=f"wpm-can-{config.channel}")
        self._supervisor.start()

    @classmethod
    def open_instances(cls) -> list[CanBus]:
        """Buses not shut down yet (tests assert this is empty after each test)."""
        return [b for b in cls._open if not b._closed]

    def __enter__(self) -> CanBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()

    # ------------------------------------------------------------------ open / close
    def _open_bus(self) -> tuple[can.BusABC, can.Notifier]:
        if self.config.interface == "socketcan":
            link = link_info(self.config.channel)
            self._ifindex = None if link is None else link[0]
        bus = self._factory(self.config)
        try:
            notifier = can.Notifier(bus, [_Listener(self)], timeout=self.config.notifier_timeout_s)
        except Exception:
            bus.shutdown()
            raise
        return bus, notifier

    def _detach(self) -> tuple[can.Notifier | None, can.BusABC | None]:
        with self._lock:
            notifier, bus = self._notifier, self._bus
            self._notifier = self._bus = None
        return notifier, bus

    def _close_bus(self) -> None:
        """Detach under the lock, close outside it: the notifier thread may be waiting for
        the lock in ``_on_rx`` and must be able to finish before we join it."""
        notifier, bus = self._detach()
        if notifier is not None:
            notifier.stop(timeout=1.0)
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:  # a dead interface may fail to close: still forget it
                self._c.last_error = f"shutdown: {exc}"

    def shutdown(self) -> None:
        """Stop the threads and close the bus; safe to call any number of times."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._stop.set()
        if self._supervisor is not threading.current_thread():
            self._supervisor.join(timeout=2.0)
        self._close_bus()
        with self._lock:
            self._state = BusState.CLOSED
            self._pending.clear()

    @property
    def is_open(self) -> bool:
        return not self._closed

    # ------------------------------------------------------------------ send
    def send(self, msgs: Sequence[can.Message]) -> TxReport:
        """Send this cycle's frames (bounded time). Pending frames of other IDs go first;
        pending frames with an ID in ``msgs`` are superseded (only the newest command)."""
        if self._closed:
            raise CanError("send on a shut-down CAN bus")
        deadline = time.monotonic() + self.config.tx_budget_s
        sent = failed = retries = superseded = 0
        errors: list[str] = []
        with self._lock:
            new_ids = {int(m.arbitration_id) for m in msgs}
            for fid in list(self._pending):
                if fid in new_ids:
                    del self._pending[fid]
                    superseded += 1
            batch = [*self._pending.values(), *msgs]
            self._pending.clear()
            for msg in batch:
                ok, n_retry, err = self._send_with_retry(msg, deadline)
                retries += n_retry
                if ok:
                    sent += 1
                else:
                    failed += 1
                    errors.append(err)
                    self._pending[int(msg.arbitration_id)] = msg
            c = self._c
            c.tx_frames += sent
            c.tx_failures += failed
            c.tx_retries += retries
            c.tx_superseded += superseded
        return TxReport(sent, failed, retries, superseded, tuple(errors))

    def _send_with_retry(self, msg: can.Message, deadline: float) -> tuple[bool, int, str]:
        retries = 0
        while True:
            err = self._try_send(msg)
            if err is None:
                return True, retries, ""
            full, down = err
            if down or not full or time.monotonic() + self.config.tx_retry_delay_s > deadline:
                return False, retries, self._c.last_error
            retries += 1
            time.sleep(self.config.tx_retry_delay_s)

    def _try_send(self, msg: can.Message) -> tuple[bool, bool] | None:
        """None on success, else (queue full, interface down)."""
        if self._bus is None:
            self._c.last_error = "bus not open (reopen pending)"
            return False, True
        try:
            self._send_once(self._bus, msg)
        except (can.CanError, OSError) as exc:
            code = getattr(exc, "error_code", None) or getattr(exc, "errno", None)
            text = str(exc)
            full = code == errno.ENOBUFS or "buffer full" in text.lower()
            down = code in LINK_DOWN_ERRNOS or "network is down" in text.lower()
            self._c.last_error = f"send 0x{msg.arbitration_id:X}: {text}"
            if full:
                self._c.tx_buffer_full += 1
            elif down:
                self._mark_down(text)
            return full, down
        if self._state is BusState.DOWN:
            self._recovered()
        return None

    def _send_once(self, bus: can.BusABC, msg: can.Message) -> None:
        """The protected hook: one attempt to hand one frame to the interface."""
        bus.send(msg, timeout=self.config.send_timeout_s)

    @property
    def pending(self) -> tuple[can.Message, ...]:
        with self._lock:
            return tuple(self._pending.values())

    # ------------------------------------------------------------------ receive
    def receive(self, max_frames: int | None = None, *, timeout_s: float = 0.0,
                min_frames: int = 0) -> list[can.Message]:
        """Drain received data frames (oldest first). Waits up to ``timeout_s`` until at least
        ``min_frames`` (or, with 0, any frame) arrived; never blocks when ``timeout_s`` is 0."""
        out: list[can.Message] = []
        deadline = time.monotonic() + timeout_s
        need = max(min_frames, 1 if timeout_s > 0 else 0)
        while max_frames is None or len(out) < max_frames:
            try:
                out.append(self._rxq.get_nowait())
                continue
            except queue.Empty:
                pass
            left = deadline - time.monotonic()
            if len(out) >= need or left <= 0:
                break
            try:
                out.append(self._rxq.get(timeout=min(left, 0.05)))
            except queue.Empty:
                continue
        return out

    @property
    def rx_queued(self) -> int:
        """Data frames waiting in the receive queue."""
        return self._rxq.qsize()

    def _on_rx(self, msg: can.Message) -> None:
        """Notifier thread: error frames → state; data frames → queue."""
        if msg.is_error_frame:
            self._on_error_frame(parse_error_frame(msg))
            return
        with self._lock:
            self._c.rx_frames += 1
            if msg.arbitration_id in self.tx_ids and not msg.is_extended_id:
                self._c.foreign_tx_frames += 1
                self._c.foreign_ids.add(int(msg.arbitration_id))
            if self._state in (BusState.DOWN, BusState.BUS_OFF):
                self._recovered()
        try:
            self._rxq.put_nowait(msg)
        except queue.Full:
            # keep the newest: the control loop wants the latest state, not a backlog
            with contextlib.suppress(queue.Empty):
                self._rxq.get_nowait()
            with self._lock:
                self._c.rx_overflow += 1
            self._rxq.put_nowait(msg)

    def _on_rx_error(self, exc: Exception) -> None:
        with self._lock:
            self._c.rx_errors += 1
            self._mark_down(f"receive: {exc}")

    def _on_error_frame(self, info: ErrorFrameInfo) -> None:
        with self._lock:
            self._c.error_frames += 1
            self._c.last_error = info.describe()
            if info.bus_off:
                if self._state is not BusState.BUS_OFF:
                    self._c.bus_off_events += 1
                self._state = BusState.BUS_OFF
            elif info.restarted or info.back_to_active:
                if self._state is not BusState.ACTIVE:
                    self._recovered()
            elif info.passive and self._state is not BusState.BUS_OFF:
                self._state = BusState.PASSIVE
            elif info.warning and self._state is BusState.ACTIVE:
                self._state = BusState.WARNING

    # ------------------------------------------------------------------ state
    def _mark_down(self, why: str) -> None:
        with self._lock:
            if self._state is not BusState.DOWN and not self._closed:
                self._state = BusState.DOWN
                self._next_reopen_t = time.monotonic() + self._backoff_s
            self._c.last_error = why

    def _recovered(self) -> None:
        self._state = BusState.ACTIVE
        self._c.recoveries += 1
        self._backoff_s = self.config.reopen_backoff_s

    def status(self) -> CanBusStatus:
        """A snapshot for /diagnostics."""
        with self._lock:
            c = self._c
            return CanBusStatus(
                state=self._state, interface=self.config.interface, channel=self.config.channel,
                tx_frames=c.tx_frames, tx_failures=c.tx_failures, tx_retries=c.tx_retries,
                tx_buffer_full=c.tx_buffer_full, tx_superseded=c.tx_superseded,
                tx_pending=len(self._pending), rx_frames=c.rx_frames,
                rx_overflow=c.rx_overflow, rx_errors=c.rx_errors, error_frames=c.error_frames,
                bus_off_events=c.bus_off_events, reopen_count=c.reopen_count,
                reopen_failures=c.reopen_failures, recoveries=c.recoveries,
                foreign_tx_frames=c.foreign_tx_frames,
                foreign_tx_ids=tuple(sorted(c.foreign_ids)), last_error=c.last_error)

    # ------------------------------------------------------------------ supervision
    def start_heartbeat(self, make_frame: Callable[[], can.Message], period_s: float) -> None:
        """Send ``make_frame()`` every ``period_s`` from the supervisor thread."""
        if not period_s > 0.0:
            raise ConfigError("<CanBus>", "heartbeat period", "must be > 0")
        with self._lock:
            self._heartbeat = (make_frame, period_s)
            self._next_hb_t = time.monotonic()

    def stop_heartbeat(self) -> None:
        with self._lock:
            self._heartbeat = None

    def service(self) -> None:
        """Reopen a DOWN bus when its backoff expired; send the heartbeat when due."""
        now = time.monotonic()
        with self._lock:
            if self._closed:
                return
            reopen = self._state is BusState.DOWN and now >= self._next_reopen_t
        if reopen:
            self._recover_or_reopen(now)
        with self._lock:
            hb = self._heartbeat
            due = hb is not None and now >= self._next_hb_t
            if hb is not None and due:
                self._next_hb_t = max(self._next_hb_t + hb[1], now)
        if hb is not None and due:
            try:
                self.send([hb[0]()])
            except CanError as exc:  # a broken heartbeat factory must not kill the thread
                with self._lock:
                    self._c.last_error = f"heartbeat: {exc}"

    def _recover_or_reopen(self, now: float) -> None:
        """On socketcan, look at the link first: the same interface up again means the old
        socket still works (a reopen would only drop the frames queued meanwhile); a link
        still down means wait; a missing or re-created interface needs a new socket."""
        if self.config.interface == "socketcan":
            link = link_info(self.config.channel)
            if link is not None and link[0] == self._ifindex:
                with self._lock:
                    if link[1]:
                        self._recovered()
                    else:
                        self._grow_backoff(now)
                return
        self._reopen(now)

    def _grow_backoff(self, now: float) -> None:
        self._backoff_s = min(max(self._backoff_s * 2.0, 1e-3), self.config.reopen_backoff_max_s)
        self._next_reopen_t = now + self._backoff_s

    def _reopen(self, now: float) -> None:
        self._close_bus()
        try:
            bus, notifier = self._open_bus()
        except (CanError, can.CanError, OSError) as exc:
            with self._lock:
                self._c.reopen_failures += 1
                self._c.last_error = f"reopen: {exc}"
        else:
            with self._lock:
                closed = self._closed
                if not closed:
                    self._bus, self._notifier = bus, notifier
                    self._c.reopen_count += 1
            if closed:  # shut down meanwhile: do not leak the new bus
                notifier.stop(timeout=1.0)
                bus.shutdown()
                return
        with self._lock:
            self._grow_backoff(now)

    def _supervise(self) -> None:
        while not self._stop.wait(self.config.supervisor_period_s):
            self.service()

