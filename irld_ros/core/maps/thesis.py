"""The thesis's maps (Chapter 2), built in: the designed map (Fig. 2.1), the unreachable map
and random clustered land / pit maps (the "clustering factor"), with land's slip factor
:data:`LAND_SLIP`.  :mod:`irld_ros.core.scenarios` names them ``designed``, ``unreachable``
and ``random``."""

from __future__ import annotations

from collections import deque

import numpy as np

from ..errors import MapError
from ..gridworld import TileMap, successors
from .grid_yaml import parse_map

LAND_SLIP = 0.2
"""The thesis's slip factor of land: the intended move happens with 1 - slip (Chapter 2)."""


def land_and_pits(name: str, rows: list[str], rewards: np.ndarray, starts: list[list[int]], *, wrap: bool, slip: float) -> TileMap:
    """A thesis map of land ('L', slipping with ``slip``) and pits ('P', stuck), in the YAML grid format's terms."""
    legend = {"L": "land", "P": "pit"}
    dynamics = {"land": {"slip": slip}, "pit": "stuck"}
    data = {
        "name": name,
        "tiles": rows,
        "legend": legend,
        "rewards": rewards.tolist(),
        "starts": starts,
        "wrap": wrap,
        "dynamics": dynamics,
    }
    return parse_map(data, source=name)


def designed_map(*, slip: float = LAND_SLIP) -> TileMap:
    """The thesis's designed map (Fig. 2.1): a high-reward centre ringed by pits.

    7 x 7 with wrap-around.  The centre (3, 3) has reward 10 per step but is enclosed by
    a ring of pits; the four corners, which wrap around into one 2 x 2 block, have
    reward 2.  Starts are the land cells that no single slip can carry into a pit, so a
    person who knows pits are traps heads for the corners.
    """
    rows = ["LLLLLLL", "LLLLLLL", "LLPPPLL", "LLPLPLL", "LLPPPLL", "LLLLLLL", "LLLLLLL"]
    rewards = np.zeros((7, 7))
    rewards[3, 3] = 10.0
    for r, c in [(0, 0), (0, 6), (6, 0), (6, 6)]:
        rewards[r, c] = 2.0
    starts = [
        [r, c]
        for r in range(7)
        for c in range(7)
        if rows[r][c] == "L" and (r, c) != (3, 3) and rewards[r, c] == 0 and not (1 <= r <= 5 and 1 <= c <= 5)
    ]
    return land_and_pits("designed", rows, rewards, starts, wrap=True, slip=slip)


def unreachable_map(*, slip: float = LAND_SLIP) -> TileMap:
    """A map whose unobserved tile type cannot influence behaviour.

    5 x 16 with walls.  Starts and the goal (reward 10) are in the first five columns;
    the pits fill the last three columns, at least ten moves from any start or goal, so
    with gamma = 0.9 and a far-away, unrewarded pit region nothing the person does depends
    on what pits do.  An estimator must leave the pit dynamics at the prior.
    """
    rows = ["LLLLLLLLLLLLLPPP"] * 5
    rewards = np.zeros((5, 16))
    rewards[2, 1] = 10.0
    starts = [[r, c] for r in range(5) for c in range(5) if (r, c) != (2, 1)]
    return land_and_pits("unreachable", rows, rewards, starts, wrap=False, slip=slip)


def clustered_tiles(
    rng: np.random.Generator,
    shape: tuple[int, int],
    *,
    pit_fraction: float,
    clustering: float,
) -> np.ndarray:
    """Random land (0) / pit (1) tiles where like tiles cluster.

    The thesis's "clustering factor" c in [0, 1]: a white-noise field is mixed with its
    (wrap-around) neighbourhood average, ``field = (1 - c) * noise + c * smooth(noise)``,
    and the ``pit_fraction`` of cells with the highest field values become pits.  c = 0
    gives independent tiles; larger c gives blobs.  The number of pits is exactly
    ``round(pit_fraction * H * W)`` whatever the clustering.
    """
    noise = rng.standard_normal(shape)
    smooth = noise.copy()
    for _ in range(3):
        smooth = (smooth + sum(np.roll(smooth, shift, axis) for shift, axis in [(1, 0), (-1, 0), (1, 1), (-1, 1)])) / 5.0
    field = (1.0 - clustering) * noise / noise.std() + clustering * smooth / max(float(smooth.std()), 1e-12)
    n_pits = int(round(pit_fraction * field.size))
    tiles = np.zeros(field.size, dtype=np.int64)
    if n_pits:
        tiles[np.argsort(field, axis=None)[-n_pits:]] = 1
    return tiles.reshape(shape)


def land_components(tile_map: TileMap, land: int = 0) -> np.ndarray:
    """Connected-component label of each land state (4-neighbourhood); -1 elsewhere."""
    succ = successors(tile_map)
    tile = tile_map.tile_of_state
    label = np.full(tile_map.n_states, -1, dtype=np.int64)
    current = 0
    for s0 in range(tile_map.n_states):
        if tile[s0] != land or label[s0] >= 0:
            continue
        label[s0] = current
        queue = deque([s0])
        while queue:
            s = queue.popleft()
            for s2 in succ[s]:
                if tile[s2] == land and label[s2] < 0:
                    label[s2] = current
                    queue.append(int(s2))
        current += 1
    return label


def random_tile_map(
    rng: np.random.Generator,
    *,
    shape: tuple[int, int] = (8, 8),
    pit_fraction: float = 0.25,
    clustering: float = 0.8,
    n_goals: int = 2,
    goal_reward: float = 10.0,
    n_starts: int = 8,
    slip: float = LAND_SLIP,
    wrap: bool = True,
) -> TileMap:
    """One random clustered map: land/pit tiles, goals and starts on connected land.

    Goals and starts are drawn from the largest land component, so every start can
    reach a goal without entering a pit.  Whether a simulated person would still slip
    into pits is checked by the caller (see :func:`irld_ros.core.scenarios.random_map`).
    """
    if not 0.0 <= pit_fraction < 1.0:
        raise MapError(f"pit_fraction must be in [0, 1), got {pit_fraction!r}")
    if not 0.0 <= clustering <= 1.0:
        raise MapError(f"clustering factor must be in [0, 1], got {clustering!r}")
    tiles = clustered_tiles(rng, shape, pit_fraction=pit_fraction, clustering=clustering)
    base = TileMap(tiles=tiles, tile_names=("land", "pit"), rewards=np.zeros(shape), starts=np.zeros((1, 2), dtype=np.int64), wrap=wrap)
    label = land_components(base)
    counts = np.bincount(label[label >= 0]) if np.any(label >= 0) else np.array([0])
    main = int(np.argmax(counts))
    cells = np.flatnonzero(label == main)
    if cells.size < n_goals + n_starts:
        raise MapError(f"the largest land region has {cells.size} cells; {n_goals + n_starts} are needed")
    chosen = rng.choice(cells, size=n_goals + n_starts, replace=False)
    rewards = np.zeros(shape)
    for s in chosen[:n_goals]:
        rewards[divmod(int(s), shape[1])] = goal_reward
    starts = np.stack(np.divmod(chosen[n_goals:].astype(np.int64), shape[1]), axis=1)
    return TileMap(
        tiles=tiles,
        tile_names=("land", "pit"),
        rewards=rewards,
        starts=starts,
        wrap=wrap,
        dynamics_spec={"land": {"slip": slip}, "pit": "stuck"},
        name="random",
        legend={"land": "L", "pit": "P"},
    )
