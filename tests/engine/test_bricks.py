"""The trees' leaf bricks (engine/structures/bricks.py) against what they replace.

In a node of side 4 the trees step cell by cell through one 64-bit word of the node's
occupancy (the octree's brick, the k^3-tree's child bytes in L for k = 2, its leaf group for
k = 4). The walk must be the tree walk it replaces: the same t, voxel,
attribute, face and jump count on every ray, bit for bit. The reference is the octree's
walk before the bricks, kept here verbatim; the words are checked against ``contains``.
"""
import numpy as np
import pytest

import engine
from engine._numba import bit_length64, helper, kernel, popcount64, run_lanes
from engine.bitvector import bit_rank
from engine.dda import entry_face, inside, leave_empty, start_ray
from engine.structures.base import NO_TILES, cast_chunks, keep_entry, resume_depth
from engine.structures.bricks import brick_bit, cell_bit, occupied_octants, occupied_quarters, part
from engine.structures.k3tree import _brick, _digit
from hitcheck import (assert_hits_equal, assert_same, awkward_rays, block_plane_rays, grid_with_normals,
                      plane_times, reference)

TREES = ("octree", "k3tree", "k3tree-k4")


@helper
def _tree_walk(data, n, ox, oy, oz, dx, dy, dz, exclusive, tmin, tmax, stack):
    """The octree's walk before its bricks: every node, down to the voxels, from the table."""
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


@kernel
def _tree_walk_cast(data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f, taken):
    cast_chunks(_tree_walk, data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f, taken)


def tree_walk_hits(octree, o, d, exclusive=False, tmax=None):
    o = np.ascontiguousarray(np.broadcast_to(o, d.shape), dtype=np.float64)
    m = len(d)
    hits = engine.Hits(np.empty(m), np.empty((m, 3), np.int32), np.empty(m, np.int32),
                       np.empty(m, np.int64), np.empty(m, np.int8))
    tmax = np.atleast_1d(np.asarray(np.inf if tmax is None else tmax, dtype=np.float64))
    run_lanes(_tree_walk_cast, (octree.children.reshape(-1), octree.depth), octree.resolution, o,
              np.ascontiguousarray(d, dtype=np.float64), exclusive, tmax, NO_TILES,
              hits.t, hits.voxel, hits.jumps, hits.attribute, hits.face)
    return hits


def normal_codes_of(s, hits):
    """The encoded normal each hit names (0 for a miss): attributes index each structure's
    own voxel order, so trees are compared by what they name."""
    codes = np.zeros(len(hits), np.uint32)
    hit = hits.attribute >= 0
    codes[hit] = s.normal_codes[hits.attribute[hit]]
    return codes


def assert_walks_as_the_tree(grid, o, d, exclusive=False, tmax=None, what=""):
    """Every tree's walk (with bricks) against the octree's walk without them."""
    octree = engine.build(grid, "octree")
    old = tree_walk_hits(octree, o, d, exclusive, tmax)
    old_codes = normal_codes_of(octree, old)
    for name in TREES:
        s = engine.variant(name).build(grid)
        new = engine.cast_grid(s, o, d, exclusive=exclusive, tmax=tmax)
        codes = normal_codes_of(s, new)
        fields = [("t", new.t, old.t), ("voxel", new.voxel, old.voxel), ("face", new.face, old.face),
                  ("normal", codes, old_codes), ("miss", new.attribute < 0, old.attribute < 0)]
        # k = 4 pads a grid of side 2, 8, 32... to a power of 4: when the grid is empty its
        # root's empty quarter (the whole grid) is left in one jump, where the octree's root,
        # the grid itself, is never left as a node; else both trees leave the same nodes
        if len(grid) or name != "k3tree-k4" or (grid.resolution.bit_length() - 1) % 2 == 0:
            fields.append(("jumps", new.jumps, old.jumps))
        assert_same(fields, o, d, f"{what} {name}")
    return old


# -- the words ----------------------------------------------------------------------------

