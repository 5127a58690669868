"""Neural IRLD (thesis Chapters 3-4): the bilevel method (``method: neural``).

- :mod:`.bilevel`: :class:`~.bilevel.NeuralEstimator`, Q always soft-optimal under T_theta;
- :mod:`.nets`: the networks (torch), :mod:`.data`: per-state likelihood terms;
- :mod:`.names`: algorithm names, importable without torch.

Submodules import torch; this package does not, so the names load without it.
"""
