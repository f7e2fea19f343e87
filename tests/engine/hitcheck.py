"""Comparing a structure's hits with the brute-force reference (tests/engine/voxref.py)."""
from __future__ import annotations

import numpy as np

import engine
from engine.normals import encode as encode_normals
from voxref import first_hits, scaled_directions


def grid_with_normals(coords, n, seed=0, origin=(0.0, 0.0, 0.0), voxel_size=1.0):
    """A grid of these cells with a distinct random unit normal per cell (so a hit's
    attribute can be checked against the normal of the voxel it names)."""
    coords = np.asarray(coords, dtype=np.int64).reshape(-1, 3)
    normals = np.random.default_rng(seed).normal(size=coords.shape)
    normals /= np.maximum(np.linalg.norm(normals, axis=1), 1e-12)[:, None]
    return engine.VoxelGrid(coords, n, origin, voxel_size, normals)


def random_grid(rng, n, fill):
    return grid_with_normals(np.argwhere(rng.random((n, n, n)) < fill), n, int(rng.integers(2**31)))


def reference(grid, origins, directions, **kw):
    """(t, voxel, face) per ray by brute force over the grid's cells (rays in grid space)."""
    return first_hits(grid.coords, origins, directions, n=grid.resolution, **kw)


def cast(s, origins, directions, exclusive=False, tmax=None, world=False):
    """Hits of grid-space rays: engine.cast_grid, or engine.cast when ``world`` (the grid
    then has origin 0 and voxel size 1, so world and grid space are the same)."""
    o = np.ascontiguousarray(origins, dtype=np.float64).reshape(-1, 3)
    d = np.ascontiguousarray(directions, dtype=np.float64).reshape(-1, 3)
    if world:
        assert not exclusive and tmax is None
        return engine.cast(s, o, d)
    return engine.cast_grid(s, o, d, exclusive=exclusive, tmax=tmax)


def assert_hits_equal(s, hits, ref, origins, directions, what=""):
    """Every ray's t, voxel and entry face are the reference's, bit for bit; misses are
    (inf, -1, -1, -1); a hit's attribute names the normal of the voxel it hit."""
    ref_t, ref_v, ref_f = ref
    o = np.broadcast_to(np.asarray(origins, dtype=np.float64).reshape(-1, 3), (len(ref_t), 3))
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    assert len(hits) == len(ref_t)
    bad = np.flatnonzero((hits.t != ref_t) | np.any(hits.voxel != ref_v, axis=1) | (hits.face != ref_f))
    if bad.size:
        i = bad[0]
        raise AssertionError(
            f"{what} {s.kind} ({bad.size} of {len(ref_t)} rays wrong): ray {i} o={o[i].tolist()} "
            f"d={d[i].tolist()} got t={hits.t[i]!r} v={hits.voxel[i].tolist()} face={hits.face[i]} "
            f"want t={ref_t[i]!r} v={ref_v[i].tolist()} face={ref_f[i]}")
    miss = ~np.isfinite(hits.t)
    assert np.all(hits.voxel[miss] == -1) and np.all(hits.attribute[miss] == -1)
    assert np.all(hits.t[~miss] >= 0)
    if (~miss).any():
        grid = s.grid
        n = grid.resolution
        v = hits.voxel[~miss].astype(np.int64)
        at = np.searchsorted(grid.keys(), (v[:, 0] * n + v[:, 1]) * n + v[:, 2])
        # codes compared exactly: a neighbour's normal rarely encodes to the same 32 bits
        np.testing.assert_array_equal(s.normal_codes[hits.attribute[~miss]], encode_normals(grid.normals[at]),
                                      err_msg=f"{what} {s.kind}: a hit's attribute names another voxel")


def check(variant, grid, origins, directions, ref=None, exclusive=False, tmax=None, what=""):
    """Build ``variant`` over ``grid`` and compare its hits with the reference (computed
    here unless given). Without exclusive and tmax the rays go through engine.cast."""
    if ref is None:
        kw = {"exclusive": exclusive, **({} if tmax is None else {"tmax": tmax})}
        ref = reference(grid, origins, directions, **kw)
    s = variant.build(grid)
    plain = not exclusive and tmax is None and grid.voxel_size == 1.0 and not grid.origin.any()
    h = cast(s, origins, directions, exclusive, tmax, world=plain)
    assert_hits_equal(s, h, ref, origins, directions, what)
    return s, h


