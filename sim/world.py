"""The ground the downward camera sees: flat textured planes built from real photographic texture.

The ground is the world plane z = 0 (world NED, :mod:`protocol.conventions`). A
:class:`GroundTexture` is an 8-bit grey image laid flat on that plane, seen from above as a map with
north up and east to the right:

    texel column c grows to the east, texel row r grows to the south, and the centre of texel
    (row r, col c) lies at  north = origin_n - r * s,  east = origin_e + c * s,   s = metres_per_texel.

So the image, displayed the usual way (row 0 at the top), is the ground as seen from above by an
observer facing north; north x east = down keeps the frame right-handed. Beyond its edges the texture
is mirror-wrapped (reflected about its border, then again, without end), so any flight stays over
textured ground.

Grounds (:func:`make_ground`, source images in ``sim/textures``, see its README.md):

- ``"grass"``: an outdoor field about 20 m x 20 m at 5 mm per texel, a seamless mosaic of randomly
  flipped and rotated crops of a grass photograph with patches of gravel (bare soil).
- ``"outdoor_low_texture"``: the same kind of field at under a third of the contrast, smoothed: the
  paper's poorly textured play-ground (section 6.3).
- ``"indoor_floor"``: a nearly uniform exhibition-hall floor with a few textured objects (posters,
  patches of brick and gravel) laid within 3 m of the take-off point, as in the paper's indoor flight
  (section 6.4, Fig. 11).

:func:`checkerboard` makes a synthetic ground for tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

#: Directory of the photographic source textures (8-bit grey PNG).
TEXTURE_DIR = Path(__file__).resolve().parent / "textures"

#: Names accepted by :func:`make_ground`.
GROUND_NAMES = ("grass", "outdoor_low_texture", "indoor_floor")

#: Source textures available to :func:`load_texture`.
TEXTURE_NAMES = ("grass", "gravel", "brick", "camera", "coins")

#: The pyramid stops once a level's shorter side would fall below this many texels.
_MIN_PYRAMID_SIDE_TEXELS = 32


@dataclass(frozen=True, eq=False)
class GroundObject:
    """A flat rectangular object lying on the ground (a poster, a mat), for tests and metrics.

    Attributes:
        source: name of the source texture printed on it (see :data:`TEXTURE_NAMES`).
        centre_ne_m: (2,) world north, east of its centre [m].
        length_m: side along ``heading_rad`` [m] (the source image's rows run along it, its top
            towards the heading).
        width_m: side across it [m].
        heading_rad: direction of the length side, from north towards east [rad].
    """

    source: str
    centre_ne_m: np.ndarray
    length_m: float
    width_m: float
    heading_rad: float

    def __post_init__(self) -> None:
        centre = np.asarray(self.centre_ne_m, dtype=float)
        if centre.shape != (2,):
            raise ValueError(f"centre_ne_m must be a (2,) vector, got shape {centre.shape}")
        if not (self.length_m > 0 and self.width_m > 0):
            raise ValueError(f"length_m and width_m must be positive, got {self.length_m}, {self.width_m}")
        object.__setattr__(self, "centre_ne_m", centre)

    def axes_ne(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(along, across): (2,) unit (north, east) vectors along the length and across it."""
        c, s = np.cos(self.heading_rad), np.sin(self.heading_rad)
        along = np.array([c, s], dtype=np.float64)  # unit vector along the length, (north, east)
        # 90 deg clockwise seen from above: to the right of ``along``
        across = np.array([-s, c], dtype=np.float64)
        return along, across

    def corners_ne_m(self) -> npt.NDArray[np.float64]:
        """(4, 2) world north, east of the corners [m], going round the rectangle."""
        along, across = self.axes_ne()
        half_l, half_w = self.length_m / 2.0, self.width_m / 2.0
        signs = np.array([[1, -1], [1, 1], [-1, 1], [-1, -1]], dtype=np.float64)
        centre = np.asarray(self.centre_ne_m, dtype=np.float64)
        return centre + (signs[:, :1] * half_l * along + signs[:, 1:] * half_w * across)

    def contains(self, points_ne_m: np.ndarray) -> np.ndarray:
        """Whether ground points (N, 2) (north, east) [m] lie on the object: (N,) bool."""
        along, across = self.axes_ne()
        d = np.atleast_2d(np.asarray(points_ne_m, dtype=float)) - np.asarray(self.centre_ne_m)
        half_l, half_w = self.length_m / 2.0, self.width_m / 2.0
        # Annotated: numpy's stubs type comparisons as Any.
        inside: np.ndarray = (np.abs(d @ along) <= half_l) & (np.abs(d @ across) <= half_w)
        return inside

    @property
    def radius_m(self) -> float:
        """Half the diagonal: the radius of the smallest circle around the object [m]."""
        return 0.5 * float(np.hypot(self.length_m, self.width_m))


