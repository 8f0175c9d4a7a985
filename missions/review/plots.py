"""The paper's review figures from a mission log: variance and gradient, variance history, Voronoi, tracks."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ecfleet.coverage.lloyd import lloyd
from ecfleet.logs import topics as tp
from ecfleet.logs.errors import LogUsageError
from ecfleet.logs.reader import LogMessage, MissionLogReader
from ecfleet.missions.ec.reference import fine_grid
from ecfleet.missions.files.config import MissionSpec, truth_field
from ecfleet.missions.review.logged import logged_spec

FINE_CELLS = 160  # cells along the longer side of the domain for the true-field centroids


def _lattice_axes(
    grid: dict[str, Any], shape: tuple[int, int]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """North (rows) and east (cols) coordinates of the Grid's cell centres."""
    rows, cols = shape
    step_e, step_n = float(grid["cell_size"]["x"]), float(grid["cell_size"]["y"])
    east = grid["pose"]["position"]["x"] + step_e * (np.arange(cols) + 0.5)
    north = grid["pose"]["position"]["y"] + step_n * (np.arange(rows) + 0.5)
    return north, east


Rings = list[NDArray[np.float64]]


def domain_rings(spec: MissionSpec | None) -> Rings:
    """The area's closed rings, (k + 1, 2) [north, east] m each: the outline, then each hole.

    Empty without a spec (a log with no config).
    """
    if spec is None:
        return []
    rings = []
    for ring in (spec.vertices, *spec.holes):
        v = np.asarray(ring, dtype=np.float64)
        rings.append(np.vstack([v, v[:1]]))
    return rings


def _iteration_positions(iterations: list[LogMessage], k: int) -> NDArray[np.float64]:
    for m in iterations:
        if int(m.data["k"]) == k:
            return np.array([[p["north"], p["east"]] for p in m.data["positions"]]).reshape(-1, 2)
    return np.zeros((0, 2))


