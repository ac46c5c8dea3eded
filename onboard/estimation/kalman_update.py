"""The measurement update every onboard Kalman filter shares: the Joseph-form covariance, and what an
update leaves behind for logs and tests (:class:`UpdateInfo`).

The paper's EKF equations (section 4.3, after eq. 20) update the covariance in Joseph form,

    P_est = (I - K C) P_pred (I - K C)^T + K Sigma_nu K^T,

which stays symmetric positive semi-definite under rounding and holds for any gain K, not only the
optimal one: the AHRS restricts its magnetometer gain to the heading, and the SFM EKF's iterated update
ends on a gain computed at another linearisation point. :func:`joseph_update` is that line, for the
AHRS, the barometric height filter and the SFM EKF alike.

After each update a filter keeps an :class:`UpdateInfo` (filterpy's habit: the prior, the innovation,
its covariance and the gain), so that the normalised innovation squared (NIS) and, against a truth, the
normalised estimation error squared (NEES) can be logged and tested the same way for every filter.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt


@functools.lru_cache(maxsize=8)
def _identity(n: int) -> np.ndarray:
    identity = np.eye(n)
    identity.flags.writeable = False
    return identity


def joseph_update(
    P: npt.NDArray[np.float64],
    K: npt.NDArray[np.float64],
    H: npt.NDArray[np.float64],
    R: npt.NDArray[np.float64] | float,
) -> npt.NDArray[np.float64]:
    """The covariance after a measurement update with the gain K, in Joseph form, symmetrised.

    Args:
        P: (n, n) the prior covariance (not changed).
        K: (n, m) the gain, or (n,) for a scalar measurement.
        H: (m, n) the measurement Jacobian (the paper's C), or (n,) for a scalar measurement.
        R: (m, m) the measurement noise covariance (the paper's Sigma_nu), or a float for a scalar
            measurement.

    Returns:
        (n, n) a new array, P = (I - K H) P (I - K H)^T + K R K^T.

    A scalar measurement takes the same form multiplied out, P - k a^T - a k^T + (h^T P h + r) k k^T
    with a = P h, which needs no n x n products (the barometer updates at 50 Hz).
    """
    # np.dot rather than @: the same BLAS products, without matmul's dispatch (about 1 us a call on
    # these 6x6 to 18x16 matrices, several a step of every filter).
    if K.ndim == 1:
        a = np.dot(P, H)
        return joseph_update_scalar(P, K, a, float(np.dot(H, a)) + float(R))
    # P = (I - KH) P (I - KH)^T + K R K^T: valid for any gain, and numerically stable.
    I_KH = _identity(P.shape[0]) - np.dot(K, H)
    P_new: npt.NDArray[np.float64] = np.dot(np.dot(I_KH, P), I_KH.T)
    P_new += np.dot(np.dot(K, np.asarray(R)), K.T)
    # Symmetrised, 0.5 (P + P^T); the copy: numpy buffers an operand that overlaps the output (3 us).
    P_new += P_new.T.copy()
    P_new *= 0.5
    return P_new


def joseph_update_scalar(
    P: npt.NDArray[np.float64], k: npt.NDArray[np.float64], a: npt.NDArray[np.float64], s: float
) -> npt.NDArray[np.float64]:
    """:func:`joseph_update` of a scalar measurement from the products its filter has already made:
    the gain k (n,), a = P h (n,) and s = h^T P h + r.

    Returns (n, n), P - k a^T - a k^T + s k k^T: (I - k h^T) P (I - k h^T)^T + r k k^T multiplied out,
    symmetric by construction.
    """
    ka = k[:, None] * a
    P_new = P - ka
    P_new -= ka.T
    P_new += (s * k)[:, None] * k
    return P_new


def _no_rows() -> np.ndarray:
    return np.zeros(0)


def _no_rows_2d() -> np.ndarray:
    return np.zeros((0, 0))


@dataclass
class UpdateInfo:
    """What one measurement update did (filterpy's prior, innovation, innovation covariance and gain).

    Arrays are kept by reference: the filters replace their state and covariance at each step rather
    than change them, so the prior stays as it was.

    Attributes:
        time_us: the measurement's time [us].
        x_prior: (n,) the state before the update (for an error-state filter, the AHRS: its error
            state, zero by construction).
        P_prior: (n, n) the covariance the update started from (inflated when the gate gave way).
        innovation: (m,) y - h(x_prior) of what was used, or of what the gate judged when nothing was.
        innovation_cov: (m, m) its covariance S = H P H^T + R.
        gain: (n, m) K; empty when the measurement was not used.
        nis: the normalised innovation squared, innovation^T S^-1 innovation (m dof); NaN when the
            update did not get that far.
        accepted: True when the measurement changed the state.
        forced: True when the gate had rejected everything for its timeout and gave way
            (:class:`onboard.estimation.give_way_gate.GiveWayGate`).
    """

    time_us: int
    x_prior: np.ndarray
    P_prior: np.ndarray
    innovation: np.ndarray = field(default_factory=_no_rows)
    innovation_cov: np.ndarray = field(default_factory=_no_rows_2d)
    gain: np.ndarray = field(default_factory=_no_rows_2d)
    nis: float = math.nan
    accepted: bool = False
    forced: bool = False

    @classmethod
    def of_scalar(
        cls,
        time_us: int,
        x_prior: np.ndarray,
        P_prior: np.ndarray,
        innovation: float,
        innovation_var: float,
        nis: float,
        gain: np.ndarray | None = None,
        forced: bool = False,
    ) -> UpdateInfo:
        """The info of a scalar measurement: its innovation as (1,), its variance as (1, 1) and its
        gain, (n,) or (n, 1), as (n, 1); accepted when it has a gain (None: the gate rejected it)."""
        return cls(
            time_us,
            x_prior,
            P_prior,
            np.array([innovation]),
            np.array([[innovation_var]]),
            _no_rows_2d() if gain is None else gain.reshape(-1, 1),
            nis,
            accepted=gain is not None,
            forced=forced,
        )

    @property
    def dof(self) -> int:
        """The innovation's dimension m, the NIS's degrees of freedom."""
        return int(self.innovation.shape[0])
