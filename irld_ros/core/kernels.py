"""Compiled per-state kernels of the soft Bellman operator and its linear systems (Numba).

The same mathematics as :class:`~.planning.BellmanKernel`'s numpy methods, fused into one
pass over the states of each tile type: in the kernel's layout (states grouped by outcome
table, action-major ``Q[a, i]``, ``succ_t[o, i]``) a backup reads ``V`` at the five
successors, forms ``Q[a, i] = R[i] + sum_o gamma p_g[a, o] V[succ_t[o, i]]`` (eq. 2.8),
and writes the soft value and the policy (eq. 2.1, 2.3-2.5) while the block of states is
still in the L1 cache.  The Newton and adjoint systems ``I - gamma P_w`` (and their
transposes) are solved by a BiCGSTAB that runs entirely here, on the CSR structure of
:class:`~.planning.StateLayout`, so an iteration is a handful of passes over S-vectors
instead of a dozen numpy and scipy calls.

The numpy path is the reference: every kernel here computes the same expressions in the
same order of operations where that order is cheap to keep (the CSR mat-vec, the
scatter of the adjoint's right-hand side, the soft-max's normalisation), so results agree
to a few ulps; ``test/core/test_kernels.py`` holds them to 1e-12 relative.  Two
deliberate differences: ``exp`` and ``log`` are evaluated by the vectorisable
polynomials below (within 2 ulps of libm on the arguments a backup produces: ``exp`` of
``beta (Q - max Q) <= 0`` and ``log`` of a soft-max normaliser in ``[1, A]``), and
outcome probabilities that are exactly 0 are skipped, which differs from numpy only where
``V`` is not finite.  Products may be fused into FMAs (``fastmath={"contract"}``), which
only removes roundings.

Every kernel is compiled with ``cache=True`` (the machine code is kept beside this file,
or in Numba's user cache where that directory is not writable); ``python -m
irld_ros.core.kernels --warm`` compiles them once at set-up so that no fit pays for it.
"""

from __future__ import annotations

import argparse
import sys
import time

import numba  # type: ignore[import-untyped]
import numpy as np
from llvmlite import ir  # type: ignore[import-untyped]
from numba import types
from numba.extending import intrinsic  # type: ignore[import-untyped]

JIT = {"nogil": True, "cache": True, "fastmath": {"contract"}, "error_model": "numpy"}
"""Options of every kernel: the GIL released (Krylov columns run in threads), compiled code
cached on disk, FMA contraction and nothing else of fast-math, and numpy's error model (a
division by zero gives inf, as in numpy, with no check that would stop vectorisation)."""

BLOCK = 256
"""States per block of a backup: the block's gathered successor values, Q, exponentials
and policy stay in the L1 cache."""

MATVEC_BLOCK = 4096
"""Rows per block of an ELL mat-vec: its part of ``y`` (32 KB) stays in the L2 cache across the
entries of a row, and each of the entries' streams is read in runs long enough to prefetch."""

MODES = {"boltzmann": 0, "lse": 1, "mellowmax": 2}
"""The backups by the integer code the kernels take."""

_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # fdlibm's split of ln 2: n * _LN2_HI is exact for |n| < 2^20
_LN2_LO = 1.90821492927058770002e-10
_MAGIC = 6755399441055744.0  # 1.5 * 2^52: x + _MAGIC rounds x to an integer held in the low mantissa bits
_MAGIC_BITS = 0x4338000000000000
_EXP_FLOOR = -708.0  # exp below this is subnormal: the kernels return 0 there
_SQRT2 = 1.4142135623730951


