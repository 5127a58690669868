"""Estimators sharing one interface: ``fit(problem, data, warm_start) -> Estimate``."""

from .base import Estimate, Estimator, IRLDProblem, SufficientStats
from .methods import make_estimator

__all__ = ["Estimate", "Estimator", "IRLDProblem", "SufficientStats", "make_estimator"]
