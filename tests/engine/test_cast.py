"""engine.cast against the brute-force slab reference, for every registered structure.

The central invariant: every structure (``variant``: each of ``engine.variants()``, the
tests' toy included) returns, for every ray, the reference's t, voxel and entry face,
and an attribute naming that voxel's normal. References of fixed scenes are computed
once and shared by the variants.
"""
import functools
import itertools

import numpy as np
import pytest
from hypothesis import given, strategies as st

import engine
from hitcheck import assert_hits_equal, cast, check, grid_with_normals, random_grid, reference


@functools.cache
def random_scene(n, fill):
    rng = np.random.default_rng(n * 100 + int(fill * 100))
    grid = random_grid(rng, n, fill)
    m = 300
    o = rng.uniform(-3, n + 3, (m, 3))
    d = rng.normal(size=(m, 3))
    return grid, o, d, reference(grid, o, d)


@pytest.mark.parametrize("n", [1, 2, 4, 8, 16])
@pytest.mark.parametrize("fill", [0.02, 0.2, 0.6])
def test_random_rays_match_reference(variant, n, fill):
    check(variant, *random_scene(n, fill))


def lattice_values(n):
    return [-1.0, 0.0, 0.5, 1.0, n / 2, n - 0.5, float(n), n + 1.0]


@functools.cache
def plane_scene():
    rng = np.random.default_rng(7)
    n = 8
    grid = random_grid(rng, n, 0.15)
    origins, dirs = [], []
    comps = [1.0, -1.0, 0.0, -0.0]
    for o in itertools.product(lattice_values(n), repeat=3):
        for d in itertools.product(comps, repeat=3):
            if any(d):
                origins.append(o)
                dirs.append(d)
    return grid, origins, dirs, reference(grid, origins, dirs)


def test_axis_aligned_and_plane_rays(variant):
    """Rays along axes, in cell planes, with zero and -0.0 components."""
    check(variant, *plane_scene())


@functools.cache
def diagonal_scene():
    rng = np.random.default_rng(11)
    n = 8
    grid = random_grid(rng, n, 0.2)
    origins, dirs = [], []
    vals = lattice_values(n) + [2.0, 3.0, 4.5]
    comps = [1.0, -1.0, 2.0, -2.0, 0.0, 0.5]
    for o in itertools.product(vals, repeat=3):
        for d in itertools.product(comps, repeat=3):
            if any(d) and rng.random() < 0.08:
                origins.append(o)
                dirs.append(d)
    return grid, origins, dirs, reference(grid, origins, dirs)


def test_diagonal_rays_through_edges_and_corners(variant):
    """Rays whose crossings tie exactly: through cell edges and corners, mixed signs."""
    check(variant, *diagonal_scene())


def test_origin_inside_occupied_cell_is_t_zero(variant):
    grid = engine.VoxelGrid.from_coords([[2, 3, 4]], 8)
    s = variant.build(grid)
    h = engine.cast(s, [[2.5, 3.5, 4.5], [2.0, 3.0, 4.0], [2.0, 3.0, 4.0]],
                    [[1, 0, 0], [-1, -1, -1], [0, 0, -1]])
    assert h.t.tolist() == [0.0, 0.0, 0.0]
    assert h.voxel.tolist() == [[2, 3, 4]] * 3
    assert h.face.tolist() == [-1, -1, -1]


def test_half_open_cells_upper_plane_is_outside(variant):
    """A ray lying in the plane x = N is outside the grid; in x = 0 it is inside."""
    n = 4
    grid = engine.VoxelGrid.from_coords([[n - 1, 0, 0], [0, 0, 0]], n)
    s = variant.build(grid)
    h = engine.cast(s, [[n, 0.5, -1.0], [0.0, 0.5, -1.0], [n - 1, 0.5, -1]],
                    [[0, 0, 1], [0, 0, 1], [0, 0, 1]])
    assert not np.isfinite(h.t[0])
    assert h.voxel[1].tolist() == [0, 0, 0] and h.t[1] == 1.0 and h.face[1] == 2
    assert h.voxel[2].tolist() == [n - 1, 0, 0]


def test_grazing_and_missing_rays(variant):
    n = 4
    grid = grid_with_normals(np.argwhere(np.ones((n, n, n))), n)
    o = [[-1, -1, 0.5], [-1, 5, 0.5], [-1, -1e-300, 0.5], [5, 5, 5], [-1, 0, 0]]
    d = [[1, 1, 0], [1, 1, 0], [1, 0, 0], [1, 1, 1], [1, 0, 0]]
    check(variant, grid, o, d)


