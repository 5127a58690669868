"""The soft Bellman fixed point and its adjoint in torch: the GPU path of the tabular ED objective.

The same mathematics as :func:`~.planning.solve_kernel` and
:func:`~.implicit.adjoint_in_layout`, in float64 on a torch device, in the same layout
(:class:`~.planning.BellmanKernel`: states grouped by tile type, action-major arrays):

    Q(a, i) = R(i) + gamma sum_o p[a, o] V(succ_t[o, i])                     (2.8)
    V(i) = log(sum_a exp(beta Q(a, i))) / beta  [- log(A) / beta]            (2.4, 2.5)
    V(i) = sum_a pi(a | i) Q(a, i)                                           (2.3)

a backup being one gather of successor values, one 5 x 5 matmul per tile type and a
log-sum-exp over the five action rows.  The fixed point is found by Newton steps
``(I - gamma P_w) dV = T(V) - V`` (soft policy iteration for lse and mellowmax, the
damped iteration with a Newton polish for Boltzmann, as :mod:`.planning`), each solved by
BiCGSTAB; the gradient by one adjoint solve ``(I - gamma P_w)^T nu = c`` and eq. 2.13 (the
equations of :mod:`.implicit`).  Both systems are torch sparse CSR tensors on the
numpy path's structure (:attr:`~.planning.StateLayout.csr_indices`, six entries per row,
and the transpose's rows from :attr:`~.planning.StateLayout.csr_transpose`), so the
adjoint's mat-vec streams rows instead of scattering into columns.

Arrays cross the boundary as numpy (:class:`TorchPlanner` takes and returns what
:func:`~.planning.solve_kernel` and :func:`~.implicit.adjoint_in_layout` do), so the
objective around them is unchanged; results agree with the numpy path to the solver
tolerances.  The
Laplace step's forward sensitivities on large maps (their Krylov branch) run on the same
devices by a batched BiCGSTAB in :mod:`.implicit_torch`; the preconditioned solves (the
probes of :meth:`~.estimators.objective.EDObjective.neg_hessian`) and the sensitivities'
dense and LU branches stay numpy.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch

from .errors import ParameterError
from .implicit import KernelAdjoint
from .planning import (
    DENSE_MAX_STATES,
    NEWTON_FORCING,
    NEWTON_SWITCH_BOLTZMANN,
    SOLVERS,
    BellmanKernel,
    KernelSolution,
    StateLayout,
    resolvable_tolerance,
)

DTYPE = torch.float64
TORCH_DEVICES = ("torch-cpu", "cuda")
"""``EstimatorConfig.device`` values that put the ED objective's solves in torch (``cpu``: numpy)."""


def torch_device(name: str) -> torch.device:
    """The torch device of the tabular solvers for ``EstimatorConfig.device`` "torch-cpu" or "cuda"."""
    if name == "torch-cpu":
        return torch.device("cpu")
    if name == "cuda":
        if not torch.cuda.is_available():
            raise ParameterError("device 'cuda' was requested but torch sees no CUDA device; use device 'cpu'")
        return torch.device("cuda")
    raise ParameterError(f"the torch path of the ED objective runs on device {' or '.join(TORCH_DEVICES)}, got {name!r}")


def device_name(device: torch.device) -> str:
    """What produced a timing: the GPU's name on cuda, else "cpu"."""
    return torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"


