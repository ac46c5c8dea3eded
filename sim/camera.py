"""The simulated downward camera: renders the textured ground plane as an 8-bit grey image.

Each frame is one perspective warp of the ground texture. A point on the ground (north n, east e,
down 0) is texel (c, r) of pyramid level L (see :mod:`sim.world`), and the camera sees it at

    [u, v, 1]^T  ~  K_ss  R_CW  ( X_W(c, r) - c_W ),   X_W(c, r) - c_W = M_L [c, r, 1]^T,

    M_L = [[0, -s_L, n_0 - c_n], [s_L, 0, e_0 - c_e], [0, 0, h]],   s_L = metres_per_texel * 2^L,

with c_W = (c_n, c_e, -h) the centre of projection, (n_0, e_0) the ground's ``origin_ne_m`` and K_ss
the intrinsics of the rendered image (the camera's own, or supersampled; "_ss" in the code). The
product is the 3x3 homography from texels to pixels, handed to ``cv2.warpPerspective``. A pixel
integrates the light of its ground footprint (the anti-aliasing), in one of two ways
(``RenderParams.anti_aliasing``):

- ``"mip"`` (the default): one warp at the camera's own resolution from a prefiltered level. The level
  L is the one whose texel best matches half a pixel's footprint, and it is blurred beforehand by the
  3-tap kernel [a, 1 - 2a, a] along rows and columns, a = 0.15 s^2 (s: half a pixel's footprint in
  level-L texels, 0.7 to 1.4 above level 0), which stands for the pixel's integration. The blurred
  levels are made on first use and kept (one per level and a, a on a grid of 1/64).
- ``"supersample"``: the image is rendered ``supersample`` times larger from the level whose texel
  best matches a supersampled pixel's footprint, then area-averaged down to 320x240.

Either way a view from high up averages the texture instead of aliasing it. The two agree to about
the read noise (``bench/camera_render.py``: 1.7 DN RMS on the grass from 1.5 m, read noise 2 DN); a
of 0.15 s^2 is fitted to that bench (the variance of the 2x2 mean of the supersampled render,
s^2 / 8, undershoots: a single sample cannot attenuate what lies beyond its own Nyquist frequency as
the four do). Read noise and 8-bit quantisation come last.

Pixels whose ray does not meet the ground (above the horizon) get the constant ``sky_dn``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from scipy.special import ndtri

from protocol.camera import CameraModel
from sim.world import GroundTexture

#: A ray counts as meeting the ground when its world-down component (ray scaled to Z_C = 1) exceeds
#: this: beyond about 2000 heights away the ground is a sliver at the horizon, rendered as sky.
_MIN_RAY_DOWN = 5e-4

#: Source patches larger than this (texels per side) are not cut out; the warp reads the whole level.
_MAX_PATCH_SIDE = 4096

#: The ways of anti-aliasing (``RenderParams.anti_aliasing``).
ANTI_ALIASING = ("mip", "supersample")

#: The "mip" prefilter's weight a = _MIP_BLUR_PER_S2 * s^2 (module docstring), at most _MIP_BLUR_MAX
#: (the centre tap keeps 0.4), rounded to a multiple of 1 / _MIP_BLUR_STEPS.
_MIP_BLUR_PER_S2 = 0.15
_MIP_BLUR_MAX = 0.3
_MIP_BLUR_STEPS = 64

#: Inverse-CDF table for Gaussian read noise from 16-bit uniform draws (see ``CameraRenderer``).
_NOISE_LEVELS = 1 << 16


@dataclass(frozen=True)
class RenderParams:
    """How the camera image is formed.

    Attributes:
        anti_aliasing: "mip" (one warp from a prefiltered pyramid level, the default) or
            "supersample" (render larger and area-average); see the module docstring.
        supersample: with "supersample", render at this many times the resolution, then area-average
            (2: each pixel averages 2x2 samples, enough to remove the staircase and aliasing of point
            sampling).
        noise_sigma_dn: standard deviation of the additive Gaussian read noise [DN of 255]; 2 DN is
            typical of a small analogue board camera digitised by a frame grabber.
        exposure_s: exposure (shutter) time [s], over which motion blur is spread; 8 ms (1/125 s) is a
            daylight auto-exposure of such a camera.
        blur_samples: number of poses averaged over the exposure by :meth:`CameraRenderer.render_moving`
            (1 = no motion blur; each extra sample costs one more warp).
        vignetting: fraction of the brightness lost in the image corners, falling off with the square
            of the distance from the centre (0 = off; about 0.3 for a cheap wide lens).
        sky_dn: grey level of pixels that see no ground [DN].
    """

    anti_aliasing: str = "mip"
    supersample: int = 2
    noise_sigma_dn: float = 2.0
    exposure_s: float = 0.008
    blur_samples: int = 1
    vignetting: float = 0.0
    sky_dn: float = 200.0

    def __post_init__(self) -> None:
        if self.anti_aliasing not in ANTI_ALIASING:
            raise ValueError(f"anti_aliasing must be one of {ANTI_ALIASING}, got {self.anti_aliasing!r}")
        if not (isinstance(self.supersample, int | np.integer) and 1 <= self.supersample <= 8):
            raise ValueError(f"supersample must be an integer in [1, 8], got {self.supersample!r}")
        if not (np.isfinite(self.noise_sigma_dn) and self.noise_sigma_dn >= 0):
            raise ValueError(f"noise_sigma_dn must be finite and >= 0, got {self.noise_sigma_dn}")
        if not (np.isfinite(self.exposure_s) and self.exposure_s >= 0):
            raise ValueError(f"exposure_s must be finite and >= 0, got {self.exposure_s}")
        if not (isinstance(self.blur_samples, int | np.integer) and self.blur_samples >= 1):
            raise ValueError(f"blur_samples must be an integer >= 1, got {self.blur_samples!r}")
        if not 0.0 <= self.vignetting < 1.0:
            raise ValueError(f"vignetting must be in [0, 1), got {self.vignetting}")
        if not 0.0 <= self.sky_dn <= 255.0:
            raise ValueError(f"sky_dn must be in [0, 255], got {self.sky_dn}")


Pose = tuple[np.ndarray, np.ndarray]
"""(R_WB (3, 3), p_W (3,) [m]): the body's attitude and position in the world."""


