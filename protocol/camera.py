"""The downward camera: intrinsics, mounting, the paper's imaging model and the 9 image regions.

Image coordinates (x, y) are in pixels, centred on the principal point: x grows to the right of the
image, y down it, as the paper's focal-plane coordinates (section 4.1, Fig. 4). A pixel at column u and
row v (pixel centres at integers) has x = u - cx, y = v - cy with (cx, cy) = ((W-1)/2, (H-1)/2).

The paper's eq. 13 places the camera origin on the image plane and writes x = X / (1 + beta Z) with
beta = 1/f, every length in one unit. We keep beta = 1/f with f in pixels and measure the depth Z from
the centre of projection in metres; the paper's ``1 + beta Z`` (focal length plus depth, over the focal
length) is then ``beta Z`` and converts metres at depth Z into pixels:

    x = X / (beta Z),  y = Y / (beta Z)                                  (eq. 13)

The two differ only by the image-plane offset of one focal length (a few millimetres on a real lens),
which is the point of the paper's representation and negligible at flight heights.

Mounting: the camera looks straight down, the top of the image towards the front of the vehicle, so
the camera axes in body (FRD) axes are X_C = right (+y_B), Y_C = back (-x_B), Z_C = down (+z_B).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

#: Camera axes as columns in body axes: v_B = R_BC @ v_C (X_C right, Y_C back, Z_C down).
R_BC_DOWNWARD = np.array(
    [
        [0.0, -1.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
    ]
)

#: Number of image regions at which the optic flow is computed (paper section 4.3: N = 9).
N_REGIONS = 9


@dataclass(frozen=True, eq=False)
class CameraModel:
    """A pinhole camera, the image model of the paper's eqs. 13-14.

    Attributes:
        width_px, height_px: image size (the paper: 320 x 240).
        focal_px: focal length in pixels; the default 300 px gives a 56 deg x 44 deg field of view,
            that of a small analogue board camera like the paper's.
        R_BC: (3, 3) rotation taking camera vectors to body vectors.
        t_B_m: (3,) position of the centre of projection in the body frame [m].
    """

    width_px: int = 320
    height_px: int = 240
    focal_px: float = 300.0
    R_BC: np.ndarray = field(default_factory=lambda: R_BC_DOWNWARD.copy())
    t_B_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0:
            raise ValueError(f"image size must be positive, got {self.width_px}x{self.height_px}")
        if not self.focal_px > 0:
            raise ValueError(f"focal_px must be positive, got {self.focal_px}")

    @property
    def beta(self) -> float:
        """Inverse focal length beta = 1/f [1/px] (paper eq. 13)."""
        return 1.0 / self.focal_px

    @property
    def principal_point_px(self) -> tuple[float, float]:
        """(cx, cy): the principal point in pixel (column, row) coordinates."""
        return ((self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0)

    @property
    def field_of_view_rad(self) -> tuple[float, float]:
        """Horizontal and vertical field of view [rad]."""
        return (
            2.0 * np.arctan(self.width_px / (2.0 * self.focal_px)),
            2.0 * np.arctan(self.height_px / (2.0 * self.focal_px)),
        )

    def pixel_from_xy(self, xy: np.ndarray) -> npt.NDArray[np.float64]:
        """Centred image coordinates (..., 2) to pixel (column, row) coordinates (..., 2)."""
        return np.asarray(xy, dtype=np.float64) + np.array(self.principal_point_px, dtype=np.float64)

    def xy_from_pixel(self, uv: np.ndarray) -> npt.NDArray[np.float64]:
        """Pixel (column, row) coordinates (..., 2) to centred image coordinates (..., 2)."""
        return np.asarray(uv, dtype=np.float64) - np.array(self.principal_point_px, dtype=np.float64)

    def project(self, points_C: np.ndarray) -> np.ndarray:
        """Eq. 13: camera-frame points (N, 3) [m] to centred image coordinates (N, 2) [px].

        Points must be in front of the camera (Z > 0); others raise ValueError.
        """
        P = np.atleast_2d(np.asarray(points_C, dtype=float))
        Z = P[:, 2]
        if np.any(Z <= 0):
            raise ValueError("cannot project points at or behind the centre of projection (Z <= 0)")
        return P[:, :2] / (self.beta * Z)[:, None]

    def back_project(self, xy: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """Inverse of eq. 13: image points (N, 2) [px] at depths (N,) [m] to camera points (N, 3) [m]."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        Z = np.broadcast_to(np.asarray(depth_m, dtype=float), (xy.shape[0],))
        return np.column_stack([xy * (self.beta * Z)[:, None], Z])

    def ray_C(self, xy: np.ndarray) -> np.ndarray:
        """Camera-frame ray directions (N, 3) through image points (N, 2), scaled to Z = 1."""
        return self.back_project(xy, np.ones(np.atleast_2d(xy).shape[0]))

    def image_motion_matrices(
        self, xy: np.ndarray, depth_m: np.ndarray
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """The two matrices of eq. 14 at N image points.

        Args:
            xy: (N, 2) centred image coordinates [px].
            depth_m: (N,) depths Z_i of the imaged points along the optical axis [m].

        Returns:
            (A_trans, A_rot): (N, 2, 3) each, so that the flow [px/s] of point i is
            A_trans[i] @ V_C + A_rot[i] @ Omega_C, with V_C [m/s] and Omega_C [rad/s] the camera's
            velocity and angular velocity in the camera frame.
        """
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        x, y = xy[:, 0], xy[:, 1]
        b = self.beta
        s = 1.0 / (b * np.broadcast_to(np.asarray(depth_m, dtype=float), x.shape))
        n = x.shape[0]
        A_trans = np.zeros((n, 2, 3))
        A_trans[:, 0, 0] = -s
        A_trans[:, 0, 2] = b * x * s
        A_trans[:, 1, 1] = -s
        A_trans[:, 1, 2] = b * y * s
        return A_trans, rotational_flow_matrices(xy, b)

    def image_motion(
        self, xy: np.ndarray, depth_m: np.ndarray, V_C: np.ndarray, Omega_C: np.ndarray
    ) -> npt.NDArray[np.float64]:
        """Eq. 14: the optic flow (N, 2) [px/s] at image points (N, 2) for camera motion (V_C, Omega_C)."""
        A_trans, A_rot = self.image_motion_matrices(xy, depth_m)
        return A_trans @ np.asarray(V_C, dtype=np.float64) + A_rot @ np.asarray(Omega_C, dtype=np.float64)

    def region_centres_xy(self) -> np.ndarray:
        """The 9 measurement points (9, 2) [px], see :func:`region_centres_xy`."""
        return region_centres_xy(self.width_px, self.height_px)

    def ground_depths_m(self, xy: np.ndarray, R_WC: np.ndarray, height_m: float) -> np.ndarray:
        """Depths Z_i [m] of flat ground seen at image points (N, 2) from ``height_m`` above it.

        Args:
            xy: (N, 2) image points [px].
            R_WC: (3, 3) camera-to-world (NED) rotation.
            height_m: height of the centre of projection above the ground plane [m].

        Returns:
            (N,) depths along the optical axis; +inf where the ray does not meet the ground.
        """
        down = (R_WC @ self.ray_C(xy).T)[2]  # world-down component of each ray with Z_C = 1
        with np.errstate(divide="ignore"):
            return np.where(down > 1e-9, height_m / np.maximum(down, 1e-12), np.inf)


def rotational_flow_matrices(xy: np.ndarray, beta: float) -> npt.NDArray[np.float64]:
    """The rotational matrix of eq. 14 (and of eq. 5, the adaptive patch) at N points.

    Args:
        xy: (N, 2) centred image coordinates [px].
        beta: inverse focal length [1/px].

    Returns:
        (N, 2, 3): the flow [px/s] of point i due to rotation is ``M[i] @ Omega_C`` [rad/s].
    """
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    x, y = xy[:, 0], xy[:, 1]
    M = np.empty((x.shape[0], 2, 3))
    M[:, 0, 0] = beta * x * y
    M[:, 0, 1] = -(1.0 / beta + beta * x * x)
    M[:, 0, 2] = y
    M[:, 1, 0] = 1.0 / beta + beta * y * y
    M[:, 1, 1] = -beta * x * y
    M[:, 1, 2] = -x
    return M


def region_centres_xy(width_px: int = 320, height_px: int = 240) -> np.ndarray:
    """Centres of the 3x3 image regions (paper section 4.3), symmetric about the image centre.

    The image is divided into 9 equal regions; the flow is measured at each region's centre,
    row by row from the top left: index 4 is the image centre.

    Returns:
        (9, 2) centred image coordinates [px].
    """
    xs = np.array([-1.0, 0.0, 1.0]) * (width_px / 3.0)
    ys = np.array([-1.0, 0.0, 1.0]) * (height_px / 3.0)
    return np.array([[x, y] for y in ys for x in xs])


#: Index of the image-centre region (the paper's visual odometer integrates the flow there).
CENTRE_REGION = 4
