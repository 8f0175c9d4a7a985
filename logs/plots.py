"""The paper's review figures from a mission log: variance and gradient, variance history, Voronoi, tracks."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ecfleet.logs import topics as tp
from ecfleet.logs.errors import LogUsageError
from ecfleet.logs.reader import LogMessage, MissionLogReader

LLOYD_ITERATIONS = 200
FINE_CELLS = 160


def _lattice_axes(
    grid: dict[str, Any], shape: tuple[int, int]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """North (rows) and east (cols) coordinates of the Grid's cell centres."""
    rows, cols = shape
    step_e, step_n = float(grid["cell_size"]["x"]), float(grid["cell_size"]["y"])
    east = grid["pose"]["position"]["x"] + step_e * (np.arange(cols) + 0.5)
    north = grid["pose"]["position"]["y"] + step_n * (np.arange(rows) + 0.5)
    return north, east


def _domain_ring(config: dict[str, Any] | None) -> NDArray[np.float64] | None:
    verts = (config or {}).get("domain", {}).get("vertices")
    if not verts:
        return None
    v = np.asarray(verts, dtype=np.float64)
    return np.vstack([v, v[:1]])


def _iteration_positions(iterations: list[LogMessage], k: int) -> NDArray[np.float64]:
    for m in iterations:
        if int(m.data["k"]) == k:
            return np.array([[p["north"], p["east"]] for p in m.data["positions"]]).reshape(-1, 2)
    return np.zeros((0, 2))


def true_centroids(
    config: dict[str, Any], start: NDArray[np.float64]
) -> NDArray[np.float64] | None:
    """Centroidal positions on the true density by a discrete Lloyd iteration from ``start``.

    The density is the config's ``truth.bumps`` evaluated on a fine lattice (FINE_CELLS per
    side) of the domain; each step assigns lattice points to the nearest agent and moves
    every agent to its cell's density-weighted centroid (the phase-II update of the paper).

    Parameters
    ----------
    start : array of shape (N, 2)
        [north, east] starting positions (the final agent positions).

    Returns
    -------
    centroids : array of shape (N, 2), or None without a truth section.
    """
    import shapely

    from ecfleet.coverage.fields import GaussianBumps

    bumps = (config.get("truth") or {}).get("bumps")
    ring = _domain_ring(config)
    if not bumps or ring is None or start.shape[0] == 0:
        return None
    field = GaussianBumps(
        centres=np.array([b["centre"] for b in bumps], dtype=np.float64),
        amplitudes=np.array([b["amplitude"] for b in bumps], dtype=np.float64),
        widths=np.array([b["width"] for b in bumps], dtype=np.float64),
    )
    lo, hi = ring.min(axis=0), ring.max(axis=0)
    n0, n1 = (np.linspace(lo[i], hi[i], FINE_CELLS) for i in range(2))
    pts = np.stack(np.meshgrid(n0, n1, indexing="ij"), axis=-1).reshape(-1, 2)
    pts = pts[
        shapely.contains_xy(shapely.Polygon(ring), pts[:, 0], pts[:, 1])
        | shapely.intersects_xy(shapely.Polygon(ring).boundary, pts[:, 0], pts[:, 1])
    ]
    density = field(pts)
    x = start.astype(np.float64).copy()
    for _ in range(LLOYD_ITERATIONS):
        owner = np.argmin(((pts[:, None, :] - x[None, :, :]) ** 2).sum(-1), axis=1)
        mass = np.bincount(owner, weights=density, minlength=x.shape[0])
        moments = np.stack(
            [
                np.bincount(owner, weights=density * pts[:, i], minlength=x.shape[0])
                for i in range(2)
            ],
            -1,
        )
        new = np.where(mass[:, None] > 0, moments / np.maximum(mass, 1e-300)[:, None], x)
        if np.max(np.abs(new - x)) < 1e-9 * max(1.0, float(np.abs(hi - lo).max())):
            x = new
            break
        x = new
    return x


