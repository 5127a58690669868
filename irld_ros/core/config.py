"""The estimator configuration: one dataclass shared by the CLI flags and the node.

Every field carries its help text and valid range in ``metadata`` so that
``irld-ros`` flags and the node's ``ParameterDescriptor``s are generated from the
same source and never drift.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from .dynamics import PRIOR_KINDS
from .errors import ParameterError
from .maps.thesis import LAND_SLIP
from .planning import BACKUPS, KERNELS

TABULAR_METHODS = ("mle", "ed", "serd")
"""The estimators of tabular logits theta[k, a, o] (thesis Chapter 2)."""
METHODS = TABULAR_METHODS + ("neural",)
"""Values of :attr:`EstimatorConfig.method`: the estimators :func:`~irld_ros.core.estimators.methods.make_estimator` builds."""
UNCERTAINTY_KINDS = ("laplace", "none")
"""Values of :attr:`EstimatorConfig.uncertainty`: the Laplace approximation
(:mod:`irld_ros.core.estimators.uncertainty`), or none."""
IDENTIFIABLE_OUTCOMES = ("intended", "all")
"""Which outcome probabilities ``identifiable_std`` limits (:func:`~irld_ros.core.estimators.uncertainty.rule_std`)."""
DEVICES = ("cpu", "torch-cpu", "cuda")
"""Values of :attr:`EstimatorConfig.device`: the neural method's torch device (torch-cpu is cpu there;
:func:`~irld_ros.core.estimators.neural.nets.resolve_device`) and where ed/serd solve the soft Bellman
and adjoint systems: cpu in numpy, torch-cpu and cuda in torch (:mod:`irld_ros.core.planning_torch`)."""


def setting(
    default: Any,
    help: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    choices: tuple[str, ...] | None = None,
    open_lo: bool = False,
    open_hi: bool = False,
    read_only: bool = False,
    unit: str = "",
) -> Any:
    """A dataclass field whose metadata (help, range, choices, read_only, unit) drives CLI flags,
    ParameterDescriptors and :func:`check_value`."""
    metadata = {
        "help": help,
        "lo": lo,
        "hi": hi,
        "choices": choices,
        "open_lo": open_lo,
        "open_hi": open_hi,
        "read_only": read_only,
        "unit": unit,
    }
    return field(default=default, metadata=metadata)


def settings_info(cls: type, name: str, what: str) -> dict[str, Any]:
    """Metadata plus ``default`` and ``type`` of field ``name`` of a settings dataclass."""
    for f in fields(cls):
        if f.name == name:
            return dict(f.metadata) | {"default": f.default, "type": f.type}
    raise ParameterError(f"unknown {what} {name!r}")


def check_value(name: str, value: Any, info: dict[str, Any]) -> None:
    """Validate one settings value against its field metadata; raise ParameterError with the reason."""
    default = info["default"]
    if info.get("choices") is not None:
        if value not in info["choices"]:
            raise ParameterError(f"{name} must be one of {', '.join(info['choices'])}, got {value!r}")
        return
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ParameterError(f"{name} must be true or false, got {value!r}")
        return
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ParameterError(f"{name} must be a string, got {value!r}")
        return
    is_int = isinstance(default, int)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (is_int and not isinstance(value, int)):
        raise ParameterError(f"{name} must be {'an integer' if is_int else 'a number'}, got {value!r}")
    if not math.isfinite(value):
        raise ParameterError(f"{name} must be finite, got {value!r}")
    lo, hi = info.get("lo"), info.get("hi")
    if lo is not None and (value < lo or (info.get("open_lo") and value == lo)):
        raise ParameterError(f"{name} must be {'>' if info.get('open_lo') else '>='} {lo:g}, got {value!r}")
    if hi is not None and (value > hi or (info.get("open_hi") and value == hi)):
        raise ParameterError(f"{name} must be {'<' if info.get('open_hi') else '<='} {hi:g}, got {value!r}")


@dataclass(frozen=True)
class EstimatorConfig:
    """How dynamics are estimated from demonstrations (thesis Chapter 2 and 3)."""

    method: str = setting(
        "ed", "estimator: mle (counts + prior), ed (thesis 2.2), serd (rewards and dynamics), neural (bilevel IRLD)", choices=METHODS
    )
    beta: float = setting(
        5.0,
        "rationality coefficient beta of the Boltzmann policy (eq. 2.1); > 0; with estimate_beta the start and prior centre of its estimate",
        lo=0.0,
        open_lo=True,
    )
    estimate_beta: bool = setting(
        True,
        "ed: estimate beta jointly with the dynamics (log-normal prior centred on beta, which is also the start); false, and the other methods, use beta as given",
    )
    gamma: float = setting(
        0.9,
        "discount gamma of the soft Bellman equations (eq. 2.8); in (0, 1); with estimate_gamma the start and prior centre of its estimate",
        lo=0.0,
        hi=1.0,
        open_lo=True,
        open_hi=True,
    )
    estimate_gamma: bool = setting(
        True,
        "ed: estimate gamma jointly with the dynamics (logit-normal prior centred on gamma, which is also the start); false, and the other methods, use gamma as given",
    )
    backup: str = setting(
        "lse",
        "soft value backup: boltzmann (2.3), lse = weighted log-sum-exp (2.4), mellowmax (2.5)",
        choices=BACKUPS,
    )
    prior_strength: float = setting(
        0.01,
        "Dirichlet pseudo-counts per (tile type, action) toward the prior mean; >= 0 (0.01: chosen by held-out likelihood, see prior-study)",
        lo=0.0,
    )
    pooling_strength: float = setting(
        1.0,
        "ed/serd: precision of the partial pooling of a tile type's four moves in the relative-outcome frame "
        "(an untaken action borrows from the others); 0 = off",
        lo=0.0,
    )
    prior_kind: str = setting("nominal", "prior mean: nominal (moves as intended with prior_slip) or uniform", choices=PRIOR_KINDS)
    prior_slip: float = setting(LAND_SLIP, "slip factor of the nominal prior mean; in [0, 1]", lo=0.0, hi=1.0)
    population_prior: str = setting(
        "",
        "ed: path of a site's population model (irld-ros population): the robust prior of the tile types it names, "
        "taken per (tile type, action) only where the person's own data favour it (docs/site.md); empty = none",
    )
    vi_tol: float = setting(1e-10, "soft value iteration tolerance (sup-norm distance to the fixed point)", lo=0.0, open_lo=True)
    max_iter: int = setting(500, "maximum optimiser iterations (L-BFGS for mle/ed/serd, outer steps for neural)", lo=1)
    multi_start: bool = setting(
        True,
        "ed: unobserved tile types also start as random and as blocked (cold fits, and warm fits once the data doubled); the highest J wins",
    )
    uncertainty: str = setting("laplace", "per-parameter uncertainty: laplace (observed information) or none", choices=UNCERTAINTY_KINDS)
    identifiable_share: float = setting(
        0.5,
        "a (tile type, action) is identifiable when the data give at least this share of its posterior information (a tile type when its four moves are)",
        lo=0.0,
        hi=1.0,
    )
    identifiable_std: float = setting(
        0.1,
        "a (tile type, action) is identifiable only if the Laplace std of its intended outcome's probability "
        "(identifiable_outcomes) is at most this; in (0, 1], 1 = no limit (0.1: chosen by irld-ros calibrate)",
        lo=0.0,
        hi=1.0,
        open_lo=True,
    )
    pose_noise_identifiable_std: float = setting(
        0.07,
        "identifiable_std of an estimate fitted from noisy poses (the observation model's EM), where it is the smaller: "
        "the loosest limit at which no pose-noise class of irld-ros calibrate's validation seeds has more than 1 of 20 "
        "people with a false claim (at 0.1, up to 4 of 20: pose-only with noise 0.4)",
        lo=0.0,
        hi=1.0,
        open_lo=True,
    )
    identifiable_outcomes: str = setting(
        "intended",
        "which outcome probabilities identifiable_std limits: intended (the action's intended outcome, what the capability map "
        "summarises) or all (every outcome, stricter)",
        choices=IDENTIFIABLE_OUTCOMES,
    )
    reward_prior_std: float = setting(
        5.0, "SERD: standard deviation of the zero-mean Gaussian prior on per-cell rewards", lo=0.0, open_lo=True
    )
    seed: int = setting(0, "random seed (neural networks)", lo=0)
    device: str = setting(
        "cpu",
        "where the solves run: cpu = ed/serd in numpy, neural in torch on the CPU; torch-cpu = ed/serd in torch on CPU tensors "
        "(the GPU path, for tests); cuda = ed/serd soft Bellman and adjoint solves, the Laplace sensitivities' Krylov solves (large maps) "
        "and the neural networks on the GPU",
        choices=DEVICES,
    )
    kernels: str = setting(
        "auto",
        "where ed/serd's soft Bellman backups and Krylov solves run on device cpu: numba = the compiled per-state kernels "
        "(irld_ros.core.kernels), numpy = the numpy reference, auto = numba where it imports, else numpy",
        choices=KERNELS,
    )

    def validate(self) -> EstimatorConfig:
        """Check every field against its range; raise ParameterError naming the first bad one."""
        for f in fields(self):
            check_field(f.name, getattr(self, f.name))
        return self

    def with_updates(self, **changes: Any) -> EstimatorConfig:
        """A validated copy with some fields changed."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ParameterError(f"unknown estimator settings {sorted(unknown)}")
        return replace(self, **changes).validate()

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of the settings (for JSON and snapshots)."""
        return asdict(self)


def field_info(name: str) -> dict[str, Any]:
    """help / lo / hi / choices / default / type of one EstimatorConfig field."""
    return settings_info(EstimatorConfig, name, "estimator setting")


def check_field(name: str, value: Any) -> None:
    """Validate one EstimatorConfig value; raise ParameterError with the reason."""
    check_value(name, value, field_info(name))
