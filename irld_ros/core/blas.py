"""Keep BLAS single-threaded while the estimators run.

The tabular solvers call BLAS on tiny operands (5 x 5 GEMMs, 25 * K-dimensional L-BFGS
updates, dot products of state vectors).  OpenBLAS hands such calls to a second thread
anyway, and on a loaded machine every hand-off can cost milliseconds, far more than the
operation itself.  :func:`single_threaded_blas`
sets the thread count of every OpenBLAS that numpy and scipy loaded to one for the
duration of a block and restores it after; where no OpenBLAS is found (another BLAS,
another OS) it does nothing.
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

_SETTERS = (
    "scipy_openblas_set_num_threads64_",
    "scipy_openblas_set_num_threads",
    "openblas_set_num_threads64_",
    "openblas_set_num_threads",
)
_GETTERS = (
    "scipy_openblas_get_num_threads64_",
    "scipy_openblas_get_num_threads",
    "openblas_get_num_threads64_",
    "openblas_get_num_threads",
)
_lock = threading.Lock()
_depth = 0
_saved: list[int] = []
_libs: list[tuple[Any, Any]] | None = None


def _find_openblas() -> list[tuple[Any, Any]]:
    """(set, get) function pairs of every OpenBLAS mapped into this process."""
    found: list[tuple[Any, Any]] = []
    try:
        with open("/proc/self/maps") as maps:
            paths = sorted({line.split()[-1] for line in maps if "openblas" in line.lower() and line.split()[-1].startswith("/")})
    except OSError:
        return found
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        setter = next((getattr(lib, n) for n in _SETTERS if hasattr(lib, n)), None)
        getter = next((getattr(lib, n) for n in _GETTERS if hasattr(lib, n)), None)
        if setter is not None and getter is not None:
            setter.argtypes = [ctypes.c_int]
            getter.restype = ctypes.c_int
            found.append((setter, getter))
    return found


@contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Run the enclosed block with one OpenBLAS thread (re-entrant, thread-safe)."""
    global _depth, _libs
    with _lock:
        if _libs is None:
            import numpy  # noqa: F401  (make sure both BLAS copies are loaded)
            import scipy.linalg  # noqa: F401

            _libs = _find_openblas()
        if _depth == 0:
            _saved[:] = [int(get()) for _, get in _libs]
            for set_threads, _ in _libs:
                set_threads(1)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                for (set_threads, _), n in zip(_libs, _saved):
                    set_threads(n)
