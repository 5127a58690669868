"""Soft value iteration with the thesis's three backups (eq. 2.1-2.5, 2.8).

Arrays: ``R[s]`` reward per state; ``P[s, a, o]`` outcome probabilities of state s
(``p[tile(s), a, o]``); ``succ[s, o]`` successor of s under relative outcome o;
``Q[s, a]``, ``V[s]``, ``pi[s, a]``.

    Q(s, a) = R(s) + gamma * sum_o P[s, a, o] V(succ[s, o])                  (2.8)
    pi(a | s) = exp(beta Q(s, a)) / sum_a' exp(beta Q(s, a'))                (2.1)
    V_boltzmann(s) = sum_a pi(a | s) Q(s, a)                                 (2.3)
    V_lse(s)       = log(sum_a exp(beta Q(s, a))) / beta                     (2.4)
    V_mellowmax(s) = log(mean_a exp(beta Q(s, a))) / beta                    (2.5)

The log-sum-exp and mellowmax backups are gamma-contractions; the Boltzmann one is not
(it may have several fixed points), so its iteration is damped and reports whether it
converged.

Solver (where the estimators spend most of their time).  Write the backup as
an operator on values, ``T(V)[s] = soft_a Q_V(s, a)`` with ``Q_V`` of eq. 2.8.  Its
Jacobian is ``gamma * P_w`` with ``P_w[s, s'] = sum_{a,o: succ[s,o]=s'} w[s,a] P[s,a,o]``
and ``w = dV/dQ`` (:func:`value_jacobian`).  A Newton step solves the linearised soft
Bellman equation

    (I - gamma * P_w) dV = T(V) - V,        V <- V + dV,

a sparse state-level system (five non-zeros per row) solved by BiCGSTAB.  For the LSE
and mellowmax backups ``w = pi`` and the Newton step is exactly soft policy iteration
(evaluate the current soft-greedy policy, then improve it), which converges globally and
quadratically near the fixed point.  The Boltzmann backup keeps the damped fixed-point
iteration, and Newton only polishes once that iteration is close to a fixed point (so it
finds the same fixed point as plain iteration), falling back when a step does not help.

Backups run in a fast layout (:class:`BellmanKernel`): states sharing an outcome table
(in practice: a tile type) are contiguous and arrays are action-major ``(A, S)``, so a
backup is one gather, one small GEMM per tile type and a log-sum-exp over five
contiguous rows, never a per-state einsum.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import cached_property
from types import ModuleType

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg.blas import daxpy, ddot, dscal

from .blas import single_threaded_blas
from .errors import ParameterError

BACKUPS = ("boltzmann", "lse", "mellowmax")
SOLVERS = ("auto", "newton", "fixed_point")
NEWTON_SWITCH_BOLTZMANN = 1e-2
"""Damped-iteration residual below which the Boltzmann solver tries Newton steps."""
NEWTON_FORCING = (1e-2, 1.0)
"""Inexact Newton: solve each step to ``min(a r, b r^2) (1 - gamma)`` for residual r."""
DENSE_MAX_STATES = 200
"""Linear systems with at most this many states are solved densely (LU beats Krylov)."""
KERNELS = ("auto", "numpy", "numba")
"""Where a :class:`BellmanKernel`'s passes run: numpy (the reference), the compiled kernels of
:mod:`.kernels` (numba), or auto (numba where the package imports, else numpy)."""
_default_kernels = ["auto"]
_import_lock = threading.Lock()
_compiled: list[ModuleType | None] = []
_preloading: list[threading.Thread] = []


def compiled_kernels(kernels: str | None = None) -> ModuleType | None:
    """The compiled kernels module for a :data:`KERNELS` value, or None for the numpy path.
    None and auto defer to the process default (:func:`use_kernels`; auto unless set: numba
    where it imports).  Numba is imported on first use only."""
    if kernels is not None and kernels not in KERNELS:
        raise ParameterError(f"kernels must be one of {', '.join(KERNELS)}, got {kernels!r}")
    name = _default_kernels[0] if kernels in (None, "auto") else kernels
    if name == "numpy":
        return None
    with _import_lock:
        if not _compiled:
            found: ModuleType | None
            try:
                from . import kernels as found
            except ImportError:
                found = None
            _compiled.append(found)
    if _compiled[0] is None and name == "numba":
        raise ParameterError("kernels numba needs the numba package (requirements.txt), which does not import here; use auto or numpy")
    return _compiled[0]


def preload_kernels() -> None:
    """Load the compiled kernels of the process default (:func:`compiled_kernels`) from Numba's
    cache, or compile them where it has none, in a background thread, once per process, so that
    a long-running process's first fit does not pay for it (loading takes about a second, a
    compilation tens); a no-op where the default is the numpy path or numba does not import."""
    with _import_lock:
        if _preloading:
            return
        _preloading.append(threading.Thread(target=_preload, name="irld_kernels_preload", daemon=True))
    _preloading[0].start()


def _preload() -> None:
    try:
        jit = compiled_kernels()
        if jit is not None:
            jit.warm()
    except Exception:  # noqa: BLE001 - a fit compiles on first use and reports any failure itself
        pass


@contextmanager
def use_kernels(kernels: str) -> Iterator[None]:
    """Make ``kernels`` the process default of the kernels that name none or auto (benchmarks, tests)."""
    compiled_kernels(kernels)
    saved, _default_kernels[0] = _default_kernels[0], kernels
    try:
        yield
    finally:
        _default_kernels[0] = saved


def check_beta_gamma(beta: float, gamma: float) -> None:
    """Validate the rationality coefficient and discount (one clear error each)."""
    if isinstance(beta, bool) or not isinstance(beta, (int, float)) or not np.isfinite(beta) or beta <= 0:
        raise ParameterError(f"beta (rationality) must be a finite number > 0, got {beta!r}")
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0.0 < gamma < 1.0:
        raise ParameterError(f"gamma (discount) must be in (0, 1), got {gamma!r}")


def check_backup(backup: str) -> str:
    """Validate a backup name."""
    if backup not in BACKUPS:
        raise ParameterError(f"backup must be one of {', '.join(BACKUPS)}, got {backup!r}")
    return backup


def policy(Q: np.ndarray, beta: float) -> np.ndarray:
    """Boltzmann policy ``pi[s, a] = softmax_a(beta * Q[s, a])`` (eq. 2.1)."""
    z = beta * (Q - Q.max(axis=1, keepdims=True))
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def soft_value(Q: np.ndarray, beta: float, backup: str) -> np.ndarray:
    """Soft state value ``V[s]`` of ``Q`` under a backup (eq. 2.3, 2.4 or 2.5)."""
    if backup == "boltzmann":
        return np.sum(policy(Q, beta) * Q, axis=1)
    m = Q.max(axis=1)
    lse = m + np.log(np.sum(np.exp(beta * (Q - m[:, None])), axis=1)) / beta
    if backup == "lse":
        return lse
    return lse - np.log(Q.shape[1]) / beta


def value_jacobian(Q: np.ndarray, V: np.ndarray, beta: float, backup: str) -> np.ndarray:
    """``w[s, a] = dV(s) / dQ(s, a)`` of the backup.

    For log-sum-exp and mellowmax this is the policy pi (eq. 2.12's expectation); for
    the Boltzmann backup it is ``pi * (1 + beta * (Q - V))``.
    """
    pi = policy(Q, beta)
    if backup == "boltzmann":
        return pi * (1.0 + beta * (Q - V[:, None]))
    return pi


def bellman_backup(V: np.ndarray, R: np.ndarray, P: np.ndarray, succ: np.ndarray, gamma: float) -> np.ndarray:
    """``Q[s, a] = R[s] + gamma * sum_o P[s, a, o] V[succ[s, o]]`` (eq. 2.8).

    The reference (per-state) form; :class:`BellmanKernel` computes the same faster.
    """
    V_next = V[succ]  # (S, O)
    return R[:, None] + gamma * np.einsum("sao,so->sa", P, V_next)


# ------------------------------------------------------------------ fast layout


@dataclass(frozen=True)
class StateLayout:
    """States grouped by outcome table, in the order the fast kernel uses.

    Attributes:
        order: ``order[i]`` = original state at position i; (S,).
        rank: inverse permutation, ``rank[order[i]] = i``; (S,).
        bounds: group g occupies positions ``bounds[g]:bounds[g + 1]``; (G + 1,).
        succ_t: ``succ_t[o, i]`` = position of the successor of position i under o; (O, S).
        csr_indices, csr_indptr: structure of ``I - gamma P_w`` (diagonal, then the
            five successors of each row), shared by every system matrix.
    """

    order: np.ndarray
    rank: np.ndarray
    bounds: np.ndarray
    succ_t: np.ndarray
    csr_indices: np.ndarray
    csr_indptr: np.ndarray

    @staticmethod
    def from_groups(group: np.ndarray, succ: np.ndarray, n_groups: int) -> StateLayout:
        """Layout for ``group[s]`` in ``0..n_groups-1`` (e.g. the tile type of s)."""
        group = np.asarray(group, dtype=np.int64)
        order = np.argsort(group, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        bounds = np.concatenate([[0], np.cumsum(np.bincount(group, minlength=n_groups))]).astype(np.int64)
        succ_t = np.ascontiguousarray(rank[np.asarray(succ, dtype=np.int64)[order]].T)
        S, O = order.size, succ_t.shape[0]
        indices = np.empty((S, 1 + O), dtype=np.int32 if S < 2**31 // (1 + O) else np.int64)
        indices[:, 0] = np.arange(S)
        indices[:, 1:] = succ_t.T
        indptr = np.arange(0, indices.size + 1, 1 + O, dtype=indices.dtype)
        return StateLayout(order, rank, bounds, succ_t, indices.reshape(-1), indptr)

    @property
    def n_states(self) -> int:
        """Number of states S."""
        return int(self.order.size)

    @cached_property
    def csr_transpose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(entry, indices, indptr)``: the CSR structure of ``(I - gamma P_w)^T``, whose
        data are the system matrix's data taken at ``entry``.  Row j lists the entries of
        column j in the order of their rows, so its mat-vec adds the same products in the
        same order as the transposed (CSC) mat-vec of the system matrix, streamed by rows."""
        S = self.n_states
        entry = np.argsort(self.csr_indices, kind="stable")
        width = self.csr_indices.size // max(S, 1)
        indices = (entry // width).astype(self.csr_indices.dtype)
        counts = np.bincount(self.csr_indices, minlength=S)
        indptr = np.concatenate([[0], np.cumsum(counts)]).astype(self.csr_indptr.dtype)
        return entry, indices, indptr

    @cached_property
    def ell(self) -> tuple[np.ndarray, np.ndarray]:
        """``(entry, column)`` (W, S) of ``I - gamma P_w`` in ELL form (:func:`ell_structure`), for the compiled solves."""
        return ell_structure(self.csr_indices, self.csr_indptr)

    @cached_property
    def ell_transpose(self) -> tuple[np.ndarray, np.ndarray]:
        """``(entry, column)`` of ``(I - gamma P_w)^T`` in ELL form, ``entry`` indexing the system's CSR data."""
        entry_t, indices, indptr = self.csr_transpose
        entry, column = ell_structure(indices, indptr)
        return np.append(entry_t, entry_t.size)[entry], column


def ell_structure(indices: np.ndarray, indptr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The padded (ELL) form of a CSR structure: ``(entry[k, i], column[k, i])`` of the k-th entry of
    row i; rows shorter than the longest are padded with entry ``nnz`` (a zero coefficient appended
    to the data) in column i; (W, S) each (columns int32 below 2^31 states: half the index traffic
    of a mat-vec)."""
    S = indptr.size - 1
    counts = np.diff(indptr).astype(np.int64)
    W = max(int(counts.max(initial=0)), 1)
    row = np.repeat(np.arange(S), counts)
    pos = np.arange(indices.size) - np.asarray(indptr[:-1], dtype=np.int64)[row]
    entry = np.full((W, S), indices.size, dtype=np.int64)
    column = np.tile(np.arange(S, dtype=np.int32 if S < 2**31 else np.int64), (W, 1))
    entry[pos, row] = np.arange(indices.size)
    column[pos, row] = indices
    return entry, column


def group_outcome_tables(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distinct per-state outcome tables: ``(tables (G, A, O), group (S,))``.

    ``P[s] == tables[group[s]]`` exactly.  Rows are hashed by a fixed random projection
    and the grouping verified, so the usual case costs one pass and a 1-D sort.
    """
    S, A, O = P.shape
    flat = np.ascontiguousarray(P.reshape(S, A * O))
    h = flat @ np.random.default_rng(12345).random(A * O)
    _, first, group = np.unique(h, return_index=True, return_inverse=True)
    tables = flat[first]
    if not np.array_equal(tables[group], flat):  # a hash collision: fall back to exact rows
        tables, group = np.unique(flat, axis=0, return_inverse=True)
    return tables.reshape(-1, A, O), np.asarray(group, dtype=np.int64).reshape(-1)


class BellmanKernel:
    """The soft Bellman operator of one model (R, P, succ, gamma) in the fast layout.

    Every array here is in layout order; values are ``V[i]``, Q-values are
    action-major ``Q[a, i]`` (:meth:`to_states` / :meth:`from_states` convert).  With
    ``kernels`` (:data:`KERNELS`) resolving to numba, the backup, the soft-max, the system
    data and the Krylov solves run in the compiled kernels of :mod:`.kernels`; the numpy
    methods are the reference they are tested against.
    """

    def __init__(self, layout: StateLayout, tables: np.ndarray, R: np.ndarray, gamma: float, *, kernels: str | None = None) -> None:
        """``tables[g] = p[g, a, o]`` for group g of ``layout``; ``R`` in original order."""
        self.layout = layout
        self.tables = np.ascontiguousarray(tables, dtype=np.float64)
        self.gamma = float(gamma)
        self.jit = compiled_kernels(kernels)
        self.kernels = "numpy" if self.jit is None else "numba"
        self.gp_all = np.ascontiguousarray(self.gamma * self.tables)  # gamma p_g, (G, A, O)
        self.gp = list(self.gp_all)
        self.R = np.asarray(R, dtype=np.float64)[layout.order]
        self.n_actions = int(self.tables.shape[1])
        self.backups = 0
        S = layout.n_states
        self._Vn = np.empty((self.tables.shape[2], S))
        self.slices = [slice(int(a), int(b)) for a, b in zip(layout.bounds[:-1], layout.bounds[1:])]

    @staticmethod
    def from_model(R: np.ndarray, P: np.ndarray, succ: np.ndarray, gamma: float, *, kernels: str | None = None) -> BellmanKernel:
        """Kernel for per-state outcome probabilities ``P[s, a, o]`` (groups found)."""
        tables, group = group_outcome_tables(np.asarray(P, dtype=np.float64))
        return BellmanKernel(StateLayout.from_groups(group, succ, tables.shape[0]), tables, R, gamma, kernels=kernels)

    # -- conversions
    def to_states(self, X: np.ndarray) -> np.ndarray:
        """Layout-order, action-major ``X[a, i]`` -> original ``X[s, a]`` (or (S,) vectors)."""
        if X.ndim == 1:
            return X[self.layout.rank]
        return np.ascontiguousarray(X[:, self.layout.rank].T)

    def from_states(self, X: np.ndarray) -> np.ndarray:
        """Original ``X[s, a]`` (or ``X[s]``) -> layout-order ``X[a, i]`` (or ``X[i]``)."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1:
            return X[self.layout.order]
        return np.ascontiguousarray(X[self.layout.order].T)

    # -- the backup
    def q_values(self, V: np.ndarray, R: np.ndarray | None = None) -> np.ndarray:
        """``Q[a, i] = R[i] + gamma sum_o p[a, o] V[succ_t[o, i]]`` (eq. 2.8); (A, S)."""
        self.backups += 1
        if self.jit is not None:
            return self.jit.q_values(_vector(V), _vector(self.R if R is None else R), self.layout.succ_t, self.layout.bounds, self.gp_all)
        Vn = self._Vn
        np.take(V, self.layout.succ_t, out=Vn)
        Q = np.empty((self.n_actions, V.size))
        for gp, sl in zip(self.gp, self.slices):
            np.matmul(gp, Vn[:, sl], out=Q[:, sl])
        Q += self.R if R is None else R
        return Q

    def soft(self, Q: np.ndarray, beta: float, backup: str) -> tuple[np.ndarray, np.ndarray]:
        """``(V[i], pi[a, i])`` of action-major Q under a backup (eq. 2.1, 2.3-2.5)."""
        if self.jit is not None:
            return self.jit.soft(np.ascontiguousarray(Q, dtype=np.float64), float(beta), *self._mode(beta, backup))
        m = Q.max(axis=0)
        Z = Q - m
        Z *= beta
        np.exp(Z, out=Z)
        total = Z.sum(axis=0)
        Z /= total
        if backup == "boltzmann":
            return np.einsum("as,as->s", Z, Q), Z
        V = np.log(total)
        V *= 1.0 / beta
        V += m
        if backup == "mellowmax":
            V -= np.log(self.n_actions) / beta
        return V, Z

    def _mode(self, beta: float, backup: str) -> tuple[int, float]:
        """The compiled kernels' backup code and mellowmax shift ``log(A) / beta``."""
        assert self.jit is not None
        return self.jit.MODES[backup], (float(np.log(self.n_actions) / beta) if backup == "mellowmax" else 0.0)

    def soft_backup(self, V: np.ndarray, R: np.ndarray | None, beta: float, backup: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Q, T(V), pi)``: :meth:`q_values` then :meth:`soft`, one fused pass on the compiled path."""
        if self.jit is None:
            Q = self.q_values(V, R)
            return (Q, *self.soft(Q, beta, backup))
        self.backups += 1
        R_ = _vector(self.R if R is None else R)
        return self.jit.soft_backup(
            _vector(V), R_, self.layout.succ_t, self.layout.bounds, self.gp_all, float(beta), *self._mode(beta, backup)
        )

    def scatter_outcomes(self, g: np.ndarray) -> np.ndarray:
        """``c[s'] = sum_{i, o: succ_t[o, i] = s'} sum_a p[a, o] g[a, i]`` (the adjoint's right-hand side); (S,)."""
        if self.jit is not None:
            return self.jit.scatter_outcomes(np.ascontiguousarray(g, dtype=np.float64), self.layout.succ_t, self.layout.bounds, self.tables)
        succ_t = self.layout.succ_t
        return np.bincount(succ_t.reshape(-1), weights=self.weighted_outcomes(g).reshape(-1), minlength=g.shape[1])

    def weights(self, Q: np.ndarray, V: np.ndarray, pi: np.ndarray, beta: float, backup: str) -> np.ndarray:
        """``w[a, i] = dV(i) / dQ(a, i)`` (see :func:`value_jacobian`)."""
        if backup == "boltzmann":
            return pi * (1.0 + beta * (Q - V))
        return pi

    def weighted_outcomes(self, w: np.ndarray) -> np.ndarray:
        """``P_w`` entries ``c[o, i] = sum_a w[a, i] p[a, o]``; (O, S)."""
        if self.jit is not None:
            return self.jit.weighted_outcomes(np.ascontiguousarray(w, dtype=np.float64), self.layout.bounds, self.tables, 1.0)
        out = np.empty((self.tables.shape[2], w.shape[1]))
        for t, sl in zip(self.tables, self.slices):
            np.matmul(t.T, w[:, sl], out=out[:, sl])
        return out

    def system_data(self, w: np.ndarray) -> np.ndarray:
        """The entries of ``I - gamma P_w`` row by row: 1, then ``-gamma c[o, i]`` of
        :meth:`weighted_outcomes` for the five successors; (S * 6,), the CSR data of
        :attr:`StateLayout.csr_indices`."""
        if self.jit is not None:
            return self.jit.system_data(np.ascontiguousarray(w, dtype=np.float64), self.layout.bounds, self.tables, self.gamma)
        S, O = w.shape[1], self.tables.shape[2]
        data = np.empty((S, 1 + O))
        data[:, 0] = 1.0
        data[:, 1:] = (-self.gamma) * self.weighted_outcomes(w).T
        return data.reshape(-1)

    def system_matrix(self, w: np.ndarray) -> sp.csr_matrix:
        """``I - gamma P_w`` (S x S, CSR with six entries per row) for weights ``w``."""
        S = w.shape[1]
        return sp.csr_matrix((self.system_data(w), self.layout.csr_indices, self.layout.csr_indptr), shape=(S, S))

    def system_matrix_transpose(self, w: np.ndarray) -> sp.csr_matrix:
        """``(I - gamma P_w)^T`` as CSR (:attr:`StateLayout.csr_transpose`), for the adjoint
        solves: a row-streamed mat-vec instead of the transposed matrix's column scatter."""
        S = w.shape[1]
        entry, indices, indptr = self.layout.csr_transpose
        return sp.csr_matrix((self.system_data(w)[entry], indices, indptr), shape=(S, S))

    def solve_system(
        self,
        w: np.ndarray,
        b: np.ndarray,
        *,
        transpose: bool = False,
        x0: np.ndarray | None,
        atol: float,
        precond: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> tuple[np.ndarray, int]:
        """``(I - gamma P_w) x = b`` (``transpose``: its transpose) by :func:`solve_linear`: ``(x, Krylov iterations)``.
        On the compiled path an unpreconditioned Krylov solve runs in :func:`.kernels.bicgstab`
        on the CSR structure of the layout, without building a scipy matrix."""
        S = b.shape[0]
        if self.jit is None or precond is not None or S <= DENSE_MAX_STATES:
            A = self.system_matrix_transpose(w) if transpose else self.system_matrix(w)
            return solve_linear(A, b, x0=x0, atol=atol, precond=precond)
        if transpose:  # the transpose's rows gather the system's CSR data
            entry, column = self.layout.ell_transpose
            d = self.jit.take(np.append(self.system_data(w), 0.0), entry)
        else:  # every row is its diagonal and five successors: the ELL coefficients are system_ell's
            column = self.layout.ell[1]
            d = self.jit.system_ell(np.ascontiguousarray(w, dtype=np.float64), self.layout.bounds, self.tables, self.gamma)
        return compiled_solve(self.jit, d, column, b, x0=x0, atol=atol)


def _vector(x: np.ndarray) -> np.ndarray:
    """A C-contiguous float64 vector (the compiled kernels' argument type)."""
    return np.ascontiguousarray(x, dtype=np.float64)


def _dot(x: np.ndarray, y: np.ndarray) -> float:
    """``x . y`` by BLAS ``ddot`` (cheaper than numpy's einsum for state vectors).  The
    solvers run it under :func:`~.blas.single_threaded_blas`
    (the estimators' fits and :func:`soft_value_iteration` do): a multi-threaded ``ddot``'s
    thread hand-off can cost milliseconds on a loaded machine."""
    return float(ddot(x, y))


def compiled_solve(
    jit: ModuleType,
    d: np.ndarray,
    column: np.ndarray,
    b: np.ndarray,
    *,
    x0: np.ndarray | None,
    atol: float,
    max_iter: int | None = None,
) -> tuple[np.ndarray, int]:
    """:func:`solve_linear`'s BiCGSTAB in the compiled kernels for the matrix with ELL coefficients
    ``d`` and columns ``column`` (:func:`ell_structure`); the same sparse LU fallback.  Returns
    ``(x, Krylov iterations)``."""
    S = b.shape[0]
    b = _vector(b)
    x_start = np.zeros(S) if x0 is None else _vector(x0)
    x, it, ok = jit.bicgstab(d, column, b, x_start, float(atol), int(max_iter or (2 * S + 200)))
    if not ok:
        rows = np.broadcast_to(np.arange(S), column.shape)
        A = sp.csr_matrix((d.reshape(-1), (rows.reshape(-1), column.reshape(-1))), shape=(S, S))
        x = spla.spsolve(sp.csc_matrix(A), b)
    return np.asarray(x, dtype=np.float64), int(it)


def solve_linear(
    A: sp.spmatrix,
    b: np.ndarray,
    *,
    x0: np.ndarray | None,
    atol: float,
    max_iter: int | None = None,
    precond: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, int]:
    """Solve ``A x = b`` by BiCGSTAB to ``||b - A x||_2 <= atol`` (sparse LU fallback).

    Returns ``(x, Krylov iterations)``.  ``I - gamma P_w`` has its spectrum in the disk
    of radius gamma around 1, so BiCGSTAB converges in tens of iterations.  A lean
    implementation (van der Vorst 1992, right-preconditioned by ``precond`` ~ A^-1 if
    given): two sparse mat-vecs and a few vector updates per iteration, without the
    per-call overhead of a generic LinearOperator; the updates are in-place BLAS axpys
    (one pass over each vector, no temporaries).
    """
    S = b.shape[0]
    if S <= DENSE_MAX_STATES:
        return np.linalg.solve(A.toarray(), b), 0
    max_iter = max_iter or (2 * S + 200)
    M = precond if precond is not None else (lambda z: z)
    x = np.zeros(S) if x0 is None else np.array(x0, dtype=np.float64, copy=True)
    r = np.ascontiguousarray(b - A @ x, dtype=np.float64)
    r_hat = r.copy()
    rho = alpha = omega = 1.0
    v = np.zeros(S)
    p = np.zeros(S)
    atol2 = atol * atol
    it = 0
    ok = False
    while it < max_iter:
        if _dot(r, r) <= atol2:
            ok = True
            break
        it += 1
        rho_new = float(_dot(r_hat, r))
        if rho_new == 0.0 or omega == 0.0:
            break
        beta_k = (rho_new / rho) * (alpha / omega)
        p = daxpy(r, dscal(beta_k, daxpy(v, p, a=-omega)))  # p = r + beta_k (p - omega v)
        p_hat = M(p)
        v = np.asarray(A @ p_hat, dtype=np.float64)
        denom = float(_dot(r_hat, v))
        if denom == 0.0:
            break
        alpha = rho_new / denom
        r = daxpy(v, r, a=-alpha)  # r is now s
        x = daxpy(p_hat, x, a=alpha)
        if _dot(r, r) <= atol2:
            ok = True
            break
        s_hat = M(r)
        t = np.asarray(A @ s_hat, dtype=np.float64)
        tt = float(_dot(t, t))
        if tt == 0.0:
            break
        omega = float(_dot(t, r)) / tt
        x = daxpy(s_hat, x, a=omega)
        r = daxpy(t, r, a=-omega)
        rho = rho_new
    if not ok or not np.all(np.isfinite(x)):
        x = spla.spsolve(sp.csc_matrix(A), b)
    return np.asarray(x, dtype=np.float64), it


# ------------------------------------------------------------------ solver


@dataclass
class SoftVIResult:
    """Fixed point of soft value iteration.

    Attributes:
        Q: (S, A) soft Q-values; V: (S,) soft values; pi: (S, A) Boltzmann policy.
        iterations: Bellman backups performed; converged: reached the tolerance;
        residual: final sup-norm change ``max |T(V) - V|`` of one backup.
        newton_steps: linearised solves (0 for plain iteration);
        krylov_iterations: BiCGSTAB iterations over all Newton steps.
    """

    Q: np.ndarray
    V: np.ndarray
    pi: np.ndarray
    iterations: int
    converged: bool
    residual: float
    newton_steps: int = 0
    krylov_iterations: int = 0


@dataclass
class KernelSolution:
    """:func:`solve_kernel`'s fixed point in layout order (Q, pi action-major (A, S))."""

    Q: np.ndarray
    V: np.ndarray
    pi: np.ndarray
    backups: int
    converged: bool
    residual: float
    newton_steps: int
    krylov_iterations: int

    def in_states(self, kernel: BellmanKernel) -> SoftVIResult:
        """The same fixed point in state order, as a :class:`SoftVIResult`."""
        return SoftVIResult(
            kernel.to_states(self.Q),
            kernel.to_states(self.V),
            kernel.to_states(self.pi),
            self.backups,
            self.converged,
            self.residual,
            self.newton_steps,
            self.krylov_iterations,
        )


RESOLVABLE_ULPS = 16.0
"""A soft Bellman solve stops at the latest when ``max|T(V) - V|`` is this many ulps of ``max|V|`` (a
backup sums five outcomes: its rounding is a few ulps; 16 keeps tolerances of 1e-12 at values near 20)."""


def resolvable_tolerance(tol: float, V_scale: float, gamma: float) -> float:
    """``tol``, raised to the bound ``gamma / (1 - gamma)`` on a residual of :data:`RESOLVABLE_ULPS`
    ulps of the value scale ``V_scale`` where it is finer: a nearly random person (beta near 0)
    planning far ahead has values of 1e5 and more, whose backups float64 resolves only to
    about 1e-11, so a fixed ``tol`` of 1e-10 would never be met."""
    return max(tol, RESOLVABLE_ULPS * float(np.finfo(float).eps) * V_scale * gamma / (1.0 - gamma))


def solve_kernel(
    kernel: BellmanKernel,
    *,
    beta: float,
    backup: str,
    tol: float,
    max_iter: int,
    V0: np.ndarray | None = None,
    solver: str = "auto",
    R: np.ndarray | None = None,
    precond: Callable[[np.ndarray], np.ndarray] | None = None,
) -> KernelSolution:
    """Soft Bellman fixed point of a kernel by Newton (soft policy iteration) or plain iteration.

    Stops when the bound ``gamma / (1 - gamma) * max|T(V) - V|`` on the sup-norm distance
    of Q to the fixed point is below ``tol`` (or below :func:`resolvable_tolerance` of the
    values, where ``tol`` is finer than float64 resolves at their scale); returns ``Q = Q_V`` (eq. 2.8) of the last
    V and ``V = soft(Q)``, ``pi = softmax(beta Q)``, which are mutually consistent.
    ``solver``: "newton", "fixed_point" or "auto" (Newton; for Boltzmann only near a
    fixed point of the damped iteration).  ``precond`` (~ the inverse of a nearby
    ``I - gamma P_w``) preconditions the Newton systems.
    """
    gamma = kernel.gamma
    bound = gamma / (1.0 - gamma)
    S = kernel.layout.n_states
    V = np.zeros(S) if V0 is None else np.array(V0, dtype=np.float64, copy=True)
    use_newton = solver != "fixed_point"
    damped = backup == "boltzmann"
    start = kernel.backups
    newton_steps = krylov = 0
    residual = np.inf
    newton_failed = False
    while True:
        Q, TV, pi = kernel.soft_backup(V, R, beta, backup)
        diff = TV - V
        residual = float(np.max(np.abs(diff)))
        done = kernel.backups - start
        if residual * bound <= resolvable_tolerance(tol, float(np.max(np.abs(TV))), gamma):
            return KernelSolution(Q, TV, pi, done, True, residual, newton_steps, krylov)
        if done >= max_iter:
            return KernelSolution(Q, TV, pi, done, False, residual, newton_steps, krylov)
        newton_now = use_newton and not newton_failed and (not damped or residual < NEWTON_SWITCH_BOLTZMANN)
        if not newton_now:
            V = V + 0.5 * diff if damped else TV
            continue
        # Newton: (I - gamma P_w) dV = T(V) - V, solved to a fraction of the current residual
        w = kernel.weights(Q, TV, pi, beta, backup)
        atol = max(
            min(NEWTON_FORCING[0] * residual, NEWTON_FORCING[1] * residual * residual) * (1.0 - gamma), 1e-3 * tol * (1.0 - gamma) ** 2
        )
        dV, its = kernel.solve_system(w, diff, x0=None if precond is not None else diff, atol=atol * np.sqrt(S), precond=precond)
        newton_steps += 1
        krylov += its
        V_new = V + dV
        if damped:  # accept only a step that reduces the residual (the same fixed point)
            _, T_try, _ = kernel.soft_backup(V_new, R, beta, backup)
            if not np.all(np.isfinite(T_try)) or float(np.max(np.abs(T_try - V_new))) > 0.5 * residual:
                newton_failed = True
                V = V + 0.5 * diff
                continue
        V = V_new


def soft_value_iteration(
    R: np.ndarray,
    P: np.ndarray,
    succ: np.ndarray,
    *,
    beta: float,
    gamma: float,
    backup: str = "lse",
    tol: float = 1e-10,
    max_iter: int = 100_000,
    Q0: np.ndarray | None = None,
    solver: str = "auto",
    kernels: str | None = None,
) -> SoftVIResult:
    """Solve the soft Bellman equation (eq. 2.8 with 2.3/2.4/2.5) to a fixed point.

    Stops when the sup-norm distance of Q to the fixed point, bounded by
    ``gamma / (1 - gamma) * max|T(V) - V|`` for the contracting backups, is below
    ``tol``.  ``Q0`` warm-starts the solve (e.g. from the previous estimate).
    ``solver="fixed_point"`` is plain (for Boltzmann damped, step 0.5) value iteration;
    the default uses Newton steps (module docstring).  ``max_iter`` bounds the backups.
    ``kernels``: :data:`KERNELS` (None: the process default, :func:`use_kernels`).
    """
    check_beta_gamma(beta, gamma)
    check_backup(backup)
    with single_threaded_blas():
        return _soft_value_iteration(
            R, P, succ, beta=beta, gamma=gamma, backup=backup, tol=tol, max_iter=max_iter, Q0=Q0, solver=solver, kernels=kernels
        )


def _soft_value_iteration(
    R: np.ndarray,
    P: np.ndarray,
    succ: np.ndarray,
    *,
    beta: float,
    gamma: float,
    backup: str,
    tol: float,
    max_iter: int,
    Q0: np.ndarray | None,
    solver: str,
    kernels: str | None,
) -> SoftVIResult:
    if solver not in SOLVERS:
        raise ParameterError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    kernel = BellmanKernel.from_model(R, P, succ, gamma, kernels=kernels)
    V0 = None
    if Q0 is not None:
        V0 = soft_value(np.asarray(Q0, dtype=np.float64), beta, backup)[kernel.layout.order]
    return solve_kernel(kernel, beta=beta, backup=backup, tol=tol, max_iter=max_iter, V0=V0, solver=solver).in_states(kernel)


# ------------------------------------------------------------------ several tasks


def task_union_kernel(R: np.ndarray, P: np.ndarray, succ: np.ndarray, gamma: float, *, kernels: str | None = None) -> BellmanKernel:
    """One kernel over T copies of a map, copy t rewarded by ``R[t]`` (T, S).

    The copies are disjoint (copy t's successors stay in copy t), so the union's soft
    Bellman fixed point is the T tasks' fixed points side by side; states of one outcome
    table from every copy are contiguous, so a backup of all T tasks is still one gather
    and one GEMM per tile type (on the compiled path: one fused pass over all T copies), and a
    Newton step one sparse solve.
    """
    R = np.atleast_2d(np.asarray(R, dtype=np.float64))
    T, S = R.shape
    tables, group = group_outcome_tables(np.asarray(P, dtype=np.float64))
    offsets = (S * np.arange(T, dtype=np.int64))[:, None, None]
    succ_union = (np.asarray(succ, dtype=np.int64)[None] + offsets).reshape(T * S, -1)
    layout = StateLayout.from_groups(np.tile(group, T), succ_union, tables.shape[0])
    return BellmanKernel(layout, tables, R.reshape(-1), gamma, kernels=kernels)


def soft_value_iteration_tasks(
    R: np.ndarray,
    P: np.ndarray,
    succ: np.ndarray,
    *,
    beta: float,
    gamma: float,
    backup: str = "lse",
    tol: float = 1e-10,
    max_iter: int = 100_000,
    solver: str = "auto",
    kernels: str | None = None,
) -> list[SoftVIResult]:
    """:func:`soft_value_iteration` for T reward maps ``R[t]`` (T, S) on one map, in one solve.

    The tasks are solved together on :func:`task_union_kernel` (one Newton iteration
    for all of them, each to ``tol``); result t equals ``soft_value_iteration(R[t], ...)``
    up to ``tol``.  The returned counts (backups, Newton steps) are the joint solve's.
    """
    check_beta_gamma(beta, gamma)
    check_backup(backup)
    if solver not in SOLVERS:
        raise ParameterError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    R = np.atleast_2d(np.asarray(R, dtype=np.float64))
    T, S = R.shape
    with single_threaded_blas():
        kernel = task_union_kernel(R, P, succ, gamma, kernels=kernels)
        joint = solve_kernel(kernel, beta=beta, backup=backup, tol=tol, max_iter=max_iter, solver=solver).in_states(kernel)
    A = joint.Q.shape[1]
    Q, V, pi = joint.Q.reshape(T, S, A), joint.V.reshape(T, S), joint.pi.reshape(T, S, A)
    return [
        SoftVIResult(
            Q[t],
            V[t],
            pi[t],
            joint.iterations,
            joint.converged,
            float(np.max(np.abs(V[t] - soft_value(Q[t], beta, backup)))),
            joint.newton_steps,
            joint.krylov_iterations,
        )
        for t in range(T)
    ]
