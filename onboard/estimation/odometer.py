"""The visual odometer: horizontal position without GPS (paper section 5.2), from two sources.

- ``flow``: the paper's. "The MAV horizontal position is estimated by integrating the optic flow
  computed at the image center ... converted to real displacement in meters". At the image centre
  the translational flow is -V_C / (beta Z) (eq. 14 at x = y = 0), so the flow of the centre region
  times beta Z is the camera's velocity across the optical axis, in metres per second (eq. 14 is
  solved at the point's actual position, which has moved off the centre by half its displacement by
  the middle of the frame interval); with the velocity along the axis (from the EKF) and the AHRS
  attitude it becomes a world velocity, and its north and east components are integrated
  (trapezoidal rule between flow fields). Where the centre
  vector is missing, or two flow fields are further apart than ``max_flow_gap_s``, the displacement
  over the gap is taken from the second source instead, so the position never stops.
- ``ekf``: the SFM EKF's body velocity rotated to the world with the AHRS attitude and integrated at
  every IMU step.

Both positions are north and east of the point where :meth:`VisualOdometer.reset` was called (the
take-off point), in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocol.conventions import US_PER_S


@dataclass(frozen=True)
class OdometerParams:
    """Attributes:
    max_flow_gap_s: longest interval between two centre-flow samples that is integrated from
        them [s]; a longer one is bridged with the EKF velocity (0.35 s: three missed flow fields).
    """

    max_flow_gap_s: float = 0.35

    def __post_init__(self) -> None:
        if not (self.max_flow_gap_s > 0.0 and math.isfinite(self.max_flow_gap_s)):
            raise ValueError(f"max_flow_gap_s must be positive and finite, got {self.max_flow_gap_s}")


class VisualOdometer:
    """The two odometers of the module docstring.

    Attributes (read-only use):
        position_ekf_ne_m: (2,) integrated EKF velocity [m], at ``time_ekf_us``.
        position_flow_ne_m: (2,) integrated centre flow [m], at ``time_flow_us``.
    """

    def __init__(self, beta_per_px: float, params: OdometerParams | None = None) -> None:
        if not (beta_per_px > 0.0 and math.isfinite(beta_per_px)):
            raise ValueError(f"beta_per_px must be positive and finite, got {beta_per_px}")
        self.beta = float(beta_per_px)
        self.params = params if params is not None else OdometerParams()
        self.reset(0)

    def reset(self, time_us: int, position_ne_m: npt.ArrayLike = (0.0, 0.0)) -> None:
        """Start both positions at ``position_ne_m`` [m] at ``time_us``."""
        self.position_ekf_ne_m: npt.NDArray[np.float64] = np.array(position_ne_m, dtype=np.float64)
        self.position_flow_ne_m: npt.NDArray[np.float64] = self.position_ekf_ne_m.copy()
        self.time_ekf_us = int(time_us)
        self.time_flow_us = int(time_us)
        self._ekf_at_flow_time = self.position_ekf_ne_m.copy()
        self._last_flow_velocity_ne: np.ndarray | None = None
        self.flow_samples = 0
        self.flow_gaps_bridged = 0

    def add_velocity(self, time_us: int, velocity_W_mps: np.ndarray) -> None:
        """Integrate the world velocity (3,) NED [m/s], held since the previous call, up to ``time_us``."""
        time_us = int(time_us)
        dt_s = (time_us - self.time_ekf_us) / US_PER_S
        if dt_s < 0.0:
            raise ValueError(f"add_velocity time_us={time_us} is earlier than {self.time_ekf_us}")
        self.position_ekf_ne_m = self.position_ekf_ne_m + np.asarray(velocity_W_mps[:2], dtype=float) * dt_s
        self.time_ekf_us = time_us

    def centre_flow_velocity_W(
        self,
        flow_pxps: np.ndarray,
        depth_m: float,
        R_WC: np.ndarray,
        velocity_C_z_mps: float,
        xy_px: np.ndarray | None = None,
    ) -> np.ndarray:
        """The camera's world velocity (3,) NED [m/s] from the translational flow (2,) [px/s] of the
        centre region, by eq. 14 solved for the velocity across the optical axis:
        V_C,xy = -beta Z flow + beta (x, y) V_C,z.

        Args:
            flow_pxps: (2,) translational flow [px/s].
            depth_m: the depth where it was measured [m].
            R_WC: (3, 3) the camera's attitude.
            velocity_C_z_mps: the velocity along the optical axis [m/s] (from the EKF).
            xy_px: (2,) where the flow was measured [px] (the point's position in the middle of the
                frame interval; it has moved off the centre by half its displacement); default the
                image centre.
        """
        z = float(depth_m)
        vz = float(velocity_C_z_mps)
        x, y = (0.0, 0.0) if xy_px is None else (float(xy_px[0]), float(xy_px[1]))
        b = self.beta
        v_C = np.array(
            [-b * z * float(flow_pxps[0]) + b * x * vz, -b * z * float(flow_pxps[1]) + b * y * vz, vz],
            dtype=np.float64,
        )
        return np.asarray(R_WC, dtype=np.float64) @ v_C

    def add_centre_flow(self, time_us: int, velocity_W_mps: np.ndarray | None) -> None:
        """Integrate the centre-flow velocity (3,) NED [m/s] of a flow field at ``time_us`` (from
        :meth:`centre_flow_velocity_W`), or None when the centre vector was not measured.

        The EKF position must already have been integrated up to ``time_us`` (:meth:`add_velocity`):
        it bridges the gaps.
        """
        time_us = int(time_us)
        dt_s = (time_us - self.time_flow_us) / US_PER_S
        if dt_s < 0.0:
            raise ValueError(f"add_centre_flow time_us={time_us} is earlier than {self.time_flow_us}")
        velocity_ne = None if velocity_W_mps is None else np.asarray(velocity_W_mps[:2], dtype=float)
        if velocity_ne is not None and not np.all(np.isfinite(velocity_ne)):
            velocity_ne = None
        previous = self._last_flow_velocity_ne
        if velocity_ne is not None and previous is not None and dt_s <= self.params.max_flow_gap_s:
            self.position_flow_ne_m = self.position_flow_ne_m + 0.5 * (previous + velocity_ne) * dt_s
        else:
            self.position_flow_ne_m = self.position_flow_ne_m + (
                self.position_ekf_ne_m - self._ekf_at_flow_time
            )
            if dt_s > 0.0:
                self.flow_gaps_bridged += 1
        self._ekf_at_flow_time = self.position_ekf_ne_m.copy()
        self._last_flow_velocity_ne = velocity_ne
        self.time_flow_us = time_us
        if velocity_ne is not None:
            self.flow_samples += 1

    def position_ne_m(self, source: str, ekf_now_ne_m: np.ndarray | None = None) -> np.ndarray:
        """The position (2,) of ``source`` ("flow" or "ekf").

        ``ekf_now_ne_m``: the EKF position carried on to a later time than the odometer's (the output
        predictor's); the flow position is then carried on by the EKF displacement since its own time.
        """
        if source == "ekf":
            return (self.position_ekf_ne_m if ekf_now_ne_m is None else np.asarray(ekf_now_ne_m)).copy()
        if source == "flow":
            if ekf_now_ne_m is None:
                ekf_now_ne_m = self.position_ekf_ne_m
            return self.position_flow_ne_m + (
                np.asarray(ekf_now_ne_m, dtype=np.float64) - self._ekf_at_flow_time
            )
        raise ValueError(f"unknown odometer source {source!r} (use 'flow' or 'ekf')")
