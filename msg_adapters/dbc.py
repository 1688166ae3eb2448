"""Loading real-world DBC files with cantools (the quirks of opendbc files included)."""

from __future__ import annotations

import re
from pathlib import Path

import cantools

from wheel_power_manager.errors import ConfigError


def load_dbc(path: str | Path) -> cantools.database.can.Database:
    """Load a DBC file with cantools, tolerating the quirks of real-world (opendbc) files.

    Tries strict parsing first, then ``strict=False`` (overlapping signals, odd ranges), then
    removes the ``VAL_`` lines cantools names as unused (value tables for signals that do not
    exist) and parses again. Raises :class:`ConfigError` if the file still does not load.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise ConfigError(str(p), "dbc", f"cannot read DBC file: {exc}") from exc
    last: Exception | None = None
    for strict in (True, False):
        try:
            return _parse_dbc(text, strict)
        except Exception as exc:  # cantools raises several unrelated types
            last = exc
    stray = re.findall(r"VAL_ (\d+) (\w+)", str(last))
    if stray:
        keep = []
        for line in text.splitlines():
            if any(re.match(rf"\s*VAL_\s+{fid}\s+{sig}\s", line) for fid, sig in stray):
                continue  # value table for a signal the file does not define
            keep.append(line)
        try:
            return _parse_dbc("\n".join(keep), False)
        except Exception as exc:
            last = exc
    raise ConfigError(str(p), "dbc", f"cannot parse DBC: {last}")


def _parse_dbc(text: str, strict: bool) -> cantools.database.can.Database:
    db = cantools.database.load_string(text, database_format="dbc", strict=strict)
    if not isinstance(db, cantools.database.can.Database):
        raise TypeError("not a CAN database")
    return db
