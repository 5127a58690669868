"""The Laplace step's forward sensitivities in torch: every right-hand side by one batched BiCGSTAB.

On large maps :func:`~.implicit.forward_value_sensitivities` (the Krylov branch) solves

    (I - gamma P_w) dV_j = rhs_j,   j = 1 .. K A (O - 1)                      (2.14)

for every reduced logit column j.  The numpy path runs one BiCGSTAB per column on worker
threads; here all columns advance together on a torch device: the iterates are (S, m)
matrices, each column carries its own BiCGSTAB scalars (rho_j, alpha_j, omega_j; van der
Vorst 1992, unpreconditioned, the recurrences of :func:`~.planning.solve_linear`
column by column), and a half-step is one sparse-CSR @ dense (S, m) product.  Column j
stops at ``||rhs_j - A x_j||_2 <= KRYLOV_RTOL ||rhs_j||_2``, as the numpy path's does;
stopped columns leave the batch (the iterates are compacted, so later products are
narrower).  A column that breaks down (a zero rho, omega or denominator, a non-finite
residual) or is not done after ``2 S + 200`` iterations is finished by the numpy
solver, :func:`~.planning.solve_linear`, restarted from its last finite iterate (it
falls back to a sparse LU in turn).  In exact arithmetic the iterates are the numpy
path's, so the sensitivities agree with it to rounding and the Krylov tolerance.

Columns go through in blocks of at most :data:`BATCH_MAX_ENTRIES` / S, which bounds the
working set (about nine (S, m) float64 matrices) on a GPU and on CPU tensors alike.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np
import scipy.sparse as sp
import torch

from .planning import solve_linear
from .planning_torch import DTYPE, torch_device

BATCH_MAX_ENTRIES = 2**24
"""At most this many entries (S x columns) per (S, m) iterate of :func:`batched_bicgstab`'s
blocks: 128 MiB each, about 1.2 GiB of working set (16 columns at 1024^2 cells, every
column of a typical map at 512^2)."""


@contextmanager
def cpu_threads(device: torch.device, n: int) -> Iterator[None]:
    """On CPU tensors, torch on ``n`` intra-op threads inside the block (restored after); on a
    GPU nothing.  The batched products are (S, m) wide, where threads pay off, unlike the
    vector operations of :func:`~.planning_torch.one_cpu_thread`."""
    if device.type != "cpu":
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def csr_tensor(A: sp.csr_matrix, device: torch.device) -> torch.Tensor:
    """The scipy CSR matrix ``A`` as a float64 sparse CSR tensor on ``device`` (entries of a repeated column add up)."""
    crow = torch.as_tensor(np.asarray(A.indptr, dtype=np.int64), device=device)
    col = torch.as_tensor(np.asarray(A.indices, dtype=np.int64), device=device)
    values = torch.as_tensor(np.asarray(A.data, dtype=np.float64), dtype=DTYPE, device=device)
    with warnings.catch_warnings():  # torch calls its CSR tensors beta, once per process
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, col, values, size=A.shape, check_invariants=False)


def batched_bicgstab(
    A: torch.Tensor, B: torch.Tensor, *, rtol: float, max_iter: int | None = None
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Solve ``A X[:, j] = B[:, j]`` for every column by BiCGSTAB from zero, all columns at once.

    ``A`` (S, S) sparse CSR, ``B`` (S, m) dense, on one device.  Column j stops at
    ``||B_j - A X_j|| <= rtol ||B_j||`` (a zero column at once, its solution zero).  Returns
    ``(X (S, m), failed (m,) bool, iterations)``: a failed column broke down or ran out of
    iterations, and its X column is the last finite iterate (zero if none).  Every update
    is in place and the products and column dots write into buffers kept across
    iterations: on CPU tensors a fresh (S, m) result costs more than the product itself
    (page faults).
    """
    S, m = B.shape
    max_iter = max_iter or (2 * S + 200)
    X_out = torch.zeros_like(B)
    failed = torch.zeros(m, dtype=torch.bool, device=B.device)
    atol2 = (rtol * torch.linalg.vector_norm(B, dim=0)) ** 2
    live = torch.arange(m, device=B.device)  # original column of each working column
    X = torch.zeros_like(B)
    R = B.clone()
    R_hat = B.clone()
    P = torch.zeros_like(B)
    V = torch.zeros_like(B)
    T = torch.empty_like(B)
    W = torch.empty_like(B)  # the column dots' products
    rho, alpha, omega = (torch.ones(m, dtype=DTYPE, device=B.device) for _ in range(3))
    it = 0

    def dot(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """``sum_i x[i, j] y[i, j]`` per working column; (m,)."""
        return torch.mul(x, y, out=W).sum(dim=0)

    on = torch.ones(m, dtype=torch.bool, device=B.device)  # working columns not yet retired

    def retire(done: torch.Tensor, bad: torch.Tensor) -> None:
        """Write the working columns in ``done | bad`` out (``bad`` ones flagged failed) and
        switch them off; compact the iterates once a quarter of the width is off (a column
        gather of every iterate costs several iterations' vector work, and an off column's
        arithmetic touches no other column)."""
        nonlocal X, R, R_hat, P, V, T, W, rho, alpha, omega, atol2, live, on
        out = (done | bad) & on
        X_out[:, live[out]] = X[:, out]
        failed[live[bad & on]] = True
        on = on & ~out
        n_on = int(on.sum())
        if n_on == 0 or 4 * n_on > 3 * on.numel():
            return
        k = torch.nonzero(on).reshape(-1)
        X, R, R_hat, P, V = (Z.index_select(1, k) for Z in (X, R, R_hat, P, V))
        T, W = torch.empty_like(X), torch.empty_like(X)
        rho, alpha, omega, atol2, live, on = (z[k] for z in (rho, alpha, omega, atol2, live, on))

    def settle(rr: torch.Tensor, *extra_bad: torch.Tensor) -> bool:
        """Retire the columns with ``rr <= atol2`` (done) or a breakdown; whether any are left."""
        done = rr <= atol2
        bad = ~torch.isfinite(rr) & ~done
        for e in extra_bad:
            bad = bad | (e & ~done)
        if bool(((done | bad) & on).any()):
            retire(done, bad)
        return bool(on.any())

    while it < max_iter:
        if not settle(dot(R, R)):
            return X_out, failed, it
        it += 1
        rho_new = dot(R_hat, R)
        broken = (rho_new == 0) | (omega == 0)
        if bool((broken & on).any()):  # out of the batch, to the numpy solver
            retire(torch.zeros_like(broken), broken)
            if not bool(on.any()):
                return X_out, failed, it
            rho_new = dot(R_hat, R)  # at the width retire left
        beta = (rho_new / rho) * (alpha / omega)
        P.addcmul_(V, omega, value=-1.0).mul_(beta).add_(R)  # P = R + beta (P - omega V)
        torch.addmm(V, A, P, beta=0.0, out=V)  # V = A P
        denom = dot(R_hat, V)
        zero = denom == 0
        alpha = torch.where(zero, 0.0, rho_new / denom.masked_fill(zero, 1.0))  # a zero denominator: no step, then out
        R.addcmul_(V, alpha, value=-1.0)  # R is now the half-step residual s
        X.addcmul_(P, alpha)
        rho = rho_new
        if not settle(dot(R, R), zero):
            return X_out, failed, it
        torch.addmm(T, A, R, beta=0.0, out=T)  # T = A s
        tt = dot(T, T)
        zero = tt == 0
        omega = torch.where(zero, 0.0, dot(T, R) / tt.masked_fill(zero, 1.0))
        X.addcmul_(R, omega)
        R.addcmul_(T, omega, value=-1.0)
        if bool((zero & on).any()):
            retire(torch.zeros_like(zero), zero)
            if not bool(on.any()):
                return X_out, failed, it
    # out of iterations: what is left is flagged failed
    retire(torch.zeros_like(on), on.clone())
    return X_out, failed, it


def torch_krylov(device_name: str, rtol: float, *, threads: int = 1) -> Callable[[sp.csr_matrix, np.ndarray], np.ndarray]:
    """A ``(A, x) -> A^-1 x`` for :func:`~.implicit.forward_value_sensitivities`'s Krylov branch on a torch device.

    ``x`` (S,) or (S, m) numpy; its columns are solved by :func:`batched_bicgstab` to
    relative residual ``rtol`` in blocks of :data:`BATCH_MAX_ENTRIES` / S columns, on
    ``device_name`` ("torch-cpu" or "cuda"; ``threads`` intra-op threads on CPU tensors),
    each failed column finished by the numpy :func:`~.planning.solve_linear`.  ``A`` is
    put on the device once per matrix (the last one is kept).  Returns numpy, shaped as ``x``.
    """
    device = torch_device(device_name)
    cache: list[tuple[sp.csr_matrix, torch.Tensor]] = []

    def solve(A: sp.csr_matrix, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        S = A.shape[0]
        cols = x.reshape(S, -1)
        out = np.zeros_like(cols)
        with cpu_threads(device, threads):
            if not cache or cache[0][0] is not A:
                cache[:] = [(A, csr_tensor(A, device))]
            A_t = cache[0][1]
            block = max(1, BATCH_MAX_ENTRIES // S)
            for start in range(0, cols.shape[1], block):
                sl = slice(start, min(start + block, cols.shape[1]))
                B = torch.as_tensor(np.ascontiguousarray(cols[:, sl]), dtype=DTYPE, device=device)
                X, failed, _ = batched_bicgstab(A_t, B, rtol=rtol)
                out[:, sl] = X.cpu().numpy()
                for j in torch.nonzero(failed).reshape(-1).tolist():
                    b = np.ascontiguousarray(cols[:, start + j])
                    x0 = out[:, start + j]
                    out[:, start + j] = solve_linear(
                        A, b, x0=x0 if np.all(np.isfinite(x0)) else None, atol=rtol * float(np.linalg.norm(b))
                    )[0]
        return out.reshape(x.shape)

    return solve
