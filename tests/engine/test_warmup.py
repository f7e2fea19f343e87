"""engine.warm_up runs both paths a frame's primary rays can take, for every structure.

A container's image compiles its kernels with warm_up at build time (docker/Dockerfile), so a
path it misses compiles in the first request that takes it (tests/docker checks that on the
image itself; this is the fast check of the same thing, with no container).
"""
from __future__ import annotations

import importlib

import numpy as np

import engine
from engine.structures import variants

render_module = importlib.import_module("engine.render")  # the module; engine.render is its function


def test_warm_up_casts_every_variant_with_and_without_the_coarse_pass(monkeypatch):
    seen: dict[str, set[bool]] = {}
    real = render_module.camera_tiles

    def recording(structure, *args, **kw):
        tiles = real(structure, *args, **kw)
        seen.setdefault(type(structure).__name__ + str(getattr(structure, "k", "")), set()).add(tiles is not None)
        return tiles

    monkeypatch.setattr(render_module, "camera_tiles", recording)
    engine.warm_up()
    skipping = {type(s).__name__ + str(getattr(s, "k", "")) for s in
                (v.build(engine.VoxelGrid.from_coords([[0, 0, 0]], 2)) for v in variants()) if s.skips_empty_space}
    assert skipping  # the octree and the k^3-trees
    assert {name: seen.get(name) for name in skipping} == {name: {True, False} for name in skipping}


def test_warm_up_renders_an_orthographic_frame_through_the_coarse_pass(monkeypatch):
    """The orthographic camera's kernels (pixel origins, the parallel block projection) are
    compiled by the warm-up too, or a service's first orthographic frame would compile them."""
    seen = []
    real = render_module.camera_tiles

    def recording(structure, camera, *args, **kw):
        tiles = real(structure, camera, *args, **kw)
        seen.append((camera.orthographic, tiles is not None))
        return tiles

    monkeypatch.setattr(render_module, "camera_tiles", recording)
    engine.warm_up()
    assert (True, True) in seen


def test_warm_up_compiles_the_secondary_rays_speed_ups(monkeypatch):
    """A sun's shadow frame's own kernels (the fused launch points, the glue's kernels: the
    hits' rows, the probes, the lift, the shadow rays with their ends in the light's view, the
    AO rays and their share, the composed frame) run in the warm-up, or a service's first
    shadowed frame would compile them."""
    effects = importlib.import_module("engine.effects")
    ran = set()
    window = importlib.import_module("engine.window")
    glue = ("_launch_rows", "_gather_hits", "_probe_rays", "_lift_rows", "_shadow_rays", "_ao_rays", "_ao_share",
            "_compose_frame")
    # the AO window's kernels: the AO rays made and walked in it, and its Hits path
    windowed = ("_row_keys", "_ao_windows", "_group_keys", "_cast_windows")
    for module, name in [(effects, g) for g in glue] + [(window, w) for w in windowed]:
        real = getattr(module, name)

        def recording(*args, _real=real, _name=name):
            ran.add(_name)
            return _real(*args)

        monkeypatch.setattr(module, name, recording)
    engine.warm_up()
    assert ran == set(glue) | set(windowed)


def _signatures() -> dict[str, int]:
    """Compiled signatures of every Numba kernel in the engine's modules, by name."""
    import sys
    from numba.core.registry import CPUDispatcher
    out = {}
    for name, module in list(sys.modules.items()):
        if name == "engine" or name.startswith("engine."):
            for attr, obj in vars(module).items():
                if isinstance(obj, CPUDispatcher):
                    out[f"{name}.{attr}"] = len(obj.signatures)
    return out


def _twins() -> dict[str, list[str]]:
    """Kernels compiled for two signatures that differ only in an array's read-only flag or an
    integer's signedness (a prange index is uint64 in a parallel body): compiled twice for
    what one signature does, at a second or more of cold compile each."""
    import sys
    from numba import types
    from numba.core.registry import CPUDispatcher

    def plain(t):
        if isinstance(t, types.Array):
            return t.copy(readonly=False)
        if t == types.uint64:
            return types.int64
        return t

    out = {}
    for name, module in list(sys.modules.items()):
        if name == "engine" or name.startswith("engine."):
            for attr, obj in vars(module).items():
                if isinstance(obj, CPUDispatcher) and len(obj.signatures) > 1:
                    seen = [tuple(plain(t) for t in sig) for sig in obj.signatures]
                    if len(set(seen)) < len(seen):
                        out[f"{name}.{attr}"] = [str(sig) for sig in obj.signatures]
    return out


def test_after_the_warm_up_the_services_levels_compile_nothing():
    """The service voxelizes keeping each cell's triangles and serves coarser resolutions as
    levels (service/pipeline.py): after warm_up, those calls, and the engine's own defaults,
    add no signature to any kernel (a fresh container's first level compiled two otherwise)."""
    engine.warm_up()
    before = _signatures()
    mesh = engine.load_mesh(b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 3 1 0\n"
                            b"vertex 0 2 1\nendloop\nendfacet\nendsolid t\n")
    fine = engine.voxelize(mesh, 32, keep_pairs=True)
    fine.coarsen(16, keep_pairs=True).coarsen(4)
    fine.coarsen(8)
    engine.voxelize(mesh, 32)
    after = _signatures()
    assert {k: v for k, v in after.items() if v != before.get(k)} == {}


