"""``python -m ground``: the ground station as a real-time process.

The same :class:`ground.node.GroundNode` as in lockstep, on the wall clock, connected to the radio
(through the link emulator), the video and the truth links. The operator's side is the GCS control
link (``links.gcs_control``): JSON requests on ``ofnav/<vehicle>/gcs/command`` (the commands of the
scenarios: arm, disarm, takeoff, land, hover, velocity, position, manual_mode, manual, emergency_land)
and ``ofnav/<vehicle>/gcs/status`` (what the ground knows of the vehicle), used by the tests and the
benchmark; and the GCS web panel (:mod:`ground.gcs`, ``ground.gcs_host``:``gcs_port``, default
http://127.0.0.1:8080), served on its own thread: it reads copies of the node's state and posts its
commands to the runner's inbox, the same path as the control link's requests.

Pre-programmed trajectories (``{"do": "trajectory", "name": "square" | "circle" |
"velocity_profile"}``, :mod:`ground.operator.trajectories`) are flown from here: the ``trajectory`` task
sends the reference of the moment every 100 ms as a standard SET_POSITION_TARGET_LOCAL_NED, and any
other command stops it.

The radio is UDP: a COMMAND_LONG whose COMMAND_ACK does not come within ``ground.command_retry_s`` is
sent again, ``ground.command_retries`` times at most, with its ``confirmation`` field counting the
attempts (the MAVLink convention).

Logged: ``command`` (sent), ``command_retry``, ``command_unacknowledged``, ``ack`` (with the round trip),
``vehicle_mode`` (a mode change seen in the vehicle's heartbeat), ``vehicle_says`` (its STATUSTEXTs),
``downlink_gap`` (the first downlink message after a silence of more than 1 s).
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ground.gcs.feed import PanelFeed
from ground.gcs.link_faults import LinkFaults
from ground.gcs.panel import GcsPanel, PanelConfig
from ground.node import GroundConfig, GroundNode
from ground.operator.command_log import CommandLog
from ground.operator.commander import Acknowledgement
from ground.operator.trajectories import TRAJECTORY_NAMES, Anchor, Trajectory, make_trajectory
from protocol.flight_modes import FlightMode
from protocol.mavlink import ofnav as mavlink
from protocol.runtime.config import ConfigError
from protocol.runtime.control import gcs_command_key, gcs_status_key
from protocol.runtime.node import PeriodicTask
from protocol.runtime.process import ProcessError, RealtimeProcess, fail, load_or_fail, parse_process_args
from protocol.runtime.realtime import Delivery, RunnerHooks
from protocol.topics import Link
from protocol.video import VideoFrame

RETRY_CHECK_PERIOD_US = 100_000
#: A silence of the downlink longer than this is logged when it ends (``downlink_gap``) [us]: the
#: vehicle sends telemetry at 10 Hz.
DOWNLINK_GAP_US = 1_000_000
#: A pre-programmed trajectory's reference is sent this often [us] (the vehicle's telemetry rate).
TRAJECTORY_PERIOD_US = 100_000
#: Modes a trajectory flies in; in any other (the operator or a failsafe took over) it stops.
TRAJECTORY_MODES = (FlightMode.HOVER, FlightMode.VELOCITY, FlightMode.POSITION)
#: The panel's snapshot of the ground's state is taken this often [us] (its 10 Hz).
SNAPSHOT_PERIOD_US = 100_000
#: The runner's name for the panel's requests (its per-topic counts and latencies).
PANEL_REQUESTS = "gcs panel"
#: The flow rate is measured over this many fields (a minute at 10 Hz).
FLOW_TIMES_KEPT = 600


@dataclass
class _Outstanding:
    message: mavlink.MAVLink_command_long_message
    label: str
    first_sent_us: int
    last_sent_us: int
    attempts: int = 1


def _number(body: dict[str, Any], name: str, default: float | None = None) -> float:
    value = body.get(name, default)
    if value is None:
        raise ValueError(f"{body.get('do')}: {name} is required")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{body.get('do')}: {name} must be a finite number, got {value!r}")
    return float(value)


def _pair(body: dict[str, Any], name: str) -> tuple[float, float]:
    value = body.get(name)
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise ValueError(f"{body.get('do')}: {name} must be a list of 2 numbers, got {value!r}")
    return (_number({name: value[0]}, name), _number({name: value[1]}, name))


class GroundStation:
    """The ground process's operator interface and its logs around a :class:`GroundNode`."""

    def __init__(self, node: GroundNode, process: RealtimeProcess) -> None:
        self.node = node
        self.process = process
        self.log = process.log
        settings = process.config.ground
        self.retry_us = round(settings.command_retry_s * 1e6)
        self.retries = settings.command_retries
        self._outstanding: dict[int, _Outstanding] = {}
        self._mode: FlightMode | None = None
        self._texts = 0
        self._last_seq: int | None = None
        self.frames_missing = 0
        self.frame_time_us: int | None = None
        self.commands_sent = 0
        self.acks_received = 0
        self.round_trips_ms: list[float] = []
        self._last_downlink_us: int | None = None
        self.command_log = CommandLog()
        self.trajectory: Trajectory | None = None
        self._trajectory_start_us = 0
        self.trajectory_references_sent = 0
        #: Ground clock times of the last flow fields published, for the flow's rate.
        self.flow_times_us: deque[int] = deque(maxlen=FLOW_TIMES_KEPT)
        #: (ground time [us], the newer frame's publication to its flow field's [ms]).
        self.frame_to_flow_ms: deque[tuple[int, float]] = deque(maxlen=FLOW_TIMES_KEPT)
        #: The panel's own figures (set by the process when it serves one; read, never called into).
        self.panel_figures: Callable[[], dict[str, Any] | None] = lambda: None
        node.ack_listeners.append(self._on_ack)
        node.frame_listeners.append(self._on_frame)
        if node.flow is not None:
            node.flow.field_listeners.append(self._on_flow_field)

    # --- commands ----------------------------------------------------------------------------------

    def command(self, body: dict[str, Any]) -> dict[str, Any]:
        """Carry out one operator request (on the runner's thread); ValueError when it is malformed."""
        do = body.get("do")
        now = self.process.clock.now_us()
        g, c = self.node, self.node.commander
        if do == "trajectory":
            return self.start_trajectory(str(body.get("name")), now)
        if self.trajectory is not None:
            self.stop_trajectory(f"operator command {do}")
        if do == "stop_trajectory":
            return {"sent": "nothing (trajectory stopped)"}
        if do != "manual":
            g.manual_sticks = None
        if do == "arm":
            message = c.arm(now)
        elif do == "disarm":
            message = c.disarm(now, force=bool(body.get("force", False)))
        elif do == "takeoff":
            message = c.takeoff(now, _number(body, "height_m"))
        elif do == "land":
            message = c.land(now)
        elif do == "hover":
            message = c.hover(now)
        elif do == "velocity":
            message = c.velocity(
                now,
                _pair(body, "velocity_ne_mps"),
                _number(body, "climb_rate_mps", 0.0),
                _number(body, "yaw_rate_radps", 0.0),
            )
        elif do == "position":
            yaw_deg = body.get("yaw_deg")
            yaw = None if yaw_deg is None else math.radians(_number(body, "yaw_deg"))
            message = c.position(now, _pair(body, "position_ne_m"), _number(body, "height_m"), yaw)
        elif do == "manual_mode":
            message = c.set_mode(now, FlightMode.MANUAL)
        elif do == "emergency_land":
            message = c.set_mode(now, FlightMode.EMERGENCY_LAND)
        elif do == "manual":
            sticks = tuple(
                _number(body, name, default)
                for name, default in (("roll", 0.0), ("pitch", 0.0), ("yaw", 0.0), ("thrust", 0.5))
            )
            g.manual_sticks = sticks  # type: ignore[assignment]
            self.log.event("command", do=do, sticks=list(sticks))
            return {"sent": "manual sticks (streamed as MANUAL_CONTROL)"}
        else:
            raise ValueError(
                f"unknown command {do!r}; known: arm, disarm, takeoff, land, hover, velocity, position, "
                "manual_mode, manual, emergency_land, trajectory, stop_trajectory"
            )
        g.send(message)
        self.commands_sent += 1
        label = message.get_type()
        command = None
        if isinstance(message, mavlink.MAVLink_command_long_message):
            command = message.command
            label = c.pending[command].label
            self._outstanding[command] = _Outstanding(message, label, now, now)
        record = self.command_log.sent(label if command is not None else f"{do} ({label})", now, command)
        self.log.event("command", do=do, label=label)
        return {"sent": label, "number": record.number}

    # --- pre-programmed trajectories (timed references from the ground) ----------------------------

    def start_trajectory(self, name: str, now_us: int) -> dict[str, Any]:
        """Start flying trajectory ``name`` from where the vehicle is; ValueError when it cannot."""
        if name not in TRAJECTORY_NAMES:
            raise ValueError(f"trajectory: unknown name {name!r}; known: {', '.join(TRAJECTORY_NAMES)}")
        view = self.node.vehicle
        if view.mode not in TRAJECTORY_MODES:
            mode = view.mode.name if view.mode is not None else "unknown"
            raise ValueError(f"trajectory {name} refused: the vehicle is in {mode}, not hovering or flying")
        p, a = view.local_position, view.attitude
        if p is None or a is None or not (math.isfinite(p.x) and math.isfinite(p.y)):
            raise ValueError(f"trajectory {name} refused: the vehicle reports no horizontal position")
        self.node.manual_sticks = None
        self.trajectory = make_trajectory(name, Anchor((p.x, p.y), -p.z, a.yaw))
        self._trajectory_start_us = now_us
        self.log.event("trajectory", state="started", name=name, duration_s=self.trajectory.duration_s)
        self.command_log.sent(f"trajectory {name} (references every 0.1 s)", now_us, None)
        self._send_reference(now_us)
        return {"sent": f"trajectory {name}", "duration_s": self.trajectory.duration_s}

    def stop_trajectory(self, why: str) -> None:
        if self.trajectory is not None:
            self.log.event("trajectory", state="stopped", name=self.trajectory.name, why=why)
            self.trajectory = None

    def trajectory_progress(self, now_us: int) -> tuple[str, float, float] | None:
        """(name, time since its start [s], its duration [s]) while one is flown."""
        if self.trajectory is None:
            return None
        return self.trajectory.name, (now_us - self._trajectory_start_us) / 1e6, self.trajectory.duration_s

    def _send_reference(self, now_us: int) -> None:
        assert self.trajectory is not None
        ref = self.trajectory.reference((now_us - self._trajectory_start_us) / 1e6)
        c = self.node.commander
        if ref.kind == "position":
            message = c.position(now_us, ref.position_ne_m, ref.height_m)
        else:
            message = c.velocity(now_us, ref.velocity_ne_mps, ref.climb_rate_mps)
        self.node.send(message)
        self.trajectory_references_sent += 1

    def fly_trajectory(self, now_us: int) -> None:
        """The trajectory task: send the reference of the moment; hover at the end; stop when the
        vehicle left the modes a trajectory flies in (after the first second, for the mode change to
        come back in telemetry)."""
        if self.trajectory is None:
            return
        elapsed_s = (now_us - self._trajectory_start_us) / 1e6
        mode = self.node.vehicle.mode
        if elapsed_s > 1.0 and mode not in TRAJECTORY_MODES:
            self.stop_trajectory(f"the vehicle is in {mode.name if mode is not None else 'unknown'}")
            return
        if self.trajectory.finished(elapsed_s):
            self.command({"do": "hover"})
            self.log.event("trajectory", state="finished")
            return
        self._send_reference(now_us)

    def _on_flow_field(self, flow_field: object) -> None:
        now = self.process.clock.now_us()
        self.flow_times_us.append(now)
        # Called while the runner handles the frame: its publication time is the delivery's origin.
        origin = self.process.inbox.current_origin
        if origin is not None:
            self.frame_to_flow_ms.append((now, (time.monotonic_ns() - origin[0]) / 1e6))

    def flow_rate(self, now_us: int, window_s: float = 10.0) -> dict[str, float | int | None]:
        """The flow fields sent over the last ``window_s``: their rate [Hz], the longest gap between
        two [ms], how many gaps exceeded 150 ms (the 120 ms pair plus a frame period's margin), and
        the time from the newer frame's publication to the field's, the ground's share of the flow's
        latency (queueing behind other work, then the flow itself), p99 and max [ms]."""
        start = now_us - round(window_s * 1e6)
        times = [t for t in self.flow_times_us if t >= start]
        if len(times) < 2:
            return {"rate_hz": None, "max_gap_ms": None, "gaps_over_150ms": None}
        gaps = np.diff(times)
        delays = [d for t, d in self.frame_to_flow_ms if t >= start]
        return {
            "rate_hz": round(len(times) / window_s, 2),
            "max_gap_ms": round(float(gaps.max()) / 1000.0, 1),
            "gaps_over_150ms": int(np.sum(gaps > 150_000)),
            "frame_to_flow_p99_ms": round(float(np.percentile(delays, 99)), 1) if delays else None,
            "frame_to_flow_max_ms": round(max(delays), 1) if delays else None,
        }

    def retry(self, now_us: int) -> None:
        """Send again the commands whose acknowledgement is overdue; give up after the retries."""
        for command, item in list(self._outstanding.items()):
            if now_us - item.last_sent_us < self.retry_us:
                continue
            if item.attempts > self.retries:
                del self._outstanding[command]
                self.command_log.unanswered(command, now_us)
                self.log.event("command_unacknowledged", label=item.label, attempts=item.attempts)
                continue
            item.message.confirmation = item.attempts
            item.attempts += 1
            self.command_log.resent(command)
            item.last_sent_us = now_us
            self.node.send(item.message)
            self.log.event("command_retry", label=item.label, attempt=item.attempts)

    def _on_ack(self, ack: Acknowledgement) -> None:
        self._outstanding.pop(ack.command, None)
        self.command_log.acknowledged(ack.command, ack.result_name, ack.received_us)
        self.acks_received += 1
        round_trip_ms = (ack.received_us - ack.sent_us) / 1000.0
        self.round_trips_ms.append(round_trip_ms)
        self.log.event(
            "ack", label=ack.label, result=ack.result_name, accepted=ack.accepted, round_trip_ms=round_trip_ms
        )

    # --- what the vehicle says ---------------------------------------------------------------------

    def _on_frame(self, frame: VideoFrame) -> None:
        if self._last_seq is not None and frame.seq > self._last_seq + 1:
            missing = frame.seq - self._last_seq - 1
            self.frames_missing += missing
        self._last_seq = frame.seq
        self.frame_time_us = frame.time_us

    def after_delivery(self, topic: str) -> None:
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
        texts = view.status_texts
        if len(texts) > self._texts:
            for received_us, severity, text in texts[self._texts :]:
                self.log.event("vehicle_says", text=text, severity=severity)
                self.command_log.status_text(text, received_us)
            self._texts = len(texts)
            # Keep the list short in a long session; the log has them all.
            if len(texts) > 200:
                del texts[:100]
                self._texts = len(texts)

    def status(self) -> dict[str, Any]:
        now = self.process.clock.now_us()
        view, node = self.node.vehicle, self.node
        position = view.local_position
        truth = node.truth
        heartbeat_age = None if view.heartbeat_us is None else round((now - view.heartbeat_us) / 1e6, 3)
        trips = np.array(self.round_trips_ms[-1000:]) if self.round_trips_ms else None
        return {
            "vehicle": {
                "mode": view.mode.name if view.mode is not None else None,
                "armed": view.armed,
                "landed_state": view.landed_state,
                "heartbeat_age_s": heartbeat_age,
                "height_m": round(-position.z, 3) if position is not None else None,
                "position_ned_m": [round(position.x, 3), round(position.y, 3), round(position.z, 3)]
                if position is not None
                else None,
                "last_text": view.status_texts[-1][2] if view.status_texts else None,
            },
            "truth": None
            if truth is None
            else {
                "height_m": round(truth.height_m, 3),
                "position_ned_m": [round(float(x), 3) for x in truth.position_ned_m],
                "on_ground": truth.on_ground,
            },
            "radio": node.radio.stats.as_dict(),
            "truth_link": node.truth_codec.stats.as_dict(),
            "video": {
                "frames_received": node.frames_received,
                "frames_malformed": node.frames_malformed,
                "frames_missing": self.frames_missing,
                "last_frame_time_us": self.frame_time_us,
            },
            "commands": {
                "sent": self.commands_sent,
                "acks": self.acks_received,
                "outstanding": [o.label for o in self._outstanding.values()],
                "round_trip_p50_ms": round(float(np.median(trips)), 3) if trips is not None else None,
            },
            "manual_sticks": list(node.manual_sticks) if node.manual_sticks is not None else None,
            "flow": self.flow_rate(now)
            | (
                {
                    "fields_published": node.flow.stats.fields_published,
                    "pairs_failed": node.flow.stats.pairs_failed,
                }
                if node.flow is not None
                else {}
            ),
            "trajectory": self.trajectory_progress(now),
            "gcs": self.panel_figures(),
        }

    def status_request(self, body: dict[str, Any]) -> dict[str, Any]:
        return self.status() | {"links": self.process.links_up()}


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_process_args("ground", argv, "The ground station in real time.")
    config = load_or_fail("ground", args.config)
    process = RealtimeProcess("ground", config)
    links = config.links
    try:
        key = config.signing_key()
        radio = process.open_link("radio", connect=[links.radio.relay_connect])
        video = process.open_link("video", connect=[links.video.connect])
        truth = process.open_link("truth", connect=[links.truth.connect])
        process.open_session("gcs_control", listen=[links.gcs_control.listen])
    except (ConfigError, ProcessError) as error:
        process.close()
        fail("ground", str(error), process.log)
    node = GroundNode(
        GroundConfig(
            vehicle_system_id=config.vehicle.system_id,
            heartbeat_rate_hz=config.rates.gcs_heartbeat,
            signing_key=key,
        ),
        {Link.RADIO: radio, Link.VIDEO: video, Link.TRUTH: truth},
        process.clock,
        process.topics,
    )
    station = GroundStation(node, process)
    process.serve("gcs_control", gcs_command_key(process.topics), station.command)
    process.serve("gcs_control", gcs_status_key(process.topics), station.status_request)
    if config.ground.synthetic_flow:
        from ground.synthetic_flow import SyntheticFlow  # BENCHMARK ONLY

        node.frame_listeners.append(SyntheticFlow(node).on_frame)
    process.add_status(station.status)
    tasks = [
        PeriodicTask("command_retry", RETRY_CHECK_PERIOD_US, station.retry),
        PeriodicTask("trajectory", TRAJECTORY_PERIOD_US, station.fly_trajectory),
    ]
    panel: GcsPanel | None = None
    address = None
    if config.ground.gcs_enabled:
        panel, address = start_panel(process, station, node)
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
                "synthetic_flow": config.ground.synthetic_flow,
            },
        )
    finally:
        if panel is not None:
            panel.stop()


def start_panel(process: RealtimeProcess, station: GroundStation, node: GroundNode) -> tuple[GcsPanel, str]:
    """Serve the GCS web panel on its own thread; its requests come to the runner through the inbox."""
    config = process.config

    def enqueue(function: Callable[[], None]) -> None:
        process.inbox.put(Delivery(PANEL_REQUESTS, lambda f: f(), function, time.monotonic_ns()))

    feed = PanelFeed(station, enqueue)
    link_faults = LinkFaults(
        config.links.linkemu_control.connect, process.topics, config.zenoh, process.clock.now_us
    )
    panel = GcsPanel(
        PanelConfig(host=config.ground.gcs_host, port=config.ground.gcs_port),
        feed,
        node.config.camera,
        link_faults,
        on_event=process.log.event,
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
