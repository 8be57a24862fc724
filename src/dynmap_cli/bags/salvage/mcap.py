"""``--salvage`` for MCAP: the records streamed from the start (the summary at the end is not needed).

Reading stops at the first record that is cut off or damaged.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.reader import NonSeekingReader

from dynmap_cli.bags.base import RawMessage
from dynmap_cli.bags.mcap_backend import McapBackend
from dynmap_cli.bags.salvage.report import SalvageReport
from dynmap_cli.errors import BagError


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
