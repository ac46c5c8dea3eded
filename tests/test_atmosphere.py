"""The standard atmosphere (protocol/geometry/atmosphere.py): figures, inverse, floats and arrays alike."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.geometry import atmosphere


def test_sea_level_and_known_figures() -> None:
    assert atmosphere.pressure_hpa(0.0) == pytest.approx(1013.25)
    assert atmosphere.temperature_k(0.0) == pytest.approx(288.15)
    # U.S. Standard Atmosphere 1976 tables: 898.75 hPa at 1000 m, 701.09 hPa at 3000 m.
    assert atmosphere.pressure_hpa(1000.0) == pytest.approx(898.75, abs=0.02)
    assert atmosphere.pressure_hpa(3000.0) == pytest.approx(701.09, abs=0.02)


def test_floats_and_arrays_give_the_same_bits() -> None:
    altitudes = np.random.default_rng(2).uniform(-500.0, 9000.0, 1000)
    pressures = np.asarray(atmosphere.pressure_hpa(altitudes))
    temperatures = np.asarray(atmosphere.temperature_k(altitudes))
    back = np.asarray(atmosphere.altitude_msl_m(pressures))
    for k, altitude in enumerate(altitudes.tolist()):
        assert atmosphere.pressure_hpa(altitude) == pressures[k]
        assert atmosphere.temperature_k(altitude) == temperatures[k]
        assert atmosphere.altitude_msl_m(float(pressures[k])) == back[k]
    np.testing.assert_allclose(back, altitudes, atol=1e-6)


def test_height_above_a_reference() -> None:
    reference = float(atmosphere.pressure_hpa(40.0))
    assert atmosphere.height_above_reference_m(float(atmosphere.pressure_hpa(52.0)), reference) == (
        pytest.approx(12.0, abs=1e-9)
    )