def test_non_unit_directions_scale_t(variant):
    grid = engine.VoxelGrid.from_coords([[5, 0, 0]], 8)
    o, d = [[0.5, 0.5, 0.5]] * 3, [[1, 0, 0], [2, 0, 0], [1e-3, 0, 0]]
    _, h = check(variant, grid, o, d)
    np.testing.assert_allclose(h.t, [4.5, 2.25, 4500.0])


def test_extreme_magnitudes(variant):
    """Huge and tiny direction components and far origins: exact and finite, no hang."""
    rng = np.random.default_rng(3)
    grid = random_grid(rng, 8, 0.3)
    o = [[-1e12, 4.2, 3.3], [4.5, 4.5, 1e15], [4.1, 3.3, 2.2], [4.1, 3.3, 2.2], [-5, 4, 4]]
    d = [[1, 1e-12, 0], [0, 1e-9, -1], [1e-300, 1e-301, 1e-302], [1e300, -1e299, 5e299],
         [1, 5e-324, 0]]
    check(variant, grid, o, d)


@functools.cache
def huge_scene():
    cells = [[0, 0, 0], [4095, 4095, 4095], [2048, 100, 3000], [4095, 0, 17]]
    grid = grid_with_normals(cells, 4096)
    rng = np.random.default_rng(5)
    o = np.concatenate([rng.uniform(-10, 4106, (20, 3)),
                        np.array([[-1.0, 0.5, 0.5], [5000, 4095.5, 4095.5], [2048.5, 100.5, -3]])])
    targets = np.array(cells, float) + rng.uniform(0, 1, (4, 3))
    d = np.concatenate([targets[rng.integers(0, 4, 20)] - o[:20],
                        np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 1.0]])])
    return grid, o, d, reference(grid, o, d)


def test_huge_grid_4096(variant):
    _, h = check(variant, *huge_scene())
    assert np.isfinite(h.t).sum() >= 20


@functools.cache
def secondary_scene():
    rng = np.random.default_rng(9)
    grid = random_grid(rng, 8, 0.25)
    o = np.floor(rng.uniform(0, 9, (200, 3)))
    d = rng.choice([-1.0, 0.0, 1.0, 0.5], (200, 3))
    d[~d.any(axis=1)] = [1.0, 0.0, 0.0]
    return grid, o, d


@pytest.mark.parametrize("tmax", [3.0, None])
def test_secondary_rays_exclusive_start_and_tmax(variant, tmax):
    grid, o, d = secondary_scene()
    check(variant, grid, o, d, exclusive=True, tmax=tmax)


def test_empty_grid_misses(variant):
    grid = engine.VoxelGrid.from_coords(np.zeros((0, 3), int), 8)
    h = engine.cast(variant.build(grid), [[-1, 4, 4]], [[1, 0, 0]])
    assert not np.isfinite(h.t[0]) and h.voxel[0].tolist() == [-1, -1, -1]


@pytest.mark.parametrize("cell,n,o,d,t,face", [
    # grid entry through an edge: x enters through its bottom plane, z through its top one at
    # t = 1; the ray is inside only after t, having crossed z last
    ([0, 2, 7], 8, (-1.0, 2.5, 9.0), (1.0, 0.0, -1.0), 1.0, 2),
    # grid entry at t = 0 from the top face y = n (x and z already inside)
    ([4, 7, 4], 8, (4.5, 8.0, 4.5), (0.25, -1.0, 0.0), 0.0, 1),
    # all three planes at once, moving up: x wins the tie, for a tree too, whose empty node
    # [0, 2)^3 is left through z while x and y cross the cells' planes inside it
    ([1, 1, 2], 8, (-1.0, -1.0, 0.0), (1.0, 1.0, 1.0), 2.0, 0),
    # mixed signs at a corner: at t = 2 z moves up into the cell while x is leaving it
    ([23, 25, 18], 32, (25.0, 25.0, 17.0), (-1.0, 0.0, 0.5), 2.0, 2),
    # ... and the cell just after: entered through x, z having moved at the same instant
    ([22, 25, 18], 32, (25.0, 25.0, 17.0), (-1.0, 0.0, 0.5), 2.0, 0),
])
def test_entry_face_on_tied_crossings(variant, cell, n, o, d, t, face):
    """The face a hit reports is the plane the ray crossed last into the voxel, the same for
    every structure (the normal and the secondary rays' launch plane come from it)."""
    grid = grid_with_normals([cell], n)
    s, h = check(variant, grid, [o], [d])
    assert (h.t[0], h.voxel[0].tolist(), h.face[0]) == (t, cell, face)


@pytest.mark.parametrize("bad,what", [
    ([[0, 0, 0]], "all-zero direction"), ([[np.nan, 1, 0]], "NaN or infinite direction"),
    ([[np.inf, 1, 0]], "NaN or infinite direction"),
    ([[5e-324, 0, -1e-310]], "direction too small to trace")])
