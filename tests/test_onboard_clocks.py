"""The onboard node's two clocks: its tasks run on its own clock, the estimators on the sensors' time
stamps. In real time the simulator's clock (like a separate sensor board's) started at another moment
than the onboard's; whichever is ahead, the vehicle standing on the ground has a healthy vision
estimate, as in lockstep where the two clocks are one."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from onboard.node import OnboardConfig, OnboardNode
from onboard.process import onboard_config_from
from protocol.conventions import GRAVITY_MPS2
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.runtime.config import OfnavConfig, RatesSection
from protocol.topics import Link, Topics

PERIOD_US = 20_000
START_US = 10_000_000
#: A level vehicle facing north: the specific force points up (-z in FRD), the field north and down.
ACCEL_B_MPS2 = np.array([0.0, 0.0, -GRAVITY_MPS2])
MAG_B_GAUSS = np.array([0.2, 0.0, 0.4])
PRESSURE_HPA = 1013.0


def stand_on_the_ground(offset_us: int, seconds: float) -> OnboardNode:
    """An onboard node fed a level vehicle's IMU and barometer at 50 Hz, stamped ``offset_us`` ahead of
    the node's clock, its control task run at 50 Hz."""
    return standing_rig(offset_us, seconds)[0]


def standing_rig(offset_us: int, seconds: float) -> tuple[OnboardNode, dict[Link, InMemoryBus]]:
    """:func:`stand_on_the_ground`'s node and its buses."""
    clock = SimClock(START_US)
    topics = Topics("1")
    buses = {link: InMemoryBus(clock) for link in Link}
    node = OnboardNode(OnboardConfig(), buses, clock, topics)
    sensors = MavlinkCodec(1, 1)
    rng = np.random.default_rng(7)
    for _ in range(round(seconds * 1e6 / PERIOD_US)):
        now = clock.now_us()
        stamp = now + offset_us
        a = ACCEL_B_MPS2 + rng.normal(0.0, 0.02, 3)
        g = rng.normal(0.0, 0.002, 3)
        m = MAG_B_GAUSS
        imu = mavlink.MAVLink_highres_imu_message(
            time_usec=stamp,
            xacc=a[0],
            yacc=a[1],
            zacc=a[2],
            xgyro=g[0],
            ygyro=g[1],
            zgyro=g[2],
            xmag=m[0],
            ymag=m[1],
            zmag=m[2],
            abs_pressure=0.0,
            diff_pressure=0.0,
            pressure_alt=float("nan"),
            temperature=float("nan"),
            fields_updated=0x1FF,
        )
        pressure = mavlink.MAVLink_scaled_pressure_message(stamp // 1000, PRESSURE_HPA, 0.0, 2000, 0)
        for message in (imu, pressure):
            buses[Link.WIRING].publish(topics.sensors, sensors.encode(message))
        buses[Link.WIRING].deliver_due(now)
        for task in node.periodic_tasks():
            if task.name == "control":
                task.callback(now)
        clock.advance_to(now + PERIOD_US)
    return node, buses


@pytest.mark.parametrize("offset_s", [-3.0, 0.0, 3.0])
def test_the_vision_estimate_on_the_ground_is_healthy_whichever_clock_is_ahead(offset_s: float) -> None:
    node = stand_on_the_ground(round(offset_s * 1e6), seconds=3.0)
    now = node.clock.now_us()
    estimate = node.estimate(now)
    assert node.ahrs.initialised and node.vision is not None and node.vision.initialised
    assert estimate.healthy
    assert estimate.height_m == pytest.approx(node.config.resting_height_m, abs=0.05)
    np.testing.assert_allclose(estimate.velocity_ned_mps, 0.0, atol=0.05)
    # The estimators' "now" is the sensors' time: the latest sample's, give or take a period.
    assert abs(node.sensor_time_us(now) - (now + round(offset_s * 1e6))) <= PERIOD_US


def test_the_configured_imu_rate_reaches_the_vision_estimator() -> None:
    config = replace(OfnavConfig(), rates=replace(RatesSection(), imu=100.0, control=100.0))
    clock = SimClock(START_US)
    buses = {link: InMemoryBus(clock) for link in Link}
    node = OnboardNode(onboard_config_from(config, bytes(32)), buses, clock, Topics("1"))
    assert node.vision is not None and node.vision.ekf.params.imu_rate_hz == 100.0
    assert [task.period_us for task in node.periodic_tasks() if task.name == "control"] == [10_000]
