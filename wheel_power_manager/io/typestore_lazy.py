"""Start-up: a typestore that generates a type's CDR (little-endian) code when first used
and the rest of rosbags' per-type code only if it is ever called.

rosbags' ``Typestore.get_msgdef`` generates twelve functions per message type (CDR
little/big-endian (de)serializers, the ROS 1 ones, the CDR↔ROS 1 converters), each a
``compile`` + ``exec`` of ~0.3 ms on this machine.  A replay serializes ~13 types once and
deserializes a few: ~50 ms of start-up for code of which a third is used.  Here the
``Msgdef`` is built by the same generators, with the big-endian and ROS 1 entries deferred:
each is generated on its first call (by the same generator, so it is the same code).  The
static sizes (``size_cdr``, ``size_ros1``) are computed at once, as rosbags does, since
other types' generated code reads them.

rosbags 0.11.9 internals (``Typestore.cache``, the ``rosbags.serde`` generators);
test_typestore_lazy checks the results against a plain typestore.
"""

from __future__ import annotations

import types
from collections.abc import Callable
from typing import Any

from rosbags.interfaces import Msgdef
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
from rosbags.typesys.base import normalize_fieldname
from rosbags.typesys.store import Typestore

from . import rosbags_internals

_MARK = "_wpm_lazy_msgdefs"


class _Deferred:
    """A generated function, generated on its first call."""

    __slots__ = ("_fn", "_make")

    def __init__(self, make: Callable[[], Callable[..., Any]]) -> None:
        self._make: Callable[[], Callable[..., Any]] | None = make
        self._fn: Callable[..., Any] | None = None

    def __call__(self, *args: Any) -> Any:
        fn = self._fn
        if fn is None:
            assert self._make is not None
            fn = self._fn = self._make()
            self._make = None
        return fn(*args)


def _get_msgdef(store: Typestore, typename: str) -> Msgdef[object]:
    """``Typestore.get_msgdef`` (rosbags 0.11.9) with the unused entries deferred."""
    cache = store.cache
    found = cache.get(typename)
    if found is not None:
        return found
    entries = [(normalize_fieldname(name), desc) for name, desc in store.fielddefs[typename][1]]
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
        generate_serialize_cdr(entries, store, "le"),
        later(lambda: generate_serialize_cdr(entries, store, "be")),
        generate_deserialize_cdr(entries, store, "le"),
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
