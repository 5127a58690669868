"""Networks of the neural IRLD methods (thesis 3.2): T_theta(o|s,a), Q_phi(s,a), features.

Both networks are MLPs over *state features* (tile-type one-hot and the cell position
normalised to [-1, 1]) concatenated with the action one-hot; they are evaluated on
every (s, a) of the grid at once (rows ``s * 5 + a``).  Hidden layers use weight norm
(``torch.nn.utils.parametrizations.weight_norm``, thesis 3.2 / Salimans & Kingma).

Two transition architectures:

- ``"concat"`` (the thesis's plain MLP): logits[s, a, :] = MLP(features(s), onehot(a)).
  The tile type is only an input, so every output shares every weight (fault line 3).
- ``"tile_heads"``: logits[s, a, :] = theta_bar[tile(s), a, :] + h(s, a) @ W[tile(s)],
  a tile-type-level head ``theta_bar`` (K, 5, 5) plus a per-state residual from a shared
  trunk h through a *tile-gated* output layer W (K, H, 5), initialised to zero.  A tile
  type whose states receive no gradient keeps exactly its initial (prior) dynamics, and
  theta_bar is the natural place for a Laplace approximation.

Networks are stored as state dicts only (:func:`save_networks`, :func:`load_networks`
with ``torch.load(..., weights_only=True)``), never as pickled objects.
"""

from __future__ import annotations

import pickle
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn.utils.parametrizations import weight_norm

from ...config import DEVICES
from ...errors import ParameterError
from ...gridworld import N_ACTIONS, N_OUTCOMES, TileMap
from ...planning_torch import TORCH_DEVICES, torch_device

DTYPE = torch.float64
ARCHITECTURES = ("concat", "tile_heads")


def resolve_device(name: str) -> torch.device:
    """The torch device for ``EstimatorConfig.device`` ("cpu" or "torch-cpu": the CPU, or "cuda")."""
    if name == "cpu":
        return torch.device("cpu")
    if name in TORCH_DEVICES:
        return torch_device(name)
    raise ParameterError(f"device must be one of {', '.join(DEVICES)}, got {name!r}")


