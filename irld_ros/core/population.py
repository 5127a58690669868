"""A site's population model of the outcome probabilities, and its use as a robust prior.

Population model (:func:`fit_population`).  For tile type n (by name) and action a, the
identified estimates ``p_i = p[n, a]`` (O,) of N people are modelled as a mixture of
Dirichlets, ``p ~ sum_j w_j Dir(s_j m_j)``, fitted by EM whose M-step matches moments:
``m_j`` is the component's mean and its concentration comes from its spread,

    s_j = sum_o m_o (1 - m_o) / sum_o (Var_j(p_o) - noise_o) - 1,      (Dirichlet moments)

``noise_o`` the mean of the people's own squared Laplace std (the part of the spread that
is estimation error, not people differing), ``s_j`` kept in [CONCENTRATION_MIN,
CONCENTRATION_MAX].  One to MAX_COMPONENTS components, chosen by BIC on the estimates
(floored at PROB_FLOOR).  So the prior's strength is the population's spread: a site whose
people differ on a tile type gives a weak prior there, one whose people agree a strong one.
The model holds the components and how many people each (tile type, action) came from,
never a person's estimate.

Robust prior (:func:`population_posterior`).  For a (tile type, action) row ``p`` the
model covers, the prior is the two-part mixture

    w Pop(p) + (1 - w) Broad(p),       w = POPULATION_WEIGHT,

Broad the estimator's own Dirichlet (``IRLDProblem.prior``).  The person's own evidence
about the row is its log-likelihood ``l(p) = L_pi + L_T`` (eq. 2.10, no prior terms) at the
flat fit with that row set to p and every other row held; the Bayes factor of the
person's data for the population is

    B = E_Pop[e^l] / E_Broad[e^l]

(Monte Carlo: POPULATION_SAMPLES draws per component, RETRY_FACTOR times as many where
their importance weights are degenerate; the broad side by defensive importance sampling
from ``(Broad + Dir(1 + PROPOSAL_COUNTS p_flat)) / 2``, so data the broad prior rarely
samples are not missed), and the posterior probability of the population part
``w B / (w B + 1 - w)``.  A row takes the population part only where

* the person took the action on that tile type at least once (outcomes of their own), and
* that probability is at least CLAIM_PROBABILITY and the population draws' effective
  number is at least MIN_EFFECTIVE_DRAWS;

its probabilities are then the population posterior's mean, its std the posterior std, and
its flag the one rule (:func:`~.estimators.uncertainty.identifiability`) on that std and on
the information share of the person's own data (the flat fit's).  Every other row keeps the
flat fit, value and flag.  So data against the crowd fall back on the broad prior; a row the
data never touch stays exactly as without a population; and a tile type the person avoids
(never entered: only their behaviour speaks for it) is never claimed from the crowd, since
a person who has not yet crossed what most people avoid behaves, for a few episodes, as
though they could not (with the behaviour's likelihood ratio alone, a pit-crosser of the
harness was claimed stuck at 2-9 episodes, docs/site.md).  Rows the flat fit identifies
keep it.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import gammaln, logsumexp

from .demos import Transitions
from .dynamics import logits_from_probs
from .errors import ParameterError
from .estimators.base import Estimate, IRLDProblem
from .estimators.ed import direct_counts
from .estimators.latent import make_objective, sufficient_stats
from .estimators.uncertainty import N_MOVES, identifiability, rule_std
from .gridworld import ACTIONS, N_OUTCOMES

PROB_FLOOR = 1e-3
"""Probabilities are moved this far from 0 (``(p + f) / (1 + O f)``) before a Dirichlet density is read."""
CONCENTRATION_MIN = 2.0
CONCENTRATION_MAX = 100.0
"""A component's concentration s (pseudo-counts) stays in [CONCENTRATION_MIN, CONCENTRATION_MAX]:
people who agree exactly say no more than 100 observations of the row would."""
MAX_COMPONENTS = 2
MIN_PEOPLE = 3
"""A (tile type, action) needs this many people's identified estimates (per component too)."""
EM_ITERATIONS = 100
POPULATION_WEIGHT = 0.5
"""Prior weight w of the population part of the robust prior (the rest is the broad prior)."""
CLAIM_PROBABILITY = 0.95
"""A row takes the population part when its posterior probability is at least this (B >= 19 at w = 0.5)."""
POPULATION_SAMPLES = 24
BROAD_SAMPLES = 48
PROPOSAL_COUNTS = 20.0
MIN_EFFECTIVE_DRAWS = 4.0
RETRY_FACTOR = 8
FORMAT = "irld-population-1"


