"""The k^3-tree's top table: each entry against brute force, and walks that read it at every
depth it can take against the brute-force reference (and against the tree without it)."""
from __future__ import annotations

import numpy as np
import pytest

import engine
import engine.structures.k3tree as k3tree_module
from hitcheck import (assert_hits_equal, assert_same, awkward_rays, block_plane_rays, grid_with_normals,
                      hit_fields, plane_times, reference)


def _depths(n, k):
    """Every (depth, shift) the table can take in a tree of a grid of side n: nodes at least
    8 cells wide (16 for k = 4), two or more a side."""
    kbits = 1 if k == 2 else 2
    depth = k3tree_module.tree_depth(n, kbits)
    least = 3 if k == 2 else 4
    out = []
    for level in range(1, depth):
        shift = kbits * (depth - level)
        if shift >= least and (n >> shift) >= 2:
            out.append((level, shift))
    return out


def _build(grid, k, layout, monkeypatch):
    """The k^3-tree of the grid with its table at this (depth, shift), (0, 0) for none."""
    with monkeypatch.context() as m:
        m.setattr(k3tree_module, "_top_layout", lambda *args: layout)
        return engine.build(grid, "k3tree", k=k)


def _morton(cells, kbits, digits):
    """Codes whose base-k digits, most significant first, are (x * k + y) * k + z: the order
    in which the tree lists a level's nodes."""
    mask = (1 << kbits) - 1
    code = np.zeros(len(cells), np.int64)
    for j in range(digits - 1, -1, -1):
        x, y, z = ((cells >> (kbits * j)) & mask).T
        code = (code << (3 * kbits)) | (((x << (2 * kbits)) | (y << kbits) | z))
    return code


def _expected_entries(coords, n, k, level, shift):
    """The table by brute force, from the cells alone: for an occupied block of side 2^shift the
    position of its node's group in T (breadth first, each level in Morton order, k^3 bits a
    group: k^3 times the nodes of the shallower levels plus its rank in its own); for an empty
    one -(log2 s + 1), s the side of the largest empty aligned block around it that the
    descent meets as a child (for k = 4 twice that child's side when its 2x2x2 quarter of the
    parent is empty too)."""
    kbits = 1 if k == 2 else 2
    depth = k3tree_module.tree_depth(n, kbits)
    side = n >> shift
    group = 1 << (3 * kbits)
    coords = np.asarray(coords, np.int64).reshape(-1, 3)
    before = sum(len(np.unique(coords >> (kbits * (depth - d)), axis=0)) for d in range(level))
    nodes = np.unique(_morton(coords >> shift, kbits, level)) if len(coords) else np.zeros(0, np.int64)

    def empty(lo, s):
        return not len(coords) or not np.any(np.all((coords >= lo) & (coords < lo + s), axis=1))

    out = np.empty(side ** 3, np.int64)
    for b, cell in enumerate(np.argwhere(np.ones((side,) * 3, bool))):
        lo = cell << shift
        if not empty(lo, 1 << shift):
            out[b] = group * (before + np.searchsorted(nodes, _morton(cell[None], kbits, level)[0]))
            continue
        s = 1 << shift
        while s * k < (1 << (kbits * depth)) and empty(lo - lo % (s * k), s * k):
            s *= k  # the parent is empty too: the descent stops above
        if k == 4 and empty(lo - lo % (2 * s), 2 * s):
            s *= 2
        out[b] = -(s.bit_length())
    return out


@pytest.mark.parametrize("k", [2, 4])
@pytest.mark.parametrize("n,fill", [(16, 0.0), (16, 0.02), (32, 0.002), (32, 0.05), (64, 0.001), (64, 0.3)])
def test_each_table_entry_against_brute_force(k, n, fill, monkeypatch):
    rng = np.random.default_rng(n * 7 + int(fill * 1000) + k)
    cells = np.argwhere(rng.random((n, n, n)) < fill)
    grid = grid_with_normals(cells, n, seed=n)
    layouts = _depths(n, k)
    assert layouts or (k == 4 and n == 16)
    for level, shift in layouts:
        s = _build(grid, k, (level, shift), monkeypatch)
        assert (s.top_level, s.top_shift, s.top_side) == (level, shift, n >> shift)
        np.testing.assert_array_equal(s.top_table.astype(np.int64), _expected_entries(cells, n, k, level, shift),
                                      err_msg=f"k={k} n={n} fill={fill} depth={level}")


