"""Sub-pixel displacement by weighted Lucas-Kanade (paper section 3.2 B, eqs. 6-11), iterated.

Once block matching has found the nominal displacement d_n in whole pixels, the other image is
translated by it (eq. 7-8: I'_2 is I_2 moved back by d_n), and what is left, d_s, is below a pixel, where
the linearised brightness constancy of eq. 9 holds. Lucas-Kanade takes d_s constant over a window S
and minimises the centre-weighted squared residual (eq. 10), in closed form (eq. 11):

    d_s = [A^T W^2 A]^-1 A^T W^2 b,   A = [grad I(x_k)]_k,   b = -[I_t(x_k)]_k.

With the reference patch T in the newer frame at X (:mod:`ground.flow.measurement`) and the older frame
sampled at X + u - Delta(u) - d (the adaptive patch of eq. 4, :mod:`ground.flow.adaptive_patch`), the
model is T(u) = J(u; d), and one step is

    s = [sum_u w(u) g g^T]^-1 sum_u w(u) g(u) (T(u) - J(u; d)),   d <- d - s,

with g = grad T the gradient of the reference patch (Scharr) and w = W^2 a Gaussian centred on the
patch. The gradients and the 2x2 matrix belong to the reference patch, so they are computed once;
each iteration only re-samples the older frame at the corrected displacement (one ``cv2.remap`` for
all points, along the deformed grid, of float32 crops of the older frame around each window: float
for exact interpolation weights, crops so that nothing image-sized is allocated per frame pair), and
stops when the step is below
``epsilon_px``: the iteration the paper's single step becomes when d_n is off by a pixel or the
texture is not linear over a pixel.

Besides d, the refinement gives what the quality figure needs: the structure tensor's smaller
eigenvalue (texture strength), the weighted residual, convergence, and the covariance of d.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from ground.flow.adaptive_patch import patch_offsets_px


@dataclass(frozen=True)
class LucasKanadeParams:
    """Lucas-Kanade refinement settings.

    Attributes:
        half_size_px: h; the window S is (2h + 1)^2 = 23 x 23 pixels.
        sigma_px: standard deviation of the centre weighting w = W^2 [px] (eq. 10). With 8 px the
            window averages slightly more pixels than a uniform 21 x 21 one (an effective 457
            against 441: that sets the noise), while the weight falls to 0.39 at the middle of the
            window's sides and 0.15 at its corners, where an unmodelled deformation (the scale
            change of a descent) does the most harm. On the cases of bench/flow.py, 19 x 19 with 6 px
            and 21 x 21 with 7 or 8 px were worse than pyramidal LK under 4 DN of noise; 25 x 25
            with 8 px was as accurate as this and 20 % slower.
        max_iterations: iterations at most.
        epsilon_px: converged once a step is shorter than this [px].
        max_correction_px: the refined displacement may differ from d_n by at most this [px]; further
            means the nominal displacement was wrong or the iteration diverged.
    """

    half_size_px: int = 11
    sigma_px: float = 8.0
    max_iterations: int = 10
    epsilon_px: float = 0.01
    max_correction_px: float = 2.0

    def __post_init__(self) -> None:
        if int(self.half_size_px) != self.half_size_px or self.half_size_px < 2:
            raise ValueError(f"half_size_px must be an integer >= 2, got {self.half_size_px}")
        if not (math.isfinite(self.sigma_px) and self.sigma_px > 0):
            raise ValueError(f"sigma_px must be positive, got {self.sigma_px}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")
        if not (self.epsilon_px > 0 and self.max_correction_px > 0):
            raise ValueError("epsilon_px and max_correction_px must be positive")

    def weights(self) -> np.ndarray:
        """(P, P) the Gaussian centre weighting w = W^2 of eq. 10 (read-only, float32)."""
        return _gaussian_window(self.half_size_px, self.sigma_px)


@functools.lru_cache(maxsize=8)
def _gaussian_window(half_size_px: int, sigma_px: float) -> np.ndarray:
    r = np.arange(-half_size_px, half_size_px + 1, dtype=np.float64)
    g = np.exp(-(r**2) / (2.0 * sigma_px**2))
    w = np.outer(g, g).astype(np.float32)
    w.flags.writeable = False
    return w


@functools.lru_cache(maxsize=8)
def _weight_sum(half_size_px: int, sigma_px: float) -> float:
    """The sum of the weights of :func:`_gaussian_window` (summed in float32, as the window is)."""
    return float(_gaussian_window(half_size_px, sigma_px).reshape(-1).sum())


@dataclass(frozen=True, eq=False)
class LucasKanadeResult:
    """Refinement of N points.

    Attributes:
        displacement_px: (N, 2) refined displacement d = d_n + d_s [px] (NaN where not inside).
        iterations: (N,) int, iterations run.
        converged: (N,) the last step was below epsilon within the allowed correction.
        residual_dn: (N,) weighted rms of T - J at the end [DN].
        texture_dn2: (N,) smaller eigenvalue of the weighted structure tensor, per unit weight
            [DN^2/px^2]: the texture strength.
        covariance_px2: (N, 2, 2) covariance of d from the residual and the structure tensor [px^2].
        inside: (N,) the window stayed inside both images.
    """

    displacement_px: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    residual_dn: np.ndarray
    texture_dn2: np.ndarray
    covariance_px2: np.ndarray
    inside: np.ndarray


def scharr_gradients(crops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Scharr derivatives [DN/px] of the interior of (N, P + 2, P + 2) uint8 crops: two (N, P, P)
    float32.

    The Scharr kernel (3, 10, 3) x (-1, 0, 1) / 32 is the most rotation-invariant 3x3 derivative,
    which matters for the sub-pixel accuracy of an oblique displacement. The crops are filtered as
    one image, side by side: the interior of each crop only reads its own pixels. Side by side, not
    stacked: OpenCV splits a filter over threads by rows, and on a tall thin image the split costs
    several times the filtering (40 us against 6 us for the 9 regions).
    """
    n, side, _ = crops.shape
    wide = np.ascontiguousarray(crops.transpose(1, 0, 2)).reshape(side, n * side)
    gx = cv2.Scharr(wide, cv2.CV_32F, 1, 0, scale=1.0 / 32.0).reshape(side, n, side)
    gy = cv2.Scharr(wide, cv2.CV_32F, 0, 1, scale=1.0 / 32.0).reshape(side, n, side)
    return gx.transpose(1, 0, 2)[:, 1:-1, 1:-1], gy.transpose(1, 0, 2)[:, 1:-1, 1:-1]


