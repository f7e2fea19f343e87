"""Scenes and effects: shadows from both secondary origins, the exact one checked pixel by pixel
against the brute-force reference for every registered structure (directional and point
lights), AO, fog, anti-aliasing, and zero cost when an effect is off."""
import dataclasses
import functools

import numpy as np
import pytest

import engine
from voxref import first_hit, first_hits_bricked


def floor_and_cube(n=16):
    occ = np.zeros((n, n, n), bool)
    occ[:, 0, :] = True          # floor slab, its top face at y = 1
    occ[4:8, 8:12, 4:8] = True   # a cube floating above it
    return engine.VoxelGrid.from_coords(np.argwhere(occ), n)


@pytest.mark.parametrize("origin", ["offset", "face"])
def test_vertical_light_shadow_is_the_cube_footprint(variant, origin):
    grid = floor_and_cube()
    cam = engine.Camera((8.2, 30.0, 25.0), (8.0, 0.0, 8.0), width=120, height=90, fov=50)
    scene = engine.Scene(lights=(engine.Light(direction=(0, -1, 0), shadows=True),), ambient=0.0,
                         smooth_normals=False, color=(200, 200, 200), secondary_origin=origin)
    o, d = cam.rays()
    s = variant.build(grid)
    f = engine.render(s, cam, "shaded", scene)
    h = engine.cast(s, o, d)
    floor_top = (h.voxel[:, 1] == 0) & (h.face == 1)
    assert floor_top.sum() > 1000
    vx, vz = h.voxel[floor_top, 0], h.voxel[floor_top, 2]
    under = (vx >= 4) & (vx < 8) & (vz >= 4) & (vz < 8)
    lum = f.rgb.reshape(-1, 3)[floor_top, 0]
    assert under.any() and (~under).any()
    assert (lum[under] == 0).all()
    assert (lum[~under] == 200).all()
    assert f.stats["rays"]["shadow"] > 0 and "shadows" in f.stats["effects"]


def expected_shading(grid, cam, light, ref):
    """(luminance, lambert, blocked, blocked_without_tmax) per pixel of a shaded frame with one
    light with shadows, ambient 0, white, flat normals, from the reference alone.

    ``ref`` are the reference's primary hits of render's rays. A hit's normal is that of the
    face it entered, towards the eye; the shadow ray leaves from the hit point with the
    face's coordinate set to the face's plane, just after it (exclusive), towards the light:
    a direction (unbounded), or the light's position (tmax = 1 along the vector to it).
    """
    t, v, face = ref
    eye = ((cam.eye - grid.origin) / grid.voxel_size)[None]
    dirs = cam.directions(1.0 / grid.voxel_size)
    m = len(t)
    lum = np.zeros(m)
    lam = np.zeros(m)
    blocked = np.zeros(m, bool)
    blocked_far = np.zeros(m, bool)
    rows = np.flatnonzero(np.isfinite(t) & (face >= 0))
    assert len(rows) == np.isfinite(t).sum()  # the camera is outside every voxel
    a = face[rows]
    p = eye + t[rows, None] * dirs[rows]
    p[np.arange(len(rows)), a] = v[rows, a] + (dirs[rows, a] < 0)
    normal = np.zeros((len(rows), 3))
    normal[np.arange(len(rows)), a] = -np.sign(dirs[rows, a])
    if light.position is not None:
        to_light = (np.asarray(light.position) - grid.origin) / grid.voxel_size - p
        tmax = 1.0
    else:
        to_light = np.broadcast_to(-np.asarray(light.direction) / np.linalg.norm(light.direction), p.shape)
        tmax = np.inf
    unit = to_light / np.linalg.norm(to_light, axis=1)[:, None]
    lam[rows] = np.clip(np.einsum("ij,ij->i", normal, unit), 0.0, None) * light.intensity
    lit = lam[rows] > 0
    r = rows[lit]
    blocked[r] = np.isfinite(first_hits_bricked(grid.coords, p[lit], to_light[lit], exclusive=True,
                                                tmax=tmax)[0])
    blocked_far[r] = np.isfinite(first_hits_bricked(grid.coords, p[lit], to_light[lit], exclusive=True)[0])
    lum = np.where(blocked, 0.0, np.round(255 * np.clip(lam, 0.0, 1.0)))
    return lum, lam, blocked, blocked_far


