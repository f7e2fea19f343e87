"""Effects against independent references (issue 31, item 2): offset-origin shadows with smooth
normals and point lights against a brute-force walk, the lift's fallback, AO directions
against the cosine law and the AO pass's normals and starts, the AO blur's weights, fog's formula, the anti-aliasing patterns
against a straight edge's true coverage, and an empty structure in every mode.

The references restate the documented definitions with NumPy and ``voxref`` (no traversal);
the statistics (no SciPy in the environment) are the Kolmogorov-Smirnov test with the
asymptotic Kolmogorov distribution and Pearson's chi-square with the Wilson-Hilferty
approximation of its tail, both written out below.
"""
import dataclasses
import functools
import math
import sys

import numpy as np
import pytest

import engine
from engine import effects, window
from engine.normals import encode
from hitcheck import grid_with_normals
from voxref import decode_normals, first_hits_bricked

ORIGIN = np.array([-3.25, 1.5, 0.125])
SIZE = 0.37


def _render_module():
    return sys.modules["engine.render"]  # engine.render the attribute is the function


# -- offset origins with smooth normals, against the brute-force walk ----------------------

@functools.cache
def smooth_scene():
    """A floor, two blocks and loose cells (on the floor and above it) on a grid at ORIGIN
    with voxel size SIZE; 3 in 4 voxels carry a random unit normal (the others none: shaded
    by their face), so smooth normals lean every way from the faces, past 90 degrees from
    some. A sun and a point light between the blocks, both with shadows."""
    n = 16
    rng = np.random.default_rng(3)
    occ = np.zeros((n, n, n), bool)
    occ[:, 0, :] = True
    occ[3:6, 1:5, 3:6] = True
    occ[9:13, 1:3, 8:12] = True
    occ[rng.integers(0, n, 40), rng.integers(1, n, 40), rng.integers(0, n, 40)] = True
    occ[rng.integers(0, n, 60), 1, rng.integers(0, n, 60)] = True  # corners, where probes meet voxels
    coords = np.argwhere(occ)
    grid = grid_with_normals(coords, n, seed=4, origin=ORIGIN, voxel_size=SIZE)
    normals = grid.normals.astype(np.float64)
    normals[rng.random(len(coords)) < 0.25] = 0.0
    grid = engine.VoxelGrid(grid.coords, n, ORIGIN, SIZE, normals)
    lights = (engine.Light(direction=(-0.45, -1.0, -0.3), shadows=True),
              engine.Light(position=tuple(ORIGIN + SIZE * np.array([7.3, 3.6, 6.9])), intensity=0.8, shadows=True))
    cam = engine.Camera(ORIGIN + SIZE * np.array([-5.0, 13.0, 21.0]), ORIGIN + SIZE * np.array([8.0, 1.0, 7.0]),
                        width=72, height=54, fov=60)
    scene = engine.Scene(lights=lights, ambient=0.2, color=(255, 255, 255), secondary_origin="offset")
    return grid, cam, scene, offset_reference(grid, cam, scene)


def hit_geometry(grid, cam):
    """The brute-force first hits of render's rays and, per hit (in pixel order), its point on
    the entry face's plane, the face's normal and its shading normal: the voxel's stored one
    (the octahedral code decoded the obvious way) or, where it has none, the face's, turned
    towards the eye. Returns (t, rows, p, f, nrm, has a stored normal)."""
    eye = ((cam.eye - grid.origin) / grid.voxel_size)[None]
    dirs = cam.directions(1.0 / grid.voxel_size)
    t, v, face = first_hits_bricked(grid.coords, eye, dirs, n=grid.resolution)
    rows = np.flatnonzero(np.isfinite(t))
    assert (face[rows] >= 0).all()  # the eye is outside every voxel
    m = len(rows)
    r_ = np.arange(m)
    a = face[rows]
    d = dirs[rows]
    p = eye + t[rows, None] * d
    p[r_, a] = v[rows, a] + (d[r_, a] < 0)
    f = np.zeros((m, 3))
    f[r_, a] = np.where(d[r_, a] > 0, -1.0, 1.0)
    n = grid.resolution
    at = np.searchsorted(grid.keys(), (v[rows, 0] * n + v[rows, 1]) * n + v[rows, 2])
    stored = decode_normals(encode(grid.normals))[at]
    has = stored.any(axis=1)
    nrm = np.where(has[:, None], stored, f)
    nrm[np.einsum("ij,ij->i", nrm, d) > 0] *= -1
    return t, rows, p, f, nrm, has


