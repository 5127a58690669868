"""The locked state directory of one node (see :mod:`irld_ros.node.persistence`)."""

from __future__ import annotations

import errno
import fcntl
import os
import stat
from pathlib import Path

from ...core.errors import StateDirError
from .files import _NOFOLLOW, LOCK_NAME, TEMPORARIES, _unlink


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
        self.path = _expanded(path).absolute()
        self.owner = owner
        """Who holds the lock (the node's fully qualified name), written into the lock file."""
        self._lock_fd: int | None = None

    @classmethod
    def of_node(cls, fully_qualified_name: str, state_dir: str = "") -> StateDir:
        """The state directory of a node: ``state_dir`` if given, else :func:`default_state_dir`."""
        path = _expanded(state_dir) if state_dir else default_state_dir(fully_qualified_name)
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


def _expanded(path: str | Path) -> Path:
    """``path`` with a leading ``~`` or ``~user`` expanded; StateDirError if that home is unknown."""
    try:
        return Path(path).expanduser()
    except RuntimeError:
        raise StateDirError(f"state_dir {str(path)!r}: its home directory is not known (no such user, or no HOME)") from None
