"""The adaptive patch (paper eqs. 4-5): the patch shape deformed by the rotational flow of the gyro rates.

Under rotation the patch around a point does not just translate: a yaw turns it, a roll or pitch
shears and stretches it, by the rotational flow field of eq. 14 (the matrix phi of eq. 5, which is
:func:`protocol.camera.rotational_flow_matrices`). Eq. 4 samples the other image along that field,
relative to the patch centre:

    I_2( X + u + [phi(X + u) - phi(X)] Omega dt + d )                                       (eq. 4)

Here the reference patch is in the newer frame at X (see :mod:`ground.flow.measurement`), so the older
frame is sampled at X + u - Delta(u) - d, with

    Delta(u) = [phi(X + u) - phi(X)] Omega_C dt   [px],                                    (eq. 4-5)

the rotational displacement of the patch pixel u relative to the centre. Both stages use it: the
block matching compares the reference patch with the older frame on the deformed grid (sampled once
per point, by warping the reference patch by +Delta, so that the integer search slides a correctly
shaped patch), and the Lucas-Kanade refinement samples the older frame at X + u - Delta(u) - d with
``cv2.remap``.
"""

from __future__ import annotations

import functools
from typing import overload

import cv2
import numpy as np
import numpy.typing as npt


@functools.lru_cache(maxsize=8)
def patch_offsets_px(half_size_px: int) -> np.ndarray:
    """(P, P, 2) offsets u = (x, y) of the pixels of a (2h + 1)^2 patch from its centre [px], read-only.

    Indexed [row, column]: ``u[j, i] = (i - h, j - h)``, x to the right, y down.
    """
    r = np.arange(-half_size_px, half_size_px + 1, dtype=np.float64)
    u = np.stack(np.meshgrid(r, r, indexing="xy"), axis=-1)
    u.flags.writeable = False
    return u


def rotation_deformation_px(
    points_xy: np.ndarray, half_size_px: int, omega_C: np.ndarray, dt_s: float, beta: float
) -> np.ndarray:
    """Delta(u) of eqs. 4-5 over a patch around each point.

    The rotational flow phi(x, y) Omega of eq. 5 is quadratic in (x, y), so its difference over the
    patch is exactly its gradient at the centre applied to u plus the quadratic terms:

        Delta_x(u) = [(b y Wx - 2 b x Wy) ux + (b x Wx + Wz) uy + b ux uy Wx - b ux^2 Wy] dt
        Delta_y(u) = [(-b y Wy - Wz) ux + (2 b y Wx - b x Wy) uy + b uy^2 Wx - b ux uy Wy] dt

    with b = beta, (x, y) the centre and (Wx, Wy, Wz) = Omega_C; this costs a few array operations
    where evaluating :func:`protocol.camera.rotational_flow_matrices` at every pixel costs a matrix
    per pixel (the two agree to rounding, tests/test_flow_stages.py).

    Args:
        points_xy: (N, 2) patch centres X, centred image coordinates [px].
        half_size_px: h, the patch is (2h + 1) x (2h + 1).
        omega_C: (3,) camera angular rate [rad/s], camera axes.
        dt_s: frame interval [s].
        beta: inverse focal length [1/px].

    Returns:
        (N, P, P, 2) rotational displacement of each patch pixel minus that of the centre [px].
    """
    X = np.asarray(points_xy, dtype=float)
    wx, wy, wz = (float(w) * dt_s for w in np.asarray(omega_C, dtype=float))
    ux, uy, uxuy, uxux, uyuy = _patch_monomials(half_size_px)
    n, P = X.shape[0], 2 * half_size_px + 1
    b = beta
    # The four coefficients of each centre, in Python floats (the same float64 arithmetic): for the
    # 9 regions, a numpy call on a (9,) array costs more than its arithmetic, and this took twelve.
    coefficients = np.array(
        [
            (b * y * wx - 2 * b * x * wy, b * x * wx + wz, -b * y * wy - wz, 2 * b * y * wx - b * x * wy)
            for x, y in X.tolist()
        ]
    ).reshape(n, 4)
    out = np.empty((n, P * P, 2))
    # Term by term in the order of the formulas above, on (N, P^2) with the patch flattened: numpy's
    # per-element loop then runs along the whole patch, not along one row of it.
    linear = np.multiply(coefficients[:, 0:1], ux)
    linear += np.multiply(coefficients[:, 1:2], uy)
    np.add(linear, b * (uxuy * wx - uxux * wy), out=out[..., 0])
    np.multiply(coefficients[:, 2:3], ux, out=linear)
    linear += np.multiply(coefficients[:, 3:4], uy)
    np.add(linear, b * (uyuy * wx - uxuy * wy), out=out[..., 1])
    return out.reshape(n, P, P, 2)


