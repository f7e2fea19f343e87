"""The k^3-tree (Ladra, Parama, Silva-Coira): a k-ary octree as two bitvectors plus rank.

T holds the child bits of every internal level breadth first, L those of the last level
(the voxels). Each non-empty node owns a group of k^3 bits, one per child (digit
(x*k + y)*k + z); the children of the set bit at position p start at
rank1(T, p + 1) * k^3 in the concatenation T|L, the root's group at 0. Normals live in an
array indexed by the rank of the voxel's bit in L (the attributes-in-the-last-level
layout the thesis left as future work).

Space (k = 2): 8 bits per internal node in T|L, plus the rank directory over T (25.1 %
of T, see engine.bitvector), 4 bytes a node of side 4 (``brick_lbyte``, below) and, for
either k, the top table (at most half as much again, below); memory_bytes counts T, its
directory, L and those. The directory
over L only serves attribute lookups and is counted in attribute_bytes with the normals
(4 bytes a voxel, ``engine.normals``).
For k = 4 the grid is padded to the next power of 4 (one level fewer per two, 64 bits a
group). Traversal: as the octree, with rank1 in place of the child pointer: O(1) per
step, at most 4 POPCNTs. For k = 2 a node of side 4 is walked cell by cell as a brick
(``engine.structures.bricks``): its child byte in T says which octants are occupied, and
each child's byte in L is read when the ray enters that child, from the L byte of the
node's first child group, which ``brick_lbyte`` keeps for every node of side 4: a rank of
T sampled where the walk needs one, as the octree keeps its bricks' ranks. It costs 4
bytes a node of side 4, counted in memory_bytes: 52-71 % more than T, L and T's directory
(bunny, menger, city at 64^3-1024^3), k3tree/octree memory 0.031 -> 0.047-0.053. It
replaces a rank of T (three loads and a POPCNT) on the walk's path into each brick.
Sampling it per 32 nodes instead (an int32 each, plus a byte a node: +20 %) bought
nothing over the rank. Keeping as well each node of side 4's whole word, as the octree
does (its children's L bytes by octant, 8 more bytes a node, none read lazily), made
walks 0.98-1.08x (bunny, menger at 64^3, 128^3, 512^3, 640x480, 3 thesis poses; mean
k3tree/octree 0.959 -> 0.988) for k3tree/octree memory 0.053 -> 0.079-0.097: not taken,
as it nearly doubles the tree's memory for a few per cent, and 128^3 stayed at
0.92-0.95 of the octree. Without the attribute's rank on L at a hit (the voxel's index
in L returned instead, a bound, not a method) walks were 0.97-1.06x (two runs), mean 1.00x.
For k = 4 the leaf groups are the nodes of side 4, one word of L each, and are walked as
bricks in their own bit order (``engine.structures.bricks``, layout 1).

Top table (both k). For one depth D, whose nodes are blocks of side S >= 8 cells (16
for k = 4), an int32 for every block of side S of the grid: the T position of that block's node
(what a walk's stack holds at depth D), or, where the block has no node, -bit_length(s) of
the empty block of side s that the descent from the root meets there (``_top_entries``). A
walk that climbs above D reads the entry of its new cell's block instead of descending to D
with a rank a level; below D, and in its jumps, it is the walk without the table. The
k^2-tree's hybrid forms spend memory on their first levels for the same reason (a larger k
there); this is one level of k = N / S, as pointers. D is the deepest depth whose table
takes at most ``TOP_TABLE_SHARE`` (half) of the tree's own bytes (``_top_layout``); counted
in memory_bytes: k3tree/octree memory (k = 2) 0.047-0.053 -> 0.050-0.079, k = 4 0.033-0.064
(bunny, teapot, menger, both cities at 64^3-1024^3). Measured side by side against the tree
without it (3 thesis poses): walks (no coarse pass) k = 2 at 640x480 0.99-1.20x as fast
(bunny, menger, city at 64^3, 128^3, 512^3; mean k3tree/octree 0.942 -> 1.001), at 256x144
0.99-1.09x (bunny, menger, city, teapot; 5-9 rounds, as frames are short); k = 4 mean
k3tree/octree 1.007 -> 1.019 (bunny, menger); coarse frames (512^3, 1024^3, either k)
0.95-1.14x over four runs, noise: their rays start next to the surface, mostly below D.
Half the tree's bytes against 0.85 of them: the same speed within this machine's noise.
Each k has its own kernel (``trace_k2``, ``trace_k4``), so that the compiler folds every
test of k; the k = 4 quarter test (``_empty_side``) alone reads k from the tree at run
time, as folding it made k = 4 walks 4-8 % slower.
Measured side by side (walks, no coarse pass: bunny, menger and city at 128^3 and 512^3, 3
thesis poses, 256x144 and 640x480, all in one process, against one kernel for both k and
the rank on each brick entry): k = 2 walks 1.05-1.11x faster (three runs: 1.053-1.065x
over all), of which the kernel of its own alone gave 1.01-1.04x; k = 4 1.01-1.05x (before
its leaf bricks, measured in ``engine.structures.bricks``). Coarse frames (bunny,
256^3-1024^3, framing and 3 thesis poses): 1.01-1.04x for both.
"""
from __future__ import annotations