def awkward_rays(n, rng, m):
    """Origins on cell planes, grid faces, cell centres and outside the grid; directions
    with +-0 components, diagonal (ties at every step), tiny components (grazing), and rays
    aimed at lattice points (through edges and corners)."""
    o = rng.uniform(-2, n + 2, (m, 3))
    k = rng.integers(0, 6, (m, 3))
    o = np.where(k == 0, np.round(o), o)
    o = np.where(k == 1, rng.choice([0.0, float(n)], (m, 3)), o)
    o = np.where(k == 2, np.floor(o) + 0.5, o)
    d = rng.normal(size=(m, 3))
    kd = rng.integers(0, 8, (m, 3))
    d = np.where(kd == 0, 0.0, d)
    d = np.where(kd == 1, -0.0, d)
    d = np.where(kd == 2, np.sign(d), d)
    d = np.where(kd == 3, np.sign(d) * 0.5, d)
    d = np.where(kd == 4, d * 1e-9, d)
    d[np.all(d == 0, axis=1), 0] = 1.0
    aim = rng.integers(0, n + 1, (m, 3)).astype(float)
    sel = rng.random(m) < 0.2
    d[sel] = aim[sel] - o[sel]
    d[np.all(d == 0, axis=1), 1] = -1.0
    # origins so far away (|o| > 2**53) that crossing times round together: cells of zero
    # length, which the walk must skip as the unit step does
    far = np.flatnonzero(rng.random(m) < 0.1)
    axis = rng.integers(0, 3, len(far))
    sign = rng.choice([1.0, -1.0], len(far))
    dist = 10.0 ** rng.uniform(15.5, 17, len(far))
    o[far] = rng.uniform(0, n, (len(far), 3))
    d[far] = rng.uniform(-1, 1, (len(far), 3)) * (n / dist)[:, None]
    o[far, axis] = -sign * dist
    d[far, axis] = sign * rng.uniform(0.5, 2, len(far))
    return o, d


def plane_times(o, d, n, rng):
    """Per ray the time it crosses a random plane of a random axis (inf if not ahead): a tmax
    ending a walk exactly on a crossing."""
    ds, inv, ts = scaled_directions(d)
    r = np.arange(len(o))
    ax = rng.integers(0, 3, len(o))
    p = rng.integers(0, n + 1, len(o)).astype(float)
    c = (p - o[r, ax]) * inv[r, ax] * ts
    return np.where((c > 0) & (ds[r, ax] != 0), c, np.inf)


def assert_same(pairs, origins, directions, what=""):
    """Every ray's value is the same in both arrays of each (name, new, old) pair, bit for bit
    (rows of 2-D arrays whole); the first ray that differs is named with its origin and
    direction."""
    o = np.broadcast_to(np.asarray(origins, dtype=np.float64).reshape(-1, 3), np.shape(directions))
    d = np.asarray(directions)
    for name, a, b in pairs:
        same = (a == b) if a.ndim == 1 else (a == b).all(axis=1)
        bad = np.flatnonzero(~same)
        assert not len(bad), (f"{what}: {name} differs on {len(bad)} rays, first o={o[bad[0]].tolist()} "
                              f"d={d[bad[0]].tolist()}: {a[bad[0]]} vs {b[bad[0]]}")


def hit_fields(new, old, fields):
    """(name, new, old) pairs of these ``engine.Hits`` fields, for :func:`assert_same`."""
    return [(f, getattr(new, f), getattr(old, f)) for f in fields]


def block_plane_rays(n, size, rng, m):
    """Origins on the planes, edges and corners of blocks of this side (and on the cell planes
    inside them, or a hair off); directions along the axes, diagonal, aimed at block corners,
    grazing."""
    lattice = rng.integers(-1, n // size + 2, (m, 3)) * float(size)
    o = lattice + rng.choice([0.0, 0.0, 0.5, 1.0, 2.0, 3.0, size / 2, float(size), -1e-9, 1e-9], (m, 3))
    d = rng.choice([-1.0, 0.0, 1.0, 0.5, -2.0], (m, 3))
    d[np.all(d == 0, axis=1)] = (1.0, 1.0, 1.0)
    aim = rng.integers(0, n // size + 1, (m, 3)) * float(size)
    sel = rng.random(m) < 0.5
    d[sel] = aim[sel] - o[sel]
    d[np.all(d == 0, axis=1)] = (-1.0, 1.0, 0.0)
    graze = rng.random(m) < 0.15
    d[graze] += rng.normal(size=(graze.sum(), 3)) * 1e-12
    return o, d


def assert_tiles_hold(tmin, tfar, tile, ray, enter, leave, what):
    """The coarse pass's promise for its tiles (perspective or parallel projection): every
    crossing ray lies in a kept tile that starts no later than the crossing's entry and ends no
    earlier than its exit."""
    assert np.isfinite(tmin[tile[ray]]).all(), f"{what}: a crossing ray in a culled tile"
    assert not (tmin[tile[ray]] > enter + 1e-9).any(), f"{what}: a tile starts after a crossing's entry"
    assert not (tfar[tile[ray]] < leave - 1e-9).any(), f"{what}: a tile ends before a crossing's exit"
