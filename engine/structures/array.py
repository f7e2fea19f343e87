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

The walk is the unit step of ``engine.dda.exit_cell`` specialised for the array (1.5x
the rays a second of the shared step on the bunny at 512^3 and 1024^3, 640x480, one or two
threads), with
bit-identical results and jump counts:
- the two per-step bound checks (t >= tmax, the cell inside the grid) are folded into one
  integer compare of the moved axis: per ray and axis, the index at which the walk must
  stop (the grid's edge, or the cell entered through the first plane crossed at t >= tmax)
  is found once (:func:`_stop_index`, with the same crossing formula);
- the next plane of each axis is kept as a float and stepped by +-1.0 (exact), so a step
  is one subtraction and one multiplication, the same (p - o) * inv, with no integer to
  float conversion;
- the cell's bit index is kept as three per-axis bit fields, a step recomputing only the
  moved axis's, and the word is read with an unsigned index (no negative-index test).
Ties, cells of zero length and the first cell still go through ``engine.dda`` unchanged.
Tried and dropped (bunny 512^3, one thread, rays a second): a branch-free step (axis
chosen with selects, all three next times computed) ran at 0.76x the shared step, and
still at 0.57x this walk with float planes: the selects put the compares on the
loop-carried chain, where predicted branches let the next step start early. Per-axis
lookup tables for the bit fields (one load instead of four integer operations): 0.98x.
Choosing the axis with one min (tbx < min(tby, tbz), then tby < tbz): no measurable change.
"""
from __future__ import annotations

import math

import numpy as np

from .._numba import helper, inline, kernel, run_lanes
from ..normals import encode as encode_normals
from ..dda import exit_cell, inside, start_ray
from .base import NO_TILES, Structure, cast_chunks, contour_bytes, contour_face, register, surface_hit


@inline
def _x_bits(ix, bshift):
    """Axis x's part of a cell's bit index (the three parts are disjoint bit fields)."""
    return (np.int64(ix >> 3) << (2 * bshift + 9)) | ((ix & 7) << 6)


@inline
def _y_bits(iy, bshift):
    return (np.int64(iy >> 3) << (bshift + 9)) | ((iy & 7) << 3)


@inline
def _z_bits(iz, bshift):
    return (np.int64(iz >> 3) << 9) | (iz & 7)


@inline
def _brick_bit(ix, iy, iz, bshift):
    """Bit index of cell (ix, iy, iz); bshift = log2(N / 8), bricks per axis = 1 << bshift.

    = (brick << 9) | ((ix & 7) << 6) | ((iy & 7) << 3) | (iz & 7), brick = ((ix >> 3) * B +
    (iy >> 3)) * B + (iz >> 3).
    """
    return _x_bits(ix, bshift) | _y_bits(iy, bshift) | _z_bits(iz, bshift)


@inline
def _bit(words, b):
    return (words[b >> 6] >> (b & 63)) & 1


@inline
def _find(keys, count, key):
    """Index of the first of the ``count`` sorted ``keys`` not below ``key``. O(log count)."""
    lo = 0
    hi = count
    while lo < hi:
        mid = (lo + hi) >> 1
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo


@inline
def _stop_index(o, d, inv, i, n, tmax):
    """The index at which a unit walk along this axis from cell i must stop.

    The walk stops after crossing plane p at c(p) = (p - o) * inv when c(p) >= tmax or the
    cell entered is outside the grid. Rounding keeps c monotonic in p (non-decreasing for
    d > 0, non-increasing for d < 0), so the planes that stop the walk are all those from
    one on: the first is found here by a guess and a correction with the same formula, and
    the cell entered through it (or the first cell outside the grid, n or -1, if sooner)
    is returned. Every index the walk reaches before it lies strictly between i and it,
    whatever the steps (a step of several cells, through a zero-length cell, ends at a
    plane crossed at t < tmax, so short of it). An axis the ray never crosses gets -2, which
    no walk reaches. O(1) per ray: the guess is off by a rounding, a step or two.
    """
    if d > 0.0:
        if tmax == np.inf:
            return n
        # clamped before rounding: a huge tmax must not overflow the integer conversion
        g = int(math.ceil(max(float(i + 1), min(float(n), o + tmax * d))))
        while g > i + 1 and (g - 1 - o) * inv >= tmax:
            g -= 1
        while g < n and (g - o) * inv < tmax:
            g += 1
        return g  # the cell entered through plane g is g
    if d < 0.0:
        if tmax == np.inf:
            return -1
        g = int(math.floor(max(0.0, min(float(i), o + tmax * d))))
        while g < i and (g + 1 - o) * inv >= tmax:
            g += 1
        while g > 0 and (g - o) * inv < tmax:
            g -= 1
        return g - 1  # the cell entered through plane g is g - 1
    return -2


@helper
def trace_array(data, n, ox, oy, oz, dx, dy, dz, exclusive, tmin, tmax, stack):
    """(t, x, y, z, attribute index, jumps, face) of the first occupied cell; t = inf on a miss.

    ``data`` = (words, keys, number of keys, bshift, normal codes, contours, contour); the walk
    keeps no stack. With ``contour`` an occupied cell is a hit where the ray enters its slab
    (``surface_hit``), else the walk goes on from it as from an empty cell. The walk of
    ``engine.dda.exit_cell`` step for step (see the module docstring): a step where one axis
    alone leaves the cell into a cell of non-zero length is taken here, with one float
    subtraction and multiplication for the new cell's exit time, one integer compare for
    both bounds, and the moved axis's bit field; every other step (ties, zero-length
    cells) goes through exit_cell and the exact bound checks.
    """
    words, keys, count, bshift, codes, qs, contour = data
    (ok, t, ix, iy, iz, face, dx, dy, dz, vx, vy, vz, tscale,
     tbx, tby, tbz) = start_ray(ox, oy, oz, dx, dy, dz, n, exclusive, tmin)
    tmax = tmax / tscale
    jumps = 0
    if not ok or t >= tmax:
        return np.inf, -1, -1, -1, -1, jumps, -1
    lx = _stop_index(ox, dx, vx, ix, n, tmax)
    ly = _stop_index(oy, dy, vy, iy, n, tmax)
    lz = _stop_index(oz, dz, vz, iz, n, tmax)
    # an axis with d == 0 never takes a direct step (its exit time is inf, never the least)
    sx = 1 if dx > 0.0 else -1
    sy = 1 if dy > 0.0 else -1
    sz = 1 if dz > 0.0 else -1
    ux = 1 if dx > 0.0 else 0  # the exit plane of cell i is i + u
    uy = 1 if dy > 0.0 else 0
    uz = 1 if dz > 0.0 else 0
    # exit plane of the next cell along each axis, kept as a float: integers stay exact,
    # and (p - o) * inv is then the formula's value with no conversion a step
    px = float(ix + sx + ux)
    py = float(iy + sy + uy)
    pz = float(iz + sz + uz)
    gx = float(sx)
    gy = float(sy)
    gz = float(sz)
    bx = _x_bits(ix, bshift)
    by = _y_bits(iy, bshift)
    bz = _z_bits(iz, bshift)
    while True:
        jumps += 1
        b = bx | by | bz
        # an unsigned index: Numba then drops its wrap-around test for negative indices
        # (b >= 0 always), which cost 6% of the walk
        if (words[np.uint64(b >> 6)] >> (b & 63)) & 1:
            a = _find(keys, count, (np.int64(ix) * n + iy) * n + iz)
            hit, tc, later = surface_hit(contour, codes, qs, stack, a, ox, oy, oz, dx, dy, dz, ix, iy, iz,
                                         t, tbx, tby, tbz, face, tmin, tmax)
            if hit:
                return tc * tscale, ix, iy, iz, a, jumps, contour_face(face, later)
        if tbx < tby and tbx < tbz:
            tn = (px - ox) * vx
            if tn > tbx:  # else the next cell has zero length: the general step skips it
                ix += sx
                if ix == lx:
                    return np.inf, -1, -1, -1, -1, jumps, -1
                t = tbx
                tbx = tn
                px += gx
                face = 0
                bx = _x_bits(ix, bshift)
                continue
        elif tby < tbx and tby < tbz:
            tn = (py - oy) * vy
            if tn > tby:
                iy += sy
                if iy == ly:
                    return np.inf, -1, -1, -1, -1, jumps, -1
                t = tby
                tby = tn
                py += gy
                face = 1
                by = _y_bits(iy, bshift)
                continue
        elif tbz < tbx and tbz < tby:
            tn = (pz - oz) * vz
            if tn > tbz:
                iz += sz
                if iz == lz:
                    return np.inf, -1, -1, -1, -1, jumps, -1
                t = tbz
                tbz = tn
                pz += gz
                face = 2
                bz = _z_bits(iz, bshift)
                continue
        t, ix, iy, iz, tbx, tby, tbz, face = exit_cell(ox, oy, oz, dx, dy, dz, vx, vy, vz,
                                                       ix, iy, iz, tbx, tby, tbz, n)
        if t >= tmax or not inside(ix, iy, iz, n):
            return np.inf, -1, -1, -1, -1, jumps, -1
        px = float(ix + sx + ux)
        py = float(iy + sy + uy)
        pz = float(iz + sz + uz)
        bx = _x_bits(ix, bshift)
        by = _y_bits(iy, bshift)
        bz = _z_bits(iz, bshift)


@kernel
def _cast_array(data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f, taken):
    cast_chunks(trace_array, data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f, taken)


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
        self._keep_contours()
        _set_cells(self.words.view(np.int64), grid.coords, self.bshift)

    @classmethod
    def estimate_bytes(cls, grid, **options):
        return ((1 << (3 * _brick_shift(grid.resolution))) + 1) * 64 + len(grid) * (8 + 4) + contour_bytes(grid)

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

    def trace(self, org, dirs, exclusive, tmax, hits, tiles=NO_TILES, contour=False):
        run_lanes(_cast_array, (self.words.view(np.int64), self.keys, np.int64(len(self.keys)), np.int64(self.bshift))
                  + self._surface_args(contour), self.resolution, org, dirs, exclusive, tmax, tiles,
                  hits.t, hits.voxel, hits.jumps, hits.attribute, hits.face)
