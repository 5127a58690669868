"""Outcome-logit dynamics T_theta, the thesis's true dynamics, and the Dirichlet prior.

The estimated dynamics are ``theta[k, a, o]``: for tile type k and action a, the logits
of a categorical over the five relative outcomes o (same order as actions).  So

    T_theta(s' | s, a) = sum_{o : succ[s, o] = s'} softmax(theta[tile(s), a])[o],

which has at most five successors per (s, a) and is never stored densely.

True dynamics (thesis, Chapter 2): on land the intended move happens with probability
1 - slip and each perpendicular move with slip / 2; "stay" never slips; in a pit every
action stays.  Any tile type may instead give a full 5 x 5 action x outcome table.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import MapError, ParameterError
from .gridworld import N_ACTIONS, N_OUTCOMES, STAY, TileMap
from .maps.thesis import LAND_SLIP

LOG_FLOOR = 1e-12


def softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Numerically stable softmax along ``axis``."""
    z = x - x.max(axis=axis, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=axis, keepdims=True)


def outcome_probs(theta: np.ndarray) -> np.ndarray:
    """``p[k, a, o] = softmax_o theta[k, a, o]``; shape (K, 5, 5)."""
    return softmax(theta, axis=-1)


def logits_from_probs(probs: np.ndarray) -> np.ndarray:
    """Logits whose softmax is ``probs`` (zero probabilities floored at 1e-12)."""
    logits = np.log(np.maximum(probs, LOG_FLOOR))
    return logits - logits.mean(axis=-1, keepdims=True)


def check_slip(slip: float) -> float:
    """Validate a slip factor (probability in [0, 1])."""
    if isinstance(slip, bool) or not isinstance(slip, (int, float)) or not 0.0 <= float(slip) <= 1.0:
        raise ParameterError(f"slip must be a probability in [0, 1], got {slip!r}")
    return float(slip)


def slip_table(slip: float) -> np.ndarray:
    """Action x outcome table of land with a slip factor (thesis, Chapter 2).

    Returns:
        ``table[a, o]``; intended move 1 - slip, each perpendicular move slip / 2,
        stay never slips.
    """
    slip = check_slip(slip)
    table = np.zeros((N_ACTIONS, N_OUTCOMES))
    for a in range(4):
        table[a, a] = 1.0 - slip
        table[a, (a + 1) % 4] += slip / 2
        table[a, (a + 3) % 4] += slip / 2
    table[STAY, STAY] = 1.0
    return table


def stuck_table() -> np.ndarray:
    """Action x outcome table of a pit: every action stays."""
    table = np.zeros((N_ACTIONS, N_OUTCOMES))
    table[:, STAY] = 1.0
    return table


def table_from_spec(spec: Any, tile_name: str) -> np.ndarray:
    """Action x outcome table from one entry of a map's ``dynamics`` section."""
    if spec == "stuck":
        return stuck_table()
    if isinstance(spec, dict) and set(spec) == {"slip"}:
        try:
            return slip_table(spec["slip"])
        except ParameterError as exc:
            raise MapError(f"dynamics of {tile_name!r}: {exc}") from None
    if isinstance(spec, dict) and set(spec) == {"table"}:
        try:
            table = np.array(spec["table"], dtype=np.float64)
        except (TypeError, ValueError):
            raise MapError(f"dynamics of {tile_name!r}: 'table' must be 5 x 5 numbers, got {spec['table']!r}") from None
        if table.shape != (N_ACTIONS, N_OUTCOMES):
            raise MapError(f"dynamics of {tile_name!r}: 'table' must be 5 actions x 5 outcomes, got shape {list(table.shape)}")
        if np.any(~np.isfinite(table)) or np.any(table < 0):
            raise MapError(f"dynamics of {tile_name!r}: 'table' has negative or non-finite probabilities")
        sums = table.sum(axis=1)
        if np.any(np.abs(sums - 1.0) > 1e-6):
            raise MapError(f"dynamics of {tile_name!r}: each table row must sum to 1, got row sums {np.round(sums, 6).tolist()}")
        return table
    raise MapError(f"dynamics of {tile_name!r} must be 'stuck', {{slip: x}} or {{table: 5x5}}, got {spec!r}")


SlipSetting = float | Mapping[str, float]
"""A slip override of the true dynamics: one slip for every slip-type tile, or a slip per named tile type."""


def parse_slip(text: str) -> SlipSetting:
    """``"0.3"`` (every slip-type tile) or ``"land=0.3,mud=0.5"`` (exactly those tile types).

    Raises:
        ParameterError: naming the bad item.
    """
    text = str(text).strip()
    if "=" not in text:
        try:
            return check_slip(float(text))
        except ValueError:
            raise ParameterError(
                f"slip must be a probability in [0, 1] or tile=slip pairs such as land=0.2,mud=0.5, got {text!r}"
            ) from None
    slips: dict[str, float] = {}
    for item in text.split(","):
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ParameterError(f"slip item {item.strip()!r} must be tile=slip, e.g. land=0.2")
        try:
            slips[name] = check_slip(float(value))
        except ValueError:
            raise ParameterError(f"slip of {name!r} must be a probability in [0, 1], got {value.strip()!r}") from None
    return slips


