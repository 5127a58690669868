"""Figures of the fault-line experiments, after the thesis's Fig. 4.1-4.4, 4.8 and 4.9."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .plots import plot_dynamics, plot_errors, plot_values, save_figure  # noqa: E402


def _seed0(results: dict[str, Any], method: str) -> dict[str, Any] | None:
    return next((r for r in results["runs"] if r["method"] == method and r["seed"] == 0 and "curves" in r), None)


def _shade(ax: Any, run: dict[str, Any], label: str, color: str = "0.85") -> None:
    """Shade the steps of every phase called ``label``."""
    phases = run["phases"] + [[int(run["curves"][-1]["step"]) + 1, "end"]]
    for (start, name), (stop, _) in zip(phases, phases[1:]):
        if name == label:
            ax.axvspan(start, stop, color=color, lw=0)


def _curve(run: dict[str, Any], key: str) -> tuple[np.ndarray, np.ndarray]:
    rows = [r for r in run["curves"] if key in r]
    return np.array([r["step"] for r in rows]), np.array([r[key] for r in rows])


def plot_rho_pareto(results: dict[str, Any], path: Path) -> None:
    """Fig. 4.1/4.2 companion: the final (L_pi, BR, L_T) of A.0 for each rho."""
    sweep = results["fault_lines"]["fig4_1_rho_sweep"]
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.2))
    for d in sweep:
        axes[0].scatter(d["BR"], d["L_pi"], s=30)
        axes[0].annotate(f"rho={d['rho']:g}\nL_T={d['L_T']:.0f}", (d["BR"], d["L_pi"]), fontsize=6)
    axes[0].set_xscale("symlog")
    axes[0].set_xlabel("final BR")
    axes[0].set_ylabel("final L_pi (action NLL)")
    axes[0].set_title("A.0 minima per rho", fontsize=9)
    rhos = [d["rho"] for d in sweep]
    axes[1].semilogx(rhos, [d["dyn_err"]["observed"] for d in sweep], "o-", label="observed dyn. TV")
    axes[1].semilogx(rhos, [d["dyn_err"]["unobserved"] or np.nan for d in sweep], "s-", label="unobserved dyn. TV")
    axes[1].set_xlabel("rho")
    axes[1].legend(fontsize=7)
    axes[1].set_title("dynamics error per rho", fontsize=9)
    save_figure(fig, path)


def plot_likelihood_scales(run: dict[str, Any], path: Path) -> None:
    """Fig. 4.3: action NLL, transition NLL and Bellman residual over A.0's training."""
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for key, label in (("losses/L_pi", "L_pi (action NLL)"), ("losses/L_T_only", "L_T (transition NLL)"), ("losses/BR", "BR")):
        x, y = _curve(run, key)
        ax.semilogy(x, np.maximum(y, 1e-6), label=label)
    _shade(ax, run, "A.0")
    ax.set_xlabel("step (shaded: joint A.0 phase)")
    ax.legend(fontsize=7)
    ax.set_title("A.0: likelihood scales (Fig. 4.3)", fontsize=9)
    save_figure(fig, path)


def plot_pull_together(run: dict[str, Any], path: Path) -> None:
    """Fig. 4.4: B.0 dynamics errors and the observed-unobserved TV distance per step."""
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.0))
    for ax, key, title in zip(
        axes,
        ("charts/dyn_err_observed", "charts/dyn_err_unobserved", "charts/tv_observed_unobserved"),
        ("observed dyn. TV to truth", "unobserved dyn. TV to truth", "TV(observed, unobserved) learned"),
    ):
        x, y = _curve(run, key)
        ax.plot(x, y)
        _shade(ax, run, "[L_T, BR_phi]")
        ax.set_title(title, fontsize=8)
        ax.set_xlabel("step (shaded: [L_T, BR_phi])", fontsize=7)
    fig.suptitle("B.0 (Fig. 4.4)", fontsize=9)
    save_figure(fig, path)


def plot_unobserved_learning(run: dict[str, Any], bilevel_shift: float | None, path: Path) -> None:
    """Fig. 4.8: B.1's unobserved dynamics moving away from the prior where nothing can be learned."""
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for key, label in (
        ("charts/prior_shift_unobserved", "B.1: TV(unobserved, prior)"),
        ("charts/dyn_err_unobserved", "B.1: TV(unobserved, truth)"),
        ("charts/dyn_err_observed", "B.1: TV(observed, truth)"),
    ):
        x, y = _curve(run, key)
        if x.size:
            ax.plot(x, y, label=label)
    if bilevel_shift is not None:
        ax.axhline(bilevel_shift, color="k", ls="--", label=f"bilevel: TV(unobserved, prior) = {bilevel_shift:.3f}")
    ax.axhline(0.05, color="r", ls=":", label="0.05 target")
    ax.set_xlabel("step")
    ax.legend(fontsize=6)
    ax.set_title("B.1 on this map (Fig. 4.8)", fontsize=9)
    save_figure(fig, path)


def plot_stay(run: dict[str, Any], path: Path) -> None:
    """Fig. 4.9: probability of the 'stay' outcome under moving actions, BR_theta alone."""
    fig, ax = plt.subplots(figsize=(6, 3.2))
    x, y = _curve(run, "charts/stay_mass")
    ax.plot(x, y, label="mean P(outcome stay | moving action)")
    _shade(ax, run, "[BR_theta]")
    ax.set_xlabel("step (shaded: BR_theta alone)")
    ax.legend(fontsize=7)
    ax.set_title("BR_theta alone (Fig. 4.9)", fontsize=9)
    save_figure(fig, path)


def plot_all(results: dict[str, Any], ctx: Any, estimates: dict[str, Any], out: Path) -> None:
    """Every figure the results support, written into ``out``."""
    base = {"tile_map": ctx.tile_map, "true_probs": ctx.true_probs, "truth": ctx.truth}
    main = {k: v for k, v in estimates.items() if not k.startswith(("A.0 rho", "BR_theta"))}
    plot_dynamics(base | {"estimates": main}, out / "dynamics.png")
    plot_values(base | {"estimates": main}, out / "values.png")
    plot_errors(results, out / "errors.png")
    sweep = {k: v for k, v in estimates.items() if k.startswith("A.0 rho")}
    fl = results.get("fault_lines", {})
    if sweep:
        plot_dynamics(base | {"estimates": sweep}, out / "fig4_1_rho_dynamics.png")
        plot_values(base | {"estimates": sweep}, out / "fig4_2_rho_values.png")
        plot_rho_pareto(results, out / "fig4_1_rho_pareto.png")
    if (run := _seed0(results, "A.0")) is not None:
        plot_likelihood_scales(run, out / "fig4_3_likelihood_scales.png")
    if (run := _seed0(results, "B.0")) is not None and any("charts/tv_observed_unobserved" in r for r in run["curves"]):
        plot_pull_together(run, out / "fig4_4_b0_pull_together.png")
    if (run := _seed0(results, "B.1")) is not None:
        plot_unobserved_learning(
            run, fl.get("fig4_8_unobserved_learning", {}).get("bilevel_prior_shift_unobserved"), out / "fig4_8_b1_unobserved.png"
        )
    if "br_theta_only_run" in results:
        plot_stay(results["br_theta_only_run"], out / "fig4_9_br_theta_stay.png")
        plot_dynamics(
            base | {"estimates": {k: v for k, v in estimates.items() if k.startswith("BR_theta")}}, out / "fig4_9_br_theta_dynamics.png"
        )
