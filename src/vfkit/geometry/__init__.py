"""Constraint geometry: planes, polyline curves, projections, fitted surfaces and contours
drawn on them (pure numpy/scipy)."""

from vfkit.geometry.curve import ClosestPoint, Curve
from vfkit.geometry.plane import Plane
from vfkit.geometry.projections import (
    complement_projector,
    oblique_projector,
    orthogonal_projector,
)
from vfkit.geometry.surface import QuadricSurface, SurfaceContour, dome_points

__all__ = [
    "ClosestPoint",
    "Curve",
    "Plane",
    "QuadricSurface",
    "SurfaceContour",
    "complement_projector",
    "dome_points",
    "oblique_projector",
    "orthogonal_projector",
]
