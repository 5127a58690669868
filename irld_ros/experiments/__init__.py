"""Experiment harnesses and figures reproducing and extending the thesis."""
