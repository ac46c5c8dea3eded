"""The hand-off between the ground node's thread and the panel's.

The ground node runs on the real-time runner's thread (:mod:`protocol.runtime.realtime`); the panel runs on
its own thread at its own rate, and never touches node code. Two ways cross between them:

- **out, copies**: on the runner's thread, :meth:`PanelFeed.capture` (a periodic task, 10 Hz) copies
  what the panel shows into an immutable :class:`Snapshot`, and a listener of the flow stage copies
  each flow field with its frame into a :class:`CameraView` (a replay, whose ground node computes no
  flow, hands it the recorded ones: :meth:`PanelFeed.show_recorded_field`). They go into bounded
  deques, which the panel drains (a deque's append and popleft are atomic: no lock, and a stalled
  panel costs the node nothing, the oldest copies fall off).
- **in, requests**: :meth:`PanelFeed.post` puts an operator command on the runner's inbox,
  to be carried out on the runner's thread between its tasks, and returns a Future with the reply.

The cost on the runner's thread: one snapshot of a few hundred numbers per 100 ms, and one 77 KB copy
of a frame per flow field.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

import numpy as np

from ground.flow import FlowField
from ground.node import GroundNode
from protocol.geometry.geodesy import GeodeticOrigin, ned_from_geodetic
from protocol.ground_map import GroundMap
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.messages import FlowFieldMessage, FlowPredictionMessage, VisionStateMessage
from protocol.runtime.ground_status import TrajectoryStatus
from protocol.runtime.operator_requests import CommandReply, OperatorCommand
from protocol.video import VideoFrame

#: Snapshots kept for a panel that fell behind (6 s at 10 Hz).
SNAPSHOTS_KEPT = 64
#: Below this many satellites, or without a 3D fix, a GPS fix is not shown.
_GPS_3D_FIX = 3
#: The GPS home follows the fixes on the ground with this weight per fix (a ~10 s average at 4 Hz).
_GPS_HOME_WEIGHT = 1.0 / 40.0

Enqueue = Callable[[Callable[[], None]], None]


def _vector3(values: np.ndarray | tuple[float, float, float]) -> tuple[float, float, float]:
    """A (3,) vector as three floats."""
    x, y, z = (float(v) for v in values)
    return x, y, z


def _quaternion(q_wxyz: np.ndarray) -> tuple[float, float, float, float]:
    """A (4,) quaternion (w, x, y, z) as four floats."""
    w, x, y, z = (float(v) for v in q_wxyz)
    return w, x, y, z


def _finite_or_none(values: tuple[float, float, float]) -> tuple[float, float, float] | None:
    """The vector, or None when none of it is finite (a field the vehicle sends as NaN)."""
    out = _vector3(values)
    return out if any(math.isfinite(v) for v in out) else None


@dataclass(frozen=True)
class CommandView:
    """One operator command and its fate (:class:`ground.operator.command_log.CommandRecord`, copied)."""

    number: int
    label: str
    text: str
    refused: bool
    waiting: bool
    sent_us: int


@dataclass(frozen=True)
class Snapshot:
    """What the ground knows at ``time_us`` (its clock), for the panel. Positions are world NED from
    the take-off point [m]; None where the ground has nothing (or only NaN).

    Attributes:
        armed_since_us: when the vehicle was last seen arming (flight time is counted from it).
        heartbeat_age_s, downlink_age_s: since the vehicle's last HEARTBEAT, and last message [s].
        attitude_rpy_rad: roll, pitch, yaw (ZYX) of the vehicle's ATTITUDE.
        position_ned_m, velocity_ned_mps: the vehicle's LOCAL_POSITION_NED.
        target_ned_m: the position target it flies (POSITION_TARGET_LOCAL_NED), when it has one.
        baro_height_m: the vehicle's barometer height (ALTITUDE.altitude_relative).
        vision: the vision estimator's latest OFNAV_VISION_STATE, when it sends one.
        prediction_age_s: since the last OFNAV_FLOW_PREDICTION.
        truth_*: the simulator's truth (display and evaluation only).
        gps_ned_m, gps_velocity_ne_mps: the simulated GPS relative to its home (the average of its
            fixes on the ground before arming); gps_time_us: the fix's own time.
        radio: the radio codec's counts; signed: whether the radio is signed.
        downlink_loss_pct: the downlink's recent packet loss (MAVLink sequence numbers).
        texts: the vehicle's latest STATUSTEXTs: (arrival time [us], severity, text).
        commands: the latest operator commands, newest last.
        trajectory: the trajectory being flown, if any.
        manual_sticks: the sticks streamed as MANUAL_CONTROL, when they are.
        flow_rate_hz, flow_max_gap_ms: the ground's optic flow over the last 10 s.
        frames_received: video frames received.
        ground_map: the simulator's ground (display only).
        camera_notice: what the ground finds wrong with the camera's frames now ("" when fine).
    """

    time_us: int
    armed_since_us: int | None
    mode: str | None
    armed: bool
    landed_state: int
    system_status: int
    heartbeat_age_s: float | None
    downlink_age_s: float | None
    attitude_rpy_rad: tuple[float, float, float] | None
    rates_frd_radps: tuple[float, float, float] | None
    position_ned_m: tuple[float, float, float] | None
    velocity_ned_mps: tuple[float, float, float] | None
    target_ned_m: tuple[float, float, float] | None
    baro_height_m: float | None
    vision: VisionStateMessage | None
    prediction_age_s: float | None
    truth_time_us: int | None
    truth_position_ned_m: tuple[float, float, float] | None
    truth_velocity_ned_mps: tuple[float, float, float] | None
    truth_q_wxyz: tuple[float, float, float, float] | None
    truth_on_ground: bool | None
    gps_time_us: int | None
    gps_ned_m: tuple[float, float, float] | None
    gps_velocity_ne_mps: tuple[float, float] | None
    gps_satellites: int
    radio: dict[str, Any]
    signed: bool
    downlink_loss_pct: float | None
    texts: tuple[tuple[int, int, str], ...]
    commands: tuple[CommandView, ...]
    trajectory: TrajectoryStatus | None
    manual_sticks: tuple[float, float, float, float] | None
    flow_rate_hz: float | None
    flow_max_gap_ms: float | None
    frames_received: int
    ground_map: GroundMap | None
    camera_notice: str = ""

    @property
    def ground_speed_from_gps(self) -> float | None:
        v = self.gps_velocity_ne_mps
        return None if v is None else float(np.hypot(*v))


@dataclass(frozen=True, eq=False)
class CameraView:
    """One flow field with the frame it was measured on (copies), for the camera view.

    Attributes:
        time_us: the newer frame's time (the camera's clock) [us].
        seq: the field's number (counts the views).
        pixels: (240, 320) uint8, the newer frame.
        positions_px: (9, 2) the points, centred image coordinates [px].
        flow_pxps: (9, 2) the measured (filtered) flow [px/s], NaN where not valid.
        valid, quality, flags: (9,) each, as in OFNAV_FLOW_FIELD.
        dt_s: the pair's interval [s].
        prediction: the vehicle's latest OFNAV_FLOW_PREDICTION, when one came.
        prediction_mode: how the ground predicted its search (OFNAV_PREDICTION_MODE name).
    """

    time_us: int
    seq: int
    pixels: np.ndarray
    positions_px: np.ndarray | None
    flow_pxps: np.ndarray | None
    valid: np.ndarray | None
    quality: np.ndarray | None
    flags: np.ndarray | None
    dt_s: float
    prediction: FlowPredictionMessage | None
    prediction_mode: str


class GpsHome:
    """Where the GPS's NED origin is: the average of its fixes while the vehicle is disarmed on the
    ground (the take-off point), frozen while it is armed, as a GCS without a home message does."""

    def __init__(self) -> None:
        self.origin: GeodeticOrigin | None = None
        self._mean: np.ndarray | None = None

    def update(self, lat_deg: float, lon_deg: float, alt_m: float, armed: bool) -> None:
        if armed:
            return
        fix = np.array([lat_deg, lon_deg, alt_m])
        self._mean = fix if self._mean is None else self._mean + _GPS_HOME_WEIGHT * (fix - self._mean)
        self.origin = GeodeticOrigin(float(self._mean[0]), float(self._mean[1]), float(self._mean[2]))


class PanelFeed:
    """The runner-side half of the panel (see the module docstring).

    Args:
        node: the ground node (read on the runner's thread only): the vehicle as it reports itself,
            its operator core, the flow's rate.
        enqueue: runs a function on the runner's thread (the process's inbox).
        snapshots_kept: snapshots kept for a panel that fell behind (a replay that seeks keeps the
            plots' window of them).
        radio_signed: whether the radio is signed, where the node's codec cannot say (a replay, which
            decodes the recorded radio without its key); None: the codec's own.
    """

    def __init__(
        self,
        node: GroundNode,
        enqueue: Enqueue,
        snapshots_kept: int = SNAPSHOTS_KEPT,
        radio_signed: bool | None = None,
    ) -> None:
        self.node = node
        self._enqueue = enqueue
        self._radio_signed = radio_signed
        self.snapshots: deque[Snapshot] = deque(maxlen=snapshots_kept)
        self.camera_views: deque[CameraView] = deque(maxlen=2)
        self.gps_home = GpsHome()
        self._gps_seen_us: int | None = None
        self._gps_ned: tuple[float, float, float] | None = None
        self._armed = False
        self._armed_since_us: int | None = None
        self._views = 0
        self._last_view_us: int | None = None
        if self.node.flow is not None:
            self.node.flow.field_listeners.append(self._on_flow_field)

    # --- in: requests, from any thread --------------------------------------------------------------

    def post(self, command: OperatorCommand) -> Future[CommandReply]:
        """Carry out an operator command on the runner's thread; the Future gets its reply (or the
        RequestError saying why it was refused)."""
        future: Future[CommandReply] = Future()

        def run() -> None:
            if not future.set_running_or_notify_cancel():
                return
            try:
                future.set_result(self.node.operator.dispatch(command, self.node.clock.now_us()))
            except Exception as error:  # the operator's refusal, or a bug: the panel shows it
                future.set_exception(error)

        self._enqueue(run)
        return future

    # --- out: copies, on the runner's thread ------------------------------------------------------

    def _on_flow_field(self, flow_field: FlowField) -> None:
        frame = self.node.latest_frame
        if frame is None:
            return
        self._push_view(frame.pixels, frame.time_us, flow_field)

    def show_recorded_field(self, frame: VideoFrame, message: FlowFieldMessage) -> None:
        """A recorded flow field, with the frame it was measured on, as the flow stage's would be shown
        (a replay: its ground node computes no flow)."""
        self._push_view(frame.pixels, frame.time_us, message)

    def _push_view(
        self, pixels: np.ndarray, time_us: int, flow_field: FlowField | FlowFieldMessage | None
    ) -> None:
        prediction = self.node.vehicle.flow_prediction
        self._views += 1
        f = flow_field
        dt_s = 0.0 if f is None else f.dt_s if isinstance(f, FlowField) else f.interval_s
        self.camera_views.append(
            CameraView(
                time_us=time_us,
                seq=self._views,
                pixels=np.array(pixels, dtype=np.uint8, copy=True),
                positions_px=None if f is None else np.array(f.positions_px, dtype=float),
                flow_pxps=None if f is None else np.array(f.flow_pxps, dtype=float),
                valid=None if f is None else np.array(f.valid, dtype=bool),
                quality=None if f is None else np.array(f.quality, dtype=np.uint8),
                flags=None if f is None else np.array(f.flags, dtype=np.uint8),
                dt_s=dt_s,
                prediction=prediction,
                prediction_mode="none" if f is None else f.prediction_mode.name,
            )
        )
        self._last_view_us = self.node.clock.now_us()

    def capture(self, now_us: int) -> None:
        """The periodic task: one snapshot of what the panel shows."""
        node, view = self.node, self.node.vehicle
        if view.armed and not self._armed:
            self._armed_since_us = now_us
        self._armed = view.armed
        frame = node.latest_frame
        if frame is not None and (self._last_view_us is None or now_us - self._last_view_us > 500_000):
            # No flow for half a second (the flow is off, or failing): show the frames alone.
            self._push_view(frame.pixels, frame.time_us, None)
        self.snapshots.append(self._snapshot(now_us))

    def _gps(self) -> None:
        gps = self.node.gps
        if gps is None or gps.time_usec == self._gps_seen_us:
            return
        self._gps_seen_us = gps.time_usec
        if gps.fix_type < _GPS_3D_FIX:
            self._gps_ned = None
            return
        lat, lon, alt = gps.lat / 1e7, gps.lon / 1e7, gps.alt / 1000.0
        self.gps_home.update(lat, lon, alt, self.node.vehicle.armed)
        assert self.gps_home.origin is not None
        ned = ned_from_geodetic(self.gps_home.origin, lat, lon, alt)
        self._gps_ned = (float(ned[0]), float(ned[1]), float(ned[2]))

    def _snapshot(self, now_us: int) -> Snapshot:
        node, view, operator = self.node, self.node.vehicle, self.node.operator
        self._gps()
        a, p, t, alt = view.attitude, view.local_position, view.position_target, view.altitude
        truth, gps = node.truth, node.gps
        gps_velocity = None
        if gps is not None and self._gps_ned is not None:
            speed, course = gps.vel / 100.0, math.radians(gps.cog / 100.0)
            gps_velocity = (speed * math.cos(course), speed * math.sin(course))
        flow = node.flow_rate.status(now_us)
        commands = tuple(
            CommandView(
                r.number,
                r.label,
                r.describe(),
                r.refused,
                r.answered_us is None and r.command is not None,
                r.sent_us,
            )
            for r in operator.command_log.records
        )
        return Snapshot(
            time_us=now_us,
            armed_since_us=self._armed_since_us,
            mode=view.mode.name if view.mode is not None else None,
            armed=view.armed,
            landed_state=view.landed_state,
            system_status=view.system_status,
            heartbeat_age_s=None if view.heartbeat_us is None else (now_us - view.heartbeat_us) / 1e6,
            downlink_age_s=None if view.downlink_us is None else (now_us - view.downlink_us) / 1e6,
            attitude_rpy_rad=None if a is None else (float(a.roll), float(a.pitch), float(a.yaw)),
            rates_frd_radps=None
            if a is None
            else (float(a.rollspeed), float(a.pitchspeed), float(a.yawspeed)),
            position_ned_m=None if p is None else _finite_or_none((p.x, p.y, p.z)),
            velocity_ned_mps=None if p is None else _finite_or_none((p.vx, p.vy, p.vz)),
            target_ned_m=None if t is None else _finite_or_none((t.x, t.y, t.z)),
            baro_height_m=None
            if alt is None or not math.isfinite(alt.altitude_relative)
            else float(alt.altitude_relative),
            vision=view.vision_state,
            prediction_age_s=None
            if view.flow_prediction_us is None
            else (now_us - view.flow_prediction_us) / 1e6,
            truth_time_us=None if truth is None else truth.time_us,
            truth_position_ned_m=None if truth is None else _vector3(truth.position_ned_m),
            truth_velocity_ned_mps=None if truth is None else _vector3(truth.velocity_ned_mps),
            truth_q_wxyz=None if truth is None else _quaternion(truth.q_wxyz),
            truth_on_ground=None if truth is None else bool(truth.on_ground),
            gps_time_us=None if gps is None else int(gps.time_usec),
            gps_ned_m=self._gps_ned,
            gps_velocity_ne_mps=gps_velocity,
            gps_satellites=0 if gps is None else int(gps.satellites_visible),
            radio=node.radio.stats.as_dict(),
            signed=node.radio.signed if self._radio_signed is None else self._radio_signed,
            downlink_loss_pct=view.downlink_loss.recent_loss_pct(),
            texts=tuple(view.status_texts)[-8:],
            commands=commands,
            trajectory=operator.trajectory_status(now_us),
            manual_sticks=None if operator.manual_sticks is None else operator.manual_sticks.as_tuple(),
            flow_rate_hz=flow.rate_hz,
            flow_max_gap_ms=flow.max_gap_ms,
            frames_received=node.frames_received,
            ground_map=node.ground_map,
            camera_notice=node.camera_notice(now_us),
        )


def mavlink_severity_name(severity: int) -> str:
    """``WARNING`` for MAV_SEVERITY_WARNING, and so on."""
    entry = mavlink.enums["MAV_SEVERITY"].get(severity)
    return entry.name.removeprefix("MAV_SEVERITY_") if entry is not None else str(severity)
