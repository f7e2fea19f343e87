"""Compile every kernel a request can need, on tiny inputs, so the first real one is fast."""
from __future__ import annotations

import time

from .camera import Camera
from .grid import VoxelGrid
from .mesh import load_mesh
from .render import MODES, render
from .scene import Scene
from .structures import variants
from .voxelize import voxelize

_TRIANGLE = (b"solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
             b"endloop\nendfacet\nendsolid t\n")


def warm_up(log=None) -> float:
    """Run every registered structure variant through every mode and every effect pass, and
    voxelize a triangle. Kernels are cached on disk (Numba's cache), so this costs seconds
    only the first time on a machine. ``log(step, seconds)`` hears of each step. Returns
    the seconds it took.
    """
    t0 = time.perf_counter()
    grid = VoxelGrid.from_coords([[0, 0, 0], [1, 1, 1], [8, 8, 8]], 16)
    cam = Camera.framing([[0, 0, 0], [16, 16, 16]], width=4, height=4)
    every = Scene.with_every_effect()
    for v in variants():
        t = time.perf_counter()
        s = v.build(grid)
        for mode in MODES:
            render(s, cam, mode=mode)
        render(s, cam, scene=every)  # the secondary rays' paths
        if log:
            log(v.name, time.perf_counter() - t)
    t = time.perf_counter()
    voxelize(load_mesh(_TRIANGLE), 16)
    if log:
        log("voxelize", time.perf_counter() - t)
    return time.perf_counter() - t0