def refine(
    prev_u8: np.ndarray,
    curr_u8: np.ndarray,
    X_px: np.ndarray,
    nominal_px: np.ndarray,
    deformation_px: np.ndarray | None,
    params: LucasKanadeParams,
) -> LucasKanadeResult:
    """Eqs. 6-11, iterated, for N points.

    Args:
        prev_u8: the older frame (H, W) uint8.
        curr_u8: the newer frame (H, W) uint8, holding the reference patches.
        X_px: (N, 2) int reference patch centres in the newer frame, pixel (column, row); each must
            lie at least h + 1 pixels inside the image.
        nominal_px: (N, 2) starting displacement d_n [px] (from block matching).
        deformation_px: (N, P, P, 2) Delta(u) of the adaptive patch over the window, or None.
    """
    h = params.half_size_px
    P = 2 * h + 1
    PP = P * P
    n = X_px.shape[0]
    height, width = curr_u8.shape
    X = np.asarray(X_px, dtype=np.int64)
    X_list: list[list[int]] = X.tolist()
    crops = np.empty((n, P + 2, P + 2), dtype=np.uint8)
    for k, (x, y) in enumerate(X_list):
        crops[k] = curr_u8[y - h - 1 : y + h + 2, x - h - 1 : x + h + 2]
    T = crops[:, 1:-1, 1:-1].reshape(n, PP).astype(np.float32)
    gx, gy = scharr_gradients(crops)
    g = np.empty((n, 2, PP), dtype=np.float32)  # (n, 2, P^2): the rows of A^T (eq. 11)
    g[:, 0] = gx.reshape(n, PP)
    g[:, 1] = gy.reshape(n, PP)
    w = params.weights().reshape(-1)
    w_sum = _weight_sum(h, params.sigma_px)
    gw = g * w  # rows of A^T W^2 (eq. 11)
    gT = g.transpose(0, 2, 1)
    G = (gw @ gT).astype(np.float64)  # A^T W^2 A, (n, 2, 2)
    G00, G01, G11 = G[:, 0, 0], G[:, 0, 1], G[:, 1, 1]
    det = G00 * G11 - G01**2
    trace = G00 + G11
    texture = (0.5 * (trace - np.sqrt(np.maximum(trace**2 - 4.0 * det, 0.0)))) / w_sum
    solvable = det > 1e-9 * np.maximum(trace, 1e-12) ** 2
    adj = np.empty_like(G)
    adj[:, 0, 0], adj[:, 1, 1] = G11, G00
    adj[:, 0, 1] = adj[:, 1, 0] = -G01
    Ginv = adj / np.where(solvable, det, np.inf)[:, None, None]
    # The step s = [A^T W^2 A]^-1 A^T W^2 (T - J) of eq. 11 is K (T - J), K = G^-1 A^T W^2: (n, 2, P^2).
    K = Ginv.astype(np.float32) @ gw

    # The sampling grid of the older frame at d = 0: X + u - Delta(u) (eq. 4), in float64 until d is
    # subtracted, so that the maps are exact to float32.
    u = patch_offsets_px(h).reshape(PP, 2)
    Xf = X.astype(np.float64)
    base_x = Xf[:, 0:1] + u[None, :, 0]
    base_y = Xf[:, 1:2] + u[None, :, 1]
    reach = float(h) + 1.0
    deform_max = 0.0
    if deformation_px is not None:
        delta_x = deformation_px[..., 0]
        delta_y = deformation_px[..., 1]
        base_x -= delta_x.reshape(n, PP)
        base_y -= delta_y.reshape(n, PP)
        deform_max = math.sqrt(float((delta_x * delta_x + delta_y * delta_y).max()))
        reach += deform_max

    # Float crops of the older frame, stacked: each holds every sample its window can take while the
    # correction stays within max_correction_px (the iteration stops beyond).
    margin = math.ceil(params.max_correction_px + deform_max) + 2
    side = P + 2 * margin
    nominal = np.asarray(nominal_px, dtype=np.float64)
    finite = bool(np.isfinite(nominal).all())
    start = np.rint(X - (nominal if finite else np.nan_to_num(nominal))).astype(np.int64) - h - margin
    start_list: list[list[int]] = start.tolist()
    inner = all(c0 >= 0 and r0 >= 0 and c0 + side <= width and r0 + side <= height for c0, r0 in start_list)
    # Cut in 8 bits and converted at once: one conversion instead of one per crop.
    mosaic_u8 = (np.empty if inner else np.zeros)((n * side, side), dtype=np.uint8)
    for k, (c0, r0) in enumerate(start_list):
        x0, y0 = max(c0, 0), max(r0, 0)
        x1, y1 = min(c0 + side, width), min(r0 + side, height)
        if x1 > x0 and y1 > y0:
            mosaic_u8[k * side + y0 - r0 : k * side + y1 - r0, x0 - c0 : x1 - c0] = prev_u8[y0:y1, x0:x1]
    mosaic = mosaic_u8.astype(np.float32)
    base_x -= start[:, 0:1]
    base_y -= start[:, 1:2] - side * np.arange(n)[:, None]

    d, iterations, converged, inside, err, sampled = _iterate(
        mosaic, T, K, base_x, base_y, X_list, nominal, finite, solvable, (width, height), reach, params
    )
    # The residual of the last sampled window (the last step moved d by less than epsilon).
    residual = np.sqrt(((err * err) @ w).astype(np.float64) / w_sum)
    residual[~sampled] = np.nan
    # cov(d) = sigma^2 G^-1 (A^T W^4 A) G^-1, the weighted least-squares covariance.
    H2 = ((gw * w) @ gT).astype(np.float64)
    covariance = (residual**2)[:, None, None] * (Ginv @ H2 @ Ginv)
    d[~inside] = np.nan
    converged &= inside
    return LucasKanadeResult(
        displacement_px=d,
        iterations=iterations,
        converged=converged,
        residual_dn=residual,
        texture_dn2=texture,
        covariance_px2=covariance,
        inside=inside,
    )


