"""``ofnav fault``'s command line and errors, the fault links' requests and replies, and the cores that
carry the process faults out (the flight computer's starvation, the lockstep ground restart, the
launcher's restarts), without a running system."""

from __future__ import annotations

import argparse
import threading
from pathlib import Path

import pytest

from ground.gcs.fault_controls import FaultControls, FaultsView, fault_from_form, faults_markdown
from ofnav.cli import main
from ofnav.cli.fault import fault_of
from ofnav.launcher_faults import GroundRestarts
from ofnav.lockstep_process import RestartableNode
from onboard.control.starvation import (
    LAND_AFTER_S,
    TOLERABLE_LAG_MS,
    ControlLagMonitor,
    CpuStarvation,
    SimulatedCpu,
)
from protocol.faults import (
    Fault,
    FaultKind,
    FaultRequest,
    FaultService,
    FaultStatus,
    FaultTarget,
    kinds_of,
    parse_fault_request,
)
from protocol.mavlink import ofnav as mavlink
from protocol.runtime.arguments import RequestError
from protocol.runtime.bus import InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.runtime.control import ControlError
from protocol.runtime.fault_client import targets_of
from protocol.runtime.json_dataclass import from_json, to_json
from protocol.runtime.node import PeriodicTask
from protocol.topics import Link
from tests.udp_ports import free_udp_ports


def args(kind: str, **options: object) -> argparse.Namespace:
    values: dict[str, object] = {"duration": None, "magnitude": None, "sensor": None}
    values.update(options)
    return argparse.Namespace(kind=kind, **values)


# --- the command line ----------------------------------------------------------------------------


def test_the_command_line_makes_the_fault_it_names() -> None:
    assert fault_of(args("cpu_starve", duration=3.0, magnitude=80.0)) == Fault(
        FaultKind.CPU_STARVE, 3.0, 80.0
    )
    assert fault_of(args("imu_freeze", sensor=1)) == Fault(FaultKind.IMU_FREEZE, sensor=1)
    assert fault_of(args("clear")) == Fault(FaultKind.CLEAR)


@pytest.mark.parametrize(
    ("given", "message"),
    [
        (
            args("meteor"),
            r"KIND: must be one of radio_cut, .*cpu_starve, ground_restart, clear or status; got 'meteor'",
        ),
        (args("imu_freeze", magnitude=3.0), r"--magnitude: imu_freeze takes none"),
        (args("imu_spike", magnitude=float("nan")), r"--magnitude: must be a finite number"),
        (args("cpu_starve", duration=-1.0), r"--duration: must be a positive number of seconds"),
        (args("imu_freeze", sensor=2), r"--sensor: must be 0..1, got 2"),
        (args("baro_step", sensor=0), r"--sensor: baro_step breaks no redundant sensor"),
        (args("radio_cut", duration=2.0), r"--duration: radio_cut lasts until the radio is restored"),
    ],
)
def test_a_bad_command_line_is_refused_naming_the_option(given: argparse.Namespace, message: str) -> None:
    with pytest.raises(RequestError, match=message):
        fault_of(given)


def test_the_command_refuses_before_it_sends(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fault", "imu_freeze", "--magnitude", "3"]) == 2
    assert capsys.readouterr().err.strip() == "ofnav fault: --magnitude: imu_freeze takes none"


def test_an_unreachable_process_is_named(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    (port,) = free_udp_ports(1)
    monkeypatch.setenv("OFNAV_LINKS_ONBOARD_CONTROL_CONNECT", f"udp/127.0.0.1:{port}")
    assert main(["fault", "cpu_starve", "--duration", "2", "--timeout", "0.3"]) == 1
    err = capsys.readouterr().err
    assert f"the flight software (python -m onboard) at udp/127.0.0.1:{port}" in err
    assert "is the system up?" in err


def test_each_kind_goes_to_the_part_that_carries_it_out() -> None:
    assert targets_of(Fault(FaultKind.CAMERA_BLACK)) == (FaultTarget.SIM,)
    assert targets_of(Fault(FaultKind.CPU_STARVE)) == (FaultTarget.ONBOARD,)
    assert targets_of(Fault(FaultKind.GROUND_RESTART)) == (FaultTarget.LAUNCHER,)
    assert targets_of(Fault(FaultKind.CLEAR)) == (FaultTarget.SIM, FaultTarget.ONBOARD)
    with pytest.raises(ValueError, match="link emulator"):
        targets_of(Fault(FaultKind.RADIO_CUT))


# --- requests and replies --------------------------------------------------------------------------


def test_a_fault_request_reads_back_as_it_was_written() -> None:
    request = FaultRequest(Fault(FaultKind.IMU_SPIKE, 1.0, 40.0, 1))
    assert parse_fault_request(request.to_json()) == request
    assert parse_fault_request({"op": "status"}) == FaultRequest()


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ({"op": "inject"}, "fault: an inject request needs the fault"),
        ({"op": "inject", "fault": {"kind": "cpu_starve", "magnitude": "x"}}, "fault.magnitude: "),
        ({"op": "inject", "fault": {"kind": "meteor"}}, "fault.kind: must be one of"),
        ({"op": "go"}, "op: must be one of status, inject"),
        ({"op": "status", "extra": 1}, "extra: unknown argument"),
        ([1], "a fault request must be a JSON object"),
    ],
)
def test_a_bad_fault_request_names_the_key(body: object, message: str) -> None:
    with pytest.raises(RequestError, match=message):
        parse_fault_request(body)