@contextmanager
def one_cpu_thread(device: torch.device) -> Iterator[None]:
    """On CPU tensors, torch single-threaded inside the block (restored after), as the numpy
    path keeps BLAS (:mod:`.blas`): the operands are vectors of S and 5 x 5 matmuls, and on a
    loaded machine a second intra-op thread costs far more than it gains.  Does nothing on a GPU."""
    if device.type != "cpu":
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class TorchLayout:
    """A :class:`~.planning.StateLayout`'s index arrays on ``device``, built once per layout.

    Attributes:
        succ_t: (O, S) successor positions; slices: the groups' position ranges.
        crow, col: the CSR structure of ``I - gamma P_w`` (:attr:`~.planning.StateLayout.csr_indices`);
        crow_t, col_t, entry_t: that of its transpose, whose data are the system
            matrix's at ``entry_t`` (:attr:`~.planning.StateLayout.csr_transpose`).
    """

    def __init__(self, layout: StateLayout, device: torch.device) -> None:
        self.layout = layout
        self.device = device
        self.n_states = layout.n_states
        self.slices = [slice(int(a), int(b)) for a, b in zip(layout.bounds[:-1], layout.bounds[1:])]
        self.succ_t = torch.as_tensor(np.asarray(layout.succ_t, dtype=np.int64), device=device)
        self.crow = torch.as_tensor(layout.csr_indptr, device=device)
        self.col = torch.as_tensor(layout.csr_indices, device=device)
        entry, col_t, crow_t = layout.csr_transpose
        self.crow_t = torch.as_tensor(crow_t, device=device)
        self.col_t = torch.as_tensor(col_t, device=device)
        self.entry_t = torch.as_tensor(np.asarray(entry, dtype=np.int64), device=device)

    def csr(self, data: torch.Tensor, *, transpose: bool = False) -> torch.Tensor:
        """The (S, S) sparse CSR tensor of the system structure (or its transpose) with row-major ``data``."""
        S = self.n_states
        crow, col = (self.crow_t, self.col_t) if transpose else (self.crow, self.col)
        values = data.index_select(0, self.entry_t) if transpose else data
        with warnings.catch_warnings():  # torch calls its CSR tensors beta, once per process
            warnings.simplefilter("ignore", UserWarning)
            return torch.sparse_csr_tensor(crow, col, values, size=(S, S), check_invariants=False)


