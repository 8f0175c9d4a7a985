"""`ecfleet simulate --log`: write an in-process EC run to an MCAP mission log."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ecfleet.coverage.polygons import voronoi_cells
from ecfleet.fleet.gcs.records import FleetEvent
from ecfleet.missions.config import MissionSpec
from ecfleet.missions.setup import MissionModel
from ecfleet.missions.simulate import IterationData, SimulationResult, run_simulation


def logged_simulation(
    spec: MissionSpec,
    rng: np.random.Generator,
    path: str | Path,
    *,
    estimator_kind: str | None = None,
    seed: int | None = None,
) -> SimulationResult:
    """Run :func:`~ecfleet.missions.simulate.run_simulation` and log every iteration.

    Mission time advances one second per EC iteration. The log holds the measurements
    the estimator used, per-iteration statistics, the posterior grid every
    ``log.estimate_interval`` iterations (and at the first and last), the Voronoi
    partition and phase events, plus the config (with the estimator actually used)
    and the final summary.
    """
    from ecfleet.logs.writer import MissionLog

    config = spec.to_dict()
    if estimator_kind:
        config["estimator"]["kind"] = estimator_kind
    config["run"] = {"kind": "simulate", "seed": seed}
    vehicles = spec.vehicle_ids
    interval = int(spec.log.get("estimate_interval", 1))
    with MissionLog(path, config, start_time_ns=time.time_ns()) as log:
        last_phase = [1]

        def observer(model: MissionModel, it: IterationData) -> None:
            t, plan = float(it.k), it.plan
            for vid, point, value in zip(vehicles, it.positions, it.values, strict=True):
                log.measurement(t, it.k, vid, point, float(value))
            if plan.phase != last_phase[0]:
                last_phase[0] = plan.phase
                log.event(
                    FleetEvent(
                        t,
                        "info",
                        "phase",
                        f"phase II started at iteration {it.k} (a = {plan.a:.3f})",
                    )
                )
            log.iteration(
                t,
                k=it.k,
                phase=plan.phase,
                a=plan.a,
                max_variance=plan.max_variance,
                mean_variance=plan.mean_variance,
                min_variance=plan.min_variance,
                estimated_cost=plan.estimated_cost,
                vehicles=vehicles,
                positions=it.positions,
                targets=plan.targets,
                measurements=model.estimator.n_measurements_,
            )
            if it.k == 1 or it.k % interval == 0 or plan.complete:
                log.estimate(t, it.k, model.grid, model.estimator.mean_, model.estimator.variance_)
            log.partition(t, it.k, vehicles, voronoi_cells(model.domain, it.positions))
            if plan.complete:
                log.event(
                    FleetEvent(t, "info", "complete", f"phase II converged at iteration {it.k}")
                )

        result = run_simulation(spec, rng, estimator_kind=estimator_kind, observer=observer)
        log.summary(result.summary())
    return result
