"""The give-way gate, stepped through time: accept, reject, give way after the timeout, start afresh."""

from __future__ import annotations

import math

import pytest

from onboard.estimation.give_way_gate import GateVerdict, GiveWayGate

THRESHOLD = 10.83  # chi-square 99.9 %, 1 dof
TIMEOUT_S = 1.0
PERIOD_US = 20_000  # 50 Hz


def test_a_gate_steps_through_accept_reject_give_way_and_accept_again() -> None:
    gate = GiveWayGate(THRESHOLD, TIMEOUT_S)
    t = 0
    # Measurements that agree with the estimate pass.
    assert gate.check(1.0, t) is GateVerdict.ACCEPT
    assert gate.check(THRESHOLD, t + PERIOD_US) is GateVerdict.ACCEPT  # on the threshold: in
    assert gate.rejecting_since_us is None
    # The estimate goes wrong (or the sensor steps): every sample is rejected for a second...
    t = 1_000_000
    for k in range(50):
        assert gate.check(50.0, t + k * PERIOD_US) is GateVerdict.REJECT, k
    assert gate.rejecting_since_us == t
    # ...and the sample a full second after the first rejection is taken, the covariance inflated.
    assert gate.check(50.0, t + 50 * PERIOD_US) is GateVerdict.FORCE
    # The gate starts afresh: the next outlier is rejected again, a good sample accepted.
    assert gate.rejecting_since_us is None
    assert gate.check(50.0, t + 51 * PERIOD_US) is GateVerdict.REJECT
    assert gate.check(2.0, t + 52 * PERIOD_US) is GateVerdict.ACCEPT


def test_one_good_sample_restarts_the_timeout() -> None:
    gate = GiveWayGate(THRESHOLD, TIMEOUT_S)
    assert gate.check(50.0, 0) is GateVerdict.REJECT
    assert gate.check(50.0, 900_000) is GateVerdict.REJECT
    assert gate.check(1.0, 920_000) is GateVerdict.ACCEPT
    # 1.02 s after the first outlier, but 0.02 s after the latest good sample: still rejected.
    assert gate.check(50.0, 1_020_000) is GateVerdict.REJECT
    assert gate.check(50.0, 2_000_000) is GateVerdict.REJECT
    assert gate.check(50.0, 2_020_000) is GateVerdict.FORCE


def test_a_reset_forgets_the_rejections() -> None:
    gate = GiveWayGate(THRESHOLD, TIMEOUT_S)
    assert gate.check(50.0, 0) is GateVerdict.REJECT
    gate.reset()
    assert gate.rejecting_since_us is None
    # Without the reset this sample would be forced (1 s after the first rejection).
    assert gate.check(50.0, 1_000_000) is GateVerdict.REJECT


def test_a_nan_nis_does_not_pass() -> None:
    gate = GiveWayGate(THRESHOLD, TIMEOUT_S)
    assert gate.check(math.nan, 0) is GateVerdict.REJECT


def test_judge_gates_a_measurement_of_several_vectors_on_whether_any_passed() -> None:
    gate = GiveWayGate(13.82, 0.25)
    assert gate.judge(False, 0) is GateVerdict.REJECT
    assert gate.judge(False, 100_000) is GateVerdict.REJECT
    assert gate.judge(False, 250_000) is GateVerdict.FORCE
    assert gate.judge(True, 350_000) is GateVerdict.ACCEPT


@pytest.mark.parametrize(
    "threshold, timeout_s, name",
    [
        (0.0, 1.0, "threshold"),
        (math.nan, 1.0, "threshold"),
        (10.0, 0.0, "timeout_s"),
        (10.0, math.inf, "timeout_s"),
    ],
)
def test_bad_settings_raise_naming_them(threshold: float, timeout_s: float, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        GiveWayGate(threshold, timeout_s)
