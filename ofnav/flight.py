"""Flies a scenario in lockstep: wires the simulator, onboard and ground nodes, runs, reports.

This is the one module (with :mod:`protocol.runtime.lockstep`) allowed to import the other nodes: the
simulator hosts the flight software and the ground station, as in software-in-the-loop testing.

The flight software flies on the estimator the scenario names: the vision estimator (the onboard
node's own, fed by nothing but the vehicle's wiring and the radio), or, for tests of the controller
alone, the TEST ONLY truth estimator, which only this module can hand the truth feed. For the metrics
only, an :class:`OdometerProbe` reads both of the vision estimator's odometers at 10 Hz (the vehicle
reports the one it flies on).
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ground.node import GroundConfig, GroundNode
from ofnav.lockstep_process import RestartableNode
from ofnav.recorder import FlightRecord, FlightRecorder, Series
from ofnav.report.measure import compute_metrics
from ofnav.report.metrics import (
    FlightMetrics,
    LinkMetrics,
    RefusedCommand,
    RunInfo,
    VisionCounters,
)
from ofnav.report.plots import write_plots
from ofnav.scenarios.checks import CheckResult, evaluate
from ofnav.scenarios.spec import Scenario
from onboard.control.starvation import SimulatedCpu
from onboard.estimation.vision_estimator import PositionSource, VisionEstimator, VisionParams
from onboard.modes.events import ModeEvent
from onboard.modes.machine import ModeParams
from onboard.node import OnboardConfig, OnboardNode, flight_vision_params
from onboard.testing.truth_estimator import TruthEstimator
from protocol.faults import Fault as FaultRequest
from protocol.faults import FaultKind, FaultTarget
from protocol.ground_map import encode_ground_map
from protocol.mavlink.codec import SIGNING_EPOCH_UNIX_S, MavlinkCodec
from protocol.mavlink.packet_memo import PacketMemo
from protocol.mavlink.tlog import SIM_EPOCH_UNIX_US
from protocol.runtime.arguments import RequestError
from protocol.runtime.bus import FixedLatency, InMemoryBus
from protocol.runtime.clock import SimClock
from protocol.runtime.link_requests import LinkDirection, LinkRequest
from protocol.runtime.lockstep import LockstepRunner
from protocol.runtime.node import Node, PeriodicTask
from protocol.runtime.operator_requests import OperatorCommand
from protocol.topics import Link, Topics
from sim.link import LinkEmulator
from sim.node import SimConfig, SimNode, ground_map_of
from sim.wind import Gust, WindParams


def lockstep_signing_key(seed: int) -> bytes:
    """The radio signing key of a lockstep run (derived from the seed: runs are reproducible)."""
    return hashlib.sha256(f"ofnav lockstep radio key {seed}".encode()).digest()


def sim_config_for(scenario: Scenario, camera_enabled: bool | None = None) -> SimConfig:
    """The simulator configuration a scenario asks for."""
    w = scenario.wind
    sigma = w.turbulence_sigma_mps
    wind = WindParams(
        steady_W_mps=w.steady_ned_mps,
        turbulence_sigma_mps=(sigma, sigma, sigma / 2.0),
        turbulence_time_constant_s=w.turbulence_time_constant_s,
        gusts=tuple(Gust(g.start_s, g.duration_s, g.peak_ned_mps) for g in w.gusts),
    )
    base = SimConfig()
    render = replace(
        base.render, noise_sigma_dn=scenario.camera.noise_sigma_dn, blur_samples=scenario.camera.blur_samples
    )
    enabled = scenario.camera.enabled if camera_enabled is None else camera_enabled
    return replace(
        base,
        video_latency_s=scenario.links.video_latency_ms / 1000.0,
        seed=scenario.seed,
        wind=wind,
        ground=scenario.ground,
        camera_enabled=enabled,
        render=render,
    )


class OdometerProbe:
    """Reads both odometers of the vision estimator at 10 Hz (evaluation only: a lockstep "node" that
    looks into the flight software; the vehicle itself reports only the odometer it flies on)."""

    name = "probe"

    def __init__(self, estimator: VisionEstimator) -> None:
        self.estimator = estimator
        self.rows: dict[PositionSource, list[tuple[float, np.ndarray]]] = {"flow": [], "ekf": []}

    def periodic_tasks(self) -> list[PeriodicTask]:
        return [PeriodicTask("odometers", 100_000, self._sample)]

    def _sample(self, now_us: int) -> None:
        if not self.estimator.initialised:
            return
        for source, rows in self.rows.items():
            rows.append((now_us / 1e6, self.estimator.position_ne_m(source)))

    def series(self) -> dict[str, Series]:
        return {
            source: Series(np.array([t for t, _ in rows]), np.array([p for _, p in rows]).reshape(-1, 2))
            for source, rows in self.rows.items()
        }


def vision_counters(estimator: VisionEstimator) -> VisionCounters:
    """What the vision estimator took and dropped over a flight."""
    ekf = estimator.ekf
    return VisionCounters(
        flow_fields=estimator.flow_fields,
        flow_bad=estimator.flow_bad,
        flow_too_late=estimator.flow_too_late,
        flow_out_of_order=estimator.flow_out_of_order,
        flow_before_init=estimator.flow_before_init,
        flow_vectors_used=estimator.flow_vectors_used,
        flow_vectors_gated=int(ekf.flow_vectors_gated),
        flow_updates=int(ekf.flow_updates),
        flow_updates_forced=int(ekf.flow_updates_forced),
        imu_rejected=estimator.imu_rejected,
        baro_rejected=estimator.baro_rejected,
        position_source=estimator.params.position_source,
    )


@dataclass
class FlightResult:
    """What a flight produced."""

    metrics: FlightMetrics
    record: FlightRecord
    out_dir: Path | None
    files: list[str] = field(default_factory=list)
    #: The mode machine's events, in order (their words reached the ground as STATUSTEXT).
    mode_events: list[ModeEvent] = field(default_factory=list)
    #: The scenario's checks on the metrics, in the scenario's order.
    checks: list[CheckResult] = field(default_factory=list)

    @property
    def failed_checks(self) -> list[CheckResult]:
        return [c for c in self.checks if not c.passed]


class Flight:
    """One scenario, wired and ready to run.

    Args:
        scenario: what to fly.
        out_dir: where to write metrics.json, flight.tlog, flight.frames (for ``ofnav replay``) and the
            plots (None: nothing written).
        camera_enabled: override the scenario's camera switch (benchmarks of the loop alone).
        sim_config: the simulator's configuration, instead of the one the scenario gives.
        vision: the vision estimator's settings, instead of the flight software's
            (:func:`onboard.node.flight_vision_params`; the odometer is still the scenario's
            ``flight.odometer``).
        plots: write the PNG plots into ``out_dir`` (off: metrics.json, the tlog and the frames only).
    """

    def __init__(
        self,
        scenario: Scenario,
        out_dir: Path | None = None,
        camera_enabled: bool | None = None,
        sim_config: SimConfig | None = None,
        vision: VisionParams | None = None,
        plots: bool = True,
    ) -> None:
        self.scenario = scenario
        self.plots = plots
        self.out_dir = Path(out_dir) if out_dir is not None else None
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        self.clock = SimClock()
        self.topics = Topics("1")
        seeds = np.random.SeedSequence([scenario.seed, 1]).spawn(1)
        self.radio_link = LinkEmulator(
            np.random.default_rng(seeds[0]),
            {LinkDirection.UPLINK: self.topics.uplink, LinkDirection.DOWNLINK: self.topics.downlink},
        )
        self.radio_link.configure(latency_ms=scenario.links.radio_latency_ms)
        self.buses = {
            Link.RADIO: InMemoryBus(self.clock, self.radio_link),
            Link.WIRING: InMemoryBus(self.clock, FixedLatency(0)),
            # The video latency is the camera pipeline's (SimConfig.video_latency_s), not the bus's.
            Link.VIDEO: InMemoryBus(self.clock, FixedLatency(0)),
            Link.TRUTH: InMemoryBus(self.clock, FixedLatency(0)),
        }
        key = lockstep_signing_key(scenario.seed)
        stamp = self._signing_timestamp
        config = sim_config if sim_config is not None else sim_config_for(scenario, camera_enabled)
        self.sim = SimNode(config, self.buses, self.clock, self.topics)
        onboard_config = OnboardConfig(
            signing_key=key,
            imu_rate_hz=self.sim.config.imu_rate_hz,
            modes=replace(ModeParams(), hover_uses_position=scenario.flight.hover_uses_position),
            camera=self.sim.config.camera,
            vision=replace(vision or flight_vision_params(), position_source=scenario.flight.odometer),
            flow_prediction=scenario.flight.flow_prediction,
            # The vehicle's geodetic origin is where the simulated world lies (the GPS's origin).
            origin=self.sim.config.gps.origin,
        )
        self.onboard = OnboardNode(
            onboard_config,
            self.buses,
            self.clock,
            self.topics,
            self._make_estimator(),
            signing_timestamp=stamp,
        )
        self.estimator = self.onboard.estimator
        self.mode_events: list[ModeEvent] = []
        self.onboard.mode_event_listeners.append(self.mode_events.append)
        ground_config = GroundConfig(signing_key=key, camera=self.sim.config.camera)
        #: The ground station, as a process that a ``ground_restart`` fault kills and starts again.
        self.ground_process: RestartableNode[GroundNode] = RestartableNode(
            "ground",
            self.buses,
            lambda buses: GroundNode(ground_config, buses, self.clock, self.topics, signing_timestamp=stamp),
        )
        gps_origin = self.sim.config.gps.origin
        out = self.out_dir
        self.recorder = FlightRecorder(
            self.topics,
            out / "flight.tlog" if out else None,
            gps_origin,
            frames_path=out / "flight.frames" if out else None,
        )
        if out is not None and self.sim.renderer is not None:
            # The replay's 3D scene shows the ground the camera saw.
            ground_map = ground_map_of(self.sim.renderer.ground, self.sim.config.ground_map_max_side_px)
            self.recorder.record_ground_map(self.clock.now_us(), encode_ground_map(ground_map))
        for bus in self.buses.values():
            bus.tap(self.recorder.tap)
        #: The packets the flight's codecs encoded: every node is in this process, so a packet one of
        #: them sends is decoded by the others without pymavlink's decode (protocol.mavlink.packet_memo).
        self.packets = PacketMemo()
        for codec in self._codecs():
            codec.use_memo(self.packets)
        nodes: list[Node] = [self.sim, self.onboard, self.ground_process]
        vision_estimator = self.onboard.vision
        self.probe = OdometerProbe(vision_estimator) if vision_estimator is not None else None
        if self.probe is not None:
            nodes.append(self.probe)
        self.runner = LockstepRunner(self.clock, nodes, list(self.buses.values()))
        # A starved flight computer's delays are simulated time, not the wall clock's.
        self.onboard.cpu = SimulatedCpu(self.runner.at)
        #: Scenario commands the ground's operator core refused: (time [s], word, why).
        self.refused: list[tuple[float, str, str]] = []
        for scheduled in scenario.commands:
            self.runner.at(round(scheduled.at_s * 1e6), functools.partial(self._send, scheduled.command))
        for fault in scenario.faults:
            self.runner.at(round(fault.at_s * 1e6), functools.partial(self._inject, fault.request()))

    @property
    def ground(self) -> GroundNode:
        """The ground station running now (after a restart, the fresh one)."""
        return self.ground_process.node

    def _codecs(self) -> list[MavlinkCodec]:
        """The MAVLink codecs of the nodes and the recorder."""
        return [
            self.sim.codec,
            self.onboard.radio,
            self.onboard.wiring,
            self.ground.radio,
            self.ground.truth_codec,
            self.recorder.codec,
        ]

    def _signing_timestamp(self) -> int:
        return (SIM_EPOCH_UNIX_US // 1_000_000 - SIGNING_EPOCH_UNIX_S) * 100_000 + self.clock.now_us() // 10

    def _make_estimator(self) -> TruthEstimator | None:
        """The scenario's estimator: None for the vision estimator (the onboard node makes its own, fed
        only by its sensors and the radio), or the TEST ONLY truth estimator."""
        if self.scenario.estimator == "vision":
            return None
        if self.scenario.estimator != "truth":
            raise ValueError(f"unknown estimator {self.scenario.estimator!r}")
        estimator = TruthEstimator()
        # Only here, in the lockstep runner, can the flight software be handed the truth feed.
        self.buses[Link.TRUTH].subscribe(self.topics.truth, estimator.on_truth_payload)
        return estimator

    def _send(self, command: OperatorCommand, now_us: int) -> None:
        """A scenario command, through the ground's operator core as the panel's would go; a refusal
        is kept (and shows in the metrics), as an operator would read it on the panel."""
        if not self.ground_process.up:
            self.refused.append((now_us / 1e6, command.DO, "the ground station is down (restarting)"))
            return
        try:
            self.ground.operator.dispatch(command, now_us)
        except RequestError as error:
            self.refused.append((now_us / 1e6, command.DO, str(error)))

    def _inject(self, fault: FaultRequest, now_us: int) -> None:
        """The scenario's ``fault`` at ``now_us``, handed to the part of the system that carries it out
        (``clear`` ends the simulator's faults and the flight computer's)."""
        if fault.kind is FaultKind.RADIO_CUT:
            self.radio_link.apply(LinkRequest.cut())
        elif fault.kind is FaultKind.RADIO_RESTORE:
            self.radio_link.apply(LinkRequest.restore())
        elif fault.kind is FaultKind.CLEAR:
            self.sim.inject_fault(fault, now_us)
            self.onboard.inject_fault(fault, now_us)
        elif fault.target is FaultTarget.SIM:
            self.sim.inject_fault(fault, now_us)
        elif fault.target is FaultTarget.ONBOARD:
            self.onboard.inject_fault(fault, now_us)
        elif fault.kind is FaultKind.GROUND_RESTART:
            self._restart_ground(fault, now_us)
        else:
            raise ValueError(f"{fault.kind.value}: not a fault a lockstep flight can inject")

    def _restart_ground(self, fault: FaultRequest, now_us: int) -> None:
        """The ground process killed at ``now_us`` (no uplink, no flow, no heartbeat) and a fresh one,
        with a fresh operator core, started ``duration_s`` later (at once without one)."""
        if not self.ground_process.up:
            return  # already down: its restart is on the way
        self.ground_process.kill(now_us)
        down_us = round((fault.duration_s or 0.0) * 1e6)
        self.runner.at(now_us + down_us, self._ground_back)

    def _ground_back(self, now_us: int) -> None:
        ground = self.ground_process.restart(now_us)
        for codec in (ground.radio, ground.truth_codec):
            codec.use_memo(self.packets)

    def run(
        self, progress: Callable[[float, float], None] | None = None, chunk_s: float = 1.0
    ) -> FlightResult:
        """Fly the whole scenario; ``progress(sim_time_s, duration_s)`` is called after each chunk."""
        duration_us = round(self.scenario.duration_s * 1e6)
        chunk_us = int(chunk_s * 1e6)
        start = time.perf_counter()
        t = self.clock.now_us()
        try:
            while t < duration_us:
                t = min(t + chunk_us, duration_us)
                self.runner.run_until(t)
                if progress is not None:
                    progress(t / 1e6, self.scenario.duration_s)
        finally:
            self.sim.close()
        wall_s = time.perf_counter() - start
        record = self.recorder.finish()
        if self.probe is not None:
            record.odometers = self.probe.series()
        touchdowns = [(td.time_us / 1e6, td.vertical_speed_mps) for td in self.sim.vehicle.touchdowns]
        metrics = compute_metrics(
            self._run_info(wall_s), record, self.scenario, touchdowns, self.sim.config.camera
        )
        metrics_json = metrics.to_json()
        files: list[str] = []
        if self.out_dir is not None:
            (self.out_dir / "metrics.json").write_text(json.dumps(metrics_json, indent=2) + "\n")
            plots = (
                write_plots(record, self.scenario, self.out_dir, self.sim.config.camera) if self.plots else []
            )
            files = ["metrics.json", "flight.tlog", "flight.frames", *plots]
        checks = evaluate(self.scenario.checks, metrics_json)
        return FlightResult(metrics, record, self.out_dir, files, list(self.mode_events), checks)

    def _run_info(self, wall_s: float) -> RunInfo:
        """The run's own figures, and the nodes' counters as they are now (copies: the nodes go on)."""
        flow = self.ground.flow
        vision = self.onboard.vision
        return RunInfo(
            scenario=self.scenario.name,
            seed=self.scenario.seed,
            estimator=self.estimator.name,
            duration_s=self.scenario.duration_s,
            wall_time_s=round(wall_s, 3),
            real_time_factor=round(self.scenario.duration_s / wall_s, 2) if wall_s > 0 else None,
            frames_rendered=self.sim.frames_rendered,
            frames_received_by_ground=self.ground.frames_received,
            flow_stage=copy.deepcopy(flow.stats) if flow is not None else None,
            links=LinkMetrics(
                uplink_received_by_vehicle=copy.deepcopy(self.onboard.radio.stats),
                downlink_received_by_ground=copy.deepcopy(self.ground.radio.stats),
                radio_emulator={
                    d: copy.deepcopy(self.radio_link.counters(d)) for d in self.radio_link.directions
                },
            ),
            tasks={f"{s.node}.{s.task}": s.runs for s in self.runner.stats},
            flow_prediction=self.scenario.flight.flow_prediction,
            flow_predictions_sent=self.onboard.predictions_sent,
            vision=vision_counters(vision) if vision is not None else None,
            commands_refused=tuple(RefusedCommand(round(t, 3), do, why) for t, do, why in self.refused),
        )