@functools.lru_cache(maxsize=8)
def _patch_monomials(half_size_px: int) -> tuple[np.ndarray, ...]:
    """(ux, uy, ux uy, ux^2, uy^2) over a (2h + 1)^2 patch, each (P^2,) in row-major pixel order,
    read-only."""
    u = patch_offsets_px(half_size_px).reshape(-1, 2)
    ux, uy = np.ascontiguousarray(u[:, 0]), np.ascontiguousarray(u[:, 1])
    monomials = (ux, uy, ux * uy, ux * ux, uy * uy)
    for m in monomials:
        m.flags.writeable = False
    return monomials


def sample_patches(
    image: np.ndarray, centres_px: np.ndarray, half_size_px: int, deformation_px: np.ndarray | None
) -> np.ndarray:
    """Bilinear samples of ``image`` on (deformed) patch grids, in one ``cv2.remap`` call.

    Sample (k, j, i) is taken at ``centres_px[k] + u[j, i] + deformation_px[k, j, i]`` (pixel column,
    row coordinates). ``cv2.remap`` interpolates a float32 image with exact weights; on an 8-bit
    image it rounds the sub-pixel position to 1/32 px (enough for block matching, too coarse for the
    refinement).

    Args:
        image: (H, W) uint8 or float32 image.
        centres_px: (N, 2) patch centres, pixel (column, row) coordinates (sub-pixel allowed).
        half_size_px: h of the (2h + 1)^2 patch.
        deformation_px: (N, P, P, 2) offsets added to the grid [px], or None for a plain grid.

    Returns:
        (N, P, P) samples of the image's type; samples outside the image replicate its border
        (callers check that the patch is inside).
    """
    centres = np.asarray(centres_px, dtype=np.float64)
    u = patch_offsets_px(half_size_px)
    # x and y apart: on (N, P, P, 2) numpy's per-element loop would run along the last axis, 2 long.
    grid_x = centres[:, 0, None, None] + u[..., 0]
    grid_y = centres[:, 1, None, None] + u[..., 1]
    if deformation_px is not None:
        grid_x += deformation_px[..., 0]
        grid_y += deformation_px[..., 1]
    return remap_grid(image, grid_x.astype(np.float32), grid_y.astype(np.float32))


def remap_grid(image: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """``image`` sampled bilinearly at (map_x, map_y), two (N, P, P) float32 arrays of pixel (column,
    row) positions: (N, P, P), the border replicated.

    The maps are handed over one patch a row, (N, P P): OpenCV splits a remap over threads by rows,
    and on (N P, P) maps the split costs three times the sampling of the 9 regions' patches.
    """
    n, P, Q = map_x.shape
    out = cv2.remap(
        image,
        map_x.reshape(n, P * Q),
        map_y.reshape(n, P * Q),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return out.reshape(n, P, Q)


@overload
def max_deformation_px(deformation_px: np.ndarray) -> np.ndarray: ...
@overload
def max_deformation_px(deformation_px: None) -> None: ...
def max_deformation_px(deformation_px: np.ndarray | None) -> np.ndarray | None:
    """(N,) largest |Delta(u)| over each patch [px], or None without a deformation."""
    if deformation_px is None:
        return None
    dx, dy = deformation_px[..., 0], deformation_px[..., 1]
    largest_squared_px2: npt.NDArray[np.float64] = (dx * dx + dy * dy).max(axis=(1, 2))
    return np.sqrt(largest_squared_px2)
