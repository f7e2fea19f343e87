"""The dense array's specialised walk against the shared unit step it replaces, and against
the brute-force reference, on rays made to hit its special cases.

The array walks with its own direct step (folded bound checks, float planes, per-axis bit
fields; engine/structures/array.py). Its results must be those of the walk over
``engine.dda.exit_cell`` with the exact checks each step, the previous code kept here as
the reference: the same t, voxel, attribute and face, and the same jump count, bit for bit.
"""
import numpy as np
import pytest

import engine
from engine._numba import helper, kernel, run_lanes
from engine.dda import exit_cell, inside, start_ray
from engine.structures.array import _brick_bit, _find, _stop_index
from engine.structures.base import NO_TILES, cast_chunks
from hitcheck import (assert_hits_equal, assert_same, awkward_rays, grid_with_normals, hit_fields,
                      plane_times, reference)


@helper
def _unit_step_trace(data, n, ox, oy, oz, dx, dy, dz, exclusive, tmin, tmax, stack):
    """The array's walk before its direct step: exit_cell, then t >= tmax and inside, a cell."""
    words, keys, count, bshift = data
    (ok, t, ix, iy, iz, face, dx, dy, dz, vx, vy, vz, tscale,
     tbx, tby, tbz) = start_ray(ox, oy, oz, dx, dy, dz, n, exclusive, tmin)
    tmax = tmax / tscale
    jumps = 0
    if not ok or t >= tmax:
        return np.inf, -1, -1, -1, -1, jumps, -1
    while True:
        jumps += 1
        b = _brick_bit(ix, iy, iz, bshift)
        if (words[b >> 6] >> (b & 63)) & 1:
            return t * tscale, ix, iy, iz, _find(keys, count, (np.int64(ix) * n + iy) * n + iz), jumps, face
        t, ix, iy, iz, tbx, tby, tbz, face = exit_cell(ox, oy, oz, dx, dy, dz, vx, vy, vz,
                                                       ix, iy, iz, tbx, tby, tbz, n)
        if t >= tmax or not inside(ix, iy, iz, n):
            return np.inf, -1, -1, -1, -1, jumps, -1


@kernel
def _unit_step_cast(data, n, org, dirs, exclusive, tmax, tiles, out_t, out_v, out_j, out_a, out_f, taken):
    cast_chunks(_unit_step_trace, data, n, org, dirs, exclusive, tmax, tiles,
                out_t, out_v, out_j, out_a, out_f, taken)


@kernel
def _stop_indices(o, d, inv, i, n, tmax, out):
    for r in range(o.shape[0]):
        out[r] = _stop_index(o[r], d[r], inv[r], i[r], n, tmax[r])


def unit_step_hits(array, o, d, exclusive=False, tmax=np.inf):
    o = np.ascontiguousarray(np.broadcast_to(o, d.shape), dtype=np.float64)
    m = len(d)
    hits = engine.Hits(np.empty(m), np.empty((m, 3), np.int32), np.empty(m, np.int32),
                       np.empty(m, np.int64), np.empty(m, np.int8))
    tmax = np.atleast_1d(np.asarray(tmax, dtype=np.float64))
    run_lanes(_unit_step_cast, (array.words.view(np.int64), array.keys, np.int64(len(array.keys)),
                                np.int64(array.bshift)), array.resolution,
              o, np.ascontiguousarray(d, dtype=np.float64), exclusive, tmax, NO_TILES,
              hits.t, hits.voxel, hits.jumps, hits.attribute, hits.face)
    return hits


def assert_same_walk(array, o, d, exclusive=False, tmax=None, what=""):
    new = engine.cast_grid(array, o, d, exclusive=exclusive, tmax=tmax)
    old = unit_step_hits(array, o, d, exclusive, np.inf if tmax is None else tmax)
    assert_same(hit_fields(new, old, ("t", "voxel", "jumps", "attribute", "face")), o, d, what)
    return new


@pytest.mark.parametrize("n", [1, 2, 4, 8, 16, 32, 64])
@pytest.mark.parametrize("fill", [0.0, 0.002, 0.05, 0.4])
def test_direct_step_walks_as_the_unit_step(n, fill):
    rng = np.random.default_rng(1000 * n + int(fill * 1000))
    grid = grid_with_normals(np.argwhere(rng.random((n, n, n)) < fill), n, seed=n)
    array = engine.build(grid, "array")
    o, d = awkward_rays(n, rng, 6000)
    for exclusive in (False, True):
        for tmax in (None, rng.uniform(0, 2 * n, len(o)), plane_times(o, d, n, rng), 0.0, 1e300):
            assert_same_walk(array, o, d, exclusive, tmax, f"n={n} fill={fill} exclusive={exclusive}")


