"""End to end, real processes: the PARAM and MISSION protocols, message by message, from a pymavlink
client on the ground's MAVLink endpoint (as ``mavproxy.py --master=udpout:...`` writes first), with the
retries and timeouts a real link needs; then MAVProxy itself, non-interactively, arming, taking off and
landing with its own commands.

- PARAM: the whole list, paced, in index order; two values "lost" and asked for again by index and by
  name; a set kept in the run's parameter file; a value out of range answered with the current one and
  a STATUSTEXT saying why; an unknown name answered with a STATUSTEXT.
- MISSION: an upload whose second request the client ignores (the vehicle asks again after its item
  timeout), a download that gives back what was uploaded, an upload the client abandons (asked for
  again item_retries times, then cancelled, the previous mission kept), an item the vehicle cannot
  fly refused at upload with the standard result (the previous mission kept), MISSION_CLEAR_ALL.
- MAVProxy 1.8 (its ``--master=udpout:`` to the endpoint's listening port, its default modules less the
  graphical ones), fed its commands on stdin one at a time as the vehicle answers: ``arm throttle``,
  ``takeoff 1.5``, ``land``, and the vehicle lands and disarms; its parameter list, fetched at the
  connection, has every parameter, and its ``param set`` is kept.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from onboard.mission.params import MissionParams
from onboard.parameters.store import ParameterFile
from onboard.parameters.tunables import TUNABLES
from protocol.mavlink import ofnav as mavlink
from tests.e2e_system import System
from tests.mavlink_client import PROXY_CLIENT as CLIENT
from tests.mavlink_client import VEHICLE
from tests.mavlink_client import MavlinkClient as Client

pytestmark = pytest.mark.e2e

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
LOCAL = mavlink.MAV_FRAME_LOCAL_NED
#: The vehicle's mission transfer settings (the defaults the system runs on).
TRANSFER = MissionParams()


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    with System(tmp_path_factory.mktemp("protocols")) as running:
        yield running


@pytest.fixture
def client(system: System) -> Iterator[Client]:
    session = Client.proxy(system)
    session.wait_for("HEARTBEAT", lambda m: m.get_srcSystem() == VEHICLE[0], 10.0)
    try:
        yield session
    finally:
        session.close()


def param_id(message: Any) -> str:
    raw = message.param_id
    return raw.decode() if isinstance(raw, bytes) else str(raw)


def test_the_param_protocol_message_by_message(system: System, client: Client) -> None:
    start = time.monotonic_ns()
    client.mav.param_request_list_send(*VEHICLE)
    names = [spec.name for spec in TUNABLES]
    client.wait_for("PARAM_VALUE", lambda m: m.param_index == len(names) - 1, 10.0, start)
    values = client.all_of("PARAM_VALUE", start)
    assert [m.param_index for m in values] == list(range(len(names)))  # in order, each once
    assert [param_id(m) for m in values] == names
    assert {m.param_count for m in values} == {len(names)}
    assert all(m.get_srcSystem() == VEHICLE[0] for m in values)
    # Two values lost on the way: the client asks for them again, by index and by name.
    asked = time.monotonic_ns()
    client.mav.param_request_read_send(*VEHICLE, b"", 3)
    client.mav.param_request_read_send(*VEHICLE, names[7].encode(), -1)
    again = client.wait_for("PARAM_VALUE", lambda m: m.param_index == 3, 5.0, asked)
    assert param_id(again) == names[3] and again.param_value == values[3].param_value
    by_name = client.wait_for("PARAM_VALUE", lambda m: param_id(m) == names[7], 5.0, asked)
    assert by_name.param_index == 7 and by_name.param_value == values[7].param_value
    # A set within range: echoed with the new value, and kept for the next start.
    index = names.index("TKO_HEIGHT")
    setting = time.monotonic_ns()
    client.mav.param_set_send(*VEHICLE, b"TKO_HEIGHT", 1.75, mavlink.MAV_PARAM_TYPE_REAL32)
    echo = client.wait_for("PARAM_VALUE", lambda m: param_id(m) == "TKO_HEIGHT", 5.0, setting)
    assert echo.param_index == index and abs(echo.param_value - 1.75) < 1e-6
    kept = ParameterFile(Path(system.env["OFNAV_ONBOARD_PARAMETERS_FILE"])).load()
    assert kept["TKO_HEIGHT"] == pytest.approx(1.75)
    # Out of range: the current value comes back, and a STATUSTEXT says why.
    refusing = time.monotonic_ns()
    client.mav.param_set_send(*VEHICLE, b"LINK_TIMEOUT", 0.0, mavlink.MAV_PARAM_TYPE_REAL32)
    current = client.wait_for("PARAM_VALUE", lambda m: param_id(m) == "LINK_TIMEOUT", 5.0, refusing)
    assert current.param_value == pytest.approx(5.0)
    client.wait_for("STATUSTEXT", lambda m: "LINK_TIMEOUT" in m.text, 5.0, refusing)
    # An unknown name: nothing to send back but the reason.
    unknown = time.monotonic_ns()
    client.mav.param_request_read_send(*VEHICLE, b"NO_SUCH_PARAM", -1)
    client.wait_for("STATUSTEXT", lambda m: "NO_SUCH_PARAM" in m.text, 5.0, unknown)
    assert client.all_of("PARAM_VALUE", unknown, lambda m: param_id(m) == "NO_SUCH_PARAM") == []
    # Put back, for the tests after this one.
    client.mav.param_set_send(*VEHICLE, b"TKO_HEIGHT", 1.5, mavlink.MAV_PARAM_TYPE_REAL32)
    client.wait_for(
        "PARAM_VALUE", lambda m: param_id(m) == "TKO_HEIGHT" and m.param_value == 1.5, 5.0, unknown
    )


def square(height_m: float = 1.5) -> list[tuple[int, float, float, float, float]]:
    """(command, param1, x north [m], y east [m], z down [m]) of a take-off, two waypoints and a landing."""
    return [
        (mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, -height_m),
        (mavlink.MAV_CMD_NAV_WAYPOINT, 1.0, 1.0, 0.0, -height_m),
        (mavlink.MAV_CMD_NAV_WAYPOINT, 1.0, 1.0, 1.0, -height_m),
        (mavlink.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, 0.0),
    ]


def send_item(client: Client, seq: int, item: tuple[int, float, float, float, float]) -> None:
    command, param1, x, y, z = item
    client.mav.mission_item_int_send(
        *VEHICLE, seq, LOCAL, command, 0, 1, param1, 0, 0, 0, int(x * 1e4), int(y * 1e4), z, MISSION
    )


def seq_is(seq: int) -> Callable[[Any], bool]:
    """A mission message's test: it is about item ``seq``."""
    return lambda message: bool(message.seq == seq)


