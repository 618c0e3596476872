"""rosbag2 reading and writing of rclpy messages with the ``rosbags`` library (issue 7).

The project has one message codec: rclpy's message classes. Writing serialises them with
``rclpy.serialization.serialize_message`` (CDR) and stores the raw bytes with
``rosbags.rosbag2.Writer``; the connection's type name, message definition and RIHS01 hash
come from a rosbags typestore (ROS 2 Jazzy by default), so the bag is self-describing:
``ros2 bag``, Foxglove and rosbags read the definitions back without any build.
Reading yields ``(topic, stamp_ns, message)`` with rclpy messages obtained by
``rclpy.serialization.deserialize_message``; the message class is resolved from the type
name (``'sensor_msgs/msg/PointCloud2'`` -> ``sensor_msgs.msg.PointCloud2``).

Neither direction needs ``rclpy.init()`` (serialisation only loads the type support).

Custom record types (``msg/*.msg`` of this package) cannot be compiled into rclpy classes
here; register their definitions with :func:`register_msg_files` /
``BagWriter.register_msg_files`` and write them as rosbags typestore objects
(``BagWriter.write`` accepts those too) or as raw CDR bytes (``BagWriter.write_raw``).
When reading, such types are skipped (counted as unknown) unless ``rosbags_fallback=True``,
which decodes them with the definitions embedded in the bag.

Stamps: ``stamp_ns`` is the bag's log (receive) time [ns]. ``BagWriter.write`` defaults it
to the message's ``header.stamp``. The reader yields messages in log-time order (as the
storage indexes them; an unindexed, interrupted MCAP recording in file order) and reports log-time and header-stamp regressions per topic in
:class:`BagSummary`.
"""
from __future__ import annotations

import importlib
import logging
import re
import struct
from dataclasses import dataclass, field
import time
from pathlib import Path
from typing import Any, Iterable, Iterator, NamedTuple, Optional, Union

from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import ReaderError, WriterError
from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore

from mocap_nodes.core.types import stamp_to_ns
from mocap_nodes.core.errors import (InputValueError, MocapError, ParameterError,
                                     StampError)

__all__ = [
    "BagError",
    "BagMessage",
    "BagSummary",
    "BagWriter",
    "BagReader",
    "read_bag",
    "make_typestore",
    "register_msg_files",
    "msgtype_of",
    "resolve_msg_class",
]

_LOG = logging.getLogger(__name__)
# a library logger: silent unless the application configures logging (the tools print the
# summary's storage errors themselves; Python's last-resort handler printed them twice)
_LOG.addHandler(logging.NullHandler())
_TYPE_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*/(msg|srv|action)/[A-Za-z][A-Za-z0-9_]*$")
PathLike = Union[str, Path]


class BagError(MocapError, RuntimeError):
    """A bag cannot be opened, created or written."""


class BagMessage(NamedTuple):
    """One message read from a bag; unpacks as ``topic, stamp_ns, msg``."""
    topic: str
    stamp_ns: int  #: log (receive) time of the bag record [ns]
    msg: Any       #: rclpy message instance (or a rosbags object with rosbags_fallback)


# ----------------------------------------------------------------------------- types
def make_typestore(store: Stores = Stores.ROS2_JAZZY, msg_files: Iterable[PathLike] = ()):
    """A fresh rosbags typestore (``store``, default ROS 2 Jazzy) plus ``msg_files``."""
    ts = get_typestore(store)
    if msg_files:
        register_msg_files(ts, msg_files)
    return ts


def _msgtype_from_path(path: Path, package: Optional[str]) -> str:
    pkg = package
    if pkg is None:
        # <pkg>/msg/Name.msg -> pkg
        if path.parent.name != "msg" or not path.parent.parent.name:
            raise ParameterError(f"cannot infer the package of {path}; pass package=")
        pkg = path.parent.parent.name
    return f"{pkg}/msg/{path.stem}"


