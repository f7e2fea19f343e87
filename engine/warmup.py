"""Compile every kernel a request can need, on tiny inputs, so the first real one is fast."""
from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np

from .camera import Camera
from .cast import cast, cast_grid_rays
from .coarse import camera_tiles
from .contour import dequantize
from .grid import VoxelGrid
from .mesh import load_mesh
from .render import MODES, camera_grid_rays, render
from .scene import Light, Scene
from .structures import variant, variants
from .structures.base import NO_TILES
from .voxelize import estimate_pairs, voxelize
from .window import ao_occlusion, cast_window_rays

_TRIANGLE = (b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
             b"endloop\nendfacet\nendsolid t\n")

#: the variant of a request that names no structure (the service's default)
FIRST_VARIANT = "k3tree"

# a solid block in the middle, so that rays hit and every pass after the primary rays
# (normals, shading, shadow and AO rays) runs: a frame of misses compiles none of them
_BOUNDS = [[0, 0, 0], [16, 16, 16]]


def _grid() -> VoxelGrid:
    return VoxelGrid.from_coords(np.argwhere(np.ones((8, 8, 8), bool)) + 4, 16)


def _cameras() -> tuple[Camera, Camera]:
    """Two frame sizes, because a frame's primary rays take one of two paths: a frame with
    fewer than PIXELS_PER_BLOCK pixels per occupied coarse block casts without the coarse
    pass (4x4 here), a larger one runs engine.coarse first and casts from its tiles (48x48:
    the block's 512 coarse blocks need 2048 pixels). A service's default frame takes the
    second path: warming only the first left a fresh container's first frame compiling
    engine.coarse (20-30 s on 2 cores)."""
    return (Camera.framing(_BOUNDS, width=4, height=4), Camera.framing(_BOUNDS, width=48, height=48))


def _first_voxelize() -> None:
    """The service voxelizes keeping each cell's triangles (another signature of the normals'
    kernel than the engine's default) and their contours (``contours=True``: the slabs' kernels;
    warmed without them, a fresh clone's first frame came 8.0 s after /health, with them 1.5 s,
    the install step's share 26.6 -> 36.9 s on two quiet cores). Its precheck first
    (``estimate_pairs``, which the service runs before every voxelization)."""
    mesh = load_mesh(_TRIANGLE)
    estimate_pairs(mesh, 16)
    voxelize(mesh, 16, keep_pairs=True, contours=True)


def _first_cast() -> None:
    """The first frame's cast kernel alone, with the arguments a frame gives it (a frame too
    small for the coarse pass casts with NO_TILES: the same types as a coarse pass's tiles)."""
    s = variant(FIRST_VARIANT).build(_grid())
    org, dirs = camera_grid_rays(s, _cameras()[0])
    cast_grid_rays(s, org, dirs, tiles=NO_TILES)


def _first_coarse() -> None:
    """The first frame's coarse pass alone (its tiles, not a cast)."""
    s = variant(FIRST_VARIANT).build(_grid())
    cam = _cameras()[1]
    camera_tiles(s, cam, (cam.eye - s.grid.origin) / s.grid.voxel_size, s.grid.voxel_size)


def _first_frame() -> None:
    """Shaded frames through the default variant with and without the coarse pass: the
    service's default frame (640x480) runs it."""
    s = variant(FIRST_VARIANT).build(_grid())
    for cam in _cameras()[::-1]:
        render(s, cam)


