"""The secondary passes' glue kernels (``engine.effects.SECONDARY_SPEEDUPS``: ``view_cache``,
``fused_rays``, ``fused_compose``) change no byte of any frame.

The reference is the switched-off path, main's NumPy glue (fancy indexing, a copy a launch
group, a fresh light view every frame, the frame filled then the rounded hits scattered):
whole frames rendered with all three off against all on and against each one off alone,
in every structure, from both secondary origins, perspective and orthographic, with sun
and point lights (inside the grid too), AO with and without blur, samples > 1, alpha and
fog (which the fused composition leaves to the passes), and colours that round half to
even. The rays and jumps each pass counts must agree too (the same rays, in the same
order). Small grid and frames: a second or two per structure.
"""
import importlib

import numpy as np
import pytest

import engine
from engine import coarse, effects
from hitcheck import grid_with_normals

NEW = ("view_cache", "fused_rays", "fused_compose")
KINDS = ("origin", "shadow", "ao")
render_module = importlib.import_module("engine.render")  # engine.render is the function


def glue_grid(n=32, seed=3):
    """A floor, a block-aligned box, a wall one voxel thin and scattered voxels, touching the
    grid's faces: shadow and AO rays blocked at every distance, probes that hit."""
    rng = np.random.default_rng(seed)
    occ = rng.random((n, n, n)) < 0.015
    occ[:, 0, :] = True
    occ[8:16, 12:16, 8:16] = True
    occ[19:26, 5:23, 21:22] = True
    occ[n - 1, n - 3:, :] = True
    return grid_with_normals(np.argwhere(occ), n, seed)


def glue_scenes():
    L, S = engine.Light, engine.Scene
    sun = L(direction=(-0.6, -1.0, -0.5), shadows=True)
    axis_sun = L(direction=(0.0, -1.0, 0.0), shadows=True)
    inside = L(position=(16.5, 8.0, 16.0), shadows=True, intensity=0.5)  # in the grid: rays end at it
    return [
        S(lights=(sun,)),
        S(lights=(axis_sun,), secondary_origin="face"),
        S(lights=(L(position=(10.0, 20.0, 30.0), shadows=True),)),
        S(ao_samples=3, ao_radius=5.0),
        S(lights=(sun, inside, L()), ao_samples=2, ao_blur=1),
        S(lights=(axis_sun,), ao_samples=2, secondary_origin="face", smooth_normals=False),
        S(lights=(sun,), ao_samples=2, samples=4),
        S(lights=(sun,), ao_samples=2, fog=(1.0, (255, 255, 255))),
        # unshadowed pixels at exactly half the colour (ambient 0.5, a light of intensity 0):
        # 0.5, 1.5 and 127.5 round half to even to 0, 2 and 128; a strong light clips at 1
        S(lights=(L(direction=(-0.6, -1.0, -0.5), shadows=True, intensity=0.0),), ambient=0.5, color=(1, 3, 255)),
        S(lights=(L(direction=(0.3, -1.0, 0.2), shadows=True, intensity=3.0),), ambient=0.2, ao_samples=1,
          background=(0, 0, 0)),
    ]


def _switched(off):
    """Set the new switches: those in ``off`` off, the others on."""
    for k in NEW:
        effects.SECONDARY_SPEEDUPS[k] = k not in off


def _frames(s, cases, off):
    """The frames of (camera, scene) ``cases`` with the switches in ``off`` off (alpha on:
    the coverage is checked, and a one-sample frame's colours are those without it)."""
    _switched(off)
    try:
        return [engine.render(s, cam, "shaded", sc, alpha=True) for cam, sc in cases]
    finally:
        _switched(())


def _same(a, b, what):
    assert a.rgb.tobytes() == b.rgb.tobytes(), f"{what}: {int((a.rgb != b.rgb).any(axis=2).sum())} pixels differ"
    assert (a.alpha is None) == (b.alpha is None) and (a.alpha is None or (a.alpha == b.alpha).all()), what
    assert a.stats["rays"] == b.stats["rays"], what
    assert [a.stats[f"jumps_{k}"] for k in KINDS] == [b.stats[f"jumps_{k}"] for k in KINDS], what


@pytest.mark.parametrize("kind", ["array", "octree", "k3tree"])
def test_glue_kernels_keep_every_frames_bytes(kind):
    """Every scene's frame: all three switches on, and each one off alone, give the bytes,
    coverage, ray counts and jumps of all three off; orthographic frames (a ray origin a
    pixel) for a sun, the point lights with AO and the exact faces. The suns differ from
    scene to scene on one structure, so a view kept for one sun is never another's. (The
    glue is the structures' common code: the dense array, which keeps no light view, and
    the two trees.)"""
    s = engine.build(glue_grid(), kind)
    persp, ortho = (engine.Camera((40.0, 36.0, 44.0), (14.0, 6.0, 14.0), width=48, height=36, fov=55,
                                  projection=p) for p in ("perspective", "orthographic"))
    scenes = glue_scenes()
    cases = [(persp, sc) for sc in scenes] + [(ortho, scenes[i]) for i in (0, 4, 5)]
    ref = _frames(s, cases, NEW)
    assert sum(int(f.stats["rays"]["shadow"] > 0) for f in ref) >= len(cases) - 3
    assert all(f.stats["hit_rays"] for f in ref) and sum(f.stats["rays"]["origin"] > 0 for f in ref) >= 8
    for off in [()] + [(k,) for k in NEW]:
        for i, f in enumerate(_frames(s, cases, off)):
            _same(ref[i], f, f"{' '.join(off) or 'none'} off, case {i}: {cases[i][1]}")


