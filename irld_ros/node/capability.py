"""The capability map: what the estimate says a person can do, per cell (no rclpy).

Definition (also in ``docs/node.md``).  For a cell of tile type k::

    p_k = (1/4) * sum over a in {up, right, down, left} of probs[k, a, a]
    capability[cell] = clip(round(100 * (1 - p_k)), 0, 100)

i.e. 0 = every intended move happens, 100 = no intended move ever happens (the person
cannot move).  ``probs[k, a, a]`` is the estimated probability that intended move a has
outcome a.  A cell is -1 ("unknown", the OccupancyGrid convention) when there is no
estimate yet or any of the four moves that its value summarises is not identified:
``Estimate.action_identifiable[k, a]`` False for some a in {up, right, down, left}, i.e.
the data so far give less than ``identifiable_share`` of the posterior information about
that (tile type, action) or the Laplace std of its intended-outcome probability exceeds
``identifiable_std`` (:func:`~irld_ros.core.estimators.uncertainty.identifiability`;
it requires ``uncertainty: laplace``; with ``none`` every cell is -1).  That is the
tile-type flag ``Estimate.identifiable[k]``: a value is published only when every move
it averages is identified, so a tile type whose "left" the person never pressed stays
unknown however well its other moves are known.

The uncertainty of the value (:func:`tile_capability_std`, for a planner; 0-100 like
the value) is the Laplace standard deviation of ``100 * (1 - p_k)``, the four moves'
probabilities taken as independent::

    capability_std[k] = clip(round(100 * sqrt(sum_a prob_std[k, a, a]^2) / 4), 0, 100)

and -1 where the value is -1.
"""

from __future__ import annotations

import numpy as np

from ..core.estimators import Estimate
from ..core.gridworld import OUTSIDE, WALL, TileMap
from ..interfaces import CANNOT_MOVE, UNKNOWN


def intended_move_probability(probs: np.ndarray) -> np.ndarray:
    """``p[k]`` = mean over the four moves of P(outcome = intended move); (K,)."""
    moves = np.arange(4)
    return probs[:, moves, moves].mean(axis=1)


MOVES = np.arange(4)
"""The four moves (up, right, down, left) that a capability value summarises."""


def moves_identified(estimate: Estimate) -> np.ndarray:
    """``known[k]``: every move of tile type k is identified (module docstring); (K,) bool."""
    return np.asarray(estimate.action_identifiable, dtype=bool)[:, MOVES].all(axis=1)


def tile_capability(estimate: Estimate | None, n_tile_types: int) -> np.ndarray:
    """Capability value per tile type (int, -1..100); (K,)."""
    if estimate is None:
        return np.full(n_tile_types, UNKNOWN, dtype=np.int64)
    value = np.clip(np.rint(100.0 * (1.0 - intended_move_probability(estimate.probs))), 0, 100).astype(np.int64)
    return np.where(moves_identified(estimate), value, UNKNOWN)


def tile_capability_std(estimate: Estimate | None, n_tile_types: int) -> np.ndarray:
    """Standard deviation of the capability value per tile type (int, -1..100); (K,)."""
    if estimate is None:
        return np.full(n_tile_types, UNKNOWN, dtype=np.int64)
    diag = np.asarray(estimate.prob_std, dtype=np.float64)[:, MOVES, MOVES]
    std = 100.0 * np.sqrt(np.sum(diag**2, axis=1)) / len(MOVES)
    known = moves_identified(estimate) & np.isfinite(std)
    return np.where(known, np.clip(np.rint(np.nan_to_num(std)), 0, 100).astype(np.int64), UNKNOWN)


def _with_cell_kinds(grid: np.ndarray, tile_map: TileMap, wall: int) -> np.ndarray:
    """Walls get ``wall``, cells outside the map -1; the world's cells keep their values."""
    if tile_map.kind is None:
        return grid
    return np.where(tile_map.kind == WALL, wall, np.where(tile_map.kind == OUTSIDE, UNKNOWN, grid))


def capability_grid(tile_map: TileMap, estimate: Estimate | None) -> np.ndarray:
    """``grid[r, c]`` capability of TileMap cell (r, c), rows top first; int (H, W).

    A wall of a building map is 100 (occupied, as nav2 marks walls) whatever the estimate
    says, and a cell outside the map is -1."""
    return _with_cell_kinds(tile_capability(estimate, tile_map.n_tile_types)[tile_map.tiles], tile_map, CANNOT_MOVE)


def capability_std_grid(tile_map: TileMap, estimate: Estimate | None) -> np.ndarray:
    """``grid[r, c]`` capability standard deviation of cell (r, c), rows top first; int (H, W);
    0 on a wall (known), -1 outside the map."""
    return _with_cell_kinds(tile_capability_std(estimate, tile_map.n_tile_types)[tile_map.tiles], tile_map, 0)


def format_grid(grid: np.ndarray) -> str:
    """The grid as text, rows top first; '  ?' where unknown."""
    return "\n".join(" ".join("  ?" if v < 0 else f"{int(v):3d}" for v in row) for row in grid)


def plot_grid(grid: np.ndarray, path: str, *, title: str = "capability map") -> None:
    """Save the grid as a PNG heat map (0 white .. 100 dark red, unknown grey)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    masked = np.ma.masked_less(grid.astype(float), 0)
    cmap = matplotlib.colormaps["Reds"].copy()
    cmap.set_bad("0.75")
    fig, ax = plt.subplots(figsize=(4.5, 4))
    im = ax.imshow(masked, cmap=cmap, vmin=0, vmax=100)
    for (r, c), v in np.ndenumerate(grid):
        ax.text(c, r, "?" if v < 0 else str(int(v)), ha="center", va="center", fontsize=7, color="black" if v < 60 else "white")
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.colorbar(im, ax=ax, label="0 = reliable moves ... 100 = cannot move")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
