"""A one-line progress bar on stderr, in bag time (it never touches stdout, which carries the
report table)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """``[#####.....]  42%  25.1/60.0 s bag  12.3x real time``; redrawn at most 5 times/s."""

    def __init__(self, total_s: float, *, label: str = "replay", enabled: bool = True,
                 stream: TextIO | None = None, width: int = 30) -> None:
        self.total_s = max(total_s, 1e-9)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.width = width
        self._t0 = time.monotonic()
        self._next = 0.0
        self._done_s = 0.0

    def update(self, done_s: float) -> None:
        self._done_s = done_s
        if not self.enabled:
            return
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + 0.2
        self._draw(now)

    def _draw(self, now: float) -> None:
        frac = min(max(self._done_s / self.total_s, 0.0), 1.0)
        fill = round(frac * self.width)
        wall = max(now - self._t0, 1e-9)
        speed = self._done_s / wall
        self.stream.write(f"\r{self.label} [{'#' * fill}{'.' * (self.width - fill)}] "
                          f"{frac * 100:3.0f}%  {self._done_s:.1f}/{self.total_s:.1f} s bag  "
                          f"{speed:.1f}x real time ")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self._draw(time.monotonic())
            self.stream.write("\n")
            self.stream.flush()
