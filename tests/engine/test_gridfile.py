"""The grid file, ``voxcast-grid-v2`` (engine/gridfile.py) and v1 beside it.

A saved grid must load back array for array, bit for bit (cells, normals, pairs, contours,
transform) on grids made to break an encoding: no cells, one, cells on the cube's upper faces,
cells at 4096^3 (keys past 32 bits), pairs naming triangles past 16 bits, a cell of hundreds of
triangles, normals that are not the pairs' own, -0.0; a frame from the loaded grid is the same
PNG. A v1 file (written here from its documented keys, not by the code under test) still
loads. A damaged v2 file is a GridError, whatever was damaged, never another exception.
"""
from __future__ import annotations

import io
import zlib

import numpy as np
import pytest

import engine
from engine import gridfile
from engine.errors import GridError
from engine.grid import TrianglePairs

FILES = ("starts", "tri_ids", "tri_unit", "tri_area")


def _round_trip(grid: engine.VoxelGrid, version: int = 2) -> engine.VoxelGrid:
    buf = io.BytesIO()
    grid.save(buf, version=version)
    return engine.VoxelGrid.load(io.BytesIO(buf.getvalue()))


def _identical(a: engine.VoxelGrid, b: engine.VoxelGrid) -> None:
    """Every array of the two grids the same dtype, shape and bytes; the same transform."""
    assert (a.resolution, a.voxel_size, a.voxelize_seconds) == (b.resolution, b.voxel_size, b.voxelize_seconds)
    assert a.origin.dtype == b.origin.dtype and a.origin.tobytes() == b.origin.tobytes()
    for x, y in ((a.coords, b.coords), (a.normals, b.normals)):
        assert (x.dtype, x.shape) == (y.dtype, y.shape) and x.tobytes() == y.tobytes()
        assert y.flags.c_contiguous and y.flags.writeable  # as a voxelization's: kernels see one type
    assert (a.contours is None) == (b.contours is None)
    if a.contours is not None:
        assert (a.contours.dtype, a.contours.shape) == (b.contours.dtype, b.contours.shape)
        assert a.contours.tobytes() == b.contours.tobytes()
    assert (a.pairs is None) == (b.pairs is None)
    if a.pairs is not None:
        for name in FILES:
            x, y = getattr(a.pairs, name), getattr(b.pairs, name)
            assert (x.dtype, x.shape) == (y.dtype, y.shape) and x.tobytes() == y.tobytes(), name
    assert a.nbytes == b.nbytes  # what a cache counts for it


def _pairs_of(cells: int, per_cell: list[list[int]], tris: int, rng) -> TrianglePairs:
    starts = np.zeros(cells + 1, np.int64)
    np.cumsum([len(c) for c in per_cell], out=starts[1:])
    unit = rng.standard_normal((tris, 3))
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    return TrianglePairs(starts, np.concatenate(per_cell).astype(np.int32) if cells else np.zeros(0, np.int32),
                         unit, rng.random(tris) * 2.0 ** rng.integers(-40, 40, tris))


def _hostile_grids():
    rng = np.random.default_rng(29)
    out = {}
    out["empty"] = engine.VoxelGrid.from_coords([], 16)
    empty = engine.VoxelGrid.from_coords([], 16)
    empty.pairs = TrianglePairs(np.zeros(1, np.int64), np.zeros(0, np.int32), np.zeros((0, 3)), np.zeros(0))
    out["empty, pairs"] = empty
    out["one voxel at 1^3"] = engine.VoxelGrid([[0, 0, 0]], 1, (-3.5, 1e-300, 7e300), 0.1, [[0.0, -0.0, -1.0]])
    n = 8
    upper = [[i, j, k] for i in (0, n - 1) for j in range(n) for k in (n - 1, 3)]  # on the faces x, z = N - 1
    normals = rng.standard_normal((len(upper), 3)).astype(np.float32)
    normals[::5] = -0.0  # a sign bit the bytes must keep
    out["upper faces"] = engine.VoxelGrid(upper, n, (1.0, 2.0, 3.0), 0.25, normals,
                                          contours=np.sort(rng.integers(0, 256, (len(upper), 2), dtype=np.uint8), 1))
    big = [[0, 0, 0], [0, 0, 4095], [0, 4095, 0], [1, 2, 3], [4095, 0, 0], [4095, 4095, 4094], [4095, 4095, 4095]]
    out["4096^3 corners"] = engine.VoxelGrid(big, 4096, normals=rng.standard_normal((len(big), 3)))
    g = engine.VoxelGrid(big, 4096)  # pairs past 16 bits of triangle ids, and a cell of 300 triangles
    ids = [[0, 70_000], [5], list(range(1, 301)), [69_999], [3, 4], [0], [70_000]]
    g.pairs = _pairs_of(len(big), ids, 70_001, rng)
    out["wide pairs, normals not theirs"] = g  # zero normals: not the pairs' own, so stored
    return out


