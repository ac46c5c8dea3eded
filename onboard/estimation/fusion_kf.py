"""Fusion of the optic flow and the gyro rates: the second of the paper's nested filters (section 4.2).

The measured flow at image point i is the sum of a translational part, which depends on the depth and
the velocity, and a rotational part, which depends only on the angular velocity (eq. 14):

    flow_i = trans_i + M_rot(x_i, y_i) Omega_C

A linear Kalman filter with the state

    X^r = (Omega_C (3) [rad/s], trans_1x, trans_1y, ..., trans_9x, trans_9y (18) [px/s])

and the measurements Y^r = (flow_1, ..., flow_9, gyro rates), Y^r = H^r X^r + n^r (eq. 15), separates
the two: the gyro pins Omega, and the flow minus the rotational flow gives each translational part,
with a covariance that carries the flow noise and the rate uncertainty (the rate error is common to
all vectors, so the translational parts come out correlated). The dynamics are the identity plus noise,
as the paper chooses; the noise is what the translational flow can change by between two flow fields.

A vector the ground marked invalid or of too low quality is left out of the update (its two rows of
H^r are dropped), never fed in as a zero: its state is then only predicted, and the result says it
was not measured, so the SFM EKF does not use it.

Everything here is in the camera frame (protocol.camera: X right, Y down the image, Z along the
optical axis); the caller rotates the body rates into it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dposv

from protocol.camera import N_REGIONS
from protocol.conventions import US_PER_S

#: State size: Omega_C (3) and the 9 translational flow vectors (18).
N_STATE = 3 + 2 * N_REGIONS
_RATE = slice(0, 3)
_TRANS = slice(3, N_STATE)


@dataclass(frozen=True)
class FusionKfParams:
    """Process noise and start-up of the fusion KF.

    Attributes:
        rate_random_walk_radps_per_rts: how fast Omega may change between flow fields
            [rad/s/sqrt(s)]. A small quadrotor's angular accelerations reach 10 rad/s^2 in manoeuvres;
            10 rad/s/sqrt(s) lets Omega move by 3 rad/s in 0.1 s (1 sigma), so the gyro measurement,
            not the prediction, sets Omega at every step.
        trans_flow_random_walk_pxps_per_rts: how fast a translational flow may change [px/s/sqrt(s)].
            It is -V / (beta Z) at the image centre: a 1 m/s^2 acceleration at 1 m depth changes it
            by 300 px/s per second, a 0.5 m/s climb at 0.5 m changes the divergent flow at the region
            corners by a similar amount. 300 px/s/sqrt(s) (95 px/s in 0.1 s, 1 sigma) keeps the prior
            weak against a flow measurement good to a few px/s, so each output is essentially the
            current measurement and successive outputs are nearly uncorrelated, as the SFM EKF that
            reads them assumes.
        initial_rate_sigma_radps: std of Omega before the first update [rad/s].
        initial_trans_flow_sigma_pxps: std of each translational flow before the first update [px/s]
            (larger than any flow the ground can measure: 45 px per 40 ms frame is 1125 px/s).
    """

    rate_random_walk_radps_per_rts: float = 10.0
    trans_flow_random_walk_pxps_per_rts: float = 300.0
    initial_rate_sigma_radps: float = 3.0
    initial_trans_flow_sigma_pxps: float = 2000.0

    def __post_init__(self) -> None:
        for name in (
            "rate_random_walk_radps_per_rts",
            "trans_flow_random_walk_pxps_per_rts",
            "initial_rate_sigma_radps",
            "initial_trans_flow_sigma_pxps",
        ):
            value = getattr(self, name)
            if not (value > 0.0 and math.isfinite(value)):
                raise ValueError(f"{name} must be positive and finite, got {value}")


@dataclass(frozen=True, eq=False)
class FusionResult:
    """The translational flow of one flow field, for the SFM EKF.

    Attributes:
        time_us: time the estimate holds for [us] (the middle of the flow field's frame interval).
        xy_px: (9, 2) image points the flows are at [px] (centred coordinates, camera frame).
        trans_flow_pxps: (9, 2) estimated translational flow [px/s].
        trans_cov_pxps2: (18, 18) covariance of ``trans_flow_pxps.ravel()`` [(px/s)^2].
        measured: (9,) True where the vector was measured in this update; the others are only
            predicted and carry no new information.
        rates_C_radps: (3,) estimated angular velocity, camera frame [rad/s].
    """

    time_us: int
    xy_px: np.ndarray
    trans_flow_pxps: np.ndarray
    trans_cov_pxps2: np.ndarray
    measured: np.ndarray
    rates_C_radps: np.ndarray

    @property
    def vectors_measured(self) -> int:
        return int(np.count_nonzero(self.measured))


class FusionKF:
    """The linear KF of eq. 15 (module docstring).

    After each :meth:`update` the filter keeps, for logging and tests: ``x_prior`` (21,) and ``P_prior``
    (21, 21) (after the prediction), ``innovation`` (m,), ``innovation_cov`` (m, m), ``gain`` (21, m) and
    ``measurement_rows`` (m,) (the indices of Y^r used, flows first then the 3 rates), where m is the
    number of measurements used. The rotational rows of H^r are eq. 14's (the same as
    protocol.camera.rotational_flow_matrices, written out here as this runs at every flow field).

    Args:
        beta_per_px: inverse focal length beta = 1/f [1/px] (eq. 13).
        params: process noise and start-up.
    """

    def __init__(self, beta_per_px: float, params: FusionKfParams | None = None) -> None:
        if not (beta_per_px > 0.0 and math.isfinite(beta_per_px)):
            raise ValueError(f"beta_per_px must be positive and finite, got {beta_per_px}")
        self.beta = float(beta_per_px)
        self.params = params if params is not None else FusionKfParams()
        p = self.params
        self._q_diag = np.array(
            [p.rate_random_walk_radps_per_rts**2] * 3 + [p.trans_flow_random_walk_pxps_per_rts**2] * 18
        )
        self._P0_diag = np.array(
            [p.initial_rate_sigma_radps**2] * 3 + [p.initial_trans_flow_sigma_pxps**2] * 18
        )
        self._diagonal = np.diag_indices(N_STATE)
        self._focal_px = 1.0 / self.beta
        # H^r with all 9 vectors: the identity on the translational flows and the rates; the
        # rotational blocks (eq. 14) are written at each update for the vectors' positions.
        self._H = np.zeros((N_STATE, N_STATE))
        self._H[0:18, _TRANS] = np.eye(18)
        self._H[18:, _RATE] = np.eye(3)
        self._all_rows = np.arange(N_STATE)
        self._rate_rows = np.arange(18, N_STATE)
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next update starts from the initial covariance."""
        self._x = np.zeros(N_STATE)
        self._P = np.diag(self._P0_diag)
        self._time_us: int | None = None
        self.x_prior = self._x.copy()
        self.P_prior = self._P.copy()
        self.innovation = np.zeros(0)
        self.innovation_cov = np.zeros((0, 0))
        self.gain = np.zeros((N_STATE, 0))
        self.measurement_rows = np.zeros(0, dtype=int)
        self.updates = 0

    @property
    def time_us(self) -> int | None:
        """Time of the latest update [us], None before the first."""
        return self._time_us

    @property
    def state(self) -> np.ndarray:
        """(21,) the state X^r (a copy)."""
        return self._x.copy()

    @property
    def covariance(self) -> np.ndarray:
        """(21, 21) its covariance (a copy)."""
        return self._P.copy()

    def update(
        self,
        time_us: int,
        xy_px: np.ndarray,
        flow_pxps: np.ndarray,
        flow_sigma_pxps: np.ndarray,
        measured: np.ndarray,
        rates_C_radps: np.ndarray,
        rate_sigma_radps: float,
    ) -> FusionResult:
        """Predict to ``time_us`` and update with one flow field and the gyro rates over its interval.

        Args:
            time_us: time the flow field holds for [us] (the middle of its frame interval); not
                earlier than the previous update's.
            xy_px: (9, 2) image points of the flow vectors [px].
            flow_pxps: (9, 2) measured flow [px/s]; rows where ``measured`` is False are ignored
                (NaN allowed there).
            flow_sigma_pxps: (9,) std of each component of each measured flow vector [px/s].
            measured: (9,) which vectors to use.
            rates_C_radps: (3,) gyro rates over the flow interval, camera frame [rad/s].
            rate_sigma_radps: std of each rate component [rad/s].
        """
        time_us = int(time_us)
        if self._time_us is not None and time_us < self._time_us:
            raise ValueError(f"update time_us={time_us} is earlier than the filter's {self._time_us}")
        measured = np.asarray(measured, dtype=bool)
        xy = np.asarray(xy_px, dtype=float)
        flow = np.asarray(flow_pxps, dtype=float)
        if xy.shape != (N_REGIONS, 2) or flow.shape != (N_REGIONS, 2) or measured.shape != (N_REGIONS,):
            raise ValueError("xy_px and flow_pxps must be (9, 2) and measured (9,)")
        if not (rate_sigma_radps > 0.0 and math.isfinite(rate_sigma_radps)):
            raise ValueError(f"rate_sigma_radps must be positive and finite, got {rate_sigma_radps}")
        sigma = np.asarray(flow_sigma_pxps, dtype=float)

        # Prediction: X_k+1 = X_k + w_k (identity dynamics, section 4.2).
        if self._time_us is not None:
            dt_s = (time_us - self._time_us) / US_PER_S
            self._P = self._P.copy()
            self._P.flat[:: N_STATE + 1] += self._q_diag * dt_s
        self._time_us = time_us
        self.x_prior = self._x
        self.P_prior = self._P

        # Measurement (eq. 15): H^r for all 9 vectors and the rates, then the rows of those used.
        H = self._H
        x, y = xy[:, 0], xy[:, 1]
        bx, by = self.beta * x, self.beta * y
        H[0:18:2, 0] = bx * y
        H[0:18:2, 1] = -(self._focal_px + bx * x)
        H[0:18:2, 2] = y
        H[1:18:2, 0] = self._focal_px + by * y
        H[1:18:2, 1] = -bx * y
        H[1:18:2, 2] = -x
        Y = np.empty(N_STATE)
        Y[:18] = flow.ravel()
        Y[18:] = rates_C_radps
        r_diag = np.empty(N_STATE)
        variance = sigma * sigma
        r_diag[0:18:2] = variance
        r_diag[1:18:2] = variance
        r_diag[18:] = rate_sigma_radps**2
        if measured.all():
            rows = self._all_rows
        else:
            rows = np.concatenate(
                [(2 * np.flatnonzero(measured)[:, None] + np.arange(2)).ravel(), self._rate_rows]
            )
            H = H[rows]
            Y = Y[rows]
            r_diag = r_diag[rows]
        if not (math.isfinite(float(Y @ r_diag)) and r_diag.min() > 0.0):
            raise ValueError("measured flows, their sigmas and the rates must be finite (sigmas positive)")

        HP = H @ self._P
        S = HP @ H.T
        S.flat[:: rows.size + 1] += r_diag
        nu = Y - H @ self._x
        _, solved, info = dposv(S, HP, lower=1)
        if info != 0:
            raise np.linalg.LinAlgError("fusion KF innovation covariance is not positive definite")
        K = solved.T  # K = P H^T S^-1 (S and P symmetric)
        self._x = self._x + K @ nu
        # P = P - K H P, symmetrised. The gain is the optimal one and every step has the three gyro
        # rows, so this 21-state filter stays well conditioned; the SFM EKF uses the Joseph form.
        P = self._P - K @ HP
        P += P.T
        P *= 0.5
        self._P = P

        self.innovation = nu
        self.innovation_cov = S
        self.gain = K
        self.measurement_rows = rows
        self.updates += 1
        # Views, not copies: the state and covariance are replaced at each update, never changed.
        return FusionResult(
            time_us=time_us,
            xy_px=xy,
            trans_flow_pxps=self._x[_TRANS].reshape(N_REGIONS, 2),
            trans_cov_pxps2=self._P[_TRANS, _TRANS],
            measured=measured.copy(),
            rates_C_radps=self._x[_RATE],
        )
