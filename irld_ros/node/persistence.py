"""Crash-safe state of the estimator node: a transition log and an estimate snapshot.

Transition log ``transitions.log`` (append-only, little-endian)::

    header  : b"IRLDLOG1" + 32-byte SHA-256 of the map (see :func:`map_fingerprint`)
    record* : u32 payload length | u32 CRC-32 of the payload | payload
    payload : i64 seq | i64 s | i64 a | i64 s_next | i64 episode | i64 stamp_ns

Each record is handed to the kernel with one ``write`` as soon as the transition is
accepted, so a process killed with SIGKILL loses none; ``fsync`` runs every
``log_sync_period`` seconds (and on ``~/save`` and shutdown), bounding the loss on power
failure.  On open, records are read until the first one that is short, has a wrong
length or a wrong checksum: that torn tail is cut off.  A log written for another map
(other fingerprint) is moved aside to ``transitions.log.stale-<time>`` and a new one
started.  A reset, or compaction when the log holds more than twice the buffer bound,
replaces the log atomically (write a temporary file, fsync, rename, fsync the directory).

Estimate snapshot ``estimate.json``: the last published estimate with the sequence
number of the newest transition it used, written atomically the same way after each
update, so it is either the old or the new snapshot, never a torn one.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..core.estimators import Estimate
from ..core.gridworld import TileMap, map_to_dict
from .buffers import TransitionRecord

MAGIC = b"IRLDLOG1"
HEADER_SIZE = len(MAGIC) + 32
_PAYLOAD = struct.Struct("<qqqqqq")
_PREFIX = struct.Struct("<II")
SNAPSHOT_VERSION = 1


def map_fingerprint(tile_map: TileMap) -> bytes:
    """SHA-256 of the map's tile types, rewards and wrap (what the transitions refer to)."""
    data = map_to_dict(tile_map)
    key = {k: data[k] for k in ("tiles", "legend", "rewards", "wrap")}
    return hashlib.sha256(yaml.safe_dump(key, sort_keys=True).encode()).digest()


def encode_record(r: TransitionRecord) -> bytes:
    """Length-prefixed, checksummed bytes of one record."""
    payload = _PAYLOAD.pack(r.seq, r.s, r.a, r.s_next, r.episode, r.stamp_ns)
    return _PREFIX.pack(len(payload), zlib.crc32(payload)) + payload


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via tmp + fsync + rename + directory fsync."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view) :]
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    _fsync_dir(path.parent)


class TransitionLog:
    """The append-only transition log of one state directory."""

    def __init__(self, directory: Path, fingerprint: bytes) -> None:
        self.directory = Path(directory)
        self.path = self.directory / "transitions.log"
        self.fingerprint = fingerprint
        self.torn_bytes = 0
        self.moved_aside: Path | None = None
        self._fd: int | None = None
        self._dirty = False

    def open(self) -> list[TransitionRecord]:
        """Open (creating if needed) and return every intact record, oldest first."""
        self.directory.mkdir(parents=True, exist_ok=True)
        records: list[TransitionRecord] = []
        if self.path.exists():
            data = self.path.read_bytes()
            if len(data) < HEADER_SIZE or data[: len(MAGIC)] != MAGIC or data[len(MAGIC) : HEADER_SIZE] != self.fingerprint:
                self.moved_aside = self.path.with_name(f"transitions.log.stale-{time.strftime('%Y%m%dT%H%M%S')}")
                os.replace(self.path, self.moved_aside)
            else:
                records, good = decode_records(data)
                if good < len(data):
                    self.torn_bytes = len(data) - good
                    with open(self.path, "r+b") as f:
                        f.truncate(good)
                        os.fsync(f.fileno())
        if not self.path.exists():
            atomic_write(self.path, MAGIC + self.fingerprint)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
        return records

    def append(self, records: list[TransitionRecord]) -> None:
        """Hand records to the kernel now (one write); fsync happens in :meth:`sync`."""
        if self._fd is None or not records:
            return
        data = b"".join(encode_record(r) for r in records)
        view = memoryview(data)
        while view:
            view = view[os.write(self._fd, view) :]
        self._dirty = True

    def sync(self) -> None:
        """fsync the log if records were appended since the last sync."""
        if self._fd is not None and self._dirty:
            os.fsync(self._fd)
            self._dirty = False

    def rewrite(self, records: list[TransitionRecord]) -> None:
        """Atomically replace the log by exactly ``records`` (reset, compaction)."""
        self.close()
        atomic_write(self.path, MAGIC + self.fingerprint + b"".join(encode_record(r) for r in records))
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)

    def close(self) -> None:
        """fsync and close."""
        if self._fd is not None:
            self.sync()
            os.close(self._fd)
            self._fd = None


