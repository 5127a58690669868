"""The transition log: framed, checksummed records, recovered record by record on open
(see :mod:`irld_ros.node.persistence`; the record format is :mod:`.records`).
"""

from __future__ import annotations

import errno
import os
import time
from pathlib import Path

from ...core.errors import StateDirError
from ..buffers import TransitionRecord
from .files import _NOFOLLOW, LOG_NAME, TMP_SUFFIX, _link_aside, _move_aside, _read_regular, _unlink, atomic_write
from .records import _V1, HEADER_SIZE, MAGIC, MAGIC_V1, RECORD_SIZE, LogScan, _slots, encode_record, scan_records, without_impossible


def _header_problem(data: bytes, fingerprint: bytes, v1_fingerprint: bytes | None = None) -> tuple[str, str] | None:
    """(set-aside kind, what is wrong) with a log's header, or None if it is this map's (in
    this format, or in :data:`MAGIC_V1`'s with ``v1_fingerprint``, default ``fingerprint``)."""
    if not data:
        return "damaged", "is empty"
    if len(data) < HEADER_SIZE or data[: len(MAGIC)] not in (MAGIC, MAGIC_V1):
        return "damaged", f"has no valid header (it does not start with {MAGIC.decode()} and a map fingerprint)"
    want = v1_fingerprint if data.startswith(MAGIC_V1) and v1_fingerprint is not None else fingerprint
    if data[len(MAGIC) : HEADER_SIZE] != want:
        return "stale", "was written for another map"
    return None


class TransitionLog:
    """The append-only transition log of one state directory.

    Attributes after :meth:`open`: ``notes`` (sentences saying what opening repaired),
    ``torn_bytes``, ``skipped_records`` / ``skipped_bytes`` (damage that was skipped),
    ``damaged_copy`` (the damaged file, kept), ``moved_aside`` (a whole log set aside).
    While writes fail, ``error`` says why and ``pending`` counts the records held in memory.
    """

    RETRY_PERIOD = 1.0
    """Seconds between attempts to write after a failure (a sync with ``force`` tries at once)."""

    def __init__(
        self,
        directory: str | Path,
        fingerprint: bytes,
        *,
        retry_period: float | None = None,
        v1_fingerprint: bytes | None = None,
        n_states: int | None = None,
    ) -> None:
        self.directory = Path(directory)
        self.path = self.directory / LOG_NAME
        self.fingerprint = fingerprint
        self.v1_fingerprint = v1_fingerprint
        """The map's fingerprint as a :data:`MAGIC_V1` log has it (it counted the goal); default ``fingerprint``."""
        self.retry_period = self.RETRY_PERIOD if retry_period is None else retry_period
        self.n_states = n_states
        """States of the map (None: not checked): a record whose states are not the map's is impossible."""
        self.notes: list[str] = []
        self.torn_bytes = 0
        self.skipped_records = 0
        self.skipped_bytes = 0
        self.damaged_copy: Path | None = None
        self.moved_aside: Path | None = None
        self.upgraded = False
        """Opening rewrote a :data:`MAGIC_V1` log in this format."""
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
        mended = data is not None and not data.startswith(MAGIC_V1) and one_byte_off(data[:HEADER_SIZE], self.header)
        if mended:  # one flipped byte of this map's header, not another map's (whose fingerprint differs in ~all bytes)
            data = self.header + data[HEADER_SIZE:]  # type: ignore[index]  # data is bytes here
            self.notes.append(f"{self.path} had one damaged byte in its header; rebuilt it as this map's")
        problem = None if data is None else _header_problem(data, self.fingerprint, self.v1_fingerprint)
        if data is not None and problem is not None and problem[0] == "stale" and park(self.path, data, self.notes):
            data = problem = None  # another map's log, kept under that map's name until it comes back
        if data is None and unpark(self.path, self.fingerprint, self.notes):
            data = self._read_existing()
            problem = None if data is None else _header_problem(data, self.fingerprint, self.v1_fingerprint)
        if data is not None:
            if problem is not None:
                self._set_aside(*problem)
            elif data.startswith(MAGIC_V1):
                records = self._upgrade(scan_records(data, layout=_V1))
            else:
                scan = without_impossible(scan_records(data), self.n_states)
                records = scan.records
                rewritten = (scan.skipped_bytes > 0 or mended) and self._recover(scan, len(data))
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
        self.damaged_copy = recover_damaged(self.path, self.header, scan, size, self.notes)
        return self.damaged_copy is not None

    def _upgrade(self, scan: LogScan) -> list[TransitionRecord]:
        self.skipped_records, self.skipped_bytes = scan.skipped_records, scan.skipped_bytes
        self.notes.append(rewrite_v1(self.path, self.header, scan))
        self.upgraded = True
        return scan.records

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


