"""A single-threaded executor with a cheap wake-up, for the control loop's rate.

rclpy 7.1.6's ``SingleThreadedExecutor`` rebuilds its wait set in Python on every wake-up
(filters, an ``ExitStack`` entry and a ``Task`` per entity, then a trigger of its own guard
condition that wakes it once more for nothing): several hundred µs of CPU per wake-up with
the composed suite's ~30 entities, more than the control cycle it dispatches.  This
executor keeps rclpy's semantics for the common case and does the bookkeeping once:

- the entity lists (with pointer lookups) are cached and rebuilt only when a node is added
  or removed or a node's entities change (compared by identity on every wake-up);
- the cached handles stay entered (so nothing is destroyed under a wait: a destruction
  requested meanwhile happens when the cache is dropped — on the next wake-up after the
  change, at shutdown, or when spinning ends with an exception);
- one ``_rclpy.WaitSet`` is reused (cleared and refilled by C calls);
- every ready callback of a wake-up runs in the same ``spin_once`` in rclpy's order
  (waitables, then per node timers, subscriptions, guard conditions, clients, services).

Anything else goes to rclpy's own implementation unchanged: pending tasks
(``create_task``, a coroutine callback waiting on a future) and a handle that is being
destroyed while the cache is built.  Callbacks run in the spinning thread, one at a time;
other Python threads keep running while it waits (rcl_wait releases the GIL), unlike
rclpy's experimental EventsExecutor.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.task import Task
from rclpy.utilities import timeout_sec_to_nsec

_KINDS = ("timer", "subscription", "guard_condition", "client", "service")
_WAITABLE_COUNTS = (("subscription", "num_subscriptions"),
                    ("guard_condition", "num_guard_conditions"), ("timer", "num_timers"),
                    ("client", "num_clients"), ("service", "num_services"),
                    ("event", "num_events"))


class _WaitCache:
    """The entities of the executor's nodes in dispatch order, and a reusable wait set."""

    def __init__(self, executor: ControlExecutor, key: tuple[Any, ...],
                 nodes: list[Any]) -> None:
        self.key = key
        self.node_guards = [gc for n in nodes for gc in n.guards]
        # Waitables (e.g. the QoS event handlers of rclpy's own /rosout publishers): rclpy
        # dispatches them before the other entities.
        self.waitables = [(w, n) for n in nodes for w in n.waitables]
        self.entries = [(kind, e, n, take) for n in nodes for kind, es, take in (
            ("timer", n.timers, executor._take_timer),
            ("subscription", n.subscriptions, executor._take_subscription),
            ("guard_condition", n.guards, executor._take_guard_condition),
            ("client", n.clients, executor._take_client),
            ("service", n.services, executor._take_service)) for e in es]
        # entry index by (kind, handle pointer): a wake-up looks up only what is ready
        self.index = {(kind, e.handle.pointer): i for i, (kind, e, _, _) in
                      enumerate(self.entries) if kind != "guard_condition"}
        self.guard_entries = [i for i, (kind, *_) in enumerate(self.entries)
                              if kind == "guard_condition"]
        guards = [*self.node_guards, executor._guard, executor._sigint_gc]
        counts = {k: 0 for k in (*_KINDS, "event")}
        for kind, *_ in self.entries:
            counts[kind] += kind != "guard_condition"
        counts["guard_condition"] = len(guards)
        for w, _ in self.waitables:
            n_w = w.get_num_entities()
            for k, attr in _WAITABLE_COUNTS:
                counts[k] += getattr(n_w, attr)
        ws = _rclpy.WaitSet(counts["subscription"], counts["guard_condition"],
                            counts["timer"], counts["client"], counts["service"],
                            counts["event"], executor.context.handle)
        self.wait_set = ws
        adders = {"timer": ws.add_timer, "subscription": ws.add_subscription,
                  "client": ws.add_client, "service": ws.add_service}
        self.adds: list[tuple[Callable[[Any], Any], Any]] = [
            (adders[kind], e.handle) for kind, e, _, _ in self.entries
            if kind != "guard_condition"]
        self.adds += [(ws.add_guard_condition, gc.handle) for gc in guards]
        self.adds += [(w.add_to_wait_set, ws) for w, _ in self.waitables]
        self.handles: list[Any] = [e.handle for kind, e, _, _ in self.entries
                                   if kind != "guard_condition"]
        self.handles += [gc.handle for gc in guards] + [w for w, _ in self.waitables]
        self.held: list[Any] = []

    def hold(self) -> bool:
        """Enter every handle; False (none held) if one is being destroyed."""
        try:
            for h in self.handles:
                h.__enter__()
                self.held.append(h)
        except Exception:
            self.release()
            return False
        return True

    def release(self) -> None:
        while self.held:
            self.held.pop().__exit__(None, None, None)


