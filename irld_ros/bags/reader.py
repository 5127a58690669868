"""Reading rosbag2 MCAP bags: :class:`BagReader`.

Reading accepts a bag directory (``metadata.yaml`` + ``.mcap`` files, as ``ros2 bag
record`` writes) or a bare ``.mcap`` file, written by rosbag2, by ``rosbags`` or by
:class:`irld_ros.bags.writer.BagWriter`.  Messages are decoded with ``mcap_ros2``'s
``DecoderFactory``, so nothing here imports rclpy.  Timestamps are integer nanoseconds.
Every failure is a :class:`~irld_ros.core.errors.BagError` naming the bag.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..core.bounds import load_yaml, read_text, short_repr, shorten
from ..core.errors import BagError

MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a bag.

    Attributes:
        name: topic name as recorded (usually absolute, ``/human/pose``).
        type: message type ``pkg/msg/Type``; serialization_format: ``cdr``.
        offered_qos_profiles: rosbag2's QoS YAML ('' if none recorded).
        type_hash: RIHS01 hash ('' if none recorded); message_count: messages in the bag.
    """

    name: str
    type: str
    serialization_format: str
    offered_qos_profiles: str
    type_hash: str
    message_count: int


@dataclass(frozen=True)
class BagMessage:
    """One message: topic, type, times (ns), CDR bytes and (if decoded) the message."""

    topic: str
    type: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    msg: Any = None


def _bag_files(path: Path) -> tuple[list[Path], dict[str, Any]]:
    """The .mcap files of a bag directory (metadata.yaml order) or a bare .mcap, and the
    directory's ``rosbag2_bagfile_information`` ({} without metadata.yaml)."""
    if not path.exists():
        raise BagError(f"bag {str(path)!r} does not exist")
    if path.is_file():
        return [path], {}
    meta = path / "metadata.yaml"
    if meta.is_file():
        where = f"bag {shorten(str(path))!r}"
        data = load_yaml(read_text(meta, "bag metadata file", BagError), f"{where}: metadata.yaml", BagError)
        info = data.get("rosbag2_bagfile_information") if isinstance(data, dict) else None
        if not isinstance(info, dict):
            raise BagError(f"{where}: metadata.yaml is not rosbag2 bag metadata (no 'rosbag2_bagfile_information' mapping)")
        storage = info.get("storage_identifier", "")
        names = info.get("relative_file_paths")
        if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
            raise BagError(f"{where}: metadata.yaml 'relative_file_paths' must be a list of file names, got {short_repr(names)}")
        files = [path / n for n in names]
        if storage != "mcap":
            raise BagError(f"{where} uses storage {short_repr(storage)}; only 'mcap' bags are supported")
        missing = [str(f.name) for f in files if not f.is_file()]
        if missing:
            raise BagError(f"{where}: metadata.yaml lists files that are missing: {short_repr(missing)}")
        return files, info
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"bag {str(path)!r} is a directory with neither metadata.yaml nor .mcap files")
    return files, {}


def _yaml_topics(info: dict[str, Any], path: Path) -> dict[str, tuple[str, str, int]]:
    """topic -> (offered_qos_profiles text, type hash, message count) from metadata.yaml."""
    out: dict[str, tuple[str, str, int]] = {}
    entries = info.get("topics_with_message_count") or []
    if not isinstance(entries, list):
        raise BagError(
            f"bag {shorten(str(path))!r}: metadata.yaml 'topics_with_message_count' must be a list of topics, got {short_repr(entries)}"
        )
    for entry in entries:
        try:
            meta = entry["topic_metadata"]
            qos = meta.get("offered_qos_profiles", "")
            if not isinstance(qos, str):  # version 9 may store the profiles as a YAML list
                qos = yaml.safe_dump(qos, sort_keys=False) if qos else ""
            out[str(meta["name"])] = (qos, str(meta.get("type_description_hash", "") or ""), int(entry.get("message_count", 0)))
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError):
            continue
    return out


class _ClampedFile:
    """A binary file whose reads never ask for more than is left in it.

    The MCAP reader reads a record by its length field; a damaged length would otherwise
    make it allocate that many bytes (gigabytes from a one-byte flip) before finding the
    file too short.
    """

    def __init__(self, fh: Any) -> None:
        self._fh = fh
        self._size = os.fstat(fh.fileno()).st_size

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        return int(self._fh.seek(offset, whence))

    def tell(self) -> int:
        return int(self._fh.tell())

    def read(self, n: int | None = -1) -> bytes:
        left = max(0, self._size - self._fh.tell())
        return bytes(self._fh.read(left if n is None or n < 0 else min(n, left)))