@kernel
def _bits_and_octants(words, bits, octants):
    for w in range(words.shape[0]):
        octants[w] = occupied_octants(words[w])
    for c in range(64):
        bits[c] = brick_bit(c >> 4, (c >> 2) & 3, c & 3)


def test_brick_bits_and_occupied_octants_against_brute_force():
    rng = np.random.default_rng(2)
    words = rng.integers(-2**63, 2**63, 4000, dtype=np.int64)
    # sparse words (one or two cells), and words with whole octants empty
    words[:1000] = np.int64(1) << rng.integers(0, 64, 1000)
    words[1000:2000] &= rng.integers(-2**63, 2**63, 1000, dtype=np.int64)
    words[2000:2500] = 0
    words[2500] = -1
    bits = np.empty(64, np.int64)
    octants = np.empty(len(words), np.int64)
    _bits_and_octants(words, bits, octants)
    for c in range(64):  # the trees' digit order: octant (x >> 1, y >> 1, z >> 1), then the cell
        x, y, z = c >> 4, (c >> 2) & 3, c & 3
        octant = ((x >> 1) << 2) | ((y >> 1) << 1) | (z >> 1)
        assert bits[c] == octant * 8 + (((x & 1) << 2) | ((y & 1) << 1) | (z & 1))
    u = words.view(np.uint64)
    for w in range(len(words)):
        want = sum(1 << j for j in range(8) if (int(u[w]) >> (8 * j)) & 0xFF)
        assert octants[w] == want, (w, hex(int(u[w])))


@kernel
def _octree_words(children, depth, bricks, base, corners, out):
    for i in range(corners.shape[0]):
        node = np.int64(0)
        for dep in range(depth - 2):
            sh = depth - dep - 1
            x = corners[i, 0]; y = corners[i, 1]; z = corners[i, 2]
            node = children[node, (((x >> sh) & 1) << 2) | (((y >> sh) & 1) << 1) | ((z >> sh) & 1)]
        out[i] = bricks[node - base]


@kernel
def _k3_words(tw, ts, tb, brick_lbyte, brick_t0, depth, lbytes, corners, out, octs):
    for i in range(corners.shape[0]):
        g = np.int64(0)
        for dep in range(depth - 2):
            p = g + _digit(corners[i, 0], corners[i, 1], corners[i, 2], depth - dep - 1, 1, 1)
            bit, rank = bit_rank(tw, ts, tb, p)
            g = rank * 8
        octants, lbyte0 = _brick(tw, brick_lbyte, brick_t0, g)
        word = np.int64(0)
        for j in range(8):  # the bytes the walk reads as the ray enters each octant
            if (octants >> j) & 1:
                word |= np.int64(lbytes[lbyte0 + popcount64(octants & ((1 << j) - 1))]) << (8 * j)
        out[i] = word
        octs[i] = octants


def brick_words(s, corners):
    out = np.empty(len(corners), np.int64)
    if s.kind == "octree":
        _octree_words(s.children, s.depth, s.bricks, s.brick_base, corners, out)
        return out, None
    octs = np.empty(len(corners), np.int64)
    _k3_words(s.T.words_i64, s.T.super, s.T.block, s.brick_lbyte, s.brick_t0, s.depth, s.L.words.view(np.uint8),
              corners, out, octs)
    return out, octs


