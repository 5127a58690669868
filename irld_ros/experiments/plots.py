"""Figures in the spirit of the thesis's Fig. 2.1-2.3.

- :func:`plot_dynamics`: learned vs true outcome distributions, one row per tile type,
  one column per method (plus the truth), each panel an action x outcome heat map;
- :func:`plot_values`: soft value maps with most-likely-action arrows whose length is
  how much more likely that action is than the next best;
- :func:`plot_errors`: per-seed dynamics / Q errors by method.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..core.gridworld import ACTIONS, MOVES  # noqa: E402

SHORT = ["up", "rt", "dn", "lt", "st"]


def save_figure(fig: plt.Figure, path: Path) -> None:
    """Lay out, write (120 dpi) and close a figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_dynamics(context: dict[str, Any], path: Path) -> None:
    """Outcome probabilities per tile type and action: truth and every method."""
    tile_map = context["tile_map"]
    estimates = context["estimates"]
    columns = [("truth", context["true_probs"], None)] + [(m, e.probs, e) for m, e in estimates.items()]
    K = tile_map.n_tile_types
    fig, axes = plt.subplots(K, len(columns), figsize=(2.6 * len(columns), 2.6 * K), squeeze=False)
    for k in range(K):
        for j, (name, probs, est) in enumerate(columns):
            ax = axes[k, j]
            ax.imshow(probs[k], vmin=0, vmax=1, cmap="viridis")
            for a in range(5):
                for o in range(5):
                    ax.text(
                        o,
                        a,
                        f"{probs[k, a, o]:.2f}".lstrip("0"),
                        ha="center",
                        va="center",
                        fontsize=6,
                        color="w" if probs[k, a, o] < 0.6 else "k",
                    )
            ax.set_xticks(range(5), SHORT, fontsize=6)
            ax.set_yticks(range(5), SHORT, fontsize=6)
            title = f"{name}: {tile_map.tile_names[k]}"
            if est is not None and np.isfinite(est.information_share[k]):
                title += f"\ninfo share {est.information_share[k]:.2f}" + ("" if est.identifiable[k] else " (not identifiable)")
            ax.set_title(title, fontsize=7)
            if j == 0:
                ax.set_ylabel("action", fontsize=7)
            if k == K - 1:
                ax.set_xlabel("outcome", fontsize=7)
    fig.suptitle(f"{tile_map.name}: learned vs true outcome distributions (seed 0)", fontsize=9)
    save_figure(fig, path)


def _value_panel(ax: Any, tile_map: Any, V: np.ndarray, pi: np.ndarray, title: str) -> None:
    H, W = tile_map.shape
    im = ax.imshow(V.reshape(H, W), cmap="magma")
    pit = np.array([n != "land" for n in tile_map.tile_names])[tile_map.tiles]
    rr, cc = np.nonzero(pit)
    ax.scatter(cc, rr, marker="s", s=60, facecolors="none", edgecolors="c", linewidths=0.8)
    best = np.argmax(pi, axis=1)
    sorted_pi = np.sort(pi, axis=1)
    margin = sorted_pi[:, -1] - sorted_pi[:, -2]
    rows, cols = np.divmod(np.arange(H * W), W)
    d = MOVES[best].astype(float)
    ax.quiver(cols, rows, d[:, 1] * margin, -d[:, 0] * margin, angles="xy", scale_units="xy", scale=1.6, color="w", width=0.006)
    stay = best == ACTIONS.index("stay")
    ax.scatter(cols[stay], rows[stay], s=6 + 20 * margin[stay], c="w")
    ax.set_title(title, fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
    plt.colorbar(im, ax=ax, fraction=0.046)


def plot_values(context: dict[str, Any], path: Path) -> None:
    """Soft value maps with most-likely-action arrows: truth and every method."""
    tile_map = context["tile_map"]
    panels = [("truth", context["truth"].V, context["truth"].pi)] + [(m, e.V, e.pi) for m, e in context["estimates"].items()]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.0), squeeze=False)
    for ax, (name, V, pi) in zip(axes[0], panels):
        _value_panel(ax, tile_map, V, pi, f"{name}: V and argmax pi")
    fig.suptitle(f"{tile_map.name}: soft values (cyan squares = non-land tiles)", fontsize=9)
    save_figure(fig, path)


