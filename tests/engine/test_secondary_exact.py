"""The secondary rays' speed-ups (``engine.effects.SECONDARY_SPEEDUPS``) change no answer.

Each is checked ray by ray on adversarial rays, with the technique on against the plain walk
(technique off) and against the brute-force reference (tests/engine/voxref.py), every
field (t, voxel, attribute, entry face) bit for bit, and on whole frames (the same bytes
with the switch on and off, in every structure, from both secondary origins). Small grids:
seconds in all.

- ``light_view``: a directional light's shadow rays end past the nearest block of their
  tile in the light's orthographic view (``engine.coarse.LightView``). Rays from cell,
  block and grid planes, from the light raster's tile and pixel edges, from the faces of
  occupied voxels, and lights along an axis (two zero components), in a plane of two axes
  (one zero) and on the diagonal (ties at every step).
- the path resume the AO rays of a pixel share (``cast_chunks``' stack, ``resume_depth``): runs
  of 16 rays from one origin against each ray cast with a fresh stack and the reference.
- ``ao_window``: AO rays walked through dense windows of their origins' blocks
  (``engine.window``): runs of rays from origins on the blocks' and windows' planes, edges
  and corners, on the grid's faces and outside it, lifted (inclusive) and on faces
  (exclusive), along cell planes (zero components), through edges and corners, ending
  exactly on a cell plane, with windows cut short so that rays leave them; and whole frames
  (voxel and contour surfaces) with the switch on and off.
"""
import functools

import numpy as np
import pytest

import engine
from engine import effects, window
from engine.coarse import TILE, LightView
from engine.structures.base import CHUNK
from hitcheck import assert_hits_equal, assert_same, grid_with_normals, hit_fields, plane_times, reference
from voxref import scaled_directions

FIELDS = ("t", "voxel", "attribute", "face")

#: unit directions towards the light: along axes (both signs), in axis planes, diagonal, generic
TOWARDS = [(0.0, 0.0, 1.0), (0.0, -1.0, 0.0), (-1.0, 0.0, 0.0), (1.0, 1.0, 0.0), (0.0, -1.0, 1.0),
           (1.0, 1.0, 1.0), (-1.0, 1.0, -1.0), (0.6, 1.0, 0.5), (-0.31, 0.87, -0.2)]


def scene_grid(n=32, seed=3):
    """Scattered voxels, a floor slab, a floating box and a wall one voxel thin, touching the
    grid's faces: occluders at every distance, block-aligned and not."""
    rng = np.random.default_rng(seed)
    occ = rng.random((n, n, n)) < 0.015
    occ[:, 0, :] = True
    occ[8:16, 12:16, 8:16] = True       # block-aligned (blocks of 4)
    occ[19:26, 5:23, 21:22] = True      # one voxel thin, off the block planes
    occ[n - 1, n - 3:, :] = True        # on the grid's far face
    return grid_with_normals(np.argwhere(occ), n, seed)


