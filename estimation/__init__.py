"""Gaussian-process estimation of the unknown field: estimators, kernels, the marginal likelihood and the learned prior."""