@pytest.mark.parametrize("n, fill", [(4, 0.5), (8, 0.1), (16, 0.02), (32, 0.3), (64, 0.004)])
def test_each_brick_word_is_its_nodes_cells(n, fill):
    """For every occupied node of side 4, each of its 64 bits says whether its cell is a voxel
    (the k^3-tree: the bytes the walk reads from L, one an occupied octant)."""
    rng = np.random.default_rng(n)
    grid = grid_with_normals(np.argwhere(rng.random((n, n, n)) < fill), n, seed=n)
    occupied = set(map(tuple, grid.coords.tolist()))
    corners = np.unique(grid.coords >> 2, axis=0) << 2
    for name in ("octree", "k3tree"):
        s = engine.variant(name).build(grid)
        words, octs = brick_words(s, corners)
        u = words.view(np.uint64)
        for i, corner in enumerate(corners.tolist()):
            for c in range(64):
                x, y, z = c >> 4, (c >> 2) & 3, c & 3
                bit = ((((x >> 1) << 2) | ((y >> 1) << 1) | (z >> 1)) << 3) | ((x & 1) << 2) | ((y & 1) << 1) | (z & 1)
                cell = (corner[0] + x, corner[1] + y, corner[2] + z)
                assert ((int(u[i]) >> bit) & 1) == (cell in occupied), (name, corner, cell)
        if octs is not None:
            want = np.empty(len(words), np.int64)
            _bits_and_octants(words, np.empty(64, np.int64), want)
            np.testing.assert_array_equal(octs, want)


@pytest.mark.parametrize("n, fill", [(4, 0.5), (8, 0.1), (16, 0.02), (32, 0.3), (64, 0.004), (128, 0.001)])
def test_each_octree_brick_rank_and_bit_name_the_voxel_the_children_table_holds(n, fill):
    """The octree names a brick's hit voxel by rank (``brick_rank`` + the set bits below the
    hit's), never reading the children table's last level: at every set bit of every brick
    that index must be the one that level stores."""
    rng = np.random.default_rng(7 * n)
    grid = grid_with_normals(np.argwhere(rng.random((n, n, n)) < fill), n, seed=n)
    s = engine.build(grid, "octree")
    first, ranks, words = s.brick_base, s.brick_rank, s.bricks.view(np.uint64)
    assert ranks.dtype == np.int32 and len(ranks) == len(words)
    checked = 0
    for i, word in enumerate(words.tolist()):
        for bit in range(64):
            if not (word >> bit) & 1:
                continue
            child = s.children[first + i, bit >> 3]
            below = bin(word & ((1 << bit) - 1)).count("1")
            assert int(s.children[child, bit & 7]) == int(ranks[i]) + below, (n, i, bit)
            checked += 1
    assert checked == len(grid)  # every voxel lies in a brick, once


@kernel
def _quarters_and_parts(words, quarters, bits, parts, digits):
    for w in range(words.shape[0]):
        quarters[w] = occupied_quarters(words[w])
    for c in range(64):
        x = c >> 4; y = (c >> 2) & 3; z = c & 3
        bits[c] = cell_bit(x, y, z, 1)
        parts[c] = part(x, y, z, 1)
        digits[c] = _digit(x, y, z, 0, 2, 3)  # the k = 4 tree's own digit at the leaf level


def test_k4_leaf_words_cells_and_occupied_quarters_against_brute_force():
    """A k = 4 leaf group is the brick word as it lies in L: each cell's bit is its digit there,
    and bit part(cell) of occupied_quarters says whether the cell's 2x2x2 quarter holds a voxel."""
    rng = np.random.default_rng(4)
    words = rng.integers(-2**63, 2**63, 4000, dtype=np.int64)
    words[:1000] = np.int64(1) << rng.integers(0, 64, 1000)  # one cell (the sign bit too)
    words[1000:2000] &= rng.integers(-2**63, 2**63, 1000, dtype=np.int64)
    words[2000:2064] = np.int64(1) << np.arange(64)  # every cell alone
    words[2064:2500] = 0
    words[2500] = -1
    quarters = np.empty(len(words), np.int64)
    bits, parts, digits = (np.empty(64, np.int64) for _ in range(3))
    _quarters_and_parts(words, quarters, bits, parts, digits)
    assert np.array_equal(bits, digits) and np.array_equal(bits, np.arange(64))
    u = words.view(np.uint64)
    for w in range(len(words)):
        cells = [c for c in range(64) if (int(u[w]) >> c) & 1]
        # the parts: (x >> 1, y >> 1, z >> 1) as qx + 2 qz + 4 qy
        want = sum({1 << ((c >> 5) | (((c & 3) >> 1) << 1) | ((((c >> 2) & 3) >> 1) << 2)) for c in cells})
        assert quarters[w] == want, (w, hex(int(u[w])))
    for c in range(64):
        assert parts[c] == (c >> 5) | (((c & 3) >> 1) << 1) | ((((c >> 2) & 3) >> 1) << 2)


