"""Gaussian-process estimation of the unknown field, plus the boundary validation every package shares."""
