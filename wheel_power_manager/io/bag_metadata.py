"""Start-up: a rosbag2 ``metadata.yaml`` read with libyaml where that gives exactly what
rosbags' reader gets from ruamel.yaml.

rosbags' ``DirectoryReader.open`` parses ``metadata.yaml`` with ruamel.yaml's pure-Python
safe loader: ~10 ms of a replay's start-up for a 2 kB file, per bag opened.  PyYAML's
libyaml parser gives the same document's events in ~0.2 ms.  The two libraries do not read
plain scalars alike (PyYAML resolves them by YAML 1.1, where ``yes`` is a boolean, ``012``
an octal number and ``2024-05-01`` a date; ruamel by YAML 1.2), so the values are made here
from the events, by ruamel's rules, for the forms whose reading is not in doubt: integers
in plain decimal, ``true``/``false``, ``null``/``~``/empty, words starting with a letter,
``/`` or ``_``, and quoted or block strings.  Anything else sends the whole document to
ruamel as before: another plain form (floats, dates, ``+1``, ``0x1f``, ``1_000``, ``012``),
a tag, an anchor, an alias, a directive, a duplicate key, several documents, a character
outside printable ASCII and the line feed, a backslash escape other than ``\\n``, ``\\t``,
``\\"`` and ``\\\\``, a parse error.  What rosbag2 and rosbags write is in the fast subset.

:func:`fast_metadata` puts the loader in rosbags' reader and metadata modules while a bag
is opened: rosbags 0.11.9 loads ``metadata.yaml`` and each topic's QoS profiles (the MCAP
channels' ``offered_qos_profiles``, ~0.5 ms each) with ``YAML(typ='safe').load(text)``.
test_bag_metadata compares it with ruamel on metadata files and on documents of every form
listed above.

Shut-down, the other way: rosbags' ``Writer`` writes ``metadata.yaml`` and the MCAP file's
copy of it with ruamel's pure-Python emitter (~20 ms each for an output bag's 5 kB), and
each topic's QoS profiles when the topic is added (~0.5 ms each, for ``[]``).
:func:`fast_dump` writes what ruamel writes (``YAML(typ='safe')``, ``default_flow_style =
False``: block style, sorted keys, ruamel's rule that a word too long for the line goes on
a line of its own) for documents of mappings, sequences, integers, booleans, ``None`` and
strings of one word (letters, digits, ``_./,-``, starting with a letter, ``/`` or ``_``)
or empty, under keys of letters, digits and ``_.-``; it checks its text by reading it back
(:func:`fast_load`).  Anything else (a
float, a string ruamel would quote or split, a sequence in a sequence, a line over 80
characters that it does not know how ruamel breaks) goes to ruamel.
:func:`fast_metadata_dump` puts it in rosbags' writer module.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import yaml
from rosbags.rosbag2 import metadata as _rosbags_metadata
from rosbags.rosbag2 import reader as _rosbags_reader
from rosbags.rosbag2 import writer as _rosbags_writer
from ruamel.yaml import YAML as _RUAMEL_YAML

from . import rosbags_internals

#: the plain scalars read here; any other plain form goes to ruamel
_INT = re.compile(r"-?(?:0|[1-9][0-9]*)")
_NULLS = frozenset({"", "~", "null", "Null", "NULL"})
_BOOLS = {"true": True, "True": True, "TRUE": True,
          "false": False, "False": False, "FALSE": False}
#: a character outside printable ASCII and \n, a directive
_UNUSUAL = re.compile(r"[^\n -~]|^%", re.MULTILINE)
#: a backslash and the character after it (an escaped backslash is one pair)
_ESCAPE = re.compile(r"\\(.?)", re.DOTALL)
_ESCAPES_READ = frozenset(("n", "t", '"', "\\"))

_CLoader: Any = getattr(yaml, "CSafeLoader", None)  # None: PyYAML built without libyaml


class _NotReadHereError(Exception):
    """The document is not in the subset read here: ruamel reads it."""


def _plain(value: str) -> Any:
    """A plain scalar as ruamel's safe loader (YAML 1.2) constructs it."""
    if value in _NULLS:
        return None
    flag = _BOOLS.get(value)
    if flag is not None:
        return flag
    if _INT.fullmatch(value):
        return int(value)
    # no YAML 1.2 implicit type starts with a letter (beyond the ones above), / or _
    first = value[0]
    if first.isascii() and (first.isalpha() or first in "/_"):
        return value
    raise _NotReadHereError


