"""Start-up: a typestore that generates a type's message code when it is first used.

rosbags' ``Typestore.get_msgdef`` generates twelve functions per message type (CDR
little/big-endian (de)serializers and size, the ROS 1 ones, the CDR↔ROS 1 converters),
each a ``compile`` + ``exec`` of ~0.2-0.3 ms on this machine.  A replay serializes ~13 types
once (the output templates) and deserializes a few (the first messages of its inputs): the
code it calls is a third of what rosbags generates, and a quarter of the ~50 ms that all of
it takes.  Here the ``Msgdef`` is built by the same generators, with every function
generated on its first call (by the same generator, so it is the same code); a function
then replaces its stand-in in the ``Msgdef``, so later calls go straight to it.  The static
sizes (``size_cdr``, ``size_ros1``) are computed at once, as rosbags does, since other
types' generated code reads them: their generators run then, with the compilation of the
size functions deferred (the same lines, compiled on first call).

rosbags 0.11.9 internals (``Typestore.cache``, the ``rosbags.serde`` generators and their
``compile_lines``); test_typestore_lazy checks the results against a plain typestore.
"""

from __future__ import annotations

import types
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from rosbags.interfaces import Msgdef
from rosbags.serde import cdr as _cdr
from rosbags.serde import ros1 as _ros1
from rosbags.serde.cdr import (
    generate_deserialize_cdr,
    generate_getsize_cdr,
    generate_serialize_cdr,
)
from rosbags.serde.ros1 import (
    generate_cdr_to_ros1,
    generate_deserialize_ros1,
    generate_getsize_ros1,
    generate_ros1_to_cdr,
    generate_serialize_ros1,
)
from rosbags.serde.utils import compile_lines
from rosbags.typesys.base import normalize_fieldname
from rosbags.typesys.store import Typestore

from . import rosbags_internals

_MARK = "_wpm_lazy_msgdefs"


class _Deferred:
    """A generated function, generated on its first call; it then takes the stand-in's
    place in its ``Msgdef`` (:meth:`bind`)."""

    __slots__ = ("_field", "_fn", "_make", "_owner")

    def __init__(self, make: Callable[[], Callable[..., Any]]) -> None:
        self._make: Callable[[], Callable[..., Any]] | None = make
        self._fn: Callable[..., Any] | None = None
        self._owner: Msgdef[object] | None = None
        self._field = ""

    def bind(self, owner: Msgdef[object], field: str) -> None:
        self._owner, self._field = owner, field

    def __call__(self, *args: Any) -> Any:
        fn = self._fn
        if fn is None:
            assert self._make is not None
            fn = self._fn = self._make()
            self._make = None
            if self._owner is not None:
                # (Msgdef is a frozen dataclass: the one field set as its constructor would)
                object.__setattr__(self._owner, self._field, fn)
                self._owner = None
        return fn(*args)


class _LinesModule:
    """What ``compile_lines`` returns while the sizes are generated: its functions are
    compiled from the same lines when first called."""

    __slots__ = ("_lines",)

    def __init__(self, lines: list[str]) -> None:
        self._lines = lines

    def __getattr__(self, name: str) -> _Deferred:
        lines = self._lines
        return _Deferred(lambda: getattr(compile_lines(lines), name))


#: the generator modules whose ``compile_lines`` is replaced (typed Any: a private name)
_GENERATORS: tuple[Any, ...] = (_cdr, _ros1)


@contextmanager
def _compile_later() -> Iterator[None]:
    """The serde generators' ``compile_lines`` defers the compilation in this block
    (nested blocks: a type's size generator asks for the sizes of its fields' types)."""
    saved = [m.compile_lines for m in _GENERATORS]
    for m in _GENERATORS:
        m.compile_lines = _LinesModule
    try:
        yield
    finally:
        for m, fn in zip(_GENERATORS, saved, strict=True):
            m.compile_lines = fn


#: the Msgdef fields that hold generated functions
_FUNCTIONS = ("getsize_cdr", "serialize_cdr_le", "serialize_cdr_be", "deserialize_cdr_le",
              "deserialize_cdr_be", "getsize_ros1", "serialize_ros1", "deserialize_ros1",
              "getsize_ros1_to_cdr", "ros1_to_cdr", "getsize_cdr_to_ros1", "cdr_to_ros1")


def _get_msgdef(store: Typestore, typename: str) -> Msgdef[object]:
    """``Typestore.get_msgdef`` (rosbags 0.11.9) with the functions deferred."""
    cache = store.cache
    found = cache.get(typename)
    if found is not None:
        return found
    entries = [(normalize_fieldname(name), desc) for name, desc in store.fielddefs[typename][1]]
    with _compile_later():
        getsize_cdr, size_cdr = generate_getsize_cdr(entries, store)
        getsize_ros1, size_ros1 = generate_getsize_ros1(entries, store)

    def later(make: Callable[[], Any]) -> Any:
        return _Deferred(make)

    msgdef: Msgdef[object] = Msgdef(
        typename,
        entries,
        store.types[typename],
        size_cdr,
        getsize_cdr,
        later(lambda: generate_serialize_cdr(entries, store, "le")),
        later(lambda: generate_serialize_cdr(entries, store, "be")),
        later(lambda: generate_deserialize_cdr(entries, store, "le")),
        later(lambda: generate_deserialize_cdr(entries, store, "be")),
        size_ros1,
        getsize_ros1,
        later(lambda: generate_serialize_ros1(entries, store)),
        later(lambda: generate_deserialize_ros1(entries, store)),
        later(lambda: generate_ros1_to_cdr(entries, typename, store, copy=False)),
        later(lambda: generate_ros1_to_cdr(entries, typename, store, copy=True)),
        later(lambda: generate_cdr_to_ros1(entries, typename, store, copy=False)),
        later(lambda: generate_cdr_to_ros1(entries, typename, store, copy=True)),
    )
    for field in _FUNCTIONS:
        fn = getattr(msgdef, field)
        if isinstance(fn, _Deferred):
            fn.bind(msgdef, field)
    cache[typename] = msgdef
    return msgdef


def make_lazy(store: Typestore) -> Typestore:
    """Make ``store`` generate message code as described above (idempotent); returns it."""
    if not rosbags_internals.USABLE:  # another release: its own get_msgdef, as it is
        return store
    if not getattr(store, _MARK, False) and isinstance(getattr(store, "cache", None), dict):
        store.get_msgdef = types.MethodType(_get_msgdef, store)  # type: ignore[method-assign]
        setattr(store, _MARK, True)
    return store
