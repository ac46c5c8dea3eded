"""The ground's optic flow (OFNAV_FLOW_FIELD) against the true flow of each region, computed from the
truth poses at the two frame times of each pair (:mod:`sim.truth_flow`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ofnav.recorder import FlightRecord
from protocol.camera import CameraModel
from protocol.mavlink import ofnav as mavlink
from sim.truth_flow import true_displacement_px

#: A flow vector whose displacement is this far from the truth is a failure [px] (as bench/flow.py).
FLOW_FAILURE_PX = 5.0


@dataclass(frozen=True, eq=False)
class FlowErrors:
    """The ground's flow against truth, per message and region.

    Attributes:
        t_s: (M,) time of the newer frame [s].
        dt_s: (M,) the pair's interval [s].
        measured_px: (M, 9, 2) measured displacement over the pair [px] (NaN where not valid).
        true_px: (M, 9, 2) true displacement [px] (NaN where the truth is unknown).
        valid: (M, 9) the vector was flagged valid.
    """

    t_s: np.ndarray
    dt_s: np.ndarray
    measured_px: np.ndarray
    true_px: np.ndarray
    valid: np.ndarray

    @property
    def error_px(self) -> np.ndarray:
        """(M, 9) end-point error of the valid vectors [px] (NaN elsewhere)."""
        return np.linalg.norm(self.measured_px - self.true_px, axis=-1)


def _poses_at(record: FlightRecord, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_WB (M, 3, 3), p_W (M, 3)) from the truth feed at times ``t_s`` (exact at its samples)."""
    if record.truth_q_wxyz is None:
        raise ValueError("the record has no truth attitude (OFNAV_SIM_TRUTH)")
    q = record.truth_q_wxyz.at(t_s)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    R = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    return R, record.truth_position.at(t_s)


def flow_errors(record: FlightRecord, camera: CameraModel) -> FlowErrors | None:
    """The flow fields of ``record`` against the truth; None without flow or truth."""
    flow = record.flow
    if flow is None or not len(flow) or record.truth_q_wxyz is None or len(record.truth_q_wxyz) < 2:
        return None
    t2 = flow.time_us / 1e6
    t1 = flow.time_prev_us / 1e6
    truth_t = record.truth_position.t_s
    known = (t1 >= truth_t[0]) & (t2 <= truth_t[-1])
    R1, p1 = _poses_at(record, t1)
    R2, p2 = _poses_at(record, t2)
    true = np.full(flow.positions_px.shape, np.nan)
    for k in np.flatnonzero(known & (p1[:, 2] < 0) & (p2[:, 2] < 0)):
        true[k] = true_displacement_px(camera, R1[k], p1[k], R2[k], p2[k], flow.positions_px[k])
    dt = t2 - t1
    valid = (flow.flags & mavlink.OFNAV_FLOW_FLAGS_VALID) != 0
    measured = np.where(valid[..., None], flow.flow_pxps * dt[:, None, None], np.nan)
    return FlowErrors(t_s=t2, dt_s=dt, measured_px=measured, true_px=true, valid=valid)
