"""Cameras and frames: every structure's whole frames against the brute-force reference.

Frames are checked pixel by pixel on grids placed away from the world's origin with a
voxel size that is not 1 (or a power of two), so the world-to-grid mapping and the exact
DDA of ``engine.dda``, which every structure shares, are both under test: the reference
(tests/engine/voxref.py) traverses nothing. The whole-frame test forces the frame's coarse
pass (``engine.coarse``) on these grids, one smaller and one larger than 1 a voxel: its
per-tile distances are computed in grid units and scaled to world units, and a scale
missing or wrong on either bound moves a tile's start past a hit or its end before one.
"""
import functools
import pathlib

import numpy as np
import pytest

import engine
from hitcheck import assert_hits_equal, grid_with_normals
from voxref import first_hits, first_hits_bricked

ROOT = pathlib.Path(__file__).resolve().parents[2]
ORIGIN = np.array([-3.25, 1.5, 0.125])
SIZE = 0.37
# a second placement, voxels larger than 1 (the coarse pass's end bound errs only there)
FAR_ORIGIN = np.array([41.5, -17.25, 3.0])
BIG_SIZE = 2.75


@pytest.fixture
def always_coarse(monkeypatch):
    """The coarse pass on every frame, however small (by default a frame with fewer than 4
    pixels a coarse block skips it, and these frames are small to keep the reference cheap)."""
    from engine import coarse
    monkeypatch.setattr(coarse, "PIXELS_PER_BLOCK", 0)