def assert_shading(f, exp, what):
    lum, lam, blocked, _ = exp
    got = f.rgb.reshape(-1, 3)[:, 0].astype(np.float64)
    hit = np.isfinite(f.depth.reshape(-1))
    assert (got[hit & blocked] == 0).all(), f"{what}: a shadowed pixel is lit"
    assert (got[hit & (lam == 0)] == 0).all(), f"{what}: a pixel facing away from the light is lit"
    bad = np.flatnonzero(hit & ~blocked & (np.abs(got - lum) > 1))
    assert bad.size == 0, f"{what}: pixel {bad[0]} got {got[bad[0]]}, want {lum[bad[0]]} (lit)"


@functools.cache
def directional_scene(seed):
    rng = np.random.default_rng(seed)
    n = 8
    grid = engine.VoxelGrid.from_coords(np.argwhere(rng.random((n, n, n)) < 0.12), n)
    toward = rng.normal(size=3)
    toward /= np.linalg.norm(toward)
    light = engine.Light(direction=tuple(-toward), shadows=True)
    cam = engine.Camera((-6.0, 12.0, 17.0), (4.0, 4.0, 4.0), width=80, height=60)
    ref = first_hits_bricked(grid.coords, ((cam.eye - grid.origin) / grid.voxel_size)[None],
                             cam.directions(1.0 / grid.voxel_size), n=n)
    return grid, light, cam, expected_shading(grid, cam, light, ref)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_directional_shadows_match_brute_force(variant, seed):
    grid, light, cam, exp = directional_scene(seed)
    scene = engine.Scene(lights=(light,), ambient=0.0, smooth_normals=False, color=(255, 255, 255),
                         secondary_origin="face")
    f = engine.render(variant.build(grid), cam, "shaded", scene)
    assert_shading(f, exp, f"seed {seed}")
    assert (exp[1] > 0).sum() > 50 and exp[2].sum() > 10


@functools.cache
def point_light_scene():
    """A floor, a block between it and a point light, and a ceiling beyond the light, on a
    grid away from the world's origin with voxel size 0.37."""
    n = 32
    occ = np.zeros((n, n, n), bool)
    occ[:, 0, :] = True              # the floor, its top face at y = 1
    occ[12:16, 4:6, 12:16] = True    # a block below the light: it shadows the floor
    occ[2:30, 13, 2:30] = True       # a ceiling above the light: beyond it, it shadows nothing
    origin, size = np.array([-3.25, 1.5, 0.125]), 0.37
    grid = engine.VoxelGrid(np.argwhere(occ), n, origin, size)
    light = engine.Light(position=tuple(origin + size * np.array([14.3, 9.2, 14.7])), shadows=True)
    cam = engine.Camera(origin + size * np.array([16.2, 10.1, 36.3]), origin + size * np.array([15.1, 0.0, 14.2]),
                        width=96, height=72, fov=80)
    ref = first_hits_bricked(grid.coords, ((cam.eye - grid.origin) / grid.voxel_size)[None],
                             cam.directions(1.0 / grid.voxel_size), n=n)
    return grid, light, cam, ref, expected_shading(grid, cam, light, ref)


