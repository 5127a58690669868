"""What real trackers give the estimator: input classes of the calibration study.

A simulated person's episodes (cells and intended actions, :func:`~irld_ros.core.demos.simulate_demos`)
are turned into what a tracker would deliver, then fitted by the one fit entry
(:func:`~irld_ros.core.fit.fit_dynamics`) exactly as ``irld-ros estimate`` and the node
fit them:

- ``exact``: every cell and every intended action (a joystick, an exoskeleton);
- ``pose-only``: the cells without the actions (a person tracker);
- ``noise-<sd>``: each pose at its cell's centre plus isotropic Gaussian noise of
  ``sd`` cell widths, actions known, the noise told to the fit (``pose_noise_std``, the
  observation model of :mod:`irld_ros.core.observation`);
- ``noise-<sd>-untold``: the same poses, the fit not told: the noise estimated from the
  data (``estimate_pose_noise``);
- ``pose-only-noise-<sd>``: noisy poses without actions, the noise told.

The noise draws come from their own generator (seeded by the seed and the input name), so
every class of a seed sees the same person and the same episodes.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from ..core.config import EstimatorConfig
from ..core.demos import UNOBSERVED_ACTION, Transitions, empty_transitions
from ..core.errors import ParameterError
from ..core.estimators import Estimate
from ..core.fit import fit_dynamics
from ..core.geometry import GridGeometry
from ..core.gridworld import TileMap
from ..core.observation import NoisyEpisode, nearest_transitions

INPUTS = ("exact", "pose-only", "noise-0.2", "noise-0.4", "noise-0.5", "noise-0.4-untold", "pose-only-noise-0.4")
"""The input classes (module docstring)."""


@dataclass(frozen=True)
class TrackerInput:
    """How a tracker reports an episode: with or without the intended actions, the pose
    noise (cell widths) and whether the fit is told it."""

    actions: bool = True
    noise: float = 0.0
    told: bool = True

    @staticmethod
    def parse(name: str) -> TrackerInput:
        """The input class ``name`` (one of :data:`INPUTS`, or the same pattern with another noise)."""
        rest, actions = name, True
        if rest.startswith("pose-only"):
            actions, rest = False, rest[len("pose-only") :].lstrip("-")
        if rest in ("", "exact"):
            return TrackerInput(actions=actions)
        told = not rest.endswith("-untold")
        rest = rest.removesuffix("-untold")
        if not rest.startswith("noise-"):
            raise ParameterError(f"tracker input must be one of {', '.join(INPUTS)}, got {name!r}")
        try:
            noise = float(rest[len("noise-") :])
        except ValueError:
            raise ParameterError(f"tracker input must be one of {', '.join(INPUTS)}, got {name!r}") from None
        if not 0.0 < noise <= 2.0:
            raise ParameterError(f"tracker noise must be in (0, 2] cell widths, got {noise!r}")
        if not told and not actions:
            raise ParameterError("a pose-only input with noise the fit is not told is not a class of the study")
        return TrackerInput(actions=actions, noise=noise, told=told)


def episode_cells(data: Transitions) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each episode's cells ``s_0 .. s_L`` and actions ``a_0 .. a_{L-1}`` from consecutive transitions."""
    out = []
    for e in np.unique(data.episode):
        i = np.flatnonzero(data.episode == e)
        if np.any(data.s_next[i[:-1]] != data.s[i[1:]]):
            raise ParameterError(f"episode {int(e)}: its transitions are not consecutive")
        out.append((np.append(data.s[i], data.s_next[i[-1]]), data.a[i]))
    return out


def noisy_episodes(tile_map: TileMap, data: Transitions, *, noise: float, actions: bool, rng: np.random.Generator) -> list[NoisyEpisode]:
    """Each episode's poses: the cell centres (1 m cells) plus ``N(0, noise^2)`` per axis."""
    W = tile_map.shape[1]
    geometry = grid_geometry(tile_map)
    episodes = []
    for cells, acts in episode_cells(data):
        r, c = np.divmod(cells, W)
        centres = np.array([geometry.cell_center(int(i), int(j)) for i, j in zip(r, c)], dtype=np.float64)
        points = centres + rng.normal(0.0, noise, centres.shape) if noise > 0 else centres
        episodes.append(NoisyEpisode(points, acts if actions else np.full(acts.shape, UNOBSERVED_ACTION)))
    return episodes


def grid_geometry(tile_map: TileMap) -> GridGeometry:
    """The study's geometry: 1 m cells, origin at the grid's corner."""
    H, W = tile_map.shape
    return GridGeometry(height=H, width=W, resolution=1.0)


def noise_stream(seed: int, name: str) -> np.random.Generator:
    """The generator of one (seed, input class)'s pose noise (module docstring)."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def fit_input(tile_map: TileMap, config: EstimatorConfig, data: Transitions, name: str, seed: int) -> Estimate:
    """The estimate the package publishes for ``data`` delivered as input class ``name``."""
    spec = TrackerInput.parse(name)
    if spec.noise == 0.0:
        shown = (
            data if spec.actions else Transitions(data.s, np.full(data.a.shape, UNOBSERVED_ACTION), data.s_next, data.episode, data.weight)
        )
        return fit_dynamics(tile_map, config, shown)[1]
    episodes = noisy_episodes(tile_map, data, noise=spec.noise, actions=spec.actions, rng=noise_stream(seed, name))
    geometry = grid_geometry(tile_map)
    return fit_dynamics(
        tile_map,
        config,
        nearest_transitions(episodes, tile_map, geometry) if not spec.told else empty_transitions(),
        pose_episodes=episodes,
        geometry=geometry,
        pose_noise_std=spec.noise if spec.told else 0.0,
        estimate_pose_noise=not spec.told,
    )[1]
