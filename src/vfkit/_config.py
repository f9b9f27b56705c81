"""Validated configuration: the pydantic base every vfkit settings model and scene table uses.

A :class:`ConfigModel` refuses unknown keys, NaN and infinities, and a boolean where a number
is expected (pydantic would read ``ka = true`` as 1.0). :data:`Coord` is a coordinate in
metres, finite and within ±:data:`COORD_LIMIT`.
"""

from __future__ import annotations

import typing
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, model_validator

#: Largest coordinate magnitude a scene may use (m): far beyond any arm's reach, small enough
#: that distances and squared distances stay well inside float64.
COORD_LIMIT = 100.0


def _allows_bool(annotation: Any) -> bool:
    if annotation is bool:
        return True
    return any(_allows_bool(a) for a in typing.get_args(annotation))


def _has_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    if isinstance(value, list | tuple):
        return any(_has_bool(v) for v in value)
    return False


class ConfigModel(BaseModel):
    """Strict settings model: no unknown keys, no NaN/inf, no booleans as numbers."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _no_bool_as_number(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for key, value in data.items():
                field = cls.model_fields.get(key) if isinstance(key, str) else None
                if field is not None and not _allows_bool(field.annotation) and _has_bool(value):
                    raise ValueError(f"{key}: expected a number, got a boolean (true/false)")
        return data


def _coord(v: float) -> float:
    if not abs(v) <= COORD_LIMIT:
        raise ValueError(coord_problem(v))
    return v


def coord_problem(v: float) -> str:
    """Why ``v`` is no coordinate in metres; a value that looks like millimetres says so."""
    msg = f"a coordinate must be within ±{COORD_LIMIT:g} m, got {v:g}"
    if abs(v) <= 1000 * COORD_LIMIT:
        msg += f": this looks like millimetres; scenes are in metres ({v:g} mm = {v / 1e3:g} m)"
    return msg


#: A finite coordinate or vector component in metres, |v| ≤ COORD_LIMIT.
Coord = Annotated[float, AfterValidator(_coord)]

__all__ = ["COORD_LIMIT", "ConfigModel", "Coord", "coord_problem"]