class TorchBellmanKernel:
    """The soft Bellman operator of a :class:`~.planning.BellmanKernel` in torch on ``device``.

    Same layout and arrays as the numpy kernel (layout order, action-major Q); in
    :meth:`q_values` and :meth:`soft` V may carry leading batch axes (``V[..., i]``).
    """

    def __init__(self, kernel: BellmanKernel, device: str | torch.device = "cpu", *, layout: TorchLayout | None = None) -> None:
        self.device = torch.device(device)
        self.tl = layout if layout is not None and layout.layout is kernel.layout else TorchLayout(kernel.layout, self.device)
        self.gamma = kernel.gamma
        self.tables = torch.as_tensor(kernel.tables, dtype=DTYPE, device=self.device)  # p[g, a, o]
        self.gp = [self.gamma * t for t in self.tables]  # gamma p_g, (A, O)
        self.R = torch.as_tensor(kernel.R, dtype=DTYPE, device=self.device)
        self.n_actions = kernel.n_actions
        self.backups = 0

    def tensor(self, x: Any) -> torch.Tensor:
        """``x`` as a float64 tensor on this kernel's device."""
        return torch.as_tensor(x, dtype=DTYPE, device=self.device)

    def q_values(self, V: Any, R: Any = None) -> torch.Tensor:
        """``Q[..., a, i] = R[i] + gamma sum_o p[a, o] V[..., succ_t[o, i]]`` (eq. 2.8)."""
        self.backups += 1
        V = self.tensor(V)
        Vn = gather(V, self.tl.succ_t)  # (..., O, S)
        Q = torch.empty(V.shape[:-1] + (self.n_actions, V.shape[-1]), dtype=DTYPE, device=self.device)
        for gp, sl in zip(self.gp, self.tl.slices):
            Q[..., :, sl] = gp @ Vn[..., :, sl]
        return Q + (self.R if R is None else self.tensor(R))

    def soft(self, Q: Any, beta: float, backup: str) -> tuple[torch.Tensor, torch.Tensor]:
        """``(V[..., i], pi[..., a, i])`` of action-major Q under a backup (eq. 2.1, 2.3-2.5)."""
        Q = self.tensor(Q)
        m = Q.max(dim=-2).values
        Z = torch.exp(beta * (Q - m.unsqueeze(-2)))
        total = Z.sum(dim=-2)
        pi = Z / total.unsqueeze(-2)
        if backup == "boltzmann":
            return (pi * Q).sum(dim=-2), pi
        V = torch.log(total) * (1.0 / beta) + m
        if backup == "mellowmax":
            V = V - float(np.log(self.n_actions)) / beta
        return V, pi

    def weights(self, Q: torch.Tensor, V: torch.Tensor, pi: torch.Tensor, beta: float, backup: str) -> torch.Tensor:
        """``w[a, i] = dV(i) / dQ(a, i)`` (:func:`~.planning.value_jacobian`)."""
        return pi * (1.0 + beta * (Q - V)) if backup == "boltzmann" else pi

    def weighted_outcomes(self, w: torch.Tensor) -> torch.Tensor:
        """``c[o, i] = sum_a w[a, i] p[a, o]`` (the entries of P_w); (O, S)."""
        out = torch.empty((self.tables.shape[2], w.shape[1]), dtype=DTYPE, device=self.device)
        for t, sl in zip(self.tables, self.tl.slices):
            out[:, sl] = t.T @ w[:, sl]
        return out

    def system_data(self, w: torch.Tensor, *, diagonal: float = 1.0, scale: float | None = None) -> torch.Tensor:
        """The entries of ``I - gamma P_w`` row by row: 1, then ``-gamma c[o, i]`` for the five
        successors; (S * 6,), the CSR data of :class:`TorchLayout` (as :meth:`~.planning.BellmanKernel.system_data`).
        ``diagonal`` and ``scale`` replace the 1 and the ``-gamma``."""
        c = self.weighted_outcomes(w) * (-self.gamma if scale is None else scale)
        return torch.cat([torch.full((1, w.shape[1]), diagonal, dtype=DTYPE, device=self.device), c]).T.reshape(-1)


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x[..., idx]`` by ``index_select`` on the flattened index (faster on CPU tensors than advanced indexing)."""
    return x.index_select(-1, idx.reshape(-1)).view(x.shape[:-1] + idx.shape)


def _dense(A: torch.Tensor) -> torch.Tensor:
    """The dense (S, S) matrix of a sparse CSR tensor, entries of a repeated column added."""
    S = A.shape[0]
    crow, col = A.crow_indices().long(), A.col_indices().long()
    rows = torch.repeat_interleave(torch.arange(S, device=A.device), crow.diff())
    return torch.zeros((S, S), dtype=DTYPE, device=A.device).index_put_((rows, col), A.values(), accumulate=True)


def solve_linear_torch(
    A: torch.Tensor, b: torch.Tensor, *, x0: torch.Tensor | None, atol: float, max_iter: int | None = None
) -> tuple[torch.Tensor, int]:
    """Solve ``A x = b`` (A a sparse CSR tensor) by BiCGSTAB to ``||b - A x||_2 <= atol``.

    :func:`~.planning.solve_linear` in torch (van der Vorst 1992, unpreconditioned), with
    the same dense solve at most :data:`~.planning.DENSE_MAX_STATES` states and a sparse
    LU (scipy, on the CPU) where the iteration breaks down.  The scalars stay on the
    device; two host synchronisations per iteration (the residual tests).  Returns
    ``(x, Krylov iterations)``.
    """
    S = b.shape[0]
    if S <= DENSE_MAX_STATES:
        return torch.linalg.solve(_dense(A), b), 0
    max_iter = max_iter or (2 * S + 200)
    x = torch.zeros_like(b) if x0 is None else x0.clone()
    r = b - torch.mv(A, x)
    r_hat = r.clone()
    rho = alpha = omega = torch.ones((), dtype=DTYPE, device=b.device)
    v = torch.zeros_like(b)
    p = torch.zeros_like(b)
    atol2 = atol * atol
    it = 0
    ok = False
    while it < max_iter:
        rr = float(torch.dot(r, r))
        if rr <= atol2 or not np.isfinite(rr):
            ok = rr <= atol2
            break
        it += 1
        rho_new = torch.dot(r_hat, r)
        beta_k = (rho_new / rho) * (alpha / omega)
        p = r + beta_k * (p - omega * v)
        v = torch.mv(A, p)
        alpha = rho_new / torch.dot(r_hat, v)
        r = r - alpha * v  # r is now s
        x = x + alpha * p
        ss = float(torch.dot(r, r))
        if ss <= atol2 or not np.isfinite(ss):
            ok = ss <= atol2
            break
        t = torch.mv(A, r)
        omega = torch.dot(t, r) / torch.dot(t, t)
        x = x + omega * r
        r = r - omega * t
        rho = rho_new
    if not ok or not bool(torch.isfinite(x).all()):
        M = sp.csr_matrix((A.values().cpu().numpy(), A.col_indices().cpu().numpy(), A.crow_indices().cpu().numpy()), shape=(S, S))
        x = torch.as_tensor(spla.spsolve(M.tocsc(), b.cpu().numpy()), dtype=DTYPE, device=b.device)
    return x, it


@dataclass
class TorchSolution:
    """:func:`solve_kernel_torch`'s fixed point: tensors in layout order (Q, pi (A, S)), counts as :class:`~.planning.KernelSolution`."""

    Q: torch.Tensor
    V: torch.Tensor
    pi: torch.Tensor
    backups: int
    converged: bool
    residual: float
    newton_steps: int
    krylov_iterations: int

    def numpy(self) -> KernelSolution:
        """The same as a numpy :class:`~.planning.KernelSolution`."""
        Q, V, pi = (t.cpu().numpy() for t in (self.Q, self.V, self.pi))
        return KernelSolution(Q, V, pi, self.backups, self.converged, self.residual, self.newton_steps, self.krylov_iterations)


