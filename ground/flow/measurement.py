"""One optic-flow measurement between two images (paper section 3, Fig. 3, without the Kalman filter).

For each point: the search centre (eq. 1, given), block matching with the adaptive patch and
progressive enlargement of the search area (eqs. 2-5), Lucas-Kanade refinement of the translated
image (eqs. 6-11), and the quality figure. :func:`measure` works on any two 8-bit grey images;
:class:`ground.flow.pipeline.PredictiveFlow` adds the prediction and the per-vector Kalman filter.

Conventions (those of OFNAV_FLOW_FIELD, see :class:`protocol.mavlink.messages.FlowFieldMessage`):

- positions are in the NEWER image ``curr``, in centred image coordinates [px]: x to the right, y
  down, the origin at the image centre ((W - 1)/2, (H - 1)/2) in pixel (column, row) coordinates;
- the displacement d of a point is from the older image ``prev`` to the newer: the scene point seen
  at x in ``curr`` was at x - d in ``prev``; flow = d / (time of curr - time of prev).

The paper finds a patch of the reference image I_1 in the next image I_2. Here the reference patch is
taken in the newer image at the measurement point and searched for in the older one: the same
equations with the roles of the two images exchanged and d negated, so that each vector is the flow
at a fixed image position in the newer frame (where eq. 14, used downstream, is evaluated) rather than
at a position that moves with the scene. Points are snapped to the nearest pixel centre, so the
reference patch is read without interpolation; the reported positions are the snapped ones.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from ground.flow.adaptive_patch import max_deformation_px, rotation_deformation_px, sample_patches
from ground.flow.block_matching import BlockMatchParams, block_match
from ground.flow.lucas_kanade import LucasKanadeParams, refine
from ground.flow.quality import QualityParams, noise_from_residuals, quality_figure
from protocol.camera import CameraModel


@dataclass(frozen=True)
class MeasureParams:
    """Settings of one measurement.

    Attributes:
        block: block matching (eqs. 2-3).
        lucas_kanade: sub-pixel refinement (eqs. 6-11).
        quality: the quality figure.
        default_radius_px: search radius when the caller gives none.
        min_deformation_px: an adaptive-patch deformation smaller than this everywhere is ignored
            (the patch is read on the plain grid, which is exact and cheaper) [px].
    """

    block: BlockMatchParams = field(default_factory=BlockMatchParams)
    lucas_kanade: LucasKanadeParams = field(default_factory=LucasKanadeParams)
    quality: QualityParams = field(default_factory=QualityParams)
    default_radius_px: int = 12
    min_deformation_px: float = 0.02

    def __post_init__(self) -> None:
        if int(self.default_radius_px) != self.default_radius_px or self.default_radius_px < 1:
            raise ValueError(f"default_radius_px must be an integer >= 1, got {self.default_radius_px}")
        if not self.min_deformation_px >= 0:
            raise ValueError(f"min_deformation_px must be >= 0, got {self.min_deformation_px}")

    @property
    def margin_px(self) -> int:
        """How far inside the image a point must be for its reference patch and gradients [px]."""
        return max(self.block.half_size_px, self.lucas_kanade.half_size_px) + 1


@dataclass(frozen=True, eq=False)
class Measurement:
    """The optic flow of N points between two images (shapes (N,) unless stated).

    Attributes:
        positions_px: (N, 2) positions in the newer image, centred coordinates [px] (snapped to
            pixel centres).
        displacement_px: (N, 2) d = d_n + d_s from the older image to the newer [px] (NaN where the
            patch left the image).
        nominal_px: (N, 2) int, d_n from block matching [px].
        subpixel_px: (N, 2) d_s = d - d_n [px].
        search_centre_px: (N, 2) int, the predicted displacement the search was centred on [px].
        search_radius_px: int, the final search radius [px].
        search_enlarged: the search area was enlarged.
        sad_dn: best SAD per pixel [DN]; sad_threshold_dn: its threshold [DN].
        texture_dn2: structure tensor's smaller eigenvalue per unit weight [DN^2/px^2].
        lk_residual_dn: weighted rms Lucas-Kanade residual [DN].
        lk_iterations: int, Lucas-Kanade iterations.
        converged: the refinement converged.
        covariance_px2: (N, 2, 2) covariance of the displacement [px^2].
        out_of_image: the patch or its search area left the image.
        low_texture: too little texture.
        quality: in [0, 1].
        valid: usable.
    """

    positions_px: np.ndarray
    displacement_px: np.ndarray
    nominal_px: np.ndarray
    subpixel_px: np.ndarray
    search_centre_px: np.ndarray
    search_radius_px: np.ndarray
    search_enlarged: np.ndarray
    sad_dn: np.ndarray
    sad_threshold_dn: np.ndarray
    texture_dn2: np.ndarray
    lk_residual_dn: np.ndarray
    lk_iterations: np.ndarray
    converged: np.ndarray
    covariance_px2: np.ndarray
    out_of_image: np.ndarray
    low_texture: np.ndarray
    quality: np.ndarray
    valid: np.ndarray

    def __len__(self) -> int:
        return int(self.positions_px.shape[0])


def check_image(name: str, image: object, min_side_px: int) -> np.ndarray:
    """``image`` as a 2-D uint8 array, or ValueError saying what is wrong with it."""
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8 or image.ndim != 2:
        raise ValueError(f"{name} must be a 2-D uint8 grey image, got {image.dtype} with shape {image.shape}")
    if min(image.shape) < min_side_px:
        size = f"{image.shape[1]}x{image.shape[0]}"
        raise ValueError(f"{name} is {size}: need at least {min_side_px} px a side")
    return image


def _as_points(name: str, value: object, n: int | None) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2 or (n is not None and a.shape[0] != n):
        want = "(N, 2)" if n is None else f"({n}, 2)"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def measure(
    prev: np.ndarray,
    curr: np.ndarray,
    points_px: np.ndarray,
    predicted_px: np.ndarray | None = None,
    gyro: np.ndarray | None = None,
    dt: float | None = None,
    *,
    search_radius_px: int | np.ndarray | None = None,
    camera: CameraModel | None = None,
    params: MeasureParams | None = None,
) -> Measurement:
    """The optic flow at ``points_px`` between two images (see the module docstring for conventions).

    Args:
        prev, curr: (H, W) uint8 grey images, older and newer, of the same size.
        points_px: (N, 2) positions in ``curr``, centred image coordinates [px].
        predicted_px: (N, 2) predicted displacement d_pred [px] (eq. 1); None: zero.
        gyro: (3,) camera angular rate Omega_C [rad/s], camera axes (x right, y down, z along the
            optical axis), for the adaptive patch (eqs. 4-5); None: the patch is not deformed.
        dt: the frame interval [s]; needed with ``gyro``.
        search_radius_px: starting block-matching radius, scalar or (N,) [px]; None:
            ``params.default_radius_px``.
        camera: the camera (its focal length scales the adaptive patch); None: the default 320x240
            camera of :mod:`protocol.camera`.
        params: settings; None: the defaults.

    Raises:
        ValueError: images that are not 2-D uint8 of one size, points or predictions of the wrong
            shape or not finite, a gyro rate without a positive interval.
    """
    params = params if params is not None else _default_params()
    camera = camera if camera is not None else _default_camera()
    margin = params.margin_px
    prev = check_image("prev", prev, 2 * margin + 1)
    curr = check_image("curr", curr, 2 * margin + 1)
    if prev.shape != curr.shape:
        raise ValueError(f"prev and curr differ in size: {prev.shape} and {curr.shape}")
    points = _as_points("points_px", points_px, None)
    n = points.shape[0]
    if n == 0:
        raise ValueError("points_px is empty")
    predicted = np.zeros((n, 2)) if predicted_px is None else _as_points("predicted_px", predicted_px, n)
    omega_C = None
    if gyro is not None:
        omega_C = np.asarray(gyro, dtype=float)
        if omega_C.shape != (3,) or not np.all(np.isfinite(omega_C)):
            raise ValueError(f"gyro must be a finite (3,) rate, got {gyro!r}")
        if dt is None or not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"the adaptive patch needs a positive frame interval dt, got {dt!r}")
    if search_radius_px is None:
        search_radius_px = params.default_radius_px
    if isinstance(search_radius_px, int):
        radius = np.full(n, search_radius_px, dtype=np.int64)
        too_small = search_radius_px < 1
    else:
        radius = np.broadcast_to(np.asarray(search_radius_px), (n,)).astype(np.int64)
        too_small = bool(np.any(radius < 1))
    if too_small:
        raise ValueError(f"search radii must be >= 1, got {search_radius_px!r}")

    height, width = curr.shape
    principal = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    X_all = np.rint(points + principal).astype(np.int64)
    positions = X_all - principal
    centre_d = np.rint(predicted).astype(np.int64)
    # A point predicted to have come from outside the older image cannot be matched there.
    lk_margin = params.lucas_kanade.half_size_px + 1
    came_from = X_all - centre_d
    in_frame = (
        (X_all.min(axis=1) >= margin)
        & (X_all[:, 0] <= width - 1 - margin)
        & (X_all[:, 1] <= height - 1 - margin)
        & (came_from.min(axis=1) >= lk_margin)
        & (came_from[:, 0] <= width - 1 - lk_margin)
        & (came_from[:, 1] <= height - 1 - lk_margin)
    )

    displacement = np.full((n, 2), np.nan)
    nominal = np.zeros((n, 2), dtype=np.int64)
    final_radius = radius.copy()
    enlarged = np.zeros(n, dtype=bool)
    sad = np.full(n, np.inf)
    threshold = np.full(n, np.nan)
    texture = np.zeros(n)
    residual = np.full(n, np.nan)
    iterations = np.zeros(n, dtype=np.int64)
    converged = np.zeros(n, dtype=bool)
    covariance = np.full((n, 2, 2), np.nan)
    inside = np.zeros(n, dtype=bool)
    found = np.zeros(n, dtype=bool)

    idx = np.flatnonzero(in_frame)
    if idx.size:
        # Index by a slice when every point takes part: no copies of the (N, ...) arrays.
        sel: slice | np.ndarray = slice(None) if idx.size == n else idx
        X = X_all[sel]
        nu = params.block.half_size_px
        h = params.lucas_kanade.half_size_px
        deformation = None
        if omega_C is not None:
            assert dt is not None, "a gyro rate comes with a checked positive dt"
            h_max = max(nu, h)
            full = rotation_deformation_px(positions[sel], h_max, omega_C, float(dt), camera.beta)
            if float(np.max(max_deformation_px(full))) >= params.min_deformation_px:
                deformation = full

        # Reference patches for block matching, on the grid deformed by +Delta (eq. 4). An 8-bit remap
        # places samples to 1/32 px, plenty for whole-pixel matching.
        if deformation is not None:
            k = max(nu, h) - nu
            d_bm = deformation[:, k : k + 2 * nu + 1, k : k + 2 * nu + 1]
            templates = sample_patches(curr, X, nu, d_bm)
        else:
            templates = np.empty((idx.size, 2 * nu + 1, 2 * nu + 1), dtype=np.uint8)
            for j, (x, y) in enumerate(X.tolist()):
                templates[j] = curr[y - nu : y + nu + 1, x - nu : x + nu + 1]

        # Search centres X - d_pred in the older image (inside it, see above).
        bm = block_match(prev, templates, came_from[sel], radius[sel], params.block)
        nominal_sel = centre_d[sel] + bm.offset_px
        nominal[sel] = nominal_sel
        final_radius[sel] = bm.radius_px
        enlarged[sel] = bm.enlarged
        sad[sel] = bm.sad_dn
        threshold[sel] = bm.threshold_dn
        found[sel] = bm.found

        d_lk = None
        if deformation is not None:
            k = max(nu, h) - h
            d_lk = deformation[:, k : k + 2 * h + 1, k : k + 2 * h + 1]
        run = np.flatnonzero(bm.inside)
        if run.size:
            every = run.size == idx.size
            lk = refine(
                prev,
                curr,
                X if every else X[run],
                nominal_sel.astype(float) if every else nominal_sel[run].astype(float),
                d_lk if every or d_lk is None else d_lk[run],
                params.lucas_kanade,
            )
            target = sel if every else idx[run]
            displacement[target] = lk.displacement_px
            iterations[target] = lk.iterations
            converged[target] = lk.converged
            residual[target] = lk.residual_dn
            texture[target] = lk.texture_dn2
            covariance[target] = lk.covariance_px2
            inside[target] = lk.inside

    noise = noise_from_residuals(residual)
    noise = 0.0 if not math.isfinite(noise) else noise
    q = quality_figure(texture, sad, threshold, noise, covariance, converged, inside, found, params.quality)
    displacement[~inside] = np.nan
    return Measurement(
        positions_px=positions,
        displacement_px=displacement,
        nominal_px=nominal,
        subpixel_px=displacement - nominal,
        search_centre_px=centre_d,
        search_radius_px=final_radius,
        search_enlarged=enlarged,
        sad_dn=sad,
        sad_threshold_dn=threshold,
        texture_dn2=texture,
        lk_residual_dn=residual,
        lk_iterations=iterations,
        converged=converged,
        covariance_px2=covariance,
        out_of_image=~inside,
        low_texture=q.low_texture & inside,
        quality=q.quality,
        valid=q.valid,
    )


@functools.lru_cache(maxsize=1)
def _default_params() -> MeasureParams:
    """The default settings (frozen: one instance serves every call)."""
    return MeasureParams()


@functools.lru_cache(maxsize=1)
def _default_camera() -> CameraModel:
    """The default camera (frozen: one instance serves every call)."""
    return CameraModel()