def shadow_origins(grid, view, rng, m):
    """Origins of shadow rays: on cell planes, block planes (multiples of 4) and the grid's
    faces, cell centres, anywhere (a little outside the grid too), on the faces of occupied
    voxels (where shading launches them), and on the light raster's tile and pixel edges."""
    n = grid.resolution
    o = rng.uniform(-1.0, n + 1.0, (m, 3))
    k = rng.integers(0, 6, (m, 3))
    o = np.where(k == 0, np.round(o), o)
    o = np.where(k == 1, 4.0 * np.round(o / 4.0), o)
    o = np.where(k == 2, rng.choice([0.0, float(n)], (m, 3)), o)
    o = np.where(k == 3, np.floor(o) + 0.5, o)
    # on a face of an occupied voxel
    q = m // 3
    c = grid.coords[rng.integers(0, len(grid), q)].astype(np.float64)
    axis = rng.integers(0, 3, q)
    face = c + rng.random((q, 3))
    face[np.arange(q), axis] = c[np.arange(q), axis] + rng.integers(0, 2, q)
    o[:q] = face
    # on tile and pixel edges of the light's raster (pixel centres at integers: edges at
    # half-integers, tile edges at TILE k - 1/2), at a depth inside the grid
    p = m // 4
    sx, bx, sy, by = view.lens
    col = rng.integers(1, view.w // TILE, p) * TILE - 0.5 + rng.choice([0.0, 0.0, 1.0, 2.0], p)
    row = np.clip(rng.integers(0, view.h, p) + rng.choice([-0.5, 0.0, 0.5], p), 0.0, view.h - 1.0)
    x = (col - bx) / sx
    y = (by - row) / sy
    z = rng.uniform(0.0, 2 * n, p)
    o[q:q + p] = view.origin + x[:, None] * view.r + y[:, None] * view.u + z[:, None] * view.f
    return o


@functools.lru_cache(maxsize=None)
def _shadow_case(i):
    """(grid, origins, directions, reference hits non-exclusive, exclusive) of light TOWARDS[i]:
    the same rays for every structure and block size (the raster edges of blocks of 4's
    view, whose pixels of 2 cells are 4 of the cells' view's), the reference once."""
    grid = scene_grid()
    v = np.asarray(TOWARDS[i]) / np.linalg.norm(TOWARDS[i])
    view = LightView(engine.build(grid, "array"), v, 8)  # the raster: any structure's
    o = shadow_origins(grid, view, np.random.default_rng(11 + i), 400)
    d = np.ascontiguousarray(np.broadcast_to(v, o.shape))
    return grid, o, d, tuple(reference(grid, o, d, exclusive=x) for x in (False, True))


@pytest.mark.parametrize("side", [128, 8], ids=["cells", "blocks4"])
def test_light_view_ends_change_no_shadow_ray(variant, side):
    """Shadow rays cast with the light view's ends as tmax: every field equals the plain walk's
    and the reference's, exclusive or not, for lights along axes, in axis planes and
    diagonal; the ends do cut the trees' walks short and cull rays (the bound is in use)."""
    s = None
    cut = culled = 0
    for i, toward in enumerate(TOWARDS):
        grid, o, d, refs = _shadow_case(i)
        s = s or variant.build(grid)
        ends = LightView(s, d[0], side).ends(o)
        assert np.isfinite(ends).all()  # the raster covers the grid's whole image
        culled += int((ends < 0).sum())
        for exclusive, ref in zip((False, True), refs):
            plain = engine.cast_grid(s, o, d, exclusive=exclusive)
            ended = engine.cast_grid(s, o, d, exclusive=exclusive, tmax=ends)
            what = f"toward {toward} exclusive {exclusive} blocks of side {grid.resolution // side or 1}"
            assert_same(hit_fields(ended, plain, FIELDS), o, d, what)
            assert_hits_equal(s, ended, ref, o, d, what)
            cut += int(ended.jumps.sum() < plain.jumps.sum())
    assert culled > 0
    if s.skips_empty_space and side == 128:  # (the dense array counts its jumps by bricks)
        assert cut > 0


def test_light_view_ends_hold_for_every_voxel(variant):
    """The promise itself, voxel by voxel: a ray from a point far behind each occupied voxel's
    corners (away from the light) ends no earlier than that corner, so no block is closer to
    the light than its tile says; exact against each corner of each voxel."""
    grid = scene_grid(n=16, seed=5)
    s = variant.build(grid)
    corners = (grid.coords[:, None, :] + np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
               ).reshape(-1, 3).astype(np.float64)
    for toward in TOWARDS:
        v = np.asarray(toward) / np.linalg.norm(toward)
        view = LightView(s, v, 8)
        back = 3.0 * grid.resolution
        ends = view.ends(corners - back * v)
        assert (ends >= back).all(), f"toward {toward}: an end before an occupied corner"


def _frames(s, scene, cam):
    out = {}
    for on in (False, True):
        effects.SECONDARY_SPEEDUPS["light_view"] = on
        try:
            out[on] = engine.render(s, cam, "shaded", scene)
        finally:
            effects.SECONDARY_SPEEDUPS["light_view"] = True
    return out[False], out[True]


@pytest.mark.parametrize("origin", ["offset", "face"])
def test_light_view_frames_keep_their_bytes(variant, origin):
    """Whole shaded frames with sun shadows (an axis and a generic sun, with AO and a point
    light beside them): the same bytes with the light view on and off, fewer shadow jumps on
    (the trees; the dense array, a baseline without empty-space skipping, does not use it)."""
    grid = scene_grid()
    s = variant.build(grid)
    cam = engine.Camera((40.0, 36.0, 44.0), (14.0, 6.0, 14.0), width=64, height=48, fov=55)
    fewer = 0
    for toward in [(0.0, 1.0, 0.0), (0.6, 1.0, 0.5)]:
        lights = (engine.Light(direction=tuple(-np.asarray(toward)), shadows=True),
                  engine.Light(position=(10.0, 20.0, 30.0), shadows=True, intensity=0.5))
        scene = engine.Scene(lights=lights, ao_samples=2, ao_radius=4.0, secondary_origin=origin)
        off, on = _frames(s, scene, cam)
        assert off.rgb.tobytes() == on.rgb.tobytes(), f"toward {toward}: the frame's bytes changed"
        assert on.stats["rays"] == off.stats["rays"]
        assert on.stats["jumps_shadow"] <= off.stats["jumps_shadow"]
        fewer += on.stats["jumps_shadow"] < off.stats["jumps_shadow"]
    assert fewer == 0 if not s.skips_empty_space else fewer > 0  # the dense array's walk opts out


def _shading(s, cam, scene):
    """(colours, Shading) of a frame's hits through ``effects.shade`` (the passes unfused)."""
    from engine.render import _camera_hits
    hits, org, dirs, _ = _camera_hits(s, cam, True)
    idx = np.flatnonzero(np.isfinite(hits.t))
    return effects.shade(s, scene, cam, org, dirs, hits, idx, fused=False)


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_fused_launch_gives_numpys_bits(projection):
    """The offset origins' launch points, face normals, lift bisectors and lifted origins from
    ``_launch_rows`` equal NumPy's bit for bit (random voxel normals: every bisector; smooth
    normals off: the face's), and so do the colours, for shadows only, AO only, both, and a
    point light first (whose Lambert pass computes the points by NumPy), from one eye or,
    orthographic, one origin a ray."""
    grid = scene_grid()
    s = engine.build(grid, "octree")
    cam = engine.Camera((40.0, 36.0, 44.0), (14.0, 6.0, 14.0), width=64, height=48, fov=55, projection=projection)
    sun = engine.Light(direction=(-0.6, -1.0, -0.5), shadows=True)
    point = engine.Light(position=(10.0, 20.0, 30.0), shadows=True)
    scenes = [engine.Scene(lights=(sun,)), engine.Scene(ao_samples=3, ao_radius=5.0),
              engine.Scene(lights=(sun,), ao_samples=2, smooth_normals=False),
              engine.Scene(lights=(point, sun))]
    lifted = 0
    for scene in scenes:
        out = {}
        for on in (False, True):
            effects.SECONDARY_SPEEDUPS["fused_launch"] = on
            try:
                out[on] = _shading(s, cam, scene)
            finally:
                effects.SECONDARY_SPEEDUPS["fused_launch"] = True
        (c0, a), (c1, b) = out[False], out[True]
        for name in ("points", "face_normals"):
            assert getattr(a, name)().tobytes() == getattr(b, name)().tobytes(), f"{scene}: {name}"
        assert a.lifted_origins.tobytes() == b.lifted_origins.tobytes() and (a.lifted == b.lifted).all()
        assert c0.tobytes() == c1.tobytes(), f"{scene}: the colours changed"
        lifted += int(a.lifted.sum())
    assert lifted > 0


def _awkward_directions(rng, m, aim):
    """m unit directions: random ones with components made +0, -0 or +-1 (along axes, in axis
    planes, diagonal), and a fifth replaced by ``aim()`` ((m, 3), drawn after those), each
    all-zero one made +z. The AO ray makers' shared part (the same draws in the same order)."""
    d = rng.normal(size=(m, 3))
    kd = rng.integers(0, 7, (m, 3))
    d = np.where(kd == 0, 0.0, d)
    d = np.where(kd == 1, -0.0, d)
    d = np.where(kd == 2, np.sign(d), d)
    towards = aim()
    sel = rng.random(m) < 0.2
    d[sel] = towards[sel]
    d[np.all(d == 0, axis=1)] = (0.0, 0.0, 1.0)
    d /= np.linalg.norm(d, axis=1)[:, None]
    return d


def pixel_runs(grid, rng, pixels, k):
    """AO-like runs of ``k`` rays a pixel from one origin, as ``cast_chunks`` gets them (a chunk
    holds several pixels' runs, each ray resuming the last one's path): origins on the planes,
    edges and corners of nodes of side 4, 8 and 16 (or a hair off), at cell centres, and one
    voxel off the faces of occupied voxels (where shading lifts them); directions along axes
    (+-0 components), in axis planes, diagonal, aimed at lattice points and random; tmax the
    AO radius or a crossing time (the walk ending exactly on a cell plane).
    Returns (origins, directions, tmax), one row a ray."""
    n = grid.resolution
    side = rng.choice([4.0, 8.0, 16.0], (pixels, 1))
    o = rng.integers(0, n // 4 + 1, (pixels, 3)) * side
    o = o + rng.choice([0.0, 0.0, 0.5, 1.0, -1e-9, 1e-9], (pixels, 3))
    o = np.where(rng.random((pixels, 3)) < 0.15, np.floor(o) + 0.5, o)
    q = pixels // 3  # lifted off a face of an occupied voxel
    c = grid.coords[rng.integers(0, len(grid), q)].astype(np.float64)
    axis = rng.integers(0, 3, q)
    up = rng.integers(0, 2, q)
    o[:q] = c + rng.random((q, 3))
    o[np.arange(q), axis] = c[np.arange(q), axis] + up + np.where(up == 1, 1.0, -1.0)
    o = np.clip(o, 0.0, float(n))
    O = np.repeat(o, k, axis=0)
    m = pixels * k
    d = _awkward_directions(rng, m, lambda: rng.integers(0, n + 1, (m, 3)).astype(float) - O)
    tmax = np.full(m, 8.0)
    ends = plane_times(O, d, n, rng)
    tie = np.isfinite(ends) & (rng.random(m) < 0.5)
    tmax[tie] = ends[tie]
    return O, d, tmax


def alone(s, o, d, exclusive, tmax):
    """Each ray cast with a fresh stack, in one cast: ray i first of chunk i (``CHUNK`` rays,
    one stack each), the chunk's other rays misses from outside the grid (no path kept)."""
    m = len(d)
    O = np.full((m * CHUNK, 3), -5.0)
    D = np.tile([-1.0, 0.0, 0.0], (m * CHUNK, 1))
    T = np.full(m * CHUNK, np.inf)
    O[::CHUNK], D[::CHUNK], T[::CHUNK] = o, d, tmax
    h = engine.cast_grid(s, O, D, exclusive=exclusive, tmax=T)
    assert not np.isfinite(np.delete(h.t, np.s_[::CHUNK])).any()
    return engine.Hits(*(getattr(h, f)[::CHUNK] for f in ("t", "voxel", "jumps", "attribute", "face")))


@pytest.mark.parametrize("exclusive", [False, True])
@pytest.mark.parametrize("name", ["octree", "k3tree", "k3tree-k4"])  # the walks that keep a path
def test_pixel_runs_resume_their_path_exactly(name, exclusive):
    """Runs of 16 rays from one origin (a pixel's AO rays), 4 runs a chunk, each ray resuming
    the path the last one left on the chunk's stack (``resume_depth``, ``keep_entry``): every
    field, jumps included, equals each ray's cast alone (a fresh stack, a descent from the root)
    and the brute-force reference's t, voxel and face, origins on node planes, edges and
    corners included, tmax on cell planes, some on the very plane where the ray would enter
    the voxel it hits (the end is exclusive: no hit)."""
    grid = scene_grid()
    s = engine.variant(name).build(grid)
    o, d, tmax = pixel_runs(grid, np.random.default_rng(29), 40, 16)
    # half the rays that would hit end exactly at the hit voxel's entry plane: no hit
    t_hit = reference(grid, o, d, exclusive=exclusive, tmax=tmax)[0]
    tie = np.isfinite(t_hit) & (t_hit > 0) & (np.arange(len(d)) % 2 == 0)
    tmax[tie] = t_hit[tie]
    runs = engine.cast_grid(s, o, d, exclusive=exclusive, tmax=tmax)
    fields = hit_fields(runs, alone(s, o, d, exclusive, tmax), FIELDS + ("jumps",))
    what = f"{s.kind} exclusive {exclusive}"
    assert_same(fields, o, d, what)
    assert_hits_equal(s, runs, reference(grid, o, d, exclusive=exclusive, tmax=tmax), o, d, what)
    hit = np.isfinite(runs.t)
    assert 0.05 < hit.mean() < 0.95  # the runs both hit and end at tmax
    assert tie.sum() > 15 and not hit[tie].any()  # ended on the plane of a voxel they would hit


def window_runs(grid, rng, pixels, k, radius):
    """AO-like runs of ``k`` rays from one origin for ``engine.window``: origins on the planes,
    edges and corners of the blocks the rays are grouped by and of their windows (the block
    grown by the margin), on the grid's faces and a little outside it, at cell centres, one
    voxel off occupied voxels' faces (lifted) and on those faces (where exclusive rays
    start); directions along axes (+-0 components), in axis planes, diagonal, at lattice
    points and random; tmax ``radius`` or, for half of them, the time the ray crosses a cell
    plane within it (the walk ends exactly there). Returns (origins, directions, tmax)."""
    n = grid.resolution
    margin = window.window_margin(np.array([radius]), np.ones((1, 3)))
    block = window.window_block(margin)
    o = rng.uniform(-1.0, n + 1.0, (pixels, 3))
    kind = rng.integers(0, 7, (pixels, 3))
    edges = np.array([0.0, n, block, 2 * block, block - margin, block + margin, 2 * block + margin])
    o = np.where(kind == 0, rng.choice(edges, (pixels, 3)), o)
    o = np.where(kind == 1, rng.choice(edges, (pixels, 3)) + rng.choice([-1e-9, 1e-9, 0.5, -1.0], (pixels, 3)), o)
    o = np.where(kind == 2, np.floor(o) + 0.5, o)
    o = np.where(kind == 3, np.round(o), o)
    q = pixels // 3  # on a face of an occupied voxel (exclusive: the cell across it), or lifted off it
    c = grid.coords[rng.integers(0, len(grid), q)].astype(np.float64)
    axis = rng.integers(0, 3, q)
    up = rng.integers(0, 2, q)
    lift = rng.choice([0.0, 1.0], q) * np.where(up == 1, 1.0, -1.0)
    o[:q] = c + rng.random((q, 3))
    o[np.arange(q), axis] = c[np.arange(q), axis] + up + lift
    O = np.repeat(o, k, axis=0)
    m = pixels * k
    # a fifth through a lattice point near the origin
    d = _awkward_directions(rng, m, lambda: np.floor(O) + rng.integers(-6, 7, (m, 3)) - O)
    tmax = np.full(m, float(radius))
    ds, inv, ts = scaled_directions(d)
    r = np.arange(m)
    ax = rng.integers(0, 3, m)
    plane = np.floor(O[r, ax]) + rng.integers(-int(radius), int(radius) + 1, m)
    ends = (plane - O[r, ax]) * inv[r, ax] * ts
    tie = (ds[r, ax] != 0) & (ends > 0) & (ends <= radius) & (rng.random(m) < 0.5)
    tmax[tie] = ends[tie]
    return O, d, tmax


def _window_hits(s, o, d, exclusive, tmax):
    """(hits, window answers) of rays through ``engine.window.cast_windowed``."""
    m = len(d)
    h = engine.Hits(np.empty(m), np.empty((m, 3), np.int32), np.empty(m, np.int32), np.empty(m, np.int64),
                    np.empty(m, np.int8))
    state = window.cast_windowed(s, o, d, exclusive, tmax, h)
    assert state is not None
    return h, state


@pytest.mark.parametrize("side", [64, 12], ids=["windows", "cut"])
def test_window_walk_gives_the_structures_hits(variant, side, monkeypatch):
    """AO-like runs through the windows (``engine.window``), exclusive or not: every ray's t,
    voxel, attribute and entry face equal the structure's own walk and the brute-force
    reference's, bit for bit, for origins on block and window planes, edges and corners, on
    the grid's faces and outside it, ends exactly on cell planes; windows cut to 12 cells
    (``cut``) hand the rays that leave them to the structure, which answers them."""
    monkeypatch.setattr(window, "MAX_WINDOW", side)
    monkeypatch.setattr(window, "MIN_RAYS_PER_BLOCK", 0)  # a small grid's few rays: windows all the same
    grid = scene_grid()
    s = variant.build(grid)
    rng = np.random.default_rng(41)
    for exclusive in (False, True):
        o, d, tmax = window_runs(grid, rng, 48, 16, 5.0)
        hits, state = _window_hits(s, o, d, exclusive, tmax)
        plain = engine.cast_grid(s, o, d, exclusive=exclusive, tmax=tmax)
        what = f"{variant.name} exclusive {exclusive} windows of {side}"
        assert_same(hit_fields(hits, plain, FIELDS), o, d, what)
        assert_hits_equal(s, hits, reference(grid, o, d, exclusive=exclusive, tmax=tmax), o, d, what)
        walked = state != window.HANDED
        assert 0.05 < np.isfinite(hits.t[walked]).mean() < 0.95  # the windows' own walks hit and miss
        assert (state == window.HANDED).any() == (side == 12)
        assert (hits.jumps[walked] == 1).mean() > 0.2  # settled by the box test alone
        assert (hits.jumps[walked] > 1).any()


def _ao_frames(s, cam, scene, surface="voxel", fused=True):
    """The frame with ``ao_window`` off and on (``fused``: the AO rays made in the windows'
    kernel; else walked as Hits by ``Shading.trace``)."""
    out = []
    for on in (False, True):
        effects.SECONDARY_SPEEDUPS["ao_window"] = on
        effects.SECONDARY_SPEEDUPS["fused_rays"] = fused
        try:
            out.append(engine.render(s, cam, "shaded", scene, surface=surface))
        finally:
            effects.SECONDARY_SPEEDUPS["ao_window"] = True
            effects.SECONDARY_SPEEDUPS["fused_rays"] = True
    return out


@pytest.mark.parametrize("origin", ["offset", "face"])
def test_ao_window_frames_keep_their_bytes(variant, origin, monkeypatch):
    """Whole AO frames (with a sun's shadows beside them): the same bytes and ray counts with
    the windows on and off, for radii of 3 and 8 voxels and 30 (windows cut to the largest
    side), windows cut to 12 cells (rays handed to the structure), the rays made in the
    windows' kernel or walked as Hits; the AO jumps are the windows' then (they differ)."""
    monkeypatch.setattr(window, "MIN_RAYS_PER_BLOCK", 0)
    grid = scene_grid()
    s = variant.build(grid)
    cam = engine.Camera((40.0, 36.0, 44.0), (14.0, 6.0, 14.0), width=48, height=36, fov=55)
    sun = engine.Light(direction=(-0.6, -1.0, -0.5), shadows=True)
    cases = [(3.0, 64, True), (8.0, 64, True), (8.0, 64, False), (30.0, 64, True), (5.0, 12, True)]
    for radius, side, fused in cases:
        monkeypatch.setattr(window, "MAX_WINDOW", side)
        scene = engine.Scene(lights=(sun,), ao_samples=16, ao_radius=radius, secondary_origin=origin)
        off, on = _ao_frames(s, cam, scene, fused=fused)
        what = f"radius {radius} windows of {side} fused {fused}"
        assert off.rgb.tobytes() == on.rgb.tobytes(), f"{what}: the frame's bytes changed"
        assert on.stats["rays"] == off.stats["rays"]
        assert on.stats["jumps_ao"] != off.stats["jumps_ao"], what  # the windows walked them


def test_ao_window_on_contour_frames_settles_only_rays_that_reach_no_occupied_cell(monkeypatch):
    """A contour frame's AO rays need each occupied cell's slab, which a window does not keep:
    the windows take only its lifted rows and hand each ray that reaches an occupied cell to
    the structure, so the bytes are the structure's (rows of both kinds occur here: all their
    rays answered by the window, or some cast); without that hand-over the rays that reach a
    voxel but miss its slab would count as occluded, and the frame would differ."""
    monkeypatch.setattr(window, "MIN_RAYS_PER_BLOCK", 0)
    # a floor and a wall on the cell plane x = 8 standing on it: the floor's hits beside the
    # wall lift into its voxels (their probes hit: rays from the face), the others lift free
    floor = [[[1.0, 1.0, 2.5], [15.0, 1.0, 2.5], [15.0, 15.0, 2.5]], [[1.0, 1.0, 2.5], [15.0, 15.0, 2.5], [1.0, 15.0, 2.5]]]
    wall = [[[8.0, 1.0, 2.5], [8.0, 15.0, 2.5], [8.0, 15.0, 10.0]], [[8.0, 1.0, 2.5], [8.0, 15.0, 10.0], [8.0, 1.0, 10.0]]]
    s = engine.build(engine.voxelize(engine.Mesh(np.asarray(floor + wall)), 16, contours=True), "octree")
    cam = engine.Camera((3.0, 8.0, 30.0), (6.0, 8.0, 2.5), width=32, height=24, fov=60)
    scene = engine.Scene(ao_samples=8, ao_radius=4.0)
    off, on = _ao_frames(s, cam, scene, surface="contour")
    assert off.rgb.tobytes() == on.rgb.tobytes()
    assert off.stats["rays"]["ao"] > 0 and on.stats["jumps_ao"] != off.stats["jumps_ao"]
    calls, traced = [], []
    real, real_trace = window.ao_occlusion, effects.Shading.trace

    def spy(*args, **kw):
        done = real(*args, **kw)
        calls.append((kw.get("contour"), args[7], args[3].size, None if done is None else done[0].size))
        return done

    def trace(self, kind, origins, directions, tmax, exclusive):
        traced.append((kind, exclusive, len(directions)))
        return real_trace(self, kind, origins, directions, tmax, exclusive)

    monkeypatch.setattr(effects, "ao_occlusion", spy)
    monkeypatch.setattr(effects.Shading, "trace", trace)
    assert engine.render(s, cam, "shaded", scene, surface="contour").rgb.tobytes() == off.rgb.tobytes()
    contour_calls = [c for c in calls if c[0]]
    assert contour_calls and all(0 < back < rows for _, _, rows, back in contour_calls)  # both kinds of rows
    # the rows launched from a face (exclusive) stay with the structure, which first moves
    # their rays off their own piece of slab: the windows take the lifted rows only
    assert not any(excl for _, excl, _, _ in contour_calls) and any(t[:2] == ("ao", True) for t in traced)
    # of a row handed over, only the rays the window could not answer are cast, not all k
    asked = sum(m for kind, excl, m in traced if kind == "ao" and not excl)
    assert 0 < asked < scene.ao_samples * sum(back for *_, back in contour_calls)
    voxel_off, voxel_on = _ao_frames(s, cam, scene)
    assert voxel_off.rgb.tobytes() == voxel_on.rgb.tobytes()
    assert voxel_on.stats["jumps_ao"] != voxel_off.stats["jumps_ao"]


def test_ao_window_leaves_blocks_with_few_rays_to_the_structure(monkeypatch):
    """Below ``MIN_RAYS_PER_BLOCK`` rays a block on average per unit of a window's fill cost
    (``fill_units``: each fill would cost more than its rays save) the windows step aside:
    the structure casts every AO ray (its jumps), the same bytes; at or above it they take them."""
    grid = scene_grid()
    s = engine.build(grid, "k3tree")
    cam = engine.Camera((40.0, 36.0, 44.0), (14.0, 6.0, 14.0), width=32, height=24, fov=55)
    scene = engine.Scene(ao_samples=4, ao_radius=4.0, secondary_origin="face")  # one launch group
    monkeypatch.setattr(window, "MIN_RAYS_PER_BLOCK", 0)
    off, on = _ao_frames(s, cam, scene)
    rays = on.stats["rays"]["ao"]  # one block holds them all: the grid is smaller than a block
    assert on.stats["jumps_ao"] != off.stats["jumps_ao"]
    units = window.fill_units(s)
    assert units > 1.5  # this grid's rows hold voxels: a gate without the fill's cost is looser
    at, above = rays / units * (1 - 1e-9), rays / units * (1 + 1e-9)
    monkeypatch.setattr(window, "MIN_RAYS_PER_BLOCK", at)
    assert _ao_frames(s, cam, scene)[1].stats["jumps_ao"] != off.stats["jumps_ao"]
    monkeypatch.setattr(window, "MIN_RAYS_PER_BLOCK", above)
    gated = _ao_frames(s, cam, scene)[1]
    assert gated.stats["jumps_ao"] == off.stats["jumps_ao"] and gated.rgb.tobytes() == off.rgb.tobytes()
    o = np.tile([8.5, 8.5, 14.5], (rays, 1))
    d = np.tile([0.0, 0.0, -1.0], (rays, 1))
    assert window.cast_window_rays(s, o, d, False, 4.0) is None  # one run of one origin: one block
    monkeypatch.setattr(window, "MIN_RAYS_PER_BLOCK", at)
    assert window.cast_window_rays(s, o, d, False, 4.0) is not None


def test_a_windows_fill_cost_grows_with_the_voxels_a_row_of_cells_holds():
    """``fill_units`` = 1 + voxels / n^2, so a denser grid needs more rays a block: a plate one
    cell thick costs 2 units, a solid cube of side n (n voxels in every row) 1 + n."""
    n = 16
    plate = engine.VoxelGrid(np.array([[x, y, 3] for x in range(n) for y in range(n)], np.int32), n)
    solid = engine.VoxelGrid(np.array([[x, y, z] for x in range(n) for y in range(n) for z in range(n)],
                                      np.int32), n)
    assert window.fill_units(engine.build(plate, "octree")) == 2.0
    assert window.fill_units(engine.build(solid, "k3tree")) == 1.0 + n
    assert window.windows_pay(engine.build(plate, "octree"), 2 * 10 * 3, 3, min_rays=10)
    assert not window.windows_pay(engine.build(plate, "octree"), 2 * 10 * 3 - 1, 3, min_rays=10)
