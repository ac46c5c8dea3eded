"""Dataclasses to and from JSON, for the replies of the control links.

A reply is a dataclass on both sides: the server builds it, :func:`to_json` turns it into the JSON
object that travels, and the client turns that back with :func:`from_json`, which checks each field
against its type hint and raises :class:`protocol.runtime.arguments.RequestError` naming the field
that does not fit. The types understood: bool, int, float, str, enums, ``X | None``, ``tuple[X, ...]``
and fixed tuples, ``list[X]``, ``dict[str, X]`` and nested dataclasses; a field absent from the JSON
takes its default. JSON has no NaN: a non-finite float travels as null, so a float field that may be
unknown is typed ``float | None``.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from functools import cache
from typing import Any, TypeVar, get_args, get_origin

from protocol.runtime.arguments import RequestError

T = TypeVar("T")


def to_json(value: Any) -> Any:
    """``value`` as JSON-ready Python: dataclasses as objects, tuples as lists, enums as their values,
    non-finite floats as None."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_json(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list | tuple):
        return [to_json(v) for v in value]
    if isinstance(value, dict):
        return {str(k): to_json(v) for k, v in value.items()}
    return value


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def from_json(cls: type[T], data: Any, where: str = "") -> T:
    """The dataclass ``cls`` from its JSON form; RequestError naming the field that does not fit."""
    # _convert follows any type hint, hence its Any; given the class ``cls`` it returns an instance of it.
    return typing.cast(T, _convert(cls, data, where or cls.__name__))


def _fail(where: str, hint: Any, value: Any) -> RequestError:
    name = getattr(hint, "__name__", str(hint))
    return RequestError(where, f"must be {name}, got {value!r}")


def _convert(hint: Any, value: Any, where: str) -> Any:
    origin = get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for option in options:
            if option is type(None):
                continue
            try:
                return _convert(option, value, where)
            except RequestError as error:
                errors.append(error)
        raise errors[0] if errors else _fail(where, hint, value)
    if origin is tuple:
        args = get_args(hint)
        if not isinstance(value, list | tuple):
            raise _fail(where, hint, value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise RequestError(where, f"must have {len(args)} items, got {len(value)}")
        return tuple(
            _convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin is list:
        if not isinstance(value, list):
            raise _fail(where, hint, value)
        (item,) = get_args(hint)
        return [_convert(item, v, f"{where}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise _fail(where, hint, value)
        _, item = get_args(hint)
        return {str(k): _convert(item, v, f"{where}.{k}") for k, v in value.items()}
    if hint is Any:
        return value
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise _fail(where, hint, value)
        hints = _hints(hint)
        kwargs = {}
        for f in dataclasses.fields(hint):
            if f.name in value:
                kwargs[f.name] = _convert(hints[f.name], value[f.name], f"{where}.{f.name}")
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise RequestError(f"{where}.{f.name}", "missing (required)")
        return hint(**kwargs)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint(value)
        except ValueError:
            raise _fail(where, hint, value) from None
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise _fail(where, hint, value)
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise _fail(where, hint, value)
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            try:
                return float(value)
            except OverflowError:  # JSON carries integers of any size
                raise RequestError(
                    where, f"must be a float, got an integer of {len(str(value))} digits"
                ) from None
        raise _fail(where, hint, value)
    if hint is str:
        if isinstance(value, str):
            return value
        raise _fail(where, hint, value)
    raise TypeError(f"{where}: cannot read a {hint!r} from JSON")