def lifts(grid, p, f, nrm, need):
    """(bisector, lifted) per hit: the unit bisector of the shading and face normals, and
    whether the hit needs rays and a walk of 1 voxel along it from the face meets no voxel."""
    b = nrm + f
    length = np.linalg.norm(b, axis=1)
    assert (length > 0).all()  # n = -f cannot happen here: both face the eye
    b = b / length[:, None]
    probe = first_hits_bricked(grid.coords, p[need], b[need], exclusive=True, tmax=1.0)[0]
    lifted = np.zeros(len(p), bool)
    lifted[np.flatnonzero(need)[~np.isfinite(probe)]] = True
    return b, lifted


def offset_reference(grid, cam, scene):
    """Pixels of a shaded frame with shadows from offset origins (no AO), by the documented
    definitions alone (``hit_geometry``): each lit light's ray starts LIFT = 1 voxel off the
    entry face along the bisector of the shading normal and the face's, where a walk of that
    segment from the face meets no voxel (inclusive), else on the face (exclusive), towards
    a direction or up to a point light. Returns (rgb, facts) with counts of what it saw."""
    t, rows, p, f, nrm, has = hit_geometry(grid, cam)
    m = len(rows)
    # Lambert terms, as documented (a point light's vector from the face point)
    lam, to = [], []
    for lt in scene.lights:
        if lt.position is not None:
            vec = (np.asarray(lt.position) - grid.origin) / grid.voxel_size - p
            unit = vec / np.maximum(np.linalg.norm(vec, axis=1), 1e-300)[:, None]
        else:
            toward = -np.asarray(lt.direction, dtype=np.float64)
            unit = np.broadcast_to(toward / np.linalg.norm(toward), (m, 3))
        to.append(unit)
        lam.append(np.clip(np.einsum("ij,ij->i", nrm, unit), 0.0, None) * lt.intensity)
    need = np.zeros(m, bool)
    for term in lam:
        need |= term > 0
    b, lifted = lifts(grid, p, f, nrm, need)
    start = np.where(lifted[:, None], p + b, p)
    light = np.zeros(m)
    shadow_rays = 0
    blocked_counts = []
    for lt, term, unit in zip(scene.lights, lam, to):
        vis = np.ones(m)
        lit = term > 0
        blocked = np.zeros(m, bool)
        for up in (True, False):  # lifted starts are inside an empty cell: inclusive
            sel = np.flatnonzero(lit & (lifted == up))
            if lt.position is not None:
                lpos = (np.asarray(lt.position) - grid.origin) / grid.voxel_size
                th = first_hits_bricked(grid.coords, start[sel], lpos[None] - start[sel], exclusive=not up,
                                        tmax=1.0)[0]
            else:
                th = first_hits_bricked(grid.coords, start[sel], unit[sel], exclusive=not up)[0]
            blocked[sel] = np.isfinite(th)
            shadow_rays += sel.size
        vis[blocked] = 0.0
        blocked_counts.append(int(blocked.sum()))
        light += term * vis
    shade = np.clip(scene.ambient + (1.0 - scene.ambient) * light, 0.0, 1.0)
    rgb = np.zeros((len(t), 3))
    rgb[:] = scene.background
    rgb[rows] = np.clip(np.round(np.asarray(scene.color, dtype=np.float64)[None] * shade[:, None]), 0, 255)
    facts = dict(hits=m, probes=int(need.sum()), lifted=int(lifted.sum()), shadow_rays=shadow_rays,
                 blocked=blocked_counts, smooth=int(has.sum()), leaning=int((np.einsum("ij,ij->i", nrm, f) < 0).sum()))
    return rgb.astype(np.uint8), facts


def test_offset_shadows_with_smooth_normals_and_a_point_light_match_brute_force(variant):
    """Smooth normals tilt the lift off the face normal (the bisector), and the point light's
    shadow rays run from the lifted points up to the light: every pixel as the reference
    says, in every structure, on a grid away from the world's origin, voxels of 0.37."""
    grid, cam, scene, (want, facts) = smooth_scene()
    f = engine.render(variant.build(grid), cam, "shaded", scene)
    got = f.rgb.reshape(-1, 3)
    bad = np.flatnonzero((got != want).any(axis=1))
    assert bad.size == 0, f"{bad.size} pixels differ, e.g. {bad[0]}: got {got[bad[0]]}, want {want[bad[0]]}"
    # the scene exercises what it claims: smooth normals, some past 90 degrees from their
    # face, lifted and unlifted starts, both lights shadowing something
    assert facts["smooth"] > 0.5 * facts["hits"] and facts["leaning"] > 20, facts
    assert facts["lifted"] > 0.5 * facts["probes"] and facts["probes"] - facts["lifted"] > 10, facts
    assert min(facts["blocked"]) > 50, facts
    assert f.stats["rays"]["origin"] == facts["probes"] and f.stats["rays"]["shadow"] == facts["shadow_rays"]


