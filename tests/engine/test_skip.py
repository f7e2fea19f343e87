"""The rays' skip of empty blocks (``engine.coarse.skip_empty_blocks``) against the plain walk.

With a frame's coarse pass each tree moves a ray on to the first occupied block of a
two-level grid (``engine.coarse.skip_map``) before it walks. Here the skip runs on rays made to hit its special cases
(origins on block planes, along axes, through block edges and corners, grazing, from far
away, tmax on a block plane) for top blocks of side 4 to 4096 (sub-blocks of 1 to 1024), with tiles starting at 0 and at
conservative late starts: every ray's t, voxel, attribute and face must be the plain walk's
and the brute force's.
"""
import numpy as np
import pytest

import engine
from engine.cast import cast_grid_rays
from engine.coarse import skip_map
from hitcheck import (assert_hits_equal, assert_same, awkward_rays, block_plane_rays, grid_with_normals,
                      hit_fields, plane_times, reference)

FIELDS = ("t", "voxel", "attribute", "face")
TREES = ("octree", "k3tree", "k3tree-k4")


def skip_tiles(grid, top, m, tmin, tile=16):
    """Tiles of ``tile`` consecutive rays starting at ``tmin`` (one per tile), stopping at
    inf, with the skip map of at most ``top``^3 top blocks."""
    bounds = np.append(np.arange(0, m, tile), m).astype(np.int64)
    far = np.full(len(bounds) - 1, np.inf)
    return (np.arange(m, dtype=np.int64), bounds, np.ascontiguousarray(tmin, dtype=np.float64), far) + skip_map(grid, top)


def late_starts(plain, m, tile=16):
    """Per tile a start no ray of it can hit before: just under its nearest hit (0 when a ray
    of the tile starts inside a voxel or hits at 0)."""
    t = np.where(np.isfinite(plain.t), plain.t, np.inf)
    starts = np.array([t[i:i + tile].min() for i in range(0, m, tile)])
    return np.where(np.isfinite(starts), np.maximum(starts * (1 - 1e-9) - 1e-9, 0.0), 0.0)


