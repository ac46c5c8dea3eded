"""The panel's fault controls: inject a sensor, camera, CPU or ground-restart fault into the running
system, clear them, and see what is in effect (:mod:`protocol.faults`).

Requests go to the process that carries each fault out over its own control link
(:class:`protocol.runtime.fault_client.FaultClient`: the simulator's, the flight software's, the
launcher's), never the radio, from the panel's threads; each part's status is read once a second.
The radio's faults are the *Link* tab's. What the vehicle said about a fault (its warnings, the
latest first) is listed under the controls, so that a detection is not hidden by the next text.

A simulation tool: with a real vehicle there is no simulator to break, and the controls say that
nothing answers.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import viser

from protocol.faults import FAULT_UNITS, Fault, FaultKind, FaultRequest, FaultStatus
from protocol.mavlink import ofnav as mavlink
from protocol.runtime.arguments import RequestError
from protocol.runtime.control import ControlError
from protocol.runtime.fault_client import FAULT_LINK_TARGETS, FaultClient, describe

#: Each part's status is asked for this often [s].
POLL_PERIOD_S = 1.0
#: A request that gets no answer in this long fails [s].
REQUEST_TIMEOUT_S = 2.0
#: A part that did not answer is asked again after this long [s] (without ``ofnav up`` there is no
#: launcher: its poll must not keep a thread waiting).
UNREACHABLE_RETRY_S = 10.0
#: The longest the panel's stop waits for the poll thread [s] (its sessions closed, a request under way
#: fails): the ground process stops, and restarts, at once.
CLOSE_WAIT_S = 0.2
#: The kinds the panel offers here (the radio's are on the Link tab).
PANEL_KINDS = tuple(k.value for k in FaultKind if k not in (FaultKind.RADIO_CUT, FaultKind.RADIO_RESTORE))
#: The vehicle's warnings listed under the controls, at most.
WARNINGS_SHOWN = 5


@dataclass(frozen=True)
class FaultsView:
    """What the panel shows: each part's latest status (or why it did not answer) and the last
    request's outcome."""

    statuses: dict[str, FaultStatus] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    note: str = ""


def fault_from_form(kind: str, duration_s: float, magnitude: float, sensor: int) -> Fault:
    """The fault the form asks for: a duration of 0 is until clear, the magnitude only for the kinds
    that have one, the sensor only for the IMU's kinds; RequestError naming the field."""
    try:
        fault_kind = FaultKind(kind)
    except ValueError:
        raise RequestError("kind", f"must be one of {', '.join(PANEL_KINDS)}; got {kind!r}") from None
    return Fault(
        fault_kind,
        duration_s=duration_s if duration_s > 0 else None,
        magnitude=magnitude if fault_kind in FAULT_UNITS else None,
        sensor=sensor if kind.startswith("imu_") else None,
    )


def faults_markdown(view: FaultsView, texts: Sequence[tuple[int, int, str]]) -> str:
    """The faults in effect per part, the last request's outcome, and the vehicle's latest warnings
    (``texts``: (arrival time [us], severity, text), oldest first)."""
    lines = []
    if view.note:
        lines.append(f"**last request** {view.note}")
    for target in FAULT_LINK_TARGETS:
        name = target.value
        if name in view.errors:
            lines.append(f"- **{name}**: {view.errors[name]}")
        elif name in view.statuses:
            status = describe(view.statuses[name])
            lines.append(f"- **{name}**: " + "; ".join(line.strip() for line in status))
    warnings = [(t, text) for t, severity, text in texts if severity <= mavlink.MAV_SEVERITY_WARNING]
    if warnings:
        lines.append("**vehicle warned** (newest first)")
        lines += [f"- {t / 1e6:.1f} s: {text}" for t, text in warnings[::-1][:WARNINGS_SHOWN]]
    return "\n\n".join(lines) if lines else "faults: not asked yet"


