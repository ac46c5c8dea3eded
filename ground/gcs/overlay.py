"""The camera view: the latest frame with the 9 flow vectors drawn on it.

- measured flow (OFNAV_FLOW_FIELD, what the ground sends the vehicle): green arrows whose width grows
  with the vector's quality (1 px below 85, 2 px below 170, 3 px above, at the view's scale);
- predicted flow, from the vehicle's OFNAV_FLOW_PREDICTION through eq. 14 (its gyro rates, predicted
  velocity and depths; the rotational part alone when the prediction says only its rates are valid):
  blue arrows;
- invalid vectors: a red cross at the point.

An arrow shows where the point is going: the flow [px/s] times :attr:`OverlayStyle.arrow_time_s`,
at most :attr:`OverlayStyle.max_arrow_px` long (a fast flow, when the vehicle pitches into a move,
keeps its direction and its tip inside the frame). A dot marks each point, so that a still vehicle's
zero flow still shows where the regions are.
Pure image drawing with OpenCV (which releases the GIL: it costs the flow's thread nothing).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ground.flow.prediction import camera_motion_C, rotational_displacement_px
from protocol.camera import CameraModel
from protocol.mavlink.messages import FlowPredictionMessage

#: RGB colours.
MEASURED_RGB = (40, 220, 40)
PREDICTED_RGB = (60, 140, 255)
INVALID_RGB = (255, 40, 40)


@dataclass(frozen=True)
class OverlayStyle:
    """How the view is drawn.

    Attributes:
        scale: the frame is enlarged this many times (320x240 -> 640x480 at 2) so the arrows are
            drawn at a finer resolution than the frame's.
        arrow_time_s: arrow length = flow x this [s] (0.5 s: a 20 px/s flow, a slow drift at 1.5 m,
            is a 10 px arrow in the frame).
        max_arrow_px: the longest arrow, in frame pixels (32: the points lie 53 px from the frame's
            sides and 40 px from its top and bottom, so the tip stays in; 128 px/s at 0.5 s, a
            0.6 m/s move at 1.5 m).
        dot_radius_px: radius of the dot at each point, in view pixels.
        cross_px: half-size of the cross marking an invalid vector, in view pixels.
    """

    scale: int = 2
    arrow_time_s: float = 0.5
    max_arrow_px: float = 32.0
    dot_radius_px: int = 4
    cross_px: int = 7

    def __post_init__(self) -> None:
        if not (1 <= self.scale <= 4):
            raise ValueError(f"scale must be 1-4, got {self.scale}")
        if not self.arrow_time_s > 0:
            raise ValueError(f"arrow_time_s must be positive, got {self.arrow_time_s}")
        if not self.max_arrow_px > 0:
            raise ValueError(f"max_arrow_px must be positive, got {self.max_arrow_px}")


def quality_width_px(quality: int) -> int:
    """Arrow width for a quality of 0-255 (view pixels at scale 1)."""
    return 1 if quality < 85 else 2 if quality < 170 else 3


def predicted_flow_pxps(
    camera: CameraModel, points_xy: np.ndarray, prediction: FlowPredictionMessage
) -> np.ndarray:
    """The flow the vehicle's prediction implies at the points (N, 2) [px/s], eq. 14: full when the
    prediction's velocity and depths are valid, else its rotational part alone."""
    V_C, omega_C = camera_motion_C(camera, prediction)
    if prediction.valid:
        return camera.image_motion(points_xy, prediction.depth_m, V_C, omega_C)
    return rotational_displacement_px(camera, points_xy, omega_C, 1.0)


def draw_camera_view(
    pixels: np.ndarray,
    camera: CameraModel,
    positions_px: np.ndarray | None,
    flow_pxps: np.ndarray | None,
    valid: np.ndarray | None,
    quality: np.ndarray | None,
    predicted_pxps: np.ndarray | None,
    style: OverlayStyle | None = None,
) -> np.ndarray:
    """The view as an RGB image (H * scale, W * scale, 3) uint8.

    Args:
        pixels: (H, W) uint8 grey frame.
        camera: the camera (for the principal point).
        positions_px: (N, 2) points, centred image coordinates [px]; None draws the frame alone.
        flow_pxps: (N, 2) measured flow [px/s] (NaN where not valid).
        valid: (N,) bool; quality: (N,) 0-255.
        predicted_pxps: (N, 2) predicted flow [px/s], or None without a prediction.
    """
    style = style or OverlayStyle()
    k = style.scale
    grey = np.asarray(pixels, dtype=np.uint8)
    view = cv2.cvtColor(
        cv2.resize(grey, None, fx=k, fy=k, interpolation=cv2.INTER_LINEAR), cv2.COLOR_GRAY2RGB
    )
    if positions_px is None:
        return view
    cx, cy = camera.principal_point_px
    # Pixel centres at integers: centred (x, y) -> view (u, v) = ((x + cx) k + (k - 1) / 2, ...).
    origin = np.array([cx, cy]) * k + (k - 1) / 2.0
    base = np.asarray(positions_px, dtype=float) * k + origin
    n = len(base)
    valid = np.zeros(n, bool) if valid is None else np.asarray(valid, dtype=bool)
    quality = np.zeros(n, np.uint8) if quality is None else np.asarray(quality)
    flow = np.full((n, 2), np.nan) if flow_pxps is None else np.asarray(flow_pxps, dtype=float)
    shift = 4  # cv2's sub-pixel drawing: coordinates in 1/16 px
    scale_fixed = float(1 << shift)

    def fixed(point: np.ndarray) -> tuple[int, int]:
        return (round(point[0] * scale_fixed), round(point[1] * scale_fixed))

    def arrow(start: np.ndarray, vector_pxps: np.ndarray, colour: tuple[int, int, int], width: int) -> None:
        step = vector_pxps * style.arrow_time_s * k
        length = float(np.hypot(*step))
        if length > style.max_arrow_px * k:
            step, length = step * (style.max_arrow_px * k / length), style.max_arrow_px * k
        end = start + step
        if length >= 1.0:
            tip = min(0.35, 6.0 * k / length)
            cv2.arrowedLine(view, fixed(start), fixed(end), colour, width, cv2.LINE_AA, shift, tip)

    if predicted_pxps is not None:
        predicted = np.asarray(predicted_pxps, dtype=float)
        for i in range(n):
            if np.all(np.isfinite(predicted[i])):
                arrow(base[i], predicted[i], PREDICTED_RGB, k)
    for i in range(n):
        p = base[i]
        if valid[i] and np.all(np.isfinite(flow[i])):
            width = quality_width_px(int(quality[i])) * k
            cv2.circle(
                view, fixed(p), style.dot_radius_px * (1 << shift), MEASURED_RGB, -1, cv2.LINE_AA, shift
            )
            arrow(p, flow[i], MEASURED_RGB, width)
        else:
            c = style.cross_px
            for dx, dy in ((c, c), (c, -c)):
                a, b = p + np.array([-dx, -dy]), p + np.array([dx, dy])
                cv2.line(view, fixed(a), fixed(b), INVALID_RGB, max(2, k), cv2.LINE_AA, shift)
    return view
