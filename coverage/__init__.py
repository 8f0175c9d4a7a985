"""Coverage geometry: domains, quadrature grids, Voronoi partitions, centroids, cost and Lloyd."""
