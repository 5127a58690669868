"""The tables of measured numbers in ``docs/``, generated from the stored results JSON.

Each table sits in a markdown file between ``<!-- results:NAME -->`` and
``<!-- /results:NAME -->``; :data:`TABLES` says which file holds it and which function
writes it from which JSON (``docs/results/``, ``docs/neural_results/``,
``benchmarks/results/node.json``, ``benchmarks/bench_bags.json``, ``docs/results/load.json``
written by the load tests; the sample-bag table
reads ``bags/*.mcap`` with the bag reader itself).
``python -m irld_ros.experiments.results_md --write`` rewrites every table; without
``--write`` it exits 1 and names each file whose tables differ from the JSON (the test
``test/experiments/test_results_md.py`` runs that check).  Targets (the thresholds
each row is judged by) are the project's; every number beside them comes from the JSON.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from statistics import median
from typing import Any

from .neural import side_by_side
from .prior import FALSE_CLAIM_ERROR

MAPS = ("designed", "random", "unreachable")


def load(root: Path, rel: str) -> dict[str, Any]:
    """The JSON file ``rel`` under the repository root ``root``."""
    return dict(json.loads((root / rel).read_text()))


def f3(x: float | None) -> str:
    """A probability-scale number: three decimals, ``-`` for a missing value."""
    return "-" if x is None else f"{x:.3f}"


def fg(x: float) -> str:
    """A number that may be tiny (a prior shift): two significant digits below 1e-3."""
    return f"{x:.0e}" if abs(x) < 1e-3 else f"{x:.3f}"


def yes(ok: bool) -> str:
    return "yes" if ok else "no"


def table(head: list[str], rows: list[list[str]]) -> str:
    """A markdown table."""
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def runs_of(results: dict[str, Any], method: str) -> list[dict[str, Any]]:
    """The run records of one method, in seed order."""
    return sorted((r for r in results["runs"] if r["method"] == method), key=lambda r: r["seed"])


def unobserved_types(results: dict[str, Any]) -> list[str]:
    """Tile types that no demonstration of any seed visited."""
    observed = {t for r in results["runs"] for t in r["observed_tile_types"]}
    names = next(iter(results["summary"].values()))["identifiable"]
    return [k for k in names if k not in observed]


# ------------------------------------------------------------ Chapter 2 (tabular)


def chapter2_rows(results: dict[str, Any], label: str = "") -> list[list[str]]:
    """One row per method: the means over seeds of ``irld-ros experiment``'s summary."""
    unobs = unobserved_types(results)
    rows = []
    for method, s in results["summary"].items():
        ident = ", ".join(f"{s['identifiable'][k]:.0%}" for k in unobs) or "-"
        rows.append(
            [
                method + label,
                f3(s["dynamics_error"]["observed"]),
                f3(s["dynamics_error"]["unobserved"]),
                fg(s["prior_shift"]["unobserved"]),
                f"{s['q_error']:.2f}",
                f"{s['policy_kl']:.2f}",
                ident,
                f"{s['wall_time_s']:.2f}",
            ]
        )
    return rows


CHAPTER2_HEAD = [
    "method",
    "dyn. error observed",
    "dyn. error unobserved",
    "prior shift unobserved",
    "Q error",
    "policy KL",
    "unobserved identifiable",
    "s / fit",
]


def chapter2_table(root: Path, name: str) -> str:
    """The Chapter 2 table of one built-in map (plus the 200-demonstration ED row on the random maps)."""
    results = load(root, f"docs/results/tabular_{name}.json")
    rows = chapter2_rows(results)
    more = root / f"docs/results/tabular_{name}_200demos.json"
    if more.exists():
        big = load(root, more.relative_to(root).as_posix())
        rows += [r for r in chapter2_rows(big, f", {big['settings']['demos']} demonstrations") if r[0].startswith("ed,")]
    s = results["settings"]
    note = (
        f"{s['seeds']} seeds, {s['demos']} demonstrations of {s['length']} steps, slip {s['slip'] if s['slip'] is not None else 'of the map'}, beta {s['beta']:g}, "
        f"gamma {s['gamma']:g}, {s['backup']} backup, prior strength {s['prior_strength']:g}."
    )
    return note + "\n\n" + table(CHAPTER2_HEAD, rows)


