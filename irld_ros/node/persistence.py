"""Crash-safe state of the estimator node: a locked state directory, a transition log
and an estimate snapshot.

State directory (:class:`StateDir`): ``state_dir``, or by default
``$ROS_HOME/irld_ros/<fully qualified node name>`` (``ROS_HOME`` defaults to ``~/.ros``),
so ``/person1/estimator`` keeps its state in ``~/.ros/irld_ros/person1/estimator`` and
``/estimator`` in ``~/.ros/irld_ros/estimator``.  It is created with mode 0700; a path
that is a symbolic link, not a directory, under a file, owned by another user or not
writable is refused with one sentence (:class:`~irld_ros.core.errors.StateDirError`).
The node holds an exclusive ``flock`` on ``state.lock`` inside it for its whole life,
so a second node on the same directory refuses to start.  (Every file name here has a
dot, which no ROS node name has, so the state directory of ``/a`` never collides with the
files of ``/a/b``'s directory inside it.)

Transition log ``transitions.log`` (append-only, little-endian)::

    header  : b"IRLDLOG1" + 32-byte SHA-256 of the map (see :func:`map_fingerprint`)
    record* : u32 payload length (48) | u32 CRC-32 of the payload | payload
    payload : i64 seq | i64 s | i64 a | i64 s_next | i64 episode | i64 stamp_ns

Each record is handed to the kernel with one ``write`` as soon as the transition is
accepted, so a process killed with SIGKILL loses none; ``fsync`` runs every
``log_sync_period`` seconds (and on ``~/save`` and shutdown), bounding the loss on power
failure.  A write that fails (a full disk) raises nothing: the records stay in memory
(:attr:`TransitionLog.pending`), the reason is in :attr:`TransitionLog.error`, and the
write is retried on a later append or sync; bytes already written are never rewritten.

On open (:func:`scan_records`) every record whose checksum holds is recovered: after a
damaged record the reader resynchronises on the next position that frames an intact
record.  Fewer than one record's bytes after the last intact record are a torn tail
(a write cut short) and are cut off.  Any other damage is counted
(:attr:`TransitionLog.skipped_records`), the damaged file is kept aside
(``transitions.log.damaged-<time>``) and the log is rewritten with the intact records.  A
log that is empty, has no valid header, is a symbolic link, or was written for another
map (other fingerprint) is moved aside whole (``.damaged-``, ``.link-``, ``.stale-``) and
a new one started.  Set-aside names carry the time to the nanosecond and a counter, and a
name that exists is never reused.  A reset, or compaction when the log holds more than
twice the buffer bound, replaces the log atomically.

Atomic replacement (:func:`atomic_write`): write ``<name>.tmp`` (created afresh with
``O_EXCL``, so a planted file or symbolic link there is never written through), fsync,
rename over ``<name>`` (which replaces a symbolic link rather than following it), fsync
the directory.  A failed write removes the temporary; stale temporaries (a SIGKILL during
a save) are removed when the state directory is opened.

Estimate snapshot ``estimate.json``: the last published estimate with the sequence
number of the newest transition it used, written atomically after each update, so it is
either the old or the new snapshot, never a torn one.  ``map.yaml`` (``~/save``): the map
in the core's YAML format, written atomically too.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import stat
import struct
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..core.errors import StateDirError
from ..core.estimators import Estimate
from ..core.gridworld import TileMap, map_to_dict
from .buffers import TransitionRecord

MAGIC = b"IRLDLOG1"
HEADER_SIZE = len(MAGIC) + 32
_PAYLOAD = struct.Struct("<qqqqqq")
_PREFIX = struct.Struct("<II")
_RECORD = struct.Struct("<IIqqqqqq")
RECORD_SIZE = _RECORD.size
"""Bytes of one framed record (56)."""
_LENGTH_TAG = struct.pack("<I", _PAYLOAD.size)
SNAPSHOT_VERSION = 1

LOG_NAME = "transitions.log"
SNAPSHOT_NAME = "estimate.json"
MAP_NAME = "map.yaml"
LOCK_NAME = "state.lock"
TMP_SUFFIX = ".tmp"
TEMPORARIES = tuple(name + TMP_SUFFIX for name in (LOG_NAME, SNAPSHOT_NAME, MAP_NAME))
"""The temporaries :func:`atomic_write` leaves behind only when killed mid-write."""

_NOFOLLOW = os.O_NOFOLLOW | os.O_CLOEXEC


def map_fingerprint(tile_map: TileMap) -> bytes:
    """SHA-256 of the map's tile types (names and per-cell indices), rewards and wrap (what
    the transitions refer to), hashed from the arrays' bytes: linear in the cells."""
    head = {"tile_names": list(tile_map.tile_names), "shape": list(tile_map.shape), "wrap": tile_map.wrap}
    digest = hashlib.sha256(json.dumps(head, sort_keys=True).encode())
    digest.update(np.ascontiguousarray(tile_map.tiles, dtype="<i8").tobytes())
    digest.update(np.ascontiguousarray(tile_map.rewards, dtype="<f8").tobytes())
    return digest.digest()