def test_point_light_shadows_stop_at_the_light(variant):
    grid, light, cam, ref, exp = point_light_scene()
    scene = engine.Scene(lights=(light,), ambient=0.0, smooth_normals=False, color=(255, 255, 255),
                         secondary_origin="face")
    f = engine.render(variant.build(grid), cam, "shaded", scene)
    np.testing.assert_array_equal(f.depth.reshape(-1), ref[0].astype(np.float32))
    assert_shading(f, exp, "point light")
    lum, lam, blocked, blocked_far = exp
    floor = np.isfinite(ref[0]) & (ref[1][:, 1] == 0) & (ref[2] == 1)
    # the block casts a shadow on the floor; the ceiling, beyond the light, casts none
    assert (floor & blocked).sum() > 40
    assert (floor & blocked_far & ~blocked).sum() > 500
    assert (f.rgb.reshape(-1, 3)[floor & ~blocked, 0] > 0).all()
    assert f.stats["rays"]["shadow"] > 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_offset_shadow_rays_match_brute_force(seed):
    """Offset origins (faceted normals, so the lift is along the face normal): from 1 voxel
    off the face unless the probe there hits a voxel, from the face otherwise."""
    rng = np.random.default_rng(seed)
    n = 8
    grid = engine.VoxelGrid.from_coords(np.argwhere(rng.random((n, n, n)) < 0.12), n)
    toward = rng.normal(size=3)
    toward /= np.linalg.norm(toward)
    scene = engine.Scene(lights=(engine.Light(direction=tuple(-toward), shadows=True),),
                         ambient=0.0, smooth_normals=False, color=(255, 255, 255), secondary_origin="offset")
    cam = engine.Camera((-6.0, 12.0, 17.0), (4.0, 4.0, 4.0), width=80, height=60)
    o, d = cam.rays()
    s = engine.build(grid, "k3tree")
    f = engine.render(s, cam, "shaded", scene)
    h = engine.cast(s, o, d)
    lum = f.rgb.reshape(-1, 3)[:, 0]
    checked = lifted = 0
    for i in np.flatnonzero(np.isfinite(h.t)):
        a = h.face[i]
        if a < 0:
            continue
        normal = np.zeros(3)
        normal[a] = -np.sign(d[i, a])
        lam = max(0.0, float(normal @ toward))
        p = o[i] + h.t[i] * d[i]
        p[a] = h.voxel[i, a] + (d[i, a] < 0)
        if lam > 0:
            if not np.isfinite(first_hit(grid.coords, p, normal, exclusive=True, tmax=1.0)[0]):
                t_block, _ = first_hit(grid.coords, p + normal, toward)
                lifted += 1
            else:
                t_block, _ = first_hit(grid.coords, p, toward, exclusive=True)
            expect = 0 if np.isfinite(t_block) else int(np.clip(np.round(255 * lam), 0, 255))
            checked += 1
        else:
            expect = 0
        assert lum[i] == expect, (i, lum[i], expect)
    assert checked > 50
    assert f.stats["rays"]["origin"] == checked
    assert lifted > checked // 2


def test_effects_that_are_off_cost_no_rays_in_any_mode():
    grid = floor_and_cube()
    s = engine.build(grid, "k3tree")
    cam = engine.Camera((8.2, 30.0, 25.0), (8.0, 0.0, 8.0), width=40, height=30)
    busy = engine.Scene(lights=(engine.Light(direction=(0, -1, 0), shadows=True),), ao_samples=4,
                        fog=(1.0, (128, 128, 128)))
    busy = dataclasses.replace(busy, ao_blur=2, samples=4)
    for mode in ["depth", "normals", "jumps"]:
        f = engine.render(s, cam, mode, busy)
        assert f.stats["rays"] == {"primary": 1200, "origin": 0, "shadow": 0, "ao": 0}
        assert f.stats["effects"] == [] and f.stats["samples"] == 1
    plain = engine.render(s, cam, "shaded")
    assert plain.stats["rays"] == {"primary": 1200, "origin": 0, "shadow": 0, "ao": 0}
    assert plain.stats["effects"] == ["lambert", "smooth_normals"]
    quiet = dataclasses.replace(busy, ao_blur=0, samples=1)
    f = engine.render(s, cam, "shaded", quiet)
    hits_with_face = f.stats["hit_rays"]
    assert f.stats["rays"]["ao"] == 4 * hits_with_face
    assert f.stats["rays"]["origin"] == hits_with_face  # one probe per hit: AO needs them all
    assert 0 < f.stats["rays"]["shadow"] <= hits_with_face
    assert f.stats["effects"] == ["lambert", "smooth_normals", "offset_origins", "shadows", "ao", "fog"]
    assert f.stats["jumps_ao"] > 0 and f.stats["jumps_shadow"] > 0 and f.stats["jumps_origin"] > 0
    # exact faces: no probe pass, no probe ray
    face = engine.render(s, cam, "shaded", dataclasses.replace(quiet, secondary_origin="face"))
    assert face.stats["rays"]["origin"] == 0 and face.stats["jumps_origin"] == 0
    assert face.stats["effects"] == ["lambert", "smooth_normals", "shadows", "ao", "fog"]
    assert face.stats["rays"]["ao"] == 4 * hits_with_face
    # shadows only: probes only where a shadowed light's term is lit, one shadow ray each
    sun = engine.render(s, cam, "shaded", engine.Scene(lights=busy.lights))
    assert 0 < sun.stats["rays"]["origin"] == sun.stats["rays"]["shadow"] < sun.stats["hit_rays"]
    # the blur casts nothing; anti-aliasing casts samples primary rays a pixel, and the
    # secondary rays of each hit sample
    blurred = engine.render(s, cam, "shaded", dataclasses.replace(quiet, ao_blur=2))
    assert blurred.stats["rays"] == f.stats["rays"]
    assert blurred.stats["effects"] == ["lambert", "smooth_normals", "offset_origins", "shadows", "ao",
                                        "ao_blur", "fog"]
    aa = engine.render(s, cam, "shaded", dataclasses.replace(quiet, samples=4))
    assert aa.stats["rays"]["primary"] == 4 * 1200 and aa.stats["samples"] == 4
    assert aa.stats["rays"]["ao"] == 4 * aa.stats["hit_rays"] and aa.stats["hit_rays"] > 3 * hits_with_face
    assert aa.stats["effects"] == f.stats["effects"]