import numpy as np

from .._numba import bit_length64, inline, inline_loop, kernel, run_lanes, popcount64
from ..bitvector import BitVector, bit_rank, get_bit, rank1
from ..bitvector import sizes as bitvector_sizes
from ..normals import encode as encode_normals
from ..coarse import skip_empty_blocks
from ..dda import entry_face, inside, leave_empty, start_ray
from ..errors import StructureError
from ..morton import sorted_levels, tree_depth
from .bricks import BRICK_SHIFT, cell_bit, occupied_quarters
from .base import (NO_TILES, MAX_DEPTH, Structure, brick_surface, cast_chunks, contour_bytes, contour_face,
                   keep_entry, register, resume_depth, surface_hit)


@inline
def _digit(ix, iy, iz, sh, kbits, mask):
    return (((ix >> sh) & mask) << (2 * kbits)) | (((iy >> sh) & mask) << kbits) | ((iz >> sh) & mask)


@inline
def _empty_side(words, p, sh, kbits):
    """Side of the empty aligned block to leave, for the empty child at bit p (side 1 << sh).

    For k = 4 a node's 64 child bits are one word (groups start at multiples of 64): when the
    child's 2x2x2 quarter of the node (digit bits 16x + 4y + z with x, y, z halved: offset
    digit & 42, pattern 0x330033) is empty too, the ray leaves that block of side 2 << sh in
    one step instead of crossing its children one by one.
    """
    if kbits == 2 and (words[p >> 6] & (np.int64(0x330033) << ((p & 63) & 42))) == 0:
        return 2 << sh
    return 1 << sh


@inline
def _brick(tw, brick_lbyte, brick_t0, g):
    """(occupied octants, L byte of the first child group) of the node of side 4 (k = 2)
    whose group starts at bit g of T (``engine.structures.bricks``): its 8 child bits (a
    byte: groups start at multiples of 8) are the occupied octants, and their groups are
    consecutive bytes of L from the child of the first set bit, whose byte the node's entry
    in ``brick_lbyte`` holds (``_brick_lbytes``); the walk reads a child's byte when the ray
    enters it. O(1): two loads.
    """
    return (tw[np.uint64(g >> 6)] >> (g & 63)) & 0xFF, np.int64(brick_lbyte[np.uint64((g - brick_t0) >> 3)])


@inline
def _brick_voxel(where, word, octants, lbyte0, bit):
    """The attribute of brick bit ``bit`` (``base.brick_surface``): the rank of its bit in L,
    ``where`` = (L's words, super and block directories, the leaf group's first bit in L, kbits).
    For k = 4 the brick is the leaf group; for k = 2 the hit child's group follows those of the
    node's children before it (from ``lbyte0``, the node's first child group in L)."""
    lw, ls, lb, group, kbits = where
    if kbits == 2:
        q = group + bit
    else:
        q = 8 * (lbyte0 + popcount64(octants & ((np.int64(1) << (bit >> 3)) - 1))) + (bit & 7)
    return rank1(lw, ls, lb, q)


