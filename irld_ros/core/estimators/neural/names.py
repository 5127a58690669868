"""Names of the neural IRLD algorithms, importable without torch (for CLI start-up)."""

from __future__ import annotations

THESIS_ALGORITHMS = ("A.0", "A.1", "A.2", "B.0", "B.1", "B.LQ", "BR_theta")
"""The thesis's Chapter 4 algorithms (plus BR_theta alone, Fig. 4.9)."""

FAULT_LINE_ALGORITHMS = ("mle", "ed") + THESIS_ALGORITHMS[:-1] + ("bilevel",)
"""What ``irld-ros fault-lines`` runs side by side by default."""

CHAPTER4_PRIOR_STRENGTH = 1.0
"""Dirichlet pseudo-counts of the stored Chapter 4 results (``irld-ros fault-lines``)."""