def chapter2_targets(root: Path) -> str:
    """The Chapter 2 targets, each with the measured value from the stored runs."""
    d, r, u = (load(root, f"docs/results/tabular_{m}.json") for m in MAPS)
    ed_d, serd_d = runs_of(d, "ed"), runs_of(d, "serd")
    sd, sr = d["summary"], r["summary"]
    worst = max(x["dynamics_error"]["unobserved"] for x in ed_d)
    below = sum(x["reward_best_cells"] < x["reward_runner_up_cells"] for x in serd_d)
    centre = sum(x["reward_best_cells"] for x in serd_d) / len(serd_d)
    corners = sum(x["reward_runner_up_cells"] for x in serd_d) / len(serd_d)
    ratio = sr["ed"]["dynamics_error"]["unobserved"] / sr["mle"]["dynamics_error"]["unobserved"]
    ed_u = runs_of(u, "ed")
    shift = max(x["prior_shift"]["unobserved"] for x in ed_u)
    unobs_u = unobserved_types(u)
    flagged = sum(any(x["identifiable"][k] for k in unobs_u) for x in ed_u)
    rows = [
        [
            "designed: ED unobserved error <= 0.10",
            f"{f3(sd['ed']['dynamics_error']['unobserved'])} (worst seed {f3(worst)})",
            yes(sd["ed"]["dynamics_error"]["unobserved"] <= 0.10),
        ],
        [
            "designed: MLE unobserved error >= 0.5 (it can only return the prior)",
            f"{f3(sd['mle']['dynamics_error']['unobserved'])}, prior shift {fg(sd['mle']['prior_shift']['unobserved'])}",
            yes(sd["mle"]["dynamics_error"]["unobserved"] >= 0.5),
        ],
        [
            "designed: SERD lowers the centre reward below the corners' in most seeds, with a larger Q error than ED",
            f"{below}/{len(serd_d)} seeds (mean centre {centre:.2f}, corners {corners:.2f}); "
            f"Q error {sd['serd']['q_error']:.2f} vs ED {sd['ed']['q_error']:.2f}",
            yes(below > len(serd_d) / 2 and sd["serd"]["q_error"] > sd["ed"]["q_error"]),
        ],
        [
            "random: ED observed error <= 0.08",
            f3(sr["ed"]["dynamics_error"]["observed"]),
            yes(sr["ed"]["dynamics_error"]["observed"] <= 0.08),
        ],
        [
            "random: ED unobserved error at most half of MLE's",
            f"{f3(sr['ed']['dynamics_error']['unobserved'])} vs {f3(sr['mle']['dynamics_error']['unobserved'])} (ratio {ratio:.2f})",
            yes(ratio <= 0.5),
        ],
        [
            "unreachable: ED moves the unobserved dynamics <= 0.02 TV from the prior and flags them not identifiable",
            f"max shift over seeds {fg(shift)}; flagged identifiable on {flagged}/{len(ed_u)} seeds",
            yes(shift <= 0.02 and flagged == 0),
        ],
    ]
    return table(["target", "measured", "met"], rows)


# ---------------------------------------------------------------- prior strength

PRIOR_STUDIES = ("designed_validation", "random_validation", "designed_test", "random_test", "unreachable_test")


