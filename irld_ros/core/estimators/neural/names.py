"""Names of the neural IRLD algorithms and devices, importable without torch (for CLI start-up)."""

from __future__ import annotations

DEVICES = ("cpu", "torch-cpu", "cuda")
"""``EstimatorConfig.device``: the neural method's torch device (torch-cpu is cpu there; :func:`.nets.resolve_device`)
and where ed/serd solve the soft Bellman and adjoint systems: cpu in numpy, torch-cpu and cuda in torch
(:mod:`irld_ros.core.planning_torch`)."""

THESIS_ALGORITHMS = ("A.0", "A.1", "A.2", "B.0", "B.1", "B.LQ", "BR_theta")
"""The thesis's Chapter 4 algorithms (plus BR_theta alone, Fig. 4.9)."""

FAULT_LINE_ALGORITHMS = ("mle", "ed") + THESIS_ALGORITHMS[:-1] + ("bilevel",)
"""What ``irld-ros fault-lines`` runs side by side by default."""

CHAPTER4_PRIOR_STRENGTH = 1.0
"""Dirichlet pseudo-counts of the stored Chapter 4 results (``irld-ros fault-lines``)."""
