"""Levels from one build: ``VoxelGrid.coarsen`` and ``Structure.level`` against fresh builds.

The reference is the engine's own voxelization at the coarse resolution, which the
voxelization tests check against an independent SAT over every cell
(tests/engine/test_voxelize.py): a coarsened grid must be it byte for byte (cells,
normals, origin, voxel size), for every r from N / 2 down to 1, on the built-in models and
on meshes made to break a shortcut (triangles on the cell planes of every level, on the
cube's upper faces, slivers, zero-area ones). Frames through a structure's level must be
those of a fresh build at r: t, voxel, face, the hit's normal and the jumps of every ray.
"""
from __future__ import annotations

import io

import numpy as np
import pytest

import engine
from engine.errors import GridError

N = 64


def _same_grid(a: engine.VoxelGrid, b: engine.VoxelGrid) -> None:
    assert a.resolution == b.resolution
    assert np.array_equal(a.coords, b.coords), (len(a), len(b))
    assert a.normals.tobytes() == b.normals.tobytes(), np.abs(a.normals - b.normals).max()
    assert a.origin.tobytes() == b.origin.tobytes() and a.voxel_size == b.voxel_size


def _levels(n: int) -> list[int]:
    return [n >> s for s in range(1, n.bit_length())]  # n / 2, ..., 1


def _coarsen_all(mesh: engine.Mesh, n: int) -> None:
    fine = engine.voxelize(mesh, n, keep_pairs=True)
    assert fine.coarsen(n) is fine
    for r in _levels(n):
        _same_grid(fine.coarsen(r), engine.voxelize(mesh, r))


@pytest.fixture(scope="module")
def models(models_dir):
    return {name: engine.load_mesh(models_dir / f"{name}.stl") for name in ("bunny", "teapot", "menger")}


@pytest.mark.parametrize("name", ["bunny", "teapot", "menger"])
def test_coarsen_is_the_voxelization_at_every_level(models, name):
    _coarsen_all(models[name], N)


def _unit_cube_mesh(tris) -> engine.Mesh:
    """Triangles in [0, 1]^3, with two point triangles pinning the bounds to the unit cube (so
    a vertex at k / 2^j lies on a cell plane of every level r >= 2^j)."""
    pins = np.array([[[0.0] * 3] * 3, [[1.0] * 3] * 3])
    return engine.Mesh(np.concatenate([np.asarray(tris, float).reshape(-1, 3, 3), pins]))


def _hostile_triangles(rng: np.random.Generator) -> np.ndarray:
    tris = []
    # vertices on lattices of 4, 16 and 64 cells: on the cell planes of many levels at once
    for side in (4, 16, 64):
        tris.append(rng.integers(0, side + 1, size=(12, 3, 3)) / side)
    # axis-aligned squares on cell planes, two of them on the cube's upper faces x = 1, z = 1
    for axis, at in ((0, 1.0), (2, 1.0), (1, 0.5), (0, 0.25)):
        lo, hi = rng.integers(0, 8, size=2) / 8, rng.integers(9, 17, size=2) / 16
        quad = np.zeros((2, 3, 3))
        u, v = [a for a in range(3) if a != axis]
        for t, corners in enumerate((((lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1])),
                                     ((lo[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])))):
            for c, (cu, cv) in enumerate(corners):
                quad[t, c, axis], quad[t, c, u], quad[t, c, v] = at, cu, cv
        tris.append(quad)
    # slivers: a long edge with its third vertex 1e-9 off it, along an axis and across the cube
    a, b = rng.random((2, 6, 3))
    off = rng.standard_normal((6, 3)) * 1e-9
    tris.append(np.stack([a, b, (a + b) / 2 + off], axis=1))
    tris.append(np.array([[[0, 0.5, 0.5], [1, 0.5, 0.5], [0.5, 0.5, 0.5 + 1e-12]]]))
    # zero-area: points and segments, one on a lattice of 32 and one along the top edge
    p = rng.random((4, 3))
    tris.append(np.stack([p, p, p], axis=1))
    tris.append(np.array([[[0.5, 0.25, 0.75], [0.5, 0.25, 0.75], [0.75, 0.25, 0.75]],
                          [[1, 1, 0], [1, 1, 1], [1, 1, 0.5]]]))
    return np.clip(np.concatenate([t.reshape(-1, 3, 3) for t in tris]), 0.0, 1.0)


def test_coarse_normals_align_to_the_first_of_equal_triangles():
    """Pairs of triangles of exactly equal area facing opposite ways, in no fine cell together
    but in coarse ones, alone in them: a coarse normal is +z only if the first of the pair (by
    index) is the reference the others' signs are aligned to, as a voxelization takes it. One
    pair is large (its coarse cells gather many pairs), one inside a cell at 32^3 (a few)."""
    tris = np.array([[[0.1, 0.1, 0.5], [0.4, 0.1, 0.5], [0.1, 0.4, 0.5]],
                     [[0.1, 0.1, 0.25], [0.1, 0.4, 0.25], [0.4, 0.1, 0.25]],
                     [[0.6, 0.6, 0.504], [0.605, 0.6, 0.504], [0.6, 0.605, 0.504]],
                     [[0.6, 0.6, 0.52], [0.6, 0.605, 0.52], [0.605, 0.6, 0.52]]])
    mesh = _unit_cube_mesh(tris)
    assert engine.voxelize(mesh, 32).normals[:, 2].max() == 1.0  # +z where a pair meets
    _coarsen_all(mesh, N)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_coarsen_is_the_voxelization_on_hostile_meshes(seed):
    _coarsen_all(_unit_cube_mesh(_hostile_triangles(np.random.default_rng(seed))), N)


