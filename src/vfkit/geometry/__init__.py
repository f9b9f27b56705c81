"""Constraint geometry: planes, polyline curves, projections (pure numpy/scipy)."""

from vfkit.geometry.curve import ClosestPoint, Curve
from vfkit.geometry.plane import Plane
from vfkit.geometry.projections import (
    complement_projector,
    oblique_projector,
    orthogonal_projector,
)

__all__ = [
    "ClosestPoint",
    "Curve",
    "Plane",
    "complement_projector",
    "oblique_projector",
    "orthogonal_projector",
]