def prior_study_table(root: Path, kind: str) -> str:
    """Held-out log-likelihood and error against the truth per prior strength, for the stored ``kind`` studies (validation | test)."""
    studies = {n: load(root, f"docs/results/prior_study/{n}/results.json") for n in PRIOR_STUDIES if n.endswith(kind)}
    strengths = next(iter(studies.values()))["summary"]["strengths"]
    head = ["prior strength"]
    for st in studies.values():
        s = st["settings"]
        head += [f"{s['map']} {s['first_seed']}-{s['first_seed'] + s['seeds'] - 1}: held-out LL vs best", "unobs. error", "flagged (false)"]
    rows = []
    for i, c in enumerate(strengths):
        row = [f"{c:g}"]
        for st in studies.values():
            sm = st["summary"]
            best = max(sm["pooled_held_out_log_likelihood"])
            row += [
                f"{sm['pooled_held_out_log_likelihood'][i] - best:.1f}",
                f3(sm["dynamics_error"]["unobserved"][i]),
                f"{sm['unobserved_flagged_identifiable'][i]} ({sm['false_identifiable_claims'][i]})",
            ]
        rows.append(row)
    note = f"flagged (false) = unobserved tile types flagged identifiable (of those, with error above {FALSE_CLAIM_ERROR} TV)."
    return table(head, rows) + "\n\n" + note


def prior_choice_table(root: Path) -> str:
    """The strength each study's held-out likelihood prefers, and the one the summed validation data prefer."""
    studies = {n: load(root, f"docs/results/prior_study/{n}/results.json") for n in PRIOR_STUDIES}
    strengths = studies["designed_validation"]["summary"]["strengths"]
    rows = []
    for n, st in studies.items():
        s = st["settings"]
        rows.append([n.replace("_", " "), f"{s['first_seed']}-{s['first_seed'] + s['seeds'] - 1}", f"{st['summary']['chosen_strength']:g}"])
    summed = [
        sum(v) for v in zip(*(studies[n]["summary"]["pooled_held_out_log_likelihood"] for n in PRIOR_STUDIES if n.endswith("validation")))
    ]
    best = max(range(len(summed)), key=summed.__getitem__)
    rows.append(["both validation studies, summed (the rule)", "-", f"**{strengths[best]:g}** ({summed[best]:,.0f} nats)"])
    default = load(root, "docs/results/tabular_designed.json")["settings"]["prior_strength"]
    rows.append(["the default the Chapter 2 tables ran at", "-", f"{default:g}"])
    return table(["study", "seeds", "highest held-out log-likelihood at"], rows)


# ------------------------------------------------------------- neural (Chapter 4)


def neural_side_by_side(root: Path) -> str:
    """Every algorithm on every map (``experiments.neural.side_by_side``), at the settings stored with the runs."""
    by_map = {m: load(root, f"docs/neural_results/{m}.json") for m in MAPS}
    s = by_map["designed"]["settings"]
    note = f"Prior strength {s['prior_strength']:g}, {s['demos']} demonstrations, beta {s['beta']:g}, gamma {s['gamma']:g}; n = seeds run."
    return note + "\n\n" + side_by_side(by_map)


def seed_stats(runs: list[dict[str, Any]]) -> tuple[float, float, float]:
    """Mean, median and worst unobserved error over seeds."""
    e = [r["dynamics_error"]["unobserved"] for r in runs]
    return sum(e) / len(e), median(e), max(e)


def neural_current_defaults(root: Path) -> str:
    """ED against the bilevel method at the package defaults (``docs/neural_results/current_defaults/``)."""
    rows = []
    for m in MAPS:
        res = load(root, f"docs/neural_results/current_defaults/{m}.json")
        ed, bi = runs_of(res, "ed"), runs_of(res, "bilevel")
        (em, emed, ew), (bm, bmed, bw) = seed_stats(ed), seed_stats(bi)
        shift = max(r["prior_shift"]["unobserved"] for r in ed), max(r["prior_shift"]["unobserved"] for r in bi)
        sm = res["summary"]
        rows.append(
            [
                m,
                f"{f3(em)} ({f3(emed)}, {f3(ew)})",
                f"{f3(bm)} ({f3(bmed)}, {f3(bw)})",
                f"{bm / em:.2f}",
                f"{fg(shift[0])} / {fg(shift[1])}",
                f"{sm['ed']['wall_time_s']:.2f} / {sm['bilevel']['wall_time_s']:.1f}",
            ]
        )
    s = load(root, "docs/neural_results/current_defaults/designed.json")["settings"]
    note = f"Prior strength {s['prior_strength']:g}, multi-start {'on' if s['multi_start'] else 'off'}, {s['seeds']} seeds per map."
    head = [
        "map",
        "ED unobserved error: mean (median, worst)",
        "bilevel: mean (median, worst)",
        "ratio of means",
        "max prior shift ED / bilevel",
        "s / fit ED / bilevel",
    ]
    return note + "\n\n" + table(head, rows)


