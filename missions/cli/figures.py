"""One way to print the flight figures of a summary (mission time, separation, GP prior)."""

from __future__ import annotations


def prior_text(prior: dict[str, float]) -> str:
    """``variance 91.2, width 412 m^2, noise 0.26, mean 1.9``: the prior in use (learned or given)."""
    if not prior:
        return "-"
    return (
        f"variance {prior['kernel_variance']:.3g}, width {prior['kernel_width']:.3g} m^2, "
        f"noise {prior['noise_variance']:.3g}, mean {prior['prior_mean']:.3g}"
    )


def seconds_text(value: float | None) -> str:
    return "(not reached)" if value is None else f"{value:.1f} s (first EC step to final formation)"


def metres_text(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f} m (two vehicles at one altitude)"