def register_msg_files(typestore, msg_files: Iterable[PathLike],
                       package: Optional[str] = "mocap_nodes") -> list[str]:
    """Register ``.msg`` definitions in ``typestore``; returns the registered type names.

    Each file ``Name.msg`` becomes ``<package>/msg/Name`` (default package
    ``'mocap_nodes'``, right for this repository's ``msg/`` folder); ``package=None`` infers
    the package from the path ``<pkg>/msg/Name.msg``. A directory
    in ``msg_files`` means all ``*.msg`` in it. Field types referring to other custom types
    must be registered in the same call (they are registered together).
    """
    paths: list[Path] = []
    for p in msg_files:
        p = Path(p)
        if p.is_dir():
            paths.extend(sorted(p.glob("*.msg")))
        elif p.is_file():
            paths.append(p)
        else:
            raise ParameterError(f"message definition file {p} does not exist")
    types: dict = {}
    for p in paths:
        name = _msgtype_from_path(p, package)
        try:
            types.update(get_types_from_msg(p.read_text(), name))
        except Exception as exc:  # rosbags parser errors have several types
            raise ParameterError(f"cannot parse message definition {p}: {exc}") from exc
    try:
        typestore.register(types)
    except TypesysError as exc:
        raise ParameterError(f"cannot register message definitions: {exc}") from exc
    return sorted(types)


def msgtype_of(msg: Any) -> str:
    """ROS type name of an rclpy message instance/class (``'sensor_msgs/msg/Image'``) or of
    a rosbags typestore object (its ``__msgtype__``)."""
    if hasattr(msg, "__msgtype__"):
        return str(msg.__msgtype__)
    cls = msg if isinstance(msg, type) else type(msg)
    parts = cls.__module__.split(".")
    if len(parts) < 2 or parts[1] not in ("msg", "srv", "action") or not hasattr(
            cls, "_TYPE_SUPPORT"):
        raise InputValueError(f"{cls.__module__}.{cls.__name__} is not a ROS message class")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


_CLASS_CACHE: dict[str, Any] = {}


def resolve_msg_class(msgtype: str):
    """The rclpy message class of a type name ('sensor_msgs/msg/PointCloud2'), or None
    when the type name is malformed or its Python package is not installed."""
    if msgtype in _CLASS_CACHE:
        return _CLASS_CACHE[msgtype]
    cls = None
    if _TYPE_RE.match(msgtype):
        pkg, kind, name = msgtype.split("/")
        try:
            cls = getattr(importlib.import_module(f"{pkg}.{kind}"), name, None)
        except ImportError:
            cls = None
    _CLASS_CACHE[msgtype] = cls
    return cls


# ----------------------------------------------------------------------------- writing
_STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}


#: [s] wall time / [bytes] written between the writer's flushes to disk (:meth:`BagWriter.flush`).
FLUSH_PERIOD_S = 1.0
FLUSH_BYTES = 256 * 1024


