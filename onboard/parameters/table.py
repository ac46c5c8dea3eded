"""The tunables' current values over a settings dataclass: read, checked, set, and applied back.

A :class:`ParameterTable` is made from the specs and the flight software's settings as they are (the
defaults are the settings' own values, so a table never disagrees with the code). Setting a value
checks it against its spec and then against the settings themselves: a value in range that the
settings' own checks refuse (a dataclass ``__post_init__``) is refused with their reason. Pure: no
files, no clock.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, is_dataclass, replace
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from onboard.parameters.spec import ParameterSpec, ParamKind

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

Settings = TypeVar("Settings", bound="DataclassInstance")


@dataclass(frozen=True)
class SetResult:
    """What a set did.

    Attributes:
        accepted: the value was taken.
        value: the parameter's value now (the new one, or the one it kept).
        reason: why it was refused, in the operator's words ("" when accepted).
    """

    accepted: bool
    value: float
    reason: str = ""


def _field_value(settings: object, path: str) -> object:
    node: object = settings
    for part in path.split("."):
        if not (is_dataclass(node) and part in {f.name for f in fields(node)}):
            raise ValueError(f"no setting {path!r} (at {part!r})")
        node = getattr(node, part)
    return node


def _with_value(settings: Any, parts: Sequence[str], value: object) -> Any:
    """``settings`` with the field at ``parts`` replaced (each dataclass on the way rebuilt, so that its
    own checks run)."""
    head = parts[0]
    if len(parts) == 1:
        return replace(settings, **{head: value})
    return replace(settings, **{head: _with_value(getattr(settings, head), parts[1:], value)})


def _as_number(value: object, spec: ParameterSpec) -> float:
    """A setting's value as the parameter's number (bool and int fields are INT32, float fields REAL32)."""
    if isinstance(value, bool | int):
        if spec.kind is not ParamKind.INT32:
            raise ValueError(f"{spec.name}: {spec.path} is a whole number, the parameter must be INT32")
        return float(value)
    if isinstance(value, float):
        if spec.kind is not ParamKind.REAL32:
            raise ValueError(f"{spec.name}: {spec.path} is a float, the parameter must be REAL32")
        return value
    raise ValueError(f"{spec.name}: {spec.path} is a {type(value).__name__}, not a number")


def _as_setting(number: float, like: object) -> object:
    """``number`` in the type of the setting it replaces."""
    if isinstance(like, bool):
        return bool(number)
    if isinstance(like, int):
        return int(number)
    return float(number)


class ParameterTable(Generic[Settings]):
    """The tunables of one settings object, by name and by index (their order in ``specs``).

    Args:
        specs: the parameters; their names unique, their paths fields of ``settings``.
        settings: the settings as they are; each parameter's default is its value there.

    The defaults need not lie in the ranges: a range bounds what a user sets, while the code (a test
    flight, say) may fly any value its settings accept.

    Raises:
        ValueError: a duplicate name, a path that is not a numeric field, or a kind that does not match
            the field's type.
    """

    def __init__(self, specs: Sequence[ParameterSpec], settings: Settings) -> None:
        self._specs = tuple(specs)
        self._index: dict[str, int] = {}
        for i, spec in enumerate(self._specs):
            if spec.name in self._index:
                raise ValueError(f"parameter {spec.name} is listed twice")
            self._index[spec.name] = i
        self._like = [_field_value(settings, spec.path) for spec in self._specs]
        self._defaults = tuple(
            _as_number(like, spec) for like, spec in zip(self._like, self._specs, strict=True)
        )
        self._values = list(self._defaults)
        self._settings = settings

    def __len__(self) -> int:
        return len(self._specs)

    @property
    def specs(self) -> tuple[ParameterSpec, ...]:
        return self._specs

    def index_of(self, name: str) -> int | None:
        """The index of the parameter ``name``, None when there is none."""
        return self._index.get(name)

    def spec(self, index: int) -> ParameterSpec:
        return self._specs[index]

    def value(self, index: int) -> float:
        return self._values[index]

    def default(self, index: int) -> float:
        return self._defaults[index]

    @property
    def settings(self) -> Settings:
        """The settings with every parameter's current value."""
        return self._settings

    def set(self, index: int, value: float) -> SetResult:
        """Set parameter ``index`` to ``value`` if its spec and the settings accept it."""
        spec = self._specs[index]
        reason = spec.rejection(value)
        if reason is None:
            try:
                settings = _with_value(
                    self._settings, spec.path.split("."), _as_setting(value, self._like[index])
                )
            except ValueError as error:
                reason = f"{spec.name}: {error}"
        if reason is not None:
            return SetResult(False, self._values[index], reason)
        self._settings = settings
        self._values[index] = float(value)
        return SetResult(True, self._values[index])

    def changed(self) -> dict[str, float]:
        """The parameters whose value differs from the default, by name (what a store keeps)."""
        return {
            spec.name: value
            for spec, value, default in zip(self._specs, self._values, self._defaults, strict=True)
            if value != default
        }

    def load(self, values: Mapping[str, float]) -> list[str]:
        """Set the stored ``values``; returns what could not be set, one sentence each (an unknown name
        or a refused value: the rest is still set)."""
        problems: list[str] = []
        for name, value in values.items():
            index = self.index_of(name)
            if index is None:
                problems.append(f"{name}: no such parameter (ignored)")
                continue
            result = self.set(index, value)
            if not result.accepted:
                problems.append(f"{result.reason} (kept {result.value:g})")
        return problems
