"""Pointer octree, flattened: ``children`` is an (internal nodes, 8) int32 table.

Node 0 is the root; nodes are numbered breadth first. ``children[i, digit]`` (digit =
x*4 + y*2 + z of the child octant) is the child's node index, or -1 for an empty child;
in the last internal level (nodes of side 2) it is the voxel's index into ``normal_codes``
(voxels in Morton order), so the attributes live at the leaves.
Each node of side 4 also keeps its 64 cells' occupancy as one word (``bricks``, derived
from the children table), which the walk steps through cell by cell
(``engine.structures.bricks``), and the number of voxels in the nodes of side 4 before it
(``brick_rank``): its word's bits are its cells in Morton order, so a hit's voxel index is
that number plus the set bits below the hit's, and the walk never reads the big last
level of the children table. Against reading it (bunny, 640x480, the framing camera and
3 thesis poses, both in one process): casts 1.01-1.24x faster at 1024^3 (1.24x framing),
1.00-1.05x at 512^3, 0.99-1.01x at 256^3, where that level is in cache; walks
(``coarse=False``) 1.01-1.13x at 1024^3.
Space: 32 bytes per internal node (the thesis's C++ node took 88) + 12 bytes per node of
side 4 + 4 bytes a voxel of encoded normals (``engine.normals``). Build: O(m log m) from
sorted Morton codes, vectorised per level.
Traversal: the DDA skips each empty node in one step; the path from the root is kept on
a fixed-size stack and only popped to the common ancestor of the next cell, so a step
costs O(levels climbed) instead of a descent from the root (the thesis's restart). In a
node of side 4 the walk takes unit steps with one bit test a cell: no climb, no descent.
"""
from __future__ import annotations

import numpy as np

from .._numba import bit_length64, inline, kernel, run_lanes, popcount64
from ..bitvector import ones_before
from ..normals import encode as encode_normals
from ..coarse import skip_empty_blocks
from ..dda import entry_face, inside, leave_empty, start_ray
from ..morton import octant, sorted_levels, tree_depth
from .bricks import BRICK_SHIFT, occupied_octants
from .base import (NO_TILES, Structure, brick_surface, cast_chunks, contour_bytes, contour_face, keep_entry,
                   register, resume_depth, surface_hit)


@inline
def _brick_voxel(where, word, octants, lbyte0, bit):
    """The voxel index of brick bit ``bit`` (``base.brick_surface``): the voxels before this
    node of side 4 (``where`` = (brick_rank, the node's index among them)), then its own
    before the hit's."""
    brick_rank, i = where
    return np.int64(brick_rank[np.uint64(i)]) + popcount64(word & ((np.int64(1) << bit) - 1))


@inline
def trace_octree(data, n, ox, oy, oz, dx, dy, dz, exclusive, tmin, tmax, stack):
    """(t, x, y, z, attribute, jumps, face) of the first hit; ``data`` = (children flattened
    to one dimension, depth, bricks, first node of side 4, the voxels before each node of
    side 4, the normal codes, the contours and whether to test them (``surface_hit``), the
    frame's skip map (``engine.coarse.skip_map``)): node i's child of digit d is
    entry 8 i + d, read with an unsigned index (no negative-index wraparound test on the hot
    path); node i of side 4 is walked from its brick ``bricks[i - first]``, and a hit in it is
    voxel ``brick_rank[i - first]`` + the brick's set bits below the hit's. A voxel whose
    contour the ray misses is left as an empty cell is (its brick's walk goes on from it)."""
    (children, depth, bricks, brick_base, brick_rank, codes, qs, contour,
     skip_top, skip_rank, skip_sub, skip_shift, skip_side) = data
    (ok, t, ix, iy, iz, face, dx, dy, dz, vx, vy, vz, tscale,
     tbx, tby, tbz) = start_ray(ox, oy, oz, dx, dy, dz, n, exclusive, tmin)
    tmax = tmax / tscale
    jumps = 0
    if not ok or t >= tmax:
        return np.inf, -1, -1, -1, -1, jumps, -1
    ok, t, ix, iy, iz, tbx, tby, tbz, face = skip_empty_blocks(
        skip_top, skip_rank, skip_sub, skip_shift, skip_side, ox, oy, oz, dx, dy, dz, vx, vy, vz, n, t,
        ix, iy, iz, tbx, tby, tbz, face, tmax)
    if not ok:
        return np.inf, -1, -1, -1, -1, jumps, -1
    dep = resume_depth(stack, ix, iy, iz, depth, 1)
    level4 = depth - BRICK_SHIFT  # the depth of the nodes of side 4 (< 0: none)
    ex = ix; ey = iy; ez = iz
    px = ix; py = iy; pz = iz
    low = depth
    first = True
    hit = False
    later = False
    tc = t
    c = np.int64(-1)
    while True:
        jumps += 1
        # climb to the deepest node on the stack that also holds the new cell
        dep = min(dep, depth - bit_length64((ix ^ px) | (iy ^ py) | (iz ^ pz)))
        low = min(low, dep) if not first else low
        px = ix; py = iy; pz = iz
        node = stack[dep]
        sh = 0
        while dep != level4:
            sh = depth - dep - 1
            digit = octant(ix, iy, iz, sh)
            c = children[np.uint64((node << 3) | digit)]
            if c < 0:
                break
            if sh == 0:  # a grid of side 2: no node of side 4
                hit, tc, later = surface_hit(contour, codes, qs, stack, c, ox, oy, oz, dx, dy, dz, ix, iy, iz,
                                             t, tbx, tby, tbz, face, tmin, tmax)
                break  # a contour missed: the cell is left as an empty node of side 1 (sh = 0)
            dep += 1
            stack[dep] = c
            node = c
        if first:
            low = dep
            first = False
        if hit:
            break
        if dep == level4:
            word = bricks[np.uint64(node - brick_base)]
            (state, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, jumps, hit, tc, later,
             c) = brick_surface(word, occupied_octants(word), bricks, 0, 0xFF, ox, oy, oz, dx, dy, dz,
                                vx, vy, vz, ix, iy, iz, tbx, tby, tbz, t, face, tmax, n, jumps, 0, False,
                                _brick_voxel, (brick_rank, node - brick_base), contour, codes, qs, stack, tmin)
            if hit or state < 0:
                break
            continue
        t, ix, iy, iz, tbx, tby, tbz, face = leave_empty(ox, oy, oz, dx, dy, dz, vx, vy, vz,
                                                         ix, iy, iz, tbx, tby, tbz, 1 << sh, n)
        if t >= tmax or not inside(ix, iy, iz, n):
            break
    keep_entry(stack, ex, ey, ez, low)
    if hit:
        face = entry_face(ox, oy, oz, dx, dy, dz, vx, vy, vz, ix, iy, iz, t, face)
        return tc * tscale, ix, iy, iz, np.int64(c), jumps, contour_face(face, later)
    return np.inf, -1, -1, -1, -1, jumps, -1