def assert_skip_changes_no_hit(grid, o, d, tmax=None, what=""):
    m = len(d)
    o = np.ascontiguousarray(np.broadcast_to(o, d.shape), dtype=np.float64)
    tm = None if tmax is None else np.asarray(tmax, dtype=np.float64)
    for name in TREES:
        s = engine.variant(name).build(grid)
        plain = cast_grid_rays(s, o, d, tmax=tm)
        for top in (128, 64, 8, 2, 1):  # top blocks of side 4 and more, sub-blocks of 1 and more
            for tmin in (np.zeros((m + 15) // 16), late_starts(plain, m)):
                skip = cast_grid_rays(s, o, d, tmax=tm, tiles=skip_tiles(grid, top, m, tmin))
                assert_same(hit_fields(skip, plain, FIELDS), o, d, f"{what} {name} top={top}")
    return plain


@pytest.mark.parametrize("n, fill", [(1, 0.5), (4, 0.1), (16, 0.004), (32, 0.02), (64, 0.001)])
def test_skip_on_awkward_rays(n, fill):
    rng = np.random.default_rng(300 + n)
    grid = grid_with_normals(np.argwhere(rng.random((n, n, n)) < fill), n, seed=n)
    o, d = awkward_rays(n, rng, 3000)
    assert_skip_changes_no_hit(grid, o, d, what=f"n={n}")
    assert_skip_changes_no_hit(grid, o, d, plane_times(o, d, n, rng), what=f"n={n} tmax on planes")


@pytest.mark.parametrize("size", [2, 8])
def test_skip_along_block_planes_edges_and_corners(size):
    n = 32
    rng = np.random.default_rng(size)
    # voxels at block corners and edges, a solid block, loose cells
    corners = rng.integers(0, n // size, (40, 3)) * size + rng.choice([0, size - 1], (40, 3))
    solid = np.argwhere(np.ones((size, size, size), bool)) + size * rng.integers(0, n // size, 3)
    cells = np.argwhere(rng.random((n, n, n)) < 0.002)
    grid = grid_with_normals(np.unique(np.vstack([corners, solid, cells]), axis=0), n, seed=size)
    o, d = block_plane_rays(n, size, rng, 4000)
    assert_skip_changes_no_hit(grid, o, d, what=f"block planes {size}")
    s = engine.build(grid, "octree")
    assert_hits_equal(s, cast_grid_rays(s, o, d), reference(grid, o, d), o, d, "plain walk")
    # a tmax exactly on a block plane crossing
    tmax = plane_times(o, d, n, rng)
    assert_skip_changes_no_hit(grid, o, d, tmax, what=f"block planes {size}, tmax")


def test_skip_through_a_4096_grid():
    """Blocks of side 32 (128^3 of them), voxels on block corners far apart; rays from outside
    and inside the grid, and from so far that crossing times round together."""
    n = 4096
    rng = np.random.default_rng(41)
    cells = np.unique(np.vstack([rng.integers(0, n // 32, (200, 3)) * 32 + rng.choice([0, 31], (200, 3)),
                                 [[0, 0, 0], [n - 1, n - 1, n - 1]]]), axis=0)
    grid = grid_with_normals(cells, n, seed=41)
    o = rng.uniform(-20, n + 20, (3000, 3))
    target = cells[rng.integers(0, len(cells), 3000)] + rng.choice([0.0, 0.5, 1.0], (3000, 3))
    d = target - o
    far = rng.random(3000) < 0.1
    o[far] = target[far] - d[far] * 1e12
    assert_skip_changes_no_hit(grid, o, d, what="4096")
    s = engine.build(grid, "octree")
    plain = cast_grid_rays(s, o, d)
    assert np.isfinite(plain.t).mean() > 0.5
    assert_hits_equal(s, plain, reference(grid, o, d), o, d, "4096 plain walk")


@pytest.mark.parametrize("n, shift, side", [(64, 2, 16), (256, 2, 64), (512, 3, 64), (1024, 3, 128),
                                            (2048, 4, 128), (4096, 5, 128)])
def test_default_map_keeps_sub_blocks_of_two_cells_at_512_and_1024(n, shift, side):
    """Top blocks of 4 cells up to 256^3, of 8 at 512^3 and 1024^3 (sub-blocks of 2), then
    at most 128 a side; the map's bits are where the voxels are."""
    cells = np.array([[0, 0, 0], [n - 1, n // 2, 3], [n // 3, n - 1, n - 1]])
    grid = grid_with_normals(cells, n)
    words, rank, sub, top_shift, top_side = skip_map(grid)
    assert (top_shift, top_side) == (shift, side) and rank.dtype == np.int32
    bits = np.unpackbits(words.view(np.uint8), bitorder="little")[:side ** 3].astype(bool)
    top = cells >> shift
    want = np.zeros(side ** 3, bool)
    want[(top[:, 0] * side + top[:, 1]) * side + top[:, 2]] = True
    np.testing.assert_array_equal(bits, want)
    assert len(sub) == want.sum() == rank[-1] + np.bitwise_count(words[-1].view(np.uint64))


def test_skip_saves_jumps_and_culls_misses():
    """The skip does what it is for: rays through empty blocks take fewer jumps, and a ray
    that meets no occupied block is not walked at all."""
    n = 64
    grid = grid_with_normals(np.argwhere(np.ones((4, 4, 4), bool)) + 40, n, seed=2)
    rng = np.random.default_rng(2)
    o = np.tile([[-5.0, 42.0, 42.0]], (512, 1))
    d = np.column_stack([np.ones(512), rng.uniform(-0.6, 0.6, (512, 2))])
    s = engine.build(grid, "octree")
    plain = cast_grid_rays(s, o, d)
    skip = cast_grid_rays(s, o, d, tiles=skip_tiles(grid, 16, 512, np.zeros(32)))
    hit = np.isfinite(plain.t)
    assert hit.any() and (~hit).any()
    assert (skip.jumps[~hit] == 0).all() and (plain.jumps[~hit] > 0).all()
    assert skip.jumps[hit].sum() < plain.jumps[hit].sum()
