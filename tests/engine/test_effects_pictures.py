"""Pictures a user keeps (issue 13): no acne on lit curved surfaces, no light through closed
walls, AO that converges without banding, anti-aliased edges; the same in every structure.
The walls and plates again on the contour surface (issue 28), whose shadow and AO rays leave
from the contour hit, inside its voxel's box."""
import dataclasses
import math

import numpy as np
import pytest

import engine
from engine.contour import CONTOUR_FACE

SUN = (-0.6, -1.0, -0.5)
TOWARD = -np.asarray(SUN) / np.linalg.norm(SUN)


def uv_sphere(rows=48, cols=96, radius=1.0):
    """A closed triangulated sphere (latitude-longitude), outward winding."""
    th = np.linspace(0.0, math.pi, rows + 1)
    ph = np.linspace(0.0, 2.0 * math.pi, cols + 1)
    v = np.stack([np.sin(th)[:, None] * np.cos(ph)[None, :], np.cos(th)[:, None] * np.ones_like(ph)[None, :],
                  np.sin(th)[:, None] * np.sin(ph)[None, :]], axis=-1) * radius
    a, b, c, d = v[:-1, :-1], v[:-1, 1:], v[1:, 1:], v[1:, :-1]
    tris = np.concatenate([np.stack([a, c, b], -2).reshape(-1, 3, 3), np.stack([a, d, c], -2).reshape(-1, 3, 3)])
    return engine.Mesh(tris[np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1) > 0])


@pytest.fixture(scope="module")
def sphere():
    return uv_sphere()


@pytest.fixture(scope="module")
def sphere128(sphere):
    """The sphere at 128 with contours (its voxel frames are those of a grid without)."""
    return engine.build(engine.voxelize(sphere, 128, contours=True), "k3tree")


