"""Orthographic cameras and named views: the camera's rays, its framing, and every structure's
hits through the coarse pass against the brute-force reference (tests/engine/voxref.py).

An orthographic camera's rays are parallel, each from its own point of the image plane, so
an axis-aligned view makes every ray run along cell planes (two zero direction components,
origins on cell edges when the pixel grid lands on the cells'); those frames are chosen here
with pixel sizes and eyes that are powers of two and halves, so the rays' origins are exact
and really lie on the planes. The coarse pass projects blocks in parallel for them
(``engine.coarse.project_blocks_parallel``): its bounds are checked directly (every ray that
crosses an occupied box lies in a kept tile that starts before and ends after the crossing),
and through the walk (forced on these small frames, ``always_coarse``). The passes that use
hit points (a point light's Lambert term, shadow rays) are checked against an independent
computation from each ray's own origin.
"""
import functools
import sys

import numpy as np
import pytest

import engine
from engine.camera import VIEWS
from engine.coarse import camera_tiles
from hitcheck import assert_hits_equal, assert_tiles_hold, grid_with_normals
from voxref import first_hits, first_hits_bricked


@pytest.fixture
def always_coarse(monkeypatch):
    """The coarse pass on every frame, however small (by default a frame with fewer than 4
    pixels a coarse block skips it; these frames are small to keep the reference cheap)."""
    from engine import coarse
    monkeypatch.setattr(coarse, "PIXELS_PER_BLOCK", 0)


def ortho(eye, target, up=(0, 1, 0), w=32, h=32, height=32.0):
    return engine.Camera(eye, target, up, width=w, height=h, projection="orthographic", ortho_height=height)


# -- the camera ---------------------------------------------------------------------------------

def test_orthographic_rays_are_parallel_from_the_image_plane():
    """Every ray runs along ``forward``; origins lie on the plane through the eye perpendicular to
    it, one pixel (ortho_height / height) apart on ``right`` and ``true_up``, row-major from the
    top-left pixel, the frame's centre at the eye; width by the aspect ratio; samples at the
    pattern's sub-pixel points."""
    cam = engine.Camera((1.0, 2.0, 3.0), (4.0, -1.0, 0.5), (0, 0, 1), width=5, height=3,
                        projection="orthographic", ortho_height=1.5)
    o, d = cam.rays()
    assert o.shape == d.shape == (15, 3)
    np.testing.assert_array_equal(d, np.broadcast_to(cam.forward, (15, 3)))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    np.testing.assert_allclose((o - cam.eye) @ cam.forward, 0.0, atol=1e-15)
    x = (o - cam.eye) @ cam.right
    y = (o - cam.eye) @ cam.true_up
    pixel = 1.5 / 3
    np.testing.assert_allclose(x.reshape(3, 5), np.broadcast_to((np.arange(5) - 2) * pixel, (3, 5)), atol=1e-15)
    np.testing.assert_allclose(y.reshape(3, 5), np.broadcast_to(((1 - np.arange(3)) * pixel)[:, None], (3, 5)),
                               atol=1e-15)
    np.testing.assert_array_equal(o[7], cam.eye)  # the centre pixel of an odd frame
    assert cam.half_extents() == (1.25, 0.75)
    # four samples a pixel: the pattern's points, each frame in turn
    o4 = cam.origins(samples=4)
    for i, (sx, sy) in enumerate(engine.SAMPLE_PATTERNS[4]):
        part = o4[i * 15:(i + 1) * 15]
        np.testing.assert_allclose((part - o) @ cam.right, (sx - 0.5) * pixel, atol=1e-15)
        np.testing.assert_allclose((part - o) @ cam.true_up, -(sy - 0.5) * pixel, atol=1e-15)
    assert cam.directions(2.0, 4).shape == (60, 3)
    # grid coordinates: (p - origin) / size, exactly what engine.cast makes of the world point
    origin, size = np.array([-3.25, 1.5, 0.125]), 0.37
    np.testing.assert_array_equal(cam.origins(origin, size), (o - origin) / size)
    # by default ortho_height is the perspective view's height at the target
    dflt = engine.Camera((0, 0, 10), (0, 0, 0), fov=90, projection="orthographic")
    assert dflt.ortho_height == pytest.approx(20.0)
    assert "orthographic" in repr(dflt) and "ortho_height" not in repr(engine.Camera((0, 0, 1), (0, 0, 0)))