def encode_record(r: TransitionRecord) -> bytes:
    """Length-prefixed, checksummed bytes of one record."""
    payload = _PAYLOAD.pack(r.seq, r.s, r.a, r.s_next, r.episode, r.stamp_ns)
    return _PREFIX.pack(len(payload), zlib.crc32(payload)) + payload


# ------------------------------------------------------------------- files


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _unlink(path: Path) -> None:
    """Remove ``path`` (a symbolic link itself, never its target) if it exists."""
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


def _write_all(fd: int, data: bytes | bytearray | memoryview) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


def atomic_write(path: Path, data: bytes) -> None:
    """Replace ``path`` by ``data``: a fresh ``<name>.tmp`` (``O_EXCL``), fsync, rename,
    fsync of the directory.  On failure the temporary is removed and ``OSError`` raised;
    ``path`` then still holds its old content."""
    path = Path(path)
    tmp = path.with_name(path.name + TMP_SUFFIX)
    _unlink(tmp)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW, 0o600)
    try:
        try:
            _write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException:
        try:
            _unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_dir(path.parent)


def _aside_candidates(path: Path, kind: str):
    """``<name>.<kind>-<YYYYmmddTHHMMSS>.<nanoseconds>[-<n>]`` names, n = 1, 2, ..."""
    t = time.time_ns()
    base = f"{path.name}.{kind}-{time.strftime('%Y%m%dT%H%M%S', time.localtime(t // 10**9))}.{t % 10**9:09d}"
    yield path.with_name(base)
    n = 1
    while True:
        yield path.with_name(f"{base}-{n}")
        n += 1


def _link_aside(path: Path, kind: str) -> Path:
    """Give ``path``'s file a second, never-colliding name beside it (a hard link, or a
    byte copy where the file system has none); returns it."""
    for candidate in _aside_candidates(path, kind):
        try:
            os.link(path, candidate, follow_symlinks=False)
            return candidate
        except FileExistsError:
            continue
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
                raise
        try:
            fd = os.open(candidate, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW, 0o600)
        except FileExistsError:
            continue
        try:
            _write_all(fd, _read_regular(path))
            os.fsync(fd)
        except BaseException:
            os.close(fd)
            _unlink(candidate)
            raise
        os.close(fd)
        return candidate
    raise AssertionError("unreachable")


def _move_aside(path: Path, kind: str) -> Path:
    """Rename ``path`` (a file, a directory or a symbolic link itself) to a never-colliding
    name beside it; returns the new name."""
    for candidate in _aside_candidates(path, kind):
        try:
            os.link(path, candidate, follow_symlinks=False)
        except FileExistsError:
            continue
        except OSError:
            if os.path.lexists(candidate):
                continue
            os.rename(path, candidate)  # no hard links here (or a directory): the name is free
            return candidate
        os.unlink(path)
        return candidate
    raise AssertionError("unreachable")


