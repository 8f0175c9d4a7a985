"""Gaussian-process estimation of the unknown field.

Estimators, kernels, the marginal likelihood and the learned prior.
"""
