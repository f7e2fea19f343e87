"""Conservative contours (engine.contour) against an exact reference written in rationals.

The reference does not clip: the vertices of a triangle T cut by a closed box B are among
T's vertices inside B, T's edges crossing B's face planes inside B, and B's edges crossing T's
plane (or B's corners) inside T; each is found with ``fractions.Fraction`` (the float64 data
are exact rationals), so its extremes of n . (x - corner) are exact, and every triangle is
tried against every cell its bounds come near (not the voxelizer's pairs). A second reference
samples exact rational points of every triangle and finds the closed boxes holding each. Each
voxel's dequantized slab must hold the exact extremes (conservative) and be no wider than the
float slab plus a quantization step at each end (tight), with n the stored normal decoded.
"""
import importlib
import io
import math
from fractions import Fraction

import numpy as np
import pytest

import engine
from engine import contour
from engine.errors import GridError
from engine.normals import encode
from voxref import decode_normals

vz = importlib.import_module("engine.voxelize")

#: how much looser than the exact extremes the clip may be: its widening (about 1e-10 voxel)
FLOAT_SLACK = 1e-9


def F(x):
    return Fraction(float(x))


def scale_bits(*arrays):
    """The fewest bits S such that every value of the arrays times 2^S is an integer (float64
    values are dyadic rationals)."""
    s = 0
    for a in arrays:
        for v in np.asarray(a, float).ravel():
            s = max(s, Fraction(float(v)).denominator.bit_length() - 1)
    return s


class ExactTriangle:
    """A triangle in exact integers (its float64 coordinates times 2^S), with what every
    cell's test of it shares. Points are homogeneous: (X, w), w > 0, the point X / w."""

    def __init__(self, tri, bits):
        self.S = bits
        self.P = P = [tuple(int(Fraction(float(v)) * 2 ** bits) for v in p) for p in tri]
        e0 = [P[1][a] - P[0][a] for a in range(3)]
        e1 = [P[2][a] - P[0][a] for a in range(3)]
        self.N = (e0[1] * e1[2] - e0[2] * e1[1], e0[2] * e1[0] - e0[0] * e1[2], e0[0] * e1[1] - e0[1] * e1[0])
        self.d = sum(self.N[k] * P[0][k] for k in range(3))

    def in_tri(self, x, w):
        """x / w (on the plane) inside the closed triangle: the three edge tests agree with N."""
        P, N = self.P, self.N
        for i in range(3):
            a, b = P[i], P[(i + 1) % 3]
            e = [b[k] - a[k] for k in range(3)]
            d = [x[k] - a[k] * w for k in range(3)]
            cr = (e[1] * d[2] - e[2] * d[1], e[2] * d[0] - e[0] * d[2], e[0] * d[1] - e[1] * d[0])
            if cr[0] * N[0] + cr[1] * N[1] + cr[2] * N[2] < 0:
                return False
        return True

    def extent(self, cell, nvec):
        """(min, max) of n . (x - cell) over triangle ∩ closed box of ``cell``, exactly (as
        Fractions); None if they do not meet."""
        P, N, S = self.P, self.N, self.S
        one = 1 << S
        c = [int(v) << S for v in cell]

        def inside(x, w):
            return all(c[a] * w <= x[a] <= (c[a] + one) * w for a in range(3))

        cands = [(p, 1) for p in P if inside(p, 1)]
        if len(cands) < 3:
            for i in range(3):  # edges across the box's face planes
                p, q = P[i], P[(i + 1) % 3]
                for a in range(3):
                    w = q[a] - p[a]
                    if w == 0:
                        continue
                    for s in (c[a], c[a] + one):
                        u = s - p[a]  # t = u / w in [0, 1]
                        if (0 <= u <= w) if w > 0 else (w <= u <= 0):
                            x = tuple(p[b] * w + u * (q[b] - p[b]) for b in range(3))
                            x, ww = (x, w) if w > 0 else (tuple(-v for v in x), -w)
                            if inside(x, ww):
                                cands.append((x, ww))
            if any(N):  # the box's corners on, and edges across, the triangle's plane
                for corner in range(8):
                    k = tuple(c[a] + (one if (corner >> a) & 1 else 0) for a in range(3))
                    g = sum(N[b] * k[b] for b in range(3)) - self.d
                    if g == 0 and self.in_tri(k, 1):
                        cands.append((k, 1))
                    for a in range(3):
                        if (corner >> a) & 1 or N[a] == 0:
                            continue
                        # k + t e_a on the plane: t = -g / (N_a 2^S), strictly inside (0, 1)
                        w = N[a]
                        x = tuple(k[b] * w - (g if b == a else 0) for b in range(3))
                        x, w = (x, w) if w > 0 else (tuple(-v for v in x), -w)
                        if c[a] * w < x[a] < (c[a] + one) * w and self.in_tri(x, w):
                            cands.append((x, w))
        if not cands:
            return None
        n = [Fraction(float(v)) for v in nvec]
        fs = [sum(n[a] * Fraction(x[a] - c[a] * w, w << S) for a in range(3)) for x, w in cands]
        return min(fs), max(fs)


