"""Structures: the registry, membership, rank, node counts, stats and memory accounting.

Counts and sizes are checked against computations that share nothing with the builds:
nodes are Python sets of ``coords // side``, sizes are the sums of the arrays a structure
holds, found by walking its attributes.
"""
import functools
import pathlib

import numpy as np
import pytest

import engine
from engine.bitvector import BitVector, rank_all
from engine.structures.base import unregister
from toy_structure import SortedKeys

MODELS = pathlib.Path(__file__).resolve().parents[2] / "models"
BUILTIN = ["array", "octree", "k3tree", "k3tree-k4"]


def test_registry_lists_every_structure_and_the_toy():
    names = [v.name for v in engine.variants()]
    assert names[:4] == BUILTIN and "toy" in names
    assert engine.variant("k3tree-k4").options == {"k": 4} and engine.KINDS["toy"] is SortedKeys
    grid = engine.VoxelGrid.from_coords([[1, 2, 3]], 4)
    assert isinstance(engine.build(grid, "toy"), SortedKeys)
    unregister("toy")
    try:
        assert "toy" not in [v.name for v in engine.variants()] and "toy" not in engine.KINDS
        with pytest.raises(engine.StructureError, match="unknown structure"):
            engine.build(grid, "toy")
    finally:
        engine.register(SortedKeys)
    with pytest.raises(engine.StructureError, match="registered already"):
        engine.register(type("Other", (SortedKeys,), {}))  # same kind, another class
    with pytest.raises(engine.StructureError, match="Structure subclass"):
        engine.register(dict)


@pytest.mark.parametrize("length", [0, 1, 63, 64, 65, 255, 256, 257, 2047, 2048, 2049, 70001])
@pytest.mark.parametrize("density", [0.0, 0.05, 0.5, 1.0])
def test_rank_at_every_position(length, density):
    rng = np.random.default_rng(length)
    bits = rng.random(length) < density
    bv = BitVector(length, np.flatnonzero(bits))
    out = np.empty(length + 1, np.int64)
    rank_all(bv.words_i64, bv.super, bv.block, length, out)
    np.testing.assert_array_equal(out, np.concatenate([[0], np.cumsum(bits)]))
    assert bv.ones == bits.sum()
    assert [bv[i] for i in range(min(length, 200))] == bits[:200].astype(int).tolist()
    assert bv.directory_bytes <= 0.26 * bv.bits_bytes + 16


@pytest.mark.parametrize("words", [0, 1, 5, 300])
def test_ones_before_each_word_by_counting_its_bits(words):
    """``ones_before`` (the skip map's and the octree's bricks' one-level rank) against Python
    counting the set bits of every word before, words with the sign bit set among them."""
    from engine.bitvector import ones_before

    rng = np.random.default_rng(words)
    w = rng.integers(-2 ** 63, 2 ** 63, words, dtype=np.int64)
    w[::7] = -1  # all 64 bits
    w[1::5] = 0
    got = ones_before(w)
    assert got.dtype == np.int32 and len(got) == words
    want, total = [], 0
    for x in w.tolist():
        want.append(total)
        total += bin(x & (2 ** 64 - 1)).count("1")
    assert got.tolist() == want


@pytest.mark.parametrize("n", [1, 2, 4, 8, 16, 32])
def test_contains_matches_coordinate_set(variant, n):
    rng = np.random.default_rng(n)
    occ = rng.random((n, n, n)) < 0.1
    grid = engine.VoxelGrid.from_coords(np.argwhere(occ), n)
    s = variant.build(grid)
    every = np.argwhere(np.ones((n, n, n), bool))
    np.testing.assert_array_equal(s.contains(every), occ.reshape(-1))
    assert not s.contains([[-1, 0, 0], [n, 0, 0], [0, 0, 10 * n]]).any()


# -- node counts against brute force ---------------------------------------------------------

