"""The International Standard Atmosphere below 11 km: pressure and pressure altitude.

Used by the simulated barometer (altitude to pressure) and by the flight software (pressure to height
above the take-off point). A float is worked out on floats (one sample at a time, where numpy's
per-call cost would be most of the work), an array with numpy: the same formula and result.
"""

from __future__ import annotations

import math

import numpy as np

#: Sea-level standard pressure [hPa], temperature [K] and lapse rate [K/m].
P0_HPA = 1013.25
T0_K = 288.15
LAPSE_K_PER_M = 0.0065
#: g M / (R L) for dry air: the exponent of the barometric formula (dimensionless).
_EXPONENT = 5.255877


def pressure_hpa(altitude_msl_m: float | np.ndarray) -> float | np.ndarray:
    """Static pressure [hPa] at an altitude above mean sea level [m]."""
    return P0_HPA * _power(1.0 - LAPSE_K_PER_M * _operand(altitude_msl_m) / T0_K, _EXPONENT)


def temperature_k(altitude_msl_m: float | np.ndarray) -> float | np.ndarray:
    """Standard temperature [K] at an altitude above mean sea level [m]."""
    return T0_K - LAPSE_K_PER_M * _operand(altitude_msl_m)


def altitude_msl_m(p_hpa: float | np.ndarray) -> float | np.ndarray:
    """Pressure altitude [m] of a static pressure [hPa] (inverse of :func:`pressure_hpa`)."""
    return (T0_K / LAPSE_K_PER_M) * (1.0 - _power(_operand(p_hpa) / P0_HPA, 1.0 / _EXPONENT))


def _operand(value: float | np.ndarray) -> float | np.ndarray:
    """A float as it is, anything else as an array."""
    return value if isinstance(value, float) else np.asarray(value)


def _power(base: float | np.ndarray, exponent: float) -> float | np.ndarray:
    """base ** exponent: math.pow for a float (the same C pow as numpy's, without its per-call cost)."""
    return math.pow(base, exponent) if isinstance(base, float) else base**exponent


def height_above_reference_m(p_hpa: float, reference_hpa: float) -> float:
    """Height [m] above the place where the pressure was ``reference_hpa`` (e.g. the take-off point)."""
    return float(altitude_msl_m(p_hpa) - altitude_msl_m(reference_hpa))
