"""A synthetic flight through the vision estimator, with exact truth, for its tests and its benchmark.

An analytic trajectory (sim.analytic_trajectory) gives the true state at any time; the simulator's
sensor models (sim.sensors: an MPU-6000-class IMU with magnetometer, an MS5611-class barometer with
its drift) sample it at 50 Hz; the onboard AHRS turns the IMU into attitude and bias-corrected rates as
in flight; the camera's frames are 25 Hz and a flow field is made every 0.1 s between the newest frame
and the previous flow field's (intervals of 80 and 120 ms), as a perfect optic-flow algorithm would
measure it (sim.truth_flow.frame_flow at the region centres of the older frame), plus Gaussian
displacement noise, optional outliers and dropped vectors, and delivered to the estimator after a
latency. Nothing but the onboard inputs reaches the estimator; the truth is only recorded.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ParamSpec, TypeVar

import numpy as np

from onboard.estimation.ahrs import Ahrs
from onboard.estimation.estimate import StateEstimate
from onboard.estimation.sfm_ekf import DEPTHS, N_STATE
from onboard.estimation.vision_estimator import ImuInput, VisionEstimator, VisionParams
from protocol.camera import N_REGIONS, CameraModel
from protocol.geometry.atmosphere import height_above_reference_m
from protocol.mavlink.messages import FlowFieldMessage, FlowFlags, PredictionMode
from sim import truth_flow
from sim.analytic_trajectory import AnalyticTrajectory
from sim.sensors import Barometer, BaroParams, Imu, ImuParams

IMU_PERIOD_US = 20_000
_clock = time.perf_counter
FRAME_PERIOD_US = 40_000
FLOW_PERIOD_US = 100_000


@dataclass(frozen=True)
class SyntheticFlight:
    """One synthetic flight.

    Attributes:
        trajectory: the true motion.
        duration_s: length [s].
        seed: seeds the sensors, the flow noise, the outliers and the initial error.
        flow_displacement_sigma_px: std of the displacement noise of each flow component [px].
        flow_latency_s: from the newer frame of a flow field to its arrival at the estimator [s].
        outlier_probability: chance of each vector being an outlier the ground did not catch (VALID).
        outlier_px: size of an outlier's displacement error per component [px] (random sign).
        dropout_probability: chance of each vector being reported invalid.
        flow_gaps_s: (start, end) intervals without flow fields [s] (camera covered).
        baro: whether the barometer is fed to the estimator.
        takeoff_s: if set, the vehicle rests on the ground until then (the trajectory must hold still
            at the resting height) and the estimator is initialised on the ground; otherwise it is
            initialised in the air from the truth plus an error drawn from ``initial_sigma``.
        initial_sigma: (16,) std of the initial error of the in-air start (the EKF's state); None for
            the default covariance and no error.
        initial_state_offset: (16,) added to the in-air initial state (a deliberately wrong start).
        true_attitude: feed the true attitude and rates instead of the AHRS's (isolates the vision
            estimator from the AHRS's errors).
        camera, imu, baro_params: the sensors.
    """

    trajectory: AnalyticTrajectory
    duration_s: float = 30.0
    seed: int = 0
    flow_displacement_sigma_px: float = 0.15
    flow_latency_s: float = 0.05
    outlier_probability: float = 0.0
    outlier_px: float = 10.0
    dropout_probability: float = 0.0
    flow_gaps_s: tuple[tuple[float, float], ...] = ()
    baro: bool = True
    takeoff_s: float | None = None
    initial_sigma: tuple[float, ...] | None = None
    initial_state_offset: tuple[float, ...] | None = None
    true_attitude: bool = False
    camera: CameraModel = field(default_factory=CameraModel)
    imu: ImuParams = field(default_factory=ImuParams)
    baro_params: BaroParams = field(default_factory=BaroParams)


@dataclass
class FlightRecord:
    """What a synthetic flight recorded, at the EKF horizon every ``record_every`` IMU samples.

    Arrays are (K,) or (K, n) over the records. ``horizon_us``: the EKF's time; ``x``, ``P``: its state
    (16) and covariance (16, 16); ``x_true``: the true V_B and Z_i there (12); at the latest IMU sample
    (``now_us``): ``velocity_error_W`` (3) and ``height_error`` of the output the controller reads,
    ``position_error_flow`` and ``position_error_ekf`` (2) of the two odometers, ``healthy``, and the
    AHRS's tilt error ``tilt_error_rad`` (2) (world x, y, the EKF's theta) at the horizon.
    ``flow_nis`` / ``flow_dof``: per flow update. ``step_times_s``: (K, 3) per flow field, the wall
    times of the vision step's parts when timed: the fusion KF with its input handling (on_flow), the
    EKF update, the odometer; ``imu_times_s`` per IMU sample (on_imu: the model, the prediction, the
    barometer, the horizon and the output predictor).
    """

    horizon_us: np.ndarray
    now_us: np.ndarray
    x: np.ndarray
    P: np.ndarray
    x_true: np.ndarray
    velocity_error_W: np.ndarray
    height_error: np.ndarray
    position_error_flow: np.ndarray
    position_error_ekf: np.ndarray
    healthy: np.ndarray
    tilt_error_rad: np.ndarray
    flow_nis: np.ndarray
    flow_dof: np.ndarray
    step_times_s: np.ndarray
    imu_times_s: np.ndarray
    estimator: VisionEstimator
    last_flow_field: FlowFieldMessage | None = None

    def nees(self, block: slice = slice(0, 12)) -> np.ndarray:
        """(K,) normalised estimation error squared of a block of the state (default V and Z)."""
        e = (self.x[:, block] - self.x_true[:, block])[:, :, None]
        P = self.P[:, block, block]
        return np.einsum("kij,kij->k", e, np.linalg.solve(P, e))


def true_state(flight: SyntheticFlight, time_us: int) -> np.ndarray:
    """(12,) the true V_B and Z_1..Z_9 at ``time_us``."""
    s = flight.trajectory.state(time_us / 1e6)
    return np.concatenate([s.R_WB.T @ s.velocity_W, truth_flow.depths_m(flight.camera, s.R_WB, s.position_W)])


def fly(
    flight: SyntheticFlight,
    params: VisionParams | None = None,
    record_every: int = 5,
    timed: bool = False,
) -> FlightRecord:
    """Fly ``flight`` through a new VisionEstimator (``params``) and record it (FlightRecord)."""
    params = params if params is not None else VisionParams()
    camera = flight.camera
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(flight.seed).spawn(4)]
    imu = Imu(flight.imu, rngs[0])
    baro = Barometer(flight.baro_params, rngs[1])
    flow_rng, init_rng = rngs[2], rngs[3]
    estimator = VisionEstimator(params, camera)
    ahrs = Ahrs()
    delay_us = round(params.fusion_delay_s * 1e6)
    n_imu = round(flight.duration_s * 1e6 / IMU_PERIOD_US) + 1
    frames: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=8)
    in_flight: deque[tuple[int, FlowFieldMessage]] = deque()
    last_field: FlowFieldMessage | None = None
    prev_flow_frame: tuple[int, np.ndarray, np.ndarray] | None = None
    latency_us = round(flight.flow_latency_s * 1e6)
    baro_reference: tuple[float, float] | None = None
    seq = 0
    odometer_origin: np.ndarray | None = None
    rec: dict[str, list] = {
        k: [] for k in FlightRecord.__dataclass_fields__ if k not in ("estimator", "last_flow_field")
    }
    seen_flow_updates = 0
    estimate = StateEstimate()
    ahrs_history: dict[int, np.ndarray] = {}
    fusion_times: list[float] = []
    ekf_times: list[float] = []
    odometer_times: list[float] = []
    if timed:
        # The vision step: the fusion KF when the flow field arrives (on_flow), the EKF update and the
        # odometer when the horizon reaches it (inside on_imu).
        estimator.ekf.update_flow = _timed(estimator.ekf.update_flow, ekf_times)  # type: ignore[method-assign]  # timed in place on this instance
        estimator.odometer.add_centre_flow = _timed(estimator.odometer.add_centre_flow, odometer_times)  # type: ignore[method-assign]  # timed in place on this instance
    for k in range(n_imu):
        t_us = k * IMU_PERIOD_US
        state = flight.trajectory.state(t_us / 1e6)
        sample = imu.sample(state, t_us)
        if k == 0:
            ahrs.initialise_to(state.R_WB, imu.gyro_bias_radps)
        ahrs.update(t_us, sample.gyro_B_radps, sample.accel_B_mps2, sample.mag_B_gauss)
        ahrs_history[t_us] = ahrs.R_WB_matrix
        ahrs_history.pop(t_us - 1_000_000, None)
        if flight.true_attitude:
            imu_input = ImuInput(t_us, sample.accel_B_mps2, state.omega_B, state.R_WB)
        else:
            imu_input = ImuInput(t_us, sample.accel_B_mps2, ahrs.rates_frd_radps, ahrs.R_WB_matrix)
        on_ground = flight.takeoff_s is not None and t_us <= flight.takeoff_s * 1e6
        started = _clock()
        estimator.on_imu(imu_input)
        imu_time = _clock() - started
        if on_ground:
            estimator.on_ground(t_us, ahrs.R_WB_matrix, float(-state.position_W[2]))
        elif not estimator.initialised and t_us >= delay_us:
            # At the horizon the estimator will step from: the latest IMU sample fusion_delay_s old.
            horizon_us = (t_us - delay_us) // IMU_PERIOD_US * IMU_PERIOD_US
            _initialise_in_air(estimator, flight, horizon_us, init_rng)
        if (odometer_origin is None and estimator.initialised) or on_ground:
            odometer_origin = flight.trajectory.state(_horizon_us(estimator) / 1e6).position_W[:2].copy()

        pressure = baro.sample(state, t_us).pressure_hpa
        if baro_reference is None:
            baro_reference = (pressure, float(-state.position_W[2]))
        if flight.baro and flight.takeoff_s is not None:
            estimator.on_pressure(t_us, pressure)
        elif flight.baro and estimator.initialised:
            # In-air start: heights referenced to the true height at the first sample.
            height = height_above_reference_m(pressure, baro_reference[0]) + baro_reference[1]
            estimator.on_baro_height(t_us, height)

        if t_us % FRAME_PERIOD_US == 0:
            frames.append((t_us, state.R_WB.copy(), state.position_W.copy()))
        if t_us % FLOW_PERIOD_US == 0 and frames:
            newest = frames[-1]
            gap = any(a * 1e6 <= newest[0] <= b * 1e6 for a, b in flight.flow_gaps_s)
            if prev_flow_frame is not None and newest[0] > prev_flow_frame[0] and not gap:
                field_ = _flow_field(flight, prev_flow_frame, newest, seq, flow_rng)
                in_flight.append((newest[0] + latency_us, field_))
                seq += 1
            prev_flow_frame = newest
        while in_flight and in_flight[0][0] <= t_us:
            _, field_ = in_flight.popleft()
            last_field = field_
            started = _clock()
            estimator.on_flow(field_)
            fusion_times.append(_clock() - started)
        if timed:
            rec["imu_times_s"].append(imu_time)

        if estimator.ekf.flow_updates + estimator.ekf.flow_updates_forced > seen_flow_updates:
            seen_flow_updates = estimator.ekf.flow_updates + estimator.ekf.flow_updates_forced
            info = estimator.ekf.last_flow
            if info is not None and info.vectors_used:
                rec["flow_nis"].append(info.nis)
                rec["flow_dof"].append(2 * info.vectors_used)
        if k % record_every or not estimator.initialised or on_ground:
            continue
        h_us = _horizon_us(estimator)
        rec["horizon_us"].append(h_us)
        rec["now_us"].append(t_us)
        rec["x"].append(estimator.ekf.state)
        rec["P"].append(estimator.ekf.covariance)
        rec["x_true"].append(true_state(flight, h_us))
        estimator.fill(estimate, t_us)
        rec["velocity_error_W"].append(estimate.velocity_ned_mps - state.velocity_W)
        rec["height_error"].append(estimate.height_m + state.position_W[2])
        true_ne = state.position_W[:2] - odometer_origin
        rec["position_error_flow"].append(estimator.position_ne_m("flow") - true_ne)
        rec["position_error_ekf"].append(estimator.position_ne_m("ekf") - true_ne)
        rec["healthy"].append(estimate.healthy)
        R_ahrs = ahrs_history.get(h_us, ahrs_history[max(k for k in ahrs_history if k <= h_us)])
        E = flight.trajectory.state(h_us / 1e6).R_WB @ R_ahrs.T
        rec["tilt_error_rad"].append(np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0]]) / 2.0)
    if timed:
        # Pair each flow field's fusion with its EKF update and odometer step (both in time order).
        n = min(len(fusion_times), len(ekf_times), len(odometer_times))
        rec["step_times_s"] = [(fusion_times[i], ekf_times[i], odometer_times[i]) for i in range(n)]
    arrays = {k: np.array(v) for k, v in rec.items()}
    return FlightRecord(**arrays, estimator=estimator, last_flow_field=last_field)


def _horizon_us(estimator: VisionEstimator) -> int:
    """The EKF horizon [us] of an initialised estimator."""
    horizon_us = estimator.horizon_us
    assert horizon_us is not None, "the estimator is initialised, so it has a horizon"
    return horizon_us


_Params = ParamSpec("_Params")
_Result = TypeVar("_Result")


def _timed(function: Callable[_Params, _Result], times: list[float]) -> Callable[_Params, _Result]:
    """``function`` wrapped to append its wall time [s] to ``times``."""

    def wrapper(*args: _Params.args, **kwargs: _Params.kwargs) -> _Result:
        started = _clock()
        result = function(*args, **kwargs)
        times.append(_clock() - started)
        return result

    return wrapper


def _initialise_in_air(
    estimator: VisionEstimator, flight: SyntheticFlight, horizon_us: int, rng: np.random.Generator
) -> None:
    p = estimator.params.ekf
    x = np.zeros(N_STATE)
    x[:12] = true_state(flight, horizon_us)
    sigma = np.zeros(N_STATE) if flight.initial_sigma is None else np.asarray(flight.initial_sigma, float)
    P = np.diag(np.maximum(sigma, 1e-3) ** 2)
    if flight.initial_sigma is None:
        P = np.diag(
            [p.initial_velocity_sigma_mps**2] * 3
            + list((0.05 * x[DEPTHS]) ** 2)
            + [p.initial_baro_bias_sigma_m**2]
            + [p.initial_tilt_sigma_rad**2] * 2
            + [p.initial_accel_z_bias_sigma_mps2**2]
        )
    else:
        x = x + sigma * rng.standard_normal(N_STATE)
    if flight.initial_state_offset is not None:
        x = x + np.asarray(flight.initial_state_offset, dtype=float)
    estimator.initialise(horizon_us, x, P)


def _flow_field(
    flight: SyntheticFlight,
    older: tuple[int, np.ndarray, np.ndarray],
    newer: tuple[int, np.ndarray, np.ndarray],
    seq: int,
    rng: np.random.Generator,
) -> FlowFieldMessage:
    camera = flight.camera
    interval_s = (newer[0] - older[0]) / 1e6
    xy_prev = camera.region_centres_xy()
    xy_new, flow = truth_flow.frame_flow(camera, older[1:], newer[1:], xy_prev, interval_s)
    noise_px = flight.flow_displacement_sigma_px * rng.standard_normal((N_REGIONS, 2))
    outliers = rng.random(N_REGIONS) < flight.outlier_probability
    noise_px[outliers] += flight.outlier_px * rng.choice([-1.0, 1.0], size=(int(outliers.sum()), 2))
    flow = flow + noise_px / interval_s
    xy_new = xy_new + noise_px
    flags = np.full(N_REGIONS, FlowFlags.VALID, dtype=np.uint8)
    dropped = rng.random(N_REGIONS) < flight.dropout_probability
    flags[dropped] = FlowFlags.LOW_TEXTURE
    flow[dropped] = np.nan
    return FlowFieldMessage(
        time_us=newer[0],
        time_prev_us=older[0],
        seq=seq,
        positions_px=xy_new,
        flow_pxps=flow,
        quality=np.full(N_REGIONS, 255),
        flags=flags,
        search_radius_px=np.full(N_REGIONS, 3),
        prediction_mode=PredictionMode.FULL,
    )


def chi2_interval(dof_total: float, runs: int, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided ``probability`` interval of a chi-square(dof_total) variable divided by ``runs``."""
    from scipy.stats import chi2

    tail = (1.0 - probability) / 2.0
    return float(chi2.ppf(tail, dof_total) / runs), float(chi2.ppf(1.0 - tail, dof_total) / runs)


