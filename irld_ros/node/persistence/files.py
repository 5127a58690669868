"""File names of the state directory and the file operations that keep them crash safe:
atomic replacement, setting files aside under names that never collide, reads that do
not follow symbolic links (see :mod:`irld_ros.node.persistence`).
"""

from __future__ import annotations

import errno
import os
import stat
import time
from pathlib import Path

LOG_NAME = "transitions.log"
SNAPSHOT_NAME = "estimate.json"
MAP_NAME = "map.yaml"
LOCK_NAME = "state.lock"
TMP_SUFFIX = ".tmp"
TEMPORARIES = tuple(name + TMP_SUFFIX for name in (LOG_NAME, SNAPSHOT_NAME, MAP_NAME))
"""The temporaries :func:`atomic_write` leaves behind only when killed mid-write."""

_NOFOLLOW = os.O_NOFOLLOW | os.O_CLOEXEC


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


def set_aside(path: Path, kind: str) -> Path:
    """Move ``path``'s file to a never-colliding name beside it (``<name>.<kind>-<time>``),
    kept for a person to look at; returns the new name (``OSError`` if it cannot)."""
    kept = _link_aside(path, kind)
    _unlink(path)
    return kept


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