#: the top table takes at most this share of the tree's own bytes (see ``_top_layout``)
TOP_TABLE_SHARE = 0.5


def _top_layout(n, kbits, depth, tree_bytes, t_bits):
    """(level, shift) of the top table (the module docstring): the deepest depth >= 1 whose
    nodes are at least 8 cells wide (16 for k = 4; side 2^shift) and whose table, 4 bytes a
    node of that side in the grid, costs at most ``TOP_TABLE_SHARE`` of the tree's own bytes;
    (0, 0) for none (a grid too small, or T too long for int32 positions)."""
    least = 3 if kbits == 1 else 4
    if t_bits >= 2 ** 31:
        return 0, 0
    for level in range(depth - least // kbits, 0, -1):
        shift = kbits * (depth - level)
        if (n >> shift) >= 2 and 4 * (n >> shift) ** 3 <= TOP_TABLE_SHARE * tree_bytes:
            return level, shift
    return 0, 0


@kernel
def _top_entries(tw, ts, tb, kbits, depth, top_level, top_shift, top_side, out):
    """out[(x * side + y) * side + z] for the grid's block (x, y, z) of side 2^top_shift: the
    T position of the group of the node at depth ``top_level`` that is the block, as the
    descent from the root finds it (the walk's ``stack[top_level]``), or, when that descent
    meets an empty child first, -bit_length(side of the empty block the walk then leaves,
    ``_empty_side``). O(blocks x top_level)."""
    group = np.int64(1) << (3 * kbits)
    mask = (1 << kbits) - 1
    for bx in range(top_side):
        for by in range(top_side):
            for bz in range(top_side):
                x = bx << top_shift; y = by << top_shift; z = bz << top_shift
                entry = np.int64(0)
                for dep in range(top_level):
                    sh = kbits * (depth - dep - 1)
                    p = entry + _digit(x, y, z, sh, kbits, mask)
                    if not get_bit(tw, p):
                        entry = -bit_length64(_empty_side(tw, p, sh, kbits))
                        break
                    entry = rank1(tw, ts, tb, p + 1) * group
                out[(bx * top_side + by) * top_side + bz] = entry


@kernel
def _brick_lbytes(tw, ts, tb, len_t, t0, out):
    """out[i] = the L byte of the first child group of the i-th node of side 4 (k = 2), whose
    group starts at bit t0 + 8 i of T: the children of its first set bit p start at
    rank1(T, p + 1) = rank1(T, t0 + 8 i) + 1 groups into T|L, as in any descent. O(nodes)."""
    for i in range(out.shape[0]):
        out[i] = (rank1(tw, ts, tb, t0 + 8 * i) + 1) - (len_t >> 3)


@inline
def trace_k3(data, n, ox, oy, oz, dx, dy, dz, exclusive, tmin, tmax, stack, kbits):
    """(t, x, y, z, attribute, jumps, face) of the first hit;
    ``data`` = (T words, T super, T block, L words, L super, L block, len(T), kbits, depth,
    L as bytes, each node of side 4's first L byte, the T bit of their first group, the top
    table, its depth (0: none), log2 of its blocks' side and their number a side, the
    normal codes, the contours and whether to test them (``surface_hit``: a voxel whose
    contour the ray misses is left as an empty cell is), the frame's skip map). ``kbits`` (log2 k) is a constant of each caller (``trace_k2``,
    ``trace_k4``), the same as the tree's ``tree_kbits``, which only the quarter test reads
    (see the module docstring)."""
    (tw, ts, tb, lw, ls, lb, len_t, tree_kbits, depth, lbytes, brick_lbyte, brick_t0,
     top_table, top_level, top_shift, top_side, codes, qs, contour,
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
    group = np.int64(1) << (3 * kbits)
    mask = (1 << kbits) - 1
    # the depth of the nodes of side 4, walked as bricks (< 0: none): for k = 2 their child
    # bytes lie in L, for k = 4 they are the leaf groups, one word of L each
    level4 = depth - BRICK_SHIFT if kbits == 1 else depth - 1
    dep = resume_depth(stack, ix, iy, iz, depth, kbits)
    ex = ix; ey = iy; ez = iz
    px = ix; py = iy; pz = iz
    low = depth
    first = True
    hit = False
    later = False
    tc = t
    attr = np.int64(-1)
    side = 1
    while True:
        jumps += 1
        # climb to the deepest node on the stack that also holds the new cell
        hb = bit_length64((ix ^ px) | (iy ^ py) | (iz ^ pz))
        dep = min(dep, depth - ((hb + kbits - 1) >> (kbits - 1)))  # kbits is 1 or 2: no division
        low = min(low, dep) if not first else low
        px = ix; py = iy; pz = iz
        if dep < top_level:  # above the top table's depth: the cell's block's entry, not a descent
            e = np.int64(top_table[np.uint64(((ix >> top_shift) * top_side + (iy >> top_shift)) * top_side
                                             + (iz >> top_shift))])
            if e >= 0:
                dep = top_level
                stack[dep] = e
            else:  # the empty block the descent would have found (dep stays above the table)
                side = np.int64(1) << (-e - 1)
        while dep >= top_level and dep != level4:
            sh = kbits * (depth - dep - 1)
            p = stack[dep] + _digit(ix, iy, iz, sh, kbits, mask)
            if dep == depth - 1:  # the voxels (k = 2 in a grid of side 2: no node of side 4)
                q = p - len_t
                side = 1  # a contour missed: the cell is left as an empty node of side 1
                if get_bit(lw, q) == 1:
                    attr = rank1(lw, ls, lb, q)
                    hit, tc, later = surface_hit(contour, codes, qs, stack, attr, ox, oy, oz, dx, dy, dz, ix, iy, iz,
                                                 t, tbx, tby, tbz, face, tmin, tmax)
                else:
                    side = _empty_side(lw, q, sh, tree_kbits)
                break
            bit, rank = bit_rank(tw, ts, tb, p)
            if not bit:
                side = _empty_side(tw, p, sh, tree_kbits)
                break
            dep += 1
            stack[dep] = rank * group
        if first:
            low = dep
            first = False
        if hit:
            break
        if dep == level4:
            skip = False
            if kbits == 2:  # the leaf group is the brick's word, in the tree's own bit order
                lq = stack[dep] - len_t
                word = lw[np.uint64(lq >> 6)]
                bit = cell_bit(ix, iy, iz, 1)
                if (word >> bit) & 1:  # the cell itself: most rays that reach a leaf group hit there
                    attr = rank1(lw, ls, lb, lq + bit)
                    hit, tc, later = surface_hit(contour, codes, qs, stack, attr, ox, oy, oz, dx, dy, dz, ix, iy, iz,
                                                 t, tbx, tby, tbz, face, tmin, tmax)
                    if hit:
                        break
                    skip = True  # its contour missed: the walk goes on from it
                octants, lbyte0, fetched = occupied_quarters(word), 0, 0xFF  # L is not read
            else:  # the children's bytes lie in L, read as the ray enters each
                word = np.int64(0)
                octants, lbyte0 = _brick(tw, brick_lbyte, brick_t0, stack[dep])
                fetched = 0
            (state, t, ix, iy, iz, tbx, tby, tbz, face, px, py, pz, jumps, hit, tc, later,
             attr) = brick_surface(word, octants, lbytes, lbyte0, fetched, ox, oy, oz, dx, dy, dz, vx, vy, vz,
                                   ix, iy, iz, tbx, tby, tbz, t, face, tmax, n, jumps, kbits - 1, skip,
                                   _brick_voxel, (lw, ls, lb, stack[dep] - len_t, kbits), contour, codes, qs,
                                   stack, tmin)
            if hit or state < 0:
                break
            continue
        t, ix, iy, iz, tbx, tby, tbz, face = leave_empty(ox, oy, oz, dx, dy, dz, vx, vy, vz,
                                                         ix, iy, iz, tbx, tby, tbz, side, n)
        if t >= tmax or not inside(ix, iy, iz, n):
            break
    keep_entry(stack, ex, ey, ez, low)
    if hit:
        face = entry_face(ox, oy, oz, dx, dy, dz, vx, vy, vz, ix, iy, iz, t, face)
        return tc * tscale, ix, iy, iz, attr, jumps, contour_face(face, later)
    return np.inf, -1, -1, -1, -1, jumps, -1


@inline_loop
def trace_k2(data, n, ox, oy, oz, dx, dy, dz, exclusive, tmin, tmax, stack):
    return trace_k3(data, n, ox, oy, oz, dx, dy, dz, exclusive, tmin, tmax, stack, 1)


@inline_loop
def trace_k4(data, n, ox, oy, oz, dx, dy, dz, exclusive, tmin, tmax, stack):
    return trace_k3(data, n, ox, oy, oz, dx, dy, dz, exclusive, tmin, tmax, stack, 2)


@kernel
def _cast_k2(data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f, taken):
    cast_chunks(trace_k2, data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f, taken)


@kernel
def _cast_k4(data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f, taken):
    cast_chunks(trace_k4, data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f, taken)


@kernel
def _contains_k3(tw, ts, tb, lw, len_t, kbits, depth, coords, out):
    group = np.int64(1) << (3 * kbits)
    mask = (1 << kbits) - 1
    for i in range(coords.shape[0]):
        x = coords[i, 0]; y = coords[i, 1]; z = coords[i, 2]
        start = np.int64(0)
        found = False
        for dep in range(depth):
            p = start + _digit(x, y, z, kbits * (depth - dep - 1), kbits, mask)
            if dep == depth - 1:
                found = get_bit(lw, p - len_t) == 1
                break
            if not get_bit(tw, p):
                break
            start = rank1(tw, ts, tb, p + 1) * group
        out[i] = found


@register
class K3Tree(Structure):
    """Compact k^3-tree, k = 2 (default) or 4 (see module docstring for costs)."""

    kind = "k3tree"
    variants = {"k3tree": {}, "k3tree-k4": {"k": 4}}

    @classmethod
    def check_options(cls, k=2, **options):
        if options:
            raise StructureError(f"k3tree takes only the option k, got {sorted(options)}")
        if k not in (2, 4):
            raise StructureError(f"k3tree needs k = 2 or k = 4, got {k!r}")

    def __init__(self, grid, k=2):
        super().__init__(grid)
        self.check_options(k=k)
        self.k = k
        self.kbits = 1 if k == 2 else 2
        self.depth = tree_depth(grid.resolution, self.kbits)
        if self.depth > MAX_DEPTH:
            raise StructureError("resolution too large for the k3tree stack")
        order, levels = sorted_levels(grid.coords, self.kbits, self.depth)
        self._codes = encode_normals(grid.normals[order])
        self._keep_contours(order)
        group = 1 << (3 * self.kbits)
        t_pos, l_pos = [], None
        offset = 0
        for d in range(1, self.depth + 1):
            child = levels[d]
            parent = np.searchsorted(levels[d - 1], child >> (3 * self.kbits))
            pos = parent.astype(np.int64) * group + (child & (group - 1))
            if d < self.depth:
                t_pos.append(pos + offset)
                offset += len(levels[d - 1]) * group
            else:
                l_pos = pos
                len_l = len(levels[d - 1]) * group
        self.T = BitVector(offset, np.concatenate(t_pos) if t_pos else np.zeros(0, np.int64))
        self.L = BitVector(len_l, l_pos)
        self.groups = sum(len(c) for c in levels[:-1])
        # the nodes of side 4 (k = 2), walked as bricks: their groups lie in T from brick_t0
        level4 = self.depth - BRICK_SHIFT
        bricks = len(levels[level4]) if self.kbits == 1 and level4 >= 0 else 0
        self.brick_t0 = sum(len(levels[d]) for d in range(level4)) * group if bricks else 0
        self.brick_lbyte = np.empty(bricks, np.int32)  # L bytes number the side-2 nodes: < 2^31
        _brick_lbytes(self.T.words_i64, self.T.super, self.T.block, self.T.length, self.brick_t0,
                      self.brick_lbyte)
        # the top table (module docstring): none is an empty array and depth 0, never read
        self.top_level, self.top_shift = _top_layout(grid.resolution, self.kbits, self.depth,
                                                     self._tree_bytes(), self.T.length)
        self.top_side = grid.resolution >> self.top_shift if self.top_level else 0
        self.top_table = np.zeros(self.top_side ** 3, np.int32)
        _top_entries(self.T.words_i64, self.T.super, self.T.block, self.kbits, self.depth, self.top_level,
                     self.top_shift, self.top_side, self.top_table)

    @classmethod
    def estimate_bytes(cls, grid, k=2, **options):
        kbits = 1 if k == 2 else 2
        counts = grid.node_counts(kbits)
        group = 1 << (3 * kbits)
        t_bits, t_dir = bitvector_sizes(sum(counts[:-2]) * group)
        l_bits, l_dir = bitvector_sizes(counts[-2] * group)
        bricks = counts[-1 - BRICK_SHIFT] if kbits == 1 and len(counts) > BRICK_SHIFT else 0
        tree = t_bits + t_dir + l_bits + bricks * 4
        level, shift = _top_layout(grid.resolution, kbits, tree_depth(grid.resolution, kbits), tree,
                                   sum(counts[:-2]) * group)
        table = 4 * (grid.resolution >> shift) ** 3 if level else 0
        return tree + table + l_dir + len(grid) * 4 + contour_bytes(grid)  # what nbytes will count

    @property
    def normal_codes(self):
        return self._codes

    def _tree_bytes(self):
        """T, its directory, L and ``brick_lbyte``: what the top table is sized against."""
        return self.T.bits_bytes + self.T.directory_bytes + self.L.bits_bytes + self.brick_lbyte.nbytes

    def _memory_bytes(self):
        return self._tree_bytes() + self.top_table.nbytes

    def _attribute_bytes(self):
        return self._codes.nbytes + self.L.directory_bytes

    def _internal_nodes(self):
        return self.groups

    def _levels(self):
        return self.depth + 1

    def build_options(self):
        return {"k": self.k}

    def _extra_stats(self):
        return {"k": self.k, "t_bits": self.T.length, "l_bits": self.L.length,
                "rank_directory_bytes": self.T.directory_bytes, "top_table_depth": self.top_level,
                "top_table_bytes": int(self.top_table.nbytes)}

    def _args(self):
        return (self.T.words_i64, self.T.super, self.T.block, self.L.words_i64, self.L.super,
                self.L.block, self.T.length, self.kbits, self.depth, self.L.words.view(np.uint8),
                self.brick_lbyte, self.brick_t0, self.top_table, self.top_level, self.top_shift, self.top_side)

    def _contains(self, coords):
        out = np.zeros(len(coords), dtype=bool)
        _contains_k3(self.T.words_i64, self.T.super, self.T.block, self.L.words_i64,
                     self.T.length, self.kbits, self.depth, coords, out)
        return out

    def trace(self, org, dirs, exclusive, tmax, hits, tiles=NO_TILES, contour=False):
        cast = _cast_k2 if self.kbits == 1 else _cast_k4
        run_lanes(cast, self._args() + self._surface_args(contour) + tiles[4:], self.resolution, org, dirs, exclusive,
                  tmax, tiles, hits.t, hits.voxel, hits.jumps, hits.attribute, hits.face)