@dataclass(frozen=True)
class Component:
    """One Dirichlet of a population mixture: weight, mean (O,), concentration s."""

    weight: float
    mean: np.ndarray
    concentration: float

    @property
    def alpha(self) -> np.ndarray:
        """Dirichlet parameters ``s * m``."""
        return self.concentration * self.mean


@dataclass(frozen=True)
class PopulationRow:
    """The population model of one (tile type, action): its components and how many people."""

    people: int
    components: tuple[Component, ...]


@dataclass(frozen=True)
class PopulationModel:
    """Per tile type name and action name, a :class:`PopulationRow`; ``people``: estimates read."""

    people: int
    rows: Mapping[str, Mapping[str, PopulationRow]]

    def covered(self, tile_names: Sequence[str]) -> dict[tuple[int, int], PopulationRow]:
        """``{(k, a): row}`` of the rows the model holds for a map's tile types (matched by name)."""
        out = {}
        for k, name in enumerate(tile_names):
            for a, action in enumerate(ACTIONS):
                row = self.rows.get(name, {}).get(action)
                if row is not None:
                    out[(k, a)] = row
        return out

    def to_dict(self) -> dict[str, Any]:
        """The YAML-ready model (no per-person data)."""
        return {
            "format": FORMAT,
            "people": int(self.people),
            "outcomes": list(ACTIONS),
            "tile_types": {
                name: {
                    action: {
                        "people": int(row.people),
                        "components": [
                            {"weight": float(c.weight), "mean": [float(x) for x in c.mean], "concentration": float(c.concentration)}
                            for c in row.components
                        ],
                    }
                    for action, row in actions.items()
                }
                for name, actions in self.rows.items()
            },
        }

    @staticmethod
    def from_dict(d: Any, where: str = "population model") -> PopulationModel:
        """The model of :meth:`to_dict`; ParameterError naming what is wrong."""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ParameterError(f"{where} is not a population model (format {FORMAT!r})")
        rows: dict[str, dict[str, PopulationRow]] = {}
        try:
            for name, actions in dict(d["tile_types"]).items():
                for action, row in dict(actions).items():
                    if action not in ACTIONS:
                        raise ParameterError(f"{where}: tile type {name!r} has unknown action {action!r}")
                    comps = tuple(
                        Component(float(c["weight"]), np.asarray(c["mean"], dtype=np.float64), float(c["concentration"]))
                        for c in row["components"]
                    )
                    if not comps or any(c.mean.shape != (N_OUTCOMES,) or not 0 < c.weight <= 1 or c.concentration <= 0 for c in comps):
                        raise ParameterError(f"{where}: {name}/{action} needs components of weight in (0, 1], 5 means, concentration > 0")
                    rows.setdefault(str(name), {})[str(action)] = PopulationRow(int(row["people"]), comps)
            return PopulationModel(int(d["people"]), rows)
        except (KeyError, TypeError, ValueError) as exc:
            raise ParameterError(f"{where} is damaged: {exc}") from None


def save_population(model: PopulationModel, path: str | Path) -> Path:
    """Write the model as YAML."""
    import yaml

    path = Path(path)
    path.write_text(yaml.safe_dump(model.to_dict(), sort_keys=False))
    return path


def load_population(path: str | Path) -> PopulationModel:
    """Read a population YAML (:func:`save_population`); ParameterError if it is not one.
    The file is read again only when its modification time or size changed."""
    try:
        st = Path(path).stat()
    except OSError as exc:
        raise ParameterError(f"cannot read population model {str(path)!r}: {exc.strerror}") from None
    return _load(str(path), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=8)
