"""The whole optic-flow filter of the paper's Fig. 3: prediction, measurement and the vector Kalman filter.

:class:`PredictiveFlow` takes frame pairs with their times and the vehicle's predictions, and returns
a :class:`FlowField`: the flow with the filter's diagnostics, which :meth:`FlowField.message` turns
into the OFNAV_FLOW_FIELD sent to the vehicle (:class:`protocol.mavlink.messages.FlowFieldMessage`,
whose docstring says what the message means: times, positions, displacements, NaN and flags).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ground.flow.measurement import Measurement, MeasureParams, measure
from ground.flow.prediction import PredictionParams, predict_search_centres
from ground.flow.vector_kf import VectorKalmanFilter, VectorKalmanParams
from protocol.camera import CameraModel, rotational_flow_matrices
from protocol.mavlink.messages import FlowFieldMessage, FlowFlags, FlowPredictionMessage, PredictionMode

#: The largest search radius OFNAV_FLOW_FIELD carries (uint8) [px].
_MAX_WIRE_RADIUS_PX = 255


@dataclass(frozen=True)
class FlowParams:
    """Settings of the whole optic-flow filter."""

    measure: MeasureParams = field(default_factory=MeasureParams)
    prediction: PredictionParams = field(default_factory=PredictionParams)
    kalman: VectorKalmanParams = field(default_factory=VectorKalmanParams)


@dataclass(frozen=True, eq=False)
class FlowField:
    """The optic flow at N points between two frames, with the filter's diagnostics; for the 9 regions,
    :meth:`message` is its OFNAV_FLOW_FIELD (the fields it shares with it mean the same).

    Attributes:
        time_us, time_prev_us: times of the newer and the older frame [us].
        positions_px: (N, 2) positions in the newer frame, centred image coordinates [px].
        flow_pxps: (N, 2) filtered flow [px/s]; NaN where not valid.
        measured_flow_pxps: (N, 2) the measurement d_m / dt before the filter [px/s].
        predicted_px: (N, 2) the displacement the search was centred on [px].
        quality: (N,) uint8, 0 (none) to 255 (best).
        flags: (N,) uint8, :class:`FlowFlags`.
        search_radius_px: (N,) int, final block-matching radius [px].
        valid: (N,) the vector may be used.
        prediction_mode: how the search centres were predicted.
        measurement: the raw measurement (SAD, texture, residual, ...).
    """

    time_us: int
    time_prev_us: int
    positions_px: np.ndarray
    flow_pxps: np.ndarray
    measured_flow_pxps: np.ndarray
    predicted_px: np.ndarray
    quality: np.ndarray
    flags: np.ndarray
    search_radius_px: np.ndarray
    valid: np.ndarray
    prediction_mode: PredictionMode
    measurement: Measurement

    @property
    def dt_s(self) -> float:
        """The frame interval [s]."""
        return (self.time_us - self.time_prev_us) / 1e6

    @property
    def displacement_px(self) -> np.ndarray:
        """(N, 2) filtered displacement over the interval [px] (NaN where not valid)."""
        return self.flow_pxps * self.dt_s

    def message(self, seq: int) -> FlowFieldMessage:
        """This field as OFNAV_FLOW_FIELD number ``seq`` (taken modulo 2^32); ValueError unless it has
        the 9 regions' vectors. Search radii above 255 px are sent as 255."""
        return FlowFieldMessage(
            time_us=self.time_us,
            time_prev_us=self.time_prev_us,
            seq=seq & 0xFFFFFFFF,
            positions_px=self.positions_px,
            flow_pxps=self.flow_pxps,
            quality=self.quality,
            flags=self.flags,
            search_radius_px=np.minimum(self.search_radius_px, _MAX_WIRE_RADIUS_PX),
            prediction_mode=self.prediction_mode,
        )


