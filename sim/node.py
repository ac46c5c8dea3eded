"""The simulator node: the world the flight software and the ground station live in.

It integrates the quadrotor at the physics rate with the rotor speeds the motor mixer makes from the
flight software's thrust and torques, and publishes what real hardware would: IMU and barometer on the
vehicle wiring, camera frames on the video downlink, and, for evaluation and display only, the truth
and a simulated GPS on the truth feed.
"""

from __future__ import annotations

import functools
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from protocol.camera import CameraModel
from protocol.conventions import period_us
from protocol.faults import REDUNDANT_SENSORS, Fault, FaultKind
from protocol.geometry.rotations import quat_wxyz_from_rows
from protocol.ground_map import MAX_SIDE_TEXELS, GroundMap, encode_ground_map
from protocol.mavlink import ofnav as mavlink
from protocol.mavlink.codec import MavlinkCodec
from protocol.mavlink.messages import ActuatorWrenchMessage, SimTruthMessage
from protocol.runtime.bus import Bus, InMemoryBus
from protocol.runtime.clock import Clock
from protocol.runtime.node import PeriodicTask
from protocol.topics import Link, Topics
from protocol.video import HEADER_BYTES, DeferredFramePayload, VideoFrame, encode_frame
from sim.camera import CameraRenderer, RenderParams, frame_noise_rng
from sim.faults import SensorFaults
from sim.render_worker import RenderThread, RenderWorker
from sim.sensor_faults import ImuFaultShaper, baro_height_error_m
from sim.sensors import Barometer, BaroParams, Gps, GpsParams, Imu, ImuParams
from sim.state import ATTITUDE, POSITION, RATES, ROTOR_SPEEDS, VELOCITY, WIND, VehicleState
from sim.vehicle import MotorMixer, Quadrotor, QuadrotorParams, resting_state
from sim.wind import WindModel, WindParams
from sim.world import GroundTexture, make_ground

SIM_SYSTEM_ID = 1
SIM_COMPONENT_ID = 200  # a peripheral id: the sensors and motor controllers, not the autopilot

_HIGHRES_IMU_ACCEL_GYRO_MAG = 0x1FF
_ROTORS_STOPPED = (0.0, 0.0, 0.0, 0.0)
#: What a covered camera sees: the sensor's dark level [DN], with its read noise on top.
COVERED_DARK_DN = 6.0
#: How many bytes of a frame a corrupt fault damages (one burst, as a radio's fade makes).
_CORRUPT_BURST_BYTES = 64