@dataclass(frozen=True, eq=False)
class GroundTexture:
    """An 8-bit grey texture laid on the ground plane z = 0, mirror-wrapped beyond its edges.

    Attributes:
        image: (H, W) uint8 texels; columns east, rows south (see the module docstring).
        metres_per_texel: ground size of one texel [m].
        origin_ne_m: (2,) world north, east of the centre of texel (row 0, col 0), the north-west
            corner [m].
        objects: the textured objects drawn on it (empty for plain grounds).
        name: what ground this is, for logs.
        pyramid: (derived) the image and its successive ``cv2.pyrDown`` halvings, level 0 first.
            Texel (r, c) of level L is centred on texel (2^L r, 2^L c) of level 0 (pyrDown keeps the
            even samples of a Gaussian blur), so every level shares ``origin_ne_m`` and has
            ``metres_per_texel * 2**L`` per texel. The renderer samples the level whose texel best
            matches its pixels' ground footprint, which is what keeps distant views from aliasing.
    """

    image: np.ndarray
    metres_per_texel: float
    origin_ne_m: np.ndarray
    objects: tuple[GroundObject, ...] = ()
    name: str = "custom"
    pyramid: tuple[np.ndarray, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        image = np.asarray(self.image)
        if image.ndim != 2 or image.dtype != np.uint8:
            raise ValueError(f"image must be a 2-D uint8 array, got {image.dtype} of shape {image.shape}")
        if min(image.shape) < 2:
            raise ValueError(f"image must be at least 2x2 texels, got {image.shape}")
        if not (np.isfinite(self.metres_per_texel) and self.metres_per_texel > 0):
            raise ValueError(f"metres_per_texel must be positive, got {self.metres_per_texel}")
        origin = np.asarray(self.origin_ne_m, dtype=float)
        if origin.shape != (2,) or not np.all(np.isfinite(origin)):
            raise ValueError(f"origin_ne_m must be a finite (2,) vector, got {self.origin_ne_m!r}")
        # Read-only views: the texture is shared by every renderer and must not change under them.
        image = np.ascontiguousarray(image).view()
        image.flags.writeable = False
        origin = origin.view()
        origin.flags.writeable = False
        levels = [image]
        while min(levels[-1].shape) // 2 >= _MIN_PYRAMID_SIDE_TEXELS:
            level = cv2.pyrDown(levels[-1])
            level.flags.writeable = False
            levels.append(level)
        object.__setattr__(self, "image", image)
        object.__setattr__(self, "origin_ne_m", origin)
        object.__setattr__(self, "objects", tuple(self.objects))
        object.__setattr__(self, "pyramid", tuple(levels))

    def level_metres_per_texel(self, level: int) -> float:
        """Ground size of one texel of pyramid level ``level`` [m]."""
        return self.metres_per_texel * 2.0**level

    def texel_from_ne(self, points_ne_m: np.ndarray) -> np.ndarray:
        """World (north, east) points (N, 2) [m] to level-0 (column, row) texel coordinates (N, 2)."""
        p = np.atleast_2d(np.asarray(points_ne_m, dtype=float))
        col = (p[:, 1] - self.origin_ne_m[1]) / self.metres_per_texel
        row = (self.origin_ne_m[0] - p[:, 0]) / self.metres_per_texel
        return np.column_stack([col, row])

    def ne_from_texel(self, col_row: np.ndarray) -> np.ndarray:
        """Level-0 (column, row) texel coordinates (N, 2) to world (north, east) points (N, 2) [m]."""
        t = np.atleast_2d(np.asarray(col_row, dtype=float))
        north = self.origin_ne_m[0] - t[:, 1] * self.metres_per_texel
        east = self.origin_ne_m[1] + t[:, 0] * self.metres_per_texel
        return np.column_stack([north, east])

    @property
    def extent_ne_m(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((north_min, north_max), (east_min, east_max)) [m] of the texels' outer edges."""
        s = self.metres_per_texel
        h, w = self.image.shape
        n0, e0 = self.origin_ne_m
        return ((n0 - (h - 0.5) * s, n0 + 0.5 * s), (e0 - 0.5 * s, e0 + (w - 0.5) * s))


def centred_origin_ne_m(shape: tuple[int, int], metres_per_texel: float) -> np.ndarray:
    """The ``origin_ne_m`` that centres a texture of ``shape`` (rows, cols) on the world origin."""
    h, w = shape
    return np.array([(h - 1) / 2.0 * metres_per_texel, -(w - 1) / 2.0 * metres_per_texel])


def load_texture(name: str) -> np.ndarray:
    """One source photograph from ``sim/textures`` as a (H, W) uint8 grey image."""
    if name not in TEXTURE_NAMES:
        raise ValueError(f"unknown texture {name!r}; valid: {', '.join(TEXTURE_NAMES)}")
    path = TEXTURE_DIR / f"{name}.png"
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise FileNotFoundError(f"cannot read texture {path}")
    return image


# ---------------------------------------------------------------------------------------------------
# Outdoor field: a mosaic of real grass (and gravel) texture.


@dataclass(frozen=True)
class OutdoorFieldParams:
    """How an outdoor field is built.

    Attributes:
        size_m: side of the square field [m]; 20 m holds a whole hover-and-drift flight, and the
            texture mirror-wraps beyond it.
        metres_per_texel: 5 mm: the 320 px image at 1.5 m (the paper's hover height) covers about
            1.6 m, 5 mm per pixel, so the texture is as sharp as the camera at hover height.
        tile_texels: side of each crop of a 512-texel source photograph (1.6 m of ground).
        overlap_texels: width of the cross-fade between neighbouring crops (0.32 m): wide enough that
            no seam makes a straight edge.
        soil_fraction: share of the field that is bare soil (gravel texture) rather than grass.
        soil_scale_m: correlation length of the random field whose high values are the soil patches
            [m]: irregular patches about a metre across.
        soil_edge: softness of a patch's border, in standard deviations of that field (0.3: a border
            of a few centimetres to decimetres, like grass thinning out).
        soil_offset_dn: how much darker bare soil is than grass, on average [DN] (at contrast 1).
        shading_sigma: relative standard deviation of the low-frequency illumination / moisture
            variation (a 10 % gain change is clearly visible yet leaves texture everywhere).
        shading_scale_m: correlation length of that variation [m].
        contrast: scale of the texture about its mean (1 = the photographs' own contrast).
        smoothing_sigma_texels: Gaussian blur applied after the contrast scaling (0 = none).
    """

    size_m: float = 20.0
    metres_per_texel: float = 0.005
    tile_texels: int = 320
    overlap_texels: int = 64
    soil_fraction: float = 0.15
    soil_scale_m: float = 1.0
    soil_edge: float = 0.3
    soil_offset_dn: float = -10.0
    shading_sigma: float = 0.10
    shading_scale_m: float = 3.0
    contrast: float = 1.0
    smoothing_sigma_texels: float = 0.0

    def __post_init__(self) -> None:
        if not self.size_m > 0:
            raise ValueError(f"size_m must be positive, got {self.size_m}")
        if not self.metres_per_texel > 0:
            raise ValueError(f"metres_per_texel must be positive, got {self.metres_per_texel}")
        if not 0 < 2 * self.overlap_texels <= self.tile_texels <= 512:
            raise ValueError(
                f"need 0 < 2*overlap_texels <= tile_texels <= 512 (the source size), "
                f"got tile {self.tile_texels}, overlap {self.overlap_texels}"
            )
        if not 0.0 <= self.soil_fraction < 1.0:
            raise ValueError(f"soil_fraction must be in [0, 1), got {self.soil_fraction}")
        if not (self.soil_scale_m > 0 and self.soil_edge > 0):
            raise ValueError(
                f"soil_scale_m and soil_edge must be positive, got {self.soil_scale_m}, {self.soil_edge}"
            )
        if not 0.0 <= self.shading_sigma < 0.5:
            raise ValueError(f"shading_sigma must be in [0, 0.5), got {self.shading_sigma}")
        if not self.shading_scale_m > 0:
            raise ValueError(f"shading_scale_m must be positive, got {self.shading_scale_m}")
        if not self.contrast > 0:
            raise ValueError(f"contrast must be positive, got {self.contrast}")
        if self.smoothing_sigma_texels < 0:
            raise ValueError(f"smoothing_sigma_texels must be >= 0, got {self.smoothing_sigma_texels}")


#: The paper's play-ground (section 6.3): under a third of the contrast, and smoothed over about a texel
#: (5 mm), so the image at hover height is faint and soft but still carries measurable texture; close to
#: the ground (the camera magnifies it) the regions are too smooth to measure, and the take-off climbs
#: blind through it (onboard/modes/machine.py). At a fifth of the contrast and 1.5 texels of smoothing the
#: flow is too sparse to hold position (about 1.5 m of drift in a half-minute hover).
LOW_TEXTURE_FIELD = OutdoorFieldParams(contrast=0.3, smoothing_sigma_texels=1.0, shading_sigma=0.05)


def _crossfade_window(tile: int, overlap: int) -> np.ndarray:
    """(tile,) weights: 1 in the middle, sin^2 ramps of ``overlap`` samples at both ends.

    Neighbouring tiles placed ``tile - overlap`` apart have weights summing to exactly 1.
    """
    w = np.ones(tile)
    ramp = np.sin(0.5 * np.pi * (np.arange(overlap) + 0.5) / overlap) ** 2
    w[:overlap] = ramp
    w[-overlap:] = ramp[::-1]
    return w


def _random_dihedral(patch: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``patch`` turned by a random multiple of 90 degrees and randomly mirrored."""
    patch = np.rot90(patch, int(rng.integers(4)))
    return patch[:, ::-1] if rng.random() < 0.5 else patch


def _smooth_random_field(shape: tuple[int, int], scale_texels: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 random field of zero mean and unit variance, correlated over ``scale_texels``.

    White noise on a grid of ``scale_texels`` spacing, slightly blurred and normalised there, then
    upsampled cubically to 1/8 of the full resolution and linearly the rest of the way (the last
    step is far below the field's scale, and keeps building a 20 m field fast).
    """
    h, w = shape
    noise = rng.standard_normal((int(np.ceil(h / scale_texels)) + 3, int(np.ceil(w / scale_texels)) + 3))
    blurred = cv2.GaussianBlur(noise, (0, 0), 0.7)
    spread = max(float(blurred.std()), 1e-6)
    # Annotated: numpy's stubs leave arithmetic on OpenCV's images untyped (Any).
    coarse: npt.NDArray[np.float32] = ((blurred - blurred.mean()) / spread).astype(np.float32)
    step = 8
    medium = cv2.resize(
        coarse,
        (round(coarse.shape[1] * scale_texels / step), round(coarse.shape[0] * scale_texels / step)),
        interpolation=cv2.INTER_CUBIC,
    )
    fine = cv2.resize(
        medium, (medium.shape[1] * step, medium.shape[0] * step), interpolation=cv2.INTER_LINEAR
    )
    return fine[:h, :w]


def _mosaic(
    source: np.ndarray, n_texels: int, params: OutdoorFieldParams, rng: np.random.Generator
) -> np.ndarray:
    """A seamless (n, n) float32 zero-mean mosaic of randomly placed, turned and mirrored crops of
    ``source``, with the source's contrast.

    Tiles are cross-faded with variance-preserving blending: the zero-mean crops are summed with the
    cross-fade weights and divided by sqrt(sum of squared weights), so the contrast does not drop in
    the overlaps (a plain weighted average of two unrelated textures halves their variance, which
    shows as a grid of soft stripes). The weights are products of 1-D windows, so that normaliser is
    the outer product of two 1-D profiles.
    """
    source = source.astype(np.float32)
    tile, overlap = params.tile_texels, params.overlap_texels
    pitch = tile - overlap
    n_tiles = int(np.ceil((n_texels + overlap) / pitch))
    canvas = n_tiles * pitch + overlap
    window = _crossfade_window(tile, overlap)
    window_2d = np.outer(window, window).astype(np.float32)
    texture = np.zeros((canvas, canvas), dtype=np.float32)
    for i in range(n_tiles):
        for j in range(n_tiles):
            r0 = rng.integers(0, source.shape[0] - tile + 1)
            c0 = rng.integers(0, source.shape[1] - tile + 1)
            patch = _random_dihedral(source[r0 : r0 + tile, c0 : c0 + tile], rng)
            weighted = patch - np.float32(patch.mean())
            weighted *= window_2d
            texture[i * pitch : i * pitch + tile, j * pitch : j * pitch + tile] += weighted
    weight_sq = np.zeros(canvas)
    for i in range(n_tiles):
        weight_sq[i * pitch : i * pitch + tile] += window**2
    inv_norm = (1.0 / np.sqrt(weight_sq)).astype(np.float32)
    crop = slice(overlap, overlap + n_texels)  # the part covered by full cross-fades on every side
    out = texture[crop, crop]
    out *= inv_norm[crop, None]
    out *= inv_norm[None, crop]
    return out


def make_outdoor_field(
    params: OutdoorFieldParams, rng: np.random.Generator, name: str = "field"
) -> GroundTexture:
    """An outdoor field of real grass texture with bare-soil patches (see :class:`OutdoorFieldParams`).

    Grass and soil are two mosaics; an irregular soft mask (the top ``soil_fraction`` of a smooth
    random field) blends them, again preserving the variance across the blend, so patches have
    organic outlines instead of the tiles' squares.
    """
    n = round(params.size_m / params.metres_per_texel)
    grass = load_texture("grass")
    # In-place float32 arithmetic throughout: these are 16-million-texel arrays.
    image = _mosaic(grass, n, params, rng)
    if params.soil_fraction > 0:
        soil = _mosaic(load_texture("gravel"), n, params, rng)
        m = _smooth_random_field((n, n), params.soil_scale_m / params.metres_per_texel, rng)
        threshold = float(np.quantile(m[::8, ::8], 1.0 - params.soil_fraction))
        m -= threshold
        m *= 1.0 / (2.0 * params.soil_edge)
        m += 0.5
        np.clip(m, 0.0, 1.0, out=m)  # m: how much soil, 0..1
        soil -= image
        soil *= m
        image += soil  # (1 - m) grass + m soil
        spare = soil
        np.subtract(1.0, m, out=spare)
        spare *= m
        spare *= -2.0
        spare += 1.0
        np.sqrt(spare, out=spare)
        image /= spare  # sqrt((1 - m)^2 + m^2): keeps the contrast across the blend
        np.multiply(m, params.soil_offset_dn, out=spare)
        image += spare
        del soil, spare, m
    # The contrast scales everything about the grass's mean level, the soil's darkness included.
    image *= params.contrast
    image += float(grass.mean())
    gain = _smooth_random_field((n, n), params.shading_scale_m / params.metres_per_texel, rng)
    gain *= params.shading_sigma
    gain += 1.0
    image *= gain
    del gain
    if params.smoothing_sigma_texels > 0:
        image = cv2.GaussianBlur(image, (0, 0), params.smoothing_sigma_texels)
    np.clip(image, 0.0, 255.0, out=image)
    image_u8 = np.rint(image, out=image).astype(np.uint8)
    return GroundTexture(
        image=image_u8,
        metres_per_texel=params.metres_per_texel,
        origin_ne_m=centred_origin_ne_m(image_u8.shape, params.metres_per_texel),
        name=name,
    )


# ---------------------------------------------------------------------------------------------------
# Indoor floor: nearly uniform, with a few textured objects near the take-off point.


@dataclass(frozen=True)
class IndoorFloorParams:
    """How the indoor floor is built (the paper's flight at Tokyo Big Sight, section 6.4, Fig. 11).

    Attributes:
        size_m: side of the square floor [m] (mirror-wrapped beyond; the objects repeat only
            ``size_m`` away, far outside the flight area).
        metres_per_texel: 5 mm, as the outdoor field.
        floor_dn: floor brightness [DN]: a light grey exhibition-hall floor.
        shading_dn: standard deviation of the smooth lighting variation across the hall [DN].
        shading_scale_m: correlation length of that variation [m].
        grain_dn: standard deviation of the floor's fine grain before its slight blur [DN]; it is
            under one grey level after blur, fainter than the camera noise, so it gives no usable flow.
        n_objects: how many objects are laid on the floor.
        object_area_radius_m: every object lies entirely within this distance of the take-off point.
        object_size_m: (min, max) of an object's longer side [m].
        first_object_max_offset_m: the first object lies this close to the take-off point, so the
            camera sees texture right after take-off.
        object_sources: the photographs printed on the objects.
    """

    size_m: float = 16.0
    metres_per_texel: float = 0.005
    floor_dn: float = 150.0
    shading_dn: float = 2.0
    shading_scale_m: float = 4.0
    grain_dn: float = 1.5
    n_objects: int = 8
    object_area_radius_m: float = 3.0
    object_size_m: tuple[float, float] = (0.3, 0.8)
    first_object_max_offset_m: float = 0.25
    object_sources: tuple[str, ...] = ("brick", "gravel", "camera", "coins")

    def __post_init__(self) -> None:
        if not self.size_m > 2 * self.object_area_radius_m:
            raise ValueError(
                f"size_m ({self.size_m}) must exceed the object area's diameter "
                f"({2 * self.object_area_radius_m})"
            )
        if not self.metres_per_texel > 0:
            raise ValueError(f"metres_per_texel must be positive, got {self.metres_per_texel}")
        lo, hi = self.object_size_m
        if not 0 < lo <= hi < self.object_area_radius_m:
            raise ValueError(
                f"object_size_m must satisfy 0 < min <= max < area radius, got {self.object_size_m}"
            )
        if self.n_objects < 0:
            raise ValueError(f"n_objects must be >= 0, got {self.n_objects}")
        unknown = set(self.object_sources) - set(TEXTURE_NAMES)
        if unknown or not self.object_sources:
            raise ValueError(
                f"object_sources must be non-empty names from {TEXTURE_NAMES}, got {self.object_sources}"
            )


def _source_crop(source: np.ndarray, name: str, rng: np.random.Generator) -> np.ndarray:
    """The part of a source photograph printed on an object: posters show the whole photograph,
    brick and gravel patches a random rectangle of it (aspect 0.6 to 1)."""
    if name in ("camera", "coins"):
        return source
    h, w = source.shape
    aspect = rng.uniform(0.6, 1.0)
    if rng.random() < 0.5:
        ch, cw = h, round(w * aspect)
    else:
        ch, cw = round(h * aspect), w
    r0, c0 = rng.integers(0, h - ch + 1), rng.integers(0, w - cw + 1)
    return source[r0 : r0 + ch, c0 : c0 + cw]


def _place_objects(
    params: IndoorFloorParams, rng: np.random.Generator
) -> list[tuple[GroundObject, np.ndarray]]:
    """Objects with their source crops, not overlapping, all within the object area."""
    sources = {name: load_texture(name) for name in params.object_sources}
    order = [params.object_sources[i % len(params.object_sources)] for i in range(params.n_objects)]
    order = [order[i] for i in rng.permutation(len(order))]
    placed: list[tuple[GroundObject, np.ndarray]] = []
    gap_m = 0.05
    for k, name in enumerate(order):
        crop = _source_crop(sources[name], name, rng)
        for _ in range(1000):
            long_side = rng.uniform(*params.object_size_m)
            scale = long_side / max(crop.shape)
            length, width = crop.shape[0] * scale, crop.shape[1] * scale
            radius = 0.5 * np.hypot(length, width)
            max_offset = params.first_object_max_offset_m if k == 0 else params.object_area_radius_m - radius
            offset = max_offset * np.sqrt(rng.random())  # uniform over the disc
            bearing = rng.uniform(0.0, 2.0 * np.pi)
            centre = offset * np.array([np.cos(bearing), np.sin(bearing)])
            if np.hypot(*centre) + radius > params.object_area_radius_m:
                continue
            clear = all(
                np.hypot(*(centre - other.centre_ne_m)) > radius + other.radius_m + gap_m
                for other, _ in placed
            )
            if clear:
                obj = GroundObject(
                    name, centre, float(length), float(width), float(rng.uniform(0, 2 * np.pi))
                )
                placed.append((obj, crop))
                break
        else:
            raise ValueError(f"cannot fit {params.n_objects} objects within {params.object_area_radius_m} m")
    return placed


def _texel_from_ne_affine(origin_ne_m: np.ndarray, metres_per_texel: float) -> np.ndarray:
    """(2, 3) affine map from world (north, east) [m] to level-0 (column, row) texel coordinates."""
    s = metres_per_texel
    return np.array(
        [
            [0.0, 1.0 / s, -origin_ne_m[1] / s],
            [-1.0 / s, 0.0, origin_ne_m[0] / s],
        ]
    )


def _draw_object(
    floor: np.ndarray, origin_ne_m: np.ndarray, metres_per_texel: float, obj: GroundObject, crop: np.ndarray
) -> None:
    """Paint ``crop`` onto the float32 ``floor`` (in place) where ``obj`` lies, with anti-aliased edges."""
    s = metres_per_texel
    # Shrink the photograph to the floor's texel size first (area averaging, no aliasing), then only
    # rotate it into place.
    rows = max(2, round(obj.length_m / s))
    cols = max(2, round(obj.width_m / s))
    art = cv2.resize(crop, (cols, rows), interpolation=cv2.INTER_AREA).astype(np.float32)
    along, across = obj.axes_ne()
    # Art pixel (u, v) lies at along = (rows/2 - (v + 0.5)) s and across = (u + 0.5 - cols/2) s from
    # the centre: its top row towards the heading, its columns running to the right.
    centre_uv0 = np.asarray(obj.centre_ne_m) + (rows / 2 - 0.5) * s * along + (0.5 - cols / 2) * s * across
    ne_from_uv = np.column_stack([across * s, -along * s, centre_uv0])
    texel_from_ne = _texel_from_ne_affine(origin_ne_m, s)
    A = texel_from_ne[:, :2] @ ne_from_uv
    A[:, 2] += texel_from_ne[:, 2]
    corners = obj.corners_ne_m() @ texel_from_ne[:, :2].T + texel_from_ne[:, 2]
    c0, r0 = np.floor(corners.min(axis=0)).astype(int) - 2
    c1, r1 = np.ceil(corners.max(axis=0)).astype(int) + 2
    if c0 < 0 or r0 < 0 or c1 >= floor.shape[1] or r1 >= floor.shape[0]:
        raise ValueError("object does not fit on the floor")
    A[:, 2] -= (c0, r0)
    size = (int(c1 - c0 + 1), int(r1 - r0 + 1))
    painted = cv2.warpAffine(art, A, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    coverage = cv2.warpAffine(
        np.ones_like(art), A, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
    )
    region = floor[r0 : r1 + 1, c0 : c1 + 1]
    region[...] = region * (1.0 - coverage) + painted


def make_indoor_floor(params: IndoorFloorParams, rng: np.random.Generator) -> GroundTexture:
    """A nearly uniform floor with textured objects near the take-off point (:class:`IndoorFloorParams`)."""
    n = round(params.size_m / params.metres_per_texel)
    shading = params.shading_dn * _smooth_random_field(
        (n, n), params.shading_scale_m / params.metres_per_texel, rng
    )
    grain = cv2.GaussianBlur((params.grain_dn * rng.standard_normal((n, n))).astype(np.float32), (0, 0), 0.7)
    floor = (params.floor_dn + shading + grain).astype(np.float32)
    origin_ne_m = centred_origin_ne_m((n, n), params.metres_per_texel)
    placed = _place_objects(params, rng)
    for obj, crop in placed:
        _draw_object(floor, origin_ne_m, params.metres_per_texel, obj, crop)
    image = np.clip(np.rint(floor), 0, 255).astype(np.uint8)
    return GroundTexture(
        image=image,
        metres_per_texel=params.metres_per_texel,
        origin_ne_m=origin_ne_m,
        objects=tuple(obj for obj, _ in placed),
        name="indoor_floor",
    )


# ---------------------------------------------------------------------------------------------------


def checkerboard(
    square_m: float,
    size_m: float = 5.0,
    metres_per_texel: float = 0.005,
    dark_dn: int = 0,
    bright_dn: int = 255,
) -> GroundTexture:
    """A synthetic checkerboard ground centred on the world origin (for tests).

    Args:
        square_m: side of one square [m], rounded to a whole number (>= 1) of texels.
        size_m: side of the square texture [m] before mirror-wrapping.
        metres_per_texel: texel size [m].
        dark_dn, bright_dn: the two grey levels [DN].
    """
    if not metres_per_texel > 0:
        raise ValueError(f"metres_per_texel must be positive, got {metres_per_texel}")
    if not square_m > 0 or not size_m >= square_m:
        raise ValueError(f"need 0 < square_m <= size_m, got square {square_m}, size {size_m}")
    if not (0 <= dark_dn <= 255 and 0 <= bright_dn <= 255):
        raise ValueError(f"grey levels must be in [0, 255], got {dark_dn}, {bright_dn}")
    square = max(1, round(square_m / metres_per_texel))
    n = round(size_m / metres_per_texel)
    idx = np.arange(n) // square
    image = np.where((idx[:, None] + idx[None, :]) % 2 == 0, dark_dn, bright_dn).astype(np.uint8)
    return GroundTexture(
        image=image,
        metres_per_texel=metres_per_texel,
        origin_ne_m=centred_origin_ne_m(image.shape, metres_per_texel),
        name=f"checkerboard_{square_m:g}m",
    )


def make_ground(name: str, rng: np.random.Generator) -> GroundTexture:
    """One of the named grounds (see :data:`GROUND_NAMES`), deterministic for a given ``rng`` state."""
    if name == "grass":
        return make_outdoor_field(OutdoorFieldParams(), rng, name="grass")
    if name == "outdoor_low_texture":
        return make_outdoor_field(LOW_TEXTURE_FIELD, rng, name="outdoor_low_texture")
    if name == "indoor_floor":
        return make_indoor_floor(IndoorFloorParams(), rng)
    raise ValueError(f"unknown ground {name!r}; valid: {', '.join(GROUND_NAMES)}")