def box_mesh(lo, hi):
    """The 12 triangles of the closed box [lo, hi], outward winding."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = np.array([[(hi if (i >> a) & 1 else lo)[a] for a in range(3)] for i in range(8)])
    quads = [(0, 2, 6, 4), (1, 5, 7, 3), (0, 4, 5, 1), (2, 3, 7, 6), (0, 1, 3, 2), (4, 6, 7, 5)]
    return np.array([t for q in quads for t in ((c[q[0]], c[q[1]], c[q[2]]), (c[q[0]], c[q[2]], c[q[3]]))])


def sun_only(origin, shadows=True):
    return engine.Scene(lights=(engine.Light(direction=SUN, shadows=shadows),), ambient=0.0,
                        color=(255, 255, 255), secondary_origin=origin)


@pytest.mark.parametrize("n", [64, 128, 256])
def test_no_acne_on_the_lit_side_of_a_sphere(sphere, n):
    """A convex sphere under a sun shadows nothing on itself: on its truly lit side (true
    normal within 84 degrees of the light) no pixel that the sun lights may turn black when
    shadows are on (an acne speck). The exact faces do show the voxel staircase's own shadow
    there (the acne this default removes)."""
    s = engine.build(engine.voxelize(sphere, n), "k3tree")
    cam = engine.Camera.framing(sphere.bounds, 160, 120, fov=40, direction=(0.2, 0.35, 1.0))
    o, d = cam.rays()
    share = {}
    for origin in ("offset", "face"):
        f = engine.render(s, cam, "shaded", sun_only(origin))
        unshadowed = engine.render(s, cam, "shaded", sun_only(origin, shadows=False))
        t = f.depth.reshape(-1).astype(np.float64)
        hit = np.isfinite(t)
        p = o[hit] + t[hit, None] * d[hit]
        lit = (p / np.linalg.norm(p, axis=1)[:, None]) @ TOWARD > 0.1
        lit &= unshadowed.rgb.reshape(-1, 3)[hit, 0] > 0
        speck = f.rgb.reshape(-1, 3)[hit, 0] == 0
        assert lit.sum() > 3000
        share[origin] = (speck & lit).sum() / lit.sum()
    assert share["offset"] == 0.0, share
    assert share["face"] > 0.02, share  # the test sees acne where there is some


def test_contour_acne_on_the_lit_side_of_a_sphere(sphere, sphere128):
    """The acne test on the contours at 128: rays from the contour hit itself, lifted 1 voxel
    along the slab's normal, traced against the contours. Their bumps (a neighbour's slab
    standing above the hit's plane, where a probe stops) leave a few specks: at most 0.3 %
    of the truly lit pixels (measured 0.12 %), where rays that kept the contour hit's own piece
    as an occluder would speck about half of those the probe leaves on the surface."""
    s = sphere128
    cam = engine.Camera.framing(sphere.bounds, 160, 120, fov=40, direction=(0.2, 0.35, 1.0))
    o, d = cam.rays()
    share = {}
    for origin in ("offset", "face"):
        f = engine.render(s, cam, "shaded", sun_only(origin), surface="contour")
        unshadowed = engine.render(s, cam, "shaded", sun_only(origin, shadows=False), surface="contour")
        t = f.depth.reshape(-1).astype(np.float64)
        hit = np.isfinite(t)
        p = o[hit] + t[hit, None] * d[hit]
        lit = (p / np.linalg.norm(p, axis=1)[:, None]) @ TOWARD > 0.1
        lit &= unshadowed.rgb.reshape(-1, 3)[hit, 0] > 0
        assert lit.sum() > 3000
        share[origin] = ((f.rgb.reshape(-1, 3)[hit, 0] == 0) & lit).sum() / lit.sum()
    assert share["offset"] <= 0.003 and share["face"] <= 0.01, share


def test_contour_secondary_rays_leave_from_the_contour_hit(sphere, sphere128, monkeypatch):
    """A contour frame's launch points: a hit on its slab's plane launches from o + t d itself
    (inside its voxel's box, on the plane: not the box's entry face, 0.3-1 voxel nearer the
    eye on a sphere), its face normal the plane's (the smooth normal, bit for bit), and a lift
    of 1 voxel along it; a hit on a box face from that face, as the voxel answer's."""
    from engine.effects import LIFT, SECONDARY_SPEEDUPS, shade
    from engine.render import box_faces, camera_grid_rays
    s = sphere128
    cam = engine.Camera.framing(sphere.bounds, 80, 60, fov=40, direction=(0.2, 0.35, 1.0))
    h = engine.cast_camera(s, cam, surface="contour")
    org, dirs = camera_grid_rays(s, cam)
    plane = h.face >= CONTOUR_FACE
    idx = np.flatnonzero(np.isfinite(h.t))
    _, sh = shade(s, sun_only("offset"), cam, org, dirs, box_faces(h), idx, surface="contour", plane=plane)
    rows = plane[idx]
    assert rows.mean() > 0.5 and (~rows).sum() > 0
    p = org + h.t[idx, None] * dirs[idx]
    launch = sh.launch_points()
    np.testing.assert_array_equal(launch[rows], p[rows])
    np.testing.assert_array_equal(launch[~rows], sh.points()[~rows])
    v = h.voxel[idx][rows]
    assert ((p[rows] >= v - 1e-12) & (p[rows] <= v + 1 + 1e-12)).all()
    assert np.abs(sh.points()[rows] - p[rows]).max() > 0.3  # the box's face is not the contour
    n, _ = sh.normals()
    np.testing.assert_array_equal(sh.face_normals()[rows], n[rows])
    up = sh.lifted & rows
    assert up.mean() > 0.5
    np.testing.assert_allclose(sh.lifted_origins[up] - launch[up], LIFT * n[up], atol=1e-12)
    # the launch without the fused kernel (``fused_launch`` off): the same bits
    monkeypatch.setitem(SECONDARY_SPEEDUPS, "fused_launch", False)
    _, plain = shade(s, sun_only("offset"), cam, org, dirs, box_faces(h), idx, surface="contour", plane=plane)
    np.testing.assert_array_equal(plain.face_normals(), sh.face_normals())
    np.testing.assert_array_equal(plain.lifted_origins, sh.lifted_origins)
    np.testing.assert_array_equal(plain.lifted, sh.lifted)


