"""What one tunable is: its MAVLink name and type, unit, range, what it sets and when that takes effect."""

from __future__ import annotations

import enum
import math
import re
from dataclasses import dataclass

from protocol.mavlink import ofnav as mavlink

#: The longest parameter name PARAM_VALUE carries (param_id is char[16], without a terminator when full).
MAX_NAME_LENGTH = 16
_NAME = re.compile(r"[A-Z][A-Z0-9_]*")


class ParamKind(enum.Enum):
    """The MAVLink type a parameter travels as; whole numbers (and switches) are INT32, the rest REAL32."""

    REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
    INT32 = mavlink.MAV_PARAM_TYPE_INT32

    @property
    def mav_param_type(self) -> int:
        return int(self.value)


class Effect(enum.Enum):
    """When a new value is flown."""

    #: At once: the flight software's cores read it from the next control period on.
    IMMEDIATE = "immediately"
    #: At the next start of the flight software (the value is kept in the parameter file meanwhile).
    RESTART = "at the next restart"


@dataclass(frozen=True)
class ParameterSpec:
    """One tunable.

    Attributes:
        name: the MAVLink name: capitals, digits and '_', at most 16 characters.
        path: the field it sets in the flight software's settings, dotted (``modes.link_loss_timeout_s``
            is ``OnboardConfig.modes.link_loss_timeout_s``); its current value there is the default.
        unit: SI unit of the value ("m/s", "s", "rad", "1/s", "" for a number or a switch).
        minimum, maximum: the accepted values, inclusive.
        description: what it does, for the operator (a ground station shows it).
        kind: the MAVLink type; INT32 values must be whole numbers (a bool field is an INT32 in [0, 1]).
        effect: when a new value is flown.
    """

    name: str
    path: str
    unit: str
    minimum: float
    maximum: float
    description: str
    kind: ParamKind = ParamKind.REAL32
    effect: Effect = Effect.IMMEDIATE

    def __post_init__(self) -> None:
        if not (len(self.name) <= MAX_NAME_LENGTH and _NAME.fullmatch(self.name)):
            raise ValueError(
                f"parameter name {self.name!r} must be 1-{MAX_NAME_LENGTH} capitals, digits or '_', "
                "starting with a capital"
            )
        if not (math.isfinite(self.minimum) and math.isfinite(self.maximum) and self.minimum <= self.maximum):
            raise ValueError(
                f"{self.name}: the range [{self.minimum}, {self.maximum}] must be finite and ordered"
            )
        if self.kind is ParamKind.INT32 and not (
            float(self.minimum).is_integer() and float(self.maximum).is_integer()
        ):
            raise ValueError(f"{self.name}: an INT32 parameter's range must be whole numbers")

    def rejection(self, value: float) -> str | None:
        """Why ``value`` cannot be set (None when it can): the operator's words, naming the parameter."""
        if not math.isfinite(value):
            return f"{self.name}: {value} is not a number"
        if self.kind is ParamKind.INT32 and not float(value).is_integer():
            return f"{self.name}: must be a whole number, got {value:g}"
        if not self.minimum <= value <= self.maximum:
            unit = f" {self.unit}" if self.unit else ""
            return f"{self.name}: {value:g} is outside [{self.minimum:g}, {self.maximum:g}]{unit}"
        return None
