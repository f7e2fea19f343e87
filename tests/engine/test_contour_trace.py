"""The contour surface (``surface="contour"``, engine.contour) against two brute-force references.

1. The traversal itself: a ray hits the first occupied voxel v where it enters box(v) ∩ slab(v),
   t = max(box entry, slab entry). The reference tests every ray against every occupied
   voxel (NumPy, no traversal): the box's half-open interval of t as tests/engine/voxref.py
   states it, the slab's from its dequantized planes written out here (the normal decoded by
   voxref's Python decode), in the float operations engine.contour documents; the fast path
   of every structure must give the same t bit for bit, and the same voxel and face.
2. The guarantee: for a ray that hits the mesh (exact Moller-Trumbore in float64, here), the
   contour hit is never a miss and never later than the mesh's hit, and it lies in an
   occupied voxel, inside its closed box and its slab, checked with independent arithmetic
   up to the rounding of a float64 point (1e-9 voxel).
Grids are small (8^3-32^3) and rays a few thousand: seconds.
"""
from __future__ import annotations

import numpy as np
import pytest

import engine
from engine.contour import CONTOUR_FACE, LEVELS
from engine.normals import encode
from hitcheck import awkward_rays, plane_times
from voxref import box_intervals, decode_normals, scaled_directions

VARIANTS = [v for v in engine.variants() if v.kind != "toy"]
#: how far (voxels) a float64 point may stray from the box or slab it is in: its rounding
ROUND = 1e-9


# -- references ------------------------------------------------------------------------------

def slabs_of(grid):
    """(n (m, 3), lo (m,), hi (m,)) of the grid's contours, dequantized as engine.contour
    documents: n the stored normal decoded, the box's n . (x - corner) spans [emin, emin + e]
    (e = |n|_1), lo = emin + qlo e / 255, hi = emin + qhi e / 255, -inf / inf at 0 / 255."""
    n = decode_normals(encode(grid.normals))
    q = grid.contours.astype(np.float64)
    emin = np.minimum(n[:, 0], 0.0) + np.minimum(n[:, 1], 0.0) + np.minimum(n[:, 2], 0.0)
    step = (np.abs(n[:, 0]) + np.abs(n[:, 1]) + np.abs(n[:, 2])) / LEVELS
    lo = np.where(grid.contours[:, 0] == 0, -np.inf, emin + q[:, 0] * step)
    hi = np.where(grid.contours[:, 1] == LEVELS, np.inf, emin + q[:, 1] * step)
    return n, lo, hi