@pytest.mark.parametrize("windowed", [False, True], ids=["walks", "ao_window"])
@pytest.mark.parametrize("origin", ["offset", "face"])
def test_the_ao_pass_casts_about_the_right_normal_from_the_right_point(origin, windowed, monkeypatch):
    """What the AO pass hands the direction kernel, per hit, against the reference geometry:
    from offset origins the smooth normal and the lifted point (the face point where the
    probe met a voxel), from the exact faces the face's normal and the face point; the
    keys are the hits' ray indices (what makes the directions the same in every structure),
    and each row's k rays go out with the flag of its start (inclusive when lifted). With
    ``ao_window`` the windows' kernel gets the same rows (``engine.window.ao_occlusion``)."""
    grid, cam, _, _ = smooth_scene()
    t, rows, p, f, nrm, _ = hit_geometry(grid, cam)
    k = 3
    scene = engine.Scene(lights=(), ambient=1.0, ao_samples=k, ao_radius=2.0, secondary_origin=origin)
    seen, casts = [], []
    real_rays, real_trace, real_windows = effects._ao_rays, effects.Shading.trace, effects.ao_occlusion

    def rays(origins, normals, rows_, keys, k_, seed, o, d):  # ray i k.. of row rows_[i]
        seen.append((origins[rows_].copy(), normals[rows_].copy(), keys[rows_].copy()))
        return real_rays(origins, normals, rows_, keys, k_, seed, o, d)

    def trace(self, kind, origins, directions, tmax, exclusive):
        if kind == "ao":
            casts.append((len(origins), tmax, exclusive))
        return real_trace(self, kind, origins, directions, tmax, exclusive)

    def windows(s, src, normals, rows_, keys, k_, seed, exclusive, tmax, occ, **kw):
        seen.append((src[rows_].copy(), normals[rows_].copy(), keys[rows_].copy()))
        casts.append((k_ * len(rows_), tmax, exclusive))
        return real_windows(s, src, normals, rows_, keys, k_, seed, exclusive, tmax, occ, **kw)

    monkeypatch.setitem(effects.SECONDARY_SPEEDUPS, "ao_window", windowed)
    monkeypatch.setattr(window, "MIN_RAYS_PER_BLOCK", 0)  # a small frame's few rays a block
    monkeypatch.setattr(effects, "_ao_rays", rays)
    monkeypatch.setattr(effects.Shading, "trace", trace)
    monkeypatch.setattr(effects, "ao_occlusion", windows)
    engine.render(engine.build(grid, "octree"), cam, "shaded", scene)
    if origin == "offset":
        b, lifted = lifts(grid, p, f, nrm, np.ones(len(rows), bool))
        groups = [(lifted, p + b, nrm, False), (~lifted, p, nrm, True)]
        assert 0 < lifted.sum() < len(rows)
    else:
        groups = [(np.ones(len(rows), bool), p, f, True)]
    assert len(seen) == len(casts) == len(groups)
    for (sel, start, normal, exclusive), (o, nr, keys), (count, tmax, excl) in zip(groups, seen, casts):
        np.testing.assert_array_equal(keys, rows[sel])
        np.testing.assert_array_equal(nr, normal[sel])
        np.testing.assert_array_equal(o, start[sel])
        assert (count, tmax, excl) == (k * sel.sum(), 2.0, exclusive)


def test_the_lift_falls_back_to_the_face_normal_where_the_smooth_normal_opposes_it():
    """Where a hit's smooth normal is exactly opposite its face's, the bisector vanishes and the
    lift runs along the face's normal. Not reachable through a frame (a hit's shading normal
    is turned towards the eye, and so is its face's, so they are never opposite), so the pass
    runs here on the hits of a frame with normals set by hand: opposite ones, and others."""
    n = 8
    occ = np.zeros((n, n, n), bool)
    occ[:, 0, :] = True
    occ[5, 1, 5] = occ[2, 1, 3] = True  # cells on the floor: some probes beside them meet them
    s = engine.build(engine.VoxelGrid.from_coords(np.argwhere(occ), n), "octree")
    cam = engine.Camera((4.1, 9.0, 7.5), (4.0, 0.0, 4.0), width=24, height=18, fov=70)
    scene = engine.Scene(lights=(), ambient=1.0, ao_samples=2)  # AO: every hit with a face is lifted
    hits, org, dirs, _ = _render_module()._camera_hits(s, cam, False)
    idx = np.flatnonzero(np.isfinite(hits.t))
    sh = effects.Shading(s, scene, cam, org, dirs, hits, idx)
    face_n = sh.face_normals()
    rng = np.random.default_rng(2)
    tilted = rng.normal(size=face_n.shape)
    tilted /= np.linalg.norm(tilted, axis=1)[:, None]
    tilted[np.einsum("ij,ij->i", tilted, face_n) < 0] *= -1
    opposite = np.arange(len(idx)) % 2 == 0
    sh._normals = np.where(opposite[:, None], -face_n, tilted)
    sh._axis = np.maximum(sh.face, 0).astype(np.int64)
    effects._offset_origins(sh)
    p = sh.points()
    b = np.where(opposite[:, None], face_n, tilted + face_n)
    b /= np.linalg.norm(b, axis=1)[:, None]
    coords = np.argwhere(occ)
    probe = first_hits_bricked(coords, p, b, exclusive=True, tmax=1.0)[0]
    free = ~np.isfinite(probe)
    np.testing.assert_array_equal(sh.lifted, free)
    np.testing.assert_array_equal(sh.lifted_origins, np.where(free[:, None], p + b, p))
    assert (opposite & free).sum() > 30 and (~opposite & free).sum() > 30 and (~free).any()


