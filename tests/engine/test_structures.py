"""Structures: membership, rank, stats, and the memory accounting."""
import numpy as np
import pytest

import engine
from engine.bitvector import BitVector, rank_all

KINDS = [("array", {}), ("octree", {}), ("k3tree", {"k": 2}), ("k3tree", {"k": 4})]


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


@pytest.mark.parametrize("n", [1, 2, 4, 8, 16, 32])
@pytest.mark.parametrize("kind,opts", KINDS)
def test_contains_matches_coordinate_set(n, kind, opts):
    rng = np.random.default_rng(n)
    occ = rng.random((n, n, n)) < 0.1
    grid = engine.VoxelGrid.from_coords(np.argwhere(occ), n)
    s = engine.build(grid, kind, **opts)
    every = np.argwhere(np.ones((n, n, n), bool))
    np.testing.assert_array_equal(s.contains(every), occ.reshape(-1))
    assert not s.contains([[-1, 0, 0], [n, 0, 0], [0, 0, 10 * n]]).any()


def test_octree_and_k3tree_describe_the_same_tree():
    rng = np.random.default_rng(1)
    for n in [2, 8, 64]:
        grid = engine.VoxelGrid.from_coords(rng.integers(0, n, (500, 3)), n)
        o = engine.build(grid, "octree").stats()
        k = engine.build(grid, "k3tree").stats()
        assert o["internal_nodes"] == k["internal_nodes"]
        assert o["levels"] == k["levels"]


def test_stats_keys_and_exact_memory():
    mesh = engine.load_mesh(__import__("pathlib").Path(__file__).parents[2] / "models" / "teapot.stl")
    grid = engine.voxelize(mesh, 64)
    keys = {"structure", "resolution", "voxels", "memory_bytes", "attribute_bytes", "internal_nodes",
            "levels", "dimensionality", "dimensionality_mean", "bits_per_voxel", "build_seconds"}
    for kind, opts in KINDS:
        s = engine.build(grid, kind, **opts)
        st = s.stats()
        assert keys <= set(st), keys - set(st)
        assert st["voxels"] == len(grid) and st["resolution"] == 64
        assert st["bits_per_voxel"] == pytest.approx(8 * st["memory_bytes"] / len(grid))
        assert 1.5 < st["dimensionality_mean"] < 3.0
        if kind == "array":
            assert st["memory_bytes"] == 64 ** 3 // 8
        if kind == "octree":
            assert st["memory_bytes"] == s.children.nbytes == 32 * st["internal_nodes"]
        if kind == "k3tree":
            assert st["memory_bytes"] == s.T.words.nbytes + s.T.super.nbytes + s.T.block.nbytes + s.L.words.nbytes
            group = opts["k"] ** 3
            assert s.T.length + s.L.length == group * st["internal_nodes"]
        assert s.nbytes == st["memory_bytes"] + st["attribute_bytes"]
        assert engine.estimate_bytes(grid, kind, **opts) >= 0.8 * s.nbytes


def test_k3tree_much_smaller_than_octree():
    mesh = engine.load_mesh(__import__("pathlib").Path(__file__).parents[2] / "models" / "bunny.stl")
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
