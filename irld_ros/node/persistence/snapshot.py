"""The estimate snapshot and the saved map (see :mod:`irld_ros.node.persistence`)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ...core.estimators import Estimate
from ...core.gridworld import TileMap
from ...core.maps.grid_yaml import map_to_dict
from .files import MAP_NAME, SNAPSHOT_NAME, _read_regular, _unlink, atomic_write


def map_fingerprint(tile_map: TileMap, *, with_rewards: bool = False) -> bytes:
    """SHA-256 of the map's tile types (names and per-cell indices), wrap and, where the map
    has them, its cell kinds and closed moves: what the transitions refer to, not the goals
    (each episode's goal is its task, :mod:`irld_ros.node.tasks`), hashed from the arrays'
    bytes, linear in the cells.  ``with_rewards``: the rewards too, the fingerprint of logs
    of the ``IRLDLOG1`` format."""
    head = {"tile_names": list(tile_map.tile_names), "shape": list(tile_map.shape), "wrap": tile_map.wrap}
    digest = hashlib.sha256(json.dumps(head, sort_keys=True).encode())
    digest.update(np.ascontiguousarray(tile_map.tiles, dtype="<i8").tobytes())
    if with_rewards:
        digest.update(np.ascontiguousarray(tile_map.rewards, dtype="<f8").tobytes())
    if tile_map.kind is not None:
        digest.update(b"kind" + np.ascontiguousarray(tile_map.kind, dtype="<i1").tobytes())
    if tile_map.closed is not None:
        digest.update(b"closed" + np.packbits(tile_map.closed).tobytes())
    return digest.digest()


SNAPSHOT_VERSION = 1


def _array(x: np.ndarray) -> list[Any]:
    return np.asarray(x, dtype=np.float64).tolist()


def estimate_to_snapshot(
    estimate: Estimate, *, last_seq: int, stamp_ns: int, n_transitions: int, fingerprint: bytes, config: dict[str, Any]
) -> dict[str, Any]:
    """JSON-ready snapshot of an estimate (floats round-trip exactly through JSON)."""
    return {
        "version": SNAPSHOT_VERSION,
        "map_sha256": fingerprint.hex(),
        "last_seq": int(last_seq),
        "stamp_ns": int(stamp_ns),
        "n_transitions": int(n_transitions),
        "config": config,
        "method": estimate.method,
        "tile_names": list(estimate.tile_names),
        "theta": _array(estimate.theta),
        "probs": _array(estimate.probs),
        "prob_std": _array(estimate.prob_std),
        "information_share": _array(estimate.information_share),
        "identifiable": [bool(v) for v in estimate.identifiable],
        "action_information_share": _array(estimate.action_information_share),
        "action_identifiable": np.asarray(estimate.action_identifiable, dtype=bool).tolist(),
        "beta": float(estimate.beta),
        "beta_std": float(estimate.beta_std),
        "reward": _array(estimate.reward),
        "Q": _array(estimate.Q),
        "V": _array(estimate.V),
        "pi": _array(estimate.pi),
        "log_likelihood": {k: float(v) for k, v in estimate.log_likelihood.items()},
        "iterations": int(estimate.iterations),
        "converged": bool(estimate.converged),
        "wall_time_s": float(estimate.wall_time_s),
        "message": estimate.message,
    }


def estimate_from_snapshot(d: dict[str, Any]) -> Estimate:
    """The :class:`Estimate` stored in a snapshot (for republishing and warm starts)."""
    return Estimate(
        method=str(d["method"]),
        tile_names=tuple(d["tile_names"]),
        theta=np.array(d["theta"], dtype=np.float64),
        probs=np.array(d["probs"], dtype=np.float64),
        prob_std=np.array(d["prob_std"], dtype=np.float64),
        information_share=np.array(d["information_share"], dtype=np.float64),
        identifiable=np.array(d["identifiable"], dtype=bool),
        reward=np.array(d["reward"], dtype=np.float64),
        Q=np.array(d["Q"], dtype=np.float64),
        V=np.array(d["V"], dtype=np.float64),
        pi=np.array(d["pi"], dtype=np.float64),
        log_likelihood={k: float(v) for k, v in d["log_likelihood"].items()},
        iterations=int(d["iterations"]),
        converged=bool(d["converged"]),
        wall_time_s=float(d["wall_time_s"]),
        message=str(d.get("message", "")),
        action_information_share=np.array(d["action_information_share"], dtype=np.float64) if "action_information_share" in d else None,
        action_identifiable=np.array(d["action_identifiable"], dtype=bool) if "action_identifiable" in d else None,
        beta=float(d.get("beta", float("nan"))),
        beta_std=float(d.get("beta_std", float("nan"))),
    )


def write_snapshot(directory: str | Path, snapshot: dict[str, Any]) -> Path:
    """Atomically write ``estimate.json``; returns its path (``OSError`` if it cannot)."""
    path = Path(directory) / SNAPSHOT_NAME
    atomic_write(path, json.dumps(snapshot).encode())
    return path


def write_map(directory: str | Path, tile_map: TileMap) -> Path:
    """Atomically write ``map.yaml`` (the core's map format); returns its path."""
    path = Path(directory) / MAP_NAME
    atomic_write(path, yaml.safe_dump(map_to_dict(tile_map), sort_keys=False).encode())
    return path


def read_snapshot(directory: str | Path, fingerprint: bytes) -> dict[str, Any] | None:
    """The snapshot of this map, or None if there is none (or it is for another map, or is
    not a regular file)."""
    try:
        d = json.loads(_read_regular(Path(directory) / SNAPSHOT_NAME))
    except (OSError, ValueError):
        return None
    if not isinstance(d, dict) or d.get("version") != SNAPSHOT_VERSION or d.get("map_sha256") != fingerprint.hex():
        return None
    return d


def remove_snapshot(directory: str | Path) -> None:
    """Delete ``estimate.json`` if present (reset)."""
    _unlink(Path(directory) / SNAPSHOT_NAME)
