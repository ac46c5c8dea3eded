"""The system in Docker containers, as docker-compose.yml runs it: `docker-compose up` brings the four
processes up in their containers, the GCS and MAVLink ports are published on 127.0.0.1 only (a MAVLink
client on the host hears the vehicle through its port), a take-off, hover and
landing commanded over the radio work, disconnecting the onboard's container from the radio network
(`docker network disconnect`) starts the emergency landing 5.0 s after its last valid uplink, and
`docker-compose down` leaves nothing of the project behind.

Docker is made to work by scripts/docker/setup.sh when it does not yet (CI runs it before the tests);
when it cannot be, every test here fails with the reason. The image is built once per run from this
checkout (scripts/docker/build.sh) under a tag of its own, removed at the end.

The configuration is config/ofnav.toml as it stands: the vehicle flies on the vision estimator, the
ground's optic flow computed from the simulator's video, all in their containers."""

from __future__ import annotations

import os
import socket
import time
import urllib.error
import urllib.request
from collections.abc import Iterator

import numpy as np
import pytest
from pymavlink import mavutil

from protocol.mavlink import ofnav as mavlink
from protocol.runtime.link_requests import LinkRequest
from tests.compose_system import NETWORKS, SERVICES, ComposeSystem, Docker, DockerUnavailableError
from tests.e2e_figures import record
from tests.e2e_system import heartbeat_age_s, truth_of

pytestmark = [pytest.mark.e2e, pytest.mark.compose]

LINK_LOSS_TIMEOUT_S = 5.0
#: The tolerance on the failsafe's timing, from the onboard's own log times.
TOLERANCE_S = 0.1
#: The longest the ground leaves the radio silent while it is up: its heartbeat period (2 Hz,
#: config/ofnav.toml rates.gcs_heartbeat) and a margin for a loaded machine.
UPLINK_GAP_NS = 700_000_000
RNG = np.random.default_rng(20240611)


@pytest.fixture(scope="module")
def image() -> Iterator[str]:
    """The image of this checkout, built once for every test here."""
    docker = Docker()
    tag = f"ofnav-test:{os.getpid()}"
    problem = None
    try:
        docker.ensure()
        build_s = docker.build(tag)
    except DockerUnavailableError as error:
        problem = str(error)
    if problem is not None:
        docker.release()
        pytest.fail(f"Docker cannot be made to work: {problem}", pytrace=False)
    record("compose_build", image_build_s=round(build_s, 1), docker_setup_s=docker.setup_s)
    try:
        yield tag
    finally:
        docker.remove_image(tag)
        docker.release()