@pytest.mark.parametrize("n", [1, 8, 32])
def test_awkward_rays_against_the_brute_force_reference(n):
    rng = np.random.default_rng(n + 7)
    grid = grid_with_normals(np.argwhere(rng.random((n, n, n)) < 0.05), n, seed=n)
    array = engine.build(grid, "array")
    o, d = awkward_rays(n, rng, 3000)
    tmax = plane_times(o, d, n, rng)
    for exclusive in (False, True):
        hits = engine.cast_grid(array, o, d, exclusive=exclusive, tmax=tmax)
        assert_hits_equal(array, hits, reference(grid, o, d, exclusive=exclusive, tmax=tmax), o, d,
                          f"array {n} exclusive={exclusive}")


def test_origins_inside_occupied_cells_and_on_their_faces():
    n = 16
    rng = np.random.default_rng(3)
    cells = np.argwhere(rng.random((n, n, n)) < 0.2)
    grid = grid_with_normals(cells, n, seed=3)
    array = engine.build(grid, "array")
    pick = cells[rng.integers(0, len(cells), 4000)].astype(float)
    o = pick + rng.choice([0.0, 0.5, 1.0, 0.25], (4000, 3))  # corners, centres, faces
    d = rng.normal(size=(4000, 3))
    d[rng.random((4000, 3)) < 0.3] = 0.0
    d[np.all(d == 0, axis=1), 2] = -1.0
    for exclusive in (False, True):
        hits = assert_same_walk(array, o, d, exclusive, None, f"exclusive={exclusive}")
        assert_hits_equal(array, hits, reference(grid, o, d, exclusive=exclusive), o, d)


def test_axis_rays_along_cell_edges_to_the_far_side():
    """Along each axis, on cell edges and planes, both ways, through a large sparse grid:
    the walk ends at the grid's last cell with one jump a cell."""
    n = 256
    grid = grid_with_normals(np.array([[255, 255, 255], [0, 0, 0], [128, 3, 7]]), n, seed=1)
    array = engine.build(grid, "array")
    rng = np.random.default_rng(5)
    o, d = [], []
    for axis in range(3):
        for sign in (1.0, -1.0):
            for _ in range(200):
                p = rng.integers(0, n + 1, 3).astype(float) + rng.choice([0.0, 0.5], 3)
                p[axis] = -3.0 if sign > 0 else n + 3.0
                v = np.zeros(3)
                v[axis] = sign * rng.choice([1.0, 3.0, 1e-3])
                o.append(p)
                d.append(v)
    o, d = np.array(o), np.array(d)
    hits = assert_same_walk(array, o, d, what="axis rays")
    missed = hits.t == np.inf
    crosses = np.sum((o >= 0) & (o < n), axis=1) == 2  # the two other coordinates in the grid
    assert (hits.jumps[missed & crosses] == n).all() and (hits.jumps[~crosses] == 0).all()
    o2, d2 = awkward_rays(n, rng, 3000)
    for tmax in (None, plane_times(o2, d2, n, rng)):
        assert_same_walk(array, o2, d2, False, tmax, "sparse 256")


def test_stop_index_is_the_first_plane_at_or_after_tmax():
    """_stop_index against a scan of every plane with the crossing formula."""
    rng = np.random.default_rng(11)
    n = 32
    m = 20000
    o = rng.uniform(-3, n + 3, m)
    on_plane = rng.random(m) < 0.3
    o[on_plane] = np.round(o[on_plane])
    d = rng.choice([1.0, -1.0], m) * rng.uniform(0, 2, m)
    d[rng.random(m) < 0.05] = 0.0
    inv = np.where(d != 0, 1 / np.where(d != 0, d, 1), 0.0)
    i = rng.integers(0, n, m)
    tmax = rng.uniform(0, 3 * n, m)
    # tmax on a plane's crossing time, and just either side of it
    on = rng.random(m) < 0.5
    c = (rng.integers(0, n + 1, m) - o) * inv
    tmax[on] = np.abs(c[on])
    tmax[rng.random(m) < 0.1] = np.inf
    tmax[rng.random(m) < 0.05] = 1e300  # o + tmax * d far beyond any integer
    tmax = np.where(rng.random(m) < 0.2, np.nextafter(tmax, 0), tmax)
    out = np.empty(m, np.int64)
    _stop_indices(o, d, inv, i, n, tmax, out)
    for r in range(m):
        if d[r] > 0:
            stops = [p for p in range(i[r] + 1, n + 1) if (p - o[r]) * inv[r] >= tmax[r] or p == n]
            want = stops[0]
        elif d[r] < 0:
            stops = [p for p in range(i[r], -1, -1) if (p - o[r]) * inv[r] >= tmax[r] or p == 0]
            want = stops[0] - 1
        else:
            want = -2
        assert out[r] == want, (o[r], d[r], i[r], tmax[r], out[r], want)
