"""The exact speed-ups, each against the plain walk and the brute-force reference:

- a frame's coarse pass (``engine.coarse``: per-tile start/end distances, culled tiles,
  tile-ordered chunks): cameras inside the grid, inside an occupied voxel, on the grid's
  faces and on cell planes, edges and corners, looking along the axes (zero direction
  components), grazing a face, from very far, odd frame sizes, several samples a pixel,
  grids from 4 to 4096;
- the k = 4 tree's skip of an empty quarter of a node;
- the dense array's 8^3 bricks (cells on brick boundaries, grids below one brick).
"""
import functools

import numpy as np
import pytest

import engine
from engine.coarse import camera_tiles
from hitcheck import assert_hits_equal, assert_tiles_hold, grid_with_normals
from voxref import first_hits_bricked

FIELDS = ("t", "voxel", "attribute", "face")


@pytest.fixture
def always_coarse(monkeypatch):
    """The pass on every frame, however small (by default a frame with fewer than 4 pixels a
    block skips it: these tests' frames are small so that the reference stays cheap)."""
    from engine import coarse
    monkeypatch.setattr(coarse, "PIXELS_PER_BLOCK", 0)


def same_hits(a, b, what):
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f"{what}: {f}")


@functools.cache
def shell_grid(n):
    """A hollow sphere with a solid block inside and loose cells around: empty space at every
    scale, ties on the block's faces, cells on the grid's faces."""
    c = (np.indices((n, n, n)).reshape(3, -1).T + 0.5) / n - 0.5
    r = np.linalg.norm(c, axis=1)
    occ = np.abs(r - 0.35) < max(0.6 / n, 0.02)
    occ |= np.all(np.abs(c - [0.05, -0.02, 0.03]) < 0.08, axis=1)
    rng = np.random.default_rng(n)
    cells = np.concatenate([np.argwhere(occ.reshape(n, n, n)), rng.integers(0, n, (20, 3)),
                            [[0, 0, 0], [n - 1, n - 1, n - 1], [0, n - 1, n // 2]]])
    return grid_with_normals(cells, n, seed=n)


def cameras(n, w=45, h=29):
    """(name, camera) in the grid's own units (origin 0, voxel size 1)."""
    mid = n / 2
    cams = [
        ("outside, diagonal", engine.Camera((-0.7 * n, 1.3 * n, 1.9 * n), (mid, mid, mid), width=w, height=h)),
        ("far away", engine.Camera((1e6, 2e5, -3e5), (mid, mid, mid), width=w, height=h, fov=2)),
        ("inside the shell", engine.Camera((mid + 0.3, mid - 0.2, mid + 0.1 * n), (mid, mid, 0.0), width=w, height=h)),
        ("in an occupied voxel", engine.Camera((mid + 0.5, mid, mid + 0.5), (0.0, 0.0, 0.0), width=w, height=h)),
        ("on a grid face", engine.Camera((0.0, mid, mid), (n, mid + 0.25, mid), width=w, height=h, fov=100)),
        # the centre pixel's ray of an odd frame runs along +z with two zero components,
        # from a cell corner: planes, edges and corners at every step
        ("along an axis from a corner", engine.Camera((float(n // 4), float(n // 4), -3.0),
                                                      (float(n // 4), float(n // 4), 1.0), width=w, height=h)),
        ("grazing the bottom face", engine.Camera((-n, 1e-9, mid), (n, 0.0, mid), width=w, height=h, fov=40)),
    ]
    return cams


@functools.cache
def shell_reference(n):
    grid = shell_grid(n)
    return {name: first_hits_bricked(grid.coords, cam.eye[None], cam.directions(), n=n) for name, cam in cameras(n)}


@pytest.mark.parametrize("n", [4, 16, 64, 128])
def test_coarse_pass_changes_no_hit(variant, n, always_coarse):
    grid = shell_grid(n)
    s = variant.build(grid)
    for name, cam in cameras(n):
        walk = engine.cast_camera(s, cam, coarse=False)
        fast = engine.cast_camera(s, cam)
        same_hits(walk, fast, f"{variant.name} {n} {name}")
        assert (fast.jumps <= walk.jumps).all()
        if n <= 64:  # and both are the brute force's answer
            assert_hits_equal(s, fast, shell_reference(n)[name], cam.eye[None], cam.directions(), f"{name} {n}")


@pytest.mark.parametrize("size", [(8, 8), (45, 29), (160, 96)])
def test_casts_are_the_same_on_one_thread_and_on_all(variant, size, always_coarse):
    """The cast kernels share their chunks of rays out through one atomic counter
    (``cast_chunks``): whichever thread takes a chunk, and in whatever order, every ray is
    traced once with its chunk's own stack, so t, voxel, attribute, face and jumps are the
    same bit for bit on one thread and on all, with the coarse pass and without; from one
    chunk (8 x 8 pixels) to many more than the lanes that share them."""
    import numba

    s = variant.build(shell_grid(64))
    cam = engine.Camera((-40.0, 70.0, 120.0), (32.0, 32.0, 32.0), width=size[0], height=size[1])
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = [engine.cast_camera(s, cam, coarse=c) for c in (True, False)]
    finally:
        numba.set_num_threads(threads)
    for c, a in zip((True, False), one):
        b = engine.cast_camera(s, cam, coarse=c)
        same_hits(a, b, f"{variant.name} {size} coarse={c}")
        np.testing.assert_array_equal(a.jumps, b.jumps)


def test_coarse_pass_saves_work_where_it_should(always_coarse):
    grid = shell_grid(64)
    s = engine.build(grid, "octree")
    cam = engine.Camera((-40.0, 70.0, 120.0), (32.0, 32.0, 32.0), width=96, height=64)
    walk, fast = engine.cast_camera(s, cam, coarse=False), engine.cast_camera(s, cam)
    assert fast.jumps.sum() < 0.85 * walk.jumps.sum()
    missed = ~np.isfinite(walk.t)
    assert (fast.jumps[missed] == 0).mean() > 0.3  # whole tiles culled without a step


def test_coarse_pass_on_a_4096_grid_and_with_samples(always_coarse):
    n = 4096
    rng = np.random.default_rng(3)
    cells = np.concatenate([rng.integers(0, n, (400, 3)), [[0, 0, 0], [4095, 4095, 4095], [2048, 2048, 2048]]])
    grid = engine.VoxelGrid.from_coords(cells, n)
    for kind, opts in (("octree", {}), ("k3tree", {"k": 2}), ("k3tree", {"k": 4})):
        s = engine.build(grid, kind, **opts)
        cam = engine.Camera((2048.5, 2048.25, -100.0), (2048.0, 2048.0, 2048.0), width=33, height=17, fov=0.5 + 1.5)
        same_hits(engine.cast_camera(s, cam, coarse=False), engine.cast_camera(s, cam), f"{kind}{opts} 4096")
    # several primary rays a pixel: every sample keeps its tile's bounds
    s = engine.build(shell_grid(64), "k3tree")
    cam = engine.Camera((-40.0, 70.0, 120.0), (32.0, 32.0, 32.0), width=37, height=23)
    scene = engine.Scene(samples=4, lights=())
    a = engine.render(s, cam, scene=scene, coarse=False)
    b = engine.render(s, cam, scene=scene)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.depth, b.depth)
    assert b.stats["coarse"] and not a.stats["coarse"]


def test_small_frames_skip_the_pass_and_large_ones_take_the_finest_grid_that_pays():
    grid = shell_grid(128)
    s = engine.build(grid, "octree")
    eye, mid = (-200.0, 150.0, 260.0), (64.0, 64.0, 64.0)
    blocks = {side: len(s.coarse_blocks(side)[0]) for side in (128, 64, 32)}
    assert blocks[128] > blocks[64] > blocks[32]
    tiny = engine.render(s, engine.Camera(eye, mid, width=8, height=8), mode="depth")
    assert not tiny.stats["coarse"] and 4 * blocks[32] > 64  # fewer than 4 pixels a block
    big = engine.render(s, engine.Camera(eye, mid, width=640, height=480), mode="depth")
    assert big.stats["coarse"]
    walk = engine.render(s, engine.Camera(eye, mid, width=640, height=480), mode="depth", coarse=False)
    np.testing.assert_array_equal(big.depth, walk.depth)


def _slab(eye, dirs, lo, hi):
    """(entry, exit) times of unit rays eye + t d through the boxes [lo, hi): (rays, boxes)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs[:, None, :]
        a = (lo[None] - eye) * inv
        b = (hi[None] - eye) * inv
    near = np.where(np.isnan(a), -np.inf, np.minimum(a, b)).max(axis=2)
    far = np.where(np.isnan(b), np.inf, np.maximum(a, b)).min(axis=2)
    return near, far


def _tiles_and_crossings(s, cam, samples, lo, side):
    """(tmin, tfar, tile of each ray, crossing rays, crossed boxes, entries, exits) of the
    camera's coarse pass and of the boxes [lo, lo + side) its rays cross ahead of the eye."""
    order, bounds, tmin, tfar = camera_tiles(s, cam, cam.eye, 1.0, samples)[:4]
    dirs = cam.directions(1.0, samples)
    tile = np.empty(len(dirs), np.int64)
    tile[order] = np.repeat(np.arange(len(bounds) - 1), np.diff(bounds))
    t0, t1 = _slab(cam.eye, dirs, lo, lo + side)
    ray, box = np.nonzero(t1 > np.maximum(t0, 0.0) + 1e-7)
    return tmin, tfar, tile, ray, box, np.maximum(t0[ray, box], 0.0), t1[ray, box]


@pytest.mark.parametrize("samples", [1, 4])
def test_tile_bounds_hold_for_every_block_a_ray_crosses(samples, always_coarse):
    """The coarse pass's own promise, checked directly rather than through the walk (which a
    missed block could agree with by luck): every ray that crosses an occupied block lies in
    a kept tile whose start is no later than the block's entry and whose end no earlier
    than its exit. Cells apart from each other, seen from 0.55 to 3 cells from their
    centres (and from inside one, and from a cell corner) with wide views: blocks project
    large, a single corner of one bounds its image, and blocks cross the plane in front of
    the eye. Each of three mutations of the projection (a corner left out, the edges'
    crossings of that plane left out, the far bound short) fails it."""
    n = 32
    rng = np.random.default_rng(11)
    cells = rng.integers(2, n - 2, (24, 3)) // 3 * 3  # no two cells touch
    s = engine.build(grid_with_normals(cells, n, seed=5), "octree")
    blocks, shift = s.coarse_blocks(128)
    assert shift == 0  # the blocks are the cells: the test sees each one
    lo = blocks[:, :3].astype(np.float64)
    eyes, targets = [], []
    for c in cells[:20]:  # 0.55 to 3 cells from a cell's centre, looking anywhere
        offset = rng.normal(size=3)
        eyes.append(c + 0.5 + offset / np.linalg.norm(offset) * rng.uniform(0.55, 3.0))
        targets.append(eyes[-1] + rng.normal(size=3))
    eyes += [cells[0] + 0.5, cells[1].astype(np.float64)]  # inside a cell, on a cell corner
    targets += [cells[2] + 0.5, cells[3] + 0.5]
    checked = 0
    for k, (eye, target) in enumerate(zip(eyes, targets)):
        cam = engine.Camera(eye, target, width=40 + k % 3, height=30, fov=(100.0, 140.0, 160.0)[k % 3])
        tmin, tfar, tile, ray, _, enter, leave = _tiles_and_crossings(s, cam, samples, lo, 1.0)
        assert_tiles_hold(tmin, tfar, tile, ray, enter, leave, f"blocks, eye {cam.eye}, target {target}")
        checked += len(ray)
    assert checked > 2000  # ray-block crossings checked


def _refined_bounds_hold(s, cells, rng, samples, outer, side, reach):
    """(ray-cell crossings checked, crossings of the boxes [outer, outer + side) whose tile
    starts past the box's near corner) over 24 cameras 0.6 to ``reach`` cells from a cell,
    with wide views on 20 x 15 tiles; every crossing of a cell must lie in a kept tile that
    starts no later than its entry and ends no earlier than its exit."""
    lo_cells = cells.astype(np.float64)
    lo_outer = np.asarray(outer, np.float64)
    checked = 0
    tighter = 0
    for k, c in enumerate(cells[:24]):
        offset = rng.normal(size=3)
        eye = c + 0.5 + offset / np.linalg.norm(offset) * rng.uniform(0.6, reach)
        cam = engine.Camera(eye, c + 0.5 + rng.normal(size=3), width=80 + k % 3, height=60,
                            fov=(100.0, 140.0, 160.0)[k % 3])
        tmin, tfar, tile, ray, _, enter, leave = _tiles_and_crossings(s, cam, samples, lo_cells, 1.0)
        assert_tiles_hold(tmin, tfar, tile, ray, enter, leave, f"cells, eye {cam.eye}")
        checked += len(ray)
        # a tile's start against the nearest point of each outer box its rays cross
        _, _, _, oray, obox, _, _ = _tiles_and_crossings(s, cam, samples, lo_outer, side)
        near_box = np.linalg.norm(np.maximum(np.maximum(lo_outer - cam.eye, 0.0), cam.eye - lo_outer - side), axis=1)
        tighter += int((tmin[tile[oray]] > near_box[obox] + 1e-6).sum())
    return checked, tighter


# Samples and levels paired, not crossed: the samples' footprint is camera_tiles' own (checked
# at 1 and 4 on the plain blocks above), the refinement is the projection's, and each pairing
# runs both (the 2 x 2 cross cost twice the time for the same paths).
@pytest.mark.parametrize("samples, levels, reach, seed", [(4, 1, 4.0, 12), (1, 2, 6.0, 14)])
def test_tile_bounds_hold_for_every_cell_of_refined_blocks(samples, levels, reach, seed, always_coarse):
    """The same promise where blocks are 2**levels cells wide and those whose image covers
    many tiles are projected as their occupied children (``REFINE_TILES``), and at two
    levels (blocks of 4 cells, n = 512) those children as their occupied cells
    (``REFINE2_TILES``, ``occupied_blocks``'s column 4 + child). A cell per block, at a
    random cell of it, seen from 0.6 to ``reach`` cells away with wide views on 20 x 15
    tiles: every ray that crosses an occupied cell lies in a kept tile that starts no later
    than the cell's entry and ends no earlier than its exit.
    The refined bounds must also be tighter somewhere than those of the boxes of side 2
    that hold the cells (at one level the blocks, at two the children): tiles that start
    past the near corner of such a box their rays cross, which projecting those boxes whole
    (``REFINE2_TILES`` out of reach, at two levels) never gives."""
    scale = 2 ** levels
    n = 128 * scale  # blocks of ``scale`` cells: the coarse grid's 128^3
    rng = np.random.default_rng(seed)
    blocks = rng.integers(2, n // scale - 2, (30, 3)) // 4 * 4  # no two blocks touch
    cells = scale * blocks + rng.integers(0, scale, (30, 3))
    s = engine.build(grid_with_normals(cells, n, seed=5 + levels), "octree")
    coarse_blocks, shift = s.coarse_blocks(128)
    assert shift == levels and len(coarse_blocks) == len(cells)
    checked, tighter = _refined_bounds_hold(s, cells, rng, samples, cells // 2 * 2, 2.0, reach)
    assert checked > 2000  # ray-cell crossings checked
    assert tighter > 100  # rays whose tile starts past the near corner of a box of side 2 they cross


def quarter_grid(n, seed):
    """Cells each alone in its 4^3 node, in one 2^3 quarter of it: the k = 4 walk meets
    empty quarters beside occupied ones in every node it enters."""
    rng = np.random.default_rng(seed)
    nodes = rng.integers(0, n // 4, (300, 3)) * 4
    quarter = rng.integers(0, 2, (300, 3)) * 2
    inner = rng.integers(0, 2, (300, 3))
    return grid_with_normals(nodes + quarter + inner, n, seed=seed)


@pytest.mark.parametrize("n", [16, 64, 256])
def test_k4_quarter_skip_matches_the_reference(n):
    grid = quarter_grid(n, n)
    rng = np.random.default_rng(n + 1)
    o = rng.uniform(-0.5 * n, 1.5 * n, (3000, 3))
    # aim at the cells and at the quarters beside them, some along the node planes
    aim = grid.coords[rng.integers(0, len(grid), 3000)] + rng.choice([0.0, 0.5, 1.0, 2.0, 3.0, -1.0], (3000, 3))
    d = aim - o
    d[rng.random((3000, 3)) < 0.1] = 0.0
    d[np.abs(d).max(axis=1) == 0] = [1.0, 0.0, 0.0]
    ref = first_hits_bricked(grid.coords, o, d, n=n)
    k4 = engine.build(grid, "k3tree", k=4)
    assert_hits_equal(k4, engine.cast_grid(k4, o, d), ref, o, d, f"k=4 {n}")
    k2 = engine.build(grid, "k3tree")
    assert engine.cast_grid(k4, o, d).jumps.sum() <= 1.1 * engine.cast_grid(k2, o, d).jumps.sum()


@pytest.mark.parametrize("n", [1, 2, 4, 8, 16, 64])
def test_array_bricks_on_their_boundaries(n):
    """Cells on both sides of every brick plane (multiples of 8), rays along those planes and
    across them, on grids smaller than one brick too."""
    side = np.arange(n)
    edge = side[(side % 8 == 0) | (side % 8 == 7)]
    rng = np.random.default_rng(n)
    cells = np.stack(np.meshgrid(edge, edge, edge, indexing="ij"), -1).reshape(-1, 3)
    cells = cells[rng.random(len(cells)) < 0.3] if len(cells) > 8 else cells
    grid = grid_with_normals(np.concatenate([cells, rng.integers(0, n, (10, 3))]), n, seed=n)
    planes = np.arange(0, n + 1, 8, dtype=float)
    o = rng.uniform(-2, n + 2, (2000, 3))
    o[:, 0] = rng.choice(planes, 2000) if len(planes) else o[:, 0]
    d = rng.normal(size=(2000, 3))
    d[: 1000, 0] = 0.0  # in a brick plane
    array = engine.build(grid, "array")
    ref = first_hits_bricked(grid.coords, o, d, n=n)
    assert_hits_equal(array, engine.cast_grid(array, o, d), ref, o, d, f"array {n}")
    assert array.contains(grid.coords).all()
    outside = np.argwhere(~np.isin(np.arange(n ** 3), grid.keys()).reshape(n, n, n))
    assert not array.contains(outside).any()


@pytest.mark.parametrize("parts", [2, 3, 7])
def test_tile_bounds_are_the_same_however_the_blocks_are_split_between_threads(parts):
    """``_tile_bounds`` gives each part (thread) every parts-th block and the caller reduces
    the parts' rows by min and max: any split must give the single part's bounds bit for bit
    (a block a wrong stride drops changes them)."""
    from engine.coarse import project_blocks

    n = 64
    rng = np.random.default_rng(13)
    s = engine.build(grid_with_normals(np.argwhere(rng.random((n, n, n)) < 0.02), n, seed=13), "octree")
    blocks, shift = s.coarse_blocks(128)
    cam = engine.Camera((-20.0, 30.0, 75.0), (32.0, 32.0, 32.0), width=96, height=64, fov=70.0)
    one_near, one_far = project_blocks(blocks, shift, cam, cam.eye, 1)
    assert np.isfinite(one_near).mean() > 0.3  # the blocks cover much of the frame
    split_near, split_far = project_blocks(blocks, shift, cam, cam.eye, parts)
    np.testing.assert_array_equal(split_near.min(axis=0), one_near[0])
    np.testing.assert_array_equal(split_far.max(axis=0), one_far[0])
