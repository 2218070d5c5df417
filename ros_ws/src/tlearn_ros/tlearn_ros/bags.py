"""Bags of tlearn runs: a rosbag2 bag (MCAP or sqlite3 storage) of chosen topics, written
with the ``rosbags`` library, that ``ros2 bag info`` / ``ros2 bag play`` (Jazzy or newer) and
Foxglove read. The recorder node (``recorder_node``) is its ROS side; this module knows no
node.

- Each topic is a connection of the bag with its ROS type (``tlearn_msgs/msg/EpisodeStats``),
  the type's message definition as rosbag2 and MCAP want it (the ``ros2msg`` encoding: the
  type's ``.msg`` text as installed, then that of every nested type once, each after a line
  of 80 ``=`` and a line ``MSG: package/Type``: ``message_definition``), its type hash
  (RIHS01, which rosbags works out from that definition: the hash rosidl gave the type) and
  the QoS its publisher offers (what ``ros2 bag play`` publishes with).
- Messages are written as they came, in their serialized (CDR) form: no deserializing.
- A bag is written into ``OUTPUT.partial/`` beside ``OUTPUT`` and becomes ``OUTPUT`` only when
  it is closed cleanly: a recorder that was killed, or failed, leaves no ``OUTPUT`` that is
  not a whole bag. An ``OUTPUT`` (or ``OUTPUT.partial``) that exists is never written over.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Writer, WriterError
from rosbags.rosbag2.enums import StoragePlugin
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

#: The storages a bag can have: MCAP (``ros2 bag``'s default since Iron) or sqlite3.
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
#: rosbag2's metadata format written: version 9, what ``ros2 bag`` writes and reads since
#: Jazzy (the offered QoS profiles as a YAML list).
BAG_VERSION = 9
#: What a bag being written is called beside its final name.
PARTIAL_SUFFIX = ".partial"
#: The line before each nested type's definition in a ``ros2msg`` message definition.
SEPARATOR = "=" * 80

_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8",
                         "int16", "uint16", "int32", "uint32", "int64", "uint64", "string",
                         "wstring"})
_ARRAY = re.compile(r"\[[^\]]*\]$")


class BagError(Exception):
    """A bag that cannot be written (its folder exists, a type without a definition, a
    storage unknown): the message is one line saying what and what to do."""


def full_type(msgtype: str) -> str:
    """``package/msg/Type`` from ``package/Type`` or ``package/msg/Type``; BagError for
    anything else."""
    parts = msgtype.strip().split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise BagError(f"type {msgtype!r}: not a message type (package/msg/Type)")
    return "/".join(parts)


def msg_text(msgtype: str) -> str:
    """The installed ``.msg`` text of ``msgtype`` (``share/<package>/msg/<Type>.msg`` of the
    package's prefix in the ament index, where ``ros2 bag record`` reads it too)."""
    package, _, name = full_type(msgtype).split("/")
    try:
        share = Path(get_package_share_directory(package))
    except PackageNotFoundError:
        raise BagError(f"type {msgtype}: package {package!r} is not in the ament index "
                       "(AMENT_PREFIX_PATH): source its workspace") from None
    path = share / "msg" / f"{name}.msg"
    try:
        return path.read_text(encoding="utf-8")
    except OSError as err:
        raise BagError(f"type {msgtype}: no message definition at {path} "
                       f"({err.strerror or err})") from None


def nested_types(text: str, package: str) -> list[str]:
    """The message types the fields of a ``.msg`` text (of ``package``) name, as
    ``package/Type``, each once, in the order they first appear (constants are of
    primitive types only)."""
    found: list[str] = []
    for line in text.splitlines():
        words = line.split("#", 1)[0].split()
        if len(words) < 2:
            continue
        base = _ARRAY.sub("", words[0]).split("<=", 1)[0]
        if base in _PRIMITIVES:
            continue
        parts = base.split("/")
        name = f"{package}/{base}" if len(parts) == 1 else f"{parts[0]}/{parts[-1]}"
        if name not in found:
            found.append(name)
    return found


def message_definition(msgtype: str) -> str:
    """The ``ros2msg`` message definition of ``msgtype`` that rosbag2 and MCAP store: its
    ``.msg`` text, then each nested type's (depth first, each once) after ``SEPARATOR`` and
    ``MSG: package/Type``."""
    top = full_type(msgtype)
    seen = {top}
    parts: list[str] = []

    def add(name: str) -> None:
        text = msg_text(name)
        parts.append(text if text.endswith("\n") else text + "\n")
        for nested in nested_types(text, name.split("/")[0]):
            if full_type(nested) not in seen:
                seen.add(full_type(nested))
                parts.append(f"{SEPARATOR}\nMSG: {nested}\n")
                add(nested)

    add(top)
    return "".join(parts)


def type_hash(msgtype: str, definition: str | None = None) -> str:
    """The RIHS01 type hash of ``msgtype`` (``RIHS01_<64 hex digits>``), worked out by
    rosbags from its message definition (``message_definition`` unless given)."""
    msgtype = full_type(msgtype)
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(definition or message_definition(msgtype), msgtype))
    return store.hash_rihs01(msgtype)


def _time(duration) -> QosTime:
    ns = int(getattr(duration, "nanoseconds", duration or 0))
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def offered_qos(profile) -> Qos:
    """An rclpy ``QoSProfile`` (the publisher's) as rosbags' ``Qos`` for the bag's
    metadata."""
    return Qos(history=QosHistory[profile.history.name],
               depth=int(profile.depth),
               reliability=QosReliability[profile.reliability.name],
               durability=QosDurability[profile.durability.name],
               deadline=_time(profile.deadline),
               lifespan=_time(profile.lifespan),
               liveliness=QosLiveliness[profile.liveliness.name],
               liveliness_lease_duration=_time(profile.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))


