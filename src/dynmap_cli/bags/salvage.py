"""``--salvage``: reading damaged logs as far as they go, saying exactly what was lost.

- ROS 1 bags: the records are read one after the other from the start, without
  the index (which is written last, so it is missing when a recording was cut
  off, and may be damaged). Chunks are decompressed one at a time; a chunk that
  does not decompress is skipped and reported; after bytes that are not a
  record the reader looks for the next record and reports how much it skipped;
  an index record whose length field disagrees with its entry count is read by
  its count. Reading stops at the end of the file or where a record runs past
  it (a truncated file).
- MCAP: the records are streamed from the start (the summary at the end is not
  needed); reading stops at the first record that is cut off or damaged.
- ROS 2 sqlite3: the messages table is read in row order until sqlite reports
  damage.

Every backend keeps a :class:`SalvageReport` (messages recovered, bytes read,
where and why reading stopped, what was skipped) that goes into the report.
"""

from __future__ import annotations

import bz2
import contextlib
import sqlite3
import struct
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import lz4.frame
from mcap.reader import NonSeekingReader
from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag1,
    ConnectionExtRosbag2,
    MessageDefinition,
    MessageDefinitionFormat,
)

from dynmap_cli.bags.base import RawMessage, TopicInfo, normalize_msgtype
from dynmap_cli.bags.mcap_backend import McapBackend
from dynmap_cli.bags.rosbags_backend import RosbagsBackend
from dynmap_cli.bounds import MAX_CHUNK_BYTES, decompress_bounded, short
from dynmap_cli.errors import BagError

OP_MSG, OP_HEADER, OP_INDEX, OP_CHUNK, OP_CHUNK_INFO, OP_CONN = 2, 3, 4, 5, 6, 7
MAX_HEADER = 1 << 20
#: bytes searched past damage for the next record before giving up
RESYNC_WINDOW = 64 << 20


@dataclass
class SalvageReport:
    """What a salvaging reader recovered and lost."""

    path: str
    bytes_total: int = 0
    bytes_read: int = 0
    messages: int = 0
    chunks: int = 0
    chunks_skipped: list[str] = field(default_factory=list)
    skipped_bytes: list[str] = field(default_factory=list)
    stopped: str | None = None  # why reading stopped before the end, None if it reached the end
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return asdict(self)


def _fields(buf: bytes) -> dict[str, bytes] | None:
    """The ``name=value`` fields of a ROS 1 record header, or None when it is not one."""
    out: dict[str, bytes] = {}
    pos, end = 0, len(buf)
    while pos < end:
        if pos + 4 > end:
            return None
        (n,) = struct.unpack_from("<I", buf, pos)
        pos += 4
        if n == 0 or pos + n > end:
            return None
        item = buf[pos : pos + n]
        pos += n
        eq = item.find(b"=")
        if eq <= 0:
            return None
        out[item[:eq].decode("latin-1")] = item[eq + 1 :]
    return out


def _record_at(buf: bytes | memoryview, pos: int, end: int) -> tuple[dict[str, bytes], int, int] | None:
    """(header fields, data start, data length) of a record at ``pos``, or None."""
    if pos + 4 > end:
        return None
    (hlen,) = struct.unpack_from("<I", buf, pos)
    if hlen < 5 or hlen > MAX_HEADER or pos + 4 + hlen + 4 > end:
        return None
    hdr = _fields(bytes(buf[pos + 4 : pos + 4 + hlen]))
    if hdr is None or len(hdr.get("op", b"")) != 1 or hdr["op"][0] not in (2, 3, 4, 5, 6, 7):
        return None
    (dlen,) = struct.unpack_from("<I", buf, pos + 4 + hlen)
    return hdr, pos + 8 + hlen, dlen


def _u32(v: bytes) -> int:
    return int(struct.unpack("<I", v[:4])[0])