class ControlExecutor(SingleThreadedExecutor):
    """``SingleThreadedExecutor`` with the cached wait set described in the module doc."""

    def __init__(self, *, context: Any = None) -> None:
        super().__init__(context=context)
        self._cache: _WaitCache | None = None
        # Held by the thread in the cached path, so that shutdown() from another thread
        # never releases the handles under its wait.
        self._spin_lock = threading.Lock()
        #: wake-ups served by the cached path / calls handed to rclpy's (tests, benchmark)
        self.fast_wakes = 0
        self.fallback_calls = 0

    def _cache_for(self, nodes: list[Any]) -> _WaitCache | None:
        key = tuple((n, *map(tuple, (n.subscriptions, n.timers, n.clients, n.services,
                                     n.guards, n.waitables))) for n in nodes)
        if self._cache is None or self._cache.key != key:
            self._drop_cache()
            cache = _WaitCache(self, key, nodes)
            if not cache.hold():
                return None
            self._cache = cache
        return self._cache

    def _drop_cache(self) -> None:
        if self._cache is not None:
            self._cache.release()
            self._cache = None

    def _pending_tasks(self) -> bool:
        if not self._tasks:
            return False
        with self._tasks_lock:
            self._tasks = [t for t in self._tasks if not t[0].done()]
            return bool(self._tasks)

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        done = super().shutdown(timeout_sec)
        # The spinning thread drops the cache when it sees the shutdown; this covers an
        # executor nobody spins any more.
        if self._spin_lock.acquire(timeout=-1 if timeout_sec is None else timeout_sec):
            try:
                self._drop_cache()
            finally:
                self._spin_lock.release()
        return bool(done)

    def _spin_once_impl(self, timeout_sec: Any = None,
                        wait_condition: Callable[[], bool] = lambda: False) -> None:
        served = False
        with self._spin_lock:
            try:
                if not self._is_shutdown and self._guard is not None \
                        and not self._pending_tasks():
                    cache = self._cache_for(self.get_nodes())
                    if cache is not None:
                        self._fast_spin_once(cache, timeout_sec, wait_condition)
                        served = True
            except BaseException:  # Ctrl-C in the wait, a callback's error, ROS shut down
                self._drop_cache()
                raise
            if self._is_shutdown:
                self._drop_cache()
        if served:
            self._cb_iter = None  # rclpy's generator would resume on a stale wait set
            return
        self.fallback_calls += 1
        super()._spin_once_impl(timeout_sec, wait_condition)

    def _fast_spin_once(self, cache: _WaitCache, timeout_sec: Any,
                        wait_condition: Callable[[], bool]) -> None:
        """Wait and run the ready callbacks; wait again (within the timeout) after a wake-up
        that brought no callback, unless it was the executor's own guard condition."""
        timeout = getattr(timeout_sec, "timeout", timeout_sec)  # rclpy's TimeoutObject
        timeout_ns = timeout_sec_to_nsec(timeout)
        deadline = time.monotonic() + timeout if timeout_ns > 0 else None
        ws = cache.wait_set
        context_handle = self._context.handle
        assert context_handle is not None and self._guard is not None
        guard_ptr = self._guard.handle.pointer
        while not wait_condition():
            for gc in cache.node_guards:  # triggered but not handled yet
                if gc._executor_triggered:
                    gc.trigger()
            ws.clear_entities()
            for add, arg in cache.adds:
                add(arg)
            with context_handle:
                ws.wait(timeout_ns)
            if self._is_shutdown:
                return
            if not self._context.ok():
                raise ExternalShutdownException()
            self.fast_wakes += 1
            ready = {k: set(ws.get_ready_entities(k)) for k in _KINDS}
            ready_waitables = [(w, n) for w, n in cache.waitables if w.is_ready(ws)]
            for gc in cache.node_guards:
                if gc.handle.pointer in ready["guard_condition"]:
                    gc._executor_triggered = True
            if self._dispatch(cache, ready, ready_waitables) or timeout_ns == 0:
                return
            if guard_ptr in ready["guard_condition"]:
                return  # a task, a node added or removed: the caller looks again
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return
                timeout_ns = max(1, int(left * 1e9))

    def _dispatch(self, cache: _WaitCache, ready: dict[str, set[int]],
                  ready_waitables: list[tuple[Any, Any]]) -> bool:
        """Run every ready callback; True if any ran.  Raises the first callback error."""
        ran = False
        picked = [i for kind, ptrs in ready.items() for p in ptrs
                  if (i := cache.index.get((kind, p))) is not None]
        picked += [i for i in cache.guard_entries if cache.entries[i][1]._executor_triggered]
        entries = [("waitable", w, n, self._take_waitable) for w, n in ready_waitables]
        entries += [cache.entries[i] for i in sorted(picked)]  # rclpy's order
        for kind, entity, node, take in entries:
            if kind == "timer" and not entity.handle.is_timer_ready():
                continue  # rclpy's workaround for cancelled timers reported ready
            group = entity.callback_group
            if not group.beginning_execution(entity):
                continue
            ran = True
            task = None
            with self._work_tracker:
                try:
                    call = take(entity)
                    if call is not None:
                        task = Task(call, executor=self)
                        task()
                finally:
                    group.ending_execution(entity)
            if task is not None:
                if not task.done():  # a coroutine waiting on a future: rclpy resumes it
                    with self._tasks_lock:
                        self._tasks.append((task, entity, node))
                elif task.exception() is not None:
                    raise task.exception()
        return ran