class BagWriter:
    """Write rclpy messages to a new rosbag2 folder (context manager).

    >>> with BagWriter("out_bag") as bag:                       # doctest: +SKIP
    ...     bag.write("/camera/camera_info", info)              # stamp = info.header.stamp
    ...     bag.write("/humans/bodies/abcde/urdf", String(data=urdf), stamp_ns=t)

    ``storage``: ``'mcap'`` (default; Foxglove-friendly, one ``.mcap`` file in the folder)
    or ``'sqlite3'``. ``path`` must not exist yet. ``typestore`` (default
    :func:`make_typestore`) supplies the message definitions; ``msg_files`` are extra
    ``.msg`` definitions registered into it as ``mocap_nodes/msg/<Name>`` (other packages:
    :meth:`register_msg_files` with ``package=``). One topic has one type.
    """

    def __init__(self, path: PathLike, storage: str = "mcap", *, typestore=None,
                 msg_files: Iterable[PathLike] = (), version: int = 9,
                 flush_period_s: float = FLUSH_PERIOD_S) -> None:
        if storage not in _STORAGES:
            raise ParameterError(f"storage must be one of {sorted(_STORAGES)}, got {storage!r}")
        self.path = Path(path)
        self.storage = storage
        self.typestore = typestore if typestore is not None else make_typestore()
        if msg_files:
            register_msg_files(self.typestore, msg_files)
        try:
            self._writer = Writer(self.path, version=version, storage_plugin=_STORAGES[storage])
        except WriterError as exc:
            raise BagError(f"cannot create bag {self.path}: {exc}") from exc
        self._connections: dict[str, Any] = {}
        self._open = False
        self.counts: dict[str, int] = {}
        self.flush_period_s = float(flush_period_s)
        self._last_flush = time.monotonic()
        self._unflushed_bytes = 0

    def register_msg_files(self, msg_files: Iterable[PathLike],
                           package: Optional[str] = "mocap_nodes") -> list[str]:
        """Register extra ``.msg`` definitions (see :func:`register_msg_files`)."""
        return register_msg_files(self.typestore, msg_files, package)

    # context management
    def open(self) -> "BagWriter":
        if not self._open:
            try:
                self._writer.open()
            except (WriterError, OSError) as exc:
                raise BagError(f"cannot create bag {self.path}: {exc}") from exc
            self._open = True
        return self

    def close(self) -> None:
        """Finish the bag (writes the index / metadata.yaml)."""
        if self._open:
            self._open = False
            self._writer.close()

    def __enter__(self) -> "BagWriter":
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    # writing
    def _connection(self, topic: str, msgtype: str):
        conn = self._connections.get(topic)
        if conn is not None:
            if conn.msgtype != msgtype:
                raise InputValueError(f"topic {topic!r} already has type {conn.msgtype}, "
                                      f"got {msgtype}")
            return conn
        if msgtype not in self.typestore.fielddefs:
            raise ParameterError(
                f"no message definition for {msgtype!r} in the typestore; register its "
                ".msg file (BagWriter(..., msg_files=[...]) or register_msg_files)")
        try:
            conn = self._writer.add_connection(topic, msgtype, typestore=self.typestore)
        except (WriterError, TypesysError) as exc:
            raise BagError(f"cannot add topic {topic!r} ({msgtype}): {exc}") from exc
        self._connections[topic] = conn
        self.counts[topic] = 0
        return conn

    def write_raw(self, topic: str, msgtype: str, data: bytes, stamp_ns: int) -> None:
        """Write already-serialised CDR bytes ``data`` of type ``msgtype`` at ``stamp_ns``."""
        if not self._open:
            raise BagError("BagWriter is not open (use it as a context manager)")
        stamp = int(stamp_ns)
        if stamp < 0:
            raise StampError(f"stamp_ns must be >= 0, got {stamp}")
        conn = self._connection(topic, msgtype)
        self._writer.write(conn, stamp, bytes(data))
        self.counts[topic] += 1
        self._unflushed_bytes += len(data)
        if self._unflushed_bytes >= FLUSH_BYTES or time.monotonic() - self._last_flush >= self.flush_period_s:
            self.flush()

    def flush(self) -> None:
        """Put what was written so far on disk (MCAP: close the pending chunk; sqlite3:
        commit), so that a run that dies later (full disk, a kill) leaves it readable. Done
        by the writes themselves every ``flush_period_s`` of wall time or FLUSH_BYTES."""
        self._last_flush = time.monotonic()
        self._unflushed_bytes = 0
        st = getattr(self._writer, "storage", None)
        try:
            if hasattr(st, "close_chunk"):               # rosbags McapWriter
                if st.chunk.bio.tell():
                    st.close_chunk()
                st.bio.flush()
            elif hasattr(st, "conn"):                    # rosbags Sqlite3Writer
                st.conn.commit()
        except OSError as exc:
            raise BagError(f"cannot write bag {self.path}: {exc}") from exc

    def write(self, topic: str, msg: Any, stamp_ns: Optional[int] = None) -> None:
        """Serialise and write ``msg`` on ``topic`` at log time ``stamp_ns`` [ns].

        ``msg`` is an rclpy message (serialised with rclpy) or a rosbags typestore object
        (serialised by the typestore; for the custom types). ``stamp_ns`` defaults to
        ``msg.header.stamp``; a message without a header needs it explicitly.
        """
        if stamp_ns is None:
            header = getattr(msg, "header", None)
            st = getattr(header, "stamp", None)
            if st is None:
                raise StampError(f"{type(msg).__name__} has no header: pass stamp_ns")
            stamp_ns = stamp_to_ns(st)
        msgtype = msgtype_of(msg)
        if hasattr(msg, "__msgtype__"):
            data = self.typestore.serialize_cdr(msg, msgtype)
        else:
            data = serialize_message(msg)
        self.write_raw(topic, msgtype, data, stamp_ns)


