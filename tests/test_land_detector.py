"""The land detector on synthetic flights: a touchdown, a hover, slow descents, a bounce, a take-off."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.modes.land_detector import LandDetector, LandDetectorParams

HOVER_THRUST_N = 0.65 * 9.80665
PERIOD_US = 20_000  # the 50 Hz control loop


def airborne_detector() -> LandDetector:
    """A detector that has seen a take-off (the thrust went above hover)."""
    detector = LandDetector()
    assert detector.update(0, 0.0, 1.2 * HOVER_THRUST_N, HOVER_THRUST_N, np.zeros(3), False) is False
    return detector


def test_starts_landed_and_stays_landed_with_the_rotors_idle() -> None:
    detector = LandDetector()
    assert detector.landed
    for k in range(100):
        assert detector.update(k * PERIOD_US, 0.0, 0.5, HOVER_THRUST_N, np.zeros(3), False)


def test_take_off_clears_landed_as_soon_as_the_thrust_exceeds_hover() -> None:
    detector = LandDetector()
    assert detector.update(0, 0.0, 0.99 * HOVER_THRUST_N, HOVER_THRUST_N, np.zeros(3), False)
    assert not detector.update(PERIOD_US, 0.0, 1.01 * HOVER_THRUST_N, HOVER_THRUST_N, np.zeros(3), False)


def test_touchdown_is_detected_within_1_s() -> None:
    # Descending at 0.25 m/s (the final landing rate) on the hover thrust; at t = 2 s the legs touch:
    # the climb rate stops within 0.1 s, the climb-rate loop now pushes down into the ground, so the
    # commanded thrust drops to 0.92 of hover at once and keeps falling as its integrator winds down.
    rng = np.random.default_rng(7)
    detector = airborne_detector()
    contact_s = 2.0
    detected_s = None
    for k in range(1, 250):
        t = k * PERIOD_US / 1e6
        since_contact = t - contact_s
        if since_contact < 0:
            climb, thrust = -0.25, HOVER_THRUST_N
        else:
            climb = -0.25 * math.exp(-since_contact / 0.03)
            thrust = (0.92 - 0.04 * since_contact) * HOVER_THRUST_N
        climb += 0.02 * rng.standard_normal()
        rates = 0.05 * rng.standard_normal(3)
        if detector.update(k * PERIOD_US, climb, thrust, HOVER_THRUST_N, rates, True):
            detected_s = t
            break
    assert detected_s is not None
    print(f"touchdown detected {detected_s - contact_s:.2f} s after contact")
    # Confirmed over 0.5 s (so not at once), and within 1 s.
    assert 0.5 <= detected_s - contact_s <= 1.0


@pytest.mark.parametrize("descending_commanded", [False, True])
def test_hovering_is_not_landed(descending_commanded: bool) -> None:
    # 30 s of hover with estimate noise and thrust wobble, even if a descent were being commanded.
    rng = np.random.default_rng(11)
    detector = airborne_detector()
    for k in range(1, 1500):
        climb = 0.04 * rng.standard_normal()
        thrust = HOVER_THRUST_N * (1.0 + 0.03 * rng.standard_normal())
        rates = 0.1 * rng.standard_normal(3)
        assert not detector.update(k * PERIOD_US, climb, thrust, HOVER_THRUST_N, rates, descending_commanded)


@pytest.mark.parametrize("descent_mps", [0.15, 0.25, 0.4, 0.5])
def test_slow_descent_is_not_landed(descent_mps: float) -> None:
    # A steady descent needs slightly less than the hover thrust (drag helps), never 10 % less.
    rng = np.random.default_rng(13)
    detector = airborne_detector()
    for k in range(1, 1000):
        climb = -descent_mps + 0.02 * rng.standard_normal()
        thrust = HOVER_THRUST_N * (0.97 + 0.02 * rng.standard_normal())
        assert not detector.update(k * PERIOD_US, climb, thrust, HOVER_THRUST_N, np.zeros(3), True)


def test_a_brief_stop_in_the_air_is_not_confirmed() -> None:
    # The bottom of a bounce: still and on low thrust for 0.3 s, then climbing again on high thrust.
    detector = airborne_detector()
    k = 1
    for _ in range(15):
        assert not detector.update(
            k * PERIOD_US, 0.0, 0.6 * HOVER_THRUST_N, HOVER_THRUST_N, np.zeros(3), True
        )
        k += 1
    assert not detector.update(k * PERIOD_US, 0.3, 1.1 * HOVER_THRUST_N, HOVER_THRUST_N, np.zeros(3), True)
    # A fresh still period needs the full confirmation time again: 0.5 s after its first sample.
    for _ in range(25):
        k += 1
        assert not detector.update(
            k * PERIOD_US, 0.0, 0.6 * HOVER_THRUST_N, HOVER_THRUST_N, np.zeros(3), True
        )
    k += 1
    assert detector.update(k * PERIOD_US, 0.0, 0.6 * HOVER_THRUST_N, HOVER_THRUST_N, np.zeros(3), True)


def test_no_landing_without_a_commanded_descent_rotation_or_climb_rate() -> None:
    # Still and low thrust each time; (climb rate [m/s], body rates [rad/s], descent commanded).
    cases = [
        (0.0, np.zeros(3), False),
        (0.0, np.array([0.0, 0.5, 0.0]), True),
        (math.nan, np.zeros(3), True),
    ]
    for climb_rate_mps, rates_frd_radps, descending_commanded in cases:
        detector = airborne_detector()
        for k in range(1, 100):
            assert not detector.update(
                k * PERIOD_US,
                climb_rate_mps=climb_rate_mps,
                thrust_cmd_n=0.6 * HOVER_THRUST_N,
                hover_thrust_n=HOVER_THRUST_N,
                rates_frd_radps=rates_frd_radps,
                descending_commanded=descending_commanded,
            )


def test_time_going_back_raises() -> None:
    detector = airborne_detector()
    detector.update(PERIOD_US, 0.0, HOVER_THRUST_N, HOVER_THRUST_N, np.zeros(3), False)
    with pytest.raises(ValueError, match="back"):
        detector.update(0, 0.0, HOVER_THRUST_N, HOVER_THRUST_N, np.zeros(3), False)


@pytest.mark.parametrize(
    "field, value",
    [
        ("max_climb_rate_mps", 0.0),
        ("low_thrust_fraction", 1.0),
        ("max_rate_radps", math.nan),
        ("confirm_time_s", -1),
    ],
)
def test_bad_params_raise(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        LandDetectorParams(**{field: value})
