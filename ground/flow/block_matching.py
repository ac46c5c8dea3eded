"""Nominal displacement by block matching (paper section 3.2 A, eqs. 2-3), with progressive enlargement.

For each point the reference patch (2 nu + 1)^2 is compared with every candidate position of a search
area of radius r around the predicted position by the sum of absolute differences,

    SAD(X, d) = sum_{i,j = -nu..nu} | I_ref(X + (i, j)) - I_other(X + (i, j) - d) |          (eq. 2)
    d_n = argmin_{d in SA} SAD(X, d)                                                          (eq. 3)

(written with the reference patch in the newer frame, see :mod:`ground.flow.measurement`; the reference
patch may be deformed by the rotation, :mod:`ground.flow.adaptive_patch`, eq. 4). When the best SAD,
per pixel, is above a threshold, or the best candidate lies on the edge of the search area (the true
minimum may lie beyond), the area is enlarged progressively (r, 2r, 4r, ...) up to a bound: the
paper's treatment of optic-flow discontinuities and bad predictions.

The threshold adapts to the patch: the SAD per pixel between the patch and itself shifted by one
pixel measures how fast its texture decorrelates; a correct match, at most half a pixel off the
integer grid, stays below that plus the sensor noise, and a wrong one lies well above it.

The SAD of all candidates of all points of one radius is computed at once: the candidate patches
are gathered into one (candidates, pixels) uint8 array, differenced with the repeated reference
patches by ``cv2.absdiff`` and summed by ``cv2.reduce``: exact integer SAD, about 65 us for 9 points
at r = 3.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from numpy.lib.stride_tricks import as_strided


@dataclass(frozen=True)
class BlockMatchParams:
    """Block matching settings.

    Attributes:
        half_size_px: nu; the patch is (2 nu + 1)^2 = 15 x 15 pixels by default, about 1/20 of the
            image width: large enough to be distinctive on grass or gravel at 1.5 m, small enough that
            the flow is nearly uniform over it.
        max_radius_px: bound of the progressive enlargement; 48 px covers the largest displacement a
            region 53 px from the image side can have and stay in view.
        sad_ratio: the SAD threshold is ``sad_ratio`` times the patch's one-pixel self-SAD ...
        noise_floor_dn: ... plus this [DN per pixel]: the mean absolute difference of two frames'
            read noise (2 DN rms each: 2.3 DN) with margin.
    """

    half_size_px: int = 7
    max_radius_px: int = 48
    sad_ratio: float = 1.0
    noise_floor_dn: float = 4.0

    def __post_init__(self) -> None:
        if int(self.half_size_px) != self.half_size_px or self.half_size_px < 1:
            raise ValueError(f"half_size_px must be an integer >= 1, got {self.half_size_px}")
        if int(self.max_radius_px) != self.max_radius_px or self.max_radius_px < 1:
            raise ValueError(f"max_radius_px must be an integer >= 1, got {self.max_radius_px}")
        if not (math.isfinite(self.sad_ratio) and self.sad_ratio > 0):
            raise ValueError(f"sad_ratio must be positive, got {self.sad_ratio}")
        if not (math.isfinite(self.noise_floor_dn) and self.noise_floor_dn >= 0):
            raise ValueError(f"noise_floor_dn must be >= 0, got {self.noise_floor_dn}")


@dataclass(frozen=True, eq=False)
class BlockMatchResult:
    """Block matching of N points.

    Attributes:
        offset_px: (N, 2) int, the correction to the search centre's displacement [px]: the nominal
            displacement is d_n = d_centre + offset_px (the best patch in the searched image lies at
            the search centre minus ``offset_px``).
        sad_dn: (N,) best SAD per pixel [DN] (inf where no candidate was inside the image).
        threshold_dn: (N,) the SAD threshold of each point [DN].
        radius_px: (N,) int, the final search radius.
        enlarged: (N,) the search area was enlarged.
        found: (N,) the best SAD is below the threshold and not on the edge of the area.
        inside: (N,) at least one candidate patch lay wholly inside the image.
    """

    offset_px: np.ndarray
    sad_dn: np.ndarray
    threshold_dn: np.ndarray
    radius_px: np.ndarray
    enlarged: np.ndarray
    found: np.ndarray
    inside: np.ndarray


def self_sad_dn(templates: np.ndarray) -> np.ndarray:
    """(N,) mean SAD per pixel [DN] between each patch (N, P, P) and itself shifted by one pixel
    (the average of the horizontal and vertical shifts)."""
    t = templates.astype(np.int16)
    _, P, Q = t.shape
    # The integer sums are exact in float64: the same means as np.mean's.
    dx = np.abs(t[:, :, 1:] - t[:, :, :-1]).sum(axis=(1, 2)) / (P * (Q - 1))
    dy = np.abs(t[:, 1:, :] - t[:, :-1, :]).sum(axis=(1, 2)) / ((P - 1) * Q)
    mean: npt.NDArray[np.float64] = 0.5 * (dx + dy)
    return mean


def sad_maps(image: np.ndarray, templates: np.ndarray, centres_px: np.ndarray, radius_px: int) -> np.ndarray:
    """Eq. 2 over a square search area: (N, 2r + 1, 2r + 1) int32 SAD [DN, summed over the patch].

    Element [k, a, b] is the SAD of patch k against the patch of ``image`` centred at
    ``centres_px[k] + (b - r, a - r)`` (pixel column, row). Where the search window reaches past the
    image, it reads zeros (those candidates are masked by the caller, never matched). Each window is
    cut out of the image, so that nothing image-sized is allocated per call.
    """
    n, P, _ = templates.shape
    nu, r = P // 2, radius_px
    side = 2 * r + P
    height, width = image.shape
    corners: list[list[int]] = (np.asarray(centres_px, dtype=np.int64) - (r + nu)).tolist()
    if all(c0 >= 0 and r0 >= 0 and c0 + side <= width and r0 + side <= height for c0, r0 in corners):
        windows = np.empty((n, side, side), dtype=np.uint8)
        for k, (c0, r0) in enumerate(corners):
            windows[k] = image[r0 : r0 + side, c0 : c0 + side]
    else:
        windows = np.zeros((n, side, side), dtype=np.uint8)
        for k, (c0, r0) in enumerate(corners):
            x0, y0 = max(c0, 0), max(r0, 0)
            x1, y1 = min(c0 + side, width), min(r0 + side, height)
            if x1 > x0 and y1 > y0:
                windows[k, y0 - r0 : y1 - r0, x0 - c0 : x1 - c0] = image[y0:y1, x0:x1]
    m = (2 * r + 1) ** 2
    s0, s1, s2 = windows.strides
    view = as_strided(windows, (n, 2 * r + 1, 2 * r + 1, P, P), (s0, s1, s2, s1, s2), writeable=False)
    candidates = np.ascontiguousarray(view).reshape(n * m, P * P)
    reference = np.repeat(templates.reshape(n, 1, P * P), m, axis=1).reshape(n * m, P * P)
    sad = cv2.reduce(cv2.absdiff(candidates, reference), 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S)
    return sad.reshape(n, 2 * r + 1, 2 * r + 1)


def _inside_mask(centres_px: np.ndarray, radius_px: int, nu: int, width: int, height: int) -> np.ndarray:
    """(N, 2r + 1, 2r + 1): the candidate patch lies wholly inside the image."""
    d = np.arange(-radius_px, radius_px + 1)
    cx = centres_px[:, 0:1] + d[None, :]
    cy = centres_px[:, 1:2] + d[None, :]
    ok_x = (cx >= nu) & (cx <= width - 1 - nu)
    ok_y = (cy >= nu) & (cy <= height - 1 - nu)
    return ok_y[:, :, None] & ok_x[:, None, :]


@functools.lru_cache(maxsize=16)
def _tie_break(radius_px: int) -> np.ndarray:
    """(2r + 1, 2r + 1) a penalty far below one SAD step, growing with the distance from the centre."""
    d = np.arange(-radius_px, radius_px + 1)
    penalty = 1e-8 * (d[:, None] ** 2 + d[None, :] ** 2)
    penalty.flags.writeable = False
    return penalty


def block_match(
    image: np.ndarray,
    templates: np.ndarray,
    centres_px: np.ndarray,
    radius_px: np.ndarray,
    params: BlockMatchParams,
) -> BlockMatchResult:
    """Eqs. 2-3 with progressive enlargement of the search area, for N points.

    Args:
        image: the (H, W) uint8 image searched.
        templates: (N, P, P) uint8 reference patches, P = 2 nu + 1.
        centres_px: (N, 2) int search centres in the searched image, pixel (column, row).
        radius_px: (N,) int starting radius of each search.

    The SAD maps of each radius are computed for all its points at once; what follows the argmin
    (edge, threshold, enlargement) is plain Python over the points: for the 9 regions a numpy call
    on a (9,) array costs about a microsecond, more than its arithmetic, and it took a score of them.
    """
    n, P, _ = templates.shape
    nu = P // 2
    height, width = image.shape
    centres = np.asarray(centres_px, dtype=np.int64)
    max_radius = int(params.max_radius_px)
    radius: list[int] = np.minimum(np.asarray(radius_px, dtype=np.int64), max_radius).tolist()
    threshold = params.sad_ratio * self_sad_dn(templates) + params.noise_floor_dn
    threshold_list: list[float] = threshold.tolist()
    offset = [[0, 0] for _ in range(n)]
    best_sad = [math.inf] * n
    enlarged = [False] * n
    found = [False] * n
    inside = [False] * n
    todo = list(range(n))
    scale = 1.0 / (P * P)
    while todo:
        groups: dict[int, list[int]] = {}
        for k in todo:
            groups.setdefault(radius[k], []).append(k)
        todo = []
        for r in sorted(groups):
            group = groups[r]
            everyone = len(group) == n
            c = centres if everyone else centres[group]
            sad = sad_maps(image, templates if everyone else templates[group], c, r) * scale
            lo_x, lo_y = (int(v) for v in c.min(axis=0))
            hi_x, hi_y = (int(v) for v in c.max(axis=0))
            if (
                lo_x - r - nu < 0
                or lo_y - r - nu < 0
                or hi_x + r + nu > width - 1
                or hi_y + r + nu > height - 1
            ):
                mask = _inside_mask(c, r, nu, width, height)
                sad[~mask] = np.inf
                any_inside = np.asarray(mask.reshape(len(group), -1).any(axis=1)).tolist()
            else:
                any_inside = [True] * len(group)
            # Ties (flat texture) go to the candidate nearest the prediction.
            sad += _tie_break(r)
            flat_sad = sad.reshape(len(group), -1)
            flat = flat_sad.argmin(axis=1)
            best: list[float] = np.take_along_axis(flat_sad, flat[:, None], axis=1)[:, 0].tolist()
            side = 2 * r + 1
            for j, (k, f) in enumerate(zip(group, flat.tolist(), strict=True)):
                a, b = divmod(f, side)
                offset[k] = [b - r, a - r]
                best_sad[k] = best[j]
                inside[k] = any_inside[j]
                on_edge = max(abs(b - r), abs(a - r)) == r
                good = best[j] <= threshold_list[k] and not on_edge and any_inside[j]
                found[k] = good
                if not good and any_inside[j] and r < max_radius:
                    todo.append(k)
                    radius[k] = min(2 * r, max_radius)
                    enlarged[k] = True
        todo.sort()
    # The search maps moved the patch in the other image by +offset: the displacement changes by -offset.
    return BlockMatchResult(
        offset_px=-np.array(offset, dtype=np.int64).reshape(n, 2),
        sad_dn=np.array(best_sad, dtype=np.float64),
        threshold_dn=threshold,
        radius_px=np.array(radius, dtype=np.int64),
        enlarged=np.array(enlarged, dtype=bool),
        found=np.array(found, dtype=bool),
        inside=np.array(inside, dtype=bool),
    )