HOSTILE = _hostile_grids()


@pytest.mark.parametrize("name", sorted(HOSTILE))
@pytest.mark.parametrize("version", [1, 2])
def test_hostile_grids_round_trip_bit_for_bit(name, version):
    _identical(HOSTILE[name], _round_trip(HOSTILE[name], version))


def test_a_voxelization_round_trips_with_and_without_pairs_and_contours(models_dir):
    mesh = engine.load_mesh(models_dir / "teapot.stl")
    for pairs in (False, True):
        for contours in (False, True):
            grid = engine.voxelize(mesh, 32, keep_pairs=pairs, contours=contours)
            _identical(grid, _round_trip(grid))
            level = engine.voxelize(mesh, 64, keep_pairs=True).coarsen(32, keep_pairs=pairs)
            _identical(level, _round_trip(level))


def test_the_pairs_own_normals_are_not_stored_and_others_are(models_dir):
    """A grid with its pairs (every grid the service stores) saves no normals: they are
    computed again, bit for bit; a grid whose normals are not the pairs' keeps them."""
    grid = engine.voxelize(engine.load_mesh(models_dir / "teapot.stl"), 32, keep_pairs=True)
    buf = io.BytesIO()
    grid.save(buf)
    with np.load(io.BytesIO(buf.getvalue())) as z:
        assert str(z["format"]) == gridfile.FORMAT and "normals" not in z.files
    other = engine.VoxelGrid(grid.coords, 32, grid.origin, grid.voxel_size, grid.normals.copy(), _sorted=True)
    other.pairs = grid.pairs
    other.normals[7] = np.nextafter(other.normals[7], np.float32(2))  # one bit off in one voxel
    back = _round_trip(other)
    _identical(other, back)
    assert back.normals.tobytes() != grid.normals.tobytes()


def test_a_frame_from_a_loaded_grid_is_the_same_png(models_dir):
    mesh = engine.load_mesh(models_dir / "bunny.stl")
    grid = engine.voxelize(mesh, 64, keep_pairs=True, contours=True)
    camera = engine.Camera.framing(mesh.bounds, width=96, height=72)
    scene = engine.Scene(lights=(engine.Light(direction=(-1, -2, -1)),))
    pngs = [engine.render(engine.build(g, "k3tree"), camera, "shaded", scene).to_png()
            for g in (grid, _round_trip(grid), _round_trip(grid).coarsen(32), grid.coarsen(32))]
    assert pngs[0] == pngs[1] and pngs[2] == pngs[3]


def test_a_v1_file_still_loads(models_dir):
    """Written from v1's keys here, as an engine before v2 wrote them (not by ``save``)."""
    from engine.contour import NPZ_KEY

    grid = engine.voxelize(engine.load_mesh(models_dir / "teapot.stl"), 16, keep_pairs=True, contours=True)
    p = grid.pairs
    buf = io.BytesIO()
    np.savez(buf, coords=grid.coords, normals=grid.normals, resolution=16, origin=grid.origin,
             voxel_size=grid.voxel_size, voxelize_seconds=grid.voxelize_seconds, pair_starts=p.starts,
             pair_tris=p.tri_ids, tri_unit=p.tri_unit, tri_area=p.tri_area, **{NPZ_KEY: grid.contours})
    _identical(grid, engine.VoxelGrid.load(io.BytesIO(buf.getvalue())))
    with pytest.raises(GridError, match="version 1 or 2"):
        grid.save(io.BytesIO(), version=3)


def test_v2_is_a_fifth_of_v1_or_less_for_a_grid_with_pairs(models_dir):
    """The point of v2 (bytes, not time: deterministic): the teapot at 64^3 with its pairs
    (7.6x smaller; 39x at 512^3, where the triangles' 32 bytes each weigh less)."""
    grid = engine.voxelize(engine.load_mesh(models_dir / "teapot.stl"), 64, keep_pairs=True)
    v1, v2 = io.BytesIO(), io.BytesIO()
    grid.save(v1, version=1)
    grid.save(v2)
    assert len(v2.getvalue()) * 5 <= len(v1.getvalue()), (len(v1.getvalue()), len(v2.getvalue()))


# -- damaged v2 files ------------------------------------------------------------

def _v2_arrays(grid) -> dict:
    buf = io.BytesIO()
    grid.save(buf)
    with np.load(io.BytesIO(buf.getvalue())) as z:
        return {k: z[k] for k in z.files}


def _blob(values, shuffle=True):
    return gridfile._blob(np.asarray(values), shuffle)