# ----------------------------------------------------------------------------- reading
@dataclass
class BagSummary:
    """What a read pass saw. Counts are per topic; problems are reported, not raised."""
    path: str = ""
    storage: str = ""
    read: dict[str, int] = field(default_factory=dict)            #: messages yielded
    skipped_corrupt: dict[str, int] = field(default_factory=dict)  #: undecodable records
    skipped_unknown_type: dict[str, int] = field(default_factory=dict)  #: no message class
    unknown_types: dict[str, str] = field(default_factory=dict)    #: topic -> type name
    nonmonotonic_log: dict[str, int] = field(default_factory=dict)     #: log time went back
    nonmonotonic_header: dict[str, int] = field(default_factory=dict)  #: header.stamp went back
    errors: list[str] = field(default_factory=list)  #: storage-level errors (reading stopped)
    first_stamp_ns: Optional[int] = None
    last_stamp_ns: Optional[int] = None

    @property
    def total_read(self) -> int:
        return sum(self.read.values())

    @property
    def total_skipped(self) -> int:
        return sum(self.skipped_corrupt.values()) + sum(self.skipped_unknown_type.values())

    @property
    def ok(self) -> bool:
        """True when nothing was skipped, no stamp went back and no storage error occurred."""
        return not (self.total_skipped or self.errors or any(self.nonmonotonic_log.values())
                    or any(self.nonmonotonic_header.values()))

    def as_dict(self) -> dict:
        """JSON-ready dictionary."""
        return {"path": self.path, "storage": self.storage, "read": dict(self.read),
                "skipped_corrupt": dict(self.skipped_corrupt),
                "skipped_unknown_type": dict(self.skipped_unknown_type),
                "unknown_types": dict(self.unknown_types),
                "nonmonotonic_log": dict(self.nonmonotonic_log),
                "nonmonotonic_header": dict(self.nonmonotonic_header),
                "errors": list(self.errors), "first_stamp_ns": self.first_stamp_ns,
                "last_stamp_ns": self.last_stamp_ns}


def _inc(d: dict, k: str) -> None:
    d[k] = d.get(k, 0) + 1


def _header_ns(msg) -> Optional[int]:
    st = getattr(getattr(msg, "header", None), "stamp", None)
    if st is None:
        return None
    try:
        return stamp_to_ns(st)
    except (AttributeError, TypeError, ValueError):
        return None


_MCAP_MAGIC = b"\x89MCAP0\r\n"


class _UnindexedConnection(NamedTuple):
    """An MCAP channel as the reader's decode loop needs it (like a rosbags Connection)."""
    id: int
    topic: str
    msgtype: str
    msgdef: Any  #: ``.data``: the embedded message definition text


#: what a damaged bag makes the storage readers raise (rosbags, the mcap library, struct
#: unpacking of a cut record, an absurd length field)
_OPEN_ERRORS = (ReaderError, OSError, KeyError, ValueError, IndexError, EOFError, struct.error, OverflowError,
                MemoryError)  # MemoryError: a garbage length field, not a full memory