def reference(tris, coords, nrm):
    """Per voxel the exact (min, max) over every triangle meeting its box, or None. A float
    filter first (the triangle's bounds and its plane against the box, with a margin: only
    necessary conditions), then the exact test."""
    tris = np.asarray(tris, float)
    lo_b = tris.min(axis=1) - 1e-6
    hi_b = tris.max(axis=1) + 1e-6
    nrm_t = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    exact = {}
    bits = scale_bits(tris)
    out = []
    for cell, nv in zip(coords, nrm):
        near = ((lo_b <= cell + 1) & (hi_b >= cell)).all(axis=1)
        plane = np.abs(np.einsum("tk,tk->t", nrm_t, cell + 0.5 - tris[:, 0]))
        near &= plane <= (0.5 + 1e-6) * np.abs(nrm_t).sum(axis=1) + 1e-9
        ext = []
        for t in np.flatnonzero(near):
            if t not in exact:
                exact[t] = ExactTriangle(tris[t], bits)
            e = exact[t].extent(cell, nv)
            if e is not None:
                ext.append(e)
        out.append((min(e[0] for e in ext), max(e[1] for e in ext)) if ext else None)
    return out


def check(tris, n, cells=None):
    """The contours of ``tris`` (grid coordinates) at n^3 against the exact reference (on the
    voxels ``cells`` picks, all by default); returns what the checks saw."""
    tris = np.asarray(tris, float)
    keys, normals, q, fl = contour.voxel_slabs(tris, n)
    coords = vz.keys_to_coords(keys, n)
    nrm, lo, hi = contour.dequantize(normals, q)
    # the direction is the stored normal exactly as the shading decodes it
    assert np.array_equal(nrm, decode_normals(encode(normals)))
    assert q.dtype == np.uint8 and q.shape == (len(keys), 2) and (q[:, 0] <= q[:, 1]).all()
    none = ~nrm.any(axis=1)
    assert (q[none] == [0, 255]).all(), "a voxel without a normal has the whole box"
    pick = np.arange(len(keys)) if cells is None else cells
    ref = reference(tris, coords[pick], nrm[pick])
    ext = np.abs(nrm).sum(axis=1)
    emin = np.minimum(nrm, 0).sum(axis=1)
    step = ext / contour.LEVELS
    seen = {"checked": 0, "none": int(none.sum()), "open": 0}
    for i, r in zip(pick, ref):
        if none[i] or r is None:
            continue
        seen["checked"] += 1
        rlo, rhi = r
        assert np.isfinite(fl[i]).all(), (i, coords[i], "the float slab is empty where the mesh is not")
        # conservative: float slab and dequantized slab hold every mesh point in the box
        assert F(fl[i, 0]) <= rlo and F(fl[i, 1]) >= rhi, (i, coords[i], fl[i], float(rlo), float(rhi))
        assert lo[i] == -np.inf or F(lo[i]) <= rlo, (i, coords[i], lo[i], float(rlo))
        assert hi[i] == np.inf or F(hi[i]) >= rhi, (i, coords[i], hi[i], float(rhi))
        assert lo[i] <= fl[i, 0] and hi[i] >= fl[i, 1]
        # tight: the quantized slab within a step of the exact extremes at each end (an open
        # end at the box's extreme: the exact one within a step of it); the float slab (the
        # triangles' whole span where that quantizes to one level, else the clip's) within
        # FLOAT_SLACK of exact where it is the clip's
        slack = step[i] * (1 + 1e-9) + FLOAT_SLACK
        qlo = emin[i] if lo[i] == -np.inf else lo[i]
        qhi = emin[i] + ext[i] if hi[i] == np.inf else hi[i]
        assert float(rlo) - qlo <= slack and qhi - float(rhi) <= slack, \
            (i, q[i], fl[i], float(rlo), float(rhi), qlo, qhi, step[i])
        if q[i, 1] - q[i, 0] > 1:
            assert float(rlo) - fl[i, 0] <= FLOAT_SLACK and fl[i, 1] - float(rhi) <= FLOAT_SLACK, (i, fl[i], r)
        seen["open"] += int(lo[i] == -np.inf or hi[i] == np.inf)
    return seen, keys, normals, q