def test_camera_rays_row_major_unit():
    cam = engine.Camera((0, 0, 5), (0, 0, 0), width=4, height=3, fov=90)
    o, d = cam.rays()
    assert o.shape == d.shape == (12, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    top_left, bottom_right = d[0], d[-1]
    assert top_left[0] < 0 and top_left[1] > 0      # left and up
    assert bottom_right[0] > 0 and bottom_right[1] < 0
    # mirror symmetry about the view axis: left/right and top/bottom pixels
    np.testing.assert_allclose(d[0] * [-1, 1, 1], d[3], atol=1e-15)
    np.testing.assert_allclose(d[0] * [1, -1, 1], d[8], atol=1e-15)
    # fov 90: the top edge of the frame is at 45 degrees (pixel centres just inside it)
    assert 0.0 < np.degrees(np.arctan2(d[1, 1], -d[1, 2])) < 45.0
    centre = d[[4, 5, 6, 7]].mean(axis=0)  # middle row
    assert centre[2] < 0 and abs(centre[0]) < 1e-12


def test_a_cameras_cross_products_are_numpys_bit_for_bit():
    """``engine.camera.cross3`` (the camera's basis) against ``np.cross``: every bit of every
    component, signed zeros too, over vectors of every scale, axis-aligned ones and zeros."""
    from engine.camera import cross3
    rng = np.random.default_rng(29)
    a = rng.standard_normal((3000, 3)) * 10.0 ** rng.integers(-300, 300, (3000, 1))
    b = rng.standard_normal((3000, 3)) * 10.0 ** rng.integers(-8, 8, (3000, 1))
    axes = np.vstack([np.eye(3), -np.eye(3), np.zeros((1, 3)), [[-0.0, 0.0, -0.0]]])
    a = np.vstack([a, np.repeat(axes, len(axes), axis=0)])
    b = np.vstack([b, np.tile(axes, (len(axes), 1))])
    got = np.array([cross3(x, y) for x, y in zip(a, b)])
    np.testing.assert_array_equal(got.view(np.int64), np.cross(a, b).view(np.int64))


@pytest.mark.parametrize("kwargs,msg", [
    (dict(eye=(0, 0, 0), target=(0, 0, 0)), "differ"),
    (dict(eye=(0, 0, 0), target=(0, 1, 0)), "parallel"),
    (dict(eye=(0, 0, np.nan), target=(0, 0, 1)), "finite"),
    (dict(eye=(0, 0, 0), target=(0, 0, 1), fov=179), "fov"),
    (dict(eye=(0, 0, 0), target=(0, 0, 1), fov=1), "fov"),
    (dict(eye=(0, 0, 0), target=(0, 0, 1), width=0), "width"),
    (dict(eye=(0, 0, 0), target=(0, 0, 1), up=(0, 0, 0)), "zero"),
])
def test_camera_errors(kwargs, msg):
    with pytest.raises(engine.CameraError, match=msg):
        engine.Camera(**kwargs)


# -- whole frames against the reference -----------------------------------------------------

def placed(coords, normals, n, origin=ORIGIN, size=SIZE):
    """The cells as a grid at ``origin`` with voxel size ``size``."""
    return engine.VoxelGrid(coords, n, origin, size, normals, _sorted=True)


def world_box(grid):
    return np.array([grid.origin, grid.origin + grid.voxel_size * grid.resolution])


@functools.cache
def frame_scene(name):
    """(grid, camera, reference of engine.cast's rays, reference of render's rays)."""
    if name == "sparse, camera inside the grid":
        rng = np.random.default_rng(21)
        n = 32
        grid = grid_with_normals(rng.integers(0, n, (600, 3)), n, 21, ORIGIN, SIZE)
        eye = ORIGIN + SIZE * np.array([13.3, 17.1, 15.6])
        cam = engine.Camera(eye, eye + (1.0, -0.4, 0.7), width=48, height=36, fov=75)
    else:
        path, n, origin, size = {"teapot": ("models/teapot.stl", 64, ORIGIN, SIZE),
                                 "spider": ("tests/data/Spider_binary.stl", 32, ORIGIN, SIZE),
                                 "spider, voxels of 2.75": ("tests/data/Spider_binary.stl", 32, FAR_ORIGIN,
                                                            BIG_SIZE)}[name]
        g = engine.voxelize(engine.load_mesh(ROOT / path), n)
        grid = placed(g.coords, g.normals, n, origin, size)
        lo, hi = grid.coords.min(axis=0), grid.coords.max(axis=0) + 1
        cam = engine.Camera.framing(origin + size * np.array([lo, hi]), 64, 48)
    o, d = cam.rays()
    # engine.cast maps world rays to the grid: (o - origin) / size and d / size (same t)
    ref_cast = first_hits_bricked(grid.coords, (o - grid.origin) / grid.voxel_size, d / grid.voxel_size,
                                  n=grid.resolution)
    # render casts the camera's unit directions scaled to the grid from one shared origin
    eye = ((cam.eye - grid.origin) / grid.voxel_size)[None]
    dirs = cam.directions(1.0 / grid.voxel_size)
    ref_render = first_hits_bricked(grid.coords, eye, dirs, n=grid.resolution)
    return grid, cam, ref_cast, ref_render, dirs


@pytest.mark.parametrize("name", ["teapot", "spider", "spider, voxels of 2.75", "sparse, camera inside the grid"])
def test_frames_match_the_reference_pixel_by_pixel(variant, name, always_coarse):
    """engine.cast's rays, then the depth frame through the coarse pass (forced: these frames
    are too small for it by default) and the normals frame without it."""
    grid, cam, ref_cast, ref_render, dirs = frame_scene(name)
    s = variant.build(grid)
    o, d = cam.rays()
    assert_hits_equal(s, engine.cast(s, o, d), ref_cast, o, d, f"{name}, engine.cast:")
    f = engine.render(s, cam, "depth")
    assert f.stats["coarse"] == s.skips_empty_space, name  # the pass ran, where the structure has it
    want = ref_render[0].astype(np.float32).reshape(cam.height, cam.width)
    bad = np.argwhere(f.depth != want)
    assert bad.size == 0, f"{name}: {len(bad)} depth pixels differ, e.g. {bad[0]}"
    hit = np.isfinite(ref_render[0])
    assert 0.05 < hit.mean() < 0.95  # the frame shows both the scene and the background
    np.testing.assert_array_equal(f.rgb.reshape(-1, 3), depth_greys(ref_render[0], 255), err_msg=name)
    # normals mode: each hit pixel shows its voxel's stored normal turned towards the eye
    # (or, where that normal vanished, the normal of the face the reference entered)
    f = engine.render(s, cam, "normals", coarse=False)
    assert not f.stats["coarse"]
    v = ref_render[1][hit]
    at = np.searchsorted(grid.keys(), (v[:, 0] * grid.resolution + v[:, 1]) * grid.resolution + v[:, 2])
    nrm = grid.normals[at].astype(np.float64)
    flat = ~nrm.any(axis=1)
    face = ref_render[2][hit]
    rows = np.flatnonzero(flat)
    nrm[rows, face[rows]] = -np.sign(dirs[hit][rows, face[rows]])
    nrm[np.einsum("ij,ij->i", nrm, dirs[hit]) > 0] *= -1
    want = np.round((nrm * 0.5 + 0.5) * 255)
    got = f.rgb.reshape(-1, 3)[hit].astype(np.float64)
    assert np.abs(got - want).max() <= 1, name  # float32 normals, rounding at .5
    assert (f.rgb.reshape(-1, 3)[~hit] == 255).all()


def depth_greys(t, background):
    """The depth mode's pixels by the obvious arrays: the hits' t scaled from 40 (nearest) to
    220 (farthest), rounded half to even; the background elsewhere."""
    out = np.full((len(t), 3), background, np.uint8)
    hit = np.isfinite(t)
    if hit.any():
        lo, hi = t[hit].min(), t[hit].max()
        g = 40.0 + 180.0 * ((t[hit] - lo) / (hi - lo) if hi > lo else np.zeros(hit.sum()))
        out[hit] = np.round(g).astype(np.uint8)[:, None]
    return out


@pytest.mark.parametrize("t", [
    [0.0, 0.5, 1.5, 2.5, 180.0, np.inf],       # greys 40.5, 41.5, 42.5: halves round to even
    [3.0, np.inf, 3.0, 3.0],                    # one distance: every hit is 40
    [np.inf, np.inf],                           # no hit: the background
    [7.25],
    list(np.random.default_rng(5).uniform(0.0, 1e6, 999)) + [np.inf] * 7,
])
def test_depth_frame_kernel_gives_the_greys_of_the_arrays_formula(t):
    """Every ray, and the listed rays only (a frame's cast rays: every hit and some misses,
    in any order) over a frame whose background is written already."""
    from engine.render import _NO_RAYS, _depth_frame, _summary

    t = np.array(t, dtype=np.float64)
    _, _, _, _, lo, hi = _summary(t, np.zeros(len(t), np.int32), np.empty(len(t), np.float32), _NO_RAYS, False)
    bg = np.array([12, 34, 56], np.uint8)
    out = np.empty((len(t), 3), np.uint8)
    _depth_frame(t, lo, hi, bg, _NO_RAYS, False, out)
    np.testing.assert_array_equal(out, depth_greys(t, bg))
    rng = np.random.default_rng(len(t))
    listed = rng.permutation(np.flatnonzero(np.isfinite(t) | (rng.random(len(t)) < 0.5)))
    out[:] = bg
    _depth_frame(t, lo, hi, bg, listed, True, out)
    np.testing.assert_array_equal(out, depth_greys(t, bg))


HEAT = np.array([[0, 0, 4], [40, 11, 84], [101, 21, 110], [159, 42, 99], [212, 72, 66],
                 [245, 125, 21], [250, 193, 39], [252, 255, 164]], dtype=np.float64)


def heat_colours(jumps):
    """The jumps mode's pixels by the obvious arrays: jumps over the frame's most, on the
    inferno-like ramp, linearly between its anchors, rounded half to even."""
    v = np.clip(jumps / max(1, int(jumps.max())), 0.0, 1.0) * (len(HEAT) - 1)
    i = np.minimum(v.astype(np.int64), len(HEAT) - 2)
    f = (v - i)[..., None]
    return (HEAT[i] * (1 - f) + HEAT[i + 1] * f).round().astype(np.uint8)


@pytest.mark.parametrize("name", ["teapot", "sparse, camera inside the grid"])
def test_mode_images_are_the_arrays_formulas_of_the_frames_own_rays(name):
    """depth, jumps and normals frames colour their rays as the arrays' formulas do, byte for
    byte, with and without the coarse pass (whose jumps differ, and so do their colours)."""
    from engine.effects import hit_normals
    from engine.render import _camera_hits
    from engine.scene import DEFAULT_SCENE

    grid, cam, _, _, _ = frame_scene(name)
    s = engine.build(grid, "octree")
    bg = np.array(DEFAULT_SCENE.background, np.uint8)
    for coarse in (False, True):
        hits, org, dirs, _ = _camera_hits(s, cam, coarse)
        hit = np.isfinite(hits.t)
        assert hit.any() and (~hit).any() and len(np.unique(hits.jumps)) > 3
        f = engine.render(s, cam, "depth", coarse=coarse)
        np.testing.assert_array_equal(f.rgb.reshape(-1, 3), depth_greys(hits.t, bg))
        f = engine.render(s, cam, "jumps", coarse=coarse)
        np.testing.assert_array_equal(f.rgb.reshape(-1, 3), heat_colours(hits.jumps))
        f = engine.render(s, cam, "normals", coarse=coarse)
        idx = np.flatnonzero(hit)
        want = np.full((len(hits), 3), bg, np.uint8)
        want[idx] = np.round((hit_normals(s, hits, dirs, idx, True)[0] * 0.5 + 0.5) * 255).astype(np.uint8)
        np.testing.assert_array_equal(f.rgb.reshape(-1, 3), want)


def test_modes_and_stats(variant):
    n = 8
    grid = engine.VoxelGrid.from_coords(np.argwhere(np.ones((4, 4, 4))), n)
    s = variant.build(grid)
    cam = engine.Camera((4, 4, 20), (4, 4, 0), width=32, height=24)
    o, d = cam.rays()
    ref_t, _, _ = first_hits(grid.coords, o, d, n=n)
    # a ray takes steps iff it enters the grid: the grid as one cell of a 1^3 grid
    enters = np.isfinite(first_hits([[0, 0, 0]], o / n, d, n=1)[0])
    assert 0 < np.isfinite(ref_t).sum() < enters.sum() < len(o)
    for mode in engine.MODES:
        f = engine.render(s, cam, mode, coarse=False)  # every ray walked: the thesis's jump counts
        coarse = engine.render(s, cam, mode)
        assert coarse.stats["coarse"] == engine.KINDS[variant.kind].skips_empty_space
        assert not f.stats["coarse"]
        np.testing.assert_array_equal(coarse.depth, f.depth)
        if mode != "jumps":
            np.testing.assert_array_equal(coarse.rgb, f.rgb)
        assert (coarse.jumps <= f.jumps).all() and coarse.stats["hit_rays"] == f.stats["hit_rays"]
        assert f.rgb.shape == (24, 32, 3) and f.rgb.dtype == np.uint8
        assert f.depth.shape == (24, 32) and f.depth.dtype == np.float32
        assert f.jumps.shape == (24, 32) and f.jumps.dtype == np.int32
        st = f.stats
        for key in ["rays", "aabb_rays", "hit_rays", "jumps_mean", "jumps_max", "seconds", "effects"]:
            assert key in st
        assert st["rays"]["primary"] == 32 * 24 and st["structure"] == variant.kind
        assert st["hit_rays"] == np.isfinite(ref_t).sum()
        assert st["aabb_rays"] == enters.sum()
        np.testing.assert_array_equal(f.jumps.reshape(-1) > 0, enters)
        miss = ~np.isfinite(ref_t)
        if mode != "jumps":
            assert (f.rgb.reshape(-1, 3)[miss] == 255).all()
            assert (f.rgb.reshape(-1, 3)[~miss] != 255).any(axis=1).all()
    png = f.to_png()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="mode"):
        engine.render(s, cam, "xray")