@contextmanager
def single_thread() -> Iterator[None]:
    """Run torch single-threaded inside the block (restored after).

    The networks are tiny (a few hundred rows); intra-op threads only add overhead and,
    on a loaded machine, oversubscribe the cores.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def state_features(tile_map: TileMap) -> np.ndarray:
    """``phi_s[s] = [onehot(tile(s)), row, col]`` with row, col scaled to [-1, 1]; (S, K + 2)."""
    H, W = tile_map.shape
    rows, cols = np.divmod(np.arange(H * W), W)
    onehot = np.eye(tile_map.n_tile_types)[tile_map.tile_of_state]
    r = 2.0 * rows / max(H - 1, 1) - 1.0
    c = 2.0 * cols / max(W - 1, 1) - 1.0
    return np.concatenate([onehot, r[:, None], c[:, None]], axis=1)


def state_action_features(tile_map: TileMap) -> np.ndarray:
    """Rows ``s * 5 + a``: ``[phi_s[s], onehot(a)]``; (S * 5, K + 2 + 5)."""
    phi = state_features(tile_map)
    S = phi.shape[0]
    rep = np.repeat(phi, N_ACTIONS, axis=0)
    act = np.tile(np.eye(N_ACTIONS), (S, 1))
    return np.concatenate([rep, act], axis=1)


def _mlp(n_in: int, hidden: int, layers: int, n_out: int | None, *, norm: bool) -> nn.Sequential:
    """Tanh MLP; weight-normed hidden layers (thesis 3.2); linear output if ``n_out``."""
    mods: list[nn.Module] = []
    width = n_in
    for _ in range(layers):
        lin = nn.Linear(width, hidden, dtype=DTYPE)
        mods += [weight_norm(lin) if norm else lin, nn.Tanh()]
        width = hidden
    if n_out is not None:
        out = nn.Linear(width, n_out, dtype=DTYPE)
        mods.append(weight_norm(out) if norm else out)
    return nn.Sequential(*mods)


class TransitionNet(nn.Module):
    """T_theta(o | s, a): outcome logits for every (s, a); see the module docstring.

    ``forward(x, tile)`` takes the (S*5, F) state-action features and the (S*5,) tile
    index of each row and returns logits (S*5, 5).
    """

    def __init__(
        self,
        n_features: int,
        n_tile_types: int,
        *,
        hidden: int = 32,
        layers: int = 2,
        architecture: str = "concat",
        weight_norm: bool = True,
    ) -> None:
        super().__init__()
        if architecture not in ARCHITECTURES:
            raise ParameterError(f"transition architecture must be one of {', '.join(ARCHITECTURES)}, got {architecture!r}")
        self.architecture = architecture
        if architecture == "concat":
            self.body = _mlp(n_features, hidden, layers, N_OUTCOMES, norm=weight_norm)
        else:
            self.body = _mlp(n_features, hidden, layers, None, norm=weight_norm)
            self.theta_bar = nn.Parameter(torch.zeros(n_tile_types, N_ACTIONS, N_OUTCOMES, dtype=DTYPE))
            self.W = nn.Parameter(torch.zeros(n_tile_types, hidden, N_OUTCOMES, dtype=DTYPE))

    def forward(self, x: torch.Tensor, tile: torch.Tensor) -> torch.Tensor:
        """Outcome logits (S*5, 5) of rows ``s * 5 + a``."""
        if self.architecture == "concat":
            out: torch.Tensor = self.body(x)
            return out
        h = self.body(x)  # (S*5, H)
        action = torch.arange(x.shape[0], device=x.device) % N_ACTIONS
        residual = torch.einsum("nh,nho->no", h, self.W[tile])
        return self.theta_bar[tile, action] + residual

    def residual_penalty(self) -> torch.Tensor:
        """``|W|^2`` of the tile-gated layer (per-state deviations from theta_bar); 0 for concat."""
        if self.architecture == "concat":
            return torch.zeros((), dtype=DTYPE)
        return (self.W**2).sum()


class QNet(nn.Module):
    """Q_phi(s, a) (thesis 3.1): an MLP over state-action features, one output per row.

    The output is scaled by ``q_scale`` (about max|R| / (1 - gamma)) so the weights
    stay O(1) whatever the reward scale.
    """

    def __init__(self, n_features: int, *, hidden: int = 64, layers: int = 2, q_scale: float = 1.0, weight_norm: bool = True) -> None:
        super().__init__()
        self.body = _mlp(n_features, hidden, layers, 1, norm=weight_norm)
        self.register_buffer("q_scale", torch.tensor(float(q_scale), dtype=DTYPE))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Q-values (S*5,) of rows ``s * 5 + a``."""
        out: torch.Tensor = self.body(x).squeeze(-1) * self.q_scale
        return out


def clone_state_dict(module: nn.Module) -> dict[str, torch.Tensor]:
    """A detached CPU copy of a module's state dict (safe to keep in an Estimate)."""
    return {k: v.detach().to("cpu").clone() for k, v in module.state_dict().items()}


def save_networks(path: str | Path, state_dicts: dict[str, dict[str, torch.Tensor]], meta: dict[str, Any]) -> None:
    """Write networks as plain state dicts plus JSON-like metadata (no pickled objects).

    ``meta`` may hold only str / int / float / bool / None and lists or dicts of them,
    so that :func:`load_networks` can read the file with ``weights_only=True``.
    """
    payload = {
        "format": "irld_ros.neural/1",
        "state_dicts": {n: {k: v.detach().cpu() for k, v in sd.items()} for n, sd in state_dicts.items()},
        "meta": meta,
    }
    torch.save(payload, str(path))


def load_networks(path: str | Path, *, device: str = "cpu") -> tuple[dict[str, dict[str, torch.Tensor]], dict[str, Any]]:
    """Read a file written by :func:`save_networks` with ``torch.load(weights_only=True)``.

    Raises:
        ParameterError: if the file is not an irld_ros network file.
    """
    try:
        payload = torch.load(str(path), map_location=device, weights_only=True)
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError) as exc:
        raise ParameterError(f"cannot load networks from {str(path)!r}: {str(exc).splitlines()[0]}") from None
    if not isinstance(payload, dict) or payload.get("format") != "irld_ros.neural/1":
        raise ParameterError(f"{str(path)!r} is not an irld_ros network file (format irld_ros.neural/1)")
    return payload["state_dicts"], payload["meta"]
