"""A map of the simulated ground on the wire, for the GCS's 3D scene (display only).

The simulator publishes a downsampled copy of its ground texture on the truth link (topic
``ofnav/<vehicle>/truth/ground_map``, a few times a minute so that a ground station started later
gets it too). Nothing in the flight software or the optic flow reads it: a real vehicle's ground
station has no such map, so it exists only for showing the simulated world.

The map is laid on the world plane z = 0 (world NED) as :mod:`sim.world` lays its textures: texel
column c grows to the east, row r to the south, and the centre of texel (r, c) is at
``north = origin_n - r * s``, ``east = origin_e + c * s`` with ``s`` metres per texel.

Header (little-endian, 48 bytes): magic ``b"OFGM"``, version (u8), pixel format (u8, 0 = GREY8),
width (u16), height (u16), reserved (u16), sequence (u32, the map's revision: equal sequence, equal
map), metres per texel (f64), origin north (f64), origin east (f64), reserved (u32); then the 8-bit
grey texels row by row.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from protocol.video import FORMAT_GREY8, grey8_pixels

MAGIC = b"OFGM"
VERSION = 1
_HEADER = struct.Struct("<4sBBHHHIdddI")
HEADER_BYTES = _HEADER.size
#: Larger maps are refused: the truth link is for small messages, and a display needs no more.
MAX_SIDE_TEXELS = 2048


class GroundMapError(ValueError):
    """A payload that is not a valid ground map; the message says why."""


@dataclass(frozen=True, eq=False)
class GroundMap:
    """A grey map of the ground plane.

    Attributes:
        pixels: (H, W) uint8 texels; columns east, rows south.
        metres_per_texel: ground size of one texel [m].
        origin_ne_m: world (north, east) of the centre of texel (row 0, col 0), the north-west
            corner [m].
        seq: the map's revision (the simulator sends the same map with the same number).
    """

    pixels: np.ndarray
    metres_per_texel: float
    origin_ne_m: tuple[float, float]
    seq: int = 0

    def __post_init__(self) -> None:
        pixels = self.pixels
        if not isinstance(pixels, np.ndarray) or pixels.dtype != np.uint8 or pixels.ndim != 2:
            raise GroundMapError("a ground map is a 2-D uint8 image")
        height, width = pixels.shape
        if not (1 <= width <= MAX_SIDE_TEXELS and 1 <= height <= MAX_SIDE_TEXELS):
            raise GroundMapError(f"ground map sides must be 1-{MAX_SIDE_TEXELS} texels, got {width}x{height}")
        if not (math.isfinite(self.metres_per_texel) and self.metres_per_texel > 0):
            raise GroundMapError(f"metres_per_texel must be positive, got {self.metres_per_texel}")
        if len(self.origin_ne_m) != 2 or not all(math.isfinite(v) for v in self.origin_ne_m):
            raise GroundMapError(f"origin_ne_m must be 2 finite numbers, got {self.origin_ne_m!r}")
        object.__setattr__(self, "origin_ne_m", (float(self.origin_ne_m[0]), float(self.origin_ne_m[1])))

    @property
    def width(self) -> int:
        return int(self.pixels.shape[1])

    @property
    def height(self) -> int:
        return int(self.pixels.shape[0])

    @property
    def centre_ne_m(self) -> tuple[float, float]:
        """World (north, east) of the middle of the map [m]."""
        s = self.metres_per_texel
        return (
            self.origin_ne_m[0] - (self.height - 1) / 2.0 * s,
            self.origin_ne_m[1] + (self.width - 1) / 2.0 * s,
        )

    @property
    def size_ne_m(self) -> tuple[float, float]:
        """(north-south, east-west) extent of the texels' outer edges [m]."""
        return (self.height * self.metres_per_texel, self.width * self.metres_per_texel)


def encode_ground_map(ground_map: GroundMap) -> bytes:
    """The wire form of ``ground_map``."""
    height, width = ground_map.pixels.shape
    header = _HEADER.pack(
        MAGIC,
        VERSION,
        FORMAT_GREY8,
        width,
        height,
        0,
        ground_map.seq & 0xFFFFFFFF,
        ground_map.metres_per_texel,
        ground_map.origin_ne_m[0],
        ground_map.origin_ne_m[1],
        0,
    )
    return header + np.ascontiguousarray(ground_map.pixels).tobytes()


def decode_ground_map(payload: bytes) -> GroundMap:
    """The map in ``payload``; raises :class:`GroundMapError` saying what is wrong with it."""
    if len(payload) < HEADER_BYTES:
        raise GroundMapError(
            f"ground map of {len(payload)} bytes is shorter than the {HEADER_BYTES}-byte header"
        )
    magic, version, fmt, width, height, _, seq, metres, origin_n, origin_e, _ = _HEADER.unpack_from(payload)
    if magic != MAGIC:
        raise GroundMapError(f"bad ground map magic {magic!r}")
    if version != VERSION:
        raise GroundMapError(f"unsupported ground map version {version}")
    pixels = grey8_pixels(payload, HEADER_BYTES, fmt, width, height, GroundMapError, "ground map")
    return GroundMap(pixels, metres, (origin_n, origin_e), seq)
