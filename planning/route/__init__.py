"""Route: geodesic paths in the reachable region, the order of the stops and the timed
route through them (``route.png``)."""
