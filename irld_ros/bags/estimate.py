"""Offline estimation from a bag: ``irld-ros estimate`` (no DDS).

The bag's demonstrations are paired by :func:`irld_ros.bags.demonstrations.read_demonstrations`
and fitted by :func:`irld_ros.core.fit.fit_dynamics` -- the very entry point the ROS
node's updates call.  The person's model (beta,
gamma, backup) defaults to the one the bag was simulated with.  When the bag carries the
ground truth, the result is scored with :func:`irld_ros.core.metrics.score`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..core.config import EstimatorConfig
from ..core.demos import observed_tile_types
from ..core.errors import BagError
from ..core.estimators import Estimate, IRLDProblem
from ..core.estimators.candidates import goal_posterior
from ..core.fit import fit_dynamics
from ..core.gridworld import TileMap
from ..core.metrics import score
from ..core.pairing import PairingSettings
from ..node.person_model import fit_status, person_model_fields
from .demonstrations import BagDemonstrations, read_demonstrations

MODEL_KEYS = ("beta", "gamma", "backup")


def bag_config(demos: BagDemonstrations, method: str, **overrides: Any) -> EstimatorConfig:
    """The estimator settings for a bag: its simulated model (beta, gamma, backup), then ``overrides``."""
    settings = demos.truth.settings if demos.truth is not None else {}
    base = {k: settings[k] for k in MODEL_KEYS if k in settings}
    return EstimatorConfig().with_updates(method=method, **base, **{k: v for k, v in overrides.items() if v is not None})


def fit_demonstrations(demos: BagDemonstrations, config: EstimatorConfig) -> tuple[IRLDProblem, Estimate]:
    """The node's fit entry (:func:`~irld_ros.core.fit.fit_dynamics`) on a bag's transitions,
    or with the observation model (a pose noise, or poses with covariances) on its pose episodes."""
    return fit_dynamics(
        demos.tile_map,
        config,
        demos.transitions,
        pose_episodes=demos.episodes,
        geometry=demos.geometry,
        pose_noise_std=demos.pose_noise_std,
        estimate_pose_noise=demos.estimate_pose_noise,
    )


def estimate_bag(
    path: str | Path,
    method: str = "ed",
    *,
    tile_map: TileMap | None = None,
    pairing: PairingSettings | None = None,
    **overrides: Any,
) -> dict[str, Any]:
    """Estimate the dynamics from a bag; the JSON-ready result (:func:`run_bag`'s ``result``)."""
    return run_bag(path, method, tile_map=tile_map, pairing=pairing, **overrides).result


@dataclass(frozen=True)
class BagRun:
    """An offline estimate of a bag.

    Attributes:
        result: the JSON-ready result (see :func:`run_bag`).
        truth: what a comparison with the ground truth needs (``tile_map``, ``true_probs``,
            ``truth`` (the true soft-optimal solution), ``estimates``, ``transitions``), or
            None when the bag has no ground truth.
    """

    result: dict[str, Any]
    truth: dict[str, Any] | None


def run_bag(
    path: str | Path,
    method: str = "ed",
    *,
    tile_map: TileMap | None = None,
    pairing: PairingSettings | None = None,
    need_truth: bool = False,
    pose_noise_std: float = 0.0,
    estimate_pose_noise: bool = True,
    **overrides: Any,
) -> BagRun:
    """Estimate the dynamics from a bag, scored against its ground truth where it has one.

    ``need_truth``: refuse (before the fit) a bag without ground truth.

    ``pairing`` defaults to the node's pairing parameters (:class:`PairingSettings`);
    ``pose_noise_std`` > 0 (m) fits with the pose observation model, 0 with
    ``estimate_pose_noise`` estimates the noise where the poses show it (the node's
    default, :class:`~irld_ros.node.settings.NodeSettings`); ``overrides`` are
    EstimatorConfig fields.

    Returns:
        ``{"bag", "method", "config", "data", "estimate", "person_model", "timing", "metrics",
        "simulation", "warnings"}``; ``person_model`` has the fields of the node's ``~/person_model``
        (:func:`~irld_ros.node.person_model.person_model_fields`); ``metrics`` is None when the
        bag has no ground truth; ``warnings`` are the
        reader's one-line notes (:attr:`~irld_ros.bags.demonstrations.BagDemonstrations.notes`).
    """
    t0 = time.perf_counter()
    demos = read_demonstrations(
        path, tile_map=tile_map, pairing=pairing, pose_noise_std=pose_noise_std, estimate_pose_noise=estimate_pose_noise
    )
    t_read = time.perf_counter() - t0
    if need_truth and (demos.truth is None or demos.truth.true_probs is None):
        raise BagError(f"bag {str(path)!r} has no 'irld_ros' record with true dynamics, which a comparison with the truth needs")
    config = bag_config(demos, method, **overrides)
    t1 = time.perf_counter()
    problem, estimate = fit_demonstrations(demos, config)
    t_fit = time.perf_counter() - t1
    metrics = None
    truth_ctx = None
    if demos.truth is not None and demos.truth.true_probs is not None:
        true_probs = demos.truth.true_probs
        truth_sol = problem.solve(true_probs)
        observed = observed_tile_types(demos.tile_map, demos.transitions)
        metrics = score(
            estimate,
            problem=problem,
            true_probs=true_probs,
            observed=observed,
            Q_true=truth_sol.Q,
            pi_true=truth_sol.pi,
            seed=int(demos.truth.settings.get("seed", 0)),
        )
        truth_ctx = {
            "tile_map": demos.tile_map,
            "true_probs": true_probs,
            "truth": truth_sol,
            "estimates": {method: estimate},
            "transitions": demos.transitions,
        }
    result: dict[str, Any] = {
        "bag": str(path),
        "method": method,
        "config": config.to_dict(),
        "data": {
            "transitions": len(demos.transitions),
            "episodes": demos.transitions.n_episodes,
            "pairing": vars(demos.stats),
            "pairing_settings": vars(demos.pairing),
            "topics": demos.topics,
            "geometry": vars(demos.geometry),
            "pose_noise_std": demos.pose_noise_std,
            "pose_noise_estimated": estimate.extra.get("pose_noise_std") if demos.estimate_pose_noise else None,
            "noisy_steps": sum(len(e.actions) for e in demos.episodes),
        },
        "estimate": estimate.to_dict(),
        "person_model": person_model_fields(
            estimate,
            tile_names=demos.tile_map.tile_names,
            sequence=len(demos.transitions) - 1,
            status=fit_status(method, len(demos.transitions), estimate.iterations, estimate.converged),
            gamma=config.gamma,
            backup=config.backup,
            n_transitions=len(demos.transitions),
            n_episodes=demos.transitions.n_episodes,
        ),
        "timing": {"read_s": t_read, "fit_s": t_fit, "total_s": time.perf_counter() - t0},
        "metrics": metrics,
        "simulation": demos.truth.settings if demos.truth is not None else None,
        "warnings": list(demos.notes),
    }
    if np.any(demos.transitions.task < 0):
        result["goal_posterior"] = hidden_goal_report(demos, estimate)
    return BagRun(result, truth_ctx)


def hidden_goal_report(demos: BagDemonstrations, estimate: Estimate) -> dict[str, Any]:
    """The goal posterior of each episode whose goal is hidden among the map's candidates
    (:func:`~irld_ros.core.estimators.candidates.goal_posterior`), and, where the bag
    records each episode's true goal (``episode_tasks``, simulated bags), the share of
    episodes whose true goal has posterior >= 0.9."""
    ids, W = goal_posterior(demos.tile_map, demos.transitions, estimate)
    report: dict[str, Any] = {"episodes": ids.tolist(), "posterior": W.tolist()}
    true = (demos.truth.settings.get("episode_tasks") if demos.truth is not None else None) or None
    if true is not None and len(true) > int(ids.max()):
        p_true = W[np.arange(len(ids)), np.asarray(true)[ids]]
        report |= {"true_goal": [int(true[e]) for e in ids], "share_true_goal_at_least_0.9": float(np.mean(p_true >= 0.9))}
    return report
