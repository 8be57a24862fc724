"""``--salvage`` for ROS 2 sqlite3 bags: the messages table read in row order until sqlite reports damage."""

from __future__ import annotations

import contextlib
import sqlite3
from collections.abc import Iterator
from pathlib import Path

from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag2,
    MessageDefinition,
    MessageDefinitionFormat,
)

from dynmap_cli.bags.base import RawMessage, normalize_msgtype
from dynmap_cli.bags.rosbags_backend import RosbagsBackend
from dynmap_cli.bags.salvage.report import SalvageReport
from dynmap_cli.errors import BagError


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
