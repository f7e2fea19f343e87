"""Dense occupancy array: one bit per cell, in 8x8x8 bricks of one 64-byte cache line each.

Cell (x, y, z) is bit (y & 7) * 8 + (z & 7) of word x & 7 of brick
((x >> 3) * B + (y >> 3)) * B + (z >> 3), B = N / 8: a ray crosses about eight cells of a
brick before it needs another cache line, where a row-major layout needs a new line at
almost every step along x or y (N^2 / 8 bytes apart). The thesis's baseline otherwise:
one bit per cell, no empty-space skipping.

Space: N^3 / 8 bytes of occupancy whatever the scene (128 MiB at 1024^3; grids below 8^3
take one brick), plus the attributes: encoded normals (4 bytes a voxel, ``engine.normals``) in the grid's sorted order and the sorted
linear keys (8 bytes a voxel) that map a hit cell to its normal by binary search
(O(log m), once per hit ray). Traversal: Amanatides & Woo 3D-DDA, O(cells crossed) per
ray, one bit test a cell.
"""
from __future__ import annotations

import numpy as np
from numba import prange

from .._numba import helper, inline, kernel, parallel_kernel
from ..normals import encode as encode_normals
from ..dda import exit_cell, inside, start_ray
from .base import NO_TILES, Structure, cast_chunks, register


@inline
def _brick_bit(ix, iy, iz, bshift):
    """Bit index of cell (ix, iy, iz); bshift = log2(N / 8), bricks per axis = 1 << bshift."""
    brick = ((np.int64(ix >> 3) << bshift | (iy >> 3)) << bshift) | (iz >> 3)
    return (brick << 9) | ((ix & 7) << 6) | ((iy & 7) << 3) | (iz & 7)


@inline
def _bit(words, b):
    return (words[b >> 6] >> (b & 63)) & 1


@inline
def _find(keys, key):
    lo = 0
    hi = keys.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo


@helper
def trace_array(data, n, ox, oy, oz, dx, dy, dz, exclusive, tmin, tmax, stack):
    """(t, x, y, z, attribute index, jumps, face) of the first occupied cell; t = inf on a miss.

    ``data`` = (words, keys, bshift); the walk keeps no stack.
    """
    words, keys, bshift = data
    (ok, t, ix, iy, iz, face, dx, dy, dz, vx, vy, vz, tscale,
     tbx, tby, tbz) = start_ray(ox, oy, oz, dx, dy, dz, n, exclusive, tmin)
    tmax = tmax / tscale
    jumps = 0
    if not ok or t >= tmax:
        return np.inf, -1, -1, -1, -1, jumps, -1
    while True:
        jumps += 1
        if _bit(words, _brick_bit(ix, iy, iz, bshift)):
            return t * tscale, ix, iy, iz, _find(keys, (np.int64(ix) * n + iy) * n + iz), jumps, face
        t, ix, iy, iz, tbx, tby, tbz, face = exit_cell(ox, oy, oz, dx, dy, dz, vx, vy, vz,
                                                       ix, iy, iz, tbx, tby, tbz, n)
        if t >= tmax or not inside(ix, iy, iz, n):
            return np.inf, -1, -1, -1, -1, jumps, -1


@parallel_kernel
def _cast_array(data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f):
    cast_chunks(trace_array, data, False, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f)


@kernel
def _set_cells(words, coords, bshift):
    for i in range(coords.shape[0]):
        b = _brick_bit(coords[i, 0], coords[i, 1], coords[i, 2], bshift)
        words[b >> 6] |= np.int64(1) << (b & 63)


@kernel
def _contains_array(words, bshift, coords, out):
    for i in range(coords.shape[0]):
        out[i] = _bit(words, _brick_bit(coords[i, 0], coords[i, 1], coords[i, 2], bshift)) == 1


def _brick_shift(n: int) -> int:
    return max(0, n.bit_length() - 1 - 3)


def _aligned_words(count: int) -> np.ndarray:
    """count zero uint64 words starting on a 64-byte boundary (one brick = one cache line)."""
    raw = np.zeros(count + 8, dtype=np.uint64)
    skip = (-raw.ctypes.data % 64) // 8
    return raw[skip:skip + count]


@register
class DenseArray(Structure):
    """Dense bit array over the N^3 grid (see module docstring for costs)."""

    kind = "array"
    skips_empty_space = False  # the thesis's baseline: one bit per cell, every cell visited

    def __init__(self, grid):
        super().__init__(grid)
        self.bshift = _brick_shift(grid.resolution)
        bricks = 1 << (3 * self.bshift)
        self.words = _aligned_words(bricks * 8)
        self.keys = grid.keys()
        self._codes = encode_normals(grid.normals)  # the grid's order is the keys' order
        _set_cells(self.words.view(np.int64), grid.coords, self.bshift)

    @classmethod
    def estimate_bytes(cls, grid, **options):
        return ((1 << (3 * _brick_shift(grid.resolution))) + 1) * 64 + len(grid) * (8 + 4)

    @property
    def normal_codes(self):
        return self._codes

    def _memory_bytes(self):
        return self.words.base.nbytes  # the allocation, with its alignment padding

    def _attribute_bytes(self):
        return self._codes.nbytes + self.keys.nbytes

    def _internal_nodes(self):
        return 0

    def _levels(self):
        return 1

    def _contains(self, coords):
        out = np.zeros(len(coords), dtype=bool)
        _contains_array(self.words.view(np.int64), self.bshift, coords, out)
        return out

    def trace(self, org, dirs, exclusive, tmax, hits, tiles=NO_TILES):
        _cast_array((self.words.view(np.int64), self.keys, np.int64(self.bshift)), self.resolution, org, dirs, exclusive, tmax, tiles,
                    hits.t, hits.voxel, hits.jumps, hits.attribute, hits.face)