def warm_up(log=None, first_frame_only: bool = False, processes: int = 1) -> float:
    """Voxelize a triangle and run every registered structure variant through every mode and
    every effect pass, on a frame too small for the coarse pass and on one that runs it. The
    kernels of a first request with the defaults (voxelize keeping the cells' triangles, then
    a shaded frame through the k3-tree) compile first, so that request waits only for them;
    the rest follows, unless ``first_frame_only`` (the install step's share: a server's own
    warm-up compiles the rest behind its first frames). ``processes=2`` compiles the first
    frame's cast kernel (its costliest: 16-18 s of CPU for that process, its grid, rays and
    structure included, since the casts are serial kernels on ``run_lanes``; as a prange 40 s)
    in a second Python process meanwhile, while this one voxelizes and runs the coarse pass
    (Numba's cache is per kernel; the two processes share a few helpers, whose saves take turns
    under ``engine._numba``'s lock): on two idle cores the first frame's share then takes about
    the time of the longer half. Kernels are cached on disk (Numba's cache), so this costs
    seconds only the first time on a machine.

    Cold compile (``python -m bench.compile_times``: CPU s per kernel and signature), measured
    on a 2-core machine loaded by other work (load 5-6), beside the tree before these cuts in
    the same hour: the whole warm-up 69.1 s of CPU in one process (its "engine API" step, new,
    2.4 s of it) against 76.2 s (78.2 s at load 1-3); the first frame's steps in one process
    (voxelize, then the shaded k^3-tree frames) 38.0 s against 43.4 s; ``first_frame_only=True,
    processes=2`` 62.4-63.9 s wall (this process 21-23 s of CPU) against 52.0-80.8 s (24-27 s):
    on a loaded machine the wall time says little. What made them cheaper: a call with constant
    arguments compiled its callee once per literal value (``engine._numba._plain_calls``: 28
    signatures less, 11.8 s of CPU before, index_at 3 -> 1, _clip_stage 6 -> 1, the k^3-tree's
    trace 2 -> 1); the frame's coarse pass, summary and one-pass frames, the voxelizer's
    passes, a level's triangle merge and the normals' encoding are serial kernels on
    ``run_lanes`` (0.5-2 s of compile each as pranges, 0.1-0.7 s now); the contour kernel was
    compiled for read-only and writeable pairs alike (1.7 s). Frames and voxelizations the same
    bytes and time (bunny 512^3, 640x480, octree and k3tree, shaded and depth: median CPU ms
    within 0.94-1.02x of before, 27 renders each; voxelize + coarsen 0.98-1.03x).
    ``log(step, seconds)`` hears of each step. Returns the seconds it took.
    """
    t0 = time.perf_counter()

    def step(name, run):
        t = time.perf_counter()
        run()
        if log:
            log(name, time.perf_counter() - t)

    child = None
    if processes > 1:
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # where this engine is imported from
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (root, os.environ.get("PYTHONPATH"))))}
        try:
            child = subprocess.Popen([sys.executable, "-c", "from engine.warmup import _first_cast; _first_cast()"],
                                     env=env)
        except OSError:  # no second process: its kernel compiles here, in the frame below
            child = None
    if child is not None:
        try:
            step("voxelize", _first_voxelize)
            step(f"{FIRST_VARIANT} coarse pass", _first_coarse)
        finally:
            t = time.perf_counter()
            failed = child.wait() != 0  # then its kernel compiles here, in the frame below
            if log:
                log(f"{FIRST_VARIANT} cast ({'failed in' if failed else 'waited for'} a second process)",
                    time.perf_counter() - t)
    else:
        step("voxelize", _first_voxelize)
    step(f"{FIRST_VARIANT} shaded", _first_frame)
    if first_frame_only:
        return time.perf_counter() - t0

    grid = _grid()
    cams = _cameras()
    every = Scene.with_every_effect()

    def every_path(v):
        s = v.build(grid)
        for cam in cams:
            for mode in MODES:
                render(s, cam, mode=mode)
            render(s, cam, scene=every)  # the secondary rays' paths

    for v in variants():
        step(v.name, lambda: every_path(v))
    # an orthographic camera's own kernels (its pixel origins, the coarse pass's parallel
    # projection); the casts and passes after them are the perspective frames' kernels
    ortho = Camera.framing(_BOUNDS, width=48, height=48, projection="orthographic")
    step("orthographic", lambda: render(variant(FIRST_VARIANT).build(grid), ortho, scene=every))
    # a sun's shadows alone: the every-effect scene's point light computes the launch points
    # in its Lambert pass, so only a frame without one takes the fused launch kernel
    # (engine.effects._launch_rows) and the light's view (engine.coarse.LightView)
    sun = Scene(lights=(Light(direction=(-1, -2, -1), shadows=True),))
    step("sun shadows", lambda: render(variant(FIRST_VARIANT).build(grid), cams[1], scene=sun))

    def ao_window():  # the AO windows' kernels (engine.window): the AO pass's, which makes and
        # walks the rays itself, and the Hits path (without fused_rays), on a few rays (below
        # the windows' gate, windows_pay, a frame's AO rays take the structure's walks, as the frames above)
        s = variant(FIRST_VARIANT).build(grid)
        org = np.tile([8.5, 8.5, 14.5], (4, 1))
        dirs = np.array([[0.0, 0.0, -1.0], [0.6, 0.0, -0.8], [0.0, 1.0, 0.0], [-0.48, 0.6, -0.64]])
        rows = np.arange(4, dtype=np.int64)
        for exclusive in (False, True):
            cast_window_rays(s, org, dirs, exclusive, 4.0, min_rays=0)
            ao_occlusion(s, org, dirs, rows, rows, 4, np.uint64(1), exclusive, 4.0, np.zeros(4), min_rays=0)

    step("ao window", ao_window)

    def levels():
        # the service serves coarser resolutions as levels of its grids (VoxelGrid.coarsen),
        # keeping their triangles or not; the engine's own default keeps none
        fine = voxelize(load_mesh(_TRIANGLE), 16, keep_pairs=True)
        fine.coarsen(8, keep_pairs=True)
        fine.coarsen(4)
        voxelize(load_mesh(_TRIANGLE), 16)

    step("levels", levels)

    def contours():  # the voxelizer's contour kernel, and contour frames down both paths: the
        # cast kernels are the voxel surface's (the surface is a flag of their data), so these
        # compile only what a contour frame adds around them
        voxelize(load_mesh(_TRIANGLE), 16, keep_pairs=True, contours=True)
        voxelize(load_mesh(_TRIANGLE), 16, contours=True)
        normals = np.tile([0.36, 0.48, 0.8], (len(grid), 1))
        sheets = VoxelGrid(grid.coords, 16, normals=normals, _sorted=True,
                           contours=np.tile(np.array([64, 192], np.uint8), (len(grid), 1)))
        s = variant(FIRST_VARIANT).build(sheets)
        for cam in cams:
            render(s, cam, surface="contour")
            render(s, cam, mode="depth", surface="contour")
            render(s, cam, scene=every, surface="contour")

    step("contours", contours)

    def api():
        # what the engine's own API adds to the frames' kernels: membership (each structure's
        # own kernel), the decoded normals, the contours' slabs, casts of world rays (their
        # transform into a grid of another voxel size; the cast kernels are the frames'); and a
        # frame with no lights (a request's "lights": []: ambient only, one pass)
        g = voxelize(load_mesh(_TRIANGLE), 16, contours=True)
        for v in variants():
            s = v.build(g)
            s.contains(g.coords[:3] + np.array([0, 0, 1]))
        s = variant(FIRST_VARIANT).build(g)
        s.normals  # noqa: B018  (a property: decodes every normal)
        dequantize(g.normals, g.contours)
        cast(s, [[-1.0, 0.25, 0.25]], [[1.0, 0.0, 0.0], [1.0, 0.5, 0.25]])
        render(variant(FIRST_VARIANT).build(grid), cams[1], scene=Scene(lights=()))

    step("engine API", api)
    return time.perf_counter() - t0