# ------------------------------------------------------------------------------------------------
# Shadow flights: a lockstep scenario flown on the truth estimator, the vision estimator alongside.


@dataclass
class ShadowRecord:
    """A lockstep scenario with the vision estimator running alongside the flight software, on the
    onboard node's own AHRS and sensor messages and exact flows from the simulator's state.

    Arrays over the IMU samples after take-off (``time_s``): ``velocity_error_W`` (3) and
    ``height_error`` of the estimate the controller would read, ``position_error_flow`` and
    ``position_error_ekf`` (2), ``tilt_error_rad`` (2) of the AHRS (world x, y: the EKF's theta),
    ``healthy``; ``x``, ``P`` and ``x_true`` at the EKF horizon as in FlightRecord.
    """

    time_s: np.ndarray
    velocity_error_W: np.ndarray
    height_error: np.ndarray
    position_error_flow: np.ndarray
    position_error_ekf: np.ndarray
    tilt_error_rad: np.ndarray
    healthy: np.ndarray
    x: np.ndarray
    P: np.ndarray
    x_true: np.ndarray
    estimator: VisionEstimator

    def nees(self, block: slice = slice(0, 12)) -> np.ndarray:
        e = (self.x[:, block] - self.x_true[:, block])[:, :, None]
        return np.einsum("kij,kij->k", e, np.linalg.solve(self.P[:, block, block], e))