# -- AO directions against the cosine law ------------------------------------------------

def ks_pvalue(x):
    """Kolmogorov-Smirnov p-value of samples ``x`` against U(0, 1): the asymptotic Kolmogorov
    distribution at sqrt(n) D with Stephens' correction (accurate to a few per cent for n
    of a few hundred and more, where these tests use it)."""
    x = np.sort(np.asarray(x, dtype=np.float64))
    k = len(x)
    i = np.arange(1, k + 1)
    d = max(float((i / k - x).max()), float((x - (i - 1) / k).max()))
    lam = (math.sqrt(k) + 0.12 + 0.11 / math.sqrt(k)) * d
    if lam < 0.3:  # the series below converges slowly there; Q(0.3) > 0.9999
        return 1.0
    j = np.arange(1, 101)
    return float(np.clip(2.0 * np.sum((-1.0) ** (j - 1) * np.exp(-2.0 * j * j * lam * lam)), 0.0, 1.0))


def chi2_pvalue(counts, expected):
    """Pearson's chi-square p-value of ``counts`` against ``expected`` (len - 1 degrees of
    freedom), the tail by the Wilson-Hilferty cube-root normal approximation."""
    counts = np.asarray(counts, dtype=np.float64).ravel()
    expected = np.asarray(expected, dtype=np.float64).ravel()
    x = float(((counts - expected) ** 2 / expected).sum())
    nu = len(counts) - 1
    z = ((x / nu) ** (1.0 / 3.0) - (1.0 - 2.0 / (9.0 * nu))) / math.sqrt(2.0 / (9.0 * nu))
    return 0.5 * math.erfc(z / math.sqrt(2.0))


def ao_normals(m, seed=5):
    """m unit normals: random ones and the tangent frame's special cases (the poles, n_z = -0,
    the equator, near the south pole where the frame's sign flips)."""
    rng = np.random.default_rng(seed)
    special = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [1e-9, 0, -1],
                        [0, 1e-12, 1], [0.6, 0.8, 0], [0.6, -0.8, -0.0]], float)
    nrm = rng.normal(size=(m, 3))
    nrm[: 3 * len(special)] = np.tile(special, (3, 1))
    return nrm / np.linalg.norm(nrm, axis=1)[:, None]


def engine_ao_directions(normals, k, seed=0):
    """(rows, k, 3) directions of effects._ao_rays about ``normals``, keys 0..rows-1."""
    m = len(normals)
    o = np.empty((m * k, 3))
    d = np.empty((m * k, 3))
    rows = np.arange(m, dtype=np.int64)
    effects._ao_rays(np.zeros((m, 3)), np.ascontiguousarray(normals), rows, rows, k, np.uint64(seed), o, d)
    return d.reshape(m, k, 3)


def uniform_hemisphere_directions(normals, k, seed=0):
    """The same lattice mapped to the hemisphere uniformly (cos theta = 1 - u1) instead of by
    Malley's method: what the statistics below must reject."""
    m = len(normals)
    rng = np.random.default_rng(seed)
    a, b = rng.random((m, 1)), rng.random((m, 1))
    j = np.arange(k)[None]
    u1 = ((j + 0.5) / k + a) % 1.0
    u2 = (j * 0.6180339887498949 + b) % 1.0
    z = 1.0 - u1
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    t1, t2 = tangent_frames(normals)
    x, y = r * np.cos(2 * np.pi * u2), r * np.sin(2 * np.pi * u2)
    return x[..., None] * t1[:, None] + y[..., None] * t2[:, None] + z[..., None] * normals[:, None]


