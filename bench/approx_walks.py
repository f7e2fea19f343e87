"""APPROXIMATE traversals, for experiment 2 only (what accuracy costs in time).

!! These walks are deliberately inexact: they can miss occupied cells a ray crosses, or
!! report a hit too deep. They exist to measure how wrong the cheap walks are. The engine
!! and the service keep the exact 3D-DDA (engine.dda); nothing outside bench/ uses this.

All kernels work on a dense boolean occupancy ``occ`` (N, N, N) uint8 built from
``grid.coords``, with rays in grid coordinates (the unit cell; directions of unit length,
so ``t`` is in voxels), and return per ray ``t`` (inf on a miss) and the number of steps.

- :func:`cast_dda`: Amanatides & Woo 3D-DDA with accumulated tMax/tDelta, the textbook
  exact walk (the reference the others are timed against, in the same style);
- :func:`cast_march`: fixed-step ray marching: sample the cell under ``o + t d`` at
  t = t_enter, t_enter + h, ...; it skips any cell the ray crosses in less than h and the
  depth it reports is the sample's t (up to h too deep);
- :func:`cast_major_axis`: Bresenham-style stepping: one unit along the major axis, the
  other two coordinates taken at the centre of each major-axis slab; it visits exactly
  one cell per slab, so it skips the cells the ray crosses on the minor axes (the walk the
  thesis rejected).
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

_OPTS = dict(cache=True, nogil=True, error_model="numpy", fastmath=False)


@numba.njit(**_OPTS)
def _enter_box(ox, oy, oz, dx, dy, dz, n):
    """Slab test against [0, n]^3: (t_enter, t_exit), t_enter > t_exit when it misses."""
    t0 = 0.0
    t1 = math.inf
    for a in range(3):
        o = ox if a == 0 else (oy if a == 1 else oz)
        d = dx if a == 0 else (dy if a == 1 else dz)
        if d == 0.0:
            if o < 0.0 or o >= n:
                return 1.0, 0.0
            continue
        ta = (0.0 - o) / d
        tb = (n - o) / d
        if ta > tb:
            ta, tb = tb, ta
        t0 = max(t0, ta)
        t1 = min(t1, tb)
    return t0, t1


@numba.njit(**_OPTS)
def _clampi(v, n):
    i = int(math.floor(v))
    if i < 0:
        return 0
    if i >= n:
        return n - 1
    return i


@numba.njit(parallel=True, **_OPTS)
def cast_dda(occ, org, dirs, out_t, out_steps):
    n = occ.shape[0]
    for r in prange(org.shape[0]):
        ox = org[r, 0]; oy = org[r, 1]; oz = org[r, 2]
        dx = dirs[r, 0]; dy = dirs[r, 1]; dz = dirs[r, 2]
        t0, t1 = _enter_box(ox, oy, oz, dx, dy, dz, n)
        out_t[r] = math.inf
        out_steps[r] = 0
        if t0 > t1:
            continue
        px = ox + t0 * dx; py = oy + t0 * dy; pz = oz + t0 * dz
        ix = _clampi(px, n); iy = _clampi(py, n); iz = _clampi(pz, n)
        sx = 1 if dx > 0 else -1
        sy = 1 if dy > 0 else -1
        sz = 1 if dz > 0 else -1
        tdx = abs(1.0 / dx) if dx != 0.0 else math.inf
        tdy = abs(1.0 / dy) if dy != 0.0 else math.inf
        tdz = abs(1.0 / dz) if dz != 0.0 else math.inf
        tmx = ((ix + (1 if dx > 0 else 0)) - ox) / dx if dx != 0.0 else math.inf
        tmy = ((iy + (1 if dy > 0 else 0)) - oy) / dy if dy != 0.0 else math.inf
        tmz = ((iz + (1 if dz > 0 else 0)) - oz) / dz if dz != 0.0 else math.inf
        t = t0
        steps = 0
        while True:
            steps += 1
            if occ[ix, iy, iz]:
                out_t[r] = t
                break
            if tmx <= tmy and tmx <= tmz:
                t = tmx; ix += sx; tmx += tdx
                if ix < 0 or ix >= n:
                    break
            elif tmy <= tmz:
                t = tmy; iy += sy; tmy += tdy
                if iy < 0 or iy >= n:
                    break
            else:
                t = tmz; iz += sz; tmz += tdz
                if iz < 0 or iz >= n:
                    break
        out_steps[r] = steps


@numba.njit(parallel=True, **_OPTS)
def cast_march(occ, org, dirs, h, out_t, out_steps):
    n = occ.shape[0]
    for r in prange(org.shape[0]):
        ox = org[r, 0]; oy = org[r, 1]; oz = org[r, 2]
        dx = dirs[r, 0]; dy = dirs[r, 1]; dz = dirs[r, 2]
        t0, t1 = _enter_box(ox, oy, oz, dx, dy, dz, n)
        out_t[r] = math.inf
        out_steps[r] = 0
        if t0 > t1:
            continue
        t = t0
        steps = 0
        while t <= t1:
            steps += 1
            ix = int(math.floor(ox + t * dx))
            iy = int(math.floor(oy + t * dy))
            iz = int(math.floor(oz + t * dz))
            if 0 <= ix < n and 0 <= iy < n and 0 <= iz < n and occ[ix, iy, iz]:
                out_t[r] = t
                break
            t += h
        out_steps[r] = steps


@numba.njit(parallel=True, **_OPTS)
def cast_major_axis(occ, org, dirs, out_t, out_steps):
    n = occ.shape[0]
    for r in prange(org.shape[0]):
        ox = org[r, 0]; oy = org[r, 1]; oz = org[r, 2]
        dx = dirs[r, 0]; dy = dirs[r, 1]; dz = dirs[r, 2]
        t0, t1 = _enter_box(ox, oy, oz, dx, dy, dz, n)
        out_t[r] = math.inf
        out_steps[r] = 0
        if t0 > t1:
            continue
        ax = abs(dx); ay = abs(dy); az = abs(dz)
        if ax >= ay and ax >= az:
            oa = ox; da = dx
        elif ay >= az:
            oa = oy; da = dy
        else:
            oa = oz; da = dz
        step = 1 if da > 0 else -1
        i = _clampi(oa + t0 * da, n)
        steps = 0
        while 0 <= i < n:
            steps += 1
            t = max(t0, (i + 0.5 - oa) / da)
            if t > t1:
                break
            ix = _clampi(ox + t * dx, n)
            iy = _clampi(oy + t * dy, n)
            iz = _clampi(oz + t * dz, n)
            if occ[ix, iy, iz]:
                out_t[r] = t
                break
            i += step
        out_steps[r] = steps


def dense_occupancy(grid) -> np.ndarray:
    n = grid.resolution
    occ = np.zeros((n, n, n), dtype=np.uint8)
    c = grid.coords
    occ[c[:, 0], c[:, 1], c[:, 2]] = 1
    return occ


def run_walk(name: str, occ, org, dirs, h: float = 1.0):
    m = org.shape[0]
    t = np.empty(m)
    steps = np.empty(m, np.int32)
    if name == "dda":
        cast_dda(occ, org, dirs, t, steps)
    elif name == "march":
        cast_march(occ, org, dirs, float(h), t, steps)
    elif name == "major_axis":
        cast_major_axis(occ, org, dirs, t, steps)
    else:
        raise ValueError(name)
    return t, steps
