"""Reading CAN logs (candump ``-L``, .asc, .blf) frame by frame, and decoding them through a
:class:`~msg_adapters.can_map.CanMap`.  Malformed lines are counted, never raised."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TextIO, cast

import can

from wheel_power_manager.errors import ConfigError

from .can_map import CanMap, DecodedSignals, DecodeStats


def iter_log_messages(log_path: str | Path, stats: DecodeStats | None = None
                      ) -> Iterator[can.Message]:
    """Frames of a candump ``-L`` (.log), .asc or .blf file, through ``can.LogReader``.

    A malformed line in a candump log is counted in ``stats.malformed_lines`` and skipped
    (the reader is restarted on the same open file after the bad line). For .asc/.blf a
    reader error ends the iteration (counted), since those readers keep state across lines.
    """
    p = Path(log_path)
    st = stats if stats is not None else DecodeStats()
    if not p.is_file():
        raise ConfigError(str(p), "<file>", "log file not found")
    if p.suffix.lower() == ".log":
        with p.open("r", encoding="utf-8", errors="replace") as fh:
            while True:
                reader = can.io.CanutilsLogReader(cast(TextIO, _NoClose(fh)))
                try:
                    yield from reader
                    return
                except (ValueError, IndexError, TypeError):
                    st.malformed_lines += 1  # the bad line is consumed; carry on after it
    else:
        any_reader = can.LogReader(str(p))
        try:
            yield from any_reader
        except Exception:  # a truncated/corrupt binary log ends the replay, it is counted
            st.malformed_lines += 1
        finally:
            any_reader.stop()


class _NoClose:
    """A view of an open text file that the log reader may 'close' without closing it."""

    def __init__(self, fh: TextIO) -> None:
        self._fh = fh

    def __iter__(self) -> Iterator[str]:
        return iter(self._fh)

    def close(self) -> None:
        pass  # the owner closes the real file


def iter_decoded_log(log_path: str | Path, can_map: CanMap) -> Iterator[DecodedSignals]:
    """Decoded frames of a log, in file order; skipped frames are counted in ``can_map.stats``."""
    for msg in iter_log_messages(log_path, can_map.stats):
        out = can_map.decode(msg)
        if out is not None:
            yield out