def true_centroids(spec: MissionSpec, start: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Centroidal positions on the true field, by Lloyd's iteration from ``start``.

    The density is the mission's truth field (:func:`~ecfleet.missions.files.config.truth_field`)
    on a fine grid of the domain (:data:`FINE_CELLS` cells along its longer side), iterated
    by :func:`ecfleet.coverage.lloyd.lloyd` (the phase-II update of the paper).

    Parameters
    ----------
    spec : MissionSpec
        The logged mission (see :func:`~ecfleet.missions.review.logged.logged_spec`).
    start : array of shape (N, 2)
        [north, east] starting positions (the final agent positions), m.

    Returns
    -------
    centroids : array of shape (N, 2), or None without a truth section or agents.
    """
    if spec.truth is None or start.shape[0] == 0:
        return None
    grid = fine_grid(spec.domain(), FINE_CELLS)
    density = truth_field(spec.truth)(grid.points)
    return lloyd(grid, density, start).sites


def _draw_field(
    ax: Any,
    east: NDArray[np.float64],
    north: NDArray[np.float64],
    z: NDArray[Any],
    cmap: str,
    label: str,
) -> None:
    """Filled contours of the lattice ``z`` (rows north, cols east) with a colour bar.

    A lattice too small or too empty to contour (fewer than 2 x 2 cells, or no two distinct
    finite values) is drawn cell by cell instead.
    """
    finite = z[np.isfinite(z)]
    if min(z.shape) >= 2 and finite.size and finite.min() < finite.max():
        art = ax.contourf(east, north, z, levels=20, cmap=cmap)
    else:
        art = ax.pcolormesh(east, north, np.ma.masked_invalid(z), shading="nearest", cmap=cmap)
    ax.figure.colorbar(art, ax=ax, label=label)


def _setup_axes(ax: Any, rings: Rings, title: str) -> None:
    """Equal axes east/north with the area: its outline, and each hole hatched (no-fly)."""
    if rings:
        outline, *holes = rings
        ax.plot(outline[:, 1], outline[:, 0], color="k", lw=1)
        for hole in holes:
            ax.fill(hole[:, 1], hole[:, 0], facecolor="0.85", edgecolor="k", lw=1, hatch="//")
    ax.set_aspect("equal")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title(title)


def _pick_estimate(estimates: list[LogMessage], k: int | None) -> LogMessage:
    if not estimates:
        raise LogUsageError("the log has no /ec/estimate messages")
    if k is None:
        return estimates[0]
    exact = [m for m in estimates if int(m.data.get("k", -1)) == k]
    if not exact:
        logged = sorted({int(m.data.get("k", -1)) for m in estimates})
        raise LogUsageError(
            f"no estimate logged at iteration {k}; logged iterations: {logged[:10]}{' ...' if len(logged) > 10 else ''}"
        )
    return exact[0]


def plot_gradient(
    ax: Any,
    est: LogMessage,
    lattices: tuple[NDArray[np.float32], NDArray[np.float32]],
    iterations: list[LogMessage],
    rings: Rings,
) -> None:
    """Posterior-variance contour with the gradient quiver and the agents (paper, first figure).

    ``lattices`` are the mean and variance (rows, cols) of ``est`` (:meth:`MissionLogReader.grid`).
    """
    _, var = lattices
    var = var.astype(np.float64)
    north, east = _lattice_axes(est.data, var.shape)
    step_n, step_e = float(est.data["cell_size"]["y"]), float(est.data["cell_size"]["x"])
    _draw_field(ax, east, north, var, "viridis", "posterior variance")
    d_north = d_east = np.zeros_like(var)
    if min(var.shape) > 1:
        d_north, d_east = (np.asarray(g) for g in np.gradient(var, step_n, step_e))
    if np.nanmax(np.abs(np.hypot(d_north, d_east)), initial=0.0) > 0:
        s = max(1, max(var.shape) // 20)
        ee, nn = np.meshgrid(east[::s], north[::s])
        ax.quiver(ee, nn, d_east[::s, ::s], d_north[::s, ::s], color="white", alpha=0.8)
    k = int(est.data.get("k", -1))
    pos = _iteration_positions(iterations, k)
    ax.plot(pos[:, 1], pos[:, 0], "rD", label="agents")
    _setup_axes(ax, rings, f"posterior variance and gradient, iteration {k}")


def plot_history(ax: Any, iterations: list[LogMessage]) -> None:
    """Max, mean and min posterior variance against the iteration (paper, second figure)."""
    k = np.array([m.data["k"] for m in iterations])
    for key, style in (("max_variance", "r-"), ("mean_variance", "b-"), ("min_variance", "g-")):
        ax.plot(k, [m.data[key] for m in iterations], style, label=key.replace("_", " "))
    ax.set_xlabel("iteration k")
    ax.set_ylabel("posterior variance")
    ax.set_yscale("log")
    ax.legend()
    ax.set_title("posterior variance over the iterations")


def flight_history(
    reader: MissionLogReader, iterations: list[LogMessage]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Mission seconds, estimated cost and distance flown so far (m) at every logged iteration.

    The distance sums, per vehicle, the straight legs between its positions at consecutive
    iterations (a vehicle missing from an iteration adds nothing); at the asynchronous
    planner's 0.25 s rounds that is the path flown to within centimetres.
    """
    times, costs, flown = [], [], []
    last: dict[int, NDArray[np.float64]] = {}
    total = 0.0
    for m in sorted(iterations, key=lambda m: m.log_time):
        for p in m.data["positions"]:
            here = np.array([p["north"], p["east"]], dtype=np.float64)
            before = last.get(int(p["vehicle"]))
            if before is not None:
                total += float(np.hypot(*(here - before)))
            last[int(p["vehicle"])] = here
        times.append(reader.seconds(m.log_time))
        costs.append(float(m.data["estimated_cost"]))
        flown.append(total)
    t = np.array(times)
    return t - (t[0] if t.size else 0.0), np.array(costs), np.array(flown)


def plot_flight(ax: Any, reader: MissionLogReader, iterations: list[LogMessage]) -> None:
    """Estimated coverage cost and distance flown against mission time (two y axes)."""
    t, cost, flown = flight_history(reader, iterations)
    ax.plot(t, cost, "b-", label="estimated cost H(x; mu_hat)")
    ax.set_xlabel("mission time, s from the first EC step")
    ax.set_ylabel("estimated coverage cost", color="b")
    other = ax.twinx()
    other.plot(t, flown, "k--", label="distance flown")
    other.set_ylabel("distance flown by the fleet, m")
    ax.set_title("estimated cost and distance flown over the mission")


def plot_voronoi(
    ax: Any,
    est: LogMessage,
    mean: NDArray[np.float32],
    cells: dict[int, NDArray[np.float64]],
    iterations: list[LogMessage],
    spec: MissionSpec | None,
) -> None:
    """Voronoi regions over the final estimate, agents and true-field centroids (paper, third figure).

    ``mean`` is the (rows, cols) mean lattice of ``est``; ``cells`` the last logged partition.
    """
    north, east = _lattice_axes(est.data, mean.shape)
    _draw_field(ax, east, north, mean.astype(np.float64), "magma", "estimated field")
    if cells:
        for cell in cells.values():
            if cell.shape[0]:
                loop = np.vstack([cell, cell[:1]])
                ax.plot(loop[:, 1], loop[:, 0], color="w", lw=1)
    final = (
        _iteration_positions(iterations, int(iterations[-1].data["k"]))
        if iterations
        else np.zeros((0, 2))
    )
    ax.plot(final[:, 1], final[:, 0], "o", mfc="none", mec="r", mew=2, ms=9, label="agents (final)")
    centroids = true_centroids(spec, final) if spec is not None else None
    if centroids is not None:
        ax.plot(
            centroids[:, 1],
            centroids[:, 0],
            "o",
            mfc="none",
            mec="k",
            mew=2,
            ms=6,
            label="centroids of the true field",
        )
    ax.legend(loc="upper right", fontsize="small")
    _setup_axes(ax, domain_rings(spec), "Voronoi regions on the final estimate")


def plot_tracks(ax: Any, tracks: dict[int, NDArray[np.float64]], rings: Rings) -> None:
    """Agent trajectories (start: square, end: circle)."""
    for v, xy in sorted(tracks.items()):
        (line,) = ax.plot(xy[:, 1], xy[:, 0], lw=1, label=f"vehicle {v}")
        ax.plot(xy[:1, 1], xy[:1, 0], "s", color=line.get_color())
        ax.plot(xy[-1:, 1], xy[-1:, 0], "o", color=line.get_color())
    if len(tracks) <= 10:
        ax.legend(fontsize="small")
    _setup_axes(ax, rings, "agent trajectories")


def _tracks(
    reader: MissionLogReader, iterations: list[LogMessage]
) -> dict[int, NDArray[np.float64]]:
    """Telemetry tracks per vehicle, else the EC positions per iteration."""
    tracks: dict[int, list[tuple[float, float]]] = {}
    telemetry = [t for t in reader.topics if tp.expected_schema(t) == "ecfleet.Telemetry"]
    if telemetry:
        for m in reader.messages(telemetry):
            tracks.setdefault(int(m.data["vehicle"]), []).append((m.data["north"], m.data["east"]))
    else:
        for m in iterations:
            for p in m.data["positions"]:
                tracks.setdefault(int(p["vehicle"]), []).append((p["north"], p["east"]))
    return {v: np.asarray(xy, dtype=np.float64) for v, xy in tracks.items()}


def plot_log(
    reader: MissionLogReader, out_dir: str | Path, iteration: int | None = None
) -> list[Path]:
    """Write the five review figures as PNG files into ``out_dir``; return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    spec = logged_spec(reader)
    rings = domain_rings(spec)
    estimates = list(reader.messages(tp.ESTIMATE)) if tp.ESTIMATE in reader.topics else []
    iterations = list(reader.messages(tp.ITERATION)) if tp.ITERATION in reader.topics else []
    partitions = list(reader.messages(tp.PARTITION)) if tp.PARTITION in reader.topics else []
    est = _pick_estimate(estimates, iteration)
    lattices, final = reader.grid(est), reader.grid(estimates[-1])
    cells = reader.cells(partitions[-1]) if partitions else {}
    tracks = _tracks(reader, iterations)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LogUsageError(f"cannot create the output directory {out} ({exc.strerror})") from None
    jobs = [
        ("variance_gradient.png", lambda ax: plot_gradient(ax, est, lattices, iterations, rings)),
        ("variance_history.png", lambda ax: plot_history(ax, iterations)),
        (
            "voronoi.png",
            lambda ax: plot_voronoi(ax, estimates[-1], final[0], cells, iterations, spec),
        ),
        ("trajectories.png", lambda ax: plot_tracks(ax, tracks, rings)),
        ("cost_and_distance.png", lambda ax: plot_flight(ax, reader, iterations)),
    ]
    paths = []
    for name, draw in jobs:
        if name in ("variance_history.png", "cost_and_distance.png") and not iterations:
            continue
        fig, ax = plt.subplots(figsize=(7, 6))
        try:
            draw(ax)
            fig.tight_layout()
            fig.savefig(out / name, dpi=110)
        finally:
            plt.close(fig)
        paths.append(out / name)
    return paths