def tangent_frames(normals):
    """Two unit tangents per normal, by Gram-Schmidt from the axis least aligned with it."""
    helper = np.eye(3)[np.argmin(np.abs(normals), axis=1)]
    t1 = helper - np.einsum("ij,ij->i", helper, normals)[:, None] * normals
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    return t1, np.cross(normals, t1)


def cosine_law_checks(d, normals):
    """The cosine-weighted, stratified hemisphere's properties of directions d (rows, k, 3)
    about ``normals``, as (name, passed, detail). With density cos(theta)/pi, sin^2 theta is
    uniform on [0, 1), so a row's k samples put exactly one sin^2 theta in each of the k
    strata [i/k, (i + 1)/k), uniform within it over the rows; the azimuth is uniform and
    independent of the stratum; E[cos theta] = 2/3 and E[cos^2 theta] = 1/2."""
    m, k, _ = d.shape
    out = []
    c = np.einsum("rkj,rj->rk", d, normals)
    out.append(("unit length", bool(np.abs(np.linalg.norm(d, axis=2) - 1.0).max() < 1e-12), ""))
    out.append(("in the hemisphere", bool(c.min() >= -1e-12), f"min cos {c.min()}"))
    s2 = np.sort(1.0 - c * c, axis=1)  # sin^2 theta, sorted per row
    lo = np.arange(k)[None] / k
    out.append(("one sample a stratum", bool(((s2 >= lo - 1e-9) & (s2 < lo + 1.0 / k + 1e-9)).all()), ""))
    within = np.clip(s2 * k - np.arange(k)[None], 0.0, 1.0)
    p_strata = [ks_pvalue(within[:, i]) for i in range(k)]
    out.append(("uniform within each stratum (KS)", min(p_strata) > 1e-3, f"p {min(p_strata):.3g}"))
    p_all = ks_pvalue((1.0 - c * c).ravel())
    out.append(("sin^2 theta uniform (KS)", p_all > 1e-3, f"p {p_all:.3g}"))
    t1, t2 = tangent_frames(normals)
    phi = (np.arctan2(np.einsum("rkj,rj->rk", d, t2), np.einsum("rkj,rj->rk", d, t1)) / (2 * np.pi)) % 1.0
    p_phi = ks_pvalue(phi.ravel())
    out.append(("azimuth uniform (KS)", p_phi > 1e-3, f"p {p_phi:.3g}"))
    stratum = np.minimum((np.clip(1.0 - c * c, 0.0, 1.0) * k).astype(int), k - 1)
    bins = 8
    table = np.zeros((k, bins))
    np.add.at(table, (stratum.ravel(), np.minimum((phi.ravel() * bins).astype(int), bins - 1)), 1)
    p_joint = chi2_pvalue(table, np.full(table.shape, m / bins))
    out.append(("azimuth independent of the stratum (chi-square)", p_joint > 1e-3, f"p {p_joint:.3g}"))
    n_all = m * k
    mean_c, mean_c2 = float(c.mean()), float((c * c).mean())
    # standard errors of independent samples (stratified ones vary less)
    out.append(("E[cos] = 2/3", abs(mean_c - 2 / 3) < 5 * math.sqrt(1 / 18 / n_all), f"{mean_c:.5f}"))
    out.append(("E[cos^2] = 1/2", abs(mean_c2 - 0.5) < 5 * math.sqrt(1 / 12 / n_all), f"{mean_c2:.5f}"))
    tangential = (d - c[..., None] * normals[:, None]).reshape(-1, 3).mean(axis=0)
    out.append(("no tangential bias", bool(np.abs(tangential).max() < 5 * math.sqrt(1 / 6 / n_all)),
                f"{tangential}"))
    return out


@pytest.mark.parametrize("k", [5, 16])
def test_ao_directions_follow_the_cosine_law_stratified(k):
    """engine.effects._ao_rays (the AO pass's directions) about 2,000 normals: unit, in the
    hemisphere, one sample per stratum of sin^2 theta, uniform within each (KS per stratum),
    cosine-weighted overall (KS, moments), uniform azimuth independent of the stratum
    (KS, chi-square). The same checks reject a uniform-hemisphere estimator on the same
    lattice, so they have the power to see the difference."""
    normals = ao_normals(2000)
    failed = [(name, detail) for name, ok, detail in cosine_law_checks(engine_ao_directions(normals, k), normals)
              if not ok]
    assert not failed, failed
    uniform = {name: ok for name, ok, _ in cosine_law_checks(uniform_hemisphere_directions(normals, k), normals)}
    assert uniform["unit length"] and uniform["in the hemisphere"]
    assert not uniform["one sample a stratum"] and not uniform["sin^2 theta uniform (KS)"]
    assert not uniform["E[cos] = 2/3"] and not uniform["uniform within each stratum (KS)"]