def shadow_flight(
    scenario_name: str,
    duration_s: float | None = None,
    seed: int | None = None,
    params: VisionParams | None = None,
    flow_displacement_sigma_px: float = 0.15,
    flow_latency_s: float = 0.06,
    true_attitude: bool = False,
) -> ShadowRecord:
    """Fly a shipped scenario in lockstep (truth estimator in the loop, camera off) and run a
    VisionEstimator alongside on the same IMU, AHRS and barometer, with exact flows plus noise.
    ``true_attitude``: give it the true attitude and rates instead of the AHRS's (a diagnosis)."""
    from dataclasses import replace as _replace

    from ofnav.flight import Flight
    from ofnav.scenarios.spec import load_scenario
    from protocol.flight_modes import FlightMode
    from protocol.mavlink import ofnav as mavlink
    from protocol.mavlink.codec import MavlinkCodec
    from protocol.topics import Link

    scenario = _replace(load_scenario(scenario_name), estimator="truth")  # TEST ONLY, in the loop
    if duration_s is not None:
        scenario = scenario.with_duration(duration_s)
    if seed is not None:
        scenario = _replace(scenario, seed=seed)
    flight = Flight(scenario, out_dir=None, camera_enabled=False)
    params = params if params is not None else VisionParams()
    camera = flight.sim.config.camera
    estimator = VisionEstimator(params, camera)
    codec = MavlinkCodec(255, 0)
    rng = np.random.default_rng(scenario.seed + 1000)
    synthetic = SyntheticFlight(
        AnalyticTrajectory(), flow_displacement_sigma_px=flow_displacement_sigma_px, camera=camera
    )
    latency_us = round(flow_latency_s * 1e6)
    resting = flight.onboard.config.resting_height_m
    frames: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=8)
    in_flight: deque[tuple[int, FlowFieldMessage]] = deque()
    prev_frame: tuple[int, np.ndarray, np.ndarray] | None = None
    seq = 0
    origin_ne_m: np.ndarray | None = None
    # (time, true V_B and Z) at the IMU samples of the last second, for the truth at the EKF horizon.
    truth_history: deque[tuple[int, np.ndarray]] = deque(maxlen=60)
    rec: dict[str, list] = {k: [] for k in ShadowRecord.__dataclass_fields__ if k != "estimator"}
    estimate = StateEstimate()

    def on_sensor(payload: bytes) -> None:
        nonlocal prev_frame, seq, origin_ne_m
        message = codec.decode(payload)
        if message is None:
            return
        state = flight.sim.state
        on_ground = flight.onboard.modes.mode in (FlightMode.DISARMED, FlightMode.IDLE)
        if isinstance(message, mavlink.MAVLink_scaled_pressure_message):
            estimator.on_pressure(message.time_boot_ms * 1000, message.press_abs)
            return
        if not isinstance(message, mavlink.MAVLink_highres_imu_message) or message.id != 0:
            return  # the primary IMU only, as the vehicle flies while it is healthy
        ahrs = flight.onboard.ahrs
        accel = np.array([message.xacc, message.yacc, message.zacc])
        if true_attitude:
            estimator.on_imu(ImuInput(message.time_usec, accel, state.omega_B, state.R_WB.copy()))
        else:
            estimator.on_imu(ImuInput(message.time_usec, accel, ahrs.rates_frd_radps, ahrs.R_WB_matrix))
        if on_ground:
            estimator.on_ground(message.time_usec, ahrs.R_WB_matrix, resting)
            origin_ne_m = state.position_W[:2].copy()
        t_us = message.time_usec
        truth_history.append(
            (
                t_us,
                np.concatenate(
                    [
                        state.R_WB.T @ state.velocity_W,
                        truth_flow.depths_m(camera, state.R_WB, state.position_W),
                    ]
                ),
            )
        )
        if t_us % FRAME_PERIOD_US == 0:
            frames.append((t_us, state.R_WB.copy(), state.position_W.copy()))
        if t_us % FLOW_PERIOD_US == 0 and frames:
            newest = frames[-1]
            if prev_frame is not None and newest[0] > prev_frame[0] and -newest[2][2] > 0.05:
                field_ = _flow_field(synthetic, prev_frame, newest, seq, rng)
                in_flight.append((newest[0] + latency_us, field_))
                seq += 1
            prev_frame = newest
        while in_flight and in_flight[0][0] <= t_us:
            estimator.on_flow(in_flight.popleft()[1])
        if on_ground or not estimator.initialised or t_us % FLOW_PERIOD_US:
            return
        estimator.fill(estimate, t_us)
        rec["time_s"].append(t_us / 1e6)
        rec["velocity_error_W"].append(estimate.velocity_ned_mps - state.velocity_W)
        rec["height_error"].append(estimate.height_m + state.position_W[2])
        assert origin_ne_m is not None, "the flight starts on the ground, where the origin is taken"
        true_ne = state.position_W[:2] - origin_ne_m
        rec["position_error_flow"].append(estimator.position_ne_m("flow") - true_ne)
        rec["position_error_ekf"].append(estimator.position_ne_m("ekf") - true_ne)
        # R_true = Exp(theta) R_ahrs: theta from the skew part of R_true R_ahrs^T.
        E = state.R_WB @ ahrs.R_WB_matrix.T
        rec["tilt_error_rad"].append(np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0]]) / 2.0)
        rec["healthy"].append(estimate.healthy)
        rec["x"].append(estimator.ekf.state)
        rec["P"].append(estimator.ekf.covariance)
        times = np.array([t for t, _ in truth_history])
        values = np.array([v for _, v in truth_history])
        rec["x_true"].append(
            np.array([np.interp(_horizon_us(estimator), times, column) for column in values.T])
        )

    flight.buses[Link.WIRING].subscribe(flight.topics.sensors, on_sensor)
    flight.run()
    arrays = {k: np.array(v) for k, v in rec.items()}
    return ShadowRecord(**arrays, estimator=estimator)