def recover_damaged(path: Path, header: bytes, scan: LogScan, size: int, notes: list[str]) -> Path | None:
    """Keep the damaged log at ``path`` aside and rewrite it with ``header`` and the intact
    records of ``scan``; the copy kept (None, the log left in place, if it could not be
    rewritten).  What happened is appended to ``notes``."""
    what = (
        f"{path} is damaged: skipped {scan.skipped_records} record(s) ({scan.skipped_bytes} of {size} bytes) "
        f"whose checksum fails or whose content is impossible for the map, and recovered the {len(scan.records)} intact ones"
    )
    copy: Path | None = None
    try:
        copy = _link_aside(path, "damaged")
        atomic_write(path, header + b"".join(encode_record(r) for r in scan.records))
    except OSError as exc:
        if copy is not None:
            try:
                _unlink(copy)  # the damaged file is still in place
            except OSError:
                pass
        notes.append(f"{what}; could not rewrite it ({exc.strerror}), so it stays in place and new records follow it")
        return None
    notes.append(f"{what}; kept the damaged file as {copy}")
    return copy


def one_byte_off(found: bytes, expected: bytes) -> bool:
    """``found`` is ``expected`` with exactly one byte changed (a flipped byte, not another header)."""
    return len(found) == len(expected) and sum(a != b for a, b in zip(found, expected)) == 1


def parked_path(path: Path, fingerprint: bytes) -> Path:
    """Where the log of the map of ``fingerprint`` is kept while another map's is in use:
    ``transitions.<first 16 hex digits of the fingerprint>.log`` beside ``path``."""
    return path.with_name(f"transitions.{fingerprint.hex()[:16]}.log")


def park(path: Path, data: bytes, notes: list[str]) -> bool:
    """Keep another map's log (``data``, its bytes) under that map's name (:func:`parked_path`),
    to come back when the map does; False (nothing moved) if that name is taken or the rename fails."""
    target = parked_path(path, data[len(MAGIC) : HEADER_SIZE])
    if os.path.lexists(target):
        return False
    try:
        os.rename(path, target)
    except OSError:
        return False
    notes.append(f"{path} was written for another map; kept it as {target}, which comes back when that map does")
    return True


def unpark(path: Path, fingerprint: bytes, notes: list[str]) -> bool:
    """Bring back this map's parked log (:func:`park`) where no log is; True if it did."""
    parked = parked_path(path, fingerprint)
    if os.path.lexists(path) or not os.path.isfile(parked) or os.path.islink(parked):
        return False
    try:
        os.rename(parked, path)
    except OSError:
        return False
    notes.append(f"this map's transitions kept in {parked} are back in {path}")
    return True


def logged_records(path: Path) -> list[TransitionRecord]:
    """The intact records of the log at ``path`` as they are on disk now (none if it cannot be read)."""
    try:
        return scan_records(_read_regular(path)).records
    except OSError:
        return []


def rewrite_v1(path: Path, header: bytes, scan: LogScan) -> str:
    """Rewrite a :data:`MAGIC_V1` log at ``path`` in this format under ``header`` (its records
    without poses, task 0), the old file kept aside; the sentence saying so.  A log that
    cannot be rewritten raises StateDirError (the node does not start; nothing is changed)."""
    try:
        copy = _link_aside(path, "v1")
        atomic_write(path, header + b"".join(encode_record(r) for r in scan.records))
    except OSError as exc:
        raise StateDirError(f"{str(path)!r} is in the older {MAGIC_V1.decode()} format and cannot be rewritten: {exc.strerror}") from None
    damage = f", skipping {scan.skipped_records} damaged record(s)" if scan.skipped_bytes else ""
    return f"{path} was in the older {MAGIC_V1.decode()} format (no poses): rewrote its {len(scan.records)} records{damage}; kept the old file as {copy}"