def test_ao_directions_depend_on_the_ray_and_the_seed_only():
    """A row's directions are a function of its key (the ray's index) and the seed: the same
    in any batch, other for another seed, and rotate with the normal."""
    normals = ao_normals(64)
    a = engine_ao_directions(normals, 8, seed=3)
    np.testing.assert_array_equal(engine_ao_directions(normals, 8, seed=3), a)
    assert not np.array_equal(engine_ao_directions(normals, 8, seed=4), a)
    o = np.empty((8, 3))
    d = np.empty((8, 3))
    effects._ao_rays(np.zeros((1, 3)), normals[10:11].copy(), np.array([0], np.int64), np.array([10], np.int64), 8,
                     np.uint64(3), o, d)
    np.testing.assert_array_equal(d, a[10])


# -- the AO blur's weights and layers ------------------------------------------------------

def reference_blur(occ, idx, h, w, points, normals, radius):
    """The joint bilateral filter as documented, over each hit's (2r+1)^2 window of its own
    frame layer (one layer a sample): weight exp(-d^2 / (2 sigma^2)) with sigma = r/2 pixels,
    times exp(-off^2 / 2) with off the neighbour's distance off the hit's tangent plane (in
    voxels), times cos^8 of the normals' angle (0 when they face apart)."""
    m = h * w
    layers = int(idx.max()) // m + 1
    table = np.full((layers, h, w), -1, np.int64)
    layer, pix = idx // m, idx % m
    y, x = pix // w, pix % w
    table[layer, y, x] = np.arange(len(idx))
    acc = np.zeros(len(idx))
    wsum = np.zeros(len(idx))
    sigma = radius / 2.0
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            yy, xx = y + dy, x + dx
            inside = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
            i = np.flatnonzero(inside)
            j = table[layer[i], yy[i], xx[i]]
            i, j = i[j >= 0], j[j >= 0]
            c = np.einsum("ij,ij->i", normals[i], normals[j])
            i, j, c = i[c > 0], j[c > 0], c[c > 0]
            off = np.einsum("ij,ij->i", points[j] - points[i], normals[i])
            wt = np.exp(-(dx * dx + dy * dy) / (2 * sigma * sigma) - off * off / 2) * c ** 8
            np.add.at(acc, i, wt * occ[j])
            np.add.at(wsum, i, wt)
    return acc / wsum