def brute_force_levels(coords, n, k):
    """Non-empty nodes per level of a k-ary tree over the n^3 grid, root first, voxels last:
    the number of distinct ``coords // side`` for side = k^depth ... k, 1 (the root counts
    even in an empty grid)."""
    depth = 1
    while k ** depth < n:
        depth += 1
    levels = [len({tuple(c) for c in (np.asarray(coords, np.int64) // k ** (depth - d)).tolist()})
              for d in range(depth + 1)]
    levels[0] = 1
    return levels


@functools.cache
def count_grids():
    rng = np.random.default_rng(1)
    grids = [engine.VoxelGrid.from_coords(np.zeros((0, 3), int), 8),
             engine.VoxelGrid.from_coords([[0, 0, 0]], 1)]
    for n, m in [(2, 5), (8, 500), (64, 500), (128, 3000)]:
        grids.append(engine.VoxelGrid.from_coords(rng.integers(0, n, (m, 3)), n))
    mesh = engine.load_mesh(MODELS / "teapot.stl")
    grids.append(engine.voxelize(mesh, 64))
    return grids


@pytest.mark.parametrize("g", range(7))
def test_node_and_level_counts_against_brute_force(g):
    grid = count_grids()[g]
    n = grid.resolution
    for k, kbits in [(2, 1), (4, 2)]:
        assert grid.node_counts(kbits) == brute_force_levels(grid.coords, n, k)
    levels = brute_force_levels(grid.coords, n, 2)
    o = engine.build(grid, "octree")
    st = o.stats()
    assert st["internal_nodes"] == sum(levels[:-1]) and st["levels"] == len(levels)
    assert np.count_nonzero(o.children >= 0) == sum(levels[1:])  # one pointer per non-root node
    for k in (2, 4):
        levels = brute_force_levels(grid.coords, n, k)
        t = engine.build(grid, "k3tree", k=k)
        st = t.stats()
        assert st["internal_nodes"] == sum(levels[:-1]) and st["levels"] == len(levels)
        assert t.T.length == k ** 3 * sum(levels[:-2]) and t.L.length == k ** 3 * levels[-2]
        assert t.T.ones == sum(levels[1:-1]) and t.L.ones == levels[-1] == len(grid)
    st = engine.build(grid, "array").stats()
    assert st["internal_nodes"] == 0 and st["levels"] == 1


# -- stats and memory accounting --------------------------------------------------------------

def held_arrays(s):
    """The NumPy buffers a structure holds, found by walking its attributes (the grid it
    keeps excluded, views counted once through the array they view)."""
    found = {}

    def visit(x, depth):
        if isinstance(x, np.ndarray):
            while isinstance(x.base, np.ndarray):
                x = x.base
            found[id(x)] = x
        elif isinstance(x, engine.VoxelGrid) or depth > 4:
            return
        elif isinstance(x, (list, tuple)):
            for y in x:
                visit(y, depth + 1)
        elif isinstance(x, dict):
            for y in x.values():
                visit(y, depth + 1)
        elif hasattr(x, "__dict__") and not isinstance(x, type):
            for y in vars(x).values():
                visit(y, depth + 1)

    visit(s, 0)
    return list(found.values())


STAT_KEYS = {"structure", "resolution", "voxels", "memory_bytes", "attribute_bytes", "contour_bytes",
             "internal_nodes", "levels", "dimensionality", "dimensionality_mean", "bits_per_voxel", "build_seconds"}


@functools.cache
def teapot_grid():
    return engine.voxelize(engine.load_mesh(MODELS / "teapot.stl"), 64)


def test_stats_and_nbytes_are_the_arrays_held(variant):
    grid = teapot_grid()
    s = variant.build(grid)
    st = s.stats()
    assert STAT_KEYS <= set(st), STAT_KEYS - set(st)
    assert st["structure"] == variant.kind and st["voxels"] == len(grid) and st["resolution"] == 64
    assert st["bits_per_voxel"] == pytest.approx(8 * st["memory_bytes"] / len(grid))
    assert 1.5 < st["dimensionality_mean"] < 3.0
    assert st["build_seconds"] > 0
    assert s.normals.shape == (len(grid), 3) and s.normals.dtype == np.float32
    assert st["contour_bytes"] == 0  # a grid voxelized without contours
    assert s.nbytes == st["memory_bytes"] + st["attribute_bytes"]
    assert s.nbytes == sum(a.nbytes for a in held_arrays(s))
    assert st["attribute_bytes"] >= s.normal_codes.nbytes == 4 * len(grid)


def test_prepare_frames_builds_what_frames_would_and_nbytes_counts_it(variant):
    """After prepare_frames, nbytes holds the coarse blocks and the skip map too, and no frame
    adds to it afterwards (a cache that sized the entry then stays right)."""
    from engine.coarse import BLOCK_GRIDS, block_shift

    grid = teapot_grid()
    s = variant.build(grid)
    own = s.nbytes
    assert s.prepare_frames() is s
    prepared = s.nbytes  # before the lookups below, which would build what is missing
    if not s.skips_empty_space:  # the dense array: no coarse pass, nothing built
        assert prepared == own
        return
    # grids whose blocks have the same size share one array (at 64^3: the 128 and 64 grids, one cell a block)
    blocks = {shift: b for b, shift in (s.coarse_blocks(side) for side in BLOCK_GRIDS)}
    assert len(blocks) == len({block_shift(grid.resolution, side) for side in BLOCK_GRIDS})
    extra = sum(b.nbytes for b in blocks.values()) + sum(a.nbytes for a in s.skip_map[:3])
    assert extra > 0 and prepared == s.nbytes == own + extra
    bounds = (grid.origin, grid.origin + grid.voxel_size * grid.resolution)
    for w, h in ((640, 480), (40, 30), (8, 8)):
        engine.render(s, engine.Camera.framing(bounds, w, h))
    assert s.nbytes == own + extra


def test_memory_is_what_each_layout_documents():
    """The documented sizes, from brute-force node counts (not from the builds' arrays)."""
    grid = teapot_grid()
    n, m = 64, len(grid)
    # one bit a cell in 8^3 bricks of 64 bytes, plus 64 bytes of room to align them to a cache line
    assert engine.build(grid, "array").stats()["memory_bytes"] == max(n, 8) ** 3 // 8 + 64
    assert engine.build(engine.VoxelGrid.from_coords([[1, 2, 3]], 4), "array").stats()["memory_bytes"] == 128
    levels = brute_force_levels(grid.coords, n, 2)
    # 8 int32 a node, and a node of side 4 a 64-bit brick (its cells' bits) and an int32 rank
    assert engine.build(grid, "octree").stats()["memory_bytes"] == 32 * sum(levels[:-1]) + 12 * levels[-3]
    for k in (2, 4):
        levels = brute_force_levels(grid.coords, n, k)
        t_bits, l_bits = k ** 3 * sum(levels[:-2]), k ** 3 * levels[-2]
        st = engine.build(grid, "k3tree", k=k).stats()
        # T and L, one bit a child, plus the rank directory over T (25.1 %), a padding word
        # each, and for k = 2 an int32 a node of side 4 (its first child's L byte)
        bricks = 4 * levels[-3] if k == 2 else 0
        # and the top table, 4 bytes a block of its side (its rule: tests/engine/test_top_table.py)
        table = st["top_table_bytes"]
        side = 2 ** ((1 if k == 2 else 2) * (len(levels) - 1 - st["top_table_depth"]))
        assert table == 4 * (n // side) ** 3 > 0  # the teapot at 64^3 has one for either k
        assert ((t_bits + l_bits) / 8 + 16 + bricks + table <= st["memory_bytes"]
                <= 1.251 * t_bits / 8 + l_bits / 8 + 64 + bricks + table)
        assert 4 * m <= st["attribute_bytes"] <= 4.5 * m  # 32-bit normals, the L directory


@functools.cache
def estimate_grids():
    rng = np.random.default_rng(4)
    grids = [engine.VoxelGrid.from_coords(np.zeros((0, 3), int), 8),
             engine.VoxelGrid.from_coords([[3, 1, 2]], 4),
             engine.VoxelGrid.from_coords(rng.integers(0, 256, (2000, 3)), 256),
             engine.VoxelGrid.from_coords(np.argwhere(rng.random((32, 32, 32)) < 0.5), 32),
             teapot_grid()]
    return grids


def test_estimate_bytes_bounds_the_build(variant):
    """estimate_bytes is what build(max_bytes=) refuses with: never below what the build then
    takes (nbytes), and not far above it. Measured: every estimate is exact today."""
    for grid in estimate_grids():
        est = engine.estimate_bytes(grid, variant.kind, **variant.options)
        s = variant.build(grid, max_bytes=est)
        assert s.nbytes <= est <= 1.5 * s.nbytes + 256, (grid, est, s.nbytes)


def test_k3tree_much_smaller_than_octree():
    mesh = engine.load_mesh(MODELS / "bunny.stl")
    grid = engine.voxelize(mesh, 128)
    o = engine.build(grid, "octree").stats()["memory_bytes"]
    k = engine.build(grid, "k3tree").stats()["memory_bytes"]
    assert k < 0.1 * o


def test_build_errors():
    grid = engine.VoxelGrid.from_coords([[0, 0, 0]], 4)
    with pytest.raises(engine.StructureError, match="unknown structure"):
        engine.build(grid, "bvh")
    with pytest.raises(engine.StructureError, match="k = 2 or k = 4"):
        engine.build(grid, "k3tree", k=3)
    with pytest.raises(engine.StructureError, match="takes no options"):
        engine.build(grid, "octree", k=2)
    big = engine.VoxelGrid.from_coords([[0, 0, 0]], 2048)
    with pytest.raises(engine.StructureError, match="over the limit"):
        engine.build(big, "array", max_bytes=512 * 2**20)
    with pytest.raises(ValueError):
        engine.VoxelGrid.from_coords([[0, 0, 4]], 4)
    with pytest.raises(ValueError):
        engine.VoxelGrid.from_coords([[0.5, 0, 0]], 4)


def test_grid_save_load_roundtrip(tmp_path):
    rng = np.random.default_rng(2)
    grid = engine.VoxelGrid(rng.integers(0, 16, (50, 3)), 16, (1.0, 2.0, 3.0), 0.5,
                            rng.normal(size=(50, 3)))
    path = tmp_path / "g.npz"
    grid.save(path)
    back = engine.VoxelGrid.load(path)
    np.testing.assert_array_equal(back.coords, grid.coords)
    np.testing.assert_array_equal(back.normals, grid.normals)
    assert back.voxel_size == 0.5 and back.origin.tolist() == [1, 2, 3]
    (tmp_path / "bad.npz").write_bytes(b"not a grid")
    with pytest.raises(engine.GridError):
        engine.VoxelGrid.load(tmp_path / "bad.npz")
