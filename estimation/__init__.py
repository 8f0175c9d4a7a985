"""Gaussian-process estimation of the unknown field: posterior mean and variance on a grid."""
