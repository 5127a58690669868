"""The transition log's record format: framed, checksummed records and their recovery from
damaged bytes (see :mod:`irld_ros.node.persistence`)."""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, replace

from ...core.demos import UNOBSERVED_ACTION
from ...core.pairing import NO_POSE, ObservedPose
from ..buffers import TransitionRecord


@dataclass(frozen=True)
class LogScan:
    """What :func:`scan_records` found in a log's bytes."""

    records: list[TransitionRecord]
    """Every record whose checksum holds, in file order."""
    end: int
    """Offset just after the last intact record (``HEADER_SIZE`` when there is none)."""
    skipped_bytes: int
    """Damaged bytes: between intact records, or a tail of at least one record's size."""
    skipped_records: int
    """Records lost in the damaged bytes: the gap in ``seq`` between the intact records
    around a damaged stretch (a log's sequence numbers are consecutive), or, where that
    gap is not known (before the first or after the last intact record, or ``seq`` not
    increasing), the stretch's length in records rounded up."""
    torn_bytes: int
    """A tail shorter than one record after the last intact record: a write cut short."""


MAGIC = b"IRLDLOG2"
"""The log's format: (seq, s, a, s', episode, stamp, task) and the observed poses of s and s'."""
MAGIC_V1 = b"IRLDLOG1"
"""The format before poses were kept: read, and rewritten as :data:`MAGIC`, on open."""
HEADER_SIZE = len(MAGIC) + 32
_PREFIX = struct.Struct("<II")


@dataclass(frozen=True)
class _Layout:
    """One record format: its payload, framed size and the length field that starts a record."""

    payload: struct.Struct
    framed: struct.Struct
    n_ints: int

    @property
    def size(self) -> int:
        return self.framed.size

    @property
    def length_tag(self) -> bytes:
        return struct.pack("<I", self.payload.size)

    def record(self, fields: tuple) -> TransitionRecord:
        ints, floats = fields[: self.n_ints], fields[self.n_ints :]
        if not floats:
            return TransitionRecord(*ints)
        seq, s, a, s_next, episode, stamp_ns, task = ints
        return TransitionRecord(seq, s, a, s_next, episode, stamp_ns, _pose(floats[:3]), _pose(floats[3:]), task)


def _pose(values: tuple) -> ObservedPose:
    """A logged pose; :data:`NO_POSE` itself where none was kept (so records compare equal)."""
    return NO_POSE if math.isnan(values[0]) else ObservedPose(*values)


_V2 = _Layout(struct.Struct("<qqqqqqqdddddd"), struct.Struct("<IIqqqqqqqdddddd"), 7)
_V1 = _Layout(struct.Struct("<qqqqqq"), struct.Struct("<IIqqqqqq"), 6)
RECORD_SIZE = _V2.size
"""Bytes of one framed record (112)."""


def encode_record(r: TransitionRecord) -> bytes:
    """Length-prefixed, checksummed bytes of one record."""
    payload = _V2.payload.pack(r.seq, r.s, r.a, r.s_next, r.episode, r.stamp_ns, r.task, *r.pose, *r.pose_next)
    return _PREFIX.pack(len(payload), zlib.crc32(payload)) + payload


def _record_at(data: memoryview, offset: int, layout: _Layout = _V2) -> TransitionRecord | None:
    length, crc, *fields = layout.framed.unpack_from(data, offset)
    if length != layout.payload.size or zlib.crc32(data[offset + _PREFIX.size : offset + layout.size]) != crc:
        return None
    return layout.record(tuple(fields))


def _slots(n_bytes: int, layout: _Layout = _V2) -> int:
    return -(-n_bytes // layout.size)


def scan_records(data: bytes, *, layout: _Layout = _V2) -> LogScan:
    """Recover every intact record of a log's bytes (header not checked), resynchronising
    after damage on the next offset whose length field reads the payload size and whose CRC
    holds (a false match needs a CRC-32 collision, odds 2**-32 per candidate offset).

    Time is linear in ``len(data)`` (candidate offsets are found with ``bytes.find``);
    memory is the records returned.
    """
    records: list[TransitionRecord] = []
    view = memoryview(data)
    n = len(data)
    size, tag = layout.size, layout.length_tag
    last_start = n - size  # the last offset where a whole record fits
    offset = end = HEADER_SIZE
    skipped_bytes = skipped_records = 0
    while offset <= last_start:
        record = _record_at(view, offset, layout)
        if record is None:
            probe = offset
            while record is None:
                probe = data.find(tag, probe + 1, last_start + len(tag))
                if probe < 0:
                    break
                record = _record_at(view, probe, layout)
            if record is None:
                break
            skipped_bytes += probe - offset
            gap = record.seq - records[-1].seq - 1 if records else -1
            skipped_records += gap if gap >= 0 else _slots(probe - offset, layout)
            offset = probe
        records.append(record)
        offset += size
        end = offset
    tail = max(n - end, 0)
    torn = tail if tail < size else 0
    if not torn:
        skipped_bytes += tail
        skipped_records += _slots(tail, layout)
    return LogScan(records, end, skipped_bytes, skipped_records, torn)


def possible_record(r: TransitionRecord, n_states: int | None) -> bool:
    """A record whose content can be a transition of a map of ``n_states`` states (None: any
    number): states in range, an action of the five or unobserved, counts not negative."""
    states_ok = n_states is None or (0 <= r.s < n_states and 0 <= r.s_next < n_states)
    return states_ok and UNOBSERVED_ACTION <= r.a < 5 and r.seq >= 0 and r.episode >= 0


def without_impossible(scan: LogScan, n_states: int | None) -> LogScan:
    """``scan`` with the records whose checksum holds but whose content is impossible
    (:func:`possible_record`) counted as damaged, as records with a failed checksum are."""
    ok = [r for r in scan.records if possible_record(r, n_states)]
    bad = len(scan.records) - len(ok)
    if not bad:
        return scan
    return replace(scan, records=ok, skipped_records=scan.skipped_records + bad, skipped_bytes=scan.skipped_bytes + bad * RECORD_SIZE)


def decode_records(data: bytes) -> tuple[list[TransitionRecord], int]:
    """Intact records of a log's bytes and the offset just after the last intact one."""
    scan = scan_records(data)
    return scan.records, scan.end
