"""rosbag2-compatible MCAP bags: :class:`BagWriter` and :class:`BagReader`.

Written bags follow rosbag2's MCAP storage (``rosbag2_storage_mcap``) so that ``ros2
bag info/play`` and independent readers (``rosbags``, Foxglove) open them:

- MCAP profile ``ros2``, message encoding ``cdr``;
- one schema per type, encoding ``ros2msg``, holding the complete definition: the
  type's ``.msg`` text, then for each dependency (depth first, sorted, each once) a
  line of 80 ``=``, a line ``MSG: pkg/Type`` and that type's ``.msg`` text -- the
  layout rosbag2's local message definition source produces from the installed
  ``share/<pkg>/msg/*.msg`` files (:mod:`irld_ros.bag_schema`, re-exported here);
- channel metadata ``offered_qos_profiles`` (rosbag2's QoS YAML, enums as integers)
  and ``topic_type_hash`` (the RIHS01 hash from ``share/<pkg>/msg/<Type>.json``);
- a ``rosbag2`` metadata record with ``ROS_DISTRO``, and a summary with statistics,
  chunk indexes and message indexes.

Messages are serialized from plain dicts by ``mcap_ros2``'s schema-driven CDR encoder
(built from the very schema text written to the bag) and decoded with its
``DecoderFactory``, so nothing here imports rclpy.  Reading accepts a bag directory
(``metadata.yaml`` + ``.mcap`` files, as ``ros2 bag record`` writes) or a bare
``.mcap`` file.  Timestamps are integer nanoseconds throughout.

Every failure is a :class:`~irld_ros.core.errors.BagError` naming the bag; a writer
writes to a hidden ``.part`` file and renames it only when the bag is complete.  What
``irld_ros`` keeps in a bag (topics, ground-truth record) is in :mod:`irld_ros.bag_data`.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from .bag_schema import (  # noqa: F401 - re-exported: the public API of bag I/O
    DURABILITY,
    HISTORY,
    INFINITE,
    RELIABILITY,
    SEPARATOR,
    Qos,
    canonical_type,
    message_definition,
    parse_qos,
    playback_qos,
    type_hash,
)
from .core.errors import BagError

ROS_DISTRO = "jazzy"
MAGIC = b"\x89MCAP0\r\n"

# ---------------------------------------------------------------------- writing


class BagWriter:
    """Write a rosbag2-compatible bag; a context manager.

    ``path`` ending in ``.mcap`` gives a single MCAP file; any other name gives a bag
    directory as ``ros2 bag record -o NAME`` writes it (``NAME/metadata.yaml`` and
    ``NAME/NAME_0.mcap``), which ``rosbags`` can also open.  The bag appears at
    ``path`` only when the writer is closed without an error; until then it is a hidden
    ``.<name>.part`` beside it, removed on failure.

    Example::

        with BagWriter("out.mcap") as bag:
            bag.add_topic("/human/episode", "std_msgs/msg/String", Qos(depth=10))
            bag.write("/human/episode", {"data": "start"}, log_time_ns=t)
    """

    def __init__(self, path: str | Path, *, compression: str = "zstd", chunk_size: int = 1 << 20) -> None:
        from mcap.writer import CompressionType, Writer

        from . import __version__

        self.path = Path(path)
        self.directory = self.path.suffix != ".mcap"
        if not self.path.parent.is_dir():
            raise BagError(f"cannot write bag {str(self.path)!r}: directory {str(self.path.parent)!r} does not exist")
        if self.directory and self.path.exists():
            raise BagError(
                f"cannot write bag {str(self.path)!r}: it already exists (give a new name, or a name ending in .mcap for a single file)"
            )
        if not self.directory and self.path.is_dir():
            raise BagError(f"cannot write bag {str(self.path)!r}: it is a directory")
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in kinds:
            raise BagError(f"compression must be one of {sorted(kinds)}, got {compression!r}")
        self.tmp = self.path.with_name(f".{self.path.name}.part")
        if self.directory:
            if self.tmp.exists():
                shutil.rmtree(self.tmp)
            self.tmp.mkdir()
            self.mcap_name = f"{self.path.name}_0.mcap"
            self._file = open(self.tmp / self.mcap_name, "wb")  # noqa: SIM115 - closed in close()/abort()
        else:
            self.mcap_name = self.path.name
            self._file = open(self.tmp, "wb")  # noqa: SIM115 - closed in close()/abort()
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=kinds[compression])
        self._writer.start(profile="ros2", library=f"irld_ros {__version__}")
        self._writer.add_metadata("rosbag2", {"ROS_DISTRO": ROS_DISTRO})
        self._schemas: dict[str, int] = {}
        self._encoders: dict[str, Any] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._qos: dict[str, str] = {}
        self._sequence: dict[str, int] = {}
        self._closed = False
        self.message_count = 0
        self.start_ns: int | None = None
        self.end_ns: int | None = None

    def add_topic(self, topic: str, type_name: str, qos: Qos | str) -> None:
        """Register a topic (schema on first use of its type, channel with QoS and type hash).

        Args:
            qos: a :class:`Qos` or an ``offered_qos_profiles`` YAML text to copy.
        """
        type_name = canonical_type(type_name)
        if topic in self._channels:
            if self._channels[topic][1] != type_name:
                raise BagError(f"topic {topic!r} was registered as {self._channels[topic][1]}, not {type_name}")
            return
        if type_name not in self._schemas:
            text = message_definition(type_name)
            self._schemas[type_name] = self._writer.register_schema(type_name, "ros2msg", text.encode())
        qos_text = qos.to_yaml() if isinstance(qos, Qos) else qos
        metadata = {"offered_qos_profiles": qos_text, "topic_type_hash": type_hash(type_name)}
        channel = self._writer.register_channel(topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name], metadata=metadata)
        self._channels[topic] = (channel, type_name)
        self._qos[topic] = qos_text
        self._sequence[topic] = 0

    def _encoder(self, type_name: str) -> Any:
        if type_name not in self._encoders:
            from mcap_ros2._dynamic import serialize_dynamic

            encoders = serialize_dynamic(type_name, message_definition(type_name))
            short = type_name.split("/")[0] + "/" + type_name.split("/")[-1]
            self._encoders[type_name] = encoders.get(type_name) or encoders[short]
        return self._encoders[type_name]

    def write(self, topic: str, message: dict[str, Any] | bytes, *, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Write one message: a dict of fields (serialized to CDR here) or CDR bytes."""
        if topic not in self._channels:
            raise BagError(f"topic {topic!r} was not added to bag {str(self.path)!r} before writing to it")
        channel, type_name = self._channels[topic]
        if isinstance(message, (bytes, bytearray, memoryview)):
            data = bytes(message)
        else:
            try:
                data = self._encoder(type_name)(message)
            except Exception as exc:  # the encoder raises plain exceptions on bad field values
                raise BagError(f"cannot serialize a {type_name} message for {topic!r}: {exc}") from None
        self._writer.add_message(
            channel_id=channel,
            log_time=int(log_time_ns),
            publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
            sequence=self._sequence[topic],
            data=data,
        )
        self._sequence[topic] += 1
        self.message_count += 1
        self.start_ns = int(log_time_ns) if self.start_ns is None else min(self.start_ns, int(log_time_ns))
        self.end_ns = int(log_time_ns) if self.end_ns is None else max(self.end_ns, int(log_time_ns))

    def add_metadata(self, name: str, entries: dict[str, str]) -> None:
        """Write an MCAP metadata record (string keys and values)."""
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in entries.items()):
            raise BagError(f"metadata record {name!r} must map strings to strings")
        self._writer.add_metadata(name, entries)

    def _metadata_yaml(self) -> str:
        """rosbag2's metadata.yaml (version 8) for a bag directory."""
        start = self.start_ns or 0
        duration = (self.end_ns or 0) - start
        topics = [
            {
                "message_count": self._sequence[t],
                "topic_metadata": {
                    "name": t,
                    "offered_qos_profiles": self._qos[t],
                    "serialization_format": "cdr",
                    "type": type_name,
                    "type_description_hash": type_hash(type_name),
                },
            }
            for t, (_, type_name) in self._channels.items()
        ]
        info = {
            "compression_format": "",
            "compression_mode": "",
            "custom_data": {},
            "duration": {"nanoseconds": duration},
            "files": [
                {
                    "duration": {"nanoseconds": duration},
                    "message_count": self.message_count,
                    "path": self.mcap_name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                }
            ],
            "message_count": self.message_count,
            "relative_file_paths": [self.mcap_name],
            "ros_distro": ROS_DISTRO,
            "starting_time": {"nanoseconds_since_epoch": start},
            "storage_identifier": "mcap",
            "topics_with_message_count": topics,
            "version": 8,
        }
        return yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False)

    def close(self) -> Path:
        """Finish the summary (and metadata.yaml) and move the bag into place; returns its path."""
        if not self._closed:
            self._writer.finish()
            self._file.close()
            if self.directory:
                (self.tmp / "metadata.yaml").write_text(self._metadata_yaml())
            os.replace(self.tmp, self.path)
            self._closed = True
        return self.path

    def abort(self) -> None:
        """Discard everything written (no file is left behind)."""
        if not self._closed:
            self._closed = True
            self._file.close()
            if self.directory:
                shutil.rmtree(self.tmp, ignore_errors=True)
            else:
                self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# ---------------------------------------------------------------------- reading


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
        try:
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            storage = info.get("storage_identifier", "")
            files = [path / f for f in info["relative_file_paths"]]
        except (yaml.YAMLError, KeyError, TypeError) as exc:
            raise BagError(f"bag {str(path)!r}: metadata.yaml is not rosbag2 bag metadata ({exc!s})") from None
        if storage != "mcap":
            raise BagError(f"bag {str(path)!r} uses storage {storage!r}; only 'mcap' bags are supported")
        missing = [str(f.name) for f in files if not f.is_file()]
        if missing:
            raise BagError(f"bag {str(path)!r}: metadata.yaml lists files that are missing: {missing}")
        return files, info
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"bag {str(path)!r} is a directory with neither metadata.yaml nor .mcap files")
    return files, {}


def _yaml_topics(info: dict[str, Any]) -> dict[str, tuple[str, str, int]]:
    """topic -> (offered_qos_profiles text, type hash, message count) from metadata.yaml."""
    out: dict[str, tuple[str, str, int]] = {}
    for entry in info.get("topics_with_message_count") or []:
        try:
            meta = entry["topic_metadata"]
            qos = meta.get("offered_qos_profiles", "")
            if not isinstance(qos, str):  # version 9 may store the profiles as a YAML list
                qos = yaml.safe_dump(qos, sort_keys=False) if qos else ""
            out[str(meta["name"])] = (qos, str(meta.get("type_description_hash", "") or ""), int(entry.get("message_count", 0)))
        except (KeyError, TypeError, ValueError, AttributeError):
            continue
    return out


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
        from_yaml = _yaml_topics(info)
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
                reader = make_reader(fh, validate_crcs=True)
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
                    reader = make_reader(fh, validate_crcs=True)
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


def open_bag(path: str | Path) -> BagReader:
    """Open a bag for reading (directory with metadata.yaml or a bare .mcap)."""
    return BagReader(path)