@pytest.mark.parametrize("kwargs,msg", [
    (dict(projection="fisheye"), "projection must be one of perspective, orthographic"),
    (dict(projection="orthographic", ortho_height=0.0), "ortho_height must be finite, > 0"),
    (dict(projection="orthographic", ortho_height=-2.0), "ortho_height must be finite, > 0"),
    (dict(projection="orthographic", ortho_height=float("nan")), "ortho_height must be finite, > 0"),
    (dict(projection="orthographic", ortho_height=float("inf")), "ortho_height must be finite, > 0"),
    (dict(projection="orthographic", ortho_height=1e300), "ortho_height must be finite, > 0"),
    (dict(projection="orthographic", ortho_height="tall"), "ortho_height must be a number"),
    (dict(ortho_height=3.0), "orthographic cameras only"),
])
def test_orthographic_camera_errors(kwargs, msg):
    with pytest.raises(engine.CameraError, match=msg):
        engine.Camera((0, 0, 5), (0, 0, 0), **kwargs)


def test_view_and_framing_errors():
    box = [[0, 0, 0], [1, 2, 3]]
    with pytest.raises(engine.CameraError, match="view must be one of iso, front, back, right, left, top, bottom"):
        engine.Camera.view(box, "side")
    with pytest.raises(engine.CameraError, match="up_axis"):
        engine.Camera.view(box, "front", up_axis="x")
    with pytest.raises(engine.CameraError, match="projection"):
        engine.Camera.framing(box, projection="parallel")
    with pytest.raises(engine.CameraError, match="orthographic cameras only"):
        engine.Camera.framing_with(box, ortho_height=2.0)


#: view -> (forward, true up, right) as the convention states them (y up)
CONVENTION = {
    "front": ((0, 0, -1), (0, 1, 0), (1, 0, 0)),
    "back": ((0, 0, 1), (0, 1, 0), (-1, 0, 0)),
    "right": ((-1, 0, 0), (0, 1, 0), (0, 0, -1)),
    "left": ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
    "top": ((0, -1, 0), (0, 0, -1), (1, 0, 0)),
    "bottom": ((0, 1, 0), (0, 0, 1), (1, 0, 0)),
}


@pytest.mark.parametrize("up_axis", ["y", "z"])
def test_named_views_follow_the_documented_convention(up_axis):
    """front looks along -z with +y up and +x right, right along -x (front on the left), top down
    with -z up, and so on (``engine.camera.VIEWS``); iso from (1, 1, 1) with +y up. With
    up_axis z the whole table is turned by (x, y, z) -> (x, -z, y): front looks along +y, +z up."""
    turn = (lambda v: np.array(v, float)) if up_axis == "y" else (lambda v: np.array([v[0], -v[2], v[1]], float))
    box = np.array([[-1.0, 2.0, 0.5], [3.0, 2.5, 4.0]])
    assert set(VIEWS) == set(CONVENTION) | {"iso"}
    for name, (f, u, r) in CONVENTION.items():
        for projection in ("perspective", "orthographic"):
            cam = engine.Camera.view(box, name, 40, 30, projection=projection, up_axis=up_axis)
            np.testing.assert_allclose(cam.forward, turn(f), atol=1e-15, err_msg=name)
            np.testing.assert_allclose(cam.true_up, turn(u), atol=1e-15, err_msg=name)
            np.testing.assert_allclose(cam.right, turn(r), atol=1e-15, err_msg=name)
            np.testing.assert_allclose(cam.target, box.mean(axis=0), err_msg=name)
            assert cam.projection == projection
    iso = engine.Camera.view(box, "iso", projection="orthographic", up_axis=up_axis)
    np.testing.assert_allclose(-iso.forward, turn((1, 1, 1)) / np.sqrt(3), atol=1e-15)
    assert iso.true_up @ turn((0, 1, 0)) > 0.8  # the world's up is up in the picture