def test_bad_directions_name_the_ray(bad, what):
    grid = engine.VoxelGrid.from_coords([[1, 1, 1]], 4)
    s = engine.build(grid, "octree")
    with pytest.raises(engine.RayError, match=f"ray 1 has an? {what}"):
        engine.cast(s, [[0, 0, 0], [0, 0, 0]], [[1, 0, 0]] + bad)
    with pytest.raises(ValueError, match="ray 0 has a NaN or infinite origin"):
        engine.cast(s, [[np.nan, 0, 0]], [[1, 0, 0]])


# -- every adversarial ray family on grids of 32 to 512 (trees of 5 to 9 levels, k = 4: 3 to 5)

def _no_zero_rows(d):
    """Directions engine.cast accepts: some component of magnitude 2**-1022 or more."""
    d[np.abs(d).max(axis=1) < 2.0**-1022] = [0.0, 0.0, 1.0]
    return d


def adversarial_families(n, occ, rng, k=200):
    """name -> (origins, directions, cast options) of rays built to hit the ties of the
    exact DDA: on cell planes, along edges, through corners, grazing, from inside occupied
    cells and from the grid's faces, with huge, tiny and zero direction components."""
    pick = lambda: occ[rng.integers(0, len(occ), k)].astype(np.float64)  # noqa: E731
    axis = lambda: rng.integers(0, 3, k)  # noqa: E731
    rows = np.arange(k)
    fam = {}

    # in a cell plane: one coordinate on a face plane of an occupied cell, direction 0 on it
    p = pick() + rng.uniform(0, 1, (k, 3))
    a = axis()
    p[rows, a] = np.floor(p[rows, a]) + rng.integers(0, 2, k)
    d = rng.normal(size=(k, 3))
    d[rows, a] = rng.choice([0.0, -0.0], k)
    fam["cell planes"] = (p - d * rng.uniform(0.5, 2 * n, (k, 1)), _no_zero_rows(d), {})

    # along an edge: two coordinates on planes, moving along the third axis only
    p = pick() + rng.integers(0, 2, (k, 3))
    a = axis()
    p[rows, a] = rng.choice([-1.5, 0.0, n / 2 + 0.25, float(n), n + 1.5], k)
    d = np.zeros((k, 3))
    d[rows, a] = rng.choice([1.0, -1.0, 3.75, -1e-3], k)
    fam["along edges"] = (p, d, {})

    # through corners: integer corners reached exactly (dyadic steps from a corner)
    corner = pick() + rng.integers(0, 2, (k, 3))
    d = rng.choice([-2.0, -1.0, -0.5, 0.5, 1.0, 2.0, 0.0], (k, 3))
    d = _no_zero_rows(d)
    fam["through corners"] = (corner - d * rng.integers(1, n, (k, 1)), d, {})

    # grazing: nearly parallel to an occupied cell's face, on it or a hair off it
    p = pick() + rng.uniform(0, 1, (k, 3))
    a = axis()
    p[rows, a] = np.floor(p[rows, a]) + rng.integers(0, 2, k) + rng.choice([0.0, 1e-12, -1e-12], k)
    d = rng.normal(size=(k, 3))
    d[rows, a] = rng.choice([1e-9, -1e-9, 1e-15, -1e-15, 0.0], k)
    fam["grazing"] = (p - d * rng.uniform(0.5, 2 * n, (k, 1)), _no_zero_rows(d), {})

    # origins inside occupied cells (their lower corner included), plain and as secondary rays
    o = pick() + rng.choice([0.0, 0.5, 0.999999, rng.uniform()], (k, 3))
    d = _no_zero_rows(rng.choice([-1.0, 0.0, 1.0, 0.3, -2.5], (k, 3)))
    fam["origins in occupied cells"] = (o, d, {})
    fam["origins in occupied cells, exclusive, tmax"] = (o, d, {"exclusive": True, "tmax": float(n) / 4})

    # origins on the grid's faces: a coordinate 0 or n, moving in, out or along the face
    o = rng.uniform(0, n, (k, 3))
    snap = rng.random((k, 3)) < 0.3
    o[snap] = np.floor(o[snap])
    a = axis()
    o[rows, a] = rng.choice([0.0, float(n)], k)
    d = rng.normal(size=(k, 3))
    d[rows, a] = rng.choice([1.0, -1.0, 0.0, 1e-300], k) * np.abs(d[rows, a])
    fam["origins on grid faces"] = (o, _no_zero_rows(d), {})

    # huge and tiny components, far origins
    tgt = pick() + rng.uniform(0, 1, (k, 3))
    d = rng.choice([1e300, -1e300, 1e-300, -5e-324, 1e-12, 1.0, -1.0, 0.0], (k, 3))
    d = _no_zero_rows(d)
    far = rng.choice([1.0, 1e6, 1e12], (k, 1))
    fam["huge and tiny components"] = (tgt - d / np.abs(d).max(axis=1, keepdims=True) * far, d, {})

    # zero components (+0.0 and -0.0) aimed at occupied cells from anywhere around the grid
    tgt = pick() + rng.uniform(0, 1, (k, 3))
    d = rng.normal(size=(k, 3))
    d[rng.random((k, 3)) < 0.45] = 0.0
    d[rng.random((k, 3)) < 0.2] = -0.0
    d = _no_zero_rows(d)
    fam["zero components"] = (tgt - d * rng.uniform(0.5, 2 * n, (k, 1)), d, {})
    return fam