def _unindexed_records(mcap_file: Path, errors: Optional[list] = None):
    """MCAP records of a file read front to back with the ``mcap`` library (chunk CRCs
    checked where written); a truncated or damaged end stops the read (noted in
    ``errors``)."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader
    with open(mcap_file, "rb") as fh:
        try:
            yield from StreamReader(fh, validate_crcs=True).records
        except (McapError, *_OPEN_ERRORS) as exc:
            if errors is not None:
                errors.append(f"{mcap_file.name}: reading stopped at byte {fh.tell()}: "
                              f"{type(exc).__name__} {exc}".rstrip())


def _unindexed_connections(mcap_file: Path) -> list[_UnindexedConnection]:
    return [c for c, _, _ in _unindexed_messages(mcap_file, None, connections_only=True)]


def _unindexed_messages(mcap_file: Path, errors: Optional[list], connections_only: bool = False):
    """``(connection, log time [ns], raw CDR)`` of an MCAP file in file order; with
    ``connections_only`` one ``(connection, None, None)`` per channel instead."""
    from mcap.records import Channel, Message, Schema
    schemas: dict[int, Schema] = {}
    conns: dict[int, _UnindexedConnection] = {}
    for rec in _unindexed_records(mcap_file, errors):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            schema = schemas.get(rec.schema_id)
            text = bytes(schema.data).decode("utf-8", "replace") if schema is not None else ""
            conns[rec.id] = _UnindexedConnection(rec.id, rec.topic, schema.name if schema else "",
                                                 type("MsgDef", (), {"data": text})())
            if connections_only:
                yield conns[rec.id], None, None
        elif isinstance(rec, Message) and not connections_only:
            conn = conns.get(rec.channel_id)
            if conn is not None:
                yield conn, int(rec.log_time), rec.data


class BagReader:
    """Read a bag as ``(topic, stamp_ns, msg)`` with a :class:`BagSummary`.

    ``path``: a rosbag2 folder (MCAP or sqlite3 storage, with metadata.yaml) or a single
    ``.mcap`` / ``.db3`` file. ``topics``: only these topics (None = all).
    ``rosbags_fallback``: decode types without an rclpy class with the bag's embedded
    definitions (rosbags objects) instead of skipping them.

    Tolerance: a record that does not deserialise is skipped and counted in
    ``summary.skipped_corrupt``; a type with no message class in
    ``summary.skipped_unknown_type``; a storage error mid-file ends the iteration and is
    recorded in ``summary.errors``. A single MCAP file that the indexed reader cannot open
    (an interrupted recording: no summary / footer, or its folder has no metadata.yaml) is
    read front to back up to its last complete chunk instead (``summary.storage`` "mcap
    (unindexed)", the reason in ``summary.errors``). Opening a missing/unreadable bag raises
    :class:`BagError`. Iterating again reads the bag again (the summary is reset).
    """

    def __init__(self, path: PathLike, topics: Optional[Iterable[str]] = None, *,
                 rosbags_fallback: bool = False) -> None:
        self.path = Path(path)
        self.topics = None if topics is None else set(topics)
        self.rosbags_fallback = bool(rosbags_fallback)
        self.summary = BagSummary(path=str(self.path))
        self._open_error = ""
        if not self.path.exists():
            raise BagError(f"bag {self.path} does not exist")

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        return None

    def _open_reader(self) -> Reader:
        try:
            reader = Reader(self.path)
            reader.open()
        except _OPEN_ERRORS as exc:
            db3 = sorted(self.path.glob("*.db3")) if self.path.is_dir() else []
            if len(db3) == 1 and not (self.path / "metadata.yaml").exists():
                # a sqlite3 bag folder without metadata.yaml (a recording that died): its
                # one database file alone holds what was committed
                try:
                    reader = Reader(db3[0])
                    reader.open()
                except _OPEN_ERRORS:
                    pass
                else:
                    self._open_error = (f"cannot open bag {self.path}: {exc or type(exc).__name__} "
                                        f"-> read {db3[0].name} alone")
                    return reader
            raise BagError(f"cannot open bag {self.path}: {exc or type(exc).__name__}") from exc
        return reader

    def _mcap_file(self) -> Optional[Path]:
        """The bag's single MCAP file, or None (sqlite3, several files)."""
        if self.path.is_file():
            return self.path if self.path.suffix == ".mcap" else None
        files = sorted(self.path.glob("*.mcap")) if self.path.is_dir() else []
        return files[0] if len(files) == 1 else None

    def _open_or_recover(self):
        """``(rosbags Reader, None)``, or ``(None, mcap file)`` when rosbags cannot open the
        bag but it is one MCAP file that starts like one: an interrupted recording (no
        summary / footer, or no metadata.yaml), read sequentially instead. Raises BagError."""
        try:
            return self._open_reader(), None
        except BagError as exc:
            f = self._mcap_file()
            try:
                with open(f, "rb") as fh:
                    starts_like_mcap = fh.read(8) == _MCAP_MAGIC
            except (OSError, TypeError):  # TypeError: no single MCAP file (f is None)
                starts_like_mcap = False
            if not starts_like_mcap:
                raise
            self._open_error = str(exc)
            return None, f

    def topic_types(self) -> dict[str, str]:
        """``{topic: msgtype}`` of the bag's connections (see :meth:`connection_types` for a
        topic recorded with more than one type)."""
        return dict(self.connection_types())

    @property
    def open_errors(self) -> list[str]:
        """Why the indexed reader could not open the bag (then read in file order), if so."""
        return [self._open_error] if self._open_error else []

    def connection_types(self) -> list[tuple[str, str]]:
        """``(topic, msgtype)`` of every connection of the bag, in its order."""
        reader, mcap_file = self._open_or_recover()
        if reader is None:
            return [(c.topic, c.msgtype) for c in _unindexed_connections(mcap_file)]
        try:
            return [(c.topic, c.msgtype) for c in reader.connections]
        finally:
            reader.close()

    def _indexed(self, reader) -> Iterator[tuple]:
        """``(connection, log time [ns], raw CDR)`` in log-time order from rosbags."""
        s = self.summary
        storage = type(reader.storage).__name__
        if storage == "DirectoryReader":
            storages = {type(x).__name__ for x in getattr(reader.storage, "storages", [])}
            storage = ",".join(sorted(storages)) or storage
        s.storage = {"McapReader": "mcap", "Sqlite3Reader": "sqlite3"}.get(storage, storage)
        conns = [c for c in reader.connections if self.topics is None or c.topic in self.topics]
        if not conns:
            return
        mcap_file = self._mcap_file()
        seen: set = set()  # (topic, log time) yielded, for the recovery below
        it = reader.messages(connections=conns)
        while True:
            try:
                conn, stamp, raw = next(it)
            except StopIteration:
                break
            except _OPEN_ERRORS as exc:
                s.errors.append(f"storage error, indexed reading stopped: {exc or type(exc).__name__}")
                _LOG.warning("bag %s: %s", self.path, s.errors[-1])
                if mcap_file is not None:
                    # one MCAP file: read on in file order up to the damage, for what the index
                    # reader did not reach (the records before a broken one are intact)
                    for conn, stamp, raw in _unindexed_messages(mcap_file, s.errors):
                        if (self.topics is None or conn.topic in self.topics) and (conn.topic, stamp) not in seen:
                            seen.add((conn.topic, stamp))
                            yield conn, stamp, raw
                break
            if mcap_file is not None:
                seen.add((conn.topic, stamp))
            yield conn, stamp, raw
        self._expected = {}
        for c in conns:
            self._expected[c.topic] = self._expected.get(c.topic, 0) + int(getattr(c, "msgcount", 0) or 0)

    def _unindexed(self, mcap_file: Path) -> Iterator[tuple]:
        """The same from an MCAP file without summary, in file order, up to where it ends
        (an interrupted recording loses its last, unfinished chunk)."""
        s = self.summary
        s.storage = "mcap (unindexed)"
        s.errors.append(f"{self._open_error} -> read {mcap_file.name} in file order up to its last "
                        "complete record (an interrupted recording?)")
        _LOG.warning("bag %s: %s", self.path, s.errors[-1])
        for conn, stamp, raw in _unindexed_messages(mcap_file, s.errors):
            if self.topics is None or conn.topic in self.topics:
                yield conn, stamp, raw

    def __iter__(self) -> Iterator[BagMessage]:
        s = self.summary
        s.__dict__.update(BagSummary(path=str(self.path)).__dict__)  # reset in place
        reader, mcap_file = self._open_or_recover()
        if reader is not None and self._open_error:
            s.errors.append(self._open_error)  # opened another way (a sqlite3 file without metadata.yaml)
        self._expected = {}
        records = self._indexed(reader) if reader is not None else self._unindexed(mcap_file)
        try:
            fallback_ts = None
            decoders: dict[tuple, Any] = {}
            last_log: dict[str, int] = {}
            last_hdr: dict[str, int] = {}
            for conn, stamp, raw in records:
                topic = conn.topic
                key = (conn.id, topic)
                if key not in decoders:
                    cls = resolve_msg_class(conn.msgtype)
                    if cls is None and self.rosbags_fallback:
                        if fallback_ts is None:
                            fallback_ts = make_typestore()
                        if self._register_embedded(fallback_ts, conn):
                            cls = ("rosbags", conn.msgtype)
                    decoders[key] = cls
                if topic in last_log and stamp < last_log[topic]:
                    _inc(s.nonmonotonic_log, topic)
                last_log[topic] = stamp
                cls = decoders[key]
                if cls is None:
                    _inc(s.skipped_unknown_type, topic)
                    s.unknown_types[topic] = conn.msgtype
                    continue
                try:
                    if isinstance(cls, tuple):
                        msg = fallback_ts.deserialize_cdr(bytes(raw), cls[1])
                    else:
                        msg = deserialize_message(bytes(raw), cls)
                except Exception as exc:  # rclpy raises RMWError/RuntimeError/...
                    _inc(s.skipped_corrupt, topic)
                    _LOG.debug("bag %s: skipped corrupt message on %s at %d: %s",
                               self.path, topic, stamp, exc)
                    continue
                hdr = _header_ns(msg)
                if hdr is not None:
                    if topic in last_hdr and hdr < last_hdr[topic]:
                        _inc(s.nonmonotonic_header, topic)
                    last_hdr[topic] = hdr
                _inc(s.read, topic)
                if s.first_stamp_ns is None:
                    s.first_stamp_ns = stamp
                s.last_stamp_ns = stamp
                yield BagMessage(topic, int(stamp), msg)
            self._check_counts()
        finally:
            records.close()
            if reader is not None:
                reader.close()

    def _check_counts(self) -> None:
        """After a complete pass: every topic must have given as many records (read or
        skipped) as the bag's index lists; a shortfall is a storage error (rosbags stops
        without one at some damaged records)."""
        s = self.summary
        for topic, n in sorted(getattr(self, "_expected", {}).items()):
            got = s.read.get(topic, 0) + s.skipped_corrupt.get(topic, 0) + s.skipped_unknown_type.get(topic, 0)
            if got < n:
                s.errors.append(f"{topic}: {got} of the {n} messages the bag's index lists were read "
                                "(damaged storage?)")
                _LOG.warning("bag %s: %s", self.path, s.errors[-1])

    @staticmethod
    def _register_embedded(typestore, conn) -> bool:
        """Register the definition embedded in the bag for ``conn``; False if impossible."""
        if conn.msgtype in typestore.fielddefs:
            return True
        text = getattr(getattr(conn, "msgdef", None), "data", "") or ""
        if not text:
            return False
        try:
            # a ros2msg definition: the type's text, then "MSG: pkg/Type" sections of the
            # types it uses; rosbags' parser reads the whole concatenation
            types = get_types_from_msg(text, conn.msgtype)
            typestore.register({k: v for k, v in types.items()
                                if k not in typestore.fielddefs})
            return True
        except Exception as exc:
            _LOG.debug("cannot register embedded definition of %s: %s", conn.msgtype, exc)
            return False


def read_bag(path: PathLike, topics: Optional[Iterable[str]] = None, *,
             summary: Optional[BagSummary] = None,
             rosbags_fallback: bool = False) -> Iterator[BagMessage]:
    """Generator of ``(topic, stamp_ns, msg)`` from a bag (see :class:`BagReader`).

    Pass a :class:`BagSummary` as ``summary`` to receive the read report (it is reset and
    then updated in place while reading; complete once the generator is exhausted).
    """
    reader = BagReader(path, topics, rosbags_fallback=rosbags_fallback)
    if summary is not None:
        reader.summary = summary
    yield from reader
