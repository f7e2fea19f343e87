"""The voxelizer against a brute-force 13-axis SAT over every cell."""
import functools
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, strategies as st

import engine
from engine.voxelize import voxelize_triangles
from hitcheck import assert_hits_equal
from voxref import first_hits, sat_voxelize


def cells(keys, n):
    from engine.voxelize import keys_to_coords
    return {tuple(c) for c in keys_to_coords(keys, n).tolist()}


def as_set(a):
    return {tuple(int(v) for v in c) for c in a}


def check_exact(tris, n):
    keys, normals = voxelize_triangles(np.asarray(tris, float), n)
    sure, maybe = sat_voxelize(tris, n)
    got = cells(keys, n)
    assert got == as_set(sure), (len(got), len(sure), sorted(got ^ as_set(sure))[:5])
    assert len(normals) == len(keys)


def test_triangle_in_a_cell_plane_marks_both_layers():
    """A triangle lying exactly on the plane z = 4 touches the closed cells of z = 3 and z = 4."""
    n = 8
    tri = [[[1, 1, 4], [6, 1, 4], [1, 6, 4]]]
    keys, _ = voxelize_triangles(np.asarray(tri, float), n)
    got = cells(keys, n)
    assert {c[2] for c in got} == {3, 4}
    check_exact(tri, n)


def test_axis_aligned_faces_on_grid_boundary():
    """Faces on the planes 0 and N: cells N-1 and 0 are set, nothing outside the grid."""
    n = 4
    tris = [[[0, 0, 0], [4, 0, 0], [0, 4, 0]], [[4, 4, 4], [0, 4, 4], [4, 0, 4]],
            [[4, 0, 0], [4, 4, 0], [4, 0, 4]]]
    check_exact(tris, n)


def test_slivers_and_degenerate_triangles():
    """Zero-area triangles (segments, points) still mark the cells they touch."""
    n = 8
    tris = [
        [[0.5, 0.5, 0.5], [7.5, 6.5, 5.5], [4.0, 3.5, 3.0]],      # collinear: a segment
        [[2.25, 2.25, 2.25], [2.25, 2.25, 2.25], [2.25, 2.25, 2.25]],  # a point
        [[1.0, 1.0, 1.0], [7.0, 1.0, 1.0], [7.0, 1.0, 1.0]],      # segment along an edge line
        [[0.125, 7.875, 0.5], [7.875, 0.125, 0.5], [4.0, 4.0, 0.5000001]],  # thin sliver
    ]
    check_exact(tris[:3], n)
    keys, _ = voxelize_triangles(np.asarray(tris[3:], float), n)
    sure, maybe = sat_voxelize(tris[3:], n, margin=1e-9)
    got = cells(keys, n)
    assert as_set(sure) <= got <= as_set(maybe)


dyadic = st.integers(0, 64).map(lambda v: v / 8.0)


@given(st.lists(st.tuples(*[dyadic] * 9), min_size=1, max_size=4), st.sampled_from([4, 8]))
def test_property_dyadic_triangles_exact(raw, n):
    """Coordinates on a 1/8 lattice make every float operation exact: sets must be equal."""
    tris = np.array(raw, dtype=float).reshape(-1, 3, 3) * (n / 8.0)
    check_exact(tris, n)


@given(st.integers(0, 2**31), st.sampled_from([4, 8, 16]))
def test_property_random_triangles_conservative(seed, n):
    """Arbitrary floats: every cell the SAT finds beyond rounding is set, none far away is."""
    rng = np.random.default_rng(seed)
    tris = rng.uniform(-1, n + 1, (3, 3, 3))
    if rng.random() < 0.3:
        tris[:, :, rng.integers(3)] = np.round(tris[:, :, 0])  # flat on a cell plane
    keys, _ = voxelize_triangles(tris, n)
    sure, maybe = sat_voxelize(tris, n, margin=1e-9)
    got = cells(keys, n)
    assert as_set(sure) <= got, sorted(as_set(sure) - got)[:5]
    assert got <= as_set(maybe), sorted(got - as_set(maybe))[:5]


@pytest.mark.parametrize("name,n", [("Spider_binary.stl", 16), ("sphereWithHole.stl", 16),
                                    ("teapot.stl", 32), ("octagonal_pocket.stl", 16)])
def test_real_meshes_match_reference(data_dir, models_dir, name, n):
    path = data_dir / name if (data_dir / name).exists() else models_dir / name
    mesh = engine.load_mesh(path)
    grid = engine.voxelize(mesh, n)
    scale = n / float((mesh.bounds[1] - mesh.bounds[0]).max())
    tris = (mesh.triangles - mesh.bounds[0]) * scale
    sure, maybe = sat_voxelize(tris, n, margin=1e-9)
    got = as_set(grid.coords)
    assert as_set(sure) <= got <= as_set(maybe)
    assert len(got) == len(grid)


