"""Which code made a result: every study's ``results.json`` carries a stamp of it.

A stored table is only as good as the claim that a named commit gives it.  The stamp holds a
digest of the package's own source (so a result from a working tree that is not the commit
shows), the git commit and whether the package's files differ from it where the package is a
checkout, and the versions of the numeric libraries whose rounding a fit depends on.  Compare
``source_sha256`` of a result with :func:`source_digest` of a checkout to see whether that
checkout's code made it.
"""

from __future__ import annotations

import hashlib
import platform
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

PACKAGE_ROOT = Path(__file__).resolve().parents[1]
"""The ``irld_ros`` package directory whose source is stamped."""

GIT_TIMEOUT_S = 5.0
"""A git query that takes longer than this is left out of the stamp."""

LIBRARIES = ("numpy", "scipy", "numba", "torch")
"""The libraries whose versions are stamped (None where one is not installed)."""


def source_digest(root: Path = PACKAGE_ROOT) -> str:
    """sha256 over every ``*.py`` file under ``root``: its path relative to ``root`` and its
    bytes, in path order (compiled caches and data files left out)."""
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()


def _git(root: Path, *args: str) -> str | None:
    """``git -C root args``'s output, or None where git, the checkout or the time is missing."""
    try:
        out = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=GIT_TIMEOUT_S, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def code_stamp(root: Path = PACKAGE_ROOT) -> dict[str, Any]:
    """``{"source_sha256", "commit", "modified", "python", <library versions>}``: ``commit``
    is the checkout's HEAD (None outside a git checkout), ``modified`` whether the package's
    files differ from it (None where unknown)."""
    commit = _git(root, "rev-parse", "HEAD")
    status = _git(root, "status", "--porcelain", "--", ".") if commit else None
    return {
        "source_sha256": source_digest(root),
        "commit": commit,
        "modified": None if status is None else bool(status),
        "python": platform.python_version(),
        **{name: _version(name) for name in LIBRARIES},
    }
