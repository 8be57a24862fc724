"""MCAP files of any profile but ros2 (ros1 profile, plain MCAP) through the ``mcap`` library.

ros2-profile MCAP goes through rosbags (:mod:`dynmap_cli.bags.rosbags_backend`).
Here ``ros1`` messages are decoded with ``mcap-ros1-support``; ``cdr``
messages with a ``ros2msg`` schema with rosbags' CDR deserialiser; every other
encoding is counted and ignored.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Channel, Schema
from mcap_ros1.decoder import DecoderFactory as Ros1DecoderFactory
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from dynmap_cli.bags.base import KIND_OF_TYPE, RawMessage, TopicInfo, normalize_msgtype
from dynmap_cli.bags.convert import records_of
from dynmap_cli.bounds import short
from dynmap_cli.errors import BagError
from dynmap_cli.records import Record


def mcap_profile(path: Path) -> str:
    """The profile in an MCAP file's header (``ros1``, ``ros2``, ``""``...).

    Raises:
        BagError: the file is not MCAP or its header is damaged.
    """
    try:
        with path.open("rb") as f:
            return NonSeekingReader(f).get_header().profile
    except Exception as err:  # McapError, struct.error, EOFError...: all mean a damaged header
        msg = f"{path}: not a readable MCAP file ({type(err).__name__}: {err})"
        raise BagError(msg) from err


def _static(channel: Channel) -> bool:
    if channel.topic.strip("/").endswith("tf_static"):
        return True
    meta = channel.metadata or {}
    return meta.get("latching") in {"1", "true"} or "durability: 1" in meta.get("offered_qos_profiles", "")


class McapBackend:
    """A single MCAP file read with the ``mcap`` library."""

    format = "mcap"

    def __init__(self, path: Path) -> None:
        self.paths = [path]
        self.path = path
        self.profile = mcap_profile(path)
        self.storage = f"mcap ({self.profile or 'no'} profile)"
        self._file: IO[bytes] = path.open("rb")
        self._channels: dict[int, Channel] = {}
        self._schemas: dict[int, Schema] = {}
        self._counts: dict[int, int] | None = None
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self._ros1 = Ros1DecoderFactory()
        try:
            summary = SeekingReader(self._file).get_summary()
        except Exception:  # noqa: BLE001 - a missing or bad summary only means: scan the file
            summary = None
        if summary is not None and summary.channels:
            self._channels = dict(summary.channels)
            self._schemas = dict(summary.schemas)
            if summary.statistics is not None:
                self._counts = dict(summary.statistics.channel_message_counts)
        else:
            self._scan_channels()

    def _scan_channels(self) -> None:
        """Learn channels, schemas and counts from one pass over the data section."""
        counts: dict[int, int] = {}
        try:
            self._file.seek(0)
            for schema, channel, _msg in NonSeekingReader(self._file).iter_messages():
                self._channels.setdefault(channel.id, channel)
                if schema is not None:
                    self._schemas.setdefault(schema.id, schema)
                counts[channel.id] = counts.get(channel.id, 0) + 1
        except Exception as err:
            raise BagError(
                f"{self.path}: damaged MCAP data section: {type(err).__name__}: {err}; "
                "--salvage reads a damaged log as far as it goes"
            ) from err
        self._counts = counts

    def _msgtype(self, channel: Channel) -> str:
        schema = self._schemas.get(channel.schema_id)
        return normalize_msgtype(schema.name) if schema is not None and schema.name else ""

    def topics(self) -> list[TopicInfo]:
        """Topics from the summary (or one scan of the file)."""
        by_topic: dict[str, TopicInfo] = {}
        for cid, ch in self._channels.items():
            count = None if self._counts is None else self._counts.get(cid, 0)
            prev = by_topic.get(ch.topic)
            if prev is not None and prev.count is not None and count is not None:
                count += prev.count
            by_topic[ch.topic] = TopicInfo(
                name=ch.topic,
                msgtype=self._msgtype(ch),
                count=count,
                serialization=ch.message_encoding,
                static=_static(ch),
            )
        return list(by_topic.values())

    def raw(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        """Messages in log-time order (the index), or in file order when there is no index."""
        if topics is not None and not topics:
            return
        yielded = False
        try:
            self._file.seek(0)
            reader = SeekingReader(self._file)
            for _schema, channel, message in reader.iter_messages(topics=list(topics) if topics is not None else None):
                yielded = True
                yield RawMessage(channel.topic, message.log_time, (channel, message.data))
            return
        except BagError:
            raise
        except Exception as err:
            if yielded:
                raise BagError(
                    f"{self.path}: error while reading messages: {type(err).__name__}: {err}; "
                    "--salvage reads a damaged log as far as it goes"
                ) from err
        try:
            self._file.seek(0)
            for _schema, channel, message in NonSeekingReader(self._file).iter_messages():
                if topics is None or channel.topic in topics:
                    yield RawMessage(channel.topic, message.log_time, (channel, message.data))
        except BagError:
            raise
        except Exception as err:
            raise BagError(
                f"{self.path}: error while reading messages: {type(err).__name__}: {err}; "
                "--salvage reads a damaged log as far as it goes"
            ) from err

    def _decoder(self, channel: Channel) -> Callable[[bytes], Any]:
        dec = self._decoders.get(channel.id)
        if dec is not None:
            return dec
        schema = self._schemas.get(channel.schema_id)
        enc = channel.message_encoding
        found: Callable[[bytes], Any] | None = None
        if schema is not None and enc == "ros1":
            # genpy wants ``pkg/Type``; ROS 2 style ``pkg/msg/Type`` names are accepted too
            ros1_name = schema.name.replace("/msg/", "/")
            ros1_schema = Schema(id=schema.id, name=ros1_name, encoding=schema.encoding, data=schema.data)
            found = self._ros1.decoder_for(enc, ros1_schema)
        elif schema is not None and enc == "cdr" and schema.encoding == "ros2msg":
            name = normalize_msgtype(schema.name)
            store = get_typestore(Stores.EMPTY)
            store.register(get_types_from_msg(schema.data.decode(), name))

            def found(data: bytes, _store: Any = store, _name: str = name) -> Any:
                return _store.deserialize_cdr(data, _name)

        if found is None:
            msg = (
                f"{self.path}: topic {short(channel.topic)}: cannot decode message encoding "
                f"{short(enc)} with schema encoding {short(schema.encoding if schema else None)}"
            )
            raise BagError(msg)
        self._decoders[channel.id] = found
        return found

    def decode(self, message: RawMessage) -> list[Record]:
        """Records of one message on a scan, odometry, TF or map topic."""
        channel, data = message.payload
        assert isinstance(channel, Channel)
        msgtype = self._msgtype(channel)
        try:
            msg = self._decoder(channel)(data)
            return records_of(KIND_OF_TYPE[msgtype], msg, channel.topic, message.stamp, static=_static(channel))
        except BagError:
            raise
        except Exception as err:
            raise BagError(
                f"{self.path}: topic {short(channel.topic)}: cannot decode a {msgtype} message "
                f"at t={message.stamp / 1e9:.3f} s: {type(err).__name__}: {err}"
            ) from err

    def close(self) -> None:
        """Close the file."""
        self._file.close()
