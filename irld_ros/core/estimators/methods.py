"""The estimator of each method name (``EstimatorConfig.method``, :data:`~irld_ros.core.config.METHODS`).

Above every estimator module: :mod:`.mle`, :mod:`.ed` and :mod:`.serd` import
:mod:`.base`, and this module imports them.  The neural method is imported when asked
for, since it needs torch.
"""

from __future__ import annotations

from ..config import METHODS
from ..errors import ParameterError
from .base import Estimator
from .ed import EDEstimator
from .mle import MLEEstimator
from .serd import SERDEstimator


def make_estimator(method: str) -> Estimator:
    """The estimator for a method name, one of :data:`~irld_ros.core.config.METHODS`."""
    if method == "mle":
        return MLEEstimator()
    if method == "ed":
        return EDEstimator()
    if method == "serd":
        return SERDEstimator()
    if method == "neural":
        try:
            from .neural.bilevel import NeuralEstimator  # torch
        except ImportError as exc:
            raise ParameterError(f"method 'neural' is not available: {exc}") from None
        return NeuralEstimator()
    raise ParameterError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