def test_camera_inside_an_occupied_voxel(variant):
    grid = engine.VoxelGrid.from_coords(np.argwhere(np.ones((4, 4, 4))), 4)
    s = variant.build(grid)
    cam = engine.Camera((2.5, 2.5, 2.5), (0, 0, 0), width=8, height=6)
    f = engine.render(s, cam, "shaded")
    assert (f.depth == 0).all()


def _lights_only_scenes(bounds):
    c = np.asarray(bounds, float).mean(axis=0)
    size = float(np.ptp(np.asarray(bounds, float), axis=0).max())
    S, L = engine.Scene, engine.Light
    return [S(), S(smooth_normals=False, ambient=0.0),
            S(lights=(L(direction=(-1, -2, -1)), L(position=tuple(c + [0, size, 0]), intensity=0.5)), ambient=0.3),
            S(lights=(L(position=tuple(c + [0.1 * size, 0.05 * size, 0.2 * size])), L()), color=(255, 10, 40))]


def _assert_fused_frames_are_the_passes(s, cam, scenes, monkeypatch):
    """The whole frame in one kernel (effects.shade_frame), then the fused kernel over the hits
    only (render's rounding after it), then the passes one by one: the same pixels."""
    import sys

    from engine import effects

    framed = [engine.render(s, cam, scene=sc) for sc in scenes]
    # engine.render the attribute is the function; the module is in sys.modules
    render_module = sys.modules["engine.render"]
    with monkeypatch.context() as patch:
        patch.setattr(render_module, "shade_frame", lambda *a: False)
        fused = [engine.render(s, cam, scene=sc) for sc in scenes]
        patch.setattr(render_module, "shade", lambda *a, **kw: effects.shade(*a, **kw, fused=False))
        for sc, e, f in zip(scenes, framed, fused):
            g = engine.render(s, cam, scene=sc)
            np.testing.assert_array_equal(e.rgb, g.rgb)
            np.testing.assert_array_equal(f.rgb, g.rgb)
            assert e.stats["effects"] == f.stats["effects"] == g.stats["effects"]
            assert e.stats["rays"] == f.stats["rays"] == g.stats["rays"]