def test_one_sample_secondary_frames_are_composed_whole(monkeypatch):
    """The fused composition writes the whole frame (render skips its fill and its scatter)
    for one-sample frames with secondary passes only: not with samples > 1, fog, or lights
    without shadows (the fused Lambert kernel's); and its pixels round half to even."""
    calls = []
    real = effects._compose_frame
    monkeypatch.setattr(effects, "_compose_frame", lambda *a: (calls.append(1), real(*a))[1])
    s = engine.build(glue_grid(), "octree")
    cam = engine.Camera((40.0, 36.0, 44.0), (14.0, 6.0, 14.0), width=48, height=36, fov=55)
    composed = []
    for sc in glue_scenes() + [engine.Scene(lights=(engine.Light(direction=(0.0, -1.0, 0.0)),))]:
        before = len(calls)
        f = engine.render(s, cam, "shaded", sc)
        composed.append(len(calls) > before)
        assert composed[-1] == (effects.composes_frame(sc) and sc.samples == 1)
    assert composed == [True] * 6 + [False, False, True, True, False]
    # the half-colour scene: every lit pixel is 0.5 of (1, 3, 255): (0, 2, 128), half to even
    half = engine.render(s, cam, "shaded", glue_scenes()[8])
    hit = np.isfinite(half.depth)
    assert hit.any() and (half.rgb[hit] == (0, 2, 128)).all()


def test_a_suns_view_is_kept_and_is_a_fresh_builds(monkeypatch):
    """coarse.light_view: the same view as a fresh LightView (every array it bounds rays with,
    bit for bit), built once per sun and kept for the next frames, at most LIGHT_VIEWS_KEPT
    suns a structure, the most recent kept."""
    built = []
    real = coarse.LightView

    class Counting(real):
        def __init__(self, *a, **k):
            built.append(a[1])
            super().__init__(*a, **k)

    s = engine.build(glue_grid(), "k3tree")
    towards = [np.array(t) / np.linalg.norm(t) for t in ((0.6, 1.0, 0.5), (0.0, 1.0, 0.0), (-0.3, 0.9, 0.2))]
    for v in towards:
        kept, fresh = coarse.light_view(s, v), real(s, v)
        for name in ("origin", "f", "r", "u", "lens", "near"):
            assert getattr(kept, name).tobytes() == getattr(fresh, name).tobytes(), name
        assert (kept.w, kept.h, kept.tiles_x, kept.margin) == (fresh.w, fresh.h, fresh.tiles_x, fresh.margin)
    monkeypatch.setattr(coarse, "LightView", Counting)
    s = engine.build(glue_grid(), "k3tree")
    cam = engine.Camera((40.0, 36.0, 44.0), (14.0, 6.0, 14.0), width=48, height=36, fov=55)
    suns = [engine.Scene(lights=(engine.Light(direction=tuple(-v), shadows=True),)) for v in towards]
    for sc in suns[:2] + suns[:2]:
        engine.render(s, cam, "shaded", sc)
    assert len(built) == 2  # one build per sun, then kept
    engine.render(s, cam, "shaded", suns[2])   # a third sun: the least recent (the first) goes
    engine.render(s, cam, "shaded", suns[1])
    assert len(built) == 3
    engine.render(s, cam, "shaded", suns[0])
    assert len(built) == 4 and len(s.__dict__["_light_views"]) == coarse.LIGHT_VIEWS_KEPT


@pytest.mark.parametrize("resolution", [32, 64])
def test_the_kept_views_are_counted_and_never_exceed_what_a_cache_reserves(resolution):
    """Structure.nbytes counts the light views kept on it, and engine.light_views_bytes (what the
    service's cache counts for them when it stores a structure, before any exist) is exactly what
    LIGHT_VIEWS_KEPT views hold, whatever their directions: a cache sized once stays exact."""
    coords = glue_grid().coords
    grid = engine.VoxelGrid.from_coords(coords * (resolution // 32), resolution)
    s = engine.build(grid, "octree").prepare_frames()
    reserve = engine.light_views_bytes(s)
    before = s.nbytes
    towards = [np.array(t) / np.linalg.norm(t) for t in ((0.6, 1.0, 0.5), (0.0, 1.0, 0.0), (-0.3, 0.9, 0.2))]
    for v in towards:
        coarse.light_view(s, v)
        held = sum(view.nbytes for view in s.__dict__["_light_views"].values())
        assert s.nbytes - before == held <= reserve
    assert held == reserve  # two kept: the reserve is their exact size, not a guess
    assert engine.light_views_bytes(engine.build(grid, "array")) == 0  # a dense array keeps none
