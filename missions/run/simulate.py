"""In-process EC runs with ideal agents: each iteration every agent reaches its point and measures once."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.sampling import sample_uniform
from ecfleet.coverage.validation import ConfigError
from ecfleet.missions.ec.core import (
    ECCore,
    ECSummary,
    IterationLogger,
    LogSink,
    ReferenceFn,
    run_streams,
)
from ecfleet.missions.ec.model import MissionModel, build_model
from ecfleet.missions.ec.reference import best_known
from ecfleet.missions.files.config import MissionSpec, TruthSpec, truth_field


def initial_positions(
    spec: MissionSpec, model: MissionModel, rng: np.random.Generator
) -> NDArray[np.float64]:
    """``vehicles.starts`` if given, else uniform random points in the domain (the paper's choice), (N, 2)."""
    if spec.vehicles.starts:
        return np.asarray(spec.vehicles.starts, dtype=np.float64)
    return sample_uniform(model.domain, spec.vehicles.count, rng)


def require_truth(spec: MissionSpec) -> TruthSpec:
    """The [truth] table a simulation measures; one-line ConfigError (exit 2) without one."""
    if spec.truth is None:
        raise ConfigError(
            spec.source, "truth", "is missing; a simulation needs a [truth] field to measure"
        )
    return spec.truth


def run_simulation(
    spec: MissionSpec,
    rng: np.random.Generator,
    *,
    estimator_kind: str | None = None,
    log: LogSink | None = None,
    reference: ReferenceFn | None = best_known,
) -> ECSummary:
    """Run the EC algorithm (paper, Algorithm EC) with ideal agents against ``spec.truth``.

    Each iteration: every agent measures the true field at its position with Gaussian
    noise, the EC core updates the estimate and plans, the agents are at their targets
    at the next iteration. Stops when Phase II converges or after ``planner.max_iterations``.
    Mission time advances one second per iteration in the log.

    Parameters
    ----------
    spec : MissionSpec
        Must have a [truth] table.
    rng : numpy.random.Generator
        The only randomness, split by :func:`~ecfleet.missions.ec.core.run_streams`: a seed
        reproduces a run bit for bit, and gives the planner the same stream as
        ``ecfleet mission run`` with that seed.
    estimator_kind : str, optional
        Overrides the spec's estimator.
    log : MissionLog, optional
        Receives every iteration (see :class:`~ecfleet.missions.ec.core.IterationLogger`).
    reference : callable or None
        Best-known coverage for the cost ratio; None skips it (the ratio is then None).
    """
    truth = require_truth(spec)
    model = build_model(spec, estimator_kind)
    streams = run_streams(rng)
    field = truth_field(truth)
    core = ECCore(model)
    logger = IterationLogger(log, model) if log is not None else None
    vehicles = spec.vehicle_ids
    x = initial_positions(spec, model, streams.starts)
    for _ in range(spec.planner.max_iterations):
        values = field(x) + truth.noise_std * streams.sensor.standard_normal(x.shape[0])
        plan, record = core.iterate(x, vehicles, x, values, streams.planner)
        if logger is not None:
            logger.record(
                float(plan.k),
                record,
                zip(vehicles, x, values, strict=True),
                reassigned=plan.reassigned,
            )
        if plan.complete:
            break
        core.travelled(x, plan.targets)
        x = plan.targets
    return core.summary(x, spec.truth, reference)