def test_random_triangles():
    rng = np.random.default_rng(28)
    tris = rng.uniform(0.0, 8.0, (8, 3, 3))
    seen, *_ = check(tris, 8)
    assert seen["checked"] > 100


def test_triangles_on_cell_planes_and_the_grids_upper_faces():
    n = 4
    tris = [
        [[0.5, 0.5, 2.0], [3.5, 0.7, 2.0], [1.0, 3.5, 2.0]],   # in the plane z = 2: two layers
        [[0.0, 0.0, 4.0], [4.0, 0.0, 4.0], [0.0, 4.0, 4.0]],   # on the cube's top face
        [[4.0, 0.0, 0.0], [4.0, 4.0, 0.0], [4.0, 0.0, 4.0]],   # on x = N
        [[1.0, 1.0, 0.0], [1.0, 3.0, 0.0], [1.0, 1.0, 3.0]],   # on x = 1, edges on cell lines
        [[0.0, 2.0, 2.0], [4.0, 2.0, 2.0], [2.0, 2.0, 4.0]],   # on y = 2, a vertex on a corner
    ]
    seen, keys, normals, q = check(tris, n)
    assert seen["checked"] == len(keys)
    # a face on a cell plane is flat along its normal: the slab is one quantization level
    nrm, _, _ = contour.dequantize(normals, q)
    axis_aligned = (np.abs(nrm) == 1).any(axis=1)
    assert axis_aligned.sum() > 10
    assert (q[axis_aligned, 1] - q[axis_aligned, 0] <= 1).all()


def test_slivers_and_degenerate_triangles():
    n = 8
    tris = [
        [[0.1, 0.2, 0.3], [7.9, 7.7, 7.8], [7.9, 7.7, 7.8 + 1e-9]],  # a needle across the cube
        [[0.5, 4.0, 1.0], [7.5, 4.0 + 1e-7, 1.0], [4.0, 4.0 - 1e-7, 1.0 + 1e-12]],  # a sliver
        [[1.0, 1.0, 1.0], [2.0, 3.0, 1.5], [3.0, 5.0, 2.0]],          # collinear: zero area
        [[6.5, 1.5, 6.5], [6.5, 1.5, 6.5], [6.5, 1.5, 6.5]],         # a point
        [[2.0, 6.0, 6.0], [2.0, 6.0, 6.0], [4.0, 6.0, 6.0]],         # a segment on cell lines
    ]
    seen, keys, normals, q = check(tris, n)
    assert seen["none"] > 0, "the degenerate triangles alone leave voxels with no normal"
    assert seen["checked"] > 10