def _setup_axes(ax: Any, ring: NDArray[np.float64] | None, title: str) -> None:
    if ring is not None:
        ax.plot(ring[:, 1], ring[:, 0], color="k", lw=1)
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
    ax: Any, est: LogMessage, iterations: list[LogMessage], ring: NDArray[np.float64] | None
) -> None:
    """Posterior-variance contour with the gradient quiver and the agents (paper, first figure)."""
    _, var = tp.decode_grid(est.data)
    var = var.astype(np.float64)
    north, east = _lattice_axes(est.data, var.shape)
    step_n, step_e = float(est.data["cell_size"]["y"]), float(est.data["cell_size"]["x"])
    cs = ax.contourf(east, north, var, levels=20, cmap="viridis")
    ax.figure.colorbar(cs, ax=ax, label="posterior variance")
    d_north, d_east = (
        np.gradient(var, step_n, step_e) if min(var.shape) > 1 else (np.zeros_like(var),) * 2
    )
    if np.nanmax(np.abs(np.hypot(d_north, d_east)), initial=0.0) > 0:
        s = max(1, max(var.shape) // 20)
        ee, nn = np.meshgrid(east[::s], north[::s])
        ax.quiver(ee, nn, d_east[::s, ::s], d_north[::s, ::s], color="white", alpha=0.8)
    k = int(est.data.get("k", -1))
    pos = _iteration_positions(iterations, k)
    ax.plot(pos[:, 1], pos[:, 0], "rD", label="agents")
    _setup_axes(ax, ring, f"posterior variance and gradient, iteration {k}")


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


def plot_voronoi(
    ax: Any,
    est: LogMessage,
    partition: LogMessage | None,
    iterations: list[LogMessage],
    config: dict[str, Any] | None,
) -> None:
    """Voronoi regions over the final estimate, agents and true-field centroids (paper, third figure)."""
    mean, _ = tp.decode_grid(est.data)
    north, east = _lattice_axes(est.data, mean.shape)
    cs = ax.contourf(east, north, mean.astype(np.float64), levels=20, cmap="magma")
    ax.figure.colorbar(cs, ax=ax, label="estimated field")
    if partition is not None:
        for cell in tp.partition_cells(partition.data).values():
            if cell.shape[0]:
                loop = np.vstack([cell, cell[:1]])
                ax.plot(loop[:, 1], loop[:, 0], color="w", lw=1)
    final = (
        _iteration_positions(iterations, int(iterations[-1].data["k"]))
        if iterations
        else np.zeros((0, 2))
    )
    ax.plot(final[:, 1], final[:, 0], "o", mfc="none", mec="r", mew=2, ms=9, label="agents (final)")
    centroids = true_centroids(config, final) if config else None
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
    _setup_axes(ax, _domain_ring(config), "Voronoi regions on the final estimate")


def plot_tracks(
    ax: Any, tracks: dict[int, NDArray[np.float64]], ring: NDArray[np.float64] | None
) -> None:
    """Agent trajectories (start: square, end: circle)."""
    for v, xy in sorted(tracks.items()):
        (line,) = ax.plot(xy[:, 1], xy[:, 0], lw=1, label=f"vehicle {v}")
        ax.plot(xy[:1, 1], xy[:1, 0], "s", color=line.get_color())
        ax.plot(xy[-1:, 1], xy[-1:, 0], "o", color=line.get_color())
    if len(tracks) <= 10:
        ax.legend(fontsize="small")
    _setup_axes(ax, ring, "agent trajectories")


def _tracks(
    reader: MissionLogReader, iterations: list[LogMessage]
) -> dict[int, NDArray[np.float64]]:
    """Telemetry tracks per vehicle, else the EC positions per iteration."""
    tracks: dict[int, list[tuple[float, float]]] = {}
    telemetry = [t for t in reader.topics if t.startswith("/vehicle/") and t.endswith("/telemetry")]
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
    """Write the four review figures as PNG files into ``out_dir``; return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config = reader.config()
    ring = _domain_ring(config)
    estimates = list(reader.messages(tp.ESTIMATE)) if tp.ESTIMATE in reader.topics else []
    iterations = list(reader.messages(tp.ITERATION)) if tp.ITERATION in reader.topics else []
    partitions = list(reader.messages(tp.PARTITION)) if tp.PARTITION in reader.topics else []
    est = _pick_estimate(estimates, iteration)
    jobs = [
        ("variance_gradient.png", lambda ax: plot_gradient(ax, est, iterations, ring)),
        ("variance_history.png", lambda ax: plot_history(ax, iterations)),
        (
            "voronoi.png",
            lambda ax: plot_voronoi(
                ax, estimates[-1], partitions[-1] if partitions else None, iterations, config
            ),
        ),
        ("trajectories.png", lambda ax: plot_tracks(ax, _tracks(reader, iterations), ring)),
    ]
    paths = []
    for name, draw in jobs:
        if name == "variance_history.png" and not iterations:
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