def bilevel_targets(root: Path) -> str:
    """The bilevel method's targets, measured on the side-by-side runs."""
    rows = []
    for m in ("designed", "random"):
        res = load(root, f"docs/neural_results/{m}.json")
        ed = {r["seed"]: r["dynamics_error"]["unobserved"] for r in runs_of(res, "ed")}
        bi = {r["seed"]: r["dynamics_error"]["unobserved"] for r in runs_of(res, "bilevel")}
        per_seed = [bi[k] / ed[k] for k in bi if k in ed]
        mean_ratio = res["summary"]["bilevel"]["dynamics_error"]["unobserved"] / res["summary"]["ed"]["dynamics_error"]["unobserved"]
        rows.append(
            [
                f"{m}: unobserved error within 1.5x of ED",
                f"ratio of means {mean_ratio:.2f}; per seed median {median(per_seed):.2f}, max {max(per_seed):.2f}",
                f"{yes(mean_ratio <= 1.5)} on the mean, {sum(x <= 1.5 for x in per_seed)}/{len(per_seed)} seeds",
            ]
        )
    res = load(root, "docs/neural_results/unreachable.json")
    bilevel = runs_of(res, "bilevel")
    shift = max(r["prior_shift"]["unobserved"] for r in bilevel)
    unobs = unobserved_types(res)
    flagged = sum(any(r["identifiable"][k] for k in unobs) for r in bilevel)
    rows.append(
        [
            "unreachable: unobserved dynamics move <= 0.05 TV from the prior",
            f"max over seeds {fg(shift)}; flagged identifiable on {flagged}/{len(bilevel)} seeds",
            yes(shift <= 0.05),
        ]
    )
    return table(["target", "measured", "met"], rows)


def fault_lines_table(root: Path) -> str:
    """The thesis's fault lines (Figs. 4.1-4.9), as measured on seed 0 of each map."""
    fl = {m: load(root, f"docs/neural_results/{m}.json")["fault_lines"] for m in MAPS}
    beta50 = load(root, "docs/neural_results/designed_beta50_A0.json")["fault_lines"]["fig4_3_likelihood_scales"]
    sweep = fl["designed"]["fig4_1_rho_sweep"]
    minima = fl["designed"]["fig4_1_distinct_minima"]
    rho = "; ".join(
        f"rho {p['rho']:g}: ({p['L_T']:.0f}, {p['L_pi']:.0f}, {p['BR']:.0f}), obs. TV {p['dyn_err']['observed']:.2f}" for p in sweep
    )
    rows = [
        [
            "Fig. 4.1/4.2: each rho its own minimum (A.0, designed)",
            f"final (L_T, L_pi, BR) per rho: {rho}",
            f"{minima['n_rho'] - minima['n_dominated']} of {minima['n_rho']} non-dominated",
        ]
    ]

    def per_map(key: str, fmt: Callable[[dict[str, Any]], str]) -> str:
        return "; ".join(f"{m}: {fmt(fl[m][key])}" for m in MAPS if key in fl[m])

    rows.append(
        [
            "Fig. 4.3: action NLL >= 100x transition NLL early on (A.0)",
            per_map("fig4_3_likelihood_scales", lambda x: f"{x['L_pi_over_L_T_at_start_of_joint_phase']:.0f}x at the joint phase's start")
            + f" (beta {fl['designed']['fig4_3_likelihood_scales']['beta']:g}); designed at beta {beta50['beta']:g}: "
            f"{beta50['L_pi_over_L_T_at_start_of_joint_phase']:.0f}x",
            f"beta {fl['designed']['fig4_3_likelihood_scales']['beta']:g}: "
            f"{yes(all(fl[m]['fig4_3_likelihood_scales']['reproduced_100x'] for m in MAPS))}; beta {beta50['beta']:g}: {yes(beta50['reproduced_100x'])}",
        ]
    )
    rows.append(
        [
            "Fig. 4.4: observed and unobserved dynamics pulled together when L_T is optimised (B.0)",
            "change of TV(observed, unobserved) in [L_T, BR_phi] vs [BR_theta] phases: "
            + per_map(
                "fig4_4_pull_together", lambda x: f"{x['[L_T, BR_phi]']['total_change']:+.2f} vs {x['[BR_theta]']['total_change']:+.2f}"
            ),
            yes(all(fl[m].get("fig4_4_reproduced") for m in MAPS)),
        ]
    )
    u8 = fl["unreachable"]["fig4_8_unobserved_learning"]
    rows.append(
        [
            "Fig. 4.8: B.1 learns unobserved dynamics where nothing can be learned (unreachable)",
            f"TV(pit, prior) {u8['prior_shift_unobserved_after_init']:.3f} after init -> {u8['prior_shift_unobserved_end']:.3f} at the end; "
            f"bilevel {fg(u8['bilevel_prior_shift_unobserved'])}",
            yes(u8["prior_shift_unobserved_end"] > 0.05),
        ]
    )
    s9 = fl["designed"]["fig4_9_stay_mass"]
    rows.append(
        [
            "Fig. 4.9: BR_theta alone pushes the dynamics toward 'stay' (designed)",
            f"mean P(stay \\| moving action) {s9['before']:.3f} -> {s9['after']:.3f} (truth {s9['true']:.2f})",
            yes(s9["reproduced"]),
        ]
    )
    return table(["effect (figure)", "measured", "reproduced"], rows)