def box_mesh(lo, hi):
    """The 12 triangles of an axis-aligned box's surface."""
    lo = np.asarray(lo, float); hi = np.asarray(hi, float)
    c = np.array([[lo[0] if i & 1 == 0 else hi[0], lo[1] if i & 2 == 0 else hi[1],
                   lo[2] if i & 4 == 0 else hi[2]] for i in range(8)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return np.array([t for a, b, cc, d in quads for t in ((c[a], c[b], c[cc]), (c[a], c[cc], c[d]))])


@pytest.mark.parametrize("z0,z1", [(2.0, 3.0), (2.3, 2.8)], ids=["on-planes", "inside-a-layer"])
def test_thin_plate_one_voxel_thick_is_a_wide_slab_seen_edge_on(z0, z1):
    """A plate one voxel thick (on the cell planes, and inside one layer): a voxel holding
    both sheets gets a slab from one to the other along the plate's normal."""
    n = 8
    tris = box_mesh([1.0, 1.0, z0], [7.0, 7.0, z1])
    seen, keys, normals, q = check(tris, n)
    nrm, _, _ = contour.dequantize(normals, q)
    coords = vz.keys_to_coords(keys, n)
    width, ext = contour.slab_widths(normals, q)
    both = (coords[:, 2] == 2) & (coords[:, 0] >= 2) & (coords[:, 0] <= 5) & (coords[:, 1] >= 2) & (coords[:, 1] <= 5)
    assert both.sum() == 16
    assert (np.abs(nrm[both, 2]) == 1).all()
    assert np.allclose(width[both], z1 - z0, atol=2 / 255)
    assert (width[both] >= z1 - z0).all()


def test_broken_mesh_exact_on_a_sample_of_voxels():
    """The bunny with a third of its triangles dropped and another third flipped, at 32^3: a
    seeded sample of voxels against the exact reference."""
    mesh = engine.load_mesh(engine_models() / "bunny.stl")
    rng = np.random.default_rng(2010)
    keep = rng.random(len(mesh)) > 1 / 3
    tri = mesh.triangles[keep].copy()
    flip = rng.random(len(tri)) < 0.5
    tri[flip] = tri[flip][:, ::-1]
    broken = engine.Mesh(tri)
    n = 32
    tris = vz._grid_triangles(broken, n)
    keys, *_ = contour.voxel_slabs(tris, n)
    cells = np.sort(rng.choice(len(keys), 30, replace=False))
    seen, *_ = check(tris, n, cells)
    assert seen["checked"] == 30


def engine_models():
    import pathlib
    return pathlib.Path(engine.__file__).resolve().parents[1] / "models"


def test_sampled_mesh_points_lie_in_their_voxels_slabs():
    """Independent of the vertex enumeration: exact rational points of every triangle (a
    barycentric lattice, vertices and edges included), each checked in every closed box that
    holds it."""
    n = 8
    rng = np.random.default_rng(5)
    tris = np.concatenate([rng.uniform(0, 8, (4, 3, 3)), box_mesh([1, 1, 2.3], [7, 7, 2.8])[:4],
                           np.array([[[0.0, 0.0, 8.0], [8.0, 0.0, 8.0], [0.0, 8.0, 8.0]]])])
    keys, normals, q, fl = contour.voxel_slabs(tris, n)
    nrm, lo, hi = contour.dequantize(normals, q)
    index = {int(k): i for i, k in enumerate(keys)}
    k = 10
    checked = 0
    for tri in tris:
        P = [[F(v) for v in p] for p in tri]
        for i in range(k + 1):
            for j in range(k + 1 - i):
                w = (Fraction(i, k), Fraction(j, k), Fraction(k - i - j, k))
                x = [w[0] * P[0][a] + w[1] * P[1][a] + w[2] * P[2][a] for a in range(3)]
                ranges = []
                for a in range(3):
                    f = math.floor(x[a])  # exact (Fraction.__floor__)
                    cs = {f - 1, f} if Fraction(f) == x[a] else {f}
                    ranges.append([c for c in cs if 0 <= c < n])
                for c0 in ranges[0]:
                    for c1 in ranges[1]:
                        for c2 in ranges[2]:
                            g = index[(c0 * n + c1) * n + c2]  # a KeyError: a mesh point in no voxel
                            fx = sum(F(nrm[g, a]) * (x[a] - (c0, c1, c2)[a]) for a in range(3))
                            assert lo[g] == -np.inf or F(lo[g]) <= fx, ((c0, c1, c2), lo[g], float(fx))
                            assert hi[g] == np.inf or F(hi[g]) >= fx, ((c0, c1, c2), hi[g], float(fx))
                            checked += 1
    assert checked > 500


def test_voxelize_contours_same_voxels_and_normals_saved_and_loaded(tmp_path):
    mesh = engine.load_mesh(engine_models() / "teapot.stl")
    n = 16
    plain = engine.voxelize(mesh, n)
    grid = engine.voxelize(mesh, n, contours=True)
    assert plain.contours is None
    assert np.array_equal(grid.coords, plain.coords) and np.array_equal(grid.normals, plain.normals)
    _, _, q, _ = contour.voxel_slabs(vz._grid_triangles(mesh, n), n)
    assert np.array_equal(grid.contours, q)
    assert grid.nbytes == plain.nbytes + contour.BYTES_PER_VOXEL * len(grid)
    buf = io.BytesIO()
    grid.save(buf)
    buf.seek(0)
    back = engine.VoxelGrid.load(buf)
    assert np.array_equal(back.contours, grid.contours) and np.array_equal(back.coords, grid.coords)
    # beside the kept triangle pairs (coarsen's): both kept, saved and loaded
    both = engine.voxelize(mesh, n, keep_pairs=True, contours=True)
    assert np.array_equal(both.contours, q) and both.pairs is not None
    assert both.nbytes == plain.nbytes + both.pairs.nbytes + contour.BYTES_PER_VOXEL * len(grid)
    f = io.BytesIO()
    both.save(f)
    f.seek(0)
    back = engine.VoxelGrid.load(f)
    assert np.array_equal(back.contours, q) and np.array_equal(back.pairs.tri_ids, both.pairs.tri_ids)
    # a file without the key (saved before contours, or by a grid without) loads without them
    old = io.BytesIO()
    plain.save(old)
    old.seek(0)
    with np.load(old) as z:
        assert contour.NPZ_KEY not in z.files
    old.seek(0)
    assert engine.VoxelGrid.load(old).contours is None
    # damaged contours are refused
    for bad in (grid.contours[:-1], grid.contours.astype(np.int16), grid.contours[:, ::-1].copy()):
        f = io.BytesIO()
        np.savez(f, coords=grid.coords, normals=grid.normals, resolution=n, origin=grid.origin,
                 voxel_size=grid.voxel_size, voxelize_seconds=0.0, **{contour.NPZ_KEY: bad})
        f.seek(0)
        with pytest.raises(GridError):
            engine.VoxelGrid.load(f)


def test_grid_keeps_contours_with_their_cells():
    """An unsorted grid sorts its contours with its cells."""
    coords = np.array([[3, 0, 0], [0, 1, 0], [0, 0, 2]])
    c = np.array([[1, 2], [3, 4], [5, 6]], np.uint8)
    g = engine.VoxelGrid(coords, 4, contours=c)
    assert np.array_equal(g.coords, coords[[2, 1, 0]]) and np.array_equal(g.contours, c[[2, 1, 0]])
    with pytest.raises(GridError):
        engine.VoxelGrid(coords, 4, contours=c[:2])


def test_contours_from_pairs_validates():
    tris = np.array([[[0.2, 0.3, 0.5], [3.7, 0.4, 0.6], [0.3, 3.5, 2.5]]])
    t, keys, starts, order, tri_ids, normals, _, _ = vz.voxel_pairs(tris, 4)
    good = contour.contours_from_pairs(t, 4, keys, starts, order, tri_ids, normals)
    assert np.array_equal(good, contour.voxel_slabs(tris, 4)[2])
    bad = [dict(tris=tris[:, :2]), dict(keys=keys + 64), dict(starts=starts[:-1]),
           dict(order=order[:-1]), dict(tri_ids=tri_ids + 1), dict(normals=normals[:-1])]
    for b in bad:
        args = dict(tris=t, resolution=4, keys=keys, starts=starts, order=order, tri_ids=tri_ids,
                    normals=normals)
        args.update(b)
        with pytest.raises(GridError):
            contour.contours_from_pairs(**args)


def test_quantization_rounds_outward_at_level_boundaries():
    """The quantizer's outward rounding checked against :func:`contour.slab`'s own float
    operations: an offset one ulp inside a level's dequantized value (where the division in
    floor/ceil can round onto that level) still gets a slab that holds it; and no wider than
    the level below / above."""
    rng = np.random.default_rng(255)
    v = rng.normal(size=(64, 3))
    codes = encode(v)
    boundary = 0
    # the levels as uint8, a contour's type: slab's signature in every kernel that calls it
    # (int levels would compile slab and levels again for this test alone)
    open_lo, open_hi = np.uint8(0), np.uint8(255)
    for code in codes:
        for q in map(np.uint8, range(1, contour.LEVELS)):
            at = contour.slab(code, q, q)[3]
            for lo in (np.nextafter(at, -np.inf), at, np.nextafter(at, np.inf)):
                qlo, qhi = contour._quantize(*contour.slab(code, open_lo, open_hi)[:3], lo, lo)
                s = contour.slab(code, np.uint8(qlo), np.uint8(qhi))
                assert s[3] <= lo <= s[4], (code, q, lo, qlo, qhi, s)
                assert qlo >= q - 1 and qhi <= q + 1
                boundary += int(qlo == q - 1 and lo < at)
    assert boundary > 0
    # nothing to bound (no point of a triangle kept, or no normal): the whole box
    nx, ny, nz = contour.slab(codes[0], open_lo, open_hi)[:3]
    assert contour._quantize(nx, ny, nz, np.inf, -np.inf) == (0, 255)
    assert contour._quantize(0.0, 0.0, 0.0, 0.25, 0.5) == (0, 255)