def test_a_part_refuses_a_kind_it_does_not_carry_out_and_reports_what_is_active() -> None:
    starvation = CpuStarvation()
    clock = SimClock(5_000_000)
    service = FaultService(
        FaultTarget.ONBOARD,
        kinds_of(FaultTarget.ONBOARD),
        starvation.inject,
        starvation.active,
        lambda: starvation.injected,
        clock.now_us,
    )
    with pytest.raises(RequestError, match="kind: camera_black is carried out by the sim, not the onboard"):
        service.handle(FaultRequest(Fault(FaultKind.CAMERA_BLACK)))
    status = service.handle(FaultRequest(Fault(FaultKind.CPU_STARVE, 2.0, 70.0)))
    assert status.note == "cpu_starve injected" and status.injected == 1
    clock.advance_to(5_500_000)
    status = from_json(FaultStatus, to_json(service.handle(FaultRequest())))  # as it travels
    (active,) = status.active
    assert active.fault == Fault(FaultKind.CPU_STARVE, 2.0, 70.0)
    assert (active.started_s, active.remaining_s) == (5.0, 1.5)
    clock.advance_to(7_000_000)
    assert service.handle(FaultRequest()).active == ()


# --- the starved flight computer -------------------------------------------------------------------


def test_the_starvation_holds_each_step_for_its_magnitude_until_it_ends_or_is_cleared() -> None:
    starvation = CpuStarvation()
    starvation.inject(Fault(FaultKind.CPU_STARVE, duration_s=1.0), 0)
    assert starvation.delay_us(999_999) == 30_000  # the kind's default
    assert starvation.delay_us(1_000_000) == 0
    starvation.inject(Fault(FaultKind.CPU_STARVE, magnitude=80.0), 2_000_000)
    assert starvation.delay_us(9_000_000) == 80_000
    starvation.inject(Fault(FaultKind.CLEAR), 9_000_000)
    assert starvation.delay_us(9_000_001) == 0


def test_the_simulated_cpu_releases_the_command_later_and_is_free_then() -> None:
    scheduled: list[int] = []
    cpu = SimulatedCpu(lambda t, action: scheduled.append(t))
    cpu.hold(1_000_000, 30_000, lambda t: None)
    assert scheduled == [1_030_000] and cpu.free_at_us == 1_030_000


def test_the_loop_flies_on_while_its_lag_is_tolerable_and_lands_beyond() -> None:
    monitor = ControlLagMonitor()
    on_time = [monitor.on_command(t, t + 1000, airborne=True) for t in range(0, 1_000_000, 20_000)]
    hiccup = monitor.on_command(1_000_000, 1_030_000, airborne=True)  # one late step: not a starved loop
    assert all(r.text is None for r in [*on_time, hiccup]) and not monitor.late
    reports = [monitor.on_command(t, t + 40_000, airborne=True) for t in range(1_020_000, 2_000_000, 20_000)]
    said = [r.text for r in reports if r.text]
    assert said == ["control loop late: command 40 ms after its step was due (flying on up to 50 ms)"]
    assert not any(r.land for r in reports) and monitor.late
    # Beyond the bound, judged over LAND_AFTER_S: one landing, told once.
    start, lag_us = 2_000_000, round((TOLERABLE_LAG_MS + 10) * 1000)
    reports = [
        monitor.on_command(t, t + lag_us, airborne=True) for t in range(start, start + 1_000_000, 20_000)
    ]
    landings = [i for i, r in enumerate(reports) if r.land]
    assert len(landings) == 1 and reports[landings[0]].critical
    # As soon as the mean over the window is beyond the bound (40 ms steps and 60 ms steps in it).
    assert landings[0] * 20_000 < LAND_AFTER_S * 1e6
    text = reports[landings[0]].text or ""
    lag_said = float(text.split()[2])
    assert TOLERABLE_LAG_MS < lag_said < 60.0 and text.endswith(f"beyond {TOLERABLE_LAG_MS:.0f} ms: landing")
    assert monitor.mean_lag_ms() == pytest.approx(60.0)
    # The mean back on time for a second: recovered.
    end = start + 1_000_000
    texts = [
        monitor.on_command(t, t + 1000, airborne=False).text for t in range(end, end + 1_400_000, 20_000)
    ]
    assert [t for t in texts if t] == ["control loop on time again (worst lag 60 ms)"]
    assert not monitor.late and monitor.episode_lag_ms == 0.0


# --- the lockstep ground restart -------------------------------------------------------------------