# ------------------------------------------------------------- node and bags


def node_ingest(root: Path) -> str:
    """Ingest over DDS (``benchmarks/bench_node.py``): per node code and publisher QoS, each rate and the burst."""
    rows = [
        [
            "before" if r["code"] == "baseline" else "now",
            r["publisher"].replace("_", " "),
            f"burst of {2 * r['pairs_sent']:,} messages" if r["burst"] else f"{r['target_rate']:.0f}",
            f"{r['achieved_rate']:.0f}",
            f"{r['pairs_received']} / {r['pairs_sent']}",
            f"{r['transitions_accepted']} / {r['transitions_expected']}",
            f"{100 * r['transitions_accepted'] / r['transitions_expected']:.1f} %",
            f"{r['diagnostics_max_gap_s']:.2f} s",
        ]
        for r in load(root, "benchmarks/results/node.json")["ingest"]
    ]
    head = ["node", "publisher", "target (pairs/s)", "achieved", "pairs received / sent", "transitions accepted / expected", "accepted"]
    return table([*head, "longest diagnostics pause"], rows)


def node_latency(root: Path) -> str:
    """Last sample of an episode -> capability map (``benchmarks/bench_node.py --only latency``)."""
    rows = []
    for r in load(root, "benchmarks/results/node.json")["latency"]:
        params = " ".join(f"`{p}`" for p in r["parameters"]) or "defaults"
        rows.append(
            [
                f"uncertainty {r['uncertainty']}, {params}",
                r["map"],
                *(f"{1e3 * r[k]:.0f} ms" for k in ("cold_s", "warm_median_s", "warm_p90_s", "warm_max_s")),
            ]
        )
    return table(["configuration", "map", "cold (first episode)", "warm median", "warm p90", "warm max"], rows)


