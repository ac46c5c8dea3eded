"""The vision estimator: velocity, height and horizontal position from IMU, barometer and optic flow.

It chains the paper's second and third nested filters (section 4) and the visual odometer (5.2):

    flow field --> fusion KF (eq. 15) --> translational flow --> SFM EKF (eqs. 16-20) --> V_B, Z_i
    IMU + AHRS ------------------------------------------------^  (prediction, 50 Hz)
    barometer ------------------------------------------------^   (the scale, 50 Hz)
    EKF velocity, centre flow --> visual odometer --> north/east position

and implements :class:`onboard.estimation.estimate.TranslationEstimator` for the controller, the mode machine
and the telemetry, plus the flow prediction the ground's optic flow uses (section 3.1).

Timing. A flow field describes the image motion between two frames (``time_prev_us``, ``time_us``):
its flow is their displacement over their true interval, and it holds for the middle of the interval,
where the estimator applies it. The gyro rates fused with it are the mean of the IMU samples over the
same interval. It reaches the vehicle late (the video downlink, the ground's computation, the radio:
50-150 ms after the middle of its interval), after IMU and barometer samples of later times. So that
every measurement is applied at its own time and in time order, the SFM EKF runs on a *delayed
horizon*, the latest IMU sample at least ``fusion_delay_s`` old: IMU samples, barometer samples and
fused flow fields wait in short buffers and are applied when the horizon passes their times. The
estimate the controller reads comes from an output predictor, as in PX4's EKF2: a copy of the state
carried forward with every IMU sample (the state alone, cheap), corrected whenever the EKF at the
horizon moves by the difference between the EKF and the output at the horizon's time. This gives
the result of applying a late measurement at its own time and re-propagating, to second order over
the 0.15 s, without re-running the covariance. A flow field older than the horizon when it arrives is
dropped and counted (``flow_too_late``).

Vision loss: :meth:`VisionEstimator.fill` reports ``healthy = False`` when the EKF has accepted no flow
vector measured within ``SfmEkfParams.max_coast_s`` (0.7 s) of now, or its velocity std is above
``SfmEkfParams.max_velocity_sigma_mps``; the estimate keeps coasting on the IMU meanwhile. The mode
machine (:mod:`onboard.modes.machine`) then flies blind: level attitude, the height held on the
barometer-inertial filter, the mode and its references kept, so that it resumes when the flow returns.
Only once the estimate has been unusable for ``ModeParams.estimator_loss_timeout_s`` (5 s) does it land
the vehicle on barometer and IMU (EMERGENCY_LAND; LAND goes on down): 5.7 s after the middle of the
last good flow field.

Inputs, as the onboard node feeds them (all pure, time as an argument):

- :meth:`VisionEstimator.on_imu` at every IMU sample, after the AHRS update: the specific force,
  the AHRS's bias-corrected rates and its attitude (:class:`ImuInput`).
- :meth:`VisionEstimator.on_pressure` at every barometer sample (SCALED_PRESSURE's press_abs): the
  estimator keeps its own reference (:meth:`VisionEstimator.on_baro_height` takes a height instead).
- :meth:`VisionEstimator.on_flow` with each OFNAV_FLOW_FIELD as the node reads it, a
  :class:`protocol.mavlink.messages.FlowFieldMessage` (whose checks make its arrays whole, its interval
  go forward, its positions finite and the flow of its VALID vectors finite), and
  :meth:`VisionEstimator.on_bad_flow` for one that failed them.
- :meth:`VisionEstimator.on_ground` at every IMU sample while the vehicle stands on the ground.
- :meth:`VisionEstimator.prediction` after each flow update, the OFNAV_FLOW_PREDICTION, and
  :meth:`VisionEstimator.vision_state`, the OFNAV_VISION_STATE (as their typed views).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from onboard.estimation.carried_states import CarriedStates
from onboard.estimation.estimate import StateEstimate
from onboard.estimation.fusion_kf import FusionKF, FusionKfParams, FusionResult
from onboard.estimation.odometer import OdometerParams, VisualOdometer
from onboard.estimation.sfm_ekf import (
    DEPTHS,
    N_STATE,
    VELOCITY,
    FlowUpdateInfo,
    PropagationModel,
    SfmEkf,
    SfmEkfParams,
)
from protocol.camera import CENTRE_REGION, CameraModel
from protocol.conventions import US_PER_S
from protocol.geometry.atmosphere import height_above_reference_m
from protocol.mavlink.messages import (
    FlowFieldMessage,
    FlowFlags,
    FlowPredictionMessage,
    VisionHealth,
    VisionStateMessage,
)

PositionSource = Literal["flow", "ekf"]
#: Flow fields newer than the latest IMU sample kept until the IMU covers them.
_MAX_WAITING_FLOWS = 3

#: Flags that make a flow vector unusable even when the ground also set VALID.
DEFAULT_REJECT_FLAGS = (
    FlowFlags.OUT_OF_IMAGE | FlowFlags.LOW_TEXTURE | FlowFlags.GATED | FlowFlags.LK_NOT_CONVERGED
)


# ----------------------------------------------------------------------------------------- inputs


@dataclass(eq=False, slots=True)
class ImuInput:
    """One IMU sample with the AHRS's view of it.

    Not frozen (treat it as read-only): one is made at every IMU sample, and a frozen dataclass's
    __init__, an object.__setattr__ per field, costs five times a plain one's.

    Attributes:
        time_us: sample time [us].
        accel_frd_mps2: (3,) specific force, body FRD [m/s^2] (the raw accelerometer).
        rates_frd_radps: (3,) bias-corrected angular rate, body FRD [rad/s], the mean since the
            previous sample (onboard.estimation.ahrs.Ahrs.rates_frd_radps).
        R_WB: (3, 3) body-to-world attitude from the AHRS after this sample.
    """

    time_us: int
    accel_frd_mps2: np.ndarray
    rates_frd_radps: np.ndarray
    R_WB: np.ndarray


# ------------------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class VisionParams:
    """Settings of the vision estimator.

    Attributes:
        fusion, ekf, odometer: the cores' parameters.
        position_source: the odometer flown on ("flow": the paper's integrated centre flow; "ekf":
            the integrated EKF velocity).
        fusion_delay_s: how far the EKF's horizon runs behind the latest IMU sample [s]: the oldest
            flow field (middle of its interval) it can still apply at its own time. 0.15 s: half a
            120 ms frame interval, the 40 ms video pipeline, the ground's computation and the radio.
        history_s: how long IMU samples are kept [s], for the rates over a late flow field's interval
            and the horizon (at least ``fusion_delay_s`` plus the longest frame interval).
        flow_displacement_sigma_px: std of each component of a full-quality flow vector's displacement
            [px]; the flow's std is this over the frame interval. 0.15 px: a block-matching plus
            Lucas-Kanade measurement on real texture (a few hundredths of a pixel on clean rendered
            texture) with the ground's noise, blur and the patch's perspective distortion.
        flow_model_sigma_pxps: flow error of the measurement model itself [px/s], added in quadrature:
            the flow is a mean over the frame interval, applied as eq. 14's instantaneous flow at the
            interval's middle and at the point's middle position, which is exact to second order:
            0.5 px/s covers 120 ms intervals at the accelerations and rates of these flights.
        min_quality: vectors below this quality are left out.
        reject_flags: vectors with any of these flags are left out (VALID must also be set).
        rate_sigma_radps: std of the mean gyro rate over a frame interval [rad/s]: the AHRS's gyro
            bias error (0.1 deg/s) plus the noise and the frame-time misalignment.
        max_flow_interval_s: a flow field over a longer interval is bad input [s].
        resting_height_m: height of the body origin above the ground when the vehicle rests on its
            landing gear [m]: 0.08, the simulated vehicle's gear (onboard.node.OnboardConfig's).
    """

    fusion: FusionKfParams = field(default_factory=FusionKfParams)
    ekf: SfmEkfParams = field(default_factory=SfmEkfParams)
    odometer: OdometerParams = field(default_factory=OdometerParams)
    position_source: PositionSource = "flow"
    fusion_delay_s: float = 0.15
    history_s: float = 0.6
    flow_displacement_sigma_px: float = 0.15
    flow_model_sigma_pxps: float = 0.5
    min_quality: int = 32
    reject_flags: int = DEFAULT_REJECT_FLAGS
    rate_sigma_radps: float = 0.003
    max_flow_interval_s: float = 0.5
    resting_height_m: float = 0.08

    def __post_init__(self) -> None:
        if self.position_source not in ("flow", "ekf"):
            raise ValueError(f"position_source must be 'flow' or 'ekf', got {self.position_source!r}")
        for name in (
            "fusion_delay_s",
            "flow_displacement_sigma_px",
            "rate_sigma_radps",
            "max_flow_interval_s",
            "resting_height_m",
        ):
            value = getattr(self, name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        if not (self.flow_model_sigma_pxps >= 0.0 and math.isfinite(self.flow_model_sigma_pxps)):
            raise ValueError(f"flow_model_sigma_pxps must be non-negative, got {self.flow_model_sigma_pxps}")
        if not self.history_s >= self.fusion_delay_s + self.max_flow_interval_s / 2:
            raise ValueError("history_s must cover fusion_delay_s plus half the longest flow interval")
        if not 0 <= self.min_quality <= 255:
            raise ValueError(f"min_quality must be within [0, 255], got {self.min_quality}")


# --------------------------------------------------------------------------------------- internals


@dataclass(eq=False, slots=True)
class _ImuRecord:
    """An IMU sample in the buffer: it covers (prev_time_us, time_us]; ``rates`` are its body rates
    as floats (the interval means of the fusion KF's gyro input add them up). Not frozen, as
    :class:`ImuInput`; read-only."""

    time_us: int
    prev_time_us: int
    model: PropagationModel
    rates: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(eq=False, slots=True)
class _Event:
    """A measurement waiting for the horizon: a barometric height or a fused flow field. Events of
    equal times are applied in the order they came. Not frozen (one per barometer sample, see
    :class:`ImuInput`); read-only."""

    time_us: int
    baro_height_m: float = math.nan
    fusion: FusionResult | None = None


@dataclass(slots=True)
class _Output:
    """The EKF state carried forward to the latest IMU sample (``state`` and ``position_ekf_ne_m`` are
    views of the output predictor's rows: read at once, never kept), with that sample's attitude,
    rates and regions' d_i (:class:`onboard.estimation.sfm_ekf.PropagationModel`)."""

    time_us: int
    state: np.ndarray
    position_ekf_ne_m: np.ndarray
    R_WB: np.ndarray
    rates_B_radps: np.ndarray
    ray_down: np.ndarray


def _all_finite(values: np.ndarray) -> bool:
    # math.isfinite per element: numpy.all(numpy.isfinite(v)) costs 4 us on these 3- and 9-element
    # arrays, three of them at every IMU sample.
    return all(map(math.isfinite, values.ravel().tolist()))


class VisionEstimator:
    """Velocity, height and position from IMU, barometer and optic flow (module docstring).

    Diagnostics: ``fusion`` (the FusionKF), ``ekf`` (the SfmEkf, with ``last_flow`` and ``last_baro``),
    ``odometer``, ``last_fusion`` (the latest FusionResult), ``last_flow_info`` and the counters
    ``imu_samples``, ``imu_rejected``, ``baro_samples``, ``baro_rejected``, ``flow_fields``,
    ``flow_bad``, ``flow_too_late``, ``flow_out_of_order``, ``flow_before_init``, ``flow_vectors_used``.
    """

    name = "vision"

    def __init__(self, params: VisionParams | None = None, camera: CameraModel | None = None) -> None:
        self.params = params if params is not None else VisionParams()
        self.camera = camera if camera is not None else CameraModel()
        p = self.params
        self.fusion = FusionKF(self.camera.beta, p.fusion)
        self.ekf = SfmEkf(self.camera, p.ekf)
        self.odometer = VisualOdometer(self.camera.beta, p.odometer)
        self._R_BC = self.ekf.R_BC
        self._R_CB = self.ekf.R_CB
        self._centres_xy = self.camera.region_centres_xy()
        self._delay_us = round(p.fusion_delay_s * US_PER_S)
        self._history_us = round(p.history_s * US_PER_S)
        self._records: list[_ImuRecord] = []
        self._record_times: list[int] = []
        self._events: list[_Event] = []
        self._waiting_flows: list[FlowFieldMessage] = []
        self._reference_hpa: float | None = None
        # The output predictor: the EKF state carried to each IMU sample since the horizon.
        self._outputs = CarriedStates(N_STATE)
        self.last_fusion: FusionResult | None = None
        self.last_flow_info: FlowUpdateInfo | None = None
        self.imu_samples = 0
        self.imu_rejected = 0
        self.baro_samples = 0
        self.baro_rejected = 0
        self.flow_fields = 0
        self.flow_bad = 0
        self.flow_too_late = 0
        self.flow_out_of_order = 0
        self.flow_before_init = 0
        self.flow_vectors_used = 0

    # ---------------------------------------------------------------------------------- inputs

    def on_ground(
        self,
        time_us: int,
        R_WB: np.ndarray | None = None,
        height_m: float | None = None,
        keep_position: bool = False,
    ) -> None:
        """The vehicle rests on the ground at ``time_us`` (and has for ``fusion_delay_s``), its body
        origin ``height_m`` above it (default ``resting_height_m``), with the attitude R_WB (default
        the latest IMU sample's, else level).

        The first call starts the EKF at rest at its horizon; later ones are zero-velocity updates
        (:meth:`onboard.estimation.sfm_ekf.SfmEkf.update_at_rest`), which keep what the filter learns while
        standing: the barometer's offset, the AHRS's tilt error, the accelerometer's bias. The
        odometers are held at zero (the take-off point), or, with ``keep_position`` (a touchdown away
        from the take-off point), where they are. Call it at every IMU sample while the vehicle
        stands (DISARMED, IDLE, and TAKEOFF until the land detector sees it leave)."""
        time_us = int(time_us)
        if R_WB is None:
            R_WB = self._records[-1].model.R_WB if self._records else np.eye(3)
        R_WB = np.asarray(R_WB, dtype=float)
        height = self.params.resting_height_m if height_m is None else float(height_m)
        camera_height = height - float(R_WB[2] @ self.ekf.t_B_m)
        horizon_us = self._horizon_target(time_us)
        ekf_time_us = self.ekf.time_us
        if ekf_time_us is None or horizon_us < ekf_time_us:
            self.ekf.initialise_on_ground(horizon_us, R_WB, camera_height)
            self._events = [e for e in self._events if e.time_us >= horizon_us]
        else:
            self._advance(horizon_us)
            self.ekf.update_at_rest(R_WB, camera_height)
        position = self.odometer.position_ne_m(self.params.position_source) if keep_position else (0, 0)
        self.odometer.reset(self._ekf_time_us(), position)
        self._correct_output()

    def initialise(
        self,
        horizon_time_us: int,
        state: np.ndarray,
        covariance: np.ndarray,
        odometer_ne_m: npt.ArrayLike = (0.0, 0.0),
    ) -> None:
        """Start the EKF from a given state (16,) and covariance (16, 16) at ``horizon_time_us`` (its
        horizon: normally the latest IMU sample's time minus ``fusion_delay_s``), the odometers at
        ``odometer_ne_m``. For a start in the air (tests, a restart in flight)."""
        self.ekf.initialise(horizon_time_us, state, covariance)
        self.odometer.reset(horizon_time_us, odometer_ne_m)
        self._events = [e for e in self._events if e.time_us >= horizon_time_us]
        self._correct_output()

    @property
    def initialised(self) -> bool:
        return self.ekf.initialised

    @property
    def horizon_us(self) -> int | None:
        """The EKF's time (the delayed horizon) [us], None before the initialisation."""
        return self.ekf.time_us

    def _ekf_time_us(self) -> int:
        """The EKF's time [us], for the steps that run only once it is initialised."""
        time_us = self.ekf.time_us
        assert time_us is not None, "the EKF is initialised before its horizon moves"
        return time_us

    def on_imu(self, sample: ImuInput) -> bool:
        """Take one IMU sample (after the AHRS update); returns False if it was bad input (counted)."""
        time_us = int(sample.time_us)
        accel = np.asarray(sample.accel_frd_mps2, dtype=float)
        rates = np.asarray(sample.rates_frd_radps, dtype=float)
        R_WB = np.asarray(sample.R_WB, dtype=float)
        if (
            accel.shape != (3,)
            or rates.shape != (3,)
            or R_WB.shape != (3, 3)
            or not (_all_finite(accel) and _all_finite(rates) and _all_finite(R_WB))
            or (self._records and time_us <= self._records[-1].time_us)
        ):
            self.imu_rejected += 1
            return False
        prev = self._records[-1].time_us if self._records else time_us - 20_000
        r0, r1, r2 = rates.tolist()
        record = _ImuRecord(time_us, prev, self.ekf.propagation_model(R_WB, rates, accel), (r0, r1, r2))
        self._records.append(record)
        self._record_times.append(time_us)
        self.imu_samples += 1
        self._propagate_output(record)
        if self._waiting_flows:
            waiting, self._waiting_flows = self._waiting_flows, []
            for flow in waiting:
                if flow.time_us <= time_us:
                    self._accept_flow(flow)
                else:
                    self._waiting_flows.append(flow)
        if self.ekf.initialised:
            self._advance(self._horizon_target(time_us))
            self._correct_output()
        self._prune(time_us)
        return True

    def on_pressure(self, time_us: int, pressure_hpa: float) -> bool:
        """Take a static pressure [hPa] measured at ``time_us``: its barometric height above the
        first pressure sample's, plus ``resting_height_m`` (the first sample is taken on the ground;
        the EKF's b_baro state holds the offset of that one noisy sample and the later drift, and
        learns it while the vehicle stands). Returns False if it was not kept."""
        if not (math.isfinite(pressure_hpa) and pressure_hpa > 0.0):
            self.baro_rejected += 1
            return False
        if self._reference_hpa is None:
            self._reference_hpa = float(pressure_hpa)
        height = height_above_reference_m(float(pressure_hpa), self._reference_hpa)
        return self.on_baro_height(time_us, float(height) + self.params.resting_height_m)

    def on_baro_height(self, time_us: int, height_m: float) -> bool:
        """Take a barometric height of the body origin above the take-off ground [m] measured at
        ``time_us``; returns False if it was not kept (bad input or older than the horizon)."""
        time_us = int(time_us)
        if not math.isfinite(height_m) or not self.ekf.initialised or time_us < (self.ekf.time_us or 0):
            self.baro_rejected += 1
            return False
        self._push_event(_Event(time_us, baro_height_m=float(height_m)))
        self.baro_samples += 1
        return True

    def on_flow(self, flow: FlowFieldMessage) -> bool:
        """Take one flow field; returns False if it was dropped (an interval longer than
        ``max_flow_interval_s``, too late, out of order, before the initialisation; each counted)."""
        self.flow_fields += 1
        if flow.interval_s > self.params.max_flow_interval_s:
            self.flow_bad += 1
            return False
        if not self.ekf.initialised:
            self.flow_before_init += 1
            return False
        if self._records and flow.time_us > self._records[-1].time_us:
            # Newer than the IMU: wait for the samples that cover its interval (a few at most; the
            # oldest would be too late by the time the IMU resumed anyway).
            self._waiting_flows.append(flow)
            if len(self._waiting_flows) > _MAX_WAITING_FLOWS:
                self._waiting_flows.pop(0)
                self.flow_too_late += 1
            return True
        return self._accept_flow(flow)

    def on_bad_flow(self) -> None:
        """Count a flow field that arrived but failed OFNAV_FLOW_FIELD's checks
        (:class:`protocol.mavlink.messages.FlowFieldMessage`; the node reads the message)."""
        self.flow_fields += 1
        self.flow_bad += 1

    # --------------------------------------------------------------------------------- outputs

    def fill(self, estimate: StateEstimate, now_us: int) -> None:
        """Write velocity, height, climb rate, position, health and source into ``estimate``."""
        estimate.source = self.name
        output = self._carried_forward()
        if output is None:
            estimate.healthy = False
            return
        V_W = SfmEkf.velocity_W_mps(output.state, output.R_WB)
        estimate.velocity_ned_mps = V_W
        estimate.height_m = self._body_height_m(output)
        estimate.climb_rate_mps = float(-V_W[2])
        position = self.odometer.position_ne_m(self.params.position_source, output.position_ekf_ne_m)
        ahead_s = (int(now_us) - output.time_us) / US_PER_S
        if ahead_s > 0.0:
            position += V_W[:2] * ahead_s
        estimate.position_ne_m = position
        estimate.healthy = self.healthy(now_us)

    def healthy(self, now_us: int) -> bool:
        """The translational estimate can be flown on at ``now_us`` (module docstring, vision loss)."""
        return self.ekf.initialised and self.ekf.healthy(int(now_us))

    def prediction(self) -> FlowPredictionMessage | None:
        """The OFNAV_FLOW_PREDICTION for the latest IMU sample (None before the initialisation)."""
        output = self._carried_forward()
        if output is None:
            return None
        return FlowPredictionMessage(
            time_us=output.time_us,
            gyro_frd_radps=output.rates_B_radps.copy(),
            velocity_frd_mps=output.state[VELOCITY].copy(),
            depth_m=output.state[DEPTHS].copy(),
            valid=self.healthy(output.time_us),
        )

    def vision_state(self, now_us: int) -> VisionStateMessage | None:
        """The OFNAV_VISION_STATE (None before the initialisation)."""
        output = self._carried_forward()
        if output is None:
            return None
        height = self._body_height_m(output)
        height_std = self.ekf.camera_height_std_m(output.ray_down)
        health = VisionHealth.INITIALISED
        coasting_s = self.ekf.coasting_s(now_us)
        if coasting_s <= self.params.fusion_delay_s + 0.2:
            health |= VisionHealth.FLOW_OK
        else:
            health |= VisionHealth.COASTING
        if not self.healthy(now_us):
            health |= VisionHealth.UNHEALTHY
        last = self.ekf.last_flow
        return VisionStateMessage(
            time_us=output.time_us,
            velocity_frd_mps=output.state[VELOCITY].copy(),
            velocity_std_mps=self.ekf.velocity_std_mps,
            height_m=height,
            height_std_m=height_std,
            depth_m=output.state[DEPTHS].copy(),
            odometer_ne_m=self.odometer.position_ne_m(self.params.position_source, output.position_ekf_ne_m),
            nis=math.nan if last is None else last.nis,
            vectors_used=0 if last is None else last.vectors_used,
            health=health,
        )

    def position_ne_m(self, source: PositionSource) -> np.ndarray:
        """The position (2,) of either odometer at the latest IMU sample [m] (NaN before the
        initialisation), for comparing the two."""
        output = self._carried_forward()
        if output is None:
            return np.full(2, np.nan)
        return self.odometer.position_ne_m(source, output.position_ekf_ne_m)

    # ------------------------------------------------------------------------------- internals

    def _push_event(self, event: _Event) -> None:
        # Barometer samples come in time order, flow fields a little in the past: search from the end.
        i = len(self._events)
        while i > 0 and self._events[i - 1].time_us > event.time_us:
            i -= 1
        self._events.insert(i, event)

    def _accept_flow(self, flow: FlowFieldMessage) -> bool:
        mid_us = flow.mid_time_us
        if mid_us < (self.ekf.time_us or 0):
            self.flow_too_late += 1
            return False
        if self.fusion.time_us is not None and mid_us < self.fusion.time_us:
            self.flow_out_of_order += 1
            return False
        p = self.params
        interval_s = flow.interval_s
        flags = flow.flags
        values = flow.flow_pxps
        # The message makes the flow of a VALID vector finite (and every position).
        usable = ((flags & p.reject_flags) == 0) & flow.valid & (flow.quality >= max(p.min_quality, 1))
        quality = np.maximum(flow.quality.astype(np.int64), 1)
        sigma = np.hypot(
            (p.flow_displacement_sigma_px * 255.0 / interval_s) / quality, p.flow_model_sigma_pxps
        )
        # The vectors' positions at the middle of the interval, where the flow holds.
        flow_pxps = np.where(usable[:, None], values, 0.0)
        xy = np.where(usable[:, None], flow.positions_px - (0.5 * interval_s) * flow_pxps, self._centres_xy)
        rates_B = self._mean_rates(flow.time_prev_us, flow.time_us)
        result = self.fusion.update(
            mid_us, xy, flow_pxps, sigma, usable, self._R_CB @ rates_B, p.rate_sigma_radps
        )
        self.last_fusion = result
        self._push_event(_Event(mid_us, fusion=result))
        return True

    def _mean_rates(self, start_us: int, end_us: int) -> np.ndarray:
        """Mean body rates over [start, end] from the IMU samples covering it (the latest if none)."""
        total = 0
        a0 = a1 = a2 = 0.0
        first = bisect.bisect_right(self._record_times, start_us)
        last = bisect.bisect_left(self._record_times, end_us)
        for record in self._records[first : last + 1]:
            span = min(record.time_us, end_us) - max(record.prev_time_us, start_us)
            if span > 0:
                r0, r1, r2 = record.rates
                a0 += r0 * span
                a1 += r1 * span
                a2 += r2 * span
                total += span
        if total == 0:
            return self._records[-1].model.rates_B_radps.copy() if self._records else np.zeros(3)
        return np.array((a0 / total, a1 / total, a2 / total))

    def _covering_record(self, time_us: int) -> _ImuRecord | None:
        """The first IMU sample later than ``time_us`` (it covers the step from ``time_us``)."""
        i = bisect.bisect_right(self._record_times, time_us)
        return self._records[i] if i < len(self._records) else None

    def _advance(self, target_us: int) -> None:
        """Move the EKF horizon to ``target_us``, applying the waiting measurements in time order."""
        ekf = self.ekf
        while True:
            while self._events and self._events[0].time_us <= self._ekf_time_us():
                self._apply(self._events.pop(0))
            horizon_us = self._ekf_time_us()
            if horizon_us >= target_us:
                return
            record = self._covering_record(horizon_us)
            if record is None:
                return
            end_us = min(record.time_us, target_us)
            if self._events:
                end_us = min(end_us, self._events[0].time_us)
            # The state by reference: predict replaces it, never changes it.
            state_before = ekf.state_view
            ekf.predict(end_us, record.model)
            # The EKF odometer: the world velocity over the step, trapezoidal.
            mean_state = 0.5 * (state_before + ekf.state_view)
            self.odometer.add_velocity(end_us, SfmEkf.velocity_W_mps(mean_state, record.model.R_WB))

    def _horizon_target(self, now_us: int) -> int:
        """The EKF's horizon for ``now_us``: the latest IMU sample at least ``fusion_delay_s`` old (so
        that the horizon steps from sample to sample, one prediction each), else now minus the delay."""
        target = now_us - self._delay_us
        i = bisect.bisect_right(self._record_times, target)
        return self._record_times[i - 1] if i > 0 else target

    def _apply(self, event: _Event) -> None:
        ekf = self.ekf
        record = self._covering_record(self._ekf_time_us() - 1) or self._records[-1]
        if event.fusion is None:
            ekf.update_baro(event.baro_height_m, record.model.R_WB, record.model.ray_down)
            return
        result = event.fusion
        info = ekf.update_flow(
            result.xy_px,
            result.trans_flow_pxps,
            result.trans_cov_pxps2,
            result.measured,
            record.model.rates_B_radps,
        )
        self.last_flow_info = info
        self.flow_vectors_used += info.vectors_used
        velocity = None
        if info.used[CENTRE_REGION]:
            state = ekf.state
            R_WC = record.model.R_WB @ self._R_BC
            xy = result.xy_px[CENTRE_REGION]
            # The depth where the point is, on the flat ground through the centre region's depth.
            n_C = R_WC[2]
            down_at = max(n_C[0] * self.camera.beta * xy[0] + n_C[1] * self.camera.beta * xy[1] + n_C[2], 0.2)
            centre_depth = float(state[DEPTHS][CENTRE_REGION])
            depth = centre_depth * float(record.model.ray_down[CENTRE_REGION]) / down_at
            velocity = SfmEkf.tilt_corrected(
                self.odometer.centre_flow_velocity_W(
                    result.trans_flow_pxps[CENTRE_REGION],
                    depth,
                    R_WC,
                    float((self._R_CB @ state[VELOCITY])[2]),
                    xy,
                ),
                state,
            )
        self.odometer.add_centre_flow(self._ekf_time_us(), velocity)

    def _propagate_output(self, record: _ImuRecord) -> None:
        """Carry the latest output on to the new IMU sample (the state alone, linear and cheap)."""
        outputs = self._outputs
        if not outputs.times or outputs.times[-1] != record.prev_time_us:
            return
        x = outputs.state(-1)
        dt_s = (record.time_us - record.prev_time_us) / US_PER_S
        x_next = SfmEkf.propagate_state(x, record.model, dt_s)
        np.maximum(x_next[DEPTHS], self.params.ekf.min_depth_m, out=x_next[DEPTHS])
        step = SfmEkf.velocity_W_mps(0.5 * (x + x_next), record.model.R_WB)[:2]
        step *= dt_s
        step += outputs.position(-1)
        outputs.append(record.time_us, x_next, step)

    def _correct_output(self) -> None:
        """Bring the output predictor in line with the EKF at its horizon: the EKF's correction of the
        output at the horizon's time is added to every later output (PX4 EKF2's output predictor; the
        model is linear in the state but for second-order terms over the 0.15 s it spans). Without
        an output at the horizon's time (after an initialisation) it is rebuilt from the EKF."""
        ekf = self.ekf
        outputs = self._outputs
        i = outputs.index(self._ekf_time_us())
        if i is None:
            self._reseed_output()
            return
        outputs.drop_first(i)
        error = ekf.state_view - outputs.state(0)
        position_error = self.odometer.position_ekf_ne_m - outputs.position(0)
        outputs.correct(error, position_error, DEPTHS, self.params.ekf.min_depth_m)

    def _reseed_output(self) -> None:
        horizon_us = self._ekf_time_us()
        self._outputs.reset(horizon_us, self.ekf.state_view, self.odometer.position_ekf_ne_m)
        start = bisect.bisect_right(self._record_times, horizon_us)
        for record in self._records[start:]:
            if record.prev_time_us != self._outputs.times[-1]:
                # The first sample after the horizon covers it partly: a shorter first step.
                record = _ImuRecord(record.time_us, self._outputs.times[-1], record.model, record.rates)
            self._propagate_output(record)

    def _carried_forward(self) -> _Output | None:
        """The latest output of the output predictor."""
        if not self.ekf.initialised or not self._records or not self._outputs.times:
            return None
        last = self._records[-1].model
        outputs = self._outputs
        return _Output(
            outputs.times[-1],
            outputs.state(-1),
            outputs.position(-1),
            last.R_WB,
            last.rates_B_radps,
            last.ray_down,
        )

    def _body_height_m(self, output: _Output) -> float:
        """The body origin's height above the flat ground [m] of the output (the camera's, less the
        lever arm's share)."""
        height = self.ekf.camera_height_of(output.ray_down, output.state)
        if self.ekf.has_lever_arm:
            height -= float(output.R_WB[2] @ self.ekf.t_B_m)
        return height

    def _prune(self, now_us: int) -> None:
        """Drop the IMU samples no longer needed: older than the history and than the horizon."""
        keep_after = now_us - self._history_us
        ekf_time_us = self.ekf.time_us
        if ekf_time_us is not None:
            keep_after = min(keep_after, ekf_time_us)
        i = bisect.bisect_left(self._record_times, keep_after)
        # Keep the sample covering keep_after.
        i = max(0, i - 1)
        if i > 0:
            del self._records[:i]
            del self._record_times[:i]