def test_the_fused_lambert_kernel_is_the_passes_bit_for_bit(variant, monkeypatch):
    """Scenes whose passes are only lights without shadows are shaded by one fused kernel;
    its pixels must be exactly those of the passes run one by one."""
    mesh = engine.load_mesh(ROOT / "models" / "teapot.stl")
    s = variant.build(engine.voxelize(mesh, 64))
    cam = engine.Camera.framing(mesh.bounds, 96, 72)
    _assert_fused_frames_are_the_passes(s, cam, _lights_only_scenes(mesh.bounds), monkeypatch)


def _hostile_normals_grid(n=16, seed=5):
    """Random cells whose normals are the decoder's hard cases: none (the zero vector, shaded
    by the entry face), the axes, the octahedron's equator and seams, near-poles, random."""
    rng = np.random.default_rng(seed)
    coords = np.argwhere(rng.random((n, n, n)) < 0.2)
    special = np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                        [1, 1, 0], [-1, 1, 0], [1, -1, 0], [-1, -1, 0], [1, 0, -1e-9], [0, -1, -1e-12],
                        [1e-9, 1e-9, -1], [1, 1, 1], [-1, -1, -1], [0.5, -0.5, 1e-12], [0, 0, 0]], float)
    normals = rng.normal(size=coords.shape)
    pick = rng.random(len(coords)) < 0.6
    normals[pick] = special[rng.integers(0, len(special), pick.sum())]
    return engine.VoxelGrid(coords, n, ORIGIN, SIZE, normals)