class Counter:
    name = "counter"

    def __init__(self, buses: dict[Link, InMemoryBus]) -> None:
        self.bus = buses[Link.RADIO]
        self.received: list[bytes] = []
        self.ticks = 0
        self.bus.subscribe("t", self.received.append)

    def periodic_tasks(self) -> list[PeriodicTask]:
        return [PeriodicTask("tick", 1000, self._tick)]

    def _tick(self, now_us: int) -> None:
        self.ticks += 1
        self.bus.publish("out", b"x")


def test_a_killed_node_neither_runs_nor_sends_nor_hears_and_a_fresh_one_takes_over() -> None:
    clock = SimClock()
    bus = InMemoryBus(clock)
    slot = RestartableNode("counter", {Link.RADIO: bus}, Counter)  # type: ignore[arg-type]  # a stand-in node on a bare bus
    (task,) = slot.periodic_tasks()
    first = slot.node
    task.callback(0)
    slot.kill(1000)
    task.callback(1000)
    bus.publish("t", b"hello")
    bus.deliver_due(1000)
    assert (first.ticks, first.received, bus.published) == (1, [], 2)  # its publication before the kill
    second = slot.restart(2000)
    assert second is not first and slot.up and slot.restarts == 1
    task.callback(2000)
    bus.publish("t", b"again")
    bus.deliver_due(2000)
    assert (second.ticks, second.received, first.received) == (1, [b"again"], [])


# --- the launcher's restarts -----------------------------------------------------------------------


class FakeLauncher:
    """Records the restarts asked; each waits for ``go``."""

    def __init__(self) -> None:
        self.asked: list[tuple[str, float]] = []
        self.go = threading.Event()

    def restart(self, name: str, down_s: float) -> object:
        self.asked.append((name, down_s))
        self.go.wait(10.0)
        return argparse.Namespace(pid=1234)


def test_the_launcher_restarts_the_ground_one_restart_at_a_time() -> None:
    launcher = FakeLauncher()
    lines: list[str] = []
    restarts = GroundRestarts(launcher, lines.append)  # type: ignore[arg-type]  # a stand-in launcher
    status = restarts.service.handle(FaultRequest(Fault(FaultKind.GROUND_RESTART, duration_s=2.0)))
    assert status.note == "ground_restart injected" and len(status.active) == 1
    with pytest.raises(RequestError, match="a ground restart is already under way"):
        restarts.service.handle(FaultRequest(Fault(FaultKind.GROUND_RESTART)))
    launcher.go.set()
    assert restarts.wait(10.0)
    assert launcher.asked == [("ground", 2.0)]
    assert restarts.service.handle(FaultRequest()).active == ()
    assert lines == ["ground restart: killed, back in 2 s", "ground restart: ready again (pid 1234)"]
    restarts.close()


# --- the panel's fault controls ------------------------------------------------------------------


def test_the_panel_form_makes_the_fault_and_ignores_what_the_kind_has_not() -> None:
    assert fault_from_form("cpu_starve", 0.0, 80.0, 1) == Fault(FaultKind.CPU_STARVE, magnitude=80.0)
    assert fault_from_form("imu_freeze", 2.0, 5.0, 1) == Fault(FaultKind.IMU_FREEZE, 2.0, sensor=1)
    with pytest.raises(RequestError, match="kind: must be one of"):
        fault_from_form("meteor", 1.0, 0.0, 0)


class FakeClient:
    def __init__(self) -> None:
        self.injected: list[Fault] = []

    def inject(self, fault: Fault, timeout_s: float) -> list[FaultStatus]:
        if fault.kind is FaultKind.GROUND_RESTART:
            raise ControlError("the launcher (ofnav up) at udp/127.0.0.1:9: no answer")
        self.injected.append(fault)
        return [FaultStatus("sim", 3.0, (), 1, f"{fault.kind.value} injected")]

    def close(self) -> None:
        pass


def test_the_panel_shows_what_was_injected_what_failed_and_what_the_vehicle_warned() -> None:
    controls = FaultControls(FakeClient())  # type: ignore[arg-type]  # a stand-in client
    controls.inject(Fault(FaultKind.CAMERA_BLACK, 2.0))
    assert controls.view.note == "camera_black: done" and "sim" in controls.view.statuses
    controls.inject(Fault(FaultKind.GROUND_RESTART))
    assert controls.view.note.startswith("ground_restart: the launcher (ofnav up)")
    texts = [
        (1_000_000, mavlink.MAV_SEVERITY_NOTICE, "HOVER: take-off height 1.50 m reached"),
        (12_030_000, mavlink.MAV_SEVERITY_WARNING, "control loop late: command 30 ms after its step was due"),
    ]
    text = faults_markdown(controls.view, texts)
    assert "**vehicle warned** (newest first)" in text and "12.0 s: control loop late" in text
    assert "take-off height" not in text
    assert faults_markdown(FaultsView(), []) == "faults: not asked yet"


def test_the_fault_command_is_registered(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["fault", "--help"])
    assert exit_info.value.code == 0