def requested(client: Client, seq: int, after: int) -> list[Any]:
    return client.all_of(
        "MISSION_REQUEST_INT", after, lambda m: m.seq == seq and m.target_system == CLIENT[0]
    )


def download(client: Client) -> list[Any]:
    """The vehicle's mission, downloaded item by item (the client drives it)."""
    start = time.monotonic_ns()
    client.mav.mission_request_list_send(*VEHICLE, MISSION)
    count = client.wait_for("MISSION_COUNT", lambda m: m.target_system == CLIENT[0], 5.0, start).count
    items = []
    for seq in range(count):
        asked = time.monotonic_ns()
        client.mav.mission_request_int_send(*VEHICLE, seq, MISSION)
        items.append(client.wait_for("MISSION_ITEM_INT", seq_is(seq), 5.0, asked))
    client.mav.mission_ack_send(*VEHICLE, mavlink.MAV_MISSION_ACCEPTED, MISSION)
    return items


def test_the_mission_protocol_message_by_message(client: Client) -> None:
    plan = square()
    start = time.monotonic_ns()
    client.mav.mission_count_send(*VEHICLE, len(plan), MISSION)
    client.wait_for("MISSION_REQUEST_INT", lambda m: m.seq == 0, 5.0, start)
    send_item(client, 0, plan[0])
    first_ask = client.wait_for("MISSION_REQUEST_INT", lambda m: m.seq == 1, 5.0, start)
    # The client "loses" the request for item 1: the vehicle asks again after its item timeout.
    client.quiet(TRANSFER.item_timeout_s * 2.5)
    assert len(requested(client, 1, start)) >= 2, "the vehicle did not ask again"
    assert first_ask.target_component == CLIENT[1]
    for seq in range(1, len(plan)):
        if seq > 1:
            client.wait_for("MISSION_REQUEST_INT", seq_is(seq), 5.0, start)
        send_item(client, seq, plan[seq])
    ack = client.wait_for("MISSION_ACK", lambda m: m.target_system == CLIENT[0], 5.0, start)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    # Downloaded back as it was sent.
    items = download(client)
    assert [(m.command, m.frame, m.x, m.y, m.z, m.param1) for m in items] == [
        (c, LOCAL, int(x * 1e4), int(y * 1e4), z, p1) for c, p1, x, y, z in plan
    ]
    # An upload the client abandons: asked for again item_retries times, then cancelled; the previous
    # mission stays.
    abandoned = time.monotonic_ns()
    client.mav.mission_count_send(*VEHICLE, 2, MISSION)
    cancelled = client.wait_for(
        "MISSION_ACK", lambda m: m.target_system == CLIENT[0], TRANSFER.item_timeout_s * 20, abandoned
    )
    assert cancelled.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert len(requested(client, 0, abandoned)) == TRANSFER.item_retries + 1
    assert len(download(client)) == len(plan)
    # An item the vehicle cannot fly (a loiter in turns) is refused at upload with the standard result.
    refused = time.monotonic_ns()
    client.mav.mission_count_send(*VEHICLE, 2, MISSION)
    client.wait_for("MISSION_REQUEST_INT", lambda m: m.seq == 0, 5.0, refused)
    send_item(client, 0, plan[0])
    client.wait_for("MISSION_REQUEST_INT", lambda m: m.seq == 1, 5.0, refused)
    send_item(client, 1, (mavlink.MAV_CMD_NAV_LOITER_TURNS, 2.0, 1.0, 0.0, -1.5))
    no = client.wait_for("MISSION_ACK", lambda m: m.target_system == CLIENT[0], 5.0, refused)
    assert no.type == mavlink.MAV_MISSION_UNSUPPORTED
    assert client.texts(refused), "no STATUSTEXT said why"
    assert len(download(client)) == len(plan)
    # Another mission type is not kept here.
    fence = time.monotonic_ns()
    client.mav.mission_request_list_send(*VEHICLE, mavlink.MAV_MISSION_TYPE_FENCE)
    unsupported = client.wait_for("MISSION_ACK", lambda m: m.target_system == CLIENT[0], 5.0, fence)
    assert unsupported.type == mavlink.MAV_MISSION_UNSUPPORTED
    # Cleared.
    clearing = time.monotonic_ns()
    client.mav.mission_clear_all_send(*VEHICLE, MISSION)
    cleared = client.wait_for("MISSION_ACK", lambda m: m.target_system == CLIENT[0], 5.0, clearing)
    assert cleared.type == mavlink.MAV_MISSION_ACCEPTED
    assert download(client) == []