@pytest.mark.parametrize("where", ["outside", "inside a voxel", "on cell planes"])
def test_the_fused_frame_kernel_is_the_passes_on_hostile_normals_and_rays(variant, where, monkeypatch):
    """The frame kernel's branch-free, vectorised shading against the passes: normals that are
    none, axes, seams and folds of the octahedral code; rays that start inside a voxel (no
    entry face) and that run along cell planes; point lights on and off the hit planes; with
    and without smooth normals. Frames of 97x61 pixels: blocks of the kernel
    that are partly hits, all hits and all misses."""
    grid = _hostile_normals_grid()
    s = variant.build(grid)
    lo, hi = ORIGIN, ORIGIN + SIZE * grid.resolution
    centre = (lo + hi) / 2
    cam = _hostile_cameras(grid)[where]
    S, L = engine.Scene, engine.Light
    on_plane = tuple(ORIGIN + SIZE * np.array([8.0, 17.0, 8.0]))
    scenes = [S(), S(smooth_normals=False), S(ambient=0.0, color=(255, 255, 255)),
              S(lights=(L(position=on_plane), L(direction=(0, 0, 1), intensity=0.7),
                        L(position=tuple(centre), intensity=0.4)), ambient=0.15, color=(200, 90, 255)),
              S(lights=(L(position=tuple(lo)), L(position=tuple(hi))), smooth_normals=False)]
    hits = engine.cast_camera(s, cam)
    hit = np.isfinite(hits.t)
    assert 0.05 < hit.mean() <= 1.0
    if where == "inside a voxel":
        assert (hits.face[hit] < 0).any()
    _assert_fused_frames_are_the_passes(s, cam, scenes, monkeypatch)


