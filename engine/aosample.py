"""The AO pass's sample directions, per ray, for every kernel that makes them.

``engine.effects._ao_rays`` writes them out for the structures' casts; ``engine.window``
makes them inside its walk (``SECONDARY_SPEEDUPS["ao_window"]``). Both call these inlined
helpers, so the directions are the same float64 operations in the same order: the same
bits (see ``_ao_rays`` for the sampling itself).
"""
from __future__ import annotations

import math

import numpy as np

from ._numba import inline

_GOLDEN = 0.6180339887498949  # (sqrt(5) - 1) / 2: the rank-1 lattice's second coordinate step


@inline
def _mix64(x):
    """SplitMix64's finaliser: a uint64 hash with every input bit reaching every output bit."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@inline
def _unit(x):
    """The top 53 bits of a uint64 as a float64 in [0, 1)."""
    return np.float64(x >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@inline
def ao_basis(key, seed, nx, ny, nz):
    """(a, b, t1, t2) of the AO rays about unit normal n of the hit with ray index ``key``: the
    row's two hashed lattice offsets (of its key and the seed) and Duff et al.'s (2017)
    orthonormal tangents t1, t2 (no normalisation, no special case but the sign of n_z)."""
    h = _mix64(np.uint64(key) * np.uint64(0x9E3779B97F4A7C15) + seed)
    a = _unit(h)
    b = _unit(_mix64(h + np.uint64(0x9E3779B97F4A7C15)))
    sg = 1.0 if nz >= 0.0 else -1.0
    c = -1.0 / (sg + nz)
    e = nx * ny * c
    t1x = 1.0 + sg * nx * nx * c; t1y = sg * e; t1z = -sg * nx
    t2x = e; t2y = sg + ny * ny * c; t2z = -ny
    return a, b, t1x, t1y, t1z, t2x, t2y, t2z


@inline
def ao_direction(j, k, a, b, t1x, t1y, t1z, t2x, t2y, t2z, nx, ny, nz):
    """Direction of sample j of k (``ao_basis``'s a, b, t1, t2 and the normal n): the lattice
    point ((j + 1/2)/k, j * golden) shifted by (a, b), wrapped to [0, 1)^2 and mapped to the
    hemisphere by Malley's method (density cos(theta)/pi)."""
    u1 = (j + 0.5) / k + a
    u1 -= math.floor(u1)
    u2 = j * _GOLDEN + b
    u2 -= math.floor(u2)
    r = math.sqrt(u1)
    phi = 2.0 * math.pi * u2
    x = r * math.cos(phi)
    y = r * math.sin(phi)
    z = math.sqrt(max(0.0, 1.0 - u1))
    return x * t1x + y * t2x + z * nx, x * t1y + y * t2y + z * ny, x * t1z + y * t2z + z * nz