def solve_kernel_torch(
    tk: TorchBellmanKernel,
    *,
    beta: float,
    backup: str,
    tol: float,
    max_iter: int,
    V0: Any = None,
    solver: str = "auto",
    R: Any = None,
) -> TorchSolution:
    """Soft Bellman fixed point by Newton (soft policy iteration) or plain iteration, in torch.

    :func:`~.planning.solve_kernel` step for step (the same stopping bound
    ``gamma / (1 - gamma) max|T(V) - V| <= tol``, forcing terms, Boltzmann damping and
    step acceptance), the linearised soft Bellman equation
    ``(I - gamma P_w) dV = T(V) - V`` solved by :func:`solve_linear_torch`.
    """
    if solver not in SOLVERS:
        raise ParameterError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    gamma = tk.gamma
    bound = gamma / (1.0 - gamma)
    S = tk.tl.n_states
    R_t = None if R is None else tk.tensor(R)
    V = torch.zeros(S, dtype=DTYPE, device=tk.device) if V0 is None else tk.tensor(V0).clone()
    use_newton = solver != "fixed_point"
    damped = backup == "boltzmann"
    start = tk.backups
    newton_steps = krylov = 0
    newton_failed = False
    while True:
        Q = tk.q_values(V, R_t)
        TV, pi = tk.soft(Q, beta, backup)
        diff = TV - V
        residual = float(diff.abs().max())
        done = tk.backups - start
        converged = residual * bound <= resolvable_tolerance(tol, float(TV.abs().max()), gamma)
        if converged or done >= max_iter:
            return TorchSolution(Q, TV, pi, done, converged, residual, newton_steps, krylov)
        if not (use_newton and not newton_failed and (not damped or residual < NEWTON_SWITCH_BOLTZMANN)):
            V = V + 0.5 * diff if damped else TV
            continue
        A = tk.tl.csr(tk.system_data(tk.weights(Q, TV, pi, beta, backup)))
        atol = max(
            min(NEWTON_FORCING[0] * residual, NEWTON_FORCING[1] * residual * residual) * (1.0 - gamma), 1e-3 * tol * (1.0 - gamma) ** 2
        )
        dV, its = solve_linear_torch(A, diff, x0=diff, atol=atol * float(np.sqrt(S)))
        newton_steps += 1
        krylov += its
        V_new = V + dV
        if damped:  # accept only a step that reduces the residual (the same fixed point)
            T_try, _ = tk.soft(tk.q_values(V_new, R_t), beta, backup)
            if not bool(torch.isfinite(T_try).all()) or float((T_try - V_new).abs().max()) > 0.5 * residual:
                newton_failed = True
                V = V + 0.5 * diff
                continue
        V = V_new


