"""Search-centre prediction (paper section 3.1): eq. 1 with the image motion model of eq. 14.

The vehicle sends, in OFNAV_FLOW_PREDICTION (:class:`protocol.mavlink.messages.FlowPredictionMessage`),
its gyro rates, its predicted velocity and the predicted depth of each region. Over a frame interval
dt the image point x_i then moves by

    d_pred,i = ( A_trans(x_i, Z_i) V_C + A_rot(x_i) Omega_C ) dt                 (eq. 14, times dt)

and the search for the point seen at X in the newer frame is centred on X - d_pred in the older one
(eq. 1, X_pred = X_1 + d_pred, written from the newer frame: see :mod:`ground.flow.measurement`). The flow
of eq. 14 is evaluated at the point's position in the newer frame: over a 0.1 s interval the flow
along the path differs from it by a fraction of a pixel (second order in the motion), far inside the
search radius.

Without a usable prediction the search falls back, and widens (:class:`PredictionParams`):

- FULL: a recent prediction with ``valid`` set: gyro rates, velocity and depths (the message's
  checks make them finite, the depths positive).
- ROTATION: a recent prediction without ``valid`` (the vehicle's estimator is not initialised, e.g.
  on the ground before take-off, or not healthy): the rotational flow of the rates alone.
- NONE: no prediction, or only one too far in time from the frame pair (start-up, link trouble).

In ROTATION and NONE, :class:`ground.flow.pipeline.PredictiveFlow` adds what the per-vector Kalman
filter (eq. 12) predicts for the rest of the flow where it is tracking: the paper's own remark that
the filter's prediction reduces the search area (end of section 3.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocol.camera import N_REGIONS, CameraModel, rotational_flow_matrices
from protocol.mavlink.messages import FlowPredictionMessage, PredictionMode


@dataclass(frozen=True)
class PredictionParams:
    """How old a prediction may be, and the block-matching search radius of each mode.

    Attributes:
        max_age_s: a prediction is used only if its time is within this of the frame pair's middle.
            The vehicle sends one per flow update (10 Hz) and the radio adds tens of milliseconds, so
            a good link always has one within 0.1 s; 0.25 s tolerates one lost message. Older rates
            are worse than none: a rotorcraft's rates change by tenths of rad/s within 0.1 s.
        radius_full_px: the paper's r = 3 (section 3.1: enough for displacements above 25 px/frame
            once the search is centred on the prediction).
        radius_tracked_px: radius when the per-vector Kalman filter predicts the part of the flow the
            vehicle did not: its prediction is the last flow, off by the change over one pair
            (a few pixels when the vehicle accelerates).
        radius_rotation_px: radius with the rotational flow only and no track: the translational
            flow of a hovering or slowly flying rotorcraft (< 0.5 m/s at 1.5 m: < 10 px per 0.1 s).
        radius_none_px: radius without any prediction; the progressive enlargement of the block
            matching (:mod:`ground.flow.block_matching`) goes on from there when the match is poor.
    """

    max_age_s: float = 0.25
    radius_full_px: int = 3
    radius_tracked_px: int = 4
    radius_rotation_px: int = 10
    radius_none_px: int = 12

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_age_s) and self.max_age_s > 0):
            raise ValueError(f"max_age_s must be positive, got {self.max_age_s}")
        radii = (self.radius_full_px, self.radius_tracked_px, self.radius_rotation_px, self.radius_none_px)
        if any(int(r) != r or r < 1 for r in radii):
            raise ValueError(f"search radii must be integers >= 1, got {radii}")


def camera_motion_C(camera: CameraModel, prediction: FlowPredictionMessage) -> tuple[np.ndarray, np.ndarray]:
    """(V_C, Omega_C): the camera's velocity [m/s] and angular rate [rad/s] in camera axes.

    The camera at t_B_m from the centre of mass moves at V_B + Omega_B x t_B; both rotate into the
    camera frame with R_CB = R_BC^T.
    """
    R_CB = camera.R_BC.T
    omega_B = prediction.gyro_frd_radps
    V_B = prediction.velocity_frd_mps + np.cross(omega_B, camera.t_B_m)
    return R_CB @ V_B, R_CB @ omega_B


def rotational_displacement_px(
    camera: CameraModel, points_xy: np.ndarray, omega_C: np.ndarray, dt_s: float
) -> np.ndarray:
    """The rotational part of eq. 14 over ``dt_s``: (N, 2) [px] at image points (N, 2) [px]."""
    flow_pxps: np.ndarray = rotational_flow_matrices(points_xy, camera.beta) @ np.asarray(
        omega_C, dtype=float
    )
    return flow_pxps * dt_s


def predicted_displacement_px(
    camera: CameraModel,
    points_xy: np.ndarray,
    dt_s: float,
    omega_C: np.ndarray,
    V_C: np.ndarray,
    depth_m: np.ndarray,
) -> np.ndarray:
    """d_pred of eq. 1: the flow of eq. 14 at the points (N, 2) [px] times the interval ``dt_s``.

    Args:
        points_xy: (N, 2) centred image coordinates in the newer frame [px].
        dt_s: the frame interval [s].
        omega_C, V_C: (3,) camera angular rate [rad/s] and velocity [m/s], camera axes.
        depth_m: (N,) predicted depths along the optical axis [m].

    Returns:
        (N, 2) displacement from the older frame to the newer one [px].
    """
    return camera.image_motion(points_xy, depth_m, V_C, omega_C) * dt_s


@dataclass(frozen=True, eq=False)
class SearchCentres:
    """The vehicle-based part of the search-centre prediction for one frame pair.

    Attributes:
        mode: which fallback was used.
        displacement_px: (N, 2) predicted displacement from the vehicle's data [px] (zero in NONE).
        rotational_pxps: (N, 2) the rotational flow of the rates [px/s] (zero in NONE).
        omega_C_radps: (3,) camera angular rate used for the adaptive patch, None in NONE.
        age_s: time from the prediction to the pair's middle [s] (NaN without one).
    """

    mode: PredictionMode
    displacement_px: np.ndarray
    rotational_pxps: np.ndarray
    omega_C_radps: np.ndarray | None
    age_s: float


def predict_search_centres(
    camera: CameraModel,
    points_xy: np.ndarray,
    prediction: FlowPredictionMessage | None,
    time_prev_us: int,
    time_us: int,
    params: PredictionParams,
) -> SearchCentres:
    """Eq. 1 for a frame pair (older frame at ``time_prev_us``, newer at ``time_us``), with fallbacks.

    Args:
        points_xy: (9, 2) the region positions in the newer frame [px] (the depths are per region).
        prediction: the vehicle's latest prediction, or None.
    """
    points_xy = np.asarray(points_xy, dtype=float)
    n = points_xy.shape[0]
    dt_s = (time_us - time_prev_us) / 1e6
    zeros = np.zeros((n, 2))
    if prediction is None:
        return SearchCentres(PredictionMode.NONE, zeros, zeros, None, math.nan)
    age_s = abs((time_prev_us + time_us) / 2.0 - prediction.time_us) / 1e6
    if age_s > params.max_age_s:
        return SearchCentres(PredictionMode.NONE, zeros, zeros.copy(), None, age_s)
    V_C, omega_C = camera_motion_C(camera, prediction)
    rotational_pxps = rotational_flow_matrices(points_xy, camera.beta) @ omega_C
    if prediction.valid and n == N_REGIONS:
        displacement = predicted_displacement_px(camera, points_xy, dt_s, omega_C, V_C, prediction.depth_m)
        return SearchCentres(PredictionMode.FULL, displacement, rotational_pxps, omega_C, age_s)
    return SearchCentres(PredictionMode.ROTATION, rotational_pxps * dt_s, rotational_pxps, omega_C, age_s)