def _read_regular(path: Path) -> bytes:
    """The bytes of the regular file ``path``; ``OSError`` (ELOOP for a symbolic link,
    EINVAL for anything that is not a regular file) otherwise."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | _NOFOLLOW)
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
            raise OSError(errno.EINVAL, "not a regular file", str(path))
        return f.read()


# ------------------------------------------------------------------- state directory


def default_state_dir(fully_qualified_name: str) -> Path:
    """``$ROS_HOME/irld_ros/<namespace>/<node>`` (``ROS_HOME`` defaults to ``~/.ros``):
    ``/person1/estimator`` -> ``~/.ros/irld_ros/person1/estimator``."""
    home = os.environ.get("ROS_HOME") or os.path.join(os.path.expanduser("~"), ".ros")
    parts = [p for p in fully_qualified_name.split("/") if p]
    if not parts or any(p in (".", "..") for p in parts):
        raise StateDirError(f"node name {fully_qualified_name!r} does not name a state directory; expected e.g. '/person1/estimator'")
    return Path(home, "irld_ros", *parts)


class StateDir:
    """The state directory of one estimator node, validated, created and locked.

    :meth:`acquire` refuses (``StateDirError``, one sentence) a path that is a symbolic
    link, not a directory, under a file, owned by another user, not writable, or locked by
    another node; it creates a missing directory with mode 0700, takes an exclusive
    ``flock`` on ``state.lock`` (held until :meth:`release` or the process ends) and
    removes stale temporaries.  Usable as a context manager.
    """

    def __init__(self, path: str | Path, *, owner: str = "") -> None:
        self.path = Path(path).expanduser().absolute()
        self.owner = owner
        """Who holds the lock (the node's fully qualified name), written into the lock file."""
        self._lock_fd: int | None = None

    @classmethod
    def of_node(cls, fully_qualified_name: str, state_dir: str = "") -> StateDir:
        """The state directory of a node: ``state_dir`` if given, else :func:`default_state_dir`."""
        path = Path(state_dir).expanduser() if state_dir else default_state_dir(fully_qualified_name)
        return cls(path, owner=fully_qualified_name)

    @property
    def locked(self) -> bool:
        """This object holds the directory's lock."""
        return self._lock_fd is not None

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    def __str__(self) -> str:
        return str(self.path)

    def __enter__(self) -> StateDir:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()

    def acquire(self) -> StateDir:
        """Validate (creating if missing), lock and clean the directory; returns self."""
        if self._lock_fd is not None:
            return self
        self._check_or_create()
        self._lock()
        for name in TEMPORARIES:
            try:
                _unlink(self.path / name)
            except OSError:
                pass  # a leftover that cannot be removed is replaced by the next atomic write
        return self

    def release(self) -> None:
        """Drop the lock (the lock file stays: removing it would race a starting node)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the only descriptor releases the flock
            self._lock_fd = None

    def _check_or_create(self) -> None:
        p = self.path
        try:
            st = os.lstat(p)
        except FileNotFoundError:
            st = None
        except NotADirectoryError:
            raise StateDirError(f"state_dir {str(p)!r} is under {str(_file_ancestor(p))!r}, which is a file, not a directory") from None
        except OSError as exc:
            raise StateDirError(f"state_dir {str(p)!r} cannot be examined: {exc.strerror}") from None
        if st is None:
            try:
                p.parent.mkdir(parents=True, exist_ok=True)
                os.mkdir(p, 0o700)
            except (FileExistsError, NotADirectoryError):
                ancestor = _file_ancestor(p)
                if ancestor is None:  # created by someone else meanwhile: examine that
                    return self._check_or_create()
                raise StateDirError(f"state_dir {str(p)!r} is under {str(ancestor)!r}, which is a file, not a directory") from None
            except OSError as exc:
                raise StateDirError(f"state_dir {str(p)!r} cannot be created: {_reason(exc)}") from None
            st = os.lstat(p)
        if stat.S_ISLNK(st.st_mode):
            raise StateDirError(f"state_dir {str(p)!r} is a symbolic link; give the real directory it points to")
        if not stat.S_ISDIR(st.st_mode):
            raise StateDirError(f"state_dir {str(p)!r} is a file, not a directory")
        if st.st_uid != os.geteuid():
            raise StateDirError(f"state_dir {str(p)!r} is owned by uid {st.st_uid}, not by this user (uid {os.geteuid()})")
        if _read_only(p):
            raise StateDirError(f"state_dir {str(p)!r} is on a read-only file system")
        if not os.access(p, os.W_OK | os.X_OK):
            raise StateDirError(f"state_dir {str(p)!r} is not writable")

    def _lock(self) -> None:
        lock = self.path / LOCK_NAME
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NONBLOCK | _NOFOLLOW, 0o600)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise StateDirError(f"lock file {str(lock)!r} is a symbolic link; remove it") from None
            raise StateDirError(f"cannot create the lock file {str(lock)!r}: {_reason(exc)}") from None
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            os.close(fd)
            raise StateDirError(f"lock file {str(lock)!r} is not a regular file; remove it")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = os.pread(fd, 256, 0).decode("utf-8", "replace").strip()
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise StateDirError(f"cannot lock {str(lock)!r}: {exc.strerror}") from None
            by = f" ({holder})" if holder else ""
            raise StateDirError(
                f"state_dir {str(self.path)!r} is in use by another estimator node{by}; give each node its own state_dir"
            ) from None
        try:  # who holds it, for the message of the next node that tries (best effort: may be full)
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{self.owner or 'estimator'} pid {os.getpid()}\n".encode(), 0)
        except OSError:
            pass
        self._lock_fd = fd


def _file_ancestor(path: Path) -> Path | None:
    """The nearest existing ancestor of ``path`` that is not a directory, if any."""
    for parent in path.parents:
        if os.path.lexists(parent):
            return None if parent.is_dir() else parent
    return None


def _read_only(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def _reason(exc: OSError) -> str:
    return "read-only file system" if exc.errno == errno.EROFS else (exc.strerror or str(exc)).lower()


# ------------------------------------------------------------------- log scan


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


def _record_at(data: memoryview, offset: int) -> TransitionRecord | None:
    length, crc, *fields = _RECORD.unpack_from(data, offset)
    if length != _PAYLOAD.size or zlib.crc32(data[offset + _PREFIX.size : offset + RECORD_SIZE]) != crc:
        return None
    return TransitionRecord(*fields)


def _slots(n_bytes: int) -> int:
    return -(-n_bytes // RECORD_SIZE)


def scan_records(data: bytes) -> LogScan:
    """Recover every intact record of a log's bytes (header not checked), resynchronising
    after damage on the next offset whose length field reads 48 and whose CRC holds (a
    false match needs a CRC-32 collision, odds 2**-32 per candidate offset).

    Time is linear in ``len(data)`` (candidate offsets are found with ``bytes.find``);
    memory is the records returned.
    """
    records: list[TransitionRecord] = []
    view = memoryview(data)
    n = len(data)
    last_start = n - RECORD_SIZE  # the last offset where a whole record fits
    offset = end = HEADER_SIZE
    skipped_bytes = skipped_records = 0
    while offset <= last_start:
        record = _record_at(view, offset)
        if record is None:
            probe = offset
            while record is None:
                probe = data.find(_LENGTH_TAG, probe + 1, last_start + len(_LENGTH_TAG))
                if probe < 0:
                    break
                record = _record_at(view, probe)
            if record is None:
                break
            skipped_bytes += probe - offset
            gap = record.seq - records[-1].seq - 1 if records else -1
            skipped_records += gap if gap >= 0 else _slots(probe - offset)
            offset = probe
        records.append(record)
        offset += RECORD_SIZE
        end = offset
    tail = max(n - end, 0)
    torn = tail if tail < RECORD_SIZE else 0
    if not torn:
        skipped_bytes += tail
        skipped_records += _slots(tail)
    return LogScan(records, end, skipped_bytes, skipped_records, torn)


def decode_records(data: bytes) -> tuple[list[TransitionRecord], int]:
    """Intact records of a log's bytes and the offset just after the last intact one."""
    scan = scan_records(data)
    return scan.records, scan.end


def _header_problem(data: bytes, fingerprint: bytes) -> tuple[str, str] | None:
    """(set-aside kind, what is wrong) with a log's header, or None if it is this map's."""
    if not data:
        return "damaged", "is empty"
    if len(data) < HEADER_SIZE or data[: len(MAGIC)] != MAGIC:
        return "damaged", f"has no valid header (it does not start with {MAGIC.decode()} and a map fingerprint)"
    if data[len(MAGIC) : HEADER_SIZE] != fingerprint:
        return "stale", "was written for another map"
    return None


# ------------------------------------------------------------------- log


class TransitionLog:
    """The append-only transition log of one state directory.

    Attributes after :meth:`open`: ``notes`` (sentences saying what opening repaired),
    ``torn_bytes``, ``skipped_records`` / ``skipped_bytes`` (damage that was skipped),
    ``damaged_copy`` (the damaged file, kept), ``moved_aside`` (a whole log set aside).
    While writes fail, ``error`` says why and ``pending`` counts the records held in memory.
    """

    RETRY_PERIOD = 1.0
    """Seconds between attempts to write after a failure (a sync with ``force`` tries at once)."""

    def __init__(self, directory: str | Path, fingerprint: bytes, *, retry_period: float | None = None) -> None:
        self.directory = Path(directory)
        self.path = self.directory / LOG_NAME
        self.fingerprint = fingerprint
        self.retry_period = self.RETRY_PERIOD if retry_period is None else retry_period
        self.notes: list[str] = []
        self.torn_bytes = 0
        self.skipped_records = 0
        self.skipped_bytes = 0
        self.damaged_copy: Path | None = None
        self.moved_aside: Path | None = None
        self._fd: int | None = None
        self._is_open = False
        self._dirty = False
        self._pending = bytearray()  # encoded records not yet handed to the kernel
        self._replace: bytes | None = None  # a whole new content that could not be written yet
        self._write_error = ""
        self._sync_error = ""
        self._retry_at = 0.0

    @property
    def header(self) -> bytes:
        return MAGIC + self.fingerprint

    @property
    def error(self) -> str:
        """Why records are not on disk (empty while every write succeeds)."""
        return self._write_error or self._sync_error

    @property
    def pending(self) -> int:
        """Accepted records held only in memory because writing them failed."""
        n = _slots(len(self._pending))
        if self._replace is not None:
            n += (len(self._replace) - HEADER_SIZE) // RECORD_SIZE
        return n

    def open(self) -> list[TransitionRecord]:
        """Open (creating if needed) and return every intact record, oldest first."""
        self._is_open = True
        try:
            _unlink(self.path.with_name(LOG_NAME + TMP_SUFFIX))
        except OSError:
            pass
        records: list[TransitionRecord] = []
        data = self._read_existing()
        if data is not None:
            problem = _header_problem(data, self.fingerprint)
            if problem is not None:
                self._set_aside(*problem)
            else:
                scan = scan_records(data)
                records = scan.records
                rewritten = scan.skipped_bytes > 0 and self._recover(scan, len(data))
                if scan.torn_bytes and not rewritten:
                    self._cut_torn_tail(scan)
        if os.path.lexists(self.path):
            self._open_fd()
        else:
            self._replace = self.header
            self._flush(force=True)
        return records

    def _read_existing(self) -> bytes | None:
        """The log's bytes; None when there is none or it was set aside (not a regular file)."""
        try:
            return _read_regular(self.path)
        except FileNotFoundError:
            return None
        except OSError as exc:
            kind, what = ("link", "is a symbolic link") if exc.errno == errno.ELOOP else ("damaged", f"cannot be read ({exc.strerror})")
            self._set_aside(kind, what)
            return None

    def _set_aside(self, kind: str, what: str) -> None:
        try:
            self.moved_aside = _move_aside(self.path, kind)
        except OSError as exc:
            raise StateDirError(f"{str(self.path)!r} {what} and cannot be moved aside: {exc.strerror}") from None
        self.notes.append(f"{self.path} {what}; moved it to {self.moved_aside} and started a new log")

    def _recover(self, scan: LogScan, size: int) -> bool:
        """Keep the damaged file aside and rewrite the log with the intact records; True if done."""
        self.skipped_records, self.skipped_bytes = scan.skipped_records, scan.skipped_bytes
        what = (
            f"{self.path} is damaged: skipped {scan.skipped_records} record(s) ({scan.skipped_bytes} of {size} bytes) "
            f"whose checksum fails and recovered the {len(scan.records)} intact ones"
        )
        copy: Path | None = None
        try:
            copy = _link_aside(self.path, "damaged")
            atomic_write(self.path, self.header + b"".join(encode_record(r) for r in scan.records))
        except OSError as exc:
            if copy is not None:
                try:
                    _unlink(copy)  # the damaged file is still in place
                except OSError:
                    pass
            self.notes.append(f"{what}; could not rewrite it ({exc.strerror}), so it stays in place and new records follow it")
            return False
        self.damaged_copy = copy
        self.notes.append(f"{what}; kept the damaged file as {copy}")
        return True

    def _cut_torn_tail(self, scan: LogScan) -> None:
        self.torn_bytes = scan.torn_bytes
        try:
            fd = os.open(self.path, os.O_WRONLY | _NOFOLLOW)
            try:
                os.ftruncate(fd, scan.end)
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as exc:  # new records then follow the torn bytes, which the next open skips
            self.notes.append(f"could not cut a torn last record ({scan.torn_bytes} bytes) off {self.path}: {exc.strerror}")
            return
        self.notes.append(f"cut a torn last record ({scan.torn_bytes} bytes, a write cut short) off {self.path}")

    def _open_fd(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | _NOFOLLOW)

    def _fail(self, exc: OSError) -> None:
        self._write_error = f"cannot write {self.path}: {exc.strerror or exc}"
        self._retry_at = time.monotonic() + self.retry_period

    def _flush(self, *, force: bool = False) -> bool:
        """Hand everything pending to the kernel; True when nothing is left pending."""
        if self._replace is None and not self._pending:
            return True
        if self._write_error and not force and time.monotonic() < self._retry_at:
            return False
        try:
            if self._replace is not None:
                atomic_write(self.path, self._replace + self._pending)
                self._replace = None
                self._pending.clear()
                self._dirty = False
                self._open_fd()
            elif self._fd is not None:
                while self._pending:
                    written = os.write(self._fd, self._pending)
                    del self._pending[:written]
                    self._dirty = True
            else:
                return False  # closed
        except OSError as exc:
            self._fail(exc)
            return False
        self._write_error = ""
        return True

    def append(self, records: list[TransitionRecord]) -> None:
        """Hand records to the kernel now (one write); fsync happens in :meth:`sync`.

        Never raises on a failed write: the records stay pending (see :attr:`error`)."""
        if not records or not self._is_open:
            return
        data = b"".join(encode_record(r) for r in records)
        if self._pending or self._replace is not None or self._fd is None:
            self._pending += data
            self._flush()
            return
        try:  # the usual case: nothing pending, one write
            written = os.write(self._fd, data)
        except OSError as exc:
            written = 0
            self._fail(exc)
        self._dirty = self._dirty or written > 0
        if written < len(data):
            self._pending += data[written:]
            self._flush()

    def sync(self, *, force: bool = False) -> None:
        """Write what is pending, then fsync if records were written since the last sync.

        ``force`` retries a failed write at once instead of after ``retry_period``."""
        if not self._flush(force=force):
            return
        if self._fd is not None and self._dirty:
            try:
                os.fsync(self._fd)
            except OSError as exc:
                self._sync_error = f"cannot fsync {self.path}: {exc.strerror or exc}"
                return
            self._dirty = False
        self._sync_error = ""

    def rewrite(self, records: list[TransitionRecord]) -> None:
        """Atomically replace the log by exactly ``records`` (reset, compaction).

        On a failed write an empty log is made by truncating in place (it needs no space);
        otherwise the new content stays pending."""
        content = self.header + b"".join(encode_record(r) for r in records)
        self._pending.clear()
        self._replace = content
        if self._flush(force=True) or records or self._fd is None:
            return
        try:
            os.ftruncate(self._fd, HEADER_SIZE)
            os.fsync(self._fd)
        except OSError:
            return
        self._replace = None
        self._dirty = False
        self._write_error = ""

    def close(self) -> None:
        """Write what is pending, fsync and close (a failed write stays in :attr:`error`)."""
        self.sync(force=True)
        self._is_open = False
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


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
        "action_information_share": _array(estimate.action_information_share),
        "action_identifiable": np.asarray(estimate.action_identifiable, dtype=bool).tolist(),
        "beta": float(estimate.beta),
        "beta_std": float(estimate.beta_std),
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
        action_information_share=np.array(d["action_information_share"], dtype=np.float64) if "action_information_share" in d else None,
        action_identifiable=np.array(d["action_identifiable"], dtype=bool) if "action_identifiable" in d else None,
        beta=float(d.get("beta", float("nan"))),
        beta_std=float(d.get("beta_std", float("nan"))),
    )


