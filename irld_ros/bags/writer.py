"""Writing rosbag2-compatible MCAP bags: :class:`BagWriter`.

Written bags follow rosbag2's MCAP storage (``rosbag2_storage_mcap``) so that ``ros2
bag info/play`` and independent readers (``rosbags``, Foxglove) open them:

- MCAP profile ``ros2``, message encoding ``cdr``;
- one schema per type, encoding ``ros2msg``, holding the complete definition
  (:func:`irld_ros.bags.schema.message_definition`);
- channel metadata ``offered_qos_profiles`` (rosbag2's QoS YAML, enums as integers)
  and ``topic_type_hash`` (the RIHS01 hash from ``share/<pkg>/msg/<Type>.json``);
- a ``rosbag2`` metadata record with ``ROS_DISTRO``, and a summary with statistics,
  chunk indexes and message indexes.

Messages are serialized from plain dicts by ``mcap_ros2``'s schema-driven CDR encoder
(built from the very schema text written to the bag), so nothing here imports rclpy.
Timestamps are integer nanoseconds.  Every failure is a
:class:`~irld_ros.core.errors.BagError` naming the bag; a writer writes to a hidden
``.part`` file and renames it only when the bag is complete.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import yaml

from ..core.errors import BagError
from ..interfaces import LATCHED, PERSON_MODEL
from ..node.person_model import FIELDS
from .schema import Qos, canonical_type, message_definition, type_hash

ROS_DISTRO = "jazzy"


def person_model_message(fields: dict[str, Any], *, frame_id: str, stamp_ns: int) -> dict[str, Any]:
    """An ``irld_msgs/msg/PersonModel`` as :meth:`BagWriter.write` takes it: ``fields`` (those of
    :func:`~irld_ros.node.person_model.person_model_fields`) under a header of ``frame_id`` and ``stamp_ns``."""
    header = {"stamp": {"sec": int(stamp_ns) // 1_000_000_000, "nanosec": int(stamp_ns) % 1_000_000_000}, "frame_id": frame_id}
    return {"header": header, **{name: fields[name] for name in FIELDS}}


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

        from .. import __version__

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

    def write_person_model(
        self, fields: dict[str, Any], *, frame_id: str, stamp_ns: int, log_time_ns: int, topic: str = "/estimator/person_model"
    ) -> None:
        """Write one person model (:func:`person_model_message`) on ``topic``, latched as the node offers it."""
        self.add_topic(topic, PERSON_MODEL.type, LATCHED)
        self.write(topic, person_model_message(fields, frame_id=frame_id, stamp_ns=stamp_ns), log_time_ns=log_time_ns)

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
