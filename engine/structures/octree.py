"""Pointer octree, flattened: ``children`` is an (internal nodes, 8) int32 table.

Node 0 is the root; nodes are numbered breadth first. ``children[i, digit]`` (digit =
x*4 + y*2 + z of the child octant) is the child's node index, or -1 for an empty child;
in the last internal level (nodes of side 2) it is the voxel's index into ``normal_codes``
(voxels in Morton order), so the attributes live at the leaves.
Space: 32 bytes per internal node (the thesis's C++ node took 88) + 4 bytes a voxel of
encoded normals (``engine.normals``). Build: O(m log m) from sorted Morton codes, vectorised per level.
Traversal: the DDA skips each empty node in one step; the path from the root is kept on
a fixed-size stack and only popped to the common ancestor of the next cell, so a step
costs O(levels climbed) instead of a descent from the root (the thesis's restart).
"""
from __future__ import annotations

import numpy as np
from numba import prange

from .._numba import bit_length64, helper, inline, kernel, parallel_kernel
from ..normals import encode as encode_normals
from ..dda import entry_face, inside, leave_empty, start_ray
from ..morton import sorted_levels, tree_depth
from .base import NO_TILES, Structure, cast_chunks, keep_entry, register, resume_depth


@helper
def trace_octree(data, n, ox, oy, oz, dx, dy, dz, exclusive, tmin, tmax, stack):
    """(t, x, y, z, attribute, jumps, face) of the first hit; ``data`` = (children flattened
    to one dimension, depth): node i's child of digit d is entry 8 i + d, read with an
    unsigned index (no negative-index wraparound test on the hot path)."""
    children, depth = data
    (ok, t, ix, iy, iz, face, dx, dy, dz, vx, vy, vz, tscale,
     tbx, tby, tbz) = start_ray(ox, oy, oz, dx, dy, dz, n, exclusive, tmin)
    tmax = tmax / tscale
    jumps = 0
    if not ok or t >= tmax:
        return np.inf, -1, -1, -1, -1, jumps, -1
    dep = resume_depth(stack, ix, iy, iz, depth, 1)
    ex = ix; ey = iy; ez = iz
    px = ix; py = iy; pz = iz
    low = depth
    first = True
    hit = False
    c = np.int32(-1)
    while True:
        jumps += 1
        # climb to the deepest node on the stack that also holds the new cell
        dep = min(dep, depth - bit_length64((ix ^ px) | (iy ^ py) | (iz ^ pz)))
        low = min(low, dep) if not first else low
        px = ix; py = iy; pz = iz
        node = stack[dep]
        while True:
            sh = depth - dep - 1
            digit = (((ix >> sh) & 1) << 2) | (((iy >> sh) & 1) << 1) | ((iz >> sh) & 1)
            c = children[np.uint64((node << 3) | digit)]
            if c < 0:
                break
            if sh == 0:
                hit = True
                break
            dep += 1
            stack[dep] = c
            node = c
        if first:
            low = dep
            first = False
        if hit:
            break
        t, ix, iy, iz, tbx, tby, tbz, face = leave_empty(ox, oy, oz, dx, dy, dz, vx, vy, vz,
                                                         ix, iy, iz, tbx, tby, tbz, 1 << sh, n)
        if t >= tmax or not inside(ix, iy, iz, n):
            break
    keep_entry(stack, ex, ey, ez, low)
    if hit:
        face = entry_face(ox, oy, oz, dx, dy, dz, vx, vy, vz, ix, iy, iz, t, face)
        return t * tscale, ix, iy, iz, np.int64(c), jumps, face
    return np.inf, -1, -1, -1, -1, jumps, -1


@parallel_kernel
def _cast_octree(data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f):
    cast_chunks(trace_octree, data, True, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f)


@kernel
def _contains_octree(children, depth, coords, out):
    for i in range(coords.shape[0]):
        x = coords[i, 0]; y = coords[i, 1]; z = coords[i, 2]
        node = np.int64(0)
        found = False
        for dep in range(depth):
            sh = depth - dep - 1
            digit = (((x >> sh) & 1) << 2) | (((y >> sh) & 1) << 1) | ((z >> sh) & 1)
            c = children[node, digit]
            if c < 0:
                break
            if sh == 0:
                found = True
                break
            node = c
        out[i] = found


@register
class Octree(Structure):
    """Flat pointer octree (see module docstring for costs)."""

    kind = "octree"

    def __init__(self, grid):
        super().__init__(grid)
        self.depth = tree_depth(grid.resolution, 1)
        order, levels = sorted_levels(grid.coords, 1, self.depth)
        self._codes = encode_normals(grid.normals[order])
        counts = [len(c) for c in levels[:-1]]
        base = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        children = np.full((int(base[-1]), 8), -1, dtype=np.int32)
        for d in range(self.depth):
            child = levels[d + 1]
            parent = np.searchsorted(levels[d], child >> 3)
            value = np.arange(len(child), dtype=np.int64)
            if d + 1 < self.depth:
                value += base[d + 1]
            children[base[d] + parent, child & 7] = value
        self.children = children
        self.level_counts = counts

    @classmethod
    def estimate_bytes(cls, grid, **options):
        internal = sum(grid.node_counts(1)[:-1])
        return internal * 32 + len(grid) * 4

    @property
    def normal_codes(self):
        return self._codes

    def _memory_bytes(self):
        return self.children.nbytes

    def _attribute_bytes(self):
        return self._codes.nbytes

    def _internal_nodes(self):
        return self.children.shape[0]

    def _levels(self):
        return self.depth + 1

    def _contains(self, coords):
        out = np.zeros(len(coords), dtype=bool)
        _contains_octree(self.children, self.depth, coords, out)
        return out

    def trace(self, org, dirs, exclusive, tmax, hits, tiles=NO_TILES):
        _cast_octree((self.children.reshape(-1), self.depth), self.resolution, org, dirs, exclusive, tmax, tiles,
                     hits.t, hits.voxel, hits.jumps, hits.attribute, hits.face)