_SCALAR, _SEQUENCE, _MAPPING = yaml.ScalarEvent, yaml.SequenceStartEvent, yaml.MappingStartEvent
_SEQUENCE_END, _MAPPING_END = yaml.SequenceEndEvent, yaml.MappingEndEvent


def _node(ev: Any, nxt: Callable[[], Any]) -> Any:
    """The value of the node that starts with event ``ev`` (exact event classes: what
    libyaml's parser makes)."""
    kind = type(ev)
    if kind is _SCALAR:
        if ev.anchor is not None or ev.tag is not None:
            raise _NotReadHereError
        return _plain(ev.value) if ev.implicit[0] else ev.value
    if kind is not _SEQUENCE and kind is not _MAPPING:
        raise _NotReadHereError  # an alias
    if ev.anchor is not None or ev.tag is not None:
        raise _NotReadHereError
    if kind is _SEQUENCE:
        items = []
        while type(item := nxt()) is not _SEQUENCE_END:
            items.append(_node(item, nxt))
        return items
    out: dict[Any, Any] = {}
    while type(key_ev := nxt()) is not _MAPPING_END:
        if type(key_ev) is not _SCALAR:
            raise _NotReadHereError  # a collection as a key
        key = _node(key_ev, nxt)
        if key in out:
            raise _NotReadHereError  # ruamel raises on a duplicate key
        out[key] = _node(nxt(), nxt)
    return out


def fast_load(text: str) -> tuple[bool, Any]:
    """``(True, value)`` with the value ruamel's ``YAML(typ='safe').load(text)`` gives, or
    ``(False, None)`` when ``text`` is not in the subset read here."""
    if _CLoader is None or _UNUSUAL.search(text) or any(
            m.group(1) not in _ESCAPES_READ for m in _ESCAPE.finditer(text)):
        return False, None
    try:
        events = iter(yaml.parse(text, Loader=_CLoader))
        nxt = events.__next__
        if not isinstance(nxt(), yaml.StreamStartEvent):
            return False, None
        doc = nxt()
        if not isinstance(doc, yaml.DocumentStartEvent) or doc.version or doc.tags:
            return False, None
        value = _node(nxt(), nxt)
        if not isinstance(nxt(), yaml.DocumentEndEvent) or not isinstance(
                nxt(), yaml.StreamEndEvent):
            return False, None  # several documents
    except Exception:  # _NotReadHereError, a parse error, a truncated stream: ruamel decides
        return False, None
    return True, value