@pytest.mark.parametrize("samples", [1, 4])
def test_ao_blur_is_the_documented_bilateral_filter_per_sample_layer(samples):
    """The blur pass's occlusion against the reference filter applied to the same frame's
    unblurred occlusion (the same AO rays: the blur casts none), with random smooth normals
    (every cosine weight, zero ones too) over a floor and a block (depth steps), with one
    sample a pixel and four (each sample's frame a layer of its own)."""
    n = 16
    occ = np.zeros((n, n, n), bool)
    occ[:, 0, :] = True
    occ[5:11, 1:6, 5:11] = True
    grid = grid_with_normals(np.argwhere(occ), n, seed=9, origin=ORIGIN, voxel_size=SIZE)
    s = engine.build(grid, "k3tree")
    cam = engine.Camera(ORIGIN + SIZE * np.array([8.3, 14.0, 22.0]), ORIGIN + SIZE * np.array([8.0, 0.0, 8.0]),
                        width=40, height=30, fov=55)
    radius = 3
    plain = engine.Scene(lights=(engine.Light(direction=(0.3, -1.0, 0.2)),), ambient=0.6, ao_samples=4,
                         ao_radius=3.0, samples=samples)
    hits, org, dirs, _ = _render_module()._camera_hits(s, cam, True, samples)
    idx = np.flatnonzero(np.isfinite(hits.t))
    _, raw = effects.shade(s, plain, cam, org, dirs, hits, idx)
    _, blurred = effects.shade(s, dataclasses.replace(plain, ao_blur=radius), cam, org, dirs, hits, idx)
    assert blurred.rays == raw.rays
    want = reference_blur(raw.occlusion, idx, cam.height, cam.width, raw.points(), raw.normals()[0], radius)
    np.testing.assert_allclose(blurred.occlusion, want, rtol=1e-12, atol=1e-15)
    # the filter did something, and the raw occlusion varied: the check is not vacuous
    assert np.abs(blurred.occlusion - raw.occlusion).max() > 0.2 and raw.occlusion.std() > 0.1
    if samples > 1:
        assert len(np.unique(idx // (cam.width * cam.height))) == samples


# -- fog -----------------------------------------------------------------------------------

def test_fog_is_its_formula_in_world_units_on_a_placed_grid():
    """Each hit pixel's colour c becomes c f + fog (1 - f), f = exp(-density t / (N voxel_size)),
    t the hit's distance in world units (the brute-force reference's), N voxel_size the
    grid's side: on a grid at ORIGIN with voxels of 0.37, exactly (the rounding included);
    misses keep the background."""
    n = 32
    occ = np.zeros((n, n, n), bool)
    occ[:, 0, :] = True
    occ[12:16, 1:9, 12:16] = True
    grid = engine.VoxelGrid(np.argwhere(occ), n, ORIGIN, SIZE)
    cam = engine.Camera(ORIGIN + SIZE * np.array([16.2, 14.0, 44.0]), ORIGIN + SIZE * np.array([16.0, 0.0, 10.0]),
                        width=48, height=36, fov=60)
    density, fog_rgb, color, bg = 1.2, (10, 60, 250), (200, 120, 40), (1, 2, 3)
    scene = engine.Scene(lights=(), ambient=1.0, color=color, fog=(density, fog_rgb), background=bg)
    f = engine.render(engine.build(grid, "octree"), cam, "shaded", scene)
    t = first_hits_bricked(grid.coords, ((cam.eye - grid.origin) / grid.voxel_size)[None],
                           cam.directions(1.0 / grid.voxel_size), n=n)[0]
    hit = np.isfinite(t)
    k = np.exp(-density * t[hit] / (n * SIZE))[:, None]
    want = np.empty((len(t), 3))
    want[:] = bg
    want[hit] = np.clip(np.round(np.asarray(color, float) * k + np.asarray(fog_rgb, float) * (1.0 - k)), 0, 255)
    np.testing.assert_array_equal(f.rgb.reshape(-1, 3), want.astype(np.uint8))
    assert k.min() < 0.25 and k.max() > 0.45 and 0.3 < hit.mean() < 0.95  # near and far pixels


# -- anti-aliasing against a straight edge's true coverage ---------------------------------

def edge_coverage(cam, p0, p1, inside):
    """Per pixel, the exact share of its square on the side of the image of the 3D segment
    p0-p1's line (a straight line under a pinhole camera) where the point ``inside`` projects:
    the integral over the pixel's rows (or columns) of the clipped crossing, by a 2,000-point
    midpoint rule (a piecewise linear integrand: error below 1e-6). Returns (coverage, slope
    of the line per pixel along its own direction)."""
    tan_v = math.tan(math.radians(cam.fov) / 2)
    tan_h = tan_v * cam.width / cam.height

    def px(p):
        v = np.asarray(p, float) - cam.eye
        z = v @ cam.forward
        return np.array([(v @ cam.right / z / tan_h + 1) * cam.width / 2,
                         (1 - v @ cam.true_up / z / tan_v) * cam.height / 2])

    a, b, q = px(p0), px(p1), px(inside)
    vertical = abs(b[1] - a[1]) > abs(b[0] - a[0])
    if not vertical:  # work with x and y swapped: the line is a function of the long axis
        a, b, q = a[::-1], b[::-1], q[::-1]
    slope = (b[0] - a[0]) / (b[1] - a[1])
    below = q[0] < a[0] + slope * (q[1] - a[1])  # the inside is at smaller x than the line
    rows, cols = (cam.height, cam.width) if vertical else (cam.width, cam.height)
    u = (np.arange(2000) + 0.5) / 2000
    ys = np.arange(rows)[:, None] + u[None]                          # (rows, 2000)
    xline = a[0] + slope * (ys - a[1])
    cross = xline[:, None, :] - np.arange(cols)[None, :, None]       # (rows, cols, 2000)
    cov = np.clip(cross if below else 1.0 - cross, 0.0, 1.0).mean(axis=2)
    return (cov if vertical else cov.T), abs(slope)


@pytest.mark.parametrize("along", ["near-vertical", "near-horizontal"])
def test_anti_aliasing_patterns_against_a_straight_edges_true_coverage(along):
    """The front face of a slab (x < 8) ends in a straight edge, seen tilted 2 degrees off the
    image's vertical (or horizontal) axis, so its crossing sweeps every sub-pixel position.
    With k samples a pixel (white on black, unlit, so a pixel is round(255 hits / k)) the
    share of hit samples of every pixel lies within 1/(2k) of its true coverage (1/16 for
    16) plus half the line's slope a pixel: the patterns' samples are one per column and one
    per row of a k x k grid of the pixel (the 1, 2, 4 and 8 patterns at the cells' centres,
    16 at their corners). The mean error falls with k up to 8."""
    n = 16
    occ = np.zeros((n, n, n), bool)
    occ[:8] = True
    s = engine.build(engine.VoxelGrid.from_coords(np.argwhere(occ), n), "octree")
    tilt = math.radians(2.0)
    if along == "near-vertical":
        cam = engine.Camera((7.7, 8.0, 40.0), (7.7, 8.0, 0.0), up=(math.sin(tilt), math.cos(tilt), 0.0),
                            width=24, height=96, fov=20)
    else:
        cam = engine.Camera((7.7, 8.0, 40.0), (7.7, 8.0, 0.0), up=(math.cos(tilt), -math.sin(tilt), 0.0),
                            width=96, height=24, fov=5)
    cov, slope = edge_coverage(cam, (8.0, 0.0, 16.0), (8.0, 16.0, 16.0), (7.0, 8.0, 16.0))
    edge = (cov > 0.0) & (cov < 1.0)
    assert edge.sum() > 60 and 0.02 < slope < 0.05
    mean_err = {}
    for k in (1, 2, 4, 8, 16):
        f = engine.render(s, cam, "shaded", engine.Scene(lights=(), ambient=1.0, color=(255, 255, 255),
                                                        background=(0, 0, 0), samples=k))
        assert f.stats["rays"]["primary"] == k * cam.width * cam.height
        share = np.round(f.rgb[..., 0].astype(float) * k / 255) / k
        err = np.abs(share - cov)
        bound = (1 / (2 * k) if k < 16 else 1 / 16) + slope / 2 + 1e-6
        worst = np.unravel_index(np.argmax(err), err.shape)
        assert err.max() <= bound, (k, worst, share[worst], cov[worst], bound)
        mean_err[k] = float(err[edge].mean())
    assert mean_err[1] > mean_err[2] > mean_err[4] > mean_err[8], mean_err


# -- an empty structure in every mode ------------------------------------------------------

def test_an_empty_structure_renders_the_background_in_every_mode(variant, monkeypatch):
    """No voxel: every mode gives the background (the jumps mode its heat colours), infinite
    depth and no secondary ray, from outside the grid and from inside it (rays that cross
    the whole empty grid), with and without the coarse pass. The shading kernel reads a
    normal code for every ray of a block, misses included: each read must land in the codes
    it is given (an empty structure lends one NONE code), checked here before every call."""
    grid = engine.VoxelGrid(np.zeros((0, 3), np.int64), 16, ORIGIN, SIZE)
    s = variant.build(grid)
    assert s.normal_codes.size == 0
    real = effects._shade_blocks
    reads = []

    def checked(what, codes, attr, face, t, voxel, dirs, org, idx, *rest):
        rays = idx if what in (effects.LAMBERT_HITS, effects.NORMALS_HITS) else np.arange(len(t))
        at = np.where(attr[rays] >= 0, attr[rays], 0)
        assert at.size == 0 or int(at.max()) < codes.size, f"normal code {int(at.max())} of {codes.size} read"
        reads.append(at.size)
        return real(what, codes, attr, face, t, voxel, dirs, org, idx, *rest)

    monkeypatch.setattr(effects, "_shade_blocks", checked)
    centre = ORIGIN + SIZE * 8.0
    cams = [engine.Camera(centre + [1.0, 3.0, 9.0], centre, width=20, height=15),
            engine.Camera(centre + [0.3, -0.2, 0.1], centre + [1.0, 0.5, -2.0], width=20, height=15, fov=100)]
    L = engine.Light
    scenes = [engine.Scene(background=(7, 8, 9)),
              engine.Scene(lights=(L(direction=(0, -1, 0), shadows=True), L(position=tuple(centre), shadows=True)),
                           ao_samples=4, ao_blur=2, fog=(1.0, (50, 50, 50)), samples=4, background=(7, 8, 9))]
    heat0 = _render_module()._HEAT[0].astype(np.uint8)
    for cam in cams:
        for scene in scenes:
            for coarse in (True, False):
                for mode in engine.MODES:
                    f = engine.render(s, cam, mode, scene, coarse=coarse)
                    assert np.isinf(f.depth).all() and f.stats["hit_rays"] == 0
                    assert f.stats["rays"] == {"primary": f.stats["rays"]["primary"], "origin": 0, "shadow": 0, "ao": 0}
                    assert f.stats["effects"] == []
                    if mode == "jumps":
                        assert (f.rgb[f.jumps == 0] == heat0).all()
                    else:
                        assert (f.rgb == (7, 8, 9)).all(), (mode, coarse)
    assert reads and max(reads) > 0  # the normals mode called the kernel, on every ray
