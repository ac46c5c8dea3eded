"""``python -m ground``: the ground station as a real-time process.

The same :class:`ground.node.GroundNode` as in lockstep, on the wall clock, connected to the radio
(through the link emulator), the video and the truth links. The operator's side is the GCS control
link (``links.gcs_control``): JSON requests on ``ofnav/<vehicle>/gcs/command`` (the operator commands
of :mod:`protocol.runtime.operator_requests`, the same as the scenarios': arm, takeoff, velocity,
trajectory, ...) and ``ofnav/<vehicle>/gcs/status`` (:class:`protocol.runtime.ground_status.GroundStatus`),
used by the tests, the benchmarks and scripts; and the GCS web panel (:mod:`ground.gcs`,
``ground.gcs_host``:``gcs_port``, default http://127.0.0.1:8080), served on its own thread: it reads
copies of the node's state and posts its commands to the runner's inbox, the same path as the control
link's requests. Both reach the node's operator core (:mod:`ground.operator.operator`), which sends,
retries (``ground.command_retries`` times, ``ground.command_retry_s`` apart) and plays trajectories.
Stock ground stations and MAVLink tools connect to the MAVLink endpoint (:mod:`ground.mavlink_endpoint`,
``[mavlink]``, default 127.0.0.1:14580, sending to 14550 and 14540), on its own thread too: the
vehicle's messages go to them, theirs for the vehicle reach the node through the inbox and go over the
radio re-signed (:meth:`ground.node.GroundNode.relay`).

Recorded, with ``--out DIR`` (``ofnav up`` passes its own): ``DIR/ground.tlog`` and
``DIR/ground.frames``, everything the ground sent and handled (:mod:`ground.flight_log`), which
``ofnav replay`` plays back.

Logged: the operator core's events (``command`` sent, ``command_retry``, ``command_unacknowledged``,
``ack`` with the round trip, ``trajectory``), ``vehicle_mode`` (a mode change seen in the vehicle's
heartbeat), ``vehicle_says`` (its STATUSTEXTs), ``downlink_gap`` (the first downlink message after a
silence of more than 1 s), ``mavlink_client`` (a client of the MAVLink endpoint ``new`` or
``forgotten``); the endpoint's counts per client are in every ``status`` (``mavlink``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from pathlib import Path

from ground.flight_log import GroundFlightLog
from ground.gcs.fault_controls import FaultControls
from ground.gcs.feed import PanelFeed
from ground.gcs.link_faults import LinkFaults
from ground.gcs.panel import GcsPanel, PanelConfig
from ground.mavlink_endpoint import EndpointSettings, MavlinkEndpoint
from ground.node import GroundConfig, GroundNode
from ground.operator.operator import OperatorConfig, OperatorEvent
from protocol.flight_modes import FlightMode
from protocol.runtime.bus import Bus
from protocol.runtime.config import ConfigError, MavlinkSection
from protocol.runtime.control import gcs_command_key, gcs_status_key
from protocol.runtime.fault_client import FaultClient
from protocol.runtime.ground_status import GroundStatus
from protocol.runtime.json_dataclass import to_json
from protocol.runtime.node import PeriodicTask
from protocol.runtime.operator_requests import CommandReply, OperatorCommand, parse_operator_command
from protocol.runtime.process import ProcessError, RealtimeProcess, fail, load_or_fail, parse_process_args
from protocol.runtime.realtime import Delivery, RunnerHooks
from protocol.runtime.token import client_token, control_token, panel_token
from protocol.topics import Link

#: A silence of the downlink longer than this is logged when it ends (``downlink_gap``) [us]: the
#: vehicle sends telemetry at 10 Hz.
DOWNLINK_GAP_US = 1_000_000
#: The panel's snapshot of the ground's state is taken this often [us] (its 10 Hz).
SNAPSHOT_PERIOD_US = 100_000
#: The runner's name for the panel's requests (its per-topic counts and latencies).
PANEL_REQUESTS = "gcs panel"


class StatusRequest:
    """``ofnav/<vehicle>/gcs/status`` takes no arguments (any JSON object asks)."""

    @classmethod
    def parse(cls, body: dict[str, object]) -> StatusRequest:
        return cls()


class GroundStation:
    """The ground process around a :class:`GroundNode`: its control link's requests, its logs."""

    def __init__(self, node: GroundNode, process: RealtimeProcess) -> None:
        self.node = node
        self.process = process
        self.log = process.log
        self._mode: FlightMode | None = None
        self._texts_logged = 0
        self._last_downlink_us: int | None = None
        #: The panel's own figures (set by the process when it serves one; read, never called into).
        self.panel_figures: Callable[[], dict[str, float] | None] = lambda: None
        node.operator.event_listeners.append(self._log_operator_event)
        if node.flow is not None:
            node.flow.field_listeners.append(self._on_flow_field)

    def command(self, command: OperatorCommand) -> CommandReply:
        """Carry out one operator command (on the runner's thread); RequestError when it cannot be."""
        return self.node.operator.dispatch(command, self.process.clock.now_us())

    def _log_operator_event(self, event: OperatorEvent) -> None:
        self.log.event(event.EVENT, **{k: v for k, v in asdict(event).items() if v is not None})

    def _on_flow_field(self, flow_field: object) -> None:
        # Called while the runner handles the frame: its publication time is the delivery's origin.
        origin = self.process.inbox.current_origin
        if origin is not None:
            latency_ms = (time.monotonic_ns() - origin[0]) / 1e6
            self.node.flow_rate.on_latency(self.process.clock.now_us(), latency_ms)

    def after_delivery(self, topic: str) -> None:
        """After each message: log the downlink's gaps, the vehicle's mode changes and its texts."""
        if topic == self.process.topics.downlink:
            now = self.process.clock.now_us()
            if self._last_downlink_us is not None and now - self._last_downlink_us > DOWNLINK_GAP_US:
                self.log.event("downlink_gap", silence_s=(now - self._last_downlink_us) / 1e6)
            self._last_downlink_us = now
        view = self.node.vehicle
        if view.mode is not self._mode:
            self.log.event(
                "vehicle_mode", mode=view.mode.name if view.mode is not None else None, armed=view.armed
            )
            self._mode = view.mode
        new = view.status_texts_received - self._texts_logged
        if new > 0:
            for _, severity, text in list(view.status_texts)[-min(new, len(view.status_texts)) :]:
                self.log.event("vehicle_says", text=text, severity=severity)
            self._texts_logged = view.status_texts_received

    def status(self) -> GroundStatus:
        return replace(self.node.status(self.process.clock.now_us()), gcs=self.panel_figures())

    def status_fields(self) -> dict[str, object]:
        """The status as the process's ``status`` log lines carry it (their ``links`` are the process's)."""
        body = to_json(self.status())
        assert isinstance(body, dict)
        body.pop("links")
        return body

    def status_request(self, request: StatusRequest) -> GroundStatus:
        return replace(self.status(), links=self.process.links_up())


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_process_args("ground", argv, "The ground station in real time.")
    config = load_or_fail("ground", args.config)
    process = RealtimeProcess("ground", config)
    links = config.links
    try:
        key = config.signing_key()
        control_access = control_token(config, "gcs_control")
        panel_access = panel_token(config) if config.ground.gcs_enabled else None
        radio = process.open_link("radio", connect=[links.radio.relay_connect])
        video = process.open_link("video", connect=[links.video.connect])
        truth = process.open_link("truth", connect=[links.truth.connect])
        process.open_session("gcs_control", listen=[links.gcs_control.listen])
    except (ConfigError, ProcessError) as error:
        process.close()
        fail("ground", str(error), process.log)
    buses: dict[Link, Bus] = {Link.RADIO: radio, Link.VIDEO: video, Link.TRUTH: truth}
    flight_log = open_flight_log(process, args.out)
    if flight_log is not None:
        buses = {link: flight_log.wrap(bus) for link, bus in buses.items()}
    node = GroundNode(
        GroundConfig(
            vehicle_system_id=config.vehicle.system_id,
            heartbeat_rate_hz=config.rates.gcs_heartbeat,
            signing_key=key,
            operator=OperatorConfig(
                retries=config.ground.command_retries, retry_s=config.ground.command_retry_s
            ),
        ),
        buses,
        process.clock,
        process.topics,
    )
    station = GroundStation(node, process)
    serve = process.serve
    serve(
        "gcs_control",
        gcs_command_key(process.topics),
        parse_operator_command,
        station.command,
        token=control_access,
    )
    serve(
        "gcs_control",
        gcs_status_key(process.topics),
        StatusRequest.parse,
        station.status_request,
        token=control_access,
    )
    if config.ground.synthetic_flow:
        from ground.synthetic_flow import SyntheticFlow  # BENCHMARK ONLY

        node.frame_listeners.append(SyntheticFlow(node).on_frame)
    process.add_status(station.status_fields)
    tasks: list[PeriodicTask] = []
    endpoint = start_mavlink_endpoint(process, node) if config.mavlink.enabled else None
    panel: GcsPanel | None = None
    address = None
    if config.ground.gcs_enabled:
        panel, address = start_panel(process, station, node, panel_access)
        tasks.append(PeriodicTask("gcs_snapshot", SNAPSHOT_PERIOD_US, panel.feed.capture))
        print(f"ground: GCS panel at {address}", file=sys.stderr, flush=True)
    try:
        return process.run(
            node,
            extra_tasks=tasks,
            hooks=RunnerHooks(after_delivery=station.after_delivery),
            duration_s=args.duration,
            ready={
                "gcs_panel": address,
                "gcs_panel_configured": f"http://{config.ground.gcs_host}:{config.ground.gcs_port}",
                "gcs_control": links.gcs_control.listen,
                "mavlink": None if endpoint is None else endpoint_addresses(config.mavlink, endpoint),
                "synthetic_flow": config.ground.synthetic_flow,
                "flight_log": None if flight_log is None else str(args.out),
            },
        )
    finally:
        if panel is not None:
            panel.stop()
        if endpoint is not None:
            endpoint.stop()
        if flight_log is not None:
            flight_log.close()