class _MetadataYAML:
    """Stands in for ``ruamel.yaml.YAML`` in rosbags' reader module: :func:`fast_load` for
    a safe load of a string, ruamel otherwise (and whenever :func:`fast_load` declines)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._args = args
        self._kwargs = kwargs

    def load(self, stream: Any) -> Any:
        if isinstance(stream, str) and not self._args and self._kwargs == {"typ": "safe"}:
            ok, value = fast_load(stream)
            if ok:
                return value
        return _RUAMEL_YAML(*self._args, **self._kwargs).load(stream)

    def dump(self, *args: Any, **kwargs: Any) -> Any:
        # (rosbags' metadata module writes QoS profiles with it; not while a bag is opened)
        return _RUAMEL_YAML(*self._args, **self._kwargs).dump(*args, **kwargs)


#: the rosbags modules whose ``YAML`` is replaced while a bag is opened
_MODULES: tuple[Any, ...] = (_rosbags_reader, _rosbags_metadata)


@contextmanager
def fast_metadata() -> Iterator[None]:
    """rosbags reads ``metadata.yaml`` and QoS profiles through :func:`fast_load` in this
    block."""
    if not rosbags_internals.USABLE or any(m.YAML is not _RUAMEL_YAML for m in _MODULES):
        # another release, or already in such a block (another thread): as it is
        yield
        return
    for m in _MODULES:
        m.YAML = _MetadataYAML
    try:
        yield
    finally:
        for m in _MODULES:
            m.YAML = _RUAMEL_YAML


# --------------------------------------------------------------------------- writing
#: a string ruamel writes plain, in one piece: one word that reads back as a string
_WORD = re.compile(r"[A-Za-z_/][A-Za-z0-9_./,-]*")
#: words written plain by ruamel but booleans in YAML 1.1: left to ruamel (to be sure)
_YAML11_WORDS = frozenset(("y", "Y", "yes", "Yes", "YES", "n", "N", "no", "No", "NO",
                           "on", "On", "ON", "off", "Off", "OFF"))
#: ruamel's line width
_WIDTH = 80


def _scalar(value: Any) -> str:
    """A scalar as ruamel writes it (plain, or ``''``); raises for the others."""
    if value is None:
        return "null"
    if value is True or value is False:
        return "true" if value else "false"
    if type(value) is int:
        return str(value)
    if type(value) is str:
        if value == "":
            return "''"
        if (_WORD.fullmatch(value) and value not in _BOOLS and value not in _NULLS
                and value not in _YAML11_WORDS):
            return value
    raise _NotReadHereError


#: a mapping key written here: a word of letters, digits and ``_.-``
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_.-]*")


def _key(key: Any) -> str:
    if type(key) is not str or not _KEY.fullmatch(key):
        raise _NotReadHereError
    return _scalar(key)


def _emit_map(d: dict[Any, Any], indent: int, lead: str, out: list[str]) -> None:
    """A non-empty mapping whose first key goes after ``lead`` (indentation or "- ")."""
    for i, key in enumerate(sorted(d, key=_key)):
        line = (lead if i == 0 else " " * indent) + _key(key) + ":"
        if len(line) > _WIDTH - 10:
            raise _NotReadHereError  # ruamel may break a long key
        value = d[key]
        # (exact types: ruamel writes a dict or list subclass its own way)
        if type(value) is dict and value:
            out.append(line)
            _emit_map(value, indent + 2, " " * (indent + 2), out)
        elif type(value) is list and value:
            out.append(line)
            _emit_seq(value, indent, out)  # a mapping's sequence: its dashes under the key
        else:
            text = ("{}" if type(value) is dict else "[]" if type(value) is list
                    else _scalar(value))
            column = len(line) + 1
            if len(text) + column > _WIDTH:
                if text in ("{}", "[]"):
                    raise _NotReadHereError
                # ruamel: a word longer than the rest of the line goes on a line of its own,
                # at the value's indentation (after the separating space)
                out.append(line + " ")
                out.append(" " * (indent + 2) + text)
            else:
                out.append(line + " " + text)


def _emit_seq(items: list[Any], indent: int, out: list[str]) -> None:
    lead = " " * indent + "- "
    for item in items:
        if type(item) is dict and item:
            _emit_map(item, indent + 2, lead, out)
        elif type(item) is list and item:
            raise _NotReadHereError  # a sequence in a sequence
        else:
            text = ("{}" if type(item) is dict else "[]" if type(item) is list
                    else _scalar(item))
            if len(lead) + len(text) > _WIDTH:
                raise _NotReadHereError
            out.append(lead + text)


def fast_dump(data: Any) -> str | None:
    """ruamel's ``YAML(typ='safe')`` dump of ``data`` with ``default_flow_style = False``,
    or None when ``data`` is not of the forms written here."""
    out: list[str] = []
    try:
        if type(data) is dict and data:
            _emit_map(data, 0, "", out)
        elif type(data) is list and data:
            _emit_seq(data, 0, out)
        elif type(data) in (dict, list):
            out.append("[]" if type(data) is list else "{}")
        else:
            return None  # a scalar document (ruamel adds an end marker)
    except (_NotReadHereError, RecursionError, TypeError):
        return None
    text = "\n".join(out) + "\n"
    ok, back = fast_load(text)
    # (what it reads back is the data: bool and int, str and None kept apart)
    return text if ok and _same(back, data) else None


def _same(a: Any, b: Any) -> bool:
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


class _DumpingYAML:
    """Stands in for ``ruamel.yaml.YAML`` in rosbags' writer module: :func:`fast_dump` for
    a safe block-style dump, ruamel otherwise (and whenever :func:`fast_dump` declines)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._args = args
        self._kwargs = kwargs
        self.default_flow_style: Any = None

    def _ruamel(self) -> Any:
        yaml_ = _RUAMEL_YAML(*self._args, **self._kwargs)
        yaml_.default_flow_style = self.default_flow_style
        return yaml_

    def dump(self, data: Any, stream: Any) -> None:
        if not self._args and self._kwargs == {"typ": "safe"} and (
                self.default_flow_style is False):
            text = fast_dump(data)
            if text is not None:
                stream.write(text)
                return
        self._ruamel().dump(data, stream)

    def load(self, stream: Any) -> Any:
        return self._ruamel().load(stream)


@contextmanager
def fast_metadata_dump() -> Iterator[None]:
    """rosbags' writer writes ``metadata.yaml`` (its close) and the QoS profiles (adding a
    topic) through :func:`fast_dump` in this block."""
    module: Any = _rosbags_writer
    if not rosbags_internals.USABLE or module.YAML is not _RUAMEL_YAML:
        yield
        return
    module.YAML = _DumpingYAML
    try:
        yield
    finally:
        module.YAML = _RUAMEL_YAML