@dataclass(frozen=True)
class SimConfig:
    """The simulated world.

    Attributes:
        seed: seeds every random process (sensor noise, wind, texture layout, camera noise).
        physics_rate_hz: integration rate of the rigid body (>= 500 Hz).
        imu_rate_hz, baro_rate_hz, gps_rate_hz, camera_rate_hz, truth_rate_hz: output rates (the
            paper's: IMU and barometer 50 Hz, GPS 4 Hz, camera 25 Hz).
        wind_rate_hz: how often the wind is updated (held in between): its turbulence has a
            correlation time of seconds and its gusts last seconds, so 50 Hz resolves them.
        imu_count: how many IMUs the vehicle carries (1 or 2), each with its own biases and noise,
            published as HIGHRES_IMU with its index as ``id`` (redundancy, as real autopilots carry).
        actuator_timeout_s: the motor controllers stop the rotors when the flight software has sent
            nothing for this long (as real ESCs do when their input stops).
        camera_enabled: render the camera (off for the fastest runs of the control loop alone).
        camera_in_child_process: render in a child process (:mod:`sim.render_worker`), so a second
            core draws the frames while the loop goes on; the frames are the same either way.
        camera_in_thread: render on a thread of this process (:class:`sim.render_worker.RenderThread`):
            in real time the physics steps go on while OpenCV draws (it releases the GIL); the
            frames are the same. Not with ``camera_in_child_process``.
        video_latency_s: from the middle of the exposure to the frame leaving the video receiver:
            the analogue camera, its transmitter and the ground's frame grabber [s] (rounded up to the
            physics period). The network's own latency comes on top.
        ground: the ground texture (see :func:`sim.world.make_ground`).
        ground_map_period_s: publish a downsampled map of the ground on the truth link this often,
            for the GCS's 3D scene (display only, :mod:`protocol.ground_map`); 0: never (lockstep
            runs, whose recorders log every truth-link payload).
        ground_map_max_side_px: the map's longer side at most [texels] (512 of the 20 m field: 4 cm
            per texel, a 256 KB message).
    """

    seed: int = 0
    physics_rate_hz: float = 500.0
    imu_rate_hz: float = 50.0
    baro_rate_hz: float = 50.0
    gps_rate_hz: float = 4.0
    camera_rate_hz: float = 25.0
    truth_rate_hz: float = 50.0
    wind_rate_hz: float = 50.0
    imu_count: int = REDUNDANT_SENSORS["imu"]
    actuator_timeout_s: float = 0.5
    camera_enabled: bool = True
    camera_in_child_process: bool = False
    camera_in_thread: bool = False
    video_latency_s: float = 0.040
    ground: str = "grass"
    ground_map_period_s: float = 0.0
    ground_map_max_side_px: int = 512
    vehicle: QuadrotorParams = field(default_factory=QuadrotorParams)
    wind: WindParams = field(default_factory=WindParams.calm)
    imu: ImuParams = field(default_factory=ImuParams)
    baro: BaroParams = field(default_factory=BaroParams)
    gps: GpsParams = field(default_factory=GpsParams)
    camera: CameraModel = field(default_factory=CameraModel)
    render: RenderParams = field(default_factory=RenderParams)

    def __post_init__(self) -> None:
        if self.physics_rate_hz < 500.0:
            raise ValueError(f"physics_rate_hz must be >= 500 Hz, got {self.physics_rate_hz}")
        if self.camera_in_child_process and self.camera_in_thread:
            raise ValueError("camera_in_child_process and camera_in_thread: the camera renders in one place")
        if not 1 <= self.imu_count <= REDUNDANT_SENSORS["imu"]:
            raise ValueError(f"imu_count must be 1..{REDUNDANT_SENSORS['imu']}, got {self.imu_count}")
        if self.video_latency_s < 0:
            raise ValueError(f"video_latency_s must be >= 0, got {self.video_latency_s}")
        if not self.ground_map_period_s >= 0:
            raise ValueError(f"ground_map_period_s must be >= 0, got {self.ground_map_period_s}")
        if not 1 <= self.ground_map_max_side_px <= MAX_SIDE_TEXELS:
            raise ValueError(
                f"ground_map_max_side_px must be in [1, {MAX_SIDE_TEXELS}], got {self.ground_map_max_side_px}"
            )


