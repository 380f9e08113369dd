"""Configuration problems as people read them: ``file:line: key.path: what; what is allowed``."""

from __future__ import annotations

import types
import typing
from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails

KeyPath = tuple[str | int, ...]


class ConfigError(ValueError):
    """Every problem found in a configuration file, one per line."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("\n".join(problems))


def line_of(lines: dict[KeyPath, int], path: KeyPath) -> int:
    """The line of the key, or of the nearest section above it that is in the file."""
    for end in range(len(path), 0, -1):
        if path[:end] in lines:
            return lines[path[:end]]
    return 1


def place(source: str, lines: dict[KeyPath, int], path: KeyPath, text: str) -> str:
    where = ".".join(str(p) for p in path) or "(top)"
    return f"{source}:{line_of(lines, path)}: {where}: {text}"


def _unwrap(annotation: Any) -> Any:
    """The model or container inside Annotated[…], X | None, tuple[X, ...]."""
    while True:
        origin = typing.get_origin(annotation)
        if origin is typing.Annotated:
            annotation = typing.get_args(annotation)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(annotation) if a is not type(None)]
            if len(args) != 1:
                return annotation
            annotation = args[0]
        else:
            return annotation


def _walk(root: type[BaseModel], loc: tuple[Any, ...]) -> tuple[KeyPath, type[BaseModel] | None]:
    """The key path as written in the file (without pydantic's union tags and ``[key]``
    markers) and the model class the location ends in (for the allowed keys)."""
    path: list[str | int] = []
    current: Any = root
    items = list(loc)
    while items:
        item = items.pop(0)
        if item == "[key]":
            continue
        if isinstance(current, type) and issubclass(current, BaseModel):
            path.append(item)
            field = current.model_fields.get(str(item))
            current = _unwrap(field.annotation) if field else None
            continue
        origin = typing.get_origin(current)
        if origin is dict:
            path.append(item)
            current = _unwrap(typing.get_args(current)[1])
        elif origin is tuple or origin is list:
            path.append(item)
            current = _unwrap(typing.get_args(current)[0])
        elif origin in (typing.Union, types.UnionType):  # a discriminated union: item is its tag
            members = [_unwrap(a) for a in typing.get_args(current)]
            current = next(
                (
                    m
                    for m in members
                    if isinstance(m, type)
                    and issubclass(m, BaseModel)
                    and typing.get_args(m.model_fields["kind"].annotation) == (item,)
                ),
                None,
            )
        else:
            path.append(item)
            current = None
    model = current if isinstance(current, type) and issubclass(current, BaseModel) else None
    return tuple(path), model


def _kind(value: Any) -> str:
    if isinstance(value, str):
        return f"the text {value[:40]!r}"
    return {dict: "a mapping", list: "a list", bool: "true/false"}.get(
        type(value), "nothing" if value is None else repr(value)
    )


def _allowed(model: type[BaseModel] | None) -> str:
    return ", ".join(model.model_fields) if model else "see the schema"


def _text(error: ErrorDetails, parent: type[BaseModel] | None) -> str:
    kind, value, ctx = error["type"], error.get("input"), error.get("ctx") or {}
    bare = isinstance(value, bool)
    if value is None and kind not in ("missing", "extra_forbidden"):
        return "must not be empty"
    if kind == "missing":
        return "is required"
    if kind == "extra_forbidden":
        return f"unknown key; allowed: {_allowed(parent)}"
    if kind == "literal_error":
        expected = str(ctx.get("expected", "")).replace("'", "")
        if expected == "X, Y, Z, A, B or C":
            return f"{value!r} is not a DOF; DOFs are X, Y, Z, A, B, C"
        if bare and "True" not in expected:
            return (
                f"YAML read {value} here (a bare yes/no/on/off); write one of {expected} in quotes"
            )
        return f"{value!r} is not one of {expected}"
    if kind == "string_type":
        if bare:
            return f"YAML read {value} here (a bare yes/no/on/off); quote it"
        return f"must be text, not {_kind(value)} (quote it)"
    if bare and kind in ("int_type", "float_type"):
        return f"YAML read {value} here (a bare yes/no/on/off); write a number"
    if kind in ("int_type", "int_from_float", "int_parsing"):
        return f"must be a whole number, not {_kind(value)}"
    if kind in ("float_type", "float_parsing"):
        return f"must be a number, not {_kind(value)}"
    if kind == "finite_number":
        return f"must be a finite number, not {value}"
    if kind == "bool_type":
        return f"must be true or false, not {_kind(value)}"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return f"must be a mapping of keys, not {_kind(value)}"
    if kind in ("tuple_type", "list_type"):
        return f"must be a list, not {_kind(value)}"
    bounds = {
        "greater_than": ">",
        "greater_than_equal": ">=",
        "less_than": "<",
        "less_than_equal": "<=",
    }
    if kind in bounds:
        limit = next(iter(ctx.values()), "?")
        return f"{value} is out of range; allowed: {bounds[kind]} {limit}"
    if kind == "too_short":
        return f"needs at least {ctx.get('min_length', 1)} item(s)"
    if kind == "too_long":
        return f"has more than {ctx.get('max_length')} items"
    if kind == "union_tag_invalid":
        expected = str(ctx.get("expected_tags", "")).replace("'", "")
        return f"{ctx.get('tag')!r} is not a kind; kind must be one of {expected}"
    if kind == "union_tag_not_found":
        return "is required: the sensor's kind, one of optoncdt, gocator, gige"
    if kind == "invalid_key":
        return "a key must be text (quote it)"
    if kind == "value_error":
        return error["msg"].removeprefix("Value error, ")
    return error["msg"]


def from_validation(
    exc: ValidationError, root: type[BaseModel], source: str, lines: dict[KeyPath, int]
) -> list[str]:
    out = []
    for error in exc.errors(include_url=False):
        if error["type"] == "finite_number":
            continue  # the loader names every NaN and infinity in the file already
        path, _ = _walk(root, tuple(error["loc"]))
        _, parent = _walk(root, tuple(error["loc"])[:-1])
        if error["type"] in ("union_tag_invalid", "union_tag_not_found"):
            path = (*path, str((error.get("ctx") or {}).get("discriminator", "kind")).strip("'"))
        out.append(place(source, lines, path, _text(error, parent)))
    return out