@functools.cache
def adversarial_scene(n):
    rng = np.random.default_rng(1000 + n)
    parts = [rng.integers(0, n, (150, 3))]                       # sparse: empty nodes at every level
    for corner in rng.integers(0, n - 3, (4, 3)):               # solid 3^3 blocks: neighbours' ties
        parts.append(corner + np.argwhere(np.ones((3, 3, 3), bool)))
    face = rng.integers(0, n, (24, 3))                          # cells on the grid's faces
    face[np.arange(24), rng.integers(0, 3, 24)] = rng.choice([0, n - 1], 24)
    parts.append(face)
    grid = grid_with_normals(np.concatenate(parts), n, seed=n)
    fams = adversarial_families(n, grid.coords, rng)
    return grid, {name: (o, d, kw, reference(grid, o, d, **kw)) for name, (o, d, kw) in fams.items()}


@pytest.mark.parametrize("n", [32, 64, 128, 256, 512])
def test_adversarial_ray_families(variant, n):
    grid, fams = adversarial_scene(n)
    s = variant.build(grid)
    hit = 0
    for name, (o, d, kw, ref) in fams.items():
        h = cast(s, o, d, kw.get("exclusive", False), kw.get("tmax"))
        assert_hits_equal(s, h, ref, o, d, f"n={n} family {name!r}:")
        hit += int(np.isfinite(ref[0]).sum())
    assert hit > len(fams) * 50  # the families do reach occupied cells


coord = st.one_of(st.integers(-2, 10).map(float), st.floats(-2, 10, allow_nan=False),
                  st.sampled_from([0.0, 4.0, 8.0, 0.5, 7.999999999999999]))
comp = st.one_of(st.sampled_from([0.0, -0.0, 1.0, -1.0, 0.5, -2.0, 1e-9]),
                 st.floats(-3, 3, allow_nan=False))


@given(seed=st.integers(0, 2**31), n=st.sampled_from([2, 4, 8]),
       fill=st.floats(0.0, 0.7), rays=st.lists(st.tuples(coord, coord, coord, comp, comp, comp),
                                              min_size=1, max_size=25))
def test_property_structures_equal_reference(variant, seed, n, fill, rays):
    rng = np.random.default_rng(seed)
    grid = random_grid(rng, n, fill)
    r = np.array(rays, dtype=float)
    o, d = r[:, :3], r[:, 3:]
    d[~d.any(axis=1)] = [0.0, 0.0, 1.0]
    check(variant, grid, o, d)


def test_read_only_rays_are_cast_by_the_kernels_compiled_for_writeable_ones():
    """Rays a caller cannot write (a broadcast view, a frozen buffer) get the same hits as
    writeable copies and add no signature to any structure's cast kernel: a kernel compiled
    once more for an array's read-only flag is 10 s or more of cold compile in a server."""
    from engine.cast import cast_grid_rays
    from engine.structures import k3tree, octree

    rng = np.random.default_rng(41)
    grid = random_grid(rng, 16, 0.05)
    o = np.ascontiguousarray(np.broadcast_to(rng.uniform(-2, 18, (200, 3)), (200, 3)))  # a read-only view
    d = rng.normal(size=(200, 3))
    tmax = np.full(200, 30.0)
    assert not o.flags.writeable
    kernels = (octree._cast_octree, k3tree._cast_k2, k3tree._cast_k4)
    for name in ("octree", "k3tree", "k3tree-k4"):
        s = engine.variant(name).build(grid)
        want = cast_grid_rays(s, o.copy(), d.copy(), tmax=tmax.copy())
        before = [list(k.signatures) for k in kernels]
        frozen_d, frozen_t = d.copy(), tmax.copy()
        frozen_d.flags.writeable = False
        frozen_t.flags.writeable = False
        got = cast_grid_rays(s, o, frozen_d, tmax=frozen_t)
        assert [list(k.signatures) for k in kernels] == before, name
        for field in ("t", "voxel", "attribute", "face", "jumps"):
            np.testing.assert_array_equal(getattr(got, field), getattr(want, field), err_msg=f"{name} {field}")
