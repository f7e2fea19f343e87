"""A structure written only for the tests: a sorted array of linear keys, nothing else.

It follows the protocol of ``engine.Structure`` from scratch (no existing structure is
subclassed or reused): occupancy is a binary search among the grid's sorted linear keys
``(x*N + y)*N + z`` (O(log m) a cell), the walk is the unit DDA of ``engine.dda``
(``start_ray`` then ``exit_cell``), and its cast kernel is the three lines every
structure writes around ``cast_chunks``. The attribute of a hit is the key's index, so
the normals are the grid's own, in the grid's order (encoded, ``engine.normals``). 8 bytes a
voxel of keys, 4 of normals, no navigation at all: the conftest registers it, and the shared structure
tests, parametrized over ``engine.variants()``, run on it unchanged.

It is not registered on import: ``conftest.toy_registered`` adds it to the registry and
removes it again.
"""
from __future__ import annotations

import numpy as np

import engine
from engine._numba import helper, inline, kernel, run_lanes
from engine.dda import exit_cell, inside, start_ray
from engine.normals import encode as encode_normals
from engine.structures.base import NO_TILES, cast_chunks


@inline
def _search(keys, count, key):
    """Index of ``key`` among the ``count`` sorted ``keys``, or -1."""
    lo = 0
    hi = count
    while lo < hi:
        mid = (lo + hi) >> 1
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    if lo < count and keys[lo] == key:
        return lo
    return -1


@helper
def trace_toy(data, n, ox, oy, oz, dx, dy, dz, exclusive, tmin, tmax, stack):
    """(t, x, y, z, attribute, jumps, face) of the first key on the unit DDA's path;
    ``data`` = (keys, number of keys)."""
    keys, count = data
    (ok, t, ix, iy, iz, face, dx, dy, dz, vx, vy, vz, tscale,
     tbx, tby, tbz) = start_ray(ox, oy, oz, dx, dy, dz, n, exclusive, tmin)
    tmax = tmax / tscale
    jumps = 0
    if not ok or t >= tmax:
        return np.inf, -1, -1, -1, -1, jumps, -1
    while True:
        jumps += 1
        at = _search(keys, count, (np.int64(ix) * n + iy) * n + iz)
        if at >= 0:
            return t * tscale, ix, iy, iz, np.int64(at), jumps, face
        t, ix, iy, iz, tbx, tby, tbz, face = exit_cell(ox, oy, oz, dx, dy, dz, vx, vy, vz,
                                                       ix, iy, iz, tbx, tby, tbz, n)
        if t >= tmax or not inside(ix, iy, iz, n):
            return np.inf, -1, -1, -1, -1, jumps, -1


@kernel
def _cast_toy(data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f, taken):
    cast_chunks(trace_toy, data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f, taken)


@kernel
def _contains_toy(keys, n, coords, out):
    for i in range(coords.shape[0]):
        out[i] = _search(keys, keys.shape[0], (coords[i, 0] * n + coords[i, 1]) * n + coords[i, 2]) >= 0


class SortedKeys(engine.Structure):
    """The grid's sorted linear keys, searched by bisection (see the module docstring)."""

    kind = "toy"

    def __init__(self, grid):
        super().__init__(grid)
        n = np.int64(grid.resolution)
        c = grid.coords.astype(np.int64)
        self.keys = np.ascontiguousarray((c[:, 0] * n + c[:, 1]) * n + c[:, 2])
        self._codes = encode_normals(grid.normals)  # the grid's order is the keys' order
        assert np.all(self.keys[1:] > self.keys[:-1]), "a VoxelGrid keeps its cells sorted by key"

    @classmethod
    def estimate_bytes(cls, grid, **options):
        return len(grid) * (8 + 4)

    def trace(self, org, dirs, exclusive, tmax, hits, tiles=NO_TILES):
        run_lanes(_cast_toy, (self.keys, np.int64(len(self.keys))), self.resolution, org, dirs, exclusive, tmax, tiles,
                  hits.t, hits.voxel, hits.jumps, hits.attribute, hits.face)

    @property
    def normal_codes(self):
        return self._codes

    def _memory_bytes(self):
        return self.keys.nbytes

    def _attribute_bytes(self):
        return self._codes.nbytes

    def _internal_nodes(self):
        return 0

    def _levels(self):
        return 1

    def _contains(self, coords):
        out = np.zeros(len(coords), dtype=bool)
        _contains_toy(self.keys, self.resolution, coords, out)
        return out