# --- MAVProxy -------------------------------------------------------------------------------------

#: MAVProxy's modules for a command line without a display: its default set, less those that open
#: windows or need the map's and the console's dependencies, and less the fence and rally points,
#: which the vehicle does not keep.
MAVPROXY_MODULES = "log,signing,wp,param,relay,arm,mode,rc,misc,cmdlong,battery,output,link"


class MavProxy:
    """``mavproxy.py`` as a child process, its commands written to its stdin, its output kept."""

    def __init__(self, system: System, workdir: Path) -> None:
        host, port = system.mavlink_address("listen")
        exe = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
        assert exe is not None, "mavproxy.py is not installed beside the interpreter"
        self.output = workdir / "mavproxy.out"
        self._out = self.output.open("wb")
        self.process = subprocess.Popen(
            [
                sys.executable,
                exe,
                f"--master=udpout:{host}:{port}",
                f"--source-system={CLIENT[0] + 1}",
                f"--default-modules={MAVPROXY_MODULES}",
                f"--state-basedir={workdir}",
                "--nowait",
            ],
            stdin=subprocess.PIPE,
            stdout=self._out,
            stderr=subprocess.STDOUT,
            cwd=workdir,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )

    def command(self, line: str) -> None:
        assert self.process.stdin is not None
        self.process.stdin.write(f"{line}\n".encode())
        self.process.stdin.flush()

    def text(self) -> str:
        return self.output.read_text(errors="replace")

    def mark(self) -> int:
        """Where its output is now (for :meth:`wait_output`'s ``since``)."""
        return len(self.text())

    def wait_output(self, wanted: str, timeout_s: float, since: int = 0) -> None:
        """Until MAVProxy prints ``wanted`` after ``since`` (a :meth:`mark`)."""
        deadline = time.monotonic() + timeout_s
        while wanted not in self.text()[since:]:
            assert self.process.poll() is None, f"MAVProxy exited: {self.text()[-2000:]}"
            assert time.monotonic() < deadline, f"MAVProxy never printed {wanted!r}: {self.text()[-2000:]}"
            time.sleep(0.05)

    def close(self) -> None:
        if self.process.poll() is None:
            self.command("exit")
            try:
                self.process.wait(10.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._out.close()


def test_mavproxy_arms_takes_off_and_lands_from_its_own_commands(system: System, tmp_path: Path) -> None:
    proxy = MavProxy(system, tmp_path)
    try:
        proxy.wait_output("Detected vehicle", 30.0)
        start, printed = time.monotonic_ns(), proxy.mark()
        proxy.command("arm throttle")
        system.wait_mode("IDLE", 15.0, start)
        proxy.wait_output("Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", 10.0, printed)
        proxy.wait_output("ARMED", 10.0, printed)
        proxy.command("takeoff 1.5")
        system.wait_mode("TAKEOFF", 15.0, start)
        proxy.wait_output("Got COMMAND_ACK: NAV_TAKEOFF: ACCEPTED", 10.0, printed)
        hover = system.wait_mode("HOVER", 30.0, start)
        height = system.ctl.ground_status().vehicle.height_m
        assert height is not None and height == pytest.approx(1.5, abs=0.3)
        landing = proxy.mark()
        proxy.command("land")
        system.wait_mode("LAND", 15.0, hover["mono_ns"])
        proxy.wait_output("Got COMMAND_ACK: DO_LAND_START: ACCEPTED", 10.0, landing)
        system.wait_mode("DISARMED", 60.0, hover["mono_ns"])
        proxy.wait_output("DISARMED", 10.0, landing)
        # Its parameter list was fetched at the connection; a set goes to the vehicle and is kept.
        proxy.wait_output(f"Received {len(TUNABLES)} parameters", 10.0)
        proxy.command("param set TKO_HEIGHT 1.6")
        parameters = Path(system.env["OFNAV_ONBOARD_PARAMETERS_FILE"])
        deadline = time.monotonic() + 10.0
        while ParameterFile(parameters).load().get("TKO_HEIGHT") != pytest.approx(1.6):
            assert time.monotonic() < deadline, "MAVProxy's parameter set was not kept"
            time.sleep(0.05)
    finally:
        proxy.close()