def _corners(box):
    return np.array([[box[i][0], box[j][1], box[k][2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)


@pytest.mark.parametrize("size", [(64, 48), (30, 90), (50, 50)])
def test_orthographic_framing_fits_the_box_with_the_margin(size):
    """The whole box projects inside the frame less the margin on each side, touching it on one
    axis (the smallest such ortho_height), for every named view and a free direction, with
    the image plane in front of every corner (no part of the box is behind the rays' origins)."""
    w, h = size
    box = np.array([[-3.0, 0.25, 10.0], [5.0, 2.0, 13.5]])
    margin = 0.07
    for view in [*VIEWS, None]:
        cam = engine.Camera.framing(box, w, h, margin=margin, projection="orthographic", view=view,
                                    direction=(0.3, -1.0, 0.6))
        assert cam.orthographic
        rel = _corners(box) - cam.eye
        x = np.abs(rel @ cam.right)
        y = np.abs(rel @ cam.true_up)
        half_w, half_h = cam.half_extents()
        assert half_w / half_h == pytest.approx(w / h)
        assert (x <= half_w * (1 - 2 * margin) * (1 + 1e-12)).all() and (y <= half_h * (1 - 2 * margin) * (1 + 1e-12)).all()
        assert max(x.max() / half_w, y.max() / half_h) == pytest.approx(1 - 2 * margin)  # tight
        assert ((rel @ cam.forward) > 0).all(), view
        np.testing.assert_allclose(cam.target, box.mean(axis=0))
    # perspective named views are the framing rule's too: every corner inside the margin
    for view in VIEWS:
        cam = engine.Camera.view(box, view, w, h, margin=margin)
        rel = _corners(box) - cam.eye
        z = rel @ cam.forward
        tan_v = np.tan(np.radians(cam.fov) / 2) * (1 - 2 * margin)
        assert (np.abs(rel @ cam.true_up) / z <= tan_v * (1 + 1e-9)).all()
        assert (np.abs(rel @ cam.right) / z <= tan_v * w / h * (1 + 1e-9)).all()


def test_perspective_framing_is_unchanged():
    """Camera.framing without the new arguments is the camera it always was: the eyes below were
    computed by the engine before orthographic cameras existed (main at f60908a), and a
    named view's perspective camera is framing's with that view's direction and up."""
    box = [[-0.0945716, 0.0333891, -0.0618736], [0.0609346, 0.186643, 0.0586895]]  # the bunny's
    cam = engine.Camera.framing(box, 640, 480)
    assert cam.eye.tolist() == [0.1219764548487881, 0.22105201387903048, 0.1927208867883033]
    assert cam.projection == "perspective" and cam.ortho_height is None
    front = engine.Camera.view(box, "front", 64, 48)
    assert front.eye.tolist() == [-0.016818500000000004, 0.11001605, 0.20615813403226663]
    assert engine.Camera.framing(box, 64, 48, direction=(0, 0, 1)).eye.tolist() == front.eye.tolist()
    up_z = engine.Camera.framing_with(box, up=(0, 0, 1), width=64, height=48)
    assert up_z.eye.tolist() == cam.eye.tolist() and up_z.up.tolist() == [0.0, 0.0, 1.0]
    ov = engine.Camera.framing_with(box, view="top", projection="orthographic", ortho_height=0.5, width=20, height=10)
    assert ov.ortho_height == 0.5 and ov.orthographic
    np.testing.assert_allclose(ov.forward, (0, -1, 0), atol=1e-15)


# -- every ray exact, through the coarse pass -------------------------------------------------

N = 16


@functools.cache
def scene_grid():
    """Random cells (15 %), a solid block and a floor with a hole: depth steps, ties on block
    faces, cells on the grid's faces."""
    rng = np.random.default_rng(30)
    occ = rng.random((N, N, N)) < 0.15
    occ[4:9, 5:11, 3:7] = True
    occ[:, 0, :] = True
    occ[6:9, 0, 6:9] = False
    occ[0, :, 0] = occ[N - 1, :, N - 1] = True
    return grid_with_normals(np.argwhere(occ), N, seed=30)


def frame_cameras():
    """(name, camera) in grid units: axis-aligned views whose rays run along cell edges or
    planes (pixels of 1 cell, origins on integers or halves: exact), views from inside the
    grid and from an occupied cell, oblique and far ones. w = h = 32, ortho_height 32: pixel
    centres at the eye + (col - 15.5, 15.5 - row)."""
    box = [[0, 0, 0], [N, N, N]]
    return [
        # rays along z on cell edges (x and y integers, -8..23: through the grid and past it)
        ("front, rays on cell edges", ortho((7.5, 7.5, 40.0), (7.5, 7.5, 0.0))),
        ("back, rays on cell edges", ortho((8.5, 7.5, -30.0), (8.5, 7.5, 5.0))),
        # along -x: y on cell planes (integers), z between them (quarters)
        ("right, rays on y planes", ortho((40.0, 7.5, 7.25), (0.0, 7.5, 7.25))),
        ("left, rays on cell edges", ortho((-9.0, 7.5, 8.5), (3.0, 7.5, 8.5))),
        # looking down with -z up: x = col - 8, z = row - 8
        ("top, rays on cell edges", ortho((7.5, 40.0, 7.5), (7.5, 0.0, 7.5), up=(0, 0, -1))),
        # from inside the grid, the image plane on the cell plane y = 5 (rays start on it)
        ("bottom, from inside, on a cell plane", ortho((7.5, 5.0, 7.5), (7.5, 20.0, 7.5), up=(0, 0, 1))),
        # the image plane through occupied cells, rays along +z from inside the solid block
        ("front, from inside the block", ortho((6.5, 7.5, 4.5), (6.5, 7.5, 20.0), w=16, h=16, height=16.0)),
        # rays with one zero component (z): the plane's up is +z
        ("diagonal, z planes", ortho((30.0, 30.0, 7.5), (0.0, 0.0, 7.5), up=(0, 0, 1))),
        ("iso, framed", engine.Camera.view(box, "iso", 40, 30, projection="orthographic")),
        ("top, framed, odd size", engine.Camera.view(box, "top", 37, 23, projection="orthographic")),
        ("oblique, inside, large blocks", engine.Camera((7.3, 9.1, 6.2), (0.0, 2.0, 13.0), width=40, height=30,
                                                        projection="orthographic", ortho_height=5.0)),
        ("far away", engine.Camera((4e5, 2.5e5, -3e5), (8.0, 8.0, 8.0), width=40, height=30,
                                   projection="orthographic", ortho_height=30.0)),
    ]


@functools.cache
def frame_reference(k):
    cam = frame_cameras()[k][1]
    o, d = cam.rays()
    return first_hits_bricked(scene_grid().coords, o, d, n=N)


@pytest.mark.parametrize("k", range(len(frame_cameras())), ids=[n for n, _ in frame_cameras()])
def test_orthographic_frames_match_the_reference(variant, k, always_coarse):
    """Every structure's t, voxel and entry face for every ray of the orthographic frame, through
    the coarse pass where the structure has one, are the brute-force reference's; the depth
    frame is the reference's t."""
    name, cam = frame_cameras()[k]
    grid = scene_grid()
    s = variant.build(grid)
    ref = frame_reference(k)
    o, d = cam.rays()
    hit = np.isfinite(ref[0])
    assert hit.any(), name
    h = engine.cast_camera(s, cam)
    assert_hits_equal(s, h, ref, o, d, name)
    f = engine.render(s, cam, "depth")
    assert f.stats["coarse"] == s.skips_empty_space, name
    np.testing.assert_array_equal(f.depth, ref[0].astype(np.float32).reshape(cam.height, cam.width), err_msg=name)
    assert f.stats["rays"]["primary"] == cam.width * cam.height
    assert f.stats["hit_rays"] == int(hit.sum())
    assert_hits_equal(s, engine.cast_camera(s, cam, coarse=False), ref, o, d, f"{name}, no coarse pass")


def test_edge_views_really_run_on_cell_edges():
    """The adversarial frames are what they claim: the first view's rays have two zero direction
    components and integer x and y; the plane of the view from inside lies on y = 5."""
    cams = dict(frame_cameras())
    o, d = cams["front, rays on cell edges"].rays()
    assert (d[:, :2] == 0).all() and (o[:, :2] == np.round(o[:, :2])).all()
    assert o[:, 0].min() == -8 and o[:, 0].max() == 23
    o, d = cams["top, rays on cell edges"].rays()
    assert (d[:, [0, 2]] == 0).all() and (o[:, [0, 2]] == np.round(o[:, [0, 2]])).all()
    o, d = cams["bottom, from inside, on a cell plane"].rays()
    assert (o[:, 1] == 5.0).all()
    o, _ = cams["front, from inside the block"].rays()
    assert (o[:, 2] == 4.5).all()
    assert (frame_reference(6)[0] == 0).any()  # some rays start in an occupied cell: t = 0


PLACED_ORIGIN = np.array([-3.25, 1.5, 0.125])


@pytest.mark.parametrize("size", [0.5, 0.37])
def test_placed_grid_orthographic_frames(variant, size, always_coarse):
    """The world-to-grid mapping: on a grid at PLACED_ORIGIN with voxels of ``size`` the frame's
    rays are (p - origin) / size and forward / size in grid units, exactly what engine.cast
    makes of cam.rays() (the same hits bit for bit), and the reference's. With voxels of 0.5
    the top view's rays still run on cell edges; with 0.37 the tiles' bounds are scaled."""
    grid0 = scene_grid()
    grid = engine.VoxelGrid(grid0.coords, N, PLACED_ORIGIN, size, grid0.normals, _sorted=True)
    s = variant.build(grid)
    eye = PLACED_ORIGIN + size * np.array([7.5, 40.0, 7.5])
    cams = [engine.Camera(eye, PLACED_ORIGIN + size * np.array([7.5, 0.0, 7.5]), (0, 0, -1), width=32, height=32,
                          projection="orthographic", ortho_height=32 * size),
            engine.Camera.view(PLACED_ORIGIN + size * np.array([[0, 0, 0], [N, N, N]]), "iso", 40, 30,
                               projection="orthographic")]
    for cam in cams:
        o, d = cam.rays()
        go, gd = cam.origins(grid.origin, grid.voxel_size), d / grid.voxel_size
        if size == 0.5 and cam is cams[0]:
            assert (go[:, [0, 2]] == np.round(go[:, [0, 2]])).all() and (gd[:, [0, 2]] == 0).all()
        ref = first_hits_bricked(grid.coords, go, gd, n=N)
        h = engine.cast_camera(s, cam)
        assert_hits_equal(s, h, ref, go, gd, f"placed {size}")
        c = engine.cast(s, o, d)
        for field in ("t", "voxel", "attribute", "face"):
            np.testing.assert_array_equal(getattr(c, field), getattr(h, field), err_msg=field)
        f = engine.render(s, cam, "depth")
        assert f.stats["coarse"] == s.skips_empty_space
        np.testing.assert_array_equal(f.depth, ref[0].astype(np.float32).reshape(cam.height, cam.width))


# -- the coarse pass's bounds, directly -----------------------------------------------------------

def _slab_per_ray(o, d, lo, hi):
    """(entry, exit) times of each ray (own origin) through each box [lo, hi) (slab test)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        a = (lo[None] - o[:, None]) * inv[:, None]
        b = (hi[None] - o[:, None]) * inv[:, None]
    zero = (d == 0)[:, None, :]
    inside = (lo[None] <= o[:, None]) & (o[:, None] <= hi[None])
    near = np.where(zero, np.where(inside, -np.inf, np.inf), np.minimum(a, b)).max(axis=2)
    far = np.where(zero, np.where(inside, np.inf, -np.inf), np.maximum(a, b)).min(axis=2)
    return near, far


def _crossings(s, cam, samples, lo, side):
    """(tmin, tfar, tile of each ray, crossing rays, crossed boxes, entries, exits) of the
    camera's coarse pass and of the boxes [lo, lo + side) its rays cross after their origins."""
    order, bounds, tmin, tfar = camera_tiles(s, cam, cam.eye, 1.0, samples)[:4]
    o, d = cam.origins(samples=samples), cam.directions(1.0, samples)
    tile = np.empty(len(d), np.int64)
    tile[order] = np.repeat(np.arange(len(bounds) - 1), np.diff(bounds))
    t0, t1 = _slab_per_ray(o, d, lo, lo + side)
    ray, box = np.nonzero(t1 > np.maximum(t0, 0.0) + 1e-7)
    return tmin, tfar, tile, ray, box, np.maximum(t0[ray, box], 0.0), t1[ray, box]


@pytest.mark.parametrize("samples", [1, 4])
def test_parallel_tile_bounds_hold_for_every_cell_a_ray_crosses(samples, always_coarse):
    """``project_blocks_parallel``'s promise checked directly (not through the walk, which a
    missed block could agree with by luck): separate cells (the blocks are the cells at
    32^3), orthographic cameras in random directions with image planes from 0.3 to 3 cells
    before a cell's centre (so planes cut through blocks) and through cells, frames of 2.5 to
    40 cells (blocks covering many tiles and a few)."""
    n = 32
    rng = np.random.default_rng(31)
    cells = rng.integers(2, n - 2, (24, 3)) // 3 * 3
    s = engine.build(grid_with_normals(cells, n, seed=6), "octree")
    blocks, shift = s.coarse_blocks(128)
    assert shift == 0
    lo = blocks[:, :3].astype(np.float64)
    checked = 0
    culled = 0.0
    for k, c in enumerate(cells[:20]):
        view = rng.normal(size=3)
        view /= np.linalg.norm(view)
        eye = c + 0.5 - view * rng.uniform(-0.4, 3.0)  # from 3 cells before the cell to inside it
        cam = engine.Camera(eye, eye + view, (0, 1, 0) if abs(view[1]) < 0.9 else (1, 0, 0),
                            width=40 + k % 3, height=30, projection="orthographic",
                            ortho_height=(2.5, 9.0, 40.0)[k % 3])
        tmin, tfar, tile, ray, _, enter, leave = _crossings(s, cam, samples, lo, 1.0)
        assert_tiles_hold(tmin, tfar, tile, ray, enter, leave, f"eye {eye}, view {view}")
        checked += len(ray)
        culled += np.isinf(tmin).mean()
    assert checked > 1500
    assert culled > 0  # some tiles are culled: the pass does more than start every ray at 0


@pytest.mark.parametrize("levels, seed", [(1, 12), (2, 14)])
def test_parallel_tile_bounds_hold_for_refined_blocks(levels, seed, always_coarse):
    """Blocks of 2**levels cells (n = 128 * 2**levels), each with one occupied cell, seen by
    orthographic frames a few blocks wide, so a block covers many tiles and is projected as
    its occupied children (and at two levels theirs): every crossing of an occupied cell lies
    in a kept tile that starts no later and ends no earlier, and the refined starts are later
    than the block's own near side somewhere (the refinement is used)."""
    scale = 2 ** levels
    n = 128 * scale
    rng = np.random.default_rng(seed)
    blocks = rng.integers(2, 126, (30, 3)) // 4 * 4
    cells = blocks * scale + rng.integers(0, scale, blocks.shape)
    s = engine.build(grid_with_normals(cells, n, seed=seed), "octree")
    b, shift = s.coarse_blocks(128)
    assert shift == levels
    checked = 0
    tighter = 0
    for k, c in enumerate(cells[:20]):
        view = rng.normal(size=3)
        view /= np.linalg.norm(view)
        eye = c + 0.5 - view * rng.uniform(1.0, 4.0) * scale
        cam = engine.Camera(eye, eye + view, (0, 1, 0) if abs(view[1]) < 0.9 else (1, 0, 0), width=80, height=60,
                            projection="orthographic", ortho_height=1.5 * scale)
        tmin, tfar, tile, ray, _, enter, leave = _crossings(s, cam, 1, cells.astype(np.float64), 1.0)
        assert_tiles_hold(tmin, tfar, tile, ray, enter, leave, f"cells, eye {eye}")
        checked += len(ray)
        # the tiles' starts against the near side of each whole block the rays cross
        tmin, _, tile, ray, _, enter, _ = _crossings(s, cam, 1, (blocks * scale).astype(np.float64), float(scale))
        tighter += int((tmin[tile[ray]] > enter + 1e-6).sum())
    assert checked > 1000
    assert tighter > 0


def test_coarse_pass_saves_work_on_orthographic_frames(always_coarse):
    """The pass runs on orthographic frames and does its job: the same hits in fewer jumps."""
    s = engine.build(scene_grid(), "octree")
    cam = engine.Camera.view([[0, 0, 0], [N, N, N]], "iso", 48, 40, projection="orthographic")
    with_pass = engine.render(s, cam, "depth")
    without = engine.render(s, cam, "depth", coarse=False)
    assert with_pass.stats["coarse"] and not without.stats["coarse"]
    np.testing.assert_array_equal(with_pass.depth, without.depth)
    assert with_pass.stats["jumps_mean"] < without.stats["jumps_mean"]


def test_tiny_pixels_skip_the_coarse_pass(always_coarse):
    """Pixels narrower than the bounds' rounding margin allows (``ORTHO_MIN_PIXEL``) skip the pass
    and still give the reference's hits."""
    s = engine.build(scene_grid(), "octree")
    cam = engine.Camera((3e6, 7.25, 5.75), (0, 7.25, 5.75), width=16, height=12, projection="orthographic",
                        ortho_height=1e-5)
    f = engine.render(s, cam, "depth")
    assert not f.stats["coarse"]
    o, d = cam.rays()
    ref = first_hits(scene_grid().coords, o, d, n=N)
    np.testing.assert_array_equal(f.depth.reshape(-1), ref[0].astype(np.float32))
    assert np.isfinite(ref[0]).all()


# -- modes and effects --------------------------------------------------------------------------

@functools.cache
def floor_grid():
    """A floor (y = 0) with two pillars and a slab over part of it: shadows from a point light."""
    n = 16
    occ = np.zeros((n, n, n), bool)
    occ[:, 0, :] = True
    occ[3:5, 1:9, 3:5] = True
    occ[9:13, 6, 8:13] = True
    return engine.VoxelGrid.from_coords(np.argwhere(occ), n)


def test_every_mode_renders_orthographic_frames(always_coarse):
    """depth, normals, jumps and shaded (anti-aliased too) frames of an orthographic camera:
    shapes, stats, and the depth as the reference's distance from each ray's own origin."""
    s = engine.build(scene_grid(), "k3tree")
    cam = engine.Camera.view([[0, 0, 0], [N, N, N]], "front", 24, 18, projection="orthographic")
    o, d = cam.rays()
    ref = first_hits(scene_grid().coords, o, d, n=N)
    for mode in engine.MODES:
        f = engine.render(s, cam, mode)
        assert f.rgb.shape == (18, 24, 3) and f.stats["mode"] == mode and f.stats["coarse"]
        np.testing.assert_array_equal(f.depth.reshape(-1), ref[0].astype(np.float32), err_msg=mode)
        assert f.stats["hit_rays"] == int(np.isfinite(ref[0]).sum())
        assert f.jump_summary()["rays"] == 24 * 18 and f.jumps.max() > 0
    f = engine.render(s, cam, scene=engine.Scene(samples=4))
    assert f.stats["rays"]["primary"] == 4 * 24 * 18
    # the nearest of each pixel's samples, each from its own point of the plane
    o4, d4 = cam.origins(samples=4), cam.directions(1.0, 4)
    ref4 = first_hits(scene_grid().coords, o4, d4, n=N)[0].reshape(4, -1).min(axis=0)
    np.testing.assert_array_equal(f.depth.reshape(-1), ref4.astype(np.float32))


def _lit_reference(grid, cam, light, ambient, color, shadows):
    """Independent per-pixel colours of a frame lit by one point light (entry-face normals, the
    exact faces as secondary origins): the hit point from each ray's own origin, the face's
    coordinate on its plane, the Lambert term, and (``shadows``) the brute-force reference's
    exclusive ray from the hit point to the light. Returns (rgb (rays, 3), shadowed mask)."""
    o, d = cam.rays()
    t, v, face = first_hits(grid.coords, o, d, n=grid.resolution)
    hit = np.isfinite(t)
    assert (face[hit] >= 0).all()
    rows = np.flatnonzero(hit)
    a = face[rows]
    p = o[rows] + t[rows, None] * d[rows]
    p[np.arange(rows.size), a] = v[rows, a] + (d[rows, a] < 0)
    nrm = np.zeros((rows.size, 3))
    nrm[np.arange(rows.size), a] = np.where(d[rows, a] > 0, -1.0, 1.0)
    to_light = np.asarray(light, float)[None] - p
    unit = to_light / np.linalg.norm(to_light, axis=1)[:, None]
    lam = np.clip(np.einsum("ij,ij->i", nrm, unit), 0.0, None)
    shadowed = np.zeros(len(t), bool)
    if shadows:
        lit = np.flatnonzero(lam > 0)
        ts = first_hits(grid.coords, p[lit], to_light[lit], exclusive=True, tmax=1.0, n=grid.resolution)[0]
        blocked = np.isfinite(ts)
        lam[lit[blocked]] = 0.0
        shadowed[rows[lit[blocked]]] = True
    shade = np.clip(ambient + (1.0 - ambient) * lam, 0.0, 1.0)
    rgb = np.full((len(t), 3), 255.0)
    rgb[rows] = np.clip(np.round(np.asarray(color, float)[None] * shade[:, None]), 0, 255)
    return rgb, shadowed


@pytest.mark.parametrize("shadows", [False, True])
def test_point_light_and_shadows_use_each_rays_own_origin(shadows, monkeypatch, always_coarse):
    """A point light's Lambert term (the fused kernel without shadows, the passes with them) and
    its shadow rays start from each hit point, o + t d from the ray's own origin on the image
    plane: the pixels are the independent computation's (to one unit of rounding), the fused
    kernel's are the passes' bit for bit, and there are lit and shadowed pixels."""
    grid = floor_grid()
    s = engine.build(grid, "octree")
    cam = engine.Camera.view([[0, 0, 0], [16, 10, 16]], "iso", 48, 36, projection="orthographic")
    light = (12.5, 14.0, 2.5)
    scene = engine.Scene(lights=(engine.Light(position=light, shadows=shadows),), ambient=0.25,
                         smooth_normals=False, secondary_origin="face", color=(200, 180, 160))
    f = engine.render(s, cam, scene=scene)
    want, shadowed = _lit_reference(grid, cam, light, 0.25, (200, 180, 160), shadows)
    got = f.rgb.reshape(-1, 3).astype(np.float64)
    assert np.abs(got - want).max() <= 1, np.argwhere(np.abs(got - want).max(axis=1) > 1)[:5]
    assert f.stats["effects"] == (["lambert", "shadows"] if shadows else ["lambert"])
    if shadows:
        assert shadowed.sum() > 30 and f.stats["rays"]["shadow"] > 0
    else:  # the fused kernel, whole frame and over the hits, against the passes one by one
        from engine import effects
        render_module = sys.modules["engine.render"]
        monkeypatch.setattr(render_module, "shade_frame", lambda *a: False)
        np.testing.assert_array_equal(engine.render(s, cam, scene=scene).rgb, f.rgb)
        monkeypatch.setattr(render_module, "shade", lambda *a, **kw: effects.shade(*a, **kw, fused=False))
        np.testing.assert_array_equal(engine.render(s, cam, scene=scene).rgb, f.rgb)


def test_offset_origins_ao_and_fog_on_orthographic_frames(always_coarse):
    """The default secondary origins (lifted off the face from each hit point), AO and fog work on
    an orthographic frame: the same pixels through every skipping structure, fog darkening by
    the distance from the image plane, and no light through the floor from below."""
    grid = floor_grid()
    scene = engine.Scene(lights=(engine.Light(direction=(-0.3, -1.0, 0.4), shadows=True),), ao_samples=4,
                         ao_blur=1, fog=(0.8, (0, 0, 0)))
    cam = engine.Camera.view([[0, 0, 0], [16, 10, 16]], "iso", 40, 30, projection="orthographic")
    frames = [engine.render(engine.build(grid, kind), cam, scene=scene) for kind in ("octree", "k3tree", "array")]
    for f in frames[1:]:
        np.testing.assert_array_equal(f.rgb, frames[0].rgb)
    f = frames[0]
    assert f.stats["rays"]["shadow"] > 0 and f.stats["rays"]["ao"] > 0 and f.stats["effects"][-1] == "fog"
    no_fog = engine.render(engine.build(grid, "octree"), cam, scene=engine.Scene(
        lights=scene.lights, ao_samples=4, ao_blur=1))
    hit = np.isfinite(f.depth)
    # fog towards black by exp(-0.8 t / 16): every hit pixel darker, the farther the darker
    bright = hit & (no_fog.rgb.astype(float).sum(axis=2) > 150)  # rounding small against the value
    assert bright.sum() > 100
    ratio = f.rgb[bright].astype(float).sum(axis=1) / no_fog.rgb[bright].astype(float).sum(axis=1)
    assert np.abs(ratio - np.exp(-0.8 * f.depth[bright] / 16)).max() < 0.03
    # seen from below (the floor's underside), a light from above leaves it dark: ambient only
    below = engine.Camera.view([[0, 0, 0], [16, 10, 16]], "bottom", 24, 24, projection="orthographic")
    g = engine.render(engine.build(grid, "octree"), below, scene=engine.Scene(
        lights=(engine.Light(direction=(0.0, -1.0, 0.0), shadows=True),), ambient=0.2, smooth_normals=False))
    hit = np.isfinite(g.depth)
    assert hit.mean() > 0.75
    np.testing.assert_array_equal(g.rgb[hit], np.round(np.array([200, 200, 210]) * 0.2).astype(np.uint8)[None]
                                  .repeat(hit.sum(), axis=0))
