"""Exact Voronoi cells of a set of sites, clipped to the domain, as shapely polygons."""

from __future__ import annotations

import numpy as np
import shapely
from numpy.typing import ArrayLike

from ecfleet.coverage.domain import Domain
from ecfleet.coverage.errors import GeometryError
from ecfleet.coverage.validation import ParameterError, check_points


def voronoi_cells(domain: Domain, sites: ArrayLike) -> list[shapely.Polygon]:
    """The cells ``V_i(x) = {q in X : |q - x_i| <= |q - x_j| for all j}``, in site order.

    Parameters
    ----------
    domain : Domain
    sites : array_like of shape (N, 2)
        Any finite points; N = 1, 2 and collinear sites are fine. Of several identical
        sites the first gets the cell and the later ones an empty polygon.

    Returns
    -------
    cells : list of N shapely.Polygon
        Convex cells (the domain is convex) that tile the domain: their union is the domain
        and their interiors are disjoint. A site outside the domain may get an empty cell.
    """
    owner = "voronoi_cells"
    if not isinstance(domain, Domain):
        raise ParameterError("domain", owner, "a Domain", domain)
    x = check_points(sites, "sites", owner)
    # GEOS refuses repeated input points: partition the distinct sites, in input order.
    owner_of = np.sort(
        np.unique(x, axis=0, return_index=True)[1]
    )  # input index of each distinct site, ascending
    if owner_of.size == 1:
        distinct = [domain.polygon]
    else:
        diagram = shapely.voronoi_polygons(
            shapely.multipoints(x[owner_of]), extend_to=domain.polygon, ordered=True
        )
        raw = shapely.get_parts(diagram)
        if raw.size != owner_of.size:
            raise GeometryError(
                "sites",
                owner,
                "points GEOS can partition",
                f"{owner_of.size} sites and {raw.size} cells",
            )
        distinct = [_as_polygon(c) for c in shapely.intersection(raw, domain.polygon)]
    # Site i owns a cell when it is the first copy of its point; later copies get nothing.
    cell_of_first = dict(zip(owner_of.tolist(), distinct, strict=True))
    empty = shapely.Polygon()
    return [cell_of_first.get(i, empty) for i in range(x.shape[0])]


def _as_polygon(geometry: shapely.Geometry) -> shapely.Polygon:
    """A clipped cell as a Polygon: the intersection of convex sets, or empty when it has no area."""
    if isinstance(geometry, shapely.Polygon):
        return geometry
    polygons = [
        g for g in shapely.get_parts(geometry) if isinstance(g, shapely.Polygon) and g.area > 0.0
    ]
    return polygons[0] if len(polygons) == 1 else shapely.Polygon()