def contour_reference(grid, origins, directions, tmax=np.inf, block=1 << 19):
    """(t, voxel, face, ties) of the contour hit of each grid-space ray by brute force over all
    occupied voxels: the box's interval of t (half-open as voxref.first_hits: [c(i), c(i+1))
    along a positive axis, (c(i+1), c(i)] along a negative one, t >= 0), its lower end lo and
    upper end hi; the slab's [a, b] along s = n . d, w = n . (o - corner) (s == 0: all t if lo
    <= w <= hi, none else). Hit: tc = max(lo, a) <= min(hi, b), tc < tmax. The answer is the
    smallest tc, then the smallest lo (the walk meets that voxel first); ``ties`` counts the
    voxels still tied (only then may the voxel differ). Face: the box's (voxref's rule), plus
    CONTOUR_FACE when a > lo."""
    coords = grid.coords.astype(np.float64)
    nrm, slo, shi = slabs_of(grid)
    o_all = np.broadcast_to(np.asarray(origins, np.float64).reshape(-1, 3), np.shape(directions))
    ds_all, inv_all, ts_all = scaled_directions(directions)
    r_all, m = len(ds_all), len(coords)
    tmax_all = np.broadcast_to(np.asarray(tmax, np.float64), (r_all,))
    out_t = np.full(r_all, np.inf)
    out_v = np.full((r_all, 3), -1)
    out_f = np.full(r_all, -1)
    ties = np.zeros(r_all, int)
    step = max(1, block // max(m, 1))
    for s0 in range(0, r_all, step):
        sl = slice(s0, min(r_all, s0 + step))
        o, ds, inv, ts = o_all[sl], ds_all[sl], inv_all[sl], ts_all[sl]
        lo, _, hi, face, inside = box_intervals(coords, o, ds, inv, False, grid.resolution)
        # the slab, in the float operations of engine.contour.contour_entry
        w = (nrm[None, :, 0] * (o[:, 0:1] - coords[None, :, 0]) + nrm[None, :, 1] * (o[:, 1:2] - coords[None, :, 1])
             + nrm[None, :, 2] * (o[:, 2:3] - coords[None, :, 2]))
        sd = nrm[None, :, 0] * ds[:, 0:1] + nrm[None, :, 1] * ds[:, 1:2] + nrm[None, :, 2] * ds[:, 2:3]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            qa = (slo[None, :] - w) / sd
            qb = (shi[None, :] - w) / sd
        par = sd == 0.0
        held = (slo[None, :] <= w) & (w <= shi[None, :])
        a = np.where(par, np.where(held, -np.inf, np.inf), np.where(sd > 0, qa, qb))
        b = np.where(par, np.where(held, np.inf, -np.inf), np.where(sd > 0, qb, qa))
        tc = np.maximum(lo, a)
        ok = inside & (tc <= np.minimum(hi, b)) & (tc < (tmax_all[sl] / ts)[:, None])
        best = np.where(ok, tc, np.inf).min(axis=1)
        cand = ok & (tc == best[:, None])
        first_lo = np.where(cand, lo, np.inf).min(axis=1)
        cand &= lo == first_lo[:, None]
        pick = cand.argmax(axis=1)
        with np.errstate(over="ignore"):
            t = best * ts
        rows = np.flatnonzero(cand.any(axis=1) & np.isfinite(t))
        idx = np.arange(sl.start, sl.stop)[rows]
        out_t[idx] = t[rows]
        out_v[idx] = coords[pick[rows]].astype(int)
        later = a[rows, pick[rows]] > lo[rows, pick[rows]]
        out_f[idx] = face[rows, pick[rows]] + np.where(later, CONTOUR_FACE, 0)
        ties[idx] = cand[rows].sum(axis=1)
    return out_t, out_v, out_f, ties


def mesh_hits(tris, origins, directions, block=1 << 20):
    """First t >= 0 of each ray on the triangles (inf on a miss): Moller-Trumbore in float64,
    edges and vertices included (barycentric >= -1e-12), rays in the triangles' plane left
    out (no single point to compare)."""
    tris = np.asarray(tris, np.float64)
    o_all = np.broadcast_to(np.asarray(origins, np.float64).reshape(-1, 3), np.shape(directions))
    d_all = np.asarray(directions, np.float64)
    p0, e1, e2 = tris[:, 0], tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    out = np.full(len(d_all), np.inf)
    step = max(1, block // len(tris))
    for s0 in range(0, len(d_all), step):
        o, d = o_all[s0:s0 + step, None, :], d_all[s0:s0 + step, None, :]
        p = np.cross(d, e2[None])
        det = np.einsum("rtk,tk->rt", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = o - p0[None]
            u = np.einsum("rtk,rtk->rt", s, p) * inv
            q = np.cross(s, e1[None])
            v = np.einsum("rtk,rtk->rt", d, q) * inv
            t = np.einsum("rtk,tk->rt", q, e2) * inv
            eps = -1e-12
            ok = (np.abs(det) > 1e-300) & (u >= eps) & (v >= eps) & (u + v <= 1 - eps) & (t >= 0)
        out[s0:s0 + step] = np.where(ok, t, np.inf).min(axis=1)
    return out


# -- scenes ----------------------------------------------------------------------------------

def sphere(subdiv=2, centre=(0.0, 0.0, 0.0), radius=1.0):
    """A closed icosphere (watertight, 20 * 4^subdiv triangles, outward)."""
    t = (1 + 5 ** 0.5) / 2
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
         (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11),
         (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    tris = np.array([[v[i] for i in tri] for tri in f], float)
    tris /= np.linalg.norm(tris, axis=2, keepdims=True)
    for _ in range(subdiv):
        a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
        ab, bc, ca = [(x + y) / np.linalg.norm(x + y, axis=1, keepdims=True) for x, y in ((a, b), (b, c), (c, a))]
        tris = np.concatenate([np.stack(s, 1) for s in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    return tris * radius + np.asarray(centre)


def box_mesh(lo, hi):
    """The 12 triangles of the closed box [lo, hi]."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[hi[i] if (k >> (2 - i)) & 1 else lo[i] for i in range(3)] for k in range(8)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return np.array([[c[a], c[b], c[d]] for a, b, _, d in quads] + [[c[b], c[e], c[d]] for _, b, e, d in quads])


def corners(n):
    """Two tiny triangles at the corners (0, 0, 0) and (n, n, n): a mesh with them spans the
    grid exactly (origin 0, voxel size 1, grid and world coordinates the same), so its other
    triangles can lie on cell planes."""
    e = 1e-3
    return np.array([[[0, 0, 0], [e, 0, 0], [0, e, 0]], [[n, n, n], [n - e, n, n], [n, n - e, n]]], float)


def scenes():
    rng = np.random.default_rng(28)
    ball = sphere(2, (0.3, -0.2, 0.1), 1.7)
    broken = ball[rng.random(len(ball)) >= 1 / 3].copy()
    flip = rng.random(len(broken)) < 0.5
    broken[flip] = broken[flip][:, ::-1]
    n = 16
    plate = box_mesh((2.3, 3.1, 7.2), (13.6, 12.7, 8.2))  # one voxel thick, off the cell planes
    on_planes = box_mesh((3.0, 4.0, 5.0), (11.0, 12.0, 6.0))  # one voxel thick, every face on a cell plane
    wall = np.concatenate([box_mesh((2.0, 2.5, 7.35), (14.0, 13.5, 7.65)),  # two sheets 0.3 apart in a voxel
                           box_mesh((5.0, 5.0, 10.0), (9.0, 9.0, 10.0))[:2]])  # and a flat square on plane z = 10
    sliver = np.array([[[1.2, 1.1, 2.3], [14.7, 13.9, 12.2], [14.7, 13.9 + 1e-4, 12.2 + 3e-5]],
                       [[2.0, 14.5, 3.5], [13.0, 2.5, 12.5], [7.5, 8.5, 8.0 + 1e-6]],
                       [[4.0, 4.0, 4.0], [12.0, 4.0, 4.0], [8.0, 12.0, 4.0]]])  # the last on plane z = 4
    return {
        "watertight": (ball, 16),
        "broken": (broken, 16),
        "plate": (np.concatenate([plate, corners(n)]), n),
        "cell planes": (np.concatenate([on_planes, corners(n)]), n),
        "two sheets": (np.concatenate([wall, corners(n)]), n),
        "slivers": (np.concatenate([sliver, corners(n)]), n),
    }


SCENES = scenes()


def mesh_rays(tris, grid, rng, m):
    """World rays at the mesh: from outside the grid at random points of random triangles,
    from inside the grid and inside occupied voxels, along cell planes (a zero component,
    the origin on a plane), at lattice points (edges, corners), with zero components, and
    parallel to an axis plane between two (a wall seen edge on)."""
    lo = grid.origin
    size = grid.voxel_size * grid.resolution
    centre = lo + size / 2
    w = rng.dirichlet(np.ones(3), m)
    target = np.einsum("rk,rkc->rc", w, tris[rng.integers(0, len(tris), m)])
    o = centre + rng.normal(size=(m, 3)) * size
    kind = rng.integers(0, 7, m)
    inside = kind == 1  # origins inside the grid
    o[inside] = lo + rng.random((inside.sum(), 3)) * size
    in_voxel = kind == 2  # inside an occupied voxel
    cells = grid.coords[rng.integers(0, len(grid), in_voxel.sum())]
    o[in_voxel] = lo + (cells + rng.random((in_voxel.sum(), 3))) * grid.voxel_size
    d = target - o
    plane = kind == 3  # along a cell plane: the origin on it, that component zero
    ax = rng.integers(0, 3, m)
    rows = np.flatnonzero(plane)
    cell_plane = lo[ax[rows]] + np.round((target[rows, ax[rows]] - lo[ax[rows]]) / grid.voxel_size) * grid.voxel_size
    o[rows, ax[rows]] = cell_plane
    d[rows, ax[rows]] = 0.0
    lattice = kind == 4  # at a lattice point (through edges and corners)
    pts = lo + rng.integers(0, grid.resolution + 1, (lattice.sum(), 3)) * grid.voxel_size
    d[lattice] = pts - o[lattice]
    zero = kind == 5  # axis-aligned rays
    d[zero] = 0.0
    d[np.flatnonzero(zero), ax[zero]] = rng.choice([-1.0, 1.0], zero.sum())
    edge_on = np.flatnonzero(kind == 6)  # at the target, parallel to its axis plane
    o[edge_on, ax[edge_on]] = target[edge_on, ax[edge_on]]
    d[edge_on, ax[edge_on]] = 0.0
    d[np.all(d == 0, axis=1), 0] = 1.0
    return o, d


def contour_grid(tris, n):
    return engine.voxelize(engine.Mesh(np.asarray(tris, np.float64)), n, contours=True)


# -- the tests -------------------------------------------------------------------------------

def _random_contour_grid(rng, n, fill):
    """A random grid with random normals (some NONE) and random contours: open ends, slabs of
    no width, the whole box."""
    coords = np.argwhere(rng.random((n, n, n)) < fill)
    m = len(coords)
    normals = rng.normal(size=(m, 3))
    normals[rng.random(m) < 0.05] = 0.0
    normals[rng.random(m) < 0.1, rng.integers(0, 3)] = 0.0  # axis planes
    q = np.sort(rng.integers(0, LEVELS + 1, (m, 2)), axis=1).astype(np.uint8)
    k = rng.integers(0, 6, m)
    q[k == 0, 0] = 0
    q[k == 1, 1] = LEVELS
    q[k == 2, 1] = q[k == 2, 0]  # no width
    q[k == 3] = (0, LEVELS)
    return engine.VoxelGrid(coords, n, normals=normals, contours=q)


@pytest.mark.parametrize("n, fill", [(8, 0.3), (16, 0.05)])
def test_every_structure_gives_the_brute_force_contour_hit_bit_for_bit(n, fill):
    rng = np.random.default_rng(n)
    grid = _random_contour_grid(rng, n, fill)
    o, d = awkward_rays(n, rng, 1500)
    tmax = np.where(rng.random(len(o)) < 0.3, plane_times(o, d, n, rng), np.inf)
    ref_t, ref_v, ref_f, ties = contour_reference(grid, o, d, tmax)
    assert np.isfinite(ref_t).mean() > 0.2 and (ref_f >= CONTOUR_FACE - 1).any()
    one = ties <= 1
    for v in VARIANTS:
        s = v.build(grid)
        h = engine.cast_grid(s, o, d, tmax=tmax, surface="contour")
        bad = np.flatnonzero((h.t != ref_t) | (one & (np.any(h.voxel != ref_v, axis=1) | (h.face != ref_f))))
        assert bad.size == 0, (v.name, bad.size, o[bad[0]].tolist(), d[bad[0]].tolist(), h.t[bad[0]], ref_t[bad[0]],
                               h.voxel[bad[0]].tolist(), ref_v[bad[0]].tolist(), h.face[bad[0]], ref_f[bad[0]])
        hit = np.isfinite(h.t)
        key = (grid.coords[:, 0] * n + grid.coords[:, 1]) * n + grid.coords[:, 2]
        vk = (h.voxel[hit, 0].astype(np.int64) * n + h.voxel[hit, 1]) * n + h.voxel[hit, 2]
        # the attribute names the hit voxel's contour and normal, in the structure's order
        assert np.array_equal(s.contours[h.attribute[hit]], grid.contours[np.searchsorted(key, vk)])
        assert np.array_equal(s.normal_codes[h.attribute[hit]], encode(grid.normals[np.searchsorted(key, vk)]))


def _bundles(rng, grid, count, size):
    """``count`` bundles of ``size`` rays (a cast's chunk of consecutive rays) that meet the same
    voxels: one origin (on cell planes, lattice points or anywhere, inside the grid or out) and
    directions a little apart, some with a zero component or aimed at lattice points; and
    rays grazing a voxel's slab: from a point of one of its planes, along a direction
    perpendicular to its normal (n . d zero or a rounding from it)."""
    n = grid.resolution
    o, d = [], []
    for b in range(count):
        base = rng.uniform(-3, n + 3, 3)
        base = np.where(rng.random(3) < 0.3, np.round(base), base)
        target = grid.coords[rng.integers(0, len(grid))] + rng.random(3)
        dirs = target - base + rng.normal(scale=0.05 * n, size=(size, 3)) * rng.random((size, 1))
        k = rng.integers(0, 4, size)
        dirs[k == 0, rng.integers(0, 3)] = 0.0
        aim = rng.integers(0, n + 1, (size, 3)) - base
        dirs[k == 1] = aim[k == 1]
        dirs[np.all(dirs == 0, axis=1), 0] = 1.0
        o.append(np.tile(base, (size, 1)))
        d.append(dirs)
    nrm, lo, hi = slabs_of(grid)
    rows = rng.choice(np.flatnonzero(np.isfinite(lo) & np.any(nrm != 0, axis=1)), size)
    cell = grid.coords[rows].astype(np.float64)
    along = np.cross(nrm[rows], rng.normal(size=(size, 3)))
    along[np.all(along == 0, axis=1)] = (1.0, 0.0, 0.0)
    # a point of the lower plane n . (x - corner) = lo inside the box: the box's centre moved along n
    centre = cell + 0.5
    onto = centre + nrm[rows] * (lo[rows] - 0.5 * nrm[rows].sum(axis=1))[:, None]
    o.append(onto - 2.0 * along)
    d.append(along)
    return np.concatenate(o), np.concatenate(d)


def test_rays_that_meet_the_same_voxels_get_each_voxels_own_slab_bit_for_bit():
    """A cast keeps the slabs it has decoded (engine.structures.base.cached_slab: a lane's
    entries, one per attribute modulo their number, for the whole call), so neighbouring rays
    read a voxel's slab where an earlier ray left it. Bundles of rays through the same voxels,
    over a grid whose hundreds of voxels share every cache entry many times over, and rays
    grazing a slab's plane: every structure gives the brute force's t bit for bit (and its
    voxel and face), the rays in their order and in reverse (another sequence of entries)."""
    rng = np.random.default_rng(2028)
    n = 16
    grid = _random_contour_grid(rng, n, 0.2)
    assert len(grid) > 10 * 64
    o, d = _bundles(rng, grid, 24, 64)
    ref_t, ref_v, ref_f, ties = contour_reference(grid, o, d)
    assert np.isfinite(ref_t).mean() > 0.5 and (ref_f >= CONTOUR_FACE - 1).mean() > 0.1
    one = ties <= 1
    back = np.arange(len(o))[::-1]
    for v in VARIANTS:
        s = v.build(grid)
        for order in (slice(None), back):
            h = engine.cast_grid(s, np.ascontiguousarray(o[order]), np.ascontiguousarray(d[order]), surface="contour")
            t, vox, face = ref_t[order], ref_v[order], ref_f[order]
            bad = np.flatnonzero((h.t != t) | (one[order] & (np.any(h.voxel != vox, axis=1) | (h.face != face))))
            assert bad.size == 0, (v.name, bad.size, h.t[bad[0]], t[bad[0]], h.voxel[bad[0]].tolist(),
                                   vox[bad[0]].tolist(), h.face[bad[0]], face[bad[0]])


@pytest.mark.parametrize("name", list(SCENES))
def test_the_contour_hit_is_never_after_the_mesh_nor_outside_its_voxel(name):
    tris, n = SCENES[name]
    rng = np.random.default_rng(len(name))
    grid = contour_grid(tris, n)
    o, d = mesh_rays(tris, grid, rng, 1200)
    t_mesh = mesh_hits(tris, o, d)
    # the one exception: a ray in the grid's upper boundary plane of an axis (o = N, d = 0 on
    # it) lies in no cell (cells are half-open), and misses what of the mesh lies in that plane
    og, dg = engine.grid_rays(engine.build(grid, "array"), o, d)
    t_mesh[np.any((dg == 0.0) & (og == n), axis=1)] = np.inf
    hit_mesh = np.isfinite(t_mesh)
    assert hit_mesh.mean() > 0.5
    nrm, lo, hi = slabs_of(grid)
    key = (grid.coords[:, 0] * n + grid.coords[:, 1]) * n + grid.coords[:, 2]
    answers = []
    for v in VARIANTS:
        s = v.build(grid)
        h = engine.cast(s, o, d, surface="contour")
        vox = engine.cast(s, o, d)
        hit = np.isfinite(h.t)
        answers.append((h.t, h.voxel, h.face, s.contours[h.attribute[hit]], s.normal_codes[h.attribute[hit]]))
        # never a miss, never later than the mesh (the mesh's t to its float64 rounding)
        scale = np.linalg.norm(d, axis=1)
        late = hit_mesh & ~(h.t <= t_mesh + ROUND * grid.voxel_size / scale)
        assert not late.any(), (name, v.name, late.sum(), o[late][0].tolist(), d[late][0].tolist(), h.t[late][0],
                                t_mesh[late][0])
        # never before the voxel answer, a hit wherever it is; in its voxel, at its t and face
        # unless the ray entered the slab after the box
        assert np.all(np.isfinite(vox.t[hit])) and np.all(h.t[hit] >= vox.t[hit])
        same = hit & np.all(h.voxel == vox.voxel, axis=1) & (h.face < CONTOUR_FACE - 1)
        assert same.any() and np.all(h.t[same] == vox.t[same]) and np.all(h.face[same] == vox.face[same])
        # in an occupied voxel, inside its closed box and its dequantized slab
        p = ((o[hit] + h.t[hit, None] * d[hit]) - grid.origin) / grid.voxel_size
        cell = h.voxel[hit].astype(np.int64)
        row = np.searchsorted(key, (cell[:, 0] * n + cell[:, 1]) * n + cell[:, 2])
        assert np.all(key[np.minimum(row, len(key) - 1)] == (cell[:, 0] * n + cell[:, 1]) * n + cell[:, 2])
        local = p - cell
        assert np.all((local >= -ROUND) & (local <= 1 + ROUND)), (name, v.name)
        f = np.einsum("rk,rk->r", nrm[row], local)
        assert np.all((f >= lo[row] - ROUND) & (f <= hi[row] + ROUND)), (name, v.name)
    for other in answers[1:]:
        for a, b in zip(answers[0], other):
            assert np.array_equal(a, b)


def test_contour_frames_are_the_same_through_every_structure_and_follow_the_surface():
    """Frames (the coarse pass, its late starts and their retrace from 0 included) and casts:
    every variant the same t, voxel, attribute's contour and face; depth and mode=depth are
    the contour's t; the voxel surface of a grid with contours is the grid's without them."""
    mesh = engine.load_mesh("models/bunny.stl")
    plain = engine.voxelize(mesh, 32)
    grid = engine.VoxelGrid(plain.coords, 32, plain.origin, plain.voxel_size, plain.normals,
                            contours=engine.voxelize(mesh, 32, contours=True).contours, _sorted=True)
    lo, hi = grid.origin, grid.origin + grid.voxel_size * grid.resolution
    cams = [engine.Camera.framing([lo, hi], width=160, height=120),  # coarse pass
            engine.Camera.framing([lo, hi], width=120, height=90, projection="orthographic", view="front"),
            engine.Camera(eye=(lo + hi) / 2, target=hi, width=48, height=36)]  # from inside the grid
    every = engine.Scene.with_every_effect()
    first = None
    for v in VARIANTS:
        s, bare = v.build(grid), v.build(plain)
        assert s.contours is not None and bare.contours is None
        got = []
        for cam in cams:
            hc = engine.cast_camera(s, cam, surface="contour")
            walk = engine.cast_camera(s, cam, coarse=False, surface="contour")
            for a, b in ((hc.t, walk.t), (hc.voxel, walk.voxel), (hc.face, walk.face), (hc.attribute, walk.attribute)):
                assert np.array_equal(a, b)
            depth = engine.render(s, cam, mode="depth", surface="contour")
            assert depth.stats["surface"] == "contour"
            assert np.array_equal(depth.depth.ravel(), hc.t.astype(np.float32))
            shaded = engine.render(s, cam, scene=every, surface="contour")
            hit = np.isfinite(hc.t)
            got.append((hc.t, hc.voxel, hc.face, s.contours[hc.attribute[hit]], depth.rgb, shaded.rgb))
            for mode in engine.MODES if cam is cams[0] else ():  # the voxel surface: the same bytes with or without contours
                a, b = engine.render(s, cam, mode=mode), engine.render(bare, cam, mode=mode)
                assert a.stats["surface"] == "voxel"
                assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
                assert np.array_equal(a.jumps, b.jumps)
        if first is None:
            first = got
            assert any((g[2] >= CONTOUR_FACE - 1).any() for g in got)
        else:
            for a, b in zip(first, got):
                for x, y in zip(a, b):
                    assert np.array_equal(x, y), v.name


def test_contours_are_two_bytes_a_voxel_in_every_structure_and_in_its_order():
    tris, n = SCENES["watertight"]
    grid = contour_grid(tris, n)
    bare = engine.VoxelGrid(grid.coords, n, grid.origin, grid.voxel_size, grid.normals, _sorted=True)
    key = (grid.coords[:, 0] * n + grid.coords[:, 1]) * n + grid.coords[:, 2]
    for v in VARIANTS:
        s, b = v.build(grid), v.build(bare)
        assert s.nbytes - b.nbytes == 2 * len(grid)
        # counted apart from the normals (the thesis's attribute_bytes), and 0 without contours
        st, bt = s.stats(), b.stats()
        assert (st["contour_bytes"], bt["contour_bytes"]) == (2 * len(grid), 0)
        assert {k: v for k, v in st.items() if k not in ("contour_bytes", "build_seconds")} \
            == {k: v for k, v in bt.items() if k not in ("contour_bytes", "build_seconds")}
        assert s.nbytes == st["memory_bytes"] + st["attribute_bytes"] + st["contour_bytes"]
        assert engine.estimate_bytes(grid, v.kind, **v.options) - engine.estimate_bytes(bare, v.kind, **v.options) \
            == 2 * len(grid)
        # the contour of attribute a is the voxel's whose normal code is a's
        h = engine.cast(s, grid.origin + (grid.coords + 0.5) * grid.voxel_size, np.tile([0.3, 0.5, 1.0], (len(grid), 1)))
        assert np.all(h.face == -1)
        cell = h.voxel.astype(np.int64)
        row = np.searchsorted(key, (cell[:, 0] * n + cell[:, 1]) * n + cell[:, 2])
        assert np.array_equal(s.contours[h.attribute], grid.contours[row])


def test_the_contour_surface_needs_contours_and_a_known_name():
    grid = engine.VoxelGrid.from_coords([[1, 1, 1]], 4)
    cam = engine.Camera.framing([[0, 0, 0], [4, 4, 4]], width=8, height=8)
    assert engine.SURFACES == ("voxel", "contour")
    for v in VARIANTS:
        s = v.build(grid)
        for call in (lambda: engine.render(s, cam, surface="contour"),
                     lambda: engine.cast_camera(s, cam, surface="contour"),
                     lambda: engine.cast(s, [0, 0, 0], [1, 1, 1], surface="contour"),
                     lambda: engine.cast_grid(s, [0, 0, 0], [1, 1, 1], surface="contour"),
                     lambda: engine.render(s, cam, surface="mesh")):
            with pytest.raises(engine.SurfaceError):
                call()
        assert engine.render(s, cam).stats["surface"] == "voxel"
    assert issubclass(engine.SurfaceError, ValueError)


def test_the_passes_after_a_contour_hit_read_the_box_face():
    """A contour-plane hit's face (CONTOUR_FACE + the box's) is the box's again for the shading
    passes (engine.render.box_faces), so no pass reads a face index out of 0..2."""
    from engine.render import box_faces
    h = engine.Hits(np.zeros(6), np.zeros((6, 3), np.int32), np.zeros(6, np.int32), np.zeros(6, np.int64),
                    np.array([-1, 0, 2, 3, 4, 6], np.int8))
    assert box_faces(h).face.tolist() == [-1, 0, 2, -1, 0, 2]


def test_a_late_start_inside_the_first_voxel_changes_no_contour_answer():
    """``cast_chunks``' rule: a ray started late (a tile's tmin, the coarse pass) in the very
    voxel it then finds occupied is traced again from 0. Its contour may lie before the late
    start, so the slab is not tested there: each ray here starts a quarter of the way into the
    first voxel it hits, and every structure must still give the answer of the walk from 0."""
    from engine.cast import cast_grid_rays
    from engine.structures.base import NO_TILES
    rng = np.random.default_rng(7)
    n = 16
    grid = _random_contour_grid(rng, n, 0.08)
    o = rng.uniform(-4, n + 4, (600, 3))
    o[:, rng.integers(0, 3)] = -3.0
    d = rng.uniform(0, n, (600, 3)) - o
    for v in VARIANTS:
        s = v.build(grid)
        vox = engine.cast_grid(s, o, d)
        want = engine.cast_grid(s, o, d, surface="contour")
        hit = np.flatnonzero(np.isfinite(vox.t))
        cell = vox.voxel[hit].astype(float)
        with np.errstate(divide="ignore"):
            leave = np.where(d[hit] > 0, (cell + 1 - o[hit]) / d[hit], (cell - o[hit]) / d[hit])
        leave = np.where(d[hit] == 0, np.inf, leave).min(axis=1)
        t0 = vox.t[hit] + 0.25 * (leave - vox.t[hit])
        m = len(hit)
        tiles = (np.arange(m), np.arange(m + 1), t0, np.full(m, np.inf)) + (
            s.skip_map if s.skips_empty_space else NO_TILES[4:])
        og, dg = np.ascontiguousarray(o[hit]), np.ascontiguousarray(d[hit])
        late = cast_grid_rays(s, og, dg, tiles=tiles, surface="contour")
        assert np.array_equal(late.t, want.t[hit]) and np.array_equal(late.voxel, want.voxel[hit]), v.name
        assert np.array_equal(late.face, want.face[hit]), v.name
        # the rule matters: these rays' slabs are entered before the late start, or left before it
        assert np.any(want.t[hit] < t0), v.name