def decode_records(data: bytes) -> tuple[list[TransitionRecord], int]:
    """Intact records of a log's bytes and the offset just after the last intact one."""
    records: list[TransitionRecord] = []
    offset = HEADER_SIZE
    n = len(data)
    while offset + _PREFIX.size <= n:
        length, crc = _PREFIX.unpack_from(data, offset)
        start = offset + _PREFIX.size
        if length != _PAYLOAD.size or start + length > n:
            break
        payload = data[start : start + length]
        if zlib.crc32(payload) != crc:
            break
        records.append(TransitionRecord(*_PAYLOAD.unpack(payload)))
        offset = start + length
    return records, offset


# ------------------------------------------------------------------- snapshot


def _array(x: np.ndarray) -> list[Any]:
    return np.asarray(x, dtype=np.float64).tolist()


def estimate_to_snapshot(
    estimate: Estimate, *, last_seq: int, stamp_ns: int, n_transitions: int, fingerprint: bytes, config: dict[str, Any]
) -> dict[str, Any]:
    """JSON-ready snapshot of an estimate (floats round-trip exactly through JSON)."""
    return {
        "version": SNAPSHOT_VERSION,
        "map_sha256": fingerprint.hex(),
        "last_seq": int(last_seq),
        "stamp_ns": int(stamp_ns),
        "n_transitions": int(n_transitions),
        "config": config,
        "method": estimate.method,
        "tile_names": list(estimate.tile_names),
        "theta": _array(estimate.theta),
        "probs": _array(estimate.probs),
        "prob_std": _array(estimate.prob_std),
        "information_share": _array(estimate.information_share),
        "identifiable": [bool(v) for v in estimate.identifiable],
        "reward": _array(estimate.reward),
        "Q": _array(estimate.Q),
        "V": _array(estimate.V),
        "pi": _array(estimate.pi),
        "log_likelihood": {k: float(v) for k, v in estimate.log_likelihood.items()},
        "iterations": int(estimate.iterations),
        "converged": bool(estimate.converged),
        "wall_time_s": float(estimate.wall_time_s),
        "message": estimate.message,
    }


def estimate_from_snapshot(d: dict[str, Any]) -> Estimate:
    """The :class:`Estimate` stored in a snapshot (for republishing and warm starts)."""
    return Estimate(
        method=str(d["method"]),
        tile_names=tuple(d["tile_names"]),
        theta=np.array(d["theta"], dtype=np.float64),
        probs=np.array(d["probs"], dtype=np.float64),
        prob_std=np.array(d["prob_std"], dtype=np.float64),
        information_share=np.array(d["information_share"], dtype=np.float64),
        identifiable=np.array(d["identifiable"], dtype=bool),
        reward=np.array(d["reward"], dtype=np.float64),
        Q=np.array(d["Q"], dtype=np.float64),
        V=np.array(d["V"], dtype=np.float64),
        pi=np.array(d["pi"], dtype=np.float64),
        log_likelihood={k: float(v) for k, v in d["log_likelihood"].items()},
        iterations=int(d["iterations"]),
        converged=bool(d["converged"]),
        wall_time_s=float(d["wall_time_s"]),
        message=str(d.get("message", "")),
    )


def write_snapshot(directory: Path, snapshot: dict[str, Any]) -> Path:
    """Atomically write ``estimate.json``; returns its path."""
    path = Path(directory) / "estimate.json"
    atomic_write(path, json.dumps(snapshot).encode())
    return path


def read_snapshot(directory: Path, fingerprint: bytes) -> dict[str, Any] | None:
    """The snapshot of this map, or None if there is none (or it is for another map)."""
    path = Path(directory) / "estimate.json"
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(d, dict) or d.get("version") != SNAPSHOT_VERSION or d.get("map_sha256") != fingerprint.hex():
        return None
    return d


def remove_snapshot(directory: Path) -> None:
    """Delete ``estimate.json`` if present (reset)."""
    try:
        (Path(directory) / "estimate.json").unlink()
    except FileNotFoundError:
        pass