def adjoint_torch(
    tk: TorchBellmanKernel,
    *,
    Q: torch.Tensor,
    V: torch.Tensor,
    pi: torch.Tensor,
    g_Q: torch.Tensor,
    beta: float,
    backup: str,
    nu0: torch.Tensor | None = None,
    rtol: float = 1e-11,
) -> KernelAdjoint:
    """Back-propagate ``g_Q[a, i] = dJ/dQ*`` through the fixed point: :func:`~.implicit.adjoint_in_layout` in torch.

    ``(I - gamma P_w)^T nu = c`` with ``c[j] = sum_{(o, i): succ[i, o] = j} sum_a p[a, o] g[a, i]``
    (to relative residual ``rtol``), ``lambda = g + gamma w nu``, then
    ``dJ/dp[k, a, o] = gamma sum_{i in k} lambda[a, i] V(succ[i, o])`` (eq. 2.13) and
    ``dJ/dR[i] = sum_a lambda[a, i]``.  Returns numpy arrays.
    """
    gamma = tk.gamma
    S = V.shape[0]
    w = tk.weights(Q, V, pi, beta, backup)
    # c[j] = sum_{(o, i): succ[i, o] = j} sum_a p[a, o] g[a, i]: the off-diagonal pattern's column sums
    ones = torch.ones(S, dtype=DTYPE, device=tk.device)
    c = torch.mv(tk.tl.csr(tk.system_data(g_Q, diagonal=0.0, scale=1.0), transpose=True), ones)
    c_norm = float(torch.linalg.vector_norm(c))
    if c_norm > 0:
        A_t = tk.tl.csr(tk.system_data(w), transpose=True)
        nu, iterations = solve_linear_torch(A_t, c, x0=nu0, atol=rtol * c_norm)
    else:
        nu, iterations = torch.zeros(S, dtype=DTYPE, device=tk.device), 0
    lam = g_Q + gamma * w * nu
    V_next = gather(V, tk.tl.succ_t)  # (O, S)
    grad_p = torch.stack([gamma * (lam[:, sl] @ V_next[:, sl].T) for sl in tk.tl.slices])
    return KernelAdjoint(grad_p.cpu().numpy(), lam.sum(dim=0).cpu().numpy(), lam.cpu().numpy(), nu.cpu().numpy(), iterations)


class TorchPlanner:
    """:func:`~.planning.solve_kernel` and :func:`~.implicit.adjoint_in_layout` on a torch device, numpy in and out.

    Owns the layout's index tensors on the device (built once) and the last solve's
    tensors, so an adjoint at the fixed point just solved uploads only ``g_Q``.  The
    signatures are the numpy functions'; a preconditioner (a numpy callable) is refused.
    """

    def __init__(self, layout: StateLayout, device: str) -> None:
        self.device = torch_device(device)
        self.layout = TorchLayout(layout, self.device)
        self.name = device_name(self.device)
        self._last: tuple[KernelSolution, TorchSolution, TorchBellmanKernel] | None = None

    def solve_kernel(self, kernel: BellmanKernel, *, precond: Any = None, **options: Any) -> KernelSolution:
        """:func:`solve_kernel_torch` on ``kernel``, as :func:`~.planning.solve_kernel` returns it."""
        if precond is not None:
            raise ParameterError("the torch path solves without a preconditioner; use the numpy solve_kernel")
        with one_cpu_thread(self.device):
            tk = TorchBellmanKernel(kernel, self.device, layout=self.layout)
            sol = solve_kernel_torch(tk, **options)
            out = sol.numpy()
        self._last = (out, sol, tk)
        return out

    def adjoint_in_layout(
        self,
        kernel: BellmanKernel,
        *,
        Q: np.ndarray,
        V: np.ndarray,
        pi: np.ndarray,
        g_Q: np.ndarray,
        beta: float,
        backup: str,
        nu0: np.ndarray | None = None,
        rtol: float = 1e-11,
        precond_t: Any = None,
    ) -> KernelAdjoint:
        """:func:`adjoint_torch`, as :func:`~.implicit.adjoint_in_layout` returns it."""
        if precond_t is not None:
            raise ParameterError("the torch path solves without a preconditioner; use the numpy adjoint_in_layout")
        last = self._last
        with one_cpu_thread(self.device):
            if last is not None and last[0].Q is Q and last[0].V is V and last[0].pi is pi:
                _, sol, tk = last
                Q_t, V_t, pi_t = sol.Q, sol.V, sol.pi
            else:
                tk = TorchBellmanKernel(kernel, self.device, layout=self.layout)
                Q_t, V_t, pi_t = tk.tensor(Q), tk.tensor(V), tk.tensor(pi)
            nu0_t = None if nu0 is None else tk.tensor(nu0)
            return adjoint_torch(tk, Q=Q_t, V=V_t, pi=pi_t, g_Q=tk.tensor(g_Q), beta=beta, backup=backup, nu0=nu0_t, rtol=rtol)
