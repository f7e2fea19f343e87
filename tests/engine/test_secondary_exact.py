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
"""
import functools

import numpy as np
import pytest

import engine
from engine import effects
from engine.coarse import TILE, LightView
from engine.structures.base import CHUNK
from hitcheck import assert_hits_equal, assert_same, grid_with_normals, hit_fields, plane_times, reference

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
    d = rng.normal(size=(m, 3))
    kd = rng.integers(0, 7, (m, 3))
    d = np.where(kd == 0, 0.0, d)
    d = np.where(kd == 1, -0.0, d)
    d = np.where(kd == 2, np.sign(d), d)
    aim = rng.integers(0, n + 1, (m, 3)).astype(float) - O
    sel = rng.random(m) < 0.2
    d[sel] = aim[sel]
    d[np.all(d == 0, axis=1)] = (0.0, 0.0, 1.0)
    d /= np.linalg.norm(d, axis=1)[:, None]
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