def _iterate(
    mosaic: np.ndarray,
    T: np.ndarray,
    K: np.ndarray,
    base_x: np.ndarray,
    base_y: np.ndarray,
    X_list: list[list[int]],
    nominal: np.ndarray,
    finite: bool,
    solvable: np.ndarray,
    size: tuple[int, int],
    reach: float,
    params: LucasKanadeParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The iteration d <- d - K (T - J(d)) of :func:`refine`, for N points at once.

    Each pass samples every window (one ``cv2.remap``) and takes every step (one batched matmul); the
    per-point bookkeeping (in view, converged, wandered) is plain Python over the N points: for the 9
    regions a numpy call on a (9,) array costs about a microsecond, more than its arithmetic, and the
    pass needed a dozen of them. The arithmetic is the same, in float64, as the array form's.

    Args:
        mosaic: the stacked float32 crops of the older frame; base_x, base_y: (N, P^2) float64 grid
            positions in it at d = 0; T: (N, P^2) float32 reference patches; K: (N, 2, P^2) float32.
        X_list: the patch centres [[column, row], ...]; nominal: (N, 2) d_n [px] (``finite``: all
            finite); solvable: (N,) the structure tensor is invertible; size: (width, height) [px];
            reach: how far the window reaches from its centre [px].

    Returns:
        d (N, 2), iterations (N,), converged (N,), inside (N,), the last sampled T - J (N, P^2), and
        whether each window was sampled at all (N,).
    """
    n, PP = T.shape
    width, height = size
    lo_x = lo_y = reach
    hi_x, hi_y = width - 1 - reach, height - 1 - reach
    eps2 = params.epsilon_px**2
    max_corr2 = params.max_correction_px**2
    nominal_list: list[list[float]] = nominal.tolist()
    d_list = [list(row) for row in nominal_list]
    # A window whose d_n is not finite is never sampled (it is out of view); its map reads d = 0.
    d_map = nominal.copy() if finite else np.nan_to_num(nominal)
    iterations = [0] * n
    converged = [False] * n
    inside = [True] * n
    sampled = [False] * n
    active = [k for k, ok in enumerate(solvable.tolist()) if ok]
    # One map row per window: OpenCV splits a remap over threads by rows, and on (N P, P) maps the
    # split costs three times the sampling.
    map_x = np.empty((n, PP), dtype=np.float32)
    map_y = np.empty((n, PP), dtype=np.float32)
    J = np.empty((n, PP), dtype=np.float32)
    e = np.empty((n, PP), dtype=np.float32)
    err = np.zeros((n, PP), dtype=np.float32)
    step = np.empty((n, 2, 1), dtype=np.float32)
    e3 = e[:, :, None]
    for _ in range(params.max_iterations):
        in_view = []
        for k in active:
            X_k, d_k = X_list[k], d_list[k]
            cx, cy = X_k[0] - d_k[0], X_k[1] - d_k[1]
            if lo_x <= cx <= hi_x and lo_y <= cy <= hi_y:
                in_view.append(k)
            else:
                inside[k] = False
        active = in_view
        if not active:
            break
        np.subtract(base_x, d_map[:, 0:1], out=map_x, casting="same_kind")
        np.subtract(base_y, d_map[:, 1:2], out=map_y, casting="same_kind")
        cv2.remap(mosaic, map_x, map_y, cv2.INTER_LINEAR, dst=J, borderMode=cv2.BORDER_REPLICATE)
        np.subtract(T, J, out=e)
        if len(active) == n:
            err, e = e, err
            e3 = e[:, :, None]
            np.matmul(K, err[:, :, None], out=step)
        else:
            rows = np.array(active)
            err[rows] = e[rows]
            np.matmul(K, e3, out=step)
        steps: list[list[float]] = step.reshape(n, 2).tolist()
        still = []
        for k in active:
            sx, sy = steps[k]
            d_k, nom_k = d_list[k], nominal_list[k]
            dx, dy = d_k[0] - sx, d_k[1] - sy
            d_k[0], d_k[1] = dx, dy
            sampled[k] = True
            iterations[k] += 1
            mx, my = dx - nom_k[0], dy - nom_k[1]
            wandered = mx * mx + my * my > max_corr2
            done = sx * sx + sy * sy < eps2
            converged[k] = done and not wandered
            if not (done or wandered):
                still.append(k)
        d_map[active] = [d_list[k] for k in active]
        active = still
    return (
        np.array(d_list, dtype=np.float64).reshape(n, 2),
        np.array(iterations, dtype=np.int64),
        np.array(converged, dtype=bool),
        np.array(inside, dtype=bool),
        err,
        np.array(sampled, dtype=bool),
    )