@intrinsic
def _bits(typingctx, x):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    """The IEEE-754 bits of a float64 as an int64 (a register move)."""

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@intrinsic
def _from_bits(typingctx, x):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
    """The float64 whose IEEE-754 bits are an int64."""

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@numba.njit(inline="always", **JIT)
def exp_nonpositive(z: float) -> float:  # pragma: no cover - compiled
    """``exp(z)`` for ``z <= 0``, branch-free so that loops over it vectorise.

    ``z = n ln 2 + r`` with ``|r| <= ln 2 / 2`` (Cody-Waite; n rounded by the magic constant,
    read back from the bits), ``exp(r)`` by its Taylor polynomial of degree 13 (truncation
    below 4e-18), ``2^n`` built from the exponent bits.  NaN propagates; ``z < -708`` gives 0.
    """
    x = z if not z < _EXP_FLOOR else _EXP_FLOOR
    v = x * _LOG2E + _MAGIC
    nf = v - _MAGIC
    r = (x - nf * _LN2_HI) - nf * _LN2_LO
    p = 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    scale = _from_bits((_bits(v) - _MAGIC_BITS + 1023) << 52)
    return p * scale if not z < _EXP_FLOOR else 0.0


@numba.njit(inline="always", **JIT)
def log_normaliser(t: float) -> float:  # pragma: no cover - compiled
    """``log(t)`` for a normal positive ``t`` (a soft-max normaliser, in ``[1, A]``), branch-free.

    ``t = 2^e m`` with ``m`` in ``[sqrt(1/2), sqrt(2))`` from the bits, then
    ``log m = 2 atanh(s)``, ``s = (m - 1) / (m + 1)``, by its series to ``s^21``
    (``|s| <= 0.172``: truncation below 3e-17).
    """
    b = _bits(t)
    m = _from_bits((b & 0x000FFFFFFFFFFFFF) | 0x3FF0000000000000)
    e = _from_bits((b >> 52) | 0x4330000000000000) - 4503599627370495.0 - 1024.0  # 2^52 + exponent field, less 2^52 + 1023
    big = m > _SQRT2
    m = m * 0.5 if big else m
    e = e + 1.0 if big else e
    f = m - 1.0
    s = f / (2.0 + f)
    s2 = s * s
    q = 2.0 / 21.0
    q = q * s2 + 2.0 / 19.0
    q = q * s2 + 2.0 / 17.0
    q = q * s2 + 2.0 / 15.0
    q = q * s2 + 2.0 / 13.0
    q = q * s2 + 2.0 / 11.0
    q = q * s2 + 2.0 / 9.0
    q = q * s2 + 2.0 / 7.0
    q = q * s2 + 2.0 / 5.0
    q = q * s2 + 2.0 / 3.0
    log_m = 2.0 * s + s * s2 * q
    return (e * _LN2_HI + log_m) + e * _LN2_LO


@numba.njit(**JIT)
def _soft_block(
    Q: np.ndarray, lo: int, hi: int, beta: float, mode: int, shift: float, V: np.ndarray, pi: np.ndarray, scratch: np.ndarray
) -> None:  # pragma: no cover - compiled
    """``V[i]``, ``pi[a, i]`` of ``Q[:, lo:hi]`` under a backup (eq. 2.1, 2.3-2.5), as :meth:`~.planning.BellmanKernel.soft`."""
    A = Q.shape[0]
    n = hi - lo
    m = scratch[0]
    total = scratch[1]
    q = Q[0, lo:hi]
    for k in range(n):
        m[k] = q[k]
        total[k] = 0.0
    for a in range(1, A):
        q = Q[a, lo:hi]
        for k in range(n):
            x = q[k]
            m[k] = x if (x > m[k]) | (x != x) else m[k]
    for a in range(A):
        q = Q[a, lo:hi]
        p = pi[a, lo:hi]
        for k in range(n):
            p[k] = exp_nonpositive((q[k] - m[k]) * beta)
        for k in range(n):
            total[k] += p[k]
    for a in range(A):
        p = pi[a, lo:hi]
        for k in range(n):
            p[k] = p[k] / total[k]
    v = V[lo:hi]
    if mode == 0:
        for k in range(n):
            v[k] = 0.0
        for a in range(A):
            p = pi[a, lo:hi]
            q = Q[a, lo:hi]
            for k in range(n):
                v[k] += p[k] * q[k]
        return
    inv_beta = 1.0 / beta
    for k in range(n):
        v[k] = log_normaliser(total[k]) * inv_beta + m[k] - shift