def sample_bags(root: Path) -> str:
    """The sample bags in ``bags/`` as the bag reader sees them (read here, not stored: the pairing rule decides the counts)."""
    from ..bags.demonstrations import read_demonstrations
    from ..bags.reader import BagReader

    rows = []
    for path in sorted((root / "bags").glob("*.mcap")):
        demos, reader = read_demonstrations(path), BagReader(path)
        sim = demos.truth.settings if demos.truth else {}
        tm = demos.tile_map
        observation = ", ".join(
            f"{label} {sim[key]:g}" for key, label in (("pose_noise", "pose noise"), ("drop_rate", "drop rate")) if sim.get(key)
        )
        dropped = sum(demos.stats.rejected.values())
        rows.append(
            [
                f"`bags/{path.name}`",
                f"{sim.get('map', '?')} {tm.tiles.shape[0]} x {tm.tiles.shape[1]}"
                + (" (wrap)" if tm.wrap else "")
                + (f", {observation}" if observation else ""),
                str(reader.message_count),
                f"{(reader.end_ns - reader.start_ns) / 1e9:.1f} s",
                f"{len(demos.transitions.s)} in {len(set(demos.transitions.episode.tolist()))} episodes",
                str(dropped),
            ]
        )
    return table(["bag", "map", "messages", "bag time", "transitions read", "samples rejected"], rows)


def bags_estimate(root: Path) -> str:
    """Offline ``irld-ros estimate`` of the sample bags (``benchmarks/bench_bags.py``)."""
    rows = [
        [
            r["bag"],
            r["method"],
            str(r["transitions"]),
            f"{r['read_s']:.2f}",
            f"{r['fit_s']:.2f}",
            f"{r['total_s']:.2f}",
            str(r["iterations"]),
            yes(r["converged"]),
            f3(r["dyn_err_unobserved"]),
        ]
        for r in load(root, "benchmarks/bench_bags.json")["estimate"]
    ]
    head = ["bag", "method", "transitions", "read s", "fit s", "total s", "iterations", "converged", "dyn. TV unobserved"]
    return table(head, rows)


def bags_replay(root: Path) -> str:
    """``irld-ros replay --rate R`` into ``irld-ros record --inputs`` (``benchmarks/bench_bags.py``)."""
    rows = [
        [
            r["bag"],
            str(r["rate"]),
            "record" if r["subscriber"] else "none",
            str(r["messages"]),
            "-" if r["delivered"] is None else str(r["delivered"]),
            f"{r['bag_s']:.1f}",
            f"{r['wall_s']:.2f}",
            f"{r['speed']:.0f}",
        ]
        for r in load(root, "benchmarks/bench_bags.json")["replay"]
    ]
    return table(["bag", "--rate", "subscriber", "sent", "delivered", "bag s", "wall s", "x real time"], rows)


# ------------------------------------------------------------------ the files


def reliability_load(root: Path) -> str:
    """docs/reliability.md's load table, from what test/ros/test_load_figures.py measured (docs/results/load.json)."""
    d = load(root, "docs/results/load.json")
    k, q = d["keep_all_sigstop"], d["default_qos_5000"]
    rows = [
        [
            "reliable keep_all",
            f"{k['rate_target']:,.0f} pairs/s (achieved {k['rate_achieved']:,.0f}), node SIGSTOPped {k['sigstop_s']:g} s"
            f" (participant lease {k['participant_lease_s']:g} s)",
            f"{k['pairs_received']:,} / {k['pairs_sent']:,}",
            f"{k['lost']:,}",
            f"{k['transitions_accepted']:,} / {k['transitions_expected']:,}",
            f"{k['false_transitions']}",
        ]
    ]
    for i in range(q["runs"]):
        rows.append(
            [
                "default (reliable writer, best-effort readers)",
                f"{q['rate_target']:,.0f} pairs/s (achieved {q['rate_achieved'][i]:,.0f}), run {i + 1}",
                f"{q['pairs_received'][i]:,} / {q['pairs_sent']:,}",
                f"{q['lost'][i]:,}" + (", WARN while lost" if q["warned_while_losing"][i] else ""),
                f"{q['transitions_accepted'][i]:,} / {q['pairs_sent'] - 1:,}",
                f"{q['false_transitions'][i]}",
            ]
        )
    head = ["QoS", "stream", "pairs received / sent", "poses + actions lost (counted)", "transitions accepted / sent", "false transitions"]
    return table(head, rows)


