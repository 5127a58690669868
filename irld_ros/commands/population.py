"""``irld-ros population``: fit a site's population model from its people's estimates (docs/site.md).

Each input is a person's estimate: a node's state directory or its ``estimate.json``, a
result JSON of ``irld-ros estimate``, or a bag (fitted first, on Dask, with the node's
defaults).  Only the (tile type, action) pairs each person's fit identified contribute;
estimates fitted with a population prior are refused (a population is fitted from people's
own evidence).  The model file holds no per-person data.
"""

from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import ParameterError
from ..core.gridworld import ACTIONS
from ..core.population import PersonSummary, fit_population, save_population
from .flags import InputPath, OutputPath, add_fleet_flags

SNAPSHOT = "estimate.json"


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``population`` subcommand."""
    p = sub.add_parser(
        "population", help="fit a site's population model (the prior of new people) from estimates or bags", description=__doc__
    )
    p.add_argument(
        "inputs",
        nargs="+",
        metavar="ESTIMATE_OR_BAG",
        type=InputPath("estimate or bag"),
        help="a state directory or its estimate.json, an irld-ros estimate result JSON, or a bag (directory or .mcap)",
    )
    p.add_argument("--out", type=OutputPath("population model", is_file=True), required=True, help="population model YAML to write")
    add_fleet_flags(p)
    p.set_defaults(func=run)


def is_bag(path: Path) -> bool:
    """A bag: an .mcap file or a directory with metadata.yaml and no estimate.json."""
    return path.suffix == ".mcap" or (path.is_dir() and (path / "metadata.yaml").exists() and not (path / SNAPSHOT).exists())


def summary_of(d: dict[str, Any], where: str) -> PersonSummary:
    """A person's summary from a node snapshot or an ``irld-ros estimate`` result (``d``, read from ``where``)."""
    config = d.get("config") or {}
    if config.get("population_prior"):
        raise ParameterError(f"{where} was fitted with a population prior; a population is fitted from people's own evidence only")
    try:
        if "estimate" in d:
            est = d["estimate"]
            names = tuple(est["tile_names"])
            probs = np.asarray(est["theta_probs"], dtype=np.float64)
            ident = np.array([[bool(est["action_identifiable"][n][a]) for a in ACTIONS] for n in names])
        else:
            from ..node.persistence.snapshot import snapshot_digest

            if "sha256" in d and d["sha256"] != snapshot_digest(d):
                raise ParameterError(f"{where} fails its checksum")
            names = tuple(d["tile_names"])
            probs = np.asarray(d["probs"], dtype=np.float64)
            ident = np.asarray(d["action_identifiable"], dtype=bool)
        std = np.asarray((d["estimate"] if "estimate" in d else d)["prob_std"], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise ParameterError(f"{where} is not an estimate (a node's estimate.json or an irld-ros estimate result): {exc}") from None
    if probs.shape != (len(names), len(ACTIONS), len(ACTIONS)) or std.shape != probs.shape or ident.shape != probs.shape[:2]:
        raise ParameterError(f"{where}: estimate arrays do not match its {len(names)} tile types")
    return PersonSummary(names, probs, np.where(std < 0, np.nan, std), ident)


def read_summary(path: Path) -> PersonSummary:
    """The summary of an estimate file or a state directory's ``estimate.json``."""
    file = path / SNAPSHOT if path.is_dir() else path
    try:
        d = json.loads(file.read_text())
    except OSError as exc:
        raise ParameterError(f"cannot read {str(file)!r}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ParameterError(f"{str(file)!r} is not JSON: {exc}") from None
    return summary_of(d, repr(str(file)))


def fit_bags(bags: list[Path], args: argparse.Namespace) -> list[PersonSummary]:
    """The bags' estimates with the node's defaults, on Dask (:func:`~irld_ros.commands.estimate.estimate_task`)."""
    from ..core.errors import IRLDError
    from ..core.pairing import PairingSettings
    from ..experiments.fleet import fleet_map
    from .estimate import estimate_task

    options = {
        "method": "ed",
        "tile_map": None,
        "beta": None,
        "gamma": None,
        "backup": None,
        "prior_strength": None,
        "uncertainty": None,
        "pairing": PairingSettings(),
        "pose_noise_std": 0.0,
    }
    fleet = fleet_map(
        functools.partial(estimate_task, options=options),
        [(bag.absolute(), None) for bag in bags],
        scheduler=args.scheduler,
        workers=args.workers,
        desc="population bags",
        label=lambda task: str(task[0]),
    )
    if fleet.failures:
        raise IRLDError(f"{len(fleet.failures)} of {len(bags)} bags failed: {', '.join(str(f.task[0]) for f in fleet.failures)}")
    return [summary_of(result, repr(str(bag))) for bag, result in zip(bags, fleet.results)]


def run(args: argparse.Namespace) -> int:
    """Read (or fit) every input, fit the population, write the YAML and print its rows."""
    bags = [p for p in args.inputs if is_bag(p)]
    people = [read_summary(p) for p in args.inputs if not is_bag(p)]
    if bags:
        people += fit_bags(bags, args)
    model = fit_population(people)
    if not model.rows:
        raise ParameterError(f"no (tile type, action) was identified in at least 3 of the {len(people)} estimates; nothing to fit")
    save_population(model, args.out)
    for name, actions in model.rows.items():
        for action, row in actions.items():
            a = ACTIONS.index(action)
            parts = ", ".join(f"w {c.weight:.2f} P(intended) {c.mean[a]:.2f} s {c.concentration:.0f}" for c in row.components)
            print(f"{name:>12} {action:>5}: {row.people:3d} people, {parts}")
    print(f"wrote {args.out} from {len(people)} estimates")
    return 0
