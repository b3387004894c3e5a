"""Shapely results with the types the tests know they have.

shapely's stubs type its constructive operations (``buffer``, ``difference``,
``shapely.geometry.shape`` ...) as returning any geometry; these check what a test
relies on and say it to the type checker.
"""

from __future__ import annotations

import shapely


def as_polygon(geom: object) -> shapely.Polygon:
    """``geom``, which must be a Polygon."""
    assert isinstance(geom, shapely.Polygon), type(geom).__name__
    return geom


def as_region(geom: object) -> shapely.Polygon | shapely.MultiPolygon:
    """``geom``, which must be a Polygon or MultiPolygon."""
    assert isinstance(geom, (shapely.Polygon, shapely.MultiPolygon)), type(geom).__name__
    return geom