# -- the walks ----------------------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 2, 4, 8, 16, 64])
@pytest.mark.parametrize("fill", [0.0, 0.003, 0.05, 0.4])
def test_brick_walk_is_the_tree_walk(n, fill):
    rng = np.random.default_rng(100 * n + int(fill * 1000))
    grid = grid_with_normals(np.argwhere(rng.random((n, n, n)) < fill), n, seed=n + 1)
    o, d = awkward_rays(n, rng, 4000)
    for exclusive in (False, True):
        for tmax in (None, rng.uniform(0, 2 * n, len(o)), plane_times(o, d, n, rng), 0.0):
            assert_walks_as_the_tree(grid, o, d, exclusive, tmax, f"n={n} fill={fill} exclusive={exclusive}")


@pytest.mark.parametrize("n", [8, 32])
def test_rays_on_brick_planes_edges_and_corners(n):
    rng = np.random.default_rng(n + 3)
    # solid bricks, empty bricks and single cells at brick corners
    cells = np.argwhere(rng.random((n, n, n)) < 0.03)
    solid = np.argwhere(np.ones((4, 4, 4), bool)) + 4 * rng.integers(0, n // 4, 3)
    corners = (rng.integers(0, n // 4, (20, 3)) * 4 + rng.choice([0, 3], (20, 3)))
    grid = grid_with_normals(np.unique(np.vstack([cells, solid, corners]), axis=0), n, seed=n)
    o, d = block_plane_rays(n, 4, rng, 6000)
    for exclusive in (False, True):
        assert_walks_as_the_tree(grid, o, d, exclusive, None, f"brick planes n={n}")
        for name in TREES:
            s = engine.variant(name).build(grid)
            hits = engine.cast_grid(s, o, d, exclusive=exclusive)
            assert_hits_equal(s, hits, reference(grid, o, d, exclusive=exclusive), o, d, f"brick planes n={n}")


def test_origins_inside_occupied_bricks():
    n = 16
    rng = np.random.default_rng(8)
    cells = np.argwhere(rng.random((n, n, n)) < 0.25)
    grid = grid_with_normals(cells, n, seed=8)
    pick = cells[rng.integers(0, len(cells), 3000)].astype(float)
    o = pick + rng.choice([0.0, 0.5, 1.0, 0.25], (3000, 3))
    d = rng.normal(size=(3000, 3))
    d[rng.random((3000, 3)) < 0.3] = 0.0
    d[np.all(d == 0, axis=1), 1] = 1.0
    for exclusive in (False, True):
        assert_walks_as_the_tree(grid, o, d, exclusive, None, f"inside, exclusive={exclusive}")


def test_huge_sparse_grid():
    """4096^3 with voxels at corners and edges of bricks far apart: long walks through big
    empty nodes into bricks, against the brute force."""
    n = 4096
    rng = np.random.default_rng(9)
    cells = np.vstack([rng.integers(0, n // 4, (300, 3)) * 4 + rng.choice([0, 3], (300, 3)),
                       [[0, 0, 0], [n - 1, n - 1, n - 1], [2048, 2047, 2048]]])
    grid = grid_with_normals(np.unique(cells, axis=0), n, seed=9)
    o = rng.uniform(-10, n + 10, (3000, 3))
    d = cells[rng.integers(0, len(cells), 3000)] + rng.choice([0.0, 0.5, 1.0], (3000, 3)) - o
    old = assert_walks_as_the_tree(grid, o, d, what="4096")
    assert np.isfinite(old.t).mean() > 0.5
    s = engine.build(grid, "k3tree")
    assert_hits_equal(s, engine.cast_grid(s, o, d), reference(grid, o, d), o, d, "4096")
