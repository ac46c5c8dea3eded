"""Reading the arguments of a request (a JSON object, or a table of a scenario file) into typed values.

Each reader takes the table and a key and returns the value as its type, or raises
:class:`RequestError` naming the key and saying what is wrong, in the same words everywhere (the
ground's control link, the link emulator's, and the scenario files): ``height_m: must be a positive
number, got -1``. Missing optional arguments give their default; unknown keys are refused by
:func:`refuse_unknown`, so a misspelt argument is never silently ignored.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from typing import Any

_MISSING: Any = object()


class RequestError(ValueError):
    """A request that cannot be carried out as asked.

    Attributes:
        key: the argument at fault ("" for the request as a whole).
        reason: what is wrong with it.
    """

    def __init__(self, key: str, reason: str) -> None:
        self.key = key
        self.reason = reason
        super().__init__(f"{key}: {reason}" if key else reason)

    def within(self, where: str) -> RequestError:
        """The same error with ``where`` (the request's name, or its place in a file) before the key."""
        return RequestError(f"{where}.{self.key}" if self.key else where, self.reason)


def _present(table: Mapping[str, Any], key: str, default: Any) -> Any:
    if key in table:
        return table[key]
    if default is _MISSING:
        raise RequestError(key, "missing (required)")
    return default


def _is_number(value: Any) -> bool:
    """A finite int or float (an int too large for a float is not: JSON carries any integer)."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def number(
    table: Mapping[str, Any],
    key: str,
    default: float = _MISSING,
    *,
    positive: bool = False,
    minimum: float | None = None,
    maximum: float | None = None,
) -> float:
    """A finite number (an int is a fine float; a bool is not a number); ``default`` when absent."""
    if key not in table and default is not _MISSING:
        return float(default)
    value = _present(table, key, default)
    if not _is_number(value):
        raise RequestError(key, f"must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise RequestError(key, f"must be a positive number, got {value!r}")
    if minimum is not None and value < minimum:
        raise RequestError(key, f"must be >= {minimum:g}, got {value!r}")
    if maximum is not None and value > maximum:
        raise RequestError(key, f"must be <= {maximum:g}, got {value!r}")
    return float(value)


def optional_number(table: Mapping[str, Any], key: str) -> float | None:
    """A finite number, or None when absent (or null)."""
    if table.get(key) is None:
        return None
    return number(table, key)


def in_range(table: Mapping[str, Any], key: str, default: float, low: float, high: float) -> float:
    """A number in [low, high] (a stick, a fraction)."""
    value = number(table, key, default)
    if not low <= value <= high:
        raise RequestError(key, f"must be in [{low:g}, {high:g}], got {value!r}")
    return value


def boolean(table: Mapping[str, Any], key: str, default: Any = _MISSING) -> bool:
    value = _present(table, key, default)
    if not isinstance(value, bool):
        raise RequestError(key, f"must be true or false, got {value!r}")
    return value


def vector(table: Mapping[str, Any], key: str, n: int) -> tuple[float, ...]:
    """A list of ``n`` finite numbers (required)."""
    value = _present(table, key, _MISSING)
    if not isinstance(value, list | tuple) or len(value) != n or not all(_is_number(v) for v in value):
        raise RequestError(key, f"must be a list of {n} finite numbers, got {value!r}")
    return tuple(float(v) for v in value)


def pair(table: Mapping[str, Any], key: str) -> tuple[float, float]:
    """Two finite numbers, (north, east) say (required)."""
    a, b = vector(table, key, 2)
    return a, b


def choice(table: Mapping[str, Any], key: str, choices: Collection[str], default: Any = _MISSING) -> str:
    """One of ``choices``."""
    value = _present(table, key, default)
    if not isinstance(value, str) or value not in choices:
        raise RequestError(key, f"must be one of {', '.join(choices)}; got {value!r}")
    return value


def text(table: Mapping[str, Any], key: str, default: Any = _MISSING) -> str:
    value = _present(table, key, default)
    if not isinstance(value, str):
        raise RequestError(key, f"must be a string, got {value!r}")
    return value


def refuse_unknown(table: Mapping[str, Any], known: Collection[str]) -> None:
    """RequestError for the first key of ``table`` that is not in ``known``."""
    unknown = sorted(set(table) - set(known))
    if unknown:
        listed = ", ".join(sorted(known)) or "none"
        raise RequestError(unknown[0], f"unknown argument (known: {listed})")