@numba.njit(**JIT)
def _q_block(
    V: np.ndarray, R: np.ndarray, succ_t: np.ndarray, gp: np.ndarray, lo: int, hi: int, Q: np.ndarray, Vn: np.ndarray
) -> None:  # pragma: no cover - compiled
    """``Q[a, i] = R[i] + sum_o gp[a, o] V[succ_t[o, i]]`` for ``i`` in ``lo:hi`` of one group (eq. 2.8)."""
    A, O = gp.shape
    n = hi - lo
    for o in range(O):
        s = succ_t[o, lo:hi]
        vn = Vn[o]
        for k in range(n):
            vn[k] = V[s[k]]
    r = R[lo:hi]
    for a in range(A):
        q = Q[a, lo:hi]
        for k in range(n):
            q[k] = 0.0
        for o in range(O):
            c = gp[a, o]
            if c == 0.0:
                continue
            vn = Vn[o]
            for k in range(n):
                q[k] += c * vn[k]
        for k in range(n):
            q[k] += r[k]


@numba.njit(**JIT)
def q_values(
    V: np.ndarray, R: np.ndarray, succ_t: np.ndarray, bounds: np.ndarray, gp: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled
    """``Q[a, i]`` of eq. 2.8 in layout order: ``gp[g] = gamma p_g`` (G, A, O), group g at ``bounds[g]:bounds[g + 1]``; (A, S)."""
    A, O = gp.shape[1], gp.shape[2]
    Q = np.empty((A, V.size))
    Vn = np.empty((O, BLOCK))
    for g in range(bounds.size - 1):
        for lo in range(bounds[g], bounds[g + 1], BLOCK):
            _q_block(V, R, succ_t, gp[g], lo, min(lo + BLOCK, bounds[g + 1]), Q, Vn)
    return Q


@numba.njit(**JIT)
def soft(Q: np.ndarray, beta: float, mode: int, shift: float) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """``(V[i], pi[a, i])`` of action-major ``Q`` (mode: :data:`MODES`; ``shift`` = log(A) / beta for mellowmax, else 0)."""
    A, S = Q.shape
    V = np.empty(S)
    pi = np.empty((A, S))
    scratch = np.empty((2, BLOCK))
    for lo in range(0, S, BLOCK):
        _soft_block(Q, lo, min(lo + BLOCK, S), beta, mode, shift, V, pi, scratch)
    return V, pi


@numba.njit(**JIT)
def soft_backup(
    V: np.ndarray, R: np.ndarray, succ_t: np.ndarray, bounds: np.ndarray, gp: np.ndarray, beta: float, mode: int, shift: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """One fused soft Bellman backup: ``(Q[a, i], T(V)[i], pi[a, i])`` (eq. 2.8 then 2.1, 2.3-2.5), block by block."""
    A, O = gp.shape[1], gp.shape[2]
    S = V.size
    Q = np.empty((A, S))
    TV = np.empty(S)
    pi = np.empty((A, S))
    Vn = np.empty((O, BLOCK))
    scratch = np.empty((2, BLOCK))
    for g in range(bounds.size - 1):
        for lo in range(bounds[g], bounds[g + 1], BLOCK):
            hi = min(lo + BLOCK, bounds[g + 1])
            _q_block(V, R, succ_t, gp[g], lo, hi, Q, Vn)
            _soft_block(Q, lo, hi, beta, mode, shift, TV, pi, scratch)
    return Q, TV, pi


@numba.njit(**JIT)
def weighted_outcomes(w: np.ndarray, bounds: np.ndarray, tables: np.ndarray, scale: float) -> np.ndarray:  # pragma: no cover - compiled
    """``scale * c[o, i]``, ``c[o, i] = sum_a w[a, i] p_g[a, o]`` (the entries of ``P_w``); (O, S).
    Block by block of :data:`BLOCK` states, so ``w`` and ``c`` pass through memory once."""
    O = tables.shape[2]
    out = np.empty((O, w.shape[1]))
    for g in range(bounds.size - 1):
        for lo in range(bounds[g], bounds[g + 1], BLOCK):
            _outcome_block(w, tables[g], scale, lo, min(lo + BLOCK, bounds[g + 1]), out, 0)
    return out


@numba.njit(**JIT)
def _outcome_block(
    w: np.ndarray, table: np.ndarray, scale: float, lo: int, hi: int, out: np.ndarray, row0: int
) -> None:  # pragma: no cover - compiled
    """``out[row0 + o, i] = scale * sum_a w[a, i] table[a, o]`` for ``i`` in ``lo:hi`` (``a`` in
    order from 0, exact zeros of the table skipped; ``scale`` 1 applies none)."""
    A, O = table.shape
    for o in range(O):
        c = out[row0 + o, lo:hi]
        for k in range(hi - lo):
            c[k] = 0.0
        for a in range(A):
            p = table[a, o]
            if p == 0.0:
                continue
            wa = w[a, lo:hi]
            for k in range(hi - lo):
                c[k] += wa[k] * p
        if scale != 1.0:
            for k in range(hi - lo):
                c[k] = scale * c[k]


@numba.njit(**JIT)
def system_ell(w: np.ndarray, bounds: np.ndarray, tables: np.ndarray, gamma: float) -> np.ndarray:  # pragma: no cover - compiled
    """The ELL coefficients of ``I - gamma P_w``, whose every CSR row is its diagonal and five
    successors in order (:class:`~.planning.StateLayout`): row 0 ones, row ``1 + o`` the
    entries ``-gamma c[o, i]``; (1 + O, S)."""
    O = tables.shape[2]
    S = w.shape[1]
    d = np.empty((1 + O, S))
    for i in range(S):
        d[0, i] = 1.0
    for g in range(bounds.size - 1):
        for lo in range(bounds[g], bounds[g + 1], BLOCK):
            _outcome_block(w, tables[g], -gamma, lo, min(lo + BLOCK, bounds[g + 1]), d, 1)
    return d


@numba.njit(**JIT)
def system_data(w: np.ndarray, bounds: np.ndarray, tables: np.ndarray, gamma: float) -> np.ndarray:  # pragma: no cover - compiled
    """The CSR data of ``I - gamma P_w`` row by row (1, then ``-gamma c[o, i]``): :func:`system_ell`'s
    coefficients, row-major; (S * (1 + O),)."""
    return system_ell(w, bounds, tables, gamma).T.copy().reshape(-1)


@numba.njit(**JIT)
def scatter_outcomes(
    g: np.ndarray, succ_t: np.ndarray, bounds: np.ndarray, tables: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled
    """``c[s'] = sum_{i, o: succ_t[o, i] = s'} sum_a p_g[a, o] g[a, i]`` (the adjoint's right-hand side), summed in
    the order of ``np.bincount`` over the flattened (O, S) array."""
    c = weighted_outcomes(g, bounds, tables, 1.0)
    O, S = c.shape
    out = np.zeros(S)
    for o in range(O):
        for i in range(S):
            out[succ_t[o, i]] += c[o, i]
    return out


@numba.njit(**JIT)
def take(x: np.ndarray, index: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """``x[index]`` for an index array of any shape (the ELL coefficients from the CSR data)."""
    flat = index.reshape(-1)
    out = np.empty(flat.size)
    for k in range(flat.size):
        out[k] = x[flat[k]]
    return out.reshape(index.shape)


@numba.njit(**JIT)
def ell_matvec(d: np.ndarray, column: np.ndarray, x: np.ndarray, y: np.ndarray) -> None:  # pragma: no cover - compiled
    """``y = A x`` for ``A`` in ELL form (``d[k, i]``, ``column[k, i]``: the k-th CSR entry of row i, short rows
    padded with zeros, :func:`~.planning.ell_structure`), each row summed from 0 in the order of its
    CSR entries (the order of scipy's ``csr_matvec``; padding adds exact zeros), block by block of
    :data:`MATVEC_BLOCK` rows so that each block of ``y`` stays in the cache while its entries are added."""
    W, S = d.shape
    for lo in range(0, S, MATVEC_BLOCK):
        hi = min(lo + MATVEC_BLOCK, S)
        yb = y[lo:hi]
        for i in range(hi - lo):
            yb[i] = 0.0
        for k in range(W):
            dk = d[k, lo:hi]
            ck = column[k, lo:hi]
            for i in range(hi - lo):
                yb[i] += dk[i] * x[ck[i]]


@numba.njit(nogil=True, cache=True, fastmath={"contract", "reassoc"}, error_model="numpy")
def _dot(x: np.ndarray, y: np.ndarray) -> float:  # pragma: no cover - compiled
    """``x . y``, summed in vector lanes (reassociated, as BLAS ``ddot`` is)."""
    acc = 0.0
    for k in range(x.size):
        acc += x[k] * y[k]
    return acc


@numba.njit(**JIT)
def bicgstab(
    d: np.ndarray, column: np.ndarray, b: np.ndarray, x0: np.ndarray, atol: float, max_iter: int
) -> tuple[np.ndarray, int, bool]:  # pragma: no cover - compiled
    """``A x = b`` (``A`` in ELL form) by BiCGSTAB to ``||b - A x||_2 <= atol`` from ``x0``:
    :func:`~.planning.solve_linear`'s iteration (van der Vorst 1992, unpreconditioned), its vector
    updates fused.  Returns ``(x, iterations, converged)``; the caller falls back to a direct solve
    when it did not converge or x is not finite."""
    S = b.size
    x = x0.copy()
    r = np.empty(S)
    ell_matvec(d, column, x, r)
    for k in range(S):
        r[k] = b[k] - r[k]
    r_hat = r.copy()
    rho = alpha = omega = 1.0
    v = np.zeros(S)
    p = np.zeros(S)
    t = np.empty(S)
    atol2 = atol * atol
    it = 0
    ok = False
    while it < max_iter:
        if _dot(r, r) <= atol2:
            ok = True
            break
        it += 1
        rho_new = _dot(r_hat, r)
        if rho_new == 0.0 or omega == 0.0:
            break
        beta_k = (rho_new / rho) * (alpha / omega)
        for k in range(S):
            p[k] = r[k] + beta_k * (p[k] - omega * v[k])
        ell_matvec(d, column, p, v)
        denom = _dot(r_hat, v)
        if denom == 0.0:
            break
        alpha = rho_new / denom
        for k in range(S):
            r[k] = r[k] - alpha * v[k]
            x[k] = x[k] + alpha * p[k]
        if _dot(r, r) <= atol2:
            ok = True
            break
        ell_matvec(d, column, r, t)
        tt = _dot(t, t)
        if tt == 0.0:
            break
        omega = _dot(t, r) / tt
        for k in range(S):
            x[k] = x[k] + omega * r[k]
            r[k] = r[k] - omega * t[k]
        rho = rho_new
    for k in range(S):
        if not np.isfinite(x[k]):
            ok = False
            break
    return x, it, ok


# ------------------------------------------------------------------ observation model


@numba.njit(**JIT)
def chain_moves(
    pose_ptr: np.ndarray,
    episode_ptr: np.ndarray,
    state: np.ndarray,
    nexts: np.ndarray,
    action: np.ndarray,
    offset: np.ndarray,
    tile: np.ndarray,
    probs: np.ndarray,
    pi: np.ndarray,
) -> np.ndarray:  # pragma: no cover - compiled
    """``move[i, o]``: the probability that candidate i reaches the next pose's candidate
    ``nexts[i, o]``, summed over the outcomes that reach it into the first of them (0 for the
    others): ``T(s' | s, a)``, or ``sum_b pi(b | s) T(s' | s, b)`` for an unobserved action
    (``a = -1``), as :func:`~.observation.e_step`'s moves (arguments as :func:`chain_posteriors`)."""
    O, A = nexts.shape[1], probs.shape[1]
    move = np.zeros((state.size, O))
    for ep in range(episode_ptr.size - 1):
        off = offset[ep]
        for p in range(episode_ptr[ep], episode_ptr[ep + 1] - 1):
            a = action[p]
            for i in range(pose_ptr[p], pose_ptr[p + 1]):
                s = state[i] + off
                k = tile[s]
                for o in range(O):
                    j = nexts[i, o]
                    if j < 0:
                        continue
                    if a >= 0:
                        out = probs[k, a, o]
                    else:
                        out = 0.0
                        for b in range(A):
                            out += pi[s, b] * probs[k, b, o]
                    first = o
                    for o2 in range(o):
                        if nexts[i, o2] == j:
                            first = o2
                            break
                    move[i, first] += out
    return move


@numba.njit(**JIT)
def chain_posteriors(
    log_obs: np.ndarray,
    pose_ptr: np.ndarray,
    episode_ptr: np.ndarray,
    state: np.ndarray,
    nexts: np.ndarray,
    action: np.ndarray,
    offset: np.ndarray,
    tile: np.ndarray,
    probs: np.ndarray,
    pi: np.ndarray,
    floor: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:  # pragma: no cover - compiled
    """Forward-backward over every episode's candidate cells (:func:`~.observation.forward_backward`,
    Rabiner 1989 eq. 18-27 with per-step scaling) without forming the (C_t, C_{t+1}) move
    matrices: a move is sparse (at most 5 successors of a candidate among the next pose's
    candidates, :func:`chain_moves`) plus ``floor`` for every pair, so a step costs O(5 C).

    Candidates of all poses are flat: pose p's are ``pose_ptr[p]:pose_ptr[p + 1]``, episode e's
    poses ``episode_ptr[e]:episode_ptr[e + 1]``; candidate i is ``state[i]`` (plus the episode's
    task ``offset[e]`` in ``tile`` / ``pi``), its log emission ``log_obs[i]``, and its outcome o
    reaches the next pose's candidate ``nexts[i, o]`` (local index; -1 none, and -1 on an
    episode's last pose); ``action[p]`` is the action taken at pose p (-1 unobserved, -2 the last
    pose).  Returns ``gamma`` (N,) ``P(s_t | y)``, ``xi`` (N, 5) ``P(s_t, s_{t+1} | y)`` of the
    pair candidate i and its outcome o's candidate (floor included; 0 where o reaches no
    candidate or an earlier outcome reaches the same one), each episode's ``log p(y)`` and -1,
    or the pose at which no candidate is one move from the last ones (then nothing else holds)."""
    N, O = log_obs.size, nexts.shape[1]
    move = chain_moves(pose_ptr, episode_ptr, state, nexts, action, offset, tile, probs, pi)
    gamma = np.zeros(N)
    xi = np.zeros((N, O))
    log_c = np.zeros(episode_ptr.size - 1)
    alpha = np.empty(N)
    beta = np.empty(N)
    e = np.empty(N)
    for ep in range(episode_ptr.size - 1):
        p0, p1 = episode_ptr[ep], episode_ptr[ep + 1]
        off = offset[ep]
        for p in range(p0, p1):  # emissions (an observed action weighs its cell by pi(a | s)), shifted by their max
            c0, c1 = pose_ptr[p], pose_ptr[p + 1]
            a = action[p]
            m = -np.inf
            for i in range(c0, c1):
                v = log_obs[i]
                if a >= 0:
                    v += np.log(max(pi[state[i] + off, a], 1e-300))
                e[i] = v
                m = max(m, v)
            z = 0.0
            for i in range(c0, c1):
                e[i] = np.exp(e[i] - m)
                z += e[i]
            if p == p0:
                for i in range(c0, c1):
                    alpha[i] = e[i] / z
                log_c[ep] += np.log(z) + m - np.log(c1 - c0)
                continue
            q0 = pose_ptr[p - 1]
            mass = 0.0
            for i in range(q0, c0):
                mass += alpha[i]
            for j in range(c0, c1):
                alpha[j] = floor * mass
            for i in range(q0, c0):
                for o in range(O):
                    j = nexts[i, o]
                    if j >= 0:
                        alpha[c0 + j] += alpha[i] * move[i, o]
            zz = 0.0
            for j in range(c0, c1):
                alpha[j] *= e[j]
                zz += alpha[j]
            if not zz > 0.0:
                return gamma, xi, log_c, p
            for j in range(c0, c1):
                alpha[j] /= zz
            log_c[ep] += np.log(zz) + m
        for i in range(pose_ptr[p1 - 1], pose_ptr[p1]):
            beta[i] = 1.0
        for p in range(p1 - 2, p0 - 1, -1):
            c0, c1, n1 = pose_ptr[p], pose_ptr[p + 1], pose_ptr[p + 2]
            eb_sum = 0.0
            for j in range(c1, n1):
                eb_sum += e[j] * beta[j]
            total = 0.0
            for i in range(c0, c1):
                b = floor * eb_sum
                for o in range(O):
                    j = nexts[i, o]
                    if j >= 0:
                        b += move[i, o] * e[c1 + j] * beta[c1 + j]
                beta[i] = b
                total += alpha[i] * b
            bsum = 0.0
            for i in range(c0, c1):  # xi of the pairs one move joins (the floor's share of all others is in total)
                for o in range(O):
                    j = nexts[i, o]
                    first = j >= 0
                    for o2 in range(o):
                        if nexts[i, o2] == j:
                            first = False
                    if first:
                        xi[i, o] = alpha[i] * (move[i, o] + floor) * e[c1 + j] * beta[c1 + j] / total
                bsum += beta[i]
            for i in range(c0, c1):
                beta[i] /= bsum
        for p in range(p0, p1):
            c0, c1 = pose_ptr[p], pose_ptr[p + 1]
            g = 0.0
            for i in range(c0, c1):
                gamma[i] = alpha[i] * beta[i]
                g += gamma[i]
            for i in range(c0, c1):
                gamma[i] /= g
    return gamma, xi, log_c, -1


# ------------------------------------------------------------------ set-up


def warm() -> float:
    """Compile (or load from the cache) every kernel for the argument types the solvers pass
    (:class:`~.planning.BellmanKernel` and its solves); seconds taken."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    G, A, O, S = 2, 5, 5, 600
    tables = rng.dirichlet(np.ones(O), size=(G, A))
    bounds = np.array([0, 400, S], dtype=np.int64)
    succ_t = rng.integers(0, S, size=(O, S)).astype(np.int64)
    V, R = rng.random(S), rng.random(S)
    for mode, shift in ((0, 0.0), (1, 0.0), (2, float(np.log(A) / 5.0))):
        Q, _, pi = soft_backup(V, R, succ_t, bounds, 0.9 * tables, 5.0, mode, shift)
        soft(q_values(V, R, succ_t, bounds, 0.9 * tables), 5.0, mode, shift)
    weighted_outcomes(pi, bounds, tables, 1.0)
    scatter_outcomes(pi, succ_t, bounds, tables)
    data = np.append(system_data(pi, bounds, tables, 0.9), 0.0)
    entry = np.arange(S * (1 + O), dtype=np.int64).reshape(S, 1 + O).T.copy()
    column = np.concatenate([np.arange(S)[None], succ_t]).astype(np.int32)
    bicgstab(take(data, entry), column, rng.random(S), np.zeros(S), 1e-8, 100)
    pose_ptr, episode_ptr = np.arange(0, 9, 3, dtype=np.int64), np.array([0, 2], dtype=np.int64)
    nexts = np.where(np.arange(6 * O).reshape(6, O) % 3 < 2, 0, -1)
    nexts[3:] = -1
    pi = rng.dirichlet(np.ones(A), size=S)
    chain_posteriors(-rng.random(6), pose_ptr, episode_ptr, np.arange(6, dtype=np.int64), nexts, np.array([-1, -2], dtype=np.int64),
                     np.zeros(1, dtype=np.int64), np.zeros(S, dtype=np.int64), tables, pi, 1e-12)  # fmt: skip
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    """``python -m irld_ros.core.kernels --warm``: fill the compilation cache."""
    parser = argparse.ArgumentParser(prog="python -m irld_ros.core.kernels", description="Compile the Numba kernels into their cache.")
    parser.add_argument("--warm", action="store_true", help="compile (or load) every kernel now")
    args = parser.parse_args(argv)
    if args.warm:
        print(f"[irld_ros] numba {numba.__version__} kernels ready in {warm():.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
