"""``python -m sim``: the simulator as a real-time process.

The same :class:`sim.node.SimNode` as in lockstep, on the wall clock: physics at 500 Hz (run for every
step, catching up after a stall, so that simulated time keeps to the wall clock), IMU and barometer on
the wiring link (the onboard connects), camera frames on the video link and truth and GPS on the truth
link (the ground connects), with a downsampled map of the ground every few seconds for the GCS's 3D
scene (display only, :mod:`protocol.ground_map`). With ``onboard.test_truth_estimator`` (TEST ONLY)
it also offers its truth on the truth-feed link, for the onboard's stand-in estimator.

The camera is rendered off the physics step (``sim.camera_render``): on a render thread (the
default) or in a child process, and the video frames are handed to Zenoh from a thread of their own
(:class:`protocol.runtime.publisher_thread.PublisherThread`), so that neither a 1-3 ms render nor a
77 KB publication delays the 2 ms physics step and the sensor samples after it. With
``camera_render = "physics"`` both happen on the runner's thread, between physics steps.

Besides the node's own output it logs, as simulator truth: ``motors`` (the armed flag the motor
controllers obey changed), ``liftoff`` and ``touchdown`` (with the vertical speed at contact).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from dataclasses import replace

from protocol.faults import (
    ActiveFaultStatus,
    Fault,
    FaultService,
    FaultTarget,
    active_status,
    kinds_of,
    parse_fault_request,
)
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.mavlink.messages import ActuatorWrenchMessage
from protocol.runtime.bus import Bus, Callback
from protocol.runtime.config import OfnavConfig
from protocol.runtime.control import sim_faults_key
from protocol.runtime.eventlog import EventLog
from protocol.runtime.process import ProcessError, RealtimeProcess, fail, load_or_fail, parse_process_args
from protocol.runtime.publisher_thread import PublisherThread
from protocol.runtime.realtime import Inbox, RunnerHooks
from protocol.runtime.token import control_token
from protocol.runtime.zenoh_bus import ZenohBus
from protocol.topics import Link
from sim.node import SimConfig, SimNode

#: The longest the runner's thread waits for the GIL held by another thread running Python (the render
#: thread between its OpenCV calls, the video publisher, Zenoh's callbacks) before it is handed over
#: [s]. Python's default, 5 ms, is more than two physics periods; a handover costs a few microseconds.
GIL_SWITCH_INTERVAL_S = 0.0005

#: How often the map of the ground is sent on the truth link [s]: a ground station that starts (or
#: restarts) later has it within seconds, and 256 KB every 5 s is nothing on a local link.
GROUND_MAP_PERIOD_S = 5.0


def ask_for_fifo_scheduling(priority: int, log: EventLog) -> None:
    """Put the calling thread, and every thread and child it starts from now on, on ``SCHED_FIFO`` at
    ``priority`` (0: leave the scheduler alone); logs ``scheduler`` with what was granted. Called
    before any other thread exists: a render or Zenoh thread left on the normal scheduler could be
    preempted while it holds the GIL, and the physics would wait for it."""
    if priority == 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as error:
        log.event("scheduler", policy="normal", asked=f"SCHED_FIFO {priority}", reason=str(error))
        return
    log.event("scheduler", policy="SCHED_FIFO", priority=priority)


def sim_config_from(config: OfnavConfig) -> SimConfig:
    """The simulated world the configuration asks for (calm air)."""
    r, s = config.rates, config.sim
    return replace(
        SimConfig(),
        seed=s.seed,
        physics_rate_hz=r.physics,
        imu_rate_hz=r.imu,
        baro_rate_hz=r.baro,
        gps_rate_hz=r.gps,
        camera_rate_hz=r.camera,
        truth_rate_hz=r.truth,
        camera_enabled=s.camera,
        camera_in_thread=s.camera_render == "thread",
        camera_in_child_process=s.camera_render == "process",
        video_latency_s=s.video_latency_ms / 1000.0,
        ground=s.ground,
        ground_map_period_s=GROUND_MAP_PERIOD_S,
    )


class _Fanout:
    """Publishes on several buses: the truth link and the TEST ONLY truth feed."""

    def __init__(self, buses: Sequence[Bus]) -> None:
        self._buses = list(buses)

    def publish(self, topic: str, payload: bytes) -> None:
        for bus in self._buses:
            bus.publish(topic, payload)

    def subscribe(self, topic: str, callback: Callback) -> None:
        raise NotImplementedError("the truth fan-out only publishes")


class SimTruthLog:
    """Logs what happened to the simulated vehicle: motors armed or stopped, lift-off, touchdown."""

    def __init__(self, node: SimNode, process: RealtimeProcess) -> None:
        self.node = node
        self.truth_feed = process.config.onboard.test_truth_estimator
        self.log = process.log
        self._codec = MavlinkCodec(1, 1)
        self.armed = False
        self._on_ground = node.state.on_ground
        self._touchdowns = len(node.vehicle.touchdowns)
        process.buses["wiring"].subscribe(process.topics.actuators, self._on_actuators)

    def _on_actuators(self, payload: bytes) -> None:
        message = self._codec.decode(payload)
        if not isinstance(message, mavlink.MAVLink_ofnav_actuator_wrench_message):
            return
        try:
            armed = ActuatorWrenchMessage.from_message(message).armed
        except ValueError:
            return  # the node counts it
        if armed != self.armed:
            self.armed = armed
            self.log.event("motors", armed=armed, height_m=self.height_m)

    @property
    def height_m(self) -> float:
        return float(-self.node.state.position_W[2])

    def after_task(self, name: str, now_us: int) -> None:
        if name != "physics":
            return
        on_ground = self.node.state.on_ground
        touchdowns = self.node.vehicle.touchdowns
        if len(touchdowns) > self._touchdowns:
            for touchdown in touchdowns[self._touchdowns :]:
                self.log.event(
                    "touchdown", t_us=touchdown.time_us, vertical_speed_mps=touchdown.vertical_speed_mps
                )
            self._touchdowns = len(touchdowns)
        if on_ground != self._on_ground:
            self._on_ground = on_ground
            if not on_ground:
                self.log.event("liftoff", t_us=now_us)

    def status(self) -> dict[str, object]:
        st = self.node.state
        return {
            "truth": {
                "height_m": round(self.height_m, 3),
                "velocity_ned_mps": [round(float(v), 3) for v in st.velocity_W],
                "on_ground": bool(st.on_ground),
                "motors_armed": self.armed,
                "touchdowns": len(self.node.vehicle.touchdowns),
            },
            "frames_rendered": self.node.frames_rendered,
            "wiring": self.node.codec.stats.as_dict(),
            "truth_feed": "offered to the onboard (TEST ONLY)" if self.truth_feed else None,
        }


class SimFaults:
    """The simulator's fault link (``ofnav fault``, the panel): sensor and camera faults injected on
    the runner's thread, each logged (``fault``, with the fault's JSON form)."""

    def __init__(self, node: SimNode, process: RealtimeProcess) -> None:
        self.node = node
        self.log = process.log
        self.service = FaultService(
            FaultTarget.SIM,
            kinds_of(FaultTarget.SIM),
            self.inject,
            self.active,
            lambda: len(node.faults.history),
            process.clock.now_us,
        )

    def inject(self, fault: Fault, now_us: int) -> None:
        self.node.inject_fault(fault, now_us)
        self.log.event("fault", t_us=now_us, **fault.to_json())

    def active(self, now_us: int) -> list[ActiveFaultStatus]:
        return [
            active_status(entry.fault, entry.start_us, entry.end_us, now_us)
            for entry in self.node.faults.all_active(now_us)
        ]

    def status(self) -> dict[str, object]:
        now = self.node.clock.now_us()
        return {"faults": [a.fault.kind.value for a in self.active(now)]}


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_process_args("sim", argv, "The simulator (vehicle, sensors, camera, world) in real time.")
    config = load_or_fail("sim", args.config)
    process = RealtimeProcess("sim", config)
    ask_for_fifo_scheduling(config.sim.fifo_priority, process.log)  # before the first session's threads
    off_physics = config.sim.camera_render != "physics"
    if off_physics:
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    links = config.links
    sender: PublisherThread | None = None
    try:
        wiring = process.open_link("wiring", listen=[links.wiring.listen])
        video: Bus
        if off_physics:
            # Its own inbox (the sim receives nothing on the video link): the sender thread's frames
            # must not be stamped with the origin of what the runner's thread is handling.
            session = process.open_session("video", listen=[links.video.listen])
            probes = config.realtime.latency_probes
            video_bus = process.buses["video"] = ZenohBus(
                session, Inbox(), process.topics, "video", probes=probes
            )
            video = sender = PublisherThread(video_bus, "video-publisher")
        else:
            video = process.open_link("video", listen=[links.video.listen])
        truth: Bus = process.open_link("truth", listen=[links.truth.listen])
        process.open_session("sim_control", listen=[links.sim_control.listen])
        if config.onboard.test_truth_estimator:
            feed = process.open_link("truth_feed", listen=[links.truth_feed.listen])
            truth = _Fanout([truth, feed])
    except ProcessError as error:
        process.close()
        fail("sim", str(error), process.log)
    node = SimNode(
        sim_config_from(config),
        {Link.WIRING: wiring, Link.VIDEO: video, Link.TRUTH: truth},
        process.clock,
        process.topics,
    )
    truth_log = SimTruthLog(node, process)
    process.add_status(truth_log.status)
    faults = SimFaults(node, process)
    process.serve(
        "sim_control",
        sim_faults_key(process.topics),
        parse_fault_request,
        faults.service.handle,
        token=control_token(config, "sim_control"),
    )
    process.add_status(faults.status)
    if sender is not None:
        process.add_status(lambda: {"video_sender": sender.counts()})
    if node.render_worker is not None:
        node.render_worker.wait_ready()  # a child still starting would stall the first frame's release
    try:
        return process.run(
            node,
            catch_up=["physics"],
            hooks=RunnerHooks(after_task=truth_log.after_task),
            duration_s=args.duration,
            ready={
                "camera": config.sim.camera,
                "sim_control": links.sim_control.listen,
                "camera_render": config.sim.camera_render if config.sim.camera else None,
                "truth_feed": "offered to the onboard (TEST ONLY)"
                if config.onboard.test_truth_estimator
                else None,
            },
        )
    finally:
        node.close()
        if sender is not None:
            sender.close()


if __name__ == "__main__":
    sys.exit(main())