@pytest.fixture(scope="module")
def system(image: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[ComposeSystem]:
    compose = ComposeSystem(
        tmp_path_factory.mktemp("compose"),
        image,
        f"ofnavtest{os.getpid()}",
    )
    with compose:
        yield compose


def test_up_runs_each_process_in_its_container_on_its_links_networks(
    system: ComposeSystem, image: str
) -> None:
    for service in SERVICES:
        info = system.inspect(service)
        assert info["State"]["Running"], f"{service} is not running"
        assert info["Config"]["Image"] == image
        # Each process read the mounted configuration.
        assert system.logs[service].find("starting")[0]["config"] == "/srv/ofnav/config/ofnav.toml"
        networks = {name.removeprefix(f"{system.project}_") for name in info["NetworkSettings"]["Networks"]}
        assert networks == {net for net, members in NETWORKS.items() if service in members}, service
    # The ground and the onboard share no network: the radio goes through the link emulator.
    ground = {n for n, members in NETWORKS.items() if "ground" in members}
    onboard = {n for n, members in NETWORKS.items() if "onboard" in members}
    assert not ground & onboard
    # The ground's radio session reaches the emulator over the ground's radio network, not another.
    radio_ip = system.address("ground", "radio_ground")
    clients = system.ctl.link(LinkRequest.status()).clients
    assert clients and all(address.split(":")[0] == radio_ip for address in clients), clients
    onboard_ready = system.last_logged("onboard", "ready")
    assert onboard_ready["estimator"] == "vision"
    assert system.up_s is not None, "the system was brought up"
    record("compose_up", up_to_ready_s=round(system.up_s, 1), gcs_host_port=system.gcs_port)


def test_gcs_and_mavlink_ports_are_published_on_localhost_only(system: ComposeSystem) -> None:
    ports = system.inspect("ground")["NetworkSettings"]["Ports"]
    assert ports == {
        "8080/tcp": [{"HostIp": "127.0.0.1", "HostPort": str(system.gcs_port)}],
        "14580/udp": [{"HostIp": "127.0.0.1", "HostPort": str(system.mavlink_port)}],
    }


def test_a_mavlink_client_on_the_host_sees_the_vehicle(system: ComposeSystem) -> None:
    # As MAVProxy connects (--master=udpout:127.0.0.1:<port>): it writes first, the ground answers.
    client = mavutil.mavlink_connection(f"udpout:127.0.0.1:{system.mavlink_port}", source_system=250)
    try:
        deadline = time.monotonic() + 30.0
        heartbeat = None
        while heartbeat is None:
            assert time.monotonic() < deadline, "no vehicle heartbeat through the published MAVLink port"
            client.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            heartbeat = client.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        assert heartbeat.get_srcSystem() == 1 and heartbeat.type == mavlink.MAV_TYPE_QUADROTOR
    finally:
        client.close()


def test_gcs_answers_on_localhost(system: ComposeSystem) -> None:
    ready = system.last_logged("ground", "ready")
    assert ready.get("gcs_panel"), f"the ground serves no GCS panel (ready event: {ready})"
    url = f"http://127.0.0.1:{system.gcs_port}/"
    deadline = time.monotonic() + 30.0
    while True:
        try:
            with urllib.request.urlopen(f"{url}?token={system.token}", timeout=5.0) as answer:
                assert answer.status == 200
                break
        except (urllib.error.URLError, ConnectionError) as error:
            assert time.monotonic() < deadline, f"{url}: {error}"
            time.sleep(0.5)
    # The panel listens beyond loopback in its container: without the token, the refusal alone.
    with pytest.raises(urllib.error.HTTPError) as refused:
        urllib.request.urlopen(url, timeout=5.0)
    refused.value.close()
    assert refused.value.code == 403


def test_take_off_hover_land_over_the_radio(system: ComposeSystem) -> None:
    start = time.monotonic_ns()
    relayed_before = system.ctl.link(LinkRequest.status()).directions["uplink"].counters.passed
    hover = system.take_off(1.5)
    assert hover["previous"] == "TAKEOFF"
    time.sleep(3.0)
    ground = system.ctl.ground_status()
    assert ground.vehicle.mode == "HOVER" and ground.vehicle.armed
    assert heartbeat_age_s(ground) < 2.5
    assert ground.vehicle.height_m == pytest.approx(1.5, abs=0.2)
    assert truth_of(ground).height_m == pytest.approx(1.5, abs=0.25)
    assert ground.video.frames_received > 100 and ground.video.frames_malformed == 0
    disarmed = system.land()
    assert disarmed["previous"] == "LAND"
    touchdown = system.wait_event("sim", "touchdown", timeout_s=10.0, after_mono_ns=start)
    assert abs(touchdown["vertical_speed_mps"]) < 0.5
    motors = system.wait_event("sim", "motors", lambda e: not e["armed"], 10.0, start)
    assert motors["height_m"] < 0.2
    # Every command went over the radio, through the link emulator.
    relayed = system.ctl.link(LinkRequest.status()).directions["uplink"].counters.passed
    assert relayed > relayed_before
    record(
        "compose_flight",
        touchdown_vertical_speed_mps=touchdown["vertical_speed_mps"],
        uplink_datagrams_relayed=relayed - relayed_before,
        frames_received=ground.video.frames_received,
    )


def test_onboard_off_the_radio_network_lands_5_s_after_the_last_uplink(system: ComposeSystem) -> None:
    system.take_off(1.5)
    time.sleep(RNG.uniform(0.0, 2.0))
    cut_ns = time.monotonic_ns()
    system.disconnect("onboard", "radio_vehicle")
    cut_done_ns = time.monotonic_ns()

    failsafe = system.wait_mode("EMERGENCY_LAND", 15.0, cut_ns)
    assert failsafe["previous"] == "HOVER"
    delay_s = (failsafe["t_us"] - failsafe["last_uplink_us"]) / 1e6
    assert abs(delay_s - LINK_LOSS_TIMEOUT_S) <= TOLERANCE_S, (
        f"failsafe {delay_s:.3f} s after the last uplink"
    )
    # The last valid uplink is the last one before the disconnection (the machine's monotonic clock):
    # it came before the disconnection was done, and not more than the ground's longest gap between
    # uplinks (its heartbeat period) before it began, so the 5 s are counted from the disconnection.
    origin_ns = system.last_logged("onboard", "ready")["clock_origin_mono_ns"]
    last_uplink_ns = origin_ns + failsafe["last_uplink_us"] * 1000
    assert last_uplink_ns <= cut_done_ns
    assert cut_ns - last_uplink_ns <= UPLINK_GAP_NS, (
        f"the last uplink came {(cut_ns - last_uplink_ns) / 1e9:.3f} s before the disconnection"
    )
    disarmed = system.wait_mode("DISARMED", 30.0, cut_ns)
    assert disarmed["previous"] == "EMERGENCY_LAND"
    # Nothing from the ground reached the vehicle by another path while it was off the radio network.
    assert disarmed["uplink_messages"] == failsafe["uplink_messages"]
    touchdown = system.wait_event("sim", "touchdown", timeout_s=10.0, after_mono_ns=cut_ns)
    motors = system.wait_event("sim", "motors", lambda e: not e["armed"], 10.0, cut_ns)
    assert motors["height_m"] < 0.2

    # Back on the radio network under its name there, the onboard hears the ground again.
    back_ns = time.monotonic_ns()
    system.connect("onboard", "radio_vehicle", alias="onboard-radio")
    back = system.wait_event("onboard", "uplink_back", timeout_s=30.0, after_mono_ns=back_ns)
    record(
        "compose_failsafe",
        failsafe_after_last_uplink_s=delay_s,
        failsafe_after_disconnect_s=round((failsafe["mono_ns"] - cut_ns) / 1e9, 3),
        disconnect_command_s=round((cut_done_ns - cut_ns) / 1e9, 3),
        last_uplink_before_disconnect_s=round((cut_ns - last_uplink_ns) / 1e9, 3),
        descent_s=(disarmed["t_us"] - failsafe["t_us"]) / 1e6,
        touchdown_vertical_speed_mps=touchdown["vertical_speed_mps"],
        uplink_back_after_connect_s=round((back["mono_ns"] - back_ns) / 1e9, 3),
    )


def test_down_leaves_nothing_behind(system: ComposeSystem) -> None:
    assert any(system.leftovers().values()), "the project is not up"
    down_s = system.down()
    assert system.leftovers() == {"containers": [], "networks": [], "volumes": []}
    statuses = {service: log.last("stopped") is not None for service, log in system.logs.items()}
    assert all(statuses.values()), f"a process did not stop cleanly on SIGTERM: {statuses}"
    # The GCS port is free again: nothing listens on it (a connection of the tests' own may still be in
    # TIME_WAIT there for a minute, when the server's side closed first: that holds nothing).
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        probe.bind(("127.0.0.1", system.gcs_port))
        probe.listen()
    record("compose_down", down_s=round(down_s, 1))