class SimNode:
    """The simulated vehicle hardware and world.

    Args:
        config: the world.
        buses: WIRING (sensors out, actuators in), VIDEO (frames out), TRUTH (truth and GPS out).
        clock: simulated time.
        topics: the vehicle's topics.
        initial_state: where the vehicle starts (default: resting on the ground at the origin).
    """

    name = "sim"

    def __init__(
        self,
        config: SimConfig,
        buses: Mapping[Link, Bus],
        clock: Clock,
        topics: Topics,
        initial_state: VehicleState | None = None,
    ) -> None:
        self.config = config
        self.clock = clock
        self.topics = topics
        self._wiring = buses[Link.WIRING]
        self._video = buses.get(Link.VIDEO)
        self._truth = buses.get(Link.TRUTH)
        # The seventh child onwards for the IMUs after the first: a SeedSequence's children do not
        # depend on how many are spawned, so the first six (and every flight of one IMU) stay as before.
        seeds = np.random.SeedSequence(config.seed).spawn(6 + config.imu_count - 1)
        wind_rng, imu_rng, baro_rng, gps_rng = (np.random.default_rng(s) for s in seeds[:4])
        ground_seed, camera_seed = seeds[4], seeds[5]
        self.vehicle = Quadrotor(config.vehicle, initial_state or resting_state(config.vehicle))
        self.mixer = MotorMixer(config.vehicle)
        self.wind = WindModel(config.wind, wind_rng)
        #: The IMUs, the primary first; ``imu`` is the primary.
        backups = (Imu(config.imu, np.random.default_rng(seed)) for seed in seeds[6:])
        self.imus = (Imu(config.imu, imu_rng), *backups)
        self.imu = self.imus[0]
        self._imu_shapers = tuple(ImuFaultShaper(index) for index in range(len(self.imus)))
        self.baro = Barometer(config.baro, baro_rng)
        self.gps = Gps(config.gps, gps_rng)
        self._camera_seed = camera_seed
        self.renderer: CameraRenderer | None = None
        self.render_worker: RenderWorker | RenderThread | None = None
        # Frames exposed and not yet out of the camera's pipeline, then those held on the video link
        # (a delay fault): (when they leave it, the frame).
        self._frames_in_flight: deque[_FrameInFlight] = deque()
        self._frames_on_link: deque[tuple[int, VideoFrame]] = deque()
        # The image a frozen camera repeats (None: not frozen), and a frame held back to be sent after
        # the next one (reorder).
        self._frozen_image: Callable[[], np.ndarray] | None = None
        self._held_frame: VideoFrame | None = None
        # An in-memory bus hands its subscribers the very payload published, all in this process (the
        # lockstep runner): frames go out deferred, rendered only if a receiver reads their pixels.
        self._defer_frames = isinstance(self._video, InMemoryBus)
        self._video_latency_us = round(config.video_latency_s * 1e6)
        if config.camera_enabled and (config.camera_in_child_process or config.camera_in_thread):
            worker = RenderThread if config.camera_in_thread else RenderWorker
            self.render_worker = worker(config.camera, config.ground, ground_seed, config.render, camera_seed)
        elif config.camera_enabled:
            ground = make_ground(config.ground, np.random.default_rng(ground_seed))
            self.renderer = CameraRenderer(config.camera, ground, config.render)
        self._ground_map_payload: bytes | None = None
        if config.ground_map_period_s > 0 and self._truth is not None:
            texture = self.renderer.ground if self.renderer is not None else None
            if texture is None:
                texture = make_ground(config.ground, np.random.default_rng(ground_seed))
            self._ground_map_payload = encode_ground_map(
                ground_map_of(texture, config.ground_map_max_side_px)
            )
        self.codec = MavlinkCodec(SIM_SYSTEM_ID, SIM_COMPONENT_ID)
        self._physics_dt_us = period_us(config.physics_rate_hz)
        self._wind_period_us = period_us(config.wind_rate_hz)
        # The physics step takes its inputs as floats (see sim.vehicle.Quadrotor.step).
        self._wind_W = tuple(self.wind.wind_W.tolist())
        self._last_wind_us = self._next_wind_us = clock.now_us()
        self._rotor_cmd: tuple[float, ...] = _ROTORS_STOPPED
        self._actuator_timeout_us = config.actuator_timeout_s * 1e6
        self._camera_offset_B_m = tuple(config.camera.t_B_m.tolist())
        self._last_actuator_us: int | None = None
        #: OFNAV_ACTUATOR_WRENCH messages that decoded but failed the message's checks (dropped).
        self.actuators_invalid = 0
        self.last_invalid = ""
        #: Frames the camera exposed (each gets the next sequence number).
        self.frames_rendered = 0
        #: Images actually made (rendered, or the covered camera's): with deferred frames, only those
        #: a receiver read.
        self.images_made = 0
        #: The lens is covered (a fault): the frames are the sensor's dark level and read noise.
        #: The injected sensor and camera faults (:mod:`sim.faults`), the lens cap among them.
        self.faults = SensorFaults()
        self._wiring.subscribe(topics.actuators, self._on_actuators)

    def inject_fault(self, fault: Fault, now_us: int) -> None:
        """Break a sensor or the camera at ``now_us`` (a :class:`protocol.faults.Fault` for the sim)."""
        self.faults.inject(fault, now_us)

    @property
    def state(self) -> VehicleState:
        return self.vehicle.state

    def periodic_tasks(self) -> list[PeriodicTask]:
        c = self.config
        tasks = [
            PeriodicTask("imu", period_us(c.imu_rate_hz), self._publish_imu),
            PeriodicTask("baro", period_us(c.baro_rate_hz), self._publish_baro),
            PeriodicTask("gps", period_us(c.gps_rate_hz), self._publish_gps),
            PeriodicTask("truth", period_us(c.truth_rate_hz), self._publish_truth),
        ]
        if self.config.camera_enabled:
            tasks.append(PeriodicTask("camera", period_us(c.camera_rate_hz), self._publish_frame))
        if self._ground_map_payload is not None:
            tasks.append(
                PeriodicTask("ground_map", round(c.ground_map_period_s * 1e6), self._publish_ground_map)
            )
        # Last, so that the outputs at time t describe the state at t before it is advanced.
        tasks.append(PeriodicTask("physics", self._physics_dt_us, self._step_physics))
        return tasks

    def _on_actuators(self, payload: bytes) -> None:
        message = self.codec.decode(payload)
        if not isinstance(message, mavlink.MAVLink_ofnav_actuator_wrench_message):
            return
        try:
            wrench = ActuatorWrenchMessage.from_message(message)
        except ValueError as error:
            self.actuators_invalid += 1
            self.last_invalid = str(error)
            return
        self._rotor_cmd = self.mixer.speeds_from_wrench_floats(
            wrench.thrust_n, wrench.torque_frd_nm, wrench.armed
        )
        self._last_actuator_us = self.clock.now_us()

    def _step_physics(self, now_us: int) -> None:
        self._release_frames(now_us)
        if self._last_actuator_us is None or now_us - self._last_actuator_us > self._actuator_timeout_us:
            self._rotor_cmd = _ROTORS_STOPPED
        if now_us >= self._next_wind_us:
            self._wind_W = self.wind.step_floats((now_us - self._last_wind_us) / 1e6)
            self._last_wind_us = now_us
            self._next_wind_us = now_us + self._wind_period_us
        self.vehicle.step(self._physics_dt_us, self._rotor_cmd, self._wind_W)

    def _publish(self, bus: Bus | None, topic: str, message: mavlink.MAVLink_message) -> None:
        if bus is not None:
            bus.publish(topic, self.codec.encode(message))

    def _publish_imu(self, now_us: int) -> None:
        for index, (imu, shaper) in enumerate(zip(self.imus, self._imu_shapers, strict=True)):
            s = shaper.shape(imu.sample(self.state, now_us), self.faults)
            if s is None:  # a dropout: the sensor sends nothing
                continue
            # Python floats: numpy scalars are slower to pack and to check.
            a, g, m = s.accel_B_mps2.tolist(), s.gyro_B_radps.tolist(), s.mag_B_gauss.tolist()
            self._publish(
                self._wiring,
                self.topics.sensors,
                mavlink.MAVLink_highres_imu_message(
                    now_us,
                    a[0],
                    a[1],
                    a[2],
                    g[0],
                    g[1],
                    g[2],
                    m[0],
                    m[1],
                    m[2],
                    0.0,
                    0.0,
                    float("nan"),
                    float("nan"),
                    _HIGHRES_IMU_ACCEL_GYRO_MAG,
                    index,
                ),
            )

    def _publish_baro(self, now_us: int) -> None:
        s = self.baro.sample(self.state, now_us, baro_height_error_m(self.faults, now_us))
        self._publish(
            self._wiring,
            self.topics.sensors,
            mavlink.MAVLink_scaled_pressure_message(
                (now_us // 1000) & 0xFFFFFFFF, s.pressure_hpa, 0.0, round(s.temperature_c * 100), 0
            ),
        )

    def _publish_gps(self, now_us: int) -> None:
        s = self.gps.sample(self.state, now_us)
        v = s.velocity_ned_mps
        speed_cmps = round(min(np.hypot(v[0], v[1]) * 100.0, 65534))
        course_cdeg = round(np.degrees(np.arctan2(v[1], v[0])) % 360.0 * 100) % 36000
        self._publish(
            self._truth,
            self.topics.truth,
            mavlink.MAVLink_gps_raw_int_message(
                now_us,
                s.fix_type,
                round(s.lat_deg * 1e7),
                round(s.lon_deg * 1e7),
                round(s.alt_msl_m * 1000),
                65535,
                65535,
                speed_cmps,
                course_cdeg,
                s.satellites,
                round(s.alt_msl_m * 1000),
                int(s.eph_m * 1000),
                int(s.epv_m * 1000),
                100,
                0,
                0,
            ),
        )

    def _publish_truth(self, now_us: int) -> None:
        # From the state's floats: arrays read from the state would have to be read back by the next
        # physics step (sim.state.VehicleState.floats).
        st = self.state
        x = st.floats()
        _, _, down_m = x[POSITION]
        _, _, _, _, _, _, r20, r21, r22 = x[ATTITUDE]
        t_x, t_y, t_z = self._camera_offset_B_m
        truth = SimTruthMessage(
            time_us=now_us,
            position_ned_m=np.array(x[POSITION]),
            velocity_ned_mps=np.array(x[VELOCITY]),
            q_wxyz=np.array(quat_wxyz_from_rows(x[ATTITUDE])),
            rates_frd_radps=np.array(x[RATES]),
            wind_ned_mps=np.array(x[WIND]),
            rotor_speed_radps=np.array(x[ROTOR_SPEEDS]),
            camera_height_m=-(down_m + (r20 * t_x + r21 * t_y + r22 * t_z)),
            on_ground=bool(st.on_ground),
        )
        self._publish(self._truth, self.topics.truth, truth.to_message())

    def _publish_ground_map(self, now_us: int) -> None:
        if self._truth is not None and self._ground_map_payload is not None:
            self._truth.publish(self.topics.ground_map, self._ground_map_payload)

    def _publish_frame(self, now_us: int) -> None:
        """Expose a frame now (the middle of the exposure; motion blur spreads poses over it); it leaves
        the video receiver ``video_latency_s`` later. The pose and motion are taken now; the image is
        made when the frame leaves (or, deferred, when a receiver reads it): its noise is drawn per
        frame (:func:`sim.camera.frame_noise_rng`), so when it is made does not change it.

        The camera's faults act here: a covered, black or white camera makes a uniform image (its
        level plus the read noise, clipped to 8 bits); a frozen one sends the image of the first frame
        of the freeze again and again, each time with the frame's own time and sequence number."""
        st = self.state
        seq = self.frames_rendered
        pose = (st.R_WB.copy(), st.position_W.copy(), st.velocity_W.copy(), st.omega_B.copy())
        faults = self.faults
        frozen = faults.active(FaultKind.CAMERA_FREEZE, now_us) is not None
        if not frozen:
            self._frozen_image = None
        level = self._uniform_level(now_us)
        image: int | Callable[[], np.ndarray]
        keep: _HeldImage | None = None
        if frozen and self._frozen_image is not None:
            image = self._frozen_image
        elif level is not None:
            image = functools.partial(self._covered_frame, seq, level)
        elif self.render_worker is not None:
            image = self.render_worker.submit(seq, *pose)
        else:
            image = functools.partial(self._rendered_frame, seq, pose)
        if frozen and self._frozen_image is None:
            # This frame's image is the one the frozen camera repeats: made once, shared by them all.
            if isinstance(image, int):
                keep = self._frozen_image = _HeldImage()
            else:
                image = self._frozen_image = functools.cache(image)
        delay = faults.active(FaultKind.CAMERA_DELAY, now_us)
        link_delay_us = 0 if delay is None else max(0, round(delay.fault.strength * 1e3))
        self._frames_in_flight.append(
            _FrameInFlight(now_us + self._video_latency_us, now_us, seq, image, keep, link_delay_us)
        )
        self.frames_rendered += 1
        self._release_frames(now_us)

    def _uniform_level(self, now_us: int) -> float | None:
        """The level [DN] of a camera that sees no scene now (covered, black, white), or None."""
        if self.faults.active(FaultKind.CAMERA_COVER, now_us) is not None:
            return COVERED_DARK_DN
        if self.faults.active(FaultKind.CAMERA_BLACK, now_us) is not None:
            return 0.0
        if self.faults.active(FaultKind.CAMERA_WHITE, now_us) is not None:
            return 255.0
        return None

    def _rendered_frame(
        self, seq: int, motion: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    ) -> np.ndarray:
        """Frame ``seq``'s image, from the pose and motion (R_WB, p_W, v_W, omega_B) of its exposure."""
        assert self.renderer is not None
        self.images_made += 1
        return self.renderer.render_moving(*motion, frame_noise_rng(self._camera_seed, seq))

    def _covered_frame(self, seq: int, level_dn: float = COVERED_DARK_DN) -> np.ndarray:
        """Frame ``seq`` of a camera that sees no scene: the uniform ``level_dn`` (a covered lens's dark
        level, a black or a saturated white image) plus the read noise, clipped to 8 bits."""
        c = self.config.camera
        shape = (c.height_px, c.width_px)
        self.images_made += 1
        noise = self.config.render.noise_sigma_dn * frame_noise_rng(self._camera_seed, seq).standard_normal(
            shape
        )
        return np.clip(np.rint(level_dn + noise), 0, 255).astype(np.uint8)

    def _release_frames(self, now_us: int) -> None:
        """The frames whose time to leave the camera's pipeline has come go on the video link (held
        there longer while a delay fault was on at their exposure), then out of it."""
        while self._frames_in_flight and self._frames_in_flight[0].release_us <= now_us:
            entry = self._frames_in_flight.popleft()
            image = entry.image
            if isinstance(image, int):
                assert self.render_worker is not None
                # Collected even with no video link to send it on: that frees the worker's slot.
                frame = VideoFrame(entry.exposure_us, entry.seq, self.render_worker.result(image))
                if entry.keep is not None:
                    entry.keep.pixels = frame.pixels
            else:
                c = self.config.camera
                frame = VideoFrame.deferred(entry.exposure_us, entry.seq, c.width_px, c.height_px, image)
            if self._video is not None:
                self._frames_on_link.append((entry.release_us + entry.link_delay_us, frame))
        while self._frames_on_link and self._frames_on_link[0][0] <= now_us:
            _, frame = self._frames_on_link.popleft()
            self._send_frame(frame, now_us)

    def _send_frame(self, frame: VideoFrame, now_us: int) -> None:
        """Publish ``frame`` on the video link as the link's faults have it: swapped with the next
        frame (reorder), sent twice (duplicate), its bytes damaged (corrupt: every other frame)."""
        assert self._video is not None
        faults = self.faults
        if faults.active(FaultKind.CAMERA_REORDER, now_us) is not None and self._held_frame is None:
            self._held_frame = frame  # goes out right after the next one
            return
        payload = self._payload(frame, now_us)
        copies = 2 if faults.active(FaultKind.CAMERA_DUPLICATE, now_us) is not None else 1
        for _ in range(copies):
            self._video.publish(self.topics.video, payload)
        held, self._held_frame = self._held_frame, None
        if held is not None:
            self._video.publish(self.topics.video, self._payload(held, now_us))

    def _payload(self, frame: VideoFrame, now_us: int) -> bytes:
        """The bytes of ``frame`` on the video link: deferred where the bus allows it, on the wire
        otherwise, and damaged (a burst of inverted bytes in the pixels, after the checksum was made)
        for the odd-numbered frames of a corrupt fault."""
        corrupt = self.faults.active(FaultKind.CAMERA_CORRUPT, now_us) is not None and frame.seq % 2 == 1
        if self._defer_frames and not frame.has_pixels and not corrupt:
            return DeferredFramePayload(frame)
        payload = encode_frame(frame)
        if not corrupt:
            return payload
        damaged = bytearray(payload)
        start = HEADER_BYTES + (frame.seq * 7919) % (len(payload) - HEADER_BYTES - _CORRUPT_BURST_BYTES)
        damaged[start : start + _CORRUPT_BURST_BYTES] = bytes(
            b ^ 0xFF for b in damaged[start : start + _CORRUPT_BURST_BYTES]
        )
        return bytes(damaged)

    def close(self) -> None:
        """Stop the camera's child process, if there is one (frames still in flight are dropped)."""
        if self.render_worker is not None:
            self.render_worker.close()
            self.render_worker = None
        self._frames_in_flight.clear()
        self._frames_on_link.clear()


@dataclass
class _HeldImage:
    """An image known only once the render worker's result is collected (the image a frozen camera
    repeats, when a worker renders): called by the frames that repeat it, all released after it."""

    pixels: np.ndarray | None = None

    def __call__(self) -> np.ndarray:
        assert self.pixels is not None, "a frozen frame is released after the frame it repeats"
        return self.pixels


@dataclass(frozen=True)
class _FrameInFlight:
    """A frame exposed, not yet out of the camera's pipeline.

    Attributes:
        release_us, exposure_us: when it leaves the pipeline, and the middle of its exposure [us].
        image: the render worker's ticket for the image, or what makes it.
        keep: where the worker's image goes once collected (the first frame of a freeze), or None.
        link_delay_us: how much longer the video link holds it (a delay fault) [us].
    """

    release_us: int
    exposure_us: int
    seq: int
    image: int | Callable[[], np.ndarray]
    keep: _HeldImage | None
    link_delay_us: int


def ground_map_of(ground: GroundTexture, max_side_px: int) -> GroundMap:
    """The finest level of the ground's pyramid whose longer side fits ``max_side_px`` (the coarsest
    when none does), as a map: each level shares the texture's origin (see
    :class:`sim.world.GroundTexture`)."""
    for level, image in enumerate(ground.pyramid):
        if max(image.shape) <= max_side_px or level == len(ground.pyramid) - 1:
            origin = (float(ground.origin_ne_m[0]), float(ground.origin_ne_m[1]))
            return GroundMap(np.ascontiguousarray(image), ground.level_metres_per_texel(level), origin, seq=1)
    raise AssertionError("a pyramid has at least one level")
