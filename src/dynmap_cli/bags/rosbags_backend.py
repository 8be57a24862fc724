"""ROS 1 bags and ROS 2 bags (sqlite3 / mcap storage, ros2-profile MCAP) through rosbags."""

from __future__ import annotations

import bz2
import heapq
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import lz4.frame
import yaml
from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag1,
    MessageDefinitionFormat,
    QosDurability,
)
from rosbags.rosbag1 import Reader as Reader1
from rosbags.rosbag2 import Reader as Reader2
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from dynmap_cli.bags.base import KIND_OF_TYPE, RawMessage, TopicInfo, normalize_msgtype
from dynmap_cli.bags.convert import fast_scan_cdr, fast_scan_ros1, fast_tf_cdr, fast_tf_ros1, records_of
from dynmap_cli.bounds import MAX_CHUNK_BYTES, cut, decompress_bounded, load_yaml, require_regular_file, short
from dynmap_cli.errors import BagError
from dynmap_cli.records import Record

_DEFAULT_STORES: dict[bool, Typestore] = {}
SALVAGE_HINT = "--salvage reads a damaged log as far as it goes"


#: the typestores built from the message definitions a log holds, by (type, format, definition text):
#: the logs of a batch, which share their definitions, parse and build each once per process
_TYPESTORES: dict[tuple[str, Any, str], Typestore] = {}
_TYPESTORES_MAX = 256


def _default_store(ros2: bool) -> Typestore:
    if ros2 not in _DEFAULT_STORES:
        _DEFAULT_STORES[ros2] = get_typestore(Stores.LATEST if ros2 else Stores.ROS1_NOETIC)
    return _DEFAULT_STORES[ros2]


def _is_static(conn: Connection) -> bool:
    if conn.topic.strip("/").endswith("tf_static"):
        return True
    ext = conn.ext
    if isinstance(ext, ConnectionExtRosbag1):
        return bool(ext.latching)
    profiles = ext.offered_qos_profiles
    return bool(profiles) and all(getattr(q, "durability", None) == QosDurability.TRANSIENT_LOCAL for q in profiles)


def _serialization(conn: Connection) -> str:
    ext = conn.ext
    if isinstance(ext, ConnectionExtRosbag1):
        return "ros1"
    return ext.serialization_format


def ros2_storage_files(folder: Path) -> tuple[list[Path], str]:
    """Storage files of a ROS 2 bag folder from its ``metadata.yaml``, and the compression mode.

    Raises:
        BagError: the metadata cannot be read or names files that are missing.
    """
    meta_path = folder / "metadata.yaml"
    try:
        require_regular_file(meta_path, "ROS 2 bag metadata", BagError)
        meta = load_yaml(meta_path.read_text(encoding="utf-8"))  # no aliases: a billion laughs is refused
        info = meta["rosbag2_bagfile_information"]
        files = [folder / str(p) for p in info.get("relative_file_paths") or []]
        mode = str(info.get("compression_mode") or "")
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError, UnicodeDecodeError) as err:
        msg = f"{meta_path}: cannot read the ROS 2 bag metadata ({cut(str(err))})"
        raise BagError(msg) from err
    missing = [p.name for p in files if not p.exists()]
    if missing:
        msg = f"{folder}: metadata.yaml lists storage files that are missing: {', '.join(missing)}"
        raise BagError(msg)
    return files, mode


def _bounded(decompress: Callable[[bytes], bytes]) -> Callable[[bytes], bytes]:
    """A chunk decompressor that streams and stops at :data:`MAX_CHUNK_BYTES` (a bz2 or lz4 bomb)."""
    factory: Any = {bz2.decompress: bz2.BZ2Decompressor, lz4.frame.decompress: lz4.frame.LZ4FrameDecompressor}.get(
        decompress
    )
    if factory is None:
        return decompress

    def bounded(data: bytes) -> bytes:
        out, _ended = decompress_bounded(factory, data, MAX_CHUNK_BYTES)
        if out is None:
            raise ValueError(f"a chunk decompresses to more than {MAX_CHUNK_BYTES:,} bytes")
        return out

    return bounded


def _bound_chunks(reader: Reader1) -> None:
    """Have ``reader`` decompress its chunks within :data:`MAX_CHUNK_BYTES` each."""
    reader.chunks = {pos: c._replace(decompressor=_bounded(c.decompressor)) for pos, c in reader.chunks.items()}