class Ros1SalvageBackend(RosbagsBackend):
    """A ROS 1 bag read record by record from the start (module docstring)."""

    def __init__(self, paths: list[Path]) -> None:
        self._setup(paths, ros2=False)
        self.format = "ros1"
        self.storage = "bag (salvaged)"
        self.salvage = [SalvageReport(str(p)) for p in paths]
        self._by_id: list[dict[int, Connection]] = [{} for _ in paths]
        counts: list[dict[int, int]] = [{} for _ in paths]
        for i, path in enumerate(paths):  # first pass: connections and message counts
            for kind, item in self._scan(i, path, want_messages=False):
                if kind == "msg":
                    counts[i][item] = counts[i].get(item, 0) + 1
        for i, conns in enumerate(self._by_id):
            for cid, conn in conns.items():
                full = conn._replace(msgcount=counts[i].get(cid, 0))
                conns[cid] = full
                self._conns.setdefault(full.topic, []).append(full)
        self._reset_reports()

    def _reset_reports(self) -> None:
        for rep in self.salvage:  # the second pass (messages) fills them in again
            rep.messages = 0
            rep.chunks = 0
            rep.chunks_skipped.clear()
            rep.skipped_bytes.clear()
            rep.notes.clear()

    def _open(self, path: Path) -> memoryview:
        try:
            with path.open("rb") as f:
                import mmap  # noqa: PLC0415

                mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        except (OSError, ValueError) as err:
            raise BagError(f"{path}: cannot read the file ({err})") from err
        self._stack.callback(mm.close)
        view = memoryview(mm)
        self._stack.callback(view.release)
        return view

    def _resync(self, buf: memoryview, start: int, end: int) -> int | None:
        """The next position after ``start`` where a record parses, or None."""
        raw: Any = buf.obj  # mmap or bytes: both have find(sub, start, end)
        limit = min(end, start + RESYNC_WINDOW)
        needle = b"\x04\x00\x00\x00op="
        k = start
        while True:
            k = raw.find(needle, k, limit)
            if k < 0:
                return None
            for p in range(max(start, k - 4 - 512), k - 3):
                if _record_at(buf, p, end) is not None:
                    return p
            k += 1

    def _scan(self, i: int, path: Path, *, want_messages: bool) -> Iterator[tuple[str, Any]]:
        """("msg", conn id) or ("msg", RawMessage) for every readable message, in file order."""
        rep = self.salvage[i]
        buf = self._open(path)
        end = len(buf)
        rep.bytes_total = end
        if bytes(buf[:13]) != b"#ROSBAG V2.0\n":
            raise BagError(f"{path}: not a ROS bag version 2.0 file; salvage reads version 2.0 only")
        pos = 13
        while pos < end:
            rec = _record_at(buf, pos, end)
            if rec is None:
                nxt = self._resync(buf, pos + 1, end)
                if nxt is None:
                    rep.stopped = f"no readable record after byte {pos} (of {end}): the file is cut off or damaged"
                    break
                rep.skipped_bytes.append(f"{nxt - pos} bytes at byte {pos}")
                pos = nxt
                continue
            hdr, dstart, dlen = rec
            op = hdr["op"][0]
            if op == OP_INDEX and "count" in hdr:
                expect = 12 * _u32(hdr["count"])
                if dlen != expect and dstart + expect <= end:
                    rep.notes.append(
                        f"index record at byte {pos}: length field {dlen} disagrees with its {_u32(hdr['count'])} "
                        f"entries ({expect} bytes); read by its entries"
                    )
                    dlen = expect
            if dstart + dlen > end:
                rep.stopped = f"record at byte {pos} runs past the end of the file ({end} bytes): cut off"
                if op == OP_CHUNK:  # the records of a cut-off chunk that are still whole
                    rep.chunks += 1
                    part = self._partial_chunk(hdr, buf[dstart:end], pos, rep)
                    if part:
                        yield from self._inner(i, part, pos, rep, want_messages=want_messages, cut=True)
                pos = end
                break
            if op == OP_CHUNK:
                rep.chunks += 1
                data = self._chunk(hdr, buf[dstart : dstart + dlen], pos, rep)
                if data is not None:
                    yield from self._inner(i, data, pos, rep, want_messages=want_messages)
            elif op == OP_CONN:
                self._connection(i, hdr, bytes(buf[dstart : dstart + dlen]))
            elif op == OP_MSG:  # a message outside a chunk (not written by rosbag, but legal)
                yield from self._message(i, hdr, bytes(buf[dstart : dstart + dlen]), rep, want_messages)
            pos = dstart + dlen
        rep.bytes_read = min(pos, end)

    def _chunk(self, hdr: dict[str, bytes], data: memoryview, pos: int, rep: SalvageReport) -> bytes | None:
        comp = hdr.get("compression", b"none").decode("latin-1")
        try:
            if comp == "none":
                return bytes(data)
            if comp in {"bz2", "lz4"}:
                return self._decompress(comp, hdr, bytes(data), pos, rep, cut=False)
        except (OSError, ValueError, RuntimeError, EOFError) as err:
            rep.chunks_skipped.append(f"chunk at byte {pos}: cannot decompress ({comp}: {err})")
            return None
        rep.chunks_skipped.append(f"chunk at byte {pos}: unknown compression {short(comp)}")
        return None

    def _partial_chunk(self, hdr: dict[str, bytes], data: memoryview, pos: int, rep: SalvageReport) -> bytes:
        """What can be decompressed of a chunk whose end is cut off."""
        comp = hdr.get("compression", b"none").decode("latin-1")
        try:
            if comp == "none":
                return bytes(data)
            if comp in {"bz2", "lz4"}:
                return self._decompress(comp, hdr, bytes(data), pos, rep, cut=True) or b""
        except (OSError, ValueError, RuntimeError, EOFError) as err:
            rep.chunks_skipped.append(f"cut-off chunk at byte {pos}: cannot decompress its start ({comp}: {err})")
        return b""

    @staticmethod
    def _decompress(
        comp: str, hdr: dict[str, bytes], data: bytes, pos: int, rep: SalvageReport, *, cut: bool
    ) -> bytes | None:
        """A chunk decompressed as a stream, never past its declared size (nor :data:`MAX_CHUNK_BYTES`)."""
        declared = _u32(hdr["size"]) if len(hdr.get("size", b"")) == 4 else MAX_CHUNK_BYTES
        what = "cut-off chunk" if cut else "chunk"
        if declared > MAX_CHUNK_BYTES:
            rep.chunks_skipped.append(
                f"{what} at byte {pos}: declares {declared:,} bytes, more than the {MAX_CHUNK_BYTES:,} a chunk may have"
            )
            return None
        factory: Any = bz2.BZ2Decompressor if comp == "bz2" else lz4.frame.LZ4FrameDecompressor
        out, ended = decompress_bounded(factory, data, declared)
        if out is None:
            rep.chunks_skipped.append(
                f"{what} at byte {pos}: decompresses to more than its declared {declared:,} bytes"
            )
            return None
        if not cut and not ended:
            raise EOFError("compressed data ended before the end-of-stream marker was reached")
        return out

    def _inner(
        self, i: int, data: bytes, chunk_pos: int, rep: SalvageReport, *, want_messages: bool, cut: bool = False
    ) -> Iterator[tuple[str, Any]]:
        pos, end = 0, len(data)
        found: list[tuple[str, Any]] = []
        while pos < end:
            rec = _record_at(data, pos, end)
            if rec is not None and cut and rec[1] + rec[2] > end:
                break  # the record the file was cut in
            if rec is None or rec[1] + rec[2] > end:
                nxt = self._resync(memoryview(data), pos + 1, end)
                if nxt is None:
                    rep.skipped_bytes.append(f"{end - pos} bytes at the end of the chunk at byte {chunk_pos}")
                    break
                rep.skipped_bytes.append(f"{nxt - pos} bytes inside the chunk at byte {chunk_pos}")
                pos = nxt
                continue
            hdr, dstart, dlen = rec
            op = hdr["op"][0]
            if op == OP_CONN:
                self._connection(i, hdr, data[dstart : dstart + dlen])
            elif op == OP_MSG:
                found += list(self._message(i, hdr, data[dstart : dstart + dlen], rep, want_messages))
            pos = dstart + dlen
        if want_messages:
            found.sort(key=lambda item: item[1].stamp)  # a chunk's messages in time order
        yield from found

    def _connection(self, i: int, hdr: dict[str, bytes], data: bytes) -> None:
        if "conn" not in hdr:
            return
        cid = _u32(hdr["conn"])
        if cid in self._by_id[i]:
            return
        info = _fields(data) or {}
        topic = (info.get("topic") or hdr.get("topic") or b"").decode("utf-8", "replace")
        msgtype = info.get("type", b"").decode("utf-8", "replace")
        if not topic or not msgtype:
            return
        self._by_id[i][cid] = Connection(
            id=cid,
            topic=topic,
            msgtype=normalize_msgtype(msgtype),
            msgdef=MessageDefinition(
                MessageDefinitionFormat.MSG, info.get("message_definition", b"").decode("utf-8", "replace")
            ),
            digest=info.get("md5sum", b"").decode("latin-1"),
            msgcount=0,
            ext=ConnectionExtRosbag1(
                callerid=(info.get("callerid") or b"").decode("utf-8", "replace") or None,
                latching=int((info.get("latching") or b"0").decode("latin-1") or 0),
            ),
            owner=None,
        )

    def _message(
        self, i: int, hdr: dict[str, bytes], data: bytes, rep: SalvageReport, want: bool
    ) -> Iterator[tuple[str, Any]]:
        if "conn" not in hdr or len(hdr.get("time", b"")) != 8:
            return
        cid = _u32(hdr["conn"])
        sec, nsec = struct.unpack("<II", hdr["time"])
        conn = self._by_id[i].get(cid)
        if conn is None:
            return
        rep.messages += 1
        if want:
            yield ("msg", RawMessage(conn.topic, sec * 1_000_000_000 + nsec, (conn, data)))
        else:
            yield ("msg", cid)

    def topics(self) -> list[TopicInfo]:
        """Topics with the number of messages that can be read."""
        return super().topics()

    def raw(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        """Readable messages, file by file, in time order within each chunk."""
        self._reset_reports()
        for i, path in enumerate(self.paths):
            for _kind, item in self._scan(i, path, want_messages=True):
                if topics is None or item.topic in topics:
                    yield item


class McapSalvageBackend(McapBackend):
    """An MCAP file (any profile) streamed from the start up to the first damaged record."""

    def __init__(self, path: Path) -> None:
        self.paths = [path]
        self.path = path
        self.profile = ""
        self.storage = "mcap (salvaged)"
        self.format = "mcap"
        self.salvage = [SalvageReport(str(path), bytes_total=path.stat().st_size)]
        try:
            self._file = path.open("rb")
        except OSError as err:
            raise BagError(f"{path}: cannot read the file ({err.strerror})") from err
        self._channels = {}
        self._schemas = {}
        self._counts = {}
        self._decoders = {}
        from mcap_ros1.decoder import DecoderFactory  # noqa: PLC0415

        self._ros1 = DecoderFactory()
        counts: dict[int, int] = {}
        for _schema, channel, _msg in self._stream():
            counts[channel.id] = counts.get(channel.id, 0) + 1
        self._counts = counts

    def _stream(self) -> Iterator[tuple[Any, Any, Any]]:
        rep = self.salvage[0]
        rep.messages = 0
        rep.stopped = None
        self._file.seek(0)
        reader = NonSeekingReader(self._file, validate_crcs=True)
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                self._channels.setdefault(channel.id, channel)
                if schema is not None:
                    self._schemas.setdefault(schema.id, schema)
                rep.messages += 1
                yield schema, channel, message
        except Exception as err:  # noqa: BLE001 (EndOfFile, CRC and record errors: the damage point)
            rep.stopped = (
                f"damaged or cut-off record near byte {self._file.tell()} of {rep.bytes_total}: "
                f"{type(err).__name__}: {err}".rstrip(": ")
            )
        rep.bytes_read = self._file.tell()

    def raw(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        """Readable messages in file order, up to the damage."""
        for _schema, channel, message in self._stream():
            if topics is None or channel.topic in topics:
                yield RawMessage(channel.topic, message.log_time, (channel, message.data))


def salvage_backend(path: Path, fmt: str) -> Any:
    """The salvaging backend for one log of format ``fmt`` (as :func:`detect_format` names it).

    Raises:
        BagError: the format cannot be salvaged, or not even its start can be read.
    """
    if fmt == "ros1":
        return Ros1SalvageBackend([path])
    if fmt == "mcap" or (fmt == "ros2" and path.is_file() and path.suffix == ".mcap"):
        return McapSalvageBackend(path)
    if fmt == "ros2" and path.is_file():
        return Sqlite3SalvageBackend(path)
    if fmt == "ros2":
        files = sorted(path.glob("*.mcap")) + sorted(path.glob("*.db3"))
        if len(files) != 1:
            raise BagError(
                f"{path}: --salvage reads one storage file; this bag has {len(files)} "
                f"({', '.join(f.name for f in files) or 'none'}): give the file to salvage"
            )
        return McapSalvageBackend(files[0]) if files[0].suffix == ".mcap" else Sqlite3SalvageBackend(files[0])
    raise BagError(f"{path}: --salvage reads ROS 1 bags, MCAP files and ROS 2 bags, not {fmt} logs")


class Sqlite3SalvageBackend(RosbagsBackend):
    """A ROS 2 sqlite3 bag read row by row until sqlite reports damage."""

    def __init__(self, path: Path) -> None:
        self._setup([path], ros2=True)
        self.format = "ros2"
        self.storage = "sqlite3 (salvaged)"
        db = path
        if path.is_dir():
            dbs = sorted(path.glob("*.db3"))
            if not dbs:
                raise BagError(f"{path}: no .db3 file to salvage")
            db = dbs[0]
        self._db = db
        self.salvage = [SalvageReport(str(db), bytes_total=db.stat().st_size)]
        try:
            self._sql = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
            self._stack.callback(self._sql.close)
            rows = self._sql.execute("SELECT id, name, type, serialization_format FROM topics").fetchall()
        except sqlite3.Error as err:
            self._stack.close()
            raise BagError(f"{db}: sqlite cannot read even the topics table ({err}); nothing to salvage") from err
        defs: dict[str, str] = {}
        with contextlib.suppress(sqlite3.Error):
            for name, encoding, text in self._sql.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
            ):
                if encoding == "ros2msg" and text:
                    defs[str(name)] = str(text)
        self._by_id: dict[int, Connection] = {}
        for tid, name, typ, ser in rows:
            msgtype = normalize_msgtype(str(typ))
            conn = Connection(
                id=int(tid),
                topic=str(name),
                msgtype=msgtype,
                msgdef=MessageDefinition(
                    MessageDefinitionFormat.MSG if str(typ) in defs else MessageDefinitionFormat.NONE,
                    defs.get(str(typ), ""),
                ),
                digest="",
                msgcount=0,
                ext=ConnectionExtRosbag2(serialization_format=str(ser), offered_qos_profiles=[]),
                owner=None,
            )
            self._by_id[int(tid)] = conn
        counts = dict.fromkeys(self._by_id, 0)
        for tid, _t, _d in self._rows(count_only=True):
            counts[tid] = counts.get(tid, 0) + 1
        for tid, conn in self._by_id.items():
            full = conn._replace(msgcount=counts.get(tid, 0))
            self._by_id[tid] = full
            self._conns.setdefault(full.topic, []).append(full)

    def _rows(self, *, count_only: bool) -> Iterator[tuple[int, int, bytes]]:
        rep = self.salvage[0]
        rep.messages = 0
        rep.stopped = None
        query = (
            "SELECT topic_id, timestamp, NULL FROM messages ORDER BY id"
            if count_only
            else ("SELECT topic_id, timestamp, data FROM messages ORDER BY id")
        )
        try:
            cur = self._sql.execute(query)
            while True:
                row = cur.fetchone()
                if row is None:
                    break
                rep.messages += 1
                yield int(row[0]), int(row[1]), row[2]
        except sqlite3.Error as err:
            rep.stopped = f"sqlite reports damage after {rep.messages} messages: {err}"

    def raw(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        """Readable messages in row order (the order they were recorded in)."""
        for tid, stamp, data in self._rows(count_only=False):
            conn = self._by_id.get(tid)
            if conn is not None and (topics is None or conn.topic in topics):
                yield RawMessage(conn.topic, stamp, (conn, data))


__all__ = ["McapSalvageBackend", "Ros1SalvageBackend", "SalvageReport", "Sqlite3SalvageBackend", "salvage_backend"]
