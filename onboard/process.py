"""``python -m onboard``: the flight software as a real-time process.

The same :class:`onboard.node.OnboardNode` as in lockstep, on the wall clock: the control loop at 50 Hz,
the telemetry and heartbeat tasks, the uplink and the sensors handled on the runner's thread as they
arrive. It listens on the radio link (the link emulator relays the ground to it) and connects to the
simulator's wiring link.

The translation estimator is the vision estimator (:mod:`onboard.estimation.vision_estimator`), fed by the IMU
and barometer on the wiring link and by the ground's OFNAV_FLOW_FIELD on the radio, and nothing else:
the process opens no link to the simulator's truth. Only the test switch ``onboard.test_truth_estimator``
makes it fly on the simulator's truth instead (:mod:`onboard.testing.truth_feed`, TEST ONLY), and then every
log line, status and a STATUSTEXT every 30 s say so.

Logged with the onboard's own times (``t_us``, the clock the node sees): ``mode`` (each mode change, with
the time of the last valid uplink and the uplink count at that moment), ``uplink_lost`` (the link
monitor's 5 s timeout, with the time of the last valid uplink), ``uplink_back`` (the first valid uplink
after a loss), ``uplink_gap`` (the first valid uplink after a silence of more than 1 s, with its
length), ``statustext`` (everything the vehicle tells the ground), ``mode_event`` (each event of the mode
machine with its ``kind``, the ``mode`` it entered or flies, the ``previous`` mode, its figures
``height_m`` and ``timeout_s`` (null where the kind has none) and its ``text``, the STATUSTEXT's words:
tests wait on the kind, not the words), ``parameters`` (at the start: the parameter file, the values
it changed from the defaults and what could not be taken from it).

The parameters set over MAVLink are kept in ``onboard.parameters_file`` beside the configuration and
applied at the next start. When that file cannot be written (a read-only configuration folder, as
under compose), a set value is still flown and the vehicle says in a STATUSTEXT that it was not kept.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import asdict

from onboard.estimation.estimate import TranslationEstimator
from onboard.modes.events import ModeEvent
from onboard.node import OnboardConfig, OnboardNode
from onboard.parameters.store import ParameterFile
from protocol.faults import Fault, FaultService, FaultTarget, kinds_of, parse_fault_request
from protocol.flight_modes import FlightMode
from protocol.geometry.geodesy import GeodeticOrigin
from protocol.mavlink import ofnav as mavlink
from protocol.runtime.config import ConfigError, OfnavConfig
from protocol.runtime.control import onboard_faults_key
from protocol.runtime.node import PeriodicTask
from protocol.runtime.process import ProcessError, RealtimeProcess, fail, load_or_fail, parse_process_args
from protocol.runtime.realtime import RunnerHooks
from protocol.runtime.token import control_token
from protocol.topics import Link

NOTICE_PERIOD_S = 30.0
#: A silence of the uplink longer than this is logged when it ends (``uplink_gap``) [us]: the ground
#: sends a heartbeat every 0.5 s, so 1 s is two missed.
UPLINK_GAP_US = 1_000_000


def onboard_config_from(config: OfnavConfig, signing_key: bytes) -> OnboardConfig:
    """The flight software's settings from the configuration file (before the parameter file's values,
    which the node applies over them)."""
    r, v = config.rates, config.vehicle
    return OnboardConfig(
        system_id=v.system_id,
        imu_rate_hz=r.imu,
        control_rate_hz=r.control,
        telemetry_rate_hz=r.telemetry,
        heartbeat_rate_hz=r.heartbeat,
        signing_key=signing_key,
        origin=GeodeticOrigin(v.origin_lat_deg, v.origin_lon_deg, v.origin_alt_m),
    )


def translation_estimator(process: RealtimeProcess) -> tuple[TranslationEstimator | None, str | None]:
    """The estimator to fly on (None: the node's own vision estimator) and the notice the vehicle
    repeats about it (None: nothing to warn about)."""
    if process.config.onboard.test_truth_estimator:
        from onboard.testing.truth_feed import NOTICE, open_truth_feed  # TEST ONLY

        return open_truth_feed(process), NOTICE
    return None, None


class OnboardLog:
    """Logs the flight software's mode changes, link-monitor events and status texts.

    The node is not changed: this reads its public state after each task and each message, and
    listens to its status texts and mode events.
    """

    def __init__(self, node: OnboardNode, process: RealtimeProcess, estimator_note: str | None) -> None:
        self.node = node
        self.process = process
        self.log = process.log
        self.estimator_note = estimator_note
        self._mode = node.modes.mode
        self._losses = 0
        self._lost = False
        self._first_uplink_seen = False
        self._previous_uplink_us: int | None = None
        node.status_text_listeners.append(self._log_status_text)
        node.mode_event_listeners.append(self._log_mode_event)

    def _log_status_text(self, text: str, severity: int) -> None:
        self.log.event("statustext", text=text, severity=severity)

    def _log_mode_event(self, event: ModeEvent) -> None:
        self.log.event(
            "mode_event",
            t_us=event.time_us,
            kind=event.kind.name,
            mode=event.mode.name,
            previous=event.previous.name,
            height_m=event.height_m,
            timeout_s=event.timeout_s,
            text=event.text,
        )

    def _check_mode(self, now_us: int) -> None:
        mode = self.node.modes.mode
        if mode is self._mode:
            return
        link = self.node.link
        self.log.event(
            "mode",
            t_us=now_us,
            mode=mode.name,
            previous=self._mode.name,
            last_uplink_us=link.last_uplink_us,
            uplink_messages=link.message_count,
            estimator=self.node.estimator.name,
        )
        self._mode = mode

    def after_task(self, name: str, now_us: int) -> None:
        if name != "control":
            return
        self._check_mode(now_us)
        link = self.node.link
        if link.loss_count != self._losses:
            self._losses = link.loss_count
            self._lost = True
            self.log.event(
                "uplink_lost",
                t_us=now_us,
                last_uplink_us=link.last_uplink_us,
                loss_began_us=link.last_loss_us,
                uplink_messages=link.message_count,
                mode=self.node.modes.mode.name,
            )

    def after_delivery(self, topic: str) -> None:
        now = self.process.clock.now_us()
        self._check_mode(now)
        if topic != self.process.topics.uplink:
            return
        link = self.node.link
        if link.last_uplink_us is None:
            return
        if not self._first_uplink_seen:
            self._first_uplink_seen = True
            self.log.event("uplink_first", t_us=link.last_uplink_us)
            self.notice(now)
        previous, self._previous_uplink_us = self._previous_uplink_us, link.last_uplink_us
        if previous is not None and link.last_uplink_us - previous > UPLINK_GAP_US:
            self.log.event(
                "uplink_gap",
                t_us=link.last_uplink_us,
                silence_s=(link.last_uplink_us - previous) / 1e6,
                previous_us=previous,
            )
        if self._lost and not link.lost(now):
            self._lost = False
            self.log.event("uplink_back", t_us=link.last_uplink_us, uplink_messages=link.message_count)

    def notice(self, now_us: int) -> None:
        """Tell the ground when the vehicle flies on a test estimator."""
        if self.estimator_note is not None:
            self.node.status_text(self.estimator_note, mavlink.MAV_SEVERITY_WARNING)

    def status(self) -> dict[str, object]:
        node, link = self.node, self.node.link
        now = self.process.clock.now_us()
        estimate = node.estimate(now) if node.ahrs.initialised else None
        age = link.age_s(now)
        return {
            "mode": node.modes.mode.name,
            "armed": node.modes.mode is not FlightMode.DISARMED,
            "estimator": node.estimator.name,
            "uplink_messages": link.message_count,
            "uplink_age_s": round(age, 3) if math.isfinite(age) else None,
            "uplink_losses": link.loss_count,
            "radio": node.radio.stats.as_dict(),
            "wiring": node.wiring.stats.as_dict(),
            "commands_handled": node.commands_handled,
            "ahrs_initialised": node.ahrs.initialised,
            "height_m": round(estimate.height_m, 3) if estimate is not None and estimate.has_height else None,
            "estimate_healthy": estimate.healthy if estimate is not None else False,
            "baro_height_m": round(node.baro.height_m, 3) if math.isfinite(node.baro.height_m) else None,
            "vision": self._vision_status(node.sensor_time_us(now)),
            "mavlink": asdict(node.mavlink.counts),
            "control_lag": {
                "lag_ms": round(node.control_lag.lag_ms, 3),
                "max_lag_ms": round(node.control_lag.max_lag_ms, 3),
                "late_steps": node.control_lag.late_steps,
                "late": node.control_lag.late,
            },
            "faults": [a.fault.kind.value for a in node.cpu_starvation.active(now)],
            "parameters": {
                "lists": node.mavlink.parameters.lists_requested,
                "sets_accepted": node.mavlink.parameters.sets_accepted,
                "sets_refused": node.mavlink.parameters.sets_refused,
            },
        }

    def _vision_status(self, sensor_now_us: int) -> dict[str, object] | None:
        """The vision estimator's figures at ``sensor_now_us`` (the sensors' clock, as it runs on)."""
        vision = self.node.vision
        if vision is None:
            return None
        return {
            "initialised": vision.initialised,
            "healthy": vision.healthy(sensor_now_us),
            "coasting_s": round(vision.ekf.coasting_s(sensor_now_us), 3) if vision.initialised else None,
            "flow_fields": vision.flow_fields,
            "flow_too_late": vision.flow_too_late,
            "flow_bad": vision.flow_bad,
            "flow_vectors_used": vision.flow_vectors_used,
            "predictions_sent": self.node.predictions_sent,
        }


def fault_service(node: OnboardNode, process: RealtimeProcess) -> FaultService:
    """The flight computer's fault link (``ofnav fault cpu_starve``, the panel): each fault injected on
    the runner's thread and logged (``fault``, with its JSON form)."""

    def inject(fault: Fault, now_us: int) -> None:
        node.inject_fault(fault, now_us)
        process.log.event("fault", t_us=now_us, **fault.to_json())

    starvation = node.cpu_starvation
    return FaultService(
        FaultTarget.ONBOARD,
        kinds_of(FaultTarget.ONBOARD),
        inject,
        starvation.active,
        lambda: starvation.injected,
        process.clock.now_us,
    )


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_process_args("onboard", argv, "The flight software in real time.")
    config = load_or_fail("onboard", args.config)
    process = RealtimeProcess("onboard", config)
    try:
        key = config.signing_key()
        radio = process.open_link("radio", listen=[config.links.radio.listen])
        wiring = process.open_link("wiring", connect=[config.links.wiring.connect])
        process.open_session("onboard_control", listen=[config.links.onboard_control.listen])
        estimator, note = translation_estimator(process)
    except (ConfigError, ProcessError) as error:
        process.close()
        fail("onboard", str(error), process.log)
    node = OnboardNode(
        onboard_config_from(config, key),
        {Link.RADIO: radio, Link.WIRING: wiring},
        process.clock,
        process.topics,
        estimator,
        parameters=ParameterFile(config.parameters_path),
    )
    process.log.event(
        "parameters",
        file=str(config.parameters_path),
        changed=node.parameter_table.changed(),
        problems=node.parameter_problems,
    )
    observer = OnboardLog(node, process, note)
    process.add_status(observer.status)
    faults = fault_service(node, process)
    process.serve(
        "onboard_control",
        onboard_faults_key(process.topics),
        parse_fault_request,
        faults.handle,
        token=control_token(config, "onboard_control"),
    )
    notice_us = round(NOTICE_PERIOD_S * 1e6)
    notices = (
        [] if note is None else [PeriodicTask("estimator_notice", notice_us, observer.notice, notice_us - 1)]
    )
    return process.run(
        node,
        extra_tasks=notices,
        hooks=RunnerHooks(after_task=observer.after_task, after_delivery=observer.after_delivery),
        duration_s=args.duration,
        ready={
            "onboard_control": config.links.onboard_control.listen,
            "estimator": node.estimator.name,
            "test_truth_estimator": config.onboard.test_truth_estimator,
        },
    )


if __name__ == "__main__":
    sys.exit(main())
