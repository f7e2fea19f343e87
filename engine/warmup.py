"""Compile every kernel a request can need, on tiny inputs, so the first real one is fast."""
from __future__ import annotations

import time

import numpy as np

from .camera import Camera
from .grid import VoxelGrid
from .mesh import load_mesh
from .render import MODES, render
from .scene import Light, Scene
from .structures import variant, variants
from .voxelize import voxelize

_TRIANGLE = (b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
             b"endloop\nendfacet\nendsolid t\n")

#: the variant of a request that names no structure (the service's default)
FIRST_VARIANT = "k3tree"


def warm_up(log=None) -> float:
    """Voxelize a triangle and run every registered structure variant through every mode and
    every effect pass, on a frame too small for the coarse pass and on one that runs it. The
    kernels of a first request with the defaults (voxelize, then a shaded frame through the
    k3-tree) compile first, so that request waits only for them; the rest follows. Kernels
    are cached on disk (Numba's cache), so this costs seconds only the first time on a
    machine. ``log(step, seconds)`` hears of each step. Returns the seconds it took.
    """
    t0 = time.perf_counter()

    def step(name, run):
        t = time.perf_counter()
        run()
        if log:
            log(name, time.perf_counter() - t)

    # a solid block in the middle, so that rays hit and every pass after the primary rays
    # (normals, shading, shadow and AO rays) runs: a frame of misses compiles none of them
    grid = VoxelGrid.from_coords(np.argwhere(np.ones((8, 8, 8), bool)) + 4, 16)
    # Two frame sizes, because a frame's primary rays take one of two paths: a frame with
    # fewer than PIXELS_PER_BLOCK pixels per occupied coarse block casts without the coarse
    # pass (4x4 here), a larger one runs engine.coarse first and casts from its tiles (48x48:
    # the block's 512 coarse blocks need 2048 pixels). A service's default frame takes the
    # second path: warming only the first left a fresh container's first frame compiling
    # engine.coarse (20-30 s on 2 cores).
    bounds = [[0, 0, 0], [16, 16, 16]]
    cams = (Camera.framing(bounds, width=4, height=4), Camera.framing(bounds, width=48, height=48))
    every = Scene.with_every_effect()
    # the service voxelizes keeping each cell's triangles (another signature of the normals'
    # kernel) and serves coarser resolutions as levels of that grid (VoxelGrid.coarsen)
    step("voxelize", lambda: voxelize(load_mesh(_TRIANGLE), 16, keep_pairs=True).coarsen(8, keep_pairs=True))
    step(f"{FIRST_VARIANT} shaded", lambda: [render(variant(FIRST_VARIANT).build(grid), cam) for cam in cams[::-1]])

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
    ortho = Camera.framing(bounds, width=48, height=48, projection="orthographic")
    step("orthographic", lambda: render(variant(FIRST_VARIANT).build(grid), ortho, scene=every))
    # a sun's shadows alone: the every-effect scene's point light computes the launch points
    # in its Lambert pass, so only a frame without one takes the fused launch kernel
    # (engine.effects._launch_rows) and the light's view (engine.coarse.LightView)
    sun = Scene(lights=(Light(direction=(-1, -2, -1), shadows=True),))
    step("sun shadows", lambda: render(variant(FIRST_VARIANT).build(grid), cams[1], scene=sun))
    def levels():  # the engine's own default: a grid without its triangles; a level keeping none
        voxelize(load_mesh(_TRIANGLE), 16)
        voxelize(load_mesh(_TRIANGLE), 16, keep_pairs=True).coarsen(4)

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
    return time.perf_counter() - t0
