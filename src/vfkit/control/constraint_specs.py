"""A scene's ``[constraints.NAME]`` tables: validated settings that build the hard
constraints of :mod:`vfkit.fixtures.constraints` (docs/constraints.md).

    [constraints.vessel]
    type = "forbidden_sphere"
    center = [0.556, -0.185, 0.404]   # m
    radius = 0.01                     # m
    margin = 0.001                    # m, d_safe of the vector-field inequality
    eta = 5.0                         # 1/s, its approach gain

``type`` is one of ``forbidden_sphere``, ``forbidden_halfspace`` (``point``, ``normal``),
``forbidden_mesh`` (``file``: a closed STL, PLY or OBJ mesh in metres, relative to the scene
file; ``offset``: moves it, m), ``joint_limits`` (``margin`` in rad; the arm's own limits
and speeds), ``rcm`` (``port``, ``tol`` m) and ``tool_cone`` (``axis``, ``half_angle`` rad).
Every table may say ``on = false``: declared (drawn, measured) but off until switched on.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, StrictBool, StringConstraints

from vfkit._config import ConfigModel, Coord
from vfkit.fixtures.constraints import (
    ETA,
    ETA_MAX,
    MARGIN,
    Constraint,
    ForbiddenHalfspace,
    ForbiddenSphere,
    JointLimits,
    RemoteCentreOfMotion,
    ToolCone,
)

Vec3 = Annotated[list[Coord], Field(min_length=3, max_length=3)]
Margin = Annotated[float, Field(ge=0.0, le=0.1)]  # m
Eta = Annotated[float, Field(gt=0.0, le=ETA_MAX)]  # 1/s


class _On(ConfigModel):
    on: StrictBool = True  # switched on when a run or station starts (false: declared, off)

    def built(self, c: Constraint) -> Constraint:
        """``c`` with this table's ``on`` as its :attr:`Constraint.start_on`."""
        c.start_on = self.on
        return c


class _Region(_On):
    margin: Margin = MARGIN
    eta: Eta = ETA


class ForbiddenSphereSpec(_Region):
    """A ball the tool stays out of."""

    type: Literal["forbidden_sphere"]
    center: Vec3
    radius: Annotated[float, Field(gt=0.0, le=10.0)]  # m

    def build(self, base: Path | None) -> Constraint:
        return self.built(ForbiddenSphere(self.center, self.radius, self.margin, self.eta))


class ForbiddenHalfspaceSpec(_Region):
    """The side of a plane behind its normal, which the tool stays out of."""

    type: Literal["forbidden_halfspace"]
    point: Vec3
    normal: Vec3

    def build(self, base: Path | None) -> Constraint:
        return self.built(ForbiddenHalfspace(self.point, self.normal, self.margin, self.eta))


class ForbiddenMeshSpec(_Region):
    """The inside of a closed triangle mesh from a file (STL, PLY, OBJ; metres)."""

    type: Literal["forbidden_mesh"]
    file: str  # relative to the scene file's folder
    offset: Vec3 = [0.0, 0.0, 0.0]  # m, added to every vertex

    def build(self, base: Path | None) -> Constraint:
        from vfkit.control.collision import forbidden_mesh, load_mesh

        path = Path(self.file) if base is None else Path(base) / self.file
        V, F = load_mesh(path)
        V = V + np.asarray(self.offset, dtype=float)
        return self.built(forbidden_mesh(V, F, self.margin, self.eta, source=str(path)))


class JointLimitsSpec(_On):
    """The arm's joint range less ``margin`` (rad) and its joint speeds, as QP rows."""

    type: Literal["joint_limits"]
    margin: Annotated[float, Field(ge=0.0, le=0.5)] = 0.01  # rad
    eta: Eta = ETA

    def build(self, base: Path | None) -> Constraint:
        return self.built(JointLimits(margin=self.margin, eta=self.eta))  # the arm's limits


class RcmSpec(_On):
    """A remote centre of motion: the shaft's line within ``tol`` of ``port``."""

    type: Literal["rcm"]
    port: Vec3
    tol: Annotated[float, Field(gt=0.0, le=0.05)] = 1e-3  # m
    eta: Eta = ETA

    def build(self, base: Path | None) -> Constraint:
        return self.built(RemoteCentreOfMotion(self.port, self.tol, eta=self.eta))


class ToolConeSpec(_On):
    """The tool's axis within ``half_angle`` (rad) of ``axis``."""

    type: Literal["tool_cone"]
    axis: Vec3
    half_angle: Annotated[float, Field(ge=0.001, lt=3.14159)]  # rad
    eta: Eta = ETA

    def build(self, base: Path | None) -> Constraint:
        return self.built(ToolCone(self.axis, self.half_angle, eta=self.eta))


#: A constraint's name: one line of letters, digits and ``_ . -`` (shown in the page).
ConstraintName = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]

ConstraintSpec = Annotated[
    ForbiddenSphereSpec
    | ForbiddenHalfspaceSpec
    | ForbiddenMeshSpec
    | JointLimitsSpec
    | RcmSpec
    | ToolConeSpec,
    Field(discriminator="type"),
]