def _escaped(values, name):
    return gridfile._escaped(np.asarray(values).astype(np.uint64), name)


def _raw_blob(head: int, payload: bytes) -> np.ndarray:
    return np.frombuffer(bytes([head]) + payload, np.uint8)


@pytest.fixture(scope="module")
def stored(models_dir):
    grid = engine.voxelize(engine.load_mesh(models_dir / "teapot.stl"), 32, keep_pairs=True, contours=True)
    arrays = _v2_arrays(grid)
    return grid, arrays, _damages(grid, arrays)


def _damages(grid, z) -> dict[str, dict]:
    """Each damage: the arrays it replaces (None: removes) in the grid's v2 file ``z``."""
    m, p, cube = len(grid), grid.pairs, grid.resolution ** 3
    steps = np.diff(grid.keys(), prepend=0).astype(np.uint16)
    low = int(np.flatnonzero(steps < 255)[0])  # escaped below: a step under 255 in the big ones
    escaped = (steps >= 255) | (np.arange(m) == low)
    assert escaped.sum() > 1
    cells = z["cells"]
    zero_step = steps.copy()
    zero_step[5] = 0
    counts = np.diff(p.starts).astype(np.uint64)
    no_count = counts.copy()
    no_count[3] = 0
    wraps = counts.copy()  # four counts of 2^62 more wrap the sums round to the right total
    wraps[:4] += np.uint64(2**62)
    unit = p.tri_unit.copy()
    unit[2, 1] = np.nan
    swapped = p.tri_ids.copy()
    a = p.starts[int(np.flatnonzero(counts > 1)[0])]
    swapped[a], swapped[a + 1] = swapped[a + 1], swapped[a]
    bomb = zlib.compress(bytes(2**24))  # 16 MiB of zeros, for a blob that may hold 2 * m bytes
    return {
        "format": dict(format=np.array("voxcast-grid-v3")),
        "format not a string": dict(format=np.array(2)),
        "one voxel more": dict(voxels=np.int64(m + 1)),
        "one voxel less": dict(voxels=np.int64(m - 1)),
        "voxels negative": dict(voxels=np.int64(-1)),
        "voxels past N^3": dict(voxels=np.int64(cube + 1)),
        "cells cut short": dict(cells=cells[:-3]),
        "cells and more": dict(cells=np.concatenate([cells, cells[1:]])),
        "cells not zlib": dict(cells=_raw_blob(cells[0], b"not zlib at all")),
        "cells width 3": dict(cells=_raw_blob(3, zlib.compress(bytes(3 * m)))),
        "cells duplicated": _escaped(zero_step, "cells"),
        "cells past the grid": _escaped(np.append(steps[:-1], np.uint16(cube)), "cells"),
        "cells sum past the grid": _escaped(np.append(steps[:-1], np.uint16(cube - 1)), "cells"),
        "cells huge steps": _escaped(np.full(m, 2**63 + 1, np.uint64), "cells"),
        "cells escapes missing": dict(cells_big=None),
        "cells escapes one short": dict(cells_big=_blob(np.zeros(int((steps >= 255).sum()) - 1, np.uint16))),
        "cells escape under 255": dict(cells=_blob(np.where(escaped, 255, steps).astype(np.uint8), False),
                                       cells_big=_blob(steps[escaped])),
        "cells 2-d": dict(cells=cells.reshape(1, -1)),
        "cells int8": dict(cells=cells.view(np.int8)),
        "cells missing": dict(cells=None),
        "normals and pairs missing": dict(pairs=None, pair_counts=None, pair_tris=None),
        "normals NaN": dict(normals=_blob(np.where(np.arange(3 * m) == 4, np.nan, 0.0).astype(np.float32))),
        "normals float64": dict(normals=_blob(np.zeros(3 * m))),
        "pair count 0": _escaped(no_count, "pair_counts"),
        "pair counts wrap": _escaped(wraps, "pair_counts"),
        "pairs one more": dict(pairs=np.int64(len(p.tri_ids) + 1)),
        "pair tris outside": dict(pair_tris=_blob(np.append(p.tri_ids[:-1], len(p.tri_area)).astype(np.uint16),
                                                  shuffle=False)),
        "pair tris not ascending": dict(pair_tris=_blob(swapped.astype(np.uint16), shuffle=False)),
        "pair tris 64-bit": dict(pair_tris=_blob(p.tri_ids.astype(np.uint64), shuffle=False)),
        "pair tris missing": dict(pair_tris=None),
        "tri unit NaN": dict(tri_unit=_blob(unit)),
        "tri unit float32": dict(tri_unit=_blob(p.tri_unit.astype(np.float32))),
        "tri area short": dict(tri_area=_blob(p.tri_area[:-1])),
        "triangles one fewer": dict(triangles=np.int64(len(p.tri_area) - 1)),
        "contours lo > hi": dict(contours=_blob(grid.contours[:, ::-1].copy(), shuffle=False)),
        "contours a zip bomb": dict(contours=_raw_blob(1, bomb)),
        "contours uint16": dict(contours=_blob(grid.contours.astype(np.uint16))),
        "resolution 3": dict(resolution=np.int64(3)),
        "origin NaN": dict(origin=np.array([0.0, np.nan, 0.0])),
        "origin 2-d": dict(origin=np.zeros(2)),
        "voxel size 0": dict(voxel_size=np.float64(0.0)),
    }