def test_the_chosen_depth_is_the_deepest_within_its_share():
    """The documented rule, for grids of every size: the deepest admissible depth whose table
    (4 bytes a block) is at most TOP_TABLE_SHARE of the rest of the tree's bytes."""
    rng = np.random.default_rng(5)
    share = k3tree_module.TOP_TABLE_SHARE
    for n, fill in ((8, 0.1), (16, 0.05), (64, 0.002), (64, 0.2), (128, 0.0005), (128, 0.01)):
        grid = grid_with_normals(np.argwhere(rng.random((n, n, n)) < fill), n, seed=n)
        for k in (2, 4):
            s = engine.build(grid, "k3tree", k=k)
            st = s.stats()
            tree = st["memory_bytes"] - st["top_table_bytes"]
            fits = [(level, shift) for level, shift in _depths(n, k) if 4 * (n >> shift) ** 3 <= share * tree]
            want = max(fits) if fits else (0, 0)
            assert (st["top_table_depth"], s.top_shift if fits else 0) == want, (n, fill, k)
            assert st["top_table_bytes"] == (4 * (n >> want[1]) ** 3 if fits else 0)


@pytest.mark.parametrize("k", [2, 4])
@pytest.mark.parametrize("n", [16, 64, 256])
def test_walks_through_the_table_at_every_depth(k, n, monkeypatch):
    """Rays on the planes, edges and corners of the table's blocks and of the cells, grazing,
    from far away and from inside, with tmax on crossings: the brute-force answers, and the
    jumps of the tree without the table (the table replaces descents, not jumps)."""
    rng = np.random.default_rng(n + k)
    # scattered cells, a solid block, single cells at the corners of blocks of side 8
    cells = [np.argwhere(rng.random((n, n, n)) < min(0.02, 200.0 / n ** 3 * 8)),
             np.argwhere(np.ones((5, 5, 5), bool)) + rng.integers(0, n - 5, 3),
             rng.integers(0, n // 8, (30, 3)) * 8 + rng.choice([0, 7], (30, 3))]
    grid = grid_with_normals(np.unique(np.vstack(cells), axis=0), n, seed=n)
    plain = _build(grid, k, (0, 0), monkeypatch)
    for level, shift in _depths(n, k):
        s = _build(grid, k, (level, shift), monkeypatch)
        o1, d1 = awkward_rays(n, rng, 2500)
        o2, d2 = block_plane_rays(n, 1 << shift, rng, 2500)
        o, d = np.vstack([o1, o2]), np.vstack([d1, d2])
        what = f"k={k} n={n} table depth {level}"
        for exclusive in (False, True):
            for tmax in (None, plane_times(o, d, n, rng)):
                hits = engine.cast_grid(s, o, d, exclusive=exclusive, tmax=tmax)
                kw = {"exclusive": exclusive, **({} if tmax is None else {"tmax": tmax})}
                assert_hits_equal(s, hits, reference(grid, o, d, **kw), o, d, what)
                old = engine.cast_grid(plain, o, d, exclusive=exclusive, tmax=tmax)
                assert_same(hit_fields(hits, old, ("t", "voxel", "face", "attribute", "jumps")), o, d, what)


@pytest.mark.parametrize("k", [2, 4])
def test_frames_through_the_table(k, monkeypatch):
    """Whole frames of a model, walked and with the coarse pass (rays resuming from the
    previous ray's stack above and below the table's depth): the same hits as without it."""
    mesh = engine.Mesh(np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 1]], [[1, 1, 0], [0, 1, 0], [1, 0, 1]],
                                 [[0, 0, 1], [1, 1, 1], [0.5, 0, 0]]], float))
    grid = engine.voxelize(mesh, 128)
    plain = _build(grid, k, (0, 0), monkeypatch)
    cams = [engine.Camera.framing(mesh.bounds, 96, 64),
            engine.Camera([0.5, 0.5, 0.5], [2.0, 1.5, 0.7], fov=100, width=96, height=64)]
    for level, shift in _depths(128, k):
        s = _build(grid, k, (level, shift), monkeypatch)
        for cam in cams:
            for coarse in (False, True):
                new, old = engine.cast_camera(s, cam, coarse=coarse), engine.cast_camera(plain, cam, coarse=coarse)
                o, d = cam.rays()
                assert_same(hit_fields(new, old, ("t", "voxel", "face", "attribute", "jumps")), o, d,
                            f"k={k} depth {level} coarse={coarse}")