@pytest.mark.parametrize("surface", engine.SURFACES)
def test_no_light_inside_a_closed_sphere_shell(sphere128, surface):
    """From inside a closed shell (about one voxel thin) no sunlight reaches any wall, from
    either origin, though the sun faces half the walls seen."""
    s = sphere128
    cam = engine.Camera((0.1, 0.2, 0.3), (0.0, -1.0, 0.0), up=(0, 0, 1), fov=100, width=96, height=72)
    unshadowed = engine.Scene(lights=(engine.Light(direction=SUN),), ambient=0.0, color=(255, 255, 255))
    lit = engine.render(s, cam, "shaded", unshadowed, surface=surface).rgb[..., 0] > 0
    assert lit.mean() > 0.3
    for origin in ("offset", "face"):
        f = engine.render(s, cam, "shaded", sun_only(origin), surface=surface)
        assert np.isfinite(f.depth).all()
        assert (f.rgb == 0).all(), origin


@pytest.mark.parametrize("surface", engine.SURFACES)
def test_no_light_from_a_point_light_outside_the_shell(sphere128, surface):
    """A point light inside the grid but outside the closed shell (near the grid's corner), the
    camera inside: the walls facing away from the light are lit without shadows and no wall is
    lit with them, from either origin (shadow rays end at the light, not the grid's edge)."""
    s = sphere128
    g = s.grid
    corner = g.origin + 0.97 * g.resolution * g.voxel_size  # inside the grid, 0.6 radius outside
    assert np.linalg.norm(corner) > 1.6
    light = engine.Light(position=tuple(corner), shadows=True)
    cam = engine.Camera((0.1, 0.2, 0.3), (-0.6, -0.5, -0.4), fov=100, width=96, height=72)
    bare = engine.Scene(lights=(dataclasses.replace(light, shadows=False),), ambient=0.0)
    assert (engine.render(s, cam, "shaded", bare, surface=surface).rgb[..., 0] > 0).mean() > 0.3
    for origin in ("offset", "face"):
        f = engine.render(s, cam, "shaded", engine.Scene(lights=(light,), ambient=0.0, secondary_origin=origin),
                          surface=surface)
        assert np.isfinite(f.depth).all()
        assert (f.rgb == 0).all(), origin


@pytest.fixture(scope="module")
def menger_octree128(models_dir):
    mesh = engine.load_mesh(models_dir / "menger.stl")
    return engine.build(engine.voxelize(mesh, 128, contours=True), "octree")


@pytest.mark.parametrize("surface", engine.SURFACES)
def test_no_light_inside_the_menger_sponges_material(menger_octree128, surface):
    """The Menger sponge's surface is closed, so its voxels are a closed hollow shell: a camera
    inside the material (the corner cube, looking along the tunnels of the corner block)
    sees walls lit by nothing, though the sun faces many of them."""
    s = menger_octree128
    cam = engine.Camera((0.5, 0.5, 0.5), (3.0, 2.0, 2.5), fov=100, width=96, height=72)
    light = engine.Light(direction=(1.0, -1.0, 0.8))
    lit = engine.render(s, cam, "shaded", engine.Scene(lights=(light,), ambient=0.0), surface=surface).rgb[..., 0] > 0
    assert lit.mean() > 0.2
    for origin in ("offset", "face"):
        scene = engine.Scene(lights=(dataclasses.replace(light, shadows=True),), ambient=0.0,
                             secondary_origin=origin)
        f = engine.render(s, cam, "shaded", scene, surface=surface)
        assert np.isfinite(f.depth).all()
        assert (f.rgb == 0).all(), origin