def test_after_the_warm_up_a_contour_frame_compiles_nothing():
    """A first contour frame (voxelized with contours, through every variant, both paths of
    the primary rays, shaded with every effect and as depth) adds no signature to any kernel:
    the contour surface runs the voxel surface's cast kernels (a flag in their data)."""
    engine.warm_up()
    before = _signatures()
    mesh = engine.load_mesh(b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 3 1 0\n"
                            b"vertex 0 2 1\nendloop\nendfacet\nendsolid t\n")
    grid = engine.voxelize(mesh, 32, keep_pairs=True, contours=True)
    cams = [engine.Camera.framing(mesh.bounds, width=w, height=w) for w in (4, 64)]
    for v in variants():
        if v.kind == "toy":  # the tests' toy structure keeps no contours
            continue
        s = v.build(grid)
        for cam in cams:
            engine.render(s, cam, surface="contour")
            engine.render(s, cam, mode="depth", surface="contour")
            engine.render(s, cam, scene=engine.Scene.with_every_effect(), surface="contour")
            engine.cast_camera(s, cam, surface="contour")
    engine.voxelize(mesh, 32, contours=True)
    after = _signatures()
    assert {k: v for k, v in after.items() if v != before.get(k)} == {}


def test_after_the_warm_up_the_engine_api_and_a_frame_without_lights_compile_nothing():
    """The engine's own API beside the frames (each structure's membership test, the decoded
    normals, the contours' slabs, casts of world rays through a grid whose voxels are not of
    size 1) and a shaded frame with no lights (a request's ``"lights": []``: ambient only, one
    pass), on both paths of the primary rays, add no signature to any kernel after warm_up."""
    from engine.contour import dequantize

    engine.warm_up()
    before = _signatures()
    mesh = engine.load_mesh(b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 3 1 0\n"
                            b"vertex 0 2 1\nendloop\nendfacet\nendsolid t\n")
    grid = engine.voxelize(mesh, 32, keep_pairs=True, contours=True)
    for v in variants():
        if v.kind != "toy":  # the tests' toy structure has no kernels of its own
            v.build(grid).contains(np.concatenate([grid.coords[::3], grid.coords[:5] + 1]))
    s = engine.build(grid, "k3tree")
    assert s.normals.shape == (len(grid), 3)
    dequantize(grid.normals, grid.contours)
    hits = engine.cast(s, [[-1.0, 0.5, 0.25]], [[1.0, 0.1, 0.05], [1.0, 0.3, 0.2], [0.0, 0.0, 1.0]])
    assert np.isfinite(hits.t).any()
    for w in (4, 64):
        f = engine.render(s, engine.Camera.framing(mesh.bounds, width=w, height=w), scene=engine.Scene(lights=()))
        assert f.stats["effects"] == []
    after = _signatures()
    assert {k: v for k, v in after.items() if v != before.get(k)} == {}


def test_the_whole_warm_up_compiles_no_kernel_twice_for_one_signature():
    """No kernel the whole warm_up runs is compiled for two signatures that differ only in an
    array's read-only flag or an integer's signedness (``_twins``): the voxelizer's contour
    kernel was, once for a grid that keeps its pairs (read-only) and once for one that does
    not (1.7 s of cold compile)."""
    engine.warm_up()
    assert _twins() == {}


_FIRST_FRAME = r"""
import json, sys
import engine
from engine import warmup
sys.path.insert(0, sys.argv[1])
from test_warmup import _signatures, _twins

warmup._first_cast()  # what the install step's second process compiles
cast = _signatures()
engine.warm_up(first_frame_only=True)
warm = _signatures()
# the service's first default frame of an uploaded mesh (service/pipeline.py, service/rendering.py)
mesh = engine.load_mesh(open(sys.argv[2], "rb").read())
engine.estimate_pairs(mesh, 64)  # the pipeline's precheck before it voxelizes
grid = engine.voxelize(mesh, 64, keep_pairs=True)
s = engine.build(grid, "k3tree").prepare_frames()
cam = engine.Camera.framing_with(mesh.bounds, width=640, height=480)
png = engine.render(s, cam, mode="shaded").encode("png")
frame = _signatures()
grid.coarsen(32, keep_pairs=True)  # a level's normals from the grid's read-only triangles
print(json.dumps({"cast_in_frame": {k: v for k, v in warm.items() if v != cast.get(k) and k.endswith("._cast_k2")},
                  "frame": {k: v for k, v in frame.items() if v != warm.get(k)}, "png": len(png),
                  "twins": _twins()}))
"""


def test_the_first_frame_share_of_the_warm_up_compiles_what_a_default_frame_needs():
    """The install step compiles only a first default frame's kernels (warm_up(first_frame_only=
    True), the cast kernel in a second process: warmup._first_cast); in a fresh process, after
    them, the service's default frame (voxelized keeping triangles, a k3-tree shaded at
    640x480 with the coarse pass, PNG) adds no signature to any kernel, and the second
    process's cast is the frame's own signature (or the first frame would compile it again).
    No kernel it ran (nor a level's) was compiled twice for one signature in all but an
    array's read-only flag or an integer's signedness."""
    import json
    import pathlib
    import subprocess
    import sys

    here = pathlib.Path(__file__).resolve().parent
    out = subprocess.run([sys.executable, "-c", _FIRST_FRAME, str(here), str(here.parent / "data" / "octagonal_pocket.stl")],
                         capture_output=True, text=True, timeout=600, check=True).stdout
    seen = json.loads(out.strip().splitlines()[-1])
    assert seen["png"] > 0
    assert seen["cast_in_frame"] == {}
    assert seen["frame"] == {}
    assert seen["twins"] == {}
