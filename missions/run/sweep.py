"""Monte-Carlo sweeps: many ``ecfleet simulate`` runs (seeds x planners x configs) on a Dask cluster.

A sweep is a list of :class:`SweepJob`, each one ``ecfleet simulate`` run: a validated mission
(the reader's :class:`~ecfleet.missions.files.config.MissionSpec`, so a file is read and checked
once, on the client, and workers need no copy of it) and a seed. :func:`run_job` is exactly
what ``ecfleet simulate`` does with that spec and seed, so a row equals ``simulate --json``
with the same options bit for bit (``wall_s`` aside). The best-known coverage that scores a
run is computed once per distinct (domain, field, N) as a task of its own, and handed to
every run of that scenario.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.fields import GaussianBumps
from ecfleet.errors import ConfigError
from ecfleet.missions.ec.reference import Reference, best_known
from ecfleet.missions.files.config import MissionSpec, truth_field
from ecfleet.missions.run.simulate import run_simulation

# A run is "within 1 %" of the best known when H / H* <= this.
WITHIN = 1.01
MAX_SEEDS = 1_000_000


@dataclass(frozen=True)
class SweepJob:
    """One run of a sweep.

    Attributes
    ----------
    spec : MissionSpec
        The validated mission, command-line overrides applied.
    seed : int
        ``ecfleet simulate --seed``.
    params : dict
        What distinguishes this run's group in the results: source, planner, Phase II start,
        estimator, vehicles (JSON values).
    """

    spec: MissionSpec
    seed: int
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def scenario(self) -> tuple[Any, ...]:
        """Key of the best-known coverage this run is scored against: (domain, field, N)."""
        truth = self.spec.truth
        bumps = None if truth is None else truth.bumps
        return (self.spec.vertices, self.spec.holes, bumps, self.spec.vehicles.count)


def parse_seeds(text: str) -> list[int]:
    """Seeds from ``"0-99"``, ``"3,5,8"`` or ``"0-9,20-29"`` (inclusive ranges), in order, unique.

    Raises
    ------
    ConfigError
        One line naming ``--seeds`` and the fix.
    """

    def fail(why: str) -> ConfigError:
        return ConfigError(
            "<command line>", "--seeds", f"{why}; write e.g. 0-99 or 1,2,5 or 0-9,20"
        )

    seeds: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            first = int(lo)
            last = int(hi) if sep else first
        except ValueError:
            raise fail(f"has {part.strip()!r}, not a seed or range of seeds") from None
        if first < 0 or last < first:
            raise fail(f"has {part.strip()!r}: seeds are >= 0 and ranges run low-high")
        if last - first + 1 + len(seeds) > MAX_SEEDS:
            raise fail(f"asks for more than {MAX_SEEDS} runs")
        seeds.extend(range(first, last + 1))
    return list(dict.fromkeys(seeds))


def job_params(spec: MissionSpec, source: str) -> dict[str, Any]:
    """The parameters that label a run of ``spec`` in the results."""
    return {
        "source": source,
        "planner": spec.planner.name,
        "phase2_start": spec.planner.phase2_start,
        "estimator": spec.estimator.kind,
        "vehicles": spec.vehicles.count,
    }


def reference_for(job: SweepJob) -> Reference | None:
    """Best-known coverage for ``job``'s scenario (disk-cached; None without a [truth] field)."""
    spec = job.spec
    if spec.truth is None:
        return None
    domain = spec.domain()  # no estimator
    return best_known(domain, truth_field(spec.truth), spec.vehicles.count)


def run_job(
    job: SweepJob, reference: Reference | None, with_reference: bool = True
) -> dict[str, Any]:
    """Run ``job`` as ``ecfleet simulate`` does and return its row.

    The row is ``params`` + ``seed`` + every key of ``simulate --json`` (``wall_s`` is this
    run's own time on its worker).
    """

    def given(domain: Domain, field: GaussianBumps, n_agents: int) -> Reference:
        assert reference is not None  # only called when the spec has a truth field
        return reference

    start = time.perf_counter()
    result = run_simulation(
        job.spec, np.random.default_rng(job.seed), reference=given if with_reference else None
    )
    return (
        job.params | {"seed": job.seed} | result.as_dict() | {"wall_s": time.perf_counter() - start}
    )


ProgressFn = Callable[[int, int], None]


def run_sweep(
    jobs: Sequence[SweepJob],
    client: Any,
    *,
    with_reference: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    progress: ProgressFn | None = None,
) -> list[dict[str, Any]]:
    """Run every job on the Dask ``client`` and return the rows in job order.

    Parameters
    ----------
    jobs : sequence of SweepJob
    client : distributed.Client
    with_reference : bool
        False skips the best-known cost (``--no-reference``).
    on_row : callable, optional
        Called with each row as it completes (in completion order), e.g. to append it to a file.
    progress : callable, optional
        ``progress(done, total)`` after each completed run.
    """
    from distributed import as_completed

    references: dict[tuple[Any, ...], Any] = {}
    futures = []
    for index, job in enumerate(jobs):
        ref = None
        if with_reference:
            if job.scenario not in references:
                references[job.scenario] = client.submit(reference_for, job, pure=False)
            ref = references[job.scenario]
        futures.append(
            client.submit(run_job, job, ref, with_reference, pure=False, key=f"ecfleet-run-{index}")
        )
    order = {f.key: i for i, f in enumerate(futures)}
    rows: list[dict[str, Any] | None] = [None] * len(futures)
    if progress is not None:
        progress(0, len(futures))
    for done, future in enumerate(as_completed(futures), start=1):
        row = future.result()
        rows[order[future.key]] = row
        if on_row is not None:
            on_row(row)
        if progress is not None:
            progress(done, len(futures))
    return [r for r in rows if r is not None]


GROUP_KEYS = ("source", "planner", "phase2_start", "estimator", "vehicles")


def summarize(rows: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """Median / mean / max H/H*, share within 1 %, iterations to Phase II of ``rows``.

    Ratios are None when the sweep skipped the reference; they are then left out and the
    ratio statistics are None. ``within_1pct`` is the share of scored runs with H/H* <= 1.01.
    """
    rows = list(rows)
    ratios = [r["coverage_cost_ratio"] for r in rows if r["coverage_cost_ratio"] is not None]
    phase2 = [r["iterations_to_phase2"] for r in rows if r["iterations_to_phase2"] is not None]
    return {
        "runs": len(rows),
        "completed": sum(bool(r["completed"]) for r in rows),
        "reached_phase2": len(phase2),
        "median_ratio": statistics.median(ratios) if ratios else None,
        "mean_ratio": statistics.fmean(ratios) if ratios else None,
        "max_ratio": max(ratios) if ratios else None,
        "within_1pct": sum(x <= WITHIN for x in ratios) / len(ratios) if ratios else None,
        "median_iterations_to_phase2": statistics.median(phase2) if phase2 else None,
        "max_iterations_to_phase2": max(phase2) if phase2 else None,
        "median_distance": statistics.median(r["distance_travelled"] for r in rows)
        if rows
        else None,
    }


def summarize_groups(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """``{"overall": summarize(rows), "groups": [params + summarize(group), ...]}``."""
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r[k] for k in GROUP_KEYS), []).append(r)
    return {
        "overall": summarize(rows),
        "groups": [
            dict(zip(GROUP_KEYS, key, strict=True)) | summarize(group)
            for key, group in groups.items()
        ],
    }
