"""An MCAP checker of our own, record by record, for the rules the ``mcap`` library does not check itself.

Magic at both ends, the footer's summary offsets, the summary CRC, the data
section CRC, every chunk's CRC (after zstd decompression), attachment CRCs,
chunk indexes pointing at their chunks and message indexes, and summary offset
records pointing at groups of their opcode.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

import zstandard

MAGIC = b"\x89MCAP0\r\n"
OP = {
    "header": 0x01,
    "footer": 0x02,
    "schema": 0x03,
    "channel": 0x04,
    "message": 0x05,
    "chunk": 0x06,
    "message_index": 0x07,
    "chunk_index": 0x08,
    "attachment": 0x09,
    "attachment_index": 0x0A,
    "statistics": 0x0B,
    "metadata": 0x0C,
    "metadata_index": 0x0D,
    "summary_offset": 0x0E,
    "data_end": 0x0F,
}


@dataclass
class Checked:
    """What the check found (counts), for assertions."""

    chunks: int = 0
    compressions: set[str] = field(default_factory=set)
    messages_in_chunks: int = 0
    attachments: int = 0
    chunk_indexes: int = 0
    summary_offsets: int = 0
    profile: str = ""


class _Buf:
    def __init__(self, data: bytes, pos: int = 0) -> None:
        self.data, self.pos = data, pos

    def u8(self) -> int:
        v = self.data[self.pos]
        self.pos += 1
        return v

    def u16(self) -> int:
        (v,) = struct.unpack_from("<H", self.data, self.pos)
        self.pos += 2
        return int(v)

    def u32(self) -> int:
        (v,) = struct.unpack_from("<I", self.data, self.pos)
        self.pos += 4
        return int(v)

    def u64(self) -> int:
        (v,) = struct.unpack_from("<Q", self.data, self.pos)
        self.pos += 8
        return int(v)

    def string(self) -> str:
        n = self.u32()
        s = self.data[self.pos : self.pos + n].decode()
        self.pos += n
        return s

    def raw(self, n: int) -> bytes:
        b = self.data[self.pos : self.pos + n]
        self.pos += n
        return b


def _records(data: bytes, start: int, end: int) -> list[tuple[int, int, int, int]]:
    """(offset, opcode, content start, content end) of the records in ``data[start:end]``."""
    out = []
    pos = start
    while pos < end:
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        out.append((pos, op, pos + 9, pos + 9 + length))
        pos += 9 + length
    assert pos == end, "records overrun their section"
    return out


def check_mcap(data: bytes) -> Checked:
    """Check an indexed, chunked MCAP file; raises AssertionError naming the first broken rule."""
    res = Checked()
    assert data[:8] == MAGIC, "leading magic"
    assert data[-8:] == MAGIC, "trailing magic"
    footer_at = len(data) - 8 - (9 + 20)
    assert data[footer_at] == OP["footer"], "footer record before the trailing magic"
    f = _Buf(data, footer_at + 9)
    summary_start, summary_offset_start, summary_crc = f.u64(), f.u64(), f.u32()
    assert summary_start > 0, "the file has a summary"
    assert summary_offset_start > summary_start, "the file has summary offsets"
    crc_end = footer_at + 9 + 16
    assert zlib.crc32(data[summary_start:crc_end]) == summary_crc, "summary CRC"
    records = _records(data, 8, footer_at)
    by_offset = {r[0]: r for r in records}
    header = records[0]
    assert header[1] == OP["header"], "header first"
    res.profile = _Buf(data, header[2]).string()
    data_end = next(r for r in records if r[1] == OP["data_end"])
    assert data_end[3] <= summary_start, "data end before the summary"
    (data_crc,) = struct.unpack_from("<I", data, data_end[2])
    assert data_crc == 0 or zlib.crc32(data[: data_end[0]]) == data_crc, "data section CRC"
    for off, op, lo, _hi in records:
        b = _Buf(data, lo)
        if op == OP["chunk"]:
            b.u64(), b.u64()
            size, crc = b.u64(), b.u32()
            compression = b.string()
            n = b.u64()
            payload = b.raw(n)
            raw = zstandard.ZstdDecompressor().decompress(payload, max_output_size=size) if compression else payload
            assert compression in ("", "zstd"), f"chunk compression {compression!r}"
            assert len(raw) == size, "chunk uncompressed size"
            assert crc == 0 or zlib.crc32(raw) == crc, f"chunk CRC at {off}"
            res.chunks += 1
            res.compressions.add(compression)
            res.messages_in_chunks += sum(1 for r in _records(raw, 0, len(raw)) if r[1] == OP["message"])
        elif op == OP["attachment"]:
            b.u64(), b.u64(), b.string(), b.string()
            b.raw(b.u64())
            (crc,) = struct.unpack_from("<I", data, b.pos)
            assert crc == 0 or zlib.crc32(data[lo : b.pos]) == crc, "attachment CRC"
            res.attachments += 1
        elif op == OP["chunk_index"]:
            b.u64(), b.u64()
            start, length = b.u64(), b.u64()
            assert start in by_offset, "chunk index points at a record"
            assert by_offset[start][1] == OP["chunk"], "chunk index points at a chunk"
            assert by_offset[start][3] - start == length, "chunk index length"
            n = b.u32()
            end = b.pos + n
            while b.pos < end:
                b.u16()
                mi = b.u64()
                assert by_offset.get(mi, (0, -1))[1] == OP["message_index"], "message index offset"
            res.chunk_indexes += 1
        elif op == OP["summary_offset"]:
            group_op, start, length = b.u8(), b.u64(), b.u64()
            res.summary_offsets += 1
            if length == 0:
                continue  # the writer lists empty groups too (no attachment, no metadata)
            group = [r for r in records if start <= r[0] < start + length]
            assert group, "summary offset group holds a record"
            assert group[0][0] == start, "summary offset starts at a record"
            assert all(r[1] == group_op for r in group), "summary offset group of one opcode"
            assert group[-1][3] == start + length, "summary offset group length"
    first_summary = next(r for r in records if r[0] >= summary_start)
    assert first_summary[0] == summary_start, "summary start is a record"
    assert by_offset[summary_offset_start][1] == OP["summary_offset"], "summary offset start"
    assert res.chunk_indexes == res.chunks, "one chunk index per chunk"
    return res


__all__ = ["Checked", "check_mcap"]