def test_flat_mesh_and_grid_mapping():
    tri = np.array([[[0, 0, 0], [2, 0, 0], [0, 2, 0]]], float)
    mesh = engine.Mesh(tri)
    grid = engine.voxelize(mesh, 8)
    assert grid.voxel_size == 0.25 and grid.origin.tolist() == [0, 0, 0]
    assert set(grid.coords[:, 2].tolist()) == {0}
    # closed cells [i,i+1]x[j,j+1] meet x,y >= 0, x+y <= 8 iff i+j <= 8 (i, j < 8): 45 - 2
    assert len(grid) == 43
    n = np.abs(grid.normals)
    np.testing.assert_allclose(n[:, 2], 1.0, atol=1e-6)


def test_thin_wall_normals_do_not_cancel():
    """Two coincident faces with opposite windings: the voxel's normal must survive."""
    a = [[0.2, 0.2, 0.5], [3.8, 0.2, 0.5], [0.2, 3.8, 0.5]]
    b = [a[0], a[2], a[1]]
    mesh = engine.Mesh(np.array([a, b], float))
    grid = engine.voxelize(mesh, 4)
    norms = np.linalg.norm(grid.normals, axis=1)
    np.testing.assert_allclose(norms, 1.0, atol=1e-6)


# the main diagonal (a zero-area triangle): at resolution n it spans the grid, and the closed
# cells it meets are exactly those whose coordinates differ by at most 1 (n + 6 (n - 1))
DIAGONAL = engine.Mesh(np.array([[[0, 0, 0], [1, 1, 1], [1, 1, 1]]], float))
POWERS = [2 ** e for e in range(13)]  # 1 .. 4096


def traced_peak(fn):
    """(fn(), the peak bytes NumPy and Python allocated while it ran)."""
    tracemalloc.start()
    try:
        out = fn()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@functools.cache
def diagonal_scene(n):
    grid, peak = traced_peak(lambda: engine.voxelize(DIAGONAL, n))
    rng = np.random.default_rng(n)
    c = grid.coords.astype(np.int64)
    targets = c[rng.integers(0, len(c), 24)] + rng.uniform(0, 1, (24, 3))
    o = np.concatenate([[[-1.0, -1.0, -1.0], [n + 1.0] * 3], rng.uniform(-2, n + 2, (24, 3)),
                        rng.uniform(-2, n + 2, (6, 3))])
    d = np.concatenate([[[1.0, 1.0, 1.0], [-1.0, -1.0, -1.0]], targets - o[2:26],
                        np.ones((6, 3)) + rng.choice([0.0, 1e-9, -0.25], (6, 3))])
    return grid, peak, o, d, first_hits(grid.coords, o, d, n=n)


def test_every_power_of_two_and_no_dense_allocation(variant):
    """At every resolution 1 .. 4096: the voxelizer gives the exact cells of a known shape,
    ``variant`` builds over them and agrees with the reference on its rays, and neither the
    voxelizer nor a structure that is not dense by design allocates anything near N^3:
    the peak of NumPy's allocations (tracemalloc) stays under 512 bytes a voxel + 1 MiB
    (16 MiB at 4096, where N^3 / 8 is 8 GiB). The dense array is built up to 512 only and
    shows the measure works: its peak is at least its N^3 / 8 bytes."""
    # the kernels load first, untraced: loading them (from Numba's cache, or compiling) allocates
    # tens of MB, which a process that had not run them yet would count as the first n's peak
    variant.build(engine.voxelize(DIAGONAL, 2))
    for n in POWERS:
        grid, voxelize_peak, o, d, ref = diagonal_scene(n)
        c = grid.coords.astype(np.int64)
        assert len(grid) == n + 6 * (n - 1) and np.all(c.max(axis=1) - c.min(axis=1) <= 1)
        bound = 512 * len(grid) + 2**20
        assert voxelize_peak <= bound, (n, voxelize_peak)
        est = engine.estimate_bytes(grid, variant.kind, **variant.options)
        dense = n >= 64 and est >= n ** 3 // 8
        if dense and n > 512:
            continue
        s, peak = traced_peak(lambda: variant.build(grid))
        assert_hits_equal(s, engine.cast_grid(s, o, d), ref, o, d, f"n={n}:")  # grid space
        if dense:
            assert peak >= n ** 3 // 8, (n, peak)
        else:
            assert peak <= bound, (n, peak, bound)


def test_bad_resolution():
    mesh = engine.Mesh(np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], float))
    for bad in [0, 3, 100, 8192, -4, 2.5, "64"]:
        with pytest.raises(engine.GridError):
            engine.voxelize(mesh, bad)