def start_mavlink_endpoint(process: RealtimeProcess, node: GroundNode) -> MavlinkEndpoint:
    """Serve the MAVLink endpoint (:mod:`ground.mavlink_endpoint`) on its own thread: the vehicle's
    messages go to its clients as the radio brings them; theirs reach the node through the inbox."""
    section = process.config.mavlink
    try:
        endpoint = MavlinkEndpoint(
            EndpointSettings.from_config(section, process.config.vehicle.system_id),
            process.inbox,
            node.relay,
            on_event=process.log.event,
        )
    except OSError as error:
        process.close()
        reason = f"mavlink.listen: cannot serve the MAVLink endpoint on {section.listen}: {error}"
        fail("ground", reason, process.log)
    node.downlink_listeners.append(endpoint.from_vehicle)
    process.add_status(lambda: {"mavlink": to_json(endpoint.status())})
    endpoint.start()
    addresses = endpoint_addresses(section, endpoint)
    print(f"ground: MAVLink endpoint {addresses}", file=sys.stderr, flush=True)
    return endpoint


def endpoint_addresses(section: MavlinkSection, endpoint: MavlinkEndpoint) -> dict[str, str]:
    """The endpoint's addresses by their configuration names, ``listen`` as bound."""
    return {**section.addresses(), "listen": endpoint.endpoint}