DAMAGES = ["format", "format not a string", "one voxel more", "one voxel less", "voxels negative",
           "voxels past N^3", "cells cut short", "cells and more", "cells not zlib", "cells width 3",
           "cells duplicated", "cells past the grid", "cells sum past the grid", "cells huge steps",
           "cells escapes missing", "cells escapes one short", "cells escape under 255", "cells 2-d",
           "cells int8", "cells missing", "normals and pairs missing", "normals NaN", "normals float64",
           "pair count 0", "pair counts wrap", "pairs one more", "pair tris outside", "pair tris not ascending",
           "pair tris 64-bit", "pair tris missing", "tri unit NaN", "tri unit float32", "tri area short",
           "triangles one fewer", "contours lo > hi", "contours a zip bomb", "contours uint16", "resolution 3",
           "origin NaN", "origin 2-d", "voxel size 0"]


def _saved(arrays: dict) -> io.BytesIO:
    buf = io.BytesIO()
    np.savez(buf, **{k: v for k, v in arrays.items() if v is not None})
    return io.BytesIO(buf.getvalue())


def test_the_damages_are_all_run_and_the_undamaged_arrays_load(stored):
    """The damages' baseline: the same arrays, saved again by np.savez, load as the grid."""
    grid, arrays, damages = stored
    assert sorted(damages) == sorted(DAMAGES)
    _identical(grid, engine.VoxelGrid.load(_saved(arrays)))


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_damaged_v2_file_is_a_grid_error(stored, damage):
    _, arrays, damages = stored
    with pytest.raises(GridError):
        engine.VoxelGrid.load(_saved({**arrays, **damages[damage]}))


@pytest.mark.parametrize("cut", [0, 1, 100, 0.5, -1])
def test_a_cut_short_or_garbled_v2_file_is_a_grid_error(stored, cut):
    grid = stored[0]
    buf = io.BytesIO()
    grid.save(buf)
    data = buf.getvalue()
    data = data[: int(len(data) * cut) if isinstance(cut, float) else cut] if cut >= 0 else (
        data[:200] + bytes(b ^ 0x5A for b in data[200:300]) + data[300:])
    with pytest.raises(GridError):
        engine.VoxelGrid.load(io.BytesIO(data))


def test_loading_a_stored_level_compiles_no_kernel_the_warm_up_does_not(models_dir):
    """The loader computes the normals with the argument types ``coarsen`` passes (which
    ``engine.warm_up`` runs), so a service's first read of a stored grid compiles nothing."""
    from test_warmup import _signatures

    mesh = engine.load_mesh(models_dir / "teapot.stl")
    fine = engine.voxelize(mesh, 16, keep_pairs=True, contours=True)
    fine.coarsen(8, keep_pairs=True).coarsen(4)  # what the warm-up runs
    before = _signatures()
    _round_trip(fine)
    _round_trip(fine.coarsen(8, keep_pairs=True))
    assert {k: v for k, v in _signatures().items() if v != before.get(k)} == {}


def test_a_blob_that_inflates_past_its_count_is_refused_before_it_is_inflated(stored):
    """The 16 MiB the bomb would inflate to are never allocated: an inflate bounded by what the
    counts allow (Python's allocations, where zlib's output lives, traced)."""
    import tracemalloc

    _, arrays, damages = stored
    data = _saved({**arrays, **damages["contours a zip bomb"]})
    tracemalloc.start()
    try:
        with pytest.raises(GridError, match="does not hold"):
            engine.VoxelGrid.load(data)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 4 * 2**20, peak


def test_pair_counts_whose_sum_wraps_are_refused_by_their_bound(stored):
    """Counts 2^62 too large, four of them: their int64 sums wrap round to the right total and
    every difference is positive, so only the bound on the counts themselves names the fault
    (the pairs' own check would stumble on an index, by luck)."""
    _, arrays, damages = stored
    with pytest.raises(GridError, match="do not match its cells"):
        engine.VoxelGrid.load(_saved({**arrays, **damages["pair counts wrap"]}))