def _load(path: str, mtime_ns: int, size: int) -> PopulationModel:
    import yaml

    try:
        text = Path(path).read_text()
        d = yaml.safe_load(text)
    except OSError as exc:
        raise ParameterError(f"cannot read population model {path!r}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ParameterError(f"population model {path!r} is not YAML: {exc}") from None
    return PopulationModel.from_dict(d, f"population model {path!r}")


def floored(p: np.ndarray) -> np.ndarray:
    """``(p + PROB_FLOOR) / (1 + O PROB_FLOOR)`` along the last axis."""
    return (np.asarray(p, dtype=np.float64) + PROB_FLOOR) / (1.0 + p.shape[-1] * PROB_FLOOR)


def dirichlet_logpdf(p: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """``log Dir(p; alpha)`` of rows ``p`` (N, O) (strictly positive), alpha (O,); (N,)."""
    return gammaln(alpha.sum()) - gammaln(alpha).sum() + np.log(p) @ (alpha - 1.0)


def moment_component(p: np.ndarray, noise: np.ndarray, r: np.ndarray) -> Component:
    """The component of the estimates ``p`` (N, O) with responsibilities ``r`` (N,) by
    moments (module docstring), weight ``mean(r)``."""
    total = float(r.sum())
    m = floored((r @ p) / total)
    var = (r @ (p - m) ** 2) / total - (r @ noise) / total
    spread = float(np.sum(np.maximum(var, 0.0)))
    s = float(np.sum(m * (1.0 - m)) / spread - 1.0) if spread > 0 else CONCENTRATION_MAX
    return Component(total / p.shape[0], m, float(np.clip(s, CONCENTRATION_MIN, CONCENTRATION_MAX)))


def mixture_log_likelihood(p: np.ndarray, comps: Sequence[Component]) -> tuple[float, np.ndarray]:
    """Log-likelihood of the floored estimates under a mixture, and the responsibilities (N, J)."""
    logs = np.stack([np.log(c.weight) + dirichlet_logpdf(floored(p), c.alpha) for c in comps], axis=1)
    total = logsumexp(logs, axis=1)
    return float(total.sum()), np.exp(logs - total[:, None])


def fit_mixture(p: np.ndarray, noise: np.ndarray, n_components: int) -> tuple[tuple[Component, ...], float] | None:
    """EM for an ``n_components`` Dirichlet mixture (moment M-steps), started by splitting
    the estimates at the widest gap along their principal direction; None where a component
    would hold fewer than MIN_PEOPLE."""
    N = p.shape[0]
    if n_components == 1:
        comps: tuple[Component, ...] = (moment_component(p, noise, np.ones(N)),)
        return comps, mixture_log_likelihood(p, comps)[0]
    centred = p - p.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    order = np.argsort(centred @ axis)
    gaps = np.diff((centred @ axis)[order])
    cuts = np.argsort(gaps)[::-1][: n_components - 1] + 1
    labels = np.zeros(N, dtype=np.int64)
    for cut in np.sort(cuts):
        labels[order[cut:]] += 1
    r = np.eye(n_components)[labels]
    for _ in range(EM_ITERATIONS):
        if np.any(r.sum(axis=0) < MIN_PEOPLE):
            return None
        comps = tuple(moment_component(p, noise, r[:, j]) for j in range(n_components))
        _, r_new = mixture_log_likelihood(p, comps)
        if np.allclose(r_new, r, atol=1e-9):
            break
        r = r_new
    if np.any(r.sum(axis=0) < MIN_PEOPLE):
        return None
    return comps, mixture_log_likelihood(p, comps)[0]


def fit_row(p: np.ndarray, noise: np.ndarray) -> PopulationRow:
    """The mixture of 1..MAX_COMPONENTS components of least BIC (``(O + 1) J - 1`` parameters)."""
    N = p.shape[0]
    best: tuple[float, tuple[Component, ...]] | None = None
    for J in range(1, MAX_COMPONENTS + 1):
        fit = fit_mixture(p, noise, J)
        if fit is None:
            continue
        bic = -2.0 * fit[1] + ((N_OUTCOMES + 1) * J - 1) * np.log(N)
        if best is None or bic < best[0]:
            best = (bic, fit[0])
    assert best is not None
    return PopulationRow(N, best[1])


@dataclass(frozen=True)
class PersonSummary:
    """What a population is fitted from, per person: tile type names, probabilities and
    their std (K, A, O), and which (tile type, action) the person's fit identified (K, A)."""

    tile_names: tuple[str, ...]
    probs: np.ndarray
    prob_std: np.ndarray
    identified: np.ndarray


def fit_population(people: Sequence[PersonSummary]) -> PopulationModel:
    """The population model of the people's identified (tile type, action) pairs (module
    docstring); a pair with fewer than MIN_PEOPLE identified estimates is left out."""
    samples: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
    for person in people:
        for k, name in enumerate(person.tile_names):
            for a, action in enumerate(ACTIONS):
                if person.identified[k, a]:
                    std = np.where(np.isfinite(person.prob_std[k, a]), person.prob_std[k, a], 0.0)
                    samples.setdefault((name, action), []).append((person.probs[k, a], std**2))
    rows: dict[str, dict[str, PopulationRow]] = {}
    for (name, action), items in samples.items():
        if len(items) >= MIN_PEOPLE:
            p = np.stack([x for x, _ in items])
            noise = np.stack([v for _, v in items])
            rows.setdefault(name, {})[action] = fit_row(p, noise)
    return PopulationModel(len(people), rows)


@dataclass(frozen=True)
class RowPosterior:
    """The robust prior's posterior of one row: the Bayes factor B, the population part's
    posterior probability, the population part's posterior mean and std (O,) (None where its
    draws' importance weights are degenerate)."""

    bayes_factor: float
    probability: float
    mean: np.ndarray | None
    std: np.ndarray | None


def population_draws(
    loglik: Callable[[np.ndarray], np.ndarray], row: PopulationRow, rng: np.random.Generator, n: int
) -> tuple[float, np.ndarray, np.ndarray]:
    """``n`` draws per component of the population part: ``(log E_Pop[e^l], draws (J n, O),
    their self-normalised importance weights (J n,))``."""
    draws, log_w = [], []
    for c in row.components:
        draws.append(np.maximum(rng.dirichlet(np.maximum(c.alpha, 1e-3), n), 1e-300))
        log_w.append(np.full(n, np.log(c.weight / n)))
    pop, pop_w = np.concatenate(draws), np.concatenate(log_w)
    weighted = pop_w + loglik(pop)
    log_pop = float(logsumexp(weighted))
    return log_pop, pop, np.exp(weighted - log_pop)


def row_posterior(
    loglik: Callable[[np.ndarray], np.ndarray],
    row: PopulationRow,
    broad_alpha: np.ndarray,
    p_flat: np.ndarray,
    rng: np.random.Generator,
) -> RowPosterior:
    """The robust prior's posterior of one row (module docstring); ``loglik(P)`` is the
    person's log-likelihood (up to a constant) of each candidate row of ``P`` (N, O).  Where
    the population draws' effective size is below MIN_EFFECTIVE_DRAWS, RETRY_FACTOR times as
    many are drawn once."""
    log_pop, pop, v = population_draws(loglik, row, rng, POPULATION_SAMPLES)
    if 1.0 / float(np.sum(v**2)) < MIN_EFFECTIVE_DRAWS:
        log_pop, pop, v = population_draws(loglik, row, rng, POPULATION_SAMPLES * RETRY_FACTOR)
    proposal = 1.0 + PROPOSAL_COUNTS * np.asarray(p_flat, dtype=np.float64)
    half = BROAD_SAMPLES // 2
    broad = np.maximum(np.concatenate([rng.dirichlet(broad_alpha, half), rng.dirichlet(proposal, BROAD_SAMPLES - half)]), 1e-300)
    log_q = np.logaddexp(dirichlet_logpdf(broad, broad_alpha), dirichlet_logpdf(broad, proposal)) - np.log(2.0)
    log_broad = logsumexp(loglik(broad) + dirichlet_logpdf(broad, broad_alpha) - log_q) - np.log(BROAD_SAMPLES)
    log_b = float(log_pop - log_broad)
    odds = np.log(POPULATION_WEIGHT / (1.0 - POPULATION_WEIGHT)) + log_b
    probability = float(1.0 / (1.0 + np.exp(-odds))) if odds > -700 else 0.0
    bayes = float(np.exp(min(log_b, 700.0)))
    if 1.0 / float(np.sum(v**2)) < MIN_EFFECTIVE_DRAWS:
        return RowPosterior(bayes, probability, None, None)
    mean = v @ pop
    return RowPosterior(bayes, probability, mean, np.sqrt(np.maximum(v @ (pop - mean) ** 2, 0.0)))


def row_posteriors(
    problem: IRLDProblem, estimate: Estimate, data: Transitions, model: PopulationModel
) -> dict[tuple[int, int], RowPosterior]:
    """:func:`row_posterior` of every row the model covers, the flat fit ``estimate`` (of
    ``data`` on ``problem``) does not identify and the person took at least once (a
    transition with the action observed); none without Laplace uncertainty."""
    covered = model.covered(problem.tile_map.tile_names)
    flags = np.asarray(estimate.action_identifiable, dtype=bool)
    stats = sufficient_stats(problem.tile_map, data)
    counts = direct_counts(problem, stats)
    todo = [(k, a) for (k, a) in covered if not flags[k, a] and counts[k, a] > 0]
    if not todo or not np.isfinite(estimate.prob_std).any():
        return {}
    fitted = IRLDProblem.create(problem.tile_map, estimate.fitted_config(problem.config).with_updates(uncertainty="none"))
    objective = make_objective(fitted, stats)
    objective(estimate.theta, need_grad=False)
    out = {}
    for k, a in todo:

        def loglik(P: np.ndarray, k: int = k, a: int = a) -> np.ndarray:
            values = np.empty(P.shape[0])
            for i, p in enumerate(P):
                theta = np.array(estimate.theta, dtype=np.float64, copy=True)
                theta[k, a] = logits_from_probs(p)
                terms = objective(theta, need_grad=False, update_warm_start=False).terms
                values[i] = terms["action"] + terms["transition"]
            return values

        broad_alpha = 1.0 + problem.prior.strength * problem.prior.mean[k, a]
        out[(k, a)] = row_posterior(loglik, covered[(k, a)], broad_alpha, estimate.probs[k, a], np.random.default_rng([k, a]))
    return out


def with_population(
    problem: IRLDProblem,
    estimate: Estimate,
    posteriors: Mapping[tuple[int, int], RowPosterior],
    claim_probability: float = CLAIM_PROBABILITY,
) -> Estimate:
    """The flat fit ``estimate`` with each row whose population part has posterior
    probability >= ``claim_probability`` (:func:`row_posteriors`) taken from the population
    (module docstring): its probabilities and std, and its flag by the one rule on them and
    the flat fit's information share.  ``extra["population"]`` holds the rows taken and each
    covered row's Bayes factor (-1 where not computed), ``extra["flat_estimate"]`` the flat
    fit (the warm start of the next fit)."""
    flags = np.asarray(estimate.action_identifiable, dtype=bool)
    K, A = flags.shape
    bayes = np.full((K, A), -1.0)
    taken = np.zeros((K, A), dtype=bool)
    probs = np.array(estimate.probs, dtype=np.float64, copy=True)
    prob_std = np.array(estimate.prob_std, dtype=np.float64, copy=True)
    for (k, a), post in posteriors.items():
        bayes[k, a] = post.bayes_factor
        if post.probability >= claim_probability and post.mean is not None and post.std is not None:
            taken[k, a] = True
            probs[k, a], prob_std[k, a] = post.mean, post.std
    c = problem.config
    rule = identifiability(
        np.asarray(estimate.action_information_share, dtype=np.float64),
        c.identifiable_share,
        limited_std=rule_std(prob_std, c.identifiable_outcomes),
        std_limit=c.identifiable_std,
        ambiguous=~taken,
    )
    actions = rule.actions | flags
    theta = np.where(taken[:, :, None], logits_from_probs(probs), estimate.theta)
    vi = problem.solve(probs, R=estimate.reward, Q0=estimate.Q) if taken.any() else None
    return replace(
        estimate,
        theta=theta,
        probs=probs,
        prob_std=prob_std,
        identifiable=actions[:, :N_MOVES].all(axis=1),
        action_identifiable=actions,
        Q=estimate.Q if vi is None else vi.Q,
        V=estimate.V if vi is None else vi.V,
        pi=estimate.pi if vi is None else vi.pi,
        extra=estimate.extra | {"population": {"taken": taken.tolist(), "bayes_factor": bayes.tolist()}, "flat_estimate": estimate},
    )


def population_posterior(problem: IRLDProblem, estimate: Estimate, data: Transitions, model: PopulationModel) -> Estimate:
    """The estimate under the robust population prior (module docstring) from the flat fit
    ``estimate`` of ``data`` on ``problem``: :func:`with_population` of :func:`row_posteriors`."""
    return with_population(problem, estimate, row_posteriors(problem, estimate, data, model))
