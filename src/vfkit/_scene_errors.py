"""A scene's validation errors as one line each: the key path, what is wrong (what is
accepted, with its unit), and the value given; no validator internals."""

from __future__ import annotations

import difflib
import re
import types
import typing
from typing import Annotated, Any

from pydantic import BaseModel, ValidationError

_NUMBER_TYPES = ("float_parsing", "float_type", "int_parsing", "int_type", "int_from_float")
_LIST_TYPES = ("list_type", "tuple_type")


def error_path(loc: tuple, data: Any) -> tuple:
    """A validation error's location in the scene's own keys: without the union tags pydantic
    inserts after a tagged table (``fixtures.f.plane.ka`` → ``fixtures.f.ka``) and without the
    names of union members (``target.list[float].0`` → ``target.0``)."""
    out: list = []
    cur = data
    tagged = False
    for part in loc:
        if isinstance(cur, dict) and not tagged and part in (cur.get("type"), cur.get("kind")):
            tagged = True  # the tag of the union member this table was validated as
            continue
        tagged = False
        if isinstance(cur, dict):
            if isinstance(part, str) and part not in cur and not _is_key_error_part(part):
                continue  # a union member's name, not a key of the scene
            out.append(part)
            cur = cur.get(part)
        elif isinstance(cur, list) and isinstance(part, int) and 0 <= part < len(cur):
            out.append(part)
            cur = cur[part]
        elif isinstance(part, int):
            out.append(part)
            cur = None
        else:
            continue  # a union member's name inside a value
    return tuple(out)


def _is_key_error_part(part: str) -> bool:
    """A key the scene lacks or should not have (missing/extra keys are reported at it)."""
    return not any(c in part for c in "[](),")


def _given(value: Any) -> str:
    """The value given, shortly (what a line ends with)."""
    if isinstance(value, dict):
        return "a table"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _message(err: dict, tag_hint: dict[str, str]) -> str:
    kind = err["type"]
    msg = err["msg"].removeprefix("Value error, ")
    ctx = err.get("ctx") or {}
    if kind == "union_tag_invalid":
        tag = ctx.get("tag")
        known = ctx.get("expected_tags", "")
        msg = (
            f"unknown fixture type {tag!r} (known: {known}); make a new type known with "
            "vfkit.fixtures.register_fixture in a module the scene names in "
            'imports = ["myfix.py"], or with --plugin FILE_OR_MODULE, or through an '
            "installed package's entry point (group vfkit.fixtures)"
        )
        if tag in tag_hint:
            msg += f"; the installed plug-in for {tag!r} failed: {tag_hint[tag]}"
        return msg
    if kind == "union_tag_not_found":
        return 'needs a type = "..." key (plane, curve, within, ...)'
    if kind == "missing":
        return "missing: this key is required"
    if kind == "extra_forbidden":
        return "unknown key"
    if kind in _NUMBER_TYPES:
        return "expected a number"
    if kind in _LIST_TYPES:
        return "expected a list"
    if kind == "bool_type" or kind == "bool_parsing":
        return "expected true or false"
    if kind in ("string_type",):
        return "expected a string (a name in quotes)"
    if kind in ("too_short", "too_long"):
        lo, hi = ctx.get("min_length"), ctx.get("max_length")
        want = f"{lo}" if lo == hi or hi is None else f"{lo} to {hi}"
        if lo is None:
            want = f"at most {hi}"
        elif kind == "too_short" and hi is None:
            want = f"at least {lo}"
        return f"must have {want} items, got {ctx.get('actual_length')}"
    msg = re.sub(r"^Input should be", "must be", msg)
    msg = re.sub(r"^List should have", "must have", msg)
    return msg


def _rank(err: dict) -> int:
    """Which of several errors at one key path to show: a check's own message first, then
    the deepest (the union member the value came closest to)."""
    return (0 if err["type"] == "value_error" else 1) * 100 - len(err["loc"])


def _model_of(ann: Any, value: Any) -> Any:
    """The pydantic model a field's annotation validates ``value`` with, or None."""
    while True:
        if typing.get_origin(ann) is Annotated:
            ann = typing.get_args(ann)[0]
            continue
        args = typing.get_args(ann)
        if typing.get_origin(ann) in (typing.Union, types.UnionType):
            tag = value.get("type") if isinstance(value, dict) else None
            members = [a for a in args if a is not type(None)]
            for m in members:
                m = _model_of(m, value)
                f = getattr(m, "model_fields", {}).get("type")
                if f is not None and tag in typing.get_args(f.annotation):
                    return m
            return _model_of(members[0], value) if len(members) == 1 else None
        return ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None


def accepted_keys(model: type[BaseModel], path: tuple, data: Any) -> list[str] | None:
    """The keys the table at ``path[:-1]`` of ``data`` accepts, or None where unknown."""
    try:
        cur: Any = model
        for part in path[:-1]:
            if cur is None or not isinstance(data, dict):
                return None
            if isinstance(cur, dict):  # a dict[str, X] field: any name, then X
                cur, data = _model_of(cur["value"], data[part]), data[part]
                continue
            ann = cur.model_fields[part].annotation
            data = data[part]
            if typing.get_origin(ann) is dict:
                cur = {"value": typing.get_args(ann)[1]}
            else:
                cur = _model_of(ann, data)
        return sorted(cur.model_fields) if cur is not None and not isinstance(cur, dict) else None
    except (KeyError, TypeError, AttributeError):
        return None


def error_lines(
    e: ValidationError,
    data: Any,
    tag_hint: dict[str, str] | None = None,
    model: type[BaseModel] | None = None,
) -> list[str]:
    """One line per key path of ``e``: ``path: what is wrong (got value)``; an unknown key
    lists the keys its table accepts (given the scene's ``model``)."""
    best: dict[tuple, dict] = {}
    for err in e.errors():
        path = error_path(err["loc"], data)
        have = best.get(path)
        if have is None or _rank(err) < _rank(have):
            best[path] = err
    # a union's errors at a value and inside it (target and target.0): keep the inner one
    paths = list(best)
    lines = []
    for path in paths:
        if any(len(q) > len(path) and q[: len(path)] == path for q in paths):
            if best[path]["type"] not in ("value_error", "missing", "extra_forbidden"):
                continue
        err = best[path]
        loc = ".".join(str(x) for x in path)
        msg = _message(err, tag_hint or {})
        value = err.get("input")
        if err["type"] not in ("missing", "union_tag_invalid") and "got" not in msg:
            if not isinstance(value, dict | list) or len(repr(value)) <= 60:
                msg += f" (got {_given(value)})"
        if err["type"] == "extra_forbidden" and model is not None:
            keys = accepted_keys(model, path, data)
            if keys:
                near = difflib.get_close_matches(str(path[-1]), keys, n=1)
                msg += f"; did you mean {near[0]!r}?" if near else ""
                msg += f" accepted: {', '.join(keys)}"
        lines.append(f"  {loc}: {msg}" if loc else f"  {msg}")
    return lines
