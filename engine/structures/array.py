"""Dense occupancy array: one bit per cell, cell (x, y, z) at bit (x*N + y)*N + z.

Space: N^3 / 8 bytes of occupancy whatever the scene (128 MiB at 1024^3), plus the
attributes: normals in the grid's sorted order and the sorted linear keys (8 bytes a
voxel) that map a hit cell to its normal by binary search (O(log m), once per hit ray).
Traversal: Amanatides & Woo 3D-DDA, O(cells crossed) per ray, one bit test a cell.
"""
from __future__ import annotations

import numpy as np
from numba import prange

from .._numba import helper, inline, kernel, parallel_kernel
from ..dda import exit_cell, inside, start_ray
from .base import NO_TILES, Structure, cast_chunks, register


@inline
def _bit(words, lin):
    return (words[lin >> 6] >> (lin & 63)) & 1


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

    ``data`` = (words, keys); the walk keeps no stack.
    """
    words, keys = data
    (ok, t, ix, iy, iz, face, dx, dy, dz, vx, vy, vz, tscale,
     tbx, tby, tbz) = start_ray(ox, oy, oz, dx, dy, dz, n, exclusive, tmin)
    tmax = tmax / tscale
    jumps = 0
    if not ok or t >= tmax:
        return np.inf, -1, -1, -1, -1, jumps, -1
    while True:
        jumps += 1
        lin = (np.int64(ix) * n + iy) * n + iz
        if _bit(words, lin):
            return t * tscale, ix, iy, iz, _find(keys, lin), jumps, face
        t, ix, iy, iz, tbx, tby, tbz, face = exit_cell(ox, oy, oz, dx, dy, dz, vx, vy, vz,
                                                       ix, iy, iz, tbx, tby, tbz, n)
        if t >= tmax or not inside(ix, iy, iz, n):
            return np.inf, -1, -1, -1, -1, jumps, -1


@parallel_kernel
def _cast_array(data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f):
    cast_chunks(trace_array, data, False, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f)


@kernel
def _set_cells(words, keys):
    for lin in keys:
        words[lin >> 6] |= np.int64(1) << (lin & 63)


@kernel
def _contains_array(words, n, coords, out):
    for i in range(coords.shape[0]):
        lin = (coords[i, 0] * n + coords[i, 1]) * n + coords[i, 2]
        out[i] = _bit(words, lin) == 1


@register
class DenseArray(Structure):
    """Dense bit array over the N^3 grid (see module docstring for costs)."""

    kind = "array"
    skips_empty_space = False  # the thesis's baseline: one bit per cell, every cell visited

    def __init__(self, grid):
        super().__init__(grid)
        n = grid.resolution
        self.words = np.zeros((n * n * n + 63) // 64, dtype=np.uint64)
        self.keys = grid.keys()
        self._normals = grid.normals
        _set_cells(self.words.view(np.int64), self.keys)

    @classmethod
    def estimate_bytes(cls, grid, **options):
        n = grid.resolution
        return (n * n * n + 63) // 64 * 8 + len(grid) * (8 + 12)

    @property
    def normals(self):
        return self._normals

    def _memory_bytes(self):
        return self.words.nbytes

    def _attribute_bytes(self):
        return self._normals.nbytes + self.keys.nbytes

    def _internal_nodes(self):
        return 0

    def _levels(self):
        return 1

    def _contains(self, coords):
        out = np.zeros(len(coords), dtype=bool)
        _contains_array(self.words.view(np.int64), self.resolution, coords, out)
        return out

    def trace(self, org, dirs, exclusive, tmax, hits, tiles=NO_TILES):
        _cast_array((self.words.view(np.int64), self.keys), self.resolution, org, dirs, exclusive, tmax, tiles,
                    hits.t, hits.voxel, hits.jumps, hits.attribute, hits.face)