def true_dynamics(tile_map: TileMap, *, slip: SlipSetting | None = None) -> np.ndarray:
    """The true outcome probabilities ``p[k, a, o]`` of a map; shape (K, 5, 5).

    Uses the map's ``dynamics`` section.  A number ``slip`` overrides the slip of every
    slip-type tile (and of tile types missing from the section, but "pit"); a mapping
    ``{tile type: slip}`` sets exactly the tile types it names, whatever the section says
    (a name not in the map is a MapError).  Tile types missing from the section default
    to land with :data:`~.maps.thesis.LAND_SLIP` for "land" and stuck for "pit".
    """
    spec = dict(tile_map.dynamics_spec or {})
    if isinstance(slip, Mapping):
        unknown = [n for n in slip if n not in tile_map.tile_names]
        if unknown:
            raise MapError(f"slip names tile types {unknown} that are not in the map {list(tile_map.tile_names)}")
    tables = []
    for name in tile_map.tile_names:
        entry = spec.get(name)
        if isinstance(slip, Mapping):
            if name in slip:
                entry = {"slip": slip[name]}
        elif slip is not None and (entry is None or (isinstance(entry, dict) and "slip" in entry)) and name != "pit":
            entry = {"slip": slip}
        if entry is None:
            if name == "land":
                entry = {"slip": LAND_SLIP}
            elif name == "pit":
                entry = "stuck"
            else:
                raise MapError(f"true dynamics of tile type {name!r} are unknown; add it to the map's 'dynamics' section")
        tables.append(table_from_spec(entry, name))
    return np.stack(tables)


@dataclass(frozen=True)
class DirichletPrior:
    """Dirichlet prior on each outcome distribution, as pseudo-counts toward a mean.

    ``log p(theta) = sum_{k,a,o} strength * mean[k,a,o] * log p_theta[k,a,o]`` (up to a
    constant): a Dirichlet(1 + strength * mean) density on the probabilities.  Its
    gradient with respect to the logits is ``strength * (mean - p)``.

    Attributes:
        mean: prior mean outcome probabilities, (K, 5, 5), rows summing to 1.
        strength: pseudo-counts per (tile type, action); >= 0.
    """

    mean: np.ndarray
    strength: float

    def log_prob(self, probs: np.ndarray) -> float:
        """Log prior density (up to a constant) of outcome probabilities ``probs``."""
        return float(self.strength * np.sum(self.mean * np.log(np.maximum(probs, LOG_FLOOR))))

    def grad_logits(self, probs: np.ndarray) -> np.ndarray:
        """Gradient of :meth:`log_prob` with respect to the logits theta."""
        return self.strength * (self.mean - probs)


PRIOR_KINDS = ("nominal", "uniform")
"""Prior means of :func:`make_prior` (``EstimatorConfig.prior_kind``)."""


def make_prior(n_tile_types: int, *, kind: str, strength: float, slip: float) -> DirichletPrior:
    """A prior shared by every tile type (the settings' defaults are EstimatorConfig's).

    Args:
        kind: one of :data:`PRIOR_KINDS`: "nominal" = a person who moves as intended
            with ``slip`` (mixed with 10 % uniform so no outcome is impossible a
            priori); "uniform" = know nothing.
        strength: pseudo-counts per (tile type, action).
        slip: slip factor of the nominal mean (:func:`slip_table`).
    """
    if isinstance(strength, bool) or not isinstance(strength, (int, float)) or not np.isfinite(strength) or strength < 0:
        raise ParameterError(f"prior strength must be a non-negative number of pseudo-counts, got {strength!r}")
    if kind == "nominal":
        mean = 0.9 * slip_table(slip) + 0.1 / N_OUTCOMES
    elif kind == "uniform":
        mean = np.full((N_ACTIONS, N_OUTCOMES), 1.0 / N_OUTCOMES)
    else:
        raise ParameterError(f"prior kind must be one of {', '.join(PRIOR_KINDS)}, got {kind!r}")
    return DirichletPrior(mean=np.broadcast_to(mean, (n_tile_types, N_ACTIONS, N_OUTCOMES)).copy(), strength=float(strength))


def state_outcome_probs(probs: np.ndarray, tile_of_state: np.ndarray) -> np.ndarray:
    """Per-state outcome probabilities ``P[s, a, o] = p[tile(s), a, o]``; (S, 5, 5)."""
    return probs[tile_of_state]