class PredictiveFlow:
    """The prediction-based optic flow with adaptive patch and vector Kalman filter (section 3).

    Feed it the vehicle's predictions as they come (:meth:`on_prediction`) and each frame pair
    (:meth:`process`). Pairs are expected in time order; the Kalman filter carries the flow from one
    pair to the next.

    Args:
        camera: the camera (focal length, mounting for the prediction).
        params: settings.
        points_xy: (N, 2) measurement positions, centred image coordinates [px]; default the 9
            region centres (the ones the vehicle predicts depths for).
    """

    def __init__(
        self,
        camera: CameraModel | None = None,
        params: FlowParams | None = None,
        points_xy: np.ndarray | None = None,
    ) -> None:
        self.camera = camera if camera is not None else CameraModel()
        self.params = params if params is not None else FlowParams()
        points = self.camera.region_centres_xy() if points_xy is None else np.asarray(points_xy, dtype=float)
        if points.ndim != 2 or points.shape[1] != 2 or not np.all(np.isfinite(points)):
            raise ValueError(f"points_xy must be finite (N, 2), got shape {points.shape}")
        self.points_xy = points
        self.kalman = VectorKalmanFilter(points.shape[0], self.params.kalman)
        self.prediction: FlowPredictionMessage | None = None
        self._last_rotational_pxps = np.zeros((points.shape[0], 2))
        self._last_rates_known = False

    def on_prediction(self, prediction: FlowPredictionMessage) -> bool:
        """Keep the vehicle's latest prediction; False (ignored) for one older than the one held."""
        if self.prediction is not None and prediction.time_us < self.prediction.time_us:
            return False
        self.prediction = prediction
        return True

    def reset(self) -> None:
        """Forget the tracks (e.g. after a gap in the video)."""
        self.kalman.reset()
        self._last_rotational_pxps = np.zeros_like(self._last_rotational_pxps)
        self._last_rates_known = False

    def process(
        self,
        prev: np.ndarray,
        time_prev_us: int,
        curr: np.ndarray,
        time_us: int,
        predicted_px: np.ndarray | None = None,
        gyro_C_radps: np.ndarray | None = None,
    ) -> FlowField:
        """The flow field between ``prev`` (at ``time_prev_us``) and ``curr`` (at ``time_us``).

        Args:
            prev, curr: (H, W) uint8 grey frames.
            predicted_px: (N, 2) a predicted displacement to centre the search on instead of the
                vehicle's prediction (benchmarks, replays); reported as FULL.
            gyro_C_radps: (3,) camera angular rate for the adaptive patch with ``predicted_px``.

        Raises:
            ValueError: frames that are not 2-D uint8 of one size, or times not increasing.
        """
        time_prev_us, time_us = int(time_prev_us), int(time_us)
        if time_us <= time_prev_us:
            raise ValueError(
                f"the newer frame's time {time_us} us is not after the older's {time_prev_us} us"
            )
        p = self.params.prediction
        dt_s = (time_us - time_prev_us) / 1e6
        n = self.points_xy.shape[0]
        if predicted_px is not None:
            mode = PredictionMode.FULL
            vehicle_px = np.asarray(predicted_px, dtype=float)
            omega_C = None if gyro_C_radps is None else np.asarray(gyro_C_radps, dtype=float)
            rotational = (
                np.zeros((n, 2))
                if omega_C is None
                else rotational_flow_matrices(self.points_xy, self.camera.beta) @ omega_C
            )
        else:
            centres = predict_search_centres(
                self.camera, self.points_xy, self.prediction, time_prev_us, time_us, p
            )
            mode, vehicle_px = centres.mode, centres.displacement_px
            omega_C, rotational = centres.omega_C_radps, centres.rotational_pxps
        mid_us = (time_prev_us + time_us) // 2
        rates_known = omega_C is not None
        # The change of the rotational flow since the last pair is known from the rates of both.
        control = rotational - self._last_rotational_pxps if rates_known and self._last_rates_known else None
        x_kf, _, tracking = self.kalman.predict(mid_us, control)
        track = tracking[:, None]
        if mode is PredictionMode.FULL:
            search_px = vehicle_px
            radius = np.full(n, p.radius_full_px)
        elif mode is PredictionMode.ROTATION:
            # The rates give the rotational flow now, the track the rest: the last flow, moved on by
            # the change of the rotational flow (the control input) when the last rates are known.
            rest = x_kf - (self._last_rotational_pxps if control is None else rotational)
            search_px = np.where(track, vehicle_px + rest * dt_s, vehicle_px)
            radius = np.where(tracking, p.radius_tracked_px, p.radius_rotation_px)
        else:
            search_px = np.where(track, x_kf * dt_s, 0.0)
            radius = np.where(tracking, p.radius_tracked_px, p.radius_none_px)
        m = measure(
            prev,
            curr,
            self.points_xy,
            search_px,
            omega_C,
            dt_s if omega_C is not None else None,
            search_radius_px=radius,
            camera=self.camera,
            params=self.params.measure,
        )
        measured = m.displacement_px / dt_s
        R = self.kalman.measurement_covariance(m.covariance_px2, dt_s)
        accepted, gated = self.kalman.update(mid_us, measured, R, m.valid, control)
        valid = m.valid & accepted
        flow = np.where(valid[:, None], self.kalman.x_pxps, np.nan)
        self._last_rotational_pxps = rotational
        self._last_rates_known = rates_known
        flags = np.where(valid, FlowFlags.VALID, 0)
        flags |= np.where(m.out_of_image, FlowFlags.OUT_OF_IMAGE, 0)
        flags |= np.where(m.low_texture, FlowFlags.LOW_TEXTURE, 0)
        flags |= np.where(m.search_enlarged, FlowFlags.SEARCH_ENLARGED, 0)
        flags |= np.where(gated, FlowFlags.GATED, 0)
        flags |= np.where(~m.converged & ~m.out_of_image, FlowFlags.LK_NOT_CONVERGED, 0)
        quality = np.where(gated, 0.0, m.quality)
        return FlowField(
            time_us=time_us,
            time_prev_us=time_prev_us,
            positions_px=m.positions_px,
            flow_pxps=flow,
            measured_flow_pxps=measured,
            predicted_px=search_px,
            quality=np.rint(quality * 255.0).astype(np.uint8),
            flags=flags.astype(np.uint8),
            search_radius_px=m.search_radius_px,
            valid=valid,
            prediction_mode=mode,
            measurement=m,
        )