def open_flight_log(process: RealtimeProcess, directory: Path | None) -> GroundFlightLog | None:
    """The ground's tlog and frames file in ``directory`` (None: not recorded); a directory that
    cannot be written ends the process with the reason."""
    if directory is None:
        return None
    try:
        return GroundFlightLog(directory, process.clock, process.topics)
    except OSError as error:
        process.close()
        fail("ground", f"--out {directory}: cannot record the flight there: {error}", process.log)


def start_panel(
    process: RealtimeProcess, station: GroundStation, node: GroundNode, token: str | None
) -> tuple[GcsPanel, str]:
    """Serve the GCS web panel on its own thread (asking for ``token`` when one is given); its requests
    come to the runner through the inbox."""
    config = process.config

    def enqueue(function: Callable[[], None]) -> None:
        process.inbox.put(Delivery(PANEL_REQUESTS, lambda f: f(), function, time.monotonic_ns()))

    feed = PanelFeed(node, enqueue)
    link_faults = LinkFaults(
        config.links.linkemu_control.connect,
        process.topics,
        config.zenoh,
        process.clock.now_us,
        token=client_token(config),
    )
    panel = GcsPanel(
        PanelConfig(host=config.ground.gcs_host, port=config.ground.gcs_port, token=token),
        feed,
        node.config.camera,
        link_faults,
        on_event=process.log.event,
        fault_controls=FaultControls(
            FaultClient(config.links, process.topics, config.zenoh, client_token(config))
        ),
    )
    try:
        address = panel.start()
    except OSError as error:
        process.close()
        fail("ground", f"ground.gcs_host/gcs_port: cannot serve the GCS panel: {error}", process.log)
    station.panel_figures = lambda: panel.figures
    return panel, address


if __name__ == "__main__":
    sys.exit(main())