@pytest.mark.parametrize("gap", [1, 2])
def test_a_one_voxel_plate_keeps_its_shadow(gap):
    """A plate one voxel thick, ``gap`` empty cells above a floor, under a slanted sun: the
    floor it shades is dark (the lift of 1 voxel reaches the plate's underside, or stops
    short of it, but never passes it) and the floor beyond is lit."""
    n = 32
    occ = np.zeros((n, n, n), bool)
    occ[:, 0, :] = True
    y = 1 + gap
    occ[8:24, y, 8:24] = True
    s = engine.build(engine.VoxelGrid.from_coords(np.argwhere(occ), n), "k3tree")
    toward = np.array([0.25, 1.0, 0.15])
    cam = engine.Camera((-6.0, 4.0, 16.3), (16.0, 1.0, 15.8), fov=70, width=120, height=90)
    o, d = cam.rays()
    h = engine.cast(s, o, d)
    floor = (h.voxel[:, 1] == 0) & (h.face == 1)
    p = o[floor] + h.t[floor, None] * d[floor]
    # where the sun's ray from the floor point crosses the plate's middle plane
    q = p[:, [0, 2]] + (y + 0.5 - 1.0) / toward[1] * toward[[0, 2]]
    under = ((q > 8 + 1) & (q < 24 - 1)).all(axis=1)
    clear = ((q < 8 - 2) | (q > 24 + 2)).any(axis=1)
    assert under.sum() > 150 and clear.sum() > 300
    for origin in ("offset", "face"):
        f = engine.render(s, cam, "shaded", engine.Scene(lights=(engine.Light(direction=tuple(-toward), shadows=True),),
                                                        ambient=0.0, secondary_origin=origin))
        lum = f.rgb.reshape(-1, 3)[floor, 0]
        assert (lum[under] == 0).all(), origin
        assert (lum[clear] > 0).all(), origin


@pytest.mark.parametrize("plate_y", [(1.2, 1.5), (2.2, 2.6)])
def test_a_thin_plate_keeps_its_shadow_on_the_contours(plate_y):
    """The plate test on meshes (n = 32, one world unit a voxel): a closed floor slab y in [0,
    0.6] and a closed plate 0.3-0.4 voxel thin at ``plate_y`` above it, in the next cell (the
    probe's 1 voxel from the floor's contour, y 0.6, would pass it) or the one after. Seen
    through the contours under a slanted sun, every floor pixel whose sun ray crosses the
    plate is dark, from either origin, and the floor beyond is lit."""
    n = 32
    lo_y, hi_y = plate_y
    mesh = engine.Mesh(np.concatenate([box_mesh((0, 0, 0), (32, 0.6, 32)),
                                       box_mesh((8.3, lo_y, 8.3), (23.7, hi_y, 23.7))]))
    s = engine.build(engine.voxelize(mesh, n, contours=True), "k3tree")
    assert s.grid.voxel_size == 1.0 and not s.grid.origin.any()
    toward = np.array([0.25, 1.0, 0.15])
    cam = engine.Camera((-6.0, 4.0, 16.3), (16.0, 0.3, 15.8), fov=70, width=120, height=90)
    o, d = cam.rays()
    h = engine.cast(s, o, d, surface="contour")
    y = (o + np.where(np.isfinite(h.t), h.t, 0.0)[:, None] * d)[:, 1]
    # the floor's top: hits on its slab's plane (y 0.6), not its voxels' top faces (y 1); the
    # voxels at its edges, whose normals lean, are hit on their boxes' faces inside their slabs,
    # where the exact face rays enter their own slabs: in their shadow (as an edge's are)
    floor = (h.voxel[:, 1] == 0) & (h.face >= CONTOUR_FACE)
    assert (abs(y[floor] - 0.6) < 0.02).all()
    p = o[floor] + h.t[floor, None] * d[floor]
    q = p[:, [0, 2]] + ((lo_y + hi_y) / 2 - p[:, 1:2]) / toward[1] * toward[[0, 2]]
    under = ((q > 8.3 + 0.5) & (q < 23.7 - 0.5)).all(axis=1)
    clear = ((q < 8.3 - 2) | (q > 23.7 + 2)).any(axis=1)
    assert under.sum() > 80 and clear.sum() > 300
    for origin in ("offset", "face"):
        f = engine.render(s, cam, "shaded", engine.Scene(lights=(engine.Light(direction=tuple(-toward), shadows=True),),
                                                        ambient=0.0, secondary_origin=origin), surface="contour")
        lum = f.rgb.reshape(-1, 3)[floor, 0]
        assert (lum[under] == 0).all(), origin
        assert (lum[clear] > 0).all(), origin


