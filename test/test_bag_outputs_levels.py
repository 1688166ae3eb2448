"""The recorder's level-change check (OutputRecorder._levels_changed), which skips the
comparison when the levels equal the last cycle's, against the plain comparison of every
level, on random sequences (names repeated with two levels included)."""

from __future__ import annotations

import random
from types import SimpleNamespace
from typing import Any

from wheel_power_manager.io.bag_outputs import OutputRecorder


def _plain(levels: dict[str, int], now: tuple[tuple[str, int], ...]) -> bool:
    changed = False
    for name, level in now:
        if levels.get(name) != level:
            changed = True
            levels[name] = level
    return changed


def _recorder() -> Any:
    rec: Any = object.__new__(OutputRecorder)
    rec._levels = {}
    rec._last_levels = None
    return rec


def test_levels_changed_equals_comparing_every_level() -> None:
    rng = random.Random(11)
    names = ["estimator", "allocation", "gate", "monitor"]
    for _ in range(50):
        rec, plain = _recorder(), {}
        now: tuple[tuple[str, int], ...] = ()
        changes = 0
        for _ in range(200):
            if rng.random() < 0.2:  # the levels change now and then; mostly repeat
                k = rng.randint(0, 5)
                now = tuple((rng.choice(names), rng.randint(0, 2)) for _ in range(k))
            want = _plain(plain, now)
            assert OutputRecorder._levels_changed(
                rec, SimpleNamespace(diagnostic_levels=now)) == want
            assert rec._levels == plain
            changes += want
        assert changes > 0
