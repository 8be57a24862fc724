"""``--salvage`` for ROS 1 bags: the records read one after the other from the start, without the index.

The index is written last, so it is missing when a recording was cut off, and
may be damaged. Chunks are decompressed one at a time; a chunk that does not
decompress is skipped and reported; after bytes that are not a record the
reader looks for the next record and reports how much it skipped; an index
record whose length field disagrees with its entry count is read by its count.
Reading stops at the end of the file or where a record runs past it (a
truncated file).

Messages come in time order, as from the normal backend: each file's chunks
(whose messages are sorted) are merged lazily, a chunk being opened only when
its earliest message (known from the first pass) is due, and the files are
merged with :func:`heapq.merge`.
"""

from __future__ import annotations

import bz2
import heapq
import itertools
import math
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import lz4.frame
from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag1,
    MessageDefinition,
    MessageDefinitionFormat,
)

from dynmap_cli.bags.base import RawMessage, TopicInfo, normalize_msgtype
from dynmap_cli.bags.rosbags_backend import RosbagsBackend
from dynmap_cli.bags.salvage.report import SalvageReport
from dynmap_cli.bounds import MAX_CHUNK_BYTES, decompress_bounded, short
from dynmap_cli.errors import BagError

OP_MSG, OP_HEADER, OP_INDEX, OP_CHUNK, OP_CHUNK_INFO, OP_CONN = 2, 3, 4, 5, 6, 7
MAX_HEADER = 1 << 20
#: bytes searched past damage for the next record before giving up
RESYNC_WINDOW = 64 << 20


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
        #: per file, the earliest stamp of each chunk in file order (None: no readable message)
        self._unit_first: list[list[int | None]] = [[] for _ in paths]
        for i, path in enumerate(paths):  # first pass: connections, message counts, chunk start times
            for unit in self._scan(i, path, want_messages=False):
                for _kind, (cid, _stamp) in unit:
                    counts[i][cid] = counts[i].get(cid, 0) + 1
                self._unit_first[i].append(min((stamp for _kind, (_cid, stamp) in unit), default=None))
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

    def _scan(self, i: int, path: Path, *, want_messages: bool) -> Iterator[list[tuple[str, Any]]]:
        """The readable messages of each chunk (and of each message outside a chunk), in file order.

        Items are ("msg", (conn id, stamp)) or, with ``want_messages``, ("msg", RawMessage);
        with ``want_messages`` a chunk's messages are in time order.
        """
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
                        yield list(self._inner(i, part, pos, rep, want_messages=want_messages, cut=True))
                pos = end
                break
            if op == OP_CHUNK:
                rep.chunks += 1
                data = self._chunk(hdr, buf[dstart : dstart + dlen], pos, rep)
                if data is not None:
                    yield list(self._inner(i, data, pos, rep, want_messages=want_messages))
            elif op == OP_CONN:
                self._connection(i, hdr, bytes(buf[dstart : dstart + dlen]))
            elif op == OP_MSG:  # a message outside a chunk (not written by rosbag, but legal)
                yield list(self._message(i, hdr, bytes(buf[dstart : dstart + dlen]), rep, want_messages))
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
            yield ("msg", (cid, sec * 1_000_000_000 + nsec))

    def topics(self) -> list[TopicInfo]:
        """Topics with the number of messages that can be read."""
        return super().topics()

    def _ordered(self, i: int, path: Path, topics: set[str] | None) -> Iterator[RawMessage]:
        """One file's readable messages in time order (equal stamps in file order).

        A chunk's messages wait in a heap until no later chunk can hold an
        earlier one (the earliest stamp of every chunk is known from the first
        pass), so only chunks that overlap in time are held at once.
        """
        first = [math.inf if f is None else f for f in self._unit_first[i]]
        later = list(itertools.accumulate(reversed(first), min, initial=math.inf))[::-1]  # later[k]: min of k..
        heap: list[tuple[int, int, RawMessage]] = []
        seq = 0
        for k, unit in enumerate(self._scan(i, path, want_messages=True)):
            for _kind, item in unit:
                if topics is None or item.topic in topics:
                    heapq.heappush(heap, (item.stamp, seq, item))
                    seq += 1
            due = later[k + 1] if k + 1 < len(later) else math.inf
            while heap and heap[0][0] <= due:
                yield heapq.heappop(heap)[2]
        while heap:
            yield heapq.heappop(heap)[2]

    def raw(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        """Readable messages in time order across chunks and files, as from the normal backend."""
        self._reset_reports()
        streams = [self._ordered(i, path, topics) for i, path in enumerate(self.paths)]
        yield from streams[0] if len(streams) == 1 else heapq.merge(*streams, key=lambda m: m.stamp)
