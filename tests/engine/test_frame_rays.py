"""A frame makes and casts only the rays of the tiles its coarse pass keeps
(``engine.render.FRAME_SPEEDUPS["kept_tiles"]``):

- ``Camera.listed_rays`` writes the listed rows of ``Camera.directions`` / ``Camera.origins``
  bit for bit (compared as integers: -0.0 and NaN too), for any list: tile order, reversed,
  shuffled, steps of w - 1, w and w + 1 pixels, across rows and across the frames of the
  sub-pixel samples, frames narrower than a tile, rays along the axes, placed grids;
- every field of every primary ray (t, voxel, attribute, face and jumps) and every frame's
  bytes are the ones the path that makes every ray gives, on frames whose tile counts are
  odd (chunks of the cast straddle the 2x2 tile groups), with several samples a pixel,
  orthographic cameras, cameras inside the grid and in an occupied voxel, rays along an
  axis from a cell corner; with the rows of the rays it does not make filled with NaN, so no
  pass after the cast reads them (shading, normals, shadows, AO and its blur, fog, coverage,
  the contour surface), and the passes that write every pixel (depth, normals, the fused
  Lambert frame) visit the cast rays alone over a background written by ``fill_pixels``.
"""
import importlib

import numpy as np
import pytest

import engine
from engine.camera import Camera
from engine.cast import cast_grid_rays, missed_hits
from hitcheck import grid_with_normals

render_module = importlib.import_module("engine.render")  # the module; engine.render is its function

ORIGIN = np.array([-3.7, 1.25, 0.3])
SIZE = 0.37
FIELDS = ("t", "voxel", "attribute", "face", "jumps")


def bits(a):
    return np.ascontiguousarray(a).view(np.uint64)


def full_rays(cam, offset, size, samples):
    """(origins, directions) of every ray, as the path without the speed-up makes them."""
    if cam.orthographic:
        dirs = np.empty((samples * cam.width * cam.height, 3))
        dirs[:] = cam.forward / size
        return cam.origins(offset, size, samples), dirs
    return ((cam.eye - offset) / size).reshape(1, 3), cam.directions(1.0 / size, samples)


