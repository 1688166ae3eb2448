"""Write a new rosbag2 (MCAP by default, or sqlite3) that any ROS 2 tool can read.

Messages are serialized with the rosbags typestore (ROS 2 Jazzy standard types, plus any
type registered from an input bag's own definitions, e.g. ``can_msgs/msg/Frame``).  rclpy
messages are accepted too and serialized with ``rclpy.serialization`` (imported only then).

A recording must survive the replay failing half-way: :meth:`BagWriter.close` always writes
the index and ``metadata.yaml`` — the context manager closes (never aborts) on an exception —
and a sqlite3 bag is committed every few thousand messages so even a killed process leaves
the messages up to the last commit.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from ..errors import BagError

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
#: a sqlite3 bag is committed this often (messages), bounding what a kill can lose
_SQLITE_COMMIT_EVERY = 5000


class BagWriter:
    """A rosbag2 being written at ``path`` (a directory that must not exist yet)."""

    def __init__(self, path: str | Path, *, storage: str = "mcap",
                 typestore: Typestore | None = None,
                 custom_data: Mapping[str, str] | None = None) -> None:
        if storage not in STORAGES:
            raise BagError(f"unknown storage {storage!r}; use one of {sorted(STORAGES)}")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path} exists already; choose another output or remove it")
        self.storage = storage
        self.typestore = typestore if typestore is not None else get_typestore(Stores.ROS2_JAZZY)
        self._custom = dict(custom_data or {})
        self._writer: Writer | None = None
        self._conns: dict[str, Connection] = {}
        self._types: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self._since_commit = 0
        self._closed = False

    def __enter__(self) -> BagWriter:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    def open(self) -> None:
        writer = Writer(self.path, version=9, storage_plugin=STORAGES[self.storage])
        for k, v in self._custom.items():
            writer.set_custom_data(k, v)
        try:
            writer.open()
        except Exception as exc:  # rosbags WriterError, OSError
            raise BagError(f"cannot create bag {self.path}: {exc}") from exc
        self._writer = writer

    def set_custom_data(self, key: str, value: str) -> None:
        """Free-form key/value stored in metadata.yaml (replay settings, issues...)."""
        self._custom[key] = value
        if self._writer is not None:
            self._writer.set_custom_data(key, value)

    def add_topic(self, topic: str, msgtype: str, *, msgdef: str | None = None,
                  rihs01: str | None = None) -> None:
        """Declare a topic (idempotent).  Without ``msgdef`` the definition comes from the
        typestore, so the bag carries the full definition of every type it holds."""
        w = self._require_open()
        if topic in self._conns:
            if self._types[topic] != msgtype:
                raise BagError(f"{self.path}: topic {topic} already has type "
                               f"{self._types[topic]}, not {msgtype}")
            return
        try:
            if msgdef is not None and rihs01:
                conn = w.add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs01)
            else:
                conn = w.add_connection(topic, msgtype, typestore=self.typestore)
        except Exception as exc:  # WriterError, unknown type in the store
            raise BagError(f"{self.path}: cannot add topic {topic} ({msgtype}): {exc}") from exc
        self._conns[topic] = conn
        self._types[topic] = msgtype
        self.counts[topic] = 0

    def write(self, topic: str, t_ns: int, msg: Any) -> None:
        """Serialize ``msg`` (a rosbags or rclpy message) and write it at ``t_ns``."""
        msgtype = getattr(msg, "__msgtype__", None)
        if isinstance(msgtype, str):
            if topic not in self._conns:
                self.add_topic(topic, msgtype)
            data = bytes(self.typestore.serialize_cdr(msg, msgtype))
        else:
            from rclpy.serialization import serialize_message

            if topic not in self._conns:
                raise BagError(f"{self.path}: declare {topic} with add_topic before writing "
                               f"rclpy messages to it")
            data = serialize_message(msg)
        self.write_raw(topic, t_ns, data)

    def write_raw(self, topic: str, t_ns: int, data: bytes) -> None:
        """Write already-serialized CDR bytes on a declared topic."""
        w = self._require_open()
        conn = self._conns.get(topic)
        if conn is None:
            raise BagError(f"{self.path}: topic {topic} was not declared")
        try:
            w.write(conn, int(t_ns), data)
        except Exception as exc:  # WriterError, sqlite3.Error, OSError (disk full)
            raise BagError(f"{self.path}: cannot write to {topic}: {exc}") from exc
        self.counts[topic] += 1
        self._since_commit += 1
        if self.storage == "sqlite3" and self._since_commit >= _SQLITE_COMMIT_EVERY:
            self._commit()

    def _commit(self) -> None:
        # rosbags keeps one sqlite3 transaction for the whole bag; commit it in pieces.
        storage = getattr(self._writer, "storage", None)
        conn = getattr(storage, "conn", None)
        if conn is not None:
            conn.commit()
        self._since_commit = 0

    def close(self) -> None:
        """Write the index and metadata.yaml.  Safe to call twice and after a failure."""
        w, self._writer = self._writer, None
        if w is None or self._closed:
            return
        self._closed = True
        try:
            w.close()
        except Exception as exc:
            raise BagError(f"{self.path}: cannot finish the bag: {exc}") from exc

    def _require_open(self) -> Writer:
        if self._writer is None:
            raise BagError(f"{self.path}: bag is not open for writing")
        return self._writer