def partial_path(output: str | os.PathLike) -> Path:
    """Where the bag ``output`` is written until it is closed: ``OUTPUT.partial``."""
    output = Path(output)
    return output.with_name(output.name + PARTIAL_SUFFIX)


class BagWriter:
    """One bag being written. ``add`` a connection per topic (any time while it is open),
    ``write`` serialized messages to them, ``close`` it: the bag, written inside
    ``OUTPUT.partial/``, then takes its final name ``OUTPUT`` (the storage file inside is
    ``<name>.mcap`` or ``<name>.db3``, as its metadata says). ``abort`` (or an exception out
    of a ``with`` block) leaves ``OUTPUT.partial`` as it is and no ``OUTPUT``.

    Raises ``BagError`` at once if ``output`` or ``OUTPUT.partial`` exists, or ``storage`` is
    not one of ``STORAGES``. ``counts``: messages written, by topic."""

    def __init__(self, output: str | os.PathLike, storage: str = "mcap"):
        if storage not in STORAGES:
            raise BagError(f"storage {storage!r}: one of {', '.join(STORAGES)}")
        self.output = Path(output)
        if not self.output.name or self.output.name in (".", ".."):
            raise BagError(f"{str(output)!r} is no folder name: give the path of a bag folder "
                           "to make")
        self.partial = partial_path(self.output)
        if self.output.exists() or self.output.is_symlink():
            raise BagError(f"{self.output} exists already: bags are never written over; give "
                           "another output or remove it")
        if self.partial.exists() or self.partial.is_symlink():
            raise BagError(f"{self.partial} exists, a bag not finished (its recorder was "
                           "killed, failed, or is running): remove it or give another output")
        self.storage = storage
        self.counts: dict[str, int] = {}
        self._connections: dict[str, object] = {}
        try:
            self.partial.mkdir(parents=True)
        except OSError as err:
            raise BagError(f"cannot make {self.partial} ({err.strerror or err})") from None
        self._writer = Writer(self.partial / self.output.name, version=BAG_VERSION,
                              storage_plugin=STORAGES[storage])
        try:
            self._writer.open()
        except (OSError, WriterError) as err:
            shutil.rmtree(self.partial, ignore_errors=True)
            raise BagError(f"cannot open a bag in {self.partial} ({err})") from None
        self.closed = self.given_up = False

    def add(self, topic: str, msgtype: str, offered=None):
        """A connection for ``topic`` (its full name) of ``msgtype``, with the definition
        and hash of the type and ``offered`` (the publisher's rclpy QoSProfile, if known);
        returns it, for ``write``. A topic is added once."""
        if topic in self._connections:
            raise BagError(f"topic {topic} is in the bag already")
        msgtype = full_type(msgtype)
        definition = message_definition(msgtype)
        connection = self._writer.add_connection(
            topic, msgtype, msgdef=definition, rihs01=type_hash(msgtype, definition),
            serialization_format="cdr",
            offered_qos_profiles=[offered_qos(offered)] if offered is not None else [])
        self._connections[topic] = connection
        self.counts[topic] = 0
        return connection

    def write(self, connection, timestamp_ns: int, data: bytes) -> None:
        """Write one serialized (CDR) message to ``connection`` with ``timestamp_ns`` (its
        receive time, nanoseconds since the epoch)."""
        self._writer.write(connection, timestamp_ns, data)
        self.counts[connection.topic] += 1

    def close(self) -> Path:
        """Finish the bag (index, metadata) and give it its final name; returns it. After
        ``abort``: BagError (the bag stays ``OUTPUT.partial``)."""
        if self.given_up:
            raise BagError(f"the bag was given up: what it holds is in {self.partial}")
        if self.closed:
            return self.output
        self.closed = True
        try:
            self._writer.close()
        except Exception:
            self.given_up = True
            self._abort_writer()
            raise
        if self.output.exists() or self.output.is_symlink():
            raise BagError(f"{self.output} appeared while the bag was written: the bag is "
                           f"left in {self.partial}")
        os.rename(self.partial / self.output.name, self.output)
        self.partial.rmdir()
        return self.output

    def abort(self) -> None:
        """Stop writing without finishing: ``OUTPUT.partial`` stays as it is (what was
        written so far, without an index), ``OUTPUT`` is not made."""
        if not self.closed:
            self.closed = self.given_up = True
            self._abort_writer()

    def discard(self) -> None:
        """Stop writing and remove ``OUTPUT.partial`` with what it holds (a bag given up
        before it recorded anything: a recorder that cannot start)."""
        self.abort()
        shutil.rmtree(self.partial, ignore_errors=True)

    def _abort_writer(self) -> None:
        try:
            self._writer.abort()
        except Exception:  # noqa: BLE001 (the storage may be half gone: nothing more to do)
            pass

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False

    def summary(self) -> str:
        """How many messages were written, in all and by topic (for a log line)."""
        total = sum(self.counts.values())
        by_topic = ", ".join(f"{topic} {count:,}" for topic, count in self.counts.items())
        return f"{total:,} messages" + (f" ({by_topic})" if by_topic else "")


def bag_summary(path: str | os.PathLike) -> dict:
    """What a closed bag holds, from its metadata (what ``ros2 bag info`` prints), without
    reading the messages: ``{"messages": N, "topics": {topic: (type, count)}}``."""
    from rosbags.rosbag2 import Reader

    with Reader(Path(path)) as reader:
        return {"messages": reader.message_count,
                "topics": {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}}
