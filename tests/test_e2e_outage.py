"""End to end: radio outages and loss the failsafe must ride through: a 4 s outage, and 30 % random loss
each way for 20 s, in a hover. No EMERGENCY_LAND, the session kept, traffic back after the outage.

On the vision estimator: its flow comes over the radio, so the outage takes the flow away too, and the
hover flies blind (level, height on the barometer) until the flow returns; under 5 s of that is ridden
through as the link's loss is."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from protocol.runtime.link_requests import LinkRequest
from tests.e2e_figures import record
from tests.e2e_system import System

#: How long the 30 % loss lasts [s]. The uplink carries at least 10 messages a second (the flow
#: fields, the heartbeats): 5 s without one at 30 % loss has a chance of 0.3^50, about 1e-26, so a
#: longer loss would show nothing more; the loss fraction and the telemetry count need a few hundred
#: datagrams, which 20 s gives.
LOSS_S = 20.0

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def hovering(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    with System(tmp_path_factory.mktemp("outage")) as system:
        system.take_off(1.5)
        yield system


def test_a_4_s_outage_does_not_trigger_the_failsafe(hovering: System) -> None:
    system = hovering
    start = time.monotonic_ns()
    system.ctl.link(LinkRequest.cut())
    time.sleep(4.0)
    restored = time.monotonic_ns()
    system.ctl.link(LinkRequest.restore())
    gap = system.wait_event("onboard", "uplink_gap", timeout_s=10.0, after_mono_ns=restored)
    downlink = system.wait_event("ground", "downlink_gap", timeout_s=10.0, after_mono_ns=restored)
    time.sleep(2.0)
    assert not system.events("onboard", "uplink_lost", start)
    assert [m["mode"] for m in system.events("onboard", "mode", start)] == []
    assert gap["silence_s"] < 5.0
    # The Zenoh session outlived the outage (lease 10 s): no link went down.
    assert not [e for e in system.events("onboard", "link", start) if e["link"] == "radio"]
    record(
        "outage_4s",
        uplink_silence_s=gap["silence_s"],
        uplink_back_after_restore_s=round((gap["mono_ns"] - restored) / 1e9, 3),
        downlink_back_after_restore_s=round((downlink["mono_ns"] - restored) / 1e9, 3),
    )


def test_30_percent_loss_for_20_s_does_not_trigger_the_failsafe(hovering: System) -> None:
    system = hovering
    start = time.monotonic_ns()
    before = system.ctl.ground_status()
    at_start = system.ctl.link(LinkRequest.loss(30.0)).directions
    time.sleep(LOSS_S)
    status = system.ctl.link(LinkRequest.loss(0.0))
    after = system.ctl.ground_status()
    assert not system.events("onboard", "uplink_lost", start)
    assert [m["mode"] for m in system.events("onboard", "mode", start)] == []
    assert after.vehicle.mode == "HOVER"
    up, down = (
        {
            k: getattr(status.directions[d].counters, k) - getattr(at_start[d].counters, k)
            for k in ("passed", "dropped_loss")
        }
        for d in ("uplink", "downlink")
    )
    lost_fraction = down["dropped_loss"] / (down["dropped_loss"] + down["passed"])
    assert 0.2 < lost_fraction < 0.4  # the loss was in force: 30 % of the downlink's datagrams
    gaps = [e["silence_s"] for e in system.events("onboard", "uplink_gap", start)]
    telemetry = after.radio.received - before.radio.received
    assert telemetry > 0.5 * LOSS_S * 20  # ATTITUDE and LOCAL_POSITION_NED at 10 Hz, 30 % lost
    assert after.radio.dropped == 0  # lost is lost, but nothing arrived broken
    record(
        "loss_30pct_20s",
        longest_uplink_silence_s=max(gaps, default=None),
        uplink_silences_over_1s=len(gaps),
        downlink_messages_received=telemetry,
        emulator_uplink=up,
        emulator_downlink=down,
        onboard_radio=system.last_status("onboard")["radio"],
    )
    system.land()