def write_snapshot(directory: str | Path, snapshot: dict[str, Any]) -> Path:
    """Atomically write ``estimate.json``; returns its path (``OSError`` if it cannot)."""
    path = Path(directory) / SNAPSHOT_NAME
    atomic_write(path, json.dumps(snapshot).encode())
    return path


def write_map(directory: str | Path, tile_map: TileMap) -> Path:
    """Atomically write ``map.yaml`` (the core's map format); returns its path."""
    path = Path(directory) / MAP_NAME
    atomic_write(path, yaml.safe_dump(map_to_dict(tile_map), sort_keys=False).encode())
    return path


def read_snapshot(directory: str | Path, fingerprint: bytes) -> dict[str, Any] | None:
    """The snapshot of this map, or None if there is none (or it is for another map, or is
    not a regular file)."""
    try:
        d = json.loads(_read_regular(Path(directory) / SNAPSHOT_NAME))
    except (OSError, ValueError):
        return None
    if not isinstance(d, dict) or d.get("version") != SNAPSHOT_VERSION or d.get("map_sha256") != fingerprint.hex():
        return None
    return d


def remove_snapshot(directory: str | Path) -> None:
    """Delete ``estimate.json`` if present (reset)."""
    _unlink(Path(directory) / SNAPSHOT_NAME)