class BagReader:
    """Read a rosbag2 MCAP bag (directory with metadata.yaml, or a bare .mcap); a context manager.

    Attributes:
        path: the bag; files: its .mcap files.
        topics: topic name -> :class:`TopicInfo`.
        metadata: MCAP metadata records, name -> {key: value}.
        start_ns, end_ns: first and last log time (ns); message_count: all messages.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.files, info = _bag_files(self.path)
        from_yaml = _yaml_topics(info, self.path)
        self.topics: dict[str, TopicInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.start_ns = 0
        self.end_ns = 0
        self.message_count = 0
        counts: dict[str, int] = {}
        starts, ends = [], []
        for f in self.files:
            summary, metadata = self._read_summary(f)
            self.metadata.update(metadata)
            if summary.statistics is not None:
                for cid, n in summary.statistics.channel_message_counts.items():
                    if cid in summary.channels:
                        t = summary.channels[cid].topic
                        counts[t] = counts.get(t, 0) + n
                if summary.statistics.message_count:
                    starts.append(summary.statistics.message_start_time)
                    ends.append(summary.statistics.message_end_time)
                self.message_count += summary.statistics.message_count
            for ch in summary.channels.values():
                schema = summary.schemas.get(ch.schema_id)
                type_name = schema.name if schema is not None else ""
                self.topics.setdefault(
                    ch.topic,
                    TopicInfo(
                        ch.topic,
                        type_name,
                        ch.message_encoding,
                        ch.metadata.get("offered_qos_profiles", ""),
                        ch.metadata.get("topic_type_hash", ""),
                        0,
                    ),
                )
        for name, t in list(self.topics.items()):
            qos, thash, n = from_yaml.get(name, ("", "", 0))
            self.topics[name] = TopicInfo(
                t.name, t.type, t.serialization_format, t.offered_qos_profiles or qos, t.type_hash or thash, counts.get(name, n)
            )
        if starts:
            self.start_ns, self.end_ns = min(starts), max(ends)

    def _fail(self, file: Path, exc: BaseException) -> BagError:
        where = str(self.path) if file == self.path else f"{self.path}/{file.name}"
        detail = str(exc).strip() or type(exc).__name__
        if isinstance(exc, OSError) or type(exc).__name__ == "EndOfFile":
            detail = f"the file ends early ({file.stat().st_size} bytes; an interrupted recording?)"
        return BagError(f"bag {where!r} is truncated or corrupted: {detail}")

    def _read_summary(self, file: Path) -> tuple[Any, dict[str, dict[str, str]]]:
        from mcap.reader import make_reader

        try:
            fh = open(file, "rb")  # noqa: SIM115 - closed below
        except OSError as exc:
            raise BagError(f"cannot read bag {str(file)!r}: {exc.strerror}") from None
        try:
            with fh:
                if fh.read(8) != MAGIC:
                    raise BagError(f"bag {str(file)!r} is not an MCAP file (bad magic bytes)")
                size = fh.seek(0, os.SEEK_END)
                fh.seek(max(0, size - 8))
                if size < 16 or fh.read(8) != MAGIC:
                    raise BagError(
                        f"bag {str(file)!r} is truncated or corrupted: the file ends early ({size} bytes, no closing MCAP magic; an interrupted recording?)"
                    )
                fh.seek(0)
                reader = make_reader(_ClampedFile(fh), validate_crcs=True)
                summary = reader.get_summary()
                if summary is None:
                    raise BagError(f"bag {str(file)!r} is truncated or corrupted: it has no summary section (unfinished recording?)")
                metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except BagError:
            raise
        except Exception as exc:  # mcap raises many types (McapError, EndOfFile, OSError on seeks, struct.error, zstd errors)
            raise self._fail(file, exc) from None
        return summary, metadata

    def messages(self, topics: list[str] | None = None, *, decode: bool = False) -> Iterator[BagMessage]:
        """Messages of the given topics (all if None) in log-time order per file.

        Args:
            decode: also decode each message from its bag schema (``BagMessage.msg``).
        """
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        for f in self.files:
            factory = DecoderFactory()
            decoders: dict[int, Any] = {}
            try:
                with open(f, "rb") as fh:
                    reader = make_reader(_ClampedFile(fh), validate_crcs=True)
                    for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
                        type_name = schema.name if schema is not None else ""
                        msg = None
                        if decode:
                            if channel.id not in decoders:
                                decoders[channel.id] = self._decoder(factory, schema, channel)
                            try:
                                msg = decoders[channel.id](message.data)
                            except Exception as exc:
                                raise BagError(
                                    f"bag {str(self.path)!r}: a {type_name} message on {channel.topic!r} cannot be decoded: {exc}"
                                ) from None
                        yield BagMessage(channel.topic, type_name, message.log_time, message.publish_time, message.data, msg)
            except BagError:
                raise
            except OSError as exc:
                raise BagError(f"cannot read bag {str(f)!r}: {exc.strerror}") from None
            except Exception as exc:
                raise self._fail(f, exc) from None

    def _decoder(self, factory: Any, schema: Any, channel: Any) -> Any:
        type_name = schema.name if schema is not None else "(no schema)"
        if channel.message_encoding != "cdr" or schema is None or schema.encoding != "ros2msg":
            enc = schema.encoding if schema is not None else "none"
            raise BagError(
                f"bag {str(self.path)!r}: topic {channel.topic!r} has unknown message type {type_name!r} "
                f"(message encoding {channel.message_encoding!r}, schema encoding {enc!r}); only cdr with ros2msg schemas can be decoded"
            )
        try:
            decoder = factory.decoder_for(channel.message_encoding, schema)
        except Exception as exc:
            raise BagError(
                f"bag {str(self.path)!r}: topic {channel.topic!r} has unknown message type {type_name!r}: its definition cannot be parsed ({exc})"
            ) from None
        if decoder is None:
            raise BagError(f"bag {str(self.path)!r}: topic {channel.topic!r} has unknown message type {type_name!r}")
        return decoder

    def find_topic(self, name: str) -> TopicInfo | None:
        """The topic named ``name`` (relative names match ``/name`` and ``/ns/name``)."""
        rel = name.lstrip("/")
        exact = [t for t in self.topics.values() if t.name.lstrip("/") == rel]
        if exact:
            return exact[0]
        namespaced = [t for t in self.topics.values() if t.name.endswith("/" + rel)]
        return namespaced[0] if len(namespaced) == 1 else None

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: Any) -> None:
        return None