def readme_load_line(root: Path) -> str:
    """The README reliability table's load row, from the same measurements."""
    d = load(root, "docs/results/load.json")
    k, q = d["keep_all_sigstop"], d["default_qos_5000"]
    return (
        f"| load over DDS | reliable keep_all: {k['pairs_received']:,} of {k['pairs_sent']:,} through a {k['sigstop_s']:.0f} s SIGSTOP;"
        f" default QoS at {q['rate_target']:,.0f}/s: losses counted, WARN, {sum(q['false_transitions'])} false transitions |"
    )


@dataclass(frozen=True)
class Table:
    """One generated table: the markdown file that holds it and the function that writes it."""

    path: str
    render: Callable[[Path], str]


TABLES: dict[str, Table] = {
    "chapter2-designed": Table("docs/results.md", lambda root: chapter2_table(root, "designed")),
    "chapter2-random": Table("docs/results.md", lambda root: chapter2_table(root, "random")),
    "chapter2-unreachable": Table("docs/results.md", lambda root: chapter2_table(root, "unreachable")),
    "chapter2-targets": Table("docs/results.md", chapter2_targets),
    "prior-choice": Table("docs/results.md", prior_choice_table),
    "prior-study-validation": Table("docs/results.md", lambda root: prior_study_table(root, "validation")),
    "prior-study-test": Table("docs/results.md", lambda root: prior_study_table(root, "test")),
    "neural-side-by-side": Table("docs/results.md", neural_side_by_side),
    "bilevel-targets": Table("docs/results.md", bilevel_targets),
    "neural-current-defaults": Table("docs/results.md", neural_current_defaults),
    "fault-lines": Table("docs/results.md", fault_lines_table),
    "node-ingest": Table("docs/node.md", node_ingest),
    "node-latency": Table("docs/node.md", node_latency),
    "reliability-load": Table("docs/reliability.md", reliability_load),
    "sample-bags": Table("docs/bags.md", sample_bags),
    "bags-estimate": Table("docs/bags.md", bags_estimate),
    "bags-replay": Table("docs/bags.md", bags_replay),
}


def block(name: str) -> re.Pattern[str]:
    """The marked block of table ``name`` (markers included)."""
    return re.compile(rf"<!-- results:{re.escape(name)} -->\n.*?<!-- /results:{re.escape(name)} -->", re.S)


def render_file(root: Path, path: str) -> str:
    """The text of ``path`` with each of its tables regenerated; a table whose markers are missing is an error."""
    text = (root / path).read_text()
    for name, t in TABLES.items():
        if t.path != path:
            continue
        found = block(name).search(text)
        if found is None:
            raise ValueError(f"{path}: no <!-- results:{name} --> ... <!-- /results:{name} --> block")
        new = f"<!-- results:{name} -->\n{t.render(root).rstrip()}\n<!-- /results:{name} -->"
        text = text[: found.start()] + new + text[found.end() :]
    return text


def main(argv: list[str] | None = None) -> int:
    """Check (default) or rewrite the generated tables of docs/."""
    parser = argparse.ArgumentParser(prog="python -m irld_ros.experiments.results_md", description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", type=Path, default=Path("."), help="repository root (default: .)")
    parser.add_argument("--write", action="store_true", help="rewrite the tables from the JSON")
    args = parser.parse_args(argv)
    stale = []
    for path in sorted({t.path for t in TABLES.values()}):
        try:
            new = render_file(args.root, path)
        except (OSError, ValueError) as err:
            print(f"results_md: error: {err}", file=sys.stderr)
            return 2
        except KeyError as err:
            print(f"results_md: error: {path}: a stored results file has no key {err}", file=sys.stderr)
            return 2
        if (args.root / path).read_text() != new:
            stale.append(path)
            if args.write:
                (args.root / path).write_text(new)
    if args.write:
        print(f"rewrote {', '.join(stale) or 'nothing (all tables up to date)'}")
        return 0
    if stale:
        print(f"out of date: {', '.join(stale)}; run python -m irld_ros.experiments.results_md --write", file=sys.stderr)
        return 1
    print("the generated tables of docs/ match the stored results")
    return 0


if __name__ == "__main__":
    sys.exit(main())