@pytest.mark.parametrize("smooth", [False, True])
def test_a_thin_tilted_plate_lit_from_behind_stays_dark(smooth):
    """A closed plate 0.35 voxel thin, tilted 35 degrees off the grid's planes, the sun behind
    it: its front, seen through the contours, is black wherever shadows are on. Without
    shadows the entry faces (smooth normals off) light a good share of it: those shadow rays
    leave the contour hit into their own slab and must be stopped by it; with smooth normals
    the rays that are cast point out of the slab, across the plate's other voxels."""
    a = math.radians(35.0)
    u, w = np.array([math.cos(a), math.sin(a), 0.0]), np.array([0.0, 0.0, 1.0])
    nrm = np.cross(u, w)
    base = np.array([4.0, 10.0, 4.0])
    corners = [base + x * u + y * w for x, y in ((0, 0), (24, 0), (24, 24), (0, 24))]
    front = [c + 0.35 * nrm for c in corners]
    quads = [(corners[0], corners[3], corners[2], corners[1]), tuple(front)]
    for i in range(4):
        j = (i + 1) % 4
        quads.append((corners[i], corners[j], front[j], front[i]))
    tris = np.array([t for q in quads for t in ((q[0], q[1], q[2]), (q[0], q[2], q[3]))])
    frame = box_mesh((0, 0, 0), (0.01, 0.01, 0.01)) + 0.0  # a speck at the origin: the grid spans 0..32
    mesh = engine.Mesh(np.concatenate([tris, frame, frame + 31.99]))
    s = engine.build(engine.voxelize(mesh, 32, contours=True), "octree")
    assert s.grid.voxel_size == 1.0
    centre = base + 12 * u + 12 * w
    cam = engine.Camera(centre + 14 * nrm + (0.5, 0.3, 1.0), centre, fov=60, width=80, height=60)
    sun = -(-nrm + 0.55 * u + 0.3 * w)  # from behind the plate, slanted
    light = engine.Light(direction=tuple(sun))
    bare = engine.render(s, cam, "shaded", engine.Scene(lights=(light,), ambient=0.0, smooth_normals=smooth),
                         surface="contour")
    hit = np.isfinite(bare.depth)
    assert hit.mean() > 0.5
    if not smooth:
        assert (bare.rgb[..., 0][hit] > 0).mean() > 0.05
    for origin in ("offset", "face"):
        sc = engine.Scene(lights=(dataclasses.replace(light, shadows=True),), ambient=0.0, smooth_normals=smooth,
                          secondary_origin=origin)
        f = engine.render(s, cam, "shaded", sc, surface="contour")
        assert (f.rgb[hit] == 0).all(), origin


def ao_frame(s, cam, k, **kw):
    return engine.render(s, cam, "shaded", engine.Scene(lights=(), ambient=1.0, ao_samples=k, **kw))


@pytest.fixture(scope="module")
def menger128(models_dir):
    mesh = engine.load_mesh(models_dir / "menger.stl")
    s = engine.build(engine.voxelize(mesh, 128), "k3tree")
    return s, engine.Camera.framing(mesh.bounds, 160, 120, fov=40)


