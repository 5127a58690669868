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
from ...core.json_file import float_or_nan, json_ready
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


SNAPSHOT_VERSION = 2
"""Version 2 carries a ``sha256`` of its content; a version-1 snapshot is not read (the estimate is refitted from the log)."""


def _array(x: np.ndarray) -> list[Any]:
    return np.asarray(x, dtype=np.float64).tolist()


def estimate_to_snapshot(
    estimate: Estimate,
    *,
    last_seq: int,
    stamp_ns: int,
    n_transitions: int,
    fingerprint: bytes,
    config: dict[str, Any],
    n_episodes: int = 0,
) -> dict[str, Any]:
    """JSON-ready snapshot of an estimate (floats round-trip exactly through JSON; a float
    that is not finite is written as null by :func:`write_snapshot`); ``n_episodes``: the
    episodes its transitions came from."""
    return {
        "version": SNAPSHOT_VERSION,
        "map_sha256": fingerprint.hex(),
        "last_seq": int(last_seq),
        "stamp_ns": int(stamp_ns),
        "n_transitions": int(n_transitions),
        "n_episodes": int(n_episodes),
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
        "gamma": float(estimate.gamma),
        "gamma_std": float(estimate.gamma_std),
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
        log_likelihood={k: float_or_nan(v) for k, v in d["log_likelihood"].items()},
        iterations=int(d["iterations"]),
        converged=bool(d["converged"]),
        wall_time_s=float(d["wall_time_s"]),
        message=str(d.get("message", "")),
        action_information_share=np.array(d["action_information_share"], dtype=np.float64) if "action_information_share" in d else None,
        action_identifiable=np.array(d["action_identifiable"], dtype=bool) if "action_identifiable" in d else None,
        beta=float_or_nan(d.get("beta")),
        beta_std=float_or_nan(d.get("beta_std")),
        gamma=float_or_nan(d.get("gamma")),
        gamma_std=float_or_nan(d.get("gamma_std")),
    )


def snapshot_digest(snapshot: dict[str, Any]) -> str:
    """SHA-256 (hex) of a snapshot's entries but ``sha256`` itself, in canonical JSON."""
    body = {k: v for k, v in snapshot.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def write_snapshot(directory: str | Path, snapshot: dict[str, Any]) -> Path:
    """Atomically write ``estimate.json`` with its ``sha256`` (:func:`snapshot_digest`); returns its path (``OSError`` if it cannot)."""
    path = Path(directory) / SNAPSHOT_NAME
    body = json_ready(snapshot)  # strict JSON: a float that is not finite as null
    atomic_write(path, json.dumps(body | {"sha256": snapshot_digest(body)}, allow_nan=False).encode())
    return path


def write_map(directory: str | Path, tile_map: TileMap) -> Path:
    """Atomically write ``map.yaml`` (the core's map format); returns its path."""
    path = Path(directory) / MAP_NAME
    atomic_write(path, yaml.safe_dump(map_to_dict(tile_map), sort_keys=False).encode())
    return path


class SnapshotDamaged(Exception):
    """``estimate.json`` is there but cannot be trusted (the reason is the message)."""


def read_snapshot(directory: str | Path, fingerprint: bytes) -> dict[str, Any] | None:
    """The snapshot of this map, or None if there is none (or it is for another map or
    version, or is not a regular file).

    Raises:
        SnapshotDamaged: it is not JSON, or its ``sha256`` is missing or does not match
            its entries (a file edited or corrupted since the node wrote it).
    """
    try:
        text = _read_regular(Path(directory) / SNAPSHOT_NAME)
    except OSError:
        return None
    try:
        d = json.loads(text)
    except (ValueError, RecursionError):
        raise SnapshotDamaged("it is not JSON") from None
    if not isinstance(d, dict):
        raise SnapshotDamaged("it is not a JSON object")
    if d.get("version") != SNAPSHOT_VERSION or d.get("map_sha256") != fingerprint.hex():
        return None
    if d.get("sha256") != snapshot_digest(d):
        raise SnapshotDamaged("its sha256 does not match its content (edited or corrupted since it was written)")
    return {k: v for k, v in d.items() if k != "sha256"}


def check_snapshot(d: dict[str, Any], *, n_tile_types: int, n_states: int) -> str:
    """Why a snapshot's estimate is unusable for a map of ``n_tile_types`` and ``n_states``
    ('' when it is usable): missing or mistyped entries, wrong shapes, probabilities that
    are not finite, outside [0, 1] or do not sum to 1 over the outcomes."""
    try:
        est = estimate_from_snapshot(d)
        int(d["last_seq"]), int(d["stamp_ns"]), int(d["n_transitions"])
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        return f"an entry is missing or malformed ({type(exc).__name__}: {exc})"
    if est.probs.shape != (n_tile_types, 5, 5) or est.prob_std.shape != est.probs.shape:
        return f"its probabilities have shape {list(est.probs.shape)}, the map needs [{n_tile_types}, 5, 5]"
    if len(est.tile_names) != n_tile_types or est.identifiable.shape != (n_tile_types,):
        return f"it names {len(est.tile_names)} tile types, the map has {n_tile_types}"
    if est.Q.shape != (n_states, 5) or est.pi.shape != (n_states, 5) or est.V.shape != (n_states,):
        return f"its values are for {est.Q.shape[0] if est.Q.ndim else 0} states, the map has {n_states}"
    p = est.probs
    if not np.all(np.isfinite(p)) or np.any(p < 0) or np.any(p > 1) or not np.allclose(p.sum(axis=2), 1.0, atol=1e-6):
        return "its probabilities are not finite, outside [0, 1] or do not sum to 1 over the outcomes"
    return ""


def remove_snapshot(directory: str | Path) -> None:
    """Delete ``estimate.json`` if present (reset)."""
    _unlink(Path(directory) / SNAPSHOT_NAME)