def plot_errors(results: dict[str, Any], path: Path) -> None:
    """Per-seed dynamics errors (observed / unobserved) and Q error by method."""
    runs = results["runs"]
    methods = list(results["summary"])
    metrics = [
        ("observed dyn. TV", lambda r: r["dynamics_error"]["observed"]),
        ("unobserved dyn. TV", lambda r: r["dynamics_error"]["unobserved"]),
        ("Q error", lambda r: r["q_error"]),
    ]
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.4 * len(metrics), 3.0))
    for ax, (label, get) in zip(axes, metrics):
        for i, m in enumerate(methods):
            vals = [get(r) for r in runs if r["method"] == m and get(r) is not None]
            if not vals:
                continue
            ax.bar(i, np.mean(vals), color=f"C{i}", alpha=0.5)
            ax.scatter(np.full(len(vals), i) + np.linspace(-0.15, 0.15, len(vals)), vals, s=8, color=f"C{i}")
        ax.set_xticks(range(len(methods)), methods)
        ax.set_title(label, fontsize=9)
    fig.suptitle(f"{results['settings']['map']}: errors over {results['settings']['seeds']} seeds", fontsize=9)
    save_figure(fig, path)


def plot_prior_study(results: dict[str, Any], path: Path) -> None:
    """Per prior strength: held-out log-likelihood (no ground truth), error against the truth, and the identifiable flag."""
    summary = results["summary"]
    c = np.asarray(summary["strengths"])
    chosen = summary["chosen_strength"]
    fig, (ax_ll, ax_err, ax_flag) = plt.subplots(1, 3, figsize=(11.5, 3.2))
    for run in results["runs"]:
        ll = np.asarray(run["held_out_log_likelihood"])
        ax_ll.plot(c, ll - ll.max(), color="0.7", lw=0.7)
    pooled = np.asarray(summary["pooled_held_out_log_likelihood"])
    ax_ll.plot(c, (pooled - pooled.max()) / len(results["runs"]), "o-", color="C0", label="pooled / seeds")
    ax_ll.set_ylabel("held-out log-likelihood - best (nats)", fontsize=8)
    ax_ll.set_title("cross-validation (grey: one seed each)", fontsize=9)
    ax_ll.legend(fontsize=7)
    for part, colour in (("observed", "C2"), ("unobserved", "C3")):
        values = [np.nan if v is None else v for v in summary["dynamics_error"][part]]
        ax_err.plot(c, values, "o-", color=colour, label=f"{part} tile types")
    ax_err.set_ylabel("dynamics error (mean TV)", fontsize=8)
    ax_err.set_title("error against the truth (not used to choose)", fontsize=9)
    ax_err.legend(fontsize=7)
    ax_flag.plot(c, summary["unobserved_flagged_identifiable"], "o-", color="C1", label="flagged identifiable")
    ax_flag.plot(c, summary["false_identifiable_claims"], "s-", color="C3", label="... with error > 0.4 (false)")
    ax_flag.set_ylabel("unobserved tile types (all seeds)", fontsize=8)
    ax_flag.set_title("the Laplace identifiable flag", fontsize=9)
    ax_flag.legend(fontsize=7)
    for ax in (ax_ll, ax_err, ax_flag):
        ax.set_xscale("log")
        ax.set_xlabel("prior strength (pseudo-counts)", fontsize=8)
        ax.axvline(chosen, color="k", ls=":", lw=0.8)
    s = results["settings"]
    fig.suptitle(
        f"{s['map']}: prior strength, seeds {s['first_seed']}..{s['first_seed'] + s['seeds'] - 1} (dotted: chosen {chosen})", fontsize=9
    )
    save_figure(fig, path)
