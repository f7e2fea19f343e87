"""engine.cast against the brute-force slab reference, for every structure.

The central invariant: array, octree, k3tree (k = 2 and 4) return the same t and voxel
for every ray, and that answer is the reference's.
"""
import itertools

import numpy as np
import pytest
from hypothesis import given, strategies as st

import engine
from voxref import first_hits

KINDS = [("array", {}), ("octree", {}), ("k3tree", {"k": 2}), ("k3tree", {"k": 4})]


def structures(grid):
    return [engine.build(grid, kind, **opts) for kind, opts in KINDS]


def check_all(grid, origins, directions, **kw):
    origins = np.asarray(origins, float).reshape(-1, 3)
    directions = np.asarray(directions, float).reshape(-1, 3)
    ref_t, ref_v = first_hits(grid.coords, origins, directions, **kw)
    for s in structures(grid):
        if kw:
            from engine.cast import cast_grid_rays
            h = cast_grid_rays(s, np.ascontiguousarray(origins), np.ascontiguousarray(directions),
                               exclusive=kw.get("exclusive", False), tmax=kw.get("tmax"))
        else:
            h = engine.cast(s, origins, directions)
        bad = np.flatnonzero((h.t != ref_t) | np.any(h.voxel != ref_v, axis=1))
        assert bad.size == 0, (
            f"{s.kind} k={getattr(s, 'k', '-')}: ray {bad[0]} o={origins[bad[0]].tolist()} "
            f"d={directions[bad[0]].tolist()} got t={h.t[bad[0]]} v={h.voxel[bad[0]].tolist()} "
            f"want t={ref_t[bad[0]]} v={ref_v[bad[0]].tolist()}")
        miss = ~np.isfinite(h.t)
        assert np.all(h.voxel[miss] == -1)
        assert np.all(h.t[~miss] >= 0)


def random_grid(rng, n, fill):
    cells = np.argwhere(rng.random((n, n, n)) < fill)
    return engine.VoxelGrid.from_coords(cells, n)


@pytest.mark.parametrize("n", [1, 2, 4, 8, 16])
@pytest.mark.parametrize("fill", [0.02, 0.2, 0.6])
def test_random_rays_match_reference(n, fill):
    rng = np.random.default_rng(n * 100 + int(fill * 100))
    grid = random_grid(rng, n, fill)
    m = 300
    o = rng.uniform(-3, n + 3, (m, 3))
    d = rng.normal(size=(m, 3))
    check_all(grid, o, d)


def lattice_values(n):
    return [-1.0, 0.0, 0.5, 1.0, n / 2, n - 0.5, float(n), n + 1.0]


def test_axis_aligned_and_plane_rays():
    """Rays along axes, in cell planes, with zero and -0.0 components."""
    rng = np.random.default_rng(7)
    n = 8
    grid = random_grid(rng, n, 0.15)
    origins, dirs = [], []
    vals = lattice_values(n)
    comps = [1.0, -1.0, 0.0, -0.0]
    for ox, oy, oz in itertools.product(vals, repeat=3):
        for d in itertools.product(comps, repeat=3):
            if not any(d):
                continue
            origins.append((ox, oy, oz))
            dirs.append(d)
    check_all(grid, origins, dirs)


def test_diagonal_rays_through_edges_and_corners():
    """Rays whose crossings tie exactly: through cell edges and corners, mixed signs."""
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
    check_all(grid, origins, dirs)


def test_origin_inside_occupied_cell_is_t_zero():
    grid = engine.VoxelGrid.from_coords([[2, 3, 4]], 8)
    for s in structures(grid):
        h = engine.cast(s, [[2.5, 3.5, 4.5], [2.0, 3.0, 4.0], [2.0, 3.0, 4.0]],
                        [[1, 0, 0], [-1, -1, -1], [0, 0, -1]])
        assert h.t.tolist() == [0.0, 0.0, 0.0]
        assert h.voxel.tolist() == [[2, 3, 4]] * 3


def test_half_open_cells_upper_plane_is_outside():
    """A ray lying in the plane x = N is outside the grid; in x = 0 it is inside."""
    n = 4
    grid = engine.VoxelGrid.from_coords([[n - 1, 0, 0], [0, 0, 0]], n)
    for s in structures(grid):
        h = engine.cast(s, [[n, 0.5, -1.0], [0.0, 0.5, -1.0], [n - 1, 0.5, -1]],
                        [[0, 0, 1], [0, 0, 1], [0, 0, 1]])
        assert not np.isfinite(h.t[0])
        assert h.voxel[1].tolist() == [0, 0, 0] and h.t[1] == 1.0
        assert h.voxel[2].tolist() == [n - 1, 0, 0]


def test_grazing_and_missing_rays():
    n = 4
    grid = engine.VoxelGrid.from_coords(np.argwhere(np.ones((n, n, n))), n)
    o = [[-1, -1, 0.5], [-1, 5, 0.5], [-1, -1e-300, 0.5], [5, 5, 5], [-1, 0, 0]]
    d = [[1, 1, 0], [1, 1, 0], [1, 0, 0], [1, 1, 1], [1, 0, 0]]
    check_all(grid, o, d)