def _hostile_cameras(grid):
    """Cameras of the hostile-normals grid: outside it (blocks of all misses, some hits and
    all hits), inside one of its voxels (no entry face), and on a corner of cells looking
    along an axis (the middle row and column of rays lie on cell planes)."""
    lo, hi = ORIGIN, ORIGIN + SIZE * grid.resolution
    centre = (lo + hi) / 2
    eye_in = ORIGIN + SIZE * (grid.coords[len(grid.coords) // 2] + 0.5)
    eye_plane = ORIGIN + SIZE * np.array([8.0, 8.0, -4.0])
    return {"outside": engine.Camera(centre + [0.3, 2.1, 9.0], centre, width=97, height=61, fov=70),
            "inside a voxel": engine.Camera(eye_in, eye_in + [1.0, 0.25, -0.5], width=97, height=61, fov=100),
            "on cell planes": engine.Camera(eye_plane, eye_plane + [0.0, 0.0, 1.0], width=97, height=61, fov=80)}


@pytest.mark.parametrize("where", ["outside", "inside a voxel", "on cell planes"])
@pytest.mark.parametrize("smooth", [True, False])
def test_shading_normals_are_the_obvious_formula(variant, where, smooth):
    """The branch-free shading normal every Lambert path shares (``effects.hit_normals``)
    against NumPy written the obvious way: the voxel's decoded normal when smooth and it has
    one, else the entry face's (the dominant axis for a ray that started inside), turned
    towards the viewer."""
    import sys

    from engine import effects
    from engine.normals import _decode_all

    grid = _hostile_normals_grid()
    s = variant.build(grid)
    cam = _hostile_cameras(grid)[where]
    _, d = sys.modules["engine.render"].camera_grid_rays(s, cam)
    hits = engine.cast_camera(s, cam)
    idx = np.flatnonzero(np.isfinite(hits.t))
    got, axis = effects.hit_normals(s, hits, d, idx, smooth)
    d = d[idx]
    rows = np.arange(idx.size)
    face = hits.face[idx].astype(np.int64)
    want_axis = np.where(face >= 0, face, np.argmax(np.abs(d), axis=1))  # argmax: the first on ties
    stored = np.empty((idx.size, 3))
    _decode_all(s.normal_codes[hits.attribute[idx]], stored)
    face_normal = np.zeros((idx.size, 3))
    face_normal[rows, want_axis] = np.where(d[rows, want_axis] > 0.0, -1.0, 1.0)
    use = smooth & stored.any(axis=1)
    want = np.where(use[:, None], stored, face_normal)
    away = want[:, 0] * d[:, 0] + want[:, 1] * d[:, 1] + want[:, 2] * d[:, 2] > 0.0
    want[away] = -want[away]
    np.testing.assert_array_equal(axis, want_axis)
    np.testing.assert_array_equal(got, want)
    assert use.any() == smooth
    if where == "inside a voxel":  # every ray hits the eye's voxel
        assert (face < 0).all()
    else:  # both kinds of normal are under test
        assert not use.all()


def test_a_frame_without_effects_is_flat_albedo_times_ambient(variant):
    """No effect enabled: every hit pixel is round(colour * ambient), every miss the background,
    whatever path render takes to write them (a one-pass kernel for one sample)."""
    mesh = engine.load_mesh(ROOT / "models" / "teapot.stl")
    s = variant.build(engine.voxelize(mesh, 32))
    cam = engine.Camera.framing(mesh.bounds, 61, 37)
    scene = engine.Scene(lights=(), ambient=0.37, color=(255, 121, 3), background=(9, 200, 77))
    frame = engine.render(s, cam, scene=scene)
    assert frame.stats["effects"] == []
    hit = np.isfinite(engine.cast_camera(s, cam).t).reshape(cam.height, cam.width)
    assert 0 < hit.sum() < hit.size
    want = np.where(hit[..., None], np.round(np.array([255, 121, 3]) * 0.37), [9, 200, 77]).astype(np.uint8)
    np.testing.assert_array_equal(frame.rgb, want)
