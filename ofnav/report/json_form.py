"""Dataclasses to JSON values, by the rules metrics.json has always followed.

- A float is rounded to 6 decimals; NaN or an infinity (a figure that could not be computed) is null.
- A dataclass is an object of its fields in their order; a tuple or list (a named tuple too) an array;
  a mapping an object; an object with its own ``as_dict()`` (the nodes' stats) is written by it.
- A field's metadata (:func:`rule`) may say how None is written (null unless said otherwise: left
  out, or a fixed value such as ``{}``), that an empty mapping is left out, that the field's own
  fields go into the parent object, or that it comes after the fields of the subclasses.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, TypeAlias, runtime_checkable

import numpy as np

JsonValue: TypeAlias = "bool | int | float | str | list[JsonValue] | dict[str, JsonValue] | None"

#: Decimals a float keeps in metrics.json.
DECIMALS = 6


class _Absent:
    """The marker of a key left out of its object."""

    def __repr__(self) -> str:
        return "ABSENT"


#: ``rule(none_as=ABSENT)``: a None field is left out of its object.
ABSENT = _Absent()


@dataclass(frozen=True)
class Rule:
    """How one dataclass field is written.

    Attributes:
        none_as: what None is written as (null by default; :data:`ABSENT` leaves the key out).
        omit_empty: an empty mapping is left out.
        inline: the field (a dataclass) writes its fields into the parent object instead of its own.
        last: written after the fields of the subclasses (a base class's figures that close the object).
    """

    none_as: JsonValue | _Absent = None
    omit_empty: bool = False
    inline: bool = False
    last: bool = False


_KEY = "ofnav.json"


def rule(
    *,
    none_as: JsonValue | _Absent = None,
    omit_empty: bool = False,
    inline: bool = False,
    last: bool = False,
) -> Mapping[str, Rule]:
    """Field metadata: ``x: float | None = field(metadata=rule(none_as=ABSENT))``."""
    return {_KEY: Rule(none_as, omit_empty, inline, last)}


@runtime_checkable
class _WritesItself(Protocol):
    def as_dict(self) -> Mapping[str, Any]: ...


def to_json(value: object) -> JsonValue:
    """``value`` as a JSON value (see the module docstring); raises TypeError for anything else."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return round(float(value), DECIMALS) if math.isfinite(value) else None
    if isinstance(value, _WritesItself):
        return {str(k): to_json(v) for k, v in value.as_dict().items()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return object_to_json(value)
    if isinstance(value, Mapping):
        return {str(k): to_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_json(v) for v in value]
    raise TypeError(f"cannot write a {type(value).__name__} to JSON: {value!r}")


def object_to_json(value: Any) -> dict[str, JsonValue]:
    """A dataclass instance as a JSON object (see the module docstring)."""
    if not dataclasses.is_dataclass(value) or isinstance(value, type):
        raise TypeError(f"not a dataclass instance: {value!r}")
    out: dict[str, JsonValue] = {}
    closing: dict[str, JsonValue] = {}
    for f in dataclasses.fields(value):
        how: Rule = f.metadata.get(_KEY, Rule())
        item = getattr(value, f.name)
        target = closing if how.last else out
        if item is None:
            if not isinstance(how.none_as, _Absent):
                target[f.name] = copy.deepcopy(how.none_as)
        elif how.omit_empty and isinstance(item, Mapping) and not item:
            continue
        elif how.inline:
            written = to_json(item)
            if not isinstance(written, dict):
                raise TypeError(f"{f.name}: only an object can be written inline, got {written!r}")
            target.update(written)
        else:
            target[f.name] = to_json(item)
    return out | closing
