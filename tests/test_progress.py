"""The progress line: mission time and the GP prior in use beside the iteration's figures."""

from __future__ import annotations

import io

from ecfleet.missions.run.progress import Progress


def test_the_line_shows_mission_time_and_the_prior_when_known() -> None:
    out = io.StringIO()
    progress = Progress(out)
    figures = {
        "k": 12,
        "phase": 1,
        "a": 0.5,
        "max_variance": 0.25,
        "estimated_cost": 3.0,
        "healthy": 8,
        "total": 8,
        "readings": 640,
    }
    progress.iteration(**figures)
    prior = {
        "kernel_variance": 26.7,
        "kernel_width": 777.0,
        "noise_variance": 0.2,
        "prior_mean": 2.5,
    }
    progress.iteration(**figures, mission_time=21.25, prior=prior)
    first, second = out.getvalue().splitlines()
    assert " t=" not in first and "lam" not in first
    assert " t=  21.2 s" in second and "lam 26.7 w 777" in second
    assert second.startswith("k=  12") and "readings 640" in second