class RosbagsBackend:
    """Reads ROS 1 ``.bag`` files (one or several) or one ROS 2 bag (folder, ``.db3``, ``.mcap``).

    ROS 2 folders whose files are not compressed are read file by file, so a
    metadata.yaml that disagrees with its storage files (QoS strings, old
    versions) does not hide messages; compressed ones go through rosbags'
    directory reader, which decompresses them.
    """

    def __init__(self, paths: list[Path], *, ros2: bool) -> None:
        self._setup(paths, ros2=ros2)
        if ros2:
            path = paths[0]
            self.format = "ros2"
            files, mode = ros2_storage_files(path) if path.is_dir() else ([path], "")
            targets = [path] if (mode or not files) else files
            self.storage = "mcap" if any(".mcap" in p.name for p in files) else "sqlite3"
        else:
            self.format = "ros1"
            self.storage = "bag"
            targets = paths
        try:
            for target in targets:
                reader: Reader1 | Reader2 = Reader2(target) if ros2 else Reader1(target)
                self._stack.enter_context(reader)
                self._readers.append(reader)
                if isinstance(reader, Reader1):
                    _bound_chunks(reader)
        except BagError:
            self._stack.close()
            raise
        except Exception as err:  # rosbags raises ReaderError, AssertionError, struct/KeyError
            self._stack.close()
            raise BagError(f"{self.display}: cannot open the bag: {_why(err)}; {SALVAGE_HINT}") from err
        for reader in self._readers:
            for raw_conn in reader.connections:
                conn = raw_conn._replace(msgtype=normalize_msgtype(raw_conn.msgtype))
                self._conns.setdefault(conn.topic, []).append(conn)

    def _setup(self, paths: list[Path], *, ros2: bool) -> None:
        """The state every reader of this family has (the salvaging readers use it too)."""
        self.paths = paths
        self.ros2 = ros2
        self.display = ", ".join(str(p) for p in paths)
        self._stack = ExitStack()
        self._readers: list[Reader1 | Reader2] = []
        self._decoders: dict[int, Callable[[Any, str, int], list[Record]]] = {}
        self._conns: dict[str, list[Connection]] = {}

    def topics(self) -> list[TopicInfo]:
        """Every topic with its type and indexed message count."""
        out = []
        for name, conns in self._conns.items():
            out.append(
                TopicInfo(
                    name=name,
                    msgtype=conns[0].msgtype,
                    count=sum(c.msgcount for c in conns),
                    serialization=_serialization(conns[0]),
                    static=all(_is_static(c) for c in conns),
                )
            )
        return out

    def raw(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        """Undecoded messages in log-time order, merged over all files."""
        gens = []
        for reader in self._readers:
            conns = [c for c in reader.connections if topics is None or c.topic in topics]
            if conns:
                gens.append(self._iter(reader, conns))
        if not gens:
            return
        try:
            yield from gens[0] if len(gens) == 1 else heapq.merge(*gens, key=lambda m: m.stamp)
        except BagError:
            raise
        except Exception as err:
            raise BagError(f"{self.display}: error while reading messages: {_why(err)}; {SALVAGE_HINT}") from err

    @staticmethod
    def _iter(reader: Reader1 | Reader2, conns: list[Connection]) -> Iterator[RawMessage]:
        for conn, stamp, data in reader.messages(connections=conns):
            yield RawMessage(conn.topic, stamp, (conn, data))

    def _typestore(self, conn: Connection) -> Typestore:
        key = (conn.msgtype, conn.msgdef.format, conn.msgdef.data)
        store = _TYPESTORES.get(key)
        if store is not None:
            return store
        typs: dict[str, Any] = {}
        fmt = conn.msgdef.format
        try:
            if fmt == MessageDefinitionFormat.MSG:
                typs = dict(get_types_from_msg(conn.msgdef.data, conn.msgtype))
            elif fmt == MessageDefinitionFormat.IDL:
                sep = "=" * 80 + "\n"
                text = conn.msgdef.data
                chunks = [c.split("\n", 1)[1] for c in text.split(sep)[1:]] if text.startswith(sep) else [text]
                for chunk in chunks:
                    typs.update(get_types_from_idl(chunk))
        except Exception as err:
            raise BagError(
                f"{self.display}: topic {short(conn.topic)}: "
                f"cannot parse the definition of {short(conn.msgtype)}: {_why(err)}"
            ) from err
        if typs:
            store = get_typestore(Stores.EMPTY)
            store.register(typs)
        else:
            store = _default_store(self.ros2)
        if len(_TYPESTORES) >= _TYPESTORES_MAX:
            _TYPESTORES.clear()
        _TYPESTORES[key] = store
        return store

    def _decoder(self, conn: Connection) -> Callable[[Any, str, int], list[Record]]:
        """A decode function for one connection: bytes, topic, stamp -> records."""
        msgtype = normalize_msgtype(conn.msgtype)
        kind = KIND_OF_TYPE[msgtype]
        if self.ros2 and _serialization(conn) != "cdr":
            msg = f"{self.display}: topic {short(conn.topic)} uses serialization {short(_serialization(conn))}, not cdr"
            raise BagError(msg)
        store = self._typestore(conn._replace(msgtype=msgtype))
        deserialize = store.deserialize_cdr if self.ros2 else store.deserialize_ros1
        static = _is_static(conn)
        fast = (fast_scan_cdr if self.ros2 else fast_scan_ros1) if kind == "scan" else None
        fast_tf = (fast_tf_cdr if self.ros2 else fast_tf_ros1) if kind == "tf" else None

        def decode(data: Any, topic: str, stamp: int) -> list[Record]:
            if fast is not None:
                scan = fast(data, topic, stamp)
                if scan is not None:
                    return [scan]
            elif fast_tf is not None:
                tfs = fast_tf(data, topic, stamp, static=static)
                if tfs is not None:
                    return list(tfs)
            return records_of(kind, deserialize(data, msgtype), topic, stamp, static=static)

        return decode

    def decode(self, message: RawMessage) -> list[Record]:
        """Records of one message on a scan, odometry, TF or map topic."""
        conn, data = message.payload
        key = id(conn)
        decoder = self._decoders.get(key)
        if decoder is None:
            decoder = self._decoders[key] = self._decoder(conn)
        try:
            return decoder(data, message.topic, message.stamp)
        except Exception as err:  # SerdeError, bare KeyError, struct.error, IndexError
            raise BagError(
                f"{self.display}: topic {short(conn.topic)}: cannot decode a {conn.msgtype} message "
                f"at t={message.stamp / 1e9:.3f} s: {_why(err)}"
            ) from err

    def close(self) -> None:
        """Close all files."""
        self._stack.close()


def _why(err: BaseException) -> str:
    if isinstance(err, AssertionError) and not str(err):
        return "its index is damaged or inconsistent (a consistency check of the reader failed)"
    text = str(err).strip().splitlines()
    first = cut(text[0]) if text else ""
    return f"{type(err).__name__}: {first}" if first else type(err).__name__