def mad(a, b, where):
    return float(np.abs(a.rgb.astype(float) - b.rgb.astype(float)).mean(axis=-1)[where].mean())


def test_ao_at_16_samples_is_within_1_5_grey_levels_of_256(menger128):
    """Mean absolute difference over the hit pixels, 0..255, on the Menger sponge at 128 (its
    holes and tunnels are occluded at every scale, so AO changes most pixels): AO alone
    (ambient 1, no light: each grey level is the AO estimate, the hardest case) with a
    3-voxel radius, and the README's sponge scene (sun with shadows, ambient 0.3, the
    radius of its 8 voxels at 256)."""
    s, cam = menger128
    light = (engine.Light(direction=(-0.5, -1.0, -0.8), shadows=True),)
    for scene in (engine.Scene(lights=(), ambient=1.0, ao_radius=3.0, ao_samples=256),
                  engine.Scene(lights=light, ambient=0.3, ao_radius=4.0, ao_samples=256)):
        ref = engine.render(s, cam, "shaded", scene)
        hit = np.isfinite(ref.depth)
        assert mad(engine.render(s, cam, "shaded", dataclasses.replace(scene, ao_samples=0)), ref, hit) > 4
        assert mad(engine.render(s, cam, "shaded", dataclasses.replace(scene, ao_samples=16)), ref, hit) < 1.5


def test_ao_of_a_convex_sphere_is_almost_none(sphere):
    """Nothing occludes a convex sphere: the true AO is 0. From the exact faces the staircase
    occludes about a quarter of every hemisphere, in bands following the voxel layers."""
    s = engine.build(engine.voxelize(sphere, 128), "octree")
    cam = engine.Camera.framing(sphere.bounds, 120, 90, fov=40)
    bare = ao_frame(s, cam, 0)
    hit = np.isfinite(bare.depth)
    assert mad(ao_frame(s, cam, 32, ao_radius=8.0), bare, hit) < 1.0
    assert mad(ao_frame(s, cam, 32, ao_radius=8.0, secondary_origin="face"), bare, hit) > 20


def test_ao_blur_averages_along_a_surface_not_across_depth():
    """The blur lowers the noise of a few samples and keeps what a depth step separates: the
    cube's top (nothing above it) stays unoccluded beside the occluded floor."""
    n = 32
    occ = np.zeros((n, n, n), bool)
    occ[:, 0, :] = True
    occ[12:20, 1:12, 12:20] = True
    s = engine.build(engine.VoxelGrid.from_coords(np.argwhere(occ), n), "array")
    cam = engine.Camera((16.2, 40.0, 44.0), (16.0, 0.0, 16.0), fov=45, width=120, height=90)
    h = engine.cast(s, *cam.rays())
    top = ((h.voxel[:, 1] == 11) & (h.face == 1)).reshape(90, 120)
    hit = np.isfinite(h.t).reshape(90, 120)
    assert top.sum() > 200
    kw = dict(ao_radius=6.0)
    ref, ref_blur = ao_frame(s, cam, 256, **kw), ao_frame(s, cam, 256, ao_blur=3, **kw)
    noisy, blurred = ao_frame(s, cam, 4, **kw), ao_frame(s, cam, 4, ao_blur=3, **kw)
    assert mad(blurred, ref_blur, hit) < 0.5 * mad(noisy, ref, hit)
    assert mad(ref_blur, ref, hit) < 1.0  # little bias on a converged frame
    bare = ao_frame(s, cam, 0)
    np.testing.assert_array_equal(blurred.rgb[top], bare.rgb[top])
    assert (blurred.rgb[hit & ~top] < bare.rgb[hit & ~top]).any()