def listings(m, w, samples, rng):
    """Lists of ray indices into samples * m rays, each index at most once."""
    total = samples * m
    every = np.arange(total)
    out = [every, every[::-1].copy(), rng.permutation(total)[: total // 3]]
    for step in (w - 1, w, w + 1, 3):
        if step > 0:
            out.append(np.arange(rng.integers(0, step), total, step))
    # runs that cross a row's end, the last row and a sample frame's end
    ends = [m - 1] + ([m * s - 2 for s in range(1, samples)] if samples > 1 else [])
    out.append(np.unique(np.concatenate([np.arange(e, min(total, e + w + 3)) for e in ends])))
    out.append(np.zeros(0, np.int64))
    return out


def cameras_for_rays():
    axis = dict(width=41, height=27)
    return [
        ("perspective, odd frame", Camera((9.1, -4.2, 13.3), (0.5, 0.2, -1.0), width=41, height=27, fov=63)),
        ("along -z, centre ray on the axis", Camera((2.0, 3.0, 20.0), (2.0, 3.0, 0.0), **axis)),
        ("narrower than a tile", Camera((1.0, 2.0, 3.0), (0.0, 0.0, 0.0), width=3, height=5, fov=90)),
        ("one pixel", Camera((1.0, 2.0, 3.0), (0.0, 0.0, 0.0), width=1, height=1)),
        ("far away", Camera((1e6, 2e5, -3e5), (0.0, 0.0, 0.0), width=40, height=30, fov=2)),
        ("orthographic", Camera((9.1, -4.2, 13.3), (0.5, 0.2, -1.0), width=41, height=27,
                                projection="orthographic", ortho_height=7.3)),
        ("orthographic along +x", Camera((-20.0, 1.5, 2.5), (5.0, 1.5, 2.5), width=7, height=9,
                                         projection="orthographic")),
    ]


@pytest.mark.parametrize("samples", [1, 2, 4, 8, 16])
def test_listed_rays_are_the_rows_of_every_ray_bit_for_bit(samples):
    rng = np.random.default_rng(samples)
    for name, cam in cameras_for_rays():
        for offset, size in (((0.0, 0.0, 0.0), 1.0), (ORIGIN, SIZE)):
            want_o, want_d = full_rays(cam, np.asarray(offset, np.float64), size, samples)
            m = cam.width * cam.height
            for rays in listings(m, cam.width, samples, rng):
                org, dirs = cam.listed_rays(rays, offset, size, samples)
                assert dirs.shape == want_d.shape, name
                what = f"{name}, {samples} samples, offset {offset}, {len(rays)} rays"
                np.testing.assert_array_equal(bits(dirs[rays]), bits(want_d[rays]), err_msg=what)
                if cam.orthographic:
                    assert org.shape == want_o.shape
                    np.testing.assert_array_equal(bits(org[rays]), bits(want_o[rays]), err_msg=what)
                else:
                    np.testing.assert_array_equal(bits(org), bits(want_o), err_msg=what)


def test_missed_hits_are_what_a_cast_writes_for_a_culled_ray():
    """A cast into ``missed_hits`` writes the rays its tiles list and leaves the others as
    misses: the same Hits as the cast of a whole tile list in which their tiles are culled."""
    n = 16
    grid = grid_with_normals(np.argwhere(np.ones((4, 4, 4), bool)) + 6, n, seed=2)
    s = engine.build(grid, "octree")
    rng = np.random.default_rng(5)
    m = 64
    org = np.tile([[8.0, 8.0, -5.0]], (m, 1)) + rng.uniform(-1, 1, (m, 3)) * [1, 1, 0]
    dirs = np.tile([[0.0, 0.0, 1.0]], (m, 1)) + rng.uniform(-0.05, 0.05, (m, 3))
    whole = engine.cast_grid(s, org, dirs)
    assert np.isfinite(whole.t).all()
    order = np.arange(m)
    bounds = np.arange(0, m + 1, 16)  # 4 tiles of 16 rays
    tmin = np.array([0.0, np.inf, 0.0, np.inf])
    culled = (order, bounds, tmin, np.full(4, np.inf)) + render_module.NO_TILES[4:]
    want = cast_grid_rays(s, org, dirs, tiles=culled)
    kept = render_module.kept_tiles(culled)
    np.testing.assert_array_equal(kept[0], np.r_[0:16, 32:48])
    np.testing.assert_array_equal(kept[1], [0, 16, 32, 32, 32])  # padded to a chunk of GROUP tiles
    got = cast_grid_rays(s, org, dirs, tiles=kept, hits=missed_hits(m))
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)
        assert getattr(got, f).dtype == getattr(want, f).dtype
    assert not np.isfinite(got.t[16:32]).any() and np.isfinite(got.t[:16]).all()
    assert (got.voxel[16:32] == -1).all() and (got.face[16:32] == -1).all() and (got.jumps[16:32] == 0).all()
    assert (got.attribute[16:32] == -1).all()


@pytest.fixture
def always_coarse(monkeypatch):
    """The coarse pass on these small frames (by default a frame with fewer than 4 pixels a
    block skips it)."""
    from engine import coarse
    monkeypatch.setattr(coarse, "PIXELS_PER_BLOCK", 0)


@pytest.fixture
def nan_unlisted(monkeypatch):
    """``Camera.listed_rays`` with every row it does not write set to NaN: a pass that read
    one would change a frame (np.empty's leftovers might happen to be harmless)."""
    real = Camera.listed_rays
    made = []

    def listed(self, rays, *args, **kw):
        org, dirs = real(self, rays, *args, **kw)
        unlisted = np.ones(len(dirs), bool)
        unlisted[rays] = False
        dirs[unlisted] = np.nan
        if org.shape[0] > 1:
            org[unlisted] = np.nan
        made.append(int(unlisted.sum()))
        return org, dirs

    monkeypatch.setattr(Camera, "listed_rays", listed)
    return made


def shell_grid(n, contours=False):
    """A hollow sphere with a block inside and loose cells (one in a corner, one on a face)."""
    c = (np.indices((n, n, n)).reshape(3, -1).T + 0.5) / n - 0.5
    r = np.linalg.norm(c, axis=1)
    occ = (np.abs(r - 0.3) < 0.6 / n) & (c[:, 2] < 0.2)
    occ |= np.all(np.abs(c - [0.05, -0.02, 0.03]) < 0.1, axis=1)
    cells = np.concatenate([np.argwhere(occ.reshape(n, n, n)), [[0, 0, 0], [0, n - 1, n // 2]]])
    grid = grid_with_normals(cells, n, seed=n, origin=ORIGIN, voxel_size=SIZE)
    if contours:  # a slab of two planes per voxel (engine.contour), the same for each
        grid = engine.VoxelGrid(grid.coords, n, ORIGIN, SIZE, normals=grid.normals, _sorted=True,
                                contours=np.tile(np.array([70, 190], np.uint8), (len(grid), 1)))
    return grid


def frame_cameras(n, w=41, h=27):
    """Cameras on the grid of ``shell_grid`` (world units: ORIGIN, SIZE); 41 x 27 pixels are
    11 x 7 tiles, so the cast's chunks of 4 tiles straddle the 2 x 2 tile groups."""
    mid = n / 2

    def at(p):
        return ORIGIN + SIZE * np.asarray(p, np.float64)

    return [
        ("outside", Camera(at((-0.6 * n, 1.2 * n, 1.7 * n)), at((mid, mid, mid)), width=w, height=h)),
        ("inside the shell", Camera(at((mid + 0.3, mid - 0.2, mid + 0.2 * n)), at((mid, mid, 0.0)), width=w,
                                    height=h, fov=100)),
        ("in an occupied voxel", Camera(at((mid + 0.5, mid, mid + 0.5)), at((0.0, 0.0, 0.0)), width=w, height=h)),
        ("along +z from a cell corner", Camera(at((float(n // 4), float(n // 4), -3.0)),
                                               at((float(n // 4), float(n // 4), 1.0)), width=w, height=h)),
        ("orthographic", Camera(at((-0.6 * n, 1.2 * n, 1.7 * n)), at((mid, mid, mid)), width=w, height=h,
                                projection="orthographic")),
        ("orthographic along -y", Camera(at((mid + 0.5, 2.0 * n, mid)), at((mid + 0.5, 0.0, mid)), up=(0, 0, -1),
                                         width=w, height=h, projection="orthographic", ortho_height=1.1 * n * SIZE)),
    ]


def with_speedup(on, run):
    render_module.FRAME_SPEEDUPS["kept_tiles"] = on
    try:
        return run()
    finally:
        render_module.FRAME_SPEEDUPS["kept_tiles"] = True


def same_frames(a, b, what):
    np.testing.assert_array_equal(a.rgb, b.rgb, err_msg=what)
    np.testing.assert_array_equal(a.depth, b.depth, err_msg=what)
    np.testing.assert_array_equal(a.jumps, b.jumps, err_msg=what)
    np.testing.assert_array_equal(a.alpha, b.alpha, err_msg=what)
    assert a.stats["hit_rays"] == b.stats["hit_rays"] and a.stats["aabb_rays"] == b.stats["aabb_rays"], what
    assert a.stats["rays"] == b.stats["rays"] and a.stats["coarse"] and b.stats["coarse"], what


@pytest.mark.parametrize("kind, options", [("octree", {}), ("k3tree", {}), ("k3tree", {"k": 4})])
def test_kept_tiles_cast_every_ray_as_every_ray_made(kind, options, always_coarse, nan_unlisted):
    """t, voxel, attribute, face and jumps of every primary ray with one and four samples a
    pixel, with and without the speed-up (whose unmade rays are NaN here)."""
    n = 32
    s = engine.build(shell_grid(n), kind, **options)
    culled = missed = 0
    for name, cam in frame_cameras(n):
        for samples in (1, 4):
            a, *_ = with_speedup(False, lambda: render_module._camera_hits(s, cam, True, samples))
            b, *_ = with_speedup(True, lambda: render_module._camera_hits(s, cam, True, samples))
            for f in FIELDS:
                np.testing.assert_array_equal(getattr(b, f), getattr(a, f), err_msg=f"{kind} {name} {samples}: {f}")
            hit = np.isfinite(a.t)
            assert hit.any(), name
            missed += int((~hit).sum())
            culled += nan_unlisted[-1]
    assert culled > 0 and missed > culled  # tiles were culled, their rays never made; kept rays missed too


def test_kept_tiles_frames_are_the_same_bytes(always_coarse, nan_unlisted):
    """Every mode, the default shading, every effect (shadows of a sun and a point light,
    AO with its blur, fog, 4 samples a pixel), the coverage, and the contour surface: the same
    frames, with the unmade rays NaN."""
    n = 32
    s = engine.build(shell_grid(n, contours=True), "k3tree")
    sun = engine.Scene(lights=(engine.Light(direction=(-0.4, -1.0, -0.3), shadows=True),), ao_samples=3,
                       ao_radius=4.0)
    every = engine.Scene.with_every_effect()
    for name, cam in frame_cameras(n):
        for mode, scene, kw in [("depth", None, {}), ("normals", None, {}), ("jumps", None, {}), ("shaded", None, {}),
                                ("shaded", sun, {}), ("shaded", every, {"alpha": True}),
                                ("shaded", None, {"surface": "contour"}), ("shaded", sun, {"surface": "contour"})]:
            what = f"{name}, {mode}, {scene}, {kw}"
            a = with_speedup(False, lambda: engine.render(s, cam, mode, scene, **kw))
            b = with_speedup(True, lambda: engine.render(s, cam, mode, scene, **kw))
            same_frames(a, b, what)
    assert sum(nan_unlisted) > 0


@pytest.mark.parametrize("dtype", [np.uint8, np.float64])
@pytest.mark.parametrize("pixels", [0, 1, 2, 5, 1000, 640 * 480 + 7])
def test_fill_pixels_is_the_broadcast_fill(pixels, dtype):
    """``fill_pixels`` (the background of a frame whose passes visit the cast rays only, and
    of an anti-aliased frame's float colours): every pixel the colour, as ``out[:] = colour``
    writes it, whatever the count."""
    from engine.effects import fill_pixels

    out = np.random.default_rng(pixels).integers(0, 256, (pixels, 3)).astype(dtype)
    colour = np.array([7, 200, 255], np.uint8)
    fill_pixels(out, colour)
    want = np.empty((pixels, 3), dtype)
    want[:] = colour
    assert out.dtype == dtype
    np.testing.assert_array_equal(out, want)
    strided = np.zeros((pixels, 4), dtype)  # a view whose rows are not contiguous: filled all the same
    fill_pixels(strided[:, 1:], colour)
    np.testing.assert_array_equal(strided[:, 1:], want)
    assert not strided[:, 0].any()


def test_summary_of_the_cast_rays_is_the_summary_of_every_ray():
    """A frame's summary (hits, rays that stepped, jumps, most jumps, nearest and farthest hit,
    the depth image) over the cast rays alone, in tile order, is the one over every ray when
    the others are the culled rays' misses (t inf, no jumps) and their depth is set to inf."""
    summary = render_module._summary
    rng = np.random.default_rng(11)
    m = 70000  # more than one chunk of the kernel
    t = np.where(rng.random(m) < 0.4, rng.uniform(0.5, 1e4, m), np.inf)
    jumps = rng.integers(0, 40, m).astype(np.int32)
    culled = rng.random(m) < 0.6
    t[culled] = np.inf
    jumps[culled] = 0
    cast = rng.permutation(np.flatnonzero(~culled))
    want_depth = np.empty(m, np.float32)
    want = summary(t, jumps, want_depth, render_module._NO_RAYS, False)
    depth = np.full(m, np.inf, np.float32)
    got = summary(t, jumps, depth, cast, True)
    assert got == want and want[0] > 0 and want[1] > want[0]
    np.testing.assert_array_equal(depth, want_depth)
