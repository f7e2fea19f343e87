"""Cameras and frames: every structure renders the same pixels."""
import numpy as np
import pytest

import engine

KINDS = [("array", {}), ("octree", {}), ("k3tree", {"k": 2}), ("k3tree", {"k": 4})]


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


@pytest.mark.parametrize("name,n", [("models/bunny.stl", 64), ("models/teapot.stl", 128),
                                    ("tests/data/Spider_binary.stl", 64), ("models/menger.stl", 64)])
def test_structures_give_identical_frames(name, n):
    root = __import__("pathlib").Path(__file__).parents[2]
    mesh = engine.load_mesh(root / name)
    grid = engine.voxelize(mesh, n)
    cam = engine.Camera.framing(mesh.bounds, 96, 72)
    o, d = cam.rays()
    frames = []
    for kind, opts in KINDS:
        s = engine.build(grid, kind, **opts)
        f = engine.render(s, cam, "depth")
        h = engine.cast(s, o, d)
        np.testing.assert_array_equal(f.depth.reshape(-1), h.t.astype(np.float32))
        frames.append((f, engine.render(s, cam, "shaded"), engine.render(s, cam, "normals")))
    base = frames[0]
    assert np.isfinite(base[0].depth).mean() > 0.1
    for f in frames[1:]:
        np.testing.assert_array_equal(f[0].depth, base[0].depth)
        np.testing.assert_array_equal(f[0].rgb, base[0].rgb)
        np.testing.assert_array_equal(f[1].rgb, base[1].rgb)
        np.testing.assert_array_equal(f[2].rgb, base[2].rgb)


def test_modes_and_stats():
    grid = engine.VoxelGrid.from_coords(np.argwhere(np.ones((4, 4, 4))), 8)
    s = engine.build(grid, "k3tree")
    cam = engine.Camera((4, 4, 20), (4, 4, 0), width=32, height=24)
    for mode in engine.MODES:
        f = engine.render(s, cam, mode)
        assert f.rgb.shape == (24, 32, 3) and f.rgb.dtype == np.uint8
        assert f.depth.shape == (24, 32) and f.depth.dtype == np.float32
        assert f.jumps.shape == (24, 32) and f.jumps.dtype == np.int32
        st = f.stats
        for key in ["rays", "aabb_rays", "hit_rays", "jumps_mean", "jumps_max", "seconds", "effects"]:
            assert key in st
        assert st["rays"]["primary"] == 32 * 24
        assert st["hit_rays"] == np.isfinite(f.depth).sum() > 0
        assert st["aabb_rays"] >= st["hit_rays"]
        assert st["jumps_max"] == f.jumps.max()
        miss = ~np.isfinite(f.depth)
        assert miss.any()
        if mode != "jumps":
            assert (f.rgb[miss] == 255).all()
    png = f.to_png()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="mode"):
        engine.render(s, cam, "xray")


def test_camera_inside_an_occupied_voxel():
    grid = engine.VoxelGrid.from_coords(np.argwhere(np.ones((4, 4, 4))), 4)
    s = engine.build(grid, "octree")
    cam = engine.Camera((2.5, 2.5, 2.5), (0, 0, 0), width=8, height=6)
    f = engine.render(s, cam, "shaded")
    assert (f.depth == 0).all()