def test_non_unit_directions_scale_t():
    grid = engine.VoxelGrid.from_coords([[5, 0, 0]], 8)
    for s in structures(grid):
        h = engine.cast(s, [[0.5, 0.5, 0.5]] * 3, [[1, 0, 0], [2, 0, 0], [1e-3, 0, 0]])
        np.testing.assert_allclose(h.t, [4.5, 2.25, 4500.0])
        check_all(grid, [[0.5, 0.5, 0.5]] * 3, [[1, 0, 0], [2, 0, 0], [1e-3, 0, 0]])


def test_extreme_magnitudes():
    """Huge and tiny direction components and far origins: exact and finite, no hang."""
    rng = np.random.default_rng(3)
    grid = random_grid(rng, 8, 0.3)
    o = [[-1e12, 4.2, 3.3], [4.5, 4.5, 1e15], [4.1, 3.3, 2.2], [4.1, 3.3, 2.2], [-5, 4, 4]]
    d = [[1, 1e-12, 0], [0, 1e-9, -1], [1e-300, 1e-301, 1e-302], [1e300, -1e299, 5e299],
         [1, 5e-324, 0]]
    check_all(grid, o, d)


def test_huge_grid_4096():
    cells = [[0, 0, 0], [4095, 4095, 4095], [2048, 100, 3000], [4095, 0, 17]]
    grid = engine.VoxelGrid.from_coords(cells, 4096)
    rng = np.random.default_rng(5)
    o = np.concatenate([rng.uniform(-10, 4106, (20, 3)),
                        np.array([[-1.0, 0.5, 0.5], [5000, 4095.5, 4095.5], [2048.5, 100.5, -3]])])
    targets = np.array(cells, float) + rng.uniform(0, 1, (4, 3))
    d = np.concatenate([targets[rng.integers(0, 4, 20)] - o[:20],
                        np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 0, 1.0]])])
    check_all(grid, o, d)
    for s in structures(grid):
        h = engine.cast(s, o, d)
        assert np.isfinite(h.t).sum() >= 20


def test_secondary_rays_exclusive_start_and_tmax():
    rng = np.random.default_rng(9)
    grid = random_grid(rng, 8, 0.25)
    o = np.floor(rng.uniform(0, 9, (200, 3)))
    d = rng.choice([-1.0, 0.0, 1.0, 0.5], (200, 3))
    d[~d.any(axis=1)] = [1.0, 0.0, 0.0]
    check_all(grid, o, d, exclusive=True, tmax=3.0)
    check_all(grid, o, d, exclusive=True)


def test_empty_grid_misses():
    grid = engine.VoxelGrid.from_coords(np.zeros((0, 3), int), 8)
    for s in structures(grid):
        h = engine.cast(s, [[-1, 4, 4]], [[1, 0, 0]])
        assert not np.isfinite(h.t[0]) and h.voxel[0].tolist() == [-1, -1, -1]


@pytest.mark.parametrize("bad,what", [
    ([[0, 0, 0]], "all-zero direction"), ([[np.nan, 1, 0]], "NaN or infinite direction"),
    ([[np.inf, 1, 0]], "NaN or infinite direction")])
def test_bad_directions_name_the_ray(bad, what):
    grid = engine.VoxelGrid.from_coords([[1, 1, 1]], 4)
    s = engine.build(grid, "octree")
    with pytest.raises(engine.RayError, match=f"ray 1 has an? {what}"):
        engine.cast(s, [[0, 0, 0], [0, 0, 0]], [[1, 0, 0]] + bad)
    with pytest.raises(ValueError, match="ray 0 has a NaN or infinite origin"):
        engine.cast(s, [[np.nan, 0, 0]], [[1, 0, 0]])


coord = st.one_of(st.integers(-2, 10).map(float), st.floats(-2, 10, allow_nan=False),
                  st.sampled_from([0.0, 4.0, 8.0, 0.5, 7.999999999999999]))
comp = st.one_of(st.sampled_from([0.0, -0.0, 1.0, -1.0, 0.5, -2.0, 1e-9]),
                 st.floats(-3, 3, allow_nan=False))


@given(seed=st.integers(0, 2**31), n=st.sampled_from([2, 4, 8]),
       fill=st.floats(0.0, 0.7), rays=st.lists(st.tuples(coord, coord, coord, comp, comp, comp),
                                              min_size=1, max_size=25))
def test_property_structures_equal_reference(seed, n, fill, rays):
    rng = np.random.default_rng(seed)
    grid = random_grid(rng, n, fill)
    r = np.array(rays, dtype=float)
    o, d = r[:, :3], r[:, 3:]
    d[~d.any(axis=1)] = [0.0, 0.0, 1.0]
    check_all(grid, o, d)