def test_ao_darkens_only_occluded_pixels():
    n = 16
    occ = np.zeros((n, n, n), bool)
    occ[:, 0, :] = True
    grid = engine.VoxelGrid.from_coords(np.argwhere(occ), n)
    s = engine.build(grid, "octree")
    cam = engine.Camera((8.2, 20.0, 20.0), (8.0, 0.0, 8.0), width=40, height=30)
    base = engine.Scene(lights=(), ambient=1.0)
    a = engine.render(s, cam, "shaded", base)
    b = engine.render(s, cam, "shaded", engine.Scene(lights=(), ambient=1.0, ao_samples=8, ao_radius=4))
    np.testing.assert_array_equal(a.rgb, b.rgb)  # nothing above an open floor
    occ[6:10, 1:3, 6:10] = True
    grid = engine.VoxelGrid.from_coords(np.argwhere(occ), n)
    s = engine.build(grid, "octree")
    c = engine.render(s, cam, "shaded", engine.Scene(lights=(), ambient=1.0, ao_samples=16, ao_radius=4))
    d = engine.render(s, cam, "shaded", base)
    assert (c.rgb <= d.rgb).all() and (c.rgb < d.rgb).any()


def test_fog_pulls_far_pixels_to_the_fog_colour():
    grid = floor_and_cube()
    s = engine.build(grid, "octree")
    cam = engine.Camera((8.2, 6.0, 40.0), (8.0, 0.0, 0.0), width=40, height=30)
    scene = engine.Scene(lights=(), ambient=1.0, color=(255, 255, 255), fog=(3.0, (0, 0, 0)))
    f = engine.render(s, cam, "shaded", scene)
    hit = np.isfinite(f.depth)
    lum = f.rgb[..., 0][hit].astype(float)
    depth = f.depth[hit]
    assert np.corrcoef(lum, depth)[0, 1] < -0.9


@pytest.mark.parametrize("kwargs", [dict(ambient=2.0), dict(ao_samples=-1), dict(ao_radius=0),
                                    dict(fog=(-1, (0, 0, 0))), dict(background=(0, 0, 300)),
                                    dict(lights=("sun",)), dict(secondary_origin="surface"),
                                    dict(ao_blur=-1), dict(ao_blur=9), dict(ao_blur=True),
                                    dict(samples=3), dict(samples=0), dict(samples=4.0), dict(seed=-1)])
def test_bad_scenes(kwargs):
    with pytest.raises(engine.SceneError):
        engine.Scene(**kwargs)
    with pytest.raises(engine.SceneError):
        engine.Light(direction=(0, 0, 0))