class CameraRenderer:
    """Renders what ``camera`` sees of ``ground`` from a vehicle pose.

    The renderer keeps its working images between frames (so a frame allocates only its result); use
    one renderer per thread.

    Read noise is drawn by inverse-transform sampling: 16-bit uniform integers from the caller's
    generator index a table of the Gaussian quantiles at (k + 1/2) / 2^16. The result is Gaussian to
    within 1e-4 in variance (tails cut at 4.3 sigma) and about four times faster than
    ``Generator.standard_normal`` on a 320x240 frame, which would otherwise take half the frame budget.
    """

    def __init__(self, camera: CameraModel, ground: GroundTexture, params: RenderParams | None = None):
        self.camera = camera
        self.ground = ground
        self.params = params if params is not None else RenderParams()
        self._mip = _BlurredLevels(ground.pyramid) if self.params.anti_aliasing == "mip" else None
        # The image rendered: the camera's own ("mip") or ``supersample`` times larger.
        ss = 1 if self._mip is not None else self.params.supersample
        self._ss = ss
        self._size = (camera.width_px, camera.height_px)
        self._size_ss = (camera.width_px * ss, camera.height_px * ss)
        self._K_ss = _intrinsics(camera, ss)
        self._K_ss_inv = np.linalg.inv(self._K_ss)
        w_ss, h_ss = self._size_ss
        # Homogeneous outer corners and centre of the rendered image.
        self._corners_ss = np.array(
            [
                [-0.5, -0.5, 1.0],
                [w_ss - 0.5, -0.5, 1.0],
                [w_ss - 0.5, h_ss - 0.5, 1.0],
                [-0.5, h_ss - 0.5, 1.0],
            ]
        )
        self._centre_ss = np.array([(w_ss - 1) / 2.0, (h_ss - 1) / 2.0, 1.0])
        self._u_ss = np.arange(w_ss, dtype=np.float64)
        self._v_ss = np.arange(h_ss, dtype=np.float64)
        self._frame_ss = np.empty((h_ss, w_ss), dtype=np.uint8)
        self._frame = np.empty((camera.height_px, camera.width_px), dtype=np.uint8)
        self._noise = np.empty((camera.height_px, camera.width_px), dtype=np.float32)
        self._noise_table = (
            self.params.noise_sigma_dn * ndtri((np.arange(_NOISE_LEVELS) + 0.5) / _NOISE_LEVELS)
        ).astype(np.float32)
        self._gain = None
        if self.params.vignetting > 0:
            cx, cy = camera.principal_point_px
            x = np.arange(camera.width_px) - cx
            y = np.arange(camera.height_px) - cy
            r2 = (x[None, :] ** 2 + y[:, None] ** 2) / (cx**2 + cy**2)
            self._gain = (1.0 - self.params.vignetting * r2).astype(np.float32)

    # ------------------------------------------------------------------------------------------------
    # Geometry

    def camera_pose_W(self, R_WB: np.ndarray, p_W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R_WC (3, 3), c_W (3,) [m]): the camera's orientation and centre of projection in the world.

        Raises ValueError if the centre of projection is not above the ground (z >= 0).
        """
        R_WB = np.asarray(R_WB, dtype=float)
        p_W = np.asarray(p_W, dtype=float)
        if R_WB.shape != (3, 3) or p_W.shape != (3,):
            raise ValueError(f"need R_WB (3, 3) and p_W (3,), got {R_WB.shape} and {p_W.shape}")
        c_W = p_W + R_WB @ self.camera.t_B_m
        if not (np.all(np.isfinite(R_WB)) and np.all(np.isfinite(c_W))):
            raise ValueError("R_WB and p_W must be finite")
        if not c_W[2] < 0.0:
            raise ValueError(
                f"the camera's centre of projection is not above the ground: height {-c_W[2]:.3f} m"
            )
        return R_WB @ self.camera.R_BC, c_W

    def texel_to_pixel_homography(
        self, R_WB: np.ndarray, p_W: np.ndarray, level: int = 0, supersample: int = 1
    ) -> np.ndarray:
        """(3, 3) homography from (column, row) texels of pyramid ``level`` to image pixels.

        Args:
            R_WB, p_W: the vehicle pose.
            level: pyramid level of the ground texture the texels belong to.
            supersample: 1 for the camera's own pixel (column, row) coordinates, ``params.supersample``
                for those of the supersampled image.
        """
        R_WC, c_W = self.camera_pose_W(R_WB, p_W)
        return self._homography(_intrinsics(self.camera, supersample), R_WC, c_W, level)

    def _homography(self, K: np.ndarray, R_WC: np.ndarray, c_W: np.ndarray, level: int) -> np.ndarray:
        """K R_CW M_L: level-``level`` texels to the pixels of intrinsics ``K`` (module docstring)."""
        s = self.ground.level_metres_per_texel(level)
        n0, e0 = self.ground.origin_ne_m
        M = np.array([[0.0, -s, n0 - c_W[0]], [s, 0.0, e0 - c_W[1]], [0.0, 0.0, -c_W[2]]])
        # Annotated: numpy's stubs type this product as Any.
        homography: np.ndarray = K @ (R_WC.T @ M)
        return homography

    def _footprint_texels(self, height_m: float, down_at_reference: float) -> float:
        """The ground footprint of a rendered pixel (supersampled or not) in level-0 texels.

        A pixel whose ray (scaled to Z_C = 1) has world-down component d sees, from height h, a patch
        of ground of area h^2 / (f^2 d^3) (solid angle cos^3(off-axis) / f^2, stretched by
        range^2 / cos(incidence)), so its linear size is h / (f d^1.5). Measured at the image centre.
        """
        footprint_m = height_m / (self._K_ss[0, 0] * down_at_reference**1.5)
        return float(footprint_m / self.ground.metres_per_texel)

    def _pyramid_level(self, texels: float) -> int:
        """The pyramid level whose texel best matches a footprint of ``texels`` level-0 texels."""
        return int(np.clip(np.round(np.log2(texels)), 0, len(self.ground.pyramid) - 1))

    def _source(self, height_m: float, down_at_reference: float) -> tuple[int, np.ndarray]:
        """(level, texels): what the warp reads, the pyramid level or (mip) its blurred copy."""
        texels = self._footprint_texels(height_m, down_at_reference)
        if self._mip is None:
            level = self._pyramid_level(texels)
            return level, self.ground.pyramid[level]
        # Half a pixel: the supersampled pixel the blur stands for.
        level = self._pyramid_level(texels / 2.0)
        s = texels / 2.0 / 2.0**level
        steps = round(min(_MIP_BLUR_PER_S2 * s * s, _MIP_BLUR_MAX) * _MIP_BLUR_STEPS)
        return level, self._mip.level(level, steps)

    # ------------------------------------------------------------------------------------------------
    # Rendering

    def render(self, R_WB: np.ndarray, p_W: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The (H, W) uint8 image seen from the pose (R_WB, p_W), with read noise drawn from ``rng``."""
        return self._finish(self._render_clean(R_WB, p_W), rng)

    def render_exposure(self, poses: list[Pose], rng: np.random.Generator) -> np.ndarray:
        """The (H, W) uint8 image integrated over ``poses`` (spread over the exposure): motion blur.

        The noise-free renders are averaged, then noise and quantisation are applied once, as the
        sensor integrates light over the exposure and is read out once.
        """
        if len(poses) == 0:
            raise ValueError("poses must not be empty")
        if len(poses) == 1:
            return self.render(*poses[0], rng)
        total = np.zeros((self.camera.height_px, self.camera.width_px), dtype=np.float32)
        for R_WB, p_W in poses:
            total += self._render_clean(R_WB, p_W)
        total *= 1.0 / len(poses)
        return self._finish(total, rng)

    def exposure_poses(
        self, R_WB: np.ndarray, p_W: np.ndarray, v_W: np.ndarray, omega_B: np.ndarray
    ) -> list[Pose]:
        """``params.blur_samples`` poses spread evenly over the exposure, centred on (R_WB, p_W).

        The motion over the few milliseconds of the exposure is taken as constant: velocity ``v_W``
        (3,) [m/s] in the world, angular velocity ``omega_B`` (3,) [rad/s] in the body.
        """
        R_WB = np.asarray(R_WB, dtype=float)
        p_W = np.asarray(p_W, dtype=float)
        n, T = self.params.blur_samples, self.params.exposure_s
        if n == 1 or T == 0.0:
            return [(R_WB, p_W)]
        times_s = ((np.arange(n) + 0.5) / n - 0.5) * T
        turns = Rotation.from_rotvec(np.outer(times_s, np.asarray(omega_B, dtype=float))).as_matrix()
        v_W = np.asarray(v_W, dtype=float)
        return [(R_WB @ turn, p_W + t * v_W) for t, turn in zip(times_s, turns, strict=True)]

    def render_moving(
        self,
        R_WB: np.ndarray,
        p_W: np.ndarray,
        v_W: np.ndarray,
        omega_B: np.ndarray,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """The image of a moving vehicle, blurred over the exposure if ``params.blur_samples`` > 1."""
        return self.render_exposure(self.exposure_poses(R_WB, p_W, v_W, omega_B), rng)

    def _finish(self, clean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Vignetting, read noise and 8-bit quantisation of a noise-free (H, W) image (uint8 or float32)."""
        if self._gain is not None:
            clean = cv2.multiply(clean, self._gain, dtype=cv2.CV_32F)
        if self.params.noise_sigma_dn > 0:
            draws = rng.integers(0, _NOISE_LEVELS, size=self._noise.size, dtype=np.uint16)
            # mode="clip" skips take's bounds check (a third of its time), which no uint16 index of the
            # 2^16-entry table can fail: the values are those of the default mode.
            np.take(self._noise_table, draws, out=self._noise.reshape(-1), mode="clip")
            # Adding into an 8-bit result rounds to nearest and saturates at 0 and 255.
            return cv2.add(clean, self._noise, dtype=cv2.CV_8U)
        if clean.dtype == np.uint8:
            return clean.copy()
        # Annotated: numpy's stubs type the rounding of an untyped image as Any.
        image: np.ndarray = np.clip(np.rint(clean), 0, 255).astype(np.uint8)
        return image

    def _render_clean(self, R_WB: np.ndarray, p_W: np.ndarray) -> np.ndarray:
        """The noise-free (H, W) uint8 image (an internal buffer, overwritten by the next frame)."""
        R_WC, c_W = self.camera_pose_W(R_WB, p_W)
        frame_ss = self._frame_ss
        sky_dn = round(self.params.sky_dn)
        # World-down component of the ray through rendered pixel (u, v), scaled to Z_C = 1:
        # down . (u, v, 1). It is linear in (u, v), so if every corner misses the ground, all pixels do.
        down = R_WC[2] @ self._K_ss_inv
        corner_down = self._corners_ss @ down
        if np.all(corner_down <= _MIN_RAY_DOWN):
            frame_ss.fill(sky_dn)
        else:
            sees_sky = bool(np.any(corner_down <= _MIN_RAY_DOWN))
            centre_down = float(self._centre_ss @ down)
            reference_down = centre_down if centre_down > _MIN_RAY_DOWN else float(corner_down.max())
            level, src = self._source(-c_W[2], reference_down)
            self._warp(self._homography(self._K_ss, R_WC, c_W, level), src, sees_sky)
            if sees_sky:
                sky = (
                    down[0] * self._u_ss[None, :] + down[1] * self._v_ss[:, None] + down[2]
                ) <= _MIN_RAY_DOWN
                frame_ss[sky] = sky_dn
        if self._ss == 1:
            return frame_ss
        return cv2.resize(frame_ss, self._size, dst=self._frame, interpolation=cv2.INTER_AREA)

    def _warp(self, H: np.ndarray, src: np.ndarray, sees_sky: bool) -> None:
        """Warp ``src`` (a pyramid level, or its blurred copy) with homography ``H`` (its texels to
        rendered pixels) into the rendered frame buffer.

        The warp reads only the texels under the image. When the footprint lies inside the level the
        level is read in place; when it crosses the texture's edge the footprint's patch is cut out
        mirror-wrapped, because OpenCV's border handling is several times slower than reading inside
        the source. With the horizon in view the footprint is unbounded and OpenCV mirrors the border.
        """
        if not sees_sky:
            q = self._corners_ss @ np.linalg.inv(H).T
            footprint = q[:, :2] / q[:, 2:3]
            # One texel of margin for the bilinear interpolation, one for rounding.
            c0, r0 = np.floor(footprint.min(axis=0)).astype(int) - 2
            c1, r1 = np.ceil(footprint.max(axis=0)).astype(int) + 2
            h, w = src.shape
            inside = c0 >= 0 and r0 >= 0 and c1 < w and r1 < h
            small = (c1 - c0) <= _MAX_PATCH_SIDE and (r1 - r0) <= _MAX_PATCH_SIDE
            if not inside and small:
                src = _mirrored_patch(src, int(r0), int(r1), int(c0), int(c1))
                H = H @ np.array([[1.0, 0.0, c0], [0.0, 1.0, r0], [0.0, 0.0, 1.0]])
        cv2.warpPerspective(
            src, H, self._size_ss, dst=self._frame_ss, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
        )


class _BlurredLevels:
    """The levels of a pyramid blurred by the 3-tap kernel [a, 1 - 2a, a] along rows and columns
    (a = steps / _MIP_BLUR_STEPS), mirrored at the edges as the texture is: made on first use and kept
    (a flight at one height uses one or two; a level-0 copy of a 20 m field is 16 MB)."""

    def __init__(self, pyramid: tuple[np.ndarray, ...]) -> None:
        self._pyramid = pyramid
        self._made: dict[tuple[int, int], np.ndarray] = {}

    def level(self, level: int, steps: int) -> np.ndarray:
        if steps == 0:
            return self._pyramid[level]
        image = self._made.get((level, steps))
        if image is None:
            a = steps / _MIP_BLUR_STEPS
            kernel = np.array([a, 1.0 - 2.0 * a, a], dtype=np.float32)
            image = cv2.sepFilter2D(self._pyramid[level], -1, kernel, kernel, borderType=cv2.BORDER_REFLECT)
            image.flags.writeable = False
            self._made[(level, steps)] = image
        return image


def frame_noise_rng(camera_seed: np.random.SeedSequence, seq: int) -> np.random.Generator:
    """The generator of frame ``seq``'s noise: the ``seq``-th child of ``camera_seed`` (what
    ``camera_seed.spawn`` would give it), so a frame's noise is the same whichever other frames are
    rendered, in whatever order (a lockstep flight renders only the frames the ground reads)."""
    child = np.random.SeedSequence(
        camera_seed.entropy, spawn_key=(*camera_seed.spawn_key, seq), pool_size=camera_seed.pool_size
    )
    return np.random.default_rng(child)


def _intrinsics(camera: CameraModel, supersample: int) -> np.ndarray:
    """(3, 3) intrinsics of ``camera``'s image rendered ``supersample`` times larger.

    Output pixel u is the mean of supersampled pixels ss*u .. ss*u + ss - 1, whose centre is
    ss*u + (ss - 1)/2; the same holds for rows.
    """
    cx, cy = camera.principal_point_px
    k, offset = float(supersample), (supersample - 1) / 2.0
    return np.array(
        [
            [camera.focal_px * k, 0.0, k * cx + offset],
            [0.0, camera.focal_px * k, k * cy + offset],
            [0.0, 0.0, 1.0],
        ]
    )


def _mirror_runs(start: int, stop: int, n: int) -> list[tuple[int, int, bool]]:
    """Split texel indices start .. stop-1 of an axis of length ``n``, mirror-wrapped without end
    (... 1, 0 | 0, 1, ..., n-1 | n-1, ..., the reflection of ``cv2.BORDER_REFLECT``), into runs.

    Returns:
        (first, last, reversed) per run: the run reads source indices first .. last inclusive, in
        decreasing order if ``reversed``.
    """
    runs = []
    i = start
    while i < stop:
        m = i % (2 * n)
        length = min((n - m) if m < n else (2 * n - m), stop - i)
        if m < n:
            runs.append((m, m + length - 1, False))
        else:
            top = 2 * n - 1 - m
            runs.append((top - length + 1, top, True))
        i += length
    return runs


def _mirrored_patch(src: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    """Rows r0..r1 and columns c0..c1 (inclusive) of the endlessly mirror-wrapped ``src``, copied
    block by block (a few slices, so it costs a memory copy rather than per-texel indexing)."""
    patch = np.empty((r1 - r0 + 1, c1 - c0 + 1), dtype=src.dtype)
    row_at = 0
    for ra, rb, r_rev in _mirror_runs(r0, r1 + 1, src.shape[0]):
        rows = slice(rb, ra - 1 if ra > 0 else None, -1) if r_rev else slice(ra, rb + 1)
        col_at = 0
        for ca, cb, c_rev in _mirror_runs(c0, c1 + 1, src.shape[1]):
            cols = slice(cb, ca - 1 if ca > 0 else None, -1) if c_rev else slice(ca, cb + 1)
            patch[row_at : row_at + rb - ra + 1, col_at : col_at + cb - ca + 1] = src[rows, cols]
            col_at += cb - ca + 1
        row_at += rb - ra + 1
    return patch