def test_coarsen_refuses_what_is_not_a_coarser_power_of_two(models):
    fine = engine.voxelize(models["teapot"], 16, keep_pairs=True)
    for bad in (3, 0, -8, 4096 * 2, 2.5, "8", None):
        with pytest.raises(GridError, match="power of two"):
            fine.coarsen(bad)
    with pytest.raises(GridError, match="at most the grid's 16"):
        fine.coarsen(32)
    with pytest.raises(GridError, match="keep_pairs"):
        engine.voxelize(models["teapot"], 16).coarsen(8)
    s = engine.build(fine, "octree")
    with pytest.raises(GridError):
        s.level(32)
    assert s.level(16) is s
    assert isinstance(GridError("x"), ValueError)


def test_coarsened_grid_keeps_pairs_on_request_and_shares_no_array_with_its_parent(models):
    mesh = models["bunny"]
    fine = engine.voxelize(mesh, 32, keep_pairs=True)
    mid = fine.coarsen(8, keep_pairs=True)
    lone = fine.coarsen(8)
    assert lone.pairs is None and mid.pairs is not None
    assert lone.nbytes == lone.coords.nbytes + lone.normals.nbytes
    assert mid.nbytes == lone.nbytes + mid.pairs.nbytes
    parents = (fine.coords, fine.normals, *vars(fine.pairs).values())
    for a in (lone.coords, lone.normals, mid.coords, mid.normals, *vars(mid.pairs).values()):
        assert not any(np.shares_memory(a, b) for b in parents)
    _same_grid(mid.coarsen(2), engine.voxelize(mesh, 2))


def test_saved_pairs_load_back_and_damaged_ones_are_refused(models):
    fine = engine.voxelize(models["menger"], 16, keep_pairs=True)
    buf = io.BytesIO()
    fine.save(buf)
    back = engine.VoxelGrid.load(io.BytesIO(buf.getvalue()))
    _same_grid(back.coarsen(4), fine.coarsen(4))
    p = fine.pairs
    cell = int(np.flatnonzero(np.diff(p.starts) > 1)[0])  # a cell with two triangles or more
    swapped = p.tri_ids.copy()
    a = p.starts[cell]
    swapped[a], swapped[a + 1] = swapped[a + 1], swapped[a]
    outside = p.tri_ids.copy()
    outside[-1] = len(p.tri_area)
    short = p.starts.copy()
    short[-1] -= 1
    for damage in (dict(pair_tris=swapped), dict(pair_tris=outside), dict(pair_starts=short),
                   dict(tri_area=p.tri_area[:-1]), dict(tri_unit=np.full_like(p.tri_unit, np.nan))):
        arrays = dict(coords=fine.coords, normals=fine.normals, resolution=16, origin=fine.origin,
                      voxel_size=fine.voxel_size, voxelize_seconds=0.0, pair_starts=p.starts,
                      pair_tris=p.tri_ids, tri_unit=p.tri_unit, tri_area=p.tri_area)
        arrays.update(damage)
        bad = io.BytesIO()
        np.savez(bad, **arrays)
        with pytest.raises(GridError):
            engine.VoxelGrid.load(io.BytesIO(bad.getvalue()))


def _hits(s, cam):
    h = engine.cast_camera(s, cam, coarse=False)  # coarse=False: the thesis's jumps, per ray
    normal = np.where(h.attribute[:, None] >= 0, s.normals[np.maximum(h.attribute, 0)], 0)
    return h.t, h.voxel, h.face, normal, h.jumps


@pytest.fixture(scope="module")
def menger_fine(models):
    return models["menger"], engine.voxelize(models["menger"], 32, keep_pairs=True)


def test_frames_through_a_level_are_those_of_a_fresh_build(menger_fine, variant):
    mesh, fine = menger_fine
    top = variant.build(fine)
    cams = [engine.Camera.framing(mesh.bounds, width=48, height=36),
            engine.Camera.framing(mesh.bounds, width=48, height=36, view="top", projection="orthographic")]
    for r in (16, 4, 1):
        level = top.level(r)
        fresh = variant.build(engine.voxelize(mesh, r))
        assert level.resolution == r and level.voxels == fresh.voxels
        assert level.stats()["memory_bytes"] == fresh.stats()["memory_bytes"]
        assert level.build_options() == fresh.build_options()
        for cam in cams:
            for got, want in zip(_hits(level, cam), _hits(fresh, cam)):
                assert got.tobytes() == want.tobytes()
        assert engine.render(level, cams[0]).to_png() == engine.render(fresh, cams[0]).to_png()