class FaultControls:
    """The parts' fault links, as the panel drives them (thread-safe: the view is replaced whole).

    Args:
        client: the fault client (its endpoints from the configuration).
    """

    def __init__(self, client: FaultClient) -> None:
        self._client = client
        self._stop = threading.Event()
        self._retry_at: dict[str, float] = {}  # monotonic [s]
        self.view = FaultsView()
        self._thread = threading.Thread(target=self._poll, name="gcs-faults", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._client.close()  # a request under way fails at once
        if self._thread.is_alive():
            self._thread.join(timeout=CLOSE_WAIT_S)

    def inject(self, fault: Fault) -> None:
        """Inject ``fault`` where it is carried out; the view takes the answers, or the error."""
        try:
            statuses = self._client.inject(fault, REQUEST_TIMEOUT_S)
        except (ControlError, ValueError) as error:
            self.view = FaultsView(self.view.statuses, self.view.errors, f"{fault.kind.value}: {error}")
            return
        merged = {**self.view.statuses, **{s.target: s for s in statuses}}
        errors = {k: v for k, v in self.view.errors.items() if k not in merged}
        self.view = FaultsView(merged, errors, f"{fault.kind.value}: done")

    def refresh(self) -> None:
        """Ask every part for its status (one that did not answer, every :data:`UNREACHABLE_RETRY_S`)."""
        statuses: dict[str, FaultStatus] = {}
        errors: dict[str, str] = {}
        for target in FAULT_LINK_TARGETS:
            name = target.value
            if time.monotonic() < self._retry_at.get(name, 0.0):
                errors[name] = self.view.errors.get(name, "no answer")
                continue
            try:
                statuses[name] = self._client.ask(target, FaultRequest(), REQUEST_TIMEOUT_S)
            except ControlError as error:
                errors[name] = f"no answer ({error})"
                self._retry_at[name] = time.monotonic() + UNREACHABLE_RETRY_S
            if self._stop.is_set():
                return
        self.view = FaultsView(statuses, errors, self.view.note)

    def _poll(self) -> None:
        while not self._stop.is_set():
            self.refresh()
            self._stop.wait(POLL_PERIOD_S)


class FaultTab:
    """The panel's *Faults* tab (built in the current GUI container): the kind, its duration,
    magnitude and sensor, Inject and Clear, and what is in effect.

    Args:
        gui: the viser server's GUI.
        controls: the fault links.
        log: logs an event (name, fields), as the panel's clicks are logged.
    """

    def __init__(self, gui: Any, controls: FaultControls, log: Callable[..., None]) -> None:
        self.controls = controls
        self._log = log
        self.kind = gui.add_dropdown("fault", PANEL_KINDS, initial_value=FaultKind.CAMERA_BLACK.value)
        self.duration = gui.add_number("duration [s] (0: until clear)", 3.0, min=0.0, max=3600.0, step=0.5)
        self.magnitude = gui.add_number("magnitude (the kind's unit)", 0.0, step=1.0)
        self.sensor = gui.add_number("sensor (IMU: 0 primary, 1)", 0, min=0, max=1, step=1)
        self.units = gui.add_markdown(_units_text())
        self.kind.on_update(self._default_magnitude)
        gui.add_button("Inject", color="red").on_click(self._inject)
        gui.add_button("Clear sensor, camera and CPU faults", color="green").on_click(self._clear)
        self.markdown = gui.add_markdown("faults: not asked yet")

    def _default_magnitude(self, event: viser.GuiEvent) -> None:
        kind = FaultKind(str(self.kind.value))
        self.magnitude.value = FAULT_UNITS[kind][1] if kind in FAULT_UNITS else 0.0

    def _send(self, fault: Fault, event: viser.GuiEvent) -> None:
        self._log("gcs_fault", **fault.to_json())
        self.controls.inject(fault)
        note = self.controls.view.note
        if not note.endswith(": done"):
            self._refused(event, note)

    def _inject(self, event: viser.GuiEvent) -> None:
        try:
            fault = fault_from_form(
                str(self.kind.value),
                float(self.duration.value),
                float(self.magnitude.value),
                int(self.sensor.value),
            )
        except RequestError as error:
            self._refused(event, str(error))
            return
        self._send(fault, event)

    def _refused(self, event: viser.GuiEvent, why: str) -> None:
        if event.client is not None:
            event.client.add_notification("Fault not injected", why, color="red", auto_close_seconds=6.0)

    def _clear(self, event: viser.GuiEvent) -> None:
        self._send(Fault(FaultKind.CLEAR), event)

    def update(self, texts: Sequence[tuple[int, int, str]]) -> None:
        """Show the faults in effect and the vehicle's latest warnings (the panel's thread)."""
        text = faults_markdown(self.controls.view, texts)
        if text != self.markdown.content:
            self.markdown.content = text


def _units_text() -> str:
    units = ", ".join(f"{k.value} {unit} ({default:g})" for k, (unit, default) in FAULT_UNITS.items())
    return f"<small>magnitude units (default): {units}</small>"