@kernel
def _cast_octree(data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f, taken):
    cast_chunks(trace_octree, data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f, taken)


@kernel
def _contains_octree(children, depth, coords, out):
    for i in range(coords.shape[0]):
        x = coords[i, 0]; y = coords[i, 1]; z = coords[i, 2]
        node = np.int64(0)
        found = False
        for dep in range(depth):
            sh = depth - dep - 1
            digit = octant(x, y, z, sh)
            c = children[node, digit]
            if c < 0:
                break
            if sh == 0:
                found = True
                break
            node = c
        out[i] = found


def _bricks(children, base, depth):
    """(bricks, index of the first node of side 4): per node of side 4 its 64-bit occupancy
    word in the Morton layout of ``engine.structures.bricks`` (byte j = which cells of its
    side-2 child j are occupied), as int64. O(nodes of side 4 and 2), vectorised."""
    level4 = depth - BRICK_SHIFT
    if level4 < 0 or base[-1] == 0:
        return np.zeros(0, np.int64), 0
    first4, first2, end2 = int(base[level4]), int(base[level4 + 1]), int(base[level4 + 2])
    # each node of side 2: its eight voxels' bits as one byte
    cells = (children[first2:end2] >= 0).astype(np.uint64) @ (np.uint64(1) << np.arange(8, dtype=np.uint64))
    nodes = children[first4:first2]
    bricks = np.zeros(len(nodes), np.uint64)
    for digit in range(8):
        child = nodes[:, digit]
        has = child >= 0
        bricks[has] |= cells[child[has] - first2] << np.uint64(8 * digit)
    return bricks.view(np.int64), first4


@register
class Octree(Structure):
    """Flat pointer octree (see module docstring for costs)."""

    kind = "octree"

    def __init__(self, grid):
        super().__init__(grid)
        self.depth = tree_depth(grid.resolution, 1)
        order, levels = sorted_levels(grid.coords, 1, self.depth)
        self._codes = encode_normals(grid.normals[order])
        self._keep_contours(order)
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
        self.bricks, self.brick_base = _bricks(children, base, self.depth)
        self.brick_rank = ones_before(self.bricks)  # int32, as the children table's voxel indices

    @classmethod
    def estimate_bytes(cls, grid, **options):
        counts = grid.node_counts(1)
        internal = sum(counts[:-1])
        side4 = counts[-1 - BRICK_SHIFT] if len(counts) > BRICK_SHIFT else 0  # nodes of side 4
        return internal * 32 + side4 * 12 + len(grid) * 4 + contour_bytes(grid)

    @property
    def normal_codes(self):
        return self._codes

    def _memory_bytes(self):
        return self.children.nbytes + self.bricks.nbytes + self.brick_rank.nbytes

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

    def trace(self, org, dirs, exclusive, tmax, hits, tiles=NO_TILES, contour=False):
        data = ((self.children.reshape(-1), self.depth, self.bricks, self.brick_base, self.brick_rank)
                + self._surface_args(contour) + tiles[4:])
        run_lanes(_cast_octree, data, self.resolution, org, dirs, exclusive, tmax, tiles,
                  hits.t, hits.voxel, hits.jumps, hits.attribute, hits.face)