def coverage_reference(s, cam, m=16):
    """Share of an m x m grid of sub-pixel rays per pixel that hit (the silhouette's area)."""
    tan_v = math.tan(math.radians(cam.fov) / 2)
    tan_h = tan_v * cam.width / cam.height
    sub = (np.arange(m) + 0.5) / m
    cols, rows = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    dirs = []
    for sy in sub:
        for sx in sub:
            x = (2.0 * (cols + sx) / cam.width - 1.0) * tan_h
            y = (1.0 - 2.0 * (rows + sy) / cam.height) * tan_v
            dirs.append((cam.forward + x[..., None] * cam.right + y[..., None] * cam.true_up).reshape(-1, 3))
    # one cast of all m * m sub-pixel rays (the same rays; a cast per sub-pixel position paid the
    # call's fixed cost 256 times)
    hit = np.isfinite(engine.cast(s, cam.eye, np.concatenate(dirs)).t)
    return hit.reshape(m * m, cam.height, cam.width).sum(axis=0) / (m * m)


def test_anti_aliasing_follows_the_silhouettes_area():
    """A voxel block's edges: the coverage a frame shows (white on black, unlit) against the
    silhouette's true area per pixel. 4 rotated-grid samples halve the edge error of one,
    16 lower it again; pixels inside or outside the silhouette are untouched."""
    n = 16
    occ = np.zeros((n, n, n), bool)
    occ[3:13, 2:9, 4:11] = True
    s = engine.build(engine.VoxelGrid.from_coords(np.argwhere(occ), n), "octree")
    cam = engine.Camera((30.0, 21.0, 26.0), (8.0, 5.0, 7.5), fov=30, width=64, height=48)
    ref = coverage_reference(s, cam)
    edge = (ref > 0.05) & (ref < 0.95)
    assert edge.sum() > 60
    err = {}
    for k in (1, 4, 16):
        f = engine.render(s, cam, "shaded", engine.Scene(lights=(), ambient=1.0, color=(255, 255, 255),
                                                        background=(0, 0, 0), samples=k))
        assert f.stats["rays"]["primary"] == k * 64 * 48
        cov = f.rgb[..., 0] / 255.0
        err[k] = float(np.abs(cov - ref)[edge].mean())
        assert (cov[ref == 1.0] == 1.0).all() and (cov[ref == 0.0] == 0.0).all()
    assert err[4] < 0.5 * err[1] and err[16] < err[4], err


@pytest.mark.parametrize("surface", engine.SURFACES)
def test_every_structure_gives_the_same_effect_pixels(models_dir, surface):
    mesh = engine.load_mesh(models_dir / "bunny.stl")
    grid = engine.voxelize(mesh, 64, contours=True)
    cam = engine.Camera.framing(mesh.bounds, 64, 48, fov=40)
    lights = (engine.Light(direction=SUN, shadows=True), engine.Light(position=(0.0, 0.2, 0.1), shadows=True))
    scenes = [engine.Scene(lights=lights, ambient=0.35, ao_samples=6, ao_blur=2, samples=4),
              engine.Scene(lights=lights, ambient=0.35, ao_samples=6, secondary_origin="face")]
    built = {v.name: v.build(grid) for v in engine.variants()}
    frames = {name: [engine.render(s, cam, "shaded", sc, surface=surface) for sc in scenes]
              for name, s in built.items() if surface == "voxel" or s.contours is not None}  # (the toy has none)
    base = frames.pop("array")
    for name, fs in frames.items():
        for f, b in zip(fs, base):
            np.testing.assert_array_equal(f.rgb, b.rgb, err_msg=name)
            np.testing.assert_array_equal(f.depth, b.depth, err_msg=name)
            assert f.stats["rays"] == b.stats["rays"], name
    # deterministic: the same frame again, and another seed gives other AO rays
    s = engine.build(grid, "k3tree")
    again = engine.render(s, cam, "shaded", scenes[0], surface=surface)
    np.testing.assert_array_equal(again.rgb, base[0].rgb)
    assert (engine.render(s, cam, "shaded", dataclasses.replace(scenes[0], seed=1), surface=surface).rgb
            != again.rgb).any()
